//! The engine: frames in, events out. Owns the per-rule, per-key state (monitors and open
//! events), the pair joins, the event lifecycle (start, update when fields change, end when
//! the condition stops holding, when `until` holds, or when the key's objects have not been
//! seen for the object timeout) and suppression of repeats. Keys are freed when their objects
//! leave, so state is bounded by the objects present and the rules' horizons.

use std::collections::HashMap;

use super::budget::{Suspension, DEFAULT_BUDGET_STEPS};
use super::compile::MAX_SLOTS;
use super::eval::{Ctx, Env, FrameView, Mon, EARTH_R_M, PROBE_FALSE, PROBE_TRUE};
use super::event::{event_id, link, Denm, Event, FieldValue, Fields, Status};
use super::flat::Flat;
use super::lanes::{LaneMemory, LaneModel};
use super::obj::{format_ts, FrameContext, Interner, Obj, Sym};
use super::plan::*;
use super::site::Site;

/// How the engine runs.
#[derive(Debug, Clone, Copy)]
pub struct EngineOptions {
    /// Produce events (start / update / end); without, only matches are counted.
    pub events: bool,
    /// An object not seen for this long has left: its open events end, its state is freed.
    pub object_timeout_us: i64,
    /// DENM validity duration for rules that declare a cause, seconds.
    pub denm_validity_s: f64,
    /// DENM relevance radius, metres.
    pub denm_relevance_m: f64,
    /// Evaluation steps each rule may take per frame ([`budget`](super::budget)); a rule
    /// that needs more is suspended. `None`: no limit.
    pub budget_steps: Option<u64>,
}

impl Default for EngineOptions {
    fn default() -> Self {
        EngineOptions {
            events: true,
            object_timeout_us: 1_000_000,
            denm_validity_s: 60.0,
            denm_relevance_m: 200.0,
            budget_steps: Some(DEFAULT_BUDGET_STEPS),
        }
    }
}

/// One frame of input: the records sharing a frame number (or, without one, a timestamp).
#[derive(Debug, Clone, Default)]
pub struct Frame {
    /// The records.
    pub objs: Vec<Obj>,
    /// Frame context.
    pub ctx: FrameContext,
}

#[derive(Debug, Clone)]
struct Open {
    id: String,
    start_us: i64,
    fields: Fields,
}

#[derive(Debug, Clone)]
struct KeyState {
    mon: Vec<Mon>,
    last_seen: i64,
    last_match: i64,
    suppress_until: i64,
    rearm: bool,
    open: Option<Open>,
    pos: (f64, f64),
}

impl KeyState {
    fn new(kinds: &[SlotKind]) -> KeyState {
        KeyState {
            mon: kinds.iter().map(|k| Mon::new(*k)).collect(),
            last_seen: i64::MIN,
            last_match: i64::MIN,
            suppress_until: i64::MIN,
            rearm: false,
            open: None,
            pos: (f64::NAN, f64::NAN),
        }
    }
    fn heap_bytes(&self) -> usize {
        self.mon
            .iter()
            .map(|m| m.heap_bytes() + std::mem::size_of::<Mon>())
            .sum::<usize>()
            + self
                .open
                .as_ref()
                .map_or(0, |o| o.id.len() + o.fields.0.len() * 48)
    }
}

type PairMap = HashMap<(Sym, Sym), KeyState, fxhash::FxBuildHasher>;

#[derive(Debug, Default)]
struct RuleState {
    frame: Option<KeyState>,
    single: Vec<Option<Box<KeyState>>>,
    live: Vec<Sym>,
    pairs: PairMap,
}

/// Per-condition trace of one key at one frame (for explain, why-not and test failures).
#[derive(Debug, Clone, PartialEq)]
pub struct KeyTrace {
    /// Object ids of the key.
    pub objects: Vec<String>,
    /// Each top-level conjunct: text, value, and for comparisons the two sides' values.
    pub conjuncts: Vec<ConjTrace>,
    /// Whether the whole condition held.
    pub holds: bool,
    /// The frame's time, microseconds.
    pub now_us: i64,
    /// The key's previous frame (`None`: first seen at this one), microseconds.
    pub previous_us: Option<i64>,
    /// Per object of the key: since when it has been seen without a gap longer than the
    /// object timeout, microseconds (`None` where the caller did not follow it:
    /// [`explain::Presence`](super::explain::Presence) does).
    pub seen_since_us: Vec<Option<i64>>,
}

/// One conjunct's value.
#[derive(Debug, Clone, PartialEq)]
pub struct ConjTrace {
    /// Source text.
    pub text: String,
    /// Its value at the frame.
    pub value: bool,
    /// For a comparison: (lhs text, lhs value, operator, rhs text, rhs value, unit type).
    pub sides: Option<(String, f64, CmpOp, String, f64, roadctx_grammar::ast::Type)>,
    /// The conjunct and its sub-conditions (comparisons, temporal operators) with their
    /// values at the frame, outermost first ([`explain::Part`](super::explain::Part)).
    pub parts: Vec<super::explain::Part>,
}

/// The rule runtime over a stream of frames.
pub struct Engine {
    /// The compiled rules.
    pub plan: Plan,
    /// Interned strings (object ids, lanes, classes, rule constants).
    pub syms: Interner,
    /// Options.
    pub opts: EngineOptions,
    /// Matches per rule so far (a key at a frame where the condition held).
    pub matches: Vec<u64>,
    site: Option<Site>,
    lanes: LaneModel,
    states: Vec<RuleState>,
    view: FrameView,
    pos_stamp: Vec<(i64, u32)>,
    out: Vec<Event>,
    frames: u64,
    cand: Vec<(Sym, f64, u32, bool, bool)>,
    /// Event time of the next release of the symbols of objects that left.
    next_release_us: i64,
    /// How long after its last record an object's symbol and per-object slots are kept.
    retain_us: i64,
    /// Scratch: symbols some rule still holds state for.
    busy: Vec<bool>,
    /// Per rule, per emitted field: for `count(S)`, the index of an `objects(S)` field of
    /// the same set `S`, whose list it counts.
    shared_sets: Vec<Vec<Option<usize>>>,
    /// Per rule: whether an emitted field keeps monitor state (a window aggregate, a
    /// temporal operator), so the fields are evaluated with the key's monitors every frame.
    emit_stateful: Vec<bool>,
    /// Per rule: whether its `until` keeps monitor state (`until for 2 s { .. }`), so it is
    /// evaluated with the key's monitors every frame.
    until_stateful: Vec<bool>,
    /// Scratch: (frame index, condition value) of a single-object rule's keys this frame.
    matched: Vec<(u32, bool)>,
    /// Per rule: the flat form of a single-object rule's condition without state
    /// ([`Flat`]), evaluated a column at a time instead of object by object.
    flats: Vec<Option<Flat>>,
    /// Scratch for the flat forms: per object, the comparisons that hold; a column of values.
    flat_bits: Vec<u64>,
    flat_vals: Vec<f64>,
    /// Per rule: whether it is suspended (over its budget at some frame).
    suspended: Vec<bool>,
    /// The suspensions so far, in the order they happened.
    suspensions: Vec<Suspension>,
    /// Per rule: the most steps it took in one frame.
    peak_steps: Vec<u64>,
}

