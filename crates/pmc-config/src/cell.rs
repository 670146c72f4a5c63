//! `rt-config/cell.toml`: the cell's CAN bus, drives and real-time settings.
//!
//! Parsed with serde (`deny_unknown_fields`, every key required) into raw structs that mirror
//! the TOML, then validated once into the plain `Copy` [`CellConfig`]. Validation includes the
//! worst-case bus load of one cycle (`can::bus_load`): a period at which it passes 70 % is
//! rejected, naming the least period that fits. Every key is documented in the shipped file and
//! in docs/cell-config.md.

use std::num::NonZeroU32;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::pmc::{ConfigLoadError, parse_config_toml, read_config_text};

use pmc_proto::can::od;
use pmc_proto::can::{
    AbortConnectionOption, BUS_LOAD_LIMIT, BusLoad, BusTiming, CycleTraffic, DriveSettings,
    DriveUnits, InterfaceName, InterpolationPeriod, NodeId, SdoExpedited, SdoSize, bus_load,
};

/// Number of drives (motors) of the cell.
pub const CELL_DRIVES: usize = 4;

/// Most extra SDO writes a cell file may list (`[[drives.sdo]]`).
pub const MAX_EXTRA_SDOS: usize = 32;

/// `can.master-node-id` when the file leaves it out: the highest node ID, far from the drives'
/// usual 1, 2, 3, ... (ROS 1's ros_canopen used it too).
pub const DEFAULT_MASTER_NODE_ID: u8 = 127;
/// `can.master-heartbeat-ms` when the file leaves it out.
pub const DEFAULT_MASTER_HEARTBEAT_MS: u16 = 100;
/// `drives.master-heartbeat-timeout-ms` when the file leaves it out: this many master
/// heartbeat periods (Lely's dcfgen uses the same factor).
pub const DEFAULT_MASTER_TIMEOUT_PERIODS: u16 = 3;

/// The objects the start-up writes itself (od::startup_sdo_writes); `[[drives.sdo]]` may not
/// write them, since the cell file has a key for each.
const OBJECTS_PMC_WRITES: [(u16, &str); 10] = [
    (od::MODES_OF_OPERATION, "pmc runs the drives in CSP (8)"),
    (od::RPDO1_COMMUNICATION, "pmc maps RPDO1 itself"),
    (od::RPDO1_MAPPING, "pmc maps RPDO1 itself"),
    (od::TPDO1_COMMUNICATION, "pmc maps TPDO1 itself"),
    (od::TPDO1_MAPPING, "pmc maps TPDO1 itself"),
    (
        od::PRODUCER_HEARTBEAT_TIME,
        "set drives.heartbeat-producer-ms",
    ),
    (
        od::INTERPOLATION_TIME_PERIOD,
        "pmc writes rt.period-us there",
    ),
    (
        od::COMMUNICATION_CYCLE_PERIOD,
        "pmc writes rt.period-us there",
    ),
    (
        od::CONSUMER_HEARTBEAT_TIME,
        "set can.master-node-id and drives.master-heartbeat-timeout-ms",
    ),
    (
        od::ABORT_CONNECTION_OPTION_CODE,
        "set drives.abort-connection-option",
    ),
];

/// Highest nominal CAN bit rate (bit/s), ISO 11898.
pub const MAX_NOMINAL_BITRATE_BIT_S: u32 = 1_000_000;
/// Highest CAN FD data bit rate accepted (bit/s), what CAN FD transceivers are specified for.
pub const MAX_DATA_BITRATE_BIT_S: u32 = 8_000_000;

/// Error loading or validating `cell.toml`; the message names the file, the key and the value.
#[derive(Debug, thiserror::Error)]
pub enum CellConfigLoadError {
    /// The file could not be read or parsed, or a value is impossible (the same errors as every
    /// config file's: they name the file, the key and the value).
    #[error(transparent)]
    File(#[from] ConfigLoadError),
    /// The cyclic traffic's worst-case bus load at `rt.period-us` passes [`BUS_LOAD_LIMIT`].
    #[error(
        "{path}: rt.period-us = {period_us}: worst-case bus load {percent:.1} % exceeds 70 % \
         at {timing}; {}",
        least_period_hint(*.least_period_us)
    )]
    BusOverload {
        /// The file.
        path: PathBuf,
        /// The configured period (us).
        period_us: u32,
        /// The worst-case load at that period (%).
        percent: f64,
        /// The bus.
        timing: BusTiming,
        /// The least period that fits, if any.
        least_period_us: Option<u32>,
    },
}

fn least_period_hint(least_period_us: Option<u32>) -> String {
    match least_period_us {
        Some(p) => format!("the least period that fits is {p} us"),
        None => "the heartbeats alone exceed it at any period".to_string(),
    }
}

/// One value for all motors, or one per motor (`[psi_1L, psi_1R, psi_2L, psi_2R]`).
#[derive(Debug, Deserialize)]
#[serde(
    untagged,
    expecting = "one value for all four motors, or an array of four (psi_1L, psi_1R, psi_2L, psi_2R)"
)]
enum PerMotor<T> {
    One(T),
    Four([T; CELL_DRIVES]),
}

