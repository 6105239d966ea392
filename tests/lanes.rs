//! Lane changes against site files from the outside (`roadctx replay --site`): a road drawn
//! in segments end to end finds the one lane change and nothing at the segment joints, a lane
//! that ends hands its objects on to the lane that continues it, and site files with a broken
//! topology are refused naming the feature and the lane.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn tmp(tag: &str) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("lanes-{tag}"));
    d
}

/// `roadctx replay` of the standard lane-crossing rule; events in `dir/events.jsonl`.
fn replay(dir: &Path, site: &Path, records: &Path) -> Output {
    replay_rules(
        dir,
        Path::new(&format!("{ROOT}/rules/lane_crossing.rules")),
        site,
        records,
    )
}

/// `roadctx replay` of `rules` against `site`; events in `dir/events.jsonl`.
fn replay_rules(dir: &Path, rules: &Path, site: &Path, records: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["replay", "--rules"])
        .arg(rules)
        .arg("--site")
        .arg(site)
        .arg("--db")
        .arg(dir.join("db"))
        .arg("--events")
        .arg(dir.join("events.jsonl"))
        .arg(records)
        .output()
        .unwrap()
}

/// `roadctx replay --no-store` of the standard rule file `rules` over `records` (written to
/// `dir/records.jsonl`); events in `dir/events.jsonl`.
fn replay_no_store(dir: &Path, rules: &str, records: &str) {
    let path = dir.join("records.jsonl");
    std::fs::write(&path, records).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["replay", "--no-store", "--rules"])
        .arg(format!("{ROOT}/rules/{rules}"))
        .arg("--events")
        .arg(dir.join("events.jsonl"))
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The starts of `lane_crossing` events.
fn starts(dir: &Path) -> Vec<Value> {
    all_starts(dir)
        .into_iter()
        .filter(|e| e["rule"] == "lane_crossing")
        .collect()
}

/// The starts of every rule's events, in order.
fn all_starts(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|e| e["status"] == "start")
        .collect()
}

