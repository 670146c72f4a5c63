//! `pmc bench rt`: the executor loop's wake-up latency against the OS floor (cyclictest), and
//! the telemetry latency from the RT thread to a subscriber in another process over iceoryx2.
//!
//! What runs (docs/results.md, "Real-time performance", says why):
//!
//! - The real loop: [`prepare_rt_thread`] (SCHED_FIFO at `rt.sched-fifo-priority`, pinned to
//!   `rt.cpu`, `mlockall`) and [`run_loop`] on [`MonotonicClock`] (`clock_nanosleep`,
//!   `TIMER_ABSTIME`, [`pmc_rt::DeadlineTimer`]), streaming a planned table in Running. The
//!   CAN port is [`NoIoDrives`]: four drives answered in memory, no system call, so on the host
//!   the number is sleep + compute, not CAN syscall time.
//! - The wake-up latency per tick is read from the telemetry the loop already reports
//!   (`wake_latency_ns`, `deadline_misses`) on the publishing thread: nothing in `src/rt` changes.
//! - cyclictest (rt-tests) with the same priority, period, CPU and `mlockall`, one thread,
//!   `-v -N`: every wake-up's latency in ns on stdout, so both tools go through the same
//!   percentile code.
//! - Interleaved: slices of `--slice-seconds` (10 s), executor then cyclictest, until each has
//!   had `--seconds`; both see the same machine noise.
//! - Telemetry: the samples go through the real [`TelemetryPublisher`], drained every 2 ms as
//!   in the executor's `pmc-ipc` thread, to a `pmc bench telemetry-probe` child process that
//!   stamps each sample on receipt with `CLOCK_MONOTONIC` (system-wide).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use serde::Serialize;

use pmc_config::{CELL_DRIVES, CellConfig, PmcConfig};
use pmc_model::{Method, PlanRequest, plan_adept, table_from_plan};
use pmc_rt::{
    CanFrame, CanIoError, CanMessage, Cia402State, Heartbeat, InterfaceName, NmtState, NodeId,
    Rpdo1, Tpdo1, decode_frame,
};
use pmc_rt::{
    CanPort, Clock, CycleConfig, CycleState, LoopControl, LoopSummary, MonotonicClock, TableOffer,
    TelemetrySink, TelemetrySinkError, keep_current_thread_off, pin_current_thread,
    prepare_rt_thread, run_loop, run_telemetry_publisher, set_current_thread_fifo, table_mailbox,
    telemetry_queue,
};
use pmc_rt::{TelemetryPublisher, TelemetrySample, TelemetrySubscriber, cell_name};
use pmc_table::validate_for_cell;
use pmc_table::{LookupTable, read_file};

/// Arguments of `pmc bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// The benchmark.
    #[command(subcommand)]
    pub what: BenchCommand,
}

/// The benchmarks.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum BenchCommand {
    /// The executor loop's wake-up latency against cyclictest, and the telemetry latency.
    Rt(RtBenchArgs),
    /// (internal) The telemetry subscriber process of `pmc bench rt`.
    #[command(hide = true)]
    TelemetryProbe(ProbeArgs),
}

