//! The rule runtime behind the [`Evaluator`] hook: a checked rule set is compiled with
//! [`crate::runtime::compile_checked`] into one [`Engine`] per source, records are grouped
//! into frames and each frame is evaluated once.
//!
//! A frame is one source's instant: consecutive records of one `source` (the unit id every
//! record carries; records without one form one source of their own) sharing a `frame`
//! number, or a `ts` without one, as `roadctx replay` does. Each source has its own engine,
//! so its clock, its objects (ids are unique within a unit) and the time since each object
//! was last seen are its own: units whose clocks drift apart, or whose batches arrive late,
//! never end one another's events, and frame rules see one unit's frame.
//!
//! A batch can end in the middle of a frame, so the last frame of every source in a batch is
//! held back and evaluated with that source's next records (or when a newer frame of it
//! arrives, or at [`Evaluator::finish`]): one frame's worth of latency, never a frame split
//! in two. Event times are the records' times.
//!
//! Live input only ([`RuntimeFactory::silent_after`], what the daemon sets): a source that
//! falls silent (no record for that long on the caller's clock) has its held frame evaluated
//! and then frames without objects, at its last record's time plus the time it has been
//! silent, so its objects end as lost as they would have if the unit had gone on sending
//! empty frames (looked at whenever a batch comes, so only while some source sends). A
//! source silent for longer than the rules' horizon and the object timeout is dropped
//! (state is bounded by the sources sending now). Offline input (`roadctx run`, files)
//! leaves it off, so no event time depends on how long a frame took to compute.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::rules::{CheckedSet, Evaluator, EvaluatorFactory};
use crate::record::Record;
use crate::runtime::lanes::{LaneMemory, Position};
use crate::runtime::obj::Interner;
use crate::runtime::plan::Plan;
use crate::runtime::site::Site;
use crate::runtime::{compile_checked, obj, Engine, EngineOptions, Event, Frame, FrameContext};
use crate::store::{Query, QueryError, Store};

/// How long a live source may send nothing (the daemon's clock) before its objects count
/// as absent: what `roadctx serve` sets as [`RuntimeFactory::silent_after`].
pub const SILENT_AFTER: Duration = Duration::from_secs(3);

/// Builds rule runtimes: one per rule set (the daemon builds a new one at each reload).
#[derive(Debug, Default, Clone)]
pub struct RuntimeFactory {
    /// Live input: a source with no record for this long on the wall clock has its objects
    /// aged out (see the module doc). `None` (the default): event time is data time only.
    pub silent_after: Option<Duration>,
    /// Site file (lanes, zones) given to the rules, unless a rule file names its own.
    pub site: Option<std::path::PathBuf>,
    /// Evaluation steps a rule may take per frame (`None`: the engine's default; `Some(0)`:
    /// no limit).
    pub budget_steps: Option<u64>,
    /// What each source's learned lane map is learned from, shared by every runtime this
    /// factory (or a clone of it) builds: a runtime built at a rule reload, and a source
    /// that sends again after it was dropped for silence, start with the map learned so far
    /// ([`EvaluatorFactory::history`]: from the store's history, at the first build whose
    /// rules learn lanes).
    pub lanes: LaneMemories,
}

/// Lane memories per source (`None`: records without a `source`), and the store whose history
/// fills them at the first build whose rules need lanes. Clones share them.
#[derive(Debug, Clone, Default)]
pub struct LaneMemories(Arc<Mutex<Memories>>);

#[derive(Debug, Default)]
struct Memories {
    by_source: BTreeMap<Option<String>, LaneMemory>,
    history: Option<Store>,
}

impl LaneMemories {
    fn locked(&self) -> MutexGuard<'_, Memories> {
        match self.0.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        }
    }

    /// Approximate bytes of the memories kept for sources not running now.
    pub fn heap_bytes(&self) -> usize {
        self.locked()
            .by_source
            .values()
            .map(LaneMemory::heap_bytes)
            .sum()
    }

    /// Positions remembered for `source`.
    pub fn len_of(&self, source: Option<&str>) -> usize {
        self.locked()
            .by_source
            .get(&source.map(str::to_string))
            .map_or(0, LaneMemory::len)
    }
}

