//! Eval: one frame's objects against a compiled plan. This module owns the expression
//! interpreter, the per-frame indexes (lane partition, latitude order) and the bounded online
//! monitors of the temporal operators; the lifecycle of events lives in
//! [`engine`](super::engine).
//!
//! Temporal semantics, per binding key (object or pair), `now` the frame time and a window `D`
//! covering `(now - D, now]`:
//! * `for D { e }`: `e` true at every frame of the key since some frame at `t0 <= now - D`
//!   (a run of true frames at least `D` long; one `Option<time>` of state);
//! * `within D { e }`: `e` true at some frame of the key in the window (last true time);
//! * `for D at least P { e }`: the key first seen at or before `now - D` and `e` true in at
//!   least the fraction `P` of the key's frames in the window (a ring of the window's frames);
//! * `rising(e)` / `falling(e)`: `e` differs from its value at the key's previous frame;
//! * `x above T release R`: on once `x > T`, off again once `x < R` (below: mirrored);
//! * `f(v over D)`: the aggregate of `v` over the key's frames in the window.
//!
//! Missing numeric fields are `NaN`: comparisons with them are false (and `!=` true).

use std::cell::Cell;
use std::collections::VecDeque;

use roadctx_grammar::ast::AggFunc;

use super::budget::Budget;
use super::compile::MAX_SLOTS;
use super::lanes::{LaneChange, LanePlace};
use super::obj::{FrameContext, Obj, Sym};
use super::plan::*;
use super::site::Site;

/// Earth radius of the distance built-in (the peer contract's haversine), metres.
pub const EARTH_R_M: f64 = 6_371_000.0;

/// Haversine distance in metres with R = 6 371 000 m.
#[inline]
pub fn haversine_m(lat1: f64, lon1: f64, lat2: f64, lon2: f64) -> f64 {
    let (p1, p2) = (lat1.to_radians(), lat2.to_radians());
    let dp = (lat2 - lat1).to_radians();
    let dl = (lon2 - lon1).to_radians();
    let a = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
    2.0 * EARTH_R_M * a.sqrt().asin()
}

/// A numeric record field of `o`.
#[inline]
pub(crate) fn num_field(o: &Obj, f: NumField) -> f64 {
    match f {
        NumField::Ts => o.ts_us as f64 / 1e6,
        NumField::Lat => o.lat,
        NumField::Lon => o.lon,
        NumField::Frame => {
            if o.frame == i64::MIN {
                f64::NAN
            } else {
                o.frame as f64
            }
        }
        NumField::Score => o.score,
        NumField::Speed => o.speed_mps,
        NumField::Heading => o.heading_deg,
        NumField::LaneIndex => o.lane_index,
        NumField::LateralOffset => o.lateral_offset_m,
        NumField::Temp => o.temp_c,
    }
}

/// The state of one monitor slot.
#[derive(Debug, Clone, PartialEq)]
pub enum Mon {
    /// `for D`: start of the current run of true frames.
    For(Option<i64>),
    /// `within D`: last frame the body was true.
    Within(Option<i64>),
    /// `for D at least P`: first frame of the key, the window's frames, how many were true.
    ForAtLeast {
        /// First frame of the key (`i64::MIN` before the first).
        first: i64,
        /// (time, body) of the frames in the window.
        buf: VecDeque<(i64, bool)>,
        /// True frames in `buf`.
        trues: usize,
    },
    /// `rising` / `falling`: the previous frame's value.
    Edge(Option<bool>),
    /// Hysteresis: whether it is on.
    Hyst(bool),
    /// Window aggregate: (time, value) of the frames in the window.
    Win(VecDeque<(i64, f64)>),
}

