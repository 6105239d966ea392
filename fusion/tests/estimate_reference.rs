//! fusion::estimate against numpy / scipy / filterpy values in
//! `fixtures/estimate/estimate.json` (made by `fixtures/make_estimate.py`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers

use nalgebra::{DMatrix, DVector};
use roadctx_fusion::estimate::{
    covariance_intersection, wls, wls_batch, CiCriterion, Estimate, KalmanFilter, Measurement,
};
use serde_json::Value;

fn fixture() -> Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/estimate/estimate.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn mat(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

fn vec(v: &Value) -> DVector<f64> {
    let xs: Vec<f64> = serde_json::from_value(v.clone()).unwrap();
    DVector::from_vec(xs)
}

fn close_m(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64, what: &str) {
    assert_eq!(a.shape(), b.shape(), "{what}");
    for (x, y) in a.iter().zip(b.iter()) {
        assert!((x - y).abs() <= tol, "{what}: {a} vs {b}");
    }
}

fn close_v(a: &DVector<f64>, b: &DVector<f64>, tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b.iter()) {
        assert!((x - y).abs() <= tol, "{what}: {a} vs {b}");
    }
}

#[test]
fn wls_matches_numpy_and_the_exact_fractions() {
    let f = fixture();
    let w = &f["wls"];
    let e = wls(&mat(&w["Z"]), &mat(&w["R"]), &vec(&w["x"])).unwrap();
    close_v(&e.mean, &vec(&w["y_hat"]), 1e-12, "ŷ");
    close_m(&e.cov, &mat(&w["cov"]), 1e-12, "cov");
    // exact values of the worked example: 79/70, 137/70, [[3/7,-1/7],[-1/7,5/7]]
    assert!((e.mean[0] - 79.0 / 70.0).abs() < 1e-12);
    assert!((e.mean[1] - 137.0 / 70.0).abs() < 1e-12);
    assert!((e.cov[(0, 0)] - 3.0 / 7.0).abs() < 1e-12);
    assert!((e.cov[(0, 1)] + 1.0 / 7.0).abs() < 1e-12);
    assert!((e.cov[(1, 1)] - 5.0 / 7.0).abs() < 1e-12);
}

#[test]
fn wls_with_correlated_noise_matches_numpy() {
    let f = fixture();
    let w = &f["wls_full"];
    let e = wls(&mat(&w["Z"]), &mat(&w["R"]), &vec(&w["x"])).unwrap();
    close_v(&e.mean, &vec(&w["y_hat"]), 1e-12, "ŷ");
    close_m(&e.cov, &mat(&w["cov"]), 1e-12, "cov");
}

#[test]
fn batch_over_three_sensors_matches_numpy() {
    let f = fixture();
    let b = &f["batch"];
    let ms: Vec<Measurement> = b["sensors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| Measurement {
            z: mat(&s["Z"]),
            r: mat(&s["R"]),
            x: vec(&s["x"]),
        })
        .collect();
    let e = wls_batch(&ms).unwrap();
    close_v(&e.mean, &vec(&b["y_hat"]), 1e-12, "ŷ");
    close_m(&e.cov, &mat(&b["cov"]), 1e-12, "cov");
    // batch fusion is never less certain than the best single sensor
    let single = wls_batch(&ms[..1]).unwrap();
    assert!(e.cov.trace() < single.cov.trace());
}

#[test]
fn covariance_intersection_matches_scipy() {
    let f = fixture();
    let c = &f["ci"];
    let a = Estimate {
        mean: vec(&c["a"]),
        cov: mat(&c["Pa"]),
    };
    let b = Estimate {
        mean: vec(&c["b"]),
        cov: mat(&c["Pb"]),
    };
    for (key, crit, tol_w) in [
        ("trace", CiCriterion::Trace, 1e-7),
        ("det", CiCriterion::Determinant, 1e-7),
        ("fast", CiCriterion::Fast, 1e-15),
    ] {
        let r = covariance_intersection(&a, &b, crit).unwrap();
        let want = c[key]["omega"].as_f64().unwrap();
        assert!(
            (r.omega - want).abs() < tol_w,
            "{key}: ω {} vs {want}",
            r.omega
        );
        close_v(&r.estimate.mean, &vec(&c[key]["x"]), 1e-6, key);
        close_m(&r.estimate.cov, &mat(&c[key]["P"]), 1e-6, key);
    }
    // determinant criterion analytically 11/15 on this input
    let r = covariance_intersection(&a, &b, CiCriterion::Determinant).unwrap();
    assert!((r.omega - 11.0 / 15.0).abs() < 1e-7);
}

fn check_track(t: &Value, name: &str) {
    let dim = t["dim"].as_u64().unwrap() as usize;
    let mut kf = KalmanFilter::constant_velocity(
        dim,
        t["dt"].as_f64().unwrap(),
        t["q"].as_f64().unwrap(),
        t["r"].as_f64().unwrap(),
        t["p0"].as_f64().unwrap(),
    );
    let zs = t["zs"].as_array().unwrap();
    let steps = t["steps"].as_array().unwrap();
    assert_eq!(zs.len(), steps.len());
    for (i, (z, s)) in zs.iter().zip(steps).enumerate() {
        kf.predict();
        kf.update(&vec(z)).unwrap();
        close_v(&kf.x, &vec(&s["x"]), 1e-10, &format!("{name} step {i} x"));
        close_m(&kf.p, &mat(&s["P"]), 1e-10, &format!("{name} step {i} P"));
    }
}

#[test]
fn kalman_cv_1d_track_matches_filterpy() {
    check_track(&fixture()["kalman_cv_1d"], "1d");
}

#[test]
fn kalman_cv_2d_track_matches_filterpy() {
    check_track(&fixture()["kalman_cv_2d"], "2d");
}
