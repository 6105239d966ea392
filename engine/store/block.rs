//! Binary encoding of record blocks and store keys (no database here).
//!
//! A block is records of one flushed batch that fall into one time bucket and a few
//! neighbouring spatial cells, sorted by (cell, object, time, line), so that one object's or
//! one cell's records of the bucket lie side by side. Layout (little-endian numbers):
//!
//! ```text
//! u8 version (2) · u32 count · (u32 offset · u32 crc · f32 lat · f32 lon)[count] · entry[count]
//! entry = i64 ts_us · f64 lat · f64 lon · u16 len · object · u16 len · class · u32 len · line
//! ```
//!
//! The table lets an index entry name records by position, so a query for one object reads
//! the table and then only the byte runs of that object's entries; each entry's CRC-32
//! checks such a partial read. The table's rounded positions let a query near a point skip
//! the entries of its cells that lie far from it without reading them. Version 1 blocks (no CRCs, time order) are still read.
//! Keys are big-endian with the sign bit of times flipped, so byte order is numeric order.

use super::segment::{Locator, LOCATOR_BYTES};

/// Block format version written by this build.
pub const BLOCK_VERSION: u8 = 2;

/// Bytes of a block's table slot in format `version`.
fn slot_bytes(version: u8) -> usize {
    if version == 1 {
        4
    } else {
        SLOT
    }
}

/// Bytes of a version-2 table slot.
const SLOT: usize = 16;

/// Bytes of the header and table of a version-2 block of `count` records.
pub fn head_bytes(count: usize) -> usize {
    5 + SLOT * count
}
/// Spatial cell size of the geo index, in degrees of latitude and longitude.
pub const CELL_DEG: f64 = 0.001;

/// One record as held in a block, borrowing from the block bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EntryRef<'a> {
    /// Microseconds since the epoch (UTC).
    pub ts_us: i64,
    /// Latitude in degrees.
    pub lat: f64,
    /// Longitude in degrees.
    pub lon: f64,
    /// Object id.
    pub object: &'a str,
    /// Class.
    pub class: &'a str,
    /// The original JSON line.
    pub line: &'a str,
}

/// One record of a block with its strings as bytes, not yet checked to be UTF-8.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawEntry<'a> {
    /// Microseconds since the epoch (UTC).
    pub ts_us: i64,
    /// Latitude in degrees.
    pub lat: f64,
    /// Longitude in degrees.
    pub lon: f64,
    /// Object id bytes.
    pub object: &'a [u8],
    /// Class bytes.
    pub class: &'a [u8],
    /// The original JSON line's bytes.
    pub line: &'a [u8],
}

impl<'a> RawEntry<'a> {
    /// Checks the strings and returns the record.
    pub fn checked(self) -> Result<EntryRef<'a>, String> {
        let s = |b: &'a [u8], what: &str| {
            std::str::from_utf8(b).map_err(|e| format!("invalid UTF-8 in a stored {what}: {e}"))
        };
        Ok(EntryRef {
            ts_us: self.ts_us,
            lat: self.lat,
            lon: self.lon,
            object: s(self.object, "object id")?,
            class: s(self.class, "class")?,
            line: s(self.line, "line")?,
        })
    }
}

/// Bytes one entry takes in a block, its table slot included.
pub fn entry_bytes(e: &EntryRef<'_>) -> usize {
    SLOT + 24 + 2 + e.object.len() + 2 + e.class.len() + 4 + e.line.len()
}

/// Encodes entries (already in block order) into a block.
pub fn encode(entries: &[EntryRef<'_>]) -> Vec<u8> {
    let body: usize = entries.iter().map(entry_bytes).sum();
    let mut out = Vec::with_capacity(5 + body);
    out.push(BLOCK_VERSION);
    out.extend_from_slice(&(entries.len() as u32).to_le_bytes());
    let table = out.len();
    out.resize(head_bytes(entries.len()), 0);
    for (i, e) in entries.iter().enumerate() {
        let start = out.len();
        out.extend_from_slice(&e.ts_us.to_le_bytes());
        out.extend_from_slice(&e.lat.to_le_bytes());
        out.extend_from_slice(&e.lon.to_le_bytes());
        out.extend_from_slice(&(e.object.len() as u16).to_le_bytes());
        out.extend_from_slice(e.object.as_bytes());
        out.extend_from_slice(&(e.class.len() as u16).to_le_bytes());
        out.extend_from_slice(e.class.as_bytes());
        out.extend_from_slice(&(e.line.len() as u32).to_le_bytes());
        out.extend_from_slice(e.line.as_bytes());
        let crc = crc32fast::hash(&out[start..]);
        let slot = table + SLOT * i;
        out[slot..slot + 4].copy_from_slice(&(start as u32).to_le_bytes());
        out[slot + 4..slot + 8].copy_from_slice(&crc.to_le_bytes());
        out[slot + 8..slot + 12].copy_from_slice(&(e.lat as f32).to_le_bytes());
        out[slot + 12..slot + 16].copy_from_slice(&(e.lon as f32).to_le_bytes());
    }
    out
}

/// The table of a version-2 block, read on its own: where each entry lies and its CRC.
pub struct Table<'a> {
    head: &'a [u8],
    count: usize,
    block_len: usize,
}

