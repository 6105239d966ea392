//! `roadctx fuse boxes IN.json --method iou|nms|soft-nms|wbf`: late fusion of the boxes of
//! several detectors (or sensor branches) through `roadctx_fusion::boxes`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use roadctx_fusion::boxes::{
    iou, suppress, weighted_boxes_fusion, BoxXyxy, FusionInput, IouConvention, ScoredBox,
    Suppression, WbfConf, WbfParams,
};
use serde::Deserialize;
use serde_json::json;

/// Fuse (or compare) the boxes of several models, as the `ensemble-boxes` package does.
///
/// The input is one JSON object holding the arguments `ensemble-boxes` takes:
/// `{"boxes": [[[x1, y1, x2, y2], …], …], "scores": [[s, …], …], "labels": [[l, …], …],
/// "weights": [w, …]}` — one list per model, one entry per box; coordinates normalised to
/// [0, 1] (clipped there unless `--no-clip`; corners put in order), labels integers,
/// `weights` optional (one per model, > 0; all 1 when absent or `null`).
///
/// The output (stdout, or `-o FILE`) is JSON. `nms`, `soft-nms` and `wbf` print
/// `{"method", "boxes", "scores", "labels"}`, the three arrays `ensemble-boxes` returns, in its
/// order: NMS and Soft-NMS label by label (ascending), each in selection order, with the
/// weighted (`score · w_m / Σw` when weights are given), undecayed scores; WBF by fused score,
/// descending. `iou` prints `{"method", "convention", "index", "iou"}`: every box of every
/// model in input order (`index` holds `[model, box]`) and the matrix of their IoUs, of the
/// boxes as given (corners ordered, not clipped). Defaults are those of `ensemble-boxes`.
#[derive(clap::Args)]
pub struct Args {
    /// Input JSON (see above); `-` reads stdin.
    input: PathBuf,
    /// What to compute.
    #[arg(long, value_enum)]
    method: BoxMethod,
    /// IoU threshold: a box is suppressed (NMS) or decayed (linear Soft-NMS) when its IoU
    /// with a kept box is above it; a box joins a WBF cluster when its IoU with the fused box
    /// is above it. Default 0.5 (NMS, Soft-NMS) or 0.55 (WBF).
    #[arg(long)]
    iou_thr: Option<f64>,
    /// Soft-NMS decay.
    #[arg(long, value_enum, default_value_t = SoftKind::Gaussian)]
    soft: SoftKind,
    /// Gaussian Soft-NMS: scores decay by `exp(-IoU² / sigma)`.
    #[arg(long, default_value_t = 0.5)]
    sigma: f64,
    /// Soft-NMS: keep boxes whose decayed score is above this.
    #[arg(long, default_value_t = 0.001)]
    thresh: f64,
    /// WBF: skip boxes whose score is below this.
    #[arg(long, default_value_t = 0.0)]
    skip_box_thr: f64,
    /// WBF: how a fused box's confidence is computed (`ensemble-boxes`' `conf_type`).
    #[arg(long, value_enum, default_value_t = ConfType::Avg)]
    conf_type: ConfType,
    /// WBF with `avg`: let the confidence exceed 1 (rescale by the cluster's box count).
    #[arg(long)]
    allows_overflow: bool,
    /// IoU convention of `--method iou` (`coco` is continuous, as `ensemble-boxes`; `voc`
    /// counts pixels inclusively).
    #[arg(long, value_enum, default_value_t = Convention::Coco)]
    convention: Convention,
    /// Keep coordinates outside [0, 1] (boxes in pixels) instead of clipping them.
    #[arg(long)]
    no_clip: bool,
    /// Write the JSON here instead of stdout.
    #[arg(short = 'o', long)]
    output: Option<PathBuf>,
}

/// The operations.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BoxMethod {
    /// The IoU matrix of all boxes.
    Iou,
    /// Hard non-maximum suppression.
    Nms,
    /// Soft-NMS (`--soft linear|gaussian`).
    SoftNms,
    /// Weighted boxes fusion.
    Wbf,
}

/// Soft-NMS decay functions.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum SoftKind {
    /// Scores decay by `1 - IoU` where `IoU > iou_thr` (`ensemble-boxes` method 1).
    Linear,
    /// Scores decay by `exp(-IoU² / sigma)` (`ensemble-boxes` method 2).
    Gaussian,
}

/// WBF confidence rules, named as `ensemble-boxes` names them.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ConfType {
    /// `avg`.
    Avg,
    /// `max`.
    Max,
    /// `box_and_model_avg`.
    BoxAndModelAvg,
    /// `absent_model_aware_avg`.
    AbsentModelAwareAvg,
}

/// IoU conventions.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Convention {
    /// Continuous coordinates (COCO, `ensemble-boxes`).
    Coco,
    /// Pixel-inclusive widths (PASCAL VOC devkit).
    Voc,
    /// Continuous coordinates (KITTI).
    Kitti,
}

/// The input file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxesFile {
    boxes: Vec<Vec<[f64; 4]>>,
    scores: Vec<Vec<f64>>,
    labels: Vec<Vec<f64>>,
    #[serde(default)]
    weights: Option<Vec<f64>>,
}

