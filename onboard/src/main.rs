//! `onboard`: the airdata node that runs on the aircraft. Thin: parses arguments and calls
//! the library.

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "onboard", version, about = "airdata onboard node")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Fly a scenario in the simulator and write a flight log with truth columns.
    Sim(onboard::SimArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(args) => {
            let summary = onboard::run_sim(&args)?;
            println!("{}: {summary}", args.out.display());
        }
    }
    Ok(())
}