impl<'a> Table<'a> {
    /// Checks the first [`head_bytes`]`(count)` bytes of a block of `block_len` bytes that
    /// should hold `count` records. `None` for a version-1 block (no entry CRCs: read it
    /// whole).
    pub fn new(
        head: &'a [u8],
        count: usize,
        block_len: usize,
    ) -> Result<Option<Table<'a>>, String> {
        match head.first() {
            Some(1) => return Ok(None),
            Some(&BLOCK_VERSION) => {}
            Some(v) => return Err(format!("unknown block version {v}")),
            None => return Err("empty block".into()),
        }
        let found = head
            .get(1..5)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
        if found != Some(count) || head.len() < head_bytes(count) {
            return Err("block table does not match its locator".into());
        }
        Ok(Some(Table {
            head,
            count,
            block_len,
        }))
    }

    /// Byte range and CRC of entry `i`.
    pub fn entry(&self, i: usize) -> Result<(usize, usize, u32), String> {
        if i >= self.count {
            return Err(format!("record {i} out of range ({} in block)", self.count));
        }
        let slot = |j: usize| -> (usize, u32) {
            let s = &self.head[5 + SLOT * j..13 + SLOT * j];
            (
                u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize,
                u32::from_le_bytes([s[4], s[5], s[6], s[7]]),
            )
        };
        let (start, crc) = slot(i);
        let end = if i + 1 < self.count {
            slot(i + 1).0
        } else {
            self.block_len
        };
        if start < head_bytes(self.count) || start > end || end > self.block_len {
            return Err(format!("record {i} has a malformed table slot"));
        }
        Ok((start, end, crc))
    }

    /// Latitude and longitude of entry `i`, rounded to `f32` (within 2e-5° of the stored
    /// values anywhere on Earth): for skipping entries that are surely far from a point.
    pub fn position(&self, i: usize) -> Option<(f32, f32)> {
        if i >= self.count {
            return None;
        }
        let s = &self.head[5 + SLOT * i + 8..5 + SLOT * i + 16];
        Some((
            f32::from_le_bytes([s[0], s[1], s[2], s[3]]),
            f32::from_le_bytes([s[4], s[5], s[6], s[7]]),
        ))
    }
}

/// Reads the entry that starts at `at` in `buf` (a block, or a run of its entries).
pub fn entry_at(buf: &[u8], at: usize) -> Result<RawEntry<'_>, String> {
    let mut r = Cursor { buf, pos: at };
    let ts_us = i64::from_le_bytes(r.array()?);
    let lat = f64::from_le_bytes(r.array()?);
    let lon = f64::from_le_bytes(r.array()?);
    let ol = u16::from_le_bytes(r.array()?) as usize;
    let object = r.take(ol)?;
    let cl = u16::from_le_bytes(r.array()?) as usize;
    let class = r.take(cl)?;
    let ll = u32::from_le_bytes(r.array()?) as usize;
    let line = r.take(ll)?;
    Ok(RawEntry {
        ts_us,
        lat,
        lon,
        object,
        class,
        line,
    })
}

/// A decoded view of a block.
pub struct Block<'a> {
    buf: &'a [u8],
    count: usize,
    slot: usize,
}

impl<'a> Block<'a> {
    /// Checks the header of a block.
    pub fn new(buf: &'a [u8]) -> Result<Block<'a>, String> {
        let slot = match buf.first() {
            Some(&v) if v == 1 || v == BLOCK_VERSION => slot_bytes(v),
            Some(v) => return Err(format!("unknown block version {v}")),
            None => return Err("empty block".into()),
        };
        let count = buf
            .get(1..5)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
        let count = count.ok_or("block header truncated")?;
        if buf.len() < 5 + slot * count {
            return Err("block offset table truncated".into());
        }
        Ok(Block { buf, count, slot })
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.count
    }

    /// True when the block holds no record.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The record at position `i`.
    pub fn get(&self, i: usize) -> Result<EntryRef<'a>, String> {
        self.raw(i)?.checked()
    }

