//! Memory of the store under the soak's write pattern, without the daemon (ignored by
//! default; a measurement, not CI):
//!
//! ```sh
//! cargo test --release --test store_memory -- --ignored --nocapture
//! ```
//!
//! Writes what `roadctx serve` writes during the soak (`tests/serve_soak.rs`): 10 units ×
//! 200 objects × 10 Hz, in batches of `ROADCTX_MEM_BATCH` records (1,000: the daemon's
//! `batch_max`, 50 ms at 20,000 records/s), each batch synced, as fast as the store takes
//! them, `ROADCTX_MEM_RECORDS` records in all (12,000,000: the soak's ten minutes). Prints
//! this process's VmRSS every 1,000,000 records, so the store's memory can be told from the
//! daemon's in seconds rather than minutes. `ROADCTX_MEM_CACHE_MIB` sets the page cache
//! (64, the daemon's default), `ROADCTX_MEM_BUCKET_MS` the store's time bucket (1,000:
//! the default; with larger batches, a larger bucket gives fewer sled keys per record).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Instant;

use roadctx::store::{NewRecord, Store, StoreConfig};

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn rss_kib() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// The soak's record of object `j` of unit `u` in frame `f` (see `tests/serve_soak.rs`).
fn record(u: usize, j: usize, f: u64, hz: u64) -> String {
    let t_ms = 1_768_464_000_000u64 + f * 1000 / hz;
    let ts = chrono::DateTime::from_timestamp_millis(t_ms as i64)
        .unwrap()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    let lane = j % 4;
    let speed = if j.is_multiple_of(20) {
        0.2
    } else {
        8.0 + (j % 7) as f64
    };
    let along = (j as f64 * 7.0 + f as f64 * speed / hz as f64) % 400.0;
    let lat = 48.1 + u as f64 * 0.002 + along / 111_320.0;
    let lon = 11.5 + lane as f64 * 3.5 / 74_000.0;
    format!(
        r#"{{"ts":"{ts}","frame":{f},"object":"u{u}-o{j:03}","class":"car","score":0.9,"lat":{lat:.7},"lon":{lon:.7},"speed_mps":{speed},"heading_deg":0.0,"lane":"L{lane}","lane_index":{lane},"lateral_offset_m":0.1,"source":"rsu-{u}","u":[0.9,0.8,0.9,0.7]}}"#
    )
}

#[test]
#[ignore = "measurement: writes gigabytes; run with --ignored"]
fn store_memory_under_the_soak_pattern() {
    let total = env("ROADCTX_MEM_RECORDS", 12_000_000);
    let batch_max = env("ROADCTX_MEM_BATCH", 1000) as usize;
    let cache_mib = env("ROADCTX_MEM_CACHE_MIB", 64);
    let (units, objects, hz) = (10usize, 200usize, 10u64);
    let dir = std::env::temp_dir().join(format!("roadctx-mem-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bucket_ms = env("ROADCTX_MEM_BUCKET_MS", 1000) as i64;
    let cfg = StoreConfig {
        cache_bytes: cache_mib << 20,
        bucket_us: bucket_ms * 1000,
        ..StoreConfig::default()
    };
    let store = Store::open(&dir, &cfg).unwrap();
    let t0 = Instant::now();
    let mut batch: Vec<NewRecord> = Vec::with_capacity(batch_max);
    let mut written = 0u64;
    let mut next_report = 1_000_000u64;
    eprintln!("mem: start VmRSS {} MiB", rss_kib() / 1024);
    'frames: for f in 0.. {
        // the daemon sees the units' frames interleaved
        for u in 0..units {
            for j in 0..objects {
                batch.push(NewRecord::from_line(&record(u, j, f, hz)).unwrap());
                if batch.len() == batch_max {
                    store.put_batch(&batch).unwrap();
                    written += batch.len() as u64;
                    batch.clear();
                    if written >= next_report {
                        next_report += 1_000_000;
                        eprintln!(
                            "mem: {:>5.1} M records ({:>4.0} s of soak) in {:>5.1} s: VmRSS {} MiB",
                            written as f64 / 1e6,
                            written as f64 / 20_000.0,
                            t0.elapsed().as_secs_f64(),
                            rss_kib() / 1024
                        );
                    }
                    if written >= total {
                        break 'frames;
                    }
                }
            }
        }
    }
    store.flush().unwrap();
    assert_eq!(store.stats().unwrap().records, written);
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}
