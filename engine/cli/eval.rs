//! `roadctx eval`: accuracy of detections against ground truth (COCO, VOC, KITTI protocols).

use anyhow::Context;
use roadctx_fusion::eval::curves::{sensitivity_vs_fppf, Curve, Series};
use roadctx_fusion::eval::{coco, kitti, load_coco_dets, load_coco_gt, mean_ap, voc, GroundTruth};
use std::path::{Path, PathBuf};

/// Evaluate detections.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// AP per class and mAP of detections against ground truth.
    ///
    /// COCO JSON (`--gt` with images/categories/annotations, `--det` a results list) for the
    /// `coco`, `voc` and `voc07` protocols; KITTI label folders for `kitti`. `coco` prints
    /// pycocotools' 12 summary numbers; `voc07` is the 11-point VOC2007 AP, `voc` the
    /// all-point VOC2010+ AP (both at IoU > 0.5, pixel-inclusive); `kitti` prints R11 and R40
    /// at Easy/Moderate/Hard. `--out DIR` writes curves as CSV and PNG: precision–recall,
    /// sensitivity against false positives per frame, AP against the IoU threshold.
    Detections(DetArgs),
}

#[derive(clap::Args)]
struct DetArgs {
    /// Ground truth: COCO JSON file, or KITTI label folder.
    #[arg(long)]
    gt: PathBuf,
    /// Detections: COCO results JSON file, or KITTI label folder (16th field: score).
    #[arg(long)]
    det: PathBuf,
    /// Protocol.
    #[arg(long, default_value = "coco", value_parser = ["coco", "voc", "voc07", "kitti"])]
    protocol: String,
    /// IoU threshold (voc, voc07: default 0.5; kitti: overrides the per-class defaults).
    #[arg(long)]
    iou: Option<f64>,
    /// KITTI classes to evaluate.
    #[arg(long, value_delimiter = ',', default_value = "Car,Pedestrian,Cyclist")]
    classes: Vec<String>,
    /// Folder for curves (CSV and PNG).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Output: `text` or `json`.
    #[arg(long, default_value = "text", value_parser = ["text", "json"])]
    format: String,
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let What::Detections(a) = a.what;
    if let Some(t) = a.iou {
        if !(0.0..=1.0).contains(&t) {
            anyhow::bail!("`--iou` = {t} must be in [0, 1]");
        }
    }
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create `{}`", dir.display()))?;
    }
    let report = if a.protocol == "kitti" {
        run_kitti(&a)?
    } else {
        run_coco_json(&a)?
    };
    if a.format == "json" {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(0)
}

fn fmt_ap(v: Option<f64>) -> String {
    v.map_or("   n/a".into(), |x| format!("{x:.4}"))
}

fn write_curve(dir: &Path, stem: &str, c: &Curve) -> anyhow::Result<()> {
    c.write_csv(&dir.join(format!("{stem}.csv")))?;
    c.write_png(&dir.join(format!("{stem}.png")), 640, 480)?;
    Ok(())
}

fn run_coco_json(a: &DetArgs) -> anyhow::Result<serde_json::Value> {
    let gt = load_coco_gt(&a.gt)?;
    let dets = load_coco_dets(&a.det, &gt)?;
    let text = a.format == "text";
    let report = match a.protocol.as_str() {
        "coco" => {
            let e = coco::evaluate(&gt, &dets, &coco::CocoParams::default());
            let per_class: Vec<(String, f64, f64)> = e
                .cat_ids
                .iter()
                .enumerate()
                .map(|(k, &c)| (gt.category_name(c), e.ap_class(k), e.ap_at(0, k)))
                .collect();
            if text {
                for (name, v) in coco::STAT_NAMES.iter().zip(e.stats.iter()) {
                    println!("{name:<22} {v:8.4}");
                }
                println!("\n{:<16} {:>10} {:>8}", "class", "AP@[.5:.95]", "AP@.5");
                for (n, ap, ap50) in &per_class {
                    println!("{n:<16} {ap:>10.4} {ap50:>8.4}");
                }
            }
            serde_json::json!({
                "protocol": "coco",
                "stats": coco::STAT_NAMES.iter().zip(e.stats.iter()).map(|(n, v)| serde_json::json!({"name": n, "value": v})).collect::<Vec<_>>(),
                "per_class": per_class.iter().map(|(n, ap, ap50)| serde_json::json!({"class": n, "ap": ap, "ap50": ap50})).collect::<Vec<_>>(),
            })
        }
        p => {
            let metric = if p == "voc07" {
                voc::VocMetric::Voc07
            } else {
                voc::VocMetric::AllPoint
            };
            let thr = a.iou.unwrap_or(0.5);
            let res = voc::evaluate(&gt, &dets, thr, metric);
            let aps: Vec<Option<f64>> = res.iter().map(|c| c.ap).collect();
            let m = mean_ap(&aps);
            if text {
                println!("{:<16} {:>6} {:>8}", "class", "npos", "AP");
                for c in &res {
                    println!(
                        "{:<16} {:>6} {:>8}",
                        gt.category_name(c.category_id),
                        c.npos,
                        fmt_ap(c.ap)
                    );
                }
                println!("{:<16} {:>6} {:>8}", "mAP", "", fmt_ap(m));
            }
            serde_json::json!({
                "protocol": p, "iou": thr,
                "per_class": res.iter().map(|c| serde_json::json!({"class": gt.category_name(c.category_id), "npos": c.npos, "ap": c.ap})).collect::<Vec<_>>(),
                "map": m,
            })
        }
    };
    if let Some(dir) = &a.out {
        coco_json_curves(dir, &gt, &dets)?;
        if text {
            println!(
                "\ncurves written to `{}` (pr, sensitivity_fppf, ap_vs_iou; .csv and .png)",
                dir.display()
            );
        }
    }
    Ok(report)
}

