//! Record feeds: JSONL over TCP, and the validation shared with the MQTT feed (record size;
//! the bounds on sources and objects per frame are [`super::admit`]'s).
//!
//! Each TCP connection has its own thread; bytes are split into lines by [`LineSplitter`],
//! which keeps a partial line across read timeouts and discards an over-long line up to its
//! newline (counted as one rejected record). Valid records go to the worker in chunks;
//! rejections are logged with the peer and line number and counted.
//!
//! A sender that writes the line `{"acks":true}` gets acknowledgements back on the same
//! connection ([`super::acks`]): every chunk then carries a [`TcpMark`] (the connection and
//! its last line number), which the worker hands to the ack thread once the chunk's batch
//! is flushed. Lines are numbered from 1, every line counted (blank, control and rejected
//! lines too), so `{"ack":N}` means "your first N lines are handled".

use std::io::Read;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Sender, SyncSender};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::acks::AckMsg;
use super::admit::Admission;
use super::metrics::Metrics;
use super::Msg;
use crate::store::NewRecord;

/// Rejections logged per connection before the log goes quiet (they are still counted).
const LOG_REJECTS: u64 = 100;

/// The limits a feed enforces.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Longest record in bytes.
    pub max_record_bytes: usize,
    /// Most records per frame.
    pub max_objects_per_frame: usize,
}

/// One piece of a byte stream split at newlines.
#[derive(Debug, PartialEq, Eq)]
pub enum Piece<'a> {
    /// A complete line (terminator removed).
    Line(&'a [u8]),
    /// A line longer than the limit was skipped.
    TooLong,
}

/// Splits a byte stream into lines, keeping partial lines between reads.
#[derive(Debug)]
pub struct LineSplitter {
    buf: Vec<u8>,
    max: usize,
    skipping: bool,
}

impl LineSplitter {
    /// A splitter for lines of at most `max` bytes.
    pub fn new(max: usize) -> Self {
        LineSplitter {
            buf: Vec::new(),
            max,
            skipping: false,
        }
    }

    /// Feeds bytes; calls `f` for every piece completed by them.
    pub fn feed(&mut self, mut data: &[u8], f: &mut dyn FnMut(Piece<'_>)) {
        while !data.is_empty() {
            match data.iter().position(|&b| b == b'\n') {
                Some(i) => {
                    let (head, rest) = data.split_at(i);
                    data = rest.get(1..).unwrap_or_default();
                    if self.skipping {
                        self.skipping = false;
                        f(Piece::TooLong);
                        continue;
                    }
                    if self.buf.len() + head.len() > self.max + 1 {
                        self.buf.clear();
                        f(Piece::TooLong);
                        continue;
                    }
                    self.buf.extend_from_slice(head);
                    if self.buf.last() == Some(&b'\r') {
                        self.buf.pop();
                    }
                    if self.buf.len() > self.max {
                        f(Piece::TooLong);
                    } else {
                        f(Piece::Line(&self.buf));
                    }
                    self.buf.clear();
                }
                None => {
                    if !self.skipping {
                        if self.buf.len() + data.len() > self.max + 1 {
                            self.buf.clear();
                            self.skipping = true;
                        } else {
                            self.buf.extend_from_slice(data);
                        }
                    }
                    data = &[];
                }
            }
        }
    }

    /// Ends the stream: a last line without newline is completed.
    pub fn finish(&mut self, f: &mut dyn FnMut(Piece<'_>)) {
        if self.skipping {
            f(Piece::TooLong);
        } else if !self.buf.is_empty() {
            if self.buf.last() == Some(&b'\r') {
                self.buf.pop();
            }
            f(Piece::Line(&self.buf));
        }
        self.buf.clear();
        self.skipping = false;
    }
}

/// Why one record of a feed was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FeedError {
    /// The record is invalid.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    /// Longer than the configured limit.
    #[error("record is longer than the limit of {0} bytes")]
    TooLong(usize),
    /// Not UTF-8.
    #[error("record is not valid UTF-8 (byte {0})")]
    Utf8(usize),
    /// The frame already holds the configured number of objects.
    #[error("frame `{frame}` has more than {limit} objects; the rest of it is rejected")]
    FrameFull {
        /// The frame's time (and source).
        frame: String,
        /// The configured limit.
        limit: usize,
    },
    /// The record's source is new and the daemon already takes records from as many
    /// sources as it may.
    #[error("source `{unit}` is new and records already come from {limit} sources (`ingest.max_sources`); record rejected")]
    TooManySources {
        /// The new source (`(none)` for records without one).
        unit: String,
        /// The configured limit.
        limit: usize,
    },
    /// An MQTT message with more records than one frame may hold.
    #[error("message holds {count} records, more than the limit of {limit} objects per frame")]
    MessageTooBig {
        /// Records in the message.
        count: usize,
        /// The configured limit.
        limit: usize,
    },
}

/// Where a chunk of an acknowledged TCP connection ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TcpMark {
    /// The connection's id.
    pub conn: u64,
    /// Its last line number covered by the chunk (every line before it was sent earlier).
    pub line: u64,
    /// The connection ended after this chunk.
    pub last: bool,
}

