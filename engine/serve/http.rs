//! A tiny std-only HTTP/1.1 server for `/health`, `/metrics`, `/events`, the JSON API under
//! `/api/v1/` and the dashboard.
//!
//! One thread drives every connection without ever blocking on one: sockets are
//! non-blocking and looked at in turn whenever one is ready (epoll through `mio`, which
//! also wakes the loop when a worker has an answer), so a slow or silent client holds only
//! its own connection. A request the handler calls slow ([`Handler::slow`]: a store scan) is answered
//! on one of [`WORKERS`] threads while the loop goes on; at most [`WORK_QUEUE`] wait for
//! one, one more gets 503 at once, and an answer not ready within [`WORK_DEADLINE`] closes
//! the connection. One request per connection (`Connection: close`), GET and HEAD only (HEAD
//! gets the headers without the body), the request head capped at 8 KiB and due within
//! [`HEAD_DEADLINE`] of the connection's accept, however slowly it trickles in; a response
//! not taken by the client within [`WRITE_DEADLINE`] is dropped. At most
//! [`MAX_CONNECTIONS`] are open: a new one closes the oldest that is still to send its
//! request (then the oldest being answered; an open stream last). Anything else gets a plain 4xx.
//!
//! A stream ([`Handler::subscribe`], server-sent events) keeps its connection: the loop moves
//! the messages of its queue to the socket as they come, sends a comment after
//! [`KEEPALIVE`] of silence, and closes it when the client leaves, when it holds more than
//! [`MAX_STREAM_BUFFER`] unsent bytes, or when it takes nothing for [`WRITE_DEADLINE`].
//!
//! With an [`Acceptor`] (`[http] tls_cert`, `tls_key`) the same port speaks HTTPS only: the
//! TLS handshake is part of reading the head, so it too is due within [`HEAD_DEADLINE`], and
//! a request in plain HTTP gets a plain 400 that says to use `https://`.

use std::io::{Read, Write};
use std::net::TcpListener;
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mio::unix::SourceFd;
use mio::{Events, Interest, Poll, Token, Waker};

use super::tls::{self, Acceptor, Socket};

const MAX_HEAD: usize = 8 * 1024;

/// Longest a client may take to send its whole request head, counted from its accept.
pub const HEAD_DEADLINE: Duration = Duration::from_secs(5);

/// Longest a client may take to read its response.
pub const WRITE_DEADLINE: Duration = Duration::from_secs(5);

/// Connections open at once; when one more comes, one goes (see [`serve`]'s order).
pub const MAX_CONNECTIONS: usize = 64;

/// A stream's queue of messages: what its subscriber is sent.
pub type Subscription = Receiver<Vec<u8>>;

/// A silent stream gets a comment this often (proxies keep it open).
pub const KEEPALIVE: Duration = Duration::from_secs(15);

/// Unsent bytes a stream connection may hold before it is closed as too slow.
pub const MAX_STREAM_BUFFER: usize = 1 << 20;

/// A response: status, content type, body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    /// HTTP status code.
    pub status: u16,
    /// `Content-Type` header.
    pub content_type: &'static str,
    /// Body text.
    pub body: String,
    /// A binary body (an image), sent instead of `body`.
    pub bytes: Option<Vec<u8>>,
    /// More headers (name, value), written after `Content-Type`.
    pub headers: Vec<(&'static str, String)>,
}

impl Response {
    /// A response with the given parts.
    pub fn new(status: u16, content_type: &'static str, body: String) -> Response {
        Response {
            status,
            content_type,
            body,
            bytes: None,
            headers: Vec::new(),
        }
    }

    /// A response with a binary body.
    pub fn binary(status: u16, content_type: &'static str, bytes: Vec<u8>) -> Response {
        Response {
            bytes: Some(bytes),
            ..Response::new(status, content_type, String::new())
        }
    }

    /// The response with one more header.
    pub fn with_header(mut self, name: &'static str, value: String) -> Response {
        self.headers.push((name, value));
        self
    }
}

/// Answers a GET for a path (the query string included).
pub trait Handler: Send + Sync {
    /// The response to `GET target`.
    fn get(&self, target: &str) -> Response;

    /// Whether answering `target` may take long (a store scan): such a request is answered
    /// on one of the [`WORKERS`] threads, so the loop goes on serving every other connection
    /// (`/health` above all) meanwhile.
    fn slow(&self, _target: &str) -> bool {
        false
    }

