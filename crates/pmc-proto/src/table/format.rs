//! The table's content as every reader and writer of it sees it: header, uniform records, the
//! rules every table obeys, and the executor's O(1) interpolating read. Storage is the caller's:
//! everything here takes a header and a slice or an iterator of records.
//!
//! Why interpolate rather than sample at the executor's period: the cycle time `T` is in general
//! no multiple of the period (`T = 1/3 s` at 3 Hz against 2 ms), so a table at exactly the period
//! would either not close the cycle or need a last interval of another length. The table is
//! therefore sampled uniformly at `T / N`, `N = ceil(T / period)`, and the executor evaluates a
//! cubic Hermite spline on `(psi, psi_dot)` (C1, and exact at every sample) and a linear one on
//! `tau_ff`, wrapping from the last sample to the first. docs/table-format.md has the numbers.
//!
//! Format v2 adds a [`TableKind`] (a repeating cycle, or a one-shot motion from rest to rest
//! that is played once and holds its last sample) and, per sample, a [`PathRecord`]: the path
//! parameter, its time derivatives and the path dynamics `a, b, c`, with which the executor
//! can re-time the table live and still send the exact feed-forward
//! `tau = a s_ddot + b s_dot^2 + c` ([`path_terms_at`]).

use crate::{MOTOR_NAMES, MotorVector};

/// Motors per record; format v1 fixes it at the PMC's four (order of [`MOTOR_NAMES`]).
pub const TABLE_MOTORS: usize = 4;

/// Most samples per table: 104 MB of records, a 1 ms executor period over a 1000 s cycle.
pub const TABLE_MAX_SAMPLES: usize = 1_000_000;

/// Largest magnitude of any `psi` (rad), `psi_dot` (rad/s) or `tau_ff` (N m) in a table: far
/// beyond any motor (1e9 rad is 160 million turns), and small enough that, with the bounds on
/// the cycle time and sample period, interpolation cannot overflow to infinity.
pub const TABLE_VALUE_LIMIT: f64 = 1e9;

/// Longest cycle time (s), about eleven days.
const MAX_CYCLE_TIME_S: f64 = 1e6;

/// Shortest sample period (s); no executor runs faster than 1 MHz.
const MIN_SAMPLE_PERIOD_S: f64 = 1e-6;

/// Least samples per table: the Hermite spline needs two.
pub const MIN_SAMPLES: usize = 2;

/// Tolerance of the header's consistency rules, relative to the cycle time: `frequency * T = 1`,
/// `period * N = T`, `t_k = k * period`. Writers compute these in f64 in different orders; 1e-9
/// admits their rounding and nothing a real mistake would produce (a sample is at least 1e-6 T).
pub const CONSISTENCY_TOLERANCE: f64 = 1e-9;

/// How the table's timing was chosen; the file stores [`TableMethod::code`].
///
/// Codes are fixed by the format and never reused: 0 none, 1 heuristic, 2 optimal, 3 smooth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TableMethod {
    /// The cycle's own timing law.
    None,
    /// The paper's heuristic velocity scheduling.
    Heuristic,
    /// The optimal scheduler.
    Optimal,
    /// The smoothed scheduler.
    Smooth,
}

impl TableMethod {
    /// Every method, in code order.
    pub const ALL: [TableMethod; 4] = [Self::None, Self::Heuristic, Self::Optimal, Self::Smooth];

    /// The byte stored at offset 10 of the header.
    pub fn code(self) -> u8 {
        match self {
            Self::None => 0,
            Self::Heuristic => 1,
            Self::Optimal => 2,
            Self::Smooth => 3,
        }
    }

    /// The method of a stored code, `None` for a code format v1 does not define.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.code() == code)
    }

    /// The name used on the command line (that of the planner's `Method::name`, pmc-model).
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Heuristic => "heuristic",
            Self::Optimal => "optimal",
            Self::Smooth => "smooth",
        }
    }

    /// The method of a command-line name.
    ///
    /// The planner (pmc-model's `table_from_plan`) maps its `Method` through its name rather
    /// than by a `match`, so the planner can gain methods without this module failing to build;
    /// a planner method the format has no code for is its `TableBuildError::UnknownMethod`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }
}

