//! The embedded context store: fused records, their indexes and fired events on disk.
//!
//! This is the only module that talks to sled. Layout, decided by measurement (see
//! BENCHMARKS.md and `docs/notes/store.md`): the records of one flushed batch that fall into
//! one time bucket (default 1 s) are clustered by spatial cell and packed, neighbouring cells
//! together, into *blocks* of about 8 KiB ([`block`]: records in cell, object, time order,
//! the original JSON line of each, a CRC per record). Blocks live in append-only segment
//! files ([`segment`]), which are also the store's log; sled holds the index of the open
//! segments, and each closed segment's entries move to a sealed index file ([`sealed`]),
//! read merged with sled's in key order. One tree `data` holds, under one-byte prefixes,
//!
//! | prefix | key | value |
//! |---|---|---|
//! | `r` | group · cell · bucket · seq | the block's [`Locator`] (segment, offset, length, CRC, records) |
//! | `o` | object · `0` · bucket · seq · cell | the block's locator, then the positions of the object's records |
//! | `c` | class · `0` · bucket · seq · cell | the locator, then the positions of the class's records |
//! | `g` | spatial cell (0.001° lat, lon) · bucket · seq · cell | the locator, then the positions of the cell's records |
//!
//! (group = 16 buckets; group and bucket = their start in µs, big-endian with the sign
//! flipped; seq = a store-wide sequence number; the trailing cell names the block's key), so
//! index entries of one name come in time order at block granularity, and an indexed query
//! reads each block's table and then only its records' bytes, without a lookup of the
//! block's key. A name's entry for a bucket covers up to 16 blocks of that bucket: the writer
//! extends the entry its last batch wrote (the value is then a list of `seq · cell · locator
//! · positions`, [`block::encode_parts`]) instead of adding a key per block, so a daemon
//! that writes every 50 ms adds about one key per object and second, not one per record
//! (sled keeps per-page state in memory that its cache bound does not cover). A time scan
//! reads the `r` keys group by group and sorts each group's buckets. Counters (records, bytes, live bytes per segment) and the log position live under
//! `\0`-prefixed keys in the same batch as the locators. `events` holds fired events by time
//! and by id; `meta` the schema version, checked at open (schema 1, keyed by time alone, and
//! schema 2, blocks stored inside sled, are migrated when opened); `cursors` the saved positions
//! of readers such as the Parquet export ([`Store::cursor`]).
//!
//! Durability: [`Store::put_batch`] returns once the batch's blocks are synced to the log
//! (one fsync); a record counts as accepted from then on. sled writes the index in the
//! background ([`StoreConfig::index_flush_ms`]); an open after a crash indexes again the
//! blocks the log holds past the position the index recorded. Re-ingesting an identical
//! record (same time, object and line) is a no-op: each batch is checked against the records
//! already stored in its buckets (a fingerprint cache of recent buckets, verified byte for
//! byte on a hit). Records arriving out of order land in their own bucket and query in order:
//! the records of one bucket are merged by (time, object, line) as they are read. A batch the
//! store refused after its blocks reached the log may still be indexed at the next open:
//! sending it again is then a no-op.
//!
//! Damage beyond a crash: a query skips a block whose bytes fail their checksum and names
//! it ([`QueryIter::damaged`], [`Store::damaged_blocks`]); an open reports the torn tail it
//! cut ([`Store::torn_tail`]) and refuses a store whose index is gone
//! ([`OpenError::IndexMissing`]); [`repair`] verifies a store and rebuilds its index.

pub mod block;
#[doc(hidden)]
pub mod naive;
pub mod repair;
pub mod sealed;
pub mod segment;

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::hash::BuildHasherDefault;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use block::{
    block_key, cell_of, cell_prefix, dec_i64, enc_i64, group_prefix, named_prefix, parse_block_key,
    with_id, Block, BlockId, EntryRef, IndexValue, RawEntry, BLOCK_KEY_BYTES,
};

use segment::{Frame, Locator, Position, Segments};

use crate::record::KeyFields;

/// Schema version written by this build; a store with a higher version is refused, one
/// with version 1 (blocks keyed by time alone) is migrated when it is opened. Version 4:
/// an index entry may cover several blocks of its bucket (version 3 stores open as they
/// are; a build of version 3 refuses a version 4 store rather than misread such entries).
/// Version 5: the segment log marks the last frame of each write (a batch), so a batch a
/// kill cut short is not half indexed again at the next open; version 4 logs open as they
/// are (each frame its own unit), and a build of version 4 refuses a version 5 store rather
/// than cut its log at the first frame it does not know. Version 6: the index entries of
/// closed segments live in sealed index files ([`sealed`]); version 5 stores open as they
/// are and are sealed as they are written to, and a build of version 5 refuses a version 6
/// store rather than miss the entries sled no longer holds.
pub const SCHEMA_VERSION: u32 = 6;
/// Buckets per key group: block keys sort by group, then cell, then bucket.
pub const GROUP_BUCKETS: i64 = 16;
/// Default time bucket of a block, in microseconds.
pub const DEFAULT_BUCKET_US: i64 = 1_000_000;
/// A near query that would scan more cells than this falls back to a time scan.
const MAX_CELLS: usize = 1024;
/// Buckets whose fingerprints are kept in memory for duplicate checks.
const CACHED_BUCKETS: usize = 64;
/// ... but no more fingerprints than this (about 6 MB, see [`Prints`]) beyond the last loaded group: at
/// 20,000 records/s (ten busy units into one daemon) 64 buckets would hold 1.3 M of them.
const CACHED_PRINTS: usize = 1 << 18;
/// Blocks one index entry covers at most (its bucket's later blocks then start a new key).
const MAX_PARTS: usize = 16;
/// Blocks one atomic step of retention removes at most (the writer waits for one step).
const RETAIN_STEP_BLOCKS: usize = 256;
/// Events removed per retention step at most (one atomic batch).
const RETAIN_STEP_EVENTS: usize = 1024;
/// Newest buckets whose index entries the writer extends.
const OPEN_BUCKETS: i64 = 3;
/// ... and no more open entries than this (about 1 KB each at most).
const MAX_OPEN: usize = 1 << 16;
/// Records of one bucket are packed into blocks of about this many bytes, by spatial cell.
const BLOCK_TARGET_BYTES: usize = 8 << 10;
const K_RECORDS: &[u8] = b"\0records";
const K_BYTES: &[u8] = b"\0bytes";
const K_SCHEMA: &[u8] = b"schema_version";
const K_BUCKET: &[u8] = b"bucket_us";
/// Added to sled's id generator for block and outbox sequence numbers: an index rebuilt
/// from the segment files ([`repair`]) starts past every sequence number they hold.
const K_SEQ_BASE: &[u8] = b"seq_base";
/// Where segment writes continue ([`Position`]), written in every batch that adds blocks.
const K_POSITION: &[u8] = b"\0segpos";
/// `u · sequence` in the events tree: an event transition stored and not yet confirmed
/// published (its rule and body), see [`Store::put_events_unpublished`].
const K_OUTBOX: &[u8] = b"u";
/// `\0live · segment id`: bytes of live blocks in that segment file.
const K_LIVE: &[u8] = b"\0live";
/// Prefix of the record of a sealed segment: `\0sealed · segment` (see [`sealed`]).
pub(crate) const K_SEALED: &[u8] = b"\0sealed";
/// Marks a sealed segment whose entries may still be in sled: `\0sealing · segment`.
const K_SEALING: &[u8] = b"\0sealing";
/// Keys one sled batch takes out of sled while a seal drops its entries. sled's memory
/// grows with the size of a batch and is not given back: the 30,000 removals of a 64 MiB
/// segment in one batch took the writer from 39 to 87 MB, in batches of 4,096 about as
/// much, in batches of 256 by 1 MB (`roadctx bench store`, 1 M records).
const SEAL_STEP: usize = 256;
/// A sled edit of a seal: the key, and its new value (`None`: removed).
type Edit = (sled::IVec, Option<Vec<u8>>);
/// Segments sealed by one pass at most (a store of an older build seals its backlog over
/// several writes).
const SEAL_AT_ONCE: usize = 16;

/// How a store is opened.
#[derive(Debug, Clone)]
pub struct StoreConfig {
    /// Page cache size in bytes.
    pub cache_bytes: u64,
    /// Time bucket of a block for a new store, in microseconds (an existing store keeps its own).
    pub bucket_us: i64,
    /// Size at which a new segment file of record blocks is started; retention deletes a
    /// segment file once none of its blocks is left.
    pub segment_bytes: u64,
    /// How often sled writes the index (locators, index entries, counters) in the
    /// background, in ms; `None`: only on [`Store::flush`]. Records are durable when
    /// [`Store::put_batch`] returns either way: the segment files are the log, and opening
    /// the store indexes again what the index had not yet written.
    pub index_flush_ms: Option<u64>,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig {
            cache_bytes: 32 << 20,
            bucket_us: DEFAULT_BUCKET_US,
            segment_bytes: segment::DEFAULT_SEGMENT_BYTES,
            index_flush_ms: Some(500),
        }
    }
}

/// Opening a store failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OpenError {
    /// The path exists but holds something other than a roadctx store.
    #[error("`{0}` is not a roadctx store (it exists and holds other files)")]
    NotAStore(PathBuf),
    /// The store's segment files are there but its index (sled's `conf` and `db`) is not.
    /// The index is not rebuilt at open: a rebuild reads every segment file, and it is for
    /// the operator to decide (`roadctx store repair`).
    #[error("store `{}` has its segment files but no index (`conf` and `db` are missing); `roadctx store repair --db {}` rebuilds the index from the segment files", .0.display(), .0.display())]
    IndexMissing(PathBuf),
    /// The store was written by a newer roadctx.
    #[error("store `{path}` has schema version {found}, newer than this roadctx ({SCHEMA_VERSION}); upgrade roadctx")]
    NewerSchema {
        /// The store path.
        path: PathBuf,
        /// The version found on disk.
        found: u32,
    },
    /// The underlying database could not be opened (locked by another process, I/O error, corruption).
    #[error("cannot open store `{path}`: {reason}")]
    Db {
        /// The store path.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// Writing to the store failed; nothing of the failed batch counts as accepted.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    /// The database refused the write or the flush (disk full, I/O error).
    #[error("store write failed: {0}")]
    Db(String),
    /// A stored block could not be decoded.
    #[error("corrupt block in store: {0}")]
    Corrupt(String),
}

/// Reading from the store failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum QueryError {
    /// The database failed to read.
    #[error("store read failed: {0}")]
    Db(String),
    /// A stored block could not be decoded.
    #[error("corrupt block in store: {0}")]
    Corrupt(String),
    /// The query itself is invalid.
    #[error("invalid query: {0}")]
    Invalid(String),
}

/// Any store error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StoreError {
    /// See [`OpenError`].
    #[error(transparent)]
    Open(#[from] OpenError),
    /// See [`WriteError`].
    #[error(transparent)]
    Write(#[from] WriteError),
    /// See [`QueryError`].
    #[error(transparent)]
    Query(#[from] QueryError),
}

/// A validated record ready to be written: its indexed fields and its original line.
#[derive(Debug, Clone, PartialEq)]
pub struct NewRecord {
    /// The fields the store indexes.
    pub key: KeyFields,
    /// The JSON line exactly as received (without the line terminator).
    pub line: String,
}

impl NewRecord {
    /// Validates one line into a record ready for the store.
    pub fn from_line(line: &str) -> Result<NewRecord, crate::record::RecordError> {
        Ok(NewRecord {
            key: KeyFields::parse(line)?,
            line: line.to_string(),
        })
    }

    /// The record as a block entry, borrowing its strings.
    fn entry(&self) -> EntryRef<'_> {
        EntryRef {
            ts_us: self.key.ts_us,
            lat: self.key.lat,
            lon: self.key.lon,
            object: &self.key.object,
            class: &self.key.class,
            line: &self.line,
        }
    }
}

/// A record read back from the store.
///
/// It shares the bytes of the block it was read from (reference counted, no copy): the
/// strings are borrowed from there through [`StoredRecord::object`], [`StoredRecord::class`]
/// and [`StoredRecord::line`], so a query returning thousands of records allocates nothing
/// per record.
#[derive(Clone)]
pub struct StoredRecord {
    /// Microseconds since the Unix epoch (UTC).
    pub ts_us: i64,
    /// WGS84 latitude in degrees.
    pub lat: f64,
    /// WGS84 longitude in degrees.
    pub lon: f64,
    block: Arc<Vec<u8>>,
    object: Span,
    class: Span,
    line: Span,
}

/// Byte range of a string inside a block (checked to be UTF-8 when the record was read).
#[derive(Clone, Copy)]
struct Span(u32, u32);

impl StoredRecord {
    fn new(block: &Arc<Vec<u8>>, e: &RawEntry<'_>) -> StoredRecord {
        let base = block.as_ptr() as usize;
        let span = |s: &[u8]| {
            Span(
                (s.as_ptr() as usize).saturating_sub(base) as u32,
                s.len() as u32,
            )
        };
        StoredRecord {
            ts_us: e.ts_us,
            lat: e.lat,
            lon: e.lon,
            block: block.clone(),
            object: span(e.object),
            class: span(e.class),
            line: span(e.line),
        }
    }

    fn bytes(&self, s: Span) -> &[u8] {
        self.block
            .get(s.0 as usize..(s.0 as usize + s.1 as usize))
            .unwrap_or_default()
    }

    fn str(&self, s: Span) -> &str {
        // object and class were checked when the record was read from its block; the line
        // is checked here, where it is read (a corrupt, non-UTF-8 line reads as empty)
        std::str::from_utf8(self.bytes(s)).unwrap_or_default()
    }

    /// Object id.
    pub fn object(&self) -> &str {
        self.str(self.object)
    }

    /// Object class.
    pub fn class(&self) -> &str {
        self.str(self.class)
    }

    /// The JSON line exactly as ingested.
    pub fn line(&self) -> &str {
        self.str(self.line)
    }

    /// Parses the stored line into a full typed record.
    pub fn record(&self) -> Result<crate::record::Record, crate::record::RecordError> {
        crate::record::Record::from_line(self.line())
    }
}

impl std::fmt::Debug for StoredRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StoredRecord")
            .field("ts_us", &self.ts_us)
            .field("object", &self.object())
            .field("class", &self.class())
            .field("lat", &self.lat)
            .field("lon", &self.lon)
            .field("line", &self.line())
            .finish()
    }
}

impl PartialEq for StoredRecord {
    fn eq(&self, o: &StoredRecord) -> bool {
        self.ts_us == o.ts_us
            && self.lat.to_bits() == o.lat.to_bits()
            && self.lon.to_bits() == o.lon.to_bits()
            && self.object() == o.object()
            && self.class() == o.class()
            && self.line() == o.line()
    }
}

/// What one batch write did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BatchStats {
    /// Records that were new to the store.
    pub inserted: u64,
    /// Records that were already stored (identical time, object and line).
    pub duplicates: u64,
}

/// A circle on the ground: `radius_m` metres around (`lat`, `lon`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Near {
    /// Centre latitude in degrees.
    pub lat: f64,
    /// Centre longitude in degrees.
    pub lon: f64,
    /// Radius in metres.
    pub radius_m: f64,
}

/// History query: every filter is optional; results come in time order (then object).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Query {
    /// Inclusive lower bound, µs since the epoch.
    pub from_us: Option<i64>,
    /// Exclusive upper bound, µs since the epoch.
    pub to_us: Option<i64>,
    /// Only this object.
    pub object: Option<String>,
    /// Only this class.
    pub class: Option<String>,
    /// Only records within this circle (haversine distance).
    pub near: Option<Near>,
    /// At most this many records.
    pub limit: Option<usize>,
}

/// What retention removes.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Retention {
    /// Remove blocks older than this many µs before `now`.
    pub max_age_us: Option<i64>,
    /// Remove the oldest blocks until the stored record bytes are at most this.
    pub max_bytes: Option<u64>,
    /// Remove the stored events whose latest transition is older than this many µs before
    /// `now` (absent: events are kept). Their outbox entries stay until published.
    pub events_max_age_us: Option<i64>,
}

/// What a retention pass removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RetentionStats {
    /// Blocks removed.
    pub blocks: u64,
    /// Records removed.
    pub records: u64,
    /// Events removed (each with its id row).
    pub events: u64,
}

/// A stored event transition not yet confirmed published ([`Store::unpublished`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unpublished {
    /// Its outbox key, for [`Store::mark_published`].
    pub key: Vec<u8>,
    /// The rule it is published under.
    pub rule: String,
    /// The event's JSON body as stored.
    pub body: Vec<u8>,
}

/// Store-level counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StoreStats {
    /// Records held.
    pub records: u64,
    /// Bytes of encoded record blocks held.
    pub record_bytes: u64,
    /// Events held.
    pub events: u64,
    /// Size of the store's files on disk.
    pub disk_bytes: u64,
}

/// The end of a segment file that opening the store found torn and cut from the index
/// (see [`Store::torn_tail`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TornTail {
    /// Segment file name under `segments/`.
    pub segment_file: String,
    /// Where the segment's readable blocks now end (writes continue there).
    pub end: u64,
    /// Bytes lost: cut off after the last whole write, or missing from a file shorter
    /// than the index recorded.
    pub bytes: u64,
    /// Whole blocks dropped with them.
    pub blocks: u64,
    /// Records of those blocks, when known (the index's locators record them; the blocks of
    /// a write never indexed are not decoded).
    pub records: Option<u64>,
    /// Files the open moved into `quarantine/` instead of deleting them: bytes it cut that
    /// held whole blocks after damage, segment files past the end of the log.
    pub kept: Vec<PathBuf>,
    /// True when the file was shorter than the index recorded: blocks the index had were
    /// lost (a power cut before the log was synced, or a file cut by hand); false for the
    /// unfinished last write of a process stopped mid-write.
    pub short: bool,
}

impl std::fmt::Display for TornTail {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let records = self
            .records
            .map(|r| format!(", {r} records"))
            .unwrap_or_default();
        if self.short {
            write!(
                f,
                "segment `segments/{}` ends at byte {}, {} bytes short of what the index recorded: {} block(s){records} lost and dropped from the index",
                self.segment_file, self.end, self.bytes, self.blocks
            )
        } else if self.kept.is_empty() {
            write!(
                f,
                "segment `segments/{}` had a torn tail: {} bytes after byte {} ({} whole block(s){records} of a write cut short, never acknowledged) cut off",
                self.segment_file, self.bytes, self.end, self.blocks
            )
        } else {
            write!(
                f,
                "segment `segments/{}` is damaged at byte {} and whole blocks follow: the log ends there, {} bytes after it and the files after it are kept in `quarantine/` and not indexed",
                self.segment_file, self.end, self.bytes
            )?;
            for k in &self.kept {
                write!(f, "; `{}`", k.display())?;
            }
            Ok(())
        }
    }
}

/// A record block a query found damaged and skipped: its bytes fail their checksum, cannot
/// be read (a segment file shorter than the index says, or gone) or do not decode. The
/// records of every other block are still returned; `roadctx store repair` takes damaged
/// blocks out of the index and keeps their bytes in the store's `quarantine/` folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damaged {
    /// Segment file name under `segments/`, e.g. `00000000.seg`.
    pub segment_file: String,
    /// Byte offset of the block in its segment file.
    pub offset: u64,
    /// Length of the block in bytes.
    pub len: u32,
    /// Records the block held, as its locator recorded.
    pub records: u32,
    /// What is wrong with it.
    pub reason: String,
}

impl Damaged {
    fn of(loc: &Locator, reason: String) -> Damaged {
        // the read layer names the block's place; the fields carry it already
        let reason = if reason.contains("fails its checksum") {
            "it fails its checksum".to_string()
        } else {
            reason
        };
        Damaged {
            segment_file: segment::seg_name(loc.segment),
            offset: loc.offset,
            len: loc.len,
            records: loc.records,
            reason,
        }
    }
}

