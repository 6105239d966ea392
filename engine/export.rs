//! Fleet export: a store's records as Parquet files partitioned by day and unit, so a
//! fleet's history is queried with DataFusion, Spark or DuckDB rather than a home-made engine.
//!
//! Layout (Hive-style partitions, understood by all three):
//! `OUT/day=YYYY-MM-DD/unit=<source>/part-00000.parquet`, where `day` is the UTC date of
//! `ts`, `unit` is the record's `source` (percent-escaped; records without one go to
//! `unit=__HIVE_DEFAULT_PARTITION__`). Every file has the same schema: the typed record
//! fields as columns (`ts` as a UTC microsecond timestamp, `u` as a list, `bbox` as four
//! columns) and `record`, the original JSON line, so fields outside the schema are not lost.
//! Written with the `parquet` crate's low-level column writers (no Arrow), Snappy-compressed.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::basic::Compression;
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::parser::parse_message_type;
use parquet::schema::types::Type;

use crate::record::Record;
use crate::store::{Query, QueryError, Store};

/// The Parquet schema of every exported file.
pub const SCHEMA: &str = "
message context_record {
  REQUIRED INT64 ts (TIMESTAMP(MICROS,true));
  REQUIRED BYTE_ARRAY object (UTF8);
  REQUIRED BYTE_ARRAY class (UTF8);
  REQUIRED DOUBLE lat;
  REQUIRED DOUBLE lon;
  OPTIONAL INT64 frame;
  OPTIONAL DOUBLE score;
  OPTIONAL DOUBLE speed_mps;
  OPTIONAL DOUBLE heading_deg;
  OPTIONAL BYTE_ARRAY lane (UTF8);
  OPTIONAL INT64 lane_index;
  OPTIONAL DOUBLE lateral_offset_m;
  OPTIONAL DOUBLE temp_c;
  OPTIONAL group u (LIST) {
    REPEATED group list {
      REQUIRED DOUBLE element;
    }
  }
  OPTIONAL DOUBLE bbox_u1;
  OPTIONAL DOUBLE bbox_v1;
  OPTIONAL DOUBLE bbox_u2;
  OPTIONAL DOUBLE bbox_v2;
  OPTIONAL BYTE_ARRAY source (UTF8);
  REQUIRED BYTE_ARRAY record (JSON);
}
";

/// The partition value used for records without `source` (Hive's null partition).
pub const NO_UNIT: &str = "__HIVE_DEFAULT_PARTITION__";

/// What to export.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExportOptions {
    /// Inclusive lower bound, µs since the epoch.
    pub from_us: Option<i64>,
    /// Exclusive upper bound, µs since the epoch.
    pub to_us: Option<i64>,
    /// Rows per row group.
    pub row_group_rows: usize,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            from_us: None,
            to_us: None,
            row_group_rows: 65_536,
        }
    }
}

