//! Multi-microphone fusion: per-channel quality, rejection of distorted channels, weighted
//! combination, and the siren-present context signal.
//!
//! Quality of one channel (documented estimators, not a standard):
//! - **SNR**: the larger of two estimates, each of which underestimates only in its own
//!   failure case. *Temporal*: 20 ms frames, `10·log10(P90/P10 − 1)` of the frame
//!   mean-square powers (loud frames against the pauses; low for a continuous sound).
//!   *Spectral*: per 512-point Hann STFT frame the noise power is `median(bin power)/ln 2`
//!   times the number of bins (the median of white noise's exponential bin powers is
//!   `ln 2` of their mean), the signal is the rest; low for broadband signals. The result is
//!   clamped to ±60 dB, also when the noise estimate is exactly zero;
//! - **clipping**: fraction of samples with `|x| ≥ 0.999` of full scale;
//! - **dropouts**: fraction of samples inside runs of exact zeros longer than 5 ms.
//!
//! A channel is rejected when it is silent, clips more than 1 % of samples, drops out more
//! than 5 %, or has an SNR under 3 dB. Accepted channels are combined with weights
//! proportional to their linear SNR, the inverse-noise-variance (BLUE) weights for
//! `x_i = s + n_i` with a common signal.

use super::spectrum::power_spectrogram;
use super::AudioError;
use serde::Serialize;

/// SNR cap, dB.
pub const SNR_CAP_DB: f64 = 60.0;

/// Rejection thresholds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QualityLimits {
    /// Reject above this clipped fraction.
    pub max_clipped_fraction: f64,
    /// Reject above this dropout fraction.
    pub max_dropout_fraction: f64,
    /// Reject under this SNR, dB.
    pub min_snr_db: f64,
}

impl Default for QualityLimits {
    fn default() -> Self {
        Self {
            max_clipped_fraction: 0.01,
            max_dropout_fraction: 0.05,
            min_snr_db: 3.0,
        }
    }
}

/// Quality of one channel and whether fusion uses it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelQuality {
    /// Channel index in input order.
    pub channel: usize,
    /// RMS level, full scale = 1.
    pub rms: f64,
    /// Estimated SNR, dB (capped at [`SNR_CAP_DB`]).
    pub snr_db: f64,
    /// Fraction of clipped samples.
    pub clipped_fraction: f64,
    /// Fraction of samples in dropouts.
    pub dropout_fraction: f64,
    /// Whether the channel is used.
    pub accepted: bool,
    /// Why it was rejected (empty when accepted).
    pub reasons: Vec<String>,
    /// Normalised fusion weight (0 when rejected).
    pub weight: f64,
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    // linear interpolation between closest ranks (numpy's default)
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn ratio_db(signal: f64, noise: f64) -> f64 {
    if signal <= 0.0 {
        -SNR_CAP_DB
    } else if noise <= 0.0 {
        SNR_CAP_DB
    } else {
        (10.0 * (signal / noise).log10()).clamp(-SNR_CAP_DB, SNR_CAP_DB)
    }
}

fn temporal_snr_db(x: &[f64], sample_rate_hz: u32) -> f64 {
    let frame = ((sample_rate_hz as usize) / 50).max(1);
    let mut powers: Vec<f64> = x
        .chunks(frame)
        .map(|c| c.iter().map(|v| v * v).sum::<f64>() / c.len() as f64)
        .collect();
    if powers.is_empty() {
        return -SNR_CAP_DB;
    }
    powers.sort_by(f64::total_cmp);
    let (lo, hi) = (percentile(&powers, 0.1), percentile(&powers, 0.9));
    ratio_db(hi - lo, lo)
}

fn spectral_snr_db(x: &[f64]) -> f64 {
    let Ok(spec) = power_spectrogram(x, 512, 256) else {
        return -SNR_CAP_DB;
    };
    let (mut total, mut noise) = (0.0, 0.0);
    let mut sorted = Vec::new();
    for frame in &spec {
        let t: f64 = frame.iter().sum();
        sorted.clear();
        sorted.extend_from_slice(frame);
        sorted.sort_by(f64::total_cmp);
        let med = percentile(&sorted, 0.5);
        total += t;
        noise += (med / std::f64::consts::LN_2 * frame.len() as f64).min(t);
    }
    ratio_db(total - noise, noise)
}