impl std::fmt::Display for Damaged {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "damaged block at `segments/{}` offset {} ({} bytes, {} records): {}",
            self.segment_file, self.offset, self.len, self.records, self.reason
        )
    }
}

/// Damaged blocks a store remembers having met (distinct blocks; a bound against a store
/// whose every block is damaged).
const MAX_DAMAGED: usize = 4096;

/// The embedded store. Cheap to clone (shares the open database).
#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    data: sled::Tree,
    events: sled::Tree,
    /// The record blocks; `data` holds their locators.
    segments: Arc<Segments>,
    /// Closed segments whose index entries left sled for a sealed index file.
    sealed: Arc<sealed::Sealed>,
    /// The current segment when the writer last looked for segments to seal.
    sealed_through: Arc<std::sync::atomic::AtomicU32>,
    path: PathBuf,
    bucket_us: i64,
    /// `GROUP_BUCKETS` buckets: the time span of one key group.
    group_us: i64,
    /// Fingerprints of the records of recently written buckets; also the writer lock.
    recent: Arc<Mutex<Recent>>,
    /// Set once a write failed and a handle was leaked (see [`Store::failed`]).
    leaked: Arc<AtomicBool>,
    /// Blocks indexed again from the segment log when the store was opened.
    recovered: u64,
    /// Damaged blocks queries met and skipped, by (segment, offset).
    damaged: Arc<Mutex<BTreeMap<(u32, u64), Damaged>>>,
    /// The torn tail opening the store cut, if any.
    torn: Option<TornTail>,
    /// See [`K_SEQ_BASE`].
    seq_base: u64,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store")
            .field("path", &self.path)
            .field("bucket_us", &self.bucket_us)
            .finish()
    }
}

fn is_lock_error(e: &sled::Error) -> bool {
    e.to_string().contains("could not acquire lock")
}

fn db_err(path: &Path, e: sled::Error) -> OpenError {
    let reason = if is_lock_error(&e) {
        "it is in use by another roadctx process (the store is locked)".to_string()
    } else {
        sled_reason(&e)
    };
    OpenError::Db {
        path: path.to_path_buf(),
        reason,
    }
}

/// The text of a sled error; an I/O error as the OS words it, e.g.
/// `no space left on device (os error 28)`, never a debug dump.
fn sled_reason(e: &sled::Error) -> String {
    let s = match e {
        // sled rewraps OS errors as text of their debug form (`Os { code: 28, .. }`)
        sled::Error::Io(io) => match io.raw_os_error().or_else(|| os_code(&io.to_string())) {
            Some(code) => std::io::Error::from_raw_os_error(code).to_string(),
            None => io.to_string(),
        },
        other => other.to_string(),
    };
    lower_first(s)
}

/// `s` with its first letter lower-cased, as error texts read inside a sentence.
fn lower_first(s: String) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_lowercase().chain(c).collect(),
        None => s,
    }
}

