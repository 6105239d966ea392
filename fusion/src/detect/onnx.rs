//! ONNX detectors through ONNX Runtime (`ort` with `load-dynamic`): the only module that
//! imports `ort`. A JSON model config says where the model is, the input layout, size,
//! resizing and normalisation, the output format (CenterNet decoded boxes, YOLOv5 or YOLOv8
//! raw heads, torchvision Faster R-CNN `boxes`/`labels`/`scores`) and the class names, which
//! are mapped to ours by name or by an explicit `class_map`.
//!
//! The ONNX Runtime shared library is found through `ORT_DYLIB_PATH`, else under a `.venv/` in
//! the working directory or a folder above it (where `scripts/install_onnxruntime.sh` puts it); a missing library
//! is an error that names that script.

use super::{DetectError, Detection, Detector, ObjectClass};
use crate::boxes::{suppress_indices, BoxXyxy, ScoredBox, Suppression};
use image::imageops::FilterType;
use image::{Rgb, RgbImage};
use ort::session::Session;
use ort::value::{Tensor, ValueType};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Tensor layout of the image input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// `[1, H, W, 3]` (TensorFlow exports such as the CenterNet model).
    Nhwc,
    /// `[1, 3, H, W]` (PyTorch exports such as YOLO).
    Nchw,
    /// `[3, H, W]` (torchvision detection exports).
    Chw,
}

/// How the frame is brought to the input size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Resize {
    /// Stretch to the input size (aspect ratio not kept).
    #[default]
    Stretch,
    /// Scale to fit, keep the aspect ratio, pad the rest (centred, `pad_value`).
    Letterbox,
    /// Feed the frame at its own size (models with dynamic input size).
    None,
}

fn one() -> f32 {
    1.0
}
fn ones3() -> [f32; 3] {
    [1.0; 3]
}
fn pad114() -> u8 {
    114
}
fn default_score() -> f64 {
    0.3
}
fn default_max() -> usize {
    300
}

/// The image input of a model.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// Input name; the model's first input when absent.
    #[serde(default)]
    pub name: Option<String>,
    /// Tensor layout.
    pub layout: Layout,
    /// Input width in pixels (ignored with `resize: none`).
    #[serde(default)]
    pub width: u32,
    /// Input height in pixels (ignored with `resize: none`).
    #[serde(default)]
    pub height: u32,
    /// Resizing rule.
    #[serde(default)]
    pub resize: Resize,
    /// Pixel value (0–255) multiplied by this first (1/255 for models that expect 0–1).
    #[serde(default = "one")]
    pub scale: f32,
    /// Then this is subtracted, per RGB channel.
    #[serde(default)]
    pub mean: [f32; 3],
    /// Then divided by this, per RGB channel.
    #[serde(default = "ones3")]
    pub std: [f32; 3],
    /// Padding grey level for letterboxing.
    #[serde(default = "pad114")]
    pub pad_value: u8,
}

/// The output format of a model.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "format", rename_all = "snake_case", deny_unknown_fields)]
pub enum OutputSpec {
    /// Decoded boxes `[1, N, 6]`: x1, y1, x2, y2 (input pixels), score, class index.
    Centernet {
        /// Output name; the first output with a matching shape when absent.
        #[serde(default)]
        name: Option<String>,
    },
    /// YOLOv5 head `[1, N, 5 + C]`: cx, cy, w, h, objectness, C class scores.
    Yolov5 {
        /// Output name; the first output when absent.
        #[serde(default)]
        name: Option<String>,
    },
    /// YOLOv8 head `[1, 4 + C, N]`: cx, cy, w, h, C class scores (no objectness).
    Yolov8 {
        /// Output name; the first output when absent.
        #[serde(default)]
        name: Option<String>,
    },
    /// torchvision Faster R-CNN: `boxes [N, 4]` (x1y1x2y2), `labels [N]` (int64), `scores [N]`.
    FasterRcnn {
        /// Name of the boxes output.
        boxes: String,
        /// Name of the labels output.
        labels: String,
        /// Name of the scores output.
        scores: String,
    },
}

