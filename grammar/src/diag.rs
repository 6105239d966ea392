//! Diagnostics: what `parse` and `check` report about a rule file, each with a stable code,
//! the file and span, a message, an optional label under the span and a `help:` line; rendered
//! for people (miette, the source line underlined) or as JSON for tools.

use crate::ast::Span;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt;
use std::sync::Arc;

/// How bad a diagnostic is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    /// The file is rejected.
    Error,
    /// The file is accepted; something looks wrong.
    Warning,
}

macro_rules! codes {
    ($($variant:ident = $code:literal, $level:ident, $summary:literal;)*) => {
        /// The stable code of a diagnostic; never renumbered, only added.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
        #[non_exhaustive]
        pub enum Code {
            $(
                #[doc = $summary]
                $variant,
            )*
        }

        impl Code {
            /// Every code, in order.
            pub const ALL: &'static [Code] = &[$(Code::$variant,)*];

            /// The code as printed, e.g. `E0001`.
            pub fn as_str(self) -> &'static str {
                match self { $(Code::$variant => $code,)* }
            }

            /// The level a diagnostic with this code has.
            pub fn level(self) -> Level {
                match self { $(Code::$variant => Level::$level,)* }
            }

            /// One line saying what the code means (for docs).
            pub fn summary(self) -> &'static str {
                match self { $(Code::$variant => $summary,)* }
            }
        }
    };
}

codes! {
    Syntax = "E0001", Error, "syntax error: the text does not follow the grammar";
    TooLarge = "E0002", Error, "input larger than the size limit";
    TooDeep = "E0003", Error, "expression or brackets nested deeper than the limit";
    BadNumber = "E0004", Error, "a number literal that is not a finite value or integer in range";
    BadEscape = "E0005", Error, "unknown escape sequence in a string";
    DuplicateClause = "E0006", Error, "a rule clause written twice";
    MissingWhen = "E0007", Error, "a rule without a `when` clause";
    UnknownSeverity = "E0008", Error, "severity is not one of info, warning, major, critical";
    UnknownDenmCause = "E0009", Error, "unknown DENM cause name or code out of range";
    BadTemporalForm = "E0010", Error, "`at least` is only allowed with `for`";
    NotAnAggregate = "E0011", Error, "`for`/`over` used with a function that is not an aggregate";
    BadSetUse = "E0012", Error, "an object set where it is not allowed, or missing where required";
    DuplicateBinding = "E0013", Error, "two bindings of one `match` (or a set) share a name";
    UnknownName = "E0101", Error, "a name that is not a binding, a parameter or `context`";
    UnknownField = "E0102", Error, "an unknown record field on an object";
    UnknownContextField = "E0103", Error, "an unknown field of `context`";
    UnknownFunction = "E0104", Error, "an unknown function";
    ArgCount = "E0105", Error, "wrong number of arguments to a function";
    TypeMismatch = "E0106", Error, "operands whose types or units do not fit the operator";
    ArgType = "E0107", Error, "a function argument of the wrong type";
    NotBool = "E0108", Error, "a condition that is not a bool";
    UnknownClass = "E0109", Error, "an unknown object class or class group";
    DuplicateRule = "E0110", Error, "two rules with one name";
    DuplicateParam = "E0111", Error, "two parameters with one name";
    ParamType = "E0112", Error, "a parameter value whose type does not match the declaration";
    ParamOutOfRange = "E0113", Error, "a parameter value outside its declared range";
    BadRange = "E0114", Error, "a parameter range that is empty or of the wrong type";
    NotConstant = "E0115", Error, "a value that must be constant depends on the frame";
    UnknownParam = "E0116", Error, "an override of a parameter that is not declared";
    UnboundedLookback = "E0120", Error, "a temporal operator or window aggregate without a window";
    WindowNotDuration = "E0122", Error, "a window that is not a positive duration";
    TemporalInSet = "E0123", Error, "a temporal operator inside an object set";
    BadFraction = "E0124", Error, "an `at least` fraction outside 0..=100 %";
    BadK = "E0125", Error, "`k_of(k)` with k not a constant integer in 1..=items";
    BadHysteresis = "E0126", Error, "a hysteresis release on the wrong side of its threshold";
    BadIndex = "E0127", Error, "indexing something that is not a list, or with a bad index";
    NotAnObject = "E0128", Error, "field access on something that is not an object or `context`";
    DuplicateField = "E0129", Error, "a field written twice in an emit, record or expectation";
    IncludeNotFound = "E0130", Error, "an included file that cannot be read";
    IncludeOutside = "E0131", Error, "an include that leaves the rules directory";
    IncludeCycle = "E0132", Error, "files that include each other";
    SiteOutside = "E0133", Error, "a site file outside the rules directory, or not a regular file";
    UnknownRule = "E0134", Error, "an expectation naming a rule that does not exist";
    TestTime = "E0135", Error, "a time in a test that is not a duration";
    UnknownRecordField = "E0136", Error, "an unknown field in a test record or context";
    Shadowing = "E0138", Error, "a binding that hides a parameter or another binding";
    BadIn = "E0139", Error, "`in` whose right side is not a list of the left side's type";
    NotNumeric = "E0145", Error, "an aggregate or `abs`/`min`/`max` over values that are not numbers";
    UnknownContextValue = "E0146", Error, "a context field compared with a value it never takes";
    FixtureNotFound = "E0147", Error, "a test's `frames` fixture that is not a readable file";
    UnknownUpdateField = "E0148", Error, "`update on change of` a field the rule does not emit";
    UnusedParam = "W0001", Warning, "a parameter no rule uses";
    LongHorizon = "W0002", Warning, "a rule looks back further than one hour";
    SiteNotFound = "W0003", Warning, "the site file does not exist (yet)";
    QuadraticCost = "W0004", Warning, "a rule whose time grows with the square of the objects in a frame, or faster";
}

