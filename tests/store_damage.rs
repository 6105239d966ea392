//! A store damaged on disk beyond a kill, from the outside: a flipped byte inside a block, a
//! segment cut mid-block, a deleted index. `roadctx query` and `roadctx export` skip what is
//! damaged and return the rest; `roadctx store verify` reports it and `roadctx store repair`
//! takes it out of the index (keeping its bytes) or rebuilds a lost index from the segments.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod scratch;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::Command;

fn roadctx() -> Command {
    Command::new(env!("CARGO_BIN_EXE_roadctx"))
}

fn scratch(name: &str) -> scratch::Scratch {
    let d = scratch::Scratch::new(&format!("damage-{name}"));
    d
}

/// `frames` frames of `objects` objects at 10 Hz, in time then object order (the order a
/// query returns them).
fn workload(frames: usize, objects: usize) -> String {
    let mut out = String::new();
    for f in 0..frames {
        let ms = 100 * f;
        let ts = format!(
            "2026-01-15T08:{:02}:{:02}.{:03}Z",
            ms / 60_000,
            (ms / 1000) % 60,
            ms % 1000
        );
        for o in 0..objects {
            let lat = 40.7484 + 0.00001 * (f * (o + 1)) as f64;
            let lon = -73.9846 + 0.00002 * o as f64;
            out.push_str(&format!(
                r#"{{"ts":"{ts}","frame":{f},"object":"obj-{o:05}","class":"car","lat":{lat:.8},"lon":{lon:.8},"speed_mps":{:.3},"vendor":{{"fw":"1.2"}}}}"#,
                1.5 * o as f64
            ));
            out.push('\n');
        }
    }
    out
}

