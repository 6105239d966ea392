//! `roadctx serve` with the rule runtime: a rule file in the rules folder, records over TCP,
//! the rule's start and end arrive over MQTT once each.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::Write;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use serve_support::*;

/// Writes a rule folder with one rule `slow` (`when WHEN`) and a daemon config for unit `n`
/// (store `DIR/db`, MQTT topics `rsu/N/…`); returns the TCP and HTTP ports and the config.
fn slow_rule_daemon(dir: &Path, broker_port: u16, when: &str, n: u32) -> (u16, u16, PathBuf) {
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    std::fs::write(
        rules.join("slow.rules"),
        format!("rule slow {{\n  match o: object\n  when {when}\n  emit slow {{ object: o.object }}\n}}\n"),
    )
    .unwrap();
    let (tcp, http) = (free_port(), free_port());
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {broker_port}\nclient_id = \"rsu-test-{n}\"\nevents_topic = \"rsu/{n}/events\"\nstatus_topic = \"rsu/{n}/status\"\n[rules]\ndir = \"{}\"\n",
        dir.join("db").display(),
        rules.display()
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    (tcp, http, cfg_path)
}

#[test]
fn rules_run_online_in_the_daemon() {
    let dir = tempdir("serve-runtime");
    let broker = broker(&dir);
    let (tcp, http, cfg_path) = slow_rule_daemon(&dir, broker.port, "o.speed_mps < 1 m/s", 3);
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
    stop(&mut child);
    let starts: Vec<_> = got.iter().filter(|g| g.0 == "start").collect();
    let ends: Vec<_> = got.iter().filter(|g| g.0 == "end").collect();
    assert_eq!(starts.len(), 1, "{got:?}");
    assert_eq!(ends.len(), 1, "{got:?}");
    assert_eq!(starts[0].1, "2026-01-15T08:00:01Z", "{got:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Frame `i` (10 Hz) of two objects: `v1` at `speed`, `w1` always moving.
fn frame_lines(i: u32, speed: f64) -> String {
    let ts = format!("2026-01-15T08:00:{:02}.{:03}Z", i / 10, (i % 10) * 100);
    format!(
        "{{\"ts\":\"{ts}\",\"object\":\"v1\",\"class\":\"car\",\"lat\":48.1375,\"lon\":11.5755,\"speed_mps\":{speed},\"source\":\"rsu-4\"}}\n{{\"ts\":\"{ts}\",\"object\":\"w1\",\"class\":\"car\",\"lat\":48.1385,\"lon\":11.5755,\"speed_mps\":9.0,\"source\":\"rsu-4\"}}\n"
    )
}

/// Sends lines with acks on and waits for the ack of the last one.
fn send_acked(port: u16, body: &str) {
    use std::io::Read;
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    let all = format!("{{\"acks\":true}}\n{body}");
    s.write_all(all.as_bytes()).unwrap();
    s.shutdown(std::net::Shutdown::Write).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut back = String::new();
    s.read_to_string(&mut back).unwrap();
    let last: serde_json::Value = serde_json::from_str(back.lines().last().unwrap()).unwrap();
    assert_eq!(
        last["ack"].as_u64(),
        Some(all.lines().count() as u64),
        "{back}"
    );
}

/// A temporal event open when the daemon is SIGKILLed goes on under the same id after the
/// restart (the replay starts at the open event's start), and ends once.
#[test]
fn an_open_event_keeps_its_id_across_a_kill() {
    let dir = tempdir("serve-open-kill");
    let broker = broker(&dir);
    let db = dir.join("db");
    let (tcp, http, cfg_path) =
        slow_rule_daemon(&dir, broker.port, "for 1 s { o.speed_mps < 1 m/s }", 4);
    let log = dir.join("serve.log");
    let (_c, events) = subscribe(broker.port, "t-open", "rsu/4/events/#");
    let start = || {
        let err = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .unwrap();
        let c = Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(["serve", "--config"])
            .arg(&cfg_path)
            .stderr(err)
            .spawn()
            .unwrap();
        assert!(wait_until(20, || get(http, "/health").is_some_and(
            |(s, b)| s == 200 && b.contains("\"rules_loaded\":1")
        )));
        assert!(wait_until(10, || metric(http, "roadctx_mqtt_connected") == Some(1.0)));
        c
    };
    let mut got: Vec<serde_json::Value> = Vec::new();
    let collect = |secs: u64, got: &mut Vec<serde_json::Value>| {
        while let Ok((_, p, _)) = events.recv_timeout(Duration::from_secs(secs)) {
            got.push(serde_json::from_str(&p).unwrap());
        }
    };
    let mut child = start();
    // v1 slow from 0 s: the event starts at 1 s and is open at 5 s; two batches, so the
    // replay's watermark is near the end (about 3.9 s), well after the event's start
    let body: String = (0..40).map(|i| frame_lines(i, 0.5)).collect();
    send_acked(tcp, &body);
    let body: String = (40..50).map(|i| frame_lines(i, 0.5)).collect();
    send_acked(tcp, &body);
    collect(2, &mut got);
    let first: Vec<_> = got.iter().filter(|v| v["status"] == "start").collect();
    assert_eq!(first.len(), 1, "{got:?}");
    let id = first[0]["id"].as_str().unwrap().to_string();
    child.kill().unwrap(); // SIGKILL while the event is open
    child.wait().unwrap();
    let mut child = start();
    // still slow until 8 s, then moving: the event ends
    let body: String = (50..80)
        .map(|i| frame_lines(i, 0.5))
        .chain((80..90).map(|i| frame_lines(i, 6.0)))
        .collect();
    send_acked(tcp, &body);
    collect(2, &mut got);
    stop(&mut child);
    let log_text = std::fs::read_to_string(&log).unwrap_or_default();
    let ids: std::collections::BTreeSet<&str> =
        got.iter().map(|v| v["id"].as_str().unwrap()).collect();
    assert_eq!(
        ids.len(),
        1,
        "events with another id after the restart: {got:?}\n{log_text}"
    );
    assert!(ids.contains(id.as_str()));
    let statuses: Vec<&str> = got.iter().map(|v| v["status"].as_str().unwrap()).collect();
    assert_eq!(statuses.first(), Some(&"start"), "{got:?}");
    assert_eq!(
        statuses.iter().filter(|s| **s == "start").count(),
        1,
        "{got:?}"
    );
    assert_eq!(
        statuses.iter().filter(|s| **s == "end").count(),
        1,
        "{got:?}"
    );
    let store = roadctx::store::Store::open(&db, &roadctx::store::StoreConfig::default()).unwrap();
    let stored = store.events_between(i64::MIN, i64::MAX).unwrap();
    assert_eq!(stored.len(), 1, "{stored:?}");
    assert_eq!(stored[0].0, id);
    let v: serde_json::Value = serde_json::from_slice(&stored[0].2).unwrap();
    assert_eq!(v["status"], "end");
    assert!(log_text.contains("replayed"), "{log_text}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Frame `i` of unit `u` (10 Hz, its own clock `offset_s` ahead, its own frame numbers):
/// `U-s` stopped, `U-m` moving, and `U-gone` stopped while `i < gone_from`.
fn unit_frame(u: &str, offset_s: u32, i: u32, gone_from: u32) -> String {
    let t = offset_s * 10 + i;
    let ts = format!(
        "2026-01-15T08:{:02}:{:02}.{:03}Z",
        t / 600,
        (t / 10) % 60,
        (t % 10) * 100
    );
    let frame = offset_s * 1000 + i;
    let mut objs = vec![(format!("{u}-s"), 0.2), (format!("{u}-m"), 9.0)];
    if i < gone_from {
        objs.push((format!("{u}-gone"), 0.3));
    }
    objs.iter()
        .enumerate()
        .map(|(k, (o, v))| {
            format!(
                "{{\"ts\":\"{ts}\",\"frame\":{frame},\"object\":\"{o}\",\"class\":\"car\",\"lat\":{:.5},\"lon\":11.5755,\"speed_mps\":{v},\"source\":\"{u}\"}}\n",
                48.1375 + 0.001 * k as f64
            )
        })
        .collect()
}

/// Units whose clocks drift apart feed one daemon: each unit's frames are its own instants,
/// so one unit's frame never ends another unit's events (with one shared clock: 732,664 transitions for
/// 882,475 records), while an object that leaves its unit's frames, and the objects of a unit
/// that falls silent, still end as lost.
#[test]
fn drifting_units_do_not_end_each_others_events() {
    let dir = tempdir("serve-drift");
    let broker = broker(&dir);
    let (tcp, http, cfg_path) = slow_rule_daemon(&dir, broker.port, "o.speed_mps < 1 m/s", 5);
    let (_c, events) = subscribe(broker.port, "t-drift", "rsu/5/events/#");
    let log = dir.join("serve.log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&cfg_path)
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    assert!(wait_until(20, || get(http, "/health").is_some_and(
        |(s, b)| s == 200 && b.contains("\"rules_loaded\":1")
    )));
    assert!(wait_until(10, || metric(http, "roadctx_mqtt_connected") == Some(1.0)));
    // a on time, b 4 s ahead, c 9 s ahead; one acknowledged batch per unit and second, in
    // turn, so every batch of the daemon holds one unit's frames
    let units = [("rsu-a", 0u32, 20u32), ("rsu-b", 4, 0), ("rsu-c", 9, 0)];
    for chunk in 0..6 {
        for (u, off, gone) in units {
            let body: String = (chunk * 10..chunk * 10 + 10)
                .map(|i| unit_frame(u, off, i, gone))
                .collect();
            send_acked(tcp, &body);
        }
    }
    // c falls silent; a and b go on in real time for 4.5 s (c's objects end once c has
    // been silent for the silence limit)
    let t0 = std::time::Instant::now();
    let mut i = 60;
    while t0.elapsed() < Duration::from_millis(4500) {
        for (u, off, gone) in &units[..2] {
            send_acked(
                tcp,
                &(i..i + 2)
                    .map(|i| unit_frame(u, *off, i, *gone))
                    .collect::<String>(),
            );
        }
        i += 2;
        std::thread::sleep(Duration::from_millis(200));
    }
    let mut got: Vec<serde_json::Value> = Vec::new();
    while let Ok((_, p, _)) = events.recv_timeout(Duration::from_secs(2)) {
        got.push(serde_json::from_str(&p).unwrap());
    }
    stop(&mut child);
    let log_text = std::fs::read_to_string(&log).unwrap_or_default();
    let of = |status: &str| -> Vec<String> {
        let mut v: Vec<String> = got
            .iter()
            .filter(|e| e["status"] == status)
            .map(|e| e["objects"][0].as_str().unwrap_or("?").to_string())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        of("start"),
        ["rsu-a-gone", "rsu-a-s", "rsu-b-s", "rsu-c-s"],
        "{got:#?}\n{log_text}"
    );
    assert_eq!(of("end"), ["rsu-a-gone", "rsu-c-s"], "{got:#?}\n{log_text}");
    for e in got.iter().filter(|e| e["status"] == "end") {
        assert_eq!(e["reason"], "lost", "{e}");
    }
    // a-gone was last seen at 1.9 s of a's clock and ends on a's clock, a second later
    let gone_end = got
        .iter()
        .find(|e| e["status"] == "end" && e["objects"][0] == "rsu-a-gone")
        .unwrap();
    let ts = gone_end["ts"].as_str().unwrap();
    assert!(
        ts.starts_with("2026-01-15T08:00:02") || ts.starts_with("2026-01-15T08:00:03"),
        "{gone_end}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
