//! The COCO protocol, step for step as pycocotools 2.0.11 `COCOeval` (`iouType='bbox'`):
//! `evaluate` (per image and category matching), `accumulate` (precision at 101 recall
//! points) and `summarize` (the 12 numbers). Quirks kept on purpose: detections and ground
//! truth are sorted stably (`mergesort`), crowd boxes may match many detections and use the
//! detection's area as union, a match needs `iou >= min(t, 1 - 1e-10)`, the GT `area` field
//! (not `w·h`) decides the area range, and a GT with id 0 counts as unmatched (pycocotools
//! stores matched ids and tests them against 0).

use super::{group_by, stable_desc, DetBox, GroundTruth};
use crate::boxes::BoxXyxy;

/// Evaluation parameters (pycocotools' `Params` for `bbox`).
#[derive(Debug, Clone, PartialEq)]
pub struct CocoParams {
    /// IoU thresholds (default `linspace(.5, .95, 10)`).
    pub iou_thrs: Vec<f64>,
    /// Recall thresholds (default `linspace(0, 1, 101)`).
    pub rec_thrs: Vec<f64>,
    /// Detections per image (default `[1, 10, 100]`; the last one caps matching).
    pub max_dets: Vec<usize>,
    /// Area ranges `(label, lo, hi)` (default all, small, medium, large).
    pub area_rngs: Vec<(String, f64, f64)>,
}

/// numpy's `linspace` with the same floating-point steps.
pub fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 0 {
        return vec![];
    }
    if num == 1 {
        return vec![start];
    }
    let step = (stop - start) / (num - 1) as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    v[num - 1] = stop;
    v
}

impl Default for CocoParams {
    fn default() -> Self {
        let big = 1e5f64 * 1e5f64;
        Self {
            iou_thrs: linspace(0.5, 0.95, 10),
            rec_thrs: linspace(0.0, 1.0, 101),
            max_dets: vec![1, 10, 100],
            area_rngs: vec![
                ("all".into(), 0.0, big),
                ("small".into(), 0.0, 32.0 * 32.0),
                ("medium".into(), 32.0 * 32.0, 96.0 * 96.0),
                ("large".into(), 96.0 * 96.0, big),
            ],
        }
    }
}

/// Result of one image and category under one area range (pycocotools' `evalImgs` entry).
#[derive(Debug, Clone)]
struct EvalImg {
    /// Scores of the detections in matching order (sorted, capped).
    dt_scores: Vec<f64>,
    /// `[t][d]`: matched to a GT.
    dt_matched: Vec<Vec<bool>>,
    /// `[t][d]`: ignored.
    dt_ignore: Vec<Vec<bool>>,
    /// Per GT: ignored.
    gt_ignore: Vec<bool>,
}

/// Output of the COCO evaluation.
#[derive(Debug, Clone)]
pub struct CocoEval {
    /// The parameters used.
    pub params: CocoParams,
    /// Category ids, sorted (pycocotools' `catIds`).
    pub cat_ids: Vec<i64>,
    /// `precision[t][r][k][a][m]`, −1 where undefined.
    pub precision: Vec<Vec<Vec<Vec<Vec<f64>>>>>,
    /// `recall[t][k][a][m]`, −1 where undefined.
    pub recall: Vec<Vec<Vec<Vec<f64>>>>,
    /// The 12 summary numbers (`stats`), −1 where undefined.
    pub stats: [f64; 12],
    /// Raw precision–recall points per category at the first IoU threshold, area `all`,
    /// the largest max-dets: `(recall, precision, score)` before interpolation.
    pub pr_points: Vec<Vec<(f64, f64, f64)>>,
}

/// Labels of the 12 summary numbers, in `stats` order.
pub const STAT_NAMES: [&str; 12] = [
    "AP@[.50:.95] all 100",
    "AP@.50 all 100",
    "AP@.75 all 100",
    "AP small 100",
    "AP medium 100",
    "AP large 100",
    "AR all 1",
    "AR all 10",
    "AR all 100",
    "AR small 100",
    "AR medium 100",
    "AR large 100",
];

