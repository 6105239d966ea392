//! libFuzzer target `http_api`: the body is `checks::http_api` (shared with `tests/fuzz_regressions.rs`).
//! Run: `scripts/fuzz_all.sh` or `cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run http_api`.
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::http_api(data));
