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
pub fn edge_map(image: &RgbImage, threshold: Option<f64>) -> EdgeMap {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let raw = image.as_raw();
    // luma, integer BT.601 weights
    let gray: Vec<i32> = raw
        .chunks_exact(3)
        .map(|p| (77 * i32::from(p[0]) + 150 * i32::from(p[1]) + 29 * i32::from(p[2])) >> 8)
        .collect();
    let mut mag = vec![0i32; w * h];
    if w >= 3 && h >= 3 {
        for y in 1..h - 1 {
            let (r0, r1, r2) = ((y - 1) * w, y * w, (y + 1) * w);
            for x in 1..w - 1 {
                let gx = gray[r0 + x + 1] + 2 * gray[r1 + x + 1] + gray[r2 + x + 1]
                    - gray[r0 + x - 1]
                    - 2 * gray[r1 + x - 1]
                    - gray[r2 + x - 1];
                let gy = gray[r2 + x - 1] + 2 * gray[r2 + x] + gray[r2 + x + 1]
                    - gray[r0 + x - 1]
                    - 2 * gray[r0 + x]
                    - gray[r0 + x + 1];
                mag[r1 + x] = gx.abs() + gy.abs();
            }
        }
    }
    let thr = threshold.unwrap_or_else(|| {
        let n = mag.len().max(1) as f64;
        let (s, s2) = mag.iter().fold((0f64, 0f64), |(s, s2), &m| {
            let m = f64::from(m);
            (s + m, s2 + m * m)
        });
        let mean = s / n;
        let var = (s2 / n - mean * mean).max(0.0);
        mean + 2.0 * var.sqrt()
    });
    EdgeMap {
        width: w,
        height: h,
        edges: mag.iter().map(|&m| f64::from(m) > thr).collect(),
    }
}

/// Separable square dilation with radius `r` (running counts, O(pixels)).
fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        let row = &m[y * w..(y + 1) * w];
        let mut count: usize = row.iter().take(r.min(w)).map(|&b| usize::from(b)).sum();
        for x in 0..w {
            if x + r < w {
                count += usize::from(row[x + r]);
            }
            if x > r {
                count -= usize::from(row[x - r - 1]);
            }
            tmp[y * w + x] = count > 0;
        }
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        let mut count = 0usize;
        for y in 0..(r.min(h)) {
            count += usize::from(tmp[y * w + x]);
        }
        for y in 0..h {
            if y + r < h {
                count += usize::from(tmp[(y + r) * w + x]);
            }
            if y > r {
                count -= usize::from(tmp[(y - r - 1) * w + x]);
            }
            out[y * w + x] = count > 0;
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

/// Regions of joined edges and their min/max boxes (steps 10–12), with edge pixel counts.
pub fn edge_regions(map: &EdgeMap, join_radius: usize) -> Vec<(BoxXyxy, usize)> {
    let (w, h) = (map.width, map.height);
    let mask = dilate(&map.edges, w, h, join_radius);
    let mut label = vec![0u32; w * h];
    let mut parent: Vec<u32> = vec![0];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !mask[i] {
                continue;
            }
            let mut best = 0u32;
            let mut neigh = [0u32; 4];
            if x > 0 {
                neigh[0] = label[i - 1];
            }
            if y > 0 {
                neigh[1] = label[i - w];
                if x > 0 {
                    neigh[2] = label[i - w - 1];
                }
                if x + 1 < w {
                    neigh[3] = label[i - w + 1];
                }
            }
            for &n in &neigh {
                if n != 0 {
                    let rn = find(&mut parent, n);
                    if best == 0 {
                        best = rn;
                    } else if rn != best {
                        let (a, b) = (best.min(rn), best.max(rn));
                        parent[b as usize] = a;
                        best = a;
                    }
                }
            }
            if best == 0 {
                best = parent.len() as u32;
                parent.push(best);
            }
            label[i] = best;
        }
    }
    let n = parent.len();
    let mut boxes: Vec<(f64, f64, f64, f64, usize)> =
        vec![(f64::MAX, f64::MAX, f64::MIN, f64::MIN, 0); n];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !map.edges[i] || label[i] == 0 {
                continue;
            }
            let r = find(&mut parent, label[i]) as usize;
            let b = &mut boxes[r];
            let (fx, fy) = (x as f64, y as f64);
            b.0 = b.0.min(fx);
            b.1 = b.1.min(fy);
            b.2 = b.2.max(fx);
            b.3 = b.3.max(fy);
            b.4 += 1;
        }
    }
    boxes
        .into_iter()
        .filter(|b| b.4 > 0)
        .map(|b| (BoxXyxy::new(b.0, b.1, b.2, b.3), b.4))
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

    #[test]
    fn dilation_matches_a_brute_force_window() {
        let (w, h, r) = (13, 7, 2);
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
