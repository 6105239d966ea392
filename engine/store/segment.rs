//! Append-only segment files that hold the store's record blocks (no sled here).
//!
//! sled 0.34 reads a whole leaf of about 16 keys to return one value, so with blocks of
//! about 8 KiB as sled values a query that wants one block paid for 16 (see
//! `docs/notes/store.md`). The blocks therefore live in plain files under `segments/` and
//! sled keeps, under each block key, a 25-byte [`Locator`]: segment, offset, length, the
//! block's CRC-32 and its record count. A block read is one positioned read of the block itself.
//!
//! A segment is `RCTXSEG1` followed by frames back to back, each `tag · u32 block length ·
//! u32 block CRC · u8 key length · key · block`, the tag `b'F'` for the last frame of one
//! write (one batch) and `b'C'` for the others (store schema 5; before, every frame was
//! `F`); a new segment is started when the current
//! one would pass the configured size. Writes are positioned (`pwrite` at the end the store
//! knows), never appends, so a failed write (disk full) leaves nothing the next write does
//! not overwrite.
//!
//! The segment files are also the store's log. A batch of records is acknowledged once its
//! frames are synced; the sled batch with the locators and the log position follows in
//! sled's own time. Crash rules, applied by [`Segments::open`]:
//! * frames past the position sled recorded were acknowledged (or were about to be) but
//!   sled never made their locators durable: they are handed back to the store, which
//!   indexes them again from the blocks themselves;
//! * bytes after the last valid frame that ends a write (a write cut short, also one whose
//!   first frames were complete) are cut off, and segment files after the one the log ends
//!   in are removed; when whole frames follow the break (damage, not a write cut short),
//!   the cut bytes and those files are moved into the store's `quarantine/` instead;
//! * a file shorter than its recorded end (a power cut lost page-cache writes that were
//!   never synced, i.e. never acknowledged) is reported to the store, which drops the
//!   locators that point past it;
//! * every block read checks its CRC, so bytes torn by a power cut read as a clear
//!   corruption error, never as wrong records.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// First byte of a sled value that is a [`Locator`] (an inline block starts with its
/// format version, 1).
pub const LOCATOR_TAG: u8 = 0xB5;
/// Bytes of an encoded [`Locator`].
pub const LOCATOR_BYTES: usize = 1 + 4 + 8 + 4 + 4 + 4;
/// The head of every segment file.
const MAGIC: &[u8; 8] = b"RCTXSEG1";
/// Default size at which a new segment file is started.
pub const DEFAULT_SEGMENT_BYTES: u64 = 64 << 20;

/// Where one block lies in the segment files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Locator {
    /// Segment id.
    pub segment: u32,
    /// Byte offset of the block in its segment.
    pub offset: u64,
    /// Length of the block in bytes.
    pub len: u32,
    /// CRC-32 (IEEE) of the block's bytes.
    pub crc: u32,
    /// Records in the block (so the store's counters stay exact if a block is lost).
    pub records: u32,
}

impl Locator {
    /// The sled value for this locator.
    pub fn encode(&self) -> [u8; LOCATOR_BYTES] {
        let mut v = [0u8; LOCATOR_BYTES];
        v[0] = LOCATOR_TAG;
        v[1..5].copy_from_slice(&self.segment.to_le_bytes());
        v[5..13].copy_from_slice(&self.offset.to_le_bytes());
        v[13..17].copy_from_slice(&self.len.to_le_bytes());
        v[17..21].copy_from_slice(&self.crc.to_le_bytes());
        v[21..25].copy_from_slice(&self.records.to_le_bytes());
        v
    }

    /// Reads a locator value; `None` when `v` is not one (e.g. an inline block).
    pub fn decode(v: &[u8]) -> Option<Locator> {
        if v.len() != LOCATOR_BYTES || v[0] != LOCATOR_TAG {
            return None;
        }
        Some(Locator {
            segment: u32::from_le_bytes(v[1..5].try_into().ok()?),
            offset: u64::from_le_bytes(v[5..13].try_into().ok()?),
            len: u32::from_le_bytes(v[13..17].try_into().ok()?),
            crc: u32::from_le_bytes(v[17..21].try_into().ok()?),
            records: u32::from_le_bytes(v[21..25].try_into().ok()?),
        })
    }

    /// The end of the block in its segment.
    pub fn end(&self) -> u64 {
        self.offset.saturating_add(u64::from(self.len))
    }
}

/// The position writes continue at: current segment id and its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Position {
    /// Current segment id.
    pub segment: u32,
    /// Its end: where the next block goes.
    pub end: u64,
}

