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
//! the old one (`next` or geometry) and runs beside it (directions within [`TURN_DEG`]: a
//! move onto a lane at an angle is a turn at a junction); estimated lanes are used the same
//! way. A lane change is reported from its confirmation for [`CHANGE_HOLD_US`], with the
//! lane it left, the lane it entered and its direction. An object unseen for [`HOME_MEMORY_US`] starts afresh. Only
//! positions on a lane (between its ends, within its width) move an object's lane.
//!
//! The estimate is a lane map learned from the positions of moving objects (speed above
//! 1 m/s, records without a lane of their own; [`super::lane_learn`]): local, so it follows
//! curves and serves several roads. It is learned once [`WARMUP`] moving observations have
//! been seen and again each time their number has grown by a quarter (at least [`WARMUP`],
//! at most [`RELEARN_MAX`] more, from the latest [`MAX_SAMPLES`]); it is then used exactly as
//! a site file's lanes are. At each new map every object's lane becomes the new map's lane at
//! its latest position in the lane it was settled in (a change under way goes on in the new
//! map). What a map is learned from ([`LaneMemory`]) can be carried into a new model, which
//! then has the map from its first frame.

use super::lane_learn;
use super::obj::{Interner, Obj, Sym};
use super::site::{Site, END_MARGIN_M};

/// Moving observations collected before lanes are estimated.
pub const WARMUP: usize = 600;

/// The most moving observations between two lane maps.
pub const RELEARN_MAX: usize = 100_000;

/// The most moving observations kept for learning (the oldest half goes when full).
pub const MAX_SAMPLES: usize = 200_000;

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

/// The most two lanes' directions may differ (degrees) for a move between them to be a lane
/// change; more is a turn onto another road.
pub const TURN_DEG: f64 = 30.0;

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

/// Where an object lies along its lane in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LanePlace {
    /// Direction of travel of the lane where the object is, degrees clockwise from north
    /// (`NaN` without site or learned lanes).
    pub heading_deg: f64,
    /// Distance along the lane to the nearest object ahead in the same lane, metres (`NaN`
    /// when there is none).
    pub gap_m: f64,
    /// That distance over the object's speed, seconds (`NaN` when there is no object ahead or
    /// the object stands).
    pub time_gap_s: f64,
    /// Whether the lane is for the object's class (its `allows`; true without a list or a
    /// known lane).
    pub allowed: bool,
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
    /// Direction of travel of the site's lane where the object is, degrees clockwise from
    /// north; `NaN` for a record's own lane.
    heading_deg: f64,
    /// Distance along the site's lane from its first point, metres; `NaN` for a record's
    /// own lane.
    along_m: f64,
}

/// How a settled change is judged.
#[derive(Clone, Copy)]
enum Source<'a> {
    Record,
    Site(&'a Site),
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
    /// The evidence of the latest observation, whatever its lane, and of the one just before
    /// the candidate lane's first.
    prev: Evidence,
    cand_prev: Evidence,
    /// The latest position in the settled lane (lat, lon) and heading: where a new lane map
    /// places the object, so that a change under way when the map changes is still seen.
    pos: (f64, f64, f64),
}

impl Default for Track {
    fn default() -> Self {
        let none = Evidence {
            lane: Sym::NONE,
            idx: NO_LANE,
            off: f64::NAN,
            lane_index: f64::NAN,
            heading_deg: f64::NAN,
            along_m: f64::NAN,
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
            prev: none,
            cand_prev: none,
            pos: (f64::NAN, f64::NAN, f64::NAN),
        }
    }
}

impl Track {
    fn fresh(&self, ts: i64) -> bool {
        !self.settled.lane.is_none() && ts.saturating_sub(self.seen_us) < HOME_MEMORY_US
    }

