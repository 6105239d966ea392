//! Sealed index files from the outside: a store whose closed segments had their index
//! entries moved out of sled answers every kind of query, retention pass and re-ingest
//! exactly as a store of the same records that sealed nothing, across restarts, and a
//! sealed file lost or left over is handled at open and by `store repair`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use roadctx::store::{repair, Near, NewRecord, Query, Retention, Store, StoreConfig};

const T0: i64 = 1_768_464_000_000_000; // 2026-01-15T08:00:00Z
const CLASSES: [&str; 3] = ["car", "truck", "bus"];

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-sealed-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// One frame of `objects` vehicles at 10 Hz, each driving its own lane.
fn frame(i: i64, objects: u32) -> Vec<NewRecord> {
    let ts = T0 + i * 100_000;
    let t = chrono::DateTime::from_timestamp(ts.div_euclid(1_000_000), 0).unwrap()
        + chrono::Duration::microseconds(ts.rem_euclid(1_000_000));
    (0..objects)
        .map(|o| {
            let lat = 40.7484 + f64::from(o) * 0.00003;
            let lon = -73.9846 + i as f64 * 0.000_02;
            let line = format!(
                r#"{{"ts":"{}","object":"v{o}","class":"{}","lat":{lat:.7},"lon":{lon:.7},"speed_mps":{}}}"#,
                t.to_rfc3339_opts(chrono::SecondsFormat::Micros, true),
                CLASSES[o as usize % 3],
                (i + i64::from(o)) % 17
            );
            NewRecord::from_line(&line).unwrap()
        })
        .collect()
}

fn small_segments() -> StoreConfig {
    StoreConfig {
        segment_bytes: 16 << 10,
        ..StoreConfig::default()
    }
}

/// Writes the same 90 s of 12 vehicles into a store that seals (16 KiB segments) and one
/// that never does (default 64 MiB segments), a frame per batch.
fn pair(name: &str) -> (PathBuf, Store, PathBuf, Store) {
    let (a, b) = (
        tempdir(&format!("{name}-sealed")),
        tempdir(&format!("{name}-plain")),
    );
    let sealed = Store::open(&a, &small_segments()).unwrap();
    let plain = Store::open(&b, &StoreConfig::default()).unwrap();
    for i in 0..900 {
        let f = frame(i, 12);
        sealed.put_batch(&f).unwrap();
        plain.put_batch(&f).unwrap();
    }
    (a, sealed, b, plain)
}

fn remove(dirs: &[&Path]) {
    for d in dirs {
        let _ = std::fs::remove_dir_all(d);
    }
}

fn sealed_files(dir: &Path) -> usize {
    std::fs::read_dir(dir.join("sealed"))
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().ends_with(".idx"))
                .count()
        })
        .unwrap_or(0)
}

fn lines(store: &Store, q: &Query) -> Vec<String> {
    store
        .query(q)
        .unwrap()
        .map(|r| r.unwrap().line().to_string())
        .collect()
}

fn queries() -> Vec<Query> {
    let mut out = vec![Query::default()];
    for (from, to) in [(0, 90), (10, 15), (44, 47), (80, 200), (-5, 3)] {
        let window = |q: Query| Query {
            from_us: Some(T0 + from * 1_000_000),
            to_us: Some(T0 + to * 1_000_000),
            ..q
        };
        out.push(window(Query::default()));
        out.push(window(Query {
            object: Some("v3".into()),
            ..Query::default()
        }));
        out.push(window(Query {
            class: Some("bus".into()),
            ..Query::default()
        }));
        out.push(window(Query {
            near: Some(Near {
                lat: 40.7486,
                lon: -73.9846 + 0.0009,
                radius_m: 40.0,
            }),
            ..Query::default()
        }));
    }
    out.push(Query {
        object: Some("v11".into()),
        limit: Some(7),
        ..Query::default()
    });
    out.push(Query {
        object: Some("nobody".into()),
        ..Query::default()
    });
    out
}

fn same_answers(sealed: &Store, plain: &Store) {
    for q in queries() {
        let want = lines(plain, &q);
        assert_eq!(lines(sealed, &q), want, "{q:?}");
    }
    assert_eq!(
        sealed.stats().unwrap().records,
        plain.stats().unwrap().records
    );
    assert_eq!(sealed.newest_us().unwrap(), plain.newest_us().unwrap());
}

