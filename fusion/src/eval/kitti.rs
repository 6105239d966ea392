//! The KITTI 2D-box protocol, after the logic of `kitti-object-eval-python` (`clean_data`,
//! `compute_statistics_jit`, `get_thresholds`, `eval_class`): per class and difficulty, GTs
//! outside the difficulty's height/occlusion/truncation limits and neighbouring classes
//! (`Van` for `Car`, `Person_sitting` for `Pedestrian`) are ignored, detections lower than the
//! minimum height are ignored, detections on `DontCare` regions are not false positives, a
//! match needs `IoU > min_overlap`; precision is sampled at 41 recall-spaced score thresholds,
//! made monotone from the right, and averaged as R11 (every fourth point) or R40 (points 1..40).
//!
//! Input is a pair of KITTI label folders (`000123.txt`, one object per line: `type truncated
//! occluded alpha x1 y1 x2 y2 h w l x y z ry [score]`).

use super::EvalError;
use crate::boxes::{iou, BoxXyxy, IouConvention};
use std::path::Path;

/// One KITTI label line (the 2D part).
#[derive(Debug, Clone, PartialEq)]
pub struct KittiObject {
    /// Object type, as written (`Car`, `Pedestrian`, `DontCare`, …).
    pub kind: String,
    /// Truncation in [0, 1].
    pub truncated: f64,
    /// Occlusion state 0..3.
    pub occluded: i64,
    /// 2D box in pixels.
    pub bbox: BoxXyxy,
    /// Score (detections only; 0 for GT lines without one).
    pub score: f64,
}

/// One frame: the objects of one label file.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiFrame {
    /// The file stem (`000123`).
    pub name: String,
    /// Objects in file order.
    pub objects: Vec<KittiObject>,
}

/// Parses one KITTI label file's text.
pub fn parse_label(text: &str, path: &Path) -> Result<Vec<KittiObject>, EvalError> {
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        let err = |what: String| EvalError::KittiLine {
            path: path.to_path_buf(),
            line: ln + 1,
            what,
        };
        if f.len() != 15 && f.len() != 16 {
            return Err(err(format!(
                "expected 15 fields (16 with a score), found {}",
                f.len()
            )));
        }
        let num = |i: usize, name: &str| -> Result<f64, EvalError> {
            f[i].parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    err(format!(
                        "field {} (`{name}`) = `{}` is not a number",
                        i + 1,
                        f[i]
                    ))
                })
        };
        out.push(KittiObject {
            kind: f[0].to_string(),
            truncated: num(1, "truncated")?,
            occluded: num(2, "occluded")? as i64,
            bbox: BoxXyxy::new(
                num(4, "left")?,
                num(5, "top")?,
                num(6, "right")?,
                num(7, "bottom")?,
            ),
            score: if f.len() == 16 {
                num(15, "score")?
            } else {
                0.0
            },
        });
    }
    Ok(out)
}

/// Reads every `*.txt` of a folder, sorted by name.
pub fn load_folder(dir: &Path) -> Result<Vec<KittiFrame>, EvalError> {
    let io = |source| EvalError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut names: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "txt"))
        .collect();
    names.sort();
    let mut frames = Vec::with_capacity(names.len());
    for p in names {
        let text = std::fs::read_to_string(&p).map_err(|source| EvalError::Io {
            path: p.clone(),
            source,
        })?;
        frames.push(KittiFrame {
            name: p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            objects: parse_label(&text, &p)?,
        });
    }
    Ok(frames)
}

/// Difficulty levels with their limits `(min height px, max occlusion, max truncation)`.
pub const DIFFICULTIES: [(&str, f64, i64, f64); 3] = [
    ("easy", 40.0, 0, 0.15),
    ("moderate", 25.0, 1, 0.30),
    ("hard", 25.0, 2, 0.50),
];

/// KITTI's default 2D minimum overlap for a class (Car/Van/Truck 0.7, others 0.5).
pub fn default_min_overlap(class: &str) -> f64 {
    match class.to_lowercase().as_str() {
        "car" | "van" | "truck" => 0.7,
        _ => 0.5,
    }
}

/// AP of one class at one difficulty.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiClass {
    /// Class name.
    pub class: String,
    /// Difficulty name.
    pub difficulty: &'static str,
    /// Minimum overlap used.
    pub min_overlap: f64,
    /// Valid (not ignored) GT count.
    pub num_valid_gt: usize,
    /// AP R11 in percent, `None` without valid GT.
    pub ap_r11: Option<f64>,
    /// AP R40 in percent, `None` without valid GT.
    pub ap_r40: Option<f64>,
    /// The 41 interpolated precision samples.
    pub precision: Vec<f64>,
    /// The 41 interpolated recall samples.
    pub recall: Vec<f64>,
}

