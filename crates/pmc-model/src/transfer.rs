//! One-shot transfers: the time-optimal rest-to-rest motion from one motor pose to another (to
//! the start of a cycle, to a park pose), checked, as a `.pmct` motion table (docs/planner.md,
//! "Transfers").
//!
//! The path is the straight line in motor space, `psi(s) = from + s (to - from)`, `s` in
//! [0, 1]: every motor moves monotonically and in proportion, so none passes a position limit
//! that both ends are inside, and the path exists for any two poses; the plate's path is what
//! forward kinematics makes of it, and is checked at every grid point and sample (it converges,
//! maps back to the motor angles, stays in the workspace box and moves continuously).
//!
//! With `psi' = to - from` constant and `psi'' = 0`, the motor-space equations of motion
//! `M psi_ddot + h(x, x_dot) = tau` ([`Dynamics::motor_equations`]) give the path dynamics
//! exactly: `tau = a s_ddot + b s_dot^2 + c` with `a = M psi'`, `c = h(x, 0)` (the static
//! torque) and `b = h(x, x'(s)) - c`, `x' = P^-1 psi'` (`h` is a quadratic form in the speed plus
//! the static part). The optimal scheduler's TOPP-RA then gives the least time under
//! `|tau_j| <= f_tau peak_j` and `|psi'_j| s_dot <= f_v speed_j`; the profile is sampled at the
//! executor's table period and every sample and a four times finer check grid are evaluated
//! again from the model.
//!
//! Pure code: values in, a table or a reason out.

use pmc_config::{CellConfig, WorkspaceBox};
use pmc_proto::table::{
    CONSISTENCY_TOLERANCE, MotorLabel, PathRecord, TABLE_MAX_SAMPLES, TableHeader, TableKind,
    TableMethod, TableRecord, TableValidateError,
};
use pmc_table::LookupTable;

use crate::model::{
    Dynamics, ForwardKinematicsOptions, Kinematics, ModelError, MotorVector, PathDynamicsPoint,
    Pose, Robot,
};
use crate::schedule::{Interpolation, LegGrid, LegTiming, Node, Peak, Schedule};

/// The share of each drive's `peak-torque-nm` a transfer may plan with. The rest is kept for
/// what the plan does not see: the drives' position loops correcting a tracking error, the
/// executor's speed-override ramps and its controlled stop along the path (which decelerates
/// harder than the plan where the plan is still accelerating), and the model's own error
/// (friction is not modelled).
pub const TRANSFER_TORQUE_FRACTION: f64 = 0.8;

/// The share of each drive's `speed-limit-rad-s` a transfer may plan with: the position loop's
/// correction and the following error add speed on top of the plan.
pub const TRANSFER_SPEED_FRACTION: f64 = 0.8;

/// Grid intervals in `s` of the TOPP-RA profile (the optimal scheduler's default grid).
pub const TRANSFER_GRID_INTERVALS: usize = 1000;

/// Check points per table interval: every sample and `TRANSFER_CHECK_OVERSAMPLING - 1` instants
/// between two samples are evaluated from the model and checked.
pub const TRANSFER_CHECK_OVERSAMPLING: usize = 4;

/// Two poses within this of each other on every motor (rad) are the same: no motion is planned.
pub const SAME_POSE_TOLERANCE_RAD: f64 = 1e-9;

/// Largest `|IK(FK(psi)) - psi|` (rad) a pose on the path may have: the pose forward kinematics
/// finds must be the one the motor angles mean, not one a turn of `theta` away.
pub const ROUND_TRIP_TOLERANCE_RAD: f64 = 1e-9;

/// The plate may move at most this many times what its tangent predicts between neighbouring
/// points of the path: more means forward kinematics jumped to another assembly mode, which
/// the real robot cannot do without passing a singularity.
const JUMP_FACTOR: f64 = 2.0;

/// Absolute slack of the jump test (m and rad): the forward kinematics' own tolerance, widened.
const JUMP_SLACK: f64 = 1e-9;

/// Most TOPP-RA passes: the first at the bound, the next ones at a bound lowered by the
/// overshoot the check grid found (the torque between grid points of `s`).
const MAX_BOUND_PASSES: u32 = 12;

/// How far below the bound each retry aims, relative: keeps the retry from landing a rounding
/// error above it.
const RETRY_MARGIN: f64 = 1e-7;

/// The limits a transfer keeps: the cell's drives (rt-config/cell.toml), the robot file's
/// workspace box, and the shares of torque and speed it may plan with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransferLimits {
    /// `drives.peak-torque-nm` per motor (N m).
    pub peak_torque_nm: MotorVector,
    /// `drives.speed-limit-rad-s` per motor (rad/s).
    pub speed_limit_rad_s: MotorVector,
    /// `drives.position-limit-rad` per motor, `[min, max]` (rad).
    pub position_limit_rad: [[f64; 2]; 4],
    /// `[workspace]` of the robot file: every pose of the path must lie in it.
    pub workspace: WorkspaceBox,
    /// Share of the peak torque planned with, in (0, 1] ([`TRANSFER_TORQUE_FRACTION`]).
    pub torque_fraction: f64,
    /// Share of the speed limit planned with, in (0, 1] ([`TRANSFER_SPEED_FRACTION`]).
    pub speed_fraction: f64,
}

impl TransferLimits {
    /// The cell's limits and the workspace box, with the default fractions.
    pub fn from_cell(cell: &CellConfig, workspace: &WorkspaceBox) -> Self {
        Self {
            peak_torque_nm: cell.drives.map(|d| d.peak_torque_nm),
            speed_limit_rad_s: cell.drives.map(|d| d.speed_limit_rad_s),
            position_limit_rad: cell.drives.map(|d| d.position_limit_rad),
            workspace: *workspace,
            torque_fraction: TRANSFER_TORQUE_FRACTION,
            speed_fraction: TRANSFER_SPEED_FRACTION,
        }
    }

