//! One scene folder (`docs/scene-layout.md`) frame by frame: read → context γ → gate ρ → the
//! selected branches' detection → late box fusion (WBF or NMS) → decision (Eq. 24–27) →
//! [`FusedContext`] (Eq. 28), with the time each stage took. This is what `roadctx run` and
//! `roadctx bench configs` call. Also the bench's evaluation: ground truth from the scene's
//! KITTI labels and VOC all-point mAP at IoU 0.5 over two classes (vehicle, person).

use crate::boxes::{self, BoxXyxy, FusionInput, IouConvention, ScoredBox, Suppression, WbfParams};
use crate::context::Context;
use crate::context::{self, ContextEstimate, Features, KnowledgeBase, RoadMap, Thresholds};
use crate::decision::{self, DecisionConfig, FusedContext, FusedObject, Gps, Thermal};
use crate::detect::background::{BackgroundModel, BackgroundParams};
use crate::detect::edge::ShapeClassifier;
use crate::detect::{Detection, ObjectClass};
use crate::eval::{self, DetBox, GroundTruth};
use crate::gate::{self, Branch, BranchInputs, Gate, GateError, CAMERA_NEAR_M};
use crate::geometry::Projector;
pub use crate::scene::Scene;
use crate::scene::{FrameEntry, SceneError};
use crate::sensors::{
    self, lidar::PointCloud, radar::PolarScan, thermal::ThermalFrame, SensorError,
};
use crate::track::{merge_nearby, LaneKeeper, Measurement, Tracker, TrackerConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of the pipeline.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    /// The manifest is missing or malformed.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// A sensor file is missing or malformed.
    #[error(transparent)]
    Sensor(#[from] SensorError),
    /// A branch failed.
    #[error(transparent)]
    Gate(#[from] GateError),
    /// Box fusion failed.
    #[error("box fusion: {0}")]
    Boxes(#[from] boxes::BoxError),
    /// A frame index is not in the scene.
    #[error("frame {index} is not in the scene `{dir}` ({frames} frames)")]
    NoFrame {
        /// The index asked for.
        index: usize,
        /// The scene.
        dir: PathBuf,
        /// Frames in the scene.
        frames: usize,
    },
}

/// How the selected branches' boxes are fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LateFusion {
    /// Weighted boxes fusion, weights from the gate.
    Wbf,
    /// Hard NMS at IoU 0.5 over all boxes.
    Nms,
}

/// Pipeline settings.
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// ρ.
    pub gate: Gate,
    /// Late fusion.
    pub late: LateFusion,
    /// The fusion manager.
    pub decision: DecisionConfig,
    /// γ's thresholds.
    pub thresholds: Thresholds,
    /// Road map for γ.
    pub road_map: RoadMap,
    /// Predefined contexts.
    pub knowledge: KnowledgeBase,
    /// The object tracker.
    pub tracker: TrackerConfig,
    /// The image detector of the camera and camera+LiDAR branches.
    pub camera_detector: CameraDetector,
    /// The model config of [`CameraDetector::Onnx`] (`models/*.json`); loaded when a camera
    /// branch first runs.
    pub onnx_model: PathBuf,
    /// Frames arrive as the unit records them (a live sensor folder): the background model
    /// is seeded from the frames already there, never read ahead; a frame the manifest does
    /// not list is at `index × frame_dt_s`, with γ's estimate as its context (there is no
    /// truth); `gps.nmea` is read again as it grows. Off: a recorded scene, its frames all
    /// there (seeding reads up to the model's window ahead, as a unit's warm-up would).
    pub live: bool,
}

/// The image detector of the camera branches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraDetector {
    /// Algorithm 2's edge detector on each frame alone (every camera branch).
    Edge,
    /// The fixed camera's background model ([`crate::detect::background`]): on the left
    /// image for the camera branch, its foreground united with the projected LiDAR returns
    /// for the camera+LiDAR branch, and a second model on the fused stereo images for the
    /// stereo branch.
    #[default]
    Background,
    /// An ONNX detector ([`crate::detect::onnx`], the model of
    /// [`PipelineConfig::onnx_model`]) on each camera branch's image: the left image, the
    /// fused stereo image, the image painted with LiDAR returns.
    Onnx,
}

/// The model config [`CameraDetector::Onnx`] uses unless told otherwise: the COCO detector
/// the repository ships.
pub const DEFAULT_ONNX_MODEL: &str = "models/centernet-mobilenetv3-coco.json";

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            gate: Gate::Table {
                table: gate::GateTable::knowledge(),
                k: 2,
            },
            late: LateFusion::Wbf,
            decision: DecisionConfig::default(),
            thresholds: Thresholds::default(),
            road_map: RoadMap::builtin(),
            knowledge: KnowledgeBase::builtin(),
            tracker: TrackerConfig::default(),
            camera_detector: CameraDetector::default(),
            onnx_model: PathBuf::from(DEFAULT_ONNX_MODEL),
            live: false,
        }
    }
}

/// Milliseconds spent in each stage of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimes {
    /// Reading the sensor files.
    pub read_ms: f64,
    /// γ.
    pub context_ms: f64,
    /// ρ.
    pub gate_ms: f64,
    /// The selected branches.
    pub detect_ms: f64,
    /// Late box fusion.
    pub fusion_ms: f64,
    /// u_i, hypotheses, FusedContext.
    pub decision_ms: f64,
    /// The whole frame.
    pub total_ms: f64,
}

/// Coarse class id used by the bench's evaluation: 1 vehicle, 2 person.
pub fn coarse_class(c: Option<ObjectClass>) -> i64 {
    match c {
        Some(ObjectClass::Pedestrian | ObjectClass::Bicycle | ObjectClass::Motorbike) => 2,
        _ => 1,
    }
}

/// VOC all-point mAP at IoU 0.5 of detections `(frame, detections)` against `gt`.
pub fn mean_ap(gt: &GroundTruth, dets: &[(usize, Vec<Detection>)]) -> Option<f64> {
    let d: Vec<DetBox> = dets
        .iter()
        .flat_map(|(i, v)| {
            v.iter().map(move |d| DetBox {
                image_id: *i as i64,
                category_id: coarse_class(d.class),
                bbox: d.bbox,
                score: d.score,
            })
        })
        .collect();
    let res = eval::voc::evaluate(gt, &d, 0.5, eval::voc::VocMetric::AllPoint);
    eval::mean_ap(&res.iter().map(|c| c.ap).collect::<Vec<_>>())
}

