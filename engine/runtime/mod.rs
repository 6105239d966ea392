//! The rule runtime: checked rule files compiled into an evaluation plan and run frame by
//! frame in event time over context records, producing events with a start / update / end
//! lifecycle.
//!
//! Data flow: [`load_rules`] (grammar's checker, then [`compile`]) → [`Engine`]; records come
//! in as JSON lines, grouped into [`Frame`]s by [`FrameReader`] (consecutive records sharing a
//! `frame` number, or a `ts` when they have none); [`Engine::eval_frame`] returns the events of
//! that frame. Everything is deterministic: the same records give byte-identical events. The
//! store, the CLI and the test runner sit on top; this module never touches sled.

pub mod budget;
pub mod compile;
pub mod engine;
pub mod eval;
pub mod event;
pub mod explain;
pub(crate) mod flat;
pub mod lane_learn;
pub mod lanes;
pub mod obj;
pub mod plan;
pub(crate) mod scan;
pub mod site;
pub mod testing;
pub mod trace;

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};

pub use budget::{Suspension, DEFAULT_BUDGET_STEPS};
pub use compile::CompileError;
pub use engine::{Engine, EngineOptions, Frame, KeyTrace};
pub use event::{Event, Status};
pub use obj::{FrameContext, Interner, Obj, ObjError, Sym};
pub use plan::Plan;
pub use site::{Site, SiteError};

use roadctx_grammar::check::{CheckOptions, CheckedFile, Value};
use roadctx_grammar::Diagnostics;

use crate::ingest::LineError;
use crate::record::MAX_RECORD_BYTES;
use crate::store::NewRecord;