/// The OS error number inside the debug text of an `std::io::Error`, if any.
fn os_code(text: &str) -> Option<i32> {
    let rest = &text[text.find("code: ")? + 6..];
    let end = rest
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

fn w(e: sled::Error) -> WriteError {
    WriteError::Db(sled_reason(&e))
}

/// The text of an I/O error as the OS words it, lower-cased like [`sled_reason`]'s.
fn io_reason(e: &std::io::Error) -> String {
    lower_first(e.to_string())
}

fn seg_w(e: std::io::Error) -> WriteError {
    WriteError::Db(io_reason(&e))
}

fn q(e: sled::Error) -> QueryError {
    QueryError::Db(sled_reason(&e))
}

impl Store {
    /// A write or flush failed (disk full, I/O error). sled 0.34 then never completes the
    /// flush it runs when its last handle is dropped (it waits forever on the failed write),
    /// so one handle is leaked on purpose, once: the store is never dropped and the process
    /// can still report the error and exit. Everything acknowledged was flushed before.
    fn failed(&self, e: sled::Error) -> WriteError {
        if !self.leaked.swap(true, Ordering::SeqCst) {
            std::mem::forget(self.clone());
        }
        w(e)
    }

    /// Opens (or creates) the store at `path`.
    pub fn open(path: impl AsRef<Path>, config: &StoreConfig) -> Result<Store, OpenError> {
        let path = path.as_ref();
        if path.exists() {
            let looks_like_store =
                path.is_dir() && path.join("conf").exists() && path.join("db").exists();
            let empty_dir = path.is_dir()
                && path
                    .read_dir()
                    .map(|mut d| d.next().is_none())
                    .unwrap_or(false);
            if !looks_like_store && !empty_dir {
                if segment::has_segments(&path.join("segments")) {
                    return Err(OpenError::IndexMissing(path.to_path_buf()));
                }
                return Err(OpenError::NotAStore(path.to_path_buf()));
            }
        }
        let config_sled = sled::Config::new()
            .path(path)
            .cache_capacity(config.cache_bytes)
            .flush_every_ms(config.index_flush_ms)
            .mode(sled::Mode::HighThroughput);
        // A store closed a moment ago in this process may still hold its lock while sled's
        // background flusher winds down: retry briefly before reporting it as in use.
        let mut tries = 0;
        let db = loop {
            match config_sled.open() {
                Ok(db) => break db,
                Err(e) if is_lock_error(&e) && tries < 100 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                Err(e) if is_lock_error(&e) => return Err(db_err(path, e)),
                Err(e) => {
                    return Err(OpenError::Db {
                        path: path.to_path_buf(),
                        reason: format!(
                            "{}; if its index is damaged, `roadctx store repair --db {}` rebuilds it from the segment files",
                            sled_reason(&e),
                            path.display()
                        ),
                    })
                }
            }
        };
        let meta = db.open_tree("meta").map_err(|e| db_err(path, e))?;
        let data = db.open_tree("data").map_err(|e| db_err(path, e))?;
        let events = db.open_tree("events").map_err(|e| db_err(path, e))?;
        let mut found_schema = SCHEMA_VERSION;
        let bucket_us = match meta.get(K_SCHEMA).map_err(|e| db_err(path, e))? {
            Some(v) => {
                let found = read_u32(&v).ok_or_else(|| OpenError::NotAStore(path.to_path_buf()))?;
                if found > SCHEMA_VERSION {
                    return Err(OpenError::NewerSchema {
                        path: path.to_path_buf(),
                        found,
                    });
                }
                found_schema = found;
                let b = meta.get(K_BUCKET).map_err(|e| db_err(path, e))?;
                b.as_deref()
                    .and_then(read_i64)
                    .filter(|b| *b > 0)
                    .ok_or_else(|| OpenError::Db {
                        path: path.to_path_buf(),
                        reason: "missing block bucket size in metadata".into(),
                    })?
            }
            None => {
                if !data.is_empty() {
                    return Err(OpenError::NotAStore(path.to_path_buf()));
                }
                let bucket = config.bucket_us.max(1);
                meta.insert(K_SCHEMA, &SCHEMA_VERSION.to_be_bytes())
                    .map_err(|e| db_err(path, e))?;
                meta.insert(K_BUCKET, &bucket.to_be_bytes())
                    .map_err(|e| db_err(path, e))?;
                db.flush().map_err(|e| db_err(path, e))?;
                bucket
            }
        };
        let seq_base = meta
            .get(K_SEQ_BASE)
            .map_err(|e| db_err(path, e))?
            .as_deref()
            .and_then(read_u64)
            .unwrap_or(0);
        let recorded = data
            .get(K_POSITION)
            .map_err(|e| db_err(path, e))?
            .as_deref()
            .and_then(Position::decode);
        let io_err = |e: std::io::Error| OpenError::Db {
            path: path.to_path_buf(),
            reason: format!("segment files: {}", io_reason(&e)),
        };
        let (segments, recovery) =
            Segments::open(&path.join("segments"), recorded, config.segment_bytes)
                .map_err(io_err)?;
        let sealed = Self::open_sealed(path, &data)?;
        let store = Store {
            db,
            data,
            events,
            segments: Arc::new(segments),
            sealed: Arc::new(sealed),
            sealed_through: Arc::new(std::sync::atomic::AtomicU32::new(u32::MAX)),
            path: path.to_path_buf(),
            bucket_us,
            group_us: bucket_us.saturating_mul(GROUP_BUCKETS),
            recent: Arc::default(),
            leaked: Arc::default(),
            recovered: 0,
            damaged: Arc::default(),
            torn: None,
            seq_base,
        };
        let mut store = store;
        let failed_open = |what: &str, e: WriteError| OpenError::Db {
            path: path.to_path_buf(),
            reason: format!("{what}: {e}"),
        };
        if let (Some(short), Some(rec)) = (recovery.short_at, recorded) {
            let (blocks, records) = store
                .drop_lost_blocks(rec.segment, short)
                .map_err(|e| failed_open("dropping blocks lost in a power cut", e))?;
            store.torn = Some(TornTail {
                segment_file: segment::seg_name(rec.segment),
                end: short,
                bytes: rec.end.saturating_sub(short),
                blocks,
                records: Some(records),
                kept: recovery.kept,
                short: true,
            });
        } else if let Some((seg, end)) = recovery.cut_at {
            store.torn = Some(TornTail {
                segment_file: segment::seg_name(seg),
                end,
                bytes: recovery.truncated_bytes,
                blocks: recovery.cut_blocks,
                records: None,
                kept: recovery.kept,
                short: false,
            });
        } else if !recovery.kept.is_empty() {
            let at = store.segments.position().map_err(io_err)?;
            store.torn = Some(TornTail {
                segment_file: segment::seg_name(at.segment),
                end: at.end,
                kept: recovery.kept,
                ..TornTail::default()
            });
        }
        store.recovered = store
            .index_frames(recovery.frames)
            .map_err(|e| failed_open("indexing blocks from the segment log", e))?;
        store
            .finish_seals()
            .map_err(|e| failed_open("finishing a seal a kill cut short", e))?;
        store
            .remove_dead_segments()
            .map_err(|e| failed_open("removing emptied segment files", e))?;
        if found_schema < SCHEMA_VERSION {
            if found_schema < 2 {
                store
                    .migrate_v1()
                    .map_err(|e| failed_open("migrating the store from schema version 1", e))?;
            }
            if found_schema < 3 {
                store
                    .migrate_inline()
                    .map_err(|e| failed_open("moving record blocks into segment files", e))?;
            }
            meta.insert(K_SCHEMA, &SCHEMA_VERSION.to_be_bytes())
                .map_err(|e| db_err(path, e))?;
            store.db.flush().map_err(|e| db_err(path, e))?;
        }
        Ok(store)
    }

    /// The sealed segments sled records, their files checked: a file without its record (a
    /// seal or retention rewrite that never committed) is deleted, a record without its
    /// file refuses the open.
    fn open_sealed(path: &Path, data: &sled::Tree) -> Result<sealed::Sealed, OpenError> {
        let dir = path.join(sealed::DIR);
        let mut segs = BTreeMap::new();
        for item in data.scan_prefix(K_SEALED) {
            let (k, v) = item.map_err(|e| db_err(path, e))?;
            let id = k.get(K_SEALED.len()..).and_then(read_u32);
            match (id, sealed::Seg::decode(&v)) {
                (Some(id), Some(seg)) => {
                    segs.insert(id, seg);
                }
                _ => {
                    return Err(OpenError::Db {
                        path: path.to_path_buf(),
                        reason: "a malformed sealed-segment record in the index".into(),
                    })
                }
            }
        }
        let mut found = std::collections::HashSet::new();
        if let Ok(list) = std::fs::read_dir(&dir) {
            for entry in list.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                let ours = sealed::parse_name(&name)
                    .is_some_and(|(id, gen)| segs.get(&id).is_some_and(|s| s.gen == gen));
                if ours {
                    found.insert(name);
                } else if sealed::parse_name(&name).is_some() || name.ends_with(".idx.tmp") {
                    std::fs::remove_file(entry.path()).map_err(|e| OpenError::Db {
                        path: path.to_path_buf(),
                        reason: format!("removing `{}`: {}", entry.path().display(), io_reason(&e)),
                    })?;
                }
            }
        }
        if let Some((id, seg)) = segs
            .iter()
            .find(|(id, s)| !found.contains(&sealed::file_name(**id, s.gen)))
        {
            return Err(OpenError::Db {
                path: path.to_path_buf(),
                reason: format!(
                    "the sealed index file `{}/{}` of segment {} is missing; `roadctx store repair --db {}` rebuilds the index from the segment files",
                    sealed::DIR,
                    sealed::file_name(*id, seg.gen),
                    segment::seg_name(*id),
                    path.display()
                ),
            });
        }
        Ok(sealed::Sealed::new(dir, segs))
    }

    /// sled's index entries in `lo..=hi` merged with the sealed segments' whose buckets
    /// overlap `buckets`, in key order.
    fn merged(&self, lo: Vec<u8>, hi: Vec<u8>, buckets: (i64, i64)) -> sealed::Merged {
        sealed::Merged::new(self.sealed.clone(), &self.data, lo, hi, buckets)
    }

    /// The index entry under `key` (of a block of `bucket`), in sled or a sealed file.
    fn index_get(&self, key: &[u8], bucket: i64) -> Result<Option<sled::IVec>, sled::Error> {
        if let Some(v) = self.data.get(key)? {
            return Ok(Some(v));
        }
        // sled first, the sealed segments after: an entry sealed meanwhile is in one of them
        let (_, segs) = self.sealed.snapshot();
        for (id, seg) in segs.iter().filter(|(_, s)| s.overlaps(bucket, bucket)) {
            let Some(file) = self.sealed.file_now(*id, seg).map_err(sealed_err)? else {
                continue;
            };
            if let Some(v) = file.get(key).map_err(sealed_err)? {
                return Ok(Some(v.into()));
            }
        }
        Ok(None)
    }

    fn sealed_key(segment: u32) -> Vec<u8> {
        let mut k = K_SEALED.to_vec();
        k.extend_from_slice(&segment.to_be_bytes());
        k
    }

    /// Removes the locators of blocks that a power cut took from the end of segment
    /// `segment` (its file is `len` bytes long): they were written but never synced, so never
    /// acknowledged. Their index entries stay and are skipped when read.
    fn drop_lost_blocks(&self, segment: u32, len: u64) -> Result<(u64, u64), WriteError> {
        let mut batch = sled::Batch::default();
        let (mut blocks, mut records, mut bytes) = (0u64, 0u64, 0u64);
        for item in self.data.scan_prefix(b"r") {
            let (k, v) = item.map_err(|e| self.failed(e))?;
            if let Some(l) = Locator::decode(&v).filter(|l| l.segment == segment && l.end() > len) {
                batch.remove(k);
                blocks += 1;
                records += u64::from(l.records);
                bytes += u64::from(l.len);
            }
        }
        for (key, lost) in [(K_RECORDS, records), (K_BYTES, bytes)] {
            let held = self.counter(key).map_err(|e| self.failed(e))?;
            batch.insert(key, &held.saturating_sub(lost).to_be_bytes());
        }
        let live = self.live_bytes(segment).map_err(|e| self.failed(e))?;
        batch.insert(
            &Self::live_key(segment)[..],
            &live.saturating_sub(bytes).to_be_bytes(),
        );
        batch.insert(K_POSITION, &Position { segment, end: len }.encode()[..]);
        self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
        self.flush()?;
        Ok((blocks, records))
    }

    /// Indexes blocks found in the segment log past the position the index recorded: they
    /// were acknowledged (their frames synced) but the index had not written their
    /// locators when the process stopped. Each gets its locator, index entries and counters
    /// back, in one atomic batch, flushed. Returns how many blocks were indexed.
    fn index_frames(&self, frames: Vec<Frame>) -> Result<u64, WriteError> {
        if frames.is_empty() {
            return Ok(0);
        }
        let mut batch = sled::Batch::default();
        let (mut n, mut records, mut bytes) = (0u64, 0u64, 0u64);
        let mut live: BTreeMap<u32, u64> = BTreeMap::new();
        for Frame { key, mut loc } in frames {
            let Some((_, id)) = parse_block_key(&key) else {
                continue; // not a block of this store's layout: left unindexed
            };
            if self.data.get(&key).map_err(|e| self.failed(e))?.is_some() {
                continue; // the index has it
            }
            let buf = self.segments.read(&loc).map_err(WriteError::Corrupt)?;
            let blk = Block::new(&buf).map_err(WriteError::Corrupt)?;
            loc.records = blk.len() as u32;
            for (h, p) in BlockIndex::of(&blk)?.heads {
                batch.insert(with_id(h, id), block::encode_index(Some(&loc), &p));
            }
            batch.insert(key, &loc.encode()[..]);
            *live.entry(loc.segment).or_default() += u64::from(loc.len);
            n += 1;
            records += blk.len() as u64;
            bytes += u64::from(loc.len);
        }
        for (key, add) in [(K_RECORDS, records), (K_BYTES, bytes)] {
            let held = self.counter(key).map_err(|e| self.failed(e))?;
            batch.insert(key, &(held + add).to_be_bytes());
        }
        for (seg, add) in live {
            let held = self.live_bytes(seg).map_err(|e| self.failed(e))?;
            batch.insert(&Self::live_key(seg)[..], &(held + add).to_be_bytes());
        }
        let pos = self.segments.position().map_err(seg_w)?;
        batch.insert(K_POSITION, &pos.encode()[..]);
        self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
        self.flush()?;
        Ok(n)
    }

    /// Blocks that opening the store indexed again from the segment log (acknowledged
    /// records whose index entries a crash had kept from the disk).
    pub fn recovered_blocks(&self) -> u64 {
        self.recovered
    }

    /// The torn end of a segment file that this open found and cut from the index (a
    /// write cut short by a kill, or a file shorter than the index recorded), if any; later
    /// opens do not see it again.
    pub fn torn_tail(&self) -> Option<&TornTail> {
        self.torn.as_ref()
    }

    /// The damaged blocks queries of this handle (and its clones) met and skipped since
    /// the store was opened, in segment order.
    pub fn damaged_blocks(&self) -> Vec<Damaged> {
        self.damaged
            .lock()
            .map(|d| d.values().cloned().collect())
            .unwrap_or_default()
    }

    fn note_damaged(&self, d: &Damaged, segment: u32) {
        if let Ok(mut all) = self.damaged.lock() {
            if all.len() < MAX_DAMAGED {
                all.entry((segment, d.offset)).or_insert_with(|| d.clone());
            }
        }
    }

    /// Deletes segment files before the current one that hold no live block (their last
    /// blocks were removed by retention, and the process stopped before deleting them).
    fn remove_dead_segments(&self) -> Result<(), WriteError> {
        let current = self.segments.position().map_err(seg_w)?.segment;
        for id in self.segments.ids().map_err(seg_w)? {
            if id < current && self.live_bytes(id).map_err(|e| self.failed(e))? == 0 {
                self.segments.remove(id).map_err(seg_w)?;
            }
        }
        Ok(())
    }

    fn live_key(segment: u32) -> [u8; 9] {
        let mut k = [0u8; 9];
        k[..5].copy_from_slice(K_LIVE);
        k[5..].copy_from_slice(&segment.to_be_bytes());
        k
    }

    fn live_bytes(&self, segment: u32) -> Result<u64, sled::Error> {
        self.counter(&Self::live_key(segment))
    }

    /// Moves blocks stored inline in sled (schema 2 and before) into segment files, 256
    /// blocks per atomic batch: a move cut short resumes at the next open, and every block is
    /// readable all along (the read path takes either form).
    fn migrate_inline(&self) -> Result<(), WriteError> {
        let mut inline = Vec::new();
        for item in self.data.scan_prefix(b"r") {
            let (k, v) = item.map_err(|e| self.failed(e))?;
            if Locator::decode(&v).is_none() {
                inline.push(k);
            }
        }
        for chunk in inline.chunks(256) {
            let mut keys = Vec::with_capacity(chunk.len());
            let mut blocks = Vec::with_capacity(chunk.len());
            for k in chunk {
                if let Some(v) = self.data.get(k).map_err(|e| self.failed(e))? {
                    keys.push(k.clone());
                    blocks.push(v.to_vec());
                }
            }
            let mut batch = sled::Batch::default();
            self.put_blocks(&mut batch, keys.iter().map(|k| &k[..]), &blocks)?;
            // (index entries keep their plain positions: queries then look the block up)
            self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
            self.flush()?;
        }
        Ok(())
    }

    /// Writes `blocks` to the segment files and adds their locators under `keys`, the
    /// segment's live bytes and the new write position to `batch`; returns the locators.
    fn put_blocks<'k>(
        &self,
        batch: &mut sled::Batch,
        keys: impl Iterator<Item = &'k [u8]>,
        blocks: &[Vec<u8>],
    ) -> Result<Vec<Locator>, WriteError> {
        if blocks.is_empty() {
            return Ok(Vec::new());
        }
        let keys: Vec<&[u8]> = keys.collect();
        let framed: Vec<(&[u8], &[u8])> = keys
            .iter()
            .zip(blocks)
            .map(|(k, b)| (*k, b.as_slice()))
            .collect();
        let (mut locs, pos) = self.segments.write(&framed).map_err(seg_w)?;
        let mut live: BTreeMap<u32, u64> = BTreeMap::new();
        for ((k, l), b) in keys.into_iter().zip(&mut locs).zip(blocks) {
            l.records = Block::new(b).map(|b| b.len() as u32).unwrap_or(0);
            batch.insert(k, &l.encode()[..]);
            *live.entry(l.segment).or_default() += u64::from(l.len);
        }
        for (seg, add) in live {
            let held = self.live_bytes(seg).map_err(|e| self.failed(e))?;
            batch.insert(&Self::live_key(seg)[..], &(held + add).to_be_bytes());
        }
        batch.insert(K_POSITION, &pos.encode()[..]);
        Ok(locs)
    }

    /// Reads the entries at `positions` (ascending) of the block at `loc` whose rounded
    /// position in the table passes `maybe`, and hands each to `f` with the buffer it lies
    /// in: first the block's table, then one read per run of nearby entries, each entry
    /// checked against its own CRC. A block whose wanted entries
    /// cover most of it, or that predates entry CRCs, is read whole (its CRC checked).
    fn read_entries(
        &self,
        loc: &Locator,
        positions: &[u32],
        maybe: impl Fn(f32, f32) -> bool,
        mut f: impl FnMut(&Arc<Vec<u8>>, RawEntry<'_>) -> Result<(), QueryError>,
    ) -> Result<(), QueryError> {
        /// Entries closer than this are read in one run.
        const GAP: usize = 4096;
        let corrupt = QueryError::Corrupt;
        let (count, len) = (loc.records as usize, loc.len as usize);
        let head_len = block::head_bytes(count);
        let head = if positions.is_empty() || head_len > len {
            None
        } else {
            Some(self.segments.read_part(loc, 0, head_len).map_err(corrupt)?)
        };
        let table = match &head {
            Some(h) => block::Table::new(h, count, len).map_err(corrupt)?,
            None => None,
        };
        let spans: Vec<(usize, usize, u32)> = match &table {
            Some(t) => positions
                .iter()
                .filter(|&&p| {
                    t.position(p as usize)
                        .is_none_or(|(lat, lon)| maybe(lat, lon))
                })
                .map(|&p| t.entry(p as usize))
                .collect::<Result<_, _>>()
                .map_err(corrupt)?,
            None => Vec::new(),
        };
        if table.is_some() && spans.is_empty() {
            return Ok(());
        }
        let needed: usize = spans.iter().map(|(a, b, _)| b - a).sum();
        if table.is_none() || needed * 2 > len - head_len {
            if positions.is_empty() {
                return Ok(());
            }
            let buf = self.segments.read(loc).map_err(corrupt)?;
            let blk = Block::new(&buf).map_err(corrupt)?;
            for &p in positions {
                f(&buf, blk.raw(p as usize).map_err(corrupt)?)?;
            }
            return Ok(());
        }
        let mut i = 0;
        while i < spans.len() {
            let (start, mut end, _) = spans[i];
            let mut j = i + 1;
            while j < spans.len() && spans[j].0 >= end && spans[j].0 - end < GAP {
                end = spans[j].1;
                j += 1;
            }
            let buf = Arc::new(
                self.segments
                    .read_part(loc, start as u64, end - start)
                    .map_err(corrupt)?,
            );
            for &(s, e, crc) in &spans[i..j] {
                let bytes = buf.get(s - start..e - start).unwrap_or_default();
                if crc32fast::hash(bytes) != crc {
                    return Err(QueryError::Corrupt(format!(
                        "a record at byte {} of segment {} fails its checksum",
                        loc.offset + s as u64,
                        loc.segment
                    )));
                }
                f(&buf, block::entry_at(&buf, s - start).map_err(corrupt)?)?;
            }
            i = j;
        }
        Ok(())
    }

    /// The bytes of a block from its sled value: a locator (read from its segment file,
    /// checksum verified) or, in a store not yet migrated, the block itself.
    fn load(&self, v: &[u8]) -> Result<Arc<Vec<u8>>, String> {
        match Locator::decode(v) {
            Some(l) => self.segments.read(&l),
            None => Ok(Arc::new(v.to_vec())),
        }
    }

    /// Rewrites a schema-1 store (block keys `r · bucket · seq`, index suffixes
    /// `bucket · seq`) into the grouped layout, a few hundred blocks per atomic batch: a
    /// migration cut short resumes at the next open, and no record is ever absent.
    fn migrate_v1(&self) -> Result<(), WriteError> {
        const OLD_ID: usize = 16;
        let mut old_keys = Vec::new();
        for k in self.data.scan_prefix(b"r").keys() {
            let k = k.map_err(|e| self.failed(e))?;
            if k.len() == 1 + OLD_ID {
                old_keys.push(k);
            }
        }
        for chunk in old_keys.chunks(256) {
            let mut batch = sled::Batch::default();
            for k in chunk {
                let Some(v) = self.data.get(k).map_err(|e| self.failed(e))? else {
                    continue;
                };
                let old = &k[1..];
                let bad = || WriteError::Corrupt("malformed schema-1 block key".into());
                let bucket = dec_i64(&old[..8]).ok_or_else(bad)?;
                let seq = u64::from_be_bytes(old[8..16].try_into().map_err(|_| bad())?);
                let index = BlockIndex::of(&Block::new(&v).map_err(WriteError::Corrupt)?)?;
                let id = BlockId {
                    bucket,
                    seq,
                    cell: index.first_cell,
                };
                for (head, p) in index.heads {
                    let mut old_key = head.clone();
                    old_key.extend_from_slice(old);
                    batch.remove(old_key);
                    batch.insert(with_id(head, id), block::encode_positions(&p));
                }
                batch.insert(&self.block_key(id)[..], v.clone());
                batch.remove(k.clone());
            }
            self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
        }
        self.flush()
    }

    /// The directory this store lives in.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn bucket_of(&self, ts_us: i64) -> i64 {
        ts_us
            .div_euclid(self.bucket_us)
            .checked_mul(self.bucket_us)
            .unwrap_or(i64::MIN)
    }

    /// The records of a batch by time bucket.
    fn by_bucket<'a>(&self, records: &'a [NewRecord]) -> BTreeMap<i64, Vec<&'a NewRecord>> {
        let mut out: BTreeMap<i64, Vec<&NewRecord>> = BTreeMap::new();
        for r in records {
            out.entry(self.bucket_of(r.key.ts_us)).or_default().push(r);
        }
        out
    }

    fn group_of(&self, bucket: i64) -> i64 {
        bucket
            .div_euclid(self.group_us)
            .checked_mul(self.group_us)
            .unwrap_or(i64::MIN)
    }

    fn block_key(&self, id: BlockId) -> [u8; BLOCK_KEY_BYTES] {
        block_key(self.group_of(id.bucket), id)
    }

    /// Writes a batch of records and their index entries atomically, then syncs the
    /// segment log: when this returns `Ok`, every record of the batch is durable (one
    /// fsync; the index follows in the background, see [`StoreConfig::index_flush_ms`]).
    pub fn put_batch(&self, records: &[NewRecord]) -> Result<BatchStats, WriteError> {
        let stats = self.write_batch(records)?;
        self.segments.sync().map_err(seg_w)?;
        Ok(stats)
    }

    /// Writes a batch atomically like [`Store::put_batch`] but does not wait for the disk:
    /// the batch is visible to queries at once and durable after the next
    /// [`Store::flush`]. This is group commit for a per-frame writer: frames are written
    /// as they come and one thread flushes every few tens of milliseconds, so a frame does
    /// not wait for an fsync; what counts as accepted is what a flush has covered.
    pub fn write_batch(&self, records: &[NewRecord]) -> Result<BatchStats, WriteError> {
        let mut recent = self
            .recent
            .lock()
            .map_err(|_| WriteError::Db("writer lock poisoned".into()))?;
        let by_bucket = self.by_bucket(records);
        let mut batch = sled::Batch::default();
        let mut stats = BatchStats::default();
        let mut bytes = 0u64;
        let mut fresh_prints: Vec<(i64, u64, BlockId, u32)> = Vec::new();
        let mut block_keys: Vec<[u8; BLOCK_KEY_BYTES]> = Vec::new();
        let mut block_values: Vec<Vec<u8>> = Vec::new();
        let mut index_entries: Vec<(usize, Vec<u8>, BlockId, Vec<u32>)> = Vec::new();
        for (bucket, recs) in by_bucket {
            recent.load(self, bucket)?;
            // each kept entry with its fingerprint, computed once
            let mut kept: Vec<(EntryRef<'_>, u64)> = Vec::with_capacity(recs.len());
            let mut seen_here: FpMap<Hits<usize>> =
                FpMap::with_capacity_and_hasher(recs.len(), Default::default());
            for r in recs {
                let e = r.entry();
                let fp = fingerprint(&e);
                let dup_here = seen_here
                    .get(&fp)
                    .is_some_and(|v| v.as_slice().iter().any(|&i| same(&kept[i].0, &e)));
                if dup_here || recent.contains(self, bucket, fp, &e)? {
                    stats.duplicates += 1;
                    continue;
                }
                add_hit(&mut seen_here, fp, kept.len());
                kept.push((e, fp));
            }
            if kept.is_empty() {
                continue;
            }
            // Cluster the bucket's records by spatial cell, then pack neighbouring cells
            // into blocks of about BLOCK_TARGET_BYTES: an object's second of history and
            // the records near a point then sit in one or a few small blocks.
            let mut clustered: Vec<((u32, u32), EntryRef<'_>, u64)> = kept
                .into_iter()
                .map(|(e, fp)| (cell_of(e.lat, e.lon), e, fp))
                .collect();
            clustered.sort_by(|(ca, a, _), (cb, b, _)| {
                (ca, a.ts_us, a.object, a.line).cmp(&(cb, b.ts_us, b.object, b.line))
            });
            let mut from = 0;
            while from < clustered.len() {
                let mut to = from;
                let mut size = 0usize;
                while to < clustered.len() {
                    let cell = clustered[to].0;
                    // a cell is never split across blocks
                    while to < clustered.len() && clustered[to].0 == cell {
                        size += block::entry_bytes(&clustered[to].1);
                        to += 1;
                    }
                    if size >= BLOCK_TARGET_BYTES {
                        break;
                    }
                }
                let cell = clustered[from].0;
                let group = &mut clustered[from..to];
                from = to;
                // block order: an object's (and a cell's) records of the bucket side by
                // side, so an indexed query reads short runs of the block
                group.sort_by(|(ca, a, _), (cb, b, _)| {
                    (ca, a.object, a.ts_us, a.line).cmp(&(cb, b.object, b.ts_us, b.line))
                });
                let id = BlockId {
                    bucket,
                    seq: self.next_id().map_err(|e| self.failed(e))?,
                    cell,
                };
                let mut objects: BTreeMap<&str, Vec<u32>> = BTreeMap::new();
                let mut classes: BTreeMap<&str, Vec<u32>> = BTreeMap::new();
                let mut cells: BTreeMap<(u32, u32), Vec<u32>> = BTreeMap::new();
                for (i, (cell, e, fp)) in group.iter().enumerate() {
                    let i = i as u32;
                    objects.entry(e.object).or_default().push(i);
                    classes.entry(e.class).or_default().push(i);
                    cells.entry(*cell).or_default().push(i);
                    fresh_prints.push((bucket, *fp, id, i));
                }
                let entries: Vec<EntryRef<'_>> = group.iter().map(|(_, e, _)| *e).collect();
                let value = block::encode(&entries);
                bytes += value.len() as u64;
                stats.inserted += entries.len() as u64;
                let n = block_values.len();
                block_keys.push(self.block_key(id));
                block_values.push(value);
                let heads = objects
                    .into_iter()
                    .map(|(o, p)| (named_prefix(b'o', o), p))
                    .chain(classes.into_iter().map(|(c, p)| (named_prefix(b'c', c), p)))
                    .chain(cells.into_iter().map(|(c, p)| (cell_prefix(c), p)));
                index_entries.extend(heads.map(|(h, p)| (n, h, id, p)));
            }
        }
        if stats.inserted > 0 {
            let locs =
                self.put_blocks(&mut batch, block_keys.iter().map(|k| &k[..]), &block_values)?;
            // index entries carry their block's locator: an indexed query reads the block
            // without looking its key up. A name's entry of a bucket is extended by the
            // bucket's later blocks (up to MAX_PARTS), so the index grows by about one key
            // per name and second, not one per block (per record, for a daemon writing
            // every 50 ms).
            let mut touched: HashMap<(Vec<u8>, i64), OpenEntry> = HashMap::new();
            for (n, head, id, p) in index_entries {
                let Some(loc) = locs.get(n) else {
                    batch.insert(with_id(head, id), block::encode_index(None, &p));
                    continue;
                };
                let slot = (head, id.bucket);
                let open = match touched.remove(&slot) {
                    Some(o) => Some(o),
                    None => recent.open.get(&slot).cloned(),
                };
                // an entry names blocks of one segment file: sealing a segment then moves
                // whole entries (a bucket that a segment change cuts gets a new key)
                let entry = match open {
                    Some(mut o) if o.parts < MAX_PARTS && o.single.0.segment == loc.segment => {
                        block::push_part(&mut o.value, id, loc, &p);
                        o.parts += 1;
                        o
                    }
                    _ => {
                        let mut value = Vec::new();
                        block::push_part(&mut value, id, loc, &p);
                        OpenEntry {
                            key: with_id(slot.0.clone(), id),
                            value,
                            parts: 1,
                            single: (*loc, p),
                        }
                    }
                };
                touched.insert(slot, entry);
            }
            for o in touched.values() {
                let v = if o.parts == 1 {
                    block::encode_index(Some(&o.single.0), &o.single.1)
                } else {
                    block::encode_parts(&o.value)
                };
                batch.insert(&o.key[..], v);
            }
            let recs = self.counter(K_RECORDS).map_err(|e| self.failed(e))? + stats.inserted;
            let b = self.counter(K_BYTES).map_err(|e| self.failed(e))? + bytes;
            batch.insert(K_RECORDS, &recs.to_be_bytes());
            batch.insert(K_BYTES, &b.to_be_bytes());
            if let Err(e) = self.data.apply_batch(batch) {
                recent.open.clear();
                return Err(self.failed(e));
            }
            recent.keep_open(touched, self.bucket_us);
        }
        for (bucket, fp, id, pos) in fresh_prints {
            recent.add(bucket, fp, id, pos);
        }
        self.seal_closed()?;
        Ok(stats)
    }

    /// Seals the segments the writer has moved past (at most [`SEAL_AT_ONCE`] a call):
    /// their index entries are written into one sealed index file each ([`sealed`]), one
    /// sled batch records them as sealed, then the entries leave sled in small batches
    /// ([`Store::drop_sealed_entries`]). Runs under the writer
    /// lock, so no entry of those segments changes meanwhile; looks only when the current
    /// segment changed since the last look.
    fn seal_closed(&self) -> Result<(), WriteError> {
        use std::sync::atomic::Ordering::SeqCst;
        let current = self.segments.position().map_err(seg_w)?.segment;
        if self.sealed_through.load(SeqCst) == current {
            return Ok(());
        }
        let done = self.sealed.ids();
        let todo: BTreeSet<u32> = self
            .segments
            .ids()
            .map_err(seg_w)?
            .into_iter()
            .filter(|id| *id < current && !done.contains(id))
            .take(SEAL_AT_ONCE)
            .collect();
        if todo.is_empty() {
            self.sealed_through.store(current, SeqCst);
            return Ok(());
        }
        let (files, edits) = self.seal_scan(&todo)?;
        let mut segs = Vec::new();
        let mut batch = sled::Batch::default();
        for (id, mut entries) in files {
            entries.sort_by(|a, b| a.0.cmp(&b.0));
            let (first, last) = sealed::write(self.sealed.dir(), id, 0, &entries).map_err(|e| {
                WriteError::Db(format!("writing a sealed index: {}", io_reason(&e)))
            })?;
            let seg = sealed::Seg::new(0, first, last);
            batch.insert(Self::sealed_key(id), &seg.encode()[..]);
            batch.insert(Self::sealing_key(id), &[][..]);
            segs.push((id, seg));
        }
        // the records commit the seal; readers see the files before sled drops the entries
        // (an entry in both is read once)
        self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
        self.sealed.update(segs, &[]);
        self.drop_sealed_entries(&todo, edits)
    }

    /// Takes the entries of sealed segments `segs` out of sled (`edits`, from
    /// [`Store::seal_scan`]) in batches of [`SEAL_STEP`] keys, then their `\0sealing` marks.
    /// A kill midway leaves entries in both places, which queries read once; the next open
    /// finishes the job ([`Store::finish_seals`]).
    fn drop_sealed_entries(
        &self,
        segs: &BTreeSet<u32>,
        edits: Vec<Edit>,
    ) -> Result<(), WriteError> {
        for chunk in edits.chunks(SEAL_STEP) {
            let mut batch = sled::Batch::default();
            for (k, v) in chunk {
                match v {
                    Some(v) => batch.insert(k.clone(), v.as_slice()),
                    None => batch.remove(k.clone()),
                }
            }
            self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
        }
        let mut batch = sled::Batch::default();
        for id in segs {
            batch.remove(Self::sealing_key(*id));
        }
        self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
        Ok(())
    }

    /// Finishes the seals a kill cut short (their `\0sealing` marks are still there): the
    /// entries of those segments left in sled go.
    fn finish_seals(&self) -> Result<(), WriteError> {
        let mut segs = BTreeSet::new();
        for k in self.data.scan_prefix(K_SEALING).keys() {
            let k = k.map_err(|e| self.failed(e))?;
            if let Some(id) = k.get(K_SEALING.len()..).and_then(read_u32) {
                segs.insert(id);
            }
        }
        if segs.is_empty() {
            return Ok(());
        }
        let (_, edits) = self.seal_scan(&segs)?;
        self.drop_sealed_entries(&segs, edits)
    }

    /// What sealing `segs` moves: each one's entries (unsorted), and the sled edits that
    /// take them out (removals, and the pieces of an older build's entry spanning segments
    /// that stay in sled), in the order to apply them.
    #[allow(clippy::type_complexity)]
    fn seal_scan(
        &self,
        segs: &BTreeSet<u32>,
    ) -> Result<(BTreeMap<u32, Vec<sealed::Entry>>, Vec<Edit>), WriteError> {
        let mut files: BTreeMap<u32, Vec<sealed::Entry>> =
            segs.iter().map(|id| (*id, Vec::new())).collect();
        let mut edits: Vec<Edit> = Vec::new();
        for item in self.data.iter() {
            let (k, v) = item.map_err(|e| self.failed(e))?;
            match k.first() {
                Some(b'r') => {
                    if let Some(l) = Locator::decode(&v) {
                        if let Some(f) = files.get_mut(&l.segment) {
                            f.push((k.to_vec(), v.to_vec()));
                            edits.push((k, None));
                        }
                    }
                }
                Some(b'o' | b'c' | b'g') => {
                    let Ok(value) = block::decode_index_value(&v) else {
                        continue; // left in sled, where a query reports it
                    };
                    match value {
                        IndexValue::One(Some(l), _) => {
                            if let Some(f) = files.get_mut(&l.segment) {
                                f.push((k.to_vec(), v.to_vec()));
                                edits.push((k, None));
                            }
                        }
                        IndexValue::One(None, _) => {} // a block sled still holds inline
                        IndexValue::Parts(parts) => {
                            let one = parts.first().map(|p| p.loc.segment);
                            if parts.iter().all(|p| Some(p.loc.segment) == one) {
                                if let Some(f) = one.and_then(|s| files.get_mut(&s)) {
                                    f.push((k.to_vec(), v.to_vec()));
                                    edits.push((k, None));
                                }
                                continue;
                            }
                            // written by an older build, across segment files: split by
                            // segment, each piece under its first block's key
                            if !parts.iter().any(|p| files.contains_key(&p.loc.segment)) {
                                continue;
                            }
                            let Some(head) = k.len().checked_sub(block::ID_BYTES).map(|n| &k[..n])
                            else {
                                continue;
                            };
                            let Some(bucket) = sealed::key_bucket(&k) else {
                                continue;
                            };
                            let mut pieces: BTreeMap<u32, Vec<&block::Part>> = BTreeMap::new();
                            for p in &parts {
                                pieces.entry(p.loc.segment).or_default().push(p);
                            }
                            edits.push((k.clone(), None));
                            for (seg, ps) in pieces {
                                let id = BlockId {
                                    bucket,
                                    seq: ps[0].seq,
                                    cell: ps[0].cell,
                                };
                                let key = with_id(head.to_vec(), id);
                                let value = if ps.len() == 1 {
                                    block::encode_index(Some(&ps[0].loc), &ps[0].positions)
                                } else {
                                    let mut raw = Vec::new();
                                    for p in &ps {
                                        let pid = BlockId {
                                            bucket,
                                            seq: p.seq,
                                            cell: p.cell,
                                        };
                                        block::push_part(&mut raw, pid, &p.loc, &p.positions);
                                    }
                                    block::encode_parts(&raw)
                                };
                                match files.get_mut(&seg) {
                                    Some(f) => f.push((key, value)),
                                    None => edits.push((key.into(), Some(value))),
                                }
                            }
                        }
                    }
                }
                _ => {}
            }
        }
        Ok((files, edits))
    }

    fn sealing_key(segment: u32) -> Vec<u8> {
        let mut k = K_SEALING.to_vec();
        k.extend_from_slice(&segment.to_be_bytes());
        k
    }

    /// The next store-wide sequence number (blocks, outbox entries).
    fn next_id(&self) -> Result<u64, sled::Error> {
        Ok(self.seq_base.saturating_add(self.db.generate_id()?))
    }

    fn counter(&self, key: &[u8]) -> Result<u64, sled::Error> {
        Ok(self
            .data
            .get(key)?
            .as_deref()
            .and_then(read_u64)
            .unwrap_or(0))
    }

    /// Counters and the size on disk.
    pub fn stats(&self) -> Result<StoreStats, QueryError> {
        Ok(StoreStats {
            records: self.counter(K_RECORDS).map_err(q)?,
            record_bytes: self.counter(K_BYTES).map_err(q)?,
            events: self.events.scan_prefix(b"i").count() as u64,
            disk_bytes: self.db.size_on_disk().map_err(q)?
                + sealed::disk_bytes(self.sealed.dir())
                + self
                    .segments
                    .disk_bytes()
                    .map_err(|e| QueryError::Db(io_reason(&e)))?,
        })
    }

    /// Runs a history query; results are produced lazily, bucket by bucket.
    pub fn query(&self, query: &Query) -> Result<QueryIter, QueryError> {
        if let (Some(f), Some(t)) = (query.from_us, query.to_us) {
            if f > t {
                return Err(QueryError::Invalid("`from` is after `to`".into()));
            }
        }
        if let Some(n) = &query.near {
            let ok = n.radius_m.is_finite()
                && n.radius_m >= 0.0
                && (-90.0..=90.0).contains(&n.lat)
                && (-180.0..=180.0).contains(&n.lon);
            if !ok {
                return Err(QueryError::Invalid(
                    "`near` needs a latitude in -90..90, a longitude in -180..180 and a radius ≥ 0 m".into(),
                ));
            }
        }
        let from_b = query.from_us.map(|t| self.bucket_of(t)).unwrap_or(i64::MIN);
        let to_b = query
            .to_us
            .map(|t| self.bucket_of(t.saturating_sub(1)))
            .unwrap_or(i64::MAX);
        let mut picked: Option<Vec<Picked>> = None;
        if let Some(obj) = &query.object {
            picked = Some(self.index(&named_prefix(b'o', obj), from_b, to_b)?);
        } else if let Some(cells) = query.near.as_ref().and_then(cells_covering) {
            let mut all: BTreeMap<BlockId, (Option<Locator>, Vec<u32>)> = BTreeMap::new();
            for c in cells {
                for (id, loc, p) in self.index(&cell_prefix(c), from_b, to_b)? {
                    let slot = all.entry(id).or_insert((loc, Vec::new()));
                    slot.1.extend(p);
                }
            }
            picked = Some(
                all.into_iter()
                    .map(|(id, (loc, mut p))| {
                        p.sort_unstable();
                        p.dedup();
                        (id, loc, p)
                    })
                    .collect(),
            );
        } else if let Some(class) = &query.class {
            picked = Some(self.index(&named_prefix(b'c', class), from_b, to_b)?);
        }
        let source = match picked {
            Some(m) => Source::Keys(
                m.into_iter()
                    .map(|(id, loc, p)| (id, loc, Some(p)))
                    .collect(),
            ),
            None => {
                let lo = group_prefix(self.group_of(from_b)).to_vec();
                let mut hi = group_prefix(self.group_of(to_b)).to_vec();
                hi.extend_from_slice(&[0xFF; BLOCK_KEY_BYTES]);
                Source::Scan {
                    iter: Box::new(self.merged(lo, hi, (from_b, to_b))),
                    from_b,
                    to_b,
                }
            }
        };
        Ok(QueryIter {
            store: self.clone(),
            query: query.clone(),
            source,
            pending: None,
            group: BTreeMap::new(),
            out: VecDeque::new(),
            emitted: 0,
            done: false,
            near_box: query.near.as_ref().and_then(near_box),
            inner_box: query.near.as_ref().and_then(inner_box),
            damaged: Vec::new(),
        })
    }

    /// Reads an index whose keys are `prefix · bucket · seq · cell` for buckets in
    /// `from_b..=to_b`.
    fn index(&self, prefix: &[u8], from_b: i64, to_b: i64) -> Result<Vec<Picked>, QueryError> {
        let lo = with_id(
            prefix.to_vec(),
            BlockId {
                bucket: from_b,
                seq: 0,
                cell: (0, 0),
            },
        );
        let hi = with_id(
            prefix.to_vec(),
            BlockId {
                bucket: to_b,
                seq: u64::MAX,
                cell: (u32::MAX, u32::MAX),
            },
        );
        // keys `prefix · bucket · seq · cell` come in time order, one per block or (an
        // entry the writer extended) one per several blocks of the key's bucket
        let mut out = Vec::new();
        for item in self.merged(lo, hi, (from_b, to_b)) {
            let (k, v) = item.map_err(q)?;
            let id = k
                .get(prefix.len()..)
                .and_then(BlockId::from_bytes)
                .ok_or_else(|| corrupt("index key"))?;
            match block::decode_index_value(&v).map_err(QueryError::Corrupt)? {
                IndexValue::One(loc, p) => out.push((id, loc, p)),
                IndexValue::Parts(parts) => out.extend(parts.into_iter().map(|pt| {
                    let id = BlockId {
                        bucket: id.bucket,
                        seq: pt.seq,
                        cell: pt.cell,
                    };
                    (id, Some(pt.loc), pt.positions)
                })),
            }
        }
        Ok(out)
    }

    /// The block keys and locators of key group `group`, sled's and the sealed segments'.
    fn group_blocks(&self, group: i64) -> sealed::Merged {
        let lo = group_prefix(group).to_vec();
        let mut hi = lo.clone();
        hi.extend_from_slice(&[0xFF; BLOCK_KEY_BYTES]);
        let last = group.saturating_add(self.group_us.saturating_sub(1));
        self.merged(lo, hi, (group, last))
    }

    /// Ids, locators (`None` for a block still inline in sled) and bytes of the blocks of
    /// one key group.
    #[allow(clippy::type_complexity)]
    fn blocks_of_group(
        &self,
        group: i64,
    ) -> Result<Vec<(BlockId, Option<Locator>, Arc<Vec<u8>>)>, WriteError> {
        let mut out = Vec::new();
        for item in self.group_blocks(group) {
            let (k, v) = item.map_err(|e| self.failed(e))?;
            let (_, id) =
                parse_block_key(&k).ok_or_else(|| WriteError::Corrupt("block key".into()))?;
            let bytes = self.load(&v).map_err(WriteError::Corrupt)?;
            out.push((id, Locator::decode(&v), bytes));
        }
        Ok(out)
    }

    /// Removes whole blocks by age (relative to `now_us`) and then by size, oldest first,
    /// with their index entries. Age retention is bucket-exact: every block of a bucket older
    /// than the cutoff's bucket goes, no other.
    ///
    /// The pass runs in small steps, each one atomic batch (at most one bucket and 256
    /// blocks), flushed before the segment files it emptied are
    /// deleted; the pass ends with a flush.
    /// A step reads its blocks (to name their index entries) before it takes the writer
    /// lock and holds the lock only to check that they are still there, rewrite the index
    /// entries and apply the batch: a writer waits for one step at most, not for the pass.
    pub fn retain(&self, policy: &Retention, now_us: i64) -> Result<RetentionStats, WriteError> {
        self.retain_steps(policy, now_us, |_| {})
    }

    /// [`Store::retain`], calling `between` after every step with the pass's totals so far
    /// (the writer lock is free then).
    fn retain_steps(
        &self,
        policy: &Retention,
        now_us: i64,
        mut between: impl FnMut(&RetentionStats),
    ) -> Result<RetentionStats, WriteError> {
        let mut stats = RetentionStats::default();
        if let Some(age) = policy.max_age_us {
            let cutoff = self.bucket_of(now_us.saturating_sub(age));
            for (id, seg) in self.sealed.snapshot().1 {
                if seg.first_bucket < cutoff {
                    self.cut_sealed(id, &seg, cutoff, &mut stats)?;
                    between(&stats);
                }
            }
            loop {
                let removed =
                    self.remove_oldest(|id, _| id.bucket < cutoff, &mut stats, &mut between)?;
                if removed == 0 {
                    break;
                }
            }
        }
        if let Some(cap) = policy.max_bytes {
            // the sealed segments hold the oldest history: whole buckets of theirs first
            for (id, seg) in self.sealed.snapshot().1 {
                let held = self.counter(K_BYTES).map_err(|e| self.failed(e))?;
                if held <= cap {
                    break;
                }
                let cutoff = self.sealed_cutoff(id, &seg, held - cap)?;
                self.cut_sealed(id, &seg, cutoff, &mut stats)?;
                between(&stats);
            }
            loop {
                let held = self.counter(K_BYTES).map_err(|e| self.failed(e))?;
                if held <= cap {
                    break;
                }
                let excess = held - cap;
                let mut freed = 0u64;
                let keep_going = |_, len: usize| {
                    let go = freed < excess;
                    freed += len as u64;
                    go
                };
                let removed = self.remove_oldest(keep_going, &mut stats, &mut between)?;
                if removed == 0 {
                    break;
                }
            }
        }
        if let Some(age) = policy.events_max_age_us {
            self.retain_events(now_us.saturating_sub(age), &mut stats, &mut between)?;
        }
        if stats.blocks > 0 || stats.events > 0 {
            self.flush()?;
        }
        Ok(stats)
    }

    /// The bucket before which sealed segment `id` must lose its blocks to free `excess`
    /// bytes (past its last bucket when the whole segment must go).
    fn sealed_cutoff(&self, id: u32, seg: &sealed::Seg, excess: u64) -> Result<i64, WriteError> {
        let mut per_bucket: BTreeMap<i64, u64> = BTreeMap::new();
        for (bucket, l) in self.sealed_blocks(id, seg, i64::MIN, i64::MAX)? {
            *per_bucket.entry(bucket).or_default() += u64::from(l.len);
        }
        let mut freed = 0u64;
        for (bucket, bytes) in per_bucket {
            if freed >= excess {
                return Ok(bucket);
            }
            freed += bytes;
        }
        Ok(seg.last_bucket.saturating_add(1))
    }

    /// The block locators of sealed segment `id` in buckets `from..to` (those before its
    /// first bucket are gone already).
    fn sealed_blocks(
        &self,
        id: u32,
        seg: &sealed::Seg,
        from: i64,
        to: i64,
    ) -> Result<Vec<(i64, Locator)>, WriteError> {
        let from = from.max(seg.first_bucket);
        if from >= to {
            return Ok(Vec::new());
        }
        let file = self.sealed.file(id, seg).map_err(WriteError::Corrupt)?;
        let lo = group_prefix(self.group_of(from)).to_vec();
        let mut hi = group_prefix(self.group_of(to.saturating_sub(1))).to_vec();
        hi.extend_from_slice(&[0xFF; BLOCK_KEY_BYTES]);
        let mut out = Vec::new();
        for item in file.range(lo, hi) {
            let (k, v) = item.map_err(WriteError::Corrupt)?;
            if let (Some((_, bid)), Some(l)) = (parse_block_key(&k), Locator::decode(&v)) {
                if (from..to).contains(&bid.bucket) {
                    out.push((bid.bucket, l));
                }
            }
        }
        Ok(out)
    }

    /// Removes from sealed segment `id` every block of a bucket before `cutoff`: the whole
    /// segment (its segment file, sealed file and record) once its last bucket is before the
    /// cutoff, else by raising its first bucket in its record, below which its file's
    /// entries count as removed (the file is not written again). One atomic batch with the
    /// counters, under the writer lock; a whole segment's files go after it is flushed.
    fn cut_sealed(
        &self,
        id: u32,
        seg: &sealed::Seg,
        cutoff: i64,
        stats: &mut RetentionStats,
    ) -> Result<(), WriteError> {
        if seg.first_bucket >= cutoff {
            return Ok(());
        }
        let whole = seg.last_bucket < cutoff;
        let gone = self.sealed_blocks(id, seg, seg.first_bucket, cutoff)?;
        let blocks = gone.len() as u64;
        let records: u64 = gone.iter().map(|(_, l)| u64::from(l.records)).sum();
        let bytes: u64 = gone.iter().map(|(_, l)| u64::from(l.len)).sum();
        let mut recent = self
            .recent
            .lock()
            .map_err(|_| WriteError::Db("writer lock poisoned".into()))?;
        let mut batch = sled::Batch::default();
        let recs = self.counter(K_RECORDS).map_err(|e| self.failed(e))?;
        let held = self.counter(K_BYTES).map_err(|e| self.failed(e))?;
        batch.insert(K_RECORDS, &recs.saturating_sub(records).to_be_bytes());
        batch.insert(K_BYTES, &held.saturating_sub(bytes).to_be_bytes());
        if whole {
            batch.remove(Self::sealed_key(id));
            batch.remove(&Self::live_key(id)[..]);
            self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
            self.sealed.update([], &[id]);
        } else {
            let cut = sealed::Seg::new(seg.gen, cutoff, seg.last_bucket);
            batch.insert(Self::sealed_key(id), &cut.encode()[..]);
            self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
            self.sealed.update([(id, cut)], &[]);
        }
        recent.forget_before(cutoff);
        drop(recent);
        if whole {
            // durable before the files go: no durable record may name a deleted file
            self.flush()?;
            let _ = std::fs::remove_file(self.sealed.dir().join(sealed::file_name(id, seg.gen)));
            self.segments.remove(id).map_err(seg_w)?;
        }
        stats.blocks += blocks;
        stats.records += records;
        Ok(())
    }

    /// Removes the events whose latest transition is before `cutoff_us`, in steps of at most
    /// `RETAIN_STEP_EVENTS`. An id's row goes only while it still names the removed
    /// transition (compare and swap): the daemon's worker may store a newer one for the id at
    /// the same moment, and that one stays. A crash between the two leaves a row without its
    /// id entry, which the next pass removes.
    fn retain_events(
        &self,
        cutoff_us: i64,
        stats: &mut RetentionStats,
        between: &mut impl FnMut(&RetentionStats),
    ) -> Result<(), WriteError> {
        let hi = event_key(cutoff_us, "");
        loop {
            let mut step = Vec::new();
            for k in self.events.range(b"e".to_vec()..hi.clone()).keys() {
                step.push(k.map_err(|e| self.failed(e))?);
                if step.len() >= RETAIN_STEP_EVENTS {
                    break;
                }
            }
            if step.is_empty() {
                return Ok(());
            }
            let mut batch = sled::Batch::default();
            for k in &step {
                let (Some(ts), Some(id)) = (k.get(1..9).and_then(dec_i64), k.get(9..)) else {
                    return Err(WriteError::Corrupt("event key".into()));
                };
                let mut ik = b"i".to_vec();
                ik.extend_from_slice(id);
                // Err(_) inside: the id names a newer transition now; it keeps its row
                let _ = self
                    .events
                    .compare_and_swap(ik, Some(&ts.to_be_bytes()[..]), None::<&[u8]>)
                    .map_err(|e| self.failed(e))?;
                batch.remove(k.clone());
            }
            self.events.apply_batch(batch).map_err(|e| self.failed(e))?;
            stats.events += step.len() as u64;
            between(stats);
        }
    }

    /// Removes blocks of the oldest key group in time order (bucket, then sequence) while
    /// `keep_going(id, block_len)` says so, in steps of at most one bucket and
    /// `RETAIN_STEP_BLOCKS` blocks, each one atomic batch; adds what went to `stats` and
    /// calls `between` after each step. Returns the blocks removed.
    fn remove_oldest(
        &self,
        mut keep_going: impl FnMut(BlockId, usize) -> bool,
        stats: &mut RetentionStats,
        between: &mut impl FnMut(&RetentionStats),
    ) -> Result<u64, WriteError> {
        let Some(first) = self.data.scan_prefix(b"r").keys().next() else {
            return Ok(0);
        };
        let first = first.map_err(|e| self.failed(e))?;
        let (group, _) =
            parse_block_key(&first).ok_or_else(|| WriteError::Corrupt("block key".into()))?;
        // the group's block keys and locators only (no block is read for this)
        let mut blocks: Vec<(BlockId, sled::IVec)> = Vec::new();
        for item in self.data.scan_prefix(group_prefix(group)) {
            let (k, v) = item.map_err(|e| self.failed(e))?;
            let (_, id) =
                parse_block_key(&k).ok_or_else(|| WriteError::Corrupt("block key".into()))?;
            blocks.push((id, v));
        }
        blocks.sort_by_key(|(id, _)| (id.bucket, id.seq));
        let mut removed = 0u64;
        let mut blocks = blocks.into_iter().peekable();
        loop {
            // one step: the next blocks of one bucket that the policy lets go
            let mut step: Vec<(BlockId, sled::IVec)> = Vec::new();
            let mut done = false;
            while let Some((id, v)) = blocks.peek() {
                if step.len() >= RETAIN_STEP_BLOCKS
                    || step.first().is_some_and(|(f, _)| f.bucket != id.bucket)
                {
                    break;
                }
                let len = Locator::decode(v).map_or(v.len(), |l| l.len as usize);
                if !keep_going(*id, len) {
                    done = true;
                    break;
                }
                if let Some(b) = blocks.next() {
                    step.push(b);
                }
            }
            if step.is_empty() {
                break;
            }
            let n = self.remove_step(step, stats)?;
            removed += n;
            between(stats);
            if done {
                break;
            }
        }
        Ok(removed)
    }

    /// One step of [`Store::remove_oldest`]: reads the blocks (without the writer lock) to
    /// name their index entries, then under the lock removes those still stored as they
    /// were, their index parts and their bytes from the counters, in one atomic batch;
    /// flushes it and deletes the segment files it emptied. Returns the blocks removed.
    fn remove_step(
        &self,
        step: Vec<(BlockId, sled::IVec)>,
        stats: &mut RetentionStats,
    ) -> Result<u64, WriteError> {
        struct Going {
            id: BlockId,
            value: sled::IVec,
            loc: Option<Locator>,
            heads: Vec<Vec<u8>>,
            records: u64,
            len: u64,
        }
        let mut going = Vec::with_capacity(step.len());
        for (id, value) in step {
            let bytes = self.load(&value).map_err(WriteError::Corrupt)?;
            let blk = Block::new(&bytes).map_err(WriteError::Corrupt)?;
            going.push(Going {
                id,
                loc: Locator::decode(&value),
                heads: BlockIndex::of(&blk)?.heads.into_keys().collect(),
                records: blk.len() as u64,
                len: bytes.len() as u64,
                value,
            });
        }
        let mut recent = self
            .recent
            .lock()
            .map_err(|_| WriteError::Db("writer lock poisoned".into()))?;
        let mut batch = sled::Batch::default();
        let (mut blocks, mut records, mut bytes) = (0u64, 0u64, 0u64);
        let mut freed: BTreeMap<u32, u64> = BTreeMap::new();
        let mut gone: std::collections::HashSet<BlockId> = Default::default();
        let mut heads: std::collections::BTreeSet<(Vec<u8>, i64)> = Default::default();
        for g in going {
            let key = self.block_key(g.id);
            // removed or rewritten since it was read (another pass, a migration): skipped
            if self.data.get(key).map_err(|e| self.failed(e))?.as_ref() != Some(&g.value) {
                continue;
            }
            heads.extend(g.heads.into_iter().map(|h| (h, g.id.bucket)));
            gone.insert(g.id);
            batch.remove(&key[..]);
            if let Some(l) = g.loc {
                *freed.entry(l.segment).or_default() += u64::from(l.len);
            }
            recent.forget(g.id.bucket);
            blocks += 1;
            records += g.records;
            bytes += g.len;
        }
        if blocks == 0 {
            return Ok(0);
        }
        for (head, bucket) in heads {
            self.drop_index_parts(&mut batch, &head, bucket, &gone)?;
        }
        let recs = self
            .counter(K_RECORDS)
            .map_err(|e| self.failed(e))?
            .saturating_sub(records);
        let b = self
            .counter(K_BYTES)
            .map_err(|e| self.failed(e))?
            .saturating_sub(bytes);
        batch.insert(K_RECORDS, &recs.to_be_bytes());
        batch.insert(K_BYTES, &b.to_be_bytes());
        let mut emptied = Vec::new();
        for (seg, n) in freed {
            let left = self
                .live_bytes(seg)
                .map_err(|e| self.failed(e))?
                .saturating_sub(n);
            if left == 0 {
                batch.remove(&Self::live_key(seg)[..]);
                emptied.push(seg);
            } else {
                batch.insert(&Self::live_key(seg)[..], &left.to_be_bytes());
            }
        }
        self.data.apply_batch(batch).map_err(|e| self.failed(e))?;
        drop(recent);
        // durable before the files go: no durable locator may name a deleted segment (a
        // step that empties none is made durable by the pass's last flush, or redone)
        if !emptied.is_empty() {
            self.flush()?;
            for seg in emptied {
                self.segments.remove(seg).map_err(seg_w)?;
            }
        }
        stats.blocks += blocks;
        stats.records += records;
        Ok(blocks)
    }

    /// Removes from the index entries `head · bucket · …` the blocks in `gone`: an entry of
    /// one block goes with it, one of several blocks keeps the others (or goes with the last).
    fn drop_index_parts(
        &self,
        batch: &mut sled::Batch,
        head: &[u8],
        bucket: i64,
        gone: &std::collections::HashSet<BlockId>,
    ) -> Result<(), WriteError> {
        let at = |seq, cell| with_id(head.to_vec(), BlockId { bucket, seq, cell });
        let (lo, hi) = (at(0, (0, 0)), at(u64::MAX, (u32::MAX, u32::MAX)));
        for item in self.data.range(lo..=hi) {
            let (k, v) = item.map_err(|e| self.failed(e))?;
            let Some(id) = k.get(head.len()..).and_then(BlockId::from_bytes) else {
                continue;
            };
            match block::decode_index_value(&v).map_err(WriteError::Corrupt)? {
                IndexValue::One(..) => {
                    if gone.contains(&id) {
                        batch.remove(k);
                    }
                }
                IndexValue::Parts(parts) => {
                    let is_gone = |p: &block::Part| {
                        gone.contains(&BlockId {
                            bucket,
                            seq: p.seq,
                            cell: p.cell,
                        })
                    };
                    if !parts.iter().any(is_gone) {
                        continue;
                    }
                    let mut kept = Vec::new();
                    for p in parts.iter().filter(|p| !is_gone(p)) {
                        let pid = BlockId {
                            bucket,
                            seq: p.seq,
                            cell: p.cell,
                        };
                        block::push_part(&mut kept, pid, &p.loc, &p.positions);
                    }
                    if kept.is_empty() {
                        batch.remove(k);
                    } else {
                        batch.insert(k, block::encode_parts(&kept));
                    }
                }
            }
        }
        Ok(())
    }

    /// Time of the newest stored record (µs since the epoch), if any.
    pub fn newest_us(&self) -> Result<Option<i64>, QueryError> {
        let in_sled = match self.data.scan_prefix(b"r").keys().next_back() {
            Some(last) => {
                let last = last.map_err(q)?;
                Some(
                    parse_block_key(&last)
                        .ok_or_else(|| corrupt("block key"))?
                        .0,
                )
            }
            None => None,
        };
        let in_sealed = self
            .sealed
            .snapshot()
            .1
            .values()
            .filter(|s| s.first_bucket <= s.last_bucket)
            .map(|s| self.group_of(s.last_bucket))
            .max();
        let Some(group) = in_sled.max(in_sealed) else {
            return Ok(None);
        };
        // the newest group's blocks are ordered by cell: find its newest bucket's blocks
        let mut newest_bucket = i64::MIN;
        let mut blocks: Vec<sled::IVec> = Vec::new();
        for item in self.group_blocks(group) {
            let (k, v) = item.map_err(q)?;
            let (_, id) = parse_block_key(&k).ok_or_else(|| corrupt("block key"))?;
            if id.bucket > newest_bucket {
                newest_bucket = id.bucket;
                blocks.clear();
            }
            if id.bucket == newest_bucket {
                blocks.push(v);
            }
        }
        let mut newest = None;
        for v in blocks {
            let v = self.load(&v).map_err(QueryError::Corrupt)?;
            let blk = Block::new(&v).map_err(QueryError::Corrupt)?;
            for e in blk.entries() {
                let t = e.map_err(QueryError::Corrupt)?.ts_us;
                newest = Some(newest.map_or(t, |n: i64| n.max(t)));
            }
        }
        Ok(newest)
    }

    /// Stores fired events (id, time, JSON body), then flushes. Writing an id again replaces it.
    pub fn put_events(&self, events: &[(String, i64, Vec<u8>)]) -> Result<(), WriteError> {
        self.write_events(events)?;
        self.db.flush().map_err(|e| self.failed(e))?;
        Ok(())
    }

    /// Stores events like [`Store::put_events`], durable after the next [`Store::flush`]
    /// (group commit, as [`Store::write_batch`]).
    pub fn write_events(&self, events: &[(String, i64, Vec<u8>)]) -> Result<(), WriteError> {
        let mut batch = sled::Batch::default();
        self.events_to_batch(events, &mut batch)?;
        self.events.apply_batch(batch).map_err(|e| self.failed(e))?;
        Ok(())
    }

    /// Stores events like [`Store::put_events`] and, in the same atomic batch, an *outbox*
    /// entry for each (the rule it is published under and its body): the transition counts
    /// as unpublished until [`Store::mark_published`] removes its entry (the daemon does when
    /// the broker's PUBACK for it arrives), and [`Store::unpublished`] lists what is left,
    /// so a daemon killed before its MQTT queue was sent publishes it again at its next
    /// start. `rules[i]` is the rule of `events[i]`. Flushed before it returns; returns the
    /// outbox key of each event, in order.
    pub fn put_events_unpublished(
        &self,
        events: &[(String, i64, Vec<u8>)],
        rules: &[&str],
    ) -> Result<Vec<Vec<u8>>, WriteError> {
        let mut batch = sled::Batch::default();
        self.events_to_batch(events, &mut batch)?;
        let mut keys = Vec::with_capacity(events.len());
        for ((_, _, body), rule) in events.iter().zip(rules) {
            let seq = self.next_id().map_err(|e| self.failed(e))?;
            let mut key = K_OUTBOX.to_vec();
            key.extend_from_slice(&seq.to_be_bytes());
            let rule = rule.as_bytes();
            let n = u16::try_from(rule.len()).unwrap_or(u16::MAX);
            let mut v = Vec::with_capacity(2 + rule.len() + body.len());
            v.extend_from_slice(&n.to_be_bytes());
            v.extend_from_slice(rule.get(..usize::from(n)).unwrap_or(rule));
            v.extend_from_slice(body);
            batch.insert(key.as_slice(), v);
            keys.push(key);
        }
        self.events.apply_batch(batch).map_err(|e| self.failed(e))?;
        self.db.flush().map_err(|e| self.failed(e))?;
        Ok(keys)
    }

    /// The outbox ([`Store::put_events_unpublished`]): transitions stored but not yet
    /// confirmed published, in the order they were stored.
    pub fn unpublished(&self) -> Result<Vec<Unpublished>, QueryError> {
        self.unpublished_after(None, usize::MAX)
    }

    /// At most `limit` outbox entries in the order stored, after the entry with key `after`
    /// (from the first without it): a reader goes through a large outbox a piece at a time.
    pub fn unpublished_after(
        &self,
        after: Option<&[u8]>,
        limit: usize,
    ) -> Result<Vec<Unpublished>, QueryError> {
        let mut out = Vec::new();
        let mut end = K_OUTBOX.to_vec();
        end.push(0xff);
        let range = match after {
            Some(k) => self.events.range::<&[u8], _>((
                std::ops::Bound::Excluded(k),
                std::ops::Bound::Excluded(&end[..]),
            )),
            None => self.events.range::<&[u8], _>(K_OUTBOX..&end[..]),
        };
        for item in range {
            if out.len() >= limit {
                break;
            }
            let (k, v) = item.map_err(q)?;
            let n = v
                .get(..2)
                .map(|b| usize::from(u16::from_be_bytes([b[0], b[1]])))
                .ok_or_else(|| corrupt("outbox entry"))?;
            let rule = v
                .get(2..2 + n)
                .and_then(|r| std::str::from_utf8(r).ok())
                .ok_or_else(|| corrupt("outbox entry"))?;
            out.push(Unpublished {
                key: k.to_vec(),
                rule: rule.to_string(),
                body: v.get(2 + n..).unwrap_or_default().to_vec(),
            });
        }
        Ok(out)
    }

    /// Whether an outbox entry is still there (its transition not yet confirmed published).
    pub fn is_unpublished(&self, key: &[u8]) -> bool {
        key.starts_with(K_OUTBOX) && self.events.contains_key(key).unwrap_or(false)
    }

    /// Removes an outbox entry: its transition reached the broker. Not flushed (a removal a
    /// crash loses only publishes the transition once more).
    pub fn mark_published(&self, key: &[u8]) -> Result<(), WriteError> {
        if !key.starts_with(K_OUTBOX) {
            return Ok(());
        }
        self.events.remove(key).map_err(|e| self.failed(e))?;
        Ok(())
    }

    /// Adds the rows of `events` (by time, by id; an id's older row replaced) to `batch`.
    fn events_to_batch(
        &self,
        events: &[(String, i64, Vec<u8>)],
        batch: &mut sled::Batch,
    ) -> Result<(), WriteError> {
        // an id's row written earlier in this batch (a start and its end in one call)
        let mut here: HashMap<&str, i64> = HashMap::new();
        for (id, ts_us, body) in events {
            let old_ts = match here.get(id.as_str()) {
                Some(&t) => Some(t),
                None => self
                    .events
                    .get(id_key(id))
                    .map_err(|e| self.failed(e))?
                    .as_deref()
                    .and_then(read_i64),
            };
            if let Some(old_ts) = old_ts {
                batch.remove(event_key(old_ts, id));
            }
            here.insert(id, *ts_us);
            batch.insert(event_key(*ts_us, id), body.as_slice());
            batch.insert(id_key(id), &ts_us.to_be_bytes());
        }
        Ok(())
    }

    /// The JSON body of one event.
    pub fn event(&self, id: &str) -> Result<Option<Vec<u8>>, QueryError> {
        let Some(ts) = self.events.get(id_key(id)).map_err(q)? else {
            return Ok(None);
        };
        let ts = read_i64(&ts).ok_or_else(|| corrupt("event id index"))?;
        Ok(self
            .events
            .get(event_key(ts, id))
            .map_err(q)?
            .map(|v| v.to_vec()))
    }

    /// Events with `from_us <= ts < to_us`, in time order, as (id, ts, body).
    pub fn events_between(
        &self,
        from_us: i64,
        to_us: i64,
    ) -> Result<Vec<(String, i64, Vec<u8>)>, QueryError> {
        let mut lo = b"e".to_vec();
        lo.extend_from_slice(&enc_i64(from_us));
        let mut hi = b"e".to_vec();
        hi.extend_from_slice(&enc_i64(to_us));
        let mut out = Vec::new();
        for item in self.events.range(lo..hi) {
            let (k, v) = item.map_err(q)?;
            let ts = k
                .get(1..9)
                .and_then(dec_i64)
                .ok_or_else(|| corrupt("event key"))?;
            let id = String::from_utf8_lossy(k.get(9..).unwrap_or_default()).into_owned();
            out.push((id, ts, v.to_vec()));
        }
        Ok(out)
    }

    /// Events with `from_us <= ts < to_us` as (id, ts, body), read lazily in time order;
    /// `.rev()` reads them newest first, so the last few cost a few reads however many are
    /// stored.
    pub fn events_range(
        &self,
        from_us: i64,
        to_us: i64,
    ) -> impl DoubleEndedIterator<Item = Result<(String, i64, Vec<u8>), QueryError>> {
        let mut lo = b"e".to_vec();
        lo.extend_from_slice(&enc_i64(from_us));
        let mut hi = b"e".to_vec();
        hi.extend_from_slice(&enc_i64(to_us));
        self.events.range(lo..hi).map(|item| {
            let (k, v) = item.map_err(q)?;
            let ts = k
                .get(1..9)
                .and_then(dec_i64)
                .ok_or_else(|| corrupt("event key"))?;
            let id = String::from_utf8_lossy(k.get(9..).unwrap_or_default()).into_owned();
            Ok((id, ts, v.to_vec()))
        })
    }

    /// A reader's saved position (an exporter's high-water mark): the bytes last set under
    /// `name` with [`Store::set_cursor`], kept in the store's own `cursors` tree, so the
    /// position lives and is backed up with the data it points into.
    pub fn cursor(&self, name: &str) -> Result<Option<Vec<u8>>, QueryError> {
        let t = self.db.open_tree("cursors").map_err(q)?;
        Ok(t.get(name.as_bytes()).map_err(q)?.map(|v| v.to_vec()))
    }

    /// Saves a reader's position under `name` (see [`Store::cursor`]), durable when it returns.
    pub fn set_cursor(&self, name: &str, value: &[u8]) -> Result<(), WriteError> {
        let t = self.db.open_tree("cursors").map_err(|e| self.failed(e))?;
        t.insert(name.as_bytes(), value)
            .map_err(|e| self.failed(e))?;
        t.flush().map_err(|e| self.failed(e))?;
        Ok(())
    }

    /// Makes everything written so far durable: the segment files first, then sled, so a
    /// durable locator never names bytes that are not.
    pub fn flush(&self) -> Result<(), WriteError> {
        self.segments.sync().map_err(seg_w)?;
        self.db.flush().map(|_| ()).map_err(|e| self.failed(e))
    }
}

fn sealed_err(e: String) -> sled::Error {
    sled::Error::Io(std::io::Error::new(
        std::io::ErrorKind::InvalidData,
        format!("{e}; `roadctx store repair` rebuilds the index from the segment files"),
    ))
}

fn corrupt(what: &str) -> QueryError {
    QueryError::Corrupt(format!("malformed {what}"))
}

/// Map keyed by fingerprints, which are already well mixed: no second hash.
type FpMap<V> = HashMap<u64, V, BuildHasherDefault<IdentityHasher>>;

/// Passes a `u64` key through unchanged.
#[derive(Default)]
struct IdentityHasher(u64);

impl std::hash::Hasher for IdentityHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 << 8) | u64::from(b);
        }
    }
    fn write_u64(&mut self, n: u64) {
        self.0 = n;
    }
}

