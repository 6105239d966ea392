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
    /// Row `y` (callers keep `y` in range).
    fn row(&self, y: usize) -> &[f64] {
        &self.data[y * self.width..(y + 1) * self.width]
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

/// `Σ x` with four interleaved accumulators (vectorisable; at least as accurate as one).
#[inline(always)]
fn sum4(x: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let chunks = x.chunks_exact(4);
    let tail: f64 = chunks.remainder().iter().sum();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// Standard deviation, VIFB `metricsVariance.m`: `sqrt(Σ(F−μ)²/(M·N))` (population SD,
/// `numpy.std(F)`). A constant image gives 0.
pub fn sd(f: &Plane) -> Result<f64, MetricsError> {
    non_empty(f, 1, 1, "sd")?;
    let mu = sum4(&f.data) / f.len() as f64;
    let ss = sum_sq_diff_const(&f.data, mu);
    Ok((ss / f.len() as f64).sqrt())
}

/// `Σ_c √((gx² + gy²)/2)` over row `r` of `f` (at least 2×2) with numpy `gradient`:
/// central differences inside, one-sided at the borders; `line` (width `w`) is scratch.
#[inline(always)]
fn ag_row(f: &Plane, r: usize, line: &mut [f64]) -> f64 {
    let (w, h) = (f.width, f.height);
    let fr = f.row(r);
    // `inv` is 1 or 1/2: multiplying by it is exactly dividing by 1 or 2, without a division
    let (up, dn, inv) = if r == 0 {
        (fr, f.row(1), 1.0)
    } else if r == h - 1 {
        (f.row(r - 1), fr, 1.0)
    } else {
        (f.row(r - 1), f.row(r + 1), 0.5)
    };
    let g = |gx: f64, gy: f64| ((gx * gx + gy * gy) * 0.5).sqrt();
    line[0] = g(fr[1] - fr[0], (dn[0] - up[0]) * inv);
    line[w - 1] = g(fr[w - 1] - fr[w - 2], (dn[w - 1] - up[w - 1]) * inv);
    let inner = line[1..w - 1]
        .iter_mut()
        .zip(fr[2..].iter().zip(&fr[..w - 2]))
        .zip(up[1..w - 1].iter().zip(&dn[1..w - 1]));
    for ((o, (&xp, &xm)), (&u, &d)) in inner {
        *o = g((xp - xm) * 0.5, (d - u) * inv);
    }
    sum4(&line[..w])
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
    let mut line = vec![0.0; w];
    let sum: f64 = (0..h).map(|r| ag_row(f, r, &mut line)).sum();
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
        let row = f.row(r);
        rf += sum_sq_diff(&row[1..], &row[..w - 1]);
        if r > 0 {
            cf += sum_sq_diff(row, f.row(r - 1));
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

/// The EN bin of `v` with VIFB's `floor`: `floor(v)` clamped to 0..=255, by truncation
/// (no libm call per pixel; equal to `floor` after the clamp for every finite `v`).
#[inline]
fn en_bin_floor(v: f64) -> usize {
    // truncation of a value in [0, 255] is its floor; `clamp` keeps the bin in range
    (v.clamp(0.0, 255.0) as i32 & 255) as usize
}

/// Shannon entropy in bits of a histogram of `n` values.
fn entropy_bits(hist: &[u64], n: f64) -> f64 {
    // `0.0 +` turns the −0.0 of a one-bin histogram into 0.0
    0.0 - hist
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let p = c as f64 / n;
            p * p.log2()
        })
        .sum::<f64>()
}

/// Shannon entropy in bits of the 256-bin histogram of `F`; values outside 0..255 are
/// clamped into the first or last bin.
pub fn en(f: &Plane, binning: EnBinning) -> Result<f64, MetricsError> {
    non_empty(f, 1, 1, "en")?;
    let mut hist = [0u64; 256];
    for &v in &f.data {
        let b = match binning {
            EnBinning::Floor => en_bin_floor(v),
            EnBinning::Round => v.round_ties_even().clamp(0.0, 255.0) as usize,
        };
        hist[b] += 1;
    }
    Ok(entropy_bits(&hist, f.len() as f64))
}

/// Smallest and largest value (`lo > hi` for an empty slice); planes are finite.
fn min_max(x: &[f64]) -> (f64, f64) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let chunks = x.chunks_exact(2);
    for &v in chunks.remainder() {
        lo[0] = if v < lo[0] { v } else { lo[0] };
        hi[0] = if v > hi[0] { v } else { hi[0] };
    }
    for c in chunks {
        for i in 0..2 {
            lo[i] = if c[i] < lo[i] { c[i] } else { lo[i] };
            hi[i] = if c[i] > hi[i] { c[i] } else { hi[i] };
        }
    }
    (lo[0].min(lo[1]), hi[0].max(hi[1]))
}

/// VIFB `metricsMutinf.m` quantisation of one plane: min–max normalise to [0,1], then
/// `round(x·255)` half away from zero (MATLAB `int16`); a constant image maps to bin 0.
#[derive(Clone, Copy)]
struct MiQuant {
    lo: f64,
    span: f64,
}

impl MiQuant {
    fn of(x: &Plane) -> Self {
        let (lo, hi) = min_max(&x.data);
        Self::from_range(lo, hi)
    }

    fn from_range(lo: f64, hi: f64) -> Self {
        Self { lo, span: hi - lo }
    }

    /// [`MiQuant::bins`] without a division per pixel: `y' = (v − lo)·(255/span)` is within
    /// a few ulps (< 1e-12 at 255) of the exact `(v − lo)/span·255`, so both round alike
    /// unless `y'` lies within 1e-6 of a half; a chunk of 64 pixels with such a pixel is
    /// redone exactly (test `fast_bins_equal_exact_bins`). Halves are common in practice
    /// (an integer image with range 1..255 maps 128 to 127.5; a constant column at a range's
    /// midpoint lands on one in every row), so the redo is per chunk, not per row.
    #[inline(always)]
    fn bins_fast(self, x: &[f64], out: &mut [u32]) {
        if self.span <= 0.0 {
            out.fill(0);
            return;
        }
        let s = 255.0 / self.span;
        // adding 2^52 rounds a value in [0, 255] to an integer (half to even) that is then
        // the low bits of the sum: no float-to-integer conversion per pixel; it equals
        // `round` (half away from zero) everywhere but at halves, which are redone exactly
        const MAGIC: f64 = 4_503_599_627_370_496.0;
        for (oc, xc) in out.chunks_mut(64).zip(x.chunks(64)) {
            let mut near_half = false;
            for (o, &v) in oc.iter_mut().zip(xc) {
                let y = ((v - self.lo) * s).clamp(0.0, 255.0);
                let z = y + MAGIC;
                near_half |= ((y - (z - MAGIC)).abs() - 0.5).abs() < 1e-6;
                *o = z.to_bits() as u32;
            }
            if near_half {
                self.bins(xc, oc);
            }
        }
    }

    /// The bins of a row, into `out` (same length). Rounding is done by truncation and a
    /// comparison of the fraction: exactly `round` for the non-negative values here,
    /// branch-free, without a libm call per pixel.
    #[inline]
    fn bins(self, x: &[f64], out: &mut [u32]) {
        if self.span <= 0.0 {
            out.fill(0);
            return;
        }
        for (o, &v) in out.iter_mut().zip(x) {
            let y = ((v - self.lo) / self.span * 255.0).clamp(0.0, 255.0);
            let t = y as u32;
            *o = t + u32::from(y - f64::from(t) >= 0.5);
        }
    }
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

/// Adds the pixel pairs of binned rows `x`, `f` to a 256×256 joint histogram
/// (`joint[i·256 + j]`).
#[inline]
fn add_joint(joint: &mut [u64], x: &[u32], f: &[u32]) {
    for (&i, &j) in x.iter().zip(f) {
        if let Some(c) = joint.get_mut(((i << 8) | j) as usize) {
            *c += 1;
        }
    }
}

/// MI in nats from a 256×256 joint histogram of `n` pixels: `H(X) + H(F) − H(X,F)` with the
/// marginals summed out of the joint.
fn mi_from_joint(joint: &[u64], n: f64) -> f64 {
    let (mut hx, mut hf) = ([0u64; 256], [0u64; 256]);
    for (i, row) in joint.chunks_exact(256).enumerate() {
        for (j, &c) in row.iter().enumerate() {
            hx[i] += c;
            hf[j] += c;
        }
    }
    entropy_nat(hx.into_iter(), n) + entropy_nat(hf.into_iter(), n)
        - entropy_nat(joint.iter().copied(), n)
}

/// Mutual information of one pair in nats, VIFB binning (256×256 joint histogram).
pub fn mi_pair(a: &Plane, f: &Plane) -> Result<f64, MetricsError> {
    non_empty(f, 1, 1, "mi")?;
    same_size(a, f)?;
    let mut joint = vec![0u64; 256 * 256];
    let (mut qa, mut qf) = (vec![0u32; f.width], vec![0u32; f.width]);
    let (ma, mf) = (MiQuant::of(a), MiQuant::of(f));
    for y in 0..f.height {
        ma.bins(a.row(y), &mut qa);
        mf.bins(f.row(y), &mut qf);
        add_joint(&mut joint, &qa, &qf);
    }
    Ok(mi_from_joint(&joint, f.len() as f64))
}

/// VIFB fusion MI: `MI(A,F) + MI(B,F)` in nats.
pub fn mi(a: &Plane, b: &Plane, f: &Plane) -> Result<f64, MetricsError> {
    Ok(mi_pair(a, f)? + mi_pair(b, f)?)
}

/// Pearson correlation of two planes; undefined (error) when either is constant.
pub fn pearson(x: &Plane, y: &Plane) -> Result<f64, MetricsError> {
    non_empty(x, 1, 1, "cc")?;
    same_size(x, y)?;
    let n = x.len() as f64;
    let (mx, my) = (sum4(&x.data) / n, sum4(&y.data) / n);
    let mut acc = [[0.0f64; 2]; 3];
    let (cx, cy) = (x.data.chunks_exact(2), y.data.chunks_exact(2));
    for (&a, &b) in cx.remainder().iter().zip(cy.remainder()) {
        let (da, db) = (a - mx, b - my);
        acc[0][0] += da * db;
        acc[1][0] += da * da;
        acc[2][0] += db * db;
    }
    for (a, b) in cx.zip(cy) {
        for i in 0..2 {
            let (da, db) = (a[i] - mx, b[i] - my);
            acc[0][i] += da * db;
            acc[1][i] += da * da;
            acc[2][i] += db * db;
        }
    }
    let [sxy, sxx, syy] = acc.map(|t| t[0] + t[1]);
    pearson_from(sxy, sxx, syy)
}

/// Pearson `r` from the central sums `Σ dx·dy`, `Σ dx²`, `Σ dy²`.
fn pearson_from(sxy: f64, sxx: f64, syy: f64) -> Result<f64, MetricsError> {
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
    Ok(sum_sq_diff(&a.data, &f.data))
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
    psnr_from_sse(sa, sb, f, conv)
}

/// PSNR from the two sums of squared errors `sa = SSE(A,F)`, `sb = SSE(B,F)`.
fn psnr_from_sse(sa: f64, sb: f64, f: &Plane, conv: PsnrConvention) -> Result<f64, MetricsError> {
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

/// `out[i] = k[r]·src(r)[i] + Σ_{t<r} k[t]·(src(t)[i] + src(L−1−t)[i])` for a symmetric
/// kernel `k` of odd length `L = 2r+1`: the mirrored taps are folded (one multiply per pair).
/// The window lengths of [`SsimWindow`] (11 and 7) take a path with the length known at
/// compile time, one pass over `out` with every tap in registers; other lengths fall back to
/// a tap-by-tap loop. With `unit_center` the caller promises `k[r] = 1` and its multiply is
/// skipped (the SSIM sweep's vertical taps are `k/k[r]`, its horizontal ones `k·k[r]`).
#[inline(always)]
fn folded_sum<'a>(out: &mut [f64], k: &[f64], unit_center: bool, src: impl Fn(usize) -> &'a [f64]) {
    match (k.len(), unit_center) {
        (11, true) => folded_fixed::<11, 5, true>(out, k, src),
        (11, false) => folded_fixed::<11, 5, false>(out, k, src),
        (7, true) => folded_fixed::<7, 3, true>(out, k, src),
        (7, false) => folded_fixed::<7, 3, false>(out, k, src),
        _ => folded_any(out, k, src),
    }
}

#[inline(always)]
fn folded_fixed<'a, const L: usize, const R: usize, const UNIT: bool>(
    out: &mut [f64],
    k: &[f64],
    src: impl Fn(usize) -> &'a [f64],
) {
    let n = out.len();
    let rows: [&[f64]; L] = std::array::from_fn(|t| &src(t)[..n]);
    let kk: [f64; L] = std::array::from_fn(|t| k[t]);
    for (i, o) in out.iter_mut().enumerate() {
        let mut s = if UNIT { rows[R][i] } else { kk[R] * rows[R][i] };
        for t in 0..R {
            s += kk[t] * (rows[t][i] + rows[L - 1 - t][i]);
        }
        *o = s;
    }
}

fn folded_any<'a>(out: &mut [f64], k: &[f64], src: impl Fn(usize) -> &'a [f64]) {
    let n = out.len();
    let l = k.len();
    let r = l / 2;
    for (o, &c) in out.iter_mut().zip(&src(r)[..n]) {
        *o = k[r] * c;
    }
    for (t, &kt) in k[..r].iter().enumerate() {
        let (a0, a1) = (&src(t)[..n], &src(l - 1 - t)[..n]);
        for ((o, &u0), &u1) in out.iter_mut().zip(a0).zip(a1) {
            *o += kt * (u0 + u1);
        }
    }
}

