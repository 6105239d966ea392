//! Acknowledgements to TCP senders that ask for them (the `{"acks":true}` line).
//!
//! One thread ([`run`]) owns the write side of every acknowledged connection. The
//! connection threads tell it about rejected lines, the worker tells it when a flush has
//! made a connection's lines durable; it writes one JSON line per message:
//!
//! - `{"ack":N}`: every line up to line N of this connection is handled: each record among
//!   them is durable in the store, or was rejected with a line below;
//! - `{"rejected":L,"error":"…"}`: line L was not stored, and why;
//! - `{"unreported_rejections":K}`: K rejections were not written (the sender did not read);
//! - `{"error":"…"}`: a store write failed; nothing after the last ack is stored, and the
//!   daemon closes the connection (the sender reconnects and sends again from its last ack).
//!
//! Writes never block ingest: the socket has a send timeout of 1 ms, a sender that does not
//! read gets its acks coalesced (acks are cumulative, only the newest is kept) and at most
//! [`MAX_QUEUED_REJECTIONS`] rejection lines queued, and a connection whose peer stops
//! reading is retried with a back-off, never waited for.

use std::collections::{HashMap, VecDeque};
use std::io::Write;
use std::net::{Shutdown, TcpStream};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// Rejection lines queued per connection before they are only counted.
pub const MAX_QUEUED_REJECTIONS: usize = 1024;

/// How long an ended connection may keep unwritten acks before it is closed anyway.
const CLOSE_GRACE: Duration = Duration::from_secs(10);

/// What the connection threads and the worker tell the ack thread.
#[derive(Debug)]
pub enum AckMsg {
    /// A connection asked for acks; `stream` is its write side.
    Open {
        /// The connection's id.
        id: u64,
        /// A clone of its socket.
        stream: TcpStream,
    },
    /// Line `line` was rejected.
    Reject {
        /// The connection's id.
        id: u64,
        /// 1-based line number.
        line: u64,
        /// Why.
        error: String,
    },
    /// Every line up to `line` is handled and its records are durable.
    Durable {
        /// The connection's id.
        id: u64,
        /// 1-based line number.
        line: u64,
    },
    /// A store write failed for lines of this connection: say so and close it.
    Failed {
        /// The connection's id.
        id: u64,
        /// The store's error.
        error: String,
    },
    /// The connection ended and its last lines are acknowledged: close once written.
    Close {
        /// The connection's id.
        id: u64,
    },
}

/// A line queued for a sender.
#[derive(Debug, Clone, PartialEq)]
enum Out {
    Ack(u64),
    Reject(u64, String),
    Unreported(u64),
    Error(String),
}

impl Out {
    fn line(&self) -> String {
        let text = |e: &str| serde_json::Value::from(e).to_string();
        match self {
            Out::Ack(n) => format!("{{\"ack\":{n}}}\n"),
            Out::Reject(l, e) => format!("{{\"rejected\":{l},\"error\":{}}}\n", text(e)),
            Out::Unreported(k) => format!("{{\"unreported_rejections\":{k}}}\n"),
            Out::Error(e) => format!("{{\"error\":{}}}\n", text(e)),
        }
    }
}

/// What is waiting to be written to one sender, bounded whatever the sender does.
#[derive(Debug, Default)]
pub struct Outbox {
    queue: VecDeque<Out>,
    rejections: usize,
    /// Rejections dropped since the queue overflowed.
    unreported: u64,
    /// The newest ack that arrived while the queue was full.
    late_ack: Option<u64>,
    /// The highest ack queued so far (an ack that covers nothing new is not sent).
    highest: u64,
}

impl Outbox {
    fn full(&self) -> bool {
        self.rejections >= MAX_QUEUED_REJECTIONS || self.unreported > 0 || self.late_ack.is_some()
    }

    /// Queues an ack (replacing a queued ack that nothing follows: acks are cumulative).
    pub fn ack(&mut self, n: u64) {
        if n <= self.highest {
            return;
        }
        self.highest = n;
        if self.full() {
            self.late_ack = Some(self.late_ack.map_or(n, |a| a.max(n)));
            return;
        }
        if let Some(Out::Ack(a)) = self.queue.back_mut() {
            *a = (*a).max(n);
        } else {
            self.queue.push_back(Out::Ack(n));
        }
    }

    /// Queues a rejection, or counts it when too many wait.
    pub fn reject(&mut self, line: u64, error: String) {
        if self.full() {
            self.unreported += 1;
            return;
        }
        self.rejections += 1;
        self.queue.push_back(Out::Reject(line, error));
    }

    fn error(&mut self, e: String) {
        self.queue.push_back(Out::Error(e));
    }

    /// The next line to write, in order; `None` when nothing waits.
    pub fn pop(&mut self) -> Option<String> {
        if let Some(o) = self.queue.pop_front() {
            if matches!(o, Out::Reject(..)) {
                self.rejections -= 1;
            }
            return Some(o.line());
        }
        if self.unreported > 0 {
            let k = std::mem::take(&mut self.unreported);
            return Some(Out::Unreported(k).line());
        }
        self.late_ack.take().map(|n| Out::Ack(n).line())
    }

