//! Traffic from SUMO, the open traffic simulator: a network's lanes as a site file and its
//! floating-car data as records, read as streams (a city's network or a day of FCD does not
//! have to fit in memory).
//!
//! - [`net_site`]: every lane of a `.net.xml` that is not inside a junction becomes a site
//!   lane (`docs/language.md`, "Site files"): its centre line in WGS84 in the direction of
//!   travel, `id` (SUMO's lane id, `e0_1`), `width_m` (SUMO's default 3.2 m when the network
//!   gives none), `next` (the lanes SUMO connects it to across the next junction, so a vehicle
//!   moving on to the next edge is a continuation, not a lane change) and `allows` (the roadctx
//!   classes of its `allow` / `disallow` vehicle classes, when it restricts them). Positions
//!   are turned into WGS84 with the network's own `location` (`netOffset` and a UTM
//!   `projParameter`, which `netconvert --proj-utm` or `--proj "+proj=utm +zone=N"` writes).
//! - [`fcd_records`]: one record per vehicle (and person) and time step of
//!   `sumo --fcd-output`: `ts` (the step's time after `start`), `frame` (the step's number),
//!   `object`, `class` (from the vehicle type), `lat`, `lon`, `speed_mps` and `heading_deg`
//!   (degrees clockwise from true north: SUMO's angle is from the network's grid north, which
//!   the UTM grid convergence turns); with `lanes`, SUMO's own lane fields too: `lane`,
//!   `lane_index` and `lateral_offset_m` (SUMO's `posLat` with its sign turned: roadctx
//!   counts positive to the right). Positions are WGS84 as written with `--fcd-output.geo`,
//!   or network coordinates turned with the network's location.
//!
//! UTM is inverted with the series of Snyder, *Map Projections: A Working Manual* (USGS
//! 1987, eq. 8-18 to 8-25), on WGS84; within a zone it agrees with PROJ (which SUMO uses)
//! to well under a millimetre (checked against libsumo in `tests/sumo_import.rs`).

use std::collections::BTreeMap;
use std::io::{BufRead, Write};

use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;

/// Why a SUMO file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SumoError {
    /// Not well-formed XML.
    #[error("line {line}: not well-formed XML: {msg}")]
    Xml {
        /// 1-based line of the fault.
        line: u64,
        /// What the parser said.
        msg: String,
    },
    /// An element lacks what roadctx needs, or holds a value that does not read.
    #[error("line {line}: <{element}>: {msg}")]
    Content {
        /// 1-based line of the element.
        line: u64,
        /// The element's name.
        element: String,
        /// What is wrong, and what was expected.
        msg: String,
    },
    /// The network cannot be placed on the earth.
    #[error("{0}")]
    Location(String),
    /// Reading or writing failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// SUMO's lane width when the network gives none (`netconvert --default.lanewidth`), metres.
pub const DEFAULT_LANE_WIDTH_M: f64 = 3.2;

/// The UTM zone of a network's projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Utm {
    /// Zone number, 1..=60.
    pub zone: u8,
    /// Southern hemisphere (false northing 10,000 km).
    pub south: bool,
}

const WGS84_A: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;
const UTM_K0: f64 = 0.9996;

impl Utm {
    /// The zone of a PROJ string (`+proj=utm +zone=32 +ellps=WGS84 ...`); `None` when it is
    /// not UTM on WGS84.
    pub fn from_proj(proj: &str) -> Option<Utm> {
        let mut utm = false;
        let mut zone = None;
        let mut south = false;
        for part in proj.split_whitespace() {
            let (k, v) = part.split_once('=').unwrap_or((part, ""));
            match k {
                "+proj" => utm = v == "utm",
                "+zone" => zone = v.parse::<u8>().ok().filter(|z| (1..=60).contains(z)),
                "+south" => south = true,
                "+ellps" | "+datum" if v != "WGS84" => return None,
                _ => {}
            }
        }
        Some(Utm {
            zone: zone.filter(|_| utm)?,
            south,
        })
    }

    /// Longitude of the zone's central meridian, degrees.
    pub fn central_meridian_deg(&self) -> f64 {
        f64::from(self.zone) * 6.0 - 183.0
    }