impl Mon {
    /// A fresh monitor of `kind`.
    pub fn new(kind: SlotKind) -> Mon {
        match kind {
            SlotKind::For => Mon::For(None),
            SlotKind::Within => Mon::Within(None),
            SlotKind::ForAtLeast => Mon::ForAtLeast {
                first: i64::MIN,
                buf: VecDeque::new(),
                trues: 0,
            },
            SlotKind::Edge => Mon::Edge(None),
            SlotKind::Hyst => Mon::Hyst(false),
            SlotKind::Win => Mon::Win(VecDeque::new()),
        }
    }
    /// Approximate heap bytes held.
    pub fn heap_bytes(&self) -> usize {
        match self {
            Mon::ForAtLeast { buf, .. } => buf.capacity() * 16,
            Mon::Win(b) => b.capacity() * 16,
            _ => 0,
        }
    }
}

/// One frame prepared for evaluation: its objects, context and indexes.
#[derive(Debug, Default)]
pub struct FrameView {
    /// Frame time (the earliest `ts` of its records), microseconds.
    pub now: i64,
    /// The objects.
    pub objs: Vec<Obj>,
    /// The context.
    pub ctx: FrameContext,
    /// Half lane widths per object (site or estimate), `NaN` when unknown.
    pub half_width: Vec<f64>,
    /// The lane change each object is making (reported for its hold time), per object.
    pub lane_change: Vec<Option<LaneChange>>,
    /// Where each object lies along its lane, when a rule needs it.
    pub lane_place: Vec<LanePlace>,
    /// (lane, index) sorted, when a rule needs the lane index.
    pub by_lane: Vec<(Sym, u32)>,
    /// (lat, index) sorted, when a rule needs the latitude index.
    pub by_lat: Vec<(f64, u32)>,
    /// Per object: cos of its latitude, sin and cos of its heading, each computed at its
    /// first use in the frame (`NaN` until then) and reused by every pair that object is in
    /// (`distance`, `ahead_of`, `within R of`): the same operations on the same values as
    /// computing them each time, so the same results bit for bit.
    trig: Vec<[Cell<f64>; 3]>,
    /// The steps the rule being evaluated may still take in this frame.
    pub(crate) budget: Budget,
    /// Per coverage probe of the plan ([`Cond::Probe`]): [`PROBE_TRUE`] and [`PROBE_FALSE`]
    /// bits of the values seen (empty for a plan without probes).
    pub(crate) probes: Vec<Cell<u8>>,
}

/// A probe's condition was seen true.
pub(crate) const PROBE_TRUE: u8 = 1;
/// A probe's condition was seen false.
pub(crate) const PROBE_FALSE: u8 = 2;

impl FrameView {
    /// An empty view recording `n` coverage probes.
    pub(crate) fn with_probes(n: usize) -> FrameView {
        FrameView {
            probes: vec![Cell::new(0); n],
            ..FrameView::default()
        }
    }

    /// Builds the indexes the plan needs.
    pub fn index(&mut self, plan: &Plan) {
        self.by_lane.clear();
        self.by_lat.clear();
        self.trig.clear();
        self.trig.resize_with(self.objs.len(), || {
            [
                Cell::new(f64::NAN),
                Cell::new(f64::NAN),
                Cell::new(f64::NAN),
            ]
        });
        if plan.needs_lane_index {
            self.by_lane.extend(
                self.objs
                    .iter()
                    .enumerate()
                    .map(|(i, o)| (o.lane, i as u32)),
            );
            self.by_lane.sort_unstable();
        }
        if plan.needs_lat_index {
            self.by_lat
                .extend(self.objs.iter().enumerate().map(|(i, o)| (o.lat, i as u32)));
            self.by_lat
                .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
    }
}

impl FrameView {
    /// `f(x)` of object `i`'s cached value `k` (0: cos of the latitude, 1 and 2: sin and cos
    /// of the heading), computed from `x` at the first use.
    #[inline]
    fn cached(&self, i: u32, k: usize, x: f64, f: fn(f64) -> f64) -> f64 {
        match self.trig.get(i as usize) {
            Some(c) => {
                let v = c[k].get();
                if !v.is_nan() {
                    return v;
                }
                let v = f(x);
                c[k].set(v);
                v
            }
            None => f(x),
        }
    }

