//! `pmc replay`: replay a table against `pmc drive-sim` on a virtual CAN bus and summarise it
//! (docs/replay.md).
//!
//! Checks (or creates) the interface, starts `pmc drive-sim --start-at-table` and `pmc executor
//! --table --cycles` as child processes of this binary, collects the executor's telemetry over
//! iceoryx2, stops everything, and prints the counts, the largest tracking error and the least
//! torque margin per motor beside the table's own predicted margin.
//!
//! With `--power-on-rad` and `--stop-on-path-at-s` the run is the operator's day instead
//! (module [`scenario`]): power-on elsewhere, the transfer to TABLE's start, TABLE, a stop on
//! the path and the resume.

mod scenario;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};

use pmc_config::{CellConfig, PmcConfig};
use pmc_model::{ForwardKinematicsOptions, Kinematics, MOTOR_NAMES, Pose, Robot};
use pmc_rt::InterfaceName;
use pmc_rt::{FLAG_TABLE_ACTIVE, install_stop_signal_handlers, stop_signal_flag};
use pmc_rt::{TelemetrySample, TelemetrySubscriber};
use pmc_table::{LookupTable, read_file};

use super::drive_sim::{PlantArgs, PlantKind, per_motor};
use super::plot::{Series, color, line_chart};
use scenario::{Progress, ScenarioOptions, ScenarioRun, ScenarioSummary};

/// Arguments of this subcommand.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The table to replay.
    #[arg(value_name = "TABLE.pmct")]
    pub table: PathBuf,
    /// Table cycles to run (the executor runs N x ticks-per-cycle periods).
    #[arg(long, value_name = "N", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub cycles: u64,
    /// The virtual CAN interface (created as vcan if it does not exist and we may).
    #[arg(long, value_name = "IF", default_value = "vcan0")]
    pub iface: String,
    /// The cell file (its interface is replaced by --iface).
    #[arg(long, value_name = "FILE", default_value = "rt-config/cell.toml")]
    pub cell: PathBuf,
    /// The robot model handed to the executor.
    #[arg(long, value_name = "FILE", default_value = "rt-config/pmc.toml")]
    pub robot: PathBuf,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Draw the last streamed cycle into this folder: replay-torque.svg (each motor's torque
    /// actual beside the feed-forward sent) and replay-tracking-error.svg.
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// The plant drive-sim runs (its --twin-robot defaults to --robot here).
    #[command(flatten)]
    pub plant: PlantArgs,
    /// Power the drives on at these motor angles (rad, motor order) instead of TABLE's start:
    /// the executor starts holding there with no table, replay plans the transfer to TABLE's
    /// start, publishes it, then TABLE (docs/replay.md, "The operator's day").
    #[arg(
        long,
        value_name = "P1,P2,P3,P4",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub power_on_rad: Option<Vec<f64>>,
    /// Stop on the path this many seconds after TABLE started (by its ticks), hold at rest for
    /// 0.2 s, resume; the run still ends after TABLE's --cycles.
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    pub stop_on_path_at_s: Option<f64>,
}

/// Per-motor results of a replay.
#[derive(Debug, Clone, Default, serde::Serialize)]
struct MotorSummary {
    name: &'static str,
    peak_torque_nm: f64,
    /// peak - max |tau_ff| over the table's samples.
    predicted_margin_nm: f64,
    /// peak - max |tau_ff| over the setpoints the executor streamed (at its ticks).
    predicted_margin_at_ticks_nm: f64,
    /// min over the streamed ticks of peak - |tau_actual|.
    least_margin_nm: f64,
    /// max |psi_set(k) - psi_actual(k + 1)| (the TPDO of tick k arrives at tick k + 1).
    max_tracking_error_rad: f64,
    /// max |tau_actual(k + 1) - tau_ff(k)|: the servo model's tracking term (plus rounding).
    max_tracking_torque_nm: f64,
    /// The same over the settled ticks only ([`settle_ticks`] on time before them): what the
    /// feed-forward leaves to the servo, without its recovery from skipped or late ticks.
    max_settled_tracking_torque_nm: f64,
    /// least_margin - predicted_margin_at_ticks.
    margin_vs_prediction_nm: f64,
    /// The drive's torque limit (N m): --drive-peak-torque-nm, or the cell's peak torque.
    drive_limit_nm: f64,
    /// Streamed ticks whose drive-reported torque sat at the drive's limit (within one per
    /// mille of the rated torque): the drive wanted more and clamped it.
    saturated_ticks: u64,
    /// max |tau_actual| over the streamed ticks (N m), from the drives' TPDOs.
    max_torque_actual_nm: f64,
    /// The same over the settled ticks only: the motion's torque without the recoveries
    /// from skipped or late ticks.
    max_settled_torque_actual_nm: f64,
    /// With --stop-on-path-at-s: min of the telemetry's margin_nm from the first tick
    /// stopping on the path to the first at rest (absent without the option).
    #[serde(skip_serializing_if = "Option::is_none")]
    least_margin_during_stop_nm: Option<f64>,
}

