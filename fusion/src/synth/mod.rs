//! The scene bench: renders labelled multi-sensor scenes (cameras, LiDAR, radar, thermal, GPS,
//! audio, KITTI labels and calibration, a `scene.json` manifest) from built-in trajectories or
//! a JSONL track file, under one of six contexts that degrade each sensor as the paper's
//! Table 1 reports. Deterministic from a seed. The folder layout is `docs/scene-layout.md`;
//! the readers in [`crate::sensors`] read every file it writes.

mod camera;
mod ranging;
mod signals;

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use thiserror::Error;

pub use crate::context::Context;
use crate::scene::{FrameEntry, Manifest};
pub use camera::{render_camera, render_thermal, CameraSide};
pub use ranging::{cast_lidar, render_radar};
pub use signals::{nmea_for_frame, render_audio};

/// Errors of the scene bench.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum SynthError {
    /// A file could not be written or read.
    #[error("cannot access `{path}`: {msg}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        msg: String,
    },
    /// A track file line is malformed.
    #[error("track file `{path}` line {line}: {msg}")]
    Track {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was expected.
        msg: String,
    },
    /// A scene parameter is out of range.
    #[error("scene parameter `{name}`: {msg}")]
    Param {
        /// The parameter.
        name: &'static str,
        /// What was expected.
        msg: String,
    },
}

pub(crate) fn io_err(path: &Path, e: impl fmt::Display) -> SynthError {
    SynthError::Io {
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

/// Object kinds the bench renders, with their KITTI label names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Passenger car.
    Car,
    /// Van.
    Van,
    /// Truck.
    Truck,
    /// Pedestrian.
    Pedestrian,
    /// Cyclist.
    Cyclist,
}

impl Kind {
    /// KITTI `label_2` type name.
    pub fn kitti_name(self) -> &'static str {
        match self {
            Kind::Car => "Car",
            Kind::Van => "Van",
            Kind::Truck => "Truck",
            Kind::Pedestrian => "Pedestrian",
            Kind::Cyclist => "Cyclist",
        }
    }

    /// Size `(length, width, height)` in metres.
    pub fn size_m(self) -> (f64, f64, f64) {
        match self {
            Kind::Car => (4.2, 1.8, 1.5),
            Kind::Van => (5.0, 2.0, 2.1),
            Kind::Truck => (8.0, 2.5, 3.2),
            Kind::Pedestrian => (0.6, 0.6, 1.75),
            Kind::Cyclist => (1.8, 0.6, 1.7),
        }
    }

    /// Whether it is a vehicle with an engine (warm in thermal, strong radar return).
    pub fn is_motor_vehicle(self) -> bool {
        matches!(self, Kind::Car | Kind::Van | Kind::Truck)
    }

    fn parse(s: &str) -> Option<Kind> {
        Some(match s.trim().to_lowercase().as_str() {
            "car" | "passenger" => Kind::Car,
            "van" => Kind::Van,
            "truck" | "bus" | "trailer" => Kind::Truck,
            "pedestrian" | "person" => Kind::Pedestrian,
            "cyclist" | "bicycle" | "bike" => Kind::Cyclist,
            _ => return None,
        })
    }
}

/// One object at one instant, in the sensor (velodyne) frame: x forward, y left, z up; the
/// ground is at z = −[`SENSOR_HEIGHT_M`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// Stable id.
    pub id: u32,
    /// What it is.
    pub kind: Kind,
    /// Centre x (forward), metres.
    pub x_m: f64,
    /// Centre y (left), metres.
    pub y_m: f64,
    /// Heading in the sensor frame, radians (0 = along +x).
    pub yaw_rad: f64,
    /// Speed over ground, m/s.
    pub speed_mps: f64,
    /// Body colour (RGB).
    pub colour: [u8; 3],
}

