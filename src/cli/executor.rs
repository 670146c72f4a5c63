//! `pmc executor`: the real-time executor. Loads the cell and the robot model, opens the CAN
//! bus and the iceoryx2 services, starts the drives, runs the RT loop on its own thread and a
//! non-RT thread beside it (tables in, telemetry out), stops the drives, prints a summary.
//!
//! Threads (docs/rt.md): main (start-up, then waits, then shutdown), `pmc-rt` (SCHED_FIFO,
//! pinned: the loop), `pmc-ipc` (normal priority: table server, telemetry publisher, control
//! server: the operator's commands to the loop's control mailbox).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, anyhow};

use pmc_config::{CellConfig, PmcConfig, Robot};
use pmc_model::{Dynamics, ForwardKinematicsOptions, Kinematics};
use pmc_proto::telemetry::{PATH_STOPPED, PATH_STOPPING};
use pmc_rt::{CanBus, InterfaceName};
use pmc_rt::{
    Clock, ControlSender, CycleConfig, CycleState, HeartbeatSummary, LastSampleSink, LoopControl,
    LoopSummary, MonotonicClock, StartupSettings, SwitchRefusal, TableOffer, TableOutcome,
    TableSender, TelemetryConsumer, TelemetryDrainStats, TelemetrySink, TelemetrySinkError,
    drain_telemetry, install_stop_signal_handlers, keep_current_thread_off, prepare_rt_thread,
    run_loop, run_master_heartbeat, start_drives, stop_drives, stop_signal_flag, table_mailbox,
    telemetry_queue,
};
use pmc_rt::{
    ControlServer, IpcCleanup, TableRejectReason, TableReply, TableServer, TelemetryPublisher,
    TelemetrySample, cell_name, control_mailbox,
};
use pmc_table::read_file;
use pmc_table::validate_for_cell;

/// Arguments of `pmc executor`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExecutorArgs {
    /// The cell file: bus, drives, period, real-time settings.
    #[arg(long, value_name = "FILE", default_value = "rt-config/cell.toml")]
    pub cell: PathBuf,
    /// The robot model: its hash must match every table's.
    #[arg(long, value_name = "FILE", default_value = "rt-config/pmc.toml")]
    pub robot: PathBuf,
    /// A table to stream from the start (switched in once the drives are enabled, if it starts
    /// at their pose); more come from the planner over iceoryx2.
    #[arg(long, value_name = "FILE.pmct")]
    pub table: Option<PathBuf>,
    /// Stop in order after N cycles (periods) in Operation Enabled; default: until SIGINT or
    /// SIGTERM.
    #[arg(long, value_name = "N")]
    pub cycles: Option<u64>,
    /// SocketCAN interface (default: the cell's `can.interface`).
    #[arg(long, value_name = "IF")]
    pub iface: Option<String>,
    /// Run without the iceoryx2 services (no table server, no telemetry publisher, no control
    /// server: `pmc ctl` finds no executor).
    #[arg(long)]
    pub no_ipc: bool,
}

/// How often the non-RT thread drains the telemetry and polls for tables (`pmc bench rt`'s
/// publishing thread uses the same period).
pub(super) const NON_RT_POLL_NS: u64 = 2_000_000;

/// The static torque at the pose of the motor angles `psi`: what holds the robot against
/// gravity and the payload's wrench while no table runs (docs/rt.md, "The hold").
fn hold_torque(robot: &Robot, psi: &[f64; 4]) -> Result<[f64; 4], pmc_model::ModelError> {
    let pose = robot.forward_kinematics(psi, &ForwardKinematicsOptions::default())?;
    robot.static_torque(&pose)
}

/// How long an offer may wait for the RT thread's decision at least (ns); longer when the
/// current table's cycle is long (a switch waits for its boundary).
const MIN_DECISION_WAIT_NS: u64 = 3_000_000_000;

