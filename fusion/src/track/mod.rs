//! Object tracks across frames. [`Tracker`] keeps one track per road user in the ground plane
//! of the unit (fixed on its pole, so the sensor frame is a world frame): a constant-velocity
//! Kalman filter per track ([`crate::estimate::KalmanFilter`]), gating by the Mahalanobis
//! distance of the innovation, assignment of measurements to tracks by the Hungarian method
//! ([`assign`]), confirmation M of N (a track gets an id, and is reported, once it was seen M
//! times in its first N frames), coasting through short occlusions (predicted, not updated,
//! for a few frames, then deleted), and the class by vote over the track's measurements.
//! [`mot`] scores the ids against ground truth (CLEAR-MOT, IDF1). Knows nothing of detectors
//! or stores.

pub mod assign;
pub mod mot;

pub use mot::{
    clear_mot, mot_ignored, scene_ground_truth, GtObject, Labelled, MatchBy, MotReport, MotSummary,
    TrackError,
};

use crate::estimate::{DMatrix, DVector, KalmanFilter};
use crate::scene::Lanes;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};

/// Tracker settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackerConfig {
    /// Standard deviation of the white-noise acceleration that drives the constant-velocity
    /// model (braking, lane changes), m/s².
    pub accel_sigma_mps2: f64,
    /// Standard deviation of a measured position, per axis, metres.
    pub position_sigma_m: f64,
    /// Standard deviation of a new track's velocity, per axis, m/s.
    pub initial_speed_sigma_mps: f64,
    /// Gate: the largest squared Mahalanobis distance of a measurement from a track's
    /// predicted position (χ² with 2 degrees of freedom: 9.21 keeps 99 % of true pairs).
    pub gate_chi2: f64,
    /// M of M-of-N confirmation: hits a track needs within its first
    /// [`TrackerConfig::confirm_window`] frames to be confirmed (get an id).
    pub confirm_hits: usize,
    /// N of M-of-N confirmation, frames (at most 64); a track not confirmed by then is deleted.
    pub confirm_window: usize,
    /// Frames a confirmed track may go unseen (predicted, not updated) before it is deleted.
    pub max_coast_frames: usize,
    /// Measurements farther than this to either side of the unit are not tracked (buildings,
    /// trees and parked cars beside the road), metres.
    pub max_lateral_m: f64,
    /// Measurements nearer than this ahead of the unit are not tracked (a box that fills the
    /// image: spray, a wiper, an insect on the lens), metres.
    pub min_range_m: f64,
    /// Measurements farther ahead than this are not tracked, metres.
    pub max_range_m: f64,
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
            accel_sigma_mps2: 5.0,
            position_sigma_m: 0.3,
            initial_speed_sigma_mps: 10.0,
            gate_chi2: 9.21,
            confirm_hits: 5,
            confirm_window: 7,
            max_coast_frames: 6,
            max_lateral_m: 10.0,
            min_range_m: 4.0,
            max_range_m: 80.0,
            merge_m: 2.0,
            lane_settle_s: 1.0,
            course_min_mps: 1.0,
        }
    }
}

/// One measurement given to the tracker: a position in the unit's ground plane, a class key
/// (measurements only join tracks of the same key) and a finer label the track votes on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Position (x forward, y left), metres.
    pub xy_m: [f64; 2],
    /// Class key (e.g. 1 vehicle, 2 person).
    pub class: i64,
    /// Label within the class key (e.g. car, van, truck), voted on by the track.
    pub label: i64,
}

/// Measurements of any classes closer than this are one road user: no two fit on one spot
/// (a pedestrian's centre is more than half a car's width from the car's), metres.
pub const SAME_SPOT_M: f64 = 0.5;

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
            let d = (ms[k].xy_m[0] - m.xy_m[0]).hypot(ms[k].xy_m[1] - m.xy_m[1]);
            d < radius_m && (ms[k].class == m.class || d < SAME_SPOT_M)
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
    /// The track's id, `None` while the track is not confirmed (or the measurement is outside
    /// the tracked region): such a measurement is not reported.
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
    /// The label most of the track's measurements had (the first such on a tie).
    pub label: i64,
}

