//! Image-fusion quality metrics: SD, AG, SF, EN, MI, CC, PSNR and SSIM on grey planes.
//!
//! Each metric follows one named convention, documented on the function, because the
//! literature's numbers differ by convention (VIFB's MATLAB code, CDDFuse's Python evaluator,
//! scikit-image). Inputs are 0..255-scaled `f64` planes ([`Plane`]); RGB images are reduced to
//! luma first ([`Plane::luma_bt601`]). Undefined values (CC of a constant image, PSNR of
//! identical images) are errors or `None`, never NaN or infinity, so a [`MetricReport`] always
//! serialises to valid JSON.

use serde::Serialize;
use thiserror::Error;

/// Errors of the metric functions.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum MetricsError {
    /// The plane has no pixels.
    #[error("image is empty (0 pixels); expected at least {min_w}x{min_h}")]
    Empty {
        /// Minimum width the metric needs.
        min_w: usize,
        /// Minimum height the metric needs.
        min_h: usize,
    },
    /// The plane is smaller than the metric's window.
    #[error("image is {w}x{h}; `{metric}` needs at least {min_w}x{min_h}")]
    TooSmall {
        /// Metric name.
        metric: &'static str,
        /// Actual width.
        w: usize,
        /// Actual height.
        h: usize,
        /// Required width.
        min_w: usize,
        /// Required height.
        min_h: usize,
    },
    /// Two planes that must be co-registered differ in size.
    #[error("image sizes differ: {a_w}x{a_h} vs {b_w}x{b_h}; resample them to one grid first")]
    SizeMismatch {
        /// First width.
        a_w: usize,
        /// First height.
        a_h: usize,
        /// Second width.
        b_w: usize,
        /// Second height.
        b_h: usize,
    },
    /// The data length does not equal width × height.
    #[error("plane data has {len} values; expected {w}x{h} = {expected}")]
    BadLength {
        /// Values given.
        len: usize,
        /// Width.
        w: usize,
        /// Height.
        h: usize,
        /// width × height.
        expected: usize,
    },
    /// A pixel is NaN or infinite.
    #[error("pixel {index} is not finite (`{value}`)")]
    NonFinite {
        /// Row-major index of the pixel.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The metric has no defined value on this input.
    #[error("`{metric}` is undefined: {reason}")]
    Undefined {
        /// Metric name.
        metric: &'static str,
        /// Why.
        reason: &'static str,
    },
}

/// A grey image: `height` rows of `width` finite `f64` values, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    width: usize,
    height: usize,
    data: Vec<f64>,
}

impl Plane {
    /// Builds a plane, checking the length and that every value is finite.
    pub fn new(width: usize, height: usize, data: Vec<f64>) -> Result<Self, MetricsError> {
        let expected = width.saturating_mul(height);
        if data.len() != expected {
            return Err(MetricsError::BadLength {
                len: data.len(),
                w: width,
                h: height,
                expected,
            });
        }
        if let Some((index, &value)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(MetricsError::NonFinite { index, value });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Builds a plane from a function of (row, column).
    pub fn from_fn(width: usize, height: usize, f: impl Fn(usize, usize) -> f64) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                let v = f(r, c);
                data.push(if v.is_finite() { v } else { 0.0 });
            }
        }
        Self {
            width,
            height,
            data,
        }
    }

    /// ITU-R BT.601 luma `0.299 R + 0.587 G + 0.114 B`, kept in `f64` (no rounding, unlike
    /// MATLAB's `rgb2gray` on `uint8`).
    pub fn luma_bt601(r: &Plane, g: &Plane, b: &Plane) -> Result<Plane, MetricsError> {
        same_size(r, g)?;
        same_size(r, b)?;
        let data = (0..r.data.len())
            .map(|i| 0.299 * r.data[i] + 0.587 * g.data[i] + 0.114 * b.data[i])
            .collect();
        Ok(Plane {
            width: r.width,
            height: r.height,
            data,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Row-major pixel values.
    pub fn data(&self) -> &[f64] {
        &self.data
    }
    /// Pixel at (row, column); callers keep indices in range.
    pub fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.width + c]
    }
    /// The same plane with every value multiplied by `k` (e.g. `1/255` for the unit range).
    pub fn scaled(&self, k: f64) -> Plane {
        Plane {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(|v| v * k).collect(),
        }
    }
    fn len(&self) -> usize {
        self.data.len()
    }
}

