//! Box fusion against `ensemble-boxes` 1.0.9 on fixed inputs
//! (`fixtures/boxes/make_boxes.py` made `boxes_reference.json`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::boxes::{
    suppress, weighted_boxes_fusion, BoxXyxy, FusionInput, ScoredBox, Suppression, WbfConf,
    WbfParams,
};
use serde_json::Value;

fn fixture() -> Value {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/boxes/boxes_reference.json"
    );
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn input(case: &Value) -> FusionInput {
    let mut models = Vec::new();
    let boxes = case["boxes"].as_array().unwrap();
    for (m, mb) in boxes.iter().enumerate() {
        let mut v = Vec::new();
        for (i, b) in mb.as_array().unwrap().iter().enumerate() {
            let c: Vec<f64> = b
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            v.push(ScoredBox {
                bbox: BoxXyxy::new(c[0], c[1], c[2], c[3]),
                score: case["scores"][m][i].as_f64().unwrap(),
                label: case["labels"][m][i].as_i64().unwrap(),
            });
        }
        models.push(v);
    }
    let weights = case["weights"]
        .as_array()
        .map(|w| w.iter().map(|x| x.as_f64().unwrap()).collect());
    FusionInput {
        models,
        weights,
        clip_unit: true,
    }
}

fn compare(name: &str, got: &[ScoredBox], want: &Value, tol: f64) {
    let wb = want["boxes"].as_array().unwrap();
    assert_eq!(got.len(), wb.len(), "{name}: box count");
    for (i, g) in got.iter().enumerate() {
        let c: Vec<f64> = wb[i]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let gc = [g.bbox.x1, g.bbox.y1, g.bbox.x2, g.bbox.y2];
        for k in 0..4 {
            assert!(
                (gc[k] - c[k]).abs() <= tol,
                "{name}: box {i} coord {k}: {} vs {}",
                gc[k],
                c[k]
            );
        }
        let s = want["scores"][i].as_f64().unwrap();
        assert!(
            (g.score - s).abs() <= tol,
            "{name}: box {i} score {} vs {s}",
            g.score
        );
        assert_eq!(
            g.label,
            want["labels"][i].as_i64().unwrap(),
            "{name}: box {i} label"
        );
    }
}

#[test]
fn nms_and_soft_nms_equal_ensemble_boxes() {
    let f = fixture();
    for (ci, case) in f["cases"].as_array().unwrap().iter().enumerate() {
        let inp = input(case);
        let got = suppress(&inp, Suppression::Nms { iou_thr: 0.5 }).unwrap();
        compare(&format!("case {ci} nms"), &got, &case["nms"], 1e-12);
        let got = suppress(
            &inp,
            Suppression::SoftLinear {
                iou_thr: 0.3,
                score_thr: 0.2,
            },
        )
        .unwrap();
        compare(
            &format!("case {ci} soft linear"),
            &got,
            &case["soft_linear"],
            1e-12,
        );
        let got = suppress(
            &inp,
            Suppression::SoftGaussian {
                sigma: 0.5,
                score_thr: 0.2,
            },
        )
        .unwrap();
        compare(
            &format!("case {ci} soft gaussian"),
            &got,
            &case["soft_gaussian"],
            1e-12,
        );
    }
}

#[test]
fn wbf_equals_ensemble_boxes() {
    let f = fixture();
    for (ci, case) in f["cases"].as_array().unwrap().iter().enumerate() {
        let inp = input(case);
        for (key, conf) in [("wbf_avg", WbfConf::Avg), ("wbf_max", WbfConf::Max)] {
            let p = WbfParams {
                iou_thr: 0.55,
                skip_box_thr: 0.1,
                conf,
                allows_overflow: false,
            };
            let got = weighted_boxes_fusion(&inp, &p).unwrap();
            compare(&format!("case {ci} {key}"), &got, &case[key], 1e-9);
        }
    }
}

#[test]
fn wbf_fuses_overlapping_boxes_of_two_models_into_one() {
    let b = |x: f64, s: f64| ScoredBox {
        bbox: BoxXyxy::new(x, 0.1, x + 0.4, 0.5),
        score: s,
        label: 1,
    };
    let inp = FusionInput {
        models: vec![vec![b(0.10, 0.9)], vec![b(0.12, 0.6)]],
        weights: None,
        clip_unit: true,
    };
    let got = weighted_boxes_fusion(&inp, &WbfParams::default()).unwrap();
    assert_eq!(got.len(), 1);
    // score-weighted mean of x1: (0.9*0.10 + 0.6*0.12)/1.5
    assert!((got[0].bbox.x1 - (0.9 * 0.10 + 0.6 * 0.12) / 1.5).abs() < 1e-6);
    assert!((got[0].score - 0.75).abs() < 1e-6);
}
