//! The roadside-unit daemon (`roadctx serve`): live record feeds → store → rules → events.
//!
//! Threads and what they own:
//! - `tcp` (one per connection, [`feed`]) and `mqtt` ([`mqtt`]) validate records and send
//!   them to the worker over one bounded channel (backpressure, not unbounded memory);
//! - `acks` writes acknowledgements to the TCP senders that asked for them ([`acks`]);
//! - the worker batches records (up to `store.batch_max`, at most `store.batch_wait_ms`),
//!   writes each batch to the store (flushed = accepted), acknowledges the MQTT messages and
//!   TCP lines it held, feeds the records to the current [`rules::Evaluator`] in event-time order, and
//!   stores and publishes every transition once; on start it first replays the store's
//!   last rule horizon through the rules ([`replay`]), so a kill loses no event;
//! - `reload` polls the rules folder, checks a changed set and hands a good one to the
//!   worker, which swaps it between batches ([`rules`]);
//! - `http` answers `/health`, `/metrics`, `/events`, the JSON API under `/api/v1/` reading
//!   the live store and the dashboard at `/` ([`http`], [`api`]).
//!
//! Shutdown (SIGTERM or SIGINT in the CLI, or the `stop` flag of [`run`]): the feeds stop
//! taking records, the worker drains and flushes what it has, the store is flushed, the
//! retained status becomes `offline` and the broker connection is closed.
//! Wall-clock time is used here and in [`metrics`] only; rules see event time.
//! The daemon logs through `tracing` (the `roadctx` binary installs the subscriber; a
//! program embedding [`run`] installs its own to see the log).

pub mod acks;
pub mod admit;
pub mod api;
pub mod config;
pub mod dashboard;
#[cfg(feature = "parquet")]
pub mod export;
pub mod feed;
pub mod http;
pub mod live;
pub mod metrics;
pub mod mqtt;
pub mod notify;
pub mod replay;
pub mod sensors;
pub mod series;
pub mod stream;
pub mod tls;

use std::collections::VecDeque;
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::flow::rules::{self, EvaluatorFactory, LoadError};
use config::Config;
use feed::Limits;
use metrics::Metrics;

use crate::store::{NewRecord, Store, StoreConfig};

