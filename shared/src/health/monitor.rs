//! Our airspeed monitor (issue 17): PX4's checks made adaptive, plus the wind triangle
//! against a wind frozen before the trouble began; a synthetic airspeed once the pitot is
//! declared failed.
//!
//! | check | fails when | PX4's version |
//! |---|---|---|
//! | missing | no sample for 10 of the learnt intervals between samples (0.2-1 s) | 1 s |
//! | stuck | a run of identical readings 3 times the longest seen so far in flight (at least 0.3 s; 2 s until 30 s of flight with readings) | 2 s |
//! | spikes | 3 jumps between successive readings within 10 s, each above 12 times the learnt mean jump, 10 % of the previous reading and 0.5 m/s | none |
//! | collapsed | the reading below stall where the wind triangle (with no wind yet: the ground speed) says twice stall, for 0.3 s; or a drop from 1.5 stall to below half stall within a second, held 0.3 s with a GNSS ground speed above stall | innovation |
//! | gross | the reading more than 35 % off the wind triangle (of the larger of the two) for 0.3 s, once the scatter is learnt | innovation above 5 m/s, 10 m integrated, 2 s |
//! | drift | the wind triangle's innovation (low-passed) 6 sigma and 1 m/s from its learnt mean, and grown by 0.5 m/s since the suspicion (3 sigma) settled 6 s after it began; a suspicion that neither grows nor clears for 60 s is taken as a new calibration | as gross |
//! | blocked | the reading following the height or, second to second, the GNSS climb rate, not the airspeed, over 30 s (`health/blockage.rs`) | innovation |
//!
//! The innovation is `gamma p - |v_gnss - w|`, at each GNSS fix with the latest pitot
//! reading, where `w` and `gamma` are a *reference*: the mean wind and scale of our port of
//! PX4's wind estimator ([`Px4Wind`], run inside the monitor) over a minute ending
//! `reference_lag_s` earlier (its wind turns with the heading by a metre per second on a
//! circle; the mean does not). The reference stops moving when the innovation becomes
//! suspect, so a slowly failing pitot cannot drag the wind it is judged against (a filter's
//! own innovation would follow it: the wind absorbs a pitot error along the track in about
//! ten seconds).
//!
//! States: `learning` (no reference yet, or too little healthy flight to have learnt the
//! innovation's scatter: the missing, stuck, spike and collapse checks only), `healthy`, `suspect` (the
//! innovation beyond 3 sigma: the reference is held), `failed` (with its reason and time;
//! latched for the flight, except a missing-data failure, which ends when samples return).
//!
//! When failed, the synthetic airspeed is `|v_gnss - w_ref|` (horizontal wind, no vertical).
//! Its wind depends on how the failure began: after a sudden one (stuck, missing, spikes,
//! collapsed) with the innovation calm until then, the snapshots' mean over two minutes
//! ending 2 s before it began (the wind estimate was right until then; no lag needed); after
//! a slow one (drift, gross), the shadow reference, a minute older than the reference,
//! since the failure began before the innovation showed it. Its sigma combines the
//! innovation's learnt scatter (the gusts and the reference's error, measured while
//! healthy), the reference's sigma and the wind's drift since the freeze (0.2 m/s per
//! minute, or the wander measured against the shadow reference if larger).

pub use super::blockage::BlockageConfig;
use super::blockage::{BlockageCheck, Triangle};
use super::reference::{Ewma, Snapshot, Snapshots};
pub use super::verdict::{AirspeedHealth, FailReason, HealthState, PitotVerdict};
use crate::estimators::px4_wind::{Px4Wind, Px4WindConfig};
use crate::estimators::{check_gnss, check_pitot, Estimate, Estimator, SensorFrame};
use crate::estimators::{Uncertain, MAX_SPEED_MPS};
use nalgebra::Vector3;
use std::collections::VecDeque;

/// A sudden failure's wind is the one before it only if the innovation was calm for this
/// long before it began, s.
const SUDDEN_CALM_S: f64 = 10.0;