/// How far back from the newest stored record [`RuntimeFactory::remember_history`] reads.
pub const LANE_HISTORY_US: i64 = 15 * 60 * 1_000_000;

impl RuntimeFactory {
    /// Fills the lane memories from the store's newest history (from [`LANE_HISTORY_US`]
    /// before its newest record, at most [`crate::runtime::lanes::MAX_SAMPLES`] records; per
    /// source, the moving positions of records without a lane of their own), so that a
    /// daemon started again on its store has the lane map it had. Returns the positions
    /// remembered. Sources already remembered are kept.
    pub fn remember_history(&self, store: &Store) -> Result<usize, QueryError> {
        let Some(newest) = store.newest_us()? else {
            return Ok(0);
        };
        // at most as many records as a model keeps positions: a unit writing thousands of
        // records a second starts in well under a second, from the older part of the window
        let q = Query {
            from_us: Some(newest.saturating_sub(LANE_HISTORY_US)),
            limit: Some(crate::runtime::lanes::MAX_SAMPLES),
            ..Query::default()
        };
        let mut syms = Interner::default();
        let mut ctx = FrameContext::default();
        let mut points: BTreeMap<Option<String>, Vec<Position>> = BTreeMap::new();
        for rec in store.query(&q)? {
            let rec = rec?;
            let line = rec.line();
            let Ok(o) = obj::parse_obj(line, &mut syms, &mut ctx) else {
                continue;
            };
            if !o.lane.is_none() {
                continue;
            }
            let source = serde_json::from_str::<Placement>(line)
                .ok()
                .and_then(|p| p.source.map(|s| s.into_owned()));
            points.entry(source).or_default().push((
                o.lat,
                o.lon,
                o.speed_mps,
                o.heading_deg,
                o.object.0,
            ));
        }
        // the sources with the most positions, up to MAX_LANE_MEMORIES
        let mut points: Vec<(Option<String>, Vec<Position>)> = points.into_iter().collect();
        points.sort_by_key(|(_, p)| std::cmp::Reverse(p.len()));
        points.truncate(MAX_LANE_MEMORIES);
        let mut lanes = self.lanes.locked();
        let mut n = 0;
        for (source, p) in points {
            let m = LaneMemory::from_positions(p);
            if !m.is_empty() && !lanes.by_source.contains_key(&source) {
                n += m.len();
                lanes.by_source.insert(source, m);
            }
        }
        Ok(n)
    }
}

impl EvaluatorFactory for RuntimeFactory {
    fn history(&self, store: &Store) {
        self.lanes.locked().history = Some(store.clone());
    }

    fn build(&self, set: &CheckedSet) -> Result<Box<dyn Evaluator>, String> {
        // the files of the set as checked (a caller may have left some out, as `run`
        // leaves out `bench/`), not the folder read again
        let checked = set.files.iter().map(|(_, c)| c.clone()).collect();
        let loaded = compile_checked(checked, self.site.as_deref(), &BTreeMap::new())
            .map_err(|e| e.to_string())?;
        if loaded.plan.needs_lanes && loaded.site.is_none() {
            let store = self.lanes.locked().history.take();
            match store.map(|st| self.remember_history(&st)) {
                Some(Ok(0)) | None => {}
                Some(Ok(n)) => tracing::info!("lane maps learned from {n} stored positions"),
                Some(Err(e)) => {
                    tracing::warn!("cannot read the stored history for lane maps: {e}")
                }
            }
        }
        let rules = loaded.plan.rules.len();
        let mut opts = EngineOptions::default();
        if let Some(b) = self.budget_steps {
            opts.budget_steps = (b > 0).then_some(b);
        }
        Ok(Box::new(RuntimeEvaluator {
            // look-backs, and the suppression after an end (a replay shorter than that
            // would start again an event the first run suppressed)
            horizon_us: loaded
                .plan
                .rules
                .iter()
                .map(|r| r.horizon_us.max(r.suppress_us))
                .max()
                .unwrap_or(0),
            template: (loaded.plan, loaded.syms, loaded.site),
            opts,
            rules,
            sources: BTreeMap::new(),
            silent_after: self.silent_after,
            lanes: self.lanes.clone(),
        }))
    }
}

