//! The checks of a table against a cell (issue 4, item 2), which `pmc publish` and the executor
//! both run: model hash, motor count, position, speed and peak torque limits of
//! rt-config/cell.toml. Pure code.
//!
//! The executor sends what [`LookupTable::setpoint_at`] interpolates, not only the samples, so
//! the limits are checked on the interpolant:
//!
//! - `psi` (cubic Hermite) may leave the range of two samples by at most
//!   `(4/27) h (|psi_dot_k| + |psi_dot_k+1|)` (docs/table-format.md): each interval's range,
//!   widened by that bound, must lie within the position limits. Conservative by construction.
//! - `psi_dot` is the spline's derivative, a quadratic in `u` on each interval: its greatest
//!   magnitude is at an end or at the vertex, computed exactly.
//! - `tau_ff` is linear between samples, so the samples decide.
//!
//! A cycle's last sample pairs with its first (the executor wraps); a motion's last sample
//! pairs with nothing (the executor holds it), so it is checked on its own value only.
//!
//! The CRC and the format (motor count included) are [`crate::decode`]'s; that the table's four
//! motors are the cell's four drives is fixed at compile time (`TABLE_MOTORS == CELL_DRIVES`).

use core::fmt;

use pmc_config::{CELL_DRIVES, CellConfig};
use pmc_proto::table::{MotorLabel, TABLE_MOTORS, TableKind, TableRecord};

use crate::LookupTable;

/// Which end of a position limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitSide {
    /// `position-limit-rad[0]`.
    Min,
    /// `position-limit-rad[1]`.
    Max,
}

/// Why a table does not fit a cell: another robot model, or a limit of rt-config/cell.toml
/// passed. `Copy`, no `String`: the executor formats it into its reply without allocating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TableCellError {
    /// The table's model hash is not the executor's robot model.
    ModelHash {
        /// Hash in the table.
        table: u64,
        /// Hash of the executor's model.
        executor: u64,
    },
    /// Between samples `sample` and `sample + 1` (a cycle's last pairs with 0) the motor angle
    /// may pass a position limit.
    Position {
        /// Index of the sample.
        sample: usize,
        /// Motor index, order of [`MOTOR_NAMES`].
        motor: usize,
        /// The extreme angle the interpolation may reach (rad): the sample's own value when
        /// `margin_rad` is 0.
        value_rad: f64,
        /// The limit passed (rad).
        limit_rad: f64,
        /// Which limit.
        side: LimitSide,
        /// The cubic Hermite overshoot bound included in `value_rad`,
        /// `(4/27) h (|psi_dot_k| + |psi_dot_k+1|)` (rad); 0 when the sample itself is outside.
        margin_rad: f64,
    },
    /// The motor speed, at the sample or at its extremum before the next, exceeds the limit.
    Speed {
        /// Index of the sample.
        sample: usize,
        /// Motor index.
        motor: usize,
        /// The greatest `|psi_dot|` (rad/s) on the interval.
        value_rad_s: f64,
        /// `speed-limit-rad-s` (rad/s).
        limit_rad_s: f64,
        /// Whether the greatest value lies between the samples rather than at sample `sample`.
        between_samples: bool,
    },
    /// A sample's feed-forward torque exceeds the peak torque (linear interpolation never
    /// leaves the samples' range, so the samples decide).
    Torque {
        /// Index of the sample.
        sample: usize,
        /// Motor index.
        motor: usize,
        /// `tau_ff` (N m).
        value_nm: f64,
        /// `peak-torque-nm` (N m).
        limit_nm: f64,
    },
}

