//! The node's core: frames and control requests in, what to publish out. No Zenoh and no
//! clock of its own (the caller passes the time), so decimation, the sensor watch, the
//! estimate and status rates, restarts and epochs, and the end of the flight are
//! unit-tested directly; [`crate::node`] is the thin Zenoh link around it.

#[cfg(test)]
mod tests;

use airdata::estimators::{Estimator, InputGuard, RejectCounts, SensorFrame};
use airdata::keys;
use airdata::protocol::{
    self, ControlError, EndAck, EndOfFlight, EstimatorStatus, FlightId, InputCounters, NodeConfig,
    RestartRequest, Status, PROTOCOL_VERSION,
};
use airdata::wire;
use std::collections::{BTreeMap, VecDeque};
use std::time::Instant;

/// Something to publish, encoded.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// A raw frame (wire encoding).
    Frame(Vec<u8>),
    /// An estimate of the estimator at this index (wire encoding).
    Estimate(usize, Vec<u8>),
    /// A status message (JSON).
    Status(Vec<u8>),
}

/// What the node did, returned when it stops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeReport {
    /// Frames read.
    pub frames_in: u64,
    /// Raw frames published.
    pub frames_published: u64,
    /// Estimates published.
    pub estimates_published: u64,
    /// Bytes published (raw + estimates + status).
    pub bytes_published: u64,
    /// Bad input by kind.
    pub input: InputCounters,
    /// Ground stations that acknowledged the end of the flight.
    pub end_acks: u32,
}

/// When each sparse sensor was last seen, and whether it is missing now (counted once per
/// outage).
#[derive(Debug, Default)]
struct SensorWatch {
    last_gnss_t: Option<f64>,
    last_pitot_t: Option<f64>,
    gnss_missing: bool,
    pitot_missing: bool,
}

impl SensorWatch {
    /// One accepted frame; counts a new outage of either sensor in `input`.
    fn see(&mut self, f: &SensorFrame, timeout_s: f64, input: &mut InputCounters) {
        let t = f.t_s;
        for (has, last, missing, count) in [
            (
                f.gnss_vel_ned_mps.is_some(),
                &mut self.last_gnss_t,
                &mut self.gnss_missing,
                &mut input.gnss_missing,
            ),
            (
                f.pitot_mps.is_some(),
                &mut self.last_pitot_t,
                &mut self.pitot_missing,
                &mut input.pitot_missing,
            ),
        ] {
            if has {
                *last = Some(t);
                *missing = false;
            } else if last.is_some_and(|l| t - l > timeout_s) && !*missing {
                *missing = true;
                *count += 1;
            }
        }
    }
}

/// Keeps one frame in `raw_decimation`; the sparse samples (GNSS, pitot) of a skipped frame
/// ride on the next kept one, so none is lost.
#[derive(Debug, Default)]
struct Decimator {
    since_publish: u32,
    gnss: Option<nalgebra::Vector3<f64>>,
    pitot: Option<f64>,
}

impl Decimator {
    fn keep(&mut self, mut f: SensorFrame, every: u32) -> Option<SensorFrame> {
        f.gnss_vel_ned_mps = f.gnss_vel_ned_mps.or(self.gnss.take());
        f.pitot_mps = f.pitot_mps.or(self.pitot.take());
        self.since_publish += 1;
        if self.since_publish < every {
            (self.gnss, self.pitot) = (f.gnss_vel_ned_mps, f.pitot_mps);
            return None;
        }
        self.since_publish = 0;
        Some(f)
    }
}

/// The node's pipeline: its estimators and everything it counts.
pub struct Pipeline {
    config: NodeConfig,
    flight: FlightId,
    ests: Vec<Box<dyn Estimator>>,
    skipped: BTreeMap<String, String>,
    guard: InputGuard,
    watch: SensorWatch,
    decimator: Decimator,
    next_estimate_t: f64,
    next_status_t: f64,
    health: Vec<String>,
    report: NodeReport,
    last_t: f64,
    /// Frames and bytes published since the last status, and since when (wall clock).
    window: (u64, u64, Instant),
}

impl std::fmt::Debug for Pipeline {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("flight", &self.flight)
            .field("report", &self.report)
            .finish()
    }
}

impl Pipeline {
    /// A pipeline of these estimators for one flight; `now` starts the first status window.
    pub fn new(
        config: NodeConfig,
        flight: FlightId,
        ests: Vec<Box<dyn Estimator>>,
        skipped: BTreeMap<String, String>,
        now: Instant,
    ) -> Self {
        let health = vec![String::new(); ests.len()];
        Self {
            config,
            flight,
            ests,
            skipped,
            guard: InputGuard::default(),
            watch: SensorWatch::default(),
            decimator: Decimator::default(),
            next_estimate_t: f64::NEG_INFINITY,
            next_status_t: f64::NEG_INFINITY,
            health,
            report: NodeReport::default(),
            last_t: 0.0,
            window: (0, 0, now),
        }
    }

