//! Pixel-level image fusion: the paper's hybrid method (Section 4.2.3, Eq. 18–20) and the
//! component-substitution baselines it is compared with (IHS, Brovey, Gram–Schmidt, PCA,
//! Subtractive, HPF).
//!
//! Inputs are a colour (or grey) image `A`, the "2D" camera image with C bands, and a second
//! modality `B`, the paper's "3D" image (LiDAR depth/intensity, thermal, panchromatic band),
//! reduced to one band. Values are `f64` in [0, 1]. Images of different sizes are first
//! registered onto one pixel grid by [`register`] (bilinear resampling; geometric calibration
//! belongs to `geometry`). File reading and writing lives in [`io`]; no other module of this
//! crate touches the `image` crate for fusion.

pub mod compare;
mod filter;
mod hybrid;
pub mod io;
mod methods;
mod resample;

pub use hybrid::hybrid;
pub use methods::{brovey, gram_schmidt, hpf, ihs, moment_match, pca, subtractive};
pub use resample::resize_bilinear;

use serde::Serialize;
use thiserror::Error;

/// Errors of image fusion.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum FusionError {
    /// An image has no pixels or no bands.
    #[error("image `{name}` is empty ({width}x{height}, {bands} bands)")]
    Empty {
        /// Which input.
        name: String,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Band count.
        bands: usize,
    },
    /// A band's length is not width × height, or bands differ in length.
    #[error("band {band} of `{name}` has {len} values; expected {expected}")]
    BadBand {
        /// Which input.
        name: String,
        /// Band index.
        band: usize,
        /// Values given.
        len: usize,
        /// width × height.
        expected: usize,
    },
    /// Inputs must be on the same grid here (call [`register`] first).
    #[error("images are not co-registered: {a_w}x{a_h} vs {b_w}x{b_h}")]
    NotRegistered {
        /// Width of A.
        a_w: usize,
        /// Height of A.
        a_h: usize,
        /// Width of B.
        b_w: usize,
        /// Height of B.
        b_h: usize,
    },
    /// An option is out of range.
    #[error("invalid parameter `{name}`: {reason}")]
    BadParameter {
        /// Parameter name.
        name: &'static str,
        /// What is expected.
        reason: String,
    },
    /// The method name is not known.
    #[error("unknown fusion method `{0}`; expected one of hybrid, ihs, brovey, gs, pca, subtractive, hpf")]
    UnknownMethod(String),
    /// Reading or writing an image file failed.
    #[error("image file `{path}`: {reason}")]
    File {
        /// Path.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

/// A multi-band raster: `bands[k][r * width + c]`, values nominally in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    width: usize,
    height: usize,
    bands: Vec<Vec<f64>>,
}

