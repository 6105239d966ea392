//! The embedded context store: fused records, their indexes and fired events on disk.
//!
//! This is the only module that talks to sled. Layout, decided by measurement (see
//! BENCHMARKS.md): records are grouped into *blocks*, one per object per time bucket
//! (default 1 s), in one compact binary value that keeps the original JSON line of every
//! record. One tree `data` holds, under one-byte prefixes,
//!
//! | prefix | key | value |
//! |---|---|---|
//! | `r` | bucket start (µs, big-endian, sign-flipped) · object · `0` | the block |
//! | `o` | object · `0` · bucket | empty (object index) |
//! | `c` | class · `0` · bucket · object · `0` | empty (class index) |
//! | `g` | spatial cell (lat, lon in 0.001° steps) · bucket · object · `0` | empty |
//!
//! so a time range is one ordered scan of `r` keys, and a block and its index entries are
//! written in one atomic batch. Counters (records, bytes) live in the same tree under
//! `\0`-prefixed keys, updated in the same batch. `events` holds fired events by time and
//! by id; `meta` holds the schema version, checked at open.
//!
//! Durability: [`Store::put_batch`] returns only after sled has flushed the batch to disk;
//! a record counts as accepted from then on. Re-ingesting an identical record (same time,
//! object and line) is a no-op; records arriving out of order land in their block in order.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};

use crate::record::KeyFields;

/// Schema version written by this build; a store with a higher version is refused.
pub const SCHEMA_VERSION: u32 = 1;
/// Default time bucket of a block, in microseconds.
pub const DEFAULT_BUCKET_US: i64 = 1_000_000;
/// Spatial cell size of the geo index, in degrees of latitude and longitude.
pub const CELL_DEG: f64 = 0.001;
/// A near query that would scan more cells than this falls back to a time scan.
const MAX_CELLS: usize = 1024;
const BLOCK_VERSION: u8 = 1;
const K_RECORDS: &[u8] = b"\0records";
const K_BYTES: &[u8] = b"\0bytes";
const K_SCHEMA: &[u8] = b"schema_version";
const K_BUCKET: &[u8] = b"bucket_us";

/// How a store is opened.
#[derive(Debug, Clone)]
pub struct StoreConfig {
    /// Page cache size in bytes.
    pub cache_bytes: u64,
    /// Time bucket of a block for a new store, in microseconds (an existing store keeps its own).
    pub bucket_us: i64,
}

impl Default for StoreConfig {
    fn default() -> Self {
        StoreConfig {
            cache_bytes: 32 << 20,
            bucket_us: DEFAULT_BUCKET_US,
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
}

/// A record read back from the store.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredRecord {
    /// Microseconds since the Unix epoch (UTC).
    pub ts_us: i64,
    /// Object id.
    pub object: String,
    /// Object class.
    pub class: String,
    /// WGS84 latitude in degrees.
    pub lat: f64,
    /// WGS84 longitude in degrees.
    pub lon: f64,
    /// The JSON line exactly as ingested.
    pub line: String,
}

impl StoredRecord {
    /// Parses the stored line into a full typed record.
    pub fn record(&self) -> Result<crate::record::Record, crate::record::RecordError> {
        crate::record::Record::from_line(&self.line)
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
}

/// What a retention pass removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RetentionStats {
    /// Blocks removed.
    pub blocks: u64,
    /// Records removed.
    pub records: u64,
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

/// The embedded store. Cheap to clone (shares the open database).
#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    data: sled::Tree,
    events: sled::Tree,
    path: PathBuf,
    bucket_us: i64,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store")
            .field("path", &self.path)
            .field("bucket_us", &self.bucket_us)
            .finish()
    }
}

fn db_err(path: &Path, e: sled::Error) -> OpenError {
    let reason = match &e {
        sled::Error::Io(io) if io.kind() == std::io::ErrorKind::WouldBlock => {
            "it is locked by another roadctx process".to_string()
        }
        other => other.to_string(),
    };
    OpenError::Db {
        path: path.to_path_buf(),
        reason,
    }
}

fn w(e: sled::Error) -> WriteError {
    WriteError::Db(e.to_string())
}

fn q(e: sled::Error) -> QueryError {
    QueryError::Db(e.to_string())
}