pub(super) fn run(args: &ExecutorArgs) -> anyhow::Result<()> {
    let mut cell = CellConfig::load(&args.cell)?;
    if let Some(iface) = &args.iface {
        cell.can.interface =
            InterfaceName::new(iface).map_err(|e| anyhow!("--iface {iface:?}: {e}"))?;
    }
    let robot = PmcConfig::load(&args.robot)?.robot;
    let model_hash = robot.model_hash();
    let initial = match &args.table {
        Some(path) => Some(load_table(path, &cell, model_hash)?),
        None => None,
    };
    let ipc = if args.no_ipc {
        None
    } else {
        Some(Ipc::open(&cell)?)
    };
    let mut bus = CanBus::open(cell.can.interface, cell.can.is_fd())?;
    bus.set_nonblocking(true)
        .map_err(|e| anyhow!("CAN interface {}: {e}", cell.can.interface))?;
    if let Err(e) = install_stop_signal_handlers() {
        eprintln!("warning: {e}: SIGINT/SIGTERM will not stop the drives in order");
    }
    let stop = stop_signal_flag();
    eprintln!(
        "pmc executor: {} at {}, period {} us, drives {:?}, master node {} (heartbeat every {} \
         ms, drives react after {} ms: {})",
        cell.can.interface,
        cell.can.timing,
        cell.rt.period_us,
        cell.drives.map(|d| d.node_id.get()),
        cell.master.node_id,
        cell.master.heartbeat_ms,
        cell.master.drive_timeout_ms,
        cell.master.abort_connection.name(),
    );
    let heartbeat = MasterHeartbeat::start(&cell)?;

    let started = start_drives(
        &MonotonicClock,
        &mut bus,
        &cell,
        &StartupSettings::default(),
        stop,
    )?;
    for (j, reset) in started.reset_sent.iter().enumerate() {
        if *reset {
            eprintln!(
                "drive node {}: silent at first, answered NMT Reset Communication",
                cell.drives[j].node_id
            );
        }
    }
    eprintln!(
        "drives configured and NMT Operational; positions {:?} counts",
        started.position_counts
    );

    let (mut sender, receiver) = table_mailbox();
    let mut pending = None;
    if let Some((path, table)) = initial {
        let offer = Pending::new(&table, None, path.display().to_string());
        let seq = sender
            .offer(TableOffer::new(table))
            .map_err(|_| anyhow!("internal: the first offer found the hand-off busy"))?;
        pending = Some(Pending { seq, ..offer });
    }
    let cfg = CycleConfig::from_cell(&cell);
    let (mut control_sender, control_receiver) = control_mailbox();
    let mut state = CycleState::new(
        cfg,
        started.position_counts,
        receiver,
        MonotonicClock.now_ns(),
    );
    state.set_control(control_receiver);
    let psi = std::array::from_fn(|j| {
        cell.drives[j]
            .units
            .counts_to_rad(started.position_counts[j])
    });
    match hold_torque(&robot, &psi) {
        Ok(tau) => match state.set_hold_torque(tau) {
            Ok(()) => {
                eprintln!("holding with the static torque at the start-up pose: {tau:.4?} N m")
            }
            Err((drive, e)) => eprintln!(
                "warning: the static torque at the start-up pose does not fit drive {drive}: \
                 {e}; holding with no feed-forward"
            ),
        },
        Err(e) => eprintln!(
            "warning: the drives' positions are no pose of the robot ({e}): holding with no \
             feed-forward, so gravity is not compensated until a table runs"
        ),
    }
    let mut queue = telemetry_queue();
    let (mut producer, consumer) = queue.split();
    let rt_done = AtomicBool::new(false);
    let control = LoopControl {
        stop,
        running_cycles: args.cycles,
    };

    let (summary, telemetry) = std::thread::scope(|s| -> anyhow::Result<_> {
        let non_rt = std::thread::Builder::new()
            .name("pmc-ipc".into())
            .spawn_scoped(s, || {
                // Off the RT thread's CPU: its system calls (iceoryx2, allocation) would
                // otherwise run in the kernel where the RT thread wakes (docs/rt.md).
                if let Err(e) = keep_current_thread_off(cell.rt.cpu) {
                    eprintln!("warning: the non-RT thread stays on every CPU ({e})");
                }
                let mut t = NonRt {
                    sender: &mut sender,
                    control: &mut control_sender,
                    ipc,
                    cell: &cell,
                    model_hash,
                    pending,
                    last: None,
                    active_cycle_s: 0.0,
                    stops: StopLog::new(f64::from(cell.rt.period_us) / 1e6),
                };
                t.run(consumer, &rt_done)
            })
            .context("cannot start the non-RT thread")?;
        let rt = std::thread::Builder::new()
            .name("pmc-rt".into())
            .spawn_scoped(s, || {
                // Whatever happens on this thread, the non-RT thread is told it ended.
                let _done = SetOnDrop(&rt_done);
                let report = prepare_rt_thread(&cell.rt);
                if let Some(w) = report.warning() {
                    eprintln!("{w}");
                }
                run_loop(
                    &MonotonicClock,
                    &mut bus,
                    &mut state,
                    &mut producer,
                    &control,
                )
            })
            .context("cannot start the RT thread")?;
        let summary = rt.join();
        let telemetry = non_rt.join();
        match (summary, telemetry) {
            (Ok(s), Ok(t)) => Ok((s, t)),
            _ => Err(anyhow!("the RT or the non-RT thread panicked")),
        }
    })?;

    if let Err(e) = stop_drives(&mut bus, &cell) {
        eprintln!("warning: {e}");
    }
    heartbeat.stop();
    print_summary(&summary, &telemetry);
    drop(state); // frees the tables here, off the RT thread
    match summary.stop_reason {
        // The bus is gone: nothing could be sent, not even the quick stop.
        Some(r @ pmc_rt::StopReason::CanDown { .. }) => {
            Err(anyhow!("the executor gave the CAN bus up: {r}"))
        }
        Some(r) if r.is_fault() => Err(anyhow!("the drives were stopped on a fault: {r}")),
        _ => Ok(()),
    }
}

