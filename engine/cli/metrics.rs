//! `roadctx metrics image`: image-fusion quality metrics of one fused image, or of every
//! fusion method on one pair (`--compare-all`, the paper's Table 8 layout and a bar chart).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Subcommand;
use roadctx_fusion::image_fusion::compare::{
    bar_chart, compare_all, table, COLUMNS, METRIC_COLOURS,
};
use roadctx_fusion::image_fusion::{io, resize_bilinear};
use roadctx_fusion::metrics::{MetricReport, Plane};

/// Quality metrics of fused data.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: MetricsCommand,
}

/// What to measure.
#[derive(Subcommand)]
pub enum MetricsCommand {
    /// Image-fusion metrics: SD, AG, SF, PSNR (standard and VIFB), CC, EN, MI, SSIM.
    Image(ImageArgs),
}

/// Output format.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// Aligned text.
    Table,
    /// JSON (undefined values are `null`, with a note).
    Json,
}

/// Score a fused image against its sources, or compare every method on a pair.
///
/// Metrics use 0..255 grey planes: a colour image becomes 8-bit grey as MATLAB's `rgb2gray`
/// makes it (weighted sum rounded to the nearest level), so a grey image stored as RGB scores
/// as the same image stored as grey. SD, AG, SF, EN, MI and SSIM follow VIFB
/// (`PSNR_vifb_dB` is VIFB's non-standard PSNR; `PSNR_std_dB` is `10·log10(255²/MSE)`);
/// CC is the mean Pearson correlation with both sources. Sources of another size are
/// resampled bilinearly onto the fused image's grid.
#[derive(clap::Args)]
pub struct ImageArgs {
    /// The fused image.
    #[arg(long, required_unless_present = "compare_all")]
    fused: Option<PathBuf>,
    /// Source image A.
    #[arg(long)]
    a: Option<PathBuf>,
    /// Source image B.
    #[arg(long)]
    b: Option<PathBuf>,
    /// Fuse A and B (positional) with every method and print one row per method.
    #[arg(long, num_args = 2, value_names = ["A", "B"], conflicts_with_all = ["fused", "a", "b"])]
    compare_all: Option<Vec<PathBuf>>,
    /// Where `--compare-all` writes its bar chart.
    #[arg(long, default_value = "fusion_metrics.png")]
    plot: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.command {
        MetricsCommand::Image(i) => image(i),
    }
}

fn plane_on(path: &Path, w: usize, h: usize) -> anyhow::Result<Plane> {
    let r = io::load(path)?;
    let p = io::metric_plane(&r);
    if r.width() == w && r.height() == h {
        return Ok(p);
    }
    let data = resize_bilinear(p.data(), r.width(), r.height(), w, h);
    Ok(Plane::new(w, h, data)?)
}

fn image(a: ImageArgs) -> anyhow::Result<i32> {
    if let Some(pair) = &a.compare_all {
        let (pa, pb) = (&pair[0], &pair[1]);
        let rows = compare_all(&io::load(pa)?, &io::load(pb)?)?;
        let img = bar_chart(&rows, 900, 360);
        img.save(&a.plot)
            .with_context(|| format!("cannot write `{}`", a.plot.display()))?;
        match a.format {
            Format::Json => println!("{}", serde_json::to_string_pretty(&rows)?),
            Format::Table => {
                print!("{}", table(&rows));
                let legend: Vec<String> = COLUMNS
                    .iter()
                    .zip(METRIC_COLOURS)
                    .map(|((m, _), c)| format!("{m} #{:02x}{:02x}{:02x}", c[0], c[1], c[2]))
                    .collect();
                println!(
                    "bar chart `{}`: one group per method, bars {}",
                    a.plot.display(),
                    legend.join(", ")
                );
            }
        }
        return Ok(0);
    }
    let (Some(fused), Some(pa), Some(pb)) = (&a.fused, &a.a, &a.b) else {
        bail!("`metrics image` needs `--fused F --a A --b B`, or `--compare-all A B`");
    };
    let f = io::load(fused)?;
    let pf = io::metric_plane(&f);
    let (w, h) = (f.width(), f.height());
    let rep = MetricReport::compute(&plane_on(pa, w, h)?, &plane_on(pb, w, h)?, &pf)?;
    match a.format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&rep)?),
        Format::Table => {
            let v = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.6}"));
            println!("SD            {}", v(rep.sd));
            println!("AG (VIFB)     {}", v(rep.ag_vifb));
            println!("SF (VIFB)     {}", v(rep.sf_vifb));
            println!("PSNR std dB   {}", v(rep.psnr_standard_db));
            println!("PSNR VIFB dB  {}", v(rep.psnr_vifb_db));
            println!("CC            {}", v(rep.cc));
            println!("EN bits       {}", v(rep.en_bits));
            println!("MI nats       {}", v(rep.mi_nats));
            println!("SSIM (A+B)    {}", v(rep.ssim_gaussian));
            for n in &rep.notes {
                println!("note: {n}");
            }
        }
    }
    Ok(0)
}
