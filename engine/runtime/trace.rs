//! Tracing one rule over stored history: the records of a window replayed through the
//! engine (every object: rules may look at neighbours), the keys of the rule traced at the
//! window's last frame and, for the objects asked about, at the frames before it. What
//! `roadctx explain` prints and the daemon's `/api/v1/events/{id}/explain` answers are both
//! made from a [`Traced`]; where the records come from (a store, a daemon) is the caller's.

use std::collections::BTreeMap;

use serde_json::{json, Value};

use super::engine::KeyTrace;
use super::explain::{self, Presence};
use super::obj::{format_ts, parse_obj};
use super::{EngineOptions, Frame, FrameContext, Loaded};

/// Seconds before a rule's horizon a trace starts: lanes estimated from trajectories need a
/// warm-up.
pub const WARM_UP_US: i64 = 30_000_000;

/// One rule traced at one frame.
#[derive(Debug)]
pub struct Traced {
    /// The rule's name.
    pub rule: String,
    /// Its file.
    pub file: String,
    /// Its line.
    pub line: usize,
    /// Its horizon, µs.
    pub horizon_us: i64,
    /// Where the replay began, µs.
    pub from_us: i64,
    /// The frame traced (the last one at or before the time asked), µs.
    pub last_us: i64,
    /// The keys at that frame: those with the objects asked about first, the exact key
    /// first of all, then those closest to holding.
    pub keys: Vec<KeyTrace>,
    /// The keys of the first object asked about at earlier frames within the horizon.
    pub earlier: Vec<KeyTrace>,
    /// Since when each object was seen.
    pub presence: Presence,
    /// Object timeout of the engine, µs.
    pub object_timeout_us: i64,
    /// The records replayed, by time: (object, line).
    pub lines: BTreeMap<i64, Vec<(String, String)>>,
}

/// Why nothing could be traced.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TraceError {
    /// The rules loaded hold no rule of that name.
    #[error("no rule `{0}` in the rules loaded")]
    NoRule(String),
    /// No record in the window.
    #[error("no records between {from} and {to}")]
    NoRecords {
        /// Start of the window.
        from: String,
        /// Its end.
        to: String,
    },
}

/// The window a trace of `rule` at `at_us` reads, `[from, to)` in µs; `None` without that
/// rule.
pub fn window(loaded: &Loaded, rule: &str, at_us: i64) -> Option<(i64, i64)> {
    let r = loaded.plan.rules.iter().find(|x| x.name == rule)?;
    Some((at_us - r.horizon_us - WARM_UP_US, at_us + 1))
}

/// Replays `records` (`(object, line)` in time order, the window of [`window`]) through
/// `loaded` and traces `rule` at the last frame; `objects` are the key asked about.
pub fn trace(
    loaded: Loaded,
    rule: &str,
    at_us: i64,
    objects: &[String],
    records: impl IntoIterator<Item = (String, String)>,
) -> Result<Traced, TraceError> {
    let Some(r) = loaded.plan.rules.iter().position(|x| x.name == rule) else {
        return Err(TraceError::NoRule(rule.to_string()));
    };
    let horizon = loaded.plan.rules[r].horizon_us;
    let from = at_us - horizon - WARM_UP_US;
    let mut engine = loaded.engine(EngineOptions::default());
    let mut presence = Presence::new(engine.opts.object_timeout_us);
    let mut frames: BTreeMap<i64, Frame> = BTreeMap::new();
    let mut lines: BTreeMap<i64, Vec<(String, String)>> = BTreeMap::new();
    for (object, line) in records {
        let mut ctx = FrameContext::default();
        if let Ok(o) = parse_obj(&line, &mut engine.syms, &mut ctx) {
            frames.entry(o.ts_us).or_default().objs.push(o);
            lines.entry(o.ts_us).or_default().push((object, line));
        }
    }
    let Some((&last, _)) = frames.iter().next_back() else {
        return Err(TraceError::NoRecords {
            from: format_ts(from),
            to: format_ts(at_us),
        });
    };
    let mut keys: Vec<KeyTrace> = Vec::new();
    // The keys of the objects asked about are traced over the horizon too (plus the object
    // timeout), to find the frame where a `for` that holds now last failed.
    let mut earlier: Vec<KeyTrace> = Vec::new();
    let trace_from = last - horizon - engine.opts.object_timeout_us;
    let first = objects.first().map(String::as_str);
    for (t, mut f) in std::mem::take(&mut frames) {
        presence.observe(
            t,
            lines.get(&t).into_iter().flatten().map(|(o, _)| o.as_str()),
        );
        if t == last {
            let (_, tr) = engine.eval_frame_traced(&mut f, r, first);
            keys = tr;
        } else if first.is_some() && t >= trace_from {
            let (_, tr) = engine.eval_frame_traced(&mut f, r, first);
            earlier.extend(tr);
        } else {
            engine.eval_frame(&mut f);
        }
    }
    let exact = |k: &KeyTrace| {
        objects.len() == k.objects.len() && objects.iter().all(|o| k.objects.contains(o))
    };
    keys.sort_by_key(|k| {
        (
            !exact(k),
            std::cmp::Reverse(k.conjuncts.iter().filter(|c| c.value).count()),
        )
    });
    for k in &mut keys {
        presence.fill(k);
    }
    let rp = &engine.plan.rules[r];
    Ok(Traced {
        rule: rp.name.clone(),
        file: rp.file.clone(),
        line: rp.line,
        horizon_us: horizon,
        from_us: from,
        last_us: last,
        keys,
        earlier,
        presence,
        object_timeout_us: engine.opts.object_timeout_us,
        lines,
    })
}