/// Why rules could not be loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoadError {
    /// The checker found errors (rendered diagnostics inside).
    #[error("{rendered}")]
    Check {
        /// The diagnostics.
        diagnostics: Box<Diagnostics>,
        /// Their human rendering.
        rendered: String,
    },
    /// The runtime cannot run a checked rule.
    #[error(transparent)]
    Compile(#[from] CompileError),
    /// The site file is bad.
    #[error(transparent)]
    Site(#[from] SiteError),
    /// A parameter override (`--param NAME=VALUE`) names no parameter, or its value has the
    /// wrong type or lies outside the declared range (one line per bad override).
    #[error("{0}")]
    Param(String),
    /// No rule file was found.
    #[error("no `.rules` files in `{0}`")]
    NoRules(String),
    /// A path could not be read.
    #[error("cannot read `{0}`: {1}")]
    Io(String, String),
}

/// Rules loaded and compiled, ready for an [`Engine`].
#[derive(Debug)]
pub struct Loaded {
    /// The checked files.
    pub checked: Vec<CheckedFile>,
    /// The plan.
    pub plan: Plan,
    /// The interner the plan was compiled against.
    pub syms: Interner,
    /// The site (from `--site` or the rule files' `site` item).
    pub site: Option<Site>,
}

impl Loaded {
    /// An engine over these rules.
    pub fn engine(self, opts: EngineOptions) -> Engine {
        Engine::new(self.plan, self.syms, self.site, opts)
    }

    /// The same rules compiled again with coverage probes (parameters at their defaults and
    /// the sites' overrides), so a trace names every comparison and temporal operator inside
    /// a condition with its values ([`explain`]): slower, for `roadctx explain`.
    pub fn with_probes(self) -> Result<Loaded, LoadError> {
        let mut syms = Interner::default();
        let mut plan = Plan::default();
        for c in &self.checked {
            let p = compile::compile_with_probes_after(
                c,
                &BTreeMap::new(),
                self.site.as_ref(),
                &mut syms,
                &plan,
            )?;
            plan.needs_lane_index |= p.needs_lane_index;
            plan.needs_lat_index |= p.needs_lat_index;
            plan.needs_lanes |= p.needs_lanes;
            plan.needs_lane_geo |= p.needs_lane_geo;
            plan.fields.extend(p.fields);
            plan.rules.extend(p.rules);
            plan.probes.extend(p.probes);
        }
        plan.fields.sort();
        plan.fields.dedup();
        Ok(Loaded {
            checked: self.checked,
            plan,
            syms,
            site: self.site,
        })
    }
}

/// Checks and compiles the rule files at `path` (a file, or a directory searched for
/// `*.rules`), with a site file and parameter overrides, checked against the declarations
/// by [`roadctx_grammar::check::check_overrides`] (a [`Value::String`] is read as written in
/// a rule: `3 s`).
pub fn load_rules(
    path: &Path,
    site: Option<&Path>,
    overrides: &BTreeMap<String, Value>,
) -> Result<Loaded, LoadError> {
    let files = roadctx_grammar::check::collect_rule_files(&[path.to_path_buf()])
        .map_err(|e| LoadError::Io(path.display().to_string(), e.to_string()))?;
    if files.is_empty() {
        return Err(LoadError::NoRules(path.display().to_string()));
    }
    let mut checked = Vec::new();
    for (f, root) in &files {
        let opts = CheckOptions {
            rules_root: Some(root.clone()),
        };
        match roadctx_grammar::check::check_file_with(f, &opts) {
            Ok(c) => checked.push(c),
            Err(d) => {
                let rendered = d.render_human(false);
                return Err(LoadError::Check {
                    diagnostics: Box::new(d),
                    rendered,
                });
            }
        }
    }
    let d = roadctx_grammar::check::check_unique(&checked);
    if d.error_count() > 0 {
        let rendered = d.render_human(false);
        return Err(LoadError::Check {
            diagnostics: Box::new(d),
            rendered,
        });
    }
    let overrides = match overrides.is_empty() {
        true => BTreeMap::new(),
        false => {
            let declared: BTreeMap<String, roadctx_grammar::check::ParamInfo> = checked
                .iter()
                .flat_map(|c| c.params.iter().map(|(k, p)| (k.clone(), p.clone())))
                .collect();
            roadctx_grammar::check::check_overrides(&declared, overrides)
                .map_err(|e| LoadError::Param(e.join("\nerror: ")))?
        }
    };
    compile_checked(checked, site, &overrides)
}

/// Compiles rule files already checked (as the daemon holds them after a reload), with a
/// site file and parameter overrides.
pub fn compile_checked(
    checked: Vec<CheckedFile>,
    site: Option<&Path>,
    overrides: &BTreeMap<String, Value>,
) -> Result<Loaded, LoadError> {
    let site_path: Option<PathBuf> = site.map(Path::to_path_buf).or_else(|| {
        checked
            .iter()
            .flat_map(|c| c.sites.iter())
            .map(|s| s.resolved.clone())
            .next()
    });
    let site = match &site_path {
        Some(p) => Some(Site::load(p)?),
        None => None,
    };
    let mut syms = Interner::default();
    let mut plan = Plan::default();
    for c in &checked {
        let p = compile::compile(c, overrides, site.as_ref(), &mut syms)?;
        plan.needs_lane_index |= p.needs_lane_index;
        plan.needs_lat_index |= p.needs_lat_index;
        plan.needs_lanes |= p.needs_lanes;
        plan.needs_lane_geo |= p.needs_lane_geo;
        plan.fields.extend(p.fields);
        plan.rules.extend(p.rules);
    }
    plan.fields.sort();
    plan.fields.dedup();
    Ok(Loaded {
        checked,
        plan,
        syms,
        site,
    })
}

/// A line that could not be read as a record: where and why.
#[derive(Debug, Clone, PartialEq)]
pub struct BadLine {
    /// 1-based line number.
    pub line: u64,
    /// Why.
    pub reason: String,
}

/// Groups JSON lines into frames: consecutive records with the same `frame` number (or the
/// same `ts` when they have none). A malformed line is reported and skipped; the other
/// records of its frame are kept.
pub struct FrameReader<R> {
    lines: FastLines<R>,
    pending: Option<(i64, Obj)>,
    pending_ctx: FrameContext,
    /// The first [`MAX_BAD_KEPT`] lines rejected, in order; [`FrameReader::rejected`]
    /// counts them all (a file of nothing but bad lines is read in bounded memory).
    pub bad: Vec<BadLine>,
    /// Lines rejected so far.
    pub rejected: u64,
    /// Records read so far.
    pub records: u64,
    /// The store records of the frame last returned (when `keep_records` is set), each
    /// validated by the store's own record check.
    pub records_of_frame: Vec<NewRecord>,
    keep_records: bool,
    /// With `keep_records`: check and read the usual line in one scan (off only in the tests
    /// that compare it with the two passes).
    single_scan: bool,
    pending_record: Option<NewRecord>,
    proj: obj::Projection,
}

fn frame_key(o: &Obj) -> i64 {
    if o.frame != i64::MIN {
        o.frame
    } else {
        o.ts_us
    }
}

/// Rejected lines a [`FrameReader`] keeps (the rest are counted).
pub const MAX_BAD_KEPT: usize = 1000;

impl<R: BufRead> FrameReader<R> {
    fn reject(&mut self, line: u64, why: &dyn std::fmt::Display) {
        self.rejected += 1;
        if self.bad.len() < MAX_BAD_KEPT {
            self.bad.push(BadLine {
                line,
                reason: why.to_string(),
            });
        }
    }

    /// Reads frames from `r`.
    pub fn new(r: R) -> Self {
        FrameReader {
            lines: FastLines {
                inner: r,
                buf: Vec::new(),
                line_no: 0,
                borrowed: 0,
            },
            pending: None,
            pending_ctx: FrameContext::default(),
            bad: Vec::new(),
            rejected: 0,
            records: 0,
            records_of_frame: Vec::new(),
            keep_records: false,
            single_scan: true,
            pending_record: None,
            proj: obj::Projection::ALL,
        }
    }

    /// Convert only the fields of `proj` (see [`Plan::projection`]).
    pub fn projection(mut self, proj: obj::Projection) -> Self {
        self.proj = proj;
        self
    }

    /// Also validate each line as the store does (lines the store would refuse are rejected
    /// here too) and keep the frame's records in [`FrameReader::records_of_frame`].
    pub fn keep_records(mut self) -> Self {
        self.keep_records = true;
        self
    }

    /// The next frame into `frame` (cleared first); false at the end of input.
    pub fn next_frame(&mut self, syms: &mut Interner, frame: &mut Frame) -> std::io::Result<bool> {
        frame.objs.clear();
        frame.ctx = FrameContext::default();
        self.records_of_frame.clear();
        let mut key = None;
        if let Some((k, o)) = self.pending.take() {
            frame.objs.push(o);
            frame.ctx = self.pending_ctx;
            if let Some(r) = self.pending_record.take() {
                self.records_of_frame.push(r);
            }
            key = Some(k);
        }
        loop {
            // next_line numbers every line it returns, so this is the number of the line read
            let line_no = self.lines.line_no + 1;
            let item = match self.lines.next_line()? {
                None => break,
                Some(item) => item,
            };
            let line = match item {
                Ok(l) if l.trim().is_empty() => continue,
                Ok(l) => l,
                Err(e) => {
                    self.reject(line_no, &e);
                    continue;
                }
            };
            let mut ctx = frame.ctx;
            // The usual line: the store's check and the record in one scan.
            let once = match self.keep_records && self.single_scan {
                true => scan::scan_checked(line, syms, &mut ctx, &self.proj),
                false => None,
            };
            let (o, stored) = match once {
                Some((o, key)) => {
                    let line = line.to_string();
                    (o, Some(NewRecord { key, line }))
                }
                // Anything else: the store's check, then the record's parse (each with
                // its own message for a line it refuses).
                None => {
                    let stored = if self.keep_records {
                        match NewRecord::from_line(line) {
                            Ok(r) => Some(r),
                            Err(e) => {
                                self.reject(line_no, &e);
                                continue;
                            }
                        }
                    } else {
                        None
                    };
                    match obj::parse_obj_with(line, syms, &mut ctx, &self.proj) {
                        Ok(o) => (o, stored),
                        Err(e) => {
                            self.reject(line_no, &e);
                            continue;
                        }
                    }
                }
            };
            self.records += 1;
            let k = frame_key(&o);
            match key {
                Some(cur) if cur != k => {
                    // Context fields of the next frame's first record belong to it (without
                    // the context in the projection, a parse leaves the context as it is).
                    let mut next_ctx = FrameContext::default();
                    if self.proj.ctx {
                        let _ = obj::parse_obj_with(line, syms, &mut next_ctx, &self.proj);
                    }
                    self.pending = Some((k, o));
                    self.pending_ctx = next_ctx;
                    self.pending_record = stored;
                    return Ok(true);
                }
                _ => {
                    key = Some(k);
                    frame.ctx = ctx;
                    frame.objs.push(o);
                    if let Some(r) = stored {
                        self.records_of_frame.push(r);
                    }
                }
            }
        }
        Ok(key.is_some())
    }
}

/// Lines of at most [`MAX_RECORD_BYTES`] (longer ones are skipped and reported without
/// being held in memory). A line that lies whole in the reader's buffer is borrowed from it
/// (and consumed at the next call); any other is copied out with `read_until`.
struct FastLines<R> {
    inner: R,
    buf: Vec<u8>,
    line_no: u64,
    /// Bytes of the reader's buffer that the last line borrowed, not consumed yet.
    borrowed: usize,
}

impl<R: BufRead> FastLines<R> {
    fn next_line(&mut self) -> std::io::Result<Option<Result<&str, LineError>>> {
        if self.borrowed > 0 {
            self.inner.consume(self.borrowed);
            self.borrowed = 0;
        }
        // The usual line: its newline in the buffer, within the limit (as `read_until`
        // through `take(limit)` below would read it).
        let limit = MAX_RECORD_BYTES + 2;
        let whole = memchr::memchr(b'\n', self.inner.fill_buf()?).filter(|&p| p < limit);
        if let Some(p) = whole {
            // (a second `fill_buf` without a `consume` gives the same bytes)
            let line = self.inner.fill_buf()?.get(..=p).unwrap_or_default();
            self.borrowed = line.len();
            self.line_no += 1;
            let mut end = line.len();
            while end > 0 && matches!(line[end - 1], b'\n' | b'\r') {
                end -= 1;
            }
            return Ok(Some(
                std::str::from_utf8(&line[..end]).map_err(|e| LineError::Utf8(e.valid_up_to())),
            ));
        }
        self.buf.clear();
        let limit = MAX_RECORD_BYTES as u64 + 2;
        let n = std::io::Read::take(&mut self.inner, limit).read_until(b'\n', &mut self.buf)?;
        if n == 0 {
            return Ok(None);
        }
        self.line_no += 1;
        if !self.buf.ends_with(b"\n") && self.buf.len() as u64 >= limit {
            loop {
                self.buf.clear();
                let n = std::io::Read::take(&mut self.inner, 1 << 16)
                    .read_until(b'\n', &mut self.buf)?;
                if n == 0 || self.buf.ends_with(b"\n") {
                    break;
                }
            }
            self.buf.clear();
            return Ok(Some(Err(LineError::TooLong)));
        }
        while matches!(self.buf.last(), Some(b'\n' | b'\r')) {
            self.buf.pop();
        }
        match std::str::from_utf8(&self.buf) {
            Ok(s) => Ok(Some(Ok(s))),
            Err(e) => Ok(Some(Err(LineError::Utf8(e.valid_up_to())))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::scan::tests::{line, shaped_line, Lcg};
    use super::*;

    /// Everything a reader with `keep_records` gives for `text`: each frame, its store
    /// records, the bad lines, the count, and the interner's names at the end.
    fn read_all(text: &str, single_scan: bool, proj: obj::Projection) -> Vec<String> {
        let mut syms = Interner::default();
        let mut rd = FrameReader::new(std::io::Cursor::new(text.as_bytes()))
            .projection(proj)
            .keep_records();
        rd.single_scan = single_scan;
        let mut frame = Frame::default();
        let mut out = Vec::new();
        while rd.next_frame(&mut syms, &mut frame).unwrap_or(false) {
            out.push(format!("{frame:?}\n{:?}", rd.records_of_frame));
        }
        out.push(format!("{:?} {}", rd.bad, rd.records));
        out.push(format!(
            "{:?}",
            (0..syms.len() as u32)
                .map(|i| syms.name(Sym(i)).to_string())
                .collect::<Vec<_>>()
        ));
        out
    }

    #[test]
    fn the_one_scan_reads_what_the_check_and_the_parse_read_one_after_the_other() {
        // Lines of the workload's shape and random ones (malformed, odd values, repeated
        // keys), grouped into frames by their `frame` or `ts`; every frame, store record,
        // rejected line (number and message) and interned name must be the same.
        let mut r = Lcg(5);
        let mut text = String::new();
        for n in 0..30_000 {
            if n % 4 == 0 {
                text.push_str(&line(&mut r));
            } else {
                text.push_str(&shaped_line(&mut r));
            }
            text.push('\n');
        }
        let proj = obj::Projection {
            score: false,
            temp: false,
            ..obj::Projection::ALL
        };
        for p in [obj::Projection::ALL, proj] {
            let (one, two) = (read_all(&text, true, p), read_all(&text, false, p));
            assert_eq!(one.len(), two.len());
            for (a, b) in one.iter().zip(&two) {
                assert_eq!(a, b);
            }
            // many frames and some rejected lines: the test would prove little otherwise
            assert!(two.len() - 2 > 100, "{} frames", two.len() - 2);
            assert!(!two[two.len() - 2].starts_with("[]"), "no line rejected");
        }
    }

    #[test]
    fn without_the_context_in_the_projection_every_frame_has_the_default_context() {
        // Lines with context fields, frames of one to three records: the first record of a
        // frame (read while the previous frame ends) is not parsed again for its context.
        let mut text = String::new();
        for f in 0..200 {
            for o in 0..1 + f % 3 {
                text.push_str(&format!(
                    "{{\"ts\":\"2026-01-15T08:00:{:02}.000Z\",\"frame\":{f},\"object\":\"o{o}\",\"class\":\"car\",\"lat\":40.7,\"lon\":-73.9,\"weather\":\"rain\",\"weather_confidence\":0.{o}}}\n",
                    f % 60
                ));
            }
        }
        let no_ctx = obj::Projection {
            ctx: false,
            ..obj::Projection::ALL
        };
        for keep in [false, true] {
            let (mut a, mut b) = (Interner::default(), Interner::default());
            let mut ra = FrameReader::new(std::io::Cursor::new(text.as_bytes())).projection(no_ctx);
            let mut rb = FrameReader::new(std::io::Cursor::new(text.as_bytes()));
            if keep {
                ra = ra.keep_records();
                rb = rb.keep_records();
            }
            let (mut fa, mut fb) = (Frame::default(), Frame::default());
            let mut n = 0;
            while ra.next_frame(&mut a, &mut fa).unwrap() {
                assert!(rb.next_frame(&mut b, &mut fb).unwrap());
                assert_eq!(
                    format!("{:?}", fa.ctx),
                    format!("{:?}", FrameContext::default())
                );
                assert_ne!(
                    format!("{:?}", fb.ctx),
                    format!("{:?}", FrameContext::default())
                );
                // (the symbols differ: the context's strings are interned with it only)
                let ids = |f: &Frame, s: &Interner| -> Vec<(i64, String)> {
                    f.objs
                        .iter()
                        .map(|o| (o.frame, s.name(o.object).to_string()))
                        .collect()
                };
                assert_eq!(ids(&fa, &a), ids(&fb, &b));
                n += 1;
            }
            assert_eq!(n, 200);
        }
    }

    /// The lines `read_until` alone gave (the reader before lines were borrowed).
    fn lines_copied(text: &[u8]) -> Vec<(u64, Result<String, LineError>)> {
        let mut rd = std::io::BufReader::with_capacity(1 << 16, text);
        let (mut out, mut n) = (Vec::new(), 0);
        let limit = MAX_RECORD_BYTES as u64 + 2;
        loop {
            let mut buf = Vec::new();
            let k = std::io::Read::take(&mut rd, limit)
                .read_until(b'\n', &mut buf)
                .unwrap();
            if k == 0 {
                return out;
            }
            n += 1;
            if !buf.ends_with(b"\n") && buf.len() as u64 >= limit {
                loop {
                    buf.clear();
                    let k = std::io::Read::take(&mut rd, 1 << 16)
                        .read_until(b'\n', &mut buf)
                        .unwrap();
                    if k == 0 || buf.ends_with(b"\n") {
                        break;
                    }
                }
                out.push((n, Err(LineError::TooLong)));
                continue;
            }
            while matches!(buf.last(), Some(b'\n' | b'\r')) {
                buf.pop();
            }
            out.push((
                n,
                std::str::from_utf8(&buf)
                    .map(str::to_string)
                    .map_err(|e| LineError::Utf8(e.valid_up_to())),
            ));
        }
    }

    #[test]
    fn borrowed_lines_are_the_lines_read_until_gives() {
        // Lines of every length around the buffer sizes and the record limit, `\r`s, empty
        // lines, invalid UTF-8, with and without a last newline, through buffers from one
        // byte to 64 KiB: the same lines, numbers and errors.
        let mut r = Lcg(9);
        for round in 0..60 {
            let mut text = Vec::new();
            for _ in 0..r.next(40) {
                let len = match r.next(20) {
                    0 => MAX_RECORD_BYTES - 2 + r.next(6),
                    1 => r.next(3),
                    _ => r.next(400),
                };
                text.extend((0..len).map(|_| b"ab{}:,\"0\r\xff\xc3\xa9"[r.next(12)]));
                text.extend_from_slice([&b"\n"[..], b"\r\n", b"\r\r\n"][r.next(3)]);
            }
            if r.next(2) == 0 {
                text.extend_from_slice(b"tail");
            }
            let want = lines_copied(&text);
            for cap in [1, 7, 64, 300, 8192, 1 << 16] {
                let mut fl = FastLines {
                    inner: std::io::BufReader::with_capacity(cap, &text[..]),
                    buf: Vec::new(),
                    line_no: 0,
                    borrowed: 0,
                };
                let mut got = Vec::new();
                while let Some(l) = fl.next_line().unwrap() {
                    let l = l.map(str::to_string);
                    got.push((fl.line_no, l));
                }
                assert_eq!(got, want, "round {round}, capacity {cap}");
            }
        }
    }
}
