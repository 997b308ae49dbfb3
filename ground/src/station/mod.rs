//! The cross-checking ground station core: subscribes to every vehicle's raw frames,
//! estimates and status (one subscription per kind, from the start), follows vehicles
//! through liveliness, re-runs the estimators on the received raw stream and compares its
//! estimates with the onboard ones.
//!
//! A cross-check only compares estimates computed from the same data: the ground copy of an
//! estimator runs on exactly the frames the vehicle published (the wire carries them after
//! the rounding the onboard estimators also see), and follows the onboard restarts at the
//! frame where they happened (each estimate carries the time its epoch started). A gap in
//! the raw stream that the advanced subscriber could not recover suspends the vehicle's
//! cross-check until the next onboard restart brings both copies back to the same state.

mod ask;
mod core;
mod limits;
mod link;
mod load;
mod reseq;
#[cfg(test)]
mod tests;
mod vehicle;

pub(crate) use ask::{is_zenoh_timeout, CONTROL_PRIORITY};
pub use limits::{StationLimits, DEFAULT_MAX_VEHICLES};
pub use link::{run_station, run_station_with};
pub use load::{LoadSecond, WorkLoad};
pub use vehicle::VehicleState;

use airdata::estimators::recommended::Sources;
use airdata::estimators::{AircraftInfo, Estimate, SensorFrame, Uncertain};
use airdata::health::monitor::PitotVerdict;
use airdata::protocol::{self, EndAck, EndOfFlight, FlightId, Status};
use airdata::{keys, wire};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// Why the station or one of its requests failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StationError {
    /// Zenoh refused a declaration.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A thread panicked while holding the state.
    #[error("station state poisoned")]
    Poisoned,
    /// No such vehicle.
    #[error("unknown vehicle '{0}'")]
    UnknownVehicle(String),
    /// The vehicle has no ground copy (its configuration has not arrived).
    #[error("vehicle '{0}' has no ground copy yet")]
    NoGroundCopy(String),
    /// The ground copy runs no such estimator.
    #[error("unknown estimator '{0}'")]
    UnknownEstimator(String),
}

/// Disagreement thresholds and the time a disagreement must last to raise an alarm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CrossCheckConfig {
    /// |AoA difference|, deg.
    pub alpha_deg: f64,
    /// |sideslip difference|, deg.
    pub beta_deg: f64,
    /// |airspeed difference|, m/s.
    pub airspeed_mps: f64,
    /// |wind difference| per axis, m/s.
    pub wind_mps: f64,
    /// A difference beyond its threshold for this long raises an alarm, s (flight time).
    pub persist_s: f64,
    /// Flight time of estimate history kept per vehicle for the API, s.
    pub history_s: f64,
}

impl Default for CrossCheckConfig {
    fn default() -> Self {
        Self {
            alpha_deg: 0.5,
            beta_deg: 1.0,
            airspeed_mps: 0.5,
            wind_mps: 0.5,
            persist_s: 2.0,
            history_s: 300.0,
        }
    }
}

impl CrossCheckConfig {
    /// The threshold of each of [`QUANTITIES`].
    pub fn thresholds(&self) -> [f64; 6] {
        let w = self.wind_mps;
        [self.alpha_deg, self.beta_deg, self.airspeed_mps, w, w, w]
    }
}

/// The quantities compared.
pub const QUANTITIES: [&str; 6] = ["alpha", "beta", "airspeed", "wind_n", "wind_e", "wind_d"];

/// An estimate as far as the cross-check compares it: what the ground copy keeps of each
/// frame's estimates (a whole [`Estimate`] is 576 bytes, and every frame adds one per
/// estimator: at 200 vehicles the ground's largest copies and most of its memory).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Compared {
    /// AoA, rad.
    pub alpha_rad: f64,
    /// Sideslip, rad.
    pub beta_rad: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Wind (steady + turbulent), NED, m/s.
    pub wind_ned_mps: [f64; 3],
}

impl Compared {
    /// The compared quantities of an estimate.
    pub fn of(e: &Estimate) -> Self {
        Self {
            alpha_rad: e.alpha_rad.value,
            beta_rad: e.beta_rad.value,
            airspeed_mps: e.airspeed_mps.value,
            wind_ned_mps: e.wind_ned_mps(),
        }
    }
}

