//! The daemon's counters and gauges, kept in a `prometheus-client` registry and exposed in
//! the Prometheus text format (0.0.4).
//!
//! Wall-clock time is used here (and only in `serve`): lag is the wall clock minus the
//! event time of the newest record flushed. Rates are Prometheus's to compute from the
//! counters (`rate(roadctx_records_accepted_total[1m])`): nothing here changes on a scrape,
//! so any number of scrapers see the same numbers. Uptime, resident memory and open files
//! are read when scraped ([`ProcessCollector`]).
//!
//! Labels are bounded: events per rule and status (the rules loaded bound them; at most
//! [`MAX_LABELS`] rules), records per source (at most [`MAX_LABELS`] sources by name, the
//! rest counted under `source="_other"`).

use std::collections::HashSet;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeLabelSet, EncodeMetric};
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::{ConstGauge, Gauge};
use prometheus_client::metrics::histogram;
use prometheus_client::metrics::info::Info;
use prometheus_client::registry::Registry;

/// The `Content-Type` of [`Metrics::render`]'s text.
pub const CONTENT_TYPE: &str = prometheus_client::encoding::prometheus_text::CONTENT_TYPE;

/// Upper bounds (seconds) of the latency histogram buckets.
const BUCKETS_S: [f64; 12] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0,
];

/// Most label values a labelled family keeps by name.
pub const MAX_LABELS: usize = 64;

/// The labels of `roadctx_rule_events_total`.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RuleLabels {
    rule: String,
    status: String,
}

/// The labels of `roadctx_source_records_total`.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct SourceLabels {
    source: String,
}

/// The labels of `roadctx_records_received_total`.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct FeedLabels {
    feed: &'static str,
}

/// The labels of `roadctx_sensor_missing_total`.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ModalityLabels {
    modality: &'static str,
}

/// A counter family with at most [`MAX_LABELS`] label sets (the rest are counted under
/// the set `overflow` gives).
#[derive(Debug)]
pub struct Bounded<L: EncodeLabelSet + Clone + std::hash::Hash + Eq + Send + Sync + 'static> {
    family: Family<L, Counter>,
    /// The label sets counted by name (the family does not say how many it holds).
    named: Mutex<HashSet<L>>,
}

impl<L> Default for Bounded<L>
where
    L: EncodeLabelSet + Clone + std::hash::Hash + Eq + Send + Sync + 'static,
{
    fn default() -> Self {
        Bounded {
            family: Family::default(),
            named: Mutex::new(HashSet::new()),
        }
    }
}

impl<L> Bounded<L>
where
    L: EncodeLabelSet + Clone + std::hash::Hash + Eq + std::fmt::Debug + Send + Sync + 'static,
{
    fn add(&self, labels: L, n: u64, overflow: impl FnOnce() -> L) {
        let labels = {
            let Ok(mut named) = self.named.lock() else {
                return;
            };
            if named.contains(&labels) {
                labels
            } else if named.len() < MAX_LABELS {
                named.insert(labels.clone());
                labels
            } else {
                overflow()
            }
        };
        self.family.get_or_create(&labels).inc_by(n);
    }
}

/// A latency histogram (seconds, [`BUCKETS_S`]) that takes durations.
#[derive(Debug, Clone)]
pub struct Latency(histogram::Histogram);

impl Default for Latency {
    fn default() -> Self {
        Latency(histogram::Histogram::new(BUCKETS_S))
    }
}

impl Latency {
    /// Records one observation.
    pub fn observe(&self, d: Duration) {
        self.0.observe(d.as_secs_f64());
    }
}

/// What is read when scraped: the daemon's uptime, and the process's resident memory and
/// open file descriptors (from `/proc`; left out where it cannot be read).
#[derive(Debug)]
struct ProcessCollector {
    started: Instant,
}

impl Collector for ProcessCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let mut gauge = |name: &str, help: &str, v: f64| -> Result<(), std::fmt::Error> {
            let g = ConstGauge::new(v);
            g.encode(encoder.encode_descriptor(name, help, None, g.metric_type())?)
        };
        gauge(
            "roadctx_uptime_seconds",
            "Seconds since the daemon started.",
            self.started.elapsed().as_secs_f64(),
        )?;
        let (rss, fds) = process_figures();
        if let Some(v) = rss {
            gauge(
                "process_resident_memory_bytes",
                "Resident memory size in bytes.",
                v as f64,
            )?;
        }
        if let Some(v) = fds {
            gauge("process_open_fds", "Open file descriptors.", v as f64)?;
        }
        Ok(())
    }
}

/// Resident memory (bytes) and open file descriptors of this process, from `/proc`.
fn process_figures() -> (Option<u64>, Option<u64>) {
    let rss = std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map(|pages| pages * 4096);
    let fds = std::fs::read_dir("/proc/self/fd")
        .ok()
        .map(|d| d.count() as u64);
    (rss, fds)
}

