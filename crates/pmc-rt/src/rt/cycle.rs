//! The cyclic function: one call per tick turns the frames received since the last tick, the
//! current table and the tick into the tick's four RPDO1 frames and the SYNC, and fills the
//! tick's telemetry sample.
//!
//! Pure and allocation-free: [`CycleState::step`] reads no clock (the time comes in
//! [`CycleInput`]), touches no socket, takes no lock and writes into buffers built by
//! [`CycleState::new`]. Bad data never produces a setpoint: a malformed frame is counted, a
//! setpoint the drive's integer units cannot hold keeps the last valid one and stops the cell.
//! The step by step description, the phases and the fault reactions are in docs/rt.md.

#![forbid(unsafe_code)]

use core::fmt;

use crate::can::{
    CW_FAULT_RESET, CanFrame, CanMessage, Cia402Command, Cia402State, DriveUnits, Emcy, NmtState,
    NodeId, Rpdo1, UnitConvertError, decode_frame, encode_sync,
};
use crate::config::{CELL_DRIVES, CellConfig};
use crate::ipc::{TELEMETRY_SCHEMA_VERSION, TelemetrySample};
use crate::rt::control::{ControlCommand, ControlOutcome, ControlReceiver, OVERRIDE_MIN};
use crate::rt::playback::{PlayMode, PlayTick, Playback};
use crate::table::{LookupTable, Setpoint};
use pmc_proto::MOTOR_NAMES;
use pmc_proto::table::TableKind;

use super::handoff::{SwitchRefusal, TableOffer, TableOutcome, TableReceiver};

/// Frames sent per tick: one RPDO1 per drive, then the SYNC.
pub const TX_FRAMES: usize = CELL_DRIVES + 1;

/// Longest the controlword sequence to Operation Enabled may take (ms) before the executor
/// gives up, naming the drive and the state it is stuck in.
pub const ENABLE_TIMEOUT_MS: u32 = 2_000;
/// Longest the executor waits for Quick Stop Active / Switch On Disabled after a quick stop
/// (ms) before it disables the voltage anyway.
pub const QUICK_STOP_TIMEOUT_MS: u32 = 1_000;
/// Longest the executor waits for Switch On Disabled after Disable Voltage (ms).
pub const DISABLE_TIMEOUT_MS: u32 = 500;
/// How far (rad, per motor) a table's start pose may be from the current pose for a switch.
pub const START_POSE_TOLERANCE_RAD: f64 = 0.01;
/// Largest `|psi_dot|` (rad/s, per motor) that counts as at rest at a switch.
pub const REST_SPEED_TOLERANCE_RAD_S: f64 = 0.01;

/// The first motor whose `a` and `b` differ by more than `tolerance` (or by NaN).
fn first_outside(a: &[f64; CELL_DRIVES], b: &[f64; CELL_DRIVES], tolerance: f64) -> Option<u8> {
    let within = |x: f64, y: f64| (x - y).abs() <= tolerance;
    (0..CELL_DRIVES)
        .find(|&j| !within(a[j], b[j]))
        .map(|j| j as u8)
}

/// Telemetry flag bit 0: a table is being streamed.
pub const FLAG_TABLE_ACTIVE: u32 = 1 << 0;
/// Telemetry flag bit 1: all four drives report Operation Enabled.
pub const FLAG_OPERATION_ENABLED: u32 = 1 << 1;
/// Telemetry flag bit 2: quick stop or disable in progress (or done).
pub const FLAG_QUICK_STOP: u32 = 1 << 2;
/// Telemetry flag bit 3: a fault stopped the cell (latched).
pub const FLAG_FAULT: u32 = 1 << 3;
/// Telemetry flag bit 4: the controlword sequence to Operation Enabled is running.
pub const FLAG_ENABLING: u32 = 1 << 4;
/// Telemetry flag bit 5: a table offer waits for a cycle boundary.
pub const FLAG_TABLE_PENDING: u32 = 1 << 5;
/// Telemetry flag bit 6: the latest offer was refused (the reason is in the hand-off's
/// outcome, [`crate::TableSender::outcome`]).
pub const FLAG_TABLE_REFUSED: u32 = 1 << 6;
/// Telemetry flag bit 7: a setpoint failed to convert; the last valid one is held.
pub const FLAG_SETPOINT_HELD: u32 = 1 << 7;
/// Telemetry flag bit 8: a stop was requested or a fault occurred ([`CycleState::stop_reason`]).
pub const FLAG_STOPPING: u32 = 1 << 8;
/// Telemetry flag bit 10: a fault that leaves the drives controllable (a torque at its limit,
/// a refused table) stopped the cell on its path; cleared by `resume`.
pub const FLAG_PATH_STOP_FAULT: u32 = 1 << 10;

/// Ticks in a row a drive's torque actual may sit at its peak before the cell stops on the path.
pub const TORQUE_LIMIT_TICKS: u16 = 3;

/// Telemetry flag bit 9: the drives are disabled; the loop ends.
pub const FLAG_DONE: u32 = 1 << 9;

/// The CiA 402 state as the telemetry's `drive_state` byte: 0 unknown (no valid TPDO yet),
/// 1 Not Ready To Switch On, 2 Switch On Disabled, 3 Ready To Switch On, 4 Switched On,
/// 5 Operation Enabled, 6 Quick Stop Active, 7 Fault Reaction Active, 8 Fault.
pub const fn drive_state_code(state: Option<Cia402State>) -> u8 {
    match state {
        None => 0,
        Some(Cia402State::NotReadyToSwitchOn) => 1,
        Some(Cia402State::SwitchOnDisabled) => 2,
        Some(Cia402State::ReadyToSwitchOn) => 3,
        Some(Cia402State::SwitchedOn) => 4,
        Some(Cia402State::OperationEnabled) => 5,
        Some(Cia402State::QuickStopActive) => 6,
        Some(Cia402State::FaultReactionActive) => 7,
        Some(Cia402State::Fault) => 8,
    }
}

/// What the cyclic function needs from `rt-config/cell.toml`, plus the executor's fixed
/// timeouts and tolerances, in the units the loop counts in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleConfig {
    /// Period (ns).
    pub period_ns: u64,
    /// Period (s): tick `k` of a table reads it at `k * period_s` (`period_us / 1e6`).
    pub period_s: f64,
    /// Node ID per drive, in motor order (psi_1L, psi_1R, psi_2L, psi_2R).
    pub node_ids: [NodeId; CELL_DRIVES],
    /// The master's own node ID: its heartbeat, sent by the executor's heartbeat thread on
    /// another socket, is on the bus too and is not a drive's.
    pub master_node_id: NodeId,
    /// Unit conversions per drive.
    pub units: [DriveUnits; CELL_DRIVES],
    /// Peak torque per drive (N m), for the telemetry's margins.
    pub peak_torque_nm: [f64; CELL_DRIVES],
    /// A drive not heard for this long is lost (ns).
    pub heartbeat_timeout_ns: u64,
    /// Consecutive ticks without a drive's TPDO before the cell stops.
    pub missed_tpdo_limit: u16,
    /// Consecutive ticks with frames not written before the executor gives the bus up.
    pub tx_fail_limit: u16,
    /// Most deadlines one overrun may skip before the cell stops.
    pub skipped_cycle_limit: u64,
    /// Ticks the controlword sequence may take ([`ENABLE_TIMEOUT_MS`]).
    pub enable_timeout_ticks: u64,
    /// Ticks to wait after the quick stop ([`QUICK_STOP_TIMEOUT_MS`]).
    pub quick_stop_timeout_ticks: u64,
    /// Ticks to wait after Disable Voltage ([`DISABLE_TIMEOUT_MS`]).
    pub disable_timeout_ticks: u64,
    /// [`START_POSE_TOLERANCE_RAD`].
    pub start_pose_tolerance_rad: f64,
    /// [`REST_SPEED_TOLERANCE_RAD_S`].
    pub rest_speed_tolerance_rad_s: f64,
}

impl CycleConfig {
    /// The loop's settings from a validated cell configuration.
    pub fn from_cell(cell: &CellConfig) -> Self {
        let period_us = u64::from(cell.rt.period_us).max(1);
        let ticks = |ms: u32| (u64::from(ms) * 1000).div_ceil(period_us).max(1);
        Self {
            period_ns: period_us * 1000,
            period_s: f64::from(cell.rt.period_us) / 1e6,
            node_ids: cell.drives.map(|d| d.node_id),
            master_node_id: cell.master.node_id,
            units: cell.drives.map(|d| d.units),
            peak_torque_nm: cell.drives.map(|d| d.peak_torque_nm),
            heartbeat_timeout_ns: u64::from(cell.heartbeat.consumer_timeout_ms) * 1_000_000,
            missed_tpdo_limit: cell.rt.missed_tpdo_limit,
            tx_fail_limit: cell.rt.tx_fail_limit,
            skipped_cycle_limit: u64::from(cell.rt.skipped_cycle_limit),
            enable_timeout_ticks: ticks(ENABLE_TIMEOUT_MS),
            quick_stop_timeout_ticks: ticks(QUICK_STOP_TIMEOUT_MS),
            disable_timeout_ticks: ticks(DISABLE_TIMEOUT_MS),
            start_pose_tolerance_rad: START_POSE_TOLERANCE_RAD,
            rest_speed_tolerance_rad_s: REST_SPEED_TOLERANCE_RAD_S,
        }
    }
}

/// The loop's phases, in the only order they are entered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Phase {
    /// Controlword sequence to Operation Enabled, targets following the actual positions.
    Enabling,
    /// Operation Enabled: holding position, or streaming a table.
    Running,
    /// Controlword 0x02 (quick stop), targets held, waiting for Quick Stop Active or Switch
    /// On Disabled.
    QuickStop,
    /// Controlword 0x00 (disable voltage), waiting for Switch On Disabled.
    Disabling,
    /// The drives are disabled (or did not answer in time): the loop ends.
    Done,
}

/// A drive named for messages: its motor and node ID.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DriveId {
    /// Motor index, 0..4 in the order psi_1L, psi_1R, psi_2L, psi_2R.
    pub motor: u8,
    /// CANopen node ID.
    pub node: NodeId,
}

impl fmt::Display for DriveId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = MOTOR_NAMES.get(usize::from(self.motor)).unwrap_or(&"?");
        write!(f, "drive {name} (node {})", self.node)
    }
}

/// Why the loop stopped the drives: a request, or the first fault (docs/rt.md, "Fault
/// reactions"). `Copy`, no strings: it is made on the RT path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopReason {
    /// SIGINT, SIGTERM or the caller asked for it.
    Requested,
    /// `--cycles N`: N ticks ran in Operation Enabled.
    CyclesDone {
        /// The N.
        cycles: u64,
    },
    /// A drive did not reach Operation Enabled within [`ENABLE_TIMEOUT_MS`].
    EnableTimeout {
        /// The first drive not enabled.
        drive: DriveId,
        /// The state it reported last (`None`: no valid TPDO).
        state: Option<Cia402State>,
    },
    /// No heartbeat for `heartbeat-consumer-timeout-ms`.
    HeartbeatLost {
        /// The drive.
        drive: DriveId,
        /// The timeout (ms).
        timeout_ms: u64,
    },
    /// A heartbeat reported an NMT state other than Operational (0x00: the drive rebooted).
    NmtStateChanged {
        /// The drive.
        drive: DriveId,
        /// The reported state.
        state: NmtState,
    },
    /// An EMCY with an error code other than 0x0000.
    Emcy {
        /// The drive.
        drive: DriveId,
        /// The emergency error code.
        error_code: u16,
        /// Error register 0x1001.
        error_register: u8,
    },
    /// A drive left Operation Enabled while running.
    LeftOperationEnabled {
        /// The drive.
        drive: DriveId,
        /// The state it reported.
        state: Cia402State,
    },
    /// A drive's TPDO was missing `rt.missed-tpdo-limit` ticks in a row.
    TpdoMissing {
        /// The drive.
        drive: DriveId,
        /// Consecutive ticks missing.
        cycles: u16,
    },
    /// A table setpoint does not fit the drive's integer units; the last valid setpoint was
    /// held.
    SetpointOutOfRange {
        /// The drive.
        drive: DriveId,
        /// The conversion error.
        error: UnitConvertError,
    },
    /// One overrun skipped more than `rt.skipped-cycle-limit` deadlines.
    Overrun {
        /// Deadlines skipped just before this tick.
        skipped: u64,
        /// The limit.
        limit: u64,
    },
    /// Some of the tick's frames could not be written for `rt.tx-fail-limit` ticks in a row
    /// (interface down, transmit queue full): the executor can no longer command the drives,
    /// so the loop ends at once, without a quick stop it could not send.
    CanDown {
        /// The errno of the last failed write (ENETDOWN 100, ENOBUFS 105, EAGAIN 11, ...).
        errno: i32,
        /// Consecutive ticks with frames not written.
        cycles: u16,
    },
}

