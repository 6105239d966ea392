//! γ (the paper's Eq. 12): the driving context from sensor statistics. Weather (clear, rain,
//! fog, snow), light (day, night) and road type (highway, urban), each with a confidence,
//! from camera brightness, contrast, saturation and speck statistics, the thermal ground
//! temperature, LiDAR isolated-return density, radar clutter, and the GPS position looked up
//! in a road map. Rules with documented thresholds ([`Thresholds`]), calibrated on the scene
//! bench; the context knowledge base of §4.2.6 (predefined contexts, top-3 similar) is
//! [`KnowledgeBase`].

use crate::sensors::lidar::PointCloud;
use crate::sensors::radar::PolarScan;
use crate::sensors::thermal::ThermalFrame;
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;

/// A driving context (the paper's Table 1 rows plus clear weather): what γ tells apart and
/// what the gate is keyed by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Context {
    /// Daylight, dry, highway.
    Clear,
    /// Rain: streaks and droplets on the cameras, light LiDAR dropout.
    Rain,
    /// Fog: camera contrast falls with depth; LiDAR and radar robust.
    Fog,
    /// Snow: flakes on the cameras, LiDAR flake returns and dropout, cold thermal ambient.
    Snow,
    /// Night: dark, noisy cameras; LiDAR dropout on dark surfaces.
    Night,
    /// Dense urban: many objects, buildings, radar multipath clutter, LiDAR noise.
    Urban,
}

impl Context {
    /// All contexts in a fixed order.
    pub const ALL: [Context; 6] = [
        Context::Clear,
        Context::Rain,
        Context::Fog,
        Context::Snow,
        Context::Night,
        Context::Urban,
    ];

    /// The lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Context::Clear => "clear",
            Context::Rain => "rain",
            Context::Fog => "fog",
            Context::Snow => "snow",
            Context::Night => "night",
            Context::Urban => "urban",
        }
    }

    /// Ambient air temperature of the context, °C.
    pub fn ambient_c(self) -> f64 {
        match self {
            Context::Clear => 22.0,
            Context::Rain => 9.0,
            Context::Fog => 6.0,
            Context::Snow => -4.0,
            Context::Night => 11.0,
            Context::Urban => 24.0,
        }
    }
}

impl fmt::Display for Context {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Context {
    type Err = UnknownContext;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Context::ALL
            .iter()
            .copied()
            .find(|c| c.name() == s.trim())
            .ok_or_else(|| UnknownContext(s.to_string()))
    }
}

/// A context name that is none of [`Context::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("scene parameter `context`: unknown context `{0}`; expected one of clear, rain, fog, snow, night, urban")]
pub struct UnknownContext(pub String);

/// Weather classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Weather {
    /// Dry, clear air.
    Clear,
    /// Rain.
    Rain,
    /// Fog.
    Fog,
    /// Snow.
    Snow,
}

/// Light classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Light {
    /// Daylight.
    Day,
    /// Night.
    Night,
}

/// Road types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Road {
    /// Highway or rural road.
    Highway,
    /// Dense urban street.
    Urban,
}

/// Statistics of one frame's sensors that γ looks at.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Features {
    /// Mean grey level of the left camera, 0–1.
    pub brightness: f64,
    /// Standard deviation of the grey level, 0–1.
    pub contrast: f64,
    /// Mean HSV saturation, 0–1.
    pub saturation: f64,
    /// Fraction of pixels brighter (by > 30 of 255) than their left and right neighbours at 2 px.
    pub speck_h: f64,
    /// Same against the neighbours above and below: flakes are specks both ways, rain streaks
    /// (vertical) only horizontally.
    pub speck_v: f64,
    /// Median temperature of the thermal frame's lower half (the road and verge), °C.
    pub ground_c: Option<f64>,
    /// Fraction of above-ground LiDAR returns within 15 m that are alone in their 0.5 m cell.
    pub lidar_isolated: Option<f64>,
    /// Number of LiDAR returns.
    pub lidar_points: usize,
    /// Fraction of radar cells within 60 m with power above 0.4.
    pub radar_clutter: Option<f64>,
    /// Road type of the GPS position in the road map, when the position is in it.
    pub map_road: Option<Road>,
}

