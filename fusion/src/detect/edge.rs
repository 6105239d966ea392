//! The paper's Algorithm 2, an edge-based detector: read each line's pixels and mark the edge
//! pixels (Sobel gradient magnitude over a threshold), group the edges into regions (edge
//! pixels joined after a small dilation, 8-connected), take each region's minimum and maximum
//! coordinates as its box `(u1, v1, u2, v2)`, and classify each box's crop.
//!
//! The paper passes crops to a CNN; here the crop classifier is a trait ([`CropClassifier`])
//! so an ONNX classifier can be plugged in. The built-in [`ShapeClassifier`] is a transparent
//! baseline that looks at the box's aspect ratio and size only; it is not a learned model.

use super::{DetectError, Detection, Detector, ObjectClass};
use crate::boxes::BoxXyxy;
use image::RgbImage;

/// Classifies the crop inside one box.
pub trait CropClassifier {
    /// Returns our class (or `None`) and a confidence in [0, 1] for the crop `bbox` of `image`.
    fn classify(&self, image: &RgbImage, bbox: &BoxXyxy) -> (Option<ObjectClass>, f64);
}

/// Aspect-ratio and size rules: tall narrow boxes are pedestrians, wide boxes vehicles
/// (large and wide: bus/truck by height), near-square small boxes bicycles or motorbikes.
#[derive(Debug, Clone, Copy, Default)]
pub struct ShapeClassifier;

impl CropClassifier for ShapeClassifier {
    fn classify(&self, image: &RgbImage, b: &BoxXyxy) -> (Option<ObjectClass>, f64) {
        let w = (b.x2 - b.x1 + 1.0).max(1.0);
        let h = (b.y2 - b.y1 + 1.0).max(1.0);
        let rel_h = h / f64::from(image.height().max(1));
        let ar = w / h;
        let class = if ar < 0.6 {
            ObjectClass::Pedestrian
        } else if ar < 1.1 {
            if rel_h > 0.35 {
                ObjectClass::Truck
            } else {
                ObjectClass::Bicycle
            }
        } else if rel_h > 0.45 {
            ObjectClass::Bus
        } else {
            ObjectClass::Car
        };
        (Some(class), 0.5)
    }
}

/// Parameters of the edge detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeParams {
    /// Sobel magnitude (|gx| + |gy|, 0..2040) above which a pixel is an edge; `None`: mean + 2·std.
    pub threshold: Option<f64>,
    /// Dilation radius in pixels that joins edge fragments into one region.
    pub join_radius: usize,
    /// Regions with fewer edge pixels are dropped.
    pub min_edge_pixels: usize,
    /// Boxes narrower or lower than this (pixels) are dropped.
    pub min_side: f64,
    /// Boxes covering more than this fraction of the image are dropped (the frame itself).
    pub max_area_fraction: f64,
}

impl Default for EdgeParams {
    fn default() -> Self {
        Self {
            threshold: None,
            join_radius: 2,
            min_edge_pixels: 30,
            min_side: 8.0,
            max_area_fraction: 0.9,
        }
    }
}

/// A binary edge map, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeMap {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `true` where a pixel is an edge.
    pub edges: Vec<bool>,
}

