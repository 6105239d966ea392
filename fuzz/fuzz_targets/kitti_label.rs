//! libFuzzer target `kitti_label`: the body is `checks::kitti_label` (shared with `tests/fuzz_regressions.rs`).
//! Run: `scripts/fuzz_all.sh` or `cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run kitti_label`.
#![no_main]

#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| checks::kitti_label(data));
