//! Checking and mending a store on disk, apart from the query path: [`verify`] reads every
//! segment file frame by frame, checks every block's CRC and the index against the
//! segments; [`repair`] rebuilds the index from the segment files and keeps whatever is
//! damaged in `quarantine/` beside them.
//!
//! Nothing is deleted. A damaged block's bytes stay in its segment (dead, no longer
//! indexed) and are copied into `quarantine/`; a torn tail is copied there before its
//! segment is cut; the old index files are moved to `quarantine/index-SECONDS/`. When the
//! old index can still be read, the rebuilt one leaves out the blocks it had dropped
//! (removed by retention: their bytes stay in a segment until none of its blocks is left)
//! and keeps its events; without it, every whole block of the segments is indexed again
//! (the next retention pass removes what retention had removed) and the events are gone.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::block::parse_block_key;
use super::segment::{self, FileScan, Frame, Locator, Position, Segments};
use super::{
    is_lock_error, read_i64, read_u32, read_u64, sealed, sled_reason, Store, StoreConfig,
    DEFAULT_BUCKET_US, GROUP_BUCKETS, K_BUCKET, K_OUTBOX, K_POSITION, K_RECORDS, K_SCHEMA,
    K_SEALED, K_SEQ_BASE, SCHEMA_VERSION,
};

/// One thing [`verify`] found wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Where: `` `segments/00000000.seg` offset 1234 `` or `index`.
    pub place: String,
    /// What is wrong there.
    pub what: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.place, self.what)
    }
}

/// What [`verify`] read.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct VerifyReport {
    /// Segment files read.
    pub segments: u64,
    /// Blocks the index names.
    pub blocks: u64,
    /// Records of those blocks.
    pub records: u64,
    /// Whole blocks in the log past the index's position: acknowledged records the index
    /// had not written yet, indexed at the next open (not damage).
    pub unindexed: u64,
    /// Damaged spans an earlier repair took out of the index (their bytes are dead in
    /// their segment, a copy is in `quarantine/`): not reported again.
    pub quarantined: u64,
    /// Damage, in segment order, then the index's.
    pub problems: Vec<Problem>,
}

impl VerifyReport {
    /// True when nothing is damaged.
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }
}

/// What [`repair`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RepairReport {
    /// Blocks the rebuilt index holds.
    pub blocks: u64,
    /// Their records.
    pub records: u64,
    /// Damaged blocks (or damaged spans of a segment) taken out of the index, bytes kept.
    pub damaged: u64,
    /// Bytes cut off torn segment tails (kept in `quarantine/`).
    pub torn_bytes: u64,
    /// Files written into `quarantine/`: damaged bytes, tails, the old index's folder.
    pub quarantined: Vec<PathBuf>,
    /// Events kept from the old index.
    pub events: u64,
    /// Why the old index could not be used (missing, or its reason), if it could not.
    pub old_index_lost: Option<String>,
}

/// Verifying or repairing failed before it could finish.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RepairError {
    /// No store there.
    #[error("`{0}` is not a roadctx store (it has no `segments/` folder)")]
    NotAStore(PathBuf),
    /// Another process has the store open.
    #[error(
        "store `{0}` is in use by another roadctx process (the store is locked); stop it first"
    )]
    InUse(PathBuf),
    /// Reading or writing a file failed.
    #[error("`{path}`: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The store is of a layout that kept blocks inside the index (schema 1 and 2): a
    /// rebuild from the segment files would lose them.
    #[error("store `{0}` keeps record blocks inside its index (an older layout); open it once with this roadctx (it is migrated then) before repairing it")]
    OldLayout(PathBuf),
    /// The rebuilt index could not be written.
    #[error("rebuilding the index of `{path}`: {reason}")]
    Index {
        /// The store.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> RepairError + '_ {
    move |e| RepairError::Io {
        path: path.to_path_buf(),
        reason: super::io_reason(&e),
    }
}