/// Output rows per block of the SSIM sweep's vertical pass.
const BLOCK: usize = 4;

/// The vertical pass of `rows` (≤ [`BLOCK`]) consecutive output rows: line `b` of `out`
/// (each `n` long) is [`folded_sum`] with unit centre over the source lines
/// `src(b) … src(b + L − 1)`. The block's rows are computed column by column, so a source
/// line's values are loaded once for every output row that uses them; each value is the
/// same sum, in the same order, as [`folded_sum`]'s.
#[inline(always)]
fn folded_rows<'a>(
    out: &mut [f64],
    n: usize,
    rows: usize,
    k: &[f64],
    src: impl Fn(usize) -> &'a [f64],
) {
    match (k.len(), rows) {
        (11, BLOCK) => folded_block::<11, 5, BLOCK>(out, n, k, src),
        (7, BLOCK) => folded_block::<7, 3, BLOCK>(out, n, k, src),
        _ => {
            for (b, line) in out.chunks_exact_mut(n).take(rows).enumerate() {
                folded_sum(line, k, true, |t| src(b + t));
            }
        }
    }
}

#[inline(always)]
fn folded_block<'a, const L: usize, const R: usize, const B: usize>(
    out: &mut [f64],
    n: usize,
    k: &[f64],
    src: impl Fn(usize) -> &'a [f64],
) {
    // the L + B − 1 source lines (at most 16 here); the unused tail stays empty
    let lines: [&[f64]; 16] =
        std::array::from_fn(|t| if t < L + B - 1 { &src(t)[..n] } else { &[] });
    let mut chunks = out.chunks_exact_mut(n);
    let outs: [&mut [f64]; B] = std::array::from_fn(|_| chunks.next().unwrap_or(&mut []));
    let mut outs = outs.map(|o| &mut o[..n]);
    let kk: [f64; L] = std::array::from_fn(|t| k[t]);
    for i in 0..n {
        for (b, o) in outs.iter_mut().enumerate() {
            let mut s = lines[R + b][i];
            for t in 0..R {
                s += kk[t] * (lines[t + b][i] + lines[L - 1 - t + b][i]);
            }
            o[i] = s;
        }
    }
}