fn same_size(a: &Plane, b: &Plane) -> Result<(), MetricsError> {
    if a.width != b.width || a.height != b.height {
        return Err(MetricsError::SizeMismatch {
            a_w: a.width,
            a_h: a.height,
            b_w: b.width,
            b_h: b.height,
        });
    }
    Ok(())
}

fn non_empty(
    f: &Plane,
    min_w: usize,
    min_h: usize,
    metric: &'static str,
) -> Result<(), MetricsError> {
    if f.len() == 0 {
        return Err(MetricsError::Empty { min_w, min_h });
    }
    if f.width < min_w || f.height < min_h {
        return Err(MetricsError::TooSmall {
            metric,
            w: f.width,
            h: f.height,
            min_w,
            min_h,
        });
    }
    Ok(())
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Standard deviation, VIFB `metricsVariance.m`: `sqrt(Σ(F−μ)²/(M·N))` (population SD,
/// `numpy.std(F)`). A constant image gives 0.
pub fn sd(f: &Plane) -> Result<f64, MetricsError> {
    non_empty(f, 1, 1, "sd")?;
    let mu = mean(&f.data);
    let ss: f64 = f.data.iter().map(|v| (v - mu) * (v - mu)).sum();
    Ok((ss / f.len() as f64).sqrt())
}

/// MATLAB/numpy `gradient` along one row or column: central differences inside,
/// one-sided at the two ends. `get(i)` reads element `i` of a line of length `n ≥ 2`.
#[inline]
fn grad_at(get: impl Fn(usize) -> f64, i: usize, n: usize) -> f64 {
    if i == 0 {
        get(1) - get(0)
    } else if i == n - 1 {
        get(n - 1) - get(n - 2)
    } else {
        (get(i + 1) - get(i - 1)) / 2.0
    }
}

/// Which divisor the average gradient uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AgConvention {
    /// VIFB `metricsAvg_gradient.m`: sum over all M·N pixels divided by (M−1)(N−1).
    Vifb,
    /// CDDFuse `Evaluator.AG`: plain mean over M·N pixels.
    CddFuse,
}

/// Average gradient: `Σ sqrt((gx²+gy²)/2)` with MATLAB/numpy `gradient` (central differences
/// inside, one-sided at the borders), divided as `conv` says. Needs at least 2×2 pixels.
pub fn ag(f: &Plane, conv: AgConvention) -> Result<f64, MetricsError> {
    non_empty(f, 2, 2, "ag")?;
    let (w, h) = (f.width, f.height);
    let mut sum = 0.0;
    for r in 0..h {
        let row = &f.data[r * w..(r + 1) * w];
        for c in 0..w {
            let gx = grad_at(|k| row[k], c, w);
            let gy = grad_at(|k| f.data[k * w + c], r, h);
            sum += ((gx * gx + gy * gy) / 2.0).sqrt();
        }
    }
    Ok(match conv {
        AgConvention::Vifb => sum / ((w - 1) * (h - 1)) as f64,
        AgConvention::CddFuse => sum / (w * h) as f64,
    })
}

/// Which divisors the spatial frequency uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SfConvention {
    /// VIFB `metricsSpatial_frequency.m`: both difference sums divided by M·N.
    Vifb,
    /// CDDFuse: means over the M(N−1) row and (M−1)N column differences.
    CddFuse,
}

/// Spatial frequency `sqrt(RF + CF)` from horizontal (RF) and vertical (CF) squared first
/// differences. Needs at least 2×2 pixels.
pub fn sf(f: &Plane, conv: SfConvention) -> Result<f64, MetricsError> {
    non_empty(f, 2, 2, "sf")?;
    let (w, h) = (f.width, f.height);
    let (mut rf, mut cf) = (0.0, 0.0);
    for r in 0..h {
        let row = &f.data[r * w..(r + 1) * w];
        for c in 1..w {
            let d = row[c] - row[c - 1];
            rf += d * d;
        }
        if r > 0 {
            let prev = &f.data[(r - 1) * w..r * w];
            for c in 0..w {
                let d = row[c] - prev[c];
                cf += d * d;
            }
        }
    }
    let (rf, cf) = match conv {
        SfConvention::Vifb => (rf / (w * h) as f64, cf / (w * h) as f64),
        SfConvention::CddFuse => (rf / (h * (w - 1)) as f64, cf / ((h - 1) * w) as f64),
    };
    Ok((rf + cf).sqrt())
}