/// What the old index holds that a rebuild keeps.
struct OldIndex {
    schema: Option<u32>,
    bucket_us: Option<i64>,
    position: Option<Position>,
    /// Block key → locator.
    locators: HashMap<Vec<u8>, Locator>,
    events: Vec<(sled::IVec, sled::IVec)>,
    /// Sequence numbers it handed out stay below this.
    next_seq: u64,
    /// Damaged spans an earlier repair took out: (segment, start).
    quarantined: HashSet<(u32, u64)>,
    /// Sealed segments whose sealed index file could not be read: their locators are
    /// unknown, so every whole block of theirs is kept.
    unknown: HashSet<u32>,
    /// What was wrong with those files.
    unreadable: Vec<String>,
}

/// `meta` key prefix of a span a repair took out of the index: `q · segment · start`.
const K_QUARANTINED: &[u8] = b"q";

fn quarantined_key(segment: u32, start: u64) -> Vec<u8> {
    let mut k = K_QUARANTINED.to_vec();
    k.extend_from_slice(&segment.to_be_bytes());
    k.extend_from_slice(&start.to_be_bytes());
    k
}

/// True when sled's files are there.
fn has_index(path: &Path) -> bool {
    path.join("conf").exists() && path.join("db").exists()
}

/// Reads the index at `path`: `Ok(Err(why))` when it is missing or unreadable.
fn read_index(path: &Path) -> Result<Result<OldIndex, String>, RepairError> {
    if !has_index(path) {
        return Ok(Err("the index is missing (`conf` and `db` are gone)".into()));
    }
    let db = match sled::Config::new().path(path).open() {
        Ok(db) => db,
        Err(e) if is_lock_error(&e) => return Err(RepairError::InUse(path.to_path_buf())),
        Err(e) => {
            return Ok(Err(format!(
                "the index cannot be read: {}",
                sled_reason(&e)
            )))
        }
    };
    let read = || -> Result<OldIndex, sled::Error> {
        let mut unreadable = Vec::new();
        let meta = db.open_tree("meta")?;
        let data = db.open_tree("data")?;
        let events = db.open_tree("events")?;
        let schema = meta.get(K_SCHEMA)?.as_deref().and_then(read_u32);
        let mut locators = HashMap::new();
        for item in data.scan_prefix(b"r") {
            let (k, v) = item?;
            if let Some(l) = Locator::decode(&v) {
                locators.insert(k.to_vec(), l);
            }
        }
        // the sealed segments' locators are in their files; a segment whose file cannot be
        // read keeps every block a rebuild finds in it
        let mut unknown = HashSet::new();
        for item in data.scan_prefix(K_SEALED) {
            let (k, v) = item?;
            let (Some(id), Some(seg)) = (
                k.get(K_SEALED.len()..).and_then(read_u32),
                sealed::Seg::decode(&v),
            ) else {
                continue;
            };
            let file = path.join(sealed::DIR).join(sealed::file_name(id, seg.gen));
            let read = sealed::SealedFile::open(&file).and_then(|f| f.all());
            match read {
                Ok(entries) => {
                    // entries before the segment's first bucket were removed by retention
                    let live =
                        |k: &[u8]| sealed::key_bucket(k).is_none_or(|b| b >= seg.first_bucket);
                    for (k, v) in entries {
                        if let (Some(b'r'), Some(l)) = (k.first(), Locator::decode(&v)) {
                            if live(&k) {
                                locators.insert(k, l);
                            }
                        }
                    }
                }
                Err(e) => {
                    unknown.insert(id);
                    unreadable.push(e);
                }
            }
        }
        let base = meta.get(K_SEQ_BASE)?.as_deref().and_then(read_u64);
        let mut quarantined = HashSet::new();
        for item in meta.scan_prefix(K_QUARANTINED) {
            let (k, _) = item?;
            if let (Some(seg), Some(start)) = (
                k.get(1..5).and_then(read_u32),
                k.get(5..13).and_then(read_u64),
            ) {
                quarantined.insert((seg, start));
            }
        }
        Ok(OldIndex {
            schema,
            bucket_us: meta
                .get(K_BUCKET)?
                .as_deref()
                .and_then(read_i64)
                .filter(|b| *b > 0 && schema.is_some()),
            position: data.get(K_POSITION)?.as_deref().and_then(Position::decode),
            locators,
            events: events.iter().collect::<Result<_, _>>()?,
            next_seq: base.unwrap_or(0).saturating_add(db.generate_id()?),
            quarantined,
            unknown,
            unreadable,
        })
    };
    Ok(read().map_err(|e| format!("the index cannot be read: {}", sled_reason(&e))))
}

