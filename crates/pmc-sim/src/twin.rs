//! The physical twin: the four simulated drives move one rigid-body PMC (docs/drive-sim.md,
//! "The physical twin").
//!
//! The robot is pmc-dynamics' model on the twin's own robot file, which may differ from the
//! planner's (a payload, heavier parts): the plant gets its physics from the model, never from
//! the commands it is sent. Its state is the pose and its velocity, `(x, x_dot)`; the motor
//! angles follow by the inverse kinematics, so no forward kinematics runs while it moves.
//!
//! Over each SYNC period every drive holds its motor torque (a zero-order hold: the drive
//! computes it once per sample); the plant integrates
//!
//! ```text
//! M(x) psi_ddot = tau_motor + tau_friction - h(x, x_dot),   x_ddot = P^-1 (psi_ddot - c)
//! tau_friction_j = -(F_c,j tanh(psi_dot_j / w) + b_j psi_dot_j),   w = COULOMB_SMOOTHING_RAD_S
//! ```
//!
//! with the classical fourth-order Runge-Kutta method, [`TWIN_SUBSTEPS_DEFAULT`] steps per
//! period. A motor whose drive does not power it is held by its brake: `psi_ddot_j = 0`, its
//! speed set to 0 when the brake closes. The plant steps on demand: the first drive to sample
//! period `n` advances it to `n`; the others read the state of `n` from a short history.
//!
//! Pure and deterministic like the drives: the step is the SYNC period of the drives' 0x60C2.

#![forbid(unsafe_code)]

use pmc_dynamics::{Dynamics, ForwardKinematicsOptions, Kinematics, ModelError};
use pmc_dynamics::{MotorVector, Pose, Robot};

/// Integrator steps per SYNC period by default: at the default 2 ms period, 0.5 ms steps.
/// The step-halving test (and docs/drive-sim.md) shows the error this leaves.
pub const TWIN_SUBSTEPS_DEFAULT: u32 = 4;

/// The speed over which Coulomb friction builds up (rad/s): `F_c tanh(psi_dot / w)`, a
/// Coulomb law without the jump at rest that a fixed-step integrator cannot take.
pub const COULOMB_SMOOTHING_RAD_S: f64 = 1.0;

/// Periods of motor states the plant keeps for drives that sample after it has moved on.
const HISTORY: usize = 16;

/// One motor's friction, on its shaft (motor side).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Friction {
    /// Coulomb friction `F_c` (N m), >= 0.
    pub coulomb_nm: f64,
    /// Viscous friction `b` (N m s/rad), >= 0.
    pub viscous_nm_s_per_rad: f64,
}

/// How the twin is built: its robot, the motors' friction, the integrator's steps per period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwinConfig {
    /// The robot the drives move (`--twin-robot`; by default the planner's).
    pub robot: Robot,
    /// Friction per motor, in motor order.
    pub friction: [Friction; 4],
    /// Runge-Kutta steps per SYNC period, >= 1.
    pub substeps: u32,
}

/// The twin cannot be built as asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TwinError {
    /// A friction value is negative or not finite.
    #[error("twin friction of motor {motor}: {name} = {value}: must be a finite number >= 0")]
    Friction {
        /// The motor's name.
        motor: &'static str,
        /// `coulomb-nm` or `viscous-nm-s`.
        name: &'static str,
        /// The value.
        value: f64,
    },
    /// The friction is too stiff for the integrator's step: it would oscillate or blow up.
    #[error(
        "twin friction of motor {motor}: F_c / w + b = {stiffness:.3e} N m s/rad is too stiff \
         for {substeps} Runge-Kutta steps of the {period_us} us period (at most {limit:.3e} with \
         the motor inertia {inertia:.3e} kg m^2): lower it or raise --twin-substeps"
    )]
    StiffFriction {
        /// The motor's name.
        motor: &'static str,
        /// `F_c / w + b` (N m s/rad).
        stiffness: f64,
        /// Its limit, `J_eq / h`.
        limit: f64,
        /// The motor inertia `J_eq` (kg m^2).
        inertia: f64,
        /// Steps per period.
        substeps: u32,
        /// The period (us).
        period_us: u64,
    },
    /// `substeps` is 0.
    #[error("--twin-substeps = 0: the twin needs at least one integrator step per period")]
    NoSubsteps,
    /// The power-on motor angles are no pose of the twin's robot.
    #[error(
        "the power-on motor angles ({:.6}, {:.6}, {:.6}, {:.6}) rad are no pose of the twin's \
         robot: {source}; power the drives on at a pose (--start-at-table, --position-rad) or \
         use --plant ideal", psi[0], psi[1], psi[2], psi[3]
    )]
    StartPose {
        /// The motor angles.
        psi: MotorVector,
        /// Why.
        source: ModelError,
    },
}