impl ObjectState {
    /// The eight corners `[x, y, z]` of its 3D box (bottom four first).
    pub fn corners(&self) -> [[f64; 3]; 8] {
        let (l, w, h) = self.kind.size_m();
        let (s, c) = self.yaw_rad.sin_cos();
        let z0 = -SENSOR_HEIGHT_M;
        let mut out = [[0.0; 3]; 8];
        let pts = [(l, w), (l, -w), (-l, -w), (-l, w)];
        for (k, (dl, dw)) in pts.iter().enumerate() {
            let (dx, dy) = (dl / 2.0, dw / 2.0);
            let x = self.x_m + c * dx - s * dy;
            let y = self.y_m + s * dx + c * dy;
            out[k] = [x, y, z0];
            out[k + 4] = [x, y, z0 + h];
        }
        out
    }
}

/// Height of the LiDAR (the sensor frame's origin) above the road, metres (KITTI: 1.73).
pub const SENSOR_HEIGHT_M: f64 = 1.73;
/// Lane width, metres.
pub const LANE_WIDTH_M: f64 = 3.5;
/// Lateral position of lane `L1`'s centre (the rightmost lane), metres (y left).
pub const FIRST_LANE_Y_M: f64 = -5.25;
/// Number of lanes (L1 rightmost … L4 leftmost).
pub const LANES: usize = 4;
/// Frame period, seconds (10 Hz as KITTI).
pub const FRAME_DT_S: f64 = 0.1;
/// Audio sample rate, Hz.
pub const AUDIO_RATE_HZ: u32 = 16_000;
/// Radar range resolution, metres per cell (RADIATE Navtech: 0.175).
pub const RADAR_RES_M: f64 = 0.175;

/// What to render.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSpec {
    /// Context per frame segment: the frames are split evenly over the list, in order.
    pub contexts: Vec<Context>,
    /// Number of frames.
    pub frames: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// Image scale against KITTI's 1242×375 (1.0 = full); LiDAR azimuth steps scale with it.
    pub scale: f64,
    /// Add a siren to the audio from this frame on.
    pub siren_from_frame: Option<usize>,
    /// Track file (JSONL) instead of the built-in traffic.
    pub tracks: Option<PathBuf>,
}

impl Default for SceneSpec {
    fn default() -> Self {
        Self {
            contexts: vec![Context::Clear],
            frames: 10,
            seed: 1,
            scale: 1.0,
            siren_from_frame: None,
            tracks: None,
        }
    }
}

/// Sites (lat, lon, heading): the highway site and the urban site, inside the areas of
/// [`crate::context::RoadMap::builtin`].
pub const HIGHWAY_SITE: [f64; 3] = [
    crate::context::BUILTIN_HIGHWAY[0],
    crate::context::BUILTIN_HIGHWAY[1],
    30.0,
];
/// The urban site.
pub const URBAN_SITE: [f64; 3] = [
    crate::context::BUILTIN_URBAN[0],
    crate::context::BUILTIN_URBAN[1],
    75.0,
];

/// Deterministic random numbers (SplitMix64), so scenes do not depend on a crate's stream.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [a, b).
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.f64()
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.f64().max(1e-12);
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
    /// Uniform index below `n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }
}

/// A track: an object's states over time.
#[derive(Debug, Clone)]
struct Track {
    id: u32,
    kind: Kind,
    colour: [u8; 3],
    /// (t_s, x, y) samples sorted by time.
    samples: Vec<(f64, f64, f64)>,
}

impl Track {
    fn state(&self, t: f64) -> Option<ObjectState> {
        let s = &self.samples;
        let first = s.first()?;
        let last = s.last()?;
        if t < first.0 - 1e-9 || t > last.0 + 1e-9 {
            return None;
        }
        let k = s
            .iter()
            .position(|p| p.0 >= t - 1e-9)
            .unwrap_or(s.len() - 1);
        let (a, b) = if k == 0 {
            (s[0], s.get(1).copied().unwrap_or(s[0]))
        } else {
            (s[k - 1], s[k])
        };
        let dt = b.0 - a.0;
        let f = if dt > 0.0 {
            ((t - a.0) / dt).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (x, y) = (a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2));
        let (vx, vy) = if dt > 0.0 {
            ((b.1 - a.1) / dt, (b.2 - a.2) / dt)
        } else {
            (0.0, 0.0)
        };
        let speed = vx.hypot(vy);
        let yaw = if speed > 0.05 { vy.atan2(vx) } else { 0.0 };
        Some(ObjectState {
            id: self.id,
            kind: self.kind,
            x_m: x,
            y_m: y,
            yaw_rad: yaw,
            speed_mps: speed,
            colour: self.colour,
        })
    }
}

