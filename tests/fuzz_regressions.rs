//! Replays the kept fuzz corpora (`tests/fixtures/fuzz/<target>/`: libFuzzer's minimized
//! corpus plus every crash found, named `crash-<what>`) through the fuzz targets' own bodies
//! (`fuzz/checks.rs`) on stable Rust, without libFuzzer: no input may panic or break one of
//! the targets' invariants.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

#[path = "../fuzz/checks.rs"]
mod checks;

use std::path::Path;

fn corpus(target: &str) -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz")
        .join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("no corpus for `{target}` in {}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

#[test]
fn every_kept_fuzz_input_passes_its_target() {
    let mut failures = Vec::new();
    let mut total = 0;
    for (target, body) in checks::TARGETS {
        let files = corpus(target);
        assert!(!files.is_empty(), "empty corpus for `{target}`");
        for f in files {
            let data = std::fs::read(&f).unwrap();
            total += 1;
            if let Err(e) = std::panic::catch_unwind(|| body(&data)) {
                let msg = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                failures.push(format!("{target}: {}: {msg}", f.display()));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {total} inputs failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    eprintln!("{total} kept fuzz inputs replayed");
}

/// The record target's invariants hold on ordinary input (a valid line with an offset, a
/// non-JSON line, an empty id): no false alarm, so a corpus failure means a real disagreement.
#[test]
fn the_record_target_accepts_ordinary_lines() {
    let good =
        br#"{"ts":"2026-01-15T08:00:00.100+02:00","object":"a","class":"car","lat":48.1,"lon":11.5}
not json
{"ts":"2026-01-15T08:00:00Z","object":"","class":"car","lat":48.1,"lon":11.5}
"#;
    checks::record_line(good);
}

/// The HTTP target's API runs over a store that answers: ordinary queries succeed (the stored
/// event explains), so the corpus's 4xx answers are the parameters' doing, not an empty unit.
#[test]
fn the_http_target_answers_ordinary_queries() {
    let status = |t: &str| checks::http_api_status(t.as_bytes());
    assert_eq!(
        status("/api/v1/records?object=car-1&from=2026-01-15T08:00:00Z&limit=10"),
        Some(200)
    );
    assert_eq!(status("/api/v1/events/fast-00000000000000aa"), Some(200));
    assert_eq!(
        status("/api/v1/events/fast-00000000000000aa/explain"),
        Some(200)
    );
    assert_eq!(status("/api/v1/events?rule=fast"), Some(200));
    assert_eq!(status("/api/v1/records?near=91,200,-1"), Some(400));
    // a count beyond the cap is capped (the answer says there is more), not refused
    assert_eq!(
        status("/api/v1/records?limit=99999999999999999999"),
        Some(200)
    );
    assert_eq!(status("/api/v1/records?limit=-1"), Some(400));
    assert_eq!(status("/api/v1/events/nope"), Some(404));
    assert_eq!(status("/metrics"), None);
}