    /// (lat, lon) in degrees of a UTM easting and northing in metres: Krüger's series in
    /// the third flattening `n` to `n⁶` (Karney 2011, the series PROJ's `utm` evaluates),
    /// accurate to micrometres within thousands of kilometres of the central meridian, so a
    /// network whose projected coordinates lie outside its zone still lands where SUMO
    /// (PROJ) puts it.
    pub fn to_wgs84(&self, easting: f64, northing: f64) -> (f64, f64) {
        let n = WGS84_F / (2.0 - WGS84_F);
        let (n2, n3, n4, n5, n6) = (n * n, n.powi(3), n.powi(4), n.powi(5), n.powi(6));
        let a = WGS84_A / (1.0 + n) * (1.0 + n2 / 4.0 + n4 / 64.0 + n6 / 256.0);
        let beta = [
            n / 2.0 - 2.0 * n2 / 3.0 + 37.0 * n3 / 96.0 - n4 / 360.0 - 81.0 * n5 / 512.0
                + 96_199.0 * n6 / 604_800.0,
            n2 / 48.0 + n3 / 15.0 - 437.0 * n4 / 1440.0 + 46.0 * n5 / 105.0
                - 1_118_711.0 * n6 / 3_870_720.0,
            17.0 * n3 / 480.0 - 37.0 * n4 / 840.0 - 209.0 * n5 / 4480.0 + 5569.0 * n6 / 90_720.0,
            4397.0 * n4 / 161_280.0 - 11.0 * n5 / 504.0 - 830_251.0 * n6 / 7_257_600.0,
            4583.0 * n5 / 161_280.0 - 108_847.0 * n6 / 3_991_680.0,
            20_648_693.0 * n6 / 638_668_800.0,
        ];
        let delta = [
            2.0 * n - 2.0 * n2 / 3.0 - 2.0 * n3 + 116.0 * n4 / 45.0 + 26.0 * n5 / 45.0
                - 2854.0 * n6 / 675.0,
            7.0 * n2 / 3.0 - 8.0 * n3 / 5.0 - 227.0 * n4 / 45.0
                + 2704.0 * n5 / 315.0
                + 2323.0 * n6 / 945.0,
            56.0 * n3 / 15.0 - 136.0 * n4 / 35.0 - 1262.0 * n5 / 105.0 + 73_814.0 * n6 / 2835.0,
            4279.0 * n4 / 630.0 - 332.0 * n5 / 35.0 - 399_572.0 * n6 / 14_175.0,
            4174.0 * n5 / 315.0 - 144_838.0 * n6 / 6237.0,
            601_676.0 * n6 / 22_275.0,
        ];
        let north = if self.south {
            northing - 10_000_000.0
        } else {
            northing
        };
        let xi = north / (UTM_K0 * a);
        let eta = (easting - 500_000.0) / (UTM_K0 * a);
        let (mut xi1, mut eta1) = (xi, eta);
        for (j, b) in beta.iter().enumerate() {
            let k = 2.0 * (j as f64 + 1.0);
            xi1 -= b * (k * xi).sin() * (k * eta).cosh();
            eta1 -= b * (k * xi).cos() * (k * eta).sinh();
        }
        // the conformal latitude, then the geodetic one
        let chi = (xi1.sin() / eta1.cosh()).asin();
        let mut lat = chi;
        for (j, d) in delta.iter().enumerate() {
            lat += d * (2.0 * (j as f64 + 1.0) * chi).sin();
        }
        let lon = eta1.sinh().atan2(xi1.cos());
        (
            lat.to_degrees(),
            self.central_meridian_deg() + lon.to_degrees(),
        )
    }

    /// Grid convergence at (lat, lon): how far the grid's north lies east of true north,
    /// degrees (a heading from grid north plus this is from true north).
    pub fn convergence_deg(&self, lat: f64, lon: f64) -> f64 {
        ((lon - self.central_meridian_deg()).to_radians().tan() * lat.to_radians().sin())
            .atan()
            .to_degrees()
    }
}

/// Where a network lies: its `<location>`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Location {
    /// `netOffset`: network coordinates plus this are projected coordinates, metres.
    pub offset: (f64, f64),
    /// The projection; `None` when the network is not geo-referenced.
    pub utm: Option<Utm>,
}

impl Location {
    /// (lat, lon) of network coordinates `(x, y)`.
    pub fn to_wgs84(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let u = self.utm?;
        Some(u.to_wgs84(x - self.offset.0, y - self.offset.1))
    }
}

/// A reader that counts the line ends consumed, so each element's line is known.
struct Counting<R> {
    inner: R,
    line: u64,
}

impl<R: std::io::Read> std::io::Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.line += memchr::memchr_iter(b'\n', &buf[..n]).count() as u64;
        Ok(n)
    }
}

impl<R: BufRead> BufRead for Counting<R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        self.inner.fill_buf()
    }
    fn consume(&mut self, amt: usize) {
        if let Ok(b) = self.inner.fill_buf() {
            self.line += memchr::memchr_iter(b'\n', &b[..amt.min(b.len())]).count() as u64;
        }
        self.inner.consume(amt);
    }
}

