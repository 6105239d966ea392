//! Property test: for generated trees, `parse(fmt(tree)) == tree` (spans never compare), and
//! formatting the re-parsed tree gives the same text (idempotence).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use roadctx_grammar::ast::*;
use roadctx_grammar::{format_file, parse_str};

fn sp() -> Span {
    Span::default()
}

fn e(kind: ExprKind) -> Expr {
    Expr { kind, span: sp() }
}

fn id(name: &str) -> Ident {
    Ident {
        name: name.to_string(),
        span: sp(),
    }
}

fn name_strategy() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("o".to_string()),
        Just("x".to_string()),
        Just("hold".to_string()),
        Just("context".to_string()),
        "[a-z][a-z0-9_]{0,6}".prop_filter("not reserved", |s| !matches!(
            s.as_str(),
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
        )),
    ]
}

fn number_strategy() -> impl Strategy<Value = f64> {
    prop_oneof![
        (0u32..2000).prop_map(f64::from),
        (0u32..4000).prop_map(|v| f64::from(v) / 8.0),
        (0u32..1000).prop_map(|v| f64::from(v) / 1000.0),
        Just(1e20),
    ]
}

fn unit_strategy() -> impl Strategy<Value = Unit> {
    prop_oneof![
        Just(Unit::M),
        Just(Unit::Km),
        Just(Unit::Mps),
        Just(Unit::Kmh),
        Just(Unit::S),
        Just(Unit::Ms),
        Just(Unit::Min),
        Just(Unit::DegC),
        Just(Unit::Deg),
        Just(Unit::Percent),
    ]
}

fn leaf() -> impl Strategy<Value = Expr> {
    prop_oneof![
        number_strategy().prop_map(|v| e(ExprKind::Literal(Literal::Number(v)))),
        (number_strategy(), unit_strategy()).prop_map(|(value, unit)| e(ExprKind::Literal(
            Literal::Quantity(Quantity {
                value,
                unit,
                si: unit.to_si(value)
            })
        ))),
        any::<bool>().prop_map(|b| e(ExprKind::Literal(Literal::Bool(b)))),
        "[ -~\\n\\t°]{0,8}".prop_map(|s| e(ExprKind::Literal(Literal::String(s)))),
        name_strategy().prop_map(|n| e(ExprKind::Name(id(&n)))),
        (name_strategy(), "[a-z_]{1,8}").prop_map(|(b, f)| e(ExprKind::Field {
            base: Box::new(e(ExprKind::Name(id(&b)))),
            field: id(&f),
        })),
    ]
}

fn binop() -> impl Strategy<Value = BinaryOp> {
    prop_oneof![
        Just(BinaryOp::Or),
        Just(BinaryOp::And),
        Just(BinaryOp::Eq),
        Just(BinaryOp::Ne),
        Just(BinaryOp::Lt),
        Just(BinaryOp::Le),
        Just(BinaryOp::Gt),
        Just(BinaryOp::Ge),
        Just(BinaryOp::In),
        Just(BinaryOp::Add),
        Just(BinaryOp::Sub),
        Just(BinaryOp::Mul),
        Just(BinaryOp::Div),
    ]
}

fn set_strategy(inner: BoxedStrategy<Expr>) -> impl Strategy<Value = ObjectSet> {
    (
        name_strategy(),
        prop::collection::vec("[a-z]{1,6}", 0..3),
        prop_oneof![Just(0u8), Just(1), Just(2), Just(3)],
        inner.clone(),
        inner.clone(),
        prop::option::of(inner),
    )
        .prop_map(|(b, classes, scope, s1, s2, cond)| ObjectSet {
            binding: id(&b),
            classes: classes
                .iter()
                .filter(|c| {
                    !matches!(
                        c.as_str(),
                        "and" | "or" | "not" | "in" | "for" | "of" | "over"
                    )
                })
                .map(|c| id(c))
                .collect(),
            scope: match scope {
                0 => Scope::All,
                1 => Scope::Zone(Box::new(s1)),
                2 => Scope::Lane(Box::new(s1)),
                _ => Scope::Radius {
                    radius: Box::new(s1),
                    center: Box::new(s2),
                },
            },
            condition: cond.map(Box::new),
            span: sp(),
        })
}