impl Engine {
    /// An engine for `plan` (compiled against `syms`), with an optional site.
    pub fn new(plan: Plan, syms: Interner, site: Option<Site>, opts: EngineOptions) -> Engine {
        let n = plan.rules.len();
        let horizon = plan.rules.iter().map(|r| r.horizon_us).max().unwrap_or(0);
        let lanes_memory = if plan.needs_lanes {
            super::lanes::HOME_MEMORY_US
        } else {
            0
        };
        let retain_us = opts.object_timeout_us.max(horizon).max(lanes_memory);
        let probes = plan.probes.len();
        Engine {
            next_release_us: i64::MIN,
            retain_us,
            busy: Vec::new(),
            matched: Vec::new(),
            flats: plan
                .rules
                .iter()
                .map(|r| match r.kind {
                    MatchKind::Single if r.slots == 0 => Flat::new(&r.when),
                    _ => None,
                })
                .collect(),
            flat_bits: Vec::new(),
            flat_vals: Vec::new(),
            shared_sets: plan.rules.iter().map(|r| shared_sets(&r.emit)).collect(),
            emit_stateful: plan
                .rules
                .iter()
                .map(|r| r.emit.iter().any(|(_, e)| e.stateful()))
                .collect(),
            until_stateful: plan
                .rules
                .iter()
                .map(|r| r.until.as_ref().is_some_and(Cond::stateful))
                .collect(),
            matches: vec![0; n],
            suspended: vec![false; n],
            suspensions: Vec::new(),
            peak_steps: vec![0; n],
            states: (0..n).map(|_| RuleState::default()).collect(),
            lanes: LaneModel::new(site.is_some()),
            plan,
            syms,
            opts,
            site,
            view: FrameView::with_probes(probes),
            pos_stamp: Vec::new(),
            out: Vec::new(),
            frames: 0,
            cand: Vec::new(),
        }
    }

    /// Frames evaluated so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The rules suspended for taking more than their evaluation budget in one frame, in the
    /// order it happened. A suspended rule is not evaluated again by this engine: loading
    /// the rules again (a new engine) runs it again.
    pub fn suspended_rules(&self) -> &[Suspension] {
        &self.suspensions
    }

    /// Per rule (in plan order): the most evaluation steps it took in one frame so far (a
    /// suspended rule: up to its budget). What a budget must leave room for.
    pub fn peak_steps(&self) -> &[u64] {
        &self.peak_steps
    }

    /// The lane model (site lanes, or lanes estimated from trajectories).
    pub fn lanes(&self) -> &LaneModel {
        &self.lanes
    }

    /// What the lane map is learned from, to carry into another engine
    /// ([`Engine::remember_lanes`]).
    pub fn lane_memory(&self) -> LaneMemory {
        self.lanes.memory()
    }

    /// Takes up another engine's (or the stored history's) lane memory before the first
    /// frame: a lane map learned from it serves at once ([`LaneModel::remember`]).
    pub fn remember_lanes(&mut self, m: LaneMemory) {
        if self.plan.needs_lanes {
            self.lanes.remember(m, &mut self.syms);
        }
    }

    /// Approximate bytes of state held for keys and objects: monitors and open events of every
    /// rule, the per-object tables (interned ids, lane memory, positions).
    pub fn state_bytes(&self) -> usize {
        let mut total = self.syms.heap_bytes()
            + self.lanes.heap_bytes()
            + self.pos_stamp.capacity() * std::mem::size_of::<(i64, u32)>()
            + self.busy.capacity();
        for s in &self.states {
            total += s.single.capacity() * 8
                + s.pairs.capacity() * (16 + std::mem::size_of::<KeyState>());
            for k in s.single.iter().flatten() {
                total += std::mem::size_of::<KeyState>() + k.heap_bytes();
            }
            for k in s.pairs.values() {
                total += k.heap_bytes();
            }
        }
        total
    }

    /// Object ids the engine holds now: present, recently seen, or still needed by a rule
    /// (an open event, a suppression); ids of objects that left are released
    /// ([`Interner::release_unused`]) and their numbers reused.
    pub fn tracked_objects(&self) -> usize {
        self.syms.object_count()
    }

    /// Number of live keys (objects or pairs with state) over all rules.
    pub fn live_keys(&self) -> usize {
        self.states
            .iter()
            .map(|s| s.live.len() + s.pairs.len() + s.frame.is_some() as usize)
            .sum()
    }

    /// Prepares a frame: derived lane fields, the frame time, the indexes.
    fn prepare(&mut self, frame: &mut Frame) {
        self.prepare_at(frame, None);
    }

    /// [`Engine::prepare`] with the time of a frame without objects.
    fn prepare_at(&mut self, frame: &mut Frame, empty_at_us: Option<i64>) {
        let now = frame
            .objs
            .iter()
            .map(|o| o.ts_us)
            .min()
            .or(empty_at_us)
            .unwrap_or(0);
        if self.plan.needs_lanes {
            self.lanes
                .enrich(&mut frame.objs, self.site.as_ref(), &mut self.syms);
        }
        let v = &mut self.view;
        v.now = now;
        // Borrow the frame's objects for the evaluation (given back in `finish_frame`).
        std::mem::swap(&mut v.objs, &mut frame.objs);
        v.ctx = frame.ctx;
        v.half_width.clear();
        v.lane_change.clear();
        v.lane_place.clear();
        if self.plan.needs_lane_geo {
            v.lane_place = self.lanes.places(&v.objs, self.site.as_ref(), &self.syms);
        }
        if self.plan.needs_lanes {
            let lanes = &self.lanes;
            v.lane_change
                .extend(v.objs.iter().map(|o| lanes.change_of(o.object, o.ts_us)));
        }
        if self.plan.needs_lanes && self.lanes.active() {
            let (lanes, site, syms) = (&self.lanes, self.site.as_ref(), &self.syms);
            v.half_width
                .extend(v.objs.iter().map(|o| lanes.half_width(o, site, syms)));
        }
        v.index(&self.plan);
        if self.opts.events {
            let need = self.syms.len();
            if self.pos_stamp.len() < need {
                self.pos_stamp.resize(need, (i64::MIN, 0));
            }
            for (i, o) in v.objs.iter().enumerate() {
                self.pos_stamp[o.object.0 as usize] = (now, i as u32);
            }
        }
    }

