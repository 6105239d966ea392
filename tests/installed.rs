//! An installed `roadctx` away from the repository: the binary linked or copied into a temporary folder
//! and run with an empty folder as its working directory checks and tests the standard rules
//! built into it, runs the demo end to end on them, and writes nothing it was not asked to.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The built binary linked or copied into `dir/bin`, and an empty working folder `dir/work`.
fn installed(name: &str) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("roadctx-installed-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bin = dir.join("bin");
    let work = dir.join("work");
    std::fs::create_dir_all(&bin).unwrap();
    std::fs::create_dir_all(&work).unwrap();
    let exe = bin.join("roadctx");
    // a hard link opens no file for writing; a copy (another file system) does, and a
    // child forked meanwhile by a test on another thread keeps it open: the exec then
    // fails with "text file busy" until that child has exec'd, so `run_in` tries again
    if std::fs::hard_link(env!("CARGO_BIN_EXE_roadctx"), &exe).is_err() {
        std::fs::copy(env!("CARGO_BIN_EXE_roadctx"), &exe).unwrap();
    }
    (exe, work)
}

fn run_in(exe: &Path, cwd: &Path, args: &[&str]) -> Output {
    let mut tries = 0;
    loop {
        match Command::new(exe)
            .args(args)
            .current_dir(cwd)
            .env_remove("CARGO_MANIFEST_DIR")
            .output()
        {
            Err(e) if e.kind() == std::io::ErrorKind::ExecutableFileBusy && tries < 100 => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            r => return r.unwrap(),
        }
    }
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Every `*.rules` file under `dir`.
fn rule_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| match p.is_dir() {
            true => rule_files(&p),
            false => usize::from(p.extension().is_some_and(|x| x == "rules")),
        })
        .sum()
}

#[test]
fn check_and_test_use_the_built_in_standard_rules_in_an_empty_folder() {
    let (exe, work) = installed("check");
    let out = run_in(&exe, &work, &["check"]);
    let (_, err) = text(&out);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("no `rules` folder here: using the standard rules built into roadctx"),
        "{err}"
    );
    let want = rule_files(&Path::new(ROOT).join("rules"));
    assert!(
        err.contains(&format!("checked {want} files: 0 errors")),
        "every rule file of the repository's `rules/` is built in: {err}"
    );

    let out = run_in(&exe, &work, &["test"]);
    let (built_in, err) = text(&out);
    assert!(out.status.success(), "{built_in}\n{err}");
    let repo = run_in(&exe, Path::new(ROOT), &["test", "rules"]);
    let (from_repo, _) = text(&repo);
    let last = |s: &str| s.lines().last().unwrap_or_default().to_string();
    assert!(last(&built_in).ends_with(" passed, 0 failed"), "{built_in}");
    assert_eq!(
        last(&built_in),
        last(&from_repo),
        "the built-in rules run the same test cases as the repository's, fixtures included"
    );
    assert!(
        entries(&work).is_empty(),
        "nothing written: {:?}",
        entries(&work)
    );
    let _ = std::fs::remove_dir_all(work.parent().unwrap());
}

#[test]
fn replay_and_explain_need_a_store_they_are_given() {
    let (exe, work) = installed("db");
    let fixture = format!("{ROOT}/rules/fixtures/lane_change.jsonl");
    let rules = format!("{ROOT}/rules/lane_crossing.rules");
    let out = run_in(&exe, &work, &["replay", "--rules", &rules, &fixture]);
    let (_, err) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("`--db DIR`") && err.contains("`--no-store`"),
        "{err}"
    );
    let out = run_in(&exe, &work, &["explain", "--db", "nowhere", "--event", "x"]);
    let (_, err) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("no store at `nowhere`"), "{err}");
    let out = run_in(&exe, &work, &["explain", "--event", "x"]);
    assert_eq!(out.status.code(), Some(2), "`--db` is required");
    assert!(
        entries(&work).is_empty(),
        "nothing written: {:?}",
        entries(&work)
    );

    // `--no-store` evaluates and writes only the events file it is asked for
    let out = run_in(
        &exe,
        &work,
        &[
            "replay",
            "--no-store",
            "--rules",
            &rules,
            "--events",
            "ev.jsonl",
            &fixture,
        ],
    );
    let (_, err) = text(&out);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("2400 records in 400 frames (0 rejected)"),
        "{err}"
    );
    assert_eq!(entries(&work), ["ev.jsonl"]);
    let ev = std::fs::read_to_string(work.join("ev.jsonl")).unwrap();
    let starts: Vec<serde_json::Value> = ev
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|e| e["status"] == "start")
        .collect();
    assert_eq!(starts.len(), 1, "{ev}");
    assert_eq!(starts[0]["objects"][0], "lc-1");

    // `--events -` is stdout (no file named `-`); without `--events` the run says the
    // events were only counted
    std::fs::remove_file(work.join("ev.jsonl")).unwrap();
    let out = run_in(
        &exe,
        &work,
        &[
            "replay",
            "--no-store",
            "--rules",
            &rules,
            "--events",
            "-",
            &fixture,
        ],
    );
    let (stdout, err) = text(&out);
    assert!(out.status.success(), "{err}");
    assert_eq!(stdout, ev, "{err}");
    assert!(entries(&work).is_empty(), "{:?}", entries(&work));
    let out = run_in(
        &exe,
        &work,
        &["replay", "--no-store", "--rules", &rules, &fixture],
    );
    let (stdout, err) = text(&out);
    assert!(out.status.success(), "{err}");
    assert!(stdout.is_empty(), "{stdout}");
    assert!(err.contains("counted, not kept"), "{err}");
    let _ = std::fs::remove_dir_all(work.parent().unwrap());
}

#[test]
fn the_demo_runs_end_to_end_in_an_empty_folder() {
    let (exe, work) = installed("demo");
    let out = run_in(&exe, &work, &["demo", "--frames", "24", "--scale", "0.25"]);
    let (stdout, err) = text(&out);
    assert!(out.status.success(), "{stdout}\n{err}");
    assert!(
        err.contains(
            "using the standard rules built into roadctx (written to `roadctx-demo/rules`)"
        ),
        "{err}"
    );
    assert!(stdout.contains("roadctx demo: 24 frames"), "{stdout}");
    assert!(
        stdout.contains("rules:            roadctx-demo/rules"),
        "{stdout}"
    );
    let demo = work.join("roadctx-demo");
    assert_eq!(entries(&work), ["roadctx-demo"]);
    assert_eq!(
        rule_files(&demo.join("rules")),
        rule_files(&Path::new(ROOT).join("rules"))
    );
    assert!(demo.join("scene/scene.json").is_file());
    assert_eq!(entries(&demo.join("annotated")).len(), 24);
    // the store it made answers a query
    let out = run_in(
        &exe,
        &work,
        &[
            "query",
            "--db",
            "roadctx-demo/store",
            "--limit",
            "1",
            "--format",
            "json",
        ],
    );
    let (q, err) = text(&out);
    assert!(out.status.success(), "{err}");
    assert_eq!(q.lines().count(), 1, "{q}");
    let rec: serde_json::Value = serde_json::from_str(q.trim()).unwrap();
    assert_eq!(rec["source"], "rsu-demo", "{q}");
    let _ = std::fs::remove_dir_all(work.parent().unwrap());
}
