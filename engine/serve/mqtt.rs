//! The MQTT side of the daemon, the one module of the project that talks MQTT (rumqttc's
//! synchronous client, MQTT 3.1.1).
//!
//! - Records: the `records_topic` filter is subscribed with QoS 1 on a persistent session and
//!   manual acknowledgement: a message is acknowledged to the broker only after its records
//!   are flushed to the store, so a message acknowledged is a message stored, and one that
//!   was not (the daemon stopped or crashed first) is delivered again by the broker.
//! - Events: published with QoS 1 under `<events_topic>/<rule>`; each is stored first with
//!   an outbox entry ([`crate::store::Store::put_events_unpublished`]) that the broker's
//!   PUBACK for it removes. What the client's queue could not take (the broker away for
//!   long) is published from the outbox once the connection is up again, and what is left at
//!   a stop at the next start: at least once, even across a SIGKILL (a transition can then
//!   come twice).
//! - Status: `<status_topic>` holds `online` (retained) while connected; the broker publishes
//!   the retained last will `offline` if the daemon dies, and the daemon publishes it itself
//!   on a clean shutdown.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rumqttc::{
    Client, Event, LastWill, MqttOptions, Outgoing, Packet, Publish, QoS, RecvTimeoutError,
};

use super::admit::Admission;
use super::config::MqttSection;
use super::feed::{parse_message, FeedError, Limits};
use super::metrics::Metrics;
use super::{Msg, ServeError};

/// Largest MQTT packet sent, and the largest record message taken (the application
/// limit: a larger one is dropped, acknowledged and counted).
const MAX_PACKET: usize = 8 * 1024 * 1024;

/// Largest MQTT packet the client reads: the protocol's own maximum (remaining length
/// 268,435,455 bytes), so no message the broker delivers makes the client drop the
/// connection (it would come again on the persistent session, forever). The broker's
/// `max_packet_size` keeps what it delivers, and so the memory one message takes, small.
const MAX_INCOMING: usize = 268_435_455;

/// Oversized messages logged before the log goes quiet (they are still counted).
const LOG_OVERSIZED: u64 = 100;

/// The largest record message taken under `limits`: a full frame of records of the
/// largest size, at least 64 KiB, at most 8 MiB.
pub fn max_message_bytes(limits: &Limits) -> usize {
    (limits.max_record_bytes + 1)
        .saturating_mul(limits.max_objects_per_frame)
        .clamp(64 * 1024, MAX_PACKET)
}

/// A received message, to be acknowledged once its records are stored.
#[derive(Debug)]
pub struct Ack(Publish);

/// Called with an event's outbox key once the broker acknowledged (PUBACK) its publish.
pub type OnPublished = Arc<dyn Fn(&[u8]) + Send + Sync>;

/// The outbox keys of the QoS 1 publishes queued to the client, in the order queued (`None`
/// for a publish without one: the status). The client's event loop takes requests in that
/// order and reports each first send as `Outgoing::Publish(pkid)`: the connection thread
/// pairs the two, and a PUBACK of that packet id marks the key published.
type Sent = Arc<Mutex<VecDeque<Option<Vec<u8>>>>>;

/// The outbox keys handed to the client and not yet acknowledged by the broker: queued, or
/// sent and waiting for the PUBACK (the client sends them again after a reconnect). An
/// outbox entry not in it was never handed over, or its PUBACK just came.
type Queued = Arc<Mutex<HashSet<Vec<u8>>>>;

/// Queues a QoS 1 publish and notes its mark in `sent`, under `sent`'s lock so that the
/// order in `sent` is the order of the client's queue.
fn publish_marked(
    client: &Client,
    sent: &Sent,
    queued: &Queued,
    topic: String,
    retain: bool,
    payload: Vec<u8>,
    mark: Option<Vec<u8>>,
) -> bool {
    let Ok(mut q) = sent.lock() else {
        return false;
    };
    let ok = client
        .try_publish(topic, QoS::AtLeastOnce, retain, payload)
        .is_ok();
    if ok {
        if let (Some(m), Ok(mut set)) = (&mark, queued.lock()) {
            set.insert(m.clone());
        }
        q.push_back(mark);
    }
    ok
}