/// Whether `line` is the control line `{"acks":true}` (or `{"acks":false}`): its value.
pub fn acks_request(line: &[u8]) -> Option<bool> {
    let t = line.trim_ascii();
    if !t.starts_with(b"{") || t.len() > 64 {
        return None;
    }
    let v: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(t).ok()?;
    if v.len() != 1 {
        return None;
    }
    v.get("acks")?.as_bool()
}

/// Validates one line: size, UTF-8, record schema.
pub fn parse_line(line: &[u8], limits: &Limits) -> Result<NewRecord, FeedError> {
    if line.len() > limits.max_record_bytes {
        return Err(FeedError::TooLong(limits.max_record_bytes));
    }
    let s = std::str::from_utf8(line).map_err(|e| FeedError::Utf8(e.valid_up_to()))?;
    Ok(NewRecord::from_line(s)?)
}

/// Validates an MQTT message: one or more JSONL records forming one frame, each admitted
/// by `admit`. Returns the valid records and the rejected ones with their 1-based line
/// numbers.
pub fn parse_message(
    payload: &[u8],
    limits: &Limits,
    admit: &Admission,
) -> (Vec<NewRecord>, Vec<(usize, FeedError)>) {
    let mut lines: Vec<&[u8]> = payload
        .split(|&b| b == b'\n')
        .map(|l| l.strip_suffix(b"\r").unwrap_or(l))
        .collect();
    while lines.last().is_some_and(|l| l.is_empty()) {
        lines.pop();
    }
    let count = lines.iter().filter(|l| !l.is_empty()).count();
    if count > limits.max_objects_per_frame {
        return (
            Vec::new(),
            vec![(
                1,
                FeedError::MessageTooBig {
                    count,
                    limit: limits.max_objects_per_frame,
                },
            )],
        );
    }
    let mut ok = Vec::new();
    let mut bad = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if l.is_empty() {
            continue;
        }
        match parse_line(l, limits).and_then(|r| admit.admit(&r).map(|()| r)) {
            Ok(r) => ok.push(r),
            Err(e) => bad.push((i + 1, e)),
        }
    }
    (ok, bad)
}

/// How the TCP listener treats its connections.
#[derive(Debug, Clone)]
pub struct TcpPolicy {
    /// Most simultaneous connections; the next one is closed at once.
    pub max_connections: usize,
    /// A connection that completes no line for this long is closed (its slot freed).
    pub idle_timeout: Duration,
    /// The bounds shared with every other feed (sources, objects per frame).
    pub admit: Arc<Admission>,
}

