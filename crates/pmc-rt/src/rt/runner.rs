//! The RT thread: its set-up (SCHED_FIFO, CPU pinning, `mlockall`, a pre-faulted stack) and
//! the loop that runs the cyclic function at absolute deadlines.
//!
//! Per tick, and nothing else: sleep until the deadline (`clock_nanosleep`, `TIMER_ABSTIME`),
//! read every waiting frame (non-blocking `read`s into a fixed array), call
//! [`CycleState::step`], write its five frames, enqueue the telemetry sample (or drop and count
//! it), account for overruns. Generic over the [`Clock`] and the [`CanPort`], so tests run it
//! on a manual clock and scripted drives.

#![forbid(unsafe_code)]

use core::sync::atomic::{AtomicBool, Ordering};

use crate::can::{CanFrame, CanIoError, encode_sync};
use crate::config::CellRt;

use super::clock::Clock;
use super::cycle::{
    CycleCounters, CycleInput, CycleState, PathStopReason, Phase, StopReason, TX_FRAMES, TxReport,
};
use super::deadline::DeadlineTimer;
use super::os::{self, OsError};
use super::port::CanPort;
use super::telemetry::TelemetryProducer;

/// Most frames read per tick; more wait in the socket for the next tick (counted in
/// [`LoopSummary::rx_full`]). A tick normally brings 4 TPDOs and now and then heartbeats.
pub const RX_CAPACITY: usize = 64;

/// Bytes of stack the RT thread touches before the loop, so that (with `mlockall`) the loop
/// takes no page fault on its stack.
pub const STACK_PREFAULT_BYTES: usize = 128 * 1024;

/// How the loop is told to stop.
#[derive(Debug, Clone, Copy)]
pub struct LoopControl<'a> {
    /// Set (by the SIGINT/SIGTERM handler, or anyone) to stop in order.
    pub stop: &'a AtomicBool,
    /// Stop after this many ticks in Operation Enabled (`--cycles N`).
    pub running_cycles: Option<u64>,
}

/// What the loop did, for the executor's summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSummary {
    /// Ticks elapsed (deadlines, skipped ones included).
    pub ticks: u64,
    /// Ticks whose cycle ran (`ticks - deadline_misses`).
    pub cycles_run: u64,
    /// Ticks run in Operation Enabled.
    pub running_ticks: u64,
    /// Frames written.
    pub frames_sent: u64,
    /// Frames read.
    pub frames_received: u64,
    /// Failed CAN reads and writes.
    pub can_errors: u64,
    /// Remote, error or 29-bit frames read (skipped).
    pub unsupported_frames: u64,
    /// Ticks that filled the receive array (more frames waited).
    pub rx_full: u64,
    /// Deadlines missed (late wake-ups and cycles that overran).
    pub deadline_misses: u64,
    /// Latest wake-up after a deadline (ns).
    pub max_wake_latency_ns: u64,
    /// Telemetry samples queued.
    pub telemetry_queued: u64,
    /// Telemetry samples dropped because the queue was full.
    pub telemetry_dropped: u64,
    /// The cycle's frame and table counters.
    pub counters: CycleCounters,
    /// Why the loop stopped the drives.
    pub stop_reason: Option<StopReason>,
    /// The first controlled stop on the path and why (the operator, or a fault's reaction).
    pub path_stop_reason: Option<PathStopReason>,
    /// The phase it ended in ([`Phase::Done`] unless the caller stopped it early).
    pub final_phase: Phase,
}

impl Default for LoopSummary {
    fn default() -> Self {
        Self {
            ticks: 0,
            cycles_run: 0,
            running_ticks: 0,
            frames_sent: 0,
            frames_received: 0,
            can_errors: 0,
            unsupported_frames: 0,
            rx_full: 0,
            deadline_misses: 0,
            max_wake_latency_ns: 0,
            telemetry_queued: 0,
            telemetry_dropped: 0,
            counters: CycleCounters::default(),
            stop_reason: None,
            path_stop_reason: None,
            final_phase: Phase::Enabling,
        }
    }
}