/// A model configuration file (JSON).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The `.onnx` file, relative to the config file.
    pub model: PathBuf,
    /// Image input.
    pub input: InputSpec,
    /// Output format.
    pub output: OutputSpec,
    /// The detector's class names by class index (for Faster R-CNN: by label value).
    pub classes: Vec<String>,
    /// Overrides of the name mapping: detector class name → our class name, or `"ignore"`.
    #[serde(default)]
    pub class_map: BTreeMap<String, String>,
    /// Detections below this score are dropped.
    #[serde(default = "default_score")]
    pub score_threshold: f64,
    /// Per-class NMS IoU threshold after decoding; none when absent.
    #[serde(default)]
    pub nms_iou: Option<f64>,
    /// At most this many detections per frame, best first.
    #[serde(default = "default_max")]
    pub max_detections: usize,
    /// Drop detections whose class has no counterpart among ours.
    #[serde(default)]
    pub only_our_classes: bool,
    /// Free text: where the model came from.
    #[serde(default)]
    pub provenance: Option<String>,
}

impl ModelConfig {
    /// Parses a config from JSON text (`path` for messages).
    pub fn parse(text: &str, path: &Path) -> Result<Self, DetectError> {
        let c: ModelConfig = serde_json::from_str(text).map_err(|e| DetectError::Config {
            what: format!(
                "`{}` line {} column {}: {e}",
                path.display(),
                e.line(),
                e.column()
            ),
        })?;
        c.check(path)?;
        Ok(c)
    }

    /// Reads a config file; a relative `model` is resolved against the file's folder.
    pub fn load(path: &Path) -> Result<Self, DetectError> {
        let text = std::fs::read_to_string(path).map_err(|e| DetectError::Io {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        let mut c = Self::parse(&text, path)?;
        if c.model.is_relative() {
            c.model = path.parent().unwrap_or(Path::new(".")).join(&c.model);
        }
        Ok(c)
    }

    fn check(&self, path: &Path) -> Result<(), DetectError> {
        let bad = |what: String| DetectError::Config {
            what: format!("`{}`: {what}", path.display()),
        };
        if self.classes.is_empty() {
            return Err(bad(
                "`classes` is empty; list the detector's class names by index".into(),
            ));
        }
        if self.input.resize != Resize::None && (self.input.width == 0 || self.input.height == 0) {
            return Err(bad(
                "`input.width` and `input.height` must be > 0 unless `resize` is `none`".into(),
            ));
        }
        if self.input.std.iter().any(|&s| s == 0.0 || !s.is_finite()) {
            return Err(bad("`input.std` must be three non-zero numbers".into()));
        }
        for (k, v) in &self.class_map {
            if !self.classes.iter().any(|c| c == k) {
                return Err(bad(format!(
                    "`class_map` names `{k}`, which is not in `classes`"
                )));
            }
            if v != "ignore" {
                v.parse::<ObjectClass>()
                    .map_err(|e| bad(format!("`class_map.{k}`: {e}")))?;
            }
        }
        if let Some(t) = self.nms_iou {
            if !(0.0..=1.0).contains(&t) {
                return Err(bad(format!("`nms_iou` = {t} must be in [0, 1]")));
            }
        }
        Ok(())
    }

    /// Our class for a detector class index (`None`: no counterpart or ignored).
    pub fn our_class(&self, index: i64) -> Option<ObjectClass> {
        let name = self.classes.get(usize::try_from(index).ok()?)?;
        match self.class_map.get(name) {
            Some(v) if v == "ignore" => None,
            Some(v) => v.parse().ok(),
            None => ObjectClass::from_detector_name(name),
        }
    }
}

/// Finds the ONNX Runtime library: `ORT_DYLIB_PATH`, else `.venv/**/onnxruntime/capi/libonnxruntime.so*`.
pub fn find_runtime() -> Result<PathBuf, DetectError> {
    const FIX: &str =
        "run `scripts/install_onnxruntime.sh` and set `ORT_DYLIB_PATH` to the path it prints";
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        return Err(DetectError::Runtime {
            msg: format!(
                "onnx runtime library not found: `ORT_DYLIB_PATH` = `{}` is not a file; {FIX}",
                p.display()
            ),
        });
    }
    let cwd = std::env::current_dir().unwrap_or_else(|_| PathBuf::from("."));
    for dir in cwd.ancestors() {
        if let Some(p) = venv_runtime(&dir.join(".venv/lib")) {
            return Ok(p);
        }
    }
    Err(DetectError::Runtime {
        msg: format!("onnx runtime library not found (`ORT_DYLIB_PATH` is not set and no `.venv` above the working directory has one); {FIX}"),
    })
}

fn venv_runtime(lib: &Path) -> Option<PathBuf> {
    if let Ok(rd) = std::fs::read_dir(lib) {
        for e in rd.flatten() {
            let capi = e.path().join("site-packages/onnxruntime/capi");
            if let Ok(files) = std::fs::read_dir(&capi) {
                let mut c: Vec<PathBuf> = files
                    .flatten()
                    .map(|f| f.path())
                    .filter(|f| {
                        f.file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with("libonnxruntime.so"))
                    })
                    .collect();
                c.sort();
                if let Some(p) = c.pop() {
                    return Some(p);
                }
            }
        }
    }
    None
}