/// Thresholds (defaults in [`MonitorConfig::default`]; the table in the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorConfig {
    /// In flight once the reading exceeds this, m/s (PX4's FW_AIRSPD_STALL).
    pub stall_speed_mps: f64,
    /// Healthy flight with a reference before the learnt thresholds apply, s.
    pub learn_s: f64,
    /// Stuck timeout until learnt, s.
    pub stuck_default_s: f64,
    /// Shortest learnt stuck timeout, s.
    pub stuck_min_s: f64,
    /// Stuck timeout as a multiple of the longest healthy run of identical readings.
    pub stuck_run_factor: f64,
    /// Missing timeout in learnt sample intervals.
    pub missing_intervals: f64,
    /// Bounds of the missing timeout, s.
    pub missing_bounds_s: (f64, f64),
    /// A jump is a spike above this multiple of the learnt mean jump.
    pub spike_jump_factor: f64,
    /// ... and above this fraction of the reading.
    pub spike_min_frac: f64,
    /// A reading from this multiple of the stall speed ...
    pub drop_from_stall: f64,
    /// ... to below this multiple ...
    pub drop_to_stall: f64,
    /// ... within this long is a collapse, s.
    pub drop_within_s: f64,
    /// Spikes within `spike_window_s` that fail the pitot.
    pub spike_count: usize,
    /// Window of the spike count, s.
    pub spike_window_s: f64,
    /// Time constant of the innovation's low-pass, s.
    pub innov_tau_s: f64,
    /// Memory of the innovation's learnt mean and scatter, s.
    pub stats_tau_s: f64,
    /// Age of the reference wind and scale, s.
    pub reference_lag_s: f64,
    /// The reference is the mean of the snapshots over this long before `reference_lag_s`,
    /// s (a circle: a wind estimate that turns with the heading averages out).
    pub reference_mean_s: f64,
    /// The innovation's scatter is also learnt against a reference this much older, s: a
    /// frozen reference meets the wind's slow wander (long gusts, minutes), which the moving
    /// one follows; the larger scatter sets the drift check's sigma.
    pub shadow_age_s: f64,
    /// Period of the reference snapshots, s.
    pub snapshot_period_s: f64,
    /// After a sudden failure (stuck, missing, spikes, collapsed) with the innovation calm
    /// until it began, the synthetic airspeed's wind is the snapshots' mean over this long
    /// ending `sudden_margin_s` before it began, s (a longer mean than the reference's:
    /// the gusts average out; no lag: the wind estimate was right until then).
    pub sudden_wind_mean_s: f64,
    /// See `sudden_wind_mean_s`; also how recently the innovation must have been calm, s.
    pub sudden_margin_s: f64,
    /// A drift fails the pitot only after growing this much since the suspicion settled,
    /// m/s.
    pub drift_growth_mps: f64,
    /// A suspicion that neither grows nor clears is accepted as a new calibration after
    /// this long, s.
    pub accept_s: f64,
    /// Floor of the innovation's learnt sigma, m/s (no pitot and wind estimate agree better).
    pub min_innov_sigma_mps: f64,
    /// Suspect beyond this many sigmas; healthy again below `clear_z` for `clear_s`.
    pub suspect_z: f64,
    /// See `suspect_z`.
    pub clear_z: f64,
    /// See `suspect_z`, s.
    pub clear_s: f64,
    /// Drift failure beyond this many sigmas ...
    pub fail_z: f64,
    /// ... and this far from the mean, m/s.
    pub fail_floor_mps: f64,
    /// Gross failure beyond this fraction of the wind triangle's airspeed ...
    pub gross_frac: f64,
    /// ... held this long, s.
    pub gross_hold_s: f64,
    /// Relative sigma of the pitot's scale where straight flight could not observe it (the
    /// synthetic airspeed carries it), 0.05.
    pub scale_prior_sigma: f64,
    /// Assumed drift of the wind after the freeze, for the synthetic airspeed's sigma,
    /// m/s per minute.
    pub wind_drift_mps_per_min: f64,
    /// The blockage check (`health/blockage.rs`, [`BlockageConfig`]).
    pub blockage: BlockageConfig,
    /// The wind estimator inside.
    pub wind: Px4WindConfig,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            stall_speed_mps: 7.0,
            learn_s: 30.0,
            stuck_default_s: 2.0,
            stuck_min_s: 0.3,
            stuck_run_factor: 3.0,
            missing_intervals: 10.0,
            missing_bounds_s: (0.2, 1.0),
            spike_jump_factor: 12.0,
            spike_min_frac: 0.1,
            drop_from_stall: 1.5,
            drop_to_stall: 0.5,
            drop_within_s: 1.0,
            spike_count: 3,
            spike_window_s: 10.0,
            innov_tau_s: 2.0,
            stats_tau_s: 120.0,
            reference_lag_s: 20.0,
            reference_mean_s: 60.0,
            shadow_age_s: 60.0,
            snapshot_period_s: 2.0,
            sudden_wind_mean_s: 120.0,
            sudden_margin_s: 2.0,
            min_innov_sigma_mps: 0.2,
            drift_growth_mps: 0.5,
            accept_s: 60.0,
            suspect_z: 3.0,
            clear_z: 2.0,
            clear_s: 10.0,
            fail_z: 6.0,
            fail_floor_mps: 1.0,
            gross_frac: 0.35,
            gross_hold_s: 0.3,
            wind_drift_mps_per_min: 0.2,
            scale_prior_sigma: 0.05,
            blockage: BlockageConfig::default(),
            wind: Px4WindConfig::default(),
        }
    }
}

