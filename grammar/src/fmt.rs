//! The formatter: prints a tree in the one canonical layout (two-space indents, one clause per
//! line, items separated by a blank line, lines within [`WIDTH`]: long conditions broken
//! before `and`/`or`, and inside `for {}`, combinators, calls, object sets and aggregates).
//! Comments are kept: each is printed before the first line whose code follows it in the
//! source (a trailing comment at the end of the line before). Output depends only on the tree
//! and the comments, so formatting is idempotent.

use crate::ast::*;
use std::fmt::Write as _;

/// Lines longer than this are broken where the layout allows.
pub const WIDTH: usize = 100;

/// Formats a parsed file.
pub fn format_file(file: &File) -> String {
    let mut p = Printer {
        out: String::new(),
        comments: &file.comments,
        next: 0,
        line_has_comment: false,
    };
    let mut prev: Option<&Item> = None;
    for item in &file.items {
        p.flush_trailing(item_span(item).start);
        if let Some(pv) = prev {
            let tight = matches!(
                (pv, item),
                (Item::Param(_), Item::Param(_)) | (Item::Include(_), Item::Include(_))
            );
            if !tight || p.has_comment_before(item_span(item).start) {
                p.out.push('\n');
                p.line_has_comment = false;
            }
        }
        p.flush(item_span(item).start, 0);
        p.item(item);
        prev = Some(item);
    }
    p.flush(usize::MAX, 0);
    if !p.out.ends_with('\n') && !p.out.is_empty() {
        p.out.push('\n');
    }
    p.out
}

/// Parses and formats `src`; `Err` carries the syntax diagnostics.
pub fn format_str(name: &str, src: &str) -> Result<String, crate::diag::Diagnostics> {
    crate::parse::parse_str(name, src).map(|f| format_file(&f))
}

fn item_span(i: &Item) -> Span {
    match i {
        Item::Include(x) => x.span,
        Item::Site(x) => x.span,
        Item::Param(x) => x.span,
        Item::Rule(x) => x.span,
        Item::Test(x) => x.span,
    }
}

struct Printer<'a> {
    out: String,
    comments: &'a [Comment],
    next: usize,
    /// The last printed line ends in a comment.
    line_has_comment: bool,
}

fn indent(n: usize) -> String {
    "  ".repeat(n)
}

