//! The airdata ground station, as a library so that tests drive it without a process
//! (`main.rs` only parses the arguments and calls these).
//!
//! Layout:
//! - [`station`]: the cross-checking station: subscribes to every vehicle (`link`), asks
//!   each for its configuration and acknowledges its flight's end (`ask`), puts frames back
//!   in order (`reseq`), re-runs the estimators and compares (`core`, `vehicle`), measures
//!   its own load (`load`).
//! - [`api`]: the HTTP/JSON API (axum) on the station's state, with the onboard restarts
//!   (`api::control`); [`throttle`] of wrong tokens; [`web`]: the embedded dashboard.
//! - [`record`]: the Rerun recordings, one `.rrd` per vehicle and flight.
//! - [`secure`]: `ground secure-setup` (certificates, Zenoh configurations, access control)
//!   and `ground router`.
//! - Offline commands on flight logs: [`eval_cmd`], [`diagnose_cmd`], [`identify_cmd`],
//!   [`convert`], [`plot`]; `log-info`, `serve` and `demo` here.

pub mod api;
pub mod convert;

/// Zenoh configuration from a file and endpoints (the same rules as `onboard run`).
pub use onboard::node::zenoh_config;

pub mod diagnose_cmd;
pub mod eval_cmd;
pub mod identify_cmd;
pub mod plot;
pub mod record;
pub mod secure;
pub mod station;
#[cfg(test)]
mod test_support;
pub mod throttle;
pub mod web;

use airdata::flightlog::{AnyLog, ReaderOptions, Row};
use std::fmt;
use std::path::Path;

/// What a flight log contains: counts and rates per channel.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogInfo {
    /// Metadata vehicle id.
    pub vehicle: Option<String>,
    /// Metadata aircraft name.
    pub aircraft: Option<String>,
    /// Rows.
    pub rows: u64,
    /// First and last time, s.
    pub time_range_s: Option<(f64, f64)>,
    /// Rows with a GNSS velocity sample.
    pub gnss_samples: u64,
    /// Rows with a pitot sample.
    pub pitot_samples: u64,
    /// Rows with all four control inputs.
    pub control_samples: u64,
    /// Rows with truth angles.
    pub truth_samples: u64,
    /// Format of the file.
    pub format: &'static str,
    /// Where the log comes from (metadata `source`).
    pub source: Option<String>,
    /// Reader warnings (unknown columns; what an autopilot log did not map).
    pub warnings: Vec<String>,
}

impl LogInfo {
    fn add(&mut self, row: &Row) {
        self.rows += 1;
        self.time_range_s = Some(
            self.time_range_s
                .map_or((row.t_s, row.t_s), |(a, _)| (a, row.t_s)),
        );
        self.gnss_samples += u64::from(row.gnss_vel_ned_mps.is_some());
        self.pitot_samples += u64::from(row.pitot_mps.is_some());
        self.control_samples += u64::from(
            row.aileron_rad.is_some()
                && row.elevator_rad.is_some()
                && row.rudder_rad.is_some()
                && row.throttle.is_some(),
        );
        self.truth_samples += u64::from(row.truth.alpha_rad.is_some());
    }

    fn rate_hz(&self, n: u64) -> f64 {
        match self.time_range_s {
            Some((a, b)) if b > a => n as f64 / (b - a),
            _ => 0.0,
        }
    }
}

impl fmt::Display for LogInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = |o: &Option<String>| o.clone().unwrap_or_else(|| "-".into());
        writeln!(f, "format {}, source {}", self.format, name(&self.source))?;
        writeln!(
            f,
            "vehicle {}, aircraft {}",
            name(&self.vehicle),
            name(&self.aircraft)
        )?;
        let (a, b) = self.time_range_s.unwrap_or((0.0, 0.0));
        writeln!(
            f,
            "{} rows, {a:.2} to {b:.2} s ({:.1} Hz)",
            self.rows,
            self.rate_hz(self.rows)
        )?;
        for (label, n) in [
            ("gnss", self.gnss_samples),
            ("pitot", self.pitot_samples),
            ("controls", self.control_samples),
            ("truth", self.truth_samples),
        ] {
            writeln!(f, "{label:>9}: {n} samples ({:.1} Hz)", self.rate_hz(n))?;
        }
        for w in &self.warnings {
            writeln!(f, "warning: {w}")?;
        }
        Ok(())
    }
}

/// Reads a whole log (streaming) and summarises it; the first bad line is an error naming
/// file, line and column.
pub fn log_info(path: &Path) -> Result<LogInfo, airdata::flightlog::LogError> {
    let mut reader = AnyLog::open(path, ReaderOptions::default())?;
    let mut info = LogInfo {
        vehicle: reader.metadata().vehicle.clone(),
        aircraft: reader.metadata().aircraft.clone(),
        warnings: reader.warnings().to_vec(),
        format: reader.format().name(),
        source: reader.metadata().source.clone(),
        ..Default::default()
    };
    for row in reader.by_ref() {
        info.add(&row?);
    }
    Ok(info)
}

