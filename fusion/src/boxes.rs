//! Box geometry and late fusion of detections: IoU (the paper's Eq. 17) under the VOC, COCO
//! and KITTI conventions, NMS, Soft-NMS (linear and Gaussian) and weighted boxes fusion (WBF).
//!
//! The fusion functions follow the `ensemble-boxes` 1.0.9 package (ZFTurbo, Solovyev et al.
//! 2021) operation for operation, including its float32 accumulation in WBF, so the values can
//! be checked against it (`fusion/tests/fixtures/boxes/make_boxes.py`). They work on any
//! coordinate unit; `ensemble-boxes` clips to `[0, 1]`, which [`FusionInput::clip_unit`]
//! reproduces. On exact score ties this module keeps input order (a stable sort), where
//! `ensemble-boxes` uses numpy's unstable `argsort` and its order is unspecified.

use thiserror::Error;

/// Errors from box fusion.
#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum BoxError {
    /// A coordinate or score is NaN or infinite.
    #[error("box {index} of model {model} has a non-finite coordinate or score")]
    NonFinite {
        /// Model (detector or branch) index.
        model: usize,
        /// Box index within that model.
        index: usize,
    },
    /// The number of weights does not match the number of models.
    #[error("got {weights} weights for {models} models; expected one weight per model")]
    WeightCount {
        /// Number of weights given.
        weights: usize,
        /// Number of models given.
        models: usize,
    },
    /// A weight is negative, zero or not finite, or a threshold is outside its range.
    #[error("parameter `{name}` = {value} is out of range; expected {expected}")]
    Parameter {
        /// Parameter name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
}

/// An axis-aligned box by its corners, `x1 <= x2`, `y1 <= y2`, in any unit (pixels or normalised).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoxXyxy {
    /// Left edge.
    pub x1: f64,
    /// Top edge.
    pub y1: f64,
    /// Right edge.
    pub x2: f64,
    /// Bottom edge.
    pub y2: f64,
}

impl BoxXyxy {
    /// Makes a box from its corners, ordering them so that `x1 <= x2` and `y1 <= y2`.
    pub fn new(x1: f64, y1: f64, x2: f64, y2: f64) -> Self {
        Self {
            x1: x1.min(x2),
            y1: y1.min(y2),
            x2: x1.max(x2),
            y2: y1.max(y2),
        }
    }

    /// Makes a box from COCO's `[x, y, width, height]`.
    pub fn from_xywh(x: f64, y: f64, w: f64, h: f64) -> Self {
        Self {
            x1: x,
            y1: y,
            x2: x + w,
            y2: y + h,
        }
    }

    /// Width under a convention (VOC adds one pixel).
    pub fn width(&self, conv: IouConvention) -> f64 {
        self.x2 - self.x1 + conv.pixel_offset()
    }

    /// Height under a convention (VOC adds one pixel).
    pub fn height(&self, conv: IouConvention) -> f64 {
        self.y2 - self.y1 + conv.pixel_offset()
    }

    /// Area under a convention.
    pub fn area(&self, conv: IouConvention) -> f64 {
        self.width(conv) * self.height(conv)
    }

    fn is_finite(&self) -> bool {
        self.x1.is_finite() && self.y1.is_finite() && self.x2.is_finite() && self.y2.is_finite()
    }
}

/// How IoU is computed and compared with a threshold, as the three reference toolkits do it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IouConvention {
    /// COCO (`maskUtils.iou`) and `ensemble-boxes`: continuous coordinates, a match needs `iou >= t`.
    #[default]
    Coco,
    /// PASCAL VOC devkit / py-faster-rcnn: pixel-inclusive (`w = x2 - x1 + 1`), a match needs `iou > t`.
    Voc,
    /// KITTI `image_box_overlap`: continuous coordinates, a match needs `iou > t`.
    Kitti,
}

impl IouConvention {
    /// The continuous-coordinate convention by its geometric name (same as [`IouConvention::Coco`]).
    #[allow(non_upper_case_globals)]
    pub const Continuous: IouConvention = IouConvention::Coco;

    fn pixel_offset(self) -> f64 {
        match self {
            IouConvention::Voc => 1.0,
            IouConvention::Coco | IouConvention::Kitti => 0.0,
        }
    }

    /// Whether an IoU value counts as a match at threshold `t` under this convention.
    pub fn matches(self, iou: f64, t: f64) -> bool {
        match self {
            IouConvention::Coco => iou >= t,
            IouConvention::Voc | IouConvention::Kitti => iou > t,
        }
    }
}

