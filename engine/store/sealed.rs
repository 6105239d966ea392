//! Sealed index files: the index entries of a closed segment, moved out of sled.
//!
//! sled 0.34 keeps a page table in memory, one entry per tree page, and writes its snapshot
//! of that table only when a database is opened, so the open time and the memory after
//! opening grow with the number of index keys sled holds. Once the writer has moved past a
//! segment file, the entries naming its blocks (`r`, `o`, `c`, `g`; every entry names blocks
//! of one segment, see `Store::write_batch`) never change again, except by retention. They
//! are then written, sorted, into `sealed/SSSSSSSS-GGGGGGGG.idx` (segment, generation) and,
//! once a sled batch has recorded the segment as sealed, removed from sled, so sled
//! holds the entries of the open segments only and its page table stays the size of one or
//! two segments whatever the history.
//!
//! File layout (integers little-endian):
//!
//! | part | content |
//! |---|---|
//! | pages | entries `key length u16 · value length u32 · key · value`, sorted by key, about [`PAGE_BYTES`] each |
//! | footer | `RCTXIDX1` · segment u32 · generation u32 · entries u64 · first bucket i64 · last bucket i64 · pages u32, then per page: offset u64 · length u32 · CRC-32 u32 · first key (length u16 · bytes) |
//! | trailer (24 bytes) | footer offset u64 · footer length u32 · footer CRC-32 u32 · `RCTXIDXT` |
//!
//! A reader keeps the footer (one first key per page, a few tens of KiB per segment) and
//! reads one page per lookup. A file is written under a temporary name, synced and renamed;
//! the sled record `\0sealed · segment` (generation, first and last bucket) is the commit
//! point: at open, a file without its record (a seal that did not commit) is deleted, a
//! record without its file is damage that `roadctx store repair` mends (it rebuilds the
//! whole index from the segment files). Retention never writes a file again: it raises the
//! record's first bucket, and the file's entries of earlier buckets count as removed.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fs::File;
use std::io::{self, Write as _};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock, RwLock};

use super::block::{parse_block_key, BlockId, ID_BYTES};

/// Target size of one page of entries.
pub const PAGE_BYTES: usize = 16 << 10;
const MAGIC: &[u8; 8] = b"RCTXIDX1";
const TRAILER_MAGIC: &[u8; 8] = b"RCTXIDXT";
const TRAILER_BYTES: usize = 8 + 4 + 4 + 8;
/// The largest footer a reader accepts (a 64 MiB segment's is well under 1 MiB).
const MAX_FOOTER: u64 = 256 << 20;

/// The folder of the sealed index files, under the store's folder.
pub const DIR: &str = "sealed";

/// Bytes of the sealed index files in `dir`.
pub fn disk_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

/// One key and value of an index entry.
pub type Entry = (Vec<u8>, Vec<u8>);

/// File name of segment `segment`'s sealed index, generation `gen`.
pub fn file_name(segment: u32, gen: u32) -> String {
    format!("{segment:08}-{gen:08}.idx")
}

/// (segment, generation) of a sealed index file name.
pub fn parse_name(name: &str) -> Option<(u32, u32)> {
    let stem = name.strip_suffix(".idx")?;
    let (s, g) = stem.split_once('-')?;
    if s.len() != 8 || g.len() != 8 {
        return None;
    }
    Some((s.parse().ok()?, g.parse().ok()?))
}

/// The time bucket an index key names: a block key's, or the block id that ends a
/// per-name or per-cell key.
pub fn key_bucket(k: &[u8]) -> Option<i64> {
    if k.first() == Some(&b'r') {
        return parse_block_key(k).map(|(_, id)| id.bucket);
    }
    let at = k.len().checked_sub(ID_BYTES)?;
    if at == 0 {
        return None;
    }
    BlockId::from_bytes(&k[at..]).map(|id| id.bucket)
}