impl core::fmt::Display for TableMethod {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a table's time axis means; format v2 stores [`TableKind::code`] in the header byte at
/// offset 11 (in v1 that byte is reserved, 0, and every table is a [`TableKind::Cycle`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum TableKind {
    /// One period of a repeating motion: `N` samples with `N h = T`, the last sample followed
    /// by the first again (the sample at `T` is the one at 0 and is not stored).
    #[default]
    Cycle,
    /// A one-shot motion from rest to rest between two different poses (move to the start of a
    /// cycle, park): `N` samples with `(N - 1) h = T`, the last one at `T`; played once, held
    /// at its last sample after `T`, never wrapped.
    Motion,
}

impl TableKind {
    /// Every kind, in code order.
    pub const ALL: [TableKind; 2] = [Self::Cycle, Self::Motion];

    /// The byte stored at offset 11 of a v2 header: 0 cycle, 1 motion.
    pub fn code(self) -> u8 {
        match self {
            Self::Cycle => 0,
            Self::Motion => 1,
        }
    }

    /// The kind of a stored code, `None` for a code the format does not define.
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.code() == code)
    }

    /// `cycle` or `motion`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cycle => "cycle",
            Self::Motion => "motion",
        }
    }
}

impl core::fmt::Display for TableKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a table says about itself; the file header without the fields the format fixes
/// (magic, version, lengths, motor count) and the sample count, which is the number of records.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableHeader {
    /// How the timing was chosen.
    pub method: TableMethod,
    /// The robot file's model hash (pmc-config's `Robot::model_hash`) of the model the table was planned for.
    pub model_hash: u64,
    /// Cycle frequency (Hz); `frequency_hz * cycle_time_s = 1`.
    pub frequency_hz: f64,
    /// Cycle time `T` (s).
    pub cycle_time_s: f64,
    /// Time between samples, `T / N` (s).
    pub sample_period_s: f64,
    /// An identifier of this table, reported in the executor's telemetry.
    pub table_id: u64,
}

/// One sample: the cycle time and, per motor, the setpoint and feed-forward torque there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableRecord {
    /// Cycle time of the sample, `k * sample_period_s` (s).
    pub t_s: f64,
    /// Motor angles (rad).
    pub psi: MotorVector,
    /// Motor speeds (rad/s).
    pub psi_dot: MotorVector,
    /// Feed-forward motor torques from the full inverse dynamics (N m).
    pub tau_ff: MotorVector,
}

/// What the executor sends the drives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    /// Motor angles (rad).
    pub psi: MotorVector,
    /// Motor speeds (rad/s).
    pub psi_dot: MotorVector,
    /// Feed-forward motor torques (N m).
    pub tau_ff: MotorVector,
}

/// The path data of one sample (format v2): where the sample lies on the path, how fast the
/// table's own schedule moves along it there, and the path dynamics, so that the torque of any
/// other timing of the same path is `tau = a s_ddot + b s_dot^2 + c`.
///
/// For the sample's own timing this reproduces its [`TableRecord::tau_ff`], and
/// `dpsi_ds * s_dot` its `psi_dot`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PathRecord {
    /// Path parameter at the sample. The planner's cycles: leg index plus `s` within the leg
    /// (`s` in [0, 1] on each leg); a transfer motion: `s` in [0, 1].
    pub s: f64,
    /// `ds/dt` of the table's own schedule (1/s).
    pub s_dot: f64,
    /// `d2s/dt2` of the table's own schedule (1/s^2).
    pub s_ddot: f64,
    /// `dpsi/ds`, the motor angles' tangent along the path (rad per unit `s`).
    pub dpsi_ds: MotorVector,
    /// Inertial coefficient of the path dynamics (N m per unit `s_ddot`).
    pub a: MotorVector,
    /// Velocity-product coefficient (N m per unit `s_dot^2`).
    pub b: MotorVector,
    /// Static torque: gravity and the payload's wrench (N m).
    pub c: MotorVector,
}

/// The path data at one table time ([`path_terms_at`]): enough for the feed-forward torque of
/// any time scaling, `tau = a s_ddot + b s_dot^2 + c`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PathTerms {
    /// Path parameter.
    pub s: f64,
    /// `ds/dt` of the table's own schedule (1/s).
    pub s_dot: f64,
    /// `d2s/dt2` of the table's own schedule (1/s^2).
    pub s_ddot: f64,
    /// Inertial coefficient (N m per unit `s_ddot`).
    pub a: MotorVector,
    /// Velocity-product coefficient (N m per unit `s_dot^2`).
    pub b: MotorVector,
    /// Static torque (N m).
    pub c: MotorVector,
}

