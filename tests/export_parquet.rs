//! `roadctx export --format parquet`: files partitioned by UTC day and unit, read back with
//! the parquet crate's own reader and (when installed) independently with DuckDB + pyarrow
//! (`tests/fixtures/export/read_back.py`); counts and values must match the input.
#![cfg(feature = "parquet")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;
use roadctx::store::{NewRecord, Store, StoreConfig};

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
    let recs: Vec<NewRecord> = workload()
        .iter()
        .map(|l| NewRecord::from_line(l).unwrap())
        .collect();
    let store = Store::open(db, &StoreConfig::default()).unwrap();
    store.put_batch(&recs).unwrap();
    recs
}

#[test]
fn export_partitions_by_day_and_unit_and_reads_back() {
    let dir = tempdir("export");
    let db = dir.join("db");
    let recs = fill(&db);
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--db"])
        .arg(&db)
        .args(["--format", "parquet", "--row-group-rows", "16"])
        .arg(&out)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{log}");
    assert!(log.contains("exported 121 records into 6 file(s)"), "{log}");

    // Expected partition counts, computed from the input independently of the exporter.
    let mut want: BTreeMap<(String, String), usize> = BTreeMap::new();
    let mut by_key: BTreeMap<(i64, String), &NewRecord> = BTreeMap::new();
    for r in &recs {
        let v: serde_json::Value = serde_json::from_str(&r.line).unwrap();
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
        let f = out
            .join(format!("day={day}"))
            .join(format!("unit={unit}"))
            .join("part-00000.parquet");
        let rows = read_rust(&f);
        assert_eq!(rows.len(), *n, "{}", f.display());
        let mut last = i64::MIN;
        for row in rows {
            assert!(row.ts_us >= last, "time order within a file");
            last = row.ts_us;
            let src = by_key[&(row.ts_us, row.object.clone())];
            assert_eq!(row.record, src.line);
            let v: serde_json::Value = serde_json::from_str(&src.line).unwrap();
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
    let a15 = read_rust(&out.join("day=2026-01-15/unit=rsu-a/part-00000.parquet"));
    assert!(a15.iter().any(|r| r.object == "off"));

    // Independent check: DuckDB (Hive partitions) and pyarrow read the same numbers.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/export/read_back.py");
    // scripts/test.sh installs pyarrow and DuckDB into .venv and names its python here.
    let python = std::env::var("ROADCTX_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let py = Command::new(&python).arg(&script).arg(&out).output();
    match py {
        Ok(o) if o.status.success() => {
            let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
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
                let v: serde_json::Value = serde_json::from_str(&src.line).unwrap();
                assert_eq!(
                    r["u"],
                    v.get("u").cloned().unwrap_or(serde_json::Value::Null)
                );
            }
        }
        Ok(o) => panic!(
            "read_back.py failed with `{python}` (pyarrow and duckdb are needed: scripts/test.sh installs them): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("cannot run `{python}`: {e}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn time_range_and_refusals() {
    let dir = tempdir("export-range");
    let db = dir.join("db");
    let recs = fill(&db);
    let out = dir.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--db"])
        .arg(&db)
        .args([
            "--from",
            "2026-01-16T00:00:00Z",
            "--to",
            "2026-01-16T00:30:00Z",
        ])
        .arg(&out)
        .output()
        .unwrap();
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
        let f = out.join(format!("day=2026-01-16/unit={unit}/part-00000.parquet"));
        if f.exists() {
            got += read_rust(&f).len();
        }
    }
    assert_eq!(got, want);
    assert!(!out.join("day=2026-01-15").exists());
    // A non-empty output folder is refused, nothing overwritten.
    let again = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--db"])
        .arg(&db)
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(1));
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("is not empty"), "{err}");
    let bad = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--db"])
        .arg(&db)
        .args(["--from", "yesterday"])
        .arg(dir.join("o2"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("`--from`"));
    let _ = std::fs::remove_dir_all(&dir);
}
