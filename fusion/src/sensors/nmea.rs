//! NMEA 0183 reader for GGA, RMC and VTG sentences (any talker: GP, GN, GL, BD…).
//!
//! Every `$` sentence has its checksum verified. Lines starting with `#` are comments (the
//! gpsd test-log convention) and blank lines are ignored. Any other line that is not a valid
//! sentence (bad or missing checksum, wrong field count, unparsable number, junk) is counted
//! and skipped with its line number and reason: a bad sentence is never fatal. Valid
//! sentences of other types (GSA, GSV, …) are counted as `other`.
//!
//! [`NmeaLog::fixes`] merges the sentences of one epoch (same time of day) into a
//! [`GpsFix`]; the calendar date comes from RMC (the only one of the three that carries it).

use std::path::Path;

use chrono::{NaiveDate, NaiveDateTime, NaiveTime};

use super::{read_bytes, shorten, Place, SensorError};

/// Most fields accepted in one GGA/RMC/VTG sentence (the standard has at most 15).
const MAX_FIELDS: usize = 24;

/// Knots to metres per second.
pub const KNOT_MPS: f64 = 1852.0 / 3600.0;

/// A GGA sentence: fix data.
#[derive(Debug, Clone, PartialEq)]
pub struct Gga {
    /// UTC time of day, if given.
    pub time: Option<NaiveTime>,
    /// Latitude in degrees (north positive), if given.
    pub lat_deg: Option<f64>,
    /// Longitude in degrees (east positive), if given.
    pub lon_deg: Option<f64>,
    /// Fix quality (0 invalid, 1 GPS, 2 DGPS, 4 RTK, 8 simulated, …).
    pub quality: u8,
    /// Satellites in use.
    pub satellites: u8,
    /// Horizontal dilution of precision.
    pub hdop: Option<f64>,
    /// Altitude above mean sea level in metres.
    pub altitude_m: Option<f64>,
    /// Geoid separation in metres.
    pub geoid_sep_m: Option<f64>,
}

/// An RMC sentence: recommended minimum data, the one with the date.
#[derive(Debug, Clone, PartialEq)]
pub struct Rmc {
    /// UTC time of day, if given.
    pub time: Option<NaiveTime>,
    /// `true` for status `A` (valid), `false` for `V`.
    pub valid: bool,
    /// Latitude in degrees, if given.
    pub lat_deg: Option<f64>,
    /// Longitude in degrees, if given.
    pub lon_deg: Option<f64>,
    /// Speed over ground in m/s, if given.
    pub speed_mps: Option<f64>,
    /// Course over ground, degrees true, if given.
    pub course_deg: Option<f64>,
    /// UTC date, if given.
    pub date: Option<NaiveDate>,
}

/// A VTG sentence: course and speed over ground.
#[derive(Debug, Clone, PartialEq)]
pub struct Vtg {
    /// Course over ground, degrees true, if given.
    pub course_true_deg: Option<f64>,
    /// Speed over ground in m/s (from the km/h field, else knots), if given.
    pub speed_mps: Option<f64>,
}

/// A parsed sentence of one of the supported types.
#[derive(Debug, Clone, PartialEq)]
pub enum Sentence {
    /// GGA.
    Gga(Gga),
    /// RMC.
    Rmc(Rmc),
    /// VTG.
    Vtg(Vtg),
}

/// A line that was skipped, with why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// 1-based line number.
    pub line: usize,
    /// What was expected there.
    pub reason: String,
}

/// Everything read from one NMEA log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NmeaLog {
    /// Supported sentences in file order, with their 1-based line numbers.
    pub sentences: Vec<(usize, Sentence)>,
    /// Valid sentences of other types (GSA, GSV, …), counted only.
    pub other: usize,
    /// Lines that were not valid sentences.
    pub skipped: Vec<Skipped>,
}

/// One epoch's merged fix.
#[derive(Debug, Clone, PartialEq)]
pub struct GpsFix {
    /// Line of the first sentence of the epoch.
    pub line: usize,
    /// UTC date and time, when a date is known (from an RMC).
    pub datetime: Option<NaiveDateTime>,
    /// UTC time of day.
    pub time: Option<NaiveTime>,
    /// Latitude in degrees.
    pub lat_deg: Option<f64>,
    /// Longitude in degrees.
    pub lon_deg: Option<f64>,
    /// Altitude above mean sea level in metres (GGA).
    pub altitude_m: Option<f64>,
    /// Speed over ground in m/s (RMC or VTG).
    pub speed_mps: Option<f64>,
    /// Course over ground in degrees (RMC or VTG).
    pub course_deg: Option<f64>,
    /// GGA fix quality, if a GGA was seen.
    pub quality: Option<u8>,
    /// RMC status, if an RMC was seen.
    pub rmc_valid: Option<bool>,
}

