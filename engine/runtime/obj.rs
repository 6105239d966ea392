//! The runtime's view of a context record: [`Obj`], a flat, `Copy` struct whose strings are
//! interned [`Sym`]s, read from one JSON line without building a full
//! [`crate::record::Record`]. This is the hot path of replay and of the peer benchmark, so the
//! parse borrows from the line and allocates nothing for well-formed input.

use std::borrow::Cow;
use std::collections::HashMap;

use serde::Deserialize;

/// An interned string (object id, class, lane, source, string constant of a rule).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Sym(pub u32);

impl Sym {
    /// The missing string (a field the record does not have).
    pub const NONE: Sym = Sym(u32::MAX);
    /// Whether this is [`Sym::NONE`].
    pub fn is_none(self) -> bool {
        self == Sym::NONE
    }
}

/// String interner: every distinct string gets a dense [`Sym`], so per-object state can live in
/// a `Vec` indexed by the object's symbol.
///
/// Object ids come and go: a symbol interned only as an object id ([`Interner::intern_object`])
/// can be released once its object has left ([`Interner::release`]); its number is then given
/// to the next new string, so the tables indexed by symbols stay as large as the objects
/// present, not as the objects ever seen. Every other string (classes, lanes, sources, context
/// labels, rule constants: [`Interner::intern`]) is kept for good.
#[derive(Debug, Clone)]
pub struct Interner {
    map: HashMap<Box<str>, Sym, fxhash::FxBuildHasher>,
    names: Vec<Box<str>>,
    /// Per symbol: kept for good (interned as something else than an object id).
    pinned: Vec<bool>,
    /// Per symbol: the latest record time that named it as an object (`i64::MIN`: none).
    touched: Vec<i64>,
    /// Released symbol numbers, reused last released first.
    free: Vec<u32>,
    /// Symbols that may be released (interned as object ids only), in no particular order.
    objects: Vec<Sym>,
    /// The last object id interned: a parse may hold it in a record not yet evaluated.
    last_object: Sym,
    /// Per object symbol: the object id interned after it last time (records come in the same
    /// object order frame after frame, so this usually names the next one).
    succ: Vec<Sym>,
    recent: [(Sym, u8); 4],
    next_recent: usize,
    /// The last time string parsed and its value: the records of one frame share it, so a
    /// byte comparison replaces a parse.
    last_ts: ([u8; 40], u8, i64),
    /// The record scanner's memory of the key order (`scan.rs`): per key, the key that
    /// followed it in the last line that had it. A hint for speed only: whatever it says,
    /// the scan reads the same record.
    pub(crate) key_next: [u8; 32],
}

impl Default for Interner {
    fn default() -> Self {
        Interner {
            map: HashMap::default(),
            names: Vec::new(),
            pinned: Vec::new(),
            touched: Vec::new(),
            free: Vec::new(),
            objects: Vec::new(),
            last_object: Sym::NONE,
            succ: Vec::new(),
            recent: [(Sym::NONE, u8::MAX); 4],
            next_recent: 0,
            last_ts: ([0; 40], u8::MAX, 0),
            key_next: [0; 32],
        }
    }
}

impl Interner {
    /// Microseconds since the epoch of an RFC 3339 time ([`parse_ts_us`]), remembering the
    /// last string parsed.
    pub fn ts_us(&mut self, s: &str) -> Option<i64> {
        let (buf, len, v) = &mut self.last_ts;
        if *len as usize == s.len() && buf.get(..s.len()) == Some(s.as_bytes()) {
            return Some(*v);
        }
        let t = parse_ts_us(s)?;
        if let Some(dst) = buf.get_mut(..s.len()) {
            dst.copy_from_slice(s.as_bytes());
            *len = s.len() as u8;
            *v = t;
        }
        Some(t)
    }

    /// The symbol of `s`, adding it when new; it is kept for good.
    pub fn intern(&mut self, s: &str) -> Sym {
        let sym = self.lookup_or_add(s, false);
        if let Some(p) = self.pinned.get_mut(sym.0 as usize) {
            *p = true;
        }
        sym
    }

