//! Object tracks across frames and their CLEAR-MOT evaluation. [`Tracker`] keeps one track per
//! road user in the sensor's ground plane: a constant-velocity prediction (alpha–beta filter),
//! gating on the predicted position, greedy global-nearest association with a distance
//! threshold, a coast period of missed frames before a track dies, and a minimum number of hits
//! before a track is born (gets an id). [`clear_mot`] scores hypothesis ids against
//! ground-truth ids (IDSW, fragmentations, MOTA, the fraction of ground-truth tracks covered by
//! one id for most of their life); [`scene_ground_truth`] reads those ids for a rendered scene
//! from its track file and KITTI labels. Knows nothing of detectors or stores.

use crate::boxes::{iou, BoxXyxy, IouConvention};
use crate::sensors::{self, SensorError};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Tracker settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackerConfig {
    /// Gate around the predicted position, metres, for a track seen in the previous frame.
    pub gate_m: f64,
    /// Extra gate per frame since the track was last seen, metres.
    pub gate_growth_m: f64,
    /// Frames a track may go unseen before it dies (the coast period).
    pub max_coast_frames: usize,
    /// Hits before a track is born and gets an id.
    pub min_hits: usize,
    /// Position gain of the alpha–beta filter, in (0, 1].
    pub alpha: f64,
    /// Velocity gain of the alpha–beta filter, in [0, 1].
    pub beta: f64,
    /// Measurements of one class closer than this are one road user ([`merge_nearby`]).
    pub merge_m: f64,
    /// Seconds in a new lane before a track's lane switches ([`LaneKeeper`]).
    pub lane_settle_s: f64,
    /// Speed at and above which the filtered velocity gives a track's course, m/s; below it
    /// (a standstill, where the velocity is mostly position noise) the course is kept.
    pub course_min_mps: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            gate_m: 2.5,
            gate_growth_m: 1.0,
            max_coast_frames: 6,
            min_hits: 1,
            alpha: 0.6,
            beta: 0.25,
            merge_m: 2.0,
            lane_settle_s: 1.0,
            course_min_mps: 1.0,
        }
    }
}

/// One measurement given to the tracker: a position in the sensor's ground plane and a class
/// key (measurements only join tracks of the same key).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Position (x forward, y left), metres.
    pub xy_m: [f64; 2],
    /// Class key (e.g. 1 vehicle, 2 person).
    pub class: i64,
}

/// Ground-plane non-maximum suppression: the indices of the measurements to keep, best score
/// first, dropping any within `radius_m` of a kept one of the same class (two branches' boxes
/// on one road user give one position, and must give one track).
pub fn merge_nearby(ms: &[Measurement], scores: &[f64], radius_m: f64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..ms.len()).collect();
    let score = |i: usize| scores.get(i).copied().unwrap_or(0.0);
    order.sort_by(|a, b| score(*b).total_cmp(&score(*a)).then(a.cmp(b)));
    let mut kept: Vec<usize> = Vec::new();
    for i in order {
        let m = ms[i];
        let near = kept.iter().any(|&k| {
            ms[k].class == m.class
                && (ms[k].xy_m[0] - m.xy_m[0]).hypot(ms[k].xy_m[1] - m.xy_m[1]) < radius_m
        });
        if !near {
            kept.push(i);
        }
    }
    kept.sort_unstable();
    kept
}

/// What the tracker says of one measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackOutput {
    /// The track's id, `None` while the track is not yet born (fewer than `min_hits` hits).
    pub id: Option<u64>,
    /// Filtered position, metres.
    pub xy_m: [f64; 2],
    /// Filtered velocity (x, y), metres per second; `None` on a track's first hit.
    pub velocity_mps: Option<[f64; 2]>,
    /// Direction of travel in the sensor frame, radians (0 = +x, anticlockwise): of the
    /// filtered velocity while it is at least [`TrackerConfig::course_min_mps`], else the
    /// last such direction — a vehicle that stops keeps the way it faces; `None` until the
    /// track has moved that fast.
    pub course_rad: Option<f64>,
}

#[derive(Debug, Clone)]
struct Track {
    id: Option<u64>,
    class: i64,
    xy: [f64; 2],
    v: Option<[f64; 2]>,
    course: Option<f64>,
    frame: usize,
    hits: usize,
}

