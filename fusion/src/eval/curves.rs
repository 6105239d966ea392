//! Evaluation curves as CSV and PNG: precision–recall per class, sensitivity (recall) against
//! false positives per frame (the paper's Figure 13) and AP against the IoU threshold
//! (Figure 14). Plots are drawn with the crate's own bitmap font, no plotting crate.

use super::EvalError;
use crate::detect::draw::{draw_line, draw_rect, draw_text, fill_rect, text_width};
use image::{Rgb, RgbImage};
use std::fmt::Write as _;
use std::path::Path;

/// One named series of `(x, y)` points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// Points in drawing order.
    pub points: Vec<(f64, f64)>,
}

/// A curve figure: title, axis labels and series.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Title above the plot.
    pub title: String,
    /// X axis label (also the CSV column name).
    pub x_label: String,
    /// Y axis label (also the CSV column name).
    pub y_label: String,
    /// The series.
    pub series: Vec<Series>,
}

impl Curve {
    /// The curve as CSV: `series,<x_label>,<y_label>` then one row per point.
    pub fn to_csv(&self) -> String {
        let mut s = format!("series,{},{}\n", self.x_label, self.y_label);
        for se in &self.series {
            for (x, y) in &se.points {
                let _ = writeln!(s, "{},{x},{y}", se.name.replace(',', ";"));
            }
        }
        s
    }

    /// Writes the CSV to `path`.
    pub fn write_csv(&self, path: &Path) -> Result<(), EvalError> {
        std::fs::write(path, self.to_csv()).map_err(|source| EvalError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Renders the plot (axes from 0 to the data maximum, at least 1 on y).
    pub fn render(&self, width: u32, height: u32) -> RgbImage {
        let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
        let black = Rgb([0, 0, 0]);
        let grey = Rgb([220, 220, 220]);
        let (l, r, t, b) = (60i64, 20i64, 30i64, 40i64);
        let (w, h) = (i64::from(width), i64::from(height));
        let (pw, ph) = ((w - l - r).max(1), (h - t - b).max(1));
        let finite = |v: f64| v.is_finite();
        let xmax = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .filter(|v| finite(*v))
            .fold(0.0f64, f64::max)
            .max(1e-12);
        let xmax = if xmax <= 1.0 { 1.0 } else { nice_ceil(xmax) };
        let ymax = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .filter(|v| finite(*v))
            .fold(1.0f64, f64::max);
        let ymax = if ymax <= 1.0 { 1.0 } else { nice_ceil(ymax) };
        let px = |x: f64| l + ((x / xmax) * pw as f64).round() as i64;
        let py = |y: f64| t + ph - ((y / ymax) * ph as f64).round() as i64;
        for i in 0..=5 {
            let fx = xmax * f64::from(i) / 5.0;
            let fy = ymax * f64::from(i) / 5.0;
            draw_line(&mut img, px(fx), t, px(fx), t + ph, grey);
            draw_line(&mut img, l, py(fy), l + pw, py(fy), grey);
            let lx = trim(fx);
            draw_text(
                &mut img,
                px(fx) - i64::from(text_width(&lx, 1)) / 2,
                t + ph + 5,
                &lx,
                1,
                black,
            );
            let ly = trim(fy);
            draw_text(
                &mut img,
                l - 6 - i64::from(text_width(&ly, 1)),
                py(fy) - 3,
                &ly,
                1,
                black,
            );
        }
        draw_rect(&mut img, l, t, l + pw, t + ph, 1, black);
        draw_text(&mut img, l, 8, &self.title, 2, black);
        draw_text(
            &mut img,
            l + pw / 2 - i64::from(text_width(&self.x_label, 1)) / 2,
            h - 14,
            &self.x_label,
            1,
            black,
        );
        draw_text(&mut img, 4, t - 12, &self.y_label, 1, black);
        for (si, s) in self.series.iter().enumerate() {
            let c = palette(si);
            let pts: Vec<(i64, i64)> = s
                .points
                .iter()
                .filter(|p| finite(p.0) && finite(p.1))
                .map(|&(x, y)| (px(x), py(y)))
                .collect();
            for win in pts.windows(2) {
                draw_line(&mut img, win[0].0, win[0].1, win[1].0, win[1].1, c);
            }
            if pts.len() == 1 {
                fill_rect(
                    &mut img,
                    pts[0].0 - 1,
                    pts[0].1 - 1,
                    pts[0].0 + 2,
                    pts[0].1 + 2,
                    c,
                );
            }
            let ly = t + 6 + si as i64 * 11;
            let lx = l + pw - 8 - i64::from(text_width(&s.name, 1)) - 14;
            fill_rect(&mut img, lx, ly + 2, lx + 10, ly + 5, c);
            draw_text(&mut img, lx + 14, ly, &s.name, 1, c);
        }
        img
    }

    /// Renders and writes a PNG to `path`.
    pub fn write_png(&self, path: &Path, width: u32, height: u32) -> Result<(), EvalError> {
        self.render(width, height)
            .save(path)
            .map_err(|e| EvalError::Plot {
                path: path.to_path_buf(),
                msg: e.to_string(),
            })
    }
}

fn trim(v: f64) -> String {
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s.is_empty() {
        "0".into()
    } else {
        s.to_string()
    }
}

fn nice_ceil(v: f64) -> f64 {
    let p = 10f64.powf(v.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * p >= v {
            return m * p;
        }
    }
    10.0 * p
}

fn palette(i: usize) -> Rgb<u8> {
    const P: [[u8; 3]; 8] = [
        [31, 119, 180],
        [214, 39, 40],
        [44, 160, 44],
        [255, 127, 14],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [23, 190, 207],
    ];
    Rgb(P[i % P.len()])
}

/// Sensitivity against false positives per frame from detections in score order:
/// `is_fp[i]` says whether detection `i` was a false positive, `recall[i]` the recall after it.
pub fn sensitivity_vs_fppf(recall: &[f64], is_fp: &[bool], frames: usize) -> Vec<(f64, f64)> {
    let mut fp = 0usize;
    let mut out = Vec::with_capacity(recall.len() + 1);
    out.push((0.0, 0.0));
    for (r, &f) in recall.iter().zip(is_fp) {
        if f {
            fp += 1;
        }
        out.push((fp as f64 / frames.max(1) as f64, *r));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_has_one_row_per_point_and_png_draws_series() {
        let c = Curve {
            title: "PR".into(),
            x_label: "recall".into(),
            y_label: "precision".into(),
            series: vec![Series {
                name: "car".into(),
                points: vec![(0.0, 1.0), (0.5, 0.8), (1.0, 0.2)],
            }],
        };
        let csv = c.to_csv();
        assert_eq!(csv.lines().count(), 4);
        assert!(csv.starts_with("series,recall,precision\n"));
        let img = c.render(320, 240);
        let blue = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        assert!(blue > 100, "series pixels drawn: {blue}");
    }

    #[test]
    fn fppf_counts_false_positives_per_frame() {
        let v = sensitivity_vs_fppf(&[0.5, 0.5, 1.0], &[false, true, false], 2);
        assert_eq!(v, vec![(0.0, 0.0), (0.0, 0.5), (0.5, 0.5), (0.5, 1.0)]);
    }
}
