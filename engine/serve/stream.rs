//! `GET /api/v1/stream`: server-sent events of what the unit sees, as it sees it. Every
//! stored batch sends `event: objects` (the newest frame of every source, as
//! `/api/v1/objects` gives it), every published transition `event: transition` (the event
//! message as stored and sent over MQTT).
//!
//! The daemon never waits for a client: each subscriber has a bounded queue of
//! [`QUEUE`] messages, filled with `try_send`; a client whose queue is full (it reads slower
//! than the unit perceives) is dropped, and its connection closed. At most
//! [`MAX_STREAMS`] clients at once; one more is answered 503. Nothing is built when nobody
//! listens.

use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Mutex, OnceLock};

/// Stream clients at once.
pub const MAX_STREAMS: usize = 16;

/// Messages queued per client before it counts as too slow and is dropped.
pub const QUEUE: usize = 256;

/// The stream's subscribers.
#[derive(Debug, Default)]
pub struct Streams {
    subs: Mutex<Vec<SyncSender<Vec<u8>>>>,
    /// Wakes the HTTP loop when a message is queued, so it goes out at once.
    waker: OnceLock<Arc<mio::Waker>>,
}

impl Streams {
    /// A new subscriber's queue; `None` when [`MAX_STREAMS`] are open.
    pub fn subscribe(&self) -> Option<Receiver<Vec<u8>>> {
        let mut g = self.subs.lock().ok()?;
        if g.len() >= MAX_STREAMS {
            return None;
        }
        let (tx, rx) = mpsc::sync_channel(QUEUE);
        g.push(tx);
        Some(rx)
    }

    /// The HTTP loop's waker, woken after each message queued.
    pub fn set_waker(&self, waker: Arc<mio::Waker>) {
        let _ = self.waker.set(waker);
    }

    /// Whether anyone listens (so the caller can skip building a message).
    pub fn active(&self) -> bool {
        self.subs.lock().is_ok_and(|g| !g.is_empty())
    }

    /// Sends `event` with `data` (one line of JSON) to every subscriber; one whose queue is
    /// full, or whose connection is gone, is dropped.
    pub fn publish(&self, event: &str, data: &str) {
        let Ok(mut g) = self.subs.lock() else { return };
        if g.is_empty() {
            return;
        }
        let msg = format!("event: {event}\ndata: {data}\n\n").into_bytes();
        g.retain(|s| s.try_send(msg.clone()).is_ok());
        drop(g);
        if let Some(w) = self.waker.get() {
            let _ = w.wake();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_slow_subscriber_is_dropped_and_the_others_keep_theirs() {
        let s = Streams::default();
        let slow = s.subscribe().unwrap();
        let fast = s.subscribe().unwrap();
        for i in 0..QUEUE + 1 {
            s.publish("objects", &format!("{{\"n\":{i}}}"));
            // the fast one reads every message as it comes
            assert!(fast.try_recv().is_ok(), "message {i}");
        }
        // the slow one got the first QUEUE, then was dropped
        assert_eq!(slow.try_iter().count(), QUEUE);
        assert!(slow.recv().is_err(), "still subscribed");
        s.publish("objects", "{}");
        assert_eq!(
            std::str::from_utf8(&fast.try_recv().unwrap()).unwrap(),
            "event: objects\ndata: {}\n\n"
        );
        for _ in 0..MAX_STREAMS - 1 {
            assert!(s.subscribe().is_some());
        }
        assert!(s.subscribe().is_none(), "more than MAX_STREAMS");
    }
}