/// What one fingerprint names: one value, or several when fingerprints collide (no
/// allocation for the common single hit: these maps hold one entry per record).
#[derive(Debug, Clone)]
enum Hits<T> {
    One(T),
    Many(Vec<T>),
}

impl<T: Copy> Hits<T> {
    fn as_slice(&self) -> &[T] {
        match self {
            Hits::One(a) => std::slice::from_ref(a),
            Hits::Many(m) => m,
        }
    }
}

fn add_hit<T: Copy>(map: &mut FpMap<Hits<T>>, fp: u64, v: T) {
    use std::collections::hash_map::Entry;
    match map.entry(fp) {
        Entry::Vacant(e) => {
            e.insert(Hits::One(v));
        }
        Entry::Occupied(mut e) => {
            let h = e.get_mut();
            match h {
                Hits::One(a) => *h = Hits::Many(vec![*a, v]),
                Hits::Many(m) => m.push(v),
            }
        }
    }
}

/// The fingerprints of one bucket's records, each naming where its record is: the index
/// of its block in `blocks` and its position in the block. A slot is 16 bytes (8 for the
/// fingerprint, 4 + 4 for the place), against 48 for a block id, a position and a
/// collision list per slot: at 20,000 records/s the cached buckets hold about 600,000
/// fingerprints. Collisions (different records, same 64-bit fingerprint) go to `more`.
#[derive(Default)]
struct Prints {
    first: FpMap<(u32, u32)>,
    more: FpMap<Vec<(u32, u32)>>,
    blocks: Vec<BlockId>,
}

