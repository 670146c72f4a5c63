//! `pmc drive-sim`: four simulated CiA 402 drives on a CAN bus (docs/drive-sim.md).
//!
//! Written from CiA 301 and CiA 402, not from the executor: it shares only the frame codec
//! (pmc-proto), the cell file's loader (pmc-config) and the socket adapter and clock (pmc-rt).
//!
//! Data flows `servo` (the PD loop on a rigid inertia) and `dictionary` (objects, PDO mapping
//! rules, abort codes) and `fault` (the injection switches) -> `drive` (one [`SimDrive`]: NMT,
//! SDO server, CiA 402 state machine, PDOs, heartbeat producer and consumer, EMCY) -> `sim` (the cell's four, one
//! [`DriveSim`]) -> `bus` (the socket loop: the only code here that touches the bus or asks the
//! clock, pmc-rt's [`pmc_rt::Clock`], for the time). Everything before `bus` is pure: frames
//! and the time in, frames out. SIGINT and SIGTERM come through pmc-rt's stop-signal flag.

mod bus;
mod dictionary;
mod drive;
mod fault;
mod servo;
mod sim;
mod twin;

pub use bus::{
    DriveSimCounts, DriveSimExit, DriveSimRunError, TICK, WRITE_RETRIES, WRITE_RETRY_PAUSE,
    exit_message, run_drive_sim,
};
pub use dictionary::{CONSUMER_HEARTBEAT_ENTRIES, PDO_MAX_ENTRIES, PdoConfig};
pub use drive::{
    ABORT_CONNECTION_DEFAULT, ConnectionLoss, DRIVE_EVENTS_MAX, DRIVE_FRAMES_MAX, DriveFrames,
    EMCY_COMMUNICATION, EMCY_FOLLOWING_ERROR, EMCY_HEARTBEAT, EMCY_PDO_LENGTH, EMCY_RPDO_TIMEOUT,
    FAULT_REACTION_TIMEOUT, INTERPOLATION_PERIOD_DEFAULT, MAX_EXTRAPOLATED_SYNCS,
    QUICK_STOP_OWN_CLOCK_AFTER, SIM_DEVICE_TYPE, SYNC_MEASURED_TOLERANCE, SimDrive, SimDriveConfig,
    SimEvent, SyncPeriod, default_sync_timeout,
};
pub use fault::{
    SIM_DEFAULT_EMCY_CODE, SimFaultParseError, SimFaultSwitch, SimFaultTrigger, SimFaults,
};
pub use servo::{SERVO_MAX_WN_T, ServoGains, ServoModel, ServoModelError, ServoPlant};
pub use sim::{DriveSim, DriveSimConfig, DriveSimConfigError, SIM_FRAMES_MAX, SimFrames};
pub use twin::{
    COULOMB_SMOOTHING_RAD_S, Friction, MotorInput, MotorState, TWIN_SUBSTEPS_DEFAULT, TwinConfig,
    TwinError, TwinPlant,
};

#[cfg(test)]
mod tests;
#[cfg(test)]
mod twin_tests;
