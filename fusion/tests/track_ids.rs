//! Object ids across frames against ground truth: a scripted scene (a track file, rain then
//! clear) through the default pipeline, its object ids scored with CLEAR-MOT against the
//! scene's KITTI labels, whose ids come from the track file. The tracker (constant-velocity
//! gating, coasting) must switch ids at most a few times, and far less than a tracker that
//! only joins a detection to a track seen in the previous frame within about 0.5 m and reports
//! every detection.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::pipeline::{run_scene, PipelineConfig};
use roadctx_fusion::synth::{write_scene, Context, SceneSpec, FIRST_LANE_Y_M, LANE_WIDTH_M};
use roadctx_fusion::track::{
    clear_mot, mot_ignored, scene_ground_truth, Labelled, MatchBy, TrackerConfig,
};
use std::fmt::Write as _;
use std::path::Path;

fn lane(k: f64) -> f64 {
    FIRST_LANE_Y_M + k * LANE_WIDTH_M
}

fn track_file(path: &Path, duration_s: f64) {
    let mut out = String::new();
    let mut t = 0.0;
    while t <= duration_s + 1e-9 {
        let mut put = |id: &str, class: &str, x: f64, y: f64| {
            let _ = writeln!(
                out,
                r#"{{"t_s":{t:.2},"id":"{id}","class":"{class}","x_m":{x:.3},"y_m":{y:.3}}}"#
            );
        };
        // away in lane 0; oncoming in lane 2 changing to lane 3 between 1 and 2 s; a van in
        // lane 1 braking to a stop; a pedestrian on the kerb
        put("car-a", "car", 9.0 + 9.0 * t, lane(0.0));
        let s = ((t - 1.0) / 1.0).clamp(0.0, 1.0);
        put(
            "car-b",
            "car",
            60.0 - 8.0 * t,
            lane(2.0) + LANE_WIDTH_M * s * s * (3.0 - 2.0 * s),
        );
        let xv = if t < 1.5 {
            14.0 + 6.0 * t
        } else {
            23.0 + 6.0 * (t - 1.5) - 3.0 * (t - 1.5).powi(2)
        };
        put("van-c", "van", xv.min(26.0), lane(1.0));
        put("ped-d", "pedestrian", 12.0 + 1.2 * t, lane(0.0) - 3.0);
        t += 0.5;
    }
    std::fs::write(path, out).unwrap();
}

/// CLEAR-MOT (IoU ≥ 0.5) of a pipeline run with `tracker` over the scene in `d`.
fn score(d: &Path, tracks: &Path, tracker: TrackerConfig) -> roadctx_fusion::track::MotSummary {
    let cfg = PipelineConfig {
        tracker,
        ..PipelineConfig::default()
    };
    let frames = run_scene(d, cfg, |_| {}).unwrap();
    let t_s: Vec<f64> = (0..frames.len()).map(|i| i as f64 * 0.1).collect();
    let gt = scene_ground_truth(d, tracks, &t_s).unwrap();
    let min_h = 25.0 * 0.4;
    let ignore = mot_ignored(&gt, min_h);
    let pairs: Vec<(Vec<Labelled>, Vec<Labelled>)> = gt
        .iter()
        .zip(&frames)
        .map(|(g, f)| {
            (
                g.iter()
                    .map(|o| Labelled {
                        id: o.id.clone(),
                        bbox: o.bbox,
                        xy_m: Some(o.xy_m),
                    })
                    .collect(),
                f.fused
                    .objects
                    .iter()
                    .map(|o| Labelled {
                        id: o.id.clone(),
                        bbox: o.bbox,
                        xy_m: Some(o.position_m),
                    })
                    .collect(),
            )
        })
        .collect();
    clear_mot(&pairs, &ignore, MatchBy::Iou(0.5)).summary
}

#[test]
fn ids_follow_the_scripted_road_users() {
    let d = std::env::temp_dir().join(format!("roadctx-track-ids-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let tracks = d.join("tracks.jsonl");
    track_file(&tracks, 3.0);
    let scene = d.join("scene");
    write_scene(
        &SceneSpec {
            contexts: vec![Context::Rain, Context::Clear],
            frames: 30,
            seed: 11,
            scale: 0.4,
            siren_from_frame: None,
            tracks: Some(tracks.clone()),
        },
        &scene,
    )
    .unwrap();
    let good = score(&scene, &tracks, TrackerConfig::default());
    let naive = score(
        &scene,
        &tracks,
        TrackerConfig {
            position_sigma_m: 0.1,
            accel_sigma_mps2: 0.1,
            initial_speed_sigma_mps: 0.1,
            max_coast_frames: 0,
            confirm_hits: 1,
            confirm_window: 1,
            ..TrackerConfig::default()
        },
    );
    eprintln!("tracker: {good:?}\nnaive:   {naive:?}");
    // the labels are matched at all (the scene and the labels agree)
    assert!(good.gt > 60, "{good:?}");
    assert!(good.matches as f64 >= 0.6 * good.gt as f64, "{good:?}");
    // measured (docs/notes/perception.md): 0 id switches, IDF1 0.72, MOTA 0.46 against the
    // naive tracker's 52, 0.10 and -0.22. A track is reported once confirmed (5 hits in 7
    // frames), so the first 4 of a road user's 30 frames carry no id and no track can be
    // covered by one id for >= 90 % of its frames: IDF1 scores the same thing, one id per
    // road user, without that cliff
    assert!(good.id_switches <= 2, "{good:?}");
    assert!(good.idf1 >= 0.7, "{good:?}");
    assert!(
        good.idf1 > naive.idf1 + 0.5,
        "tracker {good:?} vs naive {naive:?}"
    );
    assert!(
        good.mota > naive.mota + 0.5,
        "tracker {good:?} vs naive {naive:?}"
    );
    assert!(
        good.false_positives < naive.false_positives,
        "tracker {good:?} vs naive {naive:?}"
    );
    assert!(
        good.id_switches + good.fragmentations < naive.id_switches + naive.fragmentations,
        "tracker {good:?} vs naive {naive:?}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