/// How entropy bins a pixel value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EnBinning {
    /// VIFB `metricsEntropy.m`: `floor(F)`.
    Floor,
    /// CDDFuse: `uint8(round(F))` (numpy rounds half to even).
    Round,
}

/// Shannon entropy in bits of the 256-bin histogram of `F`; values outside 0..255 are
/// clamped into the first or last bin.
pub fn en(f: &Plane, binning: EnBinning) -> Result<f64, MetricsError> {
    non_empty(f, 1, 1, "en")?;
    let mut hist = [0u64; 256];
    for &v in &f.data {
        let b = match binning {
            EnBinning::Floor => v.floor(),
            EnBinning::Round => v.round_ties_even(),
        };
        hist[b.clamp(0.0, 255.0) as usize] += 1;
    }
    let n = f.len() as f64;
    // `0.0 +` turns the −0.0 of a one-bin histogram into 0.0
    Ok(0.0
        - hist
            .iter()
            .filter(|&&c| c > 0)
            .map(|&c| {
                let p = c as f64 / n;
                p * p.log2()
            })
            .sum::<f64>())
}

/// VIFB `metricsMutinf.m` quantisation: min–max normalise to [0,1], then `round(x·255)`
/// half away from zero (MATLAB `int16`); a constant image maps to bin 0.
fn mi_bins(x: &Plane) -> Vec<usize> {
    let (lo, hi) = x
        .data
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    if hi == lo {
        return vec![0; x.len()];
    }
    x.data
        .iter()
        .map(|&v| ((v - lo) / (hi - lo) * 255.0).round().clamp(0.0, 255.0) as usize)
        .collect()
}

fn entropy_nat(counts: impl Iterator<Item = u64>, n: f64) -> f64 {
    -counts
        .filter(|&c| c > 0)
        .map(|c| {
            let p = c as f64 / n;
            p * p.ln()
        })
        .sum::<f64>()
}

/// Mutual information of one pair in nats, VIFB binning (256×256 joint histogram).
pub fn mi_pair(a: &Plane, f: &Plane) -> Result<f64, MetricsError> {
    non_empty(f, 1, 1, "mi")?;
    same_size(a, f)?;
    let (qa, qf) = (mi_bins(a), mi_bins(f));
    let mut joint = vec![0u64; 256 * 256];
    let (mut ha, mut hf) = ([0u64; 256], [0u64; 256]);
    for (&i, &j) in qa.iter().zip(&qf) {
        joint[i * 256 + j] += 1;
        ha[i] += 1;
        hf[j] += 1;
    }
    let n = f.len() as f64;
    Ok(
        entropy_nat(ha.into_iter(), n) + entropy_nat(hf.into_iter(), n)
            - entropy_nat(joint.into_iter(), n),
    )
}

/// VIFB fusion MI: `MI(A,F) + MI(B,F)` in nats.
pub fn mi(a: &Plane, b: &Plane, f: &Plane) -> Result<f64, MetricsError> {
    Ok(mi_pair(a, f)? + mi_pair(b, f)?)
}

/// Pearson correlation of two planes; undefined (error) when either is constant.
pub fn pearson(x: &Plane, y: &Plane) -> Result<f64, MetricsError> {
    non_empty(x, 1, 1, "cc")?;
    same_size(x, y)?;
    let (mx, my) = (mean(&x.data), mean(&y.data));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (&a, &b) in x.data.iter().zip(&y.data) {
        let (da, db) = (a - mx, b - my);
        sxy += da * db;
        sxx += da * da;
        syy += db * db;
    }
    if sxx == 0.0 || syy == 0.0 {
        return Err(MetricsError::Undefined {
            metric: "cc",
            reason: "a constant image has no correlation",
        });
    }
    Ok(sxy / (sxx * syy).sqrt())
}

/// Fusion CC, CDDFuse `Evaluator.CC`: `(r(A,F) + r(B,F))/2` with Pearson `r`.
pub fn cc(a: &Plane, b: &Plane, f: &Plane) -> Result<f64, MetricsError> {
    Ok((pearson(a, f)? + pearson(b, f)?) / 2.0)
}

