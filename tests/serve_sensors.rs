//! Live perception in the daemon (`[sensors]`): a scene made by `roadctx synth` is copied
//! into the watched folder frame by frame at 10 Hz, as a unit's sensor drivers would write
//! it; the daemon perceives each frame, and its records and its events over MQTT equal what
//! `roadctx run --live` makes of the same scene.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serve_support::{broker, free_port, metric, store_lines, subscribe, tempdir, wait_until};

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Copies `from` to `to` the way a driver writes a frame file: under another name, then
/// renamed into place.
fn put(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.parent().unwrap()).unwrap();
    let tmp = to.with_extension("part");
    std::fs::copy(from, &tmp).unwrap();
    std::fs::rename(&tmp, to).unwrap();
}

/// JSON values of a file of JSON lines, each written back canonically (keys sorted).
fn json_lines(text: &str) -> BTreeSet<String> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .unwrap()
                .to_string()
        })
        .collect()
}

#[test]
fn the_daemon_perceives_a_sensor_folder_as_roadctx_run_does() {
    let dir = tempdir("sensors");
    let scene = dir.join("scene");
    let frames = 16usize;
    let ok = roadctx()
        .args(["synth", "--frames", &frames.to_string(), "--scale", "0.25"])
        .args(["--seed", "5", "--out"])
        .arg(&scene)
        .status()
        .unwrap();
    assert!(ok.success());
    let rules = Path::new(env!("CARGO_MANIFEST_DIR")).join("rules");

    // what `roadctx run` makes of the scene, perceiving as a live unit does
    let run_db = dir.join("run-db");
    let run_events = dir.join("run-events.jsonl");
    let out = roadctx()
        .arg("run")
        .arg(&scene)
        .arg("--rules")
        .arg(&rules)
        .arg("--db")
        .arg(&run_db)
        .args(["--unit", "rsu-live", "--live", "--events"])
        .arg(&run_events)
        .arg("--frames-out")
        .arg(dir.join("annotated"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want_events = json_lines(&std::fs::read_to_string(&run_events).unwrap());
    assert!(
        want_events.len() > 5,
        "the scene makes too few events to compare: {want_events:?}"
    );

    // the daemon: an empty sensor folder, the standard rules and the scene's site
    let watched = dir.join("watched");
    std::fs::create_dir_all(&watched).unwrap();
    let _broker = broker(&dir);
    let mqtt_port = _broker.port;
    let (_sub, events_rx) = subscribe(mqtt_port, "t-sensors-sub", "rsu/live/events/#");
    // the TCP feed on a port of its own too (its default, 7800, may be taken on the host)
    let (http, tcp, db) = (free_port(), free_port(), dir.join("db"));
    let cfg = dir.join("roadctx.toml");
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {mqtt_port}\nclient_id = \"rsu-live\"\nevents_topic = \"rsu/live/events\"\nstatus_topic = \"rsu/live/status\"\n[rules]\ndir = \"{}\"\nsite = \"{}\"\n[sensors]\ndir = \"{}\"\nunit = \"rsu-live\"\nwait_ms = 5000\n",
            db.display(),
            rules.display(),
            scene.join("site.geojson").display(),
            watched.display()
        ),
    )
    .unwrap();
    let log = dir.join("serve.log");
    let mut child = Guard(
        roadctx()
            .args(["serve", "--config"])
            .arg(&cfg)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    let log_text = || std::fs::read_to_string(&log).unwrap_or_default();
    assert!(
        wait_until(30, || metric(http, "roadctx_uptime_seconds").is_some()),
        "{}",
        log_text()
    );

    // the drivers: the folder's fixed files, then a frame every 100 ms with its GPS epoch
    for f in ["scene.json", "calib/000000.txt"] {
        put(&scene.join(f), &watched.join(f));
    }
    let gps = std::fs::read_to_string(scene.join("gps.nmea")).unwrap();
    let gps: Vec<&str> = gps.lines().collect();
    assert_eq!(gps.len(), 2 * frames, "one GGA and one RMC per frame");
    let per_frame: [(&str, &str); 8] = [
        ("calib", "txt"),
        ("label_2", "txt"),
        ("audio", "wav"),
        ("image_3", "png"),
        ("thermal", "png"),
        ("radar", "png"),
        ("velodyne", "bin"),
        ("image_2", "png"),
    ];
    for i in 0..frames {
        {
            use std::io::Write;
            let mut g = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(watched.join("gps.nmea"))
                .unwrap();
            writeln!(g, "{}\n{}", gps[2 * i], gps[2 * i + 1]).unwrap();
        }
        for (sub, ext) in per_frame {
            let name = format!("{i:06}.{ext}");
            if i == 0 && sub == "calib" {
                continue;
            }
            put(&scene.join(sub).join(&name), &watched.join(sub).join(&name));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let frames_done = || metric(http, "roadctx_sensor_frames_total").unwrap_or(0.0) as usize;
    assert!(
        wait_until(120, || frames_done() == frames),
        "{} of {frames} frames perceived; log: {}",
        frames_done(),
        log_text()
    );
    assert_eq!(
        metric(http, "roadctx_sensor_frames_skipped_total"),
        Some(0.0),
        "{}",
        log_text()
    );
    // the operator sees the last frame: its boxes over the API, and drawn on the dashboard's
    // camera panel in a real browser
    let (status, body) = serve_support::get(http, "/api/v1/frame").unwrap();
    assert_eq!(status, 200, "{body}");
    let meta: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(meta["frame"], frames - 1, "{meta}");
    let boxes = meta["objects"].as_array().unwrap().len();
    assert!(boxes > 0, "{meta}");
    let dom = chromium_dom(&dir.join("profile"), &format!("http://127.0.0.1:{http}/"));
    assert_eq!(
        dom.matches("class=\"camera-box\"").count(),
        boxes,
        "the camera panel draws another number of boxes than the frame has: {dom}"
    );
    assert!(
        dom.contains(&format!("frame {}, {boxes} objects", frames - 1)),
        "{dom}"
    );
    // the last frame's records stored, then a clean stop evaluates the held frame
    let want_records = store_lines(&run_db);
    let n_records: usize = want_records.values().sum();
    assert!(
        wait_until(30, || metric(http, "roadctx_records_accepted_total")
            .is_some_and(|v| v as usize >= n_records)),
        "{}",
        log_text()
    );
    serve_support::stop(&mut child.0);

    // the records: byte for byte what the run stored
    assert_eq!(store_lines(&db), want_records, "{}", log_text());
    // the events: every transition the run made, published once the daemon stopped
    let mut got = BTreeSet::new();
    let t0 = std::time::Instant::now();
    while got.len() < want_events.len() && t0.elapsed() < Duration::from_secs(20) {
        if let Ok((_, payload, _)) = events_rx.recv_timeout(Duration::from_millis(200)) {
            got.insert(
                serde_json::from_str::<serde_json::Value>(&payload)
                    .unwrap()
                    .to_string(),
            );
        }
    }
    let missing: Vec<_> = want_events.difference(&got).collect();
    let extra: Vec<_> = got.difference(&want_events).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "{} of the run's {} transitions not published, {} published the run did not make; first missing {:?}, first extra {:?}; log: {}",
        missing.len(),
        want_events.len(),
        extra.len(),
        missing.first(),
        extra.first(),
        log_text()
    );

    // the perceived frames' files are gone; the last frame is kept for the operator
    let left: Vec<PathBuf> = std::fs::read_dir(watched.join("image_2"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert!(left.is_empty(), "frames left in the folder: {left:?}");
    let last_png = PathBuf::from(format!("{}.last-frame.png", db.display()));
    let last: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{}.last-frame.json", db.display())).unwrap(),
    )
    .unwrap();
    assert_eq!(last["frame"], frames - 1);
    assert!(image_ok(&last_png), "`{}` is not a PNG", last_png.display());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The dashboard's DOM after its scripts ran, from Debian's headless chromium (the test
/// fails without it: scripts/test.sh installs it).
fn chromium_dom(profile: &Path, url: &str) -> String {
    let out = Command::new("/usr/bin/chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--virtual-time-budget=5000",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        .output()
        .unwrap_or_else(|e| panic!("cannot run chromium ({e}); apt-get install chromium"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn image_ok(p: &Path) -> bool {
    std::fs::read(p).is_ok_and(|b| b.starts_with(b"\x89PNG"))
}