/// Publishes events and acknowledges messages; cheap to clone.
#[derive(Clone)]
pub struct Publisher {
    client: Client,
    events_topic: String,
    sent: Sent,
    queued: Queued,
}

impl Publisher {
    /// Queues an event with QoS 1; false when the client's queue is full (the event is
    /// still in the store). `mark`: its outbox key, reported to the connection's
    /// [`OnPublished`] once the broker acknowledged it.
    pub fn event(&self, rule: &str, payload: Vec<u8>, mark: Option<Vec<u8>>) -> bool {
        let topic = format!("{}/{}", self.events_topic, topic_safe(rule));
        publish_marked(
            &self.client,
            &self.sent,
            &self.queued,
            topic,
            false,
            payload,
            mark,
        )
    }

    /// Whether the publish of this outbox key is with the client: queued or sent and not yet
    /// acknowledged.
    pub fn is_queued(&self, mark: &[u8]) -> bool {
        self.queued.lock().is_ok_and(|s| s.contains(mark))
    }

    /// Acknowledges a stored message to the broker.
    pub fn ack(&self, ack: &Ack) {
        if let Err(e) = self.client.ack(&ack.0) {
            tracing::warn!("roadctx serve: mqtt: cannot acknowledge a message: {e}");
        }
    }
}

fn topic_safe(s: &str) -> String {
    s.chars()
        .map(|c| if matches!(c, '+' | '#' | '/') { '_' } else { c })
        .collect()
}

/// The running MQTT connection.
pub struct Mqtt {
    client: Client,
    sent: Sent,
    queued: Queued,
    status_topic: String,
    thread: std::thread::JoinHandle<()>,
    closing: Arc<AtomicBool>,
    forwarding_stopped: Arc<AtomicBool>,
    /// What the worker uses.
    pub publisher: Publisher,
}

fn read_password(cfg: &MqttSection) -> Result<Option<String>, ServeError> {
    if let Some(f) = &cfg.password_file {
        // A regular file of at most 64 KiB, read with that limit (never a FIFO or a device).
        let s = roadctx_grammar::fsread::read_text(f, 64 << 10).map_err(|e| ServeError::Mqtt {
            reason: format!("`mqtt.password_file`: {e}"),
        })?;
        return Ok(Some(s.lines().next().unwrap_or("").to_string()));
    }
    Ok(cfg.password.clone())
}

#[cfg(feature = "tls")]
fn set_tls(opts: &mut MqttOptions, cfg: &MqttSection) -> Result<(), ServeError> {
    let Some(t) = &cfg.tls else { return Ok(()) };
    let read = |p: &std::path::Path| {
        roadctx_grammar::fsread::read_limited(p, 1 << 20).map_err(|e| ServeError::Mqtt {
            reason: format!("TLS file: {e}"),
        })
    };
    let ca = read(&t.ca_file)?;
    let client_auth = match (&t.client_cert_file, &t.client_key_file) {
        (Some(c), Some(k)) => Some((read(c)?, read(k)?)),
        _ => None,
    };
    // rustls with ring as its only crypto provider (not aws-lc-rs: a long C build with cmake);
    // rustls 0.23.48 deprecates ring's provider only for lacking post-quantum key exchange.
    // Already installed is fine.
    #[allow(deprecated)]
    let _ = rustls::crypto::ring::default_provider().install_default();
    opts.set_transport(rumqttc::Transport::tls(ca, client_auth, None));
    Ok(())
}

#[cfg(not(feature = "tls"))]
fn set_tls(_opts: &mut MqttOptions, cfg: &MqttSection) -> Result<(), ServeError> {
    if cfg.tls.is_some() {
        return Err(ServeError::Mqtt {
            reason: "`[mqtt.tls]` is set but this build has no TLS; rebuild with `--features tls`"
                .into(),
        });
    }
    Ok(())
}

