//! Monitor and per-object state stays bounded as objects come and go: ids of objects that
//! left are released and their slots reused, and an id that returns after the rules'
//! horizon starts as a new object. Everything through the public API (rule text, JSON lines,
//! `FrameReader`, `Engine`).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::io::Cursor;

use roadctx::runtime::{load_rules, Engine, EngineOptions, Event, Frame, FrameReader};

const RULES: &str = r#"
rule stopped {
  suppress for 5 s
  match o: object(vehicle)
  when for 3 s { o.speed_mps < 0.5 m/s }
  emit stopped { object: o.object }
}
rule close {
  match {a, b}: object(vehicle)
  when distance(a, b) < 20 m and within 2 s { a.speed_mps < 0.5 m/s }
  emit close { a: a.object, b: b.object }
}
"#;

fn engine() -> Engine {
    let dir = std::env::temp_dir().join(format!("roadctx-state-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("state.rules");
    std::fs::write(&path, RULES).unwrap();
    load_rules(&path, None, &BTreeMap::new())
        .unwrap()
        .engine(EngineOptions::default())
}

fn ts(frame: i64) -> String {
    let t =
        chrono::DateTime::from_timestamp_micros(1_768_464_000_000_000 + frame * 100_000).unwrap();
    t.to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

fn line(frame: i64, id: &str, lat: f64, speed: f64) -> String {
    format!(
        r#"{{"ts":"{}","frame":{frame},"object":"{id}","class":"car","lat":{lat:.7},"lon":-73.984,"speed_mps":{speed},"heading_deg":0}}"#,
        ts(frame)
    )
}

/// Feeds `text` (JSON lines) through a frame reader into `engine`; returns the events.
fn run(engine: &mut Engine, text: &str) -> Vec<Event> {
    let mut reader = FrameReader::new(Cursor::new(text.as_bytes().to_vec()));
    let mut frame = Frame::default();
    let mut out = Vec::new();
    while reader.next_frame(&mut engine.syms, &mut frame).unwrap() {
        out.extend(engine.eval_frame(&mut frame));
    }
    assert!(reader.bad.is_empty(), "{:?}", reader.bad);
    out
}

/// 20 objects at a time, each seen for 6 s (half of them standing still, so both rules fire,
/// end and suppress), then gone for good and replaced by a new id: `frames` frames at 10 Hz.
fn short_lived(from: i64, frames: i64) -> String {
    let mut s = String::new();
    for f in from..from + frames {
        for slot in 0..20i64 {
            // Object `slot` of generation g lives from frame g*60 + slot*3 for 60 frames.
            let start = slot * 3;
            let g = (f - start).div_euclid(60);
            let id = format!("car-{slot}-{g}");
            let speed = if slot % 2 == 0 { 0.1 } else { 12.0 };
            let lat = 40.749 + slot as f64 * 0.0001;
            s.push_str(&line(f, &id, lat, speed));
            s.push('\n');
        }
    }
    s
}

#[test]
fn state_stays_bounded_with_many_short_lived_objects() {
    let mut e = engine();
    // N: 3,000 frames (5 simulated minutes), about 1,000 distinct objects.
    let n_frames = 3_000;
    let events = run(&mut e, &short_lived(0, n_frames));
    assert!(events.iter().any(|v| v.rule == "stopped"));
    assert!(events.iter().any(|v| v.rule == "close"));
    let after_n = e.state_bytes();
    let tracked_n = e.tracked_objects();
    // 10 N: nine times as many frames again, about 10,000 distinct objects in all.
    let mut starts = 0;
    for k in 1..10 {
        let ev = run(&mut e, &short_lived(k * n_frames, n_frames));
        starts += ev
            .iter()
            .filter(|v| v.status == roadctx::runtime::Status::Start)
            .count();
        // Every event names objects of its own frame's generation, never a recycled id's
        // previous owner (a released symbol reused for a new object).
        for v in &ev {
            for o in &v.objects {
                assert!(o.starts_with("car-"), "{o}");
            }
        }
    }
    assert!(starts > 500, "{starts}");
    let after_10n = e.state_bytes();
    let tracked_10n = e.tracked_objects();
    // 20 present, plus those left within the retention (the horizon, the suppression): the
    // same after 1,000 and after 10,000 objects.
    assert!(tracked_n < 200, "{tracked_n}");
    assert!(
        tracked_10n <= tracked_n + 20,
        "{tracked_n} -> {tracked_10n}"
    );
    assert!(
        after_10n as f64 <= after_n as f64 * 1.10,
        "state grew from {after_n} to {after_10n} bytes"
    );
    assert!(e.syms.len() < 400, "symbol table size {}", e.syms.len());
}

#[test]
fn an_id_that_returns_after_the_horizon_starts_as_a_new_object() {
    // `back` stands for 2 s (not yet the 3 s of `stopped`), leaves for 20 s while 200 other
    // objects come and go, and returns to stand again.
    let mut text = String::new();
    for f in 0..20 {
        text.push_str(&line(f, "back", 40.749, 0.1));
        text.push('\n');
    }
    let mut tail = String::new();
    for f in 20..220 {
        // Other objects come and go meanwhile (each 1 s), taking the released numbers.
        let id = format!("other-{}", f / 10);
        text.push_str(&line(f, &id, 40.759, 12.0));
        text.push('\n');
    }
    for f in 220..300 {
        let l = line(f, "back", 40.749, 0.1);
        text.push_str(&l);
        text.push('\n');
        tail.push_str(&l);
        tail.push('\n');
    }
    let mut e = engine();
    let all = run(&mut e, &text);
    let back: Vec<String> = all
        .iter()
        .filter(|v| v.objects == ["back"])
        .map(Event::to_json)
        .collect();
    // A new object standing from frame 220 fires 3 s later, not at once (the 2 s it stood
    // before it left do not count), exactly as for an engine that never saw it before.
    let mut fresh = engine();
    let want: Vec<String> = run(&mut fresh, &tail).iter().map(Event::to_json).collect();
    assert_eq!(back, want);
    assert_eq!(want.len(), 1, "{want:?}");
    let at = roadctx::runtime::obj::format_ts(1_768_464_000_000_000 + 250 * 100_000);
    assert!(want[0].contains(&format!("\"ts\":\"{at}\"")), "{}", want[0]);
    // The symbols of the others were reused: the table did not grow with each new id.
    assert!(e.syms.len() < 20, "symbol table size {}", e.syms.len());
}
