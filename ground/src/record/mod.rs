//! Rerun recordings of what the station receives: one `.rrd` file per vehicle per flight,
//! written as data arrives, optionally also served live to a Rerun viewer over gRPC.
//!
//! A flight starts when the station first hears of a vehicle (its liveliness token or its
//! first sample) and ends [`LOST_GRACE`] after the vehicle is lost (samples still in flight
//! when the token went away land in the same file); a vehicle that comes back starts a new
//! flight and a new file. Files are named `<vehicle>_<UTC start, YYYYMMDDTHHMMSSZ>.rrd`, so
//! a directory listing sorts each vehicle's flights by time.
//!
//! The time series are buffered per entity in columns and sent as one chunk per entity
//! once their oldest sample has waited the flush tick ([`FLUSH_TICK`], 1 s, up to 50
//! flights recorded at once, growing with more up to 8 s, each flight waiting 0.75-1.25 of
//! it; `columns`); the text lines go through the SDK's batcher, which flushes every
//! [`FLUSH_TICK`]. The file sink (`sink`: encoded on the stream's own thread, no writer
//! thread per file) writes every chunk at once, so a crash of the ground loses
//! at most about the last tick; a file whose writer died has no footer but stays readable
//! (the Rerun viewer and [`summarize`] read it). Streaming writes many small chunks (about
//! 120 kB/s per vehicle), without the footer's manifest when the file is to be compacted;
//! when the flight ends the file is compacted in the background ([`compact`]: chunks
//! merged, footer written, about 46 kB/s of flight) and replaced once the compacted copy is
//! complete. The recorder runs on its own thread
//! ([`RecorderThread`]) in `ground serve`.
//!
//! # Entity layout
//!
//! Angles in degrees (this is the user's edge), everything else SI; NED world, FRD body.
//!
//! | entity | archetype | series |
//! |---|---|---|
//! | `/sensors/accel_body_mps2` | Scalars | x, y, z (every received raw frame) |
//! | `/sensors/gyro_body_degps` | Scalars | p, q, r |
//! | `/sensors/attitude_deg` | Scalars | roll, pitch, yaw |
//! | `/sensors/alt_m` | Scalars | altitude |
//! | `/sensors/pitot_mps` | Scalars | pitot reading (when a new one arrived) |
//! | `/sensors/gnss_vel_ned_mps` | Scalars | north, east, down (new fixes) |
//! | `/sensors/controls` | Scalars | aileron, elevator, rudder (deg), throttle (0..1) |
//! | `/airdata/alpha_deg/<estimator>` | Scalars | value, value - 2 sigma, value + 2 sigma |
//! | `/airdata/beta_deg/<estimator>` | Scalars | value, value - 2 sigma, value + 2 sigma |
//! | `/airdata/airspeed_mps/<estimator>` | Scalars | value, value - 2 sigma, value + 2 sigma |
//! | `/airdata/stall_margin_deg/<estimator>` | Scalars | margin, margin - 3 sigma (aircraft with a known stall angle) |
//! | `/wind/steady_ned_mps/<estimator>` | Scalars | north, east, down |
//! | `/wind/turbulent_ned_mps/<estimator>` | Scalars | north, east, down |
//! | `/world/wind/<estimator>/steady` | Arrows3D | steady wind from the origin, m/s |
//! | `/world/wind/<estimator>/turbulent` | Arrows3D | gust, from the tip of the steady arrow |
//! | `/crosscheck/<estimator>` | Scalars | onboard - ground: alpha, beta (deg), airspeed, wind N/E/D (m/s) |
//! | `/airdata/sources/<estimator>` | TextLog | the recommended estimate's source per quantity, when it changes |
//! | `/airdata/pitot/<estimator>` | TextLog | the pitot's health by the recommended estimate's monitor, when it changes (warning when failed) |
//! | `/alarms` | TextLog | cross-check alarms (WARN) |
//! | `/events` | TextLog | flight start, vehicle lost, unrecovered gaps (INFO/WARN) |
//!
//! The estimates are the onboard ones (what the crew saw); the cross-check series is
//! logged at every compared estimate. `/world` is NED (`ViewCoordinates::FRD`: x north,
//! y east, z down). Timelines: `flight_time` (the vehicle's sensor time, s) and
//! `wall_clock` (when the ground received it). The recording carries a blueprint (air data
//! time series, the wind in 3-D, stall margin, sensors, alarms) so it opens on these views.

