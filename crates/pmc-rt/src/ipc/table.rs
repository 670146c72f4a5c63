//! The payloads of the table hand-off (`pmc/<cell>/table`) and the executor's reasons for
//! refusing a table. Pure code: no port, no clock.
//!
//! A request is the exact bytes of a `.pmct` file (a `[u8]` slice, so the executor re-runs
//! [`crate::table::decode`], CRC included) behind a [`TableRequestHeader`]; the answer is one
//! [`TableReply`]. Both are `#[repr(C)]`, contain only integers and byte arrays (every bit pattern
//! is a valid value, so nothing a peer writes into shared memory can be undefined behaviour to
//! read), and carry [`TABLE_IPC_SCHEMA_VERSION`]. Their iceoryx2 type names are fixed
//! (`pmc::TableRequestHeader`, `pmc::TableReply`), not the Rust paths, so moving the code does
//! not change what is on the wire.

use std::fmt;

use iceoryx2::prelude::ZeroCopySend;

use crate::table::{TableCellError, TableDecodeError};
use pmc_proto::table::MotorLabel;

/// Version of the layouts of [`TableRequestHeader`] and [`TableReply`]; bump on any change.
/// Each side refuses another version.
pub const TABLE_IPC_SCHEMA_VERSION: u32 = 1;

/// Bytes of [`TableReply::reason`].
pub const TABLE_REASON_LEN: usize = 200;

/// The request's user header, in front of the `.pmct` bytes. 16 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("pmc::TableRequestHeader")]
pub struct TableRequestHeader {
    /// [`TABLE_IPC_SCHEMA_VERSION`] of the sender.
    pub schema_version: u32,
    /// Process id of the sender, for the executor's log.
    pub sender_pid: u32,
    /// Chosen by the sender, echoed in [`TableReply::request_id`].
    pub request_id: u64,
}

/// The executor's answer to one table. 224 bytes, no implicit padding.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("pmc::TableReply")]
pub struct TableReply {
    /// [`TABLE_IPC_SCHEMA_VERSION`] of the executor.
    pub schema_version: u32,
    /// 1: accepted; 0: rejected. A `u8`, not a `bool`: a byte in shared memory written by
    /// another process must have no invalid values. Read it with [`TableReply::is_accepted`].
    pub accepted: u8,
    /// Zero.
    pub reserved: u8,
    /// [`TableRejectCode`] as `u16`; 0 when accepted.
    pub reason_code: u16,
    /// The request's [`TableRequestHeader::request_id`].
    pub request_id: u64,
    /// The table's id (header field), 0 when the bytes did not decode.
    pub table_id: u64,
    /// Why it was rejected: UTF-8, NUL padded; empty when accepted. Read it with
    /// [`TableReply::reason_text`].
    pub reason: [u8; TABLE_REASON_LEN],
}

/// Stable numbers of [`TableRejectReason`]'s variants, sent as [`TableReply::reason_code`].
/// Codes are never reused.
#[repr(u16)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TableRejectCode {
    /// The bytes are not a valid `.pmct` table (CRC, version, motor count, ...).
    Decode = 1,
    /// The request's schema version is not this executor's.
    SchemaVersion = 2,
    /// The table was planned for another robot model.
    ModelHash = 3,
    /// A motor angle leaves the position limits.
    Position = 4,
    /// A motor speed exceeds the speed limit.
    Speed = 5,
    /// A feed-forward torque exceeds the peak torque.
    Torque = 6,
    /// The table does not start at the motors' current pose.
    StartPose = 7,
    /// The executor cannot switch tables now.
    Busy = 8,
}

impl TableRejectCode {
    /// Every code, in numeric order.
    pub const ALL: [Self; 8] = [
        Self::Decode,
        Self::SchemaVersion,
        Self::ModelHash,
        Self::Position,
        Self::Speed,
        Self::Torque,
        Self::StartPose,
        Self::Busy,
    ];