    /// The record at position `i`, its strings not yet checked to be UTF-8 (cheap, for
    /// filtering before a record is taken).
    pub fn raw(&self, i: usize) -> Result<RawEntry<'a>, String> {
        if i >= self.count {
            return Err(format!("record {i} out of range ({} in block)", self.count));
        }
        let at = u32::from_le_bytes(self.array(5 + self.slot * i)?) as usize;
        entry_at(self.buf, at)
    }

    fn array<const N: usize>(&self, at: usize) -> Result<[u8; N], String> {
        Cursor {
            buf: self.buf,
            pos: at,
        }
        .array()
    }

    /// Every record, in block order.
    pub fn entries(&self) -> impl Iterator<Item = Result<EntryRef<'a>, String>> + '_ {
        (0..self.count).map(|i| self.get(i))
    }
}

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let s = self
            .buf
            .get(self.pos..self.pos.saturating_add(n))
            .ok_or_else(|| format!("block truncated at byte {}", self.pos))?;
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
}

/// An index entry's value: the block's locator (when its block is in a segment file) and
/// the positions of the entry's records in the block.
pub fn encode_index(loc: Option<&Locator>, p: &[u32]) -> Vec<u8> {
    let mut v = Vec::with_capacity(LOCATOR_BYTES + 4 * p.len());
    if let Some(l) = loc {
        v.extend_from_slice(&l.encode());
    }
    v.extend(p.iter().flat_map(|x| x.to_le_bytes()));
    v
}

// a locator-led index value must not look like plain positions
const _: () = assert!(!LOCATOR_BYTES.is_multiple_of(4));

/// Decodes [`encode_index`]: a value of plain positions (a multiple of 4 bytes, as written
/// before locators moved into the index) has no locator.
pub fn decode_index(v: &[u8]) -> Result<(Option<Locator>, Vec<u32>), String> {
    if v.len() % 4 == LOCATOR_BYTES % 4 && v.len() >= LOCATOR_BYTES {
        let loc = Locator::decode(&v[..LOCATOR_BYTES]).ok_or("malformed index entry")?;
        return Ok((Some(loc), decode_positions(&v[LOCATOR_BYTES..])?));
    }
    Ok((None, decode_positions(v)?))
}

/// Length class (modulo 4) of an index value that covers several blocks of one bucket
/// ([`encode_parts`]); single-block values are `LOCATOR_BYTES % 4` (locator and positions)
/// or 0 (plain positions).
const PARTS_CLASS: usize = 2;
const _: () = assert!(PARTS_CLASS != LOCATOR_BYTES % 4 && PARTS_CLASS != 0);

/// Bytes of a part of a several-block index value before its positions: `seq · cell ·
/// locator · count`.
const PART_HEAD: usize = 8 + 8 + LOCATOR_BYTES + 4;

/// One block's share of an index entry that covers several blocks of its bucket.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// The block's sequence number.
    pub seq: u64,
    /// The block's cell.
    pub cell: (u32, u32),
    /// Where the block lies.
    pub loc: Locator,
    /// Positions of the entry's records in the block.
    pub positions: Vec<u32>,
}

/// Appends one part (`seq · cell · locator · count · positions`, little-endian) to `out`.
pub fn push_part(out: &mut Vec<u8>, id: BlockId, loc: &Locator, p: &[u32]) {
    out.extend_from_slice(&id.seq.to_le_bytes());
    out.extend_from_slice(&id.cell.0.to_le_bytes());
    out.extend_from_slice(&id.cell.1.to_le_bytes());
    out.extend_from_slice(&loc.encode());
    out.extend_from_slice(&(p.len() as u32).to_le_bytes());
    out.extend(p.iter().flat_map(|x| x.to_le_bytes()));
}

/// An index value covering several blocks of one bucket: the parts [`push_part`] wrote,
/// then 0–3 zero bytes so that the length is [`PARTS_CLASS`] modulo 4 (one key per name
/// and bucket rather than one per block: the writer extends the entry of its bucket).
pub fn encode_parts(parts: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(parts.len() + 3);
    v.extend_from_slice(parts);
    while v.len() % 4 != PARTS_CLASS {
        v.push(0);
    }
    v
}

