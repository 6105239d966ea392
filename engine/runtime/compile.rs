//! Compile: a checked rule set ([`roadctx_grammar::CheckedFile`]) into a [`Plan`]. Names are
//! resolved (binding, then parameter, then `context`, as the checker does), parameters become
//! constants with their overrides applied, strings become symbols, each stateful operator
//! gets a monitor slot, and pair rules get a join plan (lane partition, latitude pruning,
//! per-object pre-filters) from the top-level conjuncts of their condition.

use std::collections::BTreeMap;

use roadctx_grammar::ast::{
    self, AggFunc, BinaryOp, CombinatorKind, EdgeKind, Expr, ExprKind, HysteresisDir, Literal,
    QuantifierKind, Scope, TemporalOp, Type, UnaryOp,
};
use roadctx_grammar::check::{CheckedFile, Value};
use roadctx_grammar::schema;

use super::obj::Interner;
use super::plan::*;
use super::site::Site;

/// A rule the checker accepted but the runtime cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {message}")]
#[non_exhaustive]
pub struct CompileError {
    /// The rule file.
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// What is wrong and what to do.
    pub message: String,
}

/// Most nested object sets (`count(x: ... where exists(y: ...))`) in one rule.
pub const MAX_SLOTS: usize = 8;

/// Compiles every rule of `checked`. `overrides` replace parameter values (site, test or
/// command line), already in SI; `site` resolves zone names.
pub fn compile(
    checked: &CheckedFile,
    overrides: &BTreeMap<String, Value>,
    site: Option<&Site>,
    syms: &mut Interner,
) -> Result<Plan, CompileError> {
    compile_inner(checked, overrides, site, syms, false)
}

/// Compiles as [`compile`] does, with a coverage probe ([`Cond::Probe`]) around every
/// comparison, temporal operator, object set and boolean built-in of each rule's `when` and
/// `until`, nested ones included; [`Plan::probes`] says where each is. The values are the
/// same; the evaluation takes the general paths (no flat form, no pair join pruning), so it
/// is slower: `roadctx test --coverage` uses it.
pub fn compile_with_probes(
    checked: &CheckedFile,
    overrides: &BTreeMap<String, Value>,
    site: Option<&Site>,
    syms: &mut Interner,
) -> Result<Plan, CompileError> {
    compile_inner(checked, overrides, site, syms, true)
}

/// [`compile_with_probes`] for a file whose plan joins `before` (the plans of the files
/// compiled so far): its rules and probes are numbered after `before`'s, so the joined
/// plan's probe ids index its [`Plan::probes`].
pub fn compile_with_probes_after(
    checked: &CheckedFile,
    overrides: &BTreeMap<String, Value>,
    site: Option<&Site>,
    syms: &mut Interner,
    before: &Plan,
) -> Result<Plan, CompileError> {
    let mut plan = compile_inner_from(checked, overrides, site, syms, true, before.probes.len())?;
    for p in &mut plan.probes {
        p.rule += before.rules.len();
    }
    Ok(plan)
}

fn compile_inner(
    checked: &CheckedFile,
    overrides: &BTreeMap<String, Value>,
    site: Option<&Site>,
    syms: &mut Interner,
    probes: bool,
) -> Result<Plan, CompileError> {
    compile_inner_from(checked, overrides, site, syms, probes, 0)
}

fn compile_inner_from(
    checked: &CheckedFile,
    overrides: &BTreeMap<String, Value>,
    site: Option<&Site>,
    syms: &mut Interner,
    probes: bool,
    first_probe: usize,
) -> Result<Plan, CompileError> {
    // Classes first, so their symbols are small and stable.
    for c in schema::CLASSES {
        syms.intern(c);
    }
    let mut params: BTreeMap<String, Value> = checked
        .params
        .iter()
        .map(|(k, p)| (k.clone(), p.default.clone()))
        .collect();
    for s in &checked.sites {
        for (k, v) in &s.overrides {
            params.insert(k.clone(), v.clone());
        }
    }
    for (k, v) in overrides {
        params.insert(k.clone(), v.clone());
    }
    let mut plan = Plan::default();
    for cr in &checked.rules {
        let src = std::fs::read_to_string(&cr.file).unwrap_or_default();
        let mut cx = Cx {
            params: &params,
            types: checked
                .params
                .iter()
                .map(|(k, p)| (k.clone(), p.ty.clone()))
                .collect(),
            syms,
            site,
            file: &cr.file,
            src: &src,
            scope: Vec::new(),
            slots: Vec::new(),
            horizon_us: 0,
            in_set: false,
            needs_lane: false,
            needs_lat: false,
            needs_lanes: false,
            needs_lane_geo: false,
            fields: Vec::new(),
            keep_cmp: false,
            cmp_type: None,
            probes: probes.then(Vec::new),
            probing: false,
            rule_index: plan.rules.len(),
            probe_base: first_probe + plan.probes.len(),
        };
        let rp = cx.rule(&cr.rule)?;
        plan.probes.extend(cx.probes.take().unwrap_or_default());
        plan.needs_lane_index |= cx.needs_lane;
        plan.needs_lat_index |= cx.needs_lat;
        plan.needs_lanes |= cx.needs_lanes;
        plan.needs_lane_geo |= cx.needs_lane_geo;
        plan.fields.append(&mut cx.fields);
        plan.fields.sort();
        plan.fields.dedup();
        plan.rules.push(rp);
    }
    Ok(plan)
}

