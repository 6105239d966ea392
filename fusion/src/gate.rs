//! ρ (the paper's Eq. 13–14): which detection branches run for a context, and the branches
//! themselves. Branches are single sensors (left camera, LiDAR, radar) and early fusions on
//! aligned data (left + right camera matched per pixel, camera + LiDAR painted into the image,
//! radar + LiDAR on the bird's-eye grid). Two gates pick the top-k: a knowledge table after
//! the paper's Table 1, and a learned table (each branch's mAP per estimated context on a
//! training scene). A learned table can also hold, per context, the branch set whose late
//! fusion scored best on the training frames for its cost ([`crate::training`]): the gate
//! [`Gate::Set`] runs that set, of any size. Only the selected branches run; their outputs
//! meet in late fusion (WBF weighted by the gate, or NMS) in [`crate::pipeline`].

use crate::boxes::BoxXyxy;
use crate::context::Context;
use crate::detect::edge::{EdgeDetector, EdgeParams};
use crate::detect::{DetectError, Detection, Detector, ObjectClass};
use crate::geometry::Projector;
use crate::sensors::lidar::PointCloud;
use crate::sensors::radar::PolarScan;
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fmt;
use std::str::FromStr;

/// A detection branch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Branch {
    /// Edge detector on the left camera.
    Camera,
    /// LiDAR clusters on the bird's-eye grid, projected into the left camera.
    Lidar,
    /// Radar targets (polar CFAR-like threshold), projected with a nominal car size.
    Radar,
    /// Early fusion of the stereo pair: each left pixel averaged with its best right match.
    Stereo,
    /// Early fusion of camera and LiDAR: above-ground returns painted into the image.
    CameraLidar,
    /// Early fusion of radar and LiDAR: LiDAR clusters kept where radar confirms them.
    RadarLidar,
}

impl Branch {
    /// All branches in a fixed order.
    pub const ALL: [Branch; 6] = [
        Branch::Camera,
        Branch::Lidar,
        Branch::Radar,
        Branch::Stereo,
        Branch::CameraLidar,
        Branch::RadarLidar,
    ];

    /// Snake-case name.
    pub fn name(self) -> &'static str {
        match self {
            Branch::Camera => "camera",
            Branch::Lidar => "lidar",
            Branch::Radar => "radar",
            Branch::Stereo => "stereo",
            Branch::CameraLidar => "camera_lidar",
            Branch::RadarLidar => "radar_lidar",
        }
    }

    /// Position in [`Branch::ALL`].
    pub fn index(self) -> usize {
        Branch::ALL.iter().position(|b| *b == self).unwrap_or(0)
    }

    /// Whether its output carries camera evidence.
    pub fn uses_camera(self) -> bool {
        matches!(self, Branch::Camera | Branch::Stereo | Branch::CameraLidar)
    }
}

impl fmt::Display for Branch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Branch {
    type Err = GateError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Branch::ALL
            .iter()
            .copied()
            .find(|b| b.name() == s.trim())
            .ok_or_else(|| GateError::Unknown {
                what: format!(
                    "unknown branch `{s}`; expected one of camera, lidar, radar, stereo, camera_lidar, radar_lidar"
                ),
            })
    }
}

/// Errors of the gate and its branches.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GateError {
    /// A name or value is not known.
    #[error("{what}")]
    Unknown {
        /// What and what was expected.
        what: String,
    },
    /// A branch needs an input the frame does not have.
    #[error("branch `{branch}` needs the {input}, which this frame lacks")]
    MissingInput {
        /// The branch.
        branch: Branch,
        /// The missing input.
        input: &'static str,
    },
    /// The detector failed.
    #[error(transparent)]
    Detect(#[from] DetectError),
}

/// Points nearer than this in front of the camera (metres) project to no pixel in the
/// branches and the decision (a box with a corner that near is no box).
pub const CAMERA_NEAR_M: f64 = 0.5;

/// One frame's inputs to the branches.
#[derive(Debug, Clone, Copy)]
pub struct BranchInputs<'a> {
    /// Left camera.
    pub left: &'a RgbImage,
    /// Right camera (needed by [`Branch::Stereo`]).
    pub right: Option<&'a RgbImage>,
    /// LiDAR cloud in the velodyne frame.
    pub cloud: Option<&'a PointCloud>,
    /// Radar scan, forward = azimuth row 0, clockwise.
    pub radar: Option<&'a PolarScan>,
    /// Left camera model.
    pub camera: &'a Projector,
    /// Road height in the velodyne frame, metres (KITTI: −1.73).
    pub ground_z: f64,
    /// Stereo baseline × focal length, pixel·metres (disparity = this / depth).
    pub stereo_bf: f64,
}

