//! Playing a table along its path at a variable rate: the speed override, the controlled stop
//! on the path (IEC 60204-1 category 2), the resume, the stop at the cycle's end and the
//! one-shot motion that holds at its end (docs/rt.md, "Playback along the path").
//!
//! The loop keeps the table's own time `tau` and its rate `r = dtau/dt` against real time. On
//! the schedule `r = 1`; the override holds `r = K`; a stop takes `r` to 0. With `s_T(tau)` the
//! table's schedule of the path parameter, the motion sent is `s(t) = s_T(tau(t))`:
//!
//! ```text
//! s_dot  = r s_T_dot(tau)
//! s_ddot = r^2 s_T_ddot(tau) + r_dot s_T_dot(tau)
//! tau_ff = a s_ddot + b s_dot^2 + c
//!        = r^2 (tau_T - c) + c + r_dot a s_T_dot          (tau_T = a s_T_ddot + b s_T_dot^2 + c)
//! psi    = psi_T(tau),  psi_dot = r psi_T_dot(tau)
//! ```
//!
//! `tau_T` is the table's own feed-forward (the planner's full inverse dynamics, equal to
//! `a s_T_ddot + b s_T_dot^2 + c` at every sample), so at `r = 1, r_dot = 0` the loop sends
//! exactly the table, and at any other rate the torque of the path dynamics. The rate moves
//! with a bounded rate of change and a bounded change of that ([`RATE_DOT_MAX`],
//! [`RATE_DDOT_MAX`]: no step in the commanded acceleration), and each period's `r_dot` is
//! scaled down, if needed, so that no motor's feed-forward leaves `[-peak, peak]`.
//!
//! Pure arithmetic on the table, no allocation, no clock: the tick comes from the caller.

#![forbid(unsafe_code)]

use crate::config::CELL_DRIVES;
use crate::table::{LookupTable, Setpoint};
use pmc_proto::table::{PathTerms, TableKind};

/// Largest `|dr/dt|` (1/s): from full speed to rest in no less than 0.25 s of ramp.
pub const RATE_DOT_MAX: f64 = 4.0;

/// Largest `|d2r/dt2|` (1/s^2): `r_dot` itself ramps over 0.1 s, so the acceleration the
/// rate adds (`r_dot s_T_dot`) never steps.
pub const RATE_DDOT_MAX: f64 = 40.0;

/// The cycle boundary tolerance of the table clock (as the loop's, relative to `T`).
const BOUNDARY_TOLERANCE: f64 = 1e-9;

/// A rate closer than this to its target is the target.
const RATE_EPS: f64 = 1e-12;

/// Where the playback is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PlayMode {
    /// On the schedule at the override (rate = override).
    OnSchedule,
    /// Changing rate to a new override.
    OverrideRamp,
    /// Decelerating along the path to rest.
    Stopping,
    /// At rest on the path (or at the table's start after a stop at the cycle's end).
    Stopped,
    /// Accelerating along the path back to the override.
    Resuming,
    /// Running to the end of the cycle, then holding at the table's start.
    StopAtCycleEnd,
    /// A one-shot motion reached its end: holding there.
    MotionDone,
}

impl PlayMode {
    /// The telemetry's `path_state` code (pmc-proto `telemetry::PATH_*`).
    pub const fn code(self) -> u8 {
        use pmc_proto::telemetry as t;
        match self {
            Self::OnSchedule => t::PATH_ON_SCHEDULE,
            Self::OverrideRamp => t::PATH_OVERRIDE_RAMP,
            Self::Stopping => t::PATH_STOPPING,
            Self::Stopped => t::PATH_STOPPED,
            Self::Resuming => t::PATH_RESUMING,
            Self::StopAtCycleEnd => t::PATH_STOP_AT_CYCLE_END,
            Self::MotionDone => t::PATH_MOTION_DONE,
        }
    }

    /// Whether the robot is held at rest (a table may switch in at the held pose).
    pub const fn at_rest(self) -> bool {
        matches!(self, Self::Stopped | Self::MotionDone)
    }
}

