//! `roadctx sumo`: traffic from the SUMO simulator. `site` writes a network's lanes as a
//! site file; `fcd` turns floating-car data into records ([`roadctx::sumo`]).

use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use roadctx::record::parse_time;
use roadctx::sumo::{fcd_records, net_location, net_site, FcdOptions};

/// Traffic from SUMO.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Write a network's lanes (`NET.net.xml`, geo-referenced) as a site file: centre lines
    /// in WGS84 in the direction of travel, widths, successors across junctions, allowed
    /// classes.
    Site(SiteArgs),
    /// Turn floating-car data (`sumo --fcd-output`) into record lines.
    Fcd(FcdArgs),
}

/// `roadctx sumo site`.
#[derive(clap::Args)]
pub struct SiteArgs {
    /// The network (`.net.xml`, from netconvert with a UTM projection).
    net: PathBuf,
    /// Output site file (GeoJSON); `-` for stdout.
    #[arg(short, long)]
    output: String,
}

/// `roadctx sumo fcd`.
#[derive(clap::Args)]
pub struct FcdArgs {
    /// The FCD file (`sumo --fcd-output FILE`).
    fcd: PathBuf,
    /// Output record file (JSONL); `-` for stdout.
    #[arg(short, long)]
    output: String,
    /// The network the simulation ran on: turns positions in network coordinates into WGS84,
    /// and headings from the network's grid north to true north. Default: the `net-file`
    /// SUMO's options at the top of the FCD name, when that file is there.
    #[arg(long)]
    net: Option<PathBuf>,
    /// The positions are WGS84 (`--fcd-output.geo`); by default, what SUMO's options at the
    /// top of the file say.
    #[arg(long)]
    geo: bool,
    /// Also SUMO's own lane fields (`lane`, `lane_index`, `lateral_offset_m`: the FCD needs
    /// `--fcd-output.attributes ...,lane,posLat`), as a tracker with an HD map gives them.
    #[arg(long)]
    lanes: bool,
    /// The time of simulation second 0 (RFC 3339).
    #[arg(long, default_value = "2026-01-15T08:00:00Z")]
    start: String,
}

/// Runs `roadctx sumo`.
pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.command {
        Command::Site(a) => site(a),
        Command::Fcd(a) => fcd(a),
    }
}

fn open(path: &Path) -> anyhow::Result<BufReader<std::fs::File>> {
    let f = std::fs::File::open(path)
        .map_err(|e| anyhow::anyhow!("cannot read `{}`: {e}", path.display()))?;
    Ok(BufReader::with_capacity(1 << 16, f))
}

/// The `net-file` of the options SUMO writes at the top of its outputs, when that file is
/// there (relative to the FCD's folder, else to the current one).
fn named_net(fcd: &Path) -> Option<PathBuf> {
    use std::io::Read;
    let mut head = Vec::new();
    std::fs::File::open(fcd)
        .ok()?
        .take(64 << 10)
        .read_to_end(&mut head)
        .ok()?;
    let head = String::from_utf8_lossy(&head);
    // the options come in a comment before the first element
    let options = &head[..head.find("<fcd-export").unwrap_or(head.len())];
    let at = options.find("<net-file value=\"")? + "<net-file value=\"".len();
    let name = options[at..].split('"').next()?.trim();
    let name = Path::new(name);
    let beside = fcd.parent().map(|d| d.join(name)).filter(|p| p.is_file());
    beside.or_else(|| Some(name.to_path_buf()).filter(|p| p.is_file()))
}

fn output(path: &str) -> anyhow::Result<Box<dyn Write>> {
    Ok(match path {
        "-" => Box::new(BufWriter::new(std::io::stdout().lock())),
        p => Box::new(BufWriter::new(
            std::fs::File::create(p).map_err(|e| anyhow::anyhow!("cannot write `{p}`: {e}"))?,
        )),
    })
}

fn site(a: SiteArgs) -> anyhow::Result<i32> {
    let site = net_site(open(&a.net)?).map_err(|e| anyhow::anyhow!("{}: {e}", a.net.display()))?;
    let lanes = site["features"].as_array().map_or(0, Vec::len);
    let mut out = output(&a.output)?;
    serde_json::to_writer_pretty(&mut out, &site)?;
    writeln!(out)?;
    out.flush()?;
    eprintln!("{}: {lanes} lanes", a.output);
    Ok(0)
}

fn fcd(a: FcdArgs) -> anyhow::Result<i32> {
    let start_us = parse_time(&a.start)
        .map_err(|e| anyhow::anyhow!("`--start {}`: {e}", a.start))?
        .timestamp_micros();
    // the network given, else the one SUMO's options at the top of the FCD name, when it is
    // there (relative to the FCD's folder, as `sumo` is usually run there)
    let net = a.net.clone().or_else(|| named_net(&a.fcd));
    let location = match &net {
        Some(net) => {
            Some(net_location(open(net)?).map_err(|e| anyhow::anyhow!("{}: {e}", net.display()))?)
        }
        None => None,
    };
    if let (None, Some(net)) = (&a.net, &net) {
        eprintln!(
            "{}: the network `{}` named in its header",
            a.fcd.display(),
            net.display()
        );
    }
    let opts = FcdOptions {
        start_us,
        lanes: a.lanes,
        location,
        geo: a.geo.then_some(true),
    };
    // a file is written beside its name and renamed when whole: a malformed FCD leaves no
    // half a record file that looks like a whole one
    let part = (a.output != "-").then(|| format!("{}.part", a.output));
    let mut out = output(part.as_deref().unwrap_or("-"))?;
    let written = fcd_records(open(&a.fcd)?, &mut out, &opts)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.fcd.display()))
        .and_then(|st| out.flush().map(|()| st).map_err(anyhow::Error::from));
    drop(out);
    let st = match (written, &part) {
        (Ok(st), Some(p)) => {
            std::fs::rename(p, &a.output)
                .map_err(|e| anyhow::anyhow!("cannot write `{}`: {e}", a.output))?;
            st
        }
        (Ok(st), None) => st,
        (Err(e), p) => {
            if let Some(p) = p {
                let _ = std::fs::remove_file(p);
            }
            return Err(e);
        }
    };
    let north = match location.and_then(|l| l.utm) {
        Some(_) => "true north",
        None => "the network's grid north (give --net to turn them to true north)",
    };
    eprintln!(
        "{}: {} records in {} time steps; headings from {north}",
        a.output, st.records, st.steps
    );
    Ok(0)
}
