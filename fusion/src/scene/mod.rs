//! A scene folder (`docs/scene-layout.md`) as the frame path reads it, whoever recorded it:
//! the `scene.json` manifest (frames, clock, sensor site and height), the calibration (the
//! left camera's projection, stereo baseline), the GPS log on the scene's clock, and the
//! road's lanes in the sensor frame ([`lanes`]). The scene bench ([`crate::synth`]) writes
//! these files; nothing here knows the bench.

pub mod lanes;

pub use lanes::{Lane, Lanes};

use crate::align::{self, GpsPoint, Timed};
use crate::boxes::BoxXyxy;
use crate::context::Context;
use crate::eval::{GroundTruth, GtBox};
use crate::geometry::Projector;
use crate::sensors::{self, SensorError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors reading a scene folder.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// A file could not be read.
    #[error("cannot access `{path}`: {msg}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        msg: String,
    },
    /// The manifest is malformed.
    #[error("`{path}` line {line}: {msg}")]
    Manifest {
        /// The file.
        path: PathBuf,
        /// 1-based line number (0: the whole file).
        line: usize,
        /// What was expected.
        msg: String,
    },
    /// A sensor file is missing or malformed.
    #[error(transparent)]
    Sensor(#[from] SensorError),
}

/// Fixes at most this far apart bracket a frame's tick for interpolation, seconds.
pub const GPS_MAX_GAP_S: f64 = 2.0;
/// Without bracketing fixes, the nearest fix at most this far from the tick, seconds.
pub const GPS_TOLERANCE_S: f64 = 0.5;

/// [`Scene::forget_fixes_before`] drops stale fixes this many at a time (about 100 s of a
/// 10 Hz receiver).
const FORGET_BATCH: usize = 1024;

/// One frame's entry in `scene.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// Frame index (file stem `NNNNNN`).
    pub index: usize,
    /// Time since the scene start, seconds.
    pub t_s: f64,
    /// Context the frame was rendered under (ground truth for γ).
    pub context: Context,
    /// Number of labelled objects.
    pub objects: usize,
    /// Sensor position (lat, lon, heading) when the frame was recorded somewhere other than
    /// [`Manifest::site`] (a scene cut to another site); absent: there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site: Option<[f64; 3]>,
}

/// The `scene.json` manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Layout version (`docs/scene-layout.md`).
    pub version: u32,
    /// Seed the scene was made from.
    pub seed: u64,
    /// Scene start, RFC 3339 UTC.
    pub start: String,
    /// Image width and height, pixels.
    pub image_size: [u32; 2],
    /// Thermal frame width and height, pixels.
    pub thermal_size: [u32; 2],
    /// LiDAR beams and azimuth steps.
    pub lidar_rays: [usize; 2],
    /// Radar azimuth rows and range cells.
    pub radar_size: [usize; 2],
    /// Radar range resolution, metres per cell.
    pub radar_res_m: f64,
    /// Audio sample rate, Hz; each frame's WAV holds one frame period.
    pub audio_rate_hz: u32,
    /// Sensor position: latitude, longitude (degrees) and heading of the sensor's +x axis
    /// (degrees clockwise from north).
    pub site: [f64; 3],
    /// Frame period, seconds.
    pub frame_dt_s: f64,
    /// Height of the LiDAR (the sensor frame's origin) above the road, metres; KITTI's
    /// [`KITTI_SENSOR_HEIGHT_M`] when the manifest does not say.
    #[serde(default = "kitti_sensor_height")]
    pub sensor_height_m: f64,
    /// The frames.
    pub frames: Vec<FrameEntry>,
}

impl Manifest {
    /// Reads `DIR/scene.json`.
    pub fn read(dir: &Path) -> Result<Manifest, SceneError> {
        let p = dir.join("scene.json");
        let text = std::fs::read_to_string(&p).map_err(|e| SceneError::Io {
            path: p.clone(),
            msg: e.to_string(),
        })?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| SceneError::Manifest {
            path: p.clone(),
            line: e.line(),
            msg: format!("not a scene manifest: {e}"),
        })?;
        if !(m.sensor_height_m.is_finite() && m.sensor_height_m > 0.0) {
            return Err(SceneError::Manifest {
                path: p,
                line: 0,
                msg: format!(
                    "`sensor_height_m` is `{}`; expected a height above the road in metres",
                    m.sensor_height_m
                ),
            });
        }
        Ok(m)
    }

    /// The sensor's position (lat, lon, heading) at frame `i`.
    pub fn site_of(&self, i: usize) -> [f64; 3] {
        self.frames.get(i).and_then(|f| f.site).unwrap_or(self.site)
    }
}