/// The monitor.
#[derive(Debug, Clone)]
pub struct AirspeedMonitor {
    cfg: MonitorConfig,
    wind: Px4Wind,
    state: HealthState,
    reason: Option<FailReason>,
    failed_at_s: Option<f64>,
    in_flight: bool,
    /// Time of the last valid pitot sample and its reading.
    last_pitot: Option<(f64, f64)>,
    mean_interval_s: Option<f64>,
    run_start_s: Option<f64>,
    longest_run_s: f64,
    mean_jump_mps: Option<f64>,
    spikes: VecDeque<f64>,
    snapshots: Snapshots,
    reference: Option<Snapshot>,
    /// The reference `shadow_age_s` older, its innovation's low-pass and statistics.
    shadow: Option<Snapshot>,
    shadow_lp: Option<f64>,
    stats_shadow: Ewma,
    v_ned_mps: Option<(f64, Vector3<f64>)>,
    innov_lp: Option<(f64, f64)>,
    stats_lp: Ewma,
    stats_raw: Ewma,
    healthy_s: f64,
    /// Time in flight with pitot samples, s.
    pitot_flight_s: f64,
    gross_since_s: Option<f64>,
    calm_since_s: Option<f64>,
    /// The last GNSS fix with the innovation below `clear_z`, s.
    calm_at_s: Option<f64>,
    /// The GNSS fixes of the last minute with the innovation at or beyond `clear_z`, s.
    unquiet_s: VecDeque<f64>,
    /// Whether the shadow reference's window was whole.
    shadow_whole: bool,
    /// The reference before a failure replaced it (restored when missing data returns).
    reference_before_failure: Option<Snapshot>,
    /// When the reading first fell below `drop_to_stall` after a drop, and the flying
    /// reading before it, s.
    dropped: Option<(f64, f64)>,
    /// The last reading at flying speed (`drop_from_stall`), s.
    fast_at_s: Option<f64>,
    blockage: BlockageCheck,
    /// When the suspicion began, and the deviation once it settled.
    suspect_since: Option<(f64, Option<f64>)>,
    relearn_until_s: Option<f64>,
    accepted: u32,
    slow_since_s: Option<f64>,
    last_t_s: Option<f64>,
    rejected: u64,
    last: AirspeedHealth,
}

