//! The daemon's event path against a real mosquitto, through the library API with a small
//! evaluator defined here (the test's own, standing in for the rule runtime behind the
//! `Evaluator` trait): every transition arrives over MQTT exactly once, is stored, shows in
//! `/events`; a rule set that fails the checker is refused and the running one keeps going.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use roadctx::flow::rules::{CheckedSet, Evaluator, EvaluatorFactory, Event, Status};
use roadctx::record::Record;
use roadctx::runtime::event::{FieldValue, Fields};
use roadctx::serve::config::Config;
use roadctx::store::{Store, StoreConfig};
use serve_support::*;

/// `slow`: an object below 1 m/s starts an event, a changed speed while slow updates it,
/// 1 m/s or more ends it.
#[derive(Default)]
struct Slow {
    active: HashMap<String, (u32, f64)>,
    next: u32,
    generation: u32,
}

impl Evaluator for Slow {
    fn eval(&mut self, records: &[Record]) -> Vec<Event> {
        let mut out = Vec::new();
        for r in records {
            let v = r.speed_mps.unwrap_or(0.0);
            let ts_us = r.ts_utc().timestamp_micros();
            let mk = |id: u32, status| {
                let mut e = Event::new(
                    format!("slow-{}-{id}", self.generation),
                    "slow",
                    status,
                    ts_us,
                );
                e.objects = vec![r.object.clone()];
                e.fields = Fields(vec![("speed_mps".into(), FieldValue::Num(v))]);
                e
            };
            match self.active.get(&r.object).copied() {
                None if v < 1.0 => {
                    self.next += 1;
                    out.push(mk(self.next, Status::Start));
                    self.active.insert(r.object.clone(), (self.next, v));
                }
                Some((id, old)) if v < 1.0 && v != old => {
                    out.push(mk(id, Status::Update));
                    self.active.insert(r.object.clone(), (id, v));
                }
                Some((id, _)) if v >= 1.0 => {
                    out.push(mk(id, Status::End));
                    self.active.remove(&r.object);
                }
                _ => {}
            }
        }
        out
    }
    fn rule_count(&self) -> usize {
        1
    }
}

struct Factory(std::sync::atomic::AtomicU32);
impl EvaluatorFactory for Factory {
    fn build(&self, set: &CheckedSet) -> Result<Box<dyn Evaluator>, String> {
        assert!(set.rule_count() > 0);
        let generation = self.0.fetch_add(1, Ordering::Relaxed);
        Ok(Box::new(Slow {
            generation,
            ..Slow::default()
        }))
    }
}

fn send(port: u16, lines: &[String]) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.write_all((lines.join("\n") + "\n").as_bytes()).unwrap();
}