struct Cleaned {
    ignored_gt: Vec<i8>,
    ignored_dt: Vec<i8>,
    dontcare: Vec<BoxXyxy>,
    num_valid: usize,
}

fn clean(gt: &[KittiObject], dt: &[KittiObject], class: &str, diff: usize) -> Cleaned {
    let (min_h, max_occ, max_trunc) = (
        DIFFICULTIES[diff].1,
        DIFFICULTIES[diff].2,
        DIFFICULTIES[diff].3,
    );
    let cls = class.to_lowercase();
    let mut c = Cleaned {
        ignored_gt: Vec::with_capacity(gt.len()),
        ignored_dt: Vec::with_capacity(dt.len()),
        dontcare: Vec::new(),
        num_valid: 0,
    };
    for g in gt {
        let name = g.kind.to_lowercase();
        let height = g.bbox.y2 - g.bbox.y1;
        let valid_class = if name == cls {
            1
        } else if (cls == "pedestrian" && name == "person_sitting")
            || (cls == "car" && name == "van")
        {
            0
        } else {
            -1
        };
        let ignore = g.occluded > max_occ || g.truncated > max_trunc || height <= min_h;
        if valid_class == 1 && !ignore {
            c.ignored_gt.push(0);
            c.num_valid += 1;
        } else if valid_class == 0 || (ignore && valid_class == 1) {
            c.ignored_gt.push(1);
        } else {
            c.ignored_gt.push(-1);
        }
        if g.kind == "DontCare" {
            c.dontcare.push(g.bbox);
        }
    }
    for d in dt {
        let height = (d.bbox.y2 - d.bbox.y1).abs();
        let valid = d.kind.to_lowercase() == cls;
        c.ignored_dt.push(if height < min_h {
            1
        } else if valid {
            0
        } else {
            -1
        });
    }
    c
}

/// Statistics of one frame (`compute_statistics_jit`): (tp, fp, fn, thresholds of TPs).
fn statistics(
    gt: &[KittiObject],
    dt: &[KittiObject],
    c: &Cleaned,
    min_overlap: f64,
    thresh: f64,
    compute_fp: bool,
) -> (usize, usize, usize, Vec<f64>) {
    const NO_DET: f64 = -10_000_000.0;
    let nd = dt.len();
    let mut assigned = vec![false; nd];
    let below: Vec<bool> = dt.iter().map(|d| compute_fp && d.score < thresh).collect();
    let (mut tp, mut fp, mut fneg) = (0usize, 0usize, 0usize);
    let mut thresholds = Vec::new();
    for (i, g) in gt.iter().enumerate() {
        if c.ignored_gt[i] == -1 {
            continue;
        }
        let mut det_idx: Option<usize> = None;
        let mut valid = NO_DET;
        let mut max_ov = 0.0;
        let mut assigned_ignored = false;
        for j in 0..nd {
            if c.ignored_dt[j] == -1 || assigned[j] || below[j] {
                continue;
            }
            let ov = iou(&dt[j].bbox, &g.bbox, IouConvention::Kitti);
            let s = dt[j].score;
            if !compute_fp && ov > min_overlap && s > valid {
                det_idx = Some(j);
                valid = s;
            } else if compute_fp
                && ov > min_overlap
                && (ov > max_ov || assigned_ignored)
                && c.ignored_dt[j] == 0
            {
                max_ov = ov;
                det_idx = Some(j);
                valid = 1.0;
                assigned_ignored = false;
            } else if compute_fp && ov > min_overlap && valid == NO_DET && c.ignored_dt[j] == 1 {
                det_idx = Some(j);
                valid = 1.0;
                assigned_ignored = true;
            }
        }
        match det_idx {
            None if c.ignored_gt[i] == 0 => fneg += 1,
            None => {}
            Some(j) if c.ignored_gt[i] == 1 || c.ignored_dt[j] == 1 => assigned[j] = true,
            Some(j) => {
                tp += 1;
                thresholds.push(dt[j].score);
                assigned[j] = true;
            }
        }
    }
    if compute_fp {
        for j in 0..nd {
            if !(assigned[j] || c.ignored_dt[j] == -1 || c.ignored_dt[j] == 1 || below[j]) {
                fp += 1;
            }
        }
        let mut nstuff = 0;
        for dc in &c.dontcare {
            for j in 0..nd {
                if assigned[j] || c.ignored_dt[j] == -1 || c.ignored_dt[j] == 1 || below[j] {
                    continue;
                }
                // criterion 0: intersection over the detection's area
                let b = &dt[j].bbox;
                let iw = b.x2.min(dc.x2) - b.x1.max(dc.x1);
                let ih = b.y2.min(dc.y2) - b.y1.max(dc.y1);
                let ov = if iw > 0.0 && ih > 0.0 {
                    iw * ih / ((b.x2 - b.x1) * (b.y2 - b.y1))
                } else {
                    0.0
                };
                if ov > min_overlap {
                    assigned[j] = true;
                    nstuff += 1;
                }
            }
        }
        fp -= nstuff.min(fp);
    }
    (tp, fp, fneg, thresholds)
}