/// A decoded index value.
#[derive(Debug, Clone, PartialEq)]
pub enum IndexValue {
    /// One block, the key's: its locator (`None`: a block inline in sled) and positions.
    One(Option<Locator>, Vec<u32>),
    /// Several blocks of the key's bucket.
    Parts(Vec<Part>),
}

/// Decodes an index value of any of its three forms.
pub fn decode_index_value(v: &[u8]) -> Result<IndexValue, String> {
    if v.len() % 4 != PARTS_CLASS {
        let (loc, p) = decode_index(v)?;
        return Ok(IndexValue::One(loc, p));
    }
    let bad = || "malformed index entry".to_string();
    let mut parts = Vec::new();
    let mut at = 0;
    while v.len() - at >= PART_HEAD {
        let h = &v[at..at + PART_HEAD];
        let u32_at = |i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
        let seq = u64::from_le_bytes(h[..8].try_into().map_err(|_| bad())?);
        let cell = (u32_at(8), u32_at(12));
        let loc = Locator::decode(&h[16..16 + LOCATOR_BYTES]).ok_or_else(bad)?;
        let n = u32_at(16 + LOCATOR_BYTES) as usize;
        at += PART_HEAD;
        let end = n
            .checked_mul(4)
            .and_then(|b| at.checked_add(b))
            .filter(|&e| e <= v.len())
            .ok_or_else(bad)?;
        let positions = decode_positions(&v[at..end])?;
        at = end;
        parts.push(Part {
            seq,
            cell,
            loc,
            positions,
        });
    }
    if v[at..].len() >= 4 || v[at..].iter().any(|&b| b != 0) {
        return Err(bad());
    }
    Ok(IndexValue::Parts(parts))
}