/// One source's engine and the frame held back for it.
struct SourceState {
    engine: Engine,
    held: Vec<String>,
    held_key: Option<i64>,
    held_from_us: Option<i64>,
    /// Newest record time of the source.
    last_ts_us: i64,
    /// When its last record came (daemon's clock).
    last_arrival: Instant,
}

/// An [`Engine`] per source, fed record by record.
pub struct RuntimeEvaluator {
    template: (Plan, Interner, Option<Site>),
    opts: EngineOptions,
    rules: usize,
    sources: BTreeMap<Option<String>, SourceState>,
    horizon_us: i64,
    silent_after: Option<Duration>,
    lanes: LaneMemories,
}

impl Drop for RuntimeEvaluator {
    /// Leaves every source's lane memory to the next runtime of the factory.
    fn drop(&mut self) {
        let mut lanes = self.lanes.locked();
        for (src, st) in &self.sources {
            keep_lanes(&mut lanes.by_source, src, st.engine.lane_memory());
        }
    }
}

/// The most sources whose lane memories are kept while they send nothing: a unit's own
/// cameras and feeds are a handful; records naming ever new sources (a misconfigured or
/// hostile client) cannot make the daemon keep positions for each.
pub const MAX_LANE_MEMORIES: usize = 64;

/// Keeps what an engine learned its lanes from (`m`) for the next runtime or the source's return:
/// only a memory that makes a map ([`crate::runtime::lanes::WARMUP`] positions); with
/// [`MAX_LANE_MEMORIES`] kept, the smallest goes.
fn keep_lanes(
    lanes: &mut BTreeMap<Option<String>, LaneMemory>,
    src: &Option<String>,
    m: LaneMemory,
) {
    if m.len() < crate::runtime::lanes::WARMUP {
        return;
    }
    if !lanes.contains_key(src) && lanes.len() >= MAX_LANE_MEMORIES {
        let smallest = lanes
            .iter()
            .min_by_key(|(_, v)| v.len())
            .map(|(k, v)| (k.clone(), v.len()));
        match smallest {
            Some((k, n)) if n < m.len() => {
                lanes.remove(&k);
            }
            _ => return,
        }
    }
    lanes.insert(src.clone(), m);
}

fn frame_key(r: &Record) -> i64 {
    r.frame.unwrap_or_else(|| r.ts_utc().timestamp_micros())
}

impl SourceState {
    fn run_held(&mut self, source: Option<&str>, out: &mut Vec<Event>) {
        self.held_from_us = None;
        self.held_key = None;
        if self.held.is_empty() {
            return;
        }
        let mut frame = Frame::default();
        let mut ctx = FrameContext::default();
        for line in self.held.drain(..) {
            match obj::parse_obj(&line, &mut self.engine.syms, &mut ctx) {
                Ok(o) => frame.objs.push(o),
                Err(e) => tracing::warn!("roadctx: the rules skipped a record: {e}"),
            }
        }
        frame.ctx = ctx;
        let events = self.engine.eval_frame(&mut frame);
        transitions(events, source, out);
    }
}

/// The engine's events of one source's frame; with a `source`, each names it.
fn transitions(events: Vec<Event>, source: Option<&str>, out: &mut Vec<Event>) {
    match source {
        Some(s) => out.extend(events.into_iter().map(|e| e.from_source(s))),
        None => out.extend(events),
    }
}

impl RuntimeEvaluator {
    fn new_source(&self, src: &Option<String>, now: Instant) -> SourceState {
        let (plan, syms, site) = &self.template;
        let mut engine = Engine::new(plan.clone(), syms.clone(), site.clone(), self.opts);
        if let Some(m) = self.lanes.locked().by_source.remove(src) {
            engine.remember_lanes(m);
        }
        SourceState {
            engine,
            held: Vec::new(),
            held_key: None,
            held_from_us: None,
            last_ts_us: i64::MIN,
            last_arrival: now,
        }
    }

