//! `roadctx run`: a scene folder of raw sensor files through the whole pipeline — readers,
//! context γ, gate ρ, the selected detection branches, box fusion, decision fusion — into the
//! store, then the rules, with per-stage timings, annotated frames and an event summary.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use roadctx::flow::perceive::Perceiver;
use roadctx::flow::rules::{check_dir, CheckedSet, EvaluatorFactory, Event, Status};
use roadctx::flow::runtime::RuntimeFactory;
use roadctx::store::{Store, StoreConfig};
use roadctx::writer::{FrameWriter, WriterConfig};
use roadctx_fusion::context::Context;
use roadctx_fusion::detect::draw;
use roadctx_fusion::gate::Branch;
use roadctx_fusion::pipeline::{PipelineConfig, Scene, StageTimes};
use roadctx_fusion::track::{
    clear_mot, mot_ignored, scene_ground_truth, Labelled, MatchBy, MotReport, MotSummary,
};

/// Run a scene folder (the layout of `docs/scene-layout.md`) end to end.
#[derive(clap::Args)]
pub struct Args {
    /// Scene folder (made by `roadctx synth` or laid out the same way).
    pub scene: PathBuf,
    /// Rules folder (every `*.rules` file in it); default: `rules`, or the standard rules
    /// built into roadctx when there is no `rules` folder here.
    #[arg(long)]
    pub rules: Option<PathBuf>,
    /// Store directory (created if missing).
    #[arg(long, default_value = "roadctx-data")]
    pub db: PathBuf,
    /// Unit id written as the records' `source`.
    #[arg(long, default_value = "rsu-demo")]
    pub unit: String,
    /// Folder for annotated frames (PNG); default `SCENE/annotated`.
    #[arg(long)]
    pub frames_out: Option<PathBuf>,
    /// The scene's track file (`roadctx synth --tracks`): score the object ids against it
    /// (CLEAR-MOT: id switches, fragmentations, MOTA, tracks covered by one id; IDF1).
    #[arg(long, value_name = "TRACKS.jsonl")]
    pub truth_tracks: Option<PathBuf>,
    /// Perceive as a live unit does (`roadctx serve` with `[sensors]`): no frame is read
    /// ahead, so the camera's background model learns the view from the frames already seen.
    #[arg(long)]
    pub live: bool,
    /// Also write every event transition as one JSON line (`-`: stdout): the message
    /// `roadctx serve` stores and publishes.
    #[arg(long, value_name = "FILE")]
    pub events: Option<PathBuf>,
    /// Leave out the line per event transition on stderr (the demo prints its own summary).
    #[arg(skip)]
    pub quiet: bool,
}

/// What one frame was, for a run's summary.
pub struct FrameNote {
    /// The frame's index in the scene.
    pub frame: usize,
    /// The context the scene rendered the frame under.
    pub truth: Context,
    /// γ's estimate, as the bench context the gates are keyed by.
    pub estimated: Context,
    /// The branches ρ selected.
    pub branches: Vec<Branch>,
}

/// What a run produced, for the demo's closing lines.
pub struct RunSummary {
    /// Frames processed.
    pub frames: usize,
    /// Records stored.
    pub records: u64,
    /// Every transition, in order.
    pub transitions: Vec<Event>,
    /// Where the annotated frames are.
    pub frames_dir: PathBuf,
    /// Object ids scored against `--truth-tracks` (IoU ≥ 0.5 in the left image).
    pub mot: Option<MotReport>,
    /// Each perceived frame's context and the gate's choice.
    pub notes: Vec<FrameNote>,
    /// Frames that could not be perceived (a sensor file missing or malformed), each with
    /// why; they gave no records and count as frames without detections in the scores.
    pub skipped: Vec<(usize, String)>,
}

/// Loads the rules folder.
pub fn load_rules(dir: &Path) -> anyhow::Result<CheckedSet> {
    let set = check_dir(dir).with_context(|| format!("rules in `{}`", dir.display()))?;
    if !set.warnings.trim().is_empty() {
        eprintln!("{}", set.warnings.trim_end());
    }
    Ok(set)
}