/// Arguments of `pmc bench rt`.
#[derive(Debug, Clone, clap::Args)]
pub struct RtBenchArgs {
    /// Seconds of wake-ups for each tool (the run takes about twice as long).
    #[arg(long, value_name = "S", default_value_t = 60)]
    pub seconds: u64,
    /// Length of one interleaved slice (executor, then cyclictest), seconds.
    #[arg(long, value_name = "S", default_value_t = 10)]
    pub slice_seconds: u64,
    /// The cell file: period, SCHED_FIFO priority, CPU, mlockall.
    #[arg(long, value_name = "FILE", default_value = "rt-config/cell.toml")]
    pub cell: PathBuf,
    /// The robot model (plans the streamed table; its hash must match --table's).
    #[arg(long, value_name = "FILE", default_value = "rt-config/pmc.toml")]
    pub robot: PathBuf,
    /// The table to stream; default: the 1 Hz heuristic Adept cycle, planned here.
    #[arg(long, value_name = "FILE.pmct")]
    pub table: Option<PathBuf>,
    /// The cyclictest binary.
    #[arg(long, value_name = "PATH", default_value = "cyclictest")]
    pub cyclictest: PathBuf,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of the hidden `pmc bench telemetry-probe`.
#[derive(Debug, Clone, clap::Args)]
pub struct ProbeArgs {
    /// The cell name of the telemetry service (`pmc/<cell>/telemetry`).
    #[arg(long)]
    pub service_cell: String,
    /// Sleep between two polls of the subscriber, us.
    #[arg(long, default_value_t = PROBE_POLL_US)]
    pub poll_us: u64,
    /// Pin the probe to this CPU.
    #[arg(long)]
    pub cpu: Option<u16>,
}

/// How often the publishing thread drains the telemetry queue: the executor's `pmc-ipc` period.
const DRAIN_POLL_US: u64 = super::executor::NON_RT_POLL_NS / 1000;

/// How often the probe polls its subscriber, us (its share of the measured latency).
const PROBE_POLL_US: u64 = 50;

/// Table ids of the slices' tables: `TABLE_ID_BASE + slice` (the probe tells slices apart by
/// them).
const TABLE_ID_BASE: u64 = 0xBE00_0000;

/// The line the probe prints once it is subscribed.
const PROBE_READY: &str = "ready";

pub(super) fn run(args: &BenchArgs) -> anyhow::Result<()> {
    match &args.what {
        BenchCommand::Rt(a) => run_rt(a),
        BenchCommand::TelemetryProbe(a) => run_probe(a),
    }
}

// ---------------------------------------------------------------------------------------------
// The report

/// Latency percentiles (nearest rank) of a set of samples, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Number of samples.
    pub samples: u64,
    /// Smallest.
    pub min_us: f64,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// Nearest-rank percentiles of `ns` (sorted in place); `None` when empty.
pub fn percentiles(ns: &mut [u64]) -> Option<Percentiles> {
    if ns.is_empty() {
        return None;
    }
    ns.sort_unstable();
    let n = ns.len();
    let rank = |q: f64| ns[((q * n as f64).ceil() as usize).clamp(1, n) - 1] as f64 / 1e3;
    Some(Percentiles {
        samples: n as u64,
        min_us: ns[0] as f64 / 1e3,
        p50_us: rank(0.50),
        p99_us: rank(0.99),
        p999_us: rank(0.999),
        max_us: ns[n - 1] as f64 / 1e3,
    })
}

#[derive(Debug, Serialize)]
struct Machine {
    kernel: String,
    cpu_model: String,
    cpus: usize,
    load_average_before: String,
    load_average_after: String,
    /// Busy share of each CPU over the measurement (from /proc/stat), percent.
    cpu_busy_percent: Vec<f64>,
}

#[derive(Debug, Serialize)]
struct Settings {
    period_us: u32,
    sched_fifo_priority: u8,
    cpu: u16,
    mlockall: bool,
    seconds_per_tool: u64,
    slice_seconds: u64,
    slices: usize,
    order: &'static str,
    table: String,
}

#[derive(Debug, Serialize)]
struct ExecutorResult {
    port: &'static str,
    latency: Percentiles,
    ticks: u64,
    cycles_run: u64,
    running_ticks: u64,
    deadline_misses: u64,
    max_wake_latency_us_loop: f64,
    telemetry_queued: u64,
    telemetry_dropped: u64,
}

#[derive(Debug, Serialize)]
struct CyclictestResult {
    version: String,
    command: String,
    latency: Percentiles,
    /// The largest latency cyclictest's own summary line reports (a cross-check of the parse).
    max_us_summary: f64,
}

#[derive(Debug, Serialize)]
struct Ratio {
    p99: f64,
    p999: f64,
    max: f64,
}

#[derive(Debug, Serialize)]
struct SliceResult {
    executor_p99_us: f64,
    cyclictest_p99_us: f64,
}

#[derive(Debug, Serialize)]
struct TelemetryResult {
    path: &'static str,
    drain_poll_us: u64,
    probe_poll_us: u64,
    published: u64,
    received: u64,
    matched: u64,
    latency: Option<Percentiles>,
}

#[derive(Debug, Serialize)]
struct RtBenchReport {
    machine: Machine,
    settings: Settings,
    executor: ExecutorResult,
    cyclictest: CyclictestResult,
    ratio_executor_to_cyclictest: Ratio,
    p99_within_1_2_of_cyclictest: bool,
    slices: Vec<SliceResult>,
    telemetry: TelemetryResult,
    elapsed_s: f64,
}

// ---------------------------------------------------------------------------------------------
// pmc bench rt

fn run_rt(args: &RtBenchArgs) -> anyhow::Result<()> {
    if args.seconds == 0 || args.slice_seconds == 0 {
        bail!("--seconds and --slice-seconds must be at least 1");
    }
    let started = Instant::now();
    let mut cell = CellConfig::load(&args.cell)?;
    let robot = PmcConfig::load(&args.robot)?;
    let rt = cell.rt;
    let ct_version = check_cyclictest(&args.cyclictest)?;
    check_sched_fifo(rt.sched_fifo_priority, rt.cpu)?;
    // A service of our own: a running executor's `pmc/<interface>/telemetry` is left alone.
    let name = format!("pmcb{}", std::process::id());
    cell.can.interface = InterfaceName::new(&name).map_err(|e| anyhow!("{name}: {e}"))?;
    let (table, table_label) = bench_table(args, &cell, &robot)?;

    let mut publisher = TelemetryPublisher::open(cell_name(&cell))?;
    let probe = Probe::spawn(cell_name(&cell), other_cpu(rt.cpu))?;

    let slice_ticks: Vec<u64> = slices(args.seconds, args.slice_seconds)
        .map(|s| s * 1_000_000 / u64::from(rt.period_us))
        .collect();
    let load_before = read_trimmed("/proc/loadavg");
    let stat_before = cpu_times();
    let mut exec_ns = Vec::new();
    let mut ct_ns = Vec::new();
    let mut exec = LoopSummary::default();
    let mut sync_ns_per_slice = Vec::new();
    let mut published = 0;
    let mut per_slice = Vec::new();
    let mut ct_max_summary_ns = 0u64;
    let mut ct_command = String::new();
    for (i, &ticks) in slice_ticks.iter().enumerate() {
        let table_i = with_table_id(&table, TABLE_ID_BASE + i as u64)?;
        let e = executor_slice(&cell, table_i, ticks, &mut publisher)?;
        let mut e_lat = e.latencies_ns.clone();
        exec_ns.extend_from_slice(&e.latencies_ns);
        add_summary(&mut exec, &e.summary);
        published += e.published;
        sync_ns_per_slice.push(e.sync_ns);

        let c = cyclictest_slice(&args.cyclictest, &rt, ticks)?;
        let mut c_lat = c.latencies_ns.clone();
        ct_ns.extend_from_slice(&c.latencies_ns);
        ct_max_summary_ns = ct_max_summary_ns.max(c.max_summary_ns);
        ct_command = c.command;
        per_slice.push(SliceResult {
            executor_p99_us: percentiles(&mut e_lat).map_or(f64::NAN, |p| p.p99_us),
            cyclictest_p99_us: percentiles(&mut c_lat).map_or(f64::NAN, |p| p.p99_us),
        });
        if !args.json {
            let s = per_slice.last().expect("just pushed");
            eprintln!(
                "slice {}/{}: {ticks} ticks each, p99 executor {:.1} us, cyclictest {:.1} us",
                i + 1,
                slice_ticks.len(),
                s.executor_p99_us,
                s.cyclictest_p99_us
            );
        }
    }
    let stat_after = cpu_times();
    let load_after = read_trimmed("/proc/loadavg");
    let received = probe.finish()?;
    let telemetry = match_telemetry(&received, &sync_ns_per_slice);

    let exec_p = percentiles(&mut exec_ns).ok_or_else(|| anyhow!("the executor ran no tick"))?;
    let ct_p = percentiles(&mut ct_ns).ok_or_else(|| anyhow!("cyclictest reported no sample"))?;
    let report = RtBenchReport {
        machine: Machine {
            kernel: read_trimmed("/proc/sys/kernel/osrelease"),
            cpu_model: cpu_model(),
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            load_average_before: load_before,
            load_average_after: load_after,
            cpu_busy_percent: busy_percent(&stat_before, &stat_after),
        },
        settings: Settings {
            period_us: rt.period_us,
            sched_fifo_priority: rt.sched_fifo_priority,
            cpu: rt.cpu,
            mlockall: rt.mlockall,
            seconds_per_tool: args.seconds,
            slice_seconds: args.slice_seconds,
            slices: slice_ticks.len(),
            order: "interleaved slices: executor, then cyclictest, repeated",
            table: table_label,
        },
        executor: ExecutorResult {
            port: "no-I/O (drives answered in memory): sleep + compute, no CAN syscalls",
            latency: exec_p,
            ticks: exec.ticks,
            cycles_run: exec.cycles_run,
            running_ticks: exec.running_ticks,
            deadline_misses: exec.deadline_misses,
            max_wake_latency_us_loop: exec.max_wake_latency_ns as f64 / 1e3,
            telemetry_queued: exec.telemetry_queued,
            telemetry_dropped: exec.telemetry_dropped,
        },
        cyclictest: CyclictestResult {
            version: ct_version,
            command: ct_command,
            latency: ct_p,
            max_us_summary: ct_max_summary_ns as f64 / 1e3,
        },
        ratio_executor_to_cyclictest: Ratio {
            p99: exec_p.p99_us / ct_p.p99_us,
            p999: exec_p.p999_us / ct_p.p999_us,
            max: exec_p.max_us / ct_p.max_us,
        },
        p99_within_1_2_of_cyclictest: exec_p.p99_us <= 1.2 * ct_p.p99_us,
        slices: per_slice,
        telemetry: TelemetryResult {
            path: "RT enqueue -> pmc-ipc-style drain every 2 ms -> iceoryx2 publish -> subscriber in another process",
            drain_poll_us: DRAIN_POLL_US,
            probe_poll_us: PROBE_POLL_US,
            published,
            received: received.len() as u64,
            matched: telemetry.len() as u64,
            latency: percentiles(&mut telemetry.clone()),
        },
        elapsed_s: started.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(())
}

/// The slice lengths (s): `slice` each, the last one shorter, summing to `total`.
fn slices(total: u64, slice: u64) -> impl Iterator<Item = u64> {
    (0..total.div_ceil(slice)).map(move |i| slice.min(total - i * slice))
}

/// Looks for cyclictest; returns its version line.
fn check_cyclictest(path: &PathBuf) -> anyhow::Result<String> {
    let out = Command::new(path).arg("--help").output().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            anyhow!(
                "{}: not found; cyclictest is in the Debian package rt-tests (apt-get install rt-tests), or pass --cyclictest PATH",
                path.display()
            )
        } else {
            anyhow!("{}: cannot run: {e}", path.display())
        }
    })?;
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    text.lines()
        .find(|l| l.starts_with("cyclictest V"))
        .map(|l| l.trim().to_string())
        .ok_or_else(|| {
            anyhow!(
                "{}: does not look like cyclictest (no version line in --help)",
                path.display()
            )
        })
}

