//! Inverse dynamics by virtual power (equivalent to the paper's natural orthogonal complement,
//! eq. 2), the static torque, the energy, and the path dynamics `a(s), b(s), c(s)`.
//!
//! The torques are the unique `tau` with, for every motion,
//! `psi_dot . tau = sum_b [ v_b . m_b (a_b - g) + omega_b I_b omega_b_dot ]
//! + J_eq psi_dot . psi_ddot - (external power)`, i.e. `tau = (J_C dd/dx)^-T Q_x + J_eq psi_ddot`
//! with `Q_x = sum_b (dc_b/dx)^T m_b (c_b_ddot - g) + (dtheta_b/dx)^T I_b theta_b_ddot - Q_ext`.
//!
//! Body velocities and accelerations come from one second-order dual evaluation along the
//! motion; the Jacobians from one gradient evaluation at the pose.
//!
//! Forward dynamics ([`Dynamics::motor_equations`]) writes the same equations in motor
//! coordinates, `M(x) psi_ddot + h(x, x_dot) = tau`, with
//! `M = P^-T M_x P^-1 + J_eq I` (`P = dpsi/dx`, `M_x = sum_b m_b J_b^T J_b + I_b J_theta_b^T
//! J_theta_b`, symmetric positive definite) and `h = P^-T (Q_x(x, x_dot, 0) - M_x P^-1 c)`,
//! `c` the motor accelerations of the motion with `x_ddot = 0`: the torque at `psi_ddot = 0`.

use nalgebra::{Matrix4, Vector4};
use num_dual::{Dual2_64, DualSVec64};

use super::kinematics::Kinematics;
use super::kinematics::{Bodies, N_POINTS, N_ROT, bodies, gradient, jacobian_rows};
use super::{ModelError, MotorVector, Pose, Robot, check_finite};

/// Jacobians of every body coordinate with respect to the pose, at one pose.
#[derive(Debug, Clone, Copy)]
struct PoseJacobians {
    /// `dpsi/dx = J_C dd/dx`, LU-factorised lazily by the caller.
    dpsi_dx: Matrix4<f64>,
    /// `dc_b/dx`, 3 rows of 4 per point.
    points: [[[f64; 4]; 3]; N_POINTS],
    /// `dtheta_b/dx` per rotation.
    angles: [[f64; 4]; N_ROT],
}

/// `a`, `b`, `c` of the path dynamics at one path point: `tau = a s_ddot + b s_dot^2 + c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathDynamicsPoint {
    /// Inertial coefficient (N m per unit s_ddot).
    pub a: MotorVector,
    /// Velocity-product coefficient (N m per unit s_dot^2).
    pub b: MotorVector,
    /// Static torque (gravity and external wrench), N m.
    pub c: MotorVector,
}

/// Kinetic and potential energy of the whole robot at one instant (J).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyEnergy {
    /// Kinetic energy, bodies and motor sides (J).
    pub kinetic: f64,
    /// Potential energy in gravity, relative to z = 0 (J).
    pub potential: f64,
}

/// The PMC's exact inverse dynamics on the robot file's parameters (virtual power over the body
/// list of docs/model.md), the static torque, the path dynamics `a, b, c` and the energy.
/// Implemented for [`Robot`]; import this trait to call them.
pub trait Dynamics {
    /// Inverse dynamics: the motor torques (N m) that produce pose `x` with velocity `x_dot`
    /// and acceleration `x_ddot` (paper eq. 2, `tau = tau_d + tau_s`).
    fn inverse_dynamics(
        &self,
        x: &Pose,
        x_dot: &Pose,
        x_ddot: &Pose,
    ) -> Result<MotorVector, ModelError>;

    /// Static torque `tau_s` (paper eq. 2b): holding the pose at rest against gravity and the
    /// payload's external wrench.
    fn static_torque(&self, x: &Pose) -> Result<MotorVector, ModelError>;

    /// Path dynamics at one point of a path `x(s)`: with `x' = dx/ds`, `x'' = d2x/ds2`,
    /// the torques along any timing `s(t)` are `a s_ddot + b s_dot^2 + c`.
    fn path_dynamics(
        &self,
        x: &Pose,
        dx_ds: &Pose,
        d2x_ds2: &Pose,
    ) -> Result<PathDynamicsPoint, ModelError>;

