//! `roadctx site learn`: the lane map learned from the positions of moving objects (stored
//! history or record files), written as a site file a user can look at, edit and pass back
//! with `--site`.

use std::path::PathBuf;

use roadctx::ingest::open_source;
use roadctx::record::parse_time;
use roadctx::runtime::lane_learn::learn_site;
use roadctx::runtime::obj::{parse_obj, Interner};
use roadctx::runtime::{Frame, FrameContext, FrameReader};
use roadctx::store::{Query, Store, StoreConfig};

/// Site files.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Learn the lane map from stored history or record files and write it as GeoJSON.
    Learn(LearnArgs),
}

/// `roadctx site learn`.
#[derive(clap::Args)]
pub struct LearnArgs {
    /// Store to learn from (its history between `--from` and `--to`).
    #[arg(long)]
    db: Option<PathBuf>,
    /// First time of the history (RFC 3339, inclusive).
    #[arg(long)]
    from: Option<String>,
    /// End of the history (RFC 3339, exclusive).
    #[arg(long)]
    to: Option<String>,
    /// Output site file (GeoJSON); `-` for stdout.
    #[arg(short, long)]
    output: String,
    /// Record files (JSONL, `.gz`, `-` for stdin) to learn from, instead of a store.
    inputs: Vec<String>,
}

/// Runs `roadctx site`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.command {
        Command::Learn(a) => learn(a),
    }
}

fn learn(a: LearnArgs) -> anyhow::Result<i32> {
    let mut points: Vec<(f64, f64, f64, f64, u32)> = Vec::new();
    let mut syms = Interner::default();
    match (&a.db, a.inputs.is_empty()) {
        (Some(_), false) | (None, true) => {
            anyhow::bail!("give either `--db DIR` or record files to learn from")
        }
        (Some(db), true) => {
            if !db.join("segments").is_dir() {
                anyhow::bail!("`{}` is not a roadctx store", db.display());
            }
            let store = Store::open(db, &StoreConfig::default())?;
            let time = |t: &Option<String>| -> anyhow::Result<Option<i64>> {
                Ok(t.as_deref()
                    .map(parse_time)
                    .transpose()?
                    .map(|t| t.timestamp_micros()))
            };
            let q = Query {
                from_us: time(&a.from)?,
                to_us: time(&a.to)?,
                ..Query::default()
            };
            for rec in store.query(&q)? {
                let rec = rec?;
                let mut ctx = FrameContext::default();
                // records that name their lane are positions too: the map is their road's
                if let Ok(o) = parse_obj(rec.line(), &mut syms, &mut ctx) {
                    points.push((o.lat, o.lon, o.speed_mps, o.heading_deg, o.object.0));
                }
            }
            // Damaged blocks were skipped: named, and the map is learned from the rest.
            super::query::warn_damaged(
                "site learn",
                &db.display().to_string(),
                &store.damaged_blocks(),
            );
        }
        (None, false) => {
            let mut rejections = super::Rejections::default();
            for input in &a.inputs {
                let mut reader = FrameReader::new(open_source(input)?);
                let mut frame = Frame::default();
                while reader.next_frame(&mut syms, &mut frame)? {
                    points.extend(
                        frame
                            .objs
                            .iter()
                            .map(|o| (o.lat, o.lon, o.speed_mps, o.heading_deg, o.object.0)),
                    );
                }
                rejections.print(input, &reader.bad);
                rejections.count(reader.rejected - reader.bad.len() as u64);
            }
            rejections.finish();
        }
    }
    let n = points.len();
    let Some(site) = learn_site(points) else {
        anyhow::bail!(
            "no lanes found in {n} positions (lanes need moving objects: speed above 1 m/s with a heading, at least 20 per 30 m tile)"
        );
    };
    let text = serde_json::to_string_pretty(&site.to_geojson())?;
    if a.output == "-" {
        println!("{text}");
    } else {
        std::fs::write(&a.output, text + "\n")?;
    }
    eprintln!(
        "learned {} lanes ({} m wide) from {n} positions",
        site.lanes.len(),
        site.lanes.first().map_or(0.0, |l| l.width_m)
    );
    Ok(0)
}