    /// The bearer token every request but [`open_without_token`]'s must carry, if any.
    fn token(&self) -> Option<&str> {
        None
    }

    /// For a stream route, its subscription (or the refusal, e.g. too many streams);
    /// `None` for every other target.
    fn subscribe(&self, _target: &str) -> Option<Result<Subscription, Response>> {
        None
    }

    /// Takes the loop's waker: whoever feeds a [`Subscription`] wakes it after queueing a
    /// message, so the message goes out at once instead of at the loop's next look.
    fn set_waker(&self, _waker: Arc<Waker>) {}
}

/// What answers without a token: `/health` (for probes and load balancers) and the
/// dashboard's page, which holds no data (its script sends the token with every request).
pub fn open_without_token(target: &str) -> bool {
    let path = target.split_once('?').map_or(target, |(p, _)| p);
    path == "/health" || path == "/"
}

/// Whether the request head carries `Authorization: Bearer TOKEN` (compared in constant time).
fn authorized(head: &str, token: &str) -> bool {
    head.lines().skip(1).any(|l| {
        let Some((name, value)) = l.split_once(':') else {
            return false;
        };
        if !name.trim().eq_ignore_ascii_case("authorization") {
            return false;
        }
        let v = value.trim();
        let Some(given) = v
            .get(..7)
            .filter(|p| p.eq_ignore_ascii_case("bearer "))
            .map(|_| v[7..].trim())
        else {
            return false;
        };
        let (a, b) = (given.as_bytes(), token.as_bytes());
        a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
    })
}

/// Threads answering slow requests ([`Handler::slow`]).
pub const WORKERS: usize = 2;

/// Slow requests waiting for a worker at most; one more is answered 503 at once.
pub const WORK_QUEUE: usize = 8;

/// Longest a slow request may wait for its answer (queue and work together).
pub const WORK_DEADLINE: Duration = Duration::from_secs(30);

/// One open connection: reading its head, then writing its response.
struct Conn {
    stream: Socket,
    /// Whether the end of the response was queued ([`Socket::finish`]).
    finished: bool,
    head: Vec<u8>,
    /// The response once the head is read, and how much of it went out.
    out: Option<(Vec<u8>, usize)>,
    /// The answer of a worker, while a slow request is being answered.
    waiting: Option<Receiver<Vec<u8>>>,
    /// A stream's messages, once its response head went out.
    sub: Option<Subscription>,
    /// When a stream last sent anything.
    last_sent: Instant,
    deadline: Instant,
    opened: Instant,
}

impl Conn {
    /// Which connections go first when too many are open: 0 reading its request head,
    /// 1 being answered, 2 an open stream.
    fn rank(&self) -> u8 {
        match (&self.sub, &self.out, &self.waiting) {
            (Some(_), _, _) => 2,
            (None, None, None) => 0,
            _ => 1,
        }
    }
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
    fn step(&mut self, handler: &dyn Handler, work: &SyncSender<Job>) -> Step {
        if Instant::now() >= self.deadline {
            return Step::Close;
        }
        if let Some(rx) = &self.waiting {
            match rx.try_recv() {
                Ok(bytes) => {
                    self.waiting = None;
                    self.out = Some((bytes, 0));
                    self.deadline = Instant::now() + WRITE_DEADLINE;
                }
                Err(TryRecvError::Empty) => return Step::Idle,
                Err(TryRecvError::Disconnected) => return Step::Close,
            }
        }
        if self.out.is_none() {
            let bytes = match self.read_head() {
                Head::Pending => return Step::Idle,
                Head::Gone => return Step::Close,
                Head::Request(h) => {
                    match guarded(&h, || Some(Err(internal())), || stream_target(&h, handler)) {
                        Some(Ok(rx)) => {
                            self.sub = Some(rx);
                            self.last_sent = Instant::now();
                            b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n: roadctx stream\n\n".to_vec()
                        }
                        Some(Err(r)) => render(&r, false),
                        None if guarded(&h, || false, || is_slow(&h, handler)) => {
                            let (tx, rx) = mpsc::sync_channel(1);
                            let head_only = h.starts_with("HEAD");
                            match work.try_send(Job { head: h, reply: tx }) {
                                Ok(()) => {
                                    self.waiting = Some(rx);
                                    self.deadline = Instant::now() + WORK_DEADLINE;
                                    return Step::Busy;
                                }
                                Err(_) => render(&busy(), head_only),
                            }
                        }
                        None => answer(&h, handler),
                    }
                }
                Head::Refused(r) => render(&r, false),
            };
            self.out = Some((bytes, 0));
            self.deadline = Instant::now() + WRITE_DEADLINE;
        }
        if self.sub.is_some() {
            return self.step_stream();
        }
        let Some((bytes, sent)) = self.out.as_mut() else {
            return Step::Close;
        };
        // a full socket buffer: its writable event wakes the loop
        while *sent < bytes.len() {
            match self.stream.write(bytes.get(*sent..).unwrap_or_default()) {
                Ok(0) => return Step::Close,
                Ok(n) => *sent += n,
                Err(e) if would_block(&e) => return Step::Idle,
                Err(_) => return Step::Close,
            }
        }
        if !self.finished {
            self.stream.finish();
            self.finished = true;
        }
        match self.stream.flush() {
            Err(e) if would_block(&e) => return Step::Idle,
            _ => {}
        }
        self.stream.shutdown_write();
        Step::Close
    }