impl Printer<'_> {
    fn has_comment_before(&self, pos: usize) -> bool {
        self.comments
            .get(self.next)
            .is_some_and(|c| c.span.start < pos && !c.trailing)
    }

    /// Prints the trailing comments that start before `pos` (at the end of the last line).
    fn flush_trailing(&mut self, pos: usize) {
        while let Some(c) = self.comments.get(self.next) {
            if c.span.start >= pos || !c.trailing {
                break;
            }
            self.flush(c.span.start + 1, 0);
        }
    }

    /// Prints every comment that starts before `pos`.
    fn flush(&mut self, pos: usize, level: usize) {
        while let Some(c) = self.comments.get(self.next) {
            if c.span.start >= pos {
                break;
            }
            self.next += 1;
            if c.trailing && !self.out.is_empty() && !self.line_has_comment {
                if self.out.ends_with('\n') {
                    self.out.pop();
                }
                let _ = writeln!(self.out, " //{}", c.text.trim_end());
                self.line_has_comment = true;
            } else {
                let _ = writeln!(self.out, "{}//{}", indent(level), c.text.trim_end());
                if c.blank_after {
                    self.out.push('\n');
                }
            }
        }
    }

    fn line(&mut self, level: usize, s: &str) {
        self.line_has_comment = false;
        let _ = writeln!(self.out, "{}{}", indent(level), s);
    }

    fn item(&mut self, item: &Item) {
        match item {
            Item::Include(i) => self.line(0, &format!("include {}", string(&i.path.value))),
            Item::Site(s) => {
                if s.overrides.is_empty() {
                    self.line(0, &format!("site {}", string(&s.path.value)));
                } else {
                    self.line(0, &format!("site {} {{", string(&s.path.value)));
                    for o in &s.overrides {
                        self.flush(o.span.start, 1);
                        self.line(1, &param_set(o));
                    }
                    self.flush(s.span.end, 1);
                    self.line(0, "}");
                }
            }
            Item::Param(p) => {
                let mut s = format!(
                    "param {}: {} = {}",
                    p.name.name,
                    p.ty.value.keyword().unwrap_or("number"),
                    expr_at(&p.default, P_SUM)
                );
                if let Some(r) = &p.range {
                    let _ = write!(
                        s,
                        " in [{}, {}]",
                        expr_at(&r.lo, P_SUM),
                        expr_at(&r.hi, P_SUM)
                    );
                }
                self.line(0, &s);
            }
            Item::Rule(r) => self.rule(r),
            Item::Test(t) => self.test(t),
        }
    }

    fn rule(&mut self, r: &Rule) {
        self.line(0, &format!("rule {} {{", r.name.name));
        let m = &r.meta;
        if let Some(t) = &m.title {
            self.flush(t.span.start, 1);
            self.line(1, &format!("title {}", string(&t.value)));
        }
        if let Some(s) = &m.severity {
            self.flush(s.span.start, 1);
            self.line(1, &format!("severity {}", s.value.keyword()));
        }
        if !m.tags.is_empty() {
            self.flush(m.tags[0].span.start, 1);
            let tags: Vec<String> = m.tags.iter().map(|t| string(&t.value)).collect();
            self.line(1, &format!("tags [{}]", tags.join(", ")));
        }
        if let Some(d) = &m.denm {
            self.flush(d.span.start, 1);
            let cause = match &d.cause_name {
                Some(n) => n.name.clone(),
                None => d.cause.value.to_string(),
            };
            let mut s = format!("denm cause {cause}");
            if let Some(sc) = &d.sub_cause {
                let _ = write!(s, " sub_cause {}", sc.value);
            }
            self.line(1, &s);
        }
        if let Some(p) = &m.priority {
            self.flush(p.span.start, 1);
            self.line(1, &format!("priority {}", p.value));
        }
        if let Some(s) = &m.suppress {
            self.flush(s.span.start, 1);
            self.line(1, &format!("suppress for {}", expr_at(s, P_SUM)));
        }
        if let Some(first) = m.update_on.first() {
            self.flush(first.span.start, 1);
            let names: Vec<&str> = m.update_on.iter().map(|f| f.name.as_str()).collect();
            self.line(1, &format!("update on change of {}", names.join(", ")));
        }
        if let Some(mt) = &r.matches {
            self.flush(mt.span.start, 1);
            self.line(1, &format!("match {}", match_clause(mt)));
        }
        self.flush(r.when.span.start, 1);
        self.cond(1, "when", &r.when);
        if let Some(e) = &r.emit {
            self.flush(e.span.start, 1);
            let head = format!("emit {}", e.event.name);
            self.fields(1, &head, &e.fields);
        }
        if let Some(u) = &r.until {
            self.flush(u.span.start, 1);
            self.cond(1, "until", u);
        }
        self.flush(r.span.end, 1);
        self.line(0, "}");
    }

    /// `kw EXPR`, laid out to fit the width ([`lay`]); broken before its top-level `and`/`or`
    /// also when a comment sits between its parts, so each comment stays on (or before) the
    /// line of the part it describes.
    fn cond(&mut self, level: usize, kw: &str, e: &Expr) {
        // (an expression's span may run on over the blanks and comments after it: the last
        // part's start is where its code certainly still is)
        let last = split_chain(e)
            .1
            .last()
            .map_or(e.span.start, |p| p.span.start);
        let inner_comment = self.comments[self.next..]
            .iter()
            .take_while(|c| c.span.start < last)
            .any(|c| c.span.start > e.span.start);
        let lines = lay_with(e, 0, level, &format!("{kw} "), inner_comment);
        self.lines(lines);
    }

    /// Prints laid-out lines, each after the comments that come before its first token: a
    /// comment stays on (or just before) the line of the code it follows in the source.
    fn lines(&mut self, lines: Vec<Ln>) {
        for l in lines {
            self.flush(l.start, l.level);
            self.line(l.level, &l.text);
        }
    }

    /// `head { a: x, b: y }`, one field per line when too long.
    fn fields(&mut self, level: usize, head: &str, fields: &[FieldInit]) {
        if fields.is_empty() {
            self.line(level, head);
            return;
        }
        let inner: Vec<String> = fields
            .iter()
            .map(|f| format!("{}: {}", f.name.name, expr(&f.value)))
            .collect();
        let one = format!("{head} {{ {} }}", inner.join(", "));
        if indent(level).len() + one.len() <= WIDTH {
            self.line(level, &one);
            return;
        }
        self.line(level, &format!("{head} {{"));
        let n = fields.len();
        for (i, f) in fields.iter().enumerate() {
            let mut lines = lay(&f.value, 0, level + 1, &format!("{}: ", f.name.name));
            if let Some(first) = lines.first_mut() {
                first.start = f.name.span.start;
            }
            if i + 1 < n {
                push_last(&mut lines, ",");
            }
            self.lines(lines);
        }
        self.line(level, "}");
    }

    fn test(&mut self, t: &Test) {
        self.line(0, &format!("test {} {{", string(&t.name.value)));
        for s in &t.body {
            self.flush(stmt_span(s).start, 1);
            match s {
                TestStmt::Params(sets, _) => {
                    let inner: Vec<String> = sets.iter().map(param_set).collect();
                    self.line(1, &format!("params {{ {} }}", inner.join(", ")));
                }
                TestStmt::Clock { start, period, .. } => {
                    let mut s = "clock".to_string();
                    if let Some(st) = start {
                        let _ = write!(s, " start {}", string(&st.value));
                    }
                    if let Some(p) = period {
                        let _ = write!(s, " period {}", expr_at(p, P_SUM));
                    }
                    self.line(1, &s);
                }
                TestStmt::Fixture(f) => self.line(1, &format!("frames {}", string(&f.value))),
                TestStmt::Frame(f) => {
                    let head = format!("at {}", expr_at(&f.at, P_SUM));
                    self.frame(&head, f);
                }
                TestStmt::Repeat {
                    every,
                    from,
                    to,
                    frame,
                    ..
                } => {
                    let head = format!(
                        "every {} from {} to {}",
                        expr_at(every, P_SUM),
                        expr_at(from, P_SUM),
                        expr_at(to, P_SUM)
                    );
                    self.frame(&head, frame);
                }
                TestStmt::Expect(x) => {
                    let mut s = "expect ".to_string();
                    if x.negated {
                        s.push_str("not ");
                    }
                    let _ = write!(s, "fired {}", x.rule.name);
                    match &x.timing {
                        Timing::Any => {}
                        Timing::At { at, tolerance } => {
                            let _ = write!(s, " at {}", expr_at(at, P_SUM));
                            if let Some(t) = tolerance {
                                let _ = write!(s, " ± {}", expr_at(t, P_SUM));
                            }
                        }
                        Timing::Before(t) => {
                            let _ = write!(s, " before {}", expr_at(t, P_SUM));
                        }
                        Timing::After(t) => {
                            let _ = write!(s, " after {}", expr_at(t, P_SUM));
                        }
                        Timing::Between(a, b) => {
                            let _ = write!(
                                s,
                                " between {} and {}",
                                expr_at(a, P_SUM),
                                expr_at(b, P_SUM)
                            );
                        }
                    }
                    if let Some(n) = &x.times {
                        let _ = write!(s, " {} times", expr_at(n, P_SUM));
                    }
                    if x.with.is_empty() {
                        self.line(1, &s);
                    } else {
                        s.push_str(" with");
                        self.fields(1, &s, &x.with);
                    }
                }
            }
        }
        self.flush(t.span.end, 1);
        self.line(0, "}");
    }

    fn frame(&mut self, head: &str, f: &Frame) {
        if f.objects.is_empty() && f.context.is_empty() {
            self.line(1, &format!("{head} {{ }}"));
            return;
        }
        self.line(1, &format!("{head} {{"));
        for r in &f.objects {
            self.flush(r.span.start, 2);
            let h = format!("object {}", string(&r.id.value));
            if r.fields.is_empty() {
                self.line(2, &format!("{h} {{ }}"));
            } else {
                self.fields(2, &h, &r.fields);
            }
        }
        if !f.context.is_empty() {
            self.fields(2, "context", &f.context);
        }
        self.flush(f.span.end, 2);
        self.line(1, "}");
    }
}