impl Prints {
    fn len(&self) -> usize {
        self.first.len()
    }

    fn add(&mut self, fp: u64, id: BlockId, pos: u32) {
        // a block's records are added one after the other, so only the last block is
        // looked at (a repeated id would only cost a slot)
        if self.blocks.last() != Some(&id) {
            self.blocks.push(id);
        }
        let place = (self.blocks.len().saturating_sub(1) as u32, pos);
        use std::collections::hash_map::Entry;
        match self.first.entry(fp) {
            Entry::Vacant(e) => {
                e.insert(place);
            }
            Entry::Occupied(_) => self.more.entry(fp).or_default().push(place),
        }
    }

    /// The blocks and positions of the records with fingerprint `fp`.
    fn get(&self, fp: u64) -> impl Iterator<Item = (BlockId, u32)> + '_ {
        let more = self.more.get(&fp).map(|m| m.as_slice()).unwrap_or_default();
        self.first
            .get(&fp)
            .into_iter()
            .chain(more)
            .filter_map(|&(b, pos)| Some((*self.blocks.get(b as usize)?, pos)))
    }
}

/// Fingerprints of the records in recently written buckets, for duplicate checks, and the
/// index entries of the newest buckets that the next blocks of their bucket extend.
#[derive(Default)]
struct Recent {
    buckets: HashMap<i64, Prints>,
    order: VecDeque<i64>,
    /// (key head, bucket) → the entry as stored; only entries the index holds (updated
    /// after a batch is applied, cleared when one fails).
    open: HashMap<(Vec<u8>, i64), OpenEntry>,
}

