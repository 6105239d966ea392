//! `roadctx explain`: an event's conditions and records, and `--why-not` with the first
//! failing condition and its margin, on a lane-crossing rule written by its offset (the
//! distance past the lane boundary, held for a debounce).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn run(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.code().unwrap_or(-1), text)
}

#[test]
fn explain_an_event_and_why_not() {
    let dir = std::env::temp_dir().join(format!("roadctx-explain-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("db");
    let ev = dir.join("ev.jsonl");
    let rules = dir.join("offset.rules");
    std::fs::write(
        &rules,
        "param hysteresis: length = 0 m in [0 m, 1 m]\n\
         param debounce: duration = 100 ms in [100 ms, 5 s]\n\n\
         rule lane_crossing {\n  \
           match o: object(vehicle)\n  \
           when for debounce { abs(lateral_offset(o)) > lane_half_width(o) + hysteresis }\n  \
           emit lane_crossing { object: o.object, lane: lane_of(o), offset: lateral_offset(o) }\n  \
           until abs(lateral_offset(o)) < lane_half_width(o)\n}\n",
    )
    .unwrap();
    let rules = rules.to_str().unwrap().to_string();
    let (code, text) = run(&[
        "replay",
        "--rules",
        &rules,
        "--db",
        db.to_str().unwrap(),
        "--events",
        ev.to_str().unwrap(),
        &format!("{ROOT}/rules/fixtures/lane_change.jsonl"),
    ]);
    assert_eq!(code, 0, "{text}");
    let first: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(&ev)
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    let id = first["id"].as_str().unwrap();
    let (code, text) = run(&[
        "explain",
        "--db",
        db.to_str().unwrap(),
        "--event",
        id,
        "--records",
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("key [lc-1]: holds"), "{text}");
    assert!(
        text.contains("\nfields: lane: \"est-") && text.contains("\", object: \"lc-1\", offset: "),
        "{text}"
    );
    assert!(text.contains("1. true"), "{text}");
    assert!(text.contains("records behind it:"), "{text}");
    assert!(text.contains("lc-1: {\"ts\""), "{text}");
    // At 21 s lc-1 has only begun to move over: the condition fails with a margin.
    let (code, text) = run(&[
        "explain",
        "--db",
        db.to_str().unwrap(),
        "--rules",
        &rules,
        "--why-not",
        "lane_crossing",
        "--at",
        "2026-01-15T08:00:21Z",
        "--object",
        "lc-1",
    ]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("key [lc-1]: does not hold"), "{text}");
    assert!(text.contains("why not: condition 1"), "{text}");
    assert!(text.contains("is not above"), "{text}");
    assert!(text.contains(" by "), "{text}");
    let (code, text) = run(&["explain", "--db", db.to_str().unwrap(), "--event", "nope"]);
    assert_eq!(code, 1);
    assert!(text.contains("no event `nope`"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