/// Intersection over union (Eq. 17): area of the intersection over area of the union.
/// Returns 0 for disjoint boxes and for a zero-area union.
pub fn iou(a: &BoxXyxy, b: &BoxXyxy, conv: IouConvention) -> f64 {
    let off = conv.pixel_offset();
    let iw = (a.x2.min(b.x2) - a.x1.max(b.x1) + off).max(0.0);
    let ih = (a.y2.min(b.y2) - a.y1.max(b.y1) + off).max(0.0);
    let inter = iw * ih;
    let union = a.area(conv) + b.area(conv) - inter;
    if union <= 0.0 {
        0.0
    } else {
        inter / union
    }
}

/// One scored, labelled box: the unit that box fusion works on.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScoredBox {
    /// The box.
    pub bbox: BoxXyxy,
    /// Confidence score.
    pub score: f64,
    /// Class label (any integer id).
    pub label: i64,
}

/// Which suppression to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Suppression {
    /// Hard NMS: drop boxes with `IoU > iou_thr` against a kept box.
    Nms {
        /// IoU threshold.
        iou_thr: f64,
    },
    /// Linear Soft-NMS: scores decay by `1 - IoU` where `IoU > iou_thr`.
    SoftLinear {
        /// IoU threshold.
        iou_thr: f64,
        /// Keep boxes whose decayed score is above this.
        score_thr: f64,
    },
    /// Gaussian Soft-NMS: scores decay by `exp(-IoU² / sigma)`.
    SoftGaussian {
        /// Denominator of the Gaussian (`ensemble-boxes` uses σ, not 2σ²).
        sigma: f64,
        /// Keep boxes whose decayed score is above this.
        score_thr: f64,
    },
}

/// Boxes of several models (detectors or sensor branches) to fuse, with optional weights.
#[derive(Debug, Clone, Default)]
pub struct FusionInput {
    /// One list of boxes per model.
    pub models: Vec<Vec<ScoredBox>>,
    /// One weight per model; `None` means all 1.
    pub weights: Option<Vec<f64>>,
    /// Clip coordinates to `[0, 1]` as `ensemble-boxes` does for normalised boxes.
    pub clip_unit: bool,
}

impl FusionInput {
    fn checked_weights(&self) -> Result<Vec<f64>, BoxError> {
        for (m, boxes) in self.models.iter().enumerate() {
            for (i, b) in boxes.iter().enumerate() {
                if !b.bbox.is_finite() || !b.score.is_finite() {
                    return Err(BoxError::NonFinite { model: m, index: i });
                }
            }
        }
        let w = match &self.weights {
            None => vec![1.0; self.models.len()],
            Some(w) => {
                if w.len() != self.models.len() {
                    return Err(BoxError::WeightCount {
                        weights: w.len(),
                        models: self.models.len(),
                    });
                }
                w.clone()
            }
        };
        for &x in &w {
            if !(x.is_finite() && x > 0.0) {
                return Err(BoxError::Parameter {
                    name: "weight",
                    value: x,
                    expected: "a finite number > 0",
                });
            }
        }
        Ok(w)
    }

    fn clip(&self, b: BoxXyxy) -> BoxXyxy {
        let b = BoxXyxy::new(b.x1, b.y1, b.x2, b.y2);
        if self.clip_unit {
            let c = |v: f64| v.clamp(0.0, 1.0);
            BoxXyxy::new(c(b.x1), c(b.y1), c(b.x2), c(b.y2))
        } else {
            b
        }
    }
}

/// Indices of `scores` sorted by descending score, ties in input order.
fn order_desc(scores: &[f64]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    idx
}

fn check_unit(name: &'static str, v: f64) -> Result<(), BoxError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(BoxError::Parameter {
            name,
            value: v,
            expected: "a number in [0, 1]",
        })
    }
}