/// ONNX Runtime allows one environment per process: it is made once and shared.
static ENV: std::sync::OnceLock<Result<ort::environment::Environment, String>> =
    std::sync::OnceLock::new();
static ENV_INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn ort_env() -> Result<ort::environment::Environment, DetectError> {
    if let Some(r) = ENV.get() {
        return r.clone().map_err(|msg| DetectError::Runtime { msg });
    }
    let _guard = ENV_INIT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(r) = ENV.get() {
        return r.clone().map_err(|msg| DetectError::Runtime { msg });
    }
    // a missing library is not cached: the user may install it and retry
    let r = make_env();
    match &r {
        Ok(env) => {
            let _ = ENV.set(Ok(env.clone()));
        }
        Err(DetectError::Runtime { msg }) if msg.contains("cannot start") => {
            let _ = ENV.set(Err(msg.clone()));
        }
        Err(_) => {}
    }
    r
}

fn make_env() -> Result<ort::environment::Environment, DetectError> {
    let lib = find_runtime()?;
    let b = ort::init_from(&lib).map_err(|e| DetectError::Runtime {
        msg: format!(
            "cannot load onnx runtime `{}`: {e}; run `scripts/install_onnxruntime.sh` for a compatible one",
            lib.display()
        ),
    })?;
    b.build().map_err(|e| DetectError::Runtime {
        msg: format!("cannot start onnx runtime `{}`: {e}", lib.display()),
    })
}

/// How a frame was mapped into the model input: `input = frame * scale + pad`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mapping {
    /// Horizontal scale.
    pub sx: f64,
    /// Vertical scale.
    pub sy: f64,
    /// Horizontal padding in input pixels.
    pub px: f64,
    /// Vertical padding in input pixels.
    pub py: f64,
}

