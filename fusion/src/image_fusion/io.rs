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

/// MATLAB `rgb2gray`'s weights of R, G and B (the first row of the inverse of the NTSC
/// matrix; BT.601's 0.299, 0.587, 0.114 to three digits).
pub const RGB2GRAY: [f64; 3] = [
    0.298_936_021_293_775,
    0.587_043_074_451_121,
    0.114_020_904_255_103,
];

/// The 8-bit grey level of one colour pixel given on 0..255, as MATLAB's `rgb2gray` makes it
/// from a `uint8` image: the weighted sum rounded to the nearest level (half away from zero)
/// and clamped to 0..=255. A grey pixel `(v, v, v)` gives `v` for every `v` in 0..=255.
pub fn rgb2gray_u8(r: f64, g: f64, b: f64) -> u8 {
    (RGB2GRAY[0] * r + RGB2GRAY[1] * g + RGB2GRAY[2] * b)
        .round()
        .clamp(0.0, 255.0) as u8
}

/// The 0..255 grey plane a metric sees: a one-band raster times 255; a colour raster as the
/// 8-bit grey of MATLAB's `rgb2gray` ([`rgb2gray_u8`]), the plane VIFB's metrics read. A grey
/// image stored as RGB thus has the same plane (and every metric the same value) as the same
/// image stored as grey.
pub fn metric_plane(r: &Raster) -> Plane {
    let w = r.width();
    if r.band_count() >= 3 {
        let (rb, gb, bb) = (r.band(0), r.band(1), r.band(2));
        return Plane::from_fn(w, r.height(), |y, x| {
            let i = y * w + x;
            f64::from(rgb2gray_u8(rb[i] * 255.0, gb[i] * 255.0, bb[i] * 255.0))
        });
    }
    let g = r.to_grey();
    Plane::from_fn(w, r.height(), |y, x| g[y * w + x] * 255.0)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn every_grey_level_stored_as_rgb_keeps_its_level() {
        for v in 0..=255u8 {
            let x = f64::from(v);
            assert_eq!(rgb2gray_u8(x, x, x), v, "level {v}");
        }
        // the weighted sum is rounded, not truncated: BT.601 luma of (0, 0, 255) is 29.07
        assert_eq!(rgb2gray_u8(0.0, 0.0, 255.0), 29);
        assert_eq!(rgb2gray_u8(255.0, 0.0, 0.0), 76);
        assert_eq!(rgb2gray_u8(0.0, 255.0, 0.0), 150);
    }

    #[test]
    fn a_grey_image_and_its_rgb_twin_have_one_metric_plane() {
        let levels: Vec<f64> = (0..256).map(|v| f64::from(v) / 255.0).collect();
        let grey = Raster::new(16, 16, vec![levels.clone()], "grey").unwrap();
        let rgb = Raster::new(16, 16, vec![levels.clone(), levels.clone(), levels], "rgb").unwrap();
        assert_eq!(metric_plane(&grey).data(), metric_plane(&rgb).data());
    }
}
