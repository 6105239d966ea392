//! The paper's hybrid image fusion (Section 4.2.3, Eq. 18–20, Algorithm 3), in the reading
//! documented here: the paper gives the three steps but not every detail, so each choice
//! below is ours and named as such.
//!
//! 1. **Weighted-mean-filter normalisation.** "The mean intensity of each wavelength is
//!    subtracted from both images", the mean being a weighted mean filter (WMF). We use a
//!    normalised Gaussian-weighted window (σ = 1, radius 2, i.e. 5×5, reflected borders):
//!    `E_A,k = A_k − WMF(A_k)` and `E_B,k = B'_k − WMF(B'_k)`, where `B'_k = match(B, A_k)`
//!    moment-matches the second modality to band k so both details share one scale.
//! 2. **Vector projection (Eq. 18–19).** `P_u(v) = (u·v)/(u·u)·u` with `u = E_A,k` (the
//!    band's own detail, the column `B_k` of Eq. 19) and `v = E_B,k`. The new information
//!    is what B adds beyond the band's own detail, `N_k = E_B,k − P_k`, orthogonal to
//!    `E_A,k`; the band becomes `S_k = A_k + N_k`. (If `E_A,k` is all zero, `P_k = 0`.)
//! 3. **Brovey colour retention (Eq. 20).** `PAN = mean_k S_k` and
//!    `F_k = A_k/(I_A + ε)·PAN` with `I_A = mean_k A_k`, `ε = 1e-8`: each band keeps its
//!    share `A_k/ΣA` of the intensity (the ratio form of Eq. 20, with the mean in place of the
//!    sum so the scale is kept). The result is clipped to [0, 1].

use super::filter::{gaussian_kernel, RowFilter};
use crate::metrics::two_cores;

/// Output pixels from which the second sweep splits its rows over two threads (below, the
/// thread's start costs more than it saves).
const PARALLEL_PIXELS: usize = 1 << 16;

use super::{check_pan, FusionError, Raster};

/// Settings of the hybrid method.
#[derive(Debug, Clone, PartialEq)]
pub struct HybridParams {
    /// Standard deviation of the weighted mean filter, pixels.
    pub wmf_sigma_px: f64,
    /// Radius of the weighted mean filter window, pixels (window is `2r+1` wide).
    pub wmf_radius_px: usize,
}

impl Default for HybridParams {
    fn default() -> Self {
        Self {
            wmf_sigma_px: 1.0,
            wmf_radius_px: 2,
        }
    }
}

/// Running sums of one band over the first sweep: `Σ (A − s)`, `Σ (A − s)²` with a shift `s`
/// near the mean (shifted-data variance, no cancellation), `Σ E_A²` and `Σ E_A·E_B`, each
/// with four interleaved accumulators so the row loop vectorises.
#[derive(Default)]
struct BandSums {
    d: [f64; 4],
    dd: [f64; 4],
    uu: [f64; 4],
    ue: [f64; 4],
}

impl BandSums {
    /// Adds one row: `a` the band, `low` its filtered row, `e_b` B's detail, `shift` as above.
    #[inline]
    fn add_row(&mut self, a: &[f64], low: &[f64], e_b: &[f64], shift: f64) {
        let n = a.len().min(low.len()).min(e_b.len());
        let body = n - n % 4;
        for ((a4, l4), p4) in a[..body]
            .chunks_exact(4)
            .zip(low[..body].chunks_exact(4))
            .zip(e_b[..body].chunks_exact(4))
        {
            for i in 0..4 {
                let e = a4[i] - l4[i];
                let d = a4[i] - shift;
                self.d[i] += d;
                self.dd[i] += d * d;
                self.uu[i] += e * e;
                self.ue[i] += e * p4[i];
            }
        }
        for i in body..n {
            let e = a[i] - low[i];
            let d = a[i] - shift;
            self.d[0] += d;
            self.dd[0] += d * d;
            self.uu[0] += e * e;
            self.ue[0] += e * e_b[i];
        }
    }
}

fn fold(a: [f64; 4]) -> f64 {
    (a[0] + a[2]) + (a[1] + a[3])
}

