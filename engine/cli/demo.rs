//! `roadctx demo`: builds the bundled demo scene — rain, then clear; two lane changes; a
//! truck stopping in the rightmost lane with a car and a van queued behind it, near enough
//! to the unit that it sees all three — and runs it end to end
//! (`roadctx run`) on an embedded store in a folder it creates, then tells the story: a
//! summary (contexts, the gate's choices, tracks, events per rule), the traffic events with
//! the scripted road user behind each object id, the `hypothesis_*` events counted (and how
//! many of them are on a scripted road user; `--verbose` lists every transition), and where the rules, the annotated frames, the
//! scene and the store are.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use roadctx::flow::rules::{Event, Status};
use roadctx_fusion::synth::{write_scene, Context, SceneSpec};

use super::run::RunSummary;

/// Build and run the bundled demo scene.
#[derive(clap::Args)]
pub struct Args {
    /// Folder for the scene, the store and the annotated frames (created; reused if present).
    #[arg(long, default_value = "roadctx-demo")]
    dir: PathBuf,
    /// Rules folder; default: `rules`, or the standard rules built into roadctx (written to
    /// `DIR/rules`) when there is no `rules` folder here.
    #[arg(long)]
    rules: Option<PathBuf>,
    /// Frames at 10 Hz (the first half in rain, the second clear). 16 s by default: the
    /// truck stands still from 3 s and `congestion`'s standstill hold is 10 s, so
    /// `stationary_blocker` needs at least 130 frames.
    #[arg(long, default_value_t = 160)]
    frames: usize,
    /// Image scale against KITTI's 1242×375.
    #[arg(long, default_value_t = 0.5)]
    scale: f64,
    /// Also list every event transition (the `hypothesis_*` ones too) as it happens.
    #[arg(long)]
    verbose: bool,
}

/// Lateral position of lane `k` in the sensor frame (lanes 0 and 1 drive away).
fn lane_y(k: f64) -> f64 {
    roadctx_fusion::synth::FIRST_LANE_Y_M + k * roadctx_fusion::synth::LANE_WIDTH_M
}