fn stmt_span(s: &TestStmt) -> Span {
    match s {
        TestStmt::Params(_, sp) => *sp,
        TestStmt::Clock { span, .. } => *span,
        TestStmt::Fixture(f) => f.span,
        TestStmt::Frame(f) => f.at.span,
        TestStmt::Repeat { span, .. } => *span,
        TestStmt::Expect(x) => x.span,
    }
}

fn param_set(o: &ParamSet) -> String {
    format!("{} = {}", o.name.name, expr_at(&o.value, P_SUM))
}

fn match_clause(m: &Match) -> String {
    let classes = |c: &[Ident]| {
        if c.is_empty() {
            String::new()
        } else {
            let v: Vec<&str> = c.iter().map(|i| i.name.as_str()).collect();
            format!("({})", v.join(", "))
        }
    };
    if m.unordered && m.patterns.len() == 2 {
        return format!(
            "{{{}, {}}}: object{}",
            m.patterns[0].binding.name,
            m.patterns[1].binding.name,
            classes(&m.patterns[0].classes)
        );
    }
    let v: Vec<String> = m
        .patterns
        .iter()
        .map(|p| format!("{}: object{}", p.binding.name, classes(&p.classes)))
        .collect();
    v.join(", ")
}

/// A string literal with escapes.
pub fn string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

