//! The uplink (`deploy/mosquitto-bridge.conf`): the daemon publishes its events to the unit's
//! local mosquitto, which is bridged to a central mosquitto (QoS 1, `cleansession false`).
//! A subscriber at the centre gets every transition; with the central broker stopped for
//! 30 s and started again, nothing published meanwhile is lost. Two real brokers; fails
//! when mosquitto is missing (scripts/test.sh installs it).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::BTreeSet;
use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use serve_support::{
    broker_on, free_port, metric, persistent_conf, rec, subscribe, subscribe_session, tempdir,
    wait_until, Daemon,
};

type Msgs = Receiver<(String, String, bool)>;

/// (id, status, ts) of the event messages received so far.
fn drain(rx: &Msgs, into: &mut BTreeSet<(String, String, String)>) {
    while let Ok((_, payload, _)) = rx.try_recv() {
        let v: serde_json::Value = serde_json::from_str(&payload).unwrap();
        into.insert((
            v["id"].as_str().unwrap().to_string(),
            v["status"].as_str().unwrap().to_string(),
            v["ts"].as_str().unwrap().to_string(),
        ));
    }
}

/// Slow objects `tag-0..n` for two seconds from `sec`, then fast: a start and an end each.
fn traffic(tag: &str, sec: u32, n: usize) -> String {
    let mut out = String::new();
    for s in 0..4 {
        for k in 0..n {
            let speed = if s < 2 { 0.5 } else { 12.0 };
            out.push_str(&rec(sec + s, &format!("{tag}-{k}"), speed, "rsu-up"));
            out.push('\n');
        }
    }
    out
}

/// The first (bridge) config lines of the bridge file, against the central broker's port: the
/// deployed file's settings, without TLS and with short reconnect waits.
fn bridge_conf(central: u16) -> String {
    let deployed = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/mosquitto-bridge.conf"
    ))
    .unwrap();
    let mut out = String::new();
    for line in deployed.lines() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') || l.starts_with("bridge_") && l.contains("file") {
            continue;
        }
        let l = l.replace("rsu-0001", "rsu-up");
        let l = match l.split_whitespace().next() {
            Some("address") => format!("address 127.0.0.1:{central}"),
            Some("restart_timeout") => "restart_timeout 1 2".to_string(),
            Some("persistence") => continue,
            Some("bridge_protocol_version") => l,
            _ => l,
        };
        out.push_str(&l);
        out.push('\n');
    }
    assert!(
        out.contains("cleansession false") && out.contains("out 1"),
        "{out}"
    );
    out
}

#[test]
fn events_reach_the_centre_over_the_bridge_and_survive_a_central_outage() {
    let dir = tempdir("uplink");
    let central_dir = dir.join("central");
    std::fs::create_dir_all(&central_dir).unwrap();
    let central_port = free_port();
    let central_conf = persistent_conf(&central_dir);
    let central = broker_on(&central_dir, central_port, &central_conf);
    let topic = "roadctx/rsu-up/events/#";
    let (sub, central_rx) = subscribe_session(central_port, "t-centre", topic, false);
    let local_dir = dir.join("local");
    std::fs::create_dir_all(&local_dir).unwrap();
    let local_port = free_port();
    let _local = broker_on(&local_dir, local_port, &bridge_conf(central_port));
    // what the daemon published, seen on the unit's own broker
    let (_lsub, local_rx) = subscribe(local_port, "t-local", topic);

    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    std::fs::write(
        rules.join("slow.rules"),
        "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
    )
    .unwrap();
    let (tcp, http) = (free_port(), free_port());
    let cfg = dir.join("roadctx.toml");
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {local_port}\nclient_id = \"rsu-up\"\nevents_topic = \"roadctx/rsu-up/events\"\nstatus_topic = \"roadctx/rsu-up/status\"\n[rules]\ndir = \"{}\"\n",
            dir.join("db").display(),
            rules.display()
        ),
    )
    .unwrap();
    let log = dir.join("serve.log");
    let _daemon = Daemon(
        Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(["serve", "--config"])
            .arg(&cfg)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let log_text = || std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        wait_until(30, || metric(http, "roadctx_mqtt_connected") == Some(1.0)),
        "{}",
        log_text()
    );
    let mut feed = std::net::TcpStream::connect(("127.0.0.1", tcp)).unwrap();
    let (mut local, mut centre) = (BTreeSet::new(), BTreeSet::new());
    let wait_for = |want: usize, rx: &Msgs, got: &mut BTreeSet<_>, secs: u64| {
        let t0 = Instant::now();
        while got.len() < want && t0.elapsed() < Duration::from_secs(secs) {
            drain(rx, got);
            std::thread::sleep(Duration::from_millis(50));
        }
    };

    // the uplink up: 20 objects, 40 transitions (the last frame's ends wait for the next)
    feed.write_all(traffic("a", 0, 20).as_bytes()).unwrap();
    feed.write_all(traffic("b", 10, 1).as_bytes()).unwrap();
    wait_for(41, &local_rx, &mut local, 30);
    assert!(
        local.len() >= 40,
        "{} published; log: {}",
        local.len(),
        log_text()
    );
    wait_for(local.len(), &central_rx, &mut centre, 30);
    assert_eq!(
        centre, local,
        "the centre did not get what the unit published"
    );

    // the centre goes away for 30 s; the unit goes on publishing
    drop(sub);
    central.stop_gracefully();
    let outage = Instant::now();
    feed.write_all(traffic("c", 20, 30).as_bytes()).unwrap();
    feed.write_all(traffic("d", 30, 1).as_bytes()).unwrap();
    feed.flush().unwrap();
    wait_for(local.len() + 60, &local_rx, &mut local, 30);
    let during = local.len();
    assert!(during >= 100, "{during} published; log: {}", log_text());
    std::thread::sleep(Duration::from_secs(30).saturating_sub(outage.elapsed()));

    // the centre is back: the bridge reconnects and hands over what it held
    let _central = broker_on(&central_dir, central_port, &central_conf);
    let (_sub, central_rx) = subscribe_session(central_port, "t-centre", topic, false);
    wait_for(during, &central_rx, &mut centre, 60);
    drain(&local_rx, &mut local);
    let lost: Vec<_> = local.difference(&centre).collect();
    assert!(
        lost.is_empty(),
        "{} of {} transitions the unit published never reached the centre; first: {:?}",
        lost.len(),
        local.len(),
        lost.first()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