/// Multi-object tracker over frames (see the module docs).
#[derive(Debug, Clone)]
pub struct Tracker {
    /// Settings.
    pub config: TrackerConfig,
    tracks: Vec<Track>,
    next_id: u64,
    last_frame: Option<usize>,
}

impl Tracker {
    /// An empty tracker.
    pub fn new(config: TrackerConfig) -> Self {
        Tracker {
            config,
            tracks: Vec::new(),
            next_id: 1,
            last_frame: None,
        }
    }

    /// Drops every track (ids keep counting up, so an id is never reused).
    pub fn reset(&mut self) {
        self.tracks.clear();
        self.last_frame = None;
    }

    /// The last frame given to [`Tracker::update`].
    pub fn last_frame(&self) -> Option<usize> {
        self.last_frame
    }

    /// Tracks alive now (born or not).
    pub fn live_tracks(&self) -> usize {
        self.tracks.len()
    }

    fn predict(&self, t: &Track, frame: usize, dt_s: f64) -> [f64; 2] {
        let dt = frame.saturating_sub(t.frame) as f64 * dt_s;
        match t.v {
            Some(v) => [t.xy[0] + v[0] * dt, t.xy[1] + v[1] * dt],
            None => t.xy,
        }
    }

    /// Associates the measurements of frame `frame` (frame period `dt_s`) with the tracks and
    /// returns one output per measurement, in order. A frame index at or before the last one
    /// (a replay) starts afresh.
    pub fn update(&mut self, frame: usize, dt_s: f64, ms: &[Measurement]) -> Vec<TrackOutput> {
        if self.last_frame.is_some_and(|l| frame <= l) {
            self.reset();
        }
        self.last_frame = Some(frame);
        let c = self.config;
        // every (cost, track, measurement) pair inside its gate, cheapest first
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            let p = self.predict(t, frame, dt_s);
            let gap = frame.saturating_sub(t.frame).max(1) as f64;
            let gate = c.gate_m + c.gate_growth_m * (gap - 1.0);
            for (mi, m) in ms.iter().enumerate() {
                if m.class != t.class {
                    continue;
                }
                let d = (p[0] - m.xy_m[0]).hypot(p[1] - m.xy_m[1]);
                if d < gate {
                    // born tracks first at equal distance: prefer keeping an id
                    let bias = if t.id.is_some() { 0.0 } else { 0.25 };
                    pairs.push((d + bias, ti, mi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut track_used = vec![false; self.tracks.len()];
        let mut meas_track: Vec<Option<usize>> = vec![None; ms.len()];
        for (_, ti, mi) in pairs {
            if track_used[ti] || meas_track[mi].is_some() {
                continue;
            }
            track_used[ti] = true;
            meas_track[mi] = Some(ti);
        }
        let mut out = Vec::with_capacity(ms.len());
        for (mi, m) in ms.iter().enumerate() {
            let ti = match meas_track[mi] {
                Some(ti) => {
                    let pred = self.predict(&self.tracks[ti], frame, dt_s);
                    let t = &mut self.tracks[ti];
                    let dt = frame.saturating_sub(t.frame).max(1) as f64 * dt_s;
                    let r = [m.xy_m[0] - pred[0], m.xy_m[1] - pred[1]];
                    match t.v {
                        Some(v) => {
                            t.v = Some([v[0] + c.beta * r[0] / dt, v[1] + c.beta * r[1] / dt]);
                            t.xy = [pred[0] + c.alpha * r[0], pred[1] + c.alpha * r[1]];
                        }
                        None => {
                            t.v = Some([(m.xy_m[0] - t.xy[0]) / dt, (m.xy_m[1] - t.xy[1]) / dt]);
                            t.xy = m.xy_m;
                        }
                    }
                    if let Some(v) = t.v.filter(|v| v[0].hypot(v[1]) >= c.course_min_mps) {
                        t.course = Some(v[1].atan2(v[0]));
                    }
                    t.frame = frame;
                    t.hits += 1;
                    ti
                }
                None => {
                    self.tracks.push(Track {
                        id: None,
                        class: m.class,
                        xy: m.xy_m,
                        v: None,
                        course: None,
                        frame,
                        hits: 1,
                    });
                    self.tracks.len() - 1
                }
            };
            let t = &mut self.tracks[ti];
            if t.id.is_none() && t.hits >= c.min_hits.max(1) {
                t.id = Some(self.next_id);
                self.next_id += 1;
            }
            out.push(TrackOutput {
                id: t.id,
                xy_m: t.xy,
                velocity_mps: t.v,
                course_rad: t.course,
            });
        }
        // a track not yet born, or seen once, dies at its first miss (a one-frame blip must
        // not hold a gate open for the next road user that passes); a confirmed one coasts
        let coast = c.max_coast_frames;
        self.tracks.retain(|t| {
            let gap = frame.saturating_sub(t.frame);
            if t.id.is_none() || t.hits < 2 {
                gap == 0
            } else {
                gap <= coast
            }
        });
        out
    }
}

/// Sticky lanes per track: a track keeps its lane until its nearest lane has been another one
/// for `settle_s`, so during a lane change the offset from the old lane's centre grows past
/// half the lane width (what a lane-crossing rule looks for) instead of jumping to the new
/// lane's centre at the line. Lanes are `FIRST_LANE_Y_M + k · LANE_WIDTH_M`, k < `LANES`
/// ([`crate::synth`]'s road), named `L1`…
#[derive(Debug, Clone, Default)]
pub struct LaneKeeper {
    lanes: HashMap<u64, (usize, Option<(usize, f64)>)>,
}

impl LaneKeeper {
    /// An empty keeper.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets every track.
    pub fn reset(&mut self) {
        self.lanes.clear();
    }

    /// The lane name and the offset `centre − y` (metres) of track `id` at lateral position
    /// `y_m` and time `t_s`; `None` off the road.
    pub fn assign(&mut self, id: u64, y_m: f64, t_s: f64, settle_s: f64) -> Option<(String, f64)> {
        use crate::synth::{FIRST_LANE_Y_M, LANES, LANE_WIDTH_M};
        let k = ((y_m - FIRST_LANE_Y_M) / LANE_WIDTH_M + 0.5).floor();
        if k < 0.0 || k >= LANES as f64 {
            self.lanes.remove(&id);
            return None;
        }
        let nearest = k as usize;
        let e = self.lanes.entry(id).or_insert((nearest, None));
        if nearest == e.0 {
            e.1 = None;
        } else {
            match e.1 {
                Some((cand, since)) if cand == nearest => {
                    if t_s - since >= settle_s - 1e-9 {
                        *e = (nearest, None);
                    }
                }
                _ => e.1 = Some((nearest, t_s)),
            }
        }
        let centre = FIRST_LANE_Y_M + e.0 as f64 * LANE_WIDTH_M;
        Some((format!("L{}", e.0 + 1), centre - y_m))
    }
}

/// CLEAR-MOT numbers of a tracking run.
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

    fn m(x: f64, y: f64) -> Measurement {
        Measurement {
            xy_m: [x, y],
            class: 1,
        }
    }

    #[test]
    fn two_crossing_lanes_keep_their_ids_through_a_gap() {
        let mut t = Tracker::new(TrackerConfig {
            min_hits: 2,
            ..TrackerConfig::default()
        });
        let mut ids_a = Vec::new();
        let mut ids_b = Vec::new();
        for f in 0..30 {
            let a = m(10.0 + 1.5 * f as f64, -1.75);
            let b = m(60.0 - 1.5 * f as f64, 1.75);
            // frames 10..13: `a` is not seen (occluded)
            let ms: Vec<Measurement> = if (10..13).contains(&f) {
                vec![b]
            } else {
                vec![a, b]
            };
            let o = t.update(f, 0.1, &ms);
            if ms.len() == 2 {
                ids_a.push(o[0].id);
                ids_b.push(o[1].id);
            } else {
                ids_b.push(o[0].id);
            }
        }
        // not born on the first hit, then one id each for the whole run
        assert_eq!(ids_a[0], None);
        assert!(ids_a[1..].iter().all(|i| *i == ids_a[1] && i.is_some()));
        assert!(ids_b[1..].iter().all(|i| *i == ids_b[1] && i.is_some()));
        assert_ne!(ids_a[1], ids_b[1]);
        // the filtered velocity of `a` is ≈ 15 m/s forward
        let o = t.update(30, 0.1, &[m(55.0, -1.75)]);
        let v = o[0].velocity_mps.unwrap_or([0.0, 0.0]);
        assert!((v[0] - 15.0).abs() < 1.5 && v[1].abs() < 1.0, "{v:?}");
    }

    #[test]
    fn a_vehicle_that_stops_keeps_its_course_and_a_single_hit_does_not_coast() {
        let mut t = Tracker::new(TrackerConfig::default());
        // drives along +y at 8 m/s for 1 s, then stands with 5 cm of position noise
        let mut f = 0;
        for k in 0..10 {
            t.update(f, 0.1, &[m(20.0, 0.8 * k as f64)]);
            f += 1;
        }
        let mut last = None;
        for k in 0..60 {
            let n = if k % 2 == 0 { 0.05 } else { -0.05 };
            last = Some(t.update(f, 0.1, &[m(20.0 + n, 8.0 - n)])[0]);
            f += 1;
        }
        let o = last.unwrap();
        let v = o.velocity_mps.unwrap();
        assert!(v[0].hypot(v[1]) < 0.5, "{v:?}");
        let c = o.course_rad.unwrap();
        assert!((c - std::f64::consts::FRAC_PI_2).abs() < 0.1, "{c}");
        // a track seen once is born (min_hits 1) but dies at its first miss: the next
        // measurement near it starts a new track instead of taking over its id
        let mut t = Tracker::new(TrackerConfig::default());
        let a = t.update(0, 0.1, &[m(5.0, 0.0)])[0].id;
        t.update(1, 0.1, &[]);
        let b = t.update(2, 0.1, &[m(6.0, 1.0)])[0].id;
        assert!(a.is_some() && b.is_some() && a != b, "{a:?} {b:?}");
        assert!(t.update(3, 0.1, &[m(6.0, 1.0)])[0].course_rad.is_none());
        // a track seen twice coasts through a miss and keeps its id
        t.update(4, 0.1, &[]);
        assert_eq!(t.update(5, 0.1, &[m(6.0, 1.0)])[0].id, b);
    }

    #[test]
    fn a_one_frame_blip_never_gets_an_id_and_ids_are_not_reused() {
        let mut t = Tracker::new(TrackerConfig {
            min_hits: 2,
            ..TrackerConfig::default()
        });
        assert_eq!(t.update(0, 0.1, &[m(5.0, 0.0)])[0].id, None);
        assert_eq!(t.update(1, 0.1, &[m(30.0, 5.0)])[0].id, None);
        assert_eq!(t.update(2, 0.1, &[m(30.0, 5.0)])[0].id, Some(1));
        t.reset();
        t.update(0, 0.1, &[m(30.0, 5.0)]);
        assert_eq!(t.update(1, 0.1, &[m(30.0, 5.0)])[0].id, Some(2));
        // a different class never joins the track
        let o = t.update(
            2,
            0.1,
            &[Measurement {
                xy_m: [30.0, 5.0],
                class: 2,
            }],
        );
        assert_eq!(o[0].id, None);
    }

    #[test]
    fn nearby_measurements_of_one_class_merge_into_the_best() {
        let p = |x: f64, c: i64| Measurement {
            xy_m: [x, 0.0],
            class: c,
        };
        let ms = [p(10.0, 1), p(11.0, 1), p(11.5, 2), p(20.0, 1)];
        assert_eq!(merge_nearby(&ms, &[0.3, 0.9, 0.5, 0.1], 2.0), vec![1, 2, 3]);
        assert_eq!(
            merge_nearby(&ms, &[0.3, 0.9, 0.5, 0.1], 0.5),
            vec![0, 1, 2, 3]
        );
    }

    #[test]
    fn a_lane_change_keeps_the_old_lane_until_it_settles() {
        use crate::synth::{FIRST_LANE_Y_M, LANE_WIDTH_M};
        let mut k = LaneKeeper::new();
        let y0 = FIRST_LANE_Y_M;
        let mut max_off: f64 = 0.0;
        let mut lanes = Vec::new();
        for f in 0..40 {
            let t = f as f64 * 0.1;
            // a smooth move of one lane width between 1 s and 2 s
            let y = y0 + LANE_WIDTH_M * ((t - 1.0).clamp(0.0, 1.0));
            let (l, off) = k.assign(7, y, t, 1.0).unwrap_or_default();
            max_off = max_off.max(off.abs());
            lanes.push(l);
        }
        assert_eq!(lanes[0], "L1");
        assert_eq!(lanes[19], "L1");
        assert_eq!(lanes[39], "L2");
        // the offset from the old centre passes half a lane (1.75 m) before the switch
        assert!(max_off > 2.5, "{max_off}");
        assert_eq!(k.assign(7, 40.0, 5.0, 1.0), None);
    }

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
}