/// A LiDAR cluster: its 3D extent and point count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cluster {
    /// `[xmin, ymin, zmin, xmax, ymax, zmax]`, metres.
    pub extent: [f64; 6],
    /// Number of returns.
    pub points: usize,
}

const CELL_M: f64 = 0.5;

/// Above-ground returns grouped on a 0.5 m grid (8-connected); clusters larger than 12 m or
/// taller than 4.5 m (buildings) and those under `min_points` are dropped.
pub fn lidar_clusters(cloud: &PointCloud, ground_z: f64, min_points: usize) -> Vec<Cluster> {
    let mut cells: HashMap<(i32, i32), [f64; 7]> = HashMap::new();
    for p in &cloud.xyz {
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        if !(ground_z + 0.3..=ground_z + 4.5).contains(&z)
            || !(1.0..=80.0).contains(&x)
            || y.abs() > 30.0
        {
            continue;
        }
        let k = ((x / CELL_M).floor() as i32, (y / CELL_M).floor() as i32);
        let e = cells.entry(k).or_insert([
            f64::MAX,
            f64::MAX,
            f64::MAX,
            f64::MIN,
            f64::MIN,
            f64::MIN,
            0.0,
        ]);
        e[0] = e[0].min(x);
        e[1] = e[1].min(y);
        e[2] = e[2].min(z);
        e[3] = e[3].max(x);
        e[4] = e[4].max(y);
        e[5] = e[5].max(z);
        e[6] += 1.0;
    }
    let mut keys: Vec<(i32, i32)> = cells.keys().copied().collect();
    keys.sort_unstable();
    let mut seen: HashMap<(i32, i32), bool> = HashMap::new();
    let mut out = Vec::new();
    for k in keys {
        if seen.contains_key(&k) {
            continue;
        }
        seen.insert(k, true);
        let mut q = VecDeque::from([k]);
        let mut ext = [f64::MAX, f64::MAX, f64::MAX, f64::MIN, f64::MIN, f64::MIN];
        let mut n = 0.0;
        while let Some(c) = q.pop_front() {
            let Some(e) = cells.get(&c) else { continue };
            for i in 0..3 {
                ext[i] = ext[i].min(e[i]);
                ext[i + 3] = ext[i + 3].max(e[i + 3]);
            }
            n += e[6];
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let nb = (c.0 + dx, c.1 + dy);
                    if cells.contains_key(&nb) && !seen.contains_key(&nb) {
                        seen.insert(nb, true);
                        q.push_back(nb);
                    }
                }
            }
        }
        let (dx, dy, dz) = (ext[3] - ext[0], ext[4] - ext[1], ext[5] - ext[2]);
        if (n as usize) < min_points || dx.max(dy) > 12.0 || !(0.5..=4.0).contains(&dz) {
            continue;
        }
        out.push(Cluster {
            extent: ext,
            points: n as usize,
        });
    }
    out
}

/// Class of a cluster by its size (the LiDAR sees the near faces; vehicles are completed to
/// their nominal length away from the sensor).
pub fn cluster_class(c: &Cluster) -> (ObjectClass, [f64; 6]) {
    let e = c.extent;
    let (dx, dy, dz) = (e[3] - e[0], e[4] - e[1], e[5] - e[2]);
    let long = dx.max(dy);
    let class = if long < 1.1 && dz > 1.2 {
        ObjectClass::Pedestrian
    } else if long < 2.3 && dx.min(dy) < 1.0 && dz > 1.2 {
        ObjectClass::Bicycle
    } else if dz > 2.7 {
        ObjectClass::Truck
    } else if dz > 1.85 {
        ObjectClass::Van
    } else {
        ObjectClass::Car
    };
    let mut b = e;
    let (l, w) = match class {
        ObjectClass::Truck => (8.0, 2.5),
        ObjectClass::Van => (5.0, 2.0),
        ObjectClass::Car => (4.2, 1.8),
        _ => (0.0, 0.0),
    };
    if dx < l {
        b[3] = b[0] + l;
    }
    if dy < w {
        let c = (b[1] + b[4]) / 2.0;
        b[1] = c - w / 2.0;
        b[4] = c + w / 2.0;
    }
    (class, b)
}