#[derive(Debug, Clone)]
struct Track {
    id: Option<u64>,
    class: i64,
    kf: KalmanFilter,
    course: Option<f64>,
    /// Frame the filter is predicted to.
    frame: usize,
    /// Frames since the track began, counting its first.
    age: usize,
    hits: usize,
    /// Frames unseen in a row.
    misses: usize,
    /// Hits per label, with the frame of the label's first hit (ties go to the earlier).
    votes: BTreeMap<i64, (usize, usize)>,
}

impl Track {
    fn label(&self) -> i64 {
        self.votes
            .iter()
            .max_by(|a, b| a.1 .0.cmp(&b.1 .0).then(b.1 .1.cmp(&a.1 .1)))
            .map_or(0, |(l, _)| *l)
    }

    fn output(&self) -> TrackOutput {
        TrackOutput {
            id: self.id,
            xy_m: [self.kf.x[0], self.kf.x[1]],
            velocity_mps: (self.hits >= 2).then(|| [self.kf.x[2], self.kf.x[3]]),
            course_rad: self.course,
            label: self.label(),
        }
    }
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

/// Cost of a track–measurement pair outside the gate: above any gated pair, so the
/// assignment first pairs as many gated ones as it can; such a pair is then left unpaired.
const FORBIDDEN: f64 = 1e6;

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

    /// Tracks alive now (confirmed or not, coasting or not).
    pub fn live_tracks(&self) -> usize {
        self.tracks.len()
    }

    /// Confirmed tracks alive now.
    pub fn confirmed_tracks(&self) -> usize {
        self.tracks.iter().filter(|t| t.id.is_some()).count()
    }