mod blueprint;
mod columns;
mod file;
mod sink;
#[cfg(test)]
mod tests;
mod text;
mod worker;

pub use file::{
    compact, record_diagnosis, recover, repair, summarize, verify, RecordingSummary, Recovered,
    Verification,
};
pub use worker::{RecorderThread, QUEUE as RECORDER_QUEUE};

use blueprint::{activate, flight_blueprint};
use columns::{Columns, Stamp};
use file::{check_writable, marker, safe_name, utc_stamp};
use sink::InlineFileSink;

use crate::station::{
    differences, Compared, Observation, RecordingBoard, RecordingState, StationObserver, QUANTITIES,
};
use airdata::estimators::recommended::Sources;
use airdata::estimators::{stall_margin, Estimate, SensorFrame};
use airdata::health::monitor::PitotVerdict;
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, SystemTime};

/// Longest time data waits in the SDK's batcher before it is written.
pub const FLUSH_TICK: Duration = Duration::from_secs(1);

/// How long a lost vehicle's recording stays open for samples still in flight.
pub const LOST_GRACE: Duration = Duration::from_secs(3);

/// The Rerun application id of the recordings.
pub const APPLICATION_ID: &str = "airdata";

/// Recording errors.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The recording directory could not be created.
    #[error("cannot create or write to the recording directory {path}: {source}")]
    CreateDir {
        /// Directory.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The SDK refused to open a recording.
    #[error("cannot open the recording {path}: {message}")]
    Open {
        /// File.
        path: PathBuf,
        /// Cause.
        message: String,
    },
    /// The live gRPC server could not start.
    #[error("cannot serve recordings on {addr}: {message}")]
    Serve {
        /// Address.
        addr: String,
        /// Cause.
        message: String,
    },
    /// A recording could not be read back.
    #[error("cannot read the recording {path}: {message}")]
    Read {
        /// File.
        path: PathBuf,
        /// Cause.
        message: String,
    },
}

/// Where recordings go.
#[derive(Debug, Clone, Default)]
pub struct RecordOptions {
    /// Directory of the `.rrd` files (`None`: no files).
    pub dir: Option<PathBuf>,
    /// Also serve the recordings live over gRPC on this port of 127.0.0.1 (`None`: no).
    pub serve_port: Option<u16>,
    /// Longest time data waits in the SDK's batcher (`None`: [`FLUSH_TICK`]).
    pub flush_tick: Option<Duration>,
    /// Keep the files as streamed instead of compacting them when the flight ends.
    pub no_compact: bool,
}

/// The live server, shared by every vehicle's recording stream (one server, one recording
/// per vehicle in the viewer).
struct SharedSink(Arc<rerun::grpc_server::GrpcServerSink>);

impl rerun::sink::LogSink for SharedSink {
    fn send(&self, msg: rerun::log::LogMsg) {
        self.0.send(msg);
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), rerun::sink::SinkFlushError> {
        self.0.flush_blocking(timeout)
    }
}

struct Flight {
    rec: RecordingStream,
    /// The time series not sent yet.
    cols: Columns,
    path: Option<PathBuf>,
    /// The file's first write error, when writing it failed.
    write_error: sink::WriteError,
    alpha_stall_rad: Option<f64>,
    /// Whether the vehicle's configuration (its aircraft) has arrived.
    aircraft_known: bool,
    /// Estimates that came before the configuration: their stall margin is logged when it
    /// arrives (at most [`MAX_BEFORE_CONFIG`]; more are counted in `before_config_over`).
    before_config: Vec<(String, Estimate)>,
    before_config_over: u64,
    /// The last recorded sources per estimator (only the estimator names of the wire: bounded).
    sources: BTreeMap<String, Sources>,
    /// The last recorded pitot health per estimator (bounded as `sources`).
    pitot: BTreeMap<String, PitotVerdict>,
    /// When the vehicle was lost (the file closes [`LOST_GRACE`] later).
    lost_at: Option<std::time::Instant>,
}

/// Estimates held per flight until its aircraft (stall angle) is known.
const MAX_BEFORE_CONFIG: usize = 4096;

impl Flight {
    /// Keeps an estimate that arrived before the aircraft, for its stall margin.
    fn hold_until_aircraft(&mut self, name: &str, e: &Estimate) {
        if self.aircraft_known {
            return;
        }
        if self.before_config.len() < MAX_BEFORE_CONFIG {
            self.before_config.push((name.to_string(), *e));
        } else {
            self.before_config_over += 1;
        }
    }