/// Why the daemon could not start (or stopped).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServeError {
    /// The configuration names a file or folder that is not as it must be.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// The store could not be opened.
    #[error(transparent)]
    Open(#[from] crate::store::OpenError),
    /// A listener could not bind.
    #[error("cannot listen on `{addr}` for {what}: {reason}")]
    Bind {
        /// The address.
        addr: String,
        /// Which listener.
        what: &'static str,
        /// The I/O error.
        reason: String,
    },
    /// MQTT set-up failed.
    #[error("mqtt: {reason}")]
    Mqtt {
        /// What went wrong.
        reason: String,
    },
    /// A thread could not be started.
    #[error("cannot start the {0} thread")]
    Thread(&'static str),
    /// The final flush failed.
    #[error(transparent)]
    Write(#[from] crate::store::WriteError),
    /// The rules folder of the configuration does not exist.
    #[error("rules folder `{0}` (`rules.dir`) does not exist")]
    RulesDir(String),
    /// No rule could be loaded at start and the configuration does not allow that.
    #[error("no rule loaded from `{dir}`: {reason}; the daemon does not start without rules unless `[rules]` says `allow_no_rules = true` (or `--allow-no-rules` is given)")]
    NoRules {
        /// The rules folder.
        dir: String,
        /// Why nothing was loaded.
        reason: String,
    },
    /// The daemon stopped after a store write had failed during its run (disk full, I/O
    /// error), even if later writes went through: what it did accept is durable, what it did
    /// not was never acknowledged.
    #[error("stopped with the store degraded: {0}")]
    Degraded(String),
}

/// What travels from the feeds to the worker.
#[derive(Debug)]
pub enum Msg {
    /// Validated records; `ack` is the MQTT message to acknowledge once they are stored.
    Records {
        /// The records.
        records: Vec<NewRecord>,
        /// The message they came in, if over MQTT.
        ack: Option<mqtt::Ack>,
        /// The TCP lines they end, if the connection asked for acks.
        tcp: Option<feed::TcpMark>,
    },
    /// Flush everything received so far, then answer.
    Drain(mpsc::Sender<()>),
}

/// Totals of one daemon run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeSummary {
    /// Records flushed to the store.
    pub accepted: u64,
    /// Records rejected.
    pub rejected: u64,
    /// Event transitions published and stored.
    pub events: u64,
}

/// Where the daemon listens once it runs (ports resolved when the config said `:0`).
#[derive(Debug, Clone, Default)]
pub struct Bound {
    /// The TCP feed's address.
    pub tcp: Option<std::net::SocketAddr>,
    /// The HTTP endpoint's address.
    pub http: Option<std::net::SocketAddr>,
}

/// State the worker, the reloader and the HTTP thread share.
struct Shared {
    metrics: Arc<Metrics>,
    recent: Mutex<VecDeque<String>>,
    recent_cap: usize,
    rules_loaded: AtomicUsize,
    rules_dir: Option<String>,
    /// A set without rules may run (`[rules] allow_no_rules`).
    allow_no_rules: bool,
    mqtt_on: bool,
    /// The broker, as `host:port`.
    mqtt_broker: String,
    last_store_error: Mutex<Option<String>>,
    /// Rules suspended for exceeding the evaluation budget (per unit), until a reload.
    suspended: Mutex<Vec<String>>,
    /// The last store write failure of the whole run, never cleared: the exit status reports
    /// it even when later (smaller) writes went through.
    store_error_seen: Mutex<Option<String>>,
    store_path: String,
    /// The JSON API and the dashboard, over the daemon's store handle.
    api: api::Api,
    /// `[http] token_file`'s token.
    http_token: Option<String>,
}

impl http::Handler for Shared {
    fn slow(&self, target: &str) -> bool {
        api::is_slow(target)
    }

    fn token(&self) -> Option<&str> {
        self.http_token.as_deref()
    }

    fn set_waker(&self, waker: std::sync::Arc<mio::Waker>) {
        self.api.streams.set_waker(waker);
    }

    fn subscribe(&self, target: &str) -> Option<Result<http::Subscription, http::Response>> {
        let (path, query) = target.split_once('?').unwrap_or((target, ""));
        if path != "/api/v1/stream" {
            return None;
        }
        if !query.is_empty() {
            return Some(Err(http::Response::new(
                400,
                "application/json",
                "{\"error\":{\"code\":\"bad_parameter\",\"message\":\"`/api/v1/stream` takes no parameters\"}}\n".into(),
            )));
        }
        Some(self.api.streams.subscribe().ok_or_else(|| {
            http::Response::new(
                503,
                "application/json",
                format!(
                    "{{\"error\":{{\"code\":\"busy\",\"message\":\"{} stream clients are open already\"}}}}\n",
                    stream::MAX_STREAMS
                ),
            )
            .with_header("Retry-After", "5".into())
        }))
    }

    fn get(&self, target: &str) -> http::Response {
        if let Some(r) = self.api.get(target) {
            return r;
        }
        let (path, limit) = http::query_param(target, "limit");
        match path {
            "/health" => {
                let err = self.last_store_error.lock().ok().and_then(|g| g.clone());
                let connected = self.metrics.mqtt_connected.get() == 1;
                let mqtt = match (self.mqtt_on, connected) {
                    (false, _) => "off",
                    (true, true) => "connected",
                    (true, false) => "disconnected",
                };
                let rules_loaded = self.rules_loaded.load(Ordering::Relaxed);
                // what keeps the unit from doing its job, each a reason of its own
                let mut reasons = Vec::new();
                if let Some(e) = &err {
                    reasons.push(format!("store: {e}"));
                }
                if let (Some(dir), 0) = (&self.rules_dir, rules_loaded) {
                    reasons.push(format!("no rules loaded from `{dir}`"));
                }
                if self.mqtt_on && !connected {
                    reasons.push(format!("mqtt: not connected to {}", self.mqtt_broker));
                }
                let suspended = self.suspended.lock().map(|g| g.clone()).unwrap_or_default();
                for s in &suspended {
                    reasons.push(format!("rule suspended: {s}"));
                }
                let body = serde_json::json!({
                    "status": if reasons.is_empty() { "ok" } else { "degraded" },
                    "reasons": reasons,
                    "uptime_s": self.metrics.uptime_s(),
                    "store": self.store_path,
                    "store_error": err,
                    "mqtt": mqtt,
                    "rules_dir": self.rules_dir,
                    "rules_loaded": rules_loaded,
                    "rules_suspended": suspended,
                    "records_accepted": self.metrics.accepted.get(),
                    "records_rejected": self.metrics.rejected.get(),
                });
                let status = if reasons.is_empty() { 200 } else { 503 };
                http::Response::new(status, "application/json", format!("{body}\n"))
            }
            "/metrics" => http::Response::new(200, metrics::CONTENT_TYPE, self.metrics.render()),
            "/events" => {
                let n = match limit.map(str::parse::<usize>) {
                    None => usize::MAX,
                    Some(Ok(n)) => n,
                    Some(Err(_)) => {
                        return http::Response::new(
                            400,
                            "text/plain",
                            format!("`limit` is `{}`, expected a number\n", limit.unwrap_or("")),
                        )
                    }
                };
                let list: Vec<String> = match self.recent.lock() {
                    Ok(g) => {
                        let skip = g.len().saturating_sub(n);
                        g.iter().skip(skip).cloned().collect()
                    }
                    Err(_) => Vec::new(),
                };
                http::Response::new(200, "application/json", format!("[{}]\n", list.join(",")))
            }
            _ => http::Response::new(
                404,
                "text/plain",
                format!(
                    "no page `{path}`; try /, /health, /metrics, /events or /api/v1/openapi.json\n"
                ),
            ),
        }
    }
}

fn bind(addr: &str, what: &'static str) -> Result<TcpListener, ServeError> {
    TcpListener::bind(addr).map_err(|e| ServeError::Bind {
        addr: addr.to_string(),
        what,
        reason: e.to_string(),
    })
}

/// Applies `policy` every `every` until `stop`, ages counted back from the newest stored
/// record (event time: a unit replaying old data keeps what it replays). A pass that fails
/// is reported and tried again at the next one; the write path reports a store that cannot
/// be written.
fn retain_loop(
    store: &Store,
    policy: &crate::store::Retention,
    every: Duration,
    m: &Metrics,
    stop: &AtomicBool,
) {
    while wait_unless_stopped(every, stop) {
        let newest = match store.newest_us() {
            Ok(Some(t)) => t,
            Ok(None) => continue,
            Err(e) => {
                tracing::warn!("roadctx serve: retention: cannot read the newest record: {e}");
                continue;
            }
        };
        match store.retain(policy, newest) {
            Ok(r) => {
                m.retained_records.inc_by(r.records);
                m.retained_events.inc_by(r.events);
            }
            Err(e) => {
                tracing::warn!("roadctx serve: retention pass failed (tried again later): {e}")
            }
        }
    }
}

/// Sleeps `d` in steps of 50 ms; false as soon as `stop` is set (then at once), true when
/// `d` has passed. The periodic threads' loop: `while wait_unless_stopped(d, &stop) { … }`.
fn wait_unless_stopped(d: Duration, stop: &AtomicBool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < d {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    !stop.load(Ordering::Relaxed)
}

fn spawn<F: FnOnce() + Send + 'static>(
    name: &'static str,
    f: F,
) -> Result<std::thread::JoinHandle<()>, ServeError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .map_err(|_| ServeError::Thread(name))
}