/// A context estimate: each of weather, light and road with its confidence in [0.5, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContextEstimate {
    /// Weather.
    pub weather: Weather,
    /// Confidence of the weather class.
    pub weather_conf: f64,
    /// Light.
    pub light: Light,
    /// Confidence of the light class.
    pub light_conf: f64,
    /// Road type.
    pub road: Road,
    /// Confidence of the road type.
    pub road_conf: f64,
}

impl ContextEstimate {
    /// The bench context this estimate stands for (what the gates are keyed by): night first,
    /// then bad weather, then urban, else clear.
    pub fn label(&self) -> Context {
        if self.light == Light::Night {
            return Context::Night;
        }
        match self.weather {
            Weather::Rain => Context::Rain,
            Weather::Fog => Context::Fog,
            Weather::Snow => Context::Snow,
            Weather::Clear if self.road == Road::Urban => Context::Urban,
            Weather::Clear => Context::Clear,
        }
    }

    /// The confidence of [`ContextEstimate::label`]: the product of the three confidences.
    pub fn confidence(&self) -> f64 {
        self.weather_conf * self.light_conf * self.road_conf
    }
}

/// Thresholds of the rules (calibrated on the bench: `fusion/tests/context_accuracy.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    /// Night when the camera's brightness is below this.
    pub night_brightness: f64,
    /// Snow when the thermal ground median is below this (°C) …
    pub snow_ground_c: f64,
    /// … or, without a thermal frame, flakes: vertical specks above this and LiDAR isolated
    /// returns above `snow_lidar`.
    pub snow_speck_v: f64,
    /// See `snow_speck_v`.
    pub snow_lidar: f64,
    /// Rain when the contrast is below this (streaks and droplets wash the image out) …
    pub rain_contrast: f64,
    /// … and the thermal ground median is below this (°C; wet roads are cool).
    pub rain_ground_c: f64,
    /// Fog when the contrast is below this while the brightness is above `fog_brightness`.
    pub fog_contrast: f64,
    /// See `fog_contrast`.
    pub fog_brightness: f64,
    /// Urban (outside the road map) when radar clutter exceeds this.
    pub urban_clutter: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            night_brightness: 0.2,
            snow_ground_c: 2.0,
            snow_speck_v: 0.06,
            snow_lidar: 0.6,
            rain_contrast: 0.125,
            rain_ground_c: 22.0,
            fog_contrast: 0.13,
            fog_brightness: 0.6,
            urban_clutter: 0.0012,
        }
    }
}

/// Centre (lat, lon) of the built-in road map's highway area.
pub const BUILTIN_HIGHWAY: [f64; 2] = [48.7420, 9.1010];
/// Centre (lat, lon) of the built-in road map's urban area.
pub const BUILTIN_URBAN: [f64; 2] = [48.7758, 9.1829];

/// A road map: areas (latitude and longitude ranges) with their road type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoadMap {
    /// `(lat_min, lat_max, lon_min, lon_max, road)`.
    pub areas: Vec<(f64, f64, f64, f64, Road)>,
}

impl RoadMap {
    /// Two areas, ±0.005° around [`BUILTIN_HIGHWAY`] (a highway) and [`BUILTIN_URBAN`]
    /// (urban): where the scene bench places its scenes.
    pub fn builtin() -> Self {
        let a = |s: [f64; 2], r| (s[0] - 0.005, s[0] + 0.005, s[1] - 0.005, s[1] + 0.005, r);
        RoadMap {
            areas: vec![
                a(BUILTIN_HIGHWAY, Road::Highway),
                a(BUILTIN_URBAN, Road::Urban),
            ],
        }
    }

    /// The road type at a position, if the map covers it.
    pub fn lookup(&self, lat: f64, lon: f64) -> Option<Road> {
        self.areas
            .iter()
            .find(|a| lat >= a.0 && lat <= a.1 && lon >= a.2 && lon <= a.3)
            .map(|a| a.4)
    }
}

