//! The rule unit-test runner behind `roadctx test`: builds each `test` block's frames on a
//! simulated clock (inline `at` / `every` frames and JSONL fixtures), compiles the rules with
//! the test's parameter overrides, runs the engine, and checks each `expect` against the
//! events' starts. A failure says what was expected, what happened (every start of the rule
//! with its fields) and, at the expected time, the first condition that did not hold with the
//! values compared and the margin. Coverage counts, for every rule, whether a test names it
//! and whether each of its conditions (every comparison, temporal operator, object set and
//! boolean built-in of `when` and `until`, nested ones included) was seen true and false
//! where the engine evaluated it.

use std::collections::BTreeMap;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use roadctx_grammar::ast::{self, Expr, ExprKind, Literal, TestStmt, Timing, UnaryOp};
use roadctx_grammar::check::{CheckedFile, Value};

use super::engine::{EngineOptions, Frame, KeyTrace};
use super::event::{FieldValue, Status};
use super::obj::{parse_ts_us, FrameContext, Interner, Obj, MAX_U};
use super::site::Site;
use super::{compile, Engine, FrameReader};

/// Default clock start of a test without `clock start`.
pub const DEFAULT_START: &str = "2026-01-01T00:00:00Z";

/// The outcome of one test block.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseResult {
    /// Rule file.
    pub file: String,
    /// Test name.
    pub name: String,
    /// One line per failed expectation (with details on the following lines).
    pub failures: Vec<String>,
    /// Expectations checked.
    pub expects: usize,
}

impl CaseResult {
    /// Whether every expectation held.
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

/// One condition of a rule: where it is, and whether the tests saw it true and false.
#[derive(Debug, Clone, PartialEq)]
pub struct CondCoverage {
    /// Source text (whitespace collapsed).
    pub text: String,
    /// 1-based line in the rule's file.
    pub line: usize,
    /// 1-based column (characters).
    pub column: usize,
    /// Seen true in some evaluation.
    pub seen_true: bool,
    /// Seen false in some evaluation.
    pub seen_false: bool,
}

/// Per rule: whether a test names it, and its conditions.
pub type RuleCoverage = (bool, Vec<CondCoverage>);

/// Coverage over all tests run: per rule, whether an `expect` named it, and per condition
/// (every comparison, temporal operator, object set and boolean built-in of `when` and
/// `until`, nested ones included) whether it was seen true and seen false.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Coverage {
    /// (file, rule) → coverage.
    pub rules: BTreeMap<(String, String), RuleCoverage>,
}

/// What a test never exercised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GapKind {
    /// No `expect` names the rule.
    NotNamed,
    /// The condition was never evaluated.
    NeverEvaluated,
    /// The condition was never true.
    NeverTrue,
    /// The condition was never false.
    NeverFalse,
}

impl GapKind {
    /// The words of the gap, as printed.
    pub fn words(self) -> &'static str {
        match self {
            GapKind::NotNamed => "is not named by any test",
            GapKind::NeverEvaluated => "was never evaluated",
            GapKind::NeverTrue => "was never true",
            GapKind::NeverFalse => "was never false",
        }
    }

    /// A stable name (`not_named`, `never_evaluated`, `never_true`, `never_false`).
    pub fn name(self) -> &'static str {
        match self {
            GapKind::NotNamed => "not_named",
            GapKind::NeverEvaluated => "never_evaluated",
            GapKind::NeverTrue => "never_true",
            GapKind::NeverFalse => "never_false",
        }
    }
}

/// A rule or condition no test exercised.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// The rule's file.
    pub file: String,
    /// The rule.
    pub rule: String,
    /// The condition (`None`: the rule itself).
    pub cond: Option<CondCoverage>,
    /// What was missing.
    pub kind: GapKind,
}

impl std::fmt::Display for Gap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.cond {
            None => write!(
                f,
                "{}: rule `{}` {}",
                self.file,
                self.rule,
                self.kind.words()
            ),
            Some(c) => write!(
                f,
                "{}:{}:{}: rule `{}`: `{}` {}",
                self.file,
                c.line,
                c.column,
                self.rule,
                c.text,
                self.kind.words()
            ),
        }
    }
}

