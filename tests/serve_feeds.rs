//! `roadctx serve` as a process against a real mosquitto: records over TCP and MQTT land in
//! the store, bad records are counted, the retained status goes `online` then `offline`, and
//! SIGTERM flushes records that were only held in the worker's batch.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::Write;
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::Duration;

use roadctx::store::{Query, Store, StoreConfig};
use rumqttc::QoS;
use serve_support::*;

#[test]
fn tcp_and_mqtt_records_land_in_the_store_and_sigterm_flushes() {
    let dir = tempdir("serve-feeds");
    let broker = broker(&dir);
    let (tcp, http) = (free_port(), free_port());
    let db = dir.join("db");
    // A batch waits up to 10 minutes: only the SIGTERM drain can flush these records.
    let cfg = format!(
        r#"
[store]
path = "{}"
batch_max = 100000
batch_wait_ms = 600000
[ingest]
tcp_bind = "127.0.0.1:{tcp}"
max_objects_per_frame = 5
[http]
bind = "127.0.0.1:{http}"
[mqtt]
port = {}
client_id = "rsu-test-1"
records_topic = "rsu/+/records"
events_topic = "rsu/1/events"
status_topic = "rsu/1/status"
"#,
        db.display(),
        broker.port
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let (_status_client, status) = subscribe(broker.port, "t-status", "rsu/1/status");
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&cfg_path)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    assert!(
        wait_until(20, || get(http, "/health").is_some_and(|(s, _)| s == 200)),
        "no /health"
    );
    assert!(wait_until(10, || metric(http, "roadctx_mqtt_connected") == Some(1.0)));
    let (topic, payload, _) = status.recv_timeout(Duration::from_secs(10)).unwrap();
    assert_eq!(
        (topic.as_str(), payload.as_str()),
        ("rsu/1/status", "online")
    );

    // 40 good records over TCP in two writes that split a line, 2 bad lines, and a frame
    // of 7 objects at one instant (limit 5: 2 rejected).
    let mut lines: Vec<String> = (0..40).map(|i| rec(i, "v1", 10.0, "rsu-a")).collect();
    lines.insert(10, "{not json".to_string());
    lines.insert(
        20,
        rec(3, "v1", 10.0, "rsu-a").replace("\"lat\":48.1375", "\"lat\":123"),
    );
    for k in 0..7 {
        lines.push(rec(100, &format!("f{k}"), 0.0, "rsu-a"));
    }
    let text = lines.join("\n") + "\n";
    let mut s = TcpStream::connect(("127.0.0.1", tcp)).unwrap();
    let (a, b) = text.as_bytes().split_at(text.len() / 2 + 3);
    s.write_all(a).unwrap();
    s.flush().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    s.write_all(b).unwrap();
    drop(s);

    // 3 MQTT messages of 5 records (one frame each) from unit rsu-b.
    let pubc = publisher(broker.port, "t-pub");
    for m in 0..3u32 {
        let body: Vec<String> = (0..5)
            .map(|k| rec(200 + m, &format!("m{k}"), 1.0, "rsu-b"))
            .collect();
        pubc.publish("rsu/b/records", QoS::AtLeastOnce, false, body.join("\n"))
            .unwrap();
    }
    assert!(
        wait_until(20, || {
            metric(http, "roadctx_records_received_total{feed=\"tcp\"}") == Some(49.0)
                && metric(http, "roadctx_records_received_total{feed=\"mqtt\"}") == Some(15.0)
        }),
        "records not received"
    );
    assert_eq!(metric(http, "roadctx_records_rejected_total"), Some(4.0));
    // Held in the batch, not flushed yet.
    assert_eq!(metric(http, "roadctx_records_accepted_total"), Some(0.0));

    Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    let code = child.wait().unwrap();
    let mut log = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut log).unwrap();
    assert!(code.success(), "serve exited with {code:?}: {log}");
    assert!(log.contains(":11: "), "bad line 11 not reported: {log}");
    assert!(log.contains("more than 5 objects"), "{log}");
    assert!(log.contains("60 records accepted, 4 rejected"), "{log}");
    // a unit without a retention policy is told at start that its store is unbounded
    assert!(log.contains("has no retention policy"), "{log}");
    // and that it keeps every event, which costs memory
    assert!(log.contains("keeps every event"), "{log}");

    let store = Store::open(&db, &StoreConfig::default()).unwrap();
    let all: Vec<_> = store
        .query(&Query::default())
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(all.len(), 40 + 5 + 15, "{log}");
    let from_b = all.iter().filter(|r| r.line().contains("rsu-b")).count();
    assert_eq!(from_b, 15);
    assert!(all.iter().any(|r| r.line() == rec(39, "v1", 10.0, "rsu-a")));
    // The status is retained as `offline` for whoever subscribes next.
    let (_c, status2) = subscribe(broker.port, "t-status2", "rsu/1/status");
    let (_, payload, retain) = status2.recv_timeout(Duration::from_secs(10)).unwrap();
    assert_eq!(payload, "offline");
    assert!(retain);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_remote_bind_without_allow_remote_is_refused() {
    let dir = tempdir("serve-remote");
    let cfg = dir.join("roadctx.toml");
    std::fs::write(&cfg, "[ingest]\ntcp_bind = \"0.0.0.0:7800\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("`ingest.tcp_bind` is `0.0.0.0:7800`"), "{err}");
    assert!(err.contains("allow_remote"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