impl fmt::Display for TableCellError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::ModelHash { table, executor } => write!(
                f,
                "model hash = {table:#018x}: planned for another robot model than the \
                 executor's {executor:#018x}"
            ),
            Self::Position {
                sample,
                motor,
                value_rad,
                limit_rad,
                side,
                margin_rad,
            } => {
                let (word, cmp) = match side {
                    LimitSide::Min => ("min", "below"),
                    LimitSide::Max => ("max", "above"),
                };
                write!(f, "sample {sample}, {}: psi ", MotorLabel(motor))?;
                if margin_rad > 0.0 {
                    write!(
                        f,
                        "may reach {value_rad:.6} rad before the next sample (Hermite margin \
                         {margin_rad:.3e} rad), "
                    )?;
                } else {
                    write!(f, "= {value_rad:.6} rad is ")?;
                }
                write!(
                    f,
                    "{cmp} the position limit {word} {limit_rad} rad (drives.position-limit-rad)"
                )
            }
            Self::Speed {
                sample,
                motor,
                value_rad_s,
                limit_rad_s,
                between_samples,
            } => {
                let at = if between_samples {
                    " before the next sample"
                } else {
                    ""
                };
                write!(
                    f,
                    "sample {sample}, {}: |psi_dot| = {value_rad_s:.3} rad/s{at} exceeds the \
                     speed limit {limit_rad_s} rad/s (drives.speed-limit-rad-s)",
                    MotorLabel(motor)
                )
            }
            Self::Torque {
                sample,
                motor,
                value_nm,
                limit_nm,
            } => write!(
                f,
                "sample {sample}, {}: tau_ff = {value_nm:.4} N m exceeds the peak torque \
                 {limit_nm} N m (drives.peak-torque-nm)",
                MotorLabel(motor)
            ),
        }
    }
}

const _: () = assert!(TABLE_MOTORS == CELL_DRIVES);

/// Checks `table` against `cell` and the executor's robot model hash `model_hash`, in the
/// order model hash, position, speed, torque; the first failure names the sample, the motor,
/// the value and the limit.
pub fn validate_for_cell(
    table: &LookupTable,
    cell: &CellConfig,
    model_hash: u64,
) -> Result<(), TableCellError> {
    let table_hash = table.header().model_hash;
    if table_hash != model_hash {
        return Err(TableCellError::ModelHash {
            table: table_hash,
            executor: model_hash,
        });
    }
    let h = table.header().sample_period_s;
    let (records, kind) = (table.records(), table.kind());
    check_positions(records, kind, h, cell)?;
    check_speeds(records, kind, h, cell)?;
    check_torques(records, cell)
}

/// The intervals the executor interpolates on: `(k, sample k, sample k + 1)`. A cycle's last
/// sample is paired with the first; a motion's with nothing (`None`): the executor holds it.
fn intervals(
    records: &[TableRecord],
    kind: TableKind,
) -> impl Iterator<Item = (usize, &TableRecord, Option<&TableRecord>)> {
    let n = records.len();
    records.iter().enumerate().map(move |(k, r0)| {
        let next = match kind {
            TableKind::Cycle => records.get((k + 1) % n),
            TableKind::Motion => records.get(k + 1),
        };
        (k, r0, next)
    })
}

fn check_positions(
    records: &[TableRecord],
    kind: TableKind,
    h: f64,
    cell: &CellConfig,
) -> Result<(), TableCellError> {
    for (k, r0, r1) in intervals(records, kind) {
        for (j, drive) in cell.drives.iter().enumerate() {
            let [lo, hi] = drive.position_limit_rad;
            let p0 = r0.psi[j];
            let reject = |value_rad, limit_rad, side, margin_rad| TableCellError::Position {
                sample: k,
                motor: j,
                value_rad,
                limit_rad,
                side,
                margin_rad,
            };
            // The sample itself first, so its own value is reported without a margin.
            if p0 < lo {
                return Err(reject(p0, lo, LimitSide::Min, 0.0));
            }
            if p0 > hi {
                return Err(reject(p0, hi, LimitSide::Max, 0.0));
            }
            let Some(r1) = r1 else {
                continue;
            };
            let p1 = r1.psi[j];
            let margin = 4.0 / 27.0 * h * (r0.psi_dot[j].abs() + r1.psi_dot[j].abs());
            let low = p0.min(p1) - margin;
            let high = p0.max(p1) + margin;
            if low < lo {
                return Err(reject(low, lo, LimitSide::Min, margin));
            }
            if high > hi {
                return Err(reject(high, hi, LimitSide::Max, margin));
            }
        }
    }
    Ok(())
}

