//! Fleet export: a store's records and events as Parquet parts partitioned by day and unit,
//! so a fleet's history is queried with DataFusion, Spark or DuckDB rather than a home-made
//! engine, and a tree that grows with each export (by hand or from the daemon).
//!
//! Layout (Hive-style partitions, understood by all three):
//! `DIR/records/day=YYYY-MM-DD/unit=<source>/part-<first ts µs>-<run>.parquet` and the
//! same under `DIR/events/`, where `day` is the UTC date of `ts`, `unit` the record's (or
//! event's) `source`, escaped by [`escape_partition`] (none: `unit=__HIVE_DEFAULT_PARTITION__`),
//! and `run` the store's export run number, six digits or more: two exports never write the
//! same name, and units and days are folders of their own. A part is written as a hidden
//! `.part-….parquet.tmp` and renamed when complete and synced.
//!
//! Each export appends what the store gained since the last one: the position (everything
//! before `records_us` / `events_us` is in the tree) is kept in the store
//! ([`crate::store::Store::cursor`]), one per tree, and moves only after every part of a run
//! is in place. A run marks itself pending in the store before its first part; a pending
//! run found at the next export (a crash in between) has its parts removed and is done
//! again, so a restart neither skips nor repeats rows. A tree folder that is not there (a
//! tree removed to start over) starts again from the store's beginning. An explicit window
//! (`from_us`, `to_us`) exports that window and leaves the position where it is. Records
//! stored later with a time before the position (arriving later than the export that passed
//! their time) are not appended; an explicit window exports them. The store keeps one row
//! per event (its latest transition), so the events table holds each transition the store
//! held at an export: an event that started and ended between two exports is there once.
//!
//! Written with the `parquet` crate's low-level column writers (no Arrow), Snappy-compressed.

pub mod check;
mod events;
mod part;
mod records;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use parquet::schema::parser::parse_message_type;
use parquet::schema::types::Type;

pub use check::{check_tree, TreeCheck, TreeProblem};
pub use events::EVENTS_SCHEMA;
pub use records::SCHEMA;

use crate::store::{Query, QueryError, Store, WriteError};
use part::{pq_err, Columns, Part};

/// The partition value used for records without `source` (Hive's null partition).
pub const NO_UNIT: &str = "__HIVE_DEFAULT_PARTITION__";
/// The folder of the records table under the export folder.
pub const RECORDS_DIR: &str = "records";
/// The folder of the events table under the export folder.
pub const EVENTS_DIR: &str = "events";

/// Where an export ends when no explicit window is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Cut {
    /// Everything stored: the store is not being written (`roadctx export`, a daemon
    /// stopping).
    #[default]
    All,
    /// A running daemon: records before the newest stored time (more of that microsecond
    /// may still come), events before that and before `events_before_us`, the time before
    /// which the daemon's rules have reported everything (its replay watermark).
    Running {
        /// Every event transition before this time is stored, µs (`None`: no rules).
        events_before_us: Option<i64>,
    },
}

/// What to export.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExportOptions {
    /// Inclusive lower bound, µs since the epoch (with `to_us`: an explicit window).
    pub from_us: Option<i64>,
    /// Exclusive upper bound, µs since the epoch.
    pub to_us: Option<i64>,
    /// Rows per row group.
    pub row_group_rows: usize,
    /// Where an appending export ends.
    pub cut: Cut,
}

impl ExportOptions {
    fn is_window(&self) -> bool {
        self.from_us.is_some() || self.to_us.is_some()
    }
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            from_us: None,
            to_us: None,
            row_group_rows: 65_536,
            cut: Cut::All,
        }
    }
}

/// Which table a part belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Table {
    /// `records/`.
    Records,
    /// `events/`.
    Events,
}

impl Table {
    /// The table's folder name.
    pub fn dir(self) -> &'static str {
        match self {
            Table::Records => RECORDS_DIR,
            Table::Events => EVENTS_DIR,
        }
    }
}

/// One file written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportedFile {
    /// Its path.
    pub path: PathBuf,
    /// Its table.
    pub table: Table,
    /// The UTC day.
    pub day: String,
    /// The unit (`source`), or `None`.
    pub unit: Option<String>,
    /// Rows in it.
    pub rows: u64,
}