fn run(cmd: &mut Command) -> (i32, String, String) {
    let o = cmd.output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

/// One block as the segment format documents it (`engine/store/segment.rs`, `block.rs`).
struct Block {
    file: PathBuf,
    offset: u64,
    len: usize,
    /// The JSON lines it holds.
    lines: Vec<String>,
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// Every block of every segment file, in file and log order, read by the documented format:
/// `RCTXSEG1`, then frames `tag · u32 len · u32 crc · u8 key len · key · block`; a block is
/// `u8 version · u32 count · table[count] (16 bytes) · entries`, an entry `i64 ts · f64 lat ·
/// f64 lon · u16 len · object · u16 len · class · u32 len · line`.
fn blocks(db: &Path) -> Vec<Block> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(db.join("segments"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "seg"))
        .collect();
    files.sort();
    let mut out = Vec::new();
    for file in files {
        let buf = std::fs::read(&file).unwrap();
        assert_eq!(&buf[..8], b"RCTXSEG1");
        let mut at = 8;
        while at + 10 <= buf.len() {
            let len = u32_at(&buf, at + 1) as usize;
            let block_at = at + 10 + buf[at + 9] as usize;
            let block = &buf[block_at..block_at + len];
            assert_eq!(block[0], 2, "block format version");
            let count = u32_at(block, 1) as usize;
            let mut e = 5 + 16 * count;
            let mut lines = Vec::new();
            for _ in 0..count {
                e += 24;
                let olen = u16::from_le_bytes([block[e], block[e + 1]]) as usize;
                e += 2 + olen;
                let clen = u16::from_le_bytes([block[e], block[e + 1]]) as usize;
                e += 2 + clen;
                let llen = u32_at(block, e) as usize;
                lines.push(String::from_utf8(block[e + 4..e + 4 + llen].to_vec()).unwrap());
                e += 4 + llen;
            }
            out.push(Block {
                file: file.clone(),
                offset: block_at as u64,
                len,
                lines,
            });
            at = block_at + len;
        }
    }
    out
}

fn ingest(name: &str, frames: usize, objects: usize) -> (PathBuf, String, scratch::Scratch) {
    let d = scratch(name);
    let input = workload(frames, objects);
    let file = d.join("in.jsonl");
    std::fs::write(&file, &input).unwrap();
    let db = d.join("db");
    let (code, _, err) = run(roadctx().args(["ingest", "--db"]).arg(&db).arg(&file));
    assert_eq!(code, 0, "{err}");
    (db, input, d)
}

fn flip_byte(path: &Path, at: u64) {
    let mut bytes = std::fs::read(path).unwrap();
    bytes[at as usize] ^= 0xFF;
    std::fs::write(path, bytes).unwrap();
}

/// The input without the lines of `lost`, in order.
fn without(input: &str, lost: &[String]) -> String {
    let lost: HashSet<&str> = lost.iter().map(String::as_str).collect();
    input
        .lines()
        .filter(|l| !lost.contains(l))
        .map(|l| format!("{l}\n"))
        .collect()
}

fn query(db: &Path, args: &[&str]) -> (i32, String, String) {
    run(roadctx().arg("query").args(args).arg("--db").arg(db))
}

#[test]
fn a_flipped_byte_skips_its_block_with_a_warning_and_every_other_record_is_returned() {
    let (db, input, d) = ingest("flip", 60, 20);
    let all = blocks(&db);
    assert!(all.len() > 4, "the workload spreads over several blocks");
    let hit = &all[all.len() / 2];
    flip_byte(&hit.file, hit.offset + hit.len as u64 / 2);
    let expected = without(&input, &hit.lines);
    let seg = hit.file.file_name().unwrap().to_str().unwrap().to_string();
    let names_it = |err: &str| {
        err.contains(&format!("`segments/{seg}` offset {}", hit.offset))
            && err.contains(&format!("{} records", hit.lines.len()))
    };

    let (code, out, err) = query(&db, &["--count"]);
    assert_eq!(code, 3, "{err}");
    assert_eq!(
        out.trim(),
        (input.lines().count() - hit.lines.len()).to_string()
    );
    assert!(names_it(&err), "{err}");

    let (code, out, err) = query(&db, &["--format", "json"]);
    assert_eq!(code, 3, "{err}");
    assert_eq!(out, expected);
    assert!(names_it(&err), "{err}");
    for format in ["table", "csv"] {
        let (code, out, err) = query(&db, &["--format", format]);
        assert_eq!(code, 3, "{err}");
        assert_eq!(
            out.lines().count(),
            expected.lines().count() + 1,
            "{format}"
        );
        assert!(names_it(&err), "{err}");
    }
    // an indexed query of an object whose records are all in other blocks is whole
    let lost: HashSet<&str> = hit.lines.iter().map(String::as_str).collect();
    let other = (0..20)
        .map(|o| format!("obj-{o:05}"))
        .find(|o| !hit.lines.iter().any(|l| l.contains(o.as_str())))
        .unwrap();
    let (code, out, err) = query(&db, &["--object", &other, "--format", "json"]);
    assert_eq!((code, err.as_str()), (0, ""));
    let want: String = input
        .lines()
        .filter(|l| l.contains(&format!("\"{other}\"")) && !lost.contains(l))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(out, want);

    let out_dir = d.join("parquet");
    let (code, _, err) = run(roadctx().args(["export", "--db"]).arg(&db).arg(&out_dir));
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains(&format!("exported {} records", expected.lines().count())),
        "{err}"
    );
    assert!(names_it(&err), "{err}");

    // replay of the store's history and `site learn` go on past it, and say so
    let rules = d.join("fast.rules");
    std::fs::write(
        &rules,
        "rule fast {\n  match o: object(vehicle)\n  when o.speed_mps > 1000 m/s\n  emit fast { object: o.object }\n}\n",
    )
    .unwrap();
    let (code, _, err) = run(roadctx()
        .args(["replay", "--rules"])
        .arg(&rules)
        .arg("--db")
        .arg(&db));
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains(&format!("replayed {} records", expected.lines().count())),
        "{err}"
    );
    assert!(names_it(&err), "{err}");
    let (_, _, err) = run(roadctx()
        .args(["site", "learn", "--db"])
        .arg(&db)
        .args(["-o"])
        .arg(d.join("learned.geojson")));
    assert!(names_it(&err), "{err}");

    // verify names it; repair takes it out of the index and keeps its bytes
    let (code, out, _) = store(&db, "verify");
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains(&format!(
            "damaged: `segments/{seg}` offset {}: damaged block ({} bytes, {} records)",
            hit.offset,
            hit.len,
            hit.lines.len()
        )),
        "{out}"
    );
    let damaged = std::fs::read(&hit.file).unwrap()[hit.offset as usize..][..hit.len].to_vec();
    let (code, out, err) = store(&db, "repair");
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        quarantined(&db)
            .iter()
            .any(|q| q.windows(damaged.len()).any(|w| w == damaged.as_slice())),
        "the damaged block's bytes are kept in quarantine/"
    );
    let (code, out, err) = query(&db, &["--format", "json"]);
    assert_eq!((code, err.as_str()), (0, ""));
    assert_eq!(out, expected);
    let (code, out, _) = store(&db, "verify");
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("clean"), "{out}");
}

fn store(db: &Path, verb: &str) -> (i32, String, String) {
    run(roadctx().args(["store", verb, "--db"]).arg(db))
}

