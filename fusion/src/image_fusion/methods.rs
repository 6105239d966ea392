//! Component-substitution and high-pass baselines on co-registered inputs, following the
//! formulas of `py_pansharpening` (Vivone et al. 2014, as ported to Python) without its
//! interp23 upsampling step (registration is done by [`super::register`]). `MS` is the
//! C-band image A, `PAN` the one-band second modality B, both in [0, 1]; every output is
//! clipped to [0, 1].

use super::filter::correlate_separable;
use super::{check_pan, FusionError, Raster};

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Sample standard deviation (`ddof = 1`); 0 for fewer than two values.
fn std1(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

/// Moment matching `match(P, I) = (P − mean P)·std(I)/std(P) + mean I` (sample SDs).
/// A constant `P` carries no detail and maps to `mean I` everywhere.
pub fn moment_match(p: &[f64], i: &[f64]) -> Vec<f64> {
    let (mp, mi) = (mean(p), mean(i));
    let sp = std1(p);
    let gain = if sp > 0.0 { std1(i) / sp } else { 0.0 };
    p.iter().map(|v| (v - mp) * gain + mi).collect()
}

/// IHS (fast/generalised IHS, Tu 2001): `I = mean_k MS_k`, `P' = match(PAN, I)`,
/// `F_k = MS_k + (P' − I)`.
pub fn ihs(ms: &Raster, pan: &[f64]) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    let i = ms.band_mean();
    let p = moment_match(pan, &i);
    let bands = ms
        .bands()
        .iter()
        .map(|b| (0..b.len()).map(|n| b[n] + (p[n] - i[n])).collect())
        .collect();
    Ok(Raster::from_parts(ms.width(), ms.height(), bands).clipped())
}

/// Brovey: `I = mean_k MS_k`, `P' = match(PAN, I)`, `F_k = P'·MS_k/(I + 1e-8)`.
pub fn brovey(ms: &Raster, pan: &[f64]) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    let i = ms.band_mean();
    let p = moment_match(pan, &i);
    let bands = ms
        .bands()
        .iter()
        .map(|b| (0..b.len()).map(|n| p[n] * b[n] / (i[n] + 1e-8)).collect())
        .collect();
    Ok(Raster::from_parts(ms.width(), ms.height(), bands).clipped())
}

/// Subtractive intensity injection, **our reading** of the paper's "Subtractive" (no canonical
/// implementation exists; this is the GIHS/"esri" form): `F_k = MS_k + (PAN − mean_k MS_k)`,
/// with PAN as given (not moment-matched).
pub fn subtractive(ms: &Raster, pan: &[f64]) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    let i = ms.band_mean();
    let bands = ms
        .bands()
        .iter()
        .map(|b| (0..b.len()).map(|n| b[n] + (pan[n] - i[n])).collect())
        .collect();
    Ok(Raster::from_parts(ms.width(), ms.height(), bands).clipped())
}

/// Gram–Schmidt, Laben–Brower "average" mode (`py_pansharpening` GS.py):
/// `MS'_k = MS_k − mean(MS_k)`, `I0 = I − mean(I)`, `P' = match(PAN, I0)`,
/// `g_0 = 1`, `g_k = cov(I0, MS'_k)/var(I0)` (cov with ddof 1, var with ddof 0),
/// `V = [I0, MS'] + g·(P' − I0)`, `F_k = V_k − mean(V_k) + mean(MS_k)` for k ≥ 1.
pub fn gram_schmidt(ms: &Raster, pan: &[f64]) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    let n = ms.pixels();
    let nf = n as f64;
    let i = ms.band_mean();
    let mi = mean(&i);
    let i0: Vec<f64> = i.iter().map(|v| v - mi).collect();
    let hr = moment_match(pan, &i0);
    let m_i0 = mean(&i0);
    let var_i0 = i0.iter().map(|v| (v - m_i0) * (v - m_i0)).sum::<f64>() / nf;
    let mut bands = Vec::with_capacity(ms.band_count());
    for b in ms.bands() {
        let mk = mean(b);
        let lr: Vec<f64> = b.iter().map(|v| v - mk).collect();
        let m_lr = mean(&lr);
        let cov = if n > 1 {
            (0..n).map(|p| (i0[p] - m_i0) * (lr[p] - m_lr)).sum::<f64>() / (nf - 1.0)
        } else {
            0.0
        };
        let g = if var_i0 > 0.0 { cov / var_i0 } else { 0.0 };
        let v: Vec<f64> = (0..n).map(|p| lr[p] + g * (hr[p] - i0[p])).collect();
        let mv = mean(&v);
        bands.push(v.into_iter().map(|x| x - mv + mk).collect());
    }
    Ok(Raster::from_parts(ms.width(), ms.height(), bands).clipped())
}