/// What an export wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ExportSummary {
    /// Records written.
    pub records: u64,
    /// Event transitions written.
    pub events: u64,
    /// Files written, in the order they were closed.
    pub files: Vec<ExportedFile>,
    /// Parts of an unfinished earlier run that were removed before this one.
    pub removed: Vec<PathBuf>,
    /// The position after this export (unchanged by an explicit window).
    pub position: Position,
}

/// How far a tree holds the store's history: everything before these times is in it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Position {
    /// Records before this time (µs since the epoch) are exported.
    pub records_us: Option<i64>,
    /// Events before this time are exported.
    pub events_us: Option<i64>,
    /// The last export run's number.
    pub run: u64,
    /// Whether that run is unfinished (its parts are removed before the next run).
    pub pending: bool,
}

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// Reading the store failed.
    #[error(transparent)]
    Query(#[from] QueryError),
    /// Saving the position in the store failed.
    #[error("cannot save the export position: {0}")]
    Position(#[from] WriteError),
    /// The saved position is unreadable.
    #[error("export position of `{tree}` in the store is unreadable: {reason}")]
    BadPosition {
        /// The tree.
        tree: PathBuf,
        /// Why.
        reason: String,
    },
    /// A stored line no longer parses as a record.
    #[error("stored record of `{object}` at {ts_us} µs cannot be read: {reason}")]
    Record {
        /// Object id.
        object: String,
        /// Its time.
        ts_us: i64,
        /// Why.
        reason: String,
    },
    /// A file or folder could not be written.
    #[error("cannot write `{path}`: {reason}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        reason: String,
    },
    /// The Parquet writer failed.
    #[error("cannot write Parquet file `{path}`: {reason}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// What the writer said.
        reason: String,
    },
    /// Reading the rows from elsewhere (a running unit) failed.
    #[error("{0}")]
    Source(String),
}

pub(crate) fn io_err(p: &Path) -> impl Fn(std::io::Error) -> ExportError {
    let p = p.to_path_buf();
    move |e| ExportError::Io {
        path: p.clone(),
        reason: e.to_string(),
    }
}

/// Escapes a partition value: everything outside `[A-Za-z0-9._-]` becomes `%XX`.
pub fn escape_partition(v: &str) -> String {
    let mut s = String::with_capacity(v.len());
    for b in v.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-') {
            s.push(b as char);
        } else {
            s.push_str(&format!("%{b:02X}"));
        }
    }
    if s.starts_with('.') {
        s.replace_range(0..1, "%2E");
    }
    s
}

/// The value [`escape_partition`] escaped to `s`, or `None` where `s` is not such an escape
/// (a stray `%`, a bad hex pair, a byte that needs no escape escaped, not UTF-8).
pub fn unescape_partition(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
                if hex.bytes().any(|c| c.is_ascii_lowercase()) {
                    return None;
                }
                out.push(u8::from_str_radix(hex, 16).ok()?);
                i += 3;
            }
            c if c.is_ascii_alphanumeric() || matches!(c, b'.' | b'_' | b'-') => {
                out.push(c);
                i += 1;
            }
            _ => return None,
        }
    }
    let v = String::from_utf8(out).ok()?;
    (escape_partition(&v) == s).then_some(v)
}

fn day_of(ts_us: i64) -> String {
    chrono::DateTime::from_timestamp_micros(ts_us)
        .map(|d| d.format("%Y-%m-%d").to_string())
        .unwrap_or_else(|| "invalid".to_string())
}

/// The file name of a part: its first row's time and the run that wrote it.
pub fn part_name(first_ts_us: i64, run: u64) -> String {
    format!("part-{first_ts_us}-{run:06}.parquet")
}

/// The first time and run of a part's file name ([`part_name`]), if it is one.
pub fn parse_part_name(name: &str) -> Option<(i64, u64)> {
    let rest = name.strip_prefix("part-")?.strip_suffix(".parquet")?;
    let (ts, run) = rest.rsplit_once('-')?;
    if run.len() < 6 || !run.bytes().all(|c| c.is_ascii_digit()) {
        return None;
    }
    Some((ts.parse().ok()?, run.parse().ok()?))
}

fn cursor_name(tree: &Path) -> String {
    format!("export:{}", tree.display())
}

