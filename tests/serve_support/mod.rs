//! Helpers of the `serve_*` tests: a real mosquitto broker on a free loopback port, a
//! subscriber, HTTP GETs, temporary folders.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use rumqttc::{Client, Event, MqttOptions, Packet, QoS};

pub const MOSQUITTO: &str = "/usr/sbin/mosquitto";

/// A free loopback port (bound, then released).
pub fn free_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

#[path = "../scratch/mod.rs"]
mod scratch;
pub use scratch::Scratch;

/// An empty scratch folder `roadctx-<name>-<pid>`, removed when the test passes.
pub fn tempdir(name: &str) -> Scratch {
    Scratch::new(name)
}

/// A mosquitto broker, killed on drop.
pub struct Broker {
    child: Child,
    pub port: u16,
}

impl Broker {
    /// Stops the broker with SIGTERM, so that with `persistence true` it writes its sessions
    /// (and the messages queued for them) to disk first.
    pub fn stop_gracefully(mut self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Broker configuration lines keeping sessions across restarts in a folder under `dir`
/// (open to all: mosquitto started as root runs as the `mosquitto` user).
pub fn persistent_conf(dir: &Path) -> String {
    use std::os::unix::fs::PermissionsExt;
    let data = dir.join("mosquitto-data");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::set_permissions(&data, std::fs::Permissions::from_mode(0o777)).unwrap();
    format!(
        "persistence true\npersistence_location {}/\nmax_queued_messages 0\n",
        data.display()
    )
}

impl Drop for Broker {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts mosquitto (always `Some`; a missing mosquitto fails the test).
pub fn broker(dir: &Path) -> Broker {
    broker_with(dir, "")
}

/// [`broker`] with extra lines for its configuration file.
pub fn broker_with(dir: &Path, extra_conf: &str) -> Broker {
    broker_on(dir, free_port(), extra_conf)
}

/// [`broker_with`] on a given port (e.g. one a daemon was already told to use).
pub fn broker_on(dir: &Path, port: u16, extra_conf: &str) -> Broker {
    // A test that needs the broker fails without it (scripts/test.sh installs it).
    assert!(
        Path::new(MOSQUITTO).exists(),
        "mosquitto is not installed (apt-get install mosquitto; scripts/test.sh installs it)"
    );
    let conf = dir.join("mosquitto.conf");
    std::fs::write(
        &conf,
        format!("listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n{extra_conf}"),
    )
    .unwrap();
    let child = Command::new(MOSQUITTO)
        .arg("-c")
        .arg(&conf)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "mosquitto did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Broker { child, port }
}

/// Subscribes to `filter` and returns (topic, payload, retain) of every message received.
pub fn subscribe(port: u16, id: &str, filter: &str) -> (Client, Receiver<(String, String, bool)>) {
    subscribe_session(port, id, filter, true)
}

/// [`subscribe`] on a clean or a persistent (`clean: false`) session: a persistent
/// subscriber gets what the broker queued for it while it was away.
pub fn subscribe_session(
    port: u16,
    id: &str,
    filter: &str,
    clean: bool,
) -> (Client, Receiver<(String, String, bool)>) {
    let mut o = MqttOptions::new(id, "127.0.0.1", port);
    o.set_keep_alive(Duration::from_secs(5));
    o.set_clean_session(clean);
    o.set_max_packet_size(1 << 20, 1 << 20);
    let (c, mut conn) = Client::new(o, 100);
    let (tx, rx) = mpsc::channel();
    let (ready_tx, ready_rx) = mpsc::channel();
    let c2 = c.clone();
    let filter = filter.to_string();
    std::thread::spawn(move || {
        // a connection error before the subscription is acknowledged (the broker's listener
        // just opened, a port raced) is retried: the next poll reconnects; after it, an
        // error ends the subscriber
        let (mut ready, mut retries) = (false, 0);
        for ev in conn.iter() {
            match ev {
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    c2.subscribe(filter.clone(), QoS::AtLeastOnce).unwrap();
                }
                Ok(Event::Incoming(Packet::SubAck(_))) => {
                    ready = true;
                    let _ = ready_tx.send(());
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    let s = String::from_utf8_lossy(&p.payload).into_owned();
                    if tx.send((p.topic.clone(), s, p.retain)).is_err() {
                        return;
                    }
                }
                Ok(_) => {}
                Err(_) if !ready && retries < 50 => {
                    retries += 1;
                    std::thread::sleep(Duration::from_millis(100));
                }
                Err(_) => return,
            }
        }
    });
    ready_rx
        .recv_timeout(Duration::from_secs(10))
        .expect("subscription not acknowledged");
    (c, rx)
}

/// A publisher client (its connection driven on a thread).
pub fn publisher(port: u16, id: &str) -> Client {
    publisher_sized(port, id, 10 * 1024)
}

/// [`publisher`] that may send packets of up to `max_bytes`.
pub fn publisher_sized(port: u16, id: &str, max_bytes: usize) -> Client {
    let mut o = MqttOptions::new(id, "127.0.0.1", port);
    o.set_keep_alive(Duration::from_secs(5));
    o.set_max_packet_size(max_bytes, max_bytes);
    let (c, mut conn) = Client::new(o, 100);
    std::thread::spawn(move || {
        for ev in conn.iter() {
            if ev.is_err() {
                return;
            }
        }
    });
    c
}

/// `GET path` on 127.0.0.1:port; (status, body).
pub fn get(port: u16, path: &str) -> Option<(u16, String)> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    let status = out.get(9..12)?.parse().ok()?;
    let body = out.split_once("\r\n\r\n")?.1.to_string();
    Some((status, body))
}

/// The value of a metric line `name value` from `/metrics`.
pub fn metric(port: u16, name: &str) -> Option<f64> {
    let (_, body) = get(port, "/metrics")?;
    body.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
}

/// Polls `f` until it holds or `secs` pass.
pub fn wait_until(secs: u64, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(secs) {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// A context record line.
pub fn rec(sec: u32, object: &str, speed: f64, source: &str) -> String {
    format!(
        r#"{{"ts":"2026-01-15T08:{:02}:{:02}.000Z","object":"{object}","class":"car","lat":48.1375,"lon":11.5755,"speed_mps":{speed},"source":"{source}"}}"#,
        sec / 60,
        sec % 60
    )
}

/// Every record line in the store (read back by `roadctx query`, which must open it), with how
/// often it is there.
pub fn store_lines(db: &Path) -> std::collections::BTreeMap<String, usize> {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["query", "--format", "json", "--db"])
        .arg(db)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "store `{}` does not open: {}",
        db.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let mut lines = std::collections::BTreeMap::new();
    for l in String::from_utf8(out.stdout).unwrap().lines() {
        *lines.entry(l.to_string()).or_insert(0) += 1;
    }
    lines
}

/// A small deterministic generator (xorshift64*), so a failing run can be repeated.
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    pub fn range(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next() % (hi - lo)
    }
}

/// Stops a daemon with SIGTERM and checks that it exits cleanly (its store flushed).
pub fn stop(child: &mut Child) {
    Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(
        child.wait().unwrap().success(),
        "the daemon did not exit cleanly on SIGTERM"
    );
}

/// A site file (two lanes running north, one zone over them) around 48.1375 N, 11.5755 E.
pub const SITE: &str = r#"{"type":"FeatureCollection","features":[
{"type":"Feature","properties":{"id":"L0","width_m":3.5},"geometry":{"type":"LineString","coordinates":[[11.5755,48.1370],[11.5755,48.1390]]}},
{"type":"Feature","properties":{"id":"L1","width_m":3.5},"geometry":{"type":"LineString","coordinates":[[11.57555,48.1370],[11.57555,48.1390]]}},
{"type":"Feature","properties":{"name":"crossing"},"geometry":{"type":"Polygon","coordinates":[[[11.5754,48.1378],[11.5757,48.1378],[11.5757,48.1380],[11.5754,48.1380],[11.5754,48.1378]]]}}]}"#;

