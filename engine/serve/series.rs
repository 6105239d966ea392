//! `/api/v1/series`: the time series the dashboard draws, computed from the store over a
//! window (the last hour of stored records by default) cut into equal steps: distinct
//! objects per lane, the mean speed of the records, and the events each rule started.
//!
//! A step that ended [`SETTLED_US`] before the newest stored record is final: its sums are
//! computed once and kept ([`SeriesCache`], [`CACHED_STEPS`] at most), so a dashboard that
//! asks every few seconds reads the records of its newest steps only, not the whole hour.
//! A record that arrives later than that for a step already kept is not counted in it.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::sync::{Arc, Mutex};

use serde::Deserialize;
use serde_json::{json, Value};

use crate::record::parse_time;
use crate::runtime::obj::format_ts;
use crate::store::{Query, Store};

/// How long after a step's end (in data time: before the newest stored record) it is final.
pub const SETTLED_US: i64 = 60_000_000;

/// Final steps kept at most (a day of minutes is 1,440).
pub const CACHED_STEPS: usize = 8_192;

/// The sums of one step: distinct objects per lane, and the speeds' sum and count.
#[derive(Debug, Default)]
struct Step {
    lanes: BTreeMap<String, usize>,
    speed: (f64, u64),
}

/// A step's key: its length in s and its start in µs.
type StepKey = (i64, i64);

/// Final steps already summed, by [`StepKey`]; oldest out first.
#[derive(Debug, Default)]
pub struct SeriesCache {
    inner: Mutex<Kept>,
}

/// The kept steps and their keys in the order they were kept.
#[derive(Debug, Default)]
struct Kept {
    steps: HashMap<StepKey, Arc<Step>>,
    order: VecDeque<StepKey>,
}

impl SeriesCache {
    fn get(&self, key: StepKey) -> Option<Arc<Step>> {
        self.inner.lock().ok()?.steps.get(&key).cloned()
    }

    fn put(&self, key: StepKey, step: Arc<Step>) {
        let Ok(mut g) = self.inner.lock() else {
            return;
        };
        let kept = &mut *g;
        if kept.steps.insert(key, step).is_none() {
            kept.order.push_back(key);
        }
        while kept.order.len() > CACHED_STEPS {
            if let Some(old) = kept.order.pop_front() {
                kept.steps.remove(&old);
            }
        }
    }
}

/// The fields a step sums, read without the rest of the record.
#[derive(Deserialize)]
struct Fields<'a> {
    #[serde(borrow)]
    object: Cow<'a, str>,
    #[serde(default, borrow)]
    lane: Option<Cow<'a, str>>,
    #[serde(default)]
    speed_mps: Option<f64>,
}

/// Sums the records of `[from_us, to_us)`.
fn sum_step(store: &Store, from_us: i64, to_us: i64) -> Result<Step, SeriesError> {
    let store_err = |e: crate::store::QueryError| SeriesError::Store(e.to_string());
    let q = Query {
        from_us: Some(from_us),
        to_us: Some(to_us),
        ..Query::default()
    };
    let mut lanes: BTreeMap<String, HashSet<String>> = BTreeMap::new();
    let mut speed = (0.0f64, 0u64);
    for r in store.query(&q).map_err(store_err)? {
        let r = r.map_err(store_err)?;
        let Ok(f) = serde_json::from_str::<Fields>(r.line()) else {
            continue;
        };
        if let Some(v) = f.speed_mps.filter(|v| v.is_finite()) {
            speed.0 += v;
            speed.1 += 1;
        }
        if let Some(lane) = f.lane {
            let per = match lanes.get_mut(lane.as_ref()) {
                Some(per) => per,
                None => lanes.entry(lane.into_owned()).or_default(),
            };
            if !per.contains(f.object.as_ref()) {
                per.insert(f.object.into_owned());
            }
        }
    }
    Ok(Step {
        lanes: lanes.into_iter().map(|(k, v)| (k, v.len())).collect(),
        speed,
    })
}

/// Steps a series holds at most.
pub const MAX_STEPS: i64 = 1_440;

/// The longest window, seconds (one day).
pub const MAX_WINDOW_S: i64 = 86_400;