/// Onboard minus ground, per quantity of [`QUANTITIES`], in the thresholds' units (deg for
/// the angles, m/s): the one definition of a cross-check difference, used by the station's
/// alarms, the API and the recordings.
pub fn differences(onboard: &Compared, ground: &Compared) -> [f64; 6] {
    let (wa, wb) = (onboard.wind_ned_mps, ground.wind_ned_mps);
    [
        (onboard.alpha_rad - ground.alpha_rad).to_degrees(),
        (onboard.beta_rad - ground.beta_rad).to_degrees(),
        onboard.airspeed_mps - ground.airspeed_mps,
        wa[0] - wb[0],
        wa[1] - wb[1],
        wa[2] - wb[2],
    ]
}

/// What an alarm is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum AlarmKind {
    /// A named estimator and quantity disagreeing between onboard and ground.
    Crosscheck,
    /// The onboard airspeed monitor declared the pitot failed (the airspeed is synthetic).
    Pitot,
}

/// An alarm: a cross-check disagreement or a failed pitot.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Alarm {
    /// Vehicle id.
    pub vehicle: String,
    /// What it is about.
    pub kind: AlarmKind,
    /// Estimator name.
    pub estimator: String,
    /// Quantity (one of [`QUANTITIES`]).
    pub quantity: String,
    /// Flight time the disagreement or failure started, s.
    pub since_t_s: f64,
    /// Largest |difference| seen, in the quantity's unit (deg for angles); cross-check only.
    pub max_difference: Option<f64>,
    /// The threshold it exceeded; cross-check only.
    pub threshold: Option<f64>,
    /// The failed check (`stuck`, `drift`, ...); pitot only.
    pub reason: Option<String>,
    /// Whether it still holds.
    pub active: bool,
}

/// Cross-check state of one (estimator, quantity).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct CrossState {
    /// Estimates compared.
    pub compared: u64,
    /// Latest |difference|.
    pub last_difference: f64,
    /// Since when the threshold has been exceeded (flight time), if it is.
    pub exceeding_since_t_s: Option<f64>,
}

/// Something the station received or decided, as given to a [`StationObserver`] (the
/// recorder): decoded, with the ground copy's matching estimate.
// (an estimate is about 600 bytes: boxing it would allocate once per sample as well)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Observation {
    /// Liveliness token appeared or went away.
    Alive {
        /// Vehicle id.
        vehicle: String,
        /// Present.
        alive: bool,
    },
    /// The vehicle's configuration arrived.
    Aircraft {
        /// Vehicle id.
        vehicle: String,
        /// Stall angle of attack of its aircraft model, rad, when known.
        alpha_stall_rad: Option<f64>,
    },
    /// A raw frame.
    Frame {
        /// Vehicle id.
        vehicle: String,
        /// The frame.
        frame: SensorFrame,
    },
    /// An onboard estimate, with the ground copy's estimate of the same frame when they
    /// are comparable.
    Estimate {
        /// Vehicle id.
        vehicle: String,
        /// Estimator name.
        name: String,
        /// Onboard estimate.
        onboard: Estimate,
        /// Ground estimate of the same frame, same data.
        ground: Option<Compared>,
    },
    /// An onboard estimate held until the ground copy had run its frame (it came before the
    /// vehicle's configuration, or ahead of its frame on its own stream), compared now: its
    /// [`Observation::Estimate`] went out when it came, without the ground's.
    LateComparison {
        /// Vehicle id.
        vehicle: String,
        /// Estimator name.
        name: String,
        /// Flight time of the estimate's frame, s.
        t_s: f64,
        /// The onboard estimate's compared quantities.
        onboard: Compared,
        /// The ground copy's estimate of the same frame.
        ground: Compared,
    },
    /// A new alarm.
    Alarm {
        /// The alarm.
        alarm: Alarm,
    },
    /// The vehicle's end-of-flight message.
    End {
        /// Vehicle id.
        vehicle: String,
        /// The message.
        end: EndOfFlight,
        /// Raw frames the station holds of the flight when the message came.
        frames_received: u64,
    },
    /// A lost vehicle was forgotten to make room for a new one.
    Forgotten {
        /// Vehicle id.
        vehicle: String,
    },
    /// Raw frames lost and not recovered.
    Gap {
        /// Vehicle id.
        vehicle: String,
        /// How many.
        missed: u32,
        /// Flight time of the last frame before the gap, s.
        t_s: Option<f64>,
    },
}

