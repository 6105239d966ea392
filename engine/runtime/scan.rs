//! A borrowed, field-selective scanner for the common shape of a context record: one JSON
//! object per line, strings without escapes, numbers without exponents. It converts only the
//! fields of the [`Projection`], validates the JSON syntax of everything else without
//! converting it, and reproduces serde_json's number conversion bit for bit.
//!
//! It never decides that a line is bad: whatever it does not handle, or finds malformed, it
//! leaves to the serde_json parse of [`super::obj`] (`None`), which then accepts the line or
//! reports it with exactly the message it always did. It has no side effect before it
//! succeeds (strings are interned at the end, in the order of their keys, as the serde path
//! interns them), so a fallback sees the interner and the frame context untouched.
//!
//! [`scan_checked`] adds the store's record check (`crate::record::KeyFields`) to the same
//! pass, for the readers that keep the records for the store: one scan of the line instead
//! of the check's and then the scanner's.

use super::obj::{FrameContext, Interner, Obj, Projection, Sym, MAX_U};
use crate::record::KeyFields;

/// 10^k for k in 0..=19, exactly (the values of serde_json's table of powers of ten).
const POW10: [f64; 20] = {
    let mut t = [1.0f64; 20];
    let mut k = 1;
    let mut p: u64 = 1;
    while k < 20 {
        p *= 10;
        t[k] = p as f64;
        k += 1;
    }
    t
};

/// A cursor over one JSON text (also the store's record check: `crate::record`).
pub(crate) struct Cur<'a> {
    s: &'a str,
    b: &'a [u8],
    pub(crate) i: usize,
}

impl<'a> Cur<'a> {
    /// A cursor at the start of `s`.
    pub(crate) fn new(s: &'a str) -> Cur<'a> {
        Cur {
            s,
            b: s.as_bytes(),
            i: 0,
        }
    }

    /// Whether the whole text was consumed.
    pub(crate) fn at_end(&self) -> bool {
        self.i == self.b.len()
    }

    #[inline]
    pub(crate) fn ws(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.b.get(self.i) {
            self.i += 1;
        }
    }

    #[inline]
    pub(crate) fn peek(&self) -> Option<u8> {
        self.b.get(self.i).copied()
    }

    #[inline]
    pub(crate) fn eat(&mut self, c: u8) -> Option<()> {
        (self.peek()? == c).then(|| self.i += 1)
    }

    /// `null`, if it comes next.
    #[inline]
    pub(crate) fn null(&mut self) -> bool {
        if self.b.get(self.i..self.i + 4) == Some(b"null") {
            self.i += 4;
            true
        } else {
            false
        }
    }

    /// A string without escapes or control characters, borrowed.
    #[inline]
    pub(crate) fn str(&mut self) -> Option<&'a str> {
        self.eat(b'"')?;
        let start = self.i;
        loop {
            match *self.b.get(self.i)? {
                b'"' => break,
                b'\\' | 0..=0x1f => return None,
                _ => self.i += 1,
            }
        }
        // Both ends are ASCII quotes, so on char boundaries.
        let s = self.s.get(start..self.i)?;
        self.i += 1;
        Some(s)
    }

    /// Digits as an integer: (value, number of digits), at most 18 digits.
    #[inline]
    fn digits(&mut self, mut acc: u64, max: usize) -> Option<(u64, usize)> {
        let mut n = 0;
        while let Some(c @ b'0'..=b'9') = self.peek() {
            n += 1;
            if n > max {
                return None;
            }
            acc = acc * 10 + (c - b'0') as u64;
            self.i += 1;
        }
        Some((acc, n))
    }

    /// The start of a JSON number: an optional minus sign (consumed) and the first digit
    /// (not consumed); `None` when no digit follows.
    #[inline]
    fn sign_and_first_digit(&mut self) -> Option<(bool, u8)> {
        let neg = self.peek()? == b'-';
        if neg {
            self.i += 1;
        }
        let first = self.peek()?;
        first.is_ascii_digit().then_some((neg, first))
    }

    /// A JSON number as serde_json (without `float_roundtrip`) converts it to `f64`: the
    /// significand as `f64`, multiplied or divided by the power of ten. Exponents, more than
    /// 18 digits and `-0` integers are left to serde_json.
    #[inline]
    pub(crate) fn num(&mut self) -> Option<f64> {
        let (neg, first) = self.sign_and_first_digit()?;
        let (int, n_int) = self.digits(0, 18)?;
        if first == b'0' && n_int > 1 {
            return None;
        }
        let (sig, exp) = if self.peek() == Some(b'.') {
            self.i += 1;
            let (sig, n_frac) = self.digits(int, 18 - n_int)?;
            if n_frac == 0 {
                return None;
            }
            (sig, n_frac)
        } else {
            if neg && int == 0 {
                return None;
            }
            (int, 0)
        };
        if matches!(self.peek(), Some(b'e' | b'E')) {
            return None;
        }
        let f = sig as f64 / POW10[exp];
        Some(if neg { -f } else { f })
    }