/// What a drive applies to its motor over the coming period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MotorInput {
    /// The power stage applies this motor torque (N m).
    Torque(f64),
    /// Power stage off, holding brake closed.
    Held,
}

/// One motor's state at one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorState {
    /// Angle (rad).
    pub psi: f64,
    /// Speed (rad/s).
    pub psi_dot: f64,
}

/// The physical twin (see the module documentation).
#[derive(Debug, Clone)]
pub struct TwinPlant {
    cfg: TwinConfig,
    x: Pose,
    x_dot: Pose,
    inputs: [MotorInput; 4],
    /// Periods integrated so far.
    steps: u64,
    /// Motor states of the last [`HISTORY`] samples, indexed by `sample % HISTORY`.
    history: [[MotorState; 4]; HISTORY],
    /// Set when the model failed (the robot left its workspace or hit a singular pose): the
    /// robot stands still from then on, as against a mechanical stop.
    stopped: Option<ModelError>,
    stop_reported: bool,
}

impl TwinConfig {
    /// Checks the friction and the step count against the SYNC period `period_s`: each
    /// motor's friction slope `F_c / w + b` must stay below `J_eq / h` (`h` the step), where
    /// the step is well inside the Runge-Kutta method's stability region.
    pub fn validate(&self, period_s: f64) -> Result<(), TwinError> {
        if self.substeps == 0 {
            return Err(TwinError::NoSubsteps);
        }
        let h = period_s / f64::from(self.substeps);
        let inertia = self.robot.inertia.motor_inertia;
        for (j, f) in self.friction.iter().enumerate() {
            let motor = pmc_proto::MOTOR_NAMES[j];
            for (name, value) in [
                ("coulomb-nm", f.coulomb_nm),
                ("viscous-nm-s", f.viscous_nm_s_per_rad),
            ] {
                if !(value.is_finite() && value >= 0.0) {
                    return Err(TwinError::Friction { motor, name, value });
                }
            }
            let stiffness = f.coulomb_nm / COULOMB_SMOOTHING_RAD_S + f.viscous_nm_s_per_rad;
            let limit = inertia / h;
            if stiffness > limit {
                return Err(TwinError::StiffFriction {
                    motor,
                    stiffness,
                    limit,
                    inertia,
                    substeps: self.substeps,
                    period_us: (period_s * 1e6).round() as u64,
                });
            }
        }
        Ok(())
    }
}

impl TwinPlant {
    /// The twin at rest at motor angles `psi` (the drives' power-on positions), brakes closed.
    /// The pose is the forward kinematics' solution nearest the Adept cycle's centre.
    pub fn new(cfg: TwinConfig, psi: MotorVector) -> Result<Self, TwinError> {
        let x = cfg
            .robot
            .forward_kinematics(&psi, &ForwardKinematicsOptions::default())
            .map_err(|source| TwinError::StartPose { psi, source })?;
        let state = psi.map(|p| MotorState {
            psi: p,
            psi_dot: 0.0,
        });
        Ok(Self {
            cfg,
            x,
            x_dot: [0.0; 4],
            inputs: [MotorInput::Held; 4],
            steps: 0,
            history: [state; HISTORY],
            stopped: None,
            stop_reported: false,
        })
    }

    /// Periods integrated so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Motor `motor`'s state at sample `n`: the plant first advances to `n` (by periods of
    /// `period_s`); a sample it has already passed is read from its history (the oldest kept
    /// if it is older than that).
    pub fn sample(&mut self, motor: usize, n: u64, period_s: f64) -> MotorState {
        while self.steps < n {
            self.step(period_s);
        }
        let oldest = self.steps.saturating_sub(HISTORY as u64 - 1);
        let n = n.clamp(oldest, self.steps);
        self.history[(n % HISTORY as u64) as usize][motor]
    }

    /// Sets what drive `motor` applies from now on.
    pub fn set_input(&mut self, motor: usize, input: MotorInput) {
        self.inputs[motor] = input;
    }

    /// The model error that stopped the robot, once (for the log).
    pub fn take_stop(&mut self) -> Option<ModelError> {
        if self.stop_reported {
            return None;
        }
        let e = self.stopped?;
        self.stop_reported = true;
        Some(e)
    }