/// One tick of playback: what to send, and whether the tick may switch tables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlayTick {
    /// Position and speed of the tick, feed-forward of the period after it.
    pub setpoint: Setpoint,
    /// This tick starts a new cycle of a cycle table, or the robot is held at rest.
    pub boundary: bool,
    /// Time within the table (s), in `[0, T]`.
    pub t_table_s: f64,
    /// The path parameter at the setpoint (0 without path data).
    pub path_s: f64,
}

/// The playback state of the active table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Playback {
    /// Tick and unwrapped table time where the current constant rate began.
    anchor_tick: u64,
    anchor_tau: f64,
    /// The last tick played and its unwrapped table time.
    last_tick: u64,
    tau: f64,
    /// Rate now, and its rate of change over the period after `last_tick`.
    rate: f64,
    rate_dot: f64,
    /// The override the rate goes to when not stopping.
    target: f64,
    mode: PlayMode,
    cycle: u64,
}

impl Playback {
    /// A table switched in at `tick`, at rest at its start, played at `rate` (the override;
    /// 1 for a table without path data, which cannot be re-timed).
    pub fn start(tick: u64, rate: f64) -> Self {
        Self {
            anchor_tick: tick,
            anchor_tau: 0.0,
            last_tick: tick,
            tau: 0.0,
            rate,
            rate_dot: 0.0,
            target: rate,
            mode: PlayMode::OnSchedule,
            cycle: 0,
        }
    }

    /// The mode.
    pub fn mode(&self) -> PlayMode {
        self.mode
    }

    /// The rate `dtau/dt` now.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// The table's own time now (s), unwrapped: cycles completed times `T` plus the time
    /// within the cycle.
    pub fn table_time(&self) -> f64 {
        self.tau
    }

    /// Cycles of the table completed.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// A new override `k` (checked by the caller): the rate ramps to it unless stopping or
    /// stopped, where it applies on resume.
    pub fn set_override(&mut self, k: f64) {
        self.target = k;
        if matches!(self.mode, PlayMode::OnSchedule) && (k - self.rate).abs() > RATE_EPS {
            self.mode = PlayMode::OverrideRamp;
        }
    }

    /// Starts a controlled stop on the path (no change if at rest or already stopping).
    pub fn stop(&mut self) {
        if !self.mode.at_rest() {
            self.mode = PlayMode::Stopping;
        }
    }

    /// Leaves a stop (stopping or stopped) back to the schedule; whether there was one.
    /// `ramp`: accelerate along the path. Without (a table without path data, which can only
    /// be stopped at its cycle's end, at rest): at once at the override, which is then 1.
    pub fn resume(&mut self, ramp: bool) -> bool {
        if !matches!(self.mode, PlayMode::Stopping | PlayMode::Stopped) {
            return false;
        }
        if ramp {
            self.mode = PlayMode::Resuming;
        } else {
            self.rate = self.target;
            self.rate_dot = 0.0;
            self.anchor_tick = self.last_tick;
            self.anchor_tau = self.tau;
            self.mode = PlayMode::OnSchedule;
        }
        true
    }

    /// Runs to the end of the current cycle, then holds (no change if at rest).
    pub fn stop_at_cycle_end(&mut self) {
        if !self.mode.at_rest() {
            self.mode = PlayMode::StopAtCycleEnd;
        }
    }

