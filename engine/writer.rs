//! Store writes off the frame path: a writer thread takes frames (their records and the
//! events they produced) over a bounded queue and writes each group of queued frames as one
//! batch, then makes it durable with one flush (group commit).
//!
//! The frame thread only waits when the queue is full (backpressure: memory stays bounded by
//! the queue's frames); a frame is durable once [`FrameWriter::durable`] reaches its number
//! (or [`FrameWriter::wait_durable`] returns), and everything submitted is durable when
//! [`FrameWriter::finish`] returns `Ok`. A frame's records and events are written in the same
//! group, records first, frames in the order submitted. After a store error the writer stops:
//! nothing submitted after the last durable frame is claimed, and the next
//! [`FrameWriter::submit`] (or `finish`) returns the error.

use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::store::{NewRecord, Store};

/// One stored event message: id, time (µs), JSON bytes (as [`Store::put_events`] takes).
pub type EventRow = (String, i64, Vec<u8>);

/// How the writer groups frames.
#[derive(Debug, Clone, Copy)]
pub struct WriterConfig {
    /// Frames the queue holds before [`FrameWriter::submit`] waits.
    pub queue_frames: usize,
    /// Most frames written (and flushed) as one group.
    pub max_frames_per_group: usize,
    /// How often the writer looks at the queue. It is not woken by each frame, so a frame's
    /// hand-off never switches to the writer in the middle of the frame thread's work (on a
    /// unit with two cores that switch was the frame's p99); a frame waits up to this long,
    /// plus the write and the flush, to be durable.
    pub group_wait: Duration,
}

impl Default for WriterConfig {
    fn default() -> Self {
        WriterConfig {
            queue_frames: 64,
            max_frames_per_group: 32,
            group_wait: Duration::from_millis(20),
        }
    }
}

/// Why the writer stopped.
#[derive(Debug, Clone, thiserror::Error)]
#[error("cannot write to store `{store}`: {msg}")]
pub struct WriterError {
    store: String,
    msg: String,
}

/// What the writer did, for the run's summary and the benchmark.
#[derive(Debug, Clone, Default)]
pub struct WriterStats {
    /// Frames written and flushed.
    pub frames: u64,
    /// Groups (one write and one flush each).
    pub groups: u64,
    /// Time from submit to durable, per frame: a histogram in 0.1 ms steps up to 10 s.
    waits: Vec<u32>,
    /// Longest wait, ms.
    pub max_wait_ms: f64,
    /// Frame calls to [`FrameWriter::submit`] that found the queue full and waited.
    pub full_waits: u64,
}

const STEP_MS: f64 = 0.1;
const STEPS: usize = 100_000;

impl WriterStats {
    fn observe(&mut self, ms: f64) {
        if self.waits.is_empty() {
            self.waits = vec![0; STEPS];
        }
        let i = ((ms / STEP_MS) as usize).min(STEPS - 1);
        self.waits[i] += 1;
        self.max_wait_ms = self.max_wait_ms.max(ms);
    }

    /// The `p` quantile (0..=1) of the submit-to-durable wait in ms (to 0.1 ms; 0 without
    /// frames).
    pub fn wait_quantile_ms(&self, p: f64) -> f64 {
        let n: u64 = self.waits.iter().map(|&c| u64::from(c)).sum();
        if n == 0 {
            return 0.0;
        }
        let want = ((n as f64 * p).ceil() as u64).clamp(1, n);
        let mut seen = 0u64;
        for (i, &c) in self.waits.iter().enumerate() {
            seen += u64::from(c);
            if seen >= want {
                return (i as f64 + 1.0) * STEP_MS;
            }
        }
        self.max_wait_ms
    }
}

struct Job {
    seq: u64,
    records: Vec<NewRecord>,
    events: Vec<EventRow>,
    sent: Instant,
}

#[derive(Default)]
struct State {
    durable: u64,
    error: Option<String>,
    stats: WriterStats,
}

struct Shared {
    state: Mutex<State>,
    changed: Condvar,
}

/// A writer thread over a [`Store`]; see the module docs.
pub struct FrameWriter {
    tx: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<()>>,
    shared: Arc<Shared>,
    next_seq: u64,
    store_path: String,
    full_waits: u64,
}

impl FrameWriter {
    /// Starts the writer thread.
    pub fn new(store: Store, cfg: WriterConfig) -> FrameWriter {
        let (tx, rx) = sync_channel(cfg.queue_frames.max(1));
        let shared = Arc::new(Shared {
            state: Mutex::new(State::default()),
            changed: Condvar::new(),
        });
        let store_path = store.path().display().to_string();
        let sh = shared.clone();
        let max = cfg.max_frames_per_group.max(1);
        let wait = cfg.group_wait;
        let thread = std::thread::Builder::new()
            .name("roadctx-writer".into())
            .spawn(move || write_loop(&store, &rx, &sh, max, wait))
            .ok();
        if thread.is_none() {
            if let Ok(mut st) = shared.state.lock() {
                st.error = Some("cannot start the writer thread".into());
            }
        }
        FrameWriter {
            tx: thread.is_some().then_some(tx),
            thread,
            shared,
            next_seq: 0,
            store_path,
            full_waits: 0,
        }
    }

