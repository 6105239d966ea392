//! The fuzz targets' bodies, one function per parser of outside input, shared by the libFuzzer
//! binaries in `fuzz/fuzz_targets/` and by `tests/fuzz_regressions.rs`, which replays the kept
//! corpora (`tests/fixtures/fuzz/<target>/`) through the very same functions on stable Rust.
//!
//! Each function takes any bytes; it panics only when an invariant breaks (a parser panicking,
//! two readers of one format disagreeing, an error without a message). Nothing here needs
//! libFuzzer.
#![allow(dead_code, clippy::panic)]

use std::io::Cursor;
use std::path::Path;

/// A target's body.
pub type Body = fn(&[u8]);

/// Every target: its name (the folder of its corpus) and its body.
pub const TARGETS: &[(&str, Body)] = &[
    ("record_line", record_line),
    ("model_config", model_config),
    ("site_geojson", site_geojson),
    ("rule_parser", rule_parser),
    ("nmea", nmea),
    ("kitti_calib", kitti_calib),
    ("kitti_label", kitti_label),
    ("pcd", pcd),
    ("sealed_index", sealed_index),
    ("http_api", http_api),
    ("sumo_xml", sumo_xml),
];

fn no_empty_message(what: &str, e: &dyn std::fmt::Display) {
    let m = e.to_string();
    if m.trim().is_empty() {
        panic!("{what}: an error with an empty message");
    }
}

/// The record JSONL path as `roadctx ingest` and `roadctx serve` read it: the bounded line
/// reader over the bytes, then per line the store's key-field check, the full record parse and
/// the rule runtime's projected parse. They must agree: a full record implies valid key fields
/// with the same time, and the runtime reads the same time and position from any line the
/// store accepts.
pub fn record_line(data: &[u8]) {
    use roadctx::record::{KeyFields, Record, MAX_RECORD_BYTES};
    use roadctx::runtime::{FrameContext, Interner};
    let mut lines = roadctx::ingest::Lines::new(Cursor::new(data));
    let mut seen = 0u64;
    loop {
        let line = match lines.next_line() {
            Ok(Some(l)) => l,
            Ok(None) => break,
            Err(e) => panic!("an in-memory reader failed: {e}"),
        };
        seen += 1;
        let text = match line {
            Ok(t) => t,
            Err(e) => {
                no_empty_message("line reader", &e);
                continue;
            }
        };
        if text.len() > MAX_RECORD_BYTES + 2 {
            panic!("a line of {} bytes passed the size limit", text.len());
        }
        let key = KeyFields::parse(text);
        let full = Record::from_line(text);
        let mut syms = Interner::default();
        let mut ctx = FrameContext::default();
        let obj = roadctx::runtime::obj::parse_obj(text, &mut syms, &mut ctx);
        if let Err(e) = &key {
            no_empty_message("key fields", e);
        }
        if let Err(e) = &full {
            no_empty_message("record", e);
        }
        if let Err(e) = &obj {
            no_empty_message("runtime parse", e);
        }
        if let Ok(r) = &full {
            let Ok(k) = &key else {
                panic!("a full record without valid key fields: {text}");
            };
            if k.ts != r.ts || k.object != r.object || k.class != r.class {
                panic!("key fields and record differ: {text}");
            }
            // A record that the store accepts serialises and parses back to itself.
            let back = match serde_json::to_string(r) {
                Ok(s) => s,
                Err(e) => panic!("an accepted record does not serialise: {e}: {text}"),
            };
            if let Err(e) = Record::from_line(&back) {
                panic!("an accepted record, written out, is refused: {e}: {back}");
            }
        }
        if let (Ok(k), Ok(o)) = (&key, &obj) {
            if k.ts_us != o.ts_us {
                panic!(
                    "store and runtime read different times ({} vs {} µs): {text}",
                    k.ts_us, o.ts_us
                );
            }
            if k.lat.to_bits() != o.lat.to_bits() || k.lon.to_bits() != o.lon.to_bits() {
                panic!("store and runtime read different positions: {text}");
            }
        }
    }
    if seen != lines.line_no {
        panic!("line count {} but {seen} lines returned", lines.line_no);
    }
    if lines.bytes_read != data.len() as u64 {
        panic!(
            "read {} bytes of {} (a line was lost)",
            lines.bytes_read,
            data.len()
        );
    }
}

/// A detector's model configuration (the JSON beside an `.onnx` file): an error naming the
/// file, or a config whose checked invariants hold.
pub fn model_config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match roadctx_fusion::detect::onnx::ModelConfig::parse(text, Path::new("fuzz.json")) {
        Ok(c) => {
            if c.classes.is_empty() {
                panic!("a config with no classes was accepted: {text}");
            }
        }
        Err(e) => {
            let m = e.to_string();
            if !m.contains("fuzz.json") {
                panic!("a config error does not name the file: {m}");
            }
        }
    }
}