impl<T: Copy> PerMotor<T> {
    fn expand(&self) -> [T; CELL_DRIVES] {
        match *self {
            Self::One(v) => [v; CELL_DRIVES],
            Self::Four(v) => v,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawCell {
    can: RawCan,
    drives: RawDrives,
    rt: RawRt,
    monitor: RawMonitor,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawCan {
    interface: String,
    bitrate_bit_s: i64,
    fd: bool,
    data_bitrate_bit_s: i64,
    #[serde(default = "default_master_node_id")]
    master_node_id: i64,
    #[serde(default = "default_master_heartbeat_ms")]
    master_heartbeat_ms: i64,
}

fn default_master_node_id() -> i64 {
    i64::from(DEFAULT_MASTER_NODE_ID)
}

fn default_master_heartbeat_ms() -> i64 {
    i64::from(DEFAULT_MASTER_HEARTBEAT_MS)
}

fn default_abort_connection_option() -> String {
    AbortConnectionOption::QuickStop.name().to_string()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawSdo {
    #[serde(default)]
    nodes: Option<Vec<i64>>,
    index: i64,
    sub_index: i64,
    #[serde(rename = "type")]
    type_name: String,
    value: i64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawDrives {
    node_ids: Vec<i64>,
    counts_per_rev: PerMotor<i64>,
    rated_torque_nm: PerMotor<f64>,
    peak_torque_nm: PerMotor<f64>,
    heartbeat_producer_ms: i64,
    heartbeat_consumer_timeout_ms: i64,
    position_limit_rad: PerMotor<[f64; 2]>,
    speed_limit_rad_s: PerMotor<f64>,
    #[serde(default)]
    master_heartbeat_timeout_ms: Option<i64>,
    #[serde(default = "default_abort_connection_option")]
    abort_connection_option: String,
    #[serde(default)]
    sdo: Vec<RawSdo>,
    #[serde(default)]
    park_position_rad: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawRt {
    period_us: i64,
    sched_fifo_priority: i64,
    cpu: i64,
    mlockall: bool,
    missed_tpdo_limit: i64,
    tx_fail_limit: i64,
    skipped_cycle_limit: i64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct RawMonitor {
    margin_warning_fraction: f64,
}

/// `[can]`: the bus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellCan {
    /// SocketCAN interface.
    pub interface: InterfaceName,
    /// Bit rates, classic or FD.
    pub timing: BusTiming,
}

impl CellCan {
    /// Whether the bus is CAN FD.
    pub fn is_fd(&self) -> bool {
        matches!(self.timing, BusTiming::Fd { .. })
    }
}

/// One drive of `[drives]`, in motor order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellDrive {
    /// CANopen node ID.
    pub node_id: NodeId,
    /// Encoder counts per revolution and rated torque, with the conversions.
    pub units: DriveUnits,
    /// Peak motor torque (N m), >= rated.
    pub peak_torque_nm: f64,
    /// Software position limits of the motor angle, `[min, max]` (rad).
    pub position_limit_rad: [f64; 2],
    /// Speed limit of the motor angle (rad/s).
    pub speed_limit_rad_s: f64,
}

/// Heartbeat settings of `[drives]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellHeartbeat {
    /// Producer heartbeat time written to each drive's 0x1017 (ms).
    pub producer_ms: u16,
    /// A drive is lost when no heartbeat came for this long (ms).
    pub consumer_timeout_ms: u16,
}

/// The master's own CANopen identity and the drives' watch on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellMaster {
    /// `can.master-node-id`: the executor's node ID; its heartbeat is COB-ID 0x700 + it.
    pub node_id: NodeId,
    /// `can.master-heartbeat-ms`: the executor's heartbeat period (ms).
    pub heartbeat_ms: u16,
    /// `drives.master-heartbeat-timeout-ms`: each drive's 0x1016 consumer time for the master
    /// (ms), longer than `heartbeat_ms`.
    pub drive_timeout_ms: u16,
    /// `drives.abort-connection-option`: each drive's 0x6007, its reaction to losing the master.
    pub abort_connection: AbortConnectionOption,
}

/// The data type of an extra SDO write (`type` of `[[drives.sdo]]`), CiA 301's basic types
/// that fit an expedited transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoType {
    /// UNSIGNED8.
    U8,
    /// UNSIGNED16.
    U16,
    /// UNSIGNED32.
    U32,
    /// INTEGER8.
    I8,
    /// INTEGER16.
    I16,
    /// INTEGER32.
    I32,
}

impl SdoType {
    /// Every type, in the order the error message lists them.
    pub const ALL: [Self; 6] = [
        Self::U8,
        Self::U16,
        Self::U32,
        Self::I8,
        Self::I16,
        Self::I32,
    ];

    /// The name in a cell file.
    pub const fn name(self) -> &'static str {
        match self {
            Self::U8 => "u8",
            Self::U16 => "u16",
            Self::U32 => "u32",
            Self::I8 => "i8",
            Self::I16 => "i16",
            Self::I32 => "i32",
        }
    }

    /// The size on the wire.
    pub const fn size(self) -> SdoSize {
        match self {
            Self::U8 | Self::I8 => SdoSize::One,
            Self::U16 | Self::I16 => SdoSize::Two,
            Self::U32 | Self::I32 => SdoSize::Four,
        }
    }

    /// The values the type holds.
    pub const fn range(self) -> (i64, i64) {
        match self {
            Self::U8 => (0, u8::MAX as i64),
            Self::U16 => (0, u16::MAX as i64),
            Self::U32 => (0, u32::MAX as i64),
            Self::I8 => (i8::MIN as i64, i8::MAX as i64),
            Self::I16 => (i16::MIN as i64, i16::MAX as i64),
            Self::I32 => (i32::MIN as i64, i32::MAX as i64),
        }
    }

    fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// `raw` (a value the wire carried, masked to the size) as this type's value.
    pub const fn value_of(self, raw: u32) -> i64 {
        match self {
            Self::U8 => (raw & 0xFF) as i64,
            Self::U16 => (raw & 0xFFFF) as i64,
            Self::U32 => raw as i64,
            Self::I8 => (raw as u8) as i8 as i64,
            Self::I16 => (raw as u16) as i16 as i64,
            Self::I32 => raw as i32 as i64,
        }
    }
}

/// One write of `[[drives.sdo]]`: a vendor's or a profile's object, written after the
/// start-up's own list to the drives it names, then read back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExtraSdo {
    /// Which drives (motor order) get it.
    pub drives: [bool; CELL_DRIVES],
    /// The type the value was given as.
    pub sdo_type: SdoType,
    /// The value as given.
    pub value: i64,
    /// Index, sub-index and the value's bytes.
    pub write: SdoExpedited,
}

/// The `[[drives.sdo]]` writes, in file order (at most [`MAX_EXTRA_SDOS`]), in a fixed-size
/// `Copy` list like the rest of the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExtraSdos {
    list: [ExtraSdo; MAX_EXTRA_SDOS],
    len: usize,
}

impl ExtraSdos {
    const UNUSED: ExtraSdo = ExtraSdo {
        drives: [false; CELL_DRIVES],
        sdo_type: SdoType::U8,
        value: 0,
        write: SdoExpedited::u8(0, 0, 0),
    };

    /// No writes.
    pub const EMPTY: Self = Self {
        list: [Self::UNUSED; MAX_EXTRA_SDOS],
        len: 0,
    };

    /// The writes, in file order.
    pub fn as_slice(&self) -> &[ExtraSdo] {
        &self.list[..self.len]
    }
}

