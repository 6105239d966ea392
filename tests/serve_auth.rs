//! Access control of the daemon's HTTP side: off loopback a bearer token is required (a file
//! of mode 0600, as the MQTT password); with one, every request but `/health` and the
//! dashboard's page must carry it; no CORS header opens the API to other sites; the
//! dashboard, given the token once in its address, draws the unit's objects in a real
//! browser (headless chromium; the test fails without it).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use serve_support::{api_daemon_with, rec, send_with_acks, tempdir, wait_until};

const TOKEN: &str = "s3cret-token-of-the-unit-0001";

/// `GET path` with extra header lines; (status, head, body).
fn get_with(port: u16, path: &str, headers: &str) -> (u16, String, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n{headers}\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let status = out[9..12].parse().unwrap();
    let (head, body) = out.split_once("\r\n\r\n").unwrap();
    (status, head.to_string(), body.to_string())
}

fn check_config(dir: &Path, text: &str) -> (bool, String) {
    let cfg = dir.join("check.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--check-config", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn off_loopback_needs_a_token_and_the_token_guards_every_route_but_health() {
    let dir = tempdir("auth");
    let token = dir.join("http-token");
    std::fs::write(&token, format!("{TOKEN}\n")).unwrap();
    // off loopback without a token file: refused, naming what is missing
    let (ok, err) = check_config(
        &dir,
        "[http]\nbind = \"0.0.0.0:9108\"\nallow_remote = true\n",
    );
    assert!(!ok && err.contains("token_file"), "{err}");
    // a token file others can read: refused
    std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o644)).unwrap();
    let (ok, err) = check_config(
        &dir,
        &format!(
            "[http]\nbind = \"0.0.0.0:9108\"\nallow_remote = true\ntoken_file = \"{}\"\n",
            token.display()
        ),
    );
    assert!(!ok && err.contains("0600"), "{err}");
    std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (ok, err) = check_config(
        &dir,
        &format!(
            "[http]\nbind = \"0.0.0.0:9108\"\nallow_remote = true\ntoken_file = \"{}\"\n",
            token.display()
        ),
    );
    assert!(ok, "{err}");

    let (_d, tcp, http) = api_daemon_with(
        &dir,
        "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
        &format!("token_file = \"{}\"\n", token.display()),
    );
    let body: String = (0..3)
        .flat_map(|s| [rec(s, "v0", 0.5, "rsu-1"), rec(s, "v1", 9.0, "rsu-1")])
        .map(|l| l + "\n")
        .collect();
    send_with_acks(tcp, &body);
    let bearer = format!("Authorization: Bearer {TOKEN}\r\n");
    for path in [
        "/metrics",
        "/events",
        "/api/v1/objects",
        "/api/v1/rules",
        "/api/v1/records",
    ] {
        let (status, head, body) = get_with(http, path, "");
        assert_eq!(status, 401, "{path}: {body}");
        assert!(head.contains("WWW-Authenticate: Bearer"), "{path}: {head}");
        let (status, _, body) = get_with(http, path, "Authorization: Bearer not-the-token\r\n");
        assert_eq!(status, 401, "{path}: {body}");
        let (status, _, body) = get_with(http, path, &bearer);
        assert_eq!(status, 200, "{path}: {body}");
    }
    // open: the probe and the page (which holds no data)
    assert_eq!(get_with(http, "/health", "").0, 200);
    assert_eq!(get_with(http, "/", "").0, 200);
    // CORS stays closed: no header lets another site's page read the API
    let (_, head, _) = get_with(
        http,
        "/api/v1/objects",
        &format!("{bearer}Origin: https://evil.example\r\n"),
    );
    assert!(
        !head.to_ascii_lowercase().contains("access-control-allow"),
        "{head}"
    );

    // `roadctx query --url` takes the token from the file ROADCTX_TOKEN_FILE names
    let query = |env: Option<&Path>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_roadctx"));
        c.args([
            "query",
            "--format",
            "json",
            "--url",
            &format!("http://127.0.0.1:{http}"),
            "--object",
            "v0",
        ]);
        if let Some(f) = env {
            c.env("ROADCTX_TOKEN_FILE", f);
        }
        c.output().unwrap()
    };
    let out = query(None);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("Bearer"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = query(Some(&token));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 3);

    // the dashboard, opened once with the token in its address, sends it with every request
    assert!(wait_until(10, || get_with(
        http,
        "/api/v1/objects",
        &bearer
    )
    .2
    .contains("\"v1\"")));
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
        .arg(format!("--user-data-dir={}", dir.join("profile").display()))
        .arg(format!("http://127.0.0.1:{http}/#token={TOKEN}"))
        .output()
        .unwrap_or_else(|e| panic!("cannot run chromium ({e}); apt-get install chromium"));
    let dom = String::from_utf8_lossy(&out.stdout);
    assert_eq!(dom.matches("class=\"object\"").count(), 2, "{dom}");
    let _ = std::fs::remove_dir_all(&dir);
}