struct Cx<'a> {
    params: &'a BTreeMap<String, Value>,
    types: BTreeMap<String, Type>,
    syms: &'a mut Interner,
    site: Option<&'a Site>,
    file: &'a str,
    src: &'a str,
    scope: Vec<(String, Slot)>,
    slots: Vec<SlotKind>,
    horizon_us: i64,
    in_set: bool,
    needs_lane: bool,
    needs_lat: bool,
    needs_lanes: bool,
    needs_lane_geo: bool,
    fields: Vec<String>,
    /// Keep comparisons in their general form (for conjuncts that explain shows sides of).
    keep_cmp: bool,
    /// The sides' type of the comparison compiled last (`None` when it was not numeric).
    cmp_type: Option<Type>,
    /// The coverage probes of this rule (`None`: compiling without probes).
    probes: Option<Vec<ProbeSite>>,
    /// Whether the expression being compiled gets probes (`when` and `until`).
    probing: bool,
    /// The rule's index in the plan.
    rule_index: usize,
    /// Probes of the plan's earlier rules.
    probe_base: usize,
}

/// A compiled expression of any type.
enum C {
    N(Num, Type),
    B(Cond),
    S(Str),
    O(Slot),
    Context,
    /// `o.u` / `o.bbox` (as a list value).
    ListField(Slot, bool),
    List(Vec<C>),
    /// `objects(x: ...)`: the ids of a set's objects (event fields only).
    Objects(Set),
}

/// `s` with each `//` comment (outside strings) cut to the end of its line.
fn without_comments(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars().peekable();
    let mut in_string = false;
    while let Some(c) = chars.next() {
        match c {
            '"' => in_string = !in_string,
            '\\' if in_string => {
                out.push(c);
                if let Some(n) = chars.next() {
                    out.push(n);
                }
                continue;
            }
            '/' if !in_string && chars.peek() == Some(&'/') => {
                for n in chars.by_ref() {
                    if n == '\n' {
                        out.push('\n');
                        break;
                    }
                }
                continue;
            }
            '\n' => in_string = false,
            _ => {}
        }
        out.push(c);
    }
    out
}

fn us(seconds: f64) -> i64 {
    (seconds * 1e6).round() as i64
}

