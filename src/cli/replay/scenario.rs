//! `pmc replay --power-on-rad P --stop-on-path-at-s T`: the operator's day in one run
//! (docs/replay.md, "The operator's day").
//!
//! The drives power on at `P`, the executor holds there with no table; replay plans the
//! transfer to TABLE's start (pmc-model's `plan_transfer`, the limits `pmc move-to-start`
//! plans with), publishes it and then TABLE, which the executor takes once the motion ended
//! at rest at TABLE's start. `T` seconds into TABLE (by its ticks) replay sends a controlled
//! stop on the path, waits for the telemetry's `PATH_STOPPED`, holds [`HOLD_S`], resumes, and
//! ends the run once TABLE's `--cycles` are done (a stop at the last cycle's end, then SIGTERM
//! to the executor, which then stops the drives in order).
//!
//! Pure parts, tested below: the option checks ([`ScenarioOptions::check`]), the telemetry
//! figures ([`ScenarioTrace`]) and the distance of the plate from the table's path
//! ([`path_deviation`]). The edge: [`ScenarioRun`] plans and publishes on a worker thread and
//! sends each command on a thread of its own, so that the caller keeps draining telemetry.

use std::path::Path;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pmc_config::{CellConfig, PmcConfig, WorkspaceBox};
use pmc_model::{
    ForwardKinematicsOptions, Kinematics, MOTOR_NAMES, ModelError, MotorVector, Pose, Robot,
    TransferError, TransferLimits, plan_transfer,
};
use pmc_proto::table::TableKind;
use pmc_proto::telemetry::{
    PATH_MOTION_DONE, PATH_ON_SCHEDULE, PATH_RESUMING, PATH_STOPPED, PATH_STOPPING,
};
use pmc_rt::{
    ControlCommand, ControlReply, FLAG_ENABLING, FLAG_FAULT, FLAG_OPERATION_ENABLED,
    FLAG_QUICK_STOP, FLAG_STOPPING, FLAG_TABLE_ACTIVE, TelemetrySample, path_state_name,
    publish_table, send_control,
};
use pmc_table::{LookupTable, validate_for_cell};

use super::super::publish::PUBLISH_TIMEOUT_MS;

/// How long the robot is held at rest on the path before the resume (s).
pub(super) const HOLD_S: f64 = 0.2;

/// Transfer table samples per executor period, as `pmc move-to-start` samples (its
/// `TRANSFER_TABLE_OVERSAMPLING`, private to src/cli/transfer.rs): the transfer's torque is
/// bang-bang and changes within a period.
const TRANSFER_OVERSAMPLING: f64 = 4.0;

/// Fine-grid points per table sample interval on which the table's path is laid out for
/// [`path_deviation`].
pub(super) const PATH_GRID_PER_SAMPLE: usize = 20;

/// The wait for the executor to hold with no table, from the start of the run: its start-up
/// (boot-up wait up to 3 s, the SDO configuration, enabling up to 2 s) under a loaded guest.
const HOLD_WAIT: Duration = Duration::from_secs(30);

/// Slack of the whole run beyond the planned motion and TABLE's cycles.
const RUN_SLACK: Duration = Duration::from_secs(20);

/// How long a command's answer may take ([`pmc_rt::CONTROL_TIMEOUT_MS`]).
const CONTROL_TIMEOUT: Duration = Duration::from_millis(pmc_rt::CONTROL_TIMEOUT_MS);

/// Error of [`ScenarioOptions::check`]: a bad `--power-on-rad` or `--stop-on-path-at-s`, named
/// with its value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(super) enum ScenarioOptionError {
    /// Not four angles.
    #[error(
        "--power-on-rad {value}: takes four motor angles in rad ({}), not {count}",
        MOTOR_NAMES.join(", ")
    )]
    PowerOnCount {
        /// The option's values, comma-separated.
        value: String,
        /// How many there were.
        count: usize,
    },
    /// An angle that is NaN or infinite.
    #[error("--power-on-rad {value}: {motor} = {angle} is not a finite angle in rad")]
    PowerOnNotFinite {
        /// The option's values.
        value: String,
        /// The motor's name.
        motor: &'static str,
        /// Its angle.
        angle: f64,
    },
    /// An angle outside the cell's position limits.
    #[error(
        "--power-on-rad {value}: {motor} = {angle} rad is outside drives.position-limit-rad \
         [{}, {}] rad of {cell}", limit[0], limit[1]
    )]
    PowerOnOutsideLimits {
        /// The option's values.
        value: String,
        /// The motor's name.
        motor: &'static str,
        /// Its angle (rad).
        angle: f64,
        /// The limits (rad).
        limit: [f64; 2],
        /// The cell file.
        cell: String,
    },
    /// A stop time that is negative, NaN or infinite.
    #[error("--stop-on-path-at-s {0}: must be a finite number of seconds, at least 0")]
    StopTimeInvalid(f64),
    /// A stop time at or after the end of the run.
    #[error(
        "--stop-on-path-at-s {at_s}: beyond the run: --cycles {cycles} of {table}'s \
         {cycle_s} s cycle end {run_s} s after it starts"
    )]
    StopTimeBeyondRun {
        /// The stop time (s).
        at_s: f64,
        /// --cycles.
        cycles: u64,
        /// The table file.
        table: String,
        /// Its cycle time (s).
        cycle_s: f64,
        /// cycles x cycle time (s).
        run_s: f64,
    },
    /// A table without path data cannot be stopped on its path.
    #[error(
        "--stop-on-path-at-s: {table} has no path data (table format v1): the executor can stop \
         it only at its cycle's end, not on the path; plan it again with pmc plan"
    )]
    StopNoPathData {
        /// The table file.
        table: String,
    },
}

/// The scenario's options, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ScenarioOptions {
    /// The drives' power-on angles (rad), `--power-on-rad`.
    pub power_on_rad: Option<MotorVector>,
    /// Seconds after TABLE's start to stop on the path, `--stop-on-path-at-s`.
    pub stop_at_s: Option<f64>,
}

