//! Syntax-error diagnostics read from the text itself: brackets left open or closed twice, a
//! missing `{`, an unterminated string, operators of other languages (`&&`, `=`), and the
//! grammar's list of what could come next folded into words. `parse` gives the position and
//! the grammar's expectations; this module words the message, the label and the `help:`.

use crate::ast::Span;
use crate::diag::{Code, Diagnostic};

/// The friendly name of every top-level item rule (folded into the item keywords).
pub(crate) const ITEMS_WORD: &str = "an item";
/// The item keywords, in the order messages list them.
const ITEM_KEYWORDS: [&str; 5] = ["include", "site", "param", "rule", "test"];

/// What the text up to a syntax error says about its brackets and strings.
enum Delims {
    /// A string opened at this offset runs to the end of its line.
    Unterminated(usize),
    /// A closing bracket at `.1` that does not match the one opened at `.0`.
    Mismatched(usize, usize),
    /// The brackets open at the error, innermost last.
    Open(Vec<usize>),
}

/// Scans `src` up to `pos` (strings and comments skipped, as the grammar reads them).
fn delimiters(src: &str, pos: usize) -> Delims {
    let b = src.as_bytes();
    let mut open: Vec<usize> = Vec::new();
    let mut i = 0;
    while i < b.len() && i <= pos {
        match b[i] {
            b'"' => {
                let start = i;
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    if b[i] == b'\n' {
                        return Delims::Unterminated(start);
                    }
                    if b[i] == b'\\' {
                        i += 1;
                    }
                    i += 1;
                }
                if i >= b.len() {
                    return Delims::Unterminated(start);
                }
            }
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'(' | b'[' | b'{' if i < pos => open.push(i),
            c @ (b')' | b']' | b'}') => {
                let want = match c {
                    b')' => b'(',
                    b']' => b'[',
                    _ => b'{',
                };
                match open.pop() {
                    Some(o) if b[o] == want => {}
                    Some(o) => return Delims::Mismatched(o, i),
                    None => {}
                }
            }
            _ => {}
        }
        i += 1;
    }
    Delims::Open(open)
}

/// The offset of the first non-blank, non-comment character at or after `pos`.
fn skip_blank(src: &str, mut pos: usize) -> usize {
    loop {
        let rest = &src[pos..];
        let t = rest.trim_start();
        pos += rest.len() - t.len();
        if t.starts_with("//") {
            pos += t.find('\n').unwrap_or(t.len());
        } else {
            return pos;
        }
    }
}

/// For an item that failed at its keyword (`pos`): a `rule NAME` or `test "NAME"` not
/// followed by `{`, as (where the `{` was expected, the header's text).
fn missing_open_brace(src: &str, pos: usize) -> Option<(usize, String)> {
    let kw = word_at(src, pos);
    let after_kw = pos + kw.len();
    let at = skip_blank(src, after_kw);
    let name_end = match kw {
        "rule" => {
            let w = word_at(src, at);
            if w.is_empty() {
                return None;
            }
            at + w.len()
        }
        "test" => {
            let rest = src[at..].strip_prefix('"')?;
            at + 1 + rest.find('"')? + 1
        }
        _ => return None,
    };
    let brace = skip_blank(src, name_end);
    if src[brace..].starts_with('{') {
        return None;
    }
    Some((brace, format!("{kw} {}", &src[at..name_end])))
}

