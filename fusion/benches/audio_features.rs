//! Audio features on 1 s at 16 kHz (targets: MFCC ≤ 2 ms, CWT with 32 scales ≤ 50 ms).
//! Baselines in the same run: the direct-convolution CWT (`cwt_morl_naive`) and the bare
//! power STFT the MFCC is built on.
//! Run: `cargo bench -p roadctx-fusion --bench audio_features`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use roadctx_fusion::audio::cwt::{cwt_morl, cwt_morl_naive};
use roadctx_fusion::audio::mfcc::{LibrosaMfcc, PsfMfcc};
use roadctx_fusion::audio::spectrum::power_spectrogram;
use std::hint::black_box;

#[path = "common/cpu.rs"]
mod cpu;
use cpu::cpu_report;

fn bench(c: &mut Criterion) {
    let sr = 16000.0;
    let pi = std::f64::consts::PI;
    let y: Vec<f64> = (0..16000)
        .map(|n| {
            let t = n as f64 / sr;
            0.5 * (2.0 * pi * (1100.0 * t + 500.0 * (2.0 * pi * 0.8 * t).sin() / (2.0 * pi * 0.8)))
                .sin()
                + 0.05 * ((n * 7919 % 1000) as f64 / 500.0 - 1.0)
        })
        .collect();
    let mut g = c.benchmark_group("mfcc_1s_16k");
    let lib = LibrosaMfcc {
        sample_rate_hz: sr,
        ..LibrosaMfcc::default()
    };
    g.bench_function("librosa_mode", |b| {
        b.iter(|| lib.compute(black_box(&y)).unwrap())
    });
    let psf = PsfMfcc::default();
    cpu_report("mfcc_librosa", 200, || lib.compute(&y).unwrap());
    cpu_report("mfcc_psf", 200, || psf.compute(&y).unwrap());
    cpu_report("stft_only_baseline", 200, || {
        power_spectrogram(&y, 2048, 512).unwrap()
    });
    g.bench_function("psf_mode", |b| {
        b.iter(|| psf.compute(black_box(&y)).unwrap())
    });
    g.bench_function("stft_only_baseline", |b| {
        b.iter(|| power_spectrogram(black_box(&y), 2048, 512).unwrap())
    });
    g.finish();

    let scales: Vec<f64> = (1..=32).map(|k| k as f64).collect();
    cpu_report("cwt_morl", 20, || cwt_morl(&y, &scales, 1.0 / sr).unwrap());
    let mut g = c.benchmark_group("cwt_32_scales_1s_16k");
    g.sample_size(10);
    g.bench_function("cwt_morl", |b| {
        b.iter(|| cwt_morl(black_box(&y), &scales, 1.0 / sr).unwrap())
    });
    g.bench_function("cwt_morl_naive_baseline", |b| {
        b.iter(|| cwt_morl_naive(black_box(&y), &scales, 1.0 / sr).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