/// The site file (GeoJSON lanes and zones); every query on a parsed site stays finite-safe.
pub fn site_geojson(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match roadctx::runtime::Site::parse("fuzz.geojson", text) {
        Ok(site) => {
            for (lat, lon) in [
                (48.1375, 11.5755),
                (0.0, 0.0),
                (-89.9, 179.9),
                (90.0, -180.0),
            ] {
                let _ = site.project(lat, lon);
                if let Some((lane, _)) = site.nearest_lane(lat, lon) {
                    let _ = site.offset_from(lane, lat, lon);
                }
                for z in 0..4 {
                    if site.zone_index(&format!("z{z}")).is_some() {
                        let _ = site.inside(z, lat, lon);
                    }
                }
            }
        }
        Err(e) => {
            let m = e.to_string();
            if !m.contains("fuzz.geojson") {
                panic!("a site error does not name the file: {m}");
            }
        }
    }
}

/// Rule-file text: parse never panics; when it parses, `fmt` output parses to the same tree,
/// and the checker does not panic.
pub fn rule_parser(data: &[u8]) {
    let Ok(src) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(file) = roadctx_grammar::parse_str("fuzz.rules", src) else {
        return;
    };
    let text = roadctx_grammar::format_file(&file);
    match roadctx_grammar::parse_str("fuzz.rules", &text) {
        Ok(again) => {
            if again.items != file.items {
                panic!("fmt changed the tree:\n{text}");
            }
        }
        Err(d) => panic!("fmt output does not parse:\n{d}\n{text}"),
    }
    let _ = roadctx_grammar::check_str("fuzz.rules", src);
}

/// NMEA: any bytes parse to a log (bad lines counted), never a panic.
pub fn nmea(data: &[u8]) {
    let log = roadctx_fusion::sensors::nmea::parse_nmea(data);
    let (g, r, v) = log.counts();
    if g + r + v != log.sentences.len() {
        panic!("sentence counts do not add up");
    }
    let _ = log.fixes();
}

/// KITTI calibration text.
pub fn kitti_calib(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = roadctx_fusion::sensors::kitti::parse_calib(text, Path::new("fuzz"));
    }
}

/// KITTI label text.
pub fn kitti_label(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = roadctx_fusion::sensors::kitti::parse_labels(text, Path::new("fuzz"));
    }
}

/// PCD point clouds (ascii and binary).
pub fn pcd(data: &[u8]) {
    let _ = roadctx_fusion::sensors::lidar::parse_pcd(data, Path::new("fuzz"));
}

