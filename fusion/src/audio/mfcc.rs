//! MFCC in two reference-compatible modes.
//!
//! **librosa** (`librosa.feature.mfcc` 0.11): power STFT ([`super::spectrum::power_spectrogram`],
//! Hann, centred), mel filter bank (Slaney or HTK scale, Slaney area normalisation, weights
//! rounded to `float32` like librosa's default `dtype`), `power_to_db` (`10·log10(max(S,
//! 1e-10))`, clipped at `max − top_db`), DCT-II ortho, optional lifter
//! `1 + (L/2)·sin(π n/L)` with `n = 1..n_mfcc`.
//!
//! **python_speech_features** (`psf.mfcc` 0.6): pre-emphasis, rectangular frames of
//! `round_half_up(winlen·sr)` samples every `round_half_up(winstep·sr)`, zero-padded at the
//! end, `|rfft(frame, nfft)|²/nfft`, HTK-mel triangles with bins
//! `floor((nfft+1)·hz/sr)`, natural log (zeros → machine epsilon), DCT-II ortho, lifter with
//! `n = 0..numcep−1`, column 0 replaced by the log frame energy.
//!
//! Both return `frames × coefficients` (librosa itself returns the transpose).

use super::spectrum::{power_spectrogram, RealFft};
use super::{linspace, AudioError, Dct2};

/// librosa-mode settings; `Default` is librosa's defaults at 22050 Hz.
#[derive(Debug, Clone, PartialEq)]
pub struct LibrosaMfcc {
    /// Sample rate, Hz.
    pub sample_rate_hz: f64,
    /// Number of coefficients (`n_mfcc`).
    pub n_mfcc: usize,
    /// FFT size.
    pub n_fft: usize,
    /// Hop length, samples.
    pub hop: usize,
    /// Number of mel bands.
    pub n_mels: usize,
    /// Lowest filter edge, Hz.
    pub fmin_hz: f64,
    /// Highest filter edge, Hz (`None`: `sr/2`).
    pub fmax_hz: Option<f64>,
    /// HTK mel scale instead of Slaney's.
    pub htk: bool,
    /// Cepstral lifter `L` (0: none).
    pub lifter: f64,
    /// `power_to_db` dynamic range clip, dB (`None`: no clip).
    pub top_db: Option<f64>,
}

impl Default for LibrosaMfcc {
    fn default() -> Self {
        Self {
            sample_rate_hz: 22050.0,
            n_mfcc: 20,
            n_fft: 2048,
            hop: 512,
            n_mels: 128,
            fmin_hz: 0.0,
            fmax_hz: None,
            htk: false,
            lifter: 0.0,
            top_db: Some(80.0),
        }
    }
}

const F_SP: f64 = 200.0 / 3.0;
const MIN_LOG_HZ: f64 = 1000.0;

fn logstep() -> f64 {
    6.4f64.ln() / 27.0
}

/// librosa `hz_to_mel` (Slaney by default, HTK `2595·log10(1 + f/700)` if `htk`).
pub fn hz_to_mel(f: f64, htk: bool) -> f64 {
    if htk {
        return 2595.0 * (1.0 + f / 700.0).log10();
    }
    let min_log_mel = MIN_LOG_HZ / F_SP;
    if f >= MIN_LOG_HZ {
        min_log_mel + (f / MIN_LOG_HZ).ln() / logstep()
    } else {
        f / F_SP
    }
}

/// librosa `mel_to_hz`, the inverse of [`hz_to_mel`].
pub fn mel_to_hz(m: f64, htk: bool) -> f64 {
    if htk {
        return 700.0 * (10f64.powf(m / 2595.0) - 1.0);
    }
    let min_log_mel = MIN_LOG_HZ / F_SP;
    if m >= min_log_mel {
        MIN_LOG_HZ * (logstep() * (m - min_log_mel)).exp()
    } else {
        F_SP * m
    }
}