/// The whole summary.
#[derive(Debug, Clone, Default, serde::Serialize)]
struct Summary {
    table: String,
    table_id: u64,
    cycle_time_s: f64,
    iface: String,
    period_us: u32,
    ticks_per_cycle: u64,
    cycles: u64,
    executor_cycles: u64,
    executor_exit_ok: bool,
    executor_stop: String,
    ticks: u64,
    frames_sent: u64,
    frames_received: u64,
    deadline_misses: u64,
    tpdo_missing: u64,
    tpdo_duplicate: u64,
    can_errors: u64,
    telemetry_samples: u64,
    telemetry_lost: u64,
    telemetry_dropped: u64,
    streamed_ticks: u64,
    /// Streamed tick pairs judged after [`settle_ticks`] on time (the settled tracking torque's).
    settled_ticks: u64,
    bad_frames: u64,
    /// What drive-sim's drives moved: "twin" or "ideal".
    plant: String,
    /// The twin's robot file ("" for the ideal plant).
    twin_robot: String,
    /// max over the streamed ticks of |p(psi_set(k)) - p(psi_actual(k + 1))| (mm): the
    /// moving plate's distance from where the table put it, by the forward kinematics of
    /// --robot (NaN where the kinematics fails).
    max_path_error_mm: f64,
    /// The same over the settled ticks only (without the recoveries from skipped ticks).
    max_settled_path_error_mm: f64,
    motors: Vec<MotorSummary>,
    /// With --power-on-rad or --stop-on-path-at-s: the scenario's fields, at the top level
    /// (absent without the options).
    #[serde(flatten)]
    scenario: Option<ScenarioSummary>,
}

