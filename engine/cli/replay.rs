//! `roadctx replay`: evaluate rules over records frame by frame in event time, storing the
//! records and the events (start / update / end) in the store, optionally also as JSONL.
//! Without input files, evaluates the store's own history (`--from` / `--to`), so new rules
//! can be tried on old data.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use roadctx::ingest::open_source;
use roadctx::record::parse_time;
use roadctx::runtime::obj::parse_obj;
use roadctx::runtime::{
    load_rules, EngineOptions, Event, Frame, FrameContext, FrameReader, LoadError, Status,
};
use roadctx::store::{NewRecord, Query, Store, StoreConfig};

/// Evaluate rules over records (files, or the store's history) and record the events.
#[derive(clap::Args)]
pub struct Args {
    /// Rule file or directory of `.rules` files.
    #[arg(long)]
    rules: PathBuf,
    /// Store directory (records and events are written there).
    #[arg(long, default_value = "roadctx-data")]
    db: String,
    /// Site file (GeoJSON lanes and zones); default: the rule files' `site`.
    #[arg(long)]
    site: Option<PathBuf>,
    /// Also write every event message as one JSON line to this file.
    #[arg(long)]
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
    /// Record files (JSONL, `.gz`, `-` for stdin), sorted by time.
    inputs: Vec<String>,
}

struct Sink {
    out: Option<std::io::BufWriter<std::fs::File>>,
    pending: Vec<(String, i64, Vec<u8>)>,
    counts: [u64; 3],
}

impl Sink {
    fn push(&mut self, events: Vec<Event>) -> anyhow::Result<()> {
        for e in events {
            let line = e.to_json();
            if let Some(o) = &mut self.out {
                writeln!(o, "{line}")?;
            }
            self.counts[match e.status {
                Status::Start => 0,
                Status::Update => 1,
                Status::End => 2,
            }] += 1;
            self.pending
                .push((e.id.clone(), e.start_us, line.into_bytes()));
        }
        Ok(())
    }
    fn flush(&mut self, store: &Store) -> anyhow::Result<()> {
        if !self.pending.is_empty() {
            // Keep only the latest message of each event: the store holds its current state.
            let mut last: BTreeMap<String, (i64, Vec<u8>)> = BTreeMap::new();
            for (id, ts, body) in self.pending.drain(..) {
                last.insert(id, (ts, body));
            }
            let batch: Vec<(String, i64, Vec<u8>)> =
                last.into_iter().map(|(id, (t, b))| (id, t, b)).collect();
            store.put_events(&batch)?;
        }
        if let Some(o) = &mut self.out {
            o.flush()?;
        }
        Ok(())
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
    let overrides = parse_params(&a.params)?;
    let loaded = match load_rules(&a.rules, a.site.as_deref(), &overrides) {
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
    let store = Store::open(&a.db, &StoreConfig::default())?;
    let mut engine = loaded.engine(EngineOptions::default());
    let out = match &a.events {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p)
                .map_err(|e| anyhow::anyhow!("cannot write `{}`: {e}", p.display()))?,
        )),
        None => None,
    };
    let mut sink = Sink {
        out,
        pending: Vec::new(),
        counts: [0; 3],
    };
    let (mut records, mut rejected, mut frames) = (0u64, 0u64, 0u64);
    let mut frame = Frame::default();
    if !a.inputs.is_empty() {
        for input in &a.inputs {
            let mut reader = FrameReader::new(open_source(input)?).keep_records();
            let mut batch: Vec<NewRecord> = Vec::new();
            let mut reported = 0;
            while reader.next_frame(&mut engine.syms, &mut frame)? {
                for b in &reader.bad[reported..] {
                    eprintln!("{input}:{}: {}", b.line, b.reason);
                }
                reported = reader.bad.len();
                batch.append(&mut reader.records_of_frame);
                let events = engine.eval_frame(&mut frame);
                sink.push(events)?;
                frames += 1;
                if batch.len() >= 1000 {
                    store.put_batch(&batch)?;
                    records += batch.len() as u64;
                    batch.clear();
                    sink.flush(&store)?;
                }
            }
            for b in &reader.bad[reported..] {
                eprintln!("{input}:{}: {}", b.line, b.reason);
            }
            rejected += reader.bad.len() as u64;
            store.put_batch(&batch)?;
            records += batch.len() as u64;
            sink.flush(&store)?;
        }
    } else {
        let q = Query {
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
        };
        let mut key: Option<i64> = None;
        for rec in store.query(&q)? {
            let rec = rec?;
            let mut ctx = FrameContext::default();
            let o = match parse_obj(rec.line(), &mut engine.syms, &mut ctx) {
                Ok(o) => o,
                Err(e) => {
                    eprintln!(
                        "{}: stored record of `{}` at {}: {e}",
                        a.db,
                        rec.object(),
                        rec.ts_us
                    );
                    rejected += 1;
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
                frames += 1;
                frame.objs.clear();
                frame.ctx = FrameContext::default();
                if frames % 100 == 0 {
                    sink.flush(&store)?;
                }
            }
            key = Some(k);
            merge_ctx(&mut frame.ctx, &ctx);
            frame.objs.push(o);
            records += 1;
        }
        if !frame.objs.is_empty() {
            sink.push(engine.eval_frame(&mut frame))?;
            frames += 1;
        }
        sink.flush(&store)?;
    }
    let open = engine.open_events().len();
    eprintln!(
        "replayed {records} records in {frames} frames ({rejected} rejected); events: {} started, {} updated, {} ended, {open} still open",
        sink.counts[0], sink.counts[1], sink.counts[2]
    );
    Ok(0)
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
