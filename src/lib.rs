//! Peppermill (`pmc`): planner and real-time executor for the Peppermill Carrier, a parallel
//! Schoenflies-motion pick-and-place robot driven by two cylindrical drives (C-drives).
//!
//! This root package is the `pmc` binary and the operators' tools (`cli`, `monitor`,
//! `recording`); the rest lives in one crate per boundary under `crates/` (docs/ARCHITECTURE.md,
//! "Crates"): pmc-proto (wire and file formats, no_std), pmc-config (the configuration files),
//! pmc-table (the lookup table), pmc-dynamics (the robot model), pmc-model (the planner, which
//! re-exports the model), pmc-rt (the executor), pmc-sim (the drive simulator and its physical
//! twin). This library re-exports their public surfaces, so the integration
//! tests, the benchmarks and the binary name every item in one place.

pub mod cli;
mod monitor;
mod recording;

pub use monitor::{CycleSummary, MonitorState, MotorView, PLOT_TICKS, SummaryKind, render};
pub use pmc_config::*;
pub use pmc_model::*;
pub use pmc_rt::*;
pub use pmc_sim::*;
pub use pmc_table::*;
pub use recording::{
    CAN_SCHEMA_NAME, CAN_TOPIC, FLUSH_INTERVAL_NS, PART_SUFFIX, RECORDING_PROFILE,
    RecordedCanFrame, Recording, RecordingError, RecordingStats, TELEMETRY_SCHEMA_NAME,
    TELEMETRY_TOPIC, TelemetryRecorder, can_json_schema, missed_ticks, part_path, read_recording,
    sample_from_json, sample_to_json, telemetry_json_schema,
};
