//! Site geometry: lanes (GeoJSON `LineString`s with a `width_m` property, drawn in the
//! direction of travel) and zones (`Polygon`s, with holes, and `MultiPolygon`s) in WGS84,
//! projected once into a local metric plane (equirectangular about the site's first point,
//! fine over a few kilometres). Gives the lane and signed lateral offset (+ right of the
//! direction of travel) of a position, and whether a position is inside a zone.
//!
//! Lane topology: a road is drawn as lane segments joined end to end (`up_0` → `neck_0` →
//! `down_0`). A lane's successors are named by its `next` property (an id or a list of ids),
//! else found by geometry: a lane whose first point lies within [`JOIN_M`] of this lane's last
//! point. A position is *on* a lane only between the lane's ends (with [`END_MARGIN_M`] of
//! slack), so an object never keeps a segment that has ended; moving from a segment to its
//! successor is a continuation, never a lane change.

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
    /// Indexes of the lanes that continue this one (its successors).
    pub next: Vec<usize>,
    /// The object classes the lane is for (`properties.allows`, e.g. `["bus"]`); `None`: any.
    pub allows: Option<Vec<String>>,
}

/// Two lane ends closer than this (metres) join: the second lane continues the first.
pub const JOIN_M: f64 = 0.5;

/// Slack (metres) past a lane's first and last point within which a position still counts as
/// on the lane (positions scatter, and joined segments must overlap a little).
pub const END_MARGIN_M: f64 = 1.0;

/// One zone.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    /// Zone name (`properties.name`, else `properties.id`).
    pub name: String,
    /// Polygons, each an outer ring then its holes, in local metres.
    pub polygons: Vec<Vec<Vec<(f64, f64)>>>,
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
    learned: bool,
}

