//! `GET /api/v1/stream` of a running daemon: server-sent events of the objects of every
//! stored batch and of every event transition, as they happen; a client that stops reading
//! never slows the daemon, and `/health` stays up.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serve_support::{api_daemon, get, metric, rec, tempdir, wait_until};

const RULES: &str = "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n";

fn open_stream(http: u16) -> TcpStream {
    let mut s = TcpStream::connect(("127.0.0.1", http)).unwrap();
    write!(s, "GET /api/v1/stream HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    s
}

/// A stream read up to the end of its response head: the reader and the head.
fn read_stream(http: u16) -> (BufReader<TcpStream>, String) {
    let reader = open_stream(http);
    reader
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let mut r = BufReader::new(reader);
    let mut head = String::new();
    loop {
        let mut l = String::new();
        r.read_line(&mut l).unwrap();
        if l == "\r\n" || l.is_empty() {
            break;
        }
        head.push_str(&l);
    }
    (r, head)
}

#[test]
fn the_stream_sends_objects_and_transitions_and_a_stalled_client_slows_nothing() {
    let dir = tempdir("stream");
    let (_d, tcp, http) = api_daemon(&dir, RULES);
    let (mut r, head) = read_stream(http);
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(head.contains("Content-Type: text/event-stream"), "{head}");
    // the stream takes no parameters: one given is refused, not ignored
    let (status, body) = get(http, "/api/v1/stream?from=2026-01-15T08:00:00Z").unwrap();
    assert_eq!(status, 400, "{body}");
    assert!(body.contains("takes no parameters"), "{body}");
    // a client that never reads: its queue fills, it is dropped
    let stalled = open_stream(http);
    std::thread::sleep(Duration::from_millis(300));

    // records come over TCP, frame by frame (the last frame is held until the next comes)
    let mut feed = TcpStream::connect(("127.0.0.1", tcp)).unwrap();
    let t0 = Instant::now();
    for s in 0..4 {
        let speed = if s < 2 { 0.5 } else { 9.0 };
        writeln!(feed, "{}", rec(s, "v0", speed, "rsu-1")).unwrap();
        writeln!(feed, "{}", rec(s, "v1", 12.0, "rsu-1")).unwrap();
    }
    feed.flush().unwrap();
    let (mut objects, mut transitions) = (Vec::new(), Vec::new());
    let mut event = String::new();
    while transitions.len() < 2 && t0.elapsed() < Duration::from_secs(20) {
        let mut l = String::new();
        if r.read_line(&mut l).unwrap() == 0 {
            break;
        }
        let l = l.trim_end();
        if let Some(e) = l.strip_prefix("event: ") {
            event = e.to_string();
        } else if let Some(d) = l.strip_prefix("data: ") {
            let v: serde_json::Value = serde_json::from_str(d).unwrap();
            match event.as_str() {
                "objects" => objects.push(v),
                "transition" => transitions.push(v),
                other => panic!("unknown event `{other}`"),
            }
        }
    }
    assert_eq!(transitions.len(), 2, "{transitions:?}");
    assert_eq!(transitions[0]["status"], "start");
    assert_eq!(transitions[0]["rule"], "slow");
    assert_eq!(transitions[1]["status"], "end");
    let ids: Vec<&str> = objects
        .iter()
        .flat_map(|o| o["sources"].as_array().unwrap().iter())
        .flat_map(|s| s["objects"].as_array().unwrap().iter())
        .map(|o| o["id"].as_str().unwrap())
        .collect();
    assert!(ids.contains(&"v0") && ids.contains(&"v1"), "{objects:?}");

    // many batches while the stalled client reads nothing: the daemon keeps every record,
    // answers /health, and the stalled connection is closed
    let n = 3000u32;
    let mut body = String::new();
    for s in 4..(4 + n) {
        body.push_str(&rec(s, "v0", 12.0, "rsu-1"));
        body.push('\n');
    }
    feed.write_all(body.as_bytes()).unwrap();
    feed.flush().unwrap();
    assert!(
        wait_until(60, || metric(http, "roadctx_records_accepted_total")
            .is_some_and(|v| v as u32 >= 8 + n)),
        "{:?}",
        metric(http, "roadctx_records_accepted_total")
    );
    assert_eq!(get(http, "/health").unwrap().0, 200);
    // (a client whose queue fills is dropped: `serve::stream`'s unit test; here the socket's
    // buffer holds what the stalled client did not read, and the daemon never waited for it)
    drop(stalled);
    let _ = std::fs::remove_dir_all(&dir);
}

/// More connections than the server keeps (`MAX_CONNECTIONS`, 64): the ones that are still
/// to send their request go first, so a flood of idle sockets never closes the dashboard's
/// open stream.
#[test]
fn idle_connections_over_the_limit_do_not_close_an_open_stream() {
    let dir = tempdir("stream-flood");
    let (_d, tcp, http) = api_daemon(&dir, RULES);
    let (mut r, head) = read_stream(http);
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    // 80 sockets that never send a request, each accepted before the records come
    let idle: Vec<TcpStream> = (0..80)
        .map(|_| TcpStream::connect(("127.0.0.1", http)).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    let mut feed = TcpStream::connect(("127.0.0.1", tcp)).unwrap();
    for s in 0..3 {
        writeln!(feed, "{}", rec(s, "v0", 0.5, "rsu-1")).unwrap();
    }
    feed.flush().unwrap();
    let t0 = Instant::now();
    let mut started = false;
    while !started && t0.elapsed() < Duration::from_secs(20) {
        let mut l = String::new();
        let n = r.read_line(&mut l).unwrap_or(0);
        assert!(n > 0, "the stream was closed while idle sockets came");
        started = l.starts_with("data: ") && l.contains("\"status\":\"start\"");
    }
    assert!(started, "no transition on the stream");
    drop(idle);
    let _ = std::fs::remove_dir_all(&dir);
}