#[test]
fn a_segmented_road_gives_the_one_lane_change_and_none_at_the_joints() {
    let site = PathBuf::from(format!("{ROOT}/rules/sites/segmented_road.geojson"));
    let dir = tmp("segments");
    let out = replay(
        &dir,
        &site,
        Path::new(&format!("{ROOT}/rules/fixtures/lane_change.jsonl")),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = starts(&dir);
    assert_eq!(s.len(), 1, "{s:?}");
    let f = &s[0]["fields"];
    assert_eq!(s[0]["objects"][0], "lc-1");
    assert_eq!(
        (&f["from_lane"], &f["to_lane"], &f["direction"]),
        (
            &Value::from("up_1"),
            &Value::from("up_0"),
            &Value::from("right")
        ),
        "{f}"
    );
    // The change confirmed 0.4 s after the crossing (about 22.0 s into the fixture).
    let t = s[0]["ts_us"].as_i64().unwrap();
    let t0 = 1_768_464_000_000_000i64; // 2026-01-15T08:00:00Z
    assert!((22_000_000..23_000_000).contains(&(t - t0)), "{t}");

    let dir = tmp("segments-free");
    let out = replay(
        &dir,
        &site,
        Path::new(&format!("{ROOT}/rules/fixtures/free_flow.jsonl")),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(starts(&dir), Vec::<Value>::new());
}

const M_PER_DEG: f64 = 6_371_000.0 * std::f64::consts::PI / 180.0;
const LAT0: f64 = 48.1;
const LON0: f64 = 11.5;

/// WGS84 of a point `x` m east, `y` m north of the origin.
fn wgs(x: f64, y: f64) -> (f64, f64) {
    (
        LAT0 + y / M_PER_DEG,
        LON0 + x / (M_PER_DEG * LAT0.to_radians().cos()),
    )
}

fn lane(id: &str, y: f64, x0: f64, x1: f64, next: Option<&str>) -> Value {
    let (a, b) = (wgs(x0, y), wgs(x1, y));
    let mut props = serde_json::json!({ "id": id, "width_m": 3.5 });
    if let Some(n) = next {
        props["next"] = Value::from(n);
    }
    serde_json::json!({
        "type": "Feature",
        "properties": props,
        "geometry": { "type": "LineString", "coordinates": [[a.1, a.0], [b.1, b.0]] }
    })
}

#[test]
fn a_lane_that_ends_hands_its_objects_on_and_a_merge_is_one_change() {
    // Eastbound: three lanes `up_0..2` for 200 m (up_0 rightmost, y = -3.5), two lanes
    // `neck_0..1` for 200 m (the leftmost lane drops), three again after. The ends of the
    // lanes that go on touch; `up_2` ends.
    let feats = vec![
        lane("up_0", -3.5, 0.0, 200.0, None),
        lane("up_1", 0.0, 0.0, 200.0, None),
        lane("up_2", 3.5, 0.0, 200.0, None),
        lane("neck_0", -3.5, 200.0, 400.0, None),
        lane("neck_1", 0.0, 200.0, 400.0, Some("down_1")),
        lane("down_0", -3.5, 400.0, 600.0, None),
        lane("down_1", 0.0, 400.0, 600.0, None),
        lane("down_2", 3.5, 400.0, 600.0, None),
    ];
    let dir = tmp("drop");
    let site = dir.join("site.geojson");
    std::fs::write(
        &site,
        serde_json::json!({ "type": "FeatureCollection", "features": feats }).to_string(),
    )
    .unwrap();
    // Three cars at 15 m/s, 10 Hz, 40 s: `a` in lane 0 all along, `b` in lane 1 all along,
    // `c` in lane 2 merging into lane 1 between 150 m and 180 m (before its lane ends).
    let mut text = String::new();
    for k in 0..400 {
        let t = k as f64 / 10.0;
        for (name, y0, start) in [("a", -3.5, 0.0), ("b", 0.0, 40.0), ("c", 3.5, 0.0)] {
            let x = start + 15.0 * t;
            if x > 590.0 {
                continue;
            }
            let y = if name == "c" {
                let u = ((x - 150.0) / 30.0).clamp(0.0, 1.0);
                y0 - 3.5 * (1.0 - (std::f64::consts::PI * u).cos()) / 2.0
            } else {
                y0
            };
            let (lat, lon) = wgs(x, y);
            let (s, ms) = (k / 10, (k % 10) * 100);
            text.push_str(&format!(
                "{{\"ts\":\"2026-01-15T08:00:{:02}.{:03}Z\",\"object\":\"{name}\",\"class\":\"car\",\"lat\":{lat:.8},\"lon\":{lon:.8},\"speed_mps\":15.0,\"heading_deg\":90.0}}\n",
                s, ms
            ));
        }
    }
    let records = dir.join("records.jsonl");
    std::fs::write(&records, text).unwrap();
    let out = replay(&dir, &site, &records);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = starts(&dir);
    assert_eq!(s.len(), 1, "only `c` changes lanes: {s:?}");
    assert_eq!(s[0]["objects"][0], "c");
    let f = &s[0]["fields"];
    assert_eq!(f["from_lane"], "up_2", "{f}");
    assert_eq!(f["to_lane"], "up_1", "{f}");
    assert_eq!(f["direction"], "right", "{f}");
    // The offset stays that of a lane the object is on, never of a lane that has ended.
    let off = f["offset"].as_f64().unwrap();
    assert!(off.abs() < 2.0, "{f}");
}

#[test]
fn a_site_with_a_broken_topology_is_refused_naming_feature_and_lane() {
    let dir = tmp("bad");
    let records = dir.join("r.jsonl");
    std::fs::write(
        &records,
        "{\"ts\":\"2026-01-15T08:00:00Z\",\"object\":\"a\",\"class\":\"car\",\"lat\":48.1,\"lon\":11.5}\n",
    )
    .unwrap();
    let cases: Vec<(&str, Vec<Value>, &str)> = vec![
        (
            "unknown-next",
            vec![
                lane("up_0", 0.0, 0.0, 100.0, None),
                lane("up_1", 3.5, 0.0, 100.0, Some("nowhere")),
            ],
            "feature 1: lane `up_1`: `next` names `nowhere`, which is no lane of the site",
        ),
        (
            "self-loop",
            vec![lane("up_0", 0.0, 0.0, 100.0, Some("up_0"))],
            "feature 0: lane `up_0`: `next` names the lane itself",
        ),
        (
            "one-point",
            vec![serde_json::json!({
                "type": "Feature", "properties": { "id": "p" },
                "geometry": { "type": "LineString", "coordinates": [[11.5, 48.1]] }
            })],
            "feature 0: a lane needs at least two points",
        ),
        (
            "no-length",
            vec![serde_json::json!({
                "type": "Feature", "properties": { "id": "z" },
                "geometry": { "type": "LineString", "coordinates": [[11.5, 48.1], [11.5, 48.1]] }
            })],
            "feature 0: lane `z` has no length",
        ),
        (
            "duplicate",
            vec![
                lane("up_0", 0.0, 0.0, 100.0, None),
                lane("up_0", 3.5, 0.0, 100.0, None),
            ],
            "feature 1: lane id `up_0` is used by two lanes",
        ),
    ];
    for (tag, feats, want) in cases {
        let site = dir.join(format!("{tag}.geojson"));
        std::fs::write(
            &site,
            serde_json::json!({ "type": "FeatureCollection", "features": feats }).to_string(),
        )
        .unwrap();
        let out = replay(&dir.join(tag), &site, &records);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{tag}: accepted");
        assert!(err.contains(want), "{tag}: {err}");
        assert!(!err.contains("panicked"), "{tag}: {err}");
    }
}

#[test]
fn zones_with_holes_and_multipolygons_contain_what_they_should() {
    // A square zone 0..100 m with a hole 40..60 m, and a two-square MultiPolygon; a rule
    // fires for objects inside each.
    let sq = |x0: f64, y0: f64, x1: f64, y1: f64| -> Value {
        let pts = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)];
        Value::from(
            pts.iter()
                .map(|&(x, y)| {
                    let (lat, lon) = wgs(x, y);
                    serde_json::json!([lon, lat])
                })
                .collect::<Vec<_>>(),
        )
    };
    let feats = vec![
        serde_json::json!({ "type": "Feature", "properties": { "name": "ring" },
            "geometry": { "type": "Polygon",
                "coordinates": [sq(0.0, 0.0, 100.0, 100.0), sq(40.0, 40.0, 60.0, 60.0)] } }),
        serde_json::json!({ "type": "Feature", "properties": { "name": "pair" },
            "geometry": { "type": "MultiPolygon",
                "coordinates": [[sq(200.0, 0.0, 210.0, 10.0)], [sq(300.0, 0.0, 310.0, 10.0)]] } }),
    ];
    let dir = tmp("zones");
    let site = dir.join("site.geojson");
    std::fs::write(
        &site,
        serde_json::json!({ "type": "FeatureCollection", "features": feats }).to_string(),
    )
    .unwrap();
    let rules = dir.join("zones.rules");
    std::fs::write(
        &rules,
        "rule in_ring {\n  match o: object(vehicle)\n  when inside(o, \"ring\")\n  emit in_ring { object: o.object }\n}\n\
         rule in_pair {\n  match o: object(vehicle)\n  when inside(o, \"pair\")\n  emit in_pair { object: o.object }\n}\n",
    )
    .unwrap();
    let mut text = String::new();
    for (name, x, y) in [
        ("in-ring", 20.0, 20.0),
        ("in-hole", 50.0, 50.0),
        ("in-first", 205.0, 5.0),
        ("in-second", 305.0, 5.0),
        ("between", 250.0, 5.0),
    ] {
        let (lat, lon) = wgs(x, y);
        text.push_str(&format!(
            "{{\"ts\":\"2026-01-15T08:00:00Z\",\"object\":\"{name}\",\"class\":\"car\",\"lat\":{lat:.9},\"lon\":{lon:.9}}}\n"
        ));
    }
    let records = dir.join("r.jsonl");
    std::fs::write(&records, text).unwrap();
    let out = replay_rules(&dir, &rules, &site, &records);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut got: Vec<(String, String)> = all_starts(&dir)
        .into_iter()
        .map(|e| {
            (
                e["rule"].as_str().unwrap().to_string(),
                e["objects"][0].as_str().unwrap().to_string(),
            )
        })
        .collect();
    got.sort();
    assert_eq!(
        got,
        vec![
            ("in_pair".to_string(), "in-first".to_string()),
            ("in_pair".to_string(), "in-second".to_string()),
            ("in_ring".to_string(), "in-ring".to_string()),
        ]
    );
}