    /// The aircraft is known: logs the stall margin of the estimates that came before it.
    fn aircraft_arrived(&mut self, alpha_stall_rad: Option<f64>) {
        self.alpha_stall_rad = alpha_stall_rad;
        self.aircraft_known = true;
        let held = std::mem::take(&mut self.before_config);
        if let Some(stall) = alpha_stall_rad {
            let wall_clock_s = wall_secs(SystemTime::now());
            for (name, e) in &held {
                let at = Stamp {
                    flight_time_s: e.t_s,
                    wall_clock_s,
                };
                if let Some((series, _)) = self.cols.estimator(name) {
                    push_stall_margin(series, at, stall, e);
                }
            }
            self.cols.touched();
        }
        if self.before_config_over > 0 {
            tracing::warn!(
                over = self.before_config_over,
                "estimates before the aircraft was known beyond {MAX_BEFORE_CONFIG}: no stall margin recorded for them"
            );
        }
    }

    /// Buffers a raw frame's series.
    fn frame(&mut self, f: &SensorFrame, received: SystemTime) {
        let at = stamp(f.t_s, received);
        let s = &mut self.cols.sensors;
        let (a, g) = (f.acc_body_mps2, f.gyro_body_radps);
        s.accel.push(at, &[a.x, a.y, a.z]);
        s.gyro.push(at, &[g.x, g.y, g.z].map(f64::to_degrees));
        s.attitude.push(at, &f.euler_rad.map(f64::to_degrees));
        s.alt.push(at, &[f.alt_m]);
        if let Some(p) = f.pitot_mps {
            s.pitot.push(at, &[p]);
        }
        if let Some(v) = f.gnss_vel_ned_mps {
            s.gnss_vel.push(at, &[v.x, v.y, v.z]);
        }
        if let Some(c) = f.controls {
            let deg = f64::to_degrees;
            let values = [
                deg(c.aileron_rad),
                deg(c.elevator_rad),
                deg(c.rudder_rad),
                c.throttle,
            ];
            s.controls.push(at, &values);
        }
        self.cols.touched();
    }

    /// Buffers an onboard estimate's series (and its cross-check against the ground's);
    /// names the estimator's series on its first estimate.
    fn estimate(
        &mut self,
        name: &str,
        e: &Estimate,
        ground: Option<&Compared>,
        received: SystemTime,
    ) {
        let at = stamp(e.t_s, received);
        let stall = self.alpha_stall_rad;
        let Some((s, first)) = self.cols.estimator(name) else {
            return;
        };
        if first {
            name_estimator(&self.rec, name);
        }
        let deg = f64::to_degrees;
        s.alpha.push(
            at,
            &with_band(deg(e.alpha_rad.value), deg(e.alpha_rad.sigma)),
        );
        s.beta
            .push(at, &with_band(deg(e.beta_rad.value), deg(e.beta_rad.sigma)));
        s.airspeed
            .push(at, &with_band(e.airspeed_mps.value, e.airspeed_mps.sigma));
        if let Some(stall) = stall {
            push_stall_margin(s, at, stall, e);
        }
        let steady = e.wind_steady_ned_mps.map(|u| u.value);
        let turb = e.wind_turb_ned_mps.map(|u| u.value);
        s.wind_steady.push(at, &steady);
        s.wind_turbulent.push(at, &turb);
        s.arrow_steady.push(at, &steady);
        let [n, e_, d] = steady;
        s.arrow_turbulent
            .push(at, &[turb[0], turb[1], turb[2], n, e_, d]);
        if let Some(g) = ground {
            s.crosscheck.push(at, &differences(&Compared::of(e), g));
        }
        self.cols.touched();
    }

    /// Sends the buffered series when they are due.
    fn flush_due(&mut self, tick: Duration) {
        if self.cols.due(tick) {
            self.cols.send_all(&self.rec);
        }
    }
}