#[test]
fn a_sealed_store_answers_as_one_that_sealed_nothing_across_restarts() {
    let (a, sealed, b, plain) = pair("answers");
    assert!(
        sealed_files(&a) >= 20,
        "closed segments sealed: {}",
        sealed_files(&a)
    );
    assert_eq!(sealed_files(&b), 0);
    assert!(!lines(&plain, &Query::default()).is_empty());
    same_answers(&sealed, &plain);
    drop(sealed);
    let sealed = Store::open(&a, &small_segments()).unwrap();
    same_answers(&sealed, &plain);
    // a record sent again into a sealed second is a duplicate, not a second copy
    let again = sealed.put_batch(&frame(100, 12)).unwrap();
    assert_eq!((again.inserted, again.duplicates), (0, 12));
    same_answers(&sealed, &plain);
    drop(sealed);
    let report = repair::verify(&a).unwrap();
    assert!(report.is_clean(), "{:?}", report.problems);
    assert_eq!(report.records, 900 * 12);
    drop(plain);
    remove(&[&a, &b]);
}

#[test]
fn retention_cuts_sealed_segments_exactly_as_it_removes_blocks_from_sled() {
    let (a, sealed, b, plain) = pair("retain");
    let before = sealed_files(&a);
    for age_s in [80, 61, 60, 30, 5] {
        let policy = Retention {
            max_age_us: Some(age_s * 1_000_000),
            ..Retention::default()
        };
        let now = T0 + 90 * 1_000_000;
        let got = sealed.retain(&policy, now).unwrap();
        let want = plain.retain(&policy, now).unwrap();
        assert_eq!(got.records, want.records, "age {age_s} s");
        same_answers(&sealed, &plain);
    }
    assert!(
        sealed_files(&a) < before,
        "whole sealed segments were deleted"
    );
    // and across a restart: a cut segment's entries before its first bucket stay removed
    drop(sealed);
    let sealed = Store::open(&a, &small_segments()).unwrap();
    same_answers(&sealed, &plain);
    drop(sealed);
    assert!(repair::verify(&a).unwrap().is_clean());
    // a rebuild of the index leaves out what retention removed from sealed segments too
    repair::repair(&a).unwrap();
    let sealed = Store::open(&a, &small_segments()).unwrap();
    same_answers(&sealed, &plain);
    drop((sealed, plain));
    remove(&[&a, &b]);
}

#[test]
fn a_size_cap_removes_the_oldest_seconds_of_sealed_segments_first() {
    let (a, sealed, b, plain) = pair("cap");
    drop(plain);
    let _ = std::fs::remove_dir_all(&b);
    let held = sealed.stats().unwrap().record_bytes;
    let cap = held / 3;
    let policy = Retention {
        max_bytes: Some(cap),
        ..Retention::default()
    };
    let removed = sealed.retain(&policy, T0).unwrap();
    let after = sealed.stats().unwrap();
    assert!(after.record_bytes <= cap, "{after:?} over {cap}");
    assert!(
        after.record_bytes > cap / 2,
        "{after:?}: far more went than needed"
    );
    let left = lines(&sealed, &Query::default());
    assert_eq!(left.len() as u64, after.records);
    assert_eq!(removed.records + after.records, 900 * 12);
    // what is left is the newest history, whole seconds of it
    let all: Vec<String> = (0..900)
        .flat_map(|i| frame(i, 12))
        .map(|r| r.line)
        .collect();
    let mut want: Vec<String> = all[all.len() - left.len()..].to_vec();
    want.sort_by_key(|l| {
        let r = NewRecord::from_line(l).unwrap();
        (r.key.ts_us, r.key.object.clone(), l.clone())
    });
    assert_eq!(left, want);
    assert_eq!(left.len() % 12, 0);
    drop(sealed);
    let _ = std::fs::remove_dir_all(&a);
}

