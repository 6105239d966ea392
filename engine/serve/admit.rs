//! The bounds every feed shares, so that no sender, and no number of connections, can grow
//! the daemon's memory without limit: how many distinct sources (units) it takes records
//! from, and how many objects one source's frame (its distinct record lines of one `ts`)
//! holds, counted across every TCP connection and MQTT message together. A line that comes
//! again (a sender resending after a reconnect, the broker redelivering) is no new object.
//!
//! The rule runtime keeps state per source ([`crate::flow::runtime`]); a source silent for
//! [`SOURCE_FORGET`], or for the rules' horizon and a minute if that is longer (the runtime
//! has dropped its state by then), no longer counts, so units that come and go over months
//! do not fill the bound.

use std::collections::{HashMap, HashSet};
use std::hash::{DefaultHasher, Hash, Hasher};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::feed::FeedError;
use crate::store::NewRecord;

/// How long a source may send nothing before it no longer counts against `max_sources`.
pub const SOURCE_FORGET: Duration = Duration::from_secs(600);

/// Recent frames (distinct `ts`) counted per source: records of an older instant that come
/// after four newer ones start a new count.
const FRAMES_KEPT: usize = 4;

/// The shared bounds: distinct sources and objects per frame per source.
#[derive(Debug)]
pub struct Admission {
    max_sources: usize,
    max_objects: usize,
    /// How long a silent source is remembered, ms.
    forget_after_ms: AtomicU64,
    state: Mutex<State>,
}

#[derive(Debug)]
struct State {
    sources: HashMap<Option<String>, Slot>,
    last_sweep: Instant,
}

/// One source: when it last sent, and its recent frames with a hash of each line taken.
#[derive(Debug)]
struct Slot {
    last_seen: Instant,
    frames: Vec<(i64, HashSet<u64>)>,
}

