//! Store benchmark of the store targets, each number beside a baseline measured in the same run:
//!
//! * ingest end to end (parse + index + flush every 1,000 records) against the naive layout
//!   (one sled key per record plus three index keys), records/s and disk use vs JSONL size;
//! * peak RSS while ingesting;
//! * on a store holding one hour of 50 objects at 10 Hz (1.8 M records): one object's
//!   5-minute history and every record within 50 m of a point over 10 minutes, against the
//!   same answers computed by scanning the time range without an index.
//!
//! `cargo bench --bench store` (add `-- --quick` for a 10× smaller run). Needs python3 for
//! `scripts/gen_workload.py`. Prints a markdown table for BENCHMARKS.md.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::time::Instant;

use roadctx::ingest::{ingest_source, open_source, IngestOptions, IngestSummary};
use roadctx::store::naive::NaiveStore;
use roadctx::store::{haversine_m, Near, NewRecord, Query, Store, StoreConfig, StoredRecord};

fn gen(frames: u32, objects: u32, seed: u32, out: &Path) {
    if out.exists() {
        return;
    }
    let ok = std::process::Command::new("python3")
        .args([
            "scripts/gen_workload.py",
            "--frames",
            &frames.to_string(),
            "--objects",
            &objects.to_string(),
        ])
        .args(["--seed", &seed.to_string(), "-o"])
        .arg(out)
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(ok, "python3 scripts/gen_workload.py failed");
}

fn dir_bytes(p: &Path) -> u64 {
    let mut n = 0;
    if let Ok(rd) = std::fs::read_dir(p) {
        for e in rd.flatten() {
            let m = e
                .metadata()
                .map(|m| (m.is_dir(), m.len()))
                .unwrap_or((false, 0));
            n += if m.0 { dir_bytes(&e.path()) } else { m.1 };
        }
    }
    n
}

fn vm_hwm_mb() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

fn ingest_ours(path: &Path, db: &Path) -> (f64, u64) {
    let _ = std::fs::remove_dir_all(db);
    let store = Store::open(db, &StoreConfig::default()).unwrap();
    let t = Instant::now();
    let mut summary = IngestSummary::default();
    let name = path.display().to_string();
    let src = open_source(&name).unwrap();
    ingest_source(
        &store,
        &name,
        src,
        &IngestOptions::default(),
        &mut summary,
        &mut |_| {},
    )
    .unwrap();
    let s = t.elapsed().as_secs_f64();
    drop(store);
    (summary.accepted as f64 / s, dir_bytes(db))
}

fn ingest_naive(path: &Path, db: &Path) -> (f64, u64) {
    let _ = std::fs::remove_dir_all(db);
    let store = NaiveStore::open(db).unwrap();
    let t = Instant::now();
    let text = std::fs::read_to_string(path).unwrap();
    let mut batch = Vec::with_capacity(1000);
    let mut n = 0u64;
    for line in text.lines() {
        batch.push(NewRecord::from_line(line).unwrap());
        if batch.len() == 1000 {
            store.put_batch(&batch).unwrap();
            n += batch.len() as u64;
            batch.clear();
        }
    }
    store.put_batch(&batch).unwrap();
    n += batch.len() as u64;
    let s = t.elapsed().as_secs_f64();
    drop(store);
    (n as f64 / s, dir_bytes(db))
}

/// CPU time of this thread in ms (`/proc/thread-self/schedstat`), a fairer absolute than
/// wall time on a shared machine.
fn thread_cpu_ms() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map(|ns| ns / 1e6)
        .unwrap_or(f64::NAN)
}

