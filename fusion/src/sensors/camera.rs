//! Camera frames (PNG, JPEG, TIFF) through the `image` crate.

use std::path::Path;

use super::SensorError;

/// Reads an image file; decoder failures name the file.
pub fn read_image(path: &Path) -> Result<image::DynamicImage, SensorError> {
    let reader = image::ImageReader::open(path)
        .map_err(|e| SensorError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| SensorError::io(path, e))?;
    reader.decode().map_err(|e| SensorError::Decode {
        format: "image",
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Whether an image is 16-bit single-channel (a radiometric thermal frame, not a photo).
pub fn is_grey16(img: &image::DynamicImage) -> bool {
    matches!(img, image::DynamicImage::ImageLuma16(_))
}
