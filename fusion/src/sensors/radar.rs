//! Polar radar images (RADIATE Navtech style): a grey PNG with one row per azimuth and one
//! column per range cell. Conversion to a Cartesian bird's-eye image is in
//! [`crate::geometry::radar_polar_to_bev`].

use std::path::Path;

use super::{Place, SensorError};

/// A polar radar scan.
#[derive(Debug, Clone, PartialEq)]
pub struct PolarScan {
    /// Number of azimuth rows (RADIATE: 400 over 360°).
    pub azimuths: usize,
    /// Number of range cells per row (RADIATE: 576).
    pub range_cells: usize,
    /// Power in [0, 1], row-major `azimuths × range_cells`.
    pub power: Vec<f32>,
    /// Range resolution in metres per cell (RADIATE: 0.175).
    pub range_resolution_m: f64,
}

/// Reads a polar radar PNG (8- or 16-bit grey); row i is azimuth i·360°/rows clockwise from
/// the sensor's forward axis.
pub fn read_polar(path: &Path, range_resolution_m: f64) -> Result<PolarScan, SensorError> {
    let img = super::camera::read_image(path)?;
    if !(range_resolution_m.is_finite() && range_resolution_m > 0.0) {
        return Err(SensorError::malformed(
            "radar",
            path,
            Place::File,
            "a positive range resolution",
            range_resolution_m.to_string(),
        ));
    }
    let g = img.to_luma32f();
    let (w, h) = g.dimensions();
    if w == 0 || h == 0 {
        return Err(SensorError::malformed(
            "radar",
            path,
            Place::File,
            "a non-empty image",
            "0 pixels",
        ));
    }
    Ok(PolarScan {
        azimuths: h as usize,
        range_cells: w as usize,
        power: g.into_raw(),
        range_resolution_m,
    })
}