/// One file written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportedFile {
    /// Its path.
    pub path: PathBuf,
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
    /// Files written, in the order they were closed.
    pub files: Vec<ExportedFile>,
}

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// Reading the store failed.
    #[error(transparent)]
    Query(#[from] QueryError),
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
    /// The output folder is not empty.
    #[error("output folder `{0}` is not empty; export into a new or empty folder")]
    NotEmpty(PathBuf),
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

#[derive(Default)]
struct Opt<T> {
    values: Vec<T>,
    defs: Vec<i16>,
}

impl<T> Opt<T> {
    fn push(&mut self, v: Option<T>) {
        match v {
            Some(v) => {
                self.values.push(v);
                self.defs.push(1);
            }
            None => self.defs.push(0),
        }
    }
}

#[derive(Default)]
struct Columns {
    ts: Vec<i64>,
    object: Vec<ByteArray>,
    class: Vec<ByteArray>,
    lat: Vec<f64>,
    lon: Vec<f64>,
    frame: Opt<i64>,
    score: Opt<f64>,
    speed: Opt<f64>,
    heading: Opt<f64>,
    lane: Opt<ByteArray>,
    lane_index: Opt<i64>,
    lateral: Opt<f64>,
    temp: Opt<f64>,
    u_values: Vec<f64>,
    u_defs: Vec<i16>,
    u_reps: Vec<i16>,
    bbox: [Opt<f64>; 4],
    source: Opt<ByteArray>,
    record: Vec<ByteArray>,
}

impl Columns {
    fn len(&self) -> usize {
        self.ts.len()
    }

    fn push(&mut self, ts_us: i64, r: &Record, line: &str) {
        self.ts.push(ts_us);
        self.object.push(ByteArray::from(r.object.as_str()));
        self.class.push(ByteArray::from(r.class.as_str()));
        self.lat.push(r.lat);
        self.lon.push(r.lon);
        self.frame.push(r.frame);
        self.score.push(r.score);
        self.speed.push(r.speed_mps);
        self.heading.push(r.heading_deg);
        self.lane.push(r.lane.as_deref().map(ByteArray::from));
        self.lane_index.push(r.lane_index);
        self.lateral.push(r.lateral_offset_m);
        self.temp.push(r.temp_c);
        match &r.u {
            None => {
                self.u_defs.push(0);
                self.u_reps.push(0);
            }
            Some(u) if u.is_empty() => {
                self.u_defs.push(1);
                self.u_reps.push(0);
            }
            Some(u) => {
                for (i, v) in u.iter().enumerate() {
                    self.u_values.push(*v);
                    self.u_defs.push(2);
                    self.u_reps.push(i16::from(i > 0));
                }
            }
        }
        for (i, c) in self.bbox.iter_mut().enumerate() {
            c.push(r.bbox.map(|b| b[i]));
        }
        self.source.push(r.source.as_deref().map(ByteArray::from));
        self.record.push(ByteArray::from(line));
    }
}

struct Part {
    file: ExportedFile,
    writer: SerializedFileWriter<File>,
    cols: Columns,
}

fn pq_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> ExportError + '_ {
    move |e| ExportError::Parquet {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

impl Part {
    fn write_row_group(&mut self) -> Result<(), ExportError> {
        if self.cols.len() == 0 {
            return Ok(());
        }
        let c = std::mem::take(&mut self.cols);
        let path = self.file.path.clone();
        let err = pq_err(&path);
        let mut rg = self.writer.next_row_group().map_err(&err)?;
        let mut idx = 0usize;
        while let Some(mut col) = rg.next_column().map_err(&err)? {
            let f = |o: &Opt<f64>| (o.values.clone(), o.defs.clone());
            let r = match idx {
                0 => col.typed::<Int64Type>().write_batch(&c.ts, None, None),
                1 => col
                    .typed::<ByteArrayType>()
                    .write_batch(&c.object, None, None),
                2 => col
                    .typed::<ByteArrayType>()
                    .write_batch(&c.class, None, None),
                3 => col.typed::<DoubleType>().write_batch(&c.lat, None, None),
                4 => col.typed::<DoubleType>().write_batch(&c.lon, None, None),
                5 => {
                    col.typed::<Int64Type>()
                        .write_batch(&c.frame.values, Some(&c.frame.defs), None)
                }
                6 | 7 | 8 | 11 | 12 => {
                    let o = match idx {
                        6 => &c.score,
                        7 => &c.speed,
                        8 => &c.heading,
                        11 => &c.lateral,
                        _ => &c.temp,
                    };
                    let (v, d) = f(o);
                    col.typed::<DoubleType>().write_batch(&v, Some(&d), None)
                }
                9 => col.typed::<ByteArrayType>().write_batch(
                    &c.lane.values,
                    Some(&c.lane.defs),
                    None,
                ),
                10 => col.typed::<Int64Type>().write_batch(
                    &c.lane_index.values,
                    Some(&c.lane_index.defs),
                    None,
                ),
                13 => col.typed::<DoubleType>().write_batch(
                    &c.u_values,
                    Some(&c.u_defs),
                    Some(&c.u_reps),
                ),
                14..=17 => {
                    let o = c.bbox.get(idx - 14).ok_or_else(|| ExportError::Parquet {
                        path: path.clone(),
                        reason: "schema has more bbox columns than the writer".into(),
                    })?;
                    col.typed::<DoubleType>()
                        .write_batch(&o.values, Some(&o.defs), None)
                }
                18 => col.typed::<ByteArrayType>().write_batch(
                    &c.source.values,
                    Some(&c.source.defs),
                    None,
                ),
                19 => col
                    .typed::<ByteArrayType>()
                    .write_batch(&c.record, None, None),
                _ => {
                    return Err(ExportError::Parquet {
                        path: path.clone(),
                        reason: format!("unexpected column {idx} in the schema"),
                    })
                }
            };
            r.map_err(&err)?;
            col.close().map_err(&err)?;
            idx += 1;
        }
        rg.close().map_err(&err)?;
        Ok(())
    }

    fn close(mut self) -> Result<ExportedFile, ExportError> {
        self.write_row_group()?;
        let path = self.file.path.clone();
        self.writer.close().map_err(pq_err(&path))?;
        Ok(self.file)
    }
}

fn day_of(ts_us: i64) -> String {
    chrono::DateTime::from_timestamp_micros(ts_us)
        .map(|d| d.format("%Y-%m-%d").to_string())
        .unwrap_or_else(|| "invalid".to_string())
}

/// Exports the records of `store` in the time range to Parquet under `out`.
pub fn export_parquet(
    store: &Store,
    out: &Path,
    opts: &ExportOptions,
) -> Result<ExportSummary, ExportError> {
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |e: std::io::Error| ExportError::Io {
            path: p.clone(),
            reason: e.to_string(),
        }
    };
    if out.exists() {
        let mut entries = std::fs::read_dir(out).map_err(io(out))?;
        if entries.next().is_some() {
            return Err(ExportError::NotEmpty(out.to_path_buf()));
        }
    }
    std::fs::create_dir_all(out).map_err(io(out))?;
    let schema: Arc<Type> = Arc::new(parse_message_type(SCHEMA).map_err(pq_err(out))?);
    let props = Arc::new(
        WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_created_by(format!("roadctx {}", env!("CARGO_PKG_VERSION")))
            .build(),
    );
    let rows_per_group = opts.row_group_rows.max(1);
    let mut open: BTreeMap<(String, Option<String>), Part> = BTreeMap::new();
    let mut summary = ExportSummary::default();
    let mut current_day = String::new();
    let q = Query {
        from_us: opts.from_us,
        to_us: opts.to_us,
        ..Query::default()
    };
    for item in store.query(&q)? {
        let sr = item?;
        let rec = sr.record().map_err(|e| ExportError::Record {
            object: sr.object().to_string(),
            ts_us: sr.ts_us,
            reason: e.to_string(),
        })?;
        let day = day_of(sr.ts_us);
        if day != current_day {
            // Records come in time order: earlier days are complete.
            for (_, part) in std::mem::take(&mut open) {
                summary.files.push(part.close()?);
            }
            current_day.clone_from(&day);
        }
        let key = (day, rec.source.clone());
        if !open.contains_key(&key) {
            let unit_dir = key
                .1
                .as_deref()
                .map_or_else(|| NO_UNIT.to_string(), escape_partition);
            let dir = out
                .join(format!("day={}", key.0))
                .join(format!("unit={unit_dir}"));
            std::fs::create_dir_all(&dir).map_err(io(&dir))?;
            let path = dir.join("part-00000.parquet");
            let f = File::create(&path).map_err(io(&path))?;
            let writer = SerializedFileWriter::new(f, schema.clone(), props.clone())
                .map_err(pq_err(&path))?;
            open.insert(
                key.clone(),
                Part {
                    file: ExportedFile {
                        path,
                        day: key.0.clone(),
                        unit: key.1.clone(),
                        rows: 0,
                    },
                    writer,
                    cols: Columns::default(),
                },
            );
        }
        if let Some(part) = open.get_mut(&key) {
            part.cols.push(sr.ts_us, &rec, sr.line());
            part.file.rows += 1;
            summary.records += 1;
            if part.cols.len() >= rows_per_group {
                part.write_row_group()?;
            }
        }
    }
    for (_, part) in open {
        summary.files.push(part.close()?);
    }
    Ok(summary)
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
    fn schema_parses_with_twenty_leaves() {
        let t = parse_message_type(SCHEMA).unwrap();
        let d = parquet::schema::types::SchemaDescriptor::new(Arc::new(t));
        assert_eq!(d.num_columns(), 20);
        assert_eq!(d.column(13).max_def_level(), 2);
        assert_eq!(d.column(13).max_rep_level(), 1);
        assert_eq!(d.column(19).name(), "record");
    }

    #[test]
    fn days_are_utc() {
        // 2026-01-15T23:59:59.999999Z and one µs later.
        let t = 1_768_521_599_999_999;
        assert_eq!(day_of(t), "2026-01-15");
        assert_eq!(day_of(t + 1), "2026-01-16");
    }
}