    /// Kinetic and potential energy at pose `x` moving with `x_dot` (for power-balance checks).
    fn energy(&self, x: &Pose, x_dot: &Pose) -> Result<BodyEnergy, ModelError>;

    /// The equations of motion in motor coordinates at pose `x` moving with `x_dot`:
    /// `M psi_ddot + h = tau` (the module documentation gives `M` and `h`).
    fn motor_equations(&self, x: &Pose, x_dot: &Pose) -> Result<MotorEquations, ModelError>;

    /// Forward dynamics: the pose acceleration `x_ddot` that the motor torques `tau` give at
    /// pose `x` moving with `x_dot` (the inverse of [`inverse_dynamics`](Self::inverse_dynamics)).
    fn forward_dynamics(
        &self,
        x: &Pose,
        x_dot: &Pose,
        tau: &MotorVector,
    ) -> Result<Pose, ModelError> {
        let eq = self.motor_equations(x, x_dot)?;
        let psi_ddot = eq.motor_accelerations(tau, [false; 4])?;
        eq.pose_acceleration(&psi_ddot)
    }
}

/// The equations of motion in motor coordinates at one state, `M psi_ddot + h = tau`
/// ([`Dynamics::motor_equations`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorEquations {
    /// The pose the equations hold at.
    pub pose: Pose,
    /// `M`, the mass matrix in motor coordinates (kg m^2): symmetric positive definite, the
    /// motors' own inertia `J_eq` on its diagonal included.
    pub mass: Matrix4<f64>,
    /// `h`, the torque at `psi_ddot = 0`: velocity products, gravity and the payload's wrench
    /// (N m).
    pub bias: Vector4<f64>,
    /// `P = dpsi/dx`, the motor angles' Jacobian at the pose.
    pub dpsi_dx: Matrix4<f64>,
    /// `c`, the motor accelerations of the motion when `x_ddot = 0` (rad/s^2).
    pub convective: Vector4<f64>,
    /// The motor speeds `psi_dot = P x_dot` (rad/s).
    pub psi_dot: MotorVector,
}

impl MotorEquations {
    /// The motor accelerations the torques `tau` give, with the motors marked in `held` kept
    /// at `psi_ddot = 0` (a holding brake: the constraint torque it takes is not returned).
    ///
    /// Solves `M_ff psi_ddot_f = tau_f - h_f` over the free motors by Cholesky.
    pub fn motor_accelerations(
        &self,
        tau: &MotorVector,
        held: [bool; 4],
    ) -> Result<MotorVector, ModelError> {
        // The free motors' indices, in order; `n` of them.
        let mut free = [0usize; 4];
        let mut n = 0;
        for (j, &h) in held.iter().enumerate() {
            if !h {
                free[n] = j;
                n += 1;
            }
        }
        let free = &free[..n];
        let mut psi_ddot = [0.0; 4];
        if n == 0 {
            return Ok(psi_ddot);
        }
        // The free block in the top left corner, the identity below it: the Cholesky factor of
        // the whole 4 x 4 solves the free block and leaves zeros for the held rows.
        let mut mff = Matrix4::<f64>::identity();
        let mut rhs = Vector4::<f64>::zeros();
        for (a, &i) in free.iter().enumerate() {
            rhs[a] = tau[i] - self.bias[i];
            for (b, &j) in free.iter().enumerate() {
                mff[(a, b)] = self.mass[(i, j)];
            }
        }
        let Some(chol) = mff.cholesky() else {
            return Err(ModelError::Singular {
                pose: self.pose,
                cond: f64::INFINITY,
            });
        };
        let sol = chol.solve(&rhs);
        for (a, &i) in free.iter().enumerate() {
            psi_ddot[i] = sol[a];
        }
        if psi_ddot.iter().all(|v| v.is_finite()) {
            Ok(psi_ddot)
        } else {
            Err(ModelError::Singular {
                pose: self.pose,
                cond: f64::INFINITY,
            })
        }
    }

