//! Continuous wavelet transform with the real Morlet wavelet, PyWavelets conventions
//! (`pywt.cwt(data, scales, 'morl', sampling_period, method='conv', precision=12)`):
//!
//! - `ψ(x) = cos(5x)·exp(−x²/2)` sampled on `x = linspace(−8, 8, 4096)` (no normalisation);
//! - `int_psi = cumsum(ψ)·Δx`;
//! - for scale `a`: `j = floor(arange(16a + 1)/(a·Δx))` with `j < 4096`, kernel
//!   `k = int_psi[j]` reversed, `conv = convolve(data, k)` (full),
//!   `coef = −√a·diff(conv)`, trimmed by `d = (len(coef) − len(data))/2`: `floor(d)` on the
//!   left, `ceil(d)` on the right; `d < 0` ("scale too small") is an error;
//! - `freq = 0.8125/(a·sampling_period)`, 0.8125 being `pywt.central_frequency('morl')`.
//!
//! Short kernels are convolved directly, long ones through one FFT of the signal shared by all
//! scales; both agree with PyWavelets to about 1e-12.

use super::AudioError;
use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

/// `pywt.central_frequency('morl')` (computed by PyWavelets from the sampled wavelet).
pub const MORLET_CENTRAL_FREQUENCY: f64 = 0.8125;
const PRECISION_POINTS: usize = 4096;

/// The result of [`cwt_morl`]: one row of coefficients per scale.
#[derive(Debug, Clone, PartialEq)]
pub struct Cwt {
    /// `coefs[s][t]`: scale `s`, sample `t` (PyWavelets' `(len(scales), len(data))`).
    pub coefs: Vec<Vec<f64>>,
    /// Pseudo-frequency of each scale in hertz.
    pub freqs_hz: Vec<f64>,
}

/// The integrated Morlet wavelet `int_psi` and the grid step `Δx = x[1] − x[0]`.
pub fn morlet_int_psi() -> (Vec<f64>, f64) {
    let x = super::linspace(-8.0, 8.0, PRECISION_POINTS);
    let step = x[1] - x[0];
    let mut acc = 0.0;
    let int_psi = x
        .iter()
        .map(|&v| {
            acc += (5.0 * v).cos() * (-(v * v) / 2.0).exp();
            acc * step
        })
        .collect();
    (int_psi, step)
}

/// The reversed, resampled integrated wavelet PyWavelets convolves with at scale `a`.
fn kernel(int_psi: &[f64], step: f64, a: f64) -> Vec<f64> {
    let span = a * 16.0 + 1.0; // a·(x[-1] − x[0]) + 1
    let count = span.ceil().max(0.0) as usize; // len(arange(span))
    let mut k: Vec<f64> = (0..count)
        .map(|m| (m as f64 / (a * step)) as usize)
        .filter(|&j| j < int_psi.len())
        .map(|j| int_psi[j])
        .collect();
    k.reverse();
    k
}

/// Settings of [`cwt_morl_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CwtOptions {
    /// Kernels longer than this use FFT convolution; shorter ones direct convolution.
    pub fft_above_taps: usize,
}

impl Default for CwtOptions {
    fn default() -> Self {
        Self { fft_above_taps: 48 }
    }
}

/// Morlet CWT of `data` at `scales` (see the module documentation for the exact formula).
pub fn cwt_morl(data: &[f64], scales: &[f64], sampling_period_s: f64) -> Result<Cwt, AudioError> {
    cwt_morl_with(data, scales, sampling_period_s, CwtOptions::default())
}

fn smooth_size(n: usize) -> usize {
    // smallest 2^a·3^b·5^c ≥ n: sizes rustfft handles fastest
    let mut best = n.next_power_of_two();
    let mut p5 = 1usize;
    while p5 < best {
        let mut p35 = p5;
        while p35 < best {
            let mut m = p35;
            while m < n {
                m *= 2;
            }
            best = best.min(m);
            p35 *= 3;
        }
        p5 *= 5;
    }
    best
}