    /// The ids of the confirmed tracks alive now.
    pub fn ids(&self) -> impl Iterator<Item = u64> + '_ {
        self.tracks.iter().filter_map(|t| t.id)
    }

    /// Whether `m` lies in the tracked region (the road corridor of
    /// [`TrackerConfig::max_lateral_m`], [`TrackerConfig::min_range_m`] and
    /// [`TrackerConfig::max_range_m`]); a measurement outside it never makes a track.
    pub fn covers(&self, m: &Measurement) -> bool {
        let c = &self.config;
        m.xy_m[0].is_finite()
            && m.xy_m[1].is_finite()
            && m.xy_m[0] >= c.min_range_m
            && m.xy_m[0] <= c.max_range_m
            && m.xy_m[1].abs() <= c.max_lateral_m
    }

    /// A new track's filter at `xy` (zero velocity, uncertain); `None` for a non-finite one.
    fn birth(&self, xy: [f64; 2], dt_s: f64) -> Option<KalmanFilter> {
        let c = &self.config;
        let cv = KalmanFilter::constant_velocity(
            2,
            dt_s,
            c.accel_sigma_mps2.powi(2),
            c.position_sigma_m.powi(2),
            1.0,
        );
        let sp = c.position_sigma_m.powi(2);
        let sv = c.initial_speed_sigma_mps.powi(2);
        let p0 = DMatrix::from_diagonal(&DVector::from_vec(vec![sp, sp, sv, sv]));
        let x0 = DVector::from_vec(vec![xy[0], xy[1], 0.0, 0.0]);
        KalmanFilter::new(x0, p0, cv.f, cv.q, cv.h, cv.r).ok()
    }

    /// Predicts every track to `frame`, `dt_s` seconds per frame.
    fn predict(&mut self, frame: usize, dt_s: f64) {
        let q = self.config.accel_sigma_mps2.powi(2);
        for t in &mut self.tracks {
            let gap = frame.saturating_sub(t.frame);
            if gap == 0 {
                continue;
            }
            let cv = KalmanFilter::constant_velocity(2, gap as f64 * dt_s, q, 1.0, 1.0);
            t.kf.f = cv.f;
            t.kf.q = cv.q;
            t.kf.predict();
            t.frame = frame;
            t.age += gap;
            t.misses += gap;
        }
    }

    /// Cost of pairing track `t` with measurement `m`: the innovation's negative
    /// log-likelihood (squared Mahalanobis distance + ln det S), or `None` outside the gate.
    fn pair_cost(&self, t: &Track, m: &Measurement) -> Option<f64> {
        if m.class != t.class {
            return None;
        }
        let p = &t.kf.p;
        let r = &t.kf.r;
        let s = [
            [p[(0, 0)] + r[(0, 0)], p[(0, 1)] + r[(0, 1)]],
            [p[(1, 0)] + r[(1, 0)], p[(1, 1)] + r[(1, 1)]],
        ];
        let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        if !det.is_finite() || det <= 0.0 {
            return None;
        }
        let y = [m.xy_m[0] - t.kf.x[0], m.xy_m[1] - t.kf.x[1]];
        let d2 = (s[1][1] * y[0] * y[0] - (s[0][1] + s[1][0]) * y[0] * y[1]
            + s[0][0] * y[1] * y[1])
            / det;
        (d2 <= self.config.gate_chi2).then(|| d2 + det.ln())
    }

    /// Associates the measurements of frame `frame` (frame period `dt_s`) with the tracks and
    /// returns one output per measurement, in order. A frame index at or before the last one
    /// (a replay) starts afresh.
    pub fn update(&mut self, frame: usize, dt_s: f64, ms: &[Measurement]) -> Vec<TrackOutput> {
        if self.last_frame.is_some_and(|l| frame <= l) {
            self.reset();
        }
        self.last_frame = Some(frame);
        self.predict(frame, dt_s);
        let c = self.config;
        let tracked: Vec<usize> = (0..ms.len()).filter(|&i| self.covers(&ms[i])).collect();
        // confirmed tracks first at equal likelihood: keeping an id beats starting one
        let cost: Vec<Vec<f64>> = self
            .tracks
            .iter()
            .map(|t| {
                let bias = if t.id.is_some() { 0.0 } else { 1.0 };
                tracked
                    .iter()
                    .map(|&mi| self.pair_cost(t, &ms[mi]).map_or(FORBIDDEN, |k| k + bias))
                    .collect()
            })
            .collect();
        let mut meas_track: Vec<Option<usize>> = vec![None; ms.len()];
        for (ti, col) in assign::min_cost_assignment(&cost).into_iter().enumerate() {
            if let Some(k) = col.filter(|&k| cost[ti][k] < FORBIDDEN) {
                meas_track[tracked[k]] = Some(ti);
            }
        }
        let mut out = vec![
            TrackOutput {
                id: None,
                xy_m: [0.0, 0.0],
                velocity_mps: None,
                course_rad: None,
                label: 0,
            };
            ms.len()
        ];
        for &mi in &tracked {
            let m = &ms[mi];
            let ti = match meas_track[mi] {
                Some(ti) => {
                    let z = DVector::from_vec(vec![m.xy_m[0], m.xy_m[1]]);
                    if self.tracks[ti].kf.update(&z).is_err() {
                        // a degenerate innovation: the measurement is left out, the track coasts
                        out[mi] = TrackOutput {
                            id: None,
                            xy_m: m.xy_m,
                            label: m.label,
                            ..out[mi]
                        };
                        continue;
                    }
                    ti
                }
                None => {
                    let Some(kf) = self.birth(m.xy_m, dt_s) else {
                        continue;
                    };
                    self.tracks.push(Track {
                        id: None,
                        class: m.class,
                        kf,
                        course: None,
                        frame,
                        age: 1,
                        hits: 0,
                        misses: 1,
                        votes: BTreeMap::new(),
                    });
                    self.tracks.len() - 1
                }
            };
            let t = &mut self.tracks[ti];
            t.hits += 1;
            t.misses = 0;
            let v = t.votes.entry(m.label).or_insert((0, frame));
            v.0 += 1;
            let vel = [t.kf.x[2], t.kf.x[3]];
            if t.hits >= 2 && vel[0].hypot(vel[1]) >= c.course_min_mps {
                t.course = Some(vel[1].atan2(vel[0]));
            }
            if t.id.is_none()
                && t.hits >= c.confirm_hits.max(1)
                && t.age <= c.confirm_window.max(c.confirm_hits)
            {
                t.id = Some(self.next_id);
                self.next_id += 1;
            }
            out[mi] = t.output();
        }
        // a tentative track dies once it can no longer be confirmed in its window (a blip
        // must not hold a gate open for the next road user that passes); a confirmed one
        // coasts
        let window = c.confirm_window.max(c.confirm_hits);
        let need = c.confirm_hits.max(1);
        self.tracks.retain(|t| match t.id {
            Some(_) => t.misses <= c.max_coast_frames,
            None => t.hits + window.saturating_sub(t.age) >= need && t.age < window,
        });
        out
    }
}