/// `[rt]`: the real-time executor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellRt {
    /// Cycle period (us).
    pub period_us: u32,
    /// The period as 0x60C2 holds it, exactly (a period it cannot hold is refused at load).
    pub interpolation: InterpolationPeriod,
    /// SCHED_FIFO priority, 1..=99.
    pub sched_fifo_priority: u8,
    /// CPU the RT thread is pinned to.
    pub cpu: u16,
    /// Whether to `mlockall` before the loop.
    pub mlockall: bool,
    /// Consecutive cycles without a drive's TPDO before the cell stops.
    pub missed_tpdo_limit: u16,
    /// Consecutive cycles in which some of the cycle's frames could not be written (link down,
    /// transmit queue full) before the executor gives the bus up and exits.
    pub tx_fail_limit: u16,
    /// Most deadlines one overrun may skip; an overrun that skips more stops the cell.
    pub skipped_cycle_limit: u16,
}

/// `[monitor]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellMonitor {
    /// Warn when a margin falls below this fraction of its range, in (0, 1).
    pub margin_warning_fraction: f64,
}

/// Everything `rt-config/cell.toml` holds, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellConfig {
    /// The bus.
    pub can: CellCan,
    /// The drives, in motor order psi_1L, psi_1R, psi_2L, psi_2R.
    pub drives: [CellDrive; CELL_DRIVES],
    /// Heartbeat producer and consumer times.
    pub heartbeat: CellHeartbeat,
    /// The master's node ID and heartbeat, and the drives' reaction to losing it.
    pub master: CellMaster,
    /// `[[drives.sdo]]`: extra writes after the standard start-up list.
    pub extra_sdo: ExtraSdos,
    /// The executor.
    pub rt: CellRt,
    /// The monitor.
    pub monitor: CellMonitor,
    /// Worst-case bus load of the cyclic traffic at `rt.period_us` (at most 70 %).
    pub bus_load: BusLoad,
    /// `drives.park-position-rad` (optional): the motor angles `pmc park` moves to (rad), in
    /// motor order, each within its `position-limit-rad`; `None` when the file has none.
    pub park_position_rad: Option<[f64; CELL_DRIVES]>,
}

struct Checker<'a> {
    path: &'a Path,
}

impl Checker<'_> {
    fn fail(&self, key: &str, value: impl std::fmt::Display, reason: &str) -> CellConfigLoadError {
        ConfigLoadError::invalid(self.path, key, value, reason).into()
    }

    /// `v` in `lo..=hi`, converted to `T`.
    fn int<T: TryFrom<i64>>(
        &self,
        key: &str,
        v: i64,
        lo: i64,
        hi: i64,
    ) -> Result<T, CellConfigLoadError> {
        if (lo..=hi).contains(&v) {
            T::try_from(v).map_err(|_| self.fail(key, v, "does not fit its type"))
        } else {
            Err(self.fail(key, v, &format!("must be in {lo} ..= {hi}")))
        }
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, CellConfigLoadError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.fail(key, v, "must be a finite number > 0"))
        }
    }
}

/// The dotted key of element `i` of a per-motor key, naming the motor: `drives.x[1] (psi_1R)`.
fn motor_key(key: &str, i: usize) -> String {
    format!("{key}[{i}] ({})", pmc_proto::MOTOR_NAMES[i])
}

impl CellConfig {
    /// Reads and validates a `cell.toml` file.
    pub fn load(path: &Path) -> Result<Self, CellConfigLoadError> {
        Self::parse(&read_config_text(path)?, path)
    }

    /// Parses and validates `cell.toml` text; `path` only names the source in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, CellConfigLoadError> {
        let raw: RawCell = parse_config_toml(text, path)?;
        Self::validate(raw, path)
    }

    fn validate(raw: RawCell, path: &Path) -> Result<Self, CellConfigLoadError> {
        let ck = Checker { path };
        let can = validate_can(&ck, &raw.can)?;
        let d = &raw.drives;
        let heartbeat = validate_heartbeat(&ck, d)?;
        let drives = validate_drives(&ck, d)?;
        let park_position_rad = validate_park(&ck, d.park_position_rad.as_deref(), &drives)?;
        let r = &raw.rt;
        let period_us: u32 = ck.int("rt.period-us", r.period_us, 100, 1_000_000)?;
        let interpolation = InterpolationPeriod::from_us(period_us).ok_or_else(|| {
            ck.fail(
                "rt.period-us",
                period_us,
                "0x60C2 interpolation time period cannot hold it exactly (value 1 ..= 255 times \
                 10^index s, index -6 ..= 0); choose a whole number of milliseconds up to 255",
            )
        })?;
        let master = validate_master(&ck, &raw.can, d, &drives)?;
        let extra_sdo = validate_extra_sdos(&ck, &d.sdo, &drives)?;
        let rt = CellRt {
            period_us,
            interpolation,
            sched_fifo_priority: ck.int("rt.sched-fifo-priority", r.sched_fifo_priority, 1, 99)?,
            cpu: ck.int("rt.cpu", r.cpu, 0, 1023)?,
            mlockall: r.mlockall,
            missed_tpdo_limit: ck.int("rt.missed-tpdo-limit", r.missed_tpdo_limit, 1, 1000)?,
            tx_fail_limit: ck.int("rt.tx-fail-limit", r.tx_fail_limit, 1, 1000)?,
            skipped_cycle_limit: ck.int(
                "rt.skipped-cycle-limit",
                r.skipped_cycle_limit,
                1,
                1000,
            )?,
        };
        if u64::from(heartbeat.consumer_timeout_ms) * 1000 <= u64::from(rt.period_us) {
            return Err(ck.fail(
                "drives.heartbeat-consumer-timeout-ms",
                heartbeat.consumer_timeout_ms,
                &format!(
                    "must be longer than one period (rt.period-us = {})",
                    rt.period_us
                ),
            ));
        }
        let fraction = raw.monitor.margin_warning_fraction;
        if !(fraction.is_finite() && fraction > 0.0 && fraction < 1.0) {
            return Err(ck.fail(
                "monitor.margin-warning-fraction",
                fraction,
                "must be in (0, 1)",
            ));
        }
        let traffic = CycleTraffic {
            drives: CELL_DRIVES as u8,
            heartbeat_producer_ms: heartbeat.producer_ms,
            master_heartbeat_ms: master.heartbeat_ms,
        };
        let load = bus_load(can.timing, traffic, rt.period_us);
        if !load.fits() {
            return Err(CellConfigLoadError::BusOverload {
                path: path.to_path_buf(),
                period_us: rt.period_us,
                percent: load.fraction * 100.0,
                timing: can.timing,
                least_period_us: load.least_period_us,
            });
        }
        debug_assert!(load.fraction <= BUS_LOAD_LIMIT);
        Ok(Self {
            can,
            drives,
            heartbeat,
            master,
            extra_sdo,
            rt,
            monitor: CellMonitor {
                margin_warning_fraction: fraction,
            },
            bus_load: load,
            park_position_rad,
        })
    }
}