impl fmt::Display for Code {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for Code {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// One finding about a rule file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnostic {
    /// Stable code.
    pub code: Code,
    /// Error or warning (from the code).
    pub level: Level,
    /// What is wrong, lowercase, user input in backticks.
    pub message: String,
    /// The file the span points into.
    pub file: String,
    /// Where.
    #[serde(skip)]
    pub span: Span,
    /// Text shown under the underlined span.
    pub label: Option<String>,
    /// What to do about it.
    pub help: Option<String>,
    /// Other places shown with their labels (the opening brace of an unclosed block).
    #[serde(skip)]
    pub related: Vec<(Span, String)>,
}

impl Diagnostic {
    /// A diagnostic with `code` at `span` of `file`.
    pub fn new(code: Code, file: &str, span: Span, message: impl Into<String>) -> Self {
        Diagnostic {
            code,
            level: code.level(),
            message: message.into(),
            file: file.to_string(),
            span,
            label: None,
            help: None,
            related: Vec::new(),
        }
    }
    /// Adds another labelled place to the snippet.
    pub fn related(mut self, span: Span, label: impl Into<String>) -> Self {
        self.related.push((span, label.into()));
        self
    }
    /// Adds the label shown under the span.
    pub fn label(mut self, label: impl Into<String>) -> Self {
        self.label = Some(label.into());
        self
    }
    /// Adds a `help:` line.
    pub fn help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }
}

/// 1-based line and column (in characters) of a byte offset.
pub fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(src.len());
    let mut line = 1;
    let mut col = 1;
    for (i, c) in src.char_indices() {
        if i >= offset {
            break;
        }
        if c == '\n' {
            line += 1;
            col = 1;
        } else {
            col += 1;
        }
    }
    (line, col)
}

/// Output formats of diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// For people: the source line underlined (no colours; `render_human_colored` has them).
    Human,
    /// One JSON object per diagnostic, one per line.
    Json,
}

/// A set of diagnostics with the sources they point into.
#[derive(Debug, Clone, Default)]
pub struct Diagnostics {
    /// The diagnostics, in the order found.
    pub items: Vec<Diagnostic>,
    sources: BTreeMap<String, Arc<str>>,
}