    /// An integer (`frame`), as serde_json reads it into an `i64`.
    #[inline]
    pub(crate) fn int(&mut self) -> Option<i64> {
        let (neg, first) = self.sign_and_first_digit()?;
        let (v, n) = self.digits(0, 18)?;
        // serde_json reads `-0` as a float, which an `i64` refuses
        if (first == b'0' && n > 1)
            || (neg && v == 0)
            || matches!(self.peek(), Some(b'.' | b'e' | b'E'))
        {
            return None;
        }
        Some(if neg { -(v as i64) } else { v as i64 })
    }

    /// Checks one JSON value of any kind without converting it.
    pub(crate) fn skip(&mut self, depth: u32) -> Option<()> {
        if depth > 64 {
            return None;
        }
        match self.peek()? {
            b'"' => self.str().map(drop),
            b'{' => {
                self.i += 1;
                self.ws();
                if self.eat(b'}').is_some() {
                    return Some(());
                }
                loop {
                    self.ws();
                    self.str()?;
                    self.ws();
                    self.eat(b':')?;
                    self.ws();
                    self.skip(depth + 1)?;
                    self.ws();
                    match self.peek()? {
                        b',' => self.i += 1,
                        b'}' => {
                            self.i += 1;
                            return Some(());
                        }
                        _ => return None,
                    }
                }
            }
            b'[' => {
                self.i += 1;
                self.ws();
                if self.eat(b']').is_some() {
                    return Some(());
                }
                loop {
                    self.ws();
                    self.skip(depth + 1)?;
                    self.ws();
                    match self.peek()? {
                        b',' => self.i += 1,
                        b']' => {
                            self.i += 1;
                            return Some(());
                        }
                        _ => return None,
                    }
                }
            }
            b't' => self.word(b"true"),
            b'f' => self.word(b"false"),
            b'n' => self.word(b"null"),
            _ => self.skip_num(),
        }
    }

    fn word(&mut self, w: &[u8]) -> Option<()> {
        (self.b.get(self.i..self.i + w.len())? == w).then(|| self.i += w.len())
    }

    /// The JSON number grammar: `-? (0 | [1-9][0-9]*) (. [0-9]+)? ([eE] [+-]? [0-9]+)?`.
    fn skip_num(&mut self) -> Option<()> {
        let _ = self.eat(b'-');
        let run = |c: &mut Cur<'_>| {
            let s = c.i;
            while c.peek().is_some_and(|x| x.is_ascii_digit()) {
                c.i += 1;
            }
            c.i - s
        };
        let first = self.peek()?;
        let n = run(self);
        if n == 0 || (first == b'0' && n > 1) {
            return None;
        }
        if self.eat(b'.').is_some() && run(self) == 0 {
            return None;
        }
        if matches!(self.peek(), Some(b'e' | b'E')) {
            self.i += 1;
            if matches!(self.peek(), Some(b'+' | b'-')) {
                self.i += 1;
            }
            if run(self) == 0 {
                return None;
            }
        }
        Some(())
    }

    /// `null` (None) or a number.
    #[inline]
    pub(crate) fn opt_num(&mut self) -> Option<Option<f64>> {
        if self.null() {
            Some(None)
        } else {
            self.num().map(Some)
        }
    }
}

/// The keys the scanner converts or checks, by their bit (0: any other key).
const KEY_NAMES: [&str; 24] = [
    "",
    "ts",
    "frame",
    "object",
    "class",
    "lat",
    "lon",
    "score",
    "speed_mps",
    "heading_deg",
    "lane",
    "lane_index",
    "lateral_offset_m",
    "temp_c",
    "u",
    "bbox",
    "source",
    "weather",
    "weather_confidence",
    "light",
    "light_confidence",
    "road",
    "road_confidence",
    "thermal_ambient_c",
];

/// The slot of [`Interner::key_next`] for what follows a key the scanner does not know.
const UNKNOWN_KEY: usize = 24;

/// The bit of a key (0: not one of [`KEY_NAMES`]).
#[inline]
fn key_bit(key: &str) -> u32 {
    match key {
        "ts" => 1,
        "frame" => 2,
        "object" => 3,
        "class" => 4,
        "lat" => 5,
        "lon" => 6,
        "score" => 7,
        "speed_mps" => 8,
        "heading_deg" => 9,
        "lane" => 10,
        "lane_index" => 11,
        "lateral_offset_m" => 12,
        "temp_c" => 13,
        "u" => 14,
        "bbox" => 15,
        "source" => 16,
        "weather" => 17,
        "weather_confidence" => 18,
        "light" => 19,
        "light_confidence" => 20,
        "road" => 21,
        "road_confidence" => 22,
        "thermal_ambient_c" => 23,
        _ => 0,
    }
}