/// An index entry the writer may extend: its key, its parts so far ([`block::push_part`]),
/// and its first part as a single-block value (how an entry of one part is stored).
#[derive(Clone)]
struct OpenEntry {
    key: Vec<u8>,
    value: Vec<u8>,
    parts: usize,
    single: (Locator, Vec<u32>),
}

impl Recent {
    /// Makes sure the fingerprints of `bucket` are loaded (from disk when not cached).
    /// A bucket's blocks are spread over its key group, so the whole group is read once
    /// and every bucket of it is cached, empty ones included: writing a group's seconds
    /// in order reads the group once, not once per second.
    fn load(&mut self, store: &Store, bucket: i64) -> Result<(), WriteError> {
        if self.buckets.contains_key(&bucket) {
            return Ok(());
        }
        let group = store.group_of(bucket);
        let mut fresh: BTreeMap<i64, Prints> = (0..GROUP_BUCKETS)
            .filter_map(|i| group.checked_add(i.checked_mul(store.bucket_us)?))
            .filter(|b| !self.buckets.contains_key(b))
            .map(|b| (b, Prints::default()))
            .collect();
        fresh.entry(bucket).or_default();
        for (id, _, v) in store.blocks_of_group(group)? {
            let Some(prints) = fresh.get_mut(&id.bucket) else {
                continue;
            };
            let blk = Block::new(&v).map_err(WriteError::Corrupt)?;
            for (i, e) in blk.entries().enumerate() {
                let e = e.map_err(WriteError::Corrupt)?;
                prints.add(fingerprint(&e), id, i as u32);
            }
        }
        for (b, prints) in fresh {
            self.buckets.insert(b, prints);
            self.order.push_back(b);
        }
        let mut prints: usize = self.buckets.values().map(|b| b.len()).sum();
        while self.order.len() > CACHED_BUCKETS
            || (prints > CACHED_PRINTS && self.order.len() > GROUP_BUCKETS as usize)
        {
            if let Some(old) = self.order.pop_front() {
                prints -= self.buckets.remove(&old).map_or(0, |b| b.len());
            }
        }
        Ok(())
    }

    /// True when an identical record is already stored in `bucket`.
    fn contains(
        &self,
        store: &Store,
        bucket: i64,
        fp: u64,
        e: &EntryRef<'_>,
    ) -> Result<bool, WriteError> {
        let Some(prints) = self.buckets.get(&bucket) else {
            return Ok(false);
        };
        for (id, pos) in prints.get(fp) {
            let Some(v) = store
                .index_get(&store.block_key(id), id.bucket)
                .map_err(|e| store.failed(e))?
            else {
                continue;
            };
            let v = store.load(&v).map_err(WriteError::Corrupt)?;
            let blk = Block::new(&v).map_err(WriteError::Corrupt)?;
            if same(&blk.get(pos as usize).map_err(WriteError::Corrupt)?, e) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    fn add(&mut self, bucket: i64, fp: u64, id: BlockId, pos: u32) {
        if let Some(b) = self.buckets.get_mut(&bucket) {
            b.add(fp, id, pos);
        }
    }

    fn forget_before(&mut self, cutoff: i64) {
        self.buckets.retain(|b, _| *b >= cutoff);
        self.order.retain(|b| *b >= cutoff);
        self.open.retain(|(_, b), _| *b >= cutoff);
    }

    fn forget(&mut self, bucket: i64) {
        self.buckets.remove(&bucket);
        self.order.retain(|b| *b != bucket);
        self.open.retain(|(_, b), _| *b != bucket);
    }

    /// Takes the entries a batch wrote as the open ones, and keeps open only those of the
    /// OPEN_BUCKETS newest buckets (a late record's bucket gets new keys instead).
    fn keep_open(&mut self, touched: HashMap<(Vec<u8>, i64), OpenEntry>, bucket_us: i64) {
        self.open.extend(touched);
        let Some(newest) = self.open.keys().map(|(_, b)| *b).max() else {
            return;
        };
        let oldest = newest.saturating_sub(bucket_us.saturating_mul(OPEN_BUCKETS - 1));
        self.open.retain(|(_, b), _| *b >= oldest);
        if self.open.len() > MAX_OPEN {
            self.open.clear();
        }
    }
}

/// The index entries a block's records give: key heads (`o`/`c` · name · `0`, `g` · cell)
/// with the positions of their records, and the block's first cell (its key's cell).
struct BlockIndex {
    heads: BTreeMap<Vec<u8>, Vec<u32>>,
    first_cell: (u32, u32),
}

impl BlockIndex {
    fn of(blk: &Block<'_>) -> Result<BlockIndex, WriteError> {
        let mut heads: BTreeMap<Vec<u8>, Vec<u32>> = BTreeMap::new();
        let mut first_cell: Option<(u32, u32)> = None;
        for (i, e) in blk.entries().enumerate() {
            let e = e.map_err(WriteError::Corrupt)?;
            let cell = cell_of(e.lat, e.lon);
            first_cell = Some(first_cell.map_or(cell, |c| c.min(cell)));
            for h in [
                named_prefix(b'o', e.object),
                named_prefix(b'c', e.class),
                cell_prefix(cell),
            ] {
                heads.entry(h).or_default().push(i as u32);
            }
        }
        Ok(BlockIndex {
            heads,
            first_cell: first_cell.unwrap_or_default(),
        })
    }
}

fn same(a: &EntryRef<'_>, b: &EntryRef<'_>) -> bool {
    a.ts_us == b.ts_us && a.object == b.object && a.line == b.line
}

/// A fast, non-cryptographic 64-bit fingerprint of (time, object, line); hits are verified.
fn fingerprint(e: &EntryRef<'_>) -> u64 {
    const K: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut h = (e.ts_us as u64) ^ K;
    let mix = |h: u64, x: u64| (h ^ x).wrapping_mul(K).rotate_left(29);
    for part in [e.object.as_bytes(), e.line.as_bytes()] {
        let mut chunks = part.chunks_exact(8);
        for c in &mut chunks {
            h = mix(
                h,
                u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]),
            );
        }
        let mut last = [0u8; 8];
        last[..chunks.remainder().len()].copy_from_slice(chunks.remainder());
        h = mix(h, u64::from_le_bytes(last) ^ (part.len() as u64) << 56);
    }
    h ^ (h >> 31)
}

/// A block an index picked: its id, its locator when the index entry carries it, and the
/// positions of the matching records.
type Picked = (BlockId, Option<Locator>, Vec<u32>);

enum Source {
    /// Blocks picked by an index, in (bucket, seq) order, with their locators when known
    /// and the positions to read.
    Keys(VecDeque<(BlockId, Option<Locator>, Option<Vec<u32>>)>),
    /// Every block of the key groups covering `from_b..=to_b`, group by group.
    Scan {
        iter: Box<sealed::Merged>,
        from_b: i64,
        to_b: i64,
    },
}

/// Lazy iterator over query results, in (time, object) order.
pub struct QueryIter {
    store: Store,
    query: Query,
    source: Source,
    /// A block read from the scan that belongs to the next key group.
    pending: Option<(i64, BlockId, sled::IVec)>,
    /// The blocks (their sled values) of the current key group not yet returned, by
    /// bucket (scan only).
    group: BTreeMap<i64, Vec<sled::IVec>>,
    out: VecDeque<StoredRecord>,
    emitted: usize,
    done: bool,
    /// For a near query: half-widths in degrees (lat, lon) of a box around the centre that
    /// holds every point of the circle (see [`near_box`]).
    near_box: Option<(f64, f64)>,
    /// For a near query: half-widths of a box every point of which is in the circle.
    inner_box: Option<(f64, f64)>,
    /// Damaged blocks this query skipped.
    damaged: Vec<Damaged>,
}

/// Records `loc` as a damaged block that `e` showed and lets the query go on, when `e` is
/// about the block's bytes; an error of the index itself ends the query.
fn skip_damaged(
    store: &Store,
    out: &mut Vec<Damaged>,
    loc: &Locator,
    e: QueryError,
) -> Result<(), QueryError> {
    let QueryError::Corrupt(reason) = e else {
        return Err(e);
    };
    let d = Damaged::of(loc, reason);
    store.note_damaged(&d, loc.segment);
    if !out
        .iter()
        .any(|o| o.segment_file == d.segment_file && o.offset == d.offset)
    {
        out.push(d);
    }
    Ok(())
}

/// Half-widths in degrees (latitude, longitude) of a box around the centre of `n` outside
/// which no point is within `n.radius_m` by [`haversine_m`]. From the haversine formula,
/// hav(d/R) = hav(Δφ) + cos φ1 cos φ2 hav(Δλ): a point within the circle has
/// |Δφ| ≤ d/R and cos φ1 cos φ2 hav(Δλ) ≤ hav(d/R), with cos φ2 ≥ cos(|φ1| + d/R). Widened
/// by a relative 1e-6 against rounding; `None` for the longitude when every longitude may
/// qualify (circles reaching a pole).
fn near_box(n: &Near) -> Option<(f64, f64)> {
    const R: f64 = 6_371_008.8; // geo's mean Earth radius, as haversine_m uses
    let a = n.radius_m / R;
    if !a.is_finite() || a >= std::f64::consts::FRAC_PI_2 {
        return None;
    }
    let dlat = a.to_degrees() * (1.0 + 1e-6) + 1e-12;
    let phi = n.lat.to_radians().abs();
    let c = phi.cos() * (phi + a).min(std::f64::consts::FRAC_PI_2).cos();
    let hav = (a / 2.0).sin().powi(2);
    let dlon = if c > 0.0 && hav / c < 1.0 {
        (2.0 * (hav / c).sqrt().asin()).to_degrees() * (1.0 + 1e-6) + 1e-12
    } else {
        f64::INFINITY
    };
    Some((dlat, dlon))
}

/// Half-widths in degrees (latitude, longitude) of a box around the centre of `n` every
/// point of which is within `n.radius_m` by [`haversine_m`]. From hav(d/R) = hav(Δφ) +
/// cos φ1 cos φ2 hav(Δλ) with cos φ2 ≤ 1: |Δφ| ≤ a/√2 gives hav(Δφ) ≤ hav(a)/2 (hav is
/// convex from 0), and hav(Δλ) ≤ (hav(a) − hav(a/√2)) / cos φ1 the rest, where a = d/R.
/// Narrowed by a relative 1e-6 against rounding; `None` where no such box is useful.
fn inner_box(n: &Near) -> Option<(f64, f64)> {
    const R: f64 = 6_371_008.8; // as haversine_m
    let a = n.radius_m / R;
    if !a.is_finite() || a >= std::f64::consts::FRAC_PI_2 {
        return None;
    }
    let hav = |x: f64| (x / 2.0).sin().powi(2);
    let dphi = a / std::f64::consts::SQRT_2;
    let rest = (hav(a) - hav(dphi)) / n.lat.to_radians().cos().abs().max(1e-300);
    if !(0.0..1.0).contains(&rest) {
        return None;
    }
    let dlam = 2.0 * rest.sqrt().asin();
    Some((
        dphi.to_degrees() * (1.0 - 1e-6),
        dlam.to_degrees() * (1.0 - 1e-6),
    ))
}

impl QueryIter {
    /// The damaged blocks this query skipped so far (see [`Damaged`]): their records are
    /// missing from its results, every other block's are there.
    pub fn damaged(&self) -> &[Damaged] {
        &self.damaged
    }

    /// Loads the next bucket's matching records into `out`.
    fn fill(&mut self) -> Result<(), QueryError> {
        while self.out.is_empty() && !self.done {
            let mut recs: Vec<StoredRecord> = Vec::new();
            let mut bucket = None;
            let filter = Filter {
                query: &self.query,
                near_box: self.near_box,
                inner_box: self.inner_box,
            };
            match &mut self.source {
                Source::Keys(keys) => {
                    while let Some((id, _, _)) = keys.front() {
                        if bucket.is_some_and(|cur| cur != id.bucket) {
                            break;
                        }
                        bucket = Some(id.bucket);
                        let Some((id, loc, pos)) = keys.pop_front() else {
                            break;
                        };
                        let before = recs.len();
                        if let (Some(loc), Some(pos)) = (loc, &pos) {
                            let read = self.store.read_entries(
                                &loc,
                                pos,
                                |lat, lon| filter.maybe_near(lat, lon),
                                |buf, e| filter.take(buf, e, &mut recs),
                            );
                            let Err(e) = read else { continue };
                            recs.truncate(before);
                            // removed by retention meanwhile, or lost in a power cut (its
                            // key was dropped at open): not an error
                            let key = self.store.block_key(id);
                            if self.store.index_get(&key, id.bucket).map_err(q)?.is_none() {
                                continue;
                            }
                            skip_damaged(&self.store, &mut self.damaged, &loc, e)?;
                            continue;
                        }
                        let Some(v) = self
                            .store
                            .index_get(&self.store.block_key(id), id.bucket)
                            .map_err(q)?
                        else {
                            continue; // a block lost in a power cut, or removed meanwhile
                        };
                        let read = match (Locator::decode(&v), pos) {
                            (Some(loc), Some(pos)) => self.store.read_entries(
                                &loc,
                                &pos,
                                |lat, lon| filter.maybe_near(lat, lon),
                                |buf, e| filter.take(buf, e, &mut recs),
                            ),
                            (_, pos) => self
                                .store
                                .load(&v)
                                .map_err(QueryError::Corrupt)
                                .and_then(|buf| filter.take_block(&buf, pos.as_deref(), &mut recs)),
                        };
                        if let Err(e) = read {
                            recs.truncate(before);
                            match Locator::decode(&v) {
                                Some(loc) => skip_damaged(&self.store, &mut self.damaged, &loc, e)?,
                                None => return Err(e),
                            }
                        }
                    }
                }
                Source::Scan { iter, from_b, to_b } => {
                    // within a group blocks are ordered by cell: gather the group, then
                    // hand out its buckets in time order
                    while self.group.is_empty() {
                        let mut cur = self.pending.as_ref().map(|(g, _, _)| *g);
                        let mut next = self.pending.take();
                        loop {
                            if let Some((g, id, v)) = next.take() {
                                if cur.is_some_and(|c| c != g) {
                                    self.pending = Some((g, id, v));
                                    break;
                                }
                                cur = Some(g);
                                if (*from_b..=*to_b).contains(&id.bucket) {
                                    self.group.entry(id.bucket).or_default().push(v);
                                }
                            }
                            let Some(item) = iter.next() else { break };
                            let (k, v) = item.map_err(q)?;
                            let (g, id) =
                                parse_block_key(&k).ok_or_else(|| corrupt("block key"))?;
                            next = Some((g, id, v));
                        }
                        if cur.is_none() {
                            break;
                        }
                    }
                    if let Some((b, vs)) = self.group.pop_first() {
                        bucket = Some(b);
                        for v in vs {
                            let before = recs.len();
                            let read = self
                                .store
                                .load(&v)
                                .map_err(QueryError::Corrupt)
                                .and_then(|buf| filter.take_block(&buf, None, &mut recs));
                            if let Err(e) = read {
                                recs.truncate(before);
                                match Locator::decode(&v) {
                                    Some(loc) => {
                                        skip_damaged(&self.store, &mut self.damaged, &loc, e)?
                                    }
                                    None => return Err(e),
                                }
                            }
                        }
                    }
                }
            }
            if bucket.is_none() {
                self.done = true;
                break;
            }
            // blocks are in (cell, object, time) order and a bucket may have several;
            // (time, object, line) is a total order on a bucket's distinct records
            recs.sort_unstable_by(|a, b| {
                a.ts_us
                    .cmp(&b.ts_us)
                    .then_with(|| a.bytes(a.object).cmp(b.bytes(b.object)))
                    .then_with(|| a.bytes(a.line).cmp(b.bytes(b.line)))
            });
            self.out.extend(recs);
        }
        Ok(())
    }
}

/// A query's record filter, apart from the iterator's state.
struct Filter<'q> {
    query: &'q Query,
    near_box: Option<(f64, f64)>,
    inner_box: Option<(f64, f64)>,
}

impl Filter<'_> {
    /// False when a record at (`lat`, `lon`), rounded to `f32`, is surely outside the near
    /// circle (true without one).
    fn maybe_near(&self, lat: f32, lon: f32) -> bool {
        // degrees: far above the f32 rounding of any latitude or longitude (≤ 1e-5°)
        const SLACK: f64 = 1e-4;
        match (&self.query.near, self.near_box) {
            (Some(n), Some((dlat, dlon))) => {
                let dl = (f64::from(lon) - n.lon).abs();
                (f64::from(lat) - n.lat).abs() <= dlat + SLACK && dl.min(360.0 - dl) <= dlon + SLACK
            }
            _ => true,
        }
    }

    /// Keeps `e` (borrowed from `buf`) when it matches.
    fn take(
        &self,
        buf: &Arc<Vec<u8>>,
        e: RawEntry<'_>,
        recs: &mut Vec<StoredRecord>,
    ) -> Result<(), QueryError> {
        if self.matches(&e) {
            for (b, what) in [(e.object, "object id"), (e.class, "class")] {
                std::str::from_utf8(b).map_err(|err| {
                    QueryError::Corrupt(format!("invalid UTF-8 in a stored {what}: {err}"))
                })?;
            }
            recs.push(StoredRecord::new(buf, &e));
        }
        Ok(())
    }

    /// Keeps the matching records of a whole block (at `pos` only, when given).
    fn take_block(
        &self,
        buf: &Arc<Vec<u8>>,
        pos: Option<&[u32]>,
        recs: &mut Vec<StoredRecord>,
    ) -> Result<(), QueryError> {
        let blk = Block::new(buf).map_err(QueryError::Corrupt)?;
        match pos {
            Some(p) => {
                for &i in p {
                    self.take(buf, blk.raw(i as usize).map_err(QueryError::Corrupt)?, recs)?;
                }
            }
            None => {
                for i in 0..blk.len() {
                    self.take(buf, blk.raw(i).map_err(QueryError::Corrupt)?, recs)?;
                }
            }
        }
        Ok(())
    }

    fn matches(&self, e: &RawEntry<'_>) -> bool {
        let q = self.query;
        if q.from_us.is_some_and(|f| e.ts_us < f) || q.to_us.is_some_and(|t| e.ts_us >= t) {
            return false;
        }
        let mut surely_in = false;
        if let (Some(n), Some((dlat, dlon))) = (&q.near, self.near_box) {
            // no trigonometry for what is surely outside the circle, or surely inside
            let dl = (e.lon - n.lon).abs();
            let (dlat_e, dlon_e) = ((e.lat - n.lat).abs(), dl.min(360.0 - dl));
            if dlat_e > dlat || dlon_e > dlon {
                return false;
            }
            surely_in = self
                .inner_box
                .is_some_and(|(ilat, ilon)| dlat_e <= ilat && dlon_e <= ilon);
        }
        if q.object.as_ref().is_some_and(|o| o.as_bytes() != e.object)
            || q.class.as_ref().is_some_and(|c| c.as_bytes() != e.class)
        {
            return false;
        }
        if let Some(n) = &q.near {
            if !surely_in && haversine_m(n.lat, n.lon, e.lat, e.lon) > n.radius_m {
                return false;
            }
        }
        true
    }
}

