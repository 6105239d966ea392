//! Soak of `roadctx serve` (ignored by default; a bench run, not CI):
//!
//! ```sh
//! cargo test --release --test serve_soak -- --ignored --nocapture             # 30 s smoke
//! ROADCTX_SOAK_SECS=600 cargo test --release --test serve_soak -- --ignored --nocapture
//! ```
//!
//! A real mosquitto (events out) and a real daemon with the standard rule files
//! (`rules/*.rules`), fed over loopback TCP by `ROADCTX_SOAK_UNITS` simulated units (10),
//! each a connection sending one frame of `ROADCTX_SOAK_OBJECTS` records (200) every
//! 1/`ROADCTX_SOAK_HZ` s (10 Hz), with acks on. Sampled every second: the daemon's VmRSS
//! (`/proc/PID/status`) and `/metrics`. Frame latency is what a unit sees: from writing the
//! last line of a frame to the ack that covers it (stored, fsynced). At the end (SIGTERM)
//! the store must hold exactly the records sent, none rejected, and the RSS at the end must
//! be within 10 % of the RSS after warm-up (the first tenth of the run, at least 10 s).
//! `ROADCTX_SOAK_RULES=none` runs it with an empty rules folder (store and feeds only).
//! `ROADCTX_SOAK_STORE` adds lines to the daemon's `[store]` section (`;` separates them),
//! e.g. `"cache_mib = 4"` or `"batch_max = 10000; batch_wait_ms = 500"`.
//! With retention in it (`"retain_max_age_s = 60; retain_every_s = 5"`) the store keeps only
//! the policy's window: the check is then that every record sent was accepted. The store
//! fills to its bound during the first minutes, so the warm-up the RSS verdict counts from is
//! then at least twice the window plus one pass period (at most half the run; otherwise a
//! tenth of the run, at least 10 s); `ROADCTX_SOAK_WARMUP_S` overrides it.
//! `ROADCTX_SOAK_DB` names an existing store to ingest into (kept afterwards), for the
//! daemon's memory on a long history, e.g. one `roadctx bench store` wrote; the check is
//! then that the store holds what it held plus the records sent; `ROADCTX_SOAK_T0_MS` moves
//! the first frame's time past that history.
//! `ROADCTX_SOAK_API_HZ` (0: off) adds the operator's clients while the units send: one
//! that asks `/api/v1/records` for one object's last 5 minutes of data time that often
//! (its answer times are reported as p50/p99), and one that holds `/api/v1/stream` open
//! and reads it, as a dashboard does; compare the throughput and latency with a run
//! without them.
//! `ROADCTX_SOAK_WRAP` runs the daemon under a command, e.g. `"heaptrack -o /tmp/soakheap"`
//! (the RSS samples are then the wrapper's, not the daemon's).
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use roadctx::store::{Store, StoreConfig};
use serve_support::{broker, free_port, get, metric, tempdir, wait_until};

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The warm-up the RSS verdict counts from: a tenth of the run, at least 10 s; with a
/// retention window in the `[store]` lines, the store only reaches its bound (and the
/// daemon its steady state) once the window has passed and the passes have caught up, so
/// at least twice the window plus one pass period, but never more than half the run.
fn default_warmup(secs: u64, store_lines: &str) -> u64 {
    let setting = |key: &str| {
        store_lines.lines().find_map(|l| {
            let (k, v) = l.split_once('=')?;
            (k.trim() == key).then(|| v.trim().parse::<u64>().ok())?
        })
    };
    let base = (secs / 10).max(10);
    match setting("retain_max_age_s") {
        Some(age) => {
            let every = setting("retain_every_s").unwrap_or(60);
            base.max(2 * age + every).min(secs / 2)
        }
        None => base,
    }
}

