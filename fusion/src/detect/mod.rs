//! Object detectors behind one trait: the paper's edge-based Algorithm 2 ([`edge`]) and ONNX
//! models through ONNX Runtime ([`onnx`], feature `onnx`, the only module that imports `ort`).
//! Detector classes are mapped to ours (car, van, truck, bus, motorbike, bicycle, pedestrian);
//! box fusion of several detectors lives in [`crate::boxes`]. Annotated images are drawn with
//! [`draw`].

pub mod background;
pub mod draw;
pub mod edge;
#[cfg(feature = "onnx")]
pub mod onnx;

use crate::boxes::{BoxXyxy, ScoredBox};
use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use thiserror::Error;

/// Our object classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectClass {
    /// Passenger car.
    Car,
    /// Van.
    Van,
    /// Truck or lorry.
    Truck,
    /// Bus.
    Bus,
    /// Motorbike or scooter.
    Motorbike,
    /// Bicycle (and its rider, when the detector reports them together).
    Bicycle,
    /// Pedestrian.
    Pedestrian,
}

impl ObjectClass {
    /// All classes, in a fixed order.
    pub const ALL: [ObjectClass; 7] = [
        ObjectClass::Car,
        ObjectClass::Van,
        ObjectClass::Truck,
        ObjectClass::Bus,
        ObjectClass::Motorbike,
        ObjectClass::Bicycle,
        ObjectClass::Pedestrian,
    ];

    /// The lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Car => "car",
            ObjectClass::Van => "van",
            ObjectClass::Truck => "truck",
            ObjectClass::Bus => "bus",
            ObjectClass::Motorbike => "motorbike",
            ObjectClass::Bicycle => "bicycle",
            ObjectClass::Pedestrian => "pedestrian",
        }
    }

    /// A stable integer id (1-based, in [`ObjectClass::ALL`] order), used as COCO `category_id`.
    pub fn id(self) -> i64 {
        ObjectClass::ALL
            .iter()
            .position(|&c| c == self)
            .map_or(0, |p| p as i64 + 1)
    }

    /// Our class for a detector's class name, by the usual names of COCO, KITTI, VOC and
    /// BDD (`person`→pedestrian, `motorcycle`→motorbike, `cyclist`→bicycle, …).
    pub fn from_detector_name(name: &str) -> Option<ObjectClass> {
        let n = name.trim().to_lowercase().replace([' ', '-'], "_");
        Some(match n.as_str() {
            "car" | "automobile" => ObjectClass::Car,
            "van" | "minivan" => ObjectClass::Van,
            "truck" | "lorry" => ObjectClass::Truck,
            "bus" | "tram" => ObjectClass::Bus,
            "motorbike" | "motorcycle" | "motor" | "scooter" => ObjectClass::Motorbike,
            "bicycle" | "bike" | "cyclist" => ObjectClass::Bicycle,
            "pedestrian" | "person" | "person_sitting" | "people" => ObjectClass::Pedestrian,
            _ => return None,
        })
    }
}

impl fmt::Display for ObjectClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ObjectClass {
    type Err = DetectError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ObjectClass::ALL
            .iter()
            .copied()
            .find(|c| c.name() == s)
            .ok_or_else(|| DetectError::Config {
                what: format!(
                    "unknown class `{s}`; expected one of car, van, truck, bus, motorbike, bicycle, pedestrian"
                ),
            })
    }
}

/// One detected object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Box in the input image's pixels.
    pub bbox: BoxXyxy,
    /// Confidence in [0, 1].
    pub score: f64,
    /// Our class, `None` when the detector's class has no counterpart.
    pub class: Option<ObjectClass>,
    /// The detector's own class index.
    pub source_class: i64,
    /// The detector's own class name, when known.
    pub source_name: Option<String>,
    /// Which detector or sensor branch produced it.
    pub branch: String,
}

impl Detection {
    /// The detection as a labelled box for [`crate::boxes`] (label = our class id, else −1 − source class).
    pub fn scored_box(&self) -> ScoredBox {
        ScoredBox {
            bbox: self.bbox,
            score: self.score,
            label: self.class.map_or(-1 - self.source_class, ObjectClass::id),
        }
    }
}