impl Iterator for QueryIter {
    type Item = Result<StoredRecord, QueryError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.query.limit.is_some_and(|l| self.emitted >= l) {
            return None;
        }
        if let Err(e) = self.fill() {
            self.done = true;
            self.out.clear();
            return Some(Err(e));
        }
        let r = self.out.pop_front()?;
        self.emitted += 1;
        Some(Ok(r))
    }
}

/// Great-circle distance in metres (haversine on geo's mean Earth radius).
pub fn haversine_m(lat1: f64, lon1: f64, lat2: f64, lon2: f64) -> f64 {
    use geo::Distance;
    geo::Haversine.distance(geo::Point::new(lon1, lat1), geo::Point::new(lon2, lat2))
}

// ---- helpers --------------------------------------------------------------------------

fn read_u32(b: &[u8]) -> Option<u32> {
    Some(u32::from_be_bytes(b.try_into().ok()?))
}

fn read_u64(b: &[u8]) -> Option<u64> {
    Some(u64::from_be_bytes(b.try_into().ok()?))
}

fn read_i64(b: &[u8]) -> Option<i64> {
    Some(i64::from_be_bytes(b.try_into().ok()?))
}

/// The cells whose area may hold points within the circle, or `None` when there are too many.
fn cells_covering(n: &Near) -> Option<Vec<(u32, u32)>> {
    // metres per degree, with a margin so the cover is never too small
    let dlat = n.radius_m / 110_574.0 * 1.01 + 1e-9;
    let coslat = n.lat.to_radians().cos().abs().max(1e-6);
    let dlon = n.radius_m / (111_320.0 * coslat) * 1.01 + 1e-9;
    if dlon >= 180.0 {
        return None;
    }
    let (la0, lo0) = cell_of((n.lat - dlat).max(-90.0), (n.lon - dlon).max(-180.0));
    let (la1, lo1) = cell_of((n.lat + dlat).min(90.0), (n.lon + dlon).min(180.0));
    let count = (la1 - la0 + 1) as usize * (lo1 - lo0 + 1) as usize;
    if count > MAX_CELLS || n.lon - dlon < -180.0 || n.lon + dlon > 180.0 {
        return None;
    }
    let mut out = Vec::with_capacity(count);
    for la in la0..=la1 {
        for lo in lo0..=lo1 {
            out.push((la, lo));
        }
    }
    Some(out)
}

fn id_key(id: &str) -> Vec<u8> {
    let mut k = b"i".to_vec();
    k.extend_from_slice(id.as_bytes());
    k
}

