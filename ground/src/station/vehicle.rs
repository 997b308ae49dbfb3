//! What the station knows of one vehicle, and the ground copy of its estimators.

use super::limits::Timeline;
use super::{Action, Alarm, Compared, CrossState, HistoryPoint, StationError};
use airdata::estimators::{build_all, AircraftInfo, Estimate, Estimator, SensorFrame};
use airdata::protocol::{EndAck, EndOfFlight, FlightId, Status, PROTOCOL_VERSION};
use airdata::wire;
use std::collections::{BTreeMap, VecDeque};

/// What the station knows of one vehicle.
/// Alarms kept per vehicle.
pub const MAX_ALARMS: usize = 256;

#[derive(Debug, Default)]
pub struct VehicleState {
    /// Liveliness token present.
    pub alive: bool,
    /// Times the vehicle went away.
    pub lost_count: u32,
    /// Which flight of this vehicle id this is (1 = the first; a vehicle whose token comes
    /// back after it landed, or whose configuration names another flight, starts the next).
    pub flight: u32,
    /// The flight's identity, from the vehicle's configuration.
    pub flight_id: Option<FlightId>,
    /// The flight whose configuration has been asked for.
    pub(super) config_asked: u32,
    /// Raw frames received.
    pub frames: u64,
    /// Samples reported missed by the advanced subscriber (not recovered).
    pub missed: u64,
    /// Frames that failed to decode.
    pub bad_payloads: u64,
    /// Onboard estimates received.
    pub onboard_estimates: u64,
    /// Onboard estimates reported missed (not recovered).
    pub estimates_missed: u64,
    /// Latest onboard estimate per estimator.
    pub latest_onboard: BTreeMap<String, Estimate>,
    /// Latest status message.
    pub status: Option<Status>,
    /// The end-of-flight message, once it came.
    pub end: Option<EndOfFlight>,
    /// Whether the end has been acknowledged to the vehicle.
    pub end_acked: bool,
    /// Messages refused, the latest reason.
    pub last_refused: Option<String>,
    /// Cross-check per estimator and quantity.
    pub crosscheck: BTreeMap<String, BTreeMap<String, CrossState>>,
    /// Whether cross-checking is suspended (unrecovered gap), and why.
    pub suspended: Option<String>,
    /// Flight time of the latest frame when the gap was noticed.
    pub(super) gap_t_s: Option<f64>,
    /// Onboard estimates that could not be compared: the ground copy could not be brought
    /// to the same data (joined mid-epoch, gap), it does not hold the estimate of their
    /// frame (lost, not come yet, older than it keeps), or it will never start.
    pub not_comparable: u64,
    /// Frames received before the vehicle's configuration arrived.
    pub(super) pending: Vec<SensorFrame>,
    /// Onboard estimates whose frame the ground copy has not run yet (before the
    /// configuration came, or ahead of their frame), in frame time order: each is compared
    /// once a frame at or after its time has run.
    pub(super) held_estimates: VecDeque<HeldEstimate>,
    /// Onboard estimates far ahead of the latest frame, waiting for the frames (in time
    /// order; `limits::Timeline::estimate`).
    pub(super) ahead: VecDeque<AheadEstimate>,
    /// Alarms raised for this vehicle (at most `MAX_ALARMS`: the oldest cleared ones go
    /// first, counted in `alarms_dropped`).
    pub alarms: Vec<Alarm>,
    /// Alarms dropped to keep `alarms` bounded.
    pub alarms_dropped: u64,
    /// Recent onboard estimates per estimator (oldest first), at most
    /// `CrossCheckConfig::history_s` of flight time.
    pub history: BTreeMap<String, VecDeque<HistoryPoint>>,
    /// Stall angle of attack of the vehicle's aircraft model, rad, when known.
    pub alpha_stall_rad: Option<f64>,
    /// Flight time of the latest raw frame taken, s.
    pub last_frame_t_s: Option<f64>,
    pub(super) ground: Option<GroundCopy>,
    /// Its frames' timeline (time jumps held until confirmed).
    pub(super) timeline: Timeline,
    /// The station's event count at this vehicle's latest event (which was lost longest ago).
    pub(super) last_seen: u64,
    /// Refusals logged at most once per period.
    pub(super) refusal_log: super::limits::LogLimiter,
}

