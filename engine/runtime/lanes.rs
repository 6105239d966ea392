//! Lanes for rules: fills in an observation's `lane` and `lateral_offset_m` when the record
//! lacks them, gives each object its lane's half width, and follows each object's lane over
//! time to tell lane changes (the paper's Rule 1) from noise and from a road's segments.
//!
//! Where an observation's lane comes from, in this order: the record's own `lane` (an HD map
//! tracker, a perception stack or SUMO's FCD give it, with `lateral_offset_m` measured from
//! the lane the object is assigned to now); else the site file's lanes (the nearest centre line
//! among the lanes whose extent covers the position, see [`Site::nearest_lane`]); else lanes
//! estimated from the trajectories of moving objects (the paper's method: "the actual
//! boundaries of the lane are estimated from the actual positions of the moving objects").
//!
//! One lane-change semantics for every source ([`Track`]): an object's *settled* lane changes
//! once it has been observed in another lane without interruption for [`CHANGE_DWELL_US`]
//! (so an assignment that flickers at the boundary under position noise counts once). A
//! settled change is a *lane change* when it is lateral: for the record's lanes, the offset
//! jumps by more than [`JUMP_M`] with its sign flipped (the assignment switched at the
//! boundary) or `lane_index` changed; for the site's lanes, the new lane does not continue
//! the old one (`next` or geometry); estimated lanes are always side by side. A lane change is
//! reported from its confirmation for [`CHANGE_HOLD_US`], with the lane it left, the lane it
//! entered and its direction. An object unseen for [`HOME_MEMORY_US`] starts afresh.
//!
//! The estimate: the road axis is the circular mean heading of moving objects (speed above
//! 1 m/s); each position is projected on the axis' right normal; a histogram of these lateral
//! coordinates (0.25 m bins, smoothed over 1 m) has one peak per lane; the lane width is the
//! median gap between neighbouring peaks (3.5 m with a single peak) and the boundaries lie
//! half a width either side of each centre. It is computed once [`WARMUP`] moving
//! observations have been seen and refreshed every [`WARMUP`] more.

use super::obj::{Interner, Obj, Sym};
use super::site::{Site, END_MARGIN_M};

/// Moving observations collected before lanes are estimated.
pub const WARMUP: usize = 600;

/// How long an object must be seen in another lane, without a record back in its settled
/// lane, before that lane becomes its settled lane. Four to five records at 10 Hz: with
/// 0.3 m of position noise the assignment of an object crossing at 0.5 m/s flickers for about
/// a second around the boundary, and settles after the last flicker.
pub const CHANGE_DWELL_US: i64 = 400_000;

/// How long a confirmed lane change is reported (`lane_change(o)` true): the time the
/// object takes to settle in the new lane.
pub const CHANGE_HOLD_US: i64 = 1_000_000;

/// An offset that jumps by more than this (metres) with its sign flipped, at a switch of the
/// record's own lane, says the assignment moved across a boundary (a lateral move); a
/// smaller jump is a continuation onto the next segment of the same lane.
pub const JUMP_M: f64 = 1.0;

/// How long an object's lane is remembered after its last observation; after that it starts
/// afresh in the lane it is observed in, as a new object does.
pub const HOME_MEMORY_US: i64 = 5_000_000;

const NO_LANE: u32 = u32::MAX;

/// A confirmed lane change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneChange {
    /// The lane the object left.
    pub from: Sym,
    /// The lane it entered.
    pub to: Sym,
    /// `left` or `right` (interned), [`Sym::NONE`] when no source tells.
    pub direction: Sym,
    /// Time of the first record in the new lane (the crossing), microseconds.
    pub crossed_us: i64,
    /// Time the change was confirmed, microseconds.
    pub confirmed_us: i64,
}

/// One observation's lane evidence.
#[derive(Debug, Clone, Copy)]
struct Evidence {
    lane: Sym,
    /// Index of the lane in the site or the estimate, [`NO_LANE`] for a record's own lane
    /// that the site does not know.
    idx: u32,
    /// Offset from that lane's centre, metres (+ right), `NaN` when unknown.
    off: f64,
    /// The record's `lane_index`, `NaN` when absent.
    lane_index: f64,
}

