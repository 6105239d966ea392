//! Site geometry: lanes (GeoJSON `LineString`s with a `width_m` property, drawn in the
//! direction of travel) and zones (`Polygon`s) in WGS84, projected once into a local metric
//! plane (equirectangular about the site's first point, fine over a few kilometres). Gives the
//! lane and signed lateral offset (+ right of the direction of travel) of a position, and
//! whether a position is inside a zone.

use std::path::Path;

/// Why a site file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SiteError {
    /// The file cannot be read.
    #[error("cannot read site file `{0}`: {1}")]
    Io(String, String),
    /// Not JSON.
    #[error("{0}: not JSON: {1}")]
    Json(String, String),
    /// A feature is not what a site file holds.
    #[error("{file}: feature {index}: {message}")]
    Feature {
        /// The file.
        file: String,
        /// Zero-based feature index.
        index: usize,
        /// What is wrong.
        message: String,
    },
}

/// One lane.
#[derive(Debug, Clone, PartialEq)]
pub struct Lane {
    /// Lane id (`properties.id`), as in records' `lane` field.
    pub id: String,
    /// Width in metres (`properties.width_m`, default 3.5).
    pub width_m: f64,
    /// Centre line in local metres.
    pub line: Vec<(f64, f64)>,
}

/// One zone.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    /// Zone name (`properties.name`, else `properties.id`).
    pub name: String,
    /// Outer ring in local metres.
    pub ring: Vec<(f64, f64)>,
}

/// Lanes and zones of one site.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Site {
    /// Lanes in file order.
    pub lanes: Vec<Lane>,
    /// Zones in file order.
    pub zones: Vec<Zone>,
    origin: (f64, f64),
    m_per_deg_lon: f64,
}

const M_PER_DEG_LAT: f64 = 6_371_000.0 * std::f64::consts::PI / 180.0;

impl Site {
    /// Reads a GeoJSON `FeatureCollection`.
    pub fn load(path: &Path) -> Result<Site, SiteError> {
        let name = path.display().to_string();
        let text = roadctx_grammar::fsread::read_text(path, 64 << 20)
            .map_err(|e| SiteError::Io(name.clone(), e.reason()))?;
        Site::parse(&name, &text)
    }

    /// Parses GeoJSON text named `name` (for messages).
    pub fn parse(name: &str, text: &str) -> Result<Site, SiteError> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| SiteError::Json(name.into(), e.to_string()))?;
        let feats = v
            .get("features")
            .and_then(|f| f.as_array())
            .ok_or_else(|| {
                SiteError::Json(
                    name.into(),
                    "expected a FeatureCollection with `features`".into(),
                )
            })?;
        let bad = |index: usize, message: String| SiteError::Feature {
            file: name.into(),
            index,
            message,
        };
        let mut site = Site::default();
        let mut first: Option<(f64, f64)> = None;
        let mut raw_lanes = Vec::new();
        let mut raw_zones = Vec::new();
        for (i, f) in feats.iter().enumerate() {
            let geom = f
                .get("geometry")
                .ok_or_else(|| bad(i, "missing `geometry`".into()))?;
            let kind = geom.get("type").and_then(|t| t.as_str()).unwrap_or("");
            let props = f.get("properties");
            let prop = |k: &str| props.and_then(|p| p.get(k));
            let coords = geom
                .get("coordinates")
                .ok_or_else(|| bad(i, "missing `coordinates`".into()))?;
            let points = |c: &serde_json::Value| -> Result<Vec<(f64, f64)>, SiteError> {
                let arr = c
                    .as_array()
                    .ok_or_else(|| bad(i, "coordinates must be a list".into()))?;
                let mut out = Vec::new();
                for p in arr {
                    let lon = p.get(0).and_then(|x| x.as_f64());
                    let lat = p.get(1).and_then(|x| x.as_f64());
                    match (lon, lat) {
                        (Some(lon), Some(lat))
                            if (-180.0..=180.0).contains(&lon) && (-90.0..=90.0).contains(&lat) =>
                        {
                            out.push((lon, lat))
                        }
                        _ => {
                            return Err(bad(i, format!("`{p}` is not a WGS84 [lon, lat] position")))
                        }
                    }
                }
                Ok(out)
            };
            match kind {
                "LineString" => {
                    let pts = points(coords)?;
                    if pts.len() < 2 {
                        return Err(bad(i, "a lane needs at least two points".into()));
                    }
                    let id = prop("id")
                        .or_else(|| prop("lane"))
                        .and_then(|x| {
                            x.as_str()
                                .map(str::to_string)
                                .or_else(|| Some(x.to_string()))
                        })
                        .ok_or_else(|| bad(i, "a lane needs `properties.id`".into()))?;
                    let width = match prop("width_m") {
                        None => 3.5,
                        Some(w) => match w.as_f64() {
                            Some(w) if w > 0.0 && w < 50.0 => w,
                            _ => {
                                return Err(bad(
                                    i,
                                    format!(
                                        "`width_m` is {w}, expected a width in metres in 0..50"
                                    ),
                                ))
                            }
                        },
                    };
                    first.get_or_insert(pts[0]);
                    raw_lanes.push((id, width, pts));
                }
                "Polygon" => {
                    let ring = coords
                        .get(0)
                        .ok_or_else(|| bad(i, "a polygon needs a ring".into()))?;
                    let pts = points(ring)?;
                    if pts.len() < 3 {
                        return Err(bad(i, "a zone needs at least three points".into()));
                    }
                    let name = prop("name")
                        .or_else(|| prop("id"))
                        .and_then(|x| x.as_str())
                        .ok_or_else(|| bad(i, "a zone needs `properties.name`".into()))?
                        .to_string();
                    first.get_or_insert(pts[0]);
                    raw_zones.push((name, pts));
                }
                "Point" | "MultiPoint" => {}
                other => {
                    return Err(bad(
                        i,
                        format!(
                        "geometry `{other}` is neither a lane (LineString) nor a zone (Polygon)"
                    ),
                    ))
                }
            }
        }
        let origin = first.unwrap_or((0.0, 0.0));
        site.origin = origin;
        site.m_per_deg_lon = M_PER_DEG_LAT * origin.1.to_radians().cos();
        for (id, width_m, pts) in raw_lanes {
            let line = pts
                .iter()
                .map(|&(lon, lat)| site.project(lat, lon))
                .collect();
            site.lanes.push(Lane { id, width_m, line });
        }
        for (name, pts) in raw_zones {
            let ring = pts
                .iter()
                .map(|&(lon, lat)| site.project(lat, lon))
                .collect();
            site.zones.push(Zone { name, ring });
        }
        Ok(site)
    }

    /// Local metres (east, north) of a WGS84 position.
    pub fn project(&self, lat: f64, lon: f64) -> (f64, f64) {
        (
            (lon - self.origin.0) * self.m_per_deg_lon,
            (lat - self.origin.1) * M_PER_DEG_LAT,
        )
    }

    /// Index of the zone called `name`.
    pub fn zone_index(&self, name: &str) -> Option<usize> {
        self.zones.iter().position(|z| z.name == name)
    }

    /// Index of the lane with id `id`.
    pub fn lane_index(&self, id: &str) -> Option<usize> {
        self.lanes.iter().position(|l| l.id == id)
    }

    /// Signed lateral offset (m, + right of travel) of a position from lane `lane`'s centre line.
    pub fn offset_from(&self, lane: usize, lat: f64, lon: f64) -> Option<f64> {
        let l = self.lanes.get(lane)?;
        Some(polyline_offset(&l.line, self.project(lat, lon)))
    }

    /// The lane whose centre line is nearest, with the signed offset from it.
    pub fn nearest_lane(&self, lat: f64, lon: f64) -> Option<(usize, f64)> {
        let p = self.project(lat, lon);
        self.lanes
            .iter()
            .enumerate()
            .map(|(i, l)| (i, polyline_offset(&l.line, p)))
            .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
    }

    /// Whether a position is inside zone `zone` (even-odd rule).
    pub fn inside(&self, zone: usize, lat: f64, lon: f64) -> bool {
        let Some(z) = self.zones.get(zone) else {
            return false;
        };
        let (x, y) = self.project(lat, lon);
        let mut inside = false;
        let n = z.ring.len();
        let mut j = n - 1;
        for i in 0..n {
            let (xi, yi) = z.ring[i];
            let (xj, yj) = z.ring[j];
            if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
                inside = !inside;
            }
            j = i;
        }
        inside
    }
}