/// `ground repair`: repairs recordings (files) and the recordings a crash left open
/// (folders); prints one JSON line per recording.
pub fn repair_cmd(paths: &[std::path::PathBuf]) -> anyhow::Result<()> {
    let mut failed = 0;
    for p in paths {
        let done = if p.is_dir() {
            record::recover(p)?
        } else {
            vec![record::Recovered {
                path: p.clone(),
                result: record::repair(p),
            }]
        };
        for r in done {
            let line = match &r.result {
                Ok(v) => serde_json::json!({
                    "path": r.path, "messages": v.messages, "had_footer": v.footer,
                    "stopped_at": v.error,
                }),
                Err(e) => {
                    failed += 1;
                    serde_json::json!({"path": r.path, "error": e.to_string()})
                }
            };
            println!("{line}");
        }
    }
    anyhow::ensure!(failed == 0, "{failed} recordings could not be repaired");
    Ok(())
}

/// Arguments of `ground serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// How to reach the vehicles.
    #[command(flatten)]
    pub zenoh: onboard::ZenohArgs,
    /// HTTP address of the API.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// Bearer token for mutating endpoints (better: --token-file or the AIRDATA_TOKEN
    /// environment variable; a command line is readable by every local user).
    #[arg(long, env = "AIRDATA_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// File holding the bearer token (its first line).
    #[arg(long, conflicts_with = "token")]
    pub token_file: Option<std::path::PathBuf>,
    /// Write one Rerun recording (.rrd) per vehicle per flight into this directory.
    #[arg(long)]
    pub record: Option<std::path::PathBuf>,
    /// Also serve the recordings live to a Rerun viewer (gRPC on 127.0.0.1:PORT; the
    /// viewer connects with `rerun --connect rerun+http://127.0.0.1:PORT/proxy`).
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "9876")]
    pub rerun_serve: Option<u16>,
    /// Vehicles followed at most; at the limit the vehicle lost longest ago is forgotten to
    /// make room, and with every one alive, samples of another vehicle id are refused and
    /// counted (`GET /api/station`).
    #[arg(long, default_value_t = station::DEFAULT_MAX_VEHICLES)]
    pub max_vehicles: usize,
    /// A raw frame this far ahead of the vehicle's time (s) is held until confirmed.
    #[arg(long, default_value_t = 60.0)]
    pub max_time_jump_s: f64,
    /// Frames on a new timeline that confirm it.
    #[arg(long, default_value_t = 50)]
    pub confirm_jump_frames: usize,
    /// An onboard estimate this far ahead of the vehicle's frames (s) is refused.
    #[arg(long, default_value_t = 5.0)]
    pub max_estimate_lead_s: f64,
    /// Estimates of history kept per estimator and vehicle.
    #[arg(long, default_value_t = 10_000)]
    pub max_history_points: usize,
    /// Flight time between two replays of one estimator's ground copy (s).
    #[arg(long, default_value_t = 1.0)]
    pub min_replay_interval_s: f64,
    /// Samples queued between Zenoh and the station's core.
    #[arg(long, default_value_t = 100_000)]
    pub max_queue: usize,
    /// The vehicles this station follows: a vehicle id with `*` wildcards (`fleet-a*`), or
    /// the key expression `airdata/fleet-a*/**`; several stations share a fleet so.
    #[arg(long, default_value = "*")]
    pub vehicles: airdata::keys::VehiclePattern,
}

/// What `ground serve` runs with, beside the session and the listener.
#[derive(Debug, Clone, Default)]
pub struct ServeOptions {
    /// Bearer token of the mutating endpoints.
    pub token: String,
    /// Recordings.
    pub record: record::RecordOptions,
    /// Cross-check thresholds and history length.
    pub crosscheck: station::CrossCheckConfig,
    /// What outside input may make the station hold or do.
    pub limits: station::StationLimits,
    /// The vehicles the station follows.
    pub vehicles: airdata::keys::VehiclePattern,
}

impl ServeArgs {
    /// The options these arguments ask for (reads the token file).
    pub fn options(&self) -> anyhow::Result<ServeOptions> {
        let token = match (&self.token_file, &self.token) {
            (Some(p), _) => std::fs::read_to_string(p)
                .map_err(|e| anyhow::anyhow!("token file {}: {e}", p.display()))?
                .lines()
                .next()
                .unwrap_or_default()
                .trim()
                .to_string(),
            (None, Some(t)) => t.clone(),
            (None, None) => anyhow::bail!("give --token-file, AIRDATA_TOKEN or --token"),
        };
        Ok(ServeOptions {
            token,
            record: record::RecordOptions {
                dir: self.record.clone(),
                serve_port: self.rerun_serve,
                flush_tick: None,
                no_compact: false,
            },
            crosscheck: station::CrossCheckConfig::default(),
            limits: station::StationLimits {
                max_vehicles: self.max_vehicles,
                max_time_jump_s: self.max_time_jump_s,
                confirm_jump_frames: self.confirm_jump_frames,
                max_estimate_lead_s: self.max_estimate_lead_s,
                max_history_points: self.max_history_points,
                min_replay_interval_s: self.min_replay_interval_s,
                max_queue: self.max_queue,
            },
            vehicles: self.vehicles.clone(),
        })
    }
}