impl Observation {
    /// The vehicle it concerns.
    pub fn vehicle(&self) -> &str {
        match self {
            Observation::Alive { vehicle, .. }
            | Observation::Aircraft { vehicle, .. }
            | Observation::Frame { vehicle, .. }
            | Observation::Estimate { vehicle, .. }
            | Observation::LateComparison { vehicle, .. }
            | Observation::Gap { vehicle, .. }
            | Observation::Forgotten { vehicle }
            | Observation::End { vehicle, .. } => vehicle,
            Observation::Alarm { alarm } => &alarm.vehicle,
        }
    }
}

/// Receives everything the station sees (the recorder is one), in order, on the station's
/// event loop, after the station's state is unlocked (an observer may write to disk).
pub trait StationObserver: Send {
    /// One observation.
    fn observe(&mut self, observation: &Observation);

    /// Called about once a second (for time-based work such as closing files).
    fn tick(&mut self) {}
}

/// An observer that ignores everything.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoObserver;

impl StationObserver for NoObserver {
    fn observe(&mut self, _: &Observation) {}
}

/// One point of a vehicle's history: an onboard estimate and, when it was compared, the
/// ground copy's estimate of the same frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HistoryPoint {
    /// Onboard estimate.
    pub onboard: EstimatePoint,
    /// Ground estimate of the same frame.
    pub ground: Option<Compared>,
}

/// An onboard estimate as the history keeps it: what the API's history and the dashboard
/// show. (A point of two whole [`Estimate`]s, 1.2 kB, kept 300 s of seven estimators'
/// history in 24 MB per vehicle; this one, 192 bytes with the ground's, in 4 MB.)
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimatePoint {
    /// Flight time of its frame, s.
    pub t_s: f64,
    /// The estimator's epoch.
    pub epoch: u32,
    /// AoA, rad.
    pub alpha_rad: Uncertain,
    /// Sideslip, rad.
    pub beta_rad: Uncertain,
    /// Airspeed, m/s.
    pub airspeed_mps: Uncertain,
    /// Steady wind, NED, m/s.
    pub wind_steady_ned_mps: [f64; 3],
    /// Turbulent wind, NED, m/s.
    pub wind_turb_ned_mps: [f64; 3],
    /// The recommended estimate's source per quantity.
    pub sources: Option<Sources>,
    /// The airspeed monitor's verdict.
    pub pitot: Option<PitotVerdict>,
}

impl From<&Estimate> for EstimatePoint {
    fn from(e: &Estimate) -> Self {
        Self {
            t_s: e.t_s,
            epoch: e.epoch,
            alpha_rad: e.alpha_rad,
            beta_rad: e.beta_rad,
            airspeed_mps: e.airspeed_mps,
            wind_steady_ned_mps: e.wind_steady_ned_mps.map(|u| u.value),
            wind_turb_ned_mps: e.wind_turb_ned_mps.map(|u| u.value),
            sources: e.sources,
            pitot: e.pitot,
        }
    }
}

/// The station's shared state.
#[derive(Debug, Default)]
pub struct StationState {
    /// Vehicles by id: alive and lost ones (a lost one is forgotten only to make room for a
    /// new one when [`StationLimits::max_vehicles`] are followed).
    pub vehicles: BTreeMap<String, VehicleState>,
    /// Raw frames reported lost by publishers not mapped to a vehicle (more than
    /// `link::MAX_SOURCES` publishers seen).
    pub unattributed_missed: u64,
    /// Samples of vehicle ids refused because [`StationLimits::max_vehicles`] are followed.
    pub refused_vehicles: u64,
    /// The latest vehicle id refused so.
    pub last_refused_vehicle: Option<String>,
    /// Samples dropped because the station's queue was full ([`StationLimits::max_queue`]).
    pub dropped_events: u64,
    /// Station-wide conditions logged at most once per period.
    pub(crate) log_limit: StationLogs,
    /// Lost vehicles forgotten to make room for new ones ([`StationLimits::max_vehicles`]).
    pub forgotten_vehicles: u64,
    /// Payloads that did not decode, of every vehicle id (followed, refused or forgotten).
    pub malformed_payloads: u64,
    /// Events applied (orders the vehicles by their latest).
    pub(crate) events: u64,
    /// The station loop's last complete second (none before the first).
    pub load: Option<LoadSecond>,
}

