//! Live perception (`[sensors]`): the daemon watches a folder that the unit's sensor drivers
//! write frames to, in the scene layout (`docs/scene-layout.md`), and runs each frame through
//! the fusion pipeline ([`crate::flow::perceive::Perceiver`], the path `roadctx run` takes)
//! as soon as its files are there; the records go to the worker like records from TCP or
//! MQTT: stored, evaluated by the rules, their events stored and published.
//!
//! - The folder's `scene.json` (sizes, site, start time, frame period) and
//!   `calib/000000.txt` are read once they exist; `gps.nmea` is read again as it grows.
//! - Frames are taken in index order, starting at the lowest index present. A frame is
//!   complete when its camera (`image_2`), LiDAR (`velodyne`), radar and thermal files
//!   exist (`image_3`, `audio` are used when there). A driver writes each file under another
//!   name and renames it into place, so a file that exists is whole.
//! - A frame still incomplete `wait_ms` after its first file appeared (or after a later
//!   frame did) is skipped: counted in `roadctx_sensor_frames_skipped_total` and per missing
//!   modality in `roadctx_sensor_missing_total`.
//! - A perceived frame's files are deleted unless `keep_frames`; its left camera image is
//!   kept as the unit's last frame (`last-frame.png` beside the store) with its boxes in
//!   `last-frame.json`.
//! - A frame the pipeline fails on (a malformed file) is logged, counted as skipped, and the
//!   next is taken.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::Arc;
use std::time::{Duration, Instant};

use roadctx_fusion::pipeline::PipelineConfig;

use super::config::SensorsSection;
use super::metrics::Metrics;
use super::Msg;
use crate::flow::perceive::Perceiver;

/// The per-frame folders a frame needs, in the order of `roadctx_sensor_missing_total`.
pub const REQUIRED: [(&str, &str); 4] = [
    ("image_2", "png"),
    ("velodyne", "bin"),
    ("radar", "png"),
    ("thermal", "png"),
];

/// Per-frame folders used when there (and deleted with the frame).
const OPTIONAL: [(&str, &str); 4] = [
    ("image_3", "png"),
    ("audio", "wav"),
    ("label_2", "txt"),
    ("calib", "txt"),
];

fn frame_file(dir: &Path, sub: &str, i: usize, ext: &str) -> PathBuf {
    dir.join(sub).join(format!("{i:06}.{ext}"))
}

