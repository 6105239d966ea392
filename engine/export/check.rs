//! Reading an export tree back: every folder and file name checked against the layout
//! ([`super`]), and each part's footer read and its schema compared with its table's, so a
//! foreign, truncated or misplaced file is named while the rest of the tree still counts.

use std::path::{Path, PathBuf};

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::schema::parser::parse_message_type;
use parquet::schema::types::SchemaDescriptor;

use super::{
    io_err, parse_part_name, unescape_partition, ExportError, Table, EVENTS_SCHEMA, NO_UNIT, SCHEMA,
};

/// One problem found in a tree.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TreeProblem {
    /// The file or folder.
    pub path: PathBuf,
    /// What is wrong with it.
    pub what: String,
}

/// What [`check_tree`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TreeCheck {
    /// Parts that read as parts of their table, with their row counts.
    pub parts: Vec<(PathBuf, Table, u64)>,
    /// Rows in the records parts.
    pub records: u64,
    /// Rows in the events parts.
    pub events: u64,
    /// Everything that is not a readable part where the layout puts one.
    pub problems: Vec<TreeProblem>,
}

/// Every file under a table folder's `day=…/unit=…/` folders, with its name (none when the
/// table folder does not exist).
pub(crate) fn part_files(table_dir: &Path) -> Result<Vec<(PathBuf, String)>, ExportError> {
    let mut out = Vec::new();
    for day in sorted(table_dir)? {
        if !day.is_dir() {
            continue;
        }
        for unit in sorted(&day)? {
            if !unit.is_dir() {
                continue;
            }
            for f in sorted(&unit)? {
                let name = f
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                out.push((f, name));
            }
        }
    }
    Ok(out)
}

fn sorted(dir: &Path) -> Result<Vec<PathBuf>, ExportError> {
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io_err(dir)(e)),
    };
    let mut v = Vec::new();
    for e in rd {
        v.push(e.map_err(io_err(dir))?.path());
    }
    v.sort();
    Ok(v)
}

fn name_of(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn columns(d: &SchemaDescriptor) -> Vec<String> {
    d.columns()
        .iter()
        .map(|c| {
            format!(
                "{} {} {}/{}",
                c.path().string(),
                c.physical_type(),
                c.max_def_level(),
                c.max_rep_level()
            )
        })
        .collect()
}

/// Checks the tree at `dir`: names always, and with `read_parts` each part's footer
/// (schema and row count). Problems are collected, not returned as errors; an error is a
/// folder that cannot be listed.
pub fn check_tree(dir: &Path, read_parts: bool) -> Result<TreeCheck, ExportError> {
    let mut out = TreeCheck::default();
    let problem = |path: &Path, what: String| TreeProblem {
        path: path.to_path_buf(),
        what,
    };
    let mut problems = Vec::new();
    for table in [Table::Records, Table::Events] {
        let schema = match table {
            Table::Records => SCHEMA,
            Table::Events => EVENTS_SCHEMA,
        };
        let want = parse_message_type(schema)
            .map(|t| columns(&SchemaDescriptor::new(std::sync::Arc::new(t))))
            .map_err(super::part::pq_err(dir))?;
        let tdir = dir.join(table.dir());
        for day in sorted(&tdir)? {
            let n = name_of(&day);
            let ok = n
                .strip_prefix("day=")
                .is_some_and(|d| chrono::NaiveDate::parse_from_str(d, "%Y-%m-%d").is_ok());
            if !ok || !day.is_dir() {
                problems.push(problem(&day, "expected a folder `day=YYYY-MM-DD`".into()));
                continue;
            }
            for unit in sorted(&day)? {
                let n = name_of(&unit);
                let ok = n
                    .strip_prefix("unit=")
                    .is_some_and(|u| u == NO_UNIT || unescape_partition(u).is_some());
                if !ok || !unit.is_dir() {
                    problems.push(problem(
                        &unit,
                        "expected a folder `unit=<source>` with the source escaped (`%XX` for bytes outside `A-Za-z0-9._-`)".into(),
                    ));
                    continue;
                }
                for f in sorted(&unit)? {
                    let n = name_of(&f);
                    if n.starts_with('.') && n.ends_with(".tmp") {
                        problems.push(problem(
                            &f,
                            "unfinished part of an export cut short (the next export removes it)"
                                .into(),
                        ));
                        continue;
                    }
                    if parse_part_name(&n).is_none() || !f.is_file() {
                        problems.push(problem(
                            &f,
                            "expected a file `part-<first ts µs>-<run>.parquet`".into(),
                        ));
                        continue;
                    }
                    if !read_parts {
                        out.parts.push((f, table, 0));
                        continue;
                    }
                    let read = std::fs::File::open(&f)
                        .map_err(|e| e.to_string())
                        .and_then(|h| SerializedFileReader::new(h).map_err(|e| e.to_string()));
                    let r = match read {
                        Ok(r) => r,
                        Err(e) => {
                            problems.push(problem(
                                &f,
                                format!("not a readable Parquet file (truncated?): {e}"),
                            ));
                            continue;
                        }
                    };
                    let meta = r.metadata().file_metadata();
                    let got = columns(meta.schema_descr());
                    if got != want {
                        let first = want
                            .iter()
                            .zip(got.iter().map(Some).chain(std::iter::repeat(None)))
                            .find(|(w, g)| Some(*w) != *g)
                            .map(|(w, g)| match g {
                                Some(g) => format!("column `{g}` where `{w}` was expected"),
                                None => format!("no column `{w}`"),
                            })
                            .unwrap_or_else(|| {
                                format!("{} columns, {} expected", got.len(), want.len())
                            });
                        problems.push(problem(
                            &f,
                            format!("not a part of the `{}` table: {first}", table.dir()),
                        ));
                        continue;
                    }
                    let rows = u64::try_from(meta.num_rows()).unwrap_or(0);
                    match table {
                        Table::Records => out.records += rows,
                        Table::Events => out.events += rows,
                    }
                    out.parts.push((f, table, rows));
                }
            }
        }
    }
    out.problems = problems;
    Ok(out)
}