pub(super) fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let iface =
        InterfaceName::new(&args.iface).map_err(|e| anyhow!("--iface {:?}: {e}", args.iface))?;
    let table = read_file(&args.table)?;
    let cell_path = std::fs::canonicalize(&args.cell)
        .with_context(|| format!("--cell {}", args.cell.display()))?;
    let mut cell = CellConfig::load(&cell_path)?;
    cell.can.interface = iface;
    // Bad options fail before anything touches the bus.
    let scenario_opts = ScenarioOptions::check(
        args.power_on_rad.as_deref(),
        args.stop_on_path_at_s,
        &cell,
        &args.cell,
        &table,
        &args.table,
        args.cycles,
    )?;
    ensure_interface(&args.iface, &args.table)?;

    let period_s = f64::from(cell.rt.period_us) / 1e6;
    let cycle_s = table.header().cycle_time_s;
    let ticks_per_cycle = (cycle_s / period_s - 1e-9).ceil().max(1.0) as u64;
    if ((cycle_s / period_s) - ticks_per_cycle as f64).abs() > 1e-6 {
        eprintln!(
            "pmc replay: warning: the cycle ({cycle_s} s) is no whole number of periods \
             ({period_s} s); running {ticks_per_cycle} ticks per cycle"
        );
    }
    // The scenario's run is longer than TABLE's cycles by the hold, the transfer and the stop:
    // replay ends it itself, by telemetry (no --cycles).
    let executor_cycles = if scenario_opts.is_some() {
        0
    } else {
        args.cycles * ticks_per_cycle
    };

    let dir = TempDir::new()?;
    let tmp_cell = dir.0.join("cell.toml");
    write_cell(&cell_path, &args.iface, &tmp_cell)?;

    if let Err(e) = install_stop_signal_handlers() {
        eprintln!("pmc replay: warning: {e}: Ctrl-C will not stop the children in order");
    }
    let stop = stop_signal_flag();

    // Subscribe before the executor publishes its first sample.
    let mut subscriber = TelemetrySubscriber::open(iface.as_str())
        .map_err(|e| anyhow!("telemetry of cell {}: {e}", iface.as_str()))?;

    let exe = std::env::current_exe().context("cannot find this pmc binary")?;
    let table_path = std::fs::canonicalize(&args.table)?;
    let robot = std::fs::canonicalize(&args.robot)
        .with_context(|| format!("--robot {}", args.robot.display()))?;
    let twin_robot = match &args.plant.twin_robot {
        Some(p) => {
            std::fs::canonicalize(p).with_context(|| format!("--twin-robot {}", p.display()))?
        }
        None => robot.clone(),
    };
    let robot_cfg = PmcConfig::load(&robot)?;
    let model = robot_cfg.robot;
    let limits = per_motor(
        "--drive-peak-torque-nm",
        &args.plant.drive_peak_torque_nm,
        f64::NAN,
    )?;

    let power_on = scenario_opts.and_then(|o| o.power_on_rad);
    let before = can_receivers(&args.iface);
    let mut sim = Command::new(&exe);
    sim.args(["drive-sim", "--cell"])
        .arg(&tmp_cell)
        .args(["--iface", &args.iface]);
    match power_on {
        Some(p) => sim.arg(format!(
            "--position-rad={},{},{},{}",
            p[0], p[1], p[2], p[3]
        )),
        None => sim.arg("--start-at-table").arg(&table_path),
    };
    let sim = sim
        .args(args.plant.to_args(&twin_robot))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot start pmc drive-sim")?;
    let mut sim = Guard::new("drive-sim", sim);
    // Wait until drive-sim's socket is bound (its boot-up goes out then).
    let t0 = Instant::now();
    while can_receivers(&args.iface) <= before && t0.elapsed() < Duration::from_secs(3) {
        if let Some(st) = sim.try_wait()? {
            bail!("pmc drive-sim ended at once ({st})");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100));

    let mut exec = Command::new(&exe);
    exec.args(["executor", "--cell"])
        .arg(&tmp_cell)
        .arg("--robot")
        .arg(&robot)
        .args(["--iface", &args.iface]);
    if power_on.is_none() {
        // Preloaded, switched in once the drives are enabled at its start.
        exec.arg("--table").arg(&table_path);
    }
    if scenario_opts.is_none() {
        exec.args(["--cycles", &executor_cycles.to_string()]);
    }
    let exec = exec
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot start pmc executor")?;
    let mut exec = Guard::new("executor", exec);
    let mut exec_stdout = exec.child_mut().stdout.take().expect("piped stdout");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = exec_stdout.read_to_string(&mut s);
        s
    });

    let mut acc = Accumulator::new(&cell, &table, limits, model);
    let mut scenario = scenario_opts.map(|o| {
        ScenarioRun::new(
            o,
            &cell,
            &args.cell,
            &robot_cfg,
            &table,
            &args.table,
            args.cycles,
            Instant::now(),
        )
    });
    // The scenario's end (Ok) or what went wrong in it (Err); the executor is stopped then.
    let mut scenario_end: Option<Result<(), String>> = None;
    let mut signalled = false;
    let status = loop {
        while let Some(s) = subscriber.try_recv() {
            acc.add(&s);
            if let Some(sc) = &mut scenario {
                sc.add(&s);
            }
        }
        if let Some(st) = exec.try_wait()? {
            break st;
        }
        if let Some(sc) = &mut scenario
            && scenario_end.is_none()
        {
            let end = match sc.step(Instant::now()) {
                Ok(Progress::Running) => None,
                Ok(Progress::Done) => Some(Ok(())),
                Err(e) => {
                    eprintln!("pmc replay: {e}: stopping the executor");
                    Some(Err(e))
                }
            };
            if end.is_some() {
                // SIGTERM: the executor stops the drives in order and exits 0.
                exec.terminate();
                scenario_end = end;
            }
        }
        if stop.load(Ordering::Relaxed) && !signalled {
            eprintln!("pmc replay: stop requested: stopping the executor");
            exec.terminate();
            signalled = true;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    // The executor's final drain has published everything: take the rest.
    let t_end = Instant::now();
    while t_end.elapsed() < Duration::from_millis(200) {
        while let Some(s) = subscriber.try_recv() {
            acc.add(&s);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    exec.disarm();
    if let Some(sc) = &mut scenario {
        // Its threads end once the executor's services are gone.
        sc.wind_down(Duration::from_secs(3));
    }
    sim.terminate();
    let sim_status = sim.wait_timeout(Duration::from_secs(5));
    sim.disarm();
    let stdout = reader.join().unwrap_or_default();
    if !args.json {
        eprint!("{stdout}");
    }
    if let Err(e) = sim_status {
        eprintln!("pmc replay: warning: drive-sim: {e}");
    }

    let mut summary = acc.finish();
    summary.table = args.table.display().to_string();
    summary.table_id = table.header().table_id;
    summary.cycle_time_s = cycle_s;
    summary.iface = args.iface.clone();
    summary.period_us = cell.rt.period_us;
    summary.ticks_per_cycle = ticks_per_cycle;
    summary.cycles = args.cycles;
    summary.executor_cycles = executor_cycles;
    summary.executor_exit_ok = status.success();
    summary.telemetry_lost = subscriber_lost(&acc);
    summary.plant = args.plant.plant.name().to_owned();
    if args.plant.plant == PlantKind::Twin {
        summary.twin_robot = twin_robot.display().to_string();
    }
    parse_executor_summary(&stdout, &mut summary);
    if let Some(sc) = &scenario {
        let (fields, stop_margins) = sc.summary(&robot_cfg.robot, &table);
        for (m, least) in summary.motors.iter_mut().zip(stop_margins) {
            m.least_margin_during_stop_nm = fields.stop_on_path_at_s.map(|_| least);
        }
        summary.scenario = Some(fields);
    }

    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_summary(&summary);
    }
    // After the summary: a picture that cannot be drawn loses no number.
    if let Some(dir) = &args.plot {
        acc.plot(dir, &summary)
            .with_context(|| format!("--plot {}", dir.display()))?;
    }
    if signalled {
        bail!("stopped by a signal before the {} cycles", args.cycles);
    }
    if let Some(Err(e)) = scenario_end {
        bail!("{e}");
    }
    if !status.success() {
        bail!("pmc executor failed ({status})");
    }
    if scenario.is_some() && scenario_end.is_none() {
        bail!(
            "pmc executor ended ({}) before the scenario did",
            summary.executor_stop
        );
    }
    Ok(())
}

/// `pmc executor`'s summary lines into the summary.
fn parse_executor_summary(stdout: &str, s: &mut Summary) {
    let first_num = |rest: &str| -> u64 {
        rest.split_whitespace()
            .next()
            .and_then(|n| n.parse().ok())
            .unwrap_or(0)
    };
    for line in stdout.lines() {
        let l = line.trim();
        if let Some(r) = l.strip_prefix("pmc executor: stopped: ") {
            s.executor_stop = r.to_string();
        } else if let Some(r) = l.strip_prefix("ticks") {
            s.ticks = first_num(r);
        } else if let Some(r) = l.strip_prefix("frames sent") {
            s.frames_sent = first_num(r);
        } else if let Some(r) = l.strip_prefix("frames received") {
            s.frames_received = first_num(r);
        } else if let Some(r) = l.strip_prefix("deadline misses") {
            s.deadline_misses = first_num(r);
        } else if let Some(r) = l.strip_prefix("CAN errors") {
            s.can_errors = first_num(r);
        } else if let Some(r) = l.strip_prefix("TPDOs") {
            // "TPDOs  0 missing, 0 duplicate; ..."
            let mut words = r.split_whitespace();
            s.tpdo_missing = words.next().and_then(|n| n.parse().ok()).unwrap_or(0);
            let _ = words.next();
            s.tpdo_duplicate = words.next().and_then(|n| n.parse().ok()).unwrap_or(0);
        }
    }
}

fn subscriber_lost(acc: &Accumulator) -> u64 {
    acc.lost
}

fn print_summary(s: &Summary) {
    println!(
        "pmc replay: {} (id {:#x}, cycle {} s) on {}, period {} us",
        s.table, s.table_id, s.cycle_time_s, s.iface, s.period_us
    );
    println!(
        "  cycles           {} ({} ticks each, executor --cycles {}); executor: {}",
        s.cycles, s.ticks_per_cycle, s.executor_cycles, s.executor_stop
    );
    println!(
        "  ticks            {} ({} streamed the table, {} of them settled)",
        s.ticks, s.streamed_ticks, s.settled_ticks
    );
    println!("  frames sent      {}", s.frames_sent);
    println!("  frames received  {}", s.frames_received);
    println!(
        "  TPDOs            {} missing, {} duplicate; {} bad frames",
        s.tpdo_missing, s.tpdo_duplicate, s.bad_frames
    );
    println!("  deadline misses  {}", s.deadline_misses);
    println!("  CAN errors       {}", s.can_errors);
    println!(
        "  plant            {}{}; path error at most {:.3} mm ({:.3} mm settled)",
        s.plant,
        if s.twin_robot.is_empty() {
            String::new()
        } else {
            format!(" ({})", s.twin_robot)
        },
        s.max_path_error_mm,
        s.max_settled_path_error_mm
    );
    println!(
        "  telemetry        {} samples, {} lost by this subscriber, {} dropped by the executor",
        s.telemetry_samples, s.telemetry_lost, s.telemetry_dropped
    );
    println!(
        "  motor   peak N m  predicted N m  at ticks N m  least margin N m  diff N m  tracking N m  settled N m  max error rad  max tau N m  saturated"
    );
    for m in &s.motors {
        println!(
            "  {:<6} {:>9.4} {:>14.4} {:>13.4} {:>17.4} {:>9.4} {:>13.4} {:>12.4} {:>14.5} {:>13.4} {:>10}",
            m.name,
            m.peak_torque_nm,
            m.predicted_margin_nm,
            m.predicted_margin_at_ticks_nm,
            m.least_margin_nm,
            m.margin_vs_prediction_nm,
            m.max_tracking_torque_nm,
            m.max_settled_tracking_torque_nm,
            m.max_tracking_error_rad,
            m.max_torque_actual_nm,
            m.saturated_ticks
        );
    }
    if let Some(sc) = &s.scenario {
        print_scenario(sc, &s.motors);
    }
}

/// The scenario's lines of the summary: `-` where a part did not run.
fn print_scenario(sc: &ScenarioSummary, motors: &[MotorSummary]) {
    let fmt = |v: Option<f64>, unit: &str, sci: bool| {
        v.map_or_else(
            || "-".into(),
            |v| {
                if sci {
                    format!("{v:.3e}{unit}")
                } else {
                    format!("{v:.6}{unit}")
                }
            },
        )
    };
    let num = |v, unit| fmt(v, unit, false);
    if let Some(p) = sc.power_on_rad {
        println!(
            "  transfer         from ({:.6}, {:.6}, {:.6}, {:.6}) rad: planned {}, measured {} \
             (table {})",
            p[0],
            p[1],
            p[2],
            p[3],
            num(sc.transfer_time_s, " s"),
            num(sc.transfer_time_measured_s, " s"),
            sc.transfer_table_id
                .map_or_else(|| "-".into(), |id| format!("{id:#018x}"))
        );
    }
    if let Some(t) = sc.stop_on_path_at_s {
        println!(
            "  stop on path     asked at {t} s, sent at {}, begun at {}; stopping {} over {} of \
             s; resumed {} after {}",
            num(sc.stop_command_at_s, " s"),
            num(sc.stop_started_at_s, " s"),
            num(sc.stop_time_s, " s"),
            num(sc.stop_distance, ""),
            sc.resumed.unwrap_or(false),
            num(sc.resume_time_s, " s"),
        );
        println!(
            "  off the path     at most {} (max of |dx|, |dy|, |dz| in m, |dphi| in rad): {} in \
             x, y, z, {} in phi",
            fmt(sc.stop_path_deviation_max, "", true),
            fmt(sc.stop_path_deviation_xyz_m, " m", true),
            fmt(sc.stop_path_deviation_phi_rad, " rad", true),
        );
        let margins: Vec<String> = motors
            .iter()
            .map(|m| format!("{} {}", m.name, num(m.least_margin_during_stop_nm, " N m")))
            .collect();
        println!("  stop margins     {}", margins.join(", "));
    }
    println!("  table cycles     {} done", sc.table_cycles_done);
}

/// How long the loop must have been on time (no tick skipped, woken less than half a period
/// late, every TPDO in) before a tick counts as settled, at least. drive-sim's servo (wn =
/// 100 rad/s, zeta = 1) recovers from a step as (1 + wn t) e^(-wn t): 4 % left after 50 ms,
/// 0.05 % after 100 ms, i.e. after wn t = 10.
const SETTLE_US: u64 = 100_000;

/// The same in periods, at least: drive-sim cuts wn to 0.25 / T at long periods (25 rad/s at
/// 10 ms), so wn t = 10 takes 40 periods there (400 ms), not 100 ms.
const SETTLE_PERIODS: u64 = 40;

/// Ticks on time before a tick counts as settled at a period of `period_us`.
fn settle_ticks(period_us: u32) -> u64 {
    SETTLE_US
        .div_ceil(u64::from(period_us).max(1))
        .max(SETTLE_PERIODS)
}

/// Collects the telemetry of the ticks that streamed the table.
struct Accumulator {
    motors: Vec<MotorSummary>,
    prev: Option<TelemetrySample>,
    samples: u64,
    streamed: u64,
    lost: u64,
    last: Option<TelemetrySample>,
    seen_margin: bool,
    /// Half the cell's period: a later wake-up disturbs the servo.
    late_ns: u64,
    /// [`settle_ticks`] of the cell's period.
    settle_ticks: u64,
    /// Ticks on time in a row up to the last sample.
    on_time: u64,
    /// Tick pairs judged that were settled.
    settled: u64,
    /// Per motor: a reported torque this close to the limit is a saturated tick (N m).
    saturated_at_nm: [f64; 4],
    /// TABLE's id: the ticks judged are its.
    table_id: u64,
    /// --robot's model, for the path error.
    robot: Robot,
    /// The last pose found by the forward kinematics (the next one's guess).
    guess: Pose,
    max_path_error_mm: f64,
    max_settled_path_error_mm: f64,
    /// The judged tick pairs of the table cycle being streamed and of the last whole one.
    trace: Vec<TracePoint>,
    last_cycle: Vec<TracePoint>,
}

/// One judged tick pair, for the pictures.
#[derive(Debug, Clone, Copy)]
struct TracePoint {
    table_cycle: u64,
    t_cycle_s: f64,
    tau_ff_nm: [f64; 4],
    tau_actual_nm: [f64; 4],
    error_rad: [f64; 4],
}

impl Accumulator {
    /// `limits`: the drives' torque limits (NaN: the cell's peak torque).
    fn new(cell: &CellConfig, table: &LookupTable, limits: [f64; 4], robot: Robot) -> Self {
        let limit = |j: usize| {
            if limits[j].is_finite() {
                limits[j]
            } else {
                cell.drives[j].peak_torque_nm
            }
        };
        let motors = (0..4)
            .map(|j| {
                let peak = cell.drives[j].peak_torque_nm;
                let max_ff = table
                    .records()
                    .iter()
                    .map(|r| r.tau_ff[j].abs())
                    .fold(0.0, f64::max);
                MotorSummary {
                    name: MOTOR_NAMES[j],
                    peak_torque_nm: peak,
                    predicted_margin_nm: peak - max_ff,
                    predicted_margin_at_ticks_nm: f64::INFINITY,
                    least_margin_nm: f64::INFINITY,
                    drive_limit_nm: limit(j),
                    ..MotorSummary::default()
                }
            })
            .collect();
        Self {
            motors,
            prev: None,
            samples: 0,
            streamed: 0,
            lost: 0,
            last: None,
            seen_margin: false,
            late_ns: u64::from(cell.rt.period_us) * 500,
            settle_ticks: settle_ticks(cell.rt.period_us),
            on_time: 0,
            settled: 0,
            saturated_at_nm: std::array::from_fn(|j| {
                limit(j) - cell.drives[j].units.rated_torque_nm() / 1000.0
            }),
            guess: ForwardKinematicsOptions::default().guess,
            table_id: table.header().table_id,
            robot,
            max_path_error_mm: 0.0,
            max_settled_path_error_mm: 0.0,
            trace: Vec::new(),
            last_cycle: Vec::new(),
        }
    }

    /// The moving plate's distance (mm) between the poses of `set` and `actual`.
    fn path_error_mm(&mut self, set: &[f64; 4], actual: &[f64; 4]) -> f64 {
        let fk = |psi: &[f64; 4], guess: Pose| {
            let opts = ForwardKinematicsOptions {
                guess,
                ..ForwardKinematicsOptions::default()
            };
            self.robot.forward_kinematics(psi, &opts).ok()
        };
        let Some(want) = fk(set, self.guess) else {
            return f64::NAN;
        };
        let Some(got) = fk(actual, want) else {
            return f64::NAN;
        };
        self.guess = want;
        1e3 * ((0..3).map(|i| (want[i] - got[i]).powi(2)).sum::<f64>()).sqrt()
    }

    fn add(&mut self, s: &TelemetrySample) {
        self.samples += 1;
        if let Some(l) = &self.last
            && s.tick > l.tick + 1
        {
            // Gaps in `tick` are skipped deadlines (counted by the executor) or samples this
            // subscriber lost; the executor's deadline-miss count tells them apart.
            self.lost += s.tick - l.tick - 1;
        }
        // On time: the next tick, none skipped, every drive's TPDO in (a late one means the
        // drive, or the bus, was held up).
        let in_step = self
            .last
            .is_some_and(|l| s.tick == l.tick + 1 && s.deadline_misses == l.deadline_misses)
            && s.tpdo_missing == [0; 4];
        self.on_time = if in_step && s.wake_latency_ns < self.late_ns {
            self.on_time + 1
        } else {
            0
        };
        self.last = Some(*s);
        // TABLE's ticks only: not a transfer before it (--power-on-rad).
        let active =
            s.flags & FLAG_TABLE_ACTIVE != 0 && s.table_id != 0 && s.table_id == self.table_id;
        // The TPDO read at tick k + 1 answers the setpoint of tick k; after skipped ticks (no
        // SYNC, no setpoint, no sample) the first TPDO read answers the last setpoint sent. A
        // gap the deadline misses do not explain is samples this subscriber lost: no pair.
        // (Judging only k, k + 1 left the torque right after a skip out of the least margin,
        // which `pmc monitor` on the same telemetry showed: 2.39 N m against 3.05 N m in a
        // fresh-clone CI run.)
        let answers = |p: &TelemetrySample| {
            s.tick > p.tick
                && s.tick - p.tick - 1 == s.deadline_misses.saturating_sub(p.deadline_misses)
        };
        if let Some(p) = self.prev.filter(answers)
            && active
        {
            self.seen_margin = true;
            let settled = self.on_time >= self.settle_ticks;
            self.settled += u64::from(settled);
            let path = self.path_error_mm(&p.psi_set_rad, &s.psi_actual_rad);
            // NaN (no pose) wins over every number: the report shows it.
            let worse = |m: f64| {
                if path.is_nan() || m.is_nan() {
                    f64::NAN
                } else {
                    m.max(path)
                }
            };
            self.max_path_error_mm = worse(self.max_path_error_mm);
            if settled {
                self.max_settled_path_error_mm = worse(self.max_settled_path_error_mm);
            }
            if self
                .trace
                .last()
                .is_some_and(|t| t.table_cycle != p.table_cycle)
            {
                self.last_cycle = std::mem::take(&mut self.trace);
            }
            self.trace.push(TracePoint {
                table_cycle: p.table_cycle,
                t_cycle_s: p.t_cycle_s,
                tau_ff_nm: p.tau_ff_nm,
                tau_actual_nm: s.tau_actual_nm,
                error_rad: std::array::from_fn(|j| p.psi_set_rad[j] - s.psi_actual_rad[j]),
            });
            for (j, m) in self.motors.iter_mut().enumerate() {
                let tau = s.tau_actual_nm[j].abs();
                m.max_torque_actual_nm = m.max_torque_actual_nm.max(tau);
                if settled {
                    m.max_settled_torque_actual_nm = m.max_settled_torque_actual_nm.max(tau);
                }
                m.saturated_ticks += u64::from(tau >= self.saturated_at_nm[j]);
                let err = (p.psi_set_rad[j] - s.psi_actual_rad[j]).abs();
                m.max_tracking_error_rad = m.max_tracking_error_rad.max(err);
                let track = (s.tau_actual_nm[j] - p.tau_ff_nm[j]).abs();
                m.max_tracking_torque_nm = m.max_tracking_torque_nm.max(track);
                if settled {
                    m.max_settled_tracking_torque_nm = m.max_settled_tracking_torque_nm.max(track);
                }
                m.least_margin_nm = m.least_margin_nm.min(s.margin_nm[j]);
                m.predicted_margin_at_ticks_nm = m
                    .predicted_margin_at_ticks_nm
                    .min(m.peak_torque_nm - p.tau_ff_nm[j].abs());
            }
        }
        if active {
            self.streamed += 1;
            self.prev = Some(*s);
        } else {
            self.prev = None;
        }
    }

    fn finish(&self) -> Summary {
        let mut motors = self.motors.clone();
        for m in &mut motors {
            if !self.seen_margin {
                m.least_margin_nm = f64::NAN;
                m.predicted_margin_at_ticks_nm = f64::NAN;
            }
            m.margin_vs_prediction_nm = m.least_margin_nm - m.predicted_margin_at_ticks_nm;
        }
        let last = self.last.unwrap_or_default();
        Summary {
            telemetry_samples: self.samples,
            telemetry_dropped: last.telemetry_dropped,
            streamed_ticks: self.streamed,
            settled_ticks: self.settled,
            bad_frames: last.bad_frames,
            max_path_error_mm: self.max_path_error_mm,
            max_settled_path_error_mm: self.max_settled_path_error_mm,
            motors,
            ..Summary::default()
        }
    }

    /// Draws the last whole streamed cycle (or the one streaming, if none ended) into `dir`.
    fn plot(&self, dir: &Path, s: &Summary) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("--plot {}", dir.display()))?;
        let points = if self.last_cycle.is_empty() {
            &self.trace
        } else {
            &self.last_cycle
        };
        if points.is_empty() {
            bail!("no streamed tick to draw");
        }
        let what = format!(
            "{} on the {} plant",
            Path::new(&s.table)
                .file_name()
                .map_or_else(|| s.table.clone(), |n| n.to_string_lossy().into_owned()),
            s.plant
        );
        let series =
            |f: &dyn Fn(&TracePoint, usize) -> f64, j: usize, suffix: &str, dashed| Series {
                name: format!("{}{suffix}", MOTOR_NAMES[j]),
                points: points.iter().map(|t| (t.t_cycle_s, f(t, j))).collect(),
                color: color(j),
                dashed,
            };
        let mut torque = Vec::new();
        for j in 0..4 {
            torque.push(series(&|t, j| t.tau_actual_nm[j], j, " actual", false));
            torque.push(series(&|t, j| t.tau_ff_nm[j], j, " feed-forward", true));
        }
        line_chart(
            &dir.join("replay-torque.svg"),
            &format!("Torque: {what}"),
            "t in cycle (s)",
            "torque (N m)",
            &torque,
        )?;
        let error: Vec<Series> = (0..4)
            .map(|j| series(&|t, j| 1e3 * t.error_rad[j], j, "", false))
            .collect();
        line_chart(
            &dir.join("replay-tracking-error.svg"),
            &format!("Tracking error: {what}"),
            "t in cycle (s)",
            "psi_set - psi_actual (mrad)",
            &error,
        )
    }
}

