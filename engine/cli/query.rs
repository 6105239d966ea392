//! `roadctx query`: ask the context history of a store.

use std::io::Write;

use anyhow::Context;
use roadctx::record::{parse_time, Record};
use roadctx::store::{Near, Query, Store, StoreConfig};

/// Query the stored context history; `--format json` prints the records exactly as ingested.
#[derive(clap::Args)]
pub struct Args {
    /// Store directory.
    #[arg(long, default_value = "roadctx-data")]
    db: String,
    /// From this time (inclusive, RFC 3339).
    #[arg(long)]
    from: Option<String>,
    /// To this time (exclusive, RFC 3339).
    #[arg(long)]
    to: Option<String>,
    /// Only this object id.
    #[arg(long)]
    object: Option<String>,
    /// Only this class.
    #[arg(long)]
    class: Option<String>,
    /// Only records within RADIUS_M metres of LAT,LON.
    #[arg(long, value_name = "LAT,LON,RADIUS_M")]
    near: Option<String>,
    /// At most N records.
    #[arg(long)]
    limit: Option<usize>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
    /// Print the number of matching records only.
    #[arg(long)]
    count: bool,
    /// Compare a context with the knowledge base instead (no store): the 3 most similar
    /// predefined contexts; `weather=rain,light=night,location=urban` or a scene frame.
    #[arg(long, value_name = "CONTEXT")]
    similar_to: Option<String>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Format {
    Table,
    Json,
    Csv,
}

fn parse_near(s: &str) -> anyhow::Result<Near> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad =
        || anyhow::anyhow!("`--near {s}`: expected LAT,LON,RADIUS_M such as `40.7484,-73.9846,50`");
    if parts.len() != 3 {
        return Err(bad());
    }
    let n: Vec<f64> = parts
        .iter()
        .map(|p| p.parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    Ok(Near {
        lat: n[0],
        lon: n[1],
        radius_m: n[2],
    })
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if let Some(spec) = &a.similar_to {
        return super::query_similar::run(spec, matches!(a.format, Format::Json));
    }
    if !std::path::Path::new(&a.db).exists() {
        anyhow::bail!(
            "no store at `{}` (create one with `roadctx ingest --db {} FILE`)",
            a.db,
            a.db
        );
    }
    let store = Store::open(&a.db, &StoreConfig::default())?;
    warn_torn("query", &store);
    let t = |s: &Option<String>, flag: &str| -> anyhow::Result<Option<i64>> {
        s.as_deref()
            .map(|s| {
                parse_time(s)
                    .map(|t| t.timestamp_micros())
                    .with_context(|| format!("`--{flag}`"))
            })
            .transpose()
    };
    let query = Query {
        from_us: t(&a.from, "from")?,
        to_us: t(&a.to, "to")?,
        object: a.object.clone(),
        class: a.class.clone(),
        near: a.near.as_deref().map(parse_near).transpose()?,
        limit: a.limit,
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut n = 0u64;
    if matches!(a.format, Format::Table) && !a.count {
        writeln!(
            out,
            "{:<24} {:<12} {:<10} {:>12} {:>13} {:>9} {:>6}",
            "ts", "object", "class", "lat", "lon", "speed_mps", "lane"
        )?;
    }
    if matches!(a.format, Format::Csv) && !a.count {
        writeln!(
            out,
            "ts,object,class,lat,lon,frame,speed_mps,heading_deg,lane,lateral_offset_m,temp_c"
        )?;
    }
    let mut results = store.query(&query)?;
    for r in results.by_ref() {
        let r = r?;
        n += 1;
        if a.count {
            continue;
        }
        match a.format {
            Format::Json => writeln!(out, "{}", r.line())?,
            Format::Table | Format::Csv => {
                let rec = Record::from_line(r.line())?;
                let ts = rec
                    .ts_utc()
                    .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
                if matches!(a.format, Format::Table) {
                    writeln!(
                        out,
                        "{:<24} {:<12} {:<10} {:>12.7} {:>13.7} {:>9} {:>6}",
                        ts,
                        rec.object,
                        rec.class,
                        rec.lat,
                        rec.lon,
                        opt(rec.speed_mps),
                        rec.lane.unwrap_or_default()
                    )?;
                } else {
                    writeln!(
                        out,
                        "{},{},{},{},{},{},{},{},{},{},{}",
                        ts,
                        csv(&rec.object),
                        csv(&rec.class),
                        rec.lat,
                        rec.lon,
                        rec.frame.map(|f| f.to_string()).unwrap_or_default(),
                        opt(rec.speed_mps),
                        opt(rec.heading_deg),
                        csv(rec.lane.as_deref().unwrap_or("")),
                        opt(rec.lateral_offset_m),
                        opt(rec.temp_c)
                    )?;
                }
            }
        }
    }
    if a.count {
        writeln!(out, "{n}")?;
    }
    out.flush()?;
    Ok(warn_damaged("query", &a.db, results.damaged()))
}

/// Warns on stderr of the torn segment tail opening the store cut, if any.
pub fn warn_torn(verb: &str, store: &Store) {
    if let Some(t) = store.torn_tail() {
        eprintln!("roadctx {verb}: warning: {t}");
    }
}

/// Exit status of a query or export that skipped damaged blocks: every other record was
/// returned, the result is partial.
pub const EXIT_DAMAGED: i32 = 3;

/// Warns on stderr of each damaged block `verb` skipped and returns the exit status:
/// 0, or [`EXIT_DAMAGED`] when any block was skipped.
pub fn warn_damaged(verb: &str, db: &str, damaged: &[roadctx::store::Damaged]) -> i32 {
    for d in damaged {
        eprintln!("roadctx {verb}: warning: skipped a {d}");
    }
    if damaged.is_empty() {
        return 0;
    }
    let records: u64 = damaged.iter().map(|d| u64::from(d.records)).sum();
    eprintln!(
        "roadctx {verb}: warning: {} damaged block(s) skipped ({records} records missing from the result); `roadctx store verify --db {db}` lists the damage, `roadctx store repair --db {db}` takes it out of the index",
        damaged.len()
    );
    EXIT_DAMAGED
}

fn csv(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
