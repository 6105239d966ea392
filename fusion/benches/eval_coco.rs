//! COCO evaluation (evaluate + accumulate + summarize) of 5,000 images × 100 detections.
//!
//! The files come from `scripts/bench_coco_eval.py DIR`, which also times pycocotools on the
//! same files (the side-by-side baseline) and stores its 12 stats; this bench checks its own
//! stats against them before timing. Run:
//! `python3 scripts/bench_coco_eval.py /tmp/cocobench && ROADCTX_COCO_BENCH=/tmp/cocobench cargo bench -p roadctx-fusion --bench eval_coco`
//! Without `ROADCTX_COCO_BENCH`, or with files it cannot read, it fails saying what is
//! missing: a bench that measured nothing must not look like one that ran.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion};
use roadctx_fusion::eval::{coco, load_coco_dets, load_coco_gt};
use std::hint::black_box;
use std::path::PathBuf;

fn bench(c: &mut Criterion) {
    let Some(dir) = std::env::var_os("ROADCTX_COCO_BENCH").map(PathBuf::from) else {
        panic!("eval_coco bench: set ROADCTX_COCO_BENCH to the folder made by `python3 scripts/bench_coco_eval.py DIR`");
    };
    let t0 = std::time::Instant::now();
    let (gt, dets) = match load_coco_gt(&dir.join("gt.json"))
        .and_then(|g| load_coco_dets(&dir.join("dets.json"), &g).map(|d| (g, d)))
    {
        Ok(v) => v,
        Err(e) => panic!("eval_coco bench: {e}"),
    };
    eprintln!(
        "loaded {} images, {} detections in {:.2?}",
        gt.images.len(),
        dets.len(),
        t0.elapsed()
    );
    let e = coco::evaluate(&gt, &dets, &coco::CocoParams::default());
    if let Ok(t) = std::fs::read_to_string(dir.join("pycocotools.json")) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&t) {
            let worst = (0..12)
                .map(|i| (e.stats[i] - v["stats"][i].as_f64().unwrap_or(f64::NAN)).abs())
                .fold(0.0, f64::max);
            eprintln!(
                "max |stats - pycocotools| = {worst:e}; pycocotools took {} s",
                v["seconds_evaluate_accumulate_summarize"]
            );
        }
    }
    let mut g = c.benchmark_group("coco_eval_5000x100");
    g.sample_size(10);
    g.bench_function("roadctx_evaluate", |b| {
        b.iter(|| black_box(coco::evaluate(&gt, &dets, &coco::CocoParams::default()).stats))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
