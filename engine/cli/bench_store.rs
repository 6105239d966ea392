//! `roadctx bench store`: the store at a roadside unit's scale. Writes a synthetic history
//! (`--objects` vehicles in view at `--hz`, each seen for `--life-s` seconds, fields as a
//! fused record has them) straight through the store's batch writer, as fast as the disk
//! takes it, and at each checkpoint of `--at` closes the store and measures, in a fresh
//! process: the open time, the RSS after opening, one object's 5-minute history through the
//! library (median and slowest of `--queries`), and the same history through the CLI
//! (`roadctx query --db … --object … --from … --to … --count`, a process start included).
//! The first checkpoint is the baseline of the same run: what grows with history shows as
//! the ratio of each later row to it. A store already in `--dir` written by this bench is
//! extended, so a longer run can continue a shorter one.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context as _};
use chrono::{DateTime, SecondsFormat, Utc};

use roadctx::store::{NewRecord, Query, Store, StoreConfig};

/// 2026-01-15T08:00:00Z, the first frame of the written history.
const T0_US: i64 = 1_768_464_000_000_000;

/// Write a store of many records and measure open time, memory and history queries.
#[derive(clap::Args)]
pub struct Args {
    /// Store folder (made if missing; a store this bench wrote there is extended).
    #[arg(long)]
    dir: PathBuf,
    /// Records to hold at the end.
    #[arg(long, default_value_t = 50_000_000, value_parser = clap::value_parser!(u64).range(1..))]
    records: u64,
    /// Vehicles in view at any time.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    objects: u32,
    /// Frames per second.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=1000))]
    hz: u32,
    /// Seconds each vehicle stays in view (then a new id takes its place).
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u32).range(1..))]
    life_s: u32,
    /// Record counts at which to measure (comma separated); the first is the baseline.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1000000,5000000,10000000,25000000,50000000"
    )]
    at: Vec<u64>,
    /// Frames written per batch (default: one second of frames). `1` writes as the daemon
    /// does, a batch per frame, so every second of an object lies in `--hz` blocks.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    frames_per_batch: Option<u32>,
    /// History queries timed at each checkpoint.
    #[arg(long, default_value_t = 21, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    queries: u32,
    /// Internal: measure the store in `--dir` once and print one JSON line.
    #[arg(long, hide = true)]
    probe: bool,
}

/// The synthetic history: which vehicle a slot shows at a frame, and its record.
struct Scene {
    objects: u32,
    hz: u32,
    life_frames: u64,
}

impl Scene {
    fn of(a: &Args) -> Scene {
        Scene {
            objects: a.objects,
            hz: a.hz,
            life_frames: u64::from(a.life_s) * u64::from(a.hz),
        }
    }

    fn frame_us(&self, frame: u64) -> i64 {
        T0_US + (frame as i64) * 1_000_000 / i64::from(self.hz)
    }

    /// The vehicle in `slot` at `frame` and how many frames it has been in view. Slots are
    /// staggered so that ids are replaced evenly over time, not all at once.
    fn vehicle(&self, slot: u32, frame: u64) -> (u64, u64) {
        let offset = u64::from(slot) * self.life_frames / u64::from(self.objects);
        let f = frame + offset;
        let n = f / self.life_frames;
        (
            n * u64::from(self.objects) + u64::from(slot),
            f % self.life_frames,
        )
    }

    fn line(&self, slot: u32, frame: u64, ts: &str, out: &mut String) {
        use std::fmt::Write as _;
        let (id, age) = self.vehicle(slot, frame);
        // a 600 m approach with four lanes; speeds 1–15 m/s, so the slow ones queue
        let lane = slot % 4;
        let speed = 1.0 + f64::from(slot % 15);
        let along = (age as f64 * speed / f64::from(self.hz)) % 600.0;
        let lat = 40.750_000 + along * 8.98e-6 + f64::from(lane) * 3.2e-5;
        let lon = -73.985_000 + along * 4.1e-6;
        let class =
            ["car", "car", "car", "truck", "bus", "motorcycle", "bicycle"][slot as usize % 7];
        let wobble = ((frame.wrapping_mul(2_654_435_761) ^ u64::from(slot)) % 1000) as f64 / 1000.0;
        out.clear();
        let _ = write!(
            out,
            r#"{{"ts":"{ts}","frame":{frame},"object":"veh-{id:09}","class":"{class}","score":{score:.4},"lat":{lat:.8},"lon":{lon:.8},"speed_mps":{speed:.3},"heading_deg":24.5,"lane":"L{lane}","lane_index":{lane},"lateral_offset_m":{off:.3},"temp_c":{temp:.2}}}"#,
            score = 0.5 + wobble / 2.0,
            off = wobble - 0.5,
            temp = 30.0 + wobble * 20.0,
        );
    }
}