/// SCHED_FIFO at `priority` and pinning to `cpu`, tried on a throw-away thread: without them
/// neither measurement means anything, so the bench stops here and says why.
fn check_sched_fifo(priority: u8, cpu: u16) -> anyhow::Result<()> {
    let (fifo, pin) =
        std::thread::spawn(move || (set_current_thread_fifo(priority), pin_current_thread(cpu)))
            .join()
            .map_err(|_| anyhow!("internal: the SCHED_FIFO probe thread panicked"))?;
    if let Err(e) = fifo {
        bail!(
            "SCHED_FIFO priority {priority} is not available here ({e}): the executor loop and cyclictest must both run under it to compare them; run as root, or with CAP_SYS_NICE or an rtprio limit (docs/rt.md, Privileges), and check that the kernel allows real-time scheduling (/proc/sys/kernel/sched_rt_runtime_us)"
        );
    }
    if let Err(e) = pin {
        bail!(
            "cannot pin to CPU {cpu} (rt.cpu) ({e}): this machine has {} CPUs",
            cpus()
        );
    }
    Ok(())
}

fn cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A CPU other than the RT one for the probe, if the machine has one.
fn other_cpu(rt_cpu: u16) -> Option<u16> {
    (0..cpus() as u16).find(|&c| c != rt_cpu)
}

