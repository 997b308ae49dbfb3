//! What the station accepts from the network: how many vehicles, how far time may jump, how
//! much history and replay work one vehicle may cost. Every limit is configurable, and each
//! refusal is counted and its reason kept (per vehicle, or station-wide for vehicles
//! refused as such).

use airdata::estimators::{Estimate, SensorFrame};
use serde::Serialize;

/// The station's limits on what outside input may make it hold or do.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct StationLimits {
    /// Vehicles followed; a sample of one more vehicle id is refused (counted station-wide).
    pub max_vehicles: usize,
    /// A frame more than this far ahead of the vehicle's latest frame (flight time, s),
    /// with no loss reported in between, is held as a possible new timeline, not used.
    pub max_time_jump_s: f64,
    /// Consecutive frames on such a new timeline that make it the vehicle's (a log with a
    /// gap in its time, a restart without an end): they are then used, none lost. A lone
    /// forged frame is refused when the old timeline goes on.
    pub confirm_jump_frames: usize,
    /// An onboard estimate more than this far ahead of the vehicle's latest frame (flight
    /// time, s) waits for its frames (a bounded number, for a bounded number of frames),
    /// then is refused.
    pub max_estimate_lead_s: f64,
    /// Estimates of history kept per estimator (besides `history_s` of flight time).
    pub max_history_points: usize,
    /// Flight time between two replays of one estimator's ground copy after an onboard
    /// restart, s (a replay re-runs up to 3000 buffered frames).
    pub min_replay_interval_s: f64,
    /// Events queued between the Zenoh callbacks and the station's core; beyond, samples
    /// are dropped, counted, and every vehicle's cross-check is suspended until its next
    /// onboard restart.
    pub max_queue: usize,
}

/// Vehicles followed at once unless told otherwise ([`StationLimits::max_vehicles`],
/// `ground serve --max-vehicles`).
pub const DEFAULT_MAX_VEHICLES: usize = 256;

impl Default for StationLimits {
    fn default() -> Self {
        Self {
            max_vehicles: DEFAULT_MAX_VEHICLES,
            max_time_jump_s: 60.0,
            confirm_jump_frames: 50,
            max_estimate_lead_s: 5.0,
            max_history_points: 10_000,
            min_replay_interval_s: 1.0,
            max_queue: 100_000,
        }
    }
}

/// What to do with a raw frame, by its time.
#[derive(Debug, PartialEq)]
pub(super) enum FrameTime {
    /// On the vehicle's timeline: use it (after any frames held before it).
    Use(Vec<SensorFrame>),
    /// Held: it may start a new timeline.
    Held,
    /// Not a time at all.
    Refuse(String),
}

/// The vehicle's timeline: the latest frame used, and frames held that jumped ahead of it.
#[derive(Debug, Default)]
pub(super) struct Timeline {
    last_t_s: Option<f64>,
    held: Vec<SensorFrame>,
    /// Frames held and then given up (the old timeline went on), for the refusal count.
    pub(super) dropped: u64,
    /// A loss was reported: the next frame may jump.
    pub(super) expect_jump: bool,
}

impl Timeline {
    /// Judges a frame. What it returns to use comes in time order: frames held before it
    /// first.
    pub(super) fn frame(&mut self, f: SensorFrame, limits: &StationLimits) -> FrameTime {
        if !f.t_s.is_finite() {
            return FrameTime::Refuse(format!("raw frame at t = {} s", f.t_s));
        }
        let jump = limits.max_time_jump_s;
        let ahead = |from: Option<f64>| from.is_some_and(|l| f.t_s - l > jump);
        let expected = std::mem::take(&mut self.expect_jump);
        if !ahead(self.last_t_s) || expected {
            // on the timeline: what was held is given up
            self.dropped += self.held.len() as u64;
            self.held.clear();
            // (a frame back in time is used, and the ground copy's input guard refuses it,
            // but it does not move the timeline back: one forged frame at t = 0 must not
            // make the real ones look like a jump)
            self.last_t_s = Some(self.last_t_s.map_or(f.t_s, |l| l.max(f.t_s)));
            return FrameTime::Use(vec![f]);
        }
        let follows = self
            .held
            .last()
            .is_some_and(|h| f.t_s >= h.t_s && f.t_s - h.t_s <= jump);
        if !follows {
            self.dropped += self.held.len() as u64;
            self.held.clear();
        }
        self.held.push(f);
        if self.held.len() < limits.confirm_jump_frames.max(1) {
            return FrameTime::Held;
        }
        self.last_t_s = Some(f.t_s);
        FrameTime::Use(std::mem::take(&mut self.held))
    }

