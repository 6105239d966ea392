//! The operator's dashboard at `/`, in a real browser (Debian's `chromium`, headless): the
//! site's lanes and zone are drawn, every object of the newest frame is drawn once with its
//! id, lane and speed, and the event the rules raised is listed with its severity and DENM
//! cause. Driven over the DevTools protocol (a pipe, no other tool): each object is a circle
//! at its own place inside the map, the page draws the frames the event stream brings (it
//! asks `/api/v1/objects` no more while the stream is open), an event is in the list within
//! 1 s of the acknowledgement of the records that raise it (the page follows the event
//! stream), clicking it opens its explain with the rule's condition, and the last
//! hour's series panels draw their points. Screenshots are left in `target/tmp/`
//! (`dashboard.png`, `dashboard-explain.png`). Without chromium the test fails
//! (scripts/test.sh installs it).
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

/// Chromium driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`: commands
/// in on fd 3, answers out on fd 4, each JSON message ended by a NUL byte), attached to one
/// page.
struct Browser {
    child: std::process::Child,
    input: std::process::ChildStdin,
    answers: std::sync::mpsc::Receiver<serde_json::Value>,
    next_id: u64,
    session: Option<String>,
}

impl Browser {
    fn launch(profile: &Path) -> Browser {
        use std::io::Read;
        use std::process::Stdio;
        // the shell gives chromium its pipe ends as fds 3 and 4
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(r#"exec "$0" "$@" 3<&0 4>&1 1>/dev/null 0</dev/null"#)
            .arg(CHROMIUM)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--no-first-run",
                "--window-size=1280,900",
                "--remote-debugging-pipe",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run `{CHROMIUM}` ({e})"));
        let mut out = child.stdout.take().unwrap();
        let (tx, answers) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let (mut buf, mut chunk) = (Vec::new(), [0u8; 65536]);
            while let Ok(n) = out.read(&mut chunk) {
                if n == 0 {
                    return;
                }
                buf.extend_from_slice(&chunk[..n]);
                while let Some(i) = buf.iter().position(|&b| b == 0) {
                    let msg: Vec<u8> = buf.drain(..=i).collect();
                    if let Ok(v) = serde_json::from_slice(&msg[..i]) {
                        if tx.send(v).is_err() {
                            return;
                        }
                    }
                }
            }
        });
        let input = child.stdin.take().unwrap();
        let mut b = Browser {
            child,
            input,
            answers,
            next_id: 0,
            session: None,
        };
        let target = b.call(
            "Target.createTarget",
            serde_json::json!({"url": "about:blank"}),
        );
        let attached = b.call(
            "Target.attachToTarget",
            serde_json::json!({"targetId": target["targetId"], "flatten": true}),
        );
        b.session = Some(attached["sessionId"].as_str().unwrap().to_string());
        b.call("Page.enable", serde_json::json!({}));
        b
    }

    /// Sends a command (to the page once attached) and waits for its answer's `result`.
    fn call(&mut self, method: &str, params: serde_json::Value) -> serde_json::Value {
        use std::io::Write;
        self.next_id += 1;
        let mut msg = serde_json::json!({"id": self.next_id, "method": method, "params": params});
        if let Some(s) = &self.session {
            msg["sessionId"] = serde_json::Value::from(s.as_str());
        }
        let mut bytes = msg.to_string().into_bytes();
        bytes.push(0);
        self.input.write_all(&bytes).unwrap();
        let t0 = std::time::Instant::now();
        loop {
            let left = std::time::Duration::from_secs(30).saturating_sub(t0.elapsed());
            let v = self
                .answers
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("no answer to `{method}`"));
            if v["id"].as_u64() == Some(self.next_id) {
                assert!(v.get("error").is_none(), "`{method}`: {v}");
                return v["result"].clone();
            }
        }
    }

    /// The value of a JavaScript expression in the page.
    fn eval(&mut self, expr: &str) -> serde_json::Value {
        let r = self.call(
            "Runtime.evaluate",
            serde_json::json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
        );
        assert!(r.get("exceptionDetails").is_none(), "`{expr}`: {r}");
        r["result"]["value"].clone()
    }

    /// Waits (up to `secs`) until `expr` is true in the page.
    fn wait_for(&mut self, secs: u64, expr: &str) -> bool {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < std::time::Duration::from_secs(secs) {
            if self.eval(expr) == serde_json::Value::Bool(true) {
                return true;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        false
    }

    /// A PNG of the page as it is drawn now.
    fn screenshot(&mut self, to: &Path) {
        let r = self.call(
            "Page.captureScreenshot",
            serde_json::json!({"format": "png"}),
        );
        std::fs::write(to, base64_decode(r["data"].as_str().unwrap())).unwrap();
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let digits: Vec<u8> = s.bytes().filter(|&c| c != b'=').map(val).collect();
    let mut out = Vec::with_capacity(digits.len() * 3 / 4);
    for ch in digits.chunks(4) {
        let n = ch
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, &d)| n | (u32::from(d) << (18 - 6 * i)));
        for i in 0..ch.len() - 1 {
            out.push((n >> (16 - 8 * i)) as u8);
        }
    }
    out
}

/// Frames `from..to` (tenths of a second after 08:00:00) of the seven objects, `v0` slow
/// from `slow_from` on.
fn live_frames(from: u32, to: u32, slow_from: u32) -> String {
    let mut out = String::new();
    for f in from..to {
        for o in 0..OBJECTS {
            let speed = if o == 0 && f >= slow_from { 0.2 } else { 8.5 };
            out.push_str(&format!(
                "{{\"ts\":\"2026-01-15T08:00:{:02}.{}Z\",\"object\":\"v{o}\",\"class\":\"car\",\"lat\":{:.6},\"lon\":{},\"lane\":\"L{}\",\"speed_mps\":{speed},\"source\":\"rsu-1\"}}\n",
                f / 10,
                f % 10,
                48.1372 + f64::from(o) * 0.00025,
                if o % 2 == 0 { 11.5755 } else { 11.57555 },
                o % 2
            ));
        }
    }
    out
}

