//! Memory of the live perception path, part by part: which part of a perceiving unit's frame
//! (perception, rules, the store's records, the store's events) holds on to memory as the
//! frames go by.
//!
//! A `roadctx synth` scene (every context in turn, 100 frames, full scale) is fed frame
//! after frame, cycling, into a watched folder laid out as `[sensors]` reads it (each frame's
//! files linked in under the next index, its GPS epoch re-timed and appended to `gps.nmea`,
//! the files removed once perceived), and perceived there with the live pipeline
//! (`Perceiver`, `live: true`, the scene's site). Each part runs in a fresh process so that
//! one part's allocations do not stand in another's measure:
//!
//! * `p`: perception only;
//! * `pr`: perception and the standard rules (`rules/`, with the site), no store;
//! * `ps`: perception and the records stored (`Store::put_batch`), the store keeping 300 s
//!   (a retention pass every 50 frames), as the daemon's default `[store]` does;
//! * `psr`: `ps` with the rules, their events stored and kept (the daemon's default);
//! * `psre`: `psr` with stored events kept 60 s (`retain_events_max_age_s = 60`);
//! * `psrc`: `psr` with the store's page cache at 4 MiB (`cache_mib = 4`).
//!
//! Per part it prints the lowest resident memory of every `--every` frames (the per-frame
//! buffers' sawtooth is several MB, so single samples hide a slow trend), the level once
//! the store's history window has filled (frame 3,000 at 10 Hz), the level at the end, and
//! the least-squares slope over the second half in KB per frame. Run it with glibc's
//! allocator held to returning what is freed, so that resident memory follows the live heap:
//!
//! `MALLOC_ARENA_MAX=1 MALLOC_TRIM_THRESHOLD_=0 MALLOC_MMAP_THRESHOLD_=131072 cargo bench
//! --bench live_memory -- [--frames 9000] [--every 500] [--parts p,pr,ps,psr,psre,psrc]`
//!
//! Frames run as fast as the machine perceives them, not at 10 Hz: memory per frame is what
//! it measures (`scripts/bench_live_perception.py` measures the daemon itself at 10 Hz).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use roadctx::flow::perceive::Perceiver;
use roadctx::flow::rules::{check_dir, EvaluatorFactory};
use roadctx::flow::runtime::RuntimeFactory;
use roadctx::record::Record;
use roadctx::store::{Retention, Store, StoreConfig};
use roadctx_fusion::pipeline::PipelineConfig;

/// Each frame's sensor files: folder and extension, as `docs/scene-layout.md` names them.
const PER_FRAME: [(&str, &str); 6] = [
    ("image_2", "png"),
    ("image_3", "png"),
    ("velodyne", "bin"),
    ("radar", "png"),
    ("thermal", "png"),
    ("audio", "wav"),
];
/// Frames the scene holds (cycled through).
const SCENE_FRAMES: usize = 100;
/// Frames after which the store's 300 s history window is full (10 Hz).
const WINDOW_FRAMES: usize = 3000;

struct Args {
    frames: usize,
    every: usize,
    parts: Vec<String>,
    part: Option<String>,
    scene: Option<PathBuf>,
    work: PathBuf,
}

fn args() -> Args {
    let mut a = Args {
        frames: 9000,
        every: 500,
        parts: ["p", "pr", "ps", "psr", "psre", "psrc"]
            .map(String::from)
            .to_vec(),
        part: None,
        scene: None,
        work: std::env::temp_dir().join(format!("roadctx-live-memory-{}", std::process::id())),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().unwrap_or_else(|| panic!("{k} needs a value"));
        match k.as_str() {
            "--frames" => a.frames = val().parse().expect("--frames: a number"),
            "--every" => a.every = val().parse().expect("--every: a number"),
            "--parts" => a.parts = val().split(',').map(String::from).collect(),
            "--part" => a.part = Some(val()),
            "--scene" => a.scene = Some(PathBuf::from(val())),
            "--work" => a.work = PathBuf::from(val()),
            // what `cargo bench` adds
            _ => {}
        }
    }
    a.every = a.every.max(1);
    a
}

fn main() {
    let a = args();
    match &a.part {
        Some(part) => run_part(&a, part),
        None => run_all(&a),
    }
}