/// A key as it appears in a compact line, `"key":`, as three masked little-endian words
/// (at most 24 bytes) and its length (0: no pattern).
#[derive(Clone, Copy)]
struct KeyPat {
    w: [u64; 3],
    m: [u64; 3],
    len: usize,
}

/// [`KeyPat`] of every bit of [`KEY_NAMES`] (none for bit 0 and beyond).
const KEY_PATS: [KeyPat; 32] = {
    let mut t = [KeyPat {
        w: [0; 3],
        m: [0; 3],
        len: 0,
    }; 32];
    let mut k = 1;
    while k < KEY_NAMES.len() {
        let name = KEY_NAMES[k].as_bytes();
        let len = name.len() + 3;
        let mut j = 0;
        while j < len {
            let c = if j == 0 || j == len - 2 {
                b'"'
            } else if j == len - 1 {
                b':'
            } else {
                name[j - 1]
            };
            t[k].w[j / 8] |= (c as u64) << (8 * (j % 8));
            t[k].m[j / 8] |= 0xff << (8 * (j % 8));
            j += 1;
        }
        t[k].len = len;
        k += 1;
    }
    t
};

/// The length of key `bit`'s `"key":` when `b` holds exactly that at `i` (and at least 24
/// bytes from `i` on); `None` otherwise.
#[inline]
fn key_at(b: &[u8], i: usize, bit: usize) -> Option<usize> {
    let k = KEY_PATS.get(bit)?;
    let w = b.get(i..)?.first_chunk::<24>()?;
    let word = |j: usize| {
        let mut a = [0u8; 8];
        a.copy_from_slice(&w[8 * j..8 * j + 8]);
        u64::from_le_bytes(a)
    };
    let diff = ((word(0) ^ k.w[0]) & k.m[0])
        | ((word(1) ^ k.w[1]) & k.m[1])
        | ((word(2) ^ k.w[2]) & k.m[2]);
    (k.len != 0 && diff == 0).then_some(k.len)
}

/// Where an interned string goes.
#[derive(Clone, Copy)]
enum To {
    Object,
    Class,
    Lane,
    Source,
    Weather,
    Light,
    Road,
}

/// Scans `line`; `None` leaves it to the serde_json parse.
pub(crate) fn scan(
    line: &str,
    syms: &mut Interner,
    ctx: &mut FrameContext,
    p: &Projection,
) -> Option<Obj> {
    scan_impl::<false>(line, syms, ctx, p, &mut None)
}

/// [`scan`] and the store's record check ([`KeyFields::parse`]) of the same line in one pass:
/// `Some` only when both would accept the line, with what each of them returns (the check's
/// types and ranges applied to every field it knows, projected or not). `None` leaves the
/// line to the two of them, one after the other, so every message stays theirs; as with
/// [`scan`], nothing is interned before success.
pub(crate) fn scan_checked(
    line: &str,
    syms: &mut Interner,
    ctx: &mut FrameContext,
    p: &Projection,
) -> Option<(Obj, KeyFields)> {
    let mut key = None;
    let o = scan_impl::<true>(line, syms, ctx, p, &mut key)?;
    Some((o, key?))
}

/// Whether `v` lies in the store check's range for the field of scanner bit `bit` (fields
/// without a range: always).
#[inline]
fn in_check_range(bit: u32, v: f64) -> bool {
    use crate::record::range as r;
    let (lo, hi) = match bit {
        5 => r::LAT,
        6 => r::LON,
        7 => r::SCORE,
        8 => r::SPEED,
        9 => r::HEADING,
        12 => r::LATERAL,
        13 => r::TEMP,
        14 => r::U,
        _ => return true,
    };
    v.is_finite() && v >= lo && v <= hi
}