/// Names an estimator's series (static), and labels its steady wind arrow.
fn name_estimator(rec: &RecordingStream, name: &str) {
    for q in ["alpha_deg", "beta_deg", "airspeed_mps"] {
        names(
            rec,
            &format!("/airdata/{q}/{name}"),
            &[name, "-2 sigma", "+2 sigma"],
        );
    }
    names(
        rec,
        &format!("/airdata/stall_margin_deg/{name}"),
        &[name, "-3 sigma"],
    );
    for w in ["steady", "turbulent"] {
        names(
            rec,
            &format!("/wind/{w}_ned_mps/{name}"),
            &["north", "east", "down"],
        );
    }
    names(rec, &format!("/crosscheck/{name}"), &QUANTITIES);
    let _ = rec.log_static(
        format!("/world/wind/{name}/steady"),
        &rerun::Arrows3D::update_fields().with_labels([format!("{name} steady")]),
    );
}

/// One line of the flight's `/events` log.
fn event(rec: &RecordingStream, text: String, level: &str) {
    let _ = rec.log("/events", &rerun::TextLog::new(text).with_level(level));
}

fn push_stall_margin(
    series: &mut columns::EstimatorSeries,
    at: Stamp,
    alpha_stall_rad: f64,
    e: &Estimate,
) {
    let m = stall_margin(alpha_stall_rad, e);
    let deg = f64::to_degrees;
    series
        .stall_margin
        .push(at, &[deg(m.margin_rad), deg(m.lower_3sigma_rad)]);
}

/// Records every vehicle's flights; the station calls it for each observation.
pub struct Recorder {
    dir: Option<PathBuf>,
    flush_tick: Duration,
    compact: bool,
    compactions: Vec<std::thread::JoinHandle<()>>,
    live: Option<Arc<rerun::grpc_server::GrpcServerSink>>,
    flights: BTreeMap<String, Flight>,
    /// Files written so far (closed and open), in order of creation.
    files: Vec<PathBuf>,
    /// Where the API sees each vehicle's recording state.
    board: RecordingBoard,
    /// Vehicles whose recording could not be opened, and when it was last tried.
    failed: BTreeMap<String, std::time::Instant>,
    /// Flights opened so far (each flight's share of the flush tick, `columns::phase`).
    opened: u64,
}

/// How long after a recording failed to open it is tried again.
const RETRY_OPEN: Duration = Duration::from_secs(10);

/// Sets a vehicle's recording state on the board.
fn post(
    board: &RecordingBoard,
    vehicle: &str,
    state: &'static str,
    path: Option<&PathBuf>,
    error: Option<String>,
) {
    if let Ok(mut b) = board.lock() {
        b.insert(
            vehicle.to_string(),
            RecordingState {
                state,
                path: path.map(|p| p.display().to_string()),
                error,
            },
        );
    }
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("dir", &self.dir)
            .field("live", &self.live.is_some())
            .field("flights", &self.flights.keys().collect::<Vec<_>>())
            .finish()
    }
}

fn names(rec: &RecordingStream, path: &str, names: &[&str]) {
    let _ = rec.log_static(
        path,
        &rerun::SeriesLines::new().with_names(names.iter().copied()),
    );
}

/// Seconds since the Unix epoch.
fn wall_secs(t: SystemTime) -> f64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

fn set_wall_time(rec: &RecordingStream, now: SystemTime) {
    rec.set_timestamp_secs_since_epoch("wall_clock", wall_secs(now));
}

/// Both timelines of a sample of sensor time `t_s` received at `received`.
fn stamp(t_s: f64, received: SystemTime) -> Stamp {
    Stamp {
        flight_time_s: t_s,
        wall_clock_s: wall_secs(received),
    }
}

/// Sets both timelines for what follows on this thread.
fn at(rec: &RecordingStream, t_s: f64, received: SystemTime) {
    rec.set_duration_secs("flight_time", t_s);
    set_wall_time(rec, received);
}

fn with_band(value: f64, sigma: f64) -> [f64; 3] {
    [value, value - 2.0 * sigma, value + 2.0 * sigma]
}

