//! Detection evaluation the way the field measures it: COCO (pycocotools' `COCOeval`), PASCAL
//! VOC (py-faster-rcnn's `voc_eval`, 11-point VOC2007 and all-point VOC2010+) and KITTI
//! (R11 and R40 with the Easy/Moderate/Hard rules); AP per class and mAP (the paper's Eq. 29),
//! and curves (precision–recall, sensitivity against false positives per frame, AP against the
//! IoU threshold) as CSV and PNG.
//!
//! Inputs are COCO JSON files (ground truth with `images`, `categories`, `annotations`;
//! detections as a results list) or KITTI label folders. This module only reads files and
//! computes numbers; the command line lives in the engine.

pub mod coco;
pub mod curves;
pub mod kitti;
pub mod voc;

use crate::boxes::BoxXyxy;
use serde::Deserialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors from reading evaluation inputs or writing curves.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum EvalError {
    /// A file could not be read or written.
    #[error("cannot access `{path}`: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A JSON file is malformed or lacks a field.
    #[error("`{path}` line {line} column {column}: {msg}")]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What serde said was expected.
        msg: String,
    },
    /// A value is well-formed JSON but not acceptable.
    #[error("`{path}`: {what}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where (array index or line).
        what: String,
    },
    /// A detection refers to an image the ground truth does not have.
    #[error("`{path}`: detection {index} refers to image `{image_id}`, which is not in the ground truth")]
    UnknownImage {
        /// The detections file.
        path: PathBuf,
        /// 0-based index of the detection in the file.
        index: usize,
        /// The unknown image id.
        image_id: i64,
    },
    /// A KITTI label line cannot be read.
    #[error("`{path}` line {line}: {what}")]
    KittiLine {
        /// The label file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What was expected.
        what: String,
    },
    /// The PNG encoder failed.
    #[error("cannot write plot `{path}`: {msg}")]
    Plot {
        /// The output file.
        path: PathBuf,
        /// The cause.
        msg: String,
    },
}

/// One ground-truth box (COCO annotation).
#[derive(Debug, Clone, PartialEq)]
pub struct GtBox {
    /// Annotation id.
    pub id: i64,
    /// Image id.
    pub image_id: i64,
    /// Category id.
    pub category_id: i64,
    /// Box corners (`[x, y, x + w, y + h]`).
    pub bbox: BoxXyxy,
    /// The `area` field (COCO uses it for the area ranges); `w·h` when absent.
    pub area: f64,
    /// COCO `iscrowd`: may match several detections, IoU is intersection over detection area.
    pub iscrowd: bool,
    /// VOC `difficult` (also set by `iscrowd` for the VOC protocol): neither TP nor FP.
    pub difficult: bool,
}

/// One detection (COCO results entry).
#[derive(Debug, Clone, PartialEq)]
pub struct DetBox {
    /// Image id.
    pub image_id: i64,
    /// Category id.
    pub category_id: i64,
    /// Box corners.
    pub bbox: BoxXyxy,
    /// Confidence.
    pub score: f64,
}

/// Ground truth of a COCO-style data set.
#[derive(Debug, Clone, Default)]
pub struct GroundTruth {
    /// Image ids in file order.
    pub images: Vec<i64>,
    /// Categories `(id, name)` in file order.
    pub categories: Vec<(i64, String)>,
    /// Annotations in file order.
    pub boxes: Vec<GtBox>,
}

impl GroundTruth {
    /// Name of a category id, or the id as text.
    pub fn category_name(&self, id: i64) -> String {
        self.categories
            .iter()
            .find(|(c, _)| *c == id)
            .map(|(_, n)| n.clone())
            .unwrap_or_else(|| id.to_string())
    }
}

#[derive(Deserialize)]
struct JImage {
    id: i64,
}

#[derive(Deserialize)]
struct JCategory {
    id: i64,
    #[serde(default)]
    name: Option<String>,
}

#[derive(Deserialize)]
struct JAnn {
    id: i64,
    image_id: i64,
    category_id: i64,
    bbox: [f64; 4],
    #[serde(default)]
    area: Option<f64>,
    #[serde(default)]
    iscrowd: Option<serde_json::Value>,
    #[serde(default)]
    difficult: Option<serde_json::Value>,
}

#[derive(Deserialize)]
struct JGt {
    images: Vec<JImage>,
    #[serde(default)]
    categories: Vec<JCategory>,
    annotations: Vec<JAnn>,
}

#[derive(Deserialize)]
struct JDet {
    image_id: i64,
    category_id: i64,
    bbox: [f64; 4],
    score: f64,
}

fn truthy(v: &Option<serde_json::Value>) -> bool {
    match v {
        None | Some(serde_json::Value::Null) => false,
        Some(serde_json::Value::Bool(b)) => *b,
        Some(serde_json::Value::Number(n)) => n.as_f64().is_some_and(|x| x != 0.0),
        Some(_) => true,
    }
}