/// The saved position of the tree at `tree` (canonical path) in `store`.
pub fn position(store: &Store, tree: &Path) -> Result<Position, ExportError> {
    match store.cursor(&cursor_name(tree))? {
        None => Ok(Position::default()),
        Some(b) => serde_json::from_slice(&b).map_err(|e| ExportError::BadPosition {
            tree: tree.to_path_buf(),
            reason: e.to_string(),
        }),
    }
}

fn save(store: &Store, tree: &Path, p: &Position) -> Result<(), ExportError> {
    let b = serde_json::to_vec(p).map_err(|e| ExportError::BadPosition {
        tree: tree.to_path_buf(),
        reason: e.to_string(),
    })?;
    store.set_cursor(&cursor_name(tree), &b)?;
    Ok(())
}

/// Removes the parts run `run` wrote (and hidden temporary files) under `dir`.
fn remove_run(dir: &Path, run: u64, removed: &mut Vec<PathBuf>) -> Result<(), ExportError> {
    for table in [RECORDS_DIR, EVENTS_DIR] {
        for (path, name) in check::part_files(&dir.join(table))? {
            let stale = name.starts_with('.') && name.ends_with(".tmp");
            if stale || parse_part_name(&name).is_some_and(|(_, r)| r == run) {
                std::fs::remove_file(&path).map_err(io_err(&path))?;
                removed.push(path);
            }
        }
    }
    Ok(())
}

struct Writer<C: Columns> {
    table: Table,
    root: PathBuf,
    run: u64,
    schema: Arc<Type>,
    props: Arc<WriterProperties>,
    rows_per_group: usize,
    open: BTreeMap<Option<String>, Part<C>>,
    day: String,
}

impl<C: Columns> Writer<C> {
    /// The open part for `unit` on the day of `ts_us`; earlier days' parts are closed
    /// (rows come in time order).
    fn part(
        &mut self,
        ts_us: i64,
        unit: Option<&str>,
        done: &mut Vec<ExportedFile>,
    ) -> Result<&mut Part<C>, ExportError> {
        let day = day_of(ts_us);
        if day != self.day {
            for (_, p) in std::mem::take(&mut self.open) {
                done.push(p.close()?);
            }
            self.day.clone_from(&day);
        }
        let key = unit.map(str::to_string);
        if !self.open.contains_key(&key) {
            let unit_dir = unit.map_or_else(|| NO_UNIT.to_string(), escape_partition);
            let path = self
                .root
                .join(self.table.dir())
                .join(format!("day={day}"))
                .join(format!("unit={unit_dir}"))
                .join(part_name(ts_us, self.run));
            let file = ExportedFile {
                path,
                table: self.table,
                day,
                unit: key.clone(),
                rows: 0,
            };
            let p = Part::create(
                file,
                self.schema.clone(),
                self.props.clone(),
                self.rows_per_group,
            )?;
            self.open.insert(key.clone(), p);
        }
        self.open.get_mut(&key).ok_or_else(|| ExportError::Io {
            path: self.root.clone(),
            reason: "part vanished".into(),
        })
    }

    fn finish(self, done: &mut Vec<ExportedFile>) -> Result<(), ExportError> {
        for (_, p) in self.open {
            done.push(p.close()?);
        }
        Ok(())
    }
}