/// Suppression over one list of boxes, per label. Returns the indices kept, in the order
/// they were selected (label by label in ascending label order, then by selection).
pub fn suppress_indices(boxes: &[ScoredBox], method: Suppression) -> Result<Vec<usize>, BoxError> {
    match method {
        Suppression::Nms { iou_thr } | Suppression::SoftLinear { iou_thr, .. } => {
            check_unit("iou_thr", iou_thr)?
        }
        Suppression::SoftGaussian { sigma, .. } => {
            if !(sigma.is_finite() && sigma > 0.0) {
                return Err(BoxError::Parameter {
                    name: "sigma",
                    value: sigma,
                    expected: "a finite number > 0",
                });
            }
        }
    }
    let mut labels: Vec<i64> = boxes.iter().map(|b| b.label).collect();
    labels.sort_unstable();
    labels.dedup();
    let mut out = Vec::new();
    for l in labels {
        let idx: Vec<usize> = (0..boxes.len()).filter(|&i| boxes[i].label == l).collect();
        let sub: Vec<ScoredBox> = idx.iter().map(|&i| boxes[i]).collect();
        let keep = match method {
            Suppression::Nms { iou_thr } => hard_nms(&sub, iou_thr),
            _ => soft_nms(&sub, method),
        };
        out.extend(keep.into_iter().map(|k| idx[k]));
    }
    Ok(out)
}

fn hard_nms(boxes: &[ScoredBox], iou_thr: f64) -> Vec<usize> {
    let scores: Vec<f64> = boxes.iter().map(|b| b.score).collect();
    let mut order = order_desc(&scores);
    let mut keep = Vec::new();
    while let Some((&i, rest)) = order.split_first() {
        keep.push(i);
        order = rest
            .iter()
            .copied()
            .filter(|&j| iou(&boxes[i].bbox, &boxes[j].bbox, IouConvention::Coco) <= iou_thr)
            .collect();
    }
    keep
}

/// Soft-NMS as `ensemble-boxes`' `cpu_soft_nms_float`: a selection sort that, at each step,
/// brings the highest remaining (decayed) score forward and decays the boxes after it.
fn soft_nms(boxes: &[ScoredBox], method: Suppression) -> Vec<usize> {
    let n = boxes.len();
    let mut pos: Vec<usize> = (0..n).collect();
    let mut scores: Vec<f64> = boxes.iter().map(|b| b.score).collect();
    let (nt, sigma, thresh, linear) = match method {
        Suppression::SoftLinear { iou_thr, score_thr } => (iou_thr, 1.0, score_thr, true),
        Suppression::SoftGaussian { sigma, score_thr } => (0.0, sigma, score_thr, false),
        Suppression::Nms { iou_thr } => (iou_thr, 1.0, 0.0, true),
    };
    for i in 0..n {
        // first maximum after i, as numpy's argmax
        let mut best = i + 1;
        for j in i + 1..n {
            if scores[j] > scores[best] {
                best = j;
            }
        }
        if best < n && scores[i] < scores[best] {
            pos.swap(i, best);
            scores.swap(i, best);
        }
        let bi = boxes[pos[i]].bbox;
        for j in i + 1..n {
            let ov = iou(&bi, &boxes[pos[j]].bbox, IouConvention::Coco);
            let w = if linear {
                if ov > nt {
                    1.0 - ov
                } else {
                    1.0
                }
            } else {
                (-(ov * ov) / sigma).exp()
            };
            scores[j] *= w;
        }
    }
    (0..n)
        .filter(|&i| scores[i] > thresh)
        .map(|i| pos[i])
        .collect()
}

/// NMS or Soft-NMS over several models as `ensemble-boxes`' `nms_method`: scores are scaled by
/// `w_m / Σw`, boxes are put in order (and clipped if asked), zero-area boxes are dropped, and
/// suppression runs per label. The kept boxes carry their weighted, undecayed scores.
pub fn suppress(input: &FusionInput, method: Suppression) -> Result<Vec<ScoredBox>, BoxError> {
    let w = input.checked_weights()?;
    let wsum: f64 = w.iter().sum();
    let scale = input.weights.is_some();
    let mut all = Vec::new();
    for (m, boxes) in input.models.iter().enumerate() {
        for b in boxes {
            let bbox = input.clip(b.bbox);
            if bbox.area(IouConvention::Coco) == 0.0 {
                continue;
            }
            let score = if scale {
                b.score * w[m] / wsum
            } else {
                b.score
            };
            all.push(ScoredBox {
                bbox,
                score,
                label: b.label,
            });
        }
    }
    let keep = suppress_indices(&all, method)?;
    Ok(keep.into_iter().map(|i| all[i]).collect())
}