/// Resizes and normalises a frame into a tensor buffer; returns `(shape, data, mapping)`.
pub fn preprocess(img: &RgbImage, spec: &InputSpec) -> (Vec<i64>, Vec<f32>, Mapping) {
    let (fw, fh) = (img.width(), img.height());
    let (canvas, map) = match spec.resize {
        Resize::None => (
            img.clone(),
            Mapping {
                sx: 1.0,
                sy: 1.0,
                px: 0.0,
                py: 0.0,
            },
        ),
        Resize::Stretch => (
            image::imageops::resize(img, spec.width, spec.height, FilterType::Triangle),
            Mapping {
                sx: f64::from(spec.width) / f64::from(fw.max(1)),
                sy: f64::from(spec.height) / f64::from(fh.max(1)),
                px: 0.0,
                py: 0.0,
            },
        ),
        Resize::Letterbox => {
            let s = (f64::from(spec.width) / f64::from(fw.max(1)))
                .min(f64::from(spec.height) / f64::from(fh.max(1)));
            let nw = ((f64::from(fw) * s).round() as u32).clamp(1, spec.width);
            let nh = ((f64::from(fh) * s).round() as u32).clamp(1, spec.height);
            let small = image::imageops::resize(img, nw, nh, FilterType::Triangle);
            let p = spec.pad_value;
            let mut c = RgbImage::from_pixel(spec.width, spec.height, Rgb([p, p, p]));
            let (px, py) = ((spec.width - nw) / 2, (spec.height - nh) / 2);
            image::imageops::replace(&mut c, &small, i64::from(px), i64::from(py));
            (
                c,
                Mapping {
                    sx: f64::from(nw) / f64::from(fw.max(1)),
                    sy: f64::from(nh) / f64::from(fh.max(1)),
                    px: f64::from(px),
                    py: f64::from(py),
                },
            )
        }
    };
    let (w, h) = (canvas.width() as usize, canvas.height() as usize);
    let norm = |v: u8, ch: usize| (f32::from(v) * spec.scale - spec.mean[ch]) / spec.std[ch];
    let raw = canvas.as_raw();
    let mut data = vec![0f32; w * h * 3];
    match spec.layout {
        Layout::Nhwc => {
            for (i, v) in raw.iter().enumerate() {
                data[i] = norm(*v, i % 3);
            }
        }
        Layout::Nchw | Layout::Chw => {
            for (i, px) in raw.chunks_exact(3).enumerate() {
                for ch in 0..3 {
                    data[ch * w * h + i] = norm(px[ch], ch);
                }
            }
        }
    }
    let shape = match spec.layout {
        Layout::Nhwc => vec![1, h as i64, w as i64, 3],
        Layout::Nchw => vec![1, 3, h as i64, w as i64],
        Layout::Chw => vec![3, h as i64, w as i64],
    };
    (shape, data, map)
}

/// A raw decoded candidate in input pixels: box, score, class index.
pub type Candidate = (BoxXyxy, f64, i64);

fn out_err(name: &str, what: String) -> DetectError {
    DetectError::Output {
        name: name.to_string(),
        what,
    }
}

/// Decodes a CenterNet `[1, N, 6]` tensor.
pub fn decode_centernet(
    name: &str,
    shape: &[i64],
    d: &[f32],
) -> Result<Vec<Candidate>, DetectError> {
    if shape.len() != 3 || shape[2] != 6 {
        return Err(out_err(
            name,
            format!("expected shape [1, N, 6] (x1, y1, x2, y2, score, class), got {shape:?}"),
        ));
    }
    Ok(d.chunks_exact(6)
        .map(|r| {
            (
                BoxXyxy::new(
                    f64::from(r[0]),
                    f64::from(r[1]),
                    f64::from(r[2]),
                    f64::from(r[3]),
                ),
                f64::from(r[4]),
                r[5].round() as i64,
            )
        })
        .collect())
}