    /// The symbol of the object id `s`, adding it when new. Unless `s` is also interned as
    /// something else, the symbol may be released once the object has left.
    pub fn intern_object(&mut self, s: &str) -> Sym {
        let prev = self.last_object.0 as usize;
        if let Some(&p) = self.succ.get(prev) {
            if !s.is_empty() && self.names.get(p.0 as usize).is_some_and(|n| &**n == s) {
                self.last_object = p;
                return p;
            }
        }
        let sym = self.lookup_or_add(s, true);
        if let Some(x) = self.succ.get_mut(prev) {
            *x = sym;
        }
        self.last_object = sym;
        sym
    }

    /// Notes that a record at `ts_us` named `sym` as its object (a symbol touched at or after
    /// a release's cut-off is not released).
    #[inline]
    pub fn touch(&mut self, sym: Sym, ts_us: i64) {
        if let Some(t) = self.touched.get_mut(sym.0 as usize) {
            *t = (*t).max(ts_us);
        }
    }

    #[inline]
    fn lookup_or_add(&mut self, s: &str, object: bool) -> Sym {
        // Lanes and classes repeat record after record: a few recent strings first.
        if !object {
            for &(sym, len) in &self.recent {
                if len as usize == s.len()
                    && self.names.get(sym.0 as usize).is_some_and(|n| &**n == s)
                {
                    return sym;
                }
            }
        }
        if let Some(&sym) = self.map.get(s) {
            if s.len() <= 16 && !object {
                self.recent[self.next_recent] = (sym, s.len() as u8);
                self.next_recent = (self.next_recent + 1) % self.recent.len();
            }
            return sym;
        }
        let sym = match self.free.pop() {
            Some(i) => {
                let i = i as usize;
                self.names[i] = s.into();
                self.pinned[i] = false;
                self.touched[i] = i64::MIN;
                self.succ[i] = Sym::NONE;
                Sym(i as u32)
            }
            None => {
                self.names.push(s.into());
                self.pinned.push(false);
                self.touched.push(i64::MIN);
                self.succ.push(Sym::NONE);
                Sym(self.names.len() as u32 - 1)
            }
        };
        if object {
            self.objects.push(sym);
        }
        self.map.insert(s.into(), sym);
        sym
    }

    /// Releases the object symbols not named by any record at or after `cutoff_us` for which
    /// `unused` says nothing holds them any more (never a symbol kept for good, nor the last
    /// object id interned). Calls `released` with each one released; their numbers are reused
    /// by the next new strings. Deterministic: the same calls give the same symbols.
    pub fn release_unused(
        &mut self,
        cutoff_us: i64,
        mut unused: impl FnMut(Sym) -> bool,
        mut released: impl FnMut(Sym),
    ) {
        let mut i = 0;
        while i < self.objects.len() {
            let sym = self.objects[i];
            let k = sym.0 as usize;
            if self.pinned.get(k).copied().unwrap_or(true) {
                self.objects.swap_remove(i);
                continue;
            }
            let idle = self.touched.get(k).is_some_and(|&t| t < cutoff_us);
            if !idle || sym == self.last_object || !unused(sym) {
                i += 1;
                continue;
            }
            self.objects.swap_remove(i);
            let name = std::mem::take(&mut self.names[k]);
            self.map.remove(&name);
            self.touched[k] = i64::MIN;
            for r in &mut self.recent {
                if r.0 == sym {
                    *r = (Sym::NONE, u8::MAX);
                }
            }
            self.free.push(sym.0);
            released(sym);
        }
    }

    /// Object symbols held now (interned as object ids only and not released).
    pub fn object_count(&self) -> usize {
        self.objects.len()
    }

    /// Approximate heap bytes held (names, the map, the per-symbol tables).
    pub fn heap_bytes(&self) -> usize {
        let names: usize = self.names.iter().map(|n| n.len()).sum();
        2 * names
            + self.map.capacity() * (std::mem::size_of::<(Box<str>, Sym)>() + 1)
            + self.names.capacity() * std::mem::size_of::<Box<str>>()
            + self.pinned.capacity()
            + self.touched.capacity() * 8
            + self.succ.capacity() * 4
            + (self.free.capacity() + self.objects.capacity()) * 4
    }

    /// The symbol of `s` if it was interned.
    pub fn get(&self, s: &str) -> Option<Sym> {
        self.map.get(s).copied()
    }
    /// The text of `sym` (`""` for [`Sym::NONE`] and released symbols).
    pub fn name(&self, sym: Sym) -> &str {
        self.names.get(sym.0 as usize).map(|b| &**b).unwrap_or("")
    }
    /// Number of symbol numbers in use or free for reuse (the size of tables indexed by them).
    pub fn len(&self) -> usize {
        self.names.len()
    }
    /// Whether nothing was interned yet.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }
}