/// The station-wide conditions that outside input can repeat, each logged at most once per
/// period.
#[derive(Debug, Default)]
pub(crate) struct StationLogs {
    pub(crate) refused_vehicle: limits::LogLimiter,
    pub(crate) unattributed: limits::LogLimiter,
    pub(crate) overloaded: limits::LogLimiter,
}

/// What the recorder does with a vehicle's flight, for the API and the dashboard.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct RecordingState {
    /// `recording`, `closed` (complete, footer written) or `failed`.
    pub state: &'static str,
    /// The file (none when only served live).
    pub path: Option<String>,
    /// What went wrong, when it failed.
    pub error: Option<String>,
}

/// The recorder's state per vehicle (one entry per vehicle the station follows, so bounded
/// by [`StationLimits::max_vehicles`]); the recorder writes it, the API reads it.
pub type RecordingBoard = Arc<Mutex<BTreeMap<String, RecordingState>>>;

/// A handle the API and tests read from.
#[derive(Debug, Clone, Default)]
pub struct Station {
    /// The state.
    pub state: Arc<Mutex<StationState>>,
    /// What the recorder does per vehicle.
    pub recordings: RecordingBoard,
    /// Thresholds.
    pub config: CrossCheckConfig,
    /// What outside input may make it hold or do.
    pub limits: StationLimits,
    /// The vehicles it follows (its partition of a fleet; every vehicle by default).
    pub vehicles: keys::VehiclePattern,
    /// Samples the link dropped on a full queue (it counts, the core reacts).
    pub(super) dropped: Arc<std::sync::atomic::AtomicU64>,
}

/// Why a payload was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
enum Refused {
    #[error("bad raw frame: {0}")]
    Frame(wire::WireError),
    #[error("bad estimate: {0}")]
    Estimate(wire::WireError),
    #[error(transparent)]
    Message(#[from] protocol::ProtocolError),
}

/// What the station's core is told, payloads already decoded (outside the state lock; a
/// payload that did not decode carries why, and is refused and counted).
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum Event {
    Alive(String, bool),
    Frame(String, Result<SensorFrame, Refused>),
    Estimate(String, Result<(String, Estimate), Refused>),
    Status(String, Result<Status, Refused>),
    End(String, Result<EndOfFlight, Refused>),
    Miss(String, u32),
    EstimateMiss(String, u32),
    Config(String, Box<Option<(FlightId, AircraftInfo, bool)>>),
}

impl Event {
    /// A payload that did not decode.
    fn is_malformed(&self) -> bool {
        matches!(
            self,
            Event::Frame(_, Err(_))
                | Event::Estimate(_, Err(_))
                | Event::Status(_, Err(_))
                | Event::End(_, Err(_))
        )
    }

    fn frame(vehicle: String, payload: &[u8]) -> Self {
        Event::Frame(vehicle, wire::decode_frame(payload).map_err(Refused::Frame))
    }

    fn estimate(vehicle: String, payload: &[u8]) -> Self {
        let e = wire::decode_estimate(payload)
            .map(|(name, e)| (name.to_string(), e))
            .map_err(Refused::Estimate);
        Event::Estimate(vehicle, e)
    }

    fn status(vehicle: String, payload: &[u8]) -> Self {
        Event::Status(vehicle, protocol::decode(payload).map_err(Refused::from))
    }

    fn end(vehicle: String, payload: &[u8]) -> Self {
        Event::End(vehicle, protocol::decode(payload).map_err(Refused::from))
    }