    /// Sources without a record for `silent_after` (live input only): their held frame is
    /// complete, their objects are absent from then on (a frame without objects at their
    /// last time plus the silence); dropped once silent for longer than any state they
    /// could hold.
    fn tick_silent(&mut self, now: Instant, out: &mut Vec<Event>) {
        let Some(silent_after) = self.silent_after else {
            return;
        };
        let keep_us = self.horizon_us.max(0) + self.opts.object_timeout_us + 1_000_000;
        let mut gone = Vec::new();
        for (src, st) in self.sources.iter_mut() {
            let silent = now.saturating_duration_since(st.last_arrival);
            if silent < silent_after {
                continue;
            }
            st.run_held(src.as_deref(), out);
            let silent_us = i64::try_from(silent.as_micros()).unwrap_or(i64::MAX);
            if st.last_ts_us == i64::MIN {
                gone.push(src.clone());
                continue;
            }
            let at = st.last_ts_us.saturating_add(silent_us);
            // one empty frame per 100 ms of silence at most
            if at >= st.engine.now_us().saturating_add(100_000) {
                let events = st.engine.eval_empty_at(at);
                transitions(events, src.as_deref(), out);
            }
            if silent_us > keep_us {
                gone.push(src.clone());
            }
        }
        let mut lanes = self.lanes.locked();
        for g in gone {
            if let Some(st) = self.sources.remove(&g) {
                keep_lanes(&mut lanes.by_source, &g, st.engine.lane_memory());
            }
        }
    }
}

/// The fields of a record line that place it in a frame (besides its time).
#[derive(serde::Deserialize)]
struct Placement<'a> {
    #[serde(default)]
    frame: Option<i64>,
    #[serde(default, borrow)]
    source: Option<std::borrow::Cow<'a, str>>,
}

impl RuntimeEvaluator {
    /// Adds one record line (at `ts_us`, frame key `key`) to its source's held frame,
    /// evaluating the frame held before when this line starts a new one.
    fn feed(
        &mut self,
        source: Option<&str>,
        key: i64,
        ts_us: i64,
        line: String,
        now: Instant,
        out: &mut Vec<Event>,
    ) {
        let src = source.map(str::to_string);
        if !self.sources.contains_key(&src) {
            let st = self.new_source(&src, now);
            self.sources.insert(src.clone(), st);
        }
        let Some(st) = self.sources.get_mut(&src) else {
            return;
        };
        if st.held_key.is_some_and(|k| k != key) {
            st.run_held(source, out);
        }
        st.held_key = Some(key);
        st.last_arrival = now;
        st.last_ts_us = st.last_ts_us.max(ts_us);
        st.held_from_us = Some(st.held_from_us.map_or(ts_us, |h| h.min(ts_us)));
        st.held.push(line);
    }
}

impl Evaluator for RuntimeEvaluator {
    fn eval(&mut self, records: &[Record]) -> Vec<Event> {
        let mut out = Vec::new();
        let now = Instant::now();
        for r in records {
            match serde_json::to_string(r) {
                Ok(line) => {
                    let ts = r.ts_utc().timestamp_micros();
                    self.feed(r.source.as_deref(), frame_key(r), ts, line, now, &mut out);
                }
                Err(e) => tracing::warn!("roadctx: the rules skipped a record: {e}"),
            }
        }
        self.tick_silent(now, &mut out);
        out
    }

    fn suspended(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (src, st) in &self.sources {
            for s in st.engine.suspended_rules() {
                out.push(match src {
                    Some(u) => format!("unit `{u}`: {s}"),
                    None => s.to_string(),
                });
            }
        }
        out
    }

    fn eval_lines(&mut self, lines: &[(&str, i64)]) -> Vec<Event> {
        let mut out = Vec::new();
        let now = Instant::now();
        for &(line, ts) in lines {
            match serde_json::from_str::<Placement>(line) {
                Ok(p) => {
                    let source = p.source.map(|s| s.into_owned());
                    let key = p.frame.unwrap_or(ts);
                    self.feed(source.as_deref(), key, ts, line.to_string(), now, &mut out);
                }
                Err(e) => tracing::warn!("roadctx: the rules skipped a record: {e}"),
            }
        }
        self.tick_silent(now, &mut out);
        out
    }