impl Diagnostics {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }
    /// Registers the text of `file` so spans into it can be shown.
    pub fn add_source(&mut self, file: &str, src: &str) {
        if !self.sources.contains_key(file) {
            self.sources.insert(file.to_string(), Arc::from(src));
        }
    }
    /// Adds a diagnostic, folding exact duplicates.
    pub fn push(&mut self, d: Diagnostic) {
        let dup = self.items.iter().any(|x| {
            x.code == d.code
                && x.file == d.file
                && x.span.start == d.span.start
                && x.span.end == d.span.end
                && x.message == d.message
        });
        if !dup {
            self.items.push(d);
        }
    }
    /// Moves all of `other` into `self`.
    pub fn extend(&mut self, other: Diagnostics) {
        for (k, v) in other.sources {
            self.sources.entry(k).or_insert(v);
        }
        for d in other.items {
            self.push(d);
        }
    }
    /// Whether any diagnostic is an error.
    pub fn has_errors(&self) -> bool {
        self.items.iter().any(|d| d.level == Level::Error)
    }
    /// Number of errors.
    pub fn error_count(&self) -> usize {
        self.items
            .iter()
            .filter(|d| d.level == Level::Error)
            .count()
    }
    /// Number of warnings.
    pub fn warning_count(&self) -> usize {
        self.items
            .iter()
            .filter(|d| d.level == Level::Warning)
            .count()
    }
    /// Whether there are no diagnostics at all.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
    /// Sorts by file, position, code (stable output).
    pub fn sort(&mut self) {
        self.items
            .sort_by(|a, b| (&a.file, a.span.start, a.code).cmp(&(&b.file, b.span.start, b.code)));
    }
    /// Renders in `format`.
    pub fn render(&self, format: Format) -> String {
        match format {
            Format::Human => self.render_human(false),
            Format::Json => self.render_json(),
        }
    }
    /// Renders for people: `error[E0101]: message`, `file:line:col`, the source line with the
    /// span underlined, and `help:`.
    pub fn render_human(&self, color: bool) -> String {
        let theme = if color {
            miette::GraphicalTheme::unicode()
        } else {
            miette::GraphicalTheme::unicode_nocolor()
        };
        let handler = miette::GraphicalReportHandler::new_themed(theme)
            .with_context_lines(1)
            .with_width(100)
            .with_links(false);
        let mut out = String::new();
        for d in &self.items {
            let src = self
                .sources
                .get(&d.file)
                .cloned()
                .unwrap_or_else(|| Arc::from(""));
            // the `╭─[file:line:col]` header names the place; long lines are cut around it
            let (line, column) = line_col(&src, d.span.start);
            let mut spans = vec![d.span];
            spans.extend(d.related.iter().map(|(s, _)| *s));
            let (text, spans) = windowed(&src, &spans);
            let r = Rendered {
                d,
                src: Snippet {
                    name: d.file.clone(),
                    text,
                    primary: spans[0],
                    at: (line - 1, column - 1),
                },
                spans,
            };
            if handler.render_report(&mut out, &r).is_err() {
                out.push_str(&format!(
                    "{}[{}]: {}\n",
                    level_word(d.level),
                    d.code,
                    d.message
                ));
            }
        }
        out
    }
    /// Renders one JSON object per line: code, level, message, file, line, column, end_line,
    /// end_column (1-based), label, help, and `related` (line, column, label of the other
    /// places shown) when there are any.
    pub fn render_json(&self) -> String {
        let mut out = String::new();
        for d in &self.items {
            let src = self
                .sources
                .get(&d.file)
                .cloned()
                .unwrap_or_else(|| Arc::from(""));
            let (line, column) = line_col(&src, d.span.start);
            let (end_line, end_column) = line_col(&src, d.span.end);
            let v = JsonDiag {
                code: d.code.as_str(),
                level: d.level,
                message: &d.message,
                file: &d.file,
                line,
                column,
                end_line,
                end_column,
                label: d.label.as_deref(),
                help: d.help.as_deref(),
                related: d
                    .related
                    .iter()
                    .map(|(s, label)| {
                        let (line, column) = line_col(&src, s.start);
                        JsonPlace {
                            line,
                            column,
                            label,
                        }
                    })
                    .collect(),
            };
            match serde_json::to_string(&v) {
                Ok(s) => out.push_str(&s),
                Err(e) => out.push_str(&format!("{{\"error\":\"{e}\"}}")),
            }
            out.push('\n');
        }
        out
    }
}

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.render_human(false))
    }
}

