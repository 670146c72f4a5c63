//! `pmc move-to-start TABLE` and `pmc park`: one-shot transfers (docs/planner.md, "Transfers").
//!
//! Both read where the robot is from the executor's telemetry (or take `--from-rad`), plan the
//! time-optimal straight-line motion in motor space to the target (TABLE's first sample, or the
//! park pose) with pmc-model's `plan_transfer`, print its duration and peak, and publish it to
//! the executor (`pmc/<cell>/table`); `move-to-start` then publishes TABLE, which the executor
//! takes once the motion has ended at rest at TABLE's start. `--dry-run` plans and checks only.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};

use pmc_config::{CellConfig, PmcConfig};
use pmc_model::{
    MOTOR_NAMES, MotorVector, SAME_POSE_TOLERANCE_RAD, Transfer, TransferError, TransferLimits,
    plan_transfer,
};
use pmc_proto::telemetry::{PATH_MOTION_DONE, PATH_ON_SCHEDULE, PATH_STOPPED};
use pmc_rt::cell_name;
use pmc_rt::{FLAG_FAULT, FLAG_QUICK_STOP, InterfaceName, TelemetrySample, TelemetrySubscriber};
use pmc_table::{read_file, validate_for_cell, write_file};

use super::publish::{PUBLISH_TIMEOUT_MS, publish_and_report};

/// Table samples per executor period, as `pmc plan --out` samples: a transfer's torque changes
/// within a period (its profile is bang-bang).
const TRANSFER_TABLE_OVERSAMPLING: f64 = 4.0;

/// How long to wait for the executor's first telemetry sample.
const TELEMETRY_WAIT: Duration = Duration::from_secs(2);

/// Poll interval while waiting for telemetry.
const TELEMETRY_POLL: Duration = Duration::from_millis(5);

/// "At rest": every commanded motor speed within this (rad/s).
const REST_SPEED_RAD_S: f64 = 0.01;

/// The drives' actual angles must be within this of the commanded ones (rad).
const REST_TRACKING_RAD: f64 = 0.01;

/// Options both transfer commands share.
#[derive(Debug, Clone, clap::Args)]
pub struct TransferArgs {
    /// The cell: its drive limits bound the motion, its period sets the table's sampling and its
    /// CAN interface names the executor's services.
    #[arg(long, value_name = "FILE", default_value = "rt-config/cell.toml")]
    pub cell: PathBuf,
    /// The robot model (its workspace box bounds the motion; the executor checks its hash).
    #[arg(long, value_name = "FILE", default_value = "rt-config/pmc.toml")]
    pub robot: PathBuf,
    /// The cell's CAN interface, which names its services (default: the cell's `can.interface`).
    #[arg(long, value_name = "IF")]
    pub iface: Option<String>,
    /// Plan and check only, print the same numbers, publish nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Write the transfer table to this file.
    #[arg(long, value_name = "FILE.pmct")]
    pub out: Option<PathBuf>,
    /// Start from these motor angles (rad, motor order) instead of the executor's telemetry.
    #[arg(
        long,
        value_name = "P1,P2,P3,P4",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub from_rad: Option<Vec<f64>>,
    /// How long to wait for each of the executor's answers (ms); the answer to a table that
    /// follows a transfer waits for the transfer's end as well, so its wait is longer by the
    /// transfer's duration.
    #[arg(long, value_name = "MS", default_value_t = PUBLISH_TIMEOUT_MS)]
    pub timeout_ms: u64,
}

/// Arguments of `pmc move-to-start`.
#[derive(Debug, Clone, clap::Args)]
pub struct MoveToStartArgs {
    /// The table to start: the transfer ends at rest at its first sample, then it is published.
    #[arg(value_name = "TABLE.pmct")]
    pub table: PathBuf,
    /// The common options.
    #[command(flatten)]
    pub transfer: TransferArgs,
}

