//! One simulated CiA 402 drive: NMT slave, SDO server, the power drive state machine, RPDO1 and
//! TPDO1, heartbeat producer and consumer, EMCY producer, the servo model and the injected
//! faults.
//!
//! Pure code: [`SimDrive::on_frame`] and [`SimDrive::on_tick`] take a frame or the time and
//! return the frames the drive sends, by value in a fixed-capacity vector; the time is an
//! argument (time since the simulator started), never read here. What a person would want to
//! see in a log comes out as [`SimEvent`]s ([`SimDrive::pop_event`]).

#![forbid(unsafe_code)]

use core::fmt;
use core::time::Duration;

use super::dictionary::{self, Access, CONSUMER_HEARTBEAT_ENTRIES, Direction, Object, PdoConfig};
use super::fault::{SimFaultTrigger, SimFaults};
use super::servo::{ServoGains, ServoModel, ServoPlant};
use super::twin::{MotorInput, MotorState, TwinPlant};
use pmc_config::CellDrive;
use pmc_proto::can::od::MODE_CYCLIC_SYNCHRONOUS_POSITION;
use pmc_proto::can::{
    COB_HEARTBEAT, COB_RPDO1, COB_SDO_RX, COB_TPDO1, CanFrame, CanMessage, Cia402State, DriveUnits,
    Emcy, FrameDecodeErrorKind, Heartbeat, NmtCommand, NmtState, NodeId, SW_CSP_FOLLOWING_ERROR,
    SW_CSP_FOLLOWING_TARGET, SW_REMOTE, SW_VOLTAGE_ENABLED, SdoAbort, SdoAbortCode, SdoExpedited,
    SdoRequest, SdoResponse, SdoSize, decode_frame,
};

/// Most frames one call of [`SimDrive::on_frame`] or [`SimDrive::on_tick`] returns.
pub const DRIVE_FRAMES_MAX: usize = 12;
/// The frames one drive sends in answer to one input.
pub type DriveFrames = heapless::Vec<CanFrame, DRIVE_FRAMES_MAX>;
/// Events a drive keeps until they are taken; later ones are counted and dropped.
pub const DRIVE_EVENTS_MAX: usize = 32;

/// A fault reaction (Fault Reaction Active) ends at the next SYNC, or after this long without
/// one.
pub const FAULT_REACTION_TIMEOUT: Duration = Duration::from_millis(20);

/// EMCY 0x8611: following error (CiA 402).
pub const EMCY_FOLLOWING_ERROR: u16 = 0x8611;
/// EMCY 0x8210: PDO not processed due to length error (CiA 301).
pub const EMCY_PDO_LENGTH: u16 = 0x8210;
/// EMCY 0x8250: RPDO timeout (CiA 301): no SYNC with its RPDO for the SYNC timeout.
pub const EMCY_RPDO_TIMEOUT: u16 = 0x8250;
/// EMCY 0x8130: life guard error or heartbeat error (CiA 301 Table 21): the producer of a
/// 0x1016 entry fell silent for the entry's time.
pub const EMCY_HEARTBEAT: u16 = 0x8130;
/// EMCY 0x8100: communication, generic (CiA 301 Table 21): the fault of 0x6007 = 1 when NMT
/// ends the PDO connection (Operational left, Stopped entered, reset communication) with the
/// power stage on.
pub const EMCY_COMMUNICATION: u16 = 0x8100;
/// 0x6007 abort connection option code at power-on: 1, fault signal (the CiA 402-2 default).
pub const ABORT_CONNECTION_DEFAULT: i16 = 1;
/// 0x60C2 interpolation time period at power-on, (value, index): 1 x 10^-3 s, as drives ship.
pub const INTERPOLATION_PERIOD_DEFAULT: (u8, i8) = (1, -3);
/// With 0x1006 = 0, the measured SYNC interval may differ from 0x60C2 by this fraction (10 %)
/// at Enable Operation in CSP.
pub const SYNC_MEASURED_TOLERANCE: f64 = 0.1;
/// A quick stop that gets no SYNC for this long goes on by the drive's own clock, one model
/// step per 0x60C2 period (a real drive's ramp does not wait for its master).
pub const QUICK_STOP_OWN_CLOCK_AFTER: Duration = Duration::from_millis(20);
/// Most missed SYNC periods a drive bridges by extrapolating its target (docs/drive-sim.md,
/// "Missed SYNCs").
pub const MAX_EXTRAPOLATED_SYNCS: u64 = 10;
/// A target step (counts per period) below which a drive does not look for missed SYNCs.
pub const BRIDGE_MIN_STEP_COUNTS: f64 = 100.0;
/// 0x1000 device type of the sim: servo drive (0x0002) of profile 402 (0x0192).
pub const SIM_DEVICE_TYPE: u32 = 0x0002_0192;

/// How one simulated drive is built: its node, scales, defaults of the objects the master
/// configures, the servo model, the start position and the injected faults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimDriveConfig {
    /// CANopen node ID.
    pub node: NodeId,
    /// Counts per revolution and rated torque (0x6076).
    pub units: DriveUnits,
    /// Peak torque (N m): the torque saturates there (and at 0x6072).
    pub peak_torque_nm: f64,
    /// 0x1017 at power-on and after a reset (ms; 0 = no heartbeat).
    pub heartbeat_producer_ms: u16,
    /// SYNC period (us) the servo model steps by until 0x60C2 is written (0x60C2 itself
    /// powers on at [`INTERPOLATION_PERIOD_DEFAULT`], whatever the cell's period).
    pub period_us: u32,
    /// Position actual value at power-on (counts): the motor is at rest there.
    pub position_counts: i32,
    /// The servo model's parameters (validated by the caller, [`ServoModel::validate`]).
    pub servo: ServoModel,
    /// Injected faults.
    pub faults: SimFaults,
    /// In Operation Enabled, no SYNC for this long is an RPDO timeout: EMCY 0x8250 and the
    /// fault reaction (the drive's reaction to losing its master). `None`: never.
    pub sync_timeout: Option<Duration>,
}

impl SimDriveConfig {
    /// A drive of the cell: node, units and peak torque from `drive`, 0x1017 and the SYNC
    /// period from the cell, at rest at 0 counts, the default servo model, no faults.
    pub fn from_cell_drive(drive: &CellDrive, heartbeat_producer_ms: u16, period_us: u32) -> Self {
        Self {
            node: drive.node_id,
            units: drive.units,
            peak_torque_nm: drive.peak_torque_nm,
            heartbeat_producer_ms,
            period_us,
            position_counts: 0,
            servo: ServoModel::DEFAULT,
            faults: SimFaults::default(),
            sync_timeout: Some(default_sync_timeout(period_us)),
        }
    }
}

/// The SYNC timeout a drive of a cell with SYNC period `period_us` gets unless told otherwise:
/// 20 periods, at least 100 ms (so that a loaded test machine's hiccup is not a lost master).
pub fn default_sync_timeout(period_us: u32) -> Duration {
    Duration::from_micros(u64::from(period_us) * 20).max(Duration::from_millis(100))
}

/// Something that happened in a drive, for the log (`Display` gives the line).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimEvent {
    /// Boot-up message sent; NMT Pre-Operational.
    BootUp,
    /// NMT state change.
    Nmt {
        /// Before.
        from: NmtState,
        /// After.
        to: NmtState,
    },
    /// Entered NMT Operational with this configuration.
    Configured {
        /// RPDO1.
        rpdo: PdoConfig,
        /// TPDO1.
        tpdo: PdoConfig,
        /// 0x1017 (ms).
        heartbeat_ms: u16,
        /// 0x6060.
        mode: i8,
        /// 0x60C2 (us).
        interpolation_us: u64,
        /// 0x1006 (us; 0 = not used).
        cycle_period_us: u32,
    },
    /// CiA 402 state change.
    State {
        /// Before.
        from: Cia402State,
        /// After.
        to: Cia402State,
    },
    /// `--fault-refuse-enable`: the drive stayed in Switched On (logged once per attempt).
    EnableRefused,
    /// Enable Operation in CSP refused: 0x60C2 is not the SYNC period; the drive stayed in
    /// Switched On (logged once per attempt).
    EnableRefusedInterpolation {
        /// 0x60C2 (us).
        interpolation_us: u64,
        /// The SYNC period it was checked against.
        sync: SyncPeriod,
    },
    /// The first heartbeat of a 0x1016 entry's node since the entry was set: monitored now.
    HeartbeatMonitored {
        /// The producer.
        node: u8,
        /// The entry's time (ms).
        time_ms: u16,
    },
    /// The heartbeat event (CiA 301): no heartbeat of `node` for the entry's time.
    HeartbeatLost {
        /// The producer.
        node: u8,
        /// The entry's time (ms).
        time_ms: u16,
    },
    /// A heartbeat of a node whose heartbeat was lost: monitored again.
    HeartbeatResumed {
        /// The producer.
        node: u8,
    },
    /// The connection was lost with the power stage on: the reaction of 0x6007.
    AbortConnection {
        /// What was lost.
        cause: ConnectionLoss,
        /// 0x6007.
        option: i16,
        /// The state the drive was in.
        from: Cia402State,
    },
    /// EMCY sent (0x0000: errors reset).
    Emcy {
        /// Error code.
        code: u16,
    },
    /// `--fault-stop-heartbeat` took effect.
    HeartbeatStopped,
    /// `--fault-silent` took effect.
    Silent,
    /// SYNC periods passed without a SYNC: the target was extrapolated over them.
    SyncsMissed {
        /// Periods bridged.
        periods: u64,
    },
    /// No SYNC for the SYNC timeout in Operation Enabled: EMCY 0x8250, fault.
    SyncTimeout {
        /// The timeout (ms).
        timeout_ms: u64,
    },
    /// The position error passed 0x6065: fault.
    FollowingError {
        /// Target minus actual (counts).
        error_counts: i64,
    },
    /// An SDO request was aborted.
    SdoAbort {
        /// Object index.
        index: u16,
        /// Sub-index.
        subindex: u8,
        /// Why.
        code: SdoAbortCode,
        /// Write (download) or read.
        write: bool,
    },
    /// An RPDO shorter than its mapping (logged once until a good one arrives).
    RpdoLength {
        /// Bytes received.
        got: u8,
        /// Bytes mapped.
        expected: u8,
    },
    /// Operation Enabled in a mode the sim does not simulate: the motor is held.
    ModeNotSimulated {
        /// 0x6060.
        mode: i8,
    },
    /// Operational with a TPDO1 transmission type the sim does not produce (254, 255).
    TpdoNotProduced {
        /// 0x1800:02.
        transmission_type: u8,
    },
}

