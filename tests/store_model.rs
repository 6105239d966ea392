//! Model test of the store: random batches (with duplicates and out-of-order times),
//! random queries and restarts, checked against a `BTreeMap` model after every step.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;

use roadctx::store::{Near, NewRecord, Query, Retention, Store, StoreConfig};

/// xorshift64*: a tiny deterministic generator, so failures replay from the seed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

const T0: i64 = 1_768_464_000_000_000; // 2026-01-15T08:00:00Z
const CLASSES: [&str; 3] = ["car", "truck", "pedestrian"];

/// Model key: (time, object, line) — the store's result order.
type Model = BTreeMap<(i64, String, String), (String, f64, f64)>;

fn random_record(rng: &mut Rng) -> NewRecord {
    // a small universe so that identical records and same-time records recur
    let ts = T0 + rng.below(40) as i64 * 250_000 - 2_000_000; // some before T0: negative offsets
    let obj = format!("v{}", rng.below(6));
    let class = CLASSES[rng.below(3) as usize];
    let lat = 40.7484 + rng.below(20) as f64 * 0.0004;
    let lon = -73.9846 + rng.below(20) as f64 * 0.0004;
    let extra = rng.below(3);
    let secs = ts.div_euclid(1_000_000);
    let micros = ts.rem_euclid(1_000_000);
    let t = chrono::DateTime::from_timestamp(secs, (micros * 1000) as u32).unwrap();
    let line = format!(
        r#"{{"ts":"{}","object":"{obj}","class":"{class}","lat":{lat},"lon":{lon},"note":{extra}}}"#,
        t.to_rfc3339_opts(chrono::SecondsFormat::Micros, true)
    );
    NewRecord::from_line(&line).unwrap()
}

fn random_query(rng: &mut Rng) -> Query {
    let mut q = Query::default();
    if rng.below(2) == 0 {
        q.from_us = Some(T0 + rng.below(40) as i64 * 250_000 - 2_500_000);
    }
    if rng.below(2) == 0 {
        q.to_us = Some(q.from_us.unwrap_or(T0 - 3_000_000) + rng.below(40) as i64 * 300_000);
    }
    match rng.below(4) {
        0 => q.object = Some(format!("v{}", rng.below(7))),
        1 => q.class = Some(CLASSES[rng.below(3) as usize].to_string()),
        2 => {
            q.near = Some(Near {
                lat: 40.7484 + rng.below(20) as f64 * 0.0004,
                lon: -73.9846 + rng.below(20) as f64 * 0.0004,
                radius_m: rng.below(400) as f64,
            })
        }
        _ => {}
    }
    if rng.below(3) == 0 {
        q.limit = Some(rng.below(30) as usize);
    }
    q
}

fn model_answer(model: &Model, q: &Query) -> Vec<String> {
    model
        .iter()
        .filter(|((ts, obj, _), (class, lat, lon))| {
            q.from_us.is_none_or(|f| *ts >= f)
                && q.to_us.is_none_or(|t| *ts < t)
                && q.object.as_ref().is_none_or(|o| o == obj)
                && q.class.as_ref().is_none_or(|c| c == class)
                && q.near.is_none_or(|n| {
                    roadctx::store::haversine_m(n.lat, n.lon, *lat, *lon) <= n.radius_m
                })
        })
        .map(|((_, _, line), _)| line.clone())
        .take(q.limit.unwrap_or(usize::MAX))
        .collect()
}