/// Measures one channel at `sample_rate_hz` against `limits`.
pub fn channel_quality(
    x: &[f64],
    sample_rate_hz: u32,
    channel: usize,
    limits: &QualityLimits,
) -> ChannelQuality {
    let n = x.len();
    let rms = if n > 0 {
        (x.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt()
    } else {
        0.0
    };
    let snr_db = temporal_snr_db(x, sample_rate_hz).max(spectral_snr_db(x));
    let clipped = x.iter().filter(|v| v.abs() >= 0.999).count();
    let min_run = ((sample_rate_hz as usize) / 200).max(2);
    let (mut dropped, mut run) = (0usize, 0usize);
    for v in x {
        if *v == 0.0 {
            run += 1;
        } else {
            if run >= min_run {
                dropped += run;
            }
            run = 0;
        }
    }
    if run >= min_run {
        dropped += run;
    }
    let frac = |k: usize| if n > 0 { k as f64 / n as f64 } else { 0.0 };
    let (clipped_fraction, dropout_fraction) = (frac(clipped), frac(dropped));
    let mut reasons = Vec::new();
    if rms == 0.0 {
        reasons.push("silent".to_string());
    }
    if clipped_fraction > limits.max_clipped_fraction {
        reasons.push(format!(
            "clipped {:.2}% of samples (limit {:.2}%)",
            100.0 * clipped_fraction,
            100.0 * limits.max_clipped_fraction
        ));
    }
    if dropout_fraction > limits.max_dropout_fraction {
        reasons.push(format!(
            "dropouts cover {:.2}% of samples (limit {:.2}%)",
            100.0 * dropout_fraction,
            100.0 * limits.max_dropout_fraction
        ));
    }
    if rms > 0.0 && snr_db < limits.min_snr_db {
        reasons.push(format!(
            "snr {snr_db:.1} dB under {:.1} dB",
            limits.min_snr_db
        ));
    }
    ChannelQuality {
        channel,
        rms,
        snr_db,
        clipped_fraction,
        dropout_fraction,
        accepted: reasons.is_empty(),
        reasons,
        weight: 0.0,
    }
}

/// The fused signal and what each channel contributed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusedAudio {
    /// Sample rate, Hz.
    pub sample_rate_hz: u32,
    /// Fused samples (length of the shortest channel).
    #[serde(skip)]
    pub samples: Vec<f64>,
    /// Per-channel quality and weights.
    pub channels: Vec<ChannelQuality>,
}

/// Fuses synchronised channels of one sample rate: quality, rejection, SNR-weighted mean over
/// the common length. Errors when no channel is usable.
pub fn fuse_channels(
    channels: &[(u32, Vec<f64>)],
    limits: &QualityLimits,
) -> Result<FusedAudio, AudioError> {
    let Some((sr, _)) = channels.first() else {
        return Err(AudioError::NoUsableChannel("no channel given".to_string()));
    };
    for (i, (r, _)) in channels.iter().enumerate() {
        if r != sr {
            return Err(AudioError::RateMismatch {
                channel: i,
                got: *r,
                expected: *sr,
            });
        }
    }
    let mut q: Vec<ChannelQuality> = channels
        .iter()
        .enumerate()
        .map(|(i, (_, x))| channel_quality(x, *sr, i, limits))
        .collect();
    let lin: Vec<f64> = q
        .iter()
        .map(|c| {
            if c.accepted {
                10f64.powf(c.snr_db / 10.0)
            } else {
                0.0
            }
        })
        .collect();
    let total: f64 = lin.iter().sum();
    if total <= 0.0 {
        let why: Vec<String> = q
            .iter()
            .map(|c| format!("channel {}: {}", c.channel, c.reasons.join(", ")))
            .collect();
        return Err(AudioError::NoUsableChannel(why.join("; ")));
    }
    for (c, l) in q.iter_mut().zip(&lin) {
        c.weight = l / total;
    }
    let len = channels.iter().map(|(_, x)| x.len()).min().unwrap_or(0);
    let samples = (0..len)
        .map(|t| {
            channels
                .iter()
                .zip(&q)
                .map(|((_, x), c)| c.weight * x[t])
                .sum()
        })
        .collect();
    Ok(FusedAudio {
        sample_rate_hz: *sr,
        samples,
        channels: q,
    })
}