impl VehicleState {
    /// A flight starts: the first, or a new one (then everything of the last flight goes:
    /// ground copy, cross-check, alarms, history; the counts of flights and losses stay).
    pub(super) fn start_flight(&mut self) {
        if self.flight > 0 {
            *self = VehicleState {
                alive: self.alive,
                flight: self.flight,
                config_asked: self.config_asked,
                lost_count: self.lost_count,
                ..Default::default()
            };
        }
        self.flight += 1;
    }

    /// Its liveliness token appeared or went away. Back after it landed: the next flight;
    /// back after a loss without an end (a link dropout, or a restart after a crash), its
    /// configuration's flight id tells which, so it is asked again.
    pub(super) fn token(&mut self, alive: bool) {
        if self.alive && !alive {
            self.lost_count += 1;
        }
        if alive && !self.alive {
            if self.flight == 0 || self.end.is_some() {
                self.start_flight();
            } else {
                self.config_asked = 0;
            }
        }
        self.alive = alive;
    }

    /// A frame or estimate came: once the ended flight is complete (acknowledged), it can
    /// only be the next flight's, whatever order the tokens' comings and goings arrive in;
    /// before that, it is one of the ended flight's last, recovered late.
    pub(super) fn after_end(&mut self) {
        if self.end_acked {
            self.start_flight();
        }
    }

    /// The acknowledgement of the flight's end, once: when the end message has come and
    /// every frame it counts is here or counted lost, and every estimate is here.
    fn end_ack(&mut self) -> Option<EndAck> {
        let end = self.end.as_ref()?;
        let complete = self.frames + self.missed >= end.frames_published
            && self.onboard_estimates + self.estimates_missed >= end.estimates_published;
        if self.end_acked || !complete {
            return None;
        }
        self.end_acked = true;
        Some(EndAck {
            ack_id: None,
            v: PROTOCOL_VERSION,
            flight: end.flight.clone(),
            frames_received: self.frames,
            frames_missed: self.missed,
            estimates_received: self.onboard_estimates,
            estimates_missed: self.estimates_missed,
        })
    }

    /// What the link is to do for this vehicle after an event: ask its configuration once
    /// per flight (its frames wait for the answer), acknowledge its end once it is complete.
    pub(super) fn actions(&mut self, vehicle: &str) -> Vec<Action> {
        let mut actions = Vec::new();
        if self.flight > 0 && self.config_asked != self.flight {
            self.config_asked = self.flight;
            actions.push(Action::AskConfig(vehicle.to_string()));
        }
        if let Some(ack) = self.end_ack() {
            actions.push(Action::AckEnd(vehicle.to_string(), ack));
        }
        actions
    }

    /// Restarts the ground copy of an estimator (or `all`) at the next onboard estimate.
    pub(super) fn restart_ground(
        &mut self,
        vehicle: &str,
        estimator: &str,
    ) -> Result<Vec<String>, StationError> {
        let g = self
            .ground
            .as_mut()
            .ok_or_else(|| StationError::NoGroundCopy(vehicle.to_string()))?;
        let names: Vec<String> = g
            .estimators
            .iter()
            .map(|e| e.name().to_string())
            .filter(|n| estimator == "all" || n == estimator)
            .collect();
        if names.is_empty() {
            return Err(StationError::UnknownEstimator(estimator.to_string()));
        }
        for n in &names {
            g.epoch_start.remove(n);
        }
        Ok(names)
    }

    /// The raw stream has a gap (`why`): the cross-check is suspended from the latest frame
    /// on, until an onboard restart after it brings both copies back to the same data.
    pub(super) fn gap(&mut self, why: String) {
        self.suspended = Some(why);
        self.gap_t_s = self
            .ground
            .as_ref()
            .and_then(|g| g.frames.back().map(|f| f.t_s))
            .or(Some(f64::INFINITY));
    }

    /// Counts a refused message and keeps its reason.
    pub(super) fn refuse(&mut self, why: String) {
        self.refuse_many(1, why);
    }

    /// Counts `n` messages refused for one reason and keeps it.
    pub(super) fn refuse_many(&mut self, n: u64, why: String) {
        if let Some(held) = self.refusal_log.allow(std::time::Instant::now()) {
            tracing::warn!(refused_since_last_line = held, "refused: {why}");
        }
        self.bad_payloads += n;
        self.last_refused = Some(why);
    }

    /// The onboard estimates held for the ground copy will never be compared (it will not
    /// start): counted as not comparable, and dropped.
    pub(super) fn drop_held_estimates(&mut self) {
        self.not_comparable += self.held_estimates.len() as u64;
        self.held_estimates.clear();
    }

