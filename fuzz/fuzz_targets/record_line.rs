//! libFuzzer target `record_line`: the body is `checks::record_line` (shared with `tests/fuzz_regressions.rs`).
//! Run: `scripts/fuzz_all.sh` or `cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run record_line`.
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::record_line(data));