    /// The estimators, in the order of [`Output::Estimate`]'s index.
    pub fn estimators(&self) -> &[Box<dyn Estimator>] {
        &self.ests
    }

    /// What the node has done so far.
    pub fn report(&self) -> NodeReport {
        let mut r = self.report.clone();
        r.input = input_counters(&self.guard.counts, &self.report.input);
        r
    }

    /// One frame from the source at wall-clock `now`: what to publish. Bad input is counted
    /// (the estimators reject it themselves); the estimators run on exactly the published
    /// frame after the wire's quantisation, so a ground copy that decodes it gets the same
    /// numbers bit for bit.
    pub fn frame(&mut self, f: SensorFrame, now: Instant) -> Vec<Output> {
        self.report.frames_in += 1;
        if self.guard.check(&f).is_ok() {
            self.last_t = f.t_s;
            let timeout_s = self.config.sensor_timeout_s;
            self.watch.see(&f, timeout_s, &mut self.report.input);
        }
        let Some(frame) = self.decimator.keep(f, self.config.raw_decimation) else {
            return Vec::new();
        };
        let frame = wire::quantize_frame(&frame);
        let mut out = vec![Output::Frame(wire::encode_frame(&frame))];
        self.report.frames_published += 1;
        let publish = frame.t_s.is_finite() && frame.t_s >= self.next_estimate_t;
        if publish {
            self.next_estimate_t = frame.t_s + 1.0 / self.config.estimate_rate_hz - 1e-9;
        }
        for (k, est) in self.ests.iter_mut().enumerate() {
            let e = est.step(&frame);
            self.health[k] = health_str(e.health);
            if let Some(bytes) = publish
                .then(|| wire::encode_estimate(est.name(), &e))
                .flatten()
            {
                self.report.estimates_published += 1;
                out.push(Output::Estimate(k, bytes));
            }
        }
        // (one frame goes out here: it and its estimates count in the window)
        let bytes: usize = out
            .iter()
            .map(|o| match o {
                Output::Frame(b) | Output::Estimate(_, b) | Output::Status(b) => b.len(),
            })
            .sum();
        self.window.0 += 1;
        self.window.1 += bytes as u64;
        self.report.bytes_published += bytes as u64;
        // the status last: it reports them
        if frame.t_s.is_finite() && frame.t_s >= self.next_status_t {
            self.next_status_t = frame.t_s + 1.0 / self.config.status_rate_hz - 1e-9;
            let json = protocol::encode(&self.status(now));
            self.report.bytes_published += json.len() as u64;
            self.window = (0, 0, now);
            out.push(Output::Status(json));
        }
        out
    }

    /// The status message at wall-clock `now`.
    pub fn status(&self, now: Instant) -> Status {
        let secs = now.duration_since(self.window.2).as_secs_f64().max(1e-6);
        let last_t = self.last_t;
        Status {
            v: PROTOCOL_VERSION,
            vehicle: self.config.vehicle.clone(),
            flight: self.flight.clone(),
            t_s: last_t,
            frames_in: self.report.frames_in,
            frames_published: self.report.frames_published,
            estimates_published: self.report.estimates_published,
            frame_rate_hz: self.window.0 as f64 / secs,
            bytes_per_s: self.window.1 as f64 / secs,
            input: input_counters(&self.guard.counts, &self.report.input),
            gnss_age_s: self.watch.last_gnss_t.map(|t| last_t - t),
            pitot_age_s: self.watch.last_pitot_t.map(|t| last_t - t),
            estimators: self
                .ests
                .iter()
                .zip(&self.health)
                .map(|(e, h)| {
                    let status = EstimatorStatus {
                        epoch: e.epoch(),
                        health: h.clone(),
                    };
                    (e.name().to_string(), status)
                })
                .collect(),
            skipped: self.skipped.clone(),
        }
    }

    /// Restarts an estimator (or `all`) between frames: its next estimate starts a new
    /// epoch. Returns the new epoch of each estimator restarted.
    pub fn restart(&mut self, target: &str) -> Result<BTreeMap<String, u32>, ControlError> {
        let mut epochs = BTreeMap::new();
        for e in self.ests.iter_mut() {
            if target == "all" || e.name() == target {
                e.reset();
                epochs.insert(e.name().to_string(), e.epoch());
            }
        }
        if epochs.is_empty() {
            return Err(ControlError::UnknownEstimator {
                name: target.to_string(),
                running: self.ests.iter().map(|e| e.name().to_string()).collect(),
            });
        }
        Ok(epochs)
    }

