//! Rules over records held whole (files, a buffer), without a store: the evaluation of
//! `roadctx replay --no-store`, shared with the Python bindings so that a backtest over a
//! fleet's export gives the events the CLI gives, byte for byte.
//!
//! A backtest reads its input twice when the rules need lanes and neither a site nor the
//! records name them: once for the lane map the input implies ([`learn_lanes`], the map
//! `roadctx site learn` writes), then frame by frame through one [`Engine`].

use std::io::BufRead;

use crate::runtime::obj::Interner;
use crate::runtime::{BadLine, EngineOptions, Event, Frame, FrameReader, Loaded, Obj, Site};

/// What an input says about lanes.
#[derive(Debug)]
pub enum Learned {
    /// Some record names its lane: the records' own lanes are followed.
    RecordLanes,
    /// A lane map learned from the moving positions, and how many there were.
    Map(Box<Site>, usize),
    /// No lane could be learned from this many moving positions.
    Nothing(usize),
}

impl Learned {
    /// The line `roadctx replay` prints about a learned map (after `replay: `), if any.
    pub fn note(&self) -> Option<String> {
        match self {
            Learned::RecordLanes => None,
            Learned::Map(site, moving) => Some(format!(
                "no site and no lane fields: {} lanes learned from the input's {moving} moving positions (`roadctx site learn` writes the map; `--site` gives one)",
                site.lanes.len()
            )),
            Learned::Nothing(n) => Some(format!(
                "no site, no lane fields, and no lanes found in the input's {n} moving positions: the lane built-ins learn online"
            )),
        }
    }
}

/// The positions a lane map is learned from, gathered record by record, until a record names
/// its own lane (the records' lanes are then followed and no map is needed).
#[derive(Debug, Default)]
pub struct LanePoints {
    points: Vec<(f64, f64, f64, f64, u32)>,
    record_lanes: bool,
}

impl LanePoints {
    /// Takes one record's position; false once a record has named its lane (the rest need
    /// not be read).
    pub fn add(&mut self, o: &Obj) -> bool {
        if self.record_lanes || !o.lane.is_none() {
            self.record_lanes = true;
            self.points = Vec::new();
            return false;
        }
        self.points
            .push((o.lat, o.lon, o.speed_mps, o.heading_deg, o.object.0));
        true
    }

    /// What the positions say: [`Learned::RecordLanes`], or the map learned from them.
    pub fn learned(self) -> Learned {
        if self.record_lanes {
            Learned::RecordLanes
        } else {
            learned_from(self.points)
        }
    }
}

/// Reads the inputs once for the lane map they imply (`roadctx site learn`'s map).
pub fn learn_lanes<R: BufRead>(inputs: impl IntoIterator<Item = R>) -> std::io::Result<Learned> {
    let mut syms = Interner::default();
    let mut points = LanePoints::default();
    'inputs: for input in inputs {
        let mut reader = FrameReader::new(input);
        let mut frame = Frame::default();
        while reader.next_frame(&mut syms, &mut frame)? {
            for o in &frame.objs {
                if !points.add(o) {
                    break 'inputs;
                }
            }
        }
    }
    Ok(points.learned())
}

/// The lane map of the positions `(lat, lon, speed, heading, object)`.
pub fn learned_from(points: Vec<(f64, f64, f64, f64, u32)>) -> Learned {
    let moving = points
        .iter()
        .filter(|p| p.2 > 1.0 && p.3.is_finite())
        .count();
    match crate::runtime::lane_learn::learn_site(points) {
        Some(site) => Learned::Map(Box::new(site), moving),
        None => Learned::Nothing(moving),
    }
}

/// How a backtest runs.
#[derive(Debug, Clone, Copy, Default)]
pub struct BacktestOptions {
    /// The engine's options (the evaluation budget among them).
    pub engine: EngineOptions,
    /// Learn the lane map online while evaluating, as the daemon does, instead of from the
    /// whole input first (`roadctx replay --online-lanes`).
    pub online_lanes: bool,
}

/// What a backtest gave.
#[derive(Debug, Default)]
pub struct Backtest {
    /// Every event message, in order.
    pub events: Vec<Event>,
    /// Records read.
    pub records: u64,
    /// Frames evaluated.
    pub frames: u64,
    /// Lines that were not records (line number and why), skipped: the first
    /// [`crate::runtime::MAX_BAD_KEPT`]; `rejected` counts them all.
    pub bad: Vec<BadLine>,
    /// Lines that were not records.
    pub rejected: u64,
    /// Rules suspended for exceeding the evaluation budget, one line each.
    pub suspended: Vec<String>,
    /// Events still open at the end of the input.
    pub open: usize,
    /// What was learned about lanes before evaluating ([`Learned::note`]), if anything.
    pub lanes: Option<String>,
}