    /// What to do with an onboard estimate by its time: refused when it is not a time;
    /// held when it is further ahead of the vehicle's latest frame than
    /// [`StationLimits::max_estimate_lead_s`] (an estimate is computed at a frame, which
    /// goes out first, but a frame stream met late may still be recovering while its
    /// estimates flow: it waits for its frames); taken otherwise. Nothing else about its
    /// time or epoch is refused, so that no forged value can make the real ones that
    /// follow look wrong; the replays an epoch change causes are rate-limited instead.
    pub(super) fn estimate(&self, e: &Estimate, limits: &StationLimits) -> EstimateTime {
        if !e.t_s.is_finite() || !e.epoch_start_t_s.is_finite() {
            return EstimateTime::Refuse(format!("estimate at t = {} s", e.t_s));
        }
        match self.last_t_s {
            Some(last) if e.t_s - last > limits.max_estimate_lead_s => EstimateTime::Ahead,
            _ => EstimateTime::Now,
        }
    }
}

/// What to do with an onboard estimate, by its time ([`Timeline::estimate`]).
#[derive(Debug, Clone, PartialEq)]
pub(super) enum EstimateTime {
    /// Taken now.
    Now,
    /// Ahead of the frames: held until they catch up.
    Ahead,
    /// Refused, why.
    Refuse(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t_s: f64) -> SensorFrame {
        SensorFrame {
            t_s,
            acc_body_mps2: nalgebra::Vector3::zeros(),
            gyro_body_radps: nalgebra::Vector3::zeros(),
            euler_rad: [0.0; 3],
            alt_m: 100.0,
            gnss_vel_ned_mps: None,
            pitot_mps: None,
            controls: None,
            rho_kgm3: None,
        }
    }

    #[test]
    fn a_frame_back_in_time_does_not_move_the_timeline_back() {
        let (mut tl, limits) = (Timeline::default(), StationLimits::default());
        assert_eq!(
            tl.frame(at(100.0), &limits),
            FrameTime::Use(vec![at(100.0)])
        );
        // a forged frame at t = 0 (used: the ground copy's guard refuses it)
        assert_eq!(tl.frame(at(0.0), &limits), FrameTime::Use(vec![at(0.0)]));
        // the real frames go on at once, not held as a jump from t = 0
        assert_eq!(
            tl.frame(at(100.04), &limits),
            FrameTime::Use(vec![at(100.04)])
        );
        assert_eq!(tl.dropped, 0);
    }
}

/// At most one log line per [`LogLimiter::PERIOD`] for a condition that outside input can
/// repeat at will (refused payloads, drops): a flood of junk must not become a flood of
/// log lines. What it holds back is counted in the next line.
#[derive(Debug, Default)]
pub(crate) struct LogLimiter {
    last: Option<std::time::Instant>,
    held: u64,
}

impl LogLimiter {
    /// Shortest time between two lines.
    pub(crate) const PERIOD: std::time::Duration = std::time::Duration::from_secs(10);

    /// `Some(lines held back since the last one)` when a line may be logged at `now`.
    pub(crate) fn allow(&mut self, now: std::time::Instant) -> Option<u64> {
        match self.last {
            Some(t) if now.saturating_duration_since(t) < Self::PERIOD => {
                self.held += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.held))
            }
        }
    }
}

#[cfg(test)]
mod log_tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn one_line_per_period_and_the_rest_counted() {
        let t0 = Instant::now();
        let mut l = LogLimiter::default();
        assert_eq!(l.allow(t0), Some(0));
        for k in 1..=1000 {
            assert_eq!(l.allow(t0 + Duration::from_millis(k)), None);
        }
        assert_eq!(l.allow(t0 + Duration::from_secs(10)), Some(1000));
        assert_eq!(l.allow(t0 + Duration::from_secs(11)), None);
    }
}