/// Makes the scene once, then runs every part in a process of its own.
fn run_all(a: &Args) {
    std::fs::create_dir_all(&a.work).unwrap();
    let scene = a.work.join("scene");
    let synth = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args([
            "synth",
            "--frames",
            &SCENE_FRAMES.to_string(),
            "--scale",
            "1.0",
        ])
        .args(["--context", "all", "--out"])
        .arg(&scene)
        .status()
        .unwrap();
    assert!(synth.success(), "roadctx synth failed");
    println!(
        "| part | lowest RSS every {} frames (MiB) | at frame {WINDOW_FRAMES} | at the end | slope over the second half (KB/frame) |",
        a.every
    );
    println!("|---|---|---:|---:|---:|");
    for part in &a.parts {
        std::io::stdout().flush().unwrap();
        let status = Command::new(std::env::current_exe().unwrap())
            .args(["--part", part, "--frames", &a.frames.to_string()])
            .args(["--every", &a.every.to_string(), "--scene"])
            .arg(&scene)
            .arg("--work")
            .arg(a.work.join(part))
            .status()
            .unwrap();
        assert!(status.success(), "part {part} failed");
    }
    let _ = std::fs::remove_dir_all(&a.work);
}

/// Resident memory of this process, MiB.
fn rss_mib() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap_or_default();
    let pages: f64 = statm
        .split_whitespace()
        .nth(1)
        .and_then(|p| p.parse().ok())
        .unwrap_or(0.0);
    pages * 4096.0 / (1024.0 * 1024.0)
}

/// An NMEA sentence with its time field set to `t_s` after 08:00 and its checksum redone.
fn retime(line: &str, t_s: f64) -> String {
    let body = line.trim().trim_start_matches('$');
    let body = body.split('*').next().unwrap_or(body);
    let mut fields: Vec<String> = body.split(',').map(str::to_string).collect();
    let total = 8.0 * 3600.0 + t_s;
    let (h, m) = ((total / 3600.0).floor(), ((total % 3600.0) / 60.0).floor());
    let s = total - h * 3600.0 - m * 60.0;
    if let Some(f) = fields.get_mut(1) {
        *f = format!("{:02}{:02}{:05.2}", h as i64 % 24, m as i64, s);
    }
    let body = fields.join(",");
    let sum = body.bytes().fold(0u8, |x, b| x ^ b);
    format!("${body}*{sum:02X}\n")
}

/// The watched folder: the scene's manifest with no frames listed (each frame's time is its
/// index times the frame period) and its calibration; frames are added by [`Feed::add`].
struct Feed {
    scene: PathBuf,
    dir: PathBuf,
    gps: Vec<String>,
    dt_s: f64,
}

impl Feed {
    fn new(scene: &Path, work: &Path) -> Feed {
        let dir = work.join("watched");
        std::fs::create_dir_all(dir.join("calib")).unwrap();
        let text = std::fs::read_to_string(scene.join("scene.json")).unwrap();
        let mut manifest: serde_json::Value = serde_json::from_str(&text).unwrap();
        manifest["frames"] = serde_json::json!([]);
        let dt_s = manifest["frame_dt_s"].as_f64().unwrap();
        std::fs::write(dir.join("scene.json"), manifest.to_string()).unwrap();
        std::fs::copy(scene.join("calib/000000.txt"), dir.join("calib/000000.txt")).unwrap();
        for (sub, _) in PER_FRAME {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
        }
        let gps = std::fs::read_to_string(scene.join("gps.nmea"))
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect();
        Feed {
            scene: scene.to_path_buf(),
            dir,
            gps,
            dt_s,
        }
    }

    /// Frame `i`: scene frame `i mod 100`'s files linked in, its GGA and RMC re-timed.
    fn add(&self, i: usize) {
        let k = i % SCENE_FRAMES;
        let mut g = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join("gps.nmea"))
            .unwrap();
        for line in self.gps.iter().skip(2 * k).take(2) {
            g.write_all(retime(line, i as f64 * self.dt_s).as_bytes())
                .unwrap();
        }
        for (sub, ext) in PER_FRAME {
            let src = self.scene.join(sub).join(format!("{k:06}.{ext}"));
            if src.exists() {
                let dst = self.dir.join(sub).join(format!("{i:06}.{ext}"));
                std::os::unix::fs::symlink(&src, dst).unwrap();
            }
        }
    }

    /// Frame `i`'s files removed, as the daemon does once a frame is perceived.
    fn remove(&self, i: usize) {
        for (sub, ext) in PER_FRAME {
            let _ = std::fs::remove_file(self.dir.join(sub).join(format!("{i:06}.{ext}")));
        }
    }
}

