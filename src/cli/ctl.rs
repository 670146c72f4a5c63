//! `pmc ctl`: the operator's commands to the running executor over iceoryx2 (docs/ipc.md, "The
//! control service"): a controlled stop on the path, resume, stop at the cycle's end, speed
//! override.
//!
//! Exit status: 0 accepted, 1 refused (the reason on stderr), 2 usage or connection errors (no
//! executor, no answer, another user's cell), as clap's own usage errors.

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use clap::Subcommand;

use pmc_config::CellConfig;
use pmc_rt::{
    CONTROL_TIMEOUT_MS, ControlCommand, ControlReply, InterfaceName, cell_name,
    control_service_name, path_state_name, send_control,
};

/// Arguments of `pmc ctl`.
#[derive(Debug, Clone, clap::Args)]
pub struct CtlArgs {
    /// The cell file: its CAN interface (`can.interface`) names the executor's services,
    /// `pmc/<interface>/...`.
    #[arg(
        long,
        value_name = "FILE",
        default_value = "rt-config/cell.toml",
        global = true
    )]
    pub cell: PathBuf,
    /// The cell's CAN interface, for an executor started with `--iface` (instead of the cell
    /// file's `can.interface`; the file is then not read).
    #[arg(long, value_name = "IF", global = true)]
    pub iface: Option<String>,
    /// How long to wait for the executor's answer (ms). The executor answers within 1 s: once
    /// its RT loop decided the command, or saying that it did not.
    #[arg(long, value_name = "MS", default_value_t = CONTROL_TIMEOUT_MS, global = true)]
    pub timeout_ms: u64,
    /// The command.
    #[command(subcommand)]
    pub command: CtlCommand,
}

/// The commands of `pmc ctl`.
#[derive(Debug, Clone, Copy, Subcommand)]
pub enum CtlCommand {
    /// A controlled stop along the path: decelerate to rest on the path, then hold there,
    /// power kept.
    Stop,
    /// Accelerate along the path back to the schedule (at the current override).
    Resume,
    /// Run to the end of the current cycle, then hold at the table's start.
    StopAtCycleEnd,
    /// Speed override: the table's time runs at K times real time, 0.01 <= K <= 1.
    Override {
        /// The factor K (the executor refuses one outside [0.01, 1] or not finite).
        #[arg(value_name = "K", allow_negative_numbers = true)]
        k: f64,
    },
}

impl CtlCommand {
    fn command(self) -> ControlCommand {
        match self {
            Self::Stop => ControlCommand::Stop,
            Self::Resume => ControlCommand::Resume,
            Self::StopAtCycleEnd => ControlCommand::StopAtCycleEnd,
            Self::Override { k } => ControlCommand::Override(k),
        }
    }
}

/// Usage and connection errors: the message on stderr in anyhow's style, exit status 2. Only
/// called with nothing of iceoryx2 left open (`send_control` has returned), so no node is left
/// behind by the exit.
fn exit_2(e: impl fmt::Display) -> ! {
    eprintln!("Error: {e}");
    std::process::exit(2)
}

/// The cell name: `--iface`, or the cell file's `can.interface`.
fn cell(args: &CtlArgs) -> anyhow::Result<String> {
    match &args.iface {
        Some(iface) => {
            InterfaceName::new(iface).map_err(|e| anyhow::anyhow!("--iface {iface:?}: {e}"))?;
            Ok(iface.clone())
        }
        None => Ok(cell_name(&CellConfig::load(&args.cell)?).to_string()),
    }
}

/// The state the reply carries: ` (tick 123: stopping, rate 0.5, override 1)`.
struct State<'a>(&'a ControlReply);

impl fmt::Display for State<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let r = self.0;
        if !r.has_state() {
            return Ok(());
        }
        write!(
            f,
            " (tick {}: {}, rate {}, override {})",
            r.tick,
            path_state_name(r.path_state),
            r.speed_rate,
            r.speed_override
        )
    }
}

/// Sends the command, prints the executor's answer; `Ok` only if it was accepted.
pub(super) fn run(args: &CtlArgs) -> anyhow::Result<()> {
    let command = args.command.command();
    let cell = cell(args).unwrap_or_else(|e| exit_2(e));
    let service = control_service_name(&cell).unwrap_or_else(|e| exit_2(e));
    let timeout = Duration::from_millis(args.timeout_ms);
    let reply = send_control(&cell, command, timeout).unwrap_or_else(|e| exit_2(e));
    let reason = reply.reason_text();
    println!("{service}: {command}: {reason}{}", State(&reply));
    if reply.is_accepted() {
        Ok(())
    } else {
        anyhow::bail!(
            "{command} not accepted by the executor (outcome code {}): {reason}",
            reply.outcome
        )
    }
}
