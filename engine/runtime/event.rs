//! Events: what a rule reports while its condition holds, with a start / update / end
//! lifecycle, a stable id (a hash of rule, key objects and start time, so a replay of the same
//! input gives the same ids), DENM-shaped fields where the rule declares a cause, and links
//! to the records behind it (their `ts` and `object`, the store's key). Serialised as one JSON
//! line with a fixed field order, so the same input gives byte-identical output.

use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;

use super::obj::format_ts;

/// Lifecycle step of an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// The condition started to hold.
    Start,
    /// It still holds and the event's fields changed.
    Update,
    /// It stopped holding (or `until` held, or the objects left).
    End,
}

impl Status {
    /// The lowercase name used in topics and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Start => "start",
            Status::Update => "update",
            Status::End => "end",
        }
    }
}

/// A field value of an event.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum FieldValue {
    /// A number in SI.
    Num(f64),
    /// A bool.
    Bool(bool),
    /// A string (or object id).
    Str(String),
    /// A list (`objects(...)`: object ids).
    List(Vec<FieldValue>),
    /// No value (a missing field or an empty aggregate).
    Null,
}

impl std::fmt::Display for FieldValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FieldValue::Num(v) => write!(f, "{v}"),
            FieldValue::Bool(b) => write!(f, "{b}"),
            FieldValue::Str(s) => write!(f, "{s:?}"),
            FieldValue::List(v) => {
                f.write_str("[")?;
                for (i, x) in v.iter().enumerate() {
                    if i > 0 {
                        f.write_str(", ")?;
                    }
                    write!(f, "{x}")?;
                }
                f.write_str("]")
            }
            FieldValue::Null => f.write_str("null"),
        }
    }
}

/// Event fields in declaration order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Fields(pub Vec<(String, FieldValue)>);

impl Fields {
    /// The value of field `name`.
    pub fn get(&self, name: &str) -> Option<&FieldValue> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }
}

impl Serialize for Fields {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// DENM-shaped part of an event (ETSI EN 302 637-3 situation container, simplified).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Denm {
    /// Cause code.
    pub cause: u8,
    /// Sub-cause code (0 when the rule gives none).
    pub sub_cause: u8,
    /// Detection time (the event's start), RFC 3339.
    pub detection_time: String,
    /// Reference time (this message), RFC 3339.
    pub reference_time: String,
    /// Validity duration in seconds.
    pub validity_s: f64,
    /// Relevance radius around the event position in metres.
    pub relevance_m: f64,
    /// Whether this message cancels the event (`end`).
    pub termination: bool,
}

/// A link to one record behind an event.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordLink {
    /// The record's time, RFC 3339.
    pub ts: String,
    /// Microseconds since the epoch (the store's key).
    pub ts_us: i64,
    /// The record's object id.
    pub object: String,
}

/// One lifecycle message of an event.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// Stable id, the same for start, updates and end.
    pub id: String,
    /// Rule name.
    pub rule: String,
    /// Event name (`emit NAME`).
    pub event: String,
    /// Lifecycle step.
    pub status: Status,
    /// Time of this message (the frame's), RFC 3339.
    pub ts: String,
    /// Same, microseconds.
    pub ts_us: i64,
    /// Start of the event, microseconds.
    pub start_us: i64,
    /// The unit whose records raised it, where records name one (`source`); its id then
    /// names the unit too, as object ids are unique within a unit only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Object ids of the key (one, or two for a pair).
    pub objects: Vec<String>,
    /// Emitted fields.
    pub fields: Fields,
    /// Position (the first key object's latitude).
    pub lat: f64,
    /// Position longitude.
    pub lon: f64,
    /// Severity.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub severity: Option<&'static str>,
    /// Why it ended (`condition`, `until`, `lost`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<&'static str>,
    /// DENM fields, when the rule declares a cause.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub denm: Option<Denm>,
    /// The records behind this message (the key objects' records of this frame).
    pub records: Vec<RecordLink>,
    /// Rule file (so `explain` can re-evaluate).
    pub rules_file: String,
    /// The rule's look-back horizon in seconds.
    pub horizon_s: f64,
}

impl Event {
    /// A message of rule `rule` with no objects, fields or position: for an evaluator of
    /// one's own behind [`crate::flow::rules::Evaluator`], which then fills in what it knows.
    pub fn new(id: impl Into<String>, rule: impl Into<String>, status: Status, ts_us: i64) -> Self {
        let rule = rule.into();
        Event {
            id: id.into(),
            event: rule.clone(),
            rule,
            status,
            ts: format_ts(ts_us),
            ts_us,
            start_us: ts_us,
            source: None,
            objects: Vec::new(),
            fields: Fields::default(),
            lat: 0.0,
            lon: 0.0,
            severity: None,
            reason: None,
            denm: None,
            records: Vec::new(),
            rules_file: String::new(),
            horizon_s: 0.0,
        }
    }

    /// The event as one JSON line (no newline): what is printed, stored and published.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// The `(id, time, JSON bytes)` row the store's events tree takes.
    pub fn store_row(&self) -> (String, i64, Vec<u8>) {
        (self.id.clone(), self.ts_us, self.to_json().into_bytes())
    }

    /// The same message as raised by unit `source`: its id names the unit too.
    pub fn from_source(mut self, source: &str) -> Self {
        self.id = event_id(&self.rule, &[source, &self.id], self.start_us);
        self.source = Some(source.to_string());
        self
    }
}

/// Stable event id: FNV-1a 64 of rule, key objects and start time, in hex.
pub fn event_id(rule: &str, objects: &[&str], start_us: i64) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |b: &[u8]| {
        for &x in b {
            h ^= x as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        h ^= 0xff;
        h = h.wrapping_mul(0x0100_0000_01b3);
    };
    eat(rule.as_bytes());
    for o in objects {
        eat(o.as_bytes());
    }
    eat(&start_us.to_be_bytes());
    format!("{rule}-{h:016x}")
}

/// A record link for `object` at `ts_us`.
pub fn link(ts_us: i64, object: &str) -> RecordLink {
    RecordLink {
        ts: format_ts(ts_us),
        ts_us,
        object: object.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_stable_and_distinct() {
        let a = event_id("r", &["a"], 1);
        assert_eq!(a, event_id("r", &["a"], 1));
        assert_ne!(a, event_id("r", &["a"], 2));
        assert_ne!(event_id("r", &["ab"], 1), event_id("r", &["a", "b"], 1));
        assert!(a.starts_with("r-"));
    }
}
