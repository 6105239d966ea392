//! Audio features and multi-microphone fusion (paper Section 4.2.4).
//!
//! - [`cwt`]: continuous wavelet transform with the real Morlet wavelet, numerically the same
//!   as PyWavelets `pywt.cwt(x, scales, 'morl')` (same scales → same coefficients and
//!   frequencies).
//! - [`mfcc`]: MFCC in a librosa-compatible and a python_speech_features-compatible mode.
//! - [`spectrum`]: STFT, energy, dominant frequency.
//! - [`quality`]: per-channel quality (SNR, clipping, dropouts), rejection, weighted
//!   combination, and the siren-present context signal.
//! - [`plot`]: scalogram and spectrogram PNGs.
//! - [`io`]: WAV in (through [`crate::sensors::wav`]) and out (hound).
//!
//! DSP works on `f64` samples in [−1, 1] with an explicit sample rate.

pub mod cwt;
pub mod io;
pub mod mfcc;
pub mod plot;
pub mod quality;
pub mod spectrum;

use thiserror::Error;

/// Errors of audio feature extraction and fusion.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum AudioError {
    /// The signal has no samples, or fewer than the operation needs.
    #[error("signal has {len} samples; `{what}` needs at least {min}")]
    TooShort {
        /// What was being computed.
        what: &'static str,
        /// Samples given.
        len: usize,
        /// Samples needed.
        min: usize,
    },
    /// A parameter is out of range.
    #[error("invalid parameter `{name}`: {reason}")]
    BadParameter {
        /// Parameter name.
        name: &'static str,
        /// What is expected.
        reason: String,
    },
    /// Channels to fuse disagree on the sample rate.
    #[error("channel {channel} has sample rate {got} Hz; expected {expected} Hz like channel 0")]
    RateMismatch {
        /// Channel index.
        channel: usize,
        /// Its rate.
        got: u32,
        /// Channel 0's rate.
        expected: u32,
    },
    /// Every channel was rejected.
    #[error("no usable channel: {0}")]
    NoUsableChannel(String),
    /// Reading a WAV file failed (the reader's error names the file and the place).
    #[error(transparent)]
    Read(#[from] crate::sensors::SensorError),
    /// Writing a WAV file failed.
    #[error("wav file `{path}`: {reason}")]
    File {
        /// Path.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

/// Direct DCT-II with orthonormal scaling (`scipy.fft.dct(type=2, norm='ortho')`), keeping the
/// first `keep` coefficients: `X_k = s_k Σ_n x_n cos(π k (2n+1) / 2N)`, `s_0 = √(1/N)`,
/// `s_k = √(2/N)`.
pub(crate) struct Dct2 {
    n: usize,
    table: Vec<f64>,
    keep: usize,
}

impl Dct2 {
    pub(crate) fn new(n: usize, keep: usize) -> Self {
        let keep = keep.min(n);
        let mut table = Vec::with_capacity(n * keep);
        for k in 0..keep {
            let s = if k == 0 {
                (1.0 / n as f64).sqrt()
            } else {
                (2.0 / n as f64).sqrt()
            };
            for i in 0..n {
                let arg = std::f64::consts::PI * k as f64 * (2 * i + 1) as f64 / (2 * n) as f64;
                table.push(s * arg.cos());
            }
        }
        Self { n, table, keep }
    }

    pub(crate) fn apply(&self, x: &[f64]) -> Vec<f64> {
        (0..self.keep)
            .map(|k| {
                self.table[k * self.n..(k + 1) * self.n]
                    .iter()
                    .zip(x)
                    .map(|(c, v)| c * v)
                    .sum()
            })
            .collect()
    }
}

/// numpy `linspace(start, stop, n)`: `start + i·step` with the last value set to `stop`.
pub(crate) fn linspace(start: f64, stop: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![start];
    }
    let step = (stop - start) / (n - 1) as f64;
    let mut v: Vec<f64> = (0..n).map(|i| i as f64 * step + start).collect();
    if let Some(last) = v.last_mut() {
        *last = stop;
    }
    v
}