    /// The end-of-flight message, after the last frame and estimate, with their counts.
    pub fn end(&self, reason: String) -> EndOfFlight {
        EndOfFlight {
            v: PROTOCOL_VERSION,
            vehicle: self.config.vehicle.clone(),
            flight: self.flight.clone(),
            t_s: self.last_t,
            frames_published: self.report.frames_published,
            estimates_published: self.report.estimates_published,
            reason,
        }
    }
}

/// A request to the node's control queryable, parsed and checked.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// Restart an estimator or `all`; the station's id of the request, when it sent one
    /// (asked again with the same id, a node that has done it does not restart twice).
    Restart {
        /// The estimator's name or `all`.
        target: String,
        /// [`RestartRequest::request_id`].
        request_id: Option<u64>,
    },
    /// What does the vehicle fly.
    Config,
    /// A ground station holds the whole flight.
    Ack(EndAck),
    /// Refused, with the typed reply.
    Refused(ControlError),
}

/// Parses a control query of `vehicle`'s flight `flight`: its key and payload.
pub fn request(key: &str, payload: Option<&[u8]>, vehicle: &str, flight: &FlightId) -> Request {
    let bad = |detail| Request::Refused(ControlError::BadRequest { detail });
    match keys::parse(key) {
        Ok(keys::Key::Restart(_, target)) => match payload.filter(|p| !p.is_empty()) {
            None => Request::Restart {
                target: target.to_string(),
                request_id: None,
            },
            Some(p) => match protocol::decode::<RestartRequest>(p) {
                Ok(r) => Request::Restart {
                    target: target.to_string(),
                    request_id: Some(r.request_id),
                },
                Err(e) => bad(e.to_string()),
            },
        },
        Ok(keys::Key::Config(_)) => Request::Config,
        Ok(keys::Key::Ack(_)) => match protocol::decode::<EndAck>(payload.unwrap_or_default()) {
            Ok(a) if a.flight == *flight => Request::Ack(a),
            Ok(a) => bad(format!(
                "acknowledges flight {}, this is {flight}",
                a.flight
            )),
            Err(e) => bad(e.to_string()),
        },
        _ => Request::Refused(ControlError::NotAControlKey {
            key: key.to_string(),
            vehicle: vehicle.to_string(),
        }),
    }
}

/// Restart requests done lately, with their answers: asked again with the same id, the
/// node answers again without restarting twice.
#[derive(Debug, Default)]
pub struct DoneRestarts {
    done: VecDeque<(u64, String, Vec<u8>)>,
}

impl DoneRestarts {
    /// Requests remembered (the oldest forgotten first): a station asks again within
    /// its query's timeout, while other restarts are rare.
    pub const KEPT: usize = 32;

    /// The answer to request `id` for `target`, if it was done.
    pub fn answer(&self, id: u64, target: &str) -> Option<&[u8]> {
        self.done
            .iter()
            .find(|(i, t, _)| *i == id && t == target)
            .map(|(_, _, a)| a.as_slice())
    }

    /// Remembers that request `id` for `target` was done and answered `answer`.
    pub fn keep(&mut self, id: u64, target: &str, answer: Vec<u8>) {
        if self.done.len() >= Self::KEPT {
            self.done.pop_front();
        }
        self.done.push_back((id, target.to_string(), answer));
    }
}

/// Acknowledgement ids seen lately: an acknowledgement sent again (its answer lost) is
/// answered but counted once.
#[derive(Debug, Default)]
pub struct SeenAcks {
    seen: VecDeque<u64>,
}

impl SeenAcks {
    /// Ids remembered (the oldest forgotten first): one per ground station of the flight.
    pub const KEPT: usize = 64;

    /// Whether an acknowledgement of id `id` is new (one without an id always is), noting
    /// it.
    pub fn first(&mut self, id: Option<u64>) -> bool {
        let Some(id) = id else { return true };
        if self.seen.contains(&id) {
            return false;
        }
        if self.seen.len() >= Self::KEPT {
            self.seen.pop_front();
        }
        self.seen.push_back(id);
        true
    }
}

fn health_str(h: airdata::estimators::Health) -> String {
    serde_json::to_value(h)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

fn input_counters(c: &RejectCounts, sensors: &InputCounters) -> InputCounters {
    InputCounters {
        non_finite: c.non_finite,
        out_of_range: c.out_of_range,
        time_backwards: c.time_backwards,
        gnss_missing: sensors.gnss_missing,
        pitot_missing: sensors.pitot_missing,
    }
}
