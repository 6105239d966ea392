//! The operator's dashboard at `/`, in a real browser (Debian's `chromium`, headless): the
//! site's lanes and zone are drawn, every object of the newest frame is drawn once with its
//! id, lane and speed, and the event the rules raised is listed with its severity and DENM
//! cause. A screenshot is left in `target/tmp/dashboard.png`. Without chromium the test
//! fails (scripts/test.sh installs it).
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::path::Path;
use std::process::Command;

use serve_support::*;

const CHROMIUM: &str = "/usr/bin/chromium";

const RULES: &str = r#"site "site.geojson"
rule slow {
  severity warning
  denm cause stationaryVehicle sub_cause 0
  match o: object
  when o.speed_mps < 1 m/s
  emit slow { object: o.object }
}
"#;

/// Objects of every frame.
const OBJECTS: u32 = 7;

fn frames() -> String {
    let classes = ["car", "truck", "pedestrian", "bicycle"];
    let mut out = String::new();
    for f in 0..4u32 {
        for o in 0..OBJECTS {
            let speed = if o == 0 && f >= 1 { 0.2 } else { 8.5 };
            out.push_str(&format!(
                "{{\"ts\":\"2026-01-15T08:00:00.{f}Z\",\"object\":\"v{o}\",\"class\":\"{}\",\"lat\":{:.6},\"lon\":{},\"lane\":\"L{}\",\"speed_mps\":{speed},\"source\":\"rsu-1\"}}\n",
                classes[(o % 4) as usize],
                48.1372 + f64::from(o) * 0.00025,
                if o % 2 == 0 { 11.5755 } else { 11.57555 },
                o % 2
            ));
        }
    }
    out
}

/// `chromium --headless` on `url` with `args`; its stdout.
fn chromium(profile: &Path, url: &str, args: &[&str]) -> String {
    let out = Command::new(CHROMIUM)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--window-size=1280,800",
            "--virtual-time-budget=5000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(url)
        .output()
        .unwrap_or_else(|e| panic!("cannot run `{CHROMIUM}` ({e}); apt-get install chromium (scripts/test.sh installs it)"));
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn the_dashboard_draws_the_site_the_objects_and_the_events() {
    assert!(
        Path::new(CHROMIUM).exists(),
        "chromium is not installed (apt-get install chromium; scripts/test.sh installs it)"
    );
    let dir = tempdir("dashboard");
    let (mut daemon, tcp, http) = api_daemon(&dir, RULES);
    send_with_acks(tcp, &frames());
    assert!(wait_until(10, || get(http, "/events")
        .is_some_and(|(_, b)| b.contains("\"rule\":\"slow\""))));
    let url = format!("http://127.0.0.1:{http}/");
    let dom = chromium(&dir.join("profile"), &url, &["--dump-dom"]);
    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    let _ = std::fs::remove_file(&shot);
    chromium(
        &dir.join("profile"),
        &url,
        &[&format!("--screenshot={}", shot.display())],
    );
    stop(&mut daemon.0);
    let count = |needle: &str| dom.matches(needle).count();
    assert_eq!(count("class=\"lane\""), 2, "{dom}");
    assert_eq!(count("class=\"zone\""), 1, "{dom}");
    assert_eq!(count("class=\"object\""), OBJECTS as usize, "{dom}");
    for o in 0..OBJECTS {
        assert_eq!(count(&format!("data-id=\"v{o}\"")), 1, "v{o}: {dom}");
    }
    assert!(dom.contains("data-class=\"pedestrian\""), "{dom}");
    assert!(dom.contains(">v0 L0 0.2 m/s<"), "{dom}");
    assert!(dom.contains(">v1 L1 8.5 m/s<"), "{dom}");
    assert!(dom.contains("class=\"event warning\""), "{dom}");
    assert!(dom.contains("data-rule=\"slow\""), "{dom}");
    assert!(dom.contains("severity warning"), "{dom}");
    assert!(dom.contains("DENM cause 94/0"), "{dom}");
    assert!(
        std::fs::metadata(&shot).is_ok_and(|m| m.len() > 1000),
        "no screenshot at `{}`",
        shot.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
