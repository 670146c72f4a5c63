//! The real-time path allocates nothing and takes no lock: proven by a counting global
//! allocator over more than 10 000 cycles (table switches included), and by a scan of the RT
//! modules' code for lock types.
//!
//! Its own test binary, so the global allocator counts only this file's tests; the counters are
//! per thread, so the test harness's own threads do not disturb them.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::atomic::AtomicBool;

use peppermill::{
    CanFrame, CanIoError, CanMessage, CanPort, CellConfig, Cia402State, Clock, ControlCommand,
    CycleConfig, CycleInput, CycleState, Heartbeat, LookupTable, LoopControl, ManualClock,
    NmtState, NodeId, PathRecord, Phase, StopReason, TableHeader, TableKind, TableMethod,
    TableOffer, TableOutcome, TableRecord, TelemetryConsumer, Tpdo1, control_mailbox, decode_frame,
    run_loop, table_mailbox, telemetry_queue,
};

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static DEALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn bump(c: &'static std::thread::LocalKey<Cell<u64>>) {
    // try_with: the allocator also runs while thread locals are torn down.
    let _ = c.try_with(|c| c.set(c.get() + 1));
}

/// The system allocator, counting allocations (alloc, alloc_zeroed, realloc) and frees per
/// thread.
struct Counting;

// SAFETY: every method forwards to `System` with its arguments unchanged, so `System`'s
// `GlobalAlloc` contract carries over; the counters touch no memory the allocator hands out.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        bump(&ALLOCS);
        // SAFETY: the caller upholds `alloc`'s contract, forwarded as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        bump(&ALLOCS);
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump(&ALLOCS);
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        bump(&DEALLOCS);
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn alloc_counts() -> (u64, u64) {
    (ALLOCS.with(Cell::get), DEALLOCS.with(Cell::get))
}

fn cell() -> CellConfig {
    CellConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("rt-config/cell.toml")).unwrap()
}

const START: [f64; 4] = [1.0, -2.0, 200.0, 3.0];

/// One cycle of `n` samples 2 ms apart, at rest at its start (`1 - cos`).
fn table(id: u64, start: [f64; 4], amp_rad: f64, n: usize) -> LookupTable {
    let h = 0.002;
    let cycle = n as f64 * h;
    let w = std::f64::consts::TAU / cycle;
    let records = (0..n)
        .map(|k| {
            let t = k as f64 * h;
            let mut r = TableRecord {
                t_s: t,
                psi: start,
                psi_dot: [0.0; 4],
                tau_ff: [0.0; 4],
            };
            for j in 0..4 {
                r.psi[j] += amp_rad * (1.0 - (w * t).cos());
                r.psi_dot[j] = amp_rad * w * (w * t).sin();
                r.tau_ff[j] = 0.4 + 0.2 * (w * t).sin();
            }
            r
        })
        .collect();
    let header = TableHeader {
        method: TableMethod::Heuristic,
        model_hash: 1,
        frequency_hz: 1.0 / cycle,
        cycle_time_s: cycle,
        sample_period_s: h,
        table_id: id,
    };
    LookupTable::new(header, records).unwrap()
}

/// The frames of one tick from drives at `counts` in Operation Enabled: TPDO1 and heartbeat per
/// drive, the TPDO of `missing` left out.
fn feed(nodes: [NodeId; 4], counts: [i32; 4], missing: Option<usize>) -> Vec<CanFrame> {
    let mut f = Vec::new();
    for j in 0..4 {
        if missing != Some(j) {
            let t = Tpdo1 {
                statusword: 0x1237,
                position_actual_counts: counts[j],
                torque_actual_permille: 250,
            };
            f.push(t.encode(nodes[j]));
        }
        let hb = Heartbeat {
            state: NmtState::Operational,
        };
        f.push(hb.encode(nodes[j]));
    }
    f
}

