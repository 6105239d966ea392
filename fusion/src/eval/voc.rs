//! The PASCAL VOC protocol as py-faster-rcnn's `voc_eval` (@`45e0da9`): per class, detections
//! sorted by score (stably, as the MATLAB devkit's `sort`), each matched greedily to the GT
//! with the highest pixel-inclusive IoU; a match needs `IoU > thr`; a matched difficult GT
//! makes the detection neither TP nor FP. AP by the VOC2007 11-point rule or the VOC2010+
//! all-point rule.

use super::{group_by, stable_desc, DetBox, GroundTruth};
use crate::boxes::{iou, IouConvention};

/// Which AP rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VocMetric {
    /// VOC2007: precision at 11 recall points 0, 0.1, …, 1.
    Voc07,
    /// VOC2010+: area under the monotone precision envelope.
    AllPoint,
}

/// Result for one class.
#[derive(Debug, Clone, PartialEq)]
pub struct VocClass {
    /// Category id.
    pub category_id: i64,
    /// Number of non-difficult GT boxes.
    pub npos: usize,
    /// AP, `None` when the class has no non-difficult GT.
    pub ap: Option<f64>,
    /// Recall after each detection (score order).
    pub recall: Vec<f64>,
    /// Precision after each detection.
    pub precision: Vec<f64>,
    /// Score of each detection, in the same order.
    pub scores: Vec<f64>,
    /// Image id of each detection, in the same order.
    pub image_ids: Vec<i64>,
    /// Whether each detection counted as a false positive.
    pub is_fp: Vec<bool>,
}

/// AP from recall and precision arrays, as `voc_ap`.
pub fn voc_ap(rec: &[f64], prec: &[f64], metric: VocMetric) -> f64 {
    match metric {
        VocMetric::Voc07 => {
            let mut ap = 0.0;
            for i in 0..11 {
                let t = i as f64 * 0.1; // np.arange(0., 1.1, 0.1)
                let p = rec
                    .iter()
                    .zip(prec)
                    .filter(|(r, _)| **r >= t)
                    .map(|(_, p)| *p)
                    .fold(None, |m: Option<f64>, p| Some(m.map_or(p, |m| m.max(p))))
                    .unwrap_or(0.0);
                ap += p / 11.0;
            }
            ap
        }
        VocMetric::AllPoint => {
            let mut mrec = Vec::with_capacity(rec.len() + 2);
            mrec.push(0.0);
            mrec.extend_from_slice(rec);
            mrec.push(1.0);
            let mut mpre = Vec::with_capacity(prec.len() + 2);
            mpre.push(0.0);
            mpre.extend_from_slice(prec);
            mpre.push(0.0);
            for i in (1..mpre.len()).rev() {
                mpre[i - 1] = mpre[i - 1].max(mpre[i]);
            }
            let mut ap = 0.0;
            for i in 0..mrec.len() - 1 {
                if mrec[i + 1] != mrec[i] {
                    ap += (mrec[i + 1] - mrec[i]) * mpre[i + 1];
                }
            }
            ap
        }
    }
}

/// Evaluates every ground-truth category at IoU threshold `iou_thr` (0.5 for VOC).
pub fn evaluate(
    gt: &GroundTruth,
    dets: &[DetBox],
    iou_thr: f64,
    metric: VocMetric,
) -> Vec<VocClass> {
    let gt_groups = group_by(&gt.boxes, |g| (g.image_id, g.category_id));
    let images: std::collections::HashSet<i64> = gt.images.iter().copied().collect();
    let mut cats: Vec<i64> = gt.categories.iter().map(|c| c.0).collect();
    if cats.is_empty() {
        cats = gt.boxes.iter().map(|g| g.category_id).collect();
    }
    cats.sort_unstable();
    cats.dedup();
    let mut out = Vec::with_capacity(cats.len());
    for cat in cats {
        let npos = gt
            .boxes
            .iter()
            .filter(|g| g.category_id == cat && !g.difficult && images.contains(&g.image_id))
            .count();
        let mut d_idx: Vec<usize> = (0..dets.len())
            .filter(|&i| dets[i].category_id == cat)
            .collect();
        stable_desc(&mut d_idx, |i| dets[i].score);
        let mut used: std::collections::HashMap<(i64, usize), bool> =
            std::collections::HashMap::new();
        let (mut tp, mut fp) = (0.0f64, 0.0f64);
        let mut c = VocClass {
            category_id: cat,
            npos,
            ap: None,
            recall: Vec::with_capacity(d_idx.len()),
            precision: Vec::with_capacity(d_idx.len()),
            scores: Vec::with_capacity(d_idx.len()),
            image_ids: Vec::with_capacity(d_idx.len()),
            is_fp: Vec::with_capacity(d_idx.len()),
        };
        let empty = Vec::new();
        for &di in &d_idx {
            let d = &dets[di];
            let g_idx = gt_groups.get(&(d.image_id, cat)).unwrap_or(&empty);
            let mut ovmax = f64::NEG_INFINITY;
            let mut jmax = 0usize;
            for (j, &gi) in g_idx.iter().enumerate() {
                let o = iou(&d.bbox, &gt.boxes[gi].bbox, IouConvention::Voc);
                if o > ovmax {
                    ovmax = o;
                    jmax = j;
                }
            }
            let mut is_fp = false;
            if ovmax > iou_thr {
                if !gt.boxes[g_idx[jmax]].difficult {
                    let u = used.entry((d.image_id, jmax)).or_insert(false);
                    if !*u {
                        tp += 1.0;
                        *u = true;
                    } else {
                        fp += 1.0;
                        is_fp = true;
                    }
                }
            } else {
                fp += 1.0;
                is_fp = true;
            }
            c.recall.push(tp / npos as f64);
            c.precision.push(tp / (tp + fp).max(f64::EPSILON));
            c.scores.push(d.score);
            c.image_ids.push(d.image_id);
            c.is_fp.push(is_fp);
        }
        if npos > 0 {
            c.ap = Some(voc_ap(&c.recall, &c.precision, metric));
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_tp_sequence_of_the_reference_note() {
        // fusion-definitions §3: TP [1,1,0,1,0,0,1,0,1,0], npos 6
        let seq = [1, 1, 0, 1, 0, 0, 1, 0, 1, 0];
        let (mut tp, mut fp) = (0.0, 0.0);
        let (mut rec, mut prec) = (vec![], vec![]);
        for s in seq {
            if s == 1 {
                tp += 1.0
            } else {
                fp += 1.0
            }
            rec.push(tp / 6.0);
            prec.push(tp / (tp + fp));
        }
        assert!((voc_ap(&rec, &prec, VocMetric::Voc07) - 0.652958152958153).abs() < 1e-12);
        assert!((voc_ap(&rec, &prec, VocMetric::AllPoint) - 0.6461640211640212).abs() < 1e-12);
    }
}
