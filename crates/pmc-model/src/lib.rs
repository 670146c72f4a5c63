//! The Peppermill Carrier's planner on its model (pmc-dynamics: kinematics and exact inverse
//! dynamics, re-exported here): paths and timing laws (`trajectory`), the four schedulers
//! (`schedule`: none, the paper's heuristic, optimal, smooth), tables from plans
//! (`table_build`) and one-shot transfers between two poses (`transfer`: move to a cycle's
//! start, park).
//!
//! Data flows robot file (pmc-config) -> `model` -> `trajectory` -> `schedule` ->
//! [`table_from_plan`] -> a pmc-table `LookupTable`; see docs/ARCHITECTURE.md. Pure code: values
//! in, values out; the only file read is a waypoint file ([`load_waypoint_cycle`]). Modules are
//! private; the public surface is this block.

mod schedule;
mod table_build;
mod trajectory;
mod transfer;

// The configuration as this crate's modules name it (`crate::config::...`).
use pmc_config as config;

/// The robot model (pmc-dynamics) as this crate's modules name it (`crate::model::...`).
mod model {
    pub use pmc_dynamics::*;

    #[cfg(test)]
    pub(crate) mod test_robot {
        use pmc_config::PmcConfig;

        /// The repository's `rt-config/pmc.toml`.
        pub fn config() -> PmcConfig {
            let path =
                std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/pmc.toml");
            PmcConfig::load(&path).expect("rt-config/pmc.toml loads")
        }
    }
}

pub use model::{
    BodyEnergy, Dynamics, ForwardKinematicsOptions, JointState, Kinematics, ModelError,
    MotorEquations, PathDynamicsPoint,
};
pub use pmc_config::{Geometry, Inertia, Payload, Pose, Robot};
pub use pmc_proto::{MOTOR_NAMES, MotorVector};
pub use schedule::{
    EVALUATION_OVERSAMPLING, Evaluation, HeuristicIteration, HeuristicResult, Interpolation,
    LegGrid, LegTiming, MIN_GRID_INTERVALS, Method, MethodDetail, Node, OptimalResult,
    OptimalSettings, PathGrid, PathTable, Peak, Plan, PlanError, PlanRequest, SAMPLES_RANGE,
    Sample, Schedule, ScheduleError, SmoothResult, SmoothSettings, TimingState,
    convex_optimal_bound, evaluate, heuristic_schedule, optimal_schedule, plan_adept, plan_cycle,
    smooth_schedule, tau_max,
};
pub use table_build::{TableBuildError, table_from_plan};
pub use trajectory::{
    Cycle, LamePath, Leg, Path, PathPoint, Polynomial4567, Reversed, SplinePath, Stationary,
    TimingLaw, WaypointLoadError, adept_cycle, load_waypoint_cycle,
};
pub use transfer::{
    ROUND_TRIP_TOLERANCE_RAD, SAME_POSE_TOLERANCE_RAD, TRANSFER_CHECK_OVERSAMPLING,
    TRANSFER_GRID_INTERVALS, TRANSFER_SPEED_FRACTION, TRANSFER_TORQUE_FRACTION, Transfer,
    TransferEnd, TransferError, TransferLimits, TransferRefusal, plan_transfer,
};