fn det(bbox: BoxXyxy, score: f64, class: ObjectClass, branch: Branch) -> Detection {
    Detection {
        bbox,
        score: score.clamp(0.0, 1.0),
        class: Some(class),
        source_class: class.id(),
        source_name: Some(class.name().into()),
        branch: branch.name().into(),
    }
}

fn min_points(camera: &Projector) -> usize {
    // scaled scenes have fewer azimuth steps: fewer returns per object
    ((f64::from(camera.width) / 1242.0) * 12.0).round().max(3.0) as usize
}

fn lidar_branch(inp: &BranchInputs, branch: Branch) -> Result<Vec<Detection>, GateError> {
    let cloud = inp.cloud.ok_or(GateError::MissingInput {
        branch,
        input: "LiDAR cloud",
    })?;
    let mp = min_points(inp.camera);
    let mut out = Vec::new();
    for c in lidar_clusters(cloud, inp.ground_z, mp) {
        let (class, b) = cluster_class(&c);
        if let Some(bb) = inp.camera.project_box(b, CAMERA_NEAR_M) {
            let score = 0.05 + 0.9 * (1.0 - (-(c.points as f64) / (4.0 * mp as f64)).exp());
            out.push(det(bb, score, class, branch));
        }
    }
    Ok(out)
}

/// Radar targets `(x, y, peak power)` in the velodyne frame (y left): connected cells above
/// `threshold` (at least two) within ±60° of forward.
pub fn radar_targets(scan: &PolarScan, threshold: f32) -> Vec<(f64, f64, f64)> {
    let (na, nr) = (scan.azimuths, scan.range_cells);
    let mut seen = vec![false; na * nr];
    let mut out = Vec::new();
    let front = (na as f64 / 6.0).ceil() as usize;
    let rows: Vec<usize> = (0..=front).chain((na.saturating_sub(front))..na).collect();
    for &a in &rows {
        for r in 2..nr {
            let i = a * nr + r;
            if seen[i] || scan.power[i] <= threshold {
                continue;
            }
            seen[i] = true;
            let mut q = VecDeque::from([(a, r)]);
            let (mut n, mut best, mut best_cell) = (0usize, 0.0f32, (a, r));
            while let Some((ca, cr)) = q.pop_front() {
                n += 1;
                let p = scan.power[ca * nr + cr];
                if p > best {
                    best = p;
                    best_cell = (ca, cr);
                }
                for da in [na - 1, 0, 1] {
                    for dr in [-1i64, 0, 1] {
                        let na2 = (ca + da) % na;
                        let nr2 = cr as i64 + dr;
                        if nr2 < 0 || nr2 >= nr as i64 {
                            continue;
                        }
                        let j = na2 * nr + nr2 as usize;
                        if !seen[j] && scan.power[j] > threshold {
                            seen[j] = true;
                            q.push_back((na2, nr2 as usize));
                        }
                    }
                }
            }
            if n >= 2 {
                let az = best_cell.0 as f64 / na as f64 * std::f64::consts::TAU;
                let range = (best_cell.1 as f64 + 0.5) * scan.range_resolution_m;
                out.push((range * az.cos(), -range * az.sin(), f64::from(best)));
            }
        }
    }
    out
}

fn radar_branch(inp: &BranchInputs) -> Result<Vec<Detection>, GateError> {
    let scan = inp.radar.ok_or(GateError::MissingInput {
        branch: Branch::Radar,
        input: "radar scan",
    })?;
    let g = inp.ground_z;
    let mut out = Vec::new();
    for (x, y, p) in radar_targets(scan, 0.35) {
        let (class, b) = if p < 0.55 {
            (
                ObjectClass::Pedestrian,
                [x, y - 0.3, g, x + 0.6, y + 0.3, g + 1.75],
            )
        } else {
            (ObjectClass::Car, [x, y - 0.9, g, x + 4.2, y + 0.9, g + 1.5])
        };
        if let Some(bb) = inp.camera.project_box(b, CAMERA_NEAR_M) {
            out.push(det(bb, 0.2 + 0.7 * p, class, Branch::Radar));
        }
    }
    Ok(out)
}