    /// cos of object `i`'s latitude in radians.
    #[inline]
    fn cos_lat(&self, i: u32) -> f64 {
        self.cached(i, 0, self.objs[i as usize].lat, |lat| {
            lat.to_radians().cos()
        })
    }

    /// [`haversine_m`] between objects `i` and `j`, with their latitudes' cosines cached.
    #[inline]
    fn distance(&self, i: u32, j: u32) -> f64 {
        let (p, q) = (&self.objs[i as usize], &self.objs[j as usize]);
        let dp = (q.lat - p.lat).to_radians();
        let dl = (q.lon - p.lon).to_radians();
        let a =
            (dp / 2.0).sin().powi(2) + self.cos_lat(i) * self.cos_lat(j) * (dl / 2.0).sin().powi(2);
        2.0 * EARTH_R_M * a.sqrt().asin()
    }

    /// `ahead_of(p, q)`: object `i` lies ahead of object `j` along `j`'s heading.
    #[inline]
    fn ahead_of(&self, i: u32, j: u32) -> bool {
        let (p, q) = (&self.objs[i as usize], &self.objs[j as usize]);
        let sin_h = self.cached(j, 1, q.heading_deg, |h| h.to_radians().sin());
        let cos_h = self.cached(j, 2, q.heading_deg, |h| h.to_radians().cos());
        let dn = (p.lat - q.lat).to_radians() * EARTH_R_M;
        let de = (p.lon - q.lon).to_radians() * EARTH_R_M * self.cos_lat(j);
        de * sin_h + dn * cos_h > 0.0
    }
}

/// Evaluation environment: frame indexes of the bound objects.
pub type Env = [u32; MAX_SLOTS];

/// What an evaluation reads besides the frame.
pub struct Ctx<'a> {
    /// The frame.
    pub f: &'a FrameView,
    /// The site, if any.
    pub site: Option<&'a Site>,
}