/// Sample standard deviation (`ddof = 1`, 0 for fewer than two values) from shifted sums
/// `Σ (x − s)` and `Σ (x − s)²` over `n` values.
fn std1_shifted(d: f64, dd: f64, n: usize) -> f64 {
    if n < 2 {
        return 0.0;
    }
    let nf = n as f64;
    ((dd - d * d / nf).max(0.0) / (nf - 1.0)).sqrt()
}

/// Mean of the first row: the shift for [`BandSums`] (close to the mean, so the shifted sums
/// keep full precision even for a nearly constant band).
fn shift_of(x: &[f64], w: usize) -> f64 {
    let row = &x[..w.min(x.len())];
    if row.is_empty() {
        0.0
    } else {
        row.iter().sum::<f64>() / row.len() as f64
    }
}

/// The hybrid fusion of co-registered `ms` (C bands) and `pan` (one band); see the module
/// documentation for the formula.
///
/// Computed in two streaming sweeps over the rows, with no full-size intermediate image:
/// - B'_k is never formed: the weighted mean filter is linear and its weights sum to one, so
///   `E_B,k = B'_k − WMF(B'_k) = gain_k·E_B` with `E_B = B − WMF(B)` and
///   `gain_k = std(A_k)/std(B)`; B is filtered once per sweep and shared by every band.
/// - Sweep 1 filters B and every band row by row and accumulates each band's variance and
///   the two dot products `E_A·E_A`, `E_A·E_B`, giving `g_k = gain_k·(E_A·E_B)/(E_A·E_A)`.
/// - Sweep 2 filters again (cheaper than storing and re-reading the details) and writes
///   `S_k = A_k + gain_k·E_B − g_k·E_A,k`, the Brovey ratio and the clipped output per row.
pub fn hybrid(ms: &Raster, pan: &[f64], params: &HybridParams) -> Result<Raster, FusionError> {
    hybrid_with(ms, pan, params, two_cores())
}

