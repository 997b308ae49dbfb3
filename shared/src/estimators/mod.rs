//! Air-data estimators behind one interface.
//!
//! Input: one [`SensorFrame`] at a time (IMU, attitude, altitude every frame; GNSS and
//! pitot only when a new sample exists; control inputs where logged). Output per step: an
//! [`Estimate`] with steady and turbulent wind (NED), airspeed, AoA, sideslip, their 1-sigma
//! uncertainties, estimated coefficients, innovations with their gates, and a [`Health`].
//!
//! - [`johansen2015`]: model-free pitot + GNSS Kalman filter (wind NED + pitot scale).
//! - [`recommended`]: per quantity the estimate the flight's evidence validates, with its
//!   source (the lift model inverted, [`lift_inversion`], or the kinematic AoA; side-force
//!   model or kinematic sideslip; calibrated pitot; turbulence EKF or steady wind), chosen
//!   by the gusts the lift model measures; [`bias_filter`] learns a model angle's bias where
//!   the lift model cannot be inverted.
//! - [`px4_wind`]: PX4's airspeed-selector wind estimator (wind NE + airspeed scale EKF,
//!   airspeed and zero-sideslip fusion).
//! - [`wenz2016`]: the 9-state EKF of seed 000, and its lateral extension.
//! - [`borup2016`]: the nonlinear model-based observer of seed 001.
//!
//! Every estimator checks its input ([`InputGuard`]): NaN, infinite or out-of-range values
//! and time going backwards are rejected and counted, never propagated; no estimator emits
//! NaN. GNSS gaps are bridged by an IMU velocity propagator ([`GroundVelocity`]) for a
//! limited time, then the estimators predict only.

pub mod bias_filter;
pub mod borup2016;
mod build;
pub mod johansen2015;
pub mod lift_inversion;
pub mod px4_wind;
pub mod recommended;
pub mod wenz2016;

pub use build::{build_all, build_for, Channels};

use crate::flightlog::Row;
use crate::frames::r_ned_from_body;
use crate::sim::aero::Controls;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Standard gravity used by the estimators, m/s^2.
pub const GRAVITY_MPS2: f64 = 9.81;

/// One frame of sensor data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFrame {
    /// Time, s.
    pub t_s: f64,
    /// Specific force, body FRD, m/s^2.
    pub acc_body_mps2: Vector3<f64>,
    /// Body rates, rad/s.
    pub gyro_body_radps: Vector3<f64>,
    /// AHRS attitude (roll, pitch, yaw), rad.
    pub euler_rad: [f64; 3],
    /// Height above ground, m.
    pub alt_m: f64,
    /// New GNSS velocity over ground, NED, m/s.
    pub gnss_vel_ned_mps: Option<Vector3<f64>>,
    /// New pitot reading u_r^m, m/s.
    pub pitot_mps: Option<f64>,
    /// Control inputs, when all four are known.
    pub controls: Option<Controls>,
    /// Air density, kg/m^3, when measured.
    pub rho_kgm3: Option<f64>,
}

impl From<&Row> for SensorFrame {
    fn from(r: &Row) -> Self {
        let controls = match (r.aileron_rad, r.elevator_rad, r.rudder_rad, r.throttle) {
            (Some(a), Some(e), Some(rd), Some(t)) => Some(Controls {
                aileron_rad: a,
                elevator_rad: e,
                rudder_rad: rd,
                throttle: t,
            }),
            _ => None,
        };
        Self {
            t_s: r.t_s,
            acc_body_mps2: Vector3::from(r.acc_body_mps2),
            gyro_body_radps: Vector3::from(r.gyro_body_radps),
            euler_rad: r.euler_rad,
            alt_m: r.alt_m,
            gnss_vel_ned_mps: r.gnss_vel_ned_mps.map(Vector3::from),
            pitot_mps: r.pitot_mps,
            controls,
            rho_kgm3: r.rho_kgm3,
        }
    }
}