impl std::error::Error for Diagnostics {}

fn level_word(l: Level) -> &'static str {
    match l {
        Level::Error => "error",
        Level::Warning => "warning",
    }
}

#[derive(Serialize)]
struct JsonDiag<'a> {
    code: &'a str,
    level: Level,
    message: &'a str,
    file: &'a str,
    line: usize,
    column: usize,
    end_line: usize,
    end_column: usize,
    label: Option<&'a str>,
    help: Option<&'a str>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    related: Vec<JsonPlace<'a>>,
}

/// Another labelled place of a diagnostic, in JSON.
#[derive(Serialize)]
struct JsonPlace<'a> {
    line: usize,
    column: usize,
    label: &'a str,
}

/// A diagnostic joined with its snippet, in the shape miette renders.
struct Rendered<'a> {
    d: &'a Diagnostic,
    src: Snippet,
    /// The primary span, then the related ones, as offsets into the snippet's text.
    spans: Vec<Span>,
}

/// Longest source line shown whole; a longer one is cut to [`WINDOW_CHARS`] around the
/// place a diagnostic points at (or its start), marked with `…`.
const SNIPPET_MAX_CHARS: usize = 160;
/// Characters of a cut line shown.
const WINDOW_CHARS: usize = 100;
/// Of those, how many before the place pointed at.
const WINDOW_BEFORE: usize = 30;

/// The source as shown: long lines cut, with the line and column (0-based) of the primary
/// span in the real source for the `file:line:col` header.
struct Snippet {
    name: String,
    text: String,
    primary: Span,
    at: (usize, usize),
}

impl miette::SourceCode for Snippet {
    fn read_span<'a>(
        &'a self,
        span: &miette::SourceSpan,
        before: usize,
        after: usize,
    ) -> Result<Box<dyn miette::SpanContents<'a> + 'a>, miette::MietteError> {
        let c = self.text.as_str().read_span(span, before, after)?;
        let primary = span.offset() == self.primary.start
            && span.len() == self.primary.end - self.primary.start;
        let (line, column) = if primary && before == 0 && after == 0 {
            self.at
        } else {
            (c.line(), c.column())
        };
        Ok(Box::new(miette::MietteSpanContents::new_named(
            self.name.clone(),
            c.data(),
            *c.span(),
            line,
            column,
            c.line_count(),
        )))
    }
}

/// `src` with every line longer than [`SNIPPET_MAX_CHARS`] cut to a window (around the first
/// of `spans` that starts on it, else its start), and `spans` moved to the cut text (clipped
/// to the window). Line numbers do not change.
fn windowed(src: &str, spans: &[Span]) -> (String, Vec<Span>) {
    if src.lines().all(|l| l.len() <= SNIPPET_MAX_CHARS) {
        return (src.to_string(), spans.to_vec());
    }
    // per line: (start, end before its line break, new start, kept start, kept end, prefix)
    let mut map: Vec<(usize, usize, usize, usize, usize, usize)> = Vec::new();
    let mut out = String::with_capacity(src.len().min(1 << 16));
    let mut start = 0;
    for piece in src.split_inclusive('\n') {
        let body = piece.trim_end_matches(['\n', '\r']);
        let end = start + body.len();
        let new_start = out.len();
        if body.chars().count() <= SNIPPET_MAX_CHARS {
            out.push_str(piece);
            map.push((start, end, new_start, start, end, 0));
        } else {
            let focus = spans
                .iter()
                .map(|s| s.start)
                .find(|&s| s >= start && s <= end)
                .unwrap_or(start);
            let before = body.get(..focus - start).map_or(0, |b| b.chars().count());
            let from = before.saturating_sub(WINDOW_BEFORE);
            let byte = |n: usize| {
                body.char_indices()
                    .nth(n)
                    .map(|(i, _)| start + i)
                    .unwrap_or(end)
            };
            let (a, b) = (byte(from), byte(from + WINDOW_CHARS));
            let prefix = if a > start { "…" } else { "" };
            out.push_str(prefix);
            out.push_str(&src[a..b]);
            if b < end {
                out.push('…');
            }
            out.push_str(&piece[body.len()..]);
            map.push((start, end, new_start, a, b, prefix.len()));
        }
        start += piece.len();
    }
    let total = out.len();
    let at = |off: usize| -> usize {
        let i = map.partition_point(|m| m.0 <= off).saturating_sub(1);
        match map.get(i) {
            Some(&(s, e, ns, a, b, p)) if off <= e || (a, b) == (s, e) => {
                if (a, b) == (s, e) && p == 0 {
                    ns + (off - s)
                } else {
                    ns + p + (off.clamp(a, b) - a)
                }
            }
            Some(&(_, _, ns, a, b, p)) => ns + p + (b - a),
            None => off.min(total),
        }
        .min(total)
    };
    let moved = spans
        .iter()
        .map(|s| {
            let st = at(s.start);
            Span::new(st, at(s.end).max(st))
        })
        .collect();
    (out, moved)
}