impl Position {
    /// 12 bytes: id, end (big-endian).
    pub fn encode(&self) -> [u8; 12] {
        let mut v = [0u8; 12];
        v[..4].copy_from_slice(&self.segment.to_be_bytes());
        v[4..].copy_from_slice(&self.end.to_be_bytes());
        v
    }

    /// Inverse of [`Position::encode`].
    pub fn decode(v: &[u8]) -> Option<Position> {
        if v.len() != 12 {
            return None;
        }
        Some(Position {
            segment: u32::from_be_bytes(v[..4].try_into().ok()?),
            end: u64::from_be_bytes(v[4..].try_into().ok()?),
        })
    }
}

struct Writer {
    pos: Position,
    file: Arc<File>,
    /// Files written since the last sync (the current one and any it replaced).
    unsynced: Vec<Arc<File>>,
    /// A segment was created since the last sync: the directory entry needs a sync too.
    dir_unsynced: bool,
}

/// The segment files of one store.
pub struct Segments {
    dir: PathBuf,
    max_bytes: u64,
    files: Mutex<HashMap<u32, Arc<File>>>,
    writer: Mutex<Writer>,
}

/// What [`Segments::open`] found and repaired.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    /// Bytes cut off past the recorded end (an unacknowledged write before a crash).
    pub truncated_bytes: u64,
    /// Segment files removed that no recorded locator can name.
    pub removed_files: u64,
    /// The current segment is shorter than its recorded end: blocks past this length are gone.
    pub short_at: Option<u64>,
    /// Blocks written past the recorded position, in log order.
    pub frames: Vec<Frame>,
    /// Segment whose tail was cut ([`Recovery::truncated_bytes`]), and where it now ends.
    pub cut_at: Option<(u32, u64)>,
    /// Whole blocks in the bytes cut off (the frames of a write that never closed).
    pub cut_blocks: u64,
    /// Files moved into the store's `quarantine/` folder: a cut tail that held whole
    /// blocks past its damage, segment files past the end of the log that held blocks.
    pub kept: Vec<PathBuf>,
}

/// True when `cut` (bytes an open cuts after the last whole write) holds a whole frame
/// after its first broken one: damage, not a write a stop cut short.
fn holds_frames_past_damage(cut: &[u8]) -> bool {
    let mut at = 0;
    while let Some((_, next)) = frame_at(0, cut, at) {
        at = next;
    }
    (at + 1..cut.len()).any(|p| frame_at(0, cut, p).is_some())
}

/// A path for `name` in the store's `quarantine/` folder (beside `segments/`), created.
fn keep_aside(segments: &Path, name: &str) -> io::Result<PathBuf> {
    let q = segments.parent().unwrap_or(segments).join("quarantine");
    std::fs::create_dir_all(&q)?;
    Ok(q.join(name))
}

/// The file name of segment `id`, e.g. `00000007.seg`.
pub fn seg_name(id: u32) -> String {
    format!("{id:08}.seg")
}

/// Ids of the segment files in `dir`, ascending.
pub fn segment_ids(dir: &Path) -> io::Result<Vec<u32>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        if let Some(id) = entry?.file_name().to_str().and_then(seg_id) {
            out.push(id);
        }
    }
    out.sort_unstable();
    Ok(out)
}

/// True when `dir` holds at least one segment file.
pub fn has_segments(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|d| {
        d.flatten()
            .any(|e| e.file_name().to_str().and_then(seg_id).is_some())
    })
}

/// The id of a segment file name, `None` for any other name.
pub fn seg_id(name: &str) -> Option<u32> {
    let stem = name.strip_suffix(".seg")?;
    if stem.len() != 8 || !stem.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    stem.parse().ok()
}

fn lock<T>(m: &Mutex<T>) -> io::Result<std::sync::MutexGuard<'_, T>> {
    m.lock()
        .map_err(|_| io::Error::other("segment lock poisoned"))
}

/// A block found in the log past the position the store had recorded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// The block's key, as written with it.
    pub key: Vec<u8>,
    /// Where the block lies (record count 0: the caller knows the block format).
    pub loc: Locator,
}

/// Bytes of a frame header before its key: tag, block length, block CRC, key length.
const FRAME_HEAD: usize = 1 + 4 + 4 + 1;
/// Tag of the last frame of a write (a batch), and of every frame of logs written before
/// store schema 5 (one frame, one unit).
const FRAME_TAG: u8 = b'F';
/// Tag of a frame that more frames of the same write follow.
const FRAME_MORE: u8 = b'C';