/// The table streamed in Running: `--table`, or the 1 Hz heuristic Adept cycle at the cell's
/// period (as tests/ipc_table.rs builds it).
fn bench_table(
    args: &RtBenchArgs,
    cell: &CellConfig,
    robot: &PmcConfig,
) -> anyhow::Result<(LookupTable, String)> {
    let hash = robot.robot.model_hash();
    let (table, label) = match &args.table {
        Some(path) => (read_file(path)?, path.display().to_string()),
        None => {
            let req = PlanRequest {
                freq_hz: 1.0,
                method: Method::Heuristic,
                samples: 600,
            };
            let plan = plan_adept(robot, req)?;
            let period_s = f64::from(cell.rt.period_us) / 1e6;
            let table = table_from_plan(&plan, &robot.robot, period_s, TABLE_ID_BASE)?;
            let label = format!(
                "Adept cycle, 1 Hz, heuristic, {} samples (planned)",
                table.records().len()
            );
            (table, label)
        }
    };
    validate_for_cell(&table, cell, hash)
        .map_err(|r| anyhow!("{label}: rejected for this cell: {r}"))?;
    Ok((table, label))
}

fn with_table_id(table: &LookupTable, id: u64) -> anyhow::Result<LookupTable> {
    Ok(table.clone().with_table_id(id))
}

fn add_summary(total: &mut LoopSummary, s: &LoopSummary) {
    total.ticks += s.ticks;
    total.cycles_run += s.cycles_run;
    total.running_ticks += s.running_ticks;
    total.deadline_misses += s.deadline_misses;
    total.max_wake_latency_ns = total.max_wake_latency_ns.max(s.max_wake_latency_ns);
    total.telemetry_queued += s.telemetry_queued;
    total.telemetry_dropped += s.telemetry_dropped;
}

// ---------------------------------------------------------------------------------------------
// The executor slice

/// Four CiA 402 drives answered in memory: RPDO1 sets the controlword and target, SYNC brings a
/// TPDO1 per drive (and a heartbeat every [`NoIoDrives::HEARTBEAT_EVERY_SYNCS`] SYNCs). Fixed
/// arrays only, no system call but the clock read that stamps each SYNC: it runs on the RT
/// thread inside the measured loop.
pub struct NoIoDrives<'a> {
    nodes: [NodeId; CELL_DRIVES],
    state: [Cia402State; CELL_DRIVES],
    prev_cw: [u16; CELL_DRIVES],
    position: [i32; CELL_DRIVES],
    pending: [Option<Rpdo1>; CELL_DRIVES],
    inbox: [CanFrame; NoIoDrives::INBOX],
    head: usize,
    len: usize,
    syncs: u64,
    /// `CLOCK_MONOTONIC` at each SYNC write, by SYNC number (the telemetry enqueue follows it).
    sync_ns: &'a mut [u64],
}

impl<'a> NoIoDrives<'a> {
    const INBOX: usize = 16;
    /// 20 ms at the shipped period: far inside the 250 ms heartbeat-consumer timeout.
    const HEARTBEAT_EVERY_SYNCS: u64 = 10;

    /// Drives NMT Operational in Switch On Disabled at `position` counts.
    pub fn new(
        nodes: [NodeId; CELL_DRIVES],
        position: [i32; CELL_DRIVES],
        sync_ns: &'a mut [u64],
    ) -> Self {
        Self {
            nodes,
            state: [Cia402State::SwitchOnDisabled; CELL_DRIVES],
            prev_cw: [0; CELL_DRIVES],
            position,
            pending: [None; CELL_DRIVES],
            inbox: [pmc_rt::encode_sync(); Self::INBOX],
            head: 0,
            len: 0,
            syncs: 0,
            sync_ns,
        }
    }

    /// SYNCs seen.
    pub fn syncs(&self) -> u64 {
        self.syncs
    }

    fn push(&mut self, frame: CanFrame) {
        if self.len < Self::INBOX {
            self.inbox[(self.head + self.len) % Self::INBOX] = frame;
            self.len += 1;
        }
    }

    fn on_sync(&mut self) {
        if let Some(slot) = self.sync_ns.get_mut(self.syncs as usize) {
            *slot = MonotonicClock.now_ns();
        }
        let heartbeat = self.syncs % Self::HEARTBEAT_EVERY_SYNCS == 0;
        self.syncs += 1;
        for j in 0..CELL_DRIVES {
            if let Some(r) = self.pending[j].take() {
                self.state[j] = self.state[j].on_controlword(r.controlword, self.prev_cw[j]);
                self.prev_cw[j] = r.controlword;
                if self.state[j] == Cia402State::OperationEnabled {
                    self.position[j] = r.target_position_counts;
                }
            }
            let t = Tpdo1 {
                statusword: self.state[j].statusword_bits() | 0x0200,
                position_actual_counts: self.position[j],
                torque_actual_permille: 0,
            };
            self.push(t.encode(self.nodes[j]));
            if heartbeat {
                let hb = Heartbeat {
                    state: NmtState::Operational,
                };
                self.push(hb.encode(self.nodes[j]));
            }
        }
    }
}

