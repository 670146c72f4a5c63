//! The telemetry payload: one sample per executor cycle (tick), published off the RT thread.

/// Version of [`TelemetrySample`]'s layout; bump on any change. Subscribers refuse another.
pub const TELEMETRY_SCHEMA_VERSION: u32 = 2;

/// [`TelemetrySample::path_state`]: on the schedule (or holding with no table).
pub const PATH_ON_SCHEDULE: u8 = 0;
/// Decelerating along the path to rest (a controlled stop, requested or a fault's reaction).
pub const PATH_STOPPING: u8 = 1;
/// At rest on the path, holding, power kept.
pub const PATH_STOPPED: u8 = 2;
/// Accelerating along the path back to the schedule.
pub const PATH_RESUMING: u8 = 3;
/// Running to the end of the cycle, then holding at the table's start.
pub const PATH_STOP_AT_CYCLE_END: u8 = 4;
/// A one-shot motion ended: holding at its end pose.
pub const PATH_MOTION_DONE: u8 = 5;
/// Changing speed to a new override (ramping the rate).
pub const PATH_OVERRIDE_RAMP: u8 = 6;

/// One executor cycle as the monitor and recorders see it. Plain old data, `#[repr(C)]`, no
/// pointers: it crosses process boundaries in shared memory. Motor arrays are in the order
/// psi_1L, psi_1R, psi_2L, psi_2R.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TelemetrySample {
    /// [`TELEMETRY_SCHEMA_VERSION`] of the writer.
    pub schema_version: u32,
    /// Bit flags: bit 0 table active, bit 1 drives in Operation Enabled, bit 2 quick stop,
    /// bit 3 fault latched.
    pub flags: u32,
    /// Executor tick since start (one per period).
    pub tick: u64,
    /// Id of the table in use (0: none).
    pub table_id: u64,
    /// Cycles of the table completed since it was switched in.
    pub table_cycle: u64,
    /// Time within the table's cycle of this tick's setpoint (s).
    pub t_cycle_s: f64,
    /// Commanded motor angles (rad).
    pub psi_set_rad: [f64; 4],
    /// Commanded motor speeds (rad/s).
    pub psi_dot_set_rad_s: [f64; 4],
    /// Feed-forward torques sent (N m).
    pub tau_ff_nm: [f64; 4],
    /// Drive-reported position actual 0x6064, converted (rad).
    pub psi_actual_rad: [f64; 4],
    /// Drive-reported torque actual 0x6077, converted (N m).
    pub tau_actual_nm: [f64; 4],
    /// Margin to the peak torque limit, `peak - |tau_actual|` (N m).
    pub margin_nm: [f64; 4],
    /// Peak torque limit per motor from rt-config/cell.toml (N m).
    pub peak_torque_nm: [f64; 4],
    /// Deadline overruns since start.
    pub deadline_misses: u64,
    /// Lateness of this tick's wake-up (ns).
    pub wake_latency_ns: u64,
    /// CAN frames sent since start.
    pub frames_sent: u64,
    /// CAN frames received since start.
    pub frames_received: u64,
    /// CAN write/read errors since start.
    pub can_errors: u64,
    /// Frames received that failed to decode or were unexpected, since start.
    pub bad_frames: u64,
    /// Telemetry samples the RT thread could not queue (consumer too slow), since start.
    pub telemetry_dropped: u64,
    /// CiA 402 state per drive (`Cia402State` as u8).
    pub drive_state: [u8; 4],
    /// Consecutive cycles each drive's TPDO was missing.
    pub tpdo_missing: [u8; 4],
    /// Method code of the table in use (see docs/table-format.md).
    pub method: u8,
    /// Where the playback is along the path: `PATH_ON_SCHEDULE`, `PATH_STOPPING`, ...
    pub path_state: u8,
    /// Kind of the table in use: 0 cycle, 1 one-shot motion (docs/table-format.md).
    pub table_kind: u8,
    /// Padding, zero.
    pub reserved: [u8; 5],
    /// Frequency of the table in use (Hz).
    pub frequency_hz: f64,
    /// Rate of the table's time against real time now: 1 on the schedule, the override `K`
    /// once reached, 0 stopped on the path.
    pub speed_rate: f64,
    /// The speed override the operator set (`pmc ctl override K`), 1 unless set.
    pub speed_override: f64,
    /// The path parameter of this tick's setpoint (the table's `s`; 0 for a v1 table).
    pub path_s: f64,
}
