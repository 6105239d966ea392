//! Metrics against numpy / scikit-image references (`fixtures/image/make_image.py`) and the
//! shared golden values, on closed-form inputs rebuilt here.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::metrics::*;
use serde_json::Value;

fn load(name: &str) -> Value {
    let p = format!("{}/tests/fixtures/image/{name}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn inputs(set: &str) -> (Plane, Plane, Plane) {
    if set == "golden" {
        let a = Plane::from_fn(32, 24, |i, j| {
            (127.5 + 100.0 * (i as f64 / 3.0).sin() * (j as f64 / 5.0).cos()).floor()
        });
        let b = Plane::from_fn(32, 24, |i, j| {
            (255.0 * ((i * 32 + j) % 97) as f64 / 96.0).floor()
        });
        let f = Plane::from_fn(32, 24, |i, j| (0.5 * a.at(i, j) + 0.5 * b.at(i, j)).floor());
        (a, b, f)
    } else {
        let a = Plane::from_fn(53, 37, |i, j| {
            ((i * 7919 + j * 104729 + ((i * j) % 13) * 31) % 256) as f64
        });
        let b = Plane::from_fn(53, 37, |i, j| {
            (127.5 + 127.5 * (i as f64 / 4.0 + j as f64 / 7.0).sin()).floor()
        });
        let f = Plane::from_fn(53, 37, |i, j| (0.3 * a.at(i, j) + 0.7 * b.at(i, j)).floor());
        (a, b, f)
    }
}

fn close(name: &str, got: f64, want: f64, rel: f64) {
    let err = (got - want).abs() / want.abs().max(1e-300);
    assert!(
        err <= rel,
        "{name}: got {got:.17}, want {want:.17}, rel err {err:e} > {rel:e}"
    );
}

#[test]
fn metrics_match_numpy_skimage_on_both_sets() {
    let r = load("image_reference.json");
    for set in ["golden", "odd"] {
        let m = &r[set]["metrics"];
        let (a, b, f) = inputs(set);
        let want = |k: &str| m[k].as_f64().unwrap();
        let t = 1e-12;
        close(&format!("{set} sd"), sd(&f).unwrap(), want("sd"), t);
        close(
            &format!("{set} ag_vifb"),
            ag(&f, AgConvention::Vifb).unwrap(),
            want("ag_vifb"),
            t,
        );
        close(
            &format!("{set} ag_cddfuse"),
            ag(&f, AgConvention::CddFuse).unwrap(),
            want("ag_cddfuse"),
            t,
        );
        close(
            &format!("{set} sf_vifb"),
            sf(&f, SfConvention::Vifb).unwrap(),
            want("sf_vifb"),
            t,
        );
        close(
            &format!("{set} sf_cddfuse"),
            sf(&f, SfConvention::CddFuse).unwrap(),
            want("sf_cddfuse"),
            t,
        );
        close(
            &format!("{set} en_floor"),
            en(&f, EnBinning::Floor).unwrap(),
            want("en_floor"),
            t,
        );
        close(
            &format!("{set} en_round"),
            en(&f, EnBinning::Round).unwrap(),
            want("en_round"),
            t,
        );
        close(
            &format!("{set} mi"),
            mi(&a, &b, &f).unwrap(),
            want("mi_vifb"),
            1e-10,
        );
        close(&format!("{set} cc"), cc(&a, &b, &f).unwrap(), want("cc"), t);
        let p = |c| psnr(&a, &b, &f, c).unwrap();
        close(
            &format!("{set} psnr std"),
            p(PsnrConvention::Standard { peak: 255.0 }),
            want("psnr_standard"),
            t,
        );
        close(
            &format!("{set} psnr vifb"),
            p(PsnrConvention::Vifb),
            want("psnr_vifb"),
            t,
        );
        close(
            &format!("{set} psnr cdd"),
            p(PsnrConvention::CddFuse),
            want("psnr_cddfuse"),
            t,
        );
        let (au, bu, fu) = (
            a.scaled(1.0 / 255.0),
            b.scaled(1.0 / 255.0),
            f.scaled(1.0 / 255.0),
        );
        close(
            &format!("{set} psnr vifb unit"),
            psnr(&au, &bu, &fu, PsnrConvention::Vifb).unwrap(),
            want("psnr_vifb_unit"),
            t,
        );
        close(
            &format!("{set} rmse"),
            rmse_vifb(&a, &b, &f).unwrap(),
            want("rmse_vifb"),
            t,
        );
        close(
            &format!("{set} ssim gauss"),
            ssim(&a, &b, &f, SsimWindow::Gaussian, 255.0).unwrap(),
            want("ssim_gaussian"),
            t,
        );
        close(
            &format!("{set} ssim uniform"),
            ssim(&a, &b, &f, SsimWindow::Uniform7, 255.0).unwrap(),
            want("ssim_uniform7"),
            t,
        );
    }
}

#[test]
fn metrics_match_shared_golden_values() {
    let g = load("fusion_golden.json");
    let m = &g["image_metrics"];
    let (a, b, f) = inputs("golden");
    let want = |k: &str| m[k].as_f64().unwrap();
    close("SD", sd(&f).unwrap(), want("SD_vifb"), 1e-12);
    close(
        "AG",
        ag(&f, AgConvention::Vifb).unwrap(),
        want("AG_vifb"),
        1e-12,
    );
    close(
        "SF",
        sf(&f, SfConvention::Vifb).unwrap(),
        want("SF_vifb"),
        1e-12,
    );
    close(
        "EN",
        en(&f, EnBinning::Floor).unwrap(),
        want("EN_vifb"),
        1e-12,
    );
    close("MI", mi(&a, &b, &f).unwrap(), want("MI_vifb"), 1e-10);
    close("CC", cc(&a, &b, &f).unwrap(), want("CC"), 1e-10);
    let p = psnr(&a, &b, &f, PsnrConvention::Standard { peak: 255.0 }).unwrap();
    assert!((p - want("PSNR_standard_peak255")).abs() < 1e-9);
    assert!((psnr(&a, &b, &f, PsnrConvention::Vifb).unwrap() - want("PSNR_vifb")).abs() < 1e-9);
    assert!(
        (ssim(&a, &b, &f, SsimWindow::Gaussian, 255.0).unwrap() - want("SSIM_gaussian_sum")).abs()
            < 1e-6
    );
    assert!(
        (ssim(&a, &b, &f, SsimWindow::Uniform7, 255.0).unwrap() - want("SSIM_skimage_sum")).abs()
            < 1e-6
    );
}

#[test]
fn report_json_has_no_nan_on_degenerate_inputs() {
    let c = Plane::from_fn(20, 20, |_, _| 128.0);
    let rep = MetricReport::compute(&c, &c, &c).unwrap();
    assert_eq!(rep.sd, Some(0.0));
    assert_eq!(rep.cc, None);
    assert_eq!(rep.psnr_standard_db, None);
    assert_eq!(rep.en_bits, Some(0.0));
    let js = serde_json::to_string(&rep).unwrap();
    assert!(!js.contains("NaN") && !js.contains("inf"), "{js}");
    // too small for the SSIM window: null with a note, not a panic
    let tiny = Plane::from_fn(3, 3, |r, c| (r * 3 + c) as f64);
    let rep = MetricReport::compute(&tiny, &tiny, &tiny).unwrap();
    assert_eq!(rep.ssim_gaussian, None);
    assert!(rep.notes.iter().any(|n| n.contains("ssim")));
}
