//! 2D ↔ 3D geometry: LiDAR points into camera pixels with KITTI calibration, depth and
//! intensity images, LiDAR and radar bird's-eye (BEV) grids.
//!
//! Frames: KITTI velodyne (x forward, y left, z up) → camera 0 by `Tr_velo_to_cam` → the
//! rectified frame by `R0_rect` → pixels by `P2`. A point is kept when its rectified depth is
//! at least [`MIN_DEPTH_M`] and its pixel lies in the image; pixel (u, v) falls in column
//! ⌊u⌋, row ⌊v⌋. [`Projector`] is the one LiDAR → camera projection of the frame path (the
//! gate's branches, the decision's LiDAR evidence). BEV grids put x forward up the image and y to the left (row 0 = far edge).

use nalgebra::{Matrix3x4, Matrix4};

use crate::boxes::BoxXyxy;
use crate::sensors::kitti::KittiCalib;
use crate::sensors::lidar::PointCloud;
use crate::sensors::radar::PolarScan;

/// Points closer than this in front of the camera (rectified z, metres) are dropped.
pub const MIN_DEPTH_M: f64 = 0.1;

/// Why a geometry operation was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GeometryError {
    /// A grid or image specification is unusable.
    #[error("invalid {what}: expected {expected}, found {found}")]
    InvalidSpec {
        /// Which parameter.
        what: &'static str,
        /// What it must be.
        expected: &'static str,
        /// What it was.
        found: String,
    },
}

fn spec_err(what: &'static str, expected: &'static str, found: impl ToString) -> GeometryError {
    GeometryError::InvalidSpec {
        what,
        expected,
        found: found.to_string(),
    }
}

/// One LiDAR point that lands in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pixel {
    /// Index of the point in the cloud.
    pub index: u32,
    /// Horizontal pixel coordinate (sub-pixel).
    pub u: f32,
    /// Vertical pixel coordinate (sub-pixel).
    pub v: f32,
    /// Depth along the rectified camera axis, metres.
    pub depth_m: f32,
}

/// Projects velodyne points into the left colour camera (P2) of a KITTI calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Projector {
    /// P2 · R0_rect · Tr_velo_to_cam as one 3×4 matrix (homogeneous pixels).
    pub velo_to_pixel: Matrix3x4<f64>,
    /// Third row of R0_rect · Tr_velo_to_cam: the rectified depth of a point.
    pub depth_row: [f64; 4],
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    rows: [[f64; 4]; 3],
    width_f: f64,
    height_f: f64,
}

fn hom(m: &Matrix3x4<f64>) -> Matrix4<f64> {
    let mut h = Matrix4::identity();
    h.fixed_view_mut::<3, 4>(0, 0).copy_from(m);
    h
}

impl Projector {
    /// Builds the projection for an image of `width × height` pixels.
    pub fn from_kitti(calib: &KittiCalib, width: u32, height: u32) -> Self {
        let mut r0 = Matrix4::identity();
        r0.fixed_view_mut::<3, 3>(0, 0).copy_from(&calib.r0_rect);
        let rect = r0 * hom(&calib.tr_velo_to_cam);
        let m = calib.p2() * rect;
        let row = |r: usize| [m[(r, 0)], m[(r, 1)], m[(r, 2)], m[(r, 3)]];
        Self {
            velo_to_pixel: m,
            depth_row: [rect[(2, 0)], rect[(2, 1)], rect[(2, 2)], rect[(2, 3)]],
            width,
            height,
            rows: [row(0), row(1), row(2)],
            width_f: f64::from(width),
            height_f: f64::from(height),
        }
    }

    /// Projects one point; `None` when behind the camera or outside the image.
    #[inline]
    pub fn project_point(&self, p: [f32; 3]) -> Option<(f32, f32, f32)> {
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let d = &self.depth_row;
        let depth = d[0] * x + d[1] * y + d[2] * z + d[3];
        if depth.is_nan() || depth < MIN_DEPTH_M {
            return None;
        }
        let [r0, r1, r2] = &self.rows;
        let w = r2[0] * x + r2[1] * y + r2[2] * z + r2[3];
        if w.is_nan() || w <= 0.0 {
            return None;
        }
        let inv = 1.0 / w;
        let u = (r0[0] * x + r0[1] * y + r0[2] * z + r0[3]) * inv;
        let v = (r1[0] * x + r1[1] * y + r1[2] * z + r1[3]) * inv;
        if u >= 0.0 && v >= 0.0 && u < self.width_f && v < self.height_f {
            Some((u as f32, v as f32, depth as f32))
        } else {
            None
        }
    }