impl Cx<'_> {
    fn line_of(&self, span: ast::Span) -> usize {
        self.src
            .get(..span.start.min(self.src.len()))
            .map(|s| s.matches('\n').count() + 1)
            .unwrap_or(1)
    }

    fn column_of(&self, span: ast::Span) -> usize {
        let before = self.src.get(..span.start.min(self.src.len())).unwrap_or("");
        let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
        before[line_start..].chars().count() + 1
    }

    /// `c` (compiled from `e`) inside a coverage probe, when probes are wanted here and `e`
    /// is a condition of its own (not `and`, `or`, `not`, a combinator or a constant).
    fn probe(&mut self, e: &Expr, c: C) -> C {
        let C::B(cond) = c else { return c };
        let own = match &e.kind {
            ExprKind::Binary { op, .. } => is_cmp(*op) || matches!(op, BinaryOp::In),
            ExprKind::Call { .. }
            | ExprKind::Temporal { .. }
            | ExprKind::Edge { .. }
            | ExprKind::Quantifier { .. }
            | ExprKind::Hysteresis { .. } => true,
            _ => false,
        };
        if !self.probing || !own {
            return C::B(cond);
        }
        let (line, column, text) = (
            self.line_of(e.span),
            self.column_of(e.span),
            self.text(e.span),
        );
        let sides = match &e.kind {
            ExprKind::Binary { op, lhs, rhs } if is_cmp(*op) => self
                .cmp_type
                .take()
                .map(|t| (t, self.text(lhs.span), self.text(rhs.span))),
            _ => None,
        };
        let rule = self.rule_index;
        let base = self.probe_base;
        let Some(probes) = self.probes.as_mut() else {
            return C::B(cond);
        };
        probes.push(ProbeSite {
            rule,
            text,
            line,
            column,
            sides,
        });
        C::B(Cond::Probe {
            id: base + probes.len() - 1,
            body: Box::new(cond),
        })
    }

    fn err(&self, span: ast::Span, message: impl Into<String>) -> CompileError {
        CompileError {
            file: self.file.to_string(),
            line: self.line_of(span),
            message: message.into(),
        }
    }

    /// The source text of `span`, whitespace collapsed and `//` comments left out (a span
    /// may run on over the comments after its code).
    fn text(&self, span: ast::Span) -> String {
        self.src
            .get(span.start..span.end)
            .map(|s| {
                without_comments(s)
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" ")
            })
            .unwrap_or_default()
    }

    fn slot(&mut self, kind: SlotKind, span: ast::Span) -> Result<usize, CompileError> {
        if self.in_set {
            return Err(self.err(
                span,
                "a temporal operator inside an object set is not supported by the runtime; \
                 move it to the rule's own condition",
            ));
        }
        self.slots.push(kind);
        Ok(self.slots.len() - 1)
    }

    fn rule(&mut self, r: &ast::Rule) -> Result<RulePlan, CompileError> {
        let mut classes = [ClassFilter::default(), ClassFilter::default()];
        let kind = match &r.matches {
            None => MatchKind::Frame,
            Some(m) => {
                for (i, p) in m.patterns.iter().enumerate().take(2) {
                    classes[i] = self.class_filter(&p.classes);
                    self.scope.push((p.binding.name.clone(), i as Slot));
                }
                if m.patterns.len() == 1 {
                    MatchKind::Single
                } else {
                    MatchKind::Pair {
                        unordered: m.unordered,
                    }
                }
            }
        };
        if m_unordered(r) {
            classes[1] = classes[0].clone();
        }
        let mut conj_exprs = Vec::new();
        flatten_and(&r.when, &mut conj_exprs);
        self.probing = true;
        let mut conjuncts = Vec::new();
        for e in &conj_exprs {
            let cond = self.cond(e)?;
            let cmp_expr = match &e.kind {
                ExprKind::Temporal { body, .. } => &**body,
                _ => *e,
            };
            let sides = match &cmp_expr.kind {
                ExprKind::Binary { op, lhs, rhs } if is_cmp(*op) => match self.expr(lhs)? {
                    C::N(_, t) => Some((t, self.text(lhs.span), self.text(rhs.span))),
                    _ => None,
                },
                _ => None,
            };
            conjuncts.push(Conjunct {
                text: self.text(e.span),
                cond,
                sides,
            });
        }
        // `expr` above may have allocated slots twice for comparison sides; rebuild cleanly.
        self.slots.clear();
        self.horizon_us = 0;
        if let Some(p) = self.probes.as_mut() {
            p.clear();
        }
        let mut conjuncts2 = Vec::new();
        for (e, c) in conj_exprs.iter().zip(conjuncts) {
            let cond = self.cond(e)?;
            conjuncts2.push(Conjunct { cond, ..c });
        }
        let conjuncts = conjuncts2;
        let when = match conjuncts.as_slice() {
            [one] => one.cond.clone(),
            _ => Cond::And(
                conjuncts
                    .iter()
                    .map(|c| (c.cond.clone(), c.cond.stateful()))
                    .collect(),
            ),
        };
        let join = match kind {
            MatchKind::Pair { .. } => Some(self.join(&conjuncts)),
            _ => None,
        };
        let until = match &r.until {
            Some(e) => Some(self.cond(e)?),
            None => None,
        };
        self.probing = false;
        let (emit_name, emit) = match &r.emit {
            Some(em) => {
                let mut fields = Vec::new();
                for f in &em.fields {
                    let v = match self.expr(&f.value)? {
                        C::N(n, t) => AnyExpr::Num(n, t),
                        C::B(b) => AnyExpr::Bool(b),
                        C::S(s) => AnyExpr::Str(s),
                        C::O(s) => AnyExpr::Obj(s),
                        C::Objects(set) => AnyExpr::Objects(Box::new(set)),
                        _ => {
                            return Err(self.err(
                                f.value.span,
                                format!("event field `{}` must be a single value", f.name.name),
                            ))
                        }
                    };
                    fields.push((f.name.name.clone(), v));
                }
                (em.event.name.clone(), fields)
            }
            None => (r.name.name.clone(), Vec::new()),
        };
        let update_on = r
            .meta
            .update_on
            .iter()
            .filter_map(|f| emit.iter().position(|(n, _)| *n == f.name))
            .collect();
        let suppress_us = match &r.meta.suppress {
            Some(e) => us(self.constant(e)?),
            None => 0,
        };
        let plan = RulePlan {
            name: r.name.name.clone(),
            file: self.file.to_string(),
            line: self.line_of(r.span),
            title: r.meta.title.as_ref().map(|t| t.value.clone()),
            severity: r.meta.severity.as_ref().map(|s| s.value.keyword()),
            denm: r
                .meta
                .denm
                .as_ref()
                .map(|d| (d.cause.value, d.sub_cause.as_ref().map(|s| s.value))),
            kind,
            classes,
            when,
            conjuncts,
            join,
            until,
            emit_name,
            emit,
            suppress_us,
            update_on,
            slots: self.slots.len(),
            slot_kinds: std::mem::take(&mut self.slots),
            horizon_us: self.horizon_us,
        };
        self.scope.clear();
        Ok(plan)
    }

    fn class_filter(&mut self, classes: &[ast::Ident]) -> ClassFilter {
        let mut out = Vec::new();
        for c in classes {
            match schema::expand_class(&c.name) {
                Some(list) => out.extend(list.into_iter().map(|n| self.syms.intern(n))),
                None => out.push(self.syms.intern(&c.name)),
            }
        }
        ClassFilter(out)
    }

    /// Splits a pair rule's conjuncts into per-object filters, the join keys and the rest.
    fn join(&self, conjuncts: &[Conjunct]) -> PairJoin {
        let mut j = PairJoin::default();
        for c in conjuncts {
            let mut used = [false; MAX_SLOTS];
            cond_slots(&c.cond, &mut used);
            let st = c.cond.stateful();
            if !st && used[0] && !used[1] {
                j.alpha_a.push(c.cond.clone());
                continue;
            }
            if !st && used[1] && !used[0] {
                j.alpha_b.push(c.cond.clone());
                continue;
            }
            match &c.cond {
                Cond::StrEq(true, Str::Field(x, StrField::Lane), Str::Field(y, StrField::Lane))
                    if (*x, *y) == (0, 1) || (*x, *y) == (1, 0) =>
                {
                    j.lane_key = true
                }
                Cond::CmpK(CmpOp::Lt | CmpOp::Le, Num::Distance(x, y), k)
                    if x != y && *x < 2 && *y < 2 && j.radius.is_none() =>
                {
                    j.radius = Some(Num::Const(*k))
                }
                Cond::Cmp(CmpOp::Lt | CmpOp::Le, Num::Distance(x, y), r)
                | Cond::Cmp(CmpOp::Gt | CmpOp::Ge, r, Num::Distance(x, y))
                    if x != y && *x < 2 && *y < 2 && !num_uses_slots(r) && j.radius.is_none() =>
                {
                    j.radius = Some(r.clone())
                }
                _ => {}
            }
            j.rest.push((c.cond.clone(), st));
        }
        j
    }

    fn constant(&mut self, e: &Expr) -> Result<f64, CompileError> {
        match self.expr(e)? {
            C::N(Num::Const(v), _) => Ok(v),
            _ => Err(self.err(e.span, "expected a constant number")),
        }
    }

    fn cond(&mut self, e: &Expr) -> Result<Cond, CompileError> {
        match self.expr(e)? {
            C::B(c) => Ok(c),
            _ => Err(self.err(
                e.span,
                format!("expected a condition, found `{}`", self.text(e.span)),
            )),
        }
    }

    fn num(&mut self, e: &Expr) -> Result<(Num, Type), CompileError> {
        match self.expr(e)? {
            C::N(n, t) => Ok((n, t)),
            _ => Err(self.err(
                e.span,
                format!("expected a number, found `{}`", self.text(e.span)),
            )),
        }
    }

    fn obj(&mut self, e: &Expr) -> Result<Slot, CompileError> {
        match self.expr(e)? {
            C::O(s) => Ok(s),
            _ => Err(self.err(
                e.span,
                format!("expected an object binding, found `{}`", self.text(e.span)),
            )),
        }
    }

    fn window(&mut self, w: &Option<Box<Expr>>, span: ast::Span) -> Result<i64, CompileError> {
        let Some(w) = w else {
            return Err(self.err(span, "unbounded look-back: give the window a duration"));
        };
        let d = us(self.constant(w)?);
        self.horizon_us = self.horizon_us.max(d);
        Ok(d)
    }

    fn expr(&mut self, e: &Expr) -> Result<C, CompileError> {
        let c = self.expr_unprobed(e)?;
        Ok(self.probe(e, c))
    }

    fn expr_unprobed(&mut self, e: &Expr) -> Result<C, CompileError> {
        Ok(match &e.kind {
            ExprKind::Literal(l) => match l {
                Literal::Number(v) => C::N(Num::Const(*v), Type::Number),
                Literal::Quantity(q) => C::N(Num::Const(q.si), q.unit.ty()),
                Literal::Bool(b) => C::B(Cond::Const(*b)),
                Literal::String(s) => C::S(Str::Const(self.syms.intern(s))),
                _ => return Err(self.err(e.span, "unsupported literal")),
            },
            ExprKind::Name(id) => {
                if let Some((_, s)) = self.scope.iter().rev().find(|(n, _)| *n == id.name) {
                    C::O(*s)
                } else if let Some(v) = self.params.get(&id.name) {
                    let ty = self.param_type(&id.name);
                    match v {
                        Value::Number(x) => C::N(Num::Const(*x), ty),
                        Value::Bool(b) => C::B(Cond::Const(*b)),
                        Value::String(s) => C::S(Str::Const(self.syms.intern(s))),
                    }
                } else if id.name == "context" {
                    C::Context
                } else {
                    return Err(self.err(id.span, format!("unknown name `{}`", id.name)));
                }
            }
            ExprKind::Field { base, field } => {
                let f = field.name.as_str();
                match self.expr(base)? {
                    C::O(s) => match (self.fields.push(f.to_string()), f).1 {
                        "ts" => C::N(Num::Field(s, NumField::Ts), Type::Time),
                        "lat" => C::N(Num::Field(s, NumField::Lat), Type::Angle),
                        "lon" => C::N(Num::Field(s, NumField::Lon), Type::Angle),
                        "frame" => C::N(Num::Field(s, NumField::Frame), Type::Number),
                        "score" => C::N(Num::Field(s, NumField::Score), Type::Number),
                        "speed_mps" => C::N(Num::Field(s, NumField::Speed), Type::Speed),
                        "heading_deg" => C::N(Num::Field(s, NumField::Heading), Type::Angle),
                        "lane_index" => C::N(Num::Field(s, NumField::LaneIndex), Type::Number),
                        "lateral_offset_m" => {
                            C::N(Num::Field(s, NumField::LateralOffset), Type::Length)
                        }
                        "temp_c" => C::N(Num::Field(s, NumField::Temp), Type::Temperature),
                        "object" => C::S(Str::Field(s, StrField::Object)),
                        "class" => C::S(Str::Field(s, StrField::Class)),
                        "lane" => C::S(Str::Field(s, StrField::Lane)),
                        "source" => C::S(Str::Field(s, StrField::Source)),
                        "u" => C::ListField(s, false),
                        "bbox" => C::ListField(s, true),
                        _ => return Err(self.err(field.span, format!("unknown field `{f}`"))),
                    },
                    C::Context => match (self.fields.push("context".into()), f).1 {
                        "weather" => C::S(Str::Ctx(CtxStr::Weather)),
                        "light" => C::S(Str::Ctx(CtxStr::Light)),
                        "road" => C::S(Str::Ctx(CtxStr::Road)),
                        "weather_confidence" => {
                            C::N(Num::Ctx(CtxNum::WeatherConfidence), Type::Number)
                        }
                        "light_confidence" => C::N(Num::Ctx(CtxNum::LightConfidence), Type::Number),
                        "road_confidence" => C::N(Num::Ctx(CtxNum::RoadConfidence), Type::Number),
                        "thermal_ambient_c" => {
                            C::N(Num::Ctx(CtxNum::ThermalAmbient), Type::Temperature)
                        }
                        _ => {
                            return Err(self.err(field.span, format!("unknown context field `{f}`")))
                        }
                    },
                    _ => return Err(self.err(e.span, "a field of something that is not an object")),
                }
            }
            ExprKind::Index { base, index } => {
                let i = self.constant(index)?;
                if i < 0.0 || i.fract() != 0.0 {
                    return Err(self.err(index.span, "a list index must be a whole number >= 0"));
                }
                match self.expr(base)? {
                    C::ListField(s, false) => C::N(Num::U(s, i as usize), Type::Number),
                    C::ListField(s, true) => C::N(Num::Bbox(s, i as usize), Type::Number),
                    C::List(mut items) if (i as usize) < items.len() => {
                        items.swap_remove(i as usize)
                    }
                    _ => return Err(self.err(e.span, "index out of range or not a list")),
                }
            }
            ExprKind::List(items) => {
                let mut v = Vec::new();
                for it in items {
                    v.push(self.expr(it)?);
                }
                C::List(v)
            }
            ExprKind::Unary { op, operand } => match op {
                UnaryOp::Neg => {
                    let (n, t) = self.num(operand)?;
                    C::N(fold1(Num::Neg(Box::new(n))), t)
                }
                UnaryOp::Not => C::B(Cond::Not(Box::new(self.cond(operand)?))),
                _ => return Err(self.err(e.span, "unsupported operator")),
            },
            ExprKind::Binary { op, lhs, rhs } => self.binary(*op, lhs, rhs, e.span)?,
            ExprKind::Call { func, args } => self.call(func, args, e.span)?,
            ExprKind::Temporal { op, window, body } => {
                let w = self.window(window, e.span)?;
                match op {
                    TemporalOp::For => {
                        let slot = self.slot(SlotKind::For, e.span)?;
                        C::B(Cond::For {
                            slot,
                            window_us: w,
                            body: Box::new(self.cond(body)?),
                        })
                    }
                    TemporalOp::Within => {
                        let slot = self.slot(SlotKind::Within, e.span)?;
                        C::B(Cond::Within {
                            slot,
                            window_us: w,
                            body: Box::new(self.cond(body)?),
                        })
                    }
                    TemporalOp::ForAtLeast { min } => {
                        let slot = self.slot(SlotKind::ForAtLeast, e.span)?;
                        let (min, _) = self.num(min)?;
                        C::B(Cond::ForAtLeast {
                            slot,
                            window_us: w,
                            min,
                            body: Box::new(self.cond(body)?),
                        })
                    }
                    _ => return Err(self.err(e.span, "unsupported temporal operator")),
                }
            }
            ExprKind::Edge { kind, body } => {
                let slot = self.slot(SlotKind::Edge, e.span)?;
                C::B(Cond::Edge {
                    slot,
                    rising: matches!(kind, EdgeKind::Rising),
                    body: Box::new(self.cond(body)?),
                })
            }
            ExprKind::Quantifier { kind, set } => {
                let s = self.set(set)?;
                match kind {
                    QuantifierKind::Count => C::N(Num::Count(Box::new(s)), Type::Number),
                    QuantifierKind::Exists => C::B(Cond::Exists(Box::new(s))),
                    QuantifierKind::Forall => C::B(Cond::Forall(Box::new(s))),
                    QuantifierKind::Objects => C::Objects(s),
                    _ => return Err(self.err(e.span, "unsupported quantifier")),
                }
            }
            ExprKind::SetAggregate { func, value, set } => {
                let s = self.set(set)?;
                self.scope.push((set.binding.name.clone(), s.slot));
                let was = std::mem::replace(&mut self.in_set, true);
                let r = self.num(value);
                self.in_set = was;
                self.scope.pop();
                let (v, t) = r?;
                C::N(Num::SetAgg(*func, Box::new(v), Box::new(s)), t)
            }
            ExprKind::WindowAggregate {
                func,
                value,
                window,
            } => {
                let w = self.window(window, e.span)?;
                let slot = self.slot(SlotKind::Win, e.span)?;
                let (v, t) = match self.expr(value)? {
                    C::N(n, t) => (n, t),
                    C::B(b) => (Num::FromBool(Box::new(b)), Type::Number),
                    _ => return Err(self.err(value.span, "expected a number or a condition")),
                };
                let t = if matches!(func, AggFunc::Count) {
                    Type::Number
                } else {
                    t
                };
                C::N(
                    Num::WinAgg {
                        slot,
                        func: *func,
                        value: Box::new(v),
                        window_us: w,
                    },
                    t,
                )
            }
            ExprKind::Combinator { kind, items } => {
                let mut v = Vec::new();
                for it in items {
                    v.push(self.cond(it)?);
                }
                match kind {
                    CombinatorKind::AllOf => C::B(Cond::And(
                        v.into_iter()
                            .map(|c| {
                                let s = c.stateful();
                                (c, s)
                            })
                            .collect(),
                    )),
                    CombinatorKind::AnyOf => C::B(Cond::Or(
                        v.into_iter()
                            .map(|c| {
                                let s = c.stateful();
                                (c, s)
                            })
                            .collect(),
                    )),
                    CombinatorKind::KOf(k) => {
                        let (k, _) = self.num(k)?;
                        C::B(Cond::KOf(k, v))
                    }
                    _ => return Err(self.err(e.span, "unsupported combinator")),
                }
            }
            ExprKind::Hysteresis {
                value,
                direction,
                threshold,
                release,
            } => {
                let slot = self.slot(SlotKind::Hyst, e.span)?;
                let (value, _) = self.num(value)?;
                let (threshold, _) = self.num(threshold)?;
                let (release, _) = self.num(release)?;
                C::B(Cond::Hyst {
                    slot,
                    above: matches!(direction, HysteresisDir::Above),
                    value,
                    threshold,
                    release,
                })
            }
            _ => return Err(self.err(e.span, "unsupported expression")),
        })
    }

    fn param_type(&self, name: &str) -> Type {
        self.types.get(name).cloned().unwrap_or(Type::Number)
    }

    fn set(&mut self, set: &ast::ObjectSet) -> Result<Set, CompileError> {
        let depth = self
            .scope
            .iter()
            .map(|(_, s)| *s as usize + 1)
            .max()
            .unwrap_or(0);
        let slot = depth.max(2);
        if slot >= MAX_SLOTS {
            return Err(self.err(
                set.span,
                format!("object sets nested more than {} deep", MAX_SLOTS - 2),
            ));
        }
        let slot = slot as Slot;
        let classes = self.class_filter(&set.classes);
        let scope = match &set.scope {
            Scope::All => SetScope::All,
            Scope::Zone(z) => {
                let name = match self.expr(z)? {
                    C::S(Str::Const(s)) => self.syms.name(s).to_string(),
                    _ => return Err(self.err(z.span, "a zone is named by a constant string")),
                };
                SetScope::Zone(self.site.and_then(|s| s.zone_index(&name)))
            }
            Scope::Lane(l) => {
                self.needs_lane = true;
                match self.expr(l)? {
                    C::S(s) => SetScope::Lane(s),
                    _ => return Err(self.err(l.span, "`in lane` takes a string")),
                }
            }
            Scope::Radius { radius, center } => {
                self.needs_lat = true;
                let (r, _) = self.num(radius)?;
                let c = self.obj(center)?;
                SetScope::Radius(r, c)
            }
            _ => return Err(self.err(set.span, "unsupported set scope")),
        };
        self.scope.push((set.binding.name.clone(), slot));
        let was = std::mem::replace(&mut self.in_set, true);
        let cond = match &set.condition {
            Some(c) => self.cond(c).map(Some),
            None => Ok(None),
        };
        self.in_set = was;
        self.scope.pop();
        Ok(Set {
            slot,
            classes,
            scope,
            cond: cond?,
        })
    }

    fn binary(
        &mut self,
        op: BinaryOp,
        lhs: &Expr,
        rhs: &Expr,
        span: ast::Span,
    ) -> Result<C, CompileError> {
        let cmp = |op: BinaryOp| match op {
            BinaryOp::Eq => Some(CmpOp::Eq),
            BinaryOp::Ne => Some(CmpOp::Ne),
            BinaryOp::Lt => Some(CmpOp::Lt),
            BinaryOp::Le => Some(CmpOp::Le),
            BinaryOp::Gt => Some(CmpOp::Gt),
            BinaryOp::Ge => Some(CmpOp::Ge),
            _ => None,
        };
        Ok(match op {
            BinaryOp::And | BinaryOp::Or => {
                let a = self.cond(lhs)?;
                let b = self.cond(rhs)?;
                let items = vec![(a.clone(), a.stateful()), (b.clone(), b.stateful())];
                let items = flatten_same(op == BinaryOp::And, items);
                if op == BinaryOp::And {
                    C::B(Cond::And(items))
                } else {
                    C::B(Cond::Or(items))
                }
            }
            BinaryOp::In => {
                let a = self.expr(lhs)?;
                let list = match self.expr(rhs)? {
                    C::List(v) => v,
                    _ => return Err(self.err(rhs.span, "`in` takes a list")),
                };
                match a {
                    C::N(n, _) => {
                        let mut v = Vec::new();
                        for it in list {
                            match it {
                                C::N(x, _) => v.push(x),
                                _ => return Err(self.err(rhs.span, "list items must be numbers")),
                            }
                        }
                        C::B(Cond::InNum(n, v))
                    }
                    C::S(s) => {
                        let mut v = Vec::new();
                        for it in list {
                            match it {
                                C::S(x) => v.push(x),
                                _ => return Err(self.err(rhs.span, "list items must be strings")),
                            }
                        }
                        C::B(Cond::InStr(s, v))
                    }
                    _ => return Err(self.err(lhs.span, "`in` needs a number or a string")),
                }
            }
            BinaryOp::Add | BinaryOp::Sub | BinaryOp::Mul | BinaryOp::Div => {
                let (a, ta) = self.num(lhs)?;
                let (b, tb) = self.num(rhs)?;
                let aop = match op {
                    BinaryOp::Add => ArOp::Add,
                    BinaryOp::Sub => ArOp::Sub,
                    BinaryOp::Mul => ArOp::Mul,
                    _ => ArOp::Div,
                };
                let t = result_type(aop, &ta, &tb);
                C::N(fold2(aop, a, b), t)
            }
            _ => {
                let Some(c) = cmp(op) else {
                    return Err(self.err(span, "unsupported operator"));
                };
                let a = self.expr(lhs)?;
                let b = self.expr(rhs)?;
                self.cmp_type = match &a {
                    C::N(_, t) => Some(t.clone()),
                    _ => None,
                };
                match (a, b) {
                    (C::N(x, _), C::N(Num::Const(k), _)) if !self.keep_cmp => {
                        C::B(Cond::CmpK(c, x, k))
                    }
                    (C::N(x, _), C::N(y, _)) => C::B(Cond::Cmp(c, x, y)),
                    (C::S(x), C::S(y)) if matches!(c, CmpOp::Eq | CmpOp::Ne) => {
                        C::B(Cond::StrEq(c == CmpOp::Eq, x, y))
                    }
                    (C::O(x), C::O(y)) if matches!(c, CmpOp::Eq | CmpOp::Ne) => {
                        C::B(Cond::ObjEq(c == CmpOp::Eq, x, y))
                    }
                    (C::B(x), C::B(y)) if matches!(c, CmpOp::Eq | CmpOp::Ne) => {
                        C::B(Cond::BoolEq(c == CmpOp::Eq, Box::new(x), Box::new(y)))
                    }
                    _ => return Err(self.err(span, "these values cannot be compared")),
                }
            }
        })
    }

    fn call(
        &mut self,
        func: &ast::Ident,
        args: &[Expr],
        span: ast::Span,
    ) -> Result<C, CompileError> {
        let n = func.name.as_str();
        let arity = |k: usize| -> Result<(), CompileError> {
            if args.len() == k {
                Ok(())
            } else {
                Err(CompileError {
                    file: String::new(),
                    line: 0,
                    message: format!("`{n}` takes {k} arguments"),
                })
            }
        };
        Ok(match n {
            "abs" => {
                arity(1).map_err(|e| self.err(span, e.message))?;
                let (a, t) = self.num(&args[0])?;
                C::N(fold1(Num::Abs(Box::new(a))), t)
            }
            "min" | "max" => {
                let mut v = Vec::new();
                let mut ty = Type::Number;
                for a in args {
                    let (x, t) = self.num(a)?;
                    ty = t;
                    v.push(x);
                }
                C::N(Num::MinMax(n == "max", v), ty)
            }
            "distance" | "heading_diff" | "same_lane" | "ahead_of" => {
                arity(2).map_err(|e| self.err(span, e.message))?;
                let a = self.obj(&args[0])?;
                let b = self.obj(&args[1])?;
                match n {
                    "distance" => C::N(Num::Distance(a, b), Type::Length),
                    "heading_diff" => C::N(Num::HeadingDiff(a, b), Type::Angle),
                    "same_lane" => C::B(Cond::SameLane(a, b)),
                    _ => C::B(Cond::AheadOf(a, b)),
                }
            }
            "lateral_offset"
            | "lane_half_width"
            | "lane_of"
            | "lane_change"
            | "lane_from"
            | "lane_to"
            | "lane_change_direction"
            | "lane_heading"
            | "wrong_way"
            | "lane_allows"
            | "gap_ahead"
            | "time_gap_ahead" => {
                arity(1).map_err(|e| self.err(span, e.message))?;
                if matches!(
                    n,
                    "lane_heading" | "wrong_way" | "lane_allows" | "gap_ahead" | "time_gap_ahead"
                ) {
                    self.needs_lane_geo = true;
                }
                if n == "lane_allows" {
                    self.fields.push("class".into());
                }
                self.needs_lanes = true;
                // `lane_index` too: without offsets, its change is what makes a record's
                // lane change lateral
                for f in [
                    "lat",
                    "lon",
                    "speed_mps",
                    "heading_deg",
                    "lane",
                    "lane_index",
                    "lateral_offset_m",
                ] {
                    self.fields.push(f.into());
                }
                let a = self.obj(&args[0])?;
                match n {
                    "lateral_offset" => C::N(Num::LateralOffset(a), Type::Length),
                    "lane_half_width" => C::N(Num::LaneHalfWidth(a), Type::Length),
                    "lane_change" => C::B(Cond::LaneChange(a)),
                    "wrong_way" => C::B(Cond::WrongWay(a)),
                    "lane_allows" => C::B(Cond::LaneAllows(a)),
                    "lane_heading" => C::N(Num::LaneHeading(a), Type::Angle),
                    "gap_ahead" => C::N(Num::GapAhead(a), Type::Length),
                    "time_gap_ahead" => C::N(Num::TimeGapAhead(a), Type::Duration),
                    "lane_from" => C::S(Str::LaneFrom(a)),
                    "lane_to" => C::S(Str::LaneTo(a)),
                    "lane_change_direction" => C::S(Str::LaneDirection(a)),
                    _ => C::S(Str::LaneOf(a)),
                }
            }
            "inside" => {
                arity(2).map_err(|e| self.err(span, e.message))?;
                let a = self.obj(&args[0])?;
                let name = match self.expr(&args[1])? {
                    C::S(Str::Const(s)) => self.syms.name(s).to_string(),
                    _ => return Err(self.err(args[1].span, "a zone is named by a constant string")),
                };
                let zone = match self.site {
                    Some(site) => match site.zone_index(&name) {
                        Some(z) => Some(z),
                        None => {
                            let names: Vec<&str> =
                                site.zones.iter().map(|z| z.name.as_str()).collect();
                            let hint =
                                roadctx_grammar::diag::did_you_mean(&name, names.iter().copied())
                                    .map(|n| format!("; did you mean `{n}`?"))
                                    .unwrap_or_default();
                            return Err(self.err(
                                args[1].span,
                                format!(
                                    "the site has no zone `{name}` (its zones: {}){hint}",
                                    if names.is_empty() {
                                        "none".to_string()
                                    } else {
                                        names.join(", ")
                                    }
                                ),
                            ));
                        }
                    },
                    None => None,
                };
                C::B(Cond::Inside(a, zone))
            }
            "weighted" => {
                arity(2).map_err(|e| self.err(span, e.message))?;
                let weights = match self.expr(&args[1])? {
                    C::List(v) => {
                        let mut w = Vec::new();
                        for x in v {
                            match x {
                                C::N(x, _) => w.push(x),
                                _ => return Err(self.err(args[1].span, "weights must be numbers")),
                            }
                        }
                        w
                    }
                    _ => return Err(self.err(args[1].span, "weights must be a list")),
                };
                match self.expr(&args[0])? {
                    C::ListField(s, false) => C::N(Num::WeightedU(s, weights), Type::Number),
                    C::List(v) => {
                        let mut vals = Vec::new();
                        for x in v {
                            match x {
                                C::N(x, _) => vals.push(x),
                                _ => return Err(self.err(args[0].span, "values must be numbers")),
                            }
                        }
                        C::N(Num::Weighted(vals, weights), Type::Number)
                    }
                    _ => return Err(self.err(args[0].span, "`weighted` takes `o.u` or a list")),
                }
            }
            _ => return Err(self.err(func.span, format!("unknown function `{n}`"))),
        })
    }
}