/// Makes sure `iface` is a CAN interface that is up: creates it as vcan where it may.
fn ensure_interface(iface: &str, table: &Path) -> anyhow::Result<()> {
    let sys = Path::new("/sys/class/net").join(iface);
    let exe = std::env::current_exe()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|_| "pmc".into());
    let rest: Vec<String> = std::env::args().skip(1).collect();
    let rest = if rest.is_empty() {
        format!("replay {}", table.display())
    } else {
        rest.join(" ")
    };
    let run_hint = format!("`hil-tests/uml/run.sh {exe} {rest}`");
    if !sys.exists() {
        let add = Command::new("ip")
            .args(["link", "add", "dev", iface, "type", "vcan"])
            .stdout(Stdio::null())
            .output();
        match add {
            Ok(o) if o.status.success() => eprintln!("pmc replay: created vcan {iface}"),
            Ok(o) => {
                let err = String::from_utf8_lossy(&o.stderr);
                let what = if err.contains("Unknown device type") {
                    format!(
                        "no CAN in this kernel (vcan unknown): run it through {run_hint}, or on a \
                         kernel with SocketCAN load the module (`sudo modprobe vcan`)"
                    )
                } else if err.contains("Operation not permitted") {
                    format!(
                        "not allowed to create it: `sudo ip link add dev {iface} type vcan && \
                         sudo ip link set up {iface}`, or run it through {run_hint}"
                    )
                } else {
                    format!(
                        "`ip link add dev {iface} type vcan` failed ({}): `sudo modprobe vcan`, \
                         or run it through {run_hint}",
                        err.trim()
                    )
                };
                bail!("CAN interface {iface} does not exist; {what}");
            }
            Err(e) => bail!(
                "CAN interface {iface} does not exist and `ip` cannot run ({e}): create it \
                 (`sudo ip link add dev {iface} type vcan && sudo ip link set up {iface}`) or \
                 run it through {run_hint}"
            ),
        }
    }
    let kind = std::fs::read_to_string(sys.join("type")).unwrap_or_default();
    if kind.trim() != "280" {
        bail!(
            "{iface} is no CAN interface (type {}), choose another --iface",
            kind.trim()
        );
    }
    let flags = std::fs::read_to_string(sys.join("flags")).unwrap_or_default();
    let up =
        u32::from_str_radix(flags.trim().trim_start_matches("0x"), 16).is_ok_and(|f| f & 1 != 0);
    if !up {
        let ok = Command::new("ip")
            .args(["link", "set", "up", iface])
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            bail!(
                "CAN interface {iface} is down and cannot be brought up: `sudo ip link set up {iface}`"
            );
        }
    }
    Ok(())
}