    /// Evaluates one frame and returns the events it produced (in rule, then key order).
    pub fn eval_frame(&mut self, frame: &mut Frame) -> Vec<Event> {
        self.prepare(frame);
        self.frames += 1;
        self.eval_rules();
        self.finish_frame(frame);
        std::mem::take(&mut self.out)
    }

    /// Evaluates a frame without objects at `now_us`: the source saw nothing up to then, so
    /// its objects are absent and their events end as lost once they pass the object
    /// timeout. Does nothing (and returns nothing) when `now_us` is not after the last
    /// frame's time.
    pub fn eval_empty_at(&mut self, now_us: i64) -> Vec<Event> {
        if self.frames > 0 && now_us <= self.view.now {
            return Vec::new();
        }
        let mut frame = Frame::default();
        self.prepare_at(&mut frame, Some(now_us));
        self.frames += 1;
        self.eval_rules();
        self.finish_frame(&mut frame);
        std::mem::take(&mut self.out)
    }

    fn finish_frame(&mut self, frame: &mut Frame) {
        std::mem::swap(&mut self.view.objs, &mut frame.objs);
        let now = self.view.now;
        if now >= self.next_release_us {
            self.next_release_us = now.saturating_add(1_000_000);
            self.release_left(now);
        }
    }

    /// Releases the ids of objects without a record for longer than the retention (the
    /// object timeout, the rules' longest horizon and the lane memory, whichever is longest)
    /// that no rule holds state for (an open event still to end, a suppression running), with
    /// their per-object slots. A returning id then starts as a new object, as it would have
    /// after the timeout anyway: nothing any rule evaluates depends on the release.
    fn release_left(&mut self, now: i64) {
        let busy = &mut self.busy;
        busy.clear();
        busy.resize(self.syms.len(), false);
        let mut mark = |s: Sym| {
            if let Some(b) = busy.get_mut(s.0 as usize) {
                *b = true;
            }
        };
        for st in &self.states {
            st.live.iter().for_each(|&s| mark(s));
            for (a, b) in st.pairs.keys() {
                mark(*a);
                mark(*b);
            }
        }
        let busy = &self.busy;
        let (pos_stamp, lanes, states) = (&mut self.pos_stamp, &mut self.lanes, &mut self.states);
        self.syms.release_unused(
            now.saturating_sub(self.retain_us),
            |s| !busy.get(s.0 as usize).copied().unwrap_or(true),
            |s| {
                let k = s.0 as usize;
                if let Some(p) = pos_stamp.get_mut(k) {
                    *p = (i64::MIN, 0);
                }
                lanes.forget(s);
                for st in states.iter_mut() {
                    if let Some(slot) = st.single.get_mut(k) {
                        *slot = None;
                    }
                }
            },
        );
    }

    /// Evaluates every rule that is not suspended over the prepared frame, each with a fresh
    /// budget; suspends those that run out of it.
    fn eval_rules(&mut self) {
        for r in 0..self.plan.rules.len() {
            if self.suspended[r] {
                continue;
            }
            self.view.budget.reset(self.opts.budget_steps);
            self.eval_rule(r);
            let budget = self.opts.budget_steps.unwrap_or(u64::MAX);
            let used = budget - self.view.budget.left();
            self.peak_steps[r] = self.peak_steps[r].max(used);
            if self.view.budget.over() {
                self.suspend(r, budget);
            }
        }
        self.view.budget.reset(None);
    }

    /// Suspends rule `r`: its open events end with reason `suspended` (in key order), its
    /// state is freed, and it is not evaluated again. Called as soon as its budget ran out,
    /// before it built any event of that frame from a set it could not finish.
    fn suspend(&mut self, r: usize, budget_steps: u64) {
        let now = self.view.now;
        let rule = &self.plan.rules[r];
        let st = std::mem::take(&mut self.states[r]);
        let first = self.out.len();
        if self.opts.events {
            // The frame's key (no objects), each object's, each pair's.
            let single = st.single.iter().enumerate().filter_map(|(i, k)| {
                let k = k.as_deref()?;
                Some((k, [Sym(i as u32), Sym::NONE], 1))
            });
            let pairs = st.pairs.iter().map(|(key, k)| (k, [key.0, key.1], 2));
            let keys = st.frame.iter().map(|k| (k, [Sym::NONE; 2], 0));
            for (ks, objects, n) in keys.chain(single).chain(pairs) {
                if ks.open.is_some() {
                    self.out.push(make_event(
                        rule,
                        ks,
                        Status::End,
                        Some("suspended"),
                        now,
                        &objects[..n],
                        &self.syms,
                        &self.opts,
                    ));
                }
            }
            self.out[first..].sort_by(|a, b| a.objects.cmp(&b.objects));
        }
        self.suspended[r] = true;
        self.suspensions.push(Suspension {
            rule: rule.name.clone(),
            file: rule.file.clone(),
            line: rule.line,
            frame: self.frames,
            ts_us: now,
            budget_steps,
            ended_events: self.out.len() - first,
        });
    }

