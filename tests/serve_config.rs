//! What `roadctx serve` refuses to start with, and what `/health` calls degraded, from the
//! outside (the binary, its exit status and messages, its HTTP endpoint).
//!
//! - `check_config_refuses_unsafe_or_unusable_settings`: `--check-config` refuses secrets
//!   others can read, inline passwords, clear-text remote brokers, half credentials, absurd
//!   limits, a shared port, a store path that is a file, missing files and folders.
//! - `the_daemon_needs_rules_and_health_says_what_is_missing`: no rules folder, or one
//!   without rules, stops the start unless allowed; `/health` is degraded with its reasons
//!   while no rule is loaded or the broker is away, and `ok` once both are there.
#![cfg(feature = "serve")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod serve_support;

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use serve_support::{broker_on, free_port, get, tempdir, wait_until};

/// Runs `roadctx serve ARGS --config CFG` to its end: exit status and stderr. A daemon still
/// running after 30 s (it started where it should have refused) is killed: status `None`.
fn serve(args: &[&str], cfg: &Path) -> (Option<i32>, String) {
    let log = cfg.with_extension("log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .arg("serve")
        .args(args)
        .arg("--config")
        .arg(cfg)
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let ended = wait_until(30, || child.try_wait().unwrap().is_some());
    if !ended {
        let _ = child.kill();
    }
    let code = child.wait().unwrap().code().filter(|_| ended);
    (code, std::fs::read_to_string(&log).unwrap_or_default())
}

/// `--check-config` on `text`: exit status and stderr.
fn check(dir: &Path, text: &str) -> (Option<i32>, String) {
    let cfg = dir.join("roadctx.toml");
    std::fs::write(&cfg, text).unwrap();
    serve(&["--check-config"], &cfg)
}

#[test]
fn check_config_refuses_unsafe_or_unusable_settings() {
    let dir = tempdir("serve-check");
    let store = format!("[store]\npath = \"{}\"\n", dir.join("db").display());
    let secret = dir.join("mqtt-password");
    std::fs::write(&secret, "s3cret\n").unwrap();
    let with_secret = format!(
        "{store}[mqtt]\nusername = \"rsu\"\npassword_file = \"{}\"\n",
        secret.display()
    );
    // a password file others can read
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o644)).unwrap();
    let (code, err) = check(&dir, &with_secret);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("`mqtt.password_file`"), "{err}");
    assert!(err.contains("mode 0600 or 0400"), "{err}");
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (code, err) = check(&dir, &with_secret);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("is valid"), "{err}");
    // each of these is refused, naming its field
    let file_store = dir.join("a-file");
    std::fs::write(&file_store, "x").unwrap();
    let cases = [
        (
            format!(
                "{store}[mqtt]\nusername = \"rsu\"\npassword_file = \"{}\"\n",
                dir.join("nope").display()
            ),
            "mqtt.password_file",
        ),
        (
            format!("{store}[mqtt]\nusername = \"rsu\"\npassword = \"s3cret\"\n"),
            "mqtt.password",
        ),
        (format!("{store}[mqtt]\nusername = \"rsu\"\n"), "mqtt.username"),
        (
            format!("{store}[mqtt]\nhost = \"10.0.0.7\"\nallow_remote = true\n"),
            "mqtt.host",
        ),
        (
            format!("{store}[ingest]\nmax_connections = 0\n"),
            "ingest.max_connections",
        ),
        (
            "[store]\nbatch_wait_ms = 18446744073709551615\n".to_string(),
            "store.batch_wait_ms",
        ),
        (
            format!("{store}[ingest]\ntcp_bind = \"127.0.0.1:7900\"\n[http]\nbind = \"127.0.0.1:7900\"\n"),
            "http.bind",
        ),
        (
            format!("[store]\npath = \"{}\"\n", file_store.display()),
            "store.path",
        ),
        (
            format!(
                "{store}[rules]\ndir = \"{}\"\n",
                dir.join("no-rules").display()
            ),
            "rules.dir",
        ),
    ];
    for (text, field) in &cases {
        let (code, err) = check(&dir, text);
        assert_eq!(code, Some(1), "{text}: {err}");
        assert!(err.contains(&format!("`{field}`")), "{text}: {err}");
        assert!(!err.contains("s3cret"), "a password in a message: {err}");
    }
    // what allows them
    for text in [
        format!("{store}[mqtt]\nusername = \"rsu\"\npassword = \"s3cret\"\nallow_inline_password = true\n"),
        format!("{store}[mqtt]\nhost = \"10.0.0.7\"\nallow_remote = true\nallow_insecure = true\n"),
    ] {
        let (code, err) = check(&dir, &text);
        assert_eq!(code, Some(0), "{text}: {err}");
    }
    // the shipped sample passes the checks that do not depend on this machine's folders
    let sample =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/roadctx.toml"))
            .unwrap();
    let rules = dir.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    let sample = sample
        .replace(
            "/var/lib/roadctx/store",
            &dir.join("db").display().to_string(),
        )
        .replace("/etc/roadctx/rules", &rules.display().to_string());
    let (code, err) = check(&dir, &sample);
    assert_eq!(code, Some(0), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The daemon, killed when dropped.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `/health` as JSON, with its HTTP status.
fn health(port: u16) -> Option<(u16, serde_json::Value)> {
    let (status, body) = get(port, "/health")?;
    Some((status, serde_json::from_str(&body).ok()?))
}

fn reasons(v: &serde_json::Value) -> Vec<String> {
    v["reasons"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|r| r.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn the_daemon_needs_rules_and_health_says_what_is_missing() {
    let dir = tempdir("serve-norules");
    let rules = dir.join("rules");
    let (http, mqtt_port) = (free_port(), free_port());
    let cfg = dir.join("roadctx.toml");
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\n[ingest]\ntcp_bind = \"127.0.0.1:{}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {mqtt_port}\nclient_id = \"rsu-norules\"\nevents_topic = \"rsu/n/events\"\nstatus_topic = \"rsu/n/status\"\n[rules]\ndir = \"{}\"\nreload_poll_ms = 100\n",
            dir.join("db").display(),
            free_port(),
            rules.display()
        ),
    )
    .unwrap();
    // no rules folder: an error at start
    let (code, err) = serve(&[], &cfg);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("does not exist"), "{err}");
    // a folder without rules: refused unless allowed
    std::fs::create_dir_all(&rules).unwrap();
    let (code, err) = serve(&[], &cfg);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("no rule loaded"), "{err}");
    assert!(err.contains("allow_no_rules"), "{err}");
    // allowed: it runs, degraded, and says why (no rules, no broker)
    let _daemon = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(["serve", "--allow-no-rules", "--config"])
        .arg(&cfg)
        .stderr(Stdio::null())
        .spawn()
        .map(Guard)
        .unwrap();
    assert!(wait_until(30, || health(http).is_some()), "no /health");
    let (status, body) = health(http).unwrap();
    assert_eq!(status, 503, "{body}");
    assert_eq!(body["status"], "degraded", "{body}");
    let why = reasons(&body);
    assert!(why.iter().any(|r| r.contains("no rules loaded")), "{body}");
    assert!(
        why.iter().any(|r| r.contains("mqtt: not connected")),
        "{body}"
    );
    // a rule arrives: only the broker is missing
    std::fs::write(
        rules.join("slow.rules"),
        "rule slow {\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
    )
    .unwrap();
    assert!(
        wait_until(20, || health(http).is_some_and(|(_, b)| b["rules_loaded"]
            == 1
            && reasons(&b).len() == 1)),
        "{:?}",
        health(http)
    );
    // the broker comes: healthy
    let _broker = broker_on(&dir, mqtt_port, "");
    assert!(
        wait_until(30, || health(http)
            .is_some_and(|(s, b)| s == 200 && b["status"] == "ok")),
        "{:?}",
        health(http)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