/// COCO's box IoU (`maskUtils.iou`): continuous, union = detection area for crowd GTs.
fn coco_iou(d: &BoxXyxy, g: &BoxXyxy, crowd: bool) -> f64 {
    let (dx, dy, dw, dh) = (d.x1, d.y1, d.x2 - d.x1, d.y2 - d.y1);
    let (gx, gy, gw, gh) = (g.x1, g.y1, g.x2 - g.x1, g.y2 - g.y1);
    let w = (dw + dx).min(gw + gx) - dx.max(gx);
    if w <= 0.0 {
        return 0.0;
    }
    let h = (dh + dy).min(gh + gy) - dy.max(gy);
    if h <= 0.0 {
        return 0.0;
    }
    let i = w * h;
    let da = dw * dh;
    let u = if crowd { da } else { da + gw * gh - i };
    i / u
}

/// Runs `evaluate`, `accumulate` and `summarize` on the given ground truth and detections.
pub fn evaluate(gt: &GroundTruth, dets: &[DetBox], params: &CocoParams) -> CocoEval {
    let mut img_ids = gt.images.clone();
    img_ids.sort_unstable();
    img_ids.dedup();
    let mut cat_ids: Vec<i64> = gt.categories.iter().map(|c| c.0).collect();
    cat_ids.sort_unstable();
    cat_ids.dedup();
    let gt_groups = group_by(&gt.boxes, |g| (g.image_id, g.category_id));
    let dt_groups = group_by(dets, |d| (d.image_id, d.category_id));
    let max_det = params.max_dets.iter().copied().max().unwrap_or(0);
    let t_n = params.iou_thrs.len();
    let empty: Vec<usize> = Vec::new();

    // eval_imgs[k][a][i]
    let mut eval_imgs: Vec<Vec<Vec<Option<EvalImg>>>> = Vec::with_capacity(cat_ids.len());
    for &cat in &cat_ids {
        let mut per_area: Vec<Vec<Option<EvalImg>>> =
            vec![Vec::with_capacity(img_ids.len()); params.area_rngs.len()];
        for &img in &img_ids {
            let g_idx = gt_groups.get(&(img, cat)).unwrap_or(&empty);
            let d_all = dt_groups.get(&(img, cat)).unwrap_or(&empty);
            if g_idx.is_empty() && d_all.is_empty() {
                for v in per_area.iter_mut() {
                    v.push(None);
                }
                continue;
            }
            let mut d_idx = d_all.clone();
            stable_desc(&mut d_idx, |i| dets[i].score);
            d_idx.truncate(max_det);
            // ious[d][g] in file order of g
            let ious: Vec<Vec<f64>> = d_idx
                .iter()
                .map(|&di| {
                    g_idx
                        .iter()
                        .map(|&gi| {
                            let g = &gt.boxes[gi];
                            coco_iou(&dets[di].bbox, &g.bbox, g.iscrowd)
                        })
                        .collect()
                })
                .collect();
            for (a, (_, lo, hi)) in params.area_rngs.iter().enumerate() {
                per_area[a].push(Some(evaluate_img(
                    gt, dets, g_idx, &d_idx, &ious, *lo, *hi, params, t_n,
                )));
            }
        }
        eval_imgs.push(per_area);
    }
    accumulate(eval_imgs, cat_ids, params)
}