/// How WBF computes a fused box's confidence (`ensemble-boxes`' `conf_type`). The cluster's
/// score is the mean (or, for `Max`, the maximum) of its members' weighted scores, then:
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WbfConf {
    /// `avg`: rescaled by `min(n_models, n_boxes) / Σw` (by `n_boxes / Σw` with
    /// [`WbfParams::allows_overflow`]).
    #[default]
    Avg,
    /// `max`: divided by `max(w)`.
    Max,
    /// `box_and_model_avg`: times `n_boxes / Σw_cluster`, then times the summed weights of the
    /// distinct models in the cluster over `Σw`.
    BoxAndModelAvg,
    /// `absent_model_aware_avg`: times `n_boxes / (Σw_cluster + Σw of the models absent from
    /// the cluster)`.
    AbsentModelAwareAvg,
}

/// Parameters of weighted boxes fusion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WbfParams {
    /// A box joins a cluster when its IoU with the fused box is strictly greater than this.
    pub iou_thr: f64,
    /// Boxes with a score below this are skipped.
    pub skip_box_thr: f64,
    /// Confidence rule.
    pub conf: WbfConf,
    /// Let an `Avg` score exceed 1 (rescale by `n_boxes / Σw`).
    pub allows_overflow: bool,
}

impl Default for WbfParams {
    fn default() -> Self {
        Self {
            iou_thr: 0.55,
            skip_box_thr: 0.0,
            conf: WbfConf::Avg,
            allows_overflow: false,
        }
    }
}

struct Member {
    score: f64,
    weight: f64,
    model: usize,
    b: [f64; 4],
}

/// A cluster's fused box as `ensemble-boxes` holds it: score, summed weight, corners.
struct FusedBox {
    score: f64,
    weight: f64,
    b: [f64; 4],
}

/// Weighted boxes fusion (Solovyev et al.), as `ensemble-boxes`' `weighted_boxes_fusion`.
/// Output is sorted by fused score, descending.
pub fn weighted_boxes_fusion(
    input: &FusionInput,
    params: &WbfParams,
) -> Result<Vec<ScoredBox>, BoxError> {
    check_unit("iou_thr", params.iou_thr)?;
    let w = input.checked_weights()?;
    let wsum: f64 = w.iter().sum();
    let wmax = w.iter().copied().fold(f64::MIN, f64::max);
    // per label, in first-seen order of labels (the output is re-sorted by score anyway)
    let mut by_label: Vec<(i64, Vec<Member>)> = Vec::new();
    for (m, boxes) in input.models.iter().enumerate() {
        for b in boxes {
            if b.score < params.skip_box_thr {
                continue;
            }
            let bb = input.clip(b.bbox);
            if (bb.x2 - bb.x1) * (bb.y2 - bb.y1) == 0.0 {
                continue;
            }
            let mem = Member {
                score: b.score * w[m],
                weight: w[m],
                model: m,
                b: [bb.x1, bb.y1, bb.x2, bb.y2],
            };
            match by_label.iter_mut().find(|(l, _)| *l == b.label) {
                Some((_, v)) => v.push(mem),
                None => by_label.push((b.label, vec![mem])),
            }
        }
    }
    let mut out: Vec<ScoredBox> = Vec::new();
    for (label, members) in by_label {
        let scores: Vec<f64> = members.iter().map(|m| m.score).collect();
        let order = order_desc(&scores);
        // fused box per cluster: (score, coords) and the cluster's members
        let mut fused: Vec<FusedBox> = Vec::new();
        let mut clusters: Vec<Vec<usize>> = Vec::new();
        for &j in &order {
            let cand = BoxXyxy {
                x1: members[j].b[0],
                y1: members[j].b[1],
                x2: members[j].b[2],
                y2: members[j].b[3],
            };
            let mut best: Option<usize> = None;
            let mut best_iou = f64::NEG_INFINITY;
            for (k, fb) in fused.iter().enumerate() {
                let f = BoxXyxy {
                    x1: fb.b[0],
                    y1: fb.b[1],
                    x2: fb.b[2],
                    y2: fb.b[3],
                };
                let v = iou_raw(&f, &cand);
                if v > best_iou {
                    best_iou = v;
                    best = Some(k);
                }
            }
            match best {
                Some(k) if best_iou > params.iou_thr => {
                    clusters[k].push(j);
                    fused[k] = fuse_cluster(&members, &clusters[k], params.conf);
                }
                _ => {
                    clusters.push(vec![j]);
                    fused.push(FusedBox {
                        score: members[j].score,
                        weight: members[j].weight,
                        b: members[j].b,
                    });
                }
            }
        }
        for (k, FusedBox { score, weight, b }) in fused.into_iter().enumerate() {
            let n = clusters[k].len() as f64;
            // the models present in the cluster, in model order
            let mut present = vec![false; w.len()];
            for &j in &clusters[k] {
                present[members[j].model] = true;
            }
            let s = match params.conf {
                WbfConf::Max => score / wmax,
                WbfConf::Avg if !params.allows_overflow => score * (w.len() as f64).min(n) / wsum,
                WbfConf::Avg => score * n / wsum,
                WbfConf::BoxAndModelAvg => {
                    let w_models: f64 = (0..w.len()).filter(|&m| present[m]).map(|m| w[m]).sum();
                    score * n / weight * w_models / wsum
                }
                WbfConf::AbsentModelAwareAvg => {
                    let w_absent: f64 = (0..w.len()).filter(|&m| !present[m]).map(|m| w[m]).sum();
                    score * n / (weight + w_absent)
                }
            };
            out.push(ScoredBox {
                bbox: BoxXyxy {
                    x1: b[0],
                    y1: b[1],
                    x2: b[2],
                    y2: b[3],
                },
                score: s,
                label,
            });
        }
    }
    let scores: Vec<f64> = out.iter().map(|b| b.score).collect();
    Ok(order_desc(&scores).into_iter().map(|i| out[i]).collect())
}