    /// The torque bound a transfer plans with, `torque_fraction * peak_torque_nm` (N m).
    pub fn torque_bound_nm(&self) -> MotorVector {
        self.peak_torque_nm.map(|p| p * self.torque_fraction)
    }

    /// The speed bound a transfer plans with, `speed_fraction * speed_limit_rad_s` (rad/s).
    pub fn speed_bound_rad_s(&self) -> MotorVector {
        self.speed_limit_rad_s.map(|v| v * self.speed_fraction)
    }

    fn check(&self) -> Result<(), TransferError> {
        let bad = |what, value| Err(TransferError::BadLimits { what, value });
        for (what, v) in [
            ("torque fraction", self.torque_fraction),
            ("speed fraction", self.speed_fraction),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                return bad(what, v);
            }
        }
        for j in 0..4 {
            let (p, v, l) = (
                self.peak_torque_nm[j],
                self.speed_limit_rad_s[j],
                self.position_limit_rad[j],
            );
            if !(p.is_finite() && p > 0.0) {
                return bad("peak torque (N m)", p);
            }
            if !(v.is_finite() && v > 0.0) {
                return bad("speed limit (rad/s)", v);
            }
            if !(l[0].is_finite() && l[1].is_finite() && l[0] < l[1]) {
                return bad("position limit min (rad)", l[0]);
            }
        }
        Ok(())
    }
}

/// A planned and checked transfer.
#[derive(Debug, Clone, PartialEq)]
pub struct Transfer {
    /// The motion table (format v2, [`TableKind::Motion`], method optimal): `N` samples at
    /// `k h`, the last at `T`, at rest at both ends, with path data.
    pub table: LookupTable,
    /// The motion's duration `T` (s).
    pub duration_s: f64,
    /// The torque bound planned with (N m): `torque_fraction * peak-torque-nm`.
    pub torque_bound_nm: MotorVector,
    /// The speed bound planned with (rad/s): `speed_fraction * speed-limit-rad-s`.
    pub speed_bound_rad_s: MotorVector,
    /// The largest `|tau_j|` over the samples and the check grid: which motor, when.
    pub peak: Peak,
    /// `max_j |tau_j| / torque_bound_j` over the samples and the check grid: at most 1, and
    /// close to 1 where the torque decides the time.
    pub torque_use: f64,
    /// `max_j |psi_dot_j| / speed_bound_j` over the samples and the check grid: at most 1 (to
    /// rounding), 1 where the speed limit decides.
    pub speed_use: f64,
    /// The TOPP-RA bound of the profile, as a share of `torque_bound_nm`: 1 unless the torque
    /// between grid points of the first profile overshot the bound and a lower one was taken.
    pub bound_scale: f64,
    /// TOPP-RA passes made (1 unless the bound was lowered).
    pub passes: u32,
    /// The timing of `s` along the line the table samples: one leg, constant acceleration on
    /// each of the [`TRANSFER_GRID_INTERVALS`] intervals of `s` (bang-bang).
    pub schedule: Schedule,
}

/// One end of a transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransferEnd {
    /// The pose the motion starts from.
    Start,
    /// The pose it ends at.
    Target,
}

impl std::fmt::Display for TransferEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Start => "the start pose",
            Self::Target => "the target pose",
        })
    }
}

/// Where on the path, for messages: `at the start pose (s = 0)`, `at the target pose (s = 1)`
/// or `at s = 0.250000 of the line`.
fn place(s: f64) -> String {
    if s == 0.0 {
        "at the start pose (s = 0)".into()
    } else if s == 1.0 {
        "at the target pose (s = 1)".into()
    } else {
        format!("at s = {s:.6} of the line")
    }
}

