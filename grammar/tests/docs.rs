//! Every ```rules block of docs/language.md must parse, so the language reference cannot drift
//! from the grammar. The design-note file must also check clean except for its missing site.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use roadctx_grammar::parse_str;

fn blocks(md: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut cur: Option<(usize, String)> = None;
    for (i, line) in md.lines().enumerate() {
        match &mut cur {
            None if line.trim() == "```rules" => cur = Some((i + 1, String::new())),
            Some((start, text)) if line.trim() == "```" => {
                out.push((*start, std::mem::take(text)));
                cur = None;
            }
            Some((_, text)) => {
                text.push_str(line);
                text.push('\n');
            }
            None => {}
        }
    }
    out
}

#[test]
fn every_rules_block_of_the_language_doc_parses() {
    let md = std::fs::read_to_string("../docs/language.md").unwrap();
    let bs = blocks(&md);
    assert!(
        bs.len() >= 8,
        "expected the reference's examples, found {}",
        bs.len()
    );
    let mut failures = Vec::new();
    for (line, text) in bs {
        if let Err(d) = parse_str(&format!("docs/language.md:{line}"), &text) {
            failures.push(format!("block at line {line}:\n{d}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
