//! `roadctx fuse audio A.wav B.wav … -o F.wav`: quality-weighted fusion of microphones.

use std::path::PathBuf;

use roadctx_fusion::audio::io;
use roadctx_fusion::audio::quality::{detect_siren, fuse_channels, QualityLimits};

/// Fuse synchronised recordings (every channel of every file) into one mono WAV.
///
/// Each channel is measured (SNR, clipping, dropouts); distorted ones are rejected and the
/// rest averaged with weights proportional to their linear SNR. Prints the per-channel
/// report and the siren signal of the fused sound.
#[derive(clap::Args)]
pub struct Args {
    /// Input WAV files (all at one sample rate).
    #[arg(required = true, num_args = 1..)]
    inputs: Vec<PathBuf>,
    /// Output WAV file (16-bit mono).
    #[arg(short = 'o', long)]
    output: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let mut chans = Vec::new();
    let mut names = Vec::new();
    for p in &a.inputs {
        let c = io::load(p)?;
        for (i, x) in c.channels.into_iter().enumerate() {
            names.push(format!("{}#{i}", p.display()));
            chans.push((c.sample_rate_hz, x));
        }
    }
    let fused = fuse_channels(&chans, &QualityLimits::default())?;
    io::save_mono(&a.output, fused.sample_rate_hz, &fused.samples)?;
    let siren = detect_siren(&fused.samples, fused.sample_rate_hz).ok();
    if a.json {
        let out = serde_json::json!({ "inputs": names, "fusion": fused, "siren": siren, "output": a.output.display().to_string() });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for (c, n) in fused.channels.iter().zip(&names) {
            println!(
                "{n}: snr {:.1} dB, clipped {:.2}%, dropouts {:.2}%, weight {:.3}{}",
                c.snr_db,
                100.0 * c.clipped_fraction,
                100.0 * c.dropout_fraction,
                c.weight,
                if c.accepted {
                    String::new()
                } else {
                    format!(", rejected: {}", c.reasons.join(", "))
                }
            );
        }
        if let Some(s) = siren {
            println!(
                "siren present {} (confidence {:.2})",
                s.present, s.confidence
            );
        }
        println!(
            "wrote `{}` ({} samples at {} Hz)",
            a.output.display(),
            fused.samples.len(),
            fused.sample_rate_hz
        );
    }
    Ok(0)
}
