//! The four drives on the physical twin, without a bus: a master's frames in (start-up, enable,
//! a planned table streamed as RPDOs at its SYNCs), the drives' TPDOs out.

use core::time::Duration;

use super::*;
use pmc_config::{CellConfig, PmcConfig};
use pmc_model::{Method, PlanRequest, plan_adept, table_from_plan};
use pmc_proto::can::{
    CanMessage, Cia402State, NmtCommand, Rpdo1, SdoRequest, Tpdo1, decode_frame, encode_sync,
    startup_sdo_writes,
};
use pmc_table::LookupTable;

fn repo(path: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(path)
}

/// rt-config/cell.toml (2 ms period).
fn cell() -> CellConfig {
    CellConfig::load(&repo("rt-config/cell.toml")).unwrap()
}

/// rt-config/cell.toml at another SYNC period.
fn cell_at(period_us: u32) -> CellConfig {
    let mut c = cell();
    c.rt.period_us = period_us;
    c.rt.interpolation = pmc_proto::can::InterpolationPeriod::from_us(period_us).unwrap();
    c
}

fn pmc() -> PmcConfig {
    PmcConfig::load(&repo("rt-config/pmc.toml")).unwrap()
}

/// The Adept cycle at `freq_hz` planned with `method` on the reference robot, as the table
/// `pmc plan` writes (four samples a period).
fn table(freq_hz: f64, method: Method) -> LookupTable {
    let cfg = pmc();
    let plan = plan_adept(
        &cfg,
        PlanRequest {
            freq_hz,
            method,
            samples: 3000,
        },
    )
    .unwrap();
    let period_s = f64::from(cell().rt.period_us) / 1e6;
    table_from_plan(&plan, &cfg.robot, period_s / 4.0, 1).unwrap()
}

/// What the drives reported at one SYNC, and what was sent before it.
struct Tick {
    /// The feed-forward sent in the RPDO (N m, after the per-mille rounding).
    tau_ff: [f64; 4],
    /// Torque actual (N m).
    tau: [f64; 4],
    /// Target minus position actual (rad).
    error_rad: [f64; 4],
}

/// A master on the four drives: start-up as the executor does it, enable at the table's first
/// setpoint holding it with its feed-forward, then `cycles` cycles of the table, one RPDO per
/// drive and one SYNC each 2 ms period.
fn stream(sim: &mut DriveSim, cell: &CellConfig, table: &LookupTable, cycles: u32) -> Vec<Tick> {
    stream_skipping(sim, cell, table, cycles, &[])
}

/// [`stream`], with the master skipping the periods in `skips` (counted from the first, 20
/// of them before the table starts): no RPDO, no SYNC, as when its tick overran; the table's
/// time runs on.
fn stream_skipping(
    sim: &mut DriveSim,
    cell: &CellConfig,
    table: &LookupTable,
    cycles: u32,
    skips: &[u32],
) -> Vec<Tick> {
    stream_stamped(sim, cell, table, cycles, skips, &|_| Duration::ZERO)
}