/// A table that breaks a rule of docs/table-format.md ("Validation"); the message names the
/// field and its value.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TableValidateError {
    /// A header quantity is not finite, not positive, or outside the format's range.
    #[error("header: {field} = {value} is invalid: {rule}")]
    HeaderValue {
        /// The header field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The rule it breaks.
        rule: &'static str,
    },
    /// The frequency is not the inverse of the cycle time.
    #[error(
        "header: frequency_hz = {frequency_hz} does not match cycle_time_s = {cycle_time_s}: \
         their product is {}, not 1", frequency_hz * cycle_time_s
    )]
    FrequencyMismatch {
        /// Cycle frequency (Hz).
        frequency_hz: f64,
        /// Cycle time (s).
        cycle_time_s: f64,
    },
    /// Too few or too many samples.
    #[error(
        "sample count = {count} is invalid: must be between {MIN_SAMPLES} and {TABLE_MAX_SAMPLES}"
    )]
    SampleCount {
        /// The number of samples.
        count: usize,
    },
    /// The samples do not span exactly one cycle.
    #[error(
        "header: sample_period_s = {sample_period_s} times {count} samples is {} s, \
         but cycle_time_s = {cycle_time_s}", sample_period_s * *count as f64
    )]
    PeriodMismatch {
        /// Sample period (s).
        sample_period_s: f64,
        /// Sample count.
        count: usize,
        /// Cycle time (s).
        cycle_time_s: f64,
    },
    /// A sample's time is NaN or infinite.
    #[error("sample {sample}, t = {value} is not finite")]
    TimeNotFinite {
        /// Sample index (from 0).
        sample: usize,
        /// The value.
        value: f64,
    },
    /// A motor value beyond [`TABLE_VALUE_LIMIT`].
    #[error(
        "sample {sample}, motor {motor} ({}), {field} = {value} exceeds the format's limit of \
         +-{TABLE_VALUE_LIMIT:e}",
        motor_name(*motor)
    )]
    OutOfRange {
        /// Sample index (from 0).
        sample: usize,
        /// Motor index (from 0, order of [`MOTOR_NAMES`]).
        motor: usize,
        /// `psi`, `psi_dot` or `tau_ff`.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// A motor value is NaN or infinite.
    #[error(
        "sample {sample}, motor {motor} ({}), {field} = {value} is not finite",
        motor_name(*motor)
    )]
    NotFinite {
        /// Sample index (from 0).
        sample: usize,
        /// Motor index (from 0, order of [`MOTOR_NAMES`]).
        motor: usize,
        /// `psi`, `psi_dot` or `tau_ff`.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// A sample's time is not after the previous one.
    #[error(
        "sample {sample}, t = {t_s} s is not after sample {} at {previous_s} s: times must \
         increase",
        sample.saturating_sub(1)
    )]
    TimeNotIncreasing {
        /// Sample index (from 1).
        sample: usize,
        /// Its time (s).
        t_s: f64,
        /// The previous sample's time (s).
        previous_s: f64,
    },
    /// A sample's time is off the uniform grid `k * sample_period_s`.
    #[error(
        "sample {sample}, t = {t_s} s is off the uniform grid: expected {expected_s} s \
         (sample * sample_period_s)"
    )]
    TimeOffGrid {
        /// Sample index (from 0).
        sample: usize,
        /// Its time (s).
        t_s: f64,
        /// `sample * sample_period_s` (s).
        expected_s: f64,
    },
    /// A motion's samples do not span exactly its duration: its last sample is at `T`, so
    /// `N` samples make `N - 1` periods.
    #[error(
        "header: sample_period_s = {sample_period_s} times {} intervals is {} s, but \
         cycle_time_s = {cycle_time_s}: a motion's {count} samples end at T",
        count.saturating_sub(1), sample_period_s * count.saturating_sub(1) as f64
    )]
    MotionPeriodMismatch {
        /// Sample period (s).
        sample_period_s: f64,
        /// Sample count.
        count: usize,
        /// The motion's duration (s).
        cycle_time_s: f64,
    },
    /// A v2 table without exactly one path record per sample.
    #[error("{path} path records for {records} samples: a v2 table has one per sample")]
    PathCount {
        /// Number of samples.
        records: usize,
        /// Number of path records.
        path: usize,
    },
    /// A path value is NaN or infinite.
    #[error("sample {sample}, {}path field {field} = {value} is not finite", MotorPrefix(*motor))]
    PathNotFinite {
        /// Sample index (from 0).
        sample: usize,
        /// Motor index for the per-motor fields (`dpsi_ds`, `a`, `b`, `c`), `None` for `s`,
        /// `s_dot`, `s_ddot`.
        motor: Option<usize>,
        /// The field of [`PathRecord`].
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// A path value beyond [`TABLE_VALUE_LIMIT`].
    #[error(
        "sample {sample}, {}path field {field} = {value} exceeds the format's limit of \
         +-{TABLE_VALUE_LIMIT:e}",
        MotorPrefix(*motor)
    )]
    PathOutOfRange {
        /// Sample index (from 0).
        sample: usize,
        /// Motor index for the per-motor fields, `None` for the scalar ones.
        motor: Option<usize>,
        /// The field of [`PathRecord`].
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// A motion's first or last sample is not at rest.
    #[error(
        "sample {sample}, {}{field} = {value}: a motion starts and ends at rest, \
         |{field}| <= {MOTION_REST_TOLERANCE:e}",
        MotorPrefix(*motor)
    )]
    NotAtRest {
        /// Sample index: 0 or the last.
        sample: usize,
        /// Motor index for `psi_dot`, `None` for `s_dot`.
        motor: Option<usize>,
        /// `psi_dot` or `s_dot`.
        field: &'static str,
        /// The value.
        value: f64,
    },
}