impl Recorder {
    /// A recorder; checks that the directory can be written to and repairs the recordings
    /// a crash left open there; starts the live server when asked.
    pub fn new(options: &RecordOptions) -> Result<Self, RecordError> {
        if let Some(dir) = &options.dir {
            std::fs::create_dir_all(dir).map_err(|source| RecordError::CreateDir {
                path: dir.clone(),
                source,
            })?;
            check_writable(dir)?;
            for r in recover(dir)? {
                match r.result {
                    Ok(v) => tracing::warn!(
                        path = ?r.path,
                        messages = v.messages,
                        stopped_at = ?v.error,
                        "a recording cut short by a crash was repaired"
                    ),
                    Err(e) => tracing::error!("{e}"),
                }
            }
        }
        let live = match options.serve_port {
            None => None,
            Some(port) => {
                let sink = rerun::grpc_server::GrpcServerSink::new(
                    "127.0.0.1",
                    port,
                    rerun::ServerOptions::default(),
                )
                .map_err(|e| RecordError::Serve {
                    addr: format!("127.0.0.1:{port}"),
                    message: e.to_string(),
                })?;
                Some(Arc::new(sink))
            }
        };
        Ok(Self {
            dir: options.dir.clone(),
            flush_tick: options.flush_tick.unwrap_or(FLUSH_TICK),
            compact: !options.no_compact,
            compactions: Vec::new(),
            live,
            flights: BTreeMap::new(),
            files: Vec::new(),
            board: RecordingBoard::default(),
            failed: BTreeMap::new(),
            opened: 0,
        })
    }

    /// Reports each vehicle's recording state on `board` (the station's, for the API).
    pub fn report_to(&mut self, board: RecordingBoard) {
        self.board = board;
    }

    /// The address a viewer connects to (`rerun --connect <this>`), when serving live.
    pub fn live_uri(&self) -> Option<String> {
        self.live.as_ref().map(|s| s.uri().to_string())
    }

    /// The flush tick now: it grows with the flights recorded at once (`columns::flush_tick`).
    fn tick_now(&self) -> Duration {
        columns::flush_tick(self.flush_tick, self.flights.len())
    }