impl Coverage {
    /// What no test exercised, in file, rule and source order.
    pub fn gaps(&self) -> Vec<Gap> {
        let mut out = Vec::new();
        for ((file, rule), (named, conds)) in &self.rules {
            let gap = |cond: Option<&CondCoverage>, kind| Gap {
                file: file.clone(),
                rule: rule.clone(),
                cond: cond.cloned(),
                kind,
            };
            if !*named {
                out.push(gap(None, GapKind::NotNamed));
            }
            for c in conds {
                let kind = match (c.seen_true, c.seen_false) {
                    (false, false) => GapKind::NeverEvaluated,
                    (false, true) => GapKind::NeverTrue,
                    (true, false) => GapKind::NeverFalse,
                    (true, true) => continue,
                };
                out.push(gap(Some(c), kind));
            }
        }
        out
    }

    /// Number of conditions over all rules.
    pub fn conditions(&self) -> usize {
        self.rules.values().map(|(_, c)| c.len()).sum()
    }
}

/// Why a test could not be run at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: test `{test}`: {message}")]
pub struct SetupError {
    /// Rule file.
    pub file: String,
    /// Test name.
    pub test: String,
    /// What is wrong.
    pub message: String,
}

fn const_value(e: &Expr) -> Option<Value> {
    match &e.kind {
        ExprKind::Literal(Literal::Number(v)) => Some(Value::Number(*v)),
        ExprKind::Literal(Literal::Quantity(q)) => Some(Value::Number(q.si)),
        ExprKind::Literal(Literal::Bool(b)) => Some(Value::Bool(*b)),
        ExprKind::Literal(Literal::String(s)) => Some(Value::String(s.clone())),
        ExprKind::Unary {
            op: UnaryOp::Neg,
            operand,
        } => match const_value(operand)? {
            Value::Number(v) => Some(Value::Number(-v)),
            _ => None,
        },
        _ => None,
    }
}

fn const_list(e: &Expr) -> Option<Vec<f64>> {
    match &e.kind {
        ExprKind::List(items) => items.iter().map(|i| const_value(i)?.as_f64()).collect(),
        _ => None,
    }
}

fn seconds(e: &Expr) -> Option<f64> {
    const_value(e)?.as_f64()
}

fn us(s: f64) -> i64 {
    (s * 1e6).round() as i64
}

/// Runs every test of `checked` (one root rule file with its includes). With `coverage`,
/// the rules are compiled with coverage probes ([`compile::compile_with_probes`]) and what
/// the tests exercised is added to it.
pub fn run_file(
    checked: &CheckedFile,
    mut coverage: Option<&mut Coverage>,
) -> Vec<Result<CaseResult, SetupError>> {
    if let Some(cov) = coverage.as_deref_mut() {
        for r in &checked.rules {
            cov.rules
                .entry((r.file.clone(), r.rule.name.name.clone()))
                .or_insert((false, Vec::new()));
        }
    }
    let mut out = Vec::new();
    for t in &checked.tests {
        out.push(run_test(checked, &t.file, &t.test, coverage.as_deref_mut()));
    }
    out
}

/// Adds the probe values of one test's engine to `cov`: a condition is matched by its rule,
/// place and text, so the tests of a file (each compiled with its own parameters) add up.
fn add_probes(cov: &mut Coverage, plan: &super::plan::Plan, values: &[(bool, bool)]) {
    for (site, &(t, f)) in plan.probes.iter().zip(values) {
        let Some(rule) = plan.rules.get(site.rule) else {
            continue;
        };
        let entry = cov
            .rules
            .entry((rule.file.clone(), rule.name.clone()))
            .or_insert((false, Vec::new()));
        let text = short(&site.text);
        let key = (site.line, site.column, text.as_str());
        match entry
            .1
            .iter_mut()
            .find(|c| (c.line, c.column, c.text.as_str()) == key)
        {
            Some(c) => {
                c.seen_true |= t;
                c.seen_false |= f;
            }
            None => {
                entry.1.push(CondCoverage {
                    text,
                    line: site.line,
                    column: site.column,
                    seen_true: t,
                    seen_false: f,
                });
                entry.1.sort_by_key(|c| (c.line, c.column));
            }
        }
    }
}

/// A condition's text for a coverage line: at most 80 characters.
fn short(text: &str) -> String {
    if text.chars().count() <= 80 {
        return text.to_string();
    }
    let mut s: String = text.chars().take(79).collect();
    s.push('…');
    s
}