impl StopReason {
    /// Whether this is a fault (not a requested stop).
    pub const fn is_fault(&self) -> bool {
        !matches!(self, Self::Requested | Self::CyclesDone { .. })
    }
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Requested => write!(f, "stop requested (SIGINT/SIGTERM)"),
            Self::CyclesDone { cycles } => write!(f, "--cycles {cycles} done"),
            Self::EnableTimeout { drive, state } => match state {
                Some(s) => write!(
                    f,
                    "{drive} did not reach Operation Enabled within {ENABLE_TIMEOUT_MS} ms: \
                     stuck in {s:?}"
                ),
                None => write!(
                    f,
                    "{drive} did not reach Operation Enabled within {ENABLE_TIMEOUT_MS} ms: \
                     no valid TPDO (statusword) received"
                ),
            },
            Self::HeartbeatLost { drive, timeout_ms } => {
                write!(f, "{drive}: no heartbeat for {timeout_ms} ms")
            }
            Self::NmtStateChanged { drive, state } => {
                write!(f, "{drive}: heartbeat reports NMT state {state:?}")
            }
            Self::Emcy {
                drive,
                error_code,
                error_register,
            } => write!(
                f,
                "{drive}: EMCY error code 0x{error_code:04X}, error register 0x{error_register:02X}"
            ),
            Self::LeftOperationEnabled { drive, state } => {
                write!(f, "{drive} left Operation Enabled: now {state:?}")
            }
            Self::TpdoMissing { drive, cycles } => {
                write!(f, "{drive}: TPDO1 missing {cycles} cycles in a row")
            }
            Self::SetpointOutOfRange { drive, error } => {
                write!(
                    f,
                    "{drive}: setpoint not sent, holding the last valid one: {error}"
                )
            }
            Self::Overrun { skipped, limit } => write!(
                f,
                "overrun: {skipped} deadlines skipped at once (rt.skipped-cycle-limit = {limit})"
            ),
            Self::CanDown { errno, cycles } => write!(
                f,
                "CanDown: the bus took not all frames for {cycles} cycles in a row (errno \
                 {errno}: {}); the executor cannot command the drives, they must react to the \
                 master's loss themselves",
                std::io::Error::from_raw_os_error(*errno)
            ),
        }
    }
}

/// Why the cell stopped on its path (a controlled stop, IEC 60204-1 category 2): the operator,
/// or a fault that leaves the drives controllable (docs/rt.md, "Fault reactions").
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PathStopReason {
    /// `pmc ctl stop`.
    Requested,
    /// A drive's torque actual sat at its peak for [`TORQUE_LIMIT_TICKS`] ticks in a row: the
    /// motion needs more than the drive gives (an unknown payload, a collision).
    TorqueLimit {
        /// The drive.
        drive: DriveId,
        /// Its torque actual (N m).
        torque_nm: f64,
    },
    /// The RT loop refused the planner's next table while the current one ran.
    TableRefused {
        /// Why.
        reason: SwitchRefusal,
    },
}

impl PathStopReason {
    /// Whether this is a fault's reaction (not the operator's stop).
    pub const fn is_fault(&self) -> bool {
        !matches!(self, Self::Requested)
    }
}

impl fmt::Display for PathStopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Requested => write!(f, "stop on the path requested (pmc ctl stop)"),
            Self::TorqueLimit { drive, torque_nm } => write!(
                f,
                "{drive}: torque actual {torque_nm:.3} N m at its peak for                  {TORQUE_LIMIT_TICKS} ticks"
            ),
            Self::TableRefused { reason } => write!(f, "the next table was refused: {reason}"),
        }
    }
}

/// Counts of the loop's frame and table events since start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleCounters {
    /// TPDO1s expected (one per drive per SYNC) and not received.
    pub tpdo_missing: u64,
    /// TPDO1s received beyond the first from a drive in one tick.
    pub tpdo_duplicate: u64,
    /// Frames that failed to decode, or TPDOs whose statusword codes no state.
    pub malformed: u64,
    /// Well-formed frames the loop does not expect (other nodes, SDO, PDOs of another master).
    pub unexpected: u64,
    /// EMCY frames from the drives (error resets included).
    pub emcy: u64,
    /// Tables switched in.
    pub tables_switched: u64,
    /// Table offers refused.
    pub tables_refused: u64,
    /// Ticks whose table setpoint could not be converted.
    pub setpoint_faults: u64,
    /// Ticks in which some of the frames could not be written.
    pub tx_failed_ticks: u64,
    /// The longest run of such ticks.
    pub tx_fail_run_max: u16,
    /// The longest single overrun (deadlines skipped at once).
    pub skipped_max: u64,
    /// Operator commands taken (`pmc ctl`), accepted or not.
    pub commands: u64,
    /// Controlled stops on the path begun (requested or a fault's reaction).
    pub path_stops: u64,
}

/// What the runner's writes of one tick's frames came to, for [`CycleState::after_writes`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TxReport {
    /// Frames the socket refused.
    pub failed: u8,
    /// Whether the SYNC (the last frame) was written: only then are TPDOs expected.
    pub sync_written: bool,
    /// The errno of the last refused write (0 if none).
    pub errno: i32,
}

/// One tick's input.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    /// The tick (deadline index since the loop started; skipped deadlines count).
    pub tick: u64,
    /// The tick's wake-up time (ns, the loop's clock), for the heartbeat consumer.
    pub now_ns: u64,
    /// Frames received since the previous tick, in arrival order.
    pub received: &'a [CanFrame],
    /// A stop request (signal, `--cycles`), if any.
    pub stop: Option<StopReason>,
    /// Lateness of this wake-up (ns), for the telemetry.
    pub wake_latency_ns: u64,
    /// Deadlines missed so far, for the telemetry.
    pub deadline_misses: u64,
}

#[derive(Debug, Clone, Copy)]
struct Drive {
    id: DriveId,
    units: DriveUnits,
    state: Option<Cia402State>,
    position_actual_counts: i32,
    torque_actual_permille: i16,
    tpdo_seen: bool,
    tpdos_this_tick: u8,
    missing_run: u16,
    last_heartbeat_ns: u64,
    /// Position held while no table runs (counts): follows the actual position until the
    /// drive is enabled, then frozen.
    hold_counts: i32,
    hold_frozen: bool,
    /// Torque offset sent while holding (per mille): the static torque at the start-up pose
    /// ([`CycleState::set_hold_torque`]), 0 unless set.
    hold_torque_permille: i16,
    controlword: u16,
    target_counts: i32,
    torque_offset_permille: i16,
    /// Ticks in a row with the torque actual at the peak.
    torque_limit_run: u16,
}

#[derive(Debug)]
struct Active {
    offer: Box<TableOffer>,
    play: Playback,
}

/// Everything the loop keeps from one tick to the next, allocated once by
/// [`CycleState::new`]. Contains no lock, no `Vec` that grows, no `String`.
#[derive(Debug)]
pub struct CycleState {
    cfg: CycleConfig,
    tables: TableReceiver,
    control: ControlReceiver,
    active: Option<Active>,
    drives: [Drive; CELL_DRIVES],
    phase: Phase,
    phase_ticks: u64,
    running_ticks: u64,
    stop_reason: Option<StopReason>,
    fault_latched: bool,
    setpoint_held: bool,
    sync_sent: bool,
    tx_fail_run: u16,
    misses_seen: u64,
    last_refusal: Option<SwitchRefusal>,
    setpoint: Setpoint,
    t_cycle_s: f64,
    path_s: f64,
    /// The operator's speed override (1 unless set).
    override_k: f64,
    path_stop_reason: Option<PathStopReason>,
    path_stop_fault: bool,
    counters: CycleCounters,
    tx: [CanFrame; TX_FRAMES],
    telemetry: TelemetrySample,
}

impl CycleState {
    /// Sets the torque offset sent while enabling and holding (N m, per motor): the static
    /// torque at the start-up pose, so that a drive whose brake opens holds the robot against
    /// gravity instead of letting it sag until its position loop balances it (docs/rt.md,
    /// "The hold"). Call before the first tick (not on the RT thread). Fails, changing
    /// nothing, naming the motor, if a torque is no per-mille value of its drive.
    pub fn set_hold_torque(
        &mut self,
        torque_nm: [f64; CELL_DRIVES],
    ) -> Result<(), (DriveId, UnitConvertError)> {
        let mut permille = [0i16; CELL_DRIVES];
        for (j, d) in self.drives.iter().enumerate() {
            permille[j] = d
                .units
                .nm_to_permille(torque_nm[j])
                .map_err(|e| (d.id, e))?;
        }
        for (d, p) in self.drives.iter_mut().zip(permille) {
            d.hold_torque_permille = p;
        }
        Ok(())
    }

    /// Connects the operator's commands (`pmc ctl`, through the control service): the loop
    /// takes at most one per tick. Without it the loop takes none. Call before the first tick.
    pub fn set_control(&mut self, control: ControlReceiver) {
        self.control = control;
    }

    /// The state before the first tick: phase Enabling, no table, every target at
    /// `seed_counts` (the positions read at start-up), heartbeats counted from `now_ns`.
    pub fn new(
        cfg: CycleConfig,
        seed_counts: [i32; CELL_DRIVES],
        tables: TableReceiver,
        now_ns: u64,
    ) -> Self {
        let drives = core::array::from_fn(|j| Drive {
            id: DriveId {
                motor: j as u8,
                node: cfg.node_ids[j],
            },
            units: cfg.units[j],
            state: None,
            position_actual_counts: seed_counts[j],
            torque_actual_permille: 0,
            tpdo_seen: false,
            tpdos_this_tick: 0,
            missing_run: 0,
            last_heartbeat_ns: now_ns,
            hold_counts: seed_counts[j],
            hold_frozen: false,
            hold_torque_permille: 0,
            controlword: Cia402Command::DisableVoltage.controlword(),
            target_counts: seed_counts[j],
            torque_offset_permille: 0,
            torque_limit_run: 0,
        });
        let sync = encode_sync();
        let telemetry = TelemetrySample {
            schema_version: TELEMETRY_SCHEMA_VERSION,
            peak_torque_nm: cfg.peak_torque_nm,
            ..TelemetrySample::default()
        };
        let mut state = Self {
            cfg,
            tables,
            control: ControlReceiver::detached(),
            active: None,
            drives,
            phase: Phase::Enabling,
            phase_ticks: 0,
            running_ticks: 0,
            stop_reason: None,
            fault_latched: false,
            setpoint_held: false,
            sync_sent: false,
            tx_fail_run: 0,
            misses_seen: 0,
            last_refusal: None,
            setpoint: Setpoint::default(),
            t_cycle_s: 0.0,
            path_s: 0.0,
            override_k: 1.0,
            path_stop_reason: None,
            path_stop_fault: false,
            counters: CycleCounters::default(),
            tx: [sync; TX_FRAMES],
            telemetry,
        };
        state.set_hold_setpoint();
        state.encode();
        state
    }