/// Writes `entries` (sorted by key, unique) as segment `segment`'s sealed index of
/// generation `gen` into `dir`: under a temporary name, synced, renamed, the folder synced.
/// Returns the first and last bucket the entries name.
pub fn write(dir: &Path, segment: u32, gen: u32, entries: &[Entry]) -> io::Result<(i64, i64)> {
    std::fs::create_dir_all(dir)?;
    let (mut lo, mut hi) = (i64::MAX, i64::MIN);
    let mut out: Vec<u8> = Vec::new();
    let mut pages: Vec<(u64, u32, u32, &[u8])> = Vec::new();
    let mut page_start = 0usize;
    let mut first: Option<&[u8]> = None;
    for (k, v) in entries {
        if let Some(b) = key_bucket(k) {
            lo = lo.min(b);
            hi = hi.max(b);
        }
        let (Ok(kl), Ok(vl)) = (u16::try_from(k.len()), u32::try_from(v.len())) else {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "an index entry too long for a sealed index file",
            ));
        };
        if first.is_none() {
            first = Some(k);
        }
        out.extend_from_slice(&kl.to_le_bytes());
        out.extend_from_slice(&vl.to_le_bytes());
        out.extend_from_slice(k);
        out.extend_from_slice(v);
        if out.len() - page_start >= PAGE_BYTES {
            pages.push(page_of(&out, page_start, first.take()));
            page_start = out.len();
        }
    }
    if out.len() > page_start {
        pages.push(page_of(&out, page_start, first.take()));
    }
    if lo > hi {
        (lo, hi) = (i64::MAX, i64::MIN);
    }
    let footer_at = out.len() as u64;
    let mut footer = Vec::with_capacity(64 + pages.len() * 48);
    footer.extend_from_slice(MAGIC);
    footer.extend_from_slice(&segment.to_le_bytes());
    footer.extend_from_slice(&gen.to_le_bytes());
    footer.extend_from_slice(&(entries.len() as u64).to_le_bytes());
    footer.extend_from_slice(&lo.to_le_bytes());
    footer.extend_from_slice(&hi.to_le_bytes());
    footer.extend_from_slice(&(pages.len() as u32).to_le_bytes());
    for (off, len, crc, first) in &pages {
        footer.extend_from_slice(&off.to_le_bytes());
        footer.extend_from_slice(&len.to_le_bytes());
        footer.extend_from_slice(&crc.to_le_bytes());
        footer.extend_from_slice(&(first.len() as u16).to_le_bytes());
        footer.extend_from_slice(first);
    }
    let crc = crc32fast::hash(&footer);
    out.extend_from_slice(&footer);
    out.extend_from_slice(&footer_at.to_le_bytes());
    out.extend_from_slice(&(footer.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc.to_le_bytes());
    out.extend_from_slice(TRAILER_MAGIC);
    let name = file_name(segment, gen);
    let tmp = dir.join(format!("{name}.tmp"));
    {
        let mut f = File::create(&tmp)?;
        f.write_all(&out)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, dir.join(&name))?;
    File::open(dir)?.sync_all()?;
    Ok((lo, hi))
}

/// A written page's footer entry: offset, length, CRC of `out[start..]`, first key.
fn page_of<'a>(out: &[u8], start: usize, first: Option<&'a [u8]>) -> (u64, u32, u32, &'a [u8]) {
    let bytes = &out[start..];
    (
        start as u64,
        bytes.len() as u32,
        crc32fast::hash(bytes),
        first.unwrap_or_default(),
    )
}

struct Page {
    first: Box<[u8]>,
    offset: u64,
    len: u32,
    crc: u32,
}

/// An open sealed index file: its footer in memory, pages read on demand.
pub struct SealedFile {
    name: String,
    file: File,
    pages: Vec<Page>,
    entries: u64,
}

fn bad(name: &str, what: impl std::fmt::Display) -> String {
    format!("sealed index `{DIR}/{name}`: {what}")
}

