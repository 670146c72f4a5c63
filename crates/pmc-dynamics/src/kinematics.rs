//! Inverse kinematics (paper eq. 1), the bodies' positions and angles, forward kinematics.
//!
//! The position-level functions are generic over a num-dual scalar, so one implementation gives
//! values (`f64`), velocities and accelerations along a motion (`Dual2`) and Jacobians
//! (`DualSVec`), all exact.

use std::f64::consts::PI;

use nalgebra::{Matrix4, Vector4};
use num_dual::{Dual2_64, DualNum, DualSVec64};

use super::{ModelError, MotorVector, Pose, Robot, check_finite};

/// A real or dual scalar whose real part is `f64`.
pub(crate) trait Scalar: DualNum<Primitive = f64> + Copy {}
impl<T: DualNum<Primitive = f64> + Copy> Scalar for T {}

/// Number of bodies modelled as point masses (centres of mass that move).
pub(crate) const N_POINTS: usize = 9;
/// Number of rotating bodies (each about an axis of fixed direction).
pub(crate) const N_ROT: usize = 7;

/// The bodies' configuration at one pose, in scalar type `D`.
///
/// Points, in order: C-drive 1 output, arm 1, forearm 1, collar 1, C-drive 2 output, arm 2,
/// forearm 2, collar 2, Peppermill/MP. Rotations, in order: C-drive 1 output (theta1), arm 1
/// (theta1), forearm 1, C-drive 2 output (theta2), arm 2 (theta2), forearm 2, MP (phi).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Bodies<D> {
    /// C-drive outputs `d = (u1, theta1, u2, theta2)`.
    pub d: [D; 4],
    /// Centres of mass (m).
    pub points: [[D; 3]; N_POINTS],
    /// Rotation angles about each body's fixed axis (rad).
    pub angles: [D; N_ROT],
}

/// Evaluates eq. (1) and the body list at pose `x`.
pub(crate) fn bodies<D: Scalar>(robot: &Robot, x: [D; 4]) -> Result<Bodies<D>, ModelError> {
    let g = &robot.geometry;
    let [xc, yc, zc, phi] = x;
    let two_pi = 2.0 * PI;
    // Paper eq. (1d).
    let h1 = zc - phi * (g.q / two_pi);
    let h2 = zc + phi * (g.q / two_pi);
    let k1 = (yc * yc + h1 * h1).sqrt();
    let k2 = (xc * xc + h2 * h2).sqrt();
    let pose = [xc.re(), yc.re(), zc.re(), phi.re()];
    check_reach(g.r, g.l, pose, 1, k1.re())?;
    check_reach(g.r, g.l, pose, 2, k2.re())?;
    // Paper eq. (1c); atan2 where the paper writes arctan.
    let alpha1 = h1.atan2(yc);
    let alpha2 = h2.atan2(xc);
    let beta = |k: D| ((k * k + (g.r * g.r - g.l * g.l)) / (k * (2.0 * g.r))).acos();
    let theta1 = alpha1 + beta(k1);
    let theta2 = -(alpha2 + beta(k2)) + two_pi;
    let (u1, u2) = (xc, yc);
    let zero = D::zero();

    // Limb 1, in the plane x = u1.
    let (s1, c1) = (theta1.sin(), theta1.cos());
    let e1 = [u1, c1 * g.r, s1 * g.r];
    let p1 = [xc, yc, h1];
    let arm1 = [u1, c1 * g.c_arm, s1 * g.c_arm];
    let fore1 = mid(e1, p1);
    let fore1_angle = (p1[2] - e1[2]).atan2(p1[1] - e1[1]);

    // Limb 2, in the plane y = u2; e2 = (cos theta2, 0, -sin theta2).
    let (s2, c2) = (theta2.sin(), theta2.cos());
    let e2 = [c2 * g.r, u2, -s2 * g.r];
    let p2 = [xc, yc, h2];
    let arm2 = [c2 * g.c_arm, u2, -s2 * g.c_arm];
    let fore2 = mid(e2, p2);
    let fore2_angle = -(p2[2] - e2[2]).atan2(p2[0] - e2[0]);

    Ok(Bodies {
        d: [u1, theta1, u2, theta2],
        points: [
            [u1, zero, zero],
            arm1,
            fore1,
            p1,
            [zero, u2, zero],
            arm2,
            fore2,
            p2,
            [xc, yc, zc],
        ],
        angles: [
            theta1,
            theta1,
            fore1_angle,
            theta2,
            theta2,
            fore2_angle,
            phi,
        ],
    })
}