fn sse(a: &Plane, f: &Plane) -> Result<f64, MetricsError> {
    non_empty(f, 1, 1, "psnr")?;
    same_size(a, f)?;
    Ok(a.data
        .iter()
        .zip(&f.data)
        .map(|(x, y)| (x - y) * (x - y))
        .sum())
}

/// The PSNR convention a number was computed with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum PsnrConvention {
    /// Standard `10·log10(peak²/MSE)` with `MSE = (mean((A−F)²) + mean((B−F)²))/2`.
    Standard {
        /// Peak value (255 for 8-bit images).
        peak: f64,
    },
    /// VIFB `metricsPsnr.m` (non-standard): `q(X,F) = sqrt(SSE)/(M·N)`,
    /// `PSNR = 20·log10(255/sqrt((q(A,F)+q(B,F))/2))`; grows with image size.
    Vifb,
    /// CDDFuse: `10·log10(max(F)²/MSE)`, the standard MSE with the fused image's maximum as peak.
    CddFuse,
}

/// PSNR in dB of `F` against both sources; identical images (zero error) are undefined.
pub fn psnr(a: &Plane, b: &Plane, f: &Plane, conv: PsnrConvention) -> Result<f64, MetricsError> {
    let (sa, sb) = (sse(a, f)?, sse(b, f)?);
    let n = f.len() as f64;
    let zero = MetricsError::Undefined {
        metric: "psnr",
        reason: "the fused image equals both sources (zero error)",
    };
    match conv {
        PsnrConvention::Standard { peak } => {
            let mse = (sa / n + sb / n) / 2.0;
            if mse == 0.0 {
                return Err(zero);
            }
            Ok(10.0 * (peak * peak / mse).log10())
        }
        PsnrConvention::Vifb => {
            let q = (sa.sqrt() / n + sb.sqrt() / n) / 2.0;
            if q == 0.0 {
                return Err(zero);
            }
            Ok(20.0 * (255.0 / q.sqrt()).log10())
        }
        PsnrConvention::CddFuse => {
            let mse = (sa / n + sb / n) / 2.0;
            let peak = f.data.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(v));
            if mse == 0.0 || peak <= 0.0 {
                return Err(zero);
            }
            Ok(10.0 * (peak * peak / mse).log10())
        }
    }
}

/// VIFB RMSE (`metricsRmse.m`): `(q(A,F)+q(B,F))/2` with `q = sqrt(SSE)/(M·N)`.
pub fn rmse_vifb(a: &Plane, b: &Plane, f: &Plane) -> Result<f64, MetricsError> {
    let n = f.len() as f64;
    Ok((sse(a, f)?.sqrt() / n + sse(b, f)?.sqrt() / n) / 2.0)
}

/// SSIM window and covariance settings, following scikit-image's `structural_similarity`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum SsimWindow {
    /// Gaussian σ = 1.5, radius `int(3.5σ+0.5)` = 5 (11×11), biased variances: VIFB
    /// `metricsSsim.m` and skimage `gaussian_weights=True, use_sample_covariance=False`.
    Gaussian,
    /// skimage defaults: 7×7 uniform window, sample covariance (`NP/(NP−1)`).
    Uniform7,
}

/// One line of normalised weights for a window of odd length.
fn ssim_weights(win: SsimWindow) -> Vec<f64> {
    match win {
        SsimWindow::Gaussian => {
            let sigma: f64 = 1.5;
            let radius = (3.5 * sigma + 0.5) as i64;
            let w: Vec<f64> = (-radius..=radius)
                .map(|x| (-0.5 * (x * x) as f64 / (sigma * sigma)).exp())
                .collect();
            let s: f64 = w.iter().sum();
            w.into_iter().map(|v| v / s).collect()
        }
        SsimWindow::Uniform7 => vec![1.0 / 7.0; 7],
    }
}

/// Separable correlation keeping only the 'valid' area (no padding): output is
/// `(w−k+1) × (h−k+1)`. Equivalent to skimage's filter-then-crop, whose cropped area
/// never reads the padded border.
fn filter_valid(src: &[f64], w: usize, h: usize, k: &[f64]) -> Vec<f64> {
    let n = k.len();
    let (ow, oh) = (w + 1 - n, h + 1 - n);
    // vertical pass first: tmp is ow... no, full width × oh
    let mut tmp = vec![0.0; w * oh];
    for r in 0..oh {
        let out = &mut tmp[r * w..(r + 1) * w];
        for (t, &kt) in k.iter().enumerate() {
            let row = &src[(r + t) * w..(r + t + 1) * w];
            for (o, &v) in out.iter_mut().zip(row) {
                *o += kt * v;
            }
        }
    }
    let mut dst = vec![0.0; ow * oh];
    for r in 0..oh {
        let row = &tmp[r * w..(r + 1) * w];
        let out = &mut dst[r * ow..(r + 1) * ow];
        for (t, &kt) in k.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(&row[t..t + ow]) {
                *o += kt * v;
            }
        }
    }
    dst
}