impl AirspeedMonitor {
    /// A monitor before any data.
    pub fn new(cfg: MonitorConfig) -> Self {
        let cfg_period = cfg.snapshot_period_s;
        let blockage = BlockageCheck::new(cfg.blockage.clone());
        Self {
            wind: Px4Wind::new(cfg.wind.clone()),
            cfg,
            state: HealthState::Learning,
            reason: None,
            failed_at_s: None,
            in_flight: false,
            last_pitot: None,
            mean_interval_s: None,
            run_start_s: None,
            longest_run_s: 0.0,
            mean_jump_mps: None,
            spikes: VecDeque::new(),
            snapshots: Snapshots::new(cfg_period),
            reference: None,
            shadow: None,
            shadow_lp: None,
            stats_shadow: Ewma::default(),
            v_ned_mps: None,
            innov_lp: None,
            stats_lp: Ewma::default(),
            stats_raw: Ewma::default(),
            healthy_s: 0.0,
            pitot_flight_s: 0.0,
            gross_since_s: None,
            calm_since_s: None,
            calm_at_s: None,
            unquiet_s: VecDeque::new(),
            shadow_whole: false,
            reference_before_failure: None,
            dropped: None,
            fast_at_s: None,
            blockage,
            suspect_since: None,
            relearn_until_s: None,
            accepted: 0,
            slow_since_s: None,
            last_t_s: None,
            rejected: 0,
            last: AirspeedHealth::default(),
        }
    }

    /// Back to the state before any data.
    pub fn reset(&mut self) {
        *self = Self::new(self.cfg.clone());
    }

    /// Whether the pitot is declared failed now (its readings are not to be used).
    pub fn failed(&self) -> bool {
        self.state == HealthState::Failed
    }

    /// The verdict after the last frame.
    pub fn health(&self) -> AirspeedHealth {
        self.last
    }

    /// Processes one frame. A frame whose time is not finite or not after the previous
    /// one's is refused: counted in `rejected_frames`, the verdict unchanged.
    pub fn step(&mut self, frame: &SensorFrame) -> AirspeedHealth {
        let t = frame.t_s;
        if !t.is_finite() || self.last_t_s.is_some_and(|t0| t <= t0) {
            self.rejected += 1;
            self.last.rejected_frames = self.rejected;
            return self.last;
        }
        self.last_t_s = Some(t);
        let mut wind_frame = *frame;
        if self.failed() {
            wind_frame.pitot_mps = None;
        }
        let w = self.wind.step(&wind_frame);
        self.snapshot(t, &w, frame.euler_rad[2]);
        if let Some(p) = frame.pitot_mps.and_then(|p| check_pitot(p).ok()) {
            self.on_pitot(t, p, frame.alt_m);
        }
        if let Some(v) = frame.gnss_vel_ned_mps.and_then(|v| check_gnss(v).ok()) {
            self.track_flight(t, v.norm());
            self.v_ned_mps = Some((t, v));
            self.on_gnss(t, v);
        }
        self.check_missing(t);
        self.last = self.verdict(t);
        self.last
    }

    fn verdict(&self, t: f64) -> AirspeedHealth {
        let z = self.innovation_z();
        let synthetic = if self.failed() {
            self.synthetic(t)
        } else {
            None
        };
        let air = synthetic.map(|(_, air)| air);
        let synthetic = synthetic.map(|(s, _)| s);
        AirspeedHealth {
            state: self.state,
            reason: self.reason,
            failed_at_s: self.failed_at_s,
            innovation_mps: z.map(|(d, _)| d),
            innovation_z: z.map(|(_, z)| z),
            synthetic_airspeed_mps: synthetic,
            synthetic_air_ned_mps: air,
            reference_wind_ne_mps: self.reference.map(|r| r.wind_ne_mps),
            accepted_changes: self.accepted,
            rejected_frames: self.rejected,
        }
    }