impl ScenarioOptions {
    /// Checks the two options against the cell and the table; `None` if neither is given (the
    /// plain replay).
    pub fn check(
        power_on_rad: Option<&[f64]>,
        stop_at_s: Option<f64>,
        cell: &CellConfig,
        cell_file: &Path,
        table: &LookupTable,
        table_file: &Path,
        cycles: u64,
    ) -> Result<Option<Self>, ScenarioOptionError> {
        if power_on_rad.is_none() && stop_at_s.is_none() {
            return Ok(None);
        }
        let power_on_rad = power_on_rad
            .map(|v| check_power_on(v, cell, cell_file))
            .transpose()?;
        if let Some(t) = stop_at_s {
            if !(t.is_finite() && t >= 0.0) {
                return Err(ScenarioOptionError::StopTimeInvalid(t));
            }
            let cycle_s = table.header().cycle_time_s;
            let run_s = cycles as f64 * cycle_s;
            if t >= run_s {
                return Err(ScenarioOptionError::StopTimeBeyondRun {
                    at_s: t,
                    cycles,
                    table: table_file.display().to_string(),
                    cycle_s,
                    run_s,
                });
            }
            if table.path().is_none() {
                return Err(ScenarioOptionError::StopNoPathData {
                    table: table_file.display().to_string(),
                });
            }
        }
        Ok(Some(Self {
            power_on_rad,
            stop_at_s,
        }))
    }
}

/// `--power-on-rad`: four finite angles within the cell's position limits.
fn check_power_on(
    v: &[f64],
    cell: &CellConfig,
    cell_file: &Path,
) -> Result<MotorVector, ScenarioOptionError> {
    let value = v.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
    let psi: MotorVector = v
        .try_into()
        .map_err(|_| ScenarioOptionError::PowerOnCount {
            value: value.clone(),
            count: v.len(),
        })?;
    for (j, &angle) in psi.iter().enumerate() {
        let motor = MOTOR_NAMES[j];
        if !angle.is_finite() {
            return Err(ScenarioOptionError::PowerOnNotFinite {
                value,
                motor,
                angle,
            });
        }
        let limit = cell.drives[j].position_limit_rad;
        if !(limit[0]..=limit[1]).contains(&angle) {
            return Err(ScenarioOptionError::PowerOnOutsideLimits {
                value,
                motor,
                angle,
                limit,
                cell: cell_file.display().to_string(),
            });
        }
    }
    Ok(psi)
}

/// `(a, b, c, d) rad`.
fn angles(psi: &MotorVector) -> String {
    format!(
        "({:.6}, {:.6}, {:.6}, {:.6}) rad",
        psi[0], psi[1], psi[2], psi[3]
    )
}

/// What the scenario's telemetry shows, sample by sample (in tick order). Pure: the driver
/// tells it when it sent the stop and the resume.
#[derive(Debug, Clone)]
pub(super) struct ScenarioTrace {
    /// TABLE's id.
    table_id: u64,
    /// The first one-shot motion other than TABLE the executor streamed: the transfer.
    transfer_id: Option<u64>,
    /// First and last tick of the transfer's motion (its id, not yet `PATH_MOTION_DONE`).
    transfer_ticks: Option<(u64, u64)>,
    /// The transfer was seen at rest at its end (`PATH_MOTION_DONE`).
    transfer_done: bool,
    /// First tick of TABLE.
    table_first_tick: Option<u64>,
    /// TABLE's cycles completed, at its latest tick.
    table_cycle: u64,
    /// The tick of the latest sample when the stop was sent.
    stop_sent_tick: Option<u64>,
    /// First tick with `PATH_STOPPING` after the stop was sent, and its `path_s`.
    stopping: Option<(u64, f64)>,
    /// First tick with `PATH_STOPPED` after that, and its `path_s`.
    stopped: Option<(u64, f64)>,
    /// Path parameter covered from `stopping` on.
    stop_distance: f64,
    last_stop_s: f64,
    /// Per motor, the least `margin_nm` from `stopping` to `stopped`.
    stop_margin_nm: [f64; 4],
    /// TABLE's setpoints (`psi_set_rad`) from the stop command to `stopped`.
    stop_points: Vec<MotorVector>,
    /// The tick of the latest sample when the resume was sent.
    resume_sent_tick: Option<u64>,
    /// First tick with `PATH_RESUMING` after that.
    resuming: Option<u64>,
    /// First tick after the resume on the schedule at the override, and TABLE's cycle then.
    back_on_schedule: Option<(u64, u64)>,
    /// TABLE completed a cycle after `back_on_schedule`.
    cycle_after_resume: bool,
    /// The latest sample.
    last: Option<TelemetrySample>,
}

/// The figures of a scenario's telemetry, in ticks and path parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TraceFigures {
    /// Ticks of the transfer's motion (first to last inclusive).
    pub transfer_ticks: Option<u64>,
    /// Ticks from TABLE's first to the latest sample when the stop was sent.
    pub stop_command_ticks: Option<u64>,
    /// Ticks from TABLE's first to the first `PATH_STOPPING`: the command's way to the loop.
    pub stop_start_ticks: Option<u64>,
    /// Ticks from the first `PATH_STOPPING` to the first `PATH_STOPPED`.
    pub stop_ticks: Option<u64>,
    /// Path parameter covered in that time.
    pub stop_distance: Option<f64>,
    /// Ticks from the first `PATH_RESUMING` to the first on the schedule again.
    pub resume_ticks: Option<u64>,
    /// Per motor, the least margin from stopping to stopped (N m).
    pub stop_margin_nm: Option<[f64; 4]>,
    /// Back on the schedule at the override after the resume, and a cycle of TABLE completed
    /// since.
    pub resumed: bool,
}

impl ScenarioTrace {
    /// An empty trace of TABLE `table_id`.
    pub fn new(table_id: u64) -> Self {
        Self {
            table_id,
            transfer_id: None,
            transfer_ticks: None,
            transfer_done: false,
            table_first_tick: None,
            table_cycle: 0,
            stop_sent_tick: None,
            stopping: None,
            stopped: None,
            stop_distance: 0.0,
            last_stop_s: 0.0,
            stop_margin_nm: [f64::INFINITY; 4],
            stop_points: Vec::new(),
            resume_sent_tick: None,
            resuming: None,
            back_on_schedule: None,
            cycle_after_resume: false,
            last: None,
        }
    }

