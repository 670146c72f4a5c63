//! Tables from plans: one cycle of a [`Plan`] sampled for the executor, with the path data of
//! format v2 (`docs/table-format.md`, "Version 2") so that the executor can re-time it.

use pmc_config::Robot;
use pmc_proto::MotorVector;
use pmc_proto::table::{
    CONSISTENCY_TOLERANCE, MIN_SAMPLES, PathRecord, TABLE_MAX_SAMPLES, TABLE_MOTORS, TableHeader,
    TableKind, TableMethod, TableRecord, TableValidateError, motor_name, within,
};
use pmc_table::LookupTable;

use crate::schedule::{Plan, PlanError, Sample, evaluate};
use crate::trajectory::Cycle;
use crate::{Dynamics, Kinematics};

/// How far the end of a planned cycle may differ from its start in `psi` (rad), `psi_dot` (rad/s)
/// and `tau_ff` (N m) for [`table_from_plan`] to accept it as periodic. The planner's own
/// cycles close to rounding (about 1e-12); a cycle that does not close would make the executor
/// jump at the wrap.
const CLOSURE_TOLERANCE: [f64; 3] = [1e-9, 1e-6, 1e-6];

/// Error of [`table_from_plan`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableBuildError {
    /// The requested sample period is not finite or not positive.
    #[error("sample period = {period_s} s is invalid: must be finite and > 0")]
    Period {
        /// The period (s).
        period_s: f64,
    },
    /// The cycle needs more than [`TABLE_MAX_SAMPLES`] samples at this sample period.
    #[error(
        "cycle time {cycle_time_s} s at a sample period of {period_s} s needs more than \
         {TABLE_MAX_SAMPLES} samples"
    )]
    TooManySamples {
        /// Cycle time (s).
        cycle_time_s: f64,
        /// The requested longest sample period (s).
        period_s: f64,
    },
    /// The planner's method has no code in the file format.
    #[error("method {name:?} has no code in the table format (none, heuristic, optimal, smooth)")]
    UnknownMethod {
        /// The planner's name of the method.
        name: &'static str,
    },
    /// Evaluating the schedule on the table's grid failed.
    #[error("evaluating the schedule on the table grid: {0}")]
    Plan(#[from] PlanError),
    /// The cycle ends elsewhere than it starts, so it cannot repeat.
    #[error(
        "the cycle does not close: motor {motor} ({}) {field} = {start} at t = 0 but {end} at \
         t = T (tolerance {tolerance})", motor_name(*motor)
    )]
    NotPeriodic {
        /// Motor index (order of [`MOTOR_NAMES`]).
        motor: usize,
        /// `psi`, `psi_dot` or `tau_ff`.
        field: &'static str,
        /// Value at the start of the cycle.
        start: f64,
        /// Value at its end.
        end: f64,
        /// The tolerance it exceeds.
        tolerance: f64,
    },
    /// The evaluated samples break a table rule (a non-finite torque, say).
    #[error(transparent)]
    Invalid(#[from] TableValidateError),
}