    /// Takes one observation. `force` switches at once (the settled lane no longer covers
    /// the position).
    ///
    /// `old_off` is the position's offset from the settled lane's centre line (extended past
    /// its ends), for site lanes; `NaN` otherwise.
    fn observe(
        &mut self,
        ts: i64,
        ev: Evidence,
        force: bool,
        old_off: f64,
        src: Source,
        dirs: (Sym, Sym),
    ) {
        if !self.fresh(ts) {
            *self = Track {
                settled: ev,
                seen_us: ts,
                last: ev,
                prev: ev,
                ..Track::default()
            };
            return;
        }
        self.seen_us = ts;
        let prev = std::mem::replace(&mut self.prev, ev);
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
                self.cand_prev = prev;
                self.cand_first_us = ts;
                self.run_since_us = ts;
            }
        }
        self.cand_last_us = ts;
        if !force && ts - self.run_since_us < CHANGE_DWELL_US {
            return;
        }
        let (before, first) = self.cand.unwrap_or((self.last, ev));
        let mut from = self.settled.lane;
        let mut judged = judge(src, self.settled, before, first, ev, old_off);
        // The record's lanes, sparse records (1 Hz): the object went through a lane it was
        // seen in once (a new road's lane, then the one beside it) before the candidate. The
        // move from that lane into the candidate tells, as a move from the settled lane
        // would.
        let between = self.cand_prev;
        if judged.is_none()
            && matches!(src, Source::Record)
            && !between.lane.is_none()
            && between.lane != before.lane
            && between.lane != first.lane
        {
            judged = judge(src, between, between, first, ev, old_off);
            if judged.is_some() {
                from = between.lane;
            }
        }
        if let Some(right) = judged {
            self.change = Some(LaneChange {
                from,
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
    old_off: f64,
) -> Option<Option<bool>> {
    match src {
        Source::Record => {
            let (b, a) = (before.off, first.off);
            if b.is_finite() && a.is_finite() {
                if (b - a).abs() > JUMP_M && b * a < 0.0 {
                    // Right of the old centre, left of the new one: the object moved right.
                    return Some(Some(b > 0.0));
                }
                // The offsets say it went on in line: the next lane ahead (a new road past a
                // junction numbers its lanes afresh), not one beside
                return None;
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
            // A lateral move is between lanes side by side: onto a lane whose direction
            // differs from the old one's where the object left it by more than TURN_DEG, the
            // object turned (at a junction, onto another road).
            let turn = (now.heading_deg - before.heading_deg).rem_euclid(360.0);
            if turn.min(360.0 - turn) > TURN_DEG {
                return None;
            }
            // A learned map breaks a lane where its line shifts sideways or its traffic
            // thins out (few records a tile at 1 Hz): one lane ends where the next begins.
            // Where the object left the first, it had at most two tiles of it left ahead (its
            // last piece and the extension past it); where it entered the second, it was at
            // most two tiles into it; and the first began at least a tile before the second.
            // That is the same traffic going on, not a lane change (a lane that ends beside
            // one that began with it or long before is left by a change).
            let tile = lane_learn::TILE_M;
            // (the lane's length only here, at a confirmed move, not for every record)
            if site.is_learned()
                && site.lane_length(before.idx as usize) - before.along_m <= 2.0 * tile
                && first.along_m <= 2.0 * tile
                && before.along_m >= first.along_m + tile
            {
                return None;
            }
            // A lateral move is to a lane whose centre line lies about a lane width from the old
            // one's (extended past its end) where the object is; nearer, the new lane overlaps
            // the old one or continues it (a taper where a road gains or loses a lane shifts
            // the lanes by half a width), and the object has not moved across.
            let width = site.lanes.get(from).map_or(3.5, |l| l.width_m);
            if old_off.is_finite() && (old_off - now.off).abs() < 0.75 * width {
                return None;
            }
            // And it puts the object in the new lane: within half its width of the centre
            // line (with room for noise); further out, the lane map is off, not the object.
            let new_half = site.lanes.get(to).map_or(1.75, |l| l.width_m / 2.0);
            if now.off.is_finite() && now.off.abs() > new_half + 0.25 {
                return None;
            }
            let side = if old_off.is_finite() {
                old_off
            } else if before.off.is_finite() && before.off != 0.0 {
                before.off
            } else {
                -now.off
            };
            Some(side.is_finite().then_some(side > 0.0))
        }
    }
}

/// What a learned lane map is learned from: the local plane's origin and the moving
/// positions kept for learning. Carried into a new [`LaneModel`] ([`LaneModel::remember`])
/// when the rules are loaded again, when a source that fell silent sends again, or when the
/// daemon starts on a store with history, so that the map is there at once instead of after
/// [`WARMUP`] new observations.
#[derive(Debug, Clone, Default)]
pub struct LaneMemory {
    origin: Option<(f64, f64)>,
    samples: Vec<lane_learn::Sample>,
}

/// A moving position as stored records give it: latitude, longitude, speed (m/s), heading
/// (degrees clockwise from north), object number.
pub type Position = (f64, f64, f64, f64, u32);

/// Object numbers of remembered samples are moved to the upper half of the `u32` range, so
/// that they never join the trajectory of a new object that got the same number.
const REMEMBERED: u32 = 1 << 31;

impl LaneMemory {
    /// A memory of moving positions `(lat, lon, speed m/s, heading °, object)`, as stored
    /// records give them (positions slower than 1 m/s or without a heading are left out; the
    /// newest [`MAX_SAMPLES`] are kept).
    pub fn from_positions(points: impl IntoIterator<Item = Position>) -> Self {
        let mut m = LaneMemory::default();
        for (lat, lon, speed, heading, obj) in points {
            if speed > 1.0 && heading.is_finite() && lat.is_finite() && lon.is_finite() {
                let o = *m.origin.get_or_insert((lat, lon));
                let (x, y) = lane_learn::to_local(o, lat, lon);
                m.samples.push((x, y, heading, obj | REMEMBERED));
            }
        }
        if m.samples.len() > MAX_SAMPLES {
            m.samples.drain(..m.samples.len() - MAX_SAMPLES);
        }
        m
    }

    /// Moving positions remembered.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether nothing is remembered.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Bytes held.
    pub fn heap_bytes(&self) -> usize {
        self.samples.capacity() * std::mem::size_of::<lane_learn::Sample>()
    }
}

/// Lane state: the site's lanes, or the learned lane map, and each object's [`Track`].
#[derive(Debug, Clone, Default)]
pub struct LaneModel {
    site: bool,
    /// The local plane's origin (lat, lon): the first moving position seen.
    origin: Option<(f64, f64)>,
    samples: Vec<lane_learn::Sample>,
    /// The lane map learned from the samples, used as a site.
    learned: Option<Site>,
    next_learn: usize,
    tracks: Vec<Track>,
    lane_syms: Vec<Sym>,
    /// `left` and `right`, interned at the first frame.
    dirs: Option<(Sym, Sym)>,
    seen_moving: usize,
    /// The direction of travel of lanes only the records name (no site, no learned map):
    /// per lane, the sum of the unit heading vectors of the moving objects seen in it, and
    /// how many.
    record_dirs: fxhash::FxHashMap<Sym, (f64, f64, u32)>,
}

/// Lanes named by records whose direction of travel is followed, at most (a feed of ever new
/// lane names adds no memory past it).
const MAX_RECORD_LANES: usize = 4096;
/// Moving observations a record lane needs before it has a direction of travel.
const MIN_DIR_SAMPLES: u32 = 20;

impl LaneModel {
    /// A model; `site` says whether a site file gives the lanes.
    pub fn new(site: bool) -> LaneModel {
        LaneModel {
            site,
            next_learn: WARMUP,
            ..LaneModel::default()
        }
    }

    /// What this model learns its lane map from (nothing with a site).
    pub fn memory(&self) -> LaneMemory {
        if self.site {
            return LaneMemory::default();
        }
        LaneMemory {
            origin: self.origin,
            samples: self
                .samples
                .iter()
                .map(|&(x, y, h, o)| (x, y, h, o | REMEMBERED))
                .collect(),
        }
    }

    /// Takes up what another model learned from (see [`LaneMemory`]), before this one has
    /// seen any moving position of its own, and learns the lane map from it at once when it
    /// holds [`WARMUP`] positions. Ignored with a site or once this model has positions.
    pub fn remember(&mut self, m: LaneMemory, syms: &mut Interner) {
        if self.site || !self.samples.is_empty() || m.samples.is_empty() {
            return;
        }
        self.origin = m.origin;
        self.samples = m.samples;
        self.seen_moving = self.samples.len();
        if self.seen_moving >= WARMUP {
            self.relearn(syms);
        } else {
            self.next_learn = WARMUP;
        }
    }

    /// Whether half widths are available (a site, or a learned map so far).
    pub fn active(&self) -> bool {
        self.site || self.learned.is_some() || self.seen_moving > 0
    }

    /// The lane map learned so far (without a site file), if any.
    pub fn learned(&self) -> Option<&Site> {
        self.learned.as_ref()
    }

    fn local(&mut self, lat: f64, lon: f64) -> (f64, f64) {
        let o = *self.origin.get_or_insert((lat, lon));
        lane_learn::to_local(o, lat, lon)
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
            if self.lane_syms.len() != site.lanes.len() {
                self.lane_syms = site.lanes.iter().map(|l| syms.intern(&l.id)).collect();
            }
            for o in objs.iter_mut() {
                self.enrich_on_site(o, site, syms, dirs);
            }
            return;
        }
        for o in objs.iter() {
            if o.speed_mps > 1.0 && o.heading_deg.is_finite() && o.lane.is_none() {
                let (x, y) = self.local(o.lat, o.lon);
                if self.samples.len() >= MAX_SAMPLES {
                    self.samples.drain(..MAX_SAMPLES / 2);
                }
                self.samples.push((x, y, o.heading_deg, o.object.0));
                self.seen_moving += 1;
            }
        }
        if self.seen_moving >= self.next_learn {
            self.relearn(syms);
        }
        let learned = self.learned.take();
        for o in objs.iter_mut() {
            match &learned {
                Some(l) if o.lane.is_none() => self.enrich_on_site(o, l, syms, dirs),
                _ if !o.lane.is_none() => {
                    if o.speed_mps > 1.0 && o.heading_deg.is_finite() {
                        let n = self.record_dirs.len();
                        let h = o.heading_deg.to_radians();
                        match self.record_dirs.get_mut(&o.lane) {
                            Some(d) => *d = (d.0 + h.sin(), d.1 + h.cos(), d.2.saturating_add(1)),
                            None if n < MAX_RECORD_LANES => {
                                self.record_dirs.insert(o.lane, (h.sin(), h.cos(), 1));
                            }
                            None => {}
                        }
                    }
                    let ev = Evidence {
                        lane: o.lane,
                        idx: NO_LANE,
                        off: o.lateral_offset_m,
                        lane_index: o.lane_index,
                        heading_deg: f64::NAN,
                        along_m: f64::NAN,
                    };
                    self.track(o.object).observe(
                        o.ts_us,
                        ev,
                        false,
                        f64::NAN,
                        Source::Record,
                        dirs,
                    );
                }
                _ => {}
            }
        }
        self.learned = learned;
    }

    /// Learns the lane map again from the samples; every object's lane becomes the new map's
    /// lane at its latest position in the lane it was settled in.
    fn relearn(&mut self, syms: &mut Interner) {
        self.next_learn = self
            .seen_moving
            .saturating_add((self.seen_moving / 4).clamp(WARMUP, RELEARN_MAX));
        let (Some(origin), Some(map)) = (self.origin, lane_learn::learn(&self.samples)) else {
            return;
        };
        let site = lane_learn::to_site(origin, map);
        tracing::debug!(
            lanes = site.lanes.len(),
            positions = self.samples.len(),
            seen = self.seen_moving,
            "lane map learned"
        );
        self.lane_syms = site.lanes.iter().map(|l| syms.intern(&l.id)).collect();
        for t in self.tracks.iter_mut() {
            if t.settled.lane.is_none() || t.settled.idx == NO_LANE {
                continue;
            }
            let (lat, lon, heading) = t.pos;
            match site.nearest_placement(lat, lon, heading) {
                Some((k, q)) if site.on_lane(k, lat, lon) => {
                    t.settled = Evidence {
                        lane: self.lane_syms[k],
                        idx: k as u32,
                        off: q.offset_m,
                        lane_index: f64::NAN,
                        heading_deg: q.heading_deg,
                        along_m: q.along_m,
                    };
                    t.last = t.settled;
                    t.cand = None;
                    t.run_since_us = i64::MIN;
                }
                _ => *t = Track::default(),
            }
        }
        self.learned = Some(site);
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
                heading_deg: f64::NAN,
                along_m: f64::NAN,
            };
            self.track(o.object)
                .observe(o.ts_us, ev, false, f64::NAN, Source::Record, dirs);
            return;
        }
        let Some((near, q)) = site.nearest_placement(o.lat, o.lon, o.heading_deg) else {
            return;
        };
        let off = q.offset_m;
        let (lat, lon, ts) = (o.lat, o.lon, o.ts_us);
        let sym = self.lane_syms.get(near).copied().unwrap_or(Sym::NONE);
        let t = self.track(o.object);
        if !site.on_lane(near, lat, lon) {
            // Off every lane (past their ends, or wider than a lane from them): the object
            // keeps the lane it was in, with the offset from that lane's centre line extended
            // past its end; an object without one is in no lane.
            if t.fresh(ts) && t.settled.idx != NO_LANE {
                let k = t.settled.idx as usize;
                o.lane = self.lane_syms.get(k).copied().unwrap_or(Sym::NONE);
                o.lateral_offset_m = site.place_on(k, lat, lon).map_or(f64::NAN, |p| p.offset_m);
            }
            return;
        }
        let ev = Evidence {
            lane: sym,
            idx: near as u32,
            off,
            lane_index: f64::NAN,
            heading_deg: q.heading_deg,
            along_m: q.along_m,
        };
        let old = (t.fresh(ts) && t.settled.idx != NO_LANE)
            .then(|| site.place_on(t.settled.idx as usize, lat, lon))
            .flatten();
        // The settled lane has ended (or the object left its extent): move on at once.
        let force = old.is_some_and(|p| p.past_end_m > END_MARGIN_M);
        let old_off = old.map_or(f64::NAN, |p| p.offset_m);
        if !force && t.fresh(ts) && ev.lane != t.settled.lane {
            // Nearer another lane: the offset the change is judged by is the one from the
            // settled lane.
            t.last.off = old_off;
        }
        t.observe(ts, ev, force, old_off, Source::Site(site), dirs);
        if t.settled.lane == ev.lane {
            t.pos = (lat, lon, o.heading_deg);
        }
        let k = t.settled.idx as usize;
        o.lane = self.lane_syms.get(k).copied().unwrap_or(ev.lane);
        o.lateral_offset_m = if k == near {
            off
        } else {
            site.offset_from(k, lat, lon).unwrap_or(off)
        };
    }

    /// Where each object of a frame lies along its lane: the lane's direction there, and the
    /// gap (along the lane, centre to centre) and time gap to the nearest object ahead in the
    /// same lane. Along-lane positions come from the site or learned lanes; for lanes only the
    /// records name, from the positions projected on the lane's mean heading in the frame.
    pub fn places(&self, objs: &[Obj], site: Option<&Site>, syms: &Interner) -> Vec<LanePlace> {
        let site = site.or(self.learned.as_ref());
        let mut along = vec![f64::NAN; objs.len()];
        let mut out: Vec<LanePlace> = objs
            .iter()
            .map(|_| LanePlace {
                heading_deg: f64::NAN,
                gap_m: f64::NAN,
                time_gap_s: f64::NAN,
                allowed: true,
            })
            .collect();
        for (i, o) in objs.iter().enumerate() {
            if o.lane.is_none() {
                continue;
            }
            let k = site.and_then(|s| {
                self.lane_syms
                    .iter()
                    .position(|&l| l == o.lane)
                    .filter(|&k| k < s.lanes.len())
                    .or_else(|| s.lane_index(syms.name(o.lane)))
            });
            if let (Some(s), Some(k)) = (site, k) {
                if let Some(p) = s.place_on(k, o.lat, o.lon) {
                    out[i].heading_deg = p.heading_deg;
                    along[i] = p.along_m;
                }
                if let Some(allows) = &s.lanes[k].allows {
                    let class = syms.name(o.class);
                    out[i].allowed = allows.iter().any(|c| c == class);
                }
            }
            if out[i].heading_deg.is_nan() {
                out[i].heading_deg = self.record_lane_heading(o.lane);
            }
        }
        // Per lane: objects in order along it; each one's leader is the next.
        let mut by_lane: Vec<(Sym, usize)> = objs
            .iter()
            .enumerate()
            .filter(|(_, o)| !o.lane.is_none())
            .map(|(i, o)| (o.lane, i))
            .collect();
        by_lane.sort_unstable();
        let mut start = 0;
        while start < by_lane.len() {
            let lane = by_lane[start].0;
            let end = start
                + by_lane[start..]
                    .iter()
                    .take_while(|(l, _)| *l == lane)
                    .count();
            let mut members: Vec<usize> = by_lane[start..end].iter().map(|&(_, i)| i).collect();
            if members.iter().any(|&i| along[i].is_nan()) {
                // No lane geometry: along the lane's mean heading among its objects.
                let (s, c) = members.iter().fold((0.0, 0.0), |(s, c), &i| {
                    let h = objs[i].heading_deg.to_radians();
                    if h.is_finite() {
                        (s + h.sin(), c + h.cos())
                    } else {
                        (s, c)
                    }
                });
                if s != 0.0 || c != 0.0 {
                    let h = s.atan2(c);
                    let o0 = &objs[members[0]];
                    for &i in &members {
                        let (x, y) =
                            lane_learn::to_local((o0.lat, o0.lon), objs[i].lat, objs[i].lon);
                        along[i] = x * h.sin() + y * h.cos();
                    }
                }
            }
            members.retain(|&i| along[i].is_finite());
            members.sort_by(|&a, &b| along[a].total_cmp(&along[b]));
            for w in members.windows(2) {
                let (me, ahead) = (w[0], w[1]);
                let gap = along[ahead] - along[me];
                out[me].gap_m = gap;
                let v = objs[me].speed_mps;
                out[me].time_gap_s = if v > 0.1 { gap / v } else { f64::NAN };
            }
            start = end;
        }
        out
    }

    /// The direction of travel of a lane only the records name: the mean heading of the
    /// moving objects seen in it, once there were [`MIN_DIR_SAMPLES`] and they agree (mean
    /// resultant length at least 0.5: a wrong-way driver among the lane's traffic does not
    /// turn it); `NaN` before.
    fn record_lane_heading(&self, lane: Sym) -> f64 {
        match self.record_dirs.get(&lane) {
            Some(&(s, c, n)) if n >= MIN_DIR_SAMPLES && s.hypot(c) >= 0.5 * f64::from(n) => {
                s.atan2(c).to_degrees().rem_euclid(360.0)
            }
            _ => f64::NAN,
        }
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
            + self.samples.capacity() * std::mem::size_of::<lane_learn::Sample>()
            + self.record_dirs.capacity() * 40
            + self.learned.as_ref().map_or(0, |s| {
                s.lanes
                    .iter()
                    .map(|l| l.line.capacity() * 16 + l.id.capacity() + 64)
                    .sum()
            })
    }

    /// Half the width of the object's lane: the site's or the learned map's, else `NaN`.
    pub fn half_width(&self, o: &Obj, site: Option<&Site>, syms: &Interner) -> f64 {
        let Some(site) = site.or(self.learned.as_ref()) else {
            return f64::NAN;
        };
        site.lane_index(syms.name(o.lane))
            .map(|i| site.lanes[i].width_m / 2.0)
            .unwrap_or(f64::NAN)
    }
}