/// Every segment file of `path`, scanned.
fn scan_all(path: &Path) -> Result<Vec<(u32, FileScan)>, RepairError> {
    let dir = path.join("segments");
    if !dir.is_dir() {
        return Err(RepairError::NotAStore(path.to_path_buf()));
    }
    let mut out = Vec::new();
    for id in segment::segment_ids(&dir).map_err(io_err(&dir))? {
        let file = dir.join(segment::seg_name(id));
        let buf = std::fs::read(&file).map_err(io_err(&file))?;
        out.push((id, segment::scan_file(id, &buf)));
    }
    Ok(out)
}

fn place(segment: u32, offset: u64) -> String {
    format!("`segments/{}` offset {offset}", segment::seg_name(segment))
}

/// True when the block at `loc` lies at or past the index's position (written after the
/// index last recorded it).
fn past(pos: Option<Position>, segment: u32, offset: u64) -> bool {
    pos.is_some_and(|p| segment > p.segment || (segment == p.segment && offset >= p.end))
}

/// Where the torn tail of segment `id` starts: after its last whole frame, or, in the
/// segment the index's position is in, after the last write that closed when later frames
/// lie past the position (a write a kill cut short: never acknowledged).
fn tail_start(id: u32, scan: &FileScan, pos: Option<Position>) -> u64 {
    match pos {
        Some(p) if p.segment == id && scan.closed_at < scan.tail_at => {
            scan.closed_at.max(p.end.min(scan.tail_at))
        }
        _ => scan.tail_at,
    }
}

