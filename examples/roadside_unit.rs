//! Embed roadctx in a roadside unit's own program: open a store, load the rules, feed each
//! frame's records, receive the events through the library API and keep both on disk.
//!
//! Run: `cargo run --example roadside_unit [RULES_DIR]` (default: a one-rule folder it writes).

use roadctx::flow::rules::{check_dir, EvaluatorFactory, Status};
use roadctx::flow::runtime::RuntimeFactory;
use roadctx::store::{NewRecord, Store, StoreConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // the library logs through `tracing` (a record the rules skip, for one): show it on stderr
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .init();
    let tmp = std::env::temp_dir().join("roadctx-example-rsu");
    let rules = match std::env::args().nth(1) {
        Some(d) => std::path::PathBuf::from(d),
        None => {
            let d = tmp.join("rules");
            std::fs::create_dir_all(&d)?;
            std::fs::write(
                d.join("slow.rules"),
                "rule slow {\n  match o: object(vehicle)\n  when o.speed_mps < 1 m/s\n  emit slow { object: o.object }\n}\n",
            )?;
            d
        }
    };
    let store = Store::open(tmp.join("store"), &StoreConfig::default())?;
    // The same check and compile path as the daemon's hot reload.
    let set = check_dir(&rules)?;
    let mut rules_engine = RuntimeFactory::default().build(&set)?;
    println!(
        "{} rule(s) from {}",
        rules_engine.rule_count(),
        rules.display()
    );

    // Ten frames at 10 Hz: a car braking to a stop and a truck passing.
    for f in 0..10u32 {
        let ts = format!("2026-01-15T08:00:00.{f}00Z");
        let car = 10.0 - f64::from(f) * 1.5;
        let lines = [
            format!(
                r#"{{"ts":"{ts}","frame":{f},"object":"car-1","class":"car","lat":48.1375,"lon":11.5755,"speed_mps":{:.1},"source":"rsu-01"}}"#,
                car.max(0.0)
            ),
            format!(
                r#"{{"ts":"{ts}","frame":{f},"object":"truck-7","class":"truck","lat":48.1380,"lon":11.5760,"speed_mps":14.0,"source":"rsu-01"}}"#
            ),
        ];
        let batch: Vec<NewRecord> = lines
            .iter()
            .map(|l| NewRecord::from_line(l))
            .collect::<Result<_, _>>()?;
        store.put_batch(&batch)?; // flushed: the frame is accepted
        let records: Vec<roadctx::record::Record> = batch
            .iter()
            .map(|r| roadctx::record::Record::from_line(&r.line))
            .collect::<Result<_, _>>()?;
        for t in rules_engine.eval(&records) {
            let what = match t.status {
                Status::Start => "starts",
                Status::Update => "changes",
                Status::End => "ends",
            };
            println!(
                "event {} of `{}` {what} at {} µs: {}",
                t.id,
                t.rule,
                t.ts_us,
                serde_json::to_string(&t.fields)?
            );
            store.put_events(&[t.store_row()])?;
        }
    }
    for t in rules_engine.finish() {
        println!(
            "event {} of `{}`: {:?} (last frame)",
            t.id, t.rule, t.status
        );
    }
    let stats = store.stats()?;
    println!(
        "store {}: {} records, {} events",
        tmp.join("store").display(),
        stats.records,
        stats.events
    );
    Ok(())
}