#[cfg(test)]
mod tests {
    use super::super::site::Lane;
    use super::*;

    fn ev(lane: u32, off: f64, idx: f64) -> Evidence {
        Evidence {
            lane: Sym(lane),
            idx: NO_LANE,
            off,
            lane_index: idx,
            heading_deg: f64::NAN,
            along_m: f64::NAN,
        }
    }

    const DIRS: (Sym, Sym) = (Sym(100), Sym(101));

    /// Feeds (time in ms, lane, offset, lane_index) and returns the changes confirmed.
    fn changes(obs: &[(i64, u32, f64, f64)]) -> Vec<LaneChange> {
        let mut t = Track::default();
        let mut out: Vec<LaneChange> = Vec::new();
        for &(ms, lane, off, idx) in obs {
            t.observe(
                ms * 1000,
                ev(lane, off, idx),
                false,
                f64::NAN,
                Source::Record,
                DIRS,
            );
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
        assert_eq!(
            (c[0].from, c[0].to, c[0].direction),
            (Sym(1), Sym(2), DIRS.1)
        );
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
    fn a_change_right_after_a_new_road_at_one_record_a_second_is_found() {
        // 1 Hz: the ramp's lane 7, then one record in the new road's lane 1 (offset
        // continuous: the same lane going on), then lane 2 beside it (the offset jumps and
        // flips): one change, from lane 1.
        let mut obs: Vec<_> = (0..10).map(|k| (k * 1000, 7, 0.0, 0.0)).collect();
        obs.push((10_000, 1, -0.88, 0.0));
        obs.extend([(11_000, 2, 1.75, 1.0), (12_000, 2, 0.88, 1.0)]);
        obs.extend((13..20).map(|k| (k * 1000, 2, 0.0, 1.0)));
        let c = changes(&obs);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].from, c[0].to), (Sym(1), Sym(2)));
        assert_eq!(c[0].crossed_us, 11_000_000);
        // and a new road's lane alone, seen once before the next, is none
        let mut obs: Vec<_> = (0..10).map(|k| (k * 1000, 7, 0.0, 0.0)).collect();
        obs.push((10_000, 1, 0.1, 0.0));
        obs.extend((11..20).map(|k| (k * 1000, 3, 0.12, 0.0)));
        assert!(changes(&obs).is_empty());
    }

    #[test]
    fn an_object_unseen_for_long_starts_afresh() {
        let mut obs: Vec<_> = (0..10).map(|k| (k * 100, 1, 0.0, 1.0)).collect();
        obs.extend((0..10).map(|k| (7000 + k * 100, 2, 0.0, 2.0)));
        assert!(changes(&obs).is_empty());
    }

    /// Drives `path` (local metres east, north and heading, one point per 100 ms) over
    /// `site` and returns the lane changes confirmed: lane left, lane entered, direction.
    fn site_changes(site: &Site, path: &[(f64, f64, f64)]) -> Vec<[String; 3]> {
        let mut syms = Interner::default();
        let (car, class) = (syms.intern("v"), syms.intern("car"));
        let mut model = LaneModel::new(true);
        let mut out: Vec<LaneChange> = Vec::new();
        for (k, &(x, y, heading)) in path.iter().enumerate() {
            let ts = k as i64 * 100_000;
            let (lat, lon) = site.unproject(x, y);
            let mut o = Obj::new(ts, car, class, lat, lon);
            o.speed_mps = 10.0;
            o.heading_deg = heading;
            model.enrich(std::slice::from_mut(&mut o), Some(site), &mut syms);
            if let Some(c) = model.change_of(car, ts) {
                if out.last() != Some(&c) {
                    out.push(c);
                }
            }
        }
        out.iter()
            .map(|c| [c.from, c.to, c.direction].map(|s| syms.name(s).to_string()))
            .collect()
    }

    /// A 3.5 m lane `id` along `line` (local metres), with no successor.
    fn lane(id: &str, line: Vec<(f64, f64)>) -> Lane {
        Lane {
            id: id.into(),
            width_m: 3.5,
            line,
            next: Vec::new(),
            allows: None,
        }
    }

    #[test]
    fn a_turn_onto_a_crossing_lane_is_no_lane_change() {
        // An eastbound approach `a` with a lane `a2` on its left, and a northbound lane `n`
        // beyond the junction at x = 110: no `next` joins them, as on a learned map.
        let site = Site::from_local(
            48.2,
            11.6,
            vec![
                lane("a", vec![(0.0, 0.0), (100.0, 0.0)]),
                lane("a2", vec![(0.0, 3.5), (100.0, 3.5)]),
                lane("n", vec![(110.0, 8.0), (110.0, 200.0)]),
            ],
        );
        // Along `a`, a left turn on a 10 m radius, then north along `n`.
        let mut turn: Vec<(f64, f64, f64)> = (0..100).map(|k| (k as f64, 0.0, 90.0)).collect();
        turn.extend((0..16).map(|k| {
            let th = (k as f64 * 90.0 / 15.0).to_radians();
            (
                100.0 + 10.0 * th.sin(),
                10.0 - 10.0 * th.cos(),
                90.0 - th.to_degrees(),
            )
        }));
        turn.extend((0..50).map(|k| (110.0, 10.0 + k as f64, 0.0)));
        assert!(site_changes(&site, &turn).is_empty());
        // The same approach with a move into `a2` beside it is a lane change, to the left.
        let change: Vec<(f64, f64, f64)> = (0..100)
            .map(|k| {
                (
                    k as f64,
                    (k as f64 - 40.0).clamp(0.0, 20.0) * 3.5 / 20.0,
                    90.0,
                )
            })
            .collect();
        assert_eq!(site_changes(&site, &change), [["a", "a2", "left"]]);
    }

    #[test]
    fn a_learned_lane_broken_where_it_shifts_is_no_lane_change() {
        // A learned map whose lane `p` ends at x = 130 and `q`, a lane to the left, begins
        // at x = 100 (the line shifted there and the map broke it), beside a lane `r` to the
        // right that runs on throughout.
        let site = Site::from_local(
            48.2,
            11.6,
            vec![
                lane("p", vec![(0.0, 0.0), (130.0, 0.0)]),
                lane("q", vec![(100.0, 3.5), (300.0, 3.5)]),
                lane("r", vec![(0.0, -3.5), (300.0, -3.5)]),
            ],
        );
        assert!(site.is_learned());
        // Shifting with the lane over x = 110..120: the same traffic going on.
        let shift: Vec<(f64, f64, f64)> = (0..250)
            .map(|k| (k as f64, (k as f64 - 110.0).clamp(0.0, 10.0) * 0.35, 90.0))
            .collect();
        assert!(site_changes(&site, &shift).is_empty());
        // A move from `p` into `r`, which began long before: a lane change.
        let change: Vec<(f64, f64, f64)> = (0..250)
            .map(|k| {
                (
                    k as f64,
                    -(k as f64 - 60.0).clamp(0.0, 20.0) * 3.5 / 20.0,
                    90.0,
                )
            })
            .collect();
        assert_eq!(site_changes(&site, &change), [["p", "r", "right"]]);
    }
}