    /// One tick: decode `input.received`, account for missing and duplicate TPDOs, check the
    /// faults, run the phase (switching tables only at a cycle boundary), and build the four
    /// RPDO1 frames, in node order, then the SYNC. Returns them; the tick's telemetry is in
    /// [`CycleState::telemetry`].
    pub fn step(&mut self, input: &CycleInput<'_>) -> &[CanFrame; TX_FRAMES] {
        for d in &mut self.drives {
            d.tpdos_this_tick = 0;
        }
        for frame in input.received {
            self.accept(frame, input.now_ns);
        }
        if self.sync_sent {
            self.account_tpdos();
        }
        self.check_faults(input.now_ns);
        self.check_overrun(input.deadline_misses);
        if let Some(reason) = input.stop {
            self.stop(reason);
        }
        self.take_command();
        // Phases only move forward, so this runs each at most once per tick: a phase entered
        // during the tick decides the tick's frames.
        for _ in 0..=Phase::Done as usize {
            let before = self.phase;
            match self.phase {
                Phase::Enabling => self.enabling(),
                Phase::Running => self.running(input.tick),
                Phase::QuickStop => self.quick_stopping(),
                Phase::Disabling | Phase::Done => self.disabling(),
            }
            if self.phase == before {
                break;
            }
        }
        if self.phase >= Phase::QuickStop {
            self.refuse_offer(SwitchRefusal::Stopping);
        }
        self.encode();
        self.fill_telemetry(input);
        // Until the runner says otherwise (`after_writes`), the SYNC counts as sent.
        self.sync_sent = true;
        self.phase_ticks = self.phase_ticks.saturating_add(1);
        &self.tx
    }

    /// The outcome of writing the latest tick's frames. A SYNC that did not go out is answered
    /// by no TPDO, so the next tick expects none. `rt.tx-fail-limit` ticks in a row with a
    /// refused frame end the loop at once ([`StopReason::CanDown`], phase [`Phase::Done`]):
    /// the drives can no longer be commanded, not even to stop.
    pub fn after_writes(&mut self, report: TxReport) {
        self.sync_sent = report.sync_written;
        if report.failed == 0 {
            self.tx_fail_run = 0;
            return;
        }
        self.counters.tx_failed_ticks += 1;
        self.tx_fail_run = self.tx_fail_run.saturating_add(1);
        self.counters.tx_fail_run_max = self.counters.tx_fail_run_max.max(self.tx_fail_run);
        if self.tx_fail_run >= self.cfg.tx_fail_limit && self.phase != Phase::Done {
            let reason = StopReason::CanDown {
                errno: report.errno,
                cycles: self.tx_fail_run,
            };
            if self.stop_reason.is_none() {
                self.stop_reason = Some(reason);
            }
            self.fault_latched = true;
            self.enter(Phase::Done);
            self.telemetry.flags = self.flags();
        }
    }

    /// The frames of the latest tick (after [`CycleState::new`]: the first hold frames).
    pub fn frames(&self) -> &[CanFrame; TX_FRAMES] {
        &self.tx
    }

    /// The telemetry sample of the latest tick; the caller adds the I/O counters it owns
    /// (frames sent and received, CAN errors, telemetry dropped) before queuing it.
    pub fn telemetry(&self) -> &TelemetrySample {
        &self.telemetry
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Why the drives are being stopped, once they are.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop_reason
    }

    /// Ticks run in phase Running (what `--cycles N` counts).
    pub fn running_ticks(&self) -> u64 {
        self.running_ticks
    }

    /// Event counters since start.
    pub fn counters(&self) -> &CycleCounters {
        &self.counters
    }

    /// The settings.
    pub fn config(&self) -> &CycleConfig {
        &self.cfg
    }

    /// The table being streamed, if any.
    pub fn active_table(&self) -> Option<&LookupTable> {
        self.active.as_ref().map(|a| a.offer.table())
    }

    /// The first controlled stop on the path and why (requested or a fault's reaction).
    pub fn path_stop_reason(&self) -> Option<PathStopReason> {
        self.path_stop_reason
    }

    /// The active table's playback mode (`None` without a table).
    pub fn play_mode(&self) -> Option<PlayMode> {
        self.active.as_ref().map(|a| a.play.mode())
    }

    /// The operator's speed override.
    pub fn speed_override(&self) -> f64 {
        self.override_k
    }

    /// The latest refusal of an offer (cleared by the next accepted one).
    pub fn last_refusal(&self) -> Option<SwitchRefusal> {
        self.last_refusal
    }

    /// The CiA 402 state each drive reported last.
    pub fn drive_states(&self) -> [Option<Cia402State>; CELL_DRIVES] {
        self.drives.map(|d| d.state)
    }

    /// The position each drive holds while no table runs (counts).
    pub fn hold_counts(&self) -> [i32; CELL_DRIVES] {
        self.drives.map(|d| d.hold_counts)
    }

    fn drive_index(&self, node: NodeId) -> Option<usize> {
        self.drives.iter().position(|d| d.id.node == node)
    }

    fn accept(&mut self, frame: &CanFrame, now_ns: u64) {
        let msg = match decode_frame(frame) {
            Ok(m) => m,
            Err(_) => {
                self.counters.malformed += 1;
                return;
            }
        };
        let node = match msg {
            CanMessage::Tpdo1(n, _) | CanMessage::Heartbeat(n, _) | CanMessage::Emcy(n, _) => n,
            _ => {
                self.counters.unexpected += 1;
                return;
            }
        };
        let Some(j) = self.drive_index(node) else {
            if !matches!(msg, CanMessage::Heartbeat(..)) || node != self.cfg.master_node_id {
                self.counters.unexpected += 1;
            }
            return;
        };
        match msg {
            CanMessage::Tpdo1(_, t) => match Cia402State::from_statusword(t.statusword) {
                Ok(state) => {
                    let d = &mut self.drives[j];
                    d.tpdos_this_tick = d.tpdos_this_tick.saturating_add(1);
                    d.tpdo_seen = true;
                    d.state = Some(state);
                    d.position_actual_counts = t.position_actual_counts;
                    d.torque_actual_permille = t.torque_actual_permille;
                }
                Err(_) => self.counters.malformed += 1,
            },
            CanMessage::Heartbeat(_, hb) => {
                let d = &mut self.drives[j];
                d.last_heartbeat_ns = now_ns;
                // A heartbeat older than the drive's first TPDO may still say pre-operational
                // (sent before NMT Start arrived); after a TPDO, anything but Operational is a
                // lost drive (boot-up: it rebooted).
                if d.tpdo_seen && hb.state != NmtState::Operational {
                    let drive = d.id;
                    self.stop(StopReason::NmtStateChanged {
                        drive,
                        state: hb.state,
                    });
                }
            }
            CanMessage::Emcy(_, e) => {
                self.counters.emcy += 1;
                if e.is_error() {
                    self.emcy(j, &e);
                }
            }
            _ => {}
        }
    }

    fn emcy(&mut self, j: usize, e: &Emcy) {
        let drive = self.drives[j].id;
        self.stop(StopReason::Emcy {
            drive,
            error_code: e.error_code,
            error_register: e.error_register,
        });
    }

    fn account_tpdos(&mut self) {
        for d in &mut self.drives {
            match d.tpdos_this_tick {
                0 => {
                    d.missing_run = d.missing_run.saturating_add(1);
                    self.counters.tpdo_missing += 1;
                }
                n => {
                    d.missing_run = 0;
                    self.counters.tpdo_duplicate += u64::from(n - 1);
                }
            }
        }
    }

    fn check_faults(&mut self, now_ns: u64) {
        if self.phase > Phase::Running {
            return;
        }
        for j in 0..CELL_DRIVES {
            let d = self.drives[j];
            if now_ns.saturating_sub(d.last_heartbeat_ns) > self.cfg.heartbeat_timeout_ns {
                self.stop(StopReason::HeartbeatLost {
                    drive: d.id,
                    timeout_ms: self.cfg.heartbeat_timeout_ns / 1_000_000,
                });
            }
            if d.missing_run >= self.cfg.missed_tpdo_limit {
                self.stop(StopReason::TpdoMissing {
                    drive: d.id,
                    cycles: d.missing_run,
                });
            }
            if self.phase == Phase::Running {
                match d.state {
                    Some(Cia402State::OperationEnabled) => {}
                    Some(state) => {
                        self.stop(StopReason::LeftOperationEnabled { drive: d.id, state })
                    }
                    None => {}
                }
            }
        }
    }

    /// An overrun that skipped more than `rt.skipped-cycle-limit` deadlines at once stops the
    /// cell; shorter ones are counted (the runner's deadline misses) and the loop carries on.
    fn check_overrun(&mut self, deadline_misses: u64) {
        let skipped = deadline_misses.saturating_sub(self.misses_seen);
        self.misses_seen = deadline_misses;
        self.counters.skipped_max = self.counters.skipped_max.max(skipped);
        if skipped > self.cfg.skipped_cycle_limit && self.phase <= Phase::Running {
            self.stop(StopReason::Overrun {
                skipped,
                limit: self.cfg.skipped_cycle_limit,
            });
        }
    }

    /// Records the first stop reason, latches a fault, and starts the quick stop unless the
    /// drives are already being stopped.
    fn stop(&mut self, reason: StopReason) {
        if self.stop_reason.is_none() {
            self.stop_reason = Some(reason);
        }
        if reason.is_fault() {
            self.fault_latched = true;
        }
        if self.phase <= Phase::Running {
            self.enter(Phase::QuickStop);
        }
    }

    fn enter(&mut self, phase: Phase) {
        if phase > self.phase {
            self.phase = phase;
            self.phase_ticks = 0;
        }
    }

    fn enabling(&mut self) {
        let mut all_enabled = true;
        for d in &mut self.drives {
            d.controlword = match d.state {
                None => Cia402Command::DisableVoltage.controlword(),
                // Fault reset acts on the rising edge of bit 7: alternate 0x00 and 0x80.
                Some(Cia402State::Fault) => {
                    if d.controlword == Cia402Command::DisableVoltage.controlword() {
                        Cia402Command::FaultReset.controlword()
                    } else {
                        Cia402Command::DisableVoltage.controlword()
                    }
                }
                Some(s) => s
                    .command_to_enable()
                    .map_or(d.controlword & !CW_FAULT_RESET, Cia402Command::controlword),
            };
            if d.state == Some(Cia402State::OperationEnabled) {
                if !d.hold_frozen {
                    d.hold_counts = d.position_actual_counts;
                    d.hold_frozen = true;
                }
            } else {
                all_enabled = false;
                d.hold_frozen = false;
                d.hold_counts = d.position_actual_counts;
            }
            d.target_counts = d.hold_counts;
            d.torque_offset_permille = d.hold_torque_permille;
        }
        self.set_hold_setpoint();
        if all_enabled {
            self.enter(Phase::Running);
        } else if self.phase_ticks >= self.cfg.enable_timeout_ticks {
            let stuck = self
                .drives
                .iter()
                .find(|d| d.state != Some(Cia402State::OperationEnabled))
                .copied()
                .unwrap_or(self.drives[0]);
            self.stop(StopReason::EnableTimeout {
                drive: stuck.id,
                state: stuck.state,
            });
        }
    }