// Precedence levels of the printed forms (higher binds tighter).
const P_OR: u8 = 2;
const P_AND: u8 = 4;
const P_NOT: u8 = 5;
const P_CMP: u8 = 6;
const P_SUM: u8 = 8;
const P_MUL: u8 = 10;
const P_NEG: u8 = 12;
const P_POST: u8 = 14;

fn op_prec(op: BinaryOp) -> u8 {
    match op {
        BinaryOp::Or => P_OR,
        BinaryOp::And => P_AND,
        BinaryOp::Add | BinaryOp::Sub => P_SUM,
        BinaryOp::Mul | BinaryOp::Div => P_MUL,
        _ => P_CMP,
    }
}

fn prec(e: &Expr) -> u8 {
    match &e.kind {
        ExprKind::Binary { op, .. } => op_prec(*op),
        ExprKind::Hysteresis { .. } => P_CMP,
        ExprKind::Unary {
            op: UnaryOp::Not, ..
        } => P_NOT,
        ExprKind::Unary { .. } => P_NEG,
        _ => P_POST,
    }
}

/// One laid-out line: its indent level, its text and the source offset of its first token
/// (comments before that offset are printed before it, or at the end of the line above).
#[derive(Debug, Clone)]
struct Ln {
    level: usize,
    text: String,
    start: usize,
}

fn fits(level: usize, text: &str) -> bool {
    indent(level).len() + text.chars().count() <= WIDTH
}

fn push_last(lines: &mut [Ln], s: &str) {
    if let Some(l) = lines.last_mut() {
        l.text.push_str(s);
    }
}

/// `e` (in parentheses when it binds looser than `min`) after `lead` at `level`, on one line
/// when it fits in [`WIDTH`], else broken: `and`/`or` chains before each operator (the rest
/// one level deeper), `for D { ... }`, combinators, calls, object sets and aggregates with
/// their inside on lines of their own one level deeper. A part that cannot be broken stays
/// whole. The layout depends only on the tree, so formatting stays idempotent.
fn lay(e: &Expr, min: u8, level: usize, lead: &str) -> Vec<Ln> {
    lay_with(e, min, level, lead, false)
}

