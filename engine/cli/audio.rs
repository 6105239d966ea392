//! `roadctx audio features FILE.wav`: energy, dominant frequency, MFCC summary, siren signal,
//! channel quality, and optional scalogram/spectrogram PNGs.

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use roadctx_fusion::audio::cwt::cwt_morl;
use roadctx_fusion::audio::mfcc::{LibrosaMfcc, PsfMfcc};
use roadctx_fusion::audio::quality::{channel_quality, detect_siren, QualityLimits};
use roadctx_fusion::audio::spectrum::{dominant_frequency_hz, energy, power_spectrogram};
use roadctx_fusion::audio::{io, plot};
use serde_json::json;

/// Audio features of sensor recordings.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: AudioCommand,
}

/// What to compute.
#[derive(Subcommand)]
pub enum AudioCommand {
    /// Energy, dominant frequency, MFCC (mean per coefficient), siren signal, quality.
    Features(FeaturesArgs),
}

/// MFCC convention.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum MfccMode {
    /// librosa `feature.mfcc` defaults (Slaney mel, dB, 20 coefficients).
    Librosa,
    /// python_speech_features `mfcc` defaults (HTK mel, log, 13 cepstra, lifter 22).
    Psf,
}

/// Output format.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// Aligned text.
    Table,
    /// JSON.
    Json,
}

/// Features of every channel of one WAV file.
#[derive(clap::Args)]
pub struct FeaturesArgs {
    /// The WAV file.
    file: PathBuf,
    /// MFCC convention.
    #[arg(long, value_enum, default_value_t = MfccMode::Librosa)]
    mfcc: MfccMode,
    /// Also write a Morlet scalogram PNG of channel 0 (32 scales, 2^(k/4) for k = 0..31 from 2).
    #[arg(long)]
    scalogram: Option<PathBuf>,
    /// Also write a spectrogram PNG of channel 0 (1024-point Hann, hop 256).
    #[arg(long)]
    spectrogram: Option<PathBuf>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    format: Format,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.command {
        AudioCommand::Features(f) => features(f),
    }
}

fn features(a: FeaturesArgs) -> anyhow::Result<i32> {
    let c = io::load(&a.file)?;
    let sr = c.sample_rate_hz;
    let mut chans = Vec::new();
    for (i, x) in c.channels.iter().enumerate() {
        let mfcc = match a.mfcc {
            MfccMode::Librosa => LibrosaMfcc {
                sample_rate_hz: f64::from(sr),
                ..LibrosaMfcc::default()
            }
            .compute(x)?,
            MfccMode::Psf => PsfMfcc {
                sample_rate_hz: f64::from(sr),
                ..PsfMfcc::default()
            }
            .compute(x)?,
        };
        let n = mfcc.len().max(1) as f64;
        let k = mfcc.first().map_or(0, Vec::len);
        let mean: Vec<f64> = (0..k)
            .map(|j| mfcc.iter().map(|f| f[j]).sum::<f64>() / n)
            .collect();
        let siren = detect_siren(x, sr).ok();
        chans.push(json!({
            "channel": i,
            "samples": x.len(),
            "energy": energy(x),
            "dominant_frequency_hz": dominant_frequency_hz(x, f64::from(sr)).ok(),
            "mfcc_frames": mfcc.len(),
            "mfcc_mean": mean,
            "siren": siren,
            "quality": channel_quality(x, sr, i, &QualityLimits::default()),
        }));
    }
    if let Some(x) = c.channels.first() {
        if let Some(p) = &a.scalogram {
            let scales: Vec<f64> = (0..32).map(|k| 2f64 * 2f64.powf(k as f64 / 4.0)).collect();
            let w = cwt_morl(x, &scales, 1.0 / f64::from(sr))?;
            plot::scalogram(&w.coefs, 800, 256)
                .save(p)
                .with_context(|| format!("cannot write `{}`", p.display()))?;
        }
        if let Some(p) = &a.spectrogram {
            let s = power_spectrogram(x, 1024, 256)?;
            plot::spectrogram(&s, 800, 256)
                .save(p)
                .with_context(|| format!("cannot write `{}`", p.display()))?;
        }
    }
    let out = json!({
        "file": a.file.display().to_string(),
        "sample_rate_hz": sr,
        "mfcc_mode": match a.mfcc { MfccMode::Librosa => "librosa", MfccMode::Psf => "python_speech_features" },
        "channels": chans,
    });
    match a.format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&out)?),
        Format::Table => {
            println!(
                "{}: {} Hz, {} channel(s)",
                a.file.display(),
                sr,
                c.channels.len()
            );
            for ch in out["channels"].as_array().into_iter().flatten() {
                println!(
                    "channel {}: energy {:.4}, dominant {} Hz, snr {:.1} dB, accepted {}, siren {} (confidence {:.2})",
                    ch["channel"],
                    ch["energy"].as_f64().unwrap_or(0.0),
                    ch["dominant_frequency_hz"],
                    ch["quality"]["snr_db"].as_f64().unwrap_or(0.0),
                    ch["quality"]["accepted"],
                    ch["siren"]["present"],
                    ch["siren"]["confidence"].as_f64().unwrap_or(0.0),
                );
            }
        }
    }
    Ok(0)
}