impl Ctx<'_> {
    #[inline]
    fn o(&self, env: &Env, s: Slot) -> &Obj {
        &self.f.objs[env[s as usize] as usize]
    }

    #[inline]
    fn place(&self, env: &Env, s: Slot) -> Option<LanePlace> {
        self.f.lane_place.get(env[s as usize] as usize).copied()
    }

    #[inline]
    fn change(&self, env: &Env, s: Slot) -> Option<LaneChange> {
        self.f
            .lane_change
            .get(env[s as usize] as usize)
            .copied()
            .flatten()
    }

    /// Evaluates a number.
    pub fn num(&self, n: &Num, env: &mut Env, mon: &mut [Mon]) -> f64 {
        match n {
            Num::Const(v) => *v,
            Num::Field(s, f) => num_field(self.o(env, *s), *f),
            Num::U(s, i) => {
                let o = self.o(env, *s);
                if *i < o.u_len as usize {
                    o.u[*i]
                } else {
                    f64::NAN
                }
            }
            Num::Bbox(s, i) => self.o(env, *s).bbox.get(*i).copied().unwrap_or(f64::NAN),
            Num::Ctx(c) => {
                let x = &self.f.ctx;
                match c {
                    CtxNum::WeatherConfidence => x.weather_confidence,
                    CtxNum::LightConfidence => x.light_confidence,
                    CtxNum::RoadConfidence => x.road_confidence,
                    CtxNum::ThermalAmbient => x.thermal_ambient_c,
                }
            }
            Num::Neg(a) => -self.num(a, env, mon),
            Num::Bin(op, a, b) => {
                let (x, y) = (self.num(a, env, mon), self.num(b, env, mon));
                match op {
                    ArOp::Add => x + y,
                    ArOp::Sub => x - y,
                    ArOp::Mul => x * y,
                    ArOp::Div => x / y,
                }
            }
            Num::Abs(a) => self.num(a, env, mon).abs(),
            Num::MinMax(max, v) => {
                let mut acc = f64::NAN;
                for x in v {
                    let x = self.num(x, env, mon);
                    if x.is_nan() {
                        return f64::NAN;
                    }
                    acc = if acc.is_nan() {
                        x
                    } else if *max {
                        acc.max(x)
                    } else {
                        acc.min(x)
                    };
                }
                acc
            }
            Num::Distance(a, b) => self.f.distance(env[*a as usize], env[*b as usize]),
            Num::LateralOffset(s) => self.o(env, *s).lateral_offset_m,
            Num::LaneHeading(s) => self.place(env, *s).map_or(f64::NAN, |p| p.heading_deg),
            Num::GapAhead(s) => self.place(env, *s).map_or(f64::NAN, |p| p.gap_m),
            Num::TimeGapAhead(s) => self.place(env, *s).map_or(f64::NAN, |p| p.time_gap_s),
            Num::LaneHalfWidth(s) => self
                .f
                .half_width
                .get(env[*s as usize] as usize)
                .copied()
                .unwrap_or(f64::NAN),
            Num::HeadingDiff(a, b) => {
                let d =
                    (self.o(env, *a).heading_deg - self.o(env, *b).heading_deg).rem_euclid(360.0);
                if d > 180.0 {
                    360.0 - d
                } else {
                    d
                }
            }
            Num::Weighted(vals, ws) => {
                let mut acc = 0.0;
                for (v, w) in vals.iter().zip(ws) {
                    acc += self.num(v, env, mon) * self.num(w, env, mon);
                }
                acc
            }
            Num::WeightedU(s, ws) => {
                let mut acc = 0.0;
                for (i, w) in ws.iter().enumerate() {
                    let o = self.o(env, *s);
                    let v = if i < o.u_len as usize {
                        o.u[i]
                    } else {
                        f64::NAN
                    };
                    acc += v * self.num(w, env, mon);
                }
                acc
            }
            Num::Count(set) => {
                let mut n = 0u32;
                self.each(set, env, &mut |_, ok, _| {
                    n += ok as u32;
                    true
                });
                n as f64
            }
            Num::SetAgg(func, v, set) => {
                let (mut acc, mut n) = (
                    match func {
                        AggFunc::Min => f64::INFINITY,
                        AggFunc::Max => f64::NEG_INFINITY,
                        _ => 0.0,
                    },
                    0u32,
                );
                self.each(set, env, &mut |_, ok, e2| {
                    if ok {
                        let x = self.num(v, e2, &mut []);
                        if !x.is_nan() {
                            n += 1;
                            acc = match func {
                                AggFunc::Min => acc.min(x),
                                AggFunc::Max => acc.max(x),
                                _ => acc + x,
                            };
                        }
                    }
                    true
                });
                agg_result(*func, acc, n)
            }
            Num::WinAgg {
                slot,
                func,
                value,
                window_us,
            } => {
                let x = self.num(value, env, mon);
                let now = self.f.now;
                let Some(Mon::Win(buf)) = mon.get_mut(*slot) else {
                    return f64::NAN;
                };
                if buf.back().is_some_and(|b| b.0 == now) {
                    buf.pop_back();
                }
                buf.push_back((now, x));
                while buf.front().is_some_and(|b| b.0 <= now - window_us) {
                    buf.pop_front();
                }
                let (mut acc, mut n) = (
                    match func {
                        AggFunc::Min => f64::INFINITY,
                        AggFunc::Max => f64::NEG_INFINITY,
                        _ => 0.0,
                    },
                    0u32,
                );
                for &(_, v) in buf.iter() {
                    if v.is_nan() {
                        continue;
                    }
                    n += 1;
                    acc = match func {
                        AggFunc::Min => acc.min(v),
                        AggFunc::Max => acc.max(v),
                        _ => acc + v,
                    };
                }
                agg_result(*func, acc, n)
            }
            Num::FromBool(c) => self.cond(c, env, mon) as u8 as f64,
        }
    }

    /// Evaluates a string.
    #[inline]
    pub fn str(&self, s: &Str, env: &Env) -> Sym {
        match s {
            Str::Const(x) => *x,
            Str::Field(slot, f) => {
                let o = self.o(env, *slot);
                match f {
                    StrField::Object => o.object,
                    StrField::Class => o.class,
                    StrField::Lane => o.lane,
                    StrField::Source => o.source,
                }
            }
            Str::Ctx(c) => match c {
                CtxStr::Weather => self.f.ctx.weather,
                CtxStr::Light => self.f.ctx.light,
                CtxStr::Road => self.f.ctx.road,
            },
            Str::LaneOf(slot) => self.o(env, *slot).lane,
            Str::LaneFrom(slot) => self.change(env, *slot).map_or(Sym::NONE, |c| c.from),
            Str::LaneTo(slot) => self.change(env, *slot).map_or(Sym::NONE, |c| c.to),
            Str::LaneDirection(slot) => self.change(env, *slot).map_or(Sym::NONE, |c| c.direction),
        }
    }

    /// The frame indexes of the set's objects that satisfy its condition, in the order of
    /// [`AnyExpr::Objects`]: nearest first to the object in slot 0 when `by_distance`, ties
    /// (and everything without `by_distance`) by object id; `name` gives an id's text.
    pub fn members<'n>(
        &self,
        set: &Set,
        env: &mut Env,
        by_distance: bool,
        name: impl Fn(Sym) -> &'n str,
    ) -> Vec<u32> {
        let mut out: Vec<(f64, u32)> = Vec::new();
        let origin = match by_distance {
            true => (self.f.objs.len() > env[0] as usize).then_some(env[0]),
            false => None,
        };
        self.each(set, env, &mut |i, ok, _| {
            if ok {
                let d = origin.map_or(0.0, |c| self.f.distance(c, i));
                out.push((d, i));
            }
            true
        });
        let objs = &self.f.objs;
        out.sort_by(|a, b| {
            a.0.total_cmp(&b.0)
                .then_with(|| name(objs[a.1 as usize].object).cmp(name(objs[b.1 as usize].object)))
        });
        out.into_iter().map(|(_, i)| i).collect()
    }

    /// Calls `f(index, condition holds)` for each object of the set's scope and class filter,
    /// until `f` returns false or the frame's [`Budget`] runs out (a step per object looked at).
    fn each(&self, set: &Set, env: &mut Env, f: &mut dyn FnMut(u32, bool, &mut Env) -> bool) {
        let slot = set.slot as usize;
        let saved = env[slot];
        let budget = &self.f.budget;
        let mut visit = |i: u32, env: &mut Env| -> bool {
            let o = &self.f.objs[i as usize];
            if !set.classes.admits(o.class) {
                return true;
            }
            env[slot] = i;
            let ok = match &set.cond {
                Some(c) => self.cond(c, env, &mut []),
                None => true,
            };
            f(i, ok, env)
        };
        match &set.scope {
            SetScope::All => {
                for i in 0..self.f.objs.len() as u32 {
                    if !budget.take(1) || !visit(i, env) {
                        break;
                    }
                }
            }
            SetScope::Zone(z) => {
                if let (Some(z), Some(site)) = (z, self.site) {
                    for i in 0..self.f.objs.len() as u32 {
                        if !budget.take(1) {
                            break;
                        }
                        let o = &self.f.objs[i as usize];
                        if site.inside(*z, o.lat, o.lon) && !visit(i, env) {
                            break;
                        }
                    }
                }
            }
            SetScope::Lane(l) => {
                let lane = self.str(l, env);
                if !lane.is_none() {
                    let idx = &self.f.by_lane;
                    let start = idx.partition_point(|(s, _)| *s < lane);
                    for &(s, i) in &idx[start..] {
                        if s != lane || !budget.take(1) || !visit(i, env) {
                            break;
                        }
                    }
                }
            }
            SetScope::Radius(r, c) => {
                let r = self.num(r, env, &mut []);
                let ci = env[*c as usize];
                let center = *self.o(env, *c);
                if r.is_finite() {
                    let dlat = ((r + 0.001) / EARTH_R_M).to_degrees();
                    let idx = &self.f.by_lat;
                    let start = idx.partition_point(|(lat, _)| *lat < center.lat - dlat);
                    for &(lat, i) in &idx[start..] {
                        if lat > center.lat + dlat || !budget.take(1) {
                            break;
                        }
                        if self.f.distance(ci, i) <= r && !visit(i, env) {
                            break;
                        }
                    }
                }
            }
        }
        env[slot] = saved;
    }

    /// Evaluates a condition, updating the monitors in `mon`.
    pub fn cond(&self, c: &Cond, env: &mut Env, mon: &mut [Mon]) -> bool {
        match c {
            Cond::Const(b) => *b,
            Cond::Cmp(op, a, b) => {
                let x = self.num(a, env, mon);
                op.apply(x, self.num(b, env, mon))
            }
            Cond::CmpK(op, a, k) => {
                let x = match a {
                    Num::U(s, i) => {
                        let o = self.o(env, *s);
                        if *i < o.u_len as usize {
                            o.u[*i]
                        } else {
                            f64::NAN
                        }
                    }
                    Num::Field(s, NumField::Speed) => self.o(env, *s).speed_mps,
                    _ => self.num(a, env, mon),
                };
                op.apply(x, *k)
            }
            Cond::StrEq(eq, a, b) => {
                let (x, y) = (self.str(a, env), self.str(b, env));
                let same = x == y && !x.is_none();
                if *eq {
                    same
                } else {
                    !same
                }
            }
            Cond::ObjEq(eq, a, b) => (env[*a as usize] == env[*b as usize]) == *eq,
            Cond::BoolEq(eq, a, b) => {
                let x = self.cond(a, env, mon);
                (x == self.cond(b, env, mon)) == *eq
            }
            Cond::InNum(a, l) => {
                let x = self.num(a, env, mon);
                let mut hit = false;
                for y in l {
                    hit |= self.num(y, env, mon) == x;
                }
                hit
            }
            Cond::InStr(a, l) => {
                let x = self.str(a, env);
                !x.is_none() && l.iter().any(|y| self.str(y, env) == x)
            }
            Cond::And(items) => {
                let mut r = true;
                for (c, st) in items {
                    if r || *st {
                        r &= self.cond(c, env, mon);
                    }
                }
                r
            }
            Cond::Or(items) => {
                let mut r = false;
                for (c, st) in items {
                    if !r || *st {
                        r |= self.cond(c, env, mon);
                    }
                }
                r
            }
            Cond::Not(c) => !self.cond(c, env, mon),
            Cond::Probe { id, body } => {
                let v = self.cond(body, env, mon);
                if let Some(p) = self.f.probes.get(*id) {
                    p.set(p.get() | if v { PROBE_TRUE } else { PROBE_FALSE });
                }
                v
            }
            Cond::KOf(k, items) => {
                let k = self.num(k, env, mon);
                let mut n = 0u32;
                for c in items {
                    n += self.cond(c, env, mon) as u32;
                }
                n as f64 >= k
            }
            Cond::For {
                slot,
                window_us,
                body,
            } => {
                let b = self.cond(body, env, mon);
                let now = self.f.now;
                let Some(Mon::For(start)) = mon.get_mut(*slot) else {
                    return false;
                };
                if b {
                    let s = *start.get_or_insert(now);
                    now - s >= *window_us
                } else {
                    *start = None;
                    false
                }
            }
            Cond::Within {
                slot,
                window_us,
                body,
            } => {
                let b = self.cond(body, env, mon);
                let now = self.f.now;
                let Some(Mon::Within(last)) = mon.get_mut(*slot) else {
                    return false;
                };
                if b {
                    *last = Some(now);
                }
                last.is_some_and(|t| now - t < *window_us)
            }
            Cond::ForAtLeast {
                slot,
                window_us,
                min,
                body,
            } => {
                let p = self.num(min, env, mon);
                let b = self.cond(body, env, mon);
                let now = self.f.now;
                let Some(Mon::ForAtLeast { first, buf, trues }) = mon.get_mut(*slot) else {
                    return false;
                };
                if *first == i64::MIN {
                    *first = now;
                }
                if let Some(&(t, old)) = buf.back() {
                    if t == now {
                        buf.pop_back();
                        *trues -= old as usize;
                    }
                }
                buf.push_back((now, b));
                *trues += b as usize;
                while let Some(&(t, old)) = buf.front() {
                    if t > now - window_us {
                        break;
                    }
                    buf.pop_front();
                    *trues -= old as usize;
                }
                now - *first >= *window_us && (*trues as f64) >= p * buf.len() as f64 - 1e-9
            }
            Cond::Edge { slot, rising, body } => {
                let b = self.cond(body, env, mon);
                let Some(Mon::Edge(prev)) = mon.get_mut(*slot) else {
                    return false;
                };
                let was = prev.unwrap_or(false);
                *prev = Some(b);
                if *rising {
                    b && !was
                } else {
                    !b && was
                }
            }
            Cond::Hyst {
                slot,
                above,
                value,
                threshold,
                release,
            } => {
                let v = self.num(value, env, mon);
                let t = self.num(threshold, env, mon);
                let r = self.num(release, env, mon);
                let Some(Mon::Hyst(on)) = mon.get_mut(*slot) else {
                    return false;
                };
                if *above {
                    if !*on && v > t {
                        *on = true;
                    } else if *on && v < r {
                        *on = false;
                    }
                } else if !*on && v < t {
                    *on = true;
                } else if *on && v > r {
                    *on = false;
                }
                *on
            }
            Cond::Exists(set) => {
                let mut hit = false;
                self.each(set, env, &mut |_, ok, _| {
                    hit |= ok;
                    !ok
                });
                hit
            }
            Cond::Forall(set) => {
                let mut all = true;
                self.each(set, env, &mut |_, ok, _| {
                    all &= ok;
                    ok
                });
                all
            }
            Cond::Inside(s, z) => match (z, self.site) {
                (Some(z), Some(site)) => {
                    let o = self.o(env, *s);
                    site.inside(*z, o.lat, o.lon)
                }
                _ => false,
            },
            Cond::LaneChange(s) => self.change(env, *s).is_some(),
            Cond::LaneAllows(s) => self.place(env, *s).is_none_or(|p| p.allowed),
            Cond::WrongWay(s) => {
                let lane = self.place(env, *s).map_or(f64::NAN, |p| p.heading_deg);
                let d = (self.o(env, *s).heading_deg - lane).rem_euclid(360.0);
                d.is_finite() && d > 120.0 && d < 240.0
            }
            Cond::SameLane(a, b) => {
                let (x, y) = (self.o(env, *a).lane, self.o(env, *b).lane);
                x == y && !x.is_none()
            }
            Cond::AheadOf(a, b) => self.f.ahead_of(env[*a as usize], env[*b as usize]),
        }
    }
}

fn agg_result(func: AggFunc, acc: f64, n: u32) -> f64 {
    match func {
        AggFunc::Min | AggFunc::Max | AggFunc::Avg if n == 0 => f64::NAN,
        AggFunc::Avg => acc / n as f64,
        _ => acc,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn haversine_matches_a_known_distance() {
        // One degree of latitude on a 6 371 km sphere.
        let d = haversine_m(0.0, 0.0, 1.0, 0.0);
        assert!((d - 6_371_000.0 * std::f64::consts::PI / 180.0).abs() < 1e-6);
    }
}
