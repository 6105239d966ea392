//! Thermal sensors: point readings (CSV of time and °C) and radiometric frames.
//!
//! Point CSV: a header row naming a time column (`time`, `time_s`, `t`, `timestamp`) and a
//! temperature column (`temp_c`, `temperature`, `celsius`, `c`); times are seconds (a number)
//! or RFC 3339 timestamps, which become seconds since the Unix epoch. Frames are either a CSV
//! matrix of °C (every row the same length) or a 16-bit grey PNG/TIFF whose raw value `v`
//! maps to °C as `v · scale + offset`. [`RadiometricScale::CENTIKELVIN`] (the default, as
//! FLIR Lepton TLinear and many radiometric exports) is `v/100 − 273.15`.

use std::path::Path;

use super::{read_text, Place, SensorError};

/// One point reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalReading {
    /// Time in seconds (Unix epoch when the file used timestamps).
    pub t_s: f64,
    /// Temperature in degrees Celsius.
    pub temp_c: f64,
}

/// A radiometric frame in °C, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalFrame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Temperatures in °C, row-major, `width × height` values.
    pub temp_c: Vec<f64>,
}

impl ThermalFrame {
    /// Minimum, mean and maximum temperature in °C.
    pub fn stats(&self) -> (f64, f64, f64) {
        let (mut lo, mut hi, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
        for &v in &self.temp_c {
            lo = lo.min(v);
            hi = hi.max(v);
            sum += v;
        }
        (lo, sum / self.temp_c.len().max(1) as f64, hi)
    }
}

/// Linear map from 16-bit raw counts to °C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadiometricScale {
    /// °C per count.
    pub scale: f64,
    /// °C at count 0.
    pub offset: f64,
}

impl RadiometricScale {
    /// Raw counts are centikelvin: °C = v/100 − 273.15.
    pub const CENTIKELVIN: RadiometricScale = RadiometricScale {
        scale: 0.01,
        offset: -273.15,
    };
}

impl Default for RadiometricScale {
    fn default() -> Self {
        Self::CENTIKELVIN
    }
}

const F: &str = "thermal csv";

/// Reads thermal point readings from a CSV file.
pub fn read_points(path: &Path) -> Result<Vec<ThermalReading>, SensorError> {
    parse_points(&read_text(path, F)?, path)
}

/// Parses thermal point CSV text; `path` is used in errors only.
pub fn parse_points(text: &str, path: &Path) -> Result<Vec<ThermalReading>, SensorError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((hl, header)) = lines.next() else {
        return Err(SensorError::malformed(
            F,
            path,
            Place::Line(1),
            "a header row",
            "",
        ));
    };
    let cols: Vec<String> = header
        .split(',')
        .map(|c| c.trim().to_ascii_lowercase())
        .collect();
    let find = |names: &[&str]| cols.iter().position(|c| names.contains(&c.as_str()));
    let it = find(&["time", "time_s", "t", "timestamp", "t_s"]);
    let ic = find(&[
        "temp_c",
        "temperature",
        "celsius",
        "c",
        "temp",
        "temperature_c",
    ]);
    let (Some(it), Some(ic)) = (it, ic) else {
        return Err(SensorError::malformed(
            F,
            path,
            Place::Line(hl + 1),
            "a header with a time column and a temperature column (`time,temp_c`)",
            header,
        ));
    };
    let mut out = Vec::new();
    for (i, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != cols.len() {
            return Err(SensorError::malformed(
                F,
                path,
                Place::Line(i + 1),
                format!("{} cells like the header", cols.len()),
                format!("{} cells", cells.len()),
            ));
        }
        let t_s = parse_time(cells[it]).ok_or_else(|| {
            SensorError::malformed(
                F,
                path,
                Place::Line(i + 1),
                "a time (seconds or RFC 3339)",
                cells[it],
            )
        })?;
        let temp_c = cells[ic]
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= -273.15)
            .ok_or_else(|| {
                SensorError::malformed(
                    F,
                    path,
                    Place::Line(i + 1),
                    "a temperature in °C",
                    cells[ic],
                )
            })?;
        out.push(ThermalReading { t_s, temp_c });
    }
    Ok(out)
}

