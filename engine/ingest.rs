//! Ingest: context records from JSONL sources (files, `.gz` files, stdin) into the store.
//!
//! Every line is validated on its own ([`crate::record::KeyFields::parse`]); a bad line is
//! reported with its source and line number and skipped, so the valid lines of a file with
//! a few bad ones are kept. In strict mode a file with any bad line writes nothing (a file is
//! read twice: once to validate, once to write, so it is never held in memory). Records are
//! written in batches; a batch counts as accepted only once the store has flushed it.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::record::{RecordError, MAX_RECORD_BYTES};
use crate::store::{NewRecord, Store, WriteError};

/// The largest batch accepted (records per flush); larger values are taken as this.
pub const MAX_BATCH: usize = 1_000_000;

/// Rejections handed over together at most: a source of nothing but bad lines is reported
/// as it is read, never collected.
const MAX_REJECTIONS_PER_CHUNK: usize = 1024;

/// How records are ingested.
#[derive(Debug, Clone, Copy)]
pub struct IngestOptions {
    /// Records per flushed batch (1..=[`MAX_BATCH`]).
    pub batch: usize,
    /// Reject a whole source if any of its lines is bad.
    pub strict: bool,
}

impl Default for IngestOptions {
    fn default() -> Self {
        IngestOptions {
            batch: 1000,
            strict: false,
        }
    }
}

/// Why a line was not read as a record.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LineError {
    /// The record itself is invalid.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The bytes are not UTF-8.
    #[error("line is not valid UTF-8 (byte {0})")]
    Utf8(usize),
    /// The line is longer than the record size limit.
    #[error("line is longer than the limit of {MAX_RECORD_BYTES} bytes")]
    TooLong,
    /// The line holds carriage returns and is no record: the file ends its lines with CR
    /// alone (classic Mac), which is not a line end here.
    #[error("line holds carriage returns (CR): lines must end in LF or CRLF, not CR alone")]
    CrOnly,
}

impl LineError {
    /// The error for a line the record check refused: a line with carriage returns inside
    /// is most likely several records joined by CR-only line ends.
    fn of_record(line: &str, e: RecordError) -> LineError {
        if line.contains('\r') && matches!(e, RecordError::Json(_)) {
            LineError::CrOnly
        } else {
            LineError::Record(e)
        }
    }
}

/// One rejected line.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// The source name (file path or `-`).
    pub source: String,
    /// 1-based line number.
    pub line: u64,
    /// Why it was rejected.
    pub reason: LineError,
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}: {}", self.source, self.line, self.reason)
    }
}

/// What happened while ingesting, reported as it happens.
#[derive(Debug)]
pub enum Progress<'a> {
    /// A line was rejected.
    Rejected(&'a Rejection),
    /// A batch was flushed; `accepted` records of this run are durable so far.
    Flushed {
        /// Records accepted so far in this run (new or already stored).
        accepted: u64,
        /// Bytes of input read so far from the current source.
        bytes_read: u64,
    },
    /// A strict source was refused because of bad lines; nothing of it was written.
    StrictRefused {
        /// The source name.
        source: &'a str,
        /// How many of its lines were bad.
        bad_lines: u64,
    },
}

/// Totals of one ingest run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IngestSummary {
    /// Records written and flushed (including ones that were already stored).
    pub accepted: u64,
    /// Of those, records that were already in the store.
    pub duplicates: u64,
    /// Lines rejected (bad lines, and in strict mode every line of a refused source).
    pub rejected: u64,
    /// Lines read (blank lines excluded).
    pub lines: u64,
}

/// Ingest failed in a way that stops the run (records flushed before it stay accepted).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IngestError {
    /// A source could not be opened or read.
    #[error("cannot read `{source_name}`: {reason}")]
    Io {
        /// The source name.
        source_name: String,
        /// The I/O error.
        reason: String,
    },
    /// The store refused a batch (disk full, I/O error); what was flushed before stays.
    #[error("cannot write to store `{}`: {reason}", path.display())]
    Write {
        /// The store folder.
        path: std::path::PathBuf,
        /// What the store said.
        reason: WriteError,
    },
}

/// Opens a source: `-` is stdin, a `.gz` name (or gzip magic bytes) is decompressed.
pub fn open_source(name: &str) -> Result<Box<dyn BufRead + Send>, IngestError> {
    open_counted(name).map(|(r, _)| r)
}

