//! A background model for a fixed roadside camera, beside Algorithm 2's edge detector
//! ([`super::edge`]). An RSU camera does not move, so what does not change is road, kerb,
//! lane marking, horizon or building, and what does is a road user. The model keeps the last
//! `window` frames' luma and edge maps; the background is their per-pixel median and the
//! static edges are the pixels that were edges in at least `static_edge_fraction` of them.
//! Foreground = `|frame − background| > max(k·σ, min_diff)` (σ from the median absolute
//! deviation of the frame's differences, so noise, rain and night gain scale it), opened to
//! drop speckle, united with the frame's edges that are not static edges (the silhouette of a
//! road user whose interior matches the background). Foreground pixels are grouped as in
//! Algorithm 2 (small dilation, 8-connected regions, min/max boxes) and the boxes classified by
//! the same crop classifier. The update is selective: a foreground pixel adds the background's
//! value to the history, not its own, so a vehicle that stops is not learnt at once. A region
//! where the background holds more than twice the frame's edge pixels is a ghost (a road user
//! the model was seeded with that has since left): it is no box, and the frame is learnt there.
//!
//! The model must be seeded ([`BackgroundModel::seed`]) with frames of the same view; a frame
//! whose difference covers more than `cut_fraction` of the image is a scene cut
//! ([`BackgroundModel::is_cut`]): the caller seeds again.

use super::edge::{dilate, edge_map, edge_regions, CropClassifier, EdgeMap, ShapeClassifier};
use super::{DetectError, Detection, ObjectClass};
use crate::boxes::BoxXyxy;
use image::RgbImage;
use std::collections::VecDeque;

/// Parameters of the background model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackgroundParams {
    /// Frames kept for the median (and the static-edge vote).
    pub window: usize,
    /// Foreground at more than `k_sigma` robust standard deviations from the background.
    pub k_sigma: f64,
    /// … and at least this many grey levels (0–255).
    pub min_diff: f64,
    /// An edge pixel in at least this fraction of the window is a static edge.
    pub static_edge_fraction: f64,
    /// Dilation radius joining foreground fragments into one region, pixels.
    pub join_radius: usize,
    /// Boxes narrower or lower than this are dropped, pixels.
    pub min_side: f64,
    /// Regions with fewer foreground pixels are dropped.
    pub min_pixels: usize,
    /// Boxes covering more than this fraction of the image are dropped.
    pub max_area_fraction: f64,
    /// A frame differing from the background by more than `2 · min_diff` over more than this
    /// fraction of its pixels is a scene cut.
    pub cut_fraction: f64,
}

impl Default for BackgroundParams {
    fn default() -> Self {
        Self {
            window: 8,
            k_sigma: 4.0,
            min_diff: 10.0,
            static_edge_fraction: 0.6,
            join_radius: 2,
            min_side: 8.0,
            min_pixels: 40,
            max_area_fraction: 0.5,
            cut_fraction: 0.4,
        }
    }
}

impl BackgroundParams {
    /// Parameters for an image width (sizes are tuned at KITTI's 1242 px).
    pub fn for_width(width: u32) -> Self {
        let s = f64::from(width) / 1242.0;
        Self {
            min_side: (8.0 * s).max(3.0),
            min_pixels: ((40.0 * s * s).round() as usize).max(8),
            ..Self::default()
        }
    }
}

/// The per-pixel model (see the module docs).
#[derive(Debug, Clone)]
pub struct BackgroundModel {
    /// Parameters.
    pub params: BackgroundParams,
    width: usize,
    height: usize,
    luma: VecDeque<Vec<u8>>,
    edges: VecDeque<Vec<bool>>,
    background: Vec<u8>,
    edge_votes: Vec<u16>,
}

fn luma_of(img: &RgbImage) -> Vec<u8> {
    img.as_raw()
        .chunks_exact(3)
        .map(|p| ((77 * u32::from(p[0]) + 150 * u32::from(p[1]) + 29 * u32::from(p[2])) >> 8) as u8)
        .collect()
}