    fn running(&mut self, tick: u64) {
        self.running_ticks = self.running_ticks.saturating_add(1);
        self.check_torque_limit();
        let mut played = self.play(tick);
        if played.is_none_or(|p| p.boundary) && self.consider_offer(tick) {
            played = self.play(tick);
        }
        let Some(pt) = played else {
            self.t_cycle_s = 0.0;
            self.path_s = 0.0;
            for d in &mut self.drives {
                d.controlword = Cia402Command::EnableOperation.controlword();
                d.target_counts = d.hold_counts;
                d.torque_offset_permille = d.hold_torque_permille;
            }
            self.set_hold_setpoint();
            return;
        };
        self.t_cycle_s = pt.t_table_s;
        self.path_s = pt.path_s;
        let sp = pt.setpoint;
        let mut out = [(0i32, 0i16); CELL_DRIVES];
        let mut bad: Option<(usize, UnitConvertError)> = None;
        for (j, d) in self.drives.iter().enumerate() {
            let counts = d.units.rad_to_counts(sp.psi[j]);
            let permille = d.units.nm_to_permille(sp.tau_ff[j]);
            match (counts, permille) {
                (Ok(c), Ok(p)) => out[j] = (c, p),
                (Err(e), _) | (_, Err(e)) => {
                    if bad.is_none() {
                        bad = Some((j, e));
                    }
                }
            }
        }
        for d in &mut self.drives {
            d.controlword = Cia402Command::EnableOperation.controlword();
        }
        match bad {
            None => {
                for (d, (c, p)) in self.drives.iter_mut().zip(out) {
                    d.target_counts = c;
                    d.torque_offset_permille = p;
                }
                self.setpoint = sp;
            }
            Some((j, error)) => {
                // Keep every drive's last valid setpoint: a partial update would break the
                // coordinated pose.
                self.setpoint_held = true;
                self.counters.setpoint_faults += 1;
                let drive = self.drives[j].id;
                self.stop(StopReason::SetpointOutOfRange { drive, error });
            }
        }
    }

    /// Plays `tick` of the active table (docs/rt.md, "Playback along the path"): the position
    /// of the table's time, the feed-forward of the period's middle at the current rate.
    fn play(&mut self, tick: u64) -> Option<PlayTick> {
        let a = self.active.as_mut()?;
        Some(a.play.play(
            tick,
            a.offer.table(),
            self.cfg.period_s,
            &self.cfg.peak_torque_nm,
        ))
    }

    /// A drive whose torque actual sits at its peak for [`TORQUE_LIMIT_TICKS`] ticks while a
    /// table moves: the controlled stop on the path, if the table can be re-timed.
    fn check_torque_limit(&mut self) {
        let moving = self
            .active
            .as_ref()
            .is_some_and(|a| !a.play.mode().at_rest());
        let mut hit = None;
        for (j, d) in self.drives.iter_mut().enumerate() {
            let tau = d.units.permille_to_nm(d.torque_actual_permille);
            // In the drive's own unit, so that a drive reporting its peak rounded counts.
            let peak = d
                .units
                .nm_to_permille(self.cfg.peak_torque_nm[j])
                .map_or(i32::MAX, i32::from);
            let at_peak = i32::from(d.torque_actual_permille).abs() >= peak;
            if moving && d.tpdos_this_tick > 0 && at_peak {
                d.torque_limit_run = d.torque_limit_run.saturating_add(1);
            } else if d.tpdos_this_tick > 0 || !moving {
                d.torque_limit_run = 0;
            }
            if d.torque_limit_run >= TORQUE_LIMIT_TICKS && hit.is_none() {
                hit = Some((d.id, tau));
            }
        }
        if let Some((drive, torque_nm)) = hit {
            self.path_stop(PathStopReason::TorqueLimit { drive, torque_nm });
        }
    }

    /// Begins a controlled stop on the path. A table without path data cannot be re-timed:
    /// a fault's reaction is then the quick stop as before, an operator's stop is refused
    /// earlier ([`ControlOutcome::NoPathData`]).
    fn path_stop(&mut self, reason: PathStopReason) {
        let Some(a) = self.active.as_mut() else {
            return;
        };
        if a.play.mode().at_rest() || a.play.mode() == PlayMode::Stopping {
            return;
        }
        if a.offer.table().path().is_none() {
            // Without path data the loop cannot stop on the path. A torque at its limit or a
            // refused table were no faults before tables carried path data, and stay none
            // for v1 tables: they run on as before.
            return;
        }
        a.play.stop();
        self.counters.path_stops += 1;
        if self.path_stop_reason.is_none() || !reason.is_fault() {
            self.path_stop_reason = Some(reason);
        }
        if reason.is_fault() {
            self.path_stop_fault = true;
        }
    }

    /// The pose a table holds the robot at, while it does (stopped, at a motion's end).
    fn held_pose(&self) -> Option<[f64; CELL_DRIVES]> {
        let a = self.active.as_ref()?;
        a.play
            .mode()
            .at_rest()
            .then(|| a.offer.table().setpoint_at(a.play.table_time()).psi)
    }

    /// Takes the operator's newest command, if any, and reports its outcome.
    fn take_command(&mut self) {
        let Some((seq, cmd)) = self.control.poll() else {
            return;
        };
        self.counters.commands += 1;
        let outcome = self.command(cmd);
        self.control.report(seq, outcome);
    }

    fn command(&mut self, cmd: ControlCommand) -> ControlOutcome {
        if self.phase >= Phase::QuickStop {
            return ControlOutcome::Stopping;
        }
        if let ControlCommand::Override(k) = cmd
            && !(k.is_finite() && (OVERRIDE_MIN..=1.0).contains(&k))
        {
            return ControlOutcome::OverrideOutOfRange;
        }
        let running = self.phase == Phase::Running;
        let Some(a) = self.active.as_mut().filter(|_| running) else {
            return match cmd {
                ControlCommand::Override(k) => {
                    // Kept for the next table that can be re-timed.
                    self.override_k = k;
                    ControlOutcome::Accepted
                }
                _ => ControlOutcome::NotRunning,
            };
        };
        let table = a.offer.table();
        let has_path = table.path().is_some();
        match cmd {
            ControlCommand::Override(k) => {
                if !has_path && k != 1.0 {
                    return ControlOutcome::NoPathData;
                }
                self.override_k = k;
                if has_path {
                    a.play.set_override(k);
                }
                ControlOutcome::Accepted
            }
            ControlCommand::Stop => {
                if !has_path {
                    return ControlOutcome::NoPathData;
                }
                self.path_stop(PathStopReason::Requested);
                ControlOutcome::Accepted
            }
            ControlCommand::Resume => {
                if a.play.resume(has_path) {
                    self.path_stop_fault = false;
                    ControlOutcome::Accepted
                } else {
                    ControlOutcome::NotStopped
                }
            }
            ControlCommand::StopAtCycleEnd => {
                let rest = self.cfg.rest_speed_tolerance_rad_s;
                let at_rest = table.kind() == TableKind::Motion
                    || table.records().first().is_some_and(|r| {
                        first_outside(&r.psi_dot, &[0.0; CELL_DRIVES], rest).is_none()
                    });
                if !at_rest {
                    return ControlOutcome::NoRestAtCycleEnd;
                }
                if table.kind() == TableKind::Cycle {
                    a.play.stop_at_cycle_end();
                }
                ControlOutcome::Accepted
            }
        }
    }

    /// Switches to the offered table if it fits; whether it did.
    fn consider_offer(&mut self, tick: u64) -> bool {
        if !self.tables.has_offer() {
            return false;
        }
        if let Some(held) = self.held_pose() {
            // Held at rest by a table: the offer waits (every tick is a boundary here) until
            // the drives have caught up with the pose held, so the new table starts where the
            // robot is, not where it was told to be a period ago.
            let actual = self
                .drives
                .map(|d| d.units.counts_to_rad(d.position_actual_counts));
            if first_outside(&actual, &held, self.cfg.start_pose_tolerance_rad).is_some() {
                return false;
            }
        }
        let Some(offer) = self.tables.take() else {
            return false; // the previous table is still waiting to be collected: try next boundary
        };
        match self.check_switch(offer.table()) {
            Ok(()) => {
                let seq = offer.seq();
                // A table with path data plays at the override from its start (at rest there,
                // so the rate needs no ramp); one without plays on its schedule.
                let rate = if offer.table().path().is_some() {
                    self.override_k
                } else {
                    1.0
                };
                let old = self.active.replace(Active {
                    offer,
                    play: Playback::start(tick, rate),
                });
                if let Some(old) = old {
                    self.tables.give_back(old.offer);
                }
                self.tables.report(TableOutcome::Accepted { seq });
                self.counters.tables_switched += 1;
                self.last_refusal = None;
                self.t_cycle_s = 0.0;
                true
            }
            Err(reason) => {
                let seq = offer.seq();
                self.tables.give_back(offer);
                self.tables.report(TableOutcome::Refused { seq, reason });
                self.counters.tables_refused += 1;
                self.last_refusal = Some(reason);
                // Refused mid-run: the production the planner meant cannot go on; stop on the
                // path rather than run a cycle nobody asked for.
                self.path_stop(PathStopReason::TableRefused { reason });
                false
            }
        }
    }

    fn refuse_offer(&mut self, reason: SwitchRefusal) {
        if !self.tables.has_offer() {
            return;
        }
        if let Some(offer) = self.tables.take() {
            let seq = offer.seq();
            self.tables.give_back(offer);
            self.tables.report(TableOutcome::Refused { seq, reason });
            self.counters.tables_refused += 1;
            self.last_refusal = Some(reason);
        }
    }

    /// A switch needs both tables at rest at the boundary and the new start pose within the
    /// tolerance of the current pose: the current table's start (= its state at every cycle
    /// boundary) or, while holding, the drives' actual positions.
    fn check_switch(&self, new: &LookupTable) -> Result<(), SwitchRefusal> {
        let rest = self.cfg.rest_speed_tolerance_rad_s;
        let Some(first) = new.records().first() else {
            return Err(SwitchRefusal::NewNotAtRest { motor: 0 });
        };
        if let Some(j) = first_outside(&first.psi_dot, &[0.0; CELL_DRIVES], rest) {
            return Err(SwitchRefusal::NewNotAtRest { motor: j });
        }
        let pose: [f64; CELL_DRIVES] = match &self.active {
            None => self
                .drives
                .map(|d| d.units.counts_to_rad(d.position_actual_counts)),
            // Held at rest (stopped on the path, at a cycle's end, at a motion's end): the
            // pose held, from the table at its time now (the tick's setpoint is not made yet).
            Some(a) if a.play.mode().at_rest() => self
                .held_pose()
                .unwrap_or(a.offer.table().setpoint_at(0.0).psi),
            Some(a) => {
                let Some(c0) = a.offer.table().records().first() else {
                    return Err(SwitchRefusal::CurrentNotAtRest { motor: 0 });
                };
                if let Some(j) = first_outside(&c0.psi_dot, &[0.0; CELL_DRIVES], rest) {
                    return Err(SwitchRefusal::CurrentNotAtRest { motor: j });
                }
                c0.psi
            }
        };
        match first_outside(&first.psi, &pose, self.cfg.start_pose_tolerance_rad) {
            Some(j) => Err(SwitchRefusal::PoseMismatch { motor: j }),
            None => Ok(()),
        }
    }

    fn quick_stopping(&mut self) {
        for d in &mut self.drives {
            d.controlword = Cia402Command::QuickStop.controlword();
            d.torque_offset_permille = 0;
        }
        self.setpoint.psi_dot = [0.0; CELL_DRIVES];
        self.setpoint.tau_ff = [0.0; CELL_DRIVES];
        let limit = self.cfg.missed_tpdo_limit;
        let stopped = self.drives.iter().all(|d| {
            d.missing_run >= limit
                || !matches!(
                    d.state,
                    Some(Cia402State::OperationEnabled | Cia402State::FaultReactionActive)
                )
        });
        // The states seen in this tick answer the previous tick's controlword: judge only after
        // one quick stop went out.
        if (self.phase_ticks >= 1 && stopped)
            || self.phase_ticks >= self.cfg.quick_stop_timeout_ticks
        {
            self.enter(Phase::Disabling);
        }
    }