impl fmt::Display for SimEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::BootUp => f.write_str("boot-up sent, NMT pre-operational"),
            Self::Nmt { from, to } => write!(f, "NMT {} -> {}", nmt_name(from), nmt_name(to)),
            Self::Configured {
                rpdo,
                tpdo,
                heartbeat_ms,
                mode,
                interpolation_us,
                cycle_period_us,
            } => {
                write!(f, "operational: RPDO1 ")?;
                write_pdo(f, &rpdo)?;
                write!(f, "; TPDO1 ")?;
                write_pdo(f, &tpdo)?;
                write!(
                    f,
                    "; heartbeat {heartbeat_ms} ms; mode {mode}; 0x60C2 {interpolation_us} us; \
                     0x1006 {cycle_period_us} us"
                )
            }
            Self::State { from, to } => write!(f, "CiA 402 {from:?} -> {to:?}"),
            Self::EnableRefused => {
                f.write_str("refused Enable Operation (--fault-refuse-enable): stays Switched On")
            }
            Self::EnableRefusedInterpolation {
                interpolation_us,
                sync,
            } => write!(
                f,
                "refused Enable Operation in CSP: 0x60C2 is {interpolation_us} us, the SYNC \
                 period {sync}: stays Switched On"
            ),
            Self::HeartbeatMonitored { node, time_ms } => write!(
                f,
                "heartbeat of node {node} monitored (0x1016: lost after {time_ms} ms)"
            ),
            Self::HeartbeatLost { node, time_ms } => write!(
                f,
                "no heartbeat of node {node} for {time_ms} ms (0x1016): heartbeat event, EMCY \
                 0x8130"
            ),
            Self::HeartbeatResumed { node } => {
                write!(f, "heartbeat of node {node} again: monitored again")
            }
            Self::AbortConnection {
                cause,
                option,
                from,
            } => write!(
                f,
                "connection lost ({cause}) in {from:?}: 0x6007 = {option}, {}",
                match option {
                    1 => "fault",
                    2 => "disable voltage",
                    3 => "quick stop",
                    _ => "no action",
                }
            ),
            Self::Emcy { code: 0 } => f.write_str("EMCY 0x0000 (errors reset)"),
            Self::Emcy { code } => write!(f, "EMCY 0x{code:04X} sent"),
            Self::HeartbeatStopped => f.write_str("heartbeat stopped (--fault-stop-heartbeat)"),
            Self::Silent => f.write_str("silent from now on (--fault-silent)"),
            Self::SyncsMissed { periods } => write!(
                f,
                "{periods} SYNC period(s) without a SYNC: target extrapolated over them"
            ),
            Self::SyncTimeout { timeout_ms } => write!(
                f,
                "no SYNC for {timeout_ms} ms in Operation Enabled: RPDO timeout, EMCY 0x8250"
            ),
            Self::FollowingError { error_counts } => {
                write!(f, "following error {error_counts} counts exceeds 0x6065")
            }
            Self::SdoAbort {
                index,
                subindex,
                code,
                write,
            } => write!(
                f,
                "SDO {} 0x{index:04X}:{subindex:02X} aborted: {code}",
                if write { "write" } else { "read" }
            ),
            Self::RpdoLength { got, expected } => write!(
                f,
                "RPDO1 of {got} bytes, {expected} mapped: not processed (EMCY 0x8210)"
            ),
            Self::ModeNotSimulated { mode } => write!(
                f,
                "Operation Enabled in mode {mode}: only mode 8 (CSP) is simulated, motor held"
            ),
            Self::TpdoNotProduced { transmission_type } => write!(
                f,
                "TPDO1 transmission type {transmission_type} (event-driven) is not simulated: \
                 no TPDO1 will be sent"
            ),
        }
    }
}

/// What a drive takes as the SYNC period when it checks 0x60C2 at Enable Operation in CSP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyncPeriod {
    /// 0x1006 communication cycle period (us), when it is not 0.
    CycleCommunicationPeriod(u32),
    /// 0x1006 is 0: the interval between the last two SYNCs received.
    Measured(Duration),
    /// 0x1006 is 0 and fewer than two SYNCs came: the period is not known.
    Unknown,
}

impl fmt::Display for SyncPeriod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::CycleCommunicationPeriod(us) => write!(f, "{us} us (0x1006)"),
            Self::Measured(d) => write!(
                f,
                "measured {} us (0x1006 = 0; within 10 % is accepted)",
                d.as_micros()
            ),
            Self::Unknown => f.write_str("not known (0x1006 = 0 and fewer than two SYNCs seen)"),
        }
    }
}

/// What ended the connection to the master (the events of 0x6007, CiA 402-2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConnectionLoss {
    /// The heartbeat event of a 0x1016 entry.
    Heartbeat {
        /// The producer whose heartbeat was lost.
        node: u8,
    },
    /// NMT: Operational left for Pre-Operational, Stopped entered, or reset communication.
    Nmt,
}

impl fmt::Display for ConnectionLoss {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Heartbeat { node } => write!(f, "heartbeat of node {node}"),
            Self::Nmt => f.write_str("NMT"),
        }
    }
}

fn nmt_name(s: NmtState) -> &'static str {
    match s {
        NmtState::BootUp => "boot-up",
        NmtState::Stopped => "stopped",
        NmtState::Operational => "operational",
        NmtState::PreOperational => "pre-operational",
    }
}

fn write_pdo(f: &mut fmt::Formatter<'_>, p: &PdoConfig) -> fmt::Result {
    write!(f, "0x{:03X}", p.cob_id & 0x7FF)?;
    if !p.is_valid() {
        f.write_str(" (not valid)")?;
    }
    write!(f, " type {} [", p.transmission_type)?;
    for (i, e) in p.entries.iter().take(usize::from(p.count)).enumerate() {
        let sep = if i == 0 { "" } else { " " };
        write!(
            f,
            "{sep}{:04X}:{:02X}/{}",
            e >> 16,
            (e >> 8) & 0xFF,
            e & 0xFF
        )?;
    }
    f.write_str("]")
}

/// The data of one RPDO1, as mapped: `None` where the mapping leaves the object out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct RpdoData {
    controlword: Option<u16>,
    target_counts: Option<i32>,
    torque_offset_permille: Option<i16>,
}

/// The drive profile objects (0x6000..) a reset application restores.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Parameters {
    /// 0x6007.
    abort_connection_option: i16,
    quick_stop_option: i16,
    mode: i8,
    following_error_window: u32,
    /// 0x6066 (ms).
    following_error_timeout_ms: u16,
    max_torque_permille: u16,
    /// 0x60C2: period = value x 10^index s.
    interpolation_value: u8,
    interpolation_index: i8,
    /// The period the servo model steps by (s): the cell's period until 0x60C2 is written,
    /// then 0x60C2's.
    period_s: f64,
}

/// The communication objects (0x1000..=0x1FFF) a reset communication restores, apart from the
/// PDOs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct CommParameters {
    /// 0x1017 (ms).
    heartbeat_ms: u16,
    /// 0x1006 (us; 0 = not used).
    cycle_period_us: u32,
    /// 0x1016 subs 1..: node-ID in bits 23..16, time (ms) in bits 15..0.
    consumer_heartbeat: [u32; CONSUMER_HEARTBEAT_ENTRIES],
    /// 0x1029:01.
    error_behaviour: u8,
}

impl CommParameters {
    fn power_on(cfg: &SimDriveConfig) -> Self {
        Self {
            heartbeat_ms: cfg.heartbeat_producer_ms,
            cycle_period_us: 0,
            consumer_heartbeat: [0; CONSUMER_HEARTBEAT_ENTRIES],
            error_behaviour: 0,
        }
    }
}

/// The producer node and the time (ms) of a 0x1016 entry, if the entry is used: CiA 301
/// leaves an entry with time 0, node-ID 0 or node-ID over 127 unused.
const fn consumer_entry(entry: u32) -> Option<(u8, u16)> {
    let node = (entry >> 16) as u8;
    let time_ms = entry as u16;
    if time_ms == 0 || node == 0 || node > NodeId::MAX {
        None
    } else {
        Some((node, time_ms))
    }
}

/// Where the monitoring of one 0x1016 entry stands (CiA 301 heartbeat protocol: it starts at
/// the first heartbeat received after the entry is set).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HeartbeatMonitor {
    /// Set (or not used); no heartbeat of its node received since.
    Waiting,
    /// The last heartbeat of its node came at this time.
    Active(Duration),
    /// The heartbeat event happened; the next heartbeat re-arms it.
    TimedOut,
}

/// The SYNC periods the master skipped before a SYNC that came `interval` after the one
/// before, as the drives of one twin judge it together (docs/drive-sim.md, "Skipped SYNCs on
/// the twin"). The time says how many periods passed, `round(interval / T) - 1`, but a SYNC
/// sent late and the next on time look the same; so the fastest drive's targets decide, with
/// evidence: no period skipped misses its new target by half a step or more, and the skipped
/// periods fit it twice as well (a lone drive asks four times, [`SimDrive::missed_syncs`]; the
/// twin's time has said how many periods already, and two skipped in the 1 Hz heuristic
/// table's sharp turn at 10 ms are not found with four times:
/// `skips_in_a_sharp_turn_at_10_ms_cost_tracking_torque`). With
/// no drive moving (a step under [`BRIDGE_MIN_STEP_COUNTS`]) nothing is bridged: the time alone
/// cannot tell a skip from a late SYNC, and a bridged period nobody skipped hands the robot a
/// period of feed-forward too many, where the cycle's rests start their accelerations
/// (`a_late_sync_is_no_skip_even_at_rest`). At most [`MAX_EXTRAPOLATED_SYNCS`].
pub(crate) fn twin_skipped_syncs(drives: &[SimDrive], interval: Duration) -> u64 {
    let Some(first) = drives.first() else {
        return 0;
    };
    let periods = (interval.as_secs_f64() / first.params.period_s).round();
    let by_time = (periods.max(1.0) as u64 - 1).min(MAX_EXTRAPOLATED_SYNCS);
    if by_time == 0 {
        return 0;
    }
    let fastest = drives
        .iter()
        .filter_map(|d| d.skip_residuals(by_time))
        .max_by(|a, b| a.2.total_cmp(&b.2));
    match fastest {
        Some((with, without, step))
            if step >= BRIDGE_MIN_STEP_COUNTS && without > 0.5 * step && 2.0 * with < without =>
        {
            by_time
        }
        _ => 0,
    }
}