/// Exports the records and events of `store` into the tree at `dir` (created when
/// missing): what was stored since the last export into this tree, or the explicit window
/// of `opts`. See the module documentation for the layout and the position.
pub fn export_tree(
    store: &Store,
    dir: &Path,
    opts: &ExportOptions,
) -> Result<ExportSummary, ExportError> {
    let fresh = !dir.exists();
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let tree = dir.canonicalize().map_err(io_err(dir))?;
    let mut pos = position(store, &tree)?;
    if fresh {
        // a tree removed (to start over) starts from the beginning again; run numbers go on
        pos = Position {
            run: pos.run,
            ..Position::default()
        };
    }
    let mut summary = ExportSummary::default();
    if pos.pending {
        remove_run(&tree, pos.run, &mut summary.removed)?;
    }
    // the window of records and of events
    let (rec, ev) = if opts.is_window() {
        let w = (
            opts.from_us.unwrap_or(i64::MIN),
            opts.to_us.unwrap_or(i64::MAX),
        );
        (w, w)
    } else {
        let newest_ev = match store.events_range(i64::MIN, i64::MAX).next_back() {
            Some(e) => Some(e?.1),
            None => None,
        };
        let Some(newest) = store.newest_us()?.or(newest_ev) else {
            summary.position = pos;
            return Ok(summary);
        };
        let (rec_to, ev_to) = match opts.cut {
            // events after the newest record (a rule's end at shutdown) go too
            Cut::All => (
                newest.saturating_add(1),
                newest_ev.unwrap_or(newest).max(newest).saturating_add(1),
            ),
            Cut::Running { events_before_us } => {
                (newest, events_before_us.map_or(newest, |w| w.min(newest)))
            }
        };
        let rec_from = pos.records_us.unwrap_or(i64::MIN);
        let ev_from = pos.events_us.unwrap_or(i64::MIN);
        (
            (rec_from, rec_to.max(rec_from)),
            (ev_from, ev_to.max(ev_from)),
        )
    };
    let nothing = rec.0 >= rec.1 && ev.0 >= ev.1;
    if nothing {
        summary.position = pos;
        return Ok(summary);
    }
    pos.run += 1;
    pos.pending = true;
    save(store, &tree, &pos)?;

    let mut records =
        |row: &mut dyn FnMut(i64, &str) -> Result<(), ExportError>| -> Result<(), ExportError> {
            if rec.0 < rec.1 {
                let q = Query {
                    from_us: Some(rec.0),
                    to_us: Some(rec.1),
                    ..Query::default()
                };
                for item in store.query(&q)? {
                    let sr = item?;
                    row(sr.ts_us, sr.line())?;
                }
            }
            Ok(())
        };
    let mut events = |row: &mut EventSink<'_>| -> Result<(), ExportError> {
        if ev.0 < ev.1 {
            for item in store.events_range(ev.0, ev.1) {
                let (id, ts_us, body) = item?;
                row(&id, ts_us, &body)?;
            }
        }
        Ok(())
    };
    write_run(
        &tree,
        pos.run,
        opts.row_group_rows,
        &mut records,
        &mut events,
        &mut summary,
    )?;

    if !opts.is_window() {
        pos.records_us = Some(rec.1);
        pos.events_us = Some(ev.1);
    }
    pos.pending = false;
    save(store, &tree, &pos)?;
    summary.position = pos;
    Ok(summary)
}

/// Takes one record: its time (µs) and its line as ingested.
pub type RecordSink<'a> = dyn FnMut(i64, &str) -> Result<(), ExportError> + 'a;
/// Takes one event transition: its id, its stored time (µs) and its message as stored.
pub type EventSink<'a> = dyn FnMut(&str, i64, &[u8]) -> Result<(), ExportError> + 'a;
/// Hands every record, in time order, to the sink it is given.
pub type RecordRows<'a> = dyn for<'s> FnMut(&'s mut RecordSink<'s>) -> Result<(), ExportError> + 'a;
/// Hands every event transition, in time order, to the sink it is given.
pub type EventRows<'a> = dyn for<'s> FnMut(&'s mut EventSink<'s>) -> Result<(), ExportError> + 'a;