    fn disabling(&mut self) {
        for d in &mut self.drives {
            d.controlword = Cia402Command::DisableVoltage.controlword();
            d.torque_offset_permille = 0;
        }
        self.setpoint.psi_dot = [0.0; CELL_DRIVES];
        self.setpoint.tau_ff = [0.0; CELL_DRIVES];
        if self.phase == Phase::Done {
            return;
        }
        let limit = self.cfg.missed_tpdo_limit;
        let disabled = self.drives.iter().all(|d| {
            d.missing_run >= limit
                || matches!(
                    d.state,
                    Some(
                        Cia402State::SwitchOnDisabled
                            | Cia402State::NotReadyToSwitchOn
                            | Cia402State::Fault
                    )
                )
        });
        if (self.phase_ticks >= 1 && disabled) || self.phase_ticks >= self.cfg.disable_timeout_ticks
        {
            self.enter(Phase::Done);
        }
    }

    fn set_hold_setpoint(&mut self) {
        for (j, d) in self.drives.iter().enumerate() {
            self.setpoint.psi[j] = d.units.counts_to_rad(d.hold_counts);
            self.setpoint.tau_ff[j] = d.units.permille_to_nm(d.hold_torque_permille);
        }
        self.setpoint.psi_dot = [0.0; CELL_DRIVES];
    }

    fn encode(&mut self) {
        for (slot, d) in self.tx.iter_mut().zip(&self.drives) {
            *slot = Rpdo1 {
                controlword: d.controlword,
                target_position_counts: d.target_counts,
                torque_offset_permille: d.torque_offset_permille,
            }
            .encode(d.id.node);
        }
        // tx[CELL_DRIVES] is the SYNC, built once in `new`.
    }

    fn flags(&self) -> u32 {
        let all_enabled = self
            .drives
            .iter()
            .all(|d| d.state == Some(Cia402State::OperationEnabled));
        let mut flags = 0;
        let mut set = |cond: bool, bit: u32| {
            if cond {
                flags |= bit;
            }
        };
        set(
            self.active.is_some() && self.phase == Phase::Running,
            FLAG_TABLE_ACTIVE,
        );
        set(all_enabled, FLAG_OPERATION_ENABLED);
        set(self.phase >= Phase::QuickStop, FLAG_QUICK_STOP);
        set(self.fault_latched, FLAG_FAULT);
        set(self.phase == Phase::Enabling, FLAG_ENABLING);
        set(self.tables.has_offer(), FLAG_TABLE_PENDING);
        set(self.last_refusal.is_some(), FLAG_TABLE_REFUSED);
        set(self.setpoint_held, FLAG_SETPOINT_HELD);
        set(self.stop_reason.is_some(), FLAG_STOPPING);
        set(self.phase == Phase::Done, FLAG_DONE);
        set(self.path_stop_fault, FLAG_PATH_STOP_FAULT);
        flags
    }