/// Camera statistics on every second pixel of every second row.
pub fn camera_features(img: &RgbImage, f: &mut Features) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let raw = img.as_raw();
    let grey = |x: usize, y: usize| {
        let i = 3 * (y * w + x);
        (u32::from(raw[i]) * 299 + u32::from(raw[i + 1]) * 587 + u32::from(raw[i + 2]) * 114) as f64
            / 1000.0
    };
    let (mut n, mut s, mut s2, mut sat, mut sh, mut sv) = (0usize, 0.0, 0.0, 0.0, 0usize, 0usize);
    for y in (2..h.saturating_sub(2)).step_by(2) {
        for x in (2..w.saturating_sub(2)).step_by(2) {
            let g = grey(x, y);
            let i = 3 * (y * w + x);
            let mx = raw[i].max(raw[i + 1]).max(raw[i + 2]);
            let mn = raw[i].min(raw[i + 1]).min(raw[i + 2]);
            if mx > 0 {
                sat += f64::from(mx - mn) / f64::from(mx);
            }
            if g - (grey(x - 2, y) + grey(x + 2, y)) / 2.0 > 30.0 {
                sh += 1;
            }
            if g - (grey(x, y - 2) + grey(x, y + 2)) / 2.0 > 30.0 {
                sv += 1;
            }
            s += g;
            s2 += g * g;
            n += 1;
        }
    }
    if n == 0 {
        return;
    }
    let nf = n as f64;
    let mean = s / nf;
    f.brightness = mean / 255.0;
    f.contrast = (s2 / nf - mean * mean).max(0.0).sqrt() / 255.0;
    f.saturation = sat / nf;
    f.speck_h = sh as f64 / nf;
    f.speck_v = sv as f64 / nf;
}

/// Median temperature of the lower half of a thermal frame.
pub fn thermal_ground_c(t: &ThermalFrame) -> Option<f64> {
    let start = t.width * (t.height / 2);
    let mut v: Vec<f64> = t.temp_c.get(start..)?.to_vec();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Fraction of above-ground returns within 15 m alone in their 0.5 m cell.
pub fn lidar_isolated(cloud: &PointCloud, ground_z: f64) -> Option<f64> {
    let mut cells: HashMap<(i32, i32, i32), u32> = HashMap::new();
    let mut near = Vec::new();
    for p in &cloud.xyz {
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        if z > ground_z + 0.3 && x.hypot(y) < 15.0 {
            let k = (
                (x / 0.5).floor() as i32,
                (y / 0.5).floor() as i32,
                (z / 0.5).floor() as i32,
            );
            *cells.entry(k).or_insert(0) += 1;
            near.push(k);
        }
    }
    if near.is_empty() {
        return None;
    }
    let alone = near.iter().filter(|k| cells.get(k) == Some(&1)).count();
    Some(alone as f64 / near.len() as f64)
}

/// Fraction of radar cells within 60 m above 0.4.
pub fn radar_clutter(scan: &PolarScan) -> Option<f64> {
    let cells = ((60.0 / scan.range_resolution_m) as usize).min(scan.range_cells);
    if cells == 0 || scan.azimuths == 0 {
        return None;
    }
    let mut hot = 0usize;
    for a in 0..scan.azimuths {
        let row = &scan.power[a * scan.range_cells..a * scan.range_cells + cells];
        hot += row.iter().filter(|&&p| p > 0.4).count();
    }
    Some(hot as f64 / (cells * scan.azimuths) as f64)
}

fn logistic(margin: f64, scale: f64) -> f64 {
    let c = 1.0 / (1.0 + (-margin.abs() / scale.max(1e-12)).exp());
    c.clamp(0.5, 1.0)
}

/// γ: classifies one frame's features.
pub fn classify(f: &Features, t: &Thresholds) -> ContextEstimate {
    let night_margin = t.night_brightness - f.brightness;
    let light = if night_margin > 0.0 {
        Light::Night
    } else {
        Light::Day
    };
    let light_conf = logistic(night_margin, 0.03);
    let snow_thermal = f.ground_c.map(|g| t.snow_ground_c - g);
    let snow_flakes = f.speck_v - t.snow_speck_v;
    let snow_lidar = f.lidar_isolated.map(|v| v - t.snow_lidar).unwrap_or(-1.0);
    let fog_margin = (t.fog_contrast - f.contrast).min(f.brightness - t.fog_brightness);
    let rain_margin = (t.rain_contrast - f.contrast)
        .min(f.ground_c.map_or(1.0, |g| (t.rain_ground_c - g) / 100.0));
    let (weather, weather_conf) = if let Some(m) = snow_thermal.filter(|m| *m > 0.0) {
        (Weather::Snow, logistic(m, 1.0))
    } else if f.ground_c.is_none() && snow_flakes > 0.0 && snow_lidar > 0.0 {
        (Weather::Snow, logistic(snow_flakes.min(snow_lidar), 0.01))
    } else if fog_margin > 0.0 {
        (Weather::Fog, logistic(fog_margin, 0.02))
    } else if rain_margin > 0.0 {
        (Weather::Rain, logistic(rain_margin, 0.01))
    } else {
        let m = fog_margin
            .max(rain_margin)
            .max(snow_thermal.unwrap_or(-10.0) / 100.0);
        (Weather::Clear, logistic(m, 0.01))
    };
    let (road, road_conf) = match (f.map_road, f.radar_clutter) {
        (Some(r), _) => (r, 0.95),
        (None, Some(c)) => {
            let m = c - t.urban_clutter;
            (
                if m > 0.0 { Road::Urban } else { Road::Highway },
                logistic(m, 0.001),
            )
        }
        (None, None) => (Road::Highway, 0.5),
    };
    ContextEstimate {
        weather,
        weather_conf,
        light,
        light_conf,
        road,
        road_conf,
    }
}

/// Accuracy of estimated labels against true contexts, per true context and overall:
/// `(context, correct, total)` rows then the overall row under `None`.
pub fn accuracy_by_context(pairs: &[(Context, Context)]) -> Vec<(Option<Context>, usize, usize)> {
    let mut out = Vec::new();
    for c in Context::ALL {
        let total = pairs.iter().filter(|p| p.0 == c).count();
        if total > 0 {
            let ok = pairs.iter().filter(|p| p.0 == c && p.1 == c).count();
            out.push((Some(c), ok, total));
        }
    }
    let ok = pairs.iter().filter(|p| p.0 == p.1).count();
    out.push((None, ok, pairs.len()));
    out
}

/// A predefined context of the knowledge base (paper §4.2.6: location type, weather, light,
/// objects).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KbContext {
    /// Name.
    pub name: String,
    /// Location type.
    pub road: Road,
    /// Weather.
    pub weather: Weather,
    /// Light.
    pub light: Light,
    /// Typical number of road users in view.
    pub objects: usize,
}