impl SealedFile {
    /// Opens `path` and reads its footer (CRC checked).
    pub fn open(path: &Path) -> Result<SealedFile, String> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let file = File::open(path).map_err(|e| bad(&name, format!("cannot be opened: {e}")))?;
        let len = file
            .metadata()
            .map_err(|e| bad(&name, format!("cannot be read: {e}")))?
            .len();
        if len < TRAILER_BYTES as u64 {
            return Err(bad(&name, "too short to be one"));
        }
        let mut t = [0u8; TRAILER_BYTES];
        file.read_exact_at(&mut t, len - TRAILER_BYTES as u64)
            .map_err(|e| bad(&name, format!("cannot be read: {e}")))?;
        if &t[16..24] != TRAILER_MAGIC {
            return Err(bad(&name, "its end is not a sealed index trailer"));
        }
        let at = u64::from_le_bytes(t[0..8].try_into().unwrap_or_default());
        let flen = u64::from(u32::from_le_bytes(t[8..12].try_into().unwrap_or_default()));
        let crc = u32::from_le_bytes(t[12..16].try_into().unwrap_or_default());
        if flen > MAX_FOOTER || at.saturating_add(flen) + TRAILER_BYTES as u64 != len {
            return Err(bad(&name, "its trailer names a footer outside the file"));
        }
        let mut footer = vec![0u8; flen as usize];
        file.read_exact_at(&mut footer, at)
            .map_err(|e| bad(&name, format!("cannot be read: {e}")))?;
        if crc32fast::hash(&footer) != crc {
            return Err(bad(&name, "its footer fails its checksum"));
        }
        let mut r = Reader(&footer);
        let short = || bad(&name, "its footer is cut short");
        if r.take(8).ok_or_else(short)? != MAGIC {
            return Err(bad(&name, "its footer does not start with `RCTXIDX1`"));
        }
        let _segment = r.u32().ok_or_else(short)?;
        let _gen = r.u32().ok_or_else(short)?;
        let entries = r.u64().ok_or_else(short)?;
        let _lo = r.u64().ok_or_else(short)?;
        let _hi = r.u64().ok_or_else(short)?;
        let n = r.u32().ok_or_else(short)? as usize;
        let mut pages = Vec::with_capacity(n.min(footer.len() / 18));
        for _ in 0..n {
            let offset = r.u64().ok_or_else(short)?;
            let plen = r.u32().ok_or_else(short)?;
            let crc = r.u32().ok_or_else(short)?;
            let kl = r.u16().ok_or_else(short)? as usize;
            let first = r.take(kl).ok_or_else(short)?.into();
            if offset.saturating_add(u64::from(plen)) > at {
                return Err(bad(&name, "a page lies outside the file"));
            }
            pages.push(Page {
                first,
                offset,
                len: plen,
                crc,
            });
        }
        Ok(SealedFile {
            name,
            file,
            pages,
            entries,
        })
    }

    /// Entries the file holds.
    pub fn len(&self) -> u64 {
        self.entries
    }

    /// True when the file holds no entry.
    pub fn is_empty(&self) -> bool {
        self.entries == 0
    }

    /// Decodes page `i` (CRC checked).
    fn page(&self, i: usize) -> Result<Vec<Entry>, String> {
        let p = &self.pages[i];
        let mut buf = vec![0u8; p.len as usize];
        self.file.read_exact_at(&mut buf, p.offset).map_err(|e| {
            bad(
                &self.name,
                format!("page at {} cannot be read: {e}", p.offset),
            )
        })?;
        if crc32fast::hash(&buf) != p.crc {
            return Err(bad(
                &self.name,
                format!("page at {} fails its checksum", p.offset),
            ));
        }
        let mut r = Reader(&buf);
        let mut out = Vec::new();
        while !r.0.is_empty() {
            let cut = || bad(&self.name, format!("page at {} is cut short", p.offset));
            let kl = r.u16().ok_or_else(cut)? as usize;
            let vl = r.u32().ok_or_else(cut)? as usize;
            let k = r.take(kl).ok_or_else(cut)?.to_vec();
            let v = r.take(vl).ok_or_else(cut)?.to_vec();
            out.push((k, v));
        }
        Ok(out)
    }

    /// The page where keys ≥ `lo` may start.
    fn first_page(&self, lo: &[u8]) -> usize {
        self.pages
            .partition_point(|p| &*p.first <= lo)
            .saturating_sub(1)
    }

    /// The value stored under `key`.
    pub fn get(&self, key: &[u8]) -> Result<Option<Vec<u8>>, String> {
        if self.pages.is_empty() {
            return Ok(None);
        }
        let page = self.page(self.first_page(key))?;
        Ok(page
            .binary_search_by(|(k, _)| k.as_slice().cmp(key))
            .ok()
            .map(|i| page[i].1.clone()))
    }

    /// Every entry, in key order.
    pub fn all(&self) -> Result<Vec<Entry>, String> {
        let mut out = Vec::with_capacity(self.entries.min(1 << 24) as usize);
        for i in 0..self.pages.len() {
            out.extend(self.page(i)?);
        }
        Ok(out)
    }

    /// The entries with keys in `lo..=hi`, in key order.
    pub fn range(self: &Arc<Self>, lo: Vec<u8>, hi: Vec<u8>) -> SealedIter {
        let next_page = self.first_page(&lo);
        SealedIter {
            file: self.clone(),
            next_page,
            buf: VecDeque::new(),
            lo,
            hi,
            from_bucket: i64::MIN,
            done: false,
        }
    }
}

struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.0.len() < n {
            return None;
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Some(a)
    }
    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes(self.take(2)?.try_into().ok()?))
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
}

/// Entries of one sealed file in a key range, a page at a time.
pub struct SealedIter {
    file: Arc<SealedFile>,
    next_page: usize,
    buf: VecDeque<Entry>,
    lo: Vec<u8>,
    hi: Vec<u8>,
    /// Entries of buckets before this are skipped (removed by retention).
    from_bucket: i64,
    done: bool,
}

impl SealedIter {
    /// Skips the entries of buckets before `bucket` (a segment's first bucket: retention
    /// removed those before).
    pub fn from_bucket(mut self, bucket: i64) -> SealedIter {
        self.from_bucket = bucket;
        self
    }
}

impl Iterator for SealedIter {
    type Item = Result<Entry, String>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.done {
                return None;
            }
            if let Some((k, v)) = self.buf.pop_front() {
                if k < self.lo || key_bucket(&k).is_some_and(|b| b < self.from_bucket) {
                    continue;
                }
                if k > self.hi {
                    self.done = true;
                    return None;
                }
                return Some(Ok((k, v)));
            }
            if self.next_page >= self.file.pages.len() {
                self.done = true;
                return None;
            }
            if *self.file.pages[self.next_page].first > *self.hi {
                self.done = true;
                return None;
            }
            match self.file.page(self.next_page) {
                Ok(p) => self.buf = p.into(),
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
            self.next_page += 1;
        }
    }
}

/// A sealed segment as sled records it.
#[derive(Clone)]
pub struct Seg {
    /// Generation of its file (0: the file is written once; the name leaves room for a
    /// rewrite).
    pub gen: u32,
    /// First and last bucket its entries name (`i64::MAX`, `i64::MIN` when none). Retention
    /// raises the first: the file's entries of earlier buckets count as removed.
    pub first_bucket: i64,
    /// See `first_bucket`.
    pub last_bucket: i64,
    file: Arc<OnceLock<Result<Arc<SealedFile>, String>>>,
}

impl Seg {
    /// A sealed segment whose file is opened when first read.
    pub fn new(gen: u32, first_bucket: i64, last_bucket: i64) -> Seg {
        Seg {
            gen,
            first_bucket,
            last_bucket,
            file: Arc::default(),
        }
    }

    /// True when its entries may name a bucket in `from..=to`.
    pub fn overlaps(&self, from: i64, to: i64) -> bool {
        self.first_bucket <= to && self.last_bucket >= from
    }