#[test]
fn each_transition_is_published_once_stored_and_listed() {
    let dir = tempdir("serve-events");
    let broker = broker(&dir);
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    let good = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("rules/congestion.rules"),
    )
    .unwrap();
    std::fs::write(rules.join("congestion.rules"), &good).unwrap();
    let (tcp, http) = (free_port(), free_port());
    let db = dir.join("db");
    let cfg = Config::parse(
        &format!(
            r#"
[store]
path = "{}"
batch_wait_ms = 20
[ingest]
tcp_bind = "127.0.0.1:{tcp}"
[http]
bind = "127.0.0.1:{http}"
[mqtt]
port = {}
client_id = "rsu-test-2"
events_topic = "rsu/2/events"
status_topic = "rsu/2/status"
[rules]
dir = "{}"
reload_poll_ms = 100
"#,
            db.display(),
            broker.port,
            rules.display()
        ),
        std::path::Path::new("test.toml"),
    )
    .unwrap();
    let (_sub, events) = subscribe(broker.port, "t-events", "rsu/2/events/#");
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let daemon = std::thread::spawn(move || {
        let f: Arc<dyn EvaluatorFactory> = Arc::new(Factory(0.into()));
        roadctx::serve::run(cfg, Some(f), s2, |_| {})
    });
    assert!(wait_until(20, || get(http, "/health").is_some_and(|(s, _)| s == 200)));
    assert!(wait_until(10, || metric(http, "roadctx_mqtt_connected") == Some(1.0)));

    // v1: 5, 0.5 (start), 0.4 (update), 0.4 (nothing), 0.3 (update), 5 (end), 0.2 (start),
    // 6 (end) -> 6 transitions; v2 never slow.
    let speeds = [5.0, 0.5, 0.4, 0.4, 0.3, 5.0, 0.2, 6.0];
    let mut lines = Vec::new();
    for (i, v) in speeds.iter().enumerate() {
        lines.push(rec(i as u32, "v1", *v, "rsu-2"));
        lines.push(rec(i as u32, "v2", 9.0, "rsu-2"));
    }
    // Sent in two connections, so the transitions span several batches.
    send(tcp, &lines[..7]);
    std::thread::sleep(Duration::from_millis(200));
    send(tcp, &lines[7..]);

    let mut got = Vec::new();
    while let Ok(m) = events.recv_timeout(Duration::from_secs(3)) {
        got.push(m);
    }
    let parsed: Vec<serde_json::Value> = got
        .iter()
        .map(|(t, p, _)| {
            assert_eq!(t, "rsu/2/events/slow");
            serde_json::from_str(p).unwrap()
        })
        .collect();
    let seq: Vec<(String, String, f64)> = parsed
        .iter()
        .map(|v| {
            (
                v["id"].as_str().unwrap().to_string(),
                v["status"].as_str().unwrap().to_string(),
                v["fields"]["speed_mps"].as_f64().unwrap(),
            )
        })
        .collect();
    let want = [
        ("slow-0-1", "start", 0.5),
        ("slow-0-1", "update", 0.4),
        ("slow-0-1", "update", 0.3),
        ("slow-0-1", "end", 5.0),
        ("slow-0-2", "start", 0.2),
        ("slow-0-2", "end", 6.0),
    ];
    let want: Vec<(String, String, f64)> = want
        .iter()
        .map(|(a, b, c)| (a.to_string(), b.to_string(), *c))
        .collect();
    assert_eq!(seq, want, "each transition exactly once, in order");
    assert_eq!(parsed[0]["ts"], "2026-01-15T08:00:01Z");
    let (_, body) = get(http, "/events?limit=2").unwrap();
    let recent: Vec<serde_json::Value> = serde_json::from_str(&body).unwrap();
    assert_eq!(recent.len(), 2);
    assert_eq!(recent[1]["status"], "end");
    assert_eq!(metric(http, "roadctx_events_published_total"), Some(6.0));
    assert!(metric(http, "roadctx_rule_latency_seconds_count").unwrap() >= 1.0);

    // A broken rule file: refused, the running set (generation 0) keeps evaluating.
    std::fs::write(rules.join("broken.rules"), "rule x { when o.sped > 3 }\n").unwrap();
    assert!(wait_until(10, || metric(
        http,
        "roadctx_rule_reloads_refused_total"
    ) == Some(1.0)));
    send(tcp, &[rec(20, "v3", 0.1, "rsu-2")]);
    let (_, p, _) = events.recv_timeout(Duration::from_secs(5)).unwrap();
    let v: serde_json::Value = serde_json::from_str(&p).unwrap();
    assert_eq!(v["id"], "slow-0-3", "old set kept running");
    // Fixed: the new set (generation 1) is swapped in.
    std::fs::remove_file(rules.join("broken.rules")).unwrap();
    assert!(wait_until(10, || metric(
        http,
        "roadctx_rule_reloads_total"
    ) == Some(2.0)));
    send(tcp, &[rec(21, "v4", 0.1, "rsu-2")]);
    let (_, p, _) = events.recv_timeout(Duration::from_secs(5)).unwrap();
    let v: serde_json::Value = serde_json::from_str(&p).unwrap();
    assert_eq!(v["id"], "slow-1-1", "new set swapped in");

    stop.store(true, Ordering::Relaxed);
    let summary = daemon.join().unwrap().unwrap();
    assert_eq!(summary.events, 8);
    assert_eq!(summary.accepted, 18);
    let store = Store::open(&db, &StoreConfig::default()).unwrap();
    let stored = store.events_between(i64::MIN, i64::MAX).unwrap();
    let by_id: BTreeMap<String, serde_json::Value> = stored
        .iter()
        .map(|(id, _, b)| (id.clone(), serde_json::from_slice(b).unwrap()))
        .collect();
    assert_eq!(by_id.len(), 4, "{by_id:?}");
    assert_eq!(by_id["slow-0-1"]["status"], "end");
    assert_eq!(by_id["slow-1-1"]["status"], "start");
    let _ = std::fs::remove_dir_all(&dir);
}
