//! Crash safety of `roadctx serve`: a test client publishes frames of records with QoS 1 to a
//! real mosquitto while the daemon is SIGKILLed at random points and restarted
//! (`ROADCTX_CRASH_KILLS`, default 5; seed `ROADCTX_CRASH_SEED`). After every kill the store
//! must open and hold no fewer records than before; at the end (SIGTERM) every published
//! record is in the store exactly once (MQTT at-least-once + persistent session + acks only
//! after the flush), and the one-rule folder's events are stored exactly once per slow
//! object (the daemon replays its last rule horizon on start, so a kill loses no event).
//! Events published over MQTT are collected too: one id per object, the stored one.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use roadctx::store::{Store, StoreConfig};
use rumqttc::{Client, Event, MqttOptions, Packet, QoS};
use serve_support::{
    broker_on, broker_with, free_port, metric, store_lines, subscribe, tempdir, wait_until, Broker,
    Rng,
};

/// Objects per frame (one MQTT message is one frame).
const PER_FRAME: usize = 4;

/// mosquitto with an unlimited queue for offline persistent sessions (the default of 1000
/// queued messages would drop records while the daemon is down: the broker's limit, not ours).
fn broker(dir: &Path) -> Broker {
    broker_with(dir, "max_queued_messages 0\nmax_queued_bytes 0\n")
}

/// Record `j` of frame `i`; objects are unique, one in three is slow (below the rule's 1 m/s).
fn record(i: usize, j: usize) -> (String, bool) {
    let slow = (i * PER_FRAME + j).is_multiple_of(3);
    let t = i as u64 * 100; // 10 Hz frames
    let line = format!(
        r#"{{"ts":"2026-01-15T{:02}:{:02}:{:02}.{:03}Z","object":"o{i}-{j}","class":"car","lat":48.1375,"lon":11.5755,"speed_mps":{},"source":"rsu-c"}}"#,
        8 + t / 3_600_000,
        t / 60_000 % 60,
        t / 1000 % 60,
        t % 1000,
        if slow { 0.5 } else { 8.0 }
    );
    (line, slow)
}

fn frame(i: usize) -> String {
    (0..PER_FRAME)
        .map(|j| record(i, j).0)
        .collect::<Vec<_>>()
        .join("\n")
}

/// A QoS 1 publisher counting the broker's PUBACKs.
fn publisher(port: u16) -> (Client, Arc<AtomicU64>) {
    let mut o = MqttOptions::new("t-crash-pub", "127.0.0.1", port);
    o.set_keep_alive(Duration::from_secs(5));
    let (c, mut conn) = Client::new(o, 1000);
    let acked = Arc::new(AtomicU64::new(0));
    let a2 = acked.clone();
    std::thread::spawn(move || {
        for ev in conn.iter() {
            match ev {
                Ok(Event::Incoming(Packet::PubAck(_))) => {
                    a2.fetch_add(1, Ordering::SeqCst);
                }
                Ok(_) => {}
                Err(_) => return,
            }
        }
    });
    (c, acked)
}

/// The daemon, killed when dropped (so a failing assertion leaves no process behind).
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(cfg: &Path, log: &Path) -> Guard {
    let err = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(cfg)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .map(Guard)
        .unwrap()
}

/// (event id, object) of every stored event.
fn store_events(db: &Path) -> Vec<(String, String)> {
    let store = Store::open(db, &StoreConfig::default()).unwrap();
    store
        .events_between(i64::MIN, i64::MAX)
        .unwrap()
        .into_iter()
        .map(|(id, _, body)| {
            let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
            let obj = v["fields"]["object"]
                .as_str()
                .or_else(|| v["object"].as_str())
                .or_else(|| v["objects"][0].as_str())
                .unwrap_or_else(|| panic!("event without its object: {v}"))
                .to_string();
            (id, obj)
        })
        .collect()
}

/// (id, status, ts) of every stored event transition (an id's latest), as the MQTT
/// messages are keyed below.
fn stored_transitions(db: &Path) -> BTreeSet<(String, String, String)> {
    let store = Store::open(db, &StoreConfig::default()).unwrap();
    store
        .events_between(i64::MIN, i64::MAX)
        .unwrap()
        .into_iter()
        .map(|(id, _, body)| {
            let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
            (id, v["status"].to_string(), v["ts"].to_string())
        })
        .collect()
}