/// Why no checked motion exists; each names what and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransferRefusal {
    /// A motor angle of an end is NaN or infinite.
    #[error("{end} has a motor angle that is not finite: {psi:?} rad")]
    NotFinite {
        /// Which end.
        end: TransferEnd,
        /// Its motor angles.
        psi: MotorVector,
    },
    /// An end lies outside a drive's position limits.
    #[error(
        "{end} has {} psi = {value_rad:.6} rad, outside drives.position-limit-rad \
         [{}, {}] rad", MotorLabel(*motor), limit_rad[0], limit_rad[1]
    )]
    OutsidePositionLimit {
        /// Which end.
        end: TransferEnd,
        /// Motor index (order of [`crate::MOTOR_NAMES`]).
        motor: usize,
        /// The motor angle (rad).
        value_rad: f64,
        /// The limits (rad).
        limit_rad: [f64; 2],
    },
    /// The model failed on the path: forward kinematics did not converge (not a pose of the
    /// robot), the pose is unreachable or singular.
    #[error("{}: {error}", place(*s))]
    Model {
        /// Path parameter.
        s: f64,
        /// The model's error, naming the motor angles or the pose.
        error: ModelError,
    },
    /// The pose forward kinematics found maps back to other motor angles.
    #[error(
        "{}: the pose forward kinematics finds for psi = {psi:.6?} rad maps back to motor \
         angles {error_rad:.3e} rad away (more than {ROUND_TRIP_TOLERANCE_RAD:e}): not the \
         robot's pose for these angles", place(*s)
    )]
    RoundTrip {
        /// Path parameter.
        s: f64,
        /// The motor angles there.
        psi: MotorVector,
        /// `max_j |IK(FK(psi))_j - psi_j|` (rad).
        error_rad: f64,
    },
    /// A pose of the path lies outside the robot file's workspace box.
    #[error(
        "{}: pose ({:.6}, {:.6}, {:.6}, {:.6}) leaves the workspace box ([workspace] of the \
         robot file)", place(*s), pose[0], pose[1], pose[2], pose[3]
    )]
    OutsideWorkspace {
        /// Path parameter.
        s: f64,
        /// The pose.
        pose: Pose,
    },
    /// The plate's pose jumps between neighbouring points of the path: forward kinematics
    /// changed assembly mode, a singularity lies on the line.
    #[error(
        "{}: the plate's pose jumps by {jump:.3e} between neighbouring path points where its \
         tangent predicts {expected:.3e}: a singularity lies on the line", place(*s)
    )]
    Jump {
        /// Path parameter.
        s: f64,
        /// The largest coordinate change (m or rad).
        jump: f64,
        /// What the tangent predicts (m or rad).
        expected: f64,
    },
    /// Holding the robot still somewhere on the path needs more than the bound.
    #[error(
        "{}: holding the robot needs |tau| = {tau_nm:.4} N m on {}, above the transfer's bound \
         {bound_nm:.4} N m (torque fraction x drives.peak-torque-nm)", place(*s),
         MotorLabel(*motor)
    )]
    Holding {
        /// Path parameter.
        s: f64,
        /// Motor index.
        motor: usize,
        /// The static torque (N m).
        tau_nm: f64,
        /// The bound (N m).
        bound_nm: f64,
    },
    /// TOPP-RA found no timing under the bound (with every static torque within it, a bug).
    #[error("no timing of the line keeps every torque within the bound {bound_nm:.4?} N m")]
    Infeasible {
        /// The bound (N m).
        bound_nm: MotorVector,
    },
    /// A checked instant's torque stays above the bound after every retry.
    #[error(
        "at t = {t_s:.6} s ({}): |tau| = {tau_nm:.4} N m on {} exceeds the transfer's bound \
         {bound_nm:.4} N m", place(*s), MotorLabel(*motor)
    )]
    Torque {
        /// Time since the motion's start (s).
        t_s: f64,
        /// Path parameter.
        s: f64,
        /// Motor index.
        motor: usize,
        /// The torque (N m).
        tau_nm: f64,
        /// The bound (N m).
        bound_nm: f64,
    },
    /// A checked instant's speed exceeds the bound.
    #[error(
        "at t = {t_s:.6} s ({}): |psi_dot| = {speed_rad_s:.3} rad/s on {} exceeds the \
         transfer's bound {bound_rad_s:.3} rad/s (speed fraction x drives.speed-limit-rad-s)",
        place(*s), MotorLabel(*motor)
    )]
    Speed {
        /// Time since the motion's start (s).
        t_s: f64,
        /// Path parameter.
        s: f64,
        /// Motor index.
        motor: usize,
        /// The speed (rad/s).
        speed_rad_s: f64,
        /// The bound (rad/s).
        bound_rad_s: f64,
    },
    /// A sample's motor angle is outside the position limits.
    #[error(
        "at t = {t_s:.6} s ({}): {} psi = {value_rad:.6} rad is outside \
         drives.position-limit-rad [{}, {}] rad", place(*s), MotorLabel(*motor), limit_rad[0],
         limit_rad[1]
    )]
    Position {
        /// Time since the motion's start (s).
        t_s: f64,
        /// Path parameter.
        s: f64,
        /// Motor index.
        motor: usize,
        /// The angle (rad).
        value_rad: f64,
        /// The limits (rad).
        limit_rad: [f64; 2],
    },
    /// The motion needs more samples than a table holds.
    #[error(
        "the motion takes {duration_s:.3} s, {samples} samples at {period_s} s: more than a \
         table's {TABLE_MAX_SAMPLES}"
    )]
    TooLong {
        /// Its duration (s).
        duration_s: f64,
        /// Samples it needs.
        samples: usize,
        /// The sample period (s).
        period_s: f64,
    },
    /// The samples break a rule of the table format.
    #[error("the motion table breaks a format rule: {0}")]
    Table(TableValidateError),
}

/// Error of [`plan_transfer`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransferError {
    /// The start is the target (every motor within [`SAME_POSE_TOLERANCE_RAD`]): there is
    /// nothing to move, and no table. The commands report it and go on.
    #[error(
        "already there: every motor is within {SAME_POSE_TOLERANCE_RAD:e} rad of psi = \
         ({:.6}, {:.6}, {:.6}, {:.6}) rad", to[0], to[1], to[2], to[3]
    )]
    AlreadyThere {
        /// The target (rad).
        to: MotorVector,
    },
    /// The sample period is not a positive finite number.
    #[error("sample period = {period_s} s is invalid: must be finite and > 0")]
    Period {
        /// The period (s).
        period_s: f64,
    },
    /// A limit or fraction of [`TransferLimits`] is out of range.
    #[error("transfer limits: {what} = {value} is invalid (fractions in (0, 1], limits > 0)")]
    BadLimits {
        /// Which.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// No checked motion exists; the reason names what and where.
    #[error(
        "no checked motion from psi = ({:.6}, {:.6}, {:.6}, {:.6}) rad: {reason}",
        from[0], from[1], from[2], from[3]
    )]
    Refused {
        /// The start (rad).
        from: MotorVector,
        /// Why.
        reason: TransferRefusal,
    },
}

/// One point of the line with its pose, the pose's tangent `x' = P^-1 psi'` and the path
/// dynamics.
#[derive(Debug, Clone, Copy)]
struct LinePoint {
    x: Pose,
    dx: Pose,
    pd: PathDynamicsPoint,
}

/// The straight line in motor space and the model along it.
struct Line<'a> {
    robot: &'a Robot,
    limits: &'a TransferLimits,
    from: MotorVector,
    to: MotorVector,
    /// `psi' = to - from`.
    d: MotorVector,
}

/// `max_i |v_i|`.
fn amax(v: &[f64; 4]) -> f64 {
    v.iter().fold(0.0, |m, c| m.max(c.abs()))
}