/// Radar power at a velodyne position (nearest cell), 0 outside the scan.
pub fn radar_power_at(scan: &PolarScan, x: f64, y: f64) -> f64 {
    let mut az = (-y).atan2(x);
    if az < 0.0 {
        az += std::f64::consts::TAU;
    }
    let a = ((az / std::f64::consts::TAU * scan.azimuths as f64).round() as usize)
        % scan.azimuths.max(1);
    let r = (x.hypot(y) / scan.range_resolution_m) as usize;
    if r >= scan.range_cells {
        return 0.0;
    }
    let mut best = 0.0f32;
    for da in [scan.azimuths - 1, 0, 1] {
        let row = (a + da) % scan.azimuths;
        for rr in r.saturating_sub(4)..(r + 4).min(scan.range_cells) {
            best = best.max(scan.power[row * scan.range_cells + rr]);
        }
    }
    f64::from(best)
}

fn radar_lidar_branch(inp: &BranchInputs) -> Result<Vec<Detection>, GateError> {
    let b = Branch::RadarLidar;
    let cloud = inp.cloud.ok_or(GateError::MissingInput {
        branch: b,
        input: "LiDAR cloud",
    })?;
    let scan = inp.radar.ok_or(GateError::MissingInput {
        branch: b,
        input: "radar scan",
    })?;
    let mp = min_points(inp.camera);
    let mut out = Vec::new();
    for c in lidar_clusters(cloud, inp.ground_z, mp) {
        let e = c.extent;
        // radar support: the strongest cell over the cluster's footprint
        let mut support = 0.0f64;
        let steps = 3;
        for i in 0..=steps {
            for j in 0..=steps {
                let x = e[0] + (e[3] - e[0]) * f64::from(i) / f64::from(steps);
                let y = e[1] + (e[4] - e[1]) * f64::from(j) / f64::from(steps);
                support = support.max(radar_power_at(scan, x, y));
            }
        }
        let lidar = 1.0 - (-(c.points as f64) / (4.0 * mp as f64)).exp();
        let score = if support > 0.25 {
            0.1 + 0.45 * lidar + 0.45 * support
        } else if c.points > 6 * mp {
            0.3 * lidar
        } else {
            continue;
        };
        let (class, bb3) = cluster_class(&c);
        if let Some(bb) = inp.camera.project_box(bb3, CAMERA_NEAR_M) {
            out.push(det(bb, score, class, b));
        }
    }
    Ok(out)
}

/// Early stereo fusion: each left pixel averaged with the right pixel, on the same row and up
/// to the disparity of a 4 m depth to its left, whose grey level is closest (a per-pixel
/// winner-take-all match in steps of 2 px). Bright specks seen by one camera only are halved.
///
/// The grey level `3R + 4G + B` of both images is formed once per row; the search then runs
/// disparity by disparity over the whole row ([`stereo_sweep`]), keeping per pixel the
/// smallest key `difference << s | disparity / 2`: the smallest difference, and of equal ones
/// the smallest disparity, the pixel-by-pixel search's choice. On a CPU with AVX2 the same
/// sweep runs in its AVX2 build (eight pixels an instruction), chosen at run time.
pub fn fuse_stereo(left: &RgbImage, right: &RgbImage, stereo_bf: f64) -> RgbImage {
    let (w, h) = left.dimensions();
    if right.dimensions() != (w, h) {
        return left.clone();
    }
    let (w, h) = (w as usize, h as usize);
    let (dtop, shift) = stereo_search(stereo_bf, w);
    let mask = (1u32 << shift) - 1;
    let (l, r) = (left.as_raw(), right.as_raw());
    let (mut gl, mut gr) = (vec![0i32; w], vec![0i32; w]);
    let mut best = vec![0u32; w];
    let mut out = RgbImage::new(w as u32, h as u32);
    let o = &mut *out;
    for y in 0..h {
        let (lr, rr) = (
            &l[3 * w * y..3 * w * (y + 1)],
            &r[3 * w * y..3 * w * (y + 1)],
        );
        stereo_grey(lr, &mut gl);
        stereo_grey(rr, &mut gr);
        best.fill(u32::MAX);
        #[cfg(target_arch = "x86_64")]
        let swept = wide::stereo_sweep(&mut best, &gl, &gr, dtop, shift);
        #[cfg(not(target_arch = "x86_64"))]
        let swept = false;
        if !swept {
            stereo_sweep(&mut best, &gl, &gr, dtop, shift);
        }
        let orow = &mut o[3 * w * y..3 * w * (y + 1)];
        for (x, &key) in best.iter().enumerate() {
            let d = 2 * (key & mask) as usize;
            let (i, j) = (3 * x, 3 * (x - d));
            for k in 0..3 {
                orow[i + k] = ((u16::from(lr[i + k]) + u16::from(rr[j + k])) / 2) as u8;
            }
        }
    }
    out
}