fn kills() -> u64 {
    std::env::var("ROADCTX_CRASH_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
}

#[test]
fn mqtt_records_survive_sigkill_of_the_daemon() {
    let dir = tempdir("crash-serve");
    let broker = broker(&dir);
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    std::fs::write(
        rules.join("slow.rules"),
        "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
    )
    .unwrap();
    let http = free_port();
    let db: PathBuf = dir.join("db");
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_max = 24\nbatch_wait_ms = 30\n[ingest]\ntcp_bind = \"127.0.0.1:{}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {}\nclient_id = \"rsu-crash\"\nrecords_topic = \"rsu/c/records\"\nevents_topic = \"rsu/c/events\"\nstatus_topic = \"rsu/c/status\"\n[rules]\ndir = \"{}\"\n",
        db.display(),
        free_port(),
        broker.port,
        rules.display()
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let log = dir.join("serve.log");
    let kills = kills();
    let seed = std::env::var("ROADCTX_CRASH_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5eed_c0de_u64);
    let mut rng = Rng(seed | 1);
    // Enough frames to keep the publisher busy through every kill: ~40 frames per kill.
    let frames = (40 * kills as usize).max(200);

    // The first start registers the persistent session, so the broker keeps what comes later.
    let mut child = start(&cfg_path, &log);
    assert!(
        wait_until(30, || metric(http, "roadctx_mqtt_connected") == Some(1.0)),
        "daemon did not connect; log: {}",
        std::fs::read_to_string(&log).unwrap_or_default()
    );

    let (_sub, events_rx) = subscribe(broker.port, "t-crash-sub", "rsu/c/events/#");
    let (pubc, puback) = publisher(broker.port);
    let publishing = std::thread::spawn(move || {
        for i in 0..frames {
            pubc.publish("rsu/c/records", QoS::AtLeastOnce, false, frame(i))
                .unwrap();
            std::thread::sleep(Duration::from_millis(8));
        }
        pubc
    });

    let mut present_before = 0usize;
    for k in 0..kills {
        // a random point: early in start-up, in the middle of batches, or later
        std::thread::sleep(Duration::from_millis(rng.range(20, 600)));
        child.0.kill().unwrap(); // SIGKILL: no drain, no flush, no acks
        child.0.wait().unwrap();
        let lines = store_lines(&db);
        let dups: Vec<_> = lines.iter().filter(|(_, n)| **n > 1).collect();
        assert!(dups.is_empty(), "kill {k}: duplicated records {dups:?}");
        let present: usize = lines.len();
        assert!(
            present >= present_before,
            "kill {k}: {present} records in the store, {present_before} before"
        );
        present_before = present;
        eprintln!("kill {k}: {present} records stored");
        child = start(&cfg_path, &log);
    }
    let _pubc = publishing.join().unwrap();
    assert!(
        wait_until(60, || puback.load(Ordering::SeqCst) == frames as u64),
        "broker acknowledged {} of {frames} messages",
        puback.load(Ordering::SeqCst)
    );
    // The last run gets whatever the broker still holds; wait for the store to have it all.
    let total = frames * PER_FRAME;
    let done = wait_until(90, || {
        metric(http, "roadctx_store_records").is_some_and(|n| n as usize >= total)
    });
    Command::new("kill")
        .arg("-TERM")
        .arg(child.0.id().to_string())
        .status()
        .unwrap();
    assert!(child.0.wait().unwrap().success(), "SIGTERM did not exit 0");
    let lines = store_lines(&db);
    let all: BTreeSet<String> = (0..frames)
        .flat_map(|i| (0..PER_FRAME).map(move |j| record(i, j).0))
        .collect();
    let missing: Vec<_> = all.iter().filter(|l| !lines.contains_key(*l)).collect();
    assert!(
        missing.is_empty(),
        "{} of {total} published records missing (store counter reached total: {done}); first: {:?}",
        missing.len(),
        missing.first()
    );
    let extra: Vec<_> = lines.keys().filter(|l| !all.contains(*l)).collect();
    assert!(extra.is_empty(), "records never published: {extra:?}");
    let dups: Vec<_> = lines.iter().filter(|(_, n)| **n > 1).collect();
    assert!(dups.is_empty(), "duplicated records {dups:?}");
    assert_eq!(lines.len(), total);

    // Events: one per slow object at most (its only record starts it; a redelivered record
    // yields the same event id), only for slow objects.
    let slow: BTreeSet<String> = (0..frames)
        .flat_map(|i| {
            (0..PER_FRAME)
                .filter(move |&j| record(i, j).1)
                .map(move |j| format!("o{i}-{j}"))
        })
        .collect();
    let events = store_events(&db);
    let mut per_object: BTreeMap<&str, usize> = BTreeMap::new();
    for (_, o) in &events {
        assert!(
            slow.contains(o),
            "event for an object that was never slow: {o}"
        );
        *per_object.entry(o.as_str()).or_insert(0) += 1;
    }
    let doubled: Vec<_> = per_object.iter().filter(|(_, n)| **n > 1).collect();
    assert!(doubled.is_empty(), "events stored twice for {doubled:?}");
    let ids: BTreeSet<&str> = events.iter().map(|(id, _)| id.as_str()).collect();
    assert_eq!(ids.len(), events.len(), "an event id stored twice");
    let lost: Vec<&String> = slow
        .iter()
        .filter(|o| !per_object.contains_key(o.as_str()))
        .collect();
    assert!(
        lost.is_empty(),
        "{} of {} slow objects have no event (lost to a kill); first: {:?}",
        lost.len(),
        slow.len(),
        lost.first()
    );

    // Published: QoS 1 is at least once, so a message can come twice, but always with the
    // stored event's id (subscribers dedupe by id, status and ts).
    let stored_id: BTreeMap<&str, &str> = events
        .iter()
        .map(|(id, o)| (o.as_str(), id.as_str()))
        .collect();
    // (id, status, ts) → deliveries; an event has a start and, once its object is gone, an end
    let mut published: BTreeMap<(String, String, String), usize> = BTreeMap::new();
    while let Ok((_, payload, _)) = events_rx.recv_timeout(Duration::from_millis(500)) {
        let v: serde_json::Value = serde_json::from_str(&payload).unwrap();
        let id = v["id"].as_str().unwrap().to_string();
        let o = v["fields"]["object"]
            .as_str()
            .or_else(|| v["objects"][0].as_str())
            .unwrap();
        assert_eq!(
            stored_id.get(o).copied(),
            Some(id.as_str()),
            "published event of `{o}` has another id than the stored one: {v}"
        );
        let key = (id, v["status"].to_string(), v["ts"].to_string());
        *published.entry(key).or_insert(0) += 1;
    }
    // at least once: every transition the store holds (an id's latest) reached the broker,
    // also those stored a moment before a kill (published again from the outbox)
    let never: Vec<String> = stored_transitions(&db)
        .into_iter()
        .filter(|k| !published.contains_key(k))
        .map(|k| format!("{k:?}"))
        .collect();
    assert!(
        never.is_empty(),
        "{} stored transition(s) never received over MQTT; first: {:?}",
        never.len(),
        never.first()
    );
    let repeats: usize = published.values().map(|n| n - 1).sum();
    let ids_published: BTreeSet<&str> = published.keys().map(|k| k.0.as_str()).collect();
    let unpublished = ids.difference(&ids_published).count();
    eprintln!(
        "{kills} kills (seed {seed:#x}): {total} records published and stored exactly once; {} of {} slow objects have exactly one event; over MQTT: {} transitions of {} event ids received, {repeats} received twice (same id, status, ts), {unpublished} stored events never received",
        events.len(),
        slow.len(),
        published.len(),
        ids_published.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A daemon with one rule (`slow`: an event per slow object), fed over TCP, publishing its
/// events to an MQTT port on which no broker listens yet.
struct OutboxDaemon {
    dir: serve_support::Scratch,
    db: PathBuf,
    cfg_path: PathBuf,
    log: PathBuf,
    http: u16,
    tcp: u16,
    mqtt_port: u16,
    topic: String,
}

impl OutboxDaemon {
    /// Always `Some`: a missing mosquitto fails the test (scripts/test.sh installs it).
    fn new(name: &str, batch_max: usize) -> Option<Self> {
        let dir = tempdir(name);
        assert!(
            Path::new(serve_support::MOSQUITTO).exists(),
            "mosquitto is not installed (apt-get install mosquitto)"
        );
        let rules = dir.join("rules");
        std::fs::create_dir_all(&rules).unwrap();
        std::fs::write(
            rules.join("slow.rules"),
            "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
        )
        .unwrap();
        let (http, tcp, mqtt_port) = (free_port(), free_port(), free_port());
        let db: PathBuf = dir.join("db");
        let cfg = format!(
            "[store]\npath = \"{}\"\nbatch_max = {batch_max}\nbatch_wait_ms = 30\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {mqtt_port}\nclient_id = \"rsu-{name}\"\nevents_topic = \"rsu/{name}/events\"\nstatus_topic = \"rsu/{name}/status\"\n[rules]\ndir = \"{}\"\n",
            db.display(),
            rules.display()
        );
        let cfg_path = dir.join("roadctx.toml");
        std::fs::write(&cfg_path, cfg).unwrap();
        let log = dir.join("serve.log");
        let topic = format!("rsu/{name}/events/#");
        Some(Self {
            dir,
            db,
            cfg_path,
            log,
            http,
            tcp,
            mqtt_port,
            topic,
        })
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Starts the daemon and waits for its metrics endpoint.
    fn start(&self) -> Guard {
        let child = start(&self.cfg_path, &self.log);
        assert!(
            wait_until(30, || metric(self.http, "roadctx_uptime_seconds").is_some()),
            "daemon did not start; log: {}",
            self.log_text()
        );
        child
    }

    /// Sends frames `0..frames` over TCP and waits until they are stored and at least
    /// `events` transitions were made; the connection is returned open.
    fn feed(&self, frames: usize, events: f64) -> std::net::TcpStream {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", self.tcp)).unwrap();
        for i in 0..frames {
            std::io::Write::write_all(&mut s, format!("{}\n", frame(i)).as_bytes()).unwrap();
        }
        std::io::Write::flush(&mut s).unwrap();
        let total = (frames * PER_FRAME) as f64;
        assert!(
            wait_until(60, || metric(self.http, "roadctx_store_records")
                == Some(total)),
            "records not stored; log: {}",
            self.log_text()
        );
        assert!(
            wait_until(30, || metric(self.http, "roadctx_events_published_total")
                .is_some_and(|n| n >= events)),
            "events not stored: {:?}; log: {}",
            metric(self.http, "roadctx_events_published_total"),
            self.log_text()
        );
        s
    }

    /// Collects (id, status, ts) of the events received until `done` holds or 60 s pass.
    fn receive(
        rx: &std::sync::mpsc::Receiver<(String, String, bool)>,
        got: &mut BTreeSet<(String, String, String)>,
        done: impl Fn(&BTreeSet<(String, String, String)>) -> bool,
    ) {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < Duration::from_secs(60) && !done(got) {
            if let Ok((_, payload, _)) = rx.recv_timeout(Duration::from_millis(200)) {
                got.insert(transition(&serde_json::from_str(&payload).unwrap()));
            }
        }
    }
}

/// Stops the daemon cleanly (after half a second for the last PUBACKs) and returns what is
/// left in its outbox.
fn outbox_after_stop(child: &mut Guard, db: &Path) -> BTreeSet<(String, String, String)> {
    std::thread::sleep(Duration::from_millis(500));
    serve_support::stop(&mut child.0);
    Store::open(db, &StoreConfig::default())
        .unwrap()
        .unpublished()
        .unwrap()
        .iter()
        .map(|u| transition(&serde_json::from_slice(&u.body).unwrap()))
        .collect()
}

/// (id, status, ts) of an event message.
fn transition(v: &serde_json::Value) -> (String, String, String) {
    (
        v["id"].as_str().unwrap().to_string(),
        v["status"].to_string(),
        v["ts"].to_string(),
    )
}

/// At least once across a SIGKILL: events stored while the broker was away sat in the MQTT
/// client's queue, which dies with the process. The daemon keeps an outbox of stored
/// transitions the broker has not acknowledged and publishes them again at its next start.
#[test]
fn events_stored_while_the_broker_was_away_reach_it_after_a_sigkill() {
    let Some(d) = OutboxDaemon::new("outbox", 24) else {
        return;
    };
    let (db, mqtt_port) = (d.db.clone(), d.mqtt_port);
    let log_text = || d.log_text();

    // no broker yet: records come over TCP, events are stored and queued, never sent
    let mut child = d.start();
    // the events of every frame but the held last are stored once the rules have run
    let s = d.feed(60, 120.0);
    std::thread::sleep(Duration::from_millis(300));
    child.0.kill().unwrap();
    child.0.wait().unwrap();
    drop(s);
    let stored = stored_transitions(&db);
    // every transition the killed run made (an id's start and end), not only the latest
    let outbox: BTreeSet<(String, String, String)> = Store::open(&db, &StoreConfig::default())
        .unwrap()
        .unpublished()
        .unwrap()
        .iter()
        .map(|u| transition(&serde_json::from_slice(&u.body).unwrap()))
        .collect();
    let waiting = outbox.len();
    assert!(stored.len() >= 60, "{} events stored", stored.len());
    assert!(
        stored.is_subset(&outbox),
        "a stored transition not in the outbox"
    );
    let stored = outbox;

    // the broker is back: the restarted daemon publishes what it had stored
    let _broker = broker_on(&d.dir, mqtt_port, "");
    let (_sub, events_rx) = subscribe(mqtt_port, "t-outbox-sub", &d.topic);
    let mut child = d.start();
    let mut got: BTreeSet<(String, String, String)> = BTreeSet::new();
    OutboxDaemon::receive(&events_rx, &mut got, |g| stored.is_subset(g));
    let never: Vec<_> = stored.difference(&got).collect();
    assert!(
        never.is_empty(),
        "{} of {} stored transitions never reached the broker; first: {:?}; log: {}",
        never.len(),
        stored.len(),
        never.first(),
        log_text()
    );
    assert!(
        log_text()
            .contains("not confirmed published by the broker before the last stop published again"),
        "{}",
        log_text()
    );
    // every PUBACK came: a clean stop leaves none of those in the outbox
    let left = outbox_after_stop(&mut child, &db);
    let still: Vec<_> = stored.intersection(&left).collect();
    assert!(
        still.is_empty(),
        "still in the outbox after their PUBACK: {still:?}"
    );
    eprintln!(
        "outbox: {waiting} transitions stored with no broker and in the outbox at the kill, all received after the restart ({} distinct received)",
        got.len()
    );
    let _ = std::fs::remove_dir_all(&d.dir);
}

/// At least once without a restart: while the broker is away, far more transitions are made
/// than the MQTT client's queue holds (1,024); the ones it refused stay in the outbox, and once the
/// broker is back the running daemon hands them over itself (before, they waited for the next
/// start). Every transition reaches the subscriber and the outbox empties.
#[test]
fn events_the_mqtt_queue_could_not_take_reach_the_broker_once_it_is_back() {
    let Some(d) = OutboxDaemon::new("retry", 200) else {
        return;
    };
    let (db, http, mqtt_port) = (d.db.clone(), d.http, d.mqtt_port);
    let log_text = || d.log_text();
    // The subscriber's session is made before the daemon runs: whatever the daemon publishes
    // once the broker is back, however soon, is queued for it.
    let persist = serve_support::persistent_conf(&d.dir);
    {
        let b = broker_on(&d.dir, mqtt_port, &persist);
        let (sub, _) = serve_support::subscribe_session(mqtt_port, "t-retry-sub", &d.topic, false);
        let _ = sub.disconnect();
        std::thread::sleep(Duration::from_millis(200));
        b.stop_gracefully();
    }
    let mut child = d.start();
    // 1,500 frames, one object in three slow: ≈ 4,000 transitions (a start and an end
    // each): 1,024 fit in the client's queue, the rest take the retry two looks of at most
    // 2,048 outbox entries
    let _s = d.feed(1500, 3900.0);
    assert!(
        log_text().contains("mqtt queue full"),
        "the client's queue never filled: {}",
        log_text()
    );
    let made = metric(http, "roadctx_events_published_total").unwrap() as usize;

    // the broker comes up; the daemon, still running, connects by itself
    let _broker = broker_on(&d.dir, mqtt_port, &persist);
    let (_sub, events_rx) =
        serve_support::subscribe_session(mqtt_port, "t-retry-sub", &d.topic, false);
    let mut got: BTreeSet<(String, String, String)> = BTreeSet::new();
    OutboxDaemon::receive(&events_rx, &mut got, |g| g.len() >= made);
    assert_eq!(
        got.len(),
        made,
        "{} of {made} transitions reached the subscriber without a restart; log: {}",
        got.len(),
        log_text()
    );
    assert!(
        log_text()
            .contains("kept in the outbox while the mqtt queue was full handed to the client"),
        "{}",
        log_text()
    );
    // every PUBACK came back: a clean stop leaves none of those in the outbox (the stop's
    // own last transitions, the held frame's ends, may still wait for theirs)
    let left = outbox_after_stop(&mut child, &db);
    let still: Vec<_> = got.intersection(&left).collect();
    assert!(
        still.is_empty(),
        "{} of {} received transitions still in the outbox after their PUBACK: {still:?}",
        still.len(),
        got.len()
    );
    eprintln!("outbox retry: {made} transitions made with no broker, all received once it came back, no restart");
    let _ = std::fs::remove_dir_all(&d.dir);
}