/// A gauge of a count or a size (kept as `i64`, as Prometheus's gauges are signed).
pub type Level = Gauge;

/// Sets a [`Level`] to a count, saturating.
pub fn set_level(g: &Level, v: u64) {
    g.set(i64::try_from(v).unwrap_or(i64::MAX));
}

/// Every number the daemon exposes, each a handle into [`Metrics::render`]'s registry.
#[derive(Debug)]
pub struct Metrics {
    started: Instant,
    registry: Registry,
    /// Records flushed to the store (new or already stored).
    pub accepted: Counter,
    /// Of those, records already in the store.
    pub duplicates: Counter,
    /// Records rejected (invalid, too long, over the per-frame limit).
    pub rejected: Counter,
    /// Of those, records of a new source beyond `max_sources`.
    pub rejected_sources: Counter,
    /// Rules suspended now (per unit) for exceeding the evaluation budget.
    pub rules_suspended: Level,
    /// Records received over TCP.
    pub received_tcp: Counter,
    /// Records received over MQTT.
    pub received_mqtt: Counter,
    /// Batches flushed.
    pub batches: Counter,
    /// Events published (start, update and end transitions).
    pub events: Counter,
    /// Rule sets refused by the checker on reload.
    pub reloads_refused: Counter,
    /// Rule sets loaded (the first one included).
    pub reloads_ok: Counter,
    /// Wall clock minus event time of the newest flushed record, in seconds.
    pub lag_s: Gauge<f64, std::sync::atomic::AtomicU64>,
    /// Records held by the store (sampled after each batch).
    pub store_records: Level,
    /// Store size on disk in bytes (sampled).
    pub store_disk_bytes: Level,
    /// Approximate bytes of the rules' state, every source (sampled).
    pub rules_state_bytes: Level,
    /// Records removed by the retention policy.
    pub retained_records: Counter,
    /// Events removed by the retention policy.
    pub retained_events: Counter,
    /// Whether the MQTT connection is up (0 or 1).
    pub mqtt_connected: Level,
    /// MQTT record messages dropped for being larger than the message limit.
    pub mqtt_oversized: Counter,
    /// TCP connections closed at once because `max_connections` were open.
    pub tcp_refused: Counter,
    /// TCP connections closed for completing no line within the idle timeout.
    pub tcp_idle_closed: Counter,
    /// Time the rule evaluation took per batch.
    pub rule_latency: Latency,
    /// Time from a batch's first record arriving to its flush.
    pub flush_latency: Latency,
    /// Sensor frames perceived (`[sensors]`).
    pub sensor_frames: Counter,
    /// Records those frames made.
    pub sensor_records: Counter,
    /// Sensor frames skipped (incomplete after `wait_ms`, or the pipeline failed on them).
    pub sensor_skipped: Counter,
    /// Skipped frames per missing modality, in the order of [`super::sensors::REQUIRED`].
    pub sensor_missing: [Counter; 4],
    /// Time from a sensor frame being complete to its records handed to the worker.
    pub perception_latency: Latency,
    /// Event transitions per rule and status.
    pub rule_events: Bounded<RuleLabels>,
    /// Accepted records per source.
    pub source_records: Bounded<SourceLabels>,
}