/// Arguments of `pmc park`.
#[derive(Debug, Clone, clap::Args)]
pub struct ParkArgs {
    /// The park pose's motor angles (rad, motor order); default the cell file's
    /// `drives.park-position-rad`.
    #[arg(
        long,
        value_name = "P1,P2,P3,P4",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub to_rad: Option<Vec<f64>>,
    /// The common options.
    #[command(flatten)]
    pub transfer: TransferArgs,
}

/// `pmc move-to-start`.
pub(super) fn run_move_to_start(args: &MoveToStartArgs) -> anyhow::Result<()> {
    let ctx = Setup::load(&args.transfer)?;
    let table = read_file(&args.table)?;
    let source = args.table.display().to_string();
    validate_for_cell(&table, &ctx.cell, ctx.cfg.robot.model_hash()).map_err(|reason| {
        anyhow!(
            "{source}: fails the limits of {}: {reason}",
            args.transfer.cell.display()
        )
    })?;
    let to = table
        .records()
        .first()
        .map(|r| r.psi)
        .ok_or_else(|| anyhow!("{source}: no samples"))?;
    let what = format!("the start of {source}");
    let wait_more = match ctx.transfer(&args.transfer, to, &what)? {
        Some(transfer) => transfer.duration_s,
        None => 0.0,
    };
    if args.transfer.dry_run {
        return Ok(());
    }
    // The executor answers once it switched TABLE in: after the transfer ended at rest.
    let timeout_ms = args.transfer.timeout_ms + (wait_more * 1e3).ceil() as u64;
    publish_and_report(
        &table,
        &source,
        &args.transfer.cell,
        &ctx.cell,
        ctx.cfg.robot.model_hash(),
        timeout_ms,
    )
}

/// `pmc park`.
pub(super) fn run_park(args: &ParkArgs) -> anyhow::Result<()> {
    let ctx = Setup::load(&args.transfer)?;
    let to = match &args.to_rad {
        Some(v) => four("--to-rad", v)?,
        None => ctx.cell.park_position_rad.ok_or_else(|| {
            anyhow!(
                "no park pose: give --to-rad P1,P2,P3,P4 or set drives.park-position-rad in {}",
                args.transfer.cell.display()
            )
        })?,
    };
    ctx.transfer(&args.transfer, to, "the park pose")?;
    Ok(())
}

/// What both commands load.
struct Setup {
    cell: CellConfig,
    cfg: PmcConfig,
}

impl Setup {
    fn load(args: &TransferArgs) -> anyhow::Result<Self> {
        let mut cell = CellConfig::load(&args.cell)?;
        if let Some(iface) = &args.iface {
            cell.can.interface =
                InterfaceName::new(iface).map_err(|e| anyhow!("--iface {iface:?}: {e}"))?;
        }
        let cfg = PmcConfig::load(&args.robot)?;
        Ok(Self { cell, cfg })
    }

    /// Plans the transfer from where the robot is (or `--from-rad`) to `to`, prints it, writes
    /// `--out`, and publishes it unless `--dry-run`. `None`: already there, nothing to move.
    fn transfer(
        &self,
        args: &TransferArgs,
        to: MotorVector,
        what: &str,
    ) -> anyhow::Result<Option<Transfer>> {
        let from = match &args.from_rad {
            Some(v) => four("--from-rad", v)?,
            None => current_pose(&self.cell)?,
        };
        let limits = TransferLimits::from_cell(&self.cell, &self.cfg.workspace);
        let period_s = f64::from(self.cell.rt.period_us) * 1e-6 / TRANSFER_TABLE_OVERSAMPLING;
        let mut transfer = match plan_transfer(&self.cfg.robot, &limits, from, to, period_s, 0) {
            Ok(t) => t,
            Err(TransferError::AlreadyThere { .. }) => {
                println!(
                    "already at {what}: every motor within {SAME_POSE_TOLERANCE_RAD:e} rad of {}; \
                     no transfer",
                    angles(&to)
                );
                return Ok(None);
            }
            Err(e) => return Err(e.into()),
        };
        let created = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let id = transfer.table.derive_table_id(created);
        transfer.table = transfer.table.with_table_id(id);
        let table = &transfer.table;
        let model_hash = self.cfg.robot.model_hash();
        validate_for_cell(table, &self.cell, model_hash).map_err(|reason| {
            anyhow!(
                "the transfer fails the limits of {}: {reason}",
                args.cell.display()
            )
        })?;
        print!("{}", summary(&transfer, &limits, &from, &to, what));
        if let Some(out) = &args.out {
            write_file(out, table)?;
            eprintln!(
                "wrote {} ({} samples, table id {id:#018x})",
                out.display(),
                table.sample_count()
            );
        }
        if !args.dry_run {
            publish_and_report(
                table,
                &format!("the transfer to {what}"),
                &args.cell,
                &self.cell,
                model_hash,
                args.timeout_ms,
            )?;
        }
        Ok(Some(transfer))
    }
}

