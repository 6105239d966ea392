//! The whole pipeline on one full-resolution bench frame (two 1242×375 cameras, ≈ 90k LiDAR
//! returns, radar, thermal, GPS, 100 ms audio) with the knowledge gate at k = 2 and the edge
//! detector; target ≤ 50 ms. Baselines in the same run: all six branches with late fusion
//! (the all-sensor configuration) and reading the frame's files only.
//! Run: `cargo bench -p roadctx-fusion --bench selective_pipeline`

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion};
use roadctx_fusion::gate::{Branch, Gate};
use roadctx_fusion::pipeline::{Pipeline, PipelineConfig, Scene};
use roadctx_fusion::sensors::{camera, lidar};
use roadctx_fusion::synth::{write_scene, Context, SceneSpec};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("roadctx-bench-selective-{}", std::process::id()));
    let spec = SceneSpec {
        contexts: vec![Context::Rain],
        frames: 1,
        seed: 3,
        ..SceneSpec::default()
    };
    if write_scene(&spec, &dir).is_err() {
        return;
    }
    let Ok(scene) = Scene::open(&dir) else { return };
    let mut g = c.benchmark_group("pipeline_frame");
    g.sample_size(20);
    g.bench_function("read_only", |b| {
        b.iter(|| {
            let l = camera::read_image(&dir.join("image_2/000000.png"));
            let p = lidar::read_kitti_bin(&dir.join("velodyne/000000.bin"));
            black_box((l.is_ok(), p.is_ok()))
        })
    });
    let mut k2 = Pipeline::new(scene.clone(), PipelineConfig::default());
    g.bench_function("knowledge_gate_k2", |b| {
        b.iter(|| black_box(k2.frame(0).is_ok()))
    });
    let all = PipelineConfig {
        gate: Gate::Static(Branch::ALL.to_vec()),
        ..PipelineConfig::default()
    };
    let mut p6 = Pipeline::new(scene, all);
    g.bench_function("late_all_six_branches", |b| {
        b.iter(|| black_box(p6.frame(0).is_ok()))
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