fn agg() -> impl Strategy<Value = AggFunc> {
    prop_oneof![
        Just(AggFunc::Min),
        Just(AggFunc::Max),
        Just(AggFunc::Avg),
        Just(AggFunc::Sum),
    ]
}

fn expr_strategy() -> impl Strategy<Value = Expr> {
    leaf().prop_recursive(4, 48, 4, |inner| {
        let b = inner.clone().boxed();
        prop_oneof![
            (binop(), inner.clone(), inner.clone()).prop_map(|(op, l, r)| e(ExprKind::Binary {
                op,
                lhs: Box::new(l),
                rhs: Box::new(r)
            })),
            (any::<bool>(), inner.clone()).prop_map(|(not, x)| e(ExprKind::Unary {
                op: if not { UnaryOp::Not } else { UnaryOp::Neg },
                operand: Box::new(x)
            })),
            (inner.clone(), inner.clone()).prop_map(|(x, i)| e(ExprKind::Index {
                base: Box::new(x),
                index: Box::new(i)
            })),
            prop::collection::vec(inner.clone(), 0..3).prop_map(|v| e(ExprKind::List(v))),
            (
                prop_oneof![Just("abs"), Just("distance"), Just("f"), Just("lane_of")],
                prop::collection::vec(inner.clone(), 0..3)
            )
                .prop_map(|(f, args)| e(ExprKind::Call { func: id(f), args })),
            (
                0u8..3,
                prop::option::of(inner.clone()),
                inner.clone(),
                inner.clone()
            )
                .prop_map(|(k, w, m, body)| e(ExprKind::Temporal {
                    op: match k {
                        0 => TemporalOp::For,
                        1 => TemporalOp::Within,
                        _ => TemporalOp::ForAtLeast { min: Box::new(m) },
                    },
                    window: w.map(Box::new),
                    body: Box::new(body)
                })),
            (any::<bool>(), inner.clone()).prop_map(|(r, x)| e(ExprKind::Edge {
                kind: if r {
                    EdgeKind::Rising
                } else {
                    EdgeKind::Falling
                },
                body: Box::new(x)
            })),
            (0u8..3, set_strategy(b.clone())).prop_map(|(k, set)| e(ExprKind::Quantifier {
                kind: match k {
                    0 => QuantifierKind::Count,
                    1 => QuantifierKind::Exists,
                    _ => QuantifierKind::Forall,
                },
                set
            })),
            (agg(), inner.clone(), set_strategy(b.clone())).prop_map(|(func, v, set)| e(
                ExprKind::SetAggregate {
                    func,
                    value: Box::new(v),
                    set
                }
            )),
            (
                prop_oneof![agg(), Just(AggFunc::Count)],
                inner.clone(),
                prop::option::of(inner.clone())
            )
                .prop_map(|(func, v, w)| e(ExprKind::WindowAggregate {
                    func,
                    value: Box::new(v),
                    window: w.map(Box::new)
                })),
            (
                0u8..3,
                inner.clone(),
                prop::collection::vec(inner.clone(), 0..4)
            )
                .prop_map(|(k, kk, items)| e(ExprKind::Combinator {
                    kind: match k {
                        0 => CombinatorKind::AllOf,
                        1 => CombinatorKind::AnyOf,
                        _ => CombinatorKind::KOf(Box::new(kk)),
                    },
                    items
                })),
            (any::<bool>(), inner.clone(), inner.clone(), inner).prop_map(|(a, v, t, r)| e(
                ExprKind::Hysteresis {
                    value: Box::new(v),
                    direction: if a {
                        HysteresisDir::Above
                    } else {
                        HysteresisDir::Below
                    },
                    threshold: Box::new(t),
                    release: Box::new(r)
                }
            )),
        ]
    })
}

