//! `pmc table`: inspect and validate `.pmct` lookup-table files.

use std::path::PathBuf;

use pmc_table::read_file;

/// Arguments of `pmc table`.
#[derive(Debug, Clone, clap::Args)]
pub struct TableArgs {
    /// What to do with the table.
    #[command(subcommand)]
    pub command: TableCommand,
}

/// The `pmc table` subcommands.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum TableCommand {
    /// Validate a table (everything the format defines, CRC included) and print its summary;
    /// exit non-zero, naming the field and value, if it is not a valid table.
    Inspect {
        /// The `.pmct` file.
        #[arg(value_name = "FILE.pmct")]
        file: PathBuf,
    },
}

pub(super) fn run(args: &TableArgs) -> anyhow::Result<()> {
    match &args.command {
        TableCommand::Inspect { file } => {
            // The error names the file, the field and the value; main prints it and exits 1.
            let table = read_file(file)?;
            let summary = table.summary();
            println!(
                "{}: valid .pmct v{} {} table, {} bytes",
                file.display(),
                summary.format_version,
                summary.kind,
                summary.encoded_len
            );
            print!("{summary}");
            Ok(())
        }
    }
}