/// Runs the daemon until `stop` is set. `factory` turns checked rule sets into evaluators
/// (the rule runtime); without one, records are stored and rule files only checked.
/// `on_bound` is called once the listeners are bound.
pub fn run(
    cfg: Config,
    factory: Option<Arc<dyn EvaluatorFactory>>,
    stop: Arc<AtomicBool>,
    on_bound: impl FnOnce(&Bound),
) -> Result<ServeSummary, ServeError> {
    if let Some(r) = cfg.rules.as_ref().filter(|r| !r.dir.is_dir()) {
        return Err(ServeError::RulesDir(r.dir.display().to_string()));
    }
    cfg.check_files()?;
    let store = Store::open(
        &cfg.store.path,
        &StoreConfig {
            cache_bytes: cfg.store.cache_mib.saturating_mul(1024 * 1024),
            ..StoreConfig::default()
        },
    )?;
    if store.recovered_blocks() > 0 {
        tracing::warn!(
            "roadctx serve: store `{}`: {} block(s) of acknowledged records indexed again from the log after an unclean stop",
            cfg.store.path.display(),
            store.recovered_blocks()
        );
    }
    if let Some(t) = store.torn_tail() {
        tracing::warn!("roadctx serve: store `{}`: {t}", cfg.store.path.display());
    }
    if cfg.store.retain_max_age_s.is_none() && cfg.store.retain_max_mib.is_none() {
        tracing::warn!(
            "roadctx serve: store `{}` has no retention policy ([store] retain_max_age_s / retain_max_mib): it grows until the disk is full",
            cfg.store.path.display()
        );
    }
    // each stored event is a key of sled's tree, which keeps an entry in memory for every
    // page of it (docs/deployment.md, "Retention")
    if cfg.store.retain_events_max_age_s.is_none() {
        tracing::warn!(
            "roadctx serve: store `{}` keeps every event ([store] retain_events_max_age_s unset): each kept event holds about 100 bytes of the daemon's memory",
            cfg.store.path.display()
        );
    }
    let metrics = Arc::new(Metrics::default());
    let limits = Limits {
        max_record_bytes: cfg.ingest.max_record_bytes,
        max_objects_per_frame: cfg.ingest.max_objects_per_frame,
    };
    let admit = Arc::new(admit::Admission::new(
        cfg.ingest.max_sources,
        cfg.ingest.max_objects_per_frame,
    ));
    let shared = Arc::new(Shared {
        metrics: metrics.clone(),
        recent: Mutex::new(VecDeque::new()),
        recent_cap: cfg.http.recent_events.max(1),
        rules_loaded: AtomicUsize::new(0),
        rules_dir: cfg.rules.as_ref().map(|r| r.dir.display().to_string()),
        allow_no_rules: cfg.rules.as_ref().is_some_and(|r| r.allow_no_rules),
        mqtt_on: cfg.mqtt.is_some(),
        mqtt_broker: cfg
            .mqtt
            .as_ref()
            .map_or_else(String::new, |m| format!("{}:{}", m.host, m.port)),
        last_store_error: Mutex::new(None),
        suspended: Mutex::new(Vec::new()),
        store_error_seen: Mutex::new(None),
        store_path: cfg.store.path.display().to_string(),
        http_token: match &cfg.http.token_file {
            Some(f) => Some(read_token(f)?),
            None => None,
        },
        api: api::Api::new(
            store.clone(),
            cfg.ingest.max_sources,
            cfg.rules.as_ref().and_then(|r| r.site.clone()),
            &cfg.store.path,
        ),
    });
    let (tx, rx) = mpsc::sync_channel::<Msg>(1024);
    let mut bound = Bound::default();
    let tcp_listener = match &cfg.ingest.tcp_bind {
        Some(a) => {
            let l = bind(a, "the tcp feed")?;
            bound.tcp = l.local_addr().ok();
            Some(l)
        }
        None => None,
    };
    let http_listener = match &cfg.http.bind {
        Some(a) => {
            let l = bind(a, "http")?;
            bound.http = l.local_addr().ok();
            Some(l)
        }
        None => None,
    };
    let http_tls = cfg.http_tls()?;
    // The rule runtime may learn what it needs from the store's history (its lane maps).
    if let Some(f) = factory.as_deref() {
        f.history(&store);
    }
    // The first rule set is loaded before any record is taken.
    let (swap_tx, swap_rx) = mpsc::channel::<Box<dyn rules::Evaluator>>();
    let mut fingerprint = rules::Fingerprint::default();
    if let Some(r) = &cfg.rules {
        fingerprint = rules::fingerprint(&r.dir);
        if let Err(reason) = load_set(&r.dir, factory.as_deref(), &shared, &swap_tx) {
            if !r.allow_no_rules {
                return Err(ServeError::NoRules {
                    dir: r.dir.display().to_string(),
                    reason,
                });
            }
            tracing::warn!(
                "roadctx serve: starting without rules (`allow_no_rules`): /health says `degraded` until a rule set loads"
            );
        }
    }
    let mqtt = match &cfg.mqtt {
        Some(m) => {
            // the broker has an event: its outbox entry goes (a crash before that
            // publishes it again at the next start)
            let s = store.clone();
            let published: mqtt::OnPublished = Arc::new(move |key: &[u8]| {
                if let Err(e) = s.mark_published(key) {
                    tracing::error!("roadctx serve: cannot mark an event published: {e}");
                }
            });
            Some(mqtt::start(
                m,
                tx.clone(),
                metrics.clone(),
                limits,
                admit.clone(),
                stop.clone(),
                published,
            )?)
        }
        None => None,
    };
    let publisher = mqtt.as_ref().map(|m| m.publisher.clone());
    let (acks_tx, acks_rx) = mpsc::channel::<acks::AckMsg>();
    let acks_thread = spawn("acks", move || acks::run(acks_rx))?;
    let beat = Arc::new(AtomicU64::new(0));
    let worker = {
        let out = Out {
            store: store.clone(),
            shared: shared.clone(),
            publisher,
            acks: acks_tx.clone(),
            watermark: replay::watermark_path(&cfg.store.path),
            admit: admit.clone(),
            stranded: AtomicBool::new(false),
            retry: std::cell::RefCell::new((None, 0)),
            beat: beat.clone(),
        };
        let batch_max = cfg.store.batch_max;
        let wait = cfg.batch_wait();
        spawn("worker", move || worker(rx, swap_rx, out, batch_max, wait))?
    };
    // Retention: every `retain_every_s` the oldest history beyond the policy goes, as
    // `roadctx retain` would remove it, so a unit left by the road keeps a bounded store.
    let retain_thread = match cfg.store.retention() {
        Some(policy) => {
            let (store, m, stop) = (store.clone(), metrics.clone(), stop.clone());
            let every = Duration::from_secs(cfg.store.retain_every_s);
            Some(spawn("retain", move || {
                retain_loop(&store, &policy, every, &m, &stop)
            })?)
        }
        None => None,
    };
    // Export: every `every_s` what the store gained goes to the Parquet tree.
    #[cfg(feature = "parquet")]
    let export_thread = match &cfg.export {
        Some(e) => Some(export::start(e, &store, &stop)?),
        None => None,
    };
    let feed_stop = Arc::new(AtomicBool::new(false));
    let tcp_thread = match tcp_listener {
        Some(l) => {
            let (tx, m, s) = (tx.clone(), metrics.clone(), feed_stop.clone());
            let acks = acks_tx.clone();
            let policy = feed::TcpPolicy {
                max_connections: cfg.ingest.max_connections,
                idle_timeout: Duration::from_secs(cfg.ingest.idle_timeout_s),
                admit: admit.clone(),
            };
            Some(spawn("tcp", move || {
                feed::accept_loop(l, tx, acks, m, limits, policy, s)
            })?)
        }
        None => None,
    };
    let sensors_thread = match &cfg.sensors {
        Some(sc) => {
            let (sc, tx, m, s) = (sc.clone(), tx.clone(), metrics.clone(), feed_stop.clone());
            let store_path = cfg.store.path.clone();
            let site = cfg.rules.as_ref().and_then(|r| r.site.clone());
            Some(spawn("sensors", move || {
                sensors::run(sc, site, store_path, tx, m, s)
            })?)
        }
        None => None,
    };
    let http_stop = Arc::new(AtomicBool::new(false));
    let http_thread = match http_listener {
        Some(l) => {
            let (h, s) = (shared.clone(), http_stop.clone());
            Some(spawn("http", move || {
                http::serve(l, h as Arc<dyn http::Handler>, s, http_tls)
            })?)
        }
        None => None,
    };
    let reload_thread = match &cfg.rules {
        Some(r) => {
            let (dir, poll) = (
                r.dir.clone(),
                Duration::from_millis(r.reload_poll_ms.max(50)),
            );
            let (shared, stop) = (shared.clone(), stop.clone());
            Some(spawn("reload", move || {
                let mut fp = fingerprint;
                while wait_unless_stopped(poll, &stop) {
                    let now = rules::fingerprint(&dir);
                    if now != fp {
                        fp = now;
                        tracing::info!(
                            "roadctx serve: rules changed in `{}`; reloading",
                            dir.display()
                        );
                        let _ = load_set(&dir, factory.as_deref(), &shared, &swap_tx);
                    }
                }
            })?)
        }
        None => None,
    };
    tracing::info!(
        "roadctx serve: store `{}`; tcp {}; http {}; mqtt {}; sensors {}",
        cfg.store.path.display(),
        bound.tcp.map_or("off".to_string(), |a| a.to_string()),
        bound.http.map_or("off".to_string(), |a| a.to_string()),
        cfg.mqtt
            .as_ref()
            .map_or("off".to_string(), |m| format!("{}:{}", m.host, m.port)),
        cfg.sensors
            .as_ref()
            .map_or("off".to_string(), |s| format!("`{}`", s.dir.display())),
    );
    on_bound(&bound);
    // Listening, the first rule set loaded: ready for the service manager, whose watchdog
    // is fed while the worker goes round its loop (a batch waits `batch_wait` at most).
    let notifier = notify::Notifier::from_env();
    notifier.send("READY=1");
    let stall_after = cfg.batch_wait() + Duration::from_secs(1);
    let mut watchdog = notifier.watchdog(stall_after, Instant::now());
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
        if worker.is_finished() {
            tracing::error!("roadctx serve: the worker stopped; shutting down");
            break;
        }
        match watchdog.as_mut().map(|w| w.tick(beat.load(Ordering::Relaxed), Instant::now())) {
            Some(notify::Tick::Ping) => notifier.send("WATCHDOG=1"),
            Some(notify::Tick::Stalled(d)) => tracing::error!(
                "roadctx serve: the worker made no progress for {:.1} s; the watchdog is no longer fed",
                d.as_secs_f64()
            ),
            _ => {}
        }
    }
    tracing::info!("roadctx serve: shutting down: draining feeds and flushing the store");
    notifier.send("STOPPING=1");
    stop.store(true, Ordering::Relaxed);
    feed_stop.store(true, Ordering::Relaxed);
    if let Some(t) = tcp_thread {
        let _ = t.join();
    }
    if let Some(t) = sensors_thread {
        let _ = t.join();
    }
    if let Some(m) = &mqtt {
        m.wait_forwarding_stopped(Duration::from_secs(2));
    }
    // Everything the feeds sent is ahead of this in the channel: once the worker answers,
    // every record received is flushed and every MQTT message acknowledged.
    let (done_tx, done_rx) = mpsc::channel();
    if tx.send(Msg::Drain(done_tx)).is_ok() {
        let _ = done_rx.recv_timeout(Duration::from_secs(30));
    }
    if let Some(m) = mqtt {
        m.shutdown();
    }
    drop(tx);
    let _ = worker.join();
    // the last acks are written (for up to a second) once every sender is gone
    drop(acks_tx);
    let _ = acks_thread.join();
    http_stop.store(true, Ordering::Relaxed);
    if let Some(t) = http_thread {
        let _ = t.join();
    }
    if let Some(t) = reload_thread {
        let _ = t.join();
    }
    if let Some(t) = retain_thread {
        let _ = t.join();
    }
    #[cfg(feature = "parquet")]
    if let Some(e) = export_thread {
        e.finish(&store);
    }
    store.flush()?;
    if let Some(e) = shared.store_error_seen.lock().ok().and_then(|g| g.clone()) {
        return Err(ServeError::Degraded(e));
    }
    let summary = ServeSummary {
        accepted: metrics.accepted.get(),
        rejected: metrics.rejected.get(),
        events: metrics.events.get(),
    };
    tracing::info!(
        "roadctx serve: stopped: {} records accepted, {} rejected, {} event transitions",
        summary.accepted,
        summary.rejected,
        summary.events
    );
    Ok(summary)
}