/// A diagnostic about brackets or strings when they explain the error at `pos` better than
/// the grammar's list of what could come next.
fn delimiter_error(name: &str, src: &str, pos: usize) -> Option<Diagnostic> {
    let one = |p: usize| {
        let end = src[p..]
            .char_indices()
            .nth(1)
            .map(|(i, _)| p + i)
            .unwrap_or(src.len());
        Span::new(p, end)
    };
    let word = word_at(src, pos);
    // an item keyword that starts its line (as items do; the words may also be names)
    let line_start = src[..pos].rfind('\n').map_or(0, |i| i + 1);
    let at_item = ITEM_KEYWORDS.contains(&word) && src[line_start..pos].trim().is_empty();
    match delimiters(src, pos) {
        Delims::Unterminated(q) if q <= pos => Some(
            Diagnostic::new(Code::Syntax, name, one(q), "unterminated string")
                .label("this string is not closed on its line")
                .help(
                    "close it with `\"`; a string ends on its line (write `\\n` for a line break)",
                ),
        ),
        Delims::Mismatched(o, c) => Some(
            Diagnostic::new(
                Code::Syntax,
                name,
                one(c),
                format!("mismatched closing delimiter `{}`", &src[c..c + 1]),
            )
            .label("mismatched closing delimiter")
            .related(one(o), "unclosed delimiter")
            .help(format!("close `{}` before this one", &src[o..o + 1])),
        ),
        Delims::Open(open) if pos >= src.len() => {
            let o = *open.last()?;
            Some(
                Diagnostic::new(
                    Code::Syntax,
                    name,
                    one(o),
                    format!(
                        "this file contains an unclosed delimiter `{}`",
                        &src[o..o + 1]
                    ),
                )
                .label("unclosed delimiter")
                .help(format!("add the closing `{}`", closer(src.as_bytes()[o]))),
            )
        }
        Delims::Open(open) if at_item && !open.is_empty() => {
            let o = *open.last()?;
            Some(
                Diagnostic::new(
                    Code::Syntax,
                    name,
                    one(o),
                    format!(
                        "unclosed delimiter `{}` before the next item `{word}`",
                        &src[o..o + 1]
                    ),
                )
                .label("unclosed delimiter")
                .related(
                    Span::new(pos, pos + word.len()),
                    "the next item starts here",
                )
                .help(format!(
                    "add the closing `{}` before `{word}`",
                    closer(src.as_bytes()[o])
                )),
            )
        }
        Delims::Open(open)
            if open.is_empty() && matches!(src.as_bytes().get(pos), Some(b'}' | b')' | b']')) =>
        {
            Some(
                Diagnostic::new(
                    Code::Syntax,
                    name,
                    one(pos),
                    format!("unexpected closing delimiter `{}`", &src[pos..pos + 1]),
                )
                .label("no block is open here")
                .help("remove it, or look for a block closed too early above"),
            )
        }
        Delims::Open(open) if at_item && open.is_empty() => {
            let (brace, header) = missing_open_brace(src, pos)?;
            Some(
                Diagnostic::new(
                    Code::Syntax,
                    name,
                    one(brace),
                    format!(
                        "expected `{{` after `{header}`, found {}",
                        found_at(src, brace)
                    ),
                )
                .label("expected `{` here")
                .help(format!(
                    "the body of `{header}` goes in braces: `{header} {{ ... }}`"
                )),
            )
        }
        _ => None,
    }
}

fn closer(open: u8) -> char {
    match open {
        b'(' => ')',
        b'[' => ']',
        _ => '}',
    }
}

/// A `help:` for an operator from another language written where ours was expected.
fn operator_help(src: &str, pos: usize) -> Option<&'static str> {
    let rest = &src[pos..];
    if rest.starts_with("&&") || rest.starts_with('&') {
        Some("write `and` for a logical and")
    } else if rest.starts_with("||") || rest.starts_with('|') {
        Some("write `or` for a logical or")
    } else if rest.starts_with("=>") {
        Some("write `>=` for greater than or equal")
    } else if rest.starts_with("=<") {
        Some("write `<=` for less than or equal")
    } else if rest.starts_with('=') && !rest.starts_with("==") {
        Some("write `==` to compare; `=` only sets a parameter (`params { name = value }`)")
    } else if rest.starts_with('!') && !rest.starts_with("!=") {
        Some("write `not` for a logical not")
    } else {
        None
    }
}

