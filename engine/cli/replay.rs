//! `roadctx replay`: evaluate rules over records frame by frame in event time, storing the
//! records and the events (start / update / end) in the store (`--db DIR`), optionally also
//! as JSONL. `--no-store` evaluates the input files and writes nothing but `--events`.
//! Without input files, evaluates the store's own history (`--from` / `--to`), so new rules
//! can be tried on old data.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use roadctx::flow::backtest::{self, LanePoints, Learned};
use roadctx::ingest::open_source;
use roadctx::record::parse_time;
use roadctx::runtime::obj::{parse_obj, Projection};
use roadctx::runtime::{
    load_rules, Engine, EngineOptions, Event, Frame, FrameContext, FrameReader, LoadError, Site,
    Status, DEFAULT_BUDGET_STEPS,
};
use roadctx::store::{NewRecord, Query, Store, StoreConfig};
use roadctx::writer::{FrameWriter, WriterConfig};

/// Evaluate rules over records (files, or the store's history) and record the events.
#[derive(clap::Args)]
pub struct Args {
    /// Rule file or directory of `.rules` files.
    #[arg(long)]
    rules: PathBuf,
    /// Store directory: the records and the events are written there (created if missing).
    #[arg(long, value_name = "DIR", conflicts_with = "no_store")]
    db: Option<String>,
    /// Evaluate the input files without a store: nothing is written but `--events`.
    #[arg(long)]
    no_store: bool,
    /// Site file (GeoJSON lanes and zones); default: the rule files' `site`.
    #[arg(long)]
    site: Option<PathBuf>,
    /// Also write every event message as one JSON line to this file (`-`: stdout).
    #[arg(long, value_name = "FILE")]
    events: Option<PathBuf>,
    /// Without input: first time of the history to evaluate (RFC 3339).
    #[arg(long)]
    from: Option<String>,
    /// Without input: end of the history (exclusive, RFC 3339).
    #[arg(long)]
    to: Option<String>,
    /// Parameter override `name=value`, checked like a test's `params` (`hold=3 s`,
    /// `limit=50 km/h`; a bare number is in SI units); repeatable.
    #[arg(long = "param", value_name = "NAME=VALUE")]
    params: Vec<String>,
    /// Without a site and without lane fields in the records, the lane built-ins follow a
    /// lane map learned from the input itself, files or stored history (read once before the
    /// replay); with
    /// this flag, the map is learned online while the records are evaluated, as the daemon
    /// does.
    #[arg(long)]
    online_lanes: bool,
    /// Evaluation steps a rule may take per frame before it is suspended (0: no limit).
    #[arg(long, value_name = "STEPS", default_value_t = DEFAULT_BUDGET_STEPS)]
    eval_budget: u64,
    /// Record files (JSONL, `.gz`, `-` for stdin), sorted by time.
    inputs: Vec<String>,
}

/// Where the events go: counted always, written as JSON lines to `--events`, and with a
/// store handed to its writer threads (the latest message of each event: the store holds
/// its current state).
struct Sink {
    out: Option<Box<dyn std::io::Write>>,
    store: Option<Writers>,
    pending: Vec<(String, i64, Vec<u8>)>,
    counts: [u64; 3],
}

/// The store's writer threads: one for the records, one for the events, so that the events'
/// index updates overlap the records' writes (and both overlap the rules).
struct Writers {
    records: FrameWriter,
    events: FrameWriter,
}

impl Writers {
    fn new(store: &Store) -> Writers {
        Writers {
            records: FrameWriter::new(store.clone(), WriterConfig::default()),
            events: FrameWriter::new(store.clone(), WriterConfig::default()),
        }
    }
}

impl Sink {
    fn push(&mut self, events: Vec<Event>) -> anyhow::Result<()> {
        for e in events {
            self.counts[match e.status {
                Status::Start => 0,
                Status::Update => 1,
                Status::End => 2,
            }] += 1;
            if self.out.is_none() && self.store.is_none() {
                continue;
            }
            let line = e.to_json();
            if let Some(o) = &mut self.out {
                writeln!(o, "{line}")?;
            }
            if self.store.is_some() {
                // at its latest message's time, as every verb stores an event
                self.pending.push((e.id, e.ts_us, line.into_bytes()));
            }
        }
        Ok(())
    }

