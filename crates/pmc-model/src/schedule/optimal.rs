//! The exactly optimal schedule: the least peak torque `B` over all timings of the path that take
//! the cycle time `T`, at rest at the start and end of every leg.
//!
//! On a uniform grid in `s` with `x = s_dot^2` and `u = s_ddot` (constant per interval,
//! `x_{k+1} = x_k + 2 ds u_k`), every torque row `|a_j u_k + b_j x_k + c_j| <= B w_j` is linear
//! in `(u_k, x_k)`. For a bound `B`, time-optimal path parameterisation by reachability analysis
//! (TOPP-RA, Pham & Pham 2018) gives the least time `T_min(B)`: a backward pass computes the
//! controllable sets `[0, hi_k]` (one two-variable LP per stage), a greedy forward pass takes the
//! largest admissible `u_k`. `T_min` is non-increasing in `B`; the bound is bracketed between the
//! static holding torque and a doubled upper bound, then found by the Illinois method until
//! `sum of T_min(B) = T`. The fast profile lands exactly on `T` by a uniform time scaling
//! `x -> x / k^2`, which keeps the peak under `B`: `tau = tau_fast / k^2 + (1 - 1/k^2) c`.

use super::grid::{LegGrid, PathGrid};
use super::{Interpolation, LegTiming, Node, Schedule};
use crate::model::PathDynamicsPoint;

/// Largest `s_dot^2` a stage may take (`s_dot = 10^4 / s`): a numerical stand-in for infinity.
const X_CAP: f64 = 1e8;

/// Error of the optimal (and smooth) scheduler.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// No bound lets the robot cover the path in the requested time (up to a huge bound).
    #[error(
        "no timing covers the path in {cycle_time_s} s: even a peak torque of {bound_nm:.3e} N m \
         needs {t_min_s:.6} s"
    )]
    TooShort {
        /// Requested cycle time (s).
        cycle_time_s: f64,
        /// The largest bound tried (N m).
        bound_nm: f64,
        /// The least time at that bound (s).
        t_min_s: f64,
    },
    /// The cycle time is not a positive finite number.
    #[error("cycle time {0} s is not a positive finite number")]
    BadCycleTime(f64),
    /// The weights are not positive finite numbers.
    #[error("torque weights {0:?} must be positive finite numbers")]
    BadWeights([f64; 4]),
    /// The smooth scheduler's torque-rate limit is not a positive finite number.
    #[error("torque-rate limit {0} N m/s must be a positive finite number")]
    BadRateLimit(f64),
    /// The constraints admit no timing of the requested cycle time.
    #[error("no timing meets the torque and torque-rate limits in the requested cycle time")]
    Infeasible,
    /// The convex solver failed.
    #[error("convex solver: {0}")]
    Solver(String),
}

/// A linear function `c0 + c1 x`: a bound on `u` at stage `x`.
#[derive(Debug, Clone, Copy, Default)]
struct Line {
    c0: f64,
    c1: f64,
}

impl Line {
    #[inline]
    fn at(self, x: f64) -> f64 {
        self.c0 + self.c1 * x
    }
}

/// The constraints of one stage for one bound: lower and upper bounds on `u` linear in `x`, and
/// an interval of `x` from rows that do not involve `u` (zero-inertia points).
struct Stage {
    lower: [Line; 9],
    upper: [Line; 9],
    n: usize,
    x_min: f64,
    x_max: f64,
}