/// The diagnostic of a syntax error at byte `pos` of `src`: `positives` and `negatives` are
/// the friendly names of what the grammar would and would not accept there.
pub(crate) fn diagnostic(
    name: &str,
    src: &str,
    pos: usize,
    positives: Vec<String>,
    negatives: Vec<String>,
) -> Diagnostic {
    if let Some(d) = delimiter_error(name, src, pos) {
        return d;
    }
    let mut expected = summarize(positives);
    // pest lists rules, not literal tokens: after `for D` the `{` it also wants is missing
    if expected == ["`at`"] {
        expected = vec!["`{`".into(), "`at least`".into()];
    }
    let found = found_at(src, pos);
    let mut msg = if expected.is_empty() {
        format!("unexpected {found}")
    } else {
        format!("expected {}, found {found}", join_or(&expected))
    };
    if !negatives.is_empty() && expected.is_empty() {
        msg = format!(
            "unexpected {found}; {} is not allowed here",
            join_or(&negatives)
        );
    }
    let word = word_at(src, pos);
    // the word found, else its one character
    let end = if let Some(op) = foreign_op(src, pos) {
        pos + op.len()
    } else if word.is_empty() {
        src[pos..]
            .char_indices()
            .nth(1)
            .map(|(i, _)| pos + i)
            .unwrap_or(pos)
    } else {
        pos + word.len()
    };
    let mut d = Diagnostic::new(Code::Syntax, name, Span::new(pos, end), msg).label("here");
    let next = src[pos..].trim_start();
    let cmp = ["<", ">", "==", "!="].iter().any(|c| next.starts_with(c));
    let assignment = !word.is_empty() && src[pos + word.len()..].trim_start().starts_with('=');
    if let Some(h) = operator_help(src, pos) {
        d = d.help(h);
    } else if assignment && expected.iter().any(|e| e == "`include`") {
        d = d.help("a site's parameter overrides go in braces: `site \"path\" { name = value }`");
    } else if expected.first().is_some_and(|e| e == "`{`") {
        d = d.help("the condition of a temporal operator goes in braces: `for 3 s { ... }`");
    } else if pos >= src.len() {
        d = d.help("the file ends inside a block; is a closing `}` missing?");
    } else if cmp {
        d = d.help("comparisons do not chain; write `lo < x and x < hi`");
    } else if !word.is_empty() && is_reserved(word) {
        d = d.help(format!("`{word}` is a reserved word; choose another name"));
    } else if let Some(h) = syntax_help(&expected, word) {
        d = d.help(h);
    }
    d
}

/// Folds the raw "expected" list: rule clauses and test statements into one entry each (with
/// the closing brace pest does not report), operator continuations dropped when anything else
/// could follow.
fn summarize(mut raw: Vec<String>) -> Vec<String> {
    raw.sort();
    raw.dedup();
    const CLAUSES: &[&str] = &[
        "`denm`",
        "`emit`",
        "`match`",
        "`priority`",
        "`severity`",
        "`suppress`",
        "`tags`",
        "`title`",
        "`until`",
        "`update`",
        "`when`",
    ];
    const STMTS: &[&str] = &[
        "`params`", "`clock`", "`frames`", "`at`", "`every`", "`expect`",
    ];
    const OPS: &[&str] = &[
        "`*` or `/`",
        "`+` or `-`",
        "`.field`",
        "`[index]`",
        "`and`",
        "`or`",
        "a comparison (`<`, `<=`, `==`, `!=`, `>=`, `>`)",
        "`above`",
        "`below`",
        "`in`",
    ];
    // the item rules and their keywords: each keyword once, in a fixed order
    let items = raw
        .iter()
        .any(|r| r == ITEMS_WORD || ITEM_KEYWORDS.iter().any(|k| *r == format!("`{k}`")));
    raw.retain(|r| r != ITEMS_WORD && !ITEM_KEYWORDS.iter().any(|k| *r == format!("`{k}`")));
    let mut out = Vec::new();
    if items {
        out.extend(ITEM_KEYWORDS.iter().map(|k| format!("`{k}`")));
    }
    let clause = raw.iter().any(|r| CLAUSES.contains(&r.as_str()));
    let stmt = raw.iter().filter(|r| STMTS.contains(&r.as_str())).count() >= 3;
    let ops: Vec<&String> = raw.iter().filter(|r| OPS.contains(&r.as_str())).collect();
    let others: Vec<&String> = raw
        .iter()
        .filter(|r| {
            let r = r.as_str();
            let folded = OPS.contains(&r)
                || (clause && CLAUSES.contains(&r))
                || (stmt && STMTS.contains(&r));
            !folded
        })
        .collect();
    if clause {
        out.push("a rule clause (`when`, `emit`, `until`, `match`, `title`, ...)".to_string());
        out.push("`}`".to_string());
    }
    if stmt {
        out.push("a test statement (`at`, `every`, `expect`, ...)".to_string());
        if !clause {
            out.push("`}`".to_string());
        }
    }
    out.extend(others.into_iter().cloned());
    if out.is_empty() && !ops.is_empty() {
        out.push("an operator".to_string());
    }
    out
}

