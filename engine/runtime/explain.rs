//! Explain: what one key's condition was made of at one frame, in words a rule's author
//! reads (`roadctx explain`, `--why-not`, the failures of `roadctx test`). It owns the trace
//! of a conjunct's parts (each comparison's sides with their values and margin, each temporal
//! operator's time held against the time needed), the units the author wrote, and the
//! sentences; the engine hands it the key's monitors as they were before the frame, and
//! [`Presence`] says since when each object has been seen. Nothing here runs on the normal
//! evaluation path.

use std::collections::HashMap;

use roadctx_grammar::ast::Type;
use serde_json::{json, Value};

use super::engine::{ConjTrace, KeyTrace};
use super::eval::{Ctx, Env, Mon};
use super::obj::format_ts;
use super::plan::{CmpOp, Cond, Conjunct, ProbeSite};

/// One condition inside a conjunct (the conjunct itself first), with its value at the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// How deep inside the conjunct (0: the conjunct itself).
    pub depth: usize,
    /// Source text.
    pub text: String,
    /// Its value at the frame.
    pub value: bool,
    /// For a numeric comparison: the sides.
    pub cmp: Option<CmpPart>,
    /// For a temporal operator or an edge: its time.
    pub timed: Option<Timed>,
}

/// The sides of a numeric comparison, canonical values with the unit to show them in.
#[derive(Debug, Clone, PartialEq)]
pub struct CmpPart {
    /// Left side's text.
    pub lhs: String,
    /// Left side's value (canonical unit; `NaN`: missing).
    pub lhs_value: f64,
    /// The operator.
    pub op: CmpOp,
    /// Right side's text.
    pub rhs: String,
    /// Right side's value.
    pub rhs_value: f64,
    /// The unit the comparison's text wrote (else the type's canonical one).
    pub unit: Unit,
}

/// A unit to show values in: its symbol and how many of it make one canonical unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unit {
    /// `km/h`; empty for a plain number.
    pub symbol: &'static str,
    /// Value in this unit = canonical value × `per_si`.
    pub per_si: f64,
}

/// Which temporal operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimedKind {
    /// `for D { e }`.
    For,
    /// `within D { e }`.
    Within,
    /// `for D at least P { e }`.
    ForAtLeast,
    /// `rising(e)`.
    Rising,
    /// `falling(e)`.
    Falling,
}

/// A temporal operator's state at the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Timed {
    /// Which operator.
    pub kind: TimedKind,
    /// D, microseconds (0 for edges).
    pub window_us: i64,
    /// The inner condition's value at this frame.
    pub body: bool,
    /// `for`: start of the current run of frames where the inner condition held; `within`:
    /// the last frame it held; `for .. at least`: the key's first frame. Microseconds.
    pub since_us: Option<i64>,
    /// `for .. at least`: the key's frames in the window, and those where it held.
    pub frames: usize,
    /// See `frames`.
    pub trues: usize,
    /// `for .. at least`: the fraction needed.
    pub min_fraction: f64,
    /// Edges: the inner condition at the key's previous frame (`None`: not seen before).
    pub previous: Option<bool>,
}

/// The parts of conjunct `c` at this frame for the key in `env`; `before` are the key's
/// monitors before the frame (each part is evaluated on a copy of them, so nothing changes).
/// With probes ([`Loaded::with_probes`](super::Loaded::with_probes)) every comparison and
/// temporal operator inside is a part; without, only the conjunct itself.
pub fn parts(cx: &Ctx, c: &Conjunct, env: &Env, before: &[Mon], sites: &[ProbeSite]) -> Vec<Part> {
    let mut out = Vec::new();
    if !matches!(c.cond, Cond::Probe { .. }) {
        let sides = c
            .sides
            .as_ref()
            .map(|(t, l, r)| (t.clone(), l.clone(), r.clone()));
        out.push(part(
            cx,
            &c.cond,
            env,
            before,
            c.text.clone(),
            sides.as_ref(),
            0,
        ));
    }
    walk(cx, &c.cond, env, before, sites, 0, &mut out);
    out
}

