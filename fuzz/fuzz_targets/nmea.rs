//! libFuzzer target `nmea`: the body is `checks::nmea` (shared with `tests/fuzz_regressions.rs`).
//! Run: `scripts/fuzz_all.sh` or `cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run nmea`.
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::nmea(data));