fn mid<D: Scalar>(a: [D; 3], b: [D; 3]) -> [D; 3] {
    [
        (a[0] + b[0]) * 0.5,
        (a[1] + b[1]) * 0.5,
        (a[2] + b[2]) * 0.5,
    ]
}

/// Relative margin by which k_i must stay inside the reach interval: at the boundary beta_i's
/// derivative is infinite, and the torques with it.
const REACH_MARGIN: f64 = 1e-9;

fn check_reach(r: f64, l: f64, pose: Pose, drive: u8, k: f64) -> Result<(), ModelError> {
    let (k_min, k_max) = ((r - l).abs(), r + l);
    let tol = REACH_MARGIN * k_max;
    if k.is_finite() && k > k_min + tol && k < k_max - tol {
        Ok(())
    } else {
        Err(ModelError::Unreachable {
            pose,
            drive,
            k,
            k_min,
            k_max,
        })
    }
}

/// Motor positions and speeds at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// Motor angles psi (rad).
    pub psi: MotorVector,
    /// Motor speeds psi_dot (rad/s).
    pub psi_dot: MotorVector,
    /// Motor accelerations psi_ddot (rad/s^2).
    pub psi_ddot: MotorVector,
}

/// Options of the numerical forward kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForwardKinematicsOptions {
    /// Starting pose of the Newton iteration; the solution found is the assembly mode nearest it.
    pub guess: Pose,
    /// Convergence tolerance on the C-drive outputs (m and rad).
    pub tolerance: f64,
    /// Most Newton steps.
    pub max_iterations: u32,
}

impl Default for ForwardKinematicsOptions {
    fn default() -> Self {
        Self {
            guess: [0.25, 0.30, -0.40, PI / 2.0],
            tolerance: 1e-13,
            max_iterations: 50,
        }
    }
}

/// The PMC's kinematics on the robot file's parameters: inverse kinematics (paper eq. (1)), the
/// C-drive Jacobian, joint states and forward kinematics. Implemented for [`Robot`] (whose
/// parameters pmc-config loads); import this trait to call them.
pub trait Kinematics {
    /// The C-drive Jacobian `J_C` of paper eq. (1a), `psi = J_C d` (docs/model.md on its reading).
    fn drive_jacobian(&self) -> Matrix4<f64>;

    /// `d = J_C^-1 psi`: the C-drive outputs (u1, theta1, u2, theta2) from motor angles.
    fn drive_outputs(&self, psi: &MotorVector) -> [f64; 4];

    /// `psi = J_C d`.
    fn motor_angles_from_outputs(&self, d: &[f64; 4]) -> MotorVector;

    /// Inverse kinematics, paper eq. (1): the C-drive outputs `d = (u1, theta1, u2, theta2)`.
    fn drive_outputs_at(&self, x: &Pose) -> Result<[f64; 4], ModelError>;

    /// Inverse kinematics, paper eq. (1): the motor angles `psi = J_C d` at pose `x`.
    fn inverse_kinematics(&self, x: &Pose) -> Result<MotorVector, ModelError>;

    /// Motor angles, speeds and accelerations for a pose with its first two time derivatives.
    fn joint_state(&self, x: &Pose, x_dot: &Pose, x_ddot: &Pose) -> Result<JointState, ModelError>;

    /// `d d / d x`, the Jacobian of eq. (1b) at pose `x` (exact).
    fn output_jacobian(&self, x: &Pose) -> Result<Matrix4<f64>, ModelError>;

    /// Forward kinematics: the pose whose motor angles are `psi`, by Newton's method on eq. (1).
    ///
    /// The PMC has several assembly modes; the one returned is the one Newton's method reaches
    /// from `opts.guess`, and it is verified: its inverse kinematics reproduces `psi`.
    fn forward_kinematics(
        &self,
        psi: &MotorVector,
        opts: &ForwardKinematicsOptions,
    ) -> Result<Pose, ModelError>;
}

impl Kinematics for Robot {
    fn drive_jacobian(&self) -> Matrix4<f64> {
        let g = &self.geometry;
        let (tp, pg) = (2.0 * PI / g.p, g.gear);
        Matrix4::new(
            tp, pg, 0.0, 0.0, //
            -tp, pg, 0.0, 0.0, //
            0.0, 0.0, tp, pg, //
            0.0, 0.0, -tp, pg,
        )
    }

    fn drive_outputs(&self, psi: &MotorVector) -> [f64; 4] {
        let g = &self.geometry;
        let k = g.p / (4.0 * PI);
        [
            k * (psi[0] - psi[1]),
            (psi[0] + psi[1]) / (2.0 * g.gear),
            k * (psi[2] - psi[3]),
            (psi[2] + psi[3]) / (2.0 * g.gear),
        ]
    }