#[derive(Clone, Copy)]
struct SsimConsts {
    c1: f64,
    c2: f64,
    cov_norm: f64,
}

/// SSIM's numerator and denominator of one window from μx, μf, mean(x² + f²) and mean(x·f):
/// `(2μxμf + C1)(2σxf + C2)` and `(μx² + μf² + C1)(σx² + σf² + C2)`, with
/// `σx² + σf² = mean(x² + f²) − μx² − μf²` and `σxf = mean(x·f) − μxμf`, both times the
/// sample-covariance factor when `SAMPLE` (skipped for the Gaussian window, where it is 1).
#[inline(always)]
fn ssim_terms<const SAMPLE: bool>(ux: f64, uy: f64, ss: f64, xf: f64, k: SsimConsts) -> (f64, f64) {
    let m2 = ux * ux + uy * uy;
    let (mut vsum, mut vxy) = (ss - m2, xf - ux * uy);
    if SAMPLE {
        vsum *= k.cov_norm;
        vxy *= k.cov_norm;
    }
    (
        (2.0 * ux * uy + k.c1) * (2.0 * vxy + k.c2),
        (m2 + k.c1) * (vsum + k.c2),
    )
}

/// Σ over one output row of the SSIM map, summed over the pairs, from the filtered lines
/// (`hline`: μf, then μx, mean(x² + f²), mean(x·f) per pair, each `ow` long). Two pairs take
/// one division per pixel: `n_a/d_a + n_b/d_b = (n_a·d_b + n_b·d_a)/(d_a·d_b)`.
#[inline(always)]
fn ssim_line_sum<const SAMPLE: bool>(
    hline: &[f64],
    ow: usize,
    pairs: usize,
    smap: &mut [f64],
    k: SsimConsts,
) -> f64 {
    let line = |q: usize| &hline[q * ow..(q + 1) * ow];
    let mu_f = line(0);
    let smap = &mut smap[..ow];
    if pairs == 2 {
        let (a0, a1, a2) = (line(1), line(2), line(3));
        let (b0, b1, b2) = (line(4), line(5), line(6));
        for (i, o) in smap.iter_mut().enumerate() {
            let uy = mu_f[i];
            let (na, da) = ssim_terms::<SAMPLE>(a0[i], uy, a1[i], a2[i], k);
            let (nb, db) = ssim_terms::<SAMPLE>(b0[i], uy, b1[i], b2[i], k);
            *o = (na * db + nb * da) / (da * db);
        }
        return sum4(smap);
    }
    let mut total = 0.0;
    for j in 0..pairs {
        let q = 1 + 3 * j;
        let (mu_x, m_ss, m_xf) = (line(q), line(q + 1), line(q + 2));
        for (i, o) in smap.iter_mut().enumerate() {
            let (num, den) = ssim_terms::<SAMPLE>(mu_x[i], mu_f[i], m_ss[i], m_xf[i], k);
            *o = num / den;
        }
        total += sum4(smap);
    }
    total
}