    /// Plays `tick` of `table`: advances the table time from the last tick, handles the cycle
    /// boundary (a stop at the cycle's end holds there, a motion holds at its end), decides
    /// the rate's change over the coming period within the torque limits `peak_nm`, and
    /// returns the setpoint. `period_s` is the SYNC period.
    pub fn play(
        &mut self,
        tick: u64,
        table: &LookupTable,
        period_s: f64,
        peak_nm: &[f64; CELL_DRIVES],
    ) -> PlayTick {
        let header = table.header();
        let t_len = header.cycle_time_s;
        let motion = table.kind() == TableKind::Motion;
        let mut boundary = false;
        if tick > self.last_tick && self.mode != PlayMode::MotionDone {
            self.advance(tick, period_s);
        }
        self.last_tick = self.last_tick.max(tick);
        if motion {
            if self.tau >= t_len && self.mode != PlayMode::MotionDone {
                self.hold_at(t_len, PlayMode::MotionDone);
            }
        } else {
            let c = (self.tau / t_len + BOUNDARY_TOLERANCE).floor();
            let c = if c.is_finite() && c >= 0.0 {
                c as u64
            } else {
                0
            };
            if c != self.cycle {
                boundary = true;
                if self.mode == PlayMode::StopAtCycleEnd {
                    // Exactly at the table's start, where it is at rest (checked when asked).
                    self.hold_at(c as f64 * t_len, PlayMode::Stopped);
                }
                self.cycle = c;
            }
        }
        boundary |= self.mode.at_rest();
        self.decide_rate_dot(table, period_s, peak_nm);
        let setpoint = self.setpoint(table, period_s);
        let t_table_s = if motion {
            self.tau.clamp(0.0, t_len)
        } else {
            (self.tau - self.cycle as f64 * t_len).clamp(0.0, t_len)
        };
        let path_s = table.path_terms_at(self.tau).map_or(0.0, |p| p.s);
        PlayTick {
            setpoint,
            boundary,
            t_table_s,
            path_s,
        }
    }

    /// Holds at unwrapped table time `tau` in `mode`: rate 0.
    fn hold_at(&mut self, tau: f64, mode: PlayMode) {
        self.tau = tau;
        self.anchor_tau = tau;
        self.anchor_tick = self.last_tick;
        self.rate = 0.0;
        self.rate_dot = 0.0;
        self.mode = mode;
    }

    /// The table time at `tick`: exact from the anchor at a constant rate (`k * period` on the
    /// schedule, as a table without re-timing reads it), integrated while the rate changes.
    fn advance(&mut self, tick: u64, period_s: f64) {
        if self.rate_dot == 0.0 {
            self.tau = self.anchor_tau + (tick - self.anchor_tick) as f64 * period_s * self.rate;
        } else {
            let dt = (tick - self.last_tick) as f64 * period_s;
            let goal = self.goal();
            let mut r1 = self.rate + self.rate_dot * dt;
            // A late tick (skipped deadlines) never carries the rate past its goal.
            if (self.rate_dot > 0.0 && r1 > goal) || (self.rate_dot < 0.0 && r1 < goal) {
                r1 = goal;
            }
            self.tau += dt * 0.5 * (self.rate + r1.max(0.0));
            self.rate = r1.max(0.0);
            self.anchor_tick = tick;
            self.anchor_tau = self.tau;
        }
    }

    /// The rate the mode goes to.
    fn goal(&self) -> f64 {
        match self.mode {
            PlayMode::Stopping | PlayMode::Stopped | PlayMode::MotionDone => 0.0,
            _ => self.target,
        }
    }

    /// `r_dot` for the period after this tick: toward the goal, at most [`RATE_DOT_MAX`],
    /// changing by at most [`RATE_DDOT_MAX`] per second, arriving with `r_dot = 0`, then
    /// scaled so that every feed-forward stays within `peak_nm`.
    fn decide_rate_dot(&mut self, table: &LookupTable, period_s: f64, peak_nm: &[f64; 4]) {
        if self.mode == PlayMode::MotionDone {
            self.rate_dot = 0.0;
            return;
        }
        let goal = self.goal();
        let e = goal - self.rate;
        if e.abs() <= RATE_EPS {
            let ramping = !matches!(self.mode, PlayMode::OnSchedule | PlayMode::StopAtCycleEnd);
            if self.rate_dot != 0.0 || self.rate != goal || ramping {
                self.rate = goal;
                self.arrive();
            }
            return;
        }
        let h = period_s;
        let step = RATE_DDOT_MAX * h;
        // The rate of change from which braking by `step` a tick ends exactly at the goal:
        // n steps down from n * step cover h * step * n (n + 1) / 2.
        let n = (0.25 + 2.0 * e.abs() / (h * step)).sqrt() - 0.5;
        let v_goal = e.signum() * RATE_DOT_MAX.min(n * step);
        let mut rd = self.rate_dot + (v_goal - self.rate_dot).clamp(-step, step);
        if rd * e <= 0.0 {
            // Never away from the goal: the first step of a ramp starts it.
            rd = e.signum() * step.min(e.abs() / h);
        }
        if (rd * h).abs() > e.abs() {
            rd = e / h;
        }
        let tau_mid = self.tau + 0.5 * h * self.rate;
        if let Some(p) = table.path_terms_at(tau_mid) {
            let tau_t = table.setpoint_at(tau_mid).tau_ff;
            let lambda = torque_scale(&p, &tau_t, self.rate, rd, h, peak_nm);
            rd *= lambda;
        }
        self.rate_dot = rd;
        if rd == 0.0 {
            // Held back by the torque limit: keep the anchor exact for the next tick.
            self.anchor_tick = self.last_tick;
            self.anchor_tau = self.tau;
        }
    }