    /// Lines waiting (at most [`MAX_QUEUED_REJECTIONS`] plus a few).
    pub fn len(&self) -> usize {
        self.queue.len() + (self.unreported > 0) as usize + self.late_ack.is_some() as usize
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

struct Conn {
    stream: TcpStream,
    out: Outbox,
    /// Bytes of a line the socket took only in part.
    partial: Vec<u8>,
    closing: Option<Instant>,
    failed: bool,
    next_try: Instant,
    backoff: Duration,
}

impl Conn {
    /// Writes what the socket takes now. `Err` means the connection is gone.
    fn write_some(&mut self) -> Result<(), ()> {
        loop {
            if self.partial.is_empty() {
                match self.out.pop() {
                    Some(l) => self.partial = l.into_bytes(),
                    None => return Ok(()),
                }
            }
            match self.stream.write(&self.partial) {
                Ok(0) => return Err(()),
                Ok(n) => {
                    self.partial.drain(..n.min(self.partial.len()));
                    self.backoff = Duration::from_millis(10);
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    // The peer does not read: try again later, never wait for it.
                    self.next_try = Instant::now() + self.backoff;
                    self.backoff = (self.backoff * 2).min(Duration::from_secs(1));
                    return Ok(());
                }
                Err(_) => return Err(()),
            }
        }
    }

    fn drained(&self) -> bool {
        self.partial.is_empty() && self.out.is_empty()
    }
}

fn handle(conns: &mut HashMap<u64, Conn>, m: AckMsg) {
    match m {
        AckMsg::Open { id, stream } => {
            // SO_SNDTIMEO: a write waits at most this long for room in the socket buffer
            let _ = stream.set_write_timeout(Some(Duration::from_millis(1)));
            conns.insert(
                id,
                Conn {
                    stream,
                    out: Outbox::default(),
                    partial: Vec::new(),
                    closing: None,
                    failed: false,
                    next_try: Instant::now(),
                    backoff: Duration::from_millis(10),
                },
            );
        }
        AckMsg::Reject { id, line, error } => {
            if let Some(c) = conns.get_mut(&id).filter(|c| !c.failed) {
                c.out.reject(line, error);
            }
        }
        AckMsg::Durable { id, line } => {
            if let Some(c) = conns.get_mut(&id).filter(|c| !c.failed) {
                c.out.ack(line);
            }
        }
        AckMsg::Failed { id, error } => {
            if let Some(c) = conns.get_mut(&id).filter(|c| !c.failed) {
                c.failed = true;
                c.out.error(error);
                c.closing = Some(Instant::now());
            }
        }
        AckMsg::Close { id } => {
            if let Some(c) = conns.get_mut(&id) {
                c.closing.get_or_insert_with(Instant::now);
            }
        }
    }
}

/// Writes what is due; drops connections that are gone or done.
fn write_due(conns: &mut HashMap<u64, Conn>, force: bool) {
    let now = Instant::now();
    conns.retain(|_, c| {
        if (force || c.next_try <= now) && !c.drained() && c.write_some().is_err() {
            return false;
        }
        match c.closing {
            Some(t) if c.drained() || t.elapsed() > CLOSE_GRACE => {
                // the connection thread is gone (or the store failed): end it here
                let _ = c.stream.shutdown(Shutdown::Both);
                false
            }
            _ => true,
        }
    });
}

/// The ack thread: runs until every sender of `rx` is gone, then writes what it can for
/// up to a second and closes the remaining connections.
pub fn run(rx: Receiver<AckMsg>) {
    let mut conns: HashMap<u64, Conn> = HashMap::new();
    loop {
        let wait = if conns.values().any(|c| !c.drained()) {
            Duration::from_millis(10)
        } else {
            Duration::from_millis(200)
        };
        match rx.recv_timeout(wait) {
            Ok(m) => handle(&mut conns, m),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        while let Ok(m) = rx.try_recv() {
            handle(&mut conns, m);
        }
        write_due(&mut conns, false);
    }
    let t0 = Instant::now();
    while conns.values().any(|c| !c.drained()) && t0.elapsed() < Duration::from_secs(1) {
        write_due(&mut conns, true);
        std::thread::sleep(Duration::from_millis(5));
    }
    for c in conns.values() {
        let _ = c.stream.shutdown(Shutdown::Both);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drain(o: &mut Outbox) -> Vec<String> {
        std::iter::from_fn(|| o.pop())
            .map(|l| l.trim_end().to_string())
            .collect()
    }

    #[test]
    fn acks_coalesce_and_keep_their_place_after_rejections() {
        let mut o = Outbox::default();
        o.ack(3);
        o.ack(5);
        o.reject(6, "bad".into());
        o.ack(9);
        o.ack(12);
        assert_eq!(o.pop().as_deref(), Some("{\"ack\":5}\n"));
        o.ack(5); // covers nothing new (the end of a connection repeats its last line)
        o.ack(12);
        assert_eq!(
            drain(&mut o),
            vec![r#"{"rejected":6,"error":"bad"}"#, r#"{"ack":12}"#]
        );
        assert!(o.is_empty());
    }

    #[test]
    fn a_sender_that_never_reads_costs_bounded_memory() {
        let mut o = Outbox::default();
        for i in 0..100_000u64 {
            o.reject(2 * i + 1, "bad".into());
            o.ack(2 * i + 2);
        }
        assert!(o.len() <= 2 * MAX_QUEUED_REJECTIONS + 2, "{}", o.len());
        let lines = drain(&mut o);
        // nothing reported out of order: the last line is the newest ack, after the count
        assert_eq!(lines.last().map(String::as_str), Some(r#"{"ack":200000}"#));
        let unreported = &lines[lines.len() - 2];
        let k: serde_json::Value = serde_json::from_str(unreported).unwrap();
        assert_eq!(
            k["unreported_rejections"].as_u64(),
            Some(100_000 - MAX_QUEUED_REJECTIONS as u64)
        );
    }
}
