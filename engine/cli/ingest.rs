//! `roadctx ingest`: fill a store from JSONL files, `.gz` files or stdin.

use std::io::IsTerminal;

use super::Rejections;

use roadctx::ingest::{
    ingest_path, IngestError, IngestOptions, IngestSummary, Progress, MAX_BATCH,
};
use roadctx::store::{Store, StoreConfig};

/// Ingest context records (one JSON object per line) into a store.
///
/// Valid lines of a file with some bad lines are kept and every bad line is reported as
/// `file:line: reason` (the first 100 of a run; then only counted); with `--strict` a file with
/// any bad line writes nothing. A file that cannot be read is reported and the next one read.
#[derive(clap::Args)]
pub struct Args {
    /// Store directory (created if missing).
    #[arg(long, default_value = "roadctx-data")]
    db: String,
    /// Input files (JSONL, optionally `.gz`); `-` reads stdin.
    #[arg(required = true)]
    files: Vec<String>,
    /// Reject a whole file if any of its lines is bad.
    #[arg(long)]
    strict: bool,
    /// Records per flushed batch (1 to 1000000).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=MAX_BATCH as u64))]
    batch: u64,
    /// Print `accepted N` on stdout after every flush (for supervisors and crash tests).
    #[arg(long)]
    acks: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let store = Store::open(&a.db, &StoreConfig::default())?;
    let opts = IngestOptions {
        batch: usize::try_from(a.batch).unwrap_or(MAX_BATCH),
        strict: a.strict,
    };
    let mut summary = IngestSummary::default();
    let show_bar = std::io::stderr().is_terminal() && !a.acks;
    let mut rejections = Rejections::default();
    let mut unreadable = 0u64;
    for file in &a.files {
        let len = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
        let bar = (show_bar && len > 8 << 20).then(|| {
            let b = indicatif::ProgressBar::new(len);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{msg} [{bar:40}] {bytes}/{total_bytes} {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b.set_message(file.clone());
            b
        });
        let acks = a.acks;
        let result = ingest_path(&store, file, &opts, &mut summary, &mut |p| match p {
            Progress::Rejected(r) => rejections.show(|| match &bar {
                Some(b) => b.suspend(|| eprintln!("{r}")),
                None => eprintln!("{r}"),
            }),
            Progress::Flushed {
                accepted,
                bytes_read,
            } => {
                if acks {
                    println!("accepted {accepted}");
                }
                if let Some(b) = &bar {
                    b.set_position(bytes_read);
                }
            }
            Progress::StrictRefused { source, bad_lines } => {
                eprintln!("{source}: refused (--strict): {bad_lines} bad line(s), nothing written from this file");
            }
        });
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        match result {
            Ok(()) => {}
            Err(e @ IngestError::Io { .. }) => {
                eprintln!("error: {e}");
                unreadable += 1;
            }
            Err(e) => return Err(e.into()),
        }
    }
    rejections.finish();
    if a.json {
        println!(
            "{}",
            serde_json::json!({"accepted": summary.accepted, "duplicates": summary.duplicates,
                "rejected": summary.rejected, "lines": summary.lines,
                "unreadable_files": unreadable, "db": a.db})
        );
    } else {
        let files = match unreadable {
            0 => String::new(),
            n => format!(", {n} file(s) not read to the end"),
        };
        eprintln!(
            "{} accepted ({} already stored), {} rejected{files}, into `{}`",
            summary.accepted, summary.duplicates, summary.rejected, a.db
        );
    }
    Ok(if summary.rejected > 0 || unreadable > 0 {
        1
    } else {
        0
    })
}
