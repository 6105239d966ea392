//! Sensor readers: one module per file format that sensors and datasets really produce.
//!
//! Each reader turns bytes into our own types and reports a [`SensorError`] that names the
//! file, the line or byte offset, and what was expected there. Outside input never panics.
//! Readers know nothing of alignment or fusion; [`crate::align`] and the `data` stages do.

pub mod camera;
pub mod kitti;
pub mod lidar;
pub mod lzf;
pub mod nmea;
pub mod radar;
pub mod thermal;
pub mod wav;

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a file something went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Place {
    /// A 1-based line number (text formats).
    Line(usize),
    /// A 0-based byte offset (binary formats).
    Offset(u64),
    /// The file as a whole.
    File,
}

impl fmt::Display for Place {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Place::Line(n) => write!(f, ":{n}"),
            Place::Offset(o) => write!(f, " at byte {o}"),
            Place::File => Ok(()),
        }
    }
}

/// An error from any sensor reader: the format, the file, the place and what was expected.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SensorError {
    /// The file could not be read.
    #[error("cannot read `{}`", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The content is not what the format requires.
    #[error("{format} `{}`{place}: expected {expected}, found {found}", path.display())]
    Malformed {
        /// Which reader (`nmea`, `pcd`, `kitti calibration`, …).
        format: &'static str,
        /// The file (or `<memory>` for in-memory input).
        path: PathBuf,
        /// Line or offset.
        place: Place,
        /// What the format requires there.
        expected: String,
        /// What was there instead (shortened).
        found: String,
    },
    /// A decoder library (image, wav) refused the file.
    #[error("{format} `{}`: {message}", path.display())]
    Decode {
        /// Which reader.
        format: &'static str,
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
}

impl SensorError {
    /// Builds a [`SensorError::Malformed`]; `found` is shortened to 40 characters.
    pub fn malformed(
        format: &'static str,
        path: &Path,
        place: Place,
        expected: impl Into<String>,
        found: impl AsRef<str>,
    ) -> Self {
        SensorError::Malformed {
            format,
            path: path.to_path_buf(),
            place,
            expected: expected.into(),
            found: shorten(found.as_ref()),
        }
    }

    /// Builds a [`SensorError::Io`].
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        SensorError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Shortens user input for an error message, quoting nothing and keeping char boundaries.
pub(crate) fn shorten(s: &str) -> String {
    let s = s.trim_end_matches(['\r', '\n']);
    if s.is_empty() {
        return "nothing".to_string();
    }
    let mut out: String = s.chars().take(40).collect();
    if s.chars().count() > 40 {
        out.push('…');
    }
    format!("`{out}`")
}

/// Reads a whole file, mapping the error to [`SensorError::Io`].
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, SensorError> {
    std::fs::read(path).map_err(|e| SensorError::io(path, e))
}

/// Reads a whole text file; invalid UTF-8 is reported with its byte offset.
pub(crate) fn read_text(path: &Path, format: &'static str) -> Result<String, SensorError> {
    let bytes = read_bytes(path)?;
    String::from_utf8(bytes).map_err(|e| {
        let off = e.utf8_error().valid_up_to() as u64;
        SensorError::malformed(
            format,
            path,
            Place::Offset(off),
            "UTF-8 text",
            "invalid bytes",
        )
    })
}

/// What kind of file a path holds, by extension and, where needed, by content.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FileKind {
    /// NMEA 0183 log (`.nmea`, `.log`, or text starting with `$`).
    Nmea,
    /// Thermal point readings CSV (`time`, `°C` columns).
    ThermalPoints,
    /// Thermal frame as a CSV matrix of °C.
    ThermalFrameCsv,
    /// Camera image (PNG/JPEG) or 16-bit radiometric frame (PNG/TIFF).
    Image,
    /// KITTI velodyne `.bin`.
    KittiBin,
    /// PCD point cloud.
    Pcd,
    /// KITTI calibration text.
    KittiCalib,
    /// KITTI `label_2` objects.
    KittiLabel,
    /// WAV audio.
    Wav,
    /// Not recognised.
    Unknown,
}

/// Detects a file's kind from its extension and its first bytes.
pub fn detect_kind(path: &Path, head: &[u8]) -> FileKind {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    let text = String::from_utf8_lossy(&head[..head.len().min(512)]);
    match ext.as_str() {
        "nmea" => return FileKind::Nmea,
        "bin" => return FileKind::KittiBin,
        "pcd" => return FileKind::Pcd,
        "wav" => return FileKind::Wav,
        "label" => return FileKind::KittiLabel,
        "png" | "jpg" | "jpeg" | "tif" | "tiff" => return FileKind::Image,
        _ => {}
    }
    if head.starts_with(b"RIFF") {
        return FileKind::Wav;
    }
    if text.starts_with("# .PCD") || text.starts_with("VERSION") {
        return FileKind::Pcd;
    }
    let first = text
        .lines()
        .find(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .unwrap_or("");
    if first.starts_with('$') || first.starts_with('!') {
        return FileKind::Nmea;
    }
    if first.starts_with("P0:") || first.starts_with("P2:") || first.starts_with("R0_rect") {
        return FileKind::KittiCalib;
    }
    if let Some(word) = first.split_whitespace().next() {
        // a label line of the wrong length is still a label line: its reader says so
        if kitti::OBJECT_TYPES.contains(&word) && first.split_whitespace().count() >= 8 {
            return FileKind::KittiLabel;
        }
    }
    if ext == "csv" {
        let lower = first.to_ascii_lowercase();
        if lower.contains("time") {
            return FileKind::ThermalPoints;
        }
        return FileKind::ThermalFrameCsv;
    }
    if ext == "txt" && first.split_whitespace().count() >= 15 {
        return FileKind::KittiLabel;
    }
    if ext == "log" {
        return FileKind::Nmea;
    }
    FileKind::Unknown
}