/// Where a drive's motor turns: on its own rigid inertia (the ideal plant, [`ServoPlant`]),
/// or as one motor of the physical twin, which the four drives move together.
pub(crate) enum Shaft<'a> {
    /// The drive's own [`ServoPlant`].
    Own,
    /// Motor `motor` (motor order) of the twin.
    Twin {
        /// The twin.
        plant: &'a mut TwinPlant,
        /// This drive's motor.
        motor: usize,
    },
}

/// One simulated CiA 402 drive (see the module documentation).
#[derive(Debug, Clone)]
pub struct SimDrive {
    cfg: SimDriveConfig,
    powered: bool,
    nmt: NmtState,
    params: Parameters,
    comm: CommParameters,
    heartbeat_monitors: [HeartbeatMonitor; CONSUMER_HEARTBEAT_ENTRIES],
    rpdo: PdoConfig,
    tpdo: PdoConfig,
    state: Cia402State,
    controlword: u16,
    pending: Option<RpdoData>,
    target_counts: i32,
    torque_offset_permille: i16,
    gains: ServoGains,
    plant: ServoPlant,
    /// Samples taken on the twin (its period count; unused on the ideal plant).
    twin_samples: u64,
    /// The twin motor's state at the last sample.
    twin_state: MotorState,
    /// The quick stop's ramp on the twin: reference angle (rad) and speed (rad/s).
    twin_ramp: Option<(f64, f64)>,
    /// CSP samples whose wanted torque `tau_ff + u` exceeded the limit (and was clamped).
    saturated_samples: u64,
    position_counts: i32,
    previous_target_counts: i32,
    /// The target's step at the last sample (counts per period): the missed-SYNC extrapolation.
    target_step_counts: i64,
    /// The step before it.
    previous_target_step_counts: i64,
    /// The net torque of the last sample (N m), not yet integrated: the load over its period
    /// needs the next target (the module documentation of `servo`).
    deferred_net_nm: Option<f64>,
    previous_position_counts: i32,
    was_enabled: bool,
    torque_permille: i16,
    following_error: bool,
    /// Samples in a row with the position error beyond 0x6065 (against 0x6066).
    following_error_samples: u64,
    error_code: u16,
    error_register: u8,
    /// The heartbeat event set 0x1001 bits 0 and 4, and no heartbeat has cleared them yet.
    communication_error: bool,
    heartbeat_next: Option<Duration>,
    syncs: u32,
    first_sync: Option<Duration>,
    /// The last SYNC, for the SYNC timeout (cleared when it fires).
    last_sync: Option<Duration>,
    /// The last SYNC, for measuring the SYNC period.
    previous_sync_at: Option<Duration>,
    /// The interval between the last two SYNCs.
    sync_interval: Option<Duration>,
    /// The time of the last quick stop sample (a SYNC's or the drive's own clock's); `None`
    /// until the first one after Quick Stop Active was entered.
    quick_stop_clock: Option<Duration>,
    syncs_missed: u64,
    tpdo_sync_count: u8,
    heartbeat_stopped: bool,
    silent: bool,
    emcy_injected: bool,
    fault_reaction_since: Option<Duration>,
    fault_reaction_reported: bool,
    quick_stop_done: bool,
    enable_refused_logged: bool,
    rpdo_length_error: bool,
    mode_warned: bool,
    events: heapless::Deque<SimEvent, DRIVE_EVENTS_MAX>,
    events_dropped: u32,
}

impl SimDrive {
    /// A drive, powered off: it boots (boot-up message) at the first call of
    /// [`on_frame`](Self::on_frame) or [`on_tick`](Self::on_tick).
    pub fn new(cfg: SimDriveConfig) -> Self {
        let params = Self::default_parameters(&cfg);
        let gains = ServoGains::new(&cfg.servo, cfg.units.counts_per_rev(), params.period_s);
        Self {
            powered: false,
            nmt: NmtState::BootUp,
            params,
            comm: CommParameters::power_on(&cfg),
            heartbeat_monitors: [HeartbeatMonitor::Waiting; CONSUMER_HEARTBEAT_ENTRIES],
            rpdo: PdoConfig::cia402_default(Direction::Receive, cfg.node),
            tpdo: PdoConfig::cia402_default(Direction::Transmit, cfg.node),
            state: Cia402State::SwitchOnDisabled,
            controlword: 0,
            pending: None,
            target_counts: cfg.position_counts,
            torque_offset_permille: 0,
            gains,
            plant: ServoPlant::at_rest(cfg.position_counts),
            twin_samples: 0,
            twin_state: MotorState::default(),
            twin_ramp: None,
            saturated_samples: 0,
            position_counts: cfg.position_counts,
            previous_target_counts: cfg.position_counts,
            target_step_counts: 0,
            previous_target_step_counts: 0,
            deferred_net_nm: None,
            previous_position_counts: cfg.position_counts,
            was_enabled: false,
            torque_permille: 0,
            following_error: false,
            following_error_samples: 0,
            error_code: 0,
            error_register: 0,
            communication_error: false,
            heartbeat_next: None,
            syncs: 0,
            first_sync: None,
            last_sync: None,
            previous_sync_at: None,
            sync_interval: None,
            quick_stop_clock: None,
            syncs_missed: 0,
            tpdo_sync_count: 0,
            heartbeat_stopped: false,
            silent: false,
            emcy_injected: false,
            fault_reaction_since: None,
            fault_reaction_reported: false,
            quick_stop_done: false,
            enable_refused_logged: false,
            rpdo_length_error: false,
            mode_warned: false,
            events: heapless::Deque::new(),
            events_dropped: 0,
            cfg,
        }
    }

    /// The drive profile objects at power-on. 0x60C2 is [`INTERPOLATION_PERIOD_DEFAULT`], not
    /// the cell's period: a master must write it (CiA 402-2, 0x60C2), and a drive that guessed
    /// it would hide a master that does not.
    fn default_parameters(cfg: &SimDriveConfig) -> Parameters {
        let (interpolation_value, interpolation_index) = INTERPOLATION_PERIOD_DEFAULT;
        let peak_permille = cfg.peak_torque_nm / cfg.units.rated_torque_nm() * 1000.0;
        Parameters {
            abort_connection_option: ABORT_CONNECTION_DEFAULT,
            quick_stop_option: 2,
            mode: 0,
            following_error_window: cfg.units.counts_per_rev(),
            following_error_timeout_ms: 0,
            max_torque_permille: peak_permille.round().clamp(0.0, f64::from(u16::MAX)) as u16,
            interpolation_value,
            interpolation_index,
            period_s: f64::from(cfg.period_us.max(1)) * 1e-6,
        }
    }

    /// The node ID.
    pub fn node(&self) -> NodeId {
        self.cfg.node
    }

    /// The configuration the drive was built from.
    pub fn config(&self) -> &SimDriveConfig {
        &self.cfg
    }

    /// NMT state ([`NmtState::BootUp`] until powered).
    pub fn nmt_state(&self) -> NmtState {
        self.nmt
    }

    /// CiA 402 state.
    pub fn cia402_state(&self) -> Cia402State {
        self.state
    }

    /// 0x6041 statusword: the state bits, voltage enabled (bit 4, mains are always on), remote
    /// (bit 9), and in Operation Enabled in CSP "following the target" (bit 12); bit 13 while
    /// a following error is latched.
    pub fn statusword(&self) -> u16 {
        let mut sw = self.state.statusword_bits() | SW_VOLTAGE_ENABLED | SW_REMOTE;
        if self.state == Cia402State::OperationEnabled && self.csp() {
            sw |= SW_CSP_FOLLOWING_TARGET;
        }
        if self.following_error {
            sw |= SW_CSP_FOLLOWING_ERROR;
        }
        sw
    }

    /// 0x6064 at the last SYNC (counts).
    pub fn position_actual_counts(&self) -> i32 {
        self.position_counts
    }

    /// 0x6077 at the last SYNC (per mille of rated torque).
    pub fn torque_actual_permille(&self) -> i16 {
        self.torque_permille
    }

    /// 0x607A in use (counts).
    pub fn target_counts(&self) -> i32 {
        self.target_counts
    }

    /// The servo model's gains at the present 0x60C2.
    pub fn gains(&self) -> ServoGains {
        self.gains
    }

    /// 0x1017 in use (ms).
    pub fn heartbeat_ms(&self) -> u16 {
        self.comm.heartbeat_ms
    }

    /// 0x1001 error register.
    pub fn error_register(&self) -> u8 {
        self.error_register
    }

    /// 0x60C2 as a period (us): value x 10^(index + 6).
    pub fn interpolation_period_us(&self) -> u64 {
        let p = &self.params;
        u64::from(p.interpolation_value) * 10u64.pow((p.interpolation_index + 6) as u32)
    }

    /// SYNCs received so far.
    pub fn syncs_seen(&self) -> u32 {
        self.syncs
    }

    /// Whether `--fault-silent` has taken effect.
    pub fn is_silent(&self) -> bool {
        self.silent
    }

    /// The oldest event not yet taken.
    pub fn pop_event(&mut self) -> Option<SimEvent> {
        self.events.pop_front()
    }

    /// Events dropped because nobody took them (the queue holds [`DRIVE_EVENTS_MAX`]).
    pub fn events_dropped(&self) -> u32 {
        self.events_dropped
    }

    /// Handles one frame seen on the bus at `now` (time since the simulator started); returns
    /// what the drive sends. Frames for other nodes and of services a drive does not consume
    /// are ignored; so is everything once the drive is silent.
    pub fn on_frame(&mut self, frame: &CanFrame, now: Duration) -> DriveFrames {
        self.on_frame_in(frame, now, &mut Shaft::Own)
    }