/// Largest disparity [`fuse_stereo`] searches, whatever the baseline: its half and a
/// difference share one 32-bit key.
const MAX_DISPARITY: usize = 1 << 20;

/// [`fuse_stereo`]'s search for a baseline × focal length and an image width: the largest
/// disparity tried, and the key's shift (a disparity's half takes the low bits, a
/// difference, at most 8 × 255, the 11 above).
fn stereo_search(stereo_bf: f64, w: usize) -> (usize, u32) {
    let dmax = ((stereo_bf / 4.0).round().max(2.0) as usize).min(MAX_DISPARITY);
    let dtop = dmax.min(w.saturating_sub(1));
    (dtop, usize::BITS - (dtop / 2).leading_zeros())
}

/// The grey level `3R + 4G + B` of an RGB row.
fn stereo_grey(row: &[u8], out: &mut [i32]) {
    for (g, p) in out.iter_mut().zip(row.chunks_exact(3)) {
        *g = i32::from(p[0]) * 3 + i32::from(p[1]) * 4 + i32::from(p[2]);
    }
}

/// One row of [`fuse_stereo`]'s search: pixel x at disparity d (d ≤ x, even) matches right
/// pixel x − d; `best[x]` keeps the smallest `|difference| << shift | d / 2`.
#[inline(always)]
fn stereo_sweep(best: &mut [u32], gl: &[i32], gr: &[i32], dtop: usize, shift: u32) {
    let w = best.len();
    for d in (0..=dtop).step_by(2) {
        let tag = (d / 2) as u32;
        for ((b, &g), &q) in best[d..].iter_mut().zip(&gl[d..]).zip(&gr[..w - d]) {
            *b = (*b).min(((q - g).unsigned_abs() << shift) | tag);
        }
    }
}

/// The AVX2 build of [`stereo_sweep`]: the same safe function inlined into a
/// `#[target_feature(enable = "avx2")]` wrapper (integer arithmetic, so the result is the
/// portable build's exactly; tested). As in `metrics`' AVX2 sums, calling it is unsafe only
/// because AVX2 instructions on a CPU without them are undefined behaviour, and it is called
/// only after `is_x86_feature_detected!("avx2")` said the CPU has them.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod wide {
    #[target_feature(enable = "avx2")]
    fn stereo_sweep_avx2(best: &mut [u32], gl: &[i32], gr: &[i32], dtop: usize, shift: u32) {
        super::stereo_sweep(best, gl, gr, dtop, shift);
    }

    /// [`super::stereo_sweep`] in its AVX2 build and true, or false (nothing done) on a CPU
    /// without AVX2.
    pub(super) fn stereo_sweep(
        best: &mut [u32],
        gl: &[i32],
        gr: &[i32],
        dtop: usize,
        shift: u32,
    ) -> bool {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return false;
        }
        // SAFETY: the CPU has AVX2 (checked just above), the only requirement of a
        // `target_feature(enable = "avx2")` function; the function itself is safe Rust.
        unsafe { stereo_sweep_avx2(best, gl, gr, dtop, shift) };
        true
    }
}

/// Early camera–LiDAR fusion: the camera image at half brightness with every above-ground
/// return painted as a bright disc (nearer = brighter, radius shrinking with depth).
pub fn fuse_camera_lidar(
    left: &RgbImage,
    cloud: &PointCloud,
    camera: &Projector,
    ground_z: f64,
) -> RgbImage {
    let mut out = left.clone();
    for p in out.pixels_mut() {
        for c in p.0.iter_mut() {
            *c /= 2;
        }
    }
    let (w, h) = (i64::from(out.width()), i64::from(out.height()));
    let scale = f64::from(camera.width) / 1242.0;
    for p in &cloud.xyz {
        let x = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
        if x[2] < ground_z + 0.3 || x[0] < 1.0 {
            continue;
        }
        let Some((u, v, z)) = camera.project_unclipped(x, CAMERA_NEAR_M) else {
            continue;
        };
        let r = ((60.0 * scale / z).round() as i64).clamp(1, 6);
        let val = (255.0 - 2.5 * z).clamp(80.0, 255.0) as u8;
        for dy in -r..=r {
            for dx in -r..=r {
                let (px, py) = (u as i64 + dx, v as i64 + dy);
                if px >= 0 && py >= 0 && px < w && py < h {
                    out.put_pixel(px as u32, py as u32, image::Rgb([val, val, val]));
                }
            }
        }
    }
    out
}