/// Σ over the planes `x` of `others` of the mean SSIM of `f` against `x` over the valid area,
/// in one streaming sweep (NaN if a size does not fit). SSIM needs, per window, μx, μf,
/// σx² + σf² and σxf; so per pair only the window means of x, of `x² + f²` and of `x·f` are
/// filtered, and μf once for all pairs (`1 + 3·others.len()` quantities: 7 for the fusion
/// SSIM's two pairs, not 8). The two product rows per pair go through a ring of
/// `L + BLOCK − 1` rows (each product formed once per pixel); the linear quantities are
/// filtered straight from the planes' rows. The vertical pass makes [`BLOCK`] column-sum lines
/// at a time ([`folded_rows`]), the horizontal pass one output row from each, both with
/// folded taps: no full-size intermediate image. `on_row(y)` is called once per source row,
/// in order, right after row `y` entered the ring, so a caller can gather other statistics in
/// the same sweep while the row is hot. Planes must share `f`'s size, at least `L × L`.
///
/// With `wide`, the sweep runs as compiled for AVX2 where the CPU has it ([`wide`]); the
/// values are bit-identical either way.
fn ssim_shared(
    f: &Plane,
    others: &[&Plane],
    win: SsimWindow,
    data_range: f64,
    on_row: &mut dyn FnMut(usize),
    wide: bool,
) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if wide {
        if let Some(v) = wide::ssim(f, others, win, data_range, on_row) {
            return v;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = wide;
    ssim_sweep(f, others, win, data_range, on_row)
}

/// The body of [`ssim_shared`], inlined into each build of it.
#[inline(always)]
fn ssim_sweep(
    f: &Plane,
    others: &[&Plane],
    win: SsimWindow,
    data_range: f64,
    on_row: &mut dyn FnMut(usize),
) -> f64 {
    let k = ssim_weights(win);
    let l = k.len();
    let (w, h) = (f.width, f.height);
    if w < l || h < l || others.iter().any(|o| o.width != w || o.height != h) {
        return f64::NAN;
    }
    // the 2-D window weight k[u]·k[v] as (k[u]/k[r])·(k[v]·k[r]): the vertical taps have a
    // centre of exactly 1, one multiply per pixel and quantity fewer
    let kc = k[l / 2];
    let kv: Vec<f64> = k.iter().map(|&t| t / kc).collect();
    let kh: Vec<f64> = k.iter().map(|&t| t * kc).collect();
    let (ow, oh) = (w + 1 - l, h + 1 - l);
    // ring quantities: per other j, 2j = x² + f², 2j + 1 = x·f
    let nr = 2 * others.len();
    // filtered lines: 0 = f, per other j: 1 + 3j = x, 2 + 3j = x² + f², 3 + 3j = x·f
    let nq = 1 + 3 * others.len();
    // the ring holds the products of the `l + BLOCK - 1` source rows of one block of output
    // rows; the vertical pass writes `BLOCK` lines per quantity
    let slots = l + BLOCK - 1;
    let mut ring = vec![0.0; nr * slots * w];
    let mut vline = vec![0.0; BLOCK * nq * w];
    let mut hline = vec![0.0; nq * ow];
    let np = (l * l) as f64;
    let cov_norm = match win {
        SsimWindow::Gaussian => 1.0,
        SsimWindow::Uniform7 => np / (np - 1.0),
    };
    let c1 = (0.01 * data_range).powi(2);
    let c2 = (0.03 * data_range).powi(2);
    let consts = SsimConsts { c1, c2, cov_norm };
    let mut total = 0.0f64;
    let mut smap = vec![0.0; ow];
    // the products of source row y go to ring slot y % slots (a function, not a closure, so
    // that it is inlined into each build of the sweep)
    #[inline(always)]
    fn fill(ring: &mut [f64], f: &Plane, others: &[&Plane], slots: usize, y: usize) {
        let w = f.width;
        let slot = y % slots;
        let at = |q: usize| (q * slots + slot) * w;
        let fr = f.row(y);
        for (j, x) in others.iter().enumerate() {
            let xr = x.row(y);
            let (s, p) = ring[at(2 * j)..at(2 * j + 1) + w].split_at_mut(slots * w);
            for (((s, p), &v), &u) in s[..w].iter_mut().zip(&mut p[..w]).zip(xr).zip(fr) {
                *s = v * v + u * u;
                *p = v * u;
            }
        }
    }
    for y in 0..l - 1 {
        fill(&mut ring, f, others, slots, y);
        on_row(y);
    }
    // output rows in blocks of BLOCK: the vertical pass of a block reads each source row's
    // column once for all the block's rows (`folded_rows`), a quarter of the reads from L2
    // of one row at a time; every output value is summed in the same order either way
    let mut y0 = 0;
    while y0 < oh {
        let rows = BLOCK.min(oh - y0);
        for y in y0 + l - 1..y0 + l - 1 + rows {
            fill(&mut ring, f, others, slots, y);
            on_row(y);
        }
        for q in 0..nq {
            let ring = &ring;
            let out = &mut vline[q * BLOCK * w..(q * BLOCK + rows) * w];
            let at = |t: usize| -> &[f64] {
                match q {
                    0 => f.row(y0 + t),
                    _ if q % 3 == 1 => others[q / 3].row(y0 + t),
                    _ => {
                        let rq = 2 * ((q - 1) / 3) + usize::from(q % 3 == 0);
                        let slot = (y0 + t) % slots;
                        &ring[(rq * slots + slot) * w..(rq * slots + slot + 1) * w]
                    }
                }
            };
            folded_rows(out, w, rows, &kv, at);
        }
        for b in 0..rows {
            for q in 0..nq {
                let v = &vline[(q * BLOCK + b) * w..(q * BLOCK + b + 1) * w];
                folded_sum(&mut hline[q * ow..(q + 1) * ow], &kh, false, |t| {
                    &v[t..t + ow]
                });
            }
            total += if cov_norm == 1.0 {
                ssim_line_sum::<false>(&hline, ow, others.len(), &mut smap, consts)
            } else {
                ssim_line_sum::<true>(&hline, ow, others.len(), &mut smap, consts)
            };
        }
        y0 += rows;
    }
    total / (ow * oh) as f64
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
    Ok(ssim_shared(y, &[x], win, data_range, &mut |_| {}, true))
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
    Ok(ssim_shared(f, &[a, b], win, data_range, &mut |_| {}, true))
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
    ///
    /// The values are those of the single-metric functions ([`sd`], [`ag`], [`sf`], [`psnr`],
    /// [`cc`], [`en`], [`mi`], [`ssim`]) up to summation order, but computed in two sweeps
    /// over the images instead of about twenty: one for the means and ranges of A, B and F,
    /// then the shared SSIM sweep ([`ssim`]'s, with F's window statistics used by both pairs),
    /// which hands each row, while it is in cache, to the gathering of every moment,
    /// gradient, difference, histogram and joint histogram.
    ///
    /// On a machine with two cores and an image of at least 2^17 pixels the SSIM sweep and
    /// AG run on a second thread while the first pass and every other sum run on the calling
    /// one (the two halves take about the same time). On an x86-64 CPU with AVX2 both
    /// parts run as compiled for it. The values are bit-identical either way: each part sums
    /// in its own order, and the wider build changes no operation, only how many lanes run
    /// at once.
    pub fn compute(a: &Plane, b: &Plane, f: &Plane) -> Result<Self, MetricsError> {
        Self::compute_with(a, b, f, ReportExec::default())
    }

    /// [`MetricReport::compute`] on the calling thread only (the same values), for a caller
    /// that keeps the second core for other work.
    pub fn compute_one_thread(a: &Plane, b: &Plane, f: &Plane) -> Result<Self, MetricsError> {
        Self::compute_with(
            a,
            b,
            f,
            ReportExec {
                second_thread: false,
                ..ReportExec::default()
            },
        )
    }

    /// [`MetricReport::compute`] with the use of the machine chosen by the caller (the same
    /// values in every case); `ReportExec::BASELINE` is the portable one-thread build, the
    /// benchmarks' same-run baseline.
    pub fn compute_with(
        a: &Plane,
        b: &Plane,
        f: &Plane,
        exec: ReportExec,
    ) -> Result<Self, MetricsError> {
        let split = exec.second_thread && f.len() >= PARALLEL_PIXELS && two_cores();
        Self::compute_inner(a, b, f, split, exec.wide_simd)
    }

    fn compute_inner(
        a: &Plane,
        b: &Plane,
        f: &Plane,
        split: bool,
        wide: bool,
    ) -> Result<Self, MetricsError> {
        same_size(a, f)?;
        same_size(b, f)?;
        non_empty(f, 1, 1, "metrics")?;
        if f.len() > u32::MAX as usize {
            return Err(MetricsError::Undefined {
                metric: "metrics",
                reason: "more than 2^32 pixels (histogram counts are 32-bit)",
            });
        }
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
        let (w, h) = (f.width, f.height);
        let n = f.len() as f64;
        let grad = non_empty(f, 2, 2, "ag");
        let diff = non_empty(f, 2, 2, "sf");
        let win = ssim_weights(SsimWindow::Gaussian).len();
        let (s, fs, ssim_v) = match non_empty(f, win, win, "ssim") {
            // two cores: the SSIM sweep on one, the first pass and every other sum (AG
            // included: the sweep is the longer part) on the other, row by row while the row
            // is in cache; each part sums in the order it does alone, so the values do not
            // depend on the split
            Ok(()) if split => std::thread::scope(|sc| {
                let sweep = sc.spawn(|| {
                    let on_row = &mut |_: usize| {};
                    ssim_shared(f, &[a, b], SsimWindow::Gaussian, 255.0, on_row, wide)
                });
                let mut s = ReportSums::first_pass(a, b, f, wide);
                let mut fs = FusedRowSums::new(w, true, true);
                for y in 0..h {
                    s.rows(a, b, f, y..y + 1, wide);
                    fs.rows(f, y..y + 1, wide);
                }
                // the sweep does not panic on planes that passed the size checks above; if
                // it did, the report is an error rather than the caller torn down
                match sweep.join() {
                    Ok(v) => Ok((s, fs, Ok(v))),
                    Err(_) => Err(MetricsError::Undefined {
                        metric: "ssim",
                        reason: "the SSIM sweep failed",
                    }),
                }
            })?,
            Ok(()) => {
                let mut s = ReportSums::first_pass(a, b, f, wide);
                let mut fs = FusedRowSums::new(w, true, true);
                let on_row = &mut |y: usize| {
                    s.rows(a, b, f, y..y + 1, wide);
                    fs.rows(f, y..y + 1, wide);
                };
                let v = ssim_shared(f, &[a, b], SsimWindow::Gaussian, 255.0, on_row, wide);
                (s, fs, Ok(v))
            }
            Err(e) => {
                let mut s = ReportSums::first_pass(a, b, f, wide);
                let mut fs = FusedRowSums::new(w, true, true);
                s.rows(a, b, f, 0..h, wide);
                fs.rows(f, 0..h, wide);
                (s, fs, Err(e))
            }
        };
        Ok(Self {
            sd: keep("sd", Ok((s.ss_f / n).sqrt())),
            ag_vifb: keep("ag_vifb", grad.map(|()| fs.ag / ((w - 1) * (h - 1)) as f64)),
            sf_vifb: keep(
                "sf_vifb",
                diff.map(|()| (fs.rf / (w * h) as f64 + fs.cf / (w * h) as f64).sqrt()),
            ),
            psnr_standard_db: keep(
                "psnr_standard_db",
                psnr_from_sse(
                    s.sse_a,
                    s.sse_b,
                    f,
                    PsnrConvention::Standard { peak: 255.0 },
                ),
            ),
            psnr_vifb_db: keep(
                "psnr_vifb_db",
                psnr_from_sse(s.sse_a, s.sse_b, f, PsnrConvention::Vifb),
            ),
            cc: keep(
                "cc",
                pearson_from(s.s_af, s.ss_a, s.ss_f)
                    .and_then(|ra| Ok((ra + pearson_from(s.s_bf, s.ss_b, s.ss_f)?) / 2.0)),
            ),
            en_bits: keep("en_bits", Ok(fs.en_bits(n))),
            mi_nats: keep("mi_nats", Ok(s.joint_af.mi(n) + s.joint_bf.mi(n))),
            ssim_gaussian: keep("ssim_gaussian", ssim_v),
            notes,
        })
    }
}

/// How [`MetricReport::compute_with`] may use the machine; the values do not depend on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReportExec {
    /// Run the SSIM sweep on a second thread when the machine has two cores and the image
    /// is large enough to gain from it.
    pub second_thread: bool,
    /// Run the sweeps as compiled for AVX2 when the CPU has it (x86-64; elsewhere, and on a
    /// CPU without it, the build's own instruction set).
    pub wide_simd: bool,
}