/// Health of an estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Health {
    /// Not enough data yet (no GNSS or pitot so far, or within the settling time).
    Initializing,
    /// Estimates are being corrected by measurements and are consistent.
    Converged,
    /// Converged states, but the motion does not excite some states (coefficients or
    /// wind components not being learnt); they are held by their prior.
    LowExcitation,
    /// Measurements are missing (GNSS or pitot gap): prediction only.
    Coasting,
    /// Innovations persistently inconsistent with the covariance, or a stability
    /// condition failed: do not trust.
    Diverged,
    /// This frame's input was rejected (NaN, out of range, time backwards).
    InputRejected,
    /// A nonlinear observer's sufficient stability conditions do not hold right now.
    StabilityUnproven,
}

/// One innovation (measurement minus prediction) with its gate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Innovation {
    /// Which measurement: "fz", "fy", "ub", "pitot", "tas", "beta".
    pub name: &'static str,
    /// Innovation, in the measurement's unit.
    pub value: f64,
    /// Its predicted standard deviation sqrt(H P H^T + R).
    pub sigma: f64,
    /// Gate in sigmas; innovations beyond it are rejected.
    pub gate_sigma: f64,
    /// Whether the update was applied.
    pub accepted: bool,
}

/// A value with its 1-sigma uncertainty.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Uncertain {
    /// Value.
    pub value: f64,
    /// 1-sigma.
    pub sigma: f64,
}

/// Estimated coefficients (those an estimator estimates).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Coefficients {
    /// C_L0 (or K C_L0 when K is folded in).
    pub c_l0: Option<Uncertain>,
    /// C_Lalpha, 1/rad (or K C_Lalpha).
    pub c_lalpha: Option<Uncertain>,
    /// Pitot scale gamma (true u_r = gamma u_r^m).
    pub gamma: Option<Uncertain>,
    /// Side-force slope C_Ybeta, 1/rad (lateral extension).
    pub c_ybeta: Option<Uncertain>,
}

/// Counters of rejected input, by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RejectCounts {
    /// NaN or infinite values.
    pub non_finite: u64,
    /// Values outside their physical range.
    pub out_of_range: u64,
    /// Time not increasing.
    pub time_backwards: u64,
    /// Innovations outside their gate.
    pub gated: u64,
}

/// Output of one estimator step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// Time of the frame, s.
    pub t_s: f64,
    /// Reset counter of the estimator.
    pub epoch: u32,
    /// Time of the first frame of this epoch, s (where a copy must start to reproduce it).
    pub epoch_start_t_s: f64,
    /// Steady wind, NED, m/s.
    pub wind_steady_ned_mps: [Uncertain; 3],
    /// Turbulent wind, NED, m/s (zero for estimators without turbulence states).
    pub wind_turb_ned_mps: [Uncertain; 3],
    /// Airspeed, m/s.
    pub airspeed_mps: Uncertain,
    /// Angle of attack, rad (the estimator's best: lift model where available).
    pub alpha_rad: Uncertain,
    /// Angle of attack from the wind triangle, rad.
    pub alpha_kinematic_rad: f64,
    /// Sideslip, rad.
    pub beta_rad: Uncertain,
    /// Estimated coefficients.
    pub coefficients: Coefficients,
    /// Innovations of this step (up to four).
    pub innovations: [Option<Innovation>; 4],
    /// Health.
    pub health: Health,
    /// Rejected input so far this epoch.
    pub rejected: RejectCounts,
    /// Stability conditions of a nonlinear observer (`borup2016`), where it has them.
    pub conditions: Option<borup2016::ObserverConditions>,
    /// Where each quantity came from, for estimators that choose between sources
    /// (`recommended`).
    pub sources: Option<recommended::Sources>,
    /// The pitot's health, for estimators that monitor it (`recommended`).
    pub pitot: Option<crate::health::monitor::PitotVerdict>,
}

