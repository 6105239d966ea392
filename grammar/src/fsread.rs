//! Reading a file named by outside input (a rule file, an include, a site, a fixture, a
//! configuration): only a regular file is opened, and a size limit holds while reading, so a
//! FIFO, a device such as `/dev/zero` or a directory is refused at once and an endless or
//! huge file stops at the limit instead of filling memory.

use std::io::Read;
use std::path::{Path, PathBuf};

/// Why a file was not read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadError {
    /// Opening or reading failed (missing file, permission).
    #[error("cannot read `{}`: {reason}", path.display())]
    Io {
        /// The path as given.
        path: PathBuf,
        /// What the system said.
        reason: std::io::Error,
    },
    /// The path names a directory, a FIFO, a socket or a device, not a regular file.
    #[error("`{}` is {kind}, not a regular file", path.display())]
    NotRegular {
        /// The path as given.
        path: PathBuf,
        /// What it is instead (`a directory`, `a FIFO`, ...).
        kind: &'static str,
    },
    /// The file holds more than the limit.
    #[error("`{}` is larger than the limit of {limit} bytes", path.display())]
    TooLarge {
        /// The path as given.
        path: PathBuf,
        /// The limit in bytes.
        limit: u64,
    },
    /// The file is not UTF-8 text.
    #[error("`{}` is not UTF-8 text (line {line}, column {column}, byte {offset})", path.display())]
    NotUtf8 {
        /// The path as given.
        path: PathBuf,
        /// Offset of the first byte that is not UTF-8.
        offset: usize,
        /// 1-based line of that byte.
        line: usize,
        /// 1-based column (characters) of that byte.
        column: usize,
        /// The text with each byte sequence that is not UTF-8 replaced by U+FFFD; `offset`
        /// is the same in it.
        lossy: String,
    },
}

impl ReadError {
    /// What went wrong, without the path (for messages that name the file their own way).
    pub fn reason(&self) -> String {
        match self {
            ReadError::Io { reason, .. } => reason.to_string(),
            ReadError::NotRegular { kind, .. } => format!("it is {kind}, not a regular file"),
            ReadError::TooLarge { limit, .. } => {
                format!("it is larger than the limit of {limit} bytes")
            }
            ReadError::NotUtf8 {
                offset,
                line,
                column,
                ..
            } => format!("it is not UTF-8 text (line {line}, column {column}, byte {offset})"),
        }
    }
}

/// What `path` is when it exists and is not a regular file (`a FIFO`, `a directory`, ...).
pub fn not_regular_kind(path: &Path) -> Option<&'static str> {
    std::fs::metadata(path)
        .ok()
        .and_then(|m| kind_of(m.file_type()))
}

fn kind_of(t: std::fs::FileType) -> Option<&'static str> {
    use std::os::unix::fs::FileTypeExt;
    if t.is_file() {
        None
    } else if t.is_dir() {
        Some("a directory")
    } else if t.is_fifo() {
        Some("a FIFO")
    } else if t.is_socket() {
        Some("a socket")
    } else if t.is_char_device() {
        Some("a character device")
    } else if t.is_block_device() {
        Some("a block device")
    } else {
        Some("a special file")
    }
}

/// Opens `path` for reading when it is a regular file (symlinks followed). The type is
/// checked before opening, so a FIFO is never opened (opening one waits for a writer), and
/// again on the opened file.
pub fn open_regular(path: &Path) -> Result<std::fs::File, ReadError> {
    let io = |reason| ReadError::Io {
        path: path.to_path_buf(),
        reason,
    };
    let not_regular = |kind| ReadError::NotRegular {
        path: path.to_path_buf(),
        kind,
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    if let Some(kind) = kind_of(meta.file_type()) {
        return Err(not_regular(kind));
    }
    let f = std::fs::File::open(path).map_err(io)?;
    let meta = f.metadata().map_err(io)?;
    if let Some(kind) = kind_of(meta.file_type()) {
        return Err(not_regular(kind));
    }
    Ok(f)
}

/// The bytes of the regular file `path`, at most `limit` of them: the limit is applied while
/// reading, so the file's size on disk is never trusted.
pub fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>, ReadError> {
    let f = open_regular(path)?;
    let hint = f.metadata().map(|m| m.len().min(limit)).unwrap_or(0);
    let mut buf = Vec::with_capacity(usize::try_from(hint).unwrap_or(0));
    f.take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(|reason| ReadError::Io {
            path: path.to_path_buf(),
            reason,
        })?;
    if buf.len() as u64 > limit {
        return Err(ReadError::TooLarge {
            path: path.to_path_buf(),
            limit,
        });
    }
    Ok(buf)
}

/// [`read_limited`] for UTF-8 text; a byte order mark at the start is dropped.
pub fn read_text(path: &Path, limit: u64) -> Result<String, ReadError> {
    let mut bytes = read_limited(path, limit)?;
    if bytes.starts_with(UTF8_BOM) {
        bytes.drain(..UTF8_BOM.len());
    }
    String::from_utf8(bytes).map_err(|e| {
        let offset = e.utf8_error().valid_up_to();
        let lossy = String::from_utf8_lossy(e.as_bytes()).into_owned();
        let (line, column) = crate::diag::line_col(&lossy, offset);
        ReadError::NotUtf8 {
            path: path.to_path_buf(),
            offset,
            line,
            column,
            lossy,
        }
    })
}

/// The UTF-8 byte order mark some editors write at the start of a text file.
pub const UTF8_BOM: &[u8] = b"\xef\xbb\xbf";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_and_directories_are_refused_and_the_limit_holds_while_reading() {
        let e = read_limited(Path::new("/dev/zero"), 1 << 20).unwrap_err();
        assert!(e.to_string().contains("is a character device"), "{e}");
        let e = read_limited(Path::new("/"), 10).unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
        let dir = std::env::temp_dir().join(format!("roadctx-fsread-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("ten.txt");
        std::fs::write(&f, "0123456789").unwrap();
        assert_eq!(read_text(&f, 10).unwrap(), "0123456789");
        let e = read_text(&f, 9).unwrap_err();
        assert!(
            e.to_string().contains("larger than the limit of 9 bytes"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
