//! The store from the outside: `roadctx ingest` and `roadctx query` as a user runs them,
//! including bad input, strict mode, gzip, and a SIGKILL in the middle of an ingest.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

fn scratch(name: &str) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("cli-{name}"));
    d
}

/// A small workload in the schema of `gen_workload.py`: `frames` frames of `objects`
/// objects at 10 Hz, with an unknown vendor field that must survive the round trip.
fn workload(frames: usize, objects: usize) -> String {
    let mut out = String::new();
    for f in 0..frames {
        let ms = 100 * f;
        let ts = format!(
            "2026-01-15T08:{:02}:{:02}.{:03}Z",
            ms / 60_000,
            (ms / 1000) % 60,
            ms % 1000
        );
        for o in 0..objects {
            let lat = 40.7484 + 0.00001 * (f * (o + 1)) as f64;
            let lon = -73.9846 + 0.00002 * o as f64;
            let class = ["car", "truck", "bus"][o % 3];
            out.push_str(&format!(
                r#"{{"ts":"{ts}","frame":{f},"object":"obj-{o:05}","class":"{class}","score":0.9,"lat":{lat:.8},"lon":{lon:.8},"speed_mps":{:.3},"lane":"L{}","lateral_offset_m":-0.31,"u":[0.71,0.66,0.93,0.58],"vendor":{{"fw":"1.2","tags":["a"]}}}}"#,
                1.5 * o as f64,
                o % 3
            ));
            out.push('\n');
        }
    }
    out
}

fn run(cmd: &mut Command) -> (i32, String, String) {
    let o = cmd.output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

#[test]
fn ingest_then_query_json_is_an_exact_round_trip() {
    let d = scratch("roundtrip");
    let input = workload(60, 20);
    let file = d.join("in.jsonl");
    std::fs::write(&file, &input).unwrap();
    let db = d.join("db");
    let (code, _, err) = run(roadctx().args(["ingest", "--db"]).arg(&db).arg(&file));
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("1200 accepted"), "{err}");
    let (code, out, err) = run(roadctx()
        .args(["query", "--format", "json", "--db"])
        .arg(&db));
    assert_eq!(code, 0, "{err}");
    assert_eq!(out, input);
    // ingesting the same file again changes nothing
    let (_, _, err) = run(roadctx().args(["ingest", "--db"]).arg(&db).arg(&file));
    assert!(err.contains("(1200 already stored)"), "{err}");
    let (_, out, _) = run(roadctx().args(["query", "--count", "--db"]).arg(&db));
    assert_eq!(out.trim(), "1200");
}

#[test]
fn filters_answer_history_questions() {
    let d = scratch("filters");
    let file = d.join("in.jsonl");
    std::fs::write(&file, workload(100, 10)).unwrap();
    let db = d.join("db");
    assert_eq!(
        run(roadctx().args(["ingest", "--db"]).arg(&db).arg(&file)).0,
        0
    );
    // one object over one second (from inclusive, to exclusive)
    let (code, out, err) = run(roadctx()
        .args([
            "query",
            "--object",
            "obj-00003",
            "--from",
            "2026-01-15T08:00:01Z",
            "--to",
            "2026-01-15T08:00:02Z",
        ])
        .args(["--format", "json", "--db"])
        .arg(&db));
    assert_eq!(code, 0, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 10);
    assert!(lines.iter().all(|l| l.contains("\"obj-00003\"")));
    assert!(lines[0].contains("08:00:01.000Z") && lines[9].contains("08:00:01.900Z"));
    // a time given with an offset means the same instant
    let (_, out2, _) = run(roadctx()
        .args([
            "query",
            "--object",
            "obj-00003",
            "--from",
            "2026-01-15T09:00:01+01:00",
            "--to",
            "2026-01-15T08:00:02Z",
        ])
        .args(["--format", "json", "--db"])
        .arg(&db));
    assert_eq!(out, out2);
    // class
    let (_, out, _) = run(roadctx()
        .args(["query", "--class", "truck", "--count", "--db"])
        .arg(&db));
    assert_eq!(out.trim(), "300"); // objects 1, 4, 7 × 100 frames
                                   // near: object 0 sits on the meridian of the point and drifts north 1.1 mm per frame
    let (_, out, _) = run(roadctx()
        .args([
            "query",
            "--near",
            "40.7484,-73.9846,0.5",
            "--format",
            "csv",
            "--db",
        ])
        .arg(&db));
    let rows: Vec<&str> = out.lines().skip(1).collect();
    assert!(
        !rows.is_empty() && rows.iter().all(|r| r.contains(",obj-00000,")),
        "{out}"
    );
    // limit and table output
    let (_, out, _) = run(roadctx().args(["query", "--limit", "3", "--db"]).arg(&db));
    assert_eq!(out.lines().count(), 4, "{out}"); // header + 3
}

