//! `pmc drive-sim`: simulate the four CiA 402 drives on a CAN bus (docs/drive-sim.md).
//!
//! Parses the switches, loads rt-config/cell.toml, builds the [`DriveSimConfig`], opens the
//! bus and hands over to [`run_drive_sim`]; the state changes are logged to stderr.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;

use pmc_config::{CELL_DRIVES, CellConfig, PmcConfig};
use pmc_rt::{CanBus, InterfaceName};
use pmc_rt::{MonotonicClock, install_stop_signal_handlers, stop_signal_flag};
use pmc_sim::{
    DriveSim, DriveSimConfig, Friction, ServoModel, SimFaultSwitch, TWIN_SUBSTEPS_DEFAULT,
    TwinConfig, exit_message, run_drive_sim,
};

/// What the drives move (docs/drive-sim.md, "The physical twin").
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlantKind {
    /// One rigid-body PMC that all four drives move together (`--twin-robot`).
    Twin,
    /// Each drive its own rigid inertia, loaded by the feed-forward it receives.
    Ideal,
}

impl PlantKind {
    /// The name on the command line and in replay reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Twin => "twin",
            Self::Ideal => "ideal",
        }
    }
}

/// The plant's switches, shared by `pmc drive-sim` and `pmc replay` (which passes them on).
#[derive(Debug, Clone, clap::Args)]
pub struct PlantArgs {
    /// What the drives move: `twin`, one rigid-body robot (the default), or `ideal`, each
    /// drive a lone inertia handed exactly the feed-forward it receives.
    #[arg(long, value_enum, default_value_t = PlantKind::Twin)]
    pub plant: PlantKind,
    /// The twin's robot file (masses, inertias, payload), which may differ from the planner's
    /// (default: rt-config/pmc.toml; `pmc replay`: its --robot).
    #[arg(long, value_name = "FILE")]
    pub twin_robot: Option<PathBuf>,
    /// The twin's Coulomb friction per motor (N m): one for all four, or four in motor order.
    #[arg(long, value_name = "NM[,NM,NM,NM]", value_delimiter = ',')]
    pub twin_coulomb_nm: Vec<f64>,
    /// The twin's viscous friction per motor (N m s/rad): one for all four, or four.
    #[arg(long, value_name = "NMS[,NMS,NMS,NMS]", value_delimiter = ',')]
    pub twin_viscous_nm_s: Vec<f64>,
    /// Runge-Kutta steps of the twin per SYNC period.
    #[arg(long, value_name = "N", default_value_t = TWIN_SUBSTEPS_DEFAULT)]
    pub twin_substeps: u32,
    /// The drives' own peak torque (N m; one, or four in motor order), where the torque
    /// saturates, instead of the cell file's `drives.peak-torque-nm` (a weaker drive than the
    /// cell file says).
    #[arg(long, value_name = "NM[,NM,NM,NM]", value_delimiter = ',')]
    pub drive_peak_torque_nm: Vec<f64>,
}

impl PlantArgs {
    /// These switches as `pmc drive-sim` arguments, the twin's robot file given as `robot`.
    pub fn to_args(&self, robot: &std::path::Path) -> Vec<std::ffi::OsString> {
        let mut a: Vec<std::ffi::OsString> = vec!["--plant".into(), self.plant.name().into()];
        let list = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
        if self.plant == PlantKind::Twin {
            a.extend(["--twin-robot".into(), robot.as_os_str().to_owned()]);
            a.extend([
                "--twin-substeps".into(),
                self.twin_substeps.to_string().into(),
            ]);
            if !self.twin_coulomb_nm.is_empty() {
                a.extend([
                    "--twin-coulomb-nm".into(),
                    list(&self.twin_coulomb_nm).into(),
                ]);
            }
            if !self.twin_viscous_nm_s.is_empty() {
                a.extend([
                    "--twin-viscous-nm-s".into(),
                    list(&self.twin_viscous_nm_s).into(),
                ]);
            }
        }
        if !self.drive_peak_torque_nm.is_empty() {
            a.extend([
                "--drive-peak-torque-nm".into(),
                list(&self.drive_peak_torque_nm).into(),
            ]);
        }
        a
    }
}

/// One value for all four motors, or four in motor order, from `option` (`default` if none
/// was given).
pub fn per_motor(option: &str, values: &[f64], default: f64) -> anyhow::Result<[f64; CELL_DRIVES]> {
    per_motor_named(option, "value", values, default)
}