/// The master's heartbeat thread (`pmc-heartbeat`, rt::run_master_heartbeat) on a socket of
/// its own: started before the start-up, so the drives hear the master before their 0x1016 is
/// set, stopped after the orderly stop. On any other way out (an error, a signal after which
/// the process ends) it ends with the process, which is what the drives' watch is for.
struct MasterHeartbeat {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<HeartbeatSummary>,
}

impl MasterHeartbeat {
    fn start(cell: &CellConfig) -> anyhow::Result<Self> {
        let iface = cell.can.interface;
        let mut bus = CanBus::open(iface, cell.can.is_fd())?;
        bus.set_nonblocking(true)
            .and_then(|()| bus.receive_nothing())
            .map_err(|e| anyhow!("CAN interface {iface}: the heartbeat socket: {e}"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let (node, period_ms, rt_cpu) =
            (cell.master.node_id, cell.master.heartbeat_ms, cell.rt.cpu);
        let thread = std::thread::Builder::new()
            .name("pmc-heartbeat".into())
            .spawn(move || {
                if let Err(e) = keep_current_thread_off(rt_cpu) {
                    eprintln!("warning: the heartbeat thread stays on every CPU ({e})");
                }
                run_master_heartbeat(&MonotonicClock, &mut bus, node, period_ms, &flag)
            })
            .context("cannot start the heartbeat thread")?;
        Ok(Self { stop, thread })
    }

    fn stop(self) {
        // Relaxed: a plain flag; the join below is the synchronisation.
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.join() {
            Ok(s) => {
                eprint!(
                    "master heartbeat: {} sent, {} not written",
                    s.sent, s.failed
                );
                match s.last_error {
                    Some(e) => eprintln!(" (last: {e})"),
                    None => eprintln!(),
                }
            }
            Err(_) => eprintln!("warning: the heartbeat thread panicked"),
        }
    }
}

fn load_table(
    path: &Path,
    cell: &CellConfig,
    model_hash: u64,
) -> anyhow::Result<(PathBuf, pmc_table::LookupTable)> {
    let table = read_file(path)?;
    validate_for_cell(&table, cell, model_hash)
        .map_err(|r| anyhow!("{}: rejected for this cell: {r}", path.display()))?;
    Ok((path.to_path_buf(), table))
}

/// Sets the flag when dropped (also while unwinding).
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        // SYNC POINT: Release after the RT thread's last telemetry enqueue; pairs with the
        // Acquire load in `NonRt::run`, whose final drain then sees every sample.
        self.0.store(true, Ordering::Release);
    }
}

/// The iceoryx2 side of the executor, owned by the non-RT thread.
struct Ipc {
    server: TableServer,
    telemetry: TelemetryPublisher,
    control: ControlServer,
}

impl Ipc {
    fn open(cell: &CellConfig) -> anyhow::Result<Self> {
        let name = cell_name(cell);
        let server = TableServer::open(name)?;
        let telemetry = TelemetryPublisher::open(name)?;
        let control = ControlServer::open(name)?;
        eprintln!(
            "iceoryx2: serving {} and {}, publishing {}",
            server.service_name(),
            control.service_name(),
            telemetry.service_name()
        );
        // The first node cleans up; the control server's, made after it, finds what is left.
        for cleanup in [server.cleanup(), control.cleanup()] {
            if cleanup != IpcCleanup::default() {
                eprintln!(
                    "iceoryx2: removed the resources of {} dead node(s) ({} could not be \
                     removed), {} abandoned node folder(s) and {} unfinished tag(s)",
                    cleanup.removed, cleanup.failed, cleanup.abandoned, cleanup.unfinished_tags
                );
            }
        }
        Ok(Self {
            server,
            telemetry,
            control,
        })
    }
}