impl CellConfig {
    /// What the start-up writes into every drive besides its PDO mapping.
    pub fn drive_settings(&self) -> DriveSettings {
        DriveSettings {
            heartbeat_producer_ms: self.heartbeat.producer_ms,
            interpolation: self.rt.interpolation,
            cycle_period_us: self.rt.period_us,
            master: self.master.node_id,
            master_heartbeat_timeout_ms: self.master.drive_timeout_ms,
            abort_connection: self.master.abort_connection,
        }
    }
}

fn validate_master(
    ck: &Checker<'_>,
    c: &RawCan,
    d: &RawDrives,
    drives: &[CellDrive; CELL_DRIVES],
) -> Result<CellMaster, CellConfigLoadError> {
    let key = "can.master-node-id";
    let raw: u8 = ck.int(key, c.master_node_id, 1, 127)?;
    let node_id = NodeId::new(raw).ok_or_else(|| ck.fail(key, raw, "must be in 1 ..= 127"))?;
    if let Some(j) = drives.iter().position(|dr| dr.node_id == node_id) {
        let other = motor_key("drives.node-ids", j);
        return Err(ck.fail(
            key,
            raw,
            &format!("is also the node ID of {other}; the master needs a node ID of its own"),
        ));
    }
    let heartbeat_ms: u16 = ck.int("can.master-heartbeat-ms", c.master_heartbeat_ms, 1, 65535)?;
    let key = "drives.master-heartbeat-timeout-ms";
    let default = i64::from(heartbeat_ms) * i64::from(DEFAULT_MASTER_TIMEOUT_PERIODS);
    let timeout = d.master_heartbeat_timeout_ms.unwrap_or(default.min(65535));
    let drive_timeout_ms: u16 = ck.int(key, timeout, 1, 65535)?;
    if drive_timeout_ms <= heartbeat_ms {
        return Err(ck.fail(
            key,
            drive_timeout_ms,
            &format!("must be longer than can.master-heartbeat-ms = {heartbeat_ms}"),
        ));
    }
    let name = &d.abort_connection_option;
    let abort_connection = AbortConnectionOption::from_name(name).ok_or_else(|| {
        ck.fail(
            "drives.abort-connection-option",
            format!("{name:?}"),
            "must be one of \"no-action\", \"fault\", \"disable-voltage\", \"quick-stop\"",
        )
    })?;
    Ok(CellMaster {
        node_id,
        heartbeat_ms,
        drive_timeout_ms,
        abort_connection,
    })
}

fn validate_extra_sdos(
    ck: &Checker<'_>,
    raw: &[RawSdo],
    drives: &[CellDrive; CELL_DRIVES],
) -> Result<ExtraSdos, CellConfigLoadError> {
    if raw.len() > MAX_EXTRA_SDOS {
        return Err(ck.fail(
            "drives.sdo",
            format!("{} entries", raw.len()),
            &format!("at most {MAX_EXTRA_SDOS}"),
        ));
    }
    let mut out = ExtraSdos::EMPTY;
    for (i, r) in raw.iter().enumerate() {
        let key = |field: &str| format!("drives.sdo[{i}].{field}");
        let index: u16 = ck.int(&key("index"), r.index, 0x1000, 0xFFFF)?;
        if let Some((_, how)) = OBJECTS_PMC_WRITES.iter().find(|(o, _)| *o == index) {
            return Err(ck.fail(
                &key("index"),
                format!("0x{index:04X}"),
                &format!("is an object the start-up writes itself ({how})"),
            ));
        }
        let subindex: u8 = ck.int(&key("sub-index"), r.sub_index, 0, 255)?;
        let sdo_type = SdoType::from_name(&r.type_name).ok_or_else(|| {
            let names: Vec<&str> = SdoType::ALL.iter().map(|t| t.name()).collect();
            ck.fail(
                &key("type"),
                format!("{:?}", r.type_name),
                &format!("must be one of {}", names.join(", ")),
            )
        })?;
        let (lo, hi) = sdo_type.range();
        if !(lo..=hi).contains(&r.value) {
            return Err(ck.fail(
                &key("value"),
                r.value,
                &format!("is out of range for {}: {lo} ..= {hi}", sdo_type.name()),
            ));
        }
        let size = sdo_type.size();
        // Two's complement, cut to the type's size: what the drive receives.
        let bits = (r.value as u32) & size.max_value();
        let write = SdoExpedited::new(index, subindex, bits, size)
            .ok_or_else(|| ck.fail(&key("value"), r.value, "does not fit its type"))?;
        let mut targets = [r.nodes.is_none(); CELL_DRIVES];
        for &n in r.nodes.iter().flatten() {
            match drives
                .iter()
                .position(|dr| i64::from(dr.node_id.get()) == n)
            {
                Some(j) => targets[j] = true,
                None => {
                    return Err(ck.fail(
                        &key("nodes"),
                        n,
                        "is not the node ID of a drive of drives.node-ids",
                    ));
                }
            }
        }
        if !targets.iter().any(|&t| t) {
            return Err(ck.fail(&key("nodes"), "[]", "names no drive"));
        }
        out.list[i] = ExtraSdo {
            drives: targets,
            sdo_type,
            value: r.value,
            write,
        };
        out.len = i + 1;
    }
    Ok(out)
}

fn validate_can(ck: &Checker<'_>, c: &RawCan) -> Result<CellCan, CellConfigLoadError> {
    let interface = InterfaceName::new(&c.interface).map_err(|e| {
        ck.fail(
            "can.interface",
            format!("{:?}", c.interface),
            &e.to_string(),
        )
    })?;
    let max_nominal = i64::from(MAX_NOMINAL_BITRATE_BIT_S);
    let nominal: u32 = ck.int("can.bitrate-bit-s", c.bitrate_bit_s, 1, max_nominal)?;
    let timing = if c.fd {
        let data: u32 = ck.int(
            "can.data-bitrate-bit-s",
            c.data_bitrate_bit_s,
            i64::from(nominal),
            i64::from(MAX_DATA_BITRATE_BIT_S),
        )?;
        BusTiming::Fd {
            nominal_bit_s: nominal,
            data_bit_s: data,
        }
    } else {
        BusTiming::Classic {
            bitrate_bit_s: nominal,
        }
    };
    Ok(CellCan { interface, timing })
}