#[test]
fn the_warm_up_waits_for_the_retention_window() {
    assert_eq!(default_warmup(600, ""), 60);
    assert_eq!(default_warmup(30, "cache_mib = 4\n"), 10);
    assert_eq!(
        default_warmup(600, "retain_max_age_s = 60\nretain_every_s = 5\n"),
        125
    );
    assert_eq!(default_warmup(600, "retain_max_age_s = 60\n"), 180);
    // a window too long for the run: half the run
    assert_eq!(default_warmup(600, "retain_max_age_s = 3600\n"), 300);
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// Record of object `j` of unit `u` in frame `f`: units 200 m apart, objects on four
/// lanes, one in twenty slow (so the standard rules have something to do).
/// The first frame's time in ms: 2026-01-15T08:00:00Z, or `ROADCTX_SOAK_T0_MS` (to append
/// after the history of a `ROADCTX_SOAK_DB` store).
fn t0_ms() -> u64 {
    static T0: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    *T0.get_or_init(|| env("ROADCTX_SOAK_T0_MS", 1_768_464_000_000))
}

fn record(u: usize, j: usize, f: u64, hz: u64) -> String {
    let t_ms = t0_ms() + f * 1000 / hz;
    let ts = chrono::DateTime::from_timestamp_millis(t_ms as i64)
        .unwrap()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let lane = j % 4;
    let slow = j.is_multiple_of(20);
    let speed = if slow { 0.2 } else { 8.0 + (j % 7) as f64 };
    let along = (j as f64 * 7.0 + f as f64 * speed / hz as f64) % 400.0;
    let lat = 48.1 + u as f64 * 0.002 + along / 111_320.0;
    let lon = 11.5 + lane as f64 * 3.5 / 74_000.0;
    format!(
        r#"{{"ts":"{ts}","frame":{f},"object":"u{u}-o{j:03}","class":"car","score":0.9,"lat":{lat:.7},"lon":{lon:.7},"speed_mps":{speed},"heading_deg":0.0,"lane":"L{lane}","lane_index":{lane},"lateral_offset_m":0.1,"source":"rsu-{u}","u":[0.9,0.8,0.9,0.7]}}"#
    )
}

/// One unit: a connection with acks on; returns (records sent, frame latencies in µs).
fn unit(
    port: u16,
    u: usize,
    objects: usize,
    hz: u64,
    until: Instant,
    lat_us: Arc<Mutex<Vec<u64>>>,
) -> u64 {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.write_all(b"{\"acks\":true}\n").unwrap();
    let mut r = s.try_clone().unwrap();
    // (last line of the frame, when it was written)
    let sent: Arc<Mutex<std::collections::VecDeque<(u64, Instant)>>> = Arc::default();
    let final_ack = Arc::new(AtomicU64::new(0));
    let reader = {
        let (sent, lat_us, final_ack) = (sent.clone(), lat_us.clone(), final_ack.clone());
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 64 * 1024];
            let mut line = Vec::new();
            loop {
                let n = match r.read(&mut buf) {
                    Ok(0) | Err(_) => return,
                    Ok(n) => n,
                };
                for &b in &buf[..n] {
                    if b != b'\n' {
                        line.push(b);
                        continue;
                    }
                    let v: serde_json::Value = serde_json::from_slice(&line).unwrap();
                    line.clear();
                    let Some(a) = v["ack"].as_u64() else {
                        panic!("unit {u}: {v}");
                    };
                    final_ack.store(a, Ordering::SeqCst);
                    let now = Instant::now();
                    let mut q = sent.lock().unwrap();
                    let mut l = lat_us.lock().unwrap();
                    while q.front().is_some_and(|(last, _)| *last <= a) {
                        let (_, at) = q.pop_front().unwrap();
                        l.push((now - at).as_micros() as u64);
                    }
                }
            }
        })
    };
    let period = Duration::from_micros(1_000_000 / hz);
    let t0 = Instant::now();
    let mut line_no = 1u64;
    let mut f = 0u64;
    let mut frame = String::with_capacity(objects * 320);
    while Instant::now() < until {
        frame.clear();
        for j in 0..objects {
            frame.push_str(&record(u, j, f, hz));
            frame.push('\n');
        }
        s.write_all(frame.as_bytes()).unwrap();
        line_no += objects as u64;
        sent.lock().unwrap().push_back((line_no, Instant::now()));
        f += 1;
        let next = t0 + period * f as u32;
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    s.shutdown(Shutdown::Write).unwrap();
    reader.join().unwrap();
    assert_eq!(
        final_ack.load(Ordering::SeqCst),
        line_no,
        "unit {u}: the last ack does not cover every line"
    );
    f * objects as u64
}

