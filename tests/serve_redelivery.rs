//! MQTT records are acknowledged only once stored: a daemon killed with SIGKILL before its
//! batch was flushed gets the same messages again from the broker when it restarts (persistent
//! session, manual acks), and they land in the store exactly once.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::process::{Child, Command, Stdio};

use roadctx::store::{Query, Store, StoreConfig};
use rumqttc::QoS;
use serve_support::*;

fn start(cfg: &std::path::Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(cfg)
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn unflushed_mqtt_records_come_again_after_a_kill() {
    let dir = tempdir("serve-redeliver");
    let broker = broker(&dir);
    let http = free_port();
    let db = dir.join("db");
    let cfg = |wait_ms: u64| {
        format!(
            "[store]\npath = \"{}\"\nbatch_max = 100000\nbatch_wait_ms = {wait_ms}\n[ingest]\ntcp_bind = \"127.0.0.1:{}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {}\nclient_id = \"rsu-redeliver\"\nrecords_topic = \"rsu/r/records\"\nevents_topic = \"rsu/r/events\"\nstatus_topic = \"rsu/r/status\"\n",
            db.display(),
            free_port(),
            broker.port
        )
    };
    let cfg_path = dir.join("roadctx.toml");
    // First run: batches wait 10 minutes, so nothing is flushed or acknowledged.
    std::fs::write(&cfg_path, cfg(600_000)).unwrap();
    let mut child = start(&cfg_path);
    assert!(wait_until(20, || metric(http, "roadctx_mqtt_connected") == Some(1.0)));
    let pubc = publisher(broker.port, "t-pub-r");
    for k in 0..5u32 {
        pubc.publish(
            "rsu/r/records",
            QoS::AtLeastOnce,
            false,
            rec(k, &format!("m{k}"), 3.0, "rsu-r"),
        )
        .unwrap();
    }
    assert!(wait_until(20, || metric(
        http,
        "roadctx_records_received_total{feed=\"mqtt\"}"
    ) == Some(5.0)));
    assert_eq!(metric(http, "roadctx_records_accepted_total"), Some(0.0));
    child.kill().unwrap(); // SIGKILL: no drain, no flush
    child.wait().unwrap();

    // Second run: the broker delivers the 5 unacknowledged messages again.
    std::fs::write(&cfg_path, cfg(20)).unwrap();
    let mut child = start(&cfg_path);
    assert!(
        wait_until(20, || metric(http, "roadctx_records_accepted_total")
            == Some(5.0)),
        "messages not delivered again"
    );
    Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(child.wait().unwrap().success());
    let store = Store::open(&db, &StoreConfig::default()).unwrap();
    let n = store.query(&Query::default()).unwrap().count();
    assert_eq!(n, 5);
    let _ = std::fs::remove_dir_all(&dir);
}
