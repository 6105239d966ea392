//! TCP ingest acknowledgements of `roadctx serve` (`{"acks":true}`), from the outside: a real
//! daemon process, a sender on a socket.
//!
//! - `acks_cover_every_line`: rejections are reported with their line, blank and control
//!   lines count, the last ack covers the whole connection, then the daemon closes it.
//! - `a_sender_that_never_reads_is_not_blocked`: ingest goes on while nothing is read, and
//!   every rejection is either reported or counted in `unreported_rejections`.
//! - `a_sender_that_never_asks_gets_nothing`: no bytes come back without the control line.
//! - `acked_lines_survive_sigkill`: a sender resends after its last ack while the daemon is
//!   SIGKILLed and restarted (`ROADCTX_CRASH_KILLS`, default 5; seed `ROADCTX_CRASH_SEED`);
//!   after every kill each acked record is in the store exactly once, and at the end every
//!   record is there exactly once.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::BTreeSet;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serve_support::{free_port, metric, store_lines, tempdir, wait_until, Rng};

/// The daemon, killed when dropped (so a failing assertion leaves no process behind).
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

struct Daemon {
    cfg: PathBuf,
    log: PathBuf,
    db: PathBuf,
    tcp: u16,
    http: u16,
}

fn daemon(dir: &Path) -> Daemon {
    let (tcp, http) = (free_port(), free_port());
    let db = dir.join("db");
    let cfg = dir.join("roadctx.toml");
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\nbatch_max = 24\nbatch_wait_ms = 30\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n",
            db.display()
        ),
    )
    .unwrap();
    Daemon {
        cfg,
        log: dir.join("serve.log"),
        db,
        tcp,
        http,
    }
}

fn start(d: &Daemon) -> Guard {
    let err = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&d.log)
        .unwrap();
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--config"])
        .arg(&d.cfg)
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .map(Guard)
        .unwrap()
}

fn started(d: &Daemon) -> Guard {
    let g = start(d);
    assert!(
        wait_until(30, || metric(d.http, "roadctx_records_accepted_total")
            .is_some()),
        "daemon did not start; log: {}",
        std::fs::read_to_string(&d.log).unwrap_or_default()
    );
    g
}

fn term(mut g: Guard) {
    Command::new("kill")
        .arg("-TERM")
        .arg(g.0.id().to_string())
        .status()
        .unwrap();
    assert!(g.0.wait().unwrap().success(), "SIGTERM did not exit 0");
}

/// Record `i`; every object once.
fn record(i: usize) -> String {
    let t = i as u64 * 25;
    format!(
        r#"{{"ts":"2026-01-15T{:02}:{:02}:{:02}.{:03}Z","object":"a{i}","class":"car","lat":48.1375,"lon":11.5755,"speed_mps":8.0,"source":"rsu-a"}}"#,
        8 + t / 3_600_000,
        t / 60_000 % 60,
        t / 1000 % 60,
        t % 1000,
    )
}

/// Splits what arrives on a socket into lines.
#[derive(Default)]
struct Lines(Vec<u8>);

impl Lines {
    fn feed(&mut self, data: &[u8]) -> Vec<serde_json::Value> {
        self.0.extend_from_slice(data);
        let mut out = Vec::new();
        while let Some(i) = self.0.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = self.0.drain(..=i).collect();
            let v: serde_json::Value = serde_json::from_slice(&line)
                .unwrap_or_else(|e| panic!("not JSON from the daemon: {e}: {line:?}"));
            out.push(v);
        }
        out
    }
}

/// Reads until the daemon closes the connection.
fn read_to_close(s: &mut TcpStream) -> Vec<serde_json::Value> {
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let mut l = Lines::default();
    let v = l.feed(&all);
    assert!(l.0.is_empty(), "a partial line at the end: {:?}", l.0);
    v
}

