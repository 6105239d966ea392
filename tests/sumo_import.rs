//! `roadctx sumo site` and `roadctx sumo fcd` against SUMO's own tools, on networks and traffic
//! SUMO makes here (`scripts/sumo_scenarios/`: a three-lane road with lane changes, a lane
//! drop over three edges, a signalised junction with turn lanes): the site's lanes equal
//! libsumo's (`net2site.py`: lane ids, successors, widths; centre lines within 1e-8° of
//! libsumo's PROJ), the records equal `fcd2records.py`'s field by field, the standard rules
//! give the same events on both, and FCD in network coordinates read with the network gives
//! the positions of the geo output. Fails when `sumo` is missing: `scripts/test.sh` installs it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const BIN: &str = env!("CARGO_BIN_EXE_roadctx");
const SCENARIOS: [&str; 3] = ["a_lane_changes", "e_lane_drop", "h_junction"];

fn ok(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn sumo_present() {
    for tool in ["sumo", "netconvert"] {
        let found = Command::new(tool)
            .arg("--version")
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        assert!(
            found,
            "`{tool}` is missing: scripts/test.sh installs Debian's sumo and sumo-tools"
        );
    }
    // the reference scripts place the network with libsumo (Debian's sumo, for its python3)
    let libsumo = Command::new("/usr/bin/python3")
        .args(["-c", "import libsumo"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(
        libsumo,
        "libsumo is missing for /usr/bin/python3: scripts/test.sh installs Debian's sumo"
    );
}

/// The scenarios made by `make_traces.sh` (SUMO's lane fields in the records), once for
/// both tests.
fn traces() -> PathBuf {
    static ONCE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _made = ONCE.lock().unwrap_or_else(|p| p.into_inner());
    sumo_present();
    let out = std::env::temp_dir().join(format!("roadctx-sumo-import-{}", std::process::id()));
    if !out.join("score.json").exists() {
        ok(Command::new("bash")
            .arg(format!("{ROOT}/scripts/sumo_scenarios/make_traces.sh"))
            .arg(&out)
            .env("ROADCTX", BIN)
            .env("MODE", "lanes")
            .env("SCENARIOS", SCENARIOS.join(" ")));
    }
    out
}

/// Called by each test at its end: the last one to pass removes the traces (a failed test
/// leaves them for a look).
fn done(out: &Path) {
    static PASSED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    if PASSED.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1 == 2 {
        let _ = std::fs::remove_dir_all(out);
    }
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn lines(p: &Path) -> Vec<Value> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn time_us(v: &Value) -> i64 {
    chrono::DateTime::parse_from_rfc3339(v.as_str().unwrap())
        .unwrap()
        .timestamp_micros()
}

#[test]
fn a_network_s_site_and_its_traffic_are_libsumo_s_and_give_the_same_events() {
    let out = traces();
    for sc in SCENARIOS {
        let d = out.join(sc);
        // the site: libsumo's lanes, successors and widths; its centre lines to 1e-8°
        let rs_site = d.join("rs_site.geojson");
        ok(Command::new(BIN)
            .args(["sumo", "site"])
            .arg(d.join("net.net.xml"))
            .arg("-o")
            .arg(&rs_site));
        let want = read_json(&d.join("site.geojson"));
        let got = read_json(&rs_site);
        let (want, got) = (
            want["features"].as_array().unwrap(),
            got["features"].as_array().unwrap(),
        );
        let ids = |f: &[Value]| -> Vec<String> {
            f.iter()
                .map(|x| x["properties"]["id"].as_str().unwrap().to_string())
                .collect()
        };
        assert_eq!(ids(got), ids(want), "{sc}: lane ids");
        let mut worst: f64 = 0.0;
        for (g, w) in got.iter().zip(want) {
            let id = &w["properties"]["id"];
            assert_eq!(
                g["properties"]["next"], w["properties"]["next"],
                "{sc} {id}"
            );
            assert_eq!(
                g["properties"]["width_m"], w["properties"]["width_m"],
                "{sc} {id}"
            );
            let (gc, wc) = (
                g["geometry"]["coordinates"].as_array().unwrap(),
                w["geometry"]["coordinates"].as_array().unwrap(),
            );
            assert_eq!(gc.len(), wc.len(), "{sc} {id}: points");
            for (p, q) in gc.iter().zip(wc) {
                for k in 0..2 {
                    worst = worst.max((p[k].as_f64().unwrap() - q[k].as_f64().unwrap()).abs());
                }
            }
        }
        assert!(worst < 1e-8, "{sc}: centre lines {worst}° from libsumo's");

        // the records: fcd2records.py's, field by field
        let rs_rec = d.join("rs_records.jsonl");
        ok(Command::new(BIN)
            .args(["sumo", "fcd", "--lanes", "--net"])
            .arg(d.join("net.net.xml"))
            .arg(d.join("fcd.xml"))
            .arg("-o")
            .arg(&rs_rec));
        let (want, got) = (lines(&d.join("records.jsonl")), lines(&rs_rec));
        assert_eq!(got.len(), want.len(), "{sc}: records");
        for (g, w) in got.iter().zip(&want) {
            assert_eq!(time_us(&g["ts"]), time_us(&w["ts"]), "{sc}: {g} / {w}");
            for k in ["frame", "object", "class", "lane", "lane_index"] {
                assert_eq!(g[k], w[k], "{sc}: `{k}` of {g} / {w}");
            }
            // numbers as numbers (`0` is `-0.0`)
            for k in ["lat", "lon", "speed_mps", "lateral_offset_m"] {
                assert_eq!(g[k].as_f64(), w[k].as_f64(), "{sc}: `{k}` of {g} / {w}");
            }
            let dh = (g["heading_deg"].as_f64().unwrap() - w["heading_deg"].as_f64().unwrap()
                + 540.0)
                % 360.0
                - 180.0;
            assert!(dh.abs() < 0.002, "{sc}: heading of {g} / {w}");
        }

        // the standard rules on lat/lon against each site give the same events
        let rs_plain = d.join("rs_plain.jsonl");
        ok(Command::new(BIN)
            .args(["sumo", "fcd", "--net"])
            .arg(d.join("net.net.xml"))
            .arg(d.join("fcd.xml"))
            .arg("-o")
            .arg(&rs_plain));
        let py_plain = d.join("py_plain.jsonl");
        let text: String = want
            .iter()
            .map(|r| {
                let mut r = r.clone();
                for k in ["lane", "lane_index", "lateral_offset_m"] {
                    r.as_object_mut().unwrap().remove(k);
                }
                format!("{r}\n")
            })
            .collect();
        std::fs::write(&py_plain, text).unwrap();
        let events = |site: &Path, records: &Path, tag: &str| {
            let ev = d.join(format!("events-{tag}.jsonl"));
            ok(Command::new(BIN)
                .args(["replay", "--no-store", "--rules"])
                .arg(out.join("rules"))
                .arg("--site")
                .arg(site)
                .arg("--events")
                .arg(&ev)
                .arg(records));
            let mut v: Vec<(String, String, String, i64)> = lines(&ev)
                .iter()
                .map(|e| {
                    (
                        e["rule"].as_str().unwrap().to_string(),
                        e["status"].as_str().unwrap().to_string(),
                        e["objects"].to_string(),
                        e["ts_us"].as_i64().unwrap(),
                    )
                })
                .collect();
            v.sort();
            v
        };
        let py = events(&d.join("site.geojson"), &py_plain, "py");
        let rs = events(&rs_site, &rs_plain, "rs");
        assert!(
            py.iter().any(|e| e.0 == "lane_crossing") || sc == "h_junction",
            "{sc}: no lane change found at all"
        );
        // the two sites agree to their coordinates' 9th decimal (0.1 mm): an object right at
        // a threshold may still cross it one frame earlier or later on one of them
        assert_eq!(rs.len(), py.len(), "{sc}: events");
        let mut shifted = 0;
        for (r, p) in rs.iter().zip(&py) {
            assert_eq!((&r.0, &r.1, &r.2), (&p.0, &p.1, &p.2), "{sc}: events");
            let dt = (r.3 - p.3).abs();
            assert!(dt <= 100_000, "{sc}: {r:?} against {p:?}");
            shifted += usize::from(dt > 0);
        }
        assert!(
            shifted * 100 <= py.len(),
            "{sc}: {shifted} of {} events a frame apart",
            py.len()
        );
    }
    done(&out);
}

#[test]
fn fcd_in_network_coordinates_is_placed_by_the_network() {
    let out = traces();
    let d = out.join("a_lane_changes");
    let xy = d.join("fcd_xy.xml");
    let step = "0.1";
    ok(Command::new("sumo")
        .arg("--net-file")
        .arg(d.join("net.net.xml"))
        .arg("--route-files")
        .arg(format!(
            "{ROOT}/scripts/sumo_scenarios/a_lane_changes.rou.xml"
        ))
        .args(["--begin", "0", "--end", "60", "--step-length", step])
        .args(["--lanechange.duration", "4", "--seed", "1"])
        .arg("--fcd-output")
        .arg(&xy)
        .args([
            "--fcd-output.attributes",
            "x,y,angle,type,speed,pos,lane,posLat",
        ])
        .args(["--no-step-log", "--no-warnings", "--duration-log.disable"]));
    let placed = d.join("xy.jsonl");
    ok(Command::new(BIN)
        .args(["sumo", "fcd", "--net"])
        .arg(d.join("net.net.xml"))
        .arg(&xy)
        .arg("-o")
        .arg(&placed));
    // without `--net`, the network SUMO's options at the top of the file name
    let found = d.join("xy-found.jsonl");
    let run = ok(Command::new(BIN)
        .args(["sumo", "fcd"])
        .arg(&xy)
        .arg("-o")
        .arg(&found));
    assert!(
        String::from_utf8_lossy(&run.stderr).contains("named in its header"),
        "{run:?}"
    );
    assert_eq!(
        std::fs::read(&found).unwrap(),
        std::fs::read(&placed).unwrap()
    );
    // without them (a file whose header was cut) the positions cannot be placed: a clear
    // error, exit 1
    let text = std::fs::read_to_string(&xy).unwrap();
    let cut = d.join("fcd_xy_bare.xml");
    std::fs::write(&cut, &text[text.find("<fcd-export").unwrap()..]).unwrap();
    let bare = Command::new(BIN)
        .args(["sumo", "fcd"])
        .arg(&cut)
        .arg("-o")
        .arg(d.join("none.jsonl"))
        .output()
        .unwrap();
    assert_eq!(bare.status.code(), Some(1));
    assert!(
        !d.join("none.jsonl").exists() && !d.join("none.jsonl.part").exists(),
        "a failed conversion leaves no record file"
    );
    let msg = String::from_utf8_lossy(&bare.stderr);
    assert!(
        msg.contains("network coordinates") && msg.contains("--net"),
        "{msg}"
    );
    // the geo run's records of the same first minute (the same seed and steps)
    let geo: Vec<Value> = lines(&d.join("records.jsonl"))
        .into_iter()
        .filter(|r| time_us(&r["ts"]) < time_us(&Value::from("2026-01-15T08:01:00Z")))
        .collect();
    let got: Vec<Value> = lines(&placed)
        .into_iter()
        .filter(|r| time_us(&r["ts"]) < time_us(&Value::from("2026-01-15T08:01:00Z")))
        .collect();
    assert!(got.len() > 1000);
    assert_eq!(got.len(), geo.len());
    let mut worst_m: f64 = 0.0;
    for (g, w) in got.iter().zip(&geo) {
        assert_eq!(g["object"], w["object"]);
        let dlat = (g["lat"].as_f64().unwrap() - w["lat"].as_f64().unwrap()) * 111_195.0;
        let dlon = (g["lon"].as_f64().unwrap() - w["lon"].as_f64().unwrap()) * 74_000.0;
        worst_m = worst_m.max(dlat.hypot(dlon));
    }
    // SUMO writes network coordinates to the centimetre
    assert!(worst_m < 0.02, "positions {worst_m} m from the geo output");
    done(&out);
}

/// A network whose projected coordinates lie far from its UTM zone's central meridian (its
/// offset puts it about 1,200 km west of it, as a hand-made `netconvert --offset` easily
/// does): the site's centre lines are still libsumo's (PROJ's) within 1e-8°. A series
/// accurate only near the meridian put them 40 m off, so SUMO's own traffic ran on the
/// wrong lanes, some against their direction.
#[test]
fn a_network_far_from_its_zone_s_meridian_is_placed_as_sumo_places_it() {
    sumo_present();
    let d = std::env::temp_dir().join(format!("roadctx-sumo-far-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    ok(Command::new("netgenerate")
        .args([
            "--grid",
            "--grid.number",
            "3",
            "--grid.length",
            "150",
            "-L",
            "2",
        ])
        .arg("-o")
        .arg(d.join("plain.net.xml")));
    ok(Command::new("netconvert")
        .arg("-s")
        .arg(d.join("plain.net.xml"))
        .args([
            "--proj",
            "+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs",
            "--offset.x",
            "690000",
            "--offset.y",
            "5335000",
        ])
        .arg("-o")
        .arg(d.join("far.net.xml")));
    ok(Command::new("/usr/bin/python3")
        .arg(format!("{ROOT}/scripts/sumo_scenarios/net2site.py"))
        .arg(d.join("far.net.xml"))
        .arg(d.join("want.geojson")));
    ok(Command::new(BIN)
        .args(["sumo", "site"])
        .arg(d.join("far.net.xml"))
        .arg("-o")
        .arg(d.join("got.geojson")));
    let want = read_json(&d.join("want.geojson"));
    let got = read_json(&d.join("got.geojson"));
    let by_id = |v: &Value| -> std::collections::BTreeMap<String, Vec<Value>> {
        v["features"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| {
                (
                    f["properties"]["id"].as_str().unwrap().to_string(),
                    f["geometry"]["coordinates"].as_array().unwrap().clone(),
                )
            })
            .collect()
    };
    let (want, got) = (by_id(&want), by_id(&got));
    assert!(want.len() >= 12, "{} lanes", want.len());
    assert_eq!(
        want.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>()
    );
    let mut worst: f64 = 0.0;
    for (id, w) in &want {
        let g = &got[id];
        assert_eq!(g.len(), w.len(), "{id}: points");
        for (p, q) in g.iter().zip(w) {
            for k in 0..2 {
                worst = worst.max((p[k].as_f64().unwrap() - q[k].as_f64().unwrap()).abs());
            }
        }
    }
    // it is far off: the central meridian is 9° E, the network near -7°
    let lon = want.values().next().unwrap()[0][0].as_f64().unwrap();
    assert!(lon < 0.0, "{lon}");
    // the sites' coordinates have 9 decimals: equal to them
    assert!(worst < 1e-9, "centre lines {worst}° from libsumo's");
    let _ = std::fs::remove_dir_all(&d);
}