/// Largest `|psi_dot|` (rad/s) and `|s_dot|` (1/s) of a motion's first and last samples:
/// "at rest" to rounding, far below any speed a drive resolves.
pub const MOTION_REST_TOLERANCE: f64 = 1e-6;

/// `motor 2 (psi_2L), ` before a per-motor field in a message, nothing before a scalar one.
struct MotorPrefix(Option<usize>);

impl core::fmt::Display for MotorPrefix {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            Some(motor) => write!(f, "{}, ", MotorLabel(motor)),
            None => Ok(()),
        }
    }
}

/// The name of motor `motor`, `?` past the fourth (errors never panic on their own fields).
pub fn motor_name(motor: usize) -> &'static str {
    MOTOR_NAMES.get(motor).copied().unwrap_or("?")
}

/// `motor 2 (psi_2L)` in a message: motor `.0` with its name; an out-of-range index (never
/// made by a valid table) prints without a name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotorLabel(pub usize);

impl core::fmt::Display for MotorLabel {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match MOTOR_NAMES.get(self.0) {
            Some(name) => write!(f, "motor {} ({name})", self.0),
            None => write!(f, "motor {}", self.0),
        }
    }
}

/// `|difference| <= tolerance`; false for a NaN difference.
pub fn within(difference: f64, tolerance: f64) -> bool {
    difference.abs() <= tolerance
}

/// Checks `header` and its `records` against the rules of docs/table-format.md
/// ("Validation"), in the order the errors are reported: positive finite header quantities
/// within the format's range, `frequency * T = 1`, 2 to [`TABLE_MAX_SAMPLES`] records,
/// `period * N = T`, every value finite and within [`TABLE_VALUE_LIMIT`], times increasing and on
/// the grid `k * period`. One pass over the records, no allocation: a decoder checks records
/// straight from the bytes. These are the rules of a v1 table, a [`TableKind::Cycle`] without
/// path data; [`validate_v2`] checks a v2 table.
pub fn validate(
    header: &TableHeader,
    records: impl ExactSizeIterator<Item = TableRecord>,
) -> Result<(), TableValidateError> {
    let count = records.len();
    check_header(header, TableKind::Cycle, count)?;
    let mut grid = Grid::new(header);
    for (sample, r) in records.enumerate() {
        check_record(sample, &r, &mut grid)?;
    }
    Ok(())
}