/// [`lay`], broken even when it fits if `force`.
fn lay_with(e: &Expr, min: u8, level: usize, lead: &str, force: bool) -> Vec<Ln> {
    let one = format!("{lead}{}", expr_at(e, min));
    let single = || {
        vec![Ln {
            level,
            text: one.clone(),
            start: e.span.start,
        }]
    };
    if fits(level, &one) && !(force && split_chain(e).0.is_some()) {
        return single();
    }
    let close = |text: String| Ln {
        level,
        text,
        start: e.span.end.saturating_sub(1),
    };
    let open = |text: String| Ln {
        level,
        text,
        start: e.span.start,
    };
    if prec(e) < min {
        let mut lines = vec![open(format!("{lead}("))];
        lines.extend(lay(e, 0, level + 1, ""));
        lines.push(close(")".into()));
        return lines;
    }
    match &e.kind {
        ExprKind::Binary { op, lhs, rhs } => {
            let (chain, parts) = split_chain(e);
            if let Some(op) = chain {
                let p = op_prec(op) + 1;
                let mut lines = lay(parts[0], p, level, lead);
                for part in &parts[1..] {
                    lines.extend(lay(part, p, level + 1, &format!("{} ", op.symbol())));
                }
                return lines;
            }
            let p = op_prec(*op);
            let (lmin, rmin) = if p == P_CMP {
                (P_SUM, P_SUM)
            } else {
                (p, p + 1)
            };
            if breakable(lhs) {
                let mut lines = lay(lhs, lmin, level, lead);
                push_last(
                    &mut lines,
                    &format!(" {} {}", op.symbol(), expr_at(rhs, rmin)),
                );
                lines
            } else {
                let lead = format!("{lead}{} {} ", expr_at(lhs, lmin), op.symbol());
                let mut lines = lay(rhs, rmin, level, &lead);
                if let Some(first) = lines.first_mut() {
                    first.start = e.span.start;
                }
                lines
            }
        }
        ExprKind::Unary {
            op: UnaryOp::Not,
            operand,
        } => {
            let mut lines = lay(operand, P_NOT, level, &format!("{lead}not "));
            if let Some(first) = lines.first_mut() {
                first.start = e.span.start;
            }
            lines
        }
        ExprKind::Temporal { op, window, body } => {
            let mut head = match op {
                TemporalOp::Within => "within".to_string(),
                _ => "for".to_string(),
            };
            if let Some(w) = window {
                let _ = write!(head, " {}", expr_at(w, P_SUM));
            }
            if let TemporalOp::ForAtLeast { min } = op {
                let _ = write!(head, " at least {}", expr_at(min, P_SUM));
            }
            let mut lines = vec![open(format!("{lead}{head} {{"))];
            lines.extend(lay(body, 0, level + 1, ""));
            lines.push(close("}".into()));
            lines
        }
        ExprKind::Combinator { kind, items } if !items.is_empty() => {
            let head = match kind {
                CombinatorKind::AllOf => "all_of".to_string(),
                CombinatorKind::AnyOf => "any_of".to_string(),
                CombinatorKind::KOf(k) => format!("k_of({})", expr(k)),
            };
            let mut lines = vec![open(format!("{lead}{head} {{"))];
            lines.extend(listed(items, level + 1));
            lines.push(close("}".into()));
            lines
        }
        ExprKind::Call { func, args } if !args.is_empty() => {
            let mut lines = vec![open(format!("{lead}{}(", func.name))];
            lines.extend(listed(args, level + 1));
            lines.push(close(")".into()));
            lines
        }
        ExprKind::Edge { kind, body } => {
            let f = match kind {
                EdgeKind::Rising => "rising",
                EdgeKind::Falling => "falling",
            };
            let mut lines = vec![open(format!("{lead}{f}("))];
            lines.extend(lay(body, 0, level + 1, ""));
            lines.push(close(")".into()));
            lines
        }
        ExprKind::Quantifier { kind, set: s } => {
            let f = match kind {
                QuantifierKind::Count => "count",
                QuantifierKind::Exists => "exists",
                QuantifierKind::Forall => "forall",
                QuantifierKind::Objects => "objects",
            };
            let mut lines = vec![open(format!("{lead}{f}("))];
            lines.extend(lay_set(s, level + 1, ""));
            lines.push(close(")".into()));
            lines
        }
        ExprKind::SetAggregate {
            func,
            value,
            set: s,
        } => {
            let mut lines = vec![open(format!("{lead}{}(", func.name()))];
            let lead = format!("{} for ", expr(value));
            let mut inner = lay_set(s, level + 1, &lead);
            if let Some(first) = inner.first_mut() {
                first.start = value.span.start;
            }
            lines.extend(inner);
            lines.push(close(")".into()));
            lines
        }
        ExprKind::WindowAggregate {
            func,
            value,
            window: Some(w),
        } => {
            let mut lines = vec![open(format!("{lead}{}(", func.name()))];
            let mut inner = lay(value, 0, level + 1, "");
            push_last(&mut inner, &format!(" over {}", expr_at(w, P_SUM)));
            lines.extend(inner);
            lines.push(close(")".into()));
            lines
        }
        ExprKind::Hysteresis {
            value,
            direction,
            threshold,
            release,
        } if breakable(value) => {
            let d = match direction {
                HysteresisDir::Above => "above",
                HysteresisDir::Below => "below",
            };
            let mut lines = lay(value, P_SUM, level, lead);
            push_last(
                &mut lines,
                &format!(
                    " {d} {} release {}",
                    expr_at(threshold, P_SUM),
                    expr_at(release, P_SUM)
                ),
            );
            lines
        }
        _ => single(),
    }
}