const PALETTE: [[u8; 3]; 8] = [
    [200, 40, 40],
    [40, 70, 190],
    [230, 230, 235],
    [30, 30, 35],
    [60, 150, 70],
    [220, 180, 40],
    [140, 140, 150],
    [150, 60, 160],
];

fn lane_y(lane: usize) -> f64 {
    FIRST_LANE_Y_M + lane as f64 * LANE_WIDTH_M
}

/// Built-in traffic for a context segment: vehicles in the four lanes (the two right lanes
/// drive away, the two left lanes come towards the sensor), a lane change, pedestrians and a
/// cyclist on the kerb. Urban segments are denser.
fn builtin_tracks(rng: &mut Rng, ctx: Context, t0: f64, t1: f64, first_id: u32) -> Vec<Track> {
    let n_veh = if ctx == Context::Urban { 11 } else { 6 };
    let n_ped = if ctx == Context::Urban { 5 } else { 2 };
    let mut out = Vec::new();
    let mut id = first_id;
    let span = (t1 - t0).max(FRAME_DT_S);
    for i in 0..n_veh {
        let lane = i % LANES;
        let away = lane < 2;
        let kind = match rng.below(10) {
            0 => Kind::Truck,
            1 | 2 => Kind::Van,
            _ => Kind::Car,
        };
        let speed = if ctx == Context::Urban {
            rng.range(3.0, 8.0)
        } else {
            rng.range(6.0, 14.0)
        };
        let x0 = if away {
            rng.range(9.0, 40.0)
        } else {
            rng.range(16.0, 55.0)
        };
        let dir = if away { 1.0 } else { -1.0 };
        let y0 = lane_y(lane) + rng.range(-0.3, 0.3);
        let lane_change = i == 1;
        let mut samples = Vec::new();
        let steps = 8usize;
        for s in 0..=steps {
            let t = t0 + span * s as f64 / steps as f64;
            let x = x0 + dir * speed * (t - t0);
            let y = if lane_change {
                y0 + LANE_WIDTH_M * ((t - t0) / span).clamp(0.0, 1.0)
            } else {
                y0
            };
            samples.push((t, x, y));
        }
        out.push(Track {
            id,
            kind,
            colour: PALETTE[rng.below(PALETTE.len())],
            samples,
        });
        id += 1;
    }
    for i in 0..n_ped {
        let cyclist = i == 0;
        let side = if i % 2 == 0 { 1.0 } else { -1.0 };
        let y0 = side * (2.0 * LANE_WIDTH_M + rng.range(1.2, 2.5));
        let x0 = rng.range(7.0, 28.0);
        let speed = if cyclist {
            rng.range(3.0, 5.0)
        } else {
            rng.range(0.8, 1.6)
        };
        let dir = if rng.f64() < 0.5 { 1.0 } else { -1.0 };
        let samples = (0..=4)
            .map(|s| {
                let t = t0 + span * s as f64 / 4.0;
                (t, (x0 + dir * speed * (t - t0)).max(5.0), y0)
            })
            .collect();
        out.push(Track {
            id,
            kind: if cyclist {
                Kind::Cyclist
            } else {
                Kind::Pedestrian
            },
            colour: PALETTE[rng.below(PALETTE.len())],
            samples,
        });
        id += 1;
    }
    out
}

#[derive(Deserialize)]
struct TrackLine {
    t_s: f64,
    id: String,
    class: String,
    x_m: f64,
    y_m: f64,
}

