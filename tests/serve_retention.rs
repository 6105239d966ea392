//! Retention in the running daemon, from the outside: `roadctx serve` with
//! `retain_max_age_s` removes the history older than the policy while it takes records,
//! counts what it removed in `/metrics`, and leaves a store that opens with exactly the
//! records the policy keeps.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::Write;
use std::net::TcpStream;
use std::process::Command;

use serve_support::*;

#[test]
fn the_daemon_keeps_only_the_history_its_policy_allows() {
    let dir = tempdir("serve-retention");
    let (tcp, http) = (free_port(), free_port());
    let db = dir.join("db");
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_max = 20\nbatch_wait_ms = 20\nretain_max_age_s = 30\nretain_events_max_age_s = 3600\nretain_every_s = 1\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n",
        db.display()
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&cfg_path)
        .stderr(std::fs::File::create(dir.join("serve.log")).unwrap())
        .spawn()
        .unwrap();
    assert!(
        wait_until(20, || get(http, "/health").is_some_and(|(s, _)| s == 200)),
        "no /health"
    );
    // two minutes of event time, one record per second (08:00:00 … 08:01:59)
    let text: String = (0..120)
        .map(|s| rec(s, "v1", 10.0, "rsu-a") + "\n")
        .collect();
    TcpStream::connect(("127.0.0.1", tcp))
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
    assert!(
        wait_until(20, || metric(http, "roadctx_records_accepted_total")
            == Some(120.0)),
        "the records were not all stored"
    );
    // the newest record is 08:01:59, so everything before 08:01:29 (bucket-exact, 1 s
    // buckets) is older than 30 s: 89 records go, 31 stay
    assert!(
        wait_until(20, || metric(http, "roadctx_store_retained_records_total")
            == Some(89.0)),
        "retention removed {:?} records, expected 89",
        metric(http, "roadctx_store_retained_records_total")
    );
    stop(&mut child);
    let log = std::fs::read_to_string(dir.join("serve.log")).unwrap();
    assert!(
        !log.contains("no retention policy") && !log.contains("keeps every event"),
        "warned of a missing policy it has: {log}"
    );
    let kept = store_lines(&db);
    let expected: std::collections::BTreeMap<String, usize> = (89..120)
        .map(|s| (rec(s, "v1", 10.0, "rsu-a"), 1))
        .collect();
    assert_eq!(kept.len(), 31, "{kept:?}");
    // the store answers with its own rendering of each line; compare the timestamps
    let ts = |m: &std::collections::BTreeMap<String, usize>| -> Vec<String> {
        m.keys()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                v["ts"].as_str().unwrap().to_string()
            })
            .collect()
    };
    assert_eq!(ts(&kept), ts(&expected));
    let _ = std::fs::remove_dir_all(&dir);
}