/// The first line of `[http] token_file` (a regular file of at most 64 KiB).
fn read_token(f: &std::path::Path) -> Result<String, ServeError> {
    let text = roadctx_grammar::fsread::read_text(f, 64 << 10).map_err(|_| {
        ServeError::Config(config::ConfigError::Invalid {
            path: f.to_path_buf(),
            field: "http.token_file",
            value: f.display().to_string(),
            expected: "a regular file of at most 64 KiB that can be read",
        })
    })?;
    let t = text.lines().next().unwrap_or("").trim().to_string();
    if t.len() < 16 {
        return Err(ServeError::Config(config::ConfigError::Invalid {
            path: f.to_path_buf(),
            field: "http.token_file",
            value: f.display().to_string(),
            expected: "a token of at least 16 characters on its first line",
        }));
    }
    Ok(t)
}

/// Checks and builds the set in `dir` and hands it to the worker. `Err`: why nothing was
/// loaded (logged already; the running set, if any, keeps going). A set without rules is
/// refused unless `allow_no_rules`.
fn load_set(
    dir: &std::path::Path,
    factory: Option<&dyn EvaluatorFactory>,
    shared: &Shared,
    swap: &mpsc::Sender<Box<dyn rules::Evaluator>>,
) -> Result<usize, String> {
    let m = &shared.metrics;
    let keep = if shared.rules_loaded.load(Ordering::Relaxed) > 0 {
        "; the running rule set is kept"
    } else {
        ""
    };
    let refuse = |e: String| {
        m.reloads_refused.inc_by(1);
        tracing::error!("roadctx serve: {e}{keep}");
        Err(e)
    };
    let set = match rules::check_dir(dir) {
        Ok(s) => s,
        Err(e) => return refuse(e.to_string()),
    };
    if !set.warnings.is_empty() {
        tracing::warn!("{}", set.warnings.trim_end());
    }
    if set.rule_count() == 0 && !shared.allow_no_rules {
        return refuse(format!(
            "rule set in `{}` refused: it holds no rule ({} file(s))",
            dir.display(),
            set.files.len()
        ));
    }
    let Some(factory) = factory else {
        m.reloads_ok.inc_by(1);
        shared.api.rules_loaded(&set);
        tracing::info!(
            "roadctx serve: rule set in `{}` checked: {} rule(s) in {} file(s); this build has no rule runtime, so no rule is evaluated",
            dir.display(),
            set.rule_count(),
            set.files.len()
        );
        return Ok(set.rule_count());
    };
    match factory.build(&set) {
        Ok(ev) => {
            let n = ev.rule_count();
            if swap.send(ev).is_err() {
                return Err("the worker is gone".into());
            }
            m.reloads_ok.inc_by(1);
            shared.rules_loaded.store(n, Ordering::Relaxed);
            shared.api.rules_loaded(&set);
            tracing::info!(
                "roadctx serve: rule set in `{}` loaded: {n} rule(s)",
                dir.display()
            );
            Ok(n)
        }
        Err(reason) => {
            let e = LoadError::Build {
                dir: dir.to_path_buf(),
                reason,
            };
            refuse(e.to_string())
        }
    }
}