    /// A stream: the queue's new messages after what is unsent, written as far as the
    /// socket takes them.
    fn step_stream(&mut self) -> Step {
        let (Some(rx), Some((bytes, sent))) = (&self.sub, self.out.as_mut()) else {
            return Step::Close;
        };
        match self.stream.flush() {
            Ok(()) => {}
            Err(e) if would_block(&e) => {}
            Err(_) => return Step::Close,
        }
        if *sent > 0 && *sent == bytes.len() {
            bytes.clear();
            *sent = 0;
        }
        loop {
            match rx.try_recv() {
                Ok(m) => bytes.extend_from_slice(&m),
                Err(TryRecvError::Empty) => break,
                // dropped as too slow, or the daemon is stopping
                Err(TryRecvError::Disconnected) => return Step::Close,
            }
        }
        if bytes.len() - *sent > MAX_STREAM_BUFFER {
            return Step::Close;
        }
        if *sent == bytes.len() && self.last_sent.elapsed() >= KEEPALIVE {
            bytes.extend_from_slice(b": keep-alive\n\n");
        }
        if *sent == bytes.len() {
            // nothing to send: the client may stay as long as it likes
            self.deadline = Instant::now() + KEEPALIVE * 4;
            return Step::Idle;
        }
        let before = *sent;
        while *sent < bytes.len() {
            match self.stream.write(bytes.get(*sent..).unwrap_or_default()) {
                Ok(0) => return Step::Close,
                Ok(n) => *sent += n,
                Err(e) if would_block(&e) => break,
                Err(_) => return Step::Close,
            }
        }
        if *sent > before {
            self.last_sent = Instant::now();
            self.deadline = self.last_sent + WRITE_DEADLINE;
            Step::Busy
        } else {
            Step::Idle
        }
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
                Err(e) if tls::is_plain_http(&e) => {
                    return Head::Refused(Response::new(
                        400,
                        "text/plain",
                        "this port speaks HTTPS; use `https://`\n".into(),
                    ))
                }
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

/// A slow request handed to a worker, and where its answer goes.
struct Job {
    head: String,
    reply: SyncSender<Vec<u8>>,
}

/// Whether a complete request head asks for a slow answer (a GET or HEAD the handler
/// says is slow).
fn is_slow(head: &str, handler: &dyn Handler) -> bool {
    match request_line(head) {
        Ok(("GET" | "HEAD", target)) => handler.slow(target),
        _ => false,
    }
}

/// The answer when every worker is busy and the queue is full.
fn busy() -> Response {
    Response::new(
        503,
        "application/json",
        "{\"error\":{\"code\":\"busy\",\"message\":\"too many slow requests at once; try again\"}}\n"
            .into(),
    )
    .with_header("Retry-After", "1".into())
}

/// A worker: answers the slow requests it is handed until the loop goes, waking the loop
/// with each answer.
fn work(handler: Arc<dyn Handler>, jobs: Arc<Mutex<Receiver<Job>>>, waker: Arc<Waker>) {
    loop {
        let job = match jobs.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(job) = job else { return };
        // the connection may have given up meanwhile: then nobody takes the answer
        let _ = job.reply.send(answer(&job.head, handler.as_ref()));
        let _ = waker.wake();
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

/// For a GET of a stream route that passes the method and token checks, its subscription
/// or refusal; a stream route refused by those checks gives `Some(Err)` with their answer.
fn stream_target(head: &str, handler: &dyn Handler) -> Option<Result<Subscription, Response>> {
    let Ok(("GET", target)) = request_line(head) else {
        return None;
    };
    if let Some(token) = handler.token() {
        if !authorized(head, token) {
            // not subscribed: the ordinary route answers 401
            let r = route(head, handler);
            return (r.status == 401).then_some(Err(r));
        }
    }
    handler.subscribe(target)
}

/// The response bytes to a complete request head.
fn answer(head: &str, handler: &dyn Handler) -> Vec<u8> {
    let is_head = head.split_whitespace().next() == Some("HEAD");
    render(&guarded(head, internal, || route(head, handler)), is_head)
}

/// `f()`, or `fallback` when it panics: a handler's bug on one request answers that request
/// 500 and is logged with the request line; the loop and its workers go on serving every
/// other connection (`/health` above all).
fn guarded<T>(head: &str, fallback: impl FnOnce() -> T, f: impl FnOnce() -> T) -> T {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(v) => v,
        Err(e) => {
            let msg = e
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| e.downcast_ref::<&str>().copied())
                .unwrap_or("");
            // the request line only: the head may carry a token
            let line: String = head
                .lines()
                .next()
                .unwrap_or("")
                .chars()
                .take(300)
                .collect();
            tracing::error!(
                "roadctx serve: HTTP: answering `{line}` panicked: {msg}; answered 500"
            );
            fallback()
        }
    }
}

/// The answer to a request whose handler panicked.
fn internal() -> Response {
    Response::new(
        500,
        "application/json",
        "{\"error\":{\"code\":\"internal\",\"message\":\"this request hit a fault in the unit (logged); the unit goes on serving\"}}\n"
            .into(),
    )
}

/// Status line, headers and (unless `head_only`) the body.
fn render(resp: &Response, head_only: bool) -> Vec<u8> {
    let mut head = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\n",
        resp.status,
        reason(resp.status),
        resp.content_type
    );
    for (name, value) in &resp.headers {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    head.push_str(&format!(
        "Content-Length: {}\r\nConnection: close\r\n\r\n",
        resp.bytes.as_ref().map_or(resp.body.len(), Vec::len)
    ));
    let mut out = head.into_bytes();
    if !head_only {
        match &resp.bytes {
            Some(b) => out.extend_from_slice(b),
            None => out.extend_from_slice(resp.body.as_bytes()),
        }
    }
    out
}

/// Serves `listener` until `stop` is set: over TLS with `tls`, in plain HTTP without.
pub fn serve(
    listener: TcpListener,
    handler: Arc<dyn Handler>,
    stop: Arc<AtomicBool>,
    tls: Option<Acceptor>,
) {
    if listener.set_nonblocking(true).is_err() {
        tracing::error!(
            "roadctx serve: http: cannot make the listener non-blocking; http disabled"
        );
        return;
    }
    // the loop sleeps in `poll` until a socket is ready, a worker has an answer, or the
    // next look is due (see `idle_wait`)
    let (mut poll, waker) = match Poll::new().and_then(|p| {
        let w = Waker::new(p.registry(), WAKE)?;
        p.registry().register(
            &mut SourceFd(&listener.as_raw_fd()),
            LISTENER,
            Interest::READABLE,
        )?;
        Ok((p, w))
    }) {
        Ok((p, w)) => {
            let w = Arc::new(w);
            handler.set_waker(w.clone());
            (p, w)
        }
        Err(e) => {
            tracing::error!("roadctx serve: http: cannot poll sockets: {e}; http disabled");
            return;
        }
    };
    let mut events = Events::with_capacity(256);
    let mut next_token = FIRST_CONN;
    let (work_tx, work_rx) = mpsc::sync_channel::<Job>(WORK_QUEUE);
    let jobs = Arc::new(Mutex::new(work_rx));
    let workers: Vec<_> = (0..WORKERS)
        .filter_map(|i| {
            let (h, j, w) = (handler.clone(), jobs.clone(), waker.clone());
            std::thread::Builder::new()
                .name(format!("http-work-{i}"))
                .spawn(move || work(h, j, w))
                .ok()
        })
        .collect();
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
                    // a response goes out whole, with no segment held back
                    let _ = stream.set_nodelay(true);
                    // readable and writable events of the socket wake the loop; closing
                    // the socket takes it off the poll set
                    let token = Token(next_token);
                    next_token = next_token.checked_add(1).unwrap_or(FIRST_CONN);
                    let _ = poll.registry().register(
                        &mut SourceFd(&stream.as_raw_fd()),
                        token,
                        Interest::READABLE | Interest::WRITABLE,
                    );
                    let stream = match &tls {
                        Some(a) => match a.accept(stream) {
                            Ok(s) => s,
                            Err(e) => {
                                tracing::error!("roadctx serve: http: tls: {e}");
                                continue;
                            }
                        },
                        None => Socket::Plain(stream),
                    };
                    if conns.len() >= MAX_CONNECTIONS {
                        // first the oldest still to send its request (it has had the
                        // longest to), then the oldest being answered, an open stream last
                        let victim = conns
                            .iter()
                            .enumerate()
                            .min_by_key(|(_, c)| (c.rank(), c.opened));
                        if let Some(i) = victim.map(|(i, _)| i) {
                            conns.swap_remove(i);
                        }
                    }
                    let now = Instant::now();
                    conns.push(Conn {
                        stream,
                        finished: false,
                        head: Vec::with_capacity(512),
                        out: None,
                        waiting: None,
                        sub: None,
                        last_sent: now,
                        deadline: now + HEAD_DEADLINE,
                        opened: now,
                    });
                }
                Err(e) if would_block(&e) => break,
                Err(e) => {
                    tracing::error!("roadctx serve: http: accept failed: {e}");
                    break;
                }
            }
        }
        conns.retain_mut(|c| match c.step(handler.as_ref(), &work_tx) {
            Step::Busy => {
                busy = true;
                true
            }
            Step::Idle => true,
            Step::Close => false,
        });
        let wait = if busy {
            Duration::ZERO
        } else {
            idle_wait(&conns)
        };
        if let Err(e) = poll.poll(&mut events, Some(wait)) {
            if e.kind() != std::io::ErrorKind::Interrupted {
                tracing::error!("roadctx serve: http: poll failed: {e}");
                std::thread::sleep(wait);
            }
        }
    }
    // the workers end with the queue: each finishes the request it holds first
    drop(work_tx);
    for w in workers {
        let _ = w.join();
    }
}

