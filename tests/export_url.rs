//! `roadctx export --url`: the Parquet tree written from a running unit's API holds the same
//! files (table, day, unit, part name) and, in each, the same rows as `roadctx export --db`
//! writes from the stopped unit's store; `roadctx export --check` reads it back clean.
#![cfg(all(feature = "serve", feature = "parquet"))]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use parquet::file::reader::{FileReader, SerializedFileReader};
use serve_support::{api_daemon, get, send_with_acks, stop, tempdir, wait_until};

const RULES: &str = r#"site "site.geojson"
rule slow {
  severity warning
  match o: object
  when o.speed_mps < 1 m/s
  emit slow { object: o.object, speed: o.speed_mps }
}
"#;

/// 40 s at 2 Hz across midnight of two units; `a1` of `rsu-1` stops for 5 s, `b2` of `rsu-2`
/// for 4 s, both start again before the end (their events end).
fn lines() -> String {
    let mut out = String::new();
    let t0 = chrono::DateTime::parse_from_rfc3339("2026-01-15T23:59:45Z").unwrap();
    for f in 0..80i64 {
        let ts = (t0 + chrono::Duration::milliseconds(500 * f))
            .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
        for (src, obj, slow) in [
            ("rsu-1", "a1", (20..30).contains(&f)),
            ("rsu-1", "a2", false),
            ("rsu-2", "b2", (50..58).contains(&f)),
        ] {
            let speed = if slow { 0.4 } else { 9.5 };
            let lat = 48.1372 + f as f64 * 0.000002;
            out.push_str(&format!(
                r#"{{"ts":"{ts}","object":"{obj}","class":"car","lat":{lat:.7},"lon":11.5755,"speed_mps":{speed},"source":"{src}","frame":{f}}}"#
            ));
            out.push('\n');
        }
    }
    out
}

/// Every part of the tree by its path under the tree, with its rows as the parquet crate
/// prints them.
fn tree_rows(tree: &Path) -> BTreeMap<String, Vec<String>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![tree.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let r = SerializedFileReader::new(std::fs::File::open(&p).unwrap()).unwrap();
            let rows = r
                .get_row_iter(None)
                .unwrap()
                .map(|row| row.unwrap().to_string())
                .collect();
            let rel = p.strip_prefix(tree).unwrap().display().to_string();
            out.insert(rel, rows);
        }
    }
    out
}

fn export(args: &[&str], out: &Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .arg("export")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "roadctx export {args:?}: {err}");
    err
}

#[test]
fn export_from_a_running_unit_equals_the_stopped_stores_export() {
    let dir = tempdir("export-url");
    let (mut daemon, tcp, http) = api_daemon(&dir, RULES);
    send_with_acks(tcp, &lines());
    // both events have ended once their objects move again
    let ended = || {
        get(http, "/api/v1/events?status=end")
            .is_some_and(|(s, b)| s == 200 && b.contains("\"a1\"") && b.contains("\"b2\""))
    };
    assert!(wait_until(30, ended), "the events did not end");

    let remote = dir.join("remote-tree");
    let said = export(&["--url", &format!("http://127.0.0.1:{http}")], &remote);
    assert!(said.contains("exported 240 records"), "{said}");
    stop(&mut daemon.0);
    let local = dir.join("local-tree");
    let said_local = export(&["--db", dir.join("db").to_str().unwrap()], &local);
    assert_eq!(said.replace("remote-tree", "local-tree"), said_local);

    let (got, want) = (tree_rows(&remote), tree_rows(&local));
    // two days, two units, both tables
    assert!(
        got.keys().any(|k| k.contains("day=2026-01-15/unit=rsu-1"))
            && got.keys().any(|k| k.contains("day=2026-01-16/unit=rsu-2"))
            && got.keys().any(|k| k.starts_with("events/")),
        "{:?}",
        got.keys().collect::<Vec<_>>()
    );
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>()
    );
    for (part, rows) in &want {
        assert!(!rows.is_empty(), "{part}");
        assert_eq!(&got[part], rows, "{part}");
    }
    let check = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["export", "--check"])
        .arg(&remote)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