/// Reads the valid frames of `buf` (a segment's bytes from `from` on) until the first
/// invalid or incomplete one and returns those of complete writes (up to the last frame
/// tagged [`FRAME_TAG`]) and the offset where they end. A write is one batch, so a batch a
/// kill cut short (some of its frames reached the page cache, not all: a write of many
/// pages stops between pages on SIGKILL) is dropped whole, never half indexed.
fn scan_frames(segment: u32, buf: &[u8], from: u64) -> (Vec<Frame>, u64, u64) {
    let mut out = Vec::new();
    let mut at = 0usize;
    let (mut whole, mut whole_end) = (0usize, 0usize);
    while let Some(head) = buf.get(at..at + FRAME_HEAD) {
        let len = u32::from_le_bytes([head[1], head[2], head[3], head[4]]) as usize;
        let crc = u32::from_le_bytes([head[5], head[6], head[7], head[8]]);
        let klen = head[9] as usize;
        let key_at = at + FRAME_HEAD;
        let block_at = key_at + klen;
        let (Some(key), Some(block)) = (
            buf.get(key_at..block_at),
            buf.get(block_at..block_at.saturating_add(len)),
        ) else {
            break;
        };
        if (head[0] != FRAME_TAG && head[0] != FRAME_MORE) || crc32fast::hash(block) != crc {
            break;
        }
        out.push(Frame {
            key: key.to_vec(),
            loc: Locator {
                segment,
                offset: from + block_at as u64,
                len: len as u32,
                crc,
                records: 0,
            },
        });
        at = block_at + len;
        if head[0] == FRAME_TAG {
            (whole, whole_end) = (out.len(), at);
        }
    }
    let unclosed = (out.len() - whole) as u64;
    out.truncate(whole);
    (out, from + whole_end as u64, unclosed)
}

/// A frame [`scan_file`] found whole, with its CRC checked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Scanned {
    /// The block's key and place (record count 0).
    pub frame: Frame,
    /// Where the frame's header starts.
    pub start: u64,
    /// True when it is the last frame of a write.
    pub closes: bool,
}

/// Bytes of a segment file that are not whole frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadSpan {
    /// First byte.
    pub start: u64,
    /// One past the last byte.
    pub end: u64,
    /// The block the span holds, when its frame header is intact (only its bytes fail
    /// their checksum): key and place.
    pub block: Option<Frame>,
}

/// What [`scan_file`] read in one segment file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FileScan {
    /// The file's first 8 bytes are not the segment magic.
    pub bad_magic: bool,
    /// Whole frames in file order.
    pub frames: Vec<Scanned>,
    /// Damaged spans between whole frames, in file order (not the tail).
    pub bad: Vec<BadSpan>,
    /// Where the file's last whole frame ends: what follows is its torn tail.
    pub tail_at: u64,
    /// Where the file's last write that closed ends (frames after it belong to a write
    /// that never closed: unacknowledged when they lie past the index's position).
    pub closed_at: u64,
    /// The file's length.
    pub len: u64,
}

/// The whole frame at `at` of `buf`, if one starts there: the frame and where it ends.
fn frame_at(segment: u32, buf: &[u8], at: usize) -> Option<(Scanned, usize)> {
    let head = buf.get(at..at.checked_add(FRAME_HEAD)?)?;
    if head[0] != FRAME_TAG && head[0] != FRAME_MORE {
        return None;
    }
    let len = u32::from_le_bytes([head[1], head[2], head[3], head[4]]) as usize;
    let crc = u32::from_le_bytes([head[5], head[6], head[7], head[8]]);
    let block_at = at + FRAME_HEAD + head[9] as usize;
    let block = buf.get(block_at..block_at.checked_add(len)?)?;
    if crc32fast::hash(block) != crc {
        return None;
    }
    let frame = Frame {
        key: buf.get(at + FRAME_HEAD..block_at)?.to_vec(),
        loc: Locator {
            segment,
            offset: block_at as u64,
            len: len as u32,
            crc,
            records: 0,
        },
    };
    Some((
        Scanned {
            frame,
            start: at as u64,
            closes: head[0] == FRAME_TAG,
        },
        block_at + len,
    ))
}

/// The block a damaged span from `at` to `end` starts with when its header is intact: a
/// frame tag, and a length that ends the block within the span.
fn damaged_frame(segment: u32, buf: &[u8], at: usize, end: usize) -> Option<Frame> {
    let head = buf.get(at..at + FRAME_HEAD)?;
    let len = u32::from_le_bytes([head[1], head[2], head[3], head[4]]);
    let block_at = at + FRAME_HEAD + head[9] as usize;
    if (head[0] != FRAME_TAG && head[0] != FRAME_MORE) || block_at + len as usize > end {
        return None;
    }
    Some(Frame {
        key: buf.get(at + FRAME_HEAD..block_at)?.to_vec(),
        loc: Locator {
            segment,
            offset: block_at as u64,
            len,
            crc: u32::from_le_bytes([head[5], head[6], head[7], head[8]]),
            records: 0,
        },
    })
}