fn status_kb(field: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .unwrap_or(f64::NAN)
}

fn dir_bytes(p: &Path) -> u64 {
    let mut n = 0;
    if let Ok(rd) = std::fs::read_dir(p) {
        for e in rd.flatten() {
            match e.metadata() {
                Ok(m) if m.is_dir() => n += dir_bytes(&e.path()),
                Ok(m) => n += m.len(),
                Err(_) => {}
            }
        }
    }
    n
}

fn median_max(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() - 1])
}

/// A small xorshift, so every run asks the same questions.
struct Rng(u64);
impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n.max(1)
    }
}

fn rfc3339(us: i64) -> String {
    DateTime::<Utc>::from_timestamp_micros(us)
        .map(|t| t.to_rfc3339_opts(SecondsFormat::Millis, true))
        .unwrap_or_default()
}

/// One measurement of the store in `a.dir`, printed as a JSON line (run in a fresh process).
fn probe(a: &Args) -> anyhow::Result<i32> {
    let scene = Scene::of(a);
    let rss_before = status_kb("VmRSS:");
    let t = Instant::now();
    let store = Store::open(&a.dir, &StoreConfig::default())
        .with_context(|| format!("cannot open store `{}`", a.dir.display()))?;
    let open_ms = t.elapsed().as_secs_f64() * 1e3;
    let rss_open = status_kb("VmRSS:");
    // sled replays its log from the snapshot it wrote at the previous open: a second open
    // shows what an open costs once that is done
    drop(store);
    let t = Instant::now();
    let store = Store::open(&a.dir, &StoreConfig::default())
        .with_context(|| format!("cannot open store `{}`", a.dir.display()))?;
    let reopen_ms = t.elapsed().as_secs_f64() * 1e3;
    let records = store.stats()?.records;
    let frames = records / u64::from(a.objects);
    let window = 300 * u64::from(a.hz);
    if frames < window {
        bail!("the store holds {frames} frames, fewer than a 5-minute window");
    }
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ records);
    let (mut lib_ms, mut cli_ms, mut returned) = (vec![], vec![], 0u64);
    for _ in 0..a.queries {
        let start = rng.below(frames - window);
        let slot = rng.below(u64::from(a.objects)) as u32;
        let (id, _) = scene.vehicle(slot, start);
        let object = format!("veh-{id:09}");
        let (from, to) = (scene.frame_us(start), scene.frame_us(start + window));
        let q = Query {
            from_us: Some(from),
            to_us: Some(to),
            object: Some(object.clone()),
            ..Query::default()
        };
        let t = Instant::now();
        let mut n = 0u64;
        for r in store.query(&q)? {
            n += r?.line().len().min(1) as u64; // every line is read
        }
        lib_ms.push(t.elapsed().as_secs_f64() * 1e3);
        returned += n;
    }
    // the same questions as a user types them (sled allows one opener: the store is closed)
    drop(store);
    let exe = std::env::current_exe().context("cannot find the roadctx binary")?;
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ records);
    let mut cli_counts = 0u64;
    for _ in 0..a.queries {
        let start = rng.below(frames - window);
        let slot = rng.below(u64::from(a.objects)) as u32;
        let (id, _) = scene.vehicle(slot, start);
        let object = format!("veh-{id:09}");
        let (from, to) = (scene.frame_us(start), scene.frame_us(start + window));
        let t = Instant::now();
        let out = Command::new(&exe)
            .arg("query")
            .arg("--db")
            .arg(&a.dir)
            .args([
                "--object",
                &object,
                "--from",
                &rfc3339(from),
                "--to",
                &rfc3339(to),
                "--count",
            ])
            .output()
            .context("cannot run `roadctx query`")?;
        cli_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if !out.status.success() {
            bail!(
                "`roadctx query` failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        cli_counts += String::from_utf8_lossy(&out.stdout)
            .trim()
            .parse::<u64>()
            .unwrap_or(0);
    }
    if cli_counts != returned {
        bail!("the CLI counted {cli_counts} records where the library returned {returned}");
    }
    let (lib_med, lib_max) = median_max(lib_ms);
    let (cli_med, cli_max) = median_max(cli_ms);
    println!(
        "{}",
        serde_json::json!({
            "records": records,
            "open_ms": open_ms,
            "reopen_ms": reopen_ms,
            "rss_open_mb": rss_open / 1024.0,
            "rss_start_mb": rss_before / 1024.0,
            "history_ms": lib_med,
            "history_max_ms": lib_max,
            "history_records": returned as f64 / f64::from(a.queries),
            "cli_ms": cli_med,
            "cli_max_ms": cli_max,
            "disk_bytes": dir_bytes(&a.dir),
            "segment_bytes": dir_bytes(&a.dir.join("segments")),
        })
    );
    Ok(0)
}

/// Runs the benchmark (or, with `--probe`, one measurement).
pub fn run(a: Args) -> anyhow::Result<i32> {
    if a.probe {
        return probe(&a);
    }
    let scene = Scene::of(&a);
    let mut at: Vec<u64> = a.at.iter().copied().filter(|&n| n <= a.records).collect();
    if at.last() != Some(&a.records) {
        at.push(a.records);
    }
    let exe = std::env::current_exe().context("cannot find the roadctx binary")?;
    let cfg = StoreConfig::default();
    let per_frame = u64::from(a.objects);
    let mut held = match Store::open(&a.dir, &cfg) {
        Ok(s) => s.stats()?.records,
        Err(e) => bail!("cannot open store `{}`: {e}", a.dir.display()),
    };
    if held % per_frame != 0 {
        bail!(
            "`{}` holds {held} records, not whole frames of {per_frame}: not a store this bench wrote with these settings",
            a.dir.display()
        );
    }
    println!("| records | written/s | writer RSS MB (peak) | open ms (again) | RSS after open MB | 5-min history ms (median / max, records) | CLI query ms (median / max) | disk GB (index) |");
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut base: Option<serde_json::Value> = None;
    let mut line = String::new();
    for &target in &at {
        if target < held {
            continue;
        }
        let store = Store::open(&a.dir, &cfg)
            .with_context(|| format!("cannot open store `{}`", a.dir.display()))?;
        let t = Instant::now();
        let first = held;
        let mut batch: Vec<NewRecord> = Vec::with_capacity(per_frame as usize * a.hz as usize);
        let mut frame = held / per_frame;
        let per_batch = u64::from(a.frames_per_batch.unwrap_or(a.hz));
        let flush_every = 10 * u64::from(a.hz);
        while held < target {
            let ts = rfc3339(scene.frame_us(frame));
            for slot in 0..a.objects {
                scene.line(slot, frame, &ts, &mut line);
                batch.push(NewRecord::from_line(&line)?);
            }
            held += per_frame;
            frame += 1;
            // a batch per `per_batch` frames, synced every 10 s of data: a daemon's group
            // commit
            if frame % per_batch == 0 || held >= target {
                store.write_batch(&batch)?;
                batch.clear();
            }
            if frame % flush_every == 0 || held >= target {
                store.flush()?;
            }
        }
        let rate = (held - first) as f64 / t.elapsed().as_secs_f64().max(1e-9);
        let rss = status_kb("VmRSS:") / 1024.0;
        let hwm = status_kb("VmHWM:") / 1024.0;
        drop(store);
        let out = Command::new(&exe)
            .args(["bench", "store", "--probe"])
            .arg("--dir")
            .arg(&a.dir)
            .args([
                "--objects",
                &a.objects.to_string(),
                "--hz",
                &a.hz.to_string(),
            ])
            .args([
                "--life-s",
                &a.life_s.to_string(),
                "--queries",
                &a.queries.to_string(),
            ])
            .output()
            .context("cannot run the probe")?;
        if !out.status.success() {
            bail!(
                "the probe failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        let p: serde_json::Value = serde_json::from_slice(&out.stdout).context("probe output")?;
        let f = |k: &str| p[k].as_f64().unwrap_or(f64::NAN);
        let ratio = |k: &str| match &base {
            Some(b) if b[k].as_f64().is_some() => {
                format!(" ({:.2}×)", f(k) / b[k].as_f64().unwrap_or(1.0))
            }
            _ => String::new(),
        };
        println!(
            "| {held} | {} | {rss:.0} ({hwm:.0}) | {:.1}{} ({:.1}) | {:.0}{} | {:.2} / {:.2}{}, {:.0} | {:.1} / {:.1}{} | {:.2} ({:.2}) |",
            if held > first { format!("{rate:.0}") } else { "(held)".into() },
            f("open_ms"),
            ratio("open_ms"),
            f("reopen_ms"),
            f("rss_open_mb"),
            ratio("rss_open_mb"),
            f("history_ms"),
            f("history_max_ms"),
            ratio("history_ms"),
            f("history_records"),
            f("cli_ms"),
            f("cli_max_ms"),
            ratio("cli_ms"),
            f("disk_bytes") / 1e9,
            (f("disk_bytes") - f("segment_bytes")) / 1e9,
        );
        if base.is_none() {
            base = Some(p);
        }
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "\nratios against the first row of this run; load average at the end: {}",
        load.trim()
    );
    Ok(0)
}