/// [`stream_skipping`], each period's frames stamped `late(k)` after the period's tick: a
/// master (or a guest) that sends late without skipping anything.
fn stream_stamped(
    sim: &mut DriveSim,
    cell: &CellConfig,
    table: &LookupTable,
    cycles: u32,
    skips: &[u32],
    late: &dyn Fn(u32) -> Duration,
) -> Vec<Tick> {
    let period = Duration::from_micros(cell.rt.period_us.into());
    let mut now = Duration::ZERO;
    sim.on_tick(now);
    sim.on_frame(
        &pmc_proto::can::Nmt {
            command: NmtCommand::EnterPreOperational,
            node: None,
        }
        .encode(),
        now,
    );
    for d in &cell.drives {
        for w in startup_sdo_writes(d.node_id, &cell.drive_settings()) {
            sim.on_frame(&SdoRequest::Download(w).encode(d.node_id), now);
        }
    }
    sim.on_frame(
        &pmc_proto::can::Nmt {
            command: NmtCommand::Start,
            node: None,
        }
        .encode(),
        now,
    );
    let h = table.header();
    let ticks_per_cycle = (h.cycle_time_s / period.as_secs_f64()).round() as u32;
    let mut controlword = 0u16;
    let mut out = Vec::new();
    let mut enabled_at = None;
    for k in 0..(20 + cycles * ticks_per_cycle) {
        now += period;
        if skips.contains(&k) {
            continue;
        }
        let t = enabled_at.map_or(0.0, |e: u32| f64::from(k - e) * period.as_secs_f64());
        // What the executor sends (pmc_proto::table::command_at): the position of the tick,
        // the feed-forward of the middle of its period.
        let sp = table.command_at(t % h.cycle_time_s, period.as_secs_f64());
        let mut tau_ff = [0.0; 4];
        for (j, d) in cell.drives.iter().enumerate() {
            let offset = d.units.nm_to_permille(sp.tau_ff[j]).unwrap();
            tau_ff[j] = d.units.permille_to_nm(offset);
            let rpdo = Rpdo1 {
                controlword,
                target_position_counts: d.units.rad_to_counts(sp.psi[j]).unwrap(),
                torque_offset_permille: offset,
            };
            sim.on_frame(&rpdo.encode(d.node_id), now + late(k));
        }
        let frames = sim.on_frame(&encode_sync(), now + late(k));
        let tpdos: Vec<Tpdo1> = frames
            .iter()
            .filter_map(|f| match decode_frame(f) {
                Ok(CanMessage::Tpdo1(_, t)) => Some(t),
                _ => None,
            })
            .collect();
        assert_eq!(tpdos.len(), 4, "SYNC {k}: {frames:?}");
        let state = Cia402State::from_statusword(tpdos[0].statusword).unwrap();
        if state == Cia402State::OperationEnabled {
            if tpdos.iter().all(|t| {
                Cia402State::from_statusword(t.statusword) == Ok(Cia402State::OperationEnabled)
            }) {
                enabled_at.get_or_insert(k);
            }
        } else {
            assert!(enabled_at.is_none(), "SYNC {k}: {state:?} after enabling");
            controlword = state
                .command_to_enable()
                .map_or(controlword, |c| c.controlword());
        }
        if enabled_at.is_some() {
            out.push(Tick {
                tau_ff,
                tau: std::array::from_fn(|j| {
                    cell.drives[j]
                        .units
                        .permille_to_nm(tpdos[j].torque_actual_permille)
                }),
                error_rad: std::array::from_fn(|j| {
                    sp.psi[j]
                        - cell.drives[j]
                            .units
                            .counts_to_rad(tpdos[j].position_actual_counts)
                }),
            });
        }
    }
    assert!(enabled_at.is_some(), "never enabled");
    out
}

fn twin_on(robot: pmc_config::Robot, cell: &CellConfig) -> DriveSim {
    let mut cfg = DriveSimConfig::from_cell(cell);
    let start = table(1.0, Method::Heuristic).records()[0].psi;
    for (d, psi) in cfg.drives.iter_mut().zip(start) {
        d.position_counts = d.units.rad_to_counts(psi).unwrap();
    }
    let twin = TwinConfig {
        robot,
        friction: [Friction::default(); 4],
        substeps: TWIN_SUBSTEPS_DEFAULT,
    };
    DriveSim::with_twin(&cfg, twin).unwrap()
}

/// The table's peak |tau_ff| over all motors.
fn peak(table: &LookupTable) -> f64 {
    peaks(table).into_iter().fold(0.0, f64::max)
}

/// With the planner's own model and no friction, the 1 Hz heuristic table's feed-forward moves
/// the twin: once settled (the second cycle), the tracking term the drives add stays under 5 %
/// of the table's peak torque, at the cell's 2 ms period and at the hil-tests' 10 ms.
#[test]
fn the_twin_on_the_planners_model_needs_little_tracking_torque() {
    for period_us in [2000, 10_000] {
        settled_tracking_on_the_twin(&cell_at(period_us));
    }
}

