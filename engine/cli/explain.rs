//! `roadctx explain`: why an event fired (`--event ID`: each condition's value at its start,
//! the window, the records behind it), or why a rule did not fire (`--why-not RULE --at T
//! [--object ID]`: the first failing condition, its time held against the time needed and
//! its margin). Both re-evaluate the store's history over the rule's horizon with the rules
//! as they are now, read from a stopped store (`--db`) or a running daemon (`--url`, its
//! `/api/v1/` routes), and show only the key in question (the event's own binding) unless
//! asked for more (`--all-keys`, `--records`); `--format json` gives the same content.

use std::collections::BTreeMap;
use std::path::PathBuf;

use roadctx::flow::backtest::{LanePoints, Learned};
use roadctx::history::QueryText;
use roadctx::record::{parse_time, KeyFields};
use roadctx::runtime::explain;
use roadctx::runtime::obj::{format_ts, parse_obj, Interner};
use roadctx::runtime::trace::{self, Traced};
use roadctx::runtime::{load_rules, FrameContext, KeyTrace, LoadError};
use roadctx::store::{Query, Store, StoreConfig};
use serde_json::{json, Value};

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
    /// For `--url https://…`: the PEM certificate of the CA that signed the unit's
    /// certificate (a build with the `tls` feature).
    #[arg(long, value_name = "FILE", requires = "url")]
    ca: Option<PathBuf>,
    /// The event id (as printed by `replay --events`).
    #[arg(long, conflicts_with = "why_not")]
    event: Option<String>,
    /// The rule that did not fire.
    #[arg(long = "why-not", requires = "at")]
    why_not: Option<String>,
    /// The time to look at (RFC 3339).
    #[arg(long)]
    at: Option<String>,
    /// Only keys with this object (twice for a pair: `--object a --object b`).
    #[arg(long)]
    object: Vec<String>,
    /// Every key with the object(s), not only the one in question.
    #[arg(long)]
    all_keys: bool,
    /// The records of the key's objects in the window, too.
    #[arg(long)]
    records: bool,
    /// `human` (default) or `json` (one document, the same content).
    #[arg(long, value_name = "FORMAT", default_value = "human")]
    format: Format,
    /// Rule file or directory; default: the file recorded in the event.
    #[arg(long)]
    rules: Option<PathBuf>,
    /// Site file.
    #[arg(long)]
    site: Option<PathBuf>,
}

/// Output format.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Format {
    Human,
    Json,
}

/// Where the history is read: a stopped store, or a running daemon's API.
enum History {
    Store(Box<Store>, String),
    Daemon(remote::Unit),
}