impl Traced {
    /// Whether `k` is the key of exactly `objects`.
    pub fn is_exact(k: &KeyTrace, objects: &[String]) -> bool {
        objects.len() == k.objects.len() && objects.iter().all(|o| k.objects.contains(o))
    }

    /// [`explain::key_json`] with, per condition, `broken_at`: where a `for` that holds now
    /// but not for long enough last failed.
    pub fn key_json(&self, k: &KeyTrace) -> Value {
        let mut v = explain::key_json(k);
        if let Some(conds) = v["conditions"].as_array_mut() {
            for (i, c) in conds.iter_mut().enumerate() {
                c["broken_at"] =
                    explain::broken_at(i, k, &self.earlier).map_or(Value::Null, Value::from);
            }
        }
        v
    }

    /// The keys with every one of `objects` (all keys with `all`), in [`Traced::keys`]'s order.
    pub fn keys_with(&self, objects: &[String], all: bool) -> Vec<&KeyTrace> {
        self.keys
            .iter()
            .filter(|k| all || objects.iter().all(|o| k.objects.contains(o)))
            .collect()
    }

    /// The JSON document of `roadctx explain --format json`: `keys` shown, `more_keys` left
    /// out; `event` the event's stored message (an explain of an event, started at
    /// `at_us`), `records` the records behind the keys when asked for.
    pub fn to_json(
        &self,
        keys: &[&KeyTrace],
        more_keys: usize,
        event: Option<&Value>,
        at_us: i64,
        records: Option<Value>,
    ) -> Value {
        json!({
            "rule": self.rule,
            "file": self.file,
            "line": self.line,
            "horizon_s": self.horizon_us as f64 / 1e6,
            "event": event.map(|ev| json!({
                "id": ev["id"],
                "start": format_ts(at_us),
                "fields": ev["fields"],
            })),
            "frame": format_ts(self.last_us),
            "window_from": format_ts(self.last_us - self.horizon_us),
            "keys": keys.iter().map(|k| self.key_json(k)).collect::<Vec<_>>(),
            "more_keys": more_keys,
            "records": records,
        })
    }

    /// The explain of a stored event (`roadctx explain --event ID --format json`): its key,
    /// at the frame it started.
    pub fn event_json(&self, ev: &Value) -> Value {
        let (_, at_us, objects) = event_key(ev);
        let keys = self.keys_with(&objects, false);
        let shown = keys.len().min(1);
        self.to_json(&keys[..shown], keys.len() - shown, Some(ev), at_us, None)
    }
}

/// The event's rule, start (µs) and key objects, from its stored message.
pub fn event_key(ev: &Value) -> (String, i64, Vec<String>) {
    let rule = ev["rule"].as_str().unwrap_or_default().to_string();
    let start = ev["start_us"].as_i64().unwrap_or_default();
    let objects = ev["objects"]
        .as_array()
        .map(|v| {
            v.iter()
                .filter_map(|o| o.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    (rule, start, objects)
}