/// Errors from detectors.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum DetectError {
    /// A file could not be read or written.
    #[error("cannot access `{path}`: {msg}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        msg: String,
    },
    /// An image could not be decoded.
    #[error("cannot decode image `{path}`: {msg}")]
    Image {
        /// The file.
        path: String,
        /// The decoder's message.
        msg: String,
    },
    /// The model configuration is wrong.
    #[error("model config: {what}")]
    Config {
        /// What is wrong and what was expected.
        what: String,
    },
    /// The ONNX Runtime shared library is missing or unusable.
    #[error("{msg}")]
    Runtime {
        /// What happened and how to fix it.
        msg: String,
    },
    /// The model cannot be loaded or does not fit its configuration.
    #[error("model `{path}`: {what}")]
    Model {
        /// The model file.
        path: String,
        /// What is wrong.
        what: String,
    },
    /// The model produced outputs of an unexpected shape.
    #[error("model output `{name}`: {what}")]
    Output {
        /// The output's name.
        name: String,
        /// What was expected.
        what: String,
    },
}

/// A detector: an RGB frame in, detections in the frame's pixel coordinates out.
pub trait Detector {
    /// A short name used as [`Detection::branch`].
    fn name(&self) -> &str;
    /// Detects objects in one frame.
    fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>, DetectError>;
}

/// Loads an image file as RGB8.
pub fn load_rgb(path: &std::path::Path) -> Result<RgbImage, DetectError> {
    let img = crate::sensors::camera::read_image(path).map_err(|e| DetectError::Image {
        path: path.display().to_string(),
        msg: match e {
            crate::sensors::SensorError::Decode { message, .. } => message,
            other => other.to_string(),
        },
    })?;
    Ok(img.to_rgb8())
}

/// Colour used for a class in annotated images.
pub fn class_colour(c: Option<ObjectClass>) -> Rgb<u8> {
    match c {
        Some(ObjectClass::Car) => Rgb([0, 200, 0]),
        Some(ObjectClass::Van) => Rgb([0, 160, 160]),
        Some(ObjectClass::Truck) => Rgb([255, 140, 0]),
        Some(ObjectClass::Bus) => Rgb([255, 40, 40]),
        Some(ObjectClass::Motorbike) => Rgb([200, 0, 200]),
        Some(ObjectClass::Bicycle) => Rgb([255, 220, 0]),
        Some(ObjectClass::Pedestrian) => Rgb([40, 120, 255]),
        None => Rgb([160, 160, 160]),
    }
}

/// Draws boxes with `label score` tags onto a copy of `image`.
pub fn annotate(image: &RgbImage, dets: &[Detection]) -> RgbImage {
    let mut img = image.clone();
    let scale = if img.width() >= 800 { 2 } else { 1 };
    let thick = i64::from(scale) + 1;
    for d in dets {
        let c = class_colour(d.class);
        let (x0, y0, x1, y1) = (
            d.bbox.x1.round() as i64,
            d.bbox.y1.round() as i64,
            d.bbox.x2.round() as i64,
            d.bbox.y2.round() as i64,
        );
        draw::draw_rect(&mut img, x0, y0, x1, y1, thick, c);
        let label = match (d.class, &d.source_name) {
            (Some(c), _) => c.name().to_string(),
            (None, Some(n)) => n.clone(),
            (None, None) => format!("class {}", d.source_class),
        };
        let text = format!("{label} {:.2}", d.score);
        let tw = i64::from(draw::text_width(&text, scale));
        let th = 9 * i64::from(scale);
        let ty = if y0 - th >= 0 { y0 - th } else { y0 };
        draw::fill_rect(&mut img, x0, ty, x0 + tw + 2, ty + th, c);
        draw::draw_text(
            &mut img,
            x0 + 1,
            ty + i64::from(scale),
            &text,
            scale,
            Rgb([0, 0, 0]),
        );
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detector_names_map_to_our_classes() {
        assert_eq!(
            ObjectClass::from_detector_name("person"),
            Some(ObjectClass::Pedestrian)
        );
        assert_eq!(
            ObjectClass::from_detector_name("Motorcycle"),
            Some(ObjectClass::Motorbike)
        );
        assert_eq!(
            ObjectClass::from_detector_name("Person_sitting"),
            Some(ObjectClass::Pedestrian)
        );
        assert_eq!(ObjectClass::from_detector_name("traffic light"), None);
        assert_eq!("bus".parse::<ObjectClass>().ok(), Some(ObjectClass::Bus));
        assert!("buss".parse::<ObjectClass>().is_err());
        assert_eq!(ObjectClass::Car.id(), 1);
        assert_eq!(ObjectClass::Pedestrian.id(), 7);
    }
}
