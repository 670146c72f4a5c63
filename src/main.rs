//! `pmc`: the Peppermill command line. Parses arguments and hands over to the library.

use clap::Parser;

fn main() -> anyhow::Result<()> {
    // iceoryx2's own messages: its default (info) unless IOX2_LOG_LEVEL says otherwise, e.g.
    // `IOX2_LOG_LEVEL=debug` to see why a dead node's clean-up failed (docs/ipc.md).
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Info);
    let cli = peppermill::cli::Cli::parse();
    peppermill::cli::run(cli)
}