fn run_seed(seed: u64) {
    let dir = tempdir(seed);
    // odd seeds use small segment files, so rotation and the deletion of emptied files
    // run between the model's restarts and retention passes
    let cfg = StoreConfig {
        bucket_us: 1_000_000,
        segment_bytes: if seed % 2 == 1 { 2048 } else { 64 << 20 },
        ..StoreConfig::default()
    };
    let mut store = Store::open(&dir, &cfg).unwrap();
    let mut model = Model::new();
    let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    for step in 0..120 {
        match rng.below(10) {
            0..=4 => {
                let n = 1 + rng.below(30) as usize;
                let batch: Vec<NewRecord> = (0..n).map(|_| random_record(&mut rng)).collect();
                let stats = store.put_batch(&batch).unwrap();
                let before = model.len();
                for r in &batch {
                    model.insert(
                        (r.key.ts_us, r.key.object.clone(), r.line.clone()),
                        (r.key.class.clone(), r.key.lat, r.key.lon),
                    );
                }
                assert_eq!(
                    stats.inserted as usize,
                    model.len() - before,
                    "seed {seed} step {step}: inserted"
                );
                assert_eq!(
                    stats.inserted + stats.duplicates,
                    n as u64,
                    "seed {seed} step {step}"
                );
            }
            5 => {
                drop(store);
                store = Store::open(&dir, &cfg).unwrap();
            }
            6 if rng.below(4) == 0 => {
                let now = T0 + rng.below(12) as i64 * 1_000_000;
                let age = rng.below(6) as i64 * 1_000_000;
                let removed = store
                    .retain(
                        &Retention {
                            max_age_us: Some(age),
                            max_bytes: None,
                            events_max_age_us: None,
                        },
                        now,
                    )
                    .unwrap();
                // retention removes whole buckets older than the cutoff bucket
                let cutoff = (now - age).div_euclid(1_000_000) * 1_000_000;
                let before = model.len();
                model.retain(|(ts, _, _), _| ts.div_euclid(1_000_000) * 1_000_000 >= cutoff);
                assert_eq!(
                    removed.records as usize,
                    before - model.len(),
                    "seed {seed} step {step}: retention"
                );
            }
            _ => {
                let q = random_query(&mut rng);
                let got: Vec<String> = store
                    .query(&q)
                    .unwrap()
                    .map(|r| r.unwrap().line().to_string())
                    .collect();
                assert_eq!(
                    got,
                    model_answer(&model, &q),
                    "seed {seed} step {step}: {q:?}"
                );
            }
        }
        assert_eq!(
            store.stats().unwrap().records as usize,
            model.len(),
            "seed {seed} step {step}: count"
        );
    }
    let all: Vec<String> = store
        .query(&Query::default())
        .unwrap()
        .map(|r| r.unwrap().line().to_string())
        .collect();
    assert_eq!(all, model_answer(&model, &Query::default()));
    if seed % 2 == 1 {
        // small segment files: closed segments had their index entries sealed, and the
        // model held through it
        let sealed = std::fs::read_dir(dir.join("sealed")).map_or(0, |d| d.count());
        assert!(sealed > 0, "seed {seed}: no segment was sealed");
    }
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempdir(seed: u64) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-model-{}-{seed}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn store_matches_a_btreemap_model_across_restarts() {
    for seed in 1..=12 {
        run_seed(seed);
    }
}

#[test]
fn size_cap_removes_oldest_blocks_first() {
    let dir = tempdir(999);
    let store = Store::open(&dir, &StoreConfig::default()).unwrap();
    let mut rng = Rng(7);
    let batch: Vec<NewRecord> = (0..200).map(|_| random_record(&mut rng)).collect();
    store.put_batch(&batch).unwrap();
    let before = store.stats().unwrap();
    let cap = before.record_bytes / 2;
    store
        .retain(
            &Retention {
                max_age_us: None,
                max_bytes: Some(cap),
                events_max_age_us: None,
            },
            0,
        )
        .unwrap();
    let after = store.stats().unwrap();
    assert!(after.record_bytes <= cap, "{after:?} over cap {cap}");
    assert!(after.records > 0 && after.records < before.records);
    // what is left is the newest data: every removed record is in an older (or the same,
    // partly removed) bucket than every record left
    let left: Vec<(i64, String)> = store
        .query(&Query::default())
        .unwrap()
        .map(|r| r.unwrap())
        .map(|r| (r.ts_us, r.line().to_string()))
        .collect();
    let left_lines: std::collections::BTreeSet<&str> =
        left.iter().map(|(_, l)| l.as_str()).collect();
    let bucket = |t: i64| t.div_euclid(1_000_000);
    let min_left = left.iter().map(|(t, _)| bucket(*t)).min().unwrap();
    let max_removed = batch
        .iter()
        .filter(|r| !left_lines.contains(r.line.as_str()))
        .map(|r| bucket(r.key.ts_us))
        .max()
        .unwrap();
    assert!(
        max_removed <= min_left,
        "removed bucket {max_removed} is newer than kept bucket {min_left}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn opening_bad_paths_gives_clear_errors() {
    let dir = tempdir(1000);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("notes.txt"), "hello").unwrap();
    let err = Store::open(&dir, &StoreConfig::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("is not a roadctx store"), "{err}");
    let file = dir.join("notes.txt");
    let err = Store::open(&file, &StoreConfig::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("is not a roadctx store"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
