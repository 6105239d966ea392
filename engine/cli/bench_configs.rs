//! `roadctx bench configs --scene DIR`: the configuration study on the scene bench (the
//! paper's Tables 3 and 4). Frames are split: even frames train the learned gate, odd frames
//! evaluate every configuration. Each configuration runs in its own child process (this binary
//! with `--only NAME`) so its peak memory (VmHWM) is its own. Energy per frame is read from
//! RAPL (`/sys/class/powercap/intel-rapl:0/energy_uj`) when readable; otherwise it is the
//! process CPU time × [`WATTS_PER_CORE`], labelled an estimate.

use anyhow::{bail, Context as _};
use roadctx_fusion::context::Context;
use roadctx_fusion::gate::{Branch, Gate, GateTable};
use roadctx_fusion::pipeline::{
    bar_chart, mean_ap, CameraDetector, Pipeline, PipelineConfig, Scene,
};
use roadctx_fusion::training::{self, Training};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Assumed power of one busy core when RAPL is not readable (W): a server core's share of its
/// package TDP (e.g. 125 W / 12 cores ≈ 10 W).
pub const WATTS_PER_CORE: f64 = 10.0;

/// Run the configuration study.
#[derive(clap::Args)]
pub struct Args {
    /// Scene folder (from `roadctx synth`; `--context all` gives every context).
    #[arg(long)]
    pub scene: PathBuf,
    /// Output folder for `configs.md`, `configs.json`, `gate.json` and the PNG plots
    /// (default `SCENE/bench`).
    #[arg(short = 'o', long)]
    pub out: Option<PathBuf>,
    /// Run one configuration in this process and print its metrics as JSON (used internally).
    #[arg(long, hide = true)]
    pub only: Option<String>,
    /// Learned gate table for `--only` (used internally).
    #[arg(long, hide = true)]
    pub gate: Option<PathBuf>,
    /// Run every configuration in this process (peak memory is then the process's so far).
    #[arg(long)]
    pub in_process: bool,
    /// Train the learned gates on every frame of this scene instead of the even frames of
    /// `--scene` (a held-out check: e.g. another `roadctx synth --seed`).
    #[arg(long)]
    pub train_scene: Option<PathBuf>,
    /// The image detector of the camera branches: `background` (the fixed camera's
    /// background model), `edge` (Algorithm 2) or `onnx` (the `--model` detector; needs ONNX
    /// Runtime, see `scripts/install_onnxruntime.sh`).
    #[arg(long, default_value = "background", value_parser = ["background", "edge", "onnx"])]
    pub detector: String,
    /// Model config of `--detector onnx`.
    #[arg(long, default_value = roadctx_fusion::pipeline::DEFAULT_ONNX_MODEL)]
    pub model: PathBuf,
}

impl Args {
    /// The pipeline settings every configuration shares (its gate is set per configuration).
    fn pipeline(&self) -> PipelineConfig {
        PipelineConfig {
            camera_detector: match self.detector.as_str() {
                "edge" => CameraDetector::Edge,
                "onnx" => CameraDetector::Onnx,
                _ => CameraDetector::Background,
            },
            onnx_model: self.model.clone(),
            ..PipelineConfig::default()
        }
    }
}

fn configs(learned: &GateTable) -> Vec<(String, Gate)> {
    use Branch::*;
    let s = |v: &[Branch]| Gate::Static(v.to_vec());
    let mut v = vec![
        ("none: camera".to_string(), s(&[Camera])),
        ("none: lidar".into(), s(&[Lidar])),
        ("none: radar".into(), s(&[Radar])),
        ("early: L/R cameras".into(), s(&[Stereo])),
        ("early: camera+lidar".into(), s(&[CameraLidar])),
        ("early: radar+lidar".into(), s(&[RadarLidar])),
        ("late: camera, lidar".into(), s(&[Camera, Lidar])),
        ("late: radar, lidar".into(), s(&[Radar, Lidar])),
        (
            "late: camera, lidar, radar".into(),
            s(&[Camera, Lidar, Radar]),
        ),
        ("late: all 6 branches".into(), s(&Branch::ALL)),
    ];
    for k in 1..=3 {
        v.push((
            format!("selective: knowledge k={k}"),
            Gate::Table {
                table: GateTable::knowledge(),
                k,
            },
        ));
    }
    for k in 1..=3 {
        v.push((
            format!("selective: learned k={k}"),
            Gate::Table {
                table: learned.clone(),
                k,
            },
        ));
    }
    v.push((
        "selective: learned set".into(),
        Gate::Set {
            table: learned.clone(),
        },
    ));
    v
}

/// One configuration's numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ConfigResult {
    /// Name.
    pub name: String,
    /// mAP over the evaluation frames.
    pub map: Option<f64>,
    /// mAP per context.
    pub map_by_context: BTreeMap<String, Option<f64>>,
    /// Mean pipeline time per frame, ms.
    pub latency_ms: f64,
    /// Mean time of the detection stage per frame, ms.
    pub detect_ms: f64,
    /// Mean number of branches run per frame.
    pub branches_per_frame: f64,
    /// Peak resident memory, MB.
    pub peak_mb: Option<f64>,
    /// Energy per frame, J.
    pub energy_j: Option<f64>,
    /// Whether the energy is measured (RAPL) or an estimate.
    pub energy_source: String,
    /// (true context, γ's label) per evaluation frame.
    pub context_pairs: Vec<(Context, Context)>,
}

