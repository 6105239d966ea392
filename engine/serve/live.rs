//! What the unit sees now: the records of the newest frame of every source, kept by the
//! worker as it stores them and read by `/api/v1/objects` and the dashboard.
//!
//! The worker keeps the lines as received (a frame's worth per source, sources bounded by
//! `max_sources`, frames by `max_objects_per_frame`); they are read into records only when
//! asked for, so a unit nobody watches pays a line copy per record and nothing more.

use std::collections::BTreeMap;
use std::sync::Mutex;

use crate::record::Record;
use crate::store::NewRecord;

/// The newest frame of each source.
#[derive(Debug, Default)]
pub struct Live {
    frames: Mutex<BTreeMap<Option<String>, Frame>>,
    /// Sources kept at most: one more pushes out the one whose frame is oldest (0: no bound).
    max_sources: usize,
}

/// One source's newest instant and its record lines.
#[derive(Debug, Default)]
struct Frame {
    ts_us: i64,
    lines: Vec<String>,
}

impl Live {
    /// Keeps the frames of at most `max_sources` sources (the daemon's `max_sources`; the
    /// units it takes records from now are never more).
    pub fn new(max_sources: usize) -> Live {
        Live {
            frames: Mutex::default(),
            max_sources,
        }
    }

    /// Notes stored records: a record newer than its source's frame starts a new one, one of
    /// the same instant joins it (once), an older one is ignored.
    /// Returns the batch's records per source (the unnamed source as `None`).
    pub fn note(&self, records: &[NewRecord]) -> std::collections::BTreeMap<Option<String>, u64> {
        let mut counts = std::collections::BTreeMap::new();
        let Ok(mut frames) = self.frames.lock() else {
            return counts;
        };
        for r in records {
            let source = super::admit::source_of(&r.line);
            *counts.entry(source.clone()).or_insert(0) += 1;
            if self.max_sources > 0
                && frames.len() >= self.max_sources
                && !frames.contains_key(&source)
            {
                // units come and go: the one silent longest makes room
                let oldest = frames
                    .iter()
                    .min_by_key(|(_, f)| f.ts_us)
                    .map(|(s, _)| s.clone());
                if let Some(s) = oldest {
                    frames.remove(&s);
                }
            }
            let f = frames.entry(source).or_insert_with(|| Frame {
                ts_us: i64::MIN,
                lines: Vec::new(),
            });
            if r.key.ts_us > f.ts_us {
                f.ts_us = r.key.ts_us;
                f.lines.clear();
            }
            if r.key.ts_us == f.ts_us && !f.lines.contains(&r.line) {
                f.lines.push(r.line.clone());
            }
        }
        counts
    }

    /// Every source's newest frame as JSON: `{"sources":[{"source","ts","objects":[…]}]}`,
    /// sources in name order (the unnamed one first), objects by id.
    pub fn to_json(&self) -> serde_json::Value {
        let frames: Vec<(Option<String>, i64, Vec<String>)> = match self.frames.lock() {
            Ok(g) => g
                .iter()
                .map(|(s, f)| (s.clone(), f.ts_us, f.lines.clone()))
                .collect(),
            Err(_) => Vec::new(),
        };
        let sources: Vec<serde_json::Value> = frames
            .into_iter()
            .map(|(source, ts_us, lines)| {
                let mut objects: Vec<Record> = lines
                    .iter()
                    .filter_map(|l| Record::from_line(l).ok())
                    .collect();
                objects.sort_by(|a, b| a.object.cmp(&b.object));
                let objects: Vec<serde_json::Value> = objects
                    .iter()
                    .map(|r| {
                        serde_json::json!({
                            "id": r.object,
                            "class": r.class,
                            "lat": r.lat,
                            "lon": r.lon,
                            "lane": r.lane,
                            "speed_mps": r.speed_mps,
                            "heading_deg": r.heading_deg,
                        })
                    })
                    .collect();
                serde_json::json!({
                    "source": source,
                    "ts": crate::runtime::obj::format_ts(ts_us),
                    "objects": objects,
                })
            })
            .collect();
        serde_json::json!({ "sources": sources })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(sec: u32, object: &str, source: &str) -> NewRecord {
        NewRecord::from_line(&format!(
            r#"{{"ts":"2026-01-15T08:00:{sec:02}Z","object":"{object}","class":"car","lat":48.1,"lon":11.5,"lane":"L1","speed_mps":3.5,"source":"{source}"}}"#
        ))
        .unwrap()
    }

    #[test]
    fn keeps_the_newest_frame_of_each_source() {
        let live = Live::default();
        live.note(&[rec(1, "a", "u1"), rec(1, "b", "u1"), rec(2, "c", "u2")]);
        live.note(&[rec(2, "d", "u1"), rec(1, "e", "u1"), rec(2, "c", "u2")]);
        let v = live.to_json();
        let s = v["sources"].as_array().unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s[0]["source"], "u1");
        let ids: Vec<&str> = s[0]["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| o["id"].as_str().unwrap())
            .collect();
        assert_eq!(ids, ["d"]);
        assert_eq!(s[1]["objects"].as_array().unwrap().len(), 1);
        assert_eq!(s[1]["objects"][0]["lane"], "L1");
        assert_eq!(s[1]["objects"][0]["speed_mps"], 3.5);
    }

    #[test]
    fn a_new_source_beyond_the_bound_pushes_out_the_oldest() {
        let live = Live::new(2);
        live.note(&[rec(1, "a", "u1"), rec(3, "b", "u2")]);
        live.note(&[rec(2, "c", "u3")]);
        let v = live.to_json();
        let names: Vec<&str> = v["sources"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["source"].as_str().unwrap())
            .collect();
        assert_eq!(names, ["u2", "u3"]);
    }
}
