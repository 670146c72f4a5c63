//! The `.pmct` lookup table as bytes and as values: `format`'s header, records, rules and
//! interpolation, and `codec`'s byte layout (docs/table-format.md), versions 1 and 2. No
//! allocation: storage of a whole table in memory is pmc-table's `LookupTable`.

#![forbid(unsafe_code)]

mod codec;
mod format;

pub use codec::{
    TABLE_CRC_LEN, TABLE_FORMAT_VERSION, TABLE_FORMAT_VERSION_2, TABLE_HEADER_LEN, TABLE_MAGIC,
    TABLE_RECORD_LEN, TABLE_RECORD_LEN_V2, TableDecodeError, TableView, encoded_table_len,
    encoded_table_len_v2, header_bytes, header_bytes_v2, record_bytes, record_bytes_v2,
};
pub use format::{
    CONSISTENCY_TOLERANCE, MIN_SAMPLES, MOTION_REST_TOLERANCE, MotorLabel, PathRecord, PathTerms,
    Setpoint, TABLE_MAX_SAMPLES, TABLE_MOTORS, TABLE_VALUE_LIMIT, TableHeader, TableKind,
    TableMethod, TableRecord, TableValidateError, command_at, command_at_kind, motor_name,
    path_terms_at, setpoint_at, setpoint_at_kind, validate, validate_v2, within,
};
