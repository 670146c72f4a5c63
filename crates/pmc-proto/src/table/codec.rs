//! The `.pmct` byte layout, versions 1 and 2, without allocating: [`TableView::parse`] checks a
//! whole table in place and reads its records from the bytes; [`header_bytes`],
//! [`header_bytes_v2`], [`record_bytes`] and [`record_bytes_v2`] write one header or record
//! into a caller's buffer (pmc-table's `encode` and `decode` build on these).
//!
//! Little-endian throughout, fixed sizes, every f64 at an offset divisible by 8. The offsets
//! below are the normative ones of docs/table-format.md; pmc-table's tests pin each of them.
//!
//! ```text
//! header (64 bytes)       magic, version, lengths, motor count, method, kind (v2; v1: 0),
//!                         flags, hash, times, id
//! v1 records (N x 104)    t, then per motor psi, psi_dot, tau_ff
//! v2 records (N x 256)    the v1 record; at 104 s, s_dot, s_ddot; at 128 + 32 j motor j's
//!                         dpsi_ds, a, b, c
//! CRC-32 (4 bytes)        IEEE (crc32fast) over every byte before it
//! ```
//!
//! The encoding is canonical: reserved bytes and flags are zero, and a table has path data
//! exactly when it is v2, so encoding a parsed table gives back its bytes.

use super::format::{
    PathRecord, TABLE_MAX_SAMPLES, TABLE_MOTORS, TableHeader, TableKind, TableMethod, TableRecord,
    TableValidateError, validate, validate_v2,
};

/// The first four bytes of every table file.
pub const TABLE_MAGIC: [u8; 4] = *b"PMCT";

/// Format version 1: a cycle, records of [`TABLE_RECORD_LEN`] bytes without path data. This
/// code reads it, and writes it for a table without path data.
pub const TABLE_FORMAT_VERSION: u16 = 1;

/// Format version 2: a [`TableKind`] in the header, records of [`TABLE_RECORD_LEN_V2`] bytes
/// with the path data. This code reads it, and writes it for a table with path data.
pub const TABLE_FORMAT_VERSION_2: u16 = 2;

/// Bytes of the header (v1 and v2); the records start here.
pub const TABLE_HEADER_LEN: usize = 64;

/// Bytes of one v1 record: `t` and three f64 per motor.
pub const TABLE_RECORD_LEN: usize = 8 + TABLE_MOTORS * 3 * 8;

/// Bytes of one v2 record: the v1 record, `s, s_dot, s_ddot`, then four f64 per motor
/// (`dpsi_ds, a, b, c`).
pub const TABLE_RECORD_LEN_V2: usize = OFF_PATH_MOTORS + TABLE_MOTORS * 4 * 8;

/// Bytes of the trailing CRC-32.
pub const TABLE_CRC_LEN: usize = 4;

// Header offsets (docs/table-format.md, "Header").
const OFF_VERSION: usize = 4;
const OFF_HEADER_LEN: usize = 6;
const OFF_MOTOR_COUNT: usize = 8;
const OFF_METHOD: usize = 10;
/// v1: reserved, 0; v2: the [`TableKind`] code.
const OFF_KIND: usize = 11;
const OFF_FLAGS: usize = 12;
const OFF_MODEL_HASH: usize = 16;
const OFF_FREQUENCY: usize = 24;
const OFF_CYCLE_TIME: usize = 32;
const OFF_SAMPLE_PERIOD: usize = 40;
const OFF_SAMPLE_COUNT: usize = 48;
const OFF_RECORD_LEN: usize = 52;
const OFF_TABLE_ID: usize = 56;

// v2 record offsets after the v1 part (docs/table-format.md, "Version 2").
const OFF_PATH_S: usize = TABLE_RECORD_LEN;
const OFF_PATH_MOTORS: usize = OFF_PATH_S + 3 * 8;

/// Bytes of a v1 table of `sample_count` samples: header, records and CRC (saturating, so any
/// count is safe to ask about).
pub const fn encoded_table_len(sample_count: usize) -> usize {
    encoded_len(TABLE_RECORD_LEN, sample_count)
}

/// Bytes of a v2 table of `sample_count` samples (saturating): header, records with path data,
/// CRC.
pub const fn encoded_table_len_v2(sample_count: usize) -> usize {
    encoded_len(TABLE_RECORD_LEN_V2, sample_count)
}