    /// The next sample.
    pub fn add(&mut self, s: &TelemetrySample) {
        self.last = Some(*s);
        let active = s.flags & FLAG_TABLE_ACTIVE != 0 && s.table_id != 0;
        if active
            && s.table_id != self.table_id
            && self.transfer_id.is_none()
            && s.table_kind == TableKind::Motion.code()
        {
            self.transfer_id = Some(s.table_id);
        }
        if active && Some(s.table_id) == self.transfer_id {
            if s.path_state == PATH_MOTION_DONE {
                self.transfer_done = true;
            } else {
                let first = self.transfer_ticks.map_or(s.tick, |t| t.0);
                self.transfer_ticks = Some((first, s.tick));
            }
        }
        if !(active && s.table_id == self.table_id) {
            return;
        }
        self.table_first_tick.get_or_insert(s.tick);
        self.table_cycle = s.table_cycle;
        if self.stop_sent_tick.is_some() && self.stopped.is_none() {
            self.stop_points.push(s.psi_set_rad);
            if self.stopping.is_none() && s.path_state == PATH_STOPPING {
                self.stopping = Some((s.tick, s.path_s));
                self.last_stop_s = s.path_s;
            }
            if self.stopping.is_some() {
                for (m, v) in self.stop_margin_nm.iter_mut().zip(s.margin_nm) {
                    *m = m.min(v);
                }
                // The path parameter wraps to 0 at a cycle's end (at rest there): count the
                // part after the wrap.
                let ds = s.path_s - self.last_stop_s;
                self.stop_distance += if ds >= 0.0 { ds } else { s.path_s };
                self.last_stop_s = s.path_s;
                if s.path_state == PATH_STOPPED {
                    self.stopped = Some((s.tick, s.path_s));
                }
            }
        }
        if self.resume_sent_tick.is_some() {
            if self.resuming.is_none() && s.path_state == PATH_RESUMING {
                self.resuming = Some(s.tick);
            }
            if self.back_on_schedule.is_none()
                && s.path_state == PATH_ON_SCHEDULE
                && s.speed_rate == s.speed_override
            {
                self.back_on_schedule = Some((s.tick, s.table_cycle));
            }
            if self
                .back_on_schedule
                .is_some_and(|(_, c)| s.table_cycle > c)
            {
                self.cycle_after_resume = true;
            }
        }
    }

    /// The stop was sent after the latest sample.
    pub fn stop_sent(&mut self) {
        self.stop_sent_tick = Some(self.last.map_or(0, |s| s.tick));
    }

    /// The resume was sent after the latest sample.
    pub fn resume_sent(&mut self) {
        self.resume_sent_tick = Some(self.last.map_or(0, |s| s.tick));
    }

    /// The latest sample.
    pub fn last(&self) -> Option<&TelemetrySample> {
        self.last.as_ref()
    }

    /// The setpoints from the stop command to rest.
    pub fn stop_points(&self) -> &[MotorVector] {
        &self.stop_points
    }

    /// The transfer's table id, as the telemetry showed it.
    pub fn transfer_id(&self) -> Option<u64> {
        self.transfer_id
    }

    /// Whether the transfer was seen at rest at its end.
    pub fn transfer_done(&self) -> bool {
        self.transfer_done
    }

    /// The figures so far.
    pub fn figures(&self) -> TraceFigures {
        let stop_ticks = match (self.stopping, self.stopped) {
            (Some(a), Some(b)) => Some(b.0 - a.0),
            _ => None,
        };
        TraceFigures {
            transfer_ticks: self.transfer_ticks.map(|(a, b)| b - a + 1),
            stop_command_ticks: self
                .stop_sent_tick
                .zip(self.table_first_tick)
                .map(|(s, t)| s.saturating_sub(t)),
            stop_start_ticks: self
                .stopping
                .zip(self.table_first_tick)
                .map(|((s, _), t)| s.saturating_sub(t)),
            stop_ticks,
            stop_distance: stop_ticks.map(|_| self.stop_distance),
            resume_ticks: self
                .resuming
                .zip(self.back_on_schedule)
                .map(|(a, (b, _))| b.saturating_sub(a)),
            stop_margin_nm: stop_ticks.map(|_| self.stop_margin_nm),
            resumed: self.back_on_schedule.is_some() && self.cycle_after_resume,
        }
    }
}

/// How far poses lie from a table's path (the largest over the poses, each figure on its own).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct PathDeviation {
    /// The residual's largest coordinate, `max(|dx|, |dy|, |dz|, |dphi|)` (m or rad).
    pub max_norm: f64,
    /// The residual's length in x, y, z (m).
    pub xyz_m: f64,
    /// The residual in phi (rad).
    pub phi_rad: f64,
}