/// Runs the loop from the state's current phase until [`Phase::Done`]: the first deadline is
/// one period after the call.
///
/// Allocation-free and lock-free (tests/rt_alloc.rs counts it); the only system calls are the
/// port's reads and writes and the clock's sleep and reads.
pub fn run_loop<C: Clock, P: CanPort>(
    clock: &C,
    port: &mut P,
    state: &mut CycleState,
    telemetry: &mut TelemetryProducer<'_>,
    control: &LoopControl<'_>,
) -> LoopSummary {
    let period_ns = state.config().period_ns;
    let mut timer = DeadlineTimer::new(clock.now_ns().saturating_add(period_ns), period_ns);
    let mut rx = [encode_sync(); RX_CAPACITY];
    let mut s = LoopSummary::default();
    loop {
        clock.sleep_until_ns(timer.deadline_ns());
        let woke_ns = clock.now_ns();
        let wake = timer.on_wake(woke_ns);
        s.max_wake_latency_ns = s.max_wake_latency_ns.max(wake.lateness_ns);
        let n = receive(port, &mut rx, &mut s);
        // Relaxed: the flag carries no data; it is polled once per tick.
        let stop = if control.stop.load(Ordering::Relaxed) {
            Some(StopReason::Requested)
        } else {
            match control.running_cycles {
                Some(cycles) if state.running_ticks() >= cycles => {
                    Some(StopReason::CyclesDone { cycles })
                }
                _ => None,
            }
        };
        let input = CycleInput {
            tick: wake.tick,
            now_ns: woke_ns,
            received: &rx[..n],
            stop,
            wake_latency_ns: wake.lateness_ns,
            deadline_misses: timer.missed(),
        };
        // Every frame is tried even after a refusal (the SYNC matters most); the socket is
        // non-blocking, so a full queue or a downed link returns at once.
        let mut tx = TxReport::default();
        for (i, frame) in state.step(&input).iter().enumerate() {
            match port.send(frame) {
                Ok(()) => {
                    s.frames_sent += 1;
                    tx.sync_written = i + 1 == TX_FRAMES;
                }
                Err(e) => {
                    s.can_errors += 1;
                    tx.failed += 1;
                    tx.errno = errno_of(&e);
                }
            }
        }
        state.after_writes(tx);
        s.cycles_run += 1;
        let mut sample = *state.telemetry();
        sample.frames_sent = s.frames_sent;
        sample.frames_received = s.frames_received;
        sample.can_errors = s.can_errors;
        sample.bad_frames += s.unsupported_frames;
        sample.telemetry_dropped = s.telemetry_dropped;
        // SYNC POINT: `enqueue` writes the slot, then stores the queue's tail with Release,
        // pairing with the Acquire load of the tail in the publisher's `dequeue`. A full queue
        // returns the sample at once: dropped and counted, never waited for.
        match telemetry.enqueue(sample) {
            Ok(()) => s.telemetry_queued += 1,
            Err(_) => s.telemetry_dropped += 1,
        }
        if state.phase() == Phase::Done {
            break;
        }
        timer.on_cycle_end(clock.now_ns());
    }
    s.ticks = timer.tick().saturating_add(1);
    s.running_ticks = state.running_ticks();
    s.deadline_misses = timer.missed();
    s.counters = *state.counters();
    s.stop_reason = state.stop_reason();
    s.path_stop_reason = state.path_stop_reason();
    s.final_phase = state.phase();
    s
}

/// The errno behind a failed write, for [`StopReason::CanDown`].
fn errno_of(e: &CanIoError) -> i32 {
    match e {
        CanIoError::WouldBlock => libc::EAGAIN,
        CanIoError::TimedOut => libc::ETIMEDOUT,
        CanIoError::TxQueueFull => libc::ENOBUFS,
        CanIoError::FdOnClassicBus => libc::EINVAL,
        CanIoError::Unsupported(_) => libc::EPROTO,
        CanIoError::Os(errno) => *errno,
        CanIoError::Io(_) => libc::EIO,
    }
}

/// Reads every waiting frame into `rx` (at most [`RX_CAPACITY`] reads); returns how many.
fn receive<P: CanPort>(
    port: &mut P,
    rx: &mut [CanFrame; RX_CAPACITY],
    s: &mut LoopSummary,
) -> usize {
    let mut n = 0;
    for _ in 0..RX_CAPACITY {
        match port.try_recv() {
            Ok(Some(frame)) => {
                rx[n] = frame;
                n += 1;
                s.frames_received += 1;
            }
            Ok(None) => return n,
            Err(CanIoError::Unsupported(_)) => s.unsupported_frames += 1,
            Err(_) => {
                s.can_errors += 1;
                return n;
            }
        }
    }
    s.rx_full += 1;
    n
}

