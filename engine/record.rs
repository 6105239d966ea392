//! The context record: one fused observation of one object at one instant, the paper's
//! FinalFusion = T ∪ G ∪ Obj ∪ C written as one JSON line.
//!
//! This module owns the schema (required and optional fields, their types and ranges) and
//! the validation of one line of outside input. It does not know about files or the store.

use chrono::{DateTime, FixedOffset, Utc};
use serde::{Deserialize, Serialize};

/// Longest accepted record line in bytes; longer lines are rejected, not truncated.
pub const MAX_RECORD_BYTES: usize = 64 * 1024;

/// One context record with every known field typed; unknown fields are kept in `extra`
/// and written back unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// Observation time (RFC 3339; kept with its original offset).
    pub ts: DateTime<FixedOffset>,
    /// Object (track) id, unique within a unit.
    pub object: String,
    /// Object class (car, truck, bus, motorbike, bicycle, pedestrian, ...).
    pub class: String,
    /// WGS84 latitude in degrees.
    pub lat: f64,
    /// WGS84 longitude in degrees.
    pub lon: f64,
    /// Frame number of the sensor tick this observation belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<i64>,
    /// Detection score in 0..1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
    /// Ground speed in metres per second.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_mps: Option<f64>,
    /// Heading in degrees clockwise from north.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// Lane id (as in the site file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lane: Option<String>,
    /// Lane index counted from the road's left edge.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lane_index: Option<i64>,
    /// Signed lateral offset from the lane centre in metres (+ right).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lateral_offset_m: Option<f64>,
    /// Object temperature from the thermal sensor in °C.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temp_c: Option<f64>,
    /// Per-modality confidences u_i (e.g. thermal, GPS, camera, LiDAR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u: Option<Vec<f64>>,
    /// Bounding box `[u1, v1, u2, v2]` in pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<[f64; 4]>,
    /// Sensor or unit id the record came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Every other field, kept and returned unchanged.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Record {
    /// Observation time in UTC.
    pub fn ts_utc(&self) -> DateTime<Utc> {
        self.ts.with_timezone(&Utc)
    }

    /// Position as a `geo` point (x = longitude, y = latitude).
    pub fn point(&self) -> geo::Point<f64> {
        geo::Point::new(self.lon, self.lat)
    }

    /// Parses and validates one JSON line into a full record.
    pub fn from_line(line: &str) -> Result<Record, RecordError> {
        // `KeyFields` checks every constraint the typed view cannot express (ranges, ids).
        KeyFields::parse(line)?;
        serde_json::from_str(line).map_err(|e| RecordError::from_json(e, line))
    }
}