/// Runs the whole pipeline over a scene; prints progress and per-stage timings on stderr.
pub fn run_scene(a: &Args) -> anyhow::Result<RunSummary> {
    let rules_dir = super::std_rules::RulesDir::resolve(a.rules.clone())?;
    let set = load_rules(&rules_dir.path)?;
    // the scene's lanes (written by `roadctx synth`): the tracker assigns them, and the rules
    // know lane widths from frame 0
    let site = Some(a.scene.join("site.geojson")).filter(|p| p.exists());
    let mut rules = RuntimeFactory {
        site: site.clone(),
        ..Default::default()
    }
    .build(&set)
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let store = Store::open(&a.db, &StoreConfig::default())?;
    // records and events go to the writer thread: a frame never waits on the disk
    let mut writer = FrameWriter::new(store, WriterConfig::default());
    let config = PipelineConfig {
        live: a.live,
        ..PipelineConfig::default()
    };
    let mut perceiver = Perceiver::open(&a.scene, config, Some(&a.unit), site.as_deref())?;
    let mut events_out = a.events.as_deref().map(super::event_output).transpose()?;
    let n = perceiver.pipeline.scene.manifest.frames.len();
    let frames_dir = a
        .frames_out
        .clone()
        .unwrap_or_else(|| a.scene.join("annotated"));
    std::fs::create_dir_all(&frames_dir).with_context(|| format!("`{}`", frames_dir.display()))?;
    let bar = std::io::stderr()
        .is_terminal()
        .then(|| indicatif::ProgressBar::new(n as u64));
    let mut sum = StageTimes::default();
    let mut store_ms = 0.0;
    let mut rules_ms = 0.0;
    let mut records = 0u64;
    let mut transitions = Vec::new();
    let mut hyp: Vec<Vec<Labelled>> = Vec::with_capacity(n);
    let mut notes = Vec::with_capacity(n);
    let mut skipped = Vec::new();
    for i in 0..n {
        // a frame that cannot be perceived is skipped, as the daemon skips it: the frames
        // before and after it keep their records, events and annotated images
        let p = match perceiver.frame(i) {
            Ok(p) => p,
            Err(e) => {
                let line = format!("roadctx run: frame {i:06} skipped: {e}");
                match &bar {
                    Some(b) => b.suspend(|| eprintln!("{line}")),
                    None => eprintln!("{line}"),
                }
                skipped.push((i, e.to_string()));
                hyp.push(Vec::new());
                if let Some(b) = &bar {
                    b.inc(1);
                }
                continue;
            }
        };
        let r = &p.result;
        notes.push(FrameNote {
            frame: i,
            truth: r.truth,
            estimated: r.estimate.label(),
            branches: r.selected.iter().map(|(b, _)| *b).collect(),
        });
        hyp.push(
            r.fused
                .objects
                .iter()
                .map(|o| Labelled {
                    id: o.id.clone(),
                    bbox: o.bbox,
                    xy_m: Some(o.position_m),
                })
                .collect(),
        );
        records += p.records.len() as u64;
        let t = std::time::Instant::now();
        // the validated lines go to the rules as they are (each parsed once, there)
        let lines: Vec<(&str, i64)> = p
            .records
            .iter()
            .map(|r| (r.line.as_str(), r.key.ts_us))
            .collect();
        let fired = rules.eval_lines(&lines);
        rules_ms += t.elapsed().as_secs_f64() * 1e3;
        annotate(&perceiver.pipeline.scene, i, r, &fired, &frames_dir)?;
        add(&mut sum, &r.times);
        let t = std::time::Instant::now();
        let events: Vec<_> = fired.iter().map(Event::store_row).collect();
        writer.submit(p.records, events)?;
        store_ms += t.elapsed().as_secs_f64() * 1e3;
        for t in fired.iter().filter(|_| !a.quiet) {
            let line = describe(t);
            match &bar {
                Some(b) => b.suspend(|| eprintln!("{line}")),
                None => eprintln!("{line}"),
            }
        }
        write_events(&mut events_out, &fired)?;
        transitions.extend(fired);
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    let last = rules.finish();
    for t in last.iter().filter(|_| !a.quiet) {
        eprintln!("{}", describe(t));
    }
    writer.submit(Vec::new(), last.iter().map(Event::store_row).collect())?;
    write_events(&mut events_out, &last)?;
    if let Some(mut o) = events_out {
        std::io::Write::flush(&mut o)?;
    }
    transitions.extend(last);
    // every record and event durable before the summary says they are stored
    let written = writer.finish()?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    // the means are over the frames perceived (a skipped frame has no stage times)
    let perceived = n - skipped.len();
    let per = |x: f64| x / perceived.max(1) as f64;
    eprintln!(
        "{perceived} frames perceived; mean per frame: read {:.1} ms, context {:.1} ms, gate {:.2} ms, detect {:.1} ms, box fusion {:.2} ms, decision {:.2} ms, store queue {:.2} ms, rules {:.3} ms (pipeline total {:.1} ms); store: {} group commit(s), frame wait for durability p99 {:.1} ms",
        per(sum.read_ms),
        per(sum.context_ms),
        per(sum.gate_ms),
        per(sum.detect_ms),
        per(sum.fusion_ms),
        per(sum.decision_ms),
        per(store_ms),
        per(rules_ms),
        per(sum.total_ms),
        written.groups,
        written.wait_quantile_ms(0.99)
    );
    let mot = match &a.truth_tracks {
        Some(t) => {
            let m = score_ids(&perceiver.pipeline.scene, t, hyp, MatchBy::Iou(0.5))?;
            eprintln!("{}", describe_mot(&m.summary));
            Some(m)
        }
        None => None,
    };
    Ok(RunSummary {
        frames: n,
        records,
        transitions,
        frames_dir,
        mot,
        notes,
        skipped,
    })
}

/// CLEAR-MOT of the run's object ids against the scene's track file (`by`: IoU in the left
/// image, or ground-plane distance). Labels lower than 25 px at KITTI scale or fully occluded (level 2) are "don't
/// care": missing them is no miss, and a hypothesis on them is no false positive.
pub fn score_ids(
    scene: &Scene,
    tracks: &Path,
    hyp: Vec<Vec<Labelled>>,
    by: MatchBy,
) -> anyhow::Result<MotReport> {
    let t_s: Vec<f64> = scene.manifest.frames.iter().map(|f| f.t_s).collect();
    let gt = scene_ground_truth(&scene.dir, tracks, &t_s)?;
    let min_h = 25.0 * f64::from(scene.manifest.image_size[0]) / 1242.0;
    let ignore = mot_ignored(&gt, min_h);
    let frames: Vec<(Vec<Labelled>, Vec<Labelled>)> = gt
        .into_iter()
        .map(|f| {
            f.into_iter()
                .map(|g| Labelled {
                    id: g.id,
                    bbox: g.bbox,
                    xy_m: Some(g.xy_m),
                })
                .collect()
        })
        .zip(hyp)
        .collect();
    Ok(clear_mot(&frames, &ignore, by))
}

/// One line of CLEAR-MOT numbers.
pub fn describe_mot(m: &MotSummary) -> String {
    format!(
        "object ids vs the track file: {} id switches, {} fragmentations, MOTA {:.3}, IDF1 {:.3}, {}/{} tracks covered by one id for >= 90 % of their frames, {} ids matched ({} matches, {} misses, {} false positives of {} ground-truth objects)",
        m.id_switches,
        m.fragmentations,
        m.mota,
        m.idf1,
        m.covered_90,
        m.gt_tracks,
        m.hypothesis_ids,
        m.matches,
        m.misses,
        m.false_positives,
        m.gt
    )
}

/// One JSON line per transition (`--events`).
fn write_events(out: &mut Option<Box<dyn std::io::Write>>, fired: &[Event]) -> anyhow::Result<()> {
    if let Some(o) = out {
        for t in fired {
            let mut line = t.to_json();
            line.push('\n');
            std::io::Write::write_all(o, line.as_bytes())?;
        }
    }
    Ok(())
}

fn add(sum: &mut StageTimes, t: &StageTimes) {
    sum.read_ms += t.read_ms;
    sum.context_ms += t.context_ms;
    sum.gate_ms += t.gate_ms;
    sum.detect_ms += t.detect_ms;
    sum.fusion_ms += t.fusion_ms;
    sum.decision_ms += t.decision_ms;
    sum.total_ms += t.total_ms;
}

/// One line per event transition.
pub fn describe(t: &Event) -> String {
    let phase = t.status.as_str();
    let when = chrono::DateTime::from_timestamp_micros(t.ts_us)
        .map(|d| d.to_rfc3339_opts(chrono::SecondsFormat::Millis, true))
        .unwrap_or_default();
    let objects = serde_json::to_string(&t.objects).unwrap_or_default();
    let fields = serde_json::to_string(&t.fields).unwrap_or_default();
    format!(
        "{when} {phase:<6} {} [{}] objects {objects} {fields}",
        t.rule, t.id
    )
}

/// Writes the left camera frame with the fused boxes, the context and fired events.
fn annotate(
    scene: &Scene,
    i: usize,
    r: &roadctx_fusion::pipeline::FrameResult,
    fired: &[Event],
    dir: &Path,
) -> anyhow::Result<()> {
    let src = scene.dir.join("image_2").join(format!("{i:06}.png"));
    let mut img = roadctx_fusion::sensors::camera::read_image(&src)?.to_rgb8();
    let green = image::Rgb([40, 220, 60]);
    for d in &r.detections {
        let b = &d.bbox;
        draw::draw_rect(
            &mut img,
            b.x1 as i64,
            b.y1 as i64,
            b.x2 as i64,
            b.y2 as i64,
            2,
            green,
        );
    }
    let ctx = format!(
        "{:?} / {:?} / {:?}",
        r.estimate.weather, r.estimate.light, r.estimate.road
    );
    draw::draw_text(
        &mut img,
        4,
        4,
        &format!("frame {i}  {ctx}"),
        2,
        image::Rgb([255, 255, 0]),
    );
    for (k, t) in fired.iter().enumerate() {
        let msg = format!("{:?} {}", t.status, t.rule);
        draw::draw_text(
            &mut img,
            4,
            24 + 16 * k as i64,
            &msg,
            2,
            image::Rgb([255, 60, 60]),
        );
    }
    let out = dir.join(format!("{i:06}.png"));
    img.save(&out)
        .with_context(|| format!("writing `{}`", out.display()))?;
    Ok(())
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let s = run_scene(&a)?;
    let starts = s
        .transitions
        .iter()
        .filter(|t| t.status == Status::Start)
        .count();
    let skipped = match s.skipped.len() {
        0 => String::new(),
        k => format!(" ({k} skipped: a sensor file missing or malformed)"),
    };
    println!(
        "{} frames{skipped}, {} records into `{}`, {} events started; annotated frames in `{}`",
        s.frames,
        s.records,
        a.db.display(),
        starts,
        s.frames_dir.display()
    );
    Ok(i32::from(!s.skipped.is_empty()))
}