/// Asks for one object's last 5 minutes (of data time: the units' frames run from
/// [`t0_ms`] in real time) `api_hz` times a second; pushes when each was asked (s since the
/// first) and its answer's time in µs.
fn api_client(http: u16, api_hz: u64, until: Instant, out: Arc<Mutex<Vec<(u64, u64)>>>) {
    let t0 = Instant::now();
    let period = Duration::from_micros(1_000_000 / api_hz);
    let mut n = 0u32;
    while Instant::now() < until {
        let data_ms = t0_ms() + t0.elapsed().as_millis() as u64;
        let iso = |ms: u64| {
            chrono::DateTime::from_timestamp_millis(ms as i64)
                .unwrap()
                .to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
        };
        let path = format!(
            "/api/v1/records?object=u0-o005&from={}&to={}",
            iso(data_ms.saturating_sub(300_000)),
            iso(data_ms + 1)
        );
        let t = Instant::now();
        let (status, body) = get(http, &path).unwrap();
        let asked = (t - t0).as_secs();
        out.lock()
            .unwrap()
            .push((asked, t.elapsed().as_micros() as u64));
        assert_eq!(status, 200, "{path}: {body}");
        n += 1;
        if let Some(d) = (t0 + period * n).checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
}

/// Holds `/api/v1/stream` open and reads it until `until`; returns the bytes read.
fn stream_client(http: u16, until: Instant) -> u64 {
    let mut s = TcpStream::connect(("127.0.0.1", http)).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    write!(s, "GET /api/v1/stream HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let (mut buf, mut n) = (vec![0u8; 64 * 1024], 0u64);
    while Instant::now() < until {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(k) => n += k as u64,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => break,
        }
    }
    n
}

fn pct(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)] as f64 / 1000.0
}

