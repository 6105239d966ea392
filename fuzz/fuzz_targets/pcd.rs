//! Fuzz the PCD parser (ascii and binary): errors, never panics, never a huge allocation.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = roadctx_fusion::sensors::lidar::parse_pcd(data, std::path::Path::new("fuzz"));
});