/// What [`prepare_rt_thread`] achieved. The executor runs either way; without these the
/// timing is not real-time (docs/rt.md, "Privileges").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtSetupReport {
    /// `mlockall`, if `rt.mlockall` asked for it.
    pub mlockall: Option<Result<(), OsError>>,
    /// SCHED_FIFO at this priority.
    pub sched_fifo: (u8, Result<(), OsError>),
    /// Pinning to this CPU.
    pub affinity: (u16, Result<(), OsError>),
}

impl RtSetupReport {
    /// One line naming everything that failed, or `None` when all succeeded.
    pub fn warning(&self) -> Option<String> {
        let mut failed = Vec::new();
        if let Some(Err(e)) = self.mlockall {
            failed.push(format!("mlockall ({e})"));
        }
        if let (p, Err(e)) = self.sched_fifo {
            failed.push(format!("SCHED_FIFO priority {p} ({e})"));
        }
        if let (cpu, Err(e)) = self.affinity {
            failed.push(format!("pinning to CPU {cpu} ({e})"));
        }
        if failed.is_empty() {
            return None;
        }
        let privilege = [self.mlockall.and_then(Result::err), self.sched_fifo.1.err()]
            .into_iter()
            .flatten()
            .any(|e| e.is_permission() || e.errno == libc::ENOMEM);
        Some(format!(
            "warning: the RT thread runs without {}; timing is not real-time{}",
            failed.join(", "),
            if privilege {
                " (needs root, or CAP_SYS_NICE and CAP_IPC_LOCK / a memlock limit: see docs/rt.md)"
            } else {
                ""
            }
        ))
    }
}

/// Prepares the calling thread for the loop: `mlockall` (if `rt.mlockall`), SCHED_FIFO at
/// `rt.sched-fifo-priority`, pinning to `rt.cpu`, then touches [`STACK_PREFAULT_BYTES`] of
/// stack. Failures are reported, not fatal.
pub fn prepare_rt_thread(rt: &CellRt) -> RtSetupReport {
    let mlockall = rt.mlockall.then(os::lock_all_memory);
    let sched_fifo = (
        rt.sched_fifo_priority,
        os::set_current_thread_fifo(rt.sched_fifo_priority),
    );
    let affinity = (rt.cpu, os::pin_current_thread(rt.cpu));
    prefault_stack();
    RtSetupReport {
        mlockall,
        sched_fifo,
        affinity,
    }
}

