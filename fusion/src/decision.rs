//! Decision-level fusion (the paper's Eq. 24–28): per fused object the modality confidences
//! u_i (camera, LiDAR, radar, thermal), hypotheses by AND or OR against per-modality
//! thresholds, the fusion manager's accept or reject (Eq. 24), and the accepted
//! FinalFusion = T ∪ G ∪ Obj ∪ C (Eq. 28) as [`FusedContext`], which yields context records in
//! the store's JSONL schema.
//!
//! Eq. 27 defines the threshold as a sum over "ASCII values of various data formats", which
//! does not give a number one can compute; here each modality has its own threshold in [0, 1]
//! ([`DecisionConfig::thresholds`]). A modality whose sensor is absent in a frame takes no
//! part in the hypothesis (so AND does not fail only because a sensor is missing).

use crate::boxes::BoxXyxy;
use crate::context::ContextEstimate;
use crate::detect::ObjectClass;
use serde::{Deserialize, Serialize};

/// The modalities of u, in this order in records (`u`).
pub const MODALITIES: [&str; 4] = ["camera", "lidar", "radar", "thermal"];

/// How the hypotheses combine the modalities (Eq. 25).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Logic {
    /// Every present modality at or above its threshold.
    And,
    /// At least one present modality at or above its threshold.
    Or,
}

/// The fusion manager's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DecisionConfig {
    /// AND or OR.
    pub logic: Logic,
    /// Threshold per modality (camera, LiDAR, radar, thermal).
    pub thresholds: [f64; 4],
}

impl Default for DecisionConfig {
    fn default() -> Self {
        Self {
            logic: Logic::Or,
            thresholds: [0.3, 0.5, 0.5, 0.3],
        }
    }
}

/// f(u) of Eq. 24: `true` (1) when hypothesis 1 (Eq. 25) holds, `false` (0, hypothesis 2,
/// Eq. 26) otherwise. `u[i] = None` when modality i is absent. No modality present: reject.
pub fn accept(u: &[Option<f64>; 4], cfg: &DecisionConfig) -> bool {
    let present: Vec<(f64, f64)> = u
        .iter()
        .zip(cfg.thresholds)
        .filter_map(|(v, t)| v.map(|v| (v, t)))
        .collect();
    if present.is_empty() {
        return false;
    }
    match cfg.logic {
        Logic::And => present.iter().all(|(v, t)| v >= t),
        Logic::Or => present.iter().any(|(v, t)| v >= t),
    }
}

/// T: what the thermal sensor says of the scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Thermal {
    /// Median ground temperature, °C.
    pub ground_c: f64,
}

/// G: the sensor's position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gps {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Heading of the sensor's forward axis, degrees clockwise from north.
    pub heading_deg: f64,
}

/// Obj ∪ C: one accepted object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusedObject {
    /// Track id (`obj-NNNNN`).
    pub id: String,
    /// Class.
    pub class: ObjectClass,
    /// Box in the left camera, pixels.
    pub bbox: BoxXyxy,
    /// Fused score.
    pub score: f64,
    /// Modality confidences (camera, LiDAR, radar, thermal); `None` when absent.
    pub u: [Option<f64>; 4],
    /// Position in the sensor frame `(x forward, y left)`, metres.
    pub position_m: [f64; 2],
    /// Latitude and longitude, degrees (when G is known).
    pub lat_lon: Option<[f64; 2]>,
    /// Speed over ground from the track, m/s.
    pub speed_mps: Option<f64>,
    /// Heading from the track, degrees clockwise from north.
    pub heading_deg: Option<f64>,
    /// Lane id (`L1` rightmost).
    pub lane: Option<String>,
    /// Offset from the lane centre, metres, + right.
    pub lateral_offset_m: Option<f64>,
    /// Object temperature from the thermal frame, °C.
    pub temp_c: Option<f64>,
    /// The branches whose boxes made it.
    pub source: String,
}

/// FinalFusion = T ∪ G ∪ Obj ∪ C for one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusedContext {
    /// Event time, RFC 3339 UTC.
    pub ts: String,
    /// Frame index.
    pub frame: usize,
    /// T.
    pub thermal: Option<Thermal>,
    /// G.
    pub gps: Option<Gps>,
    /// Obj ∪ C: the accepted objects.
    pub objects: Vec<FusedObject>,
    /// Hypotheses the manager rejected.
    pub rejected: usize,
    /// The context estimate γ.
    pub context: ContextEstimate,
    /// The three most similar predefined contexts with their similarity.
    pub similar: Vec<(String, f64)>,
}