/// The plate's distance from `table`'s path, for each of `points` (motor angles, by the
/// forward kinematics of `robot`): the table's own positions over the table times
/// `[t0_s, t1_s]`, sampled [`PATH_GRID_PER_SAMPLE`] times per sample interval
/// (`table.setpoint_at`) and joined into a polyline in pose space (x, y, z, phi); each point's
/// residual is its difference from the nearest point of that polyline (nearest by the
/// Euclidean length over the four coordinates). The polyline's chords lie within
/// `l^2 / (8 R)` of the curve (`l` the grid's spacing, `R` the curve's radius): 1e-7 m at the
/// 1 Hz cycle's 2.5 ms samples.
pub(super) fn path_deviation(
    robot: &Robot,
    table: &LookupTable,
    t0_s: f64,
    t1_s: f64,
    points: &[MotorVector],
) -> Result<PathDeviation, ModelError> {
    let h = table.header().sample_period_s;
    let intervals = (((t1_s - t0_s) / h).max(0.0) * PATH_GRID_PER_SAMPLE as f64).ceil() as usize;
    let intervals = intervals.max(1);
    let mut guess = ForwardKinematicsOptions::default().guess;
    let mut grid: Vec<(MotorVector, Pose)> = Vec::with_capacity(intervals + 1);
    for i in 0..=intervals {
        let t = t0_s + (t1_s - t0_s) * i as f64 / intervals as f64;
        let psi = table.setpoint_at(t).psi;
        let x = fk(robot, &psi, guess)?;
        guess = x;
        grid.push((psi, x));
    }
    let mut dev = PathDeviation::default();
    for psi in points {
        // The guess: the grid pose whose motor angles are nearest.
        let near = grid
            .iter()
            .min_by(|a, b| motor_distance2(&a.0, psi).total_cmp(&motor_distance2(&b.0, psi)))
            .map_or(guess, |g| g.1);
        let x = fk(robot, psi, near)?;
        let r = nearest_residual(&grid, &x);
        dev.max_norm = dev.max_norm.max(r.iter().fold(0.0, |m, v| m.max(v.abs())));
        dev.xyz_m = dev
            .xyz_m
            .max((r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt());
        dev.phi_rad = dev.phi_rad.max(r[3].abs());
    }
    Ok(dev)
}

fn fk(robot: &Robot, psi: &MotorVector, guess: Pose) -> Result<Pose, ModelError> {
    let opts = ForwardKinematicsOptions {
        guess,
        ..ForwardKinematicsOptions::default()
    };
    robot.forward_kinematics(psi, &opts)
}

fn motor_distance2(a: &MotorVector, b: &MotorVector) -> f64 {
    (0..4).map(|j| (a[j] - b[j]).powi(2)).sum()
}

/// `x` minus its nearest point on the polyline through the grid's poses.
fn nearest_residual(grid: &[(MotorVector, Pose)], x: &Pose) -> [f64; 4] {
    let dot = |a: &[f64; 4], b: &[f64; 4]| (0..4).map(|i| a[i] * b[i]).sum::<f64>();
    let mut best = [f64::INFINITY; 4];
    let mut best2 = f64::INFINITY;
    let mut consider = |r: [f64; 4]| {
        let e2 = dot(&r, &r);
        if e2 < best2 {
            best2 = e2;
            best = r;
        }
    };
    if let [(_, only)] = grid {
        consider(std::array::from_fn(|i| x[i] - only[i]));
    }
    for w in grid.windows(2) {
        let (a, b) = (w[0].1, w[1].1);
        let d: [f64; 4] = std::array::from_fn(|i| b[i] - a[i]);
        let ax: [f64; 4] = std::array::from_fn(|i| x[i] - a[i]);
        let dd = dot(&d, &d);
        let u = if dd > 0.0 {
            (dot(&ax, &d) / dd).clamp(0.0, 1.0)
        } else {
            0.0
        };
        consider(std::array::from_fn(|i| ax[i] - u * d[i]));
    }
    best
}

/// The summary's scenario fields (docs/replay.md, "The operator's day"); `null` where a part
/// did not run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub(super) struct ScenarioSummary {
    /// `--power-on-rad`.
    pub power_on_rad: Option<MotorVector>,
    /// The transfer's table id (as published).
    pub transfer_table_id: Option<u64>,
    /// The transfer's planned duration (s).
    pub transfer_time_s: Option<f64>,
    /// Its measured one: the ticks of its motion (first to last tick with its id before
    /// `PATH_MOTION_DONE`, inclusive) x the period (s).
    pub transfer_time_measured_s: Option<f64>,
    /// `--stop-on-path-at-s`.
    pub stop_on_path_at_s: Option<f64>,
    /// When the stop was sent, by TABLE's ticks: the latest sample's tick then minus TABLE's
    /// first tick, x the period (s).
    pub stop_command_at_s: Option<f64>,
    /// When the loop began to stop: TABLE's first tick with `PATH_STOPPING`, after its first
    /// tick (s); later than `stop_command_at_s` by the command's way through iceoryx2.
    pub stop_started_at_s: Option<f64>,
    /// From the first tick with `PATH_STOPPING` to the first with `PATH_STOPPED` (s).
    pub stop_time_s: Option<f64>,
    /// The path parameter covered in that time (`path_s`, the table's `s`).
    pub stop_distance: Option<f64>,
    /// The largest residual coordinate (m for x, y, z, rad for phi) of the plate's pose by
    /// forward kinematics of `psi_set_rad` from the table's path, over the ticks from the stop
    /// command to rest ([`path_deviation`]).
    pub stop_path_deviation_max: Option<f64>,
    /// The same as the length of the residual in x, y, z (m).
    pub stop_path_deviation_xyz_m: Option<f64>,
    /// The same as the residual in phi (rad).
    pub stop_path_deviation_phi_rad: Option<f64>,
    /// From the first tick with `PATH_RESUMING` to the first on the schedule again (s).
    pub resume_time_s: Option<f64>,
    /// On the schedule at the override again after the resume, and TABLE's cycles went on.
    pub resumed: Option<bool>,
    /// TABLE's cycles completed at its last tick.
    pub table_cycles_done: u64,
}

/// What the worker tells the driver.
#[derive(Debug, Clone, Copy, PartialEq)]
enum WorkerEvent {
    /// The transfer is planned (and about to be published).
    Planned { table_id: u64, duration_s: f64 },
}

/// What the worker needs to plan and publish the transfer and TABLE.
struct TransferJob {
    cell_name: String,
    cell: CellConfig,
    cell_file: String,
    robot: Robot,
    workspace: WorkspaceBox,
    from: MotorVector,
    table: LookupTable,
    table_file: String,
    /// Told once the telemetry shows the transfer at rest at its end (`PATH_MOTION_DONE`).
    ended: Receiver<()>,
}

/// The worker: plans the transfer from `--power-on-rad` to TABLE's start, publishes it, then
/// TABLE. `Err`: why not, for the operator.
fn transfer_worker(job: TransferJob, events: Sender<WorkerEvent>) -> Result<(), String> {
    let to = job
        .table
        .records()
        .first()
        .map(|r| r.psi)
        .ok_or_else(|| format!("{}: no samples", job.table_file))?;
    let limits = TransferLimits::from_cell(&job.cell, &job.workspace);
    let period_s = f64::from(job.cell.rt.period_us) * 1e-6 / TRANSFER_OVERSAMPLING;
    let model_hash = job.robot.model_hash();
    let what = format!("the start of {}", job.table_file);
    match plan_transfer(&job.robot, &limits, job.from, to, period_s, 0) {
        Ok(transfer) => {
            let created = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let mut id = transfer.table.derive_table_id(created);
            if id == job.table.header().table_id || id == 0 {
                id = transfer.table.derive_table_id(created + 1);
            }
            let table = transfer.table.clone().with_table_id(id);
            validate_for_cell(&table, &job.cell, model_hash).map_err(|reason| {
                format!(
                    "the transfer to {what} fails the limits of {}: {reason}",
                    job.cell_file
                )
            })?;
            let _ = events.send(WorkerEvent::Planned {
                table_id: id,
                duration_s: transfer.duration_s,
            });
            eprintln!(
                "pmc replay: transfer from {} to {what}: {:.6} s, {} samples, peak |tau| {:.4} N m \
                 on {} ({:.1} % of the bound), table id {id:#018x}",
                angles(&job.from),
                transfer.duration_s,
                table.sample_count(),
                transfer.peak.tau_nm,
                MOTOR_NAMES[transfer.peak.motor],
                transfer.torque_use * 100.0,
            );
            publish(&job.cell_name, &table, "the transfer", PUBLISH_TIMEOUT_MS)?;
            // TABLE goes out once the motion has ended: offered before, it is refused at the
            // motion's last tick (docs/replay.md, "The operator's day": the RT loop compares
            // it with the setpoint of the tick before the end).
            let limit = Duration::from_secs_f64(transfer.duration_s) + HOLD_WAIT;
            job.ended.recv_timeout(limit).map_err(|_| {
                format!(
                    "the transfer to {what} did not end at rest within {:.1} s (no \
                     PATH_MOTION_DONE in the telemetry)",
                    limit.as_secs_f64()
                )
            })?;
        }
        Err(TransferError::AlreadyThere { .. }) => {
            eprintln!("pmc replay: the drives power on at {what}: no transfer");
        }
        Err(e) => {
            return Err(format!(
                "the transfer from --power-on-rad {} to {what} is refused by the planner: {e}",
                angles(&job.from)
            ));
        }
    }
    publish(
        &job.cell_name,
        &job.table,
        &job.table_file,
        PUBLISH_TIMEOUT_MS,
    )
}