/// Signed distance from `p` to the nearest segment of `line` (+ right of the line's direction).
pub fn polyline_offset(line: &[(f64, f64)], p: (f64, f64)) -> f64 {
    let mut best = f64::INFINITY;
    let mut signed = f64::NAN;
    for w in line.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        if len2 == 0.0 {
            continue;
        }
        let t = (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0);
        let (cx, cy) = (a.0 + t * dx, a.1 + t * dy);
        let d = ((p.0 - cx).powi(2) + (p.1 - cy).powi(2)).sqrt();
        if d < best {
            best = d;
            let cross = dx * (p.1 - a.1) - dy * (p.0 - a.0);
            signed = if cross > 0.0 { -d } else { d };
        }
    }
    signed
}

#[cfg(test)]
mod tests {
    use super::*;

    const SITE: &str = r#"{"type":"FeatureCollection","features":[
      {"type":"Feature","properties":{"id":"L0","width_m":3.5},
       "geometry":{"type":"LineString","coordinates":[[0.0,0.0],[0.0,0.01]]}},
      {"type":"Feature","properties":{"name":"box"},
       "geometry":{"type":"Polygon","coordinates":[[[0.0,0.0],[0.001,0.0],[0.001,0.001],[0.0,0.001],[0.0,0.0]]]}}]}"#;

    #[test]
    fn offsets_are_signed_right_of_travel_and_zones_contain() {
        let s = Site::parse("t.geojson", SITE).unwrap();
        // The lane runs north; a point 0.00002 deg east (about 2.2 m) is to its right.
        let off = s.offset_from(0, 0.005, 0.00002).unwrap();
        let want = 0.00002 * M_PER_DEG_LAT;
        assert!((off - want).abs() < 1e-6, "{off} vs {want}");
        assert!(s.offset_from(0, 0.005, -0.00002).unwrap() < 0.0);
        assert!(s.inside(0, 0.0005, 0.0005));
        assert!(!s.inside(0, 0.0015, 0.0005));
        assert_eq!(s.zone_index("box"), Some(0));
    }

    #[test]
    fn bad_sites_name_the_feature() {
        let e = Site::parse(
            "s.geojson",
            r#"{"features":[{"geometry":{"type":"LineString","coordinates":[[0,0]]}}]}"#,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "s.geojson: feature 0: a lane needs at least two points"
        );
        let e = Site::parse("s.geojson", "{").unwrap_err();
        assert!(e.to_string().starts_with("s.geojson: not JSON"), "{e}");
    }
}