    fn error(&self) -> WriterError {
        let msg = self
            .shared
            .state
            .lock()
            .ok()
            .and_then(|s| s.error.clone())
            .unwrap_or_else(|| "the writer thread stopped".into());
        WriterError {
            store: self.store_path.clone(),
            msg,
        }
    }

    /// Queues one frame's records and events; waits only while the queue is full. Returns
    /// the frame's number (durable once [`FrameWriter::durable`] reaches it).
    pub fn submit(
        &mut self,
        records: Vec<NewRecord>,
        events: Vec<EventRow>,
    ) -> Result<u64, WriterError> {
        let Some(tx) = &self.tx else {
            return Err(self.error());
        };
        self.next_seq += 1;
        let job = Job {
            seq: self.next_seq,
            records,
            events,
            sent: Instant::now(),
        };
        let sent = match tx.try_send(job) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(job)) => {
                self.full_waits += 1;
                tx.send(job).map_err(|_| ())
            }
            Err(TrySendError::Disconnected(_)) => Err(()),
        };
        match sent {
            Ok(()) => Ok(self.next_seq),
            Err(()) => {
                self.tx = None;
                Err(self.error())
            }
        }
    }

    /// The number of the newest frame known durable (0 before the first).
    pub fn durable(&self) -> u64 {
        self.shared.state.lock().map_or(0, |s| s.durable)
    }

    /// Waits until frame `seq` is durable (or the writer failed), at most `timeout`; true
    /// when it is durable.
    pub fn wait_durable(&self, seq: u64, timeout: Duration) -> bool {
        let Ok(g) = self.shared.state.lock() else {
            return false;
        };
        match self
            .shared
            .changed
            .wait_timeout_while(g, timeout, |s| s.durable < seq && s.error.is_none())
        {
            Ok((s, _)) => s.durable >= seq,
            Err(_) => false,
        }
    }

    /// Writes and flushes everything queued, stops the thread and returns what it did; an
    /// error when any frame could not be made durable.
    pub fn finish(mut self) -> Result<WriterStats, WriterError> {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let (durable, error, mut stats) = match self.shared.state.lock() {
            Ok(s) => (s.durable, s.error.clone(), s.stats.clone()),
            Err(_) => (
                0,
                Some("writer state poisoned".into()),
                WriterStats::default(),
            ),
        };
        stats.full_waits = self.full_waits;
        match error {
            Some(_) => Err(self.error()),
            None if durable < self.next_seq => Err(self.error()),
            None => Ok(stats),
        }
    }
}

impl Drop for FrameWriter {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn write_loop(store: &Store, rx: &Receiver<Job>, shared: &Shared, max: usize, wait: Duration) {
    let mut group: Vec<Job> = Vec::with_capacity(max);
    let mut records: Vec<NewRecord> = Vec::new();
    let mut closed = false;
    while !closed {
        while group.len() < max {
            match rx.try_recv() {
                Ok(j) => group.push(j),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    closed = true;
                    break;
                }
            }
        }
        if group.is_empty() {
            if !closed {
                std::thread::sleep(wait);
            }
            continue;
        }
        records.clear();
        for j in &mut group {
            records.append(&mut j.records);
        }
        let mut result = store.write_batch(&records).map(|_| ());
        for j in &group {
            if result.is_err() {
                break;
            }
            if !j.events.is_empty() {
                result = store.write_events(&j.events);
            }
        }
        let result = result.and_then(|()| store.flush());
        let Ok(mut st) = shared.state.lock() else {
            return;
        };
        match result {
            Ok(()) => {
                let now = Instant::now();
                for j in &group {
                    st.stats.observe((now - j.sent).as_secs_f64() * 1e3);
                }
                st.stats.frames += group.len() as u64;
                st.stats.groups += 1;
                st.durable = group.last().map_or(st.durable, |j| j.seq);
                group.clear();
                shared.changed.notify_all();
            }
            Err(e) => {
                st.error = Some(e.to_string());
                shared.changed.notify_all();
                // the receiver goes with this thread: the next submit sees the error
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::StoreConfig;

    #[test]
    fn every_submitted_frame_is_durable_after_finish() {
        let dir = std::env::temp_dir().join(format!("roadctx-writer-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let mut w = FrameWriter::new(
            store.clone(),
            WriterConfig {
                queue_frames: 2,
                max_frames_per_group: 3,
                group_wait: Duration::from_millis(1),
            },
        );
        for f in 0..20u32 {
            let line = format!(
                r#"{{"ts":"2026-01-15T08:00:{:02}.{}00Z","object":"v1","class":"car","lat":48.1,"lon":11.5,"frame":{f}}}"#,
                f / 10,
                f % 10
            );
            let rec = NewRecord::from_line(&line).unwrap();
            let ev = vec![(format!("e{f}"), i64::from(f), b"{}".to_vec())];
            assert_eq!(w.submit(vec![rec], ev).unwrap(), u64::from(f) + 1);
        }
        assert!(w.wait_durable(5, Duration::from_secs(10)));
        let stats = w.finish().unwrap();
        assert_eq!(stats.frames, 20);
        assert!(stats.groups >= 7, "{stats:?}");
        assert!(stats.wait_quantile_ms(0.99) > 0.0);
        assert_eq!(store.stats().unwrap().records, 20);
        assert_eq!(store.events_between(i64::MIN, i64::MAX).unwrap().len(), 20);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