impl ReportExec {
    /// One thread, the build's own instruction set: the portable baseline.
    pub const BASELINE: ReportExec = ReportExec {
        second_thread: false,
        wide_simd: false,
    };
}

impl Default for ReportExec {
    /// Both cores and the widest vectors the CPU offers.
    fn default() -> Self {
        ReportExec {
            second_thread: true,
            wide_simd: true,
        }
    }
}

/// From this many pixels on (a quarter of 1242×375), [`MetricReport::compute`] runs its
/// SSIM sweep on a second thread when the machine has a second core: below it, the thread's
/// start costs more than it saves.
const PARALLEL_PIXELS: usize = 1 << 17;

/// Whether the machine has a second core for a split sweep (the metric report's, the
/// hybrid fusion's).
pub(crate) fn two_cores() -> bool {
    std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2)
}

/// `Σ x` (summed exactly as [`sum4`]), smallest and largest value, in one pass over memory:
/// blocks of 1,024 values, each summed and then scanned for its extremes while it is in L1.
/// (One loop doing both made LLVM keep the extremes in a chain of lane shuffles, three
/// times slower than the two simple loops.)
#[inline(always)]
fn sum_min_max(x: &[f64]) -> (f64, f64, f64) {
    let mut acc = [0.0; 4];
    let (mut lo, mut hi) = ([f64::INFINITY; 4], [f64::NEG_INFINITY; 4]);
    let body = x.len() - x.len() % 4;
    for blk in x[..body].chunks(1024) {
        for c in blk.chunks_exact(4) {
            for i in 0..4 {
                acc[i] += c[i];
            }
        }
        for c in blk.chunks_exact(4) {
            for i in 0..4 {
                lo[i] = if c[i] < lo[i] { c[i] } else { lo[i] };
                hi[i] = if c[i] > hi[i] { c[i] } else { hi[i] };
            }
        }
    }
    let rest = &x[body..];
    let tail: f64 = rest.iter().sum();
    for &v in rest {
        lo[0] = lo[0].min(v);
        hi[0] = hi[0].max(v);
    }
    (
        (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail,
        lo.iter().fold(f64::INFINITY, |m, &v| m.min(v)),
        hi.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(v)),
    )
}

/// A 256×256 joint histogram (`[i·256 + j]`) kept as two 32-bit copies, even and odd
/// pixels of a row in different copies: neighbouring pixels of a smooth image often fall in
/// one bin, and one copy would make each increment wait for the previous one's store.
struct JointHist {
    even: Vec<u32>,
    odd: Vec<u32>,
}

impl JointHist {
    fn new() -> Self {
        Self {
            even: vec![0; 65536],
            odd: vec![0; 65536],
        }
    }

    /// Adds the pixel pairs of binned rows `x`, `f` (bins ≤ 255).
    #[inline(always)]
    fn add(&mut self, x: &[u32], f: &[u32]) {
        let (Ok(even), Ok(odd)) = (
            <&mut [u32; 65536]>::try_from(&mut self.even[..]),
            <&mut [u32; 65536]>::try_from(&mut self.odd[..]),
        ) else {
            return;
        };
        let key = |i: u32, j: u32| (((i << 8) | j) & 0xffff) as usize;
        let (cx, cf) = (x.chunks_exact(2), f.chunks_exact(2));
        for (&i, &j) in cx.remainder().iter().zip(cf.remainder()) {
            even[key(i, j)] += 1;
        }
        for (p, q) in cx.zip(cf) {
            even[key(p[0], q[0])] += 1;
            odd[key(p[1], q[1])] += 1;
        }
    }

