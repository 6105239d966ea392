//! Image fusion and metrics on a KITTI-sized 1242×375 pair (targets: hybrid ≤ 20 ms, all
//! metrics ≤ 10 ms). Baselines in the same run: IHS (the cheapest method) for fusion, the
//! metric report on one thread and on one thread in the portable (non-AVX2) build, and a
//! naive non-separable 11×11 SSIM for the metrics.
//! Run: `cargo bench -p roadctx-fusion --bench image_fusion`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use roadctx_fusion::image_fusion::{hybrid, ihs, HybridParams, Raster};
use roadctx_fusion::metrics::{self, MetricReport, Plane, ReportExec, SsimWindow};
use std::hint::black_box;

const W: usize = 1242;
const H: usize = 375;

fn band(f: impl Fn(f64, f64) -> f64) -> Vec<f64> {
    (0..H * W)
        .map(|p| f((p / W) as f64, (p % W) as f64).clamp(0.0, 1.0))
        .collect()
}

fn inputs() -> (Raster, Vec<f64>) {
    let r = band(|i, j| 0.5 + 0.4 * (i / 17.0).sin() * (j / 23.0).cos());
    let g = band(|i, j| 0.5 + 0.3 * (i / 11.0 + j / 29.0).sin());
    let b = band(|i, j| (((i as usize * 31 + j as usize * 7) % 97) as f64) / 96.0);
    let pan = band(|i, j| 0.5 + 0.45 * ((i * j) / 900.0).sin());
    (Raster::new(W, H, vec![r, g, b], "bench").unwrap(), pan)
}

/// Direct 2-D window SSIM of one pair (valid area), the metric baseline.
fn ssim_naive(x: &Plane, y: &Plane) -> f64 {
    let k: Vec<f64> = {
        let w: Vec<f64> = (-5i32..=5).map(|t| (-(t * t) as f64 / 4.5).exp()).collect();
        let s: f64 = w.iter().sum();
        w.into_iter().map(|v| v / s).collect()
    };
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let mut sum = 0.0;
    let mut n = 0usize;
    for r in 0..H - 10 {
        for c in 0..W - 10 {
            let (mut mx, mut my, mut xx, mut yy, mut xy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for (u, ku) in k.iter().enumerate() {
                for (v, kv) in k.iter().enumerate() {
                    let w = ku * kv;
                    let (a, b) = (x.at(r + u, c + v), y.at(r + u, c + v));
                    mx += w * a;
                    my += w * b;
                    xx += w * a * a;
                    yy += w * b * b;
                    xy += w * a * b;
                }
            }
            let (vx, vy, vxy) = (xx - mx * mx, yy - my * my, xy - mx * my);
            sum += (2.0 * mx * my + c1) * (2.0 * vxy + c2)
                / ((mx * mx + my * my + c1) * (vx + vy + c2));
            n += 1;
        }
    }
    sum / n as f64
}

#[path = "common/cpu.rs"]
mod cpu;
use cpu::cpu_report;

fn bench(c: &mut Criterion) {
    let (ms, pan) = inputs();
    cpu_report("hybrid", 20, || {
        hybrid(&ms, &pan, &HybridParams::default()).unwrap()
    });
    cpu_report("ihs_baseline", 20, || ihs(&ms, &pan).unwrap());
    let mut g = c.benchmark_group("fusion_1242x375");
    g.sample_size(20);
    g.bench_function("hybrid", |b| {
        b.iter(|| hybrid(black_box(&ms), black_box(&pan), &HybridParams::default()).unwrap())
    });
    g.bench_function("ihs_baseline", |b| {
        b.iter(|| ihs(black_box(&ms), black_box(&pan)).unwrap())
    });
    g.finish();

    let pa = Plane::from_fn(W, H, |r, c| ms.band(0)[r * W + c] * 255.0);
    let pb = Plane::from_fn(W, H, |r, c| pan[r * W + c] * 255.0);
    let pf = Plane::from_fn(W, H, |r, c| {
        (ms.band(0)[r * W + c] + pan[r * W + c]) * 127.5
    });
    cpu_report("paper_five", 20, || {
        (
            metrics::sd(&pf).unwrap(),
            metrics::ag(&pf, metrics::AgConvention::Vifb).unwrap(),
            metrics::sf(&pf, metrics::SfConvention::Vifb).unwrap(),
            metrics::psnr(&pa, &pb, &pf, metrics::PsnrConvention::Vifb).unwrap(),
            metrics::cc(&pa, &pb, &pf).unwrap(),
        )
    });
    cpu_report("all_metric_report", 40, || {
        MetricReport::compute(&pa, &pb, &pf).unwrap()
    });
    // the same-run baselines: the same report on one thread, and on one thread in the
    // portable build (no AVX2)
    cpu_report("all_metric_report_one_thread", 20, || {
        MetricReport::compute_one_thread(&pa, &pb, &pf).unwrap()
    });
    cpu_report("all_metric_report_portable_one_thread", 20, || {
        MetricReport::compute_with(&pa, &pb, &pf, ReportExec::BASELINE).unwrap()
    });
    cpu_report("ssim_pair", 10, || {
        metrics::ssim_pair(&pa, &pf, SsimWindow::Gaussian, 255.0).unwrap()
    });
    // the report's parts on their own: its SSIM (two pairs, one sweep) and MI
    cpu_report("ssim_two_pairs", 10, || {
        metrics::ssim(&pa, &pb, &pf, SsimWindow::Gaussian, 255.0).unwrap()
    });
    cpu_report("mi_two_pairs", 10, || metrics::mi(&pa, &pb, &pf).unwrap());
    let mut g = c.benchmark_group("metrics_1242x375");
    g.sample_size(20);
    g.bench_function("paper_five_sd_ag_sf_psnr_cc", |b| {
        b.iter(|| {
            (
                metrics::sd(&pf).unwrap(),
                metrics::ag(&pf, metrics::AgConvention::Vifb).unwrap(),
                metrics::sf(&pf, metrics::SfConvention::Vifb).unwrap(),
                metrics::psnr(&pa, &pb, &pf, metrics::PsnrConvention::Vifb).unwrap(),
                metrics::cc(&pa, &pb, &pf).unwrap(),
            )
        })
    });
    g.bench_function("all_metric_report", |b| {
        b.iter(|| MetricReport::compute(black_box(&pa), &pb, &pf).unwrap())
    });
    g.bench_function("all_metric_report_one_thread", |b| {
        b.iter(|| MetricReport::compute_one_thread(black_box(&pa), &pb, &pf).unwrap())
    });
    g.bench_function("all_metric_report_portable_one_thread", |b| {
        b.iter(|| {
            MetricReport::compute_with(black_box(&pa), &pb, &pf, ReportExec::BASELINE).unwrap()
        })
    });
    g.bench_function("ssim_pair_separable", |b| {
        b.iter(|| metrics::ssim_pair(black_box(&pa), &pf, SsimWindow::Gaussian, 255.0).unwrap())
    });
    g.sample_size(10);
    g.bench_function("ssim_pair_naive_baseline", |b| {
        b.iter(|| ssim_naive(black_box(&pa), &pf))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