fn attrs(e: &BytesStart<'_>, line: u64) -> Result<BTreeMap<String, String>, SumoError> {
    let mut out = BTreeMap::new();
    for a in e.attributes() {
        let a = a.map_err(|err| SumoError::Xml {
            line,
            msg: err.to_string(),
        })?;
        let k = String::from_utf8_lossy(a.key.as_ref()).into_owned();
        let v = a
            .unescape_value()
            .map_err(|err| SumoError::Xml {
                line,
                msg: err.to_string(),
            })?
            .into_owned();
        out.insert(k, v);
    }
    Ok(out)
}

fn content(line: u64, element: &str, msg: String) -> SumoError {
    SumoError::Content {
        line,
        element: element.to_string(),
        msg,
    }
}

fn num(
    a: &BTreeMap<String, String>,
    key: &str,
    line: u64,
    element: &str,
) -> Result<Option<f64>, SumoError> {
    match a.get(key) {
        None => Ok(None),
        Some(v) => v
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .map(Some)
            .ok_or_else(|| {
                content(
                    line,
                    element,
                    format!("`{key}` is `{v}`; expected a number"),
                )
            }),
    }
}

/// An element as [`each_element`] sees it.
enum Tag<'a> {
    /// A start or empty element: its name, attributes and line.
    Open(&'a str, BTreeMap<String, String>, u64),
    /// An end tag's name.
    Close(&'a str),
    /// A comment's text (SUMO writes its options in one at the top of every output).
    Comment(&'a str),
}

/// What [`each_element`]'s callback says: read on, or stop here.
type Flow = std::ops::ControlFlow<()>;
/// Read on.
const GO: Flow = Flow::Continue(());

/// Reads XML events, calling `f` with each start or empty element, end tag and comment,
/// until the end of the input or until `f` says to stop.
fn each_element<R: BufRead>(
    input: R,
    mut f: impl FnMut(Tag<'_>) -> Result<Flow, SumoError>,
) -> Result<(), SumoError> {
    // text between elements is read as events too (not trimmed away), so the line before
    // an element's event is the line of its `<`
    let mut reader = Reader::from_reader(Counting {
        inner: input,
        line: 1,
    });
    let mut buf = Vec::new();
    loop {
        let line = reader.get_ref().line;
        let flow = match reader.read_event_into(&mut buf) {
            Err(e) => {
                return Err(SumoError::Xml {
                    line: reader.get_ref().line,
                    msg: e.to_string(),
                })
            }
            Ok(Event::Eof) => return Ok(()),
            Ok(Event::Start(e)) | Ok(Event::Empty(e)) => {
                let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                let a = attrs(&e, line)?;
                f(Tag::Open(&name, a, line))?
            }
            Ok(Event::End(e)) => f(Tag::Close(&String::from_utf8_lossy(e.name().as_ref())))?,
            Ok(Event::Comment(c)) => f(Tag::Comment(&String::from_utf8_lossy(&c)))?,
            Ok(_) => GO,
        };
        if flow.is_break() {
            return Ok(());
        }
        buf.clear();
    }
}

/// roadctx classes for SUMO vehicle classes (`passenger`, `bus`, ...); `None` for a class
/// roadctx has no name for (trams and trains: a lane only they may use allows no road user).
fn class_of_vclass(v: &str) -> Option<&'static str> {
    Some(match v {
        "passenger" | "private" | "taxi" | "evehicle" | "emergency" | "authority" | "army"
        | "vip" | "custom1" | "custom2" => "car",
        "delivery" => "van",
        "truck" | "trailer" => "truck",
        "bus" | "coach" => "bus",
        "motorcycle" | "moped" => "motorbike",
        "bicycle" => "bicycle",
        "pedestrian" => "pedestrian",
        _ => return None,
    })
}

/// The classes a record's `class` takes (the rule checker's list).
const ROADCTX_CLASSES: &[&str] = roadctx_grammar::schema::CLASSES;

/// The roadctx classes a lane is for, from its `allow` / `disallow` lists; `None` when it
/// allows every road user.
fn allows(a: &BTreeMap<String, String>) -> Option<Vec<String>> {
    let set: Vec<&str> = if let Some(allow) = a.get("allow") {
        if allow.split_whitespace().any(|v| v == "all") {
            return None;
        }
        let mut s: Vec<&str> = allow
            .split_whitespace()
            .filter_map(class_of_vclass)
            .collect();
        s.sort_unstable();
        s.dedup();
        s
    } else if let Some(dis) = a.get("disallow") {
        let gone: Vec<&str> = dis.split_whitespace().filter_map(class_of_vclass).collect();
        // a class goes when every SUMO class that maps to it is disallowed; keep it simple:
        // a roadctx class named by a disallowed SUMO class goes
        ROADCTX_CLASSES
            .iter()
            .copied()
            .filter(|c| !gone.contains(c))
            .collect()
    } else {
        return None;
    };
    (set.len() < ROADCTX_CLASSES.len()).then(|| set.iter().map(|s| s.to_string()).collect())
}

/// A network's lanes as a roadctx site (a GeoJSON `FeatureCollection`), in lane id order.
pub fn net_site<R: BufRead>(input: R) -> Result<serde_json::Value, SumoError> {
    struct Lane {
        shape: Vec<(f64, f64)>,
        width: f64,
        allows: Option<Vec<String>>,
    }
    let mut location: Option<Location> = None;
    let mut lanes: BTreeMap<String, Lane> = BTreeMap::new();
    let mut next: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut internal_edge = false;
    each_element(input, |tag| {
        let (name, a, line) = match tag {
            Tag::Open(n, a, l) => (n, a, l),
            Tag::Close(n) => {
                if n == "edge" {
                    internal_edge = false;
                }
                return Ok(GO);
            }
            Tag::Comment(_) => return Ok(GO),
        };
        match name {
            "location" => location = Some(read_location(&a, line)?),
            "edge" => {
                let id = a.get("id").map(String::as_str).unwrap_or("");
                internal_edge =
                    a.get("function").is_some_and(|f| f == "internal") || id.starts_with(':');
            }
            "lane" if !internal_edge => {
                let id = a
                    .get("id")
                    .filter(|s| !s.is_empty())
                    .ok_or_else(|| content(line, name, "no `id`".into()))?
                    .clone();
                let shape_text = a
                    .get("shape")
                    .ok_or_else(|| content(line, name, format!("lane `{id}` has no `shape`")))?;
                let shape = shape_text
                        .split_whitespace()
                        .map(parse_xy)
                        .collect::<Option<Vec<_>>>()
                        .filter(|s| s.len() >= 2)
                        .ok_or_else(|| {
                            content(
                                line,
                                name,
                                format!("lane `{id}`: `shape` is `{shape_text}`; expected two or more `X,Y` points"),
                            )
                        })?;
                let width = num(&a, "width", line, name)?
                    .filter(|w| *w > 0.0)
                    .unwrap_or(DEFAULT_LANE_WIDTH_M);
                lanes.insert(
                    id,
                    Lane {
                        shape,
                        width,
                        allows: allows(&a),
                    },
                );
            }
            "connection" => {
                let (Some(from), Some(to)) = (a.get("from"), a.get("to")) else {
                    return Err(content(line, name, "no `from` or `to`".into()));
                };
                if from.starts_with(':') || to.starts_with(':') {
                    return Ok(GO);
                }
                let (Some(fl), Some(tl)) = (a.get("fromLane"), a.get("toLane")) else {
                    return Err(content(line, name, "no `fromLane` or `toLane`".into()));
                };
                next.entry(format!("{from}_{fl}"))
                    .or_default()
                    .push(format!("{to}_{tl}"));
            }
            _ => {}
        }
        Ok(GO)
    })?;
    let loc = location.ok_or_else(|| {
        SumoError::Location("the network has no <location>: it is not a SUMO .net.xml".into())
    })?;
    if loc.utm.is_none() {
        return Err(SumoError::Location(
            "the network is not geo-referenced (`projParameter=\"!\"`): build it with a \
             projection, e.g. netconvert --proj-utm or --proj \"+proj=utm +zone=N ...\""
                .into(),
        ));
    }
    let mut features = Vec::with_capacity(lanes.len());
    for (id, lane) in &lanes {
        let coords: Vec<serde_json::Value> = lane
            .shape
            .iter()
            .filter_map(|&(x, y)| loc.to_wgs84(x, y))
            .map(|(lat, lon)| serde_json::json!([round(lon, 9), round(lat, 9)]))
            .collect();
        let mut nx: Vec<String> = next
            .get(id)
            .map(|v| {
                v.iter()
                    .filter(|n| lanes.contains_key(*n) && *n != id)
                    .cloned()
                    .collect()
            })
            .unwrap_or_default();
        nx.sort();
        nx.dedup();
        let mut props = serde_json::json!({
            "id": id,
            "width_m": round(lane.width, 3),
            "next": nx,
        });
        if let Some(al) = &lane.allows {
            props["allows"] = serde_json::json!(al);
        }
        features.push(serde_json::json!({
            "type": "Feature",
            "properties": props,
            "geometry": {"type": "LineString", "coordinates": coords},
        }));
    }
    Ok(serde_json::json!({"type": "FeatureCollection", "features": features}))
}

/// The `<location>` of a network (read up to it).
pub fn net_location<R: BufRead>(input: R) -> Result<Location, SumoError> {
    let mut found: Option<Location> = None;
    each_element(input, |tag| {
        let Tag::Open(name, a, line) = tag else {
            return Ok(GO);
        };
        if name == "location" {
            found = Some(read_location(&a, line)?);
            // the location comes first: no need to read on
            return Ok(Flow::Break(()));
        }
        Ok(GO)
    })?;
    found.ok_or_else(|| {
        SumoError::Location("the network has no <location>: it is not a SUMO .net.xml".into())
    })
}

/// A `<location>` element's offset and projection; a projection roadctx cannot invert is
/// refused (`!`, no projection, is read as not geo-referenced).
fn read_location(a: &BTreeMap<String, String>, line: u64) -> Result<Location, SumoError> {
    let off = a.get("netOffset").map(String::as_str).unwrap_or("0,0");
    let offset = parse_xy(off).ok_or_else(|| {
        content(
            line,
            "location",
            format!("`netOffset` is `{off}`; expected `X,Y`"),
        )
    })?;
    let proj = a.get("projParameter").map(String::as_str).unwrap_or("!");
    let utm = Utm::from_proj(proj);
    if utm.is_none() && proj != "!" {
        return Err(SumoError::Location(format!(
            "line {line}: the network's projection `{proj}` is not UTM on WGS84; roadctx reads \
             `+proj=utm +zone=N` (netconvert --proj-utm, or --proj \"+proj=utm +zone=N \
             +ellps=WGS84 +datum=WGS84 +units=m +no_defs\")"
        )));
    }
    Ok(Location { offset, utm })
}

fn parse_xy(s: &str) -> Option<(f64, f64)> {
    let (x, y) = s.split_once(',')?;
    let (x, y) = (x.trim().parse::<f64>().ok()?, y.trim().parse::<f64>().ok()?);
    (x.is_finite() && y.is_finite()).then_some((x, y))
}

fn round(v: f64, places: i32) -> f64 {
    let p = 10f64.powi(places);
    (v * p).round() / p
}

/// How [`fcd_records`] writes records.
#[derive(Debug, Clone)]
pub struct FcdOptions {
    /// The time of simulation second 0, µs since the Unix epoch.
    pub start_us: i64,
    /// Also SUMO's lane fields (`lane`, `lane_index`, `lateral_offset_m`).
    pub lanes: bool,
    /// The network's location: positions are network coordinates (FCD written without
    /// `--fcd-output.geo`) when set; headings are turned from grid to true north when it is
    /// geo-referenced.
    pub location: Option<Location>,
    /// The FCD's positions are WGS84 (`--fcd-output.geo`), or network coordinates; `None`:
    /// as the options SUMO wrote at the top of the file say (network coordinates when they
    /// do not say `fcd-output.geo`).
    pub geo: Option<bool>,
}

/// What [`fcd_records`] wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FcdStats {
    /// Records written.
    pub records: u64,
    /// Time steps.
    pub steps: u64,
}

/// roadctx's class for a vehicle type id (`car`, `truck_1`, `bus_red`, a vClass name).
fn class_of_type(t: &str) -> &'static str {
    let t = t.to_ascii_lowercase();
    for c in ROADCTX_CLASSES {
        if t.starts_with(c) {
            return c;
        }
    }
    for (prefix, c) in [
        ("default_pedtype", "pedestrian"),
        ("ped", "pedestrian"),
        ("default_biketype", "bicycle"),
        ("bike", "bicycle"),
        ("moto", "motorbike"),
        ("coach", "bus"),
        ("trailer", "truck"),
        ("delivery", "van"),
    ] {
        if t.starts_with(prefix) {
            return c;
        }
    }
    class_of_vclass(&t).unwrap_or("car")
}