/// Evaluates `loaded` over the record lines of `text` (JSONL, sorted by time), as
/// `roadctx replay --no-store` evaluates one input file.
pub fn backtest(loaded: Loaded, text: &str, opts: BacktestOptions) -> std::io::Result<Backtest> {
    let mut events = Vec::new();
    let mut out = backtest_each(loaded, text.as_bytes(), opts, |e| events.push(e))?;
    out.events = events;
    Ok(out)
}

/// [`backtest`] handing each event to `on_event` as it is made, in order, rather than
/// keeping them (`events` of the result is empty): a caller that writes or encodes the
/// events holds one at a time, as the CLI does.
pub fn backtest_each(
    mut loaded: Loaded,
    text: &[u8],
    opts: BacktestOptions,
    mut on_event: impl FnMut(Event),
) -> std::io::Result<Backtest> {
    let mut out = Backtest::default();
    if loaded.site.is_none() && loaded.plan.needs_lanes && !opts.online_lanes {
        let learned = learn_lanes([text])?;
        out.lanes = learned.note();
        if let Learned::Map(site, _) = learned {
            loaded.site = Some(*site);
        }
    }
    let proj = loaded.plan.projection(true);
    let mut engine = loaded.engine(opts.engine);
    let mut reader = FrameReader::new(text).projection(proj);
    let mut frame = Frame::default();
    while reader.next_frame(&mut engine.syms, &mut frame)? {
        out.records += frame.objs.len() as u64;
        for e in engine.eval_frame(&mut frame) {
            on_event(e);
        }
        out.frames += 1;
    }
    out.bad = reader.bad;
    out.rejected = reader.rejected;
    out.open = engine.open_events().len();
    out.suspended = engine
        .suspended_rules()
        .iter()
        .map(|s| s.to_string())
        .collect();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::Status;

    /// Each test names its own directory: tests run on parallel threads of
    /// one process, and a shared file would be rewritten under another's load.
    fn fast_rules(test: &str) -> Loaded {
        let d =
            std::env::temp_dir().join(format!("roadctx-backtest-{test}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let f = d.join("fast.rules");
        std::fs::write(
            &f,
            "rule fast {\n  match o: object\n  when o.speed_mps > 5 m/s\n  emit fast { object: o.object }\n}\n",
        )
        .unwrap();
        let l = crate::runtime::load_rules(&f, None, &Default::default()).unwrap();
        std::fs::remove_dir_all(&d).ok();
        l
    }

    fn line(t: &str, speed: f64) -> String {
        format!(
            r#"{{"ts":"2026-01-15T08:00:0{t}Z","object":"a","class":"car","lat":40.7,"lon":-73.9,"speed_mps":{speed}}}"#
        )
    }

    #[test]
    fn events_start_and_end_with_the_frames_and_bad_lines_are_counted() {
        let text = [
            line("0", 9.0),
            "not a record".into(),
            line("1", 9.0),
            line("2", 1.0),
        ]
        .join("\n");
        let out = backtest(fast_rules("bad-lines"), &text, BacktestOptions::default()).unwrap();
        let status: Vec<_> = out.events.iter().map(|e| e.status).collect();
        assert_eq!(status, [Status::Start, Status::End]);
        assert_eq!((out.records, out.frames, out.open), (3, 3, 0));
        assert_eq!(out.bad.len(), 1);
        assert_eq!(out.bad[0].line, 2);
        assert!(out.suspended.is_empty() && out.lanes.is_none());
    }

    #[test]
    fn the_same_text_gives_the_same_event_lines() {
        let text = [line("0", 9.0), line("1", 9.0)].join("\n");
        let a = backtest(fast_rules("same"), &text, BacktestOptions::default()).unwrap();
        let b = backtest(fast_rules("same"), &text, BacktestOptions::default()).unwrap();
        let json = |o: &Backtest| o.events.iter().map(|e| e.to_json()).collect::<Vec<_>>();
        assert_eq!(json(&a), json(&b));
        assert_eq!(a.open, 1);
    }
}