/// Why one record line was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// The line is not valid JSON or a field has the wrong JSON type.
    #[error("{0}")]
    Json(String),
    /// A required field is absent.
    #[error("missing required field `{0}`")]
    Missing(&'static str),
    /// A field holds a value outside its allowed range.
    #[error("field `{field}` is {value}, expected {expected}")]
    Range {
        /// The field name.
        field: &'static str,
        /// The offending value, as text.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// `ts` is not an RFC 3339 time.
    #[error("field `ts` is `{0}`, expected an RFC 3339 time such as `2026-01-15T08:00:00.100Z`")]
    Time(String),
    /// The line is longer than [`MAX_RECORD_BYTES`].
    #[error("record is {0} bytes, longer than the limit of {MAX_RECORD_BYTES} bytes")]
    TooLong(usize),
    /// The JSON nests arrays and objects deeper than [`MAX_NESTING`].
    #[error("record nests deeper than {MAX_NESTING} levels of arrays and objects")]
    TooDeep,
    /// A string field holds something that cannot be used as an id.
    #[error("field `{0}` must be a non-empty string without control characters")]
    BadId(&'static str),
    /// A number (in any field, nested ones included) lies beyond a 64-bit float, so the
    /// record could be stored but never read back.
    #[error("field `{field}` holds `{value}`: number out of range of a 64-bit float")]
    NumberOutOfRange {
        /// The top-level field that holds it.
        field: String,
        /// The number as written (shortened when long).
        value: String,
    },
    /// A string (in any field or key) holds an unpaired UTF-16 surrogate escape such as
    /// `\ud800`, which is no text.
    #[error("field `{field}` holds a lone UTF-16 surrogate escape, which is not text")]
    LoneSurrogate {
        /// The top-level field that holds it.
        field: String,
    },
}

/// serde_json's message for a line it refused, without its " at line 1 column N" (the caller
/// reports the file's line) but with the column, and, where a value has the wrong type or
/// value, the field it is the value of (serde names only the type it expected).
pub(crate) fn json_message(e: &serde_json::Error, line: &str) -> String {
    let msg = e.to_string();
    let msg = match msg.rfind(" at line ") {
        Some(i) => format!("{} (column {})", &msg[..i], e.column()),
        None => msg,
    };
    // "invalid type: …", "invalid value: …", "invalid length …" (not a missing field)
    if e.classify() != serde_json::error::Category::Data || !msg.starts_with("invalid ") {
        return msg;
    }
    match field_before(line, e.column()) {
        // epoch numbers are ambiguous (seconds? milliseconds?): say what a time is
        Some("ts") => {
            format!("field `ts`: {msg}: an RFC 3339 time such as `2026-01-15T08:00:00.100Z`")
        }
        Some(field) => format!("field `{field}`: {msg}"),
        None => msg,
    }
}

/// The key of the member whose value ends at byte `column` of `line` (serde_json's column of
/// a type error), when the text before it reads `"key":` and the key is a plain name.
fn field_before(line: &str, column: usize) -> Option<&str> {
    let head = line.get(..column.min(line.len()))?;
    let colon = head.rfind(':')?;
    let before = head[..colon].trim_end().strip_suffix('"')?;
    let key = &before[before.rfind('"')? + 1..];
    let plain = !key.is_empty() && key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_');
    plain.then_some(key)
}

impl RecordError {
    fn from_json(e: serde_json::Error, line: &str) -> RecordError {
        let msg = json_message(&e, line);
        if let Some(field) = msg.strip_prefix("missing field `") {
            let name = field.split('`').next().unwrap_or("");
            for known in REQUIRED {
                if *known == name {
                    return RecordError::Missing(known);
                }
            }
        }
        RecordError::Json(msg)
    }
}

/// Deepest nesting of arrays and objects accepted in a record (extra fields included).
pub const MAX_NESTING: usize = 64;

/// True when the JSON text nests arrays/objects deeper than [`MAX_NESTING`] (strings skipped).
fn too_deep(line: &str) -> bool {
    // Deeper than MAX_NESTING takes more opening brackets than that: a record has a handful,
    // counted (vectorised) much faster than the walk below, which the count makes exact.
    let opening: usize = line
        .bytes()
        .map(|b| (b == b'[' || b == b'{') as usize)
        .sum();
    if opening <= MAX_NESTING {
        return false;
    }
    let (mut depth, mut in_str, mut escaped) = (0usize, false, false);
    for &b in line.as_bytes() {
        if in_str {
            match b {
                _ if escaped => escaped = false,
                b'\\' => escaped = true,
                b'"' => in_str = false,
                _ => {}
            }
            continue;
        }
        match b {
            b'"' => in_str = true,
            b'[' | b'{' => {
                depth += 1;
                if depth > MAX_NESTING {
                    return true;
                }
            }
            b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    false
}

/// Whether `line` may hold a value that the record's readers refuse although the checks
/// skip it (values of fields outside the schema are skipped, not parsed): a number with an
/// exponent or of more than 300 characters, or a `\u` escape. A cheap pass over the bytes;
/// [`unreadable_value`] then decides.
fn may_not_read_back(line: &str) -> bool {
    // a search for the rare bytes (`\`, `e`, `E`), then a look at their neighbour: about the
    // cost of the nesting count's pass on a usual record
    let b = line.as_bytes();
    let mut i = 0;
    while let Some(k) = b[i..]
        .iter()
        .position(|&c| c == b'\\' || (c | 0x20) == b'e')
    {
        let j = i + k;
        let suspect = if b[j] == b'\\' {
            b.get(j + 1) == Some(&b'u')
        } else {
            j > 0 && b[j - 1].is_ascii_digit()
        };
        if suspect {
            return true;
        }
        i = j + 1;
    }
    b.len() > 300 && b.iter().filter(|c| c.is_ascii_digit()).count() > 300
}

/// The first value of `line` that serde_json cannot read back into a [`Record`] although
/// it can skip it: a number beyond `f64` (`1e400`) or a string with a lone surrogate escape
/// (`"\ud800"`), in any field, nested or not, keys included. Walks the bytes; each suspect
/// token is decided by serde_json itself, so the answer is the readers' answer.
fn unreadable_value(line: &str) -> Option<RecordError> {
    let b = line.as_bytes();
    let (mut i, mut depth, mut expect_key) = (0usize, 0usize, false);
    let mut field = (0usize, 0usize);
    let name = |f: (usize, usize)| line.get(f.0..f.1).unwrap_or("").chars().take(64).collect();
    while i < b.len() {
        match b[i] {
            b'"' => {
                let start = i;
                let mut escaped_u = false;
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    if b[i] == b'\\' {
                        escaped_u |= b.get(i + 1) == Some(&b'u');
                        i += 1;
                    }
                    i += 1;
                }
                let end = i.min(b.len());
                i += 1;
                if depth == 1 && expect_key {
                    field = (start + 1, end);
                    expect_key = false;
                }
                if escaped_u {
                    let token = line.get(start..(end + 1).min(b.len()))?;
                    if serde_json::from_str::<String>(token).is_err() {
                        return Some(RecordError::LoneSurrogate { field: name(field) });
                    }
                }
                continue;
            }
            b'{' => {
                depth += 1;
                expect_key = depth == 1;
            }
            b'[' => depth += 1,
            b'}' | b']' => depth = depth.saturating_sub(1),
            b',' => expect_key = depth == 1,
            b'-' | b'0'..=b'9' => {
                let start = i;
                while i < b.len() && matches!(b[i], b'0'..=b'9' | b'.' | b'e' | b'E' | b'+' | b'-')
                {
                    i += 1;
                }
                let token = line.get(start..i)?;
                let exp = token.bytes().any(|c| c | 0x20 == b'e');
                if (exp || token.len() > 300) && token_out_of_range(token) {
                    let mut value: String = token.chars().take(40).collect();
                    if token.len() > 40 {
                        value.push_str("...");
                    }
                    return Some(RecordError::NumberOutOfRange {
                        field: name(field),
                        value,
                    });
                }
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    None
}

/// Whether a well-formed JSON number token is one serde_json refuses as out of range
/// (a malformed token is left to the parser's own message).
fn token_out_of_range(token: &str) -> bool {
    match serde_json::from_str::<f64>(token) {
        Ok(_) => false,
        Err(e) => e.to_string().starts_with("number out of range"),
    }
}

/// The required fields of a context record.
pub const REQUIRED: &[&str] = &["ts", "object", "class", "lat", "lon"];

/// The fields the store indexes, extracted and validated from one line without building
/// the full [`Record`]. Every optional field is type-checked too, so a line accepted here
/// always parses as a [`Record`].
#[derive(Debug, Clone, PartialEq)]
pub struct KeyFields {
    /// Observation time with its original offset.
    pub ts: DateTime<FixedOffset>,
    /// Microseconds since the Unix epoch (UTC).
    pub ts_us: i64,
    /// Object id.
    pub object: String,
    /// Object class.
    pub class: String,
    /// WGS84 latitude in degrees.
    pub lat: f64,
    /// WGS84 longitude in degrees.
    pub lon: f64,
}

/// Borrowed view used to validate a line quickly.
#[derive(Deserialize)]
struct Check<'a> {
    #[serde(borrow)]
    ts: std::borrow::Cow<'a, str>,
    #[serde(borrow)]
    object: std::borrow::Cow<'a, str>,
    #[serde(borrow)]
    class: std::borrow::Cow<'a, str>,
    lat: f64,
    lon: f64,
    #[serde(default)]
    #[allow(dead_code)]
    frame: Option<i64>,
    #[serde(default)]
    score: Option<f64>,
    #[serde(default)]
    speed_mps: Option<f64>,
    #[serde(default)]
    heading_deg: Option<f64>,
    #[serde(default, borrow)]
    #[allow(dead_code)]
    lane: Option<std::borrow::Cow<'a, str>>,
    #[serde(default)]
    #[allow(dead_code)]
    lane_index: Option<i64>,
    #[serde(default)]
    lateral_offset_m: Option<f64>,
    #[serde(default)]
    temp_c: Option<f64>,
    #[serde(default)]
    u: Option<Vec<f64>>,
    #[serde(default)]
    #[allow(dead_code)]
    bbox: Option<[f64; 4]>,
    #[serde(default, borrow)]
    #[allow(dead_code)]
    source: Option<std::borrow::Cow<'a, str>>,
}

fn range(
    field: &'static str,
    v: f64,
    lo: f64,
    hi: f64,
    expected: &'static str,
) -> Result<(), RecordError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(RecordError::Range {
            field,
            value: v.to_string(),
            expected,
        })
    }
}

fn check_id(field: &'static str, s: &str) -> Result<(), RecordError> {
    if s.is_empty() || s.len() > 256 || s.chars().any(char::is_control) {
        Err(RecordError::BadId(field))
    } else {
        Ok(())
    }
}

impl KeyFields {
    /// Validates one JSON line and returns the fields the store indexes.
    pub fn parse(line: &str) -> Result<KeyFields, RecordError> {
        if line.len() > MAX_RECORD_BYTES {
            return Err(RecordError::TooLong(line.len()));
        }
        if too_deep(line) {
            return Err(RecordError::TooDeep);
        }
        if may_not_read_back(line) {
            if let Some(e) = unreadable_value(line) {
                return Err(e);
            }
        }
        match fast_parse(line) {
            Some(k) => Ok(k),
            None => KeyFields::parse_serde(line),
        }
    }

    /// The checks of [`KeyFields::parse`] after the length and the nesting, through serde.
    fn parse_serde(line: &str) -> Result<KeyFields, RecordError> {
        let c: Check<'_> =
            serde_json::from_str(line).map_err(|e| RecordError::from_json(e, line))?;
        let ts =
            DateTime::parse_from_rfc3339(&c.ts).map_err(|_| RecordError::Time(c.ts.to_string()))?;
        check_id("object", &c.object)?;
        check_id("class", &c.class)?;
        range("lat", c.lat, -90.0, 90.0, "a latitude in -90..90 degrees")?;
        range(
            "lon",
            c.lon,
            -180.0,
            180.0,
            "a longitude in -180..180 degrees",
        )?;
        if let Some(s) = c.score {
            range("score", s, 0.0, 1.0, "a score in 0..1")?;
        }
        if let Some(s) = c.speed_mps {
            range("speed_mps", s, 0.0, 1000.0, "a speed in 0..1000 m/s")?;
        }
        if let Some(h) = c.heading_deg {
            range(
                "heading_deg",
                h,
                -360.0,
                360.0,
                "a heading in -360..360 degrees",
            )?;
        }
        if let Some(o) = c.lateral_offset_m {
            range(
                "lateral_offset_m",
                o,
                -1000.0,
                1000.0,
                "an offset in -1000..1000 m",
            )?;
        }
        if let Some(t) = c.temp_c {
            range(
                "temp_c",
                t,
                -273.15,
                2000.0,
                "a temperature in -273.15..2000 °C",
            )?;
        }
        if let Some(u) = &c.u {
            for &v in u {
                range("u", v, 0.0, 1.0, "confidences in 0..1")?;
            }
        }
        let ts_us = ts.timestamp_micros();
        Ok(KeyFields {
            ts,
            ts_us,
            object: c.object.into_owned(),
            class: c.class.into_owned(),
            lat: c.lat,
            lon: c.lon,
        })
    }
}

/// The fields of [`Check`] with the type serde gives them there: how [`fast_parse`] reads
/// each one.
#[derive(Clone, Copy)]
enum Kind {
    Ts,
    Id,
    Num,
    OptNum,
    OptInt,
    OptStr,
    U,
    Bbox,
}

/// [`KeyFields::parse`] of the usual record line without serde: the same checks on the same
/// values (numbers converted as serde_json converts them, `crate::runtime::scan`), for lines
/// whose strings have no escapes and whose numbers no exponents. `None` for anything else and
/// for every line that fails a check, which the serde path then reads (and reports, with the
/// message it always gave): a line accepted here is accepted there, with equal fields.
fn fast_parse(line: &str) -> Option<KeyFields> {
    use crate::runtime::scan::Cur;
    let mut c = Cur::new(line);
    let (mut ts, mut object, mut class) = (None, None, None);
    let (mut lat, mut lon) = (None, None);
    // Known fields seen: a repeated one is serde's "duplicate field" error.
    let mut seen = 0u32;
    c.ws();
    c.eat(b'{')?;
    c.ws();
    if c.peek()? == b'}' {
        return None;
    }
    loop {
        c.ws();
        let key = c.str()?;
        c.ws();
        c.eat(b':')?;
        c.ws();
        let (bit, kind) = match key {
            "ts" => (0, Kind::Ts),
            "object" => (1, Kind::Id),
            "class" => (2, Kind::Id),
            "lat" => (3, Kind::Num),
            "lon" => (4, Kind::Num),
            "frame" => (5, Kind::OptInt),
            "score" => (6, Kind::OptNum),
            "speed_mps" => (7, Kind::OptNum),
            "heading_deg" => (8, Kind::OptNum),
            "lane" => (9, Kind::OptStr),
            "lane_index" => (10, Kind::OptInt),
            "lateral_offset_m" => (11, Kind::OptNum),
            "temp_c" => (12, Kind::OptNum),
            "u" => (13, Kind::U),
            "bbox" => (14, Kind::Bbox),
            "source" => (15, Kind::OptStr),
            _ => {
                c.skip(0)?;
                (u32::MAX, Kind::Num)
            }
        };
        if bit != u32::MAX {
            if seen & (1 << bit) != 0 {
                return None;
            }
            seen |= 1 << bit;
            let range_of = |v: f64| -> Option<()> {
                let (lo, hi) = match bit {
                    3 => range::LAT,
                    4 => range::LON,
                    6 => range::SCORE,
                    7 => range::SPEED,
                    8 => range::HEADING,
                    11 => range::LATERAL,
                    12 => range::TEMP,
                    13 => range::U,
                    _ => return Some(()),
                };
                (v.is_finite() && v >= lo && v <= hi).then_some(())
            };
            match kind {
                Kind::Ts => ts = Some(c.str()?),
                Kind::Id => {
                    let v = c.str()?;
                    check_id("", v).ok()?;
                    if bit == 1 {
                        object = Some(v);
                    } else {
                        class = Some(v);
                    }
                }
                Kind::Num => {
                    let v = c.num()?;
                    range_of(v)?;
                    if bit == 3 {
                        lat = Some(v);
                    } else {
                        lon = Some(v);
                    }
                }
                Kind::OptNum => {
                    if let Some(v) = c.opt_num()? {
                        range_of(v)?;
                    }
                }
                Kind::OptInt => {
                    if !c.null() {
                        c.int()?;
                    }
                }
                Kind::OptStr => {
                    if !c.null() {
                        c.str()?;
                    }
                }
                Kind::U | Kind::Bbox => {
                    if !c.null() {
                        c.eat(b'[')?;
                        c.ws();
                        let mut n = 0;
                        if c.eat(b']').is_none() {
                            loop {
                                c.ws();
                                range_of(c.num()?)?;
                                n += 1;
                                c.ws();
                                match c.peek()? {
                                    b',' => c.i += 1,
                                    b']' => {
                                        c.i += 1;
                                        break;
                                    }
                                    _ => return None,
                                }
                            }
                        }
                        if matches!(kind, Kind::Bbox) && n != 4 {
                            return None;
                        }
                    }
                }
            }
        }
        c.ws();
        match c.peek()? {
            b',' => c.i += 1,
            b'}' => {
                c.i += 1;
                break;
            }
            _ => return None,
        }
    }
    c.ws();
    if !c.at_end() {
        return None;
    }
    let ts_text = ts?;
    let (object, class, lat, lon) = (object?, class?, lat?, lon?);
    let ts = parse_rfc3339_cached(ts_text)?;
    Some(KeyFields {
        ts,
        ts_us: ts.timestamp_micros(),
        object: object.to_string(),
        class: class.to_string(),
        lat,
        lon,
    })
}

/// The ranges (inclusive) of [`KeyFields::parse_serde`]'s checks, for the checks without serde
/// (this module's `fast_parse`, the runtime's combined scan `crate::runtime::scan`).
pub(crate) mod range {
    /// `lat`, degrees.
    pub(crate) const LAT: (f64, f64) = (-90.0, 90.0);
    /// `lon`, degrees.
    pub(crate) const LON: (f64, f64) = (-180.0, 180.0);
    /// `score`.
    pub(crate) const SCORE: (f64, f64) = (0.0, 1.0);
    /// `speed_mps`, m/s.
    pub(crate) const SPEED: (f64, f64) = (0.0, 1000.0);
    /// `heading_deg`, degrees.
    pub(crate) const HEADING: (f64, f64) = (-360.0, 360.0);
    /// `lateral_offset_m`, m.
    pub(crate) const LATERAL: (f64, f64) = (-1000.0, 1000.0);
    /// `temp_c`, °C.
    pub(crate) const TEMP: (f64, f64) = (-273.15, 2000.0);
    /// Each value of `u`.
    pub(crate) const U: (f64, f64) = (0.0, 1.0);
}

/// Whether `line` passes [`KeyFields::parse`]'s first checks (length, nesting, and no value
/// that may not read back), which the checks without serde leave to it.
pub(crate) fn passes_size_checks(line: &str) -> bool {
    line.len() <= MAX_RECORD_BYTES && !too_deep(line) && !may_not_read_back(line)
}

/// Whether `s` passes the check of the `object` and `class` ids.
pub(crate) fn id_ok(s: &str) -> bool {
    check_id("", s).is_ok()
}

/// `DateTime::parse_from_rfc3339`, remembering the last text parsed on this thread: the
/// records of one frame share their `ts`.
pub(crate) fn parse_rfc3339_cached(s: &str) -> Option<DateTime<FixedOffset>> {
    thread_local! {
        static LAST: std::cell::RefCell<(String, Option<DateTime<FixedOffset>>)> =
            const { std::cell::RefCell::new((String::new(), None)) };
    }
    LAST.with(|last| {
        let mut last = last.borrow_mut();
        if last.1.is_some() && last.0 == s {
            return last.1;
        }
        let t = DateTime::parse_from_rfc3339(s).ok()?;
        last.0.clear();
        last.0.push_str(s);
        last.1 = Some(t);
        Some(t)
    })
}

/// Parses an RFC 3339 time given on the command line or in a query.
pub fn parse_time(s: &str) -> Result<DateTime<Utc>, RecordError> {
    DateTime::parse_from_rfc3339(s)
        .map(|t| t.with_timezone(&Utc))
        .map_err(|_| RecordError::Time(s.to_string()))
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_value_of_the_wrong_type_is_named_by_its_field() {
        let cases = [
            (
                r#"{"ts":1768464000,"object":"a","class":"car","lat":1,"lon":2}"#,
                Some("ts"),
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"speed_mps":"fast"}"#,
                Some("speed_mps"),
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z", "object" : 7,"class":"car","lat":1,"lon":2}"#,
                Some("object"),
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"u":[1,"x"]}"#,
                Some("u"),
            ),
            // no member before it: the message stays serde's
            ("[1,2,3]", None),
        ];
        for (line, field) in cases {
            let e = serde_json::from_str::<Record>(line).unwrap_err();
            let msg = json_message(&e, line);
            assert!(msg.contains("invalid type"), "{msg}");
            if field == Some("ts") {
                assert!(
                    msg.ends_with("an RFC 3339 time such as `2026-01-15T08:00:00.100Z`"),
                    "{msg}"
                );
            }
            match field {
                Some(f) => assert!(
                    msg.starts_with(&format!("field `{f}`: invalid type")),
                    "{msg}"
                ),
                None => assert!(msg.starts_with("invalid type"), "{msg}"),
            }
        }
        // a syntax error names no field
        let line = r#"{"ts":"2026-01-15T08:00:00Z","object":"a","#;
        let e = serde_json::from_str::<Record>(line).unwrap_err();
        assert!(!json_message(&e, line).starts_with("field"));
    }

    use super::*;

    const LINE: &str = r#"{"ts":"2026-01-15T08:00:00.100Z","frame":1,"object":"obj-00007","class":"car","score":0.91,"lat":40.7501234,"lon":-73.9833456,"speed_mps":12.3,"heading_deg":29.4,"lane":"L1","lane_index":1,"lateral_offset_m":-0.31,"temp_c":21.4,"u":[0.71,0.66,0.93,0.58],"vendor":{"x":1}}"#;

    #[test]
    fn parses_the_workload_schema_and_keeps_extra_fields() {
        let r = Record::from_line(LINE).unwrap();
        assert_eq!(r.object, "obj-00007");
        assert_eq!(r.u.as_deref(), Some(&[0.71, 0.66, 0.93, 0.58][..]));
        assert_eq!(r.extra["vendor"]["x"], 1);
        let k = KeyFields::parse(LINE).unwrap();
        assert_eq!(k.ts_us, 1_768_464_000_100_000);
    }

    #[test]
    fn the_fast_check_agrees_with_serde_or_leaves_the_line_to_it() {
        // The runtime scanner's generated lines: odd numbers, escapes, nulls, repeated keys,
        // nesting, truncation.
        use crate::runtime::scan::tests::{line, Lcg};
        let mut r = Lcg(11);
        let (mut fast, mut total) = (0, 0);
        for _ in 0..40_000 {
            let l = line(&mut r);
            if too_deep(&l) {
                continue;
            }
            total += 1;
            let Some(k) = fast_parse(&l) else { continue };
            fast += 1;
            let want = KeyFields::parse_serde(&l);
            assert_eq!(Ok(&k), want.as_ref(), "{l}");
            let want = want.unwrap();
            assert_eq!(
                (k.lat.to_bits(), k.lon.to_bits(), k.ts.offset()),
                (want.lat.to_bits(), want.lon.to_bits(), want.ts.offset()),
                "{l}"
            );
        }
        assert!(fast * 20 > total, "{fast} of {total}");
        assert_eq!(KeyFields::parse(LINE), KeyFields::parse_serde(LINE));
        assert!(fast_parse(LINE).is_some());
    }

    #[test]
    fn values_that_cannot_be_read_back_are_refused_in_any_field() {
        let base = r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"#;
        for (tail, want) in [
            (
                r#""x":1e400}"#,
                "field `x` holds `1e400`: number out of range",
            ),
            (r#""x":{"y":[0,-1E+309]}}"#, "field `x` holds `-1E+309`"),
            (r#""speed_mps":1e999}"#, "field `speed_mps` holds `1e999`"),
            (
                r#""note":"\ud800"}"#,
                "field `note` holds a lone UTF-16 surrogate",
            ),
            (
                r#""x":["\udfff"]}"#,
                "field `x` holds a lone UTF-16 surrogate",
            ),
            (
                r#""x":{"\ud800\u0041":1}}"#,
                "field `x` holds a lone UTF-16 surrogate",
            ),
        ] {
            let line = format!("{base}{tail}");
            let err = KeyFields::parse(&line).unwrap_err().to_string();
            assert!(err.contains(want), "{line}: got `{err}`, want `{want}`");
            assert!(Record::from_line(&line).is_err(), "{line}");
        }
        // what reads back is still accepted, exponents, big integers and pairs included
        for tail in [
            r#""x":1e-400}"#,
            r#""x":1.5e300,"y":"2e400"}"#,
            r#""x":123456789012345678901234567890}"#,
            r#""note":"\ud83d\ude97 \u00e9"}"#,
        ] {
            let line = format!("{base}{tail}");
            assert!(KeyFields::parse(&line).is_ok(), "{line}");
            assert!(Record::from_line(&line).is_ok(), "{line}");
        }
    }

    #[test]
    fn offsets_are_normalised_to_utc() {
        let a = KeyFields::parse(
            r#"{"ts":"2026-01-15T09:00:00+01:00","object":"a","class":"car","lat":1,"lon":2}"#,
        )
        .unwrap();
        let b = KeyFields::parse(
            r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2}"#,
        )
        .unwrap();
        assert_eq!(a.ts_us, b.ts_us);
    }

    #[test]
    fn bad_records_get_clear_reasons() {
        let cases = [
            (
                r#"{"object":"a","class":"car","lat":1,"lon":2}"#,
                "missing required field `ts`",
            ),
            (
                r#"{"ts":"yesterday","object":"a","class":"car","lat":1,"lon":2}"#,
                "field `ts` is `yesterday`",
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":91,"lon":2}"#,
                "field `lat` is 91",
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"speed_mps":"fast"}"#,
                "invalid type",
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"","class":"car","lat":1,"lon":2}"#,
                "field `object` must be",
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"u":[1.5]}"#,
                "field `u` is 1.5",
            ),
            ("{\"ts\":", "EOF"),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"x":[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]}"#,
                "nests deeper",
            ),
            (
                r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1,"lon":2,"x":"[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[\\\""}"#,
                "__ok__",
            ),
        ];
        for (line, want) in cases {
            if want == "__ok__" {
                assert!(KeyFields::parse(line).is_ok(), "{line}");
                continue;
            }
            let err = KeyFields::parse(line).unwrap_err().to_string();
            assert!(err.contains(want), "{line}: got `{err}`, want `{want}`");
        }
    }
}
