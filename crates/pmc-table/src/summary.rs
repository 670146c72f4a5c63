//! What `pmc table inspect` prints: the header and, per motor, the ranges the executor will
//! check against the drive limits of rt-config/cell.toml.

use std::fmt;

use pmc_proto::table::{TABLE_MOTORS, TableKind, TableMethod, motor_name};

use crate::lookup::LookupTable;

/// The extremes of one motor over a table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorSummary {
    /// Least motor angle (rad).
    pub psi_min: f64,
    /// Greatest motor angle (rad).
    pub psi_max: f64,
    /// Greatest `|psi_dot|` (rad/s).
    pub psi_dot_max_abs: f64,
    /// Greatest `|tau_ff|` (N m).
    pub tau_ff_max_abs: f64,
}

/// A validated table in a few numbers; its [`fmt::Display`] is the readable multi-line form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableSummary {
    /// How the timing was chosen.
    pub method: TableMethod,
    /// A cycle or a one-shot motion.
    pub kind: TableKind,
    /// The format version the table encodes to (1, or 2 with path data).
    pub format_version: u16,
    /// Bytes of the encoded table.
    pub encoded_len: usize,
    /// Cycle frequency (Hz).
    pub frequency_hz: f64,
    /// Cycle time (s).
    pub cycle_time_s: f64,
    /// Time between samples (s).
    pub sample_period_s: f64,
    /// Number of samples.
    pub sample_count: usize,
    /// Hash of the robot model the table was planned for.
    pub model_hash: u64,
    /// The table's identifier.
    pub table_id: u64,
    /// The CRC-32 of the encoded table.
    pub crc: u32,
    /// Per motor, order of [`pmc_proto::MOTOR_NAMES`].
    pub motors: [MotorSummary; TABLE_MOTORS],
}

impl TableSummary {
    /// The summary of `table`.
    pub fn of(table: &LookupTable) -> Self {
        let h = table.header();
        let motors = std::array::from_fn(|j| {
            let start = MotorSummary {
                psi_min: f64::INFINITY,
                psi_max: f64::NEG_INFINITY,
                psi_dot_max_abs: 0.0,
                tau_ff_max_abs: 0.0,
            };
            table.records().iter().fold(start, |m, r| MotorSummary {
                psi_min: m.psi_min.min(r.psi[j]),
                psi_max: m.psi_max.max(r.psi[j]),
                psi_dot_max_abs: m.psi_dot_max_abs.max(r.psi_dot[j].abs()),
                tau_ff_max_abs: m.tau_ff_max_abs.max(r.tau_ff[j].abs()),
            })
        });
        Self {
            method: h.method,
            kind: table.kind(),
            format_version: table.format_version(),
            encoded_len: table.encoded_len(),
            frequency_hz: h.frequency_hz,
            cycle_time_s: h.cycle_time_s,
            sample_period_s: h.sample_period_s,
            sample_count: table.sample_count(),
            model_hash: h.model_hash,
            table_id: h.table_id,
            crc: table.crc(),
            motors,
        }
    }
}

impl LookupTable {
    /// [`TableSummary::of`] this table.
    pub fn summary(&self) -> TableSummary {
        TableSummary::of(self)
    }
}

impl fmt::Display for TableSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "method         {}", self.method)?;
        // Only a motion says so: a cycle's summary reads as it did before format v2.
        if self.kind == TableKind::Motion {
            writeln!(
                f,
                "kind           motion, played once (cycle time = its duration)"
            )?;
        }
        writeln!(f, "frequency      {} Hz", self.frequency_hz)?;
        writeln!(f, "cycle time     {:.9} s", self.cycle_time_s)?;
        writeln!(
            f,
            "sample period  {:.6} ms, {} samples",
            self.sample_period_s * 1e3,
            self.sample_count
        )?;
        writeln!(f, "model hash     {:#018x}", self.model_hash)?;
        writeln!(f, "table id       {:#018x}", self.table_id)?;
        writeln!(f, "CRC-32         {:#010x}", self.crc)?;
        writeln!(
            f,
            "motor    psi min (rad)  psi max (rad)  max |psi_dot| (rad/s)  max |tau_ff| (N m)"
        )?;
        for (j, m) in self.motors.iter().enumerate() {
            writeln!(
                f,
                "{:<8} {:>13.6}  {:>13.6}  {:>21.6}  {:>18.6}",
                motor_name(j),
                m.psi_min,
                m.psi_max,
                m.psi_dot_max_abs,
                m.tau_ff_max_abs
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use pmc_proto::table::TableKind;

    use crate::lookup::tests::{synthetic, synthetic_motion, synthetic_v2};

    #[test]
    fn summary_gives_the_extremes_and_reads_well() {
        let table = synthetic(40, 0.5);
        let s = table.summary();
        assert_eq!(s.sample_count, 40);
        assert_eq!(s.crc, table.crc());
        // synthetic(): motor j has psi = (j + 1) sin(w t), w = 4 pi, sampled at 40 points.
        for (j, m) in s.motors.iter().enumerate() {
            let a = j as f64 + 1.0;
            assert!((m.psi_max - a).abs() < 1e-12 && (m.psi_min + a).abs() < 1e-12);
            assert!((m.psi_dot_max_abs - a * 4.0 * std::f64::consts::PI).abs() < 1e-12);
            assert!((m.tau_ff_max_abs - 0.1 * a).abs() < 1e-12);
        }
        let text = s.to_string();
        assert!(
            text.starts_with("method         heuristic\nfrequency      2 Hz\n"),
            "{text}"
        );
        assert!(
            text.contains("sample period  12.500000 ms, 40 samples\n"),
            "{text}"
        );
        assert!(
            text.contains("model hash     0x0123456789abcdef\n"),
            "{text}"
        );
        assert!(text.contains("\npsi_2R "), "{text}");
        assert_eq!(text.lines().count(), 12);
    }

    #[test]
    fn summary_gives_kind_version_and_length() {
        let s = synthetic(40, 0.5).summary();
        assert_eq!(
            (s.kind, s.format_version, s.encoded_len),
            (TableKind::Cycle, 1, 4228)
        );
        let s = synthetic_v2(40, 0.5).summary();
        assert_eq!(
            (s.kind, s.format_version, s.encoded_len),
            (TableKind::Cycle, 2, 10308)
        );
        // A cycle reads as before; a motion says what it is.
        assert_eq!(s.to_string().lines().count(), 12);
        assert!(!s.to_string().contains("kind"));
        let s = synthetic_motion(41, 2.0).summary();
        assert_eq!((s.kind, s.format_version), (TableKind::Motion, 2));
        let text = s.to_string();
        assert!(
            text.starts_with("method         none\nkind           motion, played once"),
            "{text}"
        );
        assert_eq!(text.lines().count(), 13);
    }
}
