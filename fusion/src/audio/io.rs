//! WAV in and out. Reading goes through the crate's one WAV reader
//! ([`crate::sensors::wav::read_wav`]) and splits the interleaved samples into channels;
//! writing is 16-bit PCM through `hound`.

use super::AudioError;
use crate::sensors::wav::read_wav;
use std::path::Path;

/// A decoded file: sample rate and one `f64` vector per channel, in [−1, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct Channels {
    /// Sample rate, Hz.
    pub sample_rate_hz: u32,
    /// `channels[c][t]`.
    pub channels: Vec<Vec<f64>>,
}

/// Reads a WAV file into channels.
pub fn load(path: &Path) -> Result<Channels, AudioError> {
    let a = read_wav(path)?;
    let c = usize::from(a.channels.max(1));
    let mut channels = vec![Vec::with_capacity(a.samples.len() / c); c];
    for (i, v) in a.samples.iter().enumerate() {
        channels[i % c].push(f64::from(*v));
    }
    Ok(Channels {
        sample_rate_hz: a.sample_rate_hz,
        channels,
    })
}

/// Writes one channel as 16-bit PCM (values clipped to [−1, 1], scaled by 32767).
pub fn save_mono(path: &Path, sample_rate_hz: u32, x: &[f64]) -> Result<(), AudioError> {
    let err = |e: hound::Error| AudioError::File {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: sample_rate_hz,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).map_err(err)?;
    for v in x {
        w.write_sample((v.clamp(-1.0, 1.0) * 32767.0).round() as i16)
            .map_err(err)?;
    }
    w.finalize().map_err(err)
}