/// Reads every segment file and the index of the store at `path` and reports what is
/// damaged: blocks whose bytes fail their checksum, bytes that are no frame, torn tails,
/// locators that name no whole block, a missing or unreadable index. Changes nothing on
/// disk (it opens the index, so the store must not be open elsewhere).
pub fn verify(path: &Path) -> Result<VerifyReport, RepairError> {
    let scans = scan_all(path)?;
    let old = read_index(path)?;
    let mut report = VerifyReport {
        segments: scans.len() as u64,
        ..VerifyReport::default()
    };
    let (locators, pos) = match &old {
        Ok(o) => (Some(&o.locators), o.position),
        Err(_) => (None, None),
    };
    let by_place: HashMap<(u32, u64), &Locator> = locators
        .map(|l| l.values().map(|l| ((l.segment, l.offset), l)).collect())
        .unwrap_or_default();
    let mut whole: HashMap<(u32, u64), &Frame> = HashMap::new();
    let mut named_bad: HashSet<(u32, u64)> = HashSet::new();
    for (id, scan) in &scans {
        if scan.bad_magic {
            report.problems.push(Problem {
                place: place(*id, 0),
                what: "the file does not start with the segment head `RCTXSEG1`".into(),
            });
        }
        for b in &scan.bad {
            if old
                .as_ref()
                .is_ok_and(|o| o.quarantined.contains(&(*id, b.start)))
            {
                report.quarantined += 1;
                continue;
            }
            let what = match &b.block {
                Some(f) => {
                    named_bad.insert((*id, f.loc.offset));
                    let records = by_place
                        .get(&(*id, f.loc.offset))
                        .map(|l| format!("{} records", l.records))
                        .unwrap_or_else(|| "records not indexed".into());
                    report.problems.push(Problem {
                        place: place(*id, f.loc.offset),
                        what: format!(
                            "damaged block ({} bytes, {records}): it fails its checksum",
                            f.loc.len
                        ),
                    });
                    continue;
                }
                None => format!("{} damaged bytes that are no whole frame", b.end - b.start),
            };
            report.problems.push(Problem {
                place: place(*id, b.start),
                what,
            });
        }
        let tail = tail_start(*id, scan, pos);
        // a write cut short past the index's position is no damage: the next open cuts it
        if tail < scan.len && !past(pos, *id, tail) {
            report.problems.push(Problem {
                place: place(*id, tail),
                what: format!(
                    "torn tail: the last {} bytes are no whole write",
                    scan.len - tail
                ),
            });
        }
        for f in &scan.frames {
            whole.insert((*id, f.frame.loc.offset), &f.frame);
            if locators.is_some() && past(pos, *id, f.frame.loc.offset) && f.frame.loc.offset < tail
            {
                report.unindexed += 1;
            }
        }
    }
    match (&old, locators) {
        (Err(why), _) => report.problems.push(Problem {
            place: "index".into(),
            what: why.clone(),
        }),
        (Ok(o), Some(locators)) => {
            for why in &o.unreadable {
                report.problems.push(Problem {
                    place: "index".into(),
                    what: why.clone(),
                });
            }
            let mut sorted: Vec<(&Vec<u8>, &Locator)> = locators.iter().collect();
            sorted.sort_by_key(|(_, l)| (l.segment, l.offset));
            for (key, l) in sorted {
                report.blocks += 1;
                report.records += u64::from(l.records);
                if named_bad.contains(&(l.segment, l.offset)) {
                    continue; // reported with its segment
                }
                let what: &str = match whole.get(&(l.segment, l.offset)) {
                    Some(f) if f.key == *key && f.loc.len == l.len && f.loc.crc == l.crc => {
                        continue
                    }
                    Some(_) => "the index and the segment disagree about this block",
                    None if !scans.iter().any(|(id, _)| *id == l.segment) => {
                        "the index names a block of a segment file that is missing"
                    }
                    None => "the index names a block the segment does not hold whole",
                };
                report.problems.push(Problem {
                    place: place(l.segment, l.offset),
                    what: format!("{what} ({} bytes, {} records)", l.len, l.records),
                });
            }
        }
        (Ok(_), None) => {}
    }
    Ok(report)
}

/// The block bucket of a store whose index is lost, from its block keys: the default when
/// every key agrees with it, else the greatest common divisor of the buckets' distances.
fn infer_bucket(keys: &[&Vec<u8>]) -> Option<i64> {
    let parsed: Vec<(i64, i64)> = keys
        .iter()
        .filter_map(|k| parse_block_key(k))
        .map(|(g, id)| (g, id.bucket))
        .collect();
    let fits = |b: i64| {
        b > 0
            && parsed.iter().all(|&(g, bucket)| {
                let group = b.saturating_mul(GROUP_BUCKETS);
                bucket.rem_euclid(b) == 0 && bucket.div_euclid(group).saturating_mul(group) == g
            })
    };
    if fits(DEFAULT_BUCKET_US) {
        return Some(DEFAULT_BUCKET_US);
    }
    let first = parsed.first()?.1;
    let gcd = parsed.iter().fold(0i64, |a, &(_, b)| {
        let (mut x, mut y) = (a, b.saturating_sub(first).saturating_abs());
        while y != 0 {
            (x, y) = (y, x % y);
        }
        x
    });
    fits(gcd).then_some(gcd)
}