    /// In flight from a reading above stall or a ground speed of twice stall (a pitot
    /// covered from take-off never reads flying speed); on the ground again after 5 s
    /// below half the stall speed over ground.
    fn track_flight(&mut self, t: f64, ground_speed_mps: f64) {
        let stall = self.cfg.stall_speed_mps;
        self.in_flight |= ground_speed_mps > 2.0 * stall;
        if ground_speed_mps >= 0.5 * stall {
            self.slow_since_s = None;
        } else if t - *self.slow_since_s.get_or_insert(t) > 5.0 {
            self.in_flight = false;
            self.run_start_s = None;
            self.gross_since_s = None;
        }
    }

    /// Declares the pitot failed for `reason` at `t`. `began_s`: when a sudden failure
    /// (a run of identical readings, the last sample, the first spike, the collapse) began;
    /// `None` for a slow one (a drift or a gross error that grew).
    fn fail(&mut self, t: f64, reason: FailReason, began_s: Option<f64>) {
        if self.state == HealthState::Failed && self.reason != Some(FailReason::Missing) {
            return;
        }
        if !(self.state == HealthState::Failed && reason == FailReason::Missing) {
            // the time goes with the reason: when this failure began
            self.failed_at_s = Some(t);
        }
        let wind = match began_s {
            Some(t0) => self.wind_before_sudden(t0),
            // a slow failure began before the innovation showed it, maybe before the
            // reference's window ended: the shadow reference, a minute older, is clean of
            // it (if its window was whole: a filter just converged can be metres off)
            None => self.shadow.filter(|_| self.shadow_whole),
        };
        if self.state != HealthState::Failed {
            self.reference_before_failure = self.reference;
        }
        if let Some(w) = wind {
            self.reference = Some(w);
        }
        // failed before a reference was learnt: the latest wind the filter had (not
        // averaged, not lagged: the best there is)
        if self.reference.is_none() {
            self.reference = self.snapshots.last();
        }
        self.state = HealthState::Failed;
        self.reason = Some(reason);
    }

    /// The wind a sudden failure beginning at `began_s` left: the snapshots' mean over
    /// `sudden_wind_mean_s` up to `sudden_margin_s` before it, if the pitot was healthy
    /// and the innovation calm until then (the lagged reference allows for a slow
    /// failure, which a sudden one is not: up to its start the wind estimate was right).
    fn wind_before_sudden(&self, began_s: f64) -> Option<Snapshot> {
        // judged calm before it began, and never unquiet in the 10 s before
        let judged = self
            .calm_at_s
            .is_some_and(|tc| tc >= began_s - SUDDEN_CALM_S);
        let unquiet = self
            .unquiet_s
            .iter()
            .any(|tu| (began_s - SUDDEN_CALM_S..=began_s).contains(tu));
        if self.state != HealthState::Healthy || !judged || unquiet {
            return None;
        }
        let to = began_s - self.cfg.sudden_margin_s;
        let from = to - self.cfg.sudden_wind_mean_s;
        self.snapshots
            .reach_back_to(from)
            .then(|| self.snapshots.mean(from, to))
            .flatten()
    }

    /// Snapshots of the wind while the pitot is trusted; the reference is their mean over
    /// `reference_mean_s` ending `reference_lag_s` ago, the shadow one `shadow_age_s` older.
    fn snapshot(&mut self, t: f64, w: &Estimate, yaw_rad: f64) {
        if !matches!(self.state, HealthState::Learning | HealthState::Healthy) {
            return;
        }
        self.snapshots.record(t, w, yaw_rad);
        let (lag, mean_s) = (self.cfg.reference_lag_s, self.cfg.reference_mean_s);
        let shadow_lag = lag + self.cfg.shadow_age_s;
        // a sudden failure's wind reaches back from its start, which the blockage check
        // finds a window late
        let lookback = self.cfg.blockage.window_s as f64 + 2.0;
        let keep_s = (shadow_lag + mean_s)
            .max(self.cfg.sudden_wind_mean_s + self.cfg.sudden_margin_s + lookback);
        self.snapshots.forget_before(t - keep_s);
        self.shadow = self.snapshots.mean(t - shadow_lag - mean_s, t - shadow_lag);
        self.shadow_whole = self.snapshots.reach_back_to(t - shadow_lag - mean_s);
        // a reference only over a whole window (a filter just converged can be metres per
        // second off while it says a few tenths)
        if self.reference.is_some() || self.snapshots.reach_back_to(t - lag - mean_s) {
            self.reference = self
                .snapshots
                .mean(t - lag - mean_s, t - lag)
                .or(self.reference);
        }
    }

