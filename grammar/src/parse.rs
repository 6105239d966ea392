//! Text → AST: runs the pest grammar (`rules.pest`; this is the only module that imports pest)
//! and lowers the parse tree into [`crate::ast`], with spans. Enforces the input-size and
//! nesting-depth limits before pest runs, so hostile input gets an error, not a stack overflow.

use crate::ast::*;
use crate::diag::{Code, Diagnostic, Diagnostics};
use crate::schema;
use crate::syntax;
use pest::iterators::Pair;
use pest::Parser as _;

/// Largest accepted rule file, in bytes.
pub const MAX_INPUT_BYTES: usize = 8 << 20;
/// Deepest accepted bracket nesting, and deepest accepted expression tree.
pub const MAX_DEPTH: usize = 64;

mod generated {
    #![allow(missing_docs)]
    #[derive(pest_derive::Parser)]
    #[grammar = "rules.pest"]
    pub(super) struct RuleParser;
}
use generated::{Rule, RuleParser};

/// Parses the text `src` of the file called `name` into a tree, or the syntax diagnostics.
pub fn parse_str(name: &str, src: &str) -> Result<File, Diagnostics> {
    let mut diags = Diagnostics::new();
    diags.add_source(name, src);
    if src.len() > MAX_INPUT_BYTES {
        diags.push(
            Diagnostic::new(
                Code::TooLarge,
                name,
                Span::new(0, 0),
                format!(
                    "file is {} bytes, more than the limit of {} bytes",
                    src.len(),
                    MAX_INPUT_BYTES
                ),
            )
            .help("split the rules into several files joined with `include`"),
        );
        return Err(diags);
    }
    if let Some(span) = too_deep(src) {
        diags.push(
            Diagnostic::new(
                Code::TooDeep,
                name,
                span,
                format!("brackets nested more than {MAX_DEPTH} deep"),
            )
            .label("too deep here")
            .help("name intermediate results with parameters or split the condition"),
        );
        return Err(diags);
    }
    let pairs = match RuleParser::parse(Rule::file, src) {
        Ok(p) => p,
        Err(e) => {
            diags.push(syntax_error(name, src, e));
            return Err(diags);
        }
    };
    let mut lw = Lower {
        file: name,
        diags: &mut diags,
        depth: 0,
        too_deep: false,
    };
    let mut items = Vec::new();
    for pair in pairs {
        if pair.as_rule() == Rule::file {
            for p in pair.into_inner() {
                if let Some(item) = lw.item(p) {
                    items.push(item);
                }
            }
        }
    }
    if diags.has_errors() {
        return Err(diags);
    }
    Ok(File {
        name: name.to_string(),
        items,
        comments: comments(src),
        span: Span::new(0, src.len()),
    })
}

/// Finds the first point where brackets nest deeper than [`MAX_DEPTH`] (outside strings and
/// comments).
fn too_deep(src: &str) -> Option<Span> {
    let b = src.as_bytes();
    let mut depth = 0usize;
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' && b[i] != b'\n' {
                    if b[i] == b'\\' {
                        i += 1;
                    }
                    i += 1;
                }
            }
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'(' | b'[' | b'{' => {
                depth += 1;
                if depth > MAX_DEPTH {
                    return Some(Span::new(i, i + 1));
                }
            }
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        i += 1;
    }
    None
}

/// Collects `//` comments (outside strings), marking those that follow code on their line.
pub fn comments(src: &str) -> Vec<Comment> {
    let b = src.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    let mut line_has_code = false;
    while i < b.len() {
        match b[i] {
            b'\n' => line_has_code = false,
            b'"' => {
                line_has_code = true;
                i += 1;
                while i < b.len() && b[i] != b'"' && b[i] != b'\n' {
                    if b[i] == b'\\' {
                        i += 1;
                    }
                    i += 1;
                }
                if i < b.len() && b[i] == b'\n' {
                    continue;
                }
            }
            b'/' if b.get(i + 1) == Some(&b'/') => {
                let start = i;
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
                let text = src[start + 2..i].trim_end_matches('\r').to_string();
                let rest = &src[i..];
                let next_line = rest.strip_prefix('\n').unwrap_or(rest);
                let blank_after = next_line
                    .split('\n')
                    .next()
                    .is_some_and(|l| l.trim().is_empty())
                    && next_line.contains('\n');
                out.push(Comment {
                    text,
                    trailing: line_has_code,
                    blank_after,
                    span: Span::new(start, i),
                });
                continue;
            }
            c if !c.is_ascii_whitespace() => line_has_code = true,
            _ => {}
        }
        i += 1;
    }
    out
}

/// The name shown for a grammar rule in "expected ..." messages.
fn friendly(r: &Rule) -> String {
    let s = match r {
        Rule::EOI => "end of file",
        Rule::item | Rule::include | Rule::site | Rule::param | Rule::rule | Rule::test => {
            syntax::ITEMS_WORD
        }
        Rule::param_set => "a parameter assignment `name = value`",
        Rule::type_name => {
            "a type (`number`, `length`, `speed`, `duration`, `temperature`, `angle`, `percent`, `bool`, `string`)"
        }
        Rule::param_range => "a range `in [lo, hi]`",
        Rule::title
        | Rule::severity
        | Rule::tags
        | Rule::denm
        | Rule::priority
        | Rule::suppress
        | Rule::update_on
        | Rule::match_clause
        | Rule::when
        | Rule::emit
        | Rule::until => "a rule clause (`match`, `when`, `emit`, `until`, `title`, ...)",
        Rule::pair_pattern | Rule::pattern => "an object pattern `o: object(classes)`",
        Rule::class_filter => "a class filter `(car, truck)`",
        Rule::field_init => "a field `name: value`",
        Rule::expr
        | Rule::and_expr
        | Rule::not_expr
        | Rule::cmp_expr
        | Rule::sum
        | Rule::product
        | Rule::unary
        | Rule::postfix
        | Rule::window
        | Rule::paren => "an expression",
        Rule::cmp_op => "a comparison (`<`, `<=`, `==`, `!=`, `>=`, `>`)",
        Rule::hysteresis => "`above`/`below` ... `release`",
        Rule::add_op => "`+` or `-`",
        Rule::mul_op => "`*` or `/`",
        Rule::neg => "`-`",
        Rule::field_access => "`.field`",
        Rule::index => "`[index]`",
        Rule::list => "a list `[a, b]`",
        Rule::boolean => "`true` or `false`",
        Rule::name => "a name",
        Rule::call => "a function call",
        Rule::call_args => "function arguments",
        Rule::agg_for => "`for x: object ...`",
        Rule::agg_over => "`over DURATION`",
        Rule::object_set => "an object set `x: object(...) where ...`",
        Rule::set_scope | Rule::scope_zone | Rule::scope_lane | Rule::scope_radius => {
            "`in zone`, `in lane` or `within R of`"
        }
        Rule::temporal => "`for D { ... }` or `within D { ... }`",
        Rule::at_least => "`at least P`",
        Rule::combinator => "`all_of`, `any_of` or `k_of(k)`",
        Rule::t_params
        | Rule::t_clock
        | Rule::t_frames
        | Rule::t_frame
        | Rule::t_repeat
        | Rule::t_expect => "a test statement (`params`, `clock`, `frames`, `at`, `every`, `expect`)",
        Rule::frame_body => "a frame `{ object \"id\" { ... } }`",
        Rule::record => "a record `object \"id\" { ... }`",
        Rule::context_lit => "`context { ... }`",
        Rule::expect_not => "`not`",
        Rule::t_at | Rule::t_before | Rule::t_after | Rule::t_between => {
            "a time (`at`, `before`, `after`, `between`)"
        }
        Rule::times => "`N times`",
        Rule::with => "`with { ... }`",
        Rule::quantity => "a number with a unit",
        Rule::unit => "a unit (`m`, `km`, `m/s`, `km/h`, `s`, `ms`, `min`, `°C`, `deg`, `%`)",
        Rule::number => "a number",
        Rule::int => "an integer",
        Rule::string | Rule::string_inner => "a string",
        Rule::ident => "a name",
        Rule::field_name => "a field name",
        Rule::file => "a rule file",
        Rule::WHITESPACE | Rule::COMMENT => "whitespace",
        other => {
            let s = format!("{other:?}");
            return match s.strip_prefix("k_") {
                Some(w) => format!("`{w}`"),
                None => s,
            };
        }
    };
    s.to_string()
}

