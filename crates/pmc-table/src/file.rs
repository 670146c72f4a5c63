//! The file edge: the only code of the module that touches the file system. It moves bytes;
//! [`super::encode`] and [`super::decode`] do the rest.

use std::fs::{self, File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use pmc_proto::table::{TABLE_MAX_SAMPLES, TableDecodeError, encoded_table_len_v2};

use crate::codec::{decode, encode};
use crate::lookup::LookupTable;

/// Error of [`read_file`]; the message starts with the file.
#[derive(Debug, thiserror::Error)]
pub enum TableReadError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a valid table.
    #[error("{}: {source}", path.display())]
    Decode {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the field and value.
        source: TableDecodeError,
    },
}

/// Error of [`write_file`]; the message names the file and the step that failed. The target is
/// untouched whenever this is returned.
#[derive(Debug, thiserror::Error)]
pub enum TableWriteError {
    /// The path has no file name (`/`, `..`).
    #[error("{}: not a file path", path.display())]
    NotAFile {
        /// The path.
        path: PathBuf,
    },
    /// A step of the atomic write failed.
    #[error("{}: cannot {step}: {source}", path.display())]
    Io {
        /// The target file.
        path: PathBuf,
        /// What was being done.
        step: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Reads and validates the table in `path`, v1 or v2 (everything [`decode`] checks).
///
/// Reads at most one byte more than the largest valid table (a v2 table of
/// [`TABLE_MAX_SAMPLES`] samples), so a huge file is refused without being read whole.
pub fn read_file(path: impl AsRef<Path>) -> Result<LookupTable, TableReadError> {
    let path = path.as_ref();
    let io = |source| TableReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let limit = encoded_table_len_v2(TABLE_MAX_SAMPLES) as u64 + 1;
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|f| f.take(limit).read_to_end(&mut bytes))
        .map_err(io)?;
    decode(&bytes).map_err(|source| TableReadError::Decode {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `table` to `path` atomically, in the version [`encode`] chooses for it: into a new temporary file beside it, flushed to disk,
/// renamed over `path`, and the directory flushed, so a reader (or a power cut) sees the old
/// file or the new one, never part of either.
pub fn write_file(path: impl AsRef<Path>, table: &LookupTable) -> Result<(), TableWriteError> {
    let path = path.as_ref();
    let Some(name) = path.file_name() else {
        return Err(TableWriteError::NotAFile {
            path: path.to_path_buf(),
        });
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // Unique per process and call: concurrent writers never share a temporary file.
    static SERIAL: AtomicU64 = AtomicU64::new(0);
    let serial = SERIAL.fetch_add(1, Ordering::Relaxed);
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp.{}.{serial}", std::process::id()));
    let tmp = dir.join(tmp_name);
    let err = |step| {
        move |source| TableWriteError::Io {
            path: path.to_path_buf(),
            step,
            source,
        }
    };
    let written = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(err("create the temporary file"))
        .and_then(|mut f| {
            f.write_all(&encode(table)).map_err(err("write"))?;
            f.sync_all().map_err(err("flush to disk"))
        })
        .and_then(|()| fs::rename(&tmp, path).map_err(err("rename the temporary file")));
    if written.is_err() {
        // Best effort: the error that matters is the one returned.
        let _ = fs::remove_file(&tmp);
        return written;
    }
    sync_dir(dir).map_err(err("flush the directory"))
}

/// Makes a rename in `dir` durable. Directories cannot be opened for syncing on every platform;
/// where they cannot, the rename is still atomic, only its durability is the OS's.
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        File::open(dir)?.sync_all()
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        Ok(())
    }
}
