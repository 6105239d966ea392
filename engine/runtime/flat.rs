//! Flat single-object conditions: a rule over one object whose condition compares the
//! object's numbers with constants (`o.u[0] > 0.5`, `abs(o.lateral_offset_m) > 1.6 m`),
//! combined with `and` / `or` / `not` (`all_of`, `any_of`), evaluated a column at a time: each
//! comparison once over all of the frame's objects (one tight loop, no dispatch per object),
//! its result one bit per object, and the condition a disjunction of terms over those bits.
//!
//! The same comparisons on the same values as [`Ctx::cond`](super::eval::Ctx::cond), so the
//! same results (IEEE: a comparison with `NaN` is false, so its `not` is true); only the
//! order of evaluation differs, which a condition without state cannot observe. Anything
//! else (other expressions, other slots, state, too many comparisons or terms) is left to
//! the interpreter (`Flat::new` gives `None`).

use super::eval::num_field;
use super::obj::Obj;
use super::plan::{CmpOp, Cond, Num, NumField};

/// Most comparisons of a flat condition (one bit each).
const MAX_LEAVES: usize = 64;
/// Most terms of its disjunctive form.
const MAX_TERMS: usize = 32;

/// A number of the object.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Get {
    Field(NumField),
    U(usize),
    Bbox(usize),
}

/// One comparison: `get` (its absolute value when `abs`) `op` `k`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Leaf {
    get: Get,
    abs: bool,
    op: CmpOp,
    k: f64,
}

/// A flat condition: it holds when for some term `(pos, neg)` every comparison of `pos`
/// holds and none of `neg` (bit `j`: comparison `j`).
#[derive(Debug, Clone, PartialEq)]
pub struct Flat {
    leaves: Vec<Leaf>,
    terms: Vec<(u64, u64)>,
}

impl Flat {
    /// The flat form of a single-object rule's condition, when it has one.
    pub fn new(c: &Cond) -> Option<Flat> {
        if c.stateful() {
            return None;
        }
        let mut leaves = Vec::new();
        let mut terms = dnf(c, false, &mut leaves)?;
        terms.sort_unstable();
        terms.dedup();
        Some(Flat { leaves, terms })
    }

    /// Per object of `objs`, the bits of the comparisons that hold, into `bits` (`vals`:
    /// scratch).
    pub fn eval(&self, objs: &[Obj], bits: &mut Vec<u64>, vals: &mut Vec<f64>) {
        bits.clear();
        bits.resize(objs.len(), 0);
        for (j, l) in self.leaves.iter().enumerate() {
            column(objs, l.get, vals);
            if l.abs {
                vals.iter_mut().for_each(|v| *v = v.abs());
            }
            let (bit, k) = (1u64 << j, l.k);
            match l.op {
                CmpOp::Eq => set_bits(bits, vals, bit, |v| v == k),
                CmpOp::Ne => set_bits(bits, vals, bit, |v| v != k),
                CmpOp::Lt => set_bits(bits, vals, bit, |v| v < k),
                CmpOp::Le => set_bits(bits, vals, bit, |v| v <= k),
                CmpOp::Gt => set_bits(bits, vals, bit, |v| v > k),
                CmpOp::Ge => set_bits(bits, vals, bit, |v| v >= k),
            }
        }
    }

    /// Whether the condition holds for an object whose comparisons gave `b`.
    #[inline]
    pub fn holds(&self, b: u64) -> bool {
        self.terms.iter().any(|&(p, n)| b & p == p && b & n == 0)
    }
}

#[inline]
fn set_bits(bits: &mut [u64], vals: &[f64], bit: u64, f: impl Fn(f64) -> bool) {
    for (b, &v) in bits.iter_mut().zip(vals) {
        *b |= if f(v) { bit } else { 0 };
    }
}

/// `get` of every object, into `out` (cleared first).
fn column(objs: &[Obj], get: Get, out: &mut Vec<f64>) {
    out.clear();
    match get {
        Get::Field(NumField::Lat) => out.extend(objs.iter().map(|o| o.lat)),
        Get::Field(NumField::Lon) => out.extend(objs.iter().map(|o| o.lon)),
        Get::Field(NumField::Speed) => out.extend(objs.iter().map(|o| o.speed_mps)),
        Get::Field(NumField::LateralOffset) => out.extend(objs.iter().map(|o| o.lateral_offset_m)),
        Get::Field(f) => out.extend(objs.iter().map(|o| num_field(o, f))),
        Get::U(i) => out.extend(objs.iter().map(|o| {
            if i < o.u_len as usize {
                o.u[i]
            } else {
                f64::NAN
            }
        })),
        Get::Bbox(i) => out.extend(
            objs.iter()
                .map(|o| o.bbox.get(i).copied().unwrap_or(f64::NAN)),
        ),
    }
}