fn syntax_error(name: &str, src: &str, e: pest::error::Error<Rule>) -> Diagnostic {
    let pos = match e.location {
        pest::error::InputLocation::Pos(p) => p,
        pest::error::InputLocation::Span((s, _)) => s,
    };
    let (positives, negatives) = match &e.variant {
        pest::error::ErrorVariant::ParsingError {
            positives,
            negatives,
        } => (positives.clone(), negatives.clone()),
        pest::error::ErrorVariant::CustomError { .. } => (vec![], vec![]),
    };
    syntax::diagnostic(
        name,
        src,
        pos,
        positives.iter().map(friendly).collect(),
        negatives.iter().map(friendly).collect(),
    )
}

/// The node's bytes, without the whitespace and comments pest's implicit skip took after its
/// last token (a rule ending in an optional or repeated part that matched nothing keeps what
/// was skipped before it), so a diagnostic marks the node itself, not the lines after it.
fn span_of(p: &Pair<'_, Rule>) -> Span {
    let s = p.as_span();
    Span::new(s.start(), s.start() + tight_len(s.as_str()))
}

/// The length of `text` without trailing whitespace and `//` comments.
fn tight_len(text: &str) -> usize {
    let mut t = text.trim_end_matches([' ', '\t', '\r', '\n']);
    loop {
        let line_start = t.rfind('\n').map_or(0, |i| i + 1);
        let Some(c) = comment_start(&t[line_start..]) else {
            return t.len();
        };
        t = t[..line_start + c].trim_end_matches([' ', '\t', '\r', '\n']);
    }
}

/// Where a `//` comment starts in one line, outside string literals.
fn comment_start(line: &str) -> Option<usize> {
    let b = line.as_bytes();
    let mut in_string = false;
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'\\' if in_string => i += 1,
            b'"' => in_string = !in_string,
            b'/' if !in_string && b.get(i + 1) == Some(&b'/') => return Some(i),
            _ => {}
        }
        i += 1;
    }
    None
}

fn is_kw(r: Rule) -> bool {
    matches!(
        r,
        Rule::k_above
            | Rule::k_after
            | Rule::k_all_of
            | Rule::k_and
            | Rule::k_any_of
            | Rule::k_at
            | Rule::k_before
            | Rule::k_below
            | Rule::k_between
            | Rule::k_cause
            | Rule::k_clock
            | Rule::k_context
            | Rule::k_denm
            | Rule::k_emit
            | Rule::k_every
            | Rule::k_expect
            | Rule::k_fired
            | Rule::k_for
            | Rule::k_frames
            | Rule::k_from
            | Rule::k_in
            | Rule::k_include
            | Rule::k_k_of
            | Rule::k_lane
            | Rule::k_least
            | Rule::k_match
            | Rule::k_not
            | Rule::k_object
            | Rule::k_of
            | Rule::k_or
            | Rule::k_over
            | Rule::k_param
            | Rule::k_params
            | Rule::k_period
            | Rule::k_priority
            | Rule::k_release
            | Rule::k_rule
            | Rule::k_severity
            | Rule::k_site
            | Rule::k_start
            | Rule::k_sub_cause
            | Rule::k_suppress
            | Rule::k_tags
            | Rule::k_test
            | Rule::k_times
            | Rule::k_title
            | Rule::k_to
            | Rule::k_until
            | Rule::k_update
            | Rule::k_on
            | Rule::k_change
            | Rule::k_when
            | Rule::k_where
            | Rule::k_with
            | Rule::k_within
            | Rule::k_zone
    )
}

/// Inner pairs that are not bare keywords.
fn inner(p: Pair<'_, Rule>) -> Vec<Pair<'_, Rule>> {
    p.into_inner().filter(|q| !is_kw(q.as_rule())).collect()
}

struct Lower<'a> {
    file: &'a str,
    diags: &'a mut Diagnostics,
    depth: usize,
    too_deep: bool,
}

