//! Reading and writing fusion inputs and outputs (PNG, JPEG, TIFF through the `image` crate).
//! 8-bit images map to [0, 1] by `/255`, 16-bit ones (LiDAR depth PNGs) by `/65535`;
//! alpha is dropped. Output is 8-bit, `round(255·x)`.

use super::{FusionError, Raster};
use crate::metrics::Plane;
use image::DynamicImage;
use std::path::Path;

fn file_err(path: &Path, reason: impl ToString) -> FusionError {
    FusionError::File {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

/// Converts a decoded image into a raster: one band for grey images, three for colour.
pub fn from_dynamic(img: &DynamicImage, name: &str) -> Result<Raster, FusionError> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let grey = !img.color().has_color();
    let sixteen = matches!(
        img,
        DynamicImage::ImageLuma16(_)
            | DynamicImage::ImageLumaA16(_)
            | DynamicImage::ImageRgb16(_)
            | DynamicImage::ImageRgba16(_)
    );
    let bands = match (grey, sixteen) {
        (true, false) => vec![img
            .to_luma8()
            .into_raw()
            .into_iter()
            .map(|v| v as f64 / 255.0)
            .collect()],
        (true, true) => vec![img
            .to_luma16()
            .into_raw()
            .into_iter()
            .map(|v| v as f64 / 65535.0)
            .collect()],
        (false, false) => split(
            img.to_rgb8()
                .into_raw()
                .into_iter()
                .map(|v| v as f64 / 255.0),
            w * h,
        ),
        (false, true) => split(
            img.to_rgb16()
                .into_raw()
                .into_iter()
                .map(|v| v as f64 / 65535.0),
            w * h,
        ),
    };
    Raster::new(w, h, bands, name)
}

fn split(it: impl Iterator<Item = f64>, n: usize) -> Vec<Vec<f64>> {
    let mut bands = vec![
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    ];
    for (i, v) in it.enumerate() {
        bands[i % 3].push(v);
    }
    bands
}

/// Reads an image file into a raster.
pub fn load(path: &Path) -> Result<Raster, FusionError> {
    let img = crate::sensors::camera::read_image(path).map_err(|e| match e {
        crate::sensors::SensorError::Decode { message, .. } => file_err(path, message),
        other => file_err(path, other),
    })?;
    from_dynamic(&img, &path.display().to_string())
}

fn to_u8(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Writes a raster as an 8-bit grey (1 band) or RGB (3 bands) image; the format follows the
/// file extension.
pub fn save(r: &Raster, path: &Path) -> Result<(), FusionError> {
    let (w, h) = (r.width() as u32, r.height() as u32);
    let img = match r.band_count() {
        1 => DynamicImage::ImageLuma8(
            image::GrayImage::from_raw(w, h, r.band(0).iter().map(|&v| to_u8(v)).collect())
                .ok_or_else(|| file_err(path, "buffer size does not match the image size"))?,
        ),
        3 => {
            let mut buf = Vec::with_capacity(r.pixels() * 3);
            for p in 0..r.pixels() {
                for k in 0..3 {
                    buf.push(to_u8(r.band(k)[p]));
                }
            }
            DynamicImage::ImageRgb8(
                image::RgbImage::from_raw(w, h, buf)
                    .ok_or_else(|| file_err(path, "buffer size does not match the image size"))?,
            )
        }
        n => {
            return Err(file_err(
                path,
                format!("cannot write {n} bands; expected 1 or 3"),
            ))
        }
    };
    img.save(path).map_err(|e| file_err(path, e))
}

/// The 0..255 grey plane a metric sees: BT.601 luma for colour, times 255.
pub fn metric_plane(r: &Raster) -> Plane {
    let g = r.to_grey();
    Plane::from_fn(r.width(), r.height(), |y, x| g[y * r.width() + x] * 255.0)
}