fn coco_json_curves(
    dir: &Path,
    gt: &GroundTruth,
    dets: &[roadctx_fusion::eval::DetBox],
) -> anyhow::Result<()> {
    let res = voc::evaluate(gt, dets, 0.5, voc::VocMetric::AllPoint);
    let frames = gt.images.len();
    let pr = Curve {
        title: "precision-recall (iou 0.5)".into(),
        x_label: "recall".into(),
        y_label: "precision".into(),
        series: res
            .iter()
            .filter(|c| c.npos > 0)
            .map(|c| Series {
                name: gt.category_name(c.category_id),
                points: c
                    .recall
                    .iter()
                    .copied()
                    .zip(c.precision.iter().copied())
                    .collect(),
            })
            .collect(),
    };
    write_curve(dir, "pr", &pr)?;
    let fppf = Curve {
        title: "sensitivity vs fp per frame".into(),
        x_label: "false positives per frame".into(),
        y_label: "sensitivity".into(),
        series: res
            .iter()
            .filter(|c| c.npos > 0)
            .map(|c| Series {
                name: gt.category_name(c.category_id),
                points: sensitivity_vs_fppf(&c.recall, &c.is_fp, frames),
            })
            .collect(),
    };
    write_curve(dir, "sensitivity_fppf", &fppf)?;
    let params = coco::CocoParams {
        iou_thrs: coco::linspace(0.05, 0.95, 19),
        ..coco::CocoParams::default()
    };
    let e = coco::evaluate(gt, dets, &params);
    let apiou = Curve {
        title: "ap vs iou threshold".into(),
        x_label: "iou threshold".into(),
        y_label: "ap".into(),
        series: vec![Series {
            name: "map (coco 101-point)".into(),
            points: e.ap_vs_iou().into_iter().filter(|p| p.1 >= 0.0).collect(),
        }],
    };
    write_curve(dir, "ap_vs_iou", &apiou)?;
    Ok(())
}

fn run_kitti(a: &DetArgs) -> anyhow::Result<serde_json::Value> {
    let gts = kitti::load_folder(&a.gt)?;
    let dts = kitti::load_folder(&a.det)?;
    let res = kitti::evaluate(&gts, &dts, &a.classes, a.iou);
    if a.format == "text" {
        println!(
            "{:<12} {:<9} {:>5} {:>6} {:>8} {:>8}",
            "class", "level", "iou", "gt", "AP R11", "AP R40"
        );
        for r in &res {
            println!(
                "{:<12} {:<9} {:>5.2} {:>6} {:>8} {:>8}",
                r.class,
                r.difficulty,
                r.min_overlap,
                r.num_valid_gt,
                r.ap_r11.map_or("n/a".into(), |v| format!("{v:.2}")),
                r.ap_r40.map_or("n/a".into(), |v| format!("{v:.2}"))
            );
        }
    }
    if let Some(dir) = &a.out {
        let pr = Curve {
            title: "kitti precision-recall (moderate)".into(),
            x_label: "recall".into(),
            y_label: "precision".into(),
            series: res
                .iter()
                .filter(|r| r.difficulty == "moderate" && r.num_valid_gt > 0)
                .map(|r| Series {
                    name: r.class.clone(),
                    points: r
                        .recall
                        .iter()
                        .copied()
                        .zip(r.precision.iter().copied())
                        .filter(|p| p.0 > 0.0)
                        .collect(),
                })
                .collect(),
        };
        write_curve(dir, "pr", &pr)?;
        let thrs: Vec<f64> = (1..=19).map(|i| f64::from(i) * 0.05).collect();
        let apiou = Curve {
            title: "kitti ap r40 vs iou (moderate)".into(),
            x_label: "iou threshold".into(),
            y_label: "ap".into(),
            series: a
                .classes
                .iter()
                .map(|c| Series {
                    name: c.clone(),
                    points: thrs
                        .iter()
                        .filter_map(|&t| {
                            kitti::evaluate_class(&gts, &dts, c, 1, t)
                                .ap_r40
                                .map(|v| (t, v / 100.0))
                        })
                        .collect(),
                })
                .collect(),
        };
        write_curve(dir, "ap_vs_iou", &apiou)?;
    }
    Ok(serde_json::json!({
        "protocol": "kitti",
        "per_class": res.iter().map(|r| serde_json::json!({
            "class": r.class, "difficulty": r.difficulty, "min_overlap": r.min_overlap,
            "num_valid_gt": r.num_valid_gt, "ap_r11": r.ap_r11, "ap_r40": r.ap_r40})).collect::<Vec<_>>(),
    }))
}
