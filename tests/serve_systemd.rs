//! `roadctx serve` under systemd, seen from the outside: log lines carry their syslog
//! priority when the journal reads stderr (`JOURNAL_STREAM`), and the daemon speaks the
//! notify protocol (`READY=1` once it answers, `WATCHDOG=1` while it runs, `STOPPING=1` at
//! SIGTERM) to `$NOTIFY_SOCKET`, a path or an abstract name.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::io::Read;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serve_support::*;

/// A config with the TCP feed and HTTP on free ports, no retention policy (a warning) and a rules folder
/// holding `rule` in `r.rules`, started even when that does not load; returns it and the port.
fn config(dir: &Path, rule: &str) -> (PathBuf, u16) {
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    std::fs::write(rules.join("r.rules"), rule).unwrap();
    let (tcp, http) = (free_port(), free_port());
    let cfg = format!(
        "[store]\npath = \"{}\"\n[ingest]\ntcp_bind = \"127.0.0.1:{tcp}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[rules]\ndir = \"{}\"\nallow_no_rules = true\n",
        dir.join("db").display(),
        rules.display()
    );
    let path = dir.join("roadctx.toml");
    std::fs::write(&path, cfg).unwrap();
    (path, http)
}

const GOOD_RULE: &str =
    "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n";
const BAD_RULE: &str = "rule broken {\n  match o: object\n  when o.sped < 1 m/s\n  emit broken { object: o.object }\n}\n";

fn serve(cfg: &Path, env: &[(&str, &str)]) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_roadctx"));
    cmd.args(["serve", "--config"])
        .arg(cfg)
        .env_remove("RUST_LOG")
        .env_remove("JOURNAL_STREAM")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("WATCHDOG_PID")
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.spawn().unwrap()
}

/// Starts the daemon on a refused rule set, waits for `/health`, stops it; its stderr.
fn stderr_of_a_refused_start(env: &[(&str, &str)]) -> String {
    let dir = tempdir("serve-journal");
    let (cfg, http) = config(&dir, BAD_RULE);
    let mut child = serve(&cfg, env);
    assert!(wait_until(20, || get(http, "/health").is_some()));
    stop(&mut child);
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    stderr
}

#[test]
fn under_journald_each_line_starts_with_its_priority() {
    let stderr = stderr_of_a_refused_start(&[("JOURNAL_STREAM", "1:1")]);
    // the refused rule set is an error (its diagnostic lines too), the missing retention a
    // warning, the start an info line
    let refused = stderr
        .lines()
        .find(|l| l.contains("`sped`"))
        .unwrap_or_else(|| panic!("no line names the unknown field:\n{stderr}"));
    assert!(refused.starts_with("<3>"), "{refused}\n{stderr}");
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("<4>WARN roadctx serve: store `")
                && l.contains("no retention policy")),
        "{stderr}"
    );
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("<6>INFO roadctx serve: shutting down")),
        "{stderr}"
    );
    for line in stderr.lines() {
        let p = line.strip_prefix('<').and_then(|l| l.split_once('>'));
        assert!(
            p.is_some_and(|(n, _)| ["3", "4", "6", "7"].contains(&n)),
            "a line without its priority: `{line}`\n{stderr}"
        );
    }
}

#[test]
fn outside_journald_lines_are_level_and_message() {
    let stderr = stderr_of_a_refused_start(&[]);
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("WARN roadctx serve: store `")
                && l.contains("no retention policy")),
        "{stderr}"
    );
    assert!(stderr.lines().any(|l| l.starts_with("ERROR ")), "{stderr}");
    assert!(!stderr.lines().any(|l| l.starts_with('<')), "{stderr}");
    // RUST_LOG filters: `error` keeps the refused set and drops the warning
    let quiet = stderr_of_a_refused_start(&[("RUST_LOG", "error")]);
    assert!(quiet.lines().any(|l| l.starts_with("ERROR ")), "{quiet}");
    assert!(!quiet.contains("WARN"), "{quiet}");
}

/// The next datagram on `sock`, or `None` after 10 s.
fn next_state(sock: &UnixDatagram) -> Option<String> {
    let mut buf = [0u8; 512];
    let n = sock.recv(&mut buf).ok()?;
    Some(String::from_utf8_lossy(&buf[..n]).into_owned())
}

#[test]
fn tells_systemd_ready_watchdog_and_stopping() {
    let dir = tempdir("serve-notify");
    let (cfg, http) = config(&dir, GOOD_RULE);
    let path = dir.join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut child = serve(
        &cfg,
        &[
            ("NOTIFY_SOCKET", path.to_str().unwrap()),
            ("WATCHDOG_USEC", "200000"),
        ],
    );
    let first = next_state(&sock);
    assert_eq!(first.as_deref(), Some("READY=1"));
    // ready means listening with the rule set loaded
    let (status, body) = get(http, "/health").expect("http answers once ready");
    assert_eq!(status, 200, "{body}");
    assert!(body.contains("\"rules_loaded\":1"), "{body}");
    for _ in 0..5 {
        assert_eq!(next_state(&sock).as_deref(), Some("WATCHDOG=1"));
    }
    Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    let mut after: Vec<String> = Vec::new();
    while let Some(s) = next_state(&sock) {
        let done = s == "STOPPING=1";
        after.push(s);
        if done {
            break;
        }
    }
    assert_eq!(
        after.last().map(String::as_str),
        Some("STOPPING=1"),
        "{after:?}"
    );
    assert!(child.wait().unwrap().success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_abstract_notify_socket_is_reached_and_a_foreign_watchdog_ignored() {
    use std::os::linux::net::SocketAddrExt;
    use std::os::unix::net::SocketAddr;
    let dir = tempdir("serve-notify-abstract");
    let (cfg, _http) = config(&dir, GOOD_RULE);
    let name = format!("roadctx-test-notify-{}", std::process::id());
    let sock = UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(&name).unwrap()).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    // a watchdog meant for another process (WATCHDOG_PID) is not fed
    let mut child = serve(
        &cfg,
        &[
            ("NOTIFY_SOCKET", &format!("@{name}")),
            ("WATCHDOG_USEC", "200000"),
            ("WATCHDOG_PID", "1"),
        ],
    );
    assert_eq!(next_state(&sock).as_deref(), Some("READY=1"));
    // nothing until the stop: the first datagram after SIGTERM is STOPPING=1
    std::thread::sleep(Duration::from_millis(500));
    stop(&mut child);
    assert_eq!(next_state(&sock).as_deref(), Some("STOPPING=1"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_libraries_log_records_come_through() {
    // sled logs through the `log` crate: its records reach the same stderr, named
    let stderr = stderr_of_a_refused_start(&[("RUST_LOG", "info,sled=debug")]);
    assert!(
        stderr.lines().any(|l| l.starts_with("DEBUG sled::")),
        "{stderr}"
    );
    assert!(
        !stderr.lines().any(|l| l.starts_with("DEBUG roadctx")),
        "{stderr}"
    );
}