    fn eval_rule(&mut self, r: usize) {
        let rule = &self.plan.rules[r];
        let stateful = self.opts.events || rule.slots > 0;
        let cx = Ctx {
            f: &self.view,
            site: self.site.as_ref(),
        };
        let mut env: Env = [0; MAX_SLOTS];
        let now = self.view.now;
        match rule.kind {
            MatchKind::Frame => {
                let st = &mut self.states[r];
                let ks = st
                    .frame
                    .get_or_insert_with(|| KeyState::new(&rule.slot_kinds));
                ks.last_seen = now;
                let m = self.view.budget.take(1) && cx.cond(&rule.when, &mut env, &mut ks.mon);
                if self.view.budget.over() {
                    return;
                }
                self.matches[r] += m as u64;
                if self.opts.events {
                    self.lifecycle(r, &[], m);
                }
            }
            MatchKind::Single => {
                // A step per object; a flat condition takes no other (it has no set).
                let budget = &self.view.budget;
                if !budget.take(self.view.objs.len() as u64) {
                    return;
                }
                // A flat condition: every object's comparisons first, one column at a time.
                let flat = self.flats[r].as_ref();
                let mut bits = std::mem::take(&mut self.flat_bits);
                if let Some(f) = flat {
                    f.eval(&self.view.objs, &mut bits, &mut self.flat_vals);
                }
                let holds = |i: usize, env: &mut Env| match flat {
                    Some(f) => f.holds(bits[i]),
                    None => cx.cond(&rule.when, env, &mut []),
                };
                if !stateful {
                    let mut n = 0u64;
                    for (i, o) in self.view.objs.iter().enumerate() {
                        if rule.classes[0].admits(o.class) {
                            env[0] = i as u32;
                            n += holds(i, &mut env) as u64;
                            if budget.over() {
                                break;
                            }
                        }
                    }
                    self.flat_bits = bits;
                    if !budget.over() {
                        self.matches[r] += n;
                    }
                    return;
                }
                let mut matched = std::mem::take(&mut self.matched);
                matched.clear();
                let st = &mut self.states[r];
                for (i, o) in self.view.objs.iter().enumerate() {
                    if !rule.classes[0].admits(o.class) {
                        continue;
                    }
                    env[0] = i as u32;
                    let k = o.object.0 as usize;
                    if rule.slots == 0 {
                        let m = holds(i, &mut env);
                        if m || st.single.get(k).is_some_and(|s| s.is_some()) {
                            matched.push((i as u32, m));
                        }
                        if budget.over() {
                            break;
                        }
                        continue;
                    }
                    if st.single.len() <= k {
                        st.single.resize_with(k + 1, || None);
                    }
                    let ks = st.single[k].get_or_insert_with(|| {
                        st.live.push(o.object);
                        Box::new(KeyState::new(&rule.slot_kinds))
                    });
                    ks.last_seen = now;
                    let m = cx.cond(&rule.when, &mut env, &mut ks.mon);
                    matched.push((i as u32, m));
                    if budget.over() {
                        break;
                    }
                }
                self.flat_bits = bits;
                if budget.over() {
                    self.matched = matched;
                    return;
                }
                let n = matched.iter().filter(|(_, m)| *m).count() as u64;
                self.matches[r] += n;
                if self.opts.events {
                    for &(i, m) in &matched {
                        self.lifecycle(r, &[i], m);
                    }
                }
                self.matched = matched;
                if !self.view.budget.over() {
                    self.sweep(r);
                }
            }
            MatchKind::Pair { unordered } => {
                self.eval_pairs(r, unordered, stateful);
                if stateful && !self.view.budget.over() {
                    self.sweep(r);
                }
            }
        }
    }

    fn eval_pairs(&mut self, r: usize, unordered: bool, stateful: bool) {
        let rule = &self.plan.rules[r];
        let Some(join) = &rule.join else { return };
        let cx = Ctx {
            f: &self.view,
            site: self.site.as_ref(),
        };
        let mut env: Env = [0; MAX_SLOTS];
        // A step per object tried as a candidate, one per pair tried.
        let budget = &self.view.budget;
        if !budget.take(self.view.objs.len() as u64) {
            return;
        }
        let cand = &mut self.cand;
        cand.clear();
        for (i, o) in self.view.objs.iter().enumerate() {
            if join.lane_key && o.lane.is_none() {
                continue;
            }
            env[0] = i as u32;
            env[1] = i as u32;
            let pa = rule.classes[0].admits(o.class)
                && join.alpha_a.iter().all(|c| cx.cond(c, &mut env, &mut []));
            let pb = rule.classes[1].admits(o.class)
                && join.alpha_b.iter().all(|c| cx.cond(c, &mut env, &mut []));
            if pa || pb {
                cand.push((o.lane, o.lat, i as u32, pa, pb));
            }
        }
        if budget.over() {
            return;
        }
        let radius = join.radius.as_ref().map(|n| cx.num(n, &mut env, &mut []));
        let max_dlat = radius
            .filter(|r| r.is_finite())
            .map(|r| ((r + 0.001) / EARTH_R_M).to_degrees());
        if join.lane_key {
            cand.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        } else if max_dlat.is_some() {
            cand.sort_unstable_by(|a, b| a.1.total_cmp(&b.1));
        }
        let mut found: Vec<(u32, u32, bool)> = Vec::new();
        let mut n = 0u64;
        let st = &mut self.states[r];
        let now = self.view.now;
        for x in 0..cand.len() {
            let (lane, lat, i, pai, pbi) = cand[x];
            // (the pairs tried are charged after the inner loop, which a set inside the
            // condition stops early when the budget runs out)
            let mut tried = 0u64;
            for &(lane2, lat2, j, paj, pbj) in &cand[x + 1..] {
                tried += 1;
                if join.lane_key && lane2 != lane {
                    break;
                }
                if let Some(d) = max_dlat {
                    if lat2 - lat > d {
                        break;
                    }
                }
                let (lo, hi, pal, pbl, pah, pbh) = if i < j {
                    (i, j, pai, pbi, paj, pbj)
                } else {
                    (j, i, paj, pbj, pai, pbi)
                };
                let mut tries = [(lo, hi, pal && pbh), (hi, lo, !unordered && pah && pbl)];
                if unordered {
                    tries[1].2 = false;
                }
                for (a, b, ok) in tries {
                    if !ok {
                        continue;
                    }
                    env[0] = a;
                    env[1] = b;
                    if rule.slots == 0 {
                        let m = join.rest.iter().all(|(c, _)| cx.cond(c, &mut env, &mut []));
                        n += m as u64;
                        if m && stateful {
                            found.push((a, b, true));
                        }
                    } else {
                        let key = (
                            self.view.objs[a as usize].object,
                            self.view.objs[b as usize].object,
                        );
                        let ks = st
                            .pairs
                            .entry(key)
                            .or_insert_with(|| KeyState::new(&rule.slot_kinds));
                        ks.last_seen = now;
                        let mut m = true;
                        for (c, s) in &join.rest {
                            if m || *s {
                                m &= cx.cond(c, &mut env, &mut ks.mon);
                            }
                        }
                        n += m as u64;
                        found.push((a, b, m));
                    }
                }
            }
            if !budget.take(tried) {
                return;
            }
        }
        self.matches[r] += n;
        if self.opts.events {
            for (a, b, m) in found {
                self.lifecycle(r, &[a, b], m);
            }
        }
    }