/// librosa `filters.mel` with `norm='slaney'`, weights rounded to `float32`:
/// `weights[m][bin]`.
pub fn librosa_mel_basis(
    sr: f64,
    n_fft: usize,
    n_mels: usize,
    fmin: f64,
    fmax: f64,
    htk: bool,
) -> Vec<Vec<f64>> {
    let n_bins = 1 + n_fft / 2;
    mel_bands(sr, n_fft, n_mels, fmin, fmax, htk)
        .into_iter()
        .map(|(lo, w)| {
            let mut row = vec![0.0; n_bins];
            row[lo..lo + w.len()].copy_from_slice(&w);
            row
        })
        .collect()
}

/// The same filter bank as [`librosa_mel_basis`], sparse: per filter the first bin it
/// touches and its weights from there. Only bins strictly inside a filter's edges
/// `(f_m, f_{m+2})` are evaluated (outside them one of the two slopes is ≤ 0, so librosa's
/// `max(0, min(lower, upper))` is 0 there); the values are the dense ones, bit for bit.
fn mel_bands(
    sr: f64,
    n_fft: usize,
    n_mels: usize,
    fmin: f64,
    fmax: f64,
    htk: bool,
) -> Vec<(usize, Vec<f64>)> {
    let n_bins = 1 + n_fft / 2;
    let val = 1.0 / (n_fft as f64 * (1.0 / sr));
    let fftfreqs: Vec<f64> = (0..n_bins).map(|k| k as f64 * val).collect();
    let mels = linspace(hz_to_mel(fmin, htk), hz_to_mel(fmax, htk), n_mels + 2);
    let mel_f: Vec<f64> = mels.iter().map(|&m| mel_to_hz(m, htk)).collect();
    let fdiff: Vec<f64> = mel_f.windows(2).map(|w| w[1] - w[0]).collect();
    (0..n_mels)
        .map(|i| {
            let enorm = 2.0 / (mel_f[i + 2] - mel_f[i]);
            let lo = fftfreqs.partition_point(|&f| f <= mel_f[i]);
            let hi = fftfreqs.partition_point(|&f| f < mel_f[i + 2]).max(lo);
            let w = fftfreqs[lo..hi]
                .iter()
                .map(|&f| {
                    let lower = -(mel_f[i] - f) / fdiff[i];
                    let upper = (mel_f[i + 2] - f) / fdiff[i + 1];
                    let w = 0f64.max(lower.min(upper)) as f32 as f64;
                    (w * enorm) as f32 as f64
                })
                .collect();
            (lo, w)
        })
        .collect()
}

fn check_len(y: &[f64]) -> Result<(), AudioError> {
    if y.is_empty() {
        return Err(AudioError::TooShort {
            what: "mfcc",
            len: 0,
            min: 1,
        });
    }
    Ok(())
}

impl LibrosaMfcc {
    /// Log-mel spectrogram in dB, `[frame][mel]`, before the DCT.
    pub fn log_mel(&self, y: &[f64]) -> Result<Vec<Vec<f64>>, AudioError> {
        check_len(y)?;
        if self.sample_rate_hz.is_nan() || self.sample_rate_hz <= 0.0 || self.n_mels == 0 {
            return Err(AudioError::BadParameter {
                name: "sample_rate/n_mels",
                reason: "expected a positive sample rate and at least one mel band".to_string(),
            });
        }
        let fmax = self.fmax_hz.unwrap_or(self.sample_rate_hz / 2.0);
        let bands = mel_bands(
            self.sample_rate_hz,
            self.n_fft,
            self.n_mels,
            self.fmin_hz,
            fmax,
            self.htk,
        );
        let spec = power_spectrogram(y, self.n_fft, self.hop)?;
        let mut db: Vec<Vec<f64>> = spec
            .iter()
            .map(|frame| {
                bands
                    .iter()
                    .map(|(lo, w)| {
                        let p = frame.get(*lo..*lo + w.len()).unwrap_or(&[]);
                        let s: f64 = w.iter().zip(p).map(|(w, p)| w * p).sum();
                        10.0 * s.max(1e-10).log10()
                    })
                    .collect()
            })
            .collect();
        if let Some(top) = self.top_db {
            let max = db
                .iter()
                .flatten()
                .fold(f64::NEG_INFINITY, |m, &v| m.max(v));
            for v in db.iter_mut().flatten() {
                *v = v.max(max - top);
            }
        }
        Ok(db)
    }