    /// MI in nats of `n` pixels, as [`mi_from_joint`].
    fn mi(&self, n: f64) -> f64 {
        let count = |k: usize| u64::from(self.even[k]) + u64::from(self.odd[k]);
        let (mut hx, mut hf) = ([0u64; 256], [0u64; 256]);
        for (i, tx) in hx.iter_mut().enumerate() {
            for (j, tf) in hf.iter_mut().enumerate() {
                let c = count(i * 256 + j);
                *tx += c;
                *tf += c;
            }
        }
        entropy_nat(hx.into_iter(), n) + entropy_nat(hf.into_iter(), n)
            - entropy_nat((0..65536).map(count), n)
    }
}

/// Every sum of [`MetricReport::compute`] that reads A or B, apart from SSIM: the means and
/// MI ranges from a first pass over (A, B, F), then, row by row, the central moments,
/// squared errors and the MI histograms ([`FusedRowSums`] has F's own sums).
struct ReportSums {
    ma: f64,
    mb: f64,
    mf: f64,
    qa: MiQuant,
    qb: MiQuant,
    qf: MiQuant,
    ss_f: f64,
    ss_a: f64,
    ss_b: f64,
    s_af: f64,
    s_bf: f64,
    sse_a: f64,
    sse_b: f64,
    joint_af: JointHist,
    joint_bf: JointHist,
    bins: [Vec<u32>; 3],
}

/// The sums of [`MetricReport::compute`] that read F alone (no mean, no range): the
/// gradients, differences and EN histogram, gathered row by row beside [`ReportSums`].
struct FusedRowSums {
    /// Σ √((gx² + gy²)/2), numpy `gradient` (0 for planes under 2×2).
    ag: f64,
    /// Σ horizontal and vertical squared first differences.
    rf: f64,
    cf: f64,
    /// EN (floor) histogram, four copies by column modulo 4 (see [`JointHist`]).
    en_hist: [[u32; 256]; 4],
    line: Vec<f64>,
    /// Gather AG.
    grad: bool,
    /// Gather SF and EN.
    rest: bool,
}

impl FusedRowSums {
    /// Sums for AG when `grad`, for SF and EN when `rest` (so a split report can gather the
    /// two parts on different threads, each in row order).
    fn new(w: usize, grad: bool, rest: bool) -> Self {
        FusedRowSums {
            ag: 0.0,
            rf: 0.0,
            cf: 0.0,
            en_hist: [[0; 256]; 4],
            line: vec![0.0; w],
            grad,
            rest,
        }
    }

    /// EN in bits (floor binning) from the four histogram copies.
    fn en_bits(&self, n: f64) -> f64 {
        let mut hist = [0u64; 256];
        for copy in &self.en_hist {
            for (t, &c) in hist.iter_mut().zip(copy) {
                *t += u64::from(c);
            }
        }
        entropy_bits(&hist, n)
    }