    /// The pose acceleration of motor accelerations `psi_ddot`: `x_ddot = P^-1 (psi_ddot - c)`.
    pub fn pose_acceleration(&self, psi_ddot: &MotorVector) -> Result<Pose, ModelError> {
        self.solve_p(Vector4::from(*psi_ddot) - self.convective)
    }

    /// The pose velocity of motor speeds `psi_dot`: `x_dot = P^-1 psi_dot`.
    pub fn pose_velocity(&self, psi_dot: &MotorVector) -> Result<Pose, ModelError> {
        self.solve_p(Vector4::from(*psi_dot))
    }

    /// `P^-1 rhs`, finite, or the pose is singular.
    fn solve_p(&self, rhs: Vector4<f64>) -> Result<Pose, ModelError> {
        match self.dpsi_dx.lu().solve(&rhs) {
            Some(v) if v.iter().all(|c| c.is_finite()) => Ok([v[0], v[1], v[2], v[3]]),
            _ => Err(ModelError::Singular {
                pose: self.pose,
                cond: f64::INFINITY,
            }),
        }
    }
}

/// The pieces [`Dynamics`] is built of: masses, inertias, pose Jacobians and forces of the body
/// list (private to this module).
trait BodyTerms {
    fn point_masses(&self) -> [f64; N_POINTS];

    fn rotational_inertias(&self) -> [f64; N_ROT];

    fn pose_jacobians(&self, x: &Pose) -> Result<PoseJacobians, ModelError>;

    /// Generalised force on the pose coordinates, `Q_x`, and the motor accelerations, for a
    /// motion through `x` with velocity `x_dot` and acceleration `x_ddot`.
    fn generalised_force(
        &self,
        jac: &PoseJacobians,
        x: &Pose,
        x_dot: &Pose,
        x_ddot: &Pose,
        gravity: bool,
    ) -> Result<(Vector4<f64>, Vector4<f64>), ModelError>;

    fn torques_from(
        &self,
        jac: &PoseJacobians,
        x: &Pose,
        q: Vector4<f64>,
        psi_ddot: Vector4<f64>,
    ) -> Result<MotorVector, ModelError>;
}

impl Dynamics for Robot {
    fn inverse_dynamics(
        &self,
        x: &Pose,
        x_dot: &Pose,
        x_ddot: &Pose,
    ) -> Result<MotorVector, ModelError> {
        check_finite("pose", x)?;
        check_finite("pose velocity", x_dot)?;
        check_finite("pose acceleration", x_ddot)?;
        let jac = self.pose_jacobians(x)?;
        let (q, psi_ddot) = self.generalised_force(&jac, x, x_dot, x_ddot, true)?;
        self.torques_from(&jac, x, q, psi_ddot)
    }

    fn static_torque(&self, x: &Pose) -> Result<MotorVector, ModelError> {
        self.inverse_dynamics(x, &[0.0; 4], &[0.0; 4])
    }

    fn path_dynamics(
        &self,
        x: &Pose,
        dx_ds: &Pose,
        d2x_ds2: &Pose,
    ) -> Result<PathDynamicsPoint, ModelError> {
        check_finite("path point", x)?;
        check_finite("path tangent", dx_ds)?;
        check_finite("path curvature", d2x_ds2)?;
        let jac = self.pose_jacobians(x)?;
        let zero = [0.0; 4];
        // tau is affine in x_ddot and a quadratic form in x_dot: x_dot = x' s_dot and
        // x_ddot = x' s_ddot + x'' s_dot^2 separate into the three terms exactly.
        let (qa, pa) = self.generalised_force(&jac, x, &zero, dx_ds, false)?;
        let (qb, pb) = self.generalised_force(&jac, x, dx_ds, d2x_ds2, false)?;
        let (qc, pc) = self.generalised_force(&jac, x, &zero, &zero, true)?;
        Ok(PathDynamicsPoint {
            a: self.torques_from(&jac, x, qa, pa)?,
            b: self.torques_from(&jac, x, qb, pb)?,
            c: self.torques_from(&jac, x, qc, pc)?,
        })
    }