/// Most per-modality confidences (`u`) a rule can see; longer lists keep their first values.
pub const MAX_U: usize = 8;

/// One object observation as the runtime evaluates it. Missing numeric fields are `NaN`
/// (every comparison with them is false), missing strings [`Sym::NONE`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obj {
    /// Event time, microseconds since the Unix epoch (UTC).
    pub ts_us: i64,
    /// Frame number, `i64::MIN` when absent.
    pub frame: i64,
    /// Object id.
    pub object: Sym,
    /// Class.
    pub class: Sym,
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Detection score.
    pub score: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Heading, degrees clockwise from north.
    pub heading_deg: f64,
    /// Lane id.
    pub lane: Sym,
    /// Lane index.
    pub lane_index: f64,
    /// Lateral offset from the lane centre, metres (+ right).
    pub lateral_offset_m: f64,
    /// Object temperature, °C.
    pub temp_c: f64,
    /// Per-modality confidences (first `u_len` valid).
    pub u: [f64; MAX_U],
    /// Number of valid entries of `u`.
    pub u_len: u8,
    /// Bounding box, `NaN` when absent.
    pub bbox: [f64; 4],
    /// Source sensor or unit.
    pub source: Sym,
}

impl Obj {
    /// An observation with only the required fields set.
    pub fn new(ts_us: i64, object: Sym, class: Sym, lat: f64, lon: f64) -> Obj {
        Obj {
            ts_us,
            frame: i64::MIN,
            object,
            class,
            lat,
            lon,
            score: f64::NAN,
            speed_mps: f64::NAN,
            heading_deg: f64::NAN,
            lane: Sym::NONE,
            lane_index: f64::NAN,
            lateral_offset_m: f64::NAN,
            temp_c: f64::NAN,
            u: [f64::NAN; MAX_U],
            u_len: 0,
            bbox: [f64::NAN; 4],
            source: Sym::NONE,
        }
    }
}

/// The frame context (weather, light, road, ambient temperature) carried by a frame's records
/// as extra fields, or given by a test frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameContext {
    /// Weather label.
    pub weather: Sym,
    /// Its confidence.
    pub weather_confidence: f64,
    /// Light label.
    pub light: Sym,
    /// Its confidence.
    pub light_confidence: f64,
    /// Road type label.
    pub road: Sym,
    /// Its confidence.
    pub road_confidence: f64,
    /// Ambient temperature from the thermal sensor, °C.
    pub thermal_ambient_c: f64,
}

impl Default for FrameContext {
    fn default() -> Self {
        FrameContext {
            weather: Sym::NONE,
            weather_confidence: f64::NAN,
            light: Sym::NONE,
            light_confidence: f64::NAN,
            road: Sym::NONE,
            road_confidence: f64::NAN,
            thermal_ambient_c: f64::NAN,
        }
    }
}

/// Why a line could not be read as an observation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ObjError {
    /// Not JSON, or a field of the wrong JSON type.
    #[error("{0}")]
    Json(String),
    /// `ts` is not RFC 3339.
    #[error("field `ts` is `{0}`, expected an RFC 3339 time such as `2026-01-15T08:00:00.100Z`")]
    Time(String),
    /// A value outside its range.
    #[error("field `{0}` is {1}, expected {2}")]
    Range(&'static str, String, &'static str),
    /// An empty id.
    #[error("field `{0}` must be a non-empty string")]
    Empty(&'static str),
}

/// `u` without a heap allocation: up to [`MAX_U`] values kept, the rest read and dropped.
struct USlots([f64; MAX_U], u8);

impl<'de> Deserialize<'de> for USlots {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = USlots;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a list of numbers")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<USlots, A::Error> {
                let mut out = USlots([f64::NAN; MAX_U], 0);
                while let Some(v) = seq.next_element::<f64>()? {
                    if (out.1 as usize) < MAX_U {
                        out.0[out.1 as usize] = v;
                        out.1 += 1;
                    }
                }
                Ok(out)
            }
        }
        d.deserialize_seq(V)
    }
}

