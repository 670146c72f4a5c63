//! hil-test of the operator's day through `pmc replay` on a real kernel CAN bus (vcan0):
//! drive-sim powers on 0.3 rad away from the 1 Hz heuristic table's start on every motor, the
//! executor holds there, replay plans and publishes the transfer to the table's start, then
//! the table; 0.4 s into it a stop on the path, 0.2 s at rest, the resume, 3 cycles in all
//! (docs/replay.md, "The operator's day").
//!
//! Asserts what the run's telemetry shows (docs/hil.md: no timing limits inside UML but the
//! stop's own, which the executor's rate ramp fixes in ticks): a transfer of positive length
//! whose measured ticks match its plan to one period, a stop that takes more than 0 and less
//! than 1 s, a plate that stays on the table's path while stopping (within 1e-4 m and rad: the
//! executor re-times the table, it does not leave the path), the resume back to the schedule
//! with the table's cycles going on, and no torque margin below 0 during the stop.
//!
//! ```sh
//! cargo test --test hil_replay_scenario --no-run
//! PMC_HIL_TARGETS=hil_replay_scenario hil-tests/run-hil.sh
//! ```

mod common;
use common::*;

const CYCLES: u64 = 3;
/// When the stop is sent, after the table's start (s).
const STOP_AT_S: f64 = 0.4;
/// How far from the table's path the stop may take the plate (m for x, y, z, rad for phi).
const PATH_DEVIATION_MAX: f64 = 1e-4;

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary has no number {key:?}: {v}"))
}

#[test]
#[ignore = "needs a CAN bus"]
fn the_operators_day_transfers_to_the_start_stops_on_the_path_and_resumes() {
    let bus = require_bus();
    let dir = TempDir::new("day");
    let cell = cell_toml(&dir.0, &[]);
    let table = dir.0.join("T.pmct");
    plan_1_hz("heuristic", &manifest().join("rt-config/pmc.toml"), &table);
    let power_on = START.map(|v| (v + 0.3).to_string()).join(",");

    // A run that failed while the guest stalled runs again, at most twice more
    // (`common::replay_steady`): the transfer is time-optimal (500 rad/s, 0.12 s) and a stall
    // puts the drives beyond their following-error window, which says nothing about the
    // scenario. A failure without a stall fails at once.
    let power_on = format!("--power-on-rad={power_on}");
    let stop_at = STOP_AT_S.to_string();
    let extra = ["--stop-on-path-at-s", &stop_at, "--plant", "ideal"];
    let extra: Vec<&std::ffi::OsStr> = std::iter::once(power_on.as_str())
        .chain(extra)
        .map(std::ffi::OsStr::new)
        .collect();
    // Every run stalled and ended on the drives' following-error EMCY (common::replay_steady).
    let Some((status, stdout)) = replay_steady(&table, CYCLES, &cell, &extra, &bus) else {
        return;
    };
    assert!(status.success(), "pmc replay failed: {status}");
    let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
    let period_s = num(&s, "period_us") / 1e6;

    assert_eq!(s["plant"], "ideal");
    assert_eq!(s["executor_exit_ok"], true, "{}", s["executor_stop"]);
    // Replay ends the executor itself (no --cycles) once the 3 cycles are done.
    assert_eq!(num(&s, "executor_cycles"), 0.0);
    assert_eq!(num(&s, "table_cycles_done") as u64, CYCLES);
    assert_eq!(num(&s, "can_errors"), 0.0);
    assert_eq!(num(&s, "telemetry_dropped"), 0.0);

    // The transfer: planned, and streamed for its planned length rounded up to whole periods
    // (the table switches in at the first tick at or after its end).
    let planned = num(&s, "transfer_time_s");
    let measured = num(&s, "transfer_time_measured_s");
    assert!(planned > 0.0, "transfer_time_s {planned}");
    assert!(
        measured >= planned - 1e-9 && measured <= planned + period_s + 1e-9,
        "the transfer streamed for {measured} s, planned {planned} s"
    );
    assert_ne!(s["transfer_table_id"], s["table_id"]);

    // The stop on the path.
    let sent = num(&s, "stop_command_at_s");
    assert!(sent >= STOP_AT_S - 1e-9, "{s}");
    assert!(num(&s, "stop_started_at_s") >= sent, "{s}");
    let stop_time = num(&s, "stop_time_s");
    assert!(
        stop_time > 0.0 && stop_time < 1.0,
        "stop_time_s {stop_time}"
    );
    assert!(num(&s, "stop_distance") > 0.0, "{s}");
    let deviation = num(&s, "stop_path_deviation_max");
    assert!(
        deviation < PATH_DEVIATION_MAX,
        "the plate left the path by {deviation} (m or rad) while stopping"
    );
    assert_eq!(s["resumed"], true, "{s}");
    let motors = s["motors"].as_array().expect("motors");
    assert_eq!(motors.len(), 4);
    for m in motors {
        let least = num(m, "least_margin_during_stop_nm");
        assert!(
            least >= 0.0,
            "{}: least torque margin {least} N m during the stop",
            m["name"]
        );
    }
}