fn event_key(ts_us: i64, id: &str) -> Vec<u8> {
    let mut k = b"e".to_vec();
    k.extend_from_slice(&enc_i64(ts_us));
    k.extend_from_slice(id.as_bytes());
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prints_keep_every_record_of_a_colliding_fingerprint() {
        let id = |seq| BlockId {
            bucket: 0,
            seq,
            cell: (1, 2),
        };
        let mut p = Prints::default();
        p.add(7, id(1), 0);
        p.add(9, id(1), 1);
        p.add(7, id(2), 5);
        p.add(7, id(2), 6);
        assert_eq!(p.len(), 2);
        let got: Vec<_> = p.get(7).collect();
        assert_eq!(got, vec![(id(1), 0), (id(2), 5), (id(2), 6)]);
        assert_eq!(p.get(9).collect::<Vec<_>>(), vec![(id(1), 1)]);
        assert_eq!(p.get(8).count(), 0);
        assert_eq!(p.blocks.len(), 2);
    }

    #[test]
    fn a_store_from_a_newer_schema_is_refused() {
        let dir = std::env::temp_dir().join(format!("roadctx-schema-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let meta = store.db.open_tree("meta").unwrap();
        meta.insert(K_SCHEMA, &(SCHEMA_VERSION + 1).to_be_bytes())
            .unwrap();
        store.flush().unwrap();
        drop((meta, store));
        let err = Store::open(&dir, &StoreConfig::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("newer than this roadctx"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Writes records in the schema-1 layout (block keys `r · bucket · seq`, index suffixes
    /// `bucket · seq`), as a roadctx of that schema did.
    fn write_v1(store: &Store, recs: &[NewRecord], seq0: u64) {
        let by_bucket = store.by_bucket(recs);
        let mut n = 0u64;
        let mut bytes = 0u64;
        for (i, (bucket, rs)) in by_bucket.into_iter().enumerate() {
            let mut old = enc_i64(bucket).to_vec();
            old.extend_from_slice(&(seq0 + i as u64).to_be_bytes());
            let mut entries: Vec<EntryRef<'_>> = rs.iter().map(|r| r.entry()).collect();
            entries.sort_by(|a, b| (a.ts_us, a.object, a.line).cmp(&(b.ts_us, b.object, b.line)));
            let value = block::encode(&entries);
            bytes += value.len() as u64;
            n += entries.len() as u64;
            let mut heads: BTreeMap<Vec<u8>, Vec<u32>> = BTreeMap::new();
            for (p, e) in entries.iter().enumerate() {
                for h in [
                    named_prefix(b'o', e.object),
                    named_prefix(b'c', e.class),
                    cell_prefix(cell_of(e.lat, e.lon)),
                ] {
                    heads.entry(h).or_default().push(p as u32);
                }
            }
            for (mut h, p) in heads {
                h.extend_from_slice(&old);
                store.data.insert(h, block::encode_positions(&p)).unwrap();
            }
            let mut k = vec![b'r'];
            k.extend_from_slice(&old);
            store.data.insert(k, value).unwrap();
        }
        store.data.insert(K_RECORDS, &n.to_be_bytes()).unwrap();
        store.data.insert(K_BYTES, &bytes.to_be_bytes()).unwrap();
    }

    fn rec(t_s: i64, obj: &str, lat: f64) -> NewRecord {
        let t = chrono::DateTime::from_timestamp(1_768_464_000 + t_s, 0).unwrap();
        NewRecord::from_line(&format!(
            r#"{{"ts":"{}","object":"{obj}","class":"car","lat":{lat},"lon":8.5}}"#,
            t.to_rfc3339()
        ))
        .unwrap()
    }

    #[test]
    fn a_schema_1_store_is_migrated_on_open_and_answers_the_same() {
        let dir = std::env::temp_dir().join(format!("roadctx-migrate-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let recs: Vec<NewRecord> = (0..40)
            .flat_map(|t| {
                [
                    rec(t, "a", 47.0 + t as f64 * 1e-4),
                    rec(t, "b", 47.01),
                    rec(t / 2, "c", 47.02),
                ]
            })
            .collect();
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        write_v1(&store, &recs, 1_000);
        let meta = store.db.open_tree("meta").unwrap();
        meta.insert(K_SCHEMA, &1u32.to_be_bytes()).unwrap();
        store.flush().unwrap();
        drop((meta, store));

        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let meta = store.db.open_tree("meta").unwrap();
        assert_eq!(
            meta.get(K_SCHEMA).unwrap().as_deref().and_then(read_u32),
            Some(SCHEMA_VERSION)
        );
        // every record is there, in order, through every access path
        let mut want: Vec<(i64, String, String)> = recs
            .iter()
            .map(|r| (r.key.ts_us, r.key.object.clone(), r.line.clone()))
            .collect();
        want.sort();
        let lines = |q: &Query| -> Vec<String> {
            store
                .query(q)
                .unwrap()
                .map(|r| r.unwrap().line().to_string())
                .collect()
        };
        let all: Vec<String> = want.iter().map(|w| w.2.clone()).collect();
        assert_eq!(lines(&Query::default()), all);
        let a: Vec<String> = want
            .iter()
            .filter(|w| w.1 == "a")
            .map(|w| w.2.clone())
            .collect();
        assert_eq!(
            lines(&Query {
                object: Some("a".into()),
                ..Query::default()
            }),
            a
        );
        let near = lines(&Query {
            near: Some(Near {
                lat: 47.01,
                lon: 8.5,
                radius_m: 5.0,
            }),
            ..Query::default()
        });
        assert_eq!(near.len(), 40);
        assert_eq!(store.stats().unwrap().records, recs.len() as u64);
        assert_eq!(store.newest_us().unwrap(), want.last().map(|w| w.0));
        // no schema-1 key is left, and re-ingesting is still a no-op
        assert!(store
            .data
            .scan_prefix(b"r")
            .keys()
            .all(|k| k.unwrap().len() == BLOCK_KEY_BYTES));
        // and every block moved out of sled into a segment file
        assert!(store
            .data
            .scan_prefix(b"r")
            .values()
            .all(|v| Locator::decode(&v.unwrap()).is_some()));
        assert_eq!(
            store.put_batch(&recs).unwrap().duplicates,
            recs.len() as u64
        );
        drop((meta, store));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_seal_cut_short_before_sled_dropped_its_entries_is_finished_at_open() {
        let dir = std::env::temp_dir().join(format!("roadctx-sealcut-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = StoreConfig {
            segment_bytes: 4096,
            ..StoreConfig::default()
        };
        let store = Store::open(&dir, &cfg).unwrap();
        for t in 0..60 {
            store
                .put_batch(&[rec(t, "a", 47.0), rec(t, "b", 47.01)])
                .unwrap();
        }
        let want = all_lines(&store);
        let stats = store.stats().unwrap();
        let in_sled = store.data.len();
        // what a kill between the seal's record and the last of its removals leaves: a
        // sealed segment's entries back in sled, its mark still there
        let (_, segs) = store.sealed.snapshot();
        let (id, seg) = segs.iter().next().unwrap();
        let entries = store.sealed.file(*id, seg).unwrap().all().unwrap();
        assert!(!entries.is_empty());
        for (k, v) in &entries {
            store.data.insert(k, v.as_slice()).unwrap();
        }
        store.data.insert(Store::sealing_key(*id), &[][..]).unwrap();
        // read meanwhile, each entry in both places is read once
        assert_eq!(all_lines(&store), want);
        drop(store);
        let store = Store::open(&dir, &cfg).unwrap();
        assert_eq!(store.data.len(), in_sled, "the left entries went at open");
        assert!(store.data.scan_prefix(K_SEALING).next().is_none());
        assert_eq!(all_lines(&store), want);
        assert_eq!(store.stats().unwrap().records, stats.records);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn all_lines(store: &Store) -> Vec<String> {
        store
            .query(&Query::default())
            .unwrap()
            .map(|r| r.unwrap().line().to_string())
            .collect()
    }

    fn segment_files(dir: &Path) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join("segments"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "seg"))
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_crash_between_segment_write_and_sled_batch_leaves_no_trace() {
        let dir = std::env::temp_dir().join(format!("roadctx-segcrash-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let recs: Vec<NewRecord> = (0..30).map(|t| rec(t, "a", 47.0)).collect();
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        store.put_batch(&recs[..20]).unwrap();
        drop(store);
        // bytes a killed writer left past the recorded end, and a segment it had started
        let seg = segment_files(&dir).pop().unwrap();
        let len = std::fs::metadata(&seg).unwrap().len();
        let mut f = std::fs::OpenOptions::new().append(true).open(&seg).unwrap();
        std::io::Write::write_all(&mut f, &[0xAB; 777]).unwrap();
        std::fs::write(dir.join("segments/00000099.seg"), b"RCTXSEG1...").unwrap();
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        assert_eq!(std::fs::metadata(&seg).unwrap().len(), len);
        assert_eq!(segment_files(&dir), vec![seg]);
        assert_eq!(all_lines(&store).len(), 20);
        assert_eq!(store.put_batch(&recs).unwrap().inserted, 10);
        let want: Vec<String> = recs.iter().map(|r| r.line.clone()).collect();
        assert_eq!(all_lines(&store), want);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn copy_dir(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                copy_dir(&e.path(), &to.join(e.file_name()));
            } else {
                std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
            }
        }
    }

    #[test]
    fn acknowledged_records_the_index_never_wrote_are_indexed_again_from_the_log() {
        let dir = std::env::temp_dir().join(format!("roadctx-replay-{}", std::process::id()));
        let copy = dir.with_extension("crashed");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&copy);
        // sled never writes the index on its own: only the log is on disk
        let cfg = StoreConfig {
            index_flush_ms: None,
            segment_bytes: 4096,
            ..StoreConfig::default()
        };
        let store = Store::open(&dir, &cfg).unwrap();
        // sled's files as they were before the writes: sled may write its log at any time
        // (it did while segments were sealed), it need not
        copy_dir(&dir, &copy);
        let recs: Vec<NewRecord> = (0..40)
            .flat_map(|t| [rec(t, "a", 47.0), rec(t, "b", 47.01)])
            .collect();
        for chunk in recs.chunks(16) {
            store.put_batch(chunk).unwrap();
        }
        // what a SIGKILL leaves: the synced segment log (and sealed files) as they are now
        copy_dir(&dir.join("segments"), &copy.join("segments"));
        copy_dir(&dir.join("sealed"), &copy.join("sealed"));
        drop(store);
        let store = Store::open(&copy, &cfg).unwrap();
        assert!(store.recovered_blocks() > 0);
        // the sealed files no committed record names were deleted at open
        assert_eq!(std::fs::read_dir(copy.join("sealed")).unwrap().count(), 0);
        let mut want: Vec<(i64, String, String)> = recs
            .iter()
            .map(|r| (r.key.ts_us, r.key.object.clone(), r.line.clone()))
            .collect();
        want.sort();
        let want: Vec<String> = want.into_iter().map(|w| w.2).collect();
        assert_eq!(all_lines(&store), want);
        assert_eq!(store.stats().unwrap().records, recs.len() as u64);
        let b: Vec<String> = store
            .query(&Query {
                object: Some("b".into()),
                ..Query::default()
            })
            .unwrap()
            .map(|r| r.unwrap().line().to_string())
            .collect();
        assert_eq!(b.len(), 40);
        assert_eq!(
            store.put_batch(&recs).unwrap().duplicates,
            recs.len() as u64
        );
        // indexed once: a second open finds nothing more to do
        drop(store);
        let store = Store::open(&copy, &cfg).unwrap();
        assert_eq!(store.recovered_blocks(), 0);
        assert_eq!(store.stats().unwrap().records, recs.len() as u64);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&copy);
    }

    #[test]
    fn blocks_a_power_cut_took_are_dropped_and_the_rest_answers() {
        let dir = std::env::temp_dir().join(format!("roadctx-segcut-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let early: Vec<NewRecord> = (0..10).map(|t| rec(t, "a", 47.0)).collect();
        let late: Vec<NewRecord> = (10..20).map(|t| rec(t, "a", 47.0)).collect();
        store.put_batch(&early).unwrap();
        let seg = segment_files(&dir).pop().unwrap();
        let cut = std::fs::metadata(&seg).unwrap().len();
        store.put_batch(&late).unwrap();
        drop(store);
        // the page cache never reached the disk for the second batch
        std::fs::OpenOptions::new()
            .write(true)
            .open(&seg)
            .unwrap()
            .set_len(cut + 5)
            .unwrap();
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let want: Vec<String> = early.iter().map(|r| r.line.clone()).collect();
        assert_eq!(all_lines(&store), want);
        assert_eq!(store.stats().unwrap().records, 10);
        let obj: Vec<String> = store
            .query(&Query {
                object: Some("a".into()),
                ..Query::default()
            })
            .unwrap()
            .map(|r| r.unwrap().line().to_string())
            .collect();
        assert_eq!(obj, want);
        // the lost records can be sent again
        assert_eq!(store.put_batch(&late).unwrap().inserted, 10);
        assert_eq!(all_lines(&store).len(), 20);
        assert_eq!(store.stats().unwrap().records, 20);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_torn_block_reads_as_corruption_not_as_records() {
        let dir = std::env::temp_dir().join(format!("roadctx-segtorn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        // 60 objects in one second and one cell: one block, in object order
        let recs: Vec<NewRecord> = (0..60).map(|i| rec(0, &format!("o{i:02}"), 47.0)).collect();
        store.put_batch(&recs).unwrap();
        assert_eq!(store.stats().unwrap().records, 60);
        let one = |o: &str| -> Result<Vec<String>, QueryError> {
            store
                .query(&Query {
                    object: Some(o.into()),
                    ..Query::default()
                })
                .unwrap()
                .map(|r| r.map(|r| r.line().to_string()))
                .collect()
        };
        assert_eq!(one("o07").unwrap(), vec![recs[7].line.clone()]);
        // tear the last record's bytes (o59's, at the end of the segment)
        let seg = segment_files(&dir).pop().unwrap();
        let len = std::fs::metadata(&seg).unwrap().len();
        let f = std::fs::OpenOptions::new().write(true).open(&seg).unwrap();
        std::os::unix::fs::FileExt::write_all_at(&f, b"XX", len - 3).unwrap();
        // a scan reads the block whole: its CRC fails, the block is skipped and named
        let mut all = store.query(&Query::default()).unwrap();
        assert!(
            all.next().is_none(),
            "no record of the torn block is returned"
        );
        let damaged = all.damaged().to_vec();
        assert_eq!(damaged.len(), 1);
        assert!(damaged[0].reason.contains("checksum"), "{:?}", damaged[0]);
        assert_eq!(damaged[0].records, 60);
        // an indexed query reads its own records' bytes, each checked on its own: the torn
        // one's block is skipped, an intact one still answers
        let mut torn = store
            .query(&Query {
                object: Some("o59".into()),
                ..Query::default()
            })
            .unwrap();
        assert!(torn.next().is_none());
        assert_eq!(torn.damaged(), &damaged[..]);
        assert_eq!(store.damaged_blocks(), damaged);
        assert_eq!(one("o07").unwrap(), vec![recs[7].line.clone()]);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_outbox_reads_a_piece_at_a_time_in_the_order_stored() {
        let dir = std::env::temp_dir().join(format!("roadctx-outbox-page-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let evs: Vec<_> = (0..25)
            .map(|i| (format!("e{i}"), i64::from(i), format!("{i}").into_bytes()))
            .collect();
        let rules = vec!["r"; evs.len()];
        let keys = store.put_events_unpublished(&evs, &rules).unwrap();
        store.mark_published(&keys[3]).unwrap();
        let mut cursor: Option<Vec<u8>> = None;
        let mut bodies = Vec::new();
        let mut pieces = 0;
        loop {
            let piece = store.unpublished_after(cursor.as_deref(), 10).unwrap();
            if piece.is_empty() {
                break;
            }
            assert!(piece.len() <= 10);
            pieces += 1;
            cursor = piece.last().map(|u| u.key.clone());
            bodies.extend(
                piece
                    .into_iter()
                    .map(|u| String::from_utf8(u.body).unwrap()),
            );
        }
        let expected: Vec<String> = (0..25).filter(|&i| i != 3).map(|i| i.to_string()).collect();
        assert_eq!(bodies, expected);
        assert_eq!(pieces, 3);
        assert_eq!(store.unpublished().unwrap().len(), 24);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn event_retention_removes_old_events_and_keeps_newer_ones_and_the_outbox() {
        let dir = std::env::temp_dir().join(format!("roadctx-evret-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let s = 1_000_000i64;
        let ev = |id: &str, t: i64| {
            (
                id.to_string(),
                t * s,
                format!("{{\"id\":\"{id}\",\"t\":{t}}}").into_bytes(),
            )
        };
        // 2,500 old events (more than one step), `b` old then renewed, `c` new
        let old: Vec<_> = (0..2500)
            .map(|i| ev(&format!("old{i}"), 10 + i % 7))
            .collect();
        store.put_events(&old).unwrap();
        store.put_events(&[ev("b", 20)]).unwrap();
        store.put_events(&[ev("b", 95), ev("c", 100)]).unwrap();
        // an old transition not yet confirmed published: its outbox entry must stay
        let keys = store
            .put_events_unpublished(&[ev("d", 5)], &["slow"])
            .unwrap();
        // a row whose id names a newer transition (a retention pass that crashed between
        // its two removals, or the worker renewing the id meanwhile): the row goes, the
        // id's entry and newer row stay
        store.put_events(&[ev("y", 90)]).unwrap();
        store
            .events
            .insert(event_key(15 * s, "y"), &b"{}"[..])
            .unwrap();
        let policy = Retention {
            events_max_age_us: Some(30 * s),
            ..Retention::default()
        };
        let stats = store.retain(&policy, 100 * s).unwrap();
        assert_eq!(stats.events, 2500 + 1 + 1, "{stats:?}");
        assert_eq!(stats.records, 0);
        let left: Vec<(String, i64)> = store
            .events_between(i64::MIN, i64::MAX)
            .unwrap()
            .into_iter()
            .map(|(id, ts, _)| (id, ts / s))
            .collect();
        assert_eq!(
            left,
            vec![("y".into(), 90), ("b".into(), 95), ("c".into(), 100)]
        );
        assert!(store.event("old3").unwrap().is_none());
        assert!(store.event("d").unwrap().is_none());
        assert_eq!(store.event("b").unwrap().unwrap(), ev("b", 95).2);
        assert_eq!(store.event("y").unwrap().unwrap(), ev("y", 90).2);
        assert!(
            store.events.get(id_key("old3")).unwrap().is_none(),
            "id row kept"
        );
        assert!(
            store.is_unpublished(&keys[0]),
            "the outbox entry went with its event"
        );
        assert_eq!(store.unpublished().unwrap().len(), 1);
        // nothing older is left: a second pass removes nothing
        assert_eq!(store.retain(&policy, 100 * s).unwrap().events, 0);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn retention_deletes_segment_files_it_emptied() {
        let dir = std::env::temp_dir().join(format!("roadctx-segret-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = StoreConfig {
            segment_bytes: 600,
            ..StoreConfig::default()
        };
        let store = Store::open(&dir, &cfg).unwrap();
        for t in 0..60 {
            store.put_batch(&[rec(t, "a", 47.0)]).unwrap();
        }
        let before = segment_files(&dir).len();
        assert!(before > 10, "{before}");
        let now = 1_768_464_000_000_000 + 60_000_000;
        let removed = store
            .retain(
                &Retention {
                    max_age_us: Some(10_000_000),
                    max_bytes: None,
                    events_max_age_us: None,
                },
                now,
            )
            .unwrap();
        assert_eq!(removed.records, 50);
        let after = segment_files(&dir).len();
        assert!(after * 4 < before, "{before} -> {after}");
        assert_eq!(all_lines(&store).len(), 10);
        drop(store);
        let store = Store::open(&dir, &cfg).unwrap();
        assert_eq!(all_lines(&store).len(), 10);
        assert_eq!(segment_files(&dir).len(), after);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Uniform numbers in [0, 1) from a xorshift generator.
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut x = seed;
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Circle centres for the box tests: the equator, a city, near the antimeridian, a pole.
    const CENTRES: [(f64, f64); 4] = [
        (0.0, 0.0),
        (40.7484, -73.9846),
        (-66.0, 179.99),
        (89.9, 10.0),
    ];

    #[test]
    fn the_near_box_holds_every_point_of_the_circle() {
        let mut rnd = uniform(0x2545_f491_4f6c_dd1d);
        let mut inside = 0;
        for &(lat, lon) in &CENTRES {
            for &r in &[1.0, 50.0, 10_000.0, 2_000_000.0] {
                let n = Near {
                    lat,
                    lon,
                    radius_m: r,
                };
                let Some((dlat, dlon)) = near_box(&n) else {
                    continue;
                };
                // points around the circle's rim, just inside it
                let span = (r / 111_000.0 * 3.0).min(90.0);
                for _ in 0..20_000 {
                    let plat = (lat + (rnd() * 2.0 - 1.0) * span).clamp(-90.0, 90.0);
                    let mut plon = lon + (rnd() * 2.0 - 1.0) * span * 4.0;
                    plon = (plon + 540.0).rem_euclid(360.0) - 180.0;
                    if haversine_m(lat, lon, plat, plon) <= r {
                        inside += 1;
                        let dl = (plon - lon).abs();
                        assert!((plat - lat).abs() <= dlat, "{n:?} {plat},{plon}");
                        assert!(dl.min(360.0 - dl) <= dlon, "{n:?} {plat},{plon}");
                    }
                }
            }
        }
        assert!(inside > 10_000, "{inside}");
    }

    #[test]
    fn every_point_of_the_inner_box_is_in_the_circle() {
        let mut checked = 0;
        let mut rnd = uniform(0x9e37_79b9_7f4a_7c15);
        for &(lat, lon) in &CENTRES {
            for &r in &[0.5, 50.0, 10_000.0, 2_000_000.0] {
                let n = Near {
                    lat,
                    lon,
                    radius_m: r,
                };
                let Some((ilat, ilon)) = inner_box(&n) else {
                    continue;
                };
                let (olat, olon) = near_box(&n).unwrap();
                assert!(ilat <= olat && ilon <= olon, "{n:?}");
                for _ in 0..20_000 {
                    // corners and edges first: the box's worst points
                    let (u, v) = match rnd() {
                        t if t < 0.25 => (1.0, 1.0),
                        t if t < 0.5 => (1.0, rnd() * 2.0 - 1.0),
                        _ => (rnd() * 2.0 - 1.0, rnd() * 2.0 - 1.0),
                    };
                    let sign = if rnd() < 0.5 { -1.0 } else { 1.0 };
                    let plat = (lat + sign * u * ilat).clamp(-90.0, 90.0);
                    let mut plon = lon + v * ilon;
                    plon = (plon + 540.0).rem_euclid(360.0) - 180.0;
                    let d = haversine_m(lat, lon, plat, plon);
                    assert!(d <= r, "{n:?} {plat},{plon}: {d}");
                    checked += 1;
                }
            }
        }
        assert!(checked >= 200_000, "{checked}");
    }

    #[test]
    fn cell_cover_contains_the_circle() {
        let n = Near {
            lat: 40.7484,
            lon: -73.9846,
            radius_m: 50.0,
        };
        let cells = cells_covering(&n).unwrap();
        for k in 0..36 {
            let a = (k as f64 * 10.0).to_radians();
            let lat = n.lat + 49.9 / 111_132.0 * a.cos();
            let lon = n.lon + 49.9 / (111_320.0 * n.lat.to_radians().cos()) * a.sin();
            assert!(cells.contains(&cell_of(lat, lon)), "{lat},{lon}");
        }
        assert!(cells_covering(&Near {
            lat: 0.0,
            lon: 0.0,
            radius_m: 1e6
        })
        .is_none());
    }
    #[test]
    fn blocks_of_one_bucket_share_their_index_entries_and_retention_keeps_them_exact() {
        let dir = std::env::temp_dir().join(format!("roadctx-parts-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let at = |ms: i64, obj: &str| {
            let t = chrono::DateTime::from_timestamp_millis(1_768_464_000_000 + ms).unwrap();
            NewRecord::from_line(&format!(
                r#"{{"ts":"{}","object":"{obj}","class":"car","lat":48.1,"lon":8.5}}"#,
                t.to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
            ))
            .unwrap()
        };
        // 20 batches of 3 objects in two buckets (as a daemon writes every 50 ms): 40 and
        // 20 blocks, but one `o` key per object and bucket while MAX_PARTS allows
        for b in 0..20 {
            let recs: Vec<NewRecord> = ["a", "b", "c"].iter().map(|o| at(b * 50, o)).collect();
            store.put_batch(&recs).unwrap();
            if b < 10 {
                store.put_batch(&[at(1000 + b * 50, "a")]).unwrap();
            }
        }
        let keys = |head: &[u8]| store.data.scan_prefix(head).count();
        // bucket 0: 20 blocks of a, in entries of at most MAX_PARTS; bucket 1: 10 blocks
        assert_eq!(
            keys(&named_prefix(b'o', "a")),
            20usize.div_ceil(MAX_PARTS) + 1
        );
        assert_eq!(keys(&named_prefix(b'o', "b")), 20usize.div_ceil(MAX_PARTS));
        let count = |store: &Store, obj: &str| {
            store
                .query(&Query {
                    object: Some(obj.into()),
                    ..Query::default()
                })
                .unwrap()
                .map(|r| r.unwrap().line().to_string())
                .collect::<Vec<_>>()
        };
        assert_eq!(count(&store, "a").len(), 30);
        assert_eq!(count(&store, "c").len(), 20);
        let near = |store: &Store| {
            store
                .query(&Query {
                    near: Some(Near {
                        lat: 48.1,
                        lon: 8.5,
                        radius_m: 10.0,
                    }),
                    ..Query::default()
                })
                .unwrap()
                .count()
        };
        assert_eq!(near(&store), 70);
        // size retention cuts bucket 0 in the middle: what an index still names must be
        // exactly what a time scan (the block keys) still finds
        let bytes = store.counter(K_BYTES).unwrap();
        let gone = store
            .retain(
                &Retention {
                    max_age_us: None,
                    max_bytes: Some(bytes * 2 / 3),
                    events_max_age_us: None,
                },
                0,
            )
            .unwrap();
        assert!(gone.blocks > 0 && gone.blocks < 20, "{gone:?}");
        let scan = all_lines(&store);
        for obj in ["a", "b", "c"] {
            let want: Vec<String> = scan
                .iter()
                .filter(|l| l.contains(&format!("\"object\":\"{obj}\"")))
                .cloned()
                .collect();
            assert_eq!(count(&store, obj), want, "object {obj}");
        }
        assert_eq!(near(&store), scan.len());
        // writing on into the cut bucket and reopening change nothing of that
        store.put_batch(&[at(975, "b")]).unwrap();
        drop(store);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let scan = all_lines(&store);
        assert_eq!(near(&store), scan.len());
        let b_scan = scan
            .iter()
            .filter(|l| l.contains("\"object\":\"b\""))
            .count();
        assert_eq!(count(&store, "b").len(), b_scan);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A record of `obj` (class by its name's first letter) at `ms` after the tests' epoch,
    /// somewhere within a few hundred metres.
    fn placed(ms: i64, obj: &str, k: u32) -> NewRecord {
        let t = chrono::DateTime::from_timestamp_millis(1_768_464_000_000 + ms).unwrap();
        let class = if obj.starts_with('p') {
            "person"
        } else {
            "car"
        };
        NewRecord::from_line(&format!(
            r#"{{"ts":"{}","object":"{obj}","class":"{class}","lat":{},"lon":{},"k":{k}}}"#,
            t.to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            48.1 + f64::from(k % 7) * 0.0011,
            8.5 + f64::from(k % 5) * 0.0013,
        ))
        .unwrap()
    }

    fn lines_of(store: &Store, q: Query) -> Vec<String> {
        store
            .query(&q)
            .unwrap()
            .map(|r| r.unwrap().line().to_string())
            .collect()
    }

    /// What the queries of the kept history answer: a time scan, each object, each class,
    /// two circles, a time window.
    fn answers(store: &Store, from_us: i64, objects: &[String]) -> Vec<Vec<String>> {
        let from = Query {
            from_us: Some(from_us),
            ..Query::default()
        };
        let mut out = vec![lines_of(store, from.clone())];
        for o in objects {
            out.push(lines_of(
                store,
                Query {
                    object: Some(o.clone()),
                    ..from.clone()
                },
            ));
        }
        for c in ["car", "person"] {
            out.push(lines_of(
                store,
                Query {
                    class: Some(c.into()),
                    ..from.clone()
                },
            ));
        }
        for (lat, r) in [(48.1, 30.0), (48.1044, 200.0)] {
            out.push(lines_of(
                store,
                Query {
                    near: Some(Near {
                        lat,
                        lon: 8.5026,
                        radius_m: r,
                    }),
                    ..from.clone()
                },
            ));
        }
        out.push(lines_of(
            store,
            Query {
                from_us: Some((1_768_464_000_000 + 25_000) * 1000),
                to_us: Some((1_768_464_000_000 + 29_500) * 1000),
                ..Query::default()
            },
        ));
        out
    }

    #[test]
    fn retention_leaves_the_kept_history_exactly_as_it_was_and_indexed() {
        let dir = std::env::temp_dir().join(format!("roadctx-retsame-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = StoreConfig {
            segment_bytes: 64 << 10,
            ..StoreConfig::default()
        };
        let store = Store::open(&dir, &cfg).unwrap();
        let objects: Vec<String> = (0..12)
            .map(|i| format!("{}{i}", if i % 3 == 0 { 'p' } else { 'v' }))
            .collect();
        // 40 s as a daemon writes them (a batch every 100 ms: entries of several parts),
        // plus late records of earlier seconds
        for b in 0..400i64 {
            let recs: Vec<NewRecord> = objects
                .iter()
                .enumerate()
                .map(|(i, o)| placed(b * 100, o, (b as u32 / 10) + i as u32))
                .collect();
            store.put_batch(&recs).unwrap();
            if b % 37 == 5 {
                store
                    .put_batch(&[placed((b - 30).max(0) * 100 + 7, "late", b as u32)])
                    .unwrap();
            }
        }
        let mut objects = objects;
        objects.push("late".into());
        let cut_us = (1_768_464_000_000 + 22_000) * 1000;
        let total = store.stats().unwrap().records;
        let before = answers(&store, cut_us, &objects);
        let kept = before[0].len() as u64;
        assert!(kept > 0 && kept < total, "{kept} of {total}");
        let removed = store
            .retain(
                &Retention {
                    max_age_us: Some(18_000_000),
                    max_bytes: None,
                    events_max_age_us: None,
                },
                cut_us + 18_000_000,
            )
            .unwrap();
        assert_eq!(removed.records, total - kept);
        assert_eq!(store.stats().unwrap().records, kept);
        // nothing older is left, and every query of the rest answers as before
        assert_eq!(all_lines(&store), before[0]);
        assert_eq!(answers(&store, cut_us, &objects), before);
        assert_eq!(answers(&store, i64::MIN, &objects), before);
        // and so after a reopen, and with more written into the kept seconds
        drop(store);
        let store = Store::open(&dir, &cfg).unwrap();
        assert_eq!(answers(&store, i64::MIN, &objects), before);
        assert_eq!(store.stats().unwrap().records, kept);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_retention_pass_releases_the_writer_lock_between_steps() {
        let dir = std::env::temp_dir().join(format!("roadctx-retlock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        // 20 seconds of 3 blocks each, then one second of 300 blocks (one record a batch)
        for b in 0..60i64 {
            store
                .put_batch(&[placed(b / 3 * 1000 + b % 3, "a", 0)])
                .unwrap();
        }
        for i in 0..300i64 {
            store.put_batch(&[placed(20_000 + i, "b", 0)]).unwrap();
        }
        store.put_batch(&[placed(40_000, "c", 0)]).unwrap();
        let mut steps = Vec::new();
        let mut last = 0u64;
        let mut written = 0i64;
        let stats = store
            .retain_steps(
                &Retention {
                    max_age_us: Some(10_000_000),
                    max_bytes: None,
                    events_max_age_us: None,
                },
                (1_768_464_000_000 + 40_000) * 1000,
                |s| {
                    // the lock is free between steps: a writer gets in
                    assert!(
                        store.recent.try_lock().is_ok(),
                        "writer lock held between steps"
                    );
                    store
                        .put_batch(&[placed(41_000 + written, "w", 1)])
                        .unwrap();
                    written += 1;
                    steps.push(s.blocks - last);
                    last = s.blocks;
                },
            )
            .unwrap();
        assert_eq!(stats.blocks, 360);
        assert_eq!(stats.records, 360);
        // one step per second of history, the 300-block second in two
        assert_eq!(steps.len(), 22, "{steps:?}");
        assert!(
            steps.iter().all(|&n| n <= RETAIN_STEP_BLOCKS as u64),
            "{steps:?}"
        );
        assert_eq!(steps.iter().sum::<u64>(), 360);
        let lines = all_lines(&store);
        assert_eq!(lines.len() as i64, 1 + written);
        assert_eq!(
            lines_of(
                &store,
                Query {
                    object: Some("w".into()),
                    ..Query::default()
                }
            )
            .len() as i64,
            written
        );
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_event_stored_twice_in_one_call_keeps_one_row() {
        let dir = std::env::temp_dir().join(format!("roadctx-evtwice-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        let ev = |ts: i64, st: &str| ("e1".to_string(), ts, st.as_bytes().to_vec());
        // a start and its end in one call, then an update of another id and the end again
        let keys = store
            .put_events_unpublished(&[ev(10, "start"), ev(20, "end")], &["r", "r"])
            .unwrap();
        assert_eq!(keys.len(), 2);
        let rows = store.events_between(i64::MIN, i64::MAX).unwrap();
        assert_eq!(rows, vec![("e1".to_string(), 20, b"end".to_vec())]);
        store.put_events(&[ev(30, "end2")]).unwrap();
        let rows = store.events_between(i64::MIN, i64::MAX).unwrap();
        assert_eq!(rows, vec![("e1".to_string(), 30, b"end2".to_vec())]);
        // the outbox holds both transitions of the first call, in order, until marked
        let out = store.unpublished().unwrap();
        assert_eq!(out.len(), 2);
        assert_eq!(
            (out[0].rule.as_str(), &out[0].body[..]),
            ("r", &b"start"[..])
        );
        assert_eq!(&out[1].body[..], b"end");
        store.mark_published(&keys[0]).unwrap();
        assert_eq!(store.unpublished().unwrap().len(), 1);
        // a key that is not the outbox's is ignored
        store.mark_published(b"ie1").unwrap();
        assert!(store.event("e1").unwrap().is_some());
        drop(store);
        let store = Store::open(&dir, &StoreConfig::default()).unwrap();
        assert_eq!(store.unpublished().unwrap()[0].key, keys[1]);
        assert_eq!(store.stats().unwrap().events, 1);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_batch_a_kill_cut_short_is_recovered_whole_or_not_at_all() {
        let dir = std::env::temp_dir().join(format!("roadctx-cutbatch-{}", std::process::id()));
        let copy = dir.with_extension("killed");
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&copy);
        let cfg = StoreConfig {
            index_flush_ms: None,
            ..StoreConfig::default()
        };
        let store = Store::open(&dir, &cfg).unwrap();
        let a: Vec<NewRecord> = (0..20).map(|t| rec(t, "a", 47.0)).collect();
        store.put_batch(&a).unwrap();
        store.flush().unwrap();
        let seg = segment_files(&dir).pop().unwrap();
        let end_a = std::fs::metadata(&seg).unwrap().len();
        // one batch of 40 blocks (one per second), never acknowledged: the kill came
        // while its one write was being copied into the page cache
        let b: Vec<NewRecord> = (100..140).map(|t| rec(t, "b", 47.0)).collect();
        store.write_batch(&b).unwrap();
        copy_dir(&dir, &copy);
        drop(store);
        let seg = segment_files(&copy).pop().unwrap();
        let full = std::fs::metadata(&seg).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(&seg)
            .unwrap()
            .set_len(end_a + (full - end_a) / 2)
            .unwrap();
        let store = Store::open(&copy, &cfg).unwrap();
        let got = all_lines(&store);
        let a_lines: Vec<String> = a.iter().map(|r| r.line.clone()).collect();
        assert_eq!(got, a_lines, "a batch was recovered in part");
        assert_eq!(store.stats().unwrap().records, 20);
        // the store goes on from there
        assert_eq!(store.put_batch(&b).unwrap().inserted, 40);
        drop(store);
        let store = Store::open(&copy, &cfg).unwrap();
        assert_eq!(all_lines(&store).len(), 60);
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&copy);
    }
}
