//! `roadctx fuse image --method M A B -o F.png`: pixel-level fusion of a camera image with a
//! second modality (LiDAR depth/intensity, thermal, panchromatic).

use std::path::PathBuf;

use roadctx_fusion::image_fusion::{fuse, io, Method};

/// Fuse image A (colour or grey) with image B (reduced to grey) by one method.
///
/// Inputs of different sizes are resampled bilinearly onto the larger grid first. Methods:
/// `hybrid` (the paper's Eq. 18–20, our documented reading), `ihs`, `brovey`, `gs`
/// (Gram–Schmidt), `pca`, `subtractive` (our reading: `A_k + (B − mean_k A_k)`), `hpf`.
#[derive(clap::Args)]
pub struct Args {
    /// Fusion method.
    #[arg(long, default_value = "hybrid")]
    method: String,
    /// Image A: the camera image whose colours are kept.
    a: PathBuf,
    /// Image B: the second modality whose detail is injected.
    b: PathBuf,
    /// Output image (format from the extension, e.g. `.png`).
    #[arg(short = 'o', long)]
    output: PathBuf,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let method: Method = a.method.parse()?;
    let ia = io::load(&a.a)?;
    let ib = io::load(&a.b)?;
    let f = fuse(method, &ia, &ib)?;
    io::save(&f, &a.output)?;
    println!(
        "fused `{}` ({}x{}, {} bands) with `{}` ({}x{}) by {} into `{}` ({}x{})",
        a.a.display(),
        ia.width(),
        ia.height(),
        ia.band_count(),
        a.b.display(),
        ib.width(),
        ib.height(),
        method.name(),
        a.output.display(),
        f.width(),
        f.height()
    );
    Ok(0)
}