    fn on_pitot(&mut self, t: f64, p: f64, alt_m: f64) {
        self.in_flight |= p > self.cfg.stall_speed_mps;
        if let Some((t0, p0)) = self.last_pitot {
            let dt = t - t0;
            if self.in_flight && dt > 0.0 {
                self.pitot_flight_s += dt.min(1.0);
            }
            let gap = self
                .mean_interval_s
                .is_some_and(|_| dt > self.missing_timeout_s());
            if dt > 0.0 {
                let m = self.mean_interval_s.get_or_insert(dt);
                *m += 0.01 * (dt.min(10.0 * *m) - *m);
            }
            if gap {
                // no run or jump spans a gap; the gross check starts again
                self.run_start_s = None;
                self.gross_since_s = None;
                self.blockage.clear();
            } else {
                self.check_stuck(t, p, p0);
                self.check_spike(t, p, p0);
                self.check_drop(t, p);
                self.check_blockage(t, p, alt_m);
            }
        }
        if self.failed() && self.reason == Some(FailReason::Missing) {
            // samples again: suspect until the innovation has been calm for `clear_s`
            // (learning again if it had not learnt yet)
            self.calm_since_s = None;
            // judged again against the reference it learnt with, not the failure's wind
            if let Some(r) = self.reference_before_failure.take() {
                self.reference = Some(r);
            }
            if self.learnt() {
                self.state = HealthState::Suspect;
                self.suspect_since = Some((t, None));
            } else {
                self.state = HealthState::Learning;
                self.reason = None;
            }
        }
        self.last_pitot = Some((t, p));
    }

    fn learnt(&self) -> bool {
        self.healthy_s >= self.cfg.learn_s
    }

    fn innovation_z(&self) -> Option<(f64, f64)> {
        let (_, lp) = self.innov_lp?;
        if self.stats_lp.weight_s < self.cfg.learn_s {
            return None;
        }
        let d = lp - self.stats_lp.mean;
        let shadow = if self.stats_shadow.weight_s >= self.cfg.learn_s {
            self.stats_shadow.sigma()
        } else {
            0.0
        };
        let sigma = self.stats_lp.sigma().max(shadow);
        Some((d, d / sigma.max(self.cfg.min_innov_sigma_mps)))
    }

    /// The innovation at a GNSS fix with the latest reading.
    fn on_gnss(&mut self, t: f64, v: Vector3<f64>) {
        if self.reference.is_none() {
            // no wind yet: a reading below flying speed at a ground speed no wind explains
            // is still a collapse
            if let Some((_, p)) = self.last_pitot {
                // (collapsed in check_gross: `expected` above twice the stall speed; no
                // wind makes a healthy pitot read below stall at twice stall over ground)
                self.check_gross(t, p - v.norm(), v.norm(), p);
            }
        }
        let (Some(r), Some((tp, p))) = (self.reference, self.last_pitot) else {
            return;
        };
        if !self.in_flight || t - tp > 0.5 || self.failed() {
            return;
        }
        let expected = r.air_velocity(v).norm();
        let e = r.gamma * p - expected;
        let (t0, lp0) = self.innov_lp.unwrap_or((t, e));
        let dt = (t - t0).clamp(0.0, 1.0);
        let a = (dt / self.cfg.innov_tau_s).min(1.0);
        let lp = lp0 + a * (e - lp0);
        self.innov_lp = Some((t, lp));
        self.shadow_lp = self.shadow.map(|s| {
            let expected = s.air_velocity(v).norm();
            let e = s.gamma * p - expected;
            self.shadow_lp.map_or(e, |lp0| lp0 + a * (e - lp0))
        });
        self.check_gross(t, e, expected, r.gamma * p);
        self.judge(t, dt, e, lp);
    }