/// A daemon started from the binary without MQTT: a rules folder holding `rules` (one file,
/// `api.rules`, next to the site file [`SITE`] as `site.geojson`), store `DIR/db`, the TCP
/// feed and HTTP on free ports; returns it once `/health` says a rule set is loaded, with the
/// TCP and HTTP ports. The daemon is killed when the guard drops (a failing test leaves none).
pub fn api_daemon(dir: &Path, rules: &str) -> (Daemon, u16, u16) {
    api_daemon_with(dir, rules, "")
}

/// [`api_daemon`] with more lines in its `[http]` section; `/health` is asked without a
/// token.
pub fn api_daemon_with(dir: &Path, rules: &str, http_lines: &str) -> (Daemon, u16, u16) {
    let rules_dir = dir.join("rules");
    std::fs::create_dir_all(&rules_dir).unwrap();
    std::fs::write(rules_dir.join("site.geojson"), SITE).unwrap();
    std::fs::write(rules_dir.join("api.rules"), rules).unwrap();
    let (tcp, http) = (free_port(), free_port());
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n{http_lines}[rules]\ndir = \"{}\"\n",
        dir.join("db").display(),
        rules_dir.display()
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let log = std::fs::File::create(dir.join("serve.log")).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&cfg_path)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let daemon = Daemon(child);
    assert!(
        wait_until(30, || get(http, "/health")
            .is_some_and(|(s, b)| s == 200 && b.contains("\"rules_loaded\":1"))),
        "the daemon did not start: {}",
        std::fs::read_to_string(dir.join("serve.log")).unwrap_or_default()
    );
    (daemon, tcp, http)
}