    /// [`on_frame`](Self::on_frame) with the motor on `shaft`.
    pub(crate) fn on_frame_in(
        &mut self,
        frame: &CanFrame,
        now: Duration,
        shaft: &mut Shaft<'_>,
    ) -> DriveFrames {
        let mut out = DriveFrames::new();
        self.power_on(now, &mut out);
        self.timers(now, &mut out, shaft);
        if self.silent {
            // A drive that stopped answering has no power stage to count on: its brake holds.
            if let Shaft::Twin { plant, motor } = shaft {
                plant.set_input(*motor, MotorInput::Held);
            }
            return out;
        }
        if let Some(node) = heartbeat_producer(frame) {
            self.on_heartbeat(node, now, &mut out);
            return out;
        }
        if frame.id() == self.rpdo_cob_id() {
            self.on_rpdo(frame, &mut out);
            return out;
        }
        match decode_frame(frame) {
            Ok(CanMessage::Nmt(nmt)) if nmt.node.is_none_or(|n| n == self.cfg.node) => {
                self.on_nmt(nmt.command, now, &mut out);
            }
            Ok(CanMessage::Sync) => self.on_sync(now, &mut out, shaft),
            // No SDO in NMT Stopped.
            Ok(CanMessage::SdoRequest(node, request))
                if node == self.cfg.node && self.nmt != NmtState::Stopped =>
            {
                self.on_sdo(request, now, &mut out);
            }
            Err(e) if frame.id() == COB_SDO_RX + u16::from(self.cfg.node.get()) => {
                // A well-formed frame of a transfer this server does not do (segmented, block,
                // reserved specifier): abort it. Frames of the wrong length are dropped.
                let unsupported = matches!(
                    e.kind,
                    FrameDecodeErrorKind::SdoNotExpedited(_) | FrameDecodeErrorKind::SdoCommand(_)
                );
                if unsupported && self.nmt != NmtState::Stopped {
                    let d = frame.data();
                    let abort = SdoAbort {
                        index: u16::from_le_bytes([d[1], d[2]]),
                        subindex: d[3],
                        code: SdoAbortCode::COMMAND_SPECIFIER,
                    };
                    self.event(SimEvent::SdoAbort {
                        index: abort.index,
                        subindex: abort.subindex,
                        code: abort.code,
                        write: true,
                    });
                    push(&mut out, SdoResponse::Abort(abort).encode(self.cfg.node));
                }
            }
            _ => {}
        }
        out
    }

    /// Lets time pass to `now`: boot-up at the first call, heartbeats, faults timed in
    /// seconds, the end of a fault reaction. Call it often (the bus loop does, every
    /// millisecond or so); it is idempotent for the same `now`.
    pub fn on_tick(&mut self, now: Duration) -> DriveFrames {
        self.on_tick_in(now, &mut Shaft::Own)
    }

    /// [`on_tick`](Self::on_tick) with the motor on `shaft`.
    pub(crate) fn on_tick_in(&mut self, now: Duration, shaft: &mut Shaft<'_>) -> DriveFrames {
        let mut out = DriveFrames::new();
        self.power_on(now, &mut out);
        self.timers(now, &mut out, shaft);
        out
    }

    // ----- time ---------------------------------------------------------------------------

    fn power_on(&mut self, now: Duration, out: &mut DriveFrames) {
        if self.powered {
            return;
        }
        self.powered = true;
        if self.cfg.faults.stop_heartbeat == Some(SimFaultTrigger::PowerOn) {
            self.heartbeat_stopped = true;
            self.event(SimEvent::HeartbeatStopped);
        }
        self.boot(now, out);
    }

    /// Boot-up message, Pre-Operational, heartbeat timer restarted (CiA 301 7.2.8.3.2.1).
    fn boot(&mut self, now: Duration, out: &mut DriveFrames) {
        push(
            out,
            Heartbeat {
                state: NmtState::BootUp,
            }
            .encode(self.cfg.node),
        );
        self.nmt = NmtState::PreOperational;
        self.restart_heartbeat(now);
        self.event(SimEvent::BootUp);
    }

    fn restart_heartbeat(&mut self, now: Duration) {
        self.heartbeat_next = match self.comm.heartbeat_ms {
            0 => None,
            ms => Some(now + Duration::from_millis(ms.into())),
        };
    }

    fn timers(&mut self, now: Duration, out: &mut DriveFrames, shaft: &mut Shaft<'_>) {
        if self.silent {
            return;
        }
        self.check_faults(now, out);
        if self.silent {
            return;
        }
        if let Some(due) = self.heartbeat_next
            && now >= due
            && !self.heartbeat_stopped
        {
            push(out, Heartbeat { state: self.nmt }.encode(self.cfg.node));
            let period = Duration::from_millis(self.comm.heartbeat_ms.into());
            // Catch up without a burst when the caller was late.
            let next = due + period;
            self.heartbeat_next = Some(if next <= now { now + period } else { next });
        }
        if let (Some(timeout), Some(last)) = (self.cfg.sync_timeout, self.last_sync)
            && self.state == Cia402State::OperationEnabled
            && now.saturating_sub(last) > timeout
        {
            // The master is gone (killed, bus down): stop the motor on our own.
            self.last_sync = None;
            self.event(SimEvent::SyncTimeout {
                timeout_ms: timeout.as_millis() as u64,
            });
            self.fault(EMCY_RPDO_TIMEOUT, now, out);
        }
        self.check_heartbeats(now, out);
        self.quick_stop_by_own_clock(now, out, shaft);
        if self.state == Cia402State::FaultReactionActive
            && self
                .fault_reaction_since
                .is_some_and(|t| now.saturating_sub(t) >= FAULT_REACTION_TIMEOUT)
        {
            self.set_state(Cia402State::Fault);
        }
    }

    /// Fires the injected faults that are due: `at_sync` is the number of the SYNC being
    /// handled (`None` outside SYNC handling).
    fn check_faults(&mut self, now: Duration, out: &mut DriveFrames) {
        let faults = self.cfg.faults;
        let due = |t: Option<SimFaultTrigger>, first: Option<Duration>, syncs: u32| match t {
            Some(SimFaultTrigger::PowerOn) => true,
            Some(SimFaultTrigger::AfterFirstSync(d)) => first.is_some_and(|f| now >= f + d),
            Some(SimFaultTrigger::AtSync(n)) => syncs >= n,
            None => false,
        };
        let (first, syncs) = (self.first_sync, self.syncs);
        if !self.silent && due(faults.silent, first, syncs) {
            self.silent = true;
            self.event(SimEvent::Silent);
            return;
        }
        if !self.heartbeat_stopped && due(faults.stop_heartbeat, first, syncs) {
            self.heartbeat_stopped = true;
            self.event(SimEvent::HeartbeatStopped);
        }
        if let Some((at, code)) = faults.emcy
            && !self.emcy_injected
            && due(Some(at), first, syncs)
        {
            self.emcy_injected = true;
            self.fault(code, now, out);
        }
    }

    // ----- heartbeat consumer (0x1016) and the lost connection (0x6007, 0x1029) -----------

    /// A heartbeat (or boot-up) of `node` (CiA 301 heartbeat protocol): the entries of 0x1016
    /// that watch `node` start their monitoring at the first one after they were set, and a
    /// heartbeat event's entry is re-armed by the next one.
    fn on_heartbeat(&mut self, node: u8, now: Duration, out: &mut DriveFrames) {
        for i in 0..CONSUMER_HEARTBEAT_ENTRIES {
            let Some((watched, time_ms)) = consumer_entry(self.comm.consumer_heartbeat[i]) else {
                continue;
            };
            if watched != node {
                continue;
            }
            match self.heartbeat_monitors[i] {
                HeartbeatMonitor::Waiting => {
                    self.event(SimEvent::HeartbeatMonitored { node, time_ms });
                }
                HeartbeatMonitor::TimedOut => self.event(SimEvent::HeartbeatResumed { node }),
                HeartbeatMonitor::Active(_) => {}
            }
            self.heartbeat_monitors[i] = HeartbeatMonitor::Active(now);
        }
        self.end_communication_error(out);
    }

    /// The heartbeat event of every monitored entry whose node has been silent for more than
    /// the entry's time, on the clock the drive is stepped with.
    fn check_heartbeats(&mut self, now: Duration, out: &mut DriveFrames) {
        for i in 0..CONSUMER_HEARTBEAT_ENTRIES {
            let (HeartbeatMonitor::Active(last), Some((node, time_ms))) = (
                self.heartbeat_monitors[i],
                consumer_entry(self.comm.consumer_heartbeat[i]),
            ) else {
                continue;
            };
            if now.saturating_sub(last) > Duration::from_millis(time_ms.into()) {
                self.heartbeat_monitors[i] = HeartbeatMonitor::TimedOut;
                self.heartbeat_event(node, time_ms, now, out);
            }
        }
    }

    /// The heartbeat event (CiA 301, 0x1016), once until the node is heard again: EMCY 0x8130
    /// with the silent node-ID in its first manufacturer-specific byte, 0x1001 bits 0 (generic)
    /// and 4 (communication), 0x603F = 0x8130; then the CiA 402 reaction of 0x6007 and the
    /// CiA 301 reaction of 0x1029:01 (0: to Pre-Operational if Operational, 1: none, 2: to
    /// Stopped).
    fn heartbeat_event(&mut self, node: u8, time_ms: u16, now: Duration, out: &mut DriveFrames) {
        self.event(SimEvent::HeartbeatLost { node, time_ms });
        self.communication_error = true;
        self.error_code = EMCY_HEARTBEAT;
        self.error_register |= error_register_for(EMCY_HEARTBEAT);
        self.emcy_with(EMCY_HEARTBEAT, self.error_register, [node, 0, 0, 0, 0], out);
        self.abort_connection(ConnectionLoss::Heartbeat { node }, now, out);
        match self.comm.error_behaviour {
            0 if self.nmt == NmtState::Operational => {
                self.set_nmt(NmtState::PreOperational, now, out);
            }
            2 => self.set_nmt(NmtState::Stopped, now, out),
            _ => {}
        }
    }

    /// The heartbeat error is over (every silent producer heard again, or its entry rewritten):
    /// outside a fault, 0x1001 and 0x603F are cleared and EMCY 0x0000 says so (CiA 301, the
    /// EMCY state machine: back to error free). A fault keeps them until its reset.
    fn end_communication_error(&mut self, out: &mut DriveFrames) {
        if !self.communication_error
            || self
                .heartbeat_monitors
                .contains(&HeartbeatMonitor::TimedOut)
        {
            return;
        }
        self.communication_error = false;
        if !self.in_fault() {
            self.error_code = 0;
            self.error_register = 0;
            self.emcy(0, 0, out);
        }
    }

