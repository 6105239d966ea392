//! Record fusion: the paper's Algorithm 1 for text/numeric records from two sources.
//!
//! Two tables (CSV exports, e.g. of a GPS log and a thermal log) are fused in four steps:
//! 1. **Align columns**: header names are tokenised, lower-cased, stripped of punctuation and
//!    stop words, stemmed, and mapped to a canonical quantity (`ts`, `lat`, `lon`, `temp_c`,
//!    `speed_mps`, `altitude_m`, `object` for an object's id such as `Classified Object`,
//!    `class` for its class) or, for any other column, aligned by its stemmed tokens and
//!    written under its words (`Sensor Readings` → `sensor_readings`). A location column
//!    whose cells each hold a coordinate pair (`40.748440, -73.984559`) becomes two columns,
//!    `lat` and `lon`. Section 2's cases are told apart per column pair: (a) identical name
//!    and format, (b) a column only one side has, (c) the same quantity in a different name
//!    or format.
//! 2. **Normalise values** of each aligned column to one representation: degrees from
//!    decimal, `40°44'54.4"N`, `40 44 54.4 N` or `40°44.9'N`; °C from `24 °C`, `297.15 K`
//!    or `75.2 °F`; UTC seconds from RFC 3339 / ISO 8601 with any zone offset or from
//!    numbers; text to a set of stemmed tokens without punctuation and stop words.
//! 3. **Index and match**: B's normalised values go into an inverted index (text stems and
//!    numeric tolerance buckets); each A record is scored against the B records it shares an
//!    index key with. Similarity is the mean over shared columns of 1/0 for numbers within
//!    the quantity's tolerance and Jaccard overlap for text. Pairs at or above the threshold
//!    are matched one-to-one, best first (ties by file order).
//! 4. **Fuse by union**: a matched pair becomes one record with the union of the columns
//!    (A's value where both have one; a disagreement is reported as a conflict); records
//!    without a match are kept as they are. Every decision is in the [`FusionReport`].

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

/// Why a table could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// The file could not be read.
    #[error("cannot read `{}`", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A line is not valid CSV for this table.
    #[error("csv `{}`:{line}: expected {expected}, found {found}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was expected.
        expected: String,
        /// What was found.
        found: String,
    },
}

/// A table of text cells with the line number of every row.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Where it came from (for messages).
    pub path: PathBuf,
    /// Header cells.
    pub header: Vec<String>,
    /// Rows of cells, each as long as the header.
    pub rows: Vec<Vec<String>>,
    /// 1-based line number of each row.
    pub lines: Vec<usize>,
}

/// Reads a CSV file (RFC 4180: commas, `"` quoting with `""` escapes, a header row).
pub fn read_csv(path: &Path) -> Result<Table, RecordError> {
    let text = std::fs::read_to_string(path).map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_csv(&text, path)
}

/// Parses CSV text; `path` is used in errors only.
pub fn parse_csv(text: &str, path: &Path) -> Result<Table, RecordError> {
    let err = |line: usize, expected: String, found: String| RecordError::Csv {
        path: path.to_path_buf(),
        line,
        expected,
        found,
    };
    let mut records: Vec<(usize, Vec<String>)> = Vec::new();
    let mut cells: Vec<String> = Vec::new();
    let mut cell = String::new();
    let mut in_quotes = false;
    let mut line = 1usize;
    let mut start_line = 1usize;
    let mut chars = text.chars().peekable();
    let mut any = false;
    while let Some(c) = chars.next() {
        if in_quotes {
            match c {
                '"' if chars.peek() == Some(&'"') => {
                    chars.next();
                    cell.push('"');
                }
                '"' => in_quotes = false,
                '\n' => {
                    line += 1;
                    cell.push('\n');
                }
                _ => cell.push(c),
            }
            continue;
        }
        match c {
            '"' if cell.trim().is_empty() => {
                cell.clear();
                in_quotes = true;
                any = true;
            }
            ',' => {
                cells.push(std::mem::take(&mut cell).trim().to_string());
                any = true;
            }
            '\r' => {}
            '\n' => {
                if any || !cell.trim().is_empty() {
                    cells.push(std::mem::take(&mut cell).trim().to_string());
                    records.push((start_line, std::mem::take(&mut cells)));
                }
                cell.clear();
                any = false;
                line += 1;
                start_line = line;
            }
            _ => {
                cell.push(c);
                any = true;
            }
        }
    }
    if in_quotes {
        return Err(err(
            start_line,
            "a closing `\"`".into(),
            "end of file".into(),
        ));
    }
    if any || !cell.trim().is_empty() {
        cells.push(cell.trim().to_string());
        records.push((start_line, cells));
    }
    let mut it = records.into_iter();
    let Some((_, header)) = it.next() else {
        return Err(err(1, "a header row".into(), "an empty file".into()));
    };
    let mut seen = HashSet::new();
    for h in &header {
        if h.is_empty() || !seen.insert(h.to_ascii_lowercase()) {
            return Err(err(
                1,
                "unique, non-empty column names".into(),
                format!("`{h}`"),
            ));
        }
    }
    let mut rows = Vec::new();
    let mut lines = Vec::new();
    for (ln, r) in it {
        if r.len() != header.len() {
            return Err(err(
                ln,
                format!("{} cells like the header", header.len()),
                format!("{} cells", r.len()),
            ));
        }
        rows.push(r);
        lines.push(ln);
    }
    Ok(Table {
        path: path.to_path_buf(),
        header,
        rows,
        lines,
    })
}