impl Estimate {
    /// A neutral estimate (no information) at a time.
    pub fn empty(t_s: f64, epoch: u32) -> Self {
        Self {
            t_s,
            epoch,
            epoch_start_t_s: t_s,
            wind_steady_ned_mps: [Uncertain::default(); 3],
            wind_turb_ned_mps: [Uncertain::default(); 3],
            airspeed_mps: Uncertain::default(),
            alpha_rad: Uncertain::default(),
            alpha_kinematic_rad: 0.0,
            beta_rad: Uncertain::default(),
            coefficients: Coefficients::default(),
            innovations: [None; 4],
            health: Health::Initializing,
            rejected: RejectCounts::default(),
            conditions: None,
            sources: None,
            pitot: None,
        }
    }

    /// Total wind (steady + turbulent), NED, m/s.
    pub fn wind_ned_mps(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| self.wind_steady_ned_mps[i].value + self.wind_turb_ned_mps[i].value)
    }

    /// Whether every number in the estimate is finite.
    pub fn is_finite(&self) -> bool {
        let u = |x: &Uncertain| x.value.is_finite() && x.sigma.is_finite();
        self.wind_steady_ned_mps.iter().all(u)
            && self.wind_turb_ned_mps.iter().all(u)
            && u(&self.airspeed_mps)
            && u(&self.alpha_rad)
            && u(&self.beta_rad)
            && self.alpha_kinematic_rad.is_finite()
            && [
                self.coefficients.c_l0,
                self.coefficients.c_lalpha,
                self.coefficients.gamma,
                self.coefficients.c_ybeta,
            ]
            .iter()
            .flatten()
            .all(u)
    }
}

/// Stall margin: alpha_stall minus the estimated AoA, with its 3-sigma lower bound.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StallMargin {
    /// alpha_stall - alpha, rad.
    pub margin_rad: f64,
    /// margin - 3 sigma_alpha, rad: the margin is at least this with 99.7 % confidence.
    pub lower_3sigma_rad: f64,
}

/// The stall margin of an estimate.
pub fn stall_margin(alpha_stall_rad: f64, estimate: &Estimate) -> StallMargin {
    let m = alpha_stall_rad - estimate.alpha_rad.value;
    StallMargin {
        margin_rad: m,
        lower_3sigma_rad: m - 3.0 * estimate.alpha_rad.sigma,
    }
}

/// What an estimator knows about the aircraft: from the flight log's metadata or an
/// aircraft file. Also what a node tells the ground it flies
/// ([`crate::protocol::NodeDescription`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AircraftInfo {
    /// Mass, kg.
    pub mass_kg: Option<f64>,
    /// Wing area, m^2.
    pub wing_area_m2: Option<f64>,
    /// Wing span, m.
    pub wing_span_m: Option<f64>,
    /// Air density, kg/m^3.
    pub rho_kgm3: f64,
    /// Full model, for model-based estimators.
    pub model: Option<crate::aircraft::Aircraft>,
}

impl AircraftInfo {
    /// From an aircraft parameter set.
    pub fn from_aircraft(ac: &crate::aircraft::Aircraft) -> Self {
        Self {
            mass_kg: Some(ac.mass.mass_kg),
            wing_area_m2: Some(ac.geometry.wing_area_m2),
            wing_span_m: Some(ac.geometry.wing_span_m),
            rho_kgm3: ac.environment.rho_kgm3,
            model: Some(ac.clone()),
        }
    }

    /// From flight-log metadata (no model).
    pub fn from_metadata(m: &crate::flightlog::Metadata) -> Self {
        Self {
            mass_kg: m.mass_kg,
            wing_area_m2: m.wing_area_m2,
            wing_span_m: m.wing_span_m,
            rho_kgm3: m.rho_kgm3.unwrap_or(1.225),
            model: None,
        }
    }

    /// K = rho S / (2 m), 1/m, when mass and wing area are known.
    pub fn lift_k_per_m(&self) -> Option<f64> {
        match (self.mass_kg, self.wing_area_m2) {
            (Some(m), Some(s)) => Some(self.rho_kgm3 * s / (2.0 * m)),
            _ => None,
        }
    }