fn rule_strategy() -> impl Strategy<Value = Item> {
    (
        name_strategy(),
        prop::option::of("[ -~]{0,12}"),
        0u8..5,
        prop::option::of((1u8..120, prop::option::of(0u8..10))),
        prop::option::of(-5i64..100),
        prop::option::of(expr_strategy()),
        0u8..4,
        expr_strategy(),
        prop::option::of(prop::collection::vec(expr_strategy(), 0..3)),
        prop::option::of(expr_strategy()),
    )
        .prop_map(
            |(name, title, sev, denm, priority, suppress, m, when, emit, until)| {
                let classes = vec![id("car"), id("truck")];
                let matches = match m {
                    0 => None,
                    1 => Some(Match {
                        patterns: vec![ObjectPattern {
                            binding: id("o"),
                            classes: classes.clone(),
                            span: sp(),
                        }],
                        unordered: false,
                        span: sp(),
                    }),
                    2 => Some(Match {
                        patterns: vec![
                            ObjectPattern {
                                binding: id("a"),
                                classes: vec![],
                                span: sp(),
                            },
                            ObjectPattern {
                                binding: id("b"),
                                classes: classes.clone(),
                                span: sp(),
                            },
                        ],
                        unordered: false,
                        span: sp(),
                    }),
                    _ => Some(Match {
                        patterns: vec![
                            ObjectPattern {
                                binding: id("a"),
                                classes: classes.clone(),
                                span: sp(),
                            },
                            ObjectPattern {
                                binding: id("b"),
                                classes,
                                span: sp(),
                            },
                        ],
                        unordered: true,
                        span: sp(),
                    }),
                };
                Item::Rule(Rule {
                    name: id(&name),
                    meta: RuleMeta {
                        title: title.map(|t| Spanned {
                            value: t,
                            span: sp(),
                        }),
                        severity: match sev {
                            0 => None,
                            1 => Some(Severity::Info),
                            2 => Some(Severity::Warning),
                            3 => Some(Severity::Major),
                            _ => Some(Severity::Critical),
                        }
                        .map(|value| Spanned { value, span: sp() }),
                        tags: vec![],
                        denm: denm.map(|(c, s)| Denm {
                            cause: Spanned {
                                value: c,
                                span: sp(),
                            },
                            cause_name: None,
                            sub_cause: s.map(|value| Spanned { value, span: sp() }),
                            span: sp(),
                        }),
                        priority: priority.map(|value| Spanned { value, span: sp() }),
                        suppress,
                        update_on: vec![],
                    },
                    matches,
                    when,
                    emit: emit.map(|vals| Emit {
                        event: id("ev"),
                        fields: vals
                            .into_iter()
                            .enumerate()
                            .map(|(i, value)| FieldInit {
                                name: id(&format!("f{i}")),
                                value,
                                span: sp(),
                            })
                            .collect(),
                        span: sp(),
                    }),
                    until,
                    span: sp(),
                })
            },
        )
}

fn file_of(items: Vec<Item>) -> File {
    File {
        name: "gen.rules".into(),
        items,
        comments: vec![],
        span: sp(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn parse_of_fmt_is_identity(items in prop::collection::vec(rule_strategy(), 1..4)) {
        let file = file_of(items);
        let text = format_file(&file);
        let parsed = match parse_str("gen.rules", &text) {
            Ok(f) => f,
            Err(d) => panic!("fmt output does not parse:\n{d}\n{text}"),
        };
        prop_assert_eq!(&parsed.items, &file.items, "text:\n{}", text);
        prop_assert_eq!(format_file(&parsed), text);
    }
}

/// Frozen shrunk failures, each with a one-line postmortem.
mod regressions {
    use super::*;

    fn roundtrip(src: &str) {
        let f = parse_str("r.rules", src).unwrap();
        let text = format_file(&f);
        let g = parse_str("r.rules", &text).unwrap();
        assert_eq!(f.items, g.items, "{text}");
        assert_eq!(format_file(&g), text);
    }

    #[test]
    fn negated_negative() {
        // `- -x` must not print as `--x`-looking input that lexes differently
        roundtrip("rule r { when - -x < 1 }");
    }

    #[test]
    fn comparison_operands_of_comparisons() {
        // comparisons do not chain: a comparison inside one needs parentheses
        roundtrip("rule r { when (a < b) == (c > d) }");
    }

    #[test]
    fn window_less_for_at_least() {
        // found by the property test: `for at least P { e }` read `at` as the window
        roundtrip("rule r { when for at least 50 % { x } }");
    }

    #[test]
    fn hysteresis_inside_hysteresis() {
        roundtrip("rule r { when (x above 1 release 0) above 2 release 1 }");
    }
}
