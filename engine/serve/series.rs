//! `/api/v1/series`: the time series the dashboard draws, computed from the store over a
//! window (the last hour of stored records by default) cut into equal steps: distinct
//! objects per lane, the mean speed of the records, and the events each rule started.

use std::collections::{BTreeMap, HashSet};

use serde_json::{json, Value};

use crate::record::{parse_time, Record};
use crate::runtime::obj::format_ts;
use crate::store::{Query, Store};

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
    let to_us = match to {
        Some(t) => parse_time(t)
            .map_err(|e| SeriesError::Param("to", format!("`{t}`: {e}")))?
            .timestamp_micros(),
        None => store
            .newest_us()
            .map_err(store_err)?
            .map_or(0, |t| t.saturating_add(1)),
    };
    let (step_us, steps) = (step_s * 1_000_000, window_s / step_s);
    let from_us = to_us - window_s * 1_000_000;
    let slot = |ts: i64| -> Option<usize> {
        (ts >= from_us && ts < to_us).then(|| ((ts - from_us) / step_us) as usize)
    };
    let n = steps as usize;
    let mut lanes: BTreeMap<String, Vec<HashSet<String>>> = BTreeMap::new();
    let mut speed = vec![(0.0f64, 0u64); n];
    let q = Query {
        from_us: Some(from_us),
        to_us: Some(to_us),
        ..Query::default()
    };
    for r in store.query(&q).map_err(store_err)? {
        let r = r.map_err(store_err)?;
        let Some(i) = slot(r.ts_us) else { continue };
        let Ok(rec) = Record::from_line(r.line()) else {
            continue;
        };
        if let Some(v) = rec.speed_mps.filter(|v| v.is_finite()) {
            speed[i].0 += v;
            speed[i].1 += 1;
        }
        if let Some(lane) = rec.lane {
            let per = lanes.entry(lane).or_insert_with(|| vec![HashSet::new(); n]);
            per[i].insert(rec.object);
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
    let lanes: BTreeMap<String, Vec<usize>> = lanes
        .into_iter()
        .map(|(k, v)| (k, v.iter().map(HashSet::len).collect()))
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