/// The indexes of the frames with at least one file, from the camera, LiDAR, radar and
/// thermal folders, lowest first.
fn indexes(dir: &Path) -> Vec<usize> {
    let mut out = Vec::new();
    for (sub, ext) in REQUIRED {
        let Ok(rd) = std::fs::read_dir(dir.join(sub)) else {
            continue;
        };
        for e in rd.flatten() {
            let name = e.file_name();
            let Some(name) = name.to_str() else { continue };
            let Some(stem) = name.strip_suffix(ext).and_then(|s| s.strip_suffix('.')) else {
                continue;
            };
            if stem.len() == 6 {
                if let Ok(i) = stem.parse::<usize>() {
                    out.push(i);
                }
            }
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// Where the daemon keeps the last perceived frame: beside the store.
pub fn last_frame_paths(store: &Path) -> (PathBuf, PathBuf) {
    let with = |ext: &str| {
        let mut p = store.as_os_str().to_owned();
        p.push(ext);
        PathBuf::from(p)
    };
    (with(".last-frame.png"), with(".last-frame.json"))
}

/// Runs until `stop`: opens the folder once it is there, then perceives frame after frame.
/// The tracker assigns the lanes of `site` (the rules' site file), else of the folder's
/// `site.geojson` when there, else none.
pub fn run(
    cfg: SensorsSection,
    site: Option<PathBuf>,
    store_path: PathBuf,
    tx: SyncSender<Msg>,
    metrics: Arc<Metrics>,
    stop: Arc<AtomicBool>,
) {
    let poll = Duration::from_millis(cfg.poll_ms.max(1));
    let mut pc = PipelineConfig {
        live: true,
        camera_detector: cfg.camera_detector,
        ..PipelineConfig::default()
    };
    if let Some(m) = &cfg.onnx_model {
        pc.onnx_model = m.clone();
    }
    // the folder, once its manifest and calibration are there
    let mut logged: Option<String> = None;
    let mut perceiver = loop {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        if cfg.dir.join("scene.json").is_file() && cfg.dir.join("calib/000000.txt").is_file() {
            let site = site
                .clone()
                .or_else(|| Some(cfg.dir.join("site.geojson")).filter(|p| p.is_file()));
            match Perceiver::open(&cfg.dir, pc.clone(), Some(&cfg.unit), site.as_deref()) {
                Ok(p) => break p,
                Err(e) => {
                    let msg = e.to_string();
                    if logged.as_deref() != Some(msg.as_str()) {
                        tracing::warn!(
                            "roadctx serve: sensors `{}`: {msg}; trying again",
                            cfg.dir.display()
                        );
                        logged = Some(msg);
                    }
                }
            }
        }
        std::thread::sleep(poll.max(Duration::from_millis(100)));
    };
    tracing::info!(
        "roadctx serve: sensors `{}`: perceiving frames as unit `{}`",
        cfg.dir.display(),
        cfg.unit
    );
    let wait = Duration::from_millis(cfg.wait_ms);
    let (png_out, json_out) = last_frame_paths(&store_path);
    let mut next: Option<usize> = None;
    // when the frame `next` was first seen incomplete
    let mut waiting_since: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        let Some(i) = next.or_else(|| indexes(&cfg.dir).first().copied()) else {
            std::thread::sleep(poll);
            continue;
        };
        next = Some(i);
        let missing: Vec<&str> = REQUIRED
            .iter()
            .filter(|(sub, ext)| !frame_file(&cfg.dir, sub, i, ext).is_file())
            .map(|(sub, _)| *sub)
            .collect();
        if !missing.is_empty() {
            let any_of_it = missing.len() < REQUIRED.len();
            let later = || indexes(&cfg.dir).iter().any(|&j| j > i);
            if any_of_it || later() {
                let since = *waiting_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= wait {
                    metrics.sensor_skipped.inc_by(1);
                    for (k, (sub, _)) in REQUIRED.iter().enumerate() {
                        if missing.contains(sub) {
                            metrics.sensor_missing[k].inc_by(1);
                        }
                    }
                    tracing::warn!(
                        "roadctx serve: sensors: frame {i:06} skipped after {} ms: no {}",
                        cfg.wait_ms,
                        missing.join(", ")
                    );
                    remove_frame(&cfg, i, None);
                    next = Some(i + 1);
                    waiting_since = None;
                    continue;
                }
            }
            std::thread::sleep(poll);
            continue;
        }
        waiting_since = None;
        let t0 = Instant::now();
        match perceiver.frame(i) {
            Ok(p) => {
                let n = p.records.len();
                let boxes: Vec<_> = p
                    .result
                    .fused
                    .objects
                    .iter()
                    .map(|o| {
                        serde_json::json!({
                            "object": o.id,
                            "class": o.class,
                            "bbox": [o.bbox.x1, o.bbox.y1, o.bbox.x2, o.bbox.y2],
                        })
                    })
                    .collect();
                let msg = Msg::Records {
                    records: p.records,
                    ack: None,
                    tcp: None,
                };
                let perceived = t0.elapsed();
                if tx.send(msg).is_err() {
                    return;
                }
                let latency = t0.elapsed();
                metrics.perception_latency.observe(latency);
                tracing::debug!(
                    frame = i,
                    context = %p.result.estimate.label(),
                    objects = n,
                    perceive_ms = perceived.as_secs_f64() * 1e3,
                    handoff_ms = (latency - perceived).as_secs_f64() * 1e3,
                    "frame perceived"
                );
                metrics.sensor_frames.inc_by(1);
                metrics.sensor_records.inc_by(n as u64);
                let meta = serde_json::json!({
                    "frame": i,
                    "context": p.result.estimate.label(),
                    "objects": boxes,
                });
                remove_frame(&cfg, i, Some((&png_out, &json_out, &meta)));
            }
            Err(e) => {
                metrics.sensor_skipped.inc_by(1);
                tracing::warn!("roadctx serve: sensors: frame {i:06} skipped: {e}");
                remove_frame(&cfg, i, None);
            }
        }
        next = Some(i + 1);
    }
}

/// Deletes frame `i`'s files (unless `keep_frames`); `last`: keep its left image (moved,
/// or copied when the files stay) and boxes as the unit's last frame.
fn remove_frame(
    cfg: &SensorsSection,
    i: usize,
    last: Option<(&PathBuf, &PathBuf, &serde_json::Value)>,
) {
    if let Some((png, json, meta)) = last {
        let left = frame_file(&cfg.dir, "image_2", i, "png");
        let kept = if cfg.keep_frames {
            std::fs::copy(&left, png).map(|_| ())
        } else {
            std::fs::rename(&left, png).or_else(|_| std::fs::copy(&left, png).map(|_| ()))
        };
        if kept.is_ok() {
            let _ = std::fs::write(json, meta.to_string());
        }
    }
    if cfg.keep_frames {
        return;
    }
    for (sub, ext) in REQUIRED.iter().chain(OPTIONAL.iter()) {
        // the calibration of frame 0 is what the folder is opened with
        if *sub == "calib" && i == 0 {
            continue;
        }
        let _ = std::fs::remove_file(frame_file(&cfg.dir, sub, i, ext));
    }
}