impl NmeaLog {
    /// Number of sentences of each supported type: (GGA, RMC, VTG).
    pub fn counts(&self) -> (usize, usize, usize) {
        let mut c = (0, 0, 0);
        for (_, s) in &self.sentences {
            match s {
                Sentence::Gga(_) => c.0 += 1,
                Sentence::Rmc(_) => c.1 += 1,
                Sentence::Vtg(_) => c.2 += 1,
            }
        }
        c
    }

    /// Merges sentences into one fix per epoch and dates them from RMC.
    ///
    /// A new epoch starts when a sentence carries a time different from the current one
    /// (VTG carries no time and joins the current epoch). Dates: an epoch takes the date of
    /// its own RMC, else of the last RMC before it; epochs before the first RMC take that
    /// RMC's date when their time of day is not later than its time (same day).
    pub fn fixes(&self) -> Vec<GpsFix> {
        let mut out: Vec<GpsFix> = Vec::new();
        let mut dates: Vec<Option<NaiveDate>> = Vec::new();
        for (line, s) in &self.sentences {
            let t = match s {
                Sentence::Gga(g) => g.time,
                Sentence::Rmc(r) => r.time,
                Sentence::Vtg(_) => None,
            };
            let new_epoch = match out.last() {
                None => true,
                Some(last) => t.is_some() && last.time.is_some() && t != last.time,
            };
            if new_epoch {
                out.push(GpsFix {
                    line: *line,
                    datetime: None,
                    time: t,
                    lat_deg: None,
                    lon_deg: None,
                    altitude_m: None,
                    speed_mps: None,
                    course_deg: None,
                    quality: None,
                    rmc_valid: None,
                });
                dates.push(None);
            }
            let (Some(f), Some(d)) = (out.last_mut(), dates.last_mut()) else {
                continue;
            };
            if f.time.is_none() {
                f.time = t;
            }
            match s {
                Sentence::Gga(g) => {
                    f.lat_deg = g.lat_deg.or(f.lat_deg);
                    f.lon_deg = g.lon_deg.or(f.lon_deg);
                    f.altitude_m = g.altitude_m;
                    f.quality = Some(g.quality);
                }
                Sentence::Rmc(r) => {
                    f.lat_deg = f.lat_deg.or(r.lat_deg);
                    f.lon_deg = f.lon_deg.or(r.lon_deg);
                    f.speed_mps = r.speed_mps.or(f.speed_mps);
                    f.course_deg = r.course_deg.or(f.course_deg);
                    f.rmc_valid = Some(r.valid);
                    *d = r.date;
                }
                Sentence::Vtg(v) => {
                    f.speed_mps = f.speed_mps.or(v.speed_mps);
                    f.course_deg = f.course_deg.or(v.course_true_deg);
                }
            }
        }
        // forward fill dates, then back fill the epochs before the first RMC
        let mut last: Option<(NaiveDate, Option<NaiveTime>)> = None;
        let mut first: Option<(NaiveDate, Option<NaiveTime>)> = None;
        for (f, d) in out.iter_mut().zip(&dates) {
            if let Some(day) = d {
                last = Some((*day, f.time));
                first = first.or(last);
            }
            if let (Some((day, _)), Some(t)) = (last, f.time) {
                f.datetime = Some(day.and_time(t));
            }
        }
        if let Some((day, Some(t0))) = first {
            for f in out.iter_mut().take_while(|f| f.datetime.is_none()) {
                if let Some(t) = f.time.filter(|t| *t <= t0) {
                    f.datetime = Some(day.and_time(t));
                }
            }
        }
        out
    }
}

/// Reads an NMEA log from a file.
pub fn read_nmea(path: &Path) -> Result<NmeaLog, SensorError> {
    Ok(parse_nmea(&read_bytes(path)?))
}