impl Default for Metrics {
    fn default() -> Self {
        let started = Instant::now();
        let mut r = Registry::default();
        // the help texts end without a full stop: the registry adds one
        let counter = |r: &mut Registry, name: &str, help: &str| {
            let c = Counter::default();
            r.register(name, help, c.clone());
            c
        };
        let level = |r: &mut Registry, name: &str, help: &str| {
            let g = Level::default();
            r.register(name, help, g.clone());
            g
        };
        let latency = |r: &mut Registry, name: &str, help: &str| {
            let h = Latency::default();
            r.register(name, help, h.0.clone());
            h
        };
        let accepted = counter(
            &mut r,
            "roadctx_records_accepted",
            "Records flushed to the store",
        );
        let duplicates = counter(
            &mut r,
            "roadctx_records_duplicate",
            "Accepted records that were already stored",
        );
        let rejected = counter(
            &mut r,
            "roadctx_records_rejected",
            "Records rejected (invalid, too long, over the per-frame limit)",
        );
        let rejected_sources = counter(
            &mut r,
            "roadctx_records_rejected_sources",
            "Rejected records of a new source beyond ingest.max_sources",
        );
        let rules_suspended = level(
            &mut r,
            "roadctx_rules_suspended",
            "Rules suspended (per unit) for exceeding the per-frame evaluation budget, until the next reload",
        );
        let received: Family<FeedLabels, Counter> = Family::default();
        r.register(
            "roadctx_records_received",
            "Records received, by feed",
            received.clone(),
        );
        let received_tcp = received.get_or_create_owned(&FeedLabels { feed: "tcp" });
        let received_mqtt = received.get_or_create_owned(&FeedLabels { feed: "mqtt" });
        let lag_s = Gauge::<f64, std::sync::atomic::AtomicU64>::default();
        r.register(
            "roadctx_ingest_lag_seconds",
            "Wall clock minus event time of the newest flushed record",
            lag_s.clone(),
        );
        let batches = counter(&mut r, "roadctx_batches", "Batches flushed to the store");
        let events = counter(
            &mut r,
            "roadctx_events_published",
            "Event transitions (start, update, end) published",
        );
        let reloads_ok = counter(&mut r, "roadctx_rule_reloads", "Rule sets loaded");
        let reloads_refused = counter(
            &mut r,
            "roadctx_rule_reloads_refused",
            "Rule sets refused by the checker (the previous set kept running)",
        );
        let store_records = level(&mut r, "roadctx_store_records", "Records held by the store");
        let store_disk_bytes = level(&mut r, "roadctx_store_disk_bytes", "Store size on disk");
        let rules_state_bytes = level(
            &mut r,
            "roadctx_rules_state_bytes",
            "Approximate memory the rules hold for their keys and objects (monitors, open events, per-object tables, lane memory), every source",
        );
        let retained_records = counter(
            &mut r,
            "roadctx_store_retained_records",
            "Records removed by the store's retention policy",
        );
        let retained_events = counter(
            &mut r,
            "roadctx_store_retained_events",
            "Events removed by the store's retention policy",
        );
        let mqtt_connected = level(
            &mut r,
            "roadctx_mqtt_connected",
            "1 while the MQTT connection is up",
        );
        let mqtt_oversized = counter(
            &mut r,
            "roadctx_mqtt_messages_oversized",
            "MQTT record messages dropped for being larger than the message limit",
        );
        let tcp_refused = counter(
            &mut r,
            "roadctx_tcp_connections_refused",
            "TCP connections closed at once because max_connections were open",
        );
        let tcp_idle_closed = counter(
            &mut r,
            "roadctx_tcp_connections_idle_closed",
            "TCP connections closed for completing no line within idle_timeout_s",
        );
        let rule_latency = latency(
            &mut r,
            "roadctx_rule_latency_seconds",
            "Rule evaluation time per batch",
        );
        let flush_latency = latency(
            &mut r,
            "roadctx_flush_latency_seconds",
            "Time from a batch's first record to its flush",
        );
        let sensor_frames = counter(
            &mut r,
            "roadctx_sensor_frames",
            "Sensor frames perceived ([sensors])",
        );
        let sensor_records = counter(
            &mut r,
            "roadctx_sensor_records",
            "Records made by the perceived sensor frames",
        );
        let sensor_skipped = counter(
            &mut r,
            "roadctx_sensor_frames_skipped",
            "Sensor frames skipped: incomplete after sensors.wait_ms, or unreadable",
        );
        let missing: Family<ModalityLabels, Counter> = Family::default();
        r.register(
            "roadctx_sensor_missing",
            "Skipped sensor frames by missing modality",
            missing.clone(),
        );
        let sensor_missing = super::sensors::REQUIRED
            .map(|(modality, _)| missing.get_or_create_owned(&ModalityLabels { modality }));
        let perception_latency = latency(
            &mut r,
            "roadctx_perception_latency_seconds",
            "Time from a sensor frame being complete to its records handed to the worker",
        );
        let rule_events = Bounded::<RuleLabels>::default();
        r.register(
            "roadctx_rule_events",
            "Event transitions published, by rule and status (start, update, end)",
            rule_events.family.clone(),
        );
        let source_records = Bounded::<SourceLabels>::default();
        r.register(
            "roadctx_source_records",
            "Records accepted, by source (unit); past 64 sources the rest count as _other",
            source_records.family.clone(),
        );
        r.register(
            "roadctx_build",
            "The running build (always 1)",
            Info::new(vec![("version", env!("CARGO_PKG_VERSION"))]),
        );
        r.register_collector(Box::new(ProcessCollector { started }));
        Metrics {
            started,
            registry: r,
            accepted,
            duplicates,
            rejected,
            rejected_sources,
            rules_suspended,
            received_tcp,
            received_mqtt,
            batches,
            events,
            reloads_refused,
            reloads_ok,
            lag_s,
            store_records,
            store_disk_bytes,
            rules_state_bytes,
            retained_records,
            retained_events,
            mqtt_connected,
            mqtt_oversized,
            tcp_refused,
            tcp_idle_closed,
            rule_latency,
            flush_latency,
            sensor_frames,
            sensor_records,
            sensor_skipped,
            sensor_missing,
            perception_latency,
            rule_events,
            source_records,
        }
    }
}