/// Accepts TCP connections until `stop` is set; each connection runs on its own thread.
pub fn accept_loop(
    listener: TcpListener,
    tx: SyncSender<Msg>,
    acks: Sender<AckMsg>,
    metrics: Arc<Metrics>,
    limits: Limits,
    policy: TcpPolicy,
    stop: Arc<AtomicBool>,
) {
    let max_connections = policy.max_connections;
    if let Err(e) = listener.set_nonblocking(true) {
        tracing::error!("roadctx serve: tcp: cannot make the listener non-blocking: {e}");
        return;
    }
    let open = Arc::new(AtomicUsize::new(0));
    let ids = AtomicU64::new(1);
    let mut threads: Vec<std::thread::JoinHandle<()>> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                if open.load(Ordering::Relaxed) >= max_connections {
                    if metrics.tcp_refused.inc_by(1) < LOG_REJECTS {
                        tracing::warn!(
                            "roadctx serve: tcp: refusing {peer}: {max_connections} connections already open"
                        );
                    }
                    drop(stream);
                    continue;
                }
                open.fetch_add(1, Ordering::Relaxed);
                let (tx, acks, metrics, stop, open, admit) = (
                    tx.clone(),
                    acks.clone(),
                    metrics.clone(),
                    stop.clone(),
                    open.clone(),
                    policy.admit.clone(),
                );
                let idle_timeout = policy.idle_timeout;
                let id = ids.fetch_add(1, Ordering::Relaxed);
                let t = std::thread::Builder::new()
                    .name(format!("tcp {peer}"))
                    .spawn(move || {
                        let feed = Feed {
                            tx: &tx,
                            acks: &acks,
                            metrics: &metrics,
                            limits: &limits,
                            idle_timeout,
                            admit: &admit,
                            stop: &stop,
                        };
                        connection(stream, peer, id, &feed);
                        open.fetch_sub(1, Ordering::Relaxed);
                    });
                match t {
                    Ok(t) => threads.push(t),
                    Err(e) => tracing::warn!("roadctx serve: tcp: cannot start a thread: {e}"),
                }
                threads.retain(|t| !t.is_finished());
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => {
                tracing::warn!("roadctx serve: tcp: accept failed: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    for t in threads {
        let _ = t.join();
    }
}

/// What a connection thread shares with the daemon.
struct Feed<'a> {
    tx: &'a SyncSender<Msg>,
    acks: &'a Sender<AckMsg>,
    metrics: &'a Metrics,
    limits: &'a Limits,
    idle_timeout: Duration,
    admit: &'a Admission,
    stop: &'a AtomicBool,
}

/// What a connection thread keeps between reads.
struct ConnState {
    /// Lines seen so far (the number of the last one).
    line_no: u64,
    /// The sender asked for acks.
    acking: bool,
    /// Valid records not sent to the worker yet.
    out: Vec<NewRecord>,
    /// When the last line was completed (or the connection opened).
    last_line: Instant,
}

impl ConnState {
    fn new() -> ConnState {
        ConnState {
            line_no: 0,
            acking: false,
            out: Vec::new(),
            last_line: Instant::now(),
        }
    }
}