/// The bytes of every file under `db/quarantine/`.
fn quarantined(db: &Path) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut dirs = vec![db.join("quarantine")];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else {
                out.push(std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn a_segment_cut_mid_block_is_reported_at_open_with_what_it_dropped() {
    let (db, input, _d) = ingest("torn", 30, 20);
    let all = blocks(&db);
    let last = all.last().unwrap();
    let seg = last.file.file_name().unwrap().to_str().unwrap().to_string();
    let cut = last.offset + last.len as u64 / 2;
    std::fs::OpenOptions::new()
        .write(true)
        .open(&last.file)
        .unwrap()
        .set_len(cut)
        .unwrap();
    let (code, out, err) = query(&db, &["--count"]);
    assert_eq!(code, 0, "{err}");
    let kept = input.lines().count() - last.lines.len();
    assert_eq!(out.trim(), kept.to_string());
    assert!(
        err.contains(&format!("segment `segments/{seg}` ends at byte {cut}"))
            && err.contains(&format!("1 block(s), {} records lost", last.lines.len())),
        "{err}"
    );
    // the open dropped them from the index: the next one has nothing new to say
    let (code, out, err) = query(&db, &["--format", "json"]);
    assert_eq!((code, err.as_str()), (0, ""));
    assert_eq!(out, without(&input, &last.lines));
    // the torn block's first bytes are still in the segment: verify says so, repair moves
    // them into quarantine/ and cuts the segment after its last whole block
    let (code, out, _) = store(&db, "verify");
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains(&format!("damaged: `segments/{seg}`")) && out.contains("torn tail"),
        "{out}"
    );
    let torn = std::fs::read(&last.file).unwrap();
    let (code, out, err) = store(&db, "repair");
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        std::fs::metadata(&last.file).unwrap().len() < torn.len() as u64,
        "the tail is cut"
    );
    let tail_start = std::fs::metadata(&last.file).unwrap().len() as usize;
    assert!(quarantined(&db).contains(&torn[tail_start..].to_vec()));
    let (code, out, _) = store(&db, "verify");
    assert_eq!(code, 0, "{out}");
    let (code, out, err) = query(&db, &["--format", "json"]);
    assert_eq!((code, err.as_str()), (0, ""));
    assert_eq!(out, without(&input, &last.lines));
}

#[test]
fn a_deleted_index_is_named_with_the_command_that_rebuilds_it() {
    let (db, input, d) = ingest("noindex", 10, 5);
    delete_index(&db);
    let (code, _, err) = query(&db, &["--count"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("has its segment files but no index")
            && err.contains(&format!("`roadctx store repair --db {}`", db.display())),
        "{err}"
    );
    let (code, out, _) = store(&db, "verify");
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("damaged: index: the index is missing"),
        "{out}"
    );
    let (code, out, err) = store(&db, "repair");
    assert_eq!(code, 0, "{out}{err}");
    assert!(err.contains("the index is missing"), "{err}");
    let (code, out, err) = query(&db, &["--format", "json"]);
    assert_eq!((code, err.as_str()), (0, ""));
    assert_eq!(out, input);
    let (code, out, _) = store(&db, "verify");
    assert_eq!(code, 0, "{out}");
    // the rebuilt store takes new records and knows the old ones
    let later: String = workload(20, 5)
        .lines()
        .map(|l| l.replace("T08:", "T09:") + "\n")
        .collect();
    let file = d.join("later.jsonl");
    std::fs::write(&file, &later).unwrap();
    let (code, _, err) = run(roadctx()
        .args(["ingest", "--db"])
        .arg(&db)
        .arg(d.join("in.jsonl"))
        .arg(&file));
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("already stored"), "{err}");
    let (_, out, _) = query(&db, &["--format", "json"]);
    assert_eq!(out, format!("{input}{later}"));
}

/// Removes sled's files (the index), keeping `segments/`.
fn delete_index(db: &Path) {
    for e in std::fs::read_dir(db).unwrap() {
        let p = e.unwrap().path();
        if p.file_name().unwrap() == "segments" {
            continue;
        }
        if p.is_dir() {
            std::fs::remove_dir_all(&p).unwrap();
        } else {
            std::fs::remove_file(&p).unwrap();
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn the_daemon_reports_the_torn_tail_its_start_cut() {
    use std::io::BufRead;
    let (db, _input, d) = ingest("torn-serve", 20, 10);
    let last = blocks(&db).pop().unwrap();
    let seg = last.file.file_name().unwrap().to_str().unwrap().to_string();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&last.file)
        .unwrap()
        .set_len(last.offset + 7)
        .unwrap();
    let rules = d.join("rules");
    std::fs::create_dir_all(&rules).unwrap();
    let cfg = d.join("roadctx.toml");
    std::fs::write(
        &cfg,
        format!(
            "[store]\npath = \"{}\"\n[ingest]\ntcp_bind = \"127.0.0.1:{}\"\n[http]\nbind = \"127.0.0.1:{}\"\n[mqtt]\nport = {}\nclient_id = \"rsu-torn\"\nevents_topic = \"rsu/t/events\"\nstatus_topic = \"rsu/t/status\"\n[rules]\ndir = \"{}\"\n",
            db.display(),
            free_port(),
            free_port(),
            free_port(),
            rules.display()
        ),
    )
    .unwrap();
    let mut daemon = roadctx()
        .args(["serve", "--allow-no-rules", "--config"])
        .arg(&cfg)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = daemon.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let want = format!(
        "segment `segments/{seg}` ends at byte {}, ",
        last.offset + 7
    );
    let mut seen = Vec::new();
    let found = loop {
        match rx.recv_timeout(std::time::Duration::from_secs(30)) {
            Ok(line) if line.contains(&want) => break Some(line),
            Ok(line) => seen.push(line),
            Err(_) => break None,
        }
    };
    let _ = daemon.kill();
    let _ = daemon.wait();
    let line = found.unwrap_or_else(|| panic!("no torn-tail report at start: {seen:?}"));
    assert!(
        line.contains(&format!("1 block(s), {} records lost", last.lines.len())),
        "{line}"
    );
}