/// Writes one record line per vehicle and person of each `<timestep>` of an FCD file.
pub fn fcd_records<R: BufRead, W: Write>(
    input: R,
    out: &mut W,
    opts: &FcdOptions,
) -> Result<FcdStats, SumoError> {
    let mut stats = FcdStats::default();
    let mut t_us: Option<i64> = None;
    let mut frame: u64 = 0;
    let mut in_step = false;
    let mut line_buf = String::new();
    let mut header_geo: Option<bool> = None;
    each_element(input, |tag| {
        let (name, a, line) = match tag {
            Tag::Open(n, a, l) => (n, a, l),
            Tag::Close(n) => {
                if n == "timestep" {
                    in_step = false;
                    frame += 1;
                    stats.steps += 1;
                }
                return Ok(GO);
            }
            Tag::Comment(c) => {
                if c.contains("<fcd-output.geo value=\"true\"/>") {
                    header_geo = Some(true);
                }
                return Ok(GO);
            }
        };
        match name {
            "timestep" => {
                let t = num(&a, "time", line, name)?
                    .ok_or_else(|| content(line, name, "no `time`".into()))?;
                // a simulation of at most a century either side of `start`
                let at = Some((t * 1e6).round())
                    .filter(|us| us.abs() <= 3.2e15)
                    .and_then(|us| opts.start_us.checked_add(us as i64))
                    .ok_or_else(|| {
                        content(
                            line,
                            name,
                            format!("`time` is `{t}`; expected the step's simulation seconds"),
                        )
                    })?;
                t_us = Some(at);
                in_step = true;
            }
            "vehicle" | "person" if in_step => {
                let Some(ts) = t_us else { return Ok(GO) };
                let id = a
                    .get("id")
                    .filter(|s| crate::record::id_ok(s))
                    .ok_or_else(|| {
                        content(
                            line,
                            name,
                            "no `id`, or one a record cannot carry (empty, longer than 256 \
                             bytes, or with control characters)"
                                .into(),
                        )
                    })?;
                let (Some(x), Some(y)) = (num(&a, "x", line, name)?, num(&a, "y", line, name)?)
                else {
                    return Err(content(line, name, format!("`{id}` has no `x` or `y`")));
                };
                let (lat, lon) = if opts.geo.or(header_geo).unwrap_or(false) {
                    (y, x)
                } else {
                    opts.location
                        .and_then(|l| l.to_wgs84(x, y))
                        .ok_or_else(|| {
                            SumoError::Location(format!(
                                "line {line}: positions in network coordinates (the FCD was not \
                             written with --fcd-output.geo) need the network's location: give \
                             `--net NET.net.xml` of a geo-referenced network, or `--geo` when \
                             the positions are WGS84"
                            ))
                        })?
                };
                if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
                    return Err(content(
                        line,
                        name,
                        format!(
                            "`{id}` is at lat {lat}, lon {lon}: not WGS84 (write the FCD with \
                                 --fcd-output.geo, or give `--net` without it)"
                        ),
                    ));
                }
                let class = if name == "person" {
                    "pedestrian"
                } else {
                    class_of_type(a.get("type").map(String::as_str).unwrap_or("car"))
                };
                // the fields in the order of the record schema (`engine/record.rs`)
                use std::fmt::Write as _;
                let js = |v: &str| serde_json::to_string(v).unwrap_or_default();
                line_buf.clear();
                let _ = write!(
                    line_buf,
                    "{{\"ts\":{},\"frame\":{frame},\"object\":{},\"class\":\"{class}\",\"lat\":{},\"lon\":{}",
                    js(&crate::runtime::obj::format_ts(ts)),
                    js(id),
                    round(lat, 8),
                    round(lon, 8),
                );
                if let Some(v) = num(&a, "speed", line, name)? {
                    if !(0.0..=1000.0).contains(&v) {
                        return Err(content(
                            line,
                            name,
                            format!("`{id}`: `speed` is `{v}`; expected m/s in 0..1000"),
                        ));
                    }
                    let _ = write!(line_buf, ",\"speed_mps\":{}", v + 0.0);
                }
                if let Some(angle) = num(&a, "angle", line, name)? {
                    let gamma = opts
                        .location
                        .and_then(|l| l.utm)
                        .map_or(0.0, |u| u.convergence_deg(lat, lon));
                    let h = round((angle + gamma).rem_euclid(360.0), 3) + 0.0;
                    let _ = write!(line_buf, ",\"heading_deg\":{h}");
                }
                if opts.lanes && name == "vehicle" {
                    let lane = a
                        .get("lane")
                        .filter(|l| crate::record::id_ok(l))
                        .ok_or_else(|| {
                            content(
                                line,
                                name,
                                format!("`{id}` has no `lane` (needed by --lanes)"),
                            )
                        })?;
                    let pos_lat = num(&a, "posLat", line, name)?.ok_or_else(|| {
                        content(
                            line,
                            name,
                            format!(
                                "`{id}` has no `posLat` (needed by --lanes): write the FCD \
                                 with --fcd-output.attributes ...,lane,posLat"
                            ),
                        )
                    })?;
                    let _ = write!(line_buf, ",\"lane\":{}", js(lane));
                    if let Some(ix) = lane
                        .rsplit_once('_')
                        .and_then(|(_, i)| i.parse::<u32>().ok())
                    {
                        let _ = write!(line_buf, ",\"lane_index\":{ix}");
                    }
                    if !(-1000.0..=1000.0).contains(&pos_lat) {
                        return Err(content(
                            line,
                            name,
                            format!(
                                "`{id}`: `posLat` is `{pos_lat}`; expected metres in -1000..1000"
                            ),
                        ));
                    }
                    // roadctx counts + to the right; SUMO's posLat + to the left
                    let off = round(-pos_lat, 3) + 0.0;
                    let _ = write!(line_buf, ",\"lateral_offset_m\":{off}");
                }
                line_buf.push('}');
                line_buf.push('\n');
                out.write_all(line_buf.as_bytes())?;
                stats.records += 1;
            }
            _ => {}
        }
        Ok(GO)
    })?;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utm_inverse_is_the_zone_s_and_the_convergence_its_sign() {
        let u = Utm::from_proj("+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs")
            .unwrap_or_else(|| panic!("zone 32"));
        // the central meridian at the equator
        let (lat, lon) = u.to_wgs84(500_000.0, 0.0);
        assert!(
            lat.abs() < 1e-12 && (lon - 9.0).abs() < 1e-12,
            "{lat} {lon}"
        );
        // along the central meridian the longitude stays the meridian's; latitude grows
        // with the northing (the libsumo comparison in tests/sumo_import.rs checks values)
        let (lat, lon) = u.to_wgs84(500_000.0, 5_330_000.0);
        assert!(
            (lon - 9.0).abs() < 1e-9 && (48.0..48.2).contains(&lat),
            "{lat} {lon}"
        );
        assert!(u.convergence_deg(48.1, 11.5) > 1.5 && u.convergence_deg(48.1, 6.5) < -1.5);
        assert_eq!(Utm::from_proj("!"), None);
        assert_eq!(Utm::from_proj("+proj=tmerc +lat_0=0"), None);
        assert_eq!(Utm::from_proj("+proj=utm +zone=33 +ellps=bessel"), None);
        let s = Utm::from_proj("+proj=utm +zone=56 +south").unwrap_or_else(|| panic!("56S"));
        let (lat, _) = s.to_wgs84(334_000.0, 6_252_000.0); // Sydney
        assert!((lat + 33.86).abs() < 0.05, "{lat}");
    }

    const NET: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<net version="1.20">
    <location netOffset="-690000.00,-5334000.00" convBoundary="0,0,400,20" origBoundary="11,48,12,49" projParameter="+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs"/>
    <edge id=":j_0" function="internal">
        <lane id=":j_0_0" index="0" speed="13.89" length="0.1" shape="200.00,1.60 200.00,1.60"/>
    </edge>
    <edge id="a" from="n0" to="j" priority="1">
        <lane id="a_0" index="0" speed="13.89" length="200.00" shape="0.00,1.60 200.00,1.60"/>
        <lane id="a_1" index="1" speed="13.89" length="200.00" width="3.50" shape="0.00,4.80 200.00,4.80"/>
        <lane id="a_2" index="2" allow="bus" speed="13.89" length="200.00" shape="0.00,8.00 200.00,8.00"/>
    </edge>
    <edge id="b" from="j" to="n1" priority="1">
        <lane id="b_0" index="0" speed="13.89" length="200.00" disallow="pedestrian bicycle" shape="200.00,1.60 400.00,1.60"/>
    </edge>
    <connection from="a" to="b" fromLane="0" toLane="0" via=":j_0_0" dir="s" state="M"/>
    <connection from="a" to="b" fromLane="1" toLane="0" dir="s" state="M"/>
    <connection from=":j_0" to="b" fromLane="0" toLane="0" dir="s" state="M"/>
