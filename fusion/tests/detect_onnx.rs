//! The ONNX path: tiny generated models (`scripts/make_tiny_onnx.py`) test the YOLOv5, YOLOv8
//! and Faster R-CNN decoders against detections decoded independently in numpy; the shipped
//! CenterNet model must find the bus and the pedestrians on `bus.jpg`; a corrupt model, a
//! wrong input shape and classes that do not fit give clear errors. Without ONNX Runtime (or
//! without `bus.jpg`) each test fails, naming the command that installs it (`scripts/test.sh`
//! runs both): a green run means the detector ran.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![cfg(feature = "onnx")]

use image::{Rgb, RgbImage};
use roadctx_fusion::detect::onnx::{find_runtime, OnnxDetector};
use roadctx_fusion::detect::{Detector, ObjectClass};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/onnx")
}

/// Fails `test` unless ONNX Runtime can be loaded.
fn require_runtime(test: &str) {
    if let Err(e) = find_runtime() {
        panic!(
            "{test}: {e}; export ORT_DYLIB_PATH=\"$(scripts/install_onnxruntime.sh)\" (scripts/test.sh does)"
        );
    }
}

fn check_against_expected(model: &str, key: &str) {
    let exp: Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("expected.json")).unwrap())
            .unwrap();
    let e = &exp[key];
    let (fw, fh) = (
        e["frame"][0].as_u64().unwrap() as u32,
        e["frame"][1].as_u64().unwrap() as u32,
    );
    let mut det = OnnxDetector::from_config_file(&fixtures().join(model)).unwrap();
    let img = RgbImage::from_pixel(fw, fh, Rgb([90, 120, 150]));
    let got = det.detect(&img).unwrap();
    let want = e["detections"].as_array().unwrap();
    assert_eq!(got.len(), want.len(), "{key}: {got:?}");
    for (g, w) in got.iter().zip(want) {
        let b: Vec<f64> = w["bbox"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let gb = [g.bbox.x1, g.bbox.y1, g.bbox.x2, g.bbox.y2];
        for k in 0..4 {
            assert!(
                (gb[k] - b[k]).abs() < 1e-4,
                "{key}: coord {k}: {} vs {}",
                gb[k],
                b[k]
            );
        }
        assert!(
            (g.score - w["score"].as_f64().unwrap()).abs() < 1e-6,
            "{key}: score {}",
            g.score
        );
        assert_eq!(g.source_class, w["class_index"].as_i64().unwrap(), "{key}");
    }
}

#[test]
fn yolov5_head_decodes_like_numpy() {
    require_runtime("yolov5_head_decodes_like_numpy");
    check_against_expected("yolov5_tiny.json", "yolov5");
}

#[test]
fn yolov8_head_decodes_like_numpy() {
    require_runtime("yolov8_head_decodes_like_numpy");
    check_against_expected("yolov8_tiny.json", "yolov8");
}

#[test]
fn faster_rcnn_outputs_decode_like_numpy_and_map_classes() {
    require_runtime("faster_rcnn_outputs_decode_like_numpy_and_map_classes");
    check_against_expected("frcnn_tiny.json", "frcnn");
    let mut det = OnnxDetector::from_config_file(&fixtures().join("frcnn_tiny.json")).unwrap();
    let got = det.detect(&RgbImage::new(80, 60)).unwrap();
    assert_eq!(got[0].class, Some(ObjectClass::Pedestrian));
    assert_eq!(got[1].class, Some(ObjectClass::Car));
}

