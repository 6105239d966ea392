//! Author a rule: write it, let the checker point at a mistake, fix it, and run it over a
//! few records to see its events.
//!
//! Run: `cargo run --example author_rule`

use std::collections::BTreeMap;

use roadctx::runtime::{load_rules, obj, EngineOptions, Frame, FrameContext};

const TYPO: &str =
    "rule slow {\n  match o: object\n  when o.sped < 1 m/s\n  emit slow { object: o.object }\n}\n";
const FIXED: &str = "rule slow {\n  title \"an object slower than 1 m/s\"\n  match o: object\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object, speed: o.speed_mps }\n}\n";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // 1. The checker names the mistake, underlines it and suggests the field meant.
    match roadctx_grammar::check_str("slow.rules", TYPO) {
        Ok(_) => println!("unexpected: the typo passed"),
        Err(d) => println!("checker says:\n{}", d.render_human(false)),
    }
    // 2. The fixed rule, loaded from a rules folder as `roadctx serve` and `replay` do.
    let dir = std::env::temp_dir().join("roadctx-example-author");
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("slow.rules"), FIXED)?;
    let mut engine = load_rules(&dir, None, &BTreeMap::new())?.engine(EngineOptions::default());
    // 3. One record per frame: v1 slows down, then drives off.
    for (s, v) in [(0, 5.0), (1, 0.5), (2, 0.3), (3, 4.0)] {
        let line = format!(
            r#"{{"ts":"2026-01-15T08:00:0{s}Z","object":"v1","class":"car","lat":48.1,"lon":11.5,"speed_mps":{v}}}"#
        );
        let mut ctx = FrameContext::default();
        let o = obj::parse_obj(&line, &mut engine.syms, &mut ctx)?;
        let mut frame = Frame { objs: vec![o], ctx };
        for ev in engine.eval_frame(&mut frame) {
            println!("{}", ev.to_json());
        }
    }
    Ok(())
}