/// Local statistics of one image reused across pairs: μ and E[x²] over the window.
struct SsimStats {
    x: Vec<f64>,
    mu: Vec<f64>,
    mu_xx: Vec<f64>,
}

fn ssim_stats(p: &Plane, k: &[f64]) -> SsimStats {
    let sq: Vec<f64> = p.data.iter().map(|v| v * v).collect();
    SsimStats {
        x: p.data.clone(),
        mu: filter_valid(&p.data, p.width, p.height, k),
        mu_xx: filter_valid(&sq, p.width, p.height, k),
    }
}

fn ssim_from_stats(
    a: &SsimStats,
    f: &SsimStats,
    w: usize,
    h: usize,
    k: &[f64],
    win: SsimWindow,
    data_range: f64,
) -> f64 {
    let prod: Vec<f64> = a.x.iter().zip(&f.x).map(|(x, y)| x * y).collect();
    let mu_xy = filter_valid(&prod, w, h, k);
    let np = (k.len() * k.len()) as f64;
    let cov_norm = match win {
        SsimWindow::Gaussian => 1.0,
        SsimWindow::Uniform7 => np / (np - 1.0),
    };
    let c1 = (0.01 * data_range).powi(2);
    let c2 = (0.03 * data_range).powi(2);
    let mut sum = 0.0;
    for (i, &m_xy) in mu_xy.iter().enumerate() {
        let (ux, uy) = (a.mu[i], f.mu[i]);
        let vx = cov_norm * (a.mu_xx[i] - ux * ux);
        let vy = cov_norm * (f.mu_xx[i] - uy * uy);
        let vxy = cov_norm * (m_xy - ux * uy);
        let num = (2.0 * ux * uy + c1) * (2.0 * vxy + c2);
        let den = (ux * ux + uy * uy + c1) * (vx + vy + c2);
        sum += num / den;
    }
    sum / mu_xy.len() as f64
}

/// Mean SSIM of one pair over the valid area (skimage `structural_similarity` with
/// `data_range`, window as `win`). Needs an image at least as large as the window.
pub fn ssim_pair(
    x: &Plane,
    y: &Plane,
    win: SsimWindow,
    data_range: f64,
) -> Result<f64, MetricsError> {
    same_size(x, y)?;
    let k = ssim_weights(win);
    non_empty(x, k.len(), k.len(), "ssim")?;
    let (sx, sy) = (ssim_stats(x, &k), ssim_stats(y, &k));
    Ok(ssim_from_stats(
        &sx, &sy, x.width, x.height, &k, win, data_range,
    ))
}

/// VIFB fusion SSIM: `ssim(A,F) + ssim(B,F)`.
pub fn ssim(
    a: &Plane,
    b: &Plane,
    f: &Plane,
    win: SsimWindow,
    data_range: f64,
) -> Result<f64, MetricsError> {
    same_size(a, f)?;
    same_size(b, f)?;
    let k = ssim_weights(win);
    non_empty(f, k.len(), k.len(), "ssim")?;
    let sf_ = ssim_stats(f, &k);
    let (sa, sb) = (ssim_stats(a, &k), ssim_stats(b, &k));
    let (w, h) = (f.width, f.height);
    Ok(ssim_from_stats(&sa, &sf_, w, h, &k, win, data_range)
        + ssim_from_stats(&sb, &sf_, w, h, &k, win, data_range))
}

