//! The daemon's Parquet export, from the outside: `roadctx serve` with `[export] every_s = 1`
//! writes parts while it takes records over TCP, and across a stop and a restart the tree
//! (read back by DuckDB and pyarrow, `tests/fixtures/export/read_back.py`) holds every
//! stored record and every stored event transition exactly once.
#![cfg(all(feature = "serve", feature = "parquet"))]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};

use roadctx::store::{Store, StoreConfig};
use serde_json::Value;
use serve_support::*;

const RULES: &str = r#"site "site.geojson"
rule slow {
  severity warning
  denm cause stationaryVehicle sub_cause 0
  match o: object
  when o.speed_mps < 1 m/s
  emit slow { object: o.object, speed: o.speed_mps }
}
"#;

/// Frames `from..to` at 10 Hz of 6 objects of unit `rsu-1`; `o00` stops for frames 40..90
/// and 200..240, `o01` from frame 150 on.
fn frames(from: u32, to: u32) -> String {
    let mut out = String::new();
    for f in from..to {
        let ts = format!("2026-01-15T08:00:{:02}.{}Z", f / 10, f % 10);
        for o in 0..6u32 {
            let slow = (o == 0 && ((40..90).contains(&f) || (200..240).contains(&f)))
                || (o == 1 && f >= 150);
            let speed = if slow { 0.5 } else { 10.0 };
            let lat = 48.1371 + f64::from(o) * 0.00004 + f64::from(f) * 0.000001;
            out.push_str(&format!(
                r#"{{"ts":"{ts}","object":"o{o:02}","class":"car","lat":{lat:.7},"lon":11.5755,"speed_mps":{speed},"source":"rsu-1","frame":{f}}}"#
            ));
            out.push('\n');
        }
    }
    out
}

fn start(dir: &Path, cfg: &Path) -> Daemon {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("serve.log"))
        .unwrap();
    Daemon(
        Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(["serve", "--config"])
            .arg(cfg)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap(),
    )
}

fn read_back(tree: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/export/read_back.py");
    let python = std::env::var("ROADCTX_PYTHON").unwrap_or_else(|_| "python3".to_string());
    match Command::new(&python).arg(&script).arg(tree).output() {
        Ok(o) if o.status.success() => serde_json::from_slice(&o.stdout).unwrap(),
        Ok(o) => panic!(
            "read_back.py failed with `{python}` (pyarrow and duckdb are needed: scripts/test.sh installs them): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("cannot run `{python}`: {e}"),
    }
}

fn part_count(tree: &Path, table: &str) -> usize {
    let mut n = 0;
    for day in std::fs::read_dir(tree.join(table)).into_iter().flatten() {
        for unit in std::fs::read_dir(day.unwrap().path()).into_iter().flatten() {
            for f in std::fs::read_dir(unit.unwrap().path())
                .into_iter()
                .flatten()
            {
                let name = f.unwrap().file_name().to_string_lossy().into_owned();
                n += usize::from(name.ends_with(".parquet") && !name.starts_with('.'));
            }
        }
    }
    n
}

#[test]
fn the_daemon_exports_every_record_and_event_once_across_a_restart() {
    let dir = tempdir("serve-export");
    let rules_dir = dir.join("rules");
    std::fs::create_dir_all(&rules_dir).unwrap();
    std::fs::write(rules_dir.join("site.geojson"), SITE).unwrap();
    std::fs::write(rules_dir.join("slow.rules"), RULES).unwrap();
    let (tcp, http) = (free_port(), free_port());
    let (db, tree) = (dir.join("db"), dir.join("tree"));
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[rules]\ndir = \"{}\"\n[export]\ndir = \"{}\"\nevery_s = 1\n",
        db.display(),
        rules_dir.display(),
        tree.display()
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let up = || {
        wait_until(30, || {
            get(http, "/health").is_some_and(|(s, b)| s == 200 && b.contains("\"rules_loaded\":1"))
        })
    };

    let mut d = start(&dir, &cfg_path);
    assert!(
        up(),
        "{}",
        std::fs::read_to_string(dir.join("serve.log")).unwrap()
    );
    // two sends, so the rules have evaluated the first spell (frames 40..90) before the
    // daemon's watermark passes it (it trails by one batch)
    send_with_acks(tcp, &frames(0, 120));
    send_with_acks(tcp, &frames(120, 140));
    // parts of both tables appear while the daemon runs
    assert!(
        wait_until(30, || part_count(&tree, "records") > 0
            && part_count(&tree, "events") > 0),
        "no parts while running: {}",
        std::fs::read_to_string(dir.join("serve.log")).unwrap()
    );
    stop(&mut d.0);

    let mut d = start(&dir, &cfg_path);
    assert!(
        up(),
        "{}",
        std::fs::read_to_string(dir.join("serve.log")).unwrap()
    );
    send_with_acks(tcp, &frames(140, 280));
    assert!(wait_until(30, || part_count(&tree, "records") > 1));
    stop(&mut d.0);
    let log = std::fs::read_to_string(dir.join("serve.log")).unwrap();
    assert!(!log.contains("export into"), "{log}");

    let j = read_back(&tree);
    // records: the tree holds exactly the stored lines, each once
    let stored = store_lines(&db);
    assert_eq!(stored.values().sum::<usize>(), 280 * 6);
    let mut in_tree: BTreeMap<(i64, String), usize> = BTreeMap::new();
    for r in j["rows"].as_array().unwrap() {
        let k = (
            r["ts_us"].as_i64().unwrap(),
            r["object"].as_str().unwrap().to_string(),
        );
        *in_tree.entry(k).or_default() += 1;
    }
    let want: BTreeMap<(i64, String), usize> = stored
        .keys()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            let ts = chrono::DateTime::parse_from_rfc3339(v["ts"].as_str().unwrap()).unwrap();
            (
                (
                    ts.timestamp_micros(),
                    v["object"].as_str().unwrap().to_string(),
                ),
                1,
            )
        })
        .collect();
    assert_eq!(in_tree, want, "every stored record exactly once");

    // events: every transition once, and each stored event's row is in the tree as stored
    let rows = j["events"].as_array().unwrap();
    assert_eq!(j["event_count"].as_u64().unwrap() as usize, rows.len());
    let mut by_key: BTreeMap<(String, i64), &Value> = BTreeMap::new();
    for r in rows {
        let k = (
            r["id"].as_str().unwrap().to_string(),
            r["ts_us"].as_i64().unwrap(),
        );
        assert!(
            by_key.insert(k.clone(), r).is_none(),
            "transition {k:?} twice"
        );
        assert_eq!(r["rule"], "slow");
        assert_eq!(r["source"], "rsu-1");
        assert_eq!(r["denm_cause"], 94, "stationaryVehicle");
        assert!(r["fields"]["object"].is_string(), "{r}");
    }
    let store = Store::open(&db, &StoreConfig::default()).unwrap();
    let events = store.events_between(i64::MIN, i64::MAX).unwrap();
    for (id, ts, body) in &events {
        let row = by_key
            .get(&(id.clone(), *ts))
            .unwrap_or_else(|| panic!("stored event {id} at {ts} is not in the tree"));
        assert_eq!(row["message"].as_str().unwrap().as_bytes(), body.as_slice());
        let msg: Value = serde_json::from_slice(body).unwrap();
        assert_eq!(row["status"], msg["status"]);
    }
    // no event in the tree that the store does not hold (an event's earlier transitions may
    // be there too, exported before its later one replaced them in the store)
    let ids: std::collections::BTreeSet<&str> =
        rows.iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids.len(), events.len());
    assert_eq!(events.len(), 3, "one event per slow spell: {events:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