    /// The rate reached its goal: the ramp ends.
    fn arrive(&mut self) {
        self.rate_dot = 0.0;
        self.anchor_tick = self.last_tick;
        self.anchor_tau = self.tau;
        self.mode = match self.mode {
            PlayMode::Stopping => PlayMode::Stopped,
            PlayMode::Resuming | PlayMode::OverrideRamp => PlayMode::OnSchedule,
            m => m,
        };
    }

    /// The tick's setpoint: the table's position at `tau`, its speed times the rate, and the
    /// feed-forward of the period's middle from the path dynamics.
    fn setpoint(&self, table: &LookupTable, h: f64) -> Setpoint {
        let mut sp = table.command_at(self.tau, h);
        if self.rate == 1.0 && self.rate_dot == 0.0 {
            return sp; // on the schedule: exactly the table
        }
        let r_mid = (self.rate + 0.5 * self.rate_dot * h).max(0.0);
        let tau_mid = self.tau + 0.25 * h * (self.rate + r_mid);
        let at_mid = table.setpoint_at(tau_mid).tau_ff;
        for v in &mut sp.psi_dot {
            *v *= self.rate;
        }
        if let Some(p) = table.path_terms_at(tau_mid) {
            sp.tau_ff = scaled_torque(&p, &at_mid, r_mid, self.rate_dot);
        }
        sp
    }
}

/// `r^2 (tau_T - c) + c + r_dot a s_T_dot` per motor: the path dynamics' torque at rate `r`
/// changing at `r_dot`, with `tau_T` the table's torque at the same table time.
pub fn scaled_torque(
    p: &PathTerms,
    tau_t: &[f64; CELL_DRIVES],
    r: f64,
    r_dot: f64,
) -> [f64; CELL_DRIVES] {
    core::array::from_fn(|j| r * r * (tau_t[j] - p.c[j]) + p.c[j] + r_dot * p.a[j] * p.s_dot)
}

/// The largest `lambda` in [0, 1] with every motor's `|B_j + lambda r_dot A_j| <= peak_j`, for
/// `B` at the rate now and at the period's middle with the full `r_dot` (the torque is
/// monotone in `r^2` between them). `A = a s_T_dot`, `B = r^2 (tau_T - c) + c`. 1 when
/// nothing binds; 0 when a motor is already at its limit in the direction `r_dot` pushes.
fn torque_scale(
    p: &PathTerms,
    tau_t: &[f64; CELL_DRIVES],
    r: f64,
    r_dot: f64,
    h: f64,
    peak_nm: &[f64; CELL_DRIVES],
) -> f64 {
    let r_mid = (r + 0.5 * r_dot * h).max(0.0);
    let mut lambda: f64 = 1.0;
    for j in 0..CELL_DRIVES {
        let y = r_dot * p.a[j] * p.s_dot;
        for rr in [r, r_mid] {
            let b = rr * rr * (tau_t[j] - p.c[j]) + p.c[j];
            let limit = if y > 0.0 {
                (peak_nm[j] - b) / y
            } else if y < 0.0 {
                (-peak_nm[j] - b) / y
            } else {
                1.0
            };
            lambda = lambda.min(limit.max(0.0));
        }
    }
    if lambda.is_finite() { lambda } else { 0.0 }
}