/// Reads a JSONL track file: one line per sample, `{"t_s", "id", "class", "x_m", "y_m"}` in the
/// sensor frame (metres, x forward, y left); e.g. SUMO FCD converted to the sensor frame.
fn read_tracks(path: &Path) -> Result<Vec<Track>, SynthError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    let mut by_id: Vec<(String, Track)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let tl: TrackLine = serde_json::from_str(line).map_err(|e| SynthError::Track {
            path: path.to_path_buf(),
            line: i + 1,
            msg: format!("expected {{\"t_s\", \"id\", \"class\", \"x_m\", \"y_m\"}}: {e}"),
        })?;
        if !(tl.t_s.is_finite() && tl.x_m.is_finite() && tl.y_m.is_finite()) {
            return Err(SynthError::Track {
                path: path.to_path_buf(),
                line: i + 1,
                msg: "expected finite numbers".into(),
            });
        }
        let kind = Kind::parse(&tl.class).ok_or_else(|| SynthError::Track {
            path: path.to_path_buf(),
            line: i + 1,
            msg: format!(
                "unknown class `{}`; expected car, van, truck, pedestrian or cyclist",
                tl.class
            ),
        })?;
        let n = by_id.len() as u32;
        match by_id.iter_mut().find(|(k, _)| *k == tl.id) {
            Some((_, t)) => t.samples.push((tl.t_s, tl.x_m, tl.y_m)),
            None => by_id.push((
                tl.id.clone(),
                Track {
                    id: n + 1,
                    kind,
                    colour: PALETTE[n as usize % PALETTE.len()],
                    samples: vec![(tl.t_s, tl.x_m, tl.y_m)],
                },
            )),
        }
    }
    let mut out: Vec<Track> = by_id.into_iter().map(|(_, t)| t).collect();
    for t in &mut out {
        t.samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(out)
}

/// Image size for a scale.
pub fn image_size(scale: f64) -> (u32, u32) {
    (
        ((1242.0 * scale).round() as u32).max(16),
        ((375.0 * scale).round() as u32).max(8),
    )
}

/// KITTI-like calibration text for an image scale: P0–P3 (stereo baseline 0.54 m), R0_rect,
/// Tr_velo_to_cam (velodyne x forward, y left, z up → camera x right, y down, z forward).
pub fn calib_text(scale: f64) -> String {
    let f = 721.5377 * scale;
    let (cx, cy) = (609.5593 * scale, 172.854 * scale);
    let p = |tx: f64| format!("{f:e} 0 {cx:e} {tx:e} 0 {f:e} {cy:e} 0 0 0 1 0");
    format!(
        "P0: {}\nP1: {}\nP2: {}\nP3: {}\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\nTr_imu_to_velo: 1 0 0 -0.81 0 1 0 0.32 0 0 1 -0.8\n",
        p(0.0),
        p(-f * 0.54),
        p(0.0),
        p(-f * 0.54)
    )
}

/// The projection used by the renderers (same numbers as [`calib_text`]).
#[derive(Debug, Clone, Copy)]
pub struct Pinhole {
    /// Focal length, pixels.
    pub f: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Camera x offset from the left camera, metres (0 left, 0.54 right).
    pub baseline_m: f64,
}

impl Pinhole {
    /// The left or right camera at a scale.
    pub fn kitti(scale: f64, right: bool) -> Self {
        let (w, h) = image_size(scale);
        Pinhole {
            f: 721.5377 * scale,
            cx: 609.5593 * scale,
            cy: 172.854 * scale,
            width: w,
            height: h,
            baseline_m: if right { 0.54 } else { 0.0 },
        }
    }

    /// Velodyne point → camera coordinates (x right, y down, z forward) of this camera.
    pub fn to_cam(&self, p: [f64; 3]) -> [f64; 3] {
        [-p[1] - self.baseline_m, -p[2] - 0.08, p[0] - 0.27]
    }

    /// Velodyne point → pixel and depth, `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64, f64)> {
        let c = self.to_cam(p);
        if c[2] < 0.1 {
            return None;
        }
        Some((
            self.f * c[0] / c[2] + self.cx,
            self.f * c[1] / c[2] + self.cy,
            c[2],
        ))
    }

    /// Height of the camera above the road, metres.
    pub fn height_m(&self) -> f64 {
        SENSOR_HEIGHT_M - 0.08
    }
}