/// Samples one cycle of `plan` at most `period_s` apart.
///
/// `period_s` is the longest sample period the table may have: the executor's period, or a
/// fraction of it where the feed-forward torque changes fast within one period (the table
/// of docs/table-format.md, "Interpolation"). `N = ceil(T / period_s)` samples at `k T / N`, `k = 0..N`, each evaluated with the full
/// inverse dynamics exactly as [`evaluate`] does (the records equal its first `N` samples);
/// the sample at `T` is not stored, since the cycle repeats and it equals the first (checked).
/// `robot` must be the model the plan was made with; its hash goes into the header.
///
/// The table is a format v2 [`TableKind::Cycle`] with a [`PathRecord`] per sample: the
/// schedule's timing state there (`s` = leg index + `s` within the leg, `s_dot`, `s_ddot`),
/// `dpsi/ds` and the path dynamics `a, b, c` of the leg's path at that `s`, so that
/// `a s_ddot + b s_dot^2 + c` is the sample's `tau_ff` and `dpsi_ds s_dot` its `psi_dot` (to
/// rounding).
pub fn table_from_plan(
    plan: &Plan,
    robot: &Robot,
    period_s: f64,
    table_id: u64,
) -> Result<LookupTable, TableBuildError> {
    let name = plan.request.method.name();
    let method = TableMethod::from_name(name).ok_or(TableBuildError::UnknownMethod { name })?;
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(TableBuildError::Period { period_s });
    }
    let cycle_time_s = plan.schedule.cycle_time;
    if !(cycle_time_s.is_finite() && cycle_time_s > 0.0) {
        return Err(TableValidateError::HeaderValue {
            field: "cycle_time_s",
            value: cycle_time_s,
            rule: "must be finite and > 0",
        }
        .into());
    }
    let n = samples_for(cycle_time_s, period_s)?;
    let evaluation = evaluate(robot, &plan.cycle, &plan.schedule, n)?;
    let samples = &evaluation.samples;
    if let (Some(first), Some(last)) = (samples.first(), samples.last()) {
        check_closure(
            [&first.psi, &first.psi_dot, &first.tau],
            [&last.psi, &last.psi_dot, &last.tau],
        )?;
    }
    let records = samples
        .iter()
        .take(n)
        .map(|s| TableRecord {
            t_s: s.t,
            psi: s.psi,
            psi_dot: s.psi_dot,
            tau_ff: s.tau,
        })
        .collect();
    let path = samples
        .iter()
        .take(n)
        .map(|s| path_record(robot, &plan.cycle, s))
        .collect::<Result<_, _>>()?;
    let header = TableHeader {
        method,
        model_hash: robot.model_hash(),
        frequency_hz: plan.request.freq_hz,
        cycle_time_s,
        // The same expression as evaluate()'s grid step, so t_k = k * period bit for bit.
        sample_period_s: cycle_time_s / n as f64,
        table_id,
    };
    Ok(LookupTable::with_path(
        header,
        TableKind::Cycle,
        records,
        path,
    )?)
}

/// The path data of one evaluated sample: its timing state, and at its leg's path point
/// `dpsi/ds = (dpsi/dx) (dx/ds)` and the path dynamics `a, b, c`. A dwell leg (a path of one
/// pose) has `dx/ds = 0`, so `dpsi_ds = a = b = 0` and `c` is the static torque there.
fn path_record(robot: &Robot, cycle: &Cycle, sample: &Sample) -> Result<PathRecord, PlanError> {
    let state = sample.state;
    let err = |error| PlanError::Model {
        leg: state.leg,
        s: state.s,
        error,
    };
    let p = cycle.legs[state.leg].path.point(state.s);
    let pd = robot.path_dynamics(&p.x, &p.dx, &p.ddx).map_err(err)?;
    // The motor speeds of the pose velocity dx/ds: exactly (dpsi/dx) dx/ds.
    let dpsi_ds = robot
        .joint_state(&p.x, &p.dx, &[0.0; 4])
        .map_err(err)?
        .psi_dot;
    Ok(PathRecord {
        s: state.leg as f64 + state.s,
        s_dot: state.sd,
        s_ddot: state.sdd,
        dpsi_ds,
        a: pd.a,
        b: pd.b,
        c: pd.c,
    })
}

/// `N = ceil(T / period)`, ignoring an excess of `CONSISTENCY_TOLERANCE` so that rounding in
/// `T / period` (1 / 0.002 is not exactly 500 in f64) never adds a sample; at least 2.
fn samples_for(cycle_time_s: f64, period_s: f64) -> Result<usize, TableBuildError> {
    let ratio = cycle_time_s / period_s;
    let n = (ratio * (1.0 - CONSISTENCY_TOLERANCE)).ceil();
    if n > TABLE_MAX_SAMPLES as f64 {
        return Err(TableBuildError::TooManySamples {
            cycle_time_s,
            period_s,
        });
    }
    Ok((n as usize).max(MIN_SAMPLES))
}