    /// The CiA 402 reaction of 0x6007 to a lost connection, taken with the power stage on
    /// (Operation Enabled, Quick Stop Active); in the other states the motor is off and there
    /// is nothing to abort. 1 fault signal: Fault Reaction Active, then Fault (the heartbeat
    /// event's EMCY 0x8130 is the fault's; an NMT cause sends EMCY 0x8100). 2 disable voltage
    /// command: Switch On Disabled. 3 quick stop command: Quick Stop Active, then on as 0x605A
    /// says. 0: nothing.
    fn abort_connection(&mut self, cause: ConnectionLoss, now: Duration, out: &mut DriveFrames) {
        let from = self.state;
        if !matches!(
            from,
            Cia402State::OperationEnabled | Cia402State::QuickStopActive
        ) {
            return;
        }
        let option = self.params.abort_connection_option;
        self.event(SimEvent::AbortConnection {
            cause,
            option,
            from,
        });
        match (option, cause) {
            (1, ConnectionLoss::Heartbeat { .. }) => self.enter_fault_reaction(now),
            (1, ConnectionLoss::Nmt) => self.fault(EMCY_COMMUNICATION, now, out),
            (2, _) => self.set_state(Cia402State::SwitchOnDisabled),
            (3, _) => self.set_state(Cia402State::QuickStopActive),
            _ => {}
        }
    }

    /// A quick stop that gets no SYNC goes on by the drive's own clock: once no SYNC has come
    /// for [`QUICK_STOP_OWN_CLOCK_AFTER`], one model step per period from the last sample up to
    /// `now` (at most 10000 per call), until the motor is at rest.
    fn quick_stop_by_own_clock(
        &mut self,
        now: Duration,
        out: &mut DriveFrames,
        shaft: &mut Shaft<'_>,
    ) {
        if self.state != Cia402State::QuickStopActive {
            return;
        }
        let Some(mut t) = self.quick_stop_clock else {
            self.quick_stop_clock = Some(now);
            return;
        };
        if self
            .previous_sync_at
            .is_some_and(|s| now.saturating_sub(s) < QUICK_STOP_OWN_CLOCK_AFTER)
        {
            return;
        }
        let period = Duration::from_secs_f64(self.params.period_s);
        let mut steps = 0;
        while t + period <= now && !self.quick_stop_done && steps < 10_000 {
            t += period;
            steps += 1;
            self.servo_sample(t, out, shaft);
        }
        self.quick_stop_clock = Some(t);
        self.finish_quick_stop();
    }

    /// The end of a quick stop: at rest, with 0x605A 0..=4, Switch On Disabled.
    fn finish_quick_stop(&mut self) {
        if self.state == Cia402State::QuickStopActive
            && self.quick_stop_done
            && (0..=4).contains(&self.params.quick_stop_option)
        {
            self.set_state(Cia402State::SwitchOnDisabled);
        }
    }

    // ----- NMT ----------------------------------------------------------------------------

    fn on_nmt(&mut self, command: NmtCommand, now: Duration, out: &mut DriveFrames) {
        match command {
            NmtCommand::Start => self.set_nmt(NmtState::Operational, now, out),
            NmtCommand::Stop => self.set_nmt(NmtState::Stopped, now, out),
            NmtCommand::EnterPreOperational => self.set_nmt(NmtState::PreOperational, now, out),
            NmtCommand::ResetNode => {
                // The application reset switches the power stage off, whatever 0x6007 says.
                self.pending = None;
                self.reset_application();
                self.reset_communication();
                self.boot(now, out);
            }
            NmtCommand::ResetCommunication => {
                self.pending = None;
                self.abort_connection(ConnectionLoss::Nmt, now, out);
                self.reset_communication();
                self.boot(now, out);
            }
        }
    }

    /// An NMT state change. Leaving Operational ends PDO control (pending RPDO data are
    /// dropped); that and entering Stopped end the connection: the reaction of 0x6007 (CiA
    /// 402-2 names "NMT stopped state entered" among its events; leaving Operational for
    /// Pre-Operational is this simulator's reading, docs/drive-sim.md).
    fn set_nmt(&mut self, to: NmtState, now: Duration, out: &mut DriveFrames) {
        let from = self.nmt;
        if from == to {
            return;
        }
        self.nmt = to;
        self.event(SimEvent::Nmt { from, to });
        if from == NmtState::Operational {
            self.pending = None;
        }
        if from == NmtState::Operational || to == NmtState::Stopped {
            self.abort_connection(ConnectionLoss::Nmt, now, out);
        }
        if to == NmtState::Operational {
            self.event(SimEvent::Configured {
                rpdo: self.rpdo,
                tpdo: self.tpdo,
                heartbeat_ms: self.comm.heartbeat_ms,
                mode: self.params.mode,
                interpolation_us: self.interpolation_period_us(),
                cycle_period_us: self.comm.cycle_period_us,
            });
            if self.tpdo.is_valid() && !self.tpdo.is_synchronous() {
                self.event(SimEvent::TpdoNotProduced {
                    transmission_type: self.tpdo.transmission_type,
                });
            }
        }
    }

    /// Reset communication: 0x1000..0x1FFF back to power-on values (0x1016 unused, so no
    /// heartbeat error remains: outside a fault 0x1001 and 0x603F are cleared; the boot-up
    /// follows, no EMCY).
    fn reset_communication(&mut self) {
        self.comm = CommParameters::power_on(&self.cfg);
        self.heartbeat_monitors = [HeartbeatMonitor::Waiting; CONSUMER_HEARTBEAT_ENTRIES];
        if self.communication_error && !self.in_fault() {
            self.error_code = 0;
            self.error_register = 0;
        }
        self.communication_error = false;
        self.rpdo = PdoConfig::cia402_default(Direction::Receive, self.cfg.node);
        self.tpdo = PdoConfig::cia402_default(Direction::Transmit, self.cfg.node);
        self.pending = None;
        self.tpdo_sync_count = 0;
        self.rpdo_length_error = false;
    }

    /// Reset application: the drive profile objects and the state machine back to power-on;
    /// the position is kept (absolute encoder).
    fn reset_application(&mut self) {
        self.params = Self::default_parameters(&self.cfg);
        self.gains = ServoGains::new(
            &self.cfg.servo,
            self.cfg.units.counts_per_rev(),
            self.params.period_s,
        );
        self.plant.hold();
        self.set_state(Cia402State::SwitchOnDisabled);
        self.controlword = 0;
        self.target_counts = self.position_counts;
        self.target_step_counts = 0;
        self.previous_target_step_counts = 0;
        self.deferred_net_nm = None;
        self.torque_offset_permille = 0;
        self.torque_permille = 0;
        self.following_error = false;
        self.following_error_samples = 0;
        self.error_code = 0;
        self.error_register = 0;
        self.communication_error = false;
        self.mode_warned = false;
    }

    // ----- PDOs and SYNC ------------------------------------------------------------------

    fn rpdo_cob_id(&self) -> u16 {
        if self.rpdo.is_valid() && self.nmt == NmtState::Operational {
            (self.rpdo.cob_id & 0x7FF) as u16
        } else {
            u16::MAX // matches no frame
        }
    }

    fn on_rpdo(&mut self, frame: &CanFrame, out: &mut DriveFrames) {
        let mapped = self.rpdo.mapped(Direction::Receive);
        let expected = self.rpdo.len_bytes(Direction::Receive);
        let d = frame.data();
        if d.len() < expected {
            if !self.rpdo_length_error {
                self.rpdo_length_error = true;
                self.event(SimEvent::RpdoLength {
                    got: d.len() as u8,
                    expected: expected as u8,
                });
                self.emcy(EMCY_PDO_LENGTH, 0x11, out);
            }
            return;
        }
        self.rpdo_length_error = false;
        let mut data = RpdoData::default();
        for m in &mapped {
            let b = &d[m.offset_bytes..m.offset_bytes + m.len_bytes];
            match (m.object, b) {
                (Object::Controlword, &[a, b]) => {
                    data.controlword = Some(u16::from_le_bytes([a, b]))
                }
                (Object::TorqueOffset, &[a, b]) => {
                    data.torque_offset_permille = Some(i16::from_le_bytes([a, b]));
                }
                (Object::TargetPosition, &[a, b, c, e]) => {
                    data.target_counts = Some(i32::from_le_bytes([a, b, c, e]));
                }
                _ => {}
            }
        }
        if self.rpdo.is_synchronous() {
            // Synchronous RPDO: the data act at the next SYNC; a newer RPDO replaces them.
            self.pending = Some(data);
        } else {
            self.apply_rpdo(data, out);
        }
    }

    fn apply_rpdo(&mut self, data: RpdoData, out: &mut DriveFrames) {
        if let Some(t) = data.target_counts {
            self.target_counts = t;
        }
        if let Some(o) = data.torque_offset_permille {
            self.torque_offset_permille = o;
        }
        if let Some(cw) = data.controlword {
            self.set_controlword(cw, out);
        }
    }

    /// One SYNC: fire due faults, finish the fault reaction or quick stop, apply the RPDO
    /// received before it, run the servo model for this sample, send TPDO1.
    fn on_sync(&mut self, now: Duration, out: &mut DriveFrames, shaft: &mut Shaft<'_>) {
        self.syncs = self.syncs.saturating_add(1);
        self.first_sync.get_or_insert(now);
        self.last_sync = Some(now);
        if let Some(previous) = self.previous_sync_at {
            self.sync_interval = Some(now.saturating_sub(previous));
        }
        self.previous_sync_at = Some(now);
        self.check_faults(now, out);
        if self.silent {
            return;
        }
        if self.state == Cia402State::FaultReactionActive && self.fault_reaction_reported {
            self.set_state(Cia402State::Fault);
        }
        self.finish_quick_stop();
        // On the twin, DriveSim has bridged the skipped periods for all four drives already
        // (`twin_skipped_syncs`): a drive judges alone only on its own ideal plant.
        let missed = match shaft {
            Shaft::Twin { .. } => 0,
            Shaft::Own => self
                .pending
                .and_then(|d| d.target_counts)
                .map_or(0, |target| self.missed_syncs(target)),
        };
        if missed > 0 {
            self.bridge_missed_syncs(missed, now, out, shaft);
        }
        if let Some(data) = self.pending.take() {
            self.apply_rpdo(data, out);
        }
        self.servo_sample(now, out, shaft);
        if self.nmt == NmtState::Operational && self.tpdo.is_valid() && self.tpdo.is_synchronous() {
            self.tpdo_sync_count = self.tpdo_sync_count.saturating_add(1);
            if self.tpdo_sync_count >= self.tpdo.transmission_type {
                self.tpdo_sync_count = 0;
                if let Some(tpdo) = self.encode_tpdo() {
                    push(out, tpdo);
                }
            }
        }
        if self.state == Cia402State::FaultReactionActive {
            self.fault_reaction_reported = true;
        }
        self.quick_stop_clock = (self.state == Cia402State::QuickStopActive).then_some(now);
    }