/// The listener's token in the poll set.
const LISTENER: Token = Token(0);
/// The workers' wake-up token.
const WAKE: Token = Token(1);
/// The first connection's token.
const FIRST_CONN: usize = 2;

/// How long the loop may sleep when no connection moved: a socket's event, a worker's
/// answer or a message queued for a stream ([`Handler::set_waker`]) wakes it at once, so
/// this only bounds how late a deadline is noticed (and a stream whose feeder never took
/// the waker is served).
fn idle_wait(conns: &[Conn]) -> Duration {
    if conns.is_empty() {
        Duration::from_millis(250)
    } else {
        Duration::from_millis(50)
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        401 => "Unauthorized",
        405 => "Method Not Allowed",
        431 => "Request Header Fields Too Large",
        505 => "HTTP Version Not Supported",
        500 => "Internal Server Error",
        503 => "Service Unavailable",
        _ => "Error",
    }
}

/// The method and target of a request head's first line, `METHOD TARGET HTTP/1.x`: 400 for
/// a line of another shape, 505 for another HTTP version.
pub fn request_line(head: &str) -> Result<(&str, &str), Response> {
    let line = head.lines().next().unwrap_or("");
    let mut parts = line.split_whitespace();
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(Response::new(
            400,
            "text/plain",
            "malformed request line; expected `METHOD TARGET HTTP/1.1`\n".into(),
        ));
    };
    match version {
        "HTTP/1.1" | "HTTP/1.0" => Ok((method, target)),
        v if v.starts_with("HTTP/") => Err(Response::new(
            505,
            "text/plain",
            format!("`{v}` is not served; use HTTP/1.1\n"),
        )),
        _ => Err(Response::new(
            400,
            "text/plain",
            "malformed request line; expected `METHOD TARGET HTTP/1.1`\n".into(),
        )),
    }
}