    /// The reading far off the wind triangle (either way, relative to the larger of the
    /// two) for `gross_hold_s`; before the innovation's scatter is learnt only a collapse
    /// (a reading below flying speed where the wind triangle says twice that).
    fn check_gross(&mut self, t: f64, e: f64, expected: f64, airspeed: f64) {
        let stall = self.cfg.stall_speed_mps;
        let collapsed = airspeed < stall && expected > 2.0 * stall;
        let far = e.abs() > self.cfg.gross_frac * expected.max(airspeed).max(stall);
        if !(collapsed || far && self.innovation_z().is_some()) {
            self.gross_since_s = None;
            return;
        }
        let since = *self.gross_since_s.get_or_insert(t);
        if t - since >= self.cfg.gross_hold_s {
            let reason = if collapsed {
                FailReason::Collapsed
            } else {
                FailReason::Gross
            };
            // a collapse is sudden; a gross error may have grown slowly
            self.fail(t, reason, collapsed.then_some(since));
        }
    }

    /// Learning, healthy and suspect from the innovation's low-pass `lp`; the drift failure.
    fn judge(&mut self, t: f64, dt: f64, e: f64, lp: f64) {
        if self.failed() {
            return;
        }
        let z = self.innovation_z();
        let calm = z.is_none_or(|(_, z)| z.abs() < self.cfg.suspect_z);
        let relearning = self.relearn_until_s.is_some_and(|t1| t < t1);
        if matches!(self.state, HealthState::Learning | HealthState::Healthy) && calm && !relearning
        {
            self.learn(dt, e, lp);
        }
        let Some((d, z)) = z.filter(|_| !relearning) else {
            return;
        };
        if z.abs() < self.cfg.clear_z {
            self.calm_at_s = Some(t);
        } else {
            self.unquiet_s.push_back(t);
        }
        while self.unquiet_s.front().is_some_and(|tu| t - tu > 60.0) {
            self.unquiet_s.pop_front();
        }
        if self.state == HealthState::Learning && z.abs() > self.cfg.suspect_z {
            // learnt on a wind or scale that was still changing: learn again (a drift is
            // judged only from a healthy state)
            (self.stats_lp, self.stats_shadow, self.healthy_s) =
                (Ewma::default(), Ewma::default(), 0.0);
            return;
        }
        if z.abs() > self.cfg.suspect_z {
            self.suspect(t, d, z, e);
            return;
        }
        if z.abs() >= self.cfg.clear_z {
            self.calm_since_s = None;
        }
        let since = *self.calm_since_s.get_or_insert(t);
        let cleared = self.state != HealthState::Suspect || t - since >= self.cfg.clear_s;
        if cleared && self.learnt() {
            self.state = HealthState::Healthy;
            self.reason = None;
            self.suspect_since = None;
        }
    }

    fn learn(&mut self, dt: f64, e: f64, lp: f64) {
        let (tau, floor) = (self.cfg.stats_tau_s, self.cfg.min_innov_sigma_mps);
        let clip = |s: &Ewma| 3.0 * s.sigma().max(floor);
        let (c_lp, c_raw) = (clip(&self.stats_lp), clip(&self.stats_raw));
        self.stats_lp.add(lp, dt, tau, c_lp);
        self.stats_raw.add(e, dt, tau, c_raw);
        if let Some(lp) = self.shadow_lp {
            let c = clip(&self.stats_shadow);
            self.stats_shadow.add(lp, dt, tau, c);
        }
        self.healthy_s += dt;
    }