    /// How many SYNC periods the master skipped before this SYNC, judged by the time the new
    /// target covers (docs/drive-sim.md, "Missed SYNCs"). Of the `m` from 1 to
    /// [`MAX_EXTRAPOLATED_SYNCS`] + 1, take the one whose constant-acceleration extrapolation
    /// of the last targets (`r + m s + a m (m + 1) / 2`) lands nearest the new target. It counts
    /// only if the motor moves (a step of at least [`BRIDGE_MIN_STEP_COUNTS`]), one period
    /// misses the new target by half a step or more, and that `m` explains it four times
    /// better. A skipped SYNC of a slow motor costs little and is not looked for; nor is one
    /// of a motor whose step changes by a quarter or more in a period: a sharply braking
    /// motion (the 1 Hz heuristic table at 10 ms: steps of 3009 counts changing by -1820)
    /// fits a skip's parabola that turns round without any SYNC missing (6 periods were
    /// bridged there that nobody skipped). The time between the frames is no help: the
    /// simulator may read them late (a loaded machine), and then a real skip looks on time.
    fn missed_syncs(&self, new_target: i32) -> u64 {
        if !(self.state == Cia402State::OperationEnabled && self.csp() && self.was_enabled) {
            return 0;
        }
        // A motion whose step changes by a quarter or more a period is no motion to
        // extrapolate over several periods.
        if self.target_step_counts.abs()
            < 4 * (self.target_step_counts - self.previous_target_step_counts).abs()
        {
            return 0;
        }
        let s = self.target_step_counts as f64;
        if s.abs() < BRIDGE_MIN_STEP_COUNTS {
            return 0;
        }
        let residual = |m: u64| self.extrapolation_residual(new_target, m as f64);
        let best = (1..=MAX_EXTRAPOLATED_SYNCS + 1)
            .min_by(|&x, &y| residual(x).total_cmp(&residual(y)))
            .unwrap_or(1);
        // One period must be clearly wrong (off by half a step or more: a skip is off by a
        // whole one), and the better `m` much better.
        if best > 1 && residual(1) > 0.5 * s.abs() && 4.0 * residual(best) < residual(1) {
            best - 1
        } else {
            0
        }
    }

    /// The master skipped `missed` SYNCs (its ticks overran): run the servo model over those
    /// periods as a real drive's interpolator does, on a target extrapolated linearly from the
    /// last two (in Operation Enabled in CSP; in other states the model just runs on). No TPDO
    /// goes out for them: there was no SYNC to answer. A gap longer than
    /// [`MAX_EXTRAPOLATED_SYNCS`] is not bridged: the motor holds and the next sample starts
    /// without a derivative kick.
    fn bridge_missed_syncs(
        &mut self,
        missed: u64,
        now: Duration,
        out: &mut DriveFrames,
        shaft: &mut Shaft<'_>,
    ) {
        self.note_missed_syncs(missed);
        for _ in 0..missed {
            self.bridge_one_period(now, out, shaft);
        }
    }

    /// Counts and logs `missed` skipped SYNC periods about to be bridged.
    pub(crate) fn note_missed_syncs(&mut self, missed: u64) {
        self.syncs_missed = self.syncs_missed.saturating_add(missed);
        self.event(SimEvent::SyncsMissed { periods: missed });
    }

    /// One bridged period: the target extrapolated (in Operation Enabled in CSP), the servo
    /// model sampled. The twin's drives take these in step, one period all four at a time.
    pub(crate) fn bridge_one_period(
        &mut self,
        now: Duration,
        out: &mut DriveFrames,
        shaft: &mut Shaft<'_>,
    ) {
        if self.state == Cia402State::OperationEnabled && self.csp() && self.was_enabled {
            let step = 2 * self.target_step_counts - self.previous_target_step_counts;
            let next = i64::from(self.target_counts) + step;
            self.target_counts = next.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
        }
        self.servo_sample(now, out, shaft);
    }

    /// How well the pending target fits `periods` skipped SYNCs against none, for the twin's
    /// judgement ([`twin_skipped_syncs`]): `(residual with them, residual without, |step|)` in
    /// counts, by the constant-acceleration extrapolation of the last targets. `None` unless
    /// this drive follows targets in CSP and has a new one.
    fn skip_residuals(&self, periods: u64) -> Option<(f64, f64, f64)> {
        if !(self.state == Cia402State::OperationEnabled && self.csp() && self.was_enabled) {
            return None;
        }
        let target = self.pending.and_then(|d| d.target_counts)?;
        Some((
            self.extrapolation_residual(target, periods as f64 + 1.0),
            self.extrapolation_residual(target, 1.0),
            (self.target_step_counts as f64).abs(),
        ))
    }

    /// How far `new_target` lands from the constant-acceleration extrapolation of the last
    /// targets over `m` periods, `r + m s + a m (m + 1) / 2` (counts; `s` the last step, `a`
    /// its change).
    fn extrapolation_residual(&self, new_target: i32, m: f64) -> f64 {
        let s = self.target_step_counts as f64;
        let a = (self.target_step_counts - self.previous_target_step_counts) as f64;
        let advance = f64::from(new_target) - f64::from(self.target_counts);
        (advance - m * s - m * (m + 1.0) / 2.0 * a).abs()
    }

    /// SYNC periods bridged so far because the master skipped them.
    pub fn syncs_missed(&self) -> u64 {
        self.syncs_missed
    }

    /// CSP samples whose wanted torque (feed-forward plus tracking term) exceeded the
    /// drive's limit, the lower of 0x6072 and the peak torque, and was clamped to it.
    pub fn saturated_samples(&self) -> u64 {
        self.saturated_samples
    }

    fn encode_tpdo(&self) -> Option<CanFrame> {
        let mut bytes = [0u8; 8];
        let mut len = 0;
        for m in &self.tpdo.mapped(Direction::Transmit) {
            let v: [u8; 4] = match m.object {
                Object::Statusword => u32::from(self.statusword()).to_le_bytes(),
                Object::PositionActual => self.position_counts.to_le_bytes(),
                Object::TorqueActual => i32::from(self.torque_permille).to_le_bytes(),
                Object::ErrorCode => u32::from(self.error_code).to_le_bytes(),
                Object::ModeDisplay => i32::from(self.params.mode).to_le_bytes(),
                _ => [0; 4],
            };
            bytes[m.offset_bytes..m.offset_bytes + m.len_bytes].copy_from_slice(&v[..m.len_bytes]);
            len = m.offset_bytes + m.len_bytes;
        }
        let id = COB_TPDO1 + u16::from(self.cfg.node.get());
        // At most 8 bytes (the mapping was checked) and an 11-bit identifier: never `None`.
        CanFrame::new(id, &bytes[..len]).ok()
    }

    /// The servo model at one SYNC (docs/drive-sim.md): sample the position, compute the
    /// torque, check the following error, integrate the plant over the coming period (the
    /// ideal plant here; the twin integrates all four motors when one of them samples next).
    fn servo_sample(&mut self, now: Duration, out: &mut DriveFrames, shaft: &mut Shaft<'_>) {
        let p = match shaft {
            Shaft::Own => self.ideal_position(),
            Shaft::Twin { plant, motor } => {
                self.twin_samples += 1;
                let s = plant.sample(*motor, self.twin_samples, self.gains.period_s);
                self.twin_state = s;
                // `as` saturates at the i32 range; the twin's angles are finite.
                (s.psi * self.gains.counts_per_rad).round() as i32
            }
        };
        let enabled = self.state == Cia402State::OperationEnabled;
        let load_nm = self.cfg.units.permille_to_nm(self.torque_offset_permille);
        let tau_max = self.tau_max_nm();
        let mut torque_nm = 0.0;
        let mut input = MotorInput::Held;
        match self.state {
            Cia402State::OperationEnabled if self.csp() => {
                if let Some(t) = self.csp_sample(p, load_nm, tau_max, now, out) {
                    torque_nm = t;
                    input = MotorInput::Torque(t);
                    if matches!(shaft, Shaft::Own) {
                        if self.cfg.servo.inertia_in_feed_forward {
                            self.deferred_net_nm = Some(torque_nm - load_nm);
                        } else {
                            self.plant.step(torque_nm - load_nm, &self.gains);
                        }
                    }
                }
            }
            Cia402State::OperationEnabled => {
                if !self.mode_warned {
                    self.mode_warned = true;
                    self.event(SimEvent::ModeNotSimulated {
                        mode: self.params.mode,
                    });
                }
                self.plant.hold();
            }
            Cia402State::QuickStopActive => match shaft {
                Shaft::Own => {
                    let net = self.plant.quick_stop_net_torque_nm(
                        self.cfg.servo.quick_stop_decel_rad_s2,
                        &self.gains,
                    );
                    torque_nm = (load_nm + net).clamp(-tau_max, tau_max);
                    self.plant.step(torque_nm - load_nm, &self.gains);
                    self.plant.settle(&self.gains);
                    self.quick_stop_done = self.plant.at_rest_now();
                }
                Shaft::Twin { .. } => {
                    torque_nm = self.twin_quick_stop_torque(tau_max);
                    input = MotorInput::Torque(torque_nm);
                }
            },
            _ => self.plant.hold(),
        }
        if let Shaft::Twin { plant, motor } = shaft {
            plant.set_input(*motor, input);
        }
        self.position_counts = p;
        self.torque_permille = self.to_permille(torque_nm);
        self.previous_target_step_counts = self.target_step_counts;
        self.target_step_counts =
            i64::from(self.target_counts) - i64::from(self.previous_target_counts);
        self.previous_target_counts = self.target_counts;
        self.previous_position_counts = p;
        self.was_enabled = enabled && self.state == Cia402State::OperationEnabled;
    }

