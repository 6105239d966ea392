//! CLEAR-MOT and identity scores of a tracking run against ground-truth ids, and those ids
//! for a rendered scene from its track file and KITTI labels.

use crate::boxes::{iou, BoxXyxy, IouConvention};
use crate::sensors::{self, SensorError};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// CLEAR-MOT and identity numbers of a tracking run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MotSummary {
    /// Ground-truth objects over all frames.
    pub gt: usize,
    /// Ground truth matched to a hypothesis.
    pub matches: usize,
    /// Hypotheses matched to no ground truth.
    pub false_positives: usize,
    /// Ground truth matched to no hypothesis.
    pub misses: usize,
    /// Identity switches: a ground-truth object matched to another id than last time.
    pub id_switches: usize,
    /// Fragmentations: a ground-truth track's matched run interrupted and resumed.
    pub fragmentations: usize,
    /// 1 − (misses + false positives + id switches) / gt.
    pub mota: f64,
    /// Ground-truth tracks.
    pub gt_tracks: usize,
    /// Ground-truth tracks whose most frequent hypothesis id covers ≥ 90 % of their frames.
    pub covered_90: usize,
    /// Distinct hypothesis ids matched to ground truth.
    pub hypothesis_ids: usize,
    /// Identity true positives: detections matched under the one-to-one pairing of
    /// ground-truth ids with hypothesis ids that matches most detections over the whole run
    /// (Ristani et al. 2016; the `motmetrics` package's `idtp`).
    pub idtp: usize,
    /// Hypothesis detections not matched under that pairing.
    pub idfp: usize,
    /// Ground-truth detections not matched under that pairing.
    pub idfn: usize,
    /// IDF1 = 2·IDTP / (2·IDTP + IDFP + IDFN), 0 without any detection.
    pub idf1: f64,
}

/// One object of one frame, for [`clear_mot`].
#[derive(Debug, Clone, PartialEq)]
pub struct Labelled {
    /// Track id.
    pub id: String,
    /// Image box.
    pub bbox: BoxXyxy,
    /// Ground-plane position (x forward, y left), metres, when known.
    pub xy_m: Option<[f64; 2]>,
}

/// When a ground-truth object and a hypothesis match.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum MatchBy {
    /// Image boxes with IoU at or above this.
    Iou(f64),
    /// Ground-plane positions at most this many metres apart.
    DistanceM(f64),
}

impl MatchBy {
    /// How well `a` and `b` match (higher is better), `None` when they do not.
    fn affinity(self, a: &Labelled, b: &Labelled) -> Option<f64> {
        match self {
            MatchBy::Iou(t) => {
                let o = iou(&a.bbox, &b.bbox, IouConvention::Coco);
                (o >= t).then_some(o)
            }
            MatchBy::DistanceM(m) => {
                let (p, q) = (a.xy_m?, b.xy_m?);
                let d = (p[0] - q[0]).hypot(p[1] - q[1]);
                (d <= m).then_some(-d)
            }
        }
    }
}

/// Greedy one-to-one matching of `a` to `b`, best affinity first (ties by index).
fn greedy_iou(a: &[&Labelled], b: &[&Labelled], by: MatchBy) -> Vec<(usize, usize)> {
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            if let Some(o) = by.affinity(x, y) {
                cand.push((o, i, j));
            }
        }
    }
    cand.sort_by(|p, q| q.0.total_cmp(&p.0).then(p.1.cmp(&q.1)).then(p.2.cmp(&q.2)));
    let (mut ua, mut ub) = (vec![false; a.len()], vec![false; b.len()]);
    let mut out = Vec::new();
    for (_, i, j) in cand {
        if !ua[i] && !ub[j] {
            ua[i] = true;
            ub[j] = true;
            out.push((i, j));
        }
    }
    out
}