/// Computes the edge map (steps 5–9 of Algorithm 2).
///
/// One sweep makes the integer BT.601 luma, the 3×3 Sobel magnitude `|gx| + |gy|` (exact in
/// 16 bits: at most 2040) and its sums; the threshold (`mean + 2·std` of the magnitudes, or
/// the given one) is then applied to the stored magnitudes. The sums are integers, exact in
/// `f64`, so the threshold is the same as summing the magnitudes in `f64` one by one.
pub fn edge_map(image: &RgbImage, threshold: Option<f64>) -> EdgeMap {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let raw = image.as_raw();
    let mut mag = vec![0u16; w * h];
    let (mut s, mut s2) = (0u64, 0u64);
    if w >= 3 && h >= 3 {
        // a ring of three luma rows (i16) and the two vertical Sobel passes of the middle row
        let luma_row = |y: usize, out: &mut [i16]| {
            for (o, p) in out
                .iter_mut()
                .zip(raw[y * 3 * w..(y + 1) * 3 * w].chunks_exact(3))
            {
                *o = ((77 * u32::from(p[0]) + 150 * u32::from(p[1]) + 29 * u32::from(p[2])) >> 8)
                    as i16;
            }
        };
        let mut rows = [vec![0i16; w], vec![0i16; w], vec![0i16; w]];
        luma_row(0, &mut rows[0]);
        luma_row(1, &mut rows[1]);
        let (mut sm, mut df) = (vec![0i16; w], vec![0i16; w]);
        for y in 1..h - 1 {
            luma_row(y + 1, &mut rows[(y + 1) % 3]);
            let (r0, r1, r2) = (&rows[(y - 1) % 3], &rows[y % 3], &rows[(y + 1) % 3]);
            // smoothed column (for gx) and column difference (for gy)
            for ((((o, d), &a), &b), &c) in sm.iter_mut().zip(df.iter_mut()).zip(r0).zip(r1).zip(r2)
            {
                *o = a + 2 * b + c;
                *d = c - a;
            }
            let out = &mut mag[y * w + 1..y * w + w - 1];
            let it = out
                .iter_mut()
                .zip(sm[2..].iter().zip(&sm[..w - 2]))
                .zip(df[..w - 2].iter().zip(&df[1..w - 1]).zip(&df[2..]));
            for ((o, (&sp, &sn)), ((&d0, &d1), &d2)) in it {
                let gx = sp - sn;
                let gy = d0 + 2 * d1 + d2;
                *o = gx.unsigned_abs() + gy.unsigned_abs();
            }
            // 32-bit sums over at most 1024 magnitudes: 1024 · 2040² < 2^32
            for c in mag[y * w..(y + 1) * w].chunks(1024) {
                let (mut rs, mut rs2) = (0u32, 0u32);
                for &m in c {
                    rs += u32::from(m);
                    rs2 += u32::from(m) * u32::from(m);
                }
                s += u64::from(rs);
                s2 += u64::from(rs2);
            }
        }
    }
    let thr = threshold.unwrap_or_else(|| {
        let n = mag.len().max(1) as f64;
        let mean = s as f64 / n;
        let var = (s2 as f64 / n - mean * mean).max(0.0);
        mean + 2.0 * var.sqrt()
    });
    // for an integer m, `m > thr` ⇔ `m > floor(thr)`; NaN marks nothing
    let cut: i32 = if thr.is_nan() {
        i32::MAX
    } else {
        thr.floor().clamp(-1.0, 70_000.0) as i32
    };
    EdgeMap {
        width: w,
        height: h,
        edges: mag.iter().map(|&m| i32::from(m) > cut).collect(),
    }
}

/// Separable square dilation with radius `r`: rows by prefix counts, columns by running
/// counts kept per column while the rows stream by; O(pixels) for any `r`.
pub(super) fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 || w == 0 || h == 0 {
        return m.to_vec();
    }
    let mut tmp = vec![0u8; w * h];
    let mut prefix = vec![0u32; w + 1];
    // columns whose window lies inside the row: `r..w − r`
    let inner = if w > 2 * r { r..w - r } else { 0..0 };
    for y in 0..h {
        let row = &m[y * w..(y + 1) * w];
        let mut acc = 0u32;
        for (p, &b) in prefix[1..].iter_mut().zip(row) {
            acc += u32::from(b);
            *p = acc;
        }
        let out = &mut tmp[y * w..(y + 1) * w];
        let any = |x: usize| u8::from(prefix[(x + r + 1).min(w)] > prefix[x.saturating_sub(r)]);
        for x in (0..inner.start).chain(inner.end..w) {
            out[x] = any(x);
        }
        if !inner.is_empty() {
            let n = inner.len();
            let (hi, lo) = (&prefix[2 * r + 1..2 * r + 1 + n], &prefix[..n]);
            for ((o, &a), &b) in out[inner.clone()].iter_mut().zip(hi).zip(lo) {
                *o = u8::from(a > b);
            }
        }
    }
    let mut count = vec![0u32; w];
    for y in 0..r.min(h) {
        for (c, &t) in count.iter_mut().zip(&tmp[y * w..(y + 1) * w]) {
            *c += u32::from(t);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        if y + r < h {
            for (c, &t) in count.iter_mut().zip(&tmp[(y + r) * w..(y + r + 1) * w]) {
                *c += u32::from(t);
            }
        }
        if y > r {
            for (c, &t) in count.iter_mut().zip(&tmp[(y - r - 1) * w..(y - r) * w]) {
                *c -= u32::from(t);
            }
        }
        for (o, &c) in out[y * w..(y + 1) * w].iter_mut().zip(&count) {
            *o = c > 0;
        }
    }
    out
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        parent[x as usize] = parent[p as usize];
        x = p;
    }
    x
}