/// Decodes a YOLOv5 `[1, N, 5 + C]` or YOLOv8 `[1, 4 + C, N]` head (best class per box).
pub fn decode_yolo(
    name: &str,
    shape: &[i64],
    d: &[f32],
    v8: bool,
    n_classes: usize,
) -> Result<Vec<Candidate>, DetectError> {
    let extra = if v8 { 4 } else { 5 };
    if shape.len() != 3 || shape[0] != 1 {
        return Err(out_err(
            name,
            format!("expected a 3-d head with batch 1, got {shape:?}"),
        ));
    }
    let (n, f) = if v8 {
        (shape[2] as usize, shape[1] as usize)
    } else {
        (shape[1] as usize, shape[2] as usize)
    };
    if f != extra + n_classes {
        let want = if v8 { "[1, 4 + C, N]" } else { "[1, N, 5 + C]" };
        return Err(out_err(
            name,
            format!(
                "shape {shape:?} does not fit {want} with the config's {n_classes} classes; check `classes` and `output.format`"
            ),
        ));
    }
    let at =
        |i: usize, k: usize| -> f64 { f64::from(if v8 { d[k * n + i] } else { d[i * f + k] }) };
    let mut out = Vec::new();
    for i in 0..n {
        let (cx, cy, w, h) = (at(i, 0), at(i, 1), at(i, 2), at(i, 3));
        let obj = if v8 { 1.0 } else { at(i, 4) };
        let mut best = (0usize, f64::MIN);
        for c in 0..n_classes {
            let s = at(i, extra + c);
            if s > best.1 {
                best = (c, s);
            }
        }
        out.push((
            BoxXyxy::new(cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0),
            obj * best.1,
            best.0 as i64,
        ));
    }
    Ok(out)
}

/// Decodes torchvision Faster R-CNN outputs.
pub fn decode_faster_rcnn(
    names: [&str; 3],
    boxes: (&[i64], &[f32]),
    labels: (&[i64], &[i64]),
    scores: (&[i64], &[f32]),
) -> Result<Vec<Candidate>, DetectError> {
    let n = scores.1.len();
    if boxes.0.len() != 2 || boxes.0[1] != 4 || boxes.1.len() != 4 * n {
        return Err(out_err(
            names[0],
            format!(
                "expected [N, 4] with N = {n} (from `scores`), got {:?}",
                boxes.0
            ),
        ));
    }
    if labels.1.len() != n {
        return Err(out_err(
            names[1],
            format!("expected [{n}] labels, got {:?}", labels.0),
        ));
    }
    Ok((0..n)
        .map(|i| {
            let b = &boxes.1[4 * i..4 * i + 4];
            (
                BoxXyxy::new(
                    f64::from(b[0]),
                    f64::from(b[1]),
                    f64::from(b[2]),
                    f64::from(b[3]),
                ),
                f64::from(scores.1[i]),
                labels.1[i],
            )
        })
        .collect())
}

/// An ONNX detector: a session plus its config.
pub struct OnnxDetector {
    config: ModelConfig,
    session: Session,
    input_name: String,
    name: String,
}

impl std::fmt::Debug for OnnxDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxDetector")
            .field("model", &self.config.model)
            .finish()
    }
}

impl OnnxDetector {
    /// Loads the model of a config file.
    pub fn from_config_file(path: &Path) -> Result<Self, DetectError> {
        Self::new(ModelConfig::load(path)?)
    }