/// Checks a v2 table: `header`, its `kind`, its `records` and one `path` record per sample,
/// in one pass without allocation.
///
/// The rules of [`validate`], except that a [`TableKind::Motion`]'s last sample is at `T`
/// (`period * (N - 1) = T`); then exactly one path record per sample, every path value finite
/// and within [`TABLE_VALUE_LIMIT`] (checked sample by sample after the sample's own values);
/// and for a motion, its first and last samples at rest: `|psi_dot|` of every motor and
/// `|s_dot|` at most [`MOTION_REST_TOLERANCE`].
pub fn validate_v2(
    header: &TableHeader,
    kind: TableKind,
    records: impl ExactSizeIterator<Item = TableRecord>,
    path: impl ExactSizeIterator<Item = PathRecord>,
) -> Result<(), TableValidateError> {
    let count = records.len();
    check_header(header, kind, count)?;
    if path.len() != count {
        return Err(TableValidateError::PathCount {
            records: count,
            path: path.len(),
        });
    }
    let mut grid = Grid::new(header);
    let mut last = None;
    for (sample, (r, p)) in records.zip(path).enumerate() {
        check_record(sample, &r, &mut grid)?;
        check_path(sample, &p)?;
        if kind == TableKind::Motion && sample == 0 {
            check_rest(sample, &r, &p)?;
        }
        last = Some((r, p));
    }
    match last {
        Some((r, p)) if kind == TableKind::Motion => check_rest(count - 1, &r, &p),
        _ => Ok(()),
    }
}

/// The header rules and the sample count: everything before the first record.
fn check_header(
    header: &TableHeader,
    kind: TableKind,
    count: usize,
) -> Result<(), TableValidateError> {
    let header_rule = |field, value: f64, ok: bool, rule| {
        if ok {
            Ok(())
        } else {
            Err(TableValidateError::HeaderValue { field, value, rule })
        }
    };
    let positive = |field, value: f64| {
        let ok = value.is_finite() && value > 0.0;
        header_rule(field, value, ok, "must be finite and > 0")
    };
    positive("frequency_hz", header.frequency_hz)?;
    positive("cycle_time_s", header.cycle_time_s)?;
    positive("sample_period_s", header.sample_period_s)?;
    let (cycle, period) = (header.cycle_time_s, header.sample_period_s);
    header_rule(
        "cycle_time_s",
        cycle,
        cycle <= MAX_CYCLE_TIME_S,
        "must be at most 1e6 s",
    )?;
    header_rule(
        "sample_period_s",
        period,
        period >= MIN_SAMPLE_PERIOD_S,
        "must be at least 1e-6 s",
    )?;
    if !within(header.frequency_hz * cycle - 1.0, CONSISTENCY_TOLERANCE) {
        return Err(TableValidateError::FrequencyMismatch {
            frequency_hz: header.frequency_hz,
            cycle_time_s: cycle,
        });
    }
    if !(MIN_SAMPLES..=TABLE_MAX_SAMPLES).contains(&count) {
        return Err(TableValidateError::SampleCount { count });
    }
    let tolerance_s = CONSISTENCY_TOLERANCE * cycle;
    match kind {
        TableKind::Cycle if !within(period * count as f64 - cycle, tolerance_s) => {
            Err(TableValidateError::PeriodMismatch {
                sample_period_s: period,
                count,
                cycle_time_s: cycle,
            })
        }
        TableKind::Motion if !within(period * (count - 1) as f64 - cycle, tolerance_s) => {
            Err(TableValidateError::MotionPeriodMismatch {
                sample_period_s: period,
                count,
                cycle_time_s: cycle,
            })
        }
        _ => Ok(()),
    }
}

/// The time grid the records must follow, and the previous record's time.
struct Grid {
    period_s: f64,
    tolerance_s: f64,
    previous_s: f64,
}

impl Grid {
    fn new(header: &TableHeader) -> Self {
        Self {
            period_s: header.sample_period_s,
            tolerance_s: CONSISTENCY_TOLERANCE * header.cycle_time_s,
            previous_s: f64::NEG_INFINITY,
        }
    }
}

