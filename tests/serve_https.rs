//! The daemon's HTTP side over TLS (feature `tls`): a CA and a certificate for 127.0.0.1 made
//! at test time with `openssl`; `--check-config` refuses a key others can read and a
//! certificate file that holds none; the unit bound off loopback answers curl and `roadctx
//! query --url https://… --ca` (and its event stream) only with its bearer token, refuses a
//! client that trusts another CA, tells a plain-HTTP client to use `https://`, and closes a
//! client that stops in the middle of its handshake.
#![cfg(feature = "tls")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use serve_support::{
    certificates, free_port, rec, send_with_acks, tempdir, wait_until, Daemon, SITE,
};

const TOKEN: &str = "https-token-of-the-unit-0002";

fn check_config(cfg: &Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--check-config", "--config"])
        .arg(cfg)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// curl `https://127.0.0.1:port/path` trusting `ca`, with `headers`; (HTTP status, body).
fn curl(dir: &Path, port: u16, path: &str, headers: &[&str]) -> (u16, String) {
    let mut c = Command::new("curl");
    c.args(["-sS", "--max-time", "20", "--cacert"])
        .arg(dir.join("ca.pem"))
        .args(["-w", "\n%{http_code}"]);
    for h in headers {
        c.args(["-H", h]);
    }
    let out = c
        .arg(format!("https://127.0.0.1:{port}{path}"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let (body, code) = text.rsplit_once('\n').unwrap_or(("", "0"));
    (code.trim().parse().unwrap_or(0), body.to_string())
}

fn query(port: u16, ca: Option<&Path>, token: &Path) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_roadctx"));
    c.args([
        "query",
        "--format",
        "json",
        "--url",
        &format!("https://127.0.0.1:{port}"),
    ]);
    if let Some(ca) = ca {
        c.arg("--ca").arg(ca);
    }
    c.env("ROADCTX_TOKEN_FILE", token).output().unwrap()
}

#[test]
fn https_with_its_token_and_nothing_else() {
    assert!(
        Command::new("openssl").arg("version").output().is_ok(),
        "openssl is not installed (apt-get install openssl)"
    );
    assert!(
        Command::new("curl").arg("--version").output().is_ok(),
        "curl is not installed (apt-get install curl)"
    );
    let dir = tempdir("serve-https");
    certificates(&dir);
    let token = dir.join("http-token");
    std::fs::write(&token, format!("{TOKEN}\n")).unwrap();
    std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o600)).unwrap();
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    std::fs::write(rules.join("site.geojson"), SITE).unwrap();
    std::fs::write(
        rules.join("api.rules"),
        "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
    )
    .unwrap();
    let (tcp, http) = (free_port(), free_port());
    let write_cfg = |cert: &str| {
        let cfg = dir.join("roadctx.toml");
        std::fs::write(
            &cfg,
            format!(
                "[store]\npath = \"db\"\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"0.0.0.0:{http}\"\nallow_remote = true\ntoken_file = \"http-token\"\ntls_cert = \"{cert}\"\ntls_key = \"server.key\"\n[rules]\ndir = \"rules\"\n"
            ),
        )
        .unwrap();
        cfg
    };

    // the key as `certificates` leaves it (0644): refused, as a password file would be
    let cfg = write_cfg("server.pem");
    let (ok, err) = check_config(&cfg);
    assert!(
        !ok && err.contains("http.tls_key") && err.contains("0600"),
        "{err}"
    );
    std::fs::set_permissions(
        dir.join("server.key"),
        std::fs::Permissions::from_mode(0o600),
    )
    .unwrap();
    // a certificate file without a certificate: refused, naming the file
    std::fs::write(dir.join("empty.pem"), "not a certificate\n").unwrap();
    let (ok, err) = check_config(&write_cfg("empty.pem"));
    assert!(
        !ok && err.contains("http.tls_cert") && err.contains("empty.pem"),
        "{err}"
    );
    let cfg = write_cfg("server.pem");
    let (ok, err) = check_config(&cfg);
    assert!(ok, "{err}");

    let _daemon = Daemon(
        Command::new(env!("CARGO_BIN_EXE_roadctx"))
            .args(["serve", "--config"])
            .arg(&cfg)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("serve.log")).unwrap())
            .spawn()
            .unwrap(),
    );
    assert!(
        wait_until(30, || curl(&dir, http, "/health", &[]).0 == 200),
        "no https answer: {}",
        std::fs::read_to_string(dir.join("serve.log")).unwrap_or_default()
    );
    let lines: Vec<String> = (0..4)
        .flat_map(|s| [rec(s, "v0", 0.5, "rsu-1"), rec(s, "v1", 9.0, "rsu-1")])
        .collect();
    let body: String = lines.iter().map(|l| format!("{l}\n")).collect();
    send_with_acks(tcp, &body);

    // off loopback the token stays required, TLS or not
    let bearer = format!("Authorization: Bearer {TOKEN}");
    assert_eq!(curl(&dir, http, "/api/v1/objects", &[]).0, 401);
    let (status, objects) = curl(&dir, http, "/api/v1/objects", &[&bearer]);
    assert_eq!(status, 200, "{objects}");
    assert!(
        objects.contains("\"v0\"") && objects.contains("\"v1\""),
        "{objects}"
    );

    // the CLI over https, trusting the unit's CA: the records as they were sent
    let out = query(http, Some(&dir.join("ca.pem")), &token);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut got: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    let mut want = lines.clone();
    got.sort();
    want.sort();
    assert_eq!(got, want);
    // another CA: the certificate is refused; no CA: told to give one
    let out = query(http, Some(&dir.join("other-ca.pem")), &token);
    let err = String::from_utf8_lossy(&out.stderr).to_lowercase();
    assert!(
        !out.status.success() && err.contains("certificate"),
        "{err}"
    );
    let out = query(http, None, &token);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--ca"), "{err}");

    // the event stream over TLS: the objects of a batch stored while it is open
    let stream = Command::new("curl")
        .args(["-sS", "-N", "--max-time", "6", "--cacert"])
        .arg(dir.join("ca.pem"))
        .args(["-H", &bearer])
        .arg(format!("https://127.0.0.1:{http}/api/v1/stream"))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    send_with_acks(tcp, &format!("{}\n", rec(9, "v2", 4.0, "rsu-1")));
    let out = stream.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.starts_with(": roadctx stream")
            && text.contains("event: objects")
            && text.contains("\"v2\""),
        "{text}"
    );

    // plain HTTP on the HTTPS port: a plain 400 that says so, never the data
    let mut s = TcpStream::connect(("127.0.0.1", http)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    write!(
        s,
        "GET /api/v1/objects HTTP/1.1\r\nHost: x\r\n{bearer}\r\n\r\n"
    )
    .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    assert!(out.starts_with("HTTP/1.1 400"), "{out}");
    assert!(out.contains("https://") && !out.contains("\"v0\""), "{out}");

    // a client that stops in its handshake holds only its own connection, and not for long
    let mut slow = TcpStream::connect(("127.0.0.1", http)).unwrap();
    slow.write_all(&[0x16, 0x03, 0x01, 0x02]).unwrap();
    assert_eq!(curl(&dir, http, "/health", &[]).0, 200);
    slow.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut buf = [0u8; 64];
    let closed = match slow.read(&mut buf) {
        Ok(_) => true,
        Err(e) => e.kind() == std::io::ErrorKind::ConnectionReset,
    };
    assert!(closed, "a half-done handshake was kept open");
    let _ = std::fs::remove_dir_all(&dir);
}
