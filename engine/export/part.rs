//! One Parquet part being written: the column buffers of a table, flushed as row groups,
//! written under a hidden temporary name and renamed into place once complete and synced,
//! so a reader of the tree never sees half a file.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::data_type::DataType;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::{
    SerializedColumnWriter, SerializedFileWriter, SerializedRowGroupWriter,
};
use parquet::schema::types::Type;

use super::{io_err, ExportError, ExportedFile};

/// An optional column's values and definition levels.
#[derive(Default)]
pub(crate) struct Opt<T> {
    pub(crate) values: Vec<T>,
    pub(crate) defs: Vec<i16>,
}

impl<T> Opt<T> {
    pub(crate) fn push(&mut self, v: Option<T>) {
        match v {
            Some(v) => {
                self.values.push(v);
                self.defs.push(1);
            }
            None => self.defs.push(0),
        }
    }
}

/// An optional list column (`OPTIONAL group (LIST) { REPEATED group list { REQUIRED x } }`).
#[derive(Default)]
pub(crate) struct OptList<T> {
    pub(crate) values: Vec<T>,
    pub(crate) defs: Vec<i16>,
    pub(crate) reps: Vec<i16>,
}

impl<T> OptList<T> {
    pub(crate) fn push(&mut self, v: Option<Vec<T>>) {
        match v {
            None => {
                self.defs.push(0);
                self.reps.push(0);
            }
            Some(v) if v.is_empty() => {
                self.defs.push(1);
                self.reps.push(0);
            }
            Some(v) => {
                for (i, x) in v.into_iter().enumerate() {
                    self.values.push(x);
                    self.defs.push(2);
                    self.reps.push(i16::from(i > 0));
                }
            }
        }
    }
}

/// The column buffers of one table (records or events).
pub(crate) trait Columns: Default {
    /// Rows buffered.
    fn len(&self) -> usize;
    /// Writes the buffered rows as the columns of one row group, in schema order.
    fn write(
        self,
        rg: &mut SerializedRowGroupWriter<'_, File>,
        path: &Path,
    ) -> Result<(), ExportError>;
}

pub(crate) fn pq_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> ExportError + '_ {
    move |e| ExportError::Parquet {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// The next column of `rg`, or an error naming the schema mismatch.
pub(crate) fn next_col<'a, 'b>(
    rg: &'a mut SerializedRowGroupWriter<'b, File>,
    path: &Path,
) -> Result<SerializedColumnWriter<'a>, ExportError> {
    rg.next_column()
        .map_err(pq_err(path))?
        .ok_or_else(|| ExportError::Parquet {
            path: path.to_path_buf(),
            reason: "the schema has fewer columns than the writer".into(),
        })
}

/// Writes a required column.
pub(crate) fn req<T: DataType>(
    rg: &mut SerializedRowGroupWriter<'_, File>,
    path: &Path,
    values: &[T::T],
) -> Result<(), ExportError> {
    let mut col = next_col(rg, path)?;
    col.typed::<T>()
        .write_batch(values, None, None)
        .map_err(pq_err(path))?;
    col.close().map_err(pq_err(path))
}

/// Writes an optional column.
pub(crate) fn opt<T: DataType>(
    rg: &mut SerializedRowGroupWriter<'_, File>,
    path: &Path,
    o: &Opt<T::T>,
) -> Result<(), ExportError> {
    let mut col = next_col(rg, path)?;
    col.typed::<T>()
        .write_batch(&o.values, Some(&o.defs), None)
        .map_err(pq_err(path))?;
    col.close().map_err(pq_err(path))
}

/// Writes an optional list column.
pub(crate) fn list<T: DataType>(
    rg: &mut SerializedRowGroupWriter<'_, File>,
    path: &Path,
    l: &OptList<T::T>,
) -> Result<(), ExportError> {
    let mut col = next_col(rg, path)?;
    col.typed::<T>()
        .write_batch(&l.values, Some(&l.defs), Some(&l.reps))
        .map_err(pq_err(path))?;
    col.close().map_err(pq_err(path))
}

/// A part being written: rows go to `cols`, every `rows_per_group` they become a row group.
pub(crate) struct Part<C: Columns> {
    pub(crate) file: ExportedFile,
    tmp: PathBuf,
    writer: SerializedFileWriter<File>,
    pub(crate) cols: C,
    rows_per_group: usize,
}

impl<C: Columns> Part<C> {
    /// Starts `file.path` (written as a hidden `.NAME.tmp` beside it until closed).
    pub(crate) fn create(
        file: ExportedFile,
        schema: Arc<Type>,
        props: Arc<WriterProperties>,
        rows_per_group: usize,
    ) -> Result<Part<C>, ExportError> {
        let dir = file.path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let name = file
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = dir.join(format!(".{name}.tmp"));
        let f = File::create(&tmp).map_err(io_err(&tmp))?;
        let writer = SerializedFileWriter::new(f, schema, props).map_err(pq_err(&tmp))?;
        Ok(Part {
            file,
            tmp,
            writer,
            cols: C::default(),
            rows_per_group: rows_per_group.max(1),
        })
    }

    /// Counts a row pushed to `cols`; writes a row group when one is full.
    pub(crate) fn pushed(&mut self) -> Result<(), ExportError> {
        self.file.rows += 1;
        if self.cols.len() >= self.rows_per_group {
            self.write_row_group()?;
        }
        Ok(())
    }

    fn write_row_group(&mut self) -> Result<(), ExportError> {
        if self.cols.len() == 0 {
            return Ok(());
        }
        let c = std::mem::take(&mut self.cols);
        let mut rg = self.writer.next_row_group().map_err(pq_err(&self.tmp))?;
        c.write(&mut rg, &self.tmp)?;
        rg.close().map_err(pq_err(&self.tmp))?;
        Ok(())
    }

    /// Writes the footer, syncs the file and renames it to its final name (never over an
    /// existing part).
    pub(crate) fn close(mut self) -> Result<ExportedFile, ExportError> {
        self.write_row_group()?;
        let f = self.writer.into_inner().map_err(pq_err(&self.tmp))?;
        f.sync_all().map_err(io_err(&self.tmp))?;
        drop(f);
        let path = &self.file.path;
        // a hard link fails where the name is taken: an existing part is never replaced
        match std::fs::hard_link(&self.tmp, path) {
            Ok(()) => std::fs::remove_file(&self.tmp).map_err(io_err(&self.tmp))?,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(io_err(path)(e));
            }
            // a file system without hard links: the run's own names are new to the tree
            Err(_) if !path.exists() => {
                std::fs::rename(&self.tmp, path).map_err(io_err(path))?;
            }
            Err(e) => return Err(io_err(path)(e)),
        }
        Ok(self.file)
    }
}