fn validate_heartbeat(
    ck: &Checker<'_>,
    d: &RawDrives,
) -> Result<CellHeartbeat, CellConfigLoadError> {
    let producer_ms: u16 = ck.int(
        "drives.heartbeat-producer-ms",
        d.heartbeat_producer_ms,
        1,
        65535,
    )?;
    let key = "drives.heartbeat-consumer-timeout-ms";
    let consumer_timeout_ms: u16 = ck.int(key, d.heartbeat_consumer_timeout_ms, 1, 65535)?;
    if consumer_timeout_ms <= producer_ms {
        return Err(ck.fail(
            key,
            consumer_timeout_ms,
            &format!("must be longer than heartbeat-producer-ms = {producer_ms}"),
        ));
    }
    Ok(CellHeartbeat {
        producer_ms,
        consumer_timeout_ms,
    })
}

/// `drives.park-position-rad`: four finite motor angles, each within its position limits.
fn validate_park(
    ck: &Checker<'_>,
    park: Option<&[f64]>,
    drives: &[CellDrive; CELL_DRIVES],
) -> Result<Option<[f64; CELL_DRIVES]>, CellConfigLoadError> {
    let key = "drives.park-position-rad";
    let Some(park) = park else {
        return Ok(None);
    };
    let Ok(psi) = <[f64; CELL_DRIVES]>::try_from(park) else {
        return Err(ck.fail(
            key,
            format!("{park:?}"),
            "needs exactly four motor angles (psi_1L, psi_1R, psi_2L, psi_2R)",
        ));
    };
    for (i, (&v, d)) in psi.iter().zip(drives).enumerate() {
        let [lo, hi] = d.position_limit_rad;
        if !v.is_finite() {
            return Err(ck.fail(&motor_key(key, i), v, "must be a finite number"));
        }
        if !(lo..=hi).contains(&v) {
            let reason = format!(
                "is outside {} = [{lo}, {hi}]",
                motor_key("drives.position-limit-rad", i)
            );
            return Err(ck.fail(&motor_key(key, i), v, &reason));
        }
    }
    Ok(Some(psi))
}

