//! ρ and its branches on bench scenes: only the selected branches run (a frame without its
//! right camera still runs every gate that does not pick the stereo branch), the LiDAR branch
//! finds the labelled vehicles near the sensor, and radar + LiDAR early fusion rejects the
//! flake clusters that LiDAR alone reports in snow.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns unwrap fixture I/O too

use roadctx_fusion::boxes::{iou, IouConvention};
use roadctx_fusion::gate::{run_branch, Branch, BranchInputs, Gate, GateTable};
use roadctx_fusion::pipeline::{Pipeline, PipelineConfig, Scene};
use roadctx_fusion::sensors::{camera, kitti, lidar, radar};
use roadctx_fusion::synth::{write_scene, Context, SceneSpec};
use std::path::PathBuf;

fn scene(name: &str, ctx: Context, frames: usize) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-gate-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    write_scene(
        &SceneSpec {
            contexts: vec![ctx],
            frames,
            seed: 11,
            scale: 0.5,
            ..SceneSpec::default()
        },
        &d,
    )
    .unwrap();
    d
}

#[test]
fn only_selected_branches_run() {
    let d = scene("sel", Context::Rain, 1);
    std::fs::remove_dir_all(d.join("image_3")).unwrap();
    let s = Scene::open(&d).unwrap();
    let cfg = PipelineConfig {
        gate: Gate::Static(vec![Branch::Radar, Branch::Lidar]),
        ..PipelineConfig::default()
    };
    let r = Pipeline::new(s.clone(), cfg).frame(0).unwrap();
    let ran: Vec<Branch> = r.branch_outputs.iter().map(|b| b.0).collect();
    assert_eq!(ran, vec![Branch::Radar, Branch::Lidar]);
    assert!(r
        .branch_outputs
        .iter()
        .all(|(b, v)| v.iter().all(|d| d.branch == b.name())));
    // the knowledge gate in rain never picks the stereo branch: no right camera needed
    let r = Pipeline::new(s.clone(), PipelineConfig::default())
        .frame(0)
        .unwrap();
    assert!(
        !r.selected.iter().any(|b| b.0 == Branch::Stereo),
        "{:?}",
        r.selected
    );
    // a gate that picks it has to read the right camera, which is gone
    let cfg = PipelineConfig {
        gate: Gate::Static(vec![Branch::Stereo]),
        ..PipelineConfig::default()
    };
    let e = Pipeline::new(s, cfg).frame(0).unwrap_err().to_string();
    assert!(e.contains("image_3"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}

fn inputs_of(d: &std::path::Path) -> (Scene, image::RgbImage, lidar::PointCloud, radar::PolarScan) {
    let s = Scene::open(d).unwrap();
    let l = camera::read_image(&d.join("image_2/000000.png"))
        .unwrap()
        .to_rgb8();
    let c = lidar::read_kitti_bin(&d.join("velodyne/000000.bin")).unwrap();
    let r = radar::read_polar(&d.join("radar/000000.png"), 0.175).unwrap();
    (s, l, c, r)
}

#[test]
fn lidar_branch_finds_near_vehicles() {
    let d = scene("lidar", Context::Clear, 1);
    let (s, l, c, r) = inputs_of(&d);
    let inp = BranchInputs {
        left: &l,
        right: None,
        cloud: Some(&c),
        radar: Some(&r),
        camera: &s.camera,
        ground_z: -1.73,
        stereo_bf: s.stereo_bf,
    };
    let dets = run_branch(Branch::Lidar, &inp).unwrap();
    let labels = kitti::read_labels(&d.join("label_2/000000.txt")).unwrap();
    let near: Vec<_> = labels
        .iter()
        .filter(|o| {
            o.location_m[2] < 30.0 && o.occluded == 0 && o.truncated < 0.1 && o.kind != "Pedestrian"
        })
        .collect();
    assert!(!near.is_empty());
    let found = near
        .iter()
        .filter(|o| {
            let b = roadctx_fusion::boxes::BoxXyxy::new(
                o.bbox_px[0],
                o.bbox_px[1],
                o.bbox_px[2],
                o.bbox_px[3],
            );
            dets.iter()
                .any(|d| iou(&d.bbox, &b, IouConvention::Coco) >= 0.5)
        })
        .count();
    assert!(
        found * 10 >= near.len() * 7,
        "found {found} of {} near objects: {dets:?}",
        near.len()
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn radar_confirms_lidar_clusters_in_snow() {
    let d = scene("snow", Context::Snow, 1);
    let (s, l, c, r) = inputs_of(&d);
    let inp = BranchInputs {
        left: &l,
        right: None,
        cloud: Some(&c),
        radar: Some(&r),
        camera: &s.camera,
        ground_z: -1.73,
        stereo_bf: s.stereo_bf,
    };
    let lidar_only = run_branch(Branch::Lidar, &inp).unwrap();
    let fused = run_branch(Branch::RadarLidar, &inp).unwrap();
    assert!(
        fused.len() < lidar_only.len(),
        "radar+lidar {} vs lidar {}",
        fused.len(),
        lidar_only.len()
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn knowledge_and_learned_gates_pick_k() {
    let g = Gate::Table {
        table: GateTable::knowledge(),
        k: 2,
    };
    assert_eq!(g.select(Context::Night).len(), 2);
    assert_eq!(
        Gate::Static(vec![Branch::Camera]).select(Context::Fog),
        vec![(Branch::Camera, 1.0)]
    );
}