    /// Hands `records` and the pending events to the store's writers (they write them while
    /// the next frames are evaluated).
    fn flush(&mut self, records: &mut Vec<NewRecord>) -> anyhow::Result<()> {
        if let Some(w) = &mut self.store {
            if !records.is_empty() {
                w.records.submit(std::mem::take(records), Vec::new())?;
            }
            if !self.pending.is_empty() {
                let mut last: BTreeMap<String, (i64, Vec<u8>)> = BTreeMap::new();
                for (id, ts, body) in self.pending.drain(..) {
                    last.insert(id, (ts, body));
                }
                let events: Vec<_> = last.into_iter().map(|(id, (t, b))| (id, t, b)).collect();
                w.events.submit(Vec::new(), events)?;
            }
        }
        records.clear();
        Ok(())
    }

    /// Everything written and durable.
    fn finish(mut self) -> anyhow::Result<[u64; 3]> {
        self.flush(&mut Vec::new())?;
        if let Some(w) = self.store.take() {
            w.records.finish()?;
            w.events.finish()?;
        }
        if let Some(o) = &mut self.out {
            o.flush()?;
        }
        Ok(self.counts)
    }
}

/// Parses `name=value` overrides.
pub fn parse_params(
    list: &[String],
) -> anyhow::Result<BTreeMap<String, roadctx_grammar::check::Value>> {
    use roadctx_grammar::check::Value;
    let mut out = BTreeMap::new();
    for p in list {
        let Some((k, v)) = p.split_once('=') else {
            anyhow::bail!("parameter override `{p}` is not `name=value`");
        };
        let v = v.trim();
        let val = if let Ok(x) = v.parse::<f64>() {
            Value::Number(x)
        } else if v == "true" || v == "false" {
            Value::Bool(v == "true")
        } else {
            Value::String(v.to_string())
        };
        out.insert(k.trim().to_string(), val);
    }
    Ok(out)
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if a.db.is_none() && !a.no_store {
        eprintln!(
            "error: give `--db DIR` to store the records and the events, or `--no-store` to evaluate without a store"
        );
        return Ok(2);
    }
    if a.no_store && a.inputs.is_empty() {
        eprintln!("error: `--no-store` needs record files (without them replay evaluates the history of a `--db` store)");
        return Ok(2);
    }
    let overrides = parse_params(&a.params)?;
    let mut loaded = match load_rules(&a.rules, a.site.as_deref(), &overrides) {
        Ok(l) => l,
        Err(LoadError::Check { rendered, .. }) => {
            eprint!("{rendered}");
            eprintln!("error: the rules have errors; nothing was evaluated");
            return Ok(1);
        }
        Err(e) => {
            eprintln!("error: {e}");
            eprintln!("error: nothing was evaluated");
            return Ok(1);
        }
    };
    let store = match &a.db {
        Some(db) => Some(Store::open(db, &StoreConfig::default())?),
        None => None,
    };
    let files = !a.inputs.is_empty() && a.inputs.iter().all(|i| i != "-");
    let history = a.inputs.is_empty() && store.is_some();
    if loaded.site.is_none() && loaded.plan.needs_lanes && (files || history) && !a.online_lanes {
        let learned = match &store {
            Some(store) if history => learn_lanes_stored(store, &history_query(&a)?)?,
            _ => learn_lanes(&a.inputs)?,
        };
        if let Some(note) = learned.note() {
            eprintln!("replay: {note}");
        }
        if let Learned::Map(site, _) = learned {
            loaded.site = Some(*site);
        }
    }
    let proj = loaded.plan.projection(true);
    // a site given by the user, to say so when the records lie nowhere near it
    let given_site = loaded
        .site
        .as_ref()
        .filter(|s| !s.is_learned() && !s.lanes.is_empty())
        .cloned();
    let mut engine = loaded.engine(EngineOptions {
        budget_steps: (a.eval_budget > 0).then_some(a.eval_budget),
        ..EngineOptions::default()
    });
    let out = a.events.as_deref().map(super::event_output).transpose()?;
    let mut sink = Sink {
        out,
        store: store.as_ref().map(Writers::new),
        pending: Vec::new(),
        counts: [0; 3],
    };
    let n = match &store {
        Some(store) if a.inputs.is_empty() => replay_history(&a, store, &mut engine, &mut sink)?,
        _ => replay_files(&a.inputs, proj, &mut engine, &mut sink, given_site.as_ref())?,
    };
    let counts = sink.finish()?;
    let open = engine.open_events().len();
    eprintln!(
        "replayed {} records in {} frames ({} rejected); events: {} started, {} updated, {} ended, {open} still open",
        n.records, n.frames, n.rejected, counts[0], counts[1], counts[2]
    );
    if store.is_none() && a.events.is_none() && counts.iter().any(|&c| c > 0) {
        eprintln!(
            "replay: the events were counted, not kept: `--events FILE` (`-`: stdout) writes them"
        );
    }
    let suspended = engine.suspended_rules();
    for s in suspended {
        eprintln!("error: {s}");
    }
    if !suspended.is_empty() {
        let n = match suspended.len() {
            1 => "1 rule".to_string(),
            n => format!("{n} rules"),
        };
        eprintln!("error: {n} suspended; the events of the other rules are recorded");
        return Ok(1);
    }
    // The store's history read past damaged blocks: say which, as `query` does.
    match (&store, &a.db) {
        (Some(store), Some(db)) if a.inputs.is_empty() => Ok(super::query::warn_damaged(
            "replay",
            db,
            &store.damaged_blocks(),
        )),
        _ => Ok(0),
    }
}