/// Writes a table as CSV, quoting cells that need it.
pub fn to_csv(header: &[String], rows: &[Vec<String>]) -> String {
    let q = |s: &str| {
        if s.contains([',', '"', '\n', '\r']) || s.starts_with(' ') || s.ends_with(' ') {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_string()
        }
    };
    let mut out = String::new();
    for r in std::iter::once(header).chain(rows.iter().map(Vec::as_slice)) {
        let line: Vec<String> = r.iter().map(|c| q(c)).collect();
        out.push_str(&line.join(","));
        out.push('\n');
    }
    out
}

// ---------------------------------------------------------------- text normalisation

/// English stop words dropped from text and header names.
pub const STOP_WORDS: [&str; 34] = [
    "a", "an", "and", "are", "as", "at", "be", "by", "for", "from", "has", "in", "is", "it", "its",
    "of", "on", "or", "that", "the", "to", "was", "were", "will", "with", "this", "these", "those",
    "there", "here", "into", "than", "then", "but",
];

/// Splits text into lower-case alphanumeric tokens (punctuation is a separator and dropped).
pub fn tokenize(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    for c in text.chars() {
        if c.is_alphanumeric()
            || (c == '.' && cur.chars().last().is_some_and(|p| p.is_ascii_digit()))
        {
            cur.extend(c.to_lowercase());
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur).trim_end_matches('.').to_string());
        }
    }
    if !cur.is_empty() {
        out.push(cur.trim_end_matches('.').to_string());
    }
    out.retain(|t| !t.is_empty());
    out
}

fn is_vowel(b: &[u8], i: usize) -> bool {
    match b[i] {
        b'a' | b'e' | b'i' | b'o' | b'u' => true,
        b'y' => i > 0 && !is_vowel(b, i - 1),
        _ => false,
    }
}

fn has_vowel(s: &str) -> bool {
    let b = s.as_bytes();
    (0..b.len()).any(|i| is_vowel(b, i))
}

/// A light suffix-stripping stemmer (Porter's steps 1a–1b and a few step-2/3 suffixes).
///
/// `sensors` → `sensor`, `readings` → `read`, `measured` → `measur`, `temperatures` →
/// `temperatur`. Not a full Porter stemmer: it only has to map the same word in different
/// inflections to one key, which is what matching needs.
pub fn stem(word: &str) -> String {
    let mut w = word.to_lowercase();
    if w.len() <= 3 || !w.is_ascii() || w.chars().any(|c| c.is_ascii_digit()) {
        return w;
    }
    // step 1a
    if w.ends_with("sses") || w.ends_with("ies") {
        w.truncate(w.len() - 2);
    } else if w.ends_with('s') && !w.ends_with("ss") && !w.ends_with("us") {
        w.pop();
    }
    // step 1b
    for suf in ["ing", "ed"] {
        if let Some(base) = w.strip_suffix(suf) {
            if has_vowel(base) && base.len() >= 3 {
                w = base.to_string();
                let b = w.as_bytes();
                let n = b.len();
                if n >= 2 && b[n - 1] == b[n - 2] && !matches!(b[n - 1], b'l' | b's' | b'z') {
                    w.pop();
                }
            }
            break;
        }
    }
    for (suf, rep) in [
        ("ational", "ate"),
        ("ation", "ate"),
        ("ness", ""),
        ("ment", ""),
        ("ity", ""),
        ("ful", ""),
    ] {
        if let Some(base) = w.strip_suffix(suf) {
            if base.len() >= 3 {
                w = format!("{base}{rep}");
            }
            break;
        }
    }
    if let Some(base) = w.strip_suffix('e') {
        if base.len() >= 4 {
            w = base.to_string();
        }
    }
    w
}

/// Tokenise, drop stop words, stem: the normalised token set of a text cell.
pub fn text_tokens(text: &str) -> Vec<String> {
    tokenize(text)
        .into_iter()
        .filter(|t| !STOP_WORDS.contains(&t.as_str()))
        .map(|t| stem(&t))
        .collect()
}

// ---------------------------------------------------------------- quantities and values

/// What a column measures, after alignment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Quantity {
    /// Time, normalised to UTC seconds since the Unix epoch.
    Time,
    /// Latitude in degrees.
    Latitude,
    /// Longitude in degrees.
    Longitude,
    /// Temperature in °C.
    Temperature,
    /// Speed in m/s.
    Speed,
    /// Altitude in metres.
    Altitude,
    /// The id of an object (`Car1`, `obj-00007`), compared as text.
    Object,
    /// The class of an object (`car`, `truck`), compared as text.
    Class,
    /// Any other number.
    Number,
    /// Free text.
    Text,
}

impl Quantity {
    /// Absolute tolerance under which two values are the same measurement.
    pub fn tolerance(self) -> f64 {
        match self {
            Quantity::Time => 0.5,                            // s
            Quantity::Latitude | Quantity::Longitude => 1e-5, // ≈ 1 m
            Quantity::Temperature => 0.05,                    // °C
            Quantity::Speed => 0.05,                          // m/s
            Quantity::Altitude => 0.5,                        // m
            Quantity::Number | Quantity::Text | Quantity::Object | Quantity::Class => 1e-9,
        }
    }

    fn canonical(self) -> Option<&'static str> {
        match self {
            Quantity::Time => Some("ts"),
            Quantity::Latitude => Some("lat"),
            Quantity::Longitude => Some("lon"),
            Quantity::Temperature => Some("temp_c"),
            Quantity::Speed => Some("speed_mps"),
            Quantity::Altitude => Some("altitude_m"),
            Quantity::Object => Some("object"),
            Quantity::Class => Some("class"),
            _ => None,
        }
    }
}