impl Stage {
    /// Rows for bound `bound` on interval `[s_k, s_k+1]` with path dynamics `p` at its start and
    /// `q` at its end, and the band `0 <= x + 2 ds u <= hi_next`. The rows hold at both ends
    /// (TOPP-RA's first-order interpolation scheme): at `s_k` with `(u, x)`, at `s_k+1` with
    /// `(u, x + 2 ds u)`, the state the interval ends in. Collocating at the start alone lets the
    /// profile chatter and the torque overshoot the bound just before every node.
    fn new(
        p: &PathDynamicsPoint,
        q: &PathDynamicsPoint,
        bound: f64,
        w: &[f64; 4],
        ds: f64,
        hi_next: f64,
    ) -> Self {
        let two_ds = 2.0 * ds;
        let mut st = Stage {
            lower: [Line::default(); 9],
            upper: [Line::default(); 9],
            n: 1,
            x_min: 0.0,
            x_max: X_CAP,
        };
        st.lower[0] = Line {
            c0: 0.0,
            c1: -1.0 / two_ds,
        };
        st.upper[0] = Line {
            c0: hi_next / two_ds,
            c1: -1.0 / two_ds,
        };
        let amax = p.a.iter().chain(&q.a).fold(0.0f64, |m, v| m.max(v.abs()));
        for r in 0..8 {
            let j = r % 4;
            // Row r < 4: start of the interval; r >= 4: its end, where x' = x + 2 ds u.
            let (a, b, c) = if r < 4 {
                (p.a[j], p.b[j], p.c[j])
            } else {
                (q.a[j] + two_ds * q.b[j], q.b[j], q.c[j])
            };
            let lim = bound * w[j];
            if a.abs() <= 1e-13 * amax || a == 0.0 {
                // u drops out: -lim <= b x + c <= lim bounds x alone.
                if b > 0.0 {
                    st.x_max = st.x_max.min((lim - c) / b);
                    st.x_min = st.x_min.max((-lim - c) / b);
                } else if b < 0.0 {
                    st.x_max = st.x_max.min((-lim - c) / b);
                    st.x_min = st.x_min.max((lim - c) / b);
                } else if c.abs() > lim {
                    st.x_max = -1.0; // infeasible at any speed
                }
                continue;
            }
            // -lim - c <= a u + b x <= lim - c, divided by a (flipping for a < 0).
            let lo = Line {
                c0: (-lim - c) / a,
                c1: -b / a,
            };
            let hi = Line {
                c0: (lim - c) / a,
                c1: -b / a,
            };
            let (l, u) = if a > 0.0 { (lo, hi) } else { (hi, lo) };
            st.lower[st.n] = l;
            st.upper[st.n] = u;
            st.n += 1;
        }
        st
    }

    /// `(max lower, its slope, min upper, its slope, scale)` at `x`; `scale` is the size of the
    /// terms the two active lines sum, the yardstick of their rounding error.
    #[inline]
    fn envelope(&self, x: f64) -> (f64, f64, f64, f64, f64) {
        let (mut lo, mut lo_s, mut lo_m) = (f64::NEG_INFINITY, 0.0, 0.0);
        let (mut up, mut up_s, mut up_m) = (f64::INFINITY, 0.0, 0.0);
        for k in 0..self.n {
            let (l, u) = (self.lower[k], self.upper[k]);
            let lv = l.at(x);
            if lv > lo {
                lo = lv;
                lo_s = l.c1;
                lo_m = l.c0.abs() + (l.c1 * x).abs();
            }
            let uv = u.at(x);
            if uv < up {
                up = uv;
                up_s = u.c1;
                up_m = u.c0.abs() + (u.c1 * x).abs();
            }
        }
        (lo, lo_s, up, up_s, lo_m + up_m)
    }

    /// The largest feasible `x`, or `None` if the stage admits none. `g(x) = min upper - max
    /// lower` is concave and piecewise linear; Newton steps from the right on a supporting pair
    /// of lines never overshoot its largest root and end in a few steps.
    fn max_x(&self) -> Option<f64> {
        let (x_lo, mut x) = (self.x_min.max(0.0), self.x_max);
        if !(x >= x_lo) {
            return None;
        }
        for _ in 0..200 {
            let (lo, lo_s, up, up_s, scale) = self.envelope(x);
            let g = up - lo;
            // Feasible up to the rounding of the two lines' terms (they cancel near a root).
            if g >= -1e-12 * scale {
                return Some(x);
            }
            let slope = up_s - lo_s;
            if slope >= 0.0 {
                return None; // g < 0 here and to the left
            }
            let next = x - g / slope;
            if next < x_lo - 1e-15 * (1.0 + x_lo.abs()) {
                return None;
            }
            if next.max(x_lo) == x {
                // The step is below x's resolution: x is the root to within rounding.
                return (g >= -1e-9 * scale).then_some(x);
            }
            x = next.max(x_lo);
        }
        None
    }
}

/// Reusable buffers of one leg's TOPP-RA pass.
#[derive(Debug, Clone, Default)]
pub(crate) struct LegProfile {
    /// Upper ends of the controllable sets.
    hi: Vec<f64>,
    /// `x = s_dot^2` at the grid points.
    pub x: Vec<f64>,
    /// `u = s_ddot` on each interval.
    pub u: Vec<f64>,
}

/// TOPP-RA on one leg for bound `bound`: the least time, with the profile left in `prof`;
/// `None` if the bound is infeasible.
pub(crate) fn topp_ra(
    leg: &LegGrid,
    bound: f64,
    w: &[f64; 4],
    prof: &mut LegProfile,
) -> Option<f64> {
    topp_ra_capped(leg, bound, w, None, prof)
}