impl Line<'_> {
    /// `psi(s)`, exactly `to` at `s = 1`.
    fn psi(&self, s: f64) -> MotorVector {
        if s == 1.0 {
            self.to
        } else {
            std::array::from_fn(|j| self.from[j] + s * self.d[j])
        }
    }

    /// The pose at `s` by forward kinematics from `guess`, checked (round trip, workspace), and
    /// the path dynamics there.
    fn point(&self, s: f64, guess: Pose) -> Result<LinePoint, TransferRefusal> {
        let model = |error| TransferRefusal::Model { s, error };
        let psi = self.psi(s);
        let opts = ForwardKinematicsOptions {
            guess,
            ..ForwardKinematicsOptions::default()
        };
        let x = self.robot.forward_kinematics(&psi, &opts).map_err(model)?;
        let back = self.robot.inverse_kinematics(&x).map_err(model)?;
        let error_rad = (0..4).fold(0.0f64, |m, j| m.max((back[j] - psi[j]).abs()));
        if !(error_rad <= ROUND_TRIP_TOLERANCE_RAD) {
            return Err(TransferRefusal::RoundTrip { s, psi, error_rad });
        }
        if !self.limits.workspace.contains(&x) {
            return Err(TransferRefusal::OutsideWorkspace { s, pose: x });
        }
        // M psi_ddot + h(x, x_dot) = tau with psi_dot = psi' s_dot, psi_ddot = psi' s_ddot:
        // a = M psi', c = h(x, 0), b = h(x, x') - c.
        let rest = self.robot.motor_equations(&x, &[0.0; 4]).map_err(model)?;
        let dx = rest.pose_velocity(&self.d).map_err(model)?;
        let moving = self.robot.motor_equations(&x, &dx).map_err(model)?;
        let c: MotorVector = std::array::from_fn(|j| rest.bias[j]);
        let b = std::array::from_fn(|j| moving.bias[j] - c[j]);
        let a = std::array::from_fn(|i| (0..4).map(|j| rest.mass[(i, j)] * self.d[j]).sum());
        let pd = PathDynamicsPoint { a, b, c };
        let values = pd.a.iter().chain(&pd.b).chain(&pd.c).chain(&dx);
        if !values.copied().all(f64::is_finite) {
            return Err(model(ModelError::Singular {
                pose: x,
                cond: f64::INFINITY,
            }));
        }
        Ok(LinePoint { x, dx, pd })
    }

    /// The line on `n + 1` grid points `s_k = k / n`, each seeded from the previous one's pose
    /// and tangent, with the jump test between neighbours.
    fn grid(&self, n: usize) -> Result<Vec<LinePoint>, TransferRefusal> {
        let ds = 1.0 / n as f64;
        let mut out: Vec<LinePoint> = Vec::with_capacity(n + 1);
        for k in 0..=n {
            let s = if k == n { 1.0 } else { k as f64 * ds };
            let guess = match out.last() {
                Some(p) => std::array::from_fn(|i| p.x[i] + ds * p.dx[i]),
                None => ForwardKinematicsOptions::default().guess,
            };
            let p = self.point(s, guess)?;
            if let Some(prev) = out.last() {
                let jump = amax(&std::array::from_fn(|i| p.x[i] - prev.x[i]));
                let expected = ds * amax(&prev.dx).max(amax(&p.dx));
                if !(jump <= JUMP_FACTOR * expected + JUMP_SLACK) {
                    return Err(TransferRefusal::Jump { s, jump, expected });
                }
            }
            out.push(p);
        }
        Ok(out)
    }

    /// The point at any `s`, seeded from the nearest grid point, with the jump test against it.
    fn point_near(&self, grid: &[LinePoint], s: f64) -> Result<LinePoint, TransferRefusal> {
        let n = grid.len() - 1;
        let k = ((s * n as f64).round() as usize).min(n);
        let g = &grid[k];
        let off = s - k as f64 / n as f64;
        let p = self.point(s, std::array::from_fn(|i| g.x[i] + off * g.dx[i]))?;
        let jump = amax(&std::array::from_fn(|i| p.x[i] - g.x[i]));
        let expected = off.abs() * amax(&g.dx).max(amax(&p.dx));
        if !(jump <= JUMP_FACTOR * expected + JUMP_SLACK) {
            return Err(TransferRefusal::Jump { s, jump, expected });
        }
        Ok(p)
    }
}

/// One evaluated instant of the motion.
#[derive(Debug, Clone, Copy)]
struct MotionPoint {
    t: f64,
    s: f64,
    sd: f64,
    sdd: f64,
    psi: MotorVector,
    psi_dot: MotorVector,
    tau: MotorVector,
    pd: PathDynamicsPoint,
}

/// The schedule of a TOPP-RA profile: one leg, constant acceleration per grid interval.
fn schedule_of(leg: &LegGrid, time: f64, x: &[f64], u: &[f64]) -> Schedule {
    let n = leg.intervals();
    let two_ds = 2.0 * leg.ds;
    let mut nodes = Vec::with_capacity(n + 1);
    let mut t = 0.0;
    for k in 0..=n {
        nodes.push(Node {
            t,
            s: if k == n { 1.0 } else { leg.s(k) },
            sd: x[k].sqrt(),
            sdd: if k < n { u[k] } else { 0.0 },
        });
        if k < n {
            t += two_ds / (x[k].sqrt() + x[k + 1].sqrt());
        }
    }
    if let Some(last) = nodes.last_mut() {
        last.t = time;
    }
    Schedule {
        cycle_time: time,
        legs: vec![LegTiming {
            nodes,
            interpolation: Interpolation::ConstantAcceleration,
        }],
    }
}

/// Table intervals `N - 1 = ceil(T / period)`, ignoring an excess of the format's consistency
/// tolerance (so rounding never adds a sample), at least 1.
fn intervals_for(duration_s: f64, period_s: f64) -> Result<usize, TransferRefusal> {
    let n = (duration_s / period_s * (1.0 - CONSISTENCY_TOLERANCE)).ceil();
    if !(n < TABLE_MAX_SAMPLES as f64) {
        return Err(TransferRefusal::TooLong {
            duration_s,
            samples: if n.is_finite() {
                n as usize + 1
            } else {
                usize::MAX
            },
            period_s,
        });
    }
    Ok((n as usize).max(1))
}

