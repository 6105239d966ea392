//! Temporal operators against a brute-force oracle that recomputes each operator from the
//! key's whole history at every frame (a different algorithm from the engine's online
//! monitors), on a seeded random sequence with dropped frames.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;

use roadctx::runtime::{load_rules, EngineOptions, Frame, Obj};

const RULES: &str = r#"
rule f_for { match o: object(car) when for 1 s { o.speed_mps < 1 m/s } emit f { x: o.object } }
rule f_within { match o: object(car) when within 700 ms { o.speed_mps < 1 m/s } emit w { x: o.object } }
rule f_atleast { match o: object(car) when for 2 s at least 75 % { o.speed_mps < 1 m/s } emit p { x: o.object } }
rule f_rising { match o: object(car) when rising(o.speed_mps < 1 m/s) emit r { x: o.object } }
rule f_falling { match o: object(car) when falling(o.speed_mps < 1 m/s) emit fa { x: o.object } }
rule f_hyst { match o: object(car) when o.speed_mps above 3 m/s release 1 m/s emit h { x: o.object } }
rule f_avg { match o: object(car) when avg(o.speed_mps over 1 s) < 1.5 m/s emit a { x: o.object } }
"#;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn online_monitors_agree_with_brute_force() {
    let dir = std::env::temp_dir().join(format!("roadctx-temporal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("t.rules");
    std::fs::write(&path, RULES).unwrap();
    let loaded = load_rules(&path, None, &BTreeMap::new()).unwrap();
    let mut engine = loaded.engine(EngineOptions::default());
    let (a, z, car, ped) = (
        engine.syms.intern("a"),
        engine.syms.intern("z"),
        engine.syms.intern("car"),
        engine.syms.intern("pedestrian"),
    );
    let mut rng = Lcg(42);
    let t0 = 1_768_464_000_000_000i64;
    // The key's frames: (time µs, speed).
    let mut hist: Vec<(i64, f64)> = Vec::new();
    let mut hyst_on = false;
    let mut checked = [0usize; 7];
    for k in 0..3000i64 {
        let t = t0 + k * 100_000;
        let mut frame = Frame::default();
        frame.objs.push(Obj::new(t, z, ped, 1.0, 1.0));
        // Drop about 15 % of a's frames (never more than 4 in a row: under the 1 s timeout).
        let drop = rng.next() < 0.15 && hist.last().is_some_and(|h| t - h.0 < 500_000);
        let phase = (k / 40) % 4;
        let speed = match phase {
            0 => rng.next() * 0.9,
            1 => rng.next() * 5.0,
            2 => {
                if rng.next() < 0.8 {
                    0.2
                } else {
                    2.0
                }
            }
            _ => 0.5 + rng.next() * 3.0,
        };
        let speed = (speed * 1000.0).round() / 1000.0;
        if !drop {
            let mut o = Obj::new(t, a, car, 1.0, 1.0);
            o.speed_mps = speed;
            frame.objs.push(o);
            hist.push((t, speed));
        }
        let before = engine.matches.clone();
        engine.eval_frame(&mut frame);
        let got: Vec<bool> = engine
            .matches
            .iter()
            .zip(&before)
            .map(|(x, y)| x > y)
            .collect();
        if drop {
            assert!(got.iter().all(|g| !g), "no key, no match at frame {k}");
            continue;
        }
        let now = t;
        let b = |s: f64| s < 1.0;
        // for 1 s: the run of true frames ending now started at least 1 s ago.
        let want_for = {
            let mut start = None;
            for &(ht, hs) in hist.iter().rev() {
                if b(hs) {
                    start = Some(ht)
                } else {
                    break;
                }
            }
            start.is_some_and(|s| now - s >= 1_000_000)
        };
        let want_within = hist.iter().any(|&(ht, hs)| ht > now - 700_000 && b(hs));
        let want_atleast = {
            let first = hist[0].0;
            let win: Vec<_> = hist.iter().filter(|h| h.0 > now - 2_000_000).collect();
            let trues = win.iter().filter(|h| b(h.1)).count();
            now - first >= 2_000_000 && trues as f64 >= 0.75 * win.len() as f64 - 1e-9
        };
        let n = hist.len();
        let prev = if n >= 2 { Some(b(hist[n - 2].1)) } else { None };
        let want_rising = b(speed) && !prev.unwrap_or(false);
        let want_falling = !b(speed) && prev == Some(true);
        if !hyst_on && speed > 3.0 {
            hyst_on = true;
        } else if hyst_on && speed < 1.0 {
            hyst_on = false;
        }
        let want_avg = {
            let w: Vec<f64> = hist
                .iter()
                .filter(|h| h.0 > now - 1_000_000)
                .map(|h| h.1)
                .collect();
            (w.iter().sum::<f64>() / w.len() as f64) < 1.5
        };
        let want = [
            want_for,
            want_within,
            want_atleast,
            want_rising,
            want_falling,
            hyst_on,
            want_avg,
        ];
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert_eq!(
                *g, w,
                "rule {} at frame {k} (speed {speed})",
                engine.plan.rules[i].name
            );
            checked[i] += w as usize;
        }
    }
    // Each operator was true often enough for the comparison to mean something.
    for (i, c) in checked.iter().enumerate() {
        assert!(
            *c > 30,
            "rule {} held only {c} times",
            engine.plan.rules[i].name
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn state_is_freed_when_objects_leave() {
    let dir = std::env::temp_dir().join(format!("roadctx-leave-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("t.rules");
    std::fs::write(&path, RULES).unwrap();
    let mut engine = load_rules(&path, None, &BTreeMap::new())
        .unwrap()
        .engine(EngineOptions::default());
    let car = engine.syms.intern("car");
    let t0 = 1_768_464_000_000_000i64;
    // 50 objects per frame, each living 5 s; 2000 frames: 4000 objects pass by.
    for k in 0..2000i64 {
        let t = t0 + k * 100_000;
        let mut frame = Frame::default();
        for j in 0..50 {
            let id = (k / 50) * 50 + j;
            let s = engine.syms.intern(&format!("v{id}"));
            let mut o = Obj::new(t, s, car, 1.0, 1.0);
            o.speed_mps = 0.1;
            frame.objs.push(o);
        }
        engine.eval_frame(&mut frame);
        // Live keys stay bounded by the objects present (and those within the timeout).
        assert!(
            engine.live_keys() <= 7 * 100 + 7,
            "frame {k}: {} live keys",
            engine.live_keys()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