/// A [`BufRead`] that counts the bytes its reader consumed (the compressed offset of a gzip
/// decoder reading from it).
struct Counted<R> {
    inner: R,
    consumed: Arc<AtomicU64>,
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.consumed.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

impl<R: BufRead> BufRead for Counted<R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        self.inner.fill_buf()
    }
    fn consume(&mut self, amt: usize) {
        self.consumed.fetch_add(amt as u64, Ordering::Relaxed);
        self.inner.consume(amt);
    }
}

/// An opened source and, for gzip, the count of compressed bytes its decoder consumed.
type Opened = (Box<dyn BufRead + Send>, Option<Arc<AtomicU64>>);

/// [`open_source`], with the count of compressed bytes consumed when the source is gzip.
fn open_counted(name: &str) -> Result<Opened, IngestError> {
    let io = |e: std::io::Error| IngestError::Io {
        source_name: name.to_string(),
        reason: e.to_string(),
    };
    let raw: Box<dyn Read + Send> = if name == "-" {
        Box::new(std::io::stdin())
    } else {
        Box::new(std::fs::File::open(Path::new(name)).map_err(io)?)
    };
    let mut buf = BufReader::with_capacity(1 << 16, raw);
    let gz = name.ends_with(".gz") || buf.fill_buf().map_err(io)?.starts_with(&[0x1f, 0x8b]);
    if gz {
        let consumed = Arc::new(AtomicU64::new(0));
        let counted = Counted {
            inner: buf,
            consumed: consumed.clone(),
        };
        Ok((
            Box::new(BufReader::with_capacity(
                1 << 16,
                flate2::bufread::MultiGzDecoder::new(counted),
            )),
            Some(consumed),
        ))
    } else {
        Ok((Box::new(buf), None))
    }
}