/// [`per_motor`], its error naming the values as `what`s ("takes one angle or four").
fn per_motor_named(
    option: &str,
    what: &str,
    values: &[f64],
    default: f64,
) -> anyhow::Result<[f64; CELL_DRIVES]> {
    match values {
        [] => Ok([default; CELL_DRIVES]),
        &[one] => Ok([one; CELL_DRIVES]),
        &[a, b, c, d] => Ok([a, b, c, d]),
        other => anyhow::bail!(
            "{option} takes one {what} or four (motor order), not {}",
            other.len()
        ),
    }
}

/// Arguments of this subcommand.
#[derive(Debug, Clone, clap::Args)]
pub struct DriveSimArgs {
    /// The cell file: node IDs, encoder counts, rated and peak torque, heartbeat, period.
    #[arg(long, value_name = "FILE", default_value = "rt-config/cell.toml")]
    pub cell: PathBuf,
    /// SocketCAN interface (default: the cell's `can.interface`).
    #[arg(long, value_name = "IFACE")]
    pub iface: Option<String>,
    /// Exit after answering this many SYNCs (counting every SYNC seen, in any NMT state).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub exit_after_syncs: Option<u32>,
    /// Motor angles at power-on (rad): one for all four drives, or four in motor order.
    #[arg(
        long,
        value_name = "RAD[,RAD,RAD,RAD]",
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "start_at_table"
    )]
    pub position_rad: Vec<f64>,
    /// Power on at the first sample of this .pmct table (the executor's start pose).
    #[arg(long, value_name = "FILE.pmct")]
    pub start_at_table: Option<PathBuf>,
    /// Servo model: inertia J the tracking loop accelerates (kg m^2).
    #[arg(long, value_name = "KG_M2", default_value_t = ServoModel::DEFAULT.inertia_kg_m2)]
    pub servo_inertia_kg_m2: f64,
    /// Servo model: natural frequency wn of the position loop (rad/s; cut to 0.25 / period).
    #[arg(long, value_name = "RAD_S", default_value_t = ServoModel::DEFAULT.natural_frequency_rad_s)]
    pub servo_natural_frequency_rad_s: f64,
    /// Servo model: damping ratio zeta of the position loop.
    #[arg(long, value_name = "ZETA", default_value_t = ServoModel::DEFAULT.damping_ratio)]
    pub servo_damping: f64,
    /// Servo model: quick stop deceleration (rad/s^2).
    #[arg(long, value_name = "RAD_S2", default_value_t = ServoModel::DEFAULT.quick_stop_decel_rad_s2)]
    pub servo_quick_stop_decel_rad_s2: f64,
    /// Servo model: the master's feed-forward is the load alone, without the motor's own
    /// inertial torque (pmc's tables include it; docs/drive-sim.md, "The servo model").
    #[arg(long)]
    pub servo_feed_forward_without_inertia: bool,
    /// Stop NODE's heartbeat: from power-on (NODE), SECONDS after the first SYNC (NODE@SECONDS)
    /// or at SYNC number K (NODE@#K). Repeatable, one per node.
    #[arg(long, value_name = "NODE[@WHEN]", value_parser = SimFaultSwitch::parse_stop_heartbeat)]
    pub fault_stop_heartbeat: Vec<SimFaultSwitch>,
    /// Make NODE send an EMCY (CODE, default 0x1000) and go to Fault at WHEN (SECONDS after the
    /// first SYNC, or #K for SYNC number K).
    #[arg(long, value_name = "NODE@WHEN[:CODE]", value_parser = SimFaultSwitch::parse_emcy)]
    pub fault_emcy: Vec<SimFaultSwitch>,
    /// Make NODE stop answering anything at WHEN (SECONDS after the first SYNC, or #K).
    #[arg(long, value_name = "NODE@WHEN", value_parser = SimFaultSwitch::parse_silent)]
    pub fault_silent: Vec<SimFaultSwitch>,
    /// In Operation Enabled, no SYNC for this long is an RPDO timeout: each drive sends EMCY
    /// 0x8250 and goes to Fault on its own (its reaction to a lost master). Default: the
    /// cell's heartbeat-consumer-timeout-ms, or 20 SYNC periods if longer; 0 switches it off.
    #[arg(long, value_name = "MS")]
    pub sync_timeout_ms: Option<u64>,
    /// Make NODE refuse Operation Enabled: it stays in Switched On.
    #[arg(long, value_name = "NODE", value_parser = SimFaultSwitch::parse_refuse_enable)]
    pub fault_refuse_enable: Vec<SimFaultSwitch>,
    /// The plant the drives move.
    #[command(flatten)]
    pub plant: PlantArgs,
}