/// CLEAR-MOT over frames of `(ground truth, hypotheses)`: a pair matches as `by` says;
/// a correspondence of the previous frame is kept while it still matches, the others are
/// assigned greedily by IoU. Ground truth whose id is in `ignore` for that frame is "don't
/// care" (as MOTChallenge's distractors): hypotheses matched to it first are removed, then the
/// ground truth itself, so it is neither a miss nor makes a false positive.
pub fn clear_mot(
    frames: &[(Vec<Labelled>, Vec<Labelled>)],
    ignore: &[Vec<String>],
    by: MatchBy,
) -> MotReport {
    let mut s = MotSummary::default();
    let mut last: HashMap<String, String> = HashMap::new();
    let mut was_tracked: HashMap<String, bool> = HashMap::new();
    let mut counts: BTreeMap<String, BTreeMap<String, usize>> = BTreeMap::new();
    let mut lifespan: BTreeMap<String, usize> = BTreeMap::new();
    let mut hyp_ids: std::collections::BTreeSet<String> = std::collections::BTreeSet::new();
    // frames in which each (ground truth, hypothesis) pair could match, for IDF1
    let mut cooc: BTreeMap<(String, String), usize> = BTreeMap::new();
    let mut hyp_dets = 0usize;
    for (k, (gt_all, hyp_all)) in frames.iter().enumerate() {
        let ign = ignore.get(k);
        let ignored = |id: &str| ign.is_some_and(|v| v.iter().any(|x| x == id));
        let ga: Vec<&Labelled> = gt_all.iter().collect();
        let ha: Vec<&Labelled> = hyp_all.iter().collect();
        let mut drop_h = vec![false; ha.len()];
        for (gi, hi) in greedy_iou(&ga, &ha, by) {
            if ignored(&ga[gi].id) {
                drop_h[hi] = true;
            }
        }
        let gt: Vec<&Labelled> = ga.into_iter().filter(|g| !ignored(&g.id)).collect();
        let hyp: Vec<&Labelled> = ha
            .into_iter()
            .zip(drop_h)
            .filter(|(_, d)| !d)
            .map(|(h, _)| h)
            .collect();
        hyp_dets += hyp.len();
        for g in &gt {
            for h in &hyp {
                if by.affinity(g, h).is_some() {
                    *cooc.entry((g.id.clone(), h.id.clone())).or_default() += 1;
                }
            }
        }
        let mut gt_used = vec![false; gt.len()];
        let mut hyp_used = vec![false; hyp.len()];
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        // keep last frame's correspondences
        for (gi, g) in gt.iter().enumerate() {
            if let Some(hid) = last.get(&g.id) {
                if let Some(hi) = hyp.iter().position(|h| &h.id == hid) {
                    if !hyp_used[hi] && by.affinity(g, hyp[hi]).is_some() {
                        gt_used[gi] = true;
                        hyp_used[hi] = true;
                        pairs.push((gi, hi));
                    }
                }
            }
        }
        let free_g: Vec<usize> = (0..gt.len()).filter(|&g| !gt_used[g]).collect();
        let free_h: Vec<usize> = (0..hyp.len()).filter(|&h| !hyp_used[h]).collect();
        let fg: Vec<&Labelled> = free_g.iter().map(|&g| gt[g]).collect();
        let fh: Vec<&Labelled> = free_h.iter().map(|&h| hyp[h]).collect();
        for (a, b) in greedy_iou(&fg, &fh, by) {
            gt_used[free_g[a]] = true;
            hyp_used[free_h[b]] = true;
            pairs.push((free_g[a], free_h[b]));
        }
        for (gi, g) in gt.iter().enumerate() {
            let matched = pairs.iter().find(|p| p.0 == gi).map(|p| p.1);
            s.gt += 1;
            *lifespan.entry(g.id.clone()).or_default() += 1;
            match matched {
                Some(hi) => {
                    s.matches += 1;
                    let hid = &hyp[hi].id;
                    hyp_ids.insert(hid.clone());
                    if last.get(&g.id).is_some_and(|l| l != hid) {
                        s.id_switches += 1;
                    }
                    if was_tracked.get(&g.id) == Some(&false) {
                        s.fragmentations += 1;
                    }
                    last.insert(g.id.clone(), hid.clone());
                    was_tracked.insert(g.id.clone(), true);
                    *counts
                        .entry(g.id.clone())
                        .or_default()
                        .entry(hid.clone())
                        .or_default() += 1;
                }
                None => {
                    s.misses += 1;
                    if was_tracked.contains_key(&g.id) {
                        was_tracked.insert(g.id.clone(), false);
                    }
                }
            }
        }
        s.false_positives += hyp_used.iter().filter(|u| !**u).count();
    }
    s.gt_tracks = lifespan.len();
    s.covered_90 = lifespan
        .iter()
        .filter(|(id, n)| {
            let best = counts
                .get(*id)
                .and_then(|c| c.values().max().copied())
                .unwrap_or(0);
            best as f64 >= 0.9 * **n as f64
        })
        .count();
    s.hypothesis_ids = hyp_ids.len();
    s.mota = if s.gt == 0 {
        0.0
    } else {
        1.0 - (s.misses + s.false_positives + s.id_switches) as f64 / s.gt as f64
    };
    s.idtp = identity_matches(&cooc);
    s.idfn = s.gt - s.idtp;
    s.idfp = hyp_dets - s.idtp;
    s.idf1 = if s.gt + hyp_dets == 0 {
        0.0
    } else {
        2.0 * s.idtp as f64 / (s.gt + hyp_dets) as f64
    };
    let mut identity: BTreeMap<String, (String, usize)> = BTreeMap::new();
    for (g, hs) in &counts {
        for (h, n) in hs {
            if identity.get(h).is_none_or(|(_, m)| n > m) {
                identity.insert(h.clone(), (g.clone(), *n));
            }
        }
    }
    MotReport {
        summary: s,
        identity,
    }
}