fn run_part(a: &Args, part: &str) {
    let scene = a.scene.as_deref().expect("--part needs --scene");
    let _ = std::fs::remove_dir_all(&a.work);
    let feed = Feed::new(scene, &a.work);
    let site = scene.join("site.geojson");
    feed.add(0);
    let config = PipelineConfig {
        live: true,
        ..PipelineConfig::default()
    };
    let mut perceiver =
        Perceiver::open(&feed.dir, config, Some("rsu-memory"), Some(&site)).unwrap();
    let store = part.contains('s').then(|| {
        let cache_bytes = if part.contains('c') {
            4 << 20
        } else {
            64 << 20
        };
        let config = StoreConfig {
            cache_bytes,
            ..StoreConfig::default()
        };
        Store::open(a.work.join("db"), &config).unwrap()
    });
    let mut rules = part.contains('r').then(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let set = check_dir(&root.join("rules")).unwrap();
        let factory = RuntimeFactory {
            site: Some(site.clone()),
            ..RuntimeFactory::default()
        };
        factory.build(&set).unwrap()
    });
    let retention = Retention {
        max_age_us: Some(300_000_000),
        events_max_age_us: part.contains('e').then_some(60_000_000),
        ..Retention::default()
    };
    let mut lows: Vec<(usize, f64)> = Vec::new();
    let mut low = f64::INFINITY;
    for i in 0..a.frames {
        if i > 0 {
            feed.add(i);
        }
        let got = perceiver.frame(i).unwrap();
        feed.remove(i);
        if let Some(store) = &store {
            store.put_batch(&got.records).unwrap();
            if i % 50 == 0 {
                let newest = got.records.iter().map(|r| r.key.ts_us).max().unwrap_or(0);
                store.retain(&retention, newest).unwrap();
            }
        }
        if let Some(rules) = rules.as_mut() {
            let records: Vec<Record> = got
                .records
                .iter()
                .map(|r| Record::from_line(&r.line).unwrap())
                .collect();
            let events = rules.eval(&records);
            if let Some(store) = &store {
                let rows: Vec<_> = events.iter().map(|t| t.store_row()).collect();
                store.put_events(&rows).unwrap();
            }
        }
        low = low.min(rss_mib());
        if (i + 1) % a.every == 0 {
            lows.push((i + 1, low));
            low = f64::INFINITY;
        }
    }
    let at = |frame: usize| {
        lows.iter()
            .find(|(f, _)| *f >= frame)
            .map_or(f64::NAN, |(_, r)| *r)
    };
    let half = &lows[lows.len() / 2..];
    let slope = least_squares_slope(half) * 1024.0;
    let series: Vec<String> = lows.iter().map(|(_, r)| format!("{r:.1}")).collect();
    println!(
        "| `{part}` | {} | {:.1} | {:.1} | {slope:+.2} |",
        series.join(", "),
        at(WINDOW_FRAMES),
        lows.last().map_or(f64::NAN, |(_, r)| *r),
    );
    drop(store);
    let _ = std::fs::remove_dir_all(&a.work);
}

/// Slope of `y` over `x` by least squares (MiB per frame).
fn least_squares_slope(points: &[(usize, f64)]) -> f64 {
    let n = points.len() as f64;
    if n < 2.0 {
        return f64::NAN;
    }
    let mx = points.iter().map(|(x, _)| *x as f64).sum::<f64>() / n;
    let my = points.iter().map(|(_, y)| *y).sum::<f64>() / n;
    let sxy: f64 = points
        .iter()
        .map(|(x, y)| (*x as f64 - mx) * (y - my))
        .sum();
    let sxx: f64 = points.iter().map(|(x, _)| (*x as f64 - mx).powi(2)).sum();
    sxy / sxx
}