/// Times `q` through the store's indexes and the same answer from an unindexed scan of its
/// time range filtered by `keep`; checks both count the same. Returns both in ms, wall
/// time, and the indexed query's CPU time.
fn against_scan(store: &Store, q: &Query, keep: impl Fn(&StoredRecord) -> bool) -> (f64, f64, f64) {
    let c = thread_cpu_ms();
    let t = Instant::now();
    // every returned line is read, so a lazy result cannot look fast
    let n: (usize, usize) = store
        .query(q)
        .unwrap()
        .map(|r| r.unwrap().line().len())
        .fold((0, 0), |(n, b), l| (n + 1, b + l));
    let indexed = t.elapsed().as_secs_f64() * 1e3;
    let cpu = thread_cpu_ms() - c;
    // `--no-baseline` (profiling the indexed path only) skips the scan and its check
    if std::env::args().any(|a| a == "--no-baseline") {
        return (indexed, f64::NAN, cpu);
    }
    let t = Instant::now();
    let scan = Query {
        from_us: q.from_us,
        to_us: q.to_us,
        ..Query::default()
    };
    let base = store
        .query(&scan)
        .unwrap()
        .map(|r| r.unwrap())
        .filter(|r| keep(r))
        .fold((0, 0), |(n, b), r| (n + 1, b + r.line().len()));
    let scanned = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(n, base, "index and scan disagree for {q:?}");
    (indexed, scanned, cpu)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let scratch = std::env::var_os("ROADCTX_BENCH_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("roadctx-bench"));
    std::fs::create_dir_all(&scratch).unwrap();
    let (frames, hour) = if quick { (300, 3_600) } else { (3000, 36_000) };
    let w = scratch.join(format!("w{frames}x50.jsonl"));
    gen(frames, 50, 1, &w);
    let jsonl = std::fs::metadata(&w).unwrap().len();

    println!("| measure | roadctx | baseline | ratio |");
    println!("|---|---:|---:|---:|");
    // `--queries-only` skips the ingest rows (for profiling the history queries)
    if !std::env::args().any(|a| a == "--queries-only") {
        let (ours_rps, ours_disk) = ingest_ours(&w, &scratch.join("db-ours"));
        let rss = vm_hwm_mb();
        let (naive_rps, naive_disk) = ingest_naive(&w, &scratch.join("db-naive"));

        println!("| ingest w{frames}x50, records/s (flush every 1,000) | {ours_rps:.0} | {naive_rps:.0} (key per record + 3 index keys) | {:.1}× |", ours_rps / naive_rps);
        println!(
            "| disk use / JSONL size | {:.2} | {:.2} | {:.2}× smaller |",
            ours_disk as f64 / jsonl as f64,
            naive_disk as f64 / jsonl as f64,
            naive_disk as f64 / ours_disk as f64
        );
        println!("| peak RSS while ingesting (MB, whole process) | {rss:.0} | | |");
    }

    // One hour of 50 objects at 10 Hz.
    let h = scratch.join(format!("w{hour}x50.jsonl"));
    gen(hour, 50, 3, &h);
    let db = scratch.join(format!("db-hour-{hour}-cells"));
    if !db.exists() {
        ingest_ours(&h, &db);
    }
    let store = Store::open(&db, &StoreConfig::default()).unwrap();
    let t0 = 1_768_464_000_000_000i64; // 2026-01-15T08:00:00Z
    let span = hour as i64 * 100_000;
    let mut seed = 12345u64;
    let mut rnd = |n: u64| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed % n
    };
    let (mut obj_ms, mut obj_base_ms, mut near_ms, mut near_base_ms) =
        (vec![], vec![], vec![], vec![]);
    let (mut obj_cpu, mut near_cpu) = (vec![], vec![]);
    let win5 = 300_000_000i64.min(span / 2);
    let win10 = 600_000_000i64.min(span / 2);
    for _ in 0..15 {
        let from = t0 + rnd((span - win5) as u64) as i64;
        let obj = format!("obj-{:05}", rnd(50));
        let q = Query {
            from_us: Some(from),
            to_us: Some(from + win5),
            object: Some(obj.clone()),
            ..Query::default()
        };
        let (a, b, c) = against_scan(&store, &q, |r| r.object() == obj);
        obj_ms.push(a);
        obj_base_ms.push(b);
        obj_cpu.push(c);

        let from = t0 + rnd((span - win10) as u64) as i64;
        let probe = store
            .query(&Query {
                from_us: Some(from),
                limit: Some(1 + rnd(40) as usize),
                ..Query::default()
            })
            .unwrap()
            .last()
            .unwrap()
            .unwrap();
        let near = Near {
            lat: probe.lat,
            lon: probe.lon,
            radius_m: 50.0,
        };
        let q = Query {
            from_us: Some(from),
            to_us: Some(from + win10),
            near: Some(near),
            ..Query::default()
        };
        let (a, b, c) = against_scan(&store, &q, |r| {
            haversine_m(near.lat, near.lon, r.lat, r.lon) <= 50.0
        });
        near_ms.push(a);
        near_base_ms.push(b);
        near_cpu.push(c);
    }
    let records = store.stats().unwrap().records;
    let (a, b, c) = (median(obj_ms), median(obj_base_ms), median(obj_cpu));
    println!("| one object's 5-min history in {records} records, median ms (CPU {c:.2}) | {a:.2} | {b:.2} (time scan, no index) | {:.1}× |", b / a);
    let (a, b, c) = (median(near_ms), median(near_base_ms), median(near_cpu));
    println!("| records within 50 m over 10 min, median ms (CPU {c:.2}) | {a:.2} | {b:.2} (time scan, no index) | {:.1}× |", b / a);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average: {}", load.trim());
}