impl History {
    /// The store's path or the daemon's address, for messages.
    fn name(&self) -> &str {
        match self {
            History::Store(_, db) => db,
            History::Daemon(unit) => &unit.url,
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

    /// Hands `(object, line)` of every record with `from_us <= ts < to_us` (the first
    /// `limit`, if given) to `f`, in the store's order.
    fn records(
        &self,
        from_us: i64,
        to_us: i64,
        limit: Option<usize>,
        f: &mut dyn FnMut(&str, &str),
    ) -> anyhow::Result<()> {
        match self {
            History::Store(store, _) => {
                let q = Query {
                    from_us: Some(from_us),
                    to_us: Some(to_us),
                    limit,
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
                remote::records(url, &text, limit, &mut |line| {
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
        (Some(url), _) => History::Daemon(remote::Unit {
            url: url.clone(),
            ca: a.ca.clone(),
        }),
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
    let (rule, at_us, objects, rules_path, event) = if let Some(id) = &a.event {
        let Some(body) = history.event(id)? else {
            eprintln!("error: no event `{id}` in `{}`", history.name());
            return Ok(1);
        };
        let ev: Value = serde_json::from_slice(&body)?;
        let rule = ev["rule"].as_str().unwrap_or_default().to_string();
        let start = ev["start_us"].as_i64().unwrap_or_default();
        let objs: Vec<String> = ev["objects"]
            .as_array()
            .map(|v| {
                v.iter()
                    .filter_map(|o| o.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        let file = ev["rules_file"].as_str().map(PathBuf::from);
        (rule, start, objs, a.rules.clone().or(file), Some(ev))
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
    let mut loaded = match load_rules(&rules_path, a.site.as_deref(), &BTreeMap::new())
        .and_then(|l| l.with_probes())
    {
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
    if loaded.site.is_none() && loaded.plan.needs_lanes {
        // the lanes the event was raised on: without a site and lane fields, a map learned
        // from the positions, as `replay` learns it from its input and the daemon from its
        // store (else `lane_of` and `lane_change` would have no lanes to follow here)
        if let Learned::Map(site, moving) = learn_lanes(&history, at_us)? {
            eprintln!(
                "explain: no site and no lane fields: {} lanes learned from {moving} moving positions within {} min of {}",
                site.lanes.len(),
                LEARN_AROUND_US / 60_000_000,
                format_ts(at_us)
            );
            loaded.site = Some(*site);
        }
    }
    let Some((from, to)) = trace::window(&loaded, &rule, at_us) else {
        eprintln!("error: no rule `{rule}` in `{}`", rules_path.display());
        return Ok(1);
    };
    // every object in the window: rules may look at neighbours
    let mut window: Vec<(String, String)> = Vec::new();
    history.records(from, to, None, &mut |object, line| {
        window.push((object.to_string(), line.to_string()));
    })?;
    let t = match trace::trace(loaded, &rule, at_us, &objects, window) {
        Ok(t) => t,
        Err(trace::TraceError::NoRecords { .. }) => {
            eprintln!(
                "error: no records in `{}` between {} and {}",
                history.name(),
                format_ts(from),
                format_ts(at_us)
            );
            return Ok(1);
        }
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(1);
        }
    };
    let (horizon, last) = (t.horizon_us, t.last_us);
    let traces = t.keys_with(&objects, a.all_keys);
    let exact = |k: &&KeyTrace| Traced::is_exact(k, &objects);
    let total = traces.len();
    let shown = if a.all_keys {
        total
    } else if traces.first().is_some_and(exact) || event.is_some() {
        1
    } else {
        3
    }
    .min(total);
    let records: Vec<(i64, &String, &String)> = if a.records {
        let keys: Vec<&String> = traces[..shown]
            .iter()
            .flat_map(|k| k.objects.iter())
            .collect();
        t.lines
            .range(last - horizon..=last)
            .flat_map(|(t, ls)| ls.iter().map(move |(o, l)| (*t, o, l)))
            .filter(|(_, o, _)| keys.contains(o))
            .collect()
    } else {
        Vec::new()
    };
    if a.format == Format::Json {
        let records = a.records.then(|| {
            Value::from(
                records
                    .iter()
                    .map(|(t, o, l)| {
                        json!({
                            "ts": format_ts(*t),
                            "object": o,
                            "record": serde_json::from_str::<Value>(l).unwrap_or(Value::Null),
                        })
                    })
                    .collect::<Vec<_>>(),
            )
        });
        let doc = t.to_json(
            &traces[..shown],
            total - shown,
            event.as_ref(),
            at_us,
            records,
        );
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(if total == 0 && event.is_none() { 1 } else { 0 });
    }
    println!(
        "rule `{}` ({}:{}), horizon {} s",
        t.rule,
        t.file,
        t.line,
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
    if event.is_none() && at_us - last > t.object_timeout_us {
        println!(
            "no records in the {} before {}: the last frame before it is shown",
            explain::duration(at_us - last),
            format_ts(at_us)
        );
    }
    if traces.is_empty() {
        println!(
            "no key of this rule at that frame{}",
            match objects.as_slice() {
                [] => String::new(),
                [o] => format!(" with object `{o}`"),
                os => format!(" with objects `{}`", os.join("`, `")),
            }
        );
        for o in &objects {
            match t.presence.last(o) {
                Some(t) if t < last => println!(
                    "`{o}` was last seen at {}, {} before",
                    format_ts(t),
                    explain::duration(last - t)
                ),
                Some(_) => println!("`{o}` is in the frame: the rule's `match` does not admit it"),
                None => println!("`{o}` was not seen since {}", format_ts(from)),
            }
        }
        return Ok(if event.is_some() { 0 } else { 1 });
    }
    for k in &traces[..shown] {
        print_key(k, &t.earlier);
    }
    if shown < total {
        println!(
            "… {} more key{} with {} (`--all-keys` lists them)",
            total - shown,
            if total - shown == 1 { "" } else { "s" },
            objects.join(", ")
        );
    }
    if a.records {
        println!("records behind it:");
        for (t, obj, line) in &records {
            println!("  {} {obj}: {line}", format_ts(*t));
        }
    }
    Ok(0)
}

/// A key's conditions: one line each, and under a false one its inner conditions (the
/// comparisons and temporal operators inside it, at most four) with their values.
fn print_key(k: &KeyTrace, earlier: &[KeyTrace]) {
    println!(
        "key [{}]: {}",
        k.objects.join(", "),
        if k.holds { "holds" } else { "does not hold" }
    );
    for (i, c) in k.conjuncts.iter().enumerate() {
        let words = match c.parts.first() {
            Some(p) => format!("`{}`: {}", c.text, explain::part_words(p, k)),
            None => format!("`{}`", c.text),
        };
        println!(
            "  {}. {} {words}",
            i + 1,
            if c.value { "true " } else { "false" },
        );
        if !c.value {
            for p in c.parts.iter().filter(|p| p.depth > 0).take(4) {
                println!(
                    "     {}{} `{}`: {}",
                    "  ".repeat(p.depth - 1),
                    if p.value { "true " } else { "false" },
                    p.text,
                    explain::part_words(p, k)
                );
            }
            if let Some(b) = explain::broken_at(i, k, earlier) {
                println!("     before the run: {b}");
            }
        }
    }
    if !k.holds {
        let i = k.conjuncts.iter().position(|c| !c.value).unwrap_or(0);
        match explain::broken_at(i, k, earlier) {
            Some(b) => println!("  why not: {}; before that, {b}", explain::why_not(k)),
            None => println!("  why not: {}", explain::why_not(k)),
        }
    }
}

/// How far either side of the time explained the lane map is learned from.
const LEARN_AROUND_US: i64 = 5 * 60_000_000;
/// Most records the lane map is learned from (the daemon learns from as many at start).
const LEARN_MAX: usize = 200_000;

/// The lane map of the history within [`LEARN_AROUND_US`] of `at_us` (at most
/// [`LEARN_MAX`] records).
fn learn_lanes(history: &History, at_us: i64) -> anyhow::Result<Learned> {
    let mut syms = Interner::default();
    let mut points = LanePoints::default();
    let mut more = true;
    // the first records of the span are enough on a busy unit: the road stays where it is
    history.records(
        at_us.saturating_sub(LEARN_AROUND_US),
        at_us.saturating_add(LEARN_AROUND_US),
        Some(LEARN_MAX),
        &mut |_, line| {
            let mut ctx = FrameContext::default();
            if more {
                if let Ok(o) = parse_obj(line, &mut syms, &mut ctx) {
                    more = points.add(&o);
                }
            }
        },
    )?;
    Ok(points.learned())
}