/// The context knowledge base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KnowledgeBase {
    /// The predefined contexts.
    pub contexts: Vec<KbContext>,
}

impl KnowledgeBase {
    /// A small built-in base: every weather × light on highways and urban streets, at light
    /// and dense traffic.
    pub fn builtin() -> Self {
        let mut contexts = Vec::new();
        for road in [Road::Highway, Road::Urban] {
            for weather in [Weather::Clear, Weather::Rain, Weather::Fog, Weather::Snow] {
                for light in [Light::Day, Light::Night] {
                    for objects in [3usize, 12] {
                        let name = format!(
                            "{}-{}-{}-{}",
                            serde_name(&road),
                            serde_name(&weather),
                            serde_name(&light),
                            if objects > 6 { "dense" } else { "light" }
                        );
                        contexts.push(KbContext {
                            name,
                            road,
                            weather,
                            light,
                            objects,
                        });
                    }
                }
            }
        }
        KnowledgeBase { contexts }
    }

    /// Similarity in [0, 1]: 0.3 road + 0.3 weather + 0.2 light (each 1 when equal, else 0)
    /// + 0.2 · (1 − |Δobjects| / max(objects, 1)).
    pub fn similarity(a: &KbContext, est: &ContextEstimate, objects: usize) -> f64 {
        let eq = |b: bool| if b { 1.0 } else { 0.0 };
        let m = a.objects.max(objects).max(1) as f64;
        0.3 * eq(a.road == est.road)
            + 0.3 * eq(a.weather == est.weather)
            + 0.2 * eq(a.light == est.light)
            + 0.2 * (1.0 - (a.objects as f64 - objects as f64).abs() / m)
    }