    /// Pixel (u, v) and rectified depth of a point in f64, not clipped to the image (a box's
    /// corner may lie outside it); `None` nearer than `near_m`. The same projection as
    /// [`Projector::project_point`].
    #[inline]
    pub fn project_unclipped(&self, p: [f64; 3], near_m: f64) -> Option<(f64, f64, f64)> {
        let [x, y, z] = p;
        let d = &self.depth_row;
        let depth = d[0] * x + d[1] * y + d[2] * z + d[3];
        let [r0, r1, r2] = &self.rows;
        let w = r2[0] * x + r2[1] * y + r2[2] * z + r2[3];
        if !(depth >= near_m && w > 0.0) {
            return None;
        }
        let u = (r0[0] * x + r0[1] * y + r0[2] * z + r0[3]) / w;
        let v = (r1[0] * x + r1[1] * y + r1[2] * z + r1[3]) / w;
        Some((u, v, depth))
    }

    /// The 2D box, clipped to the image, of a 3D axis-aligned box
    /// `[xmin, ymin, zmin, xmax, ymax, zmax]` (metres); `None` when a corner is nearer than
    /// `near_m` or less than 2 px of the box is in the image.
    pub fn project_box(&self, b: [f64; 6], near_m: f64) -> Option<BoxXyxy> {
        let mut out = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        for &x in &[b[0], b[3]] {
            for &y in &[b[1], b[4]] {
                for &z in &[b[2], b[5]] {
                    let (u, v, _) = self.project_unclipped([x, y, z], near_m)?;
                    out = [out[0].min(u), out[1].min(v), out[2].max(u), out[3].max(v)];
                }
            }
        }
        let (w, h) = (self.width_f - 1.0, self.height_f - 1.0);
        let c = [
            out[0].max(0.0),
            out[1].max(0.0),
            out[2].min(w),
            out[3].min(h),
        ];
        (c[2] - c[0] >= 2.0 && c[3] - c[1] >= 2.0).then(|| BoxXyxy::new(c[0], c[1], c[2], c[3]))
    }

    /// Projects a cloud, appending the points that land in the image to `out` (cleared first).
    pub fn project_into(&self, cloud: &PointCloud, out: &mut Vec<Pixel>) {
        out.clear();
        for (i, p) in cloud.xyz.iter().enumerate() {
            if let Some((u, v, depth_m)) = self.project_point(*p) {
                out.push(Pixel {
                    index: i as u32,
                    u,
                    v,
                    depth_m,
                });
            }
        }
    }

    /// Projects a cloud and returns the points that land in the image.
    pub fn project(&self, cloud: &PointCloud) -> Vec<Pixel> {
        let mut out = Vec::new();
        self.project_into(cloud, &mut out);
        out
    }
}

/// A sparse depth image and the matching intensity image (row-major, 0 where no return).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Depth in metres of the nearest point per pixel, 0 where none.
    pub depth_m: Vec<f32>,
    /// Intensity of that nearest point, 0 where none.
    pub intensity: Vec<f32>,
}

impl DepthImage {
    /// Number of pixels holding a return.
    pub fn filled(&self) -> usize {
        self.depth_m.iter().filter(|d| **d > 0.0).count()
    }

    /// The depth as an 8-bit image, near = bright, scaled over `max_depth_m`.
    pub fn to_luma8(&self, max_depth_m: f32) -> image::GrayImage {
        image::GrayImage::from_fn(self.width, self.height, |x, y| {
            let d = self.depth_m[(y * self.width + x) as usize];
            let v = if d > 0.0 {
                (255.0 * (1.0 - (d / max_depth_m).clamp(0.0, 1.0)))
                    .round()
                    .max(1.0)
            } else {
                0.0
            };
            image::Luma([v as u8])
        })
    }
}