fn read(path: &Path) -> Result<String, EvalError> {
    std::fs::read_to_string(path).map_err(|source| EvalError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn json_err(path: &Path, e: serde_json::Error) -> EvalError {
    EvalError::Json {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        msg: e.to_string(),
    }
}

fn check_box(path: &Path, what: &str, i: usize, b: &[f64; 4]) -> Result<(), EvalError> {
    if b.iter().any(|v| !v.is_finite()) || b[2] < 0.0 || b[3] < 0.0 {
        return Err(EvalError::Invalid {
            path: path.to_path_buf(),
            what: format!(
                "{what} {i}: `bbox` {b:?} must be four finite numbers `[x, y, w, h]` with w, h >= 0"
            ),
        });
    }
    Ok(())
}

/// Parses COCO ground truth JSON text (`path` is used in messages only).
pub fn parse_coco_gt(text: &str, path: &Path) -> Result<GroundTruth, EvalError> {
    let j: JGt = serde_json::from_str(text).map_err(|e| json_err(path, e))?;
    let mut boxes = Vec::with_capacity(j.annotations.len());
    for (i, a) in j.annotations.iter().enumerate() {
        check_box(path, "annotation", i, &a.bbox)?;
        let [x, y, w, h] = a.bbox;
        let iscrowd = truthy(&a.iscrowd);
        boxes.push(GtBox {
            id: a.id,
            image_id: a.image_id,
            category_id: a.category_id,
            bbox: BoxXyxy::from_xywh(x, y, w, h),
            area: a.area.unwrap_or(w * h),
            iscrowd,
            difficult: iscrowd || truthy(&a.difficult),
        });
    }
    Ok(GroundTruth {
        images: j.images.iter().map(|i| i.id).collect(),
        categories: j
            .categories
            .into_iter()
            .map(|c| (c.id, c.name.unwrap_or_else(|| c.id.to_string())))
            .collect(),
        boxes,
    })
}

/// Reads a COCO ground truth JSON file.
pub fn load_coco_gt(path: &Path) -> Result<GroundTruth, EvalError> {
    parse_coco_gt(&read(path)?, path)
}

/// Parses a COCO results list; every image id must be in `gt` (as `COCO.loadRes` demands).
pub fn parse_coco_dets(
    text: &str,
    path: &Path,
    gt: &GroundTruth,
) -> Result<Vec<DetBox>, EvalError> {
    let j: Vec<JDet> = serde_json::from_str(text).map_err(|e| json_err(path, e))?;
    let known: std::collections::HashSet<i64> = gt.images.iter().copied().collect();
    let mut out = Vec::with_capacity(j.len());
    for (i, d) in j.iter().enumerate() {
        check_box(path, "detection", i, &d.bbox)?;
        if !d.score.is_finite() {
            return Err(EvalError::Invalid {
                path: path.to_path_buf(),
                what: format!("detection {i}: `score` must be a finite number"),
            });
        }
        if !known.contains(&d.image_id) {
            return Err(EvalError::UnknownImage {
                path: path.to_path_buf(),
                index: i,
                image_id: d.image_id,
            });
        }
        let [x, y, w, h] = d.bbox;
        out.push(DetBox {
            image_id: d.image_id,
            category_id: d.category_id,
            bbox: BoxXyxy::from_xywh(x, y, w, h),
            score: d.score,
        });
    }
    Ok(out)
}

/// Reads a COCO results JSON file.
pub fn load_coco_dets(path: &Path, gt: &GroundTruth) -> Result<Vec<DetBox>, EvalError> {
    parse_coco_dets(&read(path)?, path, gt)
}

/// Indices of items grouped by `(image_id, category_id)`, each group in input order.
pub(crate) fn group_by<T>(
    items: &[T],
    key: impl Fn(&T) -> (i64, i64),
) -> HashMap<(i64, i64), Vec<usize>> {
    let mut m: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, it) in items.iter().enumerate() {
        m.entry(key(it)).or_default().push(i);
    }
    m
}

/// Stable order of indices by descending score (numpy `argsort(-s, kind='mergesort')`).
pub(crate) fn stable_desc(idx: &mut [usize], score: impl Fn(usize) -> f64) {
    idx.sort_by(|&a, &b| score(b).total_cmp(&score(a)));
}

/// Mean AP over classes that have one (Eq. 29: `mAP = 1/N Σ AP_i`); `None` when none has.
pub fn mean_ap(aps: &[Option<f64>]) -> Option<f64> {
    let v: Vec<f64> = aps.iter().flatten().copied().collect();
    if v.is_empty() {
        None
    } else {
        Some(v.iter().sum::<f64>() / v.len() as f64)
    }
}
