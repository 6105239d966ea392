//! The daemon's counters and gauges, and their Prometheus text exposition.
//!
//! Wall-clock time is used here (and only in `serve`): lag is the wall clock minus the
//! event time of the newest record flushed. Rates are Prometheus's to compute from the
//! counters (`rate(roadctx_records_accepted_total[1m])`): nothing here changes on a scrape,
//! so any number of scrapers see the same numbers.
//!
//! Labels are bounded: events per rule and status (the rules loaded bound them; at most
//! [`MAX_LABELS`] rules), records per source (at most [`MAX_LABELS`] sources by name, the
//! rest counted under `source="_other"`).

use std::fmt::Write as _;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Upper bounds (seconds) of the latency histogram buckets.
const BUCKETS_S: [f64; 12] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0,
];

/// Most label values a labelled family keeps by name.
pub const MAX_LABELS: usize = 64;

/// A counter family keyed by label values, with at most [`MAX_LABELS`] keys (the rest are
/// counted under `overflow`).
#[derive(Debug, Default)]
pub struct Labelled {
    map: Mutex<std::collections::BTreeMap<Vec<String>, u64>>,
}

impl Labelled {
    fn add(&self, key: Vec<String>, n: u64, overflow: impl FnOnce() -> Vec<String>) {
        let Ok(mut m) = self.map.lock() else { return };
        let key = if m.contains_key(&key) || m.len() < MAX_LABELS {
            key
        } else {
            overflow()
        };
        *m.entry(key).or_insert(0) += n;
    }

    fn render(&self, out: &mut String, name: &str, help: &str, labels: &[&str]) {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} counter");
        let Ok(m) = self.map.lock() else { return };
        for (key, v) in m.iter() {
            let pairs: Vec<String> = labels
                .iter()
                .zip(key)
                .map(|(l, k)| format!("{l}=\"{}\"", escape_label(k)))
                .collect();
            let _ = writeln!(out, "{name}{{{}}} {v}", pairs.join(","));
        }
    }
}

/// A label value as the text exposition format writes it.
fn escape_label(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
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

/// A cumulative latency histogram (Prometheus `histogram`).
#[derive(Debug, Default)]
pub struct Histogram {
    counts: [AtomicU64; BUCKETS_S.len()],
    total: AtomicU64,
    sum_ns: AtomicU64,
}

impl Histogram {
    /// Records one observation.
    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        for (i, b) in BUCKETS_S.iter().enumerate() {
            if s <= *b {
                self.counts[i].fetch_add(1, Ordering::Relaxed);
            }
        }
        self.total.fetch_add(1, Ordering::Relaxed);
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
    }

    /// Observations so far.
    pub fn count(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}");
        let _ = writeln!(out, "# TYPE {name} histogram");
        for (i, b) in BUCKETS_S.iter().enumerate() {
            let c = self.counts[i].load(Ordering::Relaxed);
            let _ = writeln!(out, "{name}_bucket{{le=\"{b}\"}} {c}");
        }
        let n = self.count();
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {n}");
        let sum = self.sum_ns.load(Ordering::Relaxed) as f64 / 1e9;
        let _ = writeln!(out, "{name}_sum {sum}");
        let _ = writeln!(out, "{name}_count {n}");
    }
}