/// How a settled change is judged.
#[derive(Clone, Copy)]
enum Source<'a> {
    Record,
    Site(&'a Site),
    Estimate(&'a Estimate),
}

/// One object's lane over time.
#[derive(Debug, Clone, Copy)]
pub struct Track {
    settled: Evidence,
    seen_us: i64,
    /// The latest evidence in the settled lane.
    last: Evidence,
    /// The lane the object may be moving to, with the settled lane's evidence just before
    /// the object left it, and the first evidence in the candidate.
    cand: Option<(Evidence, Evidence)>,
    cand_first_us: i64,
    /// Start of the current uninterrupted run of records in the candidate lane.
    run_since_us: i64,
    cand_last_us: i64,
    change: Option<LaneChange>,
}

impl Default for Track {
    fn default() -> Self {
        let none = Evidence {
            lane: Sym::NONE,
            idx: NO_LANE,
            off: f64::NAN,
            lane_index: f64::NAN,
        };
        Track {
            settled: none,
            seen_us: i64::MIN,
            last: none,
            cand: None,
            cand_first_us: i64::MIN,
            run_since_us: i64::MIN,
            cand_last_us: i64::MIN,
            change: None,
        }
    }
}

impl Track {
    fn fresh(&self, ts: i64) -> bool {
        !self.settled.lane.is_none() && ts.saturating_sub(self.seen_us) < HOME_MEMORY_US
    }

    /// Takes one observation. `force` switches at once (the settled lane no longer covers
    /// the position).
    fn observe(&mut self, ts: i64, ev: Evidence, force: bool, src: Source, dirs: (Sym, Sym)) {
        if !self.fresh(ts) {
            *self = Track {
                settled: ev,
                seen_us: ts,
                last: ev,
                ..Track::default()
            };
            return;
        }
        self.seen_us = ts;
        if ev.lane == self.settled.lane {
            self.last = ev;
            self.run_since_us = i64::MIN;
            if self.cand.is_some() && ts - self.cand_last_us >= CHANGE_DWELL_US {
                self.cand = None;
            }
            return;
        }
        match self.cand {
            Some((_, first)) if first.lane == ev.lane => {
                if self.run_since_us == i64::MIN {
                    self.run_since_us = ts;
                }
            }
            _ => {
                self.cand = Some((self.last, ev));
                self.cand_first_us = ts;
                self.run_since_us = ts;
            }
        }
        self.cand_last_us = ts;
        if !force && ts - self.run_since_us < CHANGE_DWELL_US {
            return;
        }
        let (before, first) = self.cand.unwrap_or((self.last, ev));
        if let Some(right) = judge(src, self.settled, before, first, ev) {
            self.change = Some(LaneChange {
                from: self.settled.lane,
                to: ev.lane,
                direction: match right {
                    Some(true) => dirs.1,
                    Some(false) => dirs.0,
                    None => Sym::NONE,
                },
                crossed_us: self.cand_first_us,
                confirmed_us: ts,
            });
        }
        self.settled = ev;
        self.last = ev;
        self.cand = None;
        self.run_since_us = i64::MIN;
    }

    /// The lane change being reported at `ts`, if any.
    fn change_at(&self, ts: i64) -> Option<LaneChange> {
        self.change
            .filter(|c| ts >= c.confirmed_us && ts - c.confirmed_us < CHANGE_HOLD_US)
    }
}

/// Whether the move from `settled` (last seen as `before`) into the lane first seen as
/// `first` and now as `now` is a lane change: `None` for a continuation, else the direction
/// (`Some(true)` right, `Some(false)` left, `None` unknown).
fn judge(
    src: Source,
    settled: Evidence,
    before: Evidence,
    first: Evidence,
    now: Evidence,
) -> Option<Option<bool>> {
    match src {
        Source::Record => {
            let (b, a) = (before.off, first.off);
            if b.is_finite() && a.is_finite() && (b - a).abs() > JUMP_M && b * a < 0.0 {
                // Right of the old centre, left of the new one: the object moved right.
                return Some(Some(b > 0.0));
            }
            let (bi, ai) = (before.lane_index, now.lane_index);
            if bi.is_finite() && ai.is_finite() && bi != ai {
                // Lanes numbered from the rightmost (0), as SUMO and OpenDRIVE's right side do.
                return Some(Some(ai < bi));
            }
            None
        }
        Source::Site(site) => {
            let (from, to) = (settled.idx as usize, now.idx as usize);
            if settled.idx == NO_LANE || now.idx == NO_LANE || site.continues(from, to) {
                return None;
            }
            // The old lane's offset of the latest position (the object now lies in the new
            // lane, about a width from the old centre); the last one in the old lane when
            // the old lane no longer covers it.
            let side = if before.off.is_finite() && before.off != 0.0 {
                before.off
            } else {
                -now.off
            };
            Some(side.is_finite().then_some(side > 0.0))
        }
        Source::Estimate(est) => {
            let (from, to) = (settled.idx as usize, now.idx as usize);
            match (est.centres.get(from), est.centres.get(to)) {
                (Some(f), Some(t)) => Some(Some(t > f)),
                _ => Some(None),
            }
        }
    }
}

/// Lane state: the site's lanes, or the estimate, and each object's [`Track`].
#[derive(Debug, Clone, Default)]
pub struct LaneModel {
    site: bool,
    origin: Option<(f64, f64)>,
    samples: Vec<(f64, f64, f64)>,
    heading_sum: (f64, f64),
    /// Estimated road axis heading (degrees) and lane centres (m, lateral coordinate).
    estimate: Option<Estimate>,
    tracks: Vec<Track>,
    lane_syms: Vec<Sym>,
    site_syms: Vec<Sym>,
    /// `left` and `right`, interned at the first frame.
    dirs: Option<(Sym, Sym)>,
    seen_moving: usize,
}

/// Lanes estimated from trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Road axis, degrees clockwise from north.
    pub heading_deg: f64,
    /// Lane centres on the right normal of the axis, metres, ascending.
    pub centres: Vec<f64>,
    /// Lane width, metres.
    pub width_m: f64,
}

