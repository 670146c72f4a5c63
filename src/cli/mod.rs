//! The `pmc` subcommands. Each one parses nothing itself (clap does), loads its config, calls the
//! library and formats the result; file output lives here, at the edge.

mod bench;
mod ctl;
mod drive_sim;
mod executor;
mod monitor;
mod plan;
mod plot;
mod publish;
mod record;
mod replay;
mod report;
mod table1;
mod table_cmd;
mod transfer;

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

use pmc_model::Method;

/// Peppermill: planner and real-time executor for the Peppermill Carrier.
#[derive(Debug, Parser)]
#[command(name = "pmc", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// Scheduling methods on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// The cycle's own 4-5-6-7 timing.
    None,
    /// The paper's heuristic velocity scheduling.
    Heuristic,
    /// The least peak torque over all timings of the path (TOPP-RA, bisection on the bound).
    Optimal,
    /// The least peak torque under the torque-rate limit of rt-config/pmc.toml.
    Smooth,
}

impl From<MethodArg> for Method {
    fn from(m: MethodArg) -> Self {
        match m {
            MethodArg::None => Method::None,
            MethodArg::Heuristic => Method::Heuristic,
            MethodArg::Optimal => Method::Optimal,
            MethodArg::Smooth => Method::Smooth,
        }
    }
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Plan the Adept cycle (or a waypoint cycle) and report its peak motor torque.
    Plan(plan::PlanArgs),
    /// The paper's Table 1 beside this model's, at 1 to 5 Hz.
    Table1(table1::Table1Args),
    /// Inspect and validate .pmct lookup-table files.
    Table(table_cmd::TableArgs),
    /// Hand a .pmct table to the running executor over iceoryx2.
    Publish(publish::PublishArgs),
    /// Command the running executor: stop, resume, stop-at-cycle-end, override K.
    Ctl(ctl::CtlArgs),
    /// Run the real-time executor: stream a table's setpoints to the drives over CAN.
    Executor(executor::ExecutorArgs),
    /// Simulate the four CiA 402 drives on a CAN bus.
    DriveSim(drive_sim::DriveSimArgs),
    /// Show the executor's torque margins live (terminal UI, or --plain lines).
    Monitor(monitor::MonitorArgs),
    /// Replay a table against drive-sim on a virtual CAN bus and summarise it.
    Replay(replay::ReplayArgs),
    /// Record the executor's telemetry (and optionally raw CAN frames) to an MCAP file.
    Record(record::RecordArgs),
    /// Turn an MCAP recording into SVG plots and a summary.
    Report(report::ReportArgs),
    /// Move the robot to a table's start pose (a time-optimal one-shot motion), then start the
    /// table.
    MoveToStart(transfer::MoveToStartArgs),
    /// Move the robot to its park pose (a time-optimal one-shot motion).
    Park(transfer::ParkArgs),
    /// Benchmarks: `pmc bench rt` (executor wake-up latency against cyclictest, telemetry latency).
    Bench(bench::BenchArgs),
}

/// Options shared by the planning subcommands.
#[derive(Debug, Clone, clap::Args)]
pub struct ModelArgs {
    /// The robot model file.
    #[arg(long, value_name = "FILE", default_value = "rt-config/pmc.toml")]
    pub robot: PathBuf,
    /// Samples per cycle: the heuristic's nodes; the evaluation grid has twice as many (the
    /// peak is sharp: 2000 or more for a converged value). The optimal and smooth schedulers
    /// use the grid of rt-config/pmc.toml [scheduler].
    #[arg(long, value_name = "N", default_value_t = 3000)]
    pub samples: usize,
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Plan(args) => plan::run(&args),
        Command::Table1(args) => table1::run(&args),
        Command::Table(args) => table_cmd::run(&args),
        Command::Publish(args) => publish::run(&args),
        Command::Ctl(args) => ctl::run(&args),
        Command::Executor(args) => executor::run(&args),
        Command::DriveSim(args) => drive_sim::run(&args),
        Command::Monitor(args) => monitor::run(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Record(args) => record::run(&args),
        Command::Report(args) => report::run(&args),
        Command::MoveToStart(args) => transfer::run_move_to_start(&args),
        Command::Park(args) => transfer::run_park(&args),
        Command::Bench(args) => bench::run(&args),
    }
}