/// Publishes `table` and waits for the executor's answer; `Ok` only if accepted.
fn publish(cell: &str, table: &LookupTable, what: &str, wait_ms: u64) -> Result<(), String> {
    let id = table.header().table_id;
    let reply = publish_table(cell, table, Duration::from_millis(wait_ms))
        .map_err(|e| format!("publishing {what} (table {id:#018x}): {e}"))?;
    if reply.is_accepted() {
        eprintln!("pmc replay: {what} (table {id:#018x}) accepted by the executor");
        Ok(())
    } else {
        Err(format!(
            "the executor rejected {what} (table {id:#018x}): {}",
            reply.reason_text()
        ))
    }
}

/// One command in flight.
struct InFlight {
    command: ControlCommand,
    thread: JoinHandle<Result<ControlReply, String>>,
}

/// The transfer's worker thread and its news.
type Worker = (JoinHandle<Result<(), String>>, Receiver<WorkerEvent>);

/// Where the driver is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Progress {
    /// Still running.
    Running,
    /// TABLE's cycles are done (and any stop resumed): stop the executor.
    Done,
}

/// The scenario's driver: decides from the telemetry when to plan and publish, to stop, to
/// resume and to end, and runs the blocking iceoryx2 calls on threads of their own.
pub(super) struct ScenarioRun {
    opts: ScenarioOptions,
    cell_name: String,
    period_s: f64,
    cycles: u64,
    table_id: u64,
    job: Option<TransferJob>,
    worker: Option<Worker>,
    /// Tells the worker that the transfer ended (then it publishes TABLE).
    transfer_ended: Option<Sender<()>>,
    planned: Option<(u64, f64)>,
    command: Option<InFlight>,
    stop_accepted: bool,
    end_asked: bool,
    deadline: Instant,
    /// The telemetry's figures.
    pub trace: ScenarioTrace,
}