/// Picks the handler for a request head (its first line).
pub fn route(head: &str, handler: &dyn Handler) -> Response {
    let (method, target) = match request_line(head) {
        Ok(mt) => mt,
        Err(r) => return r,
    };
    if method != "GET" && method != "HEAD" {
        return Response::new(
            405,
            "text/plain",
            format!("method `{method}` not allowed; use GET or HEAD\n"),
        );
    }
    if let Some(token) = handler.token() {
        if !open_without_token(target) && !authorized(head, token) {
            return Response::new(
                401,
                "application/json",
                "{\"error\":{\"code\":\"unauthorized\",\"message\":\"this unit needs `Authorization: Bearer TOKEN` (the token of `[http] token_file`)\"}}\n".into(),
            )
            .with_header("WWW-Authenticate", "Bearer".into());
        }
    }
    handler.get(target)
}

/// Splits `/path?k=v&...` into the path and its parameters, percent-decoded (`+` stays a
/// plus: times carry offsets such as `+01:00`). `None` when a value is not UTF-8 once decoded
/// or holds a bad `%` escape.
pub fn params(target: &str) -> Option<(&str, Vec<(String, String)>)> {
    let (path, q) = target.split_once('?').unwrap_or((target, ""));
    let mut out = Vec::new();
    for kv in q.split('&').filter(|kv| !kv.is_empty()) {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        out.push((percent_decode(k)?, percent_decode(v)?));
    }
    Some((path, out))
}

