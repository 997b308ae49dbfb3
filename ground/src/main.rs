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
    /// Run every applicable estimator over a flight log and report errors against truth.
    Eval(ground::eval_cmd::EvalArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::LogInfo { log } => print!("{}", ground::log_info(&log)?),
        Command::Eval(args) => {
            let e = ground::eval_cmd::run_eval(&args)?;
            match args.format {
                ground::eval_cmd::Format::Table => print!("{}", ground::eval_cmd::format_table(&e)),
                ground::eval_cmd::Format::Json => println!("{}", serde_json::to_string_pretty(&e)?),
            }
        }
    }
    Ok(())
}