    /// Aspect ratio, when span and area are known.
    pub fn aspect_ratio(&self) -> Option<f64> {
        match (self.wing_span_m, self.wing_area_m2) {
            (Some(b), Some(s)) => Some(b * b / s),
            _ => None,
        }
    }
}

/// The common interface of the estimators.
pub trait Estimator: Send + Sync + std::fmt::Debug {
    /// Stable name (`johansen2015`, `wenz2016`, ...).
    fn name(&self) -> &'static str;
    /// Processes one frame.
    fn step(&mut self, frame: &SensorFrame) -> Estimate;
    /// Back to the initial state and covariance, keeping the configuration; the epoch
    /// increments.
    fn reset(&mut self);
    /// Reset counter.
    fn epoch(&self) -> u32;
    /// The configuration as JSON-compatible text (for status reports).
    fn config_summary(&self) -> String;
}

/// Why a frame (or, for [`check_pitot`] and [`check_gnss`], one optional part of it) was
/// rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// NaN or infinity in IMU, attitude, altitude or time.
    #[error("non-finite value in a required channel")]
    NonFinite,
    /// A required value outside its physical range.
    #[error("required value out of range")]
    OutOfRange,
    /// Time not after the previous frame's.
    #[error("time not increasing")]
    TimeBackwards,
}

/// Largest pitot reading and GNSS ground speed the estimators take, m/s.
pub const MAX_SPEED_MPS: f64 = 150.0;

/// A pitot reading the estimators may use: finite, within 0 to [`MAX_SPEED_MPS`].
pub fn check_pitot(p: f64) -> Result<f64, Rejection> {
    if !p.is_finite() {
        Err(Rejection::NonFinite)
    } else if !(0.0..=MAX_SPEED_MPS).contains(&p) {
        Err(Rejection::OutOfRange)
    } else {
        Ok(p)
    }
}

/// A GNSS velocity the estimators may use: finite, at most [`MAX_SPEED_MPS`].
pub fn check_gnss(v: Vector3<f64>) -> Result<Vector3<f64>, Rejection> {
    if !v.iter().all(|x| x.is_finite()) {
        Err(Rejection::NonFinite)
    } else if v.norm() > MAX_SPEED_MPS {
        Err(Rejection::OutOfRange)
    } else {
        Ok(v)
    }
}

/// Input checking shared by the estimators.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InputGuard {
    last_t_s: Option<f64>,
    /// Counters.
    pub counts: RejectCounts,
}

/// Which parts of a frame may be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckedFrame {
    /// Time step since the last accepted frame, s (0 for the first).
    pub dt_s: f64,
    /// GNSS velocity, if present and valid.
    pub gnss_vel_ned_mps: Option<Vector3<f64>>,
    /// Pitot, if present and valid.
    pub pitot_mps: Option<f64>,
    /// Controls, if present and valid.
    pub controls: Option<Controls>,
}