/// Reads and checks the input: one score and one integer label per box, one weight per model.
fn read_input(path: &Path, clip_unit: bool) -> anyhow::Result<FusionInput> {
    let name = path.display();
    let text = if path.as_os_str() == "-" {
        std::io::read_to_string(std::io::stdin()).context("cannot read stdin")?
    } else {
        std::fs::read_to_string(path).with_context(|| format!("cannot read `{name}`"))?
    };
    let f: BoxesFile = serde_json::from_str(&text).with_context(|| {
        format!(
            "`{name}`: expected {{\"boxes\": [[[x1, y1, x2, y2], …], …], \"scores\": [[…], …], \
             \"labels\": [[…], …], \"weights\": […]}}"
        )
    })?;
    if f.scores.len() != f.boxes.len() || f.labels.len() != f.boxes.len() {
        bail!(
            "`{name}`: {} box lists, {} score lists and {} label lists; expected one of each per model",
            f.boxes.len(),
            f.scores.len(),
            f.labels.len()
        );
    }
    let mut models = Vec::with_capacity(f.boxes.len());
    for (m, ((boxes, scores), labels)) in f.boxes.iter().zip(&f.scores).zip(&f.labels).enumerate() {
        if scores.len() != boxes.len() || labels.len() != boxes.len() {
            bail!(
                "`{name}`: model {m} has {} boxes, {} scores and {} labels; expected one score and one label per box",
                boxes.len(),
                scores.len(),
                labels.len()
            );
        }
        let mut v = Vec::with_capacity(boxes.len());
        for (i, (b, (&score, &label))) in boxes.iter().zip(scores.iter().zip(labels)).enumerate() {
            if label.fract() != 0.0 || label.abs() > 2f64.powi(53) {
                bail!("`{name}`: label {label} of box {i} of model {m}; expected an integer");
            }
            v.push(ScoredBox {
                bbox: BoxXyxy::new(b[0], b[1], b[2], b[3]),
                score,
                label: label as i64,
            });
        }
        models.push(v);
    }
    if let Some(w) = &f.weights {
        if w.len() != models.len() {
            bail!(
                "`{name}`: {} weights for {} models; expected one weight per model",
                w.len(),
                models.len()
            );
        }
    }
    Ok(FusionInput {
        models,
        weights: f.weights,
        clip_unit,
    })
}

fn boxes_json(method: &str, boxes: &[ScoredBox]) -> serde_json::Value {
    let coords: Vec<[f64; 4]> = boxes
        .iter()
        .map(|b| [b.bbox.x1, b.bbox.y1, b.bbox.x2, b.bbox.y2])
        .collect();
    let scores: Vec<f64> = boxes.iter().map(|b| b.score).collect();
    let labels: Vec<i64> = boxes.iter().map(|b| b.label).collect();
    json!({"method": method, "boxes": coords, "scores": scores, "labels": labels})
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let input = read_input(&a.input, !a.no_clip)?;
    let thr = a.iou_thr.unwrap_or(if a.method == BoxMethod::Wbf {
        0.55
    } else {
        0.5
    });
    let doc = match a.method {
        BoxMethod::Iou => {
            let conv = match a.convention {
                Convention::Coco => IouConvention::Coco,
                Convention::Voc => IouConvention::Voc,
                Convention::Kitti => IouConvention::Kitti,
            };
            let all: Vec<(usize, usize, BoxXyxy)> = input
                .models
                .iter()
                .enumerate()
                .flat_map(|(m, v)| v.iter().enumerate().map(move |(i, b)| (m, i, b.bbox)))
                .collect();
            let matrix: Vec<Vec<f64>> = all
                .iter()
                .map(|(_, _, x)| all.iter().map(|(_, _, y)| iou(x, y, conv)).collect())
                .collect();
            let index: Vec<[usize; 2]> = all.iter().map(|&(m, i, _)| [m, i]).collect();
            let convention = match a.convention {
                Convention::Coco => "coco",
                Convention::Voc => "voc",
                Convention::Kitti => "kitti",
            };
            json!({"method": "iou", "convention": convention, "index": index, "iou": matrix})
        }
        BoxMethod::Nms => boxes_json("nms", &suppress(&input, Suppression::Nms { iou_thr: thr })?),
        BoxMethod::SoftNms => {
            let s = match a.soft {
                SoftKind::Linear => Suppression::SoftLinear {
                    iou_thr: thr,
                    score_thr: a.thresh,
                },
                SoftKind::Gaussian => Suppression::SoftGaussian {
                    sigma: a.sigma,
                    score_thr: a.thresh,
                },
            };
            boxes_json("soft-nms", &suppress(&input, s)?)
        }
        BoxMethod::Wbf => {
            let conf = match a.conf_type {
                ConfType::Avg => WbfConf::Avg,
                ConfType::Max => WbfConf::Max,
                ConfType::BoxAndModelAvg => WbfConf::BoxAndModelAvg,
                ConfType::AbsentModelAwareAvg => WbfConf::AbsentModelAwareAvg,
            };
            let p = WbfParams {
                iou_thr: thr,
                skip_box_thr: a.skip_box_thr,
                conf,
                allows_overflow: a.allows_overflow,
            };
            boxes_json("wbf", &weighted_boxes_fusion(&input, &p)?)
        }
    };
    let text = serde_json::to_string_pretty(&doc)?;
    match &a.output {
        Some(p) => std::fs::write(p, text + "\n")
            .with_context(|| format!("cannot write `{}`", p.display()))?,
        None => println!("{text}"),
    }
    Ok(0)
}
