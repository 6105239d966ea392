//! Separable 2-D correlation with scipy.ndimage's `reflect` border (`d c b a | a b c d`),
//! used by HPF's box low-pass and the hybrid method's weighted mean filter.

/// Index `i` (may be negative or past the end) mapped into `0..n` by half-sample symmetric
/// reflection, as scipy.ndimage `mode='reflect'`.
pub(crate) fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let period = 2 * n;
    let mut m = i.rem_euclid(period);
    if m >= n {
        m = period - 1 - m;
    }
    m as usize
}

/// Correlates `src` (`w × h`, row-major) with the odd-length 1-D kernel `k` along rows and
/// then along columns, with reflected borders. Output has the input's size.
pub(crate) fn correlate_separable(src: &[f64], w: usize, h: usize, k: &[f64]) -> Vec<f64> {
    let r = (k.len() / 2) as isize;
    let mut tmp = vec![0.0; w * h];
    let mut line = vec![0.0; w + 2 * r as usize];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        for (j, l) in line.iter_mut().enumerate() {
            *l = row[reflect(j as isize - r, w)];
        }
        let out = &mut tmp[y * w..(y + 1) * w];
        for (t, &kt) in k.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(&line[t..t + w]) {
                *o += kt * v;
            }
        }
    }
    let mut dst = vec![0.0; w * h];
    for y in 0..h {
        let out = &mut dst[y * w..(y + 1) * w];
        for (t, &kt) in k.iter().enumerate() {
            let sy = reflect(y as isize + t as isize - r, h);
            let row = &tmp[sy * w..(sy + 1) * w];
            for (o, &v) in out.iter_mut().zip(row) {
                *o += kt * v;
            }
        }
    }
    dst
}

/// Normalised 1-D Gaussian weights of radius `radius` and standard deviation `sigma`.
pub(crate) fn gaussian_kernel(sigma: f64, radius: usize) -> Vec<f64> {
    let r = radius as isize;
    let w: Vec<f64> = (-r..=r)
        .map(|x| (-0.5 * (x * x) as f64 / (sigma * sigma)).exp())
        .collect();
    let s: f64 = w.iter().sum();
    w.into_iter().map(|v| v / s).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect_matches_scipy_convention() {
        // scipy 'reflect' on n = 3 (c b a | a b c | c b a | a b c), indices -4..=6
        let got: Vec<usize> = (-4..7).map(|i| reflect(i, 3)).collect();
        assert_eq!(got, vec![2, 2, 1, 0, 0, 1, 2, 2, 1, 0, 0]);
    }

    #[test]
    fn box_filter_keeps_constant() {
        let src = vec![3.0; 20];
        let out = correlate_separable(&src, 5, 4, &[0.2; 5]);
        assert!(out.iter().all(|v| (v - 3.0).abs() < 1e-15));
    }
}