/// Keeps the latest sample while forwarding to the publisher (or to nothing).
struct Tap<'a> {
    inner: Option<&'a mut TelemetryPublisher>,
    last: &'a mut Option<TelemetrySample>,
    fallback: LastSampleSink,
    stops: &'a mut StopLog,
}

impl TelemetrySink for Tap<'_> {
    fn publish(&mut self, sample: &TelemetrySample) -> Result<(), TelemetrySinkError> {
        *self.last = Some(*sample);
        if let Some(line) = self.stops.observe(sample) {
            eprintln!("{line}");
        }
        match self.inner.as_deref_mut() {
            Some(p) => TelemetrySink::publish(p, sample),
            None => self.fallback.publish(sample),
        }
    }
}

/// An offer waiting for the RT thread's decision.
#[derive(Debug, Clone)]
struct Pending {
    seq: u32,
    request_id: Option<u64>,
    table_id: u64,
    start_psi: [f64; 4],
    cycle_time_s: f64,
    since_ns: u64,
    label: String,
}

impl Pending {
    fn new(table: &pmc_table::LookupTable, request_id: Option<u64>, label: String) -> Self {
        Self {
            seq: 0,
            request_id,
            table_id: table.header().table_id,
            start_psi: table.records().first().map_or([0.0; 4], |r| r.psi),
            cycle_time_s: table.header().cycle_time_s,
            since_ns: MonotonicClock.now_ns(),
            label,
        }
    }
}

/// The non-RT thread: telemetry out, tables and the operator's commands in, replies.
struct NonRt<'a> {
    sender: &'a mut TableSender,
    control: &'a mut ControlSender,
    ipc: Option<Ipc>,
    cell: &'a CellConfig,
    model_hash: u64,
    pending: Option<Pending>,
    last: Option<TelemetrySample>,
    active_cycle_s: f64,
    stops: StopLog,
}

/// The controlled stops on the path as the telemetry shows them: the tick and path parameter
/// where one began, for the line that reports its time and distance once at rest.
#[derive(Debug, Default)]
struct StopLog {
    period_s: f64,
    /// Tick, path parameter and table time where the stop began.
    began: Option<(u64, f64, f64)>,
}

impl StopLog {
    fn new(period_s: f64) -> Self {
        Self {
            period_s,
            began: None,
        }
    }

    /// The line to log for `s`, if it begins or ends a stop on the path.
    fn observe(&mut self, s: &TelemetrySample) -> Option<String> {
        match (self.began, s.path_state) {
            (None, PATH_STOPPING) => {
                self.began = Some((s.tick, s.path_s, s.t_cycle_s));
                Some(format!(
                    "path: stopping on the path of table {:#x} at s = {:.6} (table time {:.4} s, \
                     rate {})",
                    s.table_id, s.path_s, s.t_cycle_s, s.speed_rate
                ))
            }
            (Some((tick, s0, t0)), PATH_STOPPED) => {
                self.began = None;
                let ticks = s.tick.saturating_sub(tick);
                // Table time covered, across a cycle boundary too.
                let cycle = if s.frequency_hz > 0.0 {
                    1.0 / s.frequency_hz
                } else {
                    f64::INFINITY
                };
                let covered = (s.t_cycle_s - t0).rem_euclid(cycle);
                Some(format!(
                    "path: stopped on the path in {ticks} periods ({:.3} s), over {covered:.4} s \
                     of the table's time (path parameter {s0:.6} to {:.6}); holding with the \
                     static torque",
                    ticks as f64 * self.period_s,
                    s.path_s
                ))
            }
            (Some(_), PATH_STOPPING) => None,
            (Some(_), _) => {
                // Resumed (or switched) before rest.
                self.began = None;
                None
            }
            _ => None,
        }
    }
}