/// Every number the daemon exposes.
#[derive(Debug)]
pub struct Metrics {
    started: Instant,
    /// Records flushed to the store (new or already stored).
    pub accepted: AtomicU64,
    /// Of those, records already in the store.
    pub duplicates: AtomicU64,
    /// Records rejected (invalid, too long, over the per-frame limit).
    pub rejected: AtomicU64,
    /// Of those, records of a new source beyond `max_sources`.
    pub rejected_sources: AtomicU64,
    /// Rules suspended now (per unit) for exceeding the evaluation budget.
    pub rules_suspended: AtomicU64,
    /// Records received over TCP.
    pub received_tcp: AtomicU64,
    /// Records received over MQTT.
    pub received_mqtt: AtomicU64,
    /// Batches flushed.
    pub batches: AtomicU64,
    /// Events published (start, update and end transitions).
    pub events: AtomicU64,
    /// Rule sets refused by the checker on reload.
    pub reloads_refused: AtomicU64,
    /// Rule sets loaded (the first one included).
    pub reloads_ok: AtomicU64,
    /// Wall clock minus event time of the newest flushed record, in microseconds.
    pub lag_us: AtomicI64,
    /// Records held by the store (sampled after each batch).
    pub store_records: AtomicU64,
    /// Store size on disk in bytes (sampled).
    pub store_disk_bytes: AtomicU64,
    /// Approximate bytes of the rules' state, every source (sampled).
    pub rules_state_bytes: AtomicU64,
    /// Records removed by the retention policy.
    pub retained_records: AtomicU64,
    /// Events removed by the retention policy.
    pub retained_events: AtomicU64,
    /// Whether the MQTT connection is up (0 or 1).
    pub mqtt_connected: AtomicU64,
    /// MQTT record messages dropped for being larger than the message limit.
    pub mqtt_oversized: AtomicU64,
    /// TCP connections closed at once because `max_connections` were open.
    pub tcp_refused: AtomicU64,
    /// TCP connections closed for completing no line within the idle timeout.
    pub tcp_idle_closed: AtomicU64,
    /// Time the rule evaluation took per batch.
    pub rule_latency: Histogram,
    /// Time from a batch's first record arriving to its flush.
    pub flush_latency: Histogram,
    /// Sensor frames perceived (`[sensors]`).
    pub sensor_frames: AtomicU64,
    /// Records those frames made.
    pub sensor_records: AtomicU64,
    /// Sensor frames skipped (incomplete after `wait_ms`, or the pipeline failed on them).
    pub sensor_skipped: AtomicU64,
    /// Skipped frames per missing modality, in the order of [`super::sensors::REQUIRED`].
    pub sensor_missing: [AtomicU64; 4],
    /// Time from a sensor frame being complete to its records handed to the worker.
    pub perception_latency: Histogram,
    /// Event transitions per rule and status.
    pub rule_events: Labelled,
    /// Accepted records per source.
    pub source_records: Labelled,
}