const fn encoded_len(record_len: usize, sample_count: usize) -> usize {
    sample_count
        .saturating_mul(record_len)
        .saturating_add(TABLE_HEADER_LEN + TABLE_CRC_LEN)
}

/// The record length of format version `version`, `None` for a version this code does not know.
const fn record_len_of(version: u16) -> Option<usize> {
    match version {
        TABLE_FORMAT_VERSION => Some(TABLE_RECORD_LEN),
        TABLE_FORMAT_VERSION_2 => Some(TABLE_RECORD_LEN_V2),
        _ => None,
    }
}

/// Error of [`TableView::parse`]: the bytes are not a valid `.pmct` v1 or v2 table. The message names the field
/// and the value found; checks run in the order of the variants, so a file of another format or
/// version is reported as such rather than as corrupt.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TableDecodeError {
    /// Shorter than a header and a CRC.
    #[error(
        "{len} bytes is too short for a table: the header and CRC alone take {} bytes",
        TABLE_HEADER_LEN + TABLE_CRC_LEN
    )]
    TooShort {
        /// Length of the input.
        len: usize,
    },
    /// The magic is not `PMCT`.
    #[error("magic = \"{}\" is not \"PMCT\": not a .pmct lookup table", found.escape_ascii())]
    BadMagic {
        /// The first four bytes.
        found: [u8; 4],
    },
    /// A format version this reader does not know.
    #[error(
        "format version = {found} is not supported: this reader knows versions \
         {TABLE_FORMAT_VERSION} and {TABLE_FORMAT_VERSION_2}"
    )]
    UnsupportedVersion {
        /// The stored version.
        found: u16,
    },
    /// The header length is not that of the stored version.
    #[error(
        "header length = {found} bytes, but format version {version} has a \
         {TABLE_HEADER_LEN}-byte header"
    )]
    HeaderLength {
        /// The stored header length.
        found: u16,
        /// The stored format version.
        version: u16,
    },
    /// The motor count is not the PMC's.
    #[error("motor count = {found}, but the PMC has {TABLE_MOTORS} motors")]
    MotorCount {
        /// The stored motor count.
        found: u16,
    },
    /// The record length is not that of the stored version.
    #[error(
        "record length = {found} bytes, but {TABLE_MOTORS} motors make {expected}-byte \
         records in format version {version}"
    )]
    RecordLength {
        /// The stored record length.
        found: u32,
        /// The record length of the stored version.
        expected: u32,
        /// The stored format version.
        version: u16,
    },
    /// The length is not what the sample count implies: truncated, or bytes after the CRC.
    #[error(
        "{len} bytes, but the header's sample count = {sample_count} makes {expected} bytes: \
         the table is truncated or has trailing bytes"
    )]
    LengthMismatch {
        /// Length of the input.
        len: usize,
        /// Length the header implies.
        expected: u64,
        /// The stored sample count.
        sample_count: u32,
    },
    /// The CRC does not match the content.
    #[error(
        "CRC-32 = 0x{stored:08x} stored, but the content gives 0x{computed:08x}: the table is \
         corrupt"
    )]
    Crc {
        /// The stored CRC.
        stored: u32,
        /// The CRC of the bytes before it.
        computed: u32,
    },
    /// The method byte is no method code.
    #[error("method = {code} is not a method code (0 none, 1 heuristic, 2 optimal, 3 smooth)")]
    UnknownMethod {
        /// The stored byte.
        code: u8,
    },
    /// The reserved byte of a v1 table is not zero.
    #[error("reserved byte at offset {OFF_KIND} = {value}: must be 0")]
    Reserved {
        /// The stored byte.
        value: u8,
    },
    /// The kind byte of a v2 table is no kind code.
    #[error("kind = {code} (offset {OFF_KIND}) is not a table kind code (0 cycle, 1 motion)")]
    UnknownKind {
        /// The stored byte.
        code: u8,
    },
    /// A flag is set; v1 and v2 define none.
    #[error("flags = 0x{flags:08x}: format version {version} defines no flags, all must be 0")]
    Flags {
        /// The stored flags.
        flags: u32,
        /// The stored format version.
        version: u16,
    },
    /// The content breaks a table rule (a NaN, times off the grid, ...).
    #[error(transparent)]
    Invalid(#[from] TableValidateError),
}