    /// The code of a [`TableReply::reason_code`]; `None` for 0 or an unknown number.
    pub fn from_u16(code: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|c| *c as u16 == code)
    }
}

/// Why the executor refuses a table. `Copy`, no `String`: the executor's non-real-time thread
/// makes it and [`TableReply::rejected`] formats it into the reply without allocating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TableRejectReason {
    /// The bytes failed [`crate::table::decode`].
    Decode(TableDecodeError),
    /// The request header's schema version is not [`TABLE_IPC_SCHEMA_VERSION`].
    SchemaVersion {
        /// The version received.
        found: u32,
    },
    /// The table does not fit the cell: another robot model, or a limit passed
    /// ([`validate_for_cell`](crate::table::validate_for_cell)).
    Cell(TableCellError),
    /// The table's first sample is not the motors' current pose (for the executor's switch).
    StartPose {
        /// Motor index.
        motor: usize,
        /// `psi` of the table's sample 0 (rad).
        table_rad: f64,
        /// The motor's current angle (rad).
        current_rad: f64,
    },
    /// The executor cannot switch now (not at rest, or a switch is pending).
    Busy,
}

impl TableRejectReason {
    /// The stable code sent with the reason.
    pub fn code(&self) -> TableRejectCode {
        match self {
            Self::Decode(_) => TableRejectCode::Decode,
            Self::SchemaVersion { .. } => TableRejectCode::SchemaVersion,
            Self::Cell(TableCellError::ModelHash { .. }) => TableRejectCode::ModelHash,
            Self::Cell(TableCellError::Position { .. }) => TableRejectCode::Position,
            Self::Cell(TableCellError::Speed { .. }) => TableRejectCode::Speed,
            Self::Cell(TableCellError::Torque { .. }) => TableRejectCode::Torque,
            Self::StartPose { .. } => TableRejectCode::StartPose,
            Self::Busy => TableRejectCode::Busy,
        }
    }
}

impl fmt::Display for TableRejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Decode(e) => write!(f, "{e}"),
            Self::SchemaVersion { found } => write!(
                f,
                "request schema version = {found}, but the executor speaks version \
                 {TABLE_IPC_SCHEMA_VERSION}"
            ),
            Self::Cell(e) => write!(f, "{e}"),
            Self::StartPose {
                motor,
                table_rad,
                current_rad,
            } => write!(
                f,
                "{}: the table starts at psi = {table_rad:.6} rad but the motor is at \
                 {current_rad:.6} rad; tables switch only where they start at the current pose",
                MotorLabel(motor)
            ),
            Self::Busy => f.write_str(
                "the executor cannot switch tables now (not at rest, or a switch is pending); \
                 try again",
            ),
        }
    }
}

/// A `fmt::Write` into a fixed buffer that keeps whole UTF-8 characters and drops what does
/// not fit, so a reason is formatted into [`TableReply::reason`] without allocating.
struct FixedWriter<'a> {
    buf: &'a mut [u8],
    len: usize,
    truncated: bool,
}

impl fmt::Write for FixedWriter<'_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            let mut utf8 = [0; 4];
            let bytes = c.encode_utf8(&mut utf8).as_bytes();
            match self.buf.get_mut(self.len..self.len + bytes.len()) {
                Some(dst) => {
                    dst.copy_from_slice(bytes);
                    self.len += bytes.len();
                }
                None => {
                    self.truncated = true;
                    // Stop formatting; `write_fixed` marks the cut.
                    return Err(fmt::Error);
                }
            }
        }
        Ok(())
    }
}