#[test]
fn a_lost_sealed_file_refuses_the_open_and_repair_rebuilds_it() {
    let (a, sealed, b, plain) = pair("lost");
    drop(sealed);
    // a file a seal never committed (a kill between the rename and sled's batch) goes
    std::fs::write(a.join("sealed").join("00009999-00000000.idx"), b"junk").unwrap();
    let sealed = Store::open(&a, &small_segments()).unwrap();
    assert!(!a.join("sealed").join("00009999-00000000.idx").exists());
    same_answers(&sealed, &plain);
    drop(sealed);
    let victim = std::fs::read_dir(a.join("sealed"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "idx"))
        .unwrap();
    std::fs::remove_file(&victim).unwrap();
    let err = Store::open(&a, &small_segments()).unwrap_err().to_string();
    assert!(
        err.contains("is missing") && err.contains("roadctx store repair"),
        "{err}"
    );
    let report = repair::verify(&a).unwrap();
    assert!(!report.is_clean());
    repair::repair(&a).unwrap();
    let sealed = Store::open(&a, &small_segments()).unwrap();
    same_answers(&sealed, &plain);
    // the rebuilt index seals again as the writer goes on
    for i in 900..1200 {
        let f = frame(i, 12);
        sealed.put_batch(&f).unwrap();
        plain.put_batch(&f).unwrap();
    }
    assert!(sealed_files(&a) >= 20);
    same_answers(&sealed, &plain);
    drop((sealed, plain));
    remove(&[&a, &b]);
}

#[test]
fn a_page_damaged_in_a_sealed_file_is_named_by_the_query_and_by_verify() {
    let (a, sealed, b, plain) = pair("damaged");
    drop((sealed, plain));
    let victim = std::fs::read_dir(a.join("sealed"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "idx"))
        .unwrap();
    let mut bytes = std::fs::read(&victim).unwrap();
    bytes[10] ^= 0xFF; // inside the first page
    std::fs::write(&victim, &bytes).unwrap();
    let store = Store::open(&a, &small_segments()).unwrap();
    let err = store
        .query(&Query::default())
        .unwrap()
        .find_map(Result::err)
        .expect("the damaged page is reported")
        .to_string();
    let name = victim.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        err.contains(&name) && err.contains("checksum") && err.contains("store repair"),
        "{err}"
    );
    drop(store);
    let report = repair::verify(&a).unwrap();
    assert!(
        report.problems.iter().any(|p| p.what.contains(&name)),
        "{:?}",
        report.problems
    );
    remove(&[&a, &b]);
}