fn part(
    cx: &Ctx,
    c: &Cond,
    env: &Env,
    before: &[Mon],
    text: String,
    sides: Option<&(Type, String, String)>,
    depth: usize,
) -> Part {
    let mut after = before.to_vec();
    let value = cx.cond(c, &mut env.clone(), &mut after);
    let c = c.unprobed();
    let cmp_of = |c: &Cond| -> Option<CmpPart> {
        let (ty, lt, rt) = sides?;
        let mut m = before.to_vec();
        let (op, x, y) = match c {
            Cond::CmpK(op, a, k) => (*op, cx.num(a, &mut env.clone(), &mut m), *k),
            Cond::Cmp(op, a, b) => {
                let x = cx.num(a, &mut env.clone(), &mut m);
                (*op, x, cx.num(b, &mut env.clone(), &mut m))
            }
            _ => return None,
        };
        Some(CmpPart {
            lhs: lt.clone(),
            lhs_value: x,
            op,
            rhs: rt.clone(),
            rhs_value: y,
            unit: written_unit(ty, &format!("{lt} {rt}")),
        })
    };
    let body_value = |b: &Cond| cx.cond(b, &mut env.clone(), &mut before.to_vec());
    let timed = |kind, window_us, body: &Cond| Timed {
        kind,
        window_us,
        body: body_value(body),
        since_us: None,
        frames: 0,
        trues: 0,
        min_fraction: 0.0,
        previous: None,
    };
    let (cmp, timed) = match c {
        Cond::For {
            slot,
            window_us,
            body,
        } => {
            let mut t = timed(TimedKind::For, *window_us, body);
            if let Some(Mon::For(s)) = after.get(*slot) {
                t.since_us = *s;
            }
            (None, Some(t))
        }
        Cond::Within {
            slot,
            window_us,
            body,
        } => {
            let mut t = timed(TimedKind::Within, *window_us, body);
            if let Some(Mon::Within(s)) = after.get(*slot) {
                t.since_us = *s;
            }
            (None, Some(t))
        }
        Cond::ForAtLeast {
            slot,
            window_us,
            min,
            body,
        } => {
            let mut t = timed(TimedKind::ForAtLeast, *window_us, body);
            t.min_fraction = cx.num(min, &mut env.clone(), &mut before.to_vec());
            if let Some(Mon::ForAtLeast { first, buf, trues }) = after.get(*slot) {
                t.since_us = (*first != i64::MIN).then_some(*first);
                t.frames = buf.len();
                t.trues = *trues;
            }
            (None, Some(t))
        }
        Cond::Edge { slot, rising, body } => {
            let kind = if *rising {
                TimedKind::Rising
            } else {
                TimedKind::Falling
            };
            let mut t = timed(kind, 0, body);
            if let Some(Mon::Edge(p)) = before.get(*slot) {
                t.previous = *p;
            }
            (None, Some(t))
        }
        // A temporal operator over one comparison: the comparison's sides.
        other => (cmp_of(other), None),
    };
    let cmp = cmp.or_else(|| match c {
        Cond::For { body, .. } | Cond::Within { body, .. } | Cond::ForAtLeast { body, .. }
            if depth == 0 && sides.is_some() =>
        {
            cmp_of(body.unprobed())
        }
        _ => None,
    });
    Part {
        depth,
        text,
        value,
        cmp,
        timed,
    }
}

fn walk(
    cx: &Ctx,
    c: &Cond,
    env: &Env,
    before: &[Mon],
    sites: &[ProbeSite],
    depth: usize,
    out: &mut Vec<Part>,
) {
    match c {
        Cond::Probe { id, body } => {
            let site = sites.get(*id);
            let text = site.map(|s| s.text.clone()).unwrap_or_default();
            let sides = site.and_then(|s| s.sides.as_ref());
            out.push(part(cx, body, env, before, text, sides, depth));
            walk(cx, body, env, before, sites, depth + 1, out);
        }
        Cond::And(items) | Cond::Or(items) => {
            for (c, _) in items {
                walk(cx, c, env, before, sites, depth, out);
            }
        }
        Cond::KOf(_, items) => {
            for c in items {
                walk(cx, c, env, before, sites, depth, out);
            }
        }
        Cond::Not(c) => walk(cx, c, env, before, sites, depth, out),
        Cond::BoolEq(_, a, b) => {
            walk(cx, a, env, before, sites, depth, out);
            walk(cx, b, env, before, sites, depth, out);
        }
        Cond::For { body, .. }
        | Cond::Within { body, .. }
        | Cond::ForAtLeast { body, .. }
        | Cond::Edge { body, .. } => walk(cx, body, env, before, sites, depth + 1, out),
        // Object sets are evaluated per member: their conditions are not the key's.
        _ => {}
    }
}