    /// Loads the model of a config and checks its input and outputs against the config.
    pub fn new(config: ModelConfig) -> Result<Self, DetectError> {
        let mpath = config.model.display().to_string();
        if !config.model.is_file() {
            return Err(DetectError::Model {
                path: mpath,
                what: "file not found".into(),
            });
        }
        let env = ort_env()?;
        let merr = |e: String| DetectError::Model {
            path: mpath.clone(),
            what: e,
        };
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let session = Session::builder(&env)
            .map_err(|e| merr(e.to_string()))?
            .with_intra_threads(threads)
            .map_err(|e| merr(e.to_string()))?
            .commit_from_file(&config.model)
            .map_err(|e| merr(format!("cannot load the model (corrupt or not ONNX?): {e}")))?;
        let input = match &config.input.name {
            Some(n) => session
                .inputs()
                .iter()
                .find(|i| i.name() == n)
                .ok_or_else(|| {
                    merr(format!(
                        "has no input `{n}`; inputs are {:?}",
                        names(session.inputs())
                    ))
                })?,
            None => session
                .inputs()
                .first()
                .ok_or_else(|| merr("has no inputs".into()))?,
        };
        let input_name = input.name().to_string();
        if let ValueType::Tensor { shape, .. } = input.dtype() {
            check_input_shape(&config.input, shape, &input_name).map_err(merr)?;
        }
        let outs = names(session.outputs());
        let need: Vec<&String> = match &config.output {
            OutputSpec::FasterRcnn {
                boxes,
                labels,
                scores,
            } => vec![boxes, labels, scores],
            OutputSpec::Centernet { name: Some(n) }
            | OutputSpec::Yolov5 { name: Some(n) }
            | OutputSpec::Yolov8 { name: Some(n) } => vec![n],
            _ => vec![],
        };
        for n in need {
            if !outs.contains(n) {
                return Err(merr(format!("has no output `{n}`; outputs are {outs:?}")));
            }
        }
        let name = config
            .model
            .file_stem()
            .map_or("onnx".into(), |s| s.to_string_lossy().into_owned());
        Ok(Self {
            config,
            session,
            input_name,
            name,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    fn pick_output(&self, wanted: &Option<String>, ndim: usize) -> Option<String> {
        if let Some(n) = wanted {
            return Some(n.clone());
        }
        self.session
            .outputs()
            .iter()
            .find(|o| o.dtype().tensor_shape().is_some_and(|s| s.len() == ndim))
            .map(|o| o.name().to_string())
    }
}

fn names(outlets: &[ort::value::Outlet]) -> Vec<String> {
    outlets.iter().map(|o| o.name().to_string()).collect()
}

fn check_input_shape(spec: &InputSpec, shape: &[i64], name: &str) -> Result<(), String> {
    let want: Vec<i64> = match spec.layout {
        Layout::Nhwc => vec![1, i64::from(spec.height), i64::from(spec.width), 3],
        Layout::Nchw => vec![1, 3, i64::from(spec.height), i64::from(spec.width)],
        Layout::Chw => vec![3, i64::from(spec.height), i64::from(spec.width)],
    };
    let fixed_size = spec.resize != Resize::None;
    let ok = shape.len() == want.len()
        && shape.iter().zip(&want).enumerate().all(|(i, (&s, &w))| {
            let is_size = match spec.layout {
                Layout::Nhwc => i == 1 || i == 2,
                Layout::Nchw => i == 2 || i == 3,
                Layout::Chw => i == 1 || i == 2,
            };
            s < 0 || s == w || (is_size && !fixed_size)
        });
    if ok {
        Ok(())
    } else {
        Err(format!(
            "input `{name}` has shape {shape:?} but the config's `input` ({:?}, {}x{}) gives {want:?}",
            spec.layout, spec.width, spec.height
        ))
    }
}

fn extract_f32<'a>(
    outputs: &'a ort::session::SessionOutputs<'_>,
    name: &str,
) -> Result<(Vec<i64>, &'a [f32]), DetectError> {
    let v = outputs
        .get(name)
        .ok_or_else(|| out_err(name, "missing from the model's outputs".into()))?;
    let (s, d) = v
        .try_extract_tensor::<f32>()
        .map_err(|e| out_err(name, format!("expected a float32 tensor: {e}")))?;
    Ok((s.iter().copied().collect(), d))
}

impl Detector for OnnxDetector {
    fn name(&self) -> &str {
        &self.name
    }

    fn detect(&mut self, image: &RgbImage) -> Result<Vec<Detection>, DetectError> {
        let (shape, data, map) = preprocess(image, &self.config.input);
        let tensor = Tensor::from_array((shape, data)).map_err(|e| DetectError::Model {
            path: self.config.model.display().to_string(),
            what: format!("cannot build the input tensor: {e}"),
        })?;
        let input_name = self.input_name.clone();
        let out_spec = self.config.output.clone();
        let n_classes = self.config.classes.len();
        let cn_name = match &out_spec {
            OutputSpec::Centernet { name } => self.pick_output(name, 3),
            OutputSpec::Yolov5 { name } | OutputSpec::Yolov8 { name } => self.pick_output(name, 3),
            OutputSpec::FasterRcnn { .. } => None,
        };
        let mpath = self.config.model.display().to_string();
        let outputs = self
            .session
            .run(ort::inputs![input_name.as_str() => tensor])
            .map_err(|e| DetectError::Model {
                path: mpath,
                what: format!("inference failed: {e}"),
            })?;
        let cands = match &out_spec {
            OutputSpec::Centernet { .. }
            | OutputSpec::Yolov5 { .. }
            | OutputSpec::Yolov8 { .. } => {
                let n =
                    cn_name.ok_or_else(|| out_err("?", "the model has no 3-d output".into()))?;
                let (s, d) = extract_f32(&outputs, &n)?;
                match &out_spec {
                    OutputSpec::Centernet { .. } => decode_centernet(&n, &s, d)?,
                    OutputSpec::Yolov5 { .. } => decode_yolo(&n, &s, d, false, n_classes)?,
                    _ => decode_yolo(&n, &s, d, true, n_classes)?,
                }
            }
            OutputSpec::FasterRcnn {
                boxes,
                labels,
                scores,
            } => {
                let b = extract_f32(&outputs, boxes)?;
                let s = extract_f32(&outputs, scores)?;
                let lv = outputs
                    .get(labels.as_str())
                    .ok_or_else(|| out_err(labels, "missing from the model's outputs".into()))?;
                let (ls, ld) = lv
                    .try_extract_tensor::<i64>()
                    .map_err(|e| out_err(labels, format!("expected an int64 tensor: {e}")))?;
                let ls: Vec<i64> = ls.iter().copied().collect();
                decode_faster_rcnn([boxes, labels, scores], (&b.0, b.1), (&ls, ld), (&s.0, s.1))?
            }
        };
        drop(outputs);
        self.finish(cands, map, image.width(), image.height())
    }
}

impl OnnxDetector {
    /// Filters, maps back to frame pixels, maps classes and runs NMS.
    fn finish(
        &self,
        cands: Vec<Candidate>,
        map: Mapping,
        fw: u32,
        fh: u32,
    ) -> Result<Vec<Detection>, DetectError> {
        finish_candidates(&self.config, &self.name, cands, map, fw, fh)
    }
}

/// Score filter, inverse resize, class mapping, NMS and the `max_detections` cap.
pub fn finish_candidates(
    c: &ModelConfig,
    branch: &str,
    cands: Vec<Candidate>,
    map: Mapping,
    fw: u32,
    fh: u32,
) -> Result<Vec<Detection>, DetectError> {
    let mut dets = Vec::new();
    for (b, score, cls) in cands {
        if score.is_nan() || score < c.score_threshold {
            continue;
        }
        if cls < 0 || cls as usize >= c.classes.len() {
            return Err(out_err(
                "class",
                format!(
                    "class index {cls} is outside the config's {} `classes`",
                    c.classes.len()
                ),
            ));
        }
        let fx = |x: f64| ((x - map.px) / map.sx).clamp(0.0, f64::from(fw));
        let fy = |y: f64| ((y - map.py) / map.sy).clamp(0.0, f64::from(fh));
        let class = c.our_class(cls);
        if c.only_our_classes && class.is_none() {
            continue;
        }
        dets.push(Detection {
            bbox: BoxXyxy::new(fx(b.x1), fy(b.y1), fx(b.x2), fy(b.y2)),
            score,
            class,
            source_class: cls,
            source_name: c.classes.get(cls as usize).cloned(),
            branch: branch.to_string(),
        });
    }
    if let Some(t) = c.nms_iou {
        let boxes: Vec<ScoredBox> = dets
            .iter()
            .map(|d| ScoredBox {
                bbox: d.bbox,
                score: d.score,
                label: d.source_class,
            })
            .collect();
        let keep = suppress_indices(&boxes, Suppression::Nms { iou_thr: t }).map_err(|e| {
            DetectError::Config {
                what: e.to_string(),
            }
        })?;
        let mut keep_flags = vec![false; dets.len()];
        for k in keep {
            keep_flags[k] = true;
        }
        let mut i = 0;
        dets.retain(|_| {
            i += 1;
            keep_flags[i - 1]
        });
    }
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    dets.truncate(c.max_detections);
    Ok(dets)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(extra: &str) -> Result<ModelConfig, DetectError> {
        ModelConfig::parse(
            &format!(
                r#"{{"model": "m.onnx", "input": {{"layout": "nchw", "width": 64, "height": 32, "resize": "letterbox"}},
                "output": {{"format": "yolov5"}}, "classes": ["person", "car", "kite"]{extra}}}"#
            ),
            Path::new("m.json"),
        )
    }

