//! `roadctx serve` with the rule runtime: a rule file in the rules folder, records over TCP,
//! the rule's start and end arrive over MQTT once each.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::Write;
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::Duration;

use serve_support::*;

#[test]
fn rules_run_online_in_the_daemon() {
    let dir = tempdir("serve-runtime");
    let Some(broker) = broker(&dir) else { return };
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    std::fs::write(
        rules.join("slow.rules"),
        "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
    )
    .unwrap();
    let (tcp, http) = (free_port(), free_port());
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {}\nclient_id = \"rsu-test-3\"\nevents_topic = \"rsu/3/events\"\nstatus_topic = \"rsu/3/status\"\n[rules]\ndir = \"{}\"\n",
        dir.join("db").display(),
        broker.port,
        rules.display()
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let (_c, events) = subscribe(broker.port, "t-rt", "rsu/3/events/#");
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&cfg_path)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    assert!(wait_until(20, || get(http, "/health").is_some_and(
        |(s, b)| s == 200 && b.contains("\"rules_loaded\":1")
    )));
    assert!(wait_until(10, || metric(http, "roadctx_mqtt_connected") == Some(1.0)));
    let speeds = [5.0, 0.5, 0.4, 5.0, 6.0, 7.0];
    let lines: Vec<String> = speeds
        .iter()
        .enumerate()
        .map(|(i, v)| rec(i as u32, "v1", *v, "rsu-3"))
        .collect();
    let mut s = TcpStream::connect(("127.0.0.1", tcp)).unwrap();
    s.write_all((lines.join("\n") + "\n").as_bytes()).unwrap();
    drop(s);
    let mut got = Vec::new();
    while let Ok((t, p, _)) = events.recv_timeout(Duration::from_secs(3)) {
        assert_eq!(t, "rsu/3/events/slow");
        let v: serde_json::Value = serde_json::from_str(&p).unwrap();
        got.push((
            v["status"].as_str().unwrap().to_string(),
            v["ts"].as_str().unwrap().to_string(),
        ));
    }
    Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(child.wait().unwrap().success());
    let starts: Vec<_> = got.iter().filter(|g| g.0 == "start").collect();
    let ends: Vec<_> = got.iter().filter(|g| g.0 == "end").collect();
    assert_eq!(starts.len(), 1, "{got:?}");
    assert_eq!(ends.len(), 1, "{got:?}");
    assert_eq!(starts[0].1, "2026-01-15T08:00:01.000000Z", "{got:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