#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; STACK_PREFAULT_BYTES];
    // black_box keeps the writes: every page of `buf` is touched, hence mapped (and locked).
    std::hint::black_box(&mut buf);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::{CanMessage, Cia402State, decode_frame};
    use crate::ipc::TelemetrySample;
    use crate::rt::clock::ManualClock;
    use crate::rt::cycle::CycleConfig;
    use crate::rt::handoff::{TableOffer, table_mailbox};
    use crate::rt::telemetry::telemetry_queue;
    use crate::rt::testkit::{FakeDrives, cell};
    use crate::table::{LookupTable, TableHeader, TableMethod, TableRecord};

    fn flat_table(id: u64, psi: [f64; 4]) -> LookupTable {
        let header = TableHeader {
            method: TableMethod::None,
            model_hash: 1,
            frequency_hz: 10.0,
            cycle_time_s: 0.1,
            sample_period_s: 0.05,
            table_id: id,
        };
        let r = |t_s, tau| TableRecord {
            t_s,
            psi,
            psi_dot: [0.0; 4],
            tau_ff: [tau; 4],
        };
        LookupTable::new(header, vec![r(0.0, 0.2), r(0.05, 0.4)]).unwrap()
    }

    struct Run {
        summary: LoopSummary,
        samples: Vec<TelemetrySample>,
        sent: Vec<crate::can::CanFrame>,
        final_states: [Cia402State; 4],
    }

    fn run(configure: impl FnOnce(&mut FakeDrives<'_>), cycles: u64, stop: bool) -> Run {
        let cell = cell();
        let cfg = CycleConfig::from_cell(&cell);
        let clock = ManualClock::new(1_000_000_000);
        let counts = [1000, -2000, 3000, -4000];
        let mut drives = FakeDrives::operational(&cell, counts);
        drives.clock = Some(&clock);
        configure(&mut drives);
        let (mut tx, rx) = table_mailbox();
        let psi = core::array::from_fn(|j| cfg.units[j].counts_to_rad(counts[j]));
        tx.offer(TableOffer::new(flat_table(5, psi))).unwrap();
        let mut state = CycleState::new(cfg, counts, rx, clock.now_ns());
        let mut q = telemetry_queue();
        let (mut producer, mut consumer) = q.split();
        let flag = AtomicBool::new(stop);
        let control = LoopControl {
            stop: &flag,
            running_cycles: Some(cycles),
        };
        let summary = run_loop(&clock, &mut drives, &mut state, &mut producer, &control);
        let mut samples = Vec::new();
        while let Some(s) = consumer.dequeue() {
            samples.push(s);
        }
        Run {
            summary,
            samples,
            sent: drives.sent.clone(),
            final_states: drives.state,
        }
    }

    #[test]
    fn a_whole_run_enables_streams_and_stops_in_order() {
        let r = run(|_| {}, 100, false);
        let s = r.summary;
        assert_eq!(s.stop_reason, Some(StopReason::CyclesDone { cycles: 100 }));
        assert_eq!((s.final_phase, s.running_ticks), (Phase::Done, 100));
        assert_eq!(s.deadline_misses, 0);
        assert_eq!(s.ticks, s.cycles_run);
        assert_eq!(s.frames_sent, 5 * s.cycles_run);
        assert_eq!(s.frames_sent, r.sent.len() as u64);
        assert_eq!(s.counters.tpdo_missing, 0);
        assert_eq!(s.counters.tables_switched, 1);
        assert_eq!((s.telemetry_queued, s.telemetry_dropped), (s.cycles_run, 0));
        assert_eq!(r.final_states, [Cia402State::SwitchOnDisabled; 4]);
        // Every tick: RPDO1 to nodes 1..4, then SYNC.
        for (k, chunk) in r.sent.chunks(5).enumerate() {
            let ids: Vec<u16> = chunk.iter().map(|f| f.id()).collect();
            assert_eq!(ids, [0x201, 0x202, 0x203, 0x204, 0x080], "tick {k}");
        }
        // Drive 1's controlwords, collapsed: unknown state, the enable sequence, operation,
        // quick stop, disable voltage.
        let mut cws: Vec<u16> = r
            .sent
            .iter()
            .filter_map(|f| match decode_frame(f) {
                Ok(CanMessage::Rpdo1(n, p)) if n.get() == 1 => Some(p.controlword),
                _ => None,
            })
            .collect();
        cws.dedup();
        assert_eq!(cws, [0x00, 0x06, 0x07, 0x0F, 0x02, 0x00]);
        // The telemetry: one sample per tick, in order, table 5 while running.
        assert_eq!(r.samples.len() as u64, s.cycles_run);
        assert!(r.samples.windows(2).all(|w| w[1].tick == w[0].tick + 1));
        assert!(r.samples.iter().any(|x| x.table_id == 5));
        let last = r.samples.last().unwrap();
        assert_eq!(last.frames_sent, s.frames_sent);
        assert_eq!(last.flags & crate::rt::FLAG_DONE, crate::rt::FLAG_DONE);
    }

    #[test]
    fn overruns_skip_to_the_next_deadline_and_count_every_missed_one() {
        let p = 2_000_000; // the shipped period, ns
        let r = run(
            |d| {
                d.slow_syncs.push((10, 5 * p / 2)); // the cycle of SYNC 10 takes 2.5 periods
                d.late_wakes.push((20, 16 * p / 5)); // the wake-up after SYNC 20 is 3.2 late
            },
            60,
            false,
        );
        assert_eq!(r.summary.deadline_misses, 2 + 3);
        assert_eq!(r.summary.ticks, r.summary.cycles_run + 5);
        let ticks: Vec<u64> = r.samples.iter().map(|s| s.tick).collect();
        let gaps: Vec<(u64, u64)> = ticks
            .windows(2)
            .filter(|w| w[1] != w[0] + 1)
            .map(|w| (w[0], w[1]))
            .collect();
        // SYNC 20 is the 21st cycle run: tick 22, after the first skip.
        assert_eq!(gaps, [(10, 13), (22, 26)]);
        let late = r.samples.iter().find(|s| s.tick == 26).unwrap();
        assert_eq!(late.deadline_misses, 5);
        assert_eq!(late.wake_latency_ns, p / 5);
        assert_eq!(r.summary.max_wake_latency_ns, p / 5);
        // Frames never double up after a skip: still five per cycle run.
        assert_eq!(r.summary.frames_sent, 5 * r.summary.cycles_run);
    }

    #[test]
    fn a_silent_drive_stops_the_cell_and_the_loop_still_ends() {
        let r = run(|d| d.silent[1] = true, 1_000, false);
        assert!(matches!(
            r.summary.stop_reason,
            Some(StopReason::TpdoMissing { drive, cycles: 3 }) if drive.motor == 1
        ));
        assert_eq!(r.summary.final_phase, Phase::Done);
        assert_eq!(r.summary.running_ticks, 0);
        // The three others were stopped: they never got enabled, and ended disabled.
        assert_eq!(r.final_states[0], Cia402State::SwitchOnDisabled);
    }

    #[test]
    fn an_emcy_stops_the_cell() {
        let r = run(|d| d.emcy(2, 0x4310), 1_000, false);
        assert!(matches!(
            r.summary.stop_reason,
            Some(StopReason::Emcy { error_code: 0x4310, drive, .. }) if drive.motor == 2
        ));
        assert_eq!(r.summary.counters.emcy, 1);
        assert_eq!(r.summary.final_phase, Phase::Done);
    }

    fn controlwords_of_cycle(sent: &[crate::can::CanFrame], cycle: usize) -> Vec<u16> {
        sent.chunks(5)
            .nth(cycle)
            .unwrap()
            .iter()
            .filter_map(|f| match decode_frame(f) {
                Ok(CanMessage::Rpdo1(_, p)) => Some(p.controlword),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_link_down_for_fewer_than_the_limit_is_counted_and_the_loop_carries_on() {
        // Cycles 20, 21, 22 (sends 100..115): every write fails with ENETDOWN.
        let r = run(
            |d| d.fail_sends.push((100, 115, libc::ENETDOWN)),
            100,
            false,
        );
        let s = r.summary;
        assert_eq!(s.stop_reason, Some(StopReason::CyclesDone { cycles: 100 }));
        assert_eq!(
            (s.counters.tx_failed_ticks, s.counters.tx_fail_run_max),
            (3, 3)
        );
        assert_eq!(s.can_errors, 15);
        assert_eq!(s.frames_sent, 5 * s.cycles_run - 15);
        // No SYNC went out in those cycles, so no TPDO was due: missed-tpdo-limit (3) is not
        // tripped by the executor's own silence.
        assert_eq!(s.counters.tpdo_missing, 0);
    }

    #[test]
    fn a_link_down_for_good_ends_the_loop_after_tx_fail_limit_cycles_with_can_down() {
        let r = run(
            |d| d.fail_sends.push((100, u64::MAX, libc::ENETDOWN)),
            1_000,
            false,
        );
        let s = r.summary;
        assert_eq!(
            s.stop_reason,
            Some(StopReason::CanDown {
                errno: libc::ENETDOWN,
                cycles: 10
            })
        );
        assert_eq!(s.final_phase, Phase::Done);
        // Cycles 0..20 went out, 20..30 failed; the 10th failing cycle is the last.
        assert_eq!((s.cycles_run, s.counters.tx_failed_ticks), (30, 10));
        assert_eq!(s.frames_sent, 100);
        assert_eq!(
            r.samples.len() as u64,
            s.cycles_run,
            "every tick's sample kept"
        );
        let last = r.samples.last().unwrap();
        let want = crate::rt::FLAG_DONE | crate::rt::FLAG_FAULT;
        assert_eq!(last.flags & want, want);
        assert_eq!(last.can_errors, 50);
        let text = StopReason::CanDown {
            errno: libc::ENETDOWN,
            cycles: 10,
        }
        .to_string();
        assert!(text.starts_with("CanDown: "), "{text}");
        assert!(text.contains("errno 100: Network is down"), "{text}");
    }

    #[test]
    fn a_refused_sync_is_a_failed_cycle_and_persisting_stops_like_a_downed_link() {
        // From cycle 20 on, only the SYNC (the 5th frame) is refused with ENOBUFS.
        let r = run(
            |d| {
                for k in 20..100 {
                    d.fail_sends.push((5 * k + 4, 5 * k + 5, libc::ENOBUFS));
                }
            },
            1_000,
            false,
        );
        let s = r.summary;
        assert_eq!(
            s.stop_reason,
            Some(StopReason::CanDown {
                errno: libc::ENOBUFS,
                cycles: 10
            })
        );
        assert_eq!((s.cycles_run, s.frames_sent), (30, 5 * 20 + 4 * 10));
        assert_eq!(s.counters.tpdo_missing, 0, "no SYNC out, no TPDO due");
    }

    #[test]
    fn an_overrun_within_the_limit_is_counted_and_the_loop_carries_on() {
        let p = 2_000_000;
        let r = run(|d| d.late_wakes.push((30, 10 * p + p / 5)), 100, false);
        let s = r.summary;
        assert_eq!(s.stop_reason, Some(StopReason::CyclesDone { cycles: 100 }));
        assert_eq!((s.deadline_misses, s.counters.skipped_max), (10, 10));
        assert_eq!(s.frames_sent, 5 * s.cycles_run, "nothing doubled");
    }

    #[test]
    fn an_overrun_beyond_the_limit_quick_stops_in_the_first_cycle_after_it() {
        let p = 2_000_000;
        let r = run(|d| d.late_wakes.push((30, 11 * p + p / 5)), 1_000, false);
        let s = r.summary;
        assert_eq!(
            s.stop_reason,
            Some(StopReason::Overrun {
                skipped: 11,
                limit: 10
            })
        );
        assert_eq!(s.final_phase, Phase::Done);
        // SYNC 30 went out in cycle 30 with 0x0F; cycle 31 (tick 42) is all quick stop.
        assert_eq!(controlwords_of_cycle(&r.sent, 30), [0x0F; 4]);
        assert_eq!(controlwords_of_cycle(&r.sent, 31), [0x02; 4]);
        assert_eq!(r.samples[31].tick, 42);
        assert_eq!(r.samples[31].deadline_misses, 11);
        assert_eq!(s.frames_sent, 5 * s.cycles_run, "nothing doubled");
    }

    #[test]
    fn enabling_brings_the_drives_back_from_any_state_a_dead_executor_left() {
        use Cia402State::*;
        let r = run(
            |d| d.state = [OperationEnabled, QuickStopActive, SwitchOnDisabled, Fault],
            20,
            false,
        );
        assert_eq!(
            r.summary.stop_reason,
            Some(StopReason::CyclesDone { cycles: 20 })
        );
        assert_eq!(r.summary.running_ticks, 20);
        // The first cycle knows no state yet and sends 0x00 (Disable Voltage), which takes a
        // drive found in Operation Enabled or Quick Stop Active to Switch On Disabled; from
        // there the sequence runs with the target at the position actual. Fault: the reset
        // edge 0x00 -> 0x80 first.
        let cws = |j: usize| {
            let mut v: Vec<u16> = r
                .sent
                .chunks(5)
                .filter_map(|c| match decode_frame(&c[j]) {
                    Ok(CanMessage::Rpdo1(_, p)) => Some(p.controlword),
                    _ => None,
                })
                .collect();
            v.dedup();
            v
        };
        assert_eq!(cws(0)[..4], [0x00, 0x06, 0x07, 0x0F]);
        assert_eq!(cws(1)[..4], [0x00, 0x06, 0x07, 0x0F]);
        assert_eq!(cws(2)[..4], [0x00, 0x06, 0x07, 0x0F]);
        assert_eq!(cws(3)[..5], [0x00, 0x80, 0x06, 0x07, 0x0F]);
    }

    #[test]
    fn the_stop_flag_stops_in_order() {
        let r = run(|_| {}, 1_000, true);
        assert_eq!(r.summary.stop_reason, Some(StopReason::Requested));
        assert_eq!(r.summary.final_phase, Phase::Done);
    }

    #[test]
    fn setup_report_warns_once_naming_what_failed() {
        let ok = RtSetupReport {
            mlockall: Some(Ok(())),
            sched_fifo: (80, Ok(())),
            affinity: (1, Ok(())),
        };
        assert_eq!(ok.warning(), None);
        let eperm = OsError {
            call: "pthread_setschedparam(SCHED_FIFO)",
            errno: libc::EPERM,
        };
        let w = RtSetupReport {
            sched_fifo: (80, Err(eperm)),
            ..ok
        }
        .warning()
        .unwrap();
        assert!(
            w.starts_with("warning: the RT thread runs without SCHED_FIFO priority 80"),
            "{w}"
        );
        assert!(w.contains("CAP_SYS_NICE"), "{w}");
        assert_eq!(w.lines().count(), 1);
    }
}
