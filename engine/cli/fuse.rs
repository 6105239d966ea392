//! `roadctx fuse`: one data-level fusion capability on files; one subcommand per kind.

use clap::Subcommand;

use super::fuse_records;
use super::{fuse_audio, fuse_boxes, fuse_image};

/// Fuse sensor data from files.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: FuseCommand,
}

/// The kinds of fusion.
#[derive(Subcommand)]
pub enum FuseCommand {
    /// Fuse two record tables (CSV) by Algorithm 1: align, normalise, match, union.
    Records(fuse_records::Args),
    /// Fuse a camera image with a second modality (hybrid, ihs, brovey, gs, pca, subtractive, hpf).
    Image(fuse_image::Args),
    /// Fuse microphones: reject distorted channels, SNR-weighted mean.
    Audio(fuse_audio::Args),
    /// Fuse the boxes of several detectors (JSON): IoU, NMS, Soft-NMS, WBF.
    Boxes(fuse_boxes::Args),
}

/// Runs the chosen fusion.
pub fn run(a: Args) -> anyhow::Result<i32> {
    match a.command {
        FuseCommand::Records(r) => fuse_records::run(r),
        FuseCommand::Image(r) => fuse_image::run(r),
        FuseCommand::Audio(r) => fuse_audio::run(r),
        FuseCommand::Boxes(r) => fuse_boxes::run(r),
    }
}