/// IoU as `ensemble-boxes`' `bb_iou_array` (no guard against a zero union).
fn iou_raw(a: &BoxXyxy, b: &BoxXyxy) -> f64 {
    let inter =
        (a.x2.min(b.x2) - a.x1.max(b.x1)).max(0.0) * (a.y2.min(b.y2) - a.y1.max(b.y1)).max(0.0);
    let ua = (a.x2 - a.x1) * (a.y2 - a.y1);
    let ub = (b.x2 - b.x1) * (b.y2 - b.y1);
    inter / (ua + ub - inter)
}

/// `get_weighted_box`: coordinates, score and summed weight are held in float32, as the
/// reference holds them.
fn fuse_cluster(members: &[Member], cluster: &[usize], conf: WbfConf) -> FusedBox {
    let mut acc = [0f32; 4];
    let mut csum = 0.0f64;
    let mut cmax = f64::MIN;
    let mut wsum = 0.0f64;
    for &j in cluster {
        let m = &members[j];
        for (a, &c) in acc.iter_mut().zip(m.b.iter()) {
            *a = (f64::from(*a) + m.score * c) as f32;
        }
        csum += m.score;
        cmax = cmax.max(m.score);
        wsum += m.weight;
    }
    let score = match conf {
        WbfConf::Max => cmax as f32,
        _ => (csum / cluster.len() as f64) as f32,
    };
    let mut b = [0f64; 4];
    for (o, &a) in b.iter_mut().zip(acc.iter()) {
        *o = f64::from((f64::from(a) / csum) as f32);
    }
    FusedBox {
        score: f64::from(score),
        weight: f64::from(wsum as f32),
        b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_conventions_differ_by_the_pixel() {
        let a = BoxXyxy::new(0.0, 0.0, 9.0, 9.0);
        let b = BoxXyxy::new(5.0, 0.0, 14.0, 9.0);
        // continuous: inter 4*9=36, union 81+81-36=126
        assert!((iou(&a, &b, IouConvention::Coco) - 36.0 / 126.0).abs() < 1e-15);
        // VOC: inter 5*10=50, union 100+100-50=150
        assert!((iou(&a, &b, IouConvention::Voc) - 50.0 / 150.0).abs() < 1e-15);
        assert!(IouConvention::Coco.matches(0.5, 0.5));
        assert!(!IouConvention::Voc.matches(0.5, 0.5));
        assert!(!IouConvention::Kitti.matches(0.5, 0.5));
    }

    #[test]
    fn disjoint_and_degenerate_boxes_give_zero() {
        let a = BoxXyxy::new(0.0, 0.0, 1.0, 1.0);
        let b = BoxXyxy::new(2.0, 2.0, 3.0, 3.0);
        assert_eq!(iou(&a, &b, IouConvention::Coco), 0.0);
        let z = BoxXyxy::new(1.0, 1.0, 1.0, 1.0);
        assert_eq!(iou(&z, &z, IouConvention::Coco), 0.0);
    }

    #[test]
    fn weights_are_checked() {
        let input = FusionInput {
            models: vec![vec![]],
            weights: Some(vec![1.0, 2.0]),
            clip_unit: true,
        };
        assert_eq!(
            weighted_boxes_fusion(&input, &WbfParams::default()),
            Err(BoxError::WeightCount {
                weights: 2,
                models: 1
            })
        );
    }
}
