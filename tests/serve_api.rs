//! The daemon's JSON API over its live store: records fed over TCP come back from
//! `/api/v1/records` as `roadctx query` gives them, events, site, rules and live objects are
//! served, bad parameters get JSON errors naming them, every route of the OpenAPI document
//! answers, and `roadctx query --url` prints what `roadctx query --db` prints once the
//! daemon has stopped.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::process::Command;

use serve_support::*;

const RULES: &str = r#"site "site.geojson"
param slow_below: speed = 1 m/s in [0 m/s, 5 m/s]
rule slow {
  title "an object nearly stopped"
  severity warning
  denm cause stationaryVehicle sub_cause 0
  match o: object
  when o.speed_mps < slow_below
  emit slow { object: o.object }
}
"#;

/// Frames of the test: 280 frames at 10 Hz of 37 objects of unit `rsu-1` (10,360 records, so
/// a page of 10,000 ends inside a frame); `o00` stops from frame 100 on, `o01` for frames
/// 50..60 and 200..210.
const FRAMES: u32 = 280;
const OBJECTS: u32 = 37;

fn lines() -> Vec<String> {
    let classes = ["car", "truck", "pedestrian", "bus"];
    let mut out = Vec::new();
    for f in 0..FRAMES {
        let ts = format!("2026-01-15T08:00:{:02}.{}Z", f / 10, f % 10);
        for o in 0..OBJECTS {
            let slow = (o == 0 && f >= 100)
                || (o == 1 && ((50..60).contains(&f) || (200..210).contains(&f)));
            let speed = if slow { 0.5 } else { 10.0 };
            let lat = 48.1371 + f64::from(o) * 0.00004 + f64::from(f) * 0.000001;
            out.push(format!(
                r#"{{"ts":"{ts}","object":"o{o:02}","class":"{}","lat":{lat:.7},"lon":11.5755,"lane":"L{}","speed_mps":{speed},"source":"rsu-1","frame":{f}}}"#,
                classes[(o % 4) as usize],
                o % 2
            ));
        }
    }
    out
}

fn json(body: &str) -> serde_json::Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("not JSON ({e}): {body}"))
}

/// The 400 of `path`, checked to name `param`.
fn refused(http: u16, path: &str, param: &str) {
    let (status, _, body) = get_full(http, path);
    assert_eq!(status, 400, "{path}: {body}");
    let v = json(&body);
    assert_eq!(v["error"]["code"], "bad_parameter", "{path}: {body}");
    assert_eq!(v["error"]["parameter"], param, "{path}: {body}");
    assert!(
        v["error"]["message"].as_str().unwrap().contains(param),
        "{path}: {body}"
    );
}