    fn motor_angles_from_outputs(&self, d: &[f64; 4]) -> MotorVector {
        let j = self.drive_jacobian();
        let v = j * nalgebra::Vector4::from(*d);
        [v[0], v[1], v[2], v[3]]
    }

    fn drive_outputs_at(&self, x: &Pose) -> Result<[f64; 4], ModelError> {
        check_finite("pose", x)?;
        Ok(bodies(self, *x)?.d)
    }

    fn inverse_kinematics(&self, x: &Pose) -> Result<MotorVector, ModelError> {
        Ok(self.motor_angles_from_outputs(&self.drive_outputs_at(x)?))
    }

    fn joint_state(&self, x: &Pose, x_dot: &Pose, x_ddot: &Pose) -> Result<JointState, ModelError> {
        check_finite("pose", x)?;
        check_finite("pose velocity", x_dot)?;
        check_finite("pose acceleration", x_ddot)?;
        let xt: [Dual2_64; 4] = std::array::from_fn(|i| Dual2_64::new(x[i], x_dot[i], x_ddot[i]));
        let b = bodies(self, xt)?;
        let d = b.d.map(|v| v.re);
        let dd = b.d.map(|v| v.v1);
        let ddd = b.d.map(|v| v.v2);
        Ok(JointState {
            psi: self.motor_angles_from_outputs(&d),
            psi_dot: self.motor_angles_from_outputs(&dd),
            psi_ddot: self.motor_angles_from_outputs(&ddd),
        })
    }

    fn output_jacobian(&self, x: &Pose) -> Result<Matrix4<f64>, ModelError> {
        check_finite("pose", x)?;
        let xv: [DualSVec64<4>; 4] =
            std::array::from_fn(|i| DualSVec64::from_re(x[i]).derivative(i));
        let b = bodies(self, xv)?;
        Ok(jacobian_rows(&b.d))
    }

    fn forward_kinematics(
        &self,
        psi: &MotorVector,
        opts: &ForwardKinematicsOptions,
    ) -> Result<Pose, ModelError> {
        check_finite("motor angles", psi)?;
        let target = Vector4::from(self.drive_outputs(psi));
        // u1 = xC and u2 = yC exactly; Newton only has to find zC and phi, but the 4-D step is
        // just as cheap and keeps the code one loop.
        let mut x = opts.guess;
        x[0] = target[0];
        x[1] = target[2];
        let fail = |residual: f64, iterations: u32| ModelError::ForwardKinematics {
            psi: *psi,
            residual,
            iterations,
        };
        for it in 0..opts.max_iterations {
            let xv: [DualSVec64<4>; 4] =
                std::array::from_fn(|i| DualSVec64::from_re(x[i]).derivative(i));
            let b = bodies(self, xv).map_err(|_| fail(f64::INFINITY, it))?;
            let d = Vector4::from(b.d.map(|v| v.re));
            let r = d - target;
            // Wrap the angle residuals into (-pi, pi]: theta is defined modulo 2 pi.
            let r = Vector4::new(r[0], wrap(r[1]), r[2], wrap(r[3]));
            let res = r.amax();
            if res <= opts.tolerance {
                return Ok(x);
            }
            let j = jacobian_rows(&b.d);
            let Some(step) = j.lu().solve(&r) else {
                return Err(fail(res, it));
            };
            // Damped step: never move more than 5 cm or 0.5 rad at once.
            let scale = (0.05 / step[2].abs().max(1e-300))
                .min(0.5 / step[3].abs().max(1e-300))
                .min(1.0);
            for i in 0..4 {
                x[i] -= scale * step[i];
            }
        }
        let residual = self
            .drive_outputs_at(&x)
            .map(|d| {
                let t = target;
                (d[0] - t[0])
                    .abs()
                    .max(wrap(d[1] - t[1]).abs())
                    .max((d[2] - t[2]).abs())
                    .max(wrap(d[3] - t[3]).abs())
            })
            .unwrap_or(f64::INFINITY);
        Err(fail(residual, opts.max_iterations))
    }
}

fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

/// Rows of a Jacobian from `DualSVec<4>` values.
pub(crate) fn jacobian_rows(v: &[DualSVec64<4>; 4]) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    for (i, vi) in v.iter().enumerate() {
        let g = gradient(vi);
        for j in 0..4 {
            m[(i, j)] = g[j];
        }
    }
    m
}

