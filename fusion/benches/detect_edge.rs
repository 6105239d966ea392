//! Edge detector (Algorithm 2) on a KITTI-sized 1242×375 frame; target ≤ 10 ms.
//!
//! Baseline in the same run: converting the frame to luma once (the least work any edge
//! detector must do). Run: `cargo bench -p roadctx-fusion --bench detect_edge`; with
//! `ROADCTX_CPU_TIME=1` the CPU time per iteration of both is printed first.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion};
use image::{Rgb, RgbImage};
use roadctx_fusion::detect::edge::{EdgeDetector, EdgeParams};
use roadctx_fusion::detect::Detector;
use std::hint::black_box;

#[path = "common/cpu.rs"]
mod cpu;
use cpu::cpu_report;

fn luma_sum(img: &RgbImage) -> u64 {
    img.as_raw()
        .chunks_exact(3)
        .map(|p| {
            u64::from((77 * u32::from(p[0]) + 150 * u32::from(p[1]) + 29 * u32::from(p[2])) >> 8)
        })
        .sum()
}

fn frame() -> RgbImage {
    // road-like gradient with a few box-shaped "vehicles" and "pedestrians" and some noise
    let mut img = RgbImage::from_fn(1242, 375, |x, y| {
        let n = ((x * 7919 + y * 104729) % 23) as u8;
        let g = (60 + y / 4) as u8;
        Rgb([g + n, g + n, g + 10 + n])
    });
    for (x0, y0, w, h, c) in [
        (100u32, 180u32, 160u32, 90u32, [200u8, 30, 30]),
        (420, 200, 120, 70, [30, 30, 200]),
        (700, 150, 40, 120, [230, 230, 230]),
        (900, 170, 220, 140, [20, 160, 20]),
    ] {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                img.put_pixel(x, y, Rgb(c));
            }
        }
    }
    img
}

fn bench(c: &mut Criterion) {
    let img = frame();
    let mut det = EdgeDetector::new(EdgeParams::default());
    cpu_report("edge_baseline_luma_only", 200, || luma_sum(black_box(&img)));
    cpu_report("edge_detector", 50, || {
        det.detect(black_box(&img)).map(|d| d.len())
    });
    let mut g = c.benchmark_group("edge_1242x375");
    g.bench_function("baseline_luma_only", |b| {
        b.iter(|| black_box(luma_sum(black_box(&img))))
    });
    g.bench_function("edge_detector", |b| {
        b.iter(|| black_box(det.detect(black_box(&img)).map(|d| d.len())))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
