//! `roadctx export`: a tree of Parquet parts partitioned by table, UTC day and unit, read
//! back with the parquet crate's own reader and independently with DuckDB + pyarrow
//! (`tests/fixtures/export/read_back.py`, `ROADCTX_PYTHON` or `python3`; the tests fail when
//! they are missing); counts and values must match the input, and a tree appended to by
//! several exports holds every record once.
#![cfg(feature = "parquet")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;
use roadctx::store::{NewRecord, Store, StoreConfig};
use serde_json::Value;

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Records over two UTC days (one with a +02:00 offset that is still the first UTC day),
/// two units and none, with lists, boxes and fields outside the schema.
fn workload() -> Vec<String> {
    let mut v = Vec::new();
    for i in 0..120u32 {
        let (day, h) = if i < 70 { ("15", 23) } else { ("16", 0) };
        let src = match i % 3 {
            0 => r#","source":"rsu-a""#,
            1 => r#","source":"rsu-b""#,
            _ => "",
        };
        let u = if i % 4 == 0 {
            format!(r#","u":[0.9,{:.2},0.5]"#, i as f64 / 200.0)
        } else if i % 4 == 1 {
            r#","u":[]"#.to_string()
        } else {
            String::new()
        };
        let bbox = if i % 5 == 0 {
            format!(r#","bbox":[{i}.5,2,30,40]"#)
        } else {
            String::new()
        };
        v.push(format!(
            r#"{{"ts":"2026-01-{day}T{h:02}:{:02}:{:02}.{:03}Z","object":"v{}","class":"{}","lat":48.{:04},"lon":11.5,"speed_mps":{}.25{src}{u}{bbox},"weather":"rain"}}"#,
            (i % 60) / 10 * 10 + 5,
            i % 60,
            i * 7 % 1000,
            i % 9,
            if i % 2 == 0 { "car" } else { "truck" },
            1000 + i,
            i % 13
        ));
    }
    // An offset time: 2026-01-16T01:30+02:00 is 2026-01-15T23:30Z.
    v.push(r#"{"ts":"2026-01-16T01:30:00.000+02:00","object":"off","class":"bus","lat":48.2,"lon":11.6,"source":"rsu-a"}"#.to_string());
    v
}

fn field_f64(f: &Field) -> Option<f64> {
    match f {
        Field::Double(x) => Some(*x),
        _ => None,
    }
}

struct Row {
    ts_us: i64,
    object: String,
    speed: Option<f64>,
    u: Option<Vec<f64>>,
    bbox_u1: Option<f64>,
    source: Option<String>,
    record: String,
}

fn read_rust(path: &Path) -> Vec<Row> {
    let r = SerializedFileReader::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut out = Vec::new();
    for row in r.get_row_iter(None).unwrap() {
        let row = row.unwrap();
        let m: BTreeMap<&str, &Field> = row
            .get_column_iter()
            .map(|(k, v)| (k.as_str(), v))
            .collect();
        let ts_us = match m["ts"] {
            Field::TimestampMicros(t) => *t,
            other => panic!("ts is {other:?}"),
        };
        let s = |k: &str| match m[k] {
            Field::Str(s) => Some(s.clone()),
            Field::Null => None,
            other => panic!("{k} is {other:?}"),
        };
        let u = match m["u"] {
            Field::Null => None,
            Field::ListInternal(l) => Some(l.elements().iter().filter_map(field_f64).collect()),
            other => panic!("u is {other:?}"),
        };
        out.push(Row {
            ts_us,
            object: s("object").unwrap(),
            speed: field_f64(m["speed_mps"]),
            u,
            bbox_u1: field_f64(m["bbox_u1"]),
            source: s("source"),
            record: s("record").unwrap(),
        });
    }
    out
}

fn fill(db: &Path) -> Vec<NewRecord> {
    fill_lines(db, &workload())
}

fn fill_lines(db: &Path, lines: &[String]) -> Vec<NewRecord> {
    let recs: Vec<NewRecord> = lines
        .iter()
        .map(|l| NewRecord::from_line(l).unwrap())
        .collect();
    let store = Store::open(db, &StoreConfig::default()).unwrap();
    store.put_batch(&recs).unwrap();
    recs
}

fn export(db: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--db"])
        .arg(db)
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// The parts in one partition folder.
fn parts(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(rd) => rd.map(|e| e.unwrap().path()).collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

/// Every records row of the tree, read by DuckDB and pyarrow.
fn read_back(out: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/export/read_back.py");
    // scripts/test.sh installs pyarrow and DuckDB into .venv and names its python here.
    let python = std::env::var("ROADCTX_PYTHON").unwrap_or_else(|_| "python3".to_string());
    match Command::new(&python).arg(&script).arg(out).output() {
        Ok(o) if o.status.success() => serde_json::from_slice(&o.stdout).unwrap(),
        Ok(o) => panic!(
            "read_back.py failed with `{python}` (pyarrow and duckdb are needed: scripts/test.sh installs them): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("cannot run `{python}`: {e}"),
    }
}

#[test]
fn export_partitions_by_day_and_unit_and_reads_back() {
    let dir = tempdir("export");
    let db = dir.join("db");
    let recs = fill(&db);
    let out = dir.join("out");
    let run = export(
        &db,
        &out,
        &["--format", "parquet", "--row-group-rows", "16"],
    );
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{log}");
    assert!(
        log.contains("exported 121 records and 0 events into 6 file(s)"),
        "{log}"
    );

    // Expected partition counts, computed from the input independently of the exporter.
    let mut want: BTreeMap<(String, String), usize> = BTreeMap::new();
    let mut by_key: BTreeMap<(i64, String), &NewRecord> = BTreeMap::new();
    for r in &recs {
        let v: Value = serde_json::from_str(&r.line).unwrap();
        let unit = v["source"]
            .as_str()
            .unwrap_or("__HIVE_DEFAULT_PARTITION__")
            .to_string();
        let day = r
            .key
            .ts
            .with_timezone(&chrono::Utc)
            .format("%Y-%m-%d")
            .to_string();
        *want.entry((day, unit)).or_default() += 1;
        by_key.insert((r.key.ts_us, r.key.object.clone()), r);
    }
    assert_eq!(want.len(), 6);
    let mut seen = 0;
    for ((day, unit), n) in &want {
        let folder = out
            .join("records")
            .join(format!("day={day}"))
            .join(format!("unit={unit}"));
        let files = parts(&folder);
        assert_eq!(files.len(), 1, "{}", folder.display());
        let f = &files[0];
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        let rows = read_rust(f);
        assert_eq!(rows.len(), *n, "{}", f.display());
        // the name carries the part's first time and the run
        assert_eq!(name, format!("part-{}-000001.parquet", rows[0].ts_us));
        let mut last = i64::MIN;
        for row in rows {
            assert!(row.ts_us >= last, "time order within a file");
            last = row.ts_us;
            let src = by_key[&(row.ts_us, row.object.clone())];
            assert_eq!(row.record, src.line);
            let v: Value = serde_json::from_str(&src.line).unwrap();
            assert_eq!(row.speed, v["speed_mps"].as_f64());
            assert_eq!(row.source.as_deref(), v["source"].as_str());
            let u = v["u"]
                .as_array()
                .map(|a| a.iter().map(|x| x.as_f64().unwrap()).collect::<Vec<_>>());
            assert_eq!(row.u, u, "u of {}", row.object);
            assert_eq!(row.bbox_u1, v["bbox"][0].as_f64());
            seen += 1;
        }
    }
    assert_eq!(seen, 121);
    // The offset record belongs to the first UTC day.
    let a15 = parts(&out.join("records/day=2026-01-15/unit=rsu-a"));
    assert!(read_rust(&a15[0]).iter().any(|r| r.object == "off"));

    // Independent check: DuckDB (Hive partitions) and pyarrow read the same numbers.
    let j = read_back(&out);
    let counts: BTreeMap<(String, String), usize> = j["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let unit = c[1].as_str().unwrap_or("__HIVE_DEFAULT_PARTITION__");
            (
                (c[0].as_str().unwrap().to_string(), unit.to_string()),
                c[2].as_u64().unwrap() as usize,
            )
        })
        .collect();
    assert_eq!(counts, want, "duckdb partition counts");
    let rows = j["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 121);
    for r in rows {
        let key = (
            r["ts_us"].as_i64().unwrap(),
            r["object"].as_str().unwrap().to_string(),
        );
        let src = by_key[&key];
        assert_eq!(r["record"].as_str().unwrap(), src.line);
        assert_eq!(r["lat"].as_f64().unwrap(), src.key.lat);
        assert_eq!(r["class"].as_str().unwrap(), src.key.class);
        let v: Value = serde_json::from_str(&src.line).unwrap();
        assert_eq!(r["u"], v.get("u").cloned().unwrap_or(Value::Null));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// (ts µs, object) of every record row in the tree, as DuckDB/pyarrow read it.
fn keys_in_tree(out: &Path) -> Vec<(i64, String)> {
    let j = read_back(out);
    let mut v: Vec<(i64, String)> = j["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["ts_us"].as_i64().unwrap(),
                r["object"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    v.sort();
    v
}

fn later_lines(n: u32) -> Vec<String> {
    // newer than the workload; one of them on the workload's last second, another unit
    (0..n)
        .map(|i| {
            format!(
                r#"{{"ts":"2026-01-16T{:02}:{:02}:00.000Z","object":"w{i}","class":"car","lat":48.1,"lon":11.5,"source":"{}"}}"#,
                1 + i / 60,
                i % 60,
                if i % 2 == 0 { "rsu-a" } else { "rsu-c" }
            )
        })
        .collect()
}

#[test]
fn exports_append_to_the_tree_from_the_stored_position() {
    let dir = tempdir("export-append");
    let db = dir.join("db");
    let mut recs = fill(&db);
    let out = dir.join("out");
    let first = export(&db, &out, &[]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    // nothing new: nothing written
    let idle = export(&db, &out, &[]);
    let log = String::from_utf8_lossy(&idle.stderr);
    assert!(idle.status.success(), "{log}");
    assert!(
        log.contains("exported 0 records and 0 events into 0 file(s)"),
        "{log}"
    );
    // more records, also into partitions the first export wrote
    recs.extend(fill_lines(&db, &later_lines(90)));
    let second = export(&db, &out, &[]);
    let log = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{log}");
    assert!(log.contains("exported 90 records"), "{log}");
    assert_eq!(
        parts(&out.join("records/day=2026-01-16/unit=rsu-a")).len(),
        2
    );
    let mut want: Vec<(i64, String)> = recs
        .iter()
        .map(|r| (r.key.ts_us, r.key.object.clone()))
        .collect();
    want.sort();
    assert_eq!(keys_in_tree(&out), want, "every record exactly once");
    // a window re-exports what it names, and leaves the position alone
    let w = export(
        &db,
        &out,
        &[
            "--from",
            "2026-01-16T01:00:00Z",
            "--to",
            "2026-01-16T01:10:00Z",
        ],
    );
    assert!(w.status.success());
    assert!(String::from_utf8_lossy(&w.stderr).contains("exported 10 records"));
    fill_lines(&db, &later_lines(120)[90..]);
    let third = export(&db, &out, &[]);
    let log = String::from_utf8_lossy(&third.stderr);
    assert!(log.contains("exported 30 records"), "{log}");
    // a tree removed to start over gets everything again
    std::fs::remove_dir_all(&out).unwrap();
    let again = export(&db, &out, &[]);
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(log.contains("exported 241 records"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_cut_short_is_removed_and_done_again() {
    let dir = tempdir("export-crash");
    let db = dir.join("db");
    let recs = fill(&db);
    let out = dir.join("out");
    std::fs::create_dir_all(out.join("records/day=2026-01-15/unit=rsu-a")).unwrap();
    let tree = out.canonicalize().unwrap();
    // what a run killed after its first part leaves: the store says run 1 is pending, one
    // part of it is in place and one half-written
    let leftover = tree.join("records/day=2026-01-15/unit=rsu-a/part-1-000001.parquet");
    std::fs::write(&leftover, b"PAR1 half").unwrap();
    let tmp = tree.join("records/day=2026-01-15/unit=rsu-a/.part-2-000001.parquet.tmp");
    std::fs::write(&tmp, b"PAR1").unwrap();
    {
        let store = Store::open(&db, &StoreConfig::default()).unwrap();
        let pos = r#"{"records_us":null,"events_us":null,"run":1,"pending":true}"#;
        store
            .set_cursor(&format!("export:{}", tree.display()), pos.as_bytes())
            .unwrap();
    }
    let run = export(&db, &out, &[]);
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{log}");
    assert!(
        log.contains("removed `") && log.contains("part-1-000001.parquet"),
        "{log}"
    );
    assert!(!leftover.exists() && !tmp.exists());
    let mut want: Vec<(i64, String)> = recs
        .iter()
        .map(|r| (r.key.ts_us, r.key.object.clone()))
        .collect();
    want.sort();
    assert_eq!(keys_in_tree(&out), want);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_check_names_foreign_truncated_and_misnamed_parts() {
    let dir = tempdir("export-check");
    let db = dir.join("db");
    fill(&db);
    let out = dir.join("out");
    assert!(export(&db, &out, &[]).status.success());
    let good = parts(&out.join("records/day=2026-01-16/unit=rsu-b"))[0].clone();
    let good_rows = read_rust(&good).len() as u64;
    // a part of the other table's schema under records/
    let foreign_src = dir.join("foreign");
    {
        let store = Store::open(dir.join("db2"), &StoreConfig::default()).unwrap();
        store
            .put_events(&[(
                "r-1".to_string(),
                1_768_521_600_000_000,
                br#"{"id":"r-1","rule":"r","status":"start"}"#.to_vec(),
            )])
            .unwrap();
    }
    assert!(export(&dir.join("db2"), &foreign_src, &[]).status.success());
    let ev = parts(&foreign_src.join("events/day=2026-01-16/unit=__HIVE_DEFAULT_PARTITION__"))[0]
        .clone();
    let foreign = out.join("records/day=2026-01-16/unit=rsu-a/part-5-000009.parquet");
    std::fs::copy(&ev, &foreign).unwrap();
    // a truncated part
    let truncated = out.join("records/day=2026-01-16/unit=rsu-b/part-6-000009.parquet");
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    // a unit folder that is not an escape
    let bad_unit = out.join("records/day=2026-01-16/unit=rsu a%zz");
    std::fs::create_dir_all(&bad_unit).unwrap();
    std::fs::copy(&good, bad_unit.join(good.file_name().unwrap())).unwrap();

    let check = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--check"])
        .arg(&out)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&check.stderr);
    assert_eq!(check.status.code(), Some(1), "{log}");
    assert!(
        log.contains("part-5-000009.parquet`: not a part of the `records` table"),
        "{log}"
    );
    assert!(
        log.contains("part-6-000009.parquet`: not a readable Parquet file"),
        "{log}"
    );
    assert!(
        log.contains("unit=rsu a%zz`: expected a folder `unit=<source>`"),
        "{log}"
    );
    // the rest still reads: the six good parts, all 121 records
    assert!(
        log.contains("6 part(s): 121 records, 0 events; 3 problem(s)"),
        "{log}"
    );
    assert!(good_rows > 0);
    // appending names the misnamed folder and goes on
    fill_lines(&db, &later_lines(4));
    let more = export(&db, &out, &[]);
    let log = String::from_utf8_lossy(&more.stderr);
    assert!(more.status.success(), "{log}");
    assert!(log.contains("unit=rsu a%zz`: expected a folder"), "{log}");
    assert!(log.contains("exported 4 records"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_window_exports_only_its_range_and_bad_times_are_refused() {
    let dir = tempdir("export-range");
    let db = dir.join("db");
    let recs = fill(&db);
    let out = dir.join("out");
    let run = export(
        &db,
        &out,
        &[
            "--from",
            "2026-01-16T00:00:00Z",
            "--to",
            "2026-01-16T00:30:00Z",
        ],
    );
    assert!(run.status.success());
    let from = chrono::DateTime::parse_from_rfc3339("2026-01-16T00:00:00Z")
        .unwrap()
        .timestamp_micros();
    let to = from + 1_800_000_000;
    let want = recs
        .iter()
        .filter(|r| r.key.ts_us >= from && r.key.ts_us < to)
        .count();
    assert!(want > 0);
    let mut got = 0;
    for unit in ["rsu-a", "rsu-b", "__HIVE_DEFAULT_PARTITION__"] {
        for f in parts(&out.join(format!("records/day=2026-01-16/unit={unit}"))) {
            got += read_rust(&f).len();
        }
    }
    assert_eq!(got, want);
    assert!(!out.join("records/day=2026-01-15").exists());
    let bad = export(&db, &dir.join("o2"), &["--from", "yesterday"]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("`--from`"));
    let _ = std::fs::remove_dir_all(&dir);
}