impl NonRt<'_> {
    fn run(
        &mut self,
        mut consumer: TelemetryConsumer<'_>,
        rt_done: &AtomicBool,
    ) -> TelemetryDrainStats {
        let mut stats = TelemetryDrainStats::default();
        loop {
            // SYNC POINT: Acquire pairs with the Release in `SetOnDrop`: once seen, every sample
            // the RT thread queued is visible to the drain below.
            let done = rt_done.load(Ordering::Acquire);
            self.drain(&mut consumer, &mut stats);
            drop(self.sender.take_returned()); // tables are freed here, never on the RT thread
            self.resolve(done);
            // After the drain: a reply's state is the latest sample's.
            self.serve_control(done);
            if done {
                return stats;
            }
            self.poll_tables();
            MonotonicClock.sleep_ns(NON_RT_POLL_NS);
        }
    }

    fn drain(&mut self, consumer: &mut TelemetryConsumer<'_>, stats: &mut TelemetryDrainStats) {
        let mut tap = Tap {
            inner: self.ipc.as_mut().map(|i| &mut i.telemetry),
            last: &mut self.last,
            fallback: LastSampleSink::default(),
            stops: &mut self.stops,
        };
        drain_telemetry(consumer, &mut tap, stats);
    }

    /// Answers the pending offer once the RT thread decided it (or it waited too long).
    fn resolve(&mut self, rt_done: bool) {
        let Some(p) = self.pending.take() else {
            return;
        };
        let outcome = self.sender.outcome().filter(|o| o.seq() == p.seq);
        // Three cycles of the running table at the speed override (a cycle at K takes T / K).
        let k = self
            .last
            .map_or(1.0, |s| s.speed_override)
            .clamp(pmc_rt::OVERRIDE_MIN, 1.0);
        let wait_ns = MIN_DECISION_WAIT_NS.max((3.0 * self.active_cycle_s / k * 1e9) as u64);
        let reason = match outcome {
            Some(TableOutcome::Accepted { .. }) => {
                eprintln!("table {} (id {:#x}) switched in", p.label, p.table_id);
                self.active_cycle_s = p.cycle_time_s;
                self.reply(&p, None);
                return;
            }
            Some(TableOutcome::Refused { reason, .. }) => reason,
            None if rt_done || MonotonicClock.now_ns().saturating_sub(p.since_ns) > wait_ns => {
                if self.sender.withdraw().is_none() {
                    // Taken meanwhile: its outcome comes with the next poll.
                    self.pending = Some(p);
                    return;
                }
                SwitchRefusal::Stopping
            }
            None => {
                self.pending = Some(p);
                return;
            }
        };
        eprintln!("table {} (id {:#x}) refused: {reason}", p.label, p.table_id);
        let why = match reason {
            SwitchRefusal::PoseMismatch { motor } => {
                let m = usize::from(motor).min(3);
                let current = self.last.map_or(f64::NAN, |s| {
                    if s.table_id == 0 {
                        s.psi_actual_rad[m]
                    } else {
                        s.psi_set_rad[m]
                    }
                });
                TableRejectReason::StartPose {
                    motor: m,
                    table_rad: p.start_psi[m],
                    current_rad: current,
                }
            }
            // Not at rest, stopping, or no decision in time: the executor cannot switch now.
            _ => TableRejectReason::Busy,
        };
        self.reply(&p, Some(why));
    }

    /// The operator's commands: new ones relayed to the RT thread one at a time, answered once
    /// it decided them (or after 1 s without a decision, or when it has ended). Each answer is
    /// logged: `control: stop (request 0x..., pid N) accepted`.
    fn serve_control(&mut self, rt_done: bool) {
        let NonRt {
            ipc, control, last, ..
        } = self;
        let Some(ipc) = ipc.as_mut() else {
            return;
        };
        ipc.control.serve(
            control,
            MonotonicClock.now_ns(),
            !rt_done,
            last.as_ref(),
            |e| eprintln!("control: {e}"),
        );
    }

    fn reply(&mut self, p: &Pending, rejected: Option<TableRejectReason>) {
        let (Some(id), Some(ipc)) = (p.request_id, self.ipc.as_mut()) else {
            return;
        };
        let reply = match rejected {
            None => TableReply::accepted(id, p.table_id),
            Some(r) => TableReply::rejected(id, p.table_id, &r),
        };
        if let Err(e) = ipc.server.reply(id, reply) {
            eprintln!("warning: {e}");
        }
    }

    fn poll_tables(&mut self) {
        let Some(ipc) = self.ipc.as_mut() else {
            return;
        };
        while let Some((id, decoded)) = ipc.server.poll() {
            let table = match decoded {
                Ok(t) => t,
                Err(e) => {
                    let reply = TableReply::rejected(id, 0, &TableRejectReason::Decode(e));
                    let _ = ipc.server.reply(id, reply);
                    continue;
                }
            };
            let table_id = table.header().table_id;
            let verdict = validate_for_cell(&table, self.cell, self.model_hash)
                .map_err(TableRejectReason::Cell);
            let verdict = verdict.and_then(|()| {
                if self.pending.is_some() {
                    Err(TableRejectReason::Busy)
                } else {
                    Ok(())
                }
            });
            if let Err(r) = verdict {
                eprintln!("table id {table_id:#x} from the planner rejected: {r}");
                let _ = ipc.server.reply(id, TableReply::rejected(id, table_id, &r));
                continue;
            }
            let p = Pending::new(
                &table,
                Some(id),
                format!("from the planner (request {id:#x})"),
            );
            match self.sender.offer(TableOffer::new(table)) {
                Ok(seq) => self.pending = Some(Pending { seq, ..p }),
                Err(_) => {
                    let reply = TableReply::rejected(id, table_id, &TableRejectReason::Busy);
                    let _ = ipc.server.reply(id, reply);
                }
            }
        }
    }
}