/// [`hybrid`], its second sweep on two threads when `split` and the image is large enough.
fn hybrid_with(
    ms: &Raster,
    pan: &[f64],
    params: &HybridParams,
    split: bool,
) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    if !(params.wmf_sigma_px > 0.0 && params.wmf_sigma_px.is_finite()) {
        return Err(FusionError::BadParameter {
            name: "wmf_sigma_px",
            reason: format!("expected a positive number, got `{}`", params.wmf_sigma_px),
        });
    }
    let (w, h, n) = (ms.width(), ms.height(), ms.pixels());
    let nb = ms.band_count();
    let k = gaussian_kernel(params.wmf_sigma_px, params.wmf_radius_px);
    let mut filter = RowFilter::new(w, h, &k);
    let mut e_b = vec![0.0; w];
    let fill_e_b = |filter: &mut RowFilter, e_b: &mut [f64], y: usize| {
        let row = &pan[y * w..(y + 1) * w];
        for ((e, &p), &l) in e_b.iter_mut().zip(row).zip(filter.row(pan, y)) {
            *e = p - l;
        }
    };
    // sweep 1: statistics
    let pan_shift = shift_of(pan, w);
    let (mut pd, mut pdd) = (0.0, 0.0);
    let shifts: Vec<f64> = ms.bands().iter().map(|a| shift_of(a, w)).collect();
    let mut sums: Vec<BandSums> = (0..nb).map(|_| BandSums::default()).collect();
    for y in 0..h {
        let row = y * w..(y + 1) * w;
        fill_e_b(&mut filter, &mut e_b, y);
        for &p in &pan[row.clone()] {
            let d = p - pan_shift;
            pd += d;
            pdd += d * d;
        }
        for ((a, s), &shift) in ms.bands().iter().zip(&mut sums).zip(&shifts) {
            let low = filter.row(a, y);
            s.add_row(&a[row.clone()], low, &e_b, shift);
        }
    }
    let sd_pan = std1_shifted(pd, pdd, n);
    let mut gain_sum = 0.0;
    let g: Vec<f64> = sums
        .iter()
        .map(|s| {
            let sd_a = std1_shifted(fold(s.d), fold(s.dd), n);
            let gain = if sd_pan > 0.0 { sd_a / sd_pan } else { 0.0 };
            gain_sum += gain;
            let uu = fold(s.uu);
            if uu > 0.0 {
                gain * fold(s.ue) / uu
            } else {
                0.0
            }
        })
        .collect();
    // sweep 2: S_k = A_k + gain_k·E_B − g_k·E_A,k ; F_k = A_k/(I_A + ε)·mean_k S_k, clipped.
    // Each output row depends on the inputs alone, so on two cores the lower half of the
    // rows runs on a second thread (the same arithmetic per row: the same output bits).
    let mut out: Vec<Vec<f64>> = (0..nb).map(|_| vec![0.0; n]).collect();
    let sweep2 = |rows: std::ops::Range<usize>, mut outs: Vec<&mut [f64]>| {
        let mut filter = RowFilter::new(w, h, &k);
        let mut e_b = vec![0.0; w];
        let inv_c = 1.0 / nb as f64;
        let (mut i_sum, mut s_sum) = (vec![0.0; w], vec![0.0; w]);
        let first = rows.start;
        for y in rows {
            let row = y * w..(y + 1) * w;
            fill_e_b(&mut filter, &mut e_b, y);
            for (s, &e) in s_sum.iter_mut().zip(&e_b) {
                *s = gain_sum * e;
            }
            i_sum.fill(0.0);
            for (a, &gk) in ms.bands().iter().zip(&g) {
                let low = filter.row(a, y);
                for (((s, i), &x), &l) in s_sum
                    .iter_mut()
                    .zip(i_sum.iter_mut())
                    .zip(&a[row.clone()])
                    .zip(low)
                {
                    *i += x;
                    *s += x - gk * (x - l);
                }
            }
            // Brovey ratio (S/C)/(I/C + ε), kept in s_sum
            for (s, &i) in s_sum.iter_mut().zip(&i_sum) {
                *s = (*s * inv_c) / (i * inv_c + 1e-8);
            }
            let local = (y - first) * w..(y - first + 1) * w;
            for (f, a) in outs.iter_mut().zip(ms.bands()) {
                for ((o, &x), &r) in f[local.clone()].iter_mut().zip(&a[row.clone()]).zip(&s_sum) {
                    *o = (x * r).clamp(0.0, 1.0);
                }
            }
        }
    };
    let mid = if split && n >= PARALLEL_PIXELS {
        h / 2
    } else {
        h
    };
    let (top, bottom): (Vec<&mut [f64]>, Vec<&mut [f64]>) =
        out.iter_mut().map(|b| b.split_at_mut(mid * w)).unzip();
    if mid < h {
        std::thread::scope(|sc| {
            sc.spawn(|| sweep2(mid..h, bottom));
            sweep2(0..mid, top);
        });
    } else {
        sweep2(0..h, top);
    }
    Ok(Raster::from_parts(w, h, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_split_second_sweep_gives_the_same_bits() {
        for (w, h) in [(400, 300), (331, 257), (256, 256)] {
            let px = |b: usize| -> Vec<f64> {
                (0..w * h)
                    .map(|p| {
                        let (y, x) = ((p / w) as f64, (p % w) as f64);
                        (0.5 + 0.4 * ((x * 0.07 + b as f64).sin() * (y * 0.05).cos()))
                            .clamp(0.0, 1.0)
                    })
                    .collect()
            };
            let ms = Raster::new(w, h, vec![px(0), px(1), px(2)], "ms").unwrap();
            let pan = px(7);
            let p = HybridParams::default();
            let one = hybrid_with(&ms, &pan, &p, false).unwrap();
            let two = hybrid_with(&ms, &pan, &p, true).unwrap();
            assert!(w * h >= PARALLEL_PIXELS, "{w}x{h} would not split");
            for (a, b) in one.bands().iter().zip(two.bands()) {
                let same = a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "{w}x{h}: the split sweep changed the output");
            }
        }
    }
}