/// The unit of type `ty` that `text` writes a quantity in (the first such literal), else
/// the type's canonical unit.
pub fn written_unit(ty: &Type, text: &str) -> Unit {
    const UNITS: [(&str, f64); 11] = [
        ("km/h", 3.6),
        ("m/s", 1.0),
        ("km", 1e-3),
        ("ms", 1e3),
        ("min", 1.0 / 60.0),
        ("m", 1.0),
        ("s", 1.0),
        ("°C", 1.0),
        ("degC", 1.0),
        ("deg", 1.0),
        ("%", 100.0),
    ];
    let canonical = match ty {
        Type::Length => "m",
        Type::Speed => "m/s",
        Type::Duration => "s",
        Type::Temperature => "°C",
        Type::Angle => "deg",
        Type::Percent => "%",
        _ => "",
    };
    let of_type = |sym: &str| match sym {
        "km/h" | "m/s" => *ty == Type::Speed,
        "km" | "m" => *ty == Type::Length,
        "ms" | "min" | "s" => *ty == Type::Duration,
        "°C" | "degC" => *ty == Type::Temperature,
        "deg" => *ty == Type::Angle,
        "%" => matches!(ty, Type::Percent | Type::Number),
        _ => false,
    };
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        let starts_number = b[i].is_ascii_digit()
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'));
        if !starts_number {
            i += 1;
            continue;
        }
        while i < b.len() && (b[i].is_ascii_digit() || b[i] == b'.') {
            i += 1;
        }
        let rest = text[i..].trim_start();
        for (sym, per_si) in UNITS {
            let after = rest.get(sym.len()..).and_then(|r| r.chars().next());
            let whole = after.is_none_or(|c| !(c.is_alphanumeric() || c == '_' || c == '/'));
            if rest.starts_with(sym) && whole && of_type(sym) {
                let symbol = if sym == "degC" { "°C" } else { sym };
                return Unit { symbol, per_si };
            }
        }
    }
    let per_si = if canonical == "%" { 100.0 } else { 1.0 };
    Unit {
        symbol: canonical,
        per_si,
    }
}

/// Since when each object has been seen without a gap longer than the object timeout: the
/// explain verb feeds it every frame it replays.
#[derive(Debug, Clone)]
pub struct Presence {
    timeout_us: i64,
    seen: HashMap<String, (i64, i64)>,
}

impl Presence {
    /// Gaps longer than `timeout_us` start a new stay (the engine's object timeout).
    pub fn new(timeout_us: i64) -> Presence {
        Presence {
            timeout_us,
            seen: HashMap::new(),
        }
    }

    /// Notes the objects (ids) of a frame at time `now_us`.
    pub fn observe<'a>(&mut self, now_us: i64, ids: impl IntoIterator<Item = &'a str>) {
        for id in ids {
            let e = self.seen.entry(id.to_string()).or_insert((now_us, now_us));
            if now_us - e.1 > self.timeout_us {
                e.0 = now_us;
            }
            e.1 = now_us;
        }
    }

    /// The start of the object's current stay.
    pub fn since(&self, id: &str) -> Option<i64> {
        self.seen.get(id).map(|s| s.0)
    }

    /// The object's last frame.
    pub fn last(&self, id: &str) -> Option<i64> {
        self.seen.get(id).map(|s| s.1)
    }

    /// Fills `k.seen_since_us` from what was observed.
    pub fn fill(&self, k: &mut KeyTrace) {
        k.seen_since_us = k.objects.iter().map(|o| self.since(o)).collect();
    }
}

/// A value in a unit: `47.1 km/h`.
pub fn value_in(v: f64, u: Unit) -> String {
    if v.is_nan() {
        return "(missing)".into();
    }
    let x = trim(v * u.per_si);
    match u.symbol {
        "" => x,
        "%" => format!("{x} %"),
        s => format!("{x} {s}"),
    }
}

/// A duration: `1.5 s`.
pub fn duration(us: i64) -> String {
    format!("{} s", trim(us as f64 / 1e6))
}

/// The time of day of a timestamp: `08:00:01.5`.
pub fn time_of_day(us: i64) -> String {
    let t = format_ts(us);
    match t.split_once('T') {
        Some((_, rest)) => rest.trim_end_matches('Z').to_string(),
        None => t,
    }
}

fn trim(v: f64) -> String {
    let t = format!("{v:.3}");
    let t = t.trim_end_matches('0').trim_end_matches('.');
    if t == "-0" {
        "0".into()
    } else {
        t.to_string()
    }
}