/// Unit hint carried by a header name (`temp_k`, `speed (km/h)`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Unit {
    None,
    Kelvin,
    Fahrenheit,
    Kmh,
    Knots,
}

/// A column after alignment.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// The header as written.
    pub raw: String,
    /// Name used in the fused output: the canonical name of a known quantity, else the
    /// header's words in lower case joined by `_`.
    pub name: String,
    /// What columns are aligned by: the canonical name, else the header's stemmed words.
    pub key: String,
    /// The quantity.
    pub quantity: Quantity,
    /// A short description of the value format seen (`decimal`, `dms`, `kelvin`, `rfc3339+02:00`, …).
    pub format: String,
    unit: Unit,
    /// Latitude or longitude read from a cell holding both (`40.7, -73.9`).
    pair: bool,
}

/// Header words naming an object's identity, and its class (the head noun, the last word,
/// decides between them: `Classified Object` is an object, `object class` a class).
const OBJECT_WORDS: [&str; 5] = ["object", "obj", "vehicle", "target", "track"];
const CLASS_WORDS: [&str; 5] = ["class", "classified", "classification", "category", "label"];
/// Header words of a column that may hold a coordinate pair.
const LOCATION_WORDS: [&str; 8] = [
    "location",
    "position",
    "coordinates",
    "coordinate",
    "coords",
    "coord",
    "latlon",
    "latlng",
];

/// The header's words, lower case, stop words dropped.
fn header_words(raw: &str) -> Vec<String> {
    tokenize(raw)
        .into_iter()
        .filter(|t| !STOP_WORDS.contains(&t.as_str()))
        .collect()
}

/// The quantity, unit hint, output name and alignment key of a header.
fn header_quantity(raw: &str) -> (Quantity, Unit, String, String) {
    let toks = header_words(raw);
    let has = |w: &[&str]| toks.iter().any(|t| w.contains(&t.as_str()));
    let unit = if has(&["k", "kelvin"]) {
        Unit::Kelvin
    } else if has(&["f", "fahrenheit"]) {
        Unit::Fahrenheit
    } else if has(&["kmh", "kph"]) || raw.to_ascii_lowercase().contains("km/h") {
        Unit::Kmh
    } else if has(&["kn", "knot", "knots", "kt"]) {
        Unit::Knots
    } else {
        Unit::None
    };
    let last = toks.last().map(String::as_str).unwrap_or("");
    let q = if has(&["lat", "latitude"]) {
        Quantity::Latitude
    } else if has(&["lon", "lng", "long", "longitude"]) {
        Quantity::Longitude
    } else if has(&[
        "temp",
        "temperature",
        "temperatures",
        "celsius",
        "kelvin",
        "fahrenheit",
        "thermal",
    ]) {
        Quantity::Temperature
    } else if has(&["time", "timestamp", "datetime", "ts", "utc", "date"]) {
        Quantity::Time
    } else if has(&["speed", "velocity", "spd", "sog"]) {
        Quantity::Speed
    } else if has(&["alt", "altitude", "elevation", "height"]) {
        Quantity::Altitude
    } else if OBJECT_WORDS.contains(&last) {
        Quantity::Object
    } else if CLASS_WORDS.contains(&last) {
        Quantity::Class
    } else if has(&OBJECT_WORDS) {
        Quantity::Object
    } else if has(&CLASS_WORDS) {
        Quantity::Class
    } else {
        Quantity::Text // refined to Number from the values
    };
    let fallback = |words: Vec<String>| {
        let w = words.join("_");
        if w.is_empty() {
            raw.to_ascii_lowercase()
        } else {
            w
        }
    };
    match q.canonical() {
        Some(c) => (q, unit, c.to_string(), c.to_string()),
        None => (
            q,
            unit,
            fallback(toks.clone()),
            fallback(toks.iter().map(|t| stem(t)).collect()),
        ),
    }
}

/// An angle in degrees and the format it was written in (`decimal`, `dm`, `dms`).
pub type Angle = (f64, &'static str);

/// A coordinate pair in one cell, latitude first: `40.748440, -73.984559`,
/// `40.748440 -73.984559`, `40.748440;-73.984559`, `40°44'54.4"N 73°59'8.5"W`.
pub fn parse_coordinate_pair(s: &str) -> Option<(Angle, Angle)> {
    let t = s.trim();
    let halves = |at: usize, skip: usize| (&t[..at], &t[at + skip..]);
    let (a, b) = if let Some(i) = t.find([',', ';']) {
        halves(i, 1)
    } else if let Some(i) = t.find(['N', 'S', 'n', 's']) {
        halves(i + 1, 0)
    } else {
        let parts: Vec<&str> = t.split_whitespace().collect();
        match parts.as_slice() {
            [_, second] => halves(t.rfind(second)?, 0),
            _ => return None,
        }
    };
    Some((parse_angle(a, true)?, parse_angle(b, false)?))
}

/// A normalised cell value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// Empty cell.
    Missing,
    /// A number in the quantity's canonical unit.
    Num(f64),
    /// Stemmed tokens of a text cell (and the original text).
    Text(Vec<String>, String),
}

fn strip_unit<'a>(s: &'a str, units: &[&str]) -> (&'a str, Option<usize>) {
    let t = s.trim();
    for (i, u) in units.iter().enumerate() {
        let Some(cut) = t.len().checked_sub(u.len()) else {
            continue;
        };
        if t.is_char_boundary(cut) && t[cut..].to_lowercase() == *u {
            return (
                t[..cut].trim_end().trim_end_matches('°').trim_end(),
                Some(i),
            );
        }
    }
    (t.trim_end_matches('°').trim_end(), None)
}

