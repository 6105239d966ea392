//! Mutation test (a fuzz pass that runs in CI): every golden and standard rule file, mutated at
//! random (bytes deleted, inserted, repeated, brackets piled up), must give a tree or
//! diagnostics, never a panic or a stack overflow; what parses must survive `fmt` unchanged,
//! and checking must not panic.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use roadctx_grammar::{check_str, format_file, parse_str};

fn corpus() -> Vec<String> {
    let mut out = Vec::new();
    for dir in ["tests/ok", "tests/err", "../rules", "../bench"] {
        let Ok(rd) = std::fs::read_dir(dir) else {
            continue;
        };
        let mut paths: Vec<_> = rd.map(|e| e.unwrap().path()).collect();
        paths.sort();
        for p in paths {
            if p.extension().is_some_and(|e| e == "rules") {
                // (as text: one error case holds a byte that is not UTF-8)
                out.push(String::from_utf8_lossy(&std::fs::read(p).unwrap()).into_owned());
            }
        }
    }
    assert!(out.len() > 40);
    out
}

#[derive(Debug, Clone)]
enum Edit {
    Delete(usize, usize),
    Insert(usize, String),
    Repeat(usize, usize, usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    let token = prop_oneof![
        Just("(".to_string()),
        Just(")".to_string()),
        Just("{".to_string()),
        Just("}".to_string()),
        Just("\"".to_string()),
        Just(" and ".to_string()),
        Just(" not ".to_string()),
        Just("-".to_string()),
        Just(" for 3 s { ".to_string()),
        Just(" m/s".to_string()),
        Just("//".to_string()),
        Just("\n".to_string()),
        Just("°".to_string()),
        "[ -~]{1,4}",
    ];
    prop_oneof![
        (any::<usize>(), 1usize..20).prop_map(|(a, n)| Edit::Delete(a, n)),
        (any::<usize>(), token).prop_map(|(a, s)| Edit::Insert(a, s)),
        (any::<usize>(), 1usize..30, 2usize..200).prop_map(|(a, n, k)| Edit::Repeat(a, n, k)),
    ]
}

/// A char boundary: `i` wrapped into the string.
fn boundary(s: &str, i: usize) -> usize {
    end_boundary(s, i % (s.len() + 1))
}

/// A char boundary at or before `i`, clamped to the end.
fn end_boundary(s: &str, i: usize) -> usize {
    let mut i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn apply(mut s: String, edits: &[Edit]) -> String {
    for e in edits {
        match e {
            Edit::Delete(a, n) => {
                let a = boundary(&s, *a);
                let b = end_boundary(&s, a + n);
                if b > a {
                    s.replace_range(a..b, "");
                }
            }
            Edit::Insert(a, t) => {
                let a = boundary(&s, *a);
                s.insert_str(a, t);
            }
            Edit::Repeat(a, n, k) => {
                let a = boundary(&s, *a);
                let b = end_boundary(&s, a + n);
                let piece = s[a..b].to_string();
                s.insert_str(b, &piece.repeat(*k));
            }
        }
    }
    s
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn mutated_files_never_panic(idx in any::<usize>(), edits in prop::collection::vec(edit(), 1..6)) {
        let corpus = corpus();
        let src = apply(corpus[idx % corpus.len()].clone(), &edits);
        if let Ok(f) = parse_str("m.rules", &src) {
            let text = format_file(&f);
            let g = parse_str("m.rules", &text);
            prop_assert!(g.is_ok(), "fmt output does not parse:\n{}", text);
            prop_assert_eq!(&g.unwrap().items, &f.items, "fmt changed the tree:\n{}", text);
        }
        let _ = check_str("m.rules", &src);
    }
}