#[test]
fn site_learn_writes_the_lane_map_of_a_curve_and_replay_takes_it_back() {
    // Three lanes 3.5 m apart on an arc of radius 400 m (centre 400 m north of the origin),
    // eastbound turning left over 60 degrees; ten cars per lane at 15 m/s, 10 Hz. Car `x`
    // moves from the middle lane to the inner (left) one halfway.
    let r0 = 400.0;
    let mut text = String::new();
    for k in 0..600 {
        let t = k as f64 / 10.0;
        for lane in 0..3 {
            for c in 0..10 {
                let name = if lane == 1 && c == 0 {
                    "x".to_string()
                } else {
                    format!("c{lane}{c}")
                };
                let s = 15.0 * t - 40.0 * c as f64;
                if !(0.0..=400.0).contains(&s) {
                    continue;
                }
                let mut rad = r0 - 3.5 * lane as f64;
                if name == "x" && s > 200.0 {
                    rad -= 3.5 * ((s - 200.0) / 40.0).clamp(0.0, 1.0);
                }
                let th = s / r0;
                let (x, y) = (rad * th.sin(), r0 - rad * th.cos());
                let (lat, lon) = wgs(x, y);
                let heading = 90.0 - th.to_degrees();
                text.push_str(&format!(
                    "{{\"ts\":\"2026-01-15T08:{:02}:{:02}.{:03}Z\",\"object\":\"{name}\",\"class\":\"car\",\"lat\":{lat:.9},\"lon\":{lon:.9},\"speed_mps\":15.0,\"heading_deg\":{heading:.3}}}\n",
                    k / 600,
                    (k / 10) % 60,
                    (k % 10) * 100
                ));
            }
        }
    }
    let dir = tmp("learn");
    let records = dir.join("records.jsonl");
    std::fs::write(&records, &text).unwrap();
    let learned = dir.join("learned.geojson");
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["site", "learn", "-o"])
        .arg(&learned)
        .arg(&records)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("learned "), "{err}");
    let map: Value = serde_json::from_str(&std::fs::read_to_string(&learned).unwrap()).unwrap();
    let feats = map["features"].as_array().unwrap();
    assert!(feats.len() >= 3, "{feats:?}");
    // The inner vertices lie on the three true centre lines: median error under 0.2 m, none
    // a quarter of a lane off (the lane-changing car pulls a tile's centre a little).
    let mut errs = Vec::new();
    for f in feats {
        let pts = f["geometry"]["coordinates"].as_array().unwrap();
        assert!(
            (f["properties"]["width_m"].as_f64().unwrap() - 3.5).abs() < 0.3,
            "{f}"
        );
        for p in &pts[1..pts.len() - 1] {
            let (lon, lat) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
            let x = (lon - LON0) * M_PER_DEG * LAT0.to_radians().cos();
            let y = (lat - LAT0) * M_PER_DEG;
            let rr = (x * x + (y - r0).powi(2)).sqrt();
            let err = (0..3)
                .map(|k| (rr - (r0 - 3.5 * k as f64)).abs())
                .fold(f64::INFINITY, f64::min);
            assert!(
                err < 0.9,
                "vertex ({x:.1}, {y:.1}) is {err:.2} m off a lane"
            );
            errs.push(err);
        }
    }
    assert!(errs.len() > 20, "{errs:?}");
    // records that name their lanes (a tracker's) are positions too: the same map
    let named = dir.join("named.jsonl");
    let with_lanes: String = text
        .lines()
        .map(|l| format!("{},\"lane\":\"L\"}}\n", l.trim_end_matches('}')))
        .collect();
    std::fs::write(&named, with_lanes).unwrap();
    let again = dir.join("again.geojson");
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["site", "learn", "-o"])
        .arg(&again)
        .arg(&named)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(&again).unwrap(),
        std::fs::read_to_string(&learned).unwrap()
    );
    errs.sort_by(f64::total_cmp);
    assert!(
        errs[errs.len() / 2] < 0.2,
        "median error {:.2} m",
        errs[errs.len() / 2]
    );
    // The learned file is a site file: passed back, it finds the one lane change.
    let ev_dir = tmp("learn-replay");
    let out = replay(&ev_dir, &learned, &records);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = starts(&ev_dir);
    assert_eq!(s.len(), 1, "{s:?}");
    assert!(
        !String::from_utf8_lossy(&out.stderr).contains("warning"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // the same site written [lat, lon] lies far from every record: replay says so
    let mut swapped = map.clone();
    for f in swapped["features"].as_array_mut().unwrap() {
        for p in f["geometry"]["coordinates"].as_array_mut().unwrap() {
            let p = p.as_array_mut().unwrap();
            p.swap(0, 1);
        }
    }
    let swapped_path = dir.join("swapped.geojson");
    std::fs::write(&swapped_path, swapped.to_string()).unwrap();
    let out = replay(&tmp("learn-swapped"), &swapped_path, &records);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning: no record of the first 1000 lies within 1000 m"),
        "{err}"
    );
    assert_eq!(s[0]["objects"][0], "x");
    assert_eq!(s[0]["fields"]["direction"], "left");
    // Without a site, replay learns the same map from the files before it evaluates them:
    // the same one lane change.
    let no_site = |dir: &Path, extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(["replay", "--no-store", "--rules"])
            .arg(format!("{ROOT}/rules/lane_crossing.rules"))
            .args(extra)
            .arg("--events")
            .arg(dir.join("events.jsonl"))
            .arg(&records)
            .output()
            .unwrap()
    };
    let ev_dir = tmp("learn-replay-no-site");
    let out = no_site(&ev_dir, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("lanes learned from the input"), "{err}");
    let s = starts(&ev_dir);
    assert_eq!(s.len(), 1, "{s:?}");
    assert_eq!(s[0]["objects"][0], "x");
    assert_eq!(s[0]["fields"]["direction"], "left");
    // `--online-lanes` learns while it evaluates, as the daemon does: no map announced
    let ev_dir = tmp("learn-replay-online");
    let out = no_site(&ev_dir, &["--online-lanes"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("lanes learned from the input"), "{err}");
}