/// The siren-present context signal.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SirenSignal {
    /// `confidence ≥ 0.5`.
    pub present: bool,
    /// In [0, 1]: tonal fraction × sweep factor.
    pub confidence: f64,
    /// Fraction of frames with a strong tonal peak in 500–1800 Hz.
    pub tonal_fraction: f64,
    /// 5th–95th percentile range of the tonal peak frequency, Hz.
    pub sweep_hz: f64,
    /// Median tonal peak frequency, Hz (0 when no tonal frame).
    pub median_peak_hz: f64,
}

/// Detects a siren (wail or yelp): a strong tone between 500 and 1800 Hz whose frequency
/// sweeps. Per STFT frame (≈64 ms Hann, 75 % overlap) the peak bin in 500–1800 Hz and its two
/// neighbours must hold over 40 % of the 300–4000 Hz power; the peak frequencies of those
/// tonal frames must span at least 150 Hz (full confidence at 300 Hz). A steady tone has a
/// high tonal fraction but no sweep and scores low.
pub fn detect_siren(x: &[f64], sample_rate_hz: u32) -> Result<SirenSignal, AudioError> {
    let sr = sample_rate_hz as f64;
    if sr < 4000.0 {
        return Err(AudioError::BadParameter {
            name: "sample_rate",
            reason: format!("siren detection needs at least 4000 Hz, got `{sample_rate_hz}`"),
        });
    }
    let n_fft = ((0.064 * sr) as usize).next_power_of_two();
    if x.len() < n_fft {
        return Err(AudioError::TooShort {
            what: "siren detection",
            len: x.len(),
            min: n_fft,
        });
    }
    let spec = power_spectrogram(x, n_fft, n_fft / 4)?;
    let bin_hz = sr / n_fft as f64;
    let b = |hz: f64| ((hz / bin_hz).round() as usize).min(n_fft / 2);
    let (s_lo, s_hi, w_lo, w_hi) = (b(500.0), b(1800.0), b(300.0), b(4000.0));
    let mut peaks = Vec::new();
    let total_energy: f64 = spec.iter().flatten().sum();
    let floor = total_energy / (spec.len() * (n_fft / 2 + 1)) as f64 * 1e-3;
    for frame in &spec {
        let band: f64 = frame[w_lo..=w_hi].iter().sum();
        if band <= floor * (w_hi - w_lo + 1) as f64 {
            continue;
        }
        let mut k = s_lo;
        for i in s_lo..=s_hi {
            if frame[i] > frame[k] {
                k = i;
            }
        }
        let pk: f64 = frame[k.saturating_sub(1)..=(k + 1).min(n_fft / 2)]
            .iter()
            .sum();
        if pk / band > 0.4 {
            peaks.push(k as f64 * bin_hz);
        }
    }
    let tonal_fraction = peaks.len() as f64 / spec.len() as f64;
    peaks.sort_by(f64::total_cmp);
    let (sweep_hz, median_peak_hz) = if peaks.is_empty() {
        (0.0, 0.0)
    } else {
        (
            percentile(&peaks, 0.95) - percentile(&peaks, 0.05),
            percentile(&peaks, 0.5),
        )
    };
    let sweep_factor = if sweep_hz < 150.0 {
        0.0
    } else {
        (sweep_hz / 300.0).min(1.0)
    };
    let confidence = (tonal_fraction * sweep_factor).clamp(0.0, 1.0);
    Ok(SirenSignal {
        present: confidence >= 0.5,
        confidence,
        tonal_fraction,
        sweep_hz,
        median_peak_hz,
    })
}