struct Pending {
    records: Vec<NewRecord>,
    acks: Vec<mqtt::Ack>,
    marks: Vec<feed::TcpMark>,
    first_at: Option<Instant>,
}

/// Where the worker's results go.
struct Out {
    store: Store,
    shared: Arc<Shared>,
    publisher: Option<mqtt::Publisher>,
    acks: mpsc::Sender<acks::AckMsg>,
    watermark: std::path::PathBuf,
    /// The feeds' bounds: a source is remembered at least as long as the rules keep its
    /// state.
    admit: Arc<admit::Admission>,
    /// Set when an outbox entry could not be handed to the MQTT client (its queue full while
    /// the broker is away); the worker publishes the outbox again once connected.
    stranded: AtomicBool,
    /// Where the retry of a stranded outbox goes on (the last entry it passed) and what it
    /// handed over so far in this episode.
    retry: std::cell::RefCell<(Option<Vec<u8>>, usize)>,
    /// Counted up at every turn of the worker's loop: the watchdog's sign of progress.
    beat: Arc<AtomicU64>,
}

/// How often the worker looks at a stranded outbox while the broker is connected.
const OUTBOX_RETRY: Duration = Duration::from_secs(2);
/// Outbox entries one look reads at most: the worker's pause stays short however large the
/// outbox grew while the broker was away.
const OUTBOX_RETRY_ROWS: usize = 2048;