impl fmt::Debug for Rendered<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.d.message)
    }
}

impl fmt::Display for Rendered<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.d.message)
    }
}

impl std::error::Error for Rendered<'_> {}

impl miette::Diagnostic for Rendered<'_> {
    fn code<'b>(&'b self) -> Option<Box<dyn fmt::Display + 'b>> {
        Some(Box::new(self.d.code.as_str()))
    }
    fn severity(&self) -> Option<miette::Severity> {
        Some(match self.d.level {
            Level::Error => miette::Severity::Error,
            Level::Warning => miette::Severity::Warning,
        })
    }
    fn help<'b>(&'b self) -> Option<Box<dyn fmt::Display + 'b>> {
        self.d
            .help
            .as_ref()
            .map(|h| Box::new(h.as_str()) as Box<dyn fmt::Display>)
    }
    fn source_code(&self) -> Option<&dyn miette::SourceCode> {
        Some(&self.src as &dyn miette::SourceCode)
    }
    fn labels(&self) -> Option<Box<dyn Iterator<Item = miette::LabeledSpan> + '_>> {
        let len = self.src.text.len();
        let labels = std::iter::once(self.d.label.clone())
            .chain(self.d.related.iter().map(|(_, l)| Some(l.clone())))
            .zip(&self.spans)
            .enumerate()
            .map(move |(i, (label, span))| {
                let start = span.start.min(len);
                let end = span.end.clamp(start, len);
                if i == 0 {
                    miette::LabeledSpan::new_primary_with_span(label, (start, end - start))
                } else {
                    miette::LabeledSpan::new(label, start, end - start)
                }
            });
        Some(Box::new(labels))
    }
}

/// The closest candidate to `name` (edit distance ≤ max(1, len/3)), for "did you mean".
pub fn did_you_mean<'a, I: IntoIterator<Item = &'a str>>(
    name: &str,
    candidates: I,
) -> Option<&'a str> {
    let n = name.chars().count();
    let limit = if n >= 4 { (n / 3).max(2) } else { 1 };
    let mut best: Option<(usize, &str)> = None;
    for c in candidates {
        let d = levenshtein(name, c);
        if d <= limit && best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, c));
        }
    }
    best.map(|(_, c)| c)
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.chars().enumerate() {
        cur[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cost = usize::from(ca != *cb);
            cur[j + 1] = (prev[j] + cost).min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_col_counts_chars() {
        let s = "ab\n°c d";
        assert_eq!(line_col(s, 0), (1, 1));
        assert_eq!(line_col(s, 3), (2, 1));
        assert_eq!(line_col(s, 6), (2, 3));
    }

    #[test]
    fn suggestions() {
        assert_eq!(
            did_you_mean("sped_mps", ["speed_mps", "lane"]),
            Some("speed_mps")
        );
        assert_eq!(did_you_mean("xyz", ["speed_mps", "lane"]), None);
    }

    #[test]
    fn codes_are_unique() {
        let mut seen = std::collections::BTreeSet::new();
        for c in Code::ALL {
            assert!(seen.insert(c.as_str()), "duplicate {}", c);
        }
    }
}