pub(super) fn run(args: &DriveSimArgs) -> anyhow::Result<()> {
    let cell = CellConfig::load(&args.cell)?;
    let interface = match &args.iface {
        Some(name) => {
            InterfaceName::new(name).map_err(|e| anyhow::anyhow!("--iface {name:?}: {e}"))?
        }
        None => cell.can.interface,
    };
    let cfg = build_config(args, &cell)?;
    let twin = twin_config(&args.plant, &cfg)?;
    let mut sim = match twin {
        Some(t) => DriveSim::with_twin(&cfg, t).context("drive-sim --plant twin")?,
        None => DriveSim::new(&cfg),
    };
    install_stop_signal_handlers().context("drive-sim: cannot handle SIGINT/SIGTERM")?;
    let bus = CanBus::open(interface, cell.can.is_fd())?;
    eprintln!("{}", start_message(&cfg, &cell, interface, &args.plant));
    for d in &cfg.drives {
        let [lo, hi] = cell.drives[motor_of(&cfg, d.node.get())].position_limit_rad;
        let psi = d.units.counts_to_rad(d.position_counts);
        if !(lo..=hi).contains(&psi) {
            eprintln!(
                "drive-sim: warning: node {} powers on at {psi:.4} rad, outside its \
                 position-limit-rad [{lo}, {hi}] (use --position-rad or --start-at-table)",
                d.node
            );
        }
    }
    let mut log = std::io::stderr();
    let (exit, counts) = run_drive_sim(
        &mut sim,
        &bus,
        &MonotonicClock,
        stop_signal_flag(),
        &mut log,
    )?;
    eprintln!("{}", exit_message(exit, &counts));
    for d in sim.drives() {
        if d.saturated_samples() > 0 {
            eprintln!(
                "drive-sim: node {}: the wanted torque exceeded the drive's limit at {} samples \
                 (clamped)",
                d.node(),
                d.saturated_samples()
            );
        }
    }
    Ok(())
}

/// The twin's configuration from the switches (`None` for `--plant ideal`).
fn twin_config(p: &PlantArgs, cfg: &DriveSimConfig) -> anyhow::Result<Option<TwinConfig>> {
    let twin_only = [
        ("--twin-robot", p.twin_robot.is_some()),
        ("--twin-coulomb-nm", !p.twin_coulomb_nm.is_empty()),
        ("--twin-viscous-nm-s", !p.twin_viscous_nm_s.is_empty()),
    ];
    if p.plant == PlantKind::Ideal {
        if let Some((name, _)) = twin_only.iter().find(|(_, given)| *given) {
            anyhow::bail!("{name} needs --plant twin (the ideal plant has no robot)");
        }
        return Ok(None);
    }
    if !cfg.drives[0].servo.inertia_in_feed_forward {
        anyhow::bail!(
            "--servo-feed-forward-without-inertia needs --plant ideal: the twin's load is its \
             robot's, whatever the feed-forward"
        );
    }
    let path = p
        .twin_robot
        .clone()
        .unwrap_or_else(|| PathBuf::from("rt-config/pmc.toml"));
    let robot = PmcConfig::load(&path)
        .with_context(|| format!("--twin-robot {}", path.display()))?
        .robot;
    let coulomb = per_motor("--twin-coulomb-nm", &p.twin_coulomb_nm, 0.0)?;
    let viscous = per_motor("--twin-viscous-nm-s", &p.twin_viscous_nm_s, 0.0)?;
    Ok(Some(TwinConfig {
        robot,
        friction: std::array::from_fn(|j| Friction {
            coulomb_nm: coulomb[j],
            viscous_nm_s_per_rad: viscous[j],
        }),
        substeps: p.twin_substeps,
    }))
}