fn m_unordered(r: &ast::Rule) -> bool {
    r.matches.as_ref().is_some_and(|m| m.unordered)
}

fn is_cmp(op: BinaryOp) -> bool {
    matches!(
        op,
        BinaryOp::Eq | BinaryOp::Ne | BinaryOp::Lt | BinaryOp::Le | BinaryOp::Gt | BinaryOp::Ge
    )
}

fn flatten_and<'e>(e: &'e Expr, out: &mut Vec<&'e Expr>) {
    match &e.kind {
        ExprKind::Binary {
            op: BinaryOp::And,
            lhs,
            rhs,
        } => {
            flatten_and(lhs, out);
            flatten_and(rhs, out);
        }
        _ => out.push(e),
    }
}

fn flatten_same(and: bool, items: Vec<(Cond, bool)>) -> Vec<(Cond, bool)> {
    let mut out = Vec::new();
    for (c, s) in items {
        match c {
            Cond::And(v) if and => out.extend(v),
            Cond::Or(v) if !and => out.extend(v),
            c => out.push((c, s)),
        }
    }
    out
}

fn result_type(op: ArOp, a: &Type, b: &Type) -> Type {
    let dimless = |t: &Type| matches!(t, Type::Number | Type::Percent);
    match op {
        ArOp::Add | ArOp::Sub => {
            if dimless(a) {
                b.clone()
            } else {
                a.clone()
            }
        }
        ArOp::Mul => match (a, b) {
            (Type::Speed, Type::Duration) | (Type::Duration, Type::Speed) => Type::Length,
            _ if dimless(a) => b.clone(),
            _ => a.clone(),
        },
        ArOp::Div => match (a, b) {
            (Type::Length, Type::Duration) => Type::Speed,
            (Type::Length, Type::Speed) => Type::Duration,
            _ if a == b => Type::Number,
            _ => a.clone(),
        },
    }
}