    fn rule_count(&self) -> usize {
        self.rules
    }

    fn state_bytes(&self) -> usize {
        let held: usize = self
            .sources
            .values()
            .map(|st| st.engine.state_bytes() + st.held.iter().map(|l| l.capacity()).sum::<usize>())
            .sum();
        held + self.lanes.heap_bytes()
    }

    fn finish(&mut self) -> Vec<Event> {
        let mut out = Vec::new();
        // the held frames in time order
        let mut order: Vec<(i64, Option<String>)> = self
            .sources
            .iter()
            .filter_map(|(s, st)| st.held_from_us.map(|t| (t, s.clone())))
            .collect();
        order.sort();
        for (_, s) in order {
            if let Some(st) = self.sources.get_mut(&s) {
                st.run_held(s.as_deref(), &mut out);
            }
        }
        out
    }

    fn horizon_us(&self) -> i64 {
        self.horizon_us
    }

    fn held_from_us(&self) -> Option<i64> {
        self.sources.values().filter_map(|s| s.held_from_us).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::Status;

    /// The lane-change fixture (six vehicles on lanes learned from their trajectories, `lc-1`
    /// changing lanes at about 22 s), its records from `from_s` to `to_s`.
    fn lane_fixture(from_s: f64, to_s: f64) -> Vec<Record> {
        let text = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("rules/fixtures/lane_change.jsonl"),
        )
        .unwrap();
        text.lines()
            .map(|l| Record::from_line(l).unwrap())
            .filter(|r| {
                let t = (r.ts_utc().timestamp_micros() % 60_000_000) as f64 / 1e6;
                (from_s..to_s).contains(&t)
            })
            .collect()
    }

    fn lane_changes(events: &[Event]) -> Vec<String> {
        events
            .iter()
            .filter(|e| e.rule == "lane_crossing" && e.status == Status::Start)
            .flat_map(|e| e.objects.clone())
            .collect()
    }

    #[test]
    fn lane_memories_are_bounded_in_number_and_need_a_map_s_worth() {
        let mem = |n: usize| {
            LaneMemory::from_positions((0..n).map(|i| (48.1 + i as f64 * 1e-6, 11.5, 10.0, 0.0, 1)))
        };
        let mut lanes = BTreeMap::new();
        keep_lanes(&mut lanes, &Some("small".into()), mem(10));
        assert!(lanes.is_empty(), "a memory too small for a map is not kept");
        for k in 0..MAX_LANE_MEMORIES + 10 {
            keep_lanes(&mut lanes, &Some(format!("s{k}")), mem(700 + k));
        }
        assert_eq!(lanes.len(), MAX_LANE_MEMORIES);
        // the smallest went first: the largest are kept
        assert!(lanes.contains_key(&Some(format!("s{}", MAX_LANE_MEMORIES + 9))));
        assert!(!lanes.contains_key(&Some("s0".to_string())));
        // one smaller than all kept is not taken in
        keep_lanes(&mut lanes, &Some("late".into()), mem(650));
        assert!(!lanes.contains_key(&Some("late".to_string())));
    }

