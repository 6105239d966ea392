//! libFuzzer target `sealed_index`: the body is `checks::sealed_index` (shared with
//! `tests/fuzz_regressions.rs`). Run: `scripts/fuzz_all.sh` or `cd fuzz && RUSTC_BOOTSTRAP=1
//! cargo fuzz run sealed_index`.
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::sealed_index(data));