/// Reads the input files once for the lane map they imply (`roadctx site learn`'s map).
fn learn_lanes(inputs: &[String]) -> anyhow::Result<Learned> {
    let readers = inputs
        .iter()
        .map(|i| open_source(i))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(backtest::learn_lanes(readers)?)
}

/// [`learn_lanes`] over the store's history that the replay evaluates.
fn learn_lanes_stored(store: &Store, q: &Query) -> anyhow::Result<Learned> {
    let mut syms = roadctx::runtime::obj::Interner::default();
    let mut points = LanePoints::default();
    for rec in store.query(q)? {
        let rec = rec?;
        let mut ctx = FrameContext::default();
        if let Ok(o) = parse_obj(rec.line(), &mut syms, &mut ctx) {
            if !points.add(&o) {
                break;
            }
        }
    }
    Ok(points.learned())
}

/// The store's history `--from` / `--to` asks for.
fn history_query(a: &Args) -> anyhow::Result<Query> {
    Ok(Query {
        from_us: a
            .from
            .as_deref()
            .map(parse_time)
            .transpose()?
            .map(|t| t.timestamp_micros()),
        to_us: a
            .to
            .as_deref()
            .map(parse_time)
            .transpose()?
            .map(|t| t.timestamp_micros()),
        ..Query::default()
    })
}

/// What a replay read.
#[derive(Default)]
struct Counts {
    records: u64,
    rejected: u64,
    frames: u64,
}

/// Records per hand-off to the store's writers (with the events of their frames).
const BATCH: usize = 1000;

/// The input files, frame by frame; with a store, their records are stored too.
fn replay_files(
    inputs: &[String],
    proj: Projection,
    engine: &mut Engine,
    sink: &mut Sink,
    site: Option<&Site>,
) -> anyhow::Result<Counts> {
    let mut n = Counts::default();
    let mut frame = Frame::default();
    let mut near = FarFromSite::default();
    let mut batch: Vec<NewRecord> = Vec::new();
    let mut rejections = super::Rejections::default();
    for input in inputs {
        let reader = FrameReader::new(open_source(input)?).projection(proj);
        let mut reader = match sink.store.is_some() {
            true => reader.keep_records(),
            false => reader,
        };
        let mut reported = 0;
        while reader.next_frame(&mut engine.syms, &mut frame)? {
            rejections.print(input, &reader.bad[reported..]);
            reported = reader.bad.len();
            batch.append(&mut reader.records_of_frame);
            if let Some(site) = site {
                near.look(site, &frame);
            }
            n.records += frame.objs.len() as u64;
            sink.push(engine.eval_frame(&mut frame))?;
            n.frames += 1;
            if batch.len() >= BATCH {
                sink.flush(&mut batch)?;
            }
        }
        rejections.print(input, &reader.bad[reported..]);
        rejections.count(reader.rejected - reader.bad.len() as u64);
        n.rejected += reader.rejected;
    }
    rejections.finish();
    sink.flush(&mut batch)?;
    if let Some(m) = near.far() {
        eprintln!(
            "replay: warning: no record of the first {} lies within {:.0} m of the site's lanes (the nearest is {:.0} km off): are its coordinates [lon, lat], GeoJSON's order, and WGS84?",
            near.seen,
            FAR_FROM_SITE_M,
            m / 1000.0
        );
    }
    Ok(n)
}