/// The greatest `|psi_dot(u)|` for `u` in [0, 1] on one interval and whether it is inside.
///
/// `psi_dot(u) = 6 (u^2 - u) (p0 - p1) / h + (3u^2 - 4u + 1) m0 + (3u^2 - 2u) m1`, as
/// [`LookupTable::setpoint_at`] evaluates it, is `a u^2 + b u + c` with
/// `a = 6 d + 3 m0 + 3 m1`, `b = -6 d - 4 m0 - 2 m1`, `c = m0`, `d = (p0 - p1) / h`.
fn peak_speed(p0: f64, p1: f64, m0: f64, m1: f64, h: f64) -> (f64, bool) {
    let ends = m0.abs().max(m1.abs());
    let d = (p0 - p1) / h;
    let a = 6.0 * d + 3.0 * (m0 + m1);
    let b = -6.0 * d - 4.0 * m0 - 2.0 * m1;
    if a != 0.0 {
        let u = -b / (2.0 * a);
        if u > 0.0 && u < 1.0 {
            let vertex = ((a * u + b) * u + m0).abs();
            if vertex > ends {
                return (vertex, true);
            }
        }
    }
    (ends, false)
}

fn check_speeds(
    records: &[TableRecord],
    kind: TableKind,
    h: f64,
    cell: &CellConfig,
) -> Result<(), TableCellError> {
    for (k, r0, r1) in intervals(records, kind) {
        for (j, drive) in cell.drives.iter().enumerate() {
            let limit = drive.speed_limit_rad_s;
            let m0 = r0.psi_dot[j];
            let reject = |value_rad_s, between_samples| TableCellError::Speed {
                sample: k,
                motor: j,
                value_rad_s,
                limit_rad_s: limit,
                between_samples,
            };
            // The sample's own speed first; sample k + 1 is the next interval's start.
            if m0.abs() > limit {
                return Err(reject(m0.abs(), false));
            }
            let Some(r1) = r1 else {
                continue;
            };
            let (peak, inside) = peak_speed(r0.psi[j], r1.psi[j], m0, r1.psi_dot[j], h);
            if inside && peak > limit {
                return Err(reject(peak, true));
            }
        }
    }
    Ok(())
}