/// Seconds from a number or an RFC 3339 timestamp.
pub fn parse_time(s: &str) -> Option<f64> {
    if let Ok(v) = s.parse::<f64>() {
        return v.is_finite().then_some(v);
    }
    let dt = chrono::DateTime::parse_from_rfc3339(s).ok()?;
    Some(dt.timestamp() as f64 + f64::from(dt.timestamp_subsec_nanos()) * 1e-9)
}

/// Reads a frame from a CSV matrix of °C.
pub fn read_frame_csv(path: &Path) -> Result<ThermalFrame, SensorError> {
    parse_frame_csv(&read_text(path, F)?, path)
}

/// Parses a CSV matrix of °C (comma, semicolon or whitespace separated).
pub fn parse_frame_csv(text: &str, path: &Path) -> Result<ThermalFrame, SensorError> {
    let mut width = 0usize;
    let mut temp_c = Vec::new();
    let mut height = 0usize;
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let row: Vec<&str> = line
            .split(|c: char| c == ',' || c == ';' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .collect();
        if height == 0 {
            width = row.len();
        } else if row.len() != width {
            return Err(SensorError::malformed(
                F,
                path,
                Place::Line(i + 1),
                format!("{width} values like the first row"),
                format!("{} values", row.len()),
            ));
        }
        for cell in row {
            let v = cell
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    SensorError::malformed(F, path, Place::Line(i + 1), "a temperature in °C", cell)
                })?;
            temp_c.push(v);
        }
        height += 1;
    }
    if height == 0 || width == 0 {
        return Err(SensorError::malformed(
            F,
            path,
            Place::File,
            "at least one row of temperatures",
            "",
        ));
    }
    Ok(ThermalFrame {
        width,
        height,
        temp_c,
    })
}

/// Reads a 16-bit grey PNG/TIFF radiometric frame with the given scale.
pub fn read_frame_image(path: &Path, scale: RadiometricScale) -> Result<ThermalFrame, SensorError> {
    let img = super::camera::read_image(path)?;
    let grey = match img {
        image::DynamicImage::ImageLuma16(g) => g,
        other => {
            return Err(SensorError::malformed(
                "thermal image",
                path,
                Place::File,
                "a 16-bit single-channel image",
                format!("{:?}", other.color()),
            ))
        }
    };
    let (w, h) = grey.dimensions();
    Ok(ThermalFrame {
        width: w as usize,
        height: h as usize,
        temp_c: grey
            .pixels()
            .map(|p| f64::from(p.0[0]) * scale.scale + scale.offset)
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_with_seconds_and_timestamps() {
        let t = "time,temp_c\n0.5,21.25\n2026-01-01T00:00:01+01:00,22\n";
        let r = parse_points(t, Path::new("t.csv")).unwrap();
        assert_eq!(
            r[0],
            ThermalReading {
                t_s: 0.5,
                temp_c: 21.25
            }
        );
        assert_eq!(r[1].t_s, 1_767_222_001.0);
        let e = parse_points("time,temp_c\n1,hot\n", Path::new("t.csv")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "thermal csv `t.csv`:2: expected a temperature in °C, found `hot`"
        );
        assert!(parse_points("a,b\n1,2\n", Path::new("t.csv")).is_err());
        assert!(parse_points("time,temp_c\n1,-300\n", Path::new("t.csv")).is_err());
    }

    #[test]
    fn frame_csv() {
        let f = parse_frame_csv("20,21,22\n23;24;25\n", Path::new("f.csv")).unwrap();
        assert_eq!((f.width, f.height), (3, 2));
        assert_eq!(f.stats(), (20.0, 22.5, 25.0));
        assert!(parse_frame_csv("1,2\n3\n", Path::new("f.csv")).is_err());
    }

    #[test]
    fn frame_png16_centikelvin() {
        let dir = std::env::temp_dir().join(format!("roadctx-thermal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.png");
        let img = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(2, 1, |x, _| {
            image::Luma([29315 + 100 * x as u16])
        });
        img.save(&p).unwrap();
        let f = read_frame_image(&p, RadiometricScale::default()).unwrap();
        assert!((f.temp_c[0] - 20.0).abs() < 1e-9 && (f.temp_c[1] - 21.0).abs() < 1e-9);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