/// A daemon process, killed on drop unless it has exited.
pub struct Daemon(pub Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Sends `body` (record lines) over TCP with acks on and waits for the ack of its last line.
pub fn send_with_acks(port: u16, body: &str) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    let all = format!("{{\"acks\":true}}\n{body}");
    s.write_all(all.as_bytes()).unwrap();
    s.shutdown(std::net::Shutdown::Write).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let mut back = String::new();
    s.read_to_string(&mut back).unwrap();
    let last: serde_json::Value = serde_json::from_str(back.lines().last().unwrap()).unwrap();
    assert_eq!(
        last["ack"].as_u64(),
        Some(all.lines().count() as u64),
        "{back}"
    );
}

/// `GET path` on 127.0.0.1:port; (status, headers, body).
pub fn get_full(port: u16, path: &str) -> (u16, String, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let status = out[9..12].parse().unwrap();
    let (head, body) = out.split_once("\r\n\r\n").unwrap();
    (status, head.to_string(), body.to_string())
}

pub fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `ca.pem`, `server.pem`, `server.key` (for IP 127.0.0.1) and an unrelated `other-ca.pem`.
pub fn certificates(dir: &Path) {
    let days = "2";
    openssl(
        dir,
        &[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            days,
            "-subj",
            "/CN=roadctx test CA",
        ],
    );
    openssl(
        dir,
        &[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "other-ca.key",
            "-out",
            "other-ca.pem",
            "-days",
            days,
            "-subj",
            "/CN=another CA",
        ],
    );
    openssl(
        dir,
        &[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "server.key",
            "-out",
            "server.csr",
            "-subj",
            "/CN=127.0.0.1",
        ],
    );
    std::fs::write(
        dir.join("ext.cnf"),
        "subjectAltName = IP:127.0.0.1\nbasicConstraints = CA:FALSE\nkeyUsage = digitalSignature, keyEncipherment\nextendedKeyUsage = serverAuth\n",
    )
    .unwrap();
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            "server.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "server.pem",
            "-days",
            days,
            "-extfile",
            "ext.cnf",
        ],
    );
    // mosquitto started as root reads its files as the `mosquitto` user
    use std::os::unix::fs::PermissionsExt;
    for f in ["ca.pem", "server.pem", "server.key"] {
        std::fs::set_permissions(dir.join(f), std::fs::Permissions::from_mode(0o644)).unwrap();
    }
}