    /// What kind of event it is: its place in [`load::KINDS`].
    fn kind_index(&self) -> usize {
        match self {
            Event::Alive(..) => 0,
            Event::Frame(..) => 1,
            Event::Estimate(..) => 2,
            Event::Status(..) => 3,
            Event::End(..) => 4,
            Event::Miss(..) => 5,
            Event::EstimateMiss(..) => 6,
            Event::Config(..) => 7,
        }
    }

    fn vehicle(&self) -> &str {
        match self {
            Event::Alive(v, _)
            | Event::Frame(v, _)
            | Event::Estimate(v, _)
            | Event::Status(v, _)
            | Event::End(v, _)
            | Event::Miss(v, _)
            | Event::EstimateMiss(v, _)
            | Event::Config(v, _) => v,
        }
    }
}

/// What the station's core asks its Zenoh link to do.
#[derive(Debug, Clone, PartialEq)]
enum Action {
    /// Query the vehicle's configuration (a flight starts).
    AskConfig(String),
    /// Tell the vehicle the station holds its whole flight.
    AckEnd(String, EndAck),
}

impl Station {
    /// A station with thresholds.
    pub fn new(config: CrossCheckConfig) -> Self {
        Self::with_limits(config, StationLimits::default())
    }

    /// A station with thresholds and limits.
    pub fn with_limits(config: CrossCheckConfig, limits: StationLimits) -> Self {
        Self {
            state: Arc::default(),
            recordings: Arc::default(),
            config,
            limits,
            vehicles: keys::VehiclePattern::all(),
            dropped: Arc::default(),
        }
    }

    /// Restarts the ground copy of an estimator (or `all`) of a vehicle: it is rebuilt from
    /// the buffered frames of the onboard epoch at the next onboard estimate. Returns the
    /// estimators restarted.
    pub fn restart_ground(
        &self,
        vehicle: &str,
        estimator: &str,
    ) -> Result<Vec<String>, StationError> {
        let mut st = self.state.lock().map_err(|_| StationError::Poisoned)?;
        let vs = st
            .vehicles
            .get_mut(vehicle)
            .ok_or_else(|| StationError::UnknownVehicle(vehicle.to_string()))?;
        vs.restart_ground(vehicle, estimator)
    }

    /// Handles one event: updates the state, then (the state unlocked) shows the observer
    /// what it saw; returns what the Zenoh link is to do (ask a configuration, acknowledge
    /// an end). The event's and the observer's time go to `meter` (which logs slow ones).
    fn handle_metered(
        &self,
        ev: Event,
        obs: &mut dyn StationObserver,
        meter: &mut load::LoadMeter,
    ) -> Vec<Action> {
        let mut seen = Vec::new();
        let actions = match self.state.lock() {
            Ok(mut st) => {
                let dropped = self.dropped.load(std::sync::atomic::Ordering::Relaxed);
                if dropped > st.dropped_events {
                    let n = dropped - st.dropped_events;
                    core::overloaded(&mut st, n);
                    st.dropped_events = dropped;
                }
                let vehicle = ev.vehicle().to_string();
                let (kind, t0) = (ev.kind_index(), std::time::Instant::now());
                core::apply(&mut st, &self.config, &self.limits, ev, &mut seen);
                meter.held(load::Work::Event(kind), t0.elapsed());
                st.vehicles
                    .get_mut(&vehicle)
                    .map_or_else(Vec::new, |vs| vs.actions(&vehicle))
            }
            Err(_) => {
                tracing::error!("station state poisoned: event dropped");
                Vec::new()
            }
        };
        let t0 = std::time::Instant::now();
        for o in &seen {
            obs.observe(o);
        }
        meter.held(load::Work::Observer, t0.elapsed());
        actions
    }

    /// [`Self::handle_metered`] without the meter.
    #[cfg(test)]
    fn handle(&self, ev: Event, obs: &mut dyn StationObserver) -> Vec<Action> {
        self.handle_metered(
            ev,
            obs,
            &mut load::LoadMeter::new(std::time::Instant::now()),
        )
    }

    /// Keeps the loop's last complete second for the API.
    fn publish_load(&self, second: LoadSecond) {
        if let Ok(mut st) = self.state.lock() {
            st.load = Some(second);
        }
    }
}