/// Whether `text` is a literal number, with or without a unit (`50 km/h`, `0.5`, `-3 m`).
fn is_quantity(text: &str) -> bool {
    let t = text.trim();
    let rest = t.trim_start_matches('-').trim_start();
    let digits = rest.trim_start_matches(|c: char| c.is_ascii_digit() || c == '.');
    if digits.len() == rest.len() {
        return false;
    }
    let unit = digits.trim_start();
    unit.is_empty()
        || [
            "km/h", "m/s", "km", "m", "s", "ms", "min", "°C", "degC", "deg", "%",
        ]
        .contains(&unit)
}

/// A comparison in words with its margin: ``speed `o.speed_mps` 47.1 km/h is not above
/// 50 km/h by 2.9 km/h``.
pub fn cmp_words(c: &CmpPart, value: bool) -> String {
    let l = value_in(c.lhs_value, c.unit);
    let r = value_in(c.rhs_value, c.unit);
    let literal = is_quantity(&c.rhs);
    let rhs = if literal {
        r
    } else {
        format!("`{}` {r}", c.rhs)
    };
    let verdict = if value { "is" } else { "is not" };
    if c.lhs_value.is_nan() || c.rhs_value.is_nan() {
        return format!(
            "`{}` {l} {verdict} {} {rhs} (a value is missing)",
            c.lhs,
            c.op.words()
        );
    }
    let margin = value_in((c.lhs_value - c.rhs_value).abs(), c.unit);
    format!(
        "`{}` {l} {verdict} {} {rhs} by {margin}",
        c.lhs,
        c.op.words()
    )
}

/// How long the key's objects have been seen at `now` (the latest arrival among them), with
/// the object that arrived last.
fn seen_for(k: &KeyTrace) -> Option<(&str, i64)> {
    k.objects
        .iter()
        .zip(&k.seen_since_us)
        .filter_map(|(o, s)| s.map(|s| (o.as_str(), s)))
        .max_by_key(|(_, s)| *s)
        .map(|(o, s)| (o, k.now_us - s))
}

/// A temporal operator's time in words: `held 1.5 s of the 2 s needed (since 08:00:01.5);
/// `a` seen for 1.5 s only`.
pub fn timed_words(t: &Timed, value: bool, k: &KeyTrace) -> String {
    let now = k.now_us;
    let seen = seen_for(k);
    let d = duration(t.window_us);
    match t.kind {
        TimedKind::For => match (t.body, t.since_us) {
            (true, Some(s)) if value => format!(
                "held {}, {d} needed (since {})",
                duration(now - s),
                time_of_day(s)
            ),
            (true, Some(s)) => {
                let mut w = format!(
                    "held {} of the {d} needed (since {})",
                    duration(now - s),
                    time_of_day(s)
                );
                if let Some((o, for_us)) = seen.filter(|(_, f)| now - f >= s) {
                    w.push_str(&format!("; `{o}` seen for {} only", duration(for_us)));
                }
                w
            }
            _ => "the inner condition does not hold at this frame".to_string(),
        },
        TimedKind::Within => match t.since_us {
            Some(s) if value => format!(
                "held at {} ({} ago, within {d})",
                time_of_day(s),
                duration(now - s)
            ),
            Some(s) => format!(
                "last held at {}, {} ago: not within the last {d}",
                time_of_day(s),
                duration(now - s)
            ),
            None => match seen {
                Some((o, f)) if f < t.window_us => format!(
                    "did not hold since `{o}` was seen ({} of the {d} window)",
                    duration(f)
                ),
                _ => format!("did not hold in the last {d}"),
            },
        },
        TimedKind::ForAtLeast => {
            let share = if t.frames == 0 {
                0.0
            } else {
                t.trues as f64 / t.frames as f64
            };
            let mut w = format!(
                "held in {} of {} frames ({} %) of the last {d}, {} % needed",
                t.trues,
                t.frames,
                trim(share * 100.0),
                trim(t.min_fraction * 100.0)
            );
            if let Some(first) = t.since_us.filter(|f| now - f < t.window_us) {
                let who = seen
                    .map(|(o, _)| format!("`{o}`"))
                    .unwrap_or("the key".into());
                w.push_str(&format!(
                    "; {who} seen for {} of the {d} needed",
                    duration(now - first)
                ));
            }
            w
        }
        TimedKind::Rising | TimedKind::Falling => {
            let rising = t.kind == TimedKind::Rising;
            let (now_word, was_word) = if rising {
                ("holds", "held")
            } else {
                ("does not hold", "did not hold")
            };
            if value {
                format!("the inner condition {now_word} now and not at the key's previous frame")
            } else if t.body != rising {
                format!(
                    "the inner condition {} at this frame",
                    if rising { "does not hold" } else { "holds" }
                )
            } else {
                match (t.previous, k.previous_us) {
                    (None, _) => "the key was not seen before this frame, so nothing changed".into(),
                    (Some(_), Some(p)) => format!(
                        "the inner condition already {was_word} at the key's previous frame ({}), so it did not {}",
                        time_of_day(p),
                        if rising { "rise" } else { "fall" }
                    ),
                    (Some(_), None) => format!(
                        "the inner condition already {was_word} at the key's previous frame"
                    ),
                }
            }
        }
    }
}