/// A whole `.pmct` table checked in place: its header, and its records still as bytes.
#[derive(Debug, Clone, Copy)]
pub struct TableView<'a> {
    header: TableHeader,
    version: u16,
    kind: TableKind,
    records: &'a [u8],
}

impl<'a> TableView<'a> {
    /// The table in `bytes`, v1 or v2, after checking everything docs/table-format.md requires:
    /// framing (magic, version, lengths, motor count), the CRC, the header's codes, then every
    /// rule of [`validate`] (v1) or [`validate_v2`] (v2). Never panics, whatever the bytes;
    /// allocates nothing.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, TableDecodeError> {
        let len = bytes.len();
        let Some(header) = bytes.first_chunk::<TABLE_HEADER_LEN>() else {
            return Err(TableDecodeError::TooShort { len });
        };
        if len < TABLE_HEADER_LEN + TABLE_CRC_LEN {
            return Err(TableDecodeError::TooShort { len });
        }
        let h = HeaderReader(header);
        let magic = h.array::<4>(0);
        if magic != TABLE_MAGIC {
            return Err(TableDecodeError::BadMagic { found: magic });
        }
        let version = h.u16(OFF_VERSION);
        let Some(record_len) = record_len_of(version) else {
            return Err(TableDecodeError::UnsupportedVersion { found: version });
        };
        let header_len = h.u16(OFF_HEADER_LEN);
        if usize::from(header_len) != TABLE_HEADER_LEN {
            return Err(TableDecodeError::HeaderLength {
                found: header_len,
                version,
            });
        }
        let motors = h.u16(OFF_MOTOR_COUNT);
        if usize::from(motors) != TABLE_MOTORS {
            return Err(TableDecodeError::MotorCount { found: motors });
        }
        let stored_record_len = h.u32(OFF_RECORD_LEN);
        if u64::from(stored_record_len) != record_len as u64 {
            return Err(TableDecodeError::RecordLength {
                found: stored_record_len,
                expected: record_len as u32,
                version,
            });
        }
        let sample_count = h.u32(OFF_SAMPLE_COUNT);
        // In u64: u32::MAX records of 256 bytes overflow a 32-bit usize.
        let expected =
            (TABLE_HEADER_LEN + TABLE_CRC_LEN) as u64 + u64::from(sample_count) * record_len as u64;
        if expected != len as u64 {
            return Err(TableDecodeError::LengthMismatch {
                len,
                expected,
                sample_count,
            });
        }
        let Some((body, stored)) = bytes.split_last_chunk::<TABLE_CRC_LEN>() else {
            return Err(TableDecodeError::TooShort { len });
        };
        let stored = u32::from_le_bytes(*stored);
        let computed = crc32fast::hash(body);
        if stored != computed {
            return Err(TableDecodeError::Crc { stored, computed });
        }
        let code = h.u8(OFF_METHOD);
        let method =
            TableMethod::from_code(code).ok_or(TableDecodeError::UnknownMethod { code })?;
        let kind_byte = h.u8(OFF_KIND);
        let kind = if version == TABLE_FORMAT_VERSION {
            if kind_byte != 0 {
                return Err(TableDecodeError::Reserved { value: kind_byte });
            }
            TableKind::Cycle
        } else {
            TableKind::from_code(kind_byte)
                .ok_or(TableDecodeError::UnknownKind { code: kind_byte })?
        };
        let flags = h.u32(OFF_FLAGS);
        if flags != 0 {
            return Err(TableDecodeError::Flags { flags, version });
        }
        let header = TableHeader {
            method,
            model_hash: h.u64(OFF_MODEL_HASH),
            frequency_hz: h.f64(OFF_FREQUENCY),
            cycle_time_s: h.f64(OFF_CYCLE_TIME),
            sample_period_s: h.f64(OFF_SAMPLE_PERIOD),
            table_id: h.u64(OFF_TABLE_ID),
        };
        // The length matched, so `body` is the header and exactly `sample_count` whole records.
        let view = Self {
            header,
            version,
            kind,
            records: body.get(TABLE_HEADER_LEN..).unwrap_or_default(),
        };
        if version == TABLE_FORMAT_VERSION {
            validate(&view.header, view.records())?;
        } else {
            validate_v2(&view.header, kind, view.records(), view.path_records())?;
        }
        Ok(view)
    }

    /// The header.
    pub fn header(&self) -> &TableHeader {
        &self.header
    }

    /// The format version, [`TABLE_FORMAT_VERSION`] (1) or [`TABLE_FORMAT_VERSION_2`] (2).
    pub fn version(&self) -> u16 {
        self.version
    }

    /// The table's kind; [`TableKind::Cycle`] for every v1 table.
    pub fn kind(&self) -> TableKind {
        self.kind
    }

    /// `N`, the number of records.
    pub fn sample_count(&self) -> usize {
        self.records.len() / self.record_len()
    }

    /// The records, read from the bytes one by one.
    pub fn records(&self) -> impl ExactSizeIterator<Item = TableRecord> + 'a {
        self.records
            .chunks_exact(self.record_len())
            .map(parse_record)
    }

    /// The path records of a v2 table, one per record, read from the bytes one by one; none
    /// for a v1 table.
    pub fn path_records(&self) -> impl ExactSizeIterator<Item = PathRecord> + 'a {
        let bytes = if self.version == TABLE_FORMAT_VERSION_2 {
            self.records
        } else {
            &[]
        };
        bytes.chunks_exact(TABLE_RECORD_LEN_V2).map(parse_path)
    }

    fn record_len(&self) -> usize {
        record_len_of(self.version).unwrap_or(TABLE_RECORD_LEN)
    }
}