impl InputGuard {
    /// Checks a frame. `Err` means the whole frame is rejected (required part bad);
    /// otherwise bad optional parts are dropped from the returned frame and counted.
    pub fn check(&mut self, f: &SensorFrame) -> Result<CheckedFrame, Rejection> {
        let finite = f.t_s.is_finite()
            && f.acc_body_mps2.iter().all(|v| v.is_finite())
            && f.gyro_body_radps.iter().all(|v| v.is_finite())
            && f.euler_rad.iter().all(|v| v.is_finite())
            && f.alt_m.is_finite();
        if !finite {
            self.counts.non_finite += 1;
            return Err(Rejection::NonFinite);
        }
        let in_range = f
            .acc_body_mps2
            .iter()
            .all(|v| v.abs() < 20.0 * GRAVITY_MPS2)
            && f.gyro_body_radps.iter().all(|v| v.abs() < 35.0)
            && f.euler_rad[0].abs() <= std::f64::consts::PI + 1e-6
            && f.euler_rad[1].abs() <= std::f64::consts::FRAC_PI_2 + 1e-6
            && f.euler_rad[2].abs() <= 2.0 * std::f64::consts::PI + 1e-6
            && f.alt_m > -1000.0
            && f.alt_m < 20_000.0;
        if !in_range {
            self.counts.out_of_range += 1;
            return Err(Rejection::OutOfRange);
        }
        let dt = match self.last_t_s {
            Some(t0) if f.t_s <= t0 => {
                self.counts.time_backwards += 1;
                return Err(Rejection::TimeBackwards);
            }
            Some(t0) => f.t_s - t0,
            None => 0.0,
        };
        self.last_t_s = Some(f.t_s);
        let gnss = f.gnss_vel_ned_mps.and_then(|v| self.counted(check_gnss(v)));
        let pitot = f.pitot_mps.and_then(|p| self.counted(check_pitot(p)));
        let controls = f.controls.and_then(|c| {
            let vals = [c.aileron_rad, c.elevator_rad, c.rudder_rad, c.throttle];
            if !vals.iter().all(|v| v.is_finite()) {
                self.counts.non_finite += 1;
                None
            } else if vals[..3].iter().any(|v| v.abs() > 1.6)
                || !(-0.01..=1.01).contains(&c.throttle)
            {
                self.counts.out_of_range += 1;
                None
            } else {
                Some(c)
            }
        });
        Ok(CheckedFrame {
            dt_s: dt,
            gnss_vel_ned_mps: gnss,
            pitot_mps: pitot,
            controls,
        })
    }

    /// The value, or `None` with the rejection counted.
    fn counted<T>(&mut self, checked: Result<T, Rejection>) -> Option<T> {
        match checked {
            Ok(v) => Some(v),
            Err(Rejection::NonFinite) => {
                self.counts.non_finite += 1;
                None
            }
            Err(_) => {
                self.counts.out_of_range += 1;
                None
            }
        }
    }

    /// Forgets the time of the last frame (after a reset).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// Ground velocity at every frame: a complementary filter of GNSS and IMU. Between fixes the
/// velocity is propagated with the IMU (`v' = R f + g`); at a fix it moves towards the GNSS
/// velocity with time constant `tau_s` (0 = jump to it). High frequencies then come from the
/// accelerometers (small noise), low frequencies from GNSS, which keeps GNSS velocity noise
/// out of the wind triangle's AoA. Fresh for at most `max_gap_s` after the last fix.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundVelocity {
    v_ned_mps: Option<Vector3<f64>>,
    age_s: f64,
    /// Longest gap bridged by propagation, s.
    pub max_gap_s: f64,
    /// Blending time constant, s.
    pub tau_s: f64,
}

impl GroundVelocity {
    /// A propagator that bridges gaps up to `max_gap_s` and blends GNSS with `tau_s`.
    pub fn new(max_gap_s: f64, tau_s: f64) -> Self {
        Self {
            v_ned_mps: None,
            age_s: f64::INFINITY,
            max_gap_s,
            tau_s,
        }
    }

    /// Advances by a frame; returns the velocity if it is fresh enough.
    pub fn update(
        &mut self,
        dt_s: f64,
        r_ned_from_body: &Matrix3<f64>,
        acc_body_mps2: &Vector3<f64>,
        gnss: Option<Vector3<f64>>,
    ) -> Option<Vector3<f64>> {
        if let Some(v) = self.v_ned_mps.as_mut() {
            *v += (r_ned_from_body * acc_body_mps2 + Vector3::new(0.0, 0.0, GRAVITY_MPS2)) * dt_s;
            self.age_s += dt_s;
        }
        if let Some(g) = gnss {
            let since_fix = self.age_s;
            self.v_ned_mps = Some(match self.v_ned_mps {
                Some(v) if self.tau_s > 0.0 && since_fix <= self.max_gap_s => {
                    let k = 1.0 - (-since_fix / self.tau_s).exp();
                    v + (g - v) * k
                }
                _ => g,
            });
            self.age_s = 0.0;
        }
        self.current()
    }