    /// The ground estimate `ge` of the frame at `t_s` for the history point of `name`'s
    /// onboard estimate of that frame (one compared after it was kept: held until its
    /// frame had run).
    pub(super) fn history_ground(&mut self, name: &str, t_s: f64, ge: Compared) {
        let Some(h) = self.history.get_mut(name) else {
            return;
        };
        // (a history is in frame time order: each estimator's estimates come in order)
        let k = h.partition_point(|p| p.onboard.t_s < t_s);
        if let Some(p) = h
            .range_mut(k..)
            .take_while(|p| p.onboard.t_s == t_s)
            .find(|p| p.ground.is_none())
        {
            p.ground = Some(ge);
        }
    }

    /// Whether the ground copy runs (the configuration has arrived).
    pub fn has_ground_copy(&self) -> bool {
        self.ground.is_some()
    }

    /// The ground copy's latest estimate per estimator (none without a ground copy).
    pub fn latest_ground(&self) -> BTreeMap<String, Estimate> {
        self.ground
            .as_ref()
            .map(GroundCopy::latest)
            .unwrap_or_default()
    }

    /// One line on the ground copy (for diagnostics).
    pub fn debug_ground(&self) -> String {
        match &self.ground {
            None => format!("no ground copy ({} frames pending)", self.pending.len()),
            Some(g) => format!(
                "ground copy: {} frames buffered from t = {:?}, epochs {:?}",
                g.frames.len(),
                g.frames.front().map(|f| f.t_s),
                g.epoch_start
            ),
        }
    }
}

/// Which frame and onboard epoch an estimate is of: what its comparison needs besides
/// its values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct EstimateAt {
    pub(super) epoch: u32,
    pub(super) epoch_start_t_s: f64,
    pub(super) t_s: f64,
}

impl EstimateAt {
    pub(super) fn of(e: &Estimate) -> Self {
        Self {
            epoch: e.epoch,
            epoch_start_t_s: e.epoch_start_t_s,
            t_s: e.t_s,
        }
    }
}

/// An onboard estimate held until the ground copy has run its frame (before the
/// configuration came, or ahead of its frame): what its comparison needs (about 100
/// bytes, not the estimate's 576).
#[derive(Debug, Clone)]
pub(super) struct HeldEstimate {
    pub(super) name: String,
    pub(super) at: EstimateAt,
    pub(super) onboard: Compared,
}

/// An onboard estimate far ahead of the vehicle's latest frame, held until the frames
/// catch up, with the vehicle's frame count when it came.
#[derive(Debug, Clone)]
pub(super) struct AheadEstimate {
    pub(super) name: String,
    pub(super) e: Estimate,
    pub(super) at_frames: u64,
}

/// The ground's own estimators of a vehicle, with the frames needed to follow restarts.
pub(super) struct GroundCopy {
    pub(super) info: AircraftInfo,
    pub(super) has_controls: bool,
    pub(super) estimators: Vec<Box<dyn Estimator>>,
    /// Epoch start the ground copy is at, per estimator.
    pub(super) epoch_start: BTreeMap<String, (u32, f64)>,
    /// Recent frames (for replay after a restart).
    pub(super) frames: VecDeque<SensorFrame>,
    /// Ground estimates by time, recent ones, as far as they are compared: per estimator,
    /// in the order of `estimators` (an index, not a map by name: each frame adds one to
    /// every estimator's).
    pub(super) by_t: Vec<ByTime>,
    /// The latest ground estimate, whole, per estimator in the same order (the API's).
    latest: Vec<Option<Estimate>>,
    /// Flight time of the latest replay, per estimator (replays are rate-limited).
    last_replay_t_s: BTreeMap<String, f64>,
    /// Replays done.
    pub(super) replays: u64,
    /// The latest frame time run, s (minus infinity before the first).
    pub(super) latest_t_s: f64,
}

impl std::fmt::Debug for GroundCopy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GroundCopy")
            .field("frames", &self.frames.len())
            .finish()
    }
}

const KEEP_FRAMES: usize = 3000;
const KEEP_ESTIMATES: usize = 600;