impl Metrics {
    /// Seconds since the daemon started.
    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Counts one event transition of `rule`.
    pub fn count_event(&self, rule: &str, status: &str) {
        let labels = RuleLabels {
            rule: rule.to_string(),
            status: status.to_string(),
        };
        self.rule_events.add(labels, 1, || RuleLabels {
            rule: "_other".into(),
            status: status.to_string(),
        });
    }

    /// Counts accepted records per source (`None`: records without one).
    pub fn count_sources(&self, counts: std::collections::BTreeMap<Option<String>, u64>) {
        for (s, n) in counts {
            let source = s.unwrap_or_default();
            self.source_records
                .add(SourceLabels { source }, n, || SourceLabels {
                    source: "_other".into(),
                });
        }
    }

    /// The Prometheus text exposition (format 0.0.4, [`CONTENT_TYPE`]).
    pub fn render(&self) -> String {
        let mut out = String::new();
        // writing into a String does not fail
        let _ = prometheus_client::encoding::prometheus_text::encode(&mut out, &self.registry);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative() {
        let m = Metrics::default();
        let h = &m.rule_latency;
        h.observe(Duration::from_micros(50));
        h.observe(Duration::from_millis(3));
        h.observe(Duration::from_secs(2));
        let s = m.render();
        let x = "roadctx_rule_latency_seconds";
        assert!(
            s.contains(&format!("{x}_bucket{{le=\"0.0001\"}} 1\n")),
            "{s}"
        );
        assert!(
            s.contains(&format!("{x}_bucket{{le=\"0.005\"}} 2\n")),
            "{s}"
        );
        assert!(s.contains(&format!("{x}_bucket{{le=\"1\"}} 2\n")), "{s}");
        assert!(s.contains(&format!("{x}_bucket{{le=\"+Inf\"}} 3\n")), "{s}");
        assert!(s.contains(&format!("{x}_count 3\n")), "{s}");
        assert!(s.contains(&format!("# TYPE {x} histogram\n")), "{s}");
    }

    #[test]
    fn labels_are_bounded() {
        let m = Metrics::default();
        for i in 0..200 {
            let mut per = std::collections::BTreeMap::new();
            per.insert(Some(format!("rsu-{i}")), 1);
            m.count_sources(per);
        }
        let s = m.render();
        let lines = s
            .lines()
            .filter(|l| l.starts_with("roadctx_source_records_total{"))
            .count();
        assert_eq!(lines, MAX_LABELS + 1, "{s}");
        assert!(
            s.contains("roadctx_source_records_total{source=\"_other\"} 136"),
            "{s}"
        );
    }

    #[test]
    fn render_has_every_family() {
        let m = Metrics::default();
        m.accepted.inc_by(7);
        m.count_event("slow", "start");
        m.count_event("slow", "start");
        m.count_event("a \"quoted\" rule", "end");
        let mut per = std::collections::BTreeMap::new();
        per.insert(Some("rsu-1".to_string()), 5);
        per.insert(None, 2);
        m.count_sources(per);
        let s = m.render();
        // two scrapes say the same (but of the clock and the process)
        let steady = |s: &str| -> Vec<String> {
            s.lines()
                .filter(|l| !l.starts_with("process_") && !l.starts_with("roadctx_uptime"))
                .map(str::to_string)
                .collect()
        };
        assert_eq!(steady(&s), steady(&m.render()));
        // one HELP and one TYPE per family, each HELP one full stop
        assert!(!s.contains(".."), "{s}");
        assert!(
            s.contains("# TYPE roadctx_records_accepted_total counter\n"),
            "{s}"
        );
        assert!(s.contains("# TYPE roadctx_build_info gauge\n"), "{s}");
        for name in [
            "roadctx_records_accepted_total 7",
            "roadctx_records_rejected_total 0",
            "roadctx_ingest_lag_seconds",
            "roadctx_rule_events_total{rule=\"slow\",status=\"start\"} 2",
            "roadctx_rule_events_total{rule=\"a \\\"quoted\\\" rule\",status=\"end\"} 1",
            "roadctx_source_records_total{source=\"rsu-1\"} 5",
            "roadctx_source_records_total{source=\"\"} 2",
            "roadctx_build_info{version=\"",
            "roadctx_uptime_seconds ",
            "roadctx_records_received_total{feed=\"tcp\"} 0",
            "roadctx_sensor_missing_total{modality=\"image_2\"} 0",
            "process_resident_memory_bytes",
            "process_open_fds",
            "roadctx_rule_latency_seconds_count 0",
            "roadctx_store_disk_bytes",
            "roadctx_rules_state_bytes 0",
            "roadctx_store_retained_records_total 0",
            "roadctx_store_retained_events_total 0",
        ] {
            assert!(s.contains(name), "missing {name} in {s}");
        }
    }
}
