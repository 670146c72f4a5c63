//! The real-time executor: the cyclic loop, its clock, and the lock-free hand-offs around it
//! (docs/rt.md).
//!
//! Data flows `startup` (non-RT: NMT, SDO, before the loop) -> `handoff` (tables in, lock-free)
//! -> `cycle` (the pure cyclic function: frames in, RPDOs and SYNC out) -> `runner` (the RT
//! thread: absolute deadlines, CAN I/O, overrun accounting) -> `telemetry` (SPSC queue out to a
//! non-RT publisher) -> `startup::stop_drives` (non-RT, after). `clock` is the only module that
//! reads the time; `os` holds the system calls (`unsafe`, with `handoff` the only such code).

mod clock;
mod control;
mod cycle;
mod deadline;
mod handoff;
mod heartbeat;
mod os;
mod playback;
mod port;
mod runner;
mod startup;
mod telemetry;

#[cfg(test)]
mod testkit;

pub use clock::{Clock, ManualClock, MonotonicClock};
pub use control::{
    ControlCommand, ControlOutcome, ControlReceiver, ControlSender, OVERRIDE_MIN, control_mailbox,
};
pub use cycle::{
    CycleConfig, CycleCounters, CycleInput, CycleState, DISABLE_TIMEOUT_MS, DriveId,
    ENABLE_TIMEOUT_MS, FLAG_DONE, FLAG_ENABLING, FLAG_FAULT, FLAG_OPERATION_ENABLED,
    FLAG_PATH_STOP_FAULT, FLAG_QUICK_STOP, FLAG_SETPOINT_HELD, FLAG_STOPPING, FLAG_TABLE_ACTIVE,
    FLAG_TABLE_PENDING, FLAG_TABLE_REFUSED, PathStopReason, Phase, QUICK_STOP_TIMEOUT_MS,
    REST_SPEED_TOLERANCE_RAD_S, START_POSE_TOLERANCE_RAD, StopReason, TORQUE_LIMIT_TICKS,
    TX_FRAMES, TxReport, drive_state_code,
};
pub use deadline::{DeadlineTimer, Wake};
pub use handoff::{
    SwitchRefusal, TableOffer, TableOutcome, TableReceiver, TableSender, table_mailbox,
};
pub use heartbeat::{HeartbeatSummary, run_master_heartbeat};
pub use os::{
    OsError, install_stop_signal_handlers, keep_current_thread_off, lock_all_memory,
    pin_current_thread, set_current_thread_fifo, stop_signal_flag,
};
pub use playback::{PlayMode, PlayTick, Playback, RATE_DDOT_MAX, RATE_DOT_MAX, scaled_torque};
pub use port::CanPort;
pub use runner::{
    LoopControl, LoopSummary, RX_CAPACITY, RtSetupReport, STACK_PREFAULT_BYTES, prepare_rt_thread,
    run_loop,
};
pub use startup::{
    BOOT_WAIT_MS, DriveShutdownError, DriveStartupError, DrivesStarted, SDO_TIMEOUT_MS,
    STARTUP_POLL_US, StartupSettings, start_drives, stop_drives,
};
pub use telemetry::{
    CollectingSink, LastSampleSink, TELEMETRY_QUEUE_LEN, TelemetryConsumer, TelemetryDrainStats,
    TelemetryProducer, TelemetryQueue, TelemetrySink, TelemetrySinkError, drain_telemetry,
    run_telemetry_publisher, telemetry_queue,
};