fn rapl_uj() -> Option<u64> {
    std::fs::read_to_string("/sys/class/powercap/intel-rapl:0/energy_uj")
        .ok()?
        .trim()
        .parse()
        .ok()
}

fn cpu_time_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ut: f64 = f.get(11)?.parse().ok()?;
    let st: f64 = f.get(12)?.parse().ok()?;
    Some((ut + st) / 100.0)
}

fn peak_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let l = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = l.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn eval_frames(scene: &Scene) -> (Vec<usize>, Vec<usize>) {
    let n = scene.manifest.frames.len();
    if n < 2 {
        return ((0..n).collect(), (0..n).collect());
    }
    ((0..n).step_by(2).collect(), (1..n).step_by(2).collect())
}

fn run_config(
    dir: &Path,
    name: &str,
    gate: Gate,
    base: PipelineConfig,
) -> anyhow::Result<ConfigResult> {
    let scene = Scene::open(dir)?;
    let (_, evals) = eval_frames(&scene);
    let gt = scene.ground_truth(&evals)?;
    let truth: Vec<Context> = scene.manifest.frames.iter().map(|f| f.context).collect();
    let cfg = PipelineConfig { gate, ..base };
    let mut p = Pipeline::new(scene.clone(), cfg);
    let (e0, c0) = (rapl_uj(), cpu_time_s());
    let mut dets = Vec::new();
    let (mut lat, mut det_ms, mut nb) = (0.0, 0.0, 0usize);
    let mut pairs = Vec::new();
    for &i in &evals {
        let r = p.frame(i)?;
        lat += r.times.total_ms;
        det_ms += r.times.detect_ms;
        nb += r.selected.len();
        pairs.push((r.truth, r.estimate.label()));
        dets.push((i, r.detections));
    }
    let n = evals.len().max(1) as f64;
    let (energy_j, energy_source) = match (e0, rapl_uj(), c0, cpu_time_s()) {
        (Some(a), Some(b), _, _) if b >= a => {
            (Some((b - a) as f64 / 1e6 / n), "RAPL package".to_string())
        }
        (_, _, Some(a), Some(b)) => (
            Some((b - a) * WATTS_PER_CORE / n),
            format!("estimate: CPU time × {WATTS_PER_CORE} W/core"),
        ),
        _ => (None, "unavailable".into()),
    };
    let mut by = BTreeMap::new();
    for c in Context::ALL {
        let fr: Vec<usize> = evals
            .iter()
            .copied()
            .filter(|&i| truth.get(i) == Some(&c))
            .collect();
        if fr.is_empty() {
            continue;
        }
        let g = scene.ground_truth(&fr)?;
        let d: Vec<_> = dets
            .iter()
            .filter(|(i, _)| fr.contains(i))
            .cloned()
            .collect();
        by.insert(c.name().to_string(), mean_ap(&g, &d));
    }
    Ok(ConfigResult {
        name: name.into(),
        map: mean_ap(&gt, &dets),
        map_by_context: by,
        latency_ms: lat / n,
        detect_ms: det_ms / n,
        branches_per_frame: nb as f64 / n,
        peak_mb: peak_mb(),
        energy_j,
        energy_source,
        context_pairs: pairs,
    })
}

/// Trains the learned gate ([`roadctx_fusion::training`]) on the even frames of `dir`, or on
/// every frame of `train_scene`.
pub fn train_gate(
    dir: &Path,
    train_scene: Option<&Path>,
    base: &PipelineConfig,
) -> anyhow::Result<Training> {
    let scene = Scene::open(train_scene.unwrap_or(dir))?;
    let train = match train_scene {
        Some(_) => (0..scene.manifest.frames.len()).collect(),
        None => eval_frames(&scene).0,
    };
    Ok(training::train_gate(&scene, &train, base)?)
}

fn fmt_opt(v: Option<f64>, d: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.d$}"))
}

fn table(rows: &[ConfigResult]) -> String {
    let ctxs: Vec<String> = Context::ALL
        .iter()
        .map(|c| c.name().to_string())
        .filter(|c| rows.iter().any(|r| r.map_by_context.contains_key(c)))
        .collect();
    let mut s = String::from("| configuration | mAP |");
    for c in &ctxs {
        s.push_str(&format!(" {c} |"));
    }
    s.push_str(" mean over contexts | branches/frame | latency (ms/frame) | detect (ms/frame) | peak memory (MB) | energy (J/frame) |\n|---|---|");
    for _ in &ctxs {
        s.push_str("---|");
    }
    s.push_str("---|---|---|---|---|---|\n");
    for r in rows {
        s.push_str(&format!(
            "| {} | {} |",
            r.name,
            fmt_opt(r.map.map(|m| 100.0 * m), 1)
        ));
        for c in &ctxs {
            s.push_str(&format!(
                " {} |",
                fmt_opt(
                    r.map_by_context
                        .get(c)
                        .copied()
                        .flatten()
                        .map(|m| 100.0 * m),
                    1
                )
            ));
        }
        s.push_str(&format!(
            " {} | {:.2} | {:.1} | {:.1} | {} | {} |\n",
            fmt_opt(context_mean(r).map(|m| 100.0 * m), 1),
            r.branches_per_frame,
            r.latency_ms,
            r.detect_ms,
            fmt_opt(r.peak_mb, 0),
            fmt_opt(r.energy_j, 3)
        ));
    }
    s
}