/// The most detections a one-to-one pairing of ground-truth ids with hypothesis ids matches,
/// given the frames each pair could match in (`cooc`): the Hungarian method on the negated
/// counts.
fn identity_matches(cooc: &BTreeMap<(String, String), usize>) -> usize {
    let gts: Vec<&String> = {
        let mut v: Vec<&String> = cooc.keys().map(|k| &k.0).collect();
        v.dedup();
        v
    };
    let mut hyps: Vec<&String> = cooc.keys().map(|k| &k.1).collect();
    hyps.sort_unstable();
    hyps.dedup();
    let cost: Vec<Vec<f64>> = gts
        .iter()
        .map(|g| {
            hyps.iter()
                .map(|h| {
                    -(cooc
                        .get(&((*g).clone(), (*h).clone()))
                        .copied()
                        .unwrap_or(0) as f64)
                })
                .collect()
        })
        .collect();
    super::assign::min_cost_assignment(&cost)
        .iter()
        .enumerate()
        .filter_map(|(i, j)| j.map(|j| -cost[i][j]))
        .sum::<f64>() as usize
}

/// [`clear_mot`]'s result.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MotReport {
    /// The CLEAR-MOT numbers.
    pub summary: MotSummary,
    /// Per hypothesis id: the ground-truth id it was matched to most, and in how many frames.
    pub identity: BTreeMap<String, (String, usize)>,
}

/// Errors of reading a scene's ground-truth tracks.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    /// A file could not be read.
    #[error("reading `{path}`: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A track-file line is malformed.
    #[error("`{path}` line {line}: expected {{\"t_s\", \"id\", \"x_m\", \"y_m\"}}: {msg}")]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// A label file is malformed.
    #[error(transparent)]
    Label(#[from] SensorError),
}

#[derive(Deserialize)]
struct TrackLine {
    t_s: f64,
    id: String,
    x_m: f64,
    y_m: f64,
}

/// One labelled object of a scene frame with its ground-truth track id.
#[derive(Debug, Clone, PartialEq)]
pub struct GtObject {
    /// Track id from the track file.
    pub id: String,
    /// KITTI type (`Car`, `Truck`, …).
    pub kind: String,
    /// Image box.
    pub bbox: BoxXyxy,
    /// Position (x forward, y left), metres.
    pub xy_m: [f64; 2],
    /// KITTI occlusion level (0–2).
    pub occluded: i32,
}

