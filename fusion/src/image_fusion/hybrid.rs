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

use super::filter::{correlate_separable, gaussian_kernel};
use super::methods::moment_match;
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

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The hybrid fusion of co-registered `ms` (C bands) and `pan` (one band); see the module
/// documentation for the formula.
pub fn hybrid(ms: &Raster, pan: &[f64], params: &HybridParams) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    if !(params.wmf_sigma_px > 0.0 && params.wmf_sigma_px.is_finite()) {
        return Err(FusionError::BadParameter {
            name: "wmf_sigma_px",
            reason: format!("expected a positive number, got `{}`", params.wmf_sigma_px),
        });
    }
    let (w, h, n) = (ms.width(), ms.height(), ms.pixels());
    let k = gaussian_kernel(params.wmf_sigma_px, params.wmf_radius_px);
    let mut pan_sum = vec![0.0; n];
    for a in ms.bands() {
        let bk = moment_match(pan, a);
        let low_a = correlate_separable(a, w, h, &k);
        let low_b = correlate_separable(&bk, w, h, &k);
        let ea: Vec<f64> = a.iter().zip(&low_a).map(|(x, l)| x - l).collect();
        let eb: Vec<f64> = bk.iter().zip(&low_b).map(|(x, l)| x - l).collect();
        let uu = dot(&ea, &ea);
        let g = if uu > 0.0 { dot(&ea, &eb) / uu } else { 0.0 };
        for p in 0..n {
            // S_k = A_k + (E_B,k − g·E_A,k)
            pan_sum[p] += a[p] + (eb[p] - g * ea[p]);
        }
    }
    let c = ms.band_count() as f64;
    let i_a = ms.band_mean();
    let bands = ms
        .bands()
        .iter()
        .map(|a| {
            (0..n)
                .map(|p| a[p] / (i_a[p] + 1e-8) * (pan_sum[p] / c))
                .collect()
        })
        .collect();
    Ok(Raster::from_parts(w, h, bands).clipped())
}
