//! `roadctx export --db DIR [--from T] [--to T] --out TREE`: the store's records and events
//! appended as Parquet parts to a tree partitioned by table, day and unit; `roadctx export
//! --check TREE` reads a tree back and names what does not belong (see `roadctx::export`).

use std::path::PathBuf;

use anyhow::Context as _;
use roadctx::export::{check_tree, export_tree, ExportOptions, TreeCheck};
use roadctx::record::parse_time;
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
    #[arg(long, required_unless_present = "check")]
    db: Option<PathBuf>,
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
        .or(a.out)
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
    Ok(super::query::warn_damaged(
        "export",
        &db.display().to_string(),
        &store.damaged_blocks(),
    ))
}