const M_PER_DEG: f64 = 6_371_000.0 * std::f64::consts::PI / 180.0;

impl LaneModel {
    /// A model; `site` says whether a site file gives the lanes.
    pub fn new(site: bool) -> LaneModel {
        LaneModel {
            site,
            ..LaneModel::default()
        }
    }

    /// Whether half widths are available (a site, or an estimate so far).
    pub fn active(&self) -> bool {
        self.site || self.estimate.is_some() || self.seen_moving > 0
    }

    /// The current estimate, if any.
    pub fn estimate(&self) -> Option<&Estimate> {
        self.estimate.as_ref()
    }

    fn local(&mut self, lat: f64, lon: f64) -> (f64, f64) {
        let o = *self.origin.get_or_insert((lat, lon));
        (
            (lon - o.1) * M_PER_DEG * o.0.to_radians().cos(),
            (lat - o.0) * M_PER_DEG,
        )
    }

    fn lateral(&self, est: &Estimate, x: f64, y: f64) -> f64 {
        let h = est.heading_deg.to_radians();
        // Right normal of the direction (sin h, cos h) in (east, north).
        x * h.cos() - y * h.sin()
    }

    fn track(&mut self, obj: Sym) -> &mut Track {
        let idx = obj.0 as usize;
        if self.tracks.len() <= idx {
            self.tracks.resize(idx + 1, Track::default());
        }
        &mut self.tracks[idx]
    }

    /// The lane change object `obj` is making at `ts` (confirmed less than
    /// [`CHANGE_HOLD_US`] ago), if any.
    pub fn change_of(&self, obj: Sym, ts: i64) -> Option<LaneChange> {
        self.tracks.get(obj.0 as usize)?.change_at(ts)
    }