/// Reads every frame of segment `segment`'s bytes `buf`, past damage: where a frame is not
/// whole, the scan looks for the next offset where one is (its CRC checked) and records the
/// span between as damaged. Nothing is written.
pub fn scan_file(segment: u32, buf: &[u8]) -> FileScan {
    let mut scan = FileScan {
        bad_magic: buf.get(..MAGIC.len()) != Some(&MAGIC[..]),
        len: buf.len() as u64,
        tail_at: MAGIC.len().min(buf.len()) as u64,
        ..FileScan::default()
    };
    scan.closed_at = scan.tail_at;
    let mut at = MAGIC.len();
    while at < buf.len() {
        if let Some((f, next)) = frame_at(segment, buf, at) {
            if f.closes {
                scan.closed_at = next as u64;
            }
            scan.frames.push(f);
            at = next;
            scan.tail_at = at as u64;
            continue;
        }
        let Some(next) = (at + 1..buf.len()).find(|&p| frame_at(segment, buf, p).is_some()) else {
            // no whole frame follows: the tail, unless it is one whole frame whose block
            // fails its checksum
            if let Some(block) = damaged_frame(segment, buf, at, buf.len()) {
                scan.bad.push(BadSpan {
                    start: at as u64,
                    end: buf.len() as u64,
                    block: Some(block),
                });
                scan.tail_at = buf.len() as u64;
            }
            break;
        };
        scan.bad.push(BadSpan {
            start: at as u64,
            end: next as u64,
            block: damaged_frame(segment, buf, at, next),
        });
        at = next;
    }
    scan
}