struct Setup {
    frames: BTreeMap<i64, Frame>,
    start_us: i64,
    overrides: BTreeMap<String, Value>,
}

fn build(file: &str, test: &ast::Test, syms: &mut Interner) -> Result<Setup, String> {
    let mut start = None;
    let mut overrides = BTreeMap::new();
    for s in &test.body {
        match s {
            TestStmt::Clock {
                start: Some(st), ..
            } => {
                start = Some(parse_ts_us(&st.value).ok_or_else(|| {
                    format!("clock start `{}` is not an RFC 3339 time", st.value)
                })?);
            }
            TestStmt::Params(sets, _) => {
                for p in sets {
                    let v = const_value(&p.value).ok_or_else(|| {
                        format!("parameter `{}` must be set to a constant", p.name.name)
                    })?;
                    overrides.insert(p.name.name.clone(), v);
                }
            }
            _ => {}
        }
    }
    let mut frames: BTreeMap<i64, Frame> = BTreeMap::new();
    let mut fixture_frames = Vec::new();
    for s in &test.body {
        if let TestStmt::Fixture(path) = s {
            let p = Path::new(file)
                .parent()
                .unwrap_or(Path::new(""))
                .join(&path.value);
            let f = roadctx_grammar::fsread::open_regular(&p)
                .map_err(|e| format!("cannot read fixture `{}`: {}", p.display(), e.reason()))?;
            let mut rd = FrameReader::new(BufReader::new(f));
            let mut fr = Frame::default();
            while rd
                .next_frame(syms, &mut fr)
                .map_err(|e| format!("reading `{}`: {e}", p.display()))?
            {
                fixture_frames.push(fr.clone());
            }
            if let Some(b) = rd.bad.first() {
                return Err(format!("{}:{}: {}", p.display(), b.line, b.reason));
            }
        }
    }
    let start_us = start
        .or_else(|| {
            fixture_frames
                .first()
                .and_then(|f| f.objs.iter().map(|o| o.ts_us).min())
        })
        .or_else(|| parse_ts_us(DEFAULT_START))
        .unwrap_or(0);
    for f in fixture_frames {
        let t = f.objs.iter().map(|o| o.ts_us).min().unwrap_or(start_us);
        let e = frames.entry(t).or_default();
        e.objs.extend(f.objs);
        e.ctx = f.ctx;
    }
    for s in &test.body {
        match s {
            TestStmt::Frame(fr) => {
                let at = seconds(&fr.at).ok_or("a frame time must be a constant duration")?;
                add_frame(&mut frames, start_us + us(at), fr, syms)?;
            }
            TestStmt::Repeat {
                every,
                from,
                to,
                frame,
                ..
            } => {
                let step = us(seconds(every).ok_or("`every` must be a constant duration")?);
                let (a, b) = (
                    us(seconds(from).ok_or("`from` must be a constant duration")?),
                    us(seconds(to).ok_or("`to` must be a constant duration")?),
                );
                if step <= 0 {
                    return Err("`every` must be positive".into());
                }
                if (b - a) / step > 1_000_000 {
                    return Err("more than 1 000 000 frames".into());
                }
                let mut t = a;
                while t <= b {
                    add_frame(&mut frames, start_us + t, frame, syms)?;
                    t += step;
                }
            }
            _ => {}
        }
    }
    Ok(Setup {
        frames,
        start_us,
        overrides,
    })
}