    /// Fills missing `lane` / `lateral_offset_m` of this frame's observations and follows
    /// each object's lane.
    pub fn enrich(&mut self, objs: &mut [Obj], site: Option<&Site>, syms: &mut Interner) {
        let dirs = *self
            .dirs
            .get_or_insert_with(|| (syms.intern("left"), syms.intern("right")));
        if let Some(site) = site {
            if self.site_syms.len() != site.lanes.len() {
                self.site_syms = site.lanes.iter().map(|l| syms.intern(&l.id)).collect();
            }
            for o in objs.iter_mut() {
                self.enrich_on_site(o, site, syms, dirs);
            }
            return;
        }
        for o in objs.iter() {
            if o.speed_mps > 1.0 && o.heading_deg.is_finite() && o.lane.is_none() {
                let (x, y) = self.local(o.lat, o.lon);
                let h = o.heading_deg.to_radians();
                self.heading_sum.0 += h.sin();
                self.heading_sum.1 += h.cos();
                self.samples.push((x, y, o.heading_deg));
                self.seen_moving += 1;
            }
        }
        if self.samples.len() >= WARMUP {
            self.estimate = estimate(&self.samples, self.heading_sum).or(self.estimate.take());
            self.samples.clear();
            self.heading_sum = (0.0, 0.0);
        }
        let est = self.estimate.clone();
        if let Some(est) = &est {
            if self.lane_syms.len() != est.centres.len() {
                self.lane_syms = (0..est.centres.len())
                    .map(|k| syms.intern(&format!("est-{k}")))
                    .collect();
            }
        }
        for o in objs.iter_mut() {
            if !o.lane.is_none() {
                let ev = Evidence {
                    lane: o.lane,
                    idx: NO_LANE,
                    off: o.lateral_offset_m,
                    lane_index: o.lane_index,
                };
                self.track(o.object)
                    .observe(o.ts_us, ev, false, Source::Record, dirs);
                continue;
            }
            let Some(est) = &est else {
                continue;
            };
            let (x, y) = self.local(o.lat, o.lon);
            let l = self.lateral(est, x, y);
            let near = nearest(&est.centres, l);
            let ev = Evidence {
                lane: self.lane_syms[near],
                idx: near as u32,
                off: l - est.centres[near],
                lane_index: f64::NAN,
            };
            let t = self.track(o.object);
            t.observe(o.ts_us, ev, false, Source::Estimate(est), dirs);
            let k = (t.settled.idx as usize).min(est.centres.len() - 1);
            if o.lateral_offset_m.is_nan() {
                o.lateral_offset_m = l - est.centres[k];
            }
            o.lane = self.lane_syms[k];
        }
    }

    fn enrich_on_site(&mut self, o: &mut Obj, site: &Site, syms: &Interner, dirs: (Sym, Sym)) {
        if !o.lane.is_none() {
            let idx = site.lane_index(syms.name(o.lane));
            if o.lateral_offset_m.is_nan() {
                if let Some(i) = idx {
                    o.lateral_offset_m = site.offset_from(i, o.lat, o.lon).unwrap_or(f64::NAN);
                }
            }
            let ev = Evidence {
                lane: o.lane,
                idx: idx.map_or(NO_LANE, |i| i as u32),
                off: o.lateral_offset_m,
                lane_index: o.lane_index,
            };
            self.track(o.object)
                .observe(o.ts_us, ev, false, Source::Record, dirs);
            return;
        }
        let Some((near, off)) = site.nearest_lane(o.lat, o.lon) else {
            return;
        };
        let ev = Evidence {
            lane: self.site_syms[near],
            idx: near as u32,
            off,
            lane_index: f64::NAN,
        };
        let (lat, lon, ts) = (o.lat, o.lon, o.ts_us);
        let t = self.track(o.object);
        // The settled lane has ended (or the object left its extent): move on at once.
        let force = t.fresh(ts)
            && t.settled.idx != NO_LANE
            && site
                .place_on(t.settled.idx as usize, lat, lon)
                .is_none_or(|p| p.past_end_m > END_MARGIN_M);
        if !force && t.fresh(ts) && ev.lane != t.settled.lane {
            // Off the settled lane's centre line by more than half a width: the offset the
            // change is judged by is the one from the settled lane.
            t.last.off = site
                .offset_from(t.settled.idx as usize, lat, lon)
                .unwrap_or(f64::NAN);
        }
        t.observe(ts, ev, force, Source::Site(site), dirs);
        let k = t.settled.idx as usize;
        o.lane = self.site_syms.get(k).copied().unwrap_or(ev.lane);
        o.lateral_offset_m = if k == near {
            off
        } else {
            site.offset_from(k, lat, lon).unwrap_or(off)
        };
    }

