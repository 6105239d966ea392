//! `roadctx export --db DIR --format parquet [--from T] [--to T] OUT/`: the store's records
//! as Parquet partitioned by day and unit (see `roadctx::export`).

use std::path::PathBuf;

use anyhow::Context as _;
use roadctx::export::{export_parquet, ExportOptions};
use roadctx::record::parse_time;
use roadctx::store::{Store, StoreConfig};

/// Output formats.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// Apache Parquet, Hive-style partitions `day=…/unit=…`.
    Parquet,
}

/// Arguments of `roadctx export`.
#[derive(clap::Args)]
pub struct Args {
    /// Store directory.
    #[arg(long)]
    db: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Parquet)]
    format: Format,
    /// Only records at or after this time (RFC 3339).
    #[arg(long)]
    from: Option<String>,
    /// Only records before this time (RFC 3339).
    #[arg(long)]
    to: Option<String>,
    /// Rows per Parquet row group.
    #[arg(long, default_value_t = 65_536)]
    row_group_rows: usize,
    /// Output folder (new or empty).
    out: PathBuf,
}

/// Runs `roadctx export`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if !a.db.exists() {
        anyhow::bail!("no store at `{}`", a.db.display());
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
    };
    let store = Store::open(&a.db, &StoreConfig::default())?;
    super::query::warn_torn("export", &store);
    let Format::Parquet = a.format;
    let s = export_parquet(&store, &a.out, &opts)?;
    for f in &s.files {
        println!("{}\t{}", f.rows, f.path.display());
    }
    eprintln!(
        "exported {} records into {} file(s) under `{}`",
        s.records,
        s.files.len(),
        a.out.display()
    );
    let db = a.db.display().to_string();
    Ok(super::query::warn_damaged(
        "export",
        &db,
        &store.damaged_blocks(),
    ))
}
