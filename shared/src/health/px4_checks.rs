//! PX4's airspeed validation with its default parameters, re-implemented as the baseline
//! the airspeed monitor is measured against (issue 17).
//!
//! Read in PX4/PX4-Autopilot: `src/modules/airspeed_selector/AirspeedValidator.cpp`
//! (0383e4f3: `check_airspeed_data_stuck`, `check_airspeed_innovation`, `check_load_factor`,
//! `update_airspeed_valid_status`), `AirspeedValidator.hpp` (`TAS_INNOV_FAIL_DELAY` = 1 s),
//! `airspeed_selector_params.yaml` (0c0f0a56) and the airspeed-validation guide.
//!
//! | check | PX4 default | what fails it |
//! |---|---|---|
//! | data missing (always on) | on | no new airspeed sample for 1 s: invalid at once |
//! | data stuck (ASPD_DO_CHECKS bit 1) | on | the indicated airspeed unchanged (within `FLT_EPSILON`) for 2 s in flight |
//! | innovation (bit 2) | on | `|TAS - |v - w||` above ASPD_FS_INNOV = 5 m/s, its excess integrated over time above ASPD_FS_INTEG = 10 m, for `TAS_INNOV_FAIL_DELAY` = 1 s; not in the first 5 s of the wind estimator |
//! | load factor (bit 3) | off | a low-passed `(|a_z| / g) / (max(CAS, 0.7) / V_stall)^2` above 1.1 |
//! | first principle (bit 4) | off | not ported |
//!
//! Airspeed is declared invalid when the data are stuck, when innovation and load factor
//! fail together, or when any check has failed for ASPD_FS_T_STOP = 1 s; with
//! ASPD_FS_T_START = -1 it is never declared valid again in flight.
//!
//! Where this differs from PX4: the checks run at PX4's 10 Hz on our frames; the wind is
//! that of our port of PX4's wind estimator ([`Px4Wind`], which the validator runs in PX4
//! too); the ground velocity is the latest GNSS fix (PX4: EKF2's local position, whose
//! velocity test ratios we do not have, so they count as passing); TAS is the pitot reading
//! (the density conversion is outside) with the scale ASPD_SCALE_1 = 1 (PX4's CAS-scale
//! validation, which moves the applied scale by at most 0.05 per full circle of courses, is
//! not ported); fixed-wing flight starts when the airspeed first exceeds FW_AIRSPD_STALL =
//! 7 m/s (PX4: armed, in air, past take-off).

use crate::estimators::px4_wind::{Px4Wind, Px4WindConfig};
use crate::estimators::{check_gnss, check_pitot, Estimate, Estimator, SensorFrame};
use nalgebra::Vector3;
use serde::Serialize;

/// PX4's parameters (defaults in [`Px4ChecksConfig::default`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Px4ChecksConfig {
    /// ASPD_DO_CHECKS (7: missing data, data stuck, innovation; bit 3 load factor).
    pub do_checks: u8,
    /// ASPD_FS_INNOV, m/s (5).
    pub innov_threshold_mps: f64,
    /// ASPD_FS_INTEG, m (10).
    pub innov_integ_threshold_m: f64,
    /// ASPD_FS_T_STOP, s (1).
    pub fail_delay_s: f64,
    /// TAS_INNOV_FAIL_DELAY, s (1).
    pub innov_fail_delay_s: f64,
    /// DATA_STUCK_TIMEOUT, s (2).
    pub stuck_timeout_s: f64,
    /// The selector's data timeout, s (1).
    pub missing_timeout_s: f64,
    /// Innovation check off after a wind-estimator initialisation, s (5).
    pub wind_settle_s: f64,
    /// FW_AIRSPD_STALL, m/s (7).
    pub stall_speed_mps: f64,
    /// Period of the airspeed selector, s (0.1).
    pub period_s: f64,
    /// The validator's wind estimator.
    pub wind: Px4WindConfig,
}

impl Default for Px4ChecksConfig {
    fn default() -> Self {
        Self {
            do_checks: 7,
            innov_threshold_mps: 5.0,
            innov_integ_threshold_m: 10.0,
            fail_delay_s: 1.0,
            innov_fail_delay_s: 1.0,
            stuck_timeout_s: 2.0,
            missing_timeout_s: 1.0,
            wind_settle_s: 5.0,
            stall_speed_mps: 7.0,
            period_s: 0.1,
            wind: Px4WindConfig::default(),
        }
    }
}

/// A PX4 check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Px4Check {
    /// No new sample for `missing_timeout_s`.
    DataMissing,
    /// The reading unchanged for `stuck_timeout_s`.
    DataStuck,
    /// The airspeed against ground velocity minus wind.
    Innovation,
    /// The airspeed too low for the load factor.
    LoadFactor,
}

impl Px4Check {
    /// Stable name (JSON).
    pub fn name(self) -> &'static str {
        match self {
            Px4Check::DataMissing => "data_missing",
            Px4Check::DataStuck => "data_stuck",
            Px4Check::Innovation => "innovation",
            Px4Check::LoadFactor => "load_factor",
        }
    }
}