    /// Forgets the lane memory of an object whose id was released.
    pub fn forget(&mut self, obj: Sym) {
        if let Some(t) = self.tracks.get_mut(obj.0 as usize) {
            *t = Track::default();
        }
    }

    /// Approximate heap bytes of the per-object lane memory and the pending samples.
    pub fn heap_bytes(&self) -> usize {
        self.tracks.capacity() * std::mem::size_of::<Track>()
            + self.samples.capacity() * std::mem::size_of::<(f64, f64, f64)>()
    }

    /// Half the width of the object's lane: the site's, else the estimate's, else `NaN`.
    pub fn half_width(&self, o: &Obj, site: Option<&Site>, syms: &Interner) -> f64 {
        if let Some(site) = site {
            return site
                .lane_index(syms.name(o.lane))
                .map(|i| site.lanes[i].width_m / 2.0)
                .unwrap_or(f64::NAN);
        }
        self.estimate.as_ref().map_or(f64::NAN, |e| e.width_m / 2.0)
    }
}

/// Estimates lanes from positions `(x, y, heading)` of moving objects.
pub fn estimate(samples: &[(f64, f64, f64)], heading_sum: (f64, f64)) -> Option<Estimate> {
    if samples.len() < 20 {
        return None;
    }
    let heading = heading_sum.0.atan2(heading_sum.1);
    let (c, s) = (heading.cos(), heading.sin());
    let lat: Vec<f64> = samples.iter().map(|&(x, y, _)| x * c - y * s).collect();
    let lo = lat.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = lat.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let bin = 0.25;
    let n = (((hi - lo) / bin).ceil() as usize + 1).min(4000);
    let mut hist = vec![0f64; n];
    for &l in &lat {
        let i = (((l - lo) / bin) as usize).min(n - 1);
        hist[i] += 1.0;
    }
    // Smooth over +-2 bins (1 m in all).
    let sm: Vec<f64> = (0..n)
        .map(|i| {
            let a = i.saturating_sub(2);
            let b = (i + 2).min(n - 1);
            hist[a..=b].iter().sum::<f64>() / (b - a + 1) as f64
        })
        .collect();
    let max = sm.iter().copied().fold(0.0, f64::max);
    let mut peaks: Vec<(f64, f64)> = Vec::new();
    for i in 0..n {
        let left = if i == 0 { -1.0 } else { sm[i - 1] };
        let right = if i + 1 == n { -1.0 } else { sm[i + 1] };
        if sm[i] >= 0.1 * max && sm[i] > left && sm[i] >= right {
            let pos = lo + (i as f64 + 0.5) * bin;
            match peaks.last_mut() {
                Some(p) if pos - p.0 < 2.0 => {
                    if sm[i] > p.1 {
                        *p = (pos, sm[i]);
                    }
                }
                _ => peaks.push((pos, sm[i])),
            }
        }
    }
    let mut centres: Vec<f64> = peaks.iter().map(|p| p.0).collect();
    if centres.is_empty() {
        return None;
    }
    // Refine the histogram peaks with a few 1-D k-means steps over the samples.
    for _ in 0..8 {
        let mut sum = vec![(0.0f64, 0usize); centres.len()];
        for &l in &lat {
            let k = nearest(&centres, l);
            sum[k].0 += l;
            sum[k].1 += 1;
        }
        for (c, (s, n)) in centres.iter_mut().zip(sum) {
            if n > 0 {
                *c = s / n as f64;
            }
        }
    }
    let mut gaps: Vec<f64> = centres.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let width_m = if gaps.is_empty() {
        3.5
    } else {
        gaps[gaps.len() / 2]
    };
    Some(Estimate {
        heading_deg: heading.to_degrees().rem_euclid(360.0),
        centres,
        width_m,
    })
}

