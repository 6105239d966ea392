//! Multi-channel audio fusion and the siren context signal on the project's synthesised
//! test sounds (`fixtures/audio/make_audio.py`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_fusion::audio::io;
use roadctx_fusion::audio::quality::{channel_quality, detect_siren, fuse_channels, QualityLimits};
use roadctx_fusion::audio::AudioError;
use std::path::PathBuf;

fn wav(name: &str) -> Vec<f64> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/audio")
        .join(name);
    io::load(&p).unwrap().channels.remove(0)
}

#[test]
fn quality_flags_clipping_dropouts_and_silence() {
    let l = QualityLimits::default();
    let good = channel_quality(&wav("siren.wav"), 16000, 0, &l);
    assert!(good.accepted, "{:?}", good.reasons);
    let clipped = channel_quality(&wav("siren_clipped.wav"), 16000, 1, &l);
    assert!(
        !clipped.accepted && clipped.clipped_fraction > 0.1,
        "{clipped:?}"
    );
    let drop = channel_quality(&wav("siren_dropout.wav"), 16000, 2, &l);
    assert!(
        !drop.accepted && (drop.dropout_fraction - 0.5 / 1.5).abs() < 0.01,
        "{drop:?}"
    );
    let silent = channel_quality(&wav("silence.wav"), 16000, 3, &l);
    assert!(!silent.accepted && silent.reasons.iter().any(|r| r == "silent"));
    let noise = channel_quality(&wav("noise.wav"), 16000, 4, &l);
    assert!(noise.snr_db < 3.0 && !noise.accepted, "{noise:?}");
}

#[test]
fn fusion_rejects_bad_channels_and_weights_by_snr() {
    let chans = vec![
        (16000, wav("siren.wav")),
        (16000, wav("siren_noisy.wav")),
        (16000, wav("siren_clipped.wav")),
    ];
    let f = fuse_channels(&chans, &QualityLimits::default()).unwrap();
    let w: Vec<f64> = f.channels.iter().map(|c| c.weight).collect();
    assert_eq!(w[2], 0.0);
    assert!(w[0] > w[1] && w[1] > 0.0, "{w:?}");
    assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    // the fused sample is exactly the weighted mean of the accepted channels
    for t in [0, 1234, 20000] {
        let want = w[0] * chans[0].1[t] + w[1] * chans[1].1[t];
        assert!((f.samples[t] - want).abs() < 1e-15);
    }
}

#[test]
fn fusion_errors_when_nothing_is_usable_or_rates_differ() {
    let l = QualityLimits::default();
    let e = fuse_channels(
        &[
            (16000, wav("silence.wav")),
            (16000, wav("siren_clipped.wav")),
        ],
        &l,
    )
    .unwrap_err();
    assert!(matches!(e, AudioError::NoUsableChannel(_)));
    assert!(e.to_string().contains("channel 0: silent"), "{e}");
    let e = fuse_channels(&[(16000, vec![0.1; 100]), (8000, vec![0.1; 100])], &l).unwrap_err();
    assert!(matches!(e, AudioError::RateMismatch { channel: 1, .. }));
}

#[test]
fn siren_signal_separates_siren_from_tone_and_noise() {
    let s = detect_siren(&wav("siren.wav"), 16000).unwrap();
    assert!(s.present && s.confidence > 0.8, "{s:?}");
    assert!(s.median_peak_hz > 700.0 && s.median_peak_hz < 1500.0);
    let noisy = detect_siren(&wav("siren_noisy.wav"), 16000).unwrap();
    assert!(noisy.present, "{noisy:?}");
    let tone = detect_siren(&wav("tone440.wav"), 16000).unwrap();
    assert!(!tone.present && tone.confidence < 0.2, "{tone:?}");
    let noise = detect_siren(&wav("noise.wav"), 16000).unwrap();
    assert!(!noise.present && noise.confidence < 0.2, "{noise:?}");
    let silence = detect_siren(&wav("silence.wav"), 16000).unwrap();
    assert!(!silence.present && silence.confidence == 0.0);
    assert!(detect_siren(&[0.0; 10], 16000).is_err());
}