fn json_err(e: serde_json::Error, line: &str) -> ObjError {
    ObjError::Json(crate::record::json_message(&e, line))
}

/// Parses one JSON line into an observation, interning its strings; the frame context fields
/// it carries (if any) are written into `ctx`.
pub fn parse_obj(line: &str, syms: &mut Interner, ctx: &mut FrameContext) -> Result<Obj, ObjError> {
    parse_obj_with(line, syms, ctx, &Projection::ALL)
}

/// Which optional fields a parse converts; the others are skipped without converting them
/// (they are still checked to be well-formed JSON). Required fields are always read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Projection {
    /// `score`.
    pub score: bool,
    /// `speed_mps`.
    pub speed: bool,
    /// `heading_deg`.
    pub heading: bool,
    /// `lane`.
    pub lane: bool,
    /// `lane_index`.
    pub lane_index: bool,
    /// `lateral_offset_m`.
    pub lateral: bool,
    /// `temp_c`.
    pub temp: bool,
    /// `u`.
    pub u: bool,
    /// `bbox`.
    pub bbox: bool,
    /// `source`.
    pub source: bool,
    /// The context fields.
    pub ctx: bool,
    /// Intern `object` and `class` (otherwise only checked to be non-empty strings).
    pub ids: bool,
}

impl Projection {
    /// Every field.
    pub const ALL: Projection = Projection {
        score: true,
        speed: true,
        heading: true,
        lane: true,
        lane_index: true,
        lateral: true,
        temp: true,
        u: true,
        bbox: true,
        source: true,
        ctx: true,
        ids: true,
    };
}

impl Default for Projection {
    fn default() -> Self {
        Projection::ALL
    }
}

/// A string borrowed from the line when it has no escapes.
struct BStr<'a>(Cow<'a, str>);

impl<'de> Deserialize<'de> for BStr<'de> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = BStr<'de>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a string")
            }
            fn visit_borrowed_str<E>(self, v: &'de str) -> Result<BStr<'de>, E> {
                Ok(BStr(Cow::Borrowed(v)))
            }
            fn visit_str<E>(self, v: &str) -> Result<BStr<'de>, E> {
                Ok(BStr(Cow::Owned(v.to_string())))
            }
        }
        d.deserialize_str(V)
    }
}

#[derive(Clone, Copy)]
enum F {
    Ts,
    Frame,
    Object,
    Class,
    Lat,
    Lon,
    Score,
    Speed,
    Heading,
    Lane,
    LaneIndex,
    Lateral,
    Temp,
    U,
    Bbox,
    Source,
    Weather,
    WeatherC,
    Light,
    LightC,
    Road,
    RoadC,
    Thermal,
    Other,
}

impl<'de> Deserialize<'de> for F {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = F;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a field name")
            }
            fn visit_str<E>(self, v: &str) -> Result<F, E> {
                Ok(match v {
                    "ts" => F::Ts,
                    "frame" => F::Frame,
                    "object" => F::Object,
                    "class" => F::Class,
                    "lat" => F::Lat,
                    "lon" => F::Lon,
                    "score" => F::Score,
                    "speed_mps" => F::Speed,
                    "heading_deg" => F::Heading,
                    "lane" => F::Lane,
                    "lane_index" => F::LaneIndex,
                    "lateral_offset_m" => F::Lateral,
                    "temp_c" => F::Temp,
                    "u" => F::U,
                    "bbox" => F::Bbox,
                    "source" => F::Source,
                    "weather" => F::Weather,
                    "weather_confidence" => F::WeatherC,
                    "light" => F::Light,
                    "light_confidence" => F::LightC,
                    "road" => F::Road,
                    "road_confidence" => F::RoadC,
                    "thermal_ambient_c" => F::Thermal,
                    _ => F::Other,
                })
            }
        }
        d.deserialize_identifier(V)
    }
}

struct Seed<'p, 's, 'c> {
    proj: &'p Projection,
    syms: &'s mut Interner,
    ctx: &'c mut FrameContext,
}