    /// Kinetic plus potential energy now (J).
    pub fn energy(&self) -> Result<f64, ModelError> {
        let e = self.cfg.robot.energy(&self.x, &self.x_dot)?;
        Ok(e.kinetic + e.potential)
    }

    /// Integrates one period of `period_s` with the inputs held, and records the motors'
    /// state at its end.
    pub fn step(&mut self, period_s: f64) {
        let held = self.inputs.map(|i| i == MotorInput::Held);
        if self.stopped.is_none() && !held.iter().all(|&h| h) {
            if let Err(e) = self.integrate(period_s, held) {
                self.stopped = Some(e);
                self.x_dot = [0.0; 4];
            }
        } else {
            self.x_dot = [0.0; 4];
        }
        self.steps += 1;
        let state = self.motor_states();
        self.history[(self.steps % HISTORY as u64) as usize] = state;
    }

    /// The motor states at the present pose (the last recorded ones if the model fails here,
    /// which a stopped plant never does: it stands at its last good pose).
    fn motor_states(&self) -> [MotorState; 4] {
        let robot = &self.cfg.robot;
        let js = robot.joint_state(&self.x, &self.x_dot, &[0.0; 4]);
        match js {
            Ok(js) => std::array::from_fn(|j| MotorState {
                psi: js.psi[j],
                psi_dot: js.psi_dot[j],
            }),
            Err(_) => self.history[(self.steps.wrapping_sub(1) % HISTORY as u64) as usize],
        }
    }

