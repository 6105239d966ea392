//! Decision fusion end to end on a bench scene: accepted objects carry u_i for the four
//! modalities, FusedContext yields records in the store's JSONL schema with stable object
//! ids across frames, positions near the labelled ones, and the three most similar contexts.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns unwrap fixture I/O too

use roadctx_fusion::decision::{DecisionConfig, Logic};
use roadctx_fusion::pipeline::{run_scene, PipelineConfig};
use roadctx_fusion::synth::{write_scene, Context, SceneSpec, HIGHWAY_SITE};
use roadctx_fusion::track::TrackerConfig;

/// The default pipeline with a tracker that reports a track from its first hit: three frames
/// are fewer than the default confirmation (5 hits in 7 frames) needs, and here every
/// accepted object must become a record.
fn at_once() -> PipelineConfig {
    PipelineConfig {
        tracker: TrackerConfig {
            confirm_hits: 1,
            confirm_window: 1,
            ..TrackerConfig::default()
        },
        ..PipelineConfig::default()
    }
}

#[test]
fn records_follow_the_store_schema_and_tracks_persist() {
    let d = std::env::temp_dir().join(format!("roadctx-decision-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    write_scene(
        &SceneSpec {
            contexts: vec![Context::Clear],
            frames: 3,
            seed: 2,
            scale: 0.5,
            ..SceneSpec::default()
        },
        &d,
    )
    .unwrap();
    let frames = run_scene(&d, at_once(), |_| {}).unwrap();
    assert_eq!(frames.len(), 3);
    let mut ids = Vec::new();
    for f in &frames {
        assert_eq!(f.fused.similar.len(), 3);
        assert!(f.fused.similar[0].1 >= f.fused.similar[2].1);
        assert!(f.times.total_ms >= f.times.detect_ms);
        let recs = f.fused.records();
        assert_eq!(recs.len(), f.fused.objects.len());
        for r in &recs {
            for k in [
                "ts", "object", "class", "lat", "lon", "frame", "score", "u", "bbox", "source",
            ] {
                assert!(r.get(k).is_some(), "record lacks `{k}`: {r}");
            }
            assert!(r["ts"]
                .as_str()
                .unwrap()
                .starts_with("2026-01-15T08:00:00."));
            assert_eq!(r["u"].as_array().unwrap().len(), 4);
            let lat = r["lat"].as_f64().unwrap();
            let lon = r["lon"].as_f64().unwrap();
            assert!(
                (lat - HIGHWAY_SITE[0]).abs() < 0.002 && (lon - HIGHWAY_SITE[1]).abs() < 0.002,
                "{r}"
            );
            ids.push((f.index, r["object"].as_str().unwrap().to_string()));
        }
    }
    assert!(!ids.is_empty());
    // some object seen in frame 0 keeps its id in frame 2, and then has a speed
    let first: Vec<&String> = ids.iter().filter(|i| i.0 == 0).map(|i| &i.1).collect();
    assert!(
        ids.iter().any(|i| i.0 == 2 && first.contains(&&i.1)),
        "{ids:?}"
    );
    assert!(frames[2]
        .fused
        .objects
        .iter()
        .any(|o| o.speed_mps.is_some()));
    // AND over every modality with strict thresholds accepts fewer than OR
    let strict = PipelineConfig {
        decision: DecisionConfig {
            logic: Logic::And,
            thresholds: [0.9, 0.9, 0.9, 0.9],
        },
        ..at_once()
    };
    let s = run_scene(&d, strict, |_| {}).unwrap();
    let acc = |v: &[roadctx_fusion::pipeline::FrameResult]| {
        v.iter().map(|f| f.fused.objects.len()).sum::<usize>()
    };
    let rej = |v: &[roadctx_fusion::pipeline::FrameResult]| {
        v.iter().map(|f| f.fused.rejected).sum::<usize>()
    };
    assert!(acc(&s) < acc(&frames));
    assert_eq!(acc(&s) + rej(&s), acc(&frames) + rej(&frames));
    let _ = std::fs::remove_dir_all(&d);
}
