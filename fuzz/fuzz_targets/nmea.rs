//! Fuzz the NMEA reader: any bytes parse to a log (bad lines counted), never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let log = roadctx_fusion::sensors::nmea::parse_nmea(data);
    let (g, r, v) = log.counts();
    assert_eq!(g + r + v, log.sentences.len());
    let _ = log.fixes();
});