/// Mean of the per-context mAPs (each context counts once).
pub fn context_mean(r: &ConfigResult) -> Option<f64> {
    let v: Vec<f64> = r.map_by_context.values().flatten().copied().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn bar_plot(rows: &[(String, f64)], title: &str, path: &Path) -> anyhow::Result<()> {
    bar_chart(rows, title, "selective")
        .save(path)
        .with_context(|| format!("writing `{}`", path.display()))
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if let Some(name) = &a.only {
        let learned = match &a.gate {
            Some(p) => serde_json::from_str(
                &std::fs::read_to_string(p)
                    .with_context(|| format!("reading `{}`", p.display()))?,
            )
            .with_context(|| format!("`{}` is not a gate table", p.display()))?,
            None => GateTable::knowledge(),
        };
        let Some((n, g)) = configs(&learned).into_iter().find(|c| &c.0 == name) else {
            bail!("unknown configuration `{name}`");
        };
        let r = run_config(&a.scene, &n, g, a.pipeline())?;
        println!("{}", serde_json::to_string(&r)?);
        return Ok(0);
    }
    let out = a.out.clone().unwrap_or_else(|| a.scene.join("bench"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating `{}`", out.display()))?;
    match &a.train_scene {
        Some(t) => eprintln!("training the learned gates on `{}` …", t.display()),
        None => eprintln!("training the learned gates on the even frames …"),
    }
    let trained = train_gate(&a.scene, a.train_scene.as_deref(), &a.pipeline())?;
    let learned = trained.table.clone();
    let gate_path = out.join("gate.json");
    std::fs::write(&gate_path, serde_json::to_string_pretty(&learned)?)?;
    std::fs::write(
        out.join("training.json"),
        serde_json::to_string_pretty(&trained)?,
    )?;
    let mut rows = Vec::new();
    let exe = std::env::current_exe()?;
    for (name, gate) in configs(&learned) {
        eprintln!("{name} …");
        let r = if a.in_process {
            run_config(&a.scene, &name, gate, a.pipeline())?
        } else {
            let o = std::process::Command::new(&exe)
                .args(["bench", "configs", "--scene"])
                .arg(&a.scene)
                .args(["--only", &name, "--gate"])
                .arg(&gate_path)
                .args(["--detector", &a.detector, "--model"])
                .arg(&a.model)
                .output()
                .with_context(|| format!("running `{}`", exe.display()))?;
            if !o.status.success() {
                bail!(
                    "configuration `{name}` failed: {}",
                    String::from_utf8_lossy(&o.stderr)
                );
            }
            serde_json::from_slice(&o.stdout)
                .with_context(|| format!("reading the result of `{name}`"))?
        };
        rows.push(r);
    }
    let mut md = table(&rows);
    if let Some(r) = rows.first() {
        md.push_str("\nContext identification γ on the evaluation frames (correct / frames):\n\n| context | accuracy |\n|---|---|\n");
        for (c, ok, n) in roadctx_fusion::context::accuracy_by_context(&r.context_pairs) {
            let name = c.map_or("overall".to_string(), |c| c.name().to_string());
            md.push_str(&format!(
                "| {name} | {ok}/{n} ({:.0}%) |\n",
                100.0 * ok as f64 / n.max(1) as f64
            ));
        }
        md.push_str(&format!("\nEnergy: {}.\n", r.energy_source));
    }
    println!("{md}");
    std::fs::write(out.join("configs.md"), &md)?;
    std::fs::write(
        out.join("configs.json"),
        serde_json::to_string_pretty(&rows)?,
    )?;
    let m: Vec<(String, f64)> = rows
        .iter()
        .map(|r| (r.name.clone(), 100.0 * context_mean(r).unwrap_or(0.0)))
        .collect();
    bar_plot(&m, "mAP (%), mean over contexts", &out.join("map.png"))?;
    let l: Vec<(String, f64)> = rows
        .iter()
        .map(|r| (r.name.clone(), r.latency_ms))
        .collect();
    bar_plot(&l, "latency (ms per frame)", &out.join("latency.png"))?;
    let e: Vec<(String, f64)> = rows
        .iter()
        .map(|r| (r.name.clone(), r.energy_j.unwrap_or(0.0)))
        .collect();
    bar_plot(&e, "energy (J per frame)", &out.join("energy.png"))?;
    eprintln!("wrote {}", out.display());
    Ok(0)
}