#[test]
fn a_new_event_is_listed_within_a_second_explained_on_click_and_the_series_are_drawn() {
    assert!(
        Path::new(CHROMIUM).exists(),
        "chromium is not installed (apt-get install chromium; scripts/test.sh installs it)"
    );
    let dir = tempdir("dashboard-live");
    let (mut daemon, tcp, http) = api_daemon(&dir, RULES);
    // nothing slow yet: no event
    send_with_acks(tcp, &live_frames(0, 20, u32::MAX));
    let mut b = Browser::launch(&dir.join("profile"));
    b.call(
        "Page.navigate",
        serde_json::json!({"url": format!("http://127.0.0.1:{http}/")}),
    );
    assert!(
        b.wait_for(
            20,
            &format!("document.querySelectorAll('#objects .object').length === {OBJECTS}")
        ),
        "the objects were not drawn"
    );
    // the stream is open before the event is raised
    assert!(
        b.wait_for(10, "document.body.dataset.stream === 'open'"),
        "the page did not open the stream"
    );
    assert_eq!(b.eval("document.querySelectorAll('#events li').length"), 0);
    // every object is a visible circle inside the map, each at its own place
    let placed = b.eval(
        "(() => { const m = document.getElementById('map').getBoundingClientRect();
          const r = [...document.querySelectorAll('#objects .object circle')].map(c => c.getBoundingClientRect());
          return r.filter(b => b.width > 0 && b.left >= m.left && b.right <= m.right
            && b.top >= m.top && b.bottom <= m.bottom).length + ' inside, '
            + new Set(r.map(b => Math.round(b.top) + ',' + Math.round(b.left))).size + ' places'; })()",
    );
    assert_eq!(placed, format!("{OBJECTS} inside, {OBJECTS} places"));
    let objects_asked = "performance.getEntriesByType('resource')
        .filter(e => e.name.includes('/api/v1/objects')).length";
    let asked_before = b.eval(objects_asked);

    // `v0` stops: from the acknowledgement of the records that raise the event to the
    // event in the page's list
    send_with_acks(tcp, &live_frames(20, 24, 21));
    let acked = std::time::Instant::now();
    assert!(
        b.wait_for(
            10,
            "document.querySelector('#events li[data-rule=\"slow\"]') !== null"
        ),
        "the event never reached the page"
    );
    let latency = acked.elapsed();
    eprintln!(
        "event listed {} ms after its records were acknowledged",
        latency.as_millis()
    );
    assert!(
        latency <= std::time::Duration::from_secs(1),
        "the event took {latency:?} to be listed"
    );

    // the objects follow the stream, not a poll: the newest frame's label for `v0` is drawn
    // and `/api/v1/objects` was not asked again while the stream was open (a second more
    // than the poll's period)
    assert!(
        b.wait_for(
            10,
            "document.querySelector('#objects .object[data-id=\"v0\"] text').textContent === 'v0 L0 0.2 m/s'"
        ),
        "the stream's frame was not drawn: {}",
        b.eval("document.querySelector('#objects .object[data-id=\"v0\"] text').textContent")
    );
    std::thread::sleep(std::time::Duration::from_secs(1));
    assert_eq!(b.eval("document.body.dataset.stream"), "open");
    assert_eq!(
        b.eval(objects_asked),
        asked_before,
        "the page polled the objects"
    );

    // clicking it opens its explain: the rule's condition, true for `v0`
    b.eval("document.querySelector('#events li[data-rule=\"slow\"]').click()");
    assert!(
        b.wait_for(
            20,
            "document.querySelector('#explain li.condition') !== null"
        ),
        "the explain did not open: {}",
        b.eval("document.getElementById('explain').innerText")
    );
    let text = b.eval("document.getElementById('explain').innerText");
    let text = text.as_str().unwrap();
    assert!(text.contains("rule slow"), "{text}");
    assert!(text.contains("key [v0]: holds"), "{text}");
    assert!(text.contains("o.speed_mps < 1 m/s"), "{text}");
    assert_eq!(
        b.eval("document.querySelectorAll('#explain li.condition.true').length"),
        1,
        "{text}"
    );

    // the series: both lanes, the mean speed and the rule's events, with points
    assert!(
        b.wait_for(
            20,
            "document.querySelector('#series-events polyline[data-series=\"slow\"]') !== null"
        ),
        "the events series was not drawn"
    );
    for (panel, lines) in [
        ("series-lanes", 2),
        ("series-speed", 1),
        ("series-events", 1),
    ] {
        assert_eq!(
            b.eval(&format!(
                "document.querySelectorAll('#{panel} polyline').length"
            )),
            lines,
            "{panel}"
        );
        let points = b.eval(&format!(
            "document.querySelectorAll('#{panel} circle.point').length"
        ));
        assert!(points.as_u64().unwrap() > 0, "{panel}: no point drawn");
    }
    let lanes = b.eval("[...document.querySelectorAll('#series-lanes polyline')].map(p => p.dataset.series).join(',')");
    assert_eq!(lanes, "L0,L1");
    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard-explain.png");
    let _ = std::fs::remove_file(&shot);
    b.screenshot(&shot);
    assert!(
        std::fs::metadata(&shot).is_ok_and(|m| m.len() > 1000),
        "no screenshot at `{}`",
        shot.display()
    );
    drop(b);
    stop(&mut daemon.0);
    let _ = std::fs::remove_dir_all(&dir);
}
