//! `fmt` from the public API: long conditions inside `for {}`, object sets, combinators and
//! `emit` fields are broken to stay within 100 columns, each comment stays on the line of the
//! code it followed, and the result keeps the tree and is a fixed point.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_grammar::fmt::WIDTH;
use roadctx_grammar::{format_str, parse_str};

const SRC: &str = r#"param queue_gap: length = 15 m in [1 m, 100 m]

rule blocker {
  match o: object(vehicle)                 // one evaluation per object
  when for 3 s at least 90 % { o.speed_mps < 0.5 m/s and o.lane == "L1" and o.lateral_offset_m < 1 m and o.score > 0.5 } // held
    and count(x: object(vehicle) in lane o.lane where x != o and ahead_of(o, x) and distance(o, x) < queue_gap) >= 1  // the queue
    and any_of { all_of { o.u[0] > 0.5, o.u[1] > 0.5, o.u[2] > 0.5, o.u[3] > 0.5 }, k_of(2) { o.u[0] > 0.9, o.u[2] > 0.9, o.u[3] > 0.9 } }
  emit stationary_vehicle { blocker: o.object, blocked: objects(x: object(vehicle) in lane o.lane where x != o and ahead_of(o, x) and distance(o, x) < queue_gap), peak: max(o.speed_mps over 2 s) }
  until o.speed_mps > 2 m/s                // termination
}
"#;

fn line_with<'a>(text: &'a str, needle: &str) -> &'a str {
    text.lines()
        .find(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("no line with `{needle}` in:\n{text}"))
}

#[test]
fn long_conditions_and_fields_are_broken_within_the_width() {
    let out = format_str("t.rules", SRC).unwrap();
    for l in out.lines() {
        // a trailing comment may run past the width; the code before it may not
        let code = l.split(" //").next().unwrap();
        assert!(
            code.chars().count() <= WIDTH,
            "line over {WIDTH} columns:\n{l}\nin:\n{out}"
        );
    }
    assert!(out.contains("  when for 3 s at least 90 % {\n"), "{out}");
    assert!(out.contains("    ) >= 1 // the queue\n"), "{out}");
}

#[test]
fn comments_stay_on_the_line_of_the_code_they_followed() {
    let out = format_str("t.rules", SRC).unwrap();
    assert!(
        line_with(&out, "// held").trim() == "} // held",
        "the comment after `for ... {{ ... }}` belongs to its closing line:\n{out}"
    );
    assert!(line_with(&out, "// the queue").contains(">= 1"), "{out}");
    assert!(
        line_with(&out, "// one evaluation").contains("match o: object(vehicle)"),
        "{out}"
    );
    assert!(
        line_with(&out, "// termination").contains("until o.speed_mps > 2 m/s"),
        "{out}"
    );
}

#[test]
fn the_layout_keeps_the_tree_and_is_a_fixed_point() {
    let once = format_str("t.rules", SRC).unwrap();
    let twice = format_str("t.rules", &once).unwrap();
    assert_eq!(once, twice);
    let a = parse_str("t.rules", SRC).unwrap();
    let b = parse_str("t.rules", &once).unwrap();
    assert_eq!(a.items, b.items);
    assert_eq!(a.comments.len(), b.comments.len());
}

#[test]
fn a_comment_between_the_parts_of_a_condition_stays_before_its_part() {
    let src = "rule r {\n  match o: object\n  when o.speed_mps < 1 m/s\n    // only in the left lane\n    and o.lane == \"L1\"\n}\n";
    let out = format_str("t.rules", src).unwrap();
    assert_eq!(out, src, "{out}");
    let src = "rule r {\n  match o: object\n  when o.speed_mps < 1 m/s // slow\n    and o.lane == \"L1\" // left lane\n}\n";
    let out = format_str("t.rules", src).unwrap();
    assert_eq!(
        out, src,
        "each trailing comment stays with its part:\n{out}"
    );
}