    /// MFCC `[frame][coefficient]`.
    pub fn compute(&self, y: &[f64]) -> Result<Vec<Vec<f64>>, AudioError> {
        let db = self.log_mel(y)?;
        let dct = Dct2::new(self.n_mels, self.n_mfcc);
        let lift: Vec<f64> = (1..=self.n_mfcc)
            .map(|n| {
                if self.lifter > 0.0 {
                    1.0 + (self.lifter / 2.0)
                        * (std::f64::consts::PI * n as f64 / self.lifter).sin()
                } else {
                    1.0
                }
            })
            .collect();
        Ok(db
            .iter()
            .map(|f| {
                dct.apply(f)
                    .into_iter()
                    .zip(&lift)
                    .map(|(c, l)| c * l)
                    .collect()
            })
            .collect())
    }
}

/// python_speech_features-mode settings; `Default` is `psf.mfcc`'s defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct PsfMfcc {
    /// Sample rate, Hz.
    pub sample_rate_hz: f64,
    /// Window length, seconds.
    pub winlen_s: f64,
    /// Window step, seconds.
    pub winstep_s: f64,
    /// Number of cepstra kept.
    pub numcep: usize,
    /// Number of filters.
    pub nfilt: usize,
    /// FFT size.
    pub nfft: usize,
    /// Lowest filter edge, Hz.
    pub lowfreq_hz: f64,
    /// Highest filter edge, Hz (`None`: `sr/2`).
    pub highfreq_hz: Option<f64>,
    /// Pre-emphasis coefficient (0: none).
    pub preemph: f64,
    /// Cepstral lifter (0: none).
    pub ceplifter: f64,
    /// Replace coefficient 0 by the log frame energy.
    pub append_energy: bool,
}

impl Default for PsfMfcc {
    fn default() -> Self {
        Self {
            sample_rate_hz: 16000.0,
            winlen_s: 0.025,
            winstep_s: 0.01,
            numcep: 13,
            nfilt: 26,
            nfft: 512,
            lowfreq_hz: 0.0,
            highfreq_hz: None,
            preemph: 0.97,
            ceplifter: 22.0,
            append_energy: true,
        }
    }
}

fn round_half_up(x: f64) -> usize {
    (x + 0.5).floor().max(0.0) as usize
}

/// python_speech_features `get_filterbanks`: `fbank[filter][bin]`.
pub fn psf_filterbank(nfilt: usize, nfft: usize, sr: f64, low: f64, high: f64) -> Vec<Vec<f64>> {
    let hz2mel = |hz: f64| 2595.0 * (1.0 + hz / 700.0).log10();
    let mel2hz = |m: f64| 700.0 * (10f64.powf(m / 2595.0) - 1.0);
    let pts = linspace(hz2mel(low), hz2mel(high), nfilt + 2);
    let bin: Vec<f64> = pts
        .iter()
        .map(|&m| ((nfft + 1) as f64 * mel2hz(m) / sr).floor())
        .collect();
    let n_bins = nfft / 2 + 1;
    (0..nfilt)
        .map(|j| {
            let mut row = vec![0.0; n_bins];
            let (b0, b1, b2) = (bin[j], bin[j + 1], bin[j + 2]);
            let idx = |b: f64| (b.max(0.0) as usize).min(n_bins);
            for (i, w) in row.iter_mut().enumerate().take(idx(b1)).skip(idx(b0)) {
                *w = (i as f64 - b0) / (b1 - b0);
            }
            for (i, w) in row.iter_mut().enumerate().take(idx(b2)).skip(idx(b1)) {
                *w = (b2 - i as f64) / (b2 - b1);
            }
            row
        })
        .collect()
}