fn print_summary(s: &LoopSummary, t: &TelemetryDrainStats) {
    let reason = s
        .stop_reason
        .map_or_else(|| "not stopped".to_string(), |r| r.to_string());
    let c = &s.counters;
    println!("pmc executor: stopped: {reason}");
    println!(
        "  ticks            {} ({} run, {} in Operation Enabled)",
        s.ticks, s.cycles_run, s.running_ticks
    );
    println!("  frames sent      {}", s.frames_sent);
    println!("  frames received  {}", s.frames_received);
    println!(
        "  deadline misses  {} (max wake-up latency {} us, at most {} skipped at once)",
        s.deadline_misses,
        s.max_wake_latency_ns / 1000,
        c.skipped_max
    );
    println!(
        "  telemetry        {} queued, {} dropped, {} published, {} failed",
        s.telemetry_queued, s.telemetry_dropped, t.published, t.failed
    );
    println!(
        "  TPDOs            {} missing, {} duplicate; {} malformed, {} unexpected, {} unsupported frames; {} EMCY",
        c.tpdo_missing, c.tpdo_duplicate, c.malformed, c.unexpected, s.unsupported_frames, c.emcy
    );
    println!(
        "  tables           {} switched in, {} refused",
        c.tables_switched, c.tables_refused
    );
    match s.path_stop_reason {
        Some(r) => println!(
            "  path stops       {} (controlled, on the path; the first: {r}); {} operator commands",
            c.path_stops, c.commands
        ),
        None => println!("  path stops       0; {} operator commands", c.commands),
    }
    println!("  CAN errors       {}", s.can_errors);
    println!(
        "  tx failed        {} cycles with frames not sent (at most {} in a row)",
        c.tx_failed_ticks, c.tx_fail_run_max
    );
    if let Some(e) = &t.first_error {
        println!("  first telemetry publish error: {e}");
    }
}

#[cfg(test)]
mod stop_log_tests {
    use super::*;

    fn sample(tick: u64, state: u8, s: f64, t: f64) -> TelemetrySample {
        TelemetrySample {
            tick,
            path_state: state,
            path_s: s,
            t_cycle_s: t,
            frequency_hz: 1.0,
            table_id: 7,
            ..TelemetrySample::default()
        }
    }

    #[test]
    fn a_stop_is_logged_where_it_began_and_with_its_time_and_distance_at_rest() {
        let mut log = StopLog::new(0.01);
        assert_eq!(log.observe(&sample(1, 0, 0.2, 0.2)), None);
        let began = log.observe(&sample(2, PATH_STOPPING, 0.25, 0.95)).unwrap();
        assert!(began.contains("at s = 0.250000"), "{began}");
        assert_eq!(log.observe(&sample(3, PATH_STOPPING, 0.3, 0.99)), None);
        // Across the cycle's boundary: 0.95 s to 0.05 s of a 1 s cycle is 0.1 s.
        let done = log.observe(&sample(36, PATH_STOPPED, 0.05, 0.05)).unwrap();
        assert!(done.contains("in 34 periods (0.340 s)"), "{done}");
        assert!(done.contains("over 0.1000 s"), "{done}");
        assert_eq!(log.observe(&sample(37, PATH_STOPPED, 0.05, 0.05)), None);
        // A stop resumed before rest logs nothing more.
        assert!(log.observe(&sample(40, PATH_STOPPING, 0.1, 0.1)).is_some());
        assert_eq!(log.observe(&sample(41, 3, 0.1, 0.1)), None);
        assert_eq!(log.observe(&sample(42, PATH_STOPPED, 0.1, 0.1)), None);
    }
}
