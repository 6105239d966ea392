//! The NMEA reader on real receiver logs from Debian's gpsd test suite, against values that
//! pynmea2 extracted independently (`fixtures/make_gpsd_expected.py` → `gpsd/expected.json`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers

use std::path::PathBuf;

use chrono::{NaiveDate, NaiveTime};
use roadctx_fusion::sensors::nmea::{read_nmea, Sentence, KNOT_MPS};
use serde_json::Value;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/gpsd")
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir().join("expected.json")).unwrap()).unwrap()
}

fn opt(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn close(a: Option<f64>, b: Option<f64>, tol: f64, what: &str) {
    match (a, b) {
        (Some(a), Some(b)) => assert!((a - b).abs() <= tol, "{what}: {a} vs {b}"),
        (None, None) => {}
        _ => panic!("{what}: {a:?} vs {b:?}"),
    }
}

fn time(v: &Value) -> NaiveTime {
    let s = v.as_str().unwrap();
    NaiveTime::parse_from_str(&s[..8], "%H:%M:%S").unwrap()
}

#[test]
fn gpsd_logs_match_pynmea2() {
    let exp = expected();
    let logs = exp.as_object().unwrap();
    assert!(logs.len() >= 4, "fixtures missing");
    for (name, e) in logs {
        let log = read_nmea(&dir().join(name)).unwrap();
        let (gga, rmc, vtg) = log.counts();
        let c = &e["counts"];
        assert_eq!(gga as u64, c["GGA"].as_u64().unwrap(), "{name} GGA");
        assert_eq!(rmc as u64, c["RMC"].as_u64().unwrap(), "{name} RMC");
        assert_eq!(vtg as u64, c["VTG"].as_u64().unwrap(), "{name} VTG");
        assert_eq!(
            log.other as u64,
            c["other"].as_u64().unwrap(),
            "{name} other"
        );
        assert_eq!(
            log.skipped.len() as u64,
            c["bad"].as_u64().unwrap(),
            "{name} bad: {:?}",
            log.skipped
        );

        let ggas: Vec<_> = log
            .sentences
            .iter()
            .filter_map(|(_, s)| match s {
                Sentence::Gga(g) => Some(g),
                _ => None,
            })
            .collect();
        let rmcs: Vec<_> = log
            .sentences
            .iter()
            .filter_map(|(_, s)| match s {
                Sentence::Rmc(r) => Some(r),
                _ => None,
            })
            .collect();
        for (g, key) in [(ggas.first(), "gga_first"), (ggas.last(), "gga_last")] {
            let (Some(g), w) = (g, &e[key]) else { continue };
            close(
                g.lat_deg,
                opt(&w["lat"]),
                1e-9,
                &format!("{name} {key} lat"),
            );
            close(
                g.lon_deg,
                opt(&w["lon"]),
                1e-9,
                &format!("{name} {key} lon"),
            );
            close(
                g.altitude_m,
                opt(&w["alt_m"]),
                1e-9,
                &format!("{name} {key} alt"),
            );
            assert_eq!(
                u64::from(g.quality),
                w["quality"].as_u64().unwrap(),
                "{name} {key} quality"
            );
            assert_eq!(
                u64::from(g.satellites),
                w["sats"].as_u64().unwrap(),
                "{name} {key} sats"
            );
            assert_eq!(
                g.time.map(|t| t.format("%H:%M:%S").to_string()),
                Some(time(&w["time"]).format("%H:%M:%S").to_string())
            );
        }
        for (r, key) in [(rmcs.first(), "rmc_first"), (rmcs.last(), "rmc_last")] {
            let (Some(r), w) = (r, &e[key]) else { continue };
            close(
                r.lat_deg,
                opt(&w["lat"]),
                1e-9,
                &format!("{name} {key} lat"),
            );
            close(
                r.lon_deg,
                opt(&w["lon"]),
                1e-9,
                &format!("{name} {key} lon"),
            );
            close(
                r.speed_mps,
                opt(&w["speed_knots"]).map(|k| k * KNOT_MPS),
                1e-9,
                &format!("{name} {key} speed"),
            );
            assert_eq!(r.valid, w["status"] == "A", "{name} {key} status");
            let d = w["date"]
                .as_str()
                .map(|s| NaiveDate::parse_from_str(s, "%Y-%m-%d").unwrap());
            assert_eq!(r.date, d, "{name} {key} date");
        }
        if let Some(w) = e["vtg_last"].as_object() {
            let v = log
                .sentences
                .iter()
                .rev()
                .find_map(|(_, s)| match s {
                    Sentence::Vtg(v) => Some(v),
                    _ => None,
                })
                .unwrap();
            close(
                v.course_true_deg,
                w["course_true"].as_f64(),
                1e-9,
                &format!("{name} vtg course"),
            );
            close(
                v.speed_mps,
                w["speed_kmh"].as_f64().map(|k| k / 3.6),
                1e-9,
                &format!("{name} vtg speed"),
            );
        }
    }
}

#[test]
fn fixes_are_dated_from_rmc() {
    let log = read_nmea(&dir().join("bu353s4.log")).unwrap();
    let fixes = log.fixes();
    assert_eq!(fixes.len(), 25); // one epoch per second, GGA + RMC each
    let first = &fixes[0];
    assert_eq!(
        first.datetime,
        Some(
            NaiveDate::from_ymd_opt(2014, 12, 31)
                .unwrap()
                .and_hms_opt(3, 7, 19)
                .unwrap()
        )
    );
    assert_eq!(first.quality, Some(1));
    assert_eq!(first.rmc_valid, Some(true));
    assert!((first.altitude_m.unwrap() - 59.9).abs() < 1e-12);
    assert!(fixes.iter().all(|f| f.datetime.is_some()));
    // times strictly increase
    assert!(fixes.windows(2).all(|w| w[0].datetime < w[1].datetime));
}

#[test]
fn junk_lines_are_reported_with_line_numbers() {
    let log = read_nmea(&dir().join("et-332.log")).unwrap();
    let text = std::fs::read_to_string(dir().join("et-332.log")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for s in &log.skipped {
        let l = lines[s.line - 1];
        assert!(!l.starts_with('#'), "comment counted as bad at {}", s.line);
        assert!(!l.is_empty());
    }
    // the ET-332 sample carries dates (ZDA and RMC) from 2010-04-23
    let fixes = log.fixes();
    assert!(fixes
        .iter()
        .any(|f| f.datetime.map(|d| d.date()) == NaiveDate::from_ymd_opt(2010, 4, 23)));
}
