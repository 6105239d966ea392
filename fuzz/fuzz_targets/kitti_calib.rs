//! Fuzz the KITTI calibration parser: errors, never panics.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = roadctx_fusion::sensors::kitti::parse_calib(text, std::path::Path::new("fuzz"));
    }
});
