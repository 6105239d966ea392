//! γ on the bench: every context recognised on most of its frames (the accuracy the
//! configuration study reports, on another seed).

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns unwrap fixture I/O too

use roadctx_fusion::context::accuracy_by_context;
use roadctx_fusion::gate::{Branch, Gate};
use roadctx_fusion::pipeline::{run_scene, PipelineConfig};
use roadctx_fusion::synth::{write_scene, Context, SceneSpec};

#[test]
fn each_context_is_recognised() {
    let d = std::env::temp_dir().join(format!("roadctx-context-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    write_scene(
        &SceneSpec {
            contexts: Context::ALL.to_vec(),
            frames: 12,
            seed: 99,
            scale: 0.25,
            ..SceneSpec::default()
        },
        &d,
    )
    .unwrap();
    let cfg = PipelineConfig {
        gate: Gate::Static(vec![Branch::Radar]),
        ..PipelineConfig::default()
    };
    let frames = run_scene(&d, cfg, |_| {}).unwrap();
    let pairs: Vec<(Context, Context)> = frames
        .iter()
        .map(|f| (f.truth, f.estimate.label()))
        .collect();
    let acc = accuracy_by_context(&pairs);
    for (c, ok, n) in &acc {
        assert!(
            *ok == *n,
            "context {c:?}: {ok}/{n}; {:?}",
            frames
                .iter()
                .map(|f| (f.truth, f.features))
                .collect::<Vec<_>>()
        );
    }
    assert!(frames.iter().all(|f| f.estimate.confidence() > 0.2));
    let _ = std::fs::remove_dir_all(&d);
}
