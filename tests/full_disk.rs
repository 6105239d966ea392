//! A full disk: `roadctx ingest` stops with a clean error naming the store and the OS error,
//! a non-zero exit and no panic; the store reopens with every record acknowledged before the
//! failure, and a second ingest of the same file completes it without duplicates.
//!
//! Two ways to fill the disk: a file-size limit (`ulimit -f` with SIGXFSZ ignored, so the
//! write fails with EFBIG instead of killing the process; needs no privileges), and a 2 MiB
//! tmpfs (needs root and `mount`; it fails without one).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const BIN: &str = env!("CARGO_BIN_EXE_roadctx");

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("roadctx-fulldisk-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// 20,000 records (~5 MiB): far more than the 1 MiB limit and the 2 MiB tmpfs hold.
fn workload() -> String {
    let mut s = String::new();
    for f in 0..1000u32 {
        for o in 0..20u32 {
            s.push_str(&format!(
                r#"{{"ts":"2026-01-15T08:{:02}:{:02}.{:03}Z","object":"veh-{o}","class":"car","lat":{:.6},"lon":11.575500,"speed_mps":{}.5,"source":"rsu-fd","note":"padding to make the line a realistic size"}}"#,
                f / 600,
                f / 10 % 60,
                f % 10 * 100,
                48.1 + o as f64 * 1e-4,
                o % 30,
            ));
            s.push('\n');
        }
    }
    s
}

/// Runs an ingest through `sh -c PREFIX exec roadctx ingest --acks ...`; returns the exit
/// code, the last acknowledged count and stderr.
fn ingest(prefix: &str, db: &Path, file: &Path) -> (Option<i32>, u64, String) {
    let script = format!("{prefix} exec \"$0\" ingest --acks --batch 500 --db \"$1\" \"$2\"",);
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg(BIN)
        .arg(db)
        .arg(file)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // a watchdog: a hang on a full disk (sled waiting forever on its drop-time flush) fails
    // the test instead of blocking it
    let pid = child.id().to_string();
    let (done, watch) = std::sync::mpsc::channel::<()>();
    let dog = std::thread::spawn(move || {
        if watch
            .recv_timeout(std::time::Duration::from_secs(120))
            .is_err()
        {
            let _ = Command::new("kill").args(["-KILL", &pid]).status();
        }
    });
    let mut acked = 0;
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        if let Some(n) = line.unwrap().strip_prefix("accepted ") {
            acked = n.parse().unwrap();
        }
    }
    let out = child.wait_with_output().unwrap();
    let _ = done.send(());
    dog.join().unwrap();
    assert!(
        out.status.code().is_some(),
        "ingest hung on a full disk and was killed after 120 s"
    );
    (
        out.status.code(),
        acked,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The store's records, in order, as `roadctx query` returns them.
fn stored(db: &Path) -> Vec<String> {
    let out = Command::new(BIN)
        .args(["query", "--format", "json", "--db"])
        .arg(db)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "store does not reopen after the full disk: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}

/// The checks shared by both ways of filling the disk; `os_error` is the expected OS text.
fn fails_cleanly_and_keeps_what_was_acknowledged(
    dir: &Path,
    db: &Path,
    prefix: &str,
    os_error: &str,
    after: impl FnOnce(),
) {
    let input = workload();
    let file = dir.join("records.jsonl");
    std::fs::write(&file, &input).unwrap();
    let all: Vec<&str> = input.lines().collect();

    let (code, acked, err) = ingest(prefix, db, &file);
    assert!(!err.contains("panicked"), "a panic on a full disk: {err}");
    assert_eq!(code, Some(1), "exit code on a full disk; stderr: {err}");
    assert!(
        err.contains(&format!("`{}`", db.display())),
        "the error does not name the store: {err}"
    );
    assert!(
        err.contains(os_error),
        "the error does not say `{os_error}`: {err}"
    );
    assert!(
        acked > 0,
        "nothing was acknowledged before the disk was full: {err}"
    );
    assert!(
        (acked as usize) < all.len(),
        "everything fitted; the limit is too large for this test"
    );
    after();

    let got = stored(db);
    let set: BTreeSet<&str> = got.iter().map(String::as_str).collect();
    assert_eq!(
        set.len(),
        got.len(),
        "duplicated records after the full disk"
    );
    let lost = all[..acked as usize]
        .iter()
        .filter(|l| !set.contains(**l))
        .count();
    assert_eq!(lost, 0, "{lost} of {acked} acknowledged records lost");
    let everything: BTreeSet<&str> = all.iter().copied().collect();
    assert!(
        set.is_subset(&everything),
        "the store holds records that were never ingested"
    );

    // the store is healthy: the same file again completes it, the first part as duplicates
    let (code, _, err) = ingest("", db, &file);
    assert_eq!(code, Some(0), "second ingest: {err}");
    assert!(
        err.contains(&format!("{} already stored", got.len())),
        "second ingest summary: {err}"
    );
    let again = stored(db);
    let again_set: BTreeSet<&str> = again.iter().map(String::as_str).collect();
    assert_eq!(again.len(), all.len(), "records after the second ingest");
    assert_eq!(again_set, everything, "store after the second ingest");
}

#[test]
fn file_size_limit_gives_a_clean_error_and_keeps_acknowledged_records() {
    let dir = scratch("rlimit");
    let db = dir.join("db");
    // 1 MiB per file (`ulimit -f` counts 512-byte blocks); SIGXFSZ ignored, inherited by exec
    fails_cleanly_and_keeps_what_was_acknowledged(
        &dir,
        &db,
        "trap '' XFSZ; ulimit -f 2048 &&",
        "file too large",
        || {},
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Unmounts on drop, so a failing assertion does not leave a mount behind.
struct Mount(PathBuf);

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn full_tmpfs_gives_a_clean_error_and_keeps_acknowledged_records() {
    let dir = scratch("tmpfs");
    let mnt = dir.join("mnt");
    std::fs::create_dir_all(&mnt).unwrap();
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
        .arg(&mnt)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    // the test must run to mean anything: without a tmpfs it fails, never skips
    assert!(ok, "cannot mount a tmpfs (the test needs root and `mount`)");
    let guard = Mount(mnt.clone());
    let db = mnt.join("db");
    fails_cleanly_and_keeps_what_was_acknowledged(&dir, &db, "", "no space left on device", || {
        // make room again, as an operator would, before reopening
        let grown = Command::new("mount")
            .args(["-o", "remount,size=64m"])
            .arg(&mnt)
            .status()
            .unwrap();
        assert!(grown.success(), "tmpfs remount failed");
    });
    drop(guard);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The daemon on a full disk (file-size limit): the batch that does not fit is not
/// acknowledged, `/health` turns 503 with the OS error, SIGTERM still ends the process, and
/// on restart with room the broker delivers every unacknowledged message again: every
/// published record is stored exactly once.
#[cfg(feature = "serve")]
#[test]
fn serve_on_a_full_disk_keeps_unstored_messages_at_the_broker() {
    #[path = "serve_support/mod.rs"]
    mod serve_support;
    use rumqttc::QoS;
    use serve_support::{broker, free_port, get, metric, publisher, wait_until};

    let dir = scratch("serve");
    let broker = broker(&dir);
    let http = free_port();
    let db = dir.join("db");
    let cfg = format!(
        "[store]\npath = \"{}\"\nbatch_max = 200\nbatch_wait_ms = 20\n[ingest]\ntcp_bind = \"127.0.0.1:{}\"\n[http]\nbind = \"127.0.0.1:{http}\"\n[mqtt]\nport = {}\nclient_id = \"rsu-fulldisk\"\nrecords_topic = \"rsu/fd/records\"\nevents_topic = \"rsu/fd/events\"\nstatus_topic = \"rsu/fd/status\"\n",
        db.display(),
        free_port(),
        broker.port
    );
    let cfg_path = dir.join("roadctx.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let log = dir.join("serve.log");
    /// Kills the daemon if the test fails before it stops it.
    struct Guard(std::process::Child);
    impl Drop for Guard {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let serve = |prefix: &str| {
        Command::new("sh")
            .arg("-c")
            .arg(format!(
                "{prefix} exec \"$0\" serve --config \"$1\" 2>>\"$2\""
            ))
            .arg(BIN)
            .arg(&cfg_path)
            .arg(&log)
            .spawn()
            .map(Guard)
            .unwrap()
    };
    let mut child = serve("trap '' XFSZ; ulimit -f 2048 &&");
    assert!(wait_until(30, || metric(http, "roadctx_mqtt_connected") == Some(1.0)));
    let input = workload();
    let all: Vec<&str> = input.lines().collect();
    let pubc = publisher(broker.port, "t-fd-pub");
    let per_msg = 20;
    for chunk in all.chunks(per_msg) {
        pubc.publish("rsu/fd/records", QoS::AtLeastOnce, false, chunk.join("\n"))
            .unwrap();
    }
    assert!(
        wait_until(60, || get(http, "/health")
            .is_some_and(|(s, b)| s == 503 && b.contains("file too large"))),
        "no degraded /health after the disk filled: {:?}; log: {}",
        get(http, "/health"),
        std::fs::read_to_string(&log).unwrap_or_default()
    );
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains(&format!("cannot write to store `{}`", db.display())),
        "log does not name the store: {text}"
    );
    assert!(!text.contains("panicked"), "a panic: {text}");
    let before = metric(http, "roadctx_records_accepted_total").unwrap();
    assert!(
        before > 0.0 && (before as usize) < all.len(),
        "accepted {before}"
    );
    Command::new("kill")
        .arg("-TERM")
        .arg(child.0.id().to_string())
        .status()
        .unwrap();
    // the process ends (a failed sled write used to hang the exit forever)
    let exited = wait_until(30, || child.0.try_wait().unwrap().is_some());
    assert!(
        exited,
        "the daemon did not exit after SIGTERM on a full disk"
    );
    let status = child.0.try_wait().unwrap().unwrap();
    eprintln!(
        "full disk: {before} of {} records accepted before the failure; exit after SIGTERM: {status}",
        all.len()
    );
    assert!(
        !status.success(),
        "exit 0 after a failed store; log: {text}"
    );

    // room again: the broker delivers what was never acknowledged
    let mut child = serve("");
    let done = wait_until(90, || {
        metric(http, "roadctx_store_records").is_some_and(|n| n as usize >= all.len())
    });
    Command::new("kill")
        .arg("-TERM")
        .arg(child.0.id().to_string())
        .status()
        .unwrap();
    assert!(child.0.wait().unwrap().success());
    let got = stored(&db);
    let set: BTreeSet<&str> = got.iter().map(String::as_str).collect();
    let everything: BTreeSet<&str> = all.iter().copied().collect();
    assert_eq!(got.len(), set.len(), "duplicated records");
    assert_eq!(
        set.len(),
        everything.len(),
        "records stored after the restart (store counter reached the total: {done})"
    );
    assert_eq!(set, everything);
    let _ = std::fs::remove_dir_all(&dir);
}