impl CanPort for NoIoDrives<'_> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanIoError> {
        match decode_frame(frame) {
            Ok(CanMessage::Sync) => self.on_sync(),
            Ok(CanMessage::Rpdo1(node, r)) => {
                if let Some(j) = self.nodes.iter().position(|&n| n == node) {
                    self.pending[j] = Some(r);
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, CanIoError> {
        if self.len == 0 {
            return Ok(None);
        }
        let f = self.inbox[self.head];
        self.head = (self.head + 1) % Self::INBOX;
        self.len -= 1;
        Ok(Some(f))
    }
}

/// What the publishing thread saw of one tick.
#[derive(Debug, Clone, Copy)]
struct Seen {
    wake_latency_ns: u64,
    deadline_misses: u64,
}

/// The publishing thread's sink: keeps each tick's wake-up figures, then publishes the sample
/// over iceoryx2.
struct BenchSink<'a> {
    publisher: &'a mut TelemetryPublisher,
    seen: Vec<Seen>,
}

impl TelemetrySink for BenchSink<'_> {
    fn publish(&mut self, sample: &TelemetrySample) -> Result<(), TelemetrySinkError> {
        self.seen.push(Seen {
            wake_latency_ns: sample.wake_latency_ns,
            deadline_misses: sample.deadline_misses,
        });
        TelemetrySink::publish(self.publisher, sample)
    }
}

/// The wake-up latency of each tick that ran, against the deadline it slept for. The loop
/// reports the lateness after its latest passed deadline and counts the deadlines it skipped;
/// every skipped deadline since the previous sample is added back as a whole period, as if the
/// wake-up had skipped them all (it may have been the previous cycle's end: then this
/// over-states the latency, never under-states it). cyclictest's latency is likewise the full
/// lateness after the deadline it slept for.
fn wake_latencies_ns(seen: &[Seen], period_ns: u64) -> Vec<u64> {
    let mut misses = 0;
    seen.iter()
        .map(|s| {
            let skipped = s.deadline_misses.saturating_sub(misses);
            misses = s.deadline_misses;
            s.wake_latency_ns + skipped * period_ns
        })
        .collect()
}

struct ExecutorSlice {
    latencies_ns: Vec<u64>,
    summary: LoopSummary,
    sync_ns: Vec<u64>,
    published: u64,
}

/// One executor run: enable, `running_ticks` in Running streaming `table`, stop in order.
fn executor_slice(
    cell: &CellConfig,
    table: LookupTable,
    running_ticks: u64,
    publisher: &mut TelemetryPublisher,
) -> anyhow::Result<ExecutorSlice> {
    let mut cfg = CycleConfig::from_cell(cell);
    // A benchmark measures a stall, it does not react to it: every skipped deadline is counted
    // and added to the latencies as a whole period (`latencies`), so the cell's overrun stop
    // (rt.skipped-cycle-limit) would only end the measurement at its worst moment. A test run
    // on a loaded 2-core machine once stopped there on a 20-deadline stall.
    cfg.skipped_cycle_limit = u64::MAX;
    let first = table.records()[0].psi;
    let mut counts = [0i32; CELL_DRIVES];
    for j in 0..CELL_DRIVES {
        counts[j] = cfg.units[j]
            .rad_to_counts(first[j])
            .map_err(|e| anyhow!("the table's first psi of motor {j}: {e}"))?;
    }
    // Enabling and the stop take a few ticks; 1000 more slots than needed.
    let mut sync_ns = vec![0u64; running_ticks as usize + 1000];
    let (mut sender, receiver) = table_mailbox();
    sender
        .offer(TableOffer::new(table))
        .map_err(|_| anyhow!("internal: the first offer found the hand-off busy"))?;
    let mut state = CycleState::new(cfg, counts, receiver, MonotonicClock.now_ns());
    let mut queue = telemetry_queue();
    let (mut producer, consumer) = queue.split();
    let rt_done = AtomicBool::new(false);
    let stop = AtomicBool::new(false);
    let control = LoopControl {
        stop: &stop,
        running_cycles: Some(running_ticks),
    };
    let mut sink = BenchSink {
        publisher,
        seen: Vec::with_capacity(running_ticks as usize + 1000),
    };
    let mut port = NoIoDrives::new(cfg.node_ids, counts, &mut sync_ns);
    let (summary, drained, syncs) = std::thread::scope(|s| -> anyhow::Result<_> {
        let ipc = std::thread::Builder::new()
            .name("pmc-ipc".into())
            .spawn_scoped(s, || {
                // As the executor's pmc-ipc thread: off the RT thread's CPU.
                if let Err(e) = keep_current_thread_off(cell.rt.cpu) {
                    eprintln!("warning: the publishing thread stays on every CPU ({e})");
                }
                run_telemetry_publisher(
                    consumer,
                    &mut sink,
                    &rt_done,
                    Duration::from_micros(DRAIN_POLL_US),
                )
            })
            .context("cannot start the publishing thread")?;
        let rt = std::thread::Builder::new()
            .name("pmc-rt".into())
            .spawn_scoped(s, || {
                let _done = SetOnDrop(&rt_done);
                let report = prepare_rt_thread(&cell.rt);
                if let Some(w) = report.warning() {
                    return Err(w);
                }
                let summary = run_loop(
                    &MonotonicClock,
                    &mut port,
                    &mut state,
                    &mut producer,
                    &control,
                );
                Ok((summary, port.syncs()))
            })
            .context("cannot start the RT thread")?;
        let summary = rt.join().map_err(|_| anyhow!("the RT thread panicked"))?;
        let drained = ipc
            .join()
            .map_err(|_| anyhow!("the publishing thread panicked"))?;
        let (summary, syncs) = summary.map_err(|w| anyhow!("{w}"))?;
        Ok((summary, drained, syncs))
    })?;
    if syncs != summary.cycles_run {
        bail!(
            "internal: {syncs} SYNCs written in {} cycles run",
            summary.cycles_run
        );
    }
    drop(state);
    drop(sender);
    if let Some(r) = summary.stop_reason.filter(|r| r.is_fault()) {
        bail!("the executor loop stopped on a fault with the in-memory drives: {r}");
    }
    if let Some(e) = &drained.first_error {
        bail!("telemetry publish failed: {e}");
    }
    let latencies_ns = wake_latencies_ns(&sink.seen, cfg.period_ns);
    Ok(ExecutorSlice {
        latencies_ns,
        summary,
        sync_ns,
        published: drained.published,
    })
}