/// One horizontal run of the dilated mask, with the edge pixels it holds.
struct Run {
    y: usize,
    x0: usize,
    x1: usize,
    edge_min_x: usize,
    edge_max_x: usize,
    edges: usize,
}

/// Regions of joined edges and their min/max boxes (steps 10–12), with edge pixel counts.
///
/// Regions are the 8-connected components of the dilated edge mask, found over its runs
/// (union–find on runs, a run of row `y` joined to each run of row `y − 1` it touches,
/// diagonals included); each component's root is its first run in raster order, so the
/// regions come out in the raster order of their first pixel. A box spans the region's
/// edge pixels only.
pub fn edge_regions(map: &EdgeMap, join_radius: usize) -> Vec<(BoxXyxy, usize)> {
    let (w, h) = (map.width, map.height);
    let mask = dilate(&map.edges, w, h, join_radius);
    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<u32> = Vec::new();
    let mut prev = 0..0;
    for y in 0..h {
        let row = &mask[y * w..(y + 1) * w];
        let edges = &map.edges[y * w..(y + 1) * w];
        let start = runs.len();
        let mut x = 0;
        while x < w {
            if !row[x] {
                x += 1;
                continue;
            }
            let x0 = x;
            while x < w && row[x] {
                x += 1;
            }
            let x1 = x - 1;
            let seg = &edges[x0..=x1];
            let count = seg.iter().filter(|&&e| e).count();
            let (mut emin, mut emax) = (usize::MAX, 0);
            if count > 0 {
                emin = x0 + seg.iter().position(|&e| e).unwrap_or(0);
                emax = x0 + seg.iter().rposition(|&e| e).unwrap_or(0);
            }
            let id = runs.len() as u32;
            runs.push(Run {
                y,
                x0,
                x1,
                edge_min_x: emin,
                edge_max_x: emax,
                edges: count,
            });
            parent.push(id);
        }
        // join with the touching runs of the previous row (both lists are sorted by x)
        let mut p = prev.start;
        for i in start..runs.len() {
            let (s, e) = (runs[i].x0, runs[i].x1);
            while p < prev.end && runs[p].x1 + 1 < s {
                p += 1;
            }
            let mut q = p;
            while q < prev.end && runs[q].x0 <= e + 1 {
                let (ra, rb) = (find(&mut parent, q as u32), find(&mut parent, i as u32));
                if ra != rb {
                    let (lo, hi) = (ra.min(rb), ra.max(rb));
                    parent[hi as usize] = lo;
                }
                q += 1;
            }
        }
        prev = start..runs.len();
    }
    // accumulate per root, in root order (the raster order of each region's first run)
    let mut slot = vec![u32::MAX; runs.len()];
    let mut boxes: Vec<(usize, usize, usize, usize, usize)> = Vec::new();
    for (i, run) in runs.iter().enumerate() {
        let root = find(&mut parent, i as u32) as usize;
        if run.edges == 0 {
            continue;
        }
        if slot[root] == u32::MAX {
            slot[root] = boxes.len() as u32;
            boxes.push((usize::MAX, usize::MAX, 0, 0, 0));
        }
        let b = &mut boxes[slot[root] as usize];
        b.0 = b.0.min(run.edge_min_x);
        b.1 = b.1.min(run.y);
        b.2 = b.2.max(run.edge_max_x);
        b.3 = b.3.max(run.y);
        b.4 += run.edges;
    }
    // a region's first run may hold no edge pixel: order by root, not by first edge run
    let mut order: Vec<(usize, usize)> = slot
        .iter()
        .enumerate()
        .filter(|(_, &s)| s != u32::MAX)
        .map(|(root, &s)| (root, s as usize))
        .collect();
    order.sort_unstable();
    order
        .into_iter()
        .map(|(_, s)| {
            let b = boxes[s];
            (
                BoxXyxy::new(b.0 as f64, b.1 as f64, b.2 as f64, b.3 as f64),
                b.4,
            )
        })
        .collect()
}

/// Algorithm 2 as a [`Detector`].
pub struct EdgeDetector<C: CropClassifier = ShapeClassifier> {
    /// Parameters.
    pub params: EdgeParams,
    /// Crop classifier (steps 15–19).
    pub classifier: C,
}

impl EdgeDetector<ShapeClassifier> {
    /// The detector with default parameters and the shape baseline classifier.
    pub fn new(params: EdgeParams) -> Self {
        Self {
            params,
            classifier: ShapeClassifier,
        }
    }
}

