//! Benchmark: parse + check (and fmt) of one generated file of 1,000 rules, the size the
//! language issue sets a 100 ms budget for. Set `ROADCTX_BENCH_RULES=PATH` to also write the
//! generated file, e.g. to time `roadctx check PATH` from the shell.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use roadctx_grammar::{check_str, format_str};
use std::fmt::Write as _;

/// 1,000 rules cycling through the shapes of the standard rules, 40 parameters.
fn generate(n: usize) -> String {
    let mut s = String::from("// generated: 1,000 rules for the check benchmark\n");
    for p in 0..40 {
        let _ = writeln!(
            s,
            "param hold_{p}: duration = {} s in [1 s, 5 min]",
            3 + p % 7
        );
        let _ = writeln!(s, "param gap_{p}: length = {} m in [1 m, 100 m]", 10 + p);
    }
    for i in 0..n {
        let p = i % 40;
        let body = match i % 4 {
            0 => format!(
                "  match o: object(vehicle)\n  when for hold_{p} {{ abs(o.lateral_offset_m) > 1.6 m + 0.1 m }}\n  emit lane_{i} {{ object: o.object, lane: o.lane }}\n"
            ),
            1 => format!(
                "  denm cause stationaryVehicle sub_cause 0\n  match o: object(car, truck, bus)\n  when for hold_{p} at least 90 % {{ o.speed_mps < 0.5 m/s }}\n    and exists(x: object(vehicle) in lane o.lane where x != o and ahead_of(o, x) and distance(o, x) < gap_{p})\n  emit stop_{i} {{ blocker: o.object }}\n  until o.speed_mps > 2 m/s\n"
            ),
            2 => format!(
                "  match {{a, b}}: object\n  when a.lane == b.lane and a.speed_mps < 0.5 m/s and b.speed_mps < 0.5 m/s and distance(a, b) < gap_{p}\n  emit pair_{i} {{ a: a.object, b: b.object }}\n"
            ),
            _ => format!(
                "  match o: object\n  when all_of {{ o.u[0] > 0.5, o.u[1] > 0.5, o.u[2] > 0.5, o.u[3] > 0.5 }}\n    or any_of {{ o.u[0] > 0.9, o.u[1] > 0.9, o.u[2] > 0.9, o.u[3] > 0.9 }}\n    or weighted(o.u, [0.4, 0.3, 0.2, 0.1]) above 0.7 release 0.6\n  emit hyp_{i} {{ object: o.object }}\n"
            ),
        };
        let _ = write!(
            s,
            "\nrule r{i} {{\n  title \"generated rule {i}\"\n  severity warning\n  suppress for 5 s\n{body}}}\n"
        );
    }
    s
}

fn bench(c: &mut Criterion) {
    let src = generate(1000);
    if let Ok(path) = std::env::var("ROADCTX_BENCH_RULES") {
        std::fs::write(path, &src).unwrap();
    }
    // the file must check clean, or the benchmark measures error paths
    let checked = check_str("bench.rules", &src).unwrap();
    assert_eq!(checked.rules.len(), 1000);
    let mut g = c.benchmark_group("grammar");
    g.sample_size(20);
    g.bench_function("check_1000_rules", |b| {
        b.iter(|| check_str("bench.rules", std::hint::black_box(&src)).unwrap())
    });
    g.bench_function("parse_1000_rules", |b| {
        b.iter(|| roadctx_grammar::parse_str("bench.rules", std::hint::black_box(&src)).unwrap())
    });
    g.bench_function("fmt_1000_rules", |b| {
        b.iter(|| format_str("bench.rules", std::hint::black_box(&src)).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