/// [`topp_ra`] with an optional cap on `x = s_dot^2` at every grid point (`x_cap[k]` at `s_k`,
/// `n + 1` values, each `>= 0`, not NaN): a speed limit. The cap joins the stage's interval of
/// `x`, so the controllable sets are `[0, min(hi_k, x_cap[k])]` and the forward pass stays below
/// it; with `u` constant per interval, `x` is linear in `s` between points, so a cap constant
/// in `s` holds between them too. `None` leaves every stage exactly as [`topp_ra`] builds it.
pub(crate) fn topp_ra_capped(
    leg: &LegGrid,
    bound: f64,
    w: &[f64; 4],
    x_cap: Option<&[f64]>,
    prof: &mut LegProfile,
) -> Option<f64> {
    let n = leg.intervals();
    debug_assert!(x_cap.is_none_or(|c| c.len() == n + 1));
    prof.hi.clear();
    prof.hi.resize(n + 1, 0.0);
    prof.x.clear();
    prof.x.resize(n + 1, 0.0);
    prof.u.clear();
    prof.u.resize(n, 0.0);
    // Backward: controllable sets K_k = [0, hi_k], K_n = {0}.
    for k in (0..n).rev() {
        let mut st = Stage::new(
            &leg.points[k],
            &leg.points[k + 1],
            bound,
            w,
            leg.ds,
            prof.hi[k + 1],
        );
        if let Some(c) = x_cap {
            st.x_max = st.x_max.min(c[k]);
        }
        prof.hi[k] = st.max_x()?;
    }
    // Forward: greedy largest u keeping x_{k+1} controllable.
    let two_ds = 2.0 * leg.ds;
    let mut time = 0.0;
    for k in 0..n {
        let st = Stage::new(
            &leg.points[k],
            &leg.points[k + 1],
            bound,
            w,
            leg.ds,
            prof.hi[k + 1],
        );
        let xk = prof.x[k];
        let (_, _, up, _, _) = st.envelope(xk);
        let next = (xk + two_ds * up).clamp(0.0, prof.hi[k + 1]);
        prof.u[k] = (next - xk) / two_ds;
        prof.x[k + 1] = next;
        let v = xk.sqrt() + next.sqrt();
        if v <= 0.0 {
            return None; // cannot leave the rest point at this bound
        }
        time += two_ds / v;
    }
    Some(time)
}

impl LegGrid {
    /// The time-optimal profile of this leg under `|tau_j| <= bound w_j` and, if given, the cap
    /// `x_cap` on `s_dot^2` at every point ([`topp_ra_capped`]): `(least time, x = s_dot^2 at the
    /// n + 1 points, u = s_ddot on the n intervals)`, or `None` if no timing meets the bound.
    /// The transfer planner's way in (an inherent method, since this module is private to
    /// `schedule`).
    pub(crate) fn time_optimal_profile(
        &self,
        bound: f64,
        w: &[f64; 4],
        x_cap: Option<&[f64]>,
    ) -> Option<(f64, Vec<f64>, Vec<f64>)> {
        let mut prof = LegProfile::default();
        let time = topp_ra_capped(self, bound, w, x_cap, &mut prof)?;
        Some((time, prof.x, prof.u))
    }
}

/// Settings of the optimal scheduler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimalSettings {
    /// Per-motor weights: the bound on motor j is `B w_j` (1 for all: plain peak torque).
    pub weights: [f64; 4],
    /// Relative tolerance on the bound.
    pub tolerance: f64,
}

impl Default for OptimalSettings {
    fn default() -> Self {
        Self {
            weights: [1.0; 4],
            tolerance: 1e-10,
        }
    }
}

/// The optimal scheduler's result.
#[derive(Debug, Clone, PartialEq)]
pub struct OptimalResult {
    /// The timing, exactly `T` long, constant acceleration per grid interval.
    pub schedule: Schedule,
    /// The least bound found: the peak of weighted `|tau_j| / w_j` at the grid points (N m).
    pub bound_nm: f64,
    /// The static holding bound the search started from (N m).
    pub static_bound_nm: f64,
    /// TOPP-RA passes made.
    pub passes: u32,
}

struct Cycle<'a> {
    grid: &'a PathGrid,
    w: [f64; 4],
    profiles: Vec<LegProfile>,
    passes: u32,
}

