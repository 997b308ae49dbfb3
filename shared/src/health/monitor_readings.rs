//! The checks run on each pitot reading: missing, stuck, the drop of a collapse and
//! spikes (no wind needed), and the blockage check's feed (with the reference wind and the
//! GNSS climb rate). The table of thresholds is in the monitor's module docs ([`super`]).

use super::{AirspeedMonitor, FailReason, HealthState, Triangle};

impl AirspeedMonitor {
    pub(super) fn check_missing(&mut self, t: f64) {
        let (Some((t0, _)), Some(_)) = (self.last_pitot, self.mean_interval_s) else {
            return;
        };
        if self.in_flight && t - t0 > self.missing_timeout_s() {
            self.fail(t, FailReason::Missing, Some(t0));
        }
    }

    /// No sample for this long is missing data, s.
    pub(super) fn missing_timeout_s(&self) -> f64 {
        let (lo, hi) = self.cfg.missing_bounds_s;
        self.mean_interval_s
            .map_or(hi, |m| (self.cfg.missing_intervals * m).clamp(lo, hi))
    }

    pub(super) fn check_stuck(&mut self, t: f64, p: f64, p0: f64) {
        if (p - p0).abs() > f64::from(f32::EPSILON) * p.abs().max(1.0) {
            if let Some(t_run) = self.run_start_s.take() {
                if self.in_flight && self.state != HealthState::Failed {
                    self.longest_run_s = self.longest_run_s.max(t - t_run);
                }
            }
            return;
        }
        let t_run = *self
            .run_start_s
            .get_or_insert(self.last_pitot.map_or(t, |l| l.0));
        // the runs are learnt from the readings alone, in flight
        let timeout = if self.pitot_flight_s >= self.cfg.learn_s {
            (self.cfg.stuck_run_factor * self.longest_run_s).max(self.cfg.stuck_min_s)
        } else {
            self.cfg.stuck_default_s
        };
        let stall = self.cfg.stall_speed_mps;
        // a reading stuck below stall is a failure only while the GNSS says flying (on the
        // ground after landing a pitot reads a steady 0)
        let flying = p >= stall || self.v_ned_mps.is_some_and(|(_, v)| v.norm() > 2.0 * stall);
        if self.in_flight && flying && t - t_run > timeout {
            let reason = if p < stall {
                FailReason::Collapsed
            } else {
                FailReason::Stuck
            };
            self.fail(t, reason, Some(t_run));
        }
    }

    /// A drop from flying speed (1.5 stall) to below half the stall speed within a second,
    /// staying there for `gross_hold_s`, while the GNSS says flying (a ground speed above
    /// stall in the last second): no gust or manoeuvre does that (a landing roll takes
    /// seconds), a disconnected or burst line does; caught with no wind known yet. A
    /// single bad sample, or letting go after blowing into the pitot on the ground, is not.
    pub(super) fn check_drop(&mut self, t: f64, p: f64) {
        let stall = self.cfg.stall_speed_mps;
        if p >= self.cfg.drop_from_stall * stall {
            self.fast_at_s = Some(t);
        }
        if p >= self.cfg.drop_to_stall * stall {
            self.dropped = None;
            return;
        }
        let recent = self.fast_at_s.filter(|t0| t - t0 <= self.cfg.drop_within_s);
        if let (None, Some(t_fast)) = (self.dropped, recent) {
            self.dropped = Some((t, t_fast));
        }
        let flying = self
            .v_ned_mps
            .is_some_and(|(t_v, v)| t - t_v <= 1.0 && v.norm() > stall);
        if let (Some((t_low, t_fast)), true, true) = (self.dropped, self.in_flight, flying) {
            if t - t_low >= self.cfg.gross_hold_s {
                self.fail(t, FailReason::Collapsed, Some(t_fast));
            }
        }
    }

    /// The reading following the height or the climb rate ([`super::blockage`]), in flight
    /// above stall.
    pub(super) fn check_blockage(&mut self, t: f64, p: f64, alt_m: f64) {
        if !self.in_flight || p < self.cfg.stall_speed_mps || !alt_m.is_finite() {
            self.blockage.clear();
            return;
        }
        let gamma = self.reference.map_or(1.0, |r| r.gamma);
        let gnss = self
            .v_ned_mps
            .filter(|(t_v, _)| t - t_v <= 0.5)
            .map(|(_, v)| Triangle {
                airspeed_mps: self.reference.map(|r| r.air_velocity(v).norm()),
                climb_mps: -v[2],
            });
        if let Some(began) = self.blockage.add(t, gamma * p, gamma, alt_m, gnss) {
            self.fail(t, FailReason::Blocked, Some(began));
        }
    }

    pub(super) fn check_spike(&mut self, t: f64, p: f64, p0: f64) {
        let jump = (p - p0).abs();
        let Some(mean) = self.mean_jump_mps else {
            self.mean_jump_mps = Some(jump);
            return;
        };
        let threshold = (self.cfg.spike_jump_factor * mean)
            .max(self.cfg.spike_min_frac * p0)
            .max(0.5);
        if jump <= threshold {
            if self.state != HealthState::Failed {
                self.mean_jump_mps = Some(mean + 0.002 * (jump - mean));
            }
            return;
        }
        if !self.in_flight {
            return;
        }
        self.spikes.push_back(t);
        while self.spikes.len() > self.cfg.spike_count {
            self.spikes.pop_front();
        }
        let window = self.spikes.front().map_or(f64::INFINITY, |t0| t - t0);
        if self.spikes.len() >= self.cfg.spike_count && window <= self.cfg.spike_window_s {
            let first = self.spikes.front().copied();
            self.fail(t, FailReason::Spikes, first);
        }
    }
}