    /// Start / update / end for the key made of the frame objects `idx` whose condition value
    /// this frame is `m`.
    ///
    /// Once the rule's budget ran out (while building an earlier key's fields), nothing more
    /// changes: the rule is suspended after this frame's keys and its open events end then.
    /// A key whose `until` or fields ran it out keeps its event as it was, so no event carries
    /// a value computed over part of a set.
    fn lifecycle(&mut self, r: usize, idx: &[u32], m: bool) {
        if self.view.budget.over() {
            return;
        }
        let now = self.view.now;
        let rule = &self.plan.rules[r];
        // The key's objects (none for a frame rule, one, or a pair), without an allocation.
        let mut key = [Sym::NONE; 2];
        for (k, &i) in key.iter_mut().zip(idx) {
            *k = self.view.objs[i as usize].object;
        }
        let syms = &key[..idx.len().min(2)];
        let pos = idx
            .first()
            .map(|&i| {
                (
                    self.view.objs[i as usize].lat,
                    self.view.objs[i as usize].lon,
                )
            })
            .unwrap_or((f64::NAN, f64::NAN));
        let mut env: Env = [0; MAX_SLOTS];
        for (k, &i) in idx.iter().enumerate() {
            env[k] = i;
        }
        let cx = Ctx {
            f: &self.view,
            site: self.site.as_ref(),
        };
        let st = &mut self.states[r];
        let ks: &mut KeyState = match syms.len() {
            0 => match st.frame.as_mut() {
                Some(k) => k,
                None => return,
            },
            1 => {
                let k = syms[0].0 as usize;
                if st.single.len() <= k {
                    st.single.resize_with(k + 1, || None);
                }
                st.single[k].get_or_insert_with(|| {
                    st.live.push(syms[0]);
                    Box::new(KeyState::new(&rule.slot_kinds))
                })
            }
            _ => st
                .pairs
                .entry((syms[0], syms[1]))
                .or_insert_with(|| KeyState::new(&rule.slot_kinds)),
        };
        ks.last_seen = now;
        ks.pos = pos;
        if m {
            ks.last_match = now;
        } else {
            ks.rearm = false;
        }
        // `count(S)` fields whose set is that of an `objects(S)` field count its list: one
        // pass over the set for both (`shared`, from `Engine::new`).
        let shared = &self.shared_sets[r];
        let members_of = |memo: &mut Option<(usize, Vec<u32>)>,
                          j: usize,
                          cx: &Ctx,
                          env: &mut Env,
                          syms_tab: &Interner|
         -> Vec<u32> {
            if let Some((k, ids)) = memo.as_ref() {
                if *k == j {
                    return ids.clone();
                }
            }
            let ids = match rule.emit.get(j) {
                Some((_, AnyExpr::Objects(set))) => {
                    let by_distance = rule.kind != MatchKind::Frame;
                    cx.members(set, env, by_distance, |s| syms_tab.name(s))
                }
                _ => Vec::new(),
            };
            *memo = Some((j, ids.clone()));
            ids
        };
        let fields = |cx: &Ctx, env: &mut Env, syms_tab: &Interner, mon: &mut [Mon]| -> Fields {
            let mut out = Vec::with_capacity(rule.emit.len());
            let mut memo = None;
            for (k, (name, e)) in rule.emit.iter().enumerate() {
                let v = match e {
                    AnyExpr::Num(n, _) => {
                        let x = match shared.get(k).copied().flatten() {
                            Some(j) => members_of(&mut memo, j, cx, env, syms_tab).len() as f64,
                            None => cx.num(n, env, mon),
                        };
                        if x.is_finite() {
                            FieldValue::Num(x)
                        } else {
                            FieldValue::Null
                        }
                    }
                    AnyExpr::Bool(c) => FieldValue::Bool(cx.cond(c, env, mon)),
                    AnyExpr::Str(s) => {
                        let s = cx.str(s, env);
                        if s.is_none() {
                            FieldValue::Null
                        } else {
                            FieldValue::Str(syms_tab.name(s).to_string())
                        }
                    }
                    AnyExpr::Obj(s) => FieldValue::Str(
                        syms_tab
                            .name(cx.f.objs[env[*s as usize] as usize].object)
                            .to_string(),
                    ),
                    AnyExpr::Objects(_) => {
                        let ids = members_of(&mut memo, k, cx, env, syms_tab);
                        FieldValue::List(
                            ids.iter()
                                .map(|&i| {
                                    FieldValue::Str(
                                        syms_tab.name(cx.f.objs[i as usize].object).to_string(),
                                    )
                                })
                                .collect(),
                        )
                    }
                };
                out.push((name.clone(), v));
            }
            Fields(out)
        };
        // Whether this frame's fields equal `old`, evaluated without building them: an open
        // event's fields usually stay the same frame after frame. Exactly
        // `fields_close(&fields(..), old)` (the evaluation has no side effect, so `fields` may
        // evaluate them again).
        let same = |cx: &Ctx, env: &mut Env, syms_tab: &Interner, old: &Fields| -> bool {
            if old.0.len() != rule.emit.len() {
                return false;
            }
            let name_is =
                |v: &FieldValue, s: Sym| matches!(v, FieldValue::Str(t) if t == syms_tab.name(s));
            let mut memo = None;
            for (k, ((name, e), (was_name, was))) in rule.emit.iter().zip(&old.0).enumerate() {
                if name != was_name {
                    return false;
                }
                let eq = match e {
                    AnyExpr::Num(n, _) => {
                        let x = match shared.get(k).copied().flatten() {
                            Some(j) => members_of(&mut memo, j, cx, env, syms_tab).len() as f64,
                            None => cx.num(n, env, &mut []),
                        };
                        if x.is_finite() {
                            matches!(was, FieldValue::Num(y) if num_close(x, *y))
                        } else {
                            matches!(was, FieldValue::Null)
                        }
                    }
                    AnyExpr::Bool(c) => {
                        let b = cx.cond(c, env, &mut []);
                        matches!(was, FieldValue::Bool(y) if *y == b)
                    }
                    AnyExpr::Str(s) => {
                        let s = cx.str(s, env);
                        if s.is_none() {
                            matches!(was, FieldValue::Null)
                        } else {
                            name_is(was, s)
                        }
                    }
                    AnyExpr::Obj(s) => name_is(was, cx.f.objs[env[*s as usize] as usize].object),
                    AnyExpr::Objects(_) => {
                        let ids = members_of(&mut memo, k, cx, env, syms_tab);
                        matches!(was, FieldValue::List(v) if v.len() == ids.len()
                            && v.iter().zip(&ids).all(|(x, &i)| name_is(x, cx.f.objs[i as usize].object)))
                    }
                };
                if !eq {
                    return false;
                }
            }
            true
        };
        let over = || cx.f.budget.over();
        // Fields that keep monitors (`max(v over 2 s)`) see every frame of the key, open
        // event or not, so their window is filled when the event starts; they are evaluated
        // once here, and `same` compares with this value.
        let fresh = self.emit_stateful[r].then(|| fields(&cx, &mut env, &self.syms, &mut ks.mon));
        let changed = |cx: &Ctx, env: &mut Env, old: &Fields| {
            if !rule.update_on.is_empty() {
                let built;
                let now = match &fresh {
                    Some(f) => f,
                    None => {
                        built = fields(cx, env, &self.syms, &mut []);
                        &built
                    }
                };
                return rule
                    .update_on
                    .iter()
                    .any(|&i| now.0.get(i).map(|f| &f.1) != old.0.get(i).map(|f| &f.1));
            }
            match &fresh {
                Some(f) => !fields_close(f, old),
                None => !same(cx, env, &self.syms, old),
            }
        };
        let build = |cx: &Ctx, env: &mut Env| match &fresh {
            Some(f) => f.clone(),
            None => fields(cx, env, &self.syms, &mut []),
        };
        // A stateful `until` sees every frame of the key, like the condition.
        let until_fed = match &rule.until {
            Some(u) if self.until_stateful[r] => Some(cx.cond(u, &mut env, &mut ks.mon)),
            _ => None,
        };
        if over() {
            return;
        }
        let mut emit: Option<(Status, Option<&'static str>)> = None;
        if let Some(open) = &mut ks.open {
            let until =
                until_fed.or_else(|| rule.until.as_ref().map(|u| cx.cond(u, &mut env, &mut [])));
            if over() {
                return;
            }
            match until {
                Some(true) => {
                    emit = Some((Status::End, Some("until")));
                    ks.rearm = m;
                }
                Some(false) => {
                    // (fields evaluated over part of a set give no update: they are not taken)
                    if m && changed(&cx, &mut env, &open.fields) {
                        let f = build(&cx, &mut env);
                        if !over() {
                            open.fields = f;
                            emit = Some((Status::Update, None));
                        }
                    }
                }
                None => {
                    if m {
                        if changed(&cx, &mut env, &open.fields) {
                            let f = build(&cx, &mut env);
                            if !over() {
                                open.fields = f;
                                emit = Some((Status::Update, None));
                            }
                        }
                    } else {
                        emit = Some((Status::End, Some("condition")));
                    }
                }
            }
        } else if m && !ks.rearm && now >= ks.suppress_until {
            let fields = build(&cx, &mut env);
            if over() {
                return;
            }
            let names: Vec<&str> = syms.iter().map(|s| self.syms.name(*s)).collect();
            ks.open = Some(Open {
                id: event_id(&rule.name, &names, now),
                start_us: now,
                fields,
            });
            emit = Some((Status::Start, None));
        }
        if let Some((status, reason)) = emit {
            let ev = make_event(rule, ks, status, reason, now, syms, &self.syms, &self.opts);
            if status == Status::End {
                ks.open = None;
                ks.suppress_until = now.saturating_add(rule.suppress_us);
            }
            self.out.push(ev);
        }
    }

    /// Ends events of keys that stopped matching or whose objects left; frees left keys.
    fn sweep(&mut self, r: usize) {
        let now = self.view.now;
        let timeout = self.opts.object_timeout_us;
        let rule = &self.plan.rules[r];
        let pos_stamp = &self.pos_stamp;
        let present = |s: Sym| matches!(pos_stamp.get(s.0 as usize), Some(&(t, _)) if t == now);
        let events = self.opts.events;
        let st = &mut self.states[r];
        let out = &mut self.out;
        let syms = &self.syms;
        let opts = &self.opts;
        let mut i = 0;
        while i < st.live.len() {
            let s = st.live[i];
            let Some(Some(ks)) = st.single.get_mut(s.0 as usize) else {
                st.live.swap_remove(i);
                continue;
            };
            let seen = ks.last_seen == now || (events && present(s));
            if events && ks.last_match != now && seen && ks.open.is_some() && rule.until.is_none() {
                // Seen without being evaluated (e.g. class changed): the condition does not hold.
                out.push(make_event(
                    rule,
                    ks,
                    Status::End,
                    Some("condition"),
                    now,
                    &[s],
                    syms,
                    opts,
                ));
                ks.open = None;
                ks.suppress_until = now.saturating_add(rule.suppress_us);
            }
            if now - ks.last_seen > timeout && !present(s) {
                if ks.open.is_some() {
                    out.push(make_event(
                        rule,
                        ks,
                        Status::End,
                        Some("lost"),
                        now,
                        &[s],
                        syms,
                        opts,
                    ));
                }
                if now >= ks.suppress_until {
                    st.single[s.0 as usize] = None;
                    st.live.swap_remove(i);
                    continue;
                }
                ks.open = None;
                ks.mon = rule.slot_kinds.iter().map(|k| Mon::new(*k)).collect();
            }
            i += 1;
        }
        if !st.pairs.is_empty() {
            let first_pair_event = out.len();
            let mut gone = Vec::new();
            for (key, ks) in st.pairs.iter_mut() {
                let both = present(key.0) && present(key.1);
                if events
                    && ks.open.is_some()
                    && ks.last_match != now
                    && rule.until.is_none()
                    && (both || now - ks.last_seen > timeout)
                {
                    {
                        let reason = if both { "condition" } else { "lost" };
                        out.push(make_event(
                            rule,
                            ks,
                            Status::End,
                            Some(reason),
                            now,
                            &[key.0, key.1],
                            syms,
                            opts,
                        ));
                        ks.open = None;
                        ks.suppress_until = now.saturating_add(rule.suppress_us);
                    }
                }
                if now - ks.last_seen > timeout && !both {
                    if ks.open.is_some() {
                        out.push(make_event(
                            rule,
                            ks,
                            Status::End,
                            Some("lost"),
                            now,
                            &[key.0, key.1],
                            syms,
                            opts,
                        ));
                        ks.open = None;
                    }
                    if now >= ks.suppress_until {
                        gone.push(*key);
                    }
                }
            }
            for k in gone {
                st.pairs.remove(&k);
            }
            // The map's order depends on the symbols' numbers: give the ends in key order.
            out[first_pair_event..].sort_by(|a, b| a.objects.cmp(&b.objects));
        }
    }

    /// Traces every key of rule `r` at `frame` (optionally only keys containing `object`)
    /// without changing the engine's state, then evaluates the frame normally.
    pub fn eval_frame_traced(
        &mut self,
        frame: &mut Frame,
        r: usize,
        object: Option<&str>,
    ) -> (Vec<Event>, Vec<KeyTrace>) {
        self.prepare(frame);
        let probes = std::mem::take(&mut self.view.probes);
        let traces = self.trace(r, object);
        self.view.probes = probes;
        self.frames += 1;
        self.eval_rules();
        self.finish_frame(frame);
        (std::mem::take(&mut self.out), traces)
    }

    /// Traces every key of every rule at `frame`, then evaluates it normally (tests, coverage).
    pub fn eval_frame_traced_all(&mut self, frame: &mut Frame) -> (Vec<Event>, Vec<Vec<KeyTrace>>) {
        self.prepare(frame);
        let probes = std::mem::take(&mut self.view.probes);
        let traces = (0..self.plan.rules.len())
            .map(|r| self.trace(r, None))
            .collect();
        self.view.probes = probes;
        self.frames += 1;
        self.eval_rules();
        self.finish_frame(frame);
        (std::mem::take(&mut self.out), traces)
    }

    /// Per coverage probe of the plan ([`Plan::probes`]): whether its condition was seen
    /// true, and seen false, in the frames evaluated so far.
    pub fn probe_values(&self) -> Vec<(bool, bool)> {
        self.view
            .probes
            .iter()
            .map(|p| {
                let v = p.get();
                (v & PROBE_TRUE != 0, v & PROBE_FALSE != 0)
            })
            .collect()
    }

    /// The current frame's time (microseconds) after the last evaluation.
    pub fn now_us(&self) -> i64 {
        self.view.now
    }

    fn trace(&self, r: usize, object: Option<&str>) -> Vec<KeyTrace> {
        let Some(rule) = self.plan.rules.get(r) else {
            return Vec::new();
        };
        let want = object.and_then(|o| self.syms.get(o));
        if object.is_some() && want.is_none() {
            return Vec::new();
        }
        // (a trace is for a person reading it: no budget)
        self.view.budget.reset(None);
        let cx = Ctx {
            f: &self.view,
            site: self.site.as_ref(),
        };
        let objs = &self.view.objs;
        let mut keys: Vec<Vec<u32>> = Vec::new();
        match rule.kind {
            MatchKind::Frame => keys.push(Vec::new()),
            MatchKind::Single => {
                for (i, o) in objs.iter().enumerate() {
                    if rule.classes[0].admits(o.class) && want.is_none_or(|w| w == o.object) {
                        keys.push(vec![i as u32]);
                    }
                }
            }
            MatchKind::Pair { unordered } => {
                for i in 0..objs.len() {
                    for j in 0..objs.len() {
                        if i == j || (unordered && j < i) {
                            continue;
                        }
                        let (a, b) = (&objs[i], &objs[j]);
                        if rule.classes[0].admits(a.class)
                            && rule.classes[1].admits(b.class)
                            && want.is_none_or(|w| w == a.object || w == b.object)
                        {
                            keys.push(vec![i as u32, j as u32]);
                        }
                    }
                }
            }
        }
        let st = &self.states[r];
        let mut out = Vec::new();
        for k in keys {
            let syms: Vec<Sym> = k.iter().map(|&i| objs[i as usize].object).collect();
            let state = match syms.len() {
                0 => st.frame.as_ref(),
                1 => st.single.get(syms[0].0 as usize).and_then(|s| s.as_deref()),
                _ => st.pairs.get(&(syms[0], syms[1])),
            };
            let fresh = KeyState::new(&rule.slot_kinds);
            // (probes record what the engine evaluates: not this look-aside)
            let mut mon = state.unwrap_or(&fresh).mon.clone();
            let mut env: Env = [0; MAX_SLOTS];
            for (x, &i) in k.iter().enumerate() {
                env[x] = i;
            }
            let mut conj = Vec::new();
            let mut holds = true;
            for c in &rule.conjuncts {
                let mut side_mon = mon.clone();
                let before = mon.clone();
                let value = cx.cond(&c.cond, &mut env, &mut mon);
                holds &= value;
                let inner = match c.cond.unprobed() {
                    Cond::For { body, .. }
                    | Cond::Within { body, .. }
                    | Cond::ForAtLeast { body, .. } => body.unprobed(),
                    other => other,
                };
                let sides = match (inner, &c.sides) {
                    (Cond::CmpK(op, a, k), Some((t, ta, tb))) => {
                        let x = cx.num(a, &mut env, &mut side_mon);
                        Some((ta.clone(), x, *op, tb.clone(), *k, t.clone()))
                    }
                    (Cond::Cmp(op, a, b), Some((t, ta, tb))) => {
                        let x = cx.num(a, &mut env, &mut side_mon);
                        let y = cx.num(b, &mut env, &mut side_mon);
                        Some((ta.clone(), x, *op, tb.clone(), y, t.clone()))
                    }
                    _ => None,
                };
                let parts = super::explain::parts(&cx, c, &env, &before, &self.plan.probes);
                conj.push(ConjTrace {
                    text: c.text.clone(),
                    value,
                    sides,
                    parts,
                });
            }
            out.push(KeyTrace {
                objects: syms
                    .iter()
                    .map(|s| self.syms.name(*s).to_string())
                    .collect(),
                conjuncts: conj,
                holds,
                now_us: self.view.now,
                previous_us: state.map(|s| s.last_seen).filter(|&t| t != i64::MIN),
                seen_since_us: vec![None; syms.len()],
            });
        }
        out
    }

    /// The open events, in rule and key order (for a final report).
    pub fn open_events(&self) -> Vec<String> {
        let mut out = Vec::new();
        for st in &self.states {
            if let Some(o) = st.frame.as_ref().and_then(|k| k.open.as_ref()) {
                out.push(o.id.clone());
            }
            for k in st.single.iter().flatten() {
                if let Some(o) = &k.open {
                    out.push(o.id.clone());
                }
            }
            let mut p: Vec<&String> = st
                .pairs
                .values()
                .filter_map(|k| k.open.as_ref().map(|o| &o.id))
                .collect();
            p.sort();
            out.extend(p.into_iter().cloned());
        }
        out
    }
}

/// A number field sends an `update` only when it moved from the value last sent by more than
/// this fraction of that value ...
pub const UPDATE_RELATIVE: f64 = 0.05;
/// ... and by more than this much in its canonical unit (m, m/s, s, °C, deg, fraction).
pub const UPDATE_ABSOLUTE: f64 = 0.01;

/// Whether the number `x` of this frame is, for updates, the value `sent` last sent: whole
/// numbers (counts, indexes) exactly, others within the resolution.
fn num_close(x: f64, sent: f64) -> bool {
    if x.fract() == 0.0 && sent.fract() == 0.0 {
        return x == sent;
    }
    (x - sent).abs() <= UPDATE_ABSOLUTE.max(UPDATE_RELATIVE * sent.abs())
}

/// Whether this frame's fields `now` are, for updates, the fields `sent`: names, strings,
/// bools, lists and nulls equal, numbers within the resolution ([`num_close`]).
fn fields_close(now: &Fields, sent: &Fields) -> bool {
    now.0.len() == sent.0.len()
        && now.0.iter().zip(&sent.0).all(|((n, a), (m, b))| {
            n == m
                && match (a, b) {
                    (FieldValue::Num(x), FieldValue::Num(y)) => num_close(*x, *y),
                    _ => a == b,
                }
        })
}

/// For each emitted field that is `count(S)`, the index of an `objects(S)` field with the
/// same set: `count` counts exactly the objects `objects` lists.
fn shared_sets(emit: &[(String, AnyExpr)]) -> Vec<Option<usize>> {
    emit.iter()
        .map(|(_, e)| match e {
            AnyExpr::Num(Num::Count(set), _) => emit
                .iter()
                .position(|(_, x)| matches!(x, AnyExpr::Objects(s) if **s == **set)),
            _ => None,
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn make_event(
    rule: &RulePlan,
    ks: &KeyState,
    status: Status,
    reason: Option<&'static str>,
    now: i64,
    keys: &[Sym],
    syms: &Interner,
    opts: &EngineOptions,
) -> Event {
    let (id, start_us, fields) = match &ks.open {
        Some(o) => (o.id.clone(), o.start_us, o.fields.clone()),
        None => (String::new(), now, Fields::default()),
    };
    let objects: Vec<String> = keys.iter().map(|s| syms.name(*s).to_string()).collect();
    let seen = ks.last_seen;
    Event {
        id,
        rule: rule.name.clone(),
        event: rule.emit_name.clone(),
        status,
        ts: format_ts(now),
        ts_us: now,
        start_us,
        source: None,
        records: objects.iter().map(|o| link(seen, o)).collect(),
        objects,
        fields,
        lat: ks.pos.0,
        lon: ks.pos.1,
        severity: rule.severity,
        reason,
        denm: rule.denm.map(|(cause, sub)| Denm {
            cause,
            sub_cause: sub.unwrap_or(0),
            detection_time: format_ts(start_us),
            reference_time: format_ts(now),
            validity_s: opts.denm_validity_s,
            relevance_m: opts.denm_relevance_m,
            termination: status == Status::End,
        }),
        rules_file: rule.file.clone(),
        horizon_s: rule.horizon_us as f64 / 1e6,
    }
}

#[cfg(test)]
mod tests {
    use super::super::scan::tests::Lcg;
    use super::super::{load_rules, FrameReader};
    use super::*;
    use std::collections::BTreeMap;
    use std::path::Path;

    /// Every frame's events (and the match counts at the end) of `rules` over `text`, with
    /// the flat forms of the single-object conditions or without them.
    fn run(rules: &str, text: &str, events: bool, flat: bool) -> (Vec<String>, Vec<u64>) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(rules);
        let loaded = load_rules(&path, None, &BTreeMap::new()).unwrap();
        let proj = loaded.plan.projection(events);
        let mut e = loaded.engine(EngineOptions {
            events,
            ..EngineOptions::default()
        });
        if flat {
            assert!(e.flats.iter().any(Option::is_some), "{rules}: nothing flat");
        } else {
            e.flats.iter_mut().for_each(|f| *f = None);
        }
        let mut rd = FrameReader::new(std::io::Cursor::new(text.as_bytes())).projection(proj);
        let mut frame = Frame::default();
        let mut out = Vec::new();
        while rd.next_frame(&mut e.syms, &mut frame).unwrap() {
            out.push(format!("{:?}", e.eval_frame(&mut frame)));
        }
        (out, e.matches.clone())
    }

    #[test]
    fn flat_conditions_give_the_interpreters_matches_and_events() {
        // Objects coming and going, `u` at and around the thresholds (short, missing,
        // null), lateral offsets at and around 1.6 m: the same events frame by frame and the
        // same counts, with the contract rules and the standard hypothesis rules.
        let mut r = Lcg(17);
        let us = ["0.5", "0.9", "0.91", "0.49", "0.51", "0", "1", "0.7"];
        let mut text = String::new();
        for f in 0..400 {
            for id in 0..r.next(25) {
                if r.next(6) == 0 {
                    continue;
                }
                let u: Vec<&str> = (0..[4, 4, 4, 3, 0, 5][r.next(6)])
                    .map(|_| us[r.next(us.len())])
                    .collect();
                let u = match r.next(10) {
                    0 => String::new(),
                    1 => ",\"u\":null".into(),
                    _ => format!(",\"u\":[{}]", u.join(",")),
                };
                let lat = ["1.6", "-1.6", "1.601", "-2", "0.3", "null"][r.next(6)];
                text.push_str(&format!(
                    "{{\"ts\":\"2026-01-15T08:00:{:02}.{}00Z\",\"frame\":{f},\"object\":\"o{id}\",\"class\":\"car\",\"lat\":40.7484{},\"lon\":-73.9846,\"speed_mps\":0.{},\"lane\":\"L{}\",\"lateral_offset_m\":{lat}{u}}}\n",
                    f / 10 % 60,
                    f % 10,
                    r.next(10),
                    r.next(9),
                    r.next(2),
                ));
            }
        }
        for (rules, events) in [
            ("bench/contract.rules", false),
            ("bench/contract.rules", true),
            ("rules/hypothesis.rules", true),
            ("rules/hypothesis.rules", false),
        ] {
            let (a, b) = (
                run(rules, &text, events, true),
                run(rules, &text, events, false),
            );
            assert_eq!(a.1, b.1, "{rules}");
            assert!(a.1.iter().all(|&n| n > 0), "{rules}: {:?}", a.1);
            assert_eq!(a.0.len(), b.0.len());
            for (x, y) in a.0.iter().zip(&b.0) {
                assert_eq!(x, y, "{rules}");
            }
        }
    }
}
