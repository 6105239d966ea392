//! The evaluation budget: how many steps one rule may take over one frame, so that a rule
//! whose cost grows with the square of the frame (a pair match over every pair with a set
//! inside, nested sets over every object) cannot hold the engine. The engine gives each rule
//! a fresh [`Budget`] per frame; the evaluation stops as soon as it runs out, and the engine
//! then suspends the rule (a [`Suspension`]) and goes on with the frame's other rules.

use std::cell::Cell;

use super::obj::format_ts;

/// Steps a rule may take per frame unless [`EngineOptions::budget_steps`] says otherwise:
/// far above what the standard rules take on a frame of a few hundred objects (their peak,
/// [`Engine::peak_steps`], is in the thousands), and a fraction of a second of one core.
///
/// [`EngineOptions::budget_steps`]: super::EngineOptions::budget_steps
/// [`Engine::peak_steps`]: super::Engine::peak_steps
pub const DEFAULT_BUDGET_STEPS: u64 = 10_000_000;

/// The evaluation steps a rule may still take in one frame, and whether it asked for more.
/// A step is one object a set looks at (each object of its scope, or of the latitude band
/// around a radius's centre), one key a rule tries (an object, a pair, the frame). Without a
/// limit (the default) there are `u64::MAX` steps.
#[derive(Debug)]
pub struct Budget {
    left: Cell<u64>,
    over: Cell<bool>,
}

impl Default for Budget {
    fn default() -> Self {
        Budget {
            left: Cell::new(u64::MAX),
            over: Cell::new(false),
        }
    }
}

impl Budget {
    /// Starts over with `steps` steps (`None`: without a limit).
    pub fn reset(&self, steps: Option<u64>) {
        self.left.set(steps.unwrap_or(u64::MAX));
        self.over.set(false);
    }

    /// Takes `n` steps; false (and from then on [`Budget::over`]) when fewer are left.
    #[inline]
    pub fn take(&self, n: u64) -> bool {
        let left = self.left.get();
        if left >= n {
            self.left.set(left - n);
            true
        } else {
            self.left.set(0);
            self.over.set(true);
            false
        }
    }

    /// Whether a step was refused since the last [`Budget::reset`].
    #[inline]
    pub fn over(&self) -> bool {
        self.over.get()
    }

    /// Steps left.
    pub fn left(&self) -> u64 {
        self.left.get()
    }
}

/// A rule the engine stopped evaluating because one frame took it over its budget. The rule
/// stays off for the life of the engine (until the rules are reloaded); its open events
/// ended with reason `suspended` in that frame.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct Suspension {
    /// The rule.
    pub rule: String,
    /// Its file.
    pub file: String,
    /// Its line in the file (1-based).
    pub line: usize,
    /// The frame it ran out in: its number among the frames this engine evaluated (1-based).
    pub frame: u64,
    /// That frame's time, microseconds.
    pub ts_us: i64,
    /// The budget it ran out of, steps.
    pub budget_steps: u64,
    /// Open events of the rule ended by the suspension.
    pub ended_events: usize,
}

