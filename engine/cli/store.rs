//! `roadctx store verify|repair --db DIR`: check a store on disk, rebuild its index from
//! its segment files (see `roadctx::store::repair`).

use std::path::PathBuf;

use roadctx::store::repair::{repair, verify};

/// Check or mend a store on disk.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Read every segment file and the index, check every block's checksum and that the
    /// index and the segments agree; exit 0 when clean, 1 when anything is damaged.
    Verify(DbArgs),
    /// Rebuild the index from the segment files; damaged blocks, torn segment tails and the
    /// old index are kept in `DIR/quarantine/` (nothing is deleted).
    Repair(DbArgs),
}

/// The store a `store` verb works on.
#[derive(clap::Args)]
pub struct DbArgs {
    /// Store directory (not open in another process).
    #[arg(long)]
    db: PathBuf,
}

/// Runs `roadctx store`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.command {
        Command::Verify(a) => {
            let r = verify(&a.db)?;
            for p in &r.problems {
                println!("damaged: {p}");
            }
            let mut unindexed = if r.quarantined > 0 {
                format!(", {} span(s) taken out by a repair", r.quarantined)
            } else {
                String::new()
            };
            unindexed += &if r.unindexed > 0 {
                format!(
                    ", {} block(s) past the index's position (indexed at the next open)",
                    r.unindexed
                )
            } else {
                String::new()
            };
            println!(
                "{} segment file(s), {} indexed block(s), {} records{unindexed}: {}",
                r.segments,
                r.blocks,
                r.records,
                if r.is_clean() {
                    "clean".to_string()
                } else {
                    format!(
                        "{} problem(s); `roadctx store repair --db {}` takes them out of the index",
                        r.problems.len(),
                        a.db.display()
                    )
                }
            );
            Ok(if r.is_clean() { 0 } else { 1 })
        }
        Command::Repair(a) => {
            let r = repair(&a.db)?;
            if let Some(why) = &r.old_index_lost {
                eprintln!("roadctx store repair: {why}: rebuilt from the segment files, its events are lost");
            }
            for f in &r.quarantined {
                println!("kept in quarantine: {}", f.display());
            }
            println!(
                "index rebuilt: {} block(s), {} records, {} event(s) kept; {} damaged span(s) and {} bytes of torn tails taken out",
                r.blocks, r.records, r.events, r.damaged, r.torn_bytes
            );
            Ok(0)
        }
    }
}