/// Opens and ingests the source `name` ([`open_source`], then [`ingest_source`]). A strict
/// file is read twice, to validate and then to write, so it is never held in memory (stdin,
/// which cannot be read again, is held). A read error names the byte it stopped at (of the
/// compressed stream for gzip) and how many records of the source were kept.
pub fn ingest_path(
    store: &Store,
    name: &str,
    opts: &IngestOptions,
    summary: &mut IngestSummary,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<(), IngestError> {
    let accepted_before = summary.accepted;
    let mut opts = *opts;
    if opts.strict && name != "-" {
        let (reader, consumed) = open_counted(name)?;
        let (lines, bad) = validate(reader, name, progress)
            .map_err(|e| read_error(name, &e, consumed.as_deref(), 0))?;
        if bad > 0 {
            summary.lines += lines;
            summary.rejected += lines;
            progress(Progress::StrictRefused {
                source: name,
                bad_lines: bad,
            });
            return Ok(());
        }
        opts.strict = false;
    }
    let (reader, consumed) = open_counted(name)?;
    match ingest_source(store, name, reader, &opts, summary, progress) {
        Err(IngestError::Io { reason, .. }) => Err(read_error(
            name,
            &reason,
            consumed.as_deref(),
            summary.accepted - accepted_before,
        )),
        other => other,
    }
}

fn read_error(name: &str, reason: &str, consumed: Option<&AtomicU64>, kept: u64) -> IngestError {
    let at = match consumed {
        Some(c) => format!(
            "at byte {} of the compressed file",
            c.load(Ordering::Relaxed)
        ),
        None => "here".to_string(),
    };
    IngestError::Io {
        source_name: name.to_string(),
        reason: format!("{reason} ({at}; {kept} records of this file kept)"),
    }
}

/// The validating pass of a strict source: its lines and bad lines, rejections reported.
fn validate(
    reader: impl BufRead,
    source: &str,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<(u64, u64), String> {
    let mut lines = Lines::new(reader);
    let (mut n, mut bad) = (0u64, 0u64);
    while let Some(item) = lines.next_line().map_err(|e| e.to_string())? {
        let reason = match item {
            Ok(l) if l.trim().is_empty() => continue,
            Ok(l) => crate::record::KeyFields::parse(l)
                .err()
                .map(|e| LineError::of_record(l, e)),
            Err(e) => Some(e),
        };
        n += 1;
        if let Some(reason) = reason {
            bad += 1;
            progress(Progress::Rejected(&Rejection {
                source: source.to_string(),
                line: lines.line_no,
                reason,
            }));
        }
    }
    Ok((n, bad))
}

/// Reads lines of at most [`MAX_RECORD_BYTES`]; longer lines are consumed and reported
/// without holding them in memory.
pub struct Lines<R> {
    inner: R,
    buf: Vec<u8>,
    /// 1-based number of the line last returned.
    pub line_no: u64,
    /// Bytes consumed so far.
    pub bytes_read: u64,
}

impl<R: BufRead> Lines<R> {
    /// Wraps a reader.
    pub fn new(inner: R) -> Self {
        Lines {
            inner,
            buf: Vec::new(),
            line_no: 0,
            bytes_read: 0,
        }
    }

    /// The next line (without its terminator), or `None` at the end.
    pub fn next_line(&mut self) -> std::io::Result<Option<Result<&str, LineError>>> {
        self.buf.clear();
        let mut too_long = false;
        let mut saw_cr = false;
        let mut any = false;
        loop {
            let chunk = self.inner.fill_buf()?;
            if chunk.is_empty() {
                break;
            }
            any = true;
            let (take, done) = match memchr_nl(chunk) {
                Some(i) => (i + 1, true),
                None => (chunk.len(), false),
            };
            if !too_long {
                saw_cr |= chunk[..take].contains(&b'\r');
                if self.buf.len() + take > MAX_RECORD_BYTES + 2 {
                    too_long = true;
                    self.buf.clear();
                } else {
                    self.buf.extend_from_slice(&chunk[..take]);
                }
            }
            self.inner.consume(take);
            self.bytes_read += take as u64;
            if done {
                break;
            }
        }
        if !any {
            return Ok(None);
        }
        self.line_no += 1;
        if too_long {
            let cr_only = saw_cr && !self.buf.contains(&b'\n');
            return Ok(Some(Err(if cr_only {
                LineError::CrOnly
            } else {
                LineError::TooLong
            })));
        }
        while matches!(self.buf.last(), Some(b'\n' | b'\r')) {
            self.buf.pop();
        }
        let mut text = &self.buf[..];
        if self.line_no == 1 {
            // a byte order mark some editors write is no part of the first record
            text = text.strip_prefix(b"\xef\xbb\xbf").unwrap_or(text);
        }
        match std::str::from_utf8(text) {
            Ok(s) => Ok(Some(Ok(s))),
            Err(e) => Ok(Some(Err(LineError::Utf8(e.valid_up_to())))),
        }
    }
}

fn memchr_nl(b: &[u8]) -> Option<usize> {
    b.iter().position(|&c| c == b'\n')
}

/// One batch of parsed lines, handed from the parsing thread to the writer.
struct Chunk {
    records: Vec<NewRecord>,
    rejections: Vec<Rejection>,
    lines: u64,
    bytes_read: u64,
}

/// Ingests one source into the store, reporting rejections and flushes through `progress`.
///
/// Lines are read and validated on a second thread while the previous batch is written,
/// so parsing and the store's work overlap; reports still come in input order.
pub fn ingest_source(
    store: &Store,
    source: &str,
    reader: impl BufRead + Send,
    opts: &IngestOptions,
    summary: &mut IngestSummary,
    progress: &mut dyn FnMut(Progress<'_>),
) -> Result<(), IngestError> {
    let batch_size = opts.batch.clamp(1, MAX_BATCH);
    let (tx, rx) = std::sync::mpsc::sync_channel::<std::io::Result<Chunk>>(2);
    // written batches go back to the parsing thread, which frees their records where it
    // allocated them and reuses the vector: the writer, the busier thread, does neither
    let (spent_tx, spent_rx) = std::sync::mpsc::sync_channel::<Vec<NewRecord>>(2);
    std::thread::scope(|scope| {
        scope.spawn(move || parse_chunks(reader, source, batch_size, tx, spent_rx));
        let mut held: Vec<NewRecord> = Vec::new();
        let mut bad = 0u64;
        let mut read = 0u64;
        let mut bytes_read = 0u64;
        // Keep draining the channel after an error so the parsing thread can end.
        let mut failure: Option<IngestError> = None;
        for chunk in rx {
            if failure.is_some() {
                continue;
            }
            let mut chunk = match chunk {
                Ok(c) => c,
                Err(e) => {
                    failure = Some(IngestError::Io {
                        source_name: source.to_string(),
                        reason: e.to_string(),
                    });
                    continue;
                }
            };
            read += chunk.lines;
            summary.lines += chunk.lines;
            bytes_read = chunk.bytes_read;
            bad += chunk.rejections.len() as u64;
            for r in &chunk.rejections {
                if !opts.strict {
                    summary.rejected += 1;
                }
                progress(Progress::Rejected(r));
            }
            if opts.strict {
                held.append(&mut chunk.records);
                continue;
            }
            if !chunk.records.is_empty() {
                if let Err(e) = write(store, &chunk.records, summary) {
                    failure = Some(e);
                    continue;
                }
                let _ = spent_tx.try_send(std::mem::take(&mut chunk.records));
                progress(Progress::Flushed {
                    accepted: summary.accepted,
                    bytes_read,
                });
            }
        }
        if let Some(e) = failure {
            return Err(e);
        }
        if opts.strict {
            if bad > 0 {
                summary.rejected += read;
                progress(Progress::StrictRefused {
                    source,
                    bad_lines: bad,
                });
                return Ok(());
            }
            for chunk in held.chunks(batch_size) {
                write(store, chunk, summary)?;
                progress(Progress::Flushed {
                    accepted: summary.accepted,
                    bytes_read,
                });
            }
        }
        Ok(())
    })
}

/// The parsing side of [`ingest_source`]: reads lines, validates them, sends batches.
fn parse_chunks(
    reader: impl BufRead,
    source: &str,
    batch_size: usize,
    tx: std::sync::mpsc::SyncSender<std::io::Result<Chunk>>,
    spent: std::sync::mpsc::Receiver<Vec<NewRecord>>,
) {
    let mut lines = Lines::new(reader);
    let fresh = || Chunk {
        records: match spent.try_recv() {
            Ok(mut v) => {
                v.clear();
                v
            }
            Err(_) => Vec::with_capacity(batch_size),
        },
        rejections: Vec::new(),
        lines: 0,
        bytes_read: 0,
    };
    let mut chunk = fresh();
    loop {
        let item = match lines.next_line() {
            Ok(Some(item)) => item,
            Ok(None) => break,
            Err(e) => {
                // what was read before the error is still written
                chunk.bytes_read = lines.bytes_read;
                let _ = tx.send(Ok(chunk));
                let _ = tx.send(Err(e));
                return;
            }
        };
        let parsed = match item {
            Ok(l) if l.trim().is_empty() => continue,
            Ok(l) => NewRecord::from_line(l).map_err(|e| LineError::of_record(l, e)),
            Err(e) => Err(e),
        };
        chunk.lines += 1;
        match parsed {
            Ok(r) => chunk.records.push(r),
            Err(reason) => chunk.rejections.push(Rejection {
                source: source.to_string(),
                line: lines.line_no,
                reason,
            }),
        }
        if chunk.records.len() >= batch_size || chunk.rejections.len() >= MAX_REJECTIONS_PER_CHUNK {
            chunk.bytes_read = lines.bytes_read;
            if tx.send(Ok(std::mem::replace(&mut chunk, fresh()))).is_err() {
                return;
            }
        }
    }
    chunk.bytes_read = lines.bytes_read;
    let _ = tx.send(Ok(chunk));
}

fn write(
    store: &Store,
    batch: &[NewRecord],
    summary: &mut IngestSummary,
) -> Result<(), IngestError> {
    let stats = store
        .put_batch(batch)
        .map_err(|reason| IngestError::Write {
            path: store.path().to_path_buf(),
            reason,
        })?;
    summary.accepted += batch.len() as u64;
    summary.duplicates += stats.duplicates;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlong_and_non_utf8_lines_are_reported_and_skipped() {
        let mut input = Vec::new();
        input.extend_from_slice(b"first\n");
        input.extend(std::iter::repeat_n(b'x', MAX_RECORD_BYTES + 10));
        input.extend_from_slice(b"\n\xff\xfe\nlast");
        let mut l = Lines::new(&input[..]);
        assert_eq!(l.next_line().unwrap().unwrap(), Ok("first"));
        assert_eq!(l.next_line().unwrap().unwrap(), Err(LineError::TooLong));
        assert_eq!(l.next_line().unwrap().unwrap(), Err(LineError::Utf8(0)));
        assert_eq!(l.next_line().unwrap().unwrap(), Ok("last"));
        assert_eq!(l.line_no, 4);
        assert!(l.next_line().unwrap().is_none());
    }
}
