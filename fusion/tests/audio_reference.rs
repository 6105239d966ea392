//! CWT, MFCC and spectral features against PyWavelets, librosa and python_speech_features
//! (`fixtures/audio/make_audio.py`) and the shared golden values.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::audio::cwt::{cwt_morl, cwt_morl_naive};
use roadctx_fusion::audio::mfcc::{LibrosaMfcc, PsfMfcc};
use roadctx_fusion::audio::spectrum::{dominant_frequency_hz, energy};
use roadctx_fusion::audio::{io, AudioError};
use serde_json::Value;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn json(name: &str) -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixture(name)).unwrap()).unwrap()
}

fn wav(name: &str) -> Vec<f64> {
    let c = io::load(&fixture(&format!("audio/{name}"))).unwrap();
    assert_eq!(c.sample_rate_hz, 16000);
    c.channels.into_iter().next().unwrap()
}

fn vec_f64(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// The shared golden signal: 0.5 sin(2π 440 n/8000) + 0.25 sin(2π 1250 n/8000), n < 4000.
fn golden_signal() -> Vec<f64> {
    let pi = std::f64::consts::PI;
    (0..4000)
        .map(|n| {
            let n = n as f64;
            0.5 * (2.0 * pi * 440.0 * n / 8000.0).sin()
                + 0.25 * (2.0 * pi * 1250.0 * n / 8000.0).sin()
        })
        .collect()
}

#[test]
fn cwt_matches_shared_golden() {
    let g = json("image/fusion_golden.json");
    let c = &g["cwt_morl"];
    let y = golden_signal();
    let out = cwt_morl(&y[..256], &[1.0, 2.0, 4.0, 8.0, 16.0], 1.0 / 8000.0).unwrap();
    assert_eq!(out.freqs_hz, vec_f64(&c["freqs_hz"]));
    for (s, want) in vec_f64(&c["coef_row_energy"]).iter().enumerate() {
        let e: f64 = out.coefs[s].iter().map(|v| v * v).sum();
        assert!(
            (e - want).abs() <= 1e-10 * want.max(1.0),
            "row {s}: {e} vs {want}"
        );
    }
    let col: Vec<f64> = out.coefs.iter().map(|r| r[100]).collect();
    assert!(max_abs_diff(&col, &vec_f64(&c["coef_4_100"])) < 1e-10);
}

#[test]
fn cwt_matches_pywavelets_on_siren_both_paths() {
    let r = json("audio/audio_reference.json");
    let c = &r["cwt"];
    let x = wav("siren.wav");
    let scales = vec_f64(&c["scales"]);
    let cols: Vec<usize> = c["cols"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    for out in [
        cwt_morl(&x[..2000], &scales, 1.0 / 16000.0).unwrap(),
        cwt_morl_naive(&x[..2000], &scales, 1.0 / 16000.0).unwrap(),
    ] {
        let f = vec_f64(&c["freqs_hz"]);
        assert!(max_abs_diff(&out.freqs_hz, &f) < 1e-9);
        for (s, want) in vec_f64(&c["row_energy"]).iter().enumerate() {
            let e: f64 = out.coefs[s].iter().map(|v| v * v).sum();
            assert!(
                (e - want).abs() <= 1e-10 * want.max(1.0),
                "scale {}: {e} vs {want}",
                scales[s]
            );
        }
        for (ci, &col) in cols.iter().enumerate() {
            let got: Vec<f64> = out.coefs.iter().map(|row| row[col]).collect();
            let want = vec_f64(&c["coef_cols"][ci]);
            let d = max_abs_diff(&got, &want);
            assert!(d < 1e-10, "column {col}: max diff {d:e}");
        }
    }
}

#[test]
fn mfcc_librosa_and_psf_match_shared_golden() {
    let g = json("image/fusion_golden.json");
    let m = &g["mfcc"];
    let y = golden_signal();
    let lib = LibrosaMfcc {
        sample_rate_hz: 8000.0,
        n_mfcc: 13,
        n_fft: 512,
        hop: 160,
        n_mels: 26,
        ..LibrosaMfcc::default()
    };
    let out = lib.compute(&y).unwrap();
    assert_eq!(out.len(), 26);
    let d = max_abs_diff(&out[10], &vec_f64(&m["librosa_frame10"]));
    assert!(d < 1e-9, "librosa frame 10: {d:e}");
    let htk = LibrosaMfcc {
        htk: true,
        lifter: 22.0,
        ..lib.clone()
    };
    let d = max_abs_diff(
        &htk.compute(&y).unwrap()[10],
        &vec_f64(&m["librosa_htk_lifter22_frame10"]),
    );
    assert!(d < 1e-9, "librosa htk frame 10: {d:e}");
    let psf = PsfMfcc {
        sample_rate_hz: 8000.0,
        ..PsfMfcc::default()
    };
    let out = psf.compute(&y).unwrap();
    assert_eq!((out.len(), out[0].len()), (49, 13));
    let d = max_abs_diff(&out[10], &vec_f64(&m["psf_frame10"]));
    assert!(d < 1e-8, "psf frame 10: {d:e}");
    assert!((energy(&y) - m["energy_sum_sq"].as_f64().unwrap()).abs() < 1e-9);
    assert_eq!(dominant_frequency_hz(&y, 8000.0).unwrap(), 440.0);
}

/// librosa rounds its mel filter bank to float32 and so does our librosa mode, so the two agree
/// to about 1e-12 (measured), far inside the 1e-4 the reference notes allow; 1e-9 is the bound.
fn check_frames(name: &str, got: &[Vec<f64>], want: &Value, tol: f64) {
    let shape = vec_f64(&want["shape"]);
    assert_eq!(
        (got.len(), got[0].len()),
        (shape[0] as usize, shape[1] as usize),
        "{name} shape"
    );
    for (k, v) in want["frames"].as_object().unwrap() {
        let i: usize = k.parse().unwrap();
        let d = max_abs_diff(&got[i], &vec_f64(v));
        eprintln!("{name} frame {i}: max abs diff {d:e} (tolerance {tol:e})");
        assert!(d < tol, "{name} frame {i}: max diff {d:e}");
    }
}

#[test]
fn mfcc_matches_librosa_and_psf_on_siren() {
    let r = json("audio/audio_reference.json");
    let m = &r["mfcc"];
    let x = wav("siren.wav");
    let lib = LibrosaMfcc {
        sample_rate_hz: 16000.0,
        ..LibrosaMfcc::default()
    };
    check_frames(
        "librosa default",
        &lib.compute(&x).unwrap(),
        &m["librosa_default"],
        1e-9,
    );
    let htk = LibrosaMfcc {
        sample_rate_hz: 16000.0,
        n_mfcc: 13,
        n_fft: 512,
        hop: 160,
        n_mels: 40,
        htk: true,
        lifter: 22.0,
        fmin_hz: 50.0,
        fmax_hz: Some(7000.0),
        top_db: Some(80.0),
    };
    check_frames(
        "librosa htk",
        &htk.compute(&x).unwrap(),
        &m["librosa_htk"],
        1e-9,
    );
    check_frames(
        "psf default",
        &PsfMfcc::default().compute(&x).unwrap(),
        &m["psf_default"],
        1e-8,
    );
    let custom = PsfMfcc {
        winlen_s: 0.032,
        winstep_s: 0.016,
        numcep: 20,
        nfilt: 40,
        nfft: 512,
        preemph: 0.0,
        ceplifter: 0.0,
        append_energy: false,
        lowfreq_hz: 100.0,
        highfreq_hz: Some(6000.0),
        ..PsfMfcc::default()
    };
    check_frames(
        "psf custom",
        &custom.compute(&x).unwrap(),
        &m["psf_custom"],
        1e-8,
    );
}

#[test]
fn energy_and_dominant_frequency_match_numpy() {
    let r = json("audio/audio_reference.json");
    for (name, want) in r["features"].as_object().unwrap() {
        let x = wav(name);
        let e = want["energy"].as_f64().unwrap();
        assert!(
            (energy(&x) - e).abs() <= 1e-12 * e.max(1.0),
            "{name} energy"
        );
        // serde_json's default float parser may be 1 ulp off, so not `==`
        let f = want["dominant_hz"].as_f64().unwrap();
        assert!(
            (dominant_frequency_hz(&x, 16000.0).unwrap() - f).abs() <= 1e-12 * f.max(1.0),
            "{name}"
        );
    }
}

#[test]
fn bad_audio_inputs_are_errors() {
    assert!(matches!(
        LibrosaMfcc::default().compute(&[]),
        Err(AudioError::TooShort { .. })
    ));
    assert!(matches!(
        PsfMfcc::default().compute(&[]),
        Err(AudioError::TooShort { .. })
    ));
    assert!(dominant_frequency_hz(&[], 16000.0).is_err());
    let missing = io::load(&fixture("audio/does_not_exist.wav")).unwrap_err();
    assert!(
        missing.to_string().contains("does_not_exist.wav"),
        "{missing}"
    );
    // silence gives finite MFCCs (log floors), not NaN
    let out = LibrosaMfcc::default().compute(&vec![0.0; 4000]).unwrap();
    assert!(out.iter().flatten().all(|v| v.is_finite()));
    let out = PsfMfcc::default().compute(&vec![0.0; 4000]).unwrap();
    assert!(out.iter().flatten().all(|v| v.is_finite()));
}