/// `%XX` escapes decoded; `None` on a bad escape or bytes that are not UTF-8.
pub fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while let Some(&c) = b.get(i) {
        if c == b'%' {
            let hex = b.get(i + 1..i + 3)?;
            // two hex digits (`from_str_radix` alone would take a sign: `%+f`)
            if !hex.iter().all(u8::is_ascii_hexdigit) {
                return None;
            }
            out.push(u8::from_str_radix(std::str::from_utf8(hex).ok()?, 16).ok()?);
            i += 3;
        } else {
            out.push(c);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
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
    use std::net::TcpStream;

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
        assert_eq!(route("GET /health HTTP/1.0\r\n\r\n", &Echo).status, 200);
        // another version, none, or a line of another shape
        assert_eq!(route("GET /health HTTP/9.9\r\n\r\n", &Echo).status, 505);
        assert_eq!(route("GET /health HTTP/2\r\n\r\n", &Echo).status, 505);
        assert_eq!(route("GET /health\r\n\r\n", &Echo).status, 400);
        assert_eq!(route("GET /health SPDY/3\r\n\r\n", &Echo).status, 400);
        assert_eq!(route("GET /a b HTTP/1.1\r\n\r\n", &Echo).status, 400);
    }

    #[test]
    fn params_are_percent_decoded() {
        let (path, p) =
            params("/api/v1/records?from=2026-01-15T08%3A00%3A00%2B01:00&object=a%20b&x").unwrap();
        assert_eq!(path, "/api/v1/records");
        assert_eq!(p[0], ("from".into(), "2026-01-15T08:00:00+01:00".into()));
        assert_eq!(p[1], ("object".into(), "a b".into()));
        assert_eq!(p[2], ("x".into(), String::new()));
        assert!(params("/x?a=%zz").is_none());
        assert!(params("/x?a=%ff").is_none());
        assert!(params("/x?a=%2").is_none());
        assert!(params("/x?a=%+f").is_none());
        assert!(params("/x?a=%-1").is_none());
        assert_eq!(percent_decode("%4A%4a").as_deref(), Some("JJ"));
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
        let t = std::thread::spawn(move || serve(l, Arc::new(Echo), s2, None));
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

    /// Panics on `/boom` (answered on the loop) and `/slow-boom` (answered on a worker).
    struct Faulty;
    impl Handler for Faulty {
        #[allow(clippy::panic)]
        fn get(&self, target: &str) -> Response {
            if target.contains("boom") {
                panic!("a handler bug on {target}");
            }
            Response::new(200, "text/plain", target.to_string())
        }
        fn slow(&self, target: &str) -> bool {
            target.starts_with("/slow")
        }
    }

    fn get(addr: std::net::SocketAddr, target: &str) -> String {
        let mut c = TcpStream::connect(addr).unwrap();
        c.write_all(format!("GET {target} HTTP/1.1\r\n\r\n").as_bytes())
            .unwrap();
        let mut out = String::new();
        c.read_to_string(&mut out).unwrap();
        out
    }

    #[test]
    fn a_panicking_handler_answers_500_and_the_unit_goes_on_serving() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let t = std::thread::spawn(move || serve(l, Arc::new(Faulty), s2, None));
        // more faults than there are workers: none of them may be lost
        for _ in 0..WORKERS + 2 {
            for target in ["/boom", "/slow-boom"] {
                let out = get(addr, target);
                assert!(
                    out.starts_with("HTTP/1.1 500 Internal Server Error\r\n"),
                    "{target}: {out}"
                );
                assert!(out.contains("\"code\":\"internal\""), "{out}");
            }
        }
        assert!(get(addr, "/health").ends_with("/health"));
        assert!(get(addr, "/slow-ok").ends_with("/slow-ok"));
        stop.store(true, Ordering::Relaxed);
        t.join().unwrap();
    }
}