/// Rebuilds the index of the store at `path` from its segment files: every whole block
/// is indexed again, damaged blocks and torn tails are taken out and kept in
/// `quarantine/`, the old index files are moved there too. Afterwards every record of the
/// undamaged blocks answers queries. The store must not be open elsewhere.
pub fn repair(path: &Path) -> Result<RepairReport, RepairError> {
    let mut scans = scan_all(path)?;
    let old = read_index(path)?;
    let mut report = RepairReport::default();
    let (old, pos) = match old {
        Ok(o) => {
            let p = o.position;
            (Some(o), p)
        }
        Err(why) => {
            report.old_index_lost = Some(why);
            (None, None)
        }
    };
    if old
        .as_ref()
        .is_some_and(|o| o.schema.is_some_and(|v| v < 3))
    {
        return Err(RepairError::OldLayout(path.to_path_buf()));
    }
    let quarantine = path.join("quarantine");
    let seg_dir = path.join("segments");
    let mut keep: BTreeMap<Vec<u8>, Locator> = BTreeMap::new();
    let mut taken_out: Vec<(u32, u64)> = Vec::new();
    for (id, scan) in &mut scans {
        let file = seg_dir.join(segment::seg_name(*id));
        let mut spans: Vec<(u64, u64, &str)> = Vec::new();
        for b in &scan.bad {
            if old
                .as_ref()
                .is_some_and(|o| o.quarantined.contains(&(*id, b.start)))
            {
                taken_out.push((*id, b.start)); // taken out before, its copy is there
            } else {
                spans.push((b.start, b.end, "bad"));
            }
        }
        let tail = tail_start(*id, scan, pos);
        if tail < scan.len {
            spans.push((tail, scan.len, "tail"));
        }
        if !spans.is_empty() {
            std::fs::create_dir_all(&quarantine).map_err(io_err(&quarantine))?;
            let bytes = std::fs::read(&file).map_err(io_err(&file))?;
            for (start, end, kind) in &spans {
                let to = quarantine.join(format!("{}-{start}.{kind}", segment::seg_name(*id)));
                let part = bytes
                    .get(*start as usize..*end as usize)
                    .unwrap_or_default();
                write_synced(&to, part)?;
                report.quarantined.push(to);
                if *kind == "tail" {
                    report.torn_bytes += end - start;
                } else {
                    report.damaged += 1;
                    taken_out.push((*id, *start));
                }
            }
        }
        if tail < scan.len {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(&file)
                .map_err(io_err(&file))?;
            f.set_len(tail).map_err(io_err(&file))?;
            f.sync_all().map_err(io_err(&file))?;
            scan.len = tail;
        }
        for s in &scan.frames {
            let (key, loc) = (&s.frame.key, s.frame.loc);
            if loc.offset >= tail {
                continue;
            }
            // a block the old index had dropped (retention) before its position stays out
            if let Some(o) = &old {
                if !past(pos, *id, loc.offset)
                    && !o.unknown.contains(id)
                    && !o.locators.contains_key(key)
                {
                    continue;
                }
            }
            if parse_block_key(key).is_some() {
                keep.insert(key.clone(), loc);
            }
        }
    }
    std::fs::create_dir_all(&quarantine).map_err(io_err(&quarantine))?;
    sync_dir(&quarantine)?;
    let keys: Vec<&Vec<u8>> = keep.keys().collect();
    let bucket_us = old
        .as_ref()
        .and_then(|o| o.bucket_us)
        .or_else(|| infer_bucket(&keys))
        .ok_or_else(|| RepairError::Index {
            path: path.to_path_buf(),
            reason: "the segment files do not tell the store's block bucket size".into(),
        })?;
    let mut seq_base = old.as_ref().map_or(0, |o| o.next_seq);
    for k in &keys {
        if let Some((_, id)) = parse_block_key(k) {
            seq_base = seq_base.max(id.seq.saturating_add(1));
        }
    }
    let events = old.map(|o| o.events).unwrap_or_default();
    for (k, _) in &events {
        if let Some(seq) = k.strip_prefix(K_OUTBOX).and_then(read_u64) {
            seq_base = seq_base.max(seq.saturating_add(1));
        }
    }
    report.events = events.len() as u64;
    // the old index goes to quarantine whole; sled has released it (read_index dropped it)
    let moved = move_old_index(path, &quarantine)?;
    report.quarantined.extend(moved);
    let end = scans.last().map(|(id, s)| Position {
        segment: *id,
        end: s.len,
    });
    let failed = |e: sled::Error| RepairError::Index {
        path: path.to_path_buf(),
        reason: sled_reason(&e),
    };
    let db = sled::Config::new().path(path).open().map_err(failed)?;
    let meta = db.open_tree("meta").map_err(failed)?;
    let data = db.open_tree("data").map_err(failed)?;
    let events_tree = db.open_tree("events").map_err(failed)?;
    meta.insert(K_SCHEMA, &SCHEMA_VERSION.to_be_bytes())
        .map_err(failed)?;
    meta.insert(K_BUCKET, &bucket_us.to_be_bytes())
        .map_err(failed)?;
    meta.insert(K_SEQ_BASE, &seq_base.to_be_bytes())
        .map_err(failed)?;
    for (seg, start) in taken_out {
        meta.insert(quarantined_key(seg, start), &b""[..])
            .map_err(failed)?;
    }
    if let Some(p) = end {
        data.insert(K_POSITION, &p.encode()[..]).map_err(failed)?;
    }
    for chunk in events.chunks(1024) {
        let mut batch = sled::Batch::default();
        for (k, v) in chunk {
            batch.insert(k, v);
        }
        events_tree.apply_batch(batch).map_err(failed)?;
    }
    db.flush().map_err(failed)?;
    // index the kept blocks as an open indexes the log past its position, without the
    // open's other steps (an empty index would let it delete segments it thinks emptied)
    let config = StoreConfig::default();
    let (segments, _) =
        Segments::open(&seg_dir, end, config.segment_bytes).map_err(|e| RepairError::Io {
            path: seg_dir.clone(),
            reason: super::io_reason(&e),
        })?;
    let store = Store {
        db,
        data,
        events: events_tree,
        segments: Arc::new(segments),
        sealed: Arc::new(super::sealed::Sealed::new(
            path.join(super::sealed::DIR),
            BTreeMap::new(),
        )),
        sealed_through: Arc::default(),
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
    let frames: Vec<Frame> = keep
        .into_iter()
        .map(|(key, loc)| Frame { key, loc })
        .collect();
    let index_failed = |e: super::WriteError| RepairError::Index {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    for chunk in frames.chunks(1024) {
        report.blocks += store.index_frames(chunk.to_vec()).map_err(index_failed)?;
    }
    store.flush().map_err(index_failed)?;
    report.records = store
        .counter(K_RECORDS)
        .map_err(|e| index_failed(super::w(e)))?;
    Ok(report)
}

/// Moves sled's files of the store at `path` (all but `segments/` and `quarantine/`) into
/// `quarantine/index-SECONDS/`; returns that folder, if anything was moved.
fn move_old_index(path: &Path, quarantine: &Path) -> Result<Option<PathBuf>, RepairError> {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let to = quarantine.join(format!("index-{secs}"));
    let mut moved = false;
    for entry in std::fs::read_dir(path).map_err(io_err(path))? {
        let entry = entry.map_err(io_err(path))?;
        let name = entry.file_name();
        if name == "segments" || name == "quarantine" {
            continue;
        }
        std::fs::create_dir_all(&to).map_err(io_err(&to))?;
        let target = to.join(&name);
        std::fs::rename(entry.path(), &target).map_err(io_err(&target))?;
        moved = true;
    }
    if moved {
        sync_dir(&to)?;
        sync_dir(path)?;
    }
    Ok(moved.then_some(to))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), RepairError> {
    use std::io::Write;
    let mut f = std::fs::File::create(path).map_err(io_err(path))?;
    f.write_all(bytes).map_err(io_err(path))?;
    f.sync_all().map_err(io_err(path))
}

fn sync_dir(dir: &Path) -> Result<(), RepairError> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}