/// Plans the time-optimal transfer from `from_psi` to `to_psi` (motor angles, rad) along the
/// straight line in motor space, under `limits`, sampled at most `period_s` apart; checks it
/// and returns it as a motion table with id `table_id`.
///
/// The table's records are at `t_k = k h`, `h = T / (N - 1)`, the last at exactly `T`, with
/// `psi` exactly `from_psi` and `to_psi` there and `psi_dot = 0`; each sample's `tau_ff` is
/// `a s_ddot + b s_dot^2 + c` of its path record, with the acceleration of the motion inside
/// `[0, T]` (the first interval's at `t = 0`, the last one's at `T`).
///
/// Refuses, naming what and where: an end outside the position limits or not finite; a start
/// that is no pose of the robot (forward kinematics fails); a line through a singularity or out
/// of the workspace box; a static torque above the bound. The same pose at both ends (within
/// [`SAME_POSE_TOLERANCE_RAD`]) is [`TransferError::AlreadyThere`].
pub fn plan_transfer(
    robot: &Robot,
    limits: &TransferLimits,
    from_psi: MotorVector,
    to_psi: MotorVector,
    period_s: f64,
    table_id: u64,
) -> Result<Transfer, TransferError> {
    limits.check()?;
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(TransferError::Period { period_s });
    }
    let refuse = |reason| TransferError::Refused {
        from: from_psi,
        reason,
    };
    for (end, psi) in [
        (TransferEnd::Start, from_psi),
        (TransferEnd::Target, to_psi),
    ] {
        if !psi.iter().all(|v| v.is_finite()) {
            return Err(refuse(TransferRefusal::NotFinite { end, psi }));
        }
        for (motor, &value_rad) in psi.iter().enumerate() {
            let limit_rad = limits.position_limit_rad[motor];
            if !(limit_rad[0]..=limit_rad[1]).contains(&value_rad) {
                return Err(refuse(TransferRefusal::OutsidePositionLimit {
                    end,
                    motor,
                    value_rad,
                    limit_rad,
                }));
            }
        }
    }
    let d: MotorVector = std::array::from_fn(|j| to_psi[j] - from_psi[j]);
    if amax(&d) <= SAME_POSE_TOLERANCE_RAD {
        return Err(TransferError::AlreadyThere { to: to_psi });
    }
    let line = Line {
        robot,
        limits,
        from: from_psi,
        to: to_psi,
        d,
    };
    let grid = line.grid(TRANSFER_GRID_INTERVALS).map_err(refuse)?;
    let w = limits.torque_bound_nm();
    for (k, p) in grid.iter().enumerate() {
        for motor in 0..4 {
            if p.pd.c[motor].abs() > w[motor] {
                return Err(refuse(TransferRefusal::Holding {
                    s: k as f64 / TRANSFER_GRID_INTERVALS as f64,
                    motor,
                    tau_nm: p.pd.c[motor].abs(),
                    bound_nm: w[motor],
                }));
            }
        }
    }
    // |psi'_j| s_dot <= v_j on every motor that moves: one cap on x = s_dot^2 along the line.
    let v = limits.speed_bound_rad_s();
    let sd_max = (0..4)
        .filter(|&j| d[j] != 0.0)
        .map(|j| v[j] / d[j].abs())
        .fold(f64::INFINITY, f64::min);
    let cap = vec![sd_max * sd_max; grid.len()];
    let leg = LegGrid {
        ds: 1.0 / TRANSFER_GRID_INTERVALS as f64,
        points: grid.iter().map(|p| p.pd).collect(),
    };
    let mut scale = 1.0;
    let mut last_worst = None;
    for passes in 1..=MAX_BOUND_PASSES {
        let (time, x, u) = leg
            .time_optimal_profile(scale, &w, Some(&cap))
            .ok_or_else(|| refuse(TransferRefusal::Infeasible { bound_nm: w }))?;
        let schedule = schedule_of(&leg, time, &x, &u);
        let checked = check_motion(&line, &grid, &schedule, period_s).map_err(refuse)?;
        if checked.torque_use <= 1.0 {
            let table = motion_table(robot, &line, &checked, table_id).map_err(refuse)?;
            return Ok(Transfer {
                table,
                duration_s: time,
                torque_bound_nm: w,
                speed_bound_rad_s: v,
                peak: checked.peak,
                torque_use: checked.torque_use,
                speed_use: checked.speed_use,
                bound_scale: scale,
                passes,
                schedule,
            });
        }
        scale *= (1.0 - RETRY_MARGIN) / checked.torque_use;
        last_worst = Some(checked.worst);
    }
    let (t_s, s, motor, tau_nm) = last_worst.unwrap_or_default();
    Err(refuse(TransferRefusal::Torque {
        t_s,
        s,
        motor,
        tau_nm,
        bound_nm: w[motor],
    }))
}

/// A motion sampled for its table and checked on the finer grid.
struct CheckedMotion {
    duration_s: f64,
    period_s: f64,
    samples: Vec<MotionPoint>,
    peak: Peak,
    torque_use: f64,
    speed_use: f64,
    /// Where `torque_use` is reached: `(t, s, motor, |tau|)`.
    worst: (f64, f64, usize, f64),
}