fn syntax_help(expected: &[String], word: &str) -> Option<String> {
    if expected.iter().any(|e| e.starts_with("a unit")) {
        return Some(
            "units are `m`, `km`, `m/s`, `km/h`, `s`, `ms`, `min`, `°C` (or `degC`), `deg`, `%`"
                .into(),
        );
    }
    if !word.is_empty() && expected.iter().any(|e| e == "`include`") {
        if let Some(s) = crate::diag::did_you_mean(word, ITEM_KEYWORDS) {
            if s != word {
                return Some(format!("did you mean `{s}`?"));
            }
        }
    }
    if !word.is_empty() && expected.iter().any(|e| e.starts_with("a test statement")) {
        let stmts = ["params", "clock", "frames", "at", "every", "expect"];
        if let Some(s) = crate::diag::did_you_mean(word, stmts) {
            if s != word {
                return Some(format!("did you mean `{s}`?"));
            }
        }
    }
    if !word.is_empty() && expected.iter().any(|e| e.starts_with("a rule clause")) {
        let clauses = [
            "match", "when", "emit", "until", "title", "severity", "tags", "denm", "priority",
            "suppress", "update",
        ];
        if let Some(s) = crate::diag::did_you_mean(word, clauses) {
            if s != word {
                return Some(format!("did you mean `{s}`?"));
            }
        }
    }
    None
}

fn is_reserved(w: &str) -> bool {
    matches!(
        w,
        "and"
            | "or"
            | "not"
            | "in"
            | "true"
            | "false"
            | "for"
            | "within"
            | "where"
            | "object"
            | "above"
            | "below"
            | "release"
            | "over"
            | "of"
            | "all_of"
            | "any_of"
            | "k_of"
    )
}

fn word_at(src: &str, pos: usize) -> &str {
    let rest = &src[pos..];
    let n = rest
        .char_indices()
        .find(|(_, c)| !(c.is_ascii_alphanumeric() || *c == '_'))
        .map(|(i, _)| i)
        .unwrap_or(rest.len());
    &rest[..n]
}

/// `&&` or `||` at `pos` (operators of other languages, shown whole).
fn foreign_op(src: &str, pos: usize) -> Option<&'static str> {
    ["&&", "||"]
        .into_iter()
        .find(|op| src[pos..].starts_with(op))
}

fn found_at(src: &str, pos: usize) -> String {
    if pos >= src.len() {
        return "end of file".into();
    }
    let w = word_at(src, pos);
    if !w.is_empty() {
        return format!("`{w}`");
    }
    if let Some(op) = foreign_op(src, pos) {
        return format!("`{op}`");
    }
    match src[pos..].chars().next() {
        Some('\n') | Some('\r') => "end of line".into(),
        Some(c) => format!("`{c}`"),
        None => "end of file".into(),
    }
}

fn join_or(items: &[String]) -> String {
    match items.len() {
        0 => String::new(),
        1 => items[0].clone(),
        n => format!("{} or {}", items[..n - 1].join(", "), items[n - 1]),
    }
}