fn add_frame(
    frames: &mut BTreeMap<i64, Frame>,
    ts: i64,
    fr: &ast::Frame,
    syms: &mut Interner,
) -> Result<(), String> {
    let f = frames.entry(ts).or_default();
    for rec in &fr.objects {
        let obj_sym = syms.intern(&rec.id.value);
        let mut o = Obj::new(ts, obj_sym, syms.intern("car"), 0.0, 0.0);
        for fi in &rec.fields {
            let name = fi.name.name.as_str();
            if name == "u" || name == "bbox" {
                let v = const_list(&fi.value)
                    .ok_or_else(|| format!("`{name}` must be a list of numbers"))?;
                if name == "u" {
                    for (i, x) in v.iter().take(MAX_U).enumerate() {
                        o.u[i] = *x;
                    }
                    o.u_len = v.len().min(MAX_U) as u8;
                } else {
                    for (i, x) in v.iter().take(4).enumerate() {
                        o.bbox[i] = *x;
                    }
                }
                continue;
            }
            let v = const_value(&fi.value).ok_or_else(|| {
                format!(
                    "field `{name}` of object `{}` must be a constant",
                    rec.id.value
                )
            })?;
            match (name, v) {
                ("class", Value::String(s)) => o.class = syms.intern(&s),
                ("lane", Value::String(s)) => o.lane = syms.intern(&s),
                ("source", Value::String(s)) => o.source = syms.intern(&s),
                ("lat", Value::Number(x)) => o.lat = x,
                ("lon", Value::Number(x)) => o.lon = x,
                ("frame", Value::Number(x)) => o.frame = x as i64,
                ("score", Value::Number(x)) => o.score = x,
                ("speed_mps", Value::Number(x)) => o.speed_mps = x,
                ("heading_deg", Value::Number(x)) => o.heading_deg = x,
                ("lane_index", Value::Number(x)) => o.lane_index = x,
                ("lateral_offset_m", Value::Number(x)) => o.lateral_offset_m = x,
                ("temp_c", Value::Number(x)) => o.temp_c = x,
                (other, _) => {
                    return Err(format!(
                        "object `{}`: field `{other}` has the wrong type or is not a record field",
                        rec.id.value
                    ))
                }
            }
        }
        f.objs.retain(|x| x.object != obj_sym);
        f.objs.push(o);
    }
    let mut ctx = f.ctx;
    for c in &fr.context {
        let v = const_value(&c.value).ok_or("context values must be constants")?;
        match (c.name.name.as_str(), v) {
            ("weather", Value::String(s)) => ctx.weather = syms.intern(&s),
            ("light", Value::String(s)) => ctx.light = syms.intern(&s),
            ("road", Value::String(s)) => ctx.road = syms.intern(&s),
            ("weather_confidence", Value::Number(x)) => ctx.weather_confidence = x,
            ("light_confidence", Value::Number(x)) => ctx.light_confidence = x,
            ("road_confidence", Value::Number(x)) => ctx.road_confidence = x,
            ("thermal_ambient_c", Value::Number(x)) => ctx.thermal_ambient_c = x,
            (other, _) => return Err(format!("context field `{other}` has the wrong type")),
        }
    }
    f.ctx = ctx;
    let _ = FrameContext::default();
    Ok(())
}

struct Start {
    t_us: i64,
    objects: Vec<String>,
    fields: super::event::Fields,
}

fn run_test(
    checked: &CheckedFile,
    file: &str,
    test: &ast::Test,
    mut cov: Option<&mut Coverage>,
) -> Result<CaseResult, SetupError> {
    let name = test.name.value.clone();
    let setup_err = |m: String| SetupError {
        file: file.to_string(),
        test: name.clone(),
        message: m,
    };
    let mut syms = Interner::default();
    let site = match checked.sites.first() {
        Some(s) => Some(Site::load(&s.resolved).map_err(|e| setup_err(e.to_string()))?),
        None => None,
    };
    let setup = build(file, test, &mut syms).map_err(&setup_err)?;
    let compile = if cov.is_some() {
        compile::compile_with_probes
    } else {
        compile::compile
    };
    let plan = compile(checked, &setup.overrides, site.as_ref(), &mut syms)
        .map_err(|e| setup_err(e.to_string()))?;
    let rule_names: Vec<String> = plan.rules.iter().map(|r| r.name.clone()).collect();
    let rule_files: Vec<String> = plan.rules.iter().map(|r| r.file.clone()).collect();
    let mut engine = Engine::new(plan, syms, site, EngineOptions::default());
    let mut starts: BTreeMap<String, Vec<Start>> = BTreeMap::new();
    let mut traces: Vec<(i64, Vec<Vec<KeyTrace>>)> = Vec::new();
    let mut presence = super::explain::Presence::new(engine.opts.object_timeout_us);
    for (_, mut frame) in setup.frames {
        let (events, mut tr) = engine.eval_frame_traced_all(&mut frame);
        let now = engine.now_us();
        presence.observe(now, frame.objs.iter().map(|o| engine.syms.name(o.object)));
        for k in tr.iter_mut().flatten() {
            presence.fill(k);
        }
        traces.push((now, tr));
        for e in events {
            if e.status == Status::Start {
                starts.entry(e.rule.clone()).or_default().push(Start {
                    t_us: e.ts_us - setup.start_us,
                    objects: e.objects.clone(),
                    fields: e.fields.clone(),
                });
            }
        }
    }
    if let Some(cov) = cov.as_deref_mut() {
        add_probes(cov, &engine.plan, &engine.probe_values());
    }
    let mut failures = Vec::new();
    let mut expects = 0;
    for s in &test.body {
        let TestStmt::Expect(x) = s else { continue };
        expects += 1;
        let rule = &x.rule.name;
        if let (Some(r), Some(cov)) = (
            rule_names.iter().position(|n| n == rule),
            cov.as_deref_mut(),
        ) {
            if let Some(e) = cov.rules.get_mut(&(rule_files[r].clone(), rule.clone())) {
                e.0 = true;
            }
        }
        if let Err(msg) = check_expect(x, rule, &starts, &traces, setup.start_us, &rule_names) {
            failures.push(msg);
        }
    }
    Ok(CaseResult {
        file: file.to_string(),
        name,
        failures,
        expects,
    })
}

