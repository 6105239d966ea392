//! libFuzzer target `sumo_xml`: the body is `checks::sumo_xml` (shared with `tests/fuzz_regressions.rs`).
//! Run: `scripts/fuzz_all.sh` or `cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run sumo_xml`.
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::sumo_xml(data));