/// Checks that the end of a cycle, `(psi, psi_dot, tau)`, is its start.
fn check_closure(start: [&MotorVector; 3], end: [&MotorVector; 3]) -> Result<(), TableBuildError> {
    const FIELDS: [&str; 3] = ["psi", "psi_dot", "tau_ff"];
    for (f, field) in FIELDS.into_iter().enumerate() {
        for motor in 0..TABLE_MOTORS {
            let (a, b) = (start[f][motor], end[f][motor]);
            let tolerance = CLOSURE_TOLERANCE[f];
            if !within(a - b, tolerance) {
                return Err(TableBuildError::NotPeriodic {
                    motor,
                    field,
                    start: a,
                    end: b,
                    tolerance,
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::{Method, PlanRequest, plan_adept};
    use pmc_config::PmcConfig;

    /// The repository's `rt-config/pmc.toml`.
    pub(crate) fn config() -> PmcConfig {
        PmcConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../rt-config/pmc.toml"))
            .expect("rt-config/pmc.toml loads")
    }

    fn heuristic_plan(freq_hz: f64) -> (PmcConfig, Plan) {
        adept_plan(freq_hz, Method::Heuristic)
    }

    fn adept_plan(freq_hz: f64, method: Method) -> (PmcConfig, Plan) {
        let cfg = config();
        let req = PlanRequest {
            freq_hz,
            method,
            samples: 600,
        };
        let plan = plan_adept(&cfg, req).expect("the Adept cycle plans");
        (cfg, plan)
    }

    /// The largest `|a s_ddot + b s_dot^2 + c - tau_ff|` over a table's samples relative to its
    /// peak `|tau_ff|`, and the largest `|dpsi_ds s_dot - psi_dot|` (rad/s).
    fn path_residuals(table: &LookupTable) -> (f64, f64) {
        let path = table.path().expect("a planned table has path data");
        let peak = table
            .records()
            .iter()
            .flat_map(|r| r.tau_ff)
            .fold(0.0_f64, |m, v| m.max(v.abs()));
        let (mut tau, mut speed) = (0.0_f64, 0.0_f64);
        for (r, p) in table.records().iter().zip(path) {
            for j in 0..TABLE_MOTORS {
                let model = p.a[j] * p.s_ddot + p.b[j] * p.s_dot * p.s_dot + p.c[j];
                tau = tau.max((model - r.tau_ff[j]).abs() / peak);
                speed = speed.max((p.dpsi_ds[j] * p.s_dot - r.psi_dot[j]).abs());
            }
        }
        (tau, speed)
    }

    #[test]
    fn the_path_columns_reproduce_the_feed_forward_and_the_speeds() {
        for method in [Method::Heuristic, Method::Optimal] {
            let (cfg, plan) = adept_plan(1.0, method);
            let table = table_from_plan(&plan, &cfg.robot, 0.002, 1).unwrap();
            assert_eq!(table.format_version(), 2);
            assert_eq!(table.kind(), TableKind::Cycle);
            let (tau, speed) = path_residuals(&table);
            eprintln!(
                "{}: a s_ddot + b s_dot^2 + c - tau_ff <= {tau:.2e} of the peak torque, \
                 dpsi_ds s_dot - psi_dot <= {speed:.2e} rad/s",
                method.name()
            );
            assert!(tau <= 1e-9, "{}: torque residual {tau:e}", method.name());
            assert!(
                speed <= 1e-9,
                "{}: speed residual {speed:e} rad/s",
                method.name()
            );
            // s is the leg index plus s within the leg: from 0, rising, below the leg count.
            let path = table.path().unwrap();
            let legs = plan.cycle.legs.len() as f64;
            assert_eq!(path[0].s, 0.0);
            assert!(path.windows(2).all(|w| w[1].s >= w[0].s));
            // (At rest between legs s_dot may round to a hair below 0: -2.4e-34 in the heuristic.)
            assert!(path.iter().all(|p| p.s < legs && p.s_dot > -1e-12));
            let eval = evaluate(&cfg.robot, &plan.cycle, &plan.schedule, 500).unwrap();
            for (p, e) in path.iter().zip(&eval.samples) {
                assert_eq!(
                    (p.s, p.s_dot, p.s_ddot),
                    (e.state.leg as f64 + e.state.s, e.state.sd, e.state.sdd)
                );
            }
            // The planned table survives its own encoding.
            let bytes = pmc_table::encode(&table);
            assert_eq!(bytes.len(), 64 + 500 * 256 + 4);
            assert_eq!(pmc_table::decode(&bytes).unwrap(), table);
        }
    }

    #[test]
    fn method_codes_round_trip_and_match_the_planner_names() {
        for m in TableMethod::ALL {
            assert_eq!(TableMethod::from_code(m.code()), Some(m));
            assert_eq!(TableMethod::from_name(m.name()), Some(m));
        }
        assert_eq!(TableMethod::from_code(4), None);
        for m in [Method::None, Method::Heuristic] {
            assert_eq!(
                TableMethod::from_name(m.name()).map(|t| t.name()),
                Some(m.name())
            );
        }
    }

    #[test]
    fn sample_count_is_the_ceiling_of_cycle_over_period() {
        assert_eq!(samples_for(1.0, 0.002).unwrap(), 500);
        assert_eq!(samples_for(1.0 / 3.0, 0.002).unwrap(), 167);
        assert_eq!(samples_for(0.5, 0.002).unwrap(), 250);
        assert_eq!(samples_for(1e-3, 0.002).unwrap(), MIN_SAMPLES);
        assert!(matches!(
            samples_for(1e4, 1e-6),
            Err(TableBuildError::TooManySamples { .. })
        ));
    }

    #[test]
    fn from_plan_records_equal_evaluate_of_the_same_schedule() {
        let (cfg, plan) = heuristic_plan(1.0);
        let table = table_from_plan(&plan, &cfg.robot, 0.002, 7).unwrap();
        let n = table.sample_count();
        assert_eq!(n, 500);
        let h = table.header();
        assert_eq!(h.method, TableMethod::Heuristic);
        assert_eq!(h.model_hash, cfg.robot.model_hash());
        assert_eq!(h.cycle_time_s, plan.schedule.cycle_time);
        assert_eq!(h.table_id, 7);
        let eval = evaluate(&cfg.robot, &plan.cycle, &plan.schedule, n).unwrap();
        for (r, s) in table.records().iter().zip(&eval.samples) {
            assert_eq!(r.t_s, s.t);
            assert_eq!(r.psi, s.psi);
            assert_eq!(r.psi_dot, s.psi_dot);
            assert_eq!(r.tau_ff, s.tau);
        }
        // At the planner's own evaluation grid the records are its evaluation, verbatim.
        let n_eval = plan.evaluation.samples.len() - 1;
        let table = table_from_plan(&plan, &cfg.robot, 1.0 / n_eval as f64, 7).unwrap();
        assert_eq!(table.sample_count(), n_eval);
        for (r, s) in table.records().iter().zip(&plan.evaluation.samples) {
            assert_eq!(
                (r.t_s, r.psi, r.psi_dot, r.tau_ff),
                (s.t, s.psi, s.psi_dot, s.tau)
            );
        }
    }

    #[test]
    fn setpoint_reproduces_the_samples_exactly() {
        // 3 Hz against 2 ms: T = 1/3 s is no multiple of the period.
        let (cfg, plan) = heuristic_plan(3.0);
        let table = table_from_plan(&plan, &cfg.robot, 0.002, 1).unwrap();
        assert_eq!(table.sample_count(), 167);
        assert!(table.header().sample_period_s < 0.002);
        for r in table.records() {
            let sp = table.setpoint_at(r.t_s);
            assert_eq!(
                (sp.psi, sp.psi_dot, sp.tau_ff),
                (r.psi, r.psi_dot, r.tau_ff)
            );
        }
        assert_eq!(
            table.setpoint_at(plan.schedule.cycle_time),
            table.setpoint_at(0.0)
        );
    }

    /// The largest |setpoint - evaluate()| over a grid four times finer than the table's, and
    /// the largest |psi_dot| and |tau| there.
    fn interpolation_error(freq_hz: f64, period_s: f64) -> ([f64; 3], f64, f64) {
        let (cfg, plan) = heuristic_plan(freq_hz);
        let table = table_from_plan(&plan, &cfg.robot, period_s, 1).unwrap();
        let fine = evaluate(
            &cfg.robot,
            &plan.cycle,
            &plan.schedule,
            4 * table.sample_count(),
        );
        let (mut e, mut psi_dot_max, mut tau_max) = ([0.0_f64; 3], 0.0_f64, 0.0_f64);
        for s in &fine.unwrap().samples {
            let sp = table.setpoint_at(s.t);
            for j in 0..TABLE_MOTORS {
                e[0] = e[0].max((sp.psi[j] - s.psi[j]).abs());
                e[1] = e[1].max((sp.psi_dot[j] - s.psi_dot[j]).abs());
                e[2] = e[2].max((sp.tau_ff[j] - s.tau[j]).abs());
                psi_dot_max = psi_dot_max.max(s.psi_dot[j].abs());
                tau_max = tau_max.max(s.tau[j].abs());
            }
        }
        (e, psi_dot_max, tau_max)
    }

    #[test]
    fn setpoint_follows_a_finer_evaluation_between_samples() {
        // docs/table-format.md ("Interpolation") has these numbers: at 1 Hz and 2 ms the errors
        // are 7.1e-6 rad, 1.1e-2 rad/s and 1.2e-2 N m (of 480 rad/s and 0.47 N m peaks).
        let ([psi, psi_dot, tau], psi_dot_max, tau_max) = interpolation_error(1.0, 0.002);
        assert!(psi < 2e-5, "psi error {psi:e} rad");
        assert!(
            psi_dot < 1e-4 * psi_dot_max,
            "psi_dot error {psi_dot:e} rad/s"
        );
        assert!(
            tau < 0.05 * tau_max,
            "tau error {tau:e} N m of {tau_max} N m"
        );
    }

    #[test]
    fn the_path_terms_feed_forward_follows_a_finer_evaluation() {
        // Between samples the executor's re-timed feed-forward a s_ddot + b s_dot^2 + c comes
        // from interpolated terms; at the table's own timing it is as close to the dynamics
        // as the interpolated tau_ff is.
        for (freq_hz, period_s) in [(1.0, 0.002), (3.0, 0.002), (3.0, 0.0005)] {
            let (cfg, plan) = heuristic_plan(freq_hz);
            let table = table_from_plan(&plan, &cfg.robot, period_s, 1).unwrap();
            let n = 4 * table.sample_count();
            let fine = evaluate(&cfg.robot, &plan.cycle, &plan.schedule, n).unwrap();
            let (mut e_terms, mut e_linear) = (0.0_f64, 0.0_f64);
            for s in &fine.samples[..n] {
                let p = table.path_terms_at(s.t).unwrap();
                let lin = table.setpoint_at(s.t).tau_ff;
                for j in 0..TABLE_MOTORS {
                    let tau = p.a[j] * p.s_ddot + p.b[j] * p.s_dot * p.s_dot + p.c[j];
                    e_terms = e_terms.max((tau - s.tau[j]).abs());
                    e_linear = e_linear.max((lin[j] - s.tau[j]).abs());
                }
            }
            eprintln!(
                "{freq_hz} Hz, {period_s} s: path terms {e_terms:.2e} N m, linear tau_ff \
                 {e_linear:.2e} N m, peak {:.2} N m",
                fine.peak.tau_nm
            );
            assert!(
                e_terms <= 1.5 * e_linear + 1e-12,
                "{e_terms:e} vs {e_linear:e}"
            );
        }
    }

    #[test]
    fn from_plan_rejects_a_bad_period() {
        let (cfg, plan) = heuristic_plan(3.0);
        for p in [0.0, -0.002, f64::NAN, f64::INFINITY] {
            let e = table_from_plan(&plan, &cfg.robot, p, 0).unwrap_err();
            assert!(matches!(e, TableBuildError::Period { .. }), "{e}");
        }
        let e = table_from_plan(&plan, &cfg.robot, 1e-12, 0).unwrap_err();
        assert!(matches!(e, TableBuildError::TooManySamples { .. }), "{e}");
    }

    #[test]
    fn closure_names_the_motor_that_does_not_close() {
        let start = [[0.0; 4], [0.0; 4], [0.0; 4]];
        let mut end = start;
        end[0][3] = 1e-3;
        let e = check_closure(
            [&start[0], &start[1], &start[2]],
            [&end[0], &end[1], &end[2]],
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("the cycle does not close: motor 3 (psi_2R) psi")
        );
    }
}