/// Why a series was not made: the parameter at fault and what is wrong, or a store error.
#[derive(Debug)]
pub enum SeriesError {
    /// A parameter that does not read.
    Param(&'static str, String),
    /// The store failed a read.
    Store(String),
}

fn number(v: Option<&str>, name: &'static str, default: i64) -> Result<i64, SeriesError> {
    match v {
        None => Ok(default),
        Some(s) => s.parse::<i64>().map_err(|_| {
            SeriesError::Param(name, format!("`{s}` is not a whole number of seconds"))
        }),
    }
}

/// The series ending at `to` (RFC 3339; default: just after the newest stored record) over
/// `window_s` seconds (default 3600) in steps of `step_s` (default 60).
pub fn series(
    store: &Store,
    cache: &SeriesCache,
    to: Option<&str>,
    window_s: Option<&str>,
    step_s: Option<&str>,
) -> Result<Value, SeriesError> {
    let window_s = number(window_s, "window_s", 3_600)?;
    let step_s = number(step_s, "step_s", 60)?;
    if !(1..=MAX_WINDOW_S).contains(&window_s) {
        return Err(SeriesError::Param(
            "window_s",
            format!("`{window_s}` is out of range; expected 1 to {MAX_WINDOW_S}"),
        ));
    }
    if step_s < 1 || window_s / step_s > MAX_STEPS || window_s % step_s != 0 {
        return Err(SeriesError::Param(
            "step_s",
            format!(
                "`{step_s}` does not cut the window of {window_s} s into at most {MAX_STEPS} equal steps"
            ),
        ));
    }
    let store_err = |e: crate::store::QueryError| SeriesError::Store(e.to_string());
    let newest = store.newest_us().map_err(store_err)?;
    let to_us = match to {
        Some(t) => parse_time(t)
            .map_err(|e| SeriesError::Param("to", format!("`{t}`: {e}")))?
            .timestamp_micros(),
        None => newest.map_or(0, |t| t.saturating_add(1)),
    };
    let (step_us, steps) = (step_s * 1_000_000, window_s / step_s);
    let from_us = to_us - window_s * 1_000_000;
    let slot = |ts: i64| -> Option<usize> {
        (ts >= from_us && ts < to_us).then(|| ((ts - from_us) / step_us) as usize)
    };
    let n = steps as usize;
    let mut lanes: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    let mut speed = vec![(0.0f64, 0u64); n];
    for (i, mean) in speed.iter_mut().enumerate() {
        let start = from_us + i as i64 * step_us;
        let end = start + step_us;
        let settled = newest.is_some_and(|t| end.saturating_add(SETTLED_US) <= t);
        let key = (step_s, start);
        let step = match cache.get(key).filter(|_| settled) {
            Some(s) => s,
            None => {
                let s = Arc::new(sum_step(store, start, end)?);
                if settled {
                    cache.put(key, s.clone());
                }
                s
            }
        };
        *mean = step.speed;
        for (lane, count) in &step.lanes {
            lanes.entry(lane.clone()).or_insert_with(|| vec![0; n])[i] = *count;
        }
    }
    let mut events: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for row in store.events_range(from_us, i64::MAX) {
        let (_, ts, body) = row.map_err(store_err)?;
        let Ok(msg) = serde_json::from_slice::<Value>(&body) else {
            continue;
        };
        let start = msg["start_us"].as_i64().unwrap_or(ts);
        let (Some(i), Some(rule)) = (slot(start), msg["rule"].as_str()) else {
            continue;
        };
        events.entry(rule.to_string()).or_insert_with(|| vec![0; n])[i] += 1;
    }
    let times: Vec<String> = (0..steps)
        .map(|i| format_ts(from_us + i * step_us))
        .collect();
    let mean: Vec<Value> = speed
        .iter()
        .map(|&(s, c)| {
            if c == 0 {
                Value::Null
            } else {
                json!(s / c as f64)
            }
        })
        .collect();
    Ok(json!({
        "from": format_ts(from_us),
        "to": format_ts(to_us),
        "step_s": step_s,
        "t": times,
        "objects_per_lane": lanes,
        "mean_speed_mps": mean,
        "events_per_rule": events,
    }))
}