/// Depth and intensity images from a cloud: per pixel, the nearest point wins.
pub fn depth_image(proj: &Projector, cloud: &PointCloud) -> DepthImage {
    let n = proj.width as usize * proj.height as usize;
    let mut img = DepthImage {
        width: proj.width,
        height: proj.height,
        depth_m: vec![0.0; n],
        intensity: vec![0.0; n],
    };
    for (i, p) in cloud.xyz.iter().enumerate() {
        if let Some((u, v, d)) = proj.project_point(*p) {
            let k = v as usize * proj.width as usize + u as usize;
            let cur = img.depth_m[k];
            if cur == 0.0 || d < cur {
                img.depth_m[k] = d;
                img.intensity[k] = cloud.intensity.get(i).copied().unwrap_or(0.0);
            }
        }
    }
    img
}

/// Extent and resolution of a bird's-eye grid in the sensor frame (x forward, y left).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevSpec {
    /// Forward range [min, max) in metres.
    pub x_m: (f64, f64),
    /// Lateral range [min, max) in metres (positive left).
    pub y_m: (f64, f64),
    /// Height range [min, max) in metres; points outside are dropped.
    pub z_m: (f64, f64),
    /// Cell size in metres.
    pub resolution_m: f64,
}

impl Default for BevSpec {
    /// 0–70 m ahead, ±40 m to the sides, −3 to 1 m in height, 0.1 m cells (KITTI practice).
    fn default() -> Self {
        Self {
            x_m: (0.0, 70.0),
            y_m: (-40.0, 40.0),
            z_m: (-3.0, 1.0),
            resolution_m: 0.1,
        }
    }
}

impl BevSpec {
    /// Grid size (rows along x, columns along y).
    pub fn shape(&self) -> Result<(usize, usize), GeometryError> {
        let r = self.resolution_m;
        if !(r.is_finite() && r > 0.0) {
            return Err(spec_err("resolution", "a positive number of metres", r));
        }
        let dim = |(a, b): (f64, f64), what: &'static str| -> Result<usize, GeometryError> {
            let n = ((b - a) / r).round();
            let ordered = a.is_finite() && b.is_finite() && b > a;
            if !ordered || !(1.0..=20_000.0).contains(&n) {
                return Err(spec_err(
                    what,
                    "min < max and at most 20000 cells",
                    format!("{a}..{b}"),
                ));
            }
            Ok(n as usize)
        };
        if self.z_m.0.partial_cmp(&self.z_m.1) != Some(std::cmp::Ordering::Less) {
            return Err(spec_err(
                "height range",
                "min < max",
                format!("{}..{}", self.z_m.0, self.z_m.1),
            ));
        }
        Ok((
            dim(self.x_m, "forward range")?,
            dim(self.y_m, "lateral range")?,
        ))
    }

    /// The cell (row, column) of a point, row 0 at the far edge and column 0 at the far left.
    #[inline]
    pub fn cell(&self, x: f64, y: f64, shape: (usize, usize)) -> Option<(usize, usize)> {
        let fx = ((x - self.x_m.0) / self.resolution_m).floor();
        let fy = ((self.y_m.1 - y) / self.resolution_m).floor();
        if fx >= 0.0 && fy >= 0.0 && (fx as usize) < shape.0 && (fy as usize) < shape.1 {
            Some((shape.0 - 1 - fx as usize, fy as usize))
        } else {
            None
        }
    }
}

/// A LiDAR bird's-eye grid with the three usual channels.
#[derive(Debug, Clone, PartialEq)]
pub struct BevGrid {
    /// Rows (along x).
    pub rows: usize,
    /// Columns (along y).
    pub cols: usize,
    /// Maximum height above `z_m.0` per cell, metres (0 where empty).
    pub height_m: Vec<f32>,
    /// Maximum intensity per cell.
    pub intensity: Vec<f32>,
    /// Number of points per cell.
    pub count: Vec<u32>,
}