/// PCA substitution (`py_pansharpening` PCA.py with an eigen-decomposition): centre the
/// pixels × bands matrix `X`, take the eigenvectors of its sample covariance in descending
/// eigenvalue order, fix PC1's sign so it correlates positively with the per-pixel band
/// mean, replace `PC1` by `match(PAN, PC1)`, transform back, then
/// `F = F − mean_pixels(F) + mean(MS)` (the overall band-average mean).
pub fn pca(ms: &Raster, pan: &[f64]) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    let c = ms.band_count();
    let n = ms.pixels();
    let mu: Vec<f64> = ms.bands().iter().map(|b| mean(b)).collect();
    let mut cov = nalgebra::DMatrix::<f64>::zeros(c, c);
    let denom = if n > 1 { (n - 1) as f64 } else { 1.0 };
    for a in 0..c {
        for b in a..c {
            let s: f64 = (0..n)
                .map(|p| (ms.band(a)[p] - mu[a]) * (ms.band(b)[p] - mu[b]))
                .sum::<f64>()
                / denom;
            cov[(a, b)] = s;
            cov[(b, a)] = s;
        }
    }
    let eig = nalgebra::SymmetricEigen::new(cov);
    let mut best = 0;
    for k in 1..c {
        if eig.eigenvalues[k] > eig.eigenvalues[best] {
            best = k;
        }
    }
    let mut v1: Vec<f64> = (0..c).map(|a| eig.eigenvectors[(a, best)]).collect();
    let mut pc1: Vec<f64> = (0..n)
        .map(|p| (0..c).map(|a| (ms.band(a)[p] - mu[a]) * v1[a]).sum())
        .collect();
    let mean_px = ms.band_mean();
    if correlation(&pc1, &mean_px) < 0.0 {
        v1.iter_mut().for_each(|v| *v = -*v);
        pc1.iter_mut().for_each(|v| *v = -*v);
    }
    let new_pc1 = moment_match(pan, &pc1);
    // Y V^T with only PC1 replaced: X_c + (new − old)·v1^T.
    let overall = mu.iter().sum::<f64>() / c as f64;
    let mut bands = Vec::with_capacity(c);
    for (band, &va) in ms.bands().iter().zip(&v1) {
        let f: Vec<f64> = (0..n)
            .map(|p| band[p] + (new_pc1[p] - pc1[p]) * va)
            .collect();
        let mf = mean(&f);
        bands.push(f.into_iter().map(|x| x - mf + overall).collect());
    }
    Ok(Raster::from_parts(ms.width(), ms.height(), bands).clipped())
}

fn correlation(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        0.0
    } else {
        sxy / (sxx * syy).sqrt()
    }
}

/// HPF, plain high-pass addition (Chavez 1991): `HP = PAN − box_size(PAN)` with a
/// `size × size` mean filter and reflected borders (scipy `uniform_filter(mode='reflect')`),
/// `F_k = MS_k + HP`. `size` must be odd and ≥ 3 (5 is our default; Gangkofner ties it to
/// the resolution ratio).
pub fn hpf(ms: &Raster, pan: &[f64], size: usize) -> Result<Raster, FusionError> {
    check_pan(ms, pan)?;
    if size < 3 || size.is_multiple_of(2) {
        return Err(FusionError::BadParameter {
            name: "size",
            reason: format!("expected an odd kernel size of at least 3, got `{size}`"),
        });
    }
    let k = vec![1.0 / size as f64; size];
    let low = correlate_separable(pan, ms.width(), ms.height(), &k);
    let bands = ms
        .bands()
        .iter()
        .map(|b| (0..b.len()).map(|n| b[n] + (pan[n] - low[n])).collect())
        .collect();
    Ok(Raster::from_parts(ms.width(), ms.height(), bands).clipped())
}