    /// The ideal plant at a sample: integrate the period since the last one, read the encoder.
    fn ideal_position(&mut self) -> i32 {
        if let Some(net_nm) = self.deferred_net_nm.take() {
            // The period since the last sample: its load is the feed-forward less the motor's
            // own inertial torque at the target's acceleration over it, which this target
            // completes (second difference of the last three targets).
            let inertial_nm = if self.state == Cia402State::OperationEnabled && self.csp() {
                let step = i64::from(self.target_counts) - i64::from(self.previous_target_counts);
                let g = &self.gains;
                (step - self.target_step_counts) as f64
                    / g.counts_per_rad
                    / (g.period_s * g.period_s)
                    * g.inertia_kg_m2
            } else {
                0.0
            };
            self.plant.step(net_nm + inertial_nm, &self.gains);
        }
        self.plant.position_actual_counts()
    }

    /// One CSP sample at position `p`: the following error check (CiA 402-2 0x6065, 0x6066),
    /// then the torque, `clamp(tau_ff + u)`. `None` if the following error faulted the drive.
    fn csp_sample(
        &mut self,
        p: i32,
        load_nm: f64,
        tau_max: f64,
        now: Duration,
        out: &mut DriveFrames,
    ) -> Option<f64> {
        if !self.was_enabled {
            // First sample enabled: no derivative kick from the targets sent before.
            self.previous_target_counts = self.target_counts;
            self.previous_position_counts = p;
            self.following_error_samples = 0;
        }
        // A position error beyond the window (0xFFFF_FFFF: no check) for longer than the time
        // out is a following error. Its duration is the model's (samples x period), so the
        // same frames give the same fault.
        let error = i64::from(self.target_counts) - i64::from(p);
        let window = self.params.following_error_window;
        let beyond = window != u32::MAX && error.unsigned_abs() > u64::from(window);
        self.following_error_samples = if beyond {
            self.following_error_samples.saturating_add(1)
        } else {
            0
        };
        let beyond_us = self
            .following_error_samples
            .saturating_mul(self.period_us());
        let timeout_us = u64::from(self.params.following_error_timeout_ms) * 1000;
        if beyond && beyond_us > timeout_us {
            self.following_error = true;
            self.event(SimEvent::FollowingError {
                error_counts: error,
            });
            self.fault(EMCY_FOLLOWING_ERROR, now, out);
            return None;
        }
        let u = self.gains.tracking_torque_nm(
            self.target_counts,
            self.previous_target_counts,
            p,
            self.previous_position_counts,
        );
        let wanted = load_nm + u;
        if wanted.abs() > tau_max {
            self.saturated_samples = self.saturated_samples.saturating_add(1);
        }
        Some(wanted.clamp(-tau_max, tau_max))
    }

    /// A quick stop sample on the twin: the drive's position loop follows a ramp of the
    /// motor's speed down to 0 at 0x6085 (the servo model's quick stop deceleration), starting
    /// from where the motor was when the quick stop began. Without the master, the drive has
    /// no feed-forward: gravity sags the motor by `tau_g / Kp` meanwhile. At rest (ramp at 0,
    /// the motor slower than a count a period) the quick stop is done and the brake closes.
    fn twin_quick_stop_torque(&mut self, tau_max: f64) -> f64 {
        let g = self.gains;
        let (psi, w) = (self.twin_state.psi, self.twin_state.psi_dot);
        let (r, v) = self.twin_ramp.unwrap_or((psi, w));
        let kp = g.kp_nm_per_count * g.counts_per_rad;
        let kd = g.kd_nm_s_per_count * g.counts_per_rad;
        let torque = (kp * (r - psi) + kd * (v - w)).clamp(-tau_max, tau_max);
        let dv = self.cfg.servo.quick_stop_decel_rad_s2 * g.period_s;
        let v_next = if v.abs() <= dv {
            0.0
        } else {
            v - dv * v.signum()
        };
        self.twin_ramp = Some((r + 0.5 * (v + v_next) * g.period_s, v_next));
        self.quick_stop_done = v == 0.0 && w.abs() * g.period_s * g.counts_per_rad < 1.0;
        torque
    }

    fn csp(&self) -> bool {
        self.params.mode == MODE_CYCLIC_SYNCHRONOUS_POSITION
    }

    /// The period the model steps by, in whole microseconds.
    fn period_us(&self) -> u64 {
        (self.params.period_s * 1e6).round() as u64
    }

    fn in_fault(&self) -> bool {
        matches!(
            self.state,
            Cia402State::Fault | Cia402State::FaultReactionActive
        )
    }

    /// Whether 0x60C2 is the SYNC period, which a drive in CSP needs to interpolate between
    /// setpoints (CiA 402-2, 0x60C2): exactly 0x1006 (us) when that is set, else the interval
    /// of the last two SYNCs within [`SYNC_MEASURED_TOLERANCE`]. `Err`: what it was checked
    /// against.
    fn check_interpolation_period(&self) -> Result<(), SyncPeriod> {
        let interpolation_us = self.interpolation_period_us();
        let sync = match (self.comm.cycle_period_us, self.sync_interval) {
            (0, Some(d)) => SyncPeriod::Measured(d),
            (0, None) => SyncPeriod::Unknown,
            (us, _) => SyncPeriod::CycleCommunicationPeriod(us),
        };
        let ok = match sync {
            SyncPeriod::CycleCommunicationPeriod(us) => u64::from(us) == interpolation_us,
            SyncPeriod::Measured(d) => {
                let ip = interpolation_us as f64;
                (d.as_secs_f64() * 1e6 - ip).abs() <= SYNC_MEASURED_TOLERANCE * ip
            }
            SyncPeriod::Unknown => false,
        };
        if ok { Ok(()) } else { Err(sync) }
    }

    /// The torque limit: the peak torque, or 0x6072 if lower (N m).
    fn tau_max_nm(&self) -> f64 {
        let max =
            f64::from(self.params.max_torque_permille) * self.cfg.units.rated_torque_nm() / 1000.0;
        max.min(self.cfg.peak_torque_nm)
    }

    fn to_permille(&self, torque_nm: f64) -> i16 {
        self.cfg
            .units
            .nm_to_permille(torque_nm)
            .unwrap_or(if torque_nm < 0.0 { i16::MIN } else { i16::MAX })
    }

    fn update_gains(&mut self) {
        let p = &mut self.params;
        p.period_s =
            f64::from(p.interpolation_value) * 10f64.powi(i32::from(p.interpolation_index));
        self.gains = ServoGains::new(&self.cfg.servo, self.cfg.units.counts_per_rev(), p.period_s);
    }

    // ----- CiA 402 ------------------------------------------------------------------------

    /// A controlword (RPDO or SDO). Enable Operation (transition 4) is refused in CSP while
    /// 0x60C2 is not the SYNC period ([`Self::check_interpolation_period`]): the drive stays in
    /// Switched On, with no EMCY, and a later Enable Operation is judged afresh.
    fn set_controlword(&mut self, controlword: u16, out: &mut DriveFrames) {
        let previous = self.controlword;
        self.controlword = controlword;
        let from = self.state;
        let mut to = from.on_controlword(controlword, previous);
        let enabling = to == Cia402State::OperationEnabled && from != Cia402State::OperationEnabled;
        if enabling && self.cfg.faults.refuse_enable {
            to = Cia402State::SwitchedOn;
            if !self.enable_refused_logged {
                self.enable_refused_logged = true;
                self.event(SimEvent::EnableRefused);
            }
        } else if enabling && self.csp() {
            if let Err(sync) = self.check_interpolation_period() {
                to = Cia402State::SwitchedOn;
                if !self.enable_refused_logged {
                    self.enable_refused_logged = true;
                    self.event(SimEvent::EnableRefusedInterpolation {
                        interpolation_us: self.interpolation_period_us(),
                        sync,
                    });
                }
            }
        }
        if from == Cia402State::Fault && to == Cia402State::SwitchOnDisabled {
            // Fault reset (transition 15): errors cleared, EMCY 0x0000 says so (CiA 301); a
            // heartbeat error still there keeps its bits in 0x1001.
            self.error_code = 0;
            self.error_register = if self.communication_error {
                error_register_for(EMCY_HEARTBEAT)
            } else {
                0
            };
            self.following_error = false;
            self.emcy(0, self.error_register, out);
        }
        self.set_state(to);
    }

    fn set_state(&mut self, to: Cia402State) {
        let from = self.state;
        if from == to {
            return;
        }
        self.state = to;
        if to != Cia402State::SwitchedOn {
            self.enable_refused_logged = false;
        }
        if to == Cia402State::QuickStopActive {
            self.quick_stop_done = false;
            self.quick_stop_clock = None;
            self.twin_ramp = None;
        }
        if to != Cia402State::OperationEnabled {
            self.following_error_samples = 0;
        }
        if !matches!(
            to,
            Cia402State::OperationEnabled | Cia402State::QuickStopActive
        ) {
            self.plant.hold();
            self.deferred_net_nm = None;
        }
        self.event(SimEvent::State { from, to });
    }

    /// A drive fault: EMCY (not in NMT Stopped), error register, Fault Reaction Active (the
    /// power stage off, the motor held), Fault at the next SYNC.
    fn fault(&mut self, code: u16, now: Duration, out: &mut DriveFrames) {
        if self.in_fault() {
            return;
        }
        self.error_code = code;
        self.error_register |= error_register_for(code);
        self.emcy(code, self.error_register, out);
        self.enter_fault_reaction(now);
    }

    /// Transition 13: Fault Reaction Active, reported in one TPDO, then Fault.
    fn enter_fault_reaction(&mut self, now: Duration) {
        if self.in_fault() {
            return;
        }
        self.fault_reaction_since = Some(now);
        self.fault_reaction_reported = false;
        self.set_state(Cia402State::FaultReactionActive);
    }

    fn emcy(&mut self, code: u16, register: u8, out: &mut DriveFrames) {
        self.emcy_with(code, register, [0; 5], out);
    }

    /// EMCY (CiA 301): not sent in NMT Stopped.
    fn emcy_with(&mut self, code: u16, register: u8, vendor: [u8; 5], out: &mut DriveFrames) {
        if self.nmt == NmtState::Stopped {
            return;
        }
        let e = Emcy {
            error_code: code,
            error_register: register,
            vendor,
        };
        push(out, e.encode(self.cfg.node));
        self.event(SimEvent::Emcy { code });
    }

    // ----- SDO server ---------------------------------------------------------------------

