//! `roadctx synth --context rain --frames N --seed S -o DIR`: renders a labelled multi-sensor
//! scene (layout in `docs/scene-layout.md`).

use anyhow::Context as _;
use roadctx_fusion::synth::{write_scene, Context, SceneSpec};
use std::path::PathBuf;

/// Render a synthetic multi-sensor scene.
#[derive(clap::Args)]
pub struct Args {
    /// Context(s), comma-separated, split evenly over the frames in order
    /// (clear, rain, fog, snow, night, urban), or `all` for the six in turn.
    #[arg(long, default_value = "clear")]
    pub context: String,
    /// Number of frames (10 Hz).
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Image scale against KITTI's 1242×375 (LiDAR azimuth steps scale too).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// A siren in the audio from this frame on.
    #[arg(long)]
    pub siren_from: Option<usize>,
    /// JSONL track file (`t_s`, `id`, `class`, `x_m`, `y_m` in the sensor frame) instead of
    /// the built-in traffic.
    #[arg(long)]
    pub tracks: Option<PathBuf>,
    /// Output folder.
    #[arg(short = 'o', long)]
    pub out: PathBuf,
}

/// Parses `--context`.
pub fn parse_contexts(s: &str) -> anyhow::Result<Vec<Context>> {
    if s.trim() == "all" {
        return Ok(Context::ALL.to_vec());
    }
    s.split(',')
        .map(|c| c.parse::<Context>().map_err(anyhow::Error::from))
        .collect()
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let spec = SceneSpec {
        contexts: parse_contexts(&a.context)?,
        frames: a.frames,
        seed: a.seed,
        scale: a.scale,
        siren_from_frame: a.siren_from,
        tracks: a.tracks,
    };
    let m = write_scene(&spec, &a.out)
        .with_context(|| format!("rendering the scene into `{}`", a.out.display()))?;
    let objects: usize = m.frames.iter().map(|f| f.objects).sum();
    println!(
        "wrote {} frames ({}×{} px, {} labelled objects) to {}",
        m.frames.len(),
        m.image_size[0],
        m.image_size[1],
        objects,
        a.out.display()
    );
    Ok(0)
}