fn worker(
    rx: Receiver<Msg>,
    swap: Receiver<Box<dyn rules::Evaluator>>,
    out: Out,
    batch_max: usize,
    wait: Duration,
) {
    let mut eval: Option<Box<dyn rules::Evaluator>> = None;
    // Transitions an earlier run stored but the broker never acknowledged go out first.
    republish(&out);
    // The first rule set was sent before the worker started: rebuild its state from the
    // store before any live record is taken.
    while let Ok(ev) = swap.try_recv() {
        out.admit.remember_for(ev.horizon_us());
        eval = Some(ev);
    }
    let mut seen = match eval.as_mut() {
        Some(ev) => start_replay(ev.as_mut(), &out),
        None => replay::Seen::default(),
    };
    let mut pending = Pending {
        records: Vec::new(),
        acks: Vec::new(),
        marks: Vec::new(),
        first_at: None,
    };
    // `Store::stats` counts the events tree (a scan that grows with the store): once here,
    // then the worker counts what it inserts and walks the store's folder for its size.
    if let Ok(s) = out.store.stats() {
        let m = &out.shared.metrics;
        metrics::set_level(&m.store_records, s.records);
        metrics::set_level(&m.store_disk_bytes, s.disk_bytes);
    }
    let mut last_stats = Instant::now();
    let mut last_retry = Instant::now();
    loop {
        out.beat.fetch_add(1, Ordering::Relaxed);
        if last_retry.elapsed() >= OUTBOX_RETRY {
            last_retry = Instant::now();
            retry_outbox(&out);
        }
        // Swap in a new rule set between batches only.
        while let Ok(ev) = swap.try_recv() {
            out.admit.remember_for(ev.horizon_us());
            eval = Some(ev);
        }
        let timeout = match pending.first_at {
            Some(t) => wait.saturating_sub(t.elapsed()),
            None => Duration::from_millis(100),
        };
        let (got, closed) = match rx.recv_timeout(timeout) {
            Ok(m) => (Some(m), false),
            Err(RecvTimeoutError::Timeout) => (None, false),
            Err(RecvTimeoutError::Disconnected) => (None, true),
        };
        let mut drained = None;
        let got_any = got.is_some();
        match got {
            Some(Msg::Records { records, ack, tcp }) => {
                if pending.first_at.is_none() {
                    pending.first_at = Some(Instant::now());
                }
                pending.records.extend(records);
                pending.acks.extend(ack);
                pending.marks.extend(tcp);
            }
            Some(Msg::Drain(reply)) => drained = Some(reply),
            None => {}
        }
        let due = pending.first_at.is_some_and(|t| t.elapsed() >= wait)
            || pending.records.len() >= batch_max
            || closed
            || drained.is_some()
            || !got_any;
        if due && pending.first_at.is_some() {
            flush(&mut pending, &out, eval.as_mut(), &mut seen);
        }
        if let Some(reply) = drained {
            if let Some(ev) = eval.as_mut() {
                let last = ev.finish();
                publish(last, &out, &seen);
            }
            let _ = out.store.flush();
            let _ = reply.send(());
        }
        if last_stats.elapsed() > Duration::from_secs(2) {
            last_stats = Instant::now();
            let bytes = folder_bytes(out.store.path());
            metrics::set_level(&out.shared.metrics.store_disk_bytes, bytes);
            if let Some(ev) = eval.as_ref() {
                metrics::set_level(
                    &out.shared.metrics.rules_state_bytes,
                    ev.state_bytes() as u64,
                );
            }
        }
        if closed {
            break;
        }
    }
}

