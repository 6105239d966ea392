//! `roadctx serve` against hostile or broken clients, from the outside (a daemon process,
//! clients on sockets): none of them locks the feeds or the HTTP endpoint for the others.
//!
//! - `silent_tcp_connections_are_closed_and_a_sender_gets_in`: connections that send nothing
//!   fill `max_connections`; they are closed after `idle_timeout_s` and a real sender's
//!   records are then stored.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serve_support::{free_port, metric, rec, store_lines, tempdir, wait_until};

/// The daemon, killed when dropped (so a failing assertion leaves no process behind).
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

struct Daemon {
    guard: Guard,
    log: PathBuf,
    db: PathBuf,
    tcp: u16,
    http: u16,
}

impl Daemon {
    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGTERM; the daemon must exit 0.
    fn term(mut self) {
        Command::new("kill")
            .arg("-TERM")
            .arg(self.guard.0.id().to_string())
            .status()
            .unwrap();
        let st = self.guard.0.wait().unwrap();
        assert!(st.success(), "exit {st:?}: {}", self.log_text());
    }
}

/// Starts a daemon with a TCP feed, HTTP and `extra` lines appended to the config (which
/// may add sections); waits until `/metrics` answers.
fn daemon(dir: &Path, ingest: &str, extra: &str) -> Daemon {
    let (tcp, http) = (free_port(), free_port());
    let db = dir.join("db");
    let cfg = dir.join("roadctx.toml");
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n{ingest}\n[http]\nbind = \"127.0.0.1:{http}\"\n{extra}\n",
            db.display()
        ),
    )
    .unwrap();
    let log = dir.join("serve.log");
    let err = std::fs::File::create(&log).unwrap();
    let guard = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .map(Guard)
        .unwrap();
    let d = Daemon {
        guard,
        log,
        db,
        tcp,
        http,
    };
    assert!(
        wait_until(30, || metric(d.http, "roadctx_uptime_seconds").is_some()),
        "daemon did not start: {}",
        d.log_text()
    );
    d
}