    /// The velocity, if fresh.
    pub fn current(&self) -> Option<Vector3<f64>> {
        self.v_ned_mps.filter(|_| self.age_s <= self.max_gap_s)
    }

    /// Time since the last GNSS fix, s.
    pub fn age_s(&self) -> f64 {
        self.age_s
    }

    /// Forgets everything.
    pub fn reset(&mut self) {
        *self = Self::new(self.max_gap_s, self.tau_s);
    }
}

/// Rotation body to NED from a frame's Euler angles.
pub fn frame_rotation(f: &SensorFrame) -> Matrix3<f64> {
    r_ned_from_body(f.euler_rad[0], f.euler_rad[1], f.euler_rad[2])
}

/// Scalar Kalman update in Joseph form, O(n^2): for measurement row `h`, innovation `y`
/// and variance `r`, updates `x` and `p` and returns the innovation's sigma and whether it
/// passed the gate.
pub fn scalar_update<const N: usize>(
    x: &mut nalgebra::SVector<f64, N>,
    p: &mut nalgebra::SMatrix<f64, N, N>,
    h: &nalgebra::SVector<f64, N>,
    y: f64,
    r: f64,
    gate_sigma: f64,
) -> (f64, bool) {
    let ph = *p * h;
    let s = h.dot(&ph) + r;
    if !(s.is_finite() && s > 0.0) {
        return (f64::NAN, false);
    }
    let sigma = s.sqrt();
    if !(y.is_finite() && y.abs() <= gate_sigma * sigma) {
        return (sigma, false);
    }
    let k = ph / s;
    *x += k * y;
    // Joseph form (I - k h) P (I - k h)^T + k r k^T, expanded to outer products:
    // P - k (P h)^T - (P h) k^T + k (h^T P h + r) k^T, computed on the upper triangle and
    // mirrored, so the result is exactly symmetric.
    for i in 0..N {
        for j in i..N {
            let v = p[(i, j)] - k[i] * ph[j] - ph[i] * k[j] + k[i] * k[j] * s;
            p[(i, j)] = v;
            p[(j, i)] = v;
        }
    }
    (sigma, true)
}