/// Publishes again, in the order stored, every event transition the store holds as not
/// confirmed published (its outbox: stored by an earlier run that stopped before the broker's
/// PUBACK, e.g. killed with it still in the MQTT client's queue). A transition can reach the
/// broker twice this way; subscribers dedupe by id and status. What the client's queue
/// cannot take now stays in the outbox for the worker's [`retry_outbox`].
fn republish(out: &Out) {
    let Some(p) = &out.publisher else { return };
    let list = match out.store.unpublished() {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("roadctx serve: cannot read the events not yet published: {e}");
            return;
        }
    };
    if list.is_empty() {
        return;
    }
    let n = list.len();
    let mut queued = 0usize;
    for u in list {
        let mut tries = 0;
        // the client's queue (1,024) fills while the broker is not yet connected
        while !p.event(&u.rule, u.body.clone(), Some(u.key.clone())) {
            tries += 1;
            if tries > 20 {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if tries > 20 {
            out.stranded.store(true, Ordering::Relaxed);
            break;
        }
        queued += 1;
    }
    tracing::info!(
        "roadctx serve: {queued} of {n} stored event transition(s) not confirmed published by the broker before the last stop published again{}",
        if queued < n {
            "; the rest once the connection takes them (mqtt queue full)"
        } else {
            ""
        }
    );
}

/// While connected, hands the client the outbox entries it could not take before (its queue
/// was full), in the order stored, skipping those it holds (queued or awaiting their
/// PUBACK); stops at the first the queue refuses and goes on from there at the next look,
/// reading at most `OUTBOX_RETRY_ROWS` entries a look. The outbox is read only while
/// something is stranded, so a unit whose broker keeps up never scans it.
fn retry_outbox(out: &Out) {
    let Some(p) = &out.publisher else { return };
    if !out.stranded.load(Ordering::Relaxed) || out.shared.metrics.mqtt_connected.get() != 1 {
        return;
    }
    let mut retry = out.retry.borrow_mut();
    let (cursor, handed) = &mut *retry;
    let list = match out
        .store
        .unpublished_after(cursor.as_deref(), OUTBOX_RETRY_ROWS)
    {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("roadctx serve: cannot read the events not yet published: {e}");
            return;
        }
    };
    let at_end = list.len() < OUTBOX_RETRY_ROWS;
    for u in list {
        let key = u.key.clone();
        if !p.is_queued(&u.key) && out.store.is_unpublished(&u.key) {
            if !p.event(&u.rule, u.body, Some(u.key)) {
                return;
            }
            *handed += 1;
        }
        *cursor = Some(key);
    }
    if at_end {
        out.stranded.store(false, Ordering::Relaxed);
        tracing::info!(
            "roadctx serve: {handed} event transition(s) kept in the outbox while the mqtt queue was full handed to the client"
        );
        *cursor = None;
        *handed = 0;
    }
}

/// Bytes of the files under `path` (the store's size on disk).
fn folder_bytes(path: &std::path::Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(path) else {
        return std::fs::metadata(path).map_or(0, |m| m.len());
    };
    rd.flatten().map(|e| folder_bytes(&e.path())).sum()
}

/// Replays the store's last rule horizon through `ev` and publishes what the previous run
/// lost ([`replay`]).
fn start_replay(ev: &mut dyn rules::Evaluator, out: &Out) -> replay::Seen {
    let t0 = Instant::now();
    let mark = replay::read_watermark(&out.watermark);
    match replay::replay(&out.store, ev, mark) {
        Ok(r) => {
            if r.records > 0 {
                let from = r
                    .from_us
                    .and_then(chrono::DateTime::from_timestamp_micros)
                    .map(|d| d.to_rfc3339_opts(chrono::SecondsFormat::Millis, true))
                    .unwrap_or_default();
                tracing::info!(
                    "roadctx serve: replayed {} stored record(s) from {from}{} through the rules in {:.2} s: {} transition(s), {} not stored before (published now)",
                    r.records,
                    if mark.is_none() { " (no watermark)" } else { "" },
                    t0.elapsed().as_secs_f64(),
                    r.transitions,
                    r.missing.len()
                );
            }
            let seen = r.seen;
            publish(r.missing, out, &seen);
            seen
        }
        Err(e) => {
            tracing::error!(
                "roadctx serve: cannot replay the store's history through the rules: {e}"
            );
            replay::Seen::default()
        }
    }
}