fn fold1(n: Num) -> Num {
    match n {
        Num::Neg(b) => match *b {
            Num::Const(v) => Num::Const(-v),
            x => Num::Neg(Box::new(x)),
        },
        Num::Abs(b) => match *b {
            Num::Const(v) => Num::Const(v.abs()),
            x => Num::Abs(Box::new(x)),
        },
        x => x,
    }
}

fn fold2(op: ArOp, a: Num, b: Num) -> Num {
    if let (Num::Const(x), Num::Const(y)) = (&a, &b) {
        return Num::Const(match op {
            ArOp::Add => x + y,
            ArOp::Sub => x - y,
            ArOp::Mul => x * y,
            ArOp::Div => x / y,
        });
    }
    Num::Bin(op, Box::new(a), Box::new(b))
}

fn num_uses_slots(n: &Num) -> bool {
    let mut used = [false; MAX_SLOTS];
    num_slots(n, &mut used);
    used.iter().any(|u| *u)
}

/// Marks the environment slots a condition reads.
pub(crate) fn cond_slots(c: &Cond, used: &mut [bool; MAX_SLOTS]) {
    let mut m = |s: Slot| {
        if let Some(u) = used.get_mut(s as usize) {
            *u = true
        }
    };
    match c {
        Cond::Const(_) => {}
        Cond::Cmp(_, a, b) => {
            num_slots(a, used);
            num_slots(b, used);
        }
        Cond::CmpK(_, a, _) => num_slots(a, used),
        Cond::StrEq(_, a, b) => {
            str_slots(a, used);
            str_slots(b, used);
        }
        Cond::ObjEq(_, a, b) | Cond::SameLane(a, b) | Cond::AheadOf(a, b) => {
            m(*a);
            m(*b);
        }
        Cond::BoolEq(_, a, b) => {
            cond_slots(a, used);
            cond_slots(b, used);
        }
        Cond::InNum(a, l) => {
            num_slots(a, used);
            l.iter().for_each(|x| num_slots(x, used));
        }
        Cond::InStr(a, l) => {
            str_slots(a, used);
            l.iter().for_each(|x| str_slots(x, used));
        }
        Cond::And(v) | Cond::Or(v) => v.iter().for_each(|(x, _)| cond_slots(x, used)),
        Cond::Not(x) | Cond::Probe { body: x, .. } => cond_slots(x, used),
        Cond::KOf(k, v) => {
            num_slots(k, used);
            v.iter().for_each(|x| cond_slots(x, used));
        }
        Cond::For { body, .. } | Cond::Within { body, .. } | Cond::Edge { body, .. } => {
            cond_slots(body, used)
        }
        Cond::ForAtLeast { body, min, .. } => {
            num_slots(min, used);
            cond_slots(body, used);
        }
        Cond::Hyst {
            value,
            threshold,
            release,
            ..
        } => {
            num_slots(value, used);
            num_slots(threshold, used);
            num_slots(release, used);
        }
        Cond::Exists(s) | Cond::Forall(s) => set_slots(s, used),
        Cond::Inside(a, _) | Cond::LaneChange(a) | Cond::WrongWay(a) | Cond::LaneAllows(a) => m(*a),
    }
}