impl<'de> serde::de::DeserializeSeed<'de> for Seed<'_, '_, '_> {
    type Value = Obj;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Obj, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> serde::de::Visitor<'de> for Seed<'_, '_, '_> {
    type Value = Obj;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a context record (a JSON object)")
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut m: A) -> Result<Obj, A::Error> {
        use serde::de::{Error, IgnoredAny};
        let p = *self.proj;
        let mut o = Obj::new(0, Sym::NONE, Sym::NONE, f64::NAN, f64::NAN);
        let (mut ts, mut obj, mut class, mut lat, mut lon) = (None, false, false, false, false);
        let opt = |v: Option<f64>| v.unwrap_or(f64::NAN);
        let ctx = self.ctx;
        let syms = self.syms;
        while let Some(k) = m.next_key::<F>()? {
            match k {
                F::Ts => {
                    let s: BStr<'de> = m.next_value()?;
                    ts = Some(
                        syms.ts_us(&s.0)
                            .ok_or_else(|| A::Error::custom(ObjError::Time(s.0.to_string())))?,
                    );
                }
                F::Frame => o.frame = m.next_value::<Option<i64>>()?.unwrap_or(i64::MIN),
                F::Object | F::Class => {
                    let s: BStr<'de> = m.next_value()?;
                    let which = if matches!(k, F::Object) {
                        "object"
                    } else {
                        "class"
                    };
                    if s.0.is_empty() {
                        return Err(A::Error::custom(ObjError::Empty(which)));
                    }
                    let sym = match (p.ids, k) {
                        (false, _) => Sym(0),
                        (true, F::Object) => syms.intern_object(&s.0),
                        (true, _) => syms.intern(&s.0),
                    };
                    if matches!(k, F::Object) {
                        o.object = sym;
                        obj = true;
                    } else {
                        o.class = sym;
                        class = true;
                    }
                }
                F::Lat => {
                    o.lat = m.next_value()?;
                    lat = true;
                }
                F::Lon => {
                    o.lon = m.next_value()?;
                    lon = true;
                }
                F::Score if p.score => o.score = opt(m.next_value()?),
                F::Speed if p.speed => o.speed_mps = opt(m.next_value()?),
                F::Heading if p.heading => o.heading_deg = opt(m.next_value()?),
                F::LaneIndex if p.lane_index => o.lane_index = opt(m.next_value()?),
                F::Lateral if p.lateral => o.lateral_offset_m = opt(m.next_value()?),
                F::Temp if p.temp => o.temp_c = opt(m.next_value()?),
                F::Lane | F::Source
                    if (matches!(k, F::Lane) && p.lane) || (matches!(k, F::Source) && p.source) =>
                {
                    if let Some(s) = m.next_value::<Option<BStr<'de>>>()? {
                        let sym = syms.intern(&s.0);
                        if matches!(k, F::Lane) {
                            o.lane = sym
                        } else {
                            o.source = sym
                        }
                    }
                }
                F::U if p.u => {
                    if let Some(u) = m.next_value::<Option<USlots>>()? {
                        o.u = u.0;
                        o.u_len = u.1;
                    }
                }
                F::Bbox if p.bbox => {
                    if let Some(b) = m.next_value::<Option<[f64; 4]>>()? {
                        o.bbox = b;
                    }
                }
                F::Weather | F::Light | F::Road if p.ctx => {
                    if let Some(s) = m.next_value::<Option<BStr<'de>>>()? {
                        let sym = syms.intern(&s.0);
                        match k {
                            F::Weather => ctx.weather = sym,
                            F::Light => ctx.light = sym,
                            _ => ctx.road = sym,
                        }
                    }
                }
                F::WeatherC | F::LightC | F::RoadC | F::Thermal if p.ctx => {
                    if let Some(v) = m.next_value::<Option<f64>>()? {
                        match k {
                            F::WeatherC => ctx.weather_confidence = v,
                            F::LightC => ctx.light_confidence = v,
                            F::RoadC => ctx.road_confidence = v,
                            _ => ctx.thermal_ambient_c = v,
                        }
                    }
                }
                _ => {
                    m.next_value::<IgnoredAny>()?;
                }
            }
        }
        let Some(ts) = ts else {
            return Err(A::Error::missing_field("ts"));
        };
        if !obj {
            return Err(A::Error::missing_field("object"));
        }
        if !class {
            return Err(A::Error::missing_field("class"));
        }
        if !lat {
            return Err(A::Error::missing_field("lat"));
        }
        if !lon {
            return Err(A::Error::missing_field("lon"));
        }
        o.ts_us = ts;
        if p.ids {
            syms.touch(o.object, ts);
        }
        Ok(o)
    }
}