/// The simulator's configuration from the cell and the switches.
fn build_config(args: &DriveSimArgs, cell: &CellConfig) -> anyhow::Result<DriveSimConfig> {
    let mut cfg = DriveSimConfig::from_cell(cell);
    cfg.exit_after_syncs = args.exit_after_syncs;
    let servo = ServoModel {
        inertia_kg_m2: args.servo_inertia_kg_m2,
        natural_frequency_rad_s: args.servo_natural_frequency_rad_s,
        damping_ratio: args.servo_damping,
        quick_stop_decel_rad_s2: args.servo_quick_stop_decel_rad_s2,
        inertia_in_feed_forward: !args.servo_feed_forward_without_inertia,
    };
    servo.validate()?;
    let psi = start_angles(args)?;
    let sync_timeout = args.sync_timeout_ms.map(Duration::from_millis);
    let peak = per_motor(
        "--drive-peak-torque-nm",
        &args.plant.drive_peak_torque_nm,
        0.0,
    )?;
    for (j, (d, psi)) in cfg.drives.iter_mut().zip(psi).enumerate() {
        d.servo = servo;
        if !args.plant.drive_peak_torque_nm.is_empty() {
            if !(peak[j].is_finite() && peak[j] > 0.0) {
                anyhow::bail!(
                    "--drive-peak-torque-nm {}: must be a finite torque > 0 N m",
                    peak[j]
                );
            }
            d.peak_torque_nm = peak[j];
        }
        if let Some(t) = sync_timeout {
            d.sync_timeout = (!t.is_zero()).then_some(t);
        }
        d.position_counts = d
            .units
            .rad_to_counts(psi)
            .with_context(|| format!("start position of node {}", d.node))?;
    }
    let switches = args
        .fault_stop_heartbeat
        .iter()
        .chain(&args.fault_emcy)
        .chain(&args.fault_silent)
        .chain(&args.fault_refuse_enable);
    for s in switches {
        cfg.add_fault(s)?;
    }
    Ok(cfg)
}

/// The power-on motor angles (rad), in motor order.
fn start_angles(args: &DriveSimArgs) -> anyhow::Result<[f64; CELL_DRIVES]> {
    if let Some(path) = &args.start_at_table {
        let table = pmc_table::read_file(path)?;
        let first = table
            .records()
            .first()
            .with_context(|| format!("{}: the table has no samples", path.display()))?;
        return Ok(first.psi);
    }
    per_motor_named("--position-rad", "angle", &args.position_rad, 0.0)
}

fn motor_of(cfg: &DriveSimConfig, node: u8) -> usize {
    cfg.drives
        .iter()
        .position(|d| d.node.get() == node)
        .unwrap_or(0)
}

fn start_message(
    cfg: &DriveSimConfig,
    cell: &CellConfig,
    interface: InterfaceName,
    plant: &PlantArgs,
) -> String {
    let s = &cfg.drives[0].servo;
    let nodes: Vec<String> = cfg
        .drives
        .iter()
        .map(|d| format!("{} at {} counts", d.node, d.position_counts))
        .collect();
    let mut line = format!(
        "drive-sim: drives {} on {interface} ({}); SYNC period {} us, heartbeat {} ms until \
         0x1017 is written; SYNC timeout {}; servo J = {} kg m^2, wn = {} rad/s, zeta = {}",
        nodes.join(", "),
        if cell.can.is_fd() {
            "CAN FD"
        } else {
            "classic CAN"
        },
        cell.rt.period_us,
        cell.heartbeat.producer_ms,
        match cfg.drives[0].sync_timeout {
            Some(t) => format!("{} ms", t.as_millis()),
            None => "off".to_owned(),
        },
        s.inertia_kg_m2,
        s.natural_frequency_rad_s,
        s.damping_ratio,
    );
    line += &match plant.plant {
        PlantKind::Twin => format!(
            "; plant: twin of {} ({} Runge-Kutta steps a period)",
            plant
                .twin_robot
                .as_deref()
                .unwrap_or(std::path::Path::new("rt-config/pmc.toml"))
                .display(),
            plant.twin_substeps
        ),
        PlantKind::Ideal => "; plant: ideal (a lone inertia per drive)".to_owned(),
    };
    let peaks: Vec<String> = cfg
        .drives
        .iter()
        .map(|d| d.peak_torque_nm.to_string())
        .collect();
    line += &format!("; peak torque {} N m", peaks.join(", "));
    if let Some(n) = cfg.exit_after_syncs {
        line += &format!("; exit after {n} SYNCs");
    }
    let faults: Vec<String> = cfg
        .drives
        .iter()
        .flat_map(|d| d.faults.switches(d.node.get()))
        .map(|s| s.to_string())
        .collect();
    if !faults.is_empty() {
        line += &format!("; faults: {}", faults.join("; "));
    }
    line
}