impl PsfMfcc {
    /// MFCC `[frame][cepstrum]`.
    pub fn compute(&self, signal: &[f64]) -> Result<Vec<Vec<f64>>, AudioError> {
        check_len(signal)?;
        let sr = self.sample_rate_hz;
        let flen = round_half_up(self.winlen_s * sr);
        let fstep = round_half_up(self.winstep_s * sr);
        if flen == 0 || fstep == 0 || self.nfft < 2 || self.nfilt == 0 {
            return Err(AudioError::BadParameter {
                name: "winlen/winstep/nfft/nfilt",
                reason: format!(
                    "expected a window and step of at least one sample and nfft ≥ 2, got {flen}, {fstep}, {}",
                    self.nfft
                ),
            });
        }
        let mut sig = Vec::with_capacity(signal.len());
        sig.push(signal[0]);
        sig.extend(signal.windows(2).map(|w| w[1] - self.preemph * w[0]));
        let slen = sig.len();
        let frames = if slen <= flen {
            1
        } else {
            1 + ((slen - flen) as f64 / fstep as f64).ceil() as usize
        };
        let padlen = (frames - 1) * fstep + flen;
        sig.resize(padlen, 0.0);
        let high = self.highfreq_hz.unwrap_or(sr / 2.0);
        let fb = psf_filterbank(self.nfilt, self.nfft, sr, self.lowfreq_hz, high);
        let dct = Dct2::new(self.nfilt, self.numcep);
        let lift: Vec<f64> = (0..self.numcep)
            .map(|n| {
                if self.ceplifter > 0.0 {
                    1.0 + (self.ceplifter / 2.0)
                        * (std::f64::consts::PI * n as f64 / self.ceplifter).sin()
                } else {
                    1.0
                }
            })
            .collect();
        let mut fft = RealFft::new(self.nfft);
        let mut p = Vec::new();
        let eps = f64::EPSILON;
        let mut out = Vec::with_capacity(frames);
        for t in 0..frames {
            let frame = &sig[t * fstep..t * fstep + flen];
            fft.power(frame, &mut p);
            p.iter_mut().for_each(|v| *v /= self.nfft as f64);
            let e: f64 = p.iter().sum();
            let e = if e == 0.0 { eps } else { e };
            let logfeat: Vec<f64> = fb
                .iter()
                .map(|row| {
                    let s: f64 = row.iter().zip(&p).map(|(w, v)| w * v).sum();
                    (if s == 0.0 { eps } else { s }).ln()
                })
                .collect();
            let mut c: Vec<f64> = dct
                .apply(&logfeat)
                .into_iter()
                .zip(&lift)
                .map(|(c, l)| c * l)
                .collect();
            if self.append_energy {
                if let Some(c0) = c.first_mut() {
                    *c0 = e.ln();
                }
            }
            out.push(c);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sparse bank expanded to dense equals librosa's formula evaluated over every bin
    /// (as the code did before it went sparse), value for value.
    #[test]
    fn sparse_bank_equals_dense_formula() {
        for (sr, n_fft, n_mels, htk) in [(16000.0, 2048, 128, false), (22050.0, 512, 40, true)] {
            let fmax = sr / 2.0;
            let dense = librosa_mel_basis(sr, n_fft, n_mels, 30.0, fmax, htk);
            let val = 1.0 / (n_fft as f64 * (1.0 / sr));
            let mels = linspace(hz_to_mel(30.0, htk), hz_to_mel(fmax, htk), n_mels + 2);
            let mel_f: Vec<f64> = mels.iter().map(|&m| mel_to_hz(m, htk)).collect();
            let mut nonzero = 0;
            for (i, row) in dense.iter().enumerate() {
                assert_eq!(row.len(), 1 + n_fft / 2);
                let enorm = 2.0 / (mel_f[i + 2] - mel_f[i]);
                for (k, &got) in row.iter().enumerate() {
                    let f = k as f64 * val;
                    let lower = -(mel_f[i] - f) / (mel_f[i + 1] - mel_f[i]);
                    let upper = (mel_f[i + 2] - f) / (mel_f[i + 2] - mel_f[i + 1]);
                    let w = 0f64.max(lower.min(upper)) as f32 as f64;
                    let want = (w * enorm) as f32 as f64;
                    assert_eq!(got, want, "filter {i} bin {k}");
                    nonzero += usize::from(got != 0.0);
                }
            }
            assert!(nonzero > n_mels, "{nonzero}");
        }
    }
}