    /// Similarity in [0, 1] to a partial description: [`KnowledgeBase::similarity`]'s terms
    /// for the attributes `q` names, divided by their weights' sum (0 when it names none).
    pub fn similarity_to(a: &KbContext, q: &ContextQuery) -> f64 {
        let eq = |b: bool| if b { 1.0 } else { 0.0 };
        let (mut s, mut w) = (0.0, 0.0);
        if let Some(r) = q.road {
            s += 0.3 * eq(a.road == r);
            w += 0.3;
        }
        if let Some(x) = q.weather {
            s += 0.3 * eq(a.weather == x);
            w += 0.3;
        }
        if let Some(l) = q.light {
            s += 0.2 * eq(a.light == l);
            w += 0.2;
        }
        if let Some(n) = q.objects {
            let m = a.objects.max(n).max(1) as f64;
            s += 0.2 * (1.0 - (a.objects as f64 - n as f64).abs() / m);
            w += 0.2;
        }
        if w > 0.0 {
            s / w
        } else {
            0.0
        }
    }

    /// The `k` predefined contexts most similar to `q`, best first (ties in base order).
    pub fn top_k_query(&self, q: &ContextQuery, k: usize) -> Vec<(String, f64)> {
        let mut v: Vec<(String, f64)> = self
            .contexts
            .iter()
            .map(|c| (c.name.clone(), Self::similarity_to(c, q)))
            .collect();
        v.sort_by(|a, b| b.1.total_cmp(&a.1));
        v.truncate(k);
        v
    }

    /// The `k` most similar predefined contexts with their similarity, best first (ties in
    /// base order).
    pub fn top_k(&self, est: &ContextEstimate, objects: usize, k: usize) -> Vec<(String, f64)> {
        let mut v: Vec<(String, f64)> = self
            .contexts
            .iter()
            .map(|c| (c.name.clone(), Self::similarity(c, est, objects)))
            .collect();
        v.sort_by(|a, b| b.1.total_cmp(&a.1));
        v.truncate(k);
        v
    }
}

/// A context to compare with the knowledge base; an attribute left `None` takes no part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ContextQuery {
    /// Location type.
    pub road: Option<Road>,
    /// Weather.
    pub weather: Option<Weather>,
    /// Light.
    pub light: Option<Light>,
    /// Road users in view.
    pub objects: Option<usize>,
}

/// A context description that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ContextQueryError {
    /// A `key=value` pair has an unknown key.
    #[error("unknown key `{key}` at offset {offset}; expected weather, light, location (or road) or objects")]
    Key {
        /// The key.
        key: String,
        /// Byte offset of the pair in the description.
        offset: usize,
    },
    /// A value is not one the key takes.
    #[error("`{key}={value}` at offset {offset}: expected {expected}")]
    Value {
        /// The key.
        key: String,
        /// The value.
        value: String,
        /// Byte offset of the pair in the description.
        offset: usize,
        /// What the key takes.
        expected: &'static str,
    },
    /// A part is not `key=value`, or nothing is given.
    #[error("`{part}` at offset {offset}: expected key=value, e.g. `weather=rain,light=night,location=urban`")]
    Syntax {
        /// The part.
        part: String,
        /// Byte offset of the part.
        offset: usize,
    },
}

impl ContextQuery {
    /// The estimate's three attributes and an object count.
    pub fn from_estimate(est: &ContextEstimate, objects: usize) -> Self {
        ContextQuery {
            road: Some(est.road),
            weather: Some(est.weather),
            light: Some(est.light),
            objects: Some(objects),
        }
    }