/// Beyond this distance from every lane of a site, no record is taken to be on its road.
const FAR_FROM_SITE_M: f64 = 1000.0;
/// Records [`FarFromSite`] looks at.
const FAR_FROM_SITE_LOOKS: u64 = 1000;

/// The nearest the first records come to a site's lanes: a site far from all of them is a
/// site for another place, or one written [lat, lon].
#[derive(Default)]
struct FarFromSite {
    seen: u64,
    nearest_m: Option<f64>,
}

impl FarFromSite {
    fn look(&mut self, site: &Site, frame: &Frame) {
        for o in &frame.objs {
            if self.seen >= FAR_FROM_SITE_LOOKS {
                return;
            }
            if !(o.lat.is_finite() && o.lon.is_finite()) {
                continue;
            }
            self.seen += 1;
            if let Some(d) = site.lanes_distance_m(o.lat, o.lon) {
                self.nearest_m = Some(self.nearest_m.map_or(d, |m: f64| m.min(d)));
            }
        }
    }

    /// The nearest distance, when it is beyond [`FAR_FROM_SITE_M`].
    fn far(&self) -> Option<f64> {
        self.nearest_m.filter(|&m| m > FAR_FROM_SITE_M)
    }
}

/// The store's history between `--from` and `--to`, grouped into frames as it was stored.
fn replay_history(
    a: &Args,
    store: &Store,
    engine: &mut Engine,
    sink: &mut Sink,
) -> anyhow::Result<Counts> {
    let db = a.db.as_deref().unwrap_or_default();
    let q = history_query(a)?;
    let mut n = Counts::default();
    let mut frame = Frame::default();
    let mut key: Option<i64> = None;
    for rec in store.query(&q)? {
        let rec = rec?;
        let mut ctx = FrameContext::default();
        let o = match parse_obj(rec.line(), &mut engine.syms, &mut ctx) {
            Ok(o) => o,
            Err(e) => {
                eprintln!(
                    "{db}: stored record of `{}` at {}: {e}",
                    rec.object(),
                    rec.ts_us
                );
                n.rejected += 1;
                continue;
            }
        };
        let k = if o.frame != i64::MIN {
            o.frame
        } else {
            o.ts_us
        };
        if key.is_some_and(|c| c != k) {
            sink.push(engine.eval_frame(&mut frame))?;
            n.frames += 1;
            frame.objs.clear();
            frame.ctx = FrameContext::default();
            if n.frames % 100 == 0 {
                sink.flush(&mut Vec::new())?;
            }
        }
        key = Some(k);
        merge_ctx(&mut frame.ctx, &ctx);
        frame.objs.push(o);
        n.records += 1;
    }
    if !frame.objs.is_empty() {
        sink.push(engine.eval_frame(&mut frame))?;
        n.frames += 1;
    }
    Ok(n)
}

fn merge_ctx(into: &mut FrameContext, from: &FrameContext) {
    let d = FrameContext::default();
    if from.weather != d.weather {
        into.weather = from.weather;
    }
    if !from.weather_confidence.is_nan() {
        into.weather_confidence = from.weather_confidence;
    }
    if from.light != d.light {
        into.light = from.light;
    }
    if !from.light_confidence.is_nan() {
        into.light_confidence = from.light_confidence;
    }
    if from.road != d.road {
        into.road = from.road;
    }
    if !from.road_confidence.is_nan() {
        into.road_confidence = from.road_confidence;
    }
    if !from.thermal_ambient_c.is_nan() {
        into.thermal_ambient_c = from.thermal_ambient_c;
    }
}