/// An object's 2D box in a camera, clipped to the image, with its depth and truncation.
pub fn project_box(cam: &Pinhole, o: &ObjectState) -> Option<([f64; 4], f64, f64)> {
    let mut b = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
    let mut depth = f64::MAX;
    for c in o.corners() {
        let (u, v, z) = cam.project(c)?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
        depth = depth.min(z);
    }
    let (w, h) = (f64::from(cam.width), f64::from(cam.height));
    let full = (b[2] - b[0]) * (b[3] - b[1]);
    let c = [
        b[0].max(0.0),
        b[1].max(0.0),
        b[2].min(w - 1.0),
        b[3].min(h - 1.0),
    ];
    if c[2] <= c[0] || c[3] <= c[1] {
        return None;
    }
    let vis = (c[2] - c[0]) * (c[3] - c[1]);
    let trunc = if full > 0.0 {
        (1.0 - vis / full).clamp(0.0, 1.0)
    } else {
        0.0
    };
    Some((c, depth, trunc))
}

/// The objects present at time `t_s`.
fn objects_at(tracks: &[Track], t: f64) -> Vec<ObjectState> {
    tracks.iter().filter_map(|tr| tr.state(t)).collect()
}

/// Buildings along the road in urban frames: boxes `(x0, x1, y0, y1, height)`.
pub fn buildings(ctx: Context) -> Vec<[f64; 5]> {
    if ctx != Context::Urban {
        return Vec::new();
    }
    let mut out = Vec::new();
    let mut x = 4.0;
    let mut k = 0;
    while x < 80.0 {
        let len = 9.0 + f64::from(k % 3) * 3.0;
        let h = 8.0 + f64::from(k % 4) * 3.0;
        out.push([x, x + len, 13.0, 20.0, h]);
        out.push([x + 2.0, x + len + 2.0, -20.0, -13.0, h + 2.0]);
        x += len + 2.5;
        k += 1;
    }
    out
}

/// Everything the renderers need for one frame.
#[derive(Debug, Clone)]
pub struct FrameWorld {
    /// Frame index.
    pub index: usize,
    /// Time since the scene start, seconds.
    pub t_s: f64,
    /// Context.
    pub context: Context,
    /// Objects.
    pub objects: Vec<ObjectState>,
    /// Buildings (urban).
    pub buildings: Vec<[f64; 5]>,
    /// Seed for this frame's noise.
    pub seed: u64,
}