/// The full parse (serde_json): every line the fast scanner leaves, and the messages of every
/// malformed line.
pub(crate) fn parse_serde(
    line: &str,
    syms: &mut Interner,
    ctx: &mut FrameContext,
    proj: &Projection,
) -> Result<Obj, ObjError> {
    use serde::de::DeserializeSeed;
    let mut de = serde_json::Deserializer::from_str(line);
    let o = Seed { proj, syms, ctx }
        .deserialize(&mut de)
        .map_err(|e| json_err(e, line))?;
    de.end().map_err(|e| json_err(e, line))?;
    Ok(o)
}

/// [`parse_obj`] converting only the fields of `proj`.
pub fn parse_obj_with(
    line: &str,
    syms: &mut Interner,
    ctx: &mut FrameContext,
    proj: &Projection,
) -> Result<Obj, ObjError> {
    let o = match super::scan::scan(line, syms, ctx, proj) {
        Some(o) => o,
        None => parse_serde(line, syms, ctx, proj)?,
    };
    if !(o.lat.is_finite() && (-90.0..=90.0).contains(&o.lat)) {
        return Err(ObjError::Range(
            "lat",
            o.lat.to_string(),
            "a latitude in -90..90 degrees",
        ));
    }
    if !(o.lon.is_finite() && (-180.0..=180.0).contains(&o.lon)) {
        return Err(ObjError::Range(
            "lon",
            o.lon.to_string(),
            "a longitude in -180..180 degrees",
        ));
    }
    Ok(o)
}

/// Microseconds since the Unix epoch of an RFC 3339 time. A fast path reads the common
/// `YYYY-MM-DDTHH:MM:SS[.f...](Z|±HH:MM)` form; anything else goes through chrono.
pub fn parse_ts_us(s: &str) -> Option<i64> {
    fast_ts(s.as_bytes()).or_else(|| {
        chrono::DateTime::parse_from_rfc3339(s)
            .ok()
            .map(|t| t.timestamp_micros())
    })
}

fn fast_ts(b: &[u8]) -> Option<i64> {
    if b.len() < 20
        || b[4] != b'-'
        || b[7] != b'-'
        || b[10] != b'T'
        || b[13] != b':'
        || b[16] != b':'
    {
        return None;
    }
    let d = |i: usize| -> Option<i64> {
        let c = *b.get(i)?;
        c.is_ascii_digit().then(|| (c - b'0') as i64)
    };
    let n2 = |i: usize| Some(d(i)? * 10 + d(i + 1)?);
    let year = n2(0)? * 100 + n2(2)?;
    let (month, day, hour, min, sec) = (n2(5)?, n2(8)?, n2(11)?, n2(14)?, n2(17)?);
    if !(1..=12).contains(&month) || !(1..=31).contains(&day) || hour > 23 || min > 59 || sec > 59 {
        return None;
    }
    let mut i = 19;
    let mut micros = 0i64;
    if b.get(i) == Some(&b'.') {
        i += 1;
        let start = i;
        let mut scale = 100_000i64;
        while let Some(c) = b.get(i).filter(|c| c.is_ascii_digit()) {
            micros += (*c - b'0') as i64 * scale;
            scale /= 10;
            i += 1;
        }
        if i == start {
            return None;
        }
    }
    let offset_s = match b.get(i)? {
        b'Z' if i + 1 == b.len() => 0,
        s @ (b'+' | b'-') if i + 6 == b.len() && b[i + 3] == b':' => {
            let (oh, om) = (n2(i + 1)?, n2(i + 4)?);
            if oh > 23 || om > 59 {
                return None;
            }
            let v = oh * 3600 + om * 60;
            if *s == b'+' {
                v
            } else {
                -v
            }
        }
        _ => return None,
    };
    if day > days_in_month(year, month) {
        return None;
    }
    let days = days_from_civil(year, month, day);
    let secs = days * 86_400 + hour * 3600 + min * 60 + sec - offset_s;
    Some(secs * 1_000_000 + micros)
}