/// Four motor angles from a comma-separated option.
fn four(option: &str, v: &[f64]) -> anyhow::Result<MotorVector> {
    <[f64; 4]>::try_from(v).map_err(|_| {
        anyhow!(
            "{option} takes four angles in rad ({}), not {}",
            MOTOR_NAMES.join(", "),
            v.len()
        )
    })
}

/// `(a, b, c, d) rad`.
fn angles(psi: &MotorVector) -> String {
    format!(
        "psi = ({:.6}, {:.6}, {:.6}, {:.6}) rad",
        psi[0], psi[1], psi[2], psi[3]
    )
}

/// What `pmc move-to-start` and `pmc park` print about a planned transfer.
fn summary(
    t: &Transfer,
    limits: &TransferLimits,
    from: &MotorVector,
    to: &MotorVector,
    what: &str,
) -> String {
    let h = t.table.header();
    let j = t.peak.motor;
    format!(
        "transfer from {} to {what}, {}\n  \
         duration     {:.6} s, {} samples {:.1} us apart\n  \
         peak |tau|   {:.4} N m on {} at t = {:.6} s: {:.2} % of the bound {:.4} N m \
         ({} x peak-torque-nm {})\n  \
         peak speed   {:.2} % of the bound ({} x speed-limit-rad-s)\n",
        angles(from),
        angles(to),
        t.duration_s,
        t.table.sample_count(),
        h.sample_period_s * 1e6,
        t.peak.tau_nm,
        MOTOR_NAMES[j],
        t.peak.t_s,
        t.torque_use * 100.0,
        t.torque_bound_nm[j],
        limits.torque_fraction,
        limits.peak_torque_nm[j],
        t.speed_use * 100.0,
        limits.speed_fraction,
    )
}

/// The commanded pose of the executor, read from its telemetry: it must be at rest. The first
/// sample that holds still is taken; until one does (for [`TELEMETRY_WAIT`]), the newest is
/// judged, so a pose read in the tick the cell came to rest, while the drives still report the
/// period before, does not refuse a motion that a moment later is fine.
fn current_pose(cell: &CellConfig) -> anyhow::Result<MotorVector> {
    let mut sub = TelemetrySubscriber::open(cell_name(cell))
        .context("cannot subscribe to the executor's telemetry")?;
    let started = Instant::now();
    let mut last = None;
    while started.elapsed() < TELEMETRY_WAIT {
        while let Some(s) = sub.try_recv() {
            if let Ok(psi) = pose_at_rest(&s) {
                return Ok(psi);
            }
            last = Some(s);
        }
        std::thread::sleep(TELEMETRY_POLL);
    }
    let Some(sample) = last else {
        bail!(
            "no executor: no telemetry on {} within {} s (is `pmc executor` running for this \
             cell? or give --from-rad)",
            sub.service_name(),
            TELEMETRY_WAIT.as_secs()
        );
    };
    pose_at_rest(&sample).map_err(|e| anyhow!("{}: {e}", sub.service_name()))
}