/// Parses NMEA text (any bytes; invalid lines are counted in [`NmeaLog::skipped`]).
pub fn parse_nmea(bytes: &[u8]) -> NmeaLog {
    let mut log = NmeaLog::default();
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let line = trim(raw);
        if line.is_empty() || line[0] == b'#' {
            continue;
        }
        match parse_sentence(line) {
            Ok(Some(s)) => log.sentences.push((i + 1, s)),
            Ok(None) => log.other += 1,
            Err(reason) => log.skipped.push(Skipped {
                line: i + 1,
                reason,
            }),
        }
    }
    log
}

/// Checks one line as an NMEA sentence and reports a skipped line as an error.
pub fn parse_line(
    path: &Path,
    line_no: usize,
    line: &str,
) -> Result<Option<Sentence>, SensorError> {
    parse_sentence(trim(line.as_bytes()))
        .map_err(|reason| SensorError::malformed("nmea", path, Place::Line(line_no), reason, line))
}

fn trim(mut s: &[u8]) -> &[u8] {
    while let [rest @ .., b'\r' | b' ' | b'\t'] = s {
        s = rest;
    }
    while let [b' ' | b'\t', rest @ ..] = s {
        s = rest;
    }
    s
}

fn hex(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        b'a'..=b'f' => Some(b - b'a' + 10),
        _ => None,
    }
}

/// Ok(None): a valid sentence of a type we do not read.
fn parse_sentence(line: &[u8]) -> Result<Option<Sentence>, String> {
    let Some((&lead, rest)) = line.split_first() else {
        return Err("a sentence starting with `$`".into());
    };
    if lead != b'$' && lead != b'!' {
        return Err(format!(
            "a sentence starting with `$`, found {}",
            shorten(&String::from_utf8_lossy(line))
        ));
    }
    let Some(star) = rest.iter().rposition(|&b| b == b'*') else {
        return Err("a checksum `*hh` at the end of the sentence".into());
    };
    let body = &rest[..star];
    let ck = &rest[star + 1..];
    let want = match ck {
        [a, b] => match (hex(*a), hex(*b)) {
            (Some(a), Some(b)) => (a << 4) | b,
            _ => return Err(format!("two hex digits after `*`, found `{}`", lossy(ck))),
        },
        _ => return Err(format!("two hex digits after `*`, found `{}`", lossy(ck))),
    };
    let got = body.iter().fold(0u8, |acc, &b| acc ^ b);
    if got != want {
        return Err(format!("checksum {want:02X}, computed {got:02X}"));
    }
    let text = std::str::from_utf8(body).map_err(|_| "ASCII sentence text".to_string())?;
    let mut fields = text.split(',');
    let head = fields.next().unwrap_or("");
    if head.len() < 3 || !head.is_ascii() {
        return Err(format!("a sentence address like `GPGGA`, found `{head}`"));
    }
    let kind = &head[head.len() - 3..];
    if !matches!(kind, "GGA" | "RMC" | "VTG") {
        return Ok(None);
    }
    // fields on the stack: no allocation per sentence
    let mut buf = [""; MAX_FIELDS];
    let mut n = 0;
    for x in fields {
        if n == MAX_FIELDS {
            return Err(format!("at most {MAX_FIELDS} fields in {kind}"));
        }
        buf[n] = x;
        n += 1;
    }
    let f = &buf[..n];
    let s = match kind {
        "GGA" => Sentence::Gga(gga(f)?),
        "RMC" => Sentence::Rmc(rmc(f)?),
        "VTG" => Sentence::Vtg(vtg(f)?),
        _ => return Ok(None),
    };
    Ok(Some(s))
}

