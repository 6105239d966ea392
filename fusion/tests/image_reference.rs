//! Fusion methods against independent numpy/scipy implementations
//! (`fixtures/image/make_image.py`, py_pansharpening formulas) and the shared golden checksums,
//! plus invariants that hold whatever the reference says.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::image_fusion::*;
use serde_json::Value;

fn load(name: &str) -> Value {
    let p = format!("{}/tests/fixtures/image/{name}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn plane(w: usize, h: usize, f: impl Fn(usize, usize) -> f64) -> Vec<f64> {
    (0..h)
        .flat_map(|i| (0..w).map(move |j| (i, j)))
        .map(|(i, j)| f(i, j))
        .collect()
}

/// (A, B, F) of a fixture set on the 0..255 scale, width, height.
fn inputs(set: &str) -> (Vec<f64>, Vec<f64>, Vec<f64>, usize, usize) {
    let (w, h) = if set == "golden" { (32, 24) } else { (53, 37) };
    let (a, b) = if set == "golden" {
        (
            plane(w, h, |i, j| {
                (127.5 + 100.0 * (i as f64 / 3.0).sin() * (j as f64 / 5.0).cos()).floor()
            }),
            plane(w, h, |i, j| {
                (255.0 * ((i * 32 + j) % 97) as f64 / 96.0).floor()
            }),
        )
    } else {
        (
            plane(w, h, |i, j| {
                ((i * 7919 + j * 104729 + ((i * j) % 13) * 31) % 256) as f64
            }),
            plane(w, h, |i, j| {
                (127.5 + 127.5 * (i as f64 / 4.0 + j as f64 / 7.0).sin()).floor()
            }),
        )
    };
    let k = if set == "golden" { 0.5 } else { 0.3 };
    let f = (0..w * h)
        .map(|p| (k * a[p] + (1.0 - k) * b[p]).floor())
        .collect();
    (a, b, f, w, h)
}

/// The fixture's MS = [A, B, F]/255 and PAN = (A+B)/2/255.
fn ms_pan(set: &str) -> (Raster, Vec<f64>) {
    let (a, b, f, w, h) = inputs(set);
    let s = |v: &[f64]| v.iter().map(|x| x / 255.0).collect::<Vec<_>>();
    let pan = (0..w * h).map(|p| (a[p] + b[p]) / 2.0 / 255.0).collect();
    (
        Raster::new(w, h, vec![s(&a), s(&b), s(&f)], "ms").unwrap(),
        pan,
    )
}

fn run(m: &str, ms: &Raster, pan: &[f64]) -> Raster {
    match m {
        "ihs" => ihs(ms, pan),
        "brovey" => brovey(ms, pan),
        "subtractive" => subtractive(ms, pan),
        "gs" => gram_schmidt(ms, pan),
        "pca" => pca(ms, pan),
        "hpf" => hpf(ms, pan, 5),
        "hybrid" => hybrid(ms, pan, &HybridParams::default()),
        _ => unreachable!(),
    }
    .unwrap()
}

fn close(name: &str, got: f64, want: f64, rel: f64) {
    let err = (got - want).abs() / want.abs().max(1e-12);
    assert!(
        err <= rel,
        "{name}: got {got:.17}, want {want:.17}, rel err {err:e}"
    );
}

fn check(name: &str, r: &Raster, want: &Value, rel: f64) {
    let (w, h, c) = (r.width(), r.height(), r.band_count());
    let n = (w * h * c) as f64;
    let mut sum = 0.0;
    let mut sum_sq = 0.0;
    let mut weighted = 0.0;
    for k in 0..c {
        for row in 0..h {
            for col in 0..w {
                let v = r.band(k)[row * w + col];
                sum += v;
                sum_sq += v * v;
                weighted += v * ((7 * row + 3 * col + k) % 11) as f64;
            }
        }
    }
    close(
        &format!("{name} mean"),
        sum / n,
        want["mean"].as_f64().unwrap(),
        rel,
    );
    close(
        &format!("{name} sum_sq"),
        sum_sq,
        want["sum_sq"].as_f64().unwrap(),
        rel,
    );
    if let Some(ws) = want.get("weighted_sum") {
        close(
            &format!("{name} weighted"),
            weighted,
            ws.as_f64().unwrap(),
            rel,
        );
        let last = &want["px_last"];
        for k in 0..c {
            close(
                &format!("{name} last[{k}]"),
                r.band(k)[w * h - 1],
                last[k].as_f64().unwrap(),
                rel,
            );
        }
    }
    for k in 0..c {
        close(
            &format!("{name} px[{k}]"),
            r.band(k)[5 * w + 7],
            want["px_5_7"][k].as_f64().unwrap(),
            rel,
        );
    }
}

#[test]
fn every_method_matches_numpy_reference() {
    let r = load("image_reference.json");
    for set in ["golden", "odd"] {
        let (ms, pan) = ms_pan(set);
        for m in ["ihs", "brovey", "subtractive", "gs", "pca", "hpf", "hybrid"] {
            check(
                &format!("{set}/{m}"),
                &run(m, &ms, &pan),
                &r[set]["fusion"][m],
                1e-10,
            );
        }
    }
}

#[test]
fn baselines_match_shared_golden_checksums() {
    let g = load("fusion_golden.json");
    let (ms, pan) = ms_pan("golden");
    for (m, key) in [
        ("ihs", "IHS"),
        ("brovey", "Brovey"),
        ("gs", "GS"),
        ("pca", "PCA"),
        ("hpf", "HPF"),
    ] {
        check(m, &run(m, &ms, &pan), &g["pansharpen_checksums"][key], 1e-9);
    }
}

#[test]
fn resize_matches_skimage_order1_edge() {
    let r = load("image_reference.json");
    let (a, _, _, w, h) = inputs("odd");
    for (oh, ow) in [(50usize, 80usize), (20, 30)] {
        let z = resize_bilinear(&a, w, h, ow, oh);
        let want = &r["resize"][format!("{oh}x{ow}")];
        close(
            "resize sum",
            z.iter().sum(),
            want["sum"].as_f64().unwrap(),
            1e-12,
        );
        close(
            "resize sum_sq",
            z.iter().map(|v| v * v).sum(),
            want["sum_sq"].as_f64().unwrap(),
            1e-12,
        );
        let px = [(0, 0), (3, 5), (oh - 1, ow - 1), (oh / 2, ow / 3)];
        for (i, (y, x)) in px.iter().enumerate() {
            let v = z[y * ow + x];
            assert!(
                (v - want["px"][i].as_f64().unwrap()).abs() < 1e-9,
                "px {i}: {v}"
            );
        }
    }
}

#[test]
fn hybrid_of_grey_image_with_itself_is_identity() {
    let (a, _, _, w, h) = inputs("odd");
    let a: Vec<f64> = a.iter().map(|v| v / 255.0).collect();
    let ms = Raster::new(w, h, vec![a.clone()], "a").unwrap();
    let out = hybrid(&ms, &a, &HybridParams::default()).unwrap();
    let maxerr = out
        .band(0)
        .iter()
        .zip(&a)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(maxerr < 1e-6, "max err {maxerr}");
}

#[test]
fn hybrid_keeps_colour_ratios_where_not_clipped() {
    let (ms, pan) = ms_pan("odd");
    let out = hybrid(&ms, &pan, &HybridParams::default()).unwrap();
    let mut checked = 0;
    for p in 0..ms.pixels() {
        let f: Vec<f64> = (0..3).map(|k| out.band(k)[p]).collect();
        let a: Vec<f64> = (0..3).map(|k| ms.band(k)[p]).collect();
        if f.iter().all(|v| *v > 1e-3 && *v < 0.999) && a.iter().all(|v| *v > 1e-3) {
            // F_k / F_0 == A_k / A_0 (Brovey colour retention)
            for k in 1..3 {
                assert!((f[k] / f[0] - a[k] / a[0]).abs() < 1e-9);
            }
            checked += 1;
        }
    }
    assert!(checked > 100, "only {checked} unclipped pixels");
}

#[test]
fn register_resamples_the_smaller_input_and_fuse_runs_every_method() {
    let (ms, _) = ms_pan("golden");
    let small = Raster::new(16, 12, vec![vec![0.5; 16 * 12]], "b").unwrap();
    let (a, b) = register(&ms, &small);
    assert_eq!((a.width(), a.height(), b.len()), (32, 24, 32 * 24));
    for m in Method::ALL {
        let f = fuse(m, &ms, &small).unwrap();
        assert_eq!((f.width(), f.height(), f.band_count()), (32, 24, 3));
        assert!(f.bands().iter().flatten().all(|v| (0.0..=1.0).contains(v)));
    }
    assert!(matches!(
        "wavelet".parse::<Method>(),
        Err(FusionError::UnknownMethod(_))
    ));
    assert!(hpf(&ms, &vec![0.0; 32 * 24], 4).is_err());
    assert!(ihs(&ms, &[0.0; 3]).is_err());
    assert!(Raster::new(0, 3, vec![vec![]], "x").is_err());
}

#[test]
fn compare_all_scores_every_method_without_nan() {
    use roadctx_fusion::image_fusion::compare::{bar_chart, compare_all, table};
    let (ms, pan) = ms_pan("odd");
    let b = Raster::new(ms.width(), ms.height(), vec![pan], "b").unwrap();
    let rows = compare_all(&ms, &b).unwrap();
    assert_eq!(rows.len(), Method::ALL.len());
    let t = table(&rows);
    assert!(
        t.lines().count() == 8 && t.contains("hybrid") && t.contains("PSNR_vifb_dB"),
        "{t}"
    );
    for r in &rows {
        assert!(
            r.metrics.sd.is_some() && r.metrics.cc.is_some(),
            "{:?}",
            r.method
        );
    }
    let js = serde_json::to_string(&rows).unwrap();
    assert!(!js.contains("NaN"));
    // the IHS row's metrics equal the metric report of the IHS output computed directly
    let direct = ihs(&ms, &b.to_grey()).unwrap();
    let sd_direct = roadctx_fusion::metrics::sd(&io::metric_plane(&direct)).unwrap();
    let ihs_row = rows.iter().find(|r| r.method == Method::Ihs).unwrap();
    assert!((ihs_row.metrics.sd.unwrap() - sd_direct).abs() < 1e-12);
    let img = bar_chart(&rows, 300, 100);
    assert_eq!((img.width(), img.height()), (300, 100));
}

#[test]
fn png_round_trip_keeps_8bit_values() {
    let dir = std::env::temp_dir().join(format!("roadctx-fusion-b-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (ms, _) = ms_pan("golden");
    let p = dir.join("ms.png");
    io::save(&ms, &p).unwrap();
    let back = io::load(&p).unwrap();
    assert_eq!(back.band_count(), 3);
    for k in 0..3 {
        for (x, y) in back.band(k).iter().zip(ms.band(k)) {
            assert!((x - y).abs() < 0.5 / 255.0 + 1e-12);
        }
    }
    let err = io::load(&dir.join("missing.png")).unwrap_err();
    assert!(err.to_string().contains("missing.png"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
