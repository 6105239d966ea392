//! The rule runtime behind the daemon's [`Evaluator`] hook: a checked rule folder is loaded
//! with [`crate::runtime::load_rules`] into an [`Engine`], records are grouped into frames
//! (consecutive records sharing a `frame` number, or a `ts` without one, as `roadctx replay`
//! does) and each frame is evaluated once.
//!
//! A batch can end in the middle of a frame, so the last frame of every batch is held back
//! and evaluated with the next batch (or when a newer frame arrives): one frame's worth of
//! latency, never a frame split in two.

use std::collections::BTreeMap;

use super::rules::{CheckedSet, Evaluator, EvaluatorFactory, Phase, Transition};
use crate::record::Record;
use crate::runtime::{compile_checked, obj, Engine, EngineOptions, Frame, FrameContext, Status};

/// Builds runtime engines for the daemon.
#[derive(Debug, Default, Clone)]
pub struct RuntimeFactory {
    /// Site file (lanes, zones) given to the rules, unless a rule file names its own.
    pub site: Option<std::path::PathBuf>,
}

impl EvaluatorFactory for RuntimeFactory {
    fn build(&self, set: &CheckedSet) -> Result<Box<dyn Evaluator>, String> {
        // the files of the set as checked (a caller may have left some out, as `run`
        // leaves out `bench/`), not the folder read again
        let checked = set.files.iter().map(|(_, c)| c.clone()).collect();
        let loaded = compile_checked(checked, self.site.as_deref(), &BTreeMap::new())
            .map_err(|e| e.to_string())?;
        let rules = loaded.plan.rules.len();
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
            engine: loaded.engine(EngineOptions::default()),
            rules,
            held: Vec::new(),
            held_key: None,
            held_from_us: None,
        }))
    }
}

/// An [`Engine`] fed record by record.
pub struct RuntimeEvaluator {
    engine: Engine,
    rules: usize,
    held: Vec<String>,
    held_key: Option<i64>,
    held_from_us: Option<i64>,
    horizon_us: i64,
}

fn frame_key(r: &Record) -> i64 {
    r.frame.unwrap_or_else(|| r.ts_utc().timestamp_micros())
}

impl RuntimeEvaluator {
    fn run_held(&mut self, out: &mut Vec<Transition>) {
        self.held_from_us = None;
        if self.held.is_empty() {
            return;
        }
        let mut frame = Frame::default();
        let mut ctx = FrameContext::default();
        for line in self.held.drain(..) {
            match obj::parse_obj(&line, &mut self.engine.syms, &mut ctx) {
                Ok(o) => frame.objs.push(o),
                Err(e) => eprintln!("roadctx serve: runtime skipped a record: {e}"),
            }
        }
        frame.ctx = ctx;
        for ev in self.engine.eval_frame(&mut frame) {
            let mut body = match serde_json::from_str::<serde_json::Value>(&ev.to_json()) {
                Ok(serde_json::Value::Object(m)) => m,
                _ => serde_json::Map::new(),
            };
            for k in ["id", "rule", "status", "ts"] {
                body.remove(k);
            }
            out.push(Transition {
                id: ev.id.clone(),
                rule: ev.rule.clone(),
                phase: match ev.status {
                    Status::Start => Phase::Start,
                    Status::Update => Phase::Update,
                    Status::End => Phase::End,
                },
                ts_us: ev.ts_us,
                body,
            });
        }
    }
}

impl Evaluator for RuntimeEvaluator {
    fn eval(&mut self, records: &[Record]) -> Vec<Transition> {
        let mut out = Vec::new();
        for r in records {
            let key = frame_key(r);
            if self.held_key.is_some_and(|k| k != key) {
                self.run_held(&mut out);
            }
            self.held_key = Some(key);
            let ts = r.ts_utc().timestamp_micros();
            self.held_from_us = Some(self.held_from_us.map_or(ts, |h| h.min(ts)));
            match serde_json::to_string(r) {
                Ok(line) => self.held.push(line),
                Err(e) => eprintln!("roadctx serve: runtime skipped a record: {e}"),
            }
        }
        out
    }

    fn rule_count(&self) -> usize {
        self.rules
    }

    fn finish(&mut self) -> Vec<Transition> {
        let mut out = Vec::new();
        self.run_held(&mut out);
        self.held_key = None;
        out
    }

    fn horizon_us(&self) -> i64 {
        self.horizon_us
    }

    fn held_from_us(&self) -> Option<i64> {
        self.held_from_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let phases: Vec<(Phase, i64)> = all.iter().map(|t| (t.phase, t.ts_us)).collect();
        let t0 = 1_768_464_000_000_000i64; // 2026-01-15T08:00:00Z
        assert_eq!(
            phases.first(),
            Some(&(Phase::Start, t0 + 1_000_000)),
            "{all:?}"
        );
        assert_eq!(phases.last().map(|p| p.0), Some(Phase::End), "{all:?}");
        assert!(all.iter().all(|t| t.rule == "slow" && t.id == all[0].id));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