    fn energy(&self, x: &Pose, x_dot: &Pose) -> Result<BodyEnergy, ModelError> {
        check_finite("pose", x)?;
        check_finite("pose velocity", x_dot)?;
        let xt: [Dual2_64; 4] = std::array::from_fn(|i| Dual2_64::new(x[i], x_dot[i], 0.0));
        let b = bodies(self, xt)?;
        let masses = self.point_masses();
        let inertias = self.rotational_inertias();
        let mut kinetic = 0.0;
        let mut potential = 0.0;
        for (k, p) in b.points.iter().enumerate() {
            kinetic += 0.5 * masses[k] * (p[0].v1.powi(2) + p[1].v1.powi(2) + p[2].v1.powi(2));
            potential -= masses[k] * (0..3).map(|c| self.gravity[c] * p[c].re).sum::<f64>();
        }
        for (k, a) in b.angles.iter().enumerate() {
            kinetic += 0.5 * inertias[k] * a.v1.powi(2);
        }
        let psi_dot = self.drive_jacobian() * Vector4::from(b.d.map(|v| v.v1));
        kinetic += 0.5 * self.inertia.motor_inertia * psi_dot.norm_squared();
        Ok(BodyEnergy { kinetic, potential })
    }

    fn motor_equations(&self, x: &Pose, x_dot: &Pose) -> Result<MotorEquations, ModelError> {
        check_finite("pose", x)?;
        check_finite("pose velocity", x_dot)?;
        let jac = self.pose_jacobians(x)?;
        let singular = ModelError::Singular {
            pose: *x,
            cond: f64::INFINITY,
        };
        let p_inv = jac.dpsi_dx.try_inverse().ok_or(singular)?;
        // M_x = sum_b m_b J_b^T J_b + I_b J_theta_b^T J_theta_b: the kinetic energy's matrix in
        // pose coordinates.
        let masses = self.point_masses();
        let inertias = self.rotational_inertias();
        let mut m_x = Matrix4::<f64>::zeros();
        for (k, rows) in jac.points.iter().enumerate() {
            for row in rows {
                let r = Vector4::from(*row);
                m_x += r * r.transpose() * masses[k];
            }
        }
        for (k, row) in jac.angles.iter().enumerate() {
            let r = Vector4::from(*row);
            m_x += r * r.transpose() * inertias[k];
        }
        let mass_bodies = p_inv.transpose() * m_x * p_inv;
        // Symmetric by construction; averaging removes the rounding's asymmetry so that the
        // Cholesky factor is the exact one of a symmetric matrix.
        let mass = (mass_bodies + mass_bodies.transpose()) * 0.5
            + Matrix4::identity() * self.inertia.motor_inertia;
        // Q_x and the motor accelerations of the motion with x_ddot = 0.
        let (q0, convective) = self.generalised_force(&jac, x, x_dot, &[0.0; 4], true)?;
        let bias = p_inv.transpose() * (q0 - m_x * (p_inv * convective));
        let psi_dot = jac.dpsi_dx * Vector4::from(*x_dot);
        let values = mass.iter().chain(bias.iter()).chain(convective.iter());
        if !values.copied().all(f64::is_finite) {
            return Err(singular);
        }
        Ok(MotorEquations {
            pose: *x,
            mass,
            bias,
            dpsi_dx: jac.dpsi_dx,
            convective,
            psi_dot: [psi_dot[0], psi_dot[1], psi_dot[2], psi_dot[3]],
        })
    }
}

impl BodyTerms for Robot {
    fn point_masses(&self) -> [f64; N_POINTS] {
        let i = &self.inertia;
        [
            i.cdrive_mass,
            i.arm_mass,
            i.forearm_mass,
            i.collar_mass,
            i.cdrive_mass,
            i.arm_mass,
            i.forearm_mass,
            i.collar_mass,
            i.peppermill_mass + self.payload.mass,
        ]
    }

    fn rotational_inertias(&self) -> [f64; N_ROT] {
        let i = &self.inertia;
        [
            i.cdrive_inertia,
            i.arm_inertia,
            i.forearm_inertia,
            i.cdrive_inertia,
            i.arm_inertia,
            i.forearm_inertia,
            i.peppermill_inertia,
        ]
    }

