//! `roadctx detect`: run a detector on images; detections as JSON and annotated PNGs.

use anyhow::Context;
use roadctx_fusion::detect::edge::{EdgeDetector, EdgeParams};
use roadctx_fusion::detect::{annotate, load_rgb, Detection, Detector};
use std::path::{Path, PathBuf};

/// Detect objects in images with an ONNX model (default: the shipped CenterNet COCO model)
/// or the edge-based detector of the paper's Algorithm 2.
///
/// Prints one JSON object per image (`--format json`, the default) or a line per detection
/// (`--format text`). With `--out DIR` it also writes `DIR/<image>.json` and an annotated
/// `DIR/<image>.png` with boxes, labels and scores. The ONNX path needs the ONNX Runtime
/// library: run `scripts/install_onnxruntime.sh` (it prints the path for `ORT_DYLIB_PATH`).
#[derive(clap::Args)]
pub struct Args {
    /// Images (PNG, JPEG, TIFF).
    #[arg(required = true)]
    images: Vec<PathBuf>,
    /// Model config file (JSON, see models/*.json).
    #[arg(long, default_value = "models/centernet-mobilenetv3-coco.json")]
    model: PathBuf,
    /// Which detector: `onnx` (the model config) or `edge` (Algorithm 2).
    #[arg(long, default_value = "onnx", value_parser = ["onnx", "edge"])]
    detector: String,
    /// Folder for per-image JSON and annotated PNGs.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Output on stdout: `json` or `text`.
    #[arg(long, default_value = "json", value_parser = ["json", "text"])]
    format: String,
}

fn to_json(image: &Path, w: u32, h: u32, dets: &[Detection]) -> serde_json::Value {
    serde_json::json!({
        "image": image.display().to_string(),
        "width": w,
        "height": h,
        "detections": dets.iter().map(|d| serde_json::json!({
            "bbox": [d.bbox.x1, d.bbox.y1, d.bbox.x2, d.bbox.y2],
            "score": d.score,
            "class": d.class.map(|c| c.name()),
            "source_class": d.source_class,
            "source_name": d.source_name,
            "branch": d.branch,
        })).collect::<Vec<_>>(),
    })
}

#[cfg(feature = "onnx")]
fn onnx(model: &Path) -> anyhow::Result<Box<dyn Detector>> {
    Ok(Box::new(
        roadctx_fusion::detect::onnx::OnnxDetector::from_config_file(model)?,
    ))
}

#[cfg(not(feature = "onnx"))]
fn onnx(_model: &Path) -> anyhow::Result<Box<dyn Detector>> {
    anyhow::bail!("this build of roadctx has no ONNX detector (feature `onnx`, on by default); `--detector edge` needs none")
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let mut detector: Box<dyn Detector> = if a.detector == "edge" {
        Box::new(EdgeDetector::new(EdgeParams::default()))
    } else {
        if !a.model.is_file() {
            anyhow::bail!(
                "model config `{}` not found: the default model (`centernet-mobilenetv3-coco.json` and its `.onnx`) is in the `models/` folder of the roadctx repository; run from the repository, copy that folder here, or pass `--model PATH/centernet-mobilenetv3-coco.json` (the ONNX Runtime library comes from `scripts/install_onnxruntime.sh`); `--detector edge` needs no model",
                a.model.display()
            );
        }
        onnx(&a.model)?
    };
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create `{}`", dir.display()))?;
    }
    let mut failed = 0;
    for path in &a.images {
        let img = match load_rgb(path) {
            Ok(i) => i,
            Err(e) => {
                eprintln!("error: {e}");
                failed += 1;
                continue;
            }
        };
        let dets = detector.detect(&img)?;
        let j = to_json(path, img.width(), img.height(), &dets);
        if a.format == "json" {
            println!("{j}");
        } else {
            println!("{}: {} detections", path.display(), dets.len());
            for d in &dets {
                let name = d.class.map_or_else(
                    || d.source_name.clone().unwrap_or_default(),
                    |c| c.name().to_string(),
                );
                println!(
                    "  {name:<12} {:.3}  [{:.0}, {:.0}, {:.0}, {:.0}]",
                    d.score, d.bbox.x1, d.bbox.y1, d.bbox.x2, d.bbox.y2
                );
            }
        }
        if let Some(dir) = &a.out {
            let stem = path
                .file_stem()
                .map_or("image".into(), |s| s.to_string_lossy().into_owned());
            let jp = dir.join(format!("{stem}.json"));
            std::fs::write(&jp, serde_json::to_string_pretty(&j)?)
                .with_context(|| format!("cannot write `{}`", jp.display()))?;
            let pp = dir.join(format!("{stem}.png"));
            annotate(&img, &dets)
                .save(&pp)
                .with_context(|| format!("cannot write `{}`", pp.display()))?;
        }
    }
    Ok(i32::from(failed > 0))
}
