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

/// `out = Σ_t k[t]·src(t)[..out.len()]`, taps taken three at a time so each pass over `out`
/// does three multiply-adds per load and store (contiguous slices, auto-vectorised).
#[inline]
fn weighted_sum<'a>(out: &mut [f64], k: &[f64], src: impl Fn(usize) -> &'a [f64]) {
    let n = out.len();
    let mut t = 0;
    while t < k.len() {
        let first = t == 0;
        match k.len() - t {
            1 => {
                let (ka, a) = (k[t], &src(t)[..n]);
                for (o, &u) in out.iter_mut().zip(a) {
                    *o = if first { 0.0 } else { *o } + ka * u;
                }
                t += 1;
            }
            2 => {
                let (ka, kb) = (k[t], k[t + 1]);
                let (a, b) = (&src(t)[..n], &src(t + 1)[..n]);
                for ((o, &u), &v) in out.iter_mut().zip(a).zip(b) {
                    *o = if first { 0.0 } else { *o } + (ka * u + kb * v);
                }
                t += 2;
            }
            _ => {
                let (ka, kb, kc) = (k[t], k[t + 1], k[t + 2]);
                let (a, b, c) = (&src(t)[..n], &src(t + 1)[..n], &src(t + 2)[..n]);
                for (((o, &u), &v), &z) in out.iter_mut().zip(a).zip(b).zip(c) {
                    *o = if first { 0.0 } else { *o } + (ka * u + kb * v + kc * z);
                }
                t += 3;
            }
        }
    }
}

/// Separable 2-D correlation with an odd-length 1-D kernel and reflected borders, one output
/// row at a time ([`RowFilter::row`]). Only two lines of scratch are used: the column pass of
/// row `y` goes into a reflect-padded line and the row pass reads it, so no full-size
/// intermediate image is made, every inner loop runs over a contiguous slice
/// (auto-vectorised), and a caller streaming rows `0..h` reads each source row from memory
/// once (the `k.len()` rows in use stay in cache).
pub(crate) struct RowFilter {
    w: usize,
    h: usize,
    k: Vec<f64>,
    line: Vec<f64>,
    out: Vec<f64>,
}

impl RowFilter {
    /// A filter for `w × h` images with kernel `k` (odd length).
    pub(crate) fn new(w: usize, h: usize, k: &[f64]) -> Self {
        let r = k.len() / 2;
        Self {
            w,
            h,
            k: k.to_vec(),
            line: vec![0.0; w + 2 * r],
            out: vec![0.0; w],
        }
    }

    /// Row `y` of `src ⋆ k` (`src` is `w × h`, row-major; `y < h`).
    pub(crate) fn row(&mut self, src: &[f64], y: usize) -> &[f64] {
        let (w, h, r) = (self.w, self.h, self.k.len() / 2);
        if w == 0 || h == 0 || self.k.is_empty() || src.len() < w * h || y >= h {
            self.out.fill(0.0);
            return &self.out;
        }
        weighted_sum(&mut self.line[r..r + w], &self.k, |t| {
            let sy = reflect(y as isize + t as isize - r as isize, h);
            &src[sy * w..(sy + 1) * w]
        });
        for j in (0..r).chain(r + w..w + 2 * r) {
            self.line[j] = self.line[r + reflect(j as isize - r as isize, w)];
        }
        let line = &self.line;
        weighted_sum(&mut self.out, &self.k, |t| &line[t..t + w]);
        &self.out
    }
}

/// [`RowFilter`] over every row, collected into a new `w × h` image.
pub(crate) fn correlate_separable(src: &[f64], w: usize, h: usize, k: &[f64]) -> Vec<f64> {
    let mut dst = vec![0.0; w * h];
    let mut f = RowFilter::new(w, h, k);
    for (y, d) in dst.chunks_exact_mut(w.max(1)).enumerate() {
        d.copy_from_slice(f.row(src, y));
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

    /// The streaming filter against a direct 2-D sum with reflected indices.
    #[test]
    fn separable_matches_direct_2d() {
        let (w, h) = (7, 4);
        let src: Vec<f64> = (0..w * h).map(|i| ((i * 37) % 11) as f64 / 3.0).collect();
        let k = gaussian_kernel(1.0, 2);
        let got = correlate_separable(&src, w, h, &k);
        for y in 0..h {
            for x in 0..w {
                let mut want = 0.0;
                for (u, ku) in k.iter().enumerate() {
                    for (v, kv) in k.iter().enumerate() {
                        let sy = reflect(y as isize + u as isize - 2, h);
                        let sx = reflect(x as isize + v as isize - 2, w);
                        want += ku * kv * src[sy * w + sx];
                    }
                }
                assert!((got[y * w + x] - want).abs() < 1e-12, "({y}, {x})");
            }
        }
    }
}