/// The validator's verdict after a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Px4Status {
    /// Whether the airspeed is valid.
    pub valid: bool,
    /// When it was declared invalid, s, and the check that failed first.
    pub invalid: Option<(f64, Px4Check)>,
}

/// The validator.
#[derive(Debug, Clone)]
pub struct Px4Checks {
    cfg: Px4ChecksConfig,
    wind: Px4Wind,
    in_flight: bool,
    last_pitot: Option<(f64, f64)>,
    v_ned_mps: Option<Vector3<f64>>,
    t_last_cycle_s: Option<f64>,
    // data stuck
    ias_prev: Option<f64>,
    t_last_unequal_s: f64,
    // innovation
    wind_was_initialised: bool,
    t_wind_init_s: f64,
    integ_m: f64,
    t_last_pass_s: f64,
    t_last_innov_s: Option<f64>,
    // load factor
    load_ratio: f64,
    // validity
    t_checks_passed_s: Option<f64>,
    invalid: Option<(f64, Px4Check)>,
}

impl Px4Checks {
    /// A validator before any data: airspeed valid (PX4's initial state).
    pub fn new(cfg: Px4ChecksConfig) -> Self {
        Self {
            wind: Px4Wind::new(cfg.wind.clone()),
            cfg,
            in_flight: false,
            last_pitot: None,
            v_ned_mps: None,
            t_last_cycle_s: None,
            ias_prev: None,
            t_last_unequal_s: 0.0,
            wind_was_initialised: false,
            t_wind_init_s: 0.0,
            integ_m: 0.0,
            t_last_pass_s: 0.0,
            t_last_innov_s: None,
            load_ratio: 0.5,
            t_checks_passed_s: None,
            invalid: None,
        }
    }

    /// Processes one frame; the checks run every `period_s`.
    pub fn step(&mut self, frame: &SensorFrame) -> Px4Status {
        let w = self.wind.step(frame);
        let t = frame.t_s;
        if let Some(v) = frame.gnss_vel_ned_mps.filter(|v| check_gnss(*v).is_ok()) {
            self.v_ned_mps = Some(v);
        }
        if let Some(p) = frame.pitot_mps.and_then(|p| check_pitot(p).ok()) {
            self.last_pitot = Some((t, p));
            self.in_flight |= p > self.cfg.stall_speed_mps;
        }
        let due = self
            .t_last_cycle_s
            .is_none_or(|t0| t - t0 >= self.cfg.period_s - 1e-6);
        if due {
            self.t_last_cycle_s = Some(t);
            self.cycle(t, &w, frame.acc_body_mps2.z);
        }
        self.status()
    }

    /// The verdict so far.
    pub fn status(&self) -> Px4Status {
        Px4Status {
            valid: self.invalid.is_none(),
            invalid: self.invalid,
        }
    }

    fn enabled(&self, bit: u8) -> bool {
        self.cfg.do_checks & (1 << bit) != 0
    }

    fn cycle(&mut self, t: f64, w: &Estimate, acc_z: f64) {
        let Some((t_pitot, ias)) = self.last_pitot else {
            return;
        };
        if t - t_pitot > self.cfg.missing_timeout_s {
            self.invalidate(t, Px4Check::DataMissing);
            return;
        }
        let stuck = self.check_stuck(t, ias);
        let innovation = self.check_innovation(t, ias, w);
        let load = self.check_load_factor(ias, acc_z);
        if !(stuck || innovation || load) {
            self.t_checks_passed_s = Some(t);
        }
        let passed = *self.t_checks_passed_s.get_or_insert(t);
        let timeout = t - passed > self.cfg.fail_delay_s;
        let first = [
            (stuck, Px4Check::DataStuck),
            (innovation, Px4Check::Innovation),
            (load, Px4Check::LoadFactor),
        ]
        .into_iter()
        .find(|(failed, _)| *failed)
        .map(|(_, c)| c);
        if let Some(check) = first {
            if stuck || (innovation && load) || timeout {
                self.invalidate(t, check);
            }
        }
    }

    /// Invalid from `t` on (never valid again: ASPD_FS_T_START = -1).
    fn invalidate(&mut self, t: f64, check: Px4Check) {
        self.invalid.get_or_insert((t, check));
    }

    fn check_stuck(&mut self, t: f64, ias: f64) -> bool {
        if !self.enabled(1) {
            return false;
        }
        let changed = self
            .ias_prev
            .is_none_or(|p| (ias - p).abs() > f64::from(f32::EPSILON));
        if changed {
            self.t_last_unequal_s = t;
            self.ias_prev = Some(ias);
        }
        t - self.t_last_unequal_s > self.cfg.stuck_timeout_s && self.in_flight
    }