fn validate_drives(
    ck: &Checker<'_>,
    d: &RawDrives,
) -> Result<[CellDrive; CELL_DRIVES], CellConfigLoadError> {
    if d.node_ids.len() != CELL_DRIVES {
        return Err(ck.fail(
            "drives.node-ids",
            format!("{:?}", d.node_ids),
            "needs exactly four node IDs (psi_1L, psi_1R, psi_2L, psi_2R)",
        ));
    }
    let mut node_ids = Vec::with_capacity(CELL_DRIVES);
    for (i, &n) in d.node_ids.iter().enumerate() {
        let key = motor_key("drives.node-ids", i);
        let raw: u8 = ck.int(&key, n, i64::from(NodeId::MIN), i64::from(NodeId::MAX))?;
        let id = NodeId::new(raw).ok_or_else(|| ck.fail(&key, n, "must be in 1 ..= 127"))?;
        if let Some(j) = d.node_ids[..i].iter().position(|&m| m == n) {
            let other = motor_key("drives.node-ids", j);
            let reason = format!("is also the node ID of {other}; node IDs must be distinct");
            return Err(ck.fail(&key, n, &reason));
        }
        node_ids.push(id);
    }
    let counts = d.counts_per_rev.expand();
    let rated = d.rated_torque_nm.expand();
    let peak = d.peak_torque_nm.expand();
    let limits = d.position_limit_rad.expand();
    let speeds = d.speed_limit_rad_s.expand();
    let mut out = Vec::with_capacity(CELL_DRIVES);
    for i in 0..CELL_DRIVES {
        let cpr_key = motor_key("drives.counts-per-rev", i);
        let cpr: u32 = ck.int(&cpr_key, counts[i], 1, i64::from(i32::MAX))?;
        let cpr = NonZeroU32::new(cpr).ok_or_else(|| ck.fail(&cpr_key, cpr, "must be > 0"))?;
        let rated_key = motor_key("drives.rated-torque-nm", i);
        let rated_nm = ck.positive(&rated_key, rated[i])?;
        let units = DriveUnits::new(cpr, rated_nm)
            .ok_or_else(|| ck.fail(&rated_key, rated_nm, "must be a finite number > 0"))?;
        let peak_key = motor_key("drives.peak-torque-nm", i);
        let peak_nm = ck.positive(&peak_key, peak[i])?;
        if peak_nm < rated_nm {
            return Err(ck.fail(
                &peak_key,
                peak_nm,
                &format!("must be >= rated-torque-nm = {rated_nm}"),
            ));
        }
        if units.nm_to_permille(peak_nm).is_err() {
            return Err(ck.fail(
                &peak_key,
                peak_nm,
                &format!(
                    "is more than 32.767 x rated-torque-nm = {rated_nm}, beyond the drive's \
                     INTEGER16 per-mille torque"
                ),
            ));
        }
        let lim_key = motor_key("drives.position-limit-rad", i);
        let lim = limits[i];
        if !(lim[0].is_finite() && lim[1].is_finite() && lim[0] < lim[1]) {
            return Err(ck.fail(
                &lim_key,
                format!("{lim:?}"),
                "must be [min, max], finite, min < max",
            ));
        }
        for v in lim {
            if let Err(e) = units.rad_to_counts(v) {
                return Err(ck.fail(
                    &lim_key,
                    format!("{lim:?}"),
                    &format!("at counts-per-rev = {cpr}: {e} (INTEGER32 counts)"),
                ));
            }
        }
        let speed_rad_s = ck.positive(&motor_key("drives.speed-limit-rad-s", i), speeds[i])?;
        out.push(CellDrive {
            node_id: node_ids[i],
            units,
            peak_torque_nm: peak_nm,
            position_limit_rad: lim,
            speed_limit_rad_s: speed_rad_s,
        });
    }
    out.try_into()
        .map_err(|_| ck.fail("drives", "", "internal: drive count mismatch"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHIPPED: &str = include_str!("../../../rt-config/cell.toml");

    fn parse(text: &str) -> Result<CellConfig, CellConfigLoadError> {
        CellConfig::parse(text, Path::new("rt-config/cell.toml"))
    }

    /// The shipped file with `key = old` replaced by `key = new` (the line must exist).
    fn with(key_line: &str, new_line: &str) -> String {
        assert!(SHIPPED.contains(key_line), "no line {key_line:?}");
        SHIPPED.replacen(key_line, new_line, 1)
    }

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn shipped_file_loads() {
        let c = CellConfig::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../rt-config/cell.toml"
        )))
        .unwrap();
        assert_eq!(c.can.interface.as_str(), "vcan0");
        assert_eq!(
            c.can.timing,
            BusTiming::Classic {
                bitrate_bit_s: 1_000_000
            }
        );
        assert_eq!(c.drives.map(|d| d.node_id.get()), [1, 2, 3, 4]);
        assert_eq!(c.drives[2].units.counts_per_rev(), 131_072);
        assert_eq!(c.drives[0].units.rated_torque_nm(), 1.3);
        assert_eq!(c.drives[0].peak_torque_nm, 3.8);
        assert_eq!(c.drives[1].position_limit_rad, [-190.0, 70.0]);
        assert_eq!(c.drives[3].speed_limit_rad_s, 628.3);
        assert_eq!(
            c.heartbeat,
            CellHeartbeat {
                producer_ms: 100,
                consumer_timeout_ms: 250
            }
        );
        assert_eq!(
            c.rt,
            CellRt {
                period_us: 2000,
                sched_fifo_priority: 80,
                cpu: 1,
                mlockall: true,
                missed_tpdo_limit: 3,
                tx_fail_limit: 10,
                skipped_cycle_limit: 10,
                interpolation: InterpolationPeriod {
                    value: 2,
                    index: -3
                },
            }
        );
        assert_eq!(
            c.master,
            CellMaster {
                node_id: NodeId::new(127).unwrap(),
                heartbeat_ms: 100,
                drive_timeout_ms: 300,
                abort_connection: AbortConnectionOption::QuickStop,
            }
        );
        assert!(c.extra_sdo.as_slice().is_empty());
        assert_eq!(c.monitor.margin_warning_fraction, 0.2);
        // 1141.5 us of 2000 us, the master's heartbeat included: see can::busload's tests for
        // the hand calculation.
        assert!((c.bus_load.fraction - 0.570_75).abs() < 1e-9);
        assert_eq!(c.bus_load.least_period_us, Some(1629));
    }

    #[test]
    fn the_park_position_is_optional_and_checked_against_the_limits() {
        let c = parse(SHIPPED).unwrap();
        assert_eq!(
            c.park_position_rad,
            Some([
                84.17688940166866,
                -72.902743277821,
                276.70606519811935,
                88.21050598273176
            ])
        );
        let line = SHIPPED
            .lines()
            .find(|l| l.starts_with("park-position-rad ="))
            .unwrap();
        let bare = with(line, "");
        assert_eq!(parse(&bare).unwrap().park_position_rad, None);
        let park = |v: &str| with(line, &format!("park-position-rad = {v}"));
        assert_eq!(
            err(&park("[1.0, 2.0, 3.0]")),
            "rt-config/cell.toml: drives.park-position-rad = [1.0, 2.0, 3.0]: needs exactly four \
             motor angles (psi_1L, psi_1R, psi_2L, psi_2R)"
        );
        assert_eq!(
            err(&park("[0.0, 100.0, 200.0, 0.0]")),
            "rt-config/cell.toml: drives.park-position-rad[1] (psi_1R) = 100: is outside \
             drives.position-limit-rad[1] (psi_1R) = [-190, 70]"
        );
        assert_eq!(
            err(&park("[0.0, 0.0, nan, 0.0]")),
            "rt-config/cell.toml: drives.park-position-rad[2] (psi_2L) = NaN: must be a finite \
             number"
        );
    }

    #[test]
    fn the_master_keys_default_and_are_checked() {
        // Left out, they take their defaults: 127, 100 ms, 3 x 100 ms, quick stop.
        let bare = SHIPPED
            .lines()
            .filter(|l| {
                ![
                    "master-node-id",
                    "master-heartbeat-ms",
                    "master-heartbeat-timeout-ms",
                ]
                .iter()
                .any(|k| l.starts_with(&format!("{k} =")))
                    && !l.starts_with("abort-connection-option =")
            })
            .collect::<Vec<_>>()
            .join("\n");
        let c = parse(&bare).unwrap();
        assert_eq!(c.master.node_id.get(), 127);
        assert_eq!(
            (c.master.heartbeat_ms, c.master.drive_timeout_ms),
            (100, 300)
        );
        let c = parse(&bare.replacen("[can]", "[can]\nmaster-heartbeat-ms = 50", 1)).unwrap();
        assert_eq!(c.master.drive_timeout_ms, 150);
        assert_eq!(
            err(&with("master-node-id = 127", "master-node-id = 3")),
            "rt-config/cell.toml: can.master-node-id = 3: is also the node ID of \
             drives.node-ids[2] (psi_2L); the master needs a node ID of its own"
        );
        assert!(
            err(&with("master-node-id = 127", "master-node-id = 128"))
                .starts_with("rt-config/cell.toml: can.master-node-id = 128: must be in 1 ..= 127")
        );
        assert_eq!(
            err(&with(
                "master-heartbeat-timeout-ms = 300",
                "master-heartbeat-timeout-ms = 100"
            )),
            "rt-config/cell.toml: drives.master-heartbeat-timeout-ms = 100: must be longer than \
             can.master-heartbeat-ms = 100"
        );
        assert_eq!(
            err(&with(
                "abort-connection-option = \"quick-stop\"",
                "abort-connection-option = \"halt\""
            )),
            "rt-config/cell.toml: drives.abort-connection-option = \"halt\": must be one of \
             \"no-action\", \"fault\", \"disable-voltage\", \"quick-stop\""
        );
        let c = parse(&with(
            "abort-connection-option = \"quick-stop\"",
            "abort-connection-option = \"fault\"",
        ))
        .unwrap();
        assert_eq!(c.master.abort_connection, AbortConnectionOption::Fault);
        let d = c.drive_settings();
        assert_eq!(d.abort_connection.code(), 1);
        assert_eq!((d.interpolation.value, d.interpolation.index), (2, -3));
        assert_eq!(d.cycle_period_us, 2000);
        assert_eq!(d.master_heartbeat_timeout_ms, 300);
    }

    #[test]
    fn a_period_0x60c2_cannot_hold_is_an_error_naming_it() {
        let e = err(&with("period-us = 2000", "period-us = 2001"));
        assert!(
            e.starts_with(
                "rt-config/cell.toml: rt.period-us = 2001: 0x60C2 interpolation time period \
                 cannot hold it exactly"
            ),
            "{e}"
        );
        let c = parse(&with("period-us = 2000", "period-us = 2500")).unwrap();
        assert_eq!(
            c.rt.interpolation,
            InterpolationPeriod {
                value: 25,
                index: -4
            }
        );
    }

    #[test]
    fn extra_sdo_writes_are_checked_at_load() {
        let sdo = |body: &str| {
            SHIPPED.replacen(
                "\n[rt]",
                &format!("[[drives.sdo]]\n{body}\n\n[[drives.sdo]]\nindex = 0x2010\nsub-index = 3\ntype = \"i16\"\nvalue = -5\nnodes = [2, 4]\n\n[rt]"),
                1,
            )
        };
        let c = parse(&sdo(
            "index = 0x6065\nsub-index = 0\ntype = \"u32\"\nvalue = 10000",
        ))
        .unwrap();
        let x = c.extra_sdo.as_slice();
        assert_eq!(x.len(), 2);
        assert_eq!(x[0].drives, [true; 4]);
        assert_eq!(
            (
                x[0].write.index(),
                x[0].write.subindex(),
                x[0].write.value()
            ),
            (0x6065, 0, 10000)
        );
        assert_eq!(x[0].write.size(), SdoSize::Four);
        assert_eq!(x[1].drives, [false, true, false, true]);
        // -5 as INTEGER16 on the wire: 0xFFFB, two bytes.
        assert_eq!(
            (x[1].write.value(), x[1].write.size()),
            (0xFFFB, SdoSize::Two)
        );
        assert_eq!(x[1].sdo_type.value_of(x[1].write.value()), -5);
        let cases = [
            (
                "index = 0x6065\nsub-index = 0\ntype = \"f32\"\nvalue = 1",
                "drives.sdo[0].type = \"f32\": must be one of u8, u16, u32, i8, i16, i32",
            ),
            (
                "index = 0x6072\nsub-index = 0\ntype = \"u16\"\nvalue = 70000",
                "drives.sdo[0].value = 70000: is out of range for u16: 0 ..= 65535",
            ),
            (
                "index = 0x6072\nsub-index = 0\ntype = \"i8\"\nvalue = -129",
                "drives.sdo[0].value = -129: is out of range for i8: -128 ..= 127",
            ),
            (
                "index = 0x60C2\nsub-index = 1\ntype = \"u8\"\nvalue = 1",
                "drives.sdo[0].index = 0x60C2: is an object the start-up writes itself \
                 (pmc writes rt.period-us there)",
            ),
            (
                "index = 0x0FFF\nsub-index = 0\ntype = \"u8\"\nvalue = 1",
                "drives.sdo[0].index = 4095: must be in 4096 ..= 65535",
            ),
            (
                "index = 0x6065\nsub-index = 256\ntype = \"u8\"\nvalue = 1",
                "drives.sdo[0].sub-index = 256: must be in 0 ..= 255",
            ),
            (
                "index = 0x6065\nsub-index = 0\ntype = \"u8\"\nvalue = 1\nnodes = [9]",
                "drives.sdo[0].nodes = 9: is not the node ID of a drive of drives.node-ids",
            ),
            (
                "index = 0x6065\nsub-index = 0\ntype = \"u8\"\nvalue = 1\nnodes = []",
                "drives.sdo[0].nodes = []: names no drive",
            ),
        ];
        for (body, expected) in cases {
            let e = err(&sdo(body));
            assert!(
                e.starts_with(&format!("rt-config/cell.toml: {expected}")),
                "{body}: {e}"
            );
        }
        let e = err(&sdo(
            "index = 0x6065\nsubindex = 0\ntype = \"u8\"\nvalue = 1",
        ));
        assert!(e.contains("unknown field `subindex`"), "{e}");
    }

    #[test]
    fn one_value_or_four() {
        let c = parse(&with(
            "counts-per-rev = 131072",
            "counts-per-rev = [1, 2, 3, 4]",
        ))
        .unwrap();
        assert_eq!(c.drives.map(|d| d.units.counts_per_rev()), [1, 2, 3, 4]);
        let c = parse(&with(
            "position-limit-rad = [[-40.0, 225.0], [-190.0, 70.0], [150.0, 380.0], [-35.0, 195.0]]",
            "position-limit-rad = [-400.0, 400.0]",
        ))
        .unwrap();
        assert!(
            c.drives
                .iter()
                .all(|d| d.position_limit_rad == [-400.0, 400.0])
        );
        let e = err(&with(
            "rated-torque-nm = 1.3",
            "rated-torque-nm = [1.3, 1.3]",
        ));
        assert!(
            e.contains("one value for all four motors, or an array of four"),
            "{e}"
        );
        assert!(e.contains("rated-torque-nm"), "{e}");
    }

    #[test]
    fn unknown_key_is_an_error() {
        let e = err(&with("cpu = 1", "cpu = 1\ncpus = 2"));
        assert!(e.starts_with("rt-config/cell.toml: "), "{e}");
        assert!(e.contains("unknown field `cpus`"), "{e}");
        let e = err(&format!("{SHIPPED}\n[extra]\nx = 1\n"));
        assert!(e.contains("unknown field `extra`"), "{e}");
    }

    #[test]
    fn missing_key_is_an_error() {
        let e = err(&with("period-us = 2000\n", ""));
        assert!(e.contains("missing field `period-us`"), "{e}");
        let e = err(&with("fd = false\n", ""));
        assert!(e.contains("missing field `fd`"), "{e}");
    }

    #[test]
    fn wrong_type_is_an_error() {
        let e = err(&with("mlockall = true", "mlockall = \"yes\""));
        assert!(e.contains("mlockall") || e.contains("invalid type"), "{e}");
    }

    #[test]
    fn impossible_values_are_errors_naming_key_and_value() {
        let cases = [
            (
                ("sched-fifo-priority = 80", "sched-fifo-priority = 0"),
                "rt-config/cell.toml: rt.sched-fifo-priority = 0: must be in 1 ..= 99",
            ),
            (
                ("bitrate-bit-s = 1000000", "bitrate-bit-s = 2000000"),
                "rt-config/cell.toml: can.bitrate-bit-s = 2000000: must be in 1 ..= 1000000",
            ),
            (
                ("interface = \"vcan0\"", "interface = \"can 0\""),
                "rt-config/cell.toml: can.interface = \"can 0\": contains '/', ':', whitespace",
            ),
            (
                ("node-ids = [1, 2, 3, 4]", "node-ids = [1, 2, 3, 128]"),
                "rt-config/cell.toml: drives.node-ids[3] (psi_2R) = 128: must be in 1 ..= 127",
            ),
            (
                ("node-ids = [1, 2, 3, 4]", "node-ids = [1, 2, 3]"),
                "rt-config/cell.toml: drives.node-ids = [1, 2, 3]: needs exactly four",
            ),
            (
                ("counts-per-rev = 131072", "counts-per-rev = 0"),
                "rt-config/cell.toml: drives.counts-per-rev[0] (psi_1L) = 0: must be in 1 ..=",
            ),
            (
                (
                    "peak-torque-nm = 3.8",
                    "peak-torque-nm = [3.8, 1.0, 3.8, 3.8]",
                ),
                "rt-config/cell.toml: drives.peak-torque-nm[1] (psi_1R) = 1: must be >= rated",
            ),
            (
                ("peak-torque-nm = 3.8", "peak-torque-nm = 50.0"),
                "rt-config/cell.toml: drives.peak-torque-nm[0] (psi_1L) = 50: is more than 32.767",
            ),
            (
                ("rated-torque-nm = 1.3", "rated-torque-nm = -1.3"),
                "rt-config/cell.toml: drives.rated-torque-nm[0] (psi_1L) = -1.3: must be a finite",
            ),
            (
                ("speed-limit-rad-s = 628.3", "speed-limit-rad-s = nan"),
                "rt-config/cell.toml: drives.speed-limit-rad-s[0] (psi_1L) = NaN: must be a finite",
            ),
            (
                (
                    "heartbeat-consumer-timeout-ms = 250",
                    "heartbeat-consumer-timeout-ms = 100",
                ),
                "rt-config/cell.toml: drives.heartbeat-consumer-timeout-ms = 100: must be longer \
                 than heartbeat-producer-ms = 100",
            ),
            (
                ("heartbeat-producer-ms = 100", "heartbeat-producer-ms = 0"),
                "rt-config/cell.toml: drives.heartbeat-producer-ms = 0: must be in 1 ..= 65535",
            ),
            (
                (
                    "margin-warning-fraction = 0.2",
                    "margin-warning-fraction = 1.0",
                ),
                "rt-config/cell.toml: monitor.margin-warning-fraction = 1: must be in (0, 1)",
            ),
            (
                ("period-us = 2000", "period-us = -5"),
                "rt-config/cell.toml: rt.period-us = -5: must be in 100 ..= 1000000",
            ),
        ];
        for ((old, new), expected) in cases {
            let e = err(&with(old, new));
            assert!(
                e.starts_with(expected),
                "{new}:\n  got      {e}\n  expected {expected}"
            );
        }
    }

    #[test]
    fn position_limit_that_does_not_fit_in_counts_is_an_error() {
        // 2^17 counts per revolution: INTEGER32 holds +-16384 revolutions = +-102944 rad.
        let e = err(&with(
            "position-limit-rad = [[-40.0, 225.0], [-190.0, 70.0], [150.0, 380.0], [-35.0, 195.0]]",
            "position-limit-rad = [-200000.0, 0.0]",
        ));
        assert!(
            e.starts_with(
                "rt-config/cell.toml: drives.position-limit-rad[0] (psi_1L) = [-200000.0, 0.0]: \
                 at counts-per-rev = 131072: motor angle -200000 rad is outside"
            ),
            "{e}"
        );
        let e = err(&with(
            "position-limit-rad = [[-40.0, 225.0], [-190.0, 70.0], [150.0, 380.0], [-35.0, 195.0]]",
            "position-limit-rad = [1.0, 1.0]",
        ));
        assert!(e.contains("must be [min, max], finite, min < max"), "{e}");
    }

    #[test]
    fn duplicate_node_id_is_an_error() {
        let e = err(&with("node-ids = [1, 2, 3, 4]", "node-ids = [1, 2, 3, 2]"));
        assert_eq!(
            e,
            "rt-config/cell.toml: drives.node-ids[3] (psi_2R) = 2: is also the node ID of \
             drives.node-ids[1] (psi_1R); node IDs must be distinct"
        );
    }

    #[test]
    fn bus_overload_names_the_least_period() {
        let e = err(&with("period-us = 2000", "period-us = 1000"));
        assert_eq!(
            e,
            "rt-config/cell.toml: rt.period-us = 1000: worst-case bus load 113.8 % exceeds 70 % \
             at 1000 kbit/s classic CAN; the least period that fits is 1629 us"
        );
        assert!(matches!(
            parse(&with("period-us = 2000", "period-us = 1000")),
            Err(CellConfigLoadError::BusOverload {
                period_us: 1000,
                least_period_us: Some(1629),
                ..
            })
        ));
        // Around the least period (1629 us, which 0x60C2 cannot hold: 1629 x 10^-6 s), the
        // periods 0x60C2 holds: 1620 us (162 x 10^-5 s) overloads the bus, 1630 us fits.
        assert!(matches!(
            parse(&with("period-us = 2000", "period-us = 1620")),
            Err(CellConfigLoadError::BusOverload {
                period_us: 1620,
                ..
            })
        ));
        assert!(parse(&with("period-us = 2000", "period-us = 1630")).is_ok());
    }

    #[test]
    fn can_fd_makes_1_ms_possible() {
        let fd = with("fd = false", "fd = true");
        let c = parse(&fd.replacen("period-us = 2000", "period-us = 1000", 1)).unwrap();
        assert_eq!(
            c.can.timing,
            BusTiming::Fd {
                nominal_bit_s: 1_000_000,
                data_bit_s: 5_000_000
            }
        );
        assert!(c.can.is_fd());
        // 493.4 + 4 x 42.6 / 100 + 42.6 / 100 us of 1000 us (busload.rs's tests).
        assert!((c.bus_load.fraction - 0.495_53).abs() < 1e-9);
        let e = err(&fd.replacen("period-us = 2000", "period-us = 500", 1));
        assert!(
            e.ends_with("at 1000/5000 kbit/s CAN FD; the least period that fits is 708 us"),
            "{e}"
        );
        // The data bit rate is checked only with FD.
        let slow = fd.replacen(
            "data-bitrate-bit-s = 5000000",
            "data-bitrate-bit-s = 500000",
            1,
        );
        let e = err(&slow);
        assert!(
            e.starts_with(
                "rt-config/cell.toml: can.data-bitrate-bit-s = 500000: must be in 1000000 ..= 8000000"
            ),
            "{e}"
        );
        assert!(
            parse(&with(
                "data-bitrate-bit-s = 5000000",
                "data-bitrate-bit-s = 0"
            ))
            .is_ok()
        );
    }

    #[test]
    fn unreadable_file_names_it() {
        let e = CellConfig::load(Path::new("/nonexistent/cell.toml")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/cell.toml: cannot read: "),
            "{e}"
        );
    }
}