/// One record's rules: its time finite, its values finite and within the limit, then its time
/// after the previous one and on the grid.
fn check_record(sample: usize, r: &TableRecord, grid: &mut Grid) -> Result<(), TableValidateError> {
    if !r.t_s.is_finite() {
        return Err(TableValidateError::TimeNotFinite {
            sample,
            value: r.t_s,
        });
    }
    let fields = [
        ("psi", &r.psi),
        ("psi_dot", &r.psi_dot),
        ("tau_ff", &r.tau_ff),
    ];
    for motor in 0..TABLE_MOTORS {
        for (field, values) in fields {
            let value = values[motor];
            if !value.is_finite() {
                return Err(TableValidateError::NotFinite {
                    sample,
                    motor,
                    field,
                    value,
                });
            }
            if value.abs() > TABLE_VALUE_LIMIT {
                return Err(TableValidateError::OutOfRange {
                    sample,
                    motor,
                    field,
                    value,
                });
            }
        }
    }
    if r.t_s <= grid.previous_s {
        return Err(TableValidateError::TimeNotIncreasing {
            sample,
            t_s: r.t_s,
            previous_s: grid.previous_s,
        });
    }
    let expected_s = sample as f64 * grid.period_s;
    if !within(r.t_s - expected_s, grid.tolerance_s) {
        return Err(TableValidateError::TimeOffGrid {
            sample,
            t_s: r.t_s,
            expected_s,
        });
    }
    grid.previous_s = r.t_s;
    Ok(())
}

/// One path record's values finite and within the limit, in the order of its fields.
fn check_path(sample: usize, p: &PathRecord) -> Result<(), TableValidateError> {
    let check = |motor, field, value: f64| {
        if !value.is_finite() {
            Err(TableValidateError::PathNotFinite {
                sample,
                motor,
                field,
                value,
            })
        } else if value.abs() > TABLE_VALUE_LIMIT {
            Err(TableValidateError::PathOutOfRange {
                sample,
                motor,
                field,
                value,
            })
        } else {
            Ok(())
        }
    };
    check(None, "s", p.s)?;
    check(None, "s_dot", p.s_dot)?;
    check(None, "s_ddot", p.s_ddot)?;
    let fields = [
        ("dpsi_ds", &p.dpsi_ds),
        ("a", &p.a),
        ("b", &p.b),
        ("c", &p.c),
    ];
    for motor in 0..TABLE_MOTORS {
        for (field, values) in fields {
            check(Some(motor), field, values[motor])?;
        }
    }
    Ok(())
}

/// A motion's end sample at rest: every motor's `psi_dot`, then `s_dot`.
fn check_rest(sample: usize, r: &TableRecord, p: &PathRecord) -> Result<(), TableValidateError> {
    for (motor, &value) in r.psi_dot.iter().enumerate() {
        if !within(value, MOTION_REST_TOLERANCE) {
            return Err(TableValidateError::NotAtRest {
                sample,
                motor: Some(motor),
                field: "psi_dot",
                value,
            });
        }
    }
    if !within(p.s_dot, MOTION_REST_TOLERANCE) {
        return Err(TableValidateError::NotAtRest {
            sample,
            motor: None,
            field: "s_dot",
            value: p.s_dot,
        });
    }
    Ok(())
}

/// The setpoint at cycle time `t_s` of the table `header` and `records`, for the executor's
/// cycle. `records` must have passed [`validate`] with `header`; an empty slice reads as the
/// zero setpoint rather than panicking.
///
/// `t_s` wraps into `[0, T)`; a non-finite `t_s` reads as 0 (the start of the cycle), so the
/// result is always finite. Between samples `k` and `k + 1` (the last sample pairs with the
/// first), `psi` follows the cubic Hermite spline through both samples' `psi` and `psi_dot`,
/// `psi_dot` its derivative, and `tau_ff` the straight line; at a sample's own time the result
/// is that sample, bit for bit. O(1), no allocation, no panic: the uniform grid gives the
/// interval by one division, corrected by one step against the stored times.
///
/// This is the read of a [`TableKind::Cycle`]; [`setpoint_at_kind`] reads either kind.
pub fn setpoint_at(header: &TableHeader, records: &[TableRecord], t_s: f64) -> Setpoint {
    setpoint_at_kind(header, TableKind::Cycle, records, t_s)
}