    fn pose_jacobians(&self, x: &Pose) -> Result<PoseJacobians, ModelError> {
        let xv: [DualSVec64<4>; 4] =
            std::array::from_fn(|i| DualSVec64::from_re(x[i]).derivative(i));
        let b: Bodies<DualSVec64<4>> = bodies(self, xv)?;
        let dd_dx = jacobian_rows(&b.d);
        Ok(PoseJacobians {
            dpsi_dx: self.drive_jacobian() * dd_dx,
            points: b.points.map(|p| p.map(|c| gradient(&c))),
            angles: b.angles.map(|a| gradient(&a)),
        })
    }

    fn generalised_force(
        &self,
        jac: &PoseJacobians,
        x: &Pose,
        x_dot: &Pose,
        x_ddot: &Pose,
        gravity: bool,
    ) -> Result<(Vector4<f64>, Vector4<f64>), ModelError> {
        let xt: [Dual2_64; 4] = std::array::from_fn(|i| Dual2_64::new(x[i], x_dot[i], x_ddot[i]));
        let b = bodies(self, xt)?;
        let g = if gravity { self.gravity } else { [0.0; 3] };
        let masses = self.point_masses();
        let inertias = self.rotational_inertias();
        let mut q = Vector4::zeros();
        for (k, point) in b.points.iter().enumerate() {
            for c in 0..3 {
                let f = masses[k] * (point[c].v2 - g[c]);
                for j in 0..4 {
                    q[j] += jac.points[k][c][j] * f;
                }
            }
        }
        for (k, angle) in b.angles.iter().enumerate() {
            let n = inertias[k] * angle.v2;
            for j in 0..4 {
                q[j] += jac.angles[k][j] * n;
            }
        }
        if gravity {
            // External wrench on the MP (point 8, rotation 6): it does work, so it enters
            // with the opposite sign of the inertial forces. Static like gravity, it goes to c.
            let pl = &self.payload;
            for j in 0..4 {
                for c in 0..3 {
                    q[j] -= jac.points[8][c][j] * pl.force[c];
                }
                q[j] -= jac.angles[6][j] * pl.moment_z;
            }
        }
        let psi_ddot = self.drive_jacobian() * Vector4::from(b.d.map(|v| v.v2));
        Ok((q, psi_ddot))
    }

