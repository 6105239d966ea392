//! Camera frames (PNG, JPEG, TIFF) through the `image` crate, within a decoded-pixel budget
//! checked from the file's header before anything is decoded: a small file whose header
//! declares a huge image is refused instead of filling memory.

use std::path::Path;
use std::sync::OnceLock;

use super::SensorError;

/// The decoded-pixel budget by default: 8192 × 8192 (64 Mpx), above the largest camera the
/// pipeline reads (and above KITTI, RADIATE and thermal frames by far).
pub const DEFAULT_MAX_PIXELS: u64 = 8192 * 8192;

/// The environment variable that sets the budget for a process (pixels, a positive integer).
pub const MAX_PIXELS_ENV: &str = "ROADCTX_MAX_IMAGE_PIXELS";

/// The budget [`read_image`] applies: `ROADCTX_MAX_IMAGE_PIXELS` when set to a positive
/// integer, else [`DEFAULT_MAX_PIXELS`].
pub fn max_pixels() -> u64 {
    static MAX: OnceLock<u64> = OnceLock::new();
    *MAX.get_or_init(|| {
        std::env::var(MAX_PIXELS_ENV)
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .filter(|&v| v > 0)
            .unwrap_or(DEFAULT_MAX_PIXELS)
    })
}

/// Reads an image file within [`max_pixels`]; decoder failures name the file.
pub fn read_image(path: &Path) -> Result<image::DynamicImage, SensorError> {
    read_image_within(path, max_pixels())
}

/// Reads an image file of at most `max_pixels` pixels (width × height, from the header,
/// checked before decoding); decoder failures name the file.
pub fn read_image_within(path: &Path, max_pixels: u64) -> Result<image::DynamicImage, SensorError> {
    let decode = |message: String| SensorError::Decode {
        format: "image",
        path: path.to_path_buf(),
        message,
    };
    let mut reader = image::ImageReader::open(path)
        .map_err(|e| SensorError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| SensorError::io(path, e))?;
    // the decoder's own allocation limit stays above the budget, so the budget decides
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_pixels.saturating_mul(8).max(512 << 20));
    reader.limits(limits);
    let decoder = reader.into_decoder().map_err(|e| decode(e.to_string()))?;
    let (w, h) = image::ImageDecoder::dimensions(&decoder);
    let pixels = u64::from(w) * u64::from(h);
    if pixels > max_pixels {
        return Err(decode(format!(
            "the header declares {w} × {h} = {pixels} pixels, more than the budget of \
             {max_pixels} (set {MAX_PIXELS_ENV} to read larger images)"
        )));
    }
    image::DynamicImage::from_decoder(decoder).map_err(|e| decode(e.to_string()))
}
/// Whether an image is 16-bit single-channel (a radiometric thermal frame, not a photo).
pub fn is_grey16(img: &image::DynamicImage) -> bool {
    matches!(img, image::DynamicImage::ImageLuma16(_))
}
