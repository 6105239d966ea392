//! The `--compare-all` bar chart carries its text: a title, the method name under each bar
//! group, the metric names with their maxima in a legend, and the y axis values, in the
//! project's 5×7 bitmap font, where `chart_layout` says. Checked from the outside on the
//! PNG pixels: against the same chart drawn without labels, and against the glyph bitmaps.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use image::{Rgb, RgbImage};
use roadctx_fusion::detect::draw::{draw_text, text_width};
use roadctx_fusion::image_fusion::compare::{
    bar_chart, bar_chart_styled, chart_layout, compare_all, short_number, MethodScore, CHART_TITLE,
    COLUMNS,
};
use roadctx_fusion::image_fusion::{Method, Raster};

const W: u32 = 900;
const H: u32 = 360;
const BLACK: Rgb<u8> = Rgb([0, 0, 0]);

fn rows() -> Vec<MethodScore> {
    let (w, h) = (48, 36);
    let band = |f: &dyn Fn(usize, usize) -> f64| -> Vec<f64> {
        (0..w * h)
            .map(|p| f(p / w, p % w).clamp(0.0, 1.0))
            .collect()
    };
    let r = band(&|i, j| 0.5 + 0.4 * (i as f64 / 5.0).sin() * (j as f64 / 7.0).cos());
    let g = band(&|i, j| 0.5 + 0.3 * (i as f64 / 3.0 + j as f64 / 9.0).sin());
    let b = band(&|i, j| ((i * 31 + j * 7) % 97) as f64 / 96.0);
    let pan = band(&|i, j| 0.5 + 0.45 * ((i * j) as f64 / 90.0).sin());
    let ms = Raster::new(w, h, vec![r, g, b], "ms").unwrap();
    let pan = Raster::new(w, h, vec![pan], "pan").unwrap();
    compare_all(&ms, &pan).unwrap()
}

/// Black pixels of `img` in `[x0, x1) × [y0, y1)` (clipped).
fn black_in(img: &RgbImage, x0: u32, y0: u32, x1: u32, y1: u32) -> usize {
    let mut n = 0;
    for y in y0..y1.min(img.height()) {
        for x in x0..x1.min(img.width()) {
            n += usize::from(*img.get_pixel(x, y) == BLACK);
        }
    }
    n
}

/// Font pixels of `text` at `scale`, drawn alone.
fn ink_of(text: &str, scale: u32) -> usize {
    let mut img = RgbImage::from_pixel(text_width(text, scale) + 2, 8 * scale + 2, Rgb([255; 3]));
    draw_text(&mut img, 1, 1, text, scale, BLACK);
    black_in(&img, 0, 0, img.width(), img.height())
}

#[test]
fn title_is_drawn_in_the_font_at_the_layout_position() {
    let rows = rows();
    let on = bar_chart(&rows, W, H);
    let off = bar_chart_styled(&rows, W, H, false);
    let lay = chart_layout(W, H);
    let (tx, ty) = lay.title_at;
    let tw = text_width(CHART_TITLE, 2);
    assert_eq!(black_in(&off, tx, ty, tx + tw, ty + 14), 0);
    assert_eq!(
        black_in(&on, tx, ty, tx + tw, ty + 14),
        ink_of(CHART_TITLE, 2)
    );
    // the first letter, `f` (drawn upper case), against its 5×7 bitmap at scale 2
    let f_rows: [u8; 7] = [31, 16, 16, 30, 16, 16, 16];
    for (r, bits) in f_rows.iter().enumerate() {
        for c in 0..5u32 {
            let set = bits & (1 << (4 - c)) != 0;
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let p = *on.get_pixel(tx + 2 * c + dx, ty + 2 * r as u32 + dy);
                assert_eq!(p == BLACK, set, "glyph F row {r} col {c}");
            }
        }
    }
}

#[test]
fn every_method_name_lies_under_its_group_and_every_metric_in_the_legend() {
    let rows = rows();
    assert_eq!(rows.len(), Method::ALL.len());
    let on = bar_chart(&rows, W, H);
    let off = bar_chart_styled(&rows, W, H, false);
    let lay = chart_layout(W, H);
    let (px0, py0, px1, py1) = lay.plot;
    // method names: one per group, inside the group's span, all their font pixels there
    let (ny0, ny1) = lay.names_band;
    assert_eq!(black_in(&off, 0, ny0, W, ny1), 0);
    let gw = f64::from(px1 - px0) / rows.len() as f64;
    for (i, r) in rows.iter().enumerate() {
        let gx0 = (f64::from(px0) + i as f64 * gw) as u32;
        let gx1 = (f64::from(px0) + (i + 1) as f64 * gw) as u32;
        let got = black_in(&on, gx0, ny0, gx1, ny1);
        assert_eq!(got, ink_of(r.method.name(), 1), "name of {:?}", r.method);
    }
    // legend: each metric's name and maximum
    let (lx, ly) = lay.legend_at;
    let want: usize = COLUMNS
        .iter()
        .map(|(name, get)| {
            let max = rows
                .iter()
                .filter_map(|r| get(&r.metrics))
                .fold(0.0f64, |m, v| m.max(v.abs()));
            ink_of(&format!("{name} max {}", short_number(max)), 1)
        })
        .sum();
    let legend = (lx + 14, ly, W, ly + 12 * COLUMNS.len() as u32);
    assert_eq!(black_in(&off, legend.0, legend.1, legend.2, legend.3), 0);
    assert_eq!(black_in(&on, legend.0, legend.1, legend.2, legend.3), want);
    // y axis values left of the tick marks: 0, 0.25, 0.5, 0.75, 1
    let ticks: usize = ["0", "0.25", "0.5", "0.75", "1"]
        .iter()
        .map(|t| ink_of(t, 1))
        .sum();
    assert_eq!(black_in(&off, 0, py0 - 4, px0 - 5, py1 + 4), 0);
    assert_eq!(black_in(&on, 0, py0 - 4, px0 - 5, py1 + 4), ticks);
    // the bars themselves do not depend on the labels
    for y in py0..py1 {
        for x in px0..px1 {
            assert_eq!(
                on.get_pixel(x, y),
                off.get_pixel(x, y),
                "plot pixel {x},{y}"
            );
        }
    }
}

#[test]
fn short_numbers_keep_three_significant_digits() {
    assert_eq!(short_number(114.26), "114");
    assert_eq!(short_number(52.31), "52.3");
    assert_eq!(short_number(7.456), "7.46");
    assert_eq!(short_number(0.87349), "0.873");
}