fn set_slots(s: &Set, used: &mut [bool; MAX_SLOTS]) {
    match &s.scope {
        SetScope::Lane(x) => str_slots(x, used),
        SetScope::Radius(r, c) => {
            num_slots(r, used);
            if let Some(u) = used.get_mut(*c as usize) {
                *u = true
            }
        }
        _ => {}
    }
    if let Some(c) = &s.cond {
        cond_slots(c, used);
    }
    // The set's own binding is not a slot of the enclosing expression.
    if let Some(u) = used.get_mut(s.slot as usize) {
        *u = false;
    }
}

fn num_slots(n: &Num, used: &mut [bool; MAX_SLOTS]) {
    let mut m = |s: Slot| {
        if let Some(u) = used.get_mut(s as usize) {
            *u = true
        }
    };
    match n {
        Num::Const(_) | Num::Ctx(_) => {}
        Num::Field(s, _) | Num::U(s, _) | Num::Bbox(s, _) => m(*s),
        Num::LateralOffset(s)
        | Num::LaneHalfWidth(s)
        | Num::WeightedU(s, _)
        | Num::LaneHeading(s)
        | Num::GapAhead(s)
        | Num::TimeGapAhead(s) => m(*s),
        Num::Distance(a, b) | Num::HeadingDiff(a, b) => {
            m(*a);
            m(*b);
        }
        Num::Neg(a) | Num::Abs(a) => num_slots(a, used),
        Num::Bin(_, a, b) => {
            num_slots(a, used);
            num_slots(b, used);
        }
        Num::MinMax(_, v) => v.iter().for_each(|x| num_slots(x, used)),
        Num::Weighted(a, b) => {
            a.iter().for_each(|x| num_slots(x, used));
            b.iter().for_each(|x| num_slots(x, used));
        }
        Num::Count(s) => set_slots(s, used),
        Num::SetAgg(_, v, s) => {
            let mut inner = [false; MAX_SLOTS];
            num_slots(v, &mut inner);
            inner[s.slot as usize] = false;
            for (u, i) in used.iter_mut().zip(inner) {
                *u |= i;
            }
            set_slots(s, used);
        }
        Num::WinAgg { value, .. } => num_slots(value, used),
        Num::FromBool(c) => cond_slots(c, used),
    }
}

fn str_slots(s: &Str, used: &mut [bool; MAX_SLOTS]) {
    match s {
        Str::Field(x, _)
        | Str::LaneOf(x)
        | Str::LaneFrom(x)
        | Str::LaneTo(x)
        | Str::LaneDirection(x) => {
            if let Some(u) = used.get_mut(*x as usize) {
                *u = true
            }
        }
        _ => {}
    }
}