/// Degrees from `40.748440`, `-73.98`, `40.7484 N`, `40°44'54.4"N`, `40 44 54.4 N`, `40°44.9'N`.
pub fn parse_angle(s: &str, lat: bool) -> Option<(f64, &'static str)> {
    let t = s.trim();
    let (body, hemi) = match t.chars().last() {
        Some(c @ ('N' | 'S' | 'E' | 'W' | 'n' | 's' | 'e' | 'w')) => {
            (&t[..t.len() - 1], Some(c.to_ascii_uppercase()))
        }
        _ => (t, None),
    };
    let body = body.trim();
    let neg_sign = body.starts_with('-');
    let parts: Vec<f64> = body
        .trim_start_matches(['-', '+'])
        .split(|c: char| {
            c == '°' || c == '\'' || c == '"' || c == '′' || c == '″' || c.is_whitespace()
        })
        .filter(|p| !p.is_empty())
        .map(|p| p.parse::<f64>().ok().filter(|v| v.is_finite() && *v >= 0.0))
        .collect::<Option<Vec<f64>>>()?;
    let (v, fmt) = match parts.as_slice() {
        [d] => (*d, "decimal"),
        [d, m] if *m < 60.0 && d.fract() == 0.0 => (d + m / 60.0, "dm"),
        [d, m, sec] if *m < 60.0 && *sec < 60.0 && d.fract() == 0.0 && m.fract() == 0.0 => {
            (d + m / 60.0 + sec / 3600.0, "dms")
        }
        _ => return None,
    };
    let neg = match (hemi, lat) {
        (Some('S'), true) | (Some('W'), false) => true,
        (Some('N'), true) | (Some('E'), false) | (None, _) => false,
        _ => return None,
    };
    if neg && neg_sign {
        return None;
    }
    let v = if neg || neg_sign { -v } else { v };
    let limit = if lat { 90.0 } else { 180.0 };
    (v.abs() <= limit).then_some((v, fmt))
}

/// °C from `24`, `24 °C`, `24C`, `297.15 K`, `75.2 °F` (`unit` is the header's hint for bare numbers).
fn parse_temperature(s: &str, unit: Unit) -> Option<(f64, &'static str)> {
    let (num, u) = strip_unit(
        s,
        &[
            "°c",
            "degc",
            "c",
            "°f",
            "degf",
            "f",
            "k",
            "kelvin",
            "celsius",
            "fahrenheit",
        ],
    );
    let v: f64 = num.parse().ok().filter(|v: &f64| v.is_finite())?;
    let (c, fmt) = match (u, unit) {
        (Some(0..=2 | 8), _) => (v, "celsius"),
        (Some(3..=5 | 9), _) => ((v - 32.0) * 5.0 / 9.0, "fahrenheit"),
        (Some(6 | 7), _) => (v - 273.15, "kelvin"),
        (_, Unit::Kelvin) => (v - 273.15, "kelvin"),
        (_, Unit::Fahrenheit) => ((v - 32.0) * 5.0 / 9.0, "fahrenheit"),
        _ => (v, "celsius"),
    };
    (c >= -273.15).then_some((c, fmt))
}

/// UTC seconds from RFC 3339 / ISO 8601 (any offset, `Z`, or none = UTC) or a number.
pub fn parse_timestamp(s: &str) -> Option<(f64, String)> {
    let t = s.trim();
    if let Ok(v) = t.parse::<f64>() {
        return v.is_finite().then(|| (v, "seconds".to_string()));
    }
    let secs = |dt: chrono::DateTime<chrono::FixedOffset>| {
        dt.timestamp() as f64 + f64::from(dt.timestamp_subsec_nanos()) * 1e-9
    };
    if let Ok(dt) = chrono::DateTime::parse_from_rfc3339(t) {
        return Some((secs(dt), format!("rfc3339{}", dt.offset())));
    }
    for f in [
        "%Y-%m-%d %H:%M:%S%.f%:z",
        "%Y-%m-%d %H:%M:%S%.f%z",
        "%Y-%m-%dT%H:%M:%S%.f%z",
    ] {
        if let Ok(dt) = chrono::DateTime::parse_from_str(t, f) {
            return Some((secs(dt), format!("iso8601{}", dt.offset())));
        }
    }
    for f in [
        "%Y-%m-%d %H:%M:%S%.f",
        "%Y-%m-%dT%H:%M:%S%.f",
        "%Y/%m/%d %H:%M:%S%.f",
    ] {
        if let Ok(dt) = chrono::NaiveDateTime::parse_from_str(t, f) {
            let u = dt.and_utc();
            return Some((
                u.timestamp() as f64 + f64::from(u.timestamp_subsec_nanos()) * 1e-9,
                "naive-utc".into(),
            ));
        }
    }
    None
}

fn parse_speed(s: &str, unit: Unit) -> Option<(f64, &'static str)> {
    let (num, u) = strip_unit(
        s,
        &["m/s", "mps", "km/h", "kmh", "kph", "kn", "knots", "kt"],
    );
    let v: f64 = num.parse().ok().filter(|v: &f64| v.is_finite())?;
    Some(match (u, unit) {
        (Some(0 | 1), _) => (v, "mps"),
        (Some(2..=4), _) | (None, Unit::Kmh) => (v / 3.6, "kmh"),
        (Some(_), _) | (None, Unit::Knots) => (v * 1852.0 / 3600.0, "knots"),
        _ => (v, "mps"),
    })
}

fn parse_number(s: &str) -> Option<f64> {
    let (num, _) = strip_unit(s, &["m", "%"]);
    num.parse::<f64>().ok().filter(|v| v.is_finite())
}