fn lossy(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn need(f: &[&str], n: usize, kind: &str) -> Result<(), String> {
    if f.len() < n {
        Err(format!("at least {n} fields in {kind}, found {}", f.len()))
    } else {
        Ok(())
    }
}

fn num(s: &str, what: &str) -> Result<Option<f64>, String> {
    if s.is_empty() {
        return Ok(None);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(Some(v)),
        _ => Err(format!("a number for {what}, found `{s}`")),
    }
}

fn time(s: &str) -> Result<Option<NaiveTime>, String> {
    if s.is_empty() {
        return Ok(None);
    }
    let bad = || format!("a time `hhmmss[.sss]`, found `{s}`");
    let b = s.as_bytes();
    if b.len() < 6 || !b[..6].iter().all(u8::is_ascii_digit) {
        return Err(bad());
    }
    let d = |i: usize| u32::from(b[i] - b'0');
    let (h, m, sec) = (d(0) * 10 + d(1), d(2) * 10 + d(3), d(4) * 10 + d(5));
    let mut nano = 0u32;
    if b.len() > 6 {
        if b[6] != b'.' || b.len() == 7 || !b[7..].iter().all(u8::is_ascii_digit) {
            return Err(bad());
        }
        let mut scale = 100_000_000u32;
        for &c in b[7..].iter().take(9) {
            nano += u32::from(c - b'0') * scale;
            scale /= 10;
        }
    }
    // leap second 60 is folded into the last representable instant
    let (sec, nano) = if sec == 60 {
        (59, 999_999_999)
    } else {
        (sec, nano)
    };
    NaiveTime::from_hms_nano_opt(h, m, sec, nano)
        .map(Some)
        .ok_or_else(bad)
}

fn date(s: &str) -> Result<Option<NaiveDate>, String> {
    if s.is_empty() {
        return Ok(None);
    }
    let bad = || format!("a date `ddmmyy`, found `{s}`");
    let b = s.as_bytes();
    if b.len() != 6 || !b.iter().all(u8::is_ascii_digit) {
        return Err(bad());
    }
    let d = |i: usize| u32::from(b[i] - b'0');
    let (day, month, yy) = (d(0) * 10 + d(1), d(2) * 10 + d(3), d(4) * 10 + d(5));
    // NMEA two-digit years: 80..99 → 1980s/90s, 00..79 → 2000..2079 (GPS began in 1980)
    let year = if yy >= 80 { 1900 + yy } else { 2000 + yy } as i32;
    NaiveDate::from_ymd_opt(year, month, day)
        .map(Some)
        .ok_or_else(bad)
}

/// `ddmm.mmmm` (lat) or `dddmm.mmmm` (lon) with its hemisphere letter.
fn coord(v: &str, hemi: &str, lat: bool) -> Result<Option<f64>, String> {
    if v.is_empty() && hemi.is_empty() {
        return Ok(None);
    }
    let what = if lat { "latitude" } else { "longitude" };
    let bad = || format!("a {what} `dddmm.mmmm`, found `{v}`");
    if v.is_empty() {
        return Err(format!("a {what} value before `{hemi}`"));
    }
    // split the text (not the float) so that minutes keep their exact decimal value
    let int_len = v.find('.').unwrap_or(v.len());
    if int_len < 2 || !v.is_ascii() {
        return Err(bad());
    }
    let (d, m) = v.split_at(int_len - 2);
    let deg = if d.is_empty() {
        0.0
    } else {
        d.parse::<u16>().map_err(|_| bad())? as f64
    };
    let min = m.parse::<f64>().map_err(|_| bad())?;
    if !(0.0..60.0).contains(&min) || m.starts_with(['+', '-']) {
        return Err(bad());
    }
    let mut out = deg + min / 60.0;
    let (pos, neg) = if lat { ("N", "S") } else { ("E", "W") };
    if hemi == neg {
        out = -out;
    } else if hemi != pos {
        return Err(format!(
            "`{pos}` or `{neg}` after the {what}, found `{hemi}`"
        ));
    }
    let limit = if lat { 90.0 } else { 180.0 };
    if out.abs() > limit {
        return Err(format!("a {what} within ±{limit}°, found `{v}`"));
    }
    Ok(Some(out))
}

fn small_int(s: &str, what: &str) -> Result<u8, String> {
    if s.is_empty() {
        return Ok(0);
    }
    s.parse::<u8>()
        .map_err(|_| format!("an integer for {what}, found `{s}`"))
}

fn gga(f: &[&str]) -> Result<Gga, String> {
    need(f, 9, "GGA")?;
    Ok(Gga {
        time: time(f[0])?,
        lat_deg: coord(f[1], f[2], true)?,
        lon_deg: coord(f[3], f[4], false)?,
        quality: small_int(f[5], "fix quality")?,
        satellites: small_int(f[6], "satellites")?,
        hdop: num(f[7], "HDOP")?,
        altitude_m: num(f[8], "altitude")?,
        geoid_sep_m: match f.get(10) {
            Some(s) => num(s, "geoid separation")?,
            None => None,
        },
    })
}

fn rmc(f: &[&str]) -> Result<Rmc, String> {
    need(f, 9, "RMC")?;
    let valid = match f[1] {
        "A" => true,
        "V" | "" => false,
        other => return Err(format!("status `A` or `V`, found `{other}`")),
    };
    Ok(Rmc {
        time: time(f[0])?,
        valid,
        lat_deg: coord(f[2], f[3], true)?,
        lon_deg: coord(f[4], f[5], false)?,
        speed_mps: num(f[6], "speed")?.map(|k| k * KNOT_MPS),
        course_deg: num(f[7], "course")?,
        date: date(f[8])?,
    })
}

fn vtg(f: &[&str]) -> Result<Vtg, String> {
    // NMEA ≥ 2.3: course,T,course,M,knots,N,kmh,K[,mode]; older: course,course,knots,kmh
    if f.get(1) == Some(&"T") || f.get(1) == Some(&"") && f.len() >= 8 {
        need(f, 8, "VTG")?;
        let kmh = num(f[6], "speed km/h")?;
        let kn = num(f[4], "speed knots")?;
        Ok(Vtg {
            course_true_deg: num(f[0], "course")?,
            speed_mps: kmh.map(|v| v / 3.6).or(kn.map(|v| v * KNOT_MPS)),
        })
    } else {
        need(f, 4, "VTG")?;
        let kmh = num(f[3], "speed km/h")?;
        let kn = num(f[2], "speed knots")?;
        Ok(Vtg {
            course_true_deg: num(f[0], "course")?,
            speed_mps: kmh.map(|v| v / 3.6).or(kn.map(|v| v * KNOT_MPS)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksum_is_verified() {
        let good = b"$GPGGA,030719.000,3747.0873,S,17518.8938,E,1,08,1.1,59.9,M,23.7,M,,0000*7D";
        let log = parse_nmea(good);
        assert_eq!(log.counts(), (1, 0, 0));
        let mut bad = good.to_vec();
        bad[20] = b'9';
        let log = parse_nmea(&bad);
        assert_eq!(log.counts(), (0, 0, 0));
        assert!(
            log.skipped[0].reason.contains("checksum"),
            "{:?}",
            log.skipped
        );
    }

    #[test]
    fn truncated_and_junk_lines_are_counted_not_fatal() {
        let text = b"$GPRMC,030719.000,A,3747.0873\n\xff\xfe junk\n$GPBOD,,T,,M,,*\n$GP*00\n$\n*\n";
        let log = parse_nmea(text);
        assert_eq!(log.sentences.len(), 0);
        assert_eq!(log.skipped.len(), 6);
        assert_eq!(log.skipped[1].line, 2);
    }

    #[test]
    fn coordinates_and_hemispheres() {
        assert_eq!(
            coord("4807.038", "N", true).unwrap(),
            Some(48.0 + 7.038 / 60.0)
        );
        assert_eq!(
            coord("01131.000", "W", false).unwrap(),
            Some(-(11.0 + 31.0 / 60.0))
        );
        assert!(coord("4860.000", "N", true).is_err());
        assert!(coord("9100.000", "N", true).is_err());
        assert!(coord("4807.038", "X", true).is_err());
        assert_eq!(coord("", "", true).unwrap(), None);
    }

    #[test]
    fn times_and_dates() {
        assert_eq!(
            time("123519.25").unwrap(),
            NaiveTime::from_hms_milli_opt(12, 35, 19, 250)
        );
        assert!(time("256000").is_err());
        assert!(time("12ab19").is_err());
        assert_eq!(
            date("230394").unwrap(),
            NaiveDate::from_ymd_opt(1994, 3, 23)
        );
        assert_eq!(
            date("311214").unwrap(),
            NaiveDate::from_ymd_opt(2014, 12, 31)
        );
        assert!(date("320194").is_err());
    }

    #[test]
    fn old_style_vtg() {
        let f = ["054.7", "034.4", "005.5", "010.2"];
        let v = vtg(&f).unwrap();
        assert_eq!(v.course_true_deg, Some(54.7));
        assert!((v.speed_mps.unwrap() - 10.2 / 3.6).abs() < 1e-12);
    }

    #[test]
    fn parse_line_reports_place() {
        let e = parse_line(Path::new("a.nmea"), 7, "$GPGGA,1*00").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("nmea `a.nmea`:7: expected checksum"),
            "{msg}"
        );
    }
}