fn kitti_label_line(cam: &Pinhole, o: &ObjectState, occluded: i32) -> Option<String> {
    let (b, _, trunc) = project_box(cam, o)?;
    let (l, w, h) = o.kind.size_m();
    let bottom = cam.to_cam([o.x_m, o.y_m, -SENSOR_HEIGHT_M]);
    let ry = -o.yaw_rad - std::f64::consts::FRAC_PI_2;
    let ry = (ry + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    let alpha = ry - bottom[0].atan2(bottom[2]);
    let alpha =
        (alpha + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    Some(format!(
        "{} {:.2} {} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2}",
        o.kind.kitti_name(),
        trunc,
        occluded,
        alpha,
        b[0],
        b[1],
        b[2],
        b[3],
        h,
        w,
        l,
        bottom[0],
        bottom[1],
        bottom[2],
        ry
    ))
}

/// Occlusion level 0–2 of each object from the nearer objects' boxes (fraction covered:
/// < 0.1 → 0, < 0.5 → 1, else 2).
fn occlusion_levels(cam: &Pinhole, objs: &[ObjectState]) -> Vec<i32> {
    let boxes: Vec<Option<([f64; 4], f64, f64)>> =
        objs.iter().map(|o| project_box(cam, o)).collect();
    boxes
        .iter()
        .map(|b| {
            let Some((b, d, _)) = b else { return 2 };
            let area = (b[2] - b[0]) * (b[3] - b[1]);
            let mut covered: f64 = 0.0;
            for (c, dc, _) in boxes.iter().flatten() {
                if *dc < *d - 0.5 {
                    let iw = (b[2].min(c[2]) - b[0].max(c[0])).max(0.0);
                    let ih = (b[3].min(c[3]) - b[1].max(c[1])).max(0.0);
                    covered = covered.max(iw * ih / area.max(1e-9));
                }
            }
            if covered < 0.1 {
                0
            } else if covered < 0.5 {
                1
            } else {
                2
            }
        })
        .collect()
}

/// Contexts per frame: the list split evenly over the frames, in order.
pub fn context_of_frame(spec: &SceneSpec, i: usize) -> Context {
    let n = spec.contexts.len().max(1);
    let per = spec.frames.div_ceil(n).max(1);
    spec.contexts
        .get((i / per).min(n - 1))
        .copied()
        .unwrap_or(Context::Clear)
}

/// Renders the scene into `dir` (created), returning its manifest.
pub fn write_scene(spec: &SceneSpec, dir: &Path) -> Result<Manifest, SynthError> {
    if spec.frames == 0 || spec.frames > 100_000 {
        return Err(SynthError::Param {
            name: "frames",
            msg: format!("{} frames; expected 1 to 100000", spec.frames),
        });
    }
    if !(spec.scale.is_finite() && (0.05..=2.0).contains(&spec.scale)) {
        return Err(SynthError::Param {
            name: "scale",
            msg: format!("`{}`; expected 0.05 to 2", spec.scale),
        });
    }
    if spec.contexts.is_empty() {
        return Err(SynthError::Param {
            name: "context",
            msg: "no context given".into(),
        });
    }
    for sub in [
        "image_2", "image_3", "velodyne", "radar", "thermal", "audio", "label_2", "calib",
    ] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| io_err(&p, e))?;
    }
    let mut rng = Rng::new(spec.seed);
    // tracks: per context segment (built-in) or from the file for the whole scene
    let per = spec.frames.div_ceil(spec.contexts.len()).max(1);
    let mut segments: Vec<(usize, usize, Vec<Track>)> = Vec::new();
    if let Some(p) = &spec.tracks {
        segments.push((0, spec.frames, read_tracks(p)?));
    } else {
        let mut first_id = 1;
        let mut start = 0;
        while start < spec.frames {
            let end = (start + per).min(spec.frames);
            let ctx = context_of_frame(spec, start);
            let tr = builtin_tracks(
                &mut rng,
                ctx,
                start as f64 * FRAME_DT_S,
                (end.max(start + 1) - 1) as f64 * FRAME_DT_S,
                first_id,
            );
            first_id += tr.len() as u32;
            segments.push((start, end, tr));
            start = end;
        }
    }
    let left = Pinhole::kitti(spec.scale, false);
    let right = Pinhole::kitti(spec.scale, true);
    let calib = calib_text(spec.scale);
    let beams = 64usize;
    let az_steps = ((1600.0 * spec.scale).round() as usize).max(64);
    let radar_size = [400usize, 576usize];
    let thermal = ((left.width / 4).max(8), (left.height / 4).max(4));
    let start_site = if spec.contexts.first() == Some(&Context::Urban) {
        URBAN_SITE
    } else {
        HIGHWAY_SITE
    };
    let mut nmea = String::new();
    let mut frames = Vec::with_capacity(spec.frames);
    for i in 0..spec.frames {
        let ctx = context_of_frame(spec, i);
        let t = i as f64 * FRAME_DT_S;
        let tracks = segments
            .iter()
            .find(|(s, e, _)| i >= *s && i < *e)
            .map(|s| &s.2[..])
            .unwrap_or(&[]);
        let world = FrameWorld {
            index: i,
            t_s: t,
            context: ctx,
            objects: objects_at(tracks, t),
            buildings: buildings(ctx),
            seed: spec.seed.wrapping_mul(1_000_003).wrapping_add(i as u64),
        };
        let stem = format!("{i:06}");
        let save = |img: image::DynamicImage, sub: &str| -> Result<(), SynthError> {
            let p = dir.join(sub).join(format!("{stem}.png"));
            img.save(&p).map_err(|e| io_err(&p, e))
        };
        save(
            render_camera(&world, &left, CameraSide::Left).into(),
            "image_2",
        )?;
        save(
            render_camera(&world, &right, CameraSide::Right).into(),
            "image_3",
        )?;
        save(
            render_thermal(&world, &left, thermal.0, thermal.1).into(),
            "thermal",
        )?;
        save(
            render_radar(&world, radar_size[0], radar_size[1]).into(),
            "radar",
        )?;
        let cloud = cast_lidar(&world, beams, az_steps);
        let p = dir.join("velodyne").join(format!("{stem}.bin"));
        std::fs::write(&p, crate::sensors::lidar::to_kitti_bin(&cloud))
            .map_err(|e| io_err(&p, e))?;
        let siren = spec.siren_from_frame.is_some_and(|s| i >= s);
        let p = dir.join("audio").join(format!("{stem}.wav"));
        render_audio(&world, siren, &p)?;
        let site = if ctx == Context::Urban {
            URBAN_SITE
        } else {
            HIGHWAY_SITE
        };
        nmea.push_str(&nmea_for_frame(&world, site, &mut rng));
        // labels: objects whose box lies in the left image
        let occ = occlusion_levels(&left, &world.objects);
        let mut lines = Vec::new();
        for (o, oc) in world.objects.iter().zip(&occ) {
            if let Some(l) = kitti_label_line(&left, o, *oc) {
                lines.push(l);
            }
        }
        let p = dir.join("label_2").join(format!("{stem}.txt"));
        let mut text = lines.join("\n");
        if !text.is_empty() {
            text.push('\n');
        }
        std::fs::write(&p, text).map_err(|e| io_err(&p, e))?;
        let p = dir.join("calib").join(format!("{stem}.txt"));
        std::fs::write(&p, &calib).map_err(|e| io_err(&p, e))?;
        frames.push(FrameEntry {
            index: i,
            t_s: t,
            context: ctx,
            objects: lines.len(),
            site: (site != start_site).then_some(site),
        });
    }
    let p = dir.join("gps.nmea");
    std::fs::write(&p, nmea).map_err(|e| io_err(&p, e))?;
    let m = Manifest {
        version: 1,
        seed: spec.seed,
        start: SCENE_START.to_string(),
        image_size: [left.width, left.height],
        thermal_size: [thermal.0, thermal.1],
        lidar_rays: [beams, az_steps],
        radar_size,
        radar_res_m: RADAR_RES_M,
        audio_rate_hz: AUDIO_RATE_HZ,
        site: start_site,
        frame_dt_s: FRAME_DT_S,
        sensor_height_m: SENSOR_HEIGHT_M,
        frames,
    };
    let p = dir.join("site.geojson");
    std::fs::write(&p, site_geojson(start_site)).map_err(|e| io_err(&p, e))?;
    let p = dir.join("scene.json");
    let text = serde_json::to_string_pretty(&m).map_err(|e| io_err(&p, e))?;
    std::fs::write(&p, text).map_err(|e| io_err(&p, e))?;
    Ok(m)
}