/// Sends `lines` with acks on one connection and returns what the daemon wrote back.
fn send_acked(port: u16, lines: &[String]) -> Vec<serde_json::Value> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    let mut body = String::from("{\"acks\":true}\n");
    for l in lines {
        body.push_str(l);
        body.push('\n');
    }
    s.write_all(body.as_bytes()).unwrap();
    s.shutdown(Shutdown::Write).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn silent_tcp_connections_are_closed_and_a_sender_gets_in() {
    let dir = tempdir("hostile-idle");
    let d = daemon(&dir, "max_connections = 4\nidle_timeout_s = 1", "");
    // four connections that never send a byte hold every slot
    let mut silent: Vec<TcpStream> = (0..4)
        .map(|_| TcpStream::connect(("127.0.0.1", d.tcp)).unwrap())
        .collect();
    // the fifth is refused while they are open (the daemon closes it at once)
    assert!(wait_until(10, || {
        let mut extra = TcpStream::connect(("127.0.0.1", d.tcp)).unwrap();
        extra
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let _ = extra.read(&mut [0u8; 16]);
        metric(d.http, "roadctx_tcp_connections_refused_total").is_some_and(|n| n >= 1.0)
    }));
    // each silent connection is closed by the daemon (end of stream, not a timeout here)
    for s in &mut silent {
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let n = s.read(&mut [0u8; 16]).unwrap();
        assert_eq!(n, 0, "a silent connection got data");
    }
    assert!(wait_until(10, || metric(
        d.http,
        "roadctx_tcp_connections_idle_closed_total"
    )
    .is_some_and(|n| n >= 4.0)));
    // a real sender now gets in and its records are stored
    let lines: Vec<String> = (0..3).map(|i| rec(i, "v1", 5.0, "rsu-a")).collect();
    let back = send_acked(d.tcp, &lines);
    assert_eq!(
        back.last().and_then(|v| v["ack"].as_u64()),
        Some(4),
        "{back:?}; log: {}",
        d.log_text()
    );
    assert!(d.log_text().contains("no complete line for 1 s"));
    let db = d.db.clone();
    d.term();
    let stored = store_lines(&db);
    assert!(lines.iter().all(|l| stored.contains_key(l)), "{stored:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Sends `req` as it is and reads the whole answer (the daemon closes the connection).
fn http_raw(port: u16, req: &str) -> String {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(req.as_bytes()).unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

#[test]
fn slow_and_idle_http_clients_do_not_hold_health() {
    let dir = tempdir("hostile-http");
    let d = daemon(&dir, "", "");
    // twenty connections that never send a byte
    let idle: Vec<TcpStream> = (0..20)
        .map(|_| TcpStream::connect(("127.0.0.1", d.http)).unwrap())
        .collect();
    // and one that sends its request a byte every 1.5 s
    let mut slow = TcpStream::connect(("127.0.0.1", d.http)).unwrap();
    let dripper = std::thread::spawn(move || {
        for b in b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n" {
            if slow.write_all(&[*b]).is_err() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(1500));
        }
        false
    });
    // meanwhile /health answers every time (a client waits at most 5 s for it)
    for _ in 0..5 {
        let out = http_raw(d.http, "GET /health HTTP/1.1\r\nHost: x\r\n\r\n");
        assert!(out.starts_with("HTTP/1.1 200 OK\r\n"), "{out:?}");
        assert!(out.contains("\"status\":\"ok\""), "{out}");
        std::thread::sleep(Duration::from_millis(300));
    }
    // HEAD: the same headers, no body
    let out = http_raw(d.http, "HEAD /health HTTP/1.1\r\nHost: x\r\n\r\n");
    assert!(out.starts_with("HTTP/1.1 200 OK\r\n"), "{out:?}");
    assert!(out.ends_with("\r\n\r\n"), "a body after HEAD: {out:?}");
    // the slow client is cut off before it finishes its request: it had 5 s in all
    assert!(dripper.join().unwrap(), "the slow request was served");
    for mut s in idle {
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        assert_eq!(s.read(&mut [0u8; 16]).unwrap_or(0), 0);
    }
    d.term();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_oversized_mqtt_message_is_dropped_and_the_feed_goes_on() {
    let dir = tempdir("hostile-mqtt");
    let broker = serve_support::broker(&dir);
    // 1,000-byte records, 5 per frame: messages over 64 KiB are refused
    let d = daemon(
        &dir,
        "max_record_bytes = 1000\nmax_objects_per_frame = 5",
        &format!(
            "[mqtt]\nport = {}\nclient_id = \"rsu-oversized\"\nrecords_topic = \"rsu/o/records\"\nevents_topic = \"rsu/o/events\"\nstatus_topic = \"rsu/o/status\"\n",
            broker.port
        ),
    );
    assert!(wait_until(30, || metric(d.http, "roadctx_mqtt_connected") == Some(1.0)));
    let pubc = serve_support::publisher_sized(broker.port, "t-oversized", 1 << 20);
    let big = "x".repeat(100 * 1024);
    pubc.publish("rsu/o/records", rumqttc::QoS::AtLeastOnce, false, big)
        .unwrap();
    let frames: Vec<String> = (0..3u32)
        .map(|m| {
            (0..5)
                .map(|k| rec(10 + m, &format!("m{k}"), 1.0, "rsu-b"))
                .collect::<Vec<_>>()
                .join("\n")
        })
        .collect();
    for f in &frames {
        pubc.publish("rsu/o/records", rumqttc::QoS::AtLeastOnce, false, f.clone())
            .unwrap();
    }
    assert!(
        wait_until(30, || metric(d.http, "roadctx_records_accepted_total")
            == Some(15.0)),
        "the valid messages after the oversized one were not stored; log: {}",
        d.log_text()
    );
    assert_eq!(
        metric(d.http, "roadctx_mqtt_messages_oversized_total"),
        Some(1.0)
    );
    assert_eq!(metric(d.http, "roadctx_mqtt_connected"), Some(1.0));
    assert!(
        d.log_text().contains("message of 102400 bytes dropped"),
        "{}",
        d.log_text()
    );
    let db = d.db.clone();
    d.term();
    let stored = store_lines(&db);
    assert_eq!(stored.len(), 15, "{stored:?}");
    drop(broker);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The rejections (line, error) among what the daemon wrote back.
fn rejections(back: &[serde_json::Value]) -> Vec<(u64, String)> {
    back.iter()
        .filter_map(|v| Some((v["rejected"].as_u64()?, v["error"].as_str()?.to_string())))
        .collect()
}

#[test]
fn sources_are_bounded_and_a_frame_is_counted_across_connections() {
    let dir = tempdir("hostile-sources");
    let d = daemon(&dir, "max_sources = 3\nmax_objects_per_frame = 5", "");
    // five units, one record each: the fourth and fifth are refused, and the sender is told
    let lines: Vec<String> = (0..5)
        .map(|u| rec(u, "v1", 5.0, &format!("rsu-{u}")))
        .collect();
    let back = send_acked(d.tcp, &lines);
    let rej = rejections(&back);
    assert_eq!(
        rej.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![5, 6],
        "{back:?}"
    );
    assert!(rej[0].1.contains("source `rsu-3` is new"), "{rej:?}");
    assert!(rej[0].1.contains("max_sources"), "{rej:?}");
    assert_eq!(
        metric(d.http, "roadctx_records_rejected_sources_total"),
        Some(2.0)
    );
    // a known unit goes on
    let back = send_acked(d.tcp, &[rec(9, "v1", 5.0, "rsu-0")]);
    assert!(rejections(&back).is_empty(), "{back:?}");
    // three connections, four objects each, one unit and one instant: one frame of 12
    // objects where 5 are allowed
    let mut refused = 0;
    for c in 0..3 {
        let frame: Vec<String> = (0..4)
            .map(|k| rec(100, &format!("c{c}-{k}"), 5.0, "rsu-1"))
            .collect();
        let back = send_acked(d.tcp, &frame);
        for (_, e) in rejections(&back) {
            assert!(e.contains("more than 5 objects"), "{e}");
            refused += 1;
        }
    }
    assert_eq!(refused, 7);
    // sending a taken line again is no new object
    let back = send_acked(d.tcp, &[rec(100, "c0-0", 5.0, "rsu-1")]);
    assert!(rejections(&back).is_empty(), "{back:?}");
    let db = d.db.clone();
    d.term();
    let stored = store_lines(&db);
    let frame = stored.keys().filter(|l| l.contains("08:01:40")).count();
    assert_eq!(frame, 5, "{stored:?}");
    assert_eq!(stored.len(), 3 + 1 + 5, "{stored:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_rule_over_its_budget_is_suspended_and_health_says_so() {
    let dir = tempdir("hostile-budget");
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    std::fs::write(
        rules.join("pairs.rules"),
        "rule crowd {\n  match {a, b}: object(vehicle)\n  when count(x: object(vehicle) where x != b) > 1000000\n  emit crowd { a: a.object, b: b.object }\n}\n\
         rule fast {\n  match o: object(vehicle)\n  when o.speed_mps > 20 m/s\n  emit fast { object: o.object }\n}\n",
    )
    .unwrap();
    let d = daemon(
        &dir,
        "",
        &format!(
            "[rules]\ndir = \"{}\"\neval_budget_steps = 1000\n",
            rules.display()
        ),
    );
    assert_eq!(metric(d.http, "roadctx_rules_suspended"), Some(0.0));
    // One frame of 60 vehicles: the pair rule tries 1,770 pairs, over its budget of 1,000.
    let lines: Vec<String> = (0..60)
        .map(|i| rec(1, &format!("v{i}"), 25.0, "rsu-1"))
        .collect();
    let acks = send_acked(d.tcp, &lines);
    assert!(!acks.is_empty(), "no acknowledgement: {}", d.log_text());
    // A second frame closes the first (the frame is evaluated once the next one begins).
    let next: Vec<String> = (0..2)
        .map(|i| rec(2, &format!("v{i}"), 25.0, "rsu-1"))
        .collect();
    send_acked(d.tcp, &next);
    assert!(
        wait_until(30, || metric(d.http, "roadctx_rules_suspended")
            == Some(1.0)),
        "{}",
        d.log_text()
    );
    let (code, body) = serve_support::get(d.http, "/health").unwrap();
    assert_eq!(code, 503, "{body}");
    assert!(body.contains("\"degraded\""), "{body}");
    assert!(body.contains("rule suspended"), "{body}");
    assert!(body.contains("crowd"), "{body}");
    assert!(d.log_text().contains("crowd"), "{}", d.log_text());
    // The cheap rule of the same set still ran on the frame (its events are listed once the
    // worker has handed them on, which may come just after the suspension is counted).
    let listed = || serve_support::get(d.http, "/events").map_or(String::new(), |r| r.1);
    assert!(
        wait_until(30, || listed().contains("\"fast\"")),
        "{}",
        listed()
    );
    d.term();
}
