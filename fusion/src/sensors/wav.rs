//! WAV audio through `hound`: samples as f32 in [−1, 1], interleaved by channel.

use std::path::Path;

use super::SensorError;

/// Decoded audio.
#[derive(Debug, Clone, PartialEq)]
pub struct Audio {
    /// Sample rate in hertz.
    pub sample_rate_hz: u32,
    /// Number of channels.
    pub channels: u16,
    /// Interleaved samples scaled to [−1, 1].
    pub samples: Vec<f32>,
}

impl Audio {
    /// Duration in seconds.
    pub fn duration_s(&self) -> f64 {
        self.samples.len() as f64
            / f64::from(self.channels.max(1))
            / f64::from(self.sample_rate_hz.max(1))
    }
}

fn dec(path: &Path, e: hound::Error) -> SensorError {
    SensorError::Decode {
        format: "wav",
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Reads a WAV file (integer PCM 8–32 bit or float 32 bit). A float sample that is NaN or
/// infinite is an error naming the file and the first such sample's index.
pub fn read_wav(path: &Path) -> Result<Audio, SensorError> {
    let mut r = hound::WavReader::open(path).map_err(|e| dec(path, e))?;
    let spec = r.spec();
    if spec.sample_rate == 0 {
        return Err(super::SensorError::malformed(
            "wav",
            path,
            super::Place::Offset(24),
            "a sample rate above 0 Hz in the `fmt ` chunk",
            "0 Hz",
        ));
    }
    if spec.channels == 0 {
        return Err(super::SensorError::malformed(
            "wav",
            path,
            super::Place::Offset(22),
            "at least one channel in the `fmt ` chunk",
            "0 channels",
        ));
    }
    let samples = match spec.sample_format {
        hound::SampleFormat::Float => r
            .samples::<f32>()
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| dec(path, e))?,
        hound::SampleFormat::Int => {
            let full = 2f64.powi(i32::from(spec.bits_per_sample.clamp(1, 32)) - 1);
            r.samples::<i32>()
                .map(|s| s.map(|v| (f64::from(v) / full) as f32))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| dec(path, e))?
        }
    };
    // float WAV can hold NaN or ±inf, which no feature can use: refused, naming the first
    if let Some(i) = samples.iter().position(|v| !v.is_finite()) {
        let ch = usize::from(spec.channels);
        return Err(super::SensorError::malformed(
            "wav",
            path,
            super::Place::File,
            format!(
                "a finite value at sample {i} (0-based, interleaved: frame {}, channel {})",
                i / ch,
                i % ch
            ),
            samples[i].to_string(),
        ));
    }
    Ok(Audio {
        sample_rate_hz: spec.sample_rate,
        channels: spec.channels,
        samples,
    })
}