/// Edge-detector parameters for an image width (the defaults are tuned at 1242 px).
pub fn edge_params(width: u32) -> EdgeParams {
    let s = f64::from(width) / 1242.0;
    EdgeParams {
        min_side: (8.0 * s).max(3.0),
        min_edge_pixels: ((30.0 * s).round() as usize).max(8),
        ..EdgeParams::default()
    }
}

/// Runs one branch on a frame with the edge detector as the image detector.
pub fn run_branch(branch: Branch, inp: &BranchInputs) -> Result<Vec<Detection>, GateError> {
    let mut edge = EdgeDetector::new(edge_params(inp.left.width()));
    run_branch_with(branch, inp, &mut edge)
}

/// Runs one branch on a frame; the camera branches run `image_detector` on their image (the
/// left image, the fused stereo image, the image painted with LiDAR returns).
pub fn run_branch_with(
    branch: Branch,
    inp: &BranchInputs,
    image_detector: &mut dyn Detector,
) -> Result<Vec<Detection>, GateError> {
    let edge = image_detector;
    let tag = |mut v: Vec<Detection>| {
        for d in &mut v {
            d.branch = branch.name().into();
        }
        v
    };
    match branch {
        Branch::Camera => Ok(tag(edge.detect(inp.left)?)),
        Branch::Stereo => {
            let r = inp.right.ok_or(GateError::MissingInput {
                branch,
                input: "right camera",
            })?;
            Ok(tag(edge.detect(&fuse_stereo(
                inp.left,
                r,
                inp.stereo_bf,
            ))?))
        }
        Branch::CameraLidar => {
            let c = inp.cloud.ok_or(GateError::MissingInput {
                branch,
                input: "LiDAR cloud",
            })?;
            Ok(tag(edge.detect(&fuse_camera_lidar(
                inp.left,
                c,
                inp.camera,
                inp.ground_z,
            ))?))
        }
        Branch::Lidar => lidar_branch(inp, branch),
        Branch::Radar => radar_branch(inp),
        Branch::RadarLidar => radar_lidar_branch(inp),
    }
}

/// A gate table: per context, one weight per branch (in [`Branch::ALL`] order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateTable {
    /// Where the weights come from (`knowledge` or `learned`).
    pub kind: String,
    /// Weights per context.
    pub weights: BTreeMap<Context, [f64; 6]>,
    /// Training frames per context (learned tables).
    #[serde(default)]
    pub frames: BTreeMap<Context, usize>,
    /// Per context, the branch set chosen by the training search (learned tables; empty
    /// otherwise): what [`Gate::Set`] runs.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sets: BTreeMap<Context, Vec<Branch>>,
}

impl GateTable {
    /// The knowledge table after the paper's Table 1: cameras weak in rain, fog, snow and at
    /// night; radar strong in weather and weak in urban clutter; LiDAR weak in snow, at night
    /// and in dense scenes; fusions combine the survivors.
    pub fn knowledge() -> Self {
        //            camera lidar radar stereo cam+lidar radar+lidar
        let rows = [
            (Context::Clear, [0.80, 0.85, 0.50, 0.90, 1.00, 0.75]),
            (Context::Rain, [0.20, 0.80, 0.85, 0.30, 0.55, 1.00]),
            (Context::Fog, [0.15, 0.90, 0.85, 0.20, 0.60, 1.00]),
            (Context::Snow, [0.10, 0.30, 0.90, 0.15, 0.25, 0.95]),
            (Context::Night, [0.10, 0.50, 0.85, 0.15, 0.70, 0.95]),
            (Context::Urban, [0.55, 0.50, 0.15, 0.60, 0.95, 0.80]),
        ];
        GateTable {
            kind: "knowledge".into(),
            weights: rows.into_iter().collect(),
            frames: BTreeMap::new(),
            sets: BTreeMap::new(),
        }
    }

    /// Learns the table from per-context branch scores (e.g. each branch's mAP on a training
    /// scene's frames that γ labelled with that context). Contexts without training frames get
    /// the mean over all contexts.
    pub fn learned(scores: &BTreeMap<Context, ([f64; 6], usize)>) -> Self {
        let mut mean = [0.0; 6];
        let n = scores.len().max(1) as f64;
        for (s, _) in scores.values() {
            for k in 0..6 {
                mean[k] += s[k] / n;
            }
        }
        let mut weights = BTreeMap::new();
        let mut frames = BTreeMap::new();
        for c in Context::ALL {
            match scores.get(&c) {
                Some((s, f)) => {
                    weights.insert(c, *s);
                    frames.insert(c, *f);
                }
                None => {
                    weights.insert(c, mean);
                }
            }
        }
        GateTable {
            kind: "learned".into(),
            weights,
            frames,
            sets: BTreeMap::new(),
        }
    }