/// 10 000 ticks of the cyclic function on a manual clock, fed from pre-built frame arrays,
/// with three table switches and one refusal inside the counted region: zero allocations and
/// zero frees.
#[test]
fn the_cyclic_function_allocates_nothing_over_10000_cycles_with_table_switches() {
    const TICKS: u64 = 10_000;
    let cfg = CycleConfig::from_cell(&cell());
    let counts: [i32; 4] = std::array::from_fn(|j| cfg.units[j].rad_to_counts(START[j]).unwrap());
    let normal = feed(cfg.node_ids, counts, None);
    let missing = feed(cfg.node_ids, counts, Some(2));
    let (mut tx, rx) = table_mailbox();
    let mut state = CycleState::new(cfg, counts, rx, 0);
    let clock = ManualClock::new(0);
    // Everything that allocates happens here, before the counted region: the tables are boxed,
    // the place for the returned ones is reserved.
    let mut far = START;
    far[1] += 1.0;
    let mut offers = vec![
        TableOffer::new(table(4, START, 0.3, 40)),
        TableOffer::new(table(3, far, 0.2, 50)),
        TableOffer::new(table(2, START, 0.1, 60)),
    ];
    let mut returned: Vec<Box<TableOffer>> = Vec::with_capacity(8);
    tx.offer(TableOffer::new(table(1, START, 0.5, 50))).unwrap();
    let mut first_ids = [0u64; 4];

    let before = alloc_counts();
    for tick in 0..TICKS {
        match tick {
            // Mid-cycle offers: each waits for its table's next boundary.
            1_010 | 4_020 | 7_030 => {
                if let Some(o) = offers.pop() {
                    let _ = tx.offer(o);
                }
            }
            _ => {}
        }
        if let Some(o) = tx.take_returned() {
            returned.push(o); // capacity reserved: no allocation
        }
        let received = if tick % 100 == 99 { &missing } else { &normal };
        let input = CycleInput {
            tick,
            now_ns: clock.now_ns(),
            received,
            stop: None,
            wake_latency_ns: 0,
            deadline_misses: 0,
        };
        let frames = state.step(&input);
        std::hint::black_box(frames);
        match tick {
            0 => first_ids[0] = state.telemetry().table_id,
            3_000 => first_ids[1] = state.telemetry().table_id,
            6_000 => first_ids[2] = state.telemetry().table_id,
            9_000 => first_ids[3] = state.telemetry().table_id,
            _ => {}
        }
        clock.sleep_until_ns(clock.now_ns() + cfg.period_ns);
    }
    let after = alloc_counts();

    assert_eq!(
        (after.0 - before.0, after.1 - before.1),
        (0, 0),
        "allocations and frees in {TICKS} cycles"
    );
    assert_eq!(state.phase(), Phase::Running);
    // Table 1 from the start, table 2 after 1010, table 3 (elsewhere) refused, table 4 in.
    assert_eq!(first_ids, [1, 2, 2, 4]);
    let c = state.counters();
    assert_eq!((c.tables_switched, c.tables_refused), (3, 1));
    assert_eq!(c.tpdo_missing, TICKS / 100);
    assert_eq!(tx.outcome(), Some(TableOutcome::Accepted { seq: 4 }));
    // Tables 1 and 2 came back when replaced, table 3 when refused.
    let mut back: Vec<u64> = returned
        .iter()
        .map(|o| o.table().header().table_id)
        .collect();
    back.sort_unstable();
    assert_eq!(back, [1, 2, 3]);
    println!(
        "{TICKS} cycles: {} allocations, {} frees; {} switches, {} refusal",
        after.0 - before.0,
        after.1 - before.1,
        c.tables_switched,
        c.tables_refused
    );
}

/// Drives that follow the controlword (CiA 402 transitions) and the targets, answering every
/// SYNC with a TPDO1 and a heartbeat; the telemetry consumer rides along and empties the queue
/// at every SYNC, so the region also covers dequeuing. Allocation-free itself.
struct Drives<'q> {
    nodes: [NodeId; 4],
    state: [Cia402State; 4],
    prev: [u16; 4],
    rpdo: [(u16, i32, i16); 4],
    position: [i32; 4],
    inbox: [CanFrame; 8],
    inbox_len: usize,
    inbox_next: usize,
    consumer: TelemetryConsumer<'q>,
    dequeued: u64,
    last_tick: u64,
}