fn normalise(cell: &str, col: &Column) -> Option<(Value, String)> {
    if cell.trim().is_empty() {
        return Some((Value::Missing, String::new()));
    }
    let num = |o: Option<(f64, &str)>| o.map(|(v, f)| (Value::Num(v), f.to_string()));
    match col.quantity {
        Quantity::Latitude if col.pair => {
            num(parse_coordinate_pair(cell).map(|(lat, _)| lat)).map(|(v, f)| (v, f + " pair"))
        }
        Quantity::Longitude if col.pair => {
            num(parse_coordinate_pair(cell).map(|(_, lon)| lon)).map(|(v, f)| (v, f + " pair"))
        }
        Quantity::Latitude => num(parse_angle(cell, true)),
        Quantity::Longitude => num(parse_angle(cell, false)),
        Quantity::Temperature => num(parse_temperature(cell, col.unit)),
        Quantity::Time => parse_timestamp(cell).map(|(v, f)| (Value::Num(v), f)),
        Quantity::Speed => num(parse_speed(cell, col.unit)),
        Quantity::Altitude => parse_number(cell).map(|v| (Value::Num(v), "metres".into())),
        Quantity::Number => parse_number(cell).map(|v| (Value::Num(v), "number".into())),
        Quantity::Text | Quantity::Object | Quantity::Class => Some((
            Value::Text(text_tokens(cell), cell.to_string()),
            "text".into(),
        )),
    }
}

/// A table with aligned columns and normalised values.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalised {
    /// The source table's path.
    pub path: PathBuf,
    /// Aligned columns.
    pub columns: Vec<Column>,
    /// Normalised values, row-major.
    pub values: Vec<Vec<Value>>,
    /// 1-based line of each row.
    pub lines: Vec<usize>,
}

/// Aligns a table's columns and normalises its values.
///
/// A column whose header names no known quantity becomes `Number` when every non-empty
/// cell is a number, else `Text`. A location column (`Location`, `position`, `coordinates`,
/// or a header naming both `lat` and `lon`) whose every non-empty cell is a coordinate pair
/// becomes two columns, `lat` and `lon`. A cell that does not fit its column's quantity is
/// an error naming the file, line and column.
pub fn normalise_table(t: &Table) -> Result<Normalised, RecordError> {
    let mut columns = Vec::new();
    // the table column each aligned column reads
    let mut source = Vec::new();
    for (j, h) in t.header.iter().enumerate() {
        let cells = || t.rows.iter().map(|r| r[j].trim()).filter(|c| !c.is_empty());
        let words = header_words(h);
        let has = |w: &[&str]| words.iter().any(|t| w.contains(&t.as_str()));
        let pairs = (has(&LOCATION_WORDS)
            || (has(&["lat", "latitude"]) && has(&["lon", "lng", "longitude"])))
            && cells().next().is_some()
            && cells().all(|c| parse_coordinate_pair(c).is_some());
        if pairs {
            for (q, name) in [(Quantity::Latitude, "lat"), (Quantity::Longitude, "lon")] {
                columns.push(Column {
                    raw: h.clone(),
                    name: name.into(),
                    key: name.into(),
                    quantity: q,
                    format: String::new(),
                    unit: Unit::None,
                    pair: true,
                });
                source.push(j);
            }
            continue;
        }
        let (mut q, unit, name, key) = header_quantity(h);
        if q == Quantity::Text && cells().all(|c| parse_number(c).is_some()) && !t.rows.is_empty() {
            q = Quantity::Number;
        }
        columns.push(Column {
            raw: h.clone(),
            name,
            key,
            quantity: q,
            format: String::new(),
            unit,
            pair: false,
        });
        source.push(j);
    }
    let mut values = Vec::with_capacity(t.rows.len());
    let mut formats: Vec<BTreeMap<String, usize>> = vec![BTreeMap::new(); columns.len()];
    for (r, row) in t.rows.iter().enumerate() {
        let mut out = Vec::with_capacity(columns.len());
        for (j, &src) in source.iter().enumerate() {
            let cell = &row[src];
            let (v, f) = normalise(cell, &columns[j]).ok_or_else(|| RecordError::Csv {
                path: t.path.clone(),
                line: t.lines[r],
                expected: format!(
                    "a {} in column `{}`",
                    describe(columns[j].quantity),
                    columns[j].raw
                ),
                found: format!("`{cell}`"),
            })?;
            if !f.is_empty() {
                *formats[j].entry(f).or_default() += 1;
            }
            out.push(v);
        }
        values.push(out);
    }
    for (c, f) in columns.iter_mut().zip(formats) {
        c.format = f.into_keys().collect::<Vec<_>>().join("|");
    }
    Ok(Normalised {
        path: t.path.clone(),
        columns,
        values,
        lines: t.lines.clone(),
    })
}

fn describe(q: Quantity) -> &'static str {
    match q {
        Quantity::Time => "time (RFC 3339 or seconds)",
        Quantity::Latitude => "latitude (decimal or d°m's\"N)",
        Quantity::Longitude => "longitude (decimal or d°m's\"E)",
        Quantity::Temperature => "temperature (°C, K or °F)",
        Quantity::Speed => "speed (m/s, km/h or knots)",
        Quantity::Altitude => "altitude in metres",
        Quantity::Object => "object id",
        Quantity::Class => "class",
        Quantity::Number => "number",
        Quantity::Text => "text",
    }
}

// ---------------------------------------------------------------- matching and union