    fn integrate(&mut self, period_s: f64, held: [bool; 4]) -> Result<(), ModelError> {
        // A brake closing stops its motor at once: its speed becomes 0, the others keep theirs.
        if held.iter().any(|&h| h) {
            let eq = self.cfg.robot.motor_equations(&self.x, &self.x_dot)?;
            let mut psi_dot = eq.psi_dot;
            for j in 0..4 {
                if held[j] {
                    psi_dot[j] = 0.0;
                }
            }
            self.x_dot = eq.pose_velocity(&psi_dot)?;
        }
        let h = period_s / f64::from(self.cfg.substeps);
        for _ in 0..self.cfg.substeps {
            self.rk4_step(h, held)?;
        }
        if (self.x.iter().chain(&self.x_dot)).all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(ModelError::NotFinite {
                what: "twin pose",
                value: self.x,
            })
        }
    }

    /// One classical Runge-Kutta step of `h` on `(x, x_dot)`.
    fn rk4_step(&mut self, h: f64, held: [bool; 4]) -> Result<(), ModelError> {
        let (x0, v0) = (self.x, self.x_dot);
        let at = |x: &Pose, k: &Pose, s: f64| -> Pose { std::array::from_fn(|i| x[i] + s * k[i]) };
        let a1 = self.acceleration(&x0, &v0, held)?;
        let (x2, v2) = (at(&x0, &v0, h / 2.0), at(&v0, &a1, h / 2.0));
        let a2 = self.acceleration(&x2, &v2, held)?;
        let (x3, v3) = (at(&x0, &v2, h / 2.0), at(&v0, &a2, h / 2.0));
        let a3 = self.acceleration(&x3, &v3, held)?;
        let (x4, v4) = (at(&x0, &v3, h), at(&v0, &a3, h));
        let a4 = self.acceleration(&x4, &v4, held)?;
        for i in 0..4 {
            self.x[i] = x0[i] + h / 6.0 * (v0[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]);
            self.x_dot[i] = v0[i] + h / 6.0 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]);
        }
        Ok(())
    }

    /// `x_ddot` at `(x, x_dot)` with the held inputs and the friction.
    fn acceleration(&self, x: &Pose, x_dot: &Pose, held: [bool; 4]) -> Result<Pose, ModelError> {
        let eq = self.cfg.robot.motor_equations(x, x_dot)?;
        let tau: MotorVector = std::array::from_fn(|j| {
            let f = &self.cfg.friction[j];
            let w = eq.psi_dot[j];
            let friction =
                -(f.coulomb_nm * (w / COULOMB_SMOOTHING_RAD_S).tanh() + f.viscous_nm_s_per_rad * w);
            match self.inputs[j] {
                MotorInput::Torque(t) => t + friction,
                MotorInput::Held => 0.0,
            }
        });
        let psi_ddot = eq.motor_accelerations(&tau, held)?;
        eq.pose_acceleration(&psi_ddot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmc_config::PmcConfig;

    fn robot() -> Robot {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/pmc.toml");
        PmcConfig::load(&path)
            .expect("rt-config/pmc.toml loads")
            .robot
    }

    fn twin(robot: Robot, substeps: u32, x: Pose, x_dot: Pose) -> TwinPlant {
        let psi = robot.inverse_kinematics(&x).unwrap();
        let cfg = TwinConfig {
            robot,
            friction: [Friction::default(); 4],
            substeps,
        };
        let mut t = TwinPlant::new(cfg, psi).unwrap();
        t.x_dot = x_dot;
        for j in 0..4 {
            t.set_input(j, MotorInput::Torque(0.0));
        }
        t
    }

    const CENTRE: Pose = [0.25, 0.30, -0.40, 0.0];
    /// 1 cm/s, -0.5 cm/s and 0.4 cm/s and half a turn a second: over 10 s the robot drifts
    /// 10 cm at most and turns its plate 2.5 times, inside the workspace.
    const DRIFT: Pose = [0.01, -0.005, 0.004, std::f64::consts::PI];
    const PERIOD_S: f64 = 0.002;

    #[test]
    fn starts_at_the_power_on_angles_at_rest() {
        let r = robot();
        let x = [0.10, 0.30, -0.40, 0.0];
        let psi = r.inverse_kinematics(&x).unwrap();
        let cfg = TwinConfig {
            robot: r,
            friction: [Friction::default(); 4],
            substeps: TWIN_SUBSTEPS_DEFAULT,
        };
        let mut t = TwinPlant::new(cfg, psi).unwrap();
        for j in 0..4 {
            let s = t.sample(j, 0, PERIOD_S);
            assert_eq!((s.psi, s.psi_dot), (psi[j], 0.0));
        }
        // Brakes closed: ten periods later nothing has moved, gravity or not.
        let s = t.sample(1, 10, PERIOD_S);
        assert_eq!(t.steps(), 10);
        assert!((s.psi - psi[1]).abs() < 1e-12 && s.psi_dot == 0.0);
    }

    #[test]
    fn a_start_that_is_no_pose_is_an_error_naming_the_angles() {
        let cfg = TwinConfig {
            robot: robot(),
            friction: [Friction::default(); 4],
            substeps: 4,
        };
        let e = TwinPlant::new(cfg, [1e6; 4]).unwrap_err();
        assert!(matches!(e, TwinError::StartPose { .. }), "{e}");
        assert!(e.to_string().contains("1000000.000000"), "{e}");
    }

    /// Relative change of the energy over 10 s of free motion (no gravity, friction, torque).
    fn energy_drift(substeps: u32) -> f64 {
        let mut r = robot();
        r.gravity = [0.0; 3];
        let mut t = twin(r, substeps, CENTRE, DRIFT);
        let e0 = t.energy().unwrap();
        for _ in 0..(10.0 / PERIOD_S) as usize {
            t.step(PERIOD_S);
        }
        assert!(t.stopped.is_none(), "{:?}", t.stopped);
        (t.energy().unwrap() - e0).abs() / e0
    }

    /// The integrator's stated error (docs/drive-sim.md): at the default 4 steps of the 2 ms
    /// period, free motion keeps its energy within 1e-9 over 10 s.
    #[test]
    fn free_motion_conserves_energy_over_10_s() {
        let drift = energy_drift(TWIN_SUBSTEPS_DEFAULT);
        eprintln!("relative energy drift over 10 s: {drift:e}");
        assert!(drift < 1e-9, "energy drift {drift:e}");
    }

    /// With gravity and every brake open, the robot falls: potential energy turns into kinetic
    /// energy and their sum stays (to 1e-9 of the kinetic energy gained) until it nears the
    /// edge of its workspace.
    #[test]
    fn a_falling_robot_trades_potential_for_kinetic_energy() {
        let mut t = twin(robot(), TWIN_SUBSTEPS_DEFAULT, CENTRE, [0.0; 4]);
        let e0 = t.energy().unwrap();
        for _ in 0..(0.1 / PERIOD_S) as usize {
            t.step(PERIOD_S);
        }
        assert!(t.stopped.is_none(), "{:?}", t.stopped);
        let kinetic = t.cfg.robot.energy(&t.x, &t.x_dot).unwrap().kinetic;
        let error = (t.energy().unwrap() - e0).abs();
        eprintln!(
            "fell {} m; kinetic {kinetic} J, energy error {error:e} J",
            CENTRE[2] - t.x[2]
        );
        assert!(CENTRE[2] - t.x[2] > 0.01, "it did not fall: z = {}", t.x[2]);
        assert!(
            error < 1e-9 * kinetic,
            "energy error {error:e} J of {kinetic} J"
        );
    }

    /// The pose after 0.2 s of motion under constant torques and gravity, at `substeps`.
    fn state_after(substeps: u32) -> Pose {
        let mut t = twin(robot(), substeps, CENTRE, DRIFT);
        let tau = [0.05, -0.03, 0.02, 0.04];
        for (j, v) in tau.iter().enumerate() {
            t.set_input(j, MotorInput::Torque(*v));
        }
        for _ in 0..(0.2 / PERIOD_S) as usize {
            t.step(PERIOD_S);
        }
        assert!(t.stopped.is_none(), "{:?}", t.stopped);
        t.x
    }

    /// Halving the step divides the error by about 2^4 = 16 (a fourth-order method in its
    /// asymptotic range), and the default step's error is far below a count of the encoder.
    #[test]
    fn halving_the_step_shows_fourth_order_and_a_small_error() {
        let (a, b, c) = (state_after(2), state_after(4), state_after(8));
        let d = |p: &Pose, q: &Pose| (0..4).map(|i| (p[i] - q[i]).abs()).fold(0.0, f64::max);
        let (e_coarse, e_default) = (d(&a, &b), d(&b, &c));
        let ratio = e_coarse / e_default;
        eprintln!("errors {e_coarse:e} (2 steps), {e_default:e} (4 steps): ratio {ratio}");
        assert!((10.0..26.0).contains(&ratio), "error ratio {ratio}");
        // 131072 counts a turn on motors geared 30:1 and leads of 20 mm: a count is about
        // 1.5e-7 m at the output; the default step's error is well below it.
        assert!(e_default < 1e-9, "error at the default step {e_default:e}");
    }

    #[test]
    fn friction_slows_a_free_motor_and_stiff_friction_is_refused() {
        let r = robot();
        let mut cfg = TwinConfig {
            robot: r,
            friction: [Friction {
                coulomb_nm: 0.01,
                viscous_nm_s_per_rad: 1e-4,
            }; 4],
            substeps: TWIN_SUBSTEPS_DEFAULT,
        };
        assert!(cfg.validate(PERIOD_S).is_ok());
        let mut no_g = r;
        no_g.gravity = [0.0; 3];
        let mut plain = twin(no_g, 4, CENTRE, DRIFT);
        let mut rubbing = twin(no_g, 4, CENTRE, DRIFT);
        rubbing.cfg.friction = cfg.friction;
        for _ in 0..250 {
            plain.step(PERIOD_S);
            rubbing.step(PERIOD_S);
        }
        let (e_plain, e_rubbing) = (plain.energy().unwrap(), rubbing.energy().unwrap());
        assert!(e_rubbing < 0.9 * e_plain, "{e_rubbing} vs {e_plain}");
        cfg.friction[2].coulomb_nm = 10.0;
        let e = cfg.validate(PERIOD_S).unwrap_err();
        assert!(
            matches!(
                e,
                TwinError::StiffFriction {
                    motor: "psi_2L",
                    ..
                }
            ),
            "{e}"
        );
        cfg.friction[2].coulomb_nm = -1.0;
        assert!(matches!(
            cfg.validate(PERIOD_S).unwrap_err(),
            TwinError::Friction {
                name: "coulomb-nm",
                ..
            }
        ));
    }

    #[test]
    fn a_held_motor_stands_while_the_others_move() {
        let mut t = twin(robot(), 4, CENTRE, DRIFT);
        t.set_input(2, MotorInput::Held);
        let (before, other_before) = (t.sample(2, 0, PERIOD_S).psi, t.sample(0, 0, PERIOD_S).psi);
        let after = t.sample(2, 100, PERIOD_S);
        assert!(
            (after.psi - before).abs() < 1e-9,
            "{} -> {}",
            before,
            after.psi
        );
        assert!(after.psi_dot.abs() < 1e-9, "{}", after.psi_dot);
        let other = t.sample(0, 100, PERIOD_S).psi;
        assert!(
            (other - other_before).abs() > 1e-3,
            "{other_before} -> {other}"
        );
    }

    #[test]
    fn leaving_the_workspace_stops_the_robot_and_says_so_once() {
        let mut t = twin(robot(), 4, CENTRE, [2.0, 0.0, 0.0, 0.0]);
        for _ in 0..500 {
            t.step(PERIOD_S);
        }
        let e = t.take_stop().expect("the robot left the workspace");
        assert!(matches!(e, ModelError::Unreachable { .. }), "{e}");
        assert!(t.take_stop().is_none());
        let s = t.sample(0, t.steps(), PERIOD_S);
        assert_eq!(s.psi_dot, 0.0);
    }
}
