//! `roadctx export --db DIR [--from T] [--to T] --out TREE`: the store's records and events
//! appended as Parquet parts to a tree partitioned by table, day and unit; `roadctx export
//! --check TREE` reads a tree back and names what does not belong (see `roadctx::export`).
//! `roadctx export --url URL` writes the same tree from a running unit's API
//! (`/api/v1/records` and `/api/v1/transitions`).

use std::path::PathBuf;

use anyhow::Context as _;
use roadctx::export::{
    check_tree, export_tree, next_run, write_run, EventSink, ExportError, ExportOptions,
    ExportSummary, RecordSink, TreeCheck,
};
use roadctx::history::QueryText;
use roadctx::record::{parse_time, KeyFields};
use roadctx::store::{Store, StoreConfig};

/// Output formats.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// Apache Parquet, Hive-style partitions `records|events/day=…/unit=…`.
    Parquet,
}

/// Arguments of `roadctx export`.
#[derive(clap::Args)]
pub struct Args {
    /// Store directory.
    #[arg(long, required_unless_present_any = ["check", "url"], conflicts_with = "url")]
    db: Option<PathBuf>,
    /// Export from a running unit instead of a stopped store: its HTTP address
    /// (`http://127.0.0.1:9108`); the tree is the same. It keeps no position: every such
    /// export is a window (everything, unless `--from`/`--to` say otherwise) written as a
    /// new run.
    #[arg(long, value_name = "URL")]
    url: Option<String>,
    /// For `--url https://…`: the PEM certificate of the CA that signed the unit's
    /// certificate (a build with the `tls` feature).
    #[arg(long, value_name = "FILE", requires = "url")]
    ca: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Parquet)]
    format: Format,
    /// Only records at or after this time (RFC 3339); with `--to`, an explicit window that
    /// leaves the tree's position where it is.
    #[arg(long)]
    from: Option<String>,
    /// Only records before this time (RFC 3339).
    #[arg(long)]
    to: Option<String>,
    /// Rows per Parquet row group.
    #[arg(long, default_value_t = 65_536)]
    row_group_rows: usize,
    /// Read the tree back (names, schemas, row counts) instead of exporting; exits 1 when
    /// anything in it is not a readable part.
    #[arg(long)]
    check: bool,
    /// The export tree (created when missing; appended to when it exists).
    #[arg(long = "out", value_name = "TREE")]
    out_flag: Option<PathBuf>,
    /// The export tree, as a positional argument.
    #[arg(conflicts_with = "out_flag", required_unless_present = "out_flag")]
    out: Option<PathBuf>,
}

fn report(t: &TreeCheck) {
    for p in &t.problems {
        eprintln!("roadctx export: `{}`: {}", p.path.display(), p.what);
    }
}

/// Runs `roadctx export`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let out = a
        .out_flag
        .clone()
        .or(a.out.clone())
        .context("no export tree given (`--out TREE`)")?;
    if a.check {
        if !out.is_dir() {
            anyhow::bail!("no export tree at `{}`", out.display());
        }
        let t = check_tree(&out, true)?;
        report(&t);
        eprintln!(
            "{} part(s): {} records, {} events; {} problem(s)",
            t.parts.len(),
            t.records,
            t.events,
            t.problems.len()
        );
        return Ok(i32::from(!t.problems.is_empty()));
    }
    if let Some(url) = &a.url {
        let unit = super::remote::Unit {
            url: url.clone(),
            ca: a.ca.clone(),
        };
        return export_remote(&unit, &a, &out);
    }
    let db = a.db.context("`--db` is needed to export")?;
    if !db.exists() {
        anyhow::bail!("no store at `{}`", db.display());
    }
    let t = |s: &Option<String>, flag: &str| -> anyhow::Result<Option<i64>> {
        s.as_deref()
            .map(|s| {
                parse_time(s)
                    .map(|t| t.timestamp_micros())
                    .with_context(|| format!("`--{flag}`"))
            })
            .transpose()
    };
    let opts = ExportOptions {
        from_us: t(&a.from, "from")?,
        to_us: t(&a.to, "to")?,
        row_group_rows: a.row_group_rows,
        ..ExportOptions::default()
    };
    let store = Store::open(&db, &StoreConfig::default())?;
    super::query::warn_torn("export", &store);
    let Format::Parquet = a.format;
    // the names of what is there already: a stray file is named, the export goes on
    if out.exists() {
        report(&check_tree(&out, false)?);
    }
    let s = export_tree(&store, &out, &opts)?;
    for p in &s.removed {
        eprintln!(
            "roadctx export: removed `{}`, left by an export cut short",
            p.display()
        );
    }
    summarize(&s, &out);
    Ok(super::query::warn_damaged(
        "export",
        &db.display().to_string(),
        &store.damaged_blocks(),
    ))
}

fn summarize(s: &ExportSummary, out: &std::path::Path) {
    for f in &s.files {
        println!("{}\t{}", f.rows, f.path.display());
    }
    eprintln!(
        "exported {} records and {} events into {} file(s) under `{}`",
        s.records,
        s.events,
        s.files.len(),
        out.display()
    );
}

/// `roadctx export --url`: the unit's records and event rows in the window of `--from` and
/// `--to` (everything without them), written as the tree's next run.
fn export_remote(
    unit: &super::remote::Unit,
    a: &Args,
    out: &std::path::Path,
) -> anyhow::Result<i32> {
    for (flag, v) in [("from", &a.from), ("to", &a.to)] {
        if let Some(v) = v {
            parse_time(v).with_context(|| format!("`--{flag}`"))?;
        }
    }
    if out.exists() {
        report(&check_tree(out, false)?);
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create the export tree `{}`", out.display()))?;
    let tree = out
        .canonicalize()
        .with_context(|| format!("`{}`", out.display()))?;
    let run = next_run(&tree)?;
    let source = |e: anyhow::Error| ExportError::Source(format!("{e:#}"));
    let text = QueryText {
        from: a.from.as_deref(),
        to: a.to.as_deref(),
        ..QueryText::default()
    };
    let mut damaged = None;
    let mut records = |sink: &mut RecordSink<'_>| {
        let d = super::remote::records(unit, &text, None, &mut |line| {
            let ts_us = KeyFields::parse(line)
                .with_context(|| {
                    format!("the daemon at `{unit}` answered a record that does not read")
                })?
                .ts_us;
            Ok(sink(ts_us, line)?)
        })
        .map_err(source)?;
        damaged = Some(d);
        Ok(())
    };
    let mut events = |sink: &mut EventSink<'_>| {
        super::remote::transitions(
            unit,
            a.from.as_deref(),
            a.to.as_deref(),
            &mut |id, ts, body| Ok(sink(id, ts, body)?),
        )
        .map_err(source)
    };
    let mut s = ExportSummary::default();
    write_run(
        &tree,
        run,
        a.row_group_rows,
        &mut records,
        &mut events,
        &mut s,
    )?;
    summarize(&s, out);
    Ok(damaged.map_or(0, |d| super::remote::warn_damaged("export", unit, d)))
}