/// The 64 header bytes of a v1 table of `header` and `sample_count` records (at most
/// [`TABLE_MAX_SAMPLES`], which every valid table is; a larger count is stored saturated).
pub fn header_bytes(header: &TableHeader, sample_count: usize) -> [u8; TABLE_HEADER_LEN] {
    header_bytes_of(
        header,
        TABLE_FORMAT_VERSION,
        0,
        TABLE_RECORD_LEN,
        sample_count,
    )
}

/// The 64 header bytes of a v2 table of `header`, `kind` and `sample_count` records (saturated
/// as in [`header_bytes`]).
pub fn header_bytes_v2(
    header: &TableHeader,
    kind: TableKind,
    sample_count: usize,
) -> [u8; TABLE_HEADER_LEN] {
    let (version, record_len) = (TABLE_FORMAT_VERSION_2, TABLE_RECORD_LEN_V2);
    header_bytes_of(header, version, kind.code(), record_len, sample_count)
}

fn header_bytes_of(
    header: &TableHeader,
    version: u16,
    kind_code: u8,
    record_len: usize,
    sample_count: usize,
) -> [u8; TABLE_HEADER_LEN] {
    let h = header;
    let count = u32::try_from(sample_count.min(TABLE_MAX_SAMPLES)).unwrap_or(u32::MAX);
    let mut b = [0u8; TABLE_HEADER_LEN];
    let mut put = |off: usize, bytes: &[u8]| b[off..off + bytes.len()].copy_from_slice(bytes);
    put(0, &TABLE_MAGIC);
    put(OFF_VERSION, &version.to_le_bytes());
    put(OFF_HEADER_LEN, &(TABLE_HEADER_LEN as u16).to_le_bytes());
    put(OFF_MOTOR_COUNT, &(TABLE_MOTORS as u16).to_le_bytes());
    put(OFF_METHOD, &[h.method.code()]);
    put(OFF_KIND, &[kind_code]);
    put(OFF_FLAGS, &0u32.to_le_bytes());
    put(OFF_MODEL_HASH, &h.model_hash.to_le_bytes());
    put(OFF_FREQUENCY, &h.frequency_hz.to_le_bytes());
    put(OFF_CYCLE_TIME, &h.cycle_time_s.to_le_bytes());
    put(OFF_SAMPLE_PERIOD, &h.sample_period_s.to_le_bytes());
    put(OFF_SAMPLE_COUNT, &count.to_le_bytes());
    put(OFF_RECORD_LEN, &(record_len as u32).to_le_bytes());
    put(OFF_TABLE_ID, &h.table_id.to_le_bytes());
    b
}

