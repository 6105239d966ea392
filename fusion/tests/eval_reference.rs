//! COCO and VOC evaluation against pycocotools 2.0.11 and py-faster-rcnn's `voc_eval` logic
//! (`scripts/eval_reference.py` wrote the `*_expected.json` fixtures), to 1e-9, on data with
//! score ties, crowd boxes, `area` fields unlike `w·h` and a category without ground truth.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::eval::{coco, load_coco_dets, load_coco_gt, voc};
use serde_json::Value;
use std::path::PathBuf;

const TOL: f64 = 1e-9;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/eval")
}

fn expected(case: &str) -> Value {
    let t = std::fs::read_to_string(dir().join(format!("{case}_expected.json"))).unwrap();
    serde_json::from_str(&t).unwrap()
}

fn load(
    case: &str,
) -> (
    roadctx_fusion::eval::GroundTruth,
    Vec<roadctx_fusion::eval::DetBox>,
) {
    let gt = load_coco_gt(&dir().join(format!("{case}_gt.json"))).unwrap();
    let dets = load_coco_dets(&dir().join(format!("{case}_dets.json")), &gt).unwrap();
    (gt, dets)
}

const CASES: [&str; 4] = ["toy", "ties", "mixed", "dense"];

#[test]
fn coco_stats_equal_pycocotools() {
    for case in CASES {
        let (gt, dets) = load(case);
        let e = coco::evaluate(&gt, &dets, &coco::CocoParams::default());
        let want = expected(case);
        let stats = want["coco"]["stats"].as_array().unwrap();
        for (i, s) in stats.iter().enumerate() {
            let s = s.as_f64().unwrap();
            assert!(
                (e.stats[i] - s).abs() <= TOL,
                "{case}: stats[{i}] ({}) = {} but pycocotools says {s}",
                coco::STAT_NAMES[i],
                e.stats[i]
            );
        }
        for (k, cat) in e.cat_ids.iter().enumerate() {
            let w = want["coco"]["ap50_per_class"][cat.to_string()]
                .as_f64()
                .unwrap();
            assert!(
                (e.ap_at(0, k) - w).abs() <= TOL,
                "{case}: AP50 of class {cat}: {} vs {w}",
                e.ap_at(0, k)
            );
        }
        let apiou = want["coco"]["ap_vs_iou"].as_array().unwrap();
        for (t, (_, ap)) in e.ap_vs_iou().iter().enumerate() {
            let w = apiou[t].as_f64().unwrap();
            assert!(
                (ap - w).abs() <= TOL,
                "{case}: AP at IoU index {t}: {ap} vs {w}"
            );
        }
    }
}

#[test]
fn toy_matches_the_reference_note_golden_values() {
    let (gt, dets) = load("toy");
    let e = coco::evaluate(&gt, &dets, &coco::CocoParams::default());
    assert!((e.stats[0] - 0.6542079207920792).abs() <= TOL);
    assert!((e.stats[1] - 0.9579207920792079).abs() <= TOL);
    assert!((e.stats[8] - 0.6833333333333333).abs() <= TOL);
    assert_eq!(e.stats[5], -1.0);
}

#[test]
fn voc_ap_equals_voc_eval() {
    for case in CASES {
        let (gt, dets) = load(case);
        let want = expected(case);
        for (key, metric) in [
            ("voc07", voc::VocMetric::Voc07),
            ("voc", voc::VocMetric::AllPoint),
        ] {
            for c in voc::evaluate(&gt, &dets, 0.5, metric) {
                let w = &want[key][c.category_id.to_string()];
                match (c.ap, w.as_f64()) {
                    (Some(a), Some(b)) => {
                        assert!(
                            (a - b).abs() <= TOL,
                            "{case} {key} class {}: {a} vs {b}",
                            c.category_id
                        )
                    }
                    (None, None) => {}
                    (a, b) => panic!("{case} {key} class {}: {a:?} vs {b:?}", c.category_id),
                }
            }
        }
    }
}

#[test]
fn detections_on_unknown_images_and_bad_json_are_clear_errors() {
    let gt = load_coco_gt(&dir().join("toy_gt.json")).unwrap();
    let p = std::path::Path::new("dets.json");
    let e = roadctx_fusion::eval::parse_coco_dets(
        r#"[{"image_id": 9, "category_id": 1, "bbox": [0,0,1,1], "score": 0.5}]"#,
        p,
        &gt,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("image `9`") && e.contains("dets.json"), "{e}");
    let e =
        roadctx_fusion::eval::parse_coco_dets("[{\"image_id\": 1,\n \"bbox\": [0,0,1,1]}]", p, &gt)
            .unwrap_err()
            .to_string();
    assert!(e.contains("line 2") && e.contains("category_id"), "{e}");
    let e = roadctx_fusion::eval::parse_coco_gt("{\"images\": [], \"annotations\": [{\"id\":1,\"image_id\":1,\"category_id\":1,\"bbox\":[0,0,-1,1]}]}", p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("annotation 0") && e.contains("w, h >= 0"), "{e}");
}