fn connection(mut stream: TcpStream, peer: SocketAddr, id: u64, feed: &Feed<'_>) {
    let Feed {
        tx,
        acks,
        metrics,
        limits,
        idle_timeout,
        admit,
        stop,
    } = *feed;
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_read_timeout(Some(Duration::from_millis(200)));
    let mut split = LineSplitter::new(limits.max_record_bytes);
    let mut rejected: u64 = 0;
    // acks: off until the sender asks; `marked` is the last line number sent to the worker
    let mut st = ConnState::new();
    let mut marked: u64 = 0;
    let writer = stream.try_clone().ok();
    let mut buf = vec![0u8; 64 * 1024];
    let mut on_piece = |p: Piece<'_>, st: &mut ConnState| {
        st.line_no += 1;
        st.last_line = Instant::now();
        let line_no = st.line_no;
        let res = match p {
            Piece::TooLong => Err(FeedError::TooLong(limits.max_record_bytes)),
            Piece::Line(l) if l.iter().all(u8::is_ascii_whitespace) => return,
            Piece::Line(l) => {
                if let Some(on) = acks_request(l) {
                    // once on, acks stay on for the connection (`false` changes nothing)
                    if on && !st.acking {
                        match writer.as_ref().map(TcpStream::try_clone) {
                            Some(Ok(w)) => {
                                st.acking = acks.send(AckMsg::Open { id, stream: w }).is_ok();
                            }
                            Some(Err(e)) => tracing::warn!(
                                "roadctx serve: tcp {peer}: cannot acknowledge this connection: {e}"
                            ),
                            None => tracing::warn!(
                                "roadctx serve: tcp {peer}: cannot acknowledge this connection"
                            ),
                        }
                    }
                    return;
                }
                parse_line(l, limits).and_then(|r| admit.admit(&r).map(|()| r))
            }
        };
        metrics.received_tcp.inc_by(1);
        match res {
            Ok(r) => st.out.push(r),
            Err(e) => {
                metrics.rejected.inc_by(1);
                if matches!(e, FeedError::TooManySources { .. }) {
                    metrics.rejected_sources.inc_by(1);
                }
                rejected += 1;
                if st.acking {
                    let _ = acks.send(AckMsg::Reject {
                        id,
                        line: line_no,
                        error: e.to_string(),
                    });
                }
                if rejected <= LOG_REJECTS {
                    tracing::warn!("roadctx serve: tcp {peer}:{line_no}: {e}");
                } else if rejected == LOG_REJECTS + 1 {
                    tracing::warn!(
                        "roadctx serve: tcp {peer}: more rejections not logged (see /metrics)"
                    );
                }
            }
        }
    };
    let mut ended = false;
    loop {
        match stream.read(&mut buf) {
            Ok(0) => {
                split.finish(&mut |p| on_piece(p, &mut st));
                ended = true;
            }
            Ok(n) => {
                let data = buf.get(..n).unwrap_or_default();
                split.feed(data, &mut |p| on_piece(p, &mut st));
            }
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut
                    || e.kind() == std::io::ErrorKind::Interrupted =>
            {
                ended = stop.load(Ordering::Relaxed);
            }
            Err(e) => {
                tracing::warn!("roadctx serve: tcp {peer}: read failed: {e}");
                ended = true;
            }
        }
        if !ended && st.last_line.elapsed() >= idle_timeout {
            // a silent (or dripping) sender holds a connection slot: free it; a partial
            // line is dropped, everything before it is handled as at any other end
            if metrics.tcp_idle_closed.inc_by(1) < LOG_REJECTS {
                tracing::info!(
                    "roadctx serve: tcp {peer}: closed, no complete line for {} s",
                    idle_timeout.as_secs()
                );
            }
            ended = true;
        }
        let mark = (st.acking && (st.line_no > marked || ended)).then_some(TcpMark {
            conn: id,
            line: st.line_no,
            last: ended,
        });
        if !st.out.is_empty() || mark.is_some() {
            marked = st.line_no;
            let chunk = std::mem::take(&mut st.out);
            let sent = tx.send(Msg::Records {
                records: chunk,
                ack: None,
                tcp: mark,
            });
            if sent.is_err() {
                break;
            }
        }
        if ended {
            return;
        }
    }
    if st.acking {
        // the worker is gone: nothing more will be acknowledged
        let _ = acks.send(AckMsg::Close { id });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pieces(max: usize, chunks: &[&[u8]]) -> Vec<String> {
        let mut s = LineSplitter::new(max);
        let mut out = Vec::new();
        let mut f = |p: Piece<'_>| match p {
            Piece::Line(l) => out.push(String::from_utf8_lossy(l).into_owned()),
            Piece::TooLong => out.push("<too long>".into()),
        };
        for c in chunks {
            s.feed(c, &mut f);
        }
        s.finish(&mut f);
        out
    }

    #[test]
    fn lines_survive_chunk_boundaries() {
        assert_eq!(
            pieces(100, &[b"ab", b"c\nde", b"f\r\n", b"g"]),
            vec!["abc", "def", "g"]
        );
    }

    #[test]
    fn long_lines_are_skipped_to_their_newline() {
        assert_eq!(
            pieces(4, &[b"12345", b"678\nok\n", b"1234\n"]),
            vec!["<too long>", "ok", "1234"]
        );
        assert_eq!(pieces(4, &[b"123456789"]), vec!["<too long>"]);
        assert_eq!(pieces(4, &[b"12345\n"]), vec!["<too long>"]);
    }

    const R: &str =
        r#"{"ts":"2026-01-15T08:00:00Z","object":"v1","class":"car","lat":48.1,"lon":11.5}"#;

    #[test]
    fn messages_are_frames() {
        let limits = Limits {
            max_record_bytes: 1000,
            max_objects_per_frame: 2,
        };
        let msg = format!("{R}\nnot json\n");
        let admit = Admission::new(10, 2);
        let (ok, bad) = parse_message(msg.as_bytes(), &limits, &admit);
        assert_eq!(ok.len(), 1);
        assert_eq!(bad.len(), 1);
        assert_eq!(bad[0].0, 2);
        let msg = format!("{R}\n{R}\n{R}\n");
        let (ok, bad) = parse_message(msg.as_bytes(), &limits, &admit);
        assert!(ok.is_empty());
        assert!(matches!(
            bad[0].1,
            FeedError::MessageTooBig { count: 3, .. }
        ));
        let tight = Limits {
            max_record_bytes: 10,
            max_objects_per_frame: 2,
        };
        let (_, bad) = parse_message(R.as_bytes(), &tight, &admit);
        assert_eq!(bad[0].1, FeedError::TooLong(10));
    }
}
