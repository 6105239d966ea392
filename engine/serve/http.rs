//! A tiny std-only HTTP/1.1 server for `/health`, `/metrics` and `/events`.
//!
//! One thread drives every connection without ever blocking on one: sockets are
//! non-blocking and polled in turn, so a slow or silent client holds only its own
//! connection. One request per connection (`Connection: close`), GET and HEAD only (HEAD
//! gets the headers without the body), the request head capped at 8 KiB and due within
//! [`HEAD_DEADLINE`] of the connection's accept, however slowly it trickles in; a response
//! not taken by the client within [`WRITE_DEADLINE`] is dropped. At most
//! [`MAX_CONNECTIONS`] are open: a new one closes the oldest. Anything else gets a plain 4xx.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const MAX_HEAD: usize = 8 * 1024;

/// Longest a client may take to send its whole request head, counted from its accept.
pub const HEAD_DEADLINE: Duration = Duration::from_secs(5);

/// Longest a client may take to read its response.
pub const WRITE_DEADLINE: Duration = Duration::from_secs(5);

/// Connections open at once; the oldest goes when one more comes.
pub const MAX_CONNECTIONS: usize = 64;

/// A response: status, content type, body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    /// HTTP status code.
    pub status: u16,
    /// `Content-Type` header.
    pub content_type: &'static str,
    /// Body bytes.
    pub body: String,
}

impl Response {
    /// A response with the given parts.
    pub fn new(status: u16, content_type: &'static str, body: String) -> Response {
        Response {
            status,
            content_type,
            body,
        }
    }
}

/// Answers a GET for a path (the query string included).
pub trait Handler: Send + Sync {
    /// The response to `GET target`.
    fn get(&self, target: &str) -> Response;
}

/// One open connection: reading its head, then writing its response.
struct Conn {
    stream: TcpStream,
    head: Vec<u8>,
    /// The response once the head is read, and how much of it went out.
    out: Option<(Vec<u8>, usize)>,
    deadline: Instant,
    opened: Instant,
}

/// What one look at a connection did.
enum Step {
    /// Bytes moved: look again soon.
    Busy,
    /// Nothing to do now.
    Idle,
    /// Done or gone: close it.
    Close,
}

/// What reading a request head has come to.
enum Head {
    /// Not complete yet.
    Pending,
    /// The complete head.
    Request(String),
    /// A response that refuses it (too long, not UTF-8).
    Refused(Response),
    /// The client went away.
    Gone,
}

impl Conn {
    fn step(&mut self, handler: &dyn Handler) -> Step {
        if Instant::now() >= self.deadline {
            return Step::Close;
        }
        if self.out.is_none() {
            let bytes = match self.read_head() {
                Head::Pending => return Step::Idle,
                Head::Gone => return Step::Close,
                Head::Request(h) => answer(&h, handler),
                Head::Refused(r) => render(&r, false),
            };
            self.out = Some((bytes, 0));
            self.deadline = Instant::now() + WRITE_DEADLINE;
        }
        let Some((bytes, sent)) = self.out.as_mut() else {
            return Step::Close;
        };
        while *sent < bytes.len() {
            match self.stream.write(bytes.get(*sent..).unwrap_or_default()) {
                Ok(0) => return Step::Close,
                Ok(n) => *sent += n,
                Err(e) if would_block(&e) => return Step::Busy,
                Err(_) => return Step::Close,
            }
        }
        let _ = self.stream.flush();
        let _ = self.stream.shutdown(Shutdown::Write);
        Step::Close
    }

    /// Reads what the socket has now.
    fn read_head(&mut self) -> Head {
        let mut chunk = [0u8; 1024];
        loop {
            if head_complete(&self.head) {
                break;
            }
            if self.head.len() > MAX_HEAD {
                return Head::Refused(Response::new(
                    431,
                    "text/plain",
                    "request head longer than 8 KiB\n".into(),
                ));
            }
            match self.stream.read(&mut chunk) {
                Ok(0) if self.head.is_empty() => return Head::Gone,
                Ok(0) => break,
                Ok(n) => self
                    .head
                    .extend_from_slice(chunk.get(..n).unwrap_or_default()),
                Err(e) if would_block(&e) => return Head::Pending,
                Err(_) => return Head::Gone,
            }
        }
        match String::from_utf8(std::mem::take(&mut self.head)) {
            Ok(h) => Head::Request(h),
            Err(_) => Head::Refused(Response::new(
                400,
                "text/plain",
                "request is not UTF-8\n".into(),
            )),
        }
    }
}

fn would_block(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted
    )
}

fn head_complete(buf: &[u8]) -> bool {
    buf.windows(4).any(|w| w == b"\r\n\r\n") || buf.windows(2).any(|w| w == b"\n\n")
}

/// The response bytes to a complete request head.
fn answer(head: &str, handler: &dyn Handler) -> Vec<u8> {
    let is_head = head.split_whitespace().next() == Some("HEAD");
    render(&route(head, handler), is_head)
}