/// Per frame, the ids of the ground-truth objects a detector is not asked to find, for
/// [`clear_mot`]'s ignore list: mostly occluded (KITTI `occluded` ≥ 2) or shorter than
/// `min_height_px` in the image.
pub fn mot_ignored(gt: &[Vec<GtObject>], min_height_px: f64) -> Vec<Vec<String>> {
    gt.iter()
        .map(|f| {
            f.iter()
                .filter(|g| g.occluded >= 2 || g.bbox.y2 - g.bbox.y1 < min_height_px)
                .map(|g| g.id.clone())
                .collect()
        })
        .collect()
}

/// Ground-truth ids of a rendered scene: each KITTI label of `label_2/NNNNNN.txt` (frame
/// times `t_s`) is given the id of the track-file track (`docs/scene-layout.md`, "Track
/// files") whose interpolated position is nearest its location (at most 0.5 m away; labels
/// of no track are left out).
pub fn scene_ground_truth(
    scene_dir: &Path,
    track_file: &Path,
    t_s: &[f64],
) -> Result<Vec<Vec<GtObject>>, TrackError> {
    let text = std::fs::read_to_string(track_file).map_err(|e| TrackError::Io {
        path: track_file.to_path_buf(),
        source: e,
    })?;
    let mut tracks: BTreeMap<String, Vec<(f64, f64, f64)>> = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let l: TrackLine = serde_json::from_str(line).map_err(|e| TrackError::Line {
            path: track_file.to_path_buf(),
            line: n + 1,
            msg: e.to_string(),
        })?;
        tracks.entry(l.id).or_default().push((l.t_s, l.x_m, l.y_m));
    }
    for s in tracks.values_mut() {
        s.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let at = |s: &[(f64, f64, f64)], t: f64| -> Option<[f64; 2]> {
        let first = s.first()?;
        let last = s.last()?;
        if t < first.0 - 1e-9 || t > last.0 + 1e-9 {
            return None;
        }
        let k = s.partition_point(|p| p.0 <= t).clamp(1, s.len().max(1));
        let (a, b) = (s[k - 1], *s.get(k).unwrap_or(&s[k - 1]));
        let w = if b.0 > a.0 {
            (t - a.0) / (b.0 - a.0)
        } else {
            0.0
        };
        Some([a.1 + w * (b.1 - a.1), a.2 + w * (b.2 - a.2)])
    };
    let mut out = Vec::with_capacity(t_s.len());
    for (i, &t) in t_s.iter().enumerate() {
        let p = scene_dir.join("label_2").join(format!("{i:06}.txt"));
        let mut frame = Vec::new();
        for o in sensors::kitti::read_labels(&p)? {
            // camera bottom-centre (x right, z forward) → sensor frame (x forward, y left)
            let xy = [o.location_m[2] + 0.27, -o.location_m[0]];
            let best = tracks
                .iter()
                .filter_map(|(id, s)| at(s, t).map(|q| (id, (q[0] - xy[0]).hypot(q[1] - xy[1]))))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((id, d)) = best {
                if d <= 0.5 {
                    let b = o.bbox_px;
                    frame.push(GtObject {
                        id: id.clone(),
                        kind: o.kind.clone(),
                        bbox: BoxXyxy::new(b[0], b[1], b[2], b[3]),
                        xy_m: xy,
                        occluded: o.occluded,
                    });
                }
            }
        }
        out.push(frame);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clear_mot_counts_a_switch_and_a_fragmentation() {
        let b = |x: f64| BoxXyxy::new(x, 0.0, x + 10.0, 10.0);
        let l = |id: &str, x: f64| Labelled {
            id: id.into(),
            bbox: b(x),
            xy_m: Some([x, 0.0]),
        };
        let frames = vec![
            (vec![l("g1", 0.0)], vec![l("h1", 0.0)]),
            (vec![l("g1", 1.0)], vec![l("h1", 1.0)]),
            (vec![l("g1", 2.0)], vec![]),
            (vec![l("g1", 3.0)], vec![l("h2", 3.0), l("h9", 50.0)]),
        ];
        let r = clear_mot(&frames, &[], MatchBy::Iou(0.5));
        let s = r.summary;
        assert_eq!(s.gt, 4);
        assert_eq!(s.matches, 3);
        assert_eq!(s.misses, 1);
        assert_eq!(s.false_positives, 1);
        assert_eq!(s.id_switches, 1);
        assert_eq!(s.fragmentations, 1);
        assert_eq!(s.covered_90, 0);
        assert!((s.mota - (1.0 - 3.0 / 4.0)).abs() < 1e-12);
        assert_eq!(r.identity.get("h1"), Some(&("g1".to_string(), 2)));
        // by position: 1 m apart matches at 1.5 m, not at 0.5 m
        let shifted: Vec<(Vec<Labelled>, Vec<Labelled>)> = frames
            .iter()
            .map(|(g, h)| {
                let h = h
                    .iter()
                    .map(|x| Labelled {
                        xy_m: x.xy_m.map(|p| [p[0] + 1.0, p[1]]),
                        ..x.clone()
                    })
                    .collect();
                (g.clone(), h)
            })
            .collect();
        assert_eq!(
            clear_mot(&shifted, &[], MatchBy::DistanceM(1.5))
                .summary
                .matches,
            3
        );
        assert_eq!(
            clear_mot(&shifted, &[], MatchBy::DistanceM(0.5))
                .summary
                .matches,
            0
        );
    }

    #[test]
    fn idf1_is_the_best_global_pairing_of_ids() {
        // the case of fixtures/track/idf1_motmetrics.py: g1 is h1 for two frames, then h2 for
        // three; g2 is h2, then h1; h3 is clutter. By hand: the pairs could match in
        // (g1,h1) 2, (g1,h2) 3, (g2,h1) 2, (g2,h2) 2 frames; the best one-to-one pairing is
        // g1–h2 + g2–h1 = 5 of 10 ground-truth and 11 hypothesis detections: IDF1 = 10/21
        // (motmetrics 1.4.0: idtp 5, idfp 6, idfn 5, idf1 0.476190; MOTA 0.5)
        let b = |x: f64| BoxXyxy::new(x, 0.0, x + 10.0, 10.0);
        let l = |id: &str, x: f64| Labelled {
            id: id.into(),
            bbox: b(x),
            xy_m: None,
        };
        let frames = vec![
            (
                vec![l("g1", 0.0), l("g2", 40.0)],
                vec![l("h1", 0.0), l("h2", 40.0)],
            ),
            (
                vec![l("g1", 1.0), l("g2", 41.0)],
                vec![l("h1", 1.0), l("h2", 41.0)],
            ),
            (
                vec![l("g1", 2.0), l("g2", 42.0)],
                vec![l("h2", 2.0), l("h1", 42.0)],
            ),
            (
                vec![l("g1", 3.0), l("g2", 43.0)],
                vec![l("h2", 3.0), l("h1", 43.0), l("h3", 90.0)],
            ),
            (vec![l("g1", 4.0)], vec![l("h2", 4.0), l("h3", 91.0)]),
            (vec![l("g1", 5.0)], vec![]),
        ];
        let s = clear_mot(&frames, &[], MatchBy::Iou(0.5)).summary;
        assert_eq!((s.idtp, s.idfp, s.idfn), (5, 6, 5), "{s:?}");
        assert!((s.idf1 - 10.0 / 21.0).abs() < 1e-12, "{s:?}");
        assert_eq!(s.id_switches, 2);
        assert!((s.mota - 0.5).abs() < 1e-12, "{s:?}");
        assert_eq!(clear_mot(&[], &[], MatchBy::Iou(0.5)).summary.idf1, 0.0);
    }
}
