//! A tiny std-only HTTP/1.1 server for `/health`, `/metrics` and `/events`.
//!
//! One thread, one request per connection (`Connection: close`), GET only, the request head
//! capped at 8 KiB and read with a timeout, so a slow or hostile client cannot hold the
//! daemon. Anything else gets a plain 4xx.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

const MAX_HEAD: usize = 8 * 1024;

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

/// Serves `listener` until `stop` is set (checked every 100 ms).
pub fn serve(listener: TcpListener, handler: Arc<dyn Handler>, stop: Arc<AtomicBool>) {
    if listener.set_nonblocking(true).is_err() {
        eprintln!("roadctx serve: http: cannot make the listener non-blocking; http disabled");
        return;
    }
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => handle(stream, handler.as_ref()),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => {
                eprintln!("roadctx serve: http: accept failed: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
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

fn handle(mut stream: TcpStream, handler: &dyn Handler) {
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_read_timeout(Some(Duration::from_secs(2)));
    let _ = stream.set_write_timeout(Some(Duration::from_secs(2)));
    let resp = match read_head(&mut stream) {
        Ok(head) => route(&head, handler),
        Err(r) => r,
    };
    let head = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        resp.status,
        reason(resp.status),
        resp.content_type,
        resp.body.len()
    );
    let _ = stream.write_all(head.as_bytes());
    let _ = stream.write_all(resp.body.as_bytes());
    let _ = stream.flush();
}

fn read_head(stream: &mut TcpStream) -> Result<String, Response> {
    let mut buf = Vec::with_capacity(512);
    let mut chunk = [0u8; 1024];
    loop {
        if buf.windows(4).any(|w| w == b"\r\n\r\n") || buf.windows(2).any(|w| w == b"\n\n") {
            break;
        }
        if buf.len() > MAX_HEAD {
            return Err(Response::new(
                431,
                "text/plain",
                "request head longer than 8 KiB\n".into(),
            ));
        }
        match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(_) => break,
        }
    }
    String::from_utf8(buf)
        .map_err(|_| Response::new(400, "text/plain", "request is not UTF-8\n".into()))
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
            format!("method `{method}` not allowed; use GET\n"),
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
        stop.store(true, Ordering::Relaxed);
        t.join().unwrap();
    }
}