impl Lower<'_> {
    fn err(&mut self, code: Code, span: Span, msg: impl Into<String>) -> &mut Diagnostic {
        self.diags.push(Diagnostic::new(code, self.file, span, msg));
        let n = self.diags.items.len();
        // push may fold a duplicate; the last item is then the earlier equal one
        &mut self.diags.items[n - 1]
    }

    fn ident(&self, p: Pair<'_, Rule>) -> Ident {
        Ident {
            name: p.as_str().to_string(),
            span: span_of(&p),
        }
    }

    fn string(&mut self, p: Pair<'_, Rule>) -> Spanned<String> {
        let span = span_of(&p);
        let raw = p
            .into_inner()
            .next()
            .map(|q| q.as_str().to_string())
            .unwrap_or_default();
        let mut out = String::with_capacity(raw.len());
        let mut chars = raw.char_indices();
        while let Some((i, c)) = chars.next() {
            if c != '\\' {
                out.push(c);
                continue;
            }
            match chars.next() {
                Some((_, 'n')) => out.push('\n'),
                Some((_, 't')) => out.push('\t'),
                Some((_, '"')) => out.push('"'),
                Some((_, '\\')) => out.push('\\'),
                Some((_, other)) => {
                    let at = span.start + 1 + i;
                    let d = self.err(
                        Code::BadEscape,
                        Span::new(at, at + 1 + other.len_utf8()),
                        format!("unknown escape `\\{other}` in a string"),
                    );
                    d.help = Some("the escapes are `\\\"`, `\\\\`, `\\n` and `\\t`".into());
                }
                None => {}
            }
        }
        Spanned { value: out, span }
    }

    fn item(&mut self, p: Pair<'_, Rule>) -> Option<Item> {
        let span = span_of(&p);
        match p.as_rule() {
            Rule::include => {
                let s = inner(p).into_iter().next()?;
                Some(Item::Include(Include {
                    path: self.string(s),
                    span,
                }))
            }
            Rule::site => {
                let mut it = inner(p).into_iter();
                let path = self.string(it.next()?);
                let overrides = it.filter_map(|q| self.param_set(q)).collect();
                Some(Item::Site(Site {
                    path,
                    overrides,
                    span,
                }))
            }
            Rule::param => {
                let mut it = inner(p).into_iter();
                let name = self.ident(it.next()?);
                let tp = it.next()?;
                let ty = Spanned {
                    value: type_of_keyword(tp.as_str()).unwrap_or(Type::Number),
                    span: span_of(&tp),
                };
                let default = self.expr_any(it.next()?)?;
                let range = match it.next() {
                    Some(r) => {
                        let rspan = span_of(&r);
                        let mut ri = inner(r).into_iter();
                        let lo = self.expr_any(ri.next()?)?;
                        let hi = self.expr_any(ri.next()?)?;
                        Some(Range {
                            lo,
                            hi,
                            span: rspan,
                        })
                    }
                    None => None,
                };
                Some(Item::Param(Param {
                    name,
                    ty,
                    default,
                    range,
                    span,
                }))
            }
            Rule::rule => self.rule(p).map(Item::Rule),
            Rule::test => self.test(p).map(Item::Test),
            _ => None,
        }
    }

    fn param_set(&mut self, p: Pair<'_, Rule>) -> Option<ParamSet> {
        let span = span_of(&p);
        let mut it = inner(p).into_iter();
        let name = self.ident(it.next()?);
        let value = self.expr_any(it.next()?)?;
        Some(ParamSet { name, value, span })
    }

    fn dup(&mut self, what: &str, span: Span) {
        let d = self.err(
            Code::DuplicateClause,
            span,
            format!("`{what}` is written twice in this rule"),
        );
        d.label = Some("second one".into());
        d.help = Some(format!("keep one `{what}` clause"));
    }

    fn rule(&mut self, p: Pair<'_, Rule>) -> Option<Rule_> {
        let span = span_of(&p);
        let mut it = inner(p).into_iter();
        let name = self.ident(it.next()?);
        let mut meta = RuleMeta::default();
        let mut matches = None;
        let mut when: Option<Expr> = None;
        let mut when_failed = false;
        let mut emit = None;
        let mut until = None;
        let mut seen_tags = false;
        for c in it {
            let cspan = span_of(&c);
            let which = c.as_rule();
            let kw = match which {
                Rule::title => "title",
                Rule::severity => "severity",
                Rule::tags => "tags",
                Rule::denm => "denm",
                Rule::priority => "priority",
                Rule::suppress => "suppress",
                Rule::update_on => "update",
                Rule::match_clause => "match",
                Rule::when => "when",
                Rule::emit => "emit",
                Rule::until => "until",
                _ => continue,
            };
            let present = match which {
                Rule::title => meta.title.is_some(),
                Rule::severity => meta.severity.is_some(),
                Rule::tags => seen_tags,
                Rule::denm => meta.denm.is_some(),
                Rule::priority => meta.priority.is_some(),
                Rule::suppress => meta.suppress.is_some(),
                Rule::update_on => !meta.update_on.is_empty(),
                Rule::match_clause => matches.is_some(),
                Rule::when => when.is_some(),
                Rule::emit => emit.is_some(),
                _ => until.is_some(),
            };
            if present {
                self.dup(kw, cspan);
                continue;
            }
            let parts = inner(c);
            match which {
                Rule::title => {
                    if let Some(s) = parts.into_iter().next() {
                        meta.title = Some(self.string(s));
                    }
                }
                Rule::severity => {
                    if let Some(s) = parts.into_iter().next() {
                        let sp = span_of(&s);
                        let v = match s.as_str() {
                            "info" => Some(Severity::Info),
                            "warning" => Some(Severity::Warning),
                            "major" => Some(Severity::Major),
                            "critical" => Some(Severity::Critical),
                            other => {
                                let sugg = crate::diag::did_you_mean(
                                    other,
                                    ["info", "warning", "major", "critical"],
                                );
                                let d = self.err(
                                    Code::UnknownSeverity,
                                    sp,
                                    format!("unknown severity `{other}`"),
                                );
                                d.help = Some(match sugg {
                                    Some(s) => format!("did you mean `{s}`?"),
                                    None => "use `info`, `warning`, `major` or `critical`".into(),
                                });
                                None
                            }
                        };
                        if let Some(value) = v {
                            meta.severity = Some(Spanned { value, span: sp });
                        }
                    }
                }
                Rule::tags => {
                    seen_tags = true;
                    meta.tags = parts.into_iter().map(|s| self.string(s)).collect();
                }
                Rule::denm => {
                    meta.denm = self.denm(parts, cspan);
                }
                Rule::priority => {
                    if let Some(n) = parts.into_iter().next() {
                        let sp = span_of(&n);
                        match n.as_str().parse::<i64>() {
                            Ok(v) => meta.priority = Some(Spanned { value: v, span: sp }),
                            Err(_) => {
                                self.err(
                                    Code::BadNumber,
                                    sp,
                                    format!("priority `{}` is out of range", n.as_str()),
                                );
                            }
                        }
                    }
                }
                Rule::suppress => {
                    if let Some(e) = parts.into_iter().next() {
                        meta.suppress = self.expr_any(e);
                    }
                }
                Rule::update_on => {
                    meta.update_on = parts
                        .into_iter()
                        .filter(|p| p.as_rule() == Rule::ident)
                        .map(|p| self.ident(p))
                        .collect();
                }
                Rule::match_clause => {
                    matches = self.match_clause(parts, cspan);
                }
                Rule::when => {
                    if let Some(e) = parts.into_iter().next() {
                        when = self.expr_any(e);
                        // a condition that did not lower has its own error: not "no `when`"
                        when_failed = when.is_none();
                    }
                }
                Rule::emit => {
                    let mut pi = parts.into_iter();
                    if let Some(ev) = pi.next() {
                        let event = self.ident(ev);
                        let fields = self.field_inits(pi);
                        emit = Some(Emit {
                            event,
                            fields,
                            span: cspan,
                        });
                    }
                }
                _ => {
                    if let Some(e) = parts.into_iter().next() {
                        until = self.expr_any(e);
                    }
                }
            }
        }
        let when = match when {
            Some(w) => w,
            None if when_failed => return None,
            None => {
                let d = self.err(
                    Code::MissingWhen,
                    name.span,
                    format!("rule `{}` has no `when` clause", name.name),
                );
                d.help = Some("add `when CONDITION` saying when the rule fires".into());
                return None;
            }
        };
        Some(Rule_ {
            name,
            meta,
            matches,
            when,
            emit,
            until,
            span,
        })
    }

    fn denm(&mut self, parts: Vec<Pair<'_, Rule>>, span: Span) -> Option<Denm> {
        let mut it = parts.into_iter();
        let c = it.next()?;
        let csp = span_of(&c);
        let (cause, cause_name) = if c.as_rule() == Rule::int {
            (self.code_u8(c.as_str(), csp, "cause")?, None)
        } else {
            let id = self.ident(c);
            match schema::denm_cause(&id.name) {
                Some(v) => (v, Some(id)),
                None => {
                    let sugg = crate::diag::did_you_mean(
                        &id.name,
                        schema::DENM_CAUSES.iter().map(|(n, _)| *n),
                    );
                    let d = self.err(
                        Code::UnknownDenmCause,
                        csp,
                        format!("unknown DENM cause `{}`", id.name),
                    );
                    d.help = Some(match sugg {
                        Some(s) => format!("did you mean `{s}`?"),
                        None => "write the cause code as a number, e.g. `denm cause 94`".into(),
                    });
                    return None;
                }
            }
        };
        let sub_cause = match it.next() {
            Some(s) => {
                let ssp = span_of(&s);
                Some(Spanned {
                    value: self.code_u8(s.as_str(), ssp, "sub-cause")?,
                    span: ssp,
                })
            }
            None => None,
        };
        Some(Denm {
            cause: Spanned {
                value: cause,
                span: csp,
            },
            cause_name,
            sub_cause,
            span,
        })
    }

    fn code_u8(&mut self, s: &str, span: Span, what: &str) -> Option<u8> {
        match s.parse::<u8>() {
            Ok(v) => Some(v),
            Err(_) => {
                let d = self.err(
                    Code::UnknownDenmCause,
                    span,
                    format!("DENM {what} code `{s}` is not in 0..=255"),
                );
                d.help = Some("DENM cause and sub-cause codes are integers 0 to 255".into());
                None
            }
        }
    }

    fn class_filter(&self, p: Option<Pair<'_, Rule>>) -> Vec<Ident> {
        match p {
            Some(cf) => inner(cf).into_iter().map(|c| self.ident(c)).collect(),
            None => Vec::new(),
        }
    }

    fn match_clause(&mut self, parts: Vec<Pair<'_, Rule>>, span: Span) -> Option<Match> {
        let mut patterns = Vec::new();
        let mut unordered = false;
        for p in parts {
            let psp = span_of(&p);
            match p.as_rule() {
                Rule::pair_pattern => {
                    unordered = true;
                    let mut it = inner(p).into_iter();
                    let a = self.ident(it.next()?);
                    let b = self.ident(it.next()?);
                    let classes = self.class_filter(it.next());
                    patterns.push(ObjectPattern {
                        binding: a,
                        classes: classes.clone(),
                        span: psp,
                    });
                    patterns.push(ObjectPattern {
                        binding: b,
                        classes,
                        span: psp,
                    });
                }
                Rule::pattern => {
                    let mut it = inner(p).into_iter();
                    let binding = self.ident(it.next()?);
                    let classes = self.class_filter(it.next());
                    patterns.push(ObjectPattern {
                        binding,
                        classes,
                        span: psp,
                    });
                }
                _ => {}
            }
        }
        if patterns.len() == 2 && patterns[0].binding.name == patterns[1].binding.name {
            let b = patterns[1].binding.clone();
            let d = self.err(
                Code::DuplicateBinding,
                b.span,
                format!("`{}` is bound twice in this `match`", b.name),
            );
            d.help = Some("give the two objects different names, e.g. `a` and `b`".into());
            return None;
        }
        Some(Match {
            patterns,
            unordered,
            span,
        })
    }

    fn field_inits<'i, I: Iterator<Item = Pair<'i, Rule>>>(&mut self, it: I) -> Vec<FieldInit> {
        let mut out = Vec::new();
        for f in it {
            if f.as_rule() != Rule::field_init {
                continue;
            }
            let span = span_of(&f);
            let mut fi = inner(f).into_iter();
            let (Some(n), Some(v)) = (fi.next(), fi.next()) else {
                continue;
            };
            let name = self.ident(n);
            if let Some(value) = self.expr_any(v) {
                out.push(FieldInit { name, value, span });
            }
        }
        out
    }

    // ---- expressions ----

    fn enter(&mut self, span: Span) -> bool {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            if !self.too_deep {
                self.too_deep = true;
                let d = self.err(
                    Code::TooDeep,
                    span,
                    format!("expression nested more than {MAX_DEPTH} deep"),
                );
                d.help =
                    Some("split long chains of operators, or name parts with parameters".into());
            }
            return false;
        }
        true
    }

    fn leave(&mut self) {
        self.depth -= 1;
    }

    /// Lowers any expression-level pair.
    fn expr_any(&mut self, p: Pair<'_, Rule>) -> Option<Expr> {
        let span = span_of(&p);
        // levels of the grammar that only pass one child through make no tree node
        let pass = matches!(
            p.as_rule(),
            Rule::expr
                | Rule::and_expr
                | Rule::not_expr
                | Rule::cmp_expr
                | Rule::sum
                | Rule::product
                | Rule::unary
                | Rule::postfix
                | Rule::window
        ) && p.clone().into_inner().nth(1).is_none();
        if pass {
            // descend without recursing: one stack frame for a whole pass-through run
            let mut q = p;
            loop {
                let pass_q = matches!(
                    q.as_rule(),
                    Rule::expr
                        | Rule::and_expr
                        | Rule::not_expr
                        | Rule::cmp_expr
                        | Rule::sum
                        | Rule::product
                        | Rule::unary
                        | Rule::postfix
                        | Rule::window
                ) && q.clone().into_inner().nth(1).is_none();
                if !pass_q {
                    return self.expr_any(q);
                }
                q = q.into_inner().next()?;
            }
        }
        if !self.enter(span) {
            self.leave();
            return None;
        }
        let r = self.expr_inner(p, span);
        self.leave();
        r
    }

    fn fold_binary(
        &mut self,
        parts: Vec<Pair<'_, Rule>>,
        op_of: impl Fn(&Pair<'_, Rule>) -> Option<BinaryOp>,
    ) -> Option<Expr> {
        let mut it = parts.into_iter();
        let mut acc = self.expr_any(it.next()?)?;
        let mut chain = 0usize;
        while let Some(opp) = it.next() {
            let op = op_of(&opp)?;
            let rhs = self.expr_any(it.next()?)?;
            chain += 1;
            if chain + self.depth > MAX_DEPTH {
                let sp = acc.span.to(rhs.span);
                if !self.too_deep {
                    self.too_deep = true;
                    let d = self.err(
                        Code::TooDeep,
                        sp,
                        format!("a chain of more than {MAX_DEPTH} operators"),
                    );
                    d.help = Some(
                        "split the condition into several rules or use `all_of`/`any_of`".into(),
                    );
                }
                return None;
            }
            let span = acc.span.to(rhs.span);
            acc = Expr {
                kind: ExprKind::Binary {
                    op,
                    lhs: Box::new(acc),
                    rhs: Box::new(rhs),
                },
                span,
            };
        }
        Some(acc)
    }

    fn expr_inner(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        match p.as_rule() {
            Rule::expr => self.lower_or(p, span),
            Rule::and_expr => self.lower_and(p, span),
            Rule::not_expr => self.lower_not(p, span),
            Rule::cmp_expr => self.lower_cmp(p, span),
            Rule::sum | Rule::product => self.lower_arith(p, span),
            Rule::unary => self.lower_neg(p, span),
            Rule::postfix => self.lower_postfix(p, span),
            Rule::window => self.expr_any(p.into_inner().next()?),
            Rule::paren => self.lower_paren(p, span),
            Rule::quantity => self.lower_quantity(p, span),
            Rule::number => self.lower_number(p, span),
            Rule::boolean => Some(Expr {
                kind: ExprKind::Literal(Literal::Bool(p.as_str() == "true")),
                span,
            }),
            Rule::string => self.lower_string(p, span),
            Rule::list => self.lower_list(p, span),
            Rule::name => self.lower_name(p, span),
            Rule::temporal => self.temporal(p, span),
            Rule::combinator => self.lower_combinator(p, span),
            Rule::call => self.call(p, span),
            _ => {
                self.err(Code::Syntax, span, "unexpected expression form");
                None
            }
        }
    }

    /// Lowers `Rule::expr` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_or(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let parts: Vec<_> = p.into_inner().collect();
        self.fold_binary(parts, |q| {
            (q.as_rule() == Rule::k_or).then_some(BinaryOp::Or)
        })
    }

    /// Lowers `Rule::and_expr` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_and(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let parts: Vec<_> = p.into_inner().collect();
        self.fold_binary(parts, |q| {
            (q.as_rule() == Rule::k_and).then_some(BinaryOp::And)
        })
    }

    /// Lowers `Rule::not_expr` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_not(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let parts: Vec<_> = p.into_inner().collect();
        let nots: Vec<Span> = parts
            .iter()
            .filter(|q| q.as_rule() == Rule::k_not)
            .map(span_of)
            .collect();
        let last = parts.into_iter().last()?;
        let mut e = self.expr_any(last)?;
        if nots.len() + self.depth > MAX_DEPTH {
            let d = self.err(
                Code::TooDeep,
                span,
                format!("more than {MAX_DEPTH} nested operators"),
            );
            d.help = Some("remove the repeated `not`".into());
            return None;
        }
        for ns in nots.into_iter().rev() {
            let sp = ns.to(e.span);
            e = Expr {
                kind: ExprKind::Unary {
                    op: UnaryOp::Not,
                    operand: Box::new(e),
                },
                span: sp,
            };
        }
        Some(e)
    }

    /// Lowers `Rule::cmp_expr` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_cmp(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let mut it = p.into_inner();
        let lhs = self.expr_any(it.next()?)?;
        let Some(op) = it.next() else {
            return Some(lhs);
        };
        match op.as_rule() {
            Rule::cmp_op => {
                let bop = match op.as_str() {
                    "==" => BinaryOp::Eq,
                    "!=" => BinaryOp::Ne,
                    "<" => BinaryOp::Lt,
                    "<=" => BinaryOp::Le,
                    ">" => BinaryOp::Gt,
                    _ => BinaryOp::Ge,
                };
                let rhs = self.expr_any(it.next()?)?;
                Some(Expr {
                    kind: ExprKind::Binary {
                        op: bop,
                        lhs: Box::new(lhs),
                        rhs: Box::new(rhs),
                    },
                    span,
                })
            }
            Rule::k_in => {
                let rhs = self.expr_any(it.next()?)?;
                Some(Expr {
                    kind: ExprKind::Binary {
                        op: BinaryOp::In,
                        lhs: Box::new(lhs),
                        rhs: Box::new(rhs),
                    },
                    span,
                })
            }
            Rule::hysteresis => {
                let mut hi = op.into_inner();
                let dir = match hi.next()?.as_rule() {
                    Rule::k_above => HysteresisDir::Above,
                    _ => HysteresisDir::Below,
                };
                let rest: Vec<_> = hi.filter(|q| !is_kw(q.as_rule())).collect();
                let mut ri = rest.into_iter();
                let threshold = self.expr_any(ri.next()?)?;
                let release = self.expr_any(ri.next()?)?;
                Some(Expr {
                    kind: ExprKind::Hysteresis {
                        value: Box::new(lhs),
                        direction: dir,
                        threshold: Box::new(threshold),
                        release: Box::new(release),
                    },
                    span,
                })
            }
            _ => Some(lhs),
        }
    }

    /// Lowers `Rule::sum | Rule::product` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_arith(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let parts: Vec<_> = p.into_inner().collect();
        self.fold_binary(parts, |q| match q.as_str() {
            "+" => Some(BinaryOp::Add),
            "-" => Some(BinaryOp::Sub),
            "*" => Some(BinaryOp::Mul),
            "/" => Some(BinaryOp::Div),
            _ => None,
        })
    }

    /// Lowers `Rule::unary` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_neg(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let parts: Vec<_> = p.into_inner().collect();
        let negs: Vec<Span> = parts
            .iter()
            .filter(|q| q.as_rule() == Rule::neg)
            .map(span_of)
            .collect();
        let last = parts.into_iter().last()?;
        let mut e = self.expr_any(last)?;
        if negs.len() + self.depth > MAX_DEPTH {
            let d = self.err(
                Code::TooDeep,
                span,
                format!("more than {MAX_DEPTH} nested operators"),
            );
            d.help = Some("remove the repeated `-`".into());
            return None;
        }
        for ns in negs.into_iter().rev() {
            let sp = ns.to(e.span);
            e = Expr {
                kind: ExprKind::Unary {
                    op: UnaryOp::Neg,
                    operand: Box::new(e),
                },
                span: sp,
            };
        }
        Some(e)
    }

    /// Lowers `Rule::postfix` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_postfix(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let mut it = p.into_inner();
        let mut e = self.expr_any(it.next()?)?;
        let mut chain = 0usize;
        for post in it {
            let psp = span_of(&post);
            chain += 1;
            if chain + self.depth > MAX_DEPTH {
                let d = self.err(
                    Code::TooDeep,
                    e.span.to(psp),
                    format!("a chain of more than {MAX_DEPTH} `.field` or `[index]`"),
                );
                d.help = Some("records have flat fields: `o.speed_mps`, `o.u[0]`".into());
                return None;
            }
            let sp = e.span.to(psp);
            match post.as_rule() {
                Rule::field_access => {
                    let f = post.into_inner().next()?;
                    let field = self.ident(f);
                    e = Expr {
                        kind: ExprKind::Field {
                            base: Box::new(e),
                            field,
                        },
                        span: sp,
                    };
                }
                Rule::index => {
                    let ix = post.into_inner().next()?;
                    let index = self.expr_any(ix)?;
                    e = Expr {
                        kind: ExprKind::Index {
                            base: Box::new(e),
                            index: Box::new(index),
                        },
                        span: sp,
                    };
                }
                _ => {}
            }
        }
        Some(e)
    }

    /// Lowers `Rule::paren` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_paren(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let e = self.expr_any(p.into_inner().next()?)?;
        // keep the inner span: parentheses are layout, not meaning
        Some(e)
    }

    /// Lowers `Rule::quantity` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_quantity(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let mut it = p.into_inner();
        let n = it.next()?;
        let u = it.next()?;
        let value = self.number(n.as_str(), span_of(&n))?;
        let unit = unit_of(u.as_str())?;
        Some(Expr {
            kind: ExprKind::Literal(Literal::Quantity(Quantity {
                value,
                unit,
                si: unit.to_si(value),
            })),
            span,
        })
    }

    /// Lowers `Rule::number` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_number(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let v = self.number(p.as_str(), span)?;
        Some(Expr {
            kind: ExprKind::Literal(Literal::Number(v)),
            span,
        })
    }

    /// Lowers `Rule::string` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_string(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let s = self.string(p);
        Some(Expr {
            kind: ExprKind::Literal(Literal::String(s.value)),
            span,
        })
    }

    /// Lowers `Rule::list` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_list(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let mut items = Vec::new();
        for q in p.into_inner() {
            items.push(self.expr_any(q)?);
        }
        Some(Expr {
            kind: ExprKind::List(items),
            span,
        })
    }

    /// Lowers `Rule::name` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_name(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let id = self.ident(p.into_inner().next()?);
        Some(Expr {
            kind: ExprKind::Name(id),
            span,
        })
    }

    /// Lowers `Rule::combinator` (its own function: small stack frames in deep nesting).
    #[inline(never)]
    fn lower_combinator(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let _ = span;
        let mut it = p.into_inner();
        let head = it.next()?;
        let kind = match head.as_rule() {
            Rule::k_all_of => CombinatorKind::AllOf,
            Rule::k_any_of => CombinatorKind::AnyOf,
            _ => {
                let k = self.expr_any(it.next()?)?;
                CombinatorKind::KOf(Box::new(k))
            }
        };
        let mut items = Vec::new();
        for q in it {
            items.push(self.expr_any(q)?);
        }
        Some(Expr {
            kind: ExprKind::Combinator { kind, items },
            span,
        })
    }

    fn number(&mut self, s: &str, span: Span) -> Option<f64> {
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Some(v),
            _ => {
                let d = self.err(
                    Code::BadNumber,
                    span,
                    format!("number `{s}` is too large to represent"),
                );
                d.help = Some("numbers must be finite 64-bit floating-point values".into());
                None
            }
        }
    }

    fn temporal(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let mut it = p.into_inner();
        let head = it.next()?;
        let is_for = head.as_rule() == Rule::k_for;
        let mut window = None;
        let mut min = None;
        let mut body = None;
        for q in it {
            match q.as_rule() {
                Rule::window => window = Some(Box::new(self.expr_any(q)?)),
                Rule::at_least => {
                    let asp = span_of(&q);
                    let e = inner(q).into_iter().next()?;
                    if !is_for {
                        let d = self.err(
                            Code::BadTemporalForm,
                            asp,
                            "`at least` is only allowed with `for`",
                        );
                        d.help = Some(
                            "write `for D at least P { ... }`; `within D` already means at least once"
                                .into(),
                        );
                        return None;
                    }
                    min = Some(Box::new(self.expr_any(e)?));
                }
                _ => body = Some(Box::new(self.expr_any(q)?)),
            }
        }
        let op = match (is_for, min) {
            (true, Some(min)) => TemporalOp::ForAtLeast { min },
            (true, None) => TemporalOp::For,
            (false, _) => TemporalOp::Within,
        };
        Some(Expr {
            kind: ExprKind::Temporal {
                op,
                window,
                body: body?,
            },
            span,
        })
    }

    fn object_set(&mut self, p: Pair<'_, Rule>) -> Option<ObjectSet> {
        let span = span_of(&p);
        let mut it = inner(p).into_iter().peekable();
        let binding = self.ident(it.next()?);
        let mut classes = Vec::new();
        let mut scope = Scope::All;
        let mut condition = None;
        for q in it {
            match q.as_rule() {
                Rule::class_filter => classes = self.class_filter(Some(q)),
                Rule::set_scope => {
                    let s = q.into_inner().next()?;
                    let r = s.as_rule();
                    let parts = inner(s);
                    scope = match r {
                        Rule::scope_zone => {
                            Scope::Zone(Box::new(self.expr_any(parts.into_iter().next()?)?))
                        }
                        Rule::scope_lane => {
                            Scope::Lane(Box::new(self.expr_any(parts.into_iter().next()?)?))
                        }
                        _ => {
                            let mut pi = parts.into_iter();
                            let radius = Box::new(self.expr_any(pi.next()?)?);
                            let center = Box::new(self.expr_any(pi.next()?)?);
                            Scope::Radius { radius, center }
                        }
                    };
                }
                _ => condition = Some(Box::new(self.expr_any(q)?)),
            }
        }
        Some(ObjectSet {
            binding,
            classes,
            scope,
            condition,
            span,
        })
    }

    fn call(&mut self, p: Pair<'_, Rule>, span: Span) -> Option<Expr> {
        let mut it = p.into_inner();
        let func = self.ident(it.next()?);
        let args_pair = it.next();
        let fname = func.name.clone();
        let agg = match fname.as_str() {
            "min" => Some(AggFunc::Min),
            "max" => Some(AggFunc::Max),
            "avg" => Some(AggFunc::Avg),
            "sum" => Some(AggFunc::Sum),
            "count" => Some(AggFunc::Count),
            _ => None,
        };
        let quant = match fname.as_str() {
            "count" => Some(QuantifierKind::Count),
            "exists" => Some(QuantifierKind::Exists),
            "forall" => Some(QuantifierKind::Forall),
            "objects" => Some(QuantifierKind::Objects),
            _ => None,
        };
        let Some(args_pair) = args_pair else {
            if quant.is_some() && fname != "count" {
                return self.set_required(&func, span);
            }
            return self.plain_call(func, Vec::new(), span);
        };
        let parts: Vec<_> = args_pair.into_inner().collect();
        let first = parts.first()?.as_rule();
        if first == Rule::object_set {
            let set = self.object_set(parts.into_iter().next()?)?;
            return match quant {
                Some(kind) => Some(Expr {
                    kind: ExprKind::Quantifier { kind, set },
                    span,
                }),
                None => {
                    let d = self.err(
                        Code::BadSetUse,
                        set.span,
                        format!("`{fname}` does not take an object set"),
                    );
                    d.help = Some(
                        "object sets go in `count(...)`, `exists(...)`, `forall(...)`, or after `for` in `min/max/avg/sum(VALUE for x: object ...)`"
                            .into(),
                    );
                    None
                }
            };
        }
        let mut pi = parts.into_iter();
        let first_expr = self.expr_any(pi.next()?)?;
        let rest: Vec<_> = pi.collect();
        if let Some(tail) = rest.first() {
            match tail.as_rule() {
                Rule::agg_for | Rule::agg_over => {
                    let tail_rule = tail.as_rule();
                    let tail_span = span_of(tail);
                    let valid = match tail_rule {
                        Rule::agg_for => agg.filter(|a| *a != AggFunc::Count),
                        _ => agg,
                    };
                    let Some(func_kind) = valid else {
                        let d = self.err(
                            Code::NotAnAggregate,
                            func.span,
                            format!(
                                "`{fname}` is not an aggregate; `{}` needs one",
                                if tail_rule == Rule::agg_for {
                                    "for"
                                } else {
                                    "over"
                                }
                            ),
                        );
                        d.help = Some(if fname == "count" {
                            "count objects with `count(x: object ... where c)`".into()
                        } else {
                            "aggregates are `min`, `max`, `avg`, `sum` (and `count` with `over`)"
                                .into()
                        });
                        return None;
                    };
                    let tail = rest.into_iter().next()?;
                    let inner_parts = inner(tail);
                    if tail_rule == Rule::agg_for {
                        let set = self.object_set(inner_parts.into_iter().next()?)?;
                        return Some(Expr {
                            kind: ExprKind::SetAggregate {
                                func: func_kind,
                                value: Box::new(first_expr),
                                set,
                            },
                            span,
                        });
                    }
                    let window = match inner_parts.into_iter().next() {
                        Some(w) => Some(Box::new(self.expr_any(w)?)),
                        None => None,
                    };
                    let _ = tail_span;
                    return Some(Expr {
                        kind: ExprKind::WindowAggregate {
                            func: func_kind,
                            value: Box::new(first_expr),
                            window,
                        },
                        span,
                    });
                }
                _ => {}
            }
        }
        if quant.is_some() && (fname != "count" || rest.is_empty()) {
            if fname == "count" {
                let d = self.err(
                    Code::BadSetUse,
                    first_expr.span,
                    "`count` needs an object set or a window",
                );
                d.help = Some(
                    "write `count(x: object ... where c)` or `count(CONDITION over D)`".into(),
                );
                return None;
            }
            return self.set_required(&func, span);
        }
        let mut args = vec![first_expr];
        for q in rest {
            args.push(self.expr_any(q)?);
        }
        if fname == "rising" || fname == "falling" {
            if args.len() != 1 {
                let d = self.err(
                    Code::ArgCount,
                    span,
                    format!("`{fname}` takes 1 argument, got {}", args.len()),
                );
                d.help = Some(format!("write `{fname}(CONDITION)`"));
                return None;
            }
            let body = args.pop()?;
            return Some(Expr {
                kind: ExprKind::Edge {
                    kind: if fname == "rising" {
                        EdgeKind::Rising
                    } else {
                        EdgeKind::Falling
                    },
                    body: Box::new(body),
                },
                span,
            });
        }
        self.plain_call(func, args, span)
    }

    fn set_required(&mut self, func: &Ident, _span: Span) -> Option<Expr> {
        let d = self.err(
            Code::BadSetUse,
            func.span,
            format!("`{}` needs an object set", func.name),
        );
        d.help = Some(format!(
            "write `{}(x: object(CLASSES) where CONDITION)`",
            func.name
        ));
        None
    }

    fn plain_call(&mut self, func: Ident, args: Vec<Expr>, span: Span) -> Option<Expr> {
        Some(Expr {
            kind: ExprKind::Call { func, args },
            span,
        })
    }

    // ---- tests ----

    fn test(&mut self, p: Pair<'_, Rule>) -> Option<Test> {
        let span = span_of(&p);
        let mut it = inner(p).into_iter();
        let name = self.string(it.next()?);
        let mut body = Vec::new();
        for s in it {
            let ssp = span_of(&s);
            let which = s.as_rule();
            let parts = inner(s);
            let stmt = match which {
                Rule::t_params => TestStmt::Params(
                    parts
                        .into_iter()
                        .filter_map(|q| self.param_set(q))
                        .collect(),
                    ssp,
                ),
                Rule::t_clock => {
                    let mut start = None;
                    let mut period = None;
                    for q in parts {
                        if q.as_rule() == Rule::string {
                            start = Some(self.string(q));
                        } else {
                            period = self.expr_any(q);
                        }
                    }
                    TestStmt::Clock {
                        start,
                        period,
                        span: ssp,
                    }
                }
                Rule::t_frames => TestStmt::Fixture(self.string(parts.into_iter().next()?)),
                Rule::t_frame => {
                    let mut pi = parts.into_iter();
                    let at = self.expr_any(pi.next()?)?;
                    let frame = self.frame_body(at, pi.next()?)?;
                    TestStmt::Frame(frame)
                }
                Rule::t_repeat => {
                    let mut pi = parts.into_iter();
                    let every = self.expr_any(pi.next()?)?;
                    let from = self.expr_any(pi.next()?)?;
                    let to = self.expr_any(pi.next()?)?;
                    let frame = self.frame_body(from.clone(), pi.next()?)?;
                    TestStmt::Repeat {
                        every,
                        from,
                        to,
                        frame,
                        span: ssp,
                    }
                }
                Rule::t_expect => TestStmt::Expect(self.expect(parts, ssp)?),
                _ => continue,
            };
            body.push(stmt);
        }
        Some(Test { name, body, span })
    }

    fn frame_body(&mut self, at: Expr, p: Pair<'_, Rule>) -> Option<Frame> {
        let span = span_of(&p);
        let mut objects = Vec::new();
        let mut context = Vec::new();
        for q in inner(p) {
            let qsp = span_of(&q);
            match q.as_rule() {
                Rule::record => {
                    let mut qi = inner(q).into_iter();
                    let id = self.string(qi.next()?);
                    let fields = self.field_inits(qi);
                    objects.push(RecordLit {
                        id,
                        fields,
                        span: qsp,
                    });
                }
                Rule::context_lit => {
                    let fields = self.field_inits(inner(q).into_iter());
                    context.extend(fields);
                }
                _ => {}
            }
        }
        Some(Frame {
            at,
            objects,
            context,
            span,
        })
    }

    fn expect(&mut self, parts: Vec<Pair<'_, Rule>>, span: Span) -> Option<Expect> {
        let mut negated = false;
        let mut rule = None;
        let mut timing = Timing::Any;
        let mut times = None;
        let mut with = Vec::new();
        for q in parts {
            match q.as_rule() {
                Rule::expect_not => negated = true,
                Rule::ident => rule = Some(self.ident(q)),
                Rule::t_at => {
                    let mut qi = inner(q).into_iter();
                    let at = self.expr_any(qi.next()?)?;
                    let tolerance = match qi.next() {
                        Some(t) => Some(self.expr_any(t)?),
                        None => None,
                    };
                    timing = Timing::At { at, tolerance };
                }
                Rule::t_before => {
                    timing = Timing::Before(self.expr_any(inner(q).into_iter().next()?)?)
                }
                Rule::t_after => {
                    timing = Timing::After(self.expr_any(inner(q).into_iter().next()?)?)
                }
                Rule::t_between => {
                    let mut qi = inner(q).into_iter();
                    let a = self.expr_any(qi.next()?)?;
                    let b = self.expr_any(qi.next()?)?;
                    timing = Timing::Between(a, b);
                }
                Rule::times => times = Some(self.expr_any(inner(q).into_iter().next()?)?),
                Rule::with => with = self.field_inits(inner(q).into_iter()),
                _ => {}
            }
        }
        Some(Expect {
            negated,
            rule: rule?,
            timing,
            times,
            with,
            span,
        })
    }
}