impl<C: CropClassifier> Detector for EdgeDetector<C> {
    fn name(&self) -> &str {
        "edge"
    }

    fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>, DetectError> {
        let p = self.params;
        if !(0.0..=1.0).contains(&p.max_area_fraction) {
            return Err(DetectError::Config {
                what: format!(
                    "`max_area_fraction` = {} must be in [0, 1]",
                    p.max_area_fraction
                ),
            });
        }
        let map = edge_map(image, p.threshold);
        let total = (map.width * map.height) as f64;
        let mut out = Vec::new();
        for (b, n) in edge_regions(&map, p.join_radius) {
            let (bw, bh) = (b.x2 - b.x1 + 1.0, b.y2 - b.y1 + 1.0);
            if n < p.min_edge_pixels || bw < p.min_side || bh < p.min_side {
                continue;
            }
            if bw * bh > p.max_area_fraction * total {
                continue;
            }
            let (class, conf) = self.classifier.classify(image, &b);
            // score: classifier confidence times the box's edge density, capped to [0, 1]
            let density = (n as f64 / (2.0 * (bw + bh))).min(1.0);
            out.push(Detection {
                bbox: b,
                score: (conf * density).clamp(0.0, 1.0),
                class,
                source_class: class.map_or(-1, ObjectClass::id),
                source_name: class.map(|c| c.name().to_string()),
                branch: "edge".into(),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    #[test]
    fn two_filled_rectangles_give_their_two_boxes() {
        let mut img = RgbImage::from_pixel(200, 100, Rgb([20, 20, 20]));
        for y in 20..60 {
            for x in 10..25 {
                img.put_pixel(x, y, Rgb([230, 230, 230]));
            }
        }
        for y in 50..80 {
            for x in 100..180 {
                img.put_pixel(x, y, Rgb([200, 60, 60]));
            }
        }
        let mut d = EdgeDetector::new(EdgeParams::default());
        let mut dets = d.detect(&img).unwrap();
        dets.sort_by(|a, b| a.bbox.x1.total_cmp(&b.bbox.x1));
        assert_eq!(dets.len(), 2, "{dets:?}");
        // Sobel marks the pixels on both sides of each step edge
        let b = dets[0].bbox;
        assert!(
            (b.x1 - 9.0).abs() <= 1.0 && (b.x2 - 25.0).abs() <= 1.0,
            "{b:?}"
        );
        assert!(
            (b.y1 - 19.0).abs() <= 1.0 && (b.y2 - 60.0).abs() <= 1.0,
            "{b:?}"
        );
        assert_eq!(dets[0].class, Some(ObjectClass::Pedestrian));
        assert_eq!(dets[1].class, Some(ObjectClass::Car));
    }

    #[test]
    fn flat_image_has_no_edges_and_tiny_images_do_not_panic() {
        let img = RgbImage::from_pixel(50, 50, Rgb([90, 90, 90]));
        assert!(edge_map(&img, None).edges.iter().all(|e| !e));
        let mut d = EdgeDetector::new(EdgeParams::default());
        assert!(d.detect(&img).unwrap().is_empty());
        assert!(d.detect(&RgbImage::new(1, 2)).unwrap().is_empty());
    }

    fn noisy_frame(w: u32, h: u32, seed: u32) -> RgbImage {
        let mut img = RgbImage::from_fn(w, h, |x, y| {
            let n = ((x * 7919 + y * 104_729 + seed * 31) % 23) as u8;
            let g = (60 + (y * 3) % 150) as u8;
            Rgb([g + n, g + 2 * n, g + 10 + n])
        });
        for (x0, y0, bw, bh) in [
            (5u32, 7u32, 20u32, 9u32),
            (40, 3, 6, 30),
            (w / 2, h / 2, 15, 12),
        ] {
            for y in y0..(y0 + bh).min(h) {
                for x in x0..(x0 + bw).min(w) {
                    img.put_pixel(x, y, Rgb([230, 40, (x * seed) as u8]));
                }
            }
        }
        img
    }

    /// The streamed Sobel map against the per-pixel formula with the `f64` threshold of
    /// Algorithm 2 (mean + 2·std summed one value at a time).
    #[test]
    fn edge_map_equals_the_per_pixel_formula() {
        for (w, h, seed) in [(97u32, 61u32, 1u32), (3, 3, 2), (64, 5, 3), (2, 40, 4)] {
            let img = noisy_frame(w, h, seed);
            let (wu, hu) = (w as usize, h as usize);
            let g = |x: usize, y: usize| {
                let p = img.get_pixel(x as u32, y as u32).0;
                (77 * i32::from(p[0]) + 150 * i32::from(p[1]) + 29 * i32::from(p[2])) >> 8
            };
            let mut mag = vec![0i32; wu * hu];
            for y in 1..hu.saturating_sub(1) {
                for x in 1..wu.saturating_sub(1) {
                    let gx = g(x + 1, y - 1) + 2 * g(x + 1, y) + g(x + 1, y + 1)
                        - g(x - 1, y - 1)
                        - 2 * g(x - 1, y)
                        - g(x - 1, y + 1);
                    let gy = g(x - 1, y + 1) + 2 * g(x, y + 1) + g(x + 1, y + 1)
                        - g(x - 1, y - 1)
                        - 2 * g(x, y - 1)
                        - g(x + 1, y - 1);
                    mag[y * wu + x] = gx.abs() + gy.abs();
                }
            }
            let n = mag.len() as f64;
            let (mut s, mut s2) = (0f64, 0f64);
            for &m in &mag {
                s += f64::from(m);
                s2 += f64::from(m) * f64::from(m);
            }
            let mean = s / n;
            let auto = mean + 2.0 * (s2 / n - mean * mean).max(0.0).sqrt();
            for thr in [None, Some(100.0), Some(99.5), Some(-1.0), Some(f64::NAN)] {
                let t = thr.unwrap_or(auto);
                let want: Vec<bool> = mag.iter().map(|&m| f64::from(m) > t).collect();
                assert_eq!(edge_map(&img, thr).edges, want, "{w}x{h} thr {thr:?}");
            }
        }
    }

    /// Regions by runs against a pixel flood fill (8-connected) of the dilated mask, boxes
    /// and counts over the edge pixels, regions in the raster order of their first pixel.
    #[test]
    fn run_regions_equal_a_pixel_flood_fill() {
        for (w, h, seed, r, one_in) in [
            (61usize, 43usize, 5u64, 2usize, 90u64),
            (40, 30, 9, 0, 5),
            (33, 17, 11, 1, 30),
            (120, 50, 3, 2, 60),
        ] {
            let mut st = seed;
            let edges: Vec<bool> = (0..w * h)
                .map(|_| {
                    st = st.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                    (st >> 33) % one_in == 0
                })
                .collect();
            let map = EdgeMap {
                width: w,
                height: h,
                edges: edges.clone(),
            };
            let mask = dilate(&edges, w, h, r);
            let mut seen = vec![false; w * h];
            let mut want = Vec::new();
            for start in 0..w * h {
                if !mask[start] || seen[start] {
                    continue;
                }
                let (mut bx, mut n) = ((usize::MAX, usize::MAX, 0, 0), 0);
                let mut stack = vec![start];
                seen[start] = true;
                while let Some(i) = stack.pop() {
                    let (x, y) = (i % w, i / w);
                    if edges[i] {
                        bx = (bx.0.min(x), bx.1.min(y), bx.2.max(x), bx.3.max(y));
                        n += 1;
                    }
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                            if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                                continue;
                            }
                            let j = ny as usize * w + nx as usize;
                            if mask[j] && !seen[j] {
                                seen[j] = true;
                                stack.push(j);
                            }
                        }
                    }
                }
                if n > 0 {
                    let b = BoxXyxy::new(bx.0 as f64, bx.1 as f64, bx.2 as f64, bx.3 as f64);
                    want.push((b, n));
                }
            }
            assert!(want.len() > 3, "{w}x{h}: too few regions to test");
            assert_eq!(edge_regions(&map, r), want, "{w}x{h} r {r}");
        }
    }

    #[test]
    fn dilation_matches_a_brute_force_window() {
        for (w, h, r) in [(13, 7, 2), (13, 7, 1), (13, 7, 3), (13, 7, 7), (5, 9, 4)] {
            let m: Vec<bool> = (0..w * h).map(|i| (i * 7919) % 11 == 0).collect();
            let d = dilate(&m, w, h, r);
            for y in 0..h {
                for x in 0..w {
                    let mut any = false;
                    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                            any |= m[yy * w + xx];
                        }
                    }
                    assert_eq!(d[y * w + x], any, "at {x},{y}");
                }
            }
        }
    }
}