/// Builds a LiDAR BEV grid.
pub fn lidar_bev(cloud: &PointCloud, spec: &BevSpec) -> Result<BevGrid, GeometryError> {
    let shape = spec.shape()?;
    let n = shape.0 * shape.1;
    let mut g = BevGrid {
        rows: shape.0,
        cols: shape.1,
        height_m: vec![0.0; n],
        intensity: vec![0.0; n],
        count: vec![0; n],
    };
    for (i, p) in cloud.xyz.iter().enumerate() {
        let z = f64::from(p[2]);
        if !(spec.z_m.0..spec.z_m.1).contains(&z) {
            continue;
        }
        if let Some((r, c)) = spec.cell(f64::from(p[0]), f64::from(p[1]), shape) {
            let k = r * shape.1 + c;
            g.count[k] += 1;
            g.height_m[k] = g.height_m[k].max((z - spec.z_m.0) as f32);
            g.intensity[k] = g.intensity[k].max(cloud.intensity.get(i).copied().unwrap_or(0.0));
        }
    }
    Ok(g)
}

/// A single-channel Cartesian radar image (row-major), sensor at the centre, forward up.
#[derive(Debug, Clone, PartialEq)]
pub struct RadarBev {
    /// Side length in pixels (square).
    pub size: usize,
    /// Metres per pixel.
    pub resolution_m: f64,
    /// Power in [0, 1].
    pub power: Vec<f32>,
}

/// Converts a polar scan to a Cartesian bird's-eye image of `size × size` pixels.
///
/// Pixel (i, j) has its centre at x = (size/2 − i − ½)·res forward and y = (j + ½ − size/2)·res
/// to the right. Its azimuth θ = atan2(y, x) ∈ [0, 2π) (clockwise from forward) and range ρ
/// are sampled bilinearly: azimuth row a = θ·A/2π (row A wraps to row 0) and range cell
/// r = ρ/res_polar − ½ (cell k covers [k, k+1)·res_polar), clamped at 0 below the first cell
/// centre; pixels beyond the last cell centre are 0.
pub fn radar_polar_to_bev(
    scan: &PolarScan,
    size: usize,
    resolution_m: f64,
) -> Result<RadarBev, GeometryError> {
    if !(resolution_m.is_finite() && resolution_m > 0.0) {
        return Err(spec_err(
            "resolution",
            "a positive number of metres",
            resolution_m,
        ));
    }
    if size == 0 || size > 20_000 {
        return Err(spec_err("image size", "1 to 20000 pixels", size));
    }
    let (na, nr) = (scan.azimuths, scan.range_cells);
    if na == 0 || nr == 0 || scan.power.len() != na * nr {
        return Err(spec_err(
            "polar scan",
            "azimuths × range cells values",
            scan.power.len(),
        ));
    }
    let half = size as f64 / 2.0;
    let two_pi = std::f64::consts::TAU;
    let mut power = vec![0.0f32; size * size];
    for i in 0..size {
        let x = (half - i as f64 - 0.5) * resolution_m;
        for j in 0..size {
            let y = (j as f64 + 0.5 - half) * resolution_m;
            let rho = x.hypot(y);
            let r = (rho / scan.range_resolution_m - 0.5).max(0.0);
            if r > (nr - 1) as f64 {
                continue;
            }
            let mut theta = y.atan2(x);
            if theta < 0.0 {
                theta += two_pi;
            }
            let a = theta / two_pi * na as f64;
            let a0 = a.floor();
            let fa = a - a0;
            let a0 = (a0 as usize) % na;
            let a1 = (a0 + 1) % na;
            let r0 = r.floor() as usize;
            let fr = r - r0 as f64;
            let r1 = (r0 + 1).min(nr - 1);
            let at = |a: usize, r: usize| f64::from(scan.power[a * nr + r]);
            let v = (1.0 - fa) * ((1.0 - fr) * at(a0, r0) + fr * at(a0, r1))
                + fa * ((1.0 - fr) * at(a1, r0) + fr * at(a1, r1));
            power[i * size + j] = v as f32;
        }
    }
    Ok(RadarBev {
        size,
        resolution_m,
        power,
    })
}
