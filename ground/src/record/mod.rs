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
//! | `/crosscheck/<estimator>` | Scalars | onboard - ground: alpha, beta (deg), airspeed, wind N/E/D (m/s); an estimate held until its frame ran in the ground copy (before the configuration, or ahead of its frame) at its own flight time once compared |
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

mod flight;

use blueprint::{activate, flight_blueprint};
use columns::Columns;
use file::{check_writable, marker, safe_name, utc_stamp};
use flight::{at, event, names, set_wall_time, Flight};
use sink::InlineFileSink;

use crate::station::{Observation, RecordingBoard, RecordingState, StationObserver};
use rerun::RecordingStreamBuilder;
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
            Observation::LateComparison {
                name,
                t_s,
                onboard,
                ground,
                ..
            } => flight.late_comparison(name, *t_s, onboard, ground, received),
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