/// 3×3 opening (erosion then dilation with a square) of a mask; a pixel whose square leaves
/// the image is eroded. Both steps are the edge detector's O(pixels) dilation: the erosion
/// is the complement of the complement's dilation, inside the border.
fn open3(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let holes = dilate(&m.iter().map(|b| !b).collect::<Vec<_>>(), w, h, 1);
    let mut er = vec![false; w * h];
    for y in 1..h.saturating_sub(1) {
        let row = y * w..(y + 1) * w;
        for (x, (e, &hole)) in er[row.clone()].iter_mut().zip(&holes[row]).enumerate() {
            *e = !hole && x > 0 && x + 1 < w;
        }
    }
    dilate(&er, w, h, 1)
}

/// Windows up to this many frames take the sorting network of [`median_lower`].
const NETWORK_MAX: usize = 32;

/// Per-pixel lower median (`sorted[(n − 1)/2]`) of `n` equal-length frames into `out`.
///
/// Up to [`NETWORK_MAX`] frames, pixels go in blocks of 64 through an odd–even transposition
/// sort (a sorting network: `n` rounds of compare–exchange between neighbouring frames, so
/// the frames of every pixel end up sorted). Each compare–exchange is a `min` and a `max` over
/// 64 bytes at once, which the compiler turns into vector instructions; the default window of
/// 8 frames costs 32 of them per block, against a sort of 8 bytes per pixel. Larger windows
/// sort each pixel's values. Both give the same median.
fn median_lower(frames: &[&[u8]], out: &mut [u8]) {
    const BLOCK: usize = 64;
    let n = frames.len();
    if n == 0 {
        return;
    }
    let pick = (n - 1) / 2;
    if n > NETWORK_MAX {
        let mut buf = vec![0u8; n];
        for (i, b) in out.iter_mut().enumerate() {
            for (v, f) in buf.iter_mut().zip(frames) {
                *v = f[i];
            }
            buf.sort_unstable();
            *b = buf[pick];
        }
        return;
    }
    let mut lanes = vec![[0u8; BLOCK]; n];
    for (start, o) in (0..out.len()).step_by(BLOCK).zip(out.chunks_mut(BLOCK)) {
        let m = o.len();
        for (l, f) in lanes.iter_mut().zip(frames) {
            l[..m].copy_from_slice(&f[start..start + m]);
        }
        for round in 0..n {
            for a in (round % 2..n.saturating_sub(1)).step_by(2) {
                let (lo, hi) = lanes.split_at_mut(a + 1);
                for (p, q) in lo[a].iter_mut().zip(hi[0].iter_mut()) {
                    let (s, t) = ((*p).min(*q), (*p).max(*q));
                    *p = s;
                    *q = t;
                }
            }
        }
        o.copy_from_slice(&lanes[pick][..m]);
    }
}

impl BackgroundModel {
    /// An empty model (seed it before use).
    pub fn new(params: BackgroundParams) -> Self {
        BackgroundModel {
            params,
            width: 0,
            height: 0,
            luma: VecDeque::new(),
            edges: VecDeque::new(),
            background: Vec::new(),
            edge_votes: Vec::new(),
        }
    }

    /// Frames in the window now.
    pub fn frames(&self) -> usize {
        self.luma.len()
    }

    /// Drops the history (the next frame must be seeded again).
    pub fn clear(&mut self) {
        self.luma.clear();
        self.edges.clear();
        self.background.clear();
        self.edge_votes.clear();
    }

    /// The background (per-pixel median of the window), row-major luma; empty before seeding.
    pub fn background(&self) -> &[u8] {
        &self.background
    }

    fn push(&mut self, luma: Vec<u8>, edges: Vec<bool>) {
        self.push_only(luma, edges);
        self.recompute();
    }