    /// The innovation beyond `suspect_z`: the reference is held. Failed if the deviation
    /// beyond `fail_z` grew since the suspicion settled (a step that stays put is a change
    /// of calibration, accepted after `accept_s`: the reference moves again).
    fn suspect(&mut self, t: f64, d: f64, z: f64, e: f64) {
        if self.state != HealthState::Suspect {
            self.state = HealthState::Suspect;
            self.suspect_since = Some((t, None));
        }
        self.reason = Some(FailReason::Drift);
        self.calm_since_s = None;
        let Some((t0, base)) = self.suspect_since else {
            return;
        };
        if t - t0 < 3.0 * self.cfg.innov_tau_s {
            return;
        }
        let base = match base {
            Some(b) => b,
            None => {
                self.suspect_since = Some((t0, Some(d.abs())));
                d.abs()
            }
        };
        let grew = d.abs() - base > self.cfg.drift_growth_mps;
        if grew && z.abs() > self.cfg.fail_z && d.abs() > self.cfg.fail_floor_mps {
            let reason = self.name_disagreement(t, e);
            self.fail(t, reason, None);
        } else if t - t0 > self.cfg.accept_s {
            self.accept(t);
        }
    }

    /// Takes a steady disagreement as a new calibration: learning again until the
    /// reference has caught up.
    fn accept(&mut self, t: f64) {
        self.state = HealthState::Learning;
        self.reason = None;
        self.suspect_since = None;
        self.accepted += 1;
        self.relearn_until_s = Some(t + self.cfg.reference_lag_s + self.cfg.reference_mean_s);
    }

    /// The most specific name of a disagreement with the wind triangle (innovation `e`):
    /// a collapsed reading, a recent spike, a gross error, else a drift.
    fn name_disagreement(&self, t: f64, e: f64) -> FailReason {
        let (Some(r), Some((_, p))) = (self.reference, self.last_pitot) else {
            return FailReason::Drift;
        };
        let spiked = self
            .spikes
            .back()
            .is_some_and(|t0| t - t0 <= self.cfg.spike_window_s);
        let expected = r.gamma * p - e;
        if r.gamma * p < self.cfg.stall_speed_mps {
            FailReason::Collapsed
        } else if spiked {
            FailReason::Spikes
        } else if e.abs() > self.cfg.gross_frac * expected.max(self.cfg.stall_speed_mps) {
            FailReason::Gross
        } else {
            FailReason::Drift
        }
    }

    /// `|v - w_ref|` with its sigma, and `v - w_ref`, from the latest GNSS velocity.
    fn synthetic(&self, t: f64) -> Option<(Uncertain, [f64; 3])> {
        let r = self.reference?;
        let (t_v, v) = self.v_ned_mps?;
        // an old GNSS velocity: the aircraft may have turned or changed speed since (1 m/s
        // per second of age)
        let age = (t - t_v).max(0.0);
        let air = r.air_velocity(v);
        // the wind's wander: the assumed rate, or the one measured while healthy (how much
        // more the innovation scatters against a reference a minute older)
        let wander = (self.stats_shadow.var - self.stats_lp.var).max(0.0).sqrt()
            / (self.cfg.shadow_age_s / 60.0);
        let rate = self.cfg.wind_drift_mps_per_min.max(wander);
        let drift = rate * (t - r.t_s).max(0.0) / 60.0;
        let scatter = if self.stats_raw.weight_s > 0.0 {
            self.stats_raw.var + self.stats_raw.mean.powi(2)
        } else {
            1.0
        };
        // headings within about 25 degrees over the reference's window: the scale was not
        // observable, its prior (a pitot installation's few per cent) stands
        let straight = r.heading[0].hypot(r.heading[1]) > 0.9;
        let gamma_var = if straight {
            r.gamma_var.max(self.cfg.scale_prior_sigma.powi(2))
        } else {
            r.gamma_var
        };
        let scale = air.norm() * air.norm() * gamma_var;
        let sigma = (scatter + r.wind_var + drift * drift + scale + age * age).sqrt();
        let airspeed = Uncertain {
            value: air.norm().min(MAX_SPEED_MPS),
            sigma,
        };
        Some((airspeed, air.into()))
    }
}

#[path = "monitor_readings.rs"]
mod readings;

#[cfg(test)]
#[path = "monitor_tests.rs"]
mod tests;
