//! The cyclic function's compute time: one `CycleState::step` in Running, streaming the 1 Hz
//! heuristic Adept cycle (planned here, as tests/ipc_table.rs builds it): decode of the four
//! TPDOs (and every 50th tick the four heartbeats, 100 ms at 2 ms as rt-config/cell.toml's
//! heartbeat-producer-ms), the fault checks, the table's interpolation at the tick, the unit
//! conversions, the encoding of four RPDO1 and the SYNC, the telemetry sample.
//!
//! The wake-up latency of the loop around it is `pmc bench rt` (docs/results.md).

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use peppermill::{
    CanFrame, CellConfig, ControlCommand, CycleConfig, CycleInput, CycleState, FLAG_TABLE_ACTIVE,
    Heartbeat, Method, NmtState, NodeId, Phase, PlanRequest, PmcConfig, TableOffer, Tpdo1,
    control_mailbox, plan_adept, table_from_plan, table_mailbox,
};
use pmc_proto::telemetry::PATH_OVERRIDE_RAMP;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// TPDO1 of each drive in Operation Enabled at `counts`, and with `heartbeats` the four
/// heartbeats after them.
fn frames(nodes: [NodeId; 4], counts: [i32; 4], heartbeats: bool) -> Vec<CanFrame> {
    let mut f: Vec<CanFrame> = (0..4)
        .map(|j| {
            Tpdo1 {
                statusword: 0x1237,
                position_actual_counts: counts[j],
                torque_actual_permille: 250,
            }
            .encode(nodes[j])
        })
        .collect();
    if heartbeats {
        for node in nodes {
            let hb = Heartbeat {
                state: NmtState::Operational,
            };
            f.push(hb.encode(node));
        }
    }
    f
}

fn cycle_step(c: &mut Criterion) {
    let cell = CellConfig::load(&root().join("rt-config/cell.toml")).unwrap();
    let pmc = PmcConfig::load(&root().join("rt-config/pmc.toml")).unwrap();
    let req = PlanRequest {
        freq_hz: 1.0,
        method: Method::Heuristic,
        samples: 600,
    };
    let plan = plan_adept(&pmc, req).unwrap();
    let cfg = CycleConfig::from_cell(&cell);
    let table = table_from_plan(&plan, &pmc.robot, cfg.period_s, 1).unwrap();
    let n_records = table.records().len();
    // The table read at a tick, alone: the setpoint of the tick, and what the executor sends
    // (command_at: the feed-forward of the period's middle, a second interpolation).
    let mut g = c.benchmark_group("table_read");
    let mut k = 0u64;
    g.bench_function("setpoint_at", |b| {
        b.iter(|| {
            k += 1;
            black_box(table.setpoint_at(black_box(k as f64 * cfg.period_s)))
        })
    });
    g.bench_function("command_at", |b| {
        b.iter(|| {
            k += 1;
            black_box(table.command_at(black_box(k as f64 * cfg.period_s), cfg.period_s))
        })
    });
    g.finish();
    let first = table.records()[0].psi;
    let counts: [i32; 4] = std::array::from_fn(|j| cfg.units[j].rad_to_counts(first[j]).unwrap());
    let (mut tx, rx) = table_mailbox();
    tx.offer(TableOffer::new(table.clone())).unwrap();
    let mut state = CycleState::new(cfg, counts, rx, 0);
    // The same table re-timed: a second loop whose override keeps changing.
    let (mut tx2, rx2) = table_mailbox();
    tx2.offer(TableOffer::new(table)).unwrap();
    let mut retimed = CycleState::new(cfg, counts, rx2, 0);
    let (mut ctl, control) = control_mailbox();
    retimed.set_control(control);
    let plain = frames(cfg.node_ids, counts, false);
    let with_hb = frames(cfg.node_ids, counts, true);
    let input = |tick: u64| CycleInput {
        tick,
        now_ns: tick * cfg.period_ns,
        received: if tick % 50 == 0 { &with_hb } else { &plain },
        stop: None,
        wake_latency_ns: 0,
        deadline_misses: 0,
    };
    // Enable the drives and switch the table in (it starts at their pose).
    let mut tick = 0;
    while tick < 100 && state.telemetry().flags & FLAG_TABLE_ACTIVE == 0 {
        state.step(&input(tick));
        tick += 1;
    }
    assert_eq!(state.phase(), Phase::Running);
    assert_eq!(state.telemetry().table_id, 1, "the table is streamed");
    for t in 0..tick {
        retimed.step(&input(t));
    }
    assert_eq!(retimed.telemetry().table_id, 1);
    let mut tick2 = tick;
    let start2 = tick2;

    let mut g = c.benchmark_group("cycle_step");
    g.bench_function(
        format!("running_adept_1hz_heuristic_{n_records}_samples"),
        |b| {
            b.iter(|| {
                let frames = state.step(black_box(&input(tick)));
                tick += 1;
                black_box(frames);
            })
        },
    );
    // Re-timed: the override toggles between 0.5 and 1 every 150 ticks (0.3 s), so the rate is
    // ramping (the path terms, the torque scaling) most of the time.
    let mut ramping = 0u64;
    g.bench_function(
        format!("retimed_adept_1hz_heuristic_{n_records}_samples"),
        |b| {
            b.iter(|| {
                if tick2 % 150 == 0 {
                    let k = if (tick2 / 150) % 2 == 0 { 0.5 } else { 1.0 };
                    ctl.send(ControlCommand::Override(k));
                }
                black_box(retimed.step(black_box(&input(tick2))));
                if retimed.telemetry().path_state == PATH_OVERRIDE_RAMP {
                    ramping += 1;
                }
                tick2 += 1;
            })
        },
    );
    g.finish();
    // Still streaming after all those ticks: nothing faulted the cell on the way.
    assert_eq!(state.phase(), Phase::Running);
    assert_eq!(state.stop_reason(), None);
    assert_eq!(retimed.phase(), Phase::Running);
    let ran = tick2 - start2;
    assert!(ramping * 2 > ran, "ramping in {ramping} of {ran} ticks");
    eprintln!("retimed: ramping in {ramping} of {ran} ticks");
}

criterion_group!(benches, cycle_step);
criterion_main!(benches);