type Rule_ = crate::ast::Rule;

fn type_of_keyword(s: &str) -> Option<Type> {
    Some(match s {
        "number" => Type::Number,
        "length" => Type::Length,
        "speed" => Type::Speed,
        "duration" => Type::Duration,
        "temperature" => Type::Temperature,
        "angle" => Type::Angle,
        "percent" => Type::Percent,
        "bool" => Type::Bool,
        "string" => Type::String,
        _ => return None,
    })
}

fn unit_of(s: &str) -> Option<Unit> {
    Some(match s {
        "m" => Unit::M,
        "km" => Unit::Km,
        "m/s" => Unit::Mps,
        "km/h" => Unit::Kmh,
        "s" => Unit::S,
        "ms" => Unit::Ms,
        "min" => Unit::Min,
        "°C" | "degC" => Unit::DegC,
        "deg" => Unit::Deg,
        "%" => Unit::Percent,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(src: &str) -> File {
        match parse_str("t.rules", src) {
            Ok(f) => f,
            Err(d) => panic!("{}", d.render_human(false)),
        }
    }

    #[test]
    fn spans_end_at_the_last_token() {
        assert_eq!(tight_len("a > 5 m\n  "), 7);
        assert_eq!(tight_len("a > 5 m // why\n  // more\n "), 7);
        assert_eq!(tight_len("x == \"a//b\" \n"), 11);
        assert_eq!(tight_len("x == \"a\\\"//\" // c"), 12);
        let src = "rule r {\n  match o: object(car)\n  when o.speed_mps > 5 m/s   // fast\n  emit e { v: o.speed_mps }\n}\n";
        let f = ok(src);
        let Item::Rule(r) = &f.items[0] else {
            panic!("not a rule")
        };
        let w = r.when.span;
        assert_eq!(&src[w.start..w.end], "o.speed_mps > 5 m/s");
    }

    #[test]
    fn parses_minimal_rule() {
        let f = ok("rule r { match o: object(car) when o.speed_mps < 0.5 m/s }");
        let Item::Rule(r) = &f.items[0] else { panic!() };
        assert_eq!(r.name.name, "r");
        let ExprKind::Binary { op, rhs, .. } = &r.when.kind else {
            panic!()
        };
        assert_eq!(*op, BinaryOp::Lt);
        let ExprKind::Literal(Literal::Quantity(q)) = &rhs.kind else {
            panic!()
        };
        assert_eq!(q.unit, Unit::Mps);
        assert_eq!(q.si, 0.5);
    }

    #[test]
    fn units_are_canonical() {
        let f = ok("param a: duration = 300 ms\nparam b: speed = 36 km/h\nparam c: percent = 90 %");
        let si: Vec<f64> = f
            .items
            .iter()
            .map(|i| match i {
                Item::Param(p) => match &p.default.kind {
                    ExprKind::Literal(Literal::Quantity(q)) => q.si,
                    _ => f64::NAN,
                },
                _ => f64::NAN,
            })
            .collect();
        assert!((si[0] - 0.3).abs() < 1e-12);
        assert!((si[1] - 10.0).abs() < 1e-12);
        assert!((si[2] - 0.9).abs() < 1e-12);
    }

    #[test]
    fn precedence() {
        let f = ok("rule r { when not a < b and c or d }");
        let Item::Rule(r) = &f.items[0] else { panic!() };
        let ExprKind::Binary {
            op: BinaryOp::Or,
            lhs,
            ..
        } = &r.when.kind
        else {
            panic!()
        };
        let ExprKind::Binary {
            op: BinaryOp::And,
            lhs,
            ..
        } = &lhs.kind
        else {
            panic!()
        };
        let ExprKind::Unary {
            op: UnaryOp::Not,
            operand,
        } = &lhs.kind
        else {
            panic!()
        };
        assert!(matches!(
            operand.kind,
            ExprKind::Binary {
                op: BinaryOp::Lt,
                ..
            }
        ));
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_crash() {
        let src = format!(
            "rule r {{ when {}x{} }}",
            "(".repeat(10_000),
            ")".repeat(10_000)
        );
        let e = parse_str("t.rules", &src).unwrap_err();
        assert_eq!(e.items[0].code, Code::TooDeep);
        let src = format!("rule r {{ when x{} }}", " + x".repeat(10_000));
        let e = parse_str("t.rules", &src).unwrap_err();
        assert_eq!(e.items[0].code, Code::TooDeep);
        let src = format!("rule r {{ when {}x }}", "not ".repeat(10_000));
        let e = parse_str("t.rules", &src).unwrap_err();
        assert_eq!(e.items[0].code, Code::TooDeep);
        let src = format!("rule r {{ when {}x }}", "-".repeat(10_000));
        let e = parse_str("t.rules", &src).unwrap_err();
        assert_eq!(e.items[0].code, Code::TooDeep);
        let src = format!("rule r {{ when o{} }}", ".speed_mps".repeat(10_000));
        let e = parse_str("t.rules", &src).unwrap_err();
        assert_eq!(e.items[0].code, Code::TooDeep);
        // brackets within the limit, each holding a long chain: the tree stays bounded
        let inner = format!("x{}", " + x".repeat(60));
        let src = format!(
            "rule r {{ when {}{inner}{} }}",
            "(".repeat(60),
            ")".repeat(60)
        );
        let e = parse_str("t.rules", &src).unwrap_err();
        assert_eq!(e.items[0].code, Code::TooDeep);
    }

    #[test]
    fn realistic_nesting_is_accepted() {
        // 20 levels of parentheses around a condition is well within the limits
        let src = format!(
            "rule r {{ when {}a < b{} }}",
            "(".repeat(20),
            ")".repeat(20)
        );
        ok(&src);
        let src = format!(
            "rule r {{ when {}true{} }}",
            "for 1 s { ".repeat(20),
            " }".repeat(20)
        );
        ok(&src);
    }

    #[test]
    fn comments_are_collected() {
        let c = comments("// a\nrule r { when x // b \"q\"\n}\nparam s: string = \"//x\"");
        assert_eq!(c.len(), 2);
        assert!(!c[0].trailing);
        assert!(c[1].trailing);
        assert_eq!(c[1].text, " b \"q\"");
    }
}
