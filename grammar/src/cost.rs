//! Cost: how a checked rule's evaluation time grows with the number of objects `n` in a
//! frame, as the runtime evaluates it. A rule tries its keys (the frame: 1; each object: `n`;
//! each pair: `n²`, or about `n` when a top-level conjunct bounds the pair the way the
//! runtime joins pairs: `distance(a, b) < R` or `a.lane == b.lane`), and for each key every
//! object set looks at its scope: every object of the frame (`n`) without a neighbourhood or
//! `in zone`, only the neighbours with `within R of o` or `in lane L`. The checker warns
//! (`W0004`) when the product grows with `n²` or faster.

use crate::ast::*;

/// A rule whose evaluation time grows with `n^power`, `power >= 2`.
#[derive(Debug, Clone, PartialEq)]
pub struct Growth {
    /// The power of `n`.
    pub power: u32,
    /// The pair match that tries every pair, if it adds to the power.
    pub pair: Option<Span>,
    /// The outermost set over every object that adds to it, if any.
    pub set: Option<Span>,
}

/// How rule `r`'s time grows, when it grows with `n²` or faster.
pub fn growth(r: &Rule) -> Option<Growth> {
    let (keys, pair) = match &r.matches {
        None => (0, None),
        Some(m) if m.patterns.len() < 2 => (1, None),
        Some(m) => {
            let names: Vec<&str> = m.patterns.iter().map(|p| p.binding.name.as_str()).collect();
            let mut conj = Vec::new();
            flatten_and(&r.when, &mut conj);
            match conj.iter().any(|c| bounds_pair(c, &names)) {
                true => (1, None),
                false => (2, Some(m.span)),
            }
        }
    };
    let emit = r
        .emit
        .iter()
        .flat_map(|e| e.fields.iter().map(|f| &f.value));
    let (sets, set) = std::iter::once(&r.when)
        .chain(&r.until)
        .chain(emit)
        .map(set_growth)
        .max_by_key(|(p, _)| *p)
        .unwrap_or((0, None));
    let power = keys + sets;
    (power >= 2).then_some(Growth {
        power,
        pair,
        set: set.filter(|_| sets > 0),
    })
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

/// Whether the conjunct `c` bounds the pair of `names` as the runtime's join does: the two
/// objects' lanes equal, or their distance below a radius that names neither.
fn bounds_pair(c: &Expr, names: &[&str]) -> bool {
    let ExprKind::Binary { op, lhs, rhs } = &c.kind else {
        return false;
    };
    let is = |e: &Expr, n: &str| matches!(&e.kind, ExprKind::Name(i) if i.name == n);
    let pair = |x: &Expr, y: &Expr| {
        names.len() == 2
            && x != y
            && ((is(x, names[0]) && is(y, names[1])) || (is(x, names[1]) && is(y, names[0])))
    };
    let distance = |e: &Expr| match &e.kind {
        ExprKind::Call { func, args } if func.name == "distance" && args.len() == 2 => {
            pair(&args[0], &args[1])
        }
        _ => false,
    };
    let free = |e: &Expr| !names.iter().any(|n| mentions(e, n));
    match op {
        BinaryOp::Eq => matches!((lane_of(lhs), lane_of(rhs)), (Some(x), Some(y)) if pair(x, y)),
        BinaryOp::Lt | BinaryOp::Le => distance(lhs) && free(rhs),
        BinaryOp::Gt | BinaryOp::Ge => distance(rhs) && free(lhs),
        _ => false,
    }
}

/// `o` of `o.lane`.
fn lane_of(e: &Expr) -> Option<&Expr> {
    match &e.kind {
        ExprKind::Field { base, field } if field.name == "lane" => Some(base),
        _ => None,
    }
}

/// Whether `e` mentions the name `n`.
fn mentions(e: &Expr, n: &str) -> bool {
    let mut hit = false;
    each_child(e, &mut |c| hit |= mentions(c, n));
    hit || matches!(&e.kind, ExprKind::Name(i) if i.name == n)
}

/// The power of `n` in the time one evaluation of `e` takes, and the outermost set over every
/// object that contributes to it.
fn set_growth(e: &Expr) -> (u32, Option<Span>) {
    let own = match &e.kind {
        ExprKind::Quantifier { set, .. } | ExprKind::SetAggregate { set, .. } => Some(set),
        _ => None,
    };
    let mut best = (0, None);
    each_child(e, &mut |c| {
        let g = set_growth(c);
        if g.0 > best.0 {
            best = g;
        }
    });
    match own {
        Some(set) if matches!(set.scope, Scope::All | Scope::Zone(_)) => {
            (best.0 + 1, Some(set.span))
        }
        _ => best,
    }
}

/// Calls `f` on each direct sub-expression of `e` (an object set's scope, condition and
/// aggregated value included).
fn each_child<'e>(e: &'e Expr, f: &mut dyn FnMut(&'e Expr)) {
    let set = |s: &'e ObjectSet, f: &mut dyn FnMut(&'e Expr)| {
        match &s.scope {
            Scope::All => {}
            Scope::Zone(z) | Scope::Lane(z) => f(z),
            Scope::Radius { radius, center } => {
                f(radius);
                f(center);
            }
        }
        if let Some(c) = &s.condition {
            f(c);
        }
    };
    match &e.kind {
        ExprKind::Literal(_) | ExprKind::Name(_) => {}
        ExprKind::Field { base, .. } => f(base),
        ExprKind::Index { base, index } => {
            f(base);
            f(index);
        }
        ExprKind::List(items) | ExprKind::Call { args: items, .. } => items.iter().for_each(f),
        ExprKind::Combinator { items, .. } => items.iter().for_each(f),
        ExprKind::Unary { operand, .. } => f(operand),
        ExprKind::Binary { lhs, rhs, .. } => {
            f(lhs);
            f(rhs);
        }
        ExprKind::Temporal { window, body, .. } => {
            if let Some(w) = window {
                f(w);
            }
            f(body);
        }
        ExprKind::Edge { body, .. } => f(body),
        ExprKind::Quantifier { set: s, .. } => set(s, f),
        ExprKind::SetAggregate { value, set: s, .. } => {
            f(value);
            set(s, f);
        }
        ExprKind::WindowAggregate { value, window, .. } => {
            f(value);
            if let Some(w) = window {
                f(w);
            }
        }
        ExprKind::Hysteresis {
            value,
            threshold,
            release,
            ..
        } => {
            f(value);
            f(threshold);
            f(release);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse::parse_str;

    /// The growth of the first rule of `src`: (power, blames the pair, blames a set).
    fn of(src: &str) -> Option<(u32, bool, bool)> {
        let f = parse_str("t.rules", src).unwrap_or_else(|d| panic!("{d}"));
        let r = f
            .items
            .iter()
            .find_map(|i| match i {
                Item::Rule(r) => Some(r),
                _ => None,
            })
            .unwrap_or_else(|| panic!("no rule"));
        growth(r).map(|g| (g.power, g.pair.is_some(), g.set.is_some()))
    }

    #[test]
    fn pairs_and_sets_over_every_object_multiply() {
        let cases = [
            // the hostile pair: every pair, and a set at each (bounded by its radius)
            (
                "rule r { match {a, b}: object(vehicle) when count(x: object(vehicle) within 5 m of a where x != b) > 3 }",
                Some((2, true, false)),
            ),
            ("rule r { match {a, b}: object when a.lane == b.lane }", None),
            ("rule r { match a: object, b: object when distance(a, b) < 5 m }", None),
            ("rule r { match a: object, b: object when 5 m >= distance(b, a) }", None),
            // a radius that depends on the pair does not bound it
            (
                "rule r { match {a, b}: object when distance(a, b) < a.speed_mps * 1 s }",
                Some((2, true, false)),
            ),
            // a bound under `or` bounds nothing
            (
                "rule r { match {a, b}: object when a.lane == b.lane or a.speed_mps > 1 m/s }",
                Some((2, true, false)),
            ),
            ("rule r { match o: object when exists(x: object where x != o) }", Some((2, false, true))),
            ("rule r { match o: object when exists(x: object in zone \"z\") }", Some((2, false, true))),
            ("rule r { match o: object when exists(x: object in lane o.lane where x != o) }", None),
            ("rule r { match o: object when count(x: object within 9 m of o) > 2 }", None),
            ("rule r { when count(x: object where x.speed_mps > 1 m/s) > 2 }", None),
            (
                "rule r { when count(x: object where exists(y: object where distance(x, y) < 1 m)) > 2 }",
                Some((2, false, true)),
            ),
            (
                "rule r { match {a, b}: object when a.lane == b.lane emit e { n: count(x: object) } }",
                Some((2, false, true)),
            ),
            (
                "rule r { match o: object when o.speed_mps > 1 m/s until forall(x: object where x.speed_mps > 1 m/s) }",
                Some((2, false, true)),
            ),
            (
                "rule r { match a: object, b: object when exists(x: object where x != a) }",
                Some((3, true, true)),
            ),
        ];
        for (src, want) in cases {
            assert_eq!(of(src), want, "{src}");
        }
    }
}