/// Height of KITTI's LiDAR above the road, metres: the default of
/// [`Manifest::sensor_height_m`].
pub const KITTI_SENSOR_HEIGHT_M: f64 = 1.73;

fn kitti_sensor_height() -> f64 {
    KITTI_SENSOR_HEIGHT_M
}

/// An opened scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// Left camera model (from `calib/000000.txt`): the one LiDAR → camera projection.
    pub camera: Projector,
    /// The left camera's centre in the sensor (velodyne) frame, metres (from
    /// `Tr_velo_to_cam`).
    pub camera_origin_m: [f64; 3],
    /// The road's lanes in the sensor frame; none unless the caller gives the scene's site
    /// ([`Lanes::from_wgs84`]): then no object is given a lane.
    pub lanes: Lanes,
    /// P2 focal length, principal point (pixels).
    pub intrinsics: [f64; 3],
    /// Stereo baseline × focal length (pixel·m).
    pub stereo_bf: f64,
    /// GPS fixes on the scene's clock (seconds since the start), sorted by time.
    pub fixes: Vec<Timed<GpsPoint>>,
    /// `gps.nmea` read so far: bytes parsed (to the last complete line), and where the next
    /// read starts (a few lines back, so an epoch split across two reads merges whole).
    gps_read: (u64, u64),
}

impl Scene {
    /// Opens a scene folder: manifest, calibration, GPS log.
    pub fn open(dir: &Path) -> Result<Scene, SceneError> {
        let manifest = Manifest::read(dir)?;
        let calib = sensors::kitti::read_calib(&dir.join("calib").join("000000.txt"))?;
        let [w, h] = manifest.image_size;
        let camera = Projector::from_kitti(&calib, w, h);
        // the camera centre −Rᵀt of Tr_velo_to_cam = [R | t]
        let tr = &calib.tr_velo_to_cam;
        let camera_origin_m = [0, 1, 2].map(|k| {
            -(tr[(0, k)] * tr[(0, 3)] + tr[(1, k)] * tr[(1, 3)] + tr[(2, k)] * tr[(2, 3)])
        });
        let p2 = calib.p2();
        let f = p2[(0, 0)];
        let bf = calib.p[3].map_or(0.54 * f, |p3| (p2[(0, 3)] - p3[(0, 3)]).abs());
        let mut scene = Scene {
            dir: dir.to_path_buf(),
            manifest,
            camera,
            camera_origin_m,
            lanes: Lanes::default(),
            intrinsics: [f, p2[(0, 2)], p2[(1, 2)]],
            stereo_bf: bf,
            fixes: Vec::new(),
            gps_read: (0, 0),
        };
        scene.read_gps(true)?;
        Ok(scene)
    }

    /// Drops the fixes no frame at or after `t_s` can use (those before the last fix
    /// before it, which still brackets `t_s`), so a live unit's log, read for days, does
    /// not grow in memory. Cheap to call every frame: it moves fixes only once a batch of
    /// them is stale.
    pub fn forget_fixes_before(&mut self, t_s: f64) {
        let cut = self
            .fixes
            .partition_point(|f| f.t_s < t_s)
            .saturating_sub(1);
        if cut >= FORGET_BATCH {
            self.fixes.drain(..cut);
        }
    }

    /// Reads what `gps.nmea` gained since the last read (a live unit appends to it) into
    /// [`Scene::fixes`], up to its last complete line; true when there was something new.
    pub fn refresh_gps(&mut self) -> Result<bool, SceneError> {
        self.read_gps(false)
    }