impl ScenarioRun {
    /// A driver for `table` (file `table_file`) on the cell `cell` (its interface names the
    /// services), from `now`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        opts: ScenarioOptions,
        cell: &CellConfig,
        cell_file: &Path,
        robot: &PmcConfig,
        table: &LookupTable,
        table_file: &Path,
        cycles: u64,
        now: Instant,
    ) -> Self {
        let cell_name = cell.can.interface.as_str().to_string();
        let (ended_tx, ended) = channel();
        let job = opts.power_on_rad.map(|from| TransferJob {
            cell_name: cell_name.clone(),
            cell: *cell,
            cell_file: cell_file.display().to_string(),
            robot: robot.robot,
            workspace: robot.workspace,
            from,
            table: table.clone(),
            table_file: table_file.display().to_string(),
            ended,
        });
        let run_s = cycles as f64 * table.header().cycle_time_s;
        Self {
            opts,
            cell_name,
            period_s: f64::from(cell.rt.period_us) / 1e6,
            cycles,
            table_id: table.header().table_id,
            job,
            worker: None,
            transfer_ended: Some(ended_tx),
            planned: None,
            command: None,
            stop_accepted: false,
            end_asked: false,
            deadline: now + HOLD_WAIT + RUN_SLACK + Duration::from_secs_f64(run_s),
            trace: ScenarioTrace::new(table.header().table_id),
        }
    }

    /// The next telemetry sample.
    pub fn add(&mut self, s: &TelemetrySample) {
        self.trace.add(s);
    }

    /// Decides on the latest telemetry: `Err` names what failed (the caller stops the
    /// executor and reports it).
    pub fn step(&mut self, now: Instant) -> Result<Progress, String> {
        self.collect()?;
        if now > self.deadline {
            return Err(format!(
                "the scenario did not finish in time: {}",
                self.where_now()
            ));
        }
        let Some(s) = self.trace.last().copied() else {
            return Ok(Progress::Running);
        };
        if s.flags & (FLAG_FAULT | FLAG_QUICK_STOP) != 0 {
            return Err(format!(
                "the executor stopped the drives (flags {:#x}) at tick {}",
                s.flags, s.tick
            ));
        }
        // Power-on: once the executor holds with no table, plan and publish on the worker.
        if self.job.is_some() && holding(&s) {
            let job = self.job.take().expect("checked");
            let (tx, rx) = channel();
            let thread = std::thread::Builder::new()
                .name("pmc-replay-transfer".into())
                .spawn(move || transfer_worker(job, tx))
                .map_err(|e| format!("cannot start the transfer thread: {e}"))?;
            self.worker = Some((thread, rx));
        }
        if self.trace.transfer_done()
            && let Some(tx) = self.transfer_ended.take()
        {
            let _ = tx.send(());
        }
        let Some(k0) = self.trace.table_first_tick else {
            return Ok(Progress::Running);
        };
        let on_table = s.table_id == self.table_id && s.flags & FLAG_TABLE_ACTIVE != 0;
        if let Some(t) = self.opts.stop_at_s {
            let at_tick = k0 + (t / self.period_s - 1e-9).ceil().max(0.0) as u64;
            if self.trace.stop_sent_tick.is_none() && on_table && s.tick >= at_tick {
                self.send(ControlCommand::Stop)?;
                self.trace.stop_sent();
            }
            let hold_ticks = (HOLD_S / self.period_s - 1e-9).ceil() as u64;
            if let Some((stopped, _)) = self.trace.stopped
                && self.stop_accepted
                && self.trace.resume_sent_tick.is_none()
                && s.tick >= stopped + hold_ticks
            {
                self.send(ControlCommand::Resume)?;
                self.trace.resume_sent();
            }
        }
        let stop_done = self.opts.stop_at_s.is_none() || self.trace.back_on_schedule.is_some();
        if !(stop_done && on_table) {
            return Ok(Progress::Running);
        }
        // The last cycle: stop at its end (at rest at TABLE's start), then end.
        if !self.end_asked
            && self.command.is_none()
            && s.table_cycle + 1 >= self.cycles
            && s.path_state == PATH_ON_SCHEDULE
        {
            self.send(ControlCommand::StopAtCycleEnd)?;
            self.end_asked = true;
        }
        if s.table_cycle >= self.cycles && !matches!(s.path_state, PATH_STOPPING | PATH_RESUMING) {
            return Ok(Progress::Done);
        }
        Ok(Progress::Running)
    }

    /// Sends `command` on a thread of its own (one at a time).
    fn send(&mut self, command: ControlCommand) -> Result<(), String> {
        if let Some(c) = &self.command {
            return Err(format!(
                "cannot send {command}: {} is still waiting for its answer",
                c.command
            ));
        }
        let cell = self.cell_name.clone();
        let thread = std::thread::Builder::new()
            .name("pmc-replay-ctl".into())
            .spawn(move || send_control(&cell, command, CONTROL_TIMEOUT).map_err(|e| e.to_string()))
            .map_err(|e| format!("cannot start the thread for {command}: {e}"))?;
        eprintln!("pmc replay: sending {command}");
        self.command = Some(InFlight { command, thread });
        Ok(())
    }

    /// Takes what the threads finished.
    fn collect(&mut self) -> Result<(), String> {
        self.take_events();
        if self.worker.as_ref().is_some_and(|w| w.0.is_finished()) {
            self.take_events();
            let (thread, _) = self.worker.take().expect("checked");
            thread
                .join()
                .map_err(|_| "the transfer thread panicked".to_string())??;
        }
        if self
            .command
            .as_ref()
            .is_some_and(|c| c.thread.is_finished())
        {
            let c = self.command.take().expect("checked");
            let reply = c
                .thread
                .join()
                .map_err(|_| format!("the thread sending {} panicked", c.command))??;
            if reply.is_accepted() {
                eprintln!("pmc replay: {} accepted", c.command);
                if c.command == ControlCommand::Stop {
                    self.stop_accepted = true;
                }
            } else if c.command == ControlCommand::StopAtCycleEnd {
                // The run then ends at the boundary without it, moving.
                eprintln!(
                    "pmc replay: warning: {} refused: {}; ending at the cycle boundary",
                    c.command,
                    reply.reason_text()
                );
            } else {
                return Err(format!(
                    "the executor refused {}: {}",
                    c.command,
                    reply.reason_text()
                ));
            }
        }
        Ok(())
    }

    /// Waits up to `limit` for the threads (they end once the executor is gone; a worker still
    /// waiting for the transfer's end is told there will be none).
    pub fn wind_down(&mut self, limit: Duration) {
        self.transfer_ended = None;
        let t0 = Instant::now();
        while t0.elapsed() < limit
            && (self.worker.as_ref().is_some_and(|w| !w.0.is_finished())
                || self
                    .command
                    .as_ref()
                    .is_some_and(|c| !c.thread.is_finished()))
        {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.take_events();
    }

    /// The worker's news: the planned transfer lengthens the run.
    fn take_events(&mut self) {
        let Some((_, rx)) = &self.worker else {
            return;
        };
        while let Ok(WorkerEvent::Planned {
            table_id,
            duration_s,
        }) = rx.try_recv()
        {
            self.planned = Some((table_id, duration_s));
            self.deadline += Duration::from_secs_f64(duration_s.max(0.0));
        }
    }

    /// Where the run is, for a message.
    fn where_now(&self) -> String {
        let Some(s) = self.trace.last() else {
            return "no telemetry from the executor".into();
        };
        if self.trace.table_first_tick.is_none() {
            return if self.job.is_some() {
                format!(
                    "the executor does not hold with no table yet (tick {}, flags {:#x})",
                    s.tick, s.flags
                )
            } else {
                format!(
                    "waiting for {:#018x} to start (tick {}, table {:#018x}, {})",
                    self.table_id,
                    s.tick,
                    s.table_id,
                    path_state_name(s.path_state)
                )
            };
        }
        format!(
            "tick {}, table {:#018x} cycle {}, {}, rate {}",
            s.tick,
            s.table_id,
            s.table_cycle,
            path_state_name(s.path_state),
            s.speed_rate
        )
    }

    /// The summary's scenario fields and per-motor least margins during the stop; the plate's
    /// distance from the path by `robot`'s kinematics (NaN where a pose cannot be found).
    pub fn summary(&self, robot: &Robot, table: &LookupTable) -> (ScenarioSummary, [f64; 4]) {
        let f = self.trace.figures();
        let secs = |ticks: u64| ticks as f64 * self.period_s;
        let mut s = ScenarioSummary {
            power_on_rad: self.opts.power_on_rad,
            transfer_table_id: self.planned.map(|p| p.0),
            transfer_time_s: self.planned.map(|p| p.1),
            transfer_time_measured_s: f.transfer_ticks.map(secs),
            stop_on_path_at_s: self.opts.stop_at_s,
            stop_command_at_s: f.stop_command_ticks.map(secs),
            stop_started_at_s: f.stop_start_ticks.map(secs),
            stop_time_s: f.stop_ticks.map(secs),
            stop_distance: f.stop_distance,
            resume_time_s: f.resume_ticks.map(secs),
            resumed: self.opts.stop_at_s.map(|_| f.resumed),
            table_cycles_done: self.trace.table_cycle,
            ..ScenarioSummary::default()
        };
        if let (Some(planned), Some(seen)) = (s.transfer_table_id, self.trace.transfer_id())
            && planned != seen
        {
            eprintln!(
                "pmc replay: warning: the executor streamed motion {seen:#018x}, not the \
                 transfer {planned:#018x}"
            );
        }
        let points = self.trace.stop_points();
        if f.stop_ticks.is_some() && !points.is_empty() {
            // The whole cycle: 20 forward kinematics per sample, 40 000 for the 1 Hz table
            // sampled for 2 ms, about 0.4 s.
            match path_deviation(robot, table, 0.0, table.header().cycle_time_s, points) {
                Ok(d) => {
                    s.stop_path_deviation_max = Some(d.max_norm);
                    s.stop_path_deviation_xyz_m = Some(d.xyz_m);
                    s.stop_path_deviation_phi_rad = Some(d.phi_rad);
                }
                Err(e) => {
                    eprintln!("pmc replay: warning: the stop's path deviation: {e}");
                    s.stop_path_deviation_max = Some(f64::NAN);
                    s.stop_path_deviation_xyz_m = Some(f64::NAN);
                    s.stop_path_deviation_phi_rad = Some(f64::NAN);
                }
            }
        }
        (s, f.stop_margin_nm.unwrap_or([f64::NAN; 4]))
    }
}