impl std::fmt::Display for Suspension {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "rule `{}` ({}:{}) suspended: it took more than {} evaluation steps at frame {} ({}); \
             it stays off until the rules are reloaded",
            self.rule,
            self.file,
            self.line,
            self.budget_steps,
            self.frame,
            format_ts(self.ts_us)
        )?;
        if self.ended_events > 0 {
            write!(
                f,
                " and its {} open events ended with reason `suspended`",
                self.ended_events
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::{load_rules, Engine, EngineOptions, Event, Frame, FrameReader, Status};
    use std::collections::BTreeMap;

    /// An engine over `rules` with a budget of `steps` (and events, or only matches).
    fn engine(rules: &str, steps: Option<u64>, events: bool) -> Engine {
        let dir = std::env::temp_dir().join(format!(
            "roadctx-budget-{}-{:x}",
            std::process::id(),
            crc32fast::hash(rules.as_bytes())
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("budget.rules");
        std::fs::write(&path, rules).unwrap();
        load_rules(&path, None, &BTreeMap::new())
            .unwrap()
            .engine(EngineOptions {
                budget_steps: steps,
                events,
                ..EngineOptions::default()
            })
    }

    /// Frame `f` with `n` cars 10 m apart (north), the first `fast` of them at 20 m/s and
    /// the others at 1 m/s, as JSON lines.
    fn frame(f: i64, n: usize, fast: usize) -> String {
        let mut text = String::new();
        for i in 0..n {
            let speed = if i < fast { 20 } else { 1 };
            text.push_str(&format!(
                "{{\"ts\":\"2026-01-15T08:00:{:02}.000Z\",\"frame\":{f},\"object\":\"o{i}\",\"class\":\"car\",\"lat\":{:.7},\"lon\":-73.98,\"speed_mps\":{speed}}}\n",
                f,
                40.7 + i as f64 * 10.0 / 111_195.0
            ));
        }
        text
    }

    /// Each frame's events.
    fn run(e: &mut Engine, text: &str) -> Vec<Vec<Event>> {
        let mut rd = FrameReader::new(std::io::Cursor::new(text.as_bytes()));
        let mut f = Frame::default();
        let mut out = Vec::new();
        while rd.next_frame(&mut e.syms, &mut f).unwrap() {
            out.push(e.eval_frame(&mut f));
        }
        assert!(rd.bad.is_empty(), "{:?}", rd.bad);
        out
    }

    /// `crowd`: a set over every object at each object (n² steps); `fast`: cheap; `near`:
    /// every pair, a set at each (n² steps).
    const RULES: &str = r#"
rule crowd {
  match o: object
  when count(x: object where x != o) >= 1
  emit crowd { n: count(x: object) }
}
rule fast {
  match o: object
  when o.speed_mps > 10 m/s
  emit fast { object: o.object }
}
rule near {
  match {a, b}: object
  when exists(x: object within 15 m of a where x != b)
}
"#;

    fn of<'e>(evs: &'e [Event], rule: &str) -> Vec<&'e Event> {
        evs.iter().filter(|e| e.rule == rule).collect()
    }

    #[test]
    fn a_rule_over_its_budget_is_suspended_its_events_end_and_the_others_go_on() {
        // Two frames of 3 cars (every rule well under 2,000 steps, each opens 3 events),
        // then two of 60 (crowd and near need thousands of steps, fast 60).
        let text = frame(0, 3, 0) + &frame(1, 3, 0) + &frame(2, 60, 5) + &frame(3, 60, 5);
        let mut e = engine(RULES, Some(2_000), true);
        let frames = run(&mut e, &text);
        let started: Vec<&str> = of(&frames[0], "crowd")
            .iter()
            .map(|e| e.id.as_str())
            .collect();
        assert_eq!(started.len(), 3);
        assert_eq!(of(&frames[0], "near").len(), 3);
        assert!(frames[..2]
            .iter()
            .flatten()
            .all(|e| e.reason != Some("suspended")));
        // frame 3 (the first big one): crowd and near end their events, fast starts five
        let big = &frames[2];
        for rule in ["crowd", "near"] {
            let ends = of(big, rule);
            assert_eq!(ends.len(), 3, "{rule}: {ends:?}");
            assert!(ends
                .iter()
                .all(|e| e.status == Status::End && e.reason == Some("suspended")));
        }
        let ended: Vec<&str> = of(big, "crowd").iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ended, started);
        let fast = of(big, "fast");
        assert_eq!(fast.len(), 5);
        assert!(fast.iter().all(|e| e.status == Status::Start));
        // the suspensions, in plan order, at frame 3; then nothing more from either rule
        let s: Vec<(&str, u64, u64, usize)> = e
            .suspended_rules()
            .iter()
            .map(|s| (s.rule.as_str(), s.frame, s.budget_steps, s.ended_events))
            .collect();
        assert_eq!(s, [("crowd", 3, 2_000, 3), ("near", 3, 2_000, 3)]);
        assert!(
            frames[3].iter().all(|e| e.rule == "fast"),
            "{:?}",
            frames[3]
        );
        assert_eq!(e.suspended_rules().len(), 2);
        assert_eq!(e.peak_steps()[0], 2_000);
        assert!(e.peak_steps()[1] >= 60 && e.peak_steps()[1] < 2_000);
        assert!(e
            .open_events()
            .iter()
            .all(|id| !started.contains(&id.as_str())));
        let text_of = e.suspended_rules()[0].to_string();
        assert!(
            text_of.contains("rule `crowd`") && text_of.contains("2000 evaluation steps"),
            "{text_of}"
        );
        // Without a limit the same frames suspend nothing and take far more steps.
        let mut free = engine(RULES, None, true);
        let frames = run(&mut free, &text);
        assert!(free.suspended_rules().is_empty());
        assert!(frames
            .iter()
            .flatten()
            .all(|e| e.reason != Some("suspended")));
        assert!(free.peak_steps()[0] > 3_000, "{:?}", free.peak_steps());
    }

    #[test]
    fn without_events_a_suspended_frame_counts_no_matches() {
        let text = frame(0, 3, 0) + &frame(1, 60, 5) + &frame(2, 3, 0);
        let mut e = engine(RULES, Some(2_000), false);
        run(&mut e, &text);
        // crowd and near: their 3 matches of frame 1, none from frame 2 (where they ran out)
        // or after; fast: 5 in frame 2
        assert_eq!(e.matches, [3, 5, 3]);
        let names: Vec<&str> = e
            .suspended_rules()
            .iter()
            .map(|s| s.rule.as_str())
            .collect();
        assert_eq!(names, ["crowd", "near"]);
    }

    #[test]
    fn an_event_is_built_whole_or_not_at_all() {
        // The condition is cheap (50 steps); each event's field counts all 50 objects, so the
        // budget runs out while the fields of the tenth event are built: nine events start,
        // each with the whole count, and end at once with the suspension.
        let rules = r#"
rule wide {
  match o: object
  when o.speed_mps > 10 m/s
  emit wide { n: count(x: object) }
}
"#;
        let mut e = engine(rules, Some(500), true);
        let frames = run(&mut e, &frame(0, 50, 50));
        let evs = &frames[0];
        let starts: Vec<&Event> = evs.iter().filter(|e| e.status == Status::Start).collect();
        let ends: Vec<&Event> = evs.iter().filter(|e| e.status == Status::End).collect();
        assert_eq!(starts.len(), 9, "{evs:?}");
        assert!(starts
            .iter()
            .all(|e| e.fields.get("n") == Some(&crate::runtime::event::FieldValue::Num(50.0))));
        let mut a: Vec<&str> = starts.iter().map(|e| e.id.as_str()).collect();
        let mut b: Vec<&str> = ends.iter().map(|e| e.id.as_str()).collect();
        a.sort();
        b.sort();
        assert_eq!(a, b);
        assert!(ends.iter().all(|e| e.reason == Some("suspended")));
        assert_eq!(e.suspended_rules().len(), 1);
        assert!(e.open_events().is_empty());
    }

    #[test]
    fn a_budget_refuses_what_it_does_not_have_and_remembers_it() {
        let b = Budget::default();
        assert!(b.take(u64::MAX) && !b.over());
        b.reset(Some(3));
        assert!(b.take(2) && !b.over());
        assert_eq!(b.left(), 1);
        assert!(!b.take(2) && b.over());
        // nothing left after a refusal, and it stays over until reset
        assert!(!b.take(1) && b.over() && b.left() == 0);
        b.reset(Some(1));
        assert!(!b.over() && b.take(1) && !b.take(1));
        b.reset(None);
        assert!(b.take(1 << 62) && b.take(1 << 62) && !b.over());
    }
}