impl CanPort for Drives<'_> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanIoError> {
        match decode_frame(frame) {
            Ok(CanMessage::Rpdo1(n, r)) => {
                let j = (n.get() - 1) as usize;
                self.rpdo[j] = (
                    r.controlword,
                    r.target_position_counts,
                    r.torque_offset_permille,
                );
            }
            Ok(CanMessage::Sync) => {
                self.inbox_len = 0;
                self.inbox_next = 0;
                for j in 0..4 {
                    let (cw, target, _) = self.rpdo[j];
                    self.state[j] = self.state[j].on_controlword(cw, self.prev[j]);
                    self.prev[j] = cw;
                    if self.state[j] == Cia402State::OperationEnabled {
                        self.position[j] = target;
                    }
                    let t = Tpdo1 {
                        statusword: self.state[j].statusword_bits(),
                        position_actual_counts: self.position[j],
                        torque_actual_permille: 0,
                    };
                    self.inbox[self.inbox_len] = t.encode(self.nodes[j]);
                    let hb = Heartbeat {
                        state: NmtState::Operational,
                    };
                    self.inbox[self.inbox_len + 1] = hb.encode(self.nodes[j]);
                    self.inbox_len += 2;
                }
                while let Some(s) = self.consumer.dequeue() {
                    self.dequeued += 1;
                    self.last_tick = s.tick;
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanIoError> {
        if self.inbox_next < self.inbox_len {
            self.inbox_next += 1;
            Ok(Some(self.inbox[self.inbox_next - 1]))
        } else {
            Ok(None)
        }
    }
}

/// The whole RT loop (`run_loop`: sleep, reads, the cyclic function, writes, telemetry
/// enqueue, overrun accounting) from Switch On Disabled through 10 000 cycles in Operation
/// Enabled with a table, then quick stop and disable: zero allocations and zero frees.
#[test]
fn the_rt_loop_allocates_nothing_from_enable_to_disable() {
    const CYCLES: u64 = 10_000;
    let cfg = CycleConfig::from_cell(&cell());
    let counts: [i32; 4] = std::array::from_fn(|j| cfg.units[j].rad_to_counts(START[j]).unwrap());
    let (mut tx, rx) = table_mailbox();
    tx.offer(TableOffer::new(table(1, START, 0.5, 50))).unwrap();
    let clock = ManualClock::new(5_000_000_000);
    let mut state = CycleState::new(cfg, counts, rx, clock.now_ns());
    let mut queue = telemetry_queue();
    let (mut producer, consumer) = queue.split();
    let sync = peppermill::encode_sync();
    let mut drives = Drives {
        nodes: cfg.node_ids,
        state: [Cia402State::SwitchOnDisabled; 4],
        prev: [0; 4],
        rpdo: [(0, 0, 0); 4],
        position: counts,
        inbox: [sync; 8],
        inbox_len: 0,
        inbox_next: 0,
        consumer,
        dequeued: 0,
        last_tick: 0,
    };
    let stop = AtomicBool::new(false);
    let control = LoopControl {
        stop: &stop,
        running_cycles: Some(CYCLES),
    };

    let before = alloc_counts();
    let summary = run_loop(&clock, &mut drives, &mut state, &mut producer, &control);
    let after = alloc_counts();

    assert_eq!(
        (after.0 - before.0, after.1 - before.1),
        (0, 0),
        "allocations and frees in {} loop cycles",
        summary.cycles_run
    );
    assert_eq!(
        summary.stop_reason,
        Some(StopReason::CyclesDone { cycles: CYCLES })
    );
    assert_eq!(summary.final_phase, Phase::Done);
    assert_eq!(summary.running_ticks, CYCLES);
    assert_eq!((summary.deadline_misses, summary.telemetry_dropped), (0, 0));
    assert_eq!(summary.frames_sent, 5 * summary.cycles_run);
    assert_eq!(summary.counters.tables_switched, 1);
    assert_eq!(drives.state, [Cia402State::SwitchOnDisabled; 4]);
    // Every sample but the last (queued after the last SYNC) was dequeued inside the region.
    assert_eq!(drives.dequeued + 1, summary.telemetry_queued);
    assert_eq!(drives.last_tick + 2, summary.ticks);
    println!(
        "run_loop: {} cycles ({} in Operation Enabled): {} allocations, {} frees",
        summary.cycles_run,
        summary.running_ticks,
        after.0 - before.0,
        after.1 - before.1
    );
}

/// The counter itself works: one box is one allocation and one free.
#[test]
fn the_counter_sees_an_allocation() {
    let before = alloc_counts();
    drop(std::hint::black_box(Box::new(7u64)));
    let after = alloc_counts();
    assert_eq!((after.0 - before.0, after.1 - before.1), (1, 1));
}

/// [`table`] with path data (the path parameter is the table's time: `s_dot = 1`, `b = tau_ff -
/// c`), so that the loop can re-time it.
fn table_v2(id: u64, start: [f64; 4], amp_rad: f64, n: usize) -> LookupTable {
    let v1 = table(id, start, amp_rad, n);
    let c = [0.3, 0.2, -0.1, 0.1];
    let path = v1
        .records()
        .iter()
        .map(|r| PathRecord {
            s: r.t_s,
            s_dot: 1.0,
            s_ddot: 0.0,
            dpsi_ds: r.psi_dot,
            a: [0.05; 4],
            b: std::array::from_fn(|j| r.tau_ff[j] - c[j]),
            c,
        })
        .collect();
    LookupTable::with_path(*v1.header(), TableKind::Cycle, v1.records().to_vec(), path).unwrap()
}

/// 10 000 ticks of a re-timed table: override changes, controlled stops on the path and
/// resumes, a stop at the cycle's end, a torque at its peak (the fault's controlled stop), a
/// refused table (its controlled stop) and table switches at rest, all inside the counted
/// region: zero allocations and zero frees.
#[test]
fn stops_resumes_and_override_changes_allocate_nothing() {
    const TICKS: u64 = 10_000;
    let cfg = CycleConfig::from_cell(&cell());
    let counts: [i32; 4] = std::array::from_fn(|j| cfg.units[j].rad_to_counts(START[j]).unwrap());
    let normal = feed(cfg.node_ids, counts, None);
    let peak = cfg.units[1].nm_to_permille(cfg.peak_torque_nm[1]).unwrap();
    let saturated: Vec<CanFrame> = normal
        .iter()
        .map(|f| match decode_frame(f) {
            Ok(CanMessage::Tpdo1(node, mut t)) if node == cfg.node_ids[1] => {
                t.torque_actual_permille = peak;
                t.encode(node)
            }
            _ => *f,
        })
        .collect();
    let (mut tx, rx) = table_mailbox();
    let (mut ctl, control) = control_mailbox();
    let mut state = CycleState::new(cfg, counts, rx, 0);
    state.set_control(control);
    let mut far = START;
    far[1] += 1.0;
    let mut offers = vec![
        TableOffer::new(table_v2(3, far, 0.2, 50)),
        TableOffer::new(table_v2(2, START, 0.1, 60)),
    ];
    let mut returned: Vec<Box<TableOffer>> = Vec::with_capacity(8);
    tx.offer(TableOffer::new(table_v2(1, START, 0.5, 200)))
        .unwrap();
    let commands = [
        (500, ControlCommand::Override(0.5)),
        (1_500, ControlCommand::Stop),
        (2_000, ControlCommand::Override(0.3)),
        (2_500, ControlCommand::Resume),
        (3_500, ControlCommand::Override(1.0)),
        (4_000, ControlCommand::StopAtCycleEnd),
        (5_000, ControlCommand::Resume),
        (6_600, ControlCommand::Resume),
        (8_600, ControlCommand::Resume),
    ];
    let mut seqs = Vec::with_capacity(commands.len());
    let mut modes = Vec::with_capacity(64);

    let before = alloc_counts();
    for tick in 0..TICKS {
        for (at, cmd) in &commands {
            if *at == tick {
                seqs.push(ctl.send(*cmd)); // capacity reserved: no allocation
            }
        }
        match tick {
            // At rest after the stop at the cycle's end: table 2 switches in there.
            4_500 => {
                if let Some(o) = offers.pop() {
                    let _ = tx.offer(o);
                }
            }
            // Elsewhere: refused at table 2's next boundary, a controlled stop.
            7_000 => {
                if let Some(o) = offers.pop() {
                    let _ = tx.offer(o);
                }
            }
            _ => {}
        }
        if let Some(o) = tx.take_returned() {
            returned.push(o);
        }
        let received = if (6_000..6_010).contains(&tick) {
            &saturated
        } else {
            &normal
        };
        let input = CycleInput {
            tick,
            now_ns: tick * cfg.period_ns,
            received,
            stop: None,
            wake_latency_ns: 0,
            deadline_misses: 0,
        };
        std::hint::black_box(state.step(&input));
        let mode = state.telemetry().path_state;
        if modes.last() != Some(&mode) && modes.len() < modes.capacity() {
            modes.push(mode);
        }
    }
    let after = alloc_counts();
    assert_eq!(
        (after.0 - before.0, after.1 - before.1),
        (0, 0),
        "allocations and frees in {TICKS} cycles"
    );
    assert_eq!(state.phase(), Phase::Running);
    for seq in &seqs {
        assert_eq!(ctl.outcome(*seq).is_some(), seq == seqs.last().unwrap());
    }
    let c = state.counters();
    assert_eq!(c.commands, commands.len() as u64);
    assert_eq!((c.tables_switched, c.tables_refused), (2, 1));
    // Requested stop, the torque fault's and the refusal's.
    assert_eq!(c.path_stops, 3);
    use pmc_proto::telemetry::*;
    for m in [
        PATH_OVERRIDE_RAMP,
        PATH_STOPPING,
        PATH_STOPPED,
        PATH_RESUMING,
        PATH_STOP_AT_CYCLE_END,
    ] {
        assert!(modes.contains(&m), "mode {m} never seen: {modes:?}");
    }
}

/// Code of `crates/pmc-rt/src/rt/<file>` without comments and without its `#[cfg(test)]` module.
fn rt_code(file: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("crates/pmc-rt/src/rt")
        .join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    let code = text.split("#[cfg(test)]").next().unwrap();
    code.lines()
        .map(|l| l.split("//").next().unwrap())
        .collect::<Vec<_>>()
        .join("\n")
}

/// No lock on the RT path, by construction: the modules the RT thread runs (the cyclic
/// function, the loop, the deadlines, the clock, the port, the hand-off, the telemetry queue)
/// name no lock type and call no `lock()`. The cyclic function and the deadline accounting
/// also name no allocating type (their data is fixed-size).
#[test]
fn the_rt_path_uses_no_lock_by_construction() {
    let rt_path = [
        "cycle.rs",
        "runner.rs",
        "deadline.rs",
        "clock.rs",
        "port.rs",
        "handoff.rs",
        "telemetry.rs",
        "os.rs",
        "playback.rs",
        "control.rs",
    ];
    for file in rt_path {
        let code = rt_code(file);
        for lock in [
            "Mutex", "RwLock", "Condvar", "Barrier", "Once", ".lock(", "mpsc",
        ] {
            assert!(
                !code.contains(lock),
                "crates/pmc-rt/src/rt/{file} uses {lock}"
            );
        }
    }
    for file in ["cycle.rs", "deadline.rs", "playback.rs"] {
        let code = rt_code(file);
        for alloc in [
            "Vec<",
            "Vec::",
            "vec!",
            "String",
            "format!",
            "Box::new",
            "to_string",
            "HashMap",
        ] {
            assert!(
                !code.contains(alloc),
                "crates/pmc-rt/src/rt/{file} uses {alloc}"
            );
        }
    }
}
