//! The `.pmct` lookup table as bytes and as values: `format`'s header, records, rules and
//! interpolation, and `codec`'s byte layout (docs/table-format.md). No allocation: storage of
//! a whole table in memory is pmc-table's `LookupTable`.

#![forbid(unsafe_code)]

mod codec;
mod format;

pub use codec::{
    TABLE_CRC_LEN, TABLE_FORMAT_VERSION, TABLE_HEADER_LEN, TABLE_MAGIC, TABLE_RECORD_LEN,
    TableDecodeError, TableView, encoded_table_len, header_bytes, record_bytes,
};
pub use format::{
    CONSISTENCY_TOLERANCE, MIN_SAMPLES, MotorLabel, Setpoint, TABLE_MAX_SAMPLES, TABLE_MOTORS,
    TABLE_VALUE_LIMIT, TableHeader, TableMethod, TableRecord, TableValidateError, command_at,
    motor_name, setpoint_at, validate, within,
};