/// [`cwt_morl`] with explicit options (e.g. to force one convolution path).
pub fn cwt_morl_with(
    data: &[f64],
    scales: &[f64],
    sampling_period_s: f64,
    opts: CwtOptions,
) -> Result<Cwt, AudioError> {
    let n = data.len();
    if n == 0 {
        return Err(AudioError::TooShort {
            what: "cwt",
            len: 0,
            min: 1,
        });
    }
    if !(sampling_period_s > 0.0 && sampling_period_s.is_finite()) {
        return Err(AudioError::BadParameter {
            name: "sampling_period",
            reason: format!("expected a positive number of seconds, got `{sampling_period_s}`"),
        });
    }
    if let Some(&a) = scales.iter().find(|a| !(**a > 0.0 && a.is_finite())) {
        return Err(AudioError::BadParameter {
            name: "scales",
            reason: format!("expected positive scales, got `{a}`"),
        });
    }
    let (int_psi, step) = morlet_int_psi();
    let kernels: Vec<Vec<f64>> = scales.iter().map(|&a| kernel(&int_psi, step, a)).collect();
    if let Some((i, _)) = kernels.iter().enumerate().find(|(_, k)| k.len() < 2) {
        return Err(AudioError::BadParameter {
            name: "scales",
            reason: format!(
                "scale `{}` is too small (the wavelet spans under 2 samples)",
                scales[i]
            ),
        });
    }
    let max_fft_len = kernels
        .iter()
        .filter(|k| k.len() > opts.fft_above_taps)
        .map(|k| k.len())
        .max();
    let mut planner = FftPlanner::<f64>::new();
    let fft_ctx = max_fft_len.map(|l| {
        let m = smooth_size(n + l - 1);
        let fwd = planner.plan_fft_forward(m);
        let inv = planner.plan_fft_inverse(m);
        let mut x: Vec<Complex<f64>> = data.iter().map(|&v| Complex::new(v, 0.0)).collect();
        x.resize(m, Complex::new(0.0, 0.0));
        fwd.process(&mut x);
        (m, fwd, inv, x)
    });
    let mut coefs = Vec::with_capacity(scales.len());
    for (&a, k) in scales.iter().zip(&kernels) {
        let l = k.len();
        // coef index i = conv[i+1] − conv[i]; kept i = lo .. lo+n with lo = floor((l−2)/2)
        let lo = (l - 2) / 2;
        let need = lo..lo + n + 1; // conv indices used
        let conv: Vec<f64> = match (&fft_ctx, l > opts.fft_above_taps) {
            (Some((m, fwd, inv, x)), true) => {
                let mut y: Vec<Complex<f64>> = k.iter().map(|&v| Complex::new(v, 0.0)).collect();
                y.resize(*m, Complex::new(0.0, 0.0));
                fwd.process(&mut y);
                for (yv, xv) in y.iter_mut().zip(x) {
                    *yv *= xv;
                }
                inv.process(&mut y);
                let scale = 1.0 / *m as f64;
                need.map(|t| y[t].re * scale).collect()
            }
            _ => need
                .map(|t| {
                    // conv[t] = Σ_m data[m]·k[t−m]
                    let m_lo = t.saturating_sub(l - 1);
                    let m_hi = t.min(n - 1);
                    let mut s = 0.0;
                    for m in m_lo..=m_hi {
                        s += data[m] * k[t - m];
                    }
                    s
                })
                .collect(),
        };
        let g = -a.sqrt();
        coefs.push(conv.windows(2).map(|w| g * (w[1] - w[0])).collect());
    }
    let freqs_hz = scales
        .iter()
        .map(|&a| MORLET_CENTRAL_FREQUENCY / a / sampling_period_s)
        .collect();
    Ok(Cwt { coefs, freqs_hz })
}

/// The plain direct-convolution CWT over the full `np.convolve` output, kept as the
/// benchmark baseline and as a cross-check of the windowed paths.
pub fn cwt_morl_naive(
    data: &[f64],
    scales: &[f64],
    sampling_period_s: f64,
) -> Result<Cwt, AudioError> {
    cwt_morl_with(
        data,
        scales,
        sampling_period_s,
        CwtOptions {
            fft_above_taps: usize::MAX,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_sizes() {
        assert_eq!(smooth_size(16512), 16875);
        assert_eq!(smooth_size(1000), 1000);
        assert_eq!(smooth_size(7), 8);
    }

    #[test]
    fn fft_and_direct_paths_agree() {
        let x: Vec<f64> = (0..700)
            .map(|i| (i * 37 % 101) as f64 / 50.0 - 1.0)
            .collect();
        let scales = [1.0, 3.3, 9.0, 20.0];
        let a = cwt_morl_with(&x, &scales, 1.0, CwtOptions { fft_above_taps: 0 }).unwrap();
        let b = cwt_morl_naive(&x, &scales, 1.0).unwrap();
        for (ra, rb) in a.coefs.iter().zip(&b.coefs) {
            for (u, v) in ra.iter().zip(rb) {
                assert!((u - v).abs() < 1e-11);
            }
        }
    }

    #[test]
    fn bad_scales_are_errors() {
        assert!(cwt_morl(&[1.0; 10], &[0.0], 1.0).is_err());
        assert!(cwt_morl(&[1.0; 10], &[0.01], 1.0).is_err());
        assert!(cwt_morl(&[], &[1.0], 1.0).is_err());
    }
}