/// One frame through the pipeline.
#[derive(Debug, Clone, Serialize)]
pub struct FrameResult {
    /// Frame index.
    pub index: usize,
    /// The context the frame was rendered under (from the manifest).
    pub truth: Context,
    /// γ's inputs.
    pub features: Features,
    /// γ.
    pub estimate: ContextEstimate,
    /// ρ: branches with weights.
    pub selected: Vec<(Branch, f64)>,
    /// Late-fused boxes before the decision (what the configuration study scores).
    pub detections: Vec<Detection>,
    /// The fused context after the decision.
    pub fused: FusedContext,
    /// Stage times.
    pub times: StageTimes,
    /// RMS level of the frame's audio.
    pub audio_rms: Option<f64>,
    /// Each selected branch's own detections (before late fusion).
    pub branch_outputs: Vec<(Branch, Vec<Detection>)>,
    /// Each selected branch's own time, ms (the camera branches share the background model:
    /// the first of them to run pays for its update).
    pub branch_ms: Vec<(Branch, f64)>,
    /// Accepted objects held back because their track is not yet born (seen too few times).
    pub unborn: usize,
}

/// A fused box before the decision and the tracker.
struct Candidate {
    /// The decision's verdict (Eq. 24).
    accepted: bool,
    class: ObjectClass,
    bbox: BoxXyxy,
    score: f64,
    u: [Option<f64>; 4],
    position: [f64; 2],
    temp_c: Option<f64>,
    source: String,
}

/// The pipeline over one scene, keeping the object tracks between frames.
pub struct Pipeline {
    /// The scene.
    pub scene: Scene,
    /// Settings.
    pub config: PipelineConfig,
    tracker: Tracker,
    lanes: LaneKeeper,
    background: BackgroundModel,
    background_stereo: BackgroundModel,
    onnx: OnnxSlot,
}

/// The ONNX detector of the camera branches, loaded when one first runs.
#[cfg(feature = "onnx")]
type OnnxSlot = Option<crate::detect::onnx::OnnxDetector>;
#[cfg(not(feature = "onnx"))]
type OnnxSlot = ();

#[cfg(feature = "onnx")]
fn onnx_detector<'a>(
    slot: &'a mut OnnxSlot,
    model: &Path,
) -> Result<&'a mut dyn crate::detect::Detector, PipelineError> {
    let d = match slot.take() {
        Some(d) => d,
        None => {
            crate::detect::onnx::OnnxDetector::from_config_file(model).map_err(GateError::from)?
        }
    };
    Ok(slot.insert(d))
}

#[cfg(not(feature = "onnx"))]
fn onnx_detector<'a>(
    _slot: &'a mut OnnxSlot,
    _model: &Path,
) -> Result<&'a mut dyn crate::detect::Detector, PipelineError> {
    Err(GateError::from(crate::detect::DetectError::Runtime {
        msg: "this build of roadctx-fusion has no ONNX detector (the `onnx` feature is off)".into(),
    })
    .into())
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1000.0
}

impl Pipeline {
    /// A pipeline over an opened scene.
    pub fn new(scene: Scene, config: PipelineConfig) -> Self {
        let width = scene.camera.width;
        Pipeline {
            scene,
            tracker: Tracker::new(config.tracker),
            lanes: LaneKeeper::new(),
            background: BackgroundModel::new(BackgroundParams::for_width(width)),
            background_stereo: BackgroundModel::new(BackgroundParams::for_width(width)),
            onnx: OnnxSlot::default(),
            config,
        }
    }

