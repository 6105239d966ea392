//! The daemon's counters and gauges, and their Prometheus text exposition.
//!
//! Wall-clock time is used here (and only in `serve`): lag is the wall clock minus the
//! event time of the newest record flushed, the ingest rate is measured over the
//! wall-clock window since the previous scrape.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Upper bounds (seconds) of the latency histogram buckets.
const BUCKETS_S: [f64; 12] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0,
];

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
    rate: Mutex<(Instant, u64, f64)>,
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
            rate: Mutex::new((now, 0, 0.0)),
        }
    }
}

impl Metrics {
    /// Seconds since the daemon started.
    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    /// Accepted records per second since the previous call (at least 1 s apart; a call
    /// sooner returns the previous rate).
    pub fn ingest_rate(&self) -> f64 {
        let now = Instant::now();
        let acc = self.accepted.load(Ordering::Relaxed);
        let Ok(mut r) = self.rate.lock() else {
            return 0.0;
        };
        let dt = now.duration_since(r.0).as_secs_f64();
        if dt >= 1.0 {
            r.2 = acc.saturating_sub(r.1) as f64 / dt;
            *r = (now, acc, r.2);
        }
        r.2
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
            "roadctx_ingest_rate_records_per_second",
            "gauge",
            "Accepted records per second since the previous scrape.",
            format!("{}", self.ingest_rate()),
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
    fn render_has_every_family() {
        let m = Metrics::default();
        m.accepted.store(7, Ordering::Relaxed);
        let s = m.render();
        for name in [
            "roadctx_records_accepted_total 7",
            "roadctx_records_rejected_total 0",
            "roadctx_ingest_lag_seconds",
            "roadctx_ingest_rate_records_per_second",
            "roadctx_rule_latency_seconds_count 0",
            "roadctx_store_disk_bytes",
            "roadctx_store_retained_records_total 0",
            "roadctx_store_retained_events_total 0",
        ] {
            assert!(s.contains(name), "missing {name} in {s}");
        }
    }
}
