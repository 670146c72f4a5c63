//! The Peppermill Carrier's rigid-body model: kinematics, exact inverse dynamics and forward
//! dynamics (docs/model.md).
//!
//! Pure code: values in, values out. Parameters ([`Robot`]) come from `rt-config/pmc.toml`
//! through pmc-config's `PmcConfig`; the formulas are the paper's eq. (1) and the body list of
//! `docs/model.md`. Derivatives are exact, by forward-mode automatic differentiation (num-dual).
//! The planner (pmc-model) computes its torques here, and drive-sim's physical twin (pmc-sim)
//! moves the same robot by the forward dynamics, so neither links the other.

#![forbid(unsafe_code)]

mod dynamics;
mod kinematics;

pub use dynamics::{BodyEnergy, Dynamics, MotorEquations, PathDynamicsPoint};
pub use kinematics::{ForwardKinematicsOptions, JointState, Kinematics};
pub use pmc_config::{Pose, Robot};
pub use pmc_proto::MotorVector;

/// Error of a model evaluation at a pose; it names the pose and the value at fault.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// The reach condition `|r - l| < k_i < r + l` of paper eq. (1c) fails.
    #[error(
        "pose (xC, yC, zC, phi) = ({:.6} m, {:.6} m, {:.6} m, {:.6} rad) is unreachable: \
         C-drive {drive} needs |r - l| < k{drive} < r + l, i.e. {k_min:.6} m < k{drive} < {k_max:.6} m, \
         but k{drive} = {k:.6} m", pose[0], pose[1], pose[2], pose[3]
    )]
    Unreachable {
        /// The pose.
        pose: Pose,
        /// The C-drive, 1 or 2.
        drive: u8,
        /// The distance k_i (m).
        k: f64,
        /// |r - l| (m).
        k_min: f64,
        /// r + l (m).
        k_max: f64,
    },
    /// A pose, velocity or acceleration component is NaN or infinite.
    #[error("{what} = {value:?} is not finite")]
    NotFinite {
        /// Which input.
        what: &'static str,
        /// Its value.
        value: [f64; 4],
    },
    /// The map from pose to motor angles is singular here: torques are undefined.
    #[error(
        "pose ({:.6}, {:.6}, {:.6}, {:.6}) is singular: d psi / d x has condition {cond:.3e}",
        pose[0], pose[1], pose[2], pose[3]
    )]
    Singular {
        /// The pose.
        pose: Pose,
        /// Reciprocal of the smallest pivot, relative.
        cond: f64,
    },
    /// Forward kinematics did not converge to a pose that reproduces the motor angles.
    #[error(
        "forward kinematics did not converge for psi = ({:.6}, {:.6}, {:.6}, {:.6}) rad: \
         residual {residual:.3e} rad after {iterations} Newton steps",
        psi[0], psi[1], psi[2], psi[3]
    )]
    ForwardKinematics {
        /// The motor angles.
        psi: MotorVector,
        /// Remaining |IK(x) - d| (rad or m).
        residual: f64,
        /// Newton steps taken.
        iterations: u32,
    },
}

pub(crate) fn check_finite(what: &'static str, v: &[f64; 4]) -> Result<(), ModelError> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(ModelError::NotFinite { what, value: *v })
    }
}

#[cfg(test)]
pub(crate) mod test_robot {
    use super::Robot;
    use pmc_config::PmcConfig;

    /// The reference robot, from the repository's `rt-config/pmc.toml`.
    pub fn reference() -> Robot {
        config().robot
    }

    /// The repository's `rt-config/pmc.toml`.
    pub fn config() -> PmcConfig {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/pmc.toml");
        PmcConfig::load(&path).expect("rt-config/pmc.toml loads")
    }
}