/// Encodes a list of record positions (an index entry's value).
pub fn encode_positions(p: &[u32]) -> Vec<u8> {
    p.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Decodes a list of record positions.
pub fn decode_positions(b: &[u8]) -> Result<Vec<u32>, String> {
    if !b.len().is_multiple_of(4) {
        return Err("malformed index entry".into());
    }
    Ok(b.chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

// ---- keys ------------------------------------------------------------------------------

/// Order-preserving encoding of a signed integer.
pub fn enc_i64(v: i64) -> [u8; 8] {
    ((v as u64) ^ (1 << 63)).to_be_bytes()
}

/// Inverse of [`enc_i64`].
pub fn dec_i64(b: &[u8]) -> Option<i64> {
    let a: [u8; 8] = b.try_into().ok()?;
    Some((u64::from_be_bytes(a) ^ (1 << 63)) as i64)
}

/// Identity of a block: its bucket start, a store-wide sequence number and the spatial
/// cell it is filed under (the first cell of the neighbouring cells it packs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct BlockId {
    /// Bucket start, µs since the epoch.
    pub bucket: i64,
    /// Sequence number, unique in the store.
    pub seq: u64,
    /// The block's spatial cell (see [`cell_of`]).
    pub cell: (u32, u32),
}

/// Bytes of [`BlockId::bytes`].
pub const ID_BYTES: usize = 24;

impl BlockId {
    /// The key suffix `bucket · seq · cell` of an index entry: index keys of one name
    /// or cell sort by time, and the cell lets the entry name its block's key.
    pub fn bytes(&self) -> [u8; ID_BYTES] {
        let mut k = [0u8; ID_BYTES];
        k[..8].copy_from_slice(&enc_i64(self.bucket));
        k[8..16].copy_from_slice(&self.seq.to_be_bytes());
        k[16..20].copy_from_slice(&self.cell.0.to_be_bytes());
        k[20..].copy_from_slice(&self.cell.1.to_be_bytes());
        k
    }

    /// Reads `bucket · seq · cell` from 24 bytes.
    pub fn from_bytes(b: &[u8]) -> Option<BlockId> {
        if b.len() != ID_BYTES {
            return None;
        }
        let bucket = dec_i64(&b[..8])?;
        let seq = u64::from_be_bytes(b[8..16].try_into().ok()?);
        let la = u32::from_be_bytes(b[16..20].try_into().ok()?);
        let lo = u32::from_be_bytes(b[20..24].try_into().ok()?);
        Some(BlockId {
            bucket,
            seq,
            cell: (la, lo),
        })
    }
}

/// Bytes of a block key: `r · group · cell · bucket · seq`.
pub const BLOCK_KEY_BYTES: usize = 1 + 8 + 8 + 8 + 8;

/// The key of a block: `r · group · cell · bucket · seq`, where `group` is the start of the
/// block's group of buckets. Within a group, blocks sort by cell and then by time, so an
/// object's (or a place's) blocks over the group's seconds are neighbours in the tree and a
/// history query pages in few leaves; across groups, keys still sort by time.
pub fn block_key(group: i64, id: BlockId) -> [u8; BLOCK_KEY_BYTES] {
    let mut k = [0u8; BLOCK_KEY_BYTES];
    k[0] = b'r';
    k[1..9].copy_from_slice(&enc_i64(group));
    k[9..13].copy_from_slice(&id.cell.0.to_be_bytes());
    k[13..17].copy_from_slice(&id.cell.1.to_be_bytes());
    k[17..25].copy_from_slice(&enc_i64(id.bucket));
    k[25..].copy_from_slice(&id.seq.to_be_bytes());
    k
}

/// The group start and block id of a block key, or `None` when it is not one.
pub fn parse_block_key(k: &[u8]) -> Option<(i64, BlockId)> {
    if k.len() != BLOCK_KEY_BYTES || k[0] != b'r' {
        return None;
    }
    let group = dec_i64(&k[1..9])?;
    let la = u32::from_be_bytes(k[9..13].try_into().ok()?);
    let lo = u32::from_be_bytes(k[13..17].try_into().ok()?);
    let bucket = dec_i64(&k[17..25])?;
    let seq = u64::from_be_bytes(k[25..33].try_into().ok()?);
    Some((
        group,
        BlockId {
            bucket,
            seq,
            cell: (la, lo),
        },
    ))
}

/// `r · group`, the head of every block key of one group.
pub fn group_prefix(group: i64) -> [u8; 9] {
    let mut k = [0u8; 9];
    k[0] = b'r';
    k[1..].copy_from_slice(&enc_i64(group));
    k
}

/// `prefix · name · 0`, the head of a per-name index key.
pub fn named_prefix(prefix: u8, name: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(2 + name.len() + 16);
    k.push(prefix);
    k.extend_from_slice(name.as_bytes());
    k.push(0);
    k
}

/// The geo cell of a position.
pub fn cell_of(lat: f64, lon: f64) -> (u32, u32) {
    let la = ((lat + 90.0) / CELL_DEG)
        .floor()
        .clamp(0.0, 180.0 / CELL_DEG) as u32;
    let lo = ((lon + 180.0) / CELL_DEG)
        .floor()
        .clamp(0.0, 360.0 / CELL_DEG) as u32;
    (la, lo)
}

/// `g · cell`, the head of a geo index key.
pub fn cell_prefix(c: (u32, u32)) -> Vec<u8> {
    let mut k = Vec::with_capacity(9 + 16);
    k.push(b'g');
    k.extend_from_slice(&c.0.to_be_bytes());
    k.extend_from_slice(&c.1.to_be_bytes());
    k
}

/// Appends a block id to a key head.
pub fn with_id(mut head: Vec<u8>, id: BlockId) -> Vec<u8> {
    head.extend_from_slice(&id.bytes());
    head
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e<'a>(ts: i64, object: &'a str, line: &'a str) -> EntryRef<'a> {
        EntryRef {
            ts_us: ts,
            lat: 1.5,
            lon: -2.5,
            object,
            class: "car",
            line,
        }
    }

    #[test]
    fn blocks_round_trip_and_index_by_position() {
        let entries = [
            e(1, "a", "{\"x\":1}"),
            e(2, "bb", "{}"),
            e(2, "c", "{\"é\":true}"),
        ];
        let buf = encode(&entries);
        let b = Block::new(&buf).unwrap();
        assert_eq!(b.len(), 3);
        assert_eq!(b.get(2).unwrap(), entries[2]);
        assert_eq!(b.entries().collect::<Result<Vec<_>, _>>().unwrap(), entries);
        assert!(b.get(3).is_err());
    }

    /// A version-1 block (no entry CRCs), as roadctx wrote before segment files.
    fn encode_v1(entries: &[EntryRef<'_>]) -> Vec<u8> {
        let mut out = vec![1u8];
        out.extend_from_slice(&(entries.len() as u32).to_le_bytes());
        let table = out.len();
        out.resize(table + 4 * entries.len(), 0);
        for (i, e) in entries.iter().enumerate() {
            let at = (out.len() as u32).to_le_bytes();
            out[table + 4 * i..table + 4 * i + 4].copy_from_slice(&at);
            out.extend_from_slice(&e.ts_us.to_le_bytes());
            out.extend_from_slice(&e.lat.to_le_bytes());
            out.extend_from_slice(&e.lon.to_le_bytes());
            for s in [e.object, e.class] {
                out.extend_from_slice(&(s.len() as u16).to_le_bytes());
                out.extend_from_slice(s.as_bytes());
            }
            out.extend_from_slice(&(e.line.len() as u32).to_le_bytes());
            out.extend_from_slice(e.line.as_bytes());
        }
        out
    }

    #[test]
    fn version_1_blocks_still_read_and_version_2_tables_name_each_entry() {
        let entries = [e(1, "a", "{}"), e(2, "bb", "{\"k\":2}")];
        let v1 = encode_v1(&entries);
        let b = Block::new(&v1).unwrap();
        assert_eq!(b.entries().collect::<Result<Vec<_>, _>>().unwrap(), entries);
        assert!(Table::new(&v1, 2, v1.len()).unwrap().is_none());
        let v2 = encode(&entries);
        let t = Table::new(&v2[..head_bytes(2)], 2, v2.len())
            .unwrap()
            .unwrap();
        for (i, want) in entries.iter().enumerate() {
            let (s, end, crc) = t.entry(i).unwrap();
            assert_eq!(crc32fast::hash(&v2[s..end]), crc);
            assert_eq!(t.position(i), Some((want.lat as f32, want.lon as f32)));
            assert_eq!(entry_at(&v2, s).unwrap().checked().unwrap(), *want);
        }
        assert!(t.entry(2).is_err());
        assert!(Table::new(&v2[..head_bytes(2)], 3, v2.len()).is_err());
    }

    #[test]
    fn index_values_of_several_blocks_round_trip_and_differ_from_single_ones() {
        let loc = |n: u32| Locator {
            segment: n,
            offset: 100 * u64::from(n),
            len: 77,
            crc: n,
            records: 3,
        };
        let id = |seq: u64| BlockId {
            bucket: 0,
            seq,
            cell: (seq as u32, 9),
        };
        for k in 1..=6u32 {
            let mut buf = Vec::new();
            let mut want = Vec::new();
            for i in 0..k {
                let p: Vec<u32> = (0..i).collect();
                push_part(&mut buf, id(u64::from(i)), &loc(i), &p);
                want.push(Part {
                    seq: u64::from(i),
                    cell: (i, 9),
                    loc: loc(i),
                    positions: p,
                });
            }
            let v = encode_parts(&buf);
            assert_eq!(decode_index_value(&v).unwrap(), IndexValue::Parts(want));
            for n in 0..v.len() {
                // a cut value is an error or a shorter list, never a panic
                let _ = decode_index_value(&v[..n]);
            }
        }
        let one = encode_index(Some(&loc(1)), &[0, 2]);
        assert_eq!(
            decode_index_value(&one).unwrap(),
            IndexValue::One(Some(loc(1)), vec![0, 2])
        );
        assert_eq!(
            decode_index_value(&encode_positions(&[4])).unwrap(),
            IndexValue::One(None, vec![4])
        );
    }

    #[test]
    fn truncated_blocks_are_errors_not_panics() {
        let buf = encode(&[e(1, "a", "{}"), e(2, "b", "{}")]);
        for n in 0..buf.len() {
            let ok = Block::new(&buf[..n]).and_then(|b| b.entries().collect::<Result<Vec<_>, _>>());
            assert!(ok.is_err(), "prefix {n} decoded");
        }
    }

    #[test]
    fn signed_keys_sort_like_numbers() {
        let vals = [i64::MIN, -5, -1, 0, 1, 7, i64::MAX];
        for pair in vals.windows(2) {
            assert!(enc_i64(pair[0]) < enc_i64(pair[1]));
            assert_eq!(dec_i64(&enc_i64(pair[0])), Some(pair[0]));
        }
        let a = BlockId {
            bucket: -1,
            seq: 9,
            cell: (7, u32::MAX),
        };
        assert_eq!(BlockId::from_bytes(&a.bytes()), Some(a));
        assert_eq!(parse_block_key(&block_key(-16, a)), Some((-16, a)));
        // within a group, cells come first; across groups, time
        let b = BlockId {
            bucket: -2,
            seq: 1,
            cell: (8, 0),
        };
        assert!(block_key(-16, a) < block_key(-16, b));
        assert!(block_key(-16, b) < block_key(0, a));
        assert!(block_key(-16, a).starts_with(&group_prefix(-16)));
    }
}