/// The number `n` as a [`Get`] and whether it is its absolute value.
fn getter(n: &Num) -> Option<(Get, bool)> {
    match n {
        Num::Field(0, f) => Some((Get::Field(*f), false)),
        Num::LateralOffset(0) => Some((Get::Field(NumField::LateralOffset), false)),
        Num::U(0, i) => Some((Get::U(*i), false)),
        Num::Bbox(0, i) => Some((Get::Bbox(*i), false)),
        // (`abs(abs(x))` is `abs(x)`)
        Num::Abs(a) => getter(a).map(|(g, _)| (g, true)),
        _ => None,
    }
}

/// `op` with its sides swapped: `k op x` is `x op' k`.
fn flip(op: CmpOp) -> CmpOp {
    match op {
        CmpOp::Lt => CmpOp::Gt,
        CmpOp::Le => CmpOp::Ge,
        CmpOp::Gt => CmpOp::Lt,
        CmpOp::Ge => CmpOp::Le,
        o => o,
    }
}

/// The bit of the comparison `x op k` (an equal one already there, or a new one).
fn leaf(leaves: &mut Vec<Leaf>, op: CmpOp, x: &Num, k: f64) -> Option<u64> {
    let (get, abs) = getter(x)?;
    let l = Leaf { get, abs, op, k };
    let j = match leaves.iter().position(|m| *m == l) {
        Some(j) => j,
        None => {
            if leaves.len() == MAX_LEAVES {
                return None;
            }
            leaves.push(l);
            leaves.len() - 1
        }
    };
    Some(1 << j)
}

