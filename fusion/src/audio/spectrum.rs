//! Short-time Fourier transform, energy and dominant frequency.
//!
//! The STFT follows librosa's `stft` defaults where a user compares with it: periodic Hann
//! window from scipy (`0.5 + 0.5·cos(linspace(−π, π, N+1))[:N]`), `center=True` with zero
//! padding of `n_fft/2`, `1 + len/hop` frames.

use super::AudioError;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// Periodic Hann window as `scipy.signal.get_window('hann', n, fftbins=True)`.
pub fn hann_periodic(n: usize) -> Vec<f64> {
    let fac = super::linspace(-std::f64::consts::PI, std::f64::consts::PI, n + 1);
    fac[..n].iter().map(|&f| 0.5 + 0.5 * f.cos()).collect()
}

/// A reusable real-input FFT of fixed size returning the `n/2 + 1` non-negative bins.
pub struct RealFft {
    n: usize,
    fft: Arc<dyn Fft<f64>>,
    buf: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl RealFft {
    /// Plans an FFT of size `n` (`n ≥ 1`).
    pub fn new(n: usize) -> Self {
        let fft = FftPlanner::<f64>::new().plan_fft_forward(n.max(1));
        let scratch = vec![Complex::new(0.0, 0.0); fft.get_inplace_scratch_len()];
        Self {
            n: n.max(1),
            fft,
            buf: vec![Complex::new(0.0, 0.0); n.max(1)],
            scratch,
        }
    }

    /// `|rfft(x, n)|²` for bins `0..=n/2`; `x` is zero-padded or truncated to `n`
    /// (numpy's `rfft(x, n)`).
    pub fn power(&mut self, x: &[f64], out: &mut Vec<f64>) {
        for (i, b) in self.buf.iter_mut().enumerate() {
            *b = Complex::new(x.get(i).copied().unwrap_or(0.0), 0.0);
        }
        self.fft
            .process_with_scratch(&mut self.buf, &mut self.scratch);
        out.clear();
        out.extend(self.buf[..self.n / 2 + 1].iter().map(|c| c.norm_sqr()));
    }
}

/// Power spectrogram `|STFT|²`, `spec[frame][bin]`, librosa conventions (Hann, centred, zero
/// padded).
pub fn power_spectrogram(y: &[f64], n_fft: usize, hop: usize) -> Result<Vec<Vec<f64>>, AudioError> {
    if n_fft < 2 || hop == 0 {
        return Err(AudioError::BadParameter {
            name: "n_fft/hop",
            reason: format!("expected n_fft ≥ 2 and hop ≥ 1, got `{n_fft}` and `{hop}`"),
        });
    }
    if y.is_empty() {
        return Err(AudioError::TooShort {
            what: "stft",
            len: 0,
            min: 1,
        });
    }
    let pad = n_fft / 2;
    let padded_len = y.len() + 2 * pad;
    if padded_len < n_fft {
        return Err(AudioError::TooShort {
            what: "stft",
            len: y.len(),
            min: n_fft - 2 * pad,
        });
    }
    let frames = 1 + (padded_len - n_fft) / hop;
    let win = hann_periodic(n_fft);
    let mut fft = RealFft::new(n_fft);
    let mut frame = vec![0.0; n_fft];
    let mut out = Vec::with_capacity(frames);
    let mut p = Vec::new();
    for t in 0..frames {
        let start = (t * hop) as isize - pad as isize;
        for (i, f) in frame.iter_mut().enumerate() {
            let idx = start + i as isize;
            *f = if idx >= 0 && (idx as usize) < y.len() {
                y[idx as usize] * win[i]
            } else {
                0.0
            };
        }
        fft.power(&frame, &mut p);
        out.push(p.clone());
    }
    Ok(out)
}

/// Signal energy `Σ x²`.
pub fn energy(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum()
}

/// Dominant frequency in hertz: `argmax_k |rfft(x)|_k · sr/N` over all `N/2+1` bins
/// (DC included, first maximum on ties), bin spacing as `numpy.fft.rfftfreq(N, 1/sr)`.
pub fn dominant_frequency_hz(x: &[f64], sample_rate_hz: f64) -> Result<f64, AudioError> {
    if x.is_empty() {
        return Err(AudioError::TooShort {
            what: "dominant frequency",
            len: 0,
            min: 1,
        });
    }
    let mut fft = RealFft::new(x.len());
    let mut p = Vec::new();
    fft.power(x, &mut p);
    let mut best = 0;
    for (k, &v) in p.iter().enumerate() {
        if v > p[best] {
            best = k;
        }
    }
    let val = 1.0 / (x.len() as f64 * (1.0 / sample_rate_hz));
    Ok(best as f64 * val)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hann_is_periodic() {
        let w = hann_periodic(4);
        let want = [0.0, 0.5, 1.0, 0.5];
        for (a, b) in w.iter().zip(want) {
            assert!((a - b).abs() < 1e-15);
        }
    }

    #[test]
    fn dominant_frequency_of_a_tone() {
        let sr = 8000.0;
        let x: Vec<f64> = (0..4000)
            .map(|n| (2.0 * std::f64::consts::PI * 1000.0 * n as f64 / sr).sin())
            .collect();
        assert_eq!(dominant_frequency_hz(&x, sr).unwrap(), 1000.0);
    }
}