    /// Every file started so far.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    fn open(&mut self, vehicle: &str) -> Result<(), RecordError> {
        if self.flights.contains_key(vehicle) || (self.dir.is_none() && self.live.is_none()) {
            return Ok(());
        }
        let now = SystemTime::now();
        let stamp = utc_stamp(now);
        let path = self.dir.as_ref().map(|d| {
            let base = format!("{}_{stamp}", safe_name(vehicle));
            let mut p = d.join(format!("{base}.rrd"));
            let mut k = 2;
            while p.exists() {
                p = d.join(format!("{base}_{k}.rrd"));
                k += 1;
            }
            p
        });
        let err = |message: String| RecordError::Open {
            path: path.clone().unwrap_or_else(|| PathBuf::from("<live>")),
            message,
        };
        let builder = RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_id(format!("{vehicle}-{stamp}"))
            .recording_name(format!("{vehicle} {stamp}"))
            .batcher_config(rerun::log::ChunkBatcherConfig {
                flush_tick: self.flush_tick,
                ..Default::default()
            });
        let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
        let mut write_error = sink::WriteError::default();
        if let Some(p) = &path {
            // (without the footer's chunk manifest when the file is compacted at the end:
            // compaction writes it, and building it while streaming held memory all flight
            // long and cost 135 -> 120 % of a loaded ground's CPU at 100 vehicles, session 16)
            let file = InlineFileSink::create(p, !self.compact).map_err(err)?;
            write_error = file.error();
            sinks.push(Box::new(file));
            // "being written": a recording found with its marker after a crash is repaired
            std::fs::File::create(marker(p)).map_err(|e| err(format!("marker: {e}")))?;
            self.files.push(p.clone());
        }
        if let Some(live) = &self.live {
            sinks.push(Box::new(SharedSink(live.clone())));
        }
        // (made with its sinks: `set_sinks` on a made stream waits for its batcher thread to
        // flush, 5 ms per flight on a loaded ground, where opening 200 flights at once
        // stalled the recorder for a second)
        let rec = builder.set_sinks(sinks).map_err(|e| {
            // (no stream: the file and its marker made for it go, not left empty)
            if let Some(p) = &path {
                self.files.retain(|f| f != p);
                for f in [marker(p), p.clone()] {
                    if let Err(e) = std::fs::remove_file(&f) {
                        tracing::warn!(path = ?f, "removing an unused recording file: {e}");
                    }
                }
            }
            err(e.to_string())
        })?;
        // the SDK's `log_time` would duplicate `wall_clock`
        rec.set_log_time_enabled(false);
        let (msgs, cmd) = flight_blueprint().map_err(err)?;
        rec.send_blueprint(msgs.clone(), cmd.clone());
        let _ = rec.log_static("/world", &rerun::ViewCoordinates::FRD());
        names(&rec, "/sensors/accel_body_mps2", &["x", "y", "z"]);
        names(&rec, "/sensors/gyro_body_degps", &["p", "q", "r"]);
        names(&rec, "/sensors/attitude_deg", &["roll", "pitch", "yaw"]);
        names(
            &rec,
            "/sensors/gnss_vel_ned_mps",
            &["north", "east", "down"],
        );
        names(
            &rec,
            "/sensors/controls",
            &["aileron_deg", "elevator_deg", "rudder_deg", "throttle"],
        );
        set_wall_time(&rec, now);
        event(
            &rec,
            format!("flight of {vehicle} starts ({stamp})"),
            rerun::TextLogLevel::INFO,
        );
        tracing::info!(vehicle, path = ?path, "recording started");
        post(&self.board, vehicle, "recording", path.as_ref(), None);
        self.opened += 1;
        self.flights.insert(
            vehicle.to_string(),
            Flight {
                rec,
                cols: Columns::with_phase(columns::phase(self.opened)),
                path,
                write_error,
                alpha_stall_rad: None,
                aircraft_known: false,
                before_config: Vec::new(),
                before_config_over: 0,
                sources: Default::default(),
                pitot: Default::default(),
                lost_at: None,
            },
        );
        Ok(())
    }

    /// Ends a vehicle's flight: flushes and closes its file.
    pub fn close(&mut self, vehicle: &str) {
        if let Some(mut f) = self.flights.remove(vehicle) {
            f.cols.send_all(&f.rec);
            set_wall_time(&f.rec, SystemTime::now());
            event(
                &f.rec,
                format!("recording of {vehicle} ends"),
                rerun::TextLogLevel::INFO,
            );
            if let Err(e) = f.rec.flush_blocking() {
                tracing::warn!(vehicle, "flushing the recording: {e}");
            }
            // dropping the stream finalizes the file (footer)
            drop(f.rec);
            let write_error = f
                .write_error
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .clone();
            // (a file that failed keeps its marker for `ground repair`, and is not compacted:
            // a compaction's own failure would then report it closed)
            let mut failed = false;
            if let Some(p) = &f.path {
                let problem = match write_error {
                    Some(e) => Some(format!("written incompletely: {e}")),
                    None => std::fs::File::open(p)
                        .and_then(|file| file.sync_all())
                        .err()
                        .map(|e| format!("not synced to the disk: {e}")),
                };
                match problem {
                    None => {
                        if let Err(e) = std::fs::remove_file(marker(p)) {
                            tracing::warn!(?p, "removing the recording's marker: {e}");
                        }
                        post(&self.board, vehicle, "closed", Some(p), None);
                    }
                    Some(e) => {
                        tracing::error!(?p, "the recording may be incomplete: {e}");
                        post(&self.board, vehicle, "failed", Some(p), Some(e));
                        failed = true;
                    }
                }
            } else {
                post(&self.board, vehicle, "closed", None, None);
            }
            tracing::info!(vehicle, path = ?f.path, "recording closed");
            // compactions that have finished are joined (their threads released)
            let (done, running) = std::mem::take(&mut self.compactions)
                .into_iter()
                .partition::<Vec<_>, _>(|h| h.is_finished());
            self.compactions = running;
            for h in done {
                if h.join().is_err() {
                    tracing::error!("a compaction thread panicked");
                }
            }
            if let (true, false, Some(path)) = (self.compact, failed, f.path) {
                let (board, v) = (self.board.clone(), vehicle.to_string());
                self.compactions
                    .push(std::thread::spawn(move || match compact(&path) {
                        Ok((before, after)) => tracing::info!(
                            ?path,
                            before_bytes = before,
                            after_bytes = after,
                            "recording compacted"
                        ),
                        Err(e) => {
                            tracing::warn!("{e} (the streamed file is kept as it is)");
                            let e = format!("{e} (complete, not compacted)");
                            post(&board, &v, "closed", Some(&path), Some(e));
                        }
                    }));
            }
        }
    }

    /// Ends every flight and waits for the files to be compacted.
    pub fn close_all(&mut self) {
        let vs: Vec<String> = self.flights.keys().cloned().collect();
        for v in vs {
            self.close(&v);
        }
        for h in self.compactions.drain(..) {
            let _ = h.join();
        }
    }
}