    fn push_only(&mut self, luma: Vec<u8>, edges: Vec<bool>) {
        let win = self.params.window.max(1);
        while self.luma.len() >= win {
            self.luma.pop_front();
            if let Some(old) = self.edges.pop_front() {
                for (v, e) in self.edge_votes.iter_mut().zip(old) {
                    *v -= u16::from(e);
                }
            }
        }
        for (v, e) in self.edge_votes.iter_mut().zip(&edges) {
            *v += u16::from(*e);
        }
        self.luma.push_back(luma);
        self.edges.push_back(edges);
    }

    fn recompute(&mut self) {
        let frames: Vec<&[u8]> = self.luma.iter().map(Vec::as_slice).collect();
        median_lower(&frames, &mut self.background);
    }

    /// Starts the model afresh from frames of one view (all the size of the first).
    pub fn seed(&mut self, frames: &[RgbImage]) -> Result<(), DetectError> {
        self.clear();
        let Some(first) = frames.first() else {
            return Ok(());
        };
        self.width = first.width() as usize;
        self.height = first.height() as usize;
        self.background = vec![0; self.width * self.height];
        self.edge_votes = vec![0; self.width * self.height];
        for f in frames {
            self.check_size(f)?;
            self.push_only(luma_of(f), edge_map(f, None).edges);
        }
        // one median over the whole seed, not one per frame
        self.recompute();
        Ok(())
    }

    fn check_size(&self, img: &RgbImage) -> Result<(), DetectError> {
        if img.width() as usize != self.width || img.height() as usize != self.height {
            return Err(DetectError::Config {
                what: format!(
                    "frame is {}×{}, the background model is {}×{}; expected one camera's frames",
                    img.width(),
                    img.height(),
                    self.width,
                    self.height
                ),
            });
        }
        Ok(())
    }

    /// Per-pixel difference mask of `luma` against the background and its threshold.
    fn difference(&self, luma: &[u8]) -> (Vec<bool>, f64) {
        let d: Vec<u8> = luma
            .iter()
            .zip(&self.background)
            .map(|(a, b)| a.abs_diff(*b))
            .collect();
        // robust σ: 1.4826 · median |difference| (a histogram, d is 0..=255)
        let mut hist = [0usize; 256];
        for &v in &d {
            hist[usize::from(v)] += 1;
        }
        let half = d.len() / 2;
        let mut acc = 0;
        let mut mad = 0.0;
        for (v, c) in hist.iter().enumerate() {
            acc += c;
            if acc > half {
                mad = v as f64;
                break;
            }
        }
        let thr = (self.params.k_sigma * 1.4826 * mad.max(0.5)).max(self.params.min_diff);
        (d.iter().map(|&v| f64::from(v) > thr).collect(), thr)
    }

    /// Whether `img` looks like another view (a scene cut, a moved camera, or no model yet).
    pub fn is_cut(&self, img: &RgbImage) -> bool {
        if self.luma.is_empty() || self.check_size(img).is_err() {
            return true;
        }
        let far = 2.0 * self.params.min_diff;
        let luma = luma_of(img);
        let changed = luma
            .iter()
            .zip(&self.background)
            .filter(|(a, b)| f64::from(a.abs_diff(**b)) > far)
            .count() as f64;
        changed > self.params.cut_fraction * luma.len().max(1) as f64
    }

    /// The foreground mask of `img` (row-major, `true` = road user) without updating.
    pub fn foreground(&self, img: &RgbImage) -> Result<Vec<bool>, DetectError> {
        self.check_size(img)?;
        let luma = luma_of(img);
        Ok(self.foreground_of(&luma, &edge_map(img, None).edges))
    }

    fn foreground_of(&self, luma: &[u8], edges: &[bool]) -> Vec<bool> {
        let (w, h) = (self.width, self.height);
        let (diff, _) = self.difference(luma);
        let mut fg = open3(&diff, w, h);
        let need = (self.params.static_edge_fraction * self.luma.len() as f64).ceil() as u16;
        // static edges, widened by one pixel (edges jitter by a pixel with noise)
        let stat: Vec<bool> = self.edge_votes.iter().map(|v| *v >= need.max(1)).collect();
        let near_static = dilate(&stat, w, h, 1);
        // an edge pixel not near a static edge is a road user's
        for ((f, &e), &near) in fg.iter_mut().zip(edges).zip(&near_static) {
            *f |= e && !near;
        }
        fg
    }