/// Section 2's case for one aligned column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ColumnCase {
    /// (a) same name and same value format on both sides.
    Identical,
    /// (b) only in A.
    OnlyA,
    /// (b) only in B.
    OnlyB,
    /// (c) same quantity under a different name or value format.
    Reformatted,
}

/// How one output column was aligned.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ColumnAlignment {
    /// Output name.
    pub name: String,
    /// Header in A, if any.
    pub a: Option<String>,
    /// Header in B, if any.
    pub b: Option<String>,
    /// The case.
    pub case: ColumnCase,
    /// Value formats seen in A and B (`dms`, `kelvin`, `rfc3339+02:00`, …).
    pub formats: (String, String),
}

/// One matched pair and why.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Match {
    /// Line of the A record.
    pub a_line: usize,
    /// Line of the B record.
    pub b_line: usize,
    /// Similarity in [0, 1].
    pub similarity: f64,
    /// Per shared column: name, similarity and the two normalised values.
    pub columns: Vec<(String, f64, String, String)>,
}

/// A matched pair whose shared column disagreed (A's value was kept).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Conflict {
    /// Line of the A record.
    pub a_line: usize,
    /// Line of the B record.
    pub b_line: usize,
    /// Column name.
    pub column: String,
    /// A's value (kept).
    pub a: String,
    /// B's value (dropped).
    pub b: String,
}

/// Everything the fusion decided.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FusionReport {
    /// Overall case: `a` (identical columns), `b` (different columns) or `c` (same quantities, other formats).
    pub case: char,
    /// Column alignment.
    pub columns: Vec<ColumnAlignment>,
    /// Matched pairs, in A order.
    pub matches: Vec<Match>,
    /// Conflicting values inside matched pairs.
    pub conflicts: Vec<Conflict>,
    /// Lines of A records left unmatched.
    pub unmatched_a: Vec<usize>,
    /// Lines of B records left unmatched.
    pub unmatched_b: Vec<usize>,
    /// The similarity threshold used.
    pub threshold: f64,
}

/// The fused table and its report.
#[derive(Debug, Clone, PartialEq)]
pub struct Fused {
    /// Output header (canonical names, then `source`).
    pub header: Vec<String>,
    /// Output rows: matches first in A order, then unmatched A, then unmatched B.
    pub rows: Vec<Vec<String>>,
    /// What was decided.
    pub report: FusionReport,
}

/// Options of [`fuse_records`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuseOptions {
    /// Minimum similarity for a match, in (0, 1].
    pub threshold: f64,
}

impl Default for FuseOptions {
    fn default() -> Self {
        Self { threshold: 0.75 }
    }
}

fn show(v: &Value, q: Quantity) -> String {
    match v {
        Value::Missing => String::new(),
        Value::Text(_, raw) => raw.clone(),
        Value::Num(x) if q == Quantity::Time => {
            let secs = x.floor();
            let nanos = ((x - secs) * 1e9).round().min(999_999_999.0) as u32;
            chrono::DateTime::from_timestamp(secs as i64, nanos)
                .map(|d| d.to_rfc3339_opts(chrono::SecondsFormat::AutoSi, true))
                .unwrap_or_else(|| x.to_string())
        }
        Value::Num(x) => {
            // round away binary noise from unit conversion (e.g. 297.15 − 273.15)
            let r = (x * 1e9).round() / 1e9;
            format!("{r}")
        }
    }
}

fn column_sim(a: &Value, b: &Value, q: Quantity) -> Option<f64> {
    match (a, b) {
        (Value::Missing, _) | (_, Value::Missing) => None,
        (Value::Num(x), Value::Num(y)) => Some(
            if (x - y).abs() <= q.tolerance() + 1e-12 * x.abs().max(y.abs()) {
                1.0
            } else {
                0.0
            },
        ),
        (Value::Text(x, _), Value::Text(y, _)) => {
            let xs: HashSet<&String> = x.iter().collect();
            let ys: HashSet<&String> = y.iter().collect();
            let union = xs.union(&ys).count();
            Some(if union == 0 {
                1.0
            } else {
                xs.intersection(&ys).count() as f64 / union as f64
            })
        }
        _ => Some(0.0),
    }
}

fn keys(v: &Value, j: usize, q: Quantity, spread: bool) -> Vec<(usize, String)> {
    match v {
        Value::Missing => vec![],
        Value::Text(t, _) => t.iter().map(|s| (j, s.clone())).collect(),
        Value::Num(x) => {
            let b = (x / q.tolerance()).floor();
            // beyond i64 buckets: index the exact value (equal values still meet)
            if !b.is_finite() || b.abs() >= 9.0e18 {
                return vec![(j, format!("={x}"))];
            }
            let b = b as i64;
            if spread {
                vec![
                    (j, format!("#{}", b.saturating_sub(1))),
                    (j, format!("#{b}")),
                    (j, format!("#{}", b.saturating_add(1))),
                ]
            } else {
                vec![(j, format!("#{b}"))]
            }
        }
    }
}

