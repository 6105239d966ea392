//! How long a retention pass keeps the writer waiting (ignored by default; a measurement,
//! not CI):
//!
//! ```sh
//! cargo test --release --test retain_lock -- --ignored --nocapture
//! ```
//!
//! Fills a store with `ROADCTX_RETAIN_RECORDS` records (3,000,000: 150 s of the soak's
//! 10 units × 200 objects × 10 Hz, in synced batches of 1,000, as `roadctx serve` writes
//! them), then keeps writing on in real time (a batch of 1,000 every 50 ms, 20,000
//! records/s) on a second thread while the main thread runs retention passes as the
//! daemon's retain thread does: one pass that keeps the last 60 s of event time (most of
//! the store goes), then `ROADCTX_RETAIN_PASSES` passes (3) 5 s apart with the same
//! policy (each removes about the 5 s written since). Prints each pass's wall time and
//! what it removed, and the writer's `put_batch` latency (max, p99) during the pass
//! against before the passes: the writer waits for the store's writer lock, so its
//! longest wait during a pass is what the pass held it for at a time.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use roadctx::store::{NewRecord, Query, Retention, Store, StoreConfig};

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The soak's record of object `j` of unit `u` in frame `f` (as `tests/store_memory.rs`).
fn record(u: usize, j: usize, f: u64) -> String {
    let t_ms = 1_768_464_000_000u64 + f * 100;
    let ts = chrono::DateTime::from_timestamp_millis(t_ms as i64)
        .unwrap()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let lane = j % 4;
    let speed = 8.0 + (j % 7) as f64;
    let along = (j as f64 * 7.0 + f as f64 * speed / 10.0) % 400.0;
    let lat = 48.1 + u as f64 * 0.002 + along / 111_320.0;
    let lon = 11.5 + lane as f64 * 3.5 / 74_000.0;
    format!(
        r#"{{"ts":"{ts}","frame":{f},"object":"u{u}-o{j:03}","class":"car","score":0.9,"lat":{lat:.7},"lon":{lon:.7},"speed_mps":{speed},"heading_deg":0.0,"lane":"L{lane}","lane_index":{lane},"source":"rsu-{u}"}}"#
    )
}

/// Frame `f`'s 2,000 records as two batches of 1,000.
fn batches(f: u64) -> [Vec<NewRecord>; 2] {
    let mut a = Vec::with_capacity(1000);
    let mut b = Vec::with_capacity(1000);
    for u in 0..10 {
        for j in 0..200 {
            let r = NewRecord::from_line(&record(u, j, f)).unwrap();
            if u < 5 {
                a.push(r)
            } else {
                b.push(r)
            }
        }
    }
    [a, b]
}

fn pct(v: &mut [u64], p: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize]
}

#[test]
#[ignore = "measurement: writes a few GB; run with --ignored"]
fn writer_wait_during_retention_passes() {
    let total = env("ROADCTX_RETAIN_RECORDS", 3_000_000);
    let passes = env("ROADCTX_RETAIN_PASSES", 3);
    let dir = std::env::temp_dir().join(format!("roadctx-retlock-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = StoreConfig {
        cache_bytes: 64 << 20,
        ..StoreConfig::default()
    };
    let store = Store::open(&dir, &cfg).unwrap();
    let t0 = Instant::now();
    let frames = total / 2000;
    for f in 0..frames {
        for b in batches(f) {
            store.put_batch(&b).unwrap();
        }
    }
    eprintln!(
        "retain: filled {} records ({} s of event time) in {:.1} s",
        frames * 2000,
        frames / 10,
        t0.elapsed().as_secs_f64()
    );
    // the writer: real time from here, each batch's latency kept with its start
    let stop = Arc::new(AtomicBool::new(false));
    let next_frame = Arc::new(AtomicU64::new(frames));
    let lat: Arc<Mutex<Vec<(Instant, u64)>>> = Arc::default();
    let writer = {
        let (store, stop, next_frame, lat) =
            (store.clone(), stop.clone(), next_frame.clone(), lat.clone());
        std::thread::spawn(move || {
            let start = Instant::now();
            let mut n = 0u32;
            while !stop.load(Ordering::Relaxed) {
                let f = next_frame.fetch_add(1, Ordering::Relaxed);
                for b in batches(f) {
                    let due = start + Duration::from_millis(50) * n;
                    if let Some(d) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(d);
                    }
                    n += 1;
                    let t = Instant::now();
                    store.put_batch(&b).unwrap();
                    lat.lock()
                        .unwrap()
                        .push((t, t.elapsed().as_micros() as u64));
                }
            }
        })
    };
    let during = |from: Instant, to: Instant| -> (usize, u64, u64) {
        let mut v: Vec<u64> = lat
            .lock()
            .unwrap()
            .iter()
            .filter(|(t, _)| *t >= from && *t <= to)
            .map(|x| x.1)
            .collect();
        let n = v.len();
        (n, pct(&mut v, 1.0), pct(&mut v, 0.99))
    };
    std::thread::sleep(Duration::from_secs(3));
    let now = Instant::now();
    let (n, max, p99) = during(now - Duration::from_secs(3), now);
    eprintln!(
        "retain: writer before the passes: {n} batches, put_batch max {:.1} ms, p99 {:.1} ms",
        max as f64 / 1e3,
        p99 as f64 / 1e3
    );
    let policy = Retention {
        max_age_us: Some(60_000_000),
        max_bytes: None,
        events_max_age_us: None,
    };
    for pass in 0..=passes {
        if pass > 0 {
            std::thread::sleep(Duration::from_secs(5));
        }
        let newest = store.newest_us().unwrap().unwrap();
        let t = Instant::now();
        let r = store.retain(&policy, newest).unwrap();
        let end = Instant::now();
        // a batch that started just before the pass and waited for its first step counts
        let (n, max, p99) = during(t - Duration::from_millis(50), end);
        eprintln!(
            "retain: pass {pass}: {:.3} s, {} blocks / {} records removed; writer: {n} batches, put_batch max {:.1} ms, p99 {:.1} ms",
            (end - t).as_secs_f64(),
            r.blocks,
            r.records,
            max as f64 / 1e3,
            p99 as f64 / 1e3
        );
        // what the numbers are of: the first pass removes the history beyond the window,
        // and after every pass none older than the window (bucket-exact: 1 s) is left
        if pass == 0 && frames / 10 > 61 {
            assert!(r.records > 0, "the first pass removed nothing");
        }
        let old = Query {
            to_us: Some(newest - 61_000_000),
            limit: Some(1),
            ..Query::default()
        };
        assert_eq!(
            store.query(&old).unwrap().count(),
            0,
            "pass {pass} left records older than the window"
        );
    }
    stop.store(true, Ordering::Relaxed);
    writer.join().unwrap();
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}