fn flush(
    p: &mut Pending,
    out: &Out,
    eval: Option<&mut Box<dyn rules::Evaluator>>,
    seen: &mut replay::Seen,
) {
    let (store, shared) = (&out.store, &out.shared);
    let m = &shared.metrics;
    let records = std::mem::take(&mut p.records);
    let acks = std::mem::take(&mut p.acks);
    let marks = std::mem::take(&mut p.marks);
    let first_at = p.first_at.take();
    if !records.is_empty() {
        if let Some(ev) = eval.as_ref() {
            // before the write: every stored record not evaluated yet is at or after it
            let batch_min = records.iter().map(|r| r.key.ts_us).min();
            let mark = match (ev.held_from_us(), batch_min) {
                (Some(h), Some(b)) => Some(h.min(b)),
                (h, b) => h.or(b),
            };
            if let Some(w) = mark {
                if let Err(e) = replay::write_watermark(&out.watermark, w) {
                    tracing::error!(
                        "roadctx serve: cannot write `{}`: {e}",
                        out.watermark.display()
                    );
                }
            }
        }
        match store.put_batch(&records) {
            Ok(stats) => {
                m.count_sources(shared.api.live.note(&records));
                if shared.api.streams.active() {
                    shared
                        .api
                        .streams
                        .publish("objects", &shared.api.live.to_json().to_string());
                }
                m.accepted.inc_by(records.len() as u64);
                m.duplicates.inc_by(stats.duplicates);
                m.store_records
                    .inc_by(i64::try_from(stats.inserted).unwrap_or(i64::MAX));
                m.batches.inc_by(1);
                tracing::debug!(
                    "roadctx serve: batch of {} record(s) stored: {} new, {} duplicate(s)",
                    records.len(),
                    stats.inserted,
                    stats.duplicates
                );
                if let Some(t) = first_at {
                    m.flush_latency.observe(t.elapsed());
                }
                let newest = records.iter().map(|r| r.key.ts_us).max().unwrap_or(0);
                let now_us = chrono::Utc::now().timestamp_micros();
                m.lag_s.set((now_us - newest) as f64 / 1e6);
                // healthy again only when a write reached the disk: a batch of duplicates
                // (MQTT redelivering what was stored) writes nothing and proves nothing
                if stats.inserted > 0 {
                    if let Ok(mut g) = shared.last_store_error.lock() {
                        *g = None;
                    }
                }
            }
            Err(e) => {
                // Not accepted: MQTT messages stay unacknowledged and come again; TCP
                // senders are told and disconnected, to send again from their last ack.
                m.rejected.inc_by(records.len() as u64);
                let msg = format!(
                    "cannot write to store `{}`, {} record(s) not accepted: {e}",
                    store.path().display(),
                    records.len()
                );
                tracing::error!("roadctx serve: {msg}");
                for k in &marks {
                    let _ = out.acks.send(acks::AckMsg::Failed {
                        id: k.conn,
                        error: msg.clone(),
                    });
                }
                if let Ok(mut g) = shared.last_store_error.lock() {
                    *g = Some(e.to_string());
                }
                if let Ok(mut g) = shared.store_error_seen.lock() {
                    *g = Some(e.to_string());
                }
                return;
            }
        }
    }
    if let Some(pubr) = &out.publisher {
        for a in &acks {
            pubr.ack(a);
        }
    }
    for k in &marks {
        let _ = out.acks.send(acks::AckMsg::Durable {
            id: k.conn,
            line: k.line,
        });
        if k.last {
            let _ = out.acks.send(acks::AckMsg::Close { id: k.conn });
        }
    }
    let Some(eval) = eval else { return };
    if records.is_empty() {
        return;
    }
    let mut live: Vec<&crate::store::NewRecord> = Vec::with_capacity(records.len());
    let mut redelivered = 0usize;
    for r in &records {
        // a record delivered again after a restart was evaluated by the replay already
        if seen.replayed(&r.line) {
            redelivered += 1;
            continue;
        }
        live.push(r);
    }
    if seen.has_lines()
        && redelivered == 0
        && seen
            .newest_us
            .is_some_and(|n| records.iter().all(|r| r.key.ts_us > n))
    {
        seen.forget_lines();
    }
    // the lines as received (validated on the way in): the evaluator reads what it needs
    live.sort_by_key(|r| r.key.ts_us);
    let lines: Vec<(&str, i64)> = live
        .iter()
        .map(|r| (r.line.as_str(), r.key.ts_us))
        .collect();
    let t0 = Instant::now();
    let transitions = eval.eval_lines(&lines);
    m.rule_latency.observe(t0.elapsed());
    note_suspended(eval.suspended(), &out.shared);
    publish(transitions, out, seen);
}

/// Keeps the rules suspended now for `/health` and the metrics, logging each once.
fn note_suspended(now: Vec<String>, shared: &Shared) {
    if let Ok(mut held) = shared.suspended.lock() {
        if *held != now {
            for s in now.iter().filter(|s| !held.contains(s)) {
                tracing::warn!("roadctx serve: {s}");
            }
            metrics::set_level(&shared.metrics.rules_suspended, now.len() as u64);
            *held = now;
        }
    }
}

/// Stores, publishes and lists event messages, each once: a message an earlier run of the
/// daemon already stored (re-derived from the store's history after a restart) is dropped.
fn publish(events: Vec<rules::Event>, out: &Out, seen: &replay::Seen) {
    let (store, shared) = (&out.store, &out.shared);
    let m = &shared.metrics;
    if events.is_empty() {
        return;
    }
    let mut to_store = Vec::with_capacity(events.len());
    let mut bodies = Vec::with_capacity(events.len());
    for e in events {
        if seen.already_stored(store, &e) {
            continue;
        }
        let line = e.to_json();
        to_store.push((e.id, e.ts_us, line.clone().into_bytes()));
        bodies.push((e.rule, e.status, line));
    }
    if to_store.is_empty() {
        return;
    }
    // with MQTT, each message is stored with an outbox entry that its PUBACK removes
    let stored = match &out.publisher {
        Some(_) => {
            let rules: Vec<&str> = bodies.iter().map(|b| b.0.as_str()).collect();
            store.put_events_unpublished(&to_store, &rules).map(Some)
        }
        None => store.put_events(&to_store).map(|()| None),
    };
    let mut marks = match stored {
        Ok(keys) => keys.unwrap_or_default(),
        Err(e) => {
            tracing::error!(
                "roadctx serve: cannot store {} event(s): {e}",
                to_store.len()
            );
            Vec::new()
        }
    }
    .into_iter();
    for (rule, status, line) in bodies {
        let mark = marks.next();
        if let Some(pubr) = &out.publisher {
            if !pubr.event(&rule, line.clone().into_bytes(), mark)
                && !out.stranded.swap(true, Ordering::Relaxed)
            {
                tracing::warn!(
                    "roadctx serve: mqtt queue full (the broker away?); events from `{rule}` on are kept in the store's outbox and published once the connection takes them"
                );
            }
        }
        m.events.inc_by(1);
        m.count_event(&rule, status.as_str());
        shared.api.streams.publish("transition", &line);
        if let Ok(mut g) = shared.recent.lock() {
            if g.len() >= shared.recent_cap {
                g.pop_front();
            }
            g.push_back(line);
        }
    }
}