/// The gradient part of a `DualSVec<4>` (zero where the value does not depend on the inputs).
pub(crate) fn gradient(v: &DualSVec64<4>) -> [f64; 4] {
    match v.eps.0.as_ref() {
        Some(m) => [m[0], m[1], m[2], m[3]],
        None => [0.0; 4],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_robot::reference;
    use proptest::prelude::*;

    /// docs/model.md spot values (model spec, "Numbers to check against").
    #[test]
    fn inverse_kinematics_matches_spec_spot_values() {
        let robot = reference();
        let cases = [
            ([0.10, 0.30, -0.40, 0.0], [0.10, 0.18790, 0.30, 6.18425]),
            ([0.40, 0.30, -0.40, PI], [0.40, 0.10840, 0.30, 6.11060]),
            (
                [0.25, 0.30, -0.375, PI / 2.0],
                [0.25, 0.24770, 0.30, 5.93730],
            ),
        ];
        for (x, want) in cases {
            let d = robot.drive_outputs_at(&x).unwrap();
            for i in 0..4 {
                // The spec prints five decimals: agreement to 1e-5 is all it can show.
                assert!(
                    (d[i] - want[i]).abs() <= 1e-5,
                    "pose {x:?}: d[{i}] = {} want {}",
                    d[i],
                    want[i]
                );
            }
        }
    }

    #[test]
    fn unreachable_pose_is_an_error_naming_it() {
        let robot = reference();
        let far = [0.25, 0.30, -0.95, 0.0];
        let err = robot.inverse_kinematics(&far).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, ModelError::Unreachable { drive: 1, .. }),
            "{msg}"
        );
        assert!(msg.contains("-0.950000"), "{msg}");
        let nan = [f64::NAN, 0.3, -0.4, 0.0];
        assert!(matches!(
            robot.inverse_kinematics(&nan),
            Err(ModelError::NotFinite { .. })
        ));
        assert!(
            robot
                .joint_state(
                    &[0.25, 0.3, -0.4, 0.0],
                    &[0.0, f64::INFINITY, 0.0, 0.0],
                    &[0.0; 4]
                )
                .is_err()
        );
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let robot = reference();
        let x = [0.21, 0.33, -0.41, 0.7];
        let j = robot.output_jacobian(&x).unwrap();
        let h = 1e-6;
        for c in 0..4 {
            let (mut xp, mut xm) = (x, x);
            xp[c] += h;
            xm[c] -= h;
            let (dp, dm) = (
                robot.drive_outputs_at(&xp).unwrap(),
                robot.drive_outputs_at(&xm).unwrap(),
            );
            for r in 0..4 {
                let fd = (dp[r] - dm[r]) / (2.0 * h);
                assert!(
                    (fd - j[(r, c)]).abs() < 1e-7,
                    "J[{r},{c}] = {} fd {fd}",
                    j[(r, c)]
                );
            }
        }
    }

    #[test]
    fn drive_outputs_invert_drive_jacobian() {
        let robot = reference();
        let d = [0.12, 0.4, 0.31, 6.0];
        let psi = robot.motor_angles_from_outputs(&d);
        let back = robot.drive_outputs(&psi);
        for i in 0..4 {
            assert!((back[i] - d[i]).abs() < 1e-12);
        }
    }

    proptest! {
        /// Forward after inverse kinematics returns the pose, over the whole workspace box.
        #[test]
        fn forward_after_inverse_returns_the_pose(
            xc in 0.05f64..0.45, yc in 0.15f64..0.45, zc in -0.50f64..-0.30, phi in -3.2f64..6.5,
        ) {
            let robot = reference();
            let x = [xc, yc, zc, phi];
            let psi = robot.inverse_kinematics(&x).unwrap();
            let back = robot.forward_kinematics(&psi, &ForwardKinematicsOptions::default()).unwrap();
            for i in 0..4 {
                prop_assert!((back[i] - x[i]).abs() < 1e-9, "x = {:?}, back = {:?}", x, back);
            }
        }
    }

    #[test]
    fn shipped_cell_limits_cover_the_workspace() {
        // The position limits were derived from the inverse kinematics over pmc.toml's
        // workspace box; check the Adept cycle's centre pose lies well inside them.
        let pmc = pmc_config::PmcConfig::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../rt-config/pmc.toml"
        )))
        .unwrap();
        let c = pmc_config::CellConfig::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../rt-config/cell.toml"
        )))
        .unwrap();
        let x = pmc.adept.centre_m;
        let psi = pmc
            .robot
            .inverse_kinematics(&[x[0], x[1], x[2], 0.0])
            .unwrap();
        for (i, d) in c.drives.iter().enumerate() {
            let [lo, hi] = d.position_limit_rad;
            assert!(
                lo + 10.0 < psi[i] && psi[i] < hi - 10.0,
                "motor {i}: {psi:?}"
            );
        }
    }
}