/// The scanner; with `CHECK`, also the store's record check, whose `KeyFields` go to `key`
/// when the line passes (an out-parameter: the plain scan returns no more than its `Obj`).
#[inline(always)]
fn scan_impl<const CHECK: bool>(
    line: &str,
    syms: &mut Interner,
    ctx: &mut FrameContext,
    p: &Projection,
    key: &mut Option<KeyFields>,
) -> Option<Obj> {
    if CHECK && !crate::record::passes_size_checks(line) {
        return None;
    }
    let mut c = Cur {
        s: line,
        b: line.as_bytes(),
        i: 0,
    };
    let mut o = Obj::new(0, Sym::NONE, Sym::NONE, f64::NAN, f64::NAN);
    let mut ts: Option<&str> = None;
    let (mut object_s, mut class_s) = ("", "");
    let (mut has_obj, mut has_class, mut has_lat, mut has_lon) = (false, false, false, false);
    let mut strs: [(To, &str); 8] = [(To::Object, ""); 8];
    let mut n_strs = 0;
    let mut new_ctx = *ctx;
    // Fields seen (a repeated field is left to serde_json).
    let mut seen = 0u32;
    // The previous key's bit (0: none yet; `UNKNOWN_KEY`: a key the scanner does not know).
    let mut prev = 0usize;
    c.ws();
    c.eat(b'{')?;
    c.ws();
    if c.peek()? == b'}' {
        return None;
    }
    loop {
        c.ws();
        // The key that followed the previous one last time, as `"key":` (no escapes, no
        // whitespace): when the bytes are that, they are read as it; otherwise the key is
        // read as a string, and remembered.
        let want = syms.key_next[prev] as usize;
        let bit = match key_at(c.b, c.i, want) {
            Some(n) => {
                c.i += n;
                want as u32
            }
            None => {
                let key = c.str()?;
                c.ws();
                c.eat(b':')?;
                let bit = key_bit(key);
                syms.key_next[prev] = bit as u8;
                bit
            }
        };
        prev = if bit == 0 { UNKNOWN_KEY } else { bit as usize };
        c.ws();
        if bit != 0 {
            if seen & (1 << bit) != 0 {
                return None;
            }
            seen |= 1 << bit;
        }
        match bit {
            1 => ts = Some(c.str()?),
            2 => o.frame = if c.null() { i64::MIN } else { c.int()? },
            3 | 4 => {
                let s = c.str()?;
                if s.is_empty() || (CHECK && !crate::record::id_ok(s)) {
                    return None;
                }
                if bit == 3 {
                    has_obj = true;
                    object_s = s;
                } else {
                    has_class = true;
                    class_s = s;
                }
                if p.ids {
                    *strs.get_mut(n_strs)? = (if bit == 3 { To::Object } else { To::Class }, s);
                    n_strs += 1;
                }
            }
            5 => {
                o.lat = c.num()?;
                if CHECK && !in_check_range(bit, o.lat) {
                    return None;
                }
                has_lat = true;
            }
            6 => {
                o.lon = c.num()?;
                if CHECK && !in_check_range(bit, o.lon) {
                    return None;
                }
                has_lon = true;
            }
            // With the check, every one of these is a number (or null) in its range, projected
            // or not.
            7 | 8 | 9 | 12 | 13 if CHECK => {
                let v = c.opt_num()?;
                if v.is_some_and(|v| !in_check_range(bit, v)) {
                    return None;
                }
                let v = v.unwrap_or(f64::NAN);
                match bit {
                    7 if p.score => o.score = v,
                    8 if p.speed => o.speed_mps = v,
                    9 if p.heading => o.heading_deg = v,
                    12 if p.lateral => o.lateral_offset_m = v,
                    13 if p.temp => o.temp_c = v,
                    _ => {}
                }
            }
            7 if p.score => o.score = c.opt_num()?.unwrap_or(f64::NAN),
            8 if p.speed => o.speed_mps = c.opt_num()?.unwrap_or(f64::NAN),
            9 if p.heading => o.heading_deg = c.opt_num()?.unwrap_or(f64::NAN),
            11 if p.lane_index && !CHECK => o.lane_index = c.opt_num()?.unwrap_or(f64::NAN),
            12 if p.lateral => o.lateral_offset_m = c.opt_num()?.unwrap_or(f64::NAN),
            13 if p.temp => o.temp_c = c.opt_num()?.unwrap_or(f64::NAN),
            // an integer (or null), read as the projection reads it
            11 if CHECK => {
                let start = c.i;
                if !c.null() {
                    c.int()?;
                }
                if p.lane_index {
                    c.i = start;
                    o.lane_index = c.opt_num()?.unwrap_or(f64::NAN);
                }
            }
            // a string (or null)
            10 | 16 if CHECK && !((bit == 10 && p.lane) || (bit == 16 && p.source)) => {
                if !c.null() {
                    c.str()?;
                }
            }
            10 | 16 | 17 | 19 | 21
                if (bit == 10 && p.lane) || (bit == 16 && p.source) || (bit >= 17 && p.ctx) =>
            {
                if !c.null() {
                    let to = match bit {
                        10 => To::Lane,
                        16 => To::Source,
                        17 => To::Weather,
                        19 => To::Light,
                        _ => To::Road,
                    };
                    *strs.get_mut(n_strs)? = (to, c.str()?);
                    n_strs += 1;
                }
            }
            18 | 20 | 22 | 23 if p.ctx => {
                if let Some(v) = c.opt_num()? {
                    match bit {
                        18 => new_ctx.weather_confidence = v,
                        20 => new_ctx.light_confidence = v,
                        22 => new_ctx.road_confidence = v,
                        _ => new_ctx.thermal_ambient_c = v,
                    }
                }
            }
            14 if p.u || CHECK => {
                if !c.null() {
                    c.eat(b'[')?;
                    c.ws();
                    let (mut u, mut n) = ([f64::NAN; MAX_U], 0usize);
                    if c.eat(b']').is_none() {
                        loop {
                            c.ws();
                            let v = c.num()?;
                            if CHECK && !in_check_range(bit, v) {
                                return None;
                            }
                            if n < MAX_U {
                                u[n] = v;
                                n += 1;
                            }
                            c.ws();
                            match c.peek()? {
                                b',' => c.i += 1,
                                b']' => {
                                    c.i += 1;
                                    break;
                                }
                                _ => return None,
                            }
                        }
                    }
                    if p.u {
                        o.u = u;
                        o.u_len = n as u8;
                    }
                }
            }
            // (the check wants exactly four numbers too)
            15 if p.bbox || CHECK => {
                if !c.null() {
                    c.eat(b'[')?;
                    let mut b = [0f64; 4];
                    for (k, x) in b.iter_mut().enumerate() {
                        c.ws();
                        *x = c.num()?;
                        c.ws();
                        c.eat(if k == 3 { b']' } else { b',' })?;
                    }
                    if p.bbox {
                        o.bbox = b;
                    }
                }
            }
            _ => c.skip(0)?,
        }
        c.ws();
        match c.peek()? {
            b',' => c.i += 1,
            b'}' => {
                c.i += 1;
                break;
            }
            _ => return None,
        }
    }
    c.ws();
    if c.i != c.b.len() || !(has_obj && has_class && has_lat && has_lon) {
        return None;
    }
    let ts = ts?;
    let checked = if CHECK {
        let t = crate::record::parse_rfc3339_cached(ts)?;
        Some(KeyFields {
            ts: t,
            ts_us: t.timestamp_micros(),
            object: object_s.to_string(),
            class: class_s.to_string(),
            lat: o.lat,
            lon: o.lon,
        })
    } else {
        None
    };
    // Everything is well formed: now the side effects, in the serde path's order.
    o.ts_us = syms.ts_us(ts)?;
    if !p.ids {
        o.object = Sym(0);
        o.class = Sym(0);
    }
    for &(to, s) in &strs[..n_strs] {
        match to {
            To::Object => o.object = syms.intern_object(s),
            To::Class => o.class = syms.intern(s),
            To::Lane => o.lane = syms.intern(s),
            To::Source => o.source = syms.intern(s),
            To::Weather => new_ctx.weather = syms.intern(s),
            To::Light => new_ctx.light = syms.intern(s),
            To::Road => new_ctx.road = syms.intern(s),
        }
    }
    if p.ids {
        syms.touch(o.object, o.ts_us);
    }
    *ctx = new_ctx;
    if CHECK {
        *key = checked;
    }
    Some(o)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::obj::{parse_serde, ObjError};
    use super::*;

    pub(crate) struct Lcg(pub(crate) u64);
    impl Lcg {
        pub(crate) fn next(&mut self, n: usize) -> usize {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 33) % n as u64) as usize
        }
    }

    const NUMS: &[&str] = &[
        "0",
        "-0",
        "-0.0",
        "0.0",
        "01",
        "1.",
        ".5",
        "1.5e3",
        "1E-2",
        "-",
        "12",
        "-7",
        "40.75236685",
        "-73.98170665",
        "0.1",
        "0.3",
        "123456789012345678",
        "1234567890123456789",
        "12345678901234567890123",
        "9007199254740993",
        "0.000000000000000000001",
        "1e400",
        "91",
        "-180.5",
        "3.14159265358979323846",
        "null",
        "\"1\"",
        "true",
        "[1]",
    ];
    const STRS: &[&str] = &[
        "\"a\"",
        "\"\"",
        "\"obj-00007\"",
        "\"L1\"",
        "\"caf\u{e9}\"",
        "\"a\\\"b\"",
        "\"\\u0041\"",
        "null",
        "1",
        "\"car\"",
        "\"truck\"",
        "\"2026-01-15T08:00:00.100Z\"",
        "\"yesterday\"",
        "\"2026-01-15T09:00:00+01:00\"",
        "\"2026-02-30T00:00:00Z\"",
    ];
    const KEYS: &[&str] = &[
        "ts",
        "frame",
        "object",
        "class",
        "lat",
        "lon",
        "score",
        "speed_mps",
        "heading_deg",
        "lane",
        "lane_index",
        "lateral_offset_m",
        "temp_c",
        "u",
        "bbox",
        "source",
        "weather",
        "weather_confidence",
        "light",
        "light_confidence",
        "road",
        "road_confidence",
        "thermal_ambient_c",
        "vendor",
        "x",
    ];

    const GOOD_NUMS: &[&str] = &[
        "0",
        "12",
        "-7",
        "40.75236685",
        "-73.98170665",
        "0.1",
        "0.3",
        "-0.0",
        "0.000001",
        "123456789012345678",
        "9007199254740993",
        "3.14159265358979",
        "1.7976931348623157",
    ];

    fn value(r: &mut Lcg, key: &str) -> String {
        let pick = |r: &mut Lcg, l: &[&str]| l[r.next(l.len())].to_string();
        if r.next(4) > 0 {
            return match key {
                "u" | "vendor" => format!(
                    "[{}]",
                    (0..r.next(10))
                        .map(|_| pick(r, GOOD_NUMS))
                        .collect::<Vec<_>>()
                        .join(",")
                ),
                "bbox" => format!(
                    "[{}]",
                    (0..4)
                        .map(|_| pick(r, GOOD_NUMS))
                        .collect::<Vec<_>>()
                        .join(",")
                ),
                "ts" => "\"2026-01-15T08:00:00.250Z\"".into(),
                "object" | "class" | "lane" | "source" | "weather" | "light" | "road" => {
                    format!("\"s{}\"", r.next(4))
                }
                "frame" => pick(r, &["0", "17", "-3", "123456789012"]),
                _ => pick(r, GOOD_NUMS),
            };
        }
        match key {
            "u" | "bbox" | "vendor" if r.next(4) > 0 => {
                let n = r.next(6);
                let items: Vec<String> = (0..n).map(|_| pick(r, NUMS)).collect();
                match (key, r.next(3)) {
                    ("vendor", 0) => {
                        format!("{{\"fw\":{},\"t\":[{}]}}", pick(r, STRS), items.join(","))
                    }
                    _ => format!("[{}]", items.join(if r.next(5) == 0 { " , " } else { "," })),
                }
            }
            "ts" | "object" | "class" | "lane" | "source" | "weather" | "light" | "road" => {
                if r.next(6) == 0 {
                    pick(r, NUMS)
                } else {
                    pick(r, STRS)
                }
            }
            _ => {
                if r.next(8) == 0 {
                    pick(r, STRS)
                } else {
                    pick(r, NUMS)
                }
            }
        }
    }

    /// A record line: mostly well formed (the required fields, valid values), with random
    /// extra fields, odd values, repeated keys, whitespace and truncation.
    pub(crate) fn line(r: &mut Lcg) -> String {
        let mut fields: Vec<(String, String)> = vec![
            ("ts".into(), "\"2026-01-15T08:00:00.100Z\"".into()),
            ("object".into(), format!("\"obj-{}\"", r.next(5))),
            ("class".into(), "\"car\"".into()),
            ("lat".into(), "40.75236685".into()),
            ("lon".into(), "-73.98170665".into()),
        ];
        for _ in 0..r.next(8) {
            let k = KEYS[r.next(KEYS.len())];
            let v = value(r, k);
            if r.next(3) == 0 {
                if let Some(f) = fields.iter_mut().find(|f| f.0 == k) {
                    f.1 = v;
                    continue;
                }
            }
            fields.push((k.to_string(), v));
        }
        for _ in 0..r.next(3) {
            let (a, b) = (r.next(fields.len()), r.next(fields.len()));
            fields.swap(a, b);
        }
        let sep = [",", ", ", " ,\t"][r.next(3)];
        let body: Vec<String> = fields
            .iter()
            .map(|(k, v)| format!("\"{k}\"{}{v}", [":", " : "][r.next(2)]))
            .collect();
        let end = if r.next(8) < 6 { 0 } else { r.next(4) };
        let mut s = format!("{{{}}}{}", body.join(sep), ["", " ", "x", ","][end]);
        if r.next(10) == 0 {
            let cut = r.next(s.len());
            s.truncate(s.floor_char_boundary(cut));
        }
        s
    }

    fn outcome(line: &str, fast: bool, p: &Projection) -> (String, String, Vec<String>) {
        let mut syms = Interner::default();
        syms.intern("car");
        let mut ctx = FrameContext::default();
        let r = if fast {
            match scan(line, &mut syms, &mut ctx, p) {
                Some(o) => Ok(o),
                None => return (String::from("fallback"), String::new(), Vec::new()),
            }
        } else {
            parse_serde(line, &mut syms, &mut ctx, p)
        };
        let names = (0..syms.len() as u32)
            .map(|i| syms.name(Sym(i)).to_string())
            .collect();
        (format!("{r:?}"), format!("{ctx:?}"), names)
    }

    #[test]
    fn the_scanner_agrees_with_serde_json_or_leaves_the_line_to_it() {
        let mut r = Lcg(7);
        let projections = [
            Projection::ALL,
            Projection {
                score: false,
                heading: false,
                temp: false,
                bbox: false,
                source: false,
                ctx: false,
                ids: false,
                ..Projection::ALL
            },
        ];
        let (mut fast, mut total) = (0, 0);
        for _ in 0..20_000 {
            let l = line(&mut r);
            for p in &projections {
                total += 1;
                let got = outcome(&l, true, p);
                if got.0 == "fallback" {
                    continue;
                }
                fast += 1;
                let want = outcome(&l, false, p);
                assert!(
                    want.0.starts_with("Ok("),
                    "scanner accepted what serde refuses: {l}\n{want:?}"
                );
                assert_eq!(got, want, "{l}");
            }
        }
        // Most well-formed lines take the fast path (the test would prove little otherwise).
        assert!(fast * 5 > total, "{fast} of {total}");
    }

    #[test]
    fn the_workload_line_takes_the_fast_path() {
        let line = r#"{"ts":"2026-01-15T08:00:00.000Z","frame":0,"object":"obj-00000","class":"truck","score":0.4727,"lat":40.75236685,"lon":-73.98170665,"speed_mps":13.246,"heading_deg":29.2,"lane":"L1","lane_index":1,"lateral_offset_m":-0.314,"temp_c":44.2,"u":[0.884,0.669,0.91,0.644],"vendor":{"fw":"1.2","tags":["a",null,true,-1.5e-3]}}"#;
        let got = outcome(line, true, &Projection::ALL);
        assert_ne!(got.0, "fallback");
        assert_eq!(got, outcome(line, false, &Projection::ALL));
    }

    /// A line of the workload's shape; each field usually valid, sometimes one of the values
    /// that the store's check or the scan refuses (or leaves to serde).
    pub(crate) fn shaped_line(r: &mut Lcg) -> String {
        let mut pick = |l: &[&'static str]| {
            if r.next(4) > 0 {
                l[0]
            } else {
                l[r.next(l.len())]
            }
        };
        let score = pick(&["0.7277", "1.5", "null", "-0.0", "1"]);
        let speed = pick(&["6.599", "1000", "1000.5", "null", "-0.0", "-1"]);
        let heading = pick(&["29.2", "-360", "360.01", "null"]);
        let lane = pick(&["\"L1\"", "null", "3", "\"L\\u0031\""]);
        let lane_index = pick(&["1", "null", "1.0", "-0", "\"1\"", "-12"]);
        let lateral = pick(&["-0.213", "1000", "-1000.001", "null", "1e-3"]);
        let temp = pick(&["29.32", "-273.15", "-273.16", "2000"]);
        let u = pick(&[
            "[0.393,0.696,0.621,0.789]",
            "[]",
            "[1,0]",
            "[0.5,1.01]",
            "[-0.0]",
            "null",
            "[0,0,0,0,0,0,0,0,0,1]",
            "[0,0,0,0,0,0,0,0,0,1.5]",
        ]);
        let bbox = pick(&[
            "[1,2,3,4]",
            "[1,2,3]",
            "null",
            "[1,2,3,4,5]",
            "[0.5, -2 ,3,4]",
        ]);
        let object = pick(&["obj-1", "", "obj-\\u0001", "obj-\u{85}"]);
        let lat = pick(&["40.74903994", "90.1", "-90", "null"]);
        let ts = pick(&[
            "2026-01-15T08:00:00.000Z",
            "2026-02-30T00:00:00Z",
            "2026-01-15T09:00:00+01:00",
        ]);
        format!(
            r#"{{"ts":"{ts}","frame":{},"object":"{object}{}","class":"car","score":{score},"lat":{lat},"lon":-73.98413545,"speed_mps":{speed},"heading_deg":{heading},"lane":{lane},"lane_index":{lane_index},"lateral_offset_m":{lateral},"temp_c":{temp},"u":{u},"bbox":{bbox}}}"#,
            r.next(3),
            r.next(1000),
        )
    }

    /// What the reader's two passes give for `line` on a fresh interner: the store's check
    /// (its record or its message), then, when it accepts, the record's parse.
    fn two_passes(line: &str, p: &Projection) -> (String, String, String, Vec<String>) {
        let mut syms = Interner::default();
        syms.intern("car");
        let mut ctx = FrameContext::default();
        let stored = crate::store::NewRecord::from_line(line);
        let o = match &stored {
            Ok(_) => format!(
                "{:?}",
                super::super::obj::parse_obj_with(line, &mut syms, &mut ctx, p)
            ),
            Err(_) => String::new(),
        };
        let names = (0..syms.len() as u32)
            .map(|i| syms.name(Sym(i)).to_string())
            .collect();
        (
            format!("{:?}", stored.map(|r| r.key)),
            o,
            format!("{ctx:?}"),
            names,
        )
    }

    #[test]
    fn the_combined_scan_agrees_with_the_check_and_the_scan_or_leaves_the_line_to_them() {
        let mut r = Lcg(23);
        let projections = [
            Projection::ALL,
            Projection {
                score: false,
                heading: false,
                lane_index: false,
                temp: false,
                bbox: false,
                source: false,
                u: false,
                ctx: false,
                ids: false,
                ..Projection::ALL
            },
        ];
        let (mut fast, mut total) = (0, 0);
        for n in 0..40_000 {
            let mut l = line(&mut r);
            if n % 3 == 0 {
                l = shaped_line(&mut r);
            }
            for p in &projections {
                total += 1;
                let mut syms = Interner::default();
                syms.intern("car");
                let mut ctx = FrameContext::default();
                let want = two_passes(&l, p);
                match scan_checked(&l, &mut syms, &mut ctx, p) {
                    Some((o, key)) => {
                        fast += 1;
                        let names: Vec<String> = (0..syms.len() as u32)
                            .map(|i| syms.name(Sym(i)).to_string())
                            .collect();
                        let got = (
                            format!("{:?}", Ok::<_, crate::record::RecordError>(key)),
                            format!("{:?}", Ok::<_, super::super::obj::ObjError>(o)),
                            format!("{ctx:?}"),
                            names,
                        );
                        assert_eq!(got, want, "{l}");
                    }
                    None => {
                        // nothing happened: the two passes start from the same state
                        assert_eq!(syms.len(), 1, "{l}");
                        assert_eq!(format!("{ctx:?}"), format!("{:?}", FrameContext::default()));
                    }
                }
            }
        }
        // Many lines take the one scan (the test would prove little otherwise).
        assert!(fast * 5 > total, "{fast} of {total}");
    }

    #[test]
    fn every_key_pattern_is_its_key_and_nothing_else() {
        for (bit, name) in KEY_NAMES.iter().enumerate().skip(1) {
            assert_eq!(key_bit(name) as usize, bit);
            let line = format!("\"{name}\":{}", " ".repeat(30));
            assert_eq!(
                key_at(line.as_bytes(), 0, bit),
                Some(name.len() + 3),
                "{name}"
            );
            // another key, a longer key with the same start, a space before the colon, an
            // escape, too few bytes after it
            for other in [
                format!("\"{name}x\":{}", " ".repeat(30)),
                format!("\"{name}\" :{}", " ".repeat(30)),
                format!("\"\\{name}\":{}", " ".repeat(30)),
                format!("\"{name}\":"),
            ] {
                assert_eq!(key_at(other.as_bytes(), 0, bit), None, "{other}");
            }
            for (b2, n2) in KEY_NAMES.iter().enumerate().skip(1) {
                if b2 != bit {
                    let l2 = format!("\"{n2}\":{}", " ".repeat(30));
                    assert_eq!(key_at(l2.as_bytes(), 0, bit), None, "{n2} as {name}");
                }
            }
        }
        assert_eq!(key_at(&[b' '; 40], 0, 0), None);
        assert_eq!(key_at(&[b' '; 40], 0, UNKNOWN_KEY), None);
        assert_eq!(key_at(&[b' '; 40], 0, 99), None);
    }

    #[test]
    fn the_scanner_with_a_learned_key_order_agrees_with_serde_json() {
        // One interner for every line (as a reader has), so the key order the scanner
        // remembers from one line meets the next: lines of the workload's shape, of the
        // runtime bench's order, and random ones (other orders, unknown keys, repeats,
        // whitespace). Each line's outcome must be serde's, on an interner fed the same lines.
        let mut r = Lcg(31);
        let p = Projection::ALL;
        let (mut a, mut b) = (Interner::default(), Interner::default());
        let (mut fast, mut total) = (0, 0);
        for n in 0..30_000 {
            let l = match n % 5 {
                0 | 1 => shaped_line(&mut r),
                2 => format!(
                    r#"{{"ts":"2026-01-15T08:00:00.100Z","frame":{},"object":"veh-{}","class":"car","lat":40.7{},"lon":-73.9{},"speed_mps":{}.25,"heading_deg":29.00,"score":0.9,"u":[0.{},0.5,0.9,1]}}"#,
                    r.next(9),
                    r.next(30),
                    r.next(100_000_000),
                    r.next(1000),
                    r.next(30),
                    r.next(1000)
                ),
                _ => line(&mut r),
            };
            let (mut ca, mut cb) = (FrameContext::default(), FrameContext::default());
            let got = scan(&l, &mut a, &mut ca, &p);
            let want = parse_serde(&l, &mut b, &mut cb, &p);
            total += 1;
            match got {
                Some(o) => {
                    fast += 1;
                    assert_eq!(
                        format!("{:?}", Ok::<_, ObjError>(o)),
                        format!("{want:?}"),
                        "{l}"
                    );
                    assert_eq!(format!("{ca:?}"), format!("{cb:?}"), "{l}");
                }
                None => {
                    // the fallback: the serde path on the scanner's interner, as the reader does
                    let _ = parse_serde(&l, &mut a, &mut ca, &p);
                }
            }
            assert_eq!(a.len(), b.len(), "{l}");
        }
        for i in 0..a.len() as u32 {
            assert_eq!(a.name(Sym(i)), b.name(Sym(i)));
        }
        assert!(fast * 2 > total, "{fast} of {total}");
    }
}