/// Names of every estimator. A name's position is its wire id
/// ([`crate::wire::estimator_id`]), so new estimators are appended here whatever their
/// place in [`build_all`].
pub const ESTIMATOR_NAMES: [&str; 7] = [
    "johansen2015",
    "wenz2016",
    "wenz2016_lateral",
    "borup2016",
    "borup2016_accel",
    "px4_wind",
    "recommended",
];

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{SMatrix, SVector};

    #[test]
    fn joseph_update_matches_textbook_and_stays_symmetric() {
        let mut x = SVector::<f64, 3>::new(1.0, 2.0, 3.0);
        let a = SMatrix::<f64, 3, 3>::new(2.0, 0.3, 0.1, 0.3, 1.0, 0.2, 0.1, 0.2, 0.5);
        let mut p = a;
        let h = SVector::<f64, 3>::new(1.0, -0.5, 0.2);
        let (y, r) = (0.7, 0.3);
        // textbook
        let s = (h.transpose() * a * h)[0] + r;
        let k = a * h / s;
        let x_ref = x + k * y;
        let p_ref = a - k * h.transpose() * a;
        let (_, ok) = scalar_update(&mut x, &mut p, &h, y, r, 5.0);
        assert!(ok);
        assert!((x - x_ref).norm() < 1e-12);
        assert!((p - p_ref).norm() < 1e-12);
        assert_eq!(p, p.transpose());
    }

    #[test]
    fn gate_rejects_outliers() {
        let mut x = SVector::<f64, 2>::zeros();
        let mut p = SMatrix::<f64, 2, 2>::identity();
        let h = SVector::<f64, 2>::new(1.0, 0.0);
        let (sigma, ok) = scalar_update(&mut x, &mut p, &h, 100.0, 1.0, 5.0);
        assert!(!ok && (sigma - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(x, SVector::<f64, 2>::zeros());
    }

    #[test]
    fn guard_rejects_and_counts() {
        let mut g = InputGuard::default();
        let ok = SensorFrame {
            t_s: 1.0,
            acc_body_mps2: Vector3::new(0.0, 0.0, -9.8),
            gyro_body_radps: Vector3::zeros(),
            euler_rad: [0.0; 3],
            alt_m: 100.0,
            gnss_vel_ned_mps: Some(Vector3::new(f64::NAN, 0.0, 0.0)),
            pitot_mps: Some(-3.0),
            controls: None,
            rho_kgm3: None,
        };
        let c = g.check(&ok).unwrap();
        assert!(c.gnss_vel_ned_mps.is_none() && c.pitot_mps.is_none());
        assert_eq!((g.counts.non_finite, g.counts.out_of_range), (1, 1));
        assert!(g.check(&ok).is_err(), "same time again");
        assert_eq!(g.counts.time_backwards, 1);
        let mut bad = ok;
        bad.t_s = 2.0;
        bad.acc_body_mps2.x = f64::INFINITY;
        assert!(g.check(&bad).is_err());
        assert_eq!(g.counts.non_finite, 2);
    }
}

/// Air data from ground velocity and a wind estimate with covariance: the wind triangle
/// (seed 000 eqs. 3-6) and first-order uncertainty. Returns (airspeed, alpha, beta) each
/// with its sigma, and the body relative velocity.
pub fn air_data_with_sigma(
    r_ned_from_body: &Matrix3<f64>,
    v_ned_mps: &Vector3<f64>,
    wind_ned_mps: &Vector3<f64>,
    wind_cov: &Matrix3<f64>,
) -> ([Uncertain; 3], Vector3<f64>) {
    let rt = r_ned_from_body.transpose();
    let vr = rt * (v_ned_mps - wind_ned_mps);
    let va = vr.norm().max(1e-3);
    let (u, v, w) = (vr.x, vr.y, vr.z);
    let alpha = w.atan2(u);
    let beta = (v / va).clamp(-1.0, 1.0).asin();
    // d(va, alpha, beta)/d(vr); d vr / d wind = -R^T
    let uw2 = (u * u + w * w).max(1e-6);
    let d_va = vr / va;
    let d_alpha = Vector3::new(-w / uw2, 0.0, u / uw2);
    let cb = (1.0 - (v / va).powi(2)).max(1e-6).sqrt();
    let d_beta = (Vector3::new(0.0, 1.0 / va, 0.0) - vr * (v / (va * va * va))) / cb;
    let cov_vr = rt * wind_cov * rt.transpose();
    let sig = |g: &Vector3<f64>| (g.dot(&(cov_vr * g))).max(0.0).sqrt();
    (
        [
            Uncertain {
                value: va,
                sigma: sig(&d_va),
            },
            Uncertain {
                value: alpha,
                sigma: sig(&d_alpha),
            },
            Uncertain {
                value: beta,
                sigma: sig(&d_beta),
            },
        ],
        vr,
    )
}

/// Exponentially forgetting information (Gramian) of the measurements an estimator has
/// used: `G = sum exp(-(t - t_i)/tau) h_i h_i^T / r_i`. A state whose information-only
/// variance `(G^-1)_ii` stays above its threshold is not being learnt from the data.
/// Forgetting is applied in steps of 0.1 s and the variances are recomputed once a second,
/// which keeps the monitor off the estimators' per-step cost.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcitationMonitor<const N: usize> {
    gram: nalgebra::SMatrix<f64, N, N>,
    tau_s: f64,
    pending_s: f64,
    since_variances_s: f64,
    variances: Option<nalgebra::SVector<f64, N>>,
}

