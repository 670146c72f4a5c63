//! drive-sim's plants at the cell's period: one SYNC period of the four simulated drives (four
//! RPDO1 and the SYNC in, four TPDO1 out) while they stream the 1 Hz heuristic Adept cycle, on
//! the physical twin (default: 4 Runge-Kutta steps a period) and on the ideal plant, in the
//! same run; and the twin's integration of one period alone. The real-time factor is the
//! period over the time one period takes (docs/results.md, "drive-sim's twin").

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use peppermill::{
    CanMessage, CellConfig, Cia402State, DriveSim, DriveSimConfig, Friction, LookupTable, Method,
    Nmt, NmtCommand, PlanRequest, PmcConfig, Rpdo1, SdoRequest, TWIN_SUBSTEPS_DEFAULT, TwinConfig,
    decode_frame, encode_sync, plan_adept, startup_sdo_writes, table_from_plan,
};

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The four drives at the table's start, started up and enabled as the executor does it, and
/// a closure that runs period `k` of the table on them (RPDOs, SYNC).
struct Streamed {
    sim: DriveSim,
    cell: CellConfig,
    table: LookupTable,
    now: Duration,
    k: u64,
}

impl Streamed {
    fn new(twin: bool) -> Self {
        let cell = CellConfig::load(&root().join("rt-config/cell.toml")).unwrap();
        let pmc = PmcConfig::load(&root().join("rt-config/pmc.toml")).unwrap();
        let req = PlanRequest {
            freq_hz: 1.0,
            method: Method::Heuristic,
            samples: 600,
        };
        let plan = plan_adept(&pmc, req).unwrap();
        let period_s = f64::from(cell.rt.period_us) / 1e6;
        let table = table_from_plan(&plan, &pmc.robot, period_s / 4.0, 1).unwrap();
        let mut cfg = DriveSimConfig::from_cell(&cell);
        for (d, psi) in cfg.drives.iter_mut().zip(table.records()[0].psi) {
            d.position_counts = d.units.rad_to_counts(psi).unwrap();
        }
        let sim = if twin {
            let t = TwinConfig {
                robot: pmc.robot,
                friction: [Friction::default(); 4],
                substeps: TWIN_SUBSTEPS_DEFAULT,
            };
            DriveSim::with_twin(&cfg, t).unwrap()
        } else {
            DriveSim::new(&cfg)
        };
        let mut s = Self {
            sim,
            cell,
            table,
            now: Duration::ZERO,
            k: 0,
        };
        s.start_up();
        s
    }

    fn start_up(&mut self) {
        let nmt = |command| Nmt {
            command,
            node: None,
        };
        self.sim.on_tick(self.now);
        self.sim
            .on_frame(&nmt(NmtCommand::EnterPreOperational).encode(), self.now);
        for d in &self.cell.drives {
            for w in startup_sdo_writes(d.node_id, &self.cell.drive_settings()) {
                self.sim
                    .on_frame(&SdoRequest::Download(w).encode(d.node_id), self.now);
            }
        }
        self.sim
            .on_frame(&nmt(NmtCommand::Start).encode(), self.now);
        let mut controlword = 0;
        for _ in 0..20 {
            let states = self.period(controlword, false);
            if states.iter().all(|s| *s == Cia402State::OperationEnabled) {
                return;
            }
            controlword = states[0]
                .command_to_enable()
                .map_or(controlword, |c| c.controlword());
        }
        panic!("the drives did not enable");
    }

    /// One period: the four RPDO1 (the table's command at this period if `stream`, else its
    /// start), the SYNC; the drives' states from their TPDOs.
    fn period(&mut self, controlword: u16, stream: bool) -> [Cia402State; 4] {
        let period_s = f64::from(self.cell.rt.period_us) / 1e6;
        self.now += Duration::from_micros(self.cell.rt.period_us.into());
        let t = if stream {
            self.k as f64 * period_s
        } else {
            0.0
        };
        let sp = self.table.command_at(t, period_s);
        for (j, d) in self.cell.drives.iter().enumerate() {
            let rpdo = Rpdo1 {
                controlword,
                target_position_counts: d.units.rad_to_counts(sp.psi[j]).unwrap(),
                torque_offset_permille: d.units.nm_to_permille(sp.tau_ff[j]).unwrap(),
            };
            self.sim.on_frame(&rpdo.encode(d.node_id), self.now);
        }
        if stream {
            self.k += 1;
        }
        let mut states = [Cia402State::NotReadyToSwitchOn; 4];
        let mut j = 0;
        for f in self.sim.on_frame(&encode_sync(), self.now) {
            if let Ok(CanMessage::Tpdo1(_, t)) = decode_frame(&f)
                && j < 4
            {
                states[j] = Cia402State::from_statusword(t.statusword)
                    .unwrap_or(Cia402State::NotReadyToSwitchOn);
                j += 1;
            }
        }
        states
    }
}

fn sync_periods(c: &mut Criterion) {
    let mut g = c.benchmark_group("drive-sim: one 2 ms SYNC period of the four drives");
    for (name, twin) in [("twin", true), ("ideal", false)] {
        let mut s = Streamed::new(twin);
        g.bench_function(name, |b| {
            b.iter(|| {
                let states = s.period(0x0F, true);
                assert_eq!(states[0], Cia402State::OperationEnabled, "{name}");
                black_box(states)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, sync_periods);
criterion_main!(benches);