/// The scene's lanes as a roadctx site file (GeoJSON): lanes `L1`..`L4`, centre lines from
/// 50 m behind to 200 m ahead of the sensor at `site` (lat, lon, heading), each
/// [`LANE_WIDTH_M`] wide. The tracker assigns these lanes (the ids records carry) and the
/// rules read lane widths and boundaries from it.
pub fn site_geojson(site: [f64; 3]) -> String {
    let g = crate::decision::Gps {
        lat: site[0],
        lon: site[1],
        heading_deg: site[2],
    };
    let features: Vec<serde_json::Value> = (0..LANES)
        .map(|k| {
            let y = FIRST_LANE_Y_M + k as f64 * LANE_WIDTH_M;
            let a = crate::decision::to_lat_lon(&g, -50.0, y);
            let b = crate::decision::to_lat_lon(&g, 200.0, y);
            serde_json::json!({
                "type": "Feature",
                "properties": { "id": format!("L{}", k + 1), "width_m": LANE_WIDTH_M },
                "geometry": { "type": "LineString", "coordinates": [[a[1], a[0]], [b[1], b[0]]] }
            })
        })
        .collect();
    serde_json::json!({ "type": "FeatureCollection", "features": features }).to_string()
}

/// Scene start time (event time of frame 0).
pub const SCENE_START: &str = "2026-01-15T08:00:00Z";

/// The eight corners of a building box `(x0, x1, y0, y1, height)`.
pub fn buildings_boxes(b: &[f64; 5]) -> [[f64; 3]; 8] {
    let z0 = -SENSOR_HEIGHT_M;
    let z1 = z0 + b[4];
    [
        [b[0], b[2], z0],
        [b[1], b[2], z0],
        [b[1], b[3], z0],
        [b[0], b[3], z0],
        [b[0], b[2], z1],
        [b[1], b[2], z1],
        [b[1], b[3], z1],
        [b[0], b[3], z1],
    ]
}