    /// A runtime built at a rule reload takes up the lane memory of the one before: the
    /// learned map serves from its first frame, where a runtime of its own would need 600
    /// moving positions (10 s of this traffic) first and miss the change 1 s after the
    /// reload.
    #[test]
    fn a_rule_reload_keeps_the_learned_lane_map() {
        let dir = std::env::temp_dir().join(format!("roadctx-srt-lanes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // the standard rule without its tests (their fixtures are not in `dir`)
        let std_rules = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("rules/lane_crossing.rules"),
        )
        .unwrap();
        let rule = &std_rules[..std_rules.find("\ntest ").unwrap()];
        std::fs::write(dir.join("lanes.rules"), rule).unwrap();
        let set = super::super::rules::check_dir(&dir).unwrap();
        let (before, after) = (lane_fixture(0.0, 21.0), lane_fixture(21.0, 40.0));
        {
            let mut whole = RuntimeFactory::default().build(&set).unwrap();
            let mut events = whole.eval(&lane_fixture(0.0, 40.0));
            events.extend(whole.finish());
            assert_eq!(lane_changes(&events), vec!["lc-1".to_string()], "one run");
        }
        let factory = RuntimeFactory::default();
        let mut first = factory.build(&set).unwrap();
        assert!(lane_changes(&first.eval(&before)).is_empty());
        drop(first);
        assert!(factory.lanes.len_of(None) > 600);
        let mut second = factory.build(&set).unwrap();
        let mut events = second.eval(&after);
        events.extend(second.finish());
        assert_eq!(lane_changes(&events), vec!["lc-1".to_string()]);
        // without the memory, the same records find nothing
        let mut fresh = RuntimeFactory::default().build(&set).unwrap();
        let mut events = fresh.eval(&after);
        events.extend(fresh.finish());
        assert_eq!(lane_changes(&events), Vec::<String>::new());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Offline input (the default) is judged by data time alone: however long the caller
    /// takes between two frames, nothing ends in between; a live evaluator
    /// (`silent_after`) ages the silent source out on its own clock.
    #[test]
    fn event_times_are_data_times_unless_the_input_is_live() {
        let dir = std::env::temp_dir().join(format!("roadctx-srt-live-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("slow.rules"),
            "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
        )
        .unwrap();
        let set = super::super::rules::check_dir(&dir).unwrap();
        let rec = |ms: u32, src: &str| {
            Record::from_line(&format!(
                r#"{{"ts":"2026-01-15T08:00:00.{ms:03}Z","object":"v1","class":"car","lat":48.1,"lon":11.5,"speed_mps":0.5,"source":"{src}"}}"#
            ))
            .unwrap()
        };
        let run = |silent_after: Option<Duration>| {
            let mut ev = RuntimeFactory {
                silent_after,
                ..Default::default()
            }
            .build(&set)
            .unwrap();
            let mut all = ev.eval(&[rec(0, "a")]);
            all.extend(ev.eval(&[rec(100, "a")]));
            // unit `a` falls silent for longer than the object timeout (1 s) of the
            // caller's clock; unit `b` goes on
            std::thread::sleep(Duration::from_millis(1300));
            all.extend(ev.eval(&[rec(200, "b")]));
            all.extend(ev.finish());
            all.iter()
                .map(|t| (t.source.clone().unwrap(), t.status))
                .collect::<Vec<_>>()
        };
        let offline = run(None);
        // an event per unit, both still going at the end of the input
        assert_eq!(
            offline,
            vec![("a".into(), Status::Start), ("b".into(), Status::Start)],
            "{offline:?}"
        );
        let live = run(Some(Duration::from_millis(10)));
        assert!(
            live.contains(&("a".into(), Status::End)),
            "the live evaluator never aged unit `a` out: {live:?}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A tracker's ids never come back: objects come, stay a second and leave, each with a
    /// new id, for ten minutes of data. The rules' state (monitors, pairs, open events,
    /// interned ids, lanes) stays at what the objects present need.
    #[test]
    fn the_rules_state_is_bounded_while_ever_new_objects_come_and_go() {
        let dir = std::env::temp_dir().join(format!("roadctx-srt-churn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("churn.rules"),
            "rule slow_for {\n  match o: object\n  when for 500 ms { o.speed_mps < 1 m/s }\n  emit slow_for { object: o.object }\n}\n\
             rule close {\n  match {a, b}: object\n  when distance(a, b) < 30 m\n  emit close { a: a.object, b: b.object }\n}\n\
             rule changes {\n  match o: object\n  when lane_change(o)\n  emit changes { object: o.object }\n}\n",
        )
        .unwrap();
        let set = super::super::rules::check_dir(&dir).unwrap();
        let mut ev = RuntimeFactory::default().build(&set).unwrap();
        let t0 = 1_768_464_000_000_000i64;
        let mut at = Vec::new();
        for round in 0..600u32 {
            let mut batch = Vec::new();
            for f in 0..10u32 {
                let us = t0 + i64::from(round * 10 + f) * 100_000;
                for k in 0..20u32 {
                    let line = format!(
                        r#"{{"ts":"{}","object":"trk-{round}-{k}","class":"car","lat":{},"lon":{},"speed_mps":{},"heading_deg":90,"lane":"l{}","frame":{}}}"#,
                        crate::runtime::obj::format_ts(us),
                        48.1 + f64::from(k % 4) * 3e-5,
                        11.5 + f64::from(k) * 1e-4 + f64::from(f) * 1e-5,
                        if k % 3 == 0 { 0.2 } else { 8.0 },
                        (k + f / 5) % 4,
                        round * 10 + f,
                    );
                    batch.push(Record::from_line(&line).unwrap());
                }
            }
            let _ = ev.eval(&batch);
            if round == 60 || round == 599 {
                at.push(ev.state_bytes());
            }
        }
        assert!(at[0] > 0);
        assert!(
            at[1] <= at[0] + at[0] / 5,
            "state after 1 min {} bytes, after 10 min {} bytes",
            at[0],
            at[1]
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_slow_object_starts_and_ends_one_event() {
        let dir = std::env::temp_dir().join(format!("roadctx-srt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("slow.rules"),
            "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
        )
        .unwrap();
        let set = super::super::rules::check_dir(&dir).unwrap();
        let mut ev = RuntimeFactory::default().build(&set).unwrap();
        assert_eq!(ev.rule_count(), 1);
        let rec = |s: u32, v: f64| {
            Record::from_line(&format!(
                r#"{{"ts":"2026-01-15T08:00:{s:02}Z","object":"v1","class":"car","lat":48.1,"lon":11.5,"speed_mps":{v}}}"#
            ))
            .unwrap()
        };
        let mut all = Vec::new();
        // Split across batches; the last frame of each batch is held back.
        all.extend(ev.eval(&[rec(0, 5.0), rec(1, 0.5)]));
        all.extend(ev.eval(&[rec(2, 0.4), rec(3, 5.0)]));
        all.extend(ev.eval(&[rec(4, 6.0)]));
        all.extend(ev.finish());
        let phases: Vec<(Status, i64)> = all.iter().map(|t| (t.status, t.ts_us)).collect();
        let t0 = 1_768_464_000_000_000i64; // 2026-01-15T08:00:00Z
        assert_eq!(
            phases.first(),
            Some(&(Status::Start, t0 + 1_000_000)),
            "{all:?}"
        );
        assert_eq!(phases.last().map(|p| p.0), Some(Status::End), "{all:?}");
        assert!(all.iter().all(|t| t.rule == "slow" && t.id == all[0].id));
        // the stored lines with their times give the same transitions
        let mut ev2 = RuntimeFactory::default().build(&set).unwrap();
        let lines: Vec<(String, i64)> = [(0, 5.0), (1, 0.5), (2, 0.4), (3, 5.0), (4, 6.0)]
            .iter()
            .map(|&(s, v)| {
                let r = rec(s, v);
                (
                    serde_json::to_string(&r).unwrap(),
                    r.ts_utc().timestamp_micros(),
                )
            })
            .collect();
        let refs: Vec<(&str, i64)> = lines.iter().map(|(l, t)| (l.as_str(), *t)).collect();
        let mut again = ev2.eval_lines(&refs[..3]);
        again.extend(ev2.eval_lines(&refs[3..]));
        again.extend(ev2.finish());
        assert_eq!(again, all);
        // two units numbering their objects alike: two events, two ids
        let mut ev3 = RuntimeFactory::default().build(&set).unwrap();
        let of = |src: &str| {
            let mut r = rec(1, 0.5);
            r.source = Some(src.into());
            r
        };
        let both = ev3.eval(&[of("rsu-1"), of("rsu-2")]);
        let both: Vec<_> = both.into_iter().chain(ev3.finish()).collect();
        assert_eq!(both.len(), 2, "{both:?}");
        assert_ne!(both[0].id, both[1].id);
        assert_eq!(both[0].source.as_deref(), Some("rsu-1"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