    fn on_sdo(&mut self, request: SdoRequest, now: Duration, out: &mut DriveFrames) {
        let (index, subindex, write, result) = match request {
            SdoRequest::Download(w) => (
                w.index(),
                w.subindex(),
                true,
                self.sdo_write(w, now, out).map(|()| SdoResponse::Download {
                    index: w.index(),
                    subindex: w.subindex(),
                }),
            ),
            SdoRequest::Upload { index, subindex } => (
                index,
                subindex,
                false,
                self.sdo_read(index, subindex).map(SdoResponse::Upload),
            ),
            // The client gave up a transfer; an expedited server has nothing to undo.
            SdoRequest::Abort(_) => return,
        };
        let response = result.unwrap_or_else(|code| {
            self.event(SimEvent::SdoAbort {
                index,
                subindex,
                code,
                write,
            });
            SdoResponse::Abort(SdoAbort {
                index,
                subindex,
                code,
            })
        });
        push(out, response.encode(self.cfg.node));
    }

    /// SDO upload: the object's value at its size.
    fn sdo_read(&self, index: u16, subindex: u8) -> Result<SdoExpedited, SdoAbortCode> {
        let entry = dictionary::lookup(index, subindex)?;
        let p = |dir| match dir {
            Direction::Receive => &self.rpdo,
            Direction::Transmit => &self.tpdo,
        };
        let value: u32 = match entry.object {
            Object::DeviceType => SIM_DEVICE_TYPE,
            Object::ErrorRegister => self.error_register.into(),
            Object::CycleCommunicationPeriod => self.comm.cycle_period_us,
            Object::ConsumerHeartbeatCount => CONSUMER_HEARTBEAT_ENTRIES as u32,
            Object::ConsumerHeartbeat(sub) => self.comm.consumer_heartbeat[usize::from(sub) - 1],
            Object::HeartbeatTime => self.comm.heartbeat_ms.into(),
            Object::Identity(0) => 4,
            Object::Identity(4) => self.cfg.node.get().into(), // serial number
            Object::Identity(3) => 1,                          // revision
            Object::Identity(_) => 0,                          // vendor, product
            Object::ErrorBehaviourCount => 1,
            Object::ErrorBehaviourCommunication => self.comm.error_behaviour.into(),
            Object::AbortConnectionOption => self.params.abort_connection_option as u16 as u32,
            Object::PdoCommCount => 2,
            Object::PdoCobId(d) => p(d).cob_id,
            Object::PdoTransmissionType(d) => p(d).transmission_type.into(),
            Object::PdoMapCount(d) => p(d).count.into(),
            Object::PdoMapEntry(d, sub) => p(d).entries[usize::from(sub) - 1],
            Object::ErrorCode => self.error_code.into(),
            Object::Controlword => self.controlword.into(),
            Object::Statusword => self.statusword().into(),
            Object::QuickStopOption => self.params.quick_stop_option as u16 as u32,
            Object::Mode | Object::ModeDisplay => self.params.mode as u8 as u32,
            Object::PositionActual => self.position_counts as u32,
            Object::FollowingErrorWindow => self.params.following_error_window,
            Object::FollowingErrorTimeout => self.params.following_error_timeout_ms.into(),
            Object::MaxTorque => self.params.max_torque_permille.into(),
            Object::RatedTorque => (self.cfg.units.rated_torque_nm() * 1000.0)
                .round()
                .clamp(0.0, u32::MAX as f64) as u32,
            Object::TorqueActual => self.torque_permille as u16 as u32,
            Object::TargetPosition => self.target_counts as u32,
            Object::TorqueOffset => self.torque_offset_permille as u16 as u32,
            Object::InterpolationCount => 2,
            Object::InterpolationValue => self.params.interpolation_value.into(),
            Object::InterpolationIndex => self.params.interpolation_index as u8 as u32,
        };
        // Values come from objects of exactly this size: `new` cannot refuse them.
        SdoExpedited::new(index, subindex, value, entry.size).ok_or(SdoAbortCode::GENERAL)
    }

    /// SDO download: access, size and value checks, then the write.
    fn sdo_write(
        &mut self,
        w: SdoExpedited,
        now: Duration,
        out: &mut DriveFrames,
    ) -> Result<(), SdoAbortCode> {
        let entry = dictionary::lookup(w.index(), w.subindex())?;
        if entry.access == Access::Ro {
            return Err(SdoAbortCode::READ_ONLY);
        }
        dictionary::check_size(w.size(), entry.size)?;
        let mask = match entry.size {
            SdoSize::One => 0xFF,
            SdoSize::Two => 0xFFFF,
            SdoSize::Three => 0xFF_FFFF,
            SdoSize::Four | SdoSize::Unspecified => u32::MAX,
        };
        let v = w.value() & mask;
        let node = u16::from(self.cfg.node.get());
        match entry.object {
            Object::HeartbeatTime => {
                self.comm.heartbeat_ms = v as u16;
                self.restart_heartbeat(now);
            }
            // CiA 301 0x1006: any period; 0 = not used.
            Object::CycleCommunicationPeriod => self.comm.cycle_period_us = v,
            Object::ConsumerHeartbeat(sub) => self.write_consumer_heartbeat(sub, v, out)?,
            Object::ErrorBehaviourCommunication => {
                // CiA 301 0x1029: 3..=127 reserved, 128..=255 manufacturer-specific (none here).
                if v > 2 {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.comm.error_behaviour = v as u8;
            }
            Object::AbortConnectionOption => {
                // CiA 402-2 0x6007: 0..=3; negative values are manufacturer-specific (none here).
                let code = v as u16 as i16;
                if !(0..=3).contains(&code) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.params.abort_connection_option = code;
            }
            Object::PdoCobId(Direction::Receive) => self.rpdo.write_cob_id(v, COB_RPDO1 + node)?,
            Object::PdoCobId(Direction::Transmit) => self.tpdo.write_cob_id(v, COB_TPDO1 + node)?,
            Object::PdoTransmissionType(d) => {
                self.pdo_mut(d).write_transmission_type(v as u8, d)?
            }
            Object::PdoMapCount(d) => self.pdo_mut(d).write_count(v as u8, d)?,
            Object::PdoMapEntry(d, sub) => self.pdo_mut(d).write_entry(sub, v, d)?,
            Object::Controlword => self.set_controlword(v as u16, out),
            Object::QuickStopOption => {
                let code = v as u16 as i16;
                if !(0..=8).contains(&code) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.params.quick_stop_option = code;
            }
            Object::Mode => {
                let mode = v as u8 as i8;
                if mode != MODE_CYCLIC_SYNCHRONOUS_POSITION {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.params.mode = mode;
                self.mode_warned = false;
            }
            Object::FollowingErrorWindow => self.params.following_error_window = v,
            Object::FollowingErrorTimeout => self.params.following_error_timeout_ms = v as u16,
            Object::MaxTorque => self.params.max_torque_permille = v as u16,
            Object::TargetPosition => self.target_counts = v as i32,
            Object::TorqueOffset => self.torque_offset_permille = v as u16 as i16,
            Object::InterpolationValue => {
                if v == 0 {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.params.interpolation_value = v as u8;
                self.update_gains();
            }
            Object::InterpolationIndex => {
                let index = v as u8 as i8;
                if !(-6..=0).contains(&index) {
                    return Err(SdoAbortCode::INVALID_VALUE);
                }
                self.params.interpolation_index = index;
                self.update_gains();
            }
            // Read-only objects were refused above.
            _ => return Err(SdoAbortCode::READ_ONLY),
        }
        Ok(())
    }

    /// Writes 0x1016 sub `sub` (CiA 301): bits 31..24 are reserved and must be 0
    /// ([`SdoAbortCode::INVALID_VALUE`]); a node-ID that another used entry already watches is
    /// refused with [`SdoAbortCode::PARAMETER_INCOMPATIBLE`]. The entry's monitoring starts
    /// over: at its node's next heartbeat.
    fn write_consumer_heartbeat(
        &mut self,
        sub: u8,
        v: u32,
        out: &mut DriveFrames,
    ) -> Result<(), SdoAbortCode> {
        if v >> 24 != 0 {
            return Err(SdoAbortCode::INVALID_VALUE);
        }
        let i = usize::from(sub) - 1;
        if let Some((node, _)) = consumer_entry(v) {
            let taken = self
                .comm
                .consumer_heartbeat
                .iter()
                .enumerate()
                .any(|(j, &e)| j != i && consumer_entry(e).is_some_and(|(n, _)| n == node));
            if taken {
                return Err(SdoAbortCode::PARAMETER_INCOMPATIBLE);
            }
        }
        self.comm.consumer_heartbeat[i] = v;
        self.heartbeat_monitors[i] = HeartbeatMonitor::Waiting;
        self.end_communication_error(out);
        Ok(())
    }

    fn pdo_mut(&mut self, dir: Direction) -> &mut PdoConfig {
        match dir {
            Direction::Receive => &mut self.rpdo,
            Direction::Transmit => &mut self.tpdo,
        }
    }

    fn event(&mut self, e: SimEvent) {
        if self.events.push_back(e).is_err() {
            self.events_dropped = self.events_dropped.saturating_add(1);
        }
    }
}

/// Pushes a frame; the capacity covers the most one input can produce (a SYNC: a heartbeat,
/// a heartbeat event's EMCY for each 0x1016 entry, an RPDO-timeout or injected EMCY, a
/// following-error EMCY, a fault-reset EMCY, the TPDO).
fn push(out: &mut DriveFrames, frame: CanFrame) {
    let _ = out.push(frame);
}

/// The producer of a heartbeat frame (0x700 + node, one data byte). Any state byte counts as
/// a heartbeat received, the boot-up's 0x00 included.
fn heartbeat_producer(frame: &CanFrame) -> Option<u8> {
    let node = frame.id().checked_sub(COB_HEARTBEAT)?;
    (frame.len() == 1 && (1..=u16::from(NodeId::MAX)).contains(&node)).then_some(node as u8)
}

/// 0x1001 for an error code: bit 0 generic, plus the class bit of the code's first digit
/// (CiA 301 Table 47: current, voltage, temperature, communication, profile-specific).
const fn error_register_for(code: u16) -> u8 {
    let class = match code >> 12 {
        0x2 => 1 << 1,
        0x3 => 1 << 2,
        0x4 => 1 << 3,
        0x8 => 1 << 4,
        0x6 | 0x7 | 0x9 => 1 << 5,
        _ => 0,
    };
    1 | class
}