    fn check_innovation(&mut self, t: f64, tas: f64, w: &Estimate) -> bool {
        let initialised = self.wind.is_initialised();
        if initialised && !self.wind_was_initialised {
            self.t_wind_init_s = t;
        }
        self.wind_was_initialised = initialised;
        let settling = !initialised || t - self.t_wind_init_s < self.cfg.wind_settle_s;
        let v = match self.v_ned_mps {
            Some(v) if self.enabled(2) && self.in_flight && !settling => v,
            _ => {
                self.t_last_pass_s = t;
                self.integ_m = 0.0;
                self.t_last_innov_s = Some(t);
                return false;
            }
        };
        let dt = self
            .t_last_innov_s
            .map_or(0.01, |t0| (t - t0).clamp(0.01, 0.2));
        self.t_last_innov_s = Some(t);
        let wind = &w.wind_steady_ned_mps;
        let air = v - Vector3::new(wind[0].value, wind[1].value, 0.0);
        let innov = (tas - air.norm()).abs();
        let thr = self.cfg.innov_threshold_mps;
        if innov > thr {
            self.integ_m += dt * (innov - thr);
        } else {
            self.integ_m = 0.0;
        }
        if self.integ_m < self.cfg.innov_integ_threshold_m {
            self.t_last_pass_s = t;
        }
        t - self.t_last_pass_s > self.cfg.innov_fail_delay_s
    }

    fn check_load_factor(&mut self, cas: f64, acc_z: f64) -> bool {
        if !(self.enabled(3) && self.in_flight) {
            self.load_ratio = 0.5;
            return false;
        }
        let max_lift_ratio = (cas.max(0.7) / self.cfg.stall_speed_mps.max(1.0)).powi(2);
        let n = acc_z.abs() / 9.81;
        self.load_ratio = (0.95 * self.load_ratio + 0.05 * n / max_lift_ratio).clamp(0.25, 2.0);
        self.load_ratio > 1.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straight and level north at 20 m/s in still air, 100 Hz IMU, 5 Hz GNSS, 50 Hz pitot;
    /// the pitot reads `pitot(t)` (`None`: no sample).
    fn fly(duration_s: f64, pitot: impl Fn(f64, usize) -> Option<f64>) -> Vec<(f64, Px4Status)> {
        let mut c = Px4Checks::new(Px4ChecksConfig::default());
        (0..(duration_s * 100.0) as usize)
            .map(|k| {
                let t = k as f64 * 0.01;
                let frame = SensorFrame {
                    t_s: t,
                    acc_body_mps2: Vector3::new(0.0, 0.0, -9.81),
                    gyro_body_radps: Vector3::zeros(),
                    euler_rad: [0.0; 3],
                    alt_m: 100.0,
                    gnss_vel_ned_mps: (k % 20 == 0).then(|| Vector3::new(20.0, 0.0, 0.0)),
                    pitot_mps: if k % 2 == 0 { pitot(t, k) } else { None },
                    controls: None,
                    rho_kgm3: None,
                };
                (t, c.step(&frame))
            })
            .collect()
    }

    /// A noisy healthy reading.
    fn healthy(k: usize) -> f64 {
        20.0 + 0.1 * (k as f64 * 1.7).sin()
    }

    fn invalid_at(run: &[(f64, Px4Status)]) -> Option<(f64, Px4Check)> {
        run.last().and_then(|(_, s)| s.invalid)
    }

    #[test]
    fn a_healthy_pitot_stays_valid() {
        let run = fly(300.0, |_, k| Some(healthy(k)));
        assert_eq!(invalid_at(&run), None);
    }

    #[test]
    fn a_stuck_reading_is_invalid_after_two_seconds() {
        let run = fly(120.0, |t, k| Some(if t < 60.0 { healthy(k) } else { 20.0 }));
        let (t, check) = invalid_at(&run).unwrap();
        assert_eq!(check, Px4Check::DataStuck);
        assert!((62.0..62.3).contains(&t), "{t}");
    }

    #[test]
    fn a_reading_far_from_ground_speed_fails_the_innovation_check() {
        // excess 14 m/s: 10 m integrated in 0.8 s, then 1 s to fail, then ASPD_FS_T_STOP
        let run = fly(120.0, |t, k| {
            Some(if t < 60.0 {
                healthy(k)
            } else {
                1.0 + 0.1 * (k as f64).sin()
            })
        });
        let (t, check) = invalid_at(&run).unwrap();
        assert_eq!(check, Px4Check::Innovation);
        assert!((62.5..63.5).contains(&(t)), "{t}");
        // a smaller error is never caught: 4 m/s is inside ASPD_FS_INNOV
        let run = fly(120.0, |t, k| {
            Some(healthy(k) - if t < 60.0 { 0.0 } else { 4.0 })
        });
        assert_eq!(invalid_at(&run), None);
    }

    #[test]
    fn missing_data_is_invalid_after_one_second() {
        let run = fly(120.0, |t, k| (t < 60.0).then(|| healthy(k)));
        let (t, check) = invalid_at(&run).unwrap();
        assert_eq!(check, Px4Check::DataMissing);
        assert!((61.0..61.2).contains(&t), "{t}");
    }
}