/// The cell file with `can.interface` set to `iface`.
fn write_cell(from: &Path, iface: &str, to: &Path) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(from)?;
    let mut doc: toml::Table =
        toml::from_str(&text).with_context(|| format!("{}", from.display()))?;
    let can = doc
        .get_mut("can")
        .and_then(|v| v.as_table_mut())
        .ok_or_else(|| anyhow!("{}: no [can] table", from.display()))?;
    can.insert("interface".into(), toml::Value::String(iface.into()));
    std::fs::write(to, toml::to_string(&doc)?)?;
    CellConfig::load(to).context("the cell file with the replay's interface")?;
    Ok(())
}

/// Receivers bound on `iface` (the kernel's CAN receive lists).
fn can_receivers(iface: &str) -> usize {
    ["/proc/net/can/rcvlist_all", "/proc/net/can/rcvlist_fil"]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .map(|t| {
            t.lines()
                .filter(|l| l.split_whitespace().any(|w| w == iface))
                .count()
        })
        .sum()
}

/// A private temporary folder, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new() -> anyhow::Result<Self> {
        let d = std::env::temp_dir().join(format!("pmc-replay-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).with_context(|| format!("{}", d.display()))?;
        Ok(Self(d))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process that is killed (SIGKILL) and reaped if dropped while armed: on an error or
/// a panic nothing is left running.
struct Guard {
    name: &'static str,
    child: Child,
    armed: bool,
}

impl Guard {
    fn new(name: &'static str, child: Child) -> Self {
        Self {
            name,
            child,
            armed: true,
        }
    }

    fn child_mut(&mut self) -> &mut Child {
        &mut self.child
    }

    fn try_wait(&mut self) -> anyhow::Result<Option<std::process::ExitStatus>> {
        self.child
            .try_wait()
            .with_context(|| format!("waiting for {}", self.name))
    }

    /// SIGTERM: the children stop in order on it.
    fn terminate(&mut self) {
        // Our own child, not yet reaped: its pid cannot have been reused. kill(1) keeps this
        // crate's unsafe code in src/rt/os.rs.
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }

    fn wait_timeout(&mut self, t: Duration) -> anyhow::Result<std::process::ExitStatus> {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.try_wait()? {
                return Ok(st);
            }
            if t0.elapsed() > t {
                let _ = self.child.kill();
                let _ = self.child.wait();
                bail!("{} did not stop on SIGTERM within {t:?}: killed", self.name);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn disarm(&mut self) {
        self.armed = false;
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if self.armed {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Method, PlanRequest, PmcConfig, plan_adept, table_from_plan};

    /// An accumulator for a 10 ms cell, as the hil-tests run: 40 ticks to settle.
    fn accumulator() -> Accumulator {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut cell = CellConfig::load(&root.join("rt-config/cell.toml")).unwrap();
        cell.rt.period_us = 10_000;
        let cfg = PmcConfig::load(&root.join("rt-config/pmc.toml")).unwrap();
        let req = PlanRequest {
            freq_hz: 1.0,
            method: Method::Heuristic,
            samples: 200,
        };
        let plan = plan_adept(&cfg, req).unwrap();
        let period_s = f64::from(cell.rt.period_us) / 1e6;
        let table = table_from_plan(&plan, &cfg.robot, period_s, 7).unwrap();
        Accumulator::new(&cell, &table, [f64::NAN; 4], cfg.robot)
    }

    /// A streamed tick whose drive torque is `tau_ff + u` on every motor.
    fn sample(tick: u64, misses: u64, latency_ns: u64, u: f64) -> TelemetrySample {
        TelemetrySample {
            flags: FLAG_TABLE_ACTIVE,
            tick,
            table_id: 7,
            tau_ff_nm: [1.0; 4],
            tau_actual_nm: [1.0 + u; 4],
            margin_nm: [2.0; 4],
            deadline_misses: misses,
            wake_latency_ns: latency_ns,
            ..TelemetrySample::default()
        }
    }

    #[test]
    fn without_the_scenario_the_summary_keeps_its_keys() {
        let plain = Summary {
            motors: vec![MotorSummary::default()],
            ..Summary::default()
        };
        let v = serde_json::to_value(&plain).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        // The keys before the scenario's options existed (in serde_json's sorted order).
        assert_eq!(
            keys,
            [
                "bad_frames",
                "can_errors",
                "cycle_time_s",
                "cycles",
                "deadline_misses",
                "executor_cycles",
                "executor_exit_ok",
                "executor_stop",
                "frames_received",
                "frames_sent",
                "iface",
                "max_path_error_mm",
                "max_settled_path_error_mm",
                "motors",
                "period_us",
                "plant",
                "settled_ticks",
                "streamed_ticks",
                "table",
                "table_id",
                "telemetry_dropped",
                "telemetry_lost",
                "telemetry_samples",
                "ticks",
                "ticks_per_cycle",
                "tpdo_duplicate",
                "tpdo_missing",
                "twin_robot"
            ]
        );
        assert_eq!(v["motors"][0].as_object().unwrap().len(), 13);
        let day = Summary {
            scenario: Some(ScenarioSummary::default()),
            motors: vec![MotorSummary {
                least_margin_during_stop_nm: Some(1.0),
                ..MotorSummary::default()
            }],
            ..plain
        };
        let v = serde_json::to_value(&day).unwrap();
        for key in [
            "transfer_time_s",
            "stop_time_s",
            "stop_path_deviation_max",
            "resumed",
        ] {
            assert!(v.get(key).is_some(), "{key} missing: {v}");
        }
        assert_eq!(v["motors"][0]["least_margin_during_stop_nm"], 1.0);
    }

    #[test]
    fn settling_takes_100_ms_or_40_periods() {
        assert_eq!(settle_ticks(2000), 50);
        assert_eq!(settle_ticks(1000), 100);
        assert_eq!(settle_ticks(10_000), 40);
        assert_eq!(settle_ticks(5000), 40);
    }

    #[test]
    fn the_settled_tracking_torque_leaves_out_the_ticks_after_a_skipped_late_or_silent_one() {
        let mut acc = accumulator();
        // 10 ticks to settle here (the rule's own test is above), so the runs below stay short.
        assert_eq!(acc.settle_ticks, 40);
        acc.settle_ticks = 10;
        let late = acc.late_ns;
        let mut tick = 0;
        let feed = |acc: &mut Accumulator, tick: &mut u64, n, misses, latency, u| {
            for _ in 0..n {
                *tick += 1;
                acc.add(&sample(*tick, misses, latency, u));
            }
        };
        // 20 ticks on time with a small tracking term: the last 10 are settled.
        feed(&mut acc, &mut tick, 20, 0, 1_000, 0.1);
        // A skipped tick (a gap, one more deadline miss), then 5 recovering ticks with a large
        // term: judged, but not settled.
        tick += 1;
        feed(&mut acc, &mut tick, 5, 1, 1_000, 2.0);
        // 15 on time: settled again once 10 are on time.
        feed(&mut acc, &mut tick, 15, 1, 1_000, 0.2);
        // One tick woken late, then 3 with a large term: not settled.
        feed(&mut acc, &mut tick, 1, 1, late, 0.2);
        feed(&mut acc, &mut tick, 3, 1, 1_000, 3.0);
        // 12 on time (the last 6 settled), then one with a drive's TPDO missing and 2 with a
        // large term: not settled.
        feed(&mut acc, &mut tick, 12, 1, 1_000, 0.1);
        tick += 1;
        acc.add(&TelemetrySample {
            tpdo_missing: [0, 1, 0, 0],
            ..sample(tick, 1, 1_000, 0.1)
        });
        feed(&mut acc, &mut tick, 2, 1, 1_000, 4.0);
        let s = acc.finish();
        // Settled: the first run's ticks 11-20 (10 on time before each), and the third run's
        // last 10 (its 5 + the second run's 4 on time + itself: 10 from its 6th tick on).
        assert_eq!(s.settled_ticks, 10 + 10 + 6);
        for m in &s.motors {
            assert!((m.max_tracking_torque_nm - 4.0).abs() < 1e-12, "{m:?}");
            assert!(
                (m.max_settled_tracking_torque_nm - 0.2).abs() < 1e-12,
                "{m:?}"
            );
        }
    }
    /// The tick after a skipped one (a gap the deadline misses explain) answers the last
    /// setpoint sent: it is judged, and its torque is in the least margin, as `pmc monitor`
    /// shows it from the same telemetry. A gap they do not explain (samples lost here) pairs
    /// nothing: which setpoint its TPDO answers is unknown.
    #[test]
    fn the_tick_after_a_skip_answers_the_last_setpoint_and_a_lost_sample_pairs_nothing() {
        let with_margin = |tick, misses, u: f64, margin| TelemetrySample {
            margin_nm: [margin; 4],
            ..sample(tick, misses, 1_000, u)
        };
        let mut acc = accumulator();
        for tick in 1..=5 {
            acc.add(&with_margin(tick, 0, 0.1, 2.0));
        }
        // Tick 6 skipped: tick 7 answers tick 5's setpoint, with a recovering torque.
        acc.add(&with_margin(7, 1, 1.5, 0.5));
        let s = acc.finish();
        assert_eq!(s.streamed_ticks, 6);
        for m in &s.motors {
            assert_eq!(m.least_margin_nm, 0.5, "{m:?}");
            assert!((m.max_tracking_torque_nm - 1.5).abs() < 1e-12, "{m:?}");
        }
        // Ticks 8 and 9 lost by the subscriber (no deadline miss more): tick 10 pairs nothing.
        acc.add(&with_margin(10, 1, 3.0, 0.1));
        let s = acc.finish();
        for m in &s.motors {
            assert_eq!(m.least_margin_nm, 0.5, "{m:?}");
            assert!((m.max_tracking_torque_nm - 1.5).abs() < 1e-12, "{m:?}");
        }
    }
}