/// [`setpoint_at`] for a table of kind `kind`: a cycle wraps `t_s` into `[0, T)`; a motion
/// clamps it to `[0, T]` and never wraps, so before 0 it reads its first sample and at and
/// after `T` its last one exactly (at rest: `psi_dot` within [`MOTION_REST_TOLERANCE`] of 0).
/// A NaN `t_s` reads as 0 for both. Always finite, O(1), no allocation, no panic.
pub fn setpoint_at_kind(
    header: &TableHeader,
    kind: TableKind,
    records: &[TableRecord],
    t_s: f64,
) -> Setpoint {
    let Some((i0, i1, u)) = interval(header, kind, records, t_s) else {
        return Setpoint::default();
    };
    let (Some(r0), Some(r1)) = (records.get(i0), records.get(i1)) else {
        return Setpoint::default();
    };
    let h = header.sample_period_s;
    let u2 = u * u;
    let u3 = u2 * u;
    // Cubic Hermite basis on [0, 1] and its derivatives; at u = 0 exactly h00 = dh10 = 1 and
    // the rest 0, which is what makes a sample reproduce itself exactly.
    let h00 = 2.0 * u3 - 3.0 * u2 + 1.0;
    let h01 = 3.0 * u2 - 2.0 * u3;
    let h10 = u3 - 2.0 * u2 + u;
    let h11 = u3 - u2;
    let dh00 = 6.0 * (u2 - u);
    let dh10 = 3.0 * u2 - 4.0 * u + 1.0;
    let dh11 = 3.0 * u2 - 2.0 * u;
    let mut sp = Setpoint::default();
    for j in 0..TABLE_MOTORS {
        let (p0, p1) = (r0.psi[j], r1.psi[j]);
        let (m0, m1) = (r0.psi_dot[j], r1.psi_dot[j]);
        sp.psi[j] = h00 * p0 + h01 * p1 + h * (h10 * m0 + h11 * m1);
        sp.psi_dot[j] = dh00 * (p0 - p1) / h + dh10 * m0 + dh11 * m1;
        sp.tau_ff[j] = lerp(r0.tau_ff[j], r1.tau_ff[j], u);
    }
    sp
}

/// What the executor sends at the tick at cycle time `t_s` of a cycle with period `period_s`:
/// the position of [`setpoint_at`] `t_s`, and the feed-forward of `t_s + period_s / 2`.
///
/// A CSP drive takes the target and the torque offset at the SYNC and holds the offset until
/// the next one (a zero-order hold). The torque the motion needs over that period is, to
/// second order, its value at the period's middle; the value at its start lags by half a
/// period, which a tracking loop must then make up (docs/rt.md, "Feed-forward timing";
/// measured on drive-sim's physical twin). `psi_dot` is that of `t_s`. Like [`setpoint_at`]:
/// always finite, O(1), no allocation, no panic. This is the read of a [`TableKind::Cycle`];
/// [`command_at_kind`] reads either kind.
pub fn command_at(
    header: &TableHeader,
    records: &[TableRecord],
    t_s: f64,
    period_s: f64,
) -> Setpoint {
    command_at_kind(header, TableKind::Cycle, records, t_s, period_s)
}

/// [`command_at`] for a table of kind `kind`: a motion clamps both times, `t_s` and
/// `t_s + period_s / 2`, to `[0, T]`, so from `T` on it sends its last sample.
pub fn command_at_kind(
    header: &TableHeader,
    kind: TableKind,
    records: &[TableRecord],
    t_s: f64,
    period_s: f64,
) -> Setpoint {
    let mut sp = setpoint_at_kind(header, kind, records, t_s);
    // The feed-forward alone: the straight line of setpoint_at, without the position's spline.
    if let Some((i0, i1, u)) = interval(header, kind, records, t_s + 0.5 * period_s) {
        if let (Some(r0), Some(r1)) = (records.get(i0), records.get(i1)) {
            for j in 0..TABLE_MOTORS {
                sp.tau_ff[j] = lerp(r0.tau_ff[j], r1.tau_ff[j], u);
            }
        }
    }
    sp
}