/// One part in words: its value, its time and its comparison.
pub fn part_words(p: &Part, k: &KeyTrace) -> String {
    let mut w = Vec::new();
    if let Some(t) = &p.timed {
        w.push(timed_words(t, p.value, k));
    }
    if let Some(c) = &p.cmp {
        let v = match &p.timed {
            Some(t) => t.body,
            None => p.value,
        };
        w.push(cmp_words(c, v));
    }
    if w.is_empty() {
        w.push(if p.value {
            "holds".into()
        } else {
            "does not hold".into()
        });
    }
    w.join("; ")
}

/// The part that decides why conjunct `c` is false: the deepest failing part on the path
/// from the conjunct (for a temporal operator whose inner condition holds now, the operator
/// itself: it is time that is missing).
fn decisive(c: &ConjTrace) -> Option<&Part> {
    let mut best: Option<&Part> = None;
    for p in &c.parts {
        if p.value {
            continue;
        }
        if best.is_some_and(|b| p.depth <= b.depth) {
            break;
        }
        if let Some(t) = &best.and_then(|b| b.timed.as_ref()) {
            if t.body && !matches!(t.kind, TimedKind::Within) {
                break;
            }
        }
        best = Some(p);
    }
    best
}

/// One line on why a conjunct is false (or holds): its text, its time, the decisive
/// comparison at this frame with its margin.
pub fn conj_words(c: &ConjTrace, k: &KeyTrace) -> String {
    let Some(root) = c.parts.first() else {
        return format!("`{}` is {}", c.text, c.value);
    };
    let mut w = format!("`{}`", c.text);
    let root_words = part_words(root, k);
    w.push_str(&format!(": {root_words}"));
    if !c.value {
        if let Some(p) = decisive(c).filter(|p| p.depth > 0) {
            let inner = part_words(p, k);
            if !root_words.contains(&inner) {
                w.push_str(&format!("; `{}`: {inner}", p.text));
            }
        }
    }
    w
}

/// Where the run of a `for` (conjunct `i` of `k`) whose inner condition holds now but not
/// for long enough yet began: the inner condition at the key's last frame before it, from
/// `earlier` (the key's traces at earlier frames), in words: ``at 08:00:02.400 `o.speed_mps`
/// 40 km/h is not above 50 km/h by 10 km/h``. `None` when the run began with the key's stay.
pub fn broken_at(i: usize, k: &KeyTrace, earlier: &[KeyTrace]) -> Option<String> {
    let c = k.conjuncts.get(i)?;
    let t = c.parts.first()?.timed.as_ref()?;
    if c.value || t.kind != TimedKind::For || !t.body {
        return None;
    }
    let start = t.since_us?;
    let stay = k
        .seen_since_us
        .iter()
        .flatten()
        .max()
        .copied()
        .unwrap_or(i64::MIN);
    let e = earlier
        .iter()
        .filter(|e| e.objects == k.objects && e.now_us < start && e.now_us >= stay)
        .max_by_key(|e| e.now_us)?;
    let ec = e.conjuncts.get(i)?;
    let p = decisive(ec).filter(|p| p.depth > 0)?;
    Some(format!(
        "at {} `{}`: {}",
        time_of_day(e.now_us),
        p.text,
        part_words(p, e)
    ))
}

/// A key's first failing conjunct in words (`condition 1 …`), or `all N conditions hold`.
pub fn why_not(k: &KeyTrace) -> String {
    match k.conjuncts.iter().position(|c| !c.value) {
        None => format!("all {} conditions hold", k.conjuncts.len()),
        Some(i) => format!("condition {} {}", i + 1, conj_words(&k.conjuncts[i], k)),
    }
}