    /// The top-`k` branches for a context with their weights, best first (ties in branch
    /// order).
    pub fn select(&self, ctx: Context, k: usize) -> Vec<(Branch, f64)> {
        let w = self.weights.get(&ctx).copied().unwrap_or([1.0; 6]);
        let mut v: Vec<(Branch, f64)> = Branch::ALL.iter().map(|b| (*b, w[b.index()])).collect();
        v.sort_by(|a, b| b.1.total_cmp(&a.1));
        v.truncate(k.clamp(1, 6));
        v
    }

    /// The branch set of a context with the table's weights, best weight first (ties in
    /// branch order). A context without a set (a table that was never searched, or a context
    /// the training scene lacked) gets the top 3 by weight.
    pub fn select_set(&self, ctx: Context) -> Vec<(Branch, f64)> {
        let Some(set) = self.sets.get(&ctx).filter(|s| !s.is_empty()) else {
            return self.select(ctx, 3);
        };
        let mut v: Vec<(Branch, f64)> = self.select(ctx, 6);
        v.retain(|(b, _)| set.contains(b));
        v
    }
}

/// What decides the branches of a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Gate {
    /// Always the same branches (the static configurations), equal weights.
    Static(Vec<Branch>),
    /// The top-k of a table for the estimated context.
    Table {
        /// The table.
        table: GateTable,
        /// How many branches.
        k: usize,
    },
    /// The table's branch set for the estimated context ([`GateTable::select_set`]).
    Set {
        /// The table (a learned one with its searched sets).
        table: GateTable,
    },
}

impl Gate {
    /// ρ: the branches (and their late-fusion weights) for an estimated context.
    pub fn select(&self, ctx: Context) -> Vec<(Branch, f64)> {
        match self {
            Gate::Static(b) => b.iter().map(|b| (*b, 1.0)).collect(),
            Gate::Table { table, k } => table.select(ctx, *k),
            Gate::Set { table } => table.select_set(ctx),
        }
    }
}

#[cfg(test)]
mod tests {