    /// The sled value recording it.
    pub fn encode(&self) -> [u8; 20] {
        let mut v = [0u8; 20];
        v[..4].copy_from_slice(&self.gen.to_be_bytes());
        v[4..12].copy_from_slice(&self.first_bucket.to_be_bytes());
        v[12..].copy_from_slice(&self.last_bucket.to_be_bytes());
        v
    }

    /// Inverse of [`Seg::encode`].
    pub fn decode(v: &[u8]) -> Option<Seg> {
        if v.len() != 20 {
            return None;
        }
        Some(Seg::new(
            u32::from_be_bytes(v[..4].try_into().ok()?),
            i64::from_be_bytes(v[4..12].try_into().ok()?),
            i64::from_be_bytes(v[12..].try_into().ok()?),
        ))
    }
}

/// The sealed segments of an open store.
pub struct Sealed {
    dir: PathBuf,
    state: RwLock<(u64, BTreeMap<u32, Seg>)>,
    /// Mirror of the state's generation, bumped on every change (read without the lock).
    gen: AtomicU64,
}

impl Sealed {
    /// The sealed segments `segs` of the store whose sealed folder is `dir`.
    pub fn new(dir: PathBuf, segs: BTreeMap<u32, Seg>) -> Sealed {
        Sealed {
            dir,
            state: RwLock::new((0, segs)),
            gen: AtomicU64::new(0),
        }
    }

    /// The folder of the files.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Changes so far (compared by readers to see a segment sealed or cut meanwhile).
    pub fn generation(&self) -> u64 {
        self.gen.load(Ordering::SeqCst)
    }

    /// The generation and the sealed segments.
    pub fn snapshot(&self) -> (u64, BTreeMap<u32, Seg>) {
        match self.state.read() {
            Ok(s) => (s.0, s.1.clone()),
            Err(p) => {
                let s = p.into_inner();
                (s.0, s.1.clone())
            }
        }
    }

    /// Ids of the sealed segments.
    pub fn ids(&self) -> BTreeSet<u32> {
        self.snapshot().1.into_keys().collect()
    }

    /// Records `segs` as sealed (or their new generation); drops `gone`.
    pub fn update(&self, segs: impl IntoIterator<Item = (u32, Seg)>, gone: &[u32]) {
        let mut s = match self.state.write() {
            Ok(s) => s,
            Err(p) => p.into_inner(),
        };
        s.1.extend(segs);
        for g in gone {
            s.1.remove(g);
        }
        s.0 += 1;
        self.gen.store(s.0, Ordering::SeqCst);
    }

    /// The open file of sealed segment `id` as `seg` records it.
    pub fn file(&self, id: u32, seg: &Seg) -> Result<Arc<SealedFile>, String> {
        seg.file
            .get_or_init(|| SealedFile::open(&self.dir.join(file_name(id, seg.gen))).map(Arc::new))
            .clone()
    }

    /// [`Sealed::file`], for a `seg` read a moment ago: when a retention pass has since
    /// replaced its file, the new one; `None` when it has removed the segment.
    pub fn file_now(&self, id: u32, seg: &Seg) -> Result<Option<Arc<SealedFile>>, String> {
        match self.file(id, seg) {
            Ok(f) => Ok(Some(f)),
            Err(e) => match self.snapshot().1.get(&id) {
                None => Ok(None),
                Some(now) if now.gen != seg.gen => self.file(id, now).map(Some),
                Some(_) => Err(e),
            },
        }
    }
}

/// Merges sled's entries in `lo..=hi` with those of the sealed segments whose buckets
/// overlap `buckets`, in key order. A segment sealed while the merge runs is added as soon
/// as it is seen (its entries after the last key returned); an entry seen twice meanwhile
/// (in the new file and still in sled) is returned once.
pub struct Merged {
    sealed: Arc<Sealed>,
    lo: Vec<u8>,
    hi: Vec<u8>,
    buckets: (i64, i64),
    sled: std::iter::Peekable<sled::Iter>,
    files: Vec<std::iter::Peekable<SealedIter>>,
    seen: BTreeSet<u32>,
    gen: Option<u64>,
    last: Option<Vec<u8>>,
}

