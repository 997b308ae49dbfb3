//! `ground`: the airdata ground station. Thin: parses arguments and calls the library.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(name = "ground", version, about = "airdata ground station")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check a flight log and show what it contains (channels, rates, warnings).
    LogInfo {
        /// Flight log (CSV, airdata-flightlog-csv/1).
        #[arg(long)]
        log: PathBuf,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::LogInfo { log } => print!("{}", ground::log_info(&log)?),
    }
    Ok(())
}