fn fmt_s(us: i64) -> String {
    let s = us as f64 / 1e6;
    format!("{} s", trim(s))
}

fn trim(v: f64) -> String {
    let t = format!("{v:.6}");
    let t = t.trim_end_matches('0').trim_end_matches('.');
    if t == "-0" {
        "0".into()
    } else {
        t.to_string()
    }
}

/// An expected event field: one value, or a list (`objects(...)` fields).
#[derive(Debug, Clone)]
enum Want {
    One(Value),
    List(Vec<Value>),
}

fn want_value(e: &Expr) -> Option<Want> {
    match &e.kind {
        ExprKind::List(items) => items
            .iter()
            .map(const_value)
            .collect::<Option<Vec<_>>>()
            .map(Want::List),
        _ => const_value(e).map(Want::One),
    }
}

fn want_eq(want: &Want, got: Option<&FieldValue>) -> bool {
    match (want, got) {
        (Want::One(v), got) => value_eq(v, got),
        (Want::List(w), Some(FieldValue::List(g))) => {
            w.len() == g.len() && w.iter().zip(g).all(|(a, b)| value_eq(a, Some(b)))
        }
        _ => false,
    }
}

fn describe(w: &Want) -> String {
    match w {
        Want::One(v) => describe_want(v),
        Want::List(v) => format!(
            "[{}]",
            v.iter().map(describe_want).collect::<Vec<_>>().join(", ")
        ),
    }
}