    /// The per-row disparity sweep against the pixel-by-pixel search it replaces.
    #[test]
    fn fuse_stereo_equals_the_pixel_search() {
        fn reference(left: &RgbImage, right: &RgbImage, stereo_bf: f64) -> RgbImage {
            let (w, h) = left.dimensions();
            let dmax = (stereo_bf / 4.0).round().max(2.0) as u32;
            let (l, r) = (left.as_raw(), right.as_raw());
            let g = |raw: &[u8], i: usize| {
                i32::from(raw[i]) * 3 + i32::from(raw[i + 1]) * 4 + i32::from(raw[i + 2])
            };
            let mut out = RgbImage::new(w, h);
            let o = &mut *out;
            for y in 0..h {
                for x in 0..w {
                    let i = 3 * (y * w + x) as usize;
                    let gl = g(l, i);
                    let mut best = (i32::MAX, i);
                    let mut d = 0;
                    while d <= dmax.min(x) {
                        let j = 3 * (y * w + x - d) as usize;
                        let diff = (g(r, j) - gl).abs();
                        if diff < best.0 {
                            best = (diff, j);
                        }
                        d += 2;
                    }
                    let j = best.1;
                    for k in 0..3 {
                        o[i + k] = ((u16::from(l[i + k]) + u16::from(r[j + k])) / 2) as u8;
                    }
                }
            }
            out
        }
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut px = |coarse: bool| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let v = (s >> 32) as u8;
            // coarse levels make ties between disparities common
            if coarse {
                v & 0xc0
            } else {
                v
            }
        };
        for (w, h, bf, coarse) in [
            (37, 5, 40.0, false),
            (37, 5, 40.0, true),
            (9, 3, 100.0, true),
            (64, 4, 8.0, false),
            (1, 2, 30.0, false),
        ] {
            let left = RgbImage::from_fn(w, h, |_, _| {
                image::Rgb([px(coarse), px(coarse), px(coarse)])
            });
            let right = RgbImage::from_fn(w, h, |_, _| {
                image::Rgb([px(coarse), px(coarse), px(coarse)])
            });
            assert_eq!(
                fuse_stereo(&left, &right, bf),
                reference(&left, &right, bf),
                "{w}x{h} bf {bf}"
            );
            // the portable sweep, whatever build `fuse_stereo` chose on this CPU
            let g = |img: &RgbImage, y: u32| -> Vec<i32> {
                let row = 3 * (w * y) as usize..3 * (w * (y + 1)) as usize;
                let mut out = vec![0; w as usize];
                stereo_grey(&img.as_raw()[row], &mut out);
                out
            };
            let (dtop, shift) = stereo_search(bf, w as usize);
            for y in 0..h {
                let (gl, gr) = (g(&left, y), g(&right, y));
                let mut portable = vec![u32::MAX; w as usize];
                stereo_sweep(&mut portable, &gl, &gr, dtop, shift);
                #[cfg(target_arch = "x86_64")]
                {
                    let mut wide = vec![u32::MAX; w as usize];
                    if wide::stereo_sweep(&mut wide, &gl, &gr, dtop, shift) {
                        assert_eq!(wide, portable, "{w}x{h} bf {bf} row {y}");
                    }
                }
                let mask = (1u32 << shift) - 1;
                for (x, &key) in portable.iter().enumerate() {
                    let d = 2 * (key & mask) as usize;
                    assert!(d <= x && d <= dtop, "{w}x{h} bf {bf} row {y} x {x}");
                }
            }
        }
    }

    use super::*;

    #[test]
    fn knowledge_gate_follows_table_1() {
        let g = GateTable::knowledge();
        let rain = g.select(Context::Rain, 2);
        assert_eq!(rain[0].0, Branch::RadarLidar);
        assert!(!rain.iter().any(|(b, _)| *b == Branch::Camera));
        let snow = g.select(Context::Snow, 1);
        assert_eq!(snow[0].0, Branch::RadarLidar);
        let urban = g.select(Context::Urban, 3);
        assert!(!urban.iter().any(|(b, _)| *b == Branch::Radar));
        assert_eq!(g.select(Context::Clear, 9).len(), 6);
    }

    #[test]
    fn learned_table_falls_back_to_mean() {
        let mut s = BTreeMap::new();
        s.insert(Context::Clear, ([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 4));
        s.insert(Context::Rain, ([0.0, 1.0, 0.0, 0.0, 0.0, 0.0], 4));
        let t = GateTable::learned(&s);
        assert_eq!(t.select(Context::Clear, 1)[0].0, Branch::Camera);
        assert_eq!(t.select(Context::Rain, 1)[0].0, Branch::Lidar);
        assert_eq!(t.weights[&Context::Fog], [0.5, 0.5, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn set_gate_runs_the_searched_set_in_weight_order() {
        let mut s = BTreeMap::new();
        s.insert(Context::Clear, ([0.1, 0.9, 0.0, 0.0, 0.5, 0.7], 4));
        let mut t = GateTable::learned(&s);
        t.sets.insert(
            Context::Clear,
            vec![
                Branch::Camera,
                Branch::CameraLidar,
                Branch::Lidar,
                Branch::Radar,
            ],
        );
        let g = Gate::Set { table: t.clone() };
        let names: Vec<Branch> = g.select(Context::Clear).iter().map(|b| b.0).collect();
        assert_eq!(
            names,
            [
                Branch::Lidar,
                Branch::CameraLidar,
                Branch::Camera,
                Branch::Radar
            ]
        );
        // a context without a set falls back to the top 3 by weight
        assert_eq!(g.select(Context::Rain), t.select(Context::Rain, 3));
        // and the sets survive the table's JSON
        let back: GateTable = serde_json::from_str(&serde_json::to_string(&t).unwrap()).unwrap();
        assert_eq!(back, t);
    }

    #[test]
    fn clusters_split_two_objects_and_drop_ground() {
        let mut c = PointCloud::default();
        for i in 0..20 {
            for j in 0..5 {
                c.xyz.push([10.0 + 0.05 * i as f32, 0.1 * j as f32, -1.0]);
                c.xyz.push([
                    20.0 + 0.05 * i as f32,
                    3.0 + 0.1 * j as f32,
                    -0.5 + 0.1 * i as f32,
                ]);
                c.xyz.push([15.0, 1.0 + 0.2 * j as f32, -1.7]);
            }
        }
        c.intensity = vec![0.5; c.xyz.len()];
        let cl = lidar_clusters(&c, -1.73, 5);
        assert_eq!(cl.len(), 1, "{cl:?}");
        assert!((cl[0].extent[0] - 20.0).abs() < 1e-6);
    }
}
