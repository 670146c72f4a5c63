//! The `.pmct` lookup table in memory and on disk (docs/table-format.md).
//!
//! A [`LookupTable`] is one cycle of a plan sampled uniformly at `T / N`, or a one-shot motion
//! from rest to rest ([`TableKind`]): per sample the motor angles, speeds and feed-forward
//! torques the executor streams to the drives, and in format v2 the path data
//! ([`PathRecord`]) that lets it re-time the table live with the exact feed-forward. The
//! executor reads it with [`LookupTable::setpoint_at`], which interpolates (cubic Hermite on
//! `psi, psi_dot`, linear on `tau_ff`) and wraps a cycle periodically (a motion holds its last
//! sample), so the table's grid need not divide the cycle by the executor's period.
//!
//! Data flows plan -> pmc-model's `table_from_plan` -> [`encode`] -> bytes -> [`decode`] ->
//! [`LookupTable`]. The byte layout, the rules and the interpolation are pmc-proto's `table`
//! (no allocation), re-exported here; this crate owns the records in memory. Everything is pure
//! code on values and slices except `file.rs`, the thin adapter that puts bytes on disk
//! ([`write_file`], atomically) and takes them off ([`read_file`]).

#![forbid(unsafe_code)]

mod cell_check;
mod codec;
mod file;
mod lookup;
mod summary;

pub use cell_check::{LimitSide, TableCellError, validate_for_cell};
pub use codec::{decode, encode};
pub use file::{TableReadError, TableWriteError, read_file, write_file};
pub use lookup::LookupTable;
pub use pmc_proto::table::{
    MOTION_REST_TOLERANCE, PathRecord, PathTerms, Setpoint, TABLE_CRC_LEN, TABLE_FORMAT_VERSION,
    TABLE_FORMAT_VERSION_2, TABLE_HEADER_LEN, TABLE_MAGIC, TABLE_MAX_SAMPLES, TABLE_MOTORS,
    TABLE_RECORD_LEN, TABLE_RECORD_LEN_V2, TABLE_VALUE_LIMIT, TableDecodeError, TableHeader,
    TableKind, TableMethod, TableRecord, TableValidateError, encoded_table_len,
    encoded_table_len_v2,
};
pub use summary::{MotorSummary, TableSummary};