    #[test]
    fn class_map_must_fit_classes_and_ours() {
        let c = cfg("").unwrap();
        assert_eq!(c.our_class(0), Some(ObjectClass::Pedestrian));
        assert_eq!(c.our_class(2), None);
        assert_eq!(c.our_class(7), None);
        let e = cfg(r#", "class_map": {"truck": "truck"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`truck`, which is not in `classes`"), "{e}");
        let e = cfg(r#", "class_map": {"kite": "plane"}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown class `plane`"), "{e}");
        let c = cfg(r#", "class_map": {"car": "van", "person": "ignore"}"#).unwrap();
        assert_eq!(c.our_class(1), Some(ObjectClass::Van));
        assert_eq!(c.our_class(0), None);
        let e = cfg(r#", "colour": 1"#).unwrap_err().to_string();
        assert!(
            e.contains("unknown field `colour`") && e.contains("m.json"),
            "{e}"
        );
    }

    #[test]
    fn letterbox_maps_back_to_frame_pixels() {
        let c = cfg("").unwrap();
        let img = RgbImage::from_pixel(128, 32, Rgb([255, 0, 0]));
        let (shape, data, map) = preprocess(&img, &c.input);
        assert_eq!(shape, vec![1, 3, 32, 64]);
        // 128x32 fits 64x16, padded 8 rows above and below
        assert_eq!(
            map,
            Mapping {
                sx: 0.5,
                sy: 0.5,
                px: 0.0,
                py: 8.0
            }
        );
        assert_eq!(data[0], 114.0); // top-left is padding
        assert_eq!(data[16 * 64 + 5], 255.0); // red channel inside the image
        let cands = vec![(BoxXyxy::new(10.0, 10.0, 20.0, 20.0), 0.9, 1)];
        let d = finish_candidates(&c, "t", cands, map, 128, 32).unwrap();
        assert_eq!(d[0].bbox, BoxXyxy::new(20.0, 4.0, 40.0, 24.0));
        assert_eq!(d[0].class, Some(ObjectClass::Car));
    }

    #[test]
    fn yolo_head_that_does_not_fit_the_classes_is_an_error() {
        let e = decode_yolo("out", &[1, 2, 9], &[0.0; 18], false, 3)
            .unwrap_err()
            .to_string();
        assert!(e.contains("does not fit") && e.contains("3 classes"), "{e}");
        let v = decode_yolo(
            "out",
            &[1, 1, 8],
            &[10.0, 10.0, 4.0, 2.0, 0.5, 0.1, 0.8, 0.2],
            false,
            3,
        )
        .unwrap();
        assert_eq!(v[0].2, 1);
        assert!((v[0].1 - 0.4).abs() < 1e-7);
        assert_eq!(v[0].0, BoxXyxy::new(8.0, 9.0, 12.0, 11.0));
    }
}