/// The terms of `c` (of `not c` when `neg`).
fn dnf(c: &Cond, neg: bool, leaves: &mut Vec<Leaf>) -> Option<Vec<(u64, u64)>> {
    let cmp = |b: u64| Some(vec![if neg { (0, b) } else { (b, 0) }]);
    match c {
        Cond::Const(b) => Some(if *b != neg { vec![(0, 0)] } else { Vec::new() }),
        Cond::CmpK(op, x, k) => cmp(leaf(leaves, *op, x, *k)?),
        Cond::Cmp(op, x, Num::Const(k)) => cmp(leaf(leaves, *op, x, *k)?),
        Cond::Cmp(op, Num::Const(k), x) => cmp(leaf(leaves, flip(*op), x, *k)?),
        Cond::Not(x) => dnf(x, !neg, leaves),
        Cond::And(items) | Cond::Or(items) => {
            if items.iter().any(|(_, s)| *s) {
                return None;
            }
            // `and` (or a negated `or`) multiplies the items' terms out, `or` joins them
            let product = matches!(c, Cond::And(_)) != neg;
            let mut acc: Vec<(u64, u64)> = if product { vec![(0, 0)] } else { Vec::new() };
            for (x, _) in items {
                let t = dnf(x, neg, leaves)?;
                if product {
                    let mut next = Vec::new();
                    for &(p, n) in &acc {
                        for &(q, m) in &t {
                            let (p, n) = (p | q, n | m);
                            // a comparison both holding and not: the term never holds
                            if p & n == 0 {
                                next.push((p, n));
                            }
                        }
                        if next.len() > MAX_TERMS {
                            return None;
                        }
                    }
                    acc = next;
                } else {
                    acc.extend(t);
                }
                if acc.len() > MAX_TERMS {
                    return None;
                }
            }
            Some(acc)
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::super::eval::{Ctx, Env, FrameView};
    use super::super::obj::Sym;
    use super::super::scan::tests::Lcg;
    use super::*;

    const VALUES: &[f64] = &[
        0.0,
        -0.0,
        0.5,
        0.9,
        1.6,
        -1.6,
        0.49,
        0.51,
        1.0,
        f64::NAN,
        f64::INFINITY,
        -3.0,
    ];

    fn num(r: &mut Lcg) -> Num {
        let base = match r.next(9) {
            0 => Num::U(0, r.next(5)),
            1 => Num::Field(0, NumField::Speed),
            2 => Num::Field(0, NumField::LateralOffset),
            3 => Num::LateralOffset(0),
            4 => Num::Bbox(0, r.next(5)),
            5 => Num::Field(0, NumField::Frame),
            6 => Num::Field(0, NumField::Ts),
            7 => Num::Field(1, NumField::Speed),
            _ => Num::Field(0, NumField::Lat),
        };
        match r.next(5) {
            0 => Num::Abs(Box::new(base)),
            1 => Num::Abs(Box::new(Num::Abs(Box::new(base)))),
            2 if r.next(4) == 0 => Num::Neg(Box::new(base)),
            _ => base,
        }
    }

    fn op(r: &mut Lcg) -> CmpOp {
        [
            CmpOp::Eq,
            CmpOp::Ne,
            CmpOp::Lt,
            CmpOp::Le,
            CmpOp::Gt,
            CmpOp::Ge,
        ][r.next(6)]
    }

    fn cond(r: &mut Lcg, depth: u32) -> Cond {
        let k = VALUES[r.next(VALUES.len())];
        match r.next(if depth > 3 { 4 } else { 9 }) {
            0 | 1 => Cond::CmpK(op(r), num(r), k),
            2 => Cond::Cmp(op(r), num(r), Num::Const(k)),
            3 => Cond::Cmp(op(r), Num::Const(k), num(r)),
            4 => Cond::Not(Box::new(cond(r, depth + 1))),
            5 => Cond::Const(r.next(2) == 0),
            6 => Cond::Cmp(op(r), num(r), num(r)),
            k @ (7 | 8) => {
                let items = (0..r.next(5))
                    .map(|_| (cond(r, depth + 1), false))
                    .collect();
                if k == 7 {
                    Cond::And(items)
                } else {
                    Cond::Or(items)
                }
            }
            _ => Cond::Const(true),
        }
    }

    fn obj(r: &mut Lcg) -> Obj {
        let v = |r: &mut Lcg| VALUES[r.next(VALUES.len())];
        let ts = r.next(3) as i64 * 100_000;
        let mut o = Obj::new(ts, Sym(0), Sym(0), v(r), v(r));
        o.speed_mps = v(r);
        o.lateral_offset_m = v(r);
        o.frame = [i64::MIN, 0, 3][r.next(3)];
        o.bbox = [v(r), v(r), v(r), v(r)];
        o.u = std::array::from_fn(|_| v(r));
        o.u_len = r.next(6) as u8;
        o
    }

    #[test]
    fn a_flat_condition_holds_where_the_interpreter_says_it_does() {
        // Random conditions over random objects (ties, NaN, signed zeros, short `u`): where
        // a flat form exists, its bits and terms give what `Ctx::cond` gives, object by
        // object; the rest has none.
        let mut r = Lcg(3);
        let (mut flat, mut total) = (0, 0);
        let (mut bits, mut vals) = (Vec::new(), Vec::new());
        for _ in 0..20_000 {
            let c = cond(&mut r, 0);
            total += 1;
            let mut view = FrameView::default();
            view.objs = (0..r.next(12)).map(|_| obj(&mut r)).collect();
            let Some(f) = Flat::new(&c) else {
                continue;
            };
            flat += 1;
            f.eval(&view.objs, &mut bits, &mut vals);
            assert_eq!(bits.len(), view.objs.len());
            let cx = Ctx {
                f: &view,
                site: None,
            };
            for (i, &b) in bits.iter().enumerate() {
                let mut env: Env = [i as u32; super::super::compile::MAX_SLOTS];
                env[0] = i as u32;
                assert_eq!(
                    f.holds(b),
                    cx.cond(&c, &mut env, &mut []),
                    "{c:?}\n{:?}",
                    view.objs[i]
                );
            }
        }
        assert!(flat * 3 > total, "{flat} of {total}");
    }

    #[test]
    fn the_contract_conditions_are_flat() {
        let u = |i, k| Cond::CmpK(CmpOp::Gt, Num::U(0, i), k);
        let r3 = Cond::Or(vec![
            (
                Cond::And((0..4).map(|i| (u(i, 0.5), false)).collect()),
                false,
            ),
            (
                Cond::Or((0..4).map(|i| (u(i, 0.9), false)).collect()),
                false,
            ),
        ]);
        let f = Flat::new(&r3).expect("flat");
        assert_eq!((f.leaves.len(), f.terms.len()), (8, 5));
        let r1 = Cond::Cmp(
            CmpOp::Gt,
            Num::Abs(Box::new(Num::Field(0, NumField::LateralOffset))),
            Num::Const(1.6),
        );
        assert!(Flat::new(&r1).is_some());
        // another slot, an expression of two fields: not flat
        assert!(Flat::new(&Cond::CmpK(CmpOp::Gt, Num::U(1, 0), 0.5)).is_none());
        let two = Cond::Cmp(
            CmpOp::Lt,
            Num::Field(0, NumField::Speed),
            Num::Field(0, NumField::Lat),
        );
        assert!(Flat::new(&two).is_none());
    }
}