/// Whether [`lay`] can break `e` over lines.
fn breakable(e: &Expr) -> bool {
    match &e.kind {
        ExprKind::Binary { .. }
        | ExprKind::Temporal { .. }
        | ExprKind::Edge { .. }
        | ExprKind::Quantifier { .. }
        | ExprKind::SetAggregate { .. }
        | ExprKind::WindowAggregate {
            window: Some(_), ..
        } => true,
        ExprKind::Unary {
            op: UnaryOp::Not,
            operand,
        } => breakable(operand),
        ExprKind::Combinator { items, .. } => !items.is_empty(),
        ExprKind::Call { args, .. } => !args.is_empty(),
        ExprKind::Hysteresis { value, .. } => breakable(value),
        _ => false,
    }
}

/// Items one after another at `level`, separated by commas.
fn listed(items: &[Expr], level: usize) -> Vec<Ln> {
    let mut out = Vec::new();
    for (i, it) in items.iter().enumerate() {
        let mut lines = lay(it, 0, level, "");
        if i + 1 < items.len() {
            push_last(&mut lines, ",");
        }
        out.extend(lines);
    }
    out
}

/// An object set after `lead` at `level`: its binding, classes and scope on the first line,
/// its `where` condition laid out after them.
fn lay_set(s: &ObjectSet, level: usize, lead: &str) -> Vec<Ln> {
    let whole = format!("{lead}{}", set(s));
    let start = s.binding.span.start;
    if fits(level, &whole) {
        return vec![Ln {
            level,
            text: whole,
            start,
        }];
    }
    let mut head = format!("{lead}{}: object", s.binding.name);
    if !s.classes.is_empty() {
        let v: Vec<&str> = s.classes.iter().map(|c| c.name.as_str()).collect();
        let _ = write!(head, "({})", v.join(", "));
    }
    match &s.scope {
        Scope::All => {}
        Scope::Zone(z) => {
            let _ = write!(head, " in zone {}", expr_at(z, P_SUM));
        }
        Scope::Lane(l) => {
            let _ = write!(head, " in lane {}", expr_at(l, P_SUM));
        }
        Scope::Radius { radius, center } => {
            let _ = write!(
                head,
                " within {} of {}",
                expr_at(radius, P_SUM),
                expr_at(center, P_SUM)
            );
        }
    }
    match &s.condition {
        Some(c) => {
            let mut lines = vec![Ln {
                level,
                text: head,
                start,
            }];
            lines.extend(lay(c, 0, level + 1, "where "));
            lines
        }
        None => vec![Ln {
            level,
            text: head,
            start,
        }],
    }
}