/// v1 record layout: `t` at 0, then motor `j`'s `psi`, `psi_dot`, `tau_ff` at
/// `8 + 24 j + {0, 8, 16}`.
pub fn record_bytes(r: &TableRecord) -> [u8; TABLE_RECORD_LEN] {
    let mut b = [0u8; TABLE_RECORD_LEN];
    b[..8].copy_from_slice(&r.t_s.to_le_bytes());
    for j in 0..TABLE_MOTORS {
        let off = 8 + 24 * j;
        b[off..off + 8].copy_from_slice(&r.psi[j].to_le_bytes());
        b[off + 8..off + 16].copy_from_slice(&r.psi_dot[j].to_le_bytes());
        b[off + 16..off + 24].copy_from_slice(&r.tau_ff[j].to_le_bytes());
    }
    b
}

/// v2 record layout: the v1 record of `r` in bytes 0..104; `p`'s `s`, `s_dot`, `s_ddot` at
/// 104, 112, 120; motor `j`'s `dpsi_ds`, `a`, `b`, `c` at `128 + 32 j + {0, 8, 16, 24}`.
pub fn record_bytes_v2(r: &TableRecord, p: &PathRecord) -> [u8; TABLE_RECORD_LEN_V2] {
    let mut b = [0u8; TABLE_RECORD_LEN_V2];
    b[..TABLE_RECORD_LEN].copy_from_slice(&record_bytes(r));
    let mut put = |off: usize, v: f64| b[off..off + 8].copy_from_slice(&v.to_le_bytes());
    put(OFF_PATH_S, p.s);
    put(OFF_PATH_S + 8, p.s_dot);
    put(OFF_PATH_S + 16, p.s_ddot);
    for j in 0..TABLE_MOTORS {
        let off = OFF_PATH_MOTORS + 32 * j;
        put(off, p.dpsi_ds[j]);
        put(off + 8, p.a[j]);
        put(off + 16, p.b[j]);
        put(off + 24, p.c[j]);
    }
    b
}

/// The f64 at `off` of `chunk`; past its end (which `chunks_exact` never yields) 0 rather than a
/// panic.
fn f64_at(chunk: &[u8], off: usize) -> f64 {
    chunk
        .get(off..)
        .and_then(<[u8]>::first_chunk::<8>)
        .map_or(0.0, |b| f64::from_le_bytes(*b))
}

/// The inverse of [`record_bytes`], also the first part of a v2 record.
fn parse_record(chunk: &[u8]) -> TableRecord {
    let f = |off| f64_at(chunk, off);
    TableRecord {
        t_s: f(0),
        psi: core::array::from_fn(|j| f(8 + 24 * j)),
        psi_dot: core::array::from_fn(|j| f(16 + 24 * j)),
        tau_ff: core::array::from_fn(|j| f(24 + 24 * j)),
    }
}

/// The path part of [`record_bytes_v2`].
fn parse_path(chunk: &[u8]) -> PathRecord {
    let f = |off| f64_at(chunk, off);
    let motor = |field: usize| core::array::from_fn(|j| f(OFF_PATH_MOTORS + 32 * j + 8 * field));
    PathRecord {
        s: f(OFF_PATH_S),
        s_dot: f(OFF_PATH_S + 8),
        s_ddot: f(OFF_PATH_S + 16),
        dpsi_ds: motor(0),
        a: motor(1),
        b: motor(2),
        c: motor(3),
    }
}

/// Little-endian fields of a whole header at the constant offsets above, all in bounds.
struct HeaderReader<'a>(&'a [u8; TABLE_HEADER_LEN]);

impl HeaderReader<'_> {
    fn array<const N: usize>(&self, off: usize) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(src) = self.0.get(off..off + N) {
            out.copy_from_slice(src);
        }
        out
    }
    fn u8(&self, off: usize) -> u8 {
        self.array::<1>(off)[0]
    }
    fn u16(&self, off: usize) -> u16 {
        u16::from_le_bytes(self.array(off))
    }
    fn u32(&self, off: usize) -> u32 {
        u32::from_le_bytes(self.array(off))
    }
    fn u64(&self, off: usize) -> u64 {
        u64::from_le_bytes(self.array(off))
    }
    fn f64(&self, off: usize) -> f64 {
        f64::from_le_bytes(self.array(off))
    }
}