fn days_in_month(y: i64, m: i64) -> i64 {
    match m {
        2 if (y % 4 == 0 && y % 100 != 0) || y % 400 == 0 => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    }
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// RFC 3339 text (UTC, `Z`, microseconds only when needed) of a time in microseconds.
pub fn format_ts(ts_us: i64) -> String {
    match chrono::DateTime::from_timestamp_micros(ts_us) {
        Some(t) => t.to_rfc3339_opts(chrono::SecondsFormat::AutoSi, true),
        None => ts_us.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_time_parse_agrees_with_chrono() {
        let cases = [
            "2026-01-15T08:00:00.100Z",
            "2026-01-15T08:00:00Z",
            "2024-02-29T23:59:59.999999Z",
            "1969-12-31T23:59:59.5Z",
            "2026-01-15T09:00:00+01:00",
            "2026-01-15T03:30:00.25-04:30",
            "2000-03-01T00:00:00.123456789Z",
        ];
        for c in cases {
            let want = chrono::DateTime::parse_from_rfc3339(c)
                .unwrap()
                .timestamp_micros();
            assert_eq!(fast_ts(c.as_bytes()), Some(want), "{c}");
        }
        assert_eq!(fast_ts(b"2026-02-30T00:00:00Z"), None);
        assert_eq!(parse_ts_us("2026-02-30T00:00:00Z"), None);
        assert_eq!(parse_ts_us("yesterday"), None);
        // Lowercase `t` / `z` are valid RFC 3339: the chrono fallback reads them.
        assert_eq!(
            parse_ts_us("2026-01-15t08:00:00z"),
            parse_ts_us("2026-01-15T08:00:00Z")
        );
    }

    #[test]
    fn object_ids_are_released_and_their_numbers_reused() {
        let mut syms = Interner::default();
        let lane = syms.intern("L1");
        let a = syms.intern_object("a");
        let both = syms.intern_object("L2");
        syms.intern("L2"); // also a lane: kept for good
        let b = syms.intern_object("b");
        syms.touch(a, 10);
        syms.touch(b, 10);
        let mut gone = Vec::new();
        // `a` is idle before 20 and unused; `b` is the last object interned (a parse may hold
        // it); `L2` is pinned; `L1` never was an object.
        syms.release_unused(20, |_| true, |s| gone.push(s));
        assert_eq!(gone, vec![a]);
        assert_eq!(syms.get("a"), None);
        assert_eq!(syms.name(a), "");
        assert_eq!(syms.get("L2"), Some(both));
        assert_eq!(syms.get("L1"), Some(lane));
        // The next new string takes a's number; `b` goes once something else was interned.
        let c = syms.intern_object("c");
        assert_eq!(c, a);
        assert_eq!(syms.name(c), "c");
        syms.touch(c, 30);
        gone.clear();
        syms.release_unused(20, |_| true, |s| gone.push(s));
        assert_eq!(gone, vec![b], "c was touched after the cut-off");
        gone.clear();
        syms.release_unused(40, |s| s != c, |s| gone.push(s));
        assert!(gone.is_empty(), "c is the last object and still in use");
        assert_eq!(syms.object_count(), 1);
    }

    #[test]
    fn parses_the_workload_line_and_interns() {
        let line = r#"{"ts":"2026-01-15T08:00:00.100Z","frame":1,"object":"obj-00007","class":"car","score":0.91,"lat":40.7501234,"lon":-73.9833456,"speed_mps":12.3,"heading_deg":29.4,"lane":"L1","lane_index":1,"lateral_offset_m":-0.31,"temp_c":21.4,"u":[0.71,0.66,0.93,0.58],"vendor":{"x":1}}"#;
        let mut syms = Interner::default();
        let mut ctx = FrameContext::default();
        let o = parse_obj(line, &mut syms, &mut ctx).unwrap();
        assert_eq!(o.ts_us, 1_768_464_000_100_000);
        assert_eq!(syms.name(o.object), "obj-00007");
        assert_eq!(syms.name(o.lane), "L1");
        assert_eq!(o.u_len, 4);
        assert_eq!(o.u[2], 0.93);
        assert!(o.bbox[0].is_nan());
        let e = parse_obj(
            r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":91,"lon":0}"#,
            &mut syms,
            &mut ctx,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "field `lat` is 91, expected a latitude in -90..90 degrees"
        );
        let e = parse_obj(
            r#"{"ts":"2026-01-15T08:00:00Z","object":"a","class":"car","lat":1}"#,
            &mut syms,
            &mut ctx,
        )
        .unwrap_err();
        assert!(e.to_string().contains("missing field `lon`"), "{e}");
    }
}