/// Samples `schedule` at `h = T / (N - 1)` and checks every sample and
/// `TRANSFER_CHECK_OVERSAMPLING - 1` instants between two: the model (forward kinematics, round
/// trip, workspace, continuity), the position limits, the speed bound; records the torques'
/// use of the bound.
fn check_motion(
    line: &Line<'_>,
    grid: &[LinePoint],
    schedule: &Schedule,
    period_s: f64,
) -> Result<CheckedMotion, TransferRefusal> {
    let duration_s = schedule.cycle_time;
    let intervals = intervals_for(duration_s, period_s)?;
    let h = duration_s / intervals as f64;
    let os = TRANSFER_CHECK_OVERSAMPLING;
    let fine = intervals * os;
    let w = line.limits.torque_bound_nm();
    let v = line.limits.speed_bound_rad_s();
    let mut samples = Vec::with_capacity(intervals + 1);
    let mut peak = Peak {
        tau_nm: 0.0,
        motor: 0,
        t_s: 0.0,
    };
    let (mut torque_use, mut speed_use) = (0.0f64, 0.0f64);
    let mut worst = (0.0, 0.0, 0, 0.0);
    for i in 0..=fine {
        // Samples at exactly k h (the table's grid), the last at exactly T.
        let t = if i == fine {
            duration_s
        } else if i % os == 0 {
            (i / os) as f64 * h
        } else {
            i as f64 * h / os as f64
        };
        let st = schedule.state_at(t);
        let (s, sd) = if i == fine { (1.0, 0.0) } else { (st.s, st.sd) };
        let sdd = st.sdd;
        let p = line.point_near(grid, s)?;
        let psi = line.psi(s);
        let psi_dot: MotorVector = std::array::from_fn(|j| line.d[j] * sd);
        let tau: MotorVector =
            std::array::from_fn(|j| p.pd.a[j] * sdd + p.pd.b[j] * sd * sd + p.pd.c[j]);
        for motor in 0..4 {
            let limit_rad = line.limits.position_limit_rad[motor];
            if !(limit_rad[0]..=limit_rad[1]).contains(&psi[motor]) {
                return Err(TransferRefusal::Position {
                    t_s: t,
                    s,
                    motor,
                    value_rad: psi[motor],
                    limit_rad,
                });
            }
            let speed = psi_dot[motor].abs();
            speed_use = speed_use.max(speed / v[motor]);
            // The cap holds x <= (v / |psi'|)^2 exactly at the grid points and x is linear in
            // s between them; 1e-9 is rounding.
            if !(speed <= v[motor] * (1.0 + 1e-9)) {
                return Err(TransferRefusal::Speed {
                    t_s: t,
                    s,
                    motor,
                    speed_rad_s: speed,
                    bound_rad_s: v[motor],
                });
            }
            let mag = tau[motor].abs();
            let used = mag / w[motor];
            if !used.is_finite() {
                return Err(TransferRefusal::Model {
                    s,
                    error: ModelError::NotFinite {
                        what: "torque",
                        value: tau,
                    },
                });
            }
            if used > torque_use {
                torque_use = used;
                worst = (t, s, motor, mag);
            }
            if mag > peak.tau_nm {
                peak = Peak {
                    tau_nm: mag,
                    motor,
                    t_s: t,
                };
            }
        }
        if i % os == 0 || i == fine {
            samples.push(MotionPoint {
                t,
                s,
                sd,
                sdd,
                psi,
                psi_dot,
                tau,
                pd: p.pd,
            });
        }
    }
    Ok(CheckedMotion {
        duration_s,
        period_s: h,
        samples,
        peak,
        torque_use,
        speed_use,
        worst,
    })
}