#[test]
fn bad_lines_are_reported_with_file_and_line_and_the_rest_is_kept() {
    let d = scratch("badlines");
    let good = workload(1, 3);
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    lines.insert(
        1,
        r#"{"ts":"2026-01-15T08:00:00Z","object":"x","class":"car","lat":95,"lon":1}"#.into(),
    );
    lines.insert(
        3,
        r#"{"ts":"not a time","object":"x","class":"car","lat":1,"lon":1}"#.into(),
    );
    lines.push(r#"{"object":"x","class":"car","lat":1,"lon":1}"#.into());
    lines.push("{not json".into());
    let file = d.join("mixed.jsonl");
    std::fs::write(&file, lines.join("\n") + "\n").unwrap();
    let db = d.join("db");
    let (code, _, err) = run(roadctx().args(["ingest", "--db"]).arg(&db).arg(&file));
    assert_eq!(code, 1, "{err}");
    let f = file.display().to_string();
    assert!(
        err.contains(&format!(
            "{f}:2: field `lat` is 95, expected a latitude in -90..90 degrees"
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!("{f}:4: field `ts` is `not a time`")),
        "{err}"
    );
    assert!(
        err.contains(&format!("{f}:6: missing required field `ts`")),
        "{err}"
    );
    assert!(err.contains(&format!("{f}:7: ")), "{err}");
    assert!(
        err.contains("3 accepted") && err.contains("4 rejected"),
        "{err}"
    );
    let (_, out, _) = run(roadctx()
        .args(["query", "--format", "json", "--db"])
        .arg(&db));
    assert_eq!(out, good);

    // --strict: the same file writes nothing
    let db2 = d.join("db2");
    let (code, _, err) = run(roadctx()
        .args(["ingest", "--strict", "--db"])
        .arg(&db2)
        .arg(&file));
    assert_eq!(code, 1);
    assert!(err.contains("refused (--strict)"), "{err}");
    let (_, out, _) = run(roadctx().args(["query", "--count", "--db"]).arg(&db2));
    assert_eq!(out.trim(), "0");
}

#[test]
fn gzip_and_stdin_sources() {
    let d = scratch("gz");
    let input = workload(10, 5);
    let gz = d.join("in.jsonl.gz");
    let mut enc = flate2::write::GzEncoder::new(
        std::fs::File::create(&gz).unwrap(),
        flate2::Compression::fast(),
    );
    enc.write_all(input.as_bytes()).unwrap();
    enc.finish().unwrap();
    let db = d.join("db");
    assert_eq!(
        run(roadctx().args(["ingest", "--db"]).arg(&db).arg(&gz)).0,
        0
    );
    let mut child = roadctx()
        .args(["ingest", "--db"])
        .arg(d.join("db2"))
        .arg("-")
        .stdin(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    assert!(child.wait().unwrap().success());
    for db in [db, d.join("db2")] {
        let (_, out, _) = run(roadctx()
            .args(["query", "--format", "json", "--db"])
            .arg(&db));
        assert_eq!(out, input);
    }
}

#[test]
fn bad_store_paths_and_arguments_are_clear_errors() {
    let d = scratch("badpaths");
    std::fs::write(d.join("file.txt"), "x").unwrap();
    let (code, _, err) = run(roadctx().args(["query", "--db"]).arg(d.join("file.txt")));
    assert_eq!(code, 1);
    assert!(err.contains("is not a roadctx store"), "{err}");
    let (code, _, err) = run(roadctx().args(["query", "--db"]).arg(d.join("missing")));
    assert_eq!(code, 1);
    assert!(err.contains("no store at"), "{err}");
    std::fs::create_dir_all(d.join("db")).unwrap();
    let (code, _, err) = run(roadctx()
        .args(["query", "--near", "40,abc", "--db"])
        .arg(d.join("db")));
    assert_eq!(code, 1);
    assert!(err.contains("expected LAT,LON,RADIUS_M"), "{err}");
    let (code, _, err) = run(roadctx()
        .args(["query", "--from", "8 o'clock", "--db"])
        .arg(d.join("db")));
    assert_eq!(code, 1);
    assert!(
        err.contains("`--from`") && err.contains("RFC 3339"),
        "{err}"
    );
    assert!(!err.contains("panicked"));
}

/// Kills an ingesting child with SIGKILL after a random number of acknowledgements and
/// checks that every acknowledged record is there, nothing is doubled, and the store opens.
#[test]
fn acknowledged_records_survive_sigkill() {
    let d = scratch("crash");
    let input = workload(400, 50); // 20,000 records
    let file = d.join("big.jsonl");
    std::fs::write(&file, &input).unwrap();
    let all: Vec<&str> = input.lines().collect();
    let kills = std::env::var("ROADCTX_CRASH_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5u64);
    for k in 0..kills {
        let db = d.join(format!("db{k}"));
        // a different kill point every round: after 1..=12 acks
        let stop_after = 1 + (k * 7919 + 3) % 12;
        let mut child = roadctx()
            .args(["ingest", "--acks", "--batch", "500", "--db"])
            .arg(&db)
            .arg(&file)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut acked = 0u64;
        let mut seen = 0;
        for line in BufReader::new(child.stdout.take().unwrap()).lines() {
            let line = line.unwrap();
            if let Some(n) = line.strip_prefix("accepted ") {
                acked = n.parse().unwrap();
                seen += 1;
                if seen >= stop_after {
                    child.kill().unwrap(); // SIGKILL on unix
                    break;
                }
            }
        }
        let _ = child.wait();
        eprintln!("kill {k}: after {seen} ack(s), {acked} records acknowledged");
        check_store(&db, &all, acked);
    }
}

fn check_store(db: &Path, all: &[&str], acked: u64) {
    let (code, out, err) = run(roadctx()
        .args(["query", "--format", "json", "--db"])
        .arg(db));
    assert_eq!(code, 0, "store did not open after kill: {err}");
    let got: Vec<&str> = out.lines().collect();
    assert!(
        got.len() as u64 >= acked,
        "{} records present, {acked} acknowledged",
        got.len()
    );
    // no duplicates, and exactly a prefix of the input (ingest is in order, batches atomic)
    let mut sorted = got.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(sorted.len(), got.len(), "duplicates after crash");
    if got != all[..got.len()] {
        // say which it is: the records of a prefix in another order, or other records
        let mut prefix = all[..got.len()].to_vec();
        prefix.sort_unstable();
        let first = got.iter().zip(all).position(|(g, a)| g != a);
        panic!(
            "store holds something other than a prefix of the input: {} records, {acked} acknowledged; {}; first difference at record {first:?}",
            got.len(),
            if prefix == sorted {
                "the same records as the prefix, in another order"
            } else {
                "records that are not the prefix"
            }
        );
    }
}