fn value_eq(want: &Value, got: Option<&FieldValue>) -> bool {
    match (want, got) {
        (Value::String(a), Some(FieldValue::Str(b))) => a == b,
        (Value::Bool(a), Some(FieldValue::Bool(b))) => a == b,
        (Value::Number(a), Some(FieldValue::Num(b))) => {
            (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
        }
        _ => false,
    }
}

fn describe_want(v: &Value) -> String {
    match v {
        Value::String(s) => format!("{s:?}"),
        Value::Bool(b) => b.to_string(),
        Value::Number(x) => trim(*x),
    }
}

fn check_expect(
    x: &ast::Expect,
    rule: &str,
    starts: &BTreeMap<String, Vec<Start>>,
    traces: &[(i64, Vec<Vec<KeyTrace>>)],
    start_us: i64,
    rule_names: &[String],
) -> Result<(), String> {
    let none = Vec::new();
    let all = starts.get(rule).unwrap_or(&none);
    let (lo, hi, when_txt, probe) = match &x.timing {
        Timing::At { at, tolerance } => {
            let at = us(seconds(at).unwrap_or(0.0));
            let tol = tolerance.as_ref().and_then(seconds).map(us).unwrap_or(0);
            (
                at - tol,
                at + tol,
                if tol > 0 {
                    format!(" at {} ± {}", fmt_s(at), fmt_s(tol))
                } else {
                    format!(" at {}", fmt_s(at))
                },
                Some(at),
            )
        }
        Timing::Before(t) => {
            let t = us(seconds(t).unwrap_or(0.0));
            (i64::MIN, t - 1, format!(" before {}", fmt_s(t)), None)
        }
        Timing::After(t) => {
            let t = us(seconds(t).unwrap_or(0.0));
            (t + 1, i64::MAX, format!(" after {}", fmt_s(t)), None)
        }
        Timing::Between(a, b) => {
            let (a, b) = (us(seconds(a).unwrap_or(0.0)), us(seconds(b).unwrap_or(0.0)));
            (
                a,
                b,
                format!(" between {} and {}", fmt_s(a), fmt_s(b)),
                Some(a),
            )
        }
        _ => (i64::MIN, i64::MAX, String::new(), None),
    };
    let with: Vec<(String, Want)> = x
        .with
        .iter()
        .filter_map(|f| Some((f.name.name.clone(), want_value(&f.value)?)))
        .collect();
    let matching = all
        .iter()
        .filter(|s| s.t_us >= lo && s.t_us <= hi)
        .filter(|s| with.iter().all(|(k, v)| want_eq(v, s.fields.get(k))))
        .count();
    let times = x.times.as_ref().and_then(seconds).map(|n| n as usize);
    let ok = match (x.negated, times) {
        (false, None) => matching >= 1,
        (false, Some(n)) => matching == n,
        (true, None) => matching == 0,
        (true, Some(n)) => matching != n,
    };
    if ok {
        return Ok(());
    }
    let with_txt = if with.is_empty() {
        String::new()
    } else {
        format!(
            " with {{ {} }}",
            with.iter()
                .map(|(k, v)| format!("{k}: {}", describe(v)))
                .collect::<Vec<_>>()
                .join(", ")
        )
    };
    let times_txt = times.map(|n| format!(" {n} times")).unwrap_or_default();
    let mut msg = format!(
        "expected `{rule}` to {}start{when_txt}{times_txt}{with_txt}; {} matching start{}",
        if x.negated { "not " } else { "" },
        matching,
        if matching == 1 { "" } else { "s" }
    );
    if all.is_empty() {
        msg.push_str("\n      actual: no event of this rule started");
    } else {
        msg.push_str(&format!(
            "\n      actual: {} start{}:",
            all.len(),
            if all.len() == 1 { "" } else { "s" }
        ));
        for s in all.iter().take(5) {
            let f: Vec<String> = s
                .fields
                .0
                .iter()
                .map(|(k, v)| format!("{k}: {v}"))
                .collect();
            msg.push_str(&format!(
                "\n        at {} [{}] {{ {} }}",
                fmt_s(s.t_us),
                s.objects.join(", "),
                f.join(", ")
            ));
        }
        if all.len() > 5 {
            msg.push_str(&format!("\n        … and {} more", all.len() - 5));
        }
    }
    // Why (not): the conditions at the expected time (or the last frame).
    let r = rule_names.iter().position(|n| n == rule);
    if let Some(r) = r {
        let target = probe.map(|p| start_us + p);
        let frame = match target {
            Some(t) => traces.iter().min_by_key(|(ft, _)| (ft - t).abs()),
            None => traces.last(),
        };
        if let Some((ft, tr)) = frame {
            // Keys of the objects the expectation names come first.
            let named: Vec<&str> = with
                .iter()
                .flat_map(|(_, v)| match v {
                    Want::One(v) => std::slice::from_ref(v),
                    Want::List(l) => l.as_slice(),
                })
                .filter_map(|v| match v {
                    Value::String(s) => Some(s.as_str()),
                    _ => None,
                })
                .collect();
            let mut keys: Vec<&KeyTrace> = tr.get(r).into_iter().flatten().collect();
            keys.sort_by_key(|k| !k.objects.iter().any(|o| named.contains(&o.as_str())));
            for k in keys.into_iter().take(4) {
                msg.push_str(&format!(
                    "\n      at {} [{}]: {}",
                    fmt_s(ft - start_us),
                    k.objects.join(", "),
                    explain_key(k)
                ));
            }
        }
    }
    Err(msg)
}

/// One line on a key's conditions: the first failing one with its time, its decisive
/// comparison and margin ([`explain::why_not`](super::explain::why_not)), or "all hold".
pub fn explain_key(k: &KeyTrace) -> String {
    super::explain::why_not(k)
}

/// The `*.rules` files under `paths` with the rules directory of each.
pub fn collect(paths: &[PathBuf]) -> std::io::Result<Vec<(PathBuf, PathBuf)>> {
    roadctx_grammar::check::collect_rule_files(paths)
}