impl Store {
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
                return Err(OpenError::NotAStore(path.to_path_buf()));
            }
        }
        let db = sled::Config::new()
            .path(path)
            .cache_capacity(config.cache_bytes)
            .mode(sled::Mode::HighThroughput)
            .open()
            .map_err(|e| db_err(path, e))?;
        let meta = db.open_tree("meta").map_err(|e| db_err(path, e))?;
        let data = db.open_tree("data").map_err(|e| db_err(path, e))?;
        let events = db.open_tree("events").map_err(|e| db_err(path, e))?;
        let bucket_us = match meta.get(K_SCHEMA).map_err(|e| db_err(path, e))? {
            Some(v) => {
                let found = read_u32(&v).ok_or_else(|| OpenError::NotAStore(path.to_path_buf()))?;
                if found > SCHEMA_VERSION {
                    return Err(OpenError::NewerSchema {
                        path: path.to_path_buf(),
                        found,
                    });
                }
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
        Ok(Store {
            db,
            data,
            events,
            path: path.to_path_buf(),
            bucket_us,
        })
    }

    /// The directory this store lives in.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn bucket_of(&self, ts_us: i64) -> i64 {
        ts_us.div_euclid(self.bucket_us) * self.bucket_us
    }

    /// Writes a batch of records and their index entries atomically, then flushes:
    /// when this returns `Ok`, every record of the batch is durable.
    pub fn put_batch(&self, records: &[NewRecord]) -> Result<BatchStats, WriteError> {
        let mut groups: BTreeMap<(i64, &str), Vec<BlockEntry>> = BTreeMap::new();
        for r in records {
            groups
                .entry((self.bucket_of(r.key.ts_us), r.key.object.as_str()))
                .or_default()
                .push(BlockEntry {
                    ts_us: r.key.ts_us,
                    lat: r.key.lat,
                    lon: r.key.lon,
                    class: r.key.class.clone(),
                    line: r.line.clone(),
                });
        }
        let mut batch = sled::Batch::default();
        let mut stats = BatchStats::default();
        let mut delta_bytes: i64 = 0;
        for ((bucket, object), mut fresh) in groups {
            let rkey = record_key(bucket, object);
            let (mut entries, old_len) = match self.data.get(&rkey).map_err(w)? {
                Some(v) => (
                    decode_block(&v).map_err(WriteError::Corrupt)?,
                    v.len() as i64,
                ),
                None => (Vec::new(), 0),
            };
            let before = entries.len();
            let offered = fresh.len();
            entries.append(&mut fresh);
            entries.sort_by(|a, b| a.ts_us.cmp(&b.ts_us).then_with(|| a.line.cmp(&b.line)));
            entries.dedup_by(|a, b| a.ts_us == b.ts_us && a.line == b.line);
            let added = entries.len() - before;
            stats.inserted += added as u64;
            stats.duplicates += (offered - added) as u64;
            if added == 0 {
                continue;
            }
            let value = encode_block(&entries);
            delta_bytes += value.len() as i64 - old_len;
            let classes: BTreeSet<&str> = entries.iter().map(|e| e.class.as_str()).collect();
            let cells: BTreeSet<(u32, u32)> =
                entries.iter().map(|e| cell_of(e.lat, e.lon)).collect();
            batch.insert(rkey, value);
            batch.insert(object_key(object, bucket), &[] as &[u8]);
            for c in classes {
                batch.insert(class_key(c, bucket, object), &[] as &[u8]);
            }
            for c in cells {
                batch.insert(cell_key(c, bucket, object), &[] as &[u8]);
            }
        }
        if stats.inserted > 0 {
            let recs = self.counter(K_RECORDS).map_err(w)? + stats.inserted;
            let bytes = (self.counter(K_BYTES).map_err(w)? as i64 + delta_bytes).max(0) as u64;
            batch.insert(K_RECORDS, &recs.to_be_bytes());
            batch.insert(K_BYTES, &bytes.to_be_bytes());
            self.data.apply_batch(batch).map_err(w)?;
        }
        self.db.flush().map_err(w)?;
        Ok(stats)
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
            events: (self.events.scan_prefix(b"i").count()) as u64,
            disk_bytes: self.db.size_on_disk().map_err(q)?,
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
            if !(n.radius_m.is_finite() && n.radius_m >= 0.0)
                || !(-90.0..=90.0).contains(&n.lat)
                || !(-180.0..=180.0).contains(&n.lon)
            {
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
        let source = if let Some(obj) = &query.object {
            let mut lo = b"o".to_vec();
            lo.extend_from_slice(obj.as_bytes());
            lo.push(0);
            let prefix_len = lo.len();
            let mut hi = lo.clone();
            lo.extend_from_slice(&enc_i64(from_b));
            hi.extend_from_slice(&enc_i64(to_b));
            let mut keys = Vec::new();
            for k in self.data.range(lo..=hi) {
                let (k, _) = k.map_err(q)?;
                let b = k
                    .get(prefix_len..prefix_len + 8)
                    .and_then(dec_i64)
                    .ok_or_else(|| corrupt("object index"))?;
                keys.push((b, obj.clone()));
            }
            Source::Keys(keys.into())
        } else if let Some(cells) = query.near.as_ref().and_then(cells_covering) {
            let mut set = BTreeSet::new();
            for c in cells {
                self.collect_index(&cell_prefix(c), from_b, to_b, &mut set)?;
            }
            Source::Keys(set.into_iter().collect())
        } else if let Some(class) = &query.class {
            let mut p = b"c".to_vec();
            p.extend_from_slice(class.as_bytes());
            p.push(0);
            let mut set = BTreeSet::new();
            self.collect_index(&p, from_b, to_b, &mut set)?;
            Source::Keys(set.into_iter().collect())
        } else {
            let mut lo = b"r".to_vec();
            lo.extend_from_slice(&enc_i64(from_b));
            let mut hi = b"r".to_vec();
            hi.extend_from_slice(&enc_i64(to_b));
            hi.push(0xff);
            Source::Scan(Box::new(self.data.range(lo..=hi)))
        };
        Ok(QueryIter {
            store: self.clone(),
            query: query.clone(),
            source,
            pending: None,
            out: VecDeque::new(),
            emitted: 0,
            done: false,
        })
    }

    /// Collects (bucket, object) pairs from an index whose keys are `prefix · bucket · object · 0`.
    fn collect_index(
        &self,
        prefix: &[u8],
        from_b: i64,
        to_b: i64,
        set: &mut BTreeSet<(i64, String)>,
    ) -> Result<(), QueryError> {
        let mut lo = prefix.to_vec();
        lo.extend_from_slice(&enc_i64(from_b));
        let mut hi = prefix.to_vec();
        hi.extend_from_slice(&enc_i64(to_b));
        hi.push(0xff);
        for k in self.data.range(lo..=hi) {
            let (k, _) = k.map_err(q)?;
            let rest = k.get(prefix.len()..).ok_or_else(|| corrupt("index key"))?;
            let b = rest
                .get(..8)
                .and_then(dec_i64)
                .ok_or_else(|| corrupt("index key"))?;
            let obj = rest
                .get(8..rest.len().saturating_sub(1))
                .ok_or_else(|| corrupt("index key"))?;
            set.insert((b, String::from_utf8_lossy(obj).into_owned()));
        }
        Ok(())
    }

    fn block(&self, bucket: i64, object: &str) -> Result<Vec<BlockEntry>, QueryError> {
        match self.data.get(record_key(bucket, object)).map_err(q)? {
            Some(v) => decode_block(&v).map_err(QueryError::Corrupt),
            None => Ok(Vec::new()),
        }
    }

    /// Removes whole blocks by age (relative to `now_us`) and then by size, oldest first,
    /// with their index entries; each removal is one atomic range delete, flushed.
    pub fn retain(&self, policy: &Retention, now_us: i64) -> Result<RetentionStats, WriteError> {
        let mut stats = RetentionStats::default();
        if let Some(age) = policy.max_age_us {
            let cutoff = self.bucket_of(now_us.saturating_sub(age));
            loop {
                let removed = self.remove_oldest(|bucket, _| bucket < cutoff, 256)?;
                stats.blocks += removed.blocks;
                stats.records += removed.records;
                if removed.blocks == 0 {
                    break;
                }
            }
        }
        if let Some(cap) = policy.max_bytes {
            while self.counter(K_BYTES).map_err(w)? > cap {
                let excess = self.counter(K_BYTES).map_err(w)? - cap;
                let mut freed = 0u64;
                let removed = self.remove_oldest(
                    |_, len| {
                        let go = freed < excess;
                        freed += len as u64;
                        go
                    },
                    256,
                )?;
                stats.blocks += removed.blocks;
                stats.records += removed.records;
                if removed.blocks == 0 {
                    break;
                }
            }
        }
        Ok(stats)
    }

    /// Removes up to `max` of the oldest blocks while `keep_going(bucket, value_len)` says so.
    fn remove_oldest(
        &self,
        mut keep_going: impl FnMut(i64, usize) -> bool,
        max: usize,
    ) -> Result<RetentionStats, WriteError> {
        let mut batch = sled::Batch::default();
        let mut stats = RetentionStats::default();
        let mut bytes = 0u64;
        for item in self.data.scan_prefix(b"r").take(max) {
            let (k, v) = item.map_err(w)?;
            let bucket = k
                .get(1..9)
                .and_then(dec_i64)
                .ok_or_else(|| WriteError::Corrupt("record key".into()))?;
            if !keep_going(bucket, v.len()) {
                break;
            }
            let object = k
                .get(9..k.len().saturating_sub(1))
                .ok_or_else(|| WriteError::Corrupt("record key".into()))?;
            let object = String::from_utf8_lossy(object).into_owned();
            let entries = decode_block(&v).map_err(WriteError::Corrupt)?;
            for c in entries
                .iter()
                .map(|e| e.class.as_str())
                .collect::<BTreeSet<_>>()
            {
                batch.remove(class_key(c, bucket, &object));
            }
            for c in entries
                .iter()
                .map(|e| cell_of(e.lat, e.lon))
                .collect::<BTreeSet<_>>()
            {
                batch.remove(cell_key(c, bucket, &object));
            }
            batch.remove(object_key(&object, bucket));
            batch.remove(k);
            stats.blocks += 1;
            stats.records += entries.len() as u64;
            bytes += v.len() as u64;
        }
        if stats.blocks > 0 {
            let recs = self
                .counter(K_RECORDS)
                .map_err(w)?
                .saturating_sub(stats.records);
            let b = self.counter(K_BYTES).map_err(w)?.saturating_sub(bytes);
            batch.insert(K_RECORDS, &recs.to_be_bytes());
            batch.insert(K_BYTES, &b.to_be_bytes());
            self.data.apply_batch(batch).map_err(w)?;
            self.db.flush().map_err(w)?;
        }
        Ok(stats)
    }

    /// Stores fired events (id, time, JSON body), then flushes. Writing an id again replaces it.
    pub fn put_events(&self, events: &[(String, i64, Vec<u8>)]) -> Result<(), WriteError> {
        let mut batch = sled::Batch::default();
        for (id, ts_us, body) in events {
            if let Some(old) = self.events.get(id_key(id)).map_err(w)? {
                if let Some(old_ts) = read_i64(&old) {
                    batch.remove(event_key(old_ts, id));
                }
            }
            batch.insert(event_key(*ts_us, id), body.as_slice());
            batch.insert(id_key(id), &ts_us.to_be_bytes());
        }
        self.events.apply_batch(batch).map_err(w)?;
        self.db.flush().map_err(w)?;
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

    /// Flushes everything written so far (used on shutdown).
    pub fn flush(&self) -> Result<(), WriteError> {
        self.db.flush().map(|_| ()).map_err(w)
    }
}

fn corrupt(what: &str) -> QueryError {
    QueryError::Corrupt(format!("malformed {what}"))
}

enum Source {
    Keys(VecDeque<(i64, String)>),
    Scan(Box<sled::Iter>),
}

/// Lazy iterator over query results, in (time, object) order.
pub struct QueryIter {
    store: Store,
    query: Query,
    source: Source,
    /// A block read from the scan that belongs to the next bucket.
    pending: Option<(i64, String, Vec<BlockEntry>)>,
    out: VecDeque<StoredRecord>,
    emitted: usize,
    done: bool,
}

impl QueryIter {
    /// Loads the next bucket's matching records into `out`.
    fn fill(&mut self) -> Result<(), QueryError> {
        while self.out.is_empty() && !self.done {
            let mut blocks: Vec<(String, Vec<BlockEntry>)> = Vec::new();
            let mut bucket = None;
            match &mut self.source {
                Source::Keys(keys) => {
                    while let Some((b, _)) = keys.front() {
                        if bucket.is_some_and(|cur| cur != *b) {
                            break;
                        }
                        bucket = Some(*b);
                        if let Some((b, obj)) = keys.pop_front() {
                            let entries = self.store.block(b, &obj)?;
                            blocks.push((obj, entries));
                        }
                    }
                }
                Source::Scan(iter) => {
                    if let Some((b, obj, entries)) = self.pending.take() {
                        bucket = Some(b);
                        blocks.push((obj, entries));
                    }
                    for item in iter.by_ref() {
                        let (k, v) = item.map_err(q)?;
                        let b = k
                            .get(1..9)
                            .and_then(dec_i64)
                            .ok_or_else(|| corrupt("record key"))?;
                        let obj = String::from_utf8_lossy(
                            k.get(9..k.len().saturating_sub(1)).unwrap_or_default(),
                        )
                        .into_owned();
                        let entries = decode_block(&v).map_err(QueryError::Corrupt)?;
                        if bucket.is_some_and(|cur| cur != b) {
                            self.pending = Some((b, obj, entries));
                            break;
                        }
                        bucket = Some(b);
                        blocks.push((obj, entries));
                    }
                }
            }
            if bucket.is_none() {
                self.done = true;
                break;
            }
            let mut recs: Vec<StoredRecord> = Vec::new();
            for (obj, entries) in blocks {
                for e in entries {
                    if self.matches(&e) {
                        recs.push(StoredRecord {
                            ts_us: e.ts_us,
                            object: obj.clone(),
                            class: e.class,
                            lat: e.lat,
                            lon: e.lon,
                            line: e.line,
                        });
                    }
                }
            }
            recs.sort_by(|a, b| {
                a.ts_us
                    .cmp(&b.ts_us)
                    .then_with(|| a.object.cmp(&b.object))
                    .then_with(|| a.line.cmp(&b.line))
            });
            self.out.extend(recs);
        }
        Ok(())
    }

    fn matches(&self, e: &BlockEntry) -> bool {
        let q = &self.query;
        if q.from_us.is_some_and(|f| e.ts_us < f) || q.to_us.is_some_and(|t| e.ts_us >= t) {
            return false;
        }
        if q.class.as_ref().is_some_and(|c| *c != e.class) {
            return false;
        }
        if let Some(n) = &q.near {
            if haversine_m(n.lat, n.lon, e.lat, e.lon) > n.radius_m {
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

// ---- block encoding -------------------------------------------------------------------

#[derive(Debug, Clone, PartialEq)]
struct BlockEntry {
    ts_us: i64,
    lat: f64,
    lon: f64,
    class: String,
    line: String,
}

fn encode_block(entries: &[BlockEntry]) -> Vec<u8> {
    let size: usize = entries
        .iter()
        .map(|e| 8 + 8 + 8 + 2 + e.class.len() + 4 + e.line.len())
        .sum();
    let mut out = Vec::with_capacity(5 + size);
    out.push(BLOCK_VERSION);
    out.extend_from_slice(&(entries.len() as u32).to_le_bytes());
    for e in entries {
        out.extend_from_slice(&e.ts_us.to_le_bytes());
        out.extend_from_slice(&e.lat.to_le_bytes());
        out.extend_from_slice(&e.lon.to_le_bytes());
        out.extend_from_slice(&(e.class.len() as u16).to_le_bytes());
        out.extend_from_slice(e.class.as_bytes());
        out.extend_from_slice(&(e.line.len() as u32).to_le_bytes());
        out.extend_from_slice(e.line.as_bytes());
    }
    out
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let s = self
            .buf
            .get(self.pos..self.pos + n)
            .ok_or_else(|| format!("block truncated at byte {}", self.pos))?;
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn string(&mut self, n: usize) -> Result<String, String> {
        let at = self.pos;
        String::from_utf8(self.take(n)?.to_vec()).map_err(|_| format!("invalid UTF-8 at byte {at}"))
    }
}

fn decode_block(buf: &[u8]) -> Result<Vec<BlockEntry>, String> {
    let mut r = Reader { buf, pos: 0 };
    let [version] = r.array::<1>()?;
    if version != BLOCK_VERSION {
        return Err(format!("unknown block version {version}"));
    }
    let n = u32::from_le_bytes(r.array()?) as usize;
    let mut out = Vec::with_capacity(n.min(1 << 16));
    for _ in 0..n {
        let ts_us = i64::from_le_bytes(r.array()?);
        let lat = f64::from_le_bytes(r.array()?);
        let lon = f64::from_le_bytes(r.array()?);
        let cl = u16::from_le_bytes(r.array()?) as usize;
        let class = r.string(cl)?;
        let ll = u32::from_le_bytes(r.array()?) as usize;
        let line = r.string(ll)?;
        out.push(BlockEntry {
            ts_us,
            lat,
            lon,
            class,
            line,
        });
    }
    Ok(out)
}

// ---- key encoding ---------------------------------------------------------------------

fn enc_i64(v: i64) -> [u8; 8] {
    ((v as u64) ^ (1 << 63)).to_be_bytes()
}

fn dec_i64(b: &[u8]) -> Option<i64> {
    let a: [u8; 8] = b.try_into().ok()?;
    Some((u64::from_be_bytes(a) ^ (1 << 63)) as i64)
}

fn read_u32(b: &[u8]) -> Option<u32> {
    Some(u32::from_be_bytes(b.try_into().ok()?))
}

fn read_u64(b: &[u8]) -> Option<u64> {
    Some(u64::from_be_bytes(b.try_into().ok()?))
}

fn read_i64(b: &[u8]) -> Option<i64> {
    Some(i64::from_be_bytes(b.try_into().ok()?))
}

fn record_key(bucket: i64, object: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(10 + object.len());
    k.push(b'r');
    k.extend_from_slice(&enc_i64(bucket));
    k.extend_from_slice(object.as_bytes());
    k.push(0);
    k
}

fn object_key(object: &str, bucket: i64) -> Vec<u8> {
    let mut k = Vec::with_capacity(10 + object.len());
    k.push(b'o');
    k.extend_from_slice(object.as_bytes());
    k.push(0);
    k.extend_from_slice(&enc_i64(bucket));
    k
}

fn class_key(class: &str, bucket: i64, object: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(11 + class.len() + object.len());
    k.push(b'c');
    k.extend_from_slice(class.as_bytes());
    k.push(0);
    k.extend_from_slice(&enc_i64(bucket));
    k.extend_from_slice(object.as_bytes());
    k.push(0);
    k
}

fn cell_of(lat: f64, lon: f64) -> (u32, u32) {
    let la = ((lat + 90.0) / CELL_DEG)
        .floor()
        .clamp(0.0, 180.0 / CELL_DEG) as u32;
    let lo = ((lon + 180.0) / CELL_DEG)
        .floor()
        .clamp(0.0, 360.0 / CELL_DEG) as u32;
    (la, lo)
}

fn cell_prefix(c: (u32, u32)) -> Vec<u8> {
    let mut k = Vec::with_capacity(9);
    k.push(b'g');
    k.extend_from_slice(&c.0.to_be_bytes());
    k.extend_from_slice(&c.1.to_be_bytes());
    k
}

fn cell_key(c: (u32, u32), bucket: i64, object: &str) -> Vec<u8> {
    let mut k = cell_prefix(c);
    k.extend_from_slice(&enc_i64(bucket));
    k.extend_from_slice(object.as_bytes());
    k.push(0);
    k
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
    fn signed_keys_sort_like_numbers() {
        let vals = [i64::MIN, -5, -1, 0, 1, 7, i64::MAX];
        for pair in vals.windows(2) {
            assert!(enc_i64(pair[0]) < enc_i64(pair[1]));
            assert_eq!(dec_i64(&enc_i64(pair[0])), Some(pair[0]));
        }
    }

    #[test]
    fn truncated_blocks_are_errors_not_panics() {
        let e = BlockEntry {
            ts_us: 1,
            lat: 2.0,
            lon: 3.0,
            class: "car".into(),
            line: "{}".into(),
        };
        let buf = encode_block(&[e.clone(), e]);
        for n in 0..buf.len() {
            assert!(decode_block(&buf[..n]).is_err(), "prefix {n} decoded");
        }
        assert_eq!(decode_block(&buf).unwrap().len(), 2);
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
}