/// Writes the parts of run `run` into the tree `tree`: every record `records` hands, then
/// every event transition `events` hands, each in time order, split by day and unit; the
/// folders are synced once every part is renamed in place. The counts and files go to
/// `summary`. [`export_tree`] feeds it from a store; `roadctx export --url` from a running
/// unit's API.
pub fn write_run(
    tree: &Path,
    run: u64,
    row_group_rows: usize,
    records: &mut RecordRows<'_>,
    events: &mut EventRows<'_>,
    summary: &mut ExportSummary,
) -> Result<(), ExportError> {
    let props = Arc::new(
        WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_created_by(format!("roadctx {}", env!("CARGO_PKG_VERSION")))
            .build(),
    );
    let writer = |table: Table, schema: &str| -> Result<_, ExportError> {
        Ok((
            table,
            Arc::new(parse_message_type(schema).map_err(pq_err(tree))?),
        ))
    };
    let (t, schema) = writer(Table::Records, SCHEMA)?;
    let mut w: Writer<records::RecordColumns> = Writer {
        table: t,
        root: tree.to_path_buf(),
        run,
        schema,
        props: props.clone(),
        rows_per_group: row_group_rows,
        open: BTreeMap::new(),
        day: String::new(),
    };
    records(&mut |ts_us, line| {
        let r = crate::record::Record::from_line(line).map_err(|e| ExportError::Record {
            object: crate::record::KeyFields::parse(line)
                .map(|k| k.object)
                .unwrap_or_default(),
            ts_us,
            reason: e.to_string(),
        })?;
        let p = w.part(ts_us, r.source.as_deref(), &mut summary.files)?;
        p.cols.push(ts_us, &r, line);
        p.pushed()?;
        summary.records += 1;
        Ok(())
    })?;
    w.finish(&mut summary.files)?;

    let (t, schema) = writer(Table::Events, EVENTS_SCHEMA)?;
    let mut w: Writer<events::EventColumns> = Writer {
        table: t,
        root: tree.to_path_buf(),
        run,
        schema,
        props,
        rows_per_group: row_group_rows,
        open: BTreeMap::new(),
        day: String::new(),
    };
    events(&mut |id, ts_us, body| {
        let msg: serde_json::Value =
            serde_json::from_slice(body).unwrap_or(serde_json::Value::Null);
        let unit = msg.get("source").and_then(serde_json::Value::as_str);
        let p = w.part(ts_us, unit, &mut summary.files)?;
        p.cols.push(id, ts_us, &msg, body);
        p.pushed()?;
        summary.events += 1;
        Ok(())
    })?;
    w.finish(&mut summary.files)?;
    sync_dirs(&summary.files)?;
    Ok(())
}

/// The run number after every run whose parts are in the tree at `tree` (1 for a new or
/// empty tree): what an export that keeps no position in a store (`roadctx export --url`)
/// names its parts with, so that it never writes a name already there.
pub fn next_run(tree: &Path) -> Result<u64, ExportError> {
    let mut last = 0;
    for table in [RECORDS_DIR, EVENTS_DIR] {
        let dir = tree.join(table);
        if !dir.is_dir() {
            continue;
        }
        for (_, name) in check::part_files(&dir)? {
            if let Some((_, run)) = parse_part_name(&name) {
                last = last.max(run);
            }
        }
    }
    Ok(last + 1)
}

/// Syncs the folders the parts were renamed in, so the names survive a power cut before
/// the position that counts them is saved.
fn sync_dirs(files: &[ExportedFile]) -> Result<(), ExportError> {
    let dirs: std::collections::BTreeSet<&Path> =
        files.iter().filter_map(|f| f.path.parent()).collect();
    for d in dirs {
        std::fs::File::open(d)
            .and_then(|f| f.sync_all())
            .map_err(io_err(d))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partition_values_are_escaped() {
        assert_eq!(escape_partition("rsu-01"), "rsu-01");
        assert_eq!(escape_partition("a/b c"), "a%2Fb%20c");
        assert_eq!(escape_partition(".."), "%2E.");
        assert_eq!(escape_partition("ü"), "%C3%BC");
    }

    #[test]
    fn escapes_read_back_and_bad_ones_are_refused() {
        for v in ["rsu-01", "a/b c", "..", "ü", ""] {
            assert_eq!(unescape_partition(&escape_partition(v)).as_deref(), Some(v));
        }
        for bad in ["a%2", "a%zz", "a b", "%41", "a%2f", "%FF", ".x"] {
            assert_eq!(unescape_partition(bad), None, "{bad}");
        }
    }

    #[test]
    fn part_names_read_back() {
        let n = part_name(1_768_521_599_999_999, 7);
        assert_eq!(n, "part-1768521599999999-000007.parquet");
        assert_eq!(parse_part_name(&n), Some((1_768_521_599_999_999, 7)));
        assert_eq!(
            parse_part_name("part--5-1234567.parquet"),
            Some((-5, 1_234_567))
        );
        assert_eq!(parse_part_name("part-00000.parquet"), None);
        assert_eq!(parse_part_name("part-1-7.parquet"), None);
    }

    #[test]
    fn days_are_utc() {
        // 2026-01-15T23:59:59.999999Z and one µs later.
        let t = 1_768_521_599_999_999;
        assert_eq!(day_of(t), "2026-01-15");
        assert_eq!(day_of(t + 1), "2026-01-16");
    }
}