#[test]
fn the_api_answers_from_the_live_store() {
    let dir = tempdir("serve-api");
    let (mut daemon, tcp, http) = api_daemon(&dir, RULES);
    let sent = lines();
    send_with_acks(tcp, &(sent.join("\n") + "\n"));

    // records: byte for byte, time order then object, capped at 10,000 with `more`
    let (status, head, body) = get_full(http, "/api/v1/records");
    assert_eq!(status, 200, "{body}");
    assert!(head.contains("X-Roadctx-More: true"), "{head}");
    let got: Vec<&str> = body.lines().collect();
    assert_eq!(got.len(), 10_000);
    assert_eq!(
        got[..],
        sent[..10_000]
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>()[..]
    );
    let huge = format!("/api/v1/records?limit={}", "9".repeat(30));
    let (status, _, body) = get_full(http, &huge);
    assert_eq!((status, body.lines().count()), (200, 10_000));
    let (status, head, body) = get_full(
        http,
        "/api/v1/records?from=2026-01-15T08:00:01Z&to=2026-01-15T08%3A00%3A02Z&limit=500",
    );
    assert_eq!(status, 200, "{body}");
    assert!(!head.contains("X-Roadctx-More"), "{head}");
    let want: Vec<&String> = sent
        .iter()
        .filter(|l| l.contains("\"ts\":\"2026-01-15T08:00:01."))
        .collect();
    assert_eq!(body.lines().collect::<Vec<_>>(), want);
    let (status, head, body) = get_full(http, "/api/v1/records?object=o05&format=csv&limit=3");
    assert_eq!(status, 200, "{body}");
    assert!(head.contains("Content-Type: text/csv"), "{head}");
    assert!(head.contains("X-Roadctx-More: true"), "{head}");
    let rows: Vec<&str> = body.lines().collect();
    assert_eq!(rows.len(), 4, "{body}");
    assert!(rows[0].starts_with("ts,object,class,lat,lon"), "{body}");
    assert!(
        rows[1].starts_with("2026-01-15T08:00:00.000Z,o05,"),
        "{body}"
    );

    // bad parameters: 400 naming the parameter
    refused(http, "/api/v1/records?from=8%20o%27clock", "from");
    refused(http, "/api/v1/records?near=91,0,5", "near");
    refused(http, "/api/v1/records?near=48.1,abc", "near");
    refused(http, "/api/v1/records?limit=-3", "limit");
    refused(http, "/api/v1/records?format=xml", "format");
    refused(http, "/api/v1/records?form=2026-01-15T08:00:00Z", "form");
    refused(http, "/api/v1/records?object=a&object=b", "object");
    refused(http, "/api/v1/events?status=maybe", "status");
    refused(http, "/api/v1/events?order=sideways", "order");
    refused(http, "/api/v1/site?x=1", "x");

    // events: the stop of `o00` at frame 100, with severity and DENM cause
    let (status, _, body) = get_full(http, "/api/v1/events?rule=slow&status=start&object=o00");
    assert_eq!(status, 200, "{body}");
    let events = json(&body)["events"].as_array().unwrap().clone();
    assert_eq!(events.len(), 1, "{body}");
    let ev = &events[0];
    assert_eq!(ev["ts"], "2026-01-15T08:00:10Z", "{body}");
    assert_eq!(ev["severity"], "warning", "{body}");
    assert_eq!(ev["denm"]["cause"], 94, "{body}");
    let id = ev["id"].as_str().unwrap();
    let (_, _, body) = get_full(http, "/api/v1/events?object=o02");
    assert_eq!(json(&body)["events"].as_array().unwrap().len(), 0, "{body}");
    let (_, _, body) = get_full(http, "/api/v1/events?object=o01");
    let o1: Vec<(String, String)> = json(&body)["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["status"].as_str().unwrap().into(),
                e["ts"].as_str().unwrap().into(),
            )
        })
        .collect();
    // each event once, as its latest transition, in the time order of those
    let at = |s: &str, t: &str| (s.to_string(), format!("2026-01-15T08:00:{t}Z"));
    assert_eq!(o1, [at("end", "06"), at("end", "21")]);
    let (_, head, body) = get_full(http, "/api/v1/events?object=o01&order=desc&limit=1");
    assert!(head.contains("X-Roadctx-More: true"), "{head}");
    assert_eq!(json(&body)["events"][0]["ts"], at("end", "21").1, "{body}");
    let (_, _, body) = get_full(
        http,
        "/api/v1/events?object=o01&status=end&from=2026-01-15T08:00:06Z&to=2026-01-15T08:00:21Z",
    );
    assert_eq!(json(&body)["events"][0]["ts"], at("end", "06").1, "{body}");
    assert_eq!(json(&body)["events"].as_array().unwrap().len(), 1, "{body}");
    let (status, _, body) = get_full(http, &format!("/api/v1/events/{id}"));
    assert_eq!(
        (status, json(&body)["id"].as_str()),
        (200, Some(id)),
        "{body}"
    );
    let (status, _, body) = get_full(http, "/api/v1/events/slow-0000");
    assert_eq!(status, 404, "{body}");
    assert_eq!(json(&body)["error"]["code"], "not_found", "{body}");

    // site, rules, live objects
    let (status, _, body) = get_full(http, "/api/v1/site");
    assert_eq!(status, 200, "{body}");
    let site = json(&body);
    assert_eq!(site["type"], "FeatureCollection");
    assert_eq!(site["features"].as_array().unwrap().len(), 3, "{body}");
    let (_, _, body) = get_full(http, "/api/v1/rules");
    let rules = json(&body);
    assert_eq!(rules["rules"][0]["name"], "slow", "{body}");
    assert_eq!(rules["rules"][0]["severity"], "warning", "{body}");
    assert_eq!(rules["params"]["slow_below"]["default"], 1.0, "{body}");
    assert!(rules["loaded_at"].is_string(), "{body}");
    assert!(
        rules["site"].as_str().unwrap().ends_with("site.geojson"),
        "{body}"
    );
    let (_, _, body) = get_full(http, "/api/v1/objects");
    let objects = json(&body);
    let sources = objects["sources"].as_array().unwrap();
    assert_eq!(sources.len(), 1, "{body}");
    assert_eq!(sources[0]["source"], "rsu-1");
    assert_eq!(sources[0]["ts"], "2026-01-15T08:00:27.900Z", "{body}");
    let objs = sources[0]["objects"].as_array().unwrap();
    assert_eq!(objs.len(), OBJECTS as usize, "{body}");
    assert_eq!(objs[0]["id"], "o00");
    assert_eq!(objs[0]["speed_mps"], 0.5);
    assert_eq!(objs[1]["lane"], "L1");
    assert_eq!(objs[1]["class"], "truck");

    // unknown routes: JSON 404; every route of the OpenAPI document answers
    let (status, _, body) = get_full(http, "/api/v1/nothing");
    assert_eq!(status, 404, "{body}");
    assert_eq!(json(&body)["error"]["code"], "not_found");
    let (status, _, body) = get_full(http, "/api/v1/openapi.json");
    assert_eq!(status, 200);
    let doc = json(&body);
    let paths = doc["paths"].as_object().unwrap();
    assert!(paths.len() >= 7, "{body}");
    for path in paths.keys() {
        if path == "/api/v1/stream" {
            // never ends: tests/serve_stream.rs reads it
            continue;
        }
        let (status, head, body) = get_full(http, &path.replace("{id}", id));
        if path.starts_with("/api/v1/frame") {
            // this daemon perceives no sensors (tests/serve_sensors.rs has the frame)
            assert_eq!(status, 404, "{path}: {body}");
            assert_eq!(json(&body)["error"]["code"], "no_frame", "{path}: {body}");
            continue;
        }
        assert_eq!(status, 200, "{path}: {body}");
        assert!(
            head.contains("Content-Type: application/"),
            "{path}: {head}"
        );
    }

    // a reload shows: the new parameters, a later load time
    let loaded_at = rules["loaded_at"].as_str().unwrap().to_string();
    std::fs::write(
        dir.join("rules/api.rules"),
        RULES.replace("speed = 1 m/s in", "speed = 2 m/s in"),
    )
    .unwrap();
    assert!(wait_until(20, || {
        let (_, _, body) = get_full(http, "/api/v1/rules");
        let v = json(&body);
        v["params"]["slow_below"]["default"] == 2.0 && v["loaded_at"] != loaded_at.as_str()
    }));

    // /health answers while slow requests are in flight; those beyond the workers and
    // their queue are told to come back
    let clients: Vec<_> = (0..16)
        .map(|_| std::thread::spawn(move || get_full(http, "/api/v1/records?format=csv")))
        .collect();
    let (status, _, body) = get_full(http, "/health");
    assert_eq!(status, 200, "{body}");
    for c in clients {
        let (status, _, body) = c.join().unwrap();
        match status {
            200 => assert_eq!(body.lines().count(), 10_001),
            503 => assert_eq!(json(&body)["error"]["code"], "busy", "{body}"),
            s => panic!("status {s}: {body}"),
        }
    }
    stop(&mut daemon.0);
    let _ = std::fs::remove_dir_all(&dir);
}