/// Sets the flag when dropped (also while unwinding).
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        // SYNC POINT: Release after the RT thread's last telemetry enqueue; pairs with the
        // Acquire load in `run_telemetry_publisher`, whose final drain then sees every sample.
        self.0.store(true, Ordering::Release);
    }
}

// ---------------------------------------------------------------------------------------------
// The cyclictest slice

struct CyclictestSlice {
    latencies_ns: Vec<u64>,
    max_summary_ns: u64,
    command: String,
}

/// cyclictest for `loops` wake-ups: one thread (`-t 1`), SCHED_FIFO `-p`, pinned `-a`, period
/// `-i`, `-m` if the cell locks memory; `-v -N` prints every wake-up's latency in ns,
/// `--default-system` keeps it from changing /dev/cpu_dma_latency (the executor does not
/// either), `-q` leaves only the summary line besides.
fn cyclictest_slice(
    path: &PathBuf,
    rt: &pmc_config::CellRt,
    loops: u64,
) -> anyhow::Result<CyclictestSlice> {
    let mut args = vec![
        "-q".to_string(),
        "-v".into(),
        "-N".into(),
        "--default-system".into(),
        "-t".into(),
        "1".into(),
        "-p".into(),
        rt.sched_fifo_priority.to_string(),
        "-a".into(),
        rt.cpu.to_string(),
        "-i".into(),
        rt.period_us.to_string(),
        "-l".into(),
        loops.to_string(),
    ];
    if rt.mlockall {
        args.push("-m".into());
    }
    let command = format!("{} {}", path.display(), args.join(" "));
    let out = Command::new(path)
        .args(&args)
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("cannot run {command}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        bail!("{command}: {}: {}", out.status, stderr.trim());
    }
    let parsed = parse_cyclictest(&stdout).map_err(|e| anyhow!("{command}: {e}"))?;
    if parsed.latencies_ns.len() as u64 != loops {
        bail!(
            "{command}: {} wake-ups in its output, {loops} asked for ({})",
            parsed.latencies_ns.len(),
            stderr.trim()
        );
    }
    Ok(CyclictestSlice {
        latencies_ns: parsed.latencies_ns,
        max_summary_ns: parsed.max_summary_ns,
        command,
    })
}

/// cyclictest's `-v -N` output, read.
#[derive(Debug, PartialEq)]
pub struct CyclictestOutput {
    /// Every wake-up's latency (ns), in order.
    pub latencies_ns: Vec<u64>,
    /// `Max:` of the summary line (`T: 0 (...) ... Max: N`), ns.
    pub max_summary_ns: u64,
}

/// Reads `-v` lines (`thread:count:value`, thread 0 only) and the summary line's `Max:`.
pub fn parse_cyclictest(text: &str) -> Result<CyclictestOutput, String> {
    let mut latencies_ns = Vec::new();
    let mut max_summary_ns = None;
    for line in text.lines() {
        let fields: Vec<&str> = line.split(':').map(str::trim).collect();
        if let [thread, count, value] = fields[..] {
            if let (Ok(0u32), Ok(c), Ok(v)) = (thread.parse(), count.parse::<u64>(), value.parse())
            {
                if c != latencies_ns.len() as u64 {
                    return Err(format!(
                        "wake-up {c} out of order (expected {})",
                        latencies_ns.len()
                    ));
                }
                latencies_ns.push(v);
                continue;
            }
        }
        if line.trim_start().starts_with("T:") {
            let max = line
                .split("Max:")
                .nth(1)
                .and_then(|m| m.split_whitespace().next())
                .and_then(|m| m.parse().ok())
                .ok_or_else(|| format!("no Max: in the summary line {line:?}"))?;
            max_summary_ns = Some(max);
        }
    }
    let max_summary_ns = max_summary_ns.ok_or("no summary line (T: 0 ...)")?;
    Ok(CyclictestOutput {
        latencies_ns,
        max_summary_ns,
    })
}

// ---------------------------------------------------------------------------------------------
// Telemetry: the probe process

/// One sample as the probe received it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Received {
    table_id: u64,
    frames_sent: u64,
    recv_ns: u64,
}

struct Probe {
    child: std::process::Child,
    stdout: BufReader<std::process::ChildStdout>,
}

impl Probe {
    fn spawn(service_cell: &str, cpu: Option<u16>) -> anyhow::Result<Self> {
        let exe = std::env::current_exe().context("cannot find the pmc binary for the probe")?;
        let mut cmd = Command::new(exe);
        cmd.args(["bench", "telemetry-probe", "--service-cell", service_cell]);
        if let Some(c) = cpu {
            cmd.args(["--cpu", &c.to_string()]);
        }
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .context("cannot start the telemetry probe")?;
        let mut stdout = BufReader::new(child.stdout.take().expect("piped"));
        let mut line = String::new();
        stdout.read_line(&mut line)?;
        if line.trim() != PROBE_READY {
            let status = child.wait()?;
            bail!("the telemetry probe did not start ({status})");
        }
        Ok(Self { child, stdout })
    }

