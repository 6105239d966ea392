//! `roadctx explain`: why an event fired (`--event ID`: each condition's value at its start,
//! the window, the records behind it), or why a rule did not fire (`--why-not RULE --at T
//! [--object ID]`: the first failing condition and its margin). Both re-evaluate the store's
//! history over the rule's horizon with the rules as they are now, read from a stopped store
//! (`--db`) or a running daemon (`--url`, its `/api/v1/` routes).

use std::collections::BTreeMap;
use std::path::PathBuf;

use roadctx::history::QueryText;
use roadctx::record::{parse_time, KeyFields};
use roadctx::runtime::obj::{format_ts, parse_obj};
use roadctx::runtime::testing::{explain_conj, explain_key};
use roadctx::runtime::{load_rules, EngineOptions, Frame, FrameContext, KeyTrace, LoadError};
use roadctx::store::{Query, Store, StoreConfig};

use super::remote;

/// Explain an event, or why a rule did not fire.
#[derive(clap::Args)]
pub struct Args {
    /// Store directory (made by `roadctx replay --db DIR`).
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "url",
        conflicts_with = "url"
    )]
    db: Option<String>,
    /// Ask a running daemon instead of a store: its HTTP address (`http://127.0.0.1:9108`);
    /// the output is the same.
    #[arg(long, value_name = "URL")]
    url: Option<String>,
    /// The event id (as printed by `replay --events`).
    #[arg(long, conflicts_with = "why_not")]
    event: Option<String>,
    /// The rule that did not fire.
    #[arg(long = "why-not", requires = "at")]
    why_not: Option<String>,
    /// The time to look at (RFC 3339).
    #[arg(long)]
    at: Option<String>,
    /// Only this object.
    #[arg(long)]
    object: Option<String>,
    /// Rule file or directory; default: the file recorded in the event.
    #[arg(long)]
    rules: Option<PathBuf>,
    /// Site file.
    #[arg(long)]
    site: Option<PathBuf>,
}

/// Where the history is read: a stopped store, or a running daemon's API.
enum History {
    Store(Box<Store>, String),
    Daemon(String),
}

impl History {
    /// The store's path or the daemon's address, for messages.
    fn name(&self) -> &str {
        match self {
            History::Store(_, db) => db,
            History::Daemon(url) => url,
        }
    }

    /// The JSON body of an event's latest transition.
    fn event(&self, id: &str) -> anyhow::Result<Option<Vec<u8>>> {
        match self {
            History::Store(store, _) => Ok(store.event(id)?),
            History::Daemon(url) => {
                let a = remote::get(url, &format!("/api/v1/events/{}", remote::encode(id)))?;
                match a.status {
                    200 => Ok(Some(a.body.into_bytes())),
                    404 => Ok(None),
                    s => anyhow::bail!("the daemon at `{url}` answered {s}: {}", a.body.trim()),
                }
            }
        }
    }