/// Formats `text` into `buf` (zeroed first), NUL padded; cut at a character boundary and
/// ending in `...` when it does not fit. No allocation. `buf` holds at least 3 bytes.
pub(super) fn write_fixed(buf: &mut [u8], text: &dyn fmt::Display) {
    use fmt::Write as _;
    buf.fill(0);
    let mut w = FixedWriter {
        buf,
        len: 0,
        truncated: false,
    };
    let _ = write!(w, "{text}");
    if w.truncated {
        // Back off to a character boundary that leaves room for the mark.
        let mut end = w.len.min(w.buf.len() - 3);
        while end > 0 && (w.buf[end] & 0xC0) == 0x80 {
            end -= 1;
        }
        w.buf[end..end + 3].copy_from_slice(b"...");
        w.buf[end + 3..].fill(0);
    }
}

/// The text in `buf` up to the first NUL; only its valid UTF-8 prefix if a peer wrote invalid
/// bytes.
pub(super) fn fixed_text(buf: &[u8]) -> &str {
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let bytes = &buf[..end];
    match std::str::from_utf8(bytes) {
        Ok(s) => s,
        Err(e) => std::str::from_utf8(&bytes[..e.valid_up_to()]).unwrap_or(""),
    }
}

impl TableReply {
    /// The reply accepting table `table_id` of request `request_id`.
    pub fn accepted(request_id: u64, table_id: u64) -> Self {
        Self {
            schema_version: TABLE_IPC_SCHEMA_VERSION,
            accepted: 1,
            reserved: 0,
            reason_code: 0,
            request_id,
            table_id,
            reason: [0; TABLE_REASON_LEN],
        }
    }

    /// The reply rejecting the table for `reason`, its text in [`TableReply::reason`] (cut at a
    /// character boundary, ending in `...`, when longer than [`TABLE_REASON_LEN`] bytes).
    pub fn rejected(request_id: u64, table_id: u64, reason: &TableRejectReason) -> Self {
        let mut reply = Self {
            accepted: 0,
            reason_code: reason.code() as u16,
            ..Self::accepted(request_id, table_id)
        };
        write_fixed(&mut reply.reason, reason);
        reply
    }

    /// Whether the executor accepted the table (`accepted == 1`; any other byte is a refusal).
    pub fn is_accepted(&self) -> bool {
        self.accepted == 1
    }

    /// The reason's code, `None` when accepted or unknown to this build.
    pub fn reject_code(&self) -> Option<TableRejectCode> {
        TableRejectCode::from_u16(self.reason_code)
    }

    /// The reason text up to the first NUL; only its valid UTF-8 prefix if a peer sent
    /// invalid bytes.
    pub fn reason_text(&self) -> &str {
        fixed_text(&self.reason)
    }
}

impl fmt::Debug for TableReply {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TableReply")
            .field("schema_version", &self.schema_version)
            .field("accepted", &self.accepted)
            .field("reason_code", &self.reason_code)
            .field("request_id", &format_args!("{:#x}", self.request_id))
            .field("table_id", &format_args!("{:#x}", self.table_id))
            .field("reason", &self.reason_text())
            .finish()
    }
}