fn settled_tracking_on_the_twin(cell: &CellConfig) {
    let table = table(1.0, Method::Heuristic);
    let mut sim = twin_on(pmc().robot, cell);
    let ticks = stream(&mut sim, cell, &table, 2);
    let per_cycle = ticks.len() / 2;
    let settled = &ticks[per_cycle..];
    let tracking = settled
        .iter()
        .flat_map(|t| (0..4).map(move |j| (t.tau[j] - t.tau_ff[j]).abs()))
        .fold(0.0, f64::max);
    let error = settled
        .iter()
        .flat_map(|t| t.error_rad)
        .fold(0.0, |m: f64, e| m.max(e.abs()));
    let peak = peak(&table);
    let period = cell.rt.period_us;
    eprintln!("{period} us: peak {peak} N m; settled tracking {tracking} N m; error {error} rad");
    assert!(
        tracking < 0.05 * peak,
        "{period} us: tracking {tracking} N m of peak {peak} N m"
    );
    for d in sim.drives() {
        assert_eq!(
            (d.saturated_samples(), d.syncs_missed()),
            (0, 0),
            "{period} us"
        );
    }
}

/// The peak of |tau_ff| per motor over a table's samples.
fn peaks(table: &LookupTable) -> [f64; 4] {
    let mut p = [0.0f64; 4];
    for r in table.records() {
        for j in 0..4 {
            p[j] = p[j].max(r.tau_ff[j].abs());
        }
    }
    p
}

/// A 0.5 kg payload the planner did not know, under the unscheduled 1 Hz table (whose timing
/// does not depend on the model): the drives' peak torques are those the planner computes for
/// the robot with the payload, within 2 % of the peak, not those of the table it was sent.
/// (The hil-test `replay_on_the_twin_shows_an_unknown_payload` checks the same through
/// `pmc replay` on a kernel bus.)
#[test]
fn an_unknown_payload_shows_in_the_torques() {
    let table = table(1.0, Method::None);
    let mut heavy_cfg = pmc();
    heavy_cfg.robot.payload.mass = 0.5;
    let period_s = f64::from(cell().rt.period_us) / 1e6;
    let plan = plan_adept(
        &heavy_cfg,
        PlanRequest {
            freq_hz: 1.0,
            method: Method::None,
            samples: 3000,
        },
    )
    .unwrap();
    let heavy_table = table_from_plan(&plan, &heavy_cfg.robot, period_s / 4.0, 2).unwrap();
    let mut sim = twin_on(heavy_cfg.robot, &cell());
    let ticks = stream(&mut sim, &cell(), &table, 2);
    let per_cycle = ticks.len() / 2;
    let mut actual = [0.0f64; 4];
    for t in &ticks[per_cycle..] {
        for j in 0..4 {
            actual[j] = actual[j].max(t.tau[j].abs());
        }
    }
    let (sent, heavy) = (peaks(&table), peaks(&heavy_table));
    let scale = heavy.iter().fold(0.0f64, |m, v| m.max(*v));
    eprintln!("peaks: sent {sent:?}, with the payload {heavy:?}, drives {actual:?}");
    for j in 0..4 {
        assert!(
            (actual[j] - heavy[j]).abs() <= 0.02 * scale,
            "motor {j}: drives {} N m, planned with the payload {} N m",
            actual[j],
            heavy[j]
        );
        // The payload moves the peaks by only 1 to 6 % (the motors' own inertia dominates);
        // the drives must show that move, not the table they were sent: within a third of it.
        assert!(
            (actual[j] - heavy[j]).abs() < (heavy[j] - sent[j]).abs() / 3.0,
            "motor {j}: drives {} N m, planned with the payload {} N m, sent {} N m",
            actual[j],
            heavy[j],
            sent[j]
        );
    }
}

