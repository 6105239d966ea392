//! The history query as `roadctx query` and the daemon's `/api/v1/records` take it: its
//! parameters read from text (command-line flags or URL parameters) into a store [`Query`],
//! and the rows printed as `roadctx query` prints them (table, CSV). Both paths go through
//! here, so a query asked of a stopped store and of a running daemon gives the same bytes.

use std::io::Write;

use crate::record::{parse_time, Record, RecordError};
use crate::store::{Near, Query};

/// A query parameter that does not read: which one (its name without `--`) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{param}`: {message}")]
pub struct ParamError {
    /// The parameter's name (`from`, `near`, …).
    pub param: &'static str,
    /// What was expected.
    pub message: String,
}

/// The parameters of a history query as text, each optional.
#[derive(Debug, Clone, Copy, Default)]
pub struct QueryText<'a> {
    /// From this time (inclusive, RFC 3339).
    pub from: Option<&'a str>,
    /// To this time (exclusive, RFC 3339).
    pub to: Option<&'a str>,
    /// Only this object id.
    pub object: Option<&'a str>,
    /// Only this class.
    pub class: Option<&'a str>,
    /// Only records within RADIUS_M metres of LAT,LON: `LAT,LON,RADIUS_M`.
    pub near: Option<&'a str>,
}

impl QueryText<'_> {
    /// The store query these parameters ask for (without a limit).
    pub fn parse(&self) -> Result<Query, ParamError> {
        let time = |s: Option<&str>, param: &'static str| -> Result<Option<i64>, ParamError> {
            s.map(|s| {
                parse_time(s)
                    .map(|t| t.timestamp_micros())
                    .map_err(|e| ParamError {
                        param,
                        message: e.to_string(),
                    })
            })
            .transpose()
        };
        let from_us = time(self.from, "from")?;
        let to_us = time(self.to, "to")?;
        if let (Some(f), Some(t)) = (from_us, to_us) {
            if f > t {
                return Err(ParamError {
                    param: "from",
                    message: format!(
                        "`{}` is after `to` (`{}`)",
                        self.from.unwrap_or_default(),
                        self.to.unwrap_or_default()
                    ),
                });
            }
        }
        Ok(Query {
            from_us,
            to_us,
            object: self.object.map(str::to_string),
            class: self.class.map(str::to_string),
            near: self.near.map(parse_near).transpose()?,
            limit: None,
        })
    }
}

/// Reads `LAT,LON,RADIUS_M` (degrees, degrees, metres); the latitude must be in -90..90, the
/// longitude in -180..180 and the radius finite and at least 0.
pub fn parse_near(s: &str) -> Result<Near, ParamError> {
    let bad = || ParamError {
        param: "near",
        message: format!("`{s}`: expected LAT,LON,RADIUS_M such as `40.7484,-73.9846,50`"),
    };
    let parts: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    let [lat, lon, radius_m] = parts[..] else {
        return Err(bad());
    };
    let ok = radius_m.is_finite()
        && radius_m >= 0.0
        && (-90.0..=90.0).contains(&lat)
        && (-180.0..=180.0).contains(&lon);
    if !ok {
        return Err(ParamError {
            param: "near",
            message: format!(
                "`{s}`: needs a latitude in -90..90, a longitude in -180..180 and a radius ≥ 0 m"
            ),
        });
    }
    Ok(Near { lat, lon, radius_m })
}

/// How rows are printed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rows {
    /// Aligned columns with a header line.
    Table,
    /// The records exactly as ingested, one JSON line each.
    Json,
    /// CSV with a header line.
    Csv,
}

/// The header line of `rows` (with its newline), if it has one.
pub fn header(rows: Rows) -> Option<String> {
    match rows {
        Rows::Table => Some(format!(
            "{:<24} {:<12} {:<10} {:>12} {:>13} {:>9} {:>6}\n",
            "ts", "object", "class", "lat", "lon", "speed_mps", "lane"
        )),
        Rows::Csv => Some(
            "ts,object,class,lat,lon,frame,speed_mps,heading_deg,lane,lateral_offset_m,temp_c\n"
                .to_string(),
        ),
        Rows::Json => None,
    }
}

/// Writes one stored record line as a row of `rows` (with its newline).
pub fn write_row(out: &mut dyn Write, rows: Rows, line: &str) -> Result<(), RowError> {
    if rows == Rows::Json {
        writeln!(out, "{line}")?;
        return Ok(());
    }
    let rec = Record::from_line(line)?;
    let ts = rec
        .ts_utc()
        .to_rfc3339_opts(chrono::SecondsFormat::Millis, true);
    if rows == Rows::Table {
        writeln!(
            out,
            "{:<24} {:<12} {:<10} {:>12.7} {:>13.7} {:>9} {:>6}",
            ts,
            rec.object,
            rec.class,
            rec.lat,
            rec.lon,
            opt(rec.speed_mps),
            rec.lane.unwrap_or_default()
        )?;
    } else {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{}",
            ts,
            csv(&rec.object),
            csv(&rec.class),
            rec.lat,
            rec.lon,
            rec.frame.map(|f| f.to_string()).unwrap_or_default(),
            opt(rec.speed_mps),
            opt(rec.heading_deg),
            csv(rec.lane.as_deref().unwrap_or("")),
            opt(rec.lateral_offset_m),
            opt(rec.temp_c)
        )?;
    }
    Ok(())
}

/// Why a row could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RowError {
    /// The stored line does not read as a record.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The output refused the bytes.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

fn csv(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_name_themselves_when_bad() {
        let q = QueryText {
            from: Some("8 o'clock"),
            ..QueryText::default()
        };
        assert_eq!(q.parse().unwrap_err().param, "from");
        assert_eq!(parse_near("40,abc").unwrap_err().param, "near");
        assert_eq!(parse_near("91,0,5").unwrap_err().param, "near");
        assert_eq!(parse_near("1,2").unwrap_err().param, "near");
        let n = parse_near("40.5, -73.25, 50").unwrap();
        assert_eq!((n.lat, n.lon, n.radius_m), (40.5, -73.25, 50.0));
        let q = QueryText {
            from: Some("2026-01-15T08:01:00Z"),
            to: Some("2026-01-15T08:00:00Z"),
            ..QueryText::default()
        };
        assert_eq!(q.parse().unwrap_err().param, "from");
    }

    #[test]
    fn csv_quotes_what_needs_it() {
        let mut out = Vec::new();
        let line =
            r#"{"ts":"2026-01-15T08:00:00Z","object":"a,b","class":"car","lat":1.5,"lon":2.5}"#;
        write_row(&mut out, Rows::Csv, line).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "2026-01-15T08:00:00.000Z,\"a,b\",car,1.5,2.5,,,,,,\n"
        );
    }
}