    /// The edge map of the background image.
    fn background_edges(&self) -> Vec<bool> {
        let grey = RgbImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            let v = self.background[y as usize * self.width + x as usize];
            image::Rgb([v, v, v])
        });
        edge_map(&grey, None).edges
    }

    /// Adds a frame to the window as it is (no foreground test): for seeding frame by frame.
    pub fn add(&mut self, img: &RgbImage) -> Result<(), DetectError> {
        if self.luma.is_empty() {
            return self.seed(std::slice::from_ref(img));
        }
        self.check_size(img)?;
        self.push(luma_of(img), edge_map(img, None).edges);
        Ok(())
    }

    /// Detects the road users in `img` and then adds it to the model (selectively).
    pub fn detect(&mut self, img: &RgbImage) -> Result<Vec<Detection>, DetectError> {
        self.detect_with(img, &ShapeClassifier, &[], true)
    }

    /// As [`BackgroundModel::detect`], with a crop classifier, extra foreground squares
    /// `(x, y, radius)` united with the mask before grouping (e.g. projected LiDAR returns),
    /// and whether to add the frame to the model afterwards (once per frame).
    pub fn detect_with<C: CropClassifier>(
        &mut self,
        img: &RgbImage,
        classifier: &C,
        extra: &[(i64, i64, i64)],
        update: bool,
    ) -> Result<Vec<Detection>, DetectError> {
        let p = self.params;
        if !(0.0..=1.0).contains(&p.max_area_fraction) {
            return Err(DetectError::Config {
                what: format!(
                    "`max_area_fraction` = {} must be in [0, 1]",
                    p.max_area_fraction
                ),
            });
        }
        if self.luma.is_empty() {
            self.seed(std::slice::from_ref(img))?;
        }
        self.check_size(img)?;
        let (w, h) = (self.width, self.height);
        let luma = luma_of(img);
        let edges = edge_map(img, None).edges;
        let mut fg = self.foreground_of(&luma, &edges);
        for &(x, y, r) in extra {
            for py in (y - r).max(0)..=(y + r).min(h as i64 - 1) {
                for px in (x - r).max(0)..=(x + r).min(w as i64 - 1) {
                    fg[py as usize * w + px as usize] = true;
                }
            }
        }
        let map = EdgeMap {
            width: w,
            height: h,
            edges: fg,
        };
        let total = (w * h) as f64;
        let mut out = Vec::new();
        let mut background_edges: Option<Vec<bool>> = None;
        let mut ghosts: Vec<BoxXyxy> = Vec::new();
        for (b, n) in edge_regions(&map, p.join_radius) {
            let (bw, bh) = (b.x2 - b.x1 + 1.0, b.y2 - b.y1 + 1.0);
            if n < p.min_pixels || bw < p.min_side || bh < p.min_side {
                continue;
            }
            if bw * bh > p.max_area_fraction * total {
                continue;
            }
            let bg_edges = background_edges.get_or_insert_with(|| self.background_edges());
            if is_ghost(&b, &edges, bg_edges, w) {
                ghosts.push(b);
                continue;
            }
            let (class, conf) = classifier.classify(img, &b);
            let fill = (n as f64 / (bw * bh)).min(1.0);
            out.push(Detection {
                bbox: b,
                score: (conf * (0.5 + 0.5 * fill)).clamp(0.0, 1.0),
                class,
                source_class: class.map_or(-1, ObjectClass::id),
                source_name: class.map(|c| c.name().to_string()),
                branch: "background".into(),
            });
        }
        if !update {
            return Ok(out);
        }
        // selective update: the background's value where the frame is foreground, but the
        // frame's own inside a ghost (what left is learnt at once)
        let in_ghost = |i: usize| {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            ghosts
                .iter()
                .any(|g| x >= g.x1 && x <= g.x2 && y >= g.y1 && y <= g.y2)
        };
        let upd: Vec<u8> = luma
            .iter()
            .zip(&map.edges)
            .zip(&self.background)
            .enumerate()
            .map(|(i, ((l, f), b))| if *f && !in_ghost(i) { *b } else { *l })
            .collect();
        self.push(upd, edges);
        Ok(out)
    }
}