#[test]
fn bad_models_and_configs_give_clear_errors() {
    require_runtime("bad_models_and_configs_give_clear_errors");
    let e = OnnxDetector::from_config_file(&fixtures().join("corrupt.json"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("corrupt.onnx") && e.contains("cannot load the model"),
        "{e}"
    );
    let e = OnnxDetector::from_config_file(&fixtures().join("wrong_shape.json"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("has shape [1, 3, 32, 64]") && e.contains("[1, 32, 64, 3]"),
        "{e}"
    );
    let mut d = OnnxDetector::from_config_file(&fixtures().join("wrong_classes.json")).unwrap();
    let e = d.detect(&RgbImage::new(100, 100)).unwrap_err().to_string();
    assert!(e.contains("does not fit") && e.contains("2 classes"), "{e}");
    let e = OnnxDetector::from_config_file(Path::new("no/such/config.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no/such/config.json"), "{e}");
}

#[test]
fn centernet_finds_the_bus_and_the_pedestrians_on_bus_jpg() {
    require_runtime("centernet_finds_the_bus_and_the_pedestrians_on_bus_jpg");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let img_path = root.join("fusion/tests/downloads/bus.jpg");
    assert!(
        img_path.is_file(),
        "`{}` is missing; scripts/fetch_test_image.sh fetches it (scripts/test.sh does)",
        img_path.display()
    );
    let img = roadctx_fusion::detect::load_rgb(&img_path).unwrap();
    let mut det =
        OnnxDetector::from_config_file(&root.join("models/centernet-mobilenetv3-coco.json"))
            .unwrap();
    let got = det.detect(&img).unwrap();
    // the model's known output on this photo (models/…PROVENANCE.md): 3 people and the bus
    let want = [
        (ObjectClass::Pedestrian, [45.0, 395.0, 223.0, 905.0]),
        (ObjectClass::Pedestrian, [684.0, 375.0, 810.0, 878.0]),
        (ObjectClass::Pedestrian, [223.0, 406.0, 342.0, 864.0]),
        (ObjectClass::Bus, [20.0, 226.0, 791.0, 758.0]),
    ];
    for (cls, b) in want {
        let gt = roadctx_fusion::boxes::BoxXyxy::new(b[0], b[1], b[2], b[3]);
        let best = got
            .iter()
            .filter(|d| d.class == Some(cls))
            .map(|d| {
                roadctx_fusion::boxes::iou(&d.bbox, &gt, roadctx_fusion::boxes::IouConvention::Coco)
            })
            .fold(0.0, f64::max);
        assert!(best > 0.9, "{cls} at {b:?}: best IoU {best}; got {got:#?}");
    }
}

/// The pipeline's camera branches with `CameraDetector::Onnx` run the configured model: the
/// camera branch's boxes are the model's on the left image, tagged with the branch; a missing
/// model config is an error naming it.
#[test]
fn pipeline_camera_branches_run_the_onnx_model() {
    use roadctx_fusion::gate::{Branch, Gate};
    use roadctx_fusion::pipeline::{CameraDetector, Pipeline, PipelineConfig, Scene};
    use roadctx_fusion::synth::{write_scene, Context, SceneSpec};
    require_runtime("pipeline_camera_branches_run_the_onnx_model");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("roadctx-onnx-pipe-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let spec = SceneSpec {
        contexts: vec![Context::Clear],
        frames: 1,
        seed: 4,
        scale: 0.5,
        ..SceneSpec::default()
    };
    write_scene(&spec, &dir).unwrap();
    // the shipped model with a low score threshold, so the rendered street gives it boxes
    let mut c: Value = serde_json::from_str(
        &std::fs::read_to_string(root.join("models/centernet-mobilenetv3-coco.json")).unwrap(),
    )
    .unwrap();
    c["model"] = root
        .join("models/centernet-mobilenetv3-coco.onnx")
        .display()
        .to_string()
        .into();
    c["score_threshold"] = 0.02.into();
    let model = dir.join("low-threshold.json");
    std::fs::write(&model, c.to_string()).unwrap();
    let scene = Scene::open(&dir).unwrap();
    let cfg = PipelineConfig {
        gate: Gate::Static(vec![Branch::Camera, Branch::CameraLidar, Branch::Lidar]),
        camera_detector: CameraDetector::Onnx,
        onnx_model: model.clone(),
        ..PipelineConfig::default()
    };
    let r = Pipeline::new(scene.clone(), cfg.clone()).frame(0).unwrap();
    let ran: Vec<Branch> = r.branch_outputs.iter().map(|b| b.0).collect();
    assert_eq!(ran, [Branch::Camera, Branch::CameraLidar, Branch::Lidar]);
    let left = roadctx_fusion::detect::load_rgb(&dir.join("image_2/000000.png")).unwrap();
    let mut direct = OnnxDetector::from_config_file(&model)
        .unwrap()
        .detect(&left)
        .unwrap();
    for d in &mut direct {
        d.branch = "camera".into();
    }
    let camera = &r.branch_outputs[0].1;
    assert!(
        !direct.is_empty(),
        "the model finds something on the rendered street"
    );
    assert_eq!(camera.len(), direct.len());
    for (a, b) in camera.iter().zip(&direct) {
        assert_eq!(a.bbox, b.bbox);
        assert_eq!(a.score, b.score);
        assert_eq!(a.class, b.class);
        assert_eq!(a.branch, b.branch);
    }
    assert!(r.branch_outputs[1]
        .1
        .iter()
        .all(|d| d.branch == "camera_lidar"));
    let missing = PipelineConfig {
        onnx_model: dir.join("no-such-model.json"),
        ..cfg
    };
    let e = Pipeline::new(scene, missing)
        .frame(0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no-such-model.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