fn nearest(centres: &[f64], l: f64) -> usize {
    centres
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1 - l).abs().total_cmp(&(b.1 - l).abs()))
        .map(|(i, _)| i)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(lane: u32, off: f64, idx: f64) -> Evidence {
        Evidence {
            lane: Sym(lane),
            idx: NO_LANE,
            off,
            lane_index: idx,
        }
    }

    const DIRS: (Sym, Sym) = (Sym(100), Sym(101));

    /// Feeds (time in ms, lane, offset, lane_index) and returns the changes confirmed.
    fn changes(obs: &[(i64, u32, f64, f64)]) -> Vec<LaneChange> {
        let mut t = Track::default();
        let mut out: Vec<LaneChange> = Vec::new();
        for &(ms, lane, off, idx) in obs {
            t.observe(ms * 1000, ev(lane, off, idx), false, Source::Record, DIRS);
            if let Some(c) = t.change_at(ms * 1000) {
                if out.last() != Some(&c) {
                    out.push(c);
                }
            }
        }
        out
    }

    #[test]
    fn a_flickering_upstream_assignment_is_one_lane_change() {
        // Lane 1 to lane 2, moving right: the offset from the current lane grows to about
        // +1.5 m, the assignment switches and the offset jumps to about -1.5 m; noise makes
        // the assignment flicker for 300 ms.
        let mut obs = Vec::new();
        for k in 0..30 {
            obs.push((k * 100, 1, 0.05 * k as f64, 1.0));
        }
        obs.extend([
            (3000, 2, -1.6, 2.0),
            (3100, 1, 1.55, 1.0),
            (3200, 2, -1.5, 2.0),
            (3300, 1, 1.7, 1.0),
        ]);
        for k in 0..20 {
            obs.push((3400 + k * 100, 2, -1.4 + 0.05 * k as f64, 2.0));
        }
        let c = changes(&obs);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].from, c[0].to, c[0].direction), (Sym(1), Sym(2), DIRS.1));
        assert_eq!(c[0].crossed_us, 3_000_000, "the first record in lane 2");
        assert_eq!(c[0].confirmed_us, 3_800_000);
    }

    #[test]
    fn a_new_segment_with_a_continuous_offset_is_no_lane_change() {
        // `e1_0` then `e2_0`: the same lane on the next edge, offset continuous, same index.
        let mut obs: Vec<_> = (0..20).map(|k| (k * 100, 1, 0.1, 0.0)).collect();
        obs.extend((20..40).map(|k| (k * 100, 2, 0.12, 0.0)));
        assert!(changes(&obs).is_empty());
        // Without offsets, a change of `lane_index` is a lateral move; lanes count from the
        // right, so a higher index is to the left.
        let mut obs: Vec<_> = (0..20).map(|k| (k * 100, 1, f64::NAN, 0.0)).collect();
        obs.extend((20..40).map(|k| (k * 100, 2, f64::NAN, 1.0)));
        let c = changes(&obs);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0].direction, DIRS.0);
    }

    #[test]
    fn an_object_unseen_for_long_starts_afresh() {
        let mut obs: Vec<_> = (0..10).map(|k| (k * 100, 1, 0.0, 1.0)).collect();
        obs.extend((0..10).map(|k| (7000 + k * 100, 2, 0.0, 2.0)));
        assert!(changes(&obs).is_empty());
    }

    #[test]
    fn three_lanes_are_found_from_positions() {
        // A road heading 29 deg; three lanes 3.5 m apart; objects spread along the road.
        let h = 29f64.to_radians();
        let (dx, dy) = (h.sin(), h.cos());
        let (nx, ny) = (h.cos(), -h.sin());
        let mut samples = Vec::new();
        let mut hs = (0.0, 0.0);
        for k in 0..3 {
            for i in 0..300 {
                let along = i as f64 * 1.3;
                let jitter = ((i * 7919 % 13) as f64 / 13.0 - 0.5) * 0.6;
                let lat = k as f64 * 3.5 + jitter;
                samples.push((dx * along + nx * lat, dy * along + ny * lat, 29.0));
                hs.0 += h.sin();
                hs.1 += h.cos();
            }
        }
        let e = estimate(&samples, hs).unwrap();
        assert_eq!(e.centres.len(), 3, "{e:?}");
        assert!((e.width_m - 3.5).abs() < 0.3, "{e:?}");
        assert!((e.heading_deg - 29.0).abs() < 1e-6);
    }
}
