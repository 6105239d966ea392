//! NMEA parsing throughput on a log built from the real gpsd fixtures (≈ 8 MiB).
//!
//! Baseline in the same run: a line split that only verifies each sentence's checksum (the
//! least work any verifying reader must do). Run:
//! `cargo bench -p roadctx-fusion --bench sensors_nmea`

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;

use roadctx_fusion::sensors::nmea::parse_nmea;

fn corpus() -> Vec<u8> {
    let parts: [&[u8]; 3] = [
        include_bytes!("../tests/fixtures/gpsd/bu353s4.log"),
        include_bytes!("../tests/fixtures/gpsd/GPSmap-76S.log"),
        include_bytes!("../tests/fixtures/gpsd/et-332.log"),
    ];
    let mut out = Vec::new();
    while out.len() < 8 << 20 {
        for p in parts {
            out.extend_from_slice(p);
        }
    }
    out
}

/// Baseline: split lines and verify `$…*hh` checksums, nothing else.
fn checksum_only(bytes: &[u8]) -> usize {
    let mut ok = 0;
    for line in bytes.split(|&b| b == b'\n') {
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line.first() != Some(&b'$') {
            continue;
        }
        if let Some(star) = line.iter().rposition(|&b| b == b'*') {
            let x = line[1..star].iter().fold(0u8, |a, &b| a ^ b);
            let hex = |c: u8| (c as char).to_digit(16);
            if let (Some(h), Some(l)) = (
                line.get(star + 1).and_then(|c| hex(*c)),
                line.get(star + 2).and_then(|c| hex(*c)),
            ) {
                ok += usize::from(x as u32 == (h << 4 | l));
            }
        }
    }
    ok
}

fn bench(c: &mut Criterion) {
    let data = corpus();
    let mut g = c.benchmark_group("nmea");
    g.throughput(Throughput::Bytes(data.len() as u64));
    g.bench_function("baseline_split_checksum", |b| {
        b.iter(|| checksum_only(black_box(&data)))
    });
    g.bench_function("parse_nmea", |b| {
        b.iter(|| parse_nmea(black_box(&data)).sentences.len())
    });
    g.bench_function("parse_nmea_and_fixes", |b| {
        b.iter(|| parse_nmea(black_box(&data)).fixes().len())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