    /// Closes the probe's stdin (its signal to stop) and reads what it received.
    fn finish(mut self) -> anyhow::Result<Vec<Received>> {
        drop(self.child.stdin.take());
        let mut out = Vec::new();
        let mut line = String::new();
        while self.stdout.read_line(&mut line)? > 0 {
            let v: Vec<u64> = line
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            if let [table_id, frames_sent, recv_ns] = v[..] {
                out.push(Received {
                    table_id,
                    frames_sent,
                    recv_ns,
                });
            }
            line.clear();
        }
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the telemetry probe failed ({status})");
        }
        Ok(out)
    }
}

/// The latency of each received sample of the slices' tables: receipt minus the SYNC write of
/// the same tick (the sample is enqueued right after; `frames_sent / 5` numbers the SYNCs).
fn match_telemetry(received: &[Received], sync_ns: &[Vec<u64>]) -> Vec<u64> {
    received
        .iter()
        .filter_map(|r| {
            let slice = r.table_id.checked_sub(TABLE_ID_BASE)? as usize;
            let frames = u64::try_from(pmc_rt::TX_FRAMES).ok()?;
            if r.frames_sent == 0 || r.frames_sent % frames != 0 {
                return None;
            }
            let sent = *sync_ns
                .get(slice)?
                .get((r.frames_sent / frames - 1) as usize)?;
            (sent != 0).then(|| r.recv_ns.saturating_sub(sent))
        })
        .collect()
}