impl FusedContext {
    /// Context records in the store's JSONL schema, one per accepted object with a position
    /// (objects without G are skipped: `lat` and `lon` are required). `u` follows
    /// [`MODALITIES`] with 0 for an absent modality.
    pub fn records(&self) -> Vec<serde_json::Value> {
        let mut out = Vec::new();
        for o in &self.objects {
            let Some([lat, lon]) = o.lat_lon else {
                continue;
            };
            let mut m = serde_json::Map::new();
            m.insert("ts".into(), self.ts.clone().into());
            m.insert("object".into(), o.id.clone().into());
            m.insert("class".into(), o.class.name().into());
            m.insert("lat".into(), lat.into());
            m.insert("lon".into(), lon.into());
            m.insert("frame".into(), (self.frame as i64).into());
            m.insert("score".into(), round(o.score, 4).into());
            if let Some(s) = o.speed_mps {
                m.insert("speed_mps".into(), round(s, 3).into());
            }
            if let Some(h) = o.heading_deg {
                m.insert("heading_deg".into(), round(h, 2).into());
            }
            if let Some(l) = &o.lane {
                m.insert("lane".into(), l.clone().into());
            }
            if let Some(l) = o.lateral_offset_m {
                m.insert("lateral_offset_m".into(), round(l, 3).into());
            }
            if let Some(t) = o.temp_c.or(self.thermal.map(|t| t.ground_c)) {
                m.insert("temp_c".into(), round(t, 2).into());
            }
            let u: Vec<serde_json::Value> =
                o.u.iter()
                    .map(|v| round(v.unwrap_or(0.0), 4).into())
                    .collect();
            m.insert("u".into(), u.into());
            let b = o.bbox;
            m.insert(
                "bbox".into(),
                vec![
                    round(b.x1, 1),
                    round(b.y1, 1),
                    round(b.x2, 1),
                    round(b.y2, 1),
                ]
                .into(),
            );
            m.insert("source".into(), o.source.clone().into());
            m.insert("context".into(), self.context.label().name().into());
            out.push(serde_json::Value::Object(m));
        }
        out
    }
}

fn round(v: f64, d: i32) -> f64 {
    let k = 10f64.powi(d);
    (v * k).round() / k
}

/// Latitude and longitude of a sensor-frame position given the sensor's GPS and heading.
pub fn to_lat_lon(g: &Gps, x: f64, y: f64) -> [f64; 2] {
    let h = g.heading_deg.to_radians();
    // forward (cos h, sin h) in (north, east); left is forward turned 90° anticlockwise
    let north = x * h.cos() + y * h.sin();
    let east = x * h.sin() - y * h.cos();
    let m = 111_320.0;
    [
        g.lat + north / m,
        g.lon + east / (m * g.lat.to_radians().cos()),
    ]
}

/// The sensor-frame position `[x, y]` (metres, x forward, y left) of a latitude and longitude
/// given the sensor's GPS and heading: the inverse of [`to_lat_lon`].
pub fn to_sensor_frame(g: &Gps, lat: f64, lon: f64) -> [f64; 2] {
    let h = g.heading_deg.to_radians();
    let m = 111_320.0;
    let north = (lat - g.lat) * m;
    let east = (lon - g.lon) * (m * g.lat.to_radians().cos());
    [
        north * h.cos() + east * h.sin(),
        north * h.sin() - east * h.cos(),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn and_or_hypotheses() {
        let and = DecisionConfig {
            logic: Logic::And,
            thresholds: [0.5; 4],
        };
        let or = DecisionConfig {
            logic: Logic::Or,
            ..and
        };
        let u = [Some(0.9), Some(0.2), None, Some(0.6)];
        assert!(!accept(&u, &and));
        assert!(accept(&u, &or));
        let u2 = [Some(0.9), None, None, Some(0.6)];
        assert!(accept(&u2, &and));
        assert!(!accept(&[None; 4], &or));
        assert!(!accept(&[Some(0.1), Some(0.49), Some(0.0), Some(0.3)], &or));
    }

    #[test]
    fn lat_lon_heading() {
        let g = Gps {
            lat: 48.0,
            lon: 9.0,
            heading_deg: 90.0,
        };
        // facing east: 100 m forward is east, 10 m left is north
        let [la, lo] = to_lat_lon(&g, 100.0, 10.0);
        assert!(((la - 48.0) * 111_320.0 - 10.0).abs() < 1e-6);
        assert!(((lo - 9.0) * 111_320.0 * 48f64.to_radians().cos() - 100.0).abs() < 1e-6);
        let [x, y] = to_sensor_frame(
            &Gps {
                heading_deg: 30.0,
                ..g
            },
            la,
            lo,
        );
        let [la2, lo2] = to_lat_lon(
            &Gps {
                heading_deg: 30.0,
                ..g
            },
            x,
            y,
        );
        assert!((la2 - la).abs() < 1e-12 && (lo2 - lo).abs() < 1e-12);
    }
}