/// The path data at table time `t_s` of the table `header`, `kind`, `records` and `path` (one
/// path record per record, as [`validate_v2`] requires): every field interpolated linearly
/// between the two samples around `t_s`, chosen as [`setpoint_at_kind`] chooses them (a cycle
/// wraps, a motion clamps to `[0, T]`). At a sample's own time the result is that sample, bit
/// for bit.
///
/// One exception to the straight line, in a cycle's last interval (from the last sample back
/// to the first at `T`): the path parameter wraps there, from its end of the path to its start,
/// so `s` continues from the last sample by the integral of the interpolated `s_dot` instead
/// of running backwards towards the first sample's `s`; at `T` it reads the first sample's.
///
/// Empty slices, or a `path` of another length than `records`, read as the default (all zero):
/// O(1), no allocation, no panic, always finite for a valid table.
pub fn path_terms_at(
    header: &TableHeader,
    kind: TableKind,
    records: &[TableRecord],
    path: &[PathRecord],
    t_s: f64,
) -> PathTerms {
    if path.len() != records.len() {
        return PathTerms::default();
    }
    let Some((i0, i1, u)) = interval(header, kind, records, t_s) else {
        return PathTerms::default();
    };
    let (Some(p0), Some(p1)) = (path.get(i0), path.get(i1)) else {
        return PathTerms::default();
    };
    let s = if i1 < i0 {
        let h = header.sample_period_s;
        p0.s + h * u * (p0.s_dot + 0.5 * u * (p1.s_dot - p0.s_dot))
    } else {
        lerp(p0.s, p1.s, u)
    };
    let motors = |v0: &MotorVector, v1: &MotorVector| -> MotorVector {
        core::array::from_fn(|j| lerp(v0[j], v1[j], u))
    };
    PathTerms {
        s,
        s_dot: lerp(p0.s_dot, p1.s_dot, u),
        s_ddot: lerp(p0.s_ddot, p1.s_ddot, u),
        a: motors(&p0.a, &p1.a),
        b: motors(&p0.b, &p1.b),
        c: motors(&p0.c, &p1.c),
    }
}

/// `v0 + u (v1 - v0)`: exactly `v0` at `u = 0`.
#[inline]
fn lerp(v0: f64, v1: f64, u: f64) -> f64 {
    v0 + u * (v1 - v0)
}

/// The indices of the samples around table time `t_s` and the position `u` in [0, 1] between
/// them; `None` for no records. A cycle wraps `t_s` into `[0, T)` and pairs its last sample
/// with the first; a motion clamps `t_s` to `[0, T]` and returns its last sample paired with
/// itself at `u = 0` from the last sample's time on. A NaN `t_s` reads as 0.
fn interval(
    header: &TableHeader,
    kind: TableKind,
    records: &[TableRecord],
    t_s: f64,
) -> Option<(usize, usize, f64)> {
    let n = records.len();
    let last = n.checked_sub(1)?;
    let cycle = header.cycle_time_s;
    let period = header.sample_period_s;
    let t = match kind {
        TableKind::Cycle => wrap(t_s, cycle),
        // NaN fails both comparisons, so it reads as 0; +-inf clamp to the ends.
        TableKind::Motion if t_s >= cycle => cycle,
        TableKind::Motion if t_s > 0.0 => t_s,
        TableKind::Motion => 0.0,
    };
    // `as` saturates; t >= 0, so this is floor(t / period), clamped to a valid index.
    let mut i = ((t / period) as usize).min(last);
    // The quotient can land one off at a sample time; the stored times decide.
    if i < last && t >= records[i + 1].t_s {
        i += 1;
    } else if i > 0 && t < records[i].t_s {
        i -= 1;
    }
    if kind == TableKind::Motion && (i == last || t >= cycle) {
        // At T itself even when rounding put the last stored time a hair past it.
        return Some((last, last, 0.0));
    }
    let u = ((t - records[i].t_s) / period).clamp(0.0, 1.0);
    Some((i, if i < last { i + 1 } else { 0 }, u))
}

/// `t_s` wrapped into `[0, cycle)`; a non-finite `t_s` reads as 0.
fn wrap(t_s: f64, cycle: f64) -> f64 {
    if (0.0..cycle).contains(&t_s) {
        t_s
    } else if t_s.is_finite() {
        // f64::rem_euclid (std only) spelt out: `%` is core's fmod. It may round up to `cycle`
        // itself for a tiny negative t_s.
        let r = t_s % cycle;
        let w = if r < 0.0 { r + cycle } else { r };
        if w < cycle { w } else { 0.0 }
    } else {
        0.0
    }
}