#[allow(clippy::too_many_arguments)]
fn evaluate_img(
    gt: &GroundTruth,
    dets: &[DetBox],
    g_idx: &[usize],
    d_idx: &[usize],
    ious: &[Vec<f64>],
    lo: f64,
    hi: f64,
    params: &CocoParams,
    t_n: usize,
) -> EvalImg {
    let g_ign: Vec<bool> = g_idx
        .iter()
        .map(|&gi| {
            let g = &gt.boxes[gi];
            g.iscrowd || g.area < lo || g.area > hi
        })
        .collect();
    // stable sort of GTs: not ignored first
    let mut gord: Vec<usize> = (0..g_idx.len()).collect();
    gord.sort_by_key(|&j| g_ign[j]);
    let gt_ignore: Vec<bool> = gord.iter().map(|&j| g_ign[j]).collect();
    let crowd: Vec<bool> = gord.iter().map(|&j| gt.boxes[g_idx[j]].iscrowd).collect();
    let gids: Vec<i64> = gord.iter().map(|&j| gt.boxes[g_idx[j]].id).collect();
    let nd = d_idx.len();
    let ng = gord.len();
    let mut dt_matched = vec![vec![false; nd]; t_n];
    let mut dt_ignore = vec![vec![false; nd]; t_n];
    if nd > 0 && ng > 0 {
        for (t, &thr) in params.iou_thrs.iter().enumerate() {
            let mut gtm = vec![false; ng];
            for d in 0..nd {
                let mut best = thr.min(1.0 - 1e-10);
                let mut m: Option<usize> = None;
                for g in 0..ng {
                    if gtm[g] && !crowd[g] {
                        continue;
                    }
                    if let Some(mm) = m {
                        if !gt_ignore[mm] && gt_ignore[g] {
                            break;
                        }
                    }
                    let v = ious[d][gord[g]];
                    if v < best {
                        continue;
                    }
                    best = v;
                    m = Some(g);
                }
                if let Some(mm) = m {
                    dt_ignore[t][d] = gt_ignore[mm];
                    // pycocotools stores the GT id and later tests it against 0
                    dt_matched[t][d] = gids[mm] != 0;
                    gtm[mm] = true;
                }
            }
        }
    }
    for d in 0..nd {
        let b = &dets[d_idx[d]].bbox;
        let area = (b.x2 - b.x1) * (b.y2 - b.y1);
        if area < lo || area > hi {
            for t in 0..t_n {
                if !dt_matched[t][d] {
                    dt_ignore[t][d] = true;
                }
            }
        }
    }
    EvalImg {
        dt_scores: d_idx.iter().map(|&i| dets[i].score).collect(),
        dt_matched,
        dt_ignore,
        gt_ignore,
    }
}

fn accumulate(
    eval_imgs: Vec<Vec<Vec<Option<EvalImg>>>>,
    cat_ids: Vec<i64>,
    params: &CocoParams,
) -> CocoEval {
    let (t_n, r_n, k_n, a_n, m_n) = (
        params.iou_thrs.len(),
        params.rec_thrs.len(),
        cat_ids.len(),
        params.area_rngs.len(),
        params.max_dets.len(),
    );
    let mut precision = vec![vec![vec![vec![vec![-1.0; m_n]; a_n]; k_n]; r_n]; t_n];
    let mut recall = vec![vec![vec![vec![-1.0; m_n]; a_n]; k_n]; t_n];
    let mut pr_points = vec![Vec::new(); k_n];
    let eps = f64::EPSILON; // np.spacing(1)
    for k in 0..k_n {
        for a in 0..a_n {
            let es: Vec<&EvalImg> = eval_imgs[k][a].iter().flatten().collect();
            if es.is_empty() {
                continue;
            }
            let npig = es
                .iter()
                .map(|e| e.gt_ignore.iter().filter(|&&x| !x).count())
                .sum::<usize>();
            for (m, &max_det) in params.max_dets.iter().enumerate() {
                // concatenate per image, capped at max_det, then stable sort by score
                let mut scores = Vec::new();
                let mut src: Vec<(usize, usize)> = Vec::new();
                for (ei, e) in es.iter().enumerate() {
                    let n = e.dt_scores.len().min(max_det);
                    for d in 0..n {
                        scores.push(e.dt_scores[d]);
                        src.push((ei, d));
                    }
                }
                let mut order: Vec<usize> = (0..scores.len()).collect();
                stable_desc(&mut order, |i| scores[i]);
                if npig == 0 {
                    continue;
                }
                for t in 0..t_n {
                    let mut tp = 0.0f64;
                    let mut fp = 0.0f64;
                    let mut rc = Vec::with_capacity(order.len());
                    let mut pr = Vec::with_capacity(order.len());
                    let mut sc = Vec::with_capacity(order.len());
                    for &o in &order {
                        let (ei, d) = src[o];
                        let e = es[ei];
                        if e.dt_ignore[t][d] {
                            // neither tp nor fp, but the point is still on the curve
                        } else if e.dt_matched[t][d] {
                            tp += 1.0;
                        } else {
                            fp += 1.0;
                        }
                        rc.push(tp / npig as f64);
                        pr.push(tp / (fp + tp + eps));
                        sc.push(scores[o]);
                    }
                    let nd = rc.len();
                    recall[t][k][a][m] = if nd > 0 { rc[nd - 1] } else { 0.0 };
                    if t == 0 && a == 0 && m == m_n - 1 {
                        pr_points[k] = (0..nd).map(|i| (rc[i], pr[i], sc[i])).collect();
                    }
                    for i in (1..nd).rev() {
                        if pr[i] > pr[i - 1] {
                            pr[i - 1] = pr[i];
                        }
                    }
                    for (r, &thr) in params.rec_thrs.iter().enumerate() {
                        // searchsorted(rc, thr, side='left')
                        let pi = rc.partition_point(|&x| x < thr);
                        if pi >= nd {
                            // pycocotools' IndexError ends the loop: the rest stays 0
                            for row in precision[t].iter_mut().skip(r) {
                                row[k][a][m] = 0.0;
                            }
                            break;
                        }
                        precision[t][r][k][a][m] = pr[pi];
                    }
                }
            }
        }
    }
    let stats = summarize(&precision, &recall, params);
    CocoEval {
        params: params.clone(),
        cat_ids,
        precision,
        recall,
        stats,
        pr_points,
    }
}