/// Runs the station, its recorder and its API on a listener until `shutdown`; the
/// recordings are closed (flushed, footer written) before it returns.
pub async fn serve(
    session: zenoh::Session,
    listener: tokio::net::TcpListener,
    options: ServeOptions,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        !options.token.trim().is_empty(),
        "the bearer token is empty: give --token or AIRDATA_TOKEN (restarts need it)"
    );
    let mut station = station::Station::with_limits(options.crosscheck, options.limits);
    station.vehicles = options.vehicles.clone();
    tracing::info!(vehicles = %station.vehicles, "station follows");
    let mut recorder = record::Recorder::new(&options.record)?;
    recorder.report_to(station.recordings.clone());
    if let Some(uri) = recorder.live_uri() {
        println!("live Rerun stream: rerun --connect {uri}");
    }
    let mut recorder = record::RecorderThread::spawn(recorder)?;
    let app = api::app(api::AppState::new(
        station.clone(),
        Some(session.clone()),
        &options.token,
    ))
    .into_make_service_with_connect_info::<std::net::SocketAddr>();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut rx1 = stop_rx.clone();
    let mut rx2 = stop_rx;
    let st = station.clone();
    let s2 = session.clone();
    let station_task = tokio::spawn(async move {
        let r = station::run_station_with(&s2, st, &mut recorder, async move {
            let _ = rx1.changed().await;
        })
        .await;
        recorder.close_all();
        r
    });
    tokio::spawn(async move {
        shutdown.await;
        let _ = stop_tx.send(true);
    });
    axum::serve(listener, app)
        .with_graceful_shutdown(async move {
            let _ = rx2.changed().await;
        })
        .await?;
    station_task
        .await
        .map_err(|e| anyhow::anyhow!("station task: {e}"))?
        .map_err(|e| anyhow::anyhow!("station: {e}"))?;
    Ok(())
}

/// Arguments of `ground demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// HTTP address of the API.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// Number of simulated vehicles.
    #[arg(long, default_value_t = 2)]
    pub vehicles: usize,
    /// Scenario the vehicles fly (each with its own seed).
    #[arg(long, default_value = "wenz2016")]
    pub scenario: String,
    /// Bearer token of the API's mutating endpoints.
    #[arg(long, default_value = "demo")]
    pub token: String,
    /// Directory of the Rerun recordings (one .rrd per vehicle per flight).
    #[arg(long, default_value = "recordings")]
    pub record: std::path::PathBuf,
    /// Do not write recordings.
    #[arg(long)]
    pub no_record: bool,
    /// Also serve the recordings live to a Rerun viewer on this port.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "9876")]
    pub rerun_serve: Option<u16>,
    /// Flight duration of each vehicle, s (default: the scenario's).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

/// `ground demo`: one process, no external server: an embedded Zenoh session (peer,
/// multicast off, no listener), simulated vehicles running the onboard pipeline at real
/// time, the station and its API. Runs until `shutdown` or until the flights end.
pub async fn demo(
    args: &DemoArgs,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let mut config = zenoh::Config::default();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    config
        .insert_json5("listen/endpoints", "[]")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot open the embedded zenoh session: {e}"))?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut nodes = Vec::new();
    for k in 0..args.vehicles.max(1) {
        let source = onboard::node::Source::open(&onboard::node::SourceSpec::Sim {
            scenario: args.scenario.clone(),
            options: airdata::sim::SimOptions {
                seed: Some(k as u64 + 1),
                duration_s: args.duration_s,
                ..Default::default()
            },
        })?;
        let cfg = onboard::node::NodeConfig::new(&format!("sim-{}", k + 1));
        let s = session.clone();
        let mut rx = stop_rx.clone();
        nodes.push(tokio::spawn(async move {
            onboard::node::run_node(&s, source, cfg, async move {
                let _ = rx.changed().await;
            })
            .await
        }));
    }
    let mut rx = stop_rx.clone();
    let options = ServeOptions {
        token: args.token.clone(),
        record: record::RecordOptions {
            dir: (!args.no_record).then(|| args.record.clone()),
            serve_port: args.rerun_serve,
            flush_tick: None,
            no_compact: false,
        },
        crosscheck: station::CrossCheckConfig::default(),
        limits: station::StationLimits::default(),
        vehicles: airdata::keys::VehiclePattern::all(),
    };
    let server = tokio::spawn(serve(session.clone(), listener, options, async move {
        let _ = rx.changed().await;
    }));
    tokio::spawn(async move {
        shutdown.await;
        let _ = stop_tx.send(true);
    });
    for n in nodes {
        match n.await {
            Ok(Ok(report)) => tracing::info!(
                frames = report.frames_published,
                "vehicle finished its flight"
            ),
            Ok(Err(e)) => tracing::error!("vehicle stopped: {e}"),
            Err(e) => tracing::error!("vehicle task: {e}"),
        }
    }
    server
        .await
        .map_err(|e| anyhow::anyhow!("server task: {e}"))??;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("closing zenoh: {e}"))?;
    Ok(())
}