fn run_probe(args: &ProbeArgs) -> anyhow::Result<()> {
    if let Some(c) = args.cpu {
        pin_current_thread(c).map_err(|e| anyhow!("probe: pinning to CPU {c}: {e}"))?;
    }
    let mut sub = TelemetrySubscriber::open(&args.service_cell)?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{PROBE_READY}")?;
    out.flush()?;
    let eof = std::sync::Arc::new(AtomicBool::new(false));
    let flag = eof.clone();
    std::thread::spawn(move || {
        let _ = std::io::copy(&mut std::io::stdin().lock(), &mut std::io::sink());
        // Relaxed: a stop flag carrying no data.
        flag.store(true, Ordering::Relaxed);
    });
    let mut got: Vec<Received> = Vec::with_capacity(1 << 16);
    let poll_ns = args.poll_us * 1000;
    loop {
        let stop = eof.load(Ordering::Relaxed);
        while let Some(s) = sub.try_recv() {
            got.push(Received {
                table_id: s.table_id,
                frames_sent: s.frames_sent,
                recv_ns: MonotonicClock.now_ns(),
            });
        }
        if stop {
            break;
        }
        MonotonicClock.sleep_ns(poll_ns);
    }
    for r in &got {
        writeln!(out, "{} {} {}", r.table_id, r.frames_sent, r.recv_ns)?;
    }
    out.flush()?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The machine

fn read_trimmed(path: &str) -> String {
    std::fs::read_to_string(path)
        .map_or_else(|e| format!("({path}: {e})"), |s| s.trim().to_string())
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Per CPU: (busy, total) jiffies from /proc/stat.
fn cpu_times() -> Vec<(u64, u64)> {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    text.lines()
        .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
        .map(|l| {
            let v: Vec<u64> = l
                .split_whitespace()
                .skip(1)
                .filter_map(|x| x.parse().ok())
                .collect();
            let total: u64 = v.iter().take(8).sum();
            let idle = v.get(3).copied().unwrap_or(0) + v.get(4).copied().unwrap_or(0);
            (total - idle, total)
        })
        .collect()
}

fn busy_percent(before: &[(u64, u64)], after: &[(u64, u64)]) -> Vec<f64> {
    before
        .iter()
        .zip(after)
        .map(|(b, a)| {
            let total = a.1.saturating_sub(b.1).max(1) as f64;
            (100.0 * a.0.saturating_sub(b.0) as f64 / total * 10.0).round() / 10.0
        })
        .collect()
}

fn print_report(r: &RtBenchReport) {
    let s = &r.settings;
    println!(
        "pmc bench rt: {} s per tool at {} us, SCHED_FIFO {}, CPU {}, mlockall {}; {} interleaved slices of up to {} s (executor, then cyclictest)",
        s.seconds_per_tool,
        s.period_us,
        s.sched_fifo_priority,
        s.cpu,
        s.mlockall,
        s.slices,
        s.slice_seconds
    );
    println!("  table: {}", s.table);
    let m = &r.machine;
    println!(
        "  machine: {} ({} CPUs), kernel {}, load {} -> {}, CPU busy {:?} %",
        m.cpu_model,
        m.cpus,
        m.kernel,
        m.load_average_before,
        m.load_average_after,
        m.cpu_busy_percent
    );
    println!("wake-up latency (us)       samples      min      p50      p99    p99.9      max");
    let row = |name: &str, p: &Percentiles| {
        println!(
            "  {name:<22} {:>9} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            p.samples, p.min_us, p.p50_us, p.p99_us, p.p999_us, p.max_us
        );
    };
    row("executor (no-I/O port)", &r.executor.latency);
    row("cyclictest", &r.cyclictest.latency);
    let q = &r.ratio_executor_to_cyclictest;
    println!(
        "  ratio executor / cyclictest: p99 {:.2}, p99.9 {:.2}, max {:.2}; p99 within 1.2 x cyclictest: {}",
        q.p99,
        q.p999,
        q.max,
        if r.p99_within_1_2_of_cyclictest {
            "yes"
        } else {
            "NO"
        }
    );
    let e = &r.executor;
    println!(
        "  executor: {} ticks ({} run, {} in Running), {} deadline misses, telemetry {} queued {} dropped",
        e.ticks,
        e.cycles_run,
        e.running_ticks,
        e.deadline_misses,
        e.telemetry_queued,
        e.telemetry_dropped
    );
    println!(
        "  cyclictest: {}; {}",
        r.cyclictest.version, r.cyclictest.command
    );
    let t = &r.telemetry;
    match &t.latency {
        Some(p) => println!(
            "telemetry latency (us), {}: {} samples, min {:.1}, p50 {:.1}, p99 {:.1}, p99.9 {:.1}, max {:.1} (drain every {} us, probe polls every {} us; {} published, {} received)",
            t.path,
            p.samples,
            p.min_us,
            p.p50_us,
            p.p99_us,
            p.p999_us,
            p.max_us,
            t.drain_poll_us,
            t.probe_poll_us,
            t.published,
            t.received
        ),
        None => println!(
            "telemetry latency: no sample matched ({} published, {} received)",
            t.published, t.received
        ),
    }
    println!("elapsed {:.1} s", r.elapsed_s);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let mut v: Vec<u64> = (1..=1000).rev().map(|x| x * 1000).collect();
        let p = percentiles(&mut v).unwrap();
        assert_eq!(p.samples, 1000);
        assert_eq!(
            (p.min_us, p.p50_us, p.p99_us, p.p999_us, p.max_us),
            (1.0, 500.0, 990.0, 999.0, 1000.0)
        );
        assert_eq!(percentiles(&mut []), None);
        let one = percentiles(&mut [7000]).unwrap();
        assert_eq!((one.min_us, one.p999_us, one.max_us), (7.0, 7.0, 7.0));
    }

    #[test]
    fn cyclictest_verbose_output_is_read_in_order_with_its_summary() {
        let text = "Max CPUs = 2\n# /dev/cpu_dma_latency set to 0us\n       0:       0:   99787\n       0:       1:   26078\n       0:       2:   40866\nT: 0 (21280) P:80 I:2000 C:      3 Min:  26078 Act:   40866 Avg:   55577 Max:   99787\n";
        let out = parse_cyclictest(text).unwrap();
        assert_eq!(out.latencies_ns, [99787, 26078, 40866]);
        assert_eq!(out.max_summary_ns, 99787);
        assert!(parse_cyclictest("       0:       1:   5\nT: 0 Max: 5\n").is_err());
        assert!(parse_cyclictest("       0:       0:   5\n").is_err());
    }

    #[test]
    fn skipped_deadlines_are_added_back_as_whole_periods() {
        let seen = [(100, 0), (200, 0), (50, 2), (70, 2), (10, 3)].map(|(w, m)| Seen {
            wake_latency_ns: w,
            deadline_misses: m,
        });
        assert_eq!(wake_latencies_ns(&seen, 1000), [100, 200, 2050, 70, 1010]);
    }

    #[test]
    fn slices_add_up_to_the_seconds() {
        assert_eq!(slices(25, 10).collect::<Vec<_>>(), [10, 10, 5]);
        assert_eq!(slices(2, 10).collect::<Vec<_>>(), [2]);
    }

    #[test]
    fn telemetry_is_matched_to_its_sync_by_frames_sent() {
        let sync = vec![vec![1_000, 2_000, 3_000], vec![10_000]];
        let r = |table_id, frames_sent, recv_ns| Received {
            table_id,
            frames_sent,
            recv_ns,
        };
        let got = [
            r(TABLE_ID_BASE, 5, 1_500),
            r(TABLE_ID_BASE, 15, 3_700),
            r(TABLE_ID_BASE + 1, 5, 10_040),
            r(0, 5, 1),                  // holding: no table, not matched
            r(TABLE_ID_BASE, 7, 9),      // a failed write: not a SYNC count
            r(TABLE_ID_BASE + 1, 50, 9), // beyond the stamps
        ];
        assert_eq!(match_telemetry(&got, &sync), [500, 700, 40]);
    }

    #[test]
    fn the_in_memory_drives_enable_stream_and_stop_on_the_real_loop() {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/rt-config/cell.toml"))
                .unwrap();
        let cell = CellConfig::parse(&text, std::path::Path::new("rt-config/cell.toml")).unwrap();
        let cfg = CycleConfig::from_cell(&cell);
        let counts = [100, 200, 300, 400];
        let mut stamps = vec![0u64; 200];
        let mut port = NoIoDrives::new(cfg.node_ids, counts, &mut stamps);
        let (_tx, rx) = table_mailbox();
        let clock = pmc_rt::ManualClock::new(1_000_000_000);
        let mut state = CycleState::new(cfg, counts, rx, clock.now_ns());
        let mut q = telemetry_queue();
        let (mut p, _c) = q.split();
        let stop = AtomicBool::new(false);
        let control = LoopControl {
            stop: &stop,
            running_cycles: Some(50),
        };
        let s = run_loop(&clock, &mut port, &mut state, &mut p, &control);
        assert_eq!(
            s.stop_reason,
            Some(pmc_rt::StopReason::CyclesDone { cycles: 50 })
        );
        assert_eq!(s.running_ticks, 50);
        assert_eq!(s.counters.tpdo_missing, 0);
        let syncs = port.syncs();
        assert_eq!(syncs, s.cycles_run);
        assert!(stamps[..syncs as usize].iter().all(|&t| t > 0));
        assert!(stamps[syncs as usize..].iter().all(|&t| t == 0));
    }
}