    /// Runs frame `i`.
    pub fn frame(&mut self, i: usize) -> Result<FrameResult, PipelineError> {
        let sc = &self.scene;
        let listed = sc.manifest.frames.get(i).cloned();
        let entry = match listed.clone() {
            Some(e) => e,
            None if self.config.live => FrameEntry {
                index: i,
                t_s: i as f64 * sc.manifest.frame_dt_s,
                context: Context::Clear,
                objects: 0,
                site: None,
            },
            None => {
                return Err(PipelineError::NoFrame {
                    index: i,
                    dir: sc.dir.clone(),
                    frames: sc.manifest.frames.len(),
                })
            }
        };
        if self.config.live {
            if !sc.fixes.last().is_some_and(|f| f.t_s >= entry.t_s - 0.05) {
                self.scene.refresh_gps()?;
            }
            // frames come in order: what is older than GPS_MAX_GAP_S before this one is
            // no frame's any more
            self.scene
                .forget_fixes_before(entry.t_s - crate::scene::GPS_MAX_GAP_S);
        }
        let sc = &self.scene;
        let t_all = Instant::now();
        let mut times = StageTimes::default();
        // read (the right camera only when a selected branch needs it: below)
        let t = Instant::now();
        let left = sensors::camera::read_image(&sc.path("image_2", i, "png"))?.to_rgb8();
        let cloud = sensors::lidar::read_kitti_bin(&sc.path("velodyne", i, "bin"))?;
        let radar =
            sensors::radar::read_polar(&sc.path("radar", i, "png"), sc.manifest.radar_res_m)?;
        let thermal = sensors::thermal::read_frame_image(
            &sc.path("thermal", i, "png"),
            sensors::thermal::RadiometricScale::CENTIKELVIN,
        )?;
        let audio_path = sc.path("audio", i, "wav");
        let audio_rms = if audio_path.exists() {
            let a = sensors::wav::read_wav(&audio_path)?;
            let n = a.samples.len().max(1) as f64;
            Some((a.samples.iter().map(|s| f64::from(*s).powi(2)).sum::<f64>() / n).sqrt())
        } else {
            None
        };
        // G on the frame's tick; the sensor faces the way of the site it was recorded at
        let heading_deg = sc.manifest.site_of(i)[2];
        let gps = sc.gps_at(entry.t_s).map(|f| Gps {
            lat: f.lat_deg,
            lon: f.lon_deg,
            heading_deg,
        });
        times.read_ms = ms(t);
        // γ
        let t = Instant::now();
        let ground_z = -sc.manifest.sensor_height_m;
        let mut feat = Features::default();
        context::camera_features(&left, &mut feat);
        feat.ground_c = context::thermal_ground_c(&thermal);
        feat.lidar_isolated = context::lidar_isolated(&cloud, ground_z);
        feat.lidar_points = cloud.len();
        feat.radar_clutter = context::radar_clutter(&radar);
        feat.map_road = gps.and_then(|g| self.config.road_map.lookup(g.lat, g.lon));
        let est = context::classify(&feat, &self.config.thresholds);
        times.context_ms = ms(t);
        // ρ
        let t = Instant::now();
        let selected = self.config.gate.select(est.label());
        times.gate_ms = ms(t);
        let t = Instant::now();
        let right = if selected.iter().any(|(b, _)| *b == Branch::Stereo) {
            Some(sensors::camera::read_image(&sc.path("image_3", i, "png"))?.to_rgb8())
        } else {
            None
        };
        times.read_ms += ms(t);
        // selected branches only
        let t = Instant::now();
        let inputs = BranchInputs {
            left: &left,
            right: right.as_ref(),
            cloud: Some(&cloud),
            radar: Some(&radar),
            camera: &sc.camera,
            ground_z,
            stereo_bf: sc.stereo_bf,
        };
        let mut outs = Vec::with_capacity(selected.len());
        let mut branch_ms = Vec::with_capacity(selected.len());
        let mut updated = false;
        for (b, _) in &selected {
            let tb = Instant::now();
            let bg = self.config.camera_detector == CameraDetector::Background;
            let v = if self.config.camera_detector == CameraDetector::Onnx && b.uses_camera() {
                let det = onnx_detector(&mut self.onnx, &self.config.onnx_model)?;
                gate::run_branch_with(*b, &inputs, det)?
            } else if bg && *b == Branch::Stereo {
                let Some(r) = right.as_ref() else {
                    return Err(GateError::MissingInput {
                        branch: *b,
                        input: "right camera",
                    }
                    .into());
                };
                let fused = gate::fuse_stereo(&left, r, sc.stereo_bf);
                seed_stereo_background(
                    &mut self.background_stereo,
                    sc,
                    i,
                    &fused,
                    self.config.live,
                )?;
                let mut v = self
                    .background_stereo
                    .detect_with(&fused, &ShapeClassifier, &[], true)
                    .map_err(GateError::from)?;
                for d in &mut v {
                    d.branch = b.name().into();
                }
                v
            } else if !(bg && matches!(b, Branch::Camera | Branch::CameraLidar)) {
                gate::run_branch(*b, &inputs)?
            } else {
                if !updated {
                    seed_background(&mut self.background, sc, i, &left, self.config.live)?;
                }
                let extra = if *b == Branch::CameraLidar {
                    lidar_marks(&cloud, &sc.camera, ground_z)
                } else {
                    Vec::new()
                };
                let mut v = self
                    .background
                    .detect_with(&left, &ShapeClassifier, &extra, !updated)
                    .map_err(GateError::from)?;
                updated = true;
                for d in &mut v {
                    d.branch = b.name().into();
                }
                v
            };
            outs.push(v);
            branch_ms.push((*b, ms(tb)));
        }
        times.detect_ms = ms(t);
        // late fusion
        let t = Instant::now();
        let weights: Vec<f64> = selected.iter().map(|s| s.1.max(1e-3)).collect();
        let fused = late_fuse(&outs, &weights, self.config.late, &selected)?;
        times.fusion_ms = ms(t);
        // decision
        let t = Instant::now();
        let (fc, unborn) = self.decide(
            i, &entry, &fused, &outs, &selected, &cloud, &radar, &thermal, gps, est,
        );
        times.decision_ms = ms(t);
        times.total_ms = ms(t_all);
        Ok(FrameResult {
            index: i,
            truth: if listed.is_some() {
                entry.context
            } else {
                est.label()
            },
            features: feat,
            estimate: est,
            selected: selected.clone(),
            detections: fused,
            fused: fc,
            times,
            audio_rms,
            branch_outputs: selected.iter().map(|s| s.0).zip(outs).collect(),
            branch_ms,
            unborn,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn decide(
        &mut self,
        i: usize,
        entry: &FrameEntry,
        fused: &[Detection],
        outs: &[Vec<Detection>],
        selected: &[(Branch, f64)],
        cloud: &PointCloud,
        radar: &PolarScan,
        thermal: &ThermalFrame,
        gps: Option<Gps>,
        est: ContextEstimate,
    ) -> (FusedContext, usize) {
        let sc = &self.scene;
        let cam = &sc.camera;
        let ground_z = -sc.manifest.sensor_height_m;
        // above-ground LiDAR returns in the image, once per frame: (u, v, x, y, z)
        let pts: Vec<LidarReturn> = cloud
            .xyz
            .iter()
            .filter(|p| f64::from(p[2]) > ground_z + 0.3 && p[0] > 1.0)
            .filter_map(|p| {
                let x = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
                cam.project_unclipped(x, CAMERA_NEAR_M)
                    .map(|(u, v, _)| LidarReturn { u, v, xyz: x })
            })
            .collect();
        // every road user's returns in the frame, whatever image box holds them: a box cut
        // by occlusion holds only part of its road user's returns
        let frame_blobs: Vec<LidarBlob> = {
            let all: Vec<&LidarReturn> = pts.iter().collect();
            lidar_blobs(&all, BLOB_LINK_M, BLOB_MIN_RETURNS)
                .into_iter()
                .filter(|b| b.on_road(ground_z))
                .collect()
        };
        let ground_c = context::thermal_ground_c(thermal);
        let kx = thermal.width as f64 / f64::from(cam.width.max(1));
        let ky = thermal.height as f64 / f64::from(cam.height.max(1));
        let cam_ran = selected.iter().any(|(b, _)| b.uses_camera());
        let mp = (f64::from(cam.width) / 1242.0 * 12.0).max(3.0);
        let [f, cx, cy] = sc.intrinsics;
        let mut objects = Vec::new();
        let mut rejected = 0;
        let mut unborn = 0usize;
        let mut candidates: Vec<Candidate> = Vec::new();
        let camera_boxes: Vec<&Detection> = outs
            .iter()
            .flatten()
            .filter(|o| o.branch == "camera" || o.branch == "stereo" || o.branch == "camera_lidar")
            .collect();
        for d in fused {
            let inside: Vec<&LidarReturn> = pts.iter().filter(|p| p.in_box(&d.bbox)).collect();
            // one image region over several vehicles (a queue seen from behind, two cars side
            // by side): their LiDAR returns fall apart into vehicle-sized ground-plane
            // clusters, and each becomes a candidate of its own (smaller clusters — a
            // pedestrian beside them, a vehicle's occluded sliver — stay unsplit, as before)
            let blobs: Vec<LidarBlob> = lidar_blobs(&inside, BLOB_LINK_M, BLOB_MIN_RETURNS)
                .into_iter()
                .filter(|b| b.on_road(ground_z))
                .collect();
            let vehicles: Vec<(&LidarBlob, ObjectClass)> = blobs
                .iter()
                .filter_map(|b| size_class(b, ground_z).map(|c| (b, c)))
                .collect();
            if vehicles.len() >= 2 {
                for &(blob, class) in &vehicles {
                    let Some(b) = cam.project_box(blob.box_3d(ground_z), CAMERA_NEAR_M) else {
                        continue;
                    };
                    let u_lidar = 1.0 - (-(blob.returns as f64) / mp).exp();
                    let u_radar = gate::radar_power_at(radar, blob.xy_m[0], blob.xy_m[1]);
                    let (u_thermal, temp_c) = thermal_evidence(thermal, &b, kx, ky, ground_c);
                    // the camera saw this part of the region when a camera box covers most of it
                    let u_cam = cam_ran.then(|| {
                        camera_boxes
                            .iter()
                            .filter(|o| covered(&b, &o.bbox) >= 0.5)
                            .map(|o| o.score)
                            .fold(0.0, f64::max)
                    });
                    let u = [u_cam, Some(u_lidar), Some(u_radar), u_thermal];
                    candidates.push(Candidate {
                        accepted: decision::accept(&u, &self.config.decision),
                        class,
                        bbox: b,
                        score: d.score,
                        u,
                        position: blob.xy_m,
                        temp_c,
                        source: d.branch.clone(),
                    });
                }
                continue;
            }
            // a vehicle's box cut by occlusion (the truck behind a queued car): the box of all
            // of its returns standing on the road, projected, joined to the camera's
            let u_lidar = 1.0 - (-(inside.len() as f64) / mp).exp();
            // the road user's own returns when they stand out (the same position a split
            // would give it, so two branches' boxes of it merge), else all of them
            let b = d.bbox;
            let position = if let Some(blob) = blobs.first() {
                blob.xy_m
            } else if inside.len() >= 3 {
                let mut xs: Vec<f64> = inside.iter().map(|p| p.xyz[0]).collect();
                let mut ys: Vec<f64> = inside.iter().map(|p| p.xyz[1]).collect();
                xs.sort_by(f64::total_cmp);
                ys.sort_by(f64::total_cmp);
                [xs[xs.len() / 2], ys[ys.len() / 2]]
            } else {
                let dv = (b.y2 - cy).max(1.0);
                // the box's foot on the road, seen from the camera's centre
                let o = sc.camera_origin_m;
                let z = f * (sc.manifest.sensor_height_m + o[2]) / dv;
                [z + o[0], -((b.x1 + b.x2) / 2.0 - cx) * z / f + o[1]]
            };
            // a vehicle's box cut by occlusion (the truck behind a queued car) holds part of
            // its returns: the box of all of them standing on the road, projected, joins it,
            // and their position is the vehicle's (two boxes on parts of one truck are one)
            let whole = whole_blob(&frame_blobs, position)
                .filter(|w| size_class(w, ground_z).is_some())
                .and_then(|w| Some((w, cam.project_box(w.box_3d(ground_z), CAMERA_NEAR_M)?)));
            let (b, position) = match whole {
                Some((w, p)) => (union(&b, &p), w.xy_m),
                None => (b, position),
            };
            // not the height of anything standing on the road: no road user, as off the corridor
            if !upright_road_user(&b, position, sc.camera_origin_m, f) {
                continue;
            }
            let u_radar = gate::radar_power_at(radar, position[0], position[1]);
            let (u_thermal, temp_c) = thermal_evidence(thermal, &b, kx, ky, ground_c);
            let u_cam = cam_ran.then(|| {
                camera_boxes
                    .iter()
                    .map(|o| {
                        o.score
                            * f64::from(u8::from(
                                boxes::iou(&o.bbox, &b, IouConvention::Coco) >= 0.5,
                            ))
                    })
                    .fold(0.0, f64::max)
            });
            let u = [u_cam, Some(u_lidar), Some(u_radar), u_thermal];
            // nothing of it in the point cloud, near enough for any road user to return
            // dozens of points: a mark the camera took for one (a ghost of the background
            // model, a shadow), whatever the camera's score
            let empty = inside.len() < EMPTY_BOX_RETURNS
                && !cloud.xyz.is_empty()
                && position[0] - sc.camera_origin_m[0] <= EMPTY_BOX_RANGE_M;
            let accepted = !empty && decision::accept(&u, &self.config.decision);
            // the LiDAR's metric size over the image shape's guess (a van seen from behind is
            // as square as a bicycle in the image, but 2 m wide)
            let class = blobs
                .first()
                .and_then(|blob| size_class(blob, ground_z))
                .or(d.class)
                .unwrap_or(ObjectClass::Car);
            candidates.push(Candidate {
                accepted,
                class,
                bbox: b,
                score: d.score,
                u,
                position,
                temp_c,
                source: d.branch.clone(),
            });
        }
        // one candidate per road user on one spot: the best-supported by LiDAR, then score;
        let all: Vec<Measurement> = candidates.iter().map(measurement).collect();
        let scores: Vec<f64> = candidates
            .iter()
            .map(|c| c.u[1].unwrap_or(0.0) + c.score)
            .collect();
        let keep = merge_nearby(&all, &scores, self.config.tracker.merge_m);
        // then the decision on the survivors (so accepted + rejected does not depend on it)
        let candidates: Vec<Candidate> = candidates
            .into_iter()
            .enumerate()
            .filter(|(k, _)| keep.binary_search(k).is_ok())
            .map(|(_, c)| c)
            // off the road corridor: no road user, neither accepted nor rejected
            .filter(|c| self.tracker.covers(&measurement(c)))
            .filter(|c| {
                if !c.accepted {
                    rejected += 1;
                }
                c.accepted
            })
            .collect();
        // tracks: ids that survive missed frames; objects of tracks not yet born are held back
        let measurements: Vec<Measurement> = candidates.iter().map(measurement).collect();
        if self.tracker.last_frame().is_some_and(|l| i <= l) {
            self.lanes.reset();
        }
        let tracked = self
            .tracker
            .update(i, self.scene.manifest.frame_dt_s, &measurements);
        self.lanes.keep_only(self.tracker.ids());
        for (c, t) in candidates.into_iter().zip(tracked) {
            let Some(id) = t.id else {
                unborn += 1;
                continue;
            };
            let position = t.xy_m;
            let speed = t.velocity_mps.map(|v| v[0].hypot(v[1]));
            // the track's course (kept through a standstill), as a compass heading
            let heading = t.course_rad.and_then(|c| {
                gps.map(|g| {
                    let (vy, vx) = c.sin_cos();
                    let hr = g.heading_deg.to_radians();
                    let north = vx * hr.cos() + vy * hr.sin();
                    let east = vx * hr.sin() - vy * hr.cos();
                    east.atan2(north).to_degrees().rem_euclid(360.0)
                })
            });
            let lane = self.lanes.assign(
                &self.scene.lanes,
                id,
                position,
                entry.t_s,
                self.config.tracker.lane_settle_s,
            );
            objects.push(FusedObject {
                id: format!("obj-{id:05}"),
                class: usize::try_from(t.label)
                    .ok()
                    .and_then(|k| ObjectClass::ALL.get(k).copied())
                    .unwrap_or(c.class),
                bbox: c.bbox,
                score: c.score,
                u: c.u,
                position_m: position,
                lat_lon: gps.map(|g| decision::to_lat_lon(&g, position[0], position[1])),
                speed_mps: speed,
                heading_deg: heading,
                lane: lane.as_ref().map(|l| l.0.clone()),
                lateral_offset_m: lane.map(|l| l.1),
                temp_c: c.temp_c,
                source: c.source,
            });
        }
        let start = chrono::DateTime::parse_from_rfc3339(&self.scene.manifest.start).ok();
        let ts = start
            .map(|s| {
                (s + chrono::Duration::milliseconds((entry.t_s * 1000.0).round() as i64))
                    .to_utc()
                    .format("%Y-%m-%dT%H:%M:%S%.3fZ")
                    .to_string()
            })
            .unwrap_or_default();
        let similar = self.config.knowledge.top_k(&est, objects.len(), 3);
        let fc = FusedContext {
            ts,
            frame: i,
            thermal: ground_c.map(|g| Thermal { ground_c: g }),
            gps,
            objects,
            rejected,
            context: est,
            similar,
        };
        (fc, unborn)
    }
}

/// The tracker's view of a candidate: its position, its coarse class (the gate) and its class
/// (the vote), as the index in [`ObjectClass::ALL`].
fn measurement(c: &Candidate) -> Measurement {
    Measurement {
        xy_m: c.position,
        class: coarse_class(Some(c.class)),
        label: ObjectClass::ALL
            .iter()
            .position(|k| *k == c.class)
            .map_or(0, |k| k as i64),
    }
}

/// One above-ground LiDAR return: its pixel in the left camera and its point (x forward,
/// y left, z up), metres.
#[derive(Debug, Clone, Copy)]
struct LidarReturn {
    u: f64,
    v: f64,
    xyz: [f64; 3],
}

impl LidarReturn {
    fn in_box(&self, b: &BoxXyxy) -> bool {
        self.u >= b.x1 && self.u <= b.x2 && self.v >= b.y1 && self.v <= b.y2
    }
}

/// Returns closer than this on the ground plane belong to one road user, metres. Two
/// vehicles queued in one lane stand ≥ 2 m apart, in neighbouring lanes ≥ 1.5 m; the
/// returns of one vehicle at 60 m are ≤ 0.5 m apart (0.45° azimuth steps).
const BLOB_LINK_M: f64 = 1.0;
/// Fewest returns of a cluster that counts as a road user of its own.
const BLOB_MIN_RETURNS: usize = 8;

/// A ground-plane cluster of LiDAR returns inside one image box.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LidarBlob {
    /// Returns in it.
    returns: usize,
    /// Median position (x, y), metres.
    xy_m: [f64; 2],
    /// Extent `[xmin, ymin, zmin, xmax, ymax, zmax]`, metres.
    extent: [f64; 6],
    /// Ground extent `[xmin, ymin, xmax, ymax]` of the returns in the blob's upper half (at
    /// or above the middle of its height), metres: the body of what stands there, without
    /// the low returns around its foot that the link joined to it.
    body: [f64; 4],
}

impl LidarBlob {
    /// Inside the road corridor of [`lidar_marks`] (|y| < 12 m, ≤ 4.5 m high): not a
    /// building or a tree beside the road.
    fn on_road(&self, ground_z: f64) -> bool {
        self.xy_m[1].abs() < 12.0 && self.extent[5] <= ground_z + 4.5
    }

    /// The blob's 3D box standing on the ground, for projecting into the image.
    fn box_3d(&self, ground_z: f64) -> [f64; 6] {
        let e = self.extent;
        [e[0], e[1], ground_z, e[3], e[4], e[5]]
    }
}

/// Single-link clusters (link `link_m` on the ground plane) of `pts`, largest first, of at
/// least `min_returns` returns each. The link is tested between the occupied 0.1 m ground
/// cells (a column of returns up a vehicle's rear is one cell), not between every pair.
fn lidar_blobs(pts: &[&LidarReturn], link_m: f64, min_returns: usize) -> Vec<LidarBlob> {
    const CELL_M: f64 = 0.1;
    let mut cell_index: std::collections::HashMap<(i64, i64), usize> = Default::default();
    let mut cells: Vec<[f64; 2]> = Vec::new();
    let cell_of: Vec<usize> = pts
        .iter()
        .map(|p| {
            let key = (
                (p.xyz[0] / CELL_M).floor() as i64,
                (p.xyz[1] / CELL_M).floor() as i64,
            );
            *cell_index.entry(key).or_insert_with(|| {
                cells.push([(key.0 as f64 + 0.5) * CELL_M, (key.1 as f64 + 0.5) * CELL_M]);
                cells.len() - 1
            })
        })
        .collect();
    // union–find over the cells, sweeping in x so only neighbours within link_m are tried
    let mut order: Vec<usize> = (0..cells.len()).collect();
    order.sort_by(|a, b| cells[*a][0].total_cmp(&cells[*b][0]));
    let mut parent: Vec<usize> = (0..cells.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for (k, &i) in order.iter().enumerate() {
        for &j in &order[k + 1..] {
            let (a, b) = (cells[i], cells[j]);
            if b[0] - a[0] > link_m {
                break;
            }
            if (b[0] - a[0]).hypot(b[1] - a[1]) <= link_m {
                let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
                if ri != rj {
                    parent[ri.max(rj)] = ri.min(rj);
                }
            }
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<[f64; 3]>> = Default::default();
    for (p, &c) in pts.iter().zip(&cell_of) {
        let r = root(&mut parent, c);
        groups.entry(r).or_default().push(p.xyz);
    }
    let mut out: Vec<LidarBlob> = groups
        .into_values()
        .filter(|g| g.len() >= min_returns)
        .map(|g| {
            let median = |k: usize| {
                let mut v: Vec<f64> = g.iter().map(|p| p[k]).collect();
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            let mut e = [f64::MAX, f64::MAX, f64::MAX, f64::MIN, f64::MIN, f64::MIN];
            for p in &g {
                for k in 0..3 {
                    e[k] = e[k].min(p[k]);
                    e[k + 3] = e[k + 3].max(p[k]);
                }
            }
            let mid = (e[2] + e[5]) / 2.0;
            let mut body = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
            for p in g.iter().filter(|p| p[2] >= mid) {
                body = [
                    body[0].min(p[0]),
                    body[1].min(p[1]),
                    body[2].max(p[0]),
                    body[3].max(p[1]),
                ];
            }
            LidarBlob {
                returns: g.len(),
                xy_m: [median(0), median(1)],
                extent: e,
                body,
            }
        })
        .collect();
    out.sort_by(|a, b| {
        b.returns
            .cmp(&a.returns)
            .then(a.xy_m[0].total_cmp(&b.xy_m[0]))
    });
    out
}

/// A vehicle class from a blob's metric size, `None` when the size does not say (then the
/// image classifier's class stands). Vehicle-sized: returns ≥ 2.2 m long or across (a
/// cyclist or a pedestrian is ≤ 1.8 m), or ≥ 1.4 m and reaching ≥ 1.9 m above the road
/// (a van or a truck seen square from behind; people are ≤ 1.8 m); nothing lower than
/// 1.1 m. Returns higher than 2.3 m (the HDL-64E's top beam sees 2.6 m at 25 m) or ≥ 5.6 m
/// of visible length make a truck, ≥ 1.85 m a van, else a car (the bench's sizes: car
/// 1.5 m, van 2.1 m, truck 3.2 m high).
fn size_class(blob: &LidarBlob, ground_z: f64) -> Option<ObjectClass> {
    let (e, b) = (blob.extent, blob.body);
    let major = (b[2] - b[0]).max(b[3] - b[1]);
    let top = e[5] - ground_z;
    if top < 1.1 || !(major >= 2.2 || (major >= 1.4 && top >= 1.9)) {
        return None;
    }
    Some(if top >= 2.3 || major >= 5.6 {
        ObjectClass::Truck
    } else if top >= 1.85 {
        ObjectClass::Van
    } else {
        ObjectClass::Car
    })
}

/// Within this range ahead of the camera, metres, a road user in an image box returns LiDAR
/// points inside the box: a box with none there is no road user (the bench's LiDAR gives a
/// pedestrian at 25 m some 20 returns, a car hundreds).
const EMPTY_BOX_RANGE_M: f64 = 25.0;

/// Fewer LiDAR returns than this inside an image box within [`EMPTY_BOX_RANGE_M`]: nothing
/// stands there (a stray return or two of the road beyond is no road user).
const EMPTY_BOX_RETURNS: usize = 3;

/// Lowest and highest road user, metres: a child or a kerb-side bollard-high cyclist's
/// image is at least this tall, a truck with its load at most [`LidarBlob::on_road`]'s 4.5 m.
const ROAD_USER_HEIGHT_M: (f64, f64) = (0.8, 4.5);

/// Whether an image box `b` at ground-plane `position` (x forward, y left) is as tall as a
/// road user: its pixel height times the depth from the camera (at `camera_m`, focal length
/// `f_px`) over the focal length is within [`ROAD_USER_HEIGHT_M`]. A flat mark on the road
/// (a lane dash, the kerb's line, a puddle's glint) images lower than any road user standing
/// at its distance, and a box far taller than one at the position given to it is not one.
fn upright_road_user(b: &BoxXyxy, position: [f64; 2], camera_m: [f64; 3], f_px: f64) -> bool {
    let depth_m = position[0] - camera_m[0];
    if !(depth_m > 0.0 && f_px > 0.0) {
        return false;
    }
    let h_m = (b.y2 - b.y1) * depth_m / f_px;
    (ROAD_USER_HEIGHT_M.0..=ROAD_USER_HEIGHT_M.1).contains(&h_m)
}

/// The largest of the frame's blobs (largest first) whose ground extent, widened by
/// [`BLOB_LINK_M`] / 2, holds `xy_m`.
fn whole_blob(frame: &[LidarBlob], xy_m: [f64; 2]) -> Option<&LidarBlob> {
    let [x, y] = xy_m;
    let m = BLOB_LINK_M / 2.0;
    frame.iter().find(|w| {
        let e = w.extent;
        x >= e[0] - m && x <= e[3] + m && y >= e[1] - m && y <= e[4] + m
    })
}

/// The smallest box holding `a` and `b`.
fn union(a: &BoxXyxy, b: &BoxXyxy) -> BoxXyxy {
    BoxXyxy {
        x1: a.x1.min(b.x1),
        y1: a.y1.min(b.y1),
        x2: a.x2.max(b.x2),
        y2: a.y2.max(b.y2),
    }
}

/// The fraction of `a`'s area inside `b`.
fn covered(a: &BoxXyxy, b: &BoxXyxy) -> f64 {
    let w = (a.x2.min(b.x2) - a.x1.max(b.x1)).max(0.0);
    let h = (a.y2.min(b.y2) - a.y1.max(b.y1)).max(0.0);
    let area = ((a.x2 - a.x1) * (a.y2 - a.y1)).max(1e-9);
    w * h / area
}

/// Seeds the background model when it is empty or `left` is a scene cut: frame `i` and the
/// following frames of the same view, up to the window (the warm-up a live unit spends
/// learning its view; on a recorded scene the frames are read ahead, `live`: frame `i`
/// alone, the model learning the rest as the frames come).
fn seed_background(
    model: &mut BackgroundModel,
    sc: &Scene,
    i: usize,
    left: &image::RgbImage,
    live: bool,
) -> Result<(), PipelineError> {
    if !model.is_cut(left) {
        return Ok(());
    }
    // the frames that look like frame i (tested against frame i alone), then one seed
    model
        .seed(std::slice::from_ref(left))
        .map_err(GateError::from)?;
    let mut frames = vec![left.clone()];
    // live: the frames to come are not there yet
    let end = if live {
        i + 1
    } else {
        (i + model.params.window).min(sc.manifest.frames.len())
    };
    // a frame ahead that cannot be read ends the window (its own turn reports it)
    for j in i + 1..end {
        let Ok(img) = sensors::camera::read_image(&sc.path("image_2", j, "png")) else {
            break;
        };
        let img = img.to_rgb8();
        if model.is_cut(&img) {
            break;
        }
        frames.push(img);
    }
    model.seed(&frames).map_err(GateError::from)?;
    Ok(())
}

/// As [`seed_background`] for the stereo branch's model, on the fused stereo images.
fn seed_stereo_background(
    model: &mut BackgroundModel,
    sc: &Scene,
    i: usize,
    fused: &image::RgbImage,
    live: bool,
) -> Result<(), PipelineError> {
    if !model.is_cut(fused) {
        return Ok(());
    }
    model
        .seed(std::slice::from_ref(fused))
        .map_err(GateError::from)?;
    let mut frames = vec![fused.clone()];
    // live: the frames to come are not there yet
    let end = if live {
        i + 1
    } else {
        (i + model.params.window).min(sc.manifest.frames.len())
    };
    // a frame ahead that cannot be read ends the window (its own turn reports it)
    for j in i + 1..end {
        let read = |cam| sensors::camera::read_image(&sc.path(cam, j, "png"));
        let (Ok(l), Ok(r)) = (read("image_2"), read("image_3")) else {
            break;
        };
        let f = gate::fuse_stereo(&l.to_rgb8(), &r.to_rgb8(), sc.stereo_bf);
        if model.is_cut(&f) {
            break;
        }
        frames.push(f);
    }
    model.seed(&frames).map_err(GateError::from)?;
    Ok(())
}

/// Above-ground LiDAR returns inside the road corridor (|y| < 12 m, up to 4.5 m high) as
/// image squares `(u, v, radius)`, the radius shrinking with depth.
fn lidar_marks(cloud: &PointCloud, camera: &Projector, ground_z: f64) -> Vec<(i64, i64, i64)> {
    let scale = f64::from(camera.width) / 1242.0;
    cloud
        .xyz
        .iter()
        .filter_map(|p| {
            let x = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
            if x[2] < ground_z + 0.3 || x[2] > ground_z + 4.5 || x[0] < 1.0 || x[1].abs() > 12.0 {
                return None;
            }
            let (u, v, z) = camera.project_unclipped(x, CAMERA_NEAR_M)?;
            let r = ((60.0 * scale / z).round() as i64).clamp(1, 6);
            Some((u as i64, v as i64, r))
        })
        .collect()
}

fn thermal_evidence(
    t: &ThermalFrame,
    b: &BoxXyxy,
    kx: f64,
    ky: f64,
    ground: Option<f64>,
) -> (Option<f64>, Option<f64>) {
    let Some(g) = ground else { return (None, None) };
    if t.width == 0 || t.height == 0 {
        return (None, None);
    }
    let x0 = ((b.x1 * kx).floor().max(0.0) as usize).min(t.width - 1);
    let x1 = ((b.x2 * kx).ceil().max(0.0) as usize).min(t.width - 1);
    let y0 = ((b.y1 * ky).floor().max(0.0) as usize).min(t.height - 1);
    let y1 = ((b.y2 * ky).ceil().max(0.0) as usize).min(t.height - 1);
    let mut v = Vec::new();
    for y in y0..=y1 {
        for x in x0..=x1 {
            v.push(t.temp_c[y * t.width + x]);
        }
    }
    if v.is_empty() {
        return (None, None);
    }
    let warm = v.iter().filter(|&&c| c > g + 4.0).count() as f64 / v.len() as f64;
    v.sort_by(f64::total_cmp);
    let p90 = v[(v.len() * 9 / 10).min(v.len() - 1)];
    (Some((2.0 * warm).min(1.0)), Some(p90))
}

/// Late fusion of the branches' outputs (`weights` per branch). Labels are the coarse
/// classes; each fused box takes the fine class and branch of its best-overlapping input.
pub fn late_fuse(
    outs: &[Vec<Detection>],
    weights: &[f64],
    how: LateFusion,
    selected: &[(Branch, f64)],
) -> Result<Vec<Detection>, PipelineError> {
    let input = FusionInput {
        models: outs
            .iter()
            .map(|v| {
                v.iter()
                    .map(|d| ScoredBox {
                        bbox: d.bbox,
                        score: d.score,
                        label: coarse_class(d.class),
                    })
                    .collect()
            })
            .collect(),
        weights: Some(weights.to_vec()),
        clip_unit: false,
    };
    let fused = match how {
        LateFusion::Wbf => boxes::weighted_boxes_fusion(&input, &WbfParams::default())?,
        LateFusion::Nms => boxes::suppress(
            &FusionInput {
                weights: None,
                ..input
            },
            Suppression::Nms { iou_thr: 0.5 },
        )?,
    };
    let names: Vec<&str> = selected.iter().map(|s| s.0.name()).collect();
    Ok(fused
        .into_iter()
        .map(|sb| {
            let mut best: Option<(&Detection, f64)> = None;
            let mut srcs: Vec<&str> = Vec::new();
            for (k, v) in outs.iter().enumerate() {
                for d in v {
                    let iou = boxes::iou(&d.bbox, &sb.bbox, IouConvention::Coco);
                    if coarse_class(d.class) == sb.label && iou > 0.55 {
                        if let Some(n) = names.get(k) {
                            if !srcs.contains(n) {
                                srcs.push(n);
                            }
                        }
                    }
                    if coarse_class(d.class) == sb.label && best.is_none_or(|b| iou > b.1) {
                        best = Some((d, iou));
                    }
                }
            }
            let class = best.and_then(|b| b.0.class);
            Detection {
                bbox: sb.bbox,
                score: sb.score,
                class,
                source_class: class.map_or(-1, ObjectClass::id),
                source_name: class.map(|c| c.name().to_string()),
                branch: if srcs.is_empty() {
                    "fused".into()
                } else {
                    srcs.join("+")
                },
            }
        })
        .collect())
}

/// Runs every frame of a scene, calling `on_frame` after each.
pub fn run_scene(
    dir: &Path,
    config: PipelineConfig,
    mut on_frame: impl FnMut(&FrameResult),
) -> Result<Vec<FrameResult>, PipelineError> {
    let scene = Scene::open(dir)?;
    let n = scene.manifest.frames.len();
    let mut p = Pipeline::new(scene, config);
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let r = p.frame(i)?;
        on_frame(&r);
        out.push(r);
    }
    Ok(out)
}

/// A horizontal bar chart (one labelled bar per row, value printed at its end); rows whose
/// name starts with `highlight` are blue, the others grey.
pub fn bar_chart(rows: &[(String, f64)], title: &str, highlight: &str) -> image::RgbImage {
    use crate::detect::draw;
    let (w, row_h, left) = (900u32, 22u32, 260i64);
    let h = 40 + row_h * rows.len() as u32;
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let black = image::Rgb([0, 0, 0]);
    draw::draw_text(&mut img, 10, 10, title, 2, black);
    let max = rows.iter().map(|r| r.1).fold(0.0f64, f64::max).max(1e-9);
    for (k, (name, v)) in rows.iter().enumerate() {
        let y = 40 + i64::from(k as u32 * row_h);
        draw::draw_text(&mut img, 6, y + 4, name, 1, black);
        let len = ((f64::from(w) - left as f64 - 80.0) * v.max(0.0) / max) as i64;
        let colour = if name.starts_with(highlight) {
            image::Rgb([40, 120, 200])
        } else {
            image::Rgb([150, 150, 150])
        };
        draw::fill_rect(
            &mut img,
            left,
            y + 2,
            left + len,
            y + i64::from(row_h) - 4,
            colour,
        );
        draw::draw_text(
            &mut img,
            left + len + 6,
            y + 4,
            &format!("{v:.2}"),
            1,
            black,
        );
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    const GROUND_Z: f64 = -crate::scene::KITTI_SENSOR_HEIGHT_M;

    /// LiDAR returns on the visible faces of a box standing on the road (centre x, y, length,
    /// width, height), every `step` metres, as a unit 5.25 m to its left sees it: the rear
    /// face and the left side.
    fn faces(x: f64, y: f64, l: f64, w: f64, h: f64, step: f64) -> Vec<LidarReturn> {
        let mut out = Vec::new();
        let z0 = GROUND_Z + 0.35;
        let mut z = z0;
        while z <= GROUND_Z + h {
            let mut s = 0.0;
            while s <= w {
                out.push([x - l / 2.0, y - w / 2.0 + s, z]);
                s += step;
            }
            let mut s = 0.0;
            while s <= l {
                out.push([x - l / 2.0 + s, y + w / 2.0, z]);
                s += step;
            }
            z += step;
        }
        out.into_iter()
            .map(|xyz| LidarReturn {
                u: 0.0,
                v: 0.0,
                xyz,
            })
            .collect()
    }

    fn blobs_of(pts: &[LidarReturn]) -> Vec<LidarBlob> {
        let refs: Vec<&LidarReturn> = pts.iter().collect();
        lidar_blobs(&refs, BLOB_LINK_M, BLOB_MIN_RETURNS)
    }

    #[test]
    fn a_queue_in_one_image_region_splits_into_its_vehicles() {
        // the demo's queue: truck at 30 m, car at 21.5 m, van at 14.5 m, 2.4 m gaps
        let mut pts = faces(30.0, -5.25, 8.0, 2.5, 3.2, 0.3);
        pts.extend(faces(21.5, -5.25, 4.2, 1.8, 1.5, 0.3));
        pts.extend(faces(14.5, -5.25, 5.0, 2.0, 2.1, 0.3));
        // a few stray returns do not make a road user
        pts.extend(faces(40.0, 0.0, 0.1, 0.1, 0.7, 0.3));
        let b = blobs_of(&pts);
        assert_eq!(b.len(), 3, "{b:?}");
        let mut xs: Vec<f64> = b.iter().map(|b| b.extent[0]).collect();
        xs.sort_by(f64::total_cmp);
        assert!(
            (xs[0] - 12.0).abs() < 0.01 && (xs[1] - 19.4).abs() < 0.01,
            "{xs:?}"
        );
        assert!((xs[2] - 26.0).abs() < 0.01, "{xs:?}");
        let classes: Vec<Option<ObjectClass>> = b.iter().map(|b| size_class(b, GROUND_Z)).collect();
        assert!(classes.contains(&Some(ObjectClass::Truck)), "{classes:?}");
        assert!(classes.contains(&Some(ObjectClass::Van)), "{classes:?}");
        assert!(classes.contains(&Some(ObjectClass::Car)), "{classes:?}");
        // one vehicle's L of returns is one blob
        assert_eq!(blobs_of(&faces(30.0, -5.25, 8.0, 2.5, 3.2, 0.3)).len(), 1);
    }

    #[test]
    fn size_class_tells_a_square_van_from_a_cyclist_and_leaves_people_alone() {
        let blob = |extent: [f64; 6]| LidarBlob {
            returns: 50,
            xy_m: [extent[0], extent[1]],
            extent,
            body: [extent[0], extent[1], extent[3], extent[4]],
        };
        let z = |h: f64| GROUND_Z + h;
        // a van seen square from behind: 2 m across, 2.1 m high (the image calls it a bicycle)
        let van = blob([20.0, -2.75, z(0.35), 20.1, -0.75, z(2.1)]);
        assert_eq!(size_class(&van, GROUND_Z), Some(ObjectClass::Van));
        // a car from behind is only 1.8 m across and 1.5 m high: the size does not say
        let car_rear = blob([20.0, -2.65, z(0.35), 20.1, -0.85, z(1.5)]);
        assert_eq!(size_class(&car_rear, GROUND_Z), None);
        // a car's side and rear
        let car = blob([20.0, -2.65, z(0.35), 24.2, -0.85, z(1.5)]);
        assert_eq!(size_class(&car, GROUND_Z), Some(ObjectClass::Car));
        // a truck whose top the LiDAR's highest beam cuts at 2.5 m
        let truck = blob([26.0, -6.5, z(0.35), 34.0, -4.0, z(2.5)]);
        assert_eq!(size_class(&truck, GROUND_Z), Some(ObjectClass::Truck));
        // a cyclist along the road (1.8 m) and a pedestrian are not vehicle-sized
        let cyclist = blob([14.0, 8.0, z(0.35), 15.8, 8.6, z(1.7)]);
        assert_eq!(size_class(&cyclist, GROUND_Z), None);
        let person = blob([14.0, 8.0, z(0.35), 14.6, 8.6, z(1.75)]);
        assert_eq!(size_class(&person, GROUND_Z), None);
        // a low return (a kerb, a bag) is nothing
        let low = blob([14.0, 8.0, z(0.35), 17.0, 8.6, z(0.8)]);
        assert_eq!(size_class(&low, GROUND_Z), None);
    }

    #[test]
    fn low_returns_about_a_pedestrian_s_feet_do_not_make_a_vehicle() {
        // a person 2 m tall, and returns 0.4 m above the road linked to them over
        // 1.7 m x 1.6 m about their feet (the road's own texture, a low kerb)
        let mut pts = faces(14.0, 2.0, 0.6, 0.6, 2.0, 0.1);
        let mut x = 13.2;
        while x <= 14.9 {
            let mut y = 1.2;
            while y <= 2.8 {
                pts.push(LidarReturn {
                    u: 0.0,
                    v: 0.0,
                    xyz: [x, y, GROUND_Z + 0.4],
                });
                y += 0.2;
            }
            x += 0.2;
        }
        let blobs = blobs_of(&pts);
        assert_eq!(blobs.len(), 1);
        let e = blobs[0].extent;
        assert!(e[3] - e[0] >= 1.55 && e[5] - GROUND_Z >= 1.9, "{e:?}");
        // the body (the upper half of the returns) is the person's 0.6 m
        assert_eq!(size_class(&blobs[0], GROUND_Z), None);
        // a van's body is as long as its returns
        let van = blobs_of(&faces(20.0, -2.0, 5.0, 2.0, 2.1, 0.1));
        assert_eq!(size_class(&van[0], GROUND_Z), Some(ObjectClass::Van));
    }

    #[test]
    fn covered_is_the_share_of_the_first_box_inside_the_second() {
        let a = BoxXyxy::new(0.0, 0.0, 10.0, 10.0);
        let b = BoxXyxy::new(5.0, 0.0, 40.0, 20.0);
        assert!((covered(&a, &b) - 0.5).abs() < 1e-12);
        assert!((covered(&b, &a) - 50.0 / 700.0).abs() < 1e-12);
    }
}