/// A lane as read, before projection and topology.
struct RawLane {
    feature: usize,
    id: String,
    width_m: f64,
    pts: Vec<(f64, f64)>,
    next: Option<Vec<String>>,
    allows: Option<Vec<String>>,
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
        let mut raw_lanes: Vec<RawLane> = Vec::new();
        let mut raw_zones = Vec::new();
        for (i, fv) in feats.iter().enumerate() {
            // each feature read by the `geojson` crate on its own, so an error names it (a
            // feature without `"type"` is taken as the Feature it is)
            let mut fv = fv.clone();
            if let Some(m) = fv.as_object_mut() {
                m.entry("type").or_insert_with(|| "Feature".into());
                if m.get("geometry").is_none_or(|g| g.is_null()) {
                    return Err(bad(i, "missing `geometry`".into()));
                }
                if let Some(g) = m.get("geometry").and_then(|g| g.as_object()) {
                    if !g.contains_key("coordinates") && !g.contains_key("geometries") {
                        return Err(bad(i, "missing `coordinates`".into()));
                    }
                }
            }
            let f = serde_json::from_value::<geojson::Feature>(fv)
                .map_err(|e| bad(i, format!("not a GeoJSON feature: {e}")))?;
            let Some(geom) = f.geometry.as_ref() else {
                return Err(bad(i, "missing `geometry`".into()));
            };
            let kind = geom.value.type_name();
            let props = f.properties.as_ref();
            let feature_id = f.id.as_ref().map(|id| match id {
                geojson::feature::Id::String(s) => serde_json::Value::String(s.clone()),
                geojson::feature::Id::Number(n) => serde_json::Value::Number(n.clone()),
            });
            let prop = |k: &str| props.and_then(|p| p.get(k));
            let points = |c: &[geojson::Position]| -> Result<Vec<(f64, f64)>, SiteError> {
                let mut out = Vec::with_capacity(c.len());
                for p in c {
                    match p.as_slice() {
                        [lon, lat, ..]
                            if (-180.0..=180.0).contains(lon) && (-90.0..=90.0).contains(lat) =>
                        {
                            out.push((*lon, *lat))
                        }
                        other => {
                            return Err(bad(
                                i,
                                format!("`{other:?}` is not a WGS84 [lon, lat] position"),
                            ))
                        }
                    }
                }
                Ok(out)
            };
            match kind {
                "LineString" => {
                    let geojson::GeometryValue::LineString { coordinates } = &geom.value else {
                        continue;
                    };
                    let pts = points(&coordinates[..])?;
                    if pts.len() < 2 {
                        return Err(bad(i, "a lane needs at least two points".into()));
                    }
                    let id = prop("id")
                        .or_else(|| prop("lane"))
                        .or(feature_id.as_ref())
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
                    let next = match prop("next") {
                        None | Some(serde_json::Value::Null) => None,
                        Some(serde_json::Value::String(n)) => Some(vec![n.clone()]),
                        Some(serde_json::Value::Array(v)) => {
                            let mut names = Vec::new();
                            for n in v {
                                match n.as_str() {
                                    Some(n) => names.push(n.to_string()),
                                    None => {
                                        return Err(bad(
                                            i,
                                            format!("lane `{id}`: `next` holds {n}, expected lane ids"),
                                        ))
                                    }
                                }
                            }
                            Some(names)
                        }
                        Some(other) => {
                            return Err(bad(
                                i,
                                format!("lane `{id}`: `next` is {other}, expected a lane id or a list of them"),
                            ))
                        }
                    };
                    if raw_lanes.iter().any(|l: &RawLane| l.id == id) {
                        return Err(bad(i, format!("lane id `{id}` is used by two lanes")));
                    }
                    first.get_or_insert(pts[0]);
                    let allows = match prop("allows") {
                        None | Some(serde_json::Value::Null) => None,
                        Some(serde_json::Value::Array(v)) => {
                            let mut classes = Vec::new();
                            for c in v {
                                match c.as_str() {
                                    Some(c) => classes.push(c.to_string()),
                                    None => {
                                        return Err(bad(
                                            i,
                                            format!("lane `{id}`: `allows` holds {c}, expected class names"),
                                        ))
                                    }
                                }
                            }
                            Some(classes)
                        }
                        Some(other) => {
                            return Err(bad(
                                i,
                                format!("lane `{id}`: `allows` is {other}, expected a list of class names"),
                            ))
                        }
                    };
                    raw_lanes.push(RawLane {
                        feature: i,
                        id,
                        width_m: width,
                        pts,
                        next,
                        allows,
                    });
                }
                "Polygon" | "MultiPolygon" => {
                    let name = prop("name")
                        .or_else(|| prop("id"))
                        .and_then(|x| x.as_str())
                        .ok_or_else(|| bad(i, "a zone needs `properties.name`".into()))?
                        .to_string();
                    let polys: Vec<&[Vec<geojson::Position>]> = match &geom.value {
                        geojson::GeometryValue::Polygon { coordinates } => vec![&coordinates[..]],
                        geojson::GeometryValue::MultiPolygon { coordinates } => {
                            coordinates.iter().map(|p| &p[..]).collect()
                        }
                        _ => continue,
                    };
                    let mut rings_of = Vec::new();
                    for rings in polys {
                        if rings.is_empty() {
                            return Err(bad(i, "a polygon needs a ring".into()));
                        }
                        let mut out = Vec::new();
                        for ring in rings {
                            let pts = points(ring)?;
                            if pts.len() < 3 {
                                return Err(bad(i, "a zone ring needs at least three points".into()));
                            }
                            // twice the area, square degrees about the first point (shoelace,
                            // closed or not); below 1e-14 (about 1 cm² of ground) is none
                            let o = pts[0];
                            let area2: f64 = pts
                                .iter()
                                .zip(pts.iter().cycle().skip(1))
                                .map(|(a, b)| (a.0 - o.0) * (b.1 - o.1) - (b.0 - o.0) * (a.1 - o.1))
                                .sum();
                            if area2.abs() < 1e-14 {
                                return Err(bad(
                                    i,
                                    format!("zone `{name}` has a ring that encloses no area (its points lie on one line); a ring needs three points not in line"),
                                ));
                            }
                            first.get_or_insert(pts[0]);
                            out.push(pts);
                        }
                        rings_of.push(out);
                    }
                    if rings_of.is_empty() {
                        return Err(bad(i, "a zone needs at least one polygon".into()));
                    }
                    raw_zones.push((name, rings_of));
                }
                "Point" | "MultiPoint" => {}
                other => {
                    return Err(bad(
                        i,
                        format!(
                        "geometry `{other}` is neither a lane (LineString) nor a zone (Polygon, MultiPolygon)"
                    ),
                    ))
                }
            }
        }
        let origin = first.unwrap_or((0.0, 0.0));
        site.origin = origin;
        site.m_per_deg_lon = M_PER_DEG_LAT * origin.1.to_radians().cos();
        for l in &raw_lanes {
            let line: Vec<(f64, f64)> = l
                .pts
                .iter()
                .map(|&(lon, lat)| site.project(lat, lon))
                .collect();
            let length: f64 = line
                .windows(2)
                .map(|w| ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt())
                .sum();
            if length < 0.01 {
                return Err(bad(
                    l.feature,
                    format!("lane `{}` has no length (its points coincide)", l.id),
                ));
            }
            site.lanes.push(Lane {
                id: l.id.clone(),
                width_m: l.width_m,
                line,
                next: Vec::new(),
                allows: l.allows.clone(),
            });
        }
        for (k, l) in raw_lanes.iter().enumerate() {
            let next = match &l.next {
                Some(names) => {
                    let mut next = Vec::new();
                    for n in names {
                        let j = site.lane_index(n).ok_or_else(|| {
                            bad(
                                l.feature,
                                format!(
                                    "lane `{}`: `next` names `{n}`, which is no lane of the site",
                                    l.id
                                ),
                            )
                        })?;
                        if j == k {
                            return Err(bad(
                                l.feature,
                                format!("lane `{}`: `next` names the lane itself", l.id),
                            ));
                        }
                        next.push(j);
                    }
                    next
                }
                None => {
                    let end = site.lanes[k].line[site.lanes[k].line.len() - 1];
                    (0..site.lanes.len())
                        .filter(|&j| j != k)
                        .filter(|&j| {
                            let s = site.lanes[j].line[0];
                            ((s.0 - end.0).powi(2) + (s.1 - end.1).powi(2)).sqrt() <= JOIN_M
                        })
                        .collect()
                }
            };
            site.lanes[k].next = next;
        }
        for (name, polys) in raw_zones {
            let polygons = polys
                .iter()
                .map(|rings| {
                    rings
                        .iter()
                        .map(|pts| {
                            pts.iter()
                                .map(|&(lon, lat)| site.project(lat, lon))
                                .collect()
                        })
                        .collect()
                })
                .collect();
            site.zones.push(Zone { name, polygons });
        }
        Ok(site)
    }

    /// A site of the lanes `lanes` (centre lines in local metres about the WGS84 position
    /// `origin_lat`, `origin_lon`, with ids, widths and successors), and no zones: a learned
    /// lane map.
    pub fn from_local(origin_lat: f64, origin_lon: f64, lanes: Vec<Lane>) -> Site {
        Site {
            lanes,
            zones: Vec::new(),
            origin: (origin_lon, origin_lat),
            m_per_deg_lon: M_PER_DEG_LAT * origin_lat.to_radians().cos(),
            learned: true,
        }
    }

    /// Whether the lanes were learned from the traffic ([`Site::from_local`]), not read from
    /// a site file: where a learned lane ends beside one that begins, the map may have broken
    /// one lane in two.
    pub fn is_learned(&self) -> bool {
        self.learned
    }

    /// The WGS84 position (lat, lon) of local metres (east, north).
    pub fn unproject(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.origin.1 + y / M_PER_DEG_LAT,
            self.origin.0 + x / self.m_per_deg_lon,
        )
    }

    /// The site's lanes (with `id`, `width_m` and `next`) and zones as a GeoJSON
    /// `FeatureCollection`, in the form [`Site::parse`] reads.
    pub fn to_geojson(&self) -> serde_json::Value {
        let pos = |&(x, y): &(f64, f64)| {
            let (lat, lon) = self.unproject(x, y);
            serde_json::json!([(lon * 1e9).round() / 1e9, (lat * 1e9).round() / 1e9])
        };
        let mut feats: Vec<serde_json::Value> = self
            .lanes
            .iter()
            .map(|l| {
                let next: Vec<&str> = l.next.iter().map(|&j| self.lanes[j].id.as_str()).collect();
                serde_json::json!({
                    "type": "Feature",
                    "properties": { "id": l.id, "width_m": (l.width_m * 1000.0).round() / 1000.0, "next": next, "allows": l.allows },
                    "geometry": { "type": "LineString", "coordinates": l.line.iter().map(pos).collect::<Vec<_>>() },
                })
            })
            .collect();
        for z in &self.zones {
            let polys: Vec<Vec<Vec<serde_json::Value>>> = z
                .polygons
                .iter()
                .map(|rings| rings.iter().map(|r| r.iter().map(pos).collect()).collect())
                .collect();
            feats.push(serde_json::json!({
                "type": "Feature",
                "properties": { "name": z.name },
                "geometry": { "type": "MultiPolygon", "coordinates": polys },
            }));
        }
        serde_json::json!({ "type": "FeatureCollection", "features": feats })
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
        Some(project_on(&l.line, self.project(lat, lon)).offset_m)
    }

    /// Length of lane `lane`'s centre line, metres (`NaN` for no such lane).
    pub fn lane_length(&self, lane: usize) -> f64 {
        self.lanes.get(lane).map_or(f64::NAN, |l| {
            l.line
                .windows(2)
                .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
                .sum()
        })
    }

    /// Where a position lies against lane `lane`: offset, distance along, and how far past an
    /// end of the lane.
    pub fn place_on(&self, lane: usize, lat: f64, lon: f64) -> Option<Placement> {
        let l = self.lanes.get(lane)?;
        Some(project_on(&l.line, self.project(lat, lon)))
    }

    /// Whether a position lies on lane `lane`: between its ends (with [`END_MARGIN_M`]) and
    /// within three quarters of its width of its centre line (half a width, and room for
    /// position noise and an object halfway across its boundary).
    pub fn on_lane(&self, lane: usize, lat: f64, lon: f64) -> bool {
        self.place_on(lane, lat, lon).is_some_and(|p| {
            p.past_end_m <= END_MARGIN_M && p.offset_m.abs() <= 0.75 * self.lanes[lane].width_m
        })
    }

    /// The lane whose centre line is nearest among the lanes whose extent covers the position
    /// (between the lane's ends, with [`END_MARGIN_M`]); when none covers it, the nearest of
    /// all. With the signed offset from it.
    pub fn nearest_lane(&self, lat: f64, lon: f64) -> Option<(usize, f64)> {
        self.nearest_lane_heading(lat, lon, f64::NAN)
    }

    /// [`Site::nearest_lane`] for an object heading `heading_deg` (degrees clockwise from
    /// north; `NaN` when unknown): lanes whose direction of travel lies within 90° of the
    /// heading go first, so on a two-way road each object gets a lane of its own direction
    /// where one covers the position (a wrong-way driver, with none, gets the lane it drives
    /// against).
    pub fn nearest_lane_heading(
        &self,
        lat: f64,
        lon: f64,
        heading_deg: f64,
    ) -> Option<(usize, f64)> {
        self.nearest_placement(lat, lon, heading_deg)
            .map(|(i, q)| (i, q.offset_m))
    }

    /// Distance (metres) from (lat, lon) to the nearest point of any lane's centre line,
    /// past the lanes' ends included; `None` for a site without lanes.
    pub fn lanes_distance_m(&self, lat: f64, lon: f64) -> Option<f64> {
        let p = self.project(lat, lon);
        self.lanes
            .iter()
            .map(|l| project_on(&l.line, p).distance_m())
            .filter(|d| d.is_finite())
            .reduce(f64::min)
    }

    /// [`Site::nearest_lane_heading`] with the whole [`Placement`] on that lane (its
    /// direction there included).
    pub fn nearest_placement(
        &self,
        lat: f64,
        lon: f64,
        heading_deg: f64,
    ) -> Option<(usize, Placement)> {
        let p = self.project(lat, lon);
        let mut best: Option<(usize, Placement)> = None;
        let agrees = |q: &Placement| {
            let d = (q.heading_deg - heading_deg).rem_euclid(360.0);
            !heading_deg.is_finite() || !(90.0..=270.0).contains(&d)
        };
        for (i, l) in self.lanes.iter().enumerate() {
            let q = project_on(&l.line, p);
            let on = |q: &Placement, w: f64| {
                q.past_end_m <= END_MARGIN_M && q.offset_m.abs() <= 0.75 * w
            };
            if let Some((b, bq)) = &best {
                let (qa, ba) = (
                    agrees(&q) && on(&q, l.width_m),
                    agrees(bq) && on(bq, self.lanes[*b].width_m),
                );
                if qa != ba {
                    if qa {
                        best = Some((i, q));
                    }
                    continue;
                }
            }
            let better = match &best {
                None => true,
                Some((_, b)) => {
                    let (qin, bin) = (q.past_end_m <= END_MARGIN_M, b.past_end_m <= END_MARGIN_M);
                    if qin != bin {
                        qin
                    } else if qin {
                        q.offset_m.abs() < b.offset_m.abs()
                    } else {
                        q.distance_m() < b.distance_m()
                    }
                }
            };
            if better {
                best = Some((i, q));
            }
        }
        best
    }

    /// Whether lane `b` continues lane `a` or the reverse (successors by `next` or by geometry).
    pub fn continues(&self, a: usize, b: usize) -> bool {
        let has = |x: usize, y: usize| self.lanes.get(x).is_some_and(|l| l.next.contains(&y));
        has(a, b) || has(b, a)
    }

    /// Whether a position is inside zone `zone`: inside one of its polygons' outer ring and in
    /// none of that polygon's holes (even-odd rule per ring).
    pub fn inside(&self, zone: usize, lat: f64, lon: f64) -> bool {
        let Some(z) = self.zones.get(zone) else {
            return false;
        };
        let p = self.project(lat, lon);
        z.polygons.iter().any(|rings| {
            rings.first().is_some_and(|outer| in_ring(outer, p))
                && !rings.iter().skip(1).any(|hole| in_ring(hole, p))
        })
    }
}