/// A key's trace as JSON: objects, whether it holds, since when each object was seen, the
/// conditions with their parts (values in the units written), and the why-not line.
pub fn key_json(k: &KeyTrace) -> Value {
    let seen: serde_json::Map<String, Value> = k
        .objects
        .iter()
        .zip(&k.seen_since_us)
        .map(|(o, s)| (o.clone(), s.map_or(Value::Null, |s| json!(format_ts(s)))))
        .collect();
    let conditions: Vec<Value> = k
        .conjuncts
        .iter()
        .enumerate()
        .map(|(i, c)| {
            json!({
                "index": i + 1,
                "text": c.text,
                "value": c.value,
                "explanation": conj_words(c, k),
                "parts": c.parts.iter().map(|p| part_json(p, k)).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({
        "objects": k.objects,
        "holds": k.holds,
        "frame": format_ts(k.now_us),
        "seen_since": seen,
        "why_not": (!k.holds).then(|| why_not(k)),
        "conditions": conditions,
    })
}

fn num(v: f64) -> Value {
    if v.is_finite() {
        json!((v * 1e6).round() / 1e6)
    } else {
        Value::Null
    }
}

fn part_json(p: &Part, k: &KeyTrace) -> Value {
    let cmp = p.cmp.as_ref().map(|c| {
        let u = c.unit;
        json!({
            "lhs": c.lhs,
            "lhs_value": num(c.lhs_value * u.per_si),
            "op": c.op.symbol(),
            "rhs": c.rhs,
            "rhs_value": num(c.rhs_value * u.per_si),
            "margin": num((c.lhs_value - c.rhs_value).abs() * u.per_si),
            "unit": u.symbol,
        })
    });
    let timed = p.timed.as_ref().map(|t| {
        let kind = match t.kind {
            TimedKind::For => "for",
            TimedKind::Within => "within",
            TimedKind::ForAtLeast => "for_at_least",
            TimedKind::Rising => "rising",
            TimedKind::Falling => "falling",
        };
        let held = match t.kind {
            TimedKind::For => t
                .since_us
                .filter(|_| t.body)
                .map(|s| (k.now_us - s) as f64 / 1e6),
            _ => None,
        };
        json!({
            "kind": kind,
            "window_s": t.window_us as f64 / 1e6,
            "inner_now": t.body,
            "held_s": held.map(num),
            "needed_s": (t.window_us > 0).then(|| t.window_us as f64 / 1e6),
            "since": t.since_us.map(format_ts),
            "frames": (t.kind == TimedKind::ForAtLeast).then_some(t.frames),
            "frames_held": (t.kind == TimedKind::ForAtLeast).then_some(t.trues),
            "fraction_needed": (t.kind == TimedKind::ForAtLeast).then(|| num(t.min_fraction)),
            "previous": t.previous,
        })
    });
    json!({
        "depth": p.depth,
        "text": p.text,
        "value": p.value,
        "explanation": part_words(p, k),
        "comparison": cmp,
        "timing": timed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unit_written_is_found_by_type() {
        let u = written_unit(&Type::Speed, "o.speed_mps 50 km/h");
        assert_eq!(u.symbol, "km/h");
        assert_eq!(value_in(13.0833333, u), "47.1 km/h");
        assert_eq!(
            written_unit(&Type::Speed, "o.speed_mps limit").symbol,
            "m/s"
        );
        assert_eq!(written_unit(&Type::Length, "o.u2 15 m").symbol, "m");
        assert_eq!(written_unit(&Type::Duration, "gap 300 ms").symbol, "ms");
        // a digit inside a name is not a quantity
        assert_eq!(written_unit(&Type::Length, "lane2 m").symbol, "m");
        assert_eq!(written_unit(&Type::Percent, "o.score 60 %").symbol, "%");
    }

    #[test]
    fn a_literal_right_side_is_not_named_twice() {
        assert!(is_quantity("50 km/h") && is_quantity("0.5 m/s") && is_quantity("-3 m"));
        assert!(is_quantity("2") && is_quantity("60 %"));
        assert!(!is_quantity("standstill") && !is_quantity("lane_half_width(o) + 1 m"));
        assert!(!is_quantity("2 * hold"));
    }

    #[test]
    fn a_stay_restarts_after_a_gap_longer_than_the_timeout() {
        let mut p = Presence::new(1_000_000);
        p.observe(0, ["a"]);
        p.observe(500_000, ["a"]);
        assert_eq!(p.since("a"), Some(0));
        p.observe(2_000_000, ["a"]);
        assert_eq!(p.since("a"), Some(2_000_000));
        assert_eq!(p.since("b"), None);
    }
}