/// The operands of a top-level `and`/`or` chain.
fn split_chain(e: &Expr) -> (Option<BinaryOp>, Vec<&Expr>) {
    let ExprKind::Binary { op, .. } = &e.kind else {
        return (None, vec![e]);
    };
    if !matches!(op, BinaryOp::And | BinaryOp::Or) {
        return (None, vec![e]);
    }
    let op = *op;
    let mut parts = Vec::new();
    let mut cur = e;
    let mut rights = Vec::new();
    loop {
        match &cur.kind {
            ExprKind::Binary { op: o, lhs, rhs } if *o == op => {
                rights.push(rhs.as_ref());
                cur = lhs;
            }
            _ => break,
        }
    }
    parts.push(cur);
    parts.extend(rights.into_iter().rev());
    (Some(op), parts)
}

/// Prints an expression on one line.
pub fn expr(e: &Expr) -> String {
    expr_at(e, 0)
}

/// Prints `e`, in parentheses when it binds looser than `min`.
fn expr_at(e: &Expr, min: u8) -> String {
    let s = expr_raw(e);
    if prec(e) < min {
        format!("({s})")
    } else {
        s
    }
}

fn number(v: f64) -> String {
    format!("{v}")
}

fn set(s: &ObjectSet) -> String {
    let mut out = format!("{}: object", s.binding.name);
    if !s.classes.is_empty() {
        let v: Vec<&str> = s.classes.iter().map(|c| c.name.as_str()).collect();
        let _ = write!(out, "({})", v.join(", "));
    }
    match &s.scope {
        Scope::All => {}
        Scope::Zone(z) => {
            let _ = write!(out, " in zone {}", expr_at(z, P_SUM));
        }
        Scope::Lane(l) => {
            let _ = write!(out, " in lane {}", expr_at(l, P_SUM));
        }
        Scope::Radius { radius, center } => {
            let _ = write!(
                out,
                " within {} of {}",
                expr_at(radius, P_SUM),
                expr_at(center, P_SUM)
            );
        }
    }
    if let Some(c) = &s.condition {
        let _ = write!(out, " where {}", expr(c));
    }
    out
}