fn io_error(e: String) -> sled::Error {
    sled::Error::Io(io::Error::new(
        io::ErrorKind::InvalidData,
        format!("{e}; `roadctx store repair` rebuilds the index from the segment files"),
    ))
}

impl Merged {
    /// See [`Merged`].
    pub fn new(
        sealed: Arc<Sealed>,
        tree: &sled::Tree,
        lo: Vec<u8>,
        hi: Vec<u8>,
        buckets: (i64, i64),
    ) -> Merged {
        let sled = tree.range(lo.clone()..=hi.clone()).peekable();
        Merged {
            sealed,
            lo,
            hi,
            buckets,
            sled,
            files: Vec::new(),
            seen: BTreeSet::new(),
            gen: None,
            last: None,
        }
    }

    fn refresh(&mut self) -> Result<(), String> {
        let (gen, segs) = self.sealed.snapshot();
        for (id, seg) in segs {
            if self.seen.contains(&id) || !seg.overlaps(self.buckets.0, self.buckets.1) {
                continue;
            }
            let Some(file) = self.sealed.file_now(id, &seg)? else {
                continue;
            };
            let lo = match &self.last {
                Some(l) => {
                    let mut after = l.clone();
                    after.push(0);
                    after.max(self.lo.clone())
                }
                None => self.lo.clone(),
            };
            self.seen.insert(id);
            if lo <= self.hi {
                let entries = file
                    .range(lo, self.hi.clone())
                    .from_bucket(seg.first_bucket);
                self.files.push(entries.peekable());
            }
        }
        self.gen = Some(gen);
        Ok(())
    }
}

impl Iterator for Merged {
    type Item = sled::Result<(sled::IVec, sled::IVec)>;

    fn next(&mut self) -> Option<Self::Item> {
        // sled first, the generation after: a segment sealed before sled's read shows in it
        if let Some(Err(_)) = self.sled.peek() {
            return self.sled.next();
        }
        if self.gen != Some(self.sealed.generation()) {
            if let Err(e) = self.refresh() {
                return Some(Err(io_error(e)));
            }
        }
        for f in &mut self.files {
            if let Some(Err(_)) = f.peek() {
                if let Some(Err(e)) = f.next() {
                    return Some(Err(io_error(e)));
                }
            }
        }
        // the smallest key: 0 = sled, i + 1 = file i
        let mut best: Option<(usize, &[u8])> = None;
        if let Some(Ok((k, _))) = self.sled.peek() {
            best = Some((0, k));
        }
        for (i, f) in self.files.iter_mut().enumerate() {
            if let Some(Ok((k, _))) = f.peek() {
                if best.is_none_or(|(_, b)| k.as_slice() < b) {
                    best = Some((i + 1, k));
                }
            }
        }
        let which = best.map(|(w, _)| w)?;
        let (k, v): (sled::IVec, sled::IVec) = if which == 0 {
            match self.sled.next()? {
                Ok(kv) => kv,
                Err(e) => return Some(Err(e)),
            }
        } else {
            match self.files[which - 1].next()? {
                Ok((k, v)) => (k.into(), v.into()),
                Err(e) => return Some(Err(io_error(e))),
            }
        };
        // the same entry from another source (sealed meanwhile): once
        while let Some(Ok((o, _))) = self.sled.peek() {
            if *o != k {
                break;
            }
            self.sled.next();
        }
        for f in &mut self.files {
            while let Some(Ok((o, _))) = f.peek() {
                if o.as_slice() != &*k {
                    break;
                }
                f.next();
            }
        }
        self.last = Some(k.to_vec());
        Some(Ok((k, v)))
    }
}