/// How far past the line between two lanes a track must be to switch lanes at once, metres.
const LANE_HYSTERESIS_M: f64 = 0.5;

/// Sticky lanes per track: a track keeps its lane until it is [`LANE_HYSTERESIS_M`] past the
/// line into another lane, or its nearest lane has been another one for `settle_s`, so during
/// a lane change the offset from the old lane's centre grows past half the lane width (what a
/// lane-crossing rule looks for) instead of jumping to the new lane's centre at the line. The
/// lanes are the scene's ([`Lanes`]); with none, no track has a lane.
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

    /// Forgets the tracks not in `alive` (those the tracker dropped), so a long-running
    /// unit keeps state for the tracks in view only.
    pub fn keep_only(&mut self, alive: impl IntoIterator<Item = u64>) {
        let alive: std::collections::HashSet<u64> = alive.into_iter().collect();
        self.lanes.retain(|id, _| alive.contains(id));
    }

    /// Tracks with a lane kept.
    pub fn len(&self) -> usize {
        self.lanes.len()
    }

    /// Whether no track has a lane kept.
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// The lane id and the offset from its centre line (metres, + right of travel) of track
    /// `id` at ground-plane position `xy_m` and time `t_s`, on `road`; `None` off its lanes.
    pub fn assign(
        &mut self,
        road: &Lanes,
        id: u64,
        xy_m: [f64; 2],
        t_s: f64,
        settle_s: f64,
    ) -> Option<(String, f64)> {
        let Some((nearest, _)) = road.nearest(xy_m) else {
            self.lanes.remove(&id);
            return None;
        };
        let e = self.lanes.entry(id).or_insert((nearest, None));
        let kept = road.lanes.get(e.0).map_or(0.0, |l| l.width_m);
        let kept_off = road.offset_from(e.0, xy_m).unwrap_or(f64::INFINITY);
        if nearest == e.0 {
            e.1 = None;
        } else if kept_off.abs() > kept / 2.0 + LANE_HYSTERESIS_M {
            // well past the line: a lane change, not noise at the line
            *e = (nearest, None);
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
        let lane = road.lanes.get(e.0)?;
        Some((lane.id.clone(), road.offset_from(e.0, xy_m)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(x: f64, y: f64) -> Measurement {
        Measurement {
            xy_m: [x, y],
            class: 1,
            label: 0,
        }
    }

    fn quick() -> TrackerConfig {
        TrackerConfig {
            confirm_hits: 2,
            confirm_window: 3,
            ..TrackerConfig::default()
        }
    }

    #[test]
    fn two_opposing_lanes_keep_their_ids_through_an_occlusion() {
        let mut t = Tracker::new(quick());
        let mut ids_a = Vec::new();
        let mut ids_b = Vec::new();
        for f in 0..30 {
            let a = m(10.0 + 1.5 * f as f64, -1.75);
            let b = m(60.0 - 1.5 * f as f64, 1.75);
            // frames 10..13: `a` is not seen (occluded); the tracks pass each other at f = 17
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
        // not reported on the first hit, then one id each for the whole run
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
    fn the_hungarian_assignment_beats_the_nearest_pair() {
        // two tracks 2 m apart side by side; next frame one measurement sits between them
        // and one beyond the second: nearest-first gives the middle one to the second track
        // and leaves the far one unpaired (a new track), the least total pairs both
        let mut t = Tracker::new(TrackerConfig {
            confirm_hits: 1,
            confirm_window: 1,
            position_sigma_m: 0.4,
            ..TrackerConfig::default()
        });
        let first = t.update(0, 0.1, &[m(20.0, 0.0), m(20.0, 2.0)]);
        let next = t.update(1, 0.1, &[m(20.0, 1.1), m(20.0, 3.0)]);
        assert_eq!(next[0].id, first[0].id, "{first:?} {next:?}");
        assert_eq!(next[1].id, first[1].id, "{first:?} {next:?}");
        assert_eq!(t.live_tracks(), 2);
    }

    #[test]
    fn a_vehicle_that_stops_keeps_its_course_and_coasting_ends() {
        let mut t = Tracker::new(quick());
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
        // it coasts `max_coast_frames` unseen frames and comes back with its id, and is
        // deleted after one more
        let id = o.id;
        for _ in 0..t.config.max_coast_frames {
            assert!(t.update(f, 0.1, &[]).is_empty());
            f += 1;
        }
        assert_eq!(t.update(f, 0.1, &[m(20.0, 8.0)])[0].id, id);
        f += 1;
        for _ in 0..=t.config.max_coast_frames {
            t.update(f, 0.1, &[]);
            f += 1;
        }
        assert_eq!(t.live_tracks(), 0);
        let back = t.update(f, 0.1, &[m(20.0, 8.0)])[0];
        assert_eq!(back.id, None);
    }

    #[test]
    fn a_track_is_reported_once_confirmed_m_of_n() {
        let c = TrackerConfig {
            confirm_hits: 3,
            confirm_window: 5,
            ..TrackerConfig::default()
        };
        // seen in frames 0, 2, 4 (3 of 5): confirmed at frame 4
        let mut t = Tracker::new(c);
        assert_eq!(t.update(0, 0.1, &[m(30.0, 1.0)])[0].id, None);
        t.update(1, 0.1, &[]);
        assert_eq!(t.update(2, 0.1, &[m(30.0, 1.0)])[0].id, None);
        t.update(3, 0.1, &[]);
        assert_eq!(t.update(4, 0.1, &[m(30.0, 1.0)])[0].id, Some(1));
        assert_eq!(t.confirmed_tracks(), 1);
        // seen in frames 0 and 3 only (2 of 5): never confirmed, and deleted once frame 4
        // leaves it short; ids are never reused
        let mut t = Tracker::new(c);
        t.update(0, 0.1, &[m(30.0, 1.0)]);
        t.update(1, 0.1, &[]);
        t.update(2, 0.1, &[]);
        t.update(3, 0.1, &[m(30.0, 1.0)]);
        t.update(4, 0.1, &[]);
        assert_eq!(t.live_tracks(), 0);
        t.reset();
        for f in 0..3 {
            t.update(f, 0.1, &[m(30.0, 5.0)]);
        }
        assert_eq!(t.update(3, 0.1, &[m(30.0, 5.0)])[0].id, Some(1));
        t.reset();
        for f in 0..3 {
            t.update(f, 0.1, &[m(30.0, 5.0)]);
        }
        assert_eq!(t.update(3, 0.1, &[m(30.0, 5.0)])[0].id, Some(2));
        // a different class never joins the track
        let o = t.update(
            4,
            0.1,
            &[Measurement {
                xy_m: [30.0, 5.0],
                class: 2,
                label: 0,
            }],
        );
        assert_eq!(o[0].id, None);
    }

    #[test]
    fn the_class_is_the_vote_and_clutter_outside_the_road_is_not_tracked() {
        let mut t = Tracker::new(quick());
        let labels = [4, 4, 5, 4, 5, 5, 5];
        let mut last = None;
        for (f, l) in labels.iter().enumerate() {
            let o = t.update(
                f,
                0.1,
                &[Measurement {
                    label: *l,
                    ..m(20.0, 0.0)
                }],
            );
            last = Some(o[0]);
        }
        // 4 of 7 say 5: the vote, not the last label, and a tie goes to the earlier label
        assert_eq!(last.unwrap().label, 5);
        let mut t = Tracker::new(quick());
        let o: Vec<TrackOutput> = [4, 5, 5, 4]
            .iter()
            .enumerate()
            .map(|(f, l)| {
                t.update(
                    f,
                    0.1,
                    &[Measurement {
                        label: *l,
                        ..m(20.0, 0.0)
                    }],
                )[0]
            })
            .collect();
        assert_eq!(o[3].label, 4);
        // a building 13 m beside the road, a box at 2 m, a NaN: never a track
        let c = TrackerConfig::default();
        let mut t = Tracker::new(TrackerConfig {
            confirm_hits: 1,
            confirm_window: 1,
            ..c
        });
        for f in 0..5 {
            let o = t.update(f, 0.1, &[m(30.0, 13.0), m(2.0, 0.0), m(f64::NAN, 0.0)]);
            assert!(o.iter().all(|o| o.id.is_none()), "{o:?}");
        }
        assert_eq!(t.live_tracks(), 0);
    }

    #[test]
    fn nearby_measurements_of_one_class_merge_into_the_best() {
        let p = |x: f64, c: i64| Measurement {
            xy_m: [x, 0.0],
            class: c,
            label: 0,
        };
        let ms = [p(10.0, 1), p(11.0, 1), p(11.5, 2), p(20.0, 1)];
        assert_eq!(merge_nearby(&ms, &[0.3, 0.9, 0.5, 0.1], 2.0), vec![1, 2, 3]);
        assert_eq!(
            merge_nearby(&ms, &[0.3, 0.9, 0.5, 0.1], 0.5),
            vec![0, 1, 2, 3]
        );
        // two boxes of one pedestrian, one classed a vehicle (its box joined to a van's), at
        // one spot: one road user, whatever the classes; half a metre apart they are two
        let ms = [p(7.5, 2), p(7.6, 1), p(8.1, 1)];
        assert_eq!(merge_nearby(&ms, &[0.9, 0.5, 0.4], 2.0), vec![0, 2]);
    }

    #[test]
    fn a_lane_change_keeps_the_old_lane_until_past_the_line() {
        const LANE_WIDTH_M: f64 = 3.5;
        let road = Lanes {
            lanes: (0..4)
                .map(|k| crate::scene::Lane {
                    id: format!("L{}", k + 1),
                    width_m: LANE_WIDTH_M,
                    centre_m: vec![
                        [-50.0, -5.25 + k as f64 * LANE_WIDTH_M],
                        [200.0, -5.25 + k as f64 * LANE_WIDTH_M],
                    ],
                })
                .collect(),
        };
        let mut k = LaneKeeper::new();
        let y0 = -5.25;
        let mut offs = Vec::new();
        let mut lanes = Vec::new();
        for f in 0..40 {
            let t = f as f64 * 0.1;
            // a smooth move of one lane width between 1 s and 2 s
            let y = y0 + LANE_WIDTH_M * ((t - 1.0).clamp(0.0, 1.0));
            let (l, off) = k.assign(&road, 7, [20.0, y], t, 1.0).unwrap_or_default();
            offs.push(off);
            lanes.push(l);
        }
        assert_eq!(lanes[0], "L1");
        assert_eq!(lanes[39], "L2");
        // one switch, after the offset from the old centre passed half a lane (1.75 m) and
        // the hysteresis, and before the new centre: the offset's sign flips there (what the
        // runtime's lane change looks for)
        let s = lanes.iter().position(|l| l == "L2").unwrap();
        assert!(lanes[s..].iter().all(|l| l == "L2"), "{lanes:?}");
        assert!(offs[s - 1] < -1.9, "{offs:?}");
        assert!(offs[s] > 0.0, "{offs:?}");
        // noise at the line does not switch before the settle time
        let mut k = LaneKeeper::new();
        let line = y0 + LANE_WIDTH_M / 2.0;
        for f in 0..9 {
            let y = if f % 2 == 0 { line - 0.2 } else { line + 0.2 };
            let (l, _) = k
                .assign(&road, 8, [20.0, y], f as f64 * 0.1, 1.0)
                .unwrap_or_default();
            assert_eq!(l, "L1", "frame {f}");
        }
        assert_eq!(k.assign(&road, 7, [20.0, 40.0], 5.0, 1.0), None);
        // a dropped track's lane is forgotten: the same id starts over in its nearest lane
        assert!(k.assign(&road, 8, [20.0, line + 0.2], 1.0, 1.0).is_some());
        assert_eq!(k.len(), 1);
        k.keep_only([3]);
        assert!(k.is_empty());
        let (l, _) = k.assign(&road, 8, [20.0, line + 0.2], 1.1, 1.0).unwrap();
        assert_eq!(l, "L2", "a fresh track takes its nearest lane at once");
        // a road without lanes gives no lane
        assert_eq!(
            k.assign(&Lanes::default(), 9, [20.0, -5.25], 0.0, 1.0),
            None
        );
    }
}