#[test]
fn acks_cover_every_line() {
    let dir = tempdir("tcp-acks");
    let d = daemon(&dir);
    let g = started(&d);
    let mut s = TcpStream::connect(("127.0.0.1", d.tcp)).unwrap();
    // line 1: the control line; 2, 3: records; 4: blank; 5: bad; 6: record; 7: bad type
    let body = format!(
        "{{\"acks\":true}}\n{}\n{}\n\nnot json\n{}\n{}\n",
        record(0),
        record(1),
        record(2),
        record(3).replace("\"lat\":48.1375", "\"lat\":\"north\"")
    );
    s.write_all(body.as_bytes()).unwrap();
    s.shutdown(Shutdown::Write).unwrap();
    let got = read_to_close(&mut s);
    let rejected: Vec<u64> = got.iter().filter_map(|v| v["rejected"].as_u64()).collect();
    assert_eq!(rejected, vec![5, 7], "{got:?}");
    for v in got.iter().filter(|v| v.get("rejected").is_some()) {
        assert!(
            v["error"].as_str().is_some_and(|e| !e.is_empty()),
            "a rejection without its reason: {v}"
        );
    }
    let acks: Vec<u64> = got.iter().filter_map(|v| v["ack"].as_u64()).collect();
    assert_eq!(acks.last(), Some(&7), "{got:?}");
    assert!(
        acks.windows(2).all(|w| w[0] < w[1]),
        "acks go back: {acks:?}"
    );
    // a rejection comes before the ack that covers it
    let pos = |f: &dyn Fn(&serde_json::Value) -> bool| got.iter().position(f).unwrap();
    assert!(
        pos(&|v| v["rejected"] == 7) < pos(&|v| v["ack"].as_u64().is_some_and(|a| a >= 7)),
        "{got:?}"
    );
    term(g);
    let lines = store_lines(&d.db);
    let want: BTreeSet<String> = [record(0), record(1), record(2)].into_iter().collect();
    assert_eq!(lines.keys().cloned().collect::<BTreeSet<_>>(), want);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sender_that_never_asks_gets_nothing() {
    let dir = tempdir("tcp-noacks");
    let d = daemon(&dir);
    let g = started(&d);
    let mut s = TcpStream::connect(("127.0.0.1", d.tcp)).unwrap();
    let body: String = (0..50).map(|i| record(i) + "\nbad\n").collect();
    s.write_all(body.as_bytes()).unwrap();
    s.shutdown(Shutdown::Write).unwrap();
    let mut back = Vec::new();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    s.read_to_end(&mut back).unwrap();
    assert!(
        back.is_empty(),
        "bytes to a sender that did not ask: {back:?}"
    );
    assert!(wait_until(30, || metric(
        d.http,
        "roadctx_records_accepted_total"
    ) == Some(50.0)));
    term(g);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sender_that_never_reads_is_not_blocked() {
    let dir = tempdir("tcp-noread");
    let d = daemon(&dir);
    let g = started(&d);
    let mut s = TcpStream::connect(("127.0.0.1", d.tcp)).unwrap();
    let (good, bad_per_good) = (20_000usize, 3usize);
    let mut body = String::from("{\"acks\":true}\n");
    for i in 0..good {
        body.push_str(&record(i));
        body.push('\n');
        for _ in 0..bad_per_good {
            body.push_str("{\"ts\":\"never\"}\n");
        }
    }
    let lines_sent = 1 + good * (1 + bad_per_good);
    s.write_all(body.as_bytes()).unwrap();
    // nothing read yet: every record must still be accepted
    assert!(
        wait_until(120, || metric(d.http, "roadctx_records_accepted_total")
            == Some(good as f64)),
        "ingest stalled behind a sender that does not read: {:?} accepted; log: {}",
        metric(d.http, "roadctx_records_accepted_total"),
        std::fs::read_to_string(&d.log).unwrap_or_default()
    );
    s.shutdown(Shutdown::Write).unwrap();
    let got = read_to_close(&mut s);
    let reported = got.iter().filter(|v| v.get("rejected").is_some()).count() as u64;
    let unreported: u64 = got
        .iter()
        .filter_map(|v| v["unreported_rejections"].as_u64())
        .sum();
    assert_eq!(reported + unreported, (good * bad_per_good) as u64);
    assert_eq!(
        got.last().and_then(|v| v["ack"].as_u64()),
        Some(lines_sent as u64),
        "the last line is not the final ack"
    );
    eprintln!(
        "sender that never read: {reported} rejections reported, {unreported} only counted, final ack {lines_sent}"
    );
    term(g);
    let _ = std::fs::remove_dir_all(&dir);
}

fn kills() -> u64 {
    std::env::var("ROADCTX_CRASH_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
}

/// What the sender knows.
#[derive(Default)]
struct Sent {
    /// Records (by index) covered by an ack.
    acked: BTreeSet<usize>,
    /// Connections made.
    connections: u64,
    /// Problems seen by the sender (asserted by the main thread).
    violations: Vec<String>,
    /// The final ack covered the whole last connection.
    finished: bool,
}

/// One connection: sends records from `from`, a bad line after every 25th record, reading
/// acks as they come; returns when the connection breaks or everything is acked.
fn send_connection(port: u16, from: usize, total: usize, st: &Mutex<Sent>) -> bool {
    let Ok(mut s) = TcpStream::connect(("127.0.0.1", port)) else {
        return false;
    };
    st.lock().unwrap().connections += 1;
    s.set_read_timeout(Some(Duration::from_millis(1))).unwrap();
    // line → record index, for this connection's lines (line 1 is the control line)
    let mut line_rec: Vec<Option<usize>> = vec![None];
    let mut bad: BTreeSet<u64> = BTreeSet::new();
    let mut reported: BTreeSet<u64> = BTreeSet::new();
    let mut acked_line = 0u64;
    let mut reader = Lines::default();
    let mut buf = [0u8; 4096];
    let mut next = from;
    let mut shut = false;
    if s.write_all(b"{\"acks\":true}\n").is_err() {
        return false;
    }
    loop {
        if next < total {
            let mut chunk = String::new();
            for _ in 0..4 {
                if next >= total {
                    break;
                }
                chunk.push_str(&record(next));
                chunk.push('\n');
                line_rec.push(Some(next));
                if next % 25 == 24 {
                    chunk.push_str("{\"object\":\"no time\"}\n");
                    line_rec.push(None);
                    bad.insert(line_rec.len() as u64);
                }
                next += 1;
            }
            if s.write_all(chunk.as_bytes()).is_err() {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        } else if !shut {
            if s.shutdown(Shutdown::Write).is_err() {
                return false;
            }
            s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
            shut = true;
        }
        loop {
            match s.read(&mut buf) {
                Ok(0) => {
                    // closed by the daemon: after a clean end, the last ack covers everything
                    let done = shut && acked_line == line_rec.len() as u64;
                    st.lock().unwrap().finished = done;
                    return done;
                }
                Ok(n) => {
                    for v in reader.feed(&buf[..n]) {
                        let mut g = st.lock().unwrap();
                        if let Some(l) = v["rejected"].as_u64() {
                            if !bad.contains(&l) {
                                g.violations.push(format!("line {l} rejected: {v}"));
                            }
                            reported.insert(l);
                        } else if let Some(a) = v["ack"].as_u64() {
                            if a < acked_line || a > line_rec.len() as u64 {
                                g.violations.push(format!(
                                    "ack {a} after {acked_line}, sent {}",
                                    line_rec.len()
                                ));
                                continue;
                            }
                            if let Some(l) = bad.range(..=a).find(|l| !reported.contains(l)) {
                                g.violations
                                    .push(format!("ack {a} covers bad line {l}, never reported"));
                            }
                            for r in line_rec[acked_line as usize..a as usize].iter().flatten() {
                                g.acked.insert(*r);
                            }
                            acked_line = a;
                        } else {
                            g.violations.push(format!("unexpected line {v}"));
                        }
                    }
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => break,
                Err(_) => return false,
            }
        }
    }
}

#[test]
fn acked_lines_survive_sigkill() {
    let dir = tempdir("tcp-acks-crash");
    let d = daemon(&dir);
    let kills = kills();
    let seed = std::env::var("ROADCTX_CRASH_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0xacc5_u64);
    let mut rng = Rng(seed | 1);
    let total = 600 * kills as usize;
    let st = Arc::new(Mutex::new(Sent::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let mut child = started(&d);
    let sender = {
        let (st, stop, port) = (st.clone(), stop.clone(), d.tcp);
        std::thread::spawn(move || {
            let t0 = Instant::now();
            while !stop.load(Ordering::Relaxed) && t0.elapsed() < Duration::from_secs(300) {
                // send again everything after the last ack: acked records are durable
                let from = {
                    let g = st.lock().unwrap();
                    (0..total).find(|i| !g.acked.contains(i)).unwrap_or(total)
                };
                if send_connection(port, from, total, &st) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    for k in 0..kills {
        std::thread::sleep(Duration::from_millis(rng.range(20, 600)));
        child.0.kill().unwrap(); // SIGKILL
        child.0.wait().unwrap();
        let acked = st.lock().unwrap().acked.clone();
        let lines = store_lines(&d.db);
        let dups: Vec<_> = lines.iter().filter(|(_, n)| **n > 1).collect();
        assert!(dups.is_empty(), "kill {k}: duplicated records {dups:?}");
        let missing: Vec<usize> = acked
            .iter()
            .copied()
            .filter(|&i| !lines.contains_key(&record(i)))
            .collect();
        assert!(
            missing.is_empty(),
            "kill {k}: {} acked records not in the store, first {:?}",
            missing.len(),
            missing.first()
        );
        eprintln!(
            "kill {k}: {} records acked, {} stored",
            acked.len(),
            lines.len()
        );
        child = start(&d);
    }
    let joined = wait_until(300, || sender.is_finished());
    stop.store(true, Ordering::Relaxed);
    sender.join().unwrap();
    assert!(joined, "the sender did not finish");
    term(child);
    let g = st.lock().unwrap();
    assert!(g.violations.is_empty(), "{:?}", g.violations);
    assert!(
        g.finished,
        "the last connection's final ack did not cover it"
    );
    assert_eq!(g.acked.len(), total);
    let lines = store_lines(&d.db);
    let all: BTreeSet<String> = (0..total).map(record).collect();
    assert_eq!(lines.keys().cloned().collect::<BTreeSet<_>>(), all);
    assert!(lines.values().all(|&n| n == 1), "a record stored twice");
    eprintln!(
        "{kills} kills (seed {seed:#x}): {total} records sent over {} connections, all acked, each stored exactly once",
        g.connections
    );
    let _ = std::fs::remove_dir_all(&dir);
}