fn expr_raw(e: &Expr) -> String {
    match &e.kind {
        ExprKind::Literal(l) => match l {
            Literal::Number(v) => number(*v),
            Literal::Quantity(q) => format!("{} {}", number(q.value), q.unit.symbol()),
            Literal::Bool(b) => b.to_string(),
            Literal::String(s) => string(s),
        },
        ExprKind::Name(id) => id.name.clone(),
        ExprKind::Field { base, field } => format!("{}.{}", expr_at(base, P_POST), field.name),
        ExprKind::Index { base, index } => {
            format!("{}[{}]", expr_at(base, P_POST), expr(index))
        }
        ExprKind::List(items) => {
            let v: Vec<String> = items.iter().map(expr).collect();
            format!("[{}]", v.join(", "))
        }
        ExprKind::Unary { op, operand } => match op {
            UnaryOp::Not => format!("not {}", expr_at(operand, P_NOT)),
            UnaryOp::Neg => {
                let inner = expr_at(operand, P_NEG);
                if inner.starts_with('-') {
                    format!("- {inner}")
                } else {
                    format!("-{inner}")
                }
            }
        },
        ExprKind::Binary { op, lhs, rhs } => {
            let p = op_prec(*op);
            let (lmin, rmin) = if p == P_CMP {
                (P_SUM, P_SUM)
            } else {
                (p, p + 1)
            };
            format!(
                "{} {} {}",
                expr_at(lhs, lmin),
                op.symbol(),
                expr_at(rhs, rmin)
            )
        }
        ExprKind::Call { func, args } => {
            let v: Vec<String> = args.iter().map(expr).collect();
            format!("{}({})", func.name, v.join(", "))
        }
        ExprKind::Temporal { op, window, body } => {
            let kw = match op {
                TemporalOp::Within => "within",
                _ => "for",
            };
            let mut s = kw.to_string();
            if let Some(w) = window {
                let _ = write!(s, " {}", expr_at(w, P_SUM));
            }
            if let TemporalOp::ForAtLeast { min } = op {
                let _ = write!(s, " at least {}", expr_at(min, P_SUM));
            }
            let _ = write!(s, " {{ {} }}", expr(body));
            s
        }
        ExprKind::Edge { kind, body } => {
            let f = match kind {
                EdgeKind::Rising => "rising",
                EdgeKind::Falling => "falling",
            };
            format!("{f}({})", expr(body))
        }
        ExprKind::Quantifier { kind, set: s } => {
            let f = match kind {
                QuantifierKind::Count => "count",
                QuantifierKind::Exists => "exists",
                QuantifierKind::Forall => "forall",
                QuantifierKind::Objects => "objects",
            };
            format!("{f}({})", set(s))
        }
        ExprKind::SetAggregate {
            func,
            value,
            set: s,
        } => {
            format!("{}({} for {})", func.name(), expr(value), set(s))
        }
        ExprKind::WindowAggregate {
            func,
            value,
            window,
        } => match window {
            Some(w) => format!(
                "{}({} over {})",
                func.name(),
                expr(value),
                expr_at(w, P_SUM)
            ),
            None => format!("{}({} over)", func.name(), expr(value)),
        },
        ExprKind::Combinator { kind, items } => {
            let head = match kind {
                CombinatorKind::AllOf => "all_of".to_string(),
                CombinatorKind::AnyOf => "any_of".to_string(),
                CombinatorKind::KOf(k) => format!("k_of({})", expr(k)),
            };
            let v: Vec<String> = items.iter().map(expr).collect();
            if v.is_empty() {
                format!("{head} {{ }}")
            } else {
                format!("{head} {{ {} }}", v.join(", "))
            }
        }
        ExprKind::Hysteresis {
            value,
            direction,
            threshold,
            release,
        } => {
            let d = match direction {
                HysteresisDir::Above => "above",
                HysteresisDir::Below => "below",
            };
            format!(
                "{} {d} {} release {}",
                expr_at(value, P_SUM),
                expr_at(threshold, P_SUM),
                expr_at(release, P_SUM)
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fmt(src: &str) -> String {
        match format_str("t.rules", src) {
            Ok(s) => s,
            Err(d) => panic!("{}", d.render_human(false)),
        }
    }

    #[test]
    fn canonical_and_idempotent() {
        let src = "// head\nparam   a : length=3 m\nrule r{match o:object(car) when (o.speed_mps<1 m/s)and not(a>2 m or a<1 m) // t\n emit e{x:o.object}}";
        let once = fmt(src);
        assert_eq!(
            once,
            "// head\nparam a: length = 3 m\n\nrule r {\n  match o: object(car)\n  when o.speed_mps < 1 m/s and not (a > 2 m or a < 1 m) // t\n  emit e { x: o.object }\n}\n"
        );
        assert_eq!(fmt(&once), once);
    }

    #[test]
    fn parentheses_only_where_needed() {
        let f = fmt("rule r { when a - (b - c) == (a - b) - c and -(x + 1) < 2 }");
        assert!(
            f.contains("when a - (b - c) == a - b - c and -(x + 1) < 2"),
            "{f}"
        );
    }
}