fn roadctx(args: &[&str]) -> (i32, Vec<u8>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        out.stdout,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn query_url_prints_what_query_db_prints() {
    let dir = tempdir("serve-api-url");
    let (mut daemon, tcp, http) = api_daemon(&dir, RULES);
    let sent = lines();
    send_with_acks(tcp, &(sent.join("\n") + "\n"));
    let asks: Vec<Vec<&str>> = vec![
        vec![],
        vec!["--format", "json"],
        vec!["--format", "csv"],
        vec!["--count"],
        vec!["--object", "o05"],
        vec!["--class", "truck", "--format", "csv"],
        vec![
            "--from",
            "2026-01-15T09:00:01+01:00",
            "--to",
            "2026-01-15T08:00:03Z",
        ],
        vec!["--near", "48.1380,11.5755,30", "--format", "json"],
        vec!["--limit", "10001", "--format", "json"],
        vec!["--limit", "7", "--class", "bus"],
    ];
    let url = format!("http://127.0.0.1:{http}");
    let live: Vec<(i32, Vec<u8>, String)> = asks
        .iter()
        .map(|a| {
            let mut args = vec!["query", "--url", url.as_str()];
            args.extend(a);
            roadctx(&args)
        })
        .collect();
    // explain: why the event fired, why a rule did not for another object
    let (_, _, body) = get_full(http, "/api/v1/events?status=start&object=o00");
    let id = json(&body)["events"][0]["id"].as_str().unwrap().to_string();
    let rules = dir.join("rules").display().to_string();
    let explains: Vec<Vec<&str>> = vec![
        vec!["--event", &id],
        vec![
            "--why-not",
            "slow",
            "--at",
            "2026-01-15T08:00:05Z",
            "--object",
            "o03",
            "--rules",
            &rules,
        ],
    ];
    let explained: Vec<(i32, Vec<u8>, String)> = explains
        .iter()
        .map(|a| {
            let mut args = vec!["explain", "--url", url.as_str()];
            args.extend(a);
            roadctx(&args)
        })
        .collect();
    let (code, _, err) = roadctx(&["query", "--url", &url, "--near", "91,0,5"]);
    assert_eq!(code, 1);
    assert!(err.contains("`--near`"), "{err}");
    stop(&mut daemon.0);
    let db = dir.join("db");
    let db = db.to_str().unwrap();
    for (a, (code, out, err)) in asks.iter().zip(live) {
        assert_eq!(code, 0, "query --url {a:?}: {err}");
        let mut args = vec!["query", "--db", db];
        args.extend(a);
        let (code2, out2, err2) = roadctx(&args);
        assert_eq!(code2, 0, "query --db {a:?}: {err2}");
        assert!(!out2.is_empty());
        assert!(
            out == out2,
            "query {a:?}: --url gave {} bytes, --db {} bytes",
            out.len(),
            out2.len()
        );
    }
    for (a, (code, out, err)) in explains.iter().zip(explained) {
        let mut args = vec!["explain", "--db", db];
        args.extend(a);
        let (code2, out2, err2) = roadctx(&args);
        assert_eq!(code, code2, "explain {a:?}: {err} / {err2}");
        assert!(out.len() > 100, "explain {a:?}: {err}");
        assert_eq!(
            String::from_utf8(out).unwrap(),
            String::from_utf8(out2).unwrap(),
            "explain {a:?}"
        );
    }
    // everything sent, in order, through pages of 10,000
    let (_, all, _) = roadctx(&["query", "--db", db, "--format", "json"]);
    assert_eq!(String::from_utf8(all).unwrap(), sent.join("\n") + "\n");
    let (code, _, err) = roadctx(&["query", "--url", &url]);
    assert_eq!(code, 1);
    assert!(err.contains("cannot connect to the daemon"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
