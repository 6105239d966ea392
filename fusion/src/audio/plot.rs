//! Scalogram and spectrogram images (PNG through `image`). Colours come from a 5-stop
//! dark-to-bright map; no plotting crate.

use image::{Rgb, RgbImage};

const STOPS: [[f64; 3]; 5] = [
    [0.0, 0.0, 4.0],
    [87.0, 16.0, 110.0],
    [188.0, 55.0, 84.0],
    [249.0, 142.0, 9.0],
    [252.0, 255.0, 164.0],
];

/// Maps `t` in [0, 1] to a colour.
pub fn colour(t: f64) -> Rgb<u8> {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * 4.0;
    let i = (t.floor() as usize).min(3);
    let f = t - i as f64;
    let c = |k: usize| (STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f).round() as u8;
    Rgb([c(0), c(1), c(2)])
}

/// Renders `rows[r][t]` (row 0 drawn at the top) as an image of `width × height` pixels,
/// each pixel sampling the nearest cell; values are normalised to the array's range.
pub fn heatmap(rows: &[Vec<f64>], width: u32, height: u32) -> RgbImage {
    let mut img = RgbImage::new(width.max(1), height.max(1));
    let nr = rows.len();
    let nt = rows.iter().map(Vec::len).min().unwrap_or(0);
    if nr == 0 || nt == 0 {
        return img;
    }
    let (lo, hi) = rows
        .iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    let span = if hi > lo { hi - lo } else { 1.0 };
    for (x, y, px) in img.enumerate_pixels_mut() {
        let r = (y as usize * nr / height.max(1) as usize).min(nr - 1);
        let t = (x as usize * nt / width.max(1) as usize).min(nt - 1);
        *px = colour((rows[r][t] - lo) / span);
    }
    img
}

/// Scalogram: `|coef|` per scale, smallest scale (highest frequency) on top.
pub fn scalogram(coefs: &[Vec<f64>], width: u32, height: u32) -> RgbImage {
    let rows: Vec<Vec<f64>> = coefs
        .iter()
        .map(|r| r.iter().map(|v| v.abs()).collect())
        .collect();
    heatmap(&rows, width, height)
}

/// Spectrogram from `power[frame][bin]`: dB (floor at max − 80 dB), lowest frequency at
/// the bottom.
pub fn spectrogram(power: &[Vec<f64>], width: u32, height: u32) -> RgbImage {
    let nb = power.first().map_or(0, Vec::len);
    let mut rows: Vec<Vec<f64>> = (0..nb)
        .rev()
        .map(|b| {
            power
                .iter()
                .map(|f| 10.0 * f[b].max(1e-10).log10())
                .collect()
        })
        .collect();
    let max = rows
        .iter()
        .flatten()
        .fold(f64::NEG_INFINITY, |m, &v| m.max(v));
    rows.iter_mut()
        .flatten()
        .for_each(|v| *v = v.max(max - 80.0));
    heatmap(&rows, width, height)
}