fn mean_defined(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        if x > -1.0 {
            s += x;
            n += 1;
        }
    }
    if n == 0 {
        -1.0
    } else {
        s / n as f64
    }
}

fn summarize(
    precision: &[Vec<Vec<Vec<Vec<f64>>>>],
    recall: &[Vec<Vec<Vec<f64>>>],
    p: &CocoParams,
) -> [f64; 12] {
    let aind = |lbl: &str| p.area_rngs.iter().position(|(l, _, _)| l == lbl);
    let mind = |md: usize| p.max_dets.iter().position(|&m| m == md);
    let tsel = |thr: Option<f64>| -> Vec<usize> {
        (0..p.iou_thrs.len())
            .filter(|&t| thr.is_none_or(|x| p.iou_thrs[t] == x))
            .collect()
    };
    let ap = |thr: Option<f64>, area: &str, md: usize| -> f64 {
        let (Some(a), Some(m)) = (aind(area), mind(md)) else {
            return -1.0;
        };
        let ts = tsel(thr);
        mean_defined(ts.iter().flat_map(|&t| {
            precision[t]
                .iter()
                .flat_map(move |r| r.iter().map(move |k| k[a][m]))
        }))
    };
    let ar = |area: &str, md: usize| -> f64 {
        let (Some(a), Some(m)) = (aind(area), mind(md)) else {
            return -1.0;
        };
        mean_defined(recall.iter().flat_map(|t| t.iter().map(move |k| k[a][m])))
    };
    let md = p.max_dets.last().copied().unwrap_or(100);
    let m0 = p.max_dets.first().copied().unwrap_or(1);
    let m1 = p.max_dets.get(1).copied().unwrap_or(10);
    [
        ap(None, "all", md),
        ap(Some(0.5), "all", md),
        ap(Some(0.75), "all", md),
        ap(None, "small", md),
        ap(None, "medium", md),
        ap(None, "large", md),
        ar("all", m0),
        ar("all", m1),
        ar("all", md),
        ar("small", md),
        ar("medium", md),
        ar("large", md),
    ]
}

impl CocoEval {
    /// AP of category index `k` at IoU threshold index `t` (area all, largest max-dets), −1 if undefined.
    pub fn ap_at(&self, t: usize, k: usize) -> f64 {
        let m = self.params.max_dets.len() - 1;
        mean_defined(self.precision[t].iter().map(|r| r[k][0][m]))
    }

    /// AP of category index `k` averaged over all IoU thresholds (area all, largest max-dets).
    pub fn ap_class(&self, k: usize) -> f64 {
        let m = self.params.max_dets.len() - 1;
        mean_defined(
            self.precision
                .iter()
                .flat_map(|t| t.iter().map(move |r| r[k][0][m])),
        )
    }

    /// mAP at each IoU threshold (area all, largest max-dets): the AP-vs-IoU curve.
    pub fn ap_vs_iou(&self) -> Vec<(f64, f64)> {
        let m = self.params.max_dets.len() - 1;
        self.params
            .iou_thrs
            .iter()
            .enumerate()
            .map(|(t, &thr)| {
                (
                    thr,
                    mean_defined(
                        self.precision[t]
                            .iter()
                            .flat_map(|r| r.iter().map(move |k| k[0][m])),
                    ),
                )
            })
            .collect()
    }
}
