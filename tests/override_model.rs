//! The speed override against the model: at a steady K = 0.5 the RT loop's feed-forward equals
//! the full inverse dynamics of the same schedule stretched to twice the cycle time
//! (`s_half(t) = s(t / 2)`: `s_dot / 2`, `s_ddot / 4`), evaluated by pmc-model independently of
//! the table's path columns.
//!
//! The table is sampled at a quarter of the loop's period, so that the middle of every period,
//! where the loop takes its feed-forward, falls on a sample at K = 0.5 (`tau_mid = (2k + 1) h /
//! 4`): the comparison is then of the path dynamics at the sample, not of the linear
//! interpolation between samples (whose error is the table's, at any K; docs/table-format.md).

use std::path::Path;

use peppermill::{
    Dynamics, Kinematics, Method, PlanRequest, Playback, PmcConfig, plan_adept, table_from_plan,
};

const PERIOD_S: f64 = 0.002;

fn config() -> PmcConfig {
    PmcConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("rt-config/pmc.toml")).unwrap()
}

fn check(method: Method) -> (f64, f64) {
    let cfg = config();
    let robot = &cfg.robot;
    let req = PlanRequest {
        freq_hz: 1.0,
        method,
        samples: 600,
    };
    let plan = plan_adept(&cfg, req).expect("the Adept cycle plans");
    let table = table_from_plan(&plan, robot, PERIOD_S / 4.0, 1).expect("table");
    assert!(table.path().is_some(), "the planner writes path data");
    let peak_table = table
        .records()
        .iter()
        .flat_map(|r| r.tau_ff)
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let mut play = Playback::start(0, 0.5);
    let limits = [1e9; 4]; // no torque limit binds: the rate is steady
    let ticks = (2.0 / PERIOD_S) as u64; // one table cycle at K = 0.5 takes 2 s
    let (mut worst_tau, mut worst_psi) = (0.0f64, 0.0f64);
    for k in 0..ticks {
        let tick = play.play(k, &table, PERIOD_S, &limits);
        assert_eq!(play.rate(), 0.5);
        // The model at the period's middle, in table time.
        let tau_mid = (2 * k + 1) as f64 * PERIOD_S / 4.0;
        let st = plan.schedule.state_at(tau_mid);
        let p = plan.cycle.legs[st.leg].path.point(st.s);
        let (sd, sdd) = (st.sd / 2.0, st.sdd / 4.0);
        let x_dot = p.dx.map(|v| v * sd);
        let x_ddot: [f64; 4] = std::array::from_fn(|i| p.dx[i] * sdd + p.ddx[i] * sd * sd);
        let model = robot
            .inverse_dynamics(&p.x, &x_dot, &x_ddot)
            .expect("the path is inside the workspace");
        for j in 0..4 {
            worst_tau = worst_tau.max((tick.setpoint.tau_ff[j] - model[j]).abs() / peak_table);
        }
        // And the position sent is the model's at the tick's table time.
        let st = plan.schedule.state_at(k as f64 * PERIOD_S / 2.0);
        let x = plan.cycle.legs[st.leg].path.point(st.s).x;
        let psi = robot.inverse_kinematics(&x).expect("IK");
        for j in 0..4 {
            worst_psi = worst_psi.max((tick.setpoint.psi[j] - psi[j]).abs());
        }
    }
    (worst_tau, worst_psi)
}

#[test]
fn at_a_steady_half_override_the_feed_forward_is_the_model_of_the_schedule_stretched_twice() {
    for method in [Method::Heuristic, Method::Optimal] {
        let (tau, psi) = check(method);
        eprintln!(
            "{}: K = 0.5 feed-forward vs the model of the stretched schedule: {tau:.2e} of the \
             table's peak; position {psi:.2e} rad",
            method.name()
        );
        assert!(tau <= 1e-6, "{}: {tau:e} relative", method.name());
        assert!(psi <= 1e-9, "{}: {psi:e} rad", method.name());
    }
}
