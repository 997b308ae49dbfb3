//! The airdata onboard node, as a library so that tests drive it without a process.
//!
//! - `onboard sim` ([`run_sim`]): flies a scenario in the simulator and writes a flight log
//!   with truth columns;
//! - `onboard run` ([`node::run_node`]): the live pipeline over Zenoh: [`pipeline`] is its
//!   core (frames and control requests in, what to publish out, no Zenoh), [`node`] the
//!   Zenoh link around it; [`zconfig`] its Zenoh configuration and safe defaults;
//!   [`mavlink`] the live MAVLink source.

pub mod mavlink;
pub mod node;
pub mod pipeline;
pub mod zconfig;

use airdata::flightlog::FlightLogWriter;
use airdata::sim::effects::EffectSetting;
use airdata::sim::{FlightSummary, Scenario, SimOptions, Simulation};
use anyhow::Context;
use std::io::BufWriter;
use std::path::PathBuf;

/// Arguments of `onboard sim`.
#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    /// Built-in scenario (wenz2016, borup2016, calm, excitation, slow_flight, sysid) or path to a
    /// scenario TOML file.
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
    /// Effect from the catalog, ID=VALUE from t = 0 or ID=VALUE@T_S from T_S s on
    /// (repeatable), e.g. pitot_scale=0.9, pitot_stuck=1@120.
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

/// The Zenoh options every networked command takes (`onboard run`, `ground serve`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh JSON5 configuration file, used as is (TLS, authentication, access control).
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Client mode (to a zenohd router) instead of peer mode.
    #[arg(long)]
    pub client: bool,
}

impl ZenohArgs {
    /// The Zenoh configuration these options describe.
    pub fn config(&self) -> Result<zenoh::Config, node::NodeError> {
        zconfig::zenoh_config(
            self.zenoh_config.as_deref(),
            &self.connect,
            &self.listen,
            self.client,
        )
    }
}

/// Arguments of `onboard run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Vehicle id (1-64 of A-Z a-z 0-9 _ -).
    #[arg(long)]
    pub vehicle: String,
    /// sim:SCENARIO, replay:LOG (CSV v1, PX4 .ulg or ArduPilot .bin), or a live autopilot:
    /// mavlink:udpin:HOST:PORT, mavlink:tcp:HOST:PORT, mavlink:serial:DEVICE:BAUD.
    #[arg(long)]
    pub source: node::SourceSpec,
    /// Play at real time (the default).
    #[arg(long, conflicts_with = "fast")]
    pub realtime: bool,
    /// Play as fast as possible.
    #[arg(long)]
    pub fast: bool,
    /// How to reach the other Zenoh participants.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Publish one raw frame in this many IMU frames.
    #[arg(long, default_value_t = 2)]
    pub raw_decimation: u32,
    /// Estimates per second per estimator.
    #[arg(long, default_value_t = 10.0)]
    pub estimate_rate: f64,
    /// Seed of a simulated source.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Duration of a simulated source, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// A replayed autopilot log: full-scale aileron, elevator and rudder deflections,
    /// degrees (`20,25,25`), to map its control demands to surface angles.
    #[arg(long = "surface-throws-deg")]
    pub surface_throws: Option<airdata::aplog::SurfaceThrows>,
    /// Aircraft model (built-in name or file) for the model-based estimators: a live link
    /// carries none; for a replayed log it replaces the log's.
    #[arg(long)]
    pub aircraft: Option<String>,
}

/// Completes on SIGINT (Ctrl-C) or SIGTERM (what `systemctl stop`, `docker stop` and `kill`
/// send), so that both stop the binaries cleanly: the end-of-flight message goes out, the
/// recordings are closed with their footer.
pub async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => tracing::info!("SIGINT: stopping"),
                    _ = term.recv() => tracing::info!("SIGTERM: stopping"),
                }
                return;
            }
            Err(e) => tracing::warn!("cannot listen for SIGTERM ({e}); Ctrl-C stops"),
        }
    }
    // (an error: no signal can come, so never stop by one)
    if tokio::signal::ctrl_c().await.is_err() {
        std::future::pending::<()>().await;
    }
    tracing::info!("SIGINT: stopping");
}

/// Runs `onboard run` until the source ends, Ctrl-C or SIGTERM.
pub async fn run_live(args: &RunArgs) -> anyhow::Result<node::NodeReport> {
    airdata::keys::check_vehicle(&args.vehicle)?;
    let mut spec = args.source.clone();
    if let node::SourceSpec::Sim { options, .. } = &mut spec {
        options.seed = args.seed;
        options.duration_s = args.duration;
    }
    let options = airdata::flightlog::ReaderOptions {
        surface_throws: args.surface_throws,
        ..Default::default()
    };
    let mut source = node::Source::open_with(&spec, &options)?;
    if let Some(a) = &args.aircraft {
        let ac = airdata::aircraft::Aircraft::load(a)?;
        source.info = airdata::estimators::AircraftInfo::from_aircraft(&ac);
    }
    let zc = args.zenoh.config()?;
    zconfig::warn_if_open(&zc, &format!("vehicle {}", args.vehicle));
    let session = zenoh::open(zc)
        .await
        .map_err(|e| anyhow::anyhow!("cannot open zenoh session: {e}"))?;
    let mut cfg = node::NodeConfig::new(&args.vehicle);
    cfg.speed = if args.fast { f64::INFINITY } else { 1.0 };
    cfg.raw_decimation = args.raw_decimation;
    cfg.estimate_rate_hz = args.estimate_rate;
    tracing::info!(vehicle = %args.vehicle, "onboard node running; Ctrl-C or SIGTERM stops it");
    let shutdown = stop_signal();
    let report = node::run_node(&session, source, cfg, shutdown).await?;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
    Ok(report)
}