fn millis(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

fn line_hash(line: &str) -> u64 {
    let mut h = DefaultHasher::new();
    line.hash(&mut h);
    h.finish()
}

impl Admission {
    /// Bounds of at most `max_sources` sources and `max_objects` objects per frame.
    pub fn new(max_sources: usize, max_objects: usize) -> Admission {
        Admission {
            max_sources,
            max_objects,
            forget_after_ms: AtomicU64::new(millis(SOURCE_FORGET)),
            state: Mutex::new(State {
                sources: HashMap::new(),
                last_sweep: Instant::now(),
            }),
        }
    }

    /// Remembers silent sources at least as long as rules of this horizon (µs) keep their
    /// state, plus a minute.
    pub fn remember_for(&self, horizon_us: i64) {
        let keep = Duration::from_micros(u64::try_from(horizon_us).unwrap_or(0))
            .saturating_add(Duration::from_secs(60));
        self.forget_after_ms
            .store(millis(keep.max(SOURCE_FORGET)), Ordering::Relaxed);
    }

    /// Admits a record, or says which bound it is over.
    pub fn admit(&self, rec: &NewRecord) -> Result<(), FeedError> {
        self.admit_at(rec, Instant::now())
    }

    fn admit_at(&self, rec: &NewRecord, now: Instant) -> Result<(), FeedError> {
        let source = source_of(&rec.line);
        let Ok(mut st) = self.state.lock() else {
            return Ok(());
        };
        if !st.sources.contains_key(&source) && st.sources.len() >= self.max_sources {
            // full: forget the sources gone silent (at most once a second)
            if now.saturating_duration_since(st.last_sweep) >= Duration::from_secs(1) {
                st.last_sweep = now;
                let forget = Duration::from_millis(self.forget_after_ms.load(Ordering::Relaxed));
                st.sources
                    .retain(|_, s| now.saturating_duration_since(s.last_seen) < forget);
            }
            if st.sources.len() >= self.max_sources {
                return Err(FeedError::TooManySources {
                    unit: source.unwrap_or_else(|| "(none)".into()),
                    limit: self.max_sources,
                });
            }
        }
        let slot = st.sources.entry(source).or_insert_with(|| Slot {
            last_seen: now,
            frames: Vec::new(),
        });
        slot.last_seen = now;
        let ts = rec.key.ts_us;
        let line = line_hash(&rec.line);
        let i = match slot.frames.iter().position(|f| f.0 == ts) {
            Some(i) => i,
            None => {
                if slot.frames.len() >= FRAMES_KEPT {
                    let oldest = slot.frames.iter().enumerate().min_by_key(|(_, f)| f.0);
                    if let Some(i) = oldest.map(|(i, _)| i) {
                        slot.frames.swap_remove(i);
                    }
                }
                slot.frames.push((ts, HashSet::new()));
                slot.frames.len() - 1
            }
        };
        let Some((_, lines)) = slot.frames.get_mut(i) else {
            return Ok(());
        };
        // a line sent again (a resend after a reconnect, a redelivery) is no new object
        if lines.contains(&line) {
            return Ok(());
        }
        if lines.len() >= self.max_objects {
            return Err(FeedError::FrameFull {
                frame: rec.key.ts.to_rfc3339(),
                limit: self.max_objects,
            });
        }
        lines.insert(line);
        Ok(())
    }

    /// Sources counted now.
    pub fn sources(&self) -> usize {
        self.state.lock().map_or(0, |s| s.sources.len())
    }
}

/// The record's `source` (records without one are one source of their own).
pub(super) fn source_of(line: &str) -> Option<String> {
    if !line.contains("\"source\"") {
        return None;
    }
    #[derive(serde::Deserialize)]
    struct Source<'a> {
        #[serde(default, borrow)]
        source: Option<std::borrow::Cow<'a, str>>,
    }
    let v: Source<'_> = serde_json::from_str(line).ok()?;
    v.source.map(|s| s.into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(sec: u32, source: &str, object: &str) -> NewRecord {
        NewRecord::from_line(&format!(
            r#"{{"ts":"2026-01-15T08:00:{sec:02}Z","object":"{object}","class":"car","lat":48.1,"lon":11.5,"source":"{source}"}}"#
        ))
        .unwrap()
    }

    fn rec(sec: u32, source: &str) -> NewRecord {
        obj(sec, source, "v1")
    }

    #[test]
    fn a_frame_is_counted_per_source_and_instant() {
        let a = Admission::new(10, 2);
        assert!(a.admit(&obj(0, "a", "v1")).is_ok());
        assert!(a.admit(&obj(0, "b", "v1")).is_ok());
        assert!(a.admit(&obj(0, "a", "v2")).is_ok());
        let e = a.admit(&obj(0, "a", "v3")).unwrap_err().to_string();
        assert!(e.contains("more than 2 objects"), "{e}");
        // a line taken before, sent again, is no new object
        assert!(a.admit(&obj(0, "a", "v2")).is_ok());
        // another instant, and the first one again after it, keep their own counts
        assert!(a.admit(&obj(1, "a", "v3")).is_ok());
        assert!(a.admit(&obj(0, "a", "v3")).is_err());
        assert!(a.admit(&obj(0, "b", "v3")).is_ok());
    }

    #[test]
    fn new_sources_beyond_the_bound_are_refused_until_one_falls_silent() {
        let a = Admission::new(2, 100);
        let t0 = Instant::now();
        assert!(a.admit_at(&rec(0, "a"), t0).is_ok());
        assert!(a.admit_at(&rec(0, "b"), t0).is_ok());
        let e = a.admit_at(&rec(0, "c"), t0).unwrap_err().to_string();
        assert!(e.contains("`c`") && e.contains("2 sources"), "{e}");
        assert!(
            a.admit_at(&rec(1, "a"), t0).is_ok(),
            "a known source goes on"
        );
        let later = t0 + SOURCE_FORGET + Duration::from_secs(2);
        assert!(a.admit_at(&rec(2, "a"), later).is_ok());
        assert!(a.admit_at(&rec(2, "c"), later).is_ok(), "b was forgotten");
        assert_eq!(a.sources(), 2);
        // rules that look back an hour: a source is remembered for as long
        a.remember_for(3_600_000_000);
        let after_forget = later + SOURCE_FORGET + Duration::from_secs(2);
        assert!(a.admit_at(&rec(3, "a"), after_forget).is_ok());
        assert!(a.admit_at(&rec(3, "d"), after_forget).is_err(), "c is kept");
    }
}
