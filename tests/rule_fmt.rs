//! `roadctx fmt` from the outside: a file it cannot read (not UTF-8) is reported at its first
//! bad byte with the line shown, and the other files are still formatted.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

#[test]
fn a_file_that_is_not_utf8_is_reported_at_its_byte_and_the_others_are_formatted() {
    let d = std::env::temp_dir().join(format!("roadctx-fmt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(
        d.join("a.rules"),
        b"rule a {\n  match o: object\n  when o.lane == \"L\xff1\"\n}\n",
    )
    .unwrap();
    std::fs::write(d.join("b.rules"), "rule   b { when true }\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_roadctx"))
        .arg("fmt")
        .arg(&d)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("is not UTF-8 text: byte 46 (line 3, column 20)"),
        "{err}"
    );
    assert!(err.contains("a.rules:3:20]"), "{err}");
    assert_eq!(
        std::fs::read_to_string(d.join("b.rules")).unwrap(),
        "rule b {\n  when true\n}\n"
    );
    std::fs::remove_dir_all(&d).unwrap();
}
