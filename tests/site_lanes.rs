//! The tracker assigns the lanes of the scene's site, not the scene bench's road: a scene
//! whose `site.geojson` has two lanes at other offsets (or none) run through `roadctx run`
//! stores records with those lanes (or with no lane at all).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{json, Value};

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

fn ok(c: &mut Command) -> String {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A scene of two cars: one driving away at y = −1.0 m, one coming towards the unit at
/// y = +2.6 m (sensor frame, y left).
fn scene(dir: &Path) -> PathBuf {
    let tracks = dir.join("tracks.jsonl");
    let mut lines = String::new();
    for k in 0..=30 {
        let t = k as f64 * 0.1;
        lines.push_str(&format!(
            "{{\"t_s\":{t:.1},\"id\":\"away\",\"class\":\"car\",\"x_m\":{},\"y_m\":-1.0}}\n",
            14.0 + 6.0 * t
        ));
        lines.push_str(&format!(
            "{{\"t_s\":{t:.1},\"id\":\"towards\",\"class\":\"car\",\"x_m\":{},\"y_m\":2.6}}\n",
            42.0 - 6.0 * t
        ));
    }
    std::fs::write(&tracks, lines).unwrap();
    let s = dir.join("scene");
    ok(roadctx()
        .args(["synth", "--frames", "30", "--scale", "0.5", "--tracks"])
        .arg(&tracks)
        .arg("--out")
        .arg(&s));
    s
}

/// A site file of straight lanes `(id, y_m, width_m)` along the sensor's x axis, placed by
/// the scene's own `site` (lat, lon, heading).
fn write_site(scene: &Path, lanes: &[(&str, f64, f64)]) {
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(scene.join("scene.json")).unwrap()).unwrap();
    let site: Vec<f64> = m["site"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (lat0, lon0, h) = (site[0], site[1], site[2].to_radians());
    let at = |x: f64, y: f64| {
        let north = x * h.cos() + y * h.sin();
        let east = x * h.sin() - y * h.cos();
        json!([
            lon0 + east / (111_320.0 * lat0.to_radians().cos()),
            lat0 + north / 111_320.0
        ])
    };
    let features: Vec<Value> = lanes
        .iter()
        .map(|(id, y, w)| {
            json!({
                "type": "Feature",
                "properties": { "id": id, "width_m": w },
                "geometry": { "type": "LineString", "coordinates": [at(-50.0, *y), at(200.0, *y)] }
            })
        })
        .collect();
    let site = json!({ "type": "FeatureCollection", "features": features });
    std::fs::write(scene.join("site.geojson"), site.to_string()).unwrap();
}

/// The records `roadctx run` stores for the scene.
fn run_records(dir: &Path, scene: &Path) -> Vec<Value> {
    let db = dir.join("db");
    let _ = std::fs::remove_dir_all(&db);
    let rules = Path::new(env!("CARGO_MANIFEST_DIR")).join("rules");
    ok(roadctx()
        .arg("run")
        .arg(scene)
        .arg("--rules")
        .arg(&rules)
        .arg("--db")
        .arg(&db)
        .arg("--frames-out")
        .arg(dir.join("annotated")));
    let out = ok(roadctx()
        .args(["query", "--format", "json", "--db"])
        .arg(&db));
    out.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn scratch(name: &str) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("site-lanes-{name}"));
    d
}

#[test]
fn run_assigns_the_lanes_of_the_scenes_site() {
    let dir = scratch("two");
    let s = scene(&dir);
    write_site(&s, &[("east", -1.0, 3.2), ("west", 2.6, 3.2)]);
    let recs = run_records(&dir, &s);
    let lanes: Vec<(&str, f64)> = recs
        .iter()
        .filter_map(|r| Some((r["lane"].as_str()?, r["lateral_offset_m"].as_f64()?)))
        .collect();
    assert!(!recs.is_empty());
    // every record on the road has one of the site's lanes, within half its width
    assert_eq!(lanes.len(), recs.len(), "{recs:?}");
    assert!(
        lanes
            .iter()
            .all(|(l, off)| (*l == "east" || *l == "west") && off.abs() <= 1.6),
        "{lanes:?}"
    );
    // both cars, each in its own lane for the whole run
    for lane in ["east", "west"] {
        let objects: std::collections::BTreeSet<&str> = recs
            .iter()
            .filter(|r| r["lane"] == lane)
            .map(|r| r["object"].as_str().unwrap())
            .collect();
        assert!(!objects.is_empty(), "no record in `{lane}`: {lanes:?}");
        for o in &objects {
            assert!(
                recs.iter()
                    .filter(|r| r["object"] == *o)
                    .all(|r| r["lane"] == lane),
                "`{o}` leaves `{lane}`: {recs:?}"
            );
        }
    }
}

#[test]
fn a_site_without_lanes_gives_records_without_a_lane() {
    let dir = scratch("none");
    let s = scene(&dir);
    write_site(&s, &[]);
    let recs = run_records(&dir, &s);
    assert!(!recs.is_empty());
    assert!(
        recs.iter()
            .all(|r| r.get("lane").is_none() && r.get("lateral_offset_m").is_none()),
        "{recs:?}"
    );
}