/// This process's scratch folder `TMP/PREFIX-PID`. A check's store lives as long as the
/// process (a fuzz run, the regression test), so nothing removes its folder at the end;
/// instead the folders of earlier processes of the same prefix that are gone (no
/// `/proc/PID`) are removed here, and the scratch space stays one folder per live run.
fn scratch_dir(prefix: &str) -> std::path::PathBuf {
    let tmp = std::env::temp_dir();
    if let Ok(entries) = std::fs::read_dir(&tmp) {
        for e in entries.flatten() {
            let name = e.file_name();
            let pid = name.to_str().and_then(|n| {
                n.strip_prefix(prefix)?
                    .strip_prefix('-')?
                    .parse::<u32>()
                    .ok()
            });
            if let Some(pid) = pid {
                if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
    }
    tmp.join(format!("{prefix}-{}", std::process::id()))
}

/// A store's sealed index file (`DIR/sealed/*.idx`) as queries read it: the footer, every
/// page, a range and a point lookup. Damage must be an error naming the file, never a panic
/// or an allocation the file's size does not bound. Seeds: `write_sealed_fuzz_seeds` in
/// `tests/store_sealed.rs`; `crafted-*`: a seed cut, flipped or pointing outside itself.
pub fn sealed_index(data: &[u8]) {
    use roadctx::store::sealed::SealedFile;
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = scratch_dir("roadctx-fuzz-sealed");
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!(
        "{:08}-00000000.idx",
        N.fetch_add(1, Ordering::Relaxed)
    ));
    if std::fs::write(&path, data).is_err() {
        return;
    }
    match SealedFile::open(&path) {
        Ok(f) => {
            let f = std::sync::Arc::new(f);
            match f.all() {
                Ok(all) => {
                    if let Some((k, _)) = all.first() {
                        let _ = f.get(k);
                    }
                }
                Err(e) => no_empty_message("sealed index pages", &e),
            }
            for item in f.range(b"o".to_vec(), b"p".to_vec()) {
                if let Err(e) = item {
                    no_empty_message("sealed index range", &e);
                }
            }
            let _ = f.get(b"r");
        }
        Err(e) => no_empty_message("sealed index footer", &e),
    }
    let _ = std::fs::remove_file(&path);
}

/// A hostile client's request target (`GET TARGET`) against the daemon's HTTP API over a real
/// store (records of two objects and their events, a rule file the events name): whatever
/// the path, the parameters and their escapes, the answer comes back (no panic), is never a
/// 5xx (the store is healthy and the rules load), and an error is JSON with a code and a
/// message.
pub fn http_api(data: &[u8]) {
    let _ = http_api_status(data);
}

/// [`http_api`]'s check; the status answered (`None`: not an API target).
pub fn http_api_status(data: &[u8]) -> Option<u16> {
    use roadctx::serve::api::Api;
    use std::sync::OnceLock;
    static API: OnceLock<Api> = OnceLock::new();
    let api = API.get_or_init(|| {
        let dir = scratch_dir("roadctx-fuzz-http");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::create_dir_all(&dir);
        let rules = dir.join("fast.rules");
        let text = "rule fast {\n  match o: object\n  when o.speed_mps > 20 m/s\n  emit fast { object: o.object }\n}\n";
        std::fs::write(&rules, text).unwrap_or_else(|e| panic!("{e}"));
        let store = roadctx::store::Store::open(dir.join("db"), &Default::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let mut records = Vec::new();
        for k in 0..50u32 {
            for (obj, speed) in [("car-1", 25.0), ("bus-2", 8.0)] {
                let line = format!(
                    r#"{{"ts":"2026-01-15T08:00:{:02}.{}00Z","object":"{obj}","class":"car","lat":{},"lon":11.5,"speed_mps":{speed},"lane":"l1","frame":{k}}}"#,
                    k / 10,
                    k % 10,
                    48.1 + f64::from(k) * 1e-5,
                );
                records.push(roadctx::store::NewRecord::from_line(&line).unwrap_or_else(|e| panic!("{e}")));
            }
        }
        store.write_batch(&records).unwrap_or_else(|e| panic!("{e}"));
        let start = 1_768_464_000_000_000i64;
        let event = |status: &str, ts: i64| {
            format!(
                r#"{{"id":"fast-00000000000000aa","rule":"fast","event":"fast","status":"{status}","ts_us":{ts},"start_us":{start},"objects":["car-1"],"fields":{{"object":"car-1"}},"lat":48.1,"lon":11.5,"records":[{{"ts":"2026-01-15T08:00:00Z","ts_us":{start},"object":"car-1"}}],"rules_file":{},"horizon_s":0.0}}"#,
                serde_json::to_string(&rules.display().to_string()).unwrap_or_default()
            )
        };
        store
            .put_events(&[
                ("fast-00000000000000aa".into(), start + 4_900_000, event("end", start + 4_900_000).into_bytes()),
            ])
            .unwrap_or_else(|e| panic!("{e}"));
        Api::new(store, 16, None, &dir.join("db"))
    });
    let target = String::from_utf8_lossy(data);
    // as the HTTP loop hands it over: the request line's second word
    let target = target.split_whitespace().next()?;
    let resp = api.get(target)?;
    assert!(
        (200..500).contains(&resp.status),
        "`{target}` answered {}: {}",
        resp.status,
        resp.body
    );
    if resp.status >= 400 {
        let v: serde_json::Value = serde_json::from_str(&resp.body)
            .unwrap_or_else(|e| panic!("`{target}`: error body is not JSON ({e}): {}", resp.body));
        let (code, msg) = (&v["error"]["code"], &v["error"]["message"]);
        assert!(
            code.as_str().is_some_and(|c| !c.is_empty())
                && msg.as_str().is_some_and(|m| !m.trim().is_empty()),
            "`{target}`: error without a code and a message: {}",
            resp.body
        );
    }
    Some(resp.status)
}

/// A SUMO network or floating-car data file as `roadctx sumo site` and `sumo fcd` read it:
/// no panic, an error always says what is wrong, and every record written reads as a record.
pub fn sumo_xml(data: &[u8]) {
    use roadctx::sumo::{fcd_records, net_location, net_site, FcdOptions, Location, Utm};
    if let Err(e) = net_site(data) {
        no_empty_message("sumo site", &e);
    }
    if let Err(e) = net_location(data) {
        no_empty_message("sumo location", &e);
    }
    let zone32 = Location {
        offset: (-690_000.0, -5_334_000.0),
        utm: Utm::from_proj("+proj=utm +zone=32"),
    };
    for (geo, location, lanes) in [
        (Some(true), None, false),
        (None, Some(zone32), true),
        (Some(false), Some(zone32), false),
    ] {
        let mut out = Vec::new();
        let opts = FcdOptions {
            start_us: 1_768_464_000_000_000,
            lanes,
            location,
            geo,
        };
        match fcd_records(data, &mut out, &opts) {
            Ok(_) => {
                for line in String::from_utf8_lossy(&out).lines() {
                    if let Err(e) = roadctx::record::Record::from_line(line) {
                        panic!("sumo fcd wrote a line that is no record ({e}): {line}");
                    }
                }
            }
            Err(e) => no_empty_message("sumo fcd", &e),
        }
    }
}
