//! Fuzz target: rule-file text → parse (never panics, never overflows the stack); when it
//! parses, `fmt` output must parse to the same tree and the checker must not panic.
//! Run: `cd fuzz && cargo +nightly fuzz run rule_parser`.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(src) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(file) = roadctx_grammar::parse_str("fuzz.rules", src) else {
        return;
    };
    let text = roadctx_grammar::format_file(&file);
    match roadctx_grammar::parse_str("fuzz.rules", &text) {
        Ok(again) => assert_eq!(again.items, file.items, "fmt changed the tree:\n{text}"),
        Err(d) => panic!("fmt output does not parse:\n{d}\n{text}"),
    }
    let _ = roadctx_grammar::check_str("fuzz.rules", src);
});