    fn torques_from(
        &self,
        jac: &PoseJacobians,
        x: &Pose,
        q: Vector4<f64>,
        psi_ddot: Vector4<f64>,
    ) -> Result<MotorVector, ModelError> {
        let lu = jac.dpsi_dx.transpose().lu();
        let Some(t) = lu.solve(&q) else {
            return Err(ModelError::Singular {
                pose: *x,
                cond: f64::INFINITY,
            });
        };
        let tau = t + psi_ddot * self.inertia.motor_inertia;
        let out = [tau[0], tau[1], tau[2], tau[3]];
        if out.iter().all(|v| v.is_finite()) {
            Ok(out)
        } else {
            Err(ModelError::Singular {
                pose: *x,
                cond: f64::INFINITY,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector4;

    use crate::Dynamics;
    use crate::test_robot::reference;

    #[test]
    fn static_torque_at_pick_matches_spec() {
        let robot = reference();
        let tau = robot.static_torque(&[0.10, 0.30, -0.40, 0.0]).unwrap();
        // Model spec: "about (0.039, 0.047, -0.041, -0.043) N m".
        let want = [0.039, 0.047, -0.041, -0.043];
        for j in 0..4 {
            assert!((tau[j] - want[j]).abs() < 1.5e-3, "tau = {tau:?}");
        }
    }

    #[test]
    fn path_dynamics_decomposition_equals_inverse_dynamics() {
        let robot = reference();
        let x = [0.2, 0.31, -0.39, 1.0];
        let dx = [0.3, 0.05, 0.02, 3.0];
        let ddx = [-0.4, 0.1, 0.3, 0.5];
        let pd = robot.path_dynamics(&x, &dx, &ddx).unwrap();
        let (sd, sdd) = (1.7, -2.3);
        let xd = dx.map(|v| v * sd);
        let xdd: [f64; 4] = std::array::from_fn(|i| dx[i] * sdd + ddx[i] * sd * sd);
        let tau = robot.inverse_dynamics(&x, &xd, &xdd).unwrap();
        for j in 0..4 {
            let via = pd.a[j] * sdd + pd.b[j] * sd * sd + pd.c[j];
            assert!(
                (via - tau[j]).abs() <= 1e-12 * (1.0 + tau[j].abs()),
                "{via} vs {}",
                tau[j]
            );
        }
    }

    /// A state inside the Adept cycle's neighbourhood of the workspace: pose within 8 cm of the
    /// cycle's centre (phi anywhere in a turn and a half), speeds up to 2 m/s and 30 rad/s,
    /// accelerations up to 50 m/s^2 and 500 rad/s^2.
    fn state() -> impl proptest::strategy::Strategy<Value = ([f64; 4], [f64; 4], [f64; 4])> {
        use proptest::prelude::*;
        let pose = (-0.08..0.08f64, -0.08..0.08f64, -0.06..0.06f64, -3.0..6.0f64)
            .prop_map(|(a, b, c, d)| [0.25 + a, 0.30 + b, -0.40 + c, d]);
        let vel = (-2.0..2.0f64, -2.0..2.0f64, -2.0..2.0f64, -30.0..30.0f64)
            .prop_map(|(a, b, c, d)| [a, b, c, d]);
        let acc = (
            -50.0..50.0f64,
            -50.0..50.0f64,
            -50.0..50.0f64,
            -500.0..500.0f64,
        )
            .prop_map(|(a, b, c, d)| [a, b, c, d]);
        (pose, vel, acc)
    }

    fn max_abs(v: &[f64]) -> f64 {
        v.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

        /// Forward dynamics inverts inverse dynamics: x_ddot -> tau -> x_ddot again, to 1e-9
        /// of the acceleration's size.
        #[test]
        fn forward_dynamics_inverts_inverse_dynamics((x, xd, xdd) in state()) {
            let robot = reference();
            let tau = robot.inverse_dynamics(&x, &xd, &xdd).unwrap();
            let back = robot.forward_dynamics(&x, &xd, &tau).unwrap();
            let scale = max_abs(&xdd).max(1.0);
            for i in 0..4 {
                proptest::prop_assert!(
                    (back[i] - xdd[i]).abs() <= 1e-9 * scale,
                    "x_ddot {xdd:?} -> tau {tau:?} -> {back:?}"
                );
            }
        }

        /// The mass matrix is symmetric positive definite, its diagonal at least the motors'
        /// own inertia, and it gives the kinetic energy: T = psi_dot' M psi_dot / 2.
        #[test]
        fn mass_matrix_is_the_kinetic_energys((x, xd, _xdd) in state()) {
            let robot = reference();
            let eq = robot.motor_equations(&x, &xd).unwrap();
            let m = eq.mass;
            proptest::prop_assert!((m - m.transpose()).amax() <= 1e-15 * m.amax());
            proptest::prop_assert!(m.cholesky().is_some());
            for j in 0..4 {
                proptest::prop_assert!(m[(j, j)] >= robot.inertia.motor_inertia);
            }
            let w = Vector4::from(eq.psi_dot);
            let t = 0.5 * (w.transpose() * m * w)[0];
            let e = robot.energy(&x, &xd).unwrap().kinetic;
            proptest::prop_assert!((t - e).abs() <= 1e-10 * e.max(1e-12), "{t} vs {e}");
        }

        /// Held motors (brakes) do not accelerate, and the free motors' equations hold.
        #[test]
        fn held_motors_stay_and_the_free_ones_obey_their_equations(
            (x, xd, _xdd) in state(),
            held in proptest::array::uniform4(proptest::bool::ANY),
            tau in proptest::array::uniform4(-5.0..5.0f64),
        ) {
            let robot = reference();
            let eq = robot.motor_equations(&x, &xd).unwrap();
            let psi_ddot = eq.motor_accelerations(&tau, held).unwrap();
            let residual = eq.mass * Vector4::from(psi_ddot) + eq.bias - Vector4::from(tau);
            for j in 0..4 {
                if held[j] {
                    proptest::prop_assert_eq!(psi_ddot[j], 0.0);
                } else {
                    proptest::prop_assert!(residual[j].abs() <= 1e-9 * (1.0 + max_abs(&tau)));
                }
            }
        }
    }
}