/// Smooth step from 0 to 1 between `t0` and `t1`.
fn ramp(t: f64, t0: f64, t1: f64) -> f64 {
    let x = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Position along the road of a vehicle braking from `v0` at `t_brake` to a stop at `x_stop`.
fn braking(t: f64, x0: f64, v0: f64, x_stop: f64) -> f64 {
    // constant speed until it must brake, then constant deceleration to x_stop over 12 m (or
    // what is left of the way)
    let brake_len = (x_stop - x0).clamp(1.0, 12.0);
    let t_brake = ((x_stop - brake_len - x0) / v0).max(0.0);
    if t < t_brake {
        return x0 + v0 * t;
    }
    let a = v0 * v0 / (2.0 * brake_len);
    let dt = (t - t_brake).min(v0 / a);
    x0 + v0 * t_brake + v0 * dt - 0.5 * a * dt * dt
}

/// The demo traffic as a track file (`docs/scene-layout.md`, "Track files").
fn demo_tracks(duration_s: f64) -> String {
    let mut out = String::new();
    let mut t = 0.0;
    while t <= duration_s + 1e-9 {
        let mut put = |id: &str, class: &str, x: f64, y: f64| {
            let _ = writeln!(
                out,
                r#"{{"t_s":{t:.2},"id":"{id}","class":"{class}","x_m":{x:.3},"y_m":{y:.3}}}"#
            );
        };
        // the blocker: a truck braking to a standstill in lane 0 (the rightmost, 5.25 m to the
        // right of the unit), and the queue behind it, near enough that the unit sees the
        // three side by side in the image rather than one behind the other
        // (all three in view from the first frame, standing still from about 3 s)
        put("truck-1", "truck", braking(t, 18.0, 8.0, 30.0), lane_y(0.0));
        put("car-2", "car", braking(t, 10.0, 6.0, 21.5), lane_y(0.0));
        put("van-3", "van", braking(t, 8.5, 5.0, 14.5), lane_y(0.0));
        // lane changes: a car overtaking the queue in lane 1 cuts into lane 0 past the truck,
        // an oncoming car moves from lane 2 to lane 3
        put(
            "car-4",
            "car",
            10.0 + 9.0 * t,
            lane_y(1.0) - 3.5 * ramp(t, 5.2, 6.8),
        );
        put(
            "car-5",
            "car",
            70.0 - 8.0 * t,
            lane_y(2.0) + 3.5 * ramp(t, 1.5, 3.0),
        );
        // a pedestrian on the far kerb
        put("ped-6", "pedestrian", 14.0 + 1.3 * t, lane_y(3.0) + 3.0);
        t += 0.5;
    }
    out
}

/// Runs the verb.
pub fn run(a: Args) -> anyhow::Result<i32> {
    let scene = a.dir.join("scene");
    let db = a.dir.join("store");
    let tracks = a.dir.join("tracks.jsonl");
    if !scene.join("scene.json").exists() {
        std::fs::create_dir_all(&a.dir)
            .with_context(|| format!("creating `{}`", a.dir.display()))?;
        std::fs::write(&tracks, demo_tracks(a.frames as f64 / 10.0))?;
        eprintln!(
            "rendering the demo scene ({} frames, rain then clear) into `{}`",
            a.frames,
            scene.display()
        );
        let spec = SceneSpec {
            contexts: vec![Context::Rain, Context::Clear],
            frames: a.frames,
            seed: 2026,
            scale: a.scale,
            siren_from_frame: None,
            tracks: Some(tracks.clone()),
        };
        write_scene(&spec, &scene)?;
    }
    if db.exists() {
        std::fs::remove_dir_all(&db).with_context(|| format!("clearing `{}`", db.display()))?;
    }
    let rules = match &a.rules {
        Some(r) => r.clone(),
        None if Path::new(super::std_rules::DEFAULT_DIR).is_dir() => {
            PathBuf::from(super::std_rules::DEFAULT_DIR)
        }
        None => {
            let r = a.dir.join("rules");
            super::std_rules::write_to(&r)?;
            eprintln!(
                "no `{}` folder here: using the standard rules built into roadctx (written to `{}`)",
                super::std_rules::DEFAULT_DIR,
                r.display()
            );
            r
        }
    };
    let run = super::run::Args {
        scene: scene.clone(),
        rules: Some(rules.clone()),
        db: db.clone(),
        unit: "rsu-demo".into(),
        frames_out: Some(a.dir.join("annotated")),
        truth_tracks: tracks.exists().then(|| tracks.clone()),
        quiet: !a.verbose,
        live: false,
        events: None,
    };
    let s = super::run::run_scene(&run)?;
    print_summary(&s);
    println!(
        "traffic events (lane crossings, congestion; {}), each object id with the scripted road user behind it:",
        if a.verbose {
            "start, update, end"
        } else {
            "start and end"
        }
    );
    let listed = |t: &&Event| a.verbose || t.status != Status::Update;
    for t in s
        .transitions
        .iter()
        .filter(|t| !is_hypothesis(t))
        .filter(listed)
    {
        println!("  {}{}", super::run::describe(t), truth(&s, t));
    }
    let hyp: Vec<&Event> = s.transitions.iter().filter(|t| is_hypothesis(t)).collect();
    let phases = |p: Status| hyp.iter().filter(|t| t.status == p).count();
    // a start whose object is a scripted road user (matched to one in the track file)
    let on_truth = hyp
        .iter()
        .filter(|t| t.status == Status::Start)
        .filter(|t| {
            s.mot
                .as_ref()
                .is_some_and(|m| objects_of(t).iter().all(|o| m.identity.contains_key(*o)))
        })
        .count();
    println!(
        "hypothesis events (decision fusion): {} started ({on_truth} on a scripted road user), {} updated, {} ended{}",
        phases(Status::Start),
        phases(Status::Update),
        phases(Status::End),
        if a.verbose {
            " (every transition is listed on stderr above)"
        } else {
            " (not listed; `--verbose` lists every transition)"
        }
    );
    println!("rules:            {}", shown(&rules));
    println!("scene:            {}", shown(&scene));
    println!("annotated frames: {}", shown(&s.frames_dir));
    println!(
        "store:            {} ({} records; try `roadctx query --db {} --limit 5`)",
        shown(&db),
        s.records,
        db.display()
    );
    Ok(i32::from(!s.skipped.is_empty()))
}

fn is_hypothesis(t: &Event) -> bool {
    t.rule.starts_with("hypothesis")
}

/// The object ids an event names.
fn objects_of(t: &Event) -> Vec<&str> {
    t.objects.iter().map(String::as_str).collect()
}

/// Which scripted road user each object id of the event was, from the scene's track file.
fn truth(s: &RunSummary, t: &Event) -> String {
    let Some(m) = &s.mot else {
        return String::new();
    };
    let names: Vec<String> = objects_of(t)
        .into_iter()
        .map(|o| {
            m.identity
                .get(o)
                .map_or_else(|| format!("{o}=?"), |(g, _)| format!("{o}={g}"))
        })
        .collect();
    format!(" (truth: {})", names.join(", "))
}

/// The story in a few lines: frames, contexts (rendered and estimated), the gate's choices,
/// the tracks against the script, events per rule.
fn print_summary(s: &RunSummary) {
    println!(
        "\nroadctx demo: {} frames at 10 Hz through the whole pipeline",
        s.frames
    );
    // the rendered contexts in order, each with how often γ estimated it
    // (context, first frame, last frame, frames perceived, of them estimated right)
    let mut runs: Vec<(Context, usize, usize, usize, usize)> = Vec::new();
    for n in &s.notes {
        let i = n.frame;
        match runs.last_mut() {
            Some((c, _, last, _, _)) if *c == n.truth => *last = i,
            _ => runs.push((n.truth, i, i, 0, 0)),
        }
        if let Some(r) = runs.last_mut() {
            r.3 += 1;
            r.4 += usize::from(n.estimated == n.truth);
        }
    }
    let ctx: Vec<String> = runs
        .iter()
        .map(|(c, first, last, seen, right)| {
            format!(
                "{} in frames {first}-{last} (estimated so in {right} of {seen})",
                c.name()
            )
        })
        .collect();
    println!("contexts: {}", ctx.join(", "));
    if !s.skipped.is_empty() {
        let frames: Vec<String> = s.skipped.iter().map(|(i, _)| i.to_string()).collect();
        println!(
            "skipped: {} frame(s) that could not be perceived: {}",
            s.skipped.len(),
            frames.join(", ")
        );
    }
    let mut gate: BTreeMap<(Context, String), usize> = BTreeMap::new();
    for n in &s.notes {
        let b: Vec<&str> = n.branches.iter().map(|b| b.name()).collect();
        *gate.entry((n.estimated, b.join("+"))).or_default() += 1;
    }
    let gate: Vec<String> = gate
        .iter()
        .map(|((c, b), k)| format!("{b} in {k} frames estimated {}", c.name()))
        .collect();
    println!("gate: {}", gate.join("; "));
    if let Some(m) = &s.mot {
        println!("tracks: {}", super::run::describe_mot(&m.summary));
    }
    let mut per_rule: BTreeMap<&str, usize> = BTreeMap::new();
    for t in s.transitions.iter().filter(|t| t.status == Status::Start) {
        *per_rule.entry(t.rule.as_str()).or_default() += 1;
    }
    let rules: Vec<String> = per_rule.iter().map(|(r, k)| format!("{r} {k}")).collect();
    println!(
        "events started, per rule: {} ({} transitions in all, in the store)",
        rules.join(", "),
        s.transitions.len()
    );
}

fn shown(p: &Path) -> String {
    p.display().to_string()
}