/// The master skips periods (1, then 2, then 3 in a row) in the first cycle: the four drives
/// bridge exactly those periods, together, and the second cycle is tracked as if nothing had
/// happened.
#[test]
fn skipped_syncs_are_bridged_by_all_four_drives_together() {
    let table = table(1.0, Method::Heuristic);
    let cell = cell();
    let mut sim = twin_on(pmc().robot, &cell);
    let skips = [100, 200, 201, 300, 301, 302];
    let ticks = stream_skipping(&mut sim, &cell, &table, 2, &skips);
    for d in sim.drives() {
        assert_eq!(d.syncs_missed(), 6, "node {}", d.node());
    }
    let second = &ticks[ticks.len() - 500..];
    let tracking = second
        .iter()
        .flat_map(|t| (0..4).map(move |j| (t.tau[j] - t.tau_ff[j]).abs()))
        .fold(0.0, f64::max);
    assert!(tracking < 0.05 * peak(&table), "tracking {tracking} N m");
}

/// A SYNC that comes a whole period late, and the next on time, is no skip: the targets say
/// so, also where every motor is slow (at the cycle's rests, where the time alone once decided
/// and a late SYNC in a loaded guest bridged a period nobody skipped: a period of feed-forward
/// too many, 0.21 N m of settled tracking torque on psi_1L in a 10 ms hil replay). Every 7th
/// period of two 1 Hz heuristic cycles at 10 ms is late by one period.
#[test]
fn a_late_sync_is_no_skip_even_at_rest() {
    let table = table(1.0, Method::Heuristic);
    let cell = cell_at(10_000);
    let period = Duration::from_micros(cell.rt.period_us.into());
    let mut sim = twin_on(pmc().robot, &cell);
    let late = |k: u32| if k % 7 == 3 { period } else { Duration::ZERO };
    let ticks = stream_stamped(&mut sim, &cell, &table, 2, &[], &late);
    for d in sim.drives() {
        assert_eq!(d.syncs_missed(), 0, "node {}", d.node());
    }
    let tracking = ticks
        .iter()
        .skip(ticks.len() / 2)
        .flat_map(|t| (0..4).map(move |j| (t.tau[j] - t.tau_ff[j]).abs()))
        .fold(0.0, f64::max);
    assert!(tracking < 0.05 * peak(&table), "tracking {tracking} N m");
}

/// What bridging costs where the motion turns sharply, at the hil-tests' 10 ms (the numbers of
/// docs/drive-sim.md, "Skipped SYNCs on the twin"): 2 skipped periods in a row, then 5, in the
/// 1 Hz heuristic table's second cycle. Both are bridged exactly; the tracking torque of that
/// cycle shows the guess (measured 0.59 N m and 3.02 N m against 0.008 N m without a skip).
#[test]
fn skips_in_a_sharp_turn_at_10_ms_cost_tracking_torque() {
    let table = table(1.0, Method::Heuristic);
    let cell = cell_at(10_000);
    for (skips, bound) in [
        (&[110, 111][..], 1.0),
        (&[130, 131, 132, 133, 134][..], 4.0),
    ] {
        let mut sim = twin_on(pmc().robot, &cell);
        let ticks = stream_skipping(&mut sim, &cell, &table, 2, skips);
        for d in sim.drives() {
            assert_eq!(d.syncs_missed(), skips.len() as u64, "{skips:?}");
        }
        let second = &ticks[ticks.len() / 2..];
        let tracking = second
            .iter()
            .flat_map(|t| (0..4).map(move |j| (t.tau[j] - t.tau_ff[j]).abs()))
            .fold(0.0, f64::max);
        eprintln!("{} skipped: tracking {tracking} N m", skips.len());
        assert!(
            tracking > 0.05 && tracking < bound,
            "{skips:?}: {tracking} N m"
        );
    }
}