/// Fuses two tables (Algorithm 1): align, normalise, index, match, union.
pub fn fuse_records(a: &Table, b: &Table, opts: FuseOptions) -> Result<Fused, RecordError> {
    let na = normalise_table(a)?;
    let nb = normalise_table(b)?;
    // align: by canonical name, numbers with a Number/Number pairing
    let mut align: Vec<(String, Option<usize>, Option<usize>)> = Vec::new();
    for (i, c) in na.columns.iter().enumerate() {
        let j = nb.columns.iter().position(|d| {
            d.key == c.key
                && (d.quantity == c.quantity
                    || matches!(
                        (c.quantity, d.quantity),
                        (Quantity::Number, Quantity::Text) | (Quantity::Text, Quantity::Number)
                    ))
        });
        align.push((c.name.clone(), Some(i), j));
    }
    for (j, d) in nb.columns.iter().enumerate() {
        if !align.iter().any(|(_, _, bj)| *bj == Some(j)) {
            align.push((d.name.clone(), None, Some(j)));
        }
    }
    let mut columns = Vec::new();
    for (name, i, j) in &align {
        let ca = i.map(|i| &na.columns[i]);
        let cb = j.map(|j| &nb.columns[j]);
        let case = match (ca, cb) {
            (Some(x), Some(y)) if x.raw == y.raw && x.format == y.format => ColumnCase::Identical,
            (Some(_), Some(_)) => ColumnCase::Reformatted,
            (Some(_), None) => ColumnCase::OnlyA,
            _ => ColumnCase::OnlyB,
        };
        columns.push(ColumnAlignment {
            name: name.clone(),
            a: ca.map(|c| c.raw.clone()),
            b: cb.map(|c| c.raw.clone()),
            case,
            formats: (
                ca.map(|c| c.format.clone()).unwrap_or_default(),
                cb.map(|c| c.format.clone()).unwrap_or_default(),
            ),
        });
    }
    let overall = if columns.iter().all(|c| c.case == ColumnCase::Identical) && a.header == b.header
    {
        'a'
    } else if columns
        .iter()
        .any(|c| matches!(c.case, ColumnCase::OnlyA | ColumnCase::OnlyB))
    {
        'b'
    } else {
        'c'
    };
    let shared: Vec<(usize, usize, usize, Quantity)> = align
        .iter()
        .enumerate()
        .filter_map(|(k, (_, i, j))| Some((k, (*i)?, (*j)?, na.columns[(*i)?].quantity)))
        .collect();
    // index B
    let mut index: HashMap<(usize, String), Vec<usize>> = HashMap::new();
    for (r, row) in nb.values.iter().enumerate() {
        for &(k, _, j, q) in &shared {
            for key in keys(&row[j], k, q, false) {
                index.entry(key).or_default().push(r);
            }
        }
    }
    // score candidates
    let mut scored: Vec<(f64, usize, usize)> = Vec::new();
    for (ra, row) in na.values.iter().enumerate() {
        let mut cand: HashSet<usize> = HashSet::new();
        for &(k, i, _, q) in &shared {
            for key in keys(&row[i], k, q, true) {
                if let Some(rs) = index.get(&key) {
                    cand.extend(rs);
                }
            }
        }
        let mut cand: Vec<usize> = cand.into_iter().collect();
        cand.sort_unstable();
        for rb in cand {
            let sims: Vec<f64> = shared
                .iter()
                .filter_map(|&(_, i, j, q)| column_sim(&row[i], &nb.values[rb][j], q))
                .collect();
            if sims.is_empty() {
                continue;
            }
            let s = sims.iter().sum::<f64>() / sims.len() as f64;
            if s >= opts.threshold {
                scored.push((s, ra, rb));
            }
        }
    }
    scored.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let mut used_a = vec![false; na.values.len()];
    let mut used_b = vec![false; nb.values.len()];
    let mut pairs = Vec::new();
    for (s, ra, rb) in scored {
        if !used_a[ra] && !used_b[rb] {
            used_a[ra] = true;
            used_b[rb] = true;
            pairs.push((ra, rb, s));
        }
    }
    pairs.sort_by_key(|p| p.0);
    // union
    let mut header: Vec<String> = align.iter().map(|(n, _, _)| n.clone()).collect();
    header.push("source".into());
    let quantity = |k: usize| {
        let (_, i, j) = &align[k];
        i.map(|i| na.columns[i].quantity)
            .or(j.map(|j| nb.columns[j].quantity))
            .unwrap_or(Quantity::Text)
    };
    let mut rows = Vec::new();
    let mut matches = Vec::new();
    let mut conflicts = Vec::new();
    for &(ra, rb, s) in &pairs {
        let (va, vb) = (&na.values[ra], &nb.values[rb]);
        let mut out = Vec::with_capacity(header.len());
        let mut why = Vec::new();
        for (k, (name, i, j)) in align.iter().enumerate() {
            let q = quantity(k);
            let x = i.map(|i| &va[i]).unwrap_or(&Value::Missing);
            let y = j.map(|j| &vb[j]).unwrap_or(&Value::Missing);
            if let (Some(_), Some(_)) = (i, j) {
                if let Some(cs) = column_sim(x, y, q) {
                    why.push((name.clone(), cs, show(x, q), show(y, q)));
                    if cs < 1.0 {
                        conflicts.push(Conflict {
                            a_line: na.lines[ra],
                            b_line: nb.lines[rb],
                            column: name.clone(),
                            a: show(x, q),
                            b: show(y, q),
                        });
                    }
                }
            }
            out.push(if *x != Value::Missing {
                show(x, q)
            } else {
                show(y, q)
            });
        }
        out.push("A+B".into());
        rows.push(out);
        matches.push(Match {
            a_line: na.lines[ra],
            b_line: nb.lines[rb],
            similarity: s,
            columns: why,
        });
    }
    let lone = |vals: &[Value], side: bool, tag: &str| -> Vec<String> {
        let mut out: Vec<String> = align
            .iter()
            .enumerate()
            .map(|(k, (_, i, j))| {
                let idx = if side { *i } else { *j };
                idx.map(|c| show(&vals[c], quantity(k))).unwrap_or_default()
            })
            .collect();
        out.push(tag.into());
        out
    };
    let mut unmatched_a = Vec::new();
    for (r, vals) in na.values.iter().enumerate().filter(|(r, _)| !used_a[*r]) {
        rows.push(lone(vals, true, "A"));
        unmatched_a.push(na.lines[r]);
    }
    let mut unmatched_b = Vec::new();
    for (r, vals) in nb.values.iter().enumerate().filter(|(r, _)| !used_b[*r]) {
        rows.push(lone(vals, false, "B"));
        unmatched_b.push(nb.lines[r]);
    }
    Ok(Fused {
        header,
        rows,
        report: FusionReport {
            case: overall,
            columns,
            matches,
            conflicts,
            unmatched_a,
            unmatched_b,
            threshold: opts.threshold,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_quotes_and_errors() {
        let t = parse_csv(
            "a,b\n\"x, y\",\"say \"\"hi\"\"\"\n\n1,2\n",
            Path::new("t.csv"),
        )
        .unwrap();
        assert_eq!(t.rows[0], vec!["x, y", "say \"hi\""]);
        assert_eq!(t.lines, vec![2, 4]);
        let e = parse_csv("a,b\n1\n", Path::new("t.csv")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "csv `t.csv`:2: expected 2 cells like the header, found 1 cells"
        );
        assert!(parse_csv("a,b\n\"1,2\n", Path::new("t.csv")).is_err());
        assert!(parse_csv("a,a\n", Path::new("t.csv")).is_err());
        assert!(parse_csv("", Path::new("t.csv")).is_err());
    }

    #[test]
    fn angles_in_every_format() {
        let want = 40.0 + 44.0 / 60.0 + 54.4 / 3600.0;
        for s in [
            "40°44'54.4\"N",
            "40 44 54.4 N",
            "40°44′54.4″N",
            "40.748444444444445",
        ] {
            let (v, _) = parse_angle(s, true).unwrap();
            assert!((v - want).abs() < 1e-12, "{s}: {v}");
        }
        assert!((parse_angle("73°59'8.5\"W", false).unwrap().0 + 73.98569444444445).abs() < 1e-12);
        assert!((parse_angle("40°44.9064'N", true).unwrap().0 - 40.74844).abs() < 1e-12);
        assert!(parse_angle("91 N", true).is_none());
        assert!(parse_angle("-40 S", true).is_none());
        assert!(parse_angle("40 E", true).is_none());
        assert!(parse_angle("40°61'N", true).is_none());
    }

    #[test]
    fn temperatures_and_times() {
        assert_eq!(
            parse_temperature("24 °C", Unit::None).map(|v| v.0),
            Some(24.0)
        );
        assert!((parse_temperature("297.15 K", Unit::None).unwrap().0 - 24.0).abs() < 1e-9);
        assert!((parse_temperature("75.2 °F", Unit::None).unwrap().0 - 24.0).abs() < 1e-9);
        assert!((parse_temperature("297.15", Unit::Kelvin).unwrap().0 - 24.0).abs() < 1e-9);
        assert!(parse_temperature("-300 C", Unit::None).is_none());
        let (a, _) = parse_timestamp("2023-05-01T14:00:00+02:00").unwrap();
        let (b, _) = parse_timestamp("2023-05-01 12:00:00Z").unwrap();
        let (c, _) = parse_timestamp("2023-05-01 07:00:00-05:00").unwrap();
        assert_eq!((a, a), (b, c));
        assert!(parse_timestamp("yesterday").is_none());
    }

    #[test]
    fn coordinate_pairs_in_one_cell() {
        let pair = |s: &str| parse_coordinate_pair(s).map(|((a, _), (b, _))| (a, b));
        assert_eq!(pair("40.748440, -73.984559"), Some((40.74844, -73.984559)));
        assert_eq!(pair("40.748440 -73.984559"), Some((40.74844, -73.984559)));
        assert_eq!(pair("40.748440;-73.984559"), Some((40.74844, -73.984559)));
        let (lat, lon) = pair("40°44'54.4\"N 73°59'8.5\"W").unwrap();
        assert!((lat - 40.748444444).abs() < 1e-9 && (lon + 73.985694444).abs() < 1e-9);
        assert_eq!(
            pair("40 44 54.4 N, 73 59 8.5 W").map(|p| p.0 > 40.0),
            Some(true)
        );
        for bad in ["40.7", "Main St", "95.0, 10.0", "40.7, -190", "1, 2, 3", ""] {
            assert_eq!(pair(bad), None, "{bad}");
        }
    }

    #[test]
    fn headers_keep_readable_names_and_recognise_objects() {
        let name = |h: &str| {
            let (q, _, name, key) = header_quantity(h);
            (q, name, key)
        };
        assert_eq!(
            name("Classified Object"),
            (Quantity::Object, "object".into(), "object".into())
        );
        assert_eq!(name("vehicle id").0, Quantity::Object);
        assert_eq!(name("object class").0, Quantity::Class);
        assert_eq!(name("Category").0, Quantity::Class);
        assert_eq!(
            name("Sensor Readings"),
            (
                Quantity::Text,
                "sensor_readings".into(),
                "sensor_read".into()
            )
        );
        assert_eq!(name("Location").1, "location");
    }

    #[test]
    fn text_normalisation() {
        assert_eq!(
            tokenize("Hello, world! It's 24.5°C."),
            vec!["hello", "world", "it", "s", "24.5", "c"]
        );
        assert_eq!(stem("sensors"), "sensor");
        assert_eq!(stem("readings"), "read");
        assert_eq!(stem("reading"), "read");
        assert_eq!(stem("stopped"), "stop");
        assert_eq!(
            text_tokens("The temperatures of the sensors"),
            vec!["temperatur", "sensor"]
        );
    }
}