    /// Parses `weather=rain,light=night,location=urban[,objects=5]` (any subset, any order,
    /// case-insensitive values; `road` is a synonym of `location`, `city` of `urban`).
    pub fn parse(s: &str) -> Result<Self, ContextQueryError> {
        let mut q = ContextQuery::default();
        let mut offset = 0;
        let mut any = false;
        for part in s.split(',') {
            let here = offset;
            offset += part.len() + 1;
            let t = part.trim();
            if t.is_empty() {
                continue;
            }
            let Some((k, v)) = t.split_once('=') else {
                return Err(ContextQueryError::Syntax {
                    part: t.to_string(),
                    offset: here,
                });
            };
            let (k, v) = (k.trim().to_ascii_lowercase(), v.trim().to_ascii_lowercase());
            let bad = |expected: &'static str| ContextQueryError::Value {
                key: k.clone(),
                value: v.clone(),
                offset: here,
                expected,
            };
            match k.as_str() {
                "weather" => {
                    q.weather = Some(match v.as_str() {
                        "clear" | "dry" => Weather::Clear,
                        "rain" => Weather::Rain,
                        "fog" => Weather::Fog,
                        "snow" => Weather::Snow,
                        _ => return Err(bad("clear, rain, fog or snow")),
                    })
                }
                "light" => {
                    q.light = Some(match v.as_str() {
                        "day" => Light::Day,
                        "night" => Light::Night,
                        _ => return Err(bad("day or night")),
                    })
                }
                "location" | "road" => {
                    q.road = Some(match v.as_str() {
                        "highway" | "rural" => Road::Highway,
                        "urban" | "city" => Road::Urban,
                        _ => return Err(bad("highway or urban")),
                    })
                }
                "objects" => {
                    q.objects = Some(v.parse().map_err(|_| bad("a whole number of road users"))?)
                }
                _ => {
                    return Err(ContextQueryError::Key {
                        key: k.clone(),
                        offset: here,
                    })
                }
            }
            any = true;
        }
        if !any {
            return Err(ContextQueryError::Syntax {
                part: s.to_string(),
                offset: 0,
            });
        }
        Ok(q)
    }
}

fn serde_name<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|x| x.as_str().map(str::to_string))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_priorities() {
        let e = ContextEstimate {
            weather: Weather::Rain,
            weather_conf: 0.9,
            light: Light::Night,
            light_conf: 0.9,
            road: Road::Urban,
            road_conf: 0.9,
        };
        assert_eq!(e.label(), Context::Night);
        let e2 = ContextEstimate {
            light: Light::Day,
            ..e
        };
        assert_eq!(e2.label(), Context::Rain);
        let e3 = ContextEstimate {
            weather: Weather::Clear,
            ..e2
        };
        assert_eq!(e3.label(), Context::Urban);
    }

    #[test]
    fn a_partial_query_ranks_by_the_attributes_it_names() {
        let kb = KnowledgeBase::builtin();
        let q = ContextQuery::parse("weather=Rain, light=night,location=urban").unwrap();
        let top = kb.top_k_query(&q, 3);
        assert_eq!(top.len(), 3);
        // both object densities match the three named attributes exactly
        assert!(top[0].0.starts_with("urban-rain-night-"), "{top:?}");
        assert!(top[1].0.starts_with("urban-rain-night-"), "{top:?}");
        assert!((top[0].1 - 1.0).abs() < 1e-12);
        // the third differs in light only: (0.3 + 0.3) / 0.8
        assert!((top[2].1 - 0.75).abs() < 1e-12, "{top:?}");
        // with every attribute named it is the estimate's similarity
        let e = ContextEstimate {
            weather: Weather::Snow,
            weather_conf: 0.7,
            light: Light::Day,
            light_conf: 0.9,
            road: Road::Highway,
            road_conf: 0.8,
        };
        let full = ContextQuery::from_estimate(&e, 5);
        for c in &kb.contexts {
            let a = KnowledgeBase::similarity(c, &e, 5);
            assert!((KnowledgeBase::similarity_to(c, &full) - a).abs() < 1e-12);
        }
        let err = ContextQuery::parse("weather=rain,ligth=night").unwrap_err();
        assert!(err.to_string().contains("`ligth` at offset 13"), "{err}");
        let err = ContextQuery::parse("weather=hail").unwrap_err();
        assert!(err.to_string().contains("`weather=hail`"), "{err}");
        assert!(ContextQuery::parse(" , ").is_err());
        assert!(ContextQuery::parse("rain").is_err());
    }

    #[test]
    fn knowledge_base_top3_prefers_exact_match() {
        let kb = KnowledgeBase::builtin();
        let e = ContextEstimate {
            weather: Weather::Fog,
            weather_conf: 0.9,
            light: Light::Day,
            light_conf: 0.9,
            road: Road::Highway,
            road_conf: 0.9,
        };
        let top = kb.top_k(&e, 3, 3);
        assert_eq!(top.len(), 3);
        assert_eq!(top[0].0, "highway-fog-day-light");
        assert!((top[0].1 - 1.0).abs() < 1e-12);
        assert!(top[1].1 <= top[0].1 && top[2].1 <= top[1].1);
    }
}