/// The executor holds with no table: every drive enabled, no table, nothing stopping.
fn holding(s: &TelemetrySample) -> bool {
    s.flags & FLAG_OPERATION_ENABLED != 0
        && s.flags & (FLAG_ENABLING | FLAG_STOPPING | FLAG_QUICK_STOP | FLAG_FAULT) == 0
        && s.table_id == 0
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // pose coordinates side by side read best by index
mod tests {
    use super::*;
    use crate::{Method, PlanRequest, plan_adept, table_from_plan};
    use pmc_table::{TableHeader, TableMethod, TableRecord};

    fn root() -> &'static Path {
        Path::new(env!("CARGO_MANIFEST_DIR"))
    }

    fn cell() -> CellConfig {
        CellConfig::load(&root().join("rt-config/cell.toml")).unwrap()
    }

    fn config() -> PmcConfig {
        PmcConfig::load(&root().join("rt-config/pmc.toml")).unwrap()
    }

    /// The 1 Hz heuristic table, sampled as `pmc plan --out` samples for a 10 ms cell.
    fn table_1_hz(cfg: &PmcConfig) -> LookupTable {
        let req = PlanRequest {
            freq_hz: 1.0,
            method: Method::Heuristic,
            samples: 200,
        };
        let plan = plan_adept(cfg, req).unwrap();
        table_from_plan(&plan, &cfg.robot, 0.0025, 7).unwrap()
    }

    /// A v1 table (no path data) of 100 samples at rest.
    fn table_v1(at: MotorVector) -> LookupTable {
        let h = 0.01;
        let header = TableHeader {
            method: TableMethod::Heuristic,
            model_hash: 0,
            frequency_hz: 1.0,
            cycle_time_s: 1.0,
            sample_period_s: h,
            table_id: 9,
        };
        let records = (0..100)
            .map(|k| TableRecord {
                t_s: k as f64 * h,
                psi: at,
                psi_dot: [0.0; 4],
                tau_ff: [0.0; 4],
            })
            .collect();
        LookupTable::new(header, records).unwrap()
    }

    fn check(
        power_on: Option<&[f64]>,
        stop: Option<f64>,
        table: &LookupTable,
    ) -> Result<Option<ScenarioOptions>, String> {
        ScenarioOptions::check(
            power_on,
            stop,
            &cell(),
            Path::new("cell.toml"),
            table,
            Path::new("T.pmct"),
            3,
        )
        .map_err(|e| e.to_string())
    }

    #[test]
    fn the_options_are_checked_and_named_with_their_values() {
        let cfg = config();
        let table = table_1_hz(&cfg);
        let start = table.records()[0].psi;
        let p = start.map(|v| v + 0.3);
        assert_eq!(check(None, None, &table), Ok(None));
        assert_eq!(
            check(Some(&p), Some(0.4), &table),
            Ok(Some(ScenarioOptions {
                power_on_rad: Some(p),
                stop_at_s: Some(0.4)
            }))
        );
        assert_eq!(
            check(Some(&[1.0, 2.0, 3.0]), None, &table).unwrap_err(),
            "--power-on-rad 1,2,3: takes four motor angles in rad (psi_1L, psi_1R, psi_2L, \
             psi_2R), not 3"
        );
        assert_eq!(
            check(Some(&[1.0, f64::NAN, 200.0, 4.0]), None, &table).unwrap_err(),
            "--power-on-rad 1,NaN,200,4: psi_1R = NaN is not a finite angle in rad"
        );
        assert_eq!(
            check(Some(&[1.0, 2.0, f64::INFINITY, 4.0]), None, &table).unwrap_err(),
            "--power-on-rad 1,2,inf,4: psi_2L = inf is not a finite angle in rad"
        );
        assert_eq!(
            check(Some(&[1.0, 2.0, 3.0, 4.0]), None, &table).unwrap_err(),
            "--power-on-rad 1,2,3,4: psi_2L = 3 rad is outside drives.position-limit-rad \
             [150, 380] rad of cell.toml"
        );
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            assert_eq!(
                check(None, Some(bad), &table).unwrap_err(),
                format!(
                    "--stop-on-path-at-s {bad}: must be a finite number of seconds, at least 0"
                )
            );
        }
        assert_eq!(
            check(Some(&p), Some(3.0), &table).unwrap_err(),
            "--stop-on-path-at-s 3: beyond the run: --cycles 3 of T.pmct's 1 s cycle end 3 s \
             after it starts"
        );
        assert!(check(None, Some(2.999), &table).is_ok());
        assert_eq!(
            check(None, Some(0.4), &table_v1(start)).unwrap_err(),
            "--stop-on-path-at-s: T.pmct has no path data (table format v1): the executor can \
             stop it only at its cycle's end, not on the path; plan it again with pmc plan"
        );
        // Without a stop, a v1 table may be transferred to.
        assert!(check(Some(&p), None, &table_v1(start)).is_ok());
    }

    fn pose(robot: &Robot, psi: &MotorVector) -> Pose {
        fk(robot, psi, ForwardKinematicsOptions::default().guess).unwrap()
    }

    #[test]
    fn the_deviation_of_a_pose_offset_from_the_path_is_the_offset() {
        let cfg = config();
        let robot = &cfg.robot;
        let table = table_1_hz(&cfg);
        let t_len = table.header().cycle_time_s;
        // Where the plate moves fast, mid-leg.
        let t = 0.3 * t_len;
        let x = pose(robot, &table.setpoint_at(t).psi);
        let eps = 1e-5;
        let ahead = pose(robot, &table.setpoint_at(t + eps).psi);
        let behind = pose(robot, &table.setpoint_at(t - eps).psi);
        let tangent: [f64; 4] = std::array::from_fn(|i| ahead[i] - behind[i]);
        let tt: f64 = tangent.iter().map(|v| v * v).sum();
        assert!(tt > 0.0, "the plate moves at t = {t}");
        // The offset's direction: z, less its part along the path, normalised.
        let mut n = [0.0, 0.0, 1.0, 0.0];
        let along = tangent[2] / tt;
        for i in 0..4 {
            n[i] -= along * tangent[i];
        }
        let len = n.iter().map(|v| v * v).sum::<f64>().sqrt();
        let offset = 1e-3;
        let off: Pose = std::array::from_fn(|i| x[i] + offset * n[i] / len);
        let psi_off = robot.inverse_kinematics(&off).unwrap();
        let psi_on = table.setpoint_at(t).psi;
        let (t0, t1) = (0.0, t_len);
        let started = Instant::now();
        let on = path_deviation(robot, &table, t0, t1, &[psi_on]).unwrap();
        let elapsed = started.elapsed();
        let d = path_deviation(robot, &table, t0, t1, &[psi_off]).unwrap();
        println!(
            "on the path {on:?}, {offset} off it {d:?}; {} grid poses in {elapsed:?}",
            PATH_GRID_PER_SAMPLE as f64 * t_len / table.header().sample_period_s
        );
        assert!(on.max_norm < 1e-7, "{on:?}");
        let want: [f64; 4] = std::array::from_fn(|i| offset * n[i] / len);
        let want_max = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let want_xyz = (want[0] * want[0] + want[1] * want[1] + want[2] * want[2]).sqrt();
        assert!(
            (d.max_norm - want_max).abs() < 1e-6 * offset,
            "{d:?} vs {want:?}"
        );
        assert!(
            (d.xyz_m - want_xyz).abs() < 1e-6 * offset,
            "{d:?} vs {want:?}"
        );
        assert!(
            (d.phi_rad - want[3].abs()).abs() < 1e-6 * offset,
            "{d:?} vs {want:?}"
        );
        // The largest over several poses; part of the path around them finds the same, to the
        // chords' own error (another grid).
        let both = path_deviation(robot, &table, t - 0.1, t + 0.1, &[psi_on, psi_off]).unwrap();
        assert!(
            (both.max_norm - d.max_norm).abs() < 1e-8,
            "{both:?} vs {d:?}"
        );
        // A pose the robot cannot take is an error, not a number.
        assert!(path_deviation(robot, &table, t0, t1, &[[1e3; 4]]).is_err());
    }

    /// A sample of TABLE (id 7) or of another table.
    fn sample(tick: u64, table_id: u64, state: u8, cycle: u64, s: f64) -> TelemetrySample {
        TelemetrySample {
            flags: if table_id == 0 { 0 } else { FLAG_TABLE_ACTIVE },
            tick,
            table_id,
            table_cycle: cycle,
            path_state: state,
            path_s: s,
            speed_rate: 1.0,
            speed_override: 1.0,
            margin_nm: [2.0; 4],
            ..TelemetrySample::default()
        }
    }

    #[test]
    fn the_trace_times_the_transfer_the_stop_and_the_resume() {
        let mut tr = ScenarioTrace::new(7);
        let mut tick = 100;
        let mut feed = |tr: &mut ScenarioTrace, s: TelemetrySample| {
            tick += 1;
            tr.add(&TelemetrySample { tick, ..s });
        };
        // Holding, then a transfer of 50 ticks that holds 3 ticks at its end.
        for _ in 0..5 {
            feed(&mut tr, sample(0, 0, PATH_ON_SCHEDULE, 0, 0.0));
        }
        for _ in 0..50 {
            let s = TelemetrySample {
                table_kind: TableKind::Motion.code(),
                ..sample(0, 42, PATH_ON_SCHEDULE, 0, 0.0)
            };
            feed(&mut tr, s);
        }
        for _ in 0..3 {
            let s = TelemetrySample {
                table_kind: TableKind::Motion.code(),
                ..sample(0, 42, PATH_MOTION_DONE, 0, 1.0)
            };
            feed(&mut tr, s);
        }
        // TABLE: 40 ticks on schedule, the stop sent, 2 more, 30 stopping (s up by 0.01
        // each, one margin dips), 20 stopped, the resume sent, 25 resuming, on schedule.
        let mut s = 0.0;
        for _ in 0..40 {
            s += 0.02;
            feed(&mut tr, sample(0, 7, PATH_ON_SCHEDULE, 0, s));
        }
        tr.stop_sent();
        for _ in 0..2 {
            s += 0.02;
            feed(&mut tr, sample(0, 7, PATH_ON_SCHEDULE, 0, s));
        }
        for k in 0..30 {
            s += 0.01;
            let mut x = sample(0, 7, PATH_STOPPING, 0, s);
            if k == 10 {
                x.margin_nm = [2.0, 0.5, 2.0, 1.5];
            }
            feed(&mut tr, x);
        }
        for _ in 0..20 {
            feed(&mut tr, sample(0, 7, PATH_STOPPED, 0, s));
        }
        tr.resume_sent();
        for _ in 0..25 {
            s += 0.01;
            let mut x = sample(0, 7, PATH_RESUMING, 0, s);
            x.speed_rate = 0.5;
            feed(&mut tr, x);
        }
        feed(&mut tr, sample(0, 7, PATH_ON_SCHEDULE, 0, s));
        let f = tr.figures();
        assert_eq!(tr.transfer_id(), Some(42));
        assert!(tr.transfer_done());
        assert_eq!(f.transfer_ticks, Some(50));
        assert_eq!(f.stop_command_ticks, Some(39));
        assert_eq!(f.stop_start_ticks, Some(42));
        assert_eq!(f.stop_ticks, Some(30), "first stopping to first stopped");
        // 29 increments of 0.01 from the first stopping tick to the last, none at rest.
        assert!((f.stop_distance.unwrap() - 0.29).abs() < 1e-12, "{f:?}");
        assert_eq!(f.stop_margin_nm, Some([2.0, 0.5, 2.0, 1.5]));
        assert_eq!(f.resume_ticks, Some(25));
        // Back on the schedule, but no cycle completed since: not yet resumed.
        assert!(!f.resumed);
        // From the stop command to rest: the 2 ticks before stopping, 30 stopping, the first
        // stopped.
        assert_eq!(tr.stop_points().len(), 2 + 30 + 1);
        feed(&mut tr, sample(0, 7, PATH_ON_SCHEDULE, 1, 0.0));
        assert!(tr.figures().resumed);
    }

    #[test]
    fn a_trace_without_a_stop_has_no_stop_figures() {
        let mut tr = ScenarioTrace::new(7);
        for k in 0..10 {
            tr.add(&sample(k, 7, PATH_ON_SCHEDULE, 0, 0.1 * k as f64));
        }
        let f = tr.figures();
        assert_eq!(
            (
                f.transfer_ticks,
                f.stop_start_ticks,
                f.stop_ticks,
                f.stop_distance,
                f.stop_margin_nm
            ),
            (None, None, None, None, None)
        );
        assert!(!f.resumed);
    }
}
