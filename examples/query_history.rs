//! Query a store's history through the library: fill a fresh store with a short track,
//! then ask where one object was in a time window and what was near a point.
//!
//! Run: `cargo run --example query_history [STORE_DIR]` (default: a temporary folder).

use roadctx::store::{Near, NewRecord, Query, Store, StoreConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("roadctx-example-history"));
    let store = Store::open(&dir, &StoreConfig::default())?;

    // Two vehicles at 10 Hz for 30 s, v1 driving north at 12 m/s, v2 parked.
    let mut batch = Vec::new();
    for i in 0..300u32 {
        let t = format!("2026-01-15T08:00:{:02}.{}Z", i / 10, i % 10);
        let lat1 = 48.1375 + f64::from(i) * 0.1 * 12.0 / 111_320.0;
        batch.push(NewRecord::from_line(&format!(
            r#"{{"ts":"{t}","object":"v1","class":"car","lat":{lat1},"lon":11.5755,"speed_mps":12.0}}"#
        ))?);
        batch.push(NewRecord::from_line(&format!(
            r#"{{"ts":"{t}","object":"v2","class":"truck","lat":48.1380,"lon":11.5760,"speed_mps":0.0}}"#
        ))?);
    }
    let stats = store.put_batch(&batch)?;
    println!(
        "stored {} new records ({} already there)",
        stats.inserted, stats.duplicates
    );

    // Where was v1 between 08:00:10 and 08:00:12?
    let from = roadctx::record::parse_time("2026-01-15T08:00:10Z")?.timestamp_micros();
    let to = roadctx::record::parse_time("2026-01-15T08:00:12Z")?.timestamp_micros();
    let q = Query {
        from_us: Some(from),
        to_us: Some(to),
        object: Some("v1".into()),
        ..Query::default()
    };
    let track: Vec<_> = store.query(&q)?.collect::<Result<_, _>>()?;
    let (first, last) = (track.first(), track.last());
    if let (Some(a), Some(b)) = (first, last) {
        let moved = roadctx::store::haversine_m(a.lat, a.lon, b.lat, b.lon);
        println!("v1: {} positions in 2 s, moved {moved:.1} m", track.len());
    }

    // Every truck within 50 m of a point, whenever.
    let near = Query {
        class: Some("truck".into()),
        near: Some(Near {
            lat: 48.1380,
            lon: 11.5760,
            radius_m: 50.0,
        }),
        limit: Some(5),
        ..Query::default()
    };
    for r in store.query(&near)? {
        let r = r?;
        println!(
            "near: {} {} at {:.5},{:.5}",
            r.ts_us,
            r.object(),
            r.lat,
            r.lon
        );
    }
    store.flush()?;
    println!("store at {}", dir.display());
    Ok(())
}