/// Whether the foreground region boxed by `b` is a ghost: a road user the background holds
/// and the frame no longer shows (it stood there while the model was seeded, then left).
/// What arrives brings its outline into the frame; what left takes it away, so a ghost's box
/// holds fewer than half as many of the frame's edge pixels as of the background's.
fn is_ghost(b: &BoxXyxy, frame_edges: &[bool], background_edges: &[bool], width: usize) -> bool {
    let (mut in_frame, mut in_background) = (0usize, 0usize);
    for y in b.y1 as usize..=b.y2 as usize {
        for x in b.x1 as usize..=b.x2 as usize {
            let i = y * width + x;
            in_frame += usize::from(frame_edges.get(i).copied().unwrap_or(false));
            in_background += usize::from(background_edges.get(i).copied().unwrap_or(false));
        }
    }
    2 * in_frame < in_background
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    /// The opening by dilations against the square's pixel-by-pixel test.
    #[test]
    fn open3_equals_the_pixel_by_pixel_opening() {
        fn reference(m: &[bool], w: usize, h: usize) -> Vec<bool> {
            let at = |x: isize, y: isize| {
                x >= 0
                    && y >= 0
                    && (x as usize) < w
                    && (y as usize) < h
                    && m[y as usize * w + x as usize]
            };
            let mut er = vec![false; w * h];
            for y in 0..h {
                for x in 0..w {
                    let (xi, yi) = (x as isize, y as isize);
                    er[y * w + x] = (-1..=1).all(|dy| (-1..=1).all(|dx| at(xi + dx, yi + dy)));
                }
            }
            let mut out = vec![false; w * h];
            for y in 0..h {
                for x in 0..w {
                    for yy in y.saturating_sub(1)..(y + 2).min(h) {
                        for xx in x.saturating_sub(1)..(x + 2).min(w) {
                            out[y * w + x] |= er[yy * w + xx];
                        }
                    }
                }
            }
            out
        }
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        for (w, h, density) in [
            (1, 1, 1),
            (2, 5, 1),
            (3, 3, 1),
            (17, 9, 2),
            (40, 23, 3),
            (5, 40, 2),
        ] {
            for _ in 0..20 {
                let m: Vec<bool> = (0..w * h)
                    .map(|_| {
                        s ^= s << 13;
                        s ^= s >> 7;
                        s ^= s << 17;
                        !s.is_multiple_of(density + 1)
                    })
                    .collect();
                assert_eq!(open3(&m, w, h), reference(&m, w, h), "{w}x{h}");
            }
        }
    }

    /// A road scene: sky over grass over a grey road with a white lane line, plus noise.
    fn frame(seed: u64, boxes: &[(u32, u32, u32, u32, [u8; 3])]) -> RgbImage {
        let (w, h) = (240u32, 120u32);
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        let mut img = RgbImage::from_fn(w, h, |x, y| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let n = ((s >> 33) % 5) as u8;
            let base = if y < 40 {
                [120, 160, 220]
            } else if y < 55 {
                [60, 120, 50]
            } else if (x as i64 - 120).abs() < 2 + (y as i64 - 55) / 10 {
                [235, 235, 235]
            } else {
                [100, 100, 100]
            };
            Rgb([base[0] + n, base[1] + n, base[2] + n])
        });
        for &(x0, y0, x1, y1, c) in boxes {
            for y in y0..y1 {
                for x in x0..x1 {
                    img.put_pixel(x, y, Rgb(c));
                }
            }
        }
        img
    }

    /// The sorting network's median against sorting each pixel's values, for every window
    /// length up to past the network's limit, on lengths that are not a multiple of the block.
    #[test]
    fn median_network_equals_sorted_median() {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            // few distinct values too, so ties occur
            if s.is_multiple_of(3) {
                (s >> 40) as u8 & 3
            } else {
                (s >> 40) as u8
            }
        };
        for n in 1..=NETWORK_MAX + 2 {
            let len = 64 * 3 + 17;
            let frames: Vec<Vec<u8>> = (0..n).map(|_| (0..len).map(|_| next()).collect()).collect();
            let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
            let mut got = vec![0u8; len];
            median_lower(&refs, &mut got);
            for (i, &g) in got.iter().enumerate() {
                let mut v: Vec<u8> = frames.iter().map(|f| f[i]).collect();
                v.sort_unstable();
                assert_eq!(g, v[(n - 1) / 2], "n {n}, pixel {i}");
            }
        }
    }

    #[test]
    fn a_car_in_the_seed_that_drives_off_leaves_no_ghost() {
        // seeded while a car stood on the plain road: the background holds it
        let car = (20, 62, 60, 90, [30, 30, 35]);
        let seeds: Vec<RgbImage> = (0..6).map(|k| frame(k, &[car])).collect();
        let mut m = BackgroundModel::new(BackgroundParams::default());
        m.seed(&seeds).unwrap();
        // it drove off: the empty road is no road user, now or later
        for k in 0..12 {
            let d = m.detect(&frame(20 + k, &[])).unwrap();
            assert!(d.is_empty(), "frame {k}: {d:?}");
        }
        // and a car that arrives where it stood is one
        let d = m.detect(&frame(40, &[car])).unwrap();
        assert_eq!(d.len(), 1, "{d:?}");
    }

    #[test]
    fn a_car_over_the_lane_line_is_one_box_and_the_road_is_none() {
        let seeds: Vec<RgbImage> = (0..6).map(|k| frame(k, &[])).collect();
        let mut m = BackgroundModel::new(BackgroundParams::default());
        m.seed(&seeds).unwrap();
        // the empty road: nothing
        assert!(m.detect(&frame(10, &[])).unwrap().is_empty());
        // a dark car across the lane line and the grass edge
        let img = frame(11, &[(100, 50, 150, 80, [30, 30, 35])]);
        let d = m.detect(&img).unwrap();
        assert_eq!(d.len(), 1, "{d:?}");
        let b = d[0].bbox;
        assert!(
            (b.x1 - 100.0).abs() <= 2.0 && (b.x2 - 149.0).abs() <= 2.0,
            "{b:?}"
        );
        assert!(
            (b.y1 - 50.0).abs() <= 2.0 && (b.y2 - 79.0).abs() <= 2.0,
            "{b:?}"
        );
        // the Algorithm 2 edge detector joins the same car with the lane line and horizon
        let mut e =
            super::super::edge::EdgeDetector::new(super::super::edge::EdgeParams::default());
        let de = super::super::Detector::detect(&mut e, &img).unwrap();
        assert!(
            !de.iter()
                .any(|x| crate::boxes::iou(&x.bbox, &b, crate::boxes::IouConvention::Coco) > 0.5),
            "{de:?}"
        );
    }

    #[test]
    fn a_stopped_car_stays_foreground_for_a_while_and_a_cut_is_seen() {
        let seeds: Vec<RgbImage> = (0..8).map(|k| frame(k, &[])).collect();
        let mut m = BackgroundModel::new(BackgroundParams::default());
        m.seed(&seeds).unwrap();
        let car = [(40, 60, 90, 90, [200, 30, 30])];
        for k in 0..6 {
            let d = m.detect(&frame(20 + k, &car)).unwrap();
            assert_eq!(d.len(), 1, "frame {k}: {d:?}");
        }
        assert!(!m.is_cut(&frame(40, &car)));
        let night = RgbImage::from_pixel(240, 120, Rgb([5, 5, 5]));
        assert!(m.is_cut(&night));
        assert!(m.detect(&RgbImage::new(10, 10)).is_err());
    }
}