impl StationObserver for Recorder {
    fn tick(&mut self) {
        let tick = self.tick_now();
        for f in self.flights.values_mut() {
            f.flush_due(tick);
        }
        let done: Vec<String> = self
            .flights
            .iter()
            .filter(|(_, f)| f.lost_at.is_some_and(|t| t.elapsed() >= LOST_GRACE))
            .map(|(v, _)| v.clone())
            .collect();
        for v in done {
            self.close(&v);
        }
    }

    fn observe(&mut self, o: &Observation) {
        self.observe_at(o, SystemTime::now());
    }
}

impl Recorder {
    /// One observation, which the ground received at `received` (the `wall_clock` of what
    /// it records).
    pub fn observe_at(&mut self, o: &Observation, received: SystemTime) {
        let vehicle = o.vehicle();
        match o {
            Observation::Forgotten { .. } => {
                self.close(vehicle);
                self.failed.remove(vehicle);
                if let Ok(mut b) = self.board.lock() {
                    b.remove(vehicle);
                }
                return;
            }
            Observation::Alive { alive: false, .. } => {
                if let Some(f) = self.flights.get_mut(vehicle) {
                    f.lost_at.get_or_insert_with(std::time::Instant::now);
                    set_wall_time(&f.rec, received);
                    event(&f.rec, format!("{vehicle} lost"), rerun::TextLogLevel::WARN);
                }
                return;
            }
            // back after a loss: a new flight
            Observation::Alive { alive: true, .. }
                if self
                    .flights
                    .get(vehicle)
                    .is_some_and(|f| f.lost_at.is_some()) =>
            {
                self.close(vehicle);
            }
            _ => {}
        }
        if self
            .failed
            .get(vehicle)
            .is_some_and(|t| t.elapsed() < RETRY_OPEN)
        {
            return;
        }
        if let Err(e) = self.open(vehicle) {
            tracing::error!("{e} (tried again in {RETRY_OPEN:?})");
            let path = match &e {
                RecordError::Open { path, .. } => Some(path.clone()),
                _ => None,
            };
            post(
                &self.board,
                vehicle,
                "failed",
                path.as_ref(),
                Some(e.to_string()),
            );
            self.failed
                .insert(vehicle.to_string(), std::time::Instant::now());
            return;
        }
        self.failed.remove(vehicle);
        let tick = self.tick_now();
        let Some(flight) = self.flights.get_mut(vehicle) else {
            return;
        };
        match o {
            Observation::Alive { .. } => {}
            Observation::Aircraft {
                alpha_stall_rad, ..
            } => flight.aircraft_arrived(*alpha_stall_rad),
            Observation::Frame { frame, .. } => flight.frame(frame, received),
            Observation::Estimate {
                name,
                onboard,
                ground,
                ..
            } => {
                flight.hold_until_aircraft(name, onboard);
                if let Some(s) = onboard.sources {
                    if flight.sources.insert(name.to_string(), s) != Some(s) {
                        text::log_sources(&flight.rec, name, onboard.t_s, received, s);
                    }
                }
                if let Some(p) = onboard.pitot {
                    if flight.pitot.insert(name.to_string(), p) != Some(p) {
                        text::log_pitot(&flight.rec, name, onboard.t_s, received, &p);
                    }
                }
                flight.estimate(name, onboard, ground.as_ref(), received);
            }
            Observation::Alarm { alarm } => {
                let rec = flight.rec.clone();
                at(&rec, alarm.since_t_s, received);
                let _ = rec.log(
                    "/alarms",
                    &rerun::TextLog::new(text::alarm_text(alarm))
                        .with_level(rerun::TextLogLevel::WARN),
                );
            }
            Observation::Gap { missed, t_s, .. } => {
                let rec = flight.rec.clone();
                if let Some(t) = t_s {
                    at(&rec, *t, received);
                }
                event(
                    &rec,
                    format!("{missed} raw frames lost and not recovered: cross-check suspended"),
                    rerun::TextLogLevel::WARN,
                );
            }
            Observation::Forgotten { .. } => {}
            Observation::End {
                end,
                frames_received,
                ..
            } => {
                let rec = flight.rec.clone();
                at(&rec, end.t_s, received);
                event(
                    &rec,
                    format!(
                        "end of flight {} ({}): {} raw frames and {} estimates published, {frames_received} frames received by then",
                        end.flight, end.reason, end.frames_published, end.estimates_published
                    ),
                    rerun::TextLogLevel::INFO,
                );
            }
        }
        flight.flush_due(tick);
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.close_all();
    }
}
