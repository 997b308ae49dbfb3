//! The airdata onboard node, as a library so that tests drive it without a process.
//!
//! Today: `onboard sim`, which flies a scenario in the simulator and writes a flight log
//! with truth columns. The live pipeline (`onboard run`) builds on it.

use airdata::flightlog::FlightLogWriter;
use airdata::sim::effects::EffectSetting;
use airdata::sim::{FlightSummary, Scenario, SimOptions, Simulation};
use anyhow::Context;
use std::io::BufWriter;
use std::path::PathBuf;

/// Arguments of `onboard sim`.
#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    /// Built-in scenario (wenz2016, borup2016, calm) or path to a scenario TOML file.
    #[arg(long)]
    pub scenario: String,
    /// Flight log to write (CSV, airdata-flightlog-csv/1).
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Duration in seconds (default: the scenario's).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Aircraft name or file replacing the scenario's.
    #[arg(long)]
    pub aircraft: Option<String>,
    /// Effect from the catalog, ID=VALUE, from t = 0 (repeatable), e.g. pitot_scale=0.9.
    #[arg(long = "effect", value_parser = parse_effect)]
    pub effects: Vec<EffectSetting>,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_effect(s: &str) -> Result<EffectSetting, String> {
    EffectSetting::parse(s).map_err(|e| e.to_string())
}

/// Flies the scenario and writes the log; returns the flight summary.
pub fn run_sim(args: &SimArgs) -> anyhow::Result<FlightSummary> {
    let scenario = Scenario::load(&args.scenario)?;
    let options = SimOptions {
        seed: args.seed,
        duration_s: args.duration,
        effects: args.effects.clone(),
        aircraft: args.aircraft.clone(),
    };
    let mut sim = Simulation::new(&scenario, &options)?;
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut writer = FlightLogWriter::new(BufWriter::new(file), &sim.metadata(), sim.columns())
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let total = sim.total_rows();
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} simulating [{bar:40}] {pos}/{len} samples ({eta} left)",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar
    };
    let mut summary = FlightSummary::default();
    for row in sim.by_ref() {
        writer
            .write_row(&row)
            .with_context(|| format!("cannot write {}", args.out.display()))?;
        summary.add(&row);
        if summary.samples % 1000 == 0 {
            bar.set_position(summary.samples);
        }
    }
    bar.finish_and_clear();
    writer
        .finish()
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    Ok(summary)
}