    /// Adds the rows `rows` of F, as compiled for AVX2 when `wide` and the CPU has it.
    fn rows(&mut self, f: &Plane, rows: std::ops::Range<usize>, wide: bool) {
        #[cfg(target_arch = "x86_64")]
        if wide && wide::fused_rows(self, f, rows.clone()) {
            return;
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = wide;
        for r in rows {
            self.row(f, r);
        }
    }

    /// Adds row `r` of F.
    #[inline(always)]
    fn row(&mut self, f: &Plane, r: usize) {
        let (w, h) = (f.width, f.height);
        let fr = f.row(r);
        if w >= 2 && h >= 2 && self.grad {
            self.ag += ag_row(f, r, &mut self.line);
        }
        if !self.rest {
            return;
        }
        if w >= 2 && h >= 2 {
            // SF
            self.rf += sum_sq_diff(&fr[1..], &fr[..w - 1]);
            if r > 0 {
                self.cf += sum_sq_diff(fr, f.row(r - 1));
            }
        }
        let en = fr.chunks_exact(4);
        for &v in en.remainder() {
            self.en_hist[0][en_bin_floor(v)] += 1;
        }
        for q in en {
            for (copy, &v) in self.en_hist.iter_mut().zip(q) {
                copy[en_bin_floor(v)] += 1;
            }
        }
    }
}

/// `Σ (x − c)²` with four interleaved accumulators.
#[inline(always)]
fn sum_sq_diff_const(x: &[f64], c: f64) -> f64 {
    let chunks = x.chunks_exact(4);
    let tail: f64 = chunks.remainder().iter().map(|&v| (v - c) * (v - c)).sum();
    let mut acc = [0.0; 4];
    for q in chunks {
        for i in 0..4 {
            acc[i] += (q[i] - c) * (q[i] - c);
        }
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// `Σ (x − y)²` with four interleaved accumulators.
#[inline(always)]
fn sum_sq_diff(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let body = n - n % 4;
    let mut acc = [0.0; 4];
    for (a, b) in x[..body].chunks_exact(4).zip(y[..body].chunks_exact(4)) {
        for i in 0..4 {
            let d = a[i] - b[i];
            acc[i] += d * d;
        }
    }
    let tail: f64 = (body..n).map(|i| (x[i] - y[i]) * (x[i] - y[i])).sum();
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

impl ReportSums {
    /// [`ReportSums::new`], as compiled for AVX2 when `wide` and the CPU has it.
    fn first_pass(a: &Plane, b: &Plane, f: &Plane, wide: bool) -> Self {
        #[cfg(target_arch = "x86_64")]
        if wide {
            if let Some(s) = wide::report_new(a, b, f) {
                return s;
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = wide;
        Self::new(a, b, f)
    }

    /// The first pass: means and MI ranges of the three planes.
    #[inline(always)]
    fn new(a: &Plane, b: &Plane, f: &Plane) -> Self {
        let w = f.width;
        let n = f.len() as f64;
        let (sa, alo, ahi) = sum_min_max(&a.data);
        let (sb, blo, bhi) = sum_min_max(&b.data);
        let (sf, flo, fhi) = sum_min_max(&f.data);
        ReportSums {
            ma: sa / n,
            mb: sb / n,
            mf: sf / n,
            qa: MiQuant::from_range(alo, ahi),
            qb: MiQuant::from_range(blo, bhi),
            qf: MiQuant::from_range(flo, fhi),
            ss_f: 0.0,
            ss_a: 0.0,
            ss_b: 0.0,
            s_af: 0.0,
            s_bf: 0.0,
            sse_a: 0.0,
            sse_b: 0.0,
            joint_af: JointHist::new(),
            joint_bf: JointHist::new(),
            bins: [vec![0u32; w], vec![0u32; w], vec![0u32; w]],
        }
    }

    /// Adds the rows `rows` of the three planes, as compiled for AVX2 when `wide` and the
    /// CPU has it ([`wide`]; the same sums either way).
    fn rows(&mut self, a: &Plane, b: &Plane, f: &Plane, rows: std::ops::Range<usize>, wide: bool) {
        #[cfg(target_arch = "x86_64")]
        if wide && wide::report_rows(self, a, b, f, rows.clone()) {
            return;
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = wide;
        for r in rows {
            self.row(a, b, f, r);
        }
    }

    /// Adds row `r` of the three planes.
    #[inline(always)]
    fn row(&mut self, a: &Plane, b: &Plane, f: &Plane, r: usize) {
        let w = f.width;
        let (ma, mb, mf) = (self.ma, self.mb, self.mf);
        let (ar, br, fr) = (a.row(r), b.row(r), f.row(r));
        // moments and squared errors, two lanes per sum
        let mut acc = [[0.0f64; 2]; 7];
        let body = w - w % 2;
        for ((a2, b2), f2) in ar[..body]
            .chunks_exact(2)
            .zip(br[..body].chunks_exact(2))
            .zip(fr[..body].chunks_exact(2))
        {
            for i in 0..2 {
                let (da, db, df) = (a2[i] - ma, b2[i] - mb, f2[i] - mf);
                let (ea, eb) = (a2[i] - f2[i], b2[i] - f2[i]);
                acc[0][i] += df * df;
                acc[1][i] += da * da;
                acc[2][i] += db * db;
                acc[3][i] += da * df;
                acc[4][i] += db * df;
                acc[5][i] += ea * ea;
                acc[6][i] += eb * eb;
            }
        }
        for c in body..w {
            let (da, db, df) = (ar[c] - ma, br[c] - mb, fr[c] - mf);
            let (ea, eb) = (ar[c] - fr[c], br[c] - fr[c]);
            let v = [
                df * df,
                da * da,
                db * db,
                da * df,
                db * df,
                ea * ea,
                eb * eb,
            ];
            for (t, x) in acc.iter_mut().zip(v) {
                t[0] += x;
            }
        }
        let [f0, a0, b0, af, bf, ea, eb] = acc.map(|t| t[0] + t[1]);
        self.ss_f += f0;
        self.ss_a += a0;
        self.ss_b += b0;
        self.s_af += af;
        self.s_bf += bf;
        self.sse_a += ea;
        self.sse_b += eb;
        let [ba, bb, bf] = &mut self.bins;
        self.qa.bins_fast(ar, ba);
        self.qb.bins_fast(br, bb);
        self.qf.bins_fast(fr, bf);
        self.joint_af.add(ba, bf);
        self.joint_bf.add(bb, bf);
    }
}

/// The metric sweeps compiled a second time for AVX2, chosen at run time.
///
/// The portable x86-64 build has 128-bit SSE2 vectors: two f64 lanes. The SSIM filters and
/// the report's sums are elementwise f64 loops bound by arithmetic, so a CPU with AVX2 runs
/// them on four lanes, about twice the work per instruction. The AVX2 builds are the same
/// Rust functions ([`ssim_sweep`], [`ReportSums::new`], [`ReportSums::row`] and
/// [`FusedRowSums::row`], all
/// `#[inline(always)]`, as are the helpers they call) inlined
/// into a `#[target_feature(enable = "avx2")]` wrapper; no FMA is enabled, so every
/// multiply and add rounds as in the portable build and the values are bit-identical (tested).
///
/// This and the stereo sweep's AVX2 build (`gate`) are the places in roadctx that need
/// `unsafe`: calling a `target_feature`
/// function is unsafe because running AVX2 instructions on a CPU without them is undefined
/// behaviour. Each call below is made only after `is_x86_feature_detected!("avx2")` said the
/// CPU has them, which is that function's whole safety contract.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod wide {
    use super::{ssim_sweep, FusedRowSums, Plane, ReportSums, SsimWindow};

    /// Whether this CPU runs AVX2 (std caches the answer after the first call).
    fn has_avx2() -> bool {
        std::arch::is_x86_feature_detected!("avx2")
    }

    #[target_feature(enable = "avx2")]
    fn ssim_sweep_avx2(
        f: &Plane,
        others: &[&Plane],
        win: SsimWindow,
        data_range: f64,
        on_row: &mut dyn FnMut(usize),
    ) -> f64 {
        ssim_sweep(f, others, win, data_range, on_row)
    }

    /// [`ssim_sweep`] in its AVX2 build, or `None` on a CPU without AVX2.
    pub(super) fn ssim(
        f: &Plane,
        others: &[&Plane],
        win: SsimWindow,
        data_range: f64,
        on_row: &mut dyn FnMut(usize),
    ) -> Option<f64> {
        if !has_avx2() {
            return None;
        }
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of a
        // `target_feature(enable = "avx2")` function; the function itself is safe Rust.
        Some(unsafe { ssim_sweep_avx2(f, others, win, data_range, on_row) })
    }

    #[target_feature(enable = "avx2")]
    fn fused_rows_avx2(s: &mut FusedRowSums, f: &Plane, rows: std::ops::Range<usize>) {
        for r in rows {
            s.row(f, r);
        }
    }

    /// Adds `rows` of F to `s` in the AVX2 build and returns true, or returns false (and
    /// adds nothing) on a CPU without AVX2.
    pub(super) fn fused_rows(
        s: &mut FusedRowSums,
        f: &Plane,
        rows: std::ops::Range<usize>,
    ) -> bool {
        if !has_avx2() {
            return false;
        }
        // SAFETY: as in `ssim`: the CPU has AVX2, checked just above.
        unsafe { fused_rows_avx2(s, f, rows) };
        true
    }

    #[target_feature(enable = "avx2")]
    fn report_new_avx2(a: &Plane, b: &Plane, f: &Plane) -> ReportSums {
        ReportSums::new(a, b, f)
    }

    /// [`ReportSums::new`] in its AVX2 build, or `None` on a CPU without AVX2.
    pub(super) fn report_new(a: &Plane, b: &Plane, f: &Plane) -> Option<ReportSums> {
        if !has_avx2() {
            return None;
        }
        // SAFETY: as in `ssim`: the CPU has AVX2, checked just above.
        Some(unsafe { report_new_avx2(a, b, f) })
    }

    #[target_feature(enable = "avx2")]
    fn report_rows_avx2(
        s: &mut ReportSums,
        a: &Plane,
        b: &Plane,
        f: &Plane,
        rows: std::ops::Range<usize>,
    ) {
        for r in rows {
            s.row(a, b, f, r);
        }
    }

    /// Adds `rows` to `s` in the AVX2 build and returns true, or returns false (and adds
    /// nothing) on a CPU without AVX2.
    pub(super) fn report_rows(
        s: &mut ReportSums,
        a: &Plane,
        b: &Plane,
        f: &Plane,
        rows: std::ops::Range<usize>,
    ) -> bool {
        if !has_avx2() {
            return false;
        }
        // SAFETY: as in `ssim`: the CPU has AVX2, checked just above.
        unsafe { report_rows_avx2(s, a, b, f, rows) };
        true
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

    /// The fused report against the single-metric functions (each checked against numpy /
    /// scikit-image in `tests/metrics_reference.rs`), on planes with odd sizes so every
    /// remainder path runs.
    #[test]
    fn report_equals_single_metrics() {
        for (w, h) in [(53, 37), (12, 11), (31, 64)] {
            let a = Plane::from_fn(w, h, |i, j| {
                ((i * 7919 + j * 104729 + ((i * j) % 13) * 31) % 256) as f64
            });
            let b = Plane::from_fn(w, h, |i, j| {
                (127.5 + 127.5 * (i as f64 / 4.0 + j as f64 / 7.0).sin()).floor()
            });
            let f = Plane::from_fn(w, h, |i, j| 0.3 * a.at(i, j) + 0.7 * b.at(i, j) + 0.25);
            let r = MetricReport::compute(&a, &b, &f).unwrap();
            let close = |name: &str, got: Option<f64>, want: f64| {
                let got = got.unwrap();
                let err = (got - want).abs() / want.abs().max(1e-300);
                assert!(err < 1e-13, "{w}x{h} {name}: {got} vs {want} ({err:e})");
            };
            close("sd", r.sd, sd(&f).unwrap());
            close("ag", r.ag_vifb, ag(&f, AgConvention::Vifb).unwrap());
            close("sf", r.sf_vifb, sf(&f, SfConvention::Vifb).unwrap());
            let p = |c| psnr(&a, &b, &f, c).unwrap();
            close(
                "psnr std",
                r.psnr_standard_db,
                p(PsnrConvention::Standard { peak: 255.0 }),
            );
            close("psnr vifb", r.psnr_vifb_db, p(PsnrConvention::Vifb));
            close("cc", r.cc, cc(&a, &b, &f).unwrap());
            close("en", r.en_bits, en(&f, EnBinning::Floor).unwrap());
            close("mi", r.mi_nats, mi(&a, &b, &f).unwrap());
            close(
                "ssim",
                r.ssim_gaussian,
                ssim(&a, &b, &f, SsimWindow::Gaussian, 255.0).unwrap(),
            );
            assert!(r.notes.is_empty(), "{:?}", r.notes);
        }
    }

    /// The report split over two threads, and the AVX2 build of its sweeps, give the very
    /// values of the portable one-thread sweep.
    #[test]
    fn split_and_wide_reports_equal_the_single_sweep() {
        let (w, h) = (531, 257);
        let a = Plane::from_fn(w, h, |i, j| ((i * 7919 + j * 104729) % 256) as f64);
        let b = Plane::from_fn(w, h, |i, j| {
            (127.5 + 127.5 * (i as f64 / 9.0 + j as f64 / 5.0).sin()).floor()
        });
        let f = Plane::from_fn(w, h, |i, j| 0.4 * a.at(i, j) + 0.6 * b.at(i, j));
        let one = MetricReport::compute_inner(&a, &b, &f, false, false).unwrap();
        for (split, wide) in [(true, false), (false, true), (true, true)] {
            let other = MetricReport::compute_inner(&a, &b, &f, split, wide).unwrap();
            assert_eq!(other, one, "split {split}, wide {wide}");
        }
        assert_eq!(
            MetricReport::compute_with(&a, &b, &f, ReportExec::BASELINE).unwrap(),
            one
        );
        // the single-metric SSIM takes the wide build: the same value as the report's
        // portable sweep, bit for bit
        assert_eq!(
            Some(ssim(&a, &b, &f, SsimWindow::Gaussian, 255.0).unwrap()),
            one.ssim_gaussian
        );
        assert!(
            one.ssim_gaussian.is_some_and(|v| v > 0.0 && v < 2.0),
            "{one:?}"
        );
        assert!(
            f.len() >= PARALLEL_PIXELS,
            "the public entry point takes the split here"
        );
        assert_eq!(MetricReport::compute(&a, &b, &f).unwrap(), one);
        assert_eq!(MetricReport::compute_one_thread(&a, &b, &f).unwrap(), one);
    }

    /// The exact-rounding shortcuts against `round` and `floor` on values around the halves.
    #[test]
    fn bins_match_round_and_floor() {
        // values around every half and integer of 0..255, and a span that is not 255
        for (lo, span) in [(0.0, 255.0), (-3.5, 17.25)] {
            let q = MiQuant { lo, span };
            let mut xs = Vec::new();
            for i in 0..=5100 {
                for d in [-1e-12, 0.0, 1e-12] {
                    let x = (i as f64 / 20.0 + d).clamp(0.0, 255.0);
                    xs.push(lo + x / 255.0 * span);
                }
            }
            let mut got = vec![0; xs.len()];
            q.bins(&xs, &mut got);
            for (&v, &g) in xs.iter().zip(&got) {
                let want = ((v - lo) / span * 255.0).round().clamp(0.0, 255.0) as u32;
                assert_eq!(g, want, "{v}");
            }
        }
        for i in -300..=3000 {
            for d in [-1e-12, 0.0, 1e-12] {
                let u = i as f64 / 10.0 + d;
                assert_eq!(en_bin_floor(u), u.floor().clamp(0.0, 255.0) as usize, "{u}");
            }
        }
        assert_eq!(en_bin_floor(300.0), 255);
        assert_eq!(en_bin_floor(-0.5), 0);
    }

    /// The division-free MI bins against the exact ones, on values that land on, next to and
    /// away from halves, for ranges that make exact halves occur (integer images) and not.
    #[test]
    fn fast_bins_equal_exact_bins() {
        for (lo, hi) in [
            (0.0, 255.0),
            (1.0, 255.0),
            (-3.5, 13.75),
            (0.1, 0.7),
            (12.0, 200.0),
        ] {
            let q = MiQuant::from_range(lo, hi);
            let mut xs: Vec<f64> = (0..=4000)
                .map(|i| lo + (hi - lo) * f64::from(i) / 4000.0)
                .collect();
            // integers, and the exact pre-images of every half
            xs.extend((0..=255).map(|i| (f64::from(i)).clamp(lo, hi)));
            xs.extend((0..255).map(|t| lo + (f64::from(t) + 0.5) / 255.0 * (hi - lo)));
            let mut seed = 0x2545_f491_4f6c_dd1du64;
            xs.extend((0..4000).map(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                lo + (hi - lo) * ((seed >> 11) as f64 / (1u64 << 53) as f64)
            }));
            for chunk in xs.chunks(97) {
                let (mut fast, mut exact) = (vec![0; chunk.len()], vec![0; chunk.len()]);
                q.bins_fast(chunk, &mut fast);
                q.bins(chunk, &mut exact);
                assert_eq!(fast, exact, "range {lo}..{hi}");
            }
        }
    }

    #[test]
    fn identical_images_psnr_undefined_ssim_two() {
        let v = Plane::from_fn(16, 16, |r, c| ((r * 13 + c * 7) % 256) as f64);
        assert!(psnr(&v, &v, &v, PsnrConvention::Vifb).is_err());
        let s = ssim(&v, &v, &v, SsimWindow::Gaussian, 255.0).unwrap();
        assert!((s - 2.0).abs() < 1e-12);
    }
}