fn check_torques(records: &[TableRecord], cell: &CellConfig) -> Result<(), TableCellError> {
    for (k, r) in records.iter().enumerate() {
        for (j, drive) in cell.drives.iter().enumerate() {
            let tau = r.tau_ff[j];
            if tau.abs() > drive.peak_torque_nm {
                return Err(TableCellError::Torque {
                    sample: k,
                    motor: j,
                    value_nm: tau,
                    limit_nm: drive.peak_torque_nm,
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;
    use std::path::Path;

    use super::*;
    use pmc_proto::table::{TableHeader, TableKind, TableMethod};

    const HASH: u64 = 0x0123_4567_89ab_cdef;

    fn cell() -> CellConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/cell.toml");
        CellConfig::load(&path).unwrap()
    }

    /// `n` samples of one 1 s cycle: motor j at `centre_j + frac half_j sin(2 pi t)`, the
    /// centre and half width of its position limits, with the sine's exact speed, and torque
    /// `tau cos(2 pi t)`.
    fn table(n: usize, frac: f64, tau: f64) -> LookupTable {
        let limits = cell().drives.map(|d| d.position_limit_rad);
        let w = 2.0 * PI;
        let h = 1.0 / n as f64;
        let records = (0..n)
            .map(|k| {
                let t = k as f64 * h;
                let (s, c) = (w * t).sin_cos();
                TableRecord {
                    t_s: t,
                    psi: limits.map(|[lo, hi]| 0.5 * (lo + hi) + frac * 0.5 * (hi - lo) * s),
                    psi_dot: limits.map(|[lo, hi]| frac * 0.5 * (hi - lo) * w * c),
                    tau_ff: [tau * c; 4],
                }
            })
            .collect();
        let header = TableHeader {
            method: TableMethod::Heuristic,
            model_hash: HASH,
            frequency_hz: 1.0,
            cycle_time_s: 1.0,
            sample_period_s: h,
            table_id: 1,
        };
        LookupTable::new(header, records).unwrap()
    }

    #[test]
    fn a_table_within_the_limits_passes() {
        assert_eq!(
            validate_for_cell(&table(500, 0.05, 1.0), &cell(), HASH),
            Ok(())
        );
    }

    #[test]
    fn another_model_is_refused() {
        let e = validate_for_cell(&table(500, 0.05, 1.0), &cell(), HASH ^ 1).unwrap_err();
        assert_eq!(
            e,
            TableCellError::ModelHash {
                table: HASH,
                executor: HASH ^ 1
            }
        );
        assert!(e.to_string().contains("another robot model"), "{e}");
    }

    #[test]
    fn torque_over_the_peak_names_sample_motor_value_and_limit() {
        let e = validate_for_cell(&table(500, 0.05, 4.0), &cell(), HASH).unwrap_err();
        // cos(0) = 1: sample 0, motor 0, 4 N m over the shipped 3.8 N m.
        assert_eq!(
            e,
            TableCellError::Torque {
                sample: 0,
                motor: 0,
                value_nm: 4.0,
                limit_nm: 3.8
            }
        );
        assert!(
            e.to_string()
                .starts_with("sample 0, motor 0 (psi_1L): tau_ff = 4.0000 N m exceeds"),
            "{e}"
        );
    }

    #[test]
    fn position_overshoot_between_samples_is_caught_by_the_margin() {
        let cell = cell();
        // Four samples per cycle sit at the centre and at +-99 % of the half range; the
        // Hermite margin of that coarse grid reaches past the limits.
        let t = table(4, 0.99, 0.0);
        for r in t.records() {
            for (psi, d) in r.psi.iter().zip(&cell.drives) {
                let [lo, hi] = d.position_limit_rad;
                assert!(*psi > lo && *psi < hi);
            }
        }
        let e = validate_for_cell(&t, &cell, HASH).unwrap_err();
        // Interval 0 of motor 0 (limits [-40, 225]) rises from the centre to the top.
        let TableCellError::Position {
            sample: 0,
            motor: 0,
            margin_rad,
            side: LimitSide::Max,
            limit_rad,
            value_rad,
        } = e
        else {
            panic!("{e}");
        };
        assert!(
            margin_rad > 0.0 && limit_rad == 225.0 && value_rad > 225.0,
            "{e}"
        );
        assert!(e.to_string().contains("Hermite margin"), "{e}");
        // On a fine grid the margin shrinks with h and the same motion passes (with speed
        // limits raised: 99 % of the range in one second is fast).
        let fine = table(100_000, 0.99, 0.0);
        let fast = CellConfig {
            drives: cell.drives.map(|d| pmc_config::CellDrive {
                speed_limit_rad_s: 1e4,
                ..d
            }),
            ..cell
        };
        assert_eq!(validate_for_cell(&fine, &fast, HASH), Ok(()));
    }

    #[test]
    fn a_sample_outside_the_limits_is_reported_without_margin() {
        let mut cell = cell();
        cell.drives[2].position_limit_rad = [150.0, 200.0];
        let e = validate_for_cell(&table(500, 0.05, 1.0), &cell, HASH).unwrap_err();
        // Motor 2's centre is 265, above 200 at sample 0 already.
        assert_eq!(
            e,
            TableCellError::Position {
                sample: 0,
                motor: 2,
                value_rad: 265.0,
                limit_rad: 200.0,
                side: LimitSide::Max,
                margin_rad: 0.0
            }
        );
        assert!(
            e.to_string().contains("psi = 265.000000 rad is above"),
            "{e}"
        );
    }

    #[test]
    fn speed_over_the_limit_at_a_sample() {
        // Motor 0: 0.76 x 132.5 rad x 2 pi /s = 632.7 rad/s at t = 0, over 628.3 rad/s.
        let e = validate_for_cell(&table(500, 0.76, 0.0), &cell(), HASH).unwrap_err();
        let TableCellError::Speed {
            sample: 0,
            motor: 0,
            value_rad_s,
            limit_rad_s,
            between_samples: false,
        } = e
        else {
            panic!("{e}");
        };
        assert_eq!(limit_rad_s, 628.3);
        assert!((value_rad_s - 0.76 * 132.5 * 2.0 * PI).abs() < 1e-9);
    }

    #[test]
    fn speed_peak_between_samples_is_found_exactly() {
        // Two samples at rest, psi 0 then 1: the Hermite speed is 6 u (1 - u) / h, peak 1.5 / h.
        let (v, inside) = peak_speed(0.0, 1.0, 0.0, 0.0, 0.01);
        assert!(inside && (v - 150.0).abs() < 1e-9, "{v}");
        // Constant speed: no interior extremum.
        assert_eq!(peak_speed(0.0, 1.0, 100.0, 100.0, 0.01), (100.0, false));
        // The reported peak is what setpoint_at gives at the vertex.
        let mut cell = cell();
        cell.drives[1].speed_limit_rad_s = 10.0;
        let h = 0.5;
        let c = 0.5 * (cell.drives[1].position_limit_rad[0] + cell.drives[1].position_limit_rad[1]);
        let rec = |t_s, d: f64| TableRecord {
            t_s,
            psi: [92.5, c + d, 265.0, 80.0],
            psi_dot: [0.0; 4],
            tau_ff: [0.0; 4],
        };
        let header = TableHeader {
            method: TableMethod::None,
            model_hash: HASH,
            frequency_hz: 1.0,
            cycle_time_s: 1.0,
            sample_period_s: h,
            table_id: 2,
        };
        let t = LookupTable::new(header, vec![rec(0.0, 0.0), rec(0.5, 4.0)]).unwrap();
        let e = validate_for_cell(&t, &cell, HASH).unwrap_err();
        let TableCellError::Speed {
            sample: 0,
            motor: 1,
            value_rad_s,
            between_samples: true,
            ..
        } = e
        else {
            panic!("{e}");
        };
        assert!((value_rad_s - 12.0).abs() < 1e-9, "{value_rad_s}");
        let at_vertex = t.setpoint_at(0.25).psi_dot[1];
        assert!((at_vertex - value_rad_s).abs() < 1e-9, "{at_vertex}");
        assert!(e.to_string().contains("before the next sample"), "{e}");
    }

    /// A motion of `n` samples over 1 s from rest at `from` to rest at `to` (every motor),
    /// `psi = from + (to - from) (3u^2 - 2u^3)`, no torque.
    fn motion(n: usize, from: f64, to: f64) -> LookupTable {
        let h = 1.0 / (n - 1) as f64;
        let (mut records, mut path) = (Vec::new(), Vec::new());
        for k in 0..n {
            let u = k as f64 * h;
            let s = u * u * (3.0 - 2.0 * u);
            let s_dot = 6.0 * u * (1.0 - u);
            records.push(TableRecord {
                t_s: u,
                psi: [from + (to - from) * s; 4],
                psi_dot: [(to - from) * s_dot; 4],
                tau_ff: [0.0; 4],
            });
            path.push(pmc_proto::table::PathRecord {
                s,
                s_dot,
                dpsi_ds: [to - from; 4],
                ..Default::default()
            });
        }
        let header = TableHeader {
            method: TableMethod::None,
            model_hash: HASH,
            frequency_hz: 1.0,
            cycle_time_s: 1.0,
            sample_period_s: h,
            table_id: 3,
        };
        LookupTable::with_path(header, TableKind::Motion, records, path).unwrap()
    }

    #[test]
    fn a_motion_is_not_checked_across_a_wrap_it_never_makes() {
        let mut cell = cell();
        for d in &mut cell.drives {
            d.position_limit_rad = [-10.0, 100.0];
            d.speed_limit_rad_s = 200.0;
        }
        // 0 to 90 rad in 1 s, peak speed 135 rad/s; on 11 samples a jump back from 90 to 0
        // within h = 0.1 s would peak at 1.5 x 900 rad/s: a cycle check would refuse it.
        let t = motion(11, 0.0, 90.0);
        assert_eq!(validate_for_cell(&t, &cell, HASH), Ok(()));
        // The way to the last sample is checked as any interval (the conservative Hermite
        // margin reaches past 100 rad already on the way there).
        let e = validate_for_cell(&motion(11, 0.0, 101.0), &cell, HASH).unwrap_err();
        assert!(
            matches!(
                e,
                TableCellError::Position {
                    motor: 0,
                    side: LimitSide::Max,
                    limit_rad: 100.0,
                    ..
                }
            ),
            "{e}"
        );
        // Between samples, as for a cycle: the speed peak and the Hermite margin.
        cell.drives[0].speed_limit_rad_s = 130.0;
        let e = validate_for_cell(&motion(11, 0.0, 90.0), &cell, HASH).unwrap_err();
        assert!(matches!(e, TableCellError::Speed { motor: 0, .. }), "{e}");
        cell.drives[0].speed_limit_rad_s = 200.0;
        cell.drives[0].position_limit_rad = [-1.0, 90.0];
        let e = validate_for_cell(&motion(3, 0.0, 89.9), &cell, HASH).unwrap_err();
        assert!(
            matches!(e, TableCellError::Position { motor: 0, margin_rad, .. } if margin_rad > 0.0),
            "{e}"
        );
    }
}
