//! Bilinear resampling onto another grid, the registration step for inputs of different
//! sizes. Pixel centres are aligned (`x_in = (x_out + 0.5)·W_in/W_out − 0.5`) and samples
//! beyond the edge repeat the edge pixel: the same as scikit-image
//! `resize(order=1, mode='edge', anti_aliasing=False)` and OpenCV `INTER_LINEAR` upsampling.

/// Source index pair and weight of the second one for each output coordinate.
fn taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f64)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|o| {
            let x = ((o as f64 + 0.5) * scale - 0.5).clamp(0.0, (n_in - 1) as f64);
            let i0 = x.floor() as usize;
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, x - i0 as f64)
        })
        .collect()
}

/// Resamples a `w_in × h_in` band to `w_out × h_out` bilinearly. Sizes must be non-zero.
pub fn resize_bilinear(
    src: &[f64],
    w_in: usize,
    h_in: usize,
    w_out: usize,
    h_out: usize,
) -> Vec<f64> {
    if w_in == 0 || h_in == 0 || w_out == 0 || h_out == 0 || src.len() != w_in * h_in {
        return vec![0.0; w_out * h_out];
    }
    if w_in == w_out && h_in == h_out {
        return src.to_vec();
    }
    let tx = taps(w_in, w_out);
    let ty = taps(h_in, h_out);
    let mut out = Vec::with_capacity(w_out * h_out);
    for &(y0, y1, fy) in &ty {
        let r0 = &src[y0 * w_in..(y0 + 1) * w_in];
        let r1 = &src[y1 * w_in..(y1 + 1) * w_in];
        for &(x0, x1, fx) in &tx {
            let top = r0[x0] * (1.0 - fx) + r0[x1] * fx;
            let bot = r1[x0] * (1.0 - fx) + r1[x1] * fx;
            out.push(top * (1.0 - fy) + bot * fy);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsample_two_pixels() {
        // [0, 1] -> 4 samples at x_in = -0.25, 0.25, 0.75, 1.25 (edge-clamped)
        let out = resize_bilinear(&[0.0, 1.0], 2, 1, 4, 1);
        assert_eq!(out, vec![0.0, 0.25, 0.75, 1.0]);
    }
}