/// Status line, headers and (unless `head_only`) the body.
fn render(resp: &Response, head_only: bool) -> Vec<u8> {
    let mut out = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        resp.status,
        reason(resp.status),
        resp.content_type,
        resp.body.len()
    )
    .into_bytes();
    if !head_only {
        out.extend_from_slice(resp.body.as_bytes());
    }
    out
}

/// Serves `listener` until `stop` is set.
pub fn serve(listener: TcpListener, handler: Arc<dyn Handler>, stop: Arc<AtomicBool>) {
    if listener.set_nonblocking(true).is_err() {
        eprintln!("roadctx serve: http: cannot make the listener non-blocking; http disabled");
        return;
    }
    let mut conns: Vec<Conn> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let mut busy = false;
        loop {
            match listener.accept() {
                Ok((stream, _)) => {
                    busy = true;
                    if stream.set_nonblocking(true).is_err() {
                        continue;
                    }
                    if conns.len() >= MAX_CONNECTIONS {
                        // the oldest has had the longest to send its request
                        let oldest = conns.iter().enumerate().min_by_key(|(_, c)| c.opened);
                        if let Some(i) = oldest.map(|(i, _)| i) {
                            conns.swap_remove(i);
                        }
                    }
                    let now = Instant::now();
                    conns.push(Conn {
                        stream,
                        head: Vec::with_capacity(512),
                        out: None,
                        deadline: now + HEAD_DEADLINE,
                        opened: now,
                    });
                }
                Err(e) if would_block(&e) => break,
                Err(e) => {
                    eprintln!("roadctx serve: http: accept failed: {e}");
                    break;
                }
            }
        }
        conns.retain_mut(|c| match c.step(handler.as_ref()) {
            Step::Busy => {
                busy = true;
                true
            }
            Step::Idle => true,
            Step::Close => false,
        });
        if !busy {
            let pause = if conns.is_empty() { 50 } else { 5 };
            std::thread::sleep(Duration::from_millis(pause));
        }
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        431 => "Request Header Fields Too Large",
        503 => "Service Unavailable",
        _ => "Error",
    }
}

/// Picks the handler for a request head (its first line).
pub fn route(head: &str, handler: &dyn Handler) -> Response {
    let line = head.lines().next().unwrap_or("");
    let mut parts = line.split_whitespace();
    let (Some(method), Some(target)) = (parts.next(), parts.next()) else {
        return Response::new(400, "text/plain", "malformed request line\n".into());
    };
    if method != "GET" && method != "HEAD" {
        return Response::new(
            405,
            "text/plain",
            format!("method `{method}` not allowed; use GET or HEAD\n"),
        );
    }
    handler.get(target)
}

/// Splits `/path?k=v&...` into the path and the value of `key`.
pub fn query_param<'a>(target: &'a str, key: &str) -> (&'a str, Option<&'a str>) {
    let (path, q) = target.split_once('?').unwrap_or((target, ""));
    let v = q
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == key)
        .map(|(_, v)| v);
    (path, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Echo;
    impl Handler for Echo {
        fn get(&self, target: &str) -> Response {
            Response::new(200, "text/plain", target.to_string())
        }
    }

    #[test]
    fn routes_get_and_refuses_other_methods() {
        assert_eq!(
            route("GET /health HTTP/1.1\r\nHost: x\r\n\r\n", &Echo).body,
            "/health"
        );
        assert_eq!(route("POST /x HTTP/1.1\r\n\r\n", &Echo).status, 405);
        assert_eq!(route("\r\n", &Echo).status, 400);
    }

    #[test]
    fn query_params() {
        assert_eq!(
            query_param("/events?limit=5&x=1", "limit"),
            ("/events", Some("5"))
        );
        assert_eq!(query_param("/events", "limit"), ("/events", None));
    }

    #[test]
    fn serves_over_a_socket_and_caps_the_head() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let t = std::thread::spawn(move || serve(l, Arc::new(Echo), s2));
        let mut c = TcpStream::connect(addr).unwrap();
        c.write_all(b"GET /metrics HTTP/1.1\r\n\r\n").unwrap();
        let mut out = String::new();
        c.read_to_string(&mut out).unwrap();
        assert!(out.starts_with("HTTP/1.1 200 OK\r\n"), "{out}");
        assert!(out.ends_with("/metrics"), "{out}");
        let mut c = TcpStream::connect(addr).unwrap();
        let big = vec![b'a'; 20_000];
        let _ = c.write_all(b"GET /");
        let _ = c.write_all(&big);
        let mut out = String::new();
        let _ = c.read_to_string(&mut out);
        assert!(out.starts_with("HTTP/1.1 431"), "{out}");
        // HEAD: the headers (with the body's length), no body
        let mut c = TcpStream::connect(addr).unwrap();
        c.write_all(b"HEAD /metrics HTTP/1.1\r\n\r\n").unwrap();
        let mut out = String::new();
        c.read_to_string(&mut out).unwrap();
        assert!(out.starts_with("HTTP/1.1 200 OK\r\n"), "{out}");
        assert!(out.contains("Content-Length: 8\r\n"), "{out}");
        assert!(out.ends_with("\r\n\r\n"), "{out}");
        stop.store(true, Ordering::Relaxed);
        t.join().unwrap();
    }
}
