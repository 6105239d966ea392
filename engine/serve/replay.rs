//! Restart without losing events: the rules' state is rebuilt from the store before live
//! input is taken, and transitions a previous run already stored are not sent again.
//!
//! A SIGKILL can come after a batch is flushed (its MQTT messages acknowledged, its TCP
//! lines acked) and before its frames were evaluated — and the last frame of every batch is
//! held back until the next one. So the worker keeps a *watermark* beside the store
//! (`<store>.replay-from`, written before every batch write): a time at or before every
//! stored record that may not have been evaluated. On start, [`replay`] feeds the stored
//! records from `watermark − horizon` (the rules' longest look-back or suppression) — or
//! from the start of an event still open, if earlier (at most 10 min more) — through the
//! new evaluator. Event ids are stable (rule, key objects, start time), so a transition
//! re-derived this way is the one the previous run made: [`Seen::already_stored`] compares
//! it with the store's events tree (one row per id, its latest transition) and only the
//! missing ones are stored and published. Records the broker delivers again after the
//! restart were part of the replay: their line fingerprints ([`Seen::replayed`]) keep them
//! from being evaluated twice.

use std::collections::HashSet;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::path::{Path, PathBuf};

use crate::flow::rules::{Evaluator, Event};
use crate::record::Record;
use crate::store::{Query, QueryError, Store};

/// Replayed when the watermark file is missing or unreadable: this much before the newest
/// stored record, plus the horizon.
pub const FALLBACK_TAIL_US: i64 = 60_000_000;

/// How long before the replay's start an event still open may have started and still be
/// continued under its own id after a restart (the replay then starts at its start).
pub const MAX_OPEN_BACK_US: i64 = 600_000_000;

/// Records fed to the evaluator per call during a replay.
const CHUNK: usize = 4096;

/// The watermark file of a store.
pub fn watermark_path(store: &Path) -> PathBuf {
    let mut p = store.as_os_str().to_owned();
    p.push(".replay-from");
    PathBuf::from(p)
}

/// Reads the watermark (µs since the epoch), if there is a valid one.
pub fn read_watermark(path: &Path) -> Option<i64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// Writes the watermark (write a temporary file, then rename: never half a number). Not
/// synced: a watermark that is older than it should be only makes the next replay longer.
pub fn write_watermark(path: &Path, us: i64) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, format!("{us}\n"))?;
    std::fs::rename(&tmp, path)
}

fn fingerprint(line: &str) -> u64 {
    let mut h = DefaultHasher::new();
    line.hash(&mut h);
    h.finish()
}

/// What the replay leaves for the live phase.
#[derive(Debug, Default)]
pub struct Seen {
    /// Fingerprints of the replayed lines at or after the watermark.
    lines: HashSet<u64>,
    /// Time of the newest stored record at start, µs: transitions up to it may have been
    /// stored (and published) by an earlier run.
    pub newest_us: Option<i64>,
}

impl Seen {
    /// Whether this record was already evaluated by the replay (a redelivery).
    pub fn replayed(&self, line: &str) -> bool {
        !self.lines.is_empty() && self.lines.contains(&fingerprint(line))
    }

    /// Forgets the fingerprints (once redeliveries are over).
    pub fn forget_lines(&mut self) {
        self.lines = HashSet::new();
    }

    /// Whether fingerprints are still kept.
    pub fn has_lines(&self) -> bool {
        !self.lines.is_empty()
    }

    /// Whether `t` (or a later message of its event) is in the store already.
    pub fn already_stored(&self, store: &Store, t: &Event) -> bool {
        if self.newest_us.is_none_or(|n| t.ts_us > n) {
            return false;
        }
        let Ok(Some(body)) = store.event(&t.id) else {
            return false;
        };
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&body) else {
            return false;
        };
        let ts = v["ts"]
            .as_str()
            .and_then(|s| chrono::DateTime::parse_from_rfc3339(s).ok())
            .map(|d| d.timestamp_micros());
        let rank = |p: &str| match p {
            "start" => 0,
            "update" => 1,
            _ => 2,
        };
        match (ts, v["status"].as_str()) {
            (Some(ts), Some(status)) => (t.ts_us, rank(t.status.as_str())) <= (ts, rank(status)),
            _ => false,
        }
    }
}

/// What a replay did.
#[derive(Debug, Default)]
pub struct Replay {
    /// Records fed through the rules.
    pub records: u64,
    /// First time replayed, µs.
    pub from_us: Option<i64>,
    /// Transitions re-derived.
    pub transitions: u64,
    /// Those the store did not have (lost by the previous run): to store and publish.
    pub missing: Vec<Event>,
    /// For the live phase.
    pub seen: Seen,
}

/// The oldest start among the stored events whose last transition (from
/// [`MAX_OPEN_BACK_US`] before `from` on) is not an end.
fn open_since(store: &Store, from: i64) -> Result<Option<i64>, QueryError> {
    let mut oldest: Option<i64> = None;
    for (_, _, body) in store.events_between(from.saturating_sub(MAX_OPEN_BACK_US), i64::MAX)? {
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&body) else {
            continue;
        };
        if v["status"] == "end" {
            continue;
        }
        if let Some(s) = v["start_us"].as_i64() {
            oldest = Some(oldest.map_or(s, |o| o.min(s)));
        }
    }
    Ok(oldest)
}

/// Replays the store's records from `watermark − horizon` through `eval` (see the module
/// documentation). The last frame stays held in `eval`, as in live operation.
pub fn replay(
    store: &Store,
    eval: &mut dyn Evaluator,
    watermark: Option<i64>,
) -> Result<Replay, QueryError> {
    let mut out = Replay::default();
    let Some(newest) = store.newest_us()? else {
        return Ok(out);
    };
    let mark = watermark
        .unwrap_or(newest.saturating_sub(FALLBACK_TAIL_US))
        .min(newest);
    let horizon = eval.horizon_us();
    let mut from = mark.saturating_sub(horizon);
    // An event still open started maybe long before: replay from its start (less its
    // look-back), so the rules see it start again at the same time, with the same id,
    // instead of starting a second one.
    if let Some(start) = open_since(store, from)? {
        from = from.min(
            start
                .saturating_sub(horizon)
                .max(from.saturating_sub(MAX_OPEN_BACK_US)),
        );
    }
    out.from_us = Some(from);
    out.seen.newest_us = Some(newest);
    let mut chunk: Vec<Record> = Vec::with_capacity(CHUNK);
    let mut derived: Vec<Event> = Vec::new();
    let q = Query {
        from_us: Some(from),
        ..Query::default()
    };
    for r in store.query(&q)? {
        let r = r?;
        if r.ts_us >= mark {
            out.seen.lines.insert(fingerprint(r.line()));
        }
        match r.record() {
            Ok(rec) => chunk.push(rec),
            Err(e) => tracing::warn!("roadctx serve: replay skipped a stored record: {e}"),
        }
        out.records += 1;
        if chunk.len() >= CHUNK {
            derived.extend(eval.eval(&chunk));
            chunk.clear();
        }
    }
    derived.extend(eval.eval(&chunk));
    out.transitions = derived.len() as u64;
    out.missing = derived
        .into_iter()
        .filter(|t| !out.seen.already_stored(store, t))
        .collect();
    Ok(out)
}