/// Every metric of one fused image against its two sources, each named by its convention.
/// `None` marks a value undefined on this input (see `notes`); it serialises as `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MetricReport {
    /// Population SD of F (VIFB).
    pub sd: Option<f64>,
    /// Average gradient, VIFB divisor (M−1)(N−1).
    pub ag_vifb: Option<f64>,
    /// Spatial frequency, VIFB divisors M·N.
    pub sf_vifb: Option<f64>,
    /// Standard PSNR, peak 255, dB.
    pub psnr_standard_db: Option<f64>,
    /// VIFB (non-standard) PSNR, dB.
    pub psnr_vifb_db: Option<f64>,
    /// CC = (r(A,F)+r(B,F))/2.
    pub cc: Option<f64>,
    /// Entropy in bits, VIFB floor binning.
    pub en_bits: Option<f64>,
    /// MI(A,F)+MI(B,F) in nats, VIFB binning.
    pub mi_nats: Option<f64>,
    /// SSIM(A,F)+SSIM(B,F), Gaussian 11×11 σ 1.5, biased variances, valid area.
    pub ssim_gaussian: Option<f64>,
    /// Why a value is `None`, one line per missing value.
    pub notes: Vec<String>,
}

impl MetricReport {
    /// Computes every metric on 0..255 planes; sizes must match.
    pub fn compute(a: &Plane, b: &Plane, f: &Plane) -> Result<Self, MetricsError> {
        same_size(a, f)?;
        same_size(b, f)?;
        non_empty(f, 1, 1, "metrics")?;
        let mut notes = Vec::new();
        let mut keep = |name: &str, r: Result<f64, MetricsError>| match r {
            Ok(v) if v.is_finite() => Some(v),
            Ok(v) => {
                notes.push(format!("{name}: not finite (`{v}`)"));
                None
            }
            Err(e) => {
                notes.push(format!("{name}: {e}"));
                None
            }
        };
        Ok(Self {
            sd: keep("sd", sd(f)),
            ag_vifb: keep("ag_vifb", ag(f, AgConvention::Vifb)),
            sf_vifb: keep("sf_vifb", sf(f, SfConvention::Vifb)),
            psnr_standard_db: keep(
                "psnr_standard_db",
                psnr(a, b, f, PsnrConvention::Standard { peak: 255.0 }),
            ),
            psnr_vifb_db: keep("psnr_vifb_db", psnr(a, b, f, PsnrConvention::Vifb)),
            cc: keep("cc", cc(a, b, f)),
            en_bits: keep("en_bits", en(f, EnBinning::Floor)),
            mi_nats: keep("mi_nats", mi(a, b, f)),
            ssim_gaussian: keep("ssim_gaussian", ssim(a, b, f, SsimWindow::Gaussian, 255.0)),
            notes,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_image_sd_zero_cc_undefined() {
        let c = Plane::from_fn(8, 8, |_, _| 7.0);
        let v = Plane::from_fn(8, 8, |r, c| (r * 8 + c) as f64);
        assert_eq!(sd(&c).unwrap(), 0.0);
        assert!(matches!(
            cc(&v, &v, &c),
            Err(MetricsError::Undefined { .. })
        ));
        let rep = MetricReport::compute(&v, &v, &c).unwrap();
        assert_eq!(rep.cc, None);
        assert!(rep.notes.iter().any(|n| n.starts_with("cc:")));
        let js = serde_json::to_string(&rep).unwrap();
        assert!(!js.contains("NaN") && js.contains("\"cc\":null"));
    }

    #[test]
    fn empty_and_mismatch_are_errors() {
        let e = Plane::new(0, 0, vec![]).unwrap();
        assert!(matches!(sd(&e), Err(MetricsError::Empty { .. })));
        let a = Plane::from_fn(4, 3, |_, _| 1.0);
        let b = Plane::from_fn(3, 4, |_, _| 1.0);
        assert!(matches!(
            pearson(&a, &b),
            Err(MetricsError::SizeMismatch { .. })
        ));
        assert!(matches!(
            Plane::new(2, 2, vec![1.0]),
            Err(MetricsError::BadLength { .. })
        ));
        assert!(matches!(
            Plane::new(1, 1, vec![f64::NAN]),
            Err(MetricsError::NonFinite { .. })
        ));
    }

    #[test]
    fn identical_images_psnr_undefined_ssim_two() {
        let v = Plane::from_fn(16, 16, |r, c| ((r * 13 + c * 7) % 256) as f64);
        assert!(psnr(&v, &v, &v, PsnrConvention::Vifb).is_err());
        let s = ssim(&v, &v, &v, SsimWindow::Gaussian, 255.0).unwrap();
        assert!((s - 2.0).abs() < 1e-12);
    }
}