/// Connects (in the background: the client reconnects by itself) and starts the thread
/// that drives the connection and forwards records to the worker; `published` is told the
/// outbox key of every event the broker acknowledged.
pub fn start(
    cfg: &MqttSection,
    tx: SyncSender<Msg>,
    metrics: Arc<Metrics>,
    limits: Limits,
    admit: Arc<Admission>,
    stop: Arc<AtomicBool>,
    published: OnPublished,
) -> Result<Mqtt, ServeError> {
    let mut opts = MqttOptions::new(cfg.client_id.clone(), cfg.host.clone(), cfg.port);
    opts.set_keep_alive(Duration::from_secs(cfg.keep_alive_s.max(5)));
    opts.set_clean_session(false);
    opts.set_manual_acks(true);
    opts.set_max_packet_size(MAX_INCOMING, MAX_PACKET);
    let max_message = max_message_bytes(&limits);
    opts.set_last_will(LastWill::new(
        cfg.status_topic.clone(),
        "offline",
        QoS::AtLeastOnce,
        true,
    ));
    if let Some(user) = &cfg.username {
        opts.set_credentials(user.clone(), read_password(cfg)?.unwrap_or_default());
    }
    set_tls(&mut opts, cfg)?;
    let (client, mut conn) = Client::new(opts, 1024);
    let closing = Arc::new(AtomicBool::new(false));
    let forwarding_stopped = Arc::new(AtomicBool::new(false));
    let sent: Sent = Arc::default();
    let queued: Queued = Arc::default();
    let (c2, cl2, fs2) = (client.clone(), closing.clone(), forwarding_stopped.clone());
    let (sent2, queued2) = (sent.clone(), queued.clone());
    let records_topic = cfg.records_topic.clone();
    let status_topic = cfg.status_topic.clone();
    let broker = format!("{}:{}", cfg.host, cfg.port);
    let thread = std::thread::Builder::new()
        .name("mqtt".into())
        .spawn(move || {
            let mut was_up = false;
            // the last connection error logged: a broker that refuses us is logged once per
            // distinct reason, not every retry
            let mut last_err: Option<String> = None;
            let mut closing_since: Option<Instant> = None;
            // packet id → outbox key of the QoS 1 publishes sent and not yet acknowledged
            let mut inflight: HashMap<u16, Option<Vec<u8>>> = HashMap::new();
            loop {
                if stop.load(Ordering::Relaxed) {
                    fs2.store(true, Ordering::Relaxed);
                }
                if cl2.load(Ordering::Relaxed) && closing_since.is_none() {
                    closing_since = Some(Instant::now());
                }
                if closing_since.is_some_and(|t| t.elapsed() > Duration::from_secs(3)) {
                    break;
                }
                match conn.recv_timeout(Duration::from_millis(100)) {
                    Ok(Ok(Event::Incoming(Packet::ConnAck(_)))) => {
                        was_up = true;
                        last_err = None;
                        metrics.mqtt_connected.set(1);
                        tracing::info!("roadctx serve: mqtt: connected to {broker}");
                        if let Some(t) = &records_topic {
                            if let Err(e) = c2.try_subscribe(t.clone(), QoS::AtLeastOnce) {
                                tracing::error!("roadctx serve: mqtt: cannot subscribe to `{t}`: {e}");
                            }
                        }
                        let _ = publish_marked(
                            &c2,
                            &sent2,
                            &queued2,
                            status_topic.clone(),
                            true,
                            b"online".to_vec(),
                            None,
                        );
                    }
                    Ok(Ok(Event::Outgoing(Outgoing::Publish(pkid)))) => {
                        // a packet id still in flight is a retransmission after a reconnect
                        if let std::collections::hash_map::Entry::Vacant(e) = inflight.entry(pkid)
                        {
                            let mark = sent2.lock().ok().and_then(|mut q| q.pop_front());
                            e.insert(mark.flatten());
                        }
                    }
                    Ok(Ok(Event::Incoming(Packet::PubAck(a)))) => {
                        if let Some(Some(key)) = inflight.remove(&a.pkid) {
                            // out of the outbox first, then out of the set: an entry is
                            // never both in the outbox and free to be handed over again
                            published(&key);
                            if let Ok(mut set) = queued2.lock() {
                                set.remove(&key);
                            }
                        }
                    }
                    Ok(Ok(Event::Incoming(Packet::Publish(p)))) => {
                        if fs2.load(Ordering::Relaxed) {
                            // Not acknowledged: the broker delivers it again next time.
                            continue;
                        }
                        if p.payload.len() > max_message {
                            // dropped, and acknowledged in turn so the broker lets it go
                            let n = metrics.mqtt_oversized.inc_by(1);
                            metrics.rejected.inc_by(1);
                            if n < LOG_OVERSIZED {
                                tracing::warn!(
                                    "roadctx serve: mqtt `{}`: message of {} bytes dropped, more than the limit of {max_message} bytes",
                                    p.topic,
                                    p.payload.len()
                                );
                            }
                            let msg = Msg::Records {
                                records: Vec::new(),
                                ack: Some(Ack(p)),
                                tcp: None,
                            };
                            if tx.send(msg).is_err() {
                                break;
                            }
                            continue;
                        }
                        let (records, bad) = parse_message(&p.payload, &limits, &admit);
                        let n = (records.len() + bad.len()) as u64;
                        metrics.received_mqtt.inc_by(n);
                        for (line, e) in &bad {
                            metrics.rejected.inc_by(1);
                            if matches!(e, FeedError::TooManySources { .. }) {
                                metrics.rejected_sources.inc_by(1);
                            }
                            tracing::warn!("roadctx serve: mqtt `{}`:{line}: {e}", p.topic);
                        }
                        let msg = Msg::Records {
                            records,
                            ack: Some(Ack(p)),
                            tcp: None,
                        };
                        if tx.send(msg).is_err() {
                            break;
                        }
                    }
                    Ok(Ok(Event::Outgoing(Outgoing::Disconnect))) => {
                        // Let the disconnect packet leave before the connection drops.
                        let _ = conn.recv_timeout(Duration::from_millis(100));
                        break;
                    }
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => {
                        metrics.mqtt_connected.set(0);
                        if closing_since.is_some() {
                            break;
                        }
                        let msg = e.to_string();
                        if was_up {
                            tracing::warn!("roadctx serve: mqtt: connection to {broker} lost: {msg}; reconnecting");
                            was_up = false;
                        } else if last_err.as_deref() != Some(msg.as_str()) {
                            tracing::warn!("roadctx serve: mqtt: cannot connect to {broker}: {msg}; retrying");
                        }
                        last_err = Some(msg);
                        std::thread::sleep(Duration::from_millis(500));
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            metrics.mqtt_connected.set(0);
        })
        .map_err(|e| ServeError::Mqtt {
            reason: format!("cannot start the mqtt thread: {e}"),
        })?;
    Ok(Mqtt {
        publisher: Publisher {
            client: client.clone(),
            events_topic: cfg.events_topic.clone(),
            sent: sent.clone(),
            queued: queued.clone(),
        },
        client,
        sent,
        queued,
        status_topic: cfg.status_topic.clone(),
        thread,
        closing,
        forwarding_stopped,
    })
}

impl Mqtt {
    /// Waits (at most `timeout`) until no more records are forwarded to the worker.
    pub fn wait_forwarding_stopped(&self, timeout: Duration) {
        let t0 = Instant::now();
        while !self.forwarding_stopped.load(Ordering::Relaxed) && t0.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Publishes the retained `offline` status, disconnects and joins the thread.
    pub fn shutdown(self) {
        let _ = publish_marked(
            &self.client,
            &self.sent,
            &self.queued,
            self.status_topic.clone(),
            true,
            b"offline".to_vec(),
            None,
        );
        let _ = self.client.try_disconnect();
        self.closing.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}