impl Cycle<'_> {
    /// Sum of the legs' least times for `bound`; infinite if infeasible.
    fn t_min(&mut self, bound: f64) -> f64 {
        self.passes += 1;
        let mut total = 0.0;
        for (leg, prof) in self.grid.legs.iter().zip(&mut self.profiles) {
            match topp_ra(leg, bound, &self.w, prof) {
                Some(t) => total += t,
                None => return f64::INFINITY,
            }
        }
        total
    }
}

/// Finds the least bound whose time-optimal cycle fits in `cycle_time`, and the schedule.
pub fn optimal_schedule(
    grid: &PathGrid,
    cycle_time: f64,
    settings: &OptimalSettings,
) -> Result<OptimalResult, ScheduleError> {
    if !(cycle_time.is_finite() && cycle_time > 0.0) {
        return Err(ScheduleError::BadCycleTime(cycle_time));
    }
    let w = settings.weights;
    if !w.iter().all(|v| v.is_finite() && *v > 0.0) {
        return Err(ScheduleError::BadWeights(w));
    }
    let mut cyc = Cycle {
        grid,
        w,
        profiles: vec![LegProfile::default(); grid.legs.len()],
        passes: 0,
    };
    let static_bound = grid.static_bound(&w);
    // Bracket: T_min(lo) > T (or infeasible) and T_min(hi) <= T.
    let mut lo = static_bound;
    let mut hi = (2.0 * static_bound).max(1e-9);
    let mut f_hi = cyc.t_min(hi) - cycle_time;
    let mut doublings = 0;
    while f_hi > 0.0 {
        lo = hi;
        hi *= 2.0;
        doublings += 1;
        if doublings > 80 {
            return Err(ScheduleError::TooShort {
                cycle_time_s: cycle_time,
                bound_nm: hi,
                t_min_s: f_hi + cycle_time,
            });
        }
        f_hi = cyc.t_min(hi) - cycle_time;
    }
    let mut f_lo = cyc.t_min(lo) - cycle_time;
    // Illinois (regula falsi with halving of a stale end's value); bisection while an end is
    // infinite or the interpolated point falls too close to an end.
    let mut side = 0i8;
    while hi - lo > settings.tolerance * hi && f_hi.abs() > 1e-13 * cycle_time {
        let mut mid = if f_lo.is_finite() {
            hi - f_hi * (hi - lo) / (f_hi - f_lo)
        } else {
            0.5 * (lo + hi)
        };
        let span = hi - lo;
        if !(mid > lo + 0.01 * span && mid < hi - 0.01 * span) {
            mid = 0.5 * (lo + hi);
        }
        let f_mid = cyc.t_min(mid) - cycle_time;
        if f_mid > 0.0 {
            lo = mid;
            f_lo = f_mid;
            if side == -1 {
                f_hi *= 0.5;
            }
            side = -1;
        } else {
            hi = mid;
            f_hi = f_mid;
            if side == 1 && f_lo.is_finite() {
                f_lo *= 0.5;
            }
            side = 1;
        }
        if cyc.passes > 400 {
            break;
        }
    }
    // The feasible end, recomputed so the profiles belong to it.
    let t_fast = cyc.t_min(hi);
    let k2 = (cycle_time / t_fast).powi(2);
    let mut legs = Vec::with_capacity(grid.legs.len());
    let mut t0 = 0.0;
    for (leg, prof) in grid.legs.iter().zip(&cyc.profiles) {
        let n = leg.intervals();
        let two_ds = 2.0 * leg.ds;
        let mut nodes = Vec::with_capacity(n + 1);
        let mut t = t0;
        for k in 0..=n {
            let x = prof.x[k] / k2;
            let u = if k < n { prof.u[k] / k2 } else { 0.0 };
            nodes.push(Node {
                t,
                s: leg.s(k),
                sd: x.sqrt(),
                sdd: u,
            });
            if k < n {
                t += two_ds / (x.sqrt() + (prof.x[k + 1] / k2).sqrt());
            }
        }
        t0 = t;
        legs.push(LegTiming {
            nodes,
            interpolation: Interpolation::ConstantAcceleration,
        });
    }
    // Rounding: the last node is the cycle's end.
    if let Some(last) = legs.last_mut().and_then(|l| l.nodes.last_mut()) {
        last.t = cycle_time;
    }
    Ok(OptimalResult {
        schedule: Schedule { cycle_time, legs },
        bound_nm: hi,
        static_bound_nm: static_bound,
        passes: cyc.passes,
    })
}