/// The commanded motor angles of `s` if the executor holds still there: at rest (every
/// `psi_dot_set` within [`REST_SPEED_RAD_S`]), holding (no table, a stop on the path, or a
/// motion that ended), tracking (every actual angle within [`REST_TRACKING_RAD`]), and not
/// stopped by a fault.
fn pose_at_rest(s: &TelemetrySample) -> Result<MotorVector, String> {
    if s.flags & (FLAG_FAULT | FLAG_QUICK_STOP) != 0 {
        return Err(format!(
            "the executor has quick-stopped the drives (flags {:#x}): no motion can be \
             published; restart it",
            s.flags
        ));
    }
    let holding = (s.path_state == PATH_ON_SCHEDULE && s.table_id == 0)
        || s.path_state == PATH_STOPPED
        || s.path_state == PATH_MOTION_DONE;
    let resting = s
        .psi_dot_set_rad_s
        .iter()
        .all(|v| v.abs() <= REST_SPEED_RAD_S);
    if !(holding && resting) {
        return Err(format!(
            "the cell is moving: stop it first (pmc ctl stop-at-cycle-end) (table {:#018x}, \
             path state {}, commanded speeds {:.3?} rad/s)",
            s.table_id, s.path_state, s.psi_dot_set_rad_s
        ));
    }
    for j in 0..4 {
        let off = s.psi_actual_rad[j] - s.psi_set_rad[j];
        if !(off.abs() <= REST_TRACKING_RAD) {
            return Err(format!(
                "{} is {off:.4} rad from its commanded angle {:.6} rad (more than \
                 {REST_TRACKING_RAD} rad): the drives do not hold the pose the executor \
                 commands",
                MOTOR_NAMES[j], s.psi_set_rad[j]
            ));
        }
    }
    Ok(s.psi_set_rad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmc_proto::telemetry::PATH_STOPPING;

    fn holding() -> TelemetrySample {
        TelemetrySample {
            psi_set_rad: [1.0, 2.0, 3.0, 4.0],
            psi_actual_rad: [1.001, 2.0, 3.0, 3.999],
            path_state: PATH_ON_SCHEDULE,
            ..TelemetrySample::default()
        }
    }

    #[test]
    fn the_pose_is_read_only_from_a_sample_at_rest() {
        assert_eq!(pose_at_rest(&holding()), Ok([1.0, 2.0, 3.0, 4.0]));
        for state in [PATH_STOPPED, PATH_MOTION_DONE] {
            let s = TelemetrySample {
                path_state: state,
                table_id: 7,
                ..holding()
            };
            assert_eq!(pose_at_rest(&s), Ok([1.0, 2.0, 3.0, 4.0]));
        }
        // A cycle running (a table on schedule), stopping, or moving with no table.
        let running = TelemetrySample {
            table_id: 7,
            ..holding()
        };
        let stopping = TelemetrySample {
            path_state: PATH_STOPPING,
            ..holding()
        };
        let moving = TelemetrySample {
            psi_dot_set_rad_s: [0.0, 0.5, 0.0, 0.0],
            path_state: PATH_STOPPED,
            ..holding()
        };
        for s in [running, stopping, moving] {
            let e = pose_at_rest(&s).unwrap_err();
            assert!(
                e.starts_with("the cell is moving: stop it first (pmc ctl stop-at-cycle-end)"),
                "{e}"
            );
        }
        let lagging = TelemetrySample {
            psi_actual_rad: [1.0, 2.0, 3.05, 4.0],
            ..holding()
        };
        assert!(
            pose_at_rest(&lagging)
                .unwrap_err()
                .starts_with("psi_2L is 0.0500 rad")
        );
        let stopped = TelemetrySample {
            flags: FLAG_QUICK_STOP,
            ..holding()
        };
        assert!(
            pose_at_rest(&stopped)
                .unwrap_err()
                .contains("quick-stopped")
        );
    }

    #[test]
    fn poses_take_exactly_four_angles() {
        assert_eq!(
            four("--to-rad", &[1.0, 2.0, 3.0, 4.0]).unwrap(),
            [1.0, 2.0, 3.0, 4.0]
        );
        let e = four("--to-rad", &[1.0]).unwrap_err().to_string();
        assert_eq!(
            e,
            "--to-rad takes four angles in rad (psi_1L, psi_1R, psi_2L, psi_2R), not 1"
        );
    }
}
