//! The seam between fusion and the engine: a frame's [`FusedContext`] (T ∪ G ∪ Obj ∪ C)
//! becomes context records in the store's schema, validated like any outside input, and is
//! written to the store.
//!
//! One adaptation happens here: fusion's `source` of an object names the detector branches
//! that made it, while the record schema's `source` is the unit (what `export` partitions
//! by). With a unit id, the branches move to `branches` and `source` becomes the unit.
//! Feeding the rule runtime is the caller's next step (it lands with `engine::runtime`).

use roadctx_fusion::decision::FusedContext;

use crate::store::{BatchStats, NewRecord, Store, WriteError};

/// Why a fused frame could not become records.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    /// A record made from the frame failed validation.
    #[error("frame {frame}: object `{object}` does not make a valid record: {reason}")]
    Record {
        /// Frame index.
        frame: usize,
        /// Object id.
        object: String,
        /// Why.
        reason: String,
    },
    /// The store refused the frame's batch.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// The context records of one fused frame (objects without a position are skipped, as
/// `lat`/`lon` are required). `unit` replaces `source` as described in the module doc.
pub fn context_records(
    fc: &FusedContext,
    unit: Option<&str>,
) -> Result<Vec<NewRecord>, PipelineError> {
    let mut out = Vec::new();
    for mut v in fc.records() {
        let object = v
            .get("object")
            .and_then(|o| o.as_str())
            .unwrap_or("")
            .to_string();
        if let (Some(unit), Some(m)) = (unit, v.as_object_mut()) {
            if let Some(branches) = m.remove("source") {
                m.insert("branches".into(), branches);
            }
            m.insert("source".into(), unit.into());
        }
        let line = v.to_string();
        let rec = NewRecord::from_line(&line).map_err(|e| PipelineError::Record {
            frame: fc.frame,
            object,
            reason: e.to_string(),
        })?;
        out.push(rec);
    }
    Ok(out)
}

/// Writes one fused frame to the store (flushed on return).
pub fn store_frame(
    store: &Store,
    fc: &FusedContext,
    unit: Option<&str>,
) -> Result<BatchStats, PipelineError> {
    let recs = context_records(fc, unit)?;
    Ok(store.put_batch(&recs)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{Query, StoreConfig};

    fn frame() -> FusedContext {
        let obj = |id: &str, lat_lon: serde_json::Value| {
            serde_json::json!({
                "id": id, "class": "car",
                "bbox": {"x1": 10.0, "y1": 20.0, "x2": 50.0, "y2": 60.0},
                "score": 0.91234, "u": [0.9, null, 0.5, 0.7], "position_m": [12.0, -1.5],
                "lat_lon": lat_lon, "speed_mps": 8.3333, "heading_deg": 90.0,
                "lane": "L1", "lateral_offset_m": 0.25, "temp_c": null, "source": "rgb+lidar"
            })
        };
        serde_json::from_value(serde_json::json!({
            "ts": "2026-01-15T08:00:00.100Z", "frame": 7,
            "thermal": {"ground_c": 4.5}, "gps": {"lat": 48.1, "lon": 11.5, "heading_deg": 90.0},
            "objects": [obj("obj-00001", serde_json::json!([48.1001, 11.5002])),
                        obj("obj-00002", serde_json::Value::Null)],
            "rejected": 1,
            "context": {"weather": "rain", "weather_conf": 0.8, "light": "day", "light_conf": 0.9,
                        "road": "highway", "road_conf": 0.7},
            "similar": []
        }))
        .unwrap()
    }

    #[test]
    fn fused_objects_become_valid_records_with_the_unit_as_source() {
        let fc = frame();
        let recs = context_records(&fc, Some("rsu-7")).unwrap();
        assert_eq!(recs.len(), 1, "the object without a position is skipped");
        let r = recs[0].clone();
        let v: serde_json::Value = serde_json::from_str(&r.line).unwrap();
        assert_eq!(v["source"], "rsu-7");
        assert_eq!(v["branches"], "rgb+lidar");
        assert_eq!(v["frame"], 7);
        assert_eq!(v["u"], serde_json::json!([0.9, 0.0, 0.5, 0.7]));
        assert_eq!(v["temp_c"], 4.5, "the scene's T when the object has none");
        assert_eq!(r.key.object, "obj-00001");
        assert_eq!(r.key.lat, 48.1001);
        let kept = context_records(&fc, None).unwrap();
        let v: serde_json::Value = serde_json::from_str(&kept[0].line).unwrap();
        assert_eq!(v["source"], "rgb+lidar");
    }

    #[test]
    fn frames_land_in_the_store_once() {
        let dir = std::env::temp_dir().join(format!("roadctx-pipeline-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let fc = frame();
        assert_eq!(store_frame(&store, &fc, Some("u")).unwrap().inserted, 1);
        assert_eq!(store_frame(&store, &fc, Some("u")).unwrap().duplicates, 1);
        let n = store.query(&Query::default()).unwrap().count();
        assert_eq!(n, 1);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_invalid_position_names_frame_and_object() {
        let mut fc = frame();
        fc.objects[0].lat_lon = Some([123.0, 11.5]);
        let e = context_records(&fc, None).unwrap_err().to_string();
        assert!(e.starts_with("frame 7: object `obj-00001`"), "{e}");
        assert!(e.contains("lat"), "{e}");
    }
}