#[test]
fn gaps_along_the_lane_and_lane_headings_drive_rules() {
    // One eastbound lane (and a westbound one 3.5 m north): `lead` and `tail` 12 m apart at
    // 15 m/s (0.8 s), `far` 60 m behind `tail`; `ww` drives west in the eastbound lane.
    let feats = vec![lane("east", 0.0, 0.0, 1000.0, None), {
        let (a, b) = (wgs(1000.0, 3.5), wgs(0.0, 3.5));
        serde_json::json!({ "type": "Feature", "properties": { "id": "west" },
                "geometry": { "type": "LineString", "coordinates": [[a.1, a.0], [b.1, b.0]] } })
    }];
    let dir = tmp("gaps");
    let site = dir.join("site.geojson");
    std::fs::write(
        &site,
        serde_json::json!({ "type": "FeatureCollection", "features": feats }).to_string(),
    )
    .unwrap();
    let rules = dir.join("gaps.rules");
    std::fs::write(
        &rules,
        "rule tailgating {\n  match o: object(vehicle)\n  when for 1 s { time_gap_ahead(o) < 1 s }\n  emit tailgating { object: o.object, gap: gap_ahead(o), time_gap: time_gap_ahead(o) }\n}\n\
         rule wrong_way_driver {\n  match o: object(vehicle)\n  when for 1 s { wrong_way(o) }\n  emit wrong_way_driver { object: o.object, lane_heading: lane_heading(o) }\n}\n",
    )
    .unwrap();
    let mut text = String::new();
    for k in 0..50 {
        let t = k as f64 / 10.0;
        for (name, x, heading) in [
            ("lead", 112.0 + 15.0 * t, 90.0),
            ("tail", 100.0 + 15.0 * t, 90.0),
            ("far", 40.0 + 15.0 * t, 90.0),
            ("ww", 800.0 - 15.0 * t, 270.0),
        ] {
            let (lat, lon) = wgs(x, 0.0);
            text.push_str(&format!(
                "{{\"ts\":\"2026-01-15T08:00:{:02}.{:03}Z\",\"object\":\"{name}\",\"class\":\"car\",\"lat\":{lat:.9},\"lon\":{lon:.9},\"speed_mps\":15.0,\"heading_deg\":{heading}}}\n",
                k / 10,
                (k % 10) * 100
            ));
        }
    }
    let records = dir.join("r.jsonl");
    std::fs::write(&records, text).unwrap();
    let out = replay_rules(&dir, &rules, &site, &records);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let starts = all_starts(&dir);
    let fired: Vec<(String, String)> = starts
        .iter()
        .map(|e| {
            (
                e["rule"].as_str().unwrap().to_string(),
                e["objects"][0].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(
        fired,
        vec![
            ("tailgating".to_string(), "tail".to_string()),
            ("wrong_way_driver".to_string(), "ww".to_string()),
        ],
        "{starts:?}"
    );
    let f = &starts[0]["fields"];
    assert!((f["gap"].as_f64().unwrap() - 12.0).abs() < 0.05, "{f}");
    assert!((f["time_gap"].as_f64().unwrap() - 0.8).abs() < 0.01, "{f}");
    assert!((starts[1]["fields"]["lane_heading"].as_f64().unwrap() - 90.0).abs() < 0.5);
}

#[test]
fn check_reads_the_site_file_and_the_zones_rules_name() {
    let dir = tmp("check-site");
    let good = "{\"type\":\"FeatureCollection\",\"features\":[{\"type\":\"Feature\",\"properties\":{\"name\":\"approach\"},\"geometry\":{\"type\":\"Polygon\",\"coordinates\":[[[11.5,48.1],[11.501,48.1],[11.501,48.101],[11.5,48.1]]]}}]}";
    std::fs::write(dir.join("good.geojson"), good).unwrap();
    std::fs::write(dir.join("bad.geojson"), "{\"type\":\"FeatureCollection\",\"features\":[{\"type\":\"Feature\",\"properties\":{\"id\":\"a\",\"next\":\"b\"},\"geometry\":{\"type\":\"LineString\",\"coordinates\":[[11.5,48.1],[11.501,48.1]]}}]}").unwrap();
    let rule = |site: &str, zone: &str| {
        format!("site \"{site}\"\n\nrule in_zone {{\n  match o: object(vehicle)\n  when inside(o, \"{zone}\")\n  emit in_zone {{ object: o.object }}\n}}\n")
    };
    let run = |name: &str, text: String| {
        let f = dir.join(name);
        std::fs::write(&f, text).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .arg("check")
            .arg(&f)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, err) = run("ok.rules", rule("good.geojson", "approach"));
    assert_eq!(code, Some(0), "{err}");
    let (code, err) = run("typo.rules", rule("good.geojson", "aproach"));
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains(
            "the site has no zone `aproach` (its zones: approach); did you mean `approach`?"
        ),
        "{err}"
    );
    let (code, err) = run("bad.rules", rule("bad.geojson", "approach"));
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("its site file is bad"), "{err}");
    assert!(
        err.contains("feature 0: lane `a`: `next` names `b`, which is no lane of the site"),
        "{err}"
    );
}

#[test]
fn a_lane_that_allows_buses_only_names_the_car_in_it() {
    let mut bus = lane("bus", -3.5, 0.0, 1000.0, None);
    bus["properties"]["allows"] = serde_json::json!(["bus"]);
    let feats = vec![lane("main", 0.0, 0.0, 1000.0, None), bus];
    let dir = tmp("allows");
    let site = dir.join("site.geojson");
    std::fs::write(
        &site,
        serde_json::json!({ "type": "FeatureCollection", "features": feats }).to_string(),
    )
    .unwrap();
    let rules = dir.join("bus.rules");
    std::fs::write(
        &rules,
        "rule not_for_its_class {\n  match o: object(vehicle)\n  when for 1 s { not lane_allows(o) }\n  emit not_for_its_class { object: o.object, lane: lane_of(o) }\n}\n",
    )
    .unwrap();
    let mut text = String::new();
    for k in 0..30 {
        for (name, class, y) in [("b", "bus", -3.5), ("c", "car", -3.5), ("d", "car", 0.0)] {
            let (lat, lon) = wgs(100.0 + 10.0 * k as f64 / 10.0, y);
            text.push_str(&format!(
                "{{\"ts\":\"2026-01-15T08:00:{:02}.{:03}Z\",\"object\":\"{name}\",\"class\":\"{class}\",\"lat\":{lat:.9},\"lon\":{lon:.9},\"speed_mps\":10.0,\"heading_deg\":90.0}}\n",
                k / 10,
                (k % 10) * 100
            ));
        }
    }
    let records = dir.join("r.jsonl");
    std::fs::write(&records, text).unwrap();
    let out = replay_rules(&dir, &rules, &site, &records);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let starts = all_starts(&dir);
    assert_eq!(starts.len(), 1, "{starts:?}");
    assert_eq!(starts[0]["objects"][0], "c");
    assert_eq!(starts[0]["fields"]["lane"], "bus");
}

#[test]
fn a_wrong_way_driver_is_found_in_lanes_only_the_records_name() {
    // No site: every record names its lane (`L1`, eastbound traffic, 6 cars 30 m apart at
    // 15 m/s); from 10 s `ww` drives west in `L1`. The lane's direction is its traffic's.
    let mut text = String::new();
    for k in 0..300 {
        let t = k as f64 / 10.0;
        let ts = format!("2026-01-15T08:00:{:02}.{}Z", k / 10, k % 10);
        for c in 0..6 {
            let x = 15.0 * t - 30.0 * c as f64;
            let (lat, lon) = wgs(x, 0.0);
            text.push_str(&format!(
                "{{\"ts\":\"{ts}\",\"object\":\"c{c}\",\"class\":\"car\",\"lat\":{lat:.9},\"lon\":{lon:.9},\"speed_mps\":15.0,\"heading_deg\":90.0,\"lane\":\"L1\",\"lane_index\":0,\"lateral_offset_m\":0.0}}\n"
            ));
        }
        if t >= 10.0 {
            let (lat, lon) = wgs(600.0 - 15.0 * (t - 10.0), 0.3);
            text.push_str(&format!(
                "{{\"ts\":\"{ts}\",\"object\":\"ww\",\"class\":\"car\",\"lat\":{lat:.9},\"lon\":{lon:.9},\"speed_mps\":15.0,\"heading_deg\":270.0,\"lane\":\"L1\",\"lane_index\":0,\"lateral_offset_m\":0.3}}\n"
            ));
        }
    }
    let dir = tmp("ww-record-lanes");
    replay_no_store(&dir, "wrong_way.rules", &text);
    let s = all_starts(&dir);
    assert_eq!(s.len(), 1, "{s:?}");
    assert_eq!(s[0]["objects"][0], "ww");
    assert_eq!(s[0]["fields"]["lane"], "L1");
    let lh = s[0]["fields"]["lane_heading"].as_f64().unwrap();
    assert!((lh - 90.0).abs() < 1.0, "{lh}");
}

/// One car's records at 10 Hz for 6 s: `lane`/`lane_index` from `at(t)`, and the lateral
/// offset when `offsets` (its lane moves 3.5 m left at 3 s when `moves`).
fn record_lanes(at: impl Fn(f64) -> (&'static str, u32, Option<f64>), moves: bool) -> String {
    (0..60)
        .map(|i| {
            let t = f64::from(i) * 0.1;
            let (lane, idx, off) = at(t);
            let mut r = serde_json::json!({
                "ts": format!("2026-01-15T08:00:{t:06.3}Z"),
                "object": "v1", "class": "car",
                "lat": 48.1 + t * 15.0 / 111_320.0,
                "lon": 11.5 + if moves && t >= 3.0 { 3.5 / 74_000.0 } else { 0.0 },
                "speed_mps": 15.0, "heading_deg": 0.0,
                "lane": lane, "lane_index": idx,
            });
            if let Some(o) = off {
                r["lateral_offset_m"] = serde_json::json!(o);
            }
            r.to_string() + "\n"
        })
        .collect()
}

#[test]
fn a_record_lane_index_change_is_a_lane_change_and_a_new_road_ahead_is_not() {
    let run = |tag: &str, records: String| {
        let dir = tmp(tag);
        replay_no_store(&dir, "lane_crossing.rules", &records);
        starts(&dir)
    };
    // lanes numbered from the rightmost, no offsets: index 0 -> 1 is one change to the left
    let got = run(
        "index",
        record_lanes(
            |t| {
                if t < 3.0 {
                    ("A", 0, None)
                } else {
                    ("B", 1, None)
                }
            },
            true,
        ),
    );
    assert_eq!(got.len(), 1, "{got:?}");
    assert_eq!(got[0]["fields"]["from_lane"], "A");
    assert_eq!(got[0]["fields"]["to_lane"], "B");
    assert_eq!(got[0]["fields"]["direction"], "left");
    // past a junction the next road numbers its lanes afresh: the offsets say it went on in
    // line, so no change
    let got = run(
        "ahead",
        record_lanes(
            |t| {
                if t < 3.0 {
                    ("e1_1", 1, Some(0.1))
                } else {
                    ("e2_0", 0, Some(0.1))
                }
            },
            false,
        ),
    );
    assert!(got.is_empty(), "{got:?}");
}
