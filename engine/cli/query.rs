//! `roadctx query`: ask the context history of a store.

use std::io::Write;

use roadctx::history::{self, QueryText, Rows};
use roadctx::store::{Store, StoreConfig};

use super::remote;

/// Query the stored context history; `--format json` prints the records exactly as ingested.
#[derive(clap::Args)]
pub struct Args {
    /// Store directory.
    #[arg(long, default_value = "roadctx-data", conflicts_with = "url")]
    db: String,
    /// Ask a running daemon instead of a store: its HTTP address (`http://127.0.0.1:9108`),
    /// which answers from the store it holds; the output is the same.
    #[arg(long, value_name = "URL")]
    url: Option<String>,
    /// For `--url https://…`: the PEM certificate of the CA that signed the unit's
    /// certificate (a build with the `tls` feature).
    #[arg(long, value_name = "FILE", requires = "url")]
    ca: Option<std::path::PathBuf>,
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

impl Format {
    fn rows(self) -> Rows {
        match self {
            Format::Table => Rows::Table,
            Format::Json => Rows::Json,
            Format::Csv => Rows::Csv,
        }
    }
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if let Some(spec) = &a.similar_to {
        return super::query_similar::run(spec, matches!(a.format, Format::Json));
    }
    let text = QueryText {
        from: a.from.as_deref(),
        to: a.to.as_deref(),
        object: a.object.as_deref(),
        class: a.class.as_deref(),
        near: a.near.as_deref(),
    };
    let mut query = text
        .parse()
        .map_err(|e| anyhow::anyhow!("`--{}`: {}", e.param, e.message))?;
    query.limit = a.limit;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let rows = a.format.rows();
    if !a.count {
        if let Some(h) = history::header(rows) {
            out.write_all(h.as_bytes())?;
        }
    }
    let mut n = 0u64;
    let mut row = |line: &str| -> anyhow::Result<()> {
        n += 1;
        if !a.count {
            history::write_row(&mut out, rows, line)?;
        }
        Ok(())
    };
    let code = match &a.url {
        Some(url) => {
            let unit = remote::Unit {
                url: url.clone(),
                ca: a.ca.clone(),
            };
            let damaged = remote::records(&unit, &text, a.limit, &mut row)?;
            remote::warn_damaged("query", &unit, damaged)
        }
        None => {
            if !std::path::Path::new(&a.db).exists() {
                anyhow::bail!(
                    "no store at `{}` (create one with `roadctx ingest --db {} FILE`)",
                    a.db,
                    a.db
                );
            }
            let store = Store::open(&a.db, &StoreConfig::default())?;
            warn_torn("query", &store);
            let mut results = store.query(&query)?;
            for r in results.by_ref() {
                row(r?.line())?;
            }
            warn_damaged("query", &a.db, results.damaged())
        }
    };
    if a.count {
        writeln!(out, "{n}")?;
    }
    out.flush()?;
    Ok(code)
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