</net>
"#;

    #[test]
    fn a_network_s_lanes_become_site_lanes_with_their_successors() {
        let site = net_site(NET.as_bytes()).unwrap_or_else(|e| panic!("{e}"));
        let f = site["features"].as_array().cloned().unwrap_or_default();
        let ids: Vec<&str> = f
            .iter()
            .filter_map(|x| x["properties"]["id"].as_str())
            .collect();
        assert_eq!(
            ids,
            ["a_0", "a_1", "a_2", "b_0"],
            "internal lanes are left out"
        );
        assert_eq!(f[0]["properties"]["next"], serde_json::json!(["b_0"]));
        assert_eq!(f[1]["properties"]["next"], serde_json::json!(["b_0"]));
        assert_eq!(f[2]["properties"]["next"], serde_json::json!([]));
        assert_eq!(f[0]["properties"]["width_m"], serde_json::json!(3.2));
        assert_eq!(f[1]["properties"]["width_m"], serde_json::json!(3.5));
        assert_eq!(f[2]["properties"]["allows"], serde_json::json!(["bus"]));
        let b_allows = f[3]["properties"]["allows"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        assert!(!b_allows.contains(&"pedestrian".into()) && b_allows.contains(&"car".into()));
        assert!(f[0]["properties"].get("allows").is_none());
        // a_0 starts at UTM (690000, 5334001.6): west to east, in the direction of travel
        let c = f[0]["geometry"]["coordinates"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        let (lon0, lon1) = (
            c[0][0].as_f64().unwrap_or(0.0),
            c[1][0].as_f64().unwrap_or(0.0),
        );
        assert!(lon1 > lon0 && (11.0..12.0).contains(&lon0), "{c:?}");
        // the site reads as one
        let text = site.to_string();
        let parsed = crate::runtime::site::Site::parse("net.net.xml", &text);
        assert!(parsed.is_ok(), "{:?}", parsed.err());
    }

    #[test]
    fn bad_networks_say_where_and_what() {
        let no_geo = NET.replace(
            "+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs",
            "!",
        );
        let e = net_site(no_geo.as_bytes())
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not geo-referenced"), "{e}");
        let bad = NET.replace("shape=\"0.00,4.80 200.00,4.80\"", "shape=\"0.00,4.80 x\"");
        let e = net_site(bad.as_bytes())
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("line 9: <lane>: lane `a_1`: `shape`"), "{e}");
        let broken = &NET[..NET.len() / 2];
        let e = net_site(broken.as_bytes())
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("line"), "{e}");
        let tmerc = NET.replace(
            "+proj=utm +zone=32 +ellps=WGS84 +datum=WGS84 +units=m +no_defs",
            "+proj=tmerc +lat_0=48 +lon_0=11",
        );
        let e = net_site(tmerc.as_bytes())
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("line 3: the network's projection"), "{e}");
        assert!(net_location(tmerc.as_bytes()).is_err());
        let e = net_site("<routes/>".as_bytes())
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no <location>"), "{e}");
    }

    #[test]
    fn fcd_steps_become_records_with_true_north_headings() {
        let fcd = r#"<fcd-export>
  <timestep time="0.00">
    <vehicle id="v0" x="11.50000000" y="48.10000000" angle="90.00" type="truck_heavy" speed="10.00" pos="5.10" lane="a_1" posLat="0.40"/>
    <person id="p0" x="11.50010000" y="48.10010000" angle="0.00" speed="1.20" pos="1.00" edge="a"/>
  </timestep>
  <timestep time="0.10">
    <vehicle id="v0" x="11.50001345" y="48.10000000" angle="90.00" type="truck_heavy" speed="10.00" pos="6.10" lane="a_0" posLat="-1.20"/>
  </timestep>
</fcd-export>
"#;
        let loc = net_location(NET.as_bytes()).unwrap_or_else(|e| panic!("{e}"));
        let opts = FcdOptions {
            start_us: 1_768_464_000_000_000,
            lanes: true,
            location: Some(loc),
            geo: Some(true),
        };
        let mut out = Vec::new();
        let st = fcd_records(fcd.as_bytes(), &mut out, &opts).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            st,
            FcdStats {
                records: 3,
                steps: 2
            }
        );
        let text = String::from_utf8(out).unwrap_or_default();
        let recs: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_default())
            .collect();
        assert_eq!(recs[0]["ts"], "2026-01-15T08:00:00Z");
        assert_eq!(recs[2]["ts"], "2026-01-15T08:00:00.100Z");
        assert_eq!(recs[2]["frame"], 1);
        assert_eq!(recs[0]["class"], "truck");
        assert_eq!(recs[1]["class"], "pedestrian");
        assert!(recs[1].get("lane").is_none(), "a person has no lane field");
        assert_eq!(recs[0]["lane_index"], 1);
        assert_eq!(recs[0]["lateral_offset_m"], -0.4);
        let h = recs[0]["heading_deg"].as_f64().unwrap_or(0.0);
        // 11.5° E is 2.5° east of zone 32's meridian: grid north lies ~1.86° east of true north
        assert!((h - 91.86).abs() < 0.01, "{h}");
        for l in text.lines() {
            assert!(crate::record::Record::from_line(l).is_ok(), "{l}");
        }
        // without posLat, --lanes says how to get it
        let no_lat = fcd.replace(" posLat=\"0.40\"", "");
        let e = fcd_records(no_lat.as_bytes(), &mut Vec::new(), &opts)
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("line 3: <vehicle>: `v0` has no `posLat`"),
            "{e}"
        );
        // network coordinates without a location
        let e = fcd_records(
            fcd.as_bytes(),
            &mut Vec::new(),
            &FcdOptions {
                geo: None,
                location: None,
                ..opts.clone()
            },
        )
        .map(|_| ())
        .unwrap_err()
        .to_string();
        assert!(e.contains("--net"), "{e}");
    }
}
