//! The paper's Table 8 comparison: fuse one pair with every method and score each result
//! with every metric ([`crate::metrics::MetricReport`]), plus a grouped bar chart of it.
//!
//! Metrics are computed on 0..255 grey planes (`io::metric_plane`) of the registered sources
//! and each fused image; the sources are the registered A (colour → 8-bit grey) and B.

use super::{fuse, io::metric_plane, register, FusionError, Method, Raster};
use crate::detect::draw;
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

/// Distinct colours (the tab10 palette), one per metric column in [`COLUMNS`] order.
pub const METRIC_COLOURS: [[u8; 3]; 9] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [23, 190, 207],
];

/// The chart's title.
pub const CHART_TITLE: &str = "fusion quality by method";

/// The y axis caption: every metric is drawn as a fraction of its largest magnitude.
pub const CHART_AXIS: &str = "fraction of the largest value of each metric";

/// Where [`bar_chart`] puts its parts, in pixels of an image `width × height`: the text
/// bands are separate from the plot, so a reader (or a test) knows where labels are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChartLayout {
    /// Top-left corner of the title (scale 2 text, 14 px high).
    pub title_at: (u32, u32),
    /// Top-left corner of the y axis caption (scale 1 text, 7 px high).
    pub axis_caption_at: (u32, u32),
    /// The plot area `[x0, x1) × [y0, y1)`; bars stand on `y1 − 1`.
    pub plot: (u32, u32, u32, u32),
    /// The band of the method names below the plot, `[y0, y1)`.
    pub names_band: (u32, u32),
    /// Top-left corner of the legend (one 10 px line per metric).
    pub legend_at: (u32, u32),
}

/// Glyph height of the bitmap font at scale 1, and the widths of the legend and y axis bands.
const GLYPH_H: u32 = 7;
const LEGEND_W: u32 = 170;
const AXIS_W: u32 = 40;

/// The layout of a chart of `width × height` (at least 320 × 200 is readable; smaller
/// images still get every band, clipped).
pub fn chart_layout(width: u32, height: u32) -> ChartLayout {
    let plot_x0 = AXIS_W;
    let plot_x1 = width.saturating_sub(LEGEND_W + 10).max(plot_x0 + 1);
    let plot_y0 = 44;
    let plot_y1 = height.saturating_sub(22).max(plot_y0 + 1);
    ChartLayout {
        title_at: (8, 6),
        axis_caption_at: (8, 28),
        plot: (plot_x0, plot_y0, plot_x1, plot_y1),
        names_band: (plot_y1 + 6, plot_y1 + 6 + GLYPH_H),
        legend_at: (plot_x1 + 14, plot_y0),
    }
}

/// Three significant digits, no exponent for the values metrics take (e.g. `52.3`, `0.873`).
pub fn short_number(v: f64) -> String {
    let a = v.abs();
    if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

/// Grouped bar chart with labels: one group per method (its name below the group), one bar
/// per metric column (colours [`METRIC_COLOURS`]), each metric scaled to its largest
/// magnitude over the methods so different units share one axis; the y axis is marked 0 to
/// 1 in quarters of that maximum, and the legend names each metric with its maximum.
/// Undefined values draw no bar. Text is the project's 5×7 bitmap font
/// ([`crate::detect::draw`]); the parts lie where [`chart_layout`] says.
pub fn bar_chart(rows: &[MethodScore], width: u32, height: u32) -> RgbImage {
    bar_chart_styled(rows, width, height, true)
}

/// [`bar_chart`] with or without its text (`labels = false`: bars, axes and ticks only).
pub fn bar_chart_styled(rows: &[MethodScore], width: u32, height: u32, labels: bool) -> RgbImage {
    let (width, height) = (width.max(COLUMNS.len() as u32 * 8), height.max(8));
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let ink = Rgb([0, 0, 0]);
    let grid = Rgb([200, 200, 200]);
    let lay = chart_layout(width, height);
    let (px0, py0, px1, py1) = lay.plot;
    let (px0, py0, px1, py1) = (
        i64::from(px0),
        i64::from(py0),
        i64::from(px1),
        i64::from(py1),
    );
    let maxes: Vec<f64> = COLUMNS
        .iter()
        .map(|(_, get)| {
            rows.iter()
                .filter_map(|r| get(&r.metrics))
                .fold(0.0f64, |m, v| m.max(v.abs()))
        })
        .collect();
    // y axis, quarter ticks with their values, light grid lines
    let plot_h = (py1 - 1 - py0).max(1) as f64;
    for q in 0..=4 {
        let frac = f64::from(q) / 4.0;
        let y = py1 - 1 - (frac * plot_h).round() as i64;
        if q > 0 {
            draw::draw_line(&mut img, px0 + 1, y, px1 - 1, y, Rgb([235, 235, 235]));
        }
        draw::draw_line(&mut img, px0 - 4, y, px0, y, ink);
        if labels {
            let t = ["0", "0.25", "0.5", "0.75", "1"][q as usize];
            let tx = px0 - 6 - i64::from(draw::text_width(t, 1));
            draw::draw_text(&mut img, tx, y - 3, t, 1, ink);
        }
    }
    draw::draw_line(&mut img, px0, py0, px0, py1 - 1, ink);
    draw::draw_line(&mut img, px0, py1 - 1, px1 - 1, py1 - 1, ink);
    let ns = rows.len().max(1);
    let gw = (px1 - px0) as f64 / ns as f64;
    let bw = gw * 0.8 / COLUMNS.len() as f64;
    for (s, r) in rows.iter().enumerate() {
        let gx0 = px0 as f64 + s as f64 * gw;
        for (g, (_, get)) in COLUMNS.iter().enumerate() {
            let Some(v) = get(&r.metrics) else { continue };
            let max = maxes[g];
            let frac = if max > 0.0 {
                (v.abs() / max).min(1.0)
            } else {
                0.0
            };
            let x0 = (gx0 + gw * 0.1 + g as f64 * bw) as i64;
            let x1 = x0 + (bw * 0.85).max(1.0) as i64;
            let y0 = py1 - 1 - (frac * plot_h).round() as i64;
            let c = Rgb(METRIC_COLOURS[g % METRIC_COLOURS.len()]);
            draw::fill_rect(&mut img, x0, y0, x1, py1 - 1, c);
        }
        if s > 0 {
            let xs = gx0.round() as i64;
            draw::draw_line(&mut img, xs, py0, xs, py1 - 2, grid);
        }
        if labels {
            let name = r.method.name();
            let tw = i64::from(draw::text_width(name, 1));
            let cx = (gx0 + gw / 2.0).round() as i64;
            let y = i64::from(lay.names_band.0);
            draw::draw_text(&mut img, cx - tw / 2, y, name, 1, ink);
        }
    }
    if labels {
        let (tx, ty) = lay.title_at;
        draw::draw_text(&mut img, tx.into(), ty.into(), CHART_TITLE, 2, ink);
        let (ax, ay) = lay.axis_caption_at;
        draw::draw_text(&mut img, ax.into(), ay.into(), CHART_AXIS, 1, ink);
        let (lx, ly) = (i64::from(lay.legend_at.0), i64::from(lay.legend_at.1));
        for (g, (name, _)) in COLUMNS.iter().enumerate() {
            let y = ly + g as i64 * 12;
            let c = Rgb(METRIC_COLOURS[g % METRIC_COLOURS.len()]);
            draw::fill_rect(&mut img, lx, y, lx + 10, y + 7, c);
            let text = format!("{name} max {}", short_number(maxes[g]));
            draw::draw_text(&mut img, lx + 14, y, &text, 1, ink);
        }
    }
    img
}