impl<const N: usize> ExcitationMonitor<N> {
    /// A monitor with forgetting time `tau_s`.
    pub fn new(tau_s: f64) -> Self {
        Self {
            gram: nalgebra::SMatrix::zeros(),
            tau_s,
            pending_s: 0.0,
            since_variances_s: 0.0,
            variances: None,
        }
    }

    /// Forgets for `dt_s`.
    pub fn decay(&mut self, dt_s: f64) {
        self.pending_s += dt_s;
        self.since_variances_s += dt_s;
        if self.pending_s >= 0.1 {
            self.gram *= (-self.pending_s / self.tau_s).exp();
            self.pending_s = 0.0;
        }
    }

    /// Adds one scalar measurement row with variance `r` (upper triangle only; the lower
    /// one is filled in when the variances are computed).
    pub fn add(&mut self, h: &nalgebra::SVector<f64, N>, r: f64) {
        let w = 1.0 / r;
        for i in 0..N {
            let hi = h[i] * w;
            if hi == 0.0 {
                continue;
            }
            for j in i..N {
                self.gram[(i, j)] += hi * h[j];
            }
        }
    }

    /// Information-only variance of each state (infinite where nothing is known), at most a
    /// second old. `prior_info` is added to the diagonal to regularise.
    pub fn variances(
        &mut self,
        prior_info: &nalgebra::SVector<f64, N>,
    ) -> nalgebra::SVector<f64, N> {
        match self.variances {
            Some(v) if self.since_variances_s < 1.0 => v,
            _ => {
                let mut g = self.gram;
                for i in 0..N {
                    for j in 0..i {
                        g[(i, j)] = g[(j, i)];
                    }
                }
                g += nalgebra::SMatrix::<f64, N, N>::from_diagonal(prior_info);
                let v = match g.try_inverse() {
                    Some(inv) => inv.diagonal(),
                    None => nalgebra::SVector::repeat(f64::INFINITY),
                };
                self.variances = Some(v);
                self.since_variances_s = 0.0;
                v
            }
        }
    }

    /// Whether the recent motion taught the horizontal wind (states 0 and 1, variance below
    /// 0.5 (m/s)^2) and the pitot scale (state `gamma`, sigma below 0.05), each state with a
    /// prior information of 1e6: the `converged` / `low_excitation` decision of the pitot +
    /// GNSS filters.
    pub fn wind_and_scale_learnt(&mut self, gamma: usize) -> bool {
        let var = self.variances(&nalgebra::SVector::repeat(1e-6));
        !(var[0] > 0.5 || var[1] > 0.5 || var[gamma] > 0.05f64.powi(2))
    }

    /// Clears the information.
    pub fn reset(&mut self) {
        *self = Self::new(self.tau_s);
    }
}

/// The last check of every estimator step: an estimate holding a non-finite number is
/// replaced by the last good one, flagged [`Health::Diverged`] (no estimator emits NaN); a
/// good one becomes the new last good estimate.
pub fn publish(
    last: &mut Option<Estimate>,
    e: Estimate,
    frame: &SensorFrame,
    epoch: u32,
    counts: RejectCounts,
) -> Estimate {
    if !e.is_finite() {
        let mut back = rejected(last.as_ref(), frame, epoch, counts);
        back.health = Health::Diverged;
        return back;
    }
    *last = Some(e);
    e
}

/// The estimate returned for a rejected frame: the last good one (or an empty one), at the
/// frame's time when that is usable, flagged [`Health::InputRejected`], with the counters.
pub fn rejected(
    last: Option<&Estimate>,
    frame: &SensorFrame,
    epoch: u32,
    counts: RejectCounts,
) -> Estimate {
    let mut e = last.copied().unwrap_or_else(|| Estimate::empty(0.0, epoch));
    if frame.t_s.is_finite() {
        e.t_s = frame.t_s;
    }
    e.innovations = [None; 4];
    e.health = Health::InputRejected;
    e.rejected = counts;
    e
}
