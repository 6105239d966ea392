//! Files named by outside input (rule files, includes, `site` files, `frames` fixtures) are
//! read safely: a FIFO, a device or a directory is refused at once instead of hanging or
//! filling memory, symbolic links may not lead out of the rules directory, and no diagnostic
//! shows the text of a file that is not a rule file.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What a secret file outside the rules holds; no output may show it.
const SECRET: &str = "SECRET-FIRST-LINE-4242 token=hunter2";

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-reads-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("rules")).unwrap();
    std::fs::create_dir_all(d.join("outside")).unwrap();
    std::fs::write(d.join("outside/secret.rules"), format!("{SECRET}\n")).unwrap();
    std::fs::write(d.join("rules/secret.txt"), format!("{SECRET}\n")).unwrap();
    d
}

fn mkfifo(p: &Path) {
    let st = Command::new("mkfifo")
        .arg(p)
        .status()
        .expect("mkfifo (coreutils) must be installed");
    assert!(st.success(), "mkfifo {}", p.display());
}

/// Runs roadctx with `args`; kills it after 60 s and fails the test when it had not ended
/// by then (a FIFO read waits for ever, `/dev/zero` fills memory). Exit code and output.
fn roadctx(args: &[&str]) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("`roadctx {}` had not ended after 60 s", args.join(" "));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code(), text)
}

/// Asserts the command failed with messages naming `names` and holding `wants`, and showed
/// no secret (`check` runs with `--error-format json`, whose lines are not wrapped).
fn assert_refused(args: &[&str], names: &str, wants: &[&str]) {
    let (code, text) = roadctx(args);
    assert_eq!(code, Some(1), "`roadctx {}`: {text}", args.join(" "));
    assert!(!text.contains("panicked"), "{text}");
    assert!(
        text.contains(names),
        "the message must name `{names}`: {text}"
    );
    for w in wants {
        assert!(text.contains(w), "missing `{w}`: {text}");
    }
    assert!(
        !text.contains("SECRET-FIRST-LINE"),
        "a secret was shown: {text}"
    );
}

#[test]
fn rule_files_that_are_devices_fifos_or_links_out_are_refused_at_once() {
    let d = scratch("check");
    let rules = d.join("rules");
    symlink("/dev/zero", rules.join("zero.rules")).unwrap();
    mkfifo(&rules.join("fifo.rules"));
    symlink(d.join("outside/secret.rules"), rules.join("escape.rules")).unwrap();
    symlink(rules.join("secret.txt"), rules.join("disguised.rules")).unwrap();
    let dir = rules.display().to_string();
    // the folder: every bad file named, none read
    for (name, want) in [
        ("zero.rules", "leads outside the rules directory"),
        ("fifo.rules", "is a FIFO, not a regular file"),
        ("escape.rules", "leads outside the rules directory"),
        (
            "disguised.rules",
            "links to a file that is not a `.rules` file",
        ),
    ] {
        assert_refused(&["check", "--error-format", "json", &dir], name, &[want]);
    }
    // each named on its own, and the device itself
    let fifo = rules.join("fifo.rules").display().to_string();
    assert_refused(
        &["check", "--error-format", "json", &fifo],
        "fifo.rules",
        &["is a FIFO"],
    );
    let zero = rules.join("zero.rules").display().to_string();
    assert_refused(
        &["check", "--error-format", "json", &zero],
        "zero.rules",
        &["leads outside"],
    );
    assert_refused(
        &["check", "/dev/zero"],
        "/dev/zero",
        &["is a character device"],
    );
    assert_refused(&["fmt", &fifo], "fifo.rules", &["is a FIFO"]);
    // through a linked folder, a missing file is missing, not outside
    symlink(&rules, d.join("linked")).unwrap();
    let missing = d.join("linked/missing.rules").display().to_string();
    let (code, text) = roadctx(&["check", "--error-format", "json", &missing]);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("cannot read") && text.contains("No such file"),
        "{text}"
    );
    // sensor files too
    let nmea = rules.join("gps.nmea");
    mkfifo(&nmea);
    let nmea = nmea.display().to_string();
    assert_refused(
        &["inspect", &nmea],
        "gps.nmea",
        &["is a FIFO, not a regular file"],
    );
    assert_refused(
        &["inspect", "/dev/zero"],
        "/dev/zero",
        &["is a character device"],
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn includes_are_confined_after_resolving_links_and_show_no_other_file() {
    let d = scratch("include");
    let rules = d.join("rules");
    symlink(d.join("outside/secret.rules"), rules.join("shared.rules")).unwrap();
    symlink("/dev/zero", rules.join("zero.rules")).unwrap();
    mkfifo(&rules.join("fifo.rules"));
    for (include, want) in [
        ("shared.rules", "leads outside the rules directory"),
        ("zero.rules", "leads outside the rules directory"),
        ("fifo.rules", "is a FIFO, not a regular file"),
        ("secret.txt", "is not a `.rules` file"),
    ] {
        let main = rules.join("main.rules");
        std::fs::write(
            &main,
            format!("include \"{include}\"\nrule r {{ when true }}\n"),
        )
        .unwrap();
        let main = main.display().to_string();
        assert_refused(
            &["check", "--error-format", "json", &main],
            include,
            &[want],
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn site_files_outside_the_rules_or_not_regular_are_refused() {
    let d = scratch("site");
    let rules = d.join("rules");
    symlink("/dev/zero", rules.join("zero.geojson")).unwrap();
    mkfifo(&rules.join("fifo.geojson"));
    symlink(d.join("outside/secret.rules"), rules.join("escape.geojson")).unwrap();
    for (site, want) in [
        ("/etc/passwd", "is outside the rules directory"),
        ("/dev/zero", "is outside the rules directory"),
        ("zero.geojson", "is outside the rules directory"),
        ("escape.geojson", "is outside the rules directory"),
        ("../outside/secret.rules", "is outside the rules directory"),
        ("fifo.geojson", "is a FIFO, not a regular file"),
    ] {
        let main = rules.join("main.rules");
        std::fs::write(
            &main,
            format!("site \"{site}\"\nrule r {{ when true }}\ntest \"t\" {{ expect fired r }}\n"),
        )
        .unwrap();
        let dir = rules.display().to_string();
        assert_refused(&["test", &dir], site, &["E0133", want]);
        assert_refused(
            &["check", "--error-format", "json", &dir],
            site,
            &["E0133", want],
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_fifo_as_frames_fixture_is_refused() {
    let d = scratch("fixture");
    let rules = d.join("rules");
    mkfifo(&rules.join("frames.jsonl"));
    std::fs::write(
        rules.join("main.rules"),
        "rule r { when true }\ntest \"t\" {\n  frames \"frames.jsonl\"\n  expect fired r\n}\n",
    )
    .unwrap();
    let dir = rules.display().to_string();
    assert_refused(
        &["test", &dir],
        "frames.jsonl",
        &["is a FIFO, not a regular file"],
    );
    let _ = std::fs::remove_dir_all(&d);
}