    /// [`Scene::refresh_gps`]; `whole`: the file is complete, its last line too even without
    /// a line end.
    fn read_gps(&mut self, whole: bool) -> Result<bool, SceneError> {
        use std::io::{Read, Seek, SeekFrom};
        let gps = self.dir.join("gps.nmea");
        let io = |source| SensorError::Io {
            path: gps.clone(),
            source,
        };
        let len = match std::fs::metadata(&gps) {
            Ok(m) => m.len(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
            Err(e) => return Err(io(e).into()),
        };
        let (done, from) = self.gps_read;
        if len <= done {
            return Ok(false);
        }
        let mut file = std::fs::File::open(&gps).map_err(io)?;
        file.seek(SeekFrom::Start(from)).map_err(io)?;
        let mut buf = Vec::new();
        file.take(len - from).read_to_end(&mut buf).map_err(io)?;
        let end = match buf.iter().rposition(|&b| b == b'\n') {
            _ if whole => buf.len(),
            Some(p) => p + 1,
            None => return Ok(false),
        };
        let chunk = &buf[..end];
        let start = chrono::DateTime::parse_from_rfc3339(&self.manifest.start)
            .map(|d| d.naive_utc())
            .ok();
        let mut new = Vec::new();
        for fx in sensors::nmea::parse_nmea(chunk).fixes() {
            if let (Some(dt), Some(s), Some(la), Some(lo)) =
                (fx.datetime, start, fx.lat_deg, fx.lon_deg)
            {
                new.push(Timed {
                    t_s: (dt - s).num_milliseconds() as f64 / 1000.0,
                    value: GpsPoint {
                        lat_deg: la,
                        lon_deg: lo,
                        altitude_m: fx.altitude_m.unwrap_or(f64::NAN),
                        speed_mps: fx.speed_mps.unwrap_or(f64::NAN),
                    },
                });
            }
        }
        // the re-read lines replace the fixes they made last time
        if let Some(first) = new.first() {
            let t0 = first.t_s;
            self.fixes.retain(|f| f.t_s < t0);
        }
        self.fixes.extend(new);
        // a receiver's clock can step back (a log spliced, a date fixed): the lookups
        // bisect, so the fixes are kept in time order
        if !align::is_sorted(&self.fixes) {
            self.fixes.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        }
        // the next read starts four lines back (two epochs of GGA + RMC)
        let starts: Vec<usize> = std::iter::once(0)
            .chain(
                chunk
                    .iter()
                    .enumerate()
                    .filter(|(_, &b)| b == b'\n')
                    .map(|(i, _)| i + 1),
            )
            .filter(|&i| i < end)
            .collect();
        let back = starts[starts.len().saturating_sub(4)];
        self.gps_read = (from + end as u64, from + back as u64);
        Ok(true)
    }

    /// The sensor's GPS at `t_s` on the scene's clock ([`crate::align`]'s policy): interpolated
    /// between the fixes that bracket it (at most [`GPS_MAX_GAP_S`] apart), else the nearest
    /// fix within [`GPS_TOLERANCE_S`] (a live frame whose fix is not logged yet); `None`
    /// without either.
    pub fn gps_at(&self, t_s: f64) -> Option<GpsPoint> {
        align::interpolate_gps(&self.fixes, t_s, GPS_MAX_GAP_S).or_else(|| {
            align::nearest(&self.fixes, t_s, GPS_TOLERANCE_S).map(|k| self.fixes[k].value)
        })
    }

    /// The file of frame `i` in the sensor folder `sub`, with extension `ext`.
    pub fn path(&self, sub: &str, i: usize, ext: &str) -> PathBuf {
        self.dir.join(sub).join(format!("{i:06}.{ext}"))
    }

    /// Ground truth of every frame (VOC convention): classes vehicle (1) and person (2);
    /// boxes lower than 25 px at full scale, occluded ≥ 2 or truncated > 0.5 are difficult.
    pub fn ground_truth(&self, frames: &[usize]) -> Result<GroundTruth, SceneError> {
        let min_h = 25.0 * f64::from(self.manifest.image_size[0]) / 1242.0;
        let mut gt = GroundTruth {
            images: frames.iter().map(|&i| i as i64).collect(),
            categories: vec![(1, "vehicle".into()), (2, "person".into())],
            boxes: Vec::new(),
        };
        for &i in frames {
            for o in sensors::kitti::read_labels(&self.path("label_2", i, "txt"))? {
                let cat = match o.kind.as_str() {
                    "Car" | "Van" | "Truck" | "Tram" => 1,
                    "Pedestrian" | "Person_sitting" | "Cyclist" => 2,
                    _ => continue,
                };
                let b = BoxXyxy::new(o.bbox_px[0], o.bbox_px[1], o.bbox_px[2], o.bbox_px[3]);
                let difficult = b.y2 - b.y1 < min_h || o.occluded >= 2 || o.truncated > 0.5;
                gt.boxes.push(GtBox {
                    id: gt.boxes.len() as i64 + 1,
                    image_id: i as i64,
                    category_id: cat,
                    bbox: b,
                    area: (b.x2 - b.x1) * (b.y2 - b.y1),
                    iscrowd: false,
                    difficult,
                });
            }
        }
        Ok(gt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(extra: &str) -> String {
        format!(
            r#"{{"version":1,"seed":1,"start":"2026-01-15T08:00:00Z","image_size":[64,32],
            "thermal_size":[16,8],"lidar_rays":[64,64],"radar_size":[400,576],"radar_res_m":0.175,
            "audio_rate_hz":16000,"site":[48.742,9.101,30.0],"frame_dt_s":0.1{extra},
            "frames":[{{"index":0,"t_s":0.0,"context":"clear","objects":0}},
                      {{"index":1,"t_s":0.1,"context":"urban","objects":0,"site":[48.7758,9.1829,75.0]}}]}}"#
        )
    }

    fn read(text: &str) -> Result<Manifest, SceneError> {
        let dir = std::env::temp_dir().join(format!(
            "roadctx-scene-manifest-{}-{}",
            std::process::id(),
            text.len()
        ));
        std::fs::create_dir_all(&dir).map_err(|e| SceneError::Io {
            path: dir.clone(),
            msg: e.to_string(),
        })?;
        let _ = std::fs::write(dir.join("scene.json"), text);
        let m = Manifest::read(&dir);
        let _ = std::fs::remove_dir_all(&dir);
        m
    }

    #[test]
    fn the_sensor_height_defaults_to_kittis_and_a_frame_may_name_its_site() {
        let m = read(&manifest("")).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.sensor_height_m, KITTI_SENSOR_HEIGHT_M);
        assert_eq!(m.site_of(0), m.site);
        assert_eq!(m.site_of(1), [48.7758, 9.1829, 75.0]);
        let m = read(&manifest(r#","sensor_height_m":5.5"#)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.sensor_height_m, 5.5);
        let e = read(&manifest(r#","sensor_height_m":-1"#))
            .map(|_| ())
            .unwrap_err();
        assert!(
            e.to_string()
                .contains("`sensor_height_m` is `-1`; expected a height above the road"),
            "{e}"
        );
    }

    #[test]
    fn a_log_whose_clock_steps_back_gives_the_same_fixes() {
        let dir = std::env::temp_dir().join(format!("roadctx-scene-gps-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = crate::synth::SceneSpec {
            frames: 6,
            scale: 0.1,
            ..Default::default()
        };
        crate::synth::write_scene(&spec, &dir).unwrap_or_else(|e| panic!("{e}"));
        let ticks = [0.0, 0.05, 0.15, 0.25, 0.45];
        let at = |d: &Path| {
            let sc = Scene::open(d).unwrap_or_else(|e| panic!("{e}"));
            ticks.map(|t| sc.gps_at(t))
        };
        let want = at(&dir);
        assert!(want.iter().all(Option::is_some), "{want:?}");
        // the later half of the epochs first, as a log spliced back to front
        let log = std::fs::read_to_string(dir.join("gps.nmea")).unwrap_or_default();
        let lines: Vec<&str> = log.lines().collect();
        let half = lines.len() / 4 * 2;
        let spliced = [&lines[half..], &lines[..half]].concat().join("\n") + "\n";
        std::fs::write(dir.join("gps.nmea"), spliced).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(at(&dir), want);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn stale_fixes_are_forgotten_and_later_ticks_keep_their_gps() {
        let dir = std::env::temp_dir().join(format!("roadctx-scene-forget-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let spec = crate::synth::SceneSpec {
            frames: 2,
            scale: 0.1,
            ..Default::default()
        };
        crate::synth::write_scene(&spec, &dir).unwrap_or_else(|e| panic!("{e}"));
        let mut sc = Scene::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        let _ = std::fs::remove_dir_all(&dir);
        // an hour of a 10 Hz receiver
        sc.fixes = (0..36_000)
            .map(|k| Timed {
                t_s: f64::from(k) * 0.1,
                value: GpsPoint {
                    lat_deg: 48.0 + f64::from(k) * 1e-6,
                    lon_deg: 9.0,
                    altitude_m: 300.0,
                    speed_mps: 10.0,
                },
            })
            .collect();
        let ticks = [3000.0, 3000.05, 3100.0, 3599.9];
        let want = ticks.map(|t| sc.gps_at(t));
        assert!(want.iter().all(Option::is_some), "{want:?}");
        sc.forget_fixes_before(3000.0);
        assert!(sc.fixes.len() <= 6001, "{} fixes kept", sc.fixes.len());
        assert!(
            sc.fixes[0].t_s < 3000.0,
            "the fix before the tick brackets it"
        );
        assert_eq!(ticks.map(|t| sc.gps_at(t)), want);
        // a few stale fixes are left until there is a batch of them
        let n = sc.fixes.len();
        sc.forget_fixes_before(3010.0);
        assert_eq!(sc.fixes.len(), n);
    }
}