impl Raster {
    /// Builds a raster; every band must have `width * height` values and at least one band
    /// and one pixel must exist. Non-finite values are replaced by 0.
    pub fn new(
        width: usize,
        height: usize,
        bands: Vec<Vec<f64>>,
        name: &str,
    ) -> Result<Self, FusionError> {
        if width == 0 || height == 0 || bands.is_empty() {
            return Err(FusionError::Empty {
                name: name.to_string(),
                width,
                height,
                bands: bands.len(),
            });
        }
        let expected = width * height;
        let mut bands = bands;
        for (k, b) in bands.iter_mut().enumerate() {
            if b.len() != expected {
                return Err(FusionError::BadBand {
                    name: name.to_string(),
                    band: k,
                    len: b.len(),
                    expected,
                });
            }
            for v in b.iter_mut() {
                if !v.is_finite() {
                    *v = 0.0;
                }
            }
        }
        Ok(Self {
            width,
            height,
            bands,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Number of bands.
    pub fn band_count(&self) -> usize {
        self.bands.len()
    }
    /// Band `k`, row-major.
    pub fn band(&self, k: usize) -> &[f64] {
        &self.bands[k]
    }
    /// All bands.
    pub fn bands(&self) -> &[Vec<f64>] {
        &self.bands
    }
    /// Pixels per band.
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// One grey band: the band itself for one band, BT.601 luma for three or more
    /// (`0.299 R + 0.587 G + 0.114 B`), the band mean for two.
    pub fn to_grey(&self) -> Vec<f64> {
        match self.bands.len() {
            1 => self.bands[0].clone(),
            2 => (0..self.pixels())
                .map(|i| (self.bands[0][i] + self.bands[1][i]) / 2.0)
                .collect(),
            _ => (0..self.pixels())
                .map(|i| {
                    0.299 * self.bands[0][i] + 0.587 * self.bands[1][i] + 0.114 * self.bands[2][i]
                })
                .collect(),
        }
    }

    /// The per-pixel mean over bands, `I = (1/C) Σ_k MS_k`.
    pub fn band_mean(&self) -> Vec<f64> {
        let c = self.bands.len() as f64;
        (0..self.pixels())
            .map(|i| self.bands.iter().map(|b| b[i]).sum::<f64>() / c)
            .collect()
    }

    fn from_parts(width: usize, height: usize, bands: Vec<Vec<f64>>) -> Self {
        Self {
            width,
            height,
            bands,
        }
    }

    fn clipped(mut self) -> Self {
        for b in &mut self.bands {
            for v in b.iter_mut() {
                *v = v.clamp(0.0, 1.0);
            }
        }
        self
    }
}

/// The fusion methods, by their CLI names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The paper's hybrid: WMF normalisation, vector projection, Brovey colour retention.
    Hybrid,
    /// Fast/generalised IHS (Tu 2001).
    Ihs,
    /// Brovey ratio transform.
    Brovey,
    /// Gram–Schmidt (Laben–Brower, "average" intensity).
    Gs,
    /// PCA component substitution.
    Pca,
    /// Subtractive intensity injection (our reading of the paper's "Subtractive").
    Subtractive,
    /// High-pass filter addition (Chavez 1991).
    Hpf,
}

impl Method {
    /// Every method in the order of the comparison table.
    pub const ALL: [Method; 7] = [
        Method::Gs,
        Method::Ihs,
        Method::Subtractive,
        Method::Brovey,
        Method::Pca,
        Method::Hpf,
        Method::Hybrid,
    ];

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Method::Hybrid => "hybrid",
            Method::Ihs => "ihs",
            Method::Brovey => "brovey",
            Method::Gs => "gs",
            Method::Pca => "pca",
            Method::Subtractive => "subtractive",
            Method::Hpf => "hpf",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = FusionError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s.to_ascii_lowercase())
            .ok_or_else(|| FusionError::UnknownMethod(s.to_string()))
    }
}

/// Puts `a` and `b` on one grid: the one with more pixels keeps its grid and the other is
/// resampled bilinearly onto it ([`resize_bilinear`]); `b` is reduced to one grey band
/// ([`Raster::to_grey`]). Returns `(A, B)` with equal sizes.
pub fn register(a: &Raster, b: &Raster) -> (Raster, Vec<f64>) {
    let grey = b.to_grey();
    if a.width == b.width && a.height == b.height {
        return (a.clone(), grey);
    }
    if a.pixels() >= b.pixels() {
        let g = resize_bilinear(&grey, b.width, b.height, a.width, a.height);
        (a.clone(), g)
    } else {
        let bands = a
            .bands
            .iter()
            .map(|band| resize_bilinear(band, a.width, a.height, b.width, b.height))
            .collect();
        (Raster::from_parts(b.width, b.height, bands), grey)
    }
}

/// Registers `a` and `b` ([`register`]) and fuses them with `method` at default settings.
pub fn fuse(method: Method, a: &Raster, b: &Raster) -> Result<Raster, FusionError> {
    let (a, pan) = register(a, b);
    match method {
        Method::Hybrid => hybrid(&a, &pan, &hybrid::HybridParams::default()),
        Method::Ihs => ihs(&a, &pan),
        Method::Brovey => brovey(&a, &pan),
        Method::Gs => gram_schmidt(&a, &pan),
        Method::Pca => pca(&a, &pan),
        Method::Subtractive => subtractive(&a, &pan),
        Method::Hpf => hpf(&a, &pan, 5),
    }
}

pub use hybrid::HybridParams;

fn check_pan(ms: &Raster, pan: &[f64]) -> Result<(), FusionError> {
    if pan.len() != ms.pixels() {
        return Err(FusionError::BadBand {
            name: "B".to_string(),
            band: 0,
            len: pan.len(),
            expected: ms.pixels(),
        });
    }
    Ok(())
}