/// `get_thresholds`: score thresholds at recall ≈ 0, 1/40, …, 1.
fn get_thresholds(mut scores: Vec<f64>, num_gt: usize, n_pts: usize) -> Vec<f64> {
    scores.sort_by(|a, b| b.total_cmp(a));
    let mut current = 0.0f64;
    let mut out = Vec::new();
    let n = scores.len();
    for (i, &s) in scores.iter().enumerate() {
        let l = (i + 1) as f64 / num_gt as f64;
        let r = if i < n - 1 {
            (i + 2) as f64 / num_gt as f64
        } else {
            l
        };
        if (r - current) < (current - l) && i < n - 1 {
            continue;
        }
        out.push(s);
        current += 1.0 / (n_pts as f64 - 1.0);
    }
    out
}

/// Evaluates one class at one difficulty over frames paired by index.
pub fn evaluate_class(
    gts: &[KittiFrame],
    dts: &[KittiFrame],
    class: &str,
    diff: usize,
    min_overlap: f64,
) -> KittiClass {
    const N: usize = 41;
    let empty = Vec::new();
    let frames: Vec<(&Vec<KittiObject>, &Vec<KittiObject>)> = gts
        .iter()
        .map(|g| {
            let d = dts
                .iter()
                .find(|d| d.name == g.name)
                .map_or(&empty, |d| &d.objects);
            (&g.objects, d)
        })
        .collect();
    let cleaned: Vec<Cleaned> = frames
        .iter()
        .map(|(g, d)| clean(g, d, class, diff))
        .collect();
    let num_valid: usize = cleaned.iter().map(|c| c.num_valid).sum();
    let mut res = KittiClass {
        class: class.to_string(),
        difficulty: DIFFICULTIES[diff].0,
        min_overlap,
        num_valid_gt: num_valid,
        ap_r11: None,
        ap_r40: None,
        precision: vec![0.0; N],
        recall: vec![0.0; N],
    };
    if num_valid == 0 {
        return res;
    }
    let mut all_scores = Vec::new();
    for ((g, d), c) in frames.iter().zip(&cleaned) {
        all_scores.extend(statistics(g, d, c, min_overlap, 0.0, false).3);
    }
    let thr = get_thresholds(all_scores, num_valid, N);
    let mut pr = vec![[0usize; 3]; thr.len()];
    for ((g, d), c) in frames.iter().zip(&cleaned) {
        for (t, &th) in thr.iter().enumerate() {
            let (tp, fp, fneg, _) = statistics(g, d, c, min_overlap, th, true);
            pr[t][0] += tp;
            pr[t][1] += fp;
            pr[t][2] += fneg;
        }
    }
    for (i, p) in pr.iter().enumerate() {
        let (tp, fp, fneg) = (p[0] as f64, p[1] as f64, p[2] as f64);
        res.recall[i] = tp / (tp + fneg);
        res.precision[i] = if tp + fp > 0.0 { tp / (tp + fp) } else { 0.0 };
    }
    for i in (0..thr.len()).rev() {
        if i + 1 < thr.len() {
            res.precision[i] = res.precision[i].max(res.precision[i + 1]);
            res.recall[i] = res.recall[i].max(res.recall[i + 1]);
        }
    }
    let r11: f64 = (0..N).step_by(4).map(|i| res.precision[i]).sum::<f64>() / 11.0 * 100.0;
    let r40: f64 = (1..N).map(|i| res.precision[i]).sum::<f64>() / 40.0 * 100.0;
    res.ap_r11 = Some(r11);
    res.ap_r40 = Some(r40);
    res
}

/// Evaluates the given classes at Easy, Moderate and Hard with the default minimum overlaps
/// (or `min_overlap` for all when given).
pub fn evaluate(
    gts: &[KittiFrame],
    dts: &[KittiFrame],
    classes: &[String],
    min_overlap: Option<f64>,
) -> Vec<KittiClass> {
    let mut out = Vec::new();
    for cls in classes {
        let mo = min_overlap.unwrap_or_else(|| default_min_overlap(cls));
        for diff in 0..DIFFICULTIES.len() {
            out.push(evaluate_class(gts, dts, cls, diff, mo));
        }
    }
    out
}