// The layouts docs/ipc.md documents, without implicit padding.
const _: () = assert!(std::mem::size_of::<TableRequestHeader>() == 16);
const _: () = assert!(std::mem::size_of::<TableReply>() == 24 + TABLE_REASON_LEN);
const _: () = assert!(std::mem::align_of::<TableReply>() == 8);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::LimitSide;

    #[test]
    fn accepted_reply() {
        let r = TableReply::accepted(7, 0xabc);
        assert!(r.is_accepted());
        assert_eq!(r.reason_text(), "");
        assert_eq!(r.reject_code(), None);
        assert_eq!((r.request_id, r.table_id), (7, 0xabc));
        assert_eq!(r.schema_version, TABLE_IPC_SCHEMA_VERSION);
    }

    #[test]
    fn rejected_reply_carries_code_and_text() {
        let reason = TableRejectReason::Cell(TableCellError::Torque {
            sample: 17,
            motor: 2,
            value_nm: -4.25,
            limit_nm: 3.8,
        });
        let r = TableReply::rejected(9, 5, &reason);
        assert!(!r.is_accepted());
        assert_eq!(r.reject_code(), Some(TableRejectCode::Torque));
        assert_eq!(
            r.reason_text(),
            "sample 17, motor 2 (psi_2L): tau_ff = -4.2500 N m exceeds the peak torque 3.8 N m \
             (drives.peak-torque-nm)"
        );
        // Any byte but 1 is a refusal.
        let odd = TableReply { accepted: 2, ..r };
        assert!(!odd.is_accepted());
    }

    #[test]
    fn long_reason_is_cut_at_a_character_boundary() {
        // f64 Display prints every digit: a limit of 1e300 makes a reason of 400 bytes.
        let reason = TableRejectReason::Cell(TableCellError::Torque {
            sample: 1,
            motor: 0,
            value_nm: 2e300,
            limit_nm: 1e300,
        });
        let r = TableReply::rejected(1, 0, &reason);
        let text = r.reason_text();
        assert!(
            text.ends_with("...") && text.len() == TABLE_REASON_LEN,
            "{text}"
        );
        assert!(
            reason
                .to_string()
                .starts_with(&text[..TABLE_REASON_LEN - 3])
        );
        // A cut inside a multi-byte character backs off to its start.
        let mut buf = [0u8; 5];
        let mut w = FixedWriter {
            buf: &mut buf,
            len: 0,
            truncated: false,
        };
        assert!(fmt::Write::write_str(&mut w, "abéé").is_err());
        assert!(w.truncated);
        assert_eq!(&buf[..4], "abé".as_bytes());
        assert_eq!(buf[4], 0);
    }

    #[test]
    fn every_reason_fits_and_codes_round_trip() {
        let reasons = [
            TableRejectReason::Decode(TableDecodeError::Crc {
                stored: 1,
                computed: 2,
            }),
            TableRejectReason::SchemaVersion { found: 9 },
            TableRejectReason::Cell(TableCellError::ModelHash {
                table: u64::MAX,
                executor: 1,
            }),
            TableRejectReason::Cell(TableCellError::Position {
                sample: 999_999,
                motor: 3,
                value_rad: -1.0e9,
                limit_rad: -35.0,
                side: LimitSide::Min,
                margin_rad: 1.5e-3,
            }),
            TableRejectReason::Cell(TableCellError::Speed {
                sample: 999_999,
                motor: 0,
                value_rad_s: 1.0e9,
                limit_rad_s: 628.3,
                between_samples: true,
            }),
            TableRejectReason::Cell(TableCellError::Torque {
                sample: 999_999,
                motor: 1,
                value_nm: -1.0e9,
                limit_nm: 3.8,
            }),
            TableRejectReason::StartPose {
                motor: 1,
                table_rad: -1.0e9,
                current_rad: 1.0e9,
            },
            TableRejectReason::Busy,
        ];
        for reason in &reasons {
            let text = reason.to_string();
            assert!(
                text.len() <= TABLE_REASON_LEN,
                "{} bytes: {text}",
                text.len()
            );
            let r = TableReply::rejected(1, 2, reason);
            assert_eq!(r.reason_text(), text);
            assert_eq!(r.reject_code(), Some(reason.code()));
        }
        for code in TableRejectCode::ALL {
            assert_eq!(TableRejectCode::from_u16(code as u16), Some(code));
        }
        assert_eq!(TableRejectCode::from_u16(0), None);
        assert_eq!(TableRejectCode::from_u16(999), None);
    }

    #[test]
    fn reason_text_survives_invalid_bytes() {
        let mut r = TableReply::accepted(0, 0);
        r.reason[..4].copy_from_slice(b"ab\xffc");
        assert_eq!(r.reason_text(), "ab");
        r.reason = [b'x'; TABLE_REASON_LEN];
        assert_eq!(r.reason_text().len(), TABLE_REASON_LEN);
    }
}