#[test]
fn a_query_running_while_segments_are_sealed_misses_nothing_and_repeats_nothing() {
    let dir = tempdir("concurrent");
    let store = Store::open(&dir, &small_segments()).unwrap();
    for i in 0..300 {
        store.put_batch(&frame(i, 12)).unwrap();
    }
    let before: Vec<String> = lines(&store, &Query::default());
    let object = Query {
        object: Some("v5".into()),
        ..Query::default()
    };
    let before_object = lines(&store, &object);
    // a full scan and an object's history, started now and read while the writer seals the
    // segments that were still open (their entries then leave sled for sealed files)
    let mut scan = store.query(&Query::default()).unwrap();
    let first = scan.next().unwrap().unwrap().line().to_string();
    let sealed_at_start = sealed_files(&dir);
    for i in 300..600 {
        store.put_batch(&frame(i, 12)).unwrap();
    }
    assert!(sealed_files(&dir) > sealed_at_start + 10);
    let mut got = vec![first];
    got.extend(scan.map(|r| r.unwrap().line().to_string()));
    // everything stored before the query began, once and in order; newer records may follow
    assert_eq!(&got[..before.len()], &before[..]);
    let mut keys: Vec<(i64, String, String)> = got
        .iter()
        .map(|l| {
            let r = NewRecord::from_line(l).unwrap();
            (r.key.ts_us, r.key.object.clone(), l.clone())
        })
        .collect();
    let n = keys.len();
    keys.dedup();
    assert_eq!(keys.len(), n, "a record returned twice");
    assert!(keys.windows(2).all(|w| w[0] <= w[1]), "out of order");
    let all = lines(&store, &object);
    assert_eq!(&all[..before_object.len()], &before_object[..]);
    drop(store);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Writes the seeds of the `sealed_index` fuzz target (`tests/fixtures/fuzz/sealed_index/`):
/// the smallest sealed files of a store of three vehicles with 2 KiB segments.
/// `cargo test --test store_sealed -- --ignored write_sealed_fuzz_seeds`
#[test]
#[ignore = "writes fixtures"]
fn write_sealed_fuzz_seeds() {
    let dir = tempdir("seeds");
    let cfg = StoreConfig {
        segment_bytes: 2048,
        ..StoreConfig::default()
    };
    let store = Store::open(&dir, &cfg).unwrap();
    for i in 0..40 {
        store.put_batch(&frame(i * 7, 3)).unwrap();
    }
    drop(store);
    let mut files: Vec<(u64, PathBuf)> = std::fs::read_dir(dir.join("sealed"))
        .unwrap()
        .flatten()
        .map(|e| (e.metadata().unwrap().len(), e.path()))
        .collect();
    files.sort();
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz/sealed_index");
    std::fs::create_dir_all(&out).unwrap();
    for (n, (_, f)) in files.iter().take(3).enumerate() {
        std::fs::copy(f, out.join(format!("seed-{n}.idx"))).unwrap();
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The child of the kill test: writes frames from `ROADCTX_SEALED_FROM` on into the store
/// at `ROADCTX_SEALED_DIR` (16 KiB segments, so it seals every few writes) and prints
/// `ack N` once frame N's batch is durable. Run by the test below; does nothing alone.
#[test]
#[ignore = "the child process of a_kill_at_any_moment_of_sealing_loses_and_repeats_nothing"]
fn sealed_writer_child() {
    let Some(dir) = std::env::var_os("ROADCTX_SEALED_DIR") else {
        return;
    };
    let from: i64 = std::env::var("ROADCTX_SEALED_FROM")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let store = Store::open(Path::new(&dir), &small_segments()).unwrap();
    let mut out = std::io::stdout();
    for i in from.. {
        store.put_batch(&frame(i, 12)).unwrap();
        use std::io::Write as _;
        writeln!(out, "ack {i}").unwrap();
        out.flush().unwrap();
    }
}

#[test]
fn a_kill_at_any_moment_of_sealing_loses_and_repeats_nothing() {
    use std::io::BufRead as _;
    let dir = tempdir("kills");
    let kills: u64 = std::env::var("ROADCTX_CRASH_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(12);
    let mut acked: i64 = -1;
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    for k in 0..kills {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        let wanted = 5 + (rng % 60) as i64;
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--ignored", "--exact", "sealed_writer_child", "--nocapture"])
            .env("ROADCTX_SEALED_DIR", &dir)
            .env("ROADCTX_SEALED_FROM", (acked + 1).to_string())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let reader = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut seen = 0;
        for line in reader.lines() {
            let line = line.unwrap();
            if let Some(n) = line
                .strip_prefix("ack ")
                .and_then(|n| n.parse::<i64>().ok())
            {
                acked = acked.max(n);
                seen += 1;
                if seen >= wanted {
                    break;
                }
            }
        }
        child.kill().unwrap(); // SIGKILL, mid-write or mid-seal
        child.wait().unwrap();
        assert!(seen > 0, "kill {k}: the child acknowledged nothing");
    }
    let store = Store::open(&dir, &small_segments()).unwrap();
    let got = lines(&store, &Query::default());
    // every acknowledged frame, each record once; a batch past the last ack is whole or absent
    assert_eq!(got.len() % 12, 0, "a batch stored in part");
    let frames = (got.len() / 12) as i64;
    assert!(
        frames > acked,
        "acknowledged {} frames, {frames} stored",
        acked + 1
    );
    assert!(
        frames <= acked + 2,
        "{frames} stored, {} acknowledged",
        acked + 1
    );
    let mut want: Vec<String> = (0..frames)
        .flat_map(|i| frame(i, 12))
        .map(|r| r.line)
        .collect();
    want.sort_by_key(|l| {
        let r = NewRecord::from_line(l).unwrap();
        (r.key.ts_us, r.key.object.clone(), l.clone())
    });
    assert_eq!(got, want);
    assert!(sealed_files(&dir) > 10);
    drop(store);
    let report = repair::verify(&dir).unwrap();
    assert!(report.is_clean(), "{:?}", report.problems);
    let _ = std::fs::remove_dir_all(&dir);
}