impl GroundCopy {
    pub(super) fn new(info: AircraftInfo, has_controls: bool) -> Self {
        let (estimators, _) = build_all(&info, has_controls);
        let by_t = estimators.iter().map(|_| ByTime::default()).collect();
        let latest = vec![None; estimators.len()];
        Self {
            latest,
            info,
            has_controls,
            estimators,
            epoch_start: BTreeMap::new(),
            frames: VecDeque::new(),
            by_t,
            last_replay_t_s: BTreeMap::new(),
            replays: 0,
            latest_t_s: f64::NEG_INFINITY,
        }
    }

    pub(super) fn step(&mut self, f: SensorFrame) {
        self.latest_t_s = self.latest_t_s.max(f.t_s);
        self.frames.push_back(f);
        if self.frames.len() > KEEP_FRAMES {
            self.frames.pop_front();
        }
        let each = self.estimators.iter_mut().zip(&mut self.by_t);
        for ((e, m), last) in each.zip(&mut self.latest) {
            let est = wire::wire_view(&e.step(&f));
            m.insert(f.t_s, Compared::of(&est));
            keep_latest(last, est);
        }
    }

    /// The ground estimates of the estimator `name`.
    pub(super) fn estimates_of(&self, name: &str) -> Option<&ByTime> {
        let k = self.estimators.iter().position(|e| e.name() == name)?;
        self.by_t.get(k)
    }

    /// The latest ground estimate per estimator.
    pub(super) fn latest(&self) -> BTreeMap<String, Estimate> {
        self.estimators
            .iter()
            .zip(&self.latest)
            .filter_map(|(e, l)| Some((e.name().to_string(), (*l)?)))
            .collect()
    }

    /// Brings the ground copy of `name` to the onboard epoch that started at `start_t_s`:
    /// already there, or a fresh estimator replayed from that frame (possible while the
    /// frame is still buffered).
    /// A replay happens at most once per `min_interval_s` of flight time (`t_s`, the
    /// estimate's) per estimator: an estimate that would need another one sooner is not
    /// comparable (alternating epochs cannot make the station replay on every estimate).
    pub(super) fn sync(
        &mut self,
        name: &str,
        epoch: u32,
        start_t_s: f64,
        t_s: f64,
        min_interval_s: f64,
    ) -> bool {
        if self.epoch_start.get(name) == Some(&(epoch, start_t_s)) {
            return true;
        }
        if self
            .last_replay_t_s
            .get(name)
            .is_some_and(|&last| (t_s - last).abs() < min_interval_s)
        {
            return false;
        }
        let replayed = self.follow_restart(name, epoch, start_t_s);
        if replayed {
            self.last_replay_t_s.insert(name.to_string(), t_s);
            self.replays += 1;
        }
        replayed
    }

    /// Follows an onboard restart: a fresh estimator replayed from the epoch's first frame.
    fn follow_restart(&mut self, name: &str, epoch: u32, start_t_s: f64) -> bool {
        let Some(k) = self.estimators.iter().position(|e| e.name() == name) else {
            return false;
        };
        if !self.frames.front().is_some_and(|f| f.t_s <= start_t_s)
            || !self.frames.iter().any(|f| f.t_s == start_t_s)
        {
            return false;
        }
        let (fresh, _) = build_all(&self.info, self.has_controls);
        let Some(mut est) = fresh.into_iter().nth(k).filter(|e| e.name() == name) else {
            return false;
        };
        let Some(m) = self.by_t.get_mut(k) else {
            return false;
        };
        m.clear();
        let mut last = None;
        for f in self.frames.iter().filter(|f| f.t_s >= start_t_s) {
            let mut e = wire::wire_view(&est.step(f));
            e.epoch = epoch;
            e.epoch_start_t_s = start_t_s;
            m.insert(f.t_s, Compared::of(&e));
            keep_latest(&mut last, e);
        }
        self.latest[k] = last;
        self.estimators[k] = est;
        self.epoch_start
            .insert(name.to_string(), (epoch, start_t_s));
        true
    }
}

/// Keeps `e` as the latest unless the one kept is of a later frame (a frame recovered late
/// does not take the latest back in time, as onboard's latest does not).
fn keep_latest(latest: &mut Option<Estimate>, e: Estimate) {
    if latest.is_none_or(|l| e.t_s >= l.t_s) {
        *latest = Some(e);
    }
}

