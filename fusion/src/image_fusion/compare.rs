//! The paper's Table 8 comparison: fuse one pair with every method and score each result
//! with every metric ([`crate::metrics::MetricReport`]), plus a grouped bar chart of it.
//!
//! Metrics are computed on 0..255 luma planes of the registered sources and each fused image;
//! the sources are the registered A (colour → luma) and B.

use super::{fuse, io::metric_plane, register, FusionError, Method, Raster};
use crate::metrics::{MetricReport, Plane};
use image::{Rgb, RgbImage};
use serde::Serialize;

/// One row of the comparison table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodScore {
    /// The fusion method.
    pub method: Method,
    /// Its metrics.
    pub metrics: MetricReport,
}

/// Registers `a` and `b`, fuses them with every method in [`Method::ALL`] order, and scores
/// each fused image against the two registered sources.
pub fn compare_all(a: &Raster, b: &Raster) -> Result<Vec<MethodScore>, FusionError> {
    let (ra, pan) = register(a, b);
    let pa = metric_plane(&ra);
    let pb = Plane::from_fn(ra.width(), ra.height(), |y, x| {
        pan[y * ra.width() + x] * 255.0
    });
    let mut out = Vec::with_capacity(Method::ALL.len());
    for m in Method::ALL {
        let f = fuse(m, &ra, b)?;
        let metrics = MetricReport::compute(&pa, &pb, &metric_plane(&f)).map_err(|e| {
            FusionError::BadParameter {
                name: "images",
                reason: e.to_string(),
            }
        })?;
        out.push(MethodScore { method: m, metrics });
    }
    Ok(out)
}

/// The metric columns of the table and chart: name and value getter.
pub type Column = (&'static str, fn(&MetricReport) -> Option<f64>);

/// Columns in the paper's order (SD, AG, SF, PSNR, CC) followed by EN, MI, SSIM.
pub const COLUMNS: [Column; 9] = [
    ("SD", |m| m.sd),
    ("AG", |m| m.ag_vifb),
    ("SF", |m| m.sf_vifb),
    ("PSNR_std_dB", |m| m.psnr_standard_db),
    ("PSNR_vifb_dB", |m| m.psnr_vifb_db),
    ("CC", |m| m.cc),
    ("EN", |m| m.en_bits),
    ("MI", |m| m.mi_nats),
    ("SSIM", |m| m.ssim_gaussian),
];

/// Plain-text table: one row per method, one column per metric; `-` marks an undefined value.
pub fn table(rows: &[MethodScore]) -> String {
    let mut s = format!("{:<12}", "Model");
    for (name, _) in COLUMNS {
        s.push_str(&format!(" {name:>13}"));
    }
    s.push('\n');
    for r in rows {
        s.push_str(&format!("{:<12}", r.method.name()));
        for (_, get) in COLUMNS {
            match get(&r.metrics) {
                Some(v) => s.push_str(&format!(" {v:>13.4}")),
                None => s.push_str(&format!(" {:>13}", "-")),
            }
        }
        s.push('\n');
    }
    s
}

/// Distinct colours, one per method in [`Method::ALL`] order.
pub const METHOD_COLOURS: [[u8; 3]; 7] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
];

/// Grouped bar chart: one group per metric column, one bar per method (colours
/// [`METHOD_COLOURS`]), each group scaled to its largest magnitude so different units share
/// one axis. Undefined values draw no bar.
pub fn bar_chart(rows: &[MethodScore], width: u32, height: u32) -> RgbImage {
    let (width, height) = (width.max(COLUMNS.len() as u32 * 8), height.max(8));
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let gw = width as f64 / COLUMNS.len() as f64;
    let ns = rows.len().max(1);
    let bw = gw * 0.8 / ns as f64;
    for (g, (_, get)) in COLUMNS.iter().enumerate() {
        let max = rows
            .iter()
            .filter_map(|r| get(&r.metrics))
            .fold(0.0f64, |m, v| m.max(v.abs()));
        for (s, r) in rows.iter().enumerate() {
            let Some(v) = get(&r.metrics) else { continue };
            let frac = if max > 0.0 {
                (v.abs() / max).min(1.0)
            } else {
                0.0
            };
            let x0 = (g as f64 * gw + gw * 0.1 + s as f64 * bw) as u32;
            let x1 = ((x0 as f64 + (bw * 0.9).max(1.0)) as u32).min(width - 1);
            let y0 = ((1.0 - frac) * (height - 1) as f64) as u32;
            let c = Rgb(METHOD_COLOURS[s % METHOD_COLOURS.len()]);
            for x in x0..=x1 {
                for y in y0..height {
                    img.put_pixel(x, y, c);
                }
            }
        }
        // group separator
        let xs = ((g as f64 + 1.0) * gw) as u32;
        if xs < width {
            for y in 0..height {
                img.put_pixel(xs, y, Rgb([200, 200, 200]));
            }
        }
    }
    img
}