fn in_ring(ring: &[(f64, f64)], (x, y): (f64, f64)) -> bool {
    let mut inside = false;
    let n = ring.len();
    if n == 0 {
        return false;
    }
    let mut j = n - 1;
    for i in 0..n {
        let (xi, yi) = ring[i];
        let (xj, yj) = ring[j];
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Where a position lies against a lane's centre line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Signed distance from the nearest point of the line (+ right of the line's direction).
    pub offset_m: f64,
    /// Distance along the line from its first point to the nearest point, metres.
    pub along_m: f64,
    /// How far the position lies beyond the line's first or last point, measured along the
    /// end segment's direction (0 when its foot falls on the line).
    pub past_end_m: f64,
    /// Direction of the nearest segment, degrees clockwise from north.
    pub heading_deg: f64,
}

impl Placement {
    fn distance_m(&self) -> f64 {
        self.offset_m.hypot(self.past_end_m)
    }
}

/// Projects `p` on `line`: the nearest segment point, the signed offset from it, the distance
/// along the line, and how far past the line's ends the position lies.
pub fn project_on(line: &[(f64, f64)], p: (f64, f64)) -> Placement {
    let mut best = f64::INFINITY;
    let mut out = Placement {
        offset_m: f64::NAN,
        along_m: f64::NAN,
        past_end_m: f64::INFINITY,
        heading_deg: f64::NAN,
    };
    let mut walked = 0.0;
    let last = line.len().saturating_sub(2);
    for (k, w) in line.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        if len2 == 0.0 {
            continue;
        }
        let len = len2.sqrt();
        let t_raw = ((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2;
        let t = t_raw.clamp(0.0, 1.0);
        let (cx, cy) = (a.0 + t * dx, a.1 + t * dy);
        let d = ((p.0 - cx).powi(2) + (p.1 - cy).powi(2)).sqrt();
        if d < best {
            best = d;
            let cross = dx * (p.1 - a.1) - dy * (p.0 - a.0);
            // The lateral part of the distance, signed, whether or not the foot is clamped.
            let lateral = cross.abs() / len;
            let past = if k == 0 && t_raw < 0.0 {
                -t_raw * len
            } else if k == last && t_raw > 1.0 {
                (t_raw - 1.0) * len
            } else {
                0.0
            };
            let off = if past > 0.0 { lateral } else { d };
            out = Placement {
                offset_m: if cross > 0.0 { -off } else { off },
                along_m: walked + t * len,
                past_end_m: past,
                heading_deg: dx.atan2(dy).to_degrees().rem_euclid(360.0),
            };
        }
        walked += len;
    }
    out
}

/// Signed distance from `p` to the nearest segment of `line` (+ right of the line's direction).
pub fn polyline_offset(line: &[(f64, f64)], p: (f64, f64)) -> f64 {
    project_on(line, p).offset_m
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
    fn a_zone_that_encloses_no_area_is_refused() {
        let zone = |ring: &str| {
            format!(
                r#"{{"type":"FeatureCollection","features":[{{"type":"Feature","properties":{{"name":"Z"}},"geometry":{{"type":"Polygon","coordinates":[{ring}]}}}}]}}"#
            )
        };
        // there and back, and three points in line
        for ring in [
            "[[11.6,48.2],[11.61,48.2],[11.6,48.2]]",
            "[[11.6,48.2],[11.605,48.2],[11.61,48.2],[11.6,48.2]]",
        ] {
            let e = Site::parse("z.geojson", &zone(ring))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("zone `Z` has a ring that encloses no area"),
                "{e}"
            );
            assert!(e.contains("feature 0"), "{e}");
        }
        // a zone a metre square is a zone
        let s = Site::parse(
            "z.geojson",
            &zone("[[11.6,48.2],[11.60001,48.2],[11.60001,48.20001],[11.6,48.20001],[11.6,48.2]]"),
        )
        .unwrap();
        assert!(s.inside(0, 48.200005, 11.600005));
    }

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
        // distance to the lanes: beside the line, and beyond its far end (0.01 deg north)
        let d = s.lanes_distance_m(0.005, 0.00002).unwrap();
        assert!((d - want).abs() < 1e-6, "{d} vs {want}");
        let d = s.lanes_distance_m(0.02, 0.0).unwrap();
        assert!((d - 0.01 * M_PER_DEG_LAT).abs() < 1e-3, "{d}");
        assert_eq!(Site::default().lanes_distance_m(0.0, 0.0), None);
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