impl Segments {
    /// The directory of the segment files.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Opens the segment directory `dir` (created when absent), given the position the
    /// store last recorded in its index (`None` for a store that never recorded one).
    /// The log past that position is read back: its valid blocks are returned in
    /// [`Recovery::frames`] for the store to index again, and what follows the last valid
    /// block (a write cut short) is cut off.
    pub fn open(
        dir: &Path,
        recorded: Option<Position>,
        max_bytes: u64,
    ) -> io::Result<(Segments, Recovery)> {
        std::fs::create_dir_all(dir)?;
        let mut recovery = Recovery::default();
        let mut pos = recorded.unwrap_or(Position {
            segment: 0,
            end: MAGIC.len() as u64,
        });
        let mut on_disk: Vec<u32> = Vec::new();
        for entry in std::fs::read_dir(dir)? {
            if let Some(id) = entry?.file_name().to_str().and_then(seg_id) {
                on_disk.push(id);
            }
        }
        let open_rw = |id: u32| -> io::Result<(File, bool)> {
            let path = dir.join(seg_name(id));
            let fresh = !path.exists();
            let f = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)?;
            Ok((f, fresh))
        };
        let (mut file, mut fresh) = open_rw(pos.segment)?;
        let mut len = file.metadata()?.len();
        if len < MAGIC.len() as u64 {
            file.write_all_at(MAGIC, 0)?;
            len = MAGIC.len() as u64;
        }
        if len < pos.end {
            // a power cut took synced-looking but unsynced bytes: nothing to replay
            recovery.short_at = Some(len);
            pos.end = len;
        } else {
            loop {
                let mut tail = vec![0u8; (len - pos.end) as usize];
                file.read_exact_at(&mut tail, pos.end)?;
                let (frames, end, unclosed) = scan_frames(pos.segment, &tail, pos.end);
                recovery.frames.extend(frames);
                if end < len {
                    let cut = &tail[(end - pos.end) as usize..];
                    if holds_frames_past_damage(cut) {
                        // not a write cut short: damage with whole blocks after it
                        let to = keep_aside(dir, &format!("{}-{end}.cut", seg_name(pos.segment)))?;
                        std::fs::write(&to, cut)?;
                        File::open(&to)?.sync_all()?;
                        recovery.kept.push(to);
                    }
                    file.set_len(end)?;
                    recovery.truncated_bytes += len - end;
                    recovery.cut_at = Some((pos.segment, end));
                    recovery.cut_blocks = unclosed;
                    pos.end = end;
                    break;
                }
                pos.end = end;
                // the log goes on in the next segment when one was started
                let next = pos.segment.saturating_add(1);
                if !on_disk.contains(&next) {
                    break;
                }
                let (f, _) = open_rw(next)?;
                let mut magic = [0u8; 8];
                if f.read_exact_at(&mut magic, 0).is_err() || &magic != MAGIC {
                    break;
                }
                file.sync_all()?;
                file = f;
                fresh = false;
                len = file.metadata()?.len();
                pos = Position {
                    segment: next,
                    end: MAGIC.len() as u64,
                };
            }
        }
        // no locator can name a segment past the current one
        for id in on_disk {
            if id > pos.segment {
                let path = dir.join(seg_name(id));
                if std::fs::metadata(&path)?.len() > MAGIC.len() as u64 {
                    // blocks the log cannot reach (damage before them): kept, not deleted
                    let to = keep_aside(dir, &seg_name(id))?;
                    std::fs::rename(&path, &to)?;
                    recovery.kept.push(to);
                } else {
                    std::fs::remove_file(&path)?;
                }
                recovery.removed_files += 1;
            }
        }
        file.sync_all()?;
        if fresh || recovery.removed_files > 0 {
            File::open(dir)?.sync_all()?;
        }
        let file = Arc::new(file);
        let mut files = HashMap::new();
        files.insert(pos.segment, file.clone());
        Ok((
            Segments {
                dir: dir.to_path_buf(),
                max_bytes: max_bytes.max(MAGIC.len() as u64 + 1),
                files: Mutex::new(files),
                writer: Mutex::new(Writer {
                    pos,
                    file,
                    unsynced: Vec::new(),
                    dir_unsynced: false,
                }),
            },
            recovery,
        ))
    }

    /// Where the next block goes.
    pub fn position(&self) -> io::Result<Position> {
        Ok(lock(&self.writer)?.pos)
    }

    /// Writes `blocks`, each framed with its key (so an open can index it again if the
    /// store's index never recorded it), into the current segment (starting a new one
    /// first when they would pass the size limit) with one positioned write. Returns their
    /// locators (record counts left 0 for the caller, which knows the block format) and the
    /// position after them. Not synced: see [`Segments::sync`]. The caller serialises
    /// writers and records the position in the same index batch as the locators.
    pub fn write(&self, blocks: &[(&[u8], &[u8])]) -> io::Result<(Vec<Locator>, Position)> {
        let mut w = lock(&self.writer)?;
        let total: u64 = blocks
            .iter()
            .map(|(k, b)| (FRAME_HEAD + k.len() + b.len()) as u64)
            .sum();
        if w.pos.end > MAGIC.len() as u64 && w.pos.end.saturating_add(total) > self.max_bytes {
            self.start_next(&mut w)?;
        }
        let mut buf = Vec::with_capacity(total as usize);
        let mut locs = Vec::with_capacity(blocks.len());
        for (i, (key, b)) in blocks.iter().enumerate() {
            let len = u32::try_from(b.len())
                .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "block over 4 GiB"))?;
            let klen = u8::try_from(key.len())
                .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "key over 255 bytes"))?;
            let crc = crc32fast::hash(b);
            // the last frame of the write closes it (see `scan_frames`)
            buf.push(if i + 1 == blocks.len() {
                FRAME_TAG
            } else {
                FRAME_MORE
            });
            buf.extend_from_slice(&len.to_le_bytes());
            buf.extend_from_slice(&crc.to_le_bytes());
            buf.push(klen);
            buf.extend_from_slice(key);
            locs.push(Locator {
                segment: w.pos.segment,
                offset: w.pos.end + buf.len() as u64,
                len,
                crc,
                records: 0,
            });
            buf.extend_from_slice(b);
        }
        w.file.write_all_at(&buf, w.pos.end)?;
        w.pos.end += buf.len() as u64;
        if !w.unsynced.iter().any(|f| Arc::ptr_eq(f, &w.file)) {
            let f = w.file.clone();
            w.unsynced.push(f);
        }
        Ok((locs, w.pos))
    }

    fn start_next(&self, w: &mut Writer) -> io::Result<()> {
        let id = w
            .pos
            .segment
            .checked_add(1)
            .ok_or_else(|| io::Error::other("segment ids exhausted"))?;
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(self.dir.join(seg_name(id)))?;
        file.write_all_at(MAGIC, 0)?;
        let file = Arc::new(file);
        lock(&self.files)?.insert(id, file.clone());
        w.file = file.clone();
        w.unsynced.push(file);
        w.dir_unsynced = true;
        w.pos = Position {
            segment: id,
            end: MAGIC.len() as u64,
        };
        Ok(())
    }

    /// Makes every block written so far durable (fdatasync of the files written since the
    /// last sync, and of the directory when a segment was started).
    pub fn sync(&self) -> io::Result<()> {
        let (files, dir) = {
            let mut w = lock(&self.writer)?;
            (
                std::mem::take(&mut w.unsynced),
                std::mem::take(&mut w.dir_unsynced),
            )
        };
        let mut result = Ok(());
        for f in &files {
            if let Err(e) = f.sync_data() {
                result = Err(e);
            }
        }
        if dir {
            if let Err(e) = File::open(&self.dir).and_then(|d| d.sync_all()) {
                result = Err(e);
            }
        }
        if result.is_err() {
            // keep them for the next try: nothing counts as durable until a sync succeeds
            let mut w = lock(&self.writer)?;
            for f in files {
                if !w.unsynced.iter().any(|g| Arc::ptr_eq(g, &f)) {
                    w.unsynced.push(f);
                }
            }
            w.dir_unsynced |= dir;
        }
        result
    }

    fn file(&self, id: u32) -> io::Result<Arc<File>> {
        let mut files = lock(&self.files)?;
        if let Some(f) = files.get(&id) {
            return Ok(f.clone());
        }
        let f = Arc::new(File::open(self.dir.join(seg_name(id)))?);
        files.insert(id, f.clone());
        Ok(f)
    }

    /// Reads one block and checks its CRC.
    pub fn read(&self, loc: &Locator) -> Result<Arc<Vec<u8>>, String> {
        let file = self
            .file(loc.segment)
            .map_err(|e| format!("segment {} cannot be opened: {e}", seg_name(loc.segment)))?;
        let mut buf = vec![0u8; loc.len as usize];
        file.read_exact_at(&mut buf, loc.offset).map_err(|e| {
            format!(
                "block at {}:{} ({} bytes) cannot be read: {e}",
                seg_name(loc.segment),
                loc.offset,
                loc.len
            )
        })?;
        if crc32fast::hash(&buf) != loc.crc {
            return Err(format!(
                "block at {}:{} fails its checksum",
                seg_name(loc.segment),
                loc.offset
            ));
        }
        Ok(Arc::new(buf))
    }

    /// Reads `len` bytes at `offset` of the block at `loc` (a part of it: the caller checks
    /// the part's own CRCs).
    pub fn read_part(&self, loc: &Locator, offset: u64, len: usize) -> Result<Vec<u8>, String> {
        if offset.saturating_add(len as u64) > u64::from(loc.len) {
            return Err(format!(
                "a read past the block at {}:{}",
                seg_name(loc.segment),
                loc.offset
            ));
        }
        let file = self
            .file(loc.segment)
            .map_err(|e| format!("segment {} cannot be opened: {e}", seg_name(loc.segment)))?;
        let mut buf = vec![0u8; len];
        file.read_exact_at(&mut buf, loc.offset + offset)
            .map_err(|e| {
                format!(
                    "block at {}:{} cannot be read: {e}",
                    seg_name(loc.segment),
                    loc.offset
                )
            })?;
        Ok(buf)
    }

    /// Removes a segment file that no locator names any more (never the current one).
    pub fn remove(&self, id: u32) -> io::Result<()> {
        if lock(&self.writer)?.pos.segment == id {
            return Ok(());
        }
        lock(&self.files)?.remove(&id);
        match std::fs::remove_file(self.dir.join(seg_name(id))) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// Ids of the segment files on disk.
    pub fn ids(&self) -> io::Result<Vec<u32>> {
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&self.dir)? {
            if let Some(id) = entry?.file_name().to_str().and_then(seg_id) {
                out.push(id);
            }
        }
        out.sort_unstable();
        Ok(out)
    }

    /// Bytes of the segment files on disk.
    pub fn disk_bytes(&self) -> io::Result<u64> {
        let mut n = 0;
        for entry in std::fs::read_dir(&self.dir)? {
            let entry = entry?;
            if entry.file_name().to_str().and_then(seg_id).is_some() {
                n += entry.metadata()?.len();
            }
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("roadctx-seg-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn locators_round_trip_and_inline_blocks_are_not_locators() {
        let l = Locator {
            segment: 7,
            offset: 1 << 40,
            len: 8191,
            crc: 0xDEAD_BEEF,
            records: 12,
        };
        assert_eq!(Locator::decode(&l.encode()), Some(l));
        assert_eq!(Locator::decode(&[1, 0, 0, 0, 0]), None);
        let p = Position {
            segment: 3,
            end: 99,
        };
        assert_eq!(Position::decode(&p.encode()), Some(p));
    }

    #[test]
    fn blocks_read_back_and_rotate_and_a_torn_block_is_an_error() {
        let d = dir("rw");
        let (s, rec) = Segments::open(&d, None, 100).unwrap();
        assert_eq!(rec, Recovery::default());
        let (a, _) = s.write(&[(b"k1", &[1; 30]), (b"k2", &[2; 20])]).unwrap();
        // 8 + (10 + 2 + 30) + (10 + 2 + 20) = 82: the next 22 bytes would pass 100
        let (b, pos) = s.write(&[(b"k3", &[3; 10])]).unwrap();
        assert_eq!((a[0].segment, b[0].segment), (0, 1));
        assert_eq!(pos.end, 8 + 22);
        s.sync().unwrap();
        assert_eq!(&*s.read(&a[1]).unwrap(), &[2; 20][..]);
        assert_eq!(&*s.read(&b[0]).unwrap(), &[3; 10][..]);
        assert_eq!(s.ids().unwrap(), vec![0, 1]);
        let f = OpenOptions::new()
            .write(true)
            .open(d.join(seg_name(0)))
            .unwrap();
        f.write_all_at(&[9], a[0].offset + 3).unwrap();
        assert!(s.read(&a[0]).unwrap_err().contains("checksum"));
        s.remove(0).unwrap();
        s.remove(1).unwrap(); // the current one stays
        assert_eq!(s.ids().unwrap(), vec![1]);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn reopening_hands_back_unrecorded_frames_and_cuts_what_follows_them() {
        let d = dir("crash");
        let (s, _) = Segments::open(&d, None, 120).unwrap();
        let (_, recorded) = s.write(&[(b"a", &[5; 40])]).unwrap();
        // written and synced, but the index never recorded them; the second rotates
        let (b, _) = s.write(&[(b"b", &[6; 30])]).unwrap();
        let (c, _) = s.write(&[(b"c", &[7; 50])]).unwrap();
        assert_eq!((b[0].segment, c[0].segment), (0, 1));
        s.sync().unwrap();
        drop(s);
        // a write cut short after them, and a stray file past a gap
        let f = OpenOptions::new()
            .write(true)
            .open(d.join(seg_name(1)))
            .unwrap();
        let len = f.metadata().unwrap().len();
        f.write_all_at(b"F\x10\0\0\0junk", len).unwrap();
        std::fs::write(d.join(seg_name(4)), b"RCTXSEG1").unwrap();
        let (s, rec) = Segments::open(&d, Some(recorded), 120).unwrap();
        let keys: Vec<&[u8]> = rec.frames.iter().map(|f| &f.key[..]).collect();
        assert_eq!(keys, vec![&b"b"[..], &b"c"[..]]);
        assert_eq!(rec.frames[1].loc, c[0]);
        assert_eq!(&*s.read(&rec.frames[0].loc).unwrap(), &[6; 30][..]);
        assert_eq!(rec.truncated_bytes, 9);
        assert_eq!(rec.removed_files, 1);
        assert_eq!(s.position().unwrap().segment, 1);
        assert_eq!(s.position().unwrap().end, len);
        drop(s);
        // a power cut lost the end of segment 1 before its position was recorded there
        let at_c = Position {
            segment: 1,
            end: len,
        };
        OpenOptions::new()
            .write(true)
            .open(d.join(seg_name(1)))
            .unwrap()
            .set_len(len - 20)
            .unwrap();
        let (s, rec) = Segments::open(&d, Some(at_c), 120).unwrap();
        assert_eq!(rec.short_at, Some(len - 20));
        assert!(rec.frames.is_empty());
        assert_eq!(s.position().unwrap().end, len - 20);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_scan_reads_past_damage_and_names_a_block_whose_header_holds() {
        let d = dir("scan");
        let (s, _) = Segments::open(&d, None, 1 << 20).unwrap();
        let (a, _) = s.write(&[(b"a", &[1; 40]), (b"b", &[2; 40])]).unwrap();
        let (c, _) = s.write(&[(b"c", &[3; 40])]).unwrap();
        s.sync().unwrap();
        drop(s);
        let path = d.join(seg_name(0));
        let mut buf = std::fs::read(&path).unwrap();
        let clean = scan_file(0, &buf);
        assert_eq!(clean.frames.len(), 3);
        assert!(clean.bad.is_empty() && !clean.bad_magic);
        assert_eq!((clean.tail_at, clean.closed_at), (clean.len, clean.len));
        // a flipped byte in block `a`, a broken header of `b`, a torn tail
        buf[a[0].offset as usize + 5] ^= 0xFF;
        buf[a[1].offset as usize - 2] ^= 0xFF;
        buf.extend_from_slice(b"F\x05\0\0");
        let scan = scan_file(0, &buf);
        let keys: Vec<&[u8]> = scan.frames.iter().map(|f| &f.frame.key[..]).collect();
        assert_eq!(keys, vec![&b"c"[..]]);
        assert_eq!(scan.frames[0].frame.loc, c[0]);
        // one span from `a` to `c`, which names `a` (b's header no longer says where it ends)
        assert_eq!(scan.bad.len(), 1);
        assert_eq!(
            scan.bad[0].block.as_ref().map(|f| f.loc.offset),
            Some(a[0].offset)
        );
        assert_eq!(scan.bad[0].end, c[0].offset - 11);
        assert_eq!(scan.tail_at, c[0].end());
        assert_eq!(scan.len, c[0].end() + 4);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn damage_in_the_unindexed_log_keeps_what_follows_it_aside() {
        let root = dir("aside");
        let d = root.join("segments");
        let (s, _) = Segments::open(&d, None, 200).unwrap();
        let at = s.position().unwrap();
        let (a, _) = s.write(&[(b"a", &[1; 60])]).unwrap();
        let (b, _) = s.write(&[(b"b", &[2; 60])]).unwrap();
        let (c, _) = s.write(&[(b"c", &[3; 60])]).unwrap(); // rotates
        assert_eq!((a[0].segment, b[0].segment, c[0].segment), (0, 0, 1));
        s.sync().unwrap();
        drop(s);
        let path = d.join(seg_name(0));
        let mut buf = std::fs::read(&path).unwrap();
        buf[a[0].offset as usize + 7] ^= 0xFF;
        std::fs::write(&path, &buf).unwrap();
        // the index never recorded them: the open reads the log from `at`, stops at `a`
        let (_s, rec) = Segments::open(&d, Some(at), 200).unwrap();
        assert!(rec.frames.is_empty());
        assert_eq!(std::fs::metadata(&path).unwrap().len(), at.end);
        let q = root.join("quarantine");
        let cut = std::fs::read(q.join(format!("{}-{}.cut", seg_name(0), at.end))).unwrap();
        assert_eq!(cut, buf[at.end as usize..]);
        assert!(q.join(seg_name(1)).exists() && !d.join(seg_name(1)).exists());
        assert_eq!(rec.kept.len(), 2);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn a_write_cut_short_is_dropped_whole_and_old_logs_read_frame_by_frame() {
        let d = dir("batch");
        let (s, recorded) = Segments::open(&d, None, 1 << 20).unwrap();
        assert!(recorded.frames.is_empty());
        let at = s.position().unwrap();
        let (one, _) = s.write(&[(b"a1", &[1; 40]), (b"a2", &[2; 40])]).unwrap();
        let (two, _) = s
            .write(&[(b"b1", &[3; 40]), (b"b2", &[4; 40]), (b"b3", &[5; 40])])
            .unwrap();
        s.sync().unwrap();
        drop(s);
        let path = d.join(seg_name(0));
        let keys =
            |r: &Recovery| -> Vec<Vec<u8>> { r.frames.iter().map(|f| f.key.clone()).collect() };
        let (s, rec) = Segments::open(&d, Some(at), 1 << 20).unwrap();
        assert_eq!(
            keys(&rec),
            vec![
                b"a1".to_vec(),
                b"a2".to_vec(),
                b"b1".to_vec(),
                b"b2".to_vec(),
                b"b3".to_vec()
            ]
        );
        drop(s);
        // the kill stopped the second write after two of its frames: the write goes whole
        let cut = two[2].offset - 12;
        OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(cut)
            .unwrap();
        let (s, rec) = Segments::open(&d, Some(at), 1 << 20).unwrap();
        assert_eq!(keys(&rec), vec![b"a1".to_vec(), b"a2".to_vec()]);
        let end_one = one[1].offset + 40;
        assert_eq!(s.position().unwrap().end, end_one);
        assert_eq!(rec.truncated_bytes, cut - end_one);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), end_one);
        drop(s);
        // a log of schema 4 tagged every frame `F`: each frame is its own unit
        let f = OpenOptions::new().write(true).open(&path).unwrap();
        f.write_all_at(&[FRAME_TAG], one[0].offset - 12).unwrap();
        f.set_len(one[1].offset + 20).unwrap();
        let (_s, rec) = Segments::open(&d, Some(at), 1 << 20).unwrap();
        assert_eq!(keys(&rec), vec![b"a1".to_vec()]);
        let _ = std::fs::remove_dir_all(&d);
    }
}