/// The motion table of checked samples.
fn motion_table(
    robot: &Robot,
    line: &Line<'_>,
    m: &CheckedMotion,
    table_id: u64,
) -> Result<LookupTable, TransferRefusal> {
    let records = m
        .samples
        .iter()
        .map(|i| TableRecord {
            t_s: i.t,
            psi: i.psi,
            psi_dot: i.psi_dot,
            tau_ff: i.tau,
        })
        .collect();
    let path = m
        .samples
        .iter()
        .map(|i| PathRecord {
            s: i.s,
            s_dot: i.sd,
            s_ddot: i.sdd,
            dpsi_ds: line.d,
            a: i.pd.a,
            b: i.pd.b,
            c: i.pd.c,
        })
        .collect();
    let header = TableHeader {
        method: TableMethod::Optimal,
        model_hash: robot.model_hash(),
        frequency_hz: 1.0 / m.duration_s,
        cycle_time_s: m.duration_s,
        sample_period_s: m.period_s,
        table_id,
    };
    LookupTable::with_path(header, TableKind::Motion, records, path).map_err(TransferRefusal::Table)
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::adept_cycle;
    use crate::model::test_robot;

    /// The table period of the shipped cell: a quarter of its 2 ms executor period, as
    /// `pmc plan --out` and the transfer commands sample.
    const PERIOD_S: f64 = 0.0005;

    fn limits() -> (pmc_config::PmcConfig, TransferLimits) {
        let cfg = test_robot::config();
        let cell = CellConfig::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/cell.toml"),
        )
        .expect("rt-config/cell.toml loads");
        let limits = TransferLimits::from_cell(&cell, &cfg.workspace);
        (cfg, limits)
    }

    /// The Adept cycle's first sample: the pick pose's motor angles.
    fn adept_start(cfg: &pmc_config::PmcConfig) -> MotorVector {
        let cycle = adept_cycle(&cfg.adept, 1.0);
        let x = cycle.legs[0].path.point(0.0).x;
        cfg.robot.inverse_kinematics(&x).unwrap()
    }

    fn rel(a: f64, b: f64, scale: f64) -> f64 {
        (a - b).abs() / scale.max(1e-300)
    }

    #[test]
    fn a_transfer_to_the_adept_start_is_time_optimal_checked_and_matches_the_model() {
        let (cfg, limits) = limits();
        let to = adept_start(&cfg);
        let from = to.map(|v| v + 0.3);
        let tr = plan_transfer(&cfg.robot, &limits, from, to, PERIOD_S, 42).unwrap();
        let table = &tr.table;
        let (h, recs) = (table.header(), table.records());
        let path = table.path().expect("a v2 table has path data");
        let n = recs.len();
        println!(
            "transfer 0.3 rad/motor -> Adept start: T = {:.6} s, {n} samples, peak {:.6} N m on \
             {} at t = {:.6} s, bound {:.4} N m, torque use {:.9}, speed use {:.4}, scale {:.9}, \
             {} passes",
            tr.duration_s,
            tr.peak.tau_nm,
            crate::MOTOR_NAMES[tr.peak.motor],
            tr.peak.t_s,
            tr.torque_bound_nm[tr.peak.motor],
            tr.torque_use,
            tr.speed_use,
            tr.bound_scale,
            tr.passes
        );
        assert_eq!(table.kind(), TableKind::Motion);
        assert_eq!(h.method, TableMethod::Optimal);
        assert_eq!(h.table_id, 42);
        assert_eq!(h.model_hash, cfg.robot.model_hash());
        assert_eq!(h.cycle_time_s, tr.duration_s);
        assert!(h.sample_period_s <= PERIOD_S);
        assert_eq!(recs[n - 1].t_s, tr.duration_s);
        assert!(((n - 1) as f64 * h.sample_period_s - tr.duration_s).abs() < 1e-12);
        // Starts and ends at rest, at the two poses exactly.
        assert_eq!(recs[0].psi, from);
        assert_eq!(recs[n - 1].psi, to);
        assert_eq!(recs[0].t_s, 0.0);
        for k in [0, n - 1] {
            assert_eq!(recs[k].psi_dot, [0.0; 4]);
            assert_eq!(path[k].s_dot, 0.0);
        }
        assert_eq!((path[0].s, path[n - 1].s), (0.0, 1.0));
        let w = limits.torque_bound_nm();
        let v = limits.speed_bound_rad_s();
        assert_eq!(tr.torque_bound_nm, w);
        let mut touches = 0.0f64;
        let mut guess = ForwardKinematicsOptions::default().guess;
        let mut worst_id = 0.0f64;
        let mut worst_abc = 0.0f64;
        for (k, (r, p)) in recs.iter().zip(path).enumerate() {
            let scale = r.tau_ff.iter().fold(0.0f64, |m, t| m.max(t.abs()));
            for j in 0..4 {
                assert!(
                    r.tau_ff[j].abs() <= w[j] + 1e-9,
                    "sample {k}: {:?}",
                    r.tau_ff
                );
                assert!(r.psi_dot[j].abs() <= v[j] * (1.0 + 1e-9));
                touches = touches.max(r.tau_ff[j].abs() / w[j]);
                // The path columns reproduce the torque and the speed.
                let abc = p.a[j] * p.s_ddot + p.b[j] * p.s_dot * p.s_dot + p.c[j];
                worst_abc = worst_abc.max(rel(abc, r.tau_ff[j], scale));
                assert_eq!(p.dpsi_ds[j], to[j] - from[j]);
                assert!(rel(p.dpsi_ds[j] * p.s_dot, r.psi_dot[j], v[j]) <= 1e-12);
            }
            // The independent check: the full inverse dynamics of the pose trajectory.
            let opts = ForwardKinematicsOptions {
                guess,
                ..ForwardKinematicsOptions::default()
            };
            let x = cfg.robot.forward_kinematics(&r.psi, &opts).unwrap();
            guess = x;
            let rest = cfg.robot.motor_equations(&x, &[0.0; 4]).unwrap();
            let x_dot = rest.pose_velocity(&r.psi_dot).unwrap();
            let moving = cfg.robot.motor_equations(&x, &x_dot).unwrap();
            let psi_ddot = p.dpsi_ds.map(|d| d * p.s_ddot);
            let x_ddot = moving.pose_acceleration(&psi_ddot).unwrap();
            let tau = cfg.robot.inverse_dynamics(&x, &x_dot, &x_ddot).unwrap();
            for j in 0..4 {
                worst_id = worst_id.max(rel(tau[j], r.tau_ff[j], scale));
            }
        }
        println!(
            "residuals: a s_ddot + b s_dot^2 + c vs tau_ff {worst_abc:.3e}, inverse dynamics \
             vs tau_ff {worst_id:.3e} (relative to the sample's largest |tau|); largest sample \
             |tau_j| / bound_j {touches:.6}"
        );
        assert!(worst_abc <= 1e-9, "{worst_abc:e}");
        assert!(worst_id <= 1e-6, "{worst_id:e}");
        // Time-optimal: the profile rides the bound, and a lower bound takes longer.
        assert!(touches >= 0.99, "largest |tau| / bound = {touches}");
        assert!(tr.torque_use <= 1.0 && tr.torque_use >= touches);
        let lower = TransferLimits {
            torque_fraction: limits.torque_fraction * 0.95,
            ..limits
        };
        let slow = plan_transfer(&cfg.robot, &lower, from, to, PERIOD_S, 42).unwrap();
        println!(
            "with a 5 % lower bound: T = {:.6} s (+{:.3} %)",
            slow.duration_s,
            (slow.duration_s / tr.duration_s - 1.0) * 100.0
        );
        assert!(slow.duration_s > tr.duration_s);
        // The executor's own checks pass.
        let cell = CellConfig::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/cell.toml"),
        )
        .unwrap();
        assert_eq!(
            pmc_table::validate_for_cell(table, &cell, cfg.robot.model_hash()),
            Ok(())
        );
    }

    /// The largest |setpoint - motion| over 16 instants per table interval: `psi` (rad),
    /// `psi_dot` (rad/s), `tau_ff` against the full inverse dynamics (N m).
    fn interpolation_error(cfg: &pmc_config::PmcConfig, tr: &Transfer) -> [f64; 3] {
        let table = &tr.table;
        let recs = table.records();
        let (from, to) = (recs[0].psi, recs[recs.len() - 1].psi);
        let d: MotorVector = std::array::from_fn(|j| to[j] - from[j]);
        let fine = 16 * (recs.len() - 1);
        let mut e = [0.0f64; 3];
        let mut guess = ForwardKinematicsOptions::default().guess;
        for i in 0..=fine {
            let t = tr.duration_s * i as f64 / fine as f64;
            let st = tr.schedule.state_at(t);
            let (s, sd) = if i == fine { (1.0, 0.0) } else { (st.s, st.sd) };
            let psi: MotorVector = std::array::from_fn(|j| from[j] + s * d[j]);
            let psi_dot = d.map(|v| v * sd);
            let opts = ForwardKinematicsOptions {
                guess,
                ..ForwardKinematicsOptions::default()
            };
            let x = cfg.robot.forward_kinematics(&psi, &opts).unwrap();
            guess = x;
            let rest = cfg.robot.motor_equations(&x, &[0.0; 4]).unwrap();
            let x_dot = rest.pose_velocity(&psi_dot).unwrap();
            let moving = cfg.robot.motor_equations(&x, &x_dot).unwrap();
            let x_ddot = moving.pose_acceleration(&d.map(|v| v * st.sdd)).unwrap();
            let tau = cfg.robot.inverse_dynamics(&x, &x_dot, &x_ddot).unwrap();
            let sp = table.setpoint_at(t);
            for j in 0..4 {
                e[0] = e[0].max((sp.psi[j] - psi[j]).abs());
                e[1] = e[1].max((sp.psi_dot[j] - psi_dot[j]).abs());
                e[2] = e[2].max((sp.tau_ff[j] - tau[j]).abs());
            }
        }
        e
    }

    #[test]
    fn the_tables_interpolation_follows_the_motion_between_samples() {
        let (cfg, limits) = limits();
        let to = adept_start(&cfg);
        let cycle = adept_cycle(&cfg.adept, 1.0);
        let place = cfg
            .robot
            .inverse_kinematics(&cycle.legs[0].path.point(1.0).x)
            .unwrap();
        for (name, from) in [("0.3 rad", to.map(|v| v + 0.3)), ("place", place)] {
            let tr = plan_transfer(&cfg.robot, &limits, from, to, PERIOD_S, 1).unwrap();
            let [psi, psi_dot, tau] = interpolation_error(&cfg, &tr);
            let v = amax(&tr.speed_bound_rad_s);
            println!(
                "{name} -> Adept start: setpoint vs motion between samples: psi {psi:.2e} rad, \
                 psi_dot {psi_dot:.2e} rad/s, tau_ff {tau:.3} N m (bound {:.2} N m)",
                tr.torque_bound_nm[0]
            );
            // The bang-bang torque jumps inside an interval, which a linear tau_ff cannot follow;
            // the Hermite position and speed follow the C1 motion closely.
            assert!(psi < 1e-3, "{name}: psi error {psi:e} rad");
            assert!(
                psi_dot < 0.02 * v,
                "{name}: psi_dot error {psi_dot:e} rad/s"
            );
        }
    }

    #[test]
    fn a_long_transfer_rides_the_speed_limit() {
        let (cfg, limits) = limits();
        let to = adept_start(&cfg);
        // The place pose: tens of rad on every motor.
        let cycle = adept_cycle(&cfg.adept, 1.0);
        let from = cfg
            .robot
            .inverse_kinematics(&cycle.legs[0].path.point(1.0).x)
            .unwrap();
        let free = plan_transfer(&cfg.robot, &limits, from, to, PERIOD_S, 1).unwrap();
        let slow_limits = TransferLimits {
            speed_limit_rad_s: [100.0; 4],
            ..limits
        };
        let capped = plan_transfer(&cfg.robot, &slow_limits, from, to, PERIOD_S, 1).unwrap();
        println!(
            "place -> pick: T = {:.6} s (speed use {:.4}, torque use {:.6}); at 100 rad/s: T = \
             {:.6} s (speed use {:.9}, torque use {:.6})",
            free.duration_s,
            free.speed_use,
            free.torque_use,
            capped.duration_s,
            capped.speed_use,
            capped.torque_use
        );
        assert!(capped.duration_s > free.duration_s);
        assert!(capped.speed_use > 0.999 && capped.speed_use <= 1.0 + 1e-9);
        let v = slow_limits.speed_bound_rad_s();
        for r in capped.table.records() {
            for j in 0..4 {
                assert!(r.psi_dot[j].abs() <= v[j] * (1.0 + 1e-9));
            }
        }
    }

    #[test]
    fn a_start_outside_the_limits_or_no_pose_of_the_robot_is_refused_with_the_reason() {
        let (cfg, limits) = limits();
        let to = adept_start(&cfg);
        let mut from = to;
        from[0] = 300.0;
        let e = plan_transfer(&cfg.robot, &limits, from, to, PERIOD_S, 1).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(
                e,
                TransferError::Refused {
                    reason: TransferRefusal::OutsidePositionLimit {
                        end: TransferEnd::Start,
                        motor: 0,
                        ..
                    },
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(
            text.starts_with("no checked motion from psi = (300.000000, ")
                && text.contains(
                    "the start pose has motor 0 (psi_1L) psi = 300.000000 rad, outside \
                     drives.position-limit-rad [-40, 225] rad"
                ),
            "{text}"
        );
        // theta1 2.5 rad further: the elbow cannot reach the collar (inside every motor's
        // limits, but no pose of the robot).
        let from = [to[0] + 75.0, to[1] + 75.0, to[2], to[3]];
        let e = plan_transfer(&cfg.robot, &limits, from, to, PERIOD_S, 1).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(
                e,
                TransferError::Refused {
                    reason: TransferRefusal::Model {
                        s: 0.0,
                        error: ModelError::ForwardKinematics { .. }
                    },
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(
            text.contains("at the start pose (s = 0): forward kinematics did not converge"),
            "{text}"
        );
        // A target of the same pose: nothing to move.
        let e = plan_transfer(&cfg.robot, &limits, to, to, PERIOD_S, 1).unwrap_err();
        assert_eq!(e, TransferError::AlreadyThere { to });
        assert!(e.to_string().starts_with("already there"));
        let e = plan_transfer(&cfg.robot, &limits, from, to, 0.0, 1).unwrap_err();
        assert!(matches!(e, TransferError::Period { .. }));
        let bad = TransferLimits {
            torque_fraction: 1.5,
            ..limits
        };
        let e = plan_transfer(&cfg.robot, &bad, from, to, PERIOD_S, 1).unwrap_err();
        assert!(matches!(e, TransferError::BadLimits { .. }));
    }

    #[test]
    fn holding_above_the_bound_is_refused_naming_the_motor() {
        let (cfg, limits) = limits();
        let to = adept_start(&cfg);
        let from = to.map(|v| v + 0.3);
        // A bound below the static torque (about 0.047 N m at the pick).
        let weak = TransferLimits {
            peak_torque_nm: [0.04; 4],
            ..limits
        };
        let e = plan_transfer(&cfg.robot, &weak, from, to, PERIOD_S, 1).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("holding the robot needs |tau| = "), "{text}");
    }
}