    fn fill_telemetry(&mut self, input: &CycleInput<'_>) {
        let flags = self.flags();
        let s = &mut self.telemetry;
        s.flags = flags;
        s.tick = input.tick;
        match &self.active {
            Some(a) => {
                let h = a.offer.table().header();
                s.table_id = h.table_id;
                s.table_cycle = a.play.cycle();
                s.method = h.method.code();
                s.frequency_hz = h.frequency_hz;
                s.path_state = a.play.mode().code();
                s.table_kind = a.offer.table().kind().code();
                s.speed_rate = a.play.rate();
            }
            None => {
                s.table_id = 0;
                s.table_cycle = 0;
                s.method = 0;
                s.frequency_hz = 0.0;
                s.path_state = pmc_proto::telemetry::PATH_ON_SCHEDULE;
                s.table_kind = 0;
                s.speed_rate = 0.0;
            }
        }
        s.speed_override = self.override_k;
        s.path_s = self.path_s;
        s.t_cycle_s = self.t_cycle_s;
        s.psi_set_rad = self.setpoint.psi;
        s.psi_dot_set_rad_s = self.setpoint.psi_dot;
        s.tau_ff_nm = self.setpoint.tau_ff;
        for (j, d) in self.drives.iter().enumerate() {
            s.psi_actual_rad[j] = d.units.counts_to_rad(d.position_actual_counts);
            s.tau_actual_nm[j] = d.units.permille_to_nm(d.torque_actual_permille);
            s.margin_nm[j] = self.cfg.peak_torque_nm[j] - s.tau_actual_nm[j].abs();
            s.drive_state[j] = drive_state_code(d.state);
            s.tpdo_missing[j] = d.missing_run.min(u16::from(u8::MAX)) as u8;
        }
        s.deadline_misses = input.deadline_misses;
        s.wake_latency_ns = input.wake_latency_ns;
        let c = &self.counters;
        s.bad_frames = c.malformed + c.unexpected + c.tpdo_duplicate;
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // motor-indexed arrays side by side read best by index
mod tests {
    use super::*;
    use crate::can::{CanFrame, Heartbeat, Tpdo1};
    use crate::rt::control::{ControlSender, control_mailbox};
    use crate::rt::handoff::{TableSender, table_mailbox};
    use crate::rt::playback::{RATE_DDOT_MAX, RATE_DOT_MAX};
    use crate::rt::testkit::cell;
    use crate::table::{TableHeader, TableMethod, TableRecord};
    use core::f64::consts::TAU;
    use pmc_proto::table::PathRecord;

    const START: [f64; 4] = [1.0, -2.0, 200.0, 3.0];
    const SW_OE: u16 = 0x0237;

    /// One cycle of `n` samples `h` apart: at rest at t = 0 (`1 - cos`), or moving there
    /// (`sin`), with a torque that is never zero.
    fn wave(
        id: u64,
        start: [f64; 4],
        amp_rad: f64,
        moving_at_start: bool,
        n: usize,
    ) -> LookupTable {
        let h = 0.002;
        let cycle = n as f64 * h;
        let w = TAU / cycle;
        let records = (0..n)
            .map(|k| {
                let t = k as f64 * h;
                let mut r = TableRecord {
                    t_s: t,
                    psi: [0.0; 4],
                    psi_dot: [0.0; 4],
                    tau_ff: [0.0; 4],
                };
                for j in 0..4 {
                    let a = amp_rad * (j as f64 + 1.0);
                    if moving_at_start {
                        r.psi[j] = start[j] + a * (w * t).sin();
                        r.psi_dot[j] = a * w * (w * t).cos();
                    } else {
                        r.psi[j] = start[j] + a * (1.0 - (w * t).cos());
                        r.psi_dot[j] = a * w * (w * t).sin();
                    }
                    r.tau_ff[j] = 0.5 + 0.3 * (w * t).sin() * (j as f64 + 1.0) / 4.0;
                }
                r
            })
            .collect();
        let header = TableHeader {
            method: TableMethod::Heuristic,
            model_hash: 1,
            frequency_hz: 1.0 / cycle,
            cycle_time_s: cycle,
            sample_period_s: h,
            table_id: id,
        };
        LookupTable::new(header, records).unwrap()
    }

    /// [`wave`] with path data and of `kind`: the path parameter is the table's time (`s = t`,
    /// `s_dot = 1`, `s_ddot = 0`), so `b = tau_ff - c`; `a` and `c` are made up per motor, so
    /// that the rate's change costs torque (`r_dot a s_dot`). A motion is the first half of the
    /// wave (`1 - cos`: from rest to rest), `n + 1` samples with the last at `T`.
    fn wave_v2(id: u64, start: [f64; 4], amp_rad: f64, n: usize, kind: TableKind) -> LookupTable {
        let v1 = wave(id, start, amp_rad, false, n);
        let h = v1.header().sample_period_s;
        let mut header = *v1.header();
        let mut records = v1.records().to_vec();
        if kind == TableKind::Motion {
            // Half a wave at half the frequency: rest at both ends.
            let cycle = n as f64 * h;
            let w = TAU / (2.0 * cycle);
            records = (0..=n)
                .map(|k| {
                    let t = k as f64 * h;
                    let mut r = records[0];
                    r.t_s = t;
                    for j in 0..4 {
                        let a = amp_rad * (j as f64 + 1.0);
                        r.psi[j] = start[j] + a * (1.0 - (w * t).cos());
                        r.psi_dot[j] = a * w * (w * t).sin();
                        r.tau_ff[j] = 0.5 + 0.1 * (w * t).sin();
                    }
                    r
                })
                .collect();
            header.cycle_time_s = cycle;
            header.frequency_hz = 1.0 / cycle;
        }
        let last = records.len() - 1;
        let path = records
            .iter()
            .enumerate()
            .map(|(k, r)| {
                let at_rest = kind == TableKind::Motion && (k == 0 || k == last);
                let c = [0.4, 0.3, -0.2, 0.1];
                PathRecord {
                    s: r.t_s,
                    s_dot: if at_rest { 0.0 } else { 1.0 },
                    s_ddot: 0.0,
                    dpsi_ds: r.psi_dot,
                    a: [0.05, 0.1, 0.15, 0.2],
                    b: core::array::from_fn(|j| r.tau_ff[j] - c[j]),
                    c,
                }
            })
            .collect();
        LookupTable::with_path(header, kind, records, path).unwrap()
    }

    struct Rig {
        st: CycleState,
        tx: TableSender,
        ctl: ControlSender,
        cfg: CycleConfig,
        /// Torque actual every drive reports (per mille).
        torque_permille: [i16; 4],
        /// What the drives report: statusword and position per drive.
        status: [u16; 4],
        counts: [i32; 4],
        /// Drives whose TPDO is left out of the next ticks.
        drop_tpdo: [bool; 4],
        tick: u64,
    }

    impl Rig {
        fn new() -> Self {
            let cfg = CycleConfig::from_cell(&cell());
            let counts = core::array::from_fn(|j| cfg.units[j].rad_to_counts(START[j]).unwrap());
            let (tx, rx) = table_mailbox();
            let (ctl, control) = control_mailbox();
            let mut st = CycleState::new(cfg, counts, rx, 0);
            st.set_control(control);
            Self {
                st,
                tx,
                ctl,
                cfg,
                torque_permille: [100; 4],
                status: [SW_OE; 4],
                counts,
                drop_tpdo: [false; 4],
                tick: 0,
            }
        }

        fn feed(&self) -> Vec<CanFrame> {
            let mut f = Vec::new();
            for j in 0..4 {
                if !self.drop_tpdo[j] {
                    let t = Tpdo1 {
                        statusword: self.status[j],
                        position_actual_counts: self.counts[j],
                        torque_actual_permille: self.torque_permille[j],
                    };
                    f.push(t.encode(self.cfg.node_ids[j]));
                }
                let hb = Heartbeat {
                    state: NmtState::Operational,
                };
                f.push(hb.encode(self.cfg.node_ids[j]));
            }
            f
        }

        fn step_with(&mut self, received: &[CanFrame], stop: Option<StopReason>) -> [CanFrame; 5] {
            let input = CycleInput {
                tick: self.tick,
                now_ns: self.tick * self.cfg.period_ns,
                received,
                stop,
                wake_latency_ns: 0,
                deadline_misses: 0,
            };
            let out = *self.st.step(&input);
            self.tick += 1;
            // Drives that follow perfectly: the next TPDO reports the target just sent.
            for j in 0..4 {
                if let Ok(CanMessage::Rpdo1(_, r)) = decode_frame(&out[j]) {
                    if self.status[j] == SW_OE {
                        self.counts[j] = r.target_position_counts;
                    }
                }
            }
            out
        }

        fn step(&mut self) -> [CanFrame; 5] {
            let f = self.feed();
            self.step_with(&f, None)
        }
    }

    fn rpdo(f: &CanFrame) -> Rpdo1 {
        match decode_frame(f) {
            Ok(CanMessage::Rpdo1(_, r)) => r,
            other => panic!("not an RPDO1: {f:?} {other:?}"),
        }
    }

    #[test]
    fn frames_are_the_tables_values_in_counts_and_per_mille_rpdos_then_sync() {
        let mut rig = Rig::new();
        let table = wave(11, START, 0.5, false, 50);
        rig.tx.offer(TableOffer::new(table.clone())).unwrap();
        for k in 0..160u64 {
            let out = rig.step();
            // Order: RPDO1 of nodes 1..4 (node-ids order), then SYNC with no data.
            let ids: Vec<u16> = out.iter().map(CanFrame::id).collect();
            assert_eq!(ids, [0x201, 0x202, 0x203, 0x204, 0x080], "tick {k}");
            assert!(out[4].is_empty());
            let t = k as f64 * rig.cfg.period_s;
            let sp = table.command_at(t, rig.cfg.period_s);
            // The position of the tick, the feed-forward of the middle of its period.
            assert_eq!(sp.psi, table.setpoint_at(t).psi);
            assert_eq!(
                sp.tau_ff,
                table.setpoint_at(t + rig.cfg.period_s / 2.0).tau_ff
            );
            for j in 0..4 {
                let r = rpdo(&out[j]);
                let u = rig.cfg.units[j];
                assert_eq!(r.controlword, 0x0F, "tick {k} motor {j}");
                assert_eq!(
                    r.target_position_counts,
                    u.rad_to_counts(sp.psi[j]).unwrap()
                );
                assert_eq!(
                    r.torque_offset_permille,
                    u.nm_to_permille(sp.tau_ff[j]).unwrap()
                );
            }
            let s = rig.st.telemetry();
            assert_eq!((s.tick, s.table_id, s.table_cycle), (k, 11, k / 50));
            assert_eq!(s.psi_set_rad, sp.psi);
            assert_eq!(s.tau_ff_nm, sp.tau_ff);
            assert_eq!(s.flags & FLAG_TABLE_ACTIVE, FLAG_TABLE_ACTIVE);
            assert_eq!(s.drive_state, [5; 4]);
        }
        // Spot check of the conversion itself: 1.0 rad at 131072 counts/rev.
        assert_eq!(rig.cfg.units[0].rad_to_counts(START[0]), Ok(20_861));
        assert_eq!(rig.st.counters().tables_switched, 1);
        assert_eq!(rig.tx.outcome(), Some(TableOutcome::Accepted { seq: 1 }));
    }

    #[test]
    fn hold_sends_the_actual_position_and_zero_torque_until_a_table_comes() {
        let mut rig = Rig::new();
        let seed = rig.counts;
        // Before any TPDO the drives' state is unknown: disable voltage, hold the seed.
        let out = *rig.st.frames();
        for j in 0..4 {
            let r = rpdo(&out[j]);
            assert_eq!((r.controlword, r.target_position_counts), (0x00, seed[j]));
        }
        rig.counts[1] += 7; // the drive is a little away from the seed when enabled
        for _ in 0..5 {
            let out = rig.step();
            for j in 0..4 {
                let r = rpdo(&out[j]);
                assert_eq!(r.controlword, 0x0F);
                assert_eq!(r.target_position_counts, rig.counts[j]);
                assert_eq!(r.torque_offset_permille, 0);
            }
        }
        assert_eq!(rig.st.phase(), Phase::Running);
        assert_eq!(rig.st.hold_counts()[1], seed[1] + 7);
        assert_eq!(rig.st.telemetry().table_id, 0);
        assert_eq!(rig.st.telemetry().flags & FLAG_TABLE_ACTIVE, 0);
    }

    /// The hold torque goes out while enabling and while holding with no table, in per mille;
    /// a table's feed-forward replaces it; a torque no drive can take changes nothing.
    #[test]
    fn the_hold_torque_is_sent_while_enabling_and_holding() {
        let mut rig = Rig::new();
        let hold = [0.039, 0.047, -0.041, -0.043];
        rig.st.set_hold_torque(hold).unwrap();
        let expect: [i16; 4] =
            core::array::from_fn(|j| rig.cfg.units[j].nm_to_permille(hold[j]).unwrap());
        rig.status = [0x0250; 4]; // Switch On Disabled
        let out = rig.step();
        for j in 0..4 {
            assert_eq!(
                rpdo(&out[j]).torque_offset_permille,
                expect[j],
                "enabling, motor {j}"
            );
        }
        rig.status = [SW_OE; 4];
        for _ in 0..3 {
            let out = rig.step();
            for j in 0..4 {
                assert_eq!(
                    rpdo(&out[j]).torque_offset_permille,
                    expect[j],
                    "holding, motor {j}"
                );
            }
        }
        assert_eq!(rig.st.phase(), Phase::Running);
        assert!((rig.st.telemetry().tau_ff_nm[1] - 0.047).abs() < 1e-3);
        let err = rig.st.set_hold_torque([0.0, 1e6, 0.0, 0.0]).unwrap_err();
        assert_eq!(err.0.motor, 1);
        let out = rig.step();
        assert_eq!(rpdo(&out[1]).torque_offset_permille, expect[1], "unchanged");
    }

    #[test]
    fn enabling_follows_the_statusword_one_step_per_state() {
        let mut rig = Rig::new();
        let cw = |rig: &mut Rig, sw: u16| {
            rig.status = [sw; 4];
            rpdo(&rig.step()[0]).controlword
        };
        assert_eq!(cw(&mut rig, 0x0250), 0x06); // Switch On Disabled -> shutdown
        assert_eq!(cw(&mut rig, 0x0231), 0x07); // Ready To Switch On -> switch on
        assert_eq!(cw(&mut rig, 0x0233), 0x0F); // Switched On -> enable operation
        // Fault: 0x00 then the rising edge 0x80, alternating until the drive leaves Fault.
        assert_eq!(cw(&mut rig, 0x0208), 0x00);
        assert_eq!(cw(&mut rig, 0x0208), 0x80);
        assert_eq!(cw(&mut rig, 0x0208), 0x00);
        assert_eq!(cw(&mut rig, 0x0207), 0x00); // Quick Stop Active -> disable voltage
        assert_eq!(rig.st.phase(), Phase::Enabling);
        assert_eq!(rig.st.telemetry().flags & FLAG_ENABLING, FLAG_ENABLING);
        assert_eq!(cw(&mut rig, SW_OE), 0x0F);
        assert_eq!(rig.st.phase(), Phase::Running);
    }

    #[test]
    fn enable_timeout_names_the_drive_and_its_state() {
        let mut rig = Rig::new();
        rig.status = [SW_OE, SW_OE, 0x0231, SW_OE];
        for _ in 0..=rig.cfg.enable_timeout_ticks {
            rig.step();
        }
        let reason = rig.st.stop_reason().unwrap();
        assert_eq!(
            reason.to_string(),
            "drive psi_2L (node 3) did not reach Operation Enabled within 2000 ms: stuck in \
             ReadyToSwitchOn"
        );
        assert_eq!(rig.st.phase(), Phase::QuickStop);
    }

    #[test]
    fn missing_and_duplicate_tpdos_are_counted_and_the_limit_stops_the_cell() {
        let mut rig = Rig::new();
        rig.step(); // no SYNC before the first tick: nothing is missing yet
        assert_eq!(rig.st.counters().tpdo_missing, 0);
        rig.drop_tpdo[2] = true;
        rig.step();
        rig.step();
        assert_eq!(rig.st.counters().tpdo_missing, 2);
        assert_eq!(rig.st.telemetry().tpdo_missing, [0, 0, 2, 0]);
        assert_eq!(rig.st.phase(), Phase::Running, "2 < missed-tpdo-limit 3");
        // A TPDO comes back, twice: the run resets, the second is a duplicate.
        rig.drop_tpdo[2] = false;
        let mut f = rig.feed();
        f.push(f[4]); // drive 3's TPDO again
        rig.step_with(&f, None);
        assert_eq!(rig.st.counters().tpdo_duplicate, 1);
        assert_eq!(rig.st.telemetry().tpdo_missing, [0; 4]);
        assert_eq!(rig.st.telemetry().bad_frames, 1);
        rig.drop_tpdo[0] = true;
        for _ in 0..3 {
            rig.step();
        }
        assert_eq!(
            rig.st.stop_reason(),
            Some(StopReason::TpdoMissing {
                drive: DriveId {
                    motor: 0,
                    node: rig.cfg.node_ids[0]
                },
                cycles: 3
            })
        );
        let out = rig.step();
        assert!(out[..4].iter().all(|f| rpdo(f).controlword == 0x02));
        assert_eq!(rig.st.telemetry().flags & FLAG_FAULT, FLAG_FAULT);
    }

    #[test]
    fn malformed_and_foreign_frames_are_counted_and_change_nothing() {
        let mut rig = Rig::new();
        rig.step();
        let before = rig.step();
        let mut f = rig.feed();
        f.push(CanFrame::new(0x181, &[0x37, 0x02, 0, 0, 0, 0, 0]).unwrap()); // 7 bytes
        f.push(CanFrame::new(0x185, &[0x37, 0x02, 0, 0, 0, 0, 0, 0]).unwrap()); // node 5
        f.push(CanFrame::new(0x181, &[0x01, 0x00, 0, 0, 0, 0, 0, 0]).unwrap()); // bad state
        f.push(CanFrame::new(0x321, &[1]).unwrap()); // RPDO2: not ours
        // The master's own heartbeat (node 127, the executor's heartbeat thread): not a drive's
        // and not unexpected; another node's heartbeat is.
        f.push(CanFrame::new(0x77F, &[0x05]).unwrap());
        f.push(CanFrame::new(0x77E, &[0x05]).unwrap());
        let out = rig.step_with(&f, None);
        assert_eq!(&out[..4], &before[..4]);
        let c = rig.st.counters();
        assert_eq!((c.malformed, c.unexpected), (3, 2));
        assert_eq!(rig.st.phase(), Phase::Running);
    }

    #[test]
    fn switches_only_at_a_cycle_boundary_and_only_at_rest_at_the_same_pose() {
        let mut rig = Rig::new();
        rig.tx
            .offer(TableOffer::new(wave(1, START, 0.5, false, 50)))
            .unwrap();
        rig.step(); // tick 0: table 1 starts
        assert_eq!(rig.st.telemetry().table_id, 1);
        // Offer table 2 (same start pose, at rest) mid-cycle: it waits for tick 50.
        for _ in 1..10 {
            rig.step();
        }
        rig.tx
            .offer(TableOffer::new(wave(2, START, 0.2, false, 40)))
            .unwrap();
        for k in 10..50 {
            rig.step();
            assert_eq!(rig.st.telemetry().table_id, 1, "tick {k}");
            assert_eq!(
                rig.st.telemetry().flags & FLAG_TABLE_PENDING,
                FLAG_TABLE_PENDING
            );
        }
        rig.step(); // tick 50: boundary
        assert_eq!(rig.st.telemetry().table_id, 2);
        assert_eq!(rig.st.telemetry().t_cycle_s, 0.0);
        assert_eq!(rig.tx.outcome(), Some(TableOutcome::Accepted { seq: 2 }));
        assert_eq!(rig.tx.take_returned().unwrap().table().header().table_id, 1);
        // Table 3 starts elsewhere: refused at the next boundary (tick 90), table 2 stays.
        let mut off = START;
        off[3] += 0.5;
        rig.tx
            .offer(TableOffer::new(wave(3, off, 0.2, false, 40)))
            .unwrap();
        for _ in 51..=90 {
            rig.step();
        }
        assert_eq!(rig.st.telemetry().table_id, 2);
        assert_eq!(
            rig.tx.outcome(),
            Some(TableOutcome::Refused {
                seq: 3,
                reason: SwitchRefusal::PoseMismatch { motor: 3 }
            })
        );
        assert_eq!(
            rig.st.telemetry().flags & FLAG_TABLE_REFUSED,
            FLAG_TABLE_REFUSED
        );
        assert_eq!(rig.tx.take_returned().unwrap().seq(), 3);
        // Table 4 moves at its start: refused (not at rest) at tick 130.
        rig.tx
            .offer(TableOffer::new(wave(4, START, 0.2, true, 40)))
            .unwrap();
        for _ in 91..=130 {
            rig.step();
        }
        assert_eq!(
            rig.tx.outcome(),
            Some(TableOutcome::Refused {
                seq: 4,
                reason: SwitchRefusal::NewNotAtRest { motor: 0 }
            })
        );
        assert_eq!(rig.st.telemetry().table_id, 2);
        assert_eq!(rig.st.counters().tables_refused, 2);
    }

    #[test]
    fn no_switch_while_enabling_and_refusal_while_stopping() {
        let mut rig = Rig::new();
        rig.status = [0x0250; 4];
        rig.tx
            .offer(TableOffer::new(wave(1, START, 0.5, false, 50)))
            .unwrap();
        for _ in 0..5 {
            rig.step();
        }
        assert!(
            rig.tx.is_pending(),
            "a table never starts before Operation Enabled"
        );
        rig.step_with(&rig.feed(), Some(StopReason::Requested));
        assert_eq!(
            rig.tx.outcome(),
            Some(TableOutcome::Refused {
                seq: 1,
                reason: SwitchRefusal::Stopping
            })
        );
    }

    #[test]
    fn a_setpoint_outside_the_counts_range_holds_the_last_valid_one_and_stops() {
        let mut rig = Rig::new();
        // At sample 5 motor 1 jumps beyond +-16384 revolutions of INTEGER32 counts.
        let mut t = wave(9, START, 0.5, false, 50);
        let mut records = t.records().to_vec();
        records[5].psi[1] = 2.0e5;
        t = LookupTable::new(*t.header(), records).unwrap();
        rig.tx.offer(TableOffer::new(t)).unwrap();
        let mut last = None;
        for _ in 0..5 {
            last = Some(rig.step());
        }
        let last = last.unwrap();
        let out = rig.step(); // tick 5
        for j in 0..4 {
            let (a, b) = (rpdo(&last[j]), rpdo(&out[j]));
            assert_eq!(
                b.target_position_counts, a.target_position_counts,
                "motor {j} held"
            );
            assert_eq!(b.controlword, 0x02, "quick stop");
        }
        assert!(matches!(
            rig.st.stop_reason(),
            Some(StopReason::SetpointOutOfRange {
                drive: DriveId { motor: 1, .. },
                ..
            })
        ));
        let s = rig.st.telemetry();
        assert_eq!(
            s.flags & (FLAG_SETPOINT_HELD | FLAG_FAULT),
            FLAG_SETPOINT_HELD | FLAG_FAULT
        );
    }

    #[test]
    fn faults_quick_stop_all_drives() {
        // Heartbeat lost.
        let mut rig = Rig::new();
        rig.step();
        let tpdos_only: Vec<CanFrame> = rig.feed().into_iter().filter(|f| f.id() < 0x700).collect();
        let ticks = rig.cfg.heartbeat_timeout_ns / rig.cfg.period_ns + 1;
        for _ in 0..ticks {
            rig.step_with(&tpdos_only, None);
        }
        assert!(matches!(
            rig.st.stop_reason(),
            Some(StopReason::HeartbeatLost {
                timeout_ms: 250,
                ..
            })
        ));
        // EMCY: the reset code 0x0000 is logged, any other stops.
        let mut rig = Rig::new();
        rig.step();
        let mut f = rig.feed();
        f.push(
            Emcy {
                error_code: 0,
                error_register: 0,
                vendor: [0; 5],
            }
            .encode(rig.cfg.node_ids[1]),
        );
        rig.step_with(&f, None);
        assert_eq!(rig.st.stop_reason(), None);
        let mut f = rig.feed();
        f.push(
            Emcy {
                error_code: 0x2310,
                error_register: 3,
                vendor: [0; 5],
            }
            .encode(rig.cfg.node_ids[1]),
        );
        let out = rig.step_with(&f, None);
        assert!(out[..4].iter().all(|f| rpdo(f).controlword == 0x02));
        assert_eq!(
            rig.st.stop_reason().unwrap().to_string(),
            "drive psi_1R (node 2): EMCY error code 0x2310, error register 0x03"
        );
        // A drive leaving Operation Enabled.
        let mut rig = Rig::new();
        rig.step();
        rig.status[3] = 0x0208;
        rig.step();
        assert!(matches!(
            rig.st.stop_reason(),
            Some(StopReason::LeftOperationEnabled {
                state: Cia402State::Fault,
                ..
            })
        ));
        // A boot-up heartbeat: the drive rebooted.
        let mut rig = Rig::new();
        rig.step();
        let mut f = rig.feed();
        f.push(
            Heartbeat {
                state: NmtState::BootUp,
            }
            .encode(rig.cfg.node_ids[0]),
        );
        rig.step_with(&f, None);
        assert!(matches!(
            rig.st.stop_reason(),
            Some(StopReason::NmtStateChanged {
                state: NmtState::BootUp,
                ..
            })
        ));
    }

    #[test]
    fn orderly_stop_quick_stop_then_disable_then_done() {
        let mut rig = Rig::new();
        rig.step();
        let out = rig.step_with(&rig.feed(), Some(StopReason::CyclesDone { cycles: 1 }));
        assert!(out[..4].iter().all(|f| rpdo(f).controlword == 0x02));
        assert_eq!(rig.st.phase(), Phase::QuickStop);
        // The drives still say Operation Enabled: keep the quick stop.
        let out = rig.step();
        assert!(out[..4].iter().all(|f| rpdo(f).controlword == 0x02));
        rig.status = [0x0217; 4]; // Quick Stop Active
        let out = rig.step();
        assert!(out[..4].iter().all(|f| rpdo(f).controlword == 0x00));
        assert_eq!(rig.st.phase(), Phase::Disabling);
        rig.status = [0x0250; 4]; // Switch On Disabled
        rig.step();
        assert_eq!(rig.st.phase(), Phase::Done);
        assert_eq!(rig.st.telemetry().flags & FLAG_DONE, FLAG_DONE);
        assert_eq!(
            rig.st.telemetry().flags & FLAG_FAULT,
            0,
            "a requested stop is no fault"
        );
    }

    /// Sends `cmd` and steps once; the outcome the loop reported.
    fn command(rig: &mut Rig, cmd: ControlCommand) -> Option<ControlOutcome> {
        let seq = rig.ctl.send(cmd);
        rig.step();
        rig.ctl.outcome(seq)
    }

    fn tel(rig: &Rig) -> TelemetrySample {
        *rig.st.telemetry()
    }

    #[test]
    fn override_half_plays_the_table_at_half_speed_with_the_path_dynamics_torque() {
        let mut rig = Rig::new();
        let table = wave_v2(7, START, 0.5, 100, TableKind::Cycle);
        rig.tx.offer(TableOffer::new(table.clone())).unwrap();
        rig.step();
        assert_eq!(tel(&rig).table_id, 7);
        assert_eq!(
            command(&mut rig, ControlCommand::Override(0.5)),
            Some(ControlOutcome::Accepted)
        );
        // The ramp: rate falls monotonically, its change bounded, to 0.5.
        let h = rig.cfg.period_s;
        let mut last = tel(&rig).speed_rate;
        let mut ticks = 0;
        while tel(&rig).path_state != pmc_proto::telemetry::PATH_ON_SCHEDULE {
            rig.step();
            let r = tel(&rig).speed_rate;
            assert!(r <= last + 1e-15 && last - r <= RATE_DOT_MAX * h + 1e-12);
            last = r;
            ticks += 1;
            assert!(ticks < 1000, "the ramp never ends");
        }
        assert_eq!(tel(&rig).speed_rate, 0.5);
        assert_eq!(tel(&rig).speed_override, 0.5);
        // Steady at 0.5: the table's time advances h / 2 a tick; speed halves, and the torque
        // is the path dynamics' at s_dot = s_T_dot / 2: r^2 (tau_T - c) + c.
        let t0 = tel(&rig).t_cycle_s;
        for k in 1..=40 {
            let out = rig.step();
            let s = tel(&rig);
            let t = t0 + k as f64 * h * 0.5;
            let t = t - (t / table.header().cycle_time_s).floor() * table.header().cycle_time_s;
            assert!(
                (s.t_cycle_s - t).abs() < 1e-9,
                "tick {k}: {} vs {t}",
                s.t_cycle_s
            );
            let sp = table.setpoint_at(s.t_cycle_s);
            let mid = s.t_cycle_s + 0.25 * h;
            let tau_t = table.setpoint_at(mid).tau_ff;
            let p = table.path_terms_at(mid).unwrap();
            for j in 0..4 {
                assert!((s.psi_set_rad[j] - sp.psi[j]).abs() < 1e-12);
                assert!((s.psi_dot_set_rad_s[j] - 0.5 * sp.psi_dot[j]).abs() < 1e-12);
                let want = 0.25 * (tau_t[j] - p.c[j]) + p.c[j];
                assert!(
                    (s.tau_ff_nm[j] - want).abs() < 1e-12,
                    "{} {want}",
                    s.tau_ff_nm[j]
                );
                let permille = rig.cfg.units[j].nm_to_permille(want).unwrap();
                assert_eq!(rpdo(&out[j]).torque_offset_permille, permille);
            }
        }
        // Back to 1: exactly the table again once the ramp ends.
        assert_eq!(
            command(&mut rig, ControlCommand::Override(1.0)),
            Some(ControlOutcome::Accepted)
        );
        while tel(&rig).path_state != pmc_proto::telemetry::PATH_ON_SCHEDULE {
            rig.step();
        }
        rig.step();
        let s = tel(&rig);
        let sp = table.command_at(s.t_cycle_s, h);
        assert_eq!(s.speed_rate, 1.0);
        assert_eq!(s.psi_set_rad, sp.psi);
        assert_eq!(s.tau_ff_nm, sp.tau_ff);
    }

    #[test]
    fn a_stop_on_the_path_decelerates_holds_on_the_path_with_the_static_torque_and_resumes() {
        let mut rig = Rig::new();
        let table = wave_v2(8, START, 0.5, 200, TableKind::Cycle);
        rig.tx.offer(TableOffer::new(table.clone())).unwrap();
        for _ in 0..60 {
            rig.step();
        }
        let h = rig.cfg.period_s;
        let max_step = (0..4)
            .map(|j| {
                table
                    .records()
                    .iter()
                    .map(|r| r.psi_dot[j].abs())
                    .fold(0.0, f64::max)
                    * h
            })
            .fold(0.0, f64::max);
        assert_eq!(
            command(&mut rig, ControlCommand::Stop),
            Some(ControlOutcome::Accepted)
        );
        assert_eq!(rig.st.path_stop_reason(), Some(PathStopReason::Requested));
        let mut prev = tel(&rig);
        let mut rate_dot_prev = 0.0;
        let mut stop_ticks = 0;
        while tel(&rig).path_state != pmc_proto::telemetry::PATH_STOPPED {
            rig.step();
            let s = tel(&rig);
            // On the path: the table's own position at the table's time.
            let sp = table.setpoint_at(s.t_cycle_s);
            for j in 0..4 {
                assert!((s.psi_set_rad[j] - sp.psi[j]).abs() < 1e-12);
                assert!((s.psi_set_rad[j] - prev.psi_set_rad[j]).abs() <= max_step + 1e-12);
                assert!(s.tau_ff_nm[j].abs() <= rig.cfg.peak_torque_nm[j]);
            }
            let rate_dot = (s.speed_rate - prev.speed_rate) / h;
            assert!(rate_dot <= 1e-12, "the rate never rises while stopping");
            assert!(rate_dot >= -RATE_DOT_MAX - 1e-9);
            assert!((rate_dot - rate_dot_prev).abs() <= RATE_DDOT_MAX * h + 1e-9);
            rate_dot_prev = rate_dot;
            prev = s;
            stop_ticks += 1;
            assert!(stop_ticks < 1000);
        }
        // Bounded by the ramp limits: 1 / RATE_DOT_MAX + RATE_DOT_MAX / RATE_DDOT_MAX.
        let bound = 1.0 / RATE_DOT_MAX + RATE_DOT_MAX / RATE_DDOT_MAX;
        assert!(
            stop_ticks as f64 * h <= bound + 2.0 * h,
            "{stop_ticks} ticks"
        );
        assert!(
            stop_ticks as f64 * h >= 1.0 / RATE_DOT_MAX,
            "{stop_ticks} ticks"
        );
        // Held: the pose stays, speed 0, the feed-forward is the static torque c there.
        let held = tel(&rig);
        for _ in 0..20 {
            rig.step();
            let s = tel(&rig);
            assert_eq!(s.psi_set_rad, held.psi_set_rad);
            assert_eq!(s.psi_dot_set_rad_s, [0.0; 4]);
            let c = table.path_terms_at(s.t_cycle_s).unwrap().c;
            for j in 0..4 {
                assert!((s.tau_ff_nm[j] - c[j]).abs() < 1e-12);
            }
            assert_eq!(s.speed_rate, 0.0);
        }
        assert_eq!(
            command(&mut rig, ControlCommand::Stop),
            Some(ControlOutcome::Accepted),
            "stop while stopped is no error"
        );
        assert_eq!(
            command(&mut rig, ControlCommand::Resume),
            Some(ControlOutcome::Accepted)
        );
        let mut ticks = 0;
        while tel(&rig).path_state != pmc_proto::telemetry::PATH_ON_SCHEDULE {
            rig.step();
            let s = tel(&rig);
            let sp = table.setpoint_at(s.t_cycle_s);
            for j in 0..4 {
                assert!((s.psi_set_rad[j] - sp.psi[j]).abs() < 1e-12);
            }
            ticks += 1;
            assert!(ticks < 1000);
        }
        assert_eq!(tel(&rig).speed_rate, 1.0);
        assert_eq!(
            command(&mut rig, ControlCommand::Resume),
            Some(ControlOutcome::NotStopped)
        );
        assert_eq!(rig.st.counters().path_stops, 1);
        assert_eq!(tel(&rig).flags & FLAG_PATH_STOP_FAULT, 0);
    }

    #[test]
    fn stop_at_cycle_end_holds_at_the_start_and_a_motion_from_there_switches_in_and_holds_at_its_end()
     {
        let mut rig = Rig::new();
        let table = wave_v2(9, START, 0.5, 50, TableKind::Cycle);
        rig.tx.offer(TableOffer::new(table)).unwrap();
        for _ in 0..10 {
            rig.step();
        }
        assert_eq!(
            command(&mut rig, ControlCommand::StopAtCycleEnd),
            Some(ControlOutcome::Accepted)
        );
        for _ in 11..50 {
            rig.step();
            assert_eq!(
                tel(&rig).path_state,
                pmc_proto::telemetry::PATH_STOP_AT_CYCLE_END
            );
        }
        rig.step(); // tick 50: the boundary
        let s = tel(&rig);
        assert_eq!(s.path_state, pmc_proto::telemetry::PATH_STOPPED);
        assert_eq!(s.t_cycle_s, 0.0);
        assert_eq!(s.table_cycle, 1);
        let start_counts: [i32; 4] =
            core::array::from_fn(|j| rig.cfg.units[j].rad_to_counts(START[j]).unwrap());
        for _ in 0..5 {
            let out = rig.step();
            for j in 0..4 {
                assert_eq!(rpdo(&out[j]).target_position_counts, start_counts[j]);
            }
        }
        // A motion from the held pose switches in at once and ends at rest elsewhere.
        let motion = wave_v2(10, START, 0.1, 30, TableKind::Motion);
        let end = motion.records().last().unwrap().psi;
        rig.tx.offer(TableOffer::new(motion)).unwrap();
        rig.step();
        assert_eq!(tel(&rig).table_id, 10);
        assert_eq!(tel(&rig).table_kind, TableKind::Motion.code());
        for _ in 0..30 {
            rig.step();
        }
        let s = tel(&rig);
        assert_eq!(s.path_state, pmc_proto::telemetry::PATH_MOTION_DONE);
        assert_eq!(s.psi_set_rad, end);
        for _ in 0..10 {
            rig.step();
            assert_eq!(tel(&rig).psi_set_rad, end, "held at the motion's end");
            assert_eq!(tel(&rig).psi_dot_set_rad_s, [0.0; 4]);
        }
        // The cycle that starts there switches in (once the replaced table was collected).
        assert_eq!(rig.tx.take_returned().unwrap().table().header().table_id, 9);
        rig.tx
            .offer(TableOffer::new(wave_v2(11, end, 0.2, 40, TableKind::Cycle)))
            .unwrap();
        rig.step();
        assert_eq!(rig.tx.outcome(), Some(TableOutcome::Accepted { seq: 3 }));
        assert_eq!(tel(&rig).table_id, 11);
        assert_eq!(tel(&rig).path_state, pmc_proto::telemetry::PATH_ON_SCHEDULE);
    }

    #[test]
    fn a_v1_table_cannot_be_retimed_but_stops_at_its_cycle_end() {
        let mut rig = Rig::new();
        rig.tx
            .offer(TableOffer::new(wave(12, START, 0.5, false, 50)))
            .unwrap();
        rig.step();
        assert_eq!(
            command(&mut rig, ControlCommand::Stop),
            Some(ControlOutcome::NoPathData)
        );
        assert_eq!(
            command(&mut rig, ControlCommand::Override(0.5)),
            Some(ControlOutcome::NoPathData)
        );
        assert_eq!(
            command(&mut rig, ControlCommand::Override(1.5)),
            Some(ControlOutcome::OverrideOutOfRange)
        );
        assert_eq!(
            command(&mut rig, ControlCommand::Override(f64::NAN)),
            Some(ControlOutcome::OverrideOutOfRange)
        );
        assert_eq!(
            command(&mut rig, ControlCommand::StopAtCycleEnd),
            Some(ControlOutcome::Accepted)
        );
        while tel(&rig).path_state != pmc_proto::telemetry::PATH_STOPPED {
            rig.step();
            assert!(rig.tick < 100);
        }
        assert_eq!(tel(&rig).t_cycle_s, 0.0);
        // Resumed at once (at rest there, so no speed step): exactly the table again.
        assert_eq!(
            command(&mut rig, ControlCommand::Resume),
            Some(ControlOutcome::Accepted)
        );
        assert_eq!(tel(&rig).speed_rate, 1.0);
        // A table moving at its start never runs (refused at the switch), so
        // `NoRestAtCycleEnd` is a guard the switch rules keep from being reached.
        let mut rig = Rig::new();
        rig.tx
            .offer(TableOffer::new(wave(13, START, 0.5, true, 50)))
            .unwrap();
        rig.step();
        assert_eq!(
            rig.tx.outcome(),
            Some(TableOutcome::Refused {
                seq: 1,
                reason: SwitchRefusal::NewNotAtRest { motor: 0 }
            })
        );
        assert_eq!(
            command(&mut rig, ControlCommand::StopAtCycleEnd),
            Some(ControlOutcome::NotRunning)
        );
    }

    #[test]
    fn commands_without_a_table_or_while_stopping() {
        let mut rig = Rig::new();
        rig.step();
        assert_eq!(
            command(&mut rig, ControlCommand::Stop),
            Some(ControlOutcome::NotRunning)
        );
        assert_eq!(
            command(&mut rig, ControlCommand::Override(0.5)),
            Some(ControlOutcome::Accepted),
            "kept for the next table"
        );
        rig.tx
            .offer(TableOffer::new(wave_v2(
                14,
                START,
                0.5,
                50,
                TableKind::Cycle,
            )))
            .unwrap();
        rig.step();
        assert_eq!(tel(&rig).speed_rate, 0.5, "starts at the override");
        rig.step_with(&rig.feed(), Some(StopReason::Requested));
        assert_eq!(
            command(&mut rig, ControlCommand::Resume),
            Some(ControlOutcome::Stopping)
        );
    }

    #[test]
    fn a_torque_at_its_peak_or_a_refused_table_stops_on_the_path() {
        let mut rig = Rig::new();
        let table = wave_v2(15, START, 0.5, 100, TableKind::Cycle);
        rig.tx.offer(TableOffer::new(table)).unwrap();
        for _ in 0..20 {
            rig.step();
        }
        let peak = rig.cfg.units[2]
            .nm_to_permille(rig.cfg.peak_torque_nm[2])
            .unwrap();
        rig.torque_permille[2] = -peak;
        for _ in 0..TORQUE_LIMIT_TICKS - 1 {
            rig.step();
            assert_eq!(tel(&rig).path_state, pmc_proto::telemetry::PATH_ON_SCHEDULE);
        }
        rig.step();
        rig.step();
        assert_eq!(tel(&rig).path_state, pmc_proto::telemetry::PATH_STOPPING);
        assert_eq!(tel(&rig).flags & FLAG_PATH_STOP_FAULT, FLAG_PATH_STOP_FAULT);
        assert!(matches!(
            rig.st.path_stop_reason(),
            Some(PathStopReason::TorqueLimit { drive, .. }) if drive.motor == 2
        ));
        assert_eq!(rig.st.phase(), Phase::Running, "power kept: no quick stop");
        // Refused table mid-run: a second cell, a table from elsewhere.
        let mut rig = Rig::new();
        rig.tx
            .offer(TableOffer::new(wave_v2(
                16,
                START,
                0.5,
                50,
                TableKind::Cycle,
            )))
            .unwrap();
        rig.step();
        let mut off = START;
        off[0] += 0.5;
        rig.tx
            .offer(TableOffer::new(wave_v2(17, off, 0.5, 50, TableKind::Cycle)))
            .unwrap();
        for _ in 0..50 {
            rig.step();
        }
        assert_eq!(
            rig.st.path_stop_reason(),
            Some(PathStopReason::TableRefused {
                reason: SwitchRefusal::PoseMismatch { motor: 0 }
            })
        );
        assert_eq!(tel(&rig).path_state, pmc_proto::telemetry::PATH_STOPPING);
    }

    #[test]
    fn a_table_offered_during_a_motion_switches_in_at_its_end_once_the_drives_are_there() {
        let mut rig = Rig::new();
        // A motion that ends moving fast just before its end: its last period is a big step.
        let motion = wave_v2(20, START, 2.0, 10, TableKind::Motion);
        let end = motion.records().last().unwrap().psi;
        rig.tx.offer(TableOffer::new(motion)).unwrap();
        rig.step();
        assert_eq!(tel(&rig).table_id, 20);
        rig.step();
        // The cycle from the motion's end, offered while the motion runs.
        assert!(rig.tx.take_returned().is_none());
        rig.tx
            .offer(TableOffer::new(wave_v2(21, end, 0.2, 40, TableKind::Cycle)))
            .unwrap();
        let mut done_at = None;
        for _ in 0..20 {
            rig.step();
            let s = tel(&rig);
            if s.path_state == pmc_proto::telemetry::PATH_MOTION_DONE && done_at.is_none() {
                done_at = Some(rig.tick);
            }
            if s.table_id == 21 {
                break;
            }
        }
        let done_at = done_at.expect("the motion ended");
        assert_eq!(tel(&rig).table_id, 21, "switched in, not refused");
        assert_eq!(rig.tx.outcome(), Some(TableOutcome::Accepted { seq: 2 }));
        // Not in the tick the motion ended (the drives still reported the period before), but
        // in the next: the drives of this rig follow their targets one tick late.
        assert_eq!(rig.tick, done_at + 1);
        assert_eq!(rig.st.counters().tables_refused, 0);
    }
}
