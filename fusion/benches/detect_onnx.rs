//! CenterNet (models/centernet-mobilenetv3-coco) on a 512×512 frame; target ≤ 60 ms per frame.
//!
//! Baseline in the same run: preprocessing only (resize + normalise into the input tensor).
//! Needs ONNX Runtime (`export ORT_DYLIB_PATH="$(scripts/install_onnxruntime.sh)"`) and the
//! model; without either the bench fails with what is missing (it never reports a run that
//! measured nothing). Run from the repository root:
//! `cargo bench -p roadctx-fusion --bench detect_onnx`

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion};
use image::{Rgb, RgbImage};
use roadctx_fusion::detect::onnx::{find_runtime, preprocess, OnnxDetector};
use roadctx_fusion::detect::Detector;
use std::hint::black_box;
use std::path::PathBuf;

fn bench(c: &mut Criterion) {
    if let Err(e) = find_runtime() {
        panic!("detect_onnx bench: {e}; install it with scripts/install_onnxruntime.sh");
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let bus = root.join("fusion/tests/downloads/bus.jpg");
    let img = if bus.is_file() {
        let i = roadctx_fusion::detect::load_rgb(&bus).unwrap_or_else(|_| RgbImage::new(512, 512));
        image::imageops::resize(&i, 512, 512, image::imageops::FilterType::Triangle)
    } else {
        RgbImage::from_fn(512, 512, |x, y| {
            Rgb([(x % 256) as u8, (y % 256) as u8, 128])
        })
    };
    let mut det = match OnnxDetector::from_config_file(
        &root.join("models/centernet-mobilenetv3-coco.json"),
    ) {
        Ok(d) => d,
        Err(e) => panic!("detect_onnx bench: {e}"),
    };
    let spec = det.config().input.clone();
    let mut g = c.benchmark_group("centernet_512");
    g.sample_size(20);
    g.bench_function("baseline_preprocess_only", |b| {
        b.iter(|| black_box(preprocess(black_box(&img), &spec).1.len()))
    });
    g.bench_function("centernet_detect", |b| {
        b.iter(|| black_box(det.detect(black_box(&img)).map(|d| d.len())))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