    /// Hands `(object, line)` of every record with `from_us <= ts < to_us` to `f`, in the
    /// store's order.
    fn records(
        &self,
        from_us: i64,
        to_us: i64,
        f: &mut dyn FnMut(&str, &str),
    ) -> anyhow::Result<()> {
        match self {
            History::Store(store, _) => {
                let q = Query {
                    from_us: Some(from_us),
                    to_us: Some(to_us),
                    ..Query::default()
                };
                for rec in store.query(&q)? {
                    let rec = rec?;
                    f(rec.object(), rec.line());
                }
                Ok(())
            }
            History::Daemon(url) => {
                let t = |us: i64| {
                    chrono::DateTime::from_timestamp_micros(us)
                        .map(|t| t.to_rfc3339_opts(chrono::SecondsFormat::Micros, true))
                        .unwrap_or_default()
                };
                let (from, to) = (t(from_us), t(to_us));
                let text = QueryText {
                    from: Some(&from),
                    to: Some(&to),
                    ..QueryText::default()
                };
                remote::records(url, &text, None, &mut |line| {
                    let key = KeyFields::parse(line)?;
                    f(&key.object, line);
                    Ok(())
                })?;
                Ok(())
            }
        }
    }
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let history = match (&a.url, &a.db) {
        (Some(url), _) => History::Daemon(url.clone()),
        (None, Some(db)) => {
            if !std::path::Path::new(db).is_dir() {
                eprintln!(
                    "error: no store at `{db}` (make one with `roadctx replay --rules RULES --db {db} FILE`)"
                );
                return Ok(1);
            }
            History::Store(
                Box::new(Store::open(db, &StoreConfig::default())?),
                db.clone(),
            )
        }
        (None, None) => {
            eprintln!("error: give `--db DIR` or `--url URL`");
            return Ok(2);
        }
    };
    let (rule, at_us, object, rules_path, event) = if let Some(id) = &a.event {
        let Some(body) = history.event(id)? else {
            eprintln!("error: no event `{id}` in `{}`", history.name());
            return Ok(1);
        };
        let ev: serde_json::Value = serde_json::from_slice(&body)?;
        let rule = ev["rule"].as_str().unwrap_or_default().to_string();
        let start = ev["start_us"].as_i64().unwrap_or_default();
        let obj = ev["objects"]
            .get(0)
            .and_then(|o| o.as_str())
            .map(str::to_string);
        let file = ev["rules_file"].as_str().map(PathBuf::from);
        (rule, start, obj, a.rules.clone().or(file), Some(ev))
    } else {
        let Some(rule) = a.why_not.clone() else {
            eprintln!("error: give `--event ID` or `--why-not RULE --at T`");
            return Ok(2);
        };
        let at = parse_time(a.at.as_deref().unwrap_or_default())?.timestamp_micros();
        (rule, at, a.object.clone(), a.rules.clone(), None)
    };
    let Some(rules_path) = rules_path else {
        eprintln!("error: give `--rules PATH`");
        return Ok(2);
    };
    let loaded = match load_rules(&rules_path, a.site.as_deref(), &BTreeMap::new()) {
        Ok(l) => l,
        Err(LoadError::Check { rendered, .. }) => {
            eprint!("{rendered}");
            return Ok(1);
        }
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(1);
        }
    };
    let Some(r) = loaded.plan.rules.iter().position(|x| x.name == rule) else {
        eprintln!("error: no rule `{rule}` in `{}`", rules_path.display());
        return Ok(1);
    };
    let horizon = loaded.plan.rules[r].horizon_us;
    // 30 s before the horizon: lanes estimated from trajectories need a warm-up.
    let from = at_us - horizon - 30_000_000;
    let mut engine = loaded.engine(EngineOptions::default());
    // Replay the window before `at` (every object: rules may look at neighbours), then trace
    // the frame at `at`.
    let mut frames: BTreeMap<i64, Frame> = BTreeMap::new();
    let mut lines: BTreeMap<i64, Vec<(String, String)>> = BTreeMap::new();
    history.records(from, at_us + 1, &mut |object, line| {
        let mut ctx = FrameContext::default();
        if let Ok(o) = parse_obj(line, &mut engine.syms, &mut ctx) {
            let f = frames.entry(o.ts_us).or_default();
            f.objs.push(o);
            lines
                .entry(o.ts_us)
                .or_default()
                .push((object.to_string(), line.to_string()));
        }
    })?;
    let Some((&last, _)) = frames.iter().next_back() else {
        eprintln!(
            "error: no records in `{}` between {} and {}",
            history.name(),
            format_ts(from),
            format_ts(at_us)
        );
        return Ok(1);
    };
    let mut traces: Vec<KeyTrace> = Vec::new();
    for (t, mut f) in std::mem::take(&mut frames) {
        if t == last {
            let (_, tr) = engine.eval_frame_traced(&mut f, r, object.as_deref());
            traces = tr;
        } else {
            engine.eval_frame(&mut f);
        }
    }
    let rp = &engine.plan.rules[r];
    println!(
        "rule `{}` ({}:{}), horizon {} s",
        rp.name,
        rp.file,
        rp.line,
        horizon as f64 / 1e6
    );
    if let Some(ev) = &event {
        println!(
            "event {} started {}",
            ev["id"].as_str().unwrap_or(""),
            format_ts(at_us)
        );
        if let Some(fields) = ev["fields"].as_object().filter(|f| !f.is_empty()) {
            let f: Vec<String> = fields.iter().map(|(k, v)| format!("{k}: {v}")).collect();
            println!("fields: {}", f.join(", "));
        }
    }
    println!(
        "frame {} (window from {})",
        format_ts(last),
        format_ts(last - horizon)
    );
    if traces.is_empty() {
        println!(
            "no key of this rule at that frame{}",
            object
                .as_ref()
                .map(|o| format!(" with object `{o}`"))
                .unwrap_or_default()
        );
        return Ok(if event.is_some() { 0 } else { 1 });
    }
    for k in &traces {
        println!(
            "key [{}]: {}",
            k.objects.join(", "),
            if k.holds { "holds" } else { "does not hold" }
        );
        for (i, c) in k.conjuncts.iter().enumerate() {
            println!(
                "  {}. {} {}",
                i + 1,
                if c.value { "true " } else { "false" },
                explain_conj(c)
            );
        }
        if !k.holds {
            println!("  why not: {}", explain_key(k));
        }
    }
    println!("records behind it:");
    let keys: Vec<&String> = traces.iter().flat_map(|k| k.objects.iter()).collect();
    for (t, ls) in lines.range(last - horizon..=last) {
        for (obj, line) in ls {
            if keys.contains(&obj) {
                println!("  {} {obj}: {line}", format_ts(*t));
            }
        }
    }
    Ok(0)
}