impl Default for Metrics {
    fn default() -> Self {
        let now = Instant::now();
        Metrics {
            started: now,
            accepted: AtomicU64::new(0),
            duplicates: AtomicU64::new(0),
            rejected: AtomicU64::new(0),
            rejected_sources: AtomicU64::new(0),
            rules_suspended: AtomicU64::new(0),
            received_tcp: AtomicU64::new(0),
            received_mqtt: AtomicU64::new(0),
            batches: AtomicU64::new(0),
            events: AtomicU64::new(0),
            reloads_refused: AtomicU64::new(0),
            reloads_ok: AtomicU64::new(0),
            lag_us: AtomicI64::new(0),
            store_records: AtomicU64::new(0),
            store_disk_bytes: AtomicU64::new(0),
            rules_state_bytes: AtomicU64::new(0),
            retained_records: AtomicU64::new(0),
            retained_events: AtomicU64::new(0),
            mqtt_connected: AtomicU64::new(0),
            mqtt_oversized: AtomicU64::new(0),
            tcp_refused: AtomicU64::new(0),
            tcp_idle_closed: AtomicU64::new(0),
            rule_latency: Histogram::default(),
            flush_latency: Histogram::default(),
            sensor_frames: AtomicU64::new(0),
            sensor_records: AtomicU64::new(0),
            sensor_skipped: AtomicU64::new(0),
            sensor_missing: Default::default(),
            perception_latency: Histogram::default(),
            rule_events: Labelled::default(),
            source_records: Labelled::default(),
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
        self.rule_events
            .add(vec![rule.to_string(), status.to_string()], 1, || {
                vec!["_other".into(), status.to_string()]
            });
    }

    /// Counts accepted records per source (`None`: records without one).
    pub fn count_sources(&self, counts: std::collections::BTreeMap<Option<String>, u64>) {
        for (s, n) in counts {
            let name = s.unwrap_or_default();
            self.source_records
                .add(vec![name], n, || vec!["_other".into()]);
        }
    }

    /// The Prometheus text exposition (format 0.0.4).
    pub fn render(&self) -> String {
        let mut out = String::new();
        let g = |out: &mut String, name: &str, kind: &str, help: &str, v: String| {
            let _ = writeln!(out, "# HELP {name} {help}");
            let _ = writeln!(out, "# TYPE {name} {kind}");
            let _ = writeln!(out, "{name} {v}");
        };
        let ld = |a: &AtomicU64| a.load(Ordering::Relaxed).to_string();
        g(
            &mut out,
            "roadctx_records_accepted_total",
            "counter",
            "Records flushed to the store.",
            ld(&self.accepted),
        );
        g(
            &mut out,
            "roadctx_records_duplicate_total",
            "counter",
            "Accepted records that were already stored.",
            ld(&self.duplicates),
        );
        g(
            &mut out,
            "roadctx_records_rejected_total",
            "counter",
            "Records rejected (invalid, too long, over the per-frame limit).",
            ld(&self.rejected),
        );
        g(
            &mut out,
            "roadctx_records_rejected_sources_total",
            "counter",
            "Rejected records of a new source beyond ingest.max_sources.",
            ld(&self.rejected_sources),
        );
        g(
            &mut out,
            "roadctx_rules_suspended",
            "gauge",
            "Rules suspended (per unit) for exceeding the per-frame evaluation budget, until the next reload.",
            ld(&self.rules_suspended),
        );
        let _ = writeln!(
            out,
            "# HELP roadctx_records_received_total Records received, by feed.\n# TYPE roadctx_records_received_total counter\nroadctx_records_received_total{{feed=\"tcp\"}} {}\nroadctx_records_received_total{{feed=\"mqtt\"}} {}",
            ld(&self.received_tcp),
            ld(&self.received_mqtt)
        );
        g(
            &mut out,
            "roadctx_ingest_lag_seconds",
            "gauge",
            "Wall clock minus event time of the newest flushed record.",
            format!("{}", self.lag_us.load(Ordering::Relaxed) as f64 / 1e6),
        );
        g(
            &mut out,
            "roadctx_batches_total",
            "counter",
            "Batches flushed to the store.",
            ld(&self.batches),
        );
        g(
            &mut out,
            "roadctx_events_published_total",
            "counter",
            "Event transitions (start, update, end) published.",
            ld(&self.events),
        );
        g(
            &mut out,
            "roadctx_rule_reloads_total",
            "counter",
            "Rule sets loaded.",
            ld(&self.reloads_ok),
        );
        g(
            &mut out,
            "roadctx_rule_reloads_refused_total",
            "counter",
            "Rule sets refused by the checker (the previous set kept running).",
            ld(&self.reloads_refused),
        );
        g(
            &mut out,
            "roadctx_store_records",
            "gauge",
            "Records held by the store.",
            ld(&self.store_records),
        );
        g(
            &mut out,
            "roadctx_store_disk_bytes",
            "gauge",
            "Store size on disk.",
            ld(&self.store_disk_bytes),
        );
        g(
            &mut out,
            "roadctx_rules_state_bytes",
            "gauge",
            "Approximate memory the rules hold for their keys and objects (monitors, open events, per-object tables, lane memory), every source.",
            ld(&self.rules_state_bytes),
        );
        g(
            &mut out,
            "roadctx_store_retained_records_total",
            "counter",
            "Records removed by the store's retention policy.",
            ld(&self.retained_records),
        );
        g(
            &mut out,
            "roadctx_store_retained_events_total",
            "counter",
            "Events removed by the store's retention policy.",
            ld(&self.retained_events),
        );
        g(
            &mut out,
            "roadctx_mqtt_connected",
            "gauge",
            "1 while the MQTT connection is up.",
            ld(&self.mqtt_connected),
        );
        g(
            &mut out,
            "roadctx_mqtt_messages_oversized_total",
            "counter",
            "MQTT record messages dropped for being larger than the message limit.",
            ld(&self.mqtt_oversized),
        );
        g(
            &mut out,
            "roadctx_tcp_connections_refused_total",
            "counter",
            "TCP connections closed at once because max_connections were open.",
            ld(&self.tcp_refused),
        );
        g(
            &mut out,
            "roadctx_tcp_connections_idle_closed_total",
            "counter",
            "TCP connections closed for completing no line within idle_timeout_s.",
            ld(&self.tcp_idle_closed),
        );
        g(
            &mut out,
            "roadctx_uptime_seconds",
            "gauge",
            "Seconds since the daemon started.",
            format!("{:.3}", self.uptime_s()),
        );
        self.rule_latency.render(
            &mut out,
            "roadctx_rule_latency_seconds",
            "Rule evaluation time per batch.",
        );
        self.flush_latency.render(
            &mut out,
            "roadctx_flush_latency_seconds",
            "Time from a batch's first record to its flush.",
        );
        g(
            &mut out,
            "roadctx_sensor_frames_total",
            "counter",
            "Sensor frames perceived ([sensors]).",
            ld(&self.sensor_frames),
        );
        g(
            &mut out,
            "roadctx_sensor_records_total",
            "counter",
            "Records made by the perceived sensor frames.",
            ld(&self.sensor_records),
        );
        g(
            &mut out,
            "roadctx_sensor_frames_skipped_total",
            "counter",
            "Sensor frames skipped: incomplete after sensors.wait_ms, or unreadable.",
            ld(&self.sensor_skipped),
        );
        let _ = writeln!(
            out,
            "# HELP roadctx_sensor_missing_total Skipped sensor frames by missing modality."
        );
        let _ = writeln!(out, "# TYPE roadctx_sensor_missing_total counter");
        for (k, (sub, _)) in super::sensors::REQUIRED.iter().enumerate() {
            let _ = writeln!(
                out,
                "roadctx_sensor_missing_total{{modality=\"{sub}\"}} {}",
                ld(&self.sensor_missing[k])
            );
        }
        self.perception_latency.render(
            &mut out,
            "roadctx_perception_latency_seconds",
            "Time from a sensor frame being complete to its records handed to the worker.",
        );
        self.rule_events.render(
            &mut out,
            "roadctx_rule_events_total",
            "Event transitions published, by rule and status (start, update, end).",
            &["rule", "status"],
        );
        self.source_records.render(
            &mut out,
            "roadctx_source_records_total",
            "Records accepted, by source (unit); past 64 sources the rest count as _other.",
            &["source"],
        );
        let _ = writeln!(
            out,
            "# HELP roadctx_build_info The running build (always 1).\n# TYPE roadctx_build_info gauge\nroadctx_build_info{{version=\"{}\"}} 1",
            env!("CARGO_PKG_VERSION")
        );
        let (rss, fds) = process_figures();
        if let Some(v) = rss {
            g(
                &mut out,
                "process_resident_memory_bytes",
                "gauge",
                "Resident memory size in bytes.",
                v.to_string(),
            );
        }
        if let Some(v) = fds {
            g(
                &mut out,
                "process_open_fds",
                "gauge",
                "Open file descriptors.",
                v.to_string(),
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative() {
        let h = Histogram::default();
        h.observe(Duration::from_micros(50));
        h.observe(Duration::from_millis(3));
        h.observe(Duration::from_secs(2));
        let mut s = String::new();
        h.render(&mut s, "x", "h");
        assert!(s.contains("x_bucket{le=\"0.0001\"} 1\n"), "{s}");
        assert!(s.contains("x_bucket{le=\"0.005\"} 2\n"), "{s}");
        assert!(s.contains("x_bucket{le=\"1\"} 2\n"), "{s}");
        assert!(s.contains("x_bucket{le=\"+Inf\"} 3\n"), "{s}");
        assert!(s.contains("x_count 3\n"), "{s}");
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
        m.accepted.store(7, Ordering::Relaxed);
        m.count_event("slow", "start");
        m.count_event("slow", "start");
        m.count_event("a \"quoted\" rule", "end");
        let mut per = std::collections::BTreeMap::new();
        per.insert(Some("rsu-1".to_string()), 5);
        per.insert(None, 2);
        m.count_sources(per);
        let s = m.render();
        // two scrapes say the same
        assert_eq!(
            s.lines()
                .filter(|l| !l.starts_with("process_"))
                .collect::<Vec<_>>(),
            m.render()
                .lines()
                .filter(|l| !l.starts_with("process_"))
                .collect::<Vec<_>>()
        );
        for name in [
            "roadctx_records_accepted_total 7",
            "roadctx_records_rejected_total 0",
            "roadctx_ingest_lag_seconds",
            "roadctx_rule_events_total{rule=\"slow\",status=\"start\"} 2",
            "roadctx_rule_events_total{rule=\"a \\\"quoted\\\" rule\",status=\"end\"} 1",
            "roadctx_source_records_total{source=\"rsu-1\"} 5",
            "roadctx_source_records_total{source=\"\"} 2",
            "roadctx_build_info{version=",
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
