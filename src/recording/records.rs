//! The records of an MCAP file, chunks opened, each checked before its records are read.
//!
//! The `mcap` crate's `MessageStream` (0.26) checks no chunk CRC unless asked and bounds no
//! record length inside a chunk: a flipped byte in a chunk's compressed data made it allocate
//! 4 * 10^18 bytes and abort the process. Here the crate only splits the file into records
//! (bounded by the file's length); a chunk is decompressed whole, to the size its header states
//! (at most [`CHUNK_LIMIT`]), its CRC is checked, and only then are its records read, bounded
//! by the chunk's length.

use std::borrow::Cow;
use std::path::Path;

use mcap::McapError;
use mcap::records::Record;

use super::{RecordingError, mcap_err};

/// The largest uncompressed chunk read (bytes). pmc writes a chunk at least once a second,
/// about 0.4 MB at 2 ms; a header that claims more is corrupt.
pub(super) const CHUNK_LIMIT: u64 = 1 << 30;

/// Calls `f` with every record of `bytes` in file order, the records inside each chunk in the
/// chunk's place. `ignore_end_magic` reads a file without footer and end magic (a killed
/// recorder's). The first error ends the walk: the file's (the crate's, e.g.
/// [`McapError::UnexpectedEof`] where it ends inside a record), naming `path`, or the first of
/// `f`.
pub(super) fn for_each_record(
    path: &Path,
    bytes: &[u8],
    ignore_end_magic: bool,
    mut f: impl FnMut(Record<'_>) -> Result<(), RecordingError>,
) -> Result<(), RecordingError> {
    let records = if ignore_end_magic {
        mcap::read::LinearReader::new_with_options(
            bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
    } else {
        mcap::read::LinearReader::new(bytes)
    };
    for record in records.map_err(mcap_err(path))? {
        match record.map_err(mcap_err(path))? {
            Record::Chunk { header, data } => {
                let content = open_chunk(&header, &data).map_err(mcap_err(path))?;
                for inner in mcap::read::LinearReader::sans_magic(&content) {
                    f(inner.map_err(mcap_err(path))?)?;
                }
            }
            other => f(other)?,
        }
    }
    Ok(())
}

/// A chunk's records, decompressed and CRC-checked.
fn open_chunk<'a>(
    header: &mcap::records::ChunkHeader,
    data: &'a [u8],
) -> Result<Cow<'a, [u8]>, McapError> {
    let content: Cow<'a, [u8]> = match header.compression.as_str() {
        "" if data.len() as u64 == header.uncompressed_size => Cow::Borrowed(data),
        "" => return Err(McapError::UnexpectedEoc),
        "zstd" => {
            if header.uncompressed_size > CHUNK_LIMIT {
                return Err(McapError::ChunkTooLarge(header.uncompressed_size));
            }
            let size = header.uncompressed_size as usize;
            let out = zstd::bulk::decompress(data, size)
                .map_err(|e| McapError::DecompressionError(e.to_string()))?;
            if out.len() != size {
                return Err(McapError::DecompressionError(format!(
                    "{} bytes decompressed, the chunk header says {size}",
                    out.len()
                )));
            }
            Cow::Owned(out)
        }
        other => return Err(McapError::UnsupportedCompression(other.to_string())),
    };
    // A CRC of 0 means none was computed (MCAP spec, Chunk record).
    if header.uncompressed_crc != 0 {
        let calculated = crc32fast::hash(&content);
        if calculated != header.uncompressed_crc {
            return Err(McapError::BadChunkCrc {
                saved: header.uncompressed_crc,
                calculated,
            });
        }
    }
    Ok(content)
}
