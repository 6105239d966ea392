//! Projecting 120,000 LiDAR points into a 1242 × 375 image with a KITTI calibration.
//!
//! Baseline in the same run: the naive per-point chain P2 · R0_rect · Tr_velo_to_cam · X with
//! nalgebra (three matrix products per point, no precomputation). Run:
//! `cargo bench -p roadctx-fusion --bench geometry_projection`

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nalgebra::{Matrix4, Vector4};
use std::hint::black_box;
use std::path::Path;

use roadctx_fusion::geometry::{depth_image, Projector};
use roadctx_fusion::sensors::kitti::parse_calib;
use roadctx_fusion::sensors::lidar::PointCloud;

fn cloud(n: usize) -> PointCloud {
    // deterministic LCG: a KITTI-like volume, about half the points in the camera's view
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut c = PointCloud::default();
    for _ in 0..n {
        c.xyz.push([
            next() * 80.0 - 10.0,
            next() * 80.0 - 40.0,
            next() * 4.0 - 3.0,
        ]);
        c.intensity.push(next());
    }
    c
}

#[path = "common/cpu.rs"]
mod cpu;
use cpu::cpu_report;

fn bench(c: &mut Criterion) {
    let text = include_str!("../tests/fixtures/kitti/calib.txt");
    let calib = match parse_calib(text, Path::new("calib.txt")) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("{e}");
            return;
        }
    };
    let proj = Projector::from_kitti(&calib, 1242, 375);
    let pts = cloud(120_000);
    let mut g = c.benchmark_group("project_120k");
    g.throughput(Throughput::Elements(pts.len() as u64));
    g.bench_function("baseline_naive_matrix_chain", |b| {
        let mut r0 = Matrix4::identity();
        r0.fixed_view_mut::<3, 3>(0, 0).copy_from(&calib.r0_rect);
        let mut tr = Matrix4::identity();
        tr.fixed_view_mut::<3, 4>(0, 0)
            .copy_from(&calib.tr_velo_to_cam);
        let p2 = calib.p2();
        b.iter(|| {
            let mut kept = 0usize;
            for p in &black_box(&pts).xyz {
                let x = Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
                let rect = r0 * (tr * x);
                let h = p2 * rect;
                let (u, v) = (h[0] / h[2], h[1] / h[2]);
                if rect[2] >= 0.1 && h[2] > 0.0 && u >= 0.0 && v >= 0.0 && u < 1242.0 && v < 375.0 {
                    kept += 1;
                }
            }
            kept
        })
    });
    let mut out = Vec::new();
    cpu_report("projector_project_into", 200, || {
        proj.project_into(&pts, &mut out);
        out.len()
    });
    cpu_report("depth_and_intensity_image", 100, || {
        depth_image(&proj, &pts).filled()
    });
    g.bench_function("projector_project_into", |b| {
        b.iter(|| {
            proj.project_into(black_box(&pts), &mut out);
            out.len()
        })
    });
    g.bench_function("depth_and_intensity_image", |b| {
        b.iter(|| depth_image(&proj, black_box(&pts)).filled())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