/// One estimator's ground estimates of the latest [`KEEP_ESTIMATES`] frames, in order of
/// frame time; found by the exact time of their frame.
///
/// Frames come in time order but for those recovered late, so an estimate is appended in
/// constant time, and one out of order is put in its place. (A `BTreeMap` of these
/// estimates, a few hundred bytes each, cost a fifth of the station's time in shifting
/// them within its nodes: session 16's profile.)
#[derive(Debug, Clone)]
pub(super) struct ByTime<T = Compared> {
    items: VecDeque<(f64, T)>,
}

impl<T> Default for ByTime<T> {
    fn default() -> Self {
        Self {
            items: VecDeque::new(),
        }
    }
}

impl<T: Copy> ByTime<T> {
    /// Keeps the estimate of the frame at `t_s` (replacing one of the same time), and drops
    /// the oldest beyond [`KEEP_ESTIMATES`].
    pub(super) fn insert(&mut self, t_s: f64, e: T) {
        // (ordered by `total_cmp`, so that -0.0 and 0.0 are two times, as the bits are)
        match self.items.back() {
            Some(&(last, _)) if t_s.total_cmp(&last).is_le() => {
                let k = self
                    .items
                    .partition_point(|(t, _)| t.total_cmp(&t_s).is_lt());
                match self.items.get_mut(k) {
                    Some(item) if item.0.to_bits() == t_s.to_bits() => item.1 = e,
                    _ => self.items.insert(k, (t_s, e)),
                }
            }
            _ => self.items.push_back((t_s, e)),
        }
        while self.items.len() > KEEP_ESTIMATES {
            self.items.pop_front();
        }
    }

    /// The estimate of the frame at exactly `t_s`.
    pub(super) fn get(&self, t_s: f64) -> Option<&T> {
        let k = self
            .items
            .partition_point(|(t, _)| t.total_cmp(&t_s).is_lt());
        self.items
            .get(k)
            .filter(|(t, _)| t.to_bits() == t_s.to_bits())
            .map(|(_, e)| e)
    }

    /// The estimate of the latest frame (tests).
    #[cfg(test)]
    pub(super) fn last(&self) -> Option<&T> {
        self.items.back().map(|(_, e)| e)
    }

    pub(super) fn clear(&mut self) {
        self.items.clear();
    }

    /// The estimates by the bits of their frame's time (tests).
    #[cfg(test)]
    pub(super) fn to_map(&self) -> BTreeMap<u64, T> {
        self.items.iter().map(|(t, e)| (t.to_bits(), *e)).collect()
    }
}

#[cfg(test)]
mod by_time_tests {
    use super::*;

    /// A stand-in for the estimate of the frame at `t_s`.
    fn est(t_s: f64) -> f64 {
        t_s * 10.0
    }

    /// Against a `BTreeMap` (the structure it replaces), on times in and out of order,
    /// repeated, and beyond the capacity.
    #[test]
    fn holds_what_a_map_of_the_latest_times_holds() {
        let mut fast = ByTime::default();
        let mut map: BTreeMap<u64, (f64, f64)> = BTreeMap::new();
        let mut x: u64 = 12345;
        for k in 0..3000u32 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            // mostly in order; one in eight from the last 40 frames (recovered late)
            let t = if x >> 61 == 0 {
                f64::from(k.saturating_sub((x >> 20) as u32 % 40)) * 0.02
            } else {
                f64::from(k) * 0.02
            };
            fast.insert(t, est(t));
            // the map keeps the latest KEEP_ESTIMATES times: the same rule
            map.insert((t * 1e6) as u64, (t, est(t)));
            while map.len() > KEEP_ESTIMATES {
                map.pop_first();
            }
            assert_eq!(fast.items.len(), map.len());
        }
        for (t, e) in map.values() {
            assert_eq!(fast.get(*t), Some(e));
        }
        assert!(fast.get(-1.0).is_none());
        assert!(fast.get(1e9).is_none());
        let times: Vec<f64> = fast.items.iter().map(|(t, _)| *t).collect();
        assert!(
            times.windows(2).all(|w| w[0] < w[1]),
            "sorted, no duplicates"
        );
        assert_eq!(fast.last(), map.values().last().map(|(_, e)| e));
    }

    #[test]
    fn minus_zero_and_zero_are_two_times() {
        let mut b = ByTime::default();
        b.insert(-0.0, 1.0);
        b.insert(0.0, 2.0);
        b.insert(-0.0, 3.0);
        assert_eq!(b.get(-0.0), Some(&3.0));
        assert_eq!(b.get(0.0), Some(&2.0));
        assert_eq!(b.last(), Some(&2.0));
    }
}