#[test]
#[ignore = "soak: minutes of load; run with --ignored (ROADCTX_SOAK_SECS, default 30)"]
fn soak_units_over_tcp() {
    let secs = env("ROADCTX_SOAK_SECS", 30);
    let units = env("ROADCTX_SOAK_UNITS", 10) as usize;
    let objects = env("ROADCTX_SOAK_OBJECTS", 200) as usize;
    let hz = env("ROADCTX_SOAK_HZ", 10);
    let dir = tempdir("soak");
    let broker = broker(&dir);
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("rules");
    // ROADCTX_SOAK_RULES=none: store only (to tell the store's memory from the rules')
    let with_rules = std::env::var("ROADCTX_SOAK_RULES").map_or(true, |v| v != "none");
    // the rule files with the fixtures and sites their tests name
    for sub in ["", "fixtures", "sites"] {
        let (from, to) = (root.join(sub), rules.join(sub));
        std::fs::create_dir_all(&to).unwrap();
        for e in std::fs::read_dir(&from).unwrap() {
            let p = e.unwrap().path();
            let keep = if sub.is_empty() {
                p.extension().is_some_and(|x| x == "rules")
            } else {
                p.is_file()
            };
            if with_rules && keep {
                std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
            }
        }
    }
    let (tcp, http) = (free_port(), free_port());
    let given_db = std::env::var_os("ROADCTX_SOAK_DB").map(std::path::PathBuf::from);
    let db = given_db.clone().unwrap_or_else(|| dir.join("db"));
    let held = match &given_db {
        Some(d) => {
            Store::open(d, &StoreConfig::default())
                .unwrap()
                .stats()
                .unwrap()
                .records
        }
        None => 0,
    };
    let cfg = dir.join("roadctx.toml");
    let store_extra: String = std::env::var("ROADCTX_SOAK_STORE")
        .unwrap_or_default()
        .split(';')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\n{store_extra}[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {}\nclient_id = \"rsu-soak\"\nevents_topic = \"rsu/soak/events\"\nstatus_topic = \"rsu/soak/status\"\n[rules]\ndir = \"{}\"\n",
            db.display(),
            broker.port,
            rules.display()
        ),
    )
    .unwrap();
    let log = dir.join("serve.log");
    let wrap = std::env::var("ROADCTX_SOAK_WRAP").unwrap_or_default();
    let mut argv: Vec<String> = wrap.split_whitespace().map(String::from).collect();
    argv.push(env!("CARGO_BIN_EXE_roadctx").to_string());
    let mut child = Command::new(&argv[0])
        .args(&argv[1..])
        .args(["serve", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let pid = child.id();
    assert!(
        wait_until(30, || metric(http, "roadctx_mqtt_connected") == Some(1.0)),
        "daemon did not start; log: {}",
        std::fs::read_to_string(&log).unwrap_or_default()
    );

    let start = Instant::now();
    let until = start + Duration::from_secs(secs);
    let lat_us: Arc<Mutex<Vec<u64>>> = Arc::default();
    let feeders: Vec<_> = (0..units)
        .map(|u| {
            let l = lat_us.clone();
            std::thread::spawn(move || unit(tcp, u, objects, hz, until, l))
        })
        .collect();
    let api_hz = env("ROADCTX_SOAK_API_HZ", 0);
    let api_ms: Arc<Mutex<Vec<(u64, u64)>>> = Arc::default();
    let clients = (api_hz > 0).then(|| {
        let api_ms = api_ms.clone();
        let history = std::thread::spawn(move || api_client(http, api_hz, until, api_ms));
        let stream = std::thread::spawn(move || stream_client(http, until));
        (history, stream)
    });
    // samples: (seconds since start, VmRSS KiB, records accepted)
    let warmup = env("ROADCTX_SOAK_WARMUP_S", default_warmup(secs, &store_extra)).min(secs);
    let mut samples: Vec<(u64, u64, f64)> = Vec::new();
    while Instant::now() < until {
        std::thread::sleep(Duration::from_secs(1));
        let t = start.elapsed().as_secs();
        let rss = rss_kib(pid).unwrap_or(0);
        let acc = metric(http, "roadctx_records_accepted_total").unwrap_or(f64::NAN);
        samples.push((t, rss, acc));
        if t.is_multiple_of(30) {
            eprintln!(
                "soak {t:>4} s: VmRSS {} MiB, {acc} records accepted",
                rss / 1024
            );
        }
    }
    let sent: u64 = feeders.into_iter().map(|f| f.join().unwrap()).sum();
    let streamed = clients.map(|(h, s)| {
        h.join().unwrap();
        s.join().unwrap()
    });
    let end_rss = rss_kib(pid).unwrap_or(0);
    let (_, metrics) = get(http, "/metrics").unwrap();
    let pick = |name: &str| {
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse::<f64>().ok())
    };
    let rejected = pick("roadctx_records_rejected_total");
    let accepted = pick("roadctx_records_accepted_total");
    let retained = pick("roadctx_store_retained_records_total").unwrap_or(0.0);
    let events = pick("roadctx_events_published_total");
    Command::new("kill")
        .arg("-TERM")
        .arg(pid.to_string())
        .status()
        .unwrap();
    assert!(child.wait().unwrap().success(), "SIGTERM did not exit 0");
    let stored = Store::open(&db, &StoreConfig::default())
        .unwrap()
        .stats()
        .unwrap()
        .records
        - held;

    let warm_rss = samples.iter().find(|s| s.0 >= warmup).map_or(0, |s| s.1);
    let max_rss = samples.iter().map(|s| s.1).max().unwrap_or(0);
    let mut l = lat_us.lock().unwrap().clone();
    l.sort_unstable();
    let growth = (end_rss as f64 - warm_rss as f64) / warm_rss.max(1) as f64 * 100.0;
    let disk: u64 = walk_bytes(&db);
    if held > 0 {
        eprintln!("soak: into a store that held {held} records before");
    }
    eprintln!(
        "soak: {secs} s, {units} units x {objects} objects x {hz} Hz: {sent} records sent ({:.0}/s), {accepted:?} accepted, {stored} stored at the end ({retained} removed by retention), rejected {rejected:?}, event transitions {events:?}",
        sent as f64 / secs as f64
    );
    eprintln!(
        "soak: VmRSS after warm-up ({warmup} s) {:.1} MiB, at the end {:.1} MiB ({growth:+.1} %), max {:.1} MiB; store on disk {:.0} MiB",
        warm_rss as f64 / 1024.0,
        end_rss as f64 / 1024.0,
        max_rss as f64 / 1024.0,
        disk as f64 / 1048576.0
    );
    eprintln!(
        "soak: frame latency (write of a frame's last line -> its ack, stored and fsynced), {} frames: p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        l.len(),
        pct(&l, 0.5),
        pct(&l, 0.9),
        pct(&l, 0.99),
        pct(&l, 1.0)
    );
    if let Some(bytes) = streamed {
        let answers = api_ms.lock().unwrap().clone();
        // answer times (µs, sorted) of the asks `keep` takes, as "p50 …, p99 …, max …"
        let spread = |keep: &dyn Fn(u64) -> bool| {
            let mut a: Vec<u64> = answers.iter().filter(|x| keep(x.0)).map(|x| x.1).collect();
            a.sort_unstable();
            let text = format!(
                "{} answers: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
                a.len(),
                pct(&a, 0.5),
                pct(&a, 0.99),
                pct(&a, 1.0)
            );
            (a.len(), text)
        };
        let (n, all) = spread(&|_| true);
        eprintln!(
            "soak: API, one object's 5-minute history at {api_hz} Hz, {all}; the stream client read {bytes} bytes"
        );
        // the answers asked once the store held the whole 5 minutes (a run longer than that,
        // or one into a store with history)
        let (full, text) = spread(&|asked| held > 0 || asked >= 300);
        if full > 0 {
            eprintln!("soak: API, over a whole 5 minutes of history, {text}");
        }
        assert!(n > 0 && bytes > 0, "the API clients got no answers");
    }
    let csv: String = samples
        .iter()
        .map(|(t, r, a)| format!("{t},{r},{a}\n"))
        .collect();
    let keep = std::env::temp_dir().join("roadctx-soak-samples.csv");
    let _ = std::fs::write(&keep, format!("t_s,vmrss_kib,accepted\n{csv}"));
    eprintln!("soak: samples in {}", keep.display());
    // gigabytes after a long run: removed before the verdict, pass or fail
    let _ = std::fs::remove_dir_all(&dir);
    if retained > 0.0 {
        // the store keeps the policy's window only: every record sent was acknowledged
        // (each unit checked its last ack) and accepted, and the rest of what is gone was
        // removed by retention
        assert_eq!(accepted, Some(sent as f64), "records sent vs accepted");
        assert!(stored > 0 && stored <= sent, "{stored} stored of {sent}");
    } else {
        assert_eq!(stored, sent, "records sent vs stored");
    }
    assert_eq!(rejected, Some(0.0));
    assert!(
        growth <= 10.0,
        "VmRSS grew {growth:.1} % after warm-up ({warm_rss} -> {end_rss} KiB)"
    );
}

fn walk_bytes(p: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(p) else {
        return std::fs::metadata(p).map_or(0, |m| m.len());
    };
    rd.flatten().map(|e| walk_bytes(&e.path())).sum()
}
