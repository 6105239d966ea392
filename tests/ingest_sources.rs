//! `roadctx ingest` over many and damaged sources: a file that cannot be read is reported and
//! the next one still read; a run of bad lines is counted with only the first ones printed; a
//! damaged gzip file names the byte it stopped at and what was kept; `--batch` out of range is
//! refused before anything runs.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-ingest-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn line(i: usize) -> String {
    format!(
        r#"{{"ts":"2026-01-15T08:00:{:02}.{:03}Z","object":"obj-{i}","class":"car","lat":40.75,"lon":-73.98}}"#,
        i / 1000 % 60,
        i % 1000
    )
}

fn lines(range: std::ops::Range<usize>) -> String {
    range.map(|i| line(i) + "\n").collect()
}

fn roadctx(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn count(db: &Path) -> u64 {
    let (code, out, err) = roadctx(&["query", "--count", "--db", &db.display().to_string()]);
    assert_eq!(code, Some(0), "{err}");
    out.trim().parse().unwrap()
}

fn gzip(text: &str) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(text.as_bytes()).unwrap();
    e.finish().unwrap()
}

#[test]
fn a_missing_file_is_reported_and_the_next_one_still_read() {
    let d = scratch("missing");
    let (a, b) = (d.join("a.jsonl"), d.join("b.jsonl"));
    std::fs::write(&a, lines(0..3)).unwrap();
    std::fs::write(&b, lines(3..8)).unwrap();
    let missing = d.join("missing.jsonl").display().to_string();
    let db = d.join("db");
    let (code, _, err) = roadctx(&[
        "ingest",
        "--db",
        &db.display().to_string(),
        &a.display().to_string(),
        &missing,
        &b.display().to_string(),
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains(&format!("cannot read `{missing}`")), "{err}");
    assert!(err.contains("1 file(s) not read to the end"), "{err}");
    assert_eq!(count(&db), 8, "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn many_bad_lines_are_counted_and_only_the_first_printed() {
    let d = scratch("bad");
    let f = d.join("bad.jsonl");
    let mut text = lines(0..2);
    text.push_str(&"{\"not\":\"a record\"}\n".repeat(5000));
    text.push_str(&lines(2..4));
    std::fs::write(&f, text).unwrap();
    let db = d.join("db");
    let (code, _, err) = roadctx(&[
        "ingest",
        "--db",
        &db.display().to_string(),
        &f.display().to_string(),
    ]);
    assert_eq!(code, Some(1));
    let printed = err.lines().filter(|l| l.contains("bad.jsonl:")).count();
    assert_eq!(printed, 100, "{}", &err[..err.len().min(2000)]);
    assert!(
        err.contains("4900 more rejected line(s) not shown"),
        "{err}"
    );
    assert!(
        err.contains("4 accepted (0 already stored), 5000 rejected"),
        "{err}"
    );
    assert_eq!(count(&db), 4);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn damaged_gzip_files_name_the_byte_and_what_was_kept() {
    let d = scratch("gz");
    // a whole member, then junk that is no gzip header
    let mut junk = gzip(&lines(0..50));
    let member = junk.len();
    junk.extend_from_slice(b"this is not gzip at all");
    let f = d.join("junk.jsonl.gz");
    std::fs::write(&f, &junk).unwrap();
    let db = d.join("db");
    let (code, _, err) = roadctx(&[
        "ingest",
        "--db",
        &db.display().to_string(),
        &f.display().to_string(),
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("junk.jsonl.gz"), "{err}");
    assert!(err.contains("of the compressed file"), "{err}");
    assert!(err.contains("50 records of this file kept"), "{err}");
    assert_eq!(count(&db), 50);
    let offset: u64 = err
        .split("at byte ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no byte offset in {err}"));
    assert!(
        offset >= member as u64,
        "offset {offset} before the end of the member {member}: {err}"
    );

    // a truncated member: what was decoded before the cut is kept and counted
    let full = gzip(&lines(100..20_100));
    let cut = d.join("cut.jsonl.gz");
    std::fs::write(&cut, &full[..full.len() / 2]).unwrap();
    let db2 = d.join("db2");
    let (code, _, err) = roadctx(&[
        "ingest",
        "--db",
        &db2.display().to_string(),
        &cut.display().to_string(),
    ]);
    assert_eq!(code, Some(1), "{err}");
    let kept: u64 = err
        .split("; ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no count of kept records in {err}"));
    assert!(kept > 0 && kept < 20_000, "{err}");
    assert_eq!(count(&db2), kept, "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn strict_files_are_refused_whole_or_written_whole() {
    let d = scratch("strict");
    let (good, bad) = (d.join("good.jsonl"), d.join("bad.jsonl"));
    std::fs::write(&good, lines(0..3000)).unwrap();
    std::fs::write(&bad, lines(3000..6000) + "{oops\n").unwrap();
    let db = d.join("db");
    let db_s = db.display().to_string();
    let (code, _, err) = roadctx(&[
        "ingest",
        "--strict",
        "--batch",
        "500",
        "--db",
        &db_s,
        &bad.display().to_string(),
        &good.display().to_string(),
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("bad.jsonl:3001:"), "{err}");
    assert!(err.contains("refused (--strict): 1 bad line(s)"), "{err}");
    assert!(
        err.contains("3000 accepted (0 already stored), 3001 rejected"),
        "{err}"
    );
    assert_eq!(count(&db), 3000);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn batch_sizes_out_of_range_are_refused_by_the_parser() {
    let d = scratch("batch");
    let f = d.join("a.jsonl");
    std::fs::write(&f, lines(0..3)).unwrap();
    let db = d.join("db").display().to_string();
    for batch in ["18446744073709551615", "4000000000", "0"] {
        let (code, _, err) = roadctx(&[
            "ingest",
            "--batch",
            batch,
            "--db",
            &db,
            &f.display().to_string(),
        ]);
        assert_eq!(code, Some(2), "--batch {batch}: {err}");
        assert!(err.contains("--batch"), "--batch {batch}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let (code, _, err) = roadctx(&[
        "ingest",
        "--batch",
        "1000000",
        "--db",
        &db,
        &f.display().to_string(),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}
