//! Model-discrepancy diagnosis: where a model (aircraft file + sensor models) and a
//! measured flight disagree, which catalog effect is missing, how large it is, and how much
//! better the model gets with it.
//!
//! # Residuals (equation error)
//!
//! At every GNSS sample k (time `t_k`, velocity `v_k`) with a next one, using the measured
//! kinematics and a wind that is constant over each time segment (`segment_s`, fitted as a
//! nuisance parameter):
//!
//! - `gnss_n`, `gnss_e`, `gnss_d` (m/s): the velocity change `v_{k+1} - v_k` minus the
//!   integral of `R(attitude - attitude bias) (accel - accel bias) + g` over
//!   `[t_k - latency, t_{k+1} - latency]` (trapezoids on the IMU rows). Sees GNSS latency,
//!   accelerometer biases, attitude biases; needs no aircraft model and no wind.
//! - `pitot` (m/s): the pitot reading at `t_k - latency` minus the model's reading
//!   (`pitot_scale`, `pitot_bias_pa`) of the body-x relative velocity `R^T (v_k - wind)`,
//!   where `v_k` is the GNSS velocity smoothed with the IMU over +-[`VEL_SMOOTH_S`]
//!   (`Dataset::smoothed_velocity`: the wind triangle's angles get a third of the GNSS noise).
//! - `acc_y`, `acc_z` (deg): the wind-triangle sideslip and AoA (from the relative
//!   velocity above) minus the sideslip and AoA at which the aircraft model
//!   (`sim::aero::forces_moments` with the measured rates and controls, divided by the mass,
//!   plus the accelerometer bias) produces the measured y and z specific force. GNSS noise
//!   and turbulence make the wind-triangle angles noisy; as model inputs, that noise would
//!   bias the fit of every lift and side-force effect (regression dilution: a lift curve
//!   fitted to noisy AoA comes out too flat); as the compared quantity it is only noise.
//!   The AoA is solved on the attached-flow branch (`solve_attached`) unless the wind
//!   triangle's is 3 deg past the model's maximum lift: past stall the force is not
//!   monotonic, and the root nearest a noisy AoA would follow the noise.
//! - `acc_x` (m/s^2): the accelerometer minus the model's x specific force at the AoA and
//!   sideslip solved above (the x force's slope with the AoA is about the weight, so the
//!   wind triangle's AoA noise would otherwise dominate this channel).
//!
//! The model's forces use the airspeed of the pitot (through the model's pitot
//! corrections): it sees the gusts along the body x axis, which the wind triangle with a
//! segment's wind does not; with the wind triangle's airspeed, slow longitudinal gusts
//! mimic a lift or drag scale of several percent on clean flights.
//!
//! The air-data channels (`pitot`, `acc_x`, `acc_y`, `acc_z`) are evaluated at
//! [`AERO_SAMPLES`] instants across each epoch (the velocity carried there by the
//! integrated accelerometer) and averaged: each instant is self-consistent, and the
//! accelerometer's white noise, the floor of `acc_x`, falls with the square root of their
//! number. Whether the aircraft is stalled is decided once per epoch, at its first instant,
//! and a stalled epoch is evaluated there only (see the constant).
//!
//! The aerodynamic channels need the aircraft file and all four control inputs.
//!
//! Every candidate effect is the simulator's own effect (`sim::Effects`), so the model the
//! diagnosis fits is exactly the one the simulator flies.
//!
//! # Selection
//!
//! Segments alternate between a training and a held-out set. In each round, every
//! candidate not yet selected is fitted on the training set together with the effects
//! already selected and the training winds (Levenberg-Marquardt, residuals weighted by the
//! baseline's robust per-channel scatter). The fitted effect values are then judged on the
//! held-out set, where only the winds are re-fitted. A candidate is accepted when
//! (a) it lowers the held-out weighted sum of squares by at least [`MIN_HOLDOUT_GAIN`],
//! (b) the Bayesian information criterion on the training set, with the sample count
//! deflated by the residuals' autocorrelation, falls by more than [`MIN_BIC_DROP`], and
//! (c) its value is at least [`MIN_Z`] standard deviations from nominal and (d) at least
//! the effect's resolution ([`min_effect`]) from nominal. The held-out gain of (a) is
//! measured on the channels the effect shows in (a lift effect touches two of seven
//! channels): the best single channel's, provided the effect's channels together gain; among the accepted candidates the largest held-out gain on all channels wins
//! the round; rounds repeat up to `max_effects` while something is accepted.
//!
//! A GNSS latency is fitted and judged on the three GNSS channels alone (they need no model
//! and no wind); in turbulence the air-data channels' time alignment is confounded with the
//! gusts' dynamics and shows an apparent latency of 15-50 ms on clean flights. Its cost is
//! not convex in the latency, so its fit starts from the best of a 25 ms grid.

// Numeric code over parallel per-channel arrays: indexed loops read better here.
#![allow(clippy::needless_range_loop)]

use crate::aircraft::Aircraft;
use crate::estimators::SensorFrame;
use crate::flightlog::Row;
use crate::frames::{air_data, r_ned_from_body, wrap_pi};
use crate::sim::aero::{forces_moments, Controls};
use crate::sim::effects::Effects;
use crate::sim::sensors::pitot_reading;
use nalgebra::{DMatrix, DVector, Vector3};
use serde::Serialize;
use std::collections::BTreeMap;

/// Epochs averaged for the residual RMS figures (1 s at 5 Hz GNSS).
pub const SMOOTH_EPOCHS: usize = 5;

/// Half-width of the window of GNSS samples that make the velocity of the wind triangle, s.
pub const VEL_SMOOTH_S: f64 = 1.0;

/// Instants per GNSS epoch at which the air-data channels are evaluated (and averaged).
/// With 4 instead of 1, the `acc_x` floor halves (clean excitation flight: 0.0126 -> 0.0063
/// m/s^2), so lift effects halve `acc_x` (a lift scale of 0.9: 1.9x -> 3.1x) and the
/// pitch-rate lift is fitted without most of its turbulence bias (`sysid` seed 111: 9.29
/// -> 9.74 for 10). Stalled epochs are evaluated at their first instant only: past the stall
/// the model's z force is nearly flat in the AoA, the solved AoA is ill-conditioned, and
/// with four instants on them a deep-stall flight's stall angle was fitted 0.161 for 0.18
/// (0.173 with one).
pub const AERO_SAMPLES: usize = 4;

/// Residual channels.
pub const CHANNELS: [&str; 7] = [
    "gnss_n", "gnss_e", "gnss_d", "pitot", "acc_x", "acc_y", "acc_z",
];
const NCH: usize = 7;

/// Held-out weighted sum of squares must fall by at least this fraction.
pub const MIN_HOLDOUT_GAIN: f64 = 0.05;
/// The training BIC must fall by more than this.
pub const MIN_BIC_DROP: f64 = 10.0;
/// An accepted value is at least this many standard deviations from nominal.
pub const MIN_Z: f64 = 5.0;

/// Why a diagnosis cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DiagnoseError {
    /// Too little data.
    #[error("the log is too short for a diagnosis: {what}")]
    TooShort {
        /// What is short.
        what: String,
    },
    /// A channel the diagnosis needs is missing.
    #[error("the log has no {what}")]
    Missing {
        /// What is missing.
        what: String,
    },
    /// A candidate that does not exist.
    #[error("unknown candidate effect '{0}'")]
    UnknownCandidate(String),
}

/// A candidate effect: a named, physically parameterised change to the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Catalog ID.
    pub id: &'static str,
    /// Value of the nominal model.
    pub nominal: f64,
    /// Finite-difference step.
    pub step: f64,
    /// Physical range of the value.
    pub range: (f64, f64),
    /// Needs the aircraft model and the control inputs.
    pub aerodynamic: bool,
    /// Channels it shows in (indices into [`CHANNELS`]).
    pub channels: &'static [usize],
    /// Smallest departure from nominal worth naming (the diagnosis's resolution: a
    /// statistically clear but smaller value is reported among the candidates, not named).
    pub min_effect: f64,
    /// Starting values tried first, `(from, to, step)`, where the cost is not convex in the
    /// value (the fit starts from the best of them).
    pub start_grid: Option<(f64, f64, f64)>,
    /// Fitted and judged on the GNSS channels alone, then held at that value.
    pub gnss_only: bool,
}

impl Candidate {
    /// The starting values of [`Candidate::start_grid`].
    fn grid(&self) -> Option<Vec<f64>> {
        let (from, to, step) = self.start_grid?;
        let n = ((to - from) / step + 1e-9).floor() as usize;
        Some((0..=n).map(|k| from + step * k as f64).collect())
    }
}

/// Every candidate the diagnosis fits (the catalog of `../shared/spec/effects.md`).
pub fn candidates(aircraft: Option<&Aircraft>) -> Vec<Candidate> {
    let alpha0 = aircraft.map_or(0.4, |a| a.aero.stall_alpha0_rad);
    let c = |id, nominal, step, range, aerodynamic, channels| Candidate {
        id,
        nominal,
        step,
        range,
        aerodynamic,
        channels,
        min_effect: min_effect(id),
        start_grid: None,
        gnss_only: false,
    };
    vec![
        c("pitot_scale", 1.0, 1e-4, (0.3, 3.0), false, &[3]),
        c("pitot_bias_pa", 0.0, 0.05, (-500.0, 500.0), false, &[3]),
        // a latency's cost is not convex (it slides the IMU record past the GNSS epochs);
        // in turbulence the air-data channels' time alignment is confounded with the gusts'
        // dynamics (gust-driven accelerations lag the gusts), which shows as an apparent
        // latency of tens of milliseconds on clean flights, while the GNSS channels need no
        // aircraft model and no wind
        Candidate {
            start_grid: Some((0.0, 0.5, 0.025)),
            gnss_only: true,
            ..c(
                "gnss_latency_s",
                0.0,
                0.03, // over several IMU rows: row-to-row noise would dominate a shorter difference
                (0.0, 1.0),
                false,
                &[0, 1, 2, 3, 4, 5, 6],
            )
        },
        c("accel_bias_x", 0.0, 1e-3, (-5.0, 5.0), false, &[0, 1, 2, 4]),
        c("accel_bias_y", 0.0, 1e-3, (-5.0, 5.0), false, &[0, 1, 2, 5]),
        c("accel_bias_z", 0.0, 1e-3, (-5.0, 5.0), false, &[0, 1, 2, 6]),
        c(
            "roll_bias_rad",
            0.0,
            1e-4,
            (-0.5, 0.5),
            false,
            &[0, 1, 2, 5, 6],
        ),
        c(
            "pitch_bias_rad",
            0.0,
            1e-4,
            (-0.5, 0.5),
            false,
            &[0, 1, 2, 3, 4, 6],
        ),
        c("cl_delta_e", 0.0, 1e-3, (-5.0, 5.0), true, &[4, 6]),
        c("cl_q", 0.0, 1e-2, (-50.0, 50.0), true, &[4, 6]),
        // nor is a stall angle's (the branch of the lift curve an AoA is on changes with it)
        Candidate {
            start_grid: Some((0.08, 0.40, 0.02)),
            ..c("stall_alpha0_rad", alpha0, 1e-3, (0.05, 1.0), true, &[4, 6])
        },
        c("lift_scale", 1.0, 1e-4, (0.3, 3.0), true, &[4, 6]),
        c("drag_scale", 1.0, 1e-4, (0.2, 5.0), true, &[4, 6]),
        c("thrust_scale", 1.0, 1e-4, (0.2, 5.0), true, &[4]),
        c("mass_scale", 1.0, 1e-4, (0.3, 3.0), true, &[4, 5, 6]),
        c("cy_beta", 0.0, 1e-3, (-5.0, 5.0), true, &[5]),
    ]
}

/// Smallest departure from nominal that the diagnosis names, per effect.
pub fn min_effect(id: &str) -> f64 {
    match id {
        "pitot_scale" => 0.01,
        "pitot_bias_pa" => 3.0,
        "gnss_latency_s" => 0.03,
        "accel_bias_x" | "accel_bias_y" | "accel_bias_z" => 0.05,
        "roll_bias_rad" | "pitch_bias_rad" => 0.005,
        "cl_delta_e" | "cy_beta" => 0.05,
        "cl_q" => 1.0,
        "stall_alpha0_rad" => 0.02,
        "lift_scale" | "mass_scale" => 0.02,
        "thrust_scale" => 0.03,
        "drag_scale" => 0.05,
        _ => 0.0,
    }
}

/// Options of a diagnosis.
#[derive(Debug, Clone)]
pub struct DiagnoseOptions {
    /// Length of a wind segment, s.
    pub segment_s: f64,
    /// At most this many effects.
    pub max_effects: usize,
    /// Only these candidates (`None`: all applicable).
    pub only: Option<Vec<String>>,
}

impl Default for DiagnoseOptions {
    fn default() -> Self {
        Self {
            segment_s: 30.0,
            max_effects: 3,
            only: None,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct ImuRow {
    t_s: f64,
    acc: [f64; 3],
    gyro: [f64; 3],
    euler: [f64; 3],
    pitot: Option<f64>,
    controls: Option<Controls>,
}

#[derive(Debug, Clone, Copy)]
struct Epoch {
    /// Index of the first sample in `Dataset::gnss`.
    i0: usize,
    t0: f64,
    v0: Vector3<f64>,
    t1: f64,
    v1: Vector3<f64>,
    seg: usize,
}

/// The measured flight prepared for the fit.
#[derive(Debug, Clone)]
pub struct Dataset {
    rows: Vec<ImuRow>,
    /// GNSS velocity samples (time, NED velocity).
    gnss: Vec<(f64, Vector3<f64>)>,
    epochs: Vec<Epoch>,
    segments: usize,
    rho: f64,
    gravity: f64,
    aero: bool,
    /// Notes on what could not be used.
    pub notes: Vec<String>,
}

impl Dataset {
    /// Prepares a flight: rows must be in time order (the log reader checks it).
    pub fn new(
        rows: &[Row],
        aircraft: Option<&Aircraft>,
        segment_s: f64,
    ) -> Result<Self, DiagnoseError> {
        let mut notes = Vec::new();
        let imu: Vec<ImuRow> = rows
            .iter()
            .map(|r| {
                let f = SensorFrame::from(r);
                ImuRow {
                    t_s: f.t_s,
                    acc: f.acc_body_mps2.into(),
                    gyro: f.gyro_body_radps.into(),
                    euler: f.euler_rad,
                    pitot: f.pitot_mps,
                    controls: f.controls,
                }
            })
            .collect();
        let gnss: Vec<(f64, Vector3<f64>)> = rows
            .iter()
            .filter_map(|r| r.gnss_vel_ned_mps.map(|v| (r.t_s, Vector3::from(v))))
            .collect();
        if gnss.len() < 50 {
            return Err(DiagnoseError::TooShort {
                what: format!("{} GNSS velocity samples, at least 50 needed", gnss.len()),
            });
        }
        if imu.iter().filter(|r| r.pitot.is_some()).count() < 50 {
            return Err(DiagnoseError::Missing {
                what: "pitot readings (at least 50 needed)".into(),
            });
        }
        let t_start = imu.first().map_or(0.0, |r| r.t_s);
        let t_end = imu.last().map_or(0.0, |r| r.t_s);
        let duration = t_end - t_start;
        let mut segments = (duration / segment_s).floor() as usize;
        if segments < 2 {
            return Err(DiagnoseError::TooShort {
                what: format!(
                    "{duration:.0} s of flight: at least 2 wind segments of {segment_s} s (one for training, one held out) are needed"
                ),
            });
        }
        // a last partial segment joins the one before
        segments = segments.max(1);
        let mut epochs = Vec::new();
        for (i0, w) in gnss.windows(2).enumerate() {
            let (t0, v0) = w[0];
            let (t1, v1) = w[1];
            if t1 - t0 > 2.0 || t1 <= t0 {
                continue; // a GNSS gap: no consistency interval across it
            }
            let seg = (((t0 - t_start) / segment_s).floor() as usize).min(segments - 1);
            epochs.push(Epoch {
                i0,
                t0,
                v0,
                t1,
                v1,
                seg,
            });
        }
        let controls = imu.iter().filter(|r| r.controls.is_some()).count();
        let aero = match aircraft {
            None => {
                notes.push(
                    "no aircraft model: only sensor effects (pitot, GNSS, accelerometer, attitude) are tested".into(),
                );
                false
            }
            Some(_) if controls * 2 < imu.len() => {
                notes.push(format!(
                    "control inputs in {controls} of {} rows (aileron, elevator, rudder and throttle all needed): aerodynamic effects are not tested",
                    imu.len()
                ));
                false
            }
            Some(_) => true,
        };
        let rho = rows
            .iter()
            .find_map(|r| r.rho_kgm3)
            .or_else(|| aircraft.map(|a| a.environment.rho_kgm3))
            .unwrap_or(1.225);
        let gravity = aircraft.map_or(9.80665, |a| a.environment.gravity_mps2);
        Ok(Self {
            rows: imu,
            gnss,
            epochs,
            segments,
            rho,
            gravity,
            aero,
            notes,
        })
    }

    /// Whether the aerodynamic channels are available.
    pub fn has_aero(&self) -> bool {
        self.aero
    }

    /// Index of the last row at or before `t`.
    fn row_at(&self, t: f64) -> usize {
        last_row_at(&self.rows, t)
    }

    /// Row values linearly interpolated at `t` (attitude with yaw unwrapped).
    fn interp(&self, t: f64) -> ImuRow {
        let i = self.row_at(t);
        let a = self.rows[i];
        let Some(b) = self.rows.get(i + 1) else {
            return a;
        };
        let f = ((t - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
        let l = |x: f64, y: f64| x + f * (y - x);
        let l3 = |x: [f64; 3], y: [f64; 3]| [l(x[0], y[0]), l(x[1], y[1]), l(x[2], y[2])];
        let mut euler = l3(a.euler, b.euler);
        euler[2] = wrap_pi(a.euler[2] + f * wrap_pi(b.euler[2] - a.euler[2]));
        ImuRow {
            t_s: t,
            acc: l3(a.acc, b.acc),
            gyro: l3(a.gyro, b.gyro),
            euler,
            pitot: self.pitot_at(t, i),
            controls: if f < 0.5 { a.controls } else { b.controls },
        }
    }

    /// Pitot reading at `t`: interpolated between the readings around it, when both are
    /// within 0.25 s.
    fn pitot_at(&self, t: f64, i: usize) -> Option<f64> {
        let before = self.rows[..=i]
            .iter()
            .rev()
            .take(64)
            .find_map(|r| r.pitot.map(|p| (r.t_s, p)))?;
        let after = self.rows[i + 1..]
            .iter()
            .take(64)
            .find_map(|r| r.pitot.map(|p| (r.t_s, p)));
        match after {
            Some((ta, pa)) if ta - before.0 < 0.5 && ta > before.0 => {
                Some(before.1 + (t - before.0) / (ta - before.0) * (pa - before.1))
            }
            _ if t - before.0 < 0.25 => Some(before.1),
            _ => None,
        }
    }

    /// The specific force in NED plus gravity at a row, with the attitude and accelerometer
    /// corrections of the effects.
    fn kinematic_accel(&self, r: &ImuRow, e: &Effects) -> Vector3<f64> {
        let rm = r_ned_from_body(
            r.euler[0] - e.roll_bias_rad,
            r.euler[1] - e.pitch_bias_rad,
            r.euler[2],
        );
        let a = Vector3::new(
            r.acc[0] - e.accel_bias_mps2[0],
            r.acc[1] - e.accel_bias_mps2[1],
            r.acc[2] - e.accel_bias_mps2[2],
        );
        rm * a + Vector3::new(0.0, 0.0, self.gravity)
    }

    /// Cumulative integral of the kinematic acceleration at every row (trapezoids), with
    /// the accelerations themselves: `integral(ta, tb)` is then two interpolations.
    pub(crate) fn prefix(&self, e: &Effects) -> Prefix {
        let acc: Vec<Vector3<f64>> = self
            .rows
            .iter()
            .map(|r| self.kinematic_accel(r, e))
            .collect();
        let mut cum = Vec::with_capacity(acc.len());
        let mut c = Vector3::zeros();
        for i in 0..acc.len() {
            if i > 0 {
                c += 0.5 * (acc[i] + acc[i - 1]) * (self.rows[i].t_s - self.rows[i - 1].t_s);
            }
            cum.push(c);
        }
        Prefix { acc, cum }
    }

    /// The cumulative integral at `t` (the acceleration linear between rows).
    fn cum_at(&self, p: &Prefix, t: f64) -> Vector3<f64> {
        let i = self.row_at(t);
        let Some(next) = self.rows.get(i + 1) else {
            return p.cum[i];
        };
        let dt = (t - self.rows[i].t_s).max(0.0);
        let h = next.t_s - self.rows[i].t_s;
        let slope = (p.acc[i + 1] - p.acc[i]) / h;
        p.cum[i] + p.acc[i] * dt + 0.5 * slope * dt * dt
    }

    /// The inertial velocity at GNSS sample `i` (at its time minus the latency `tau`): the
    /// mean over the samples within [`VEL_SMOOTH_S`] of it of each sample carried to that
    /// time by the kinematic acceleration's integral. GNSS velocity noise, which would be
    /// noise in the wind triangle's angles (0.1 m/s vertical is 0.3 deg of AoA at 18 m/s),
    /// falls with the square root of the samples; the window is symmetric, so a constant
    /// accelerometer or attitude error carries the samples before and after by opposite
    /// amounts and cancels in the mean.
    fn smoothed_velocity(&self, prefix: &Prefix, i: usize, tau: f64) -> Vector3<f64> {
        let (ti, _) = self.gnss[i];
        let ci = self.cum_at(prefix, ti - tau);
        let mut sum = Vector3::zeros();
        let mut n = 0usize;
        let mut add = |j: usize| {
            let (tj, vj) = self.gnss[j];
            sum += vj + ci - self.cum_at(prefix, tj - tau);
            n += 1;
        };
        add(i);
        // outwards while within the window and without a gap
        let (mut lo, mut hi) = (i, i);
        while lo > 0
            && ti - self.gnss[lo - 1].0 <= VEL_SMOOTH_S
            && self.gnss[lo].0 - self.gnss[lo - 1].0 <= 2.0
        {
            lo -= 1;
            add(lo);
        }
        while hi + 1 < self.gnss.len()
            && self.gnss[hi + 1].0 - ti <= VEL_SMOOTH_S
            && self.gnss[hi + 1].0 - self.gnss[hi].0 <= 2.0
        {
            hi += 1;
            add(hi);
        }
        sum / n as f64
    }

    /// Residuals of one epoch (NaN: not available), and the flight condition there.
    fn residual(
        &self,
        k: usize,
        e: &Effects,
        prefix: &Prefix,
        ac: Option<&Aircraft>,
        wind: &Vector3<f64>,
    ) -> ([f64; NCH], Condition) {
        let ep = &self.epochs[k];
        let tau = e.gnss_latency_s;
        let mut r = [f64::NAN; NCH];
        let integral = self.cum_at(prefix, ep.t1 - tau) - self.cum_at(prefix, ep.t0 - tau);
        let dv = ep.v1 - ep.v0 - integral;
        r[0] = dv.x;
        r[1] = dv.y;
        r[2] = dv.z;
        // the air-data channels at AERO_SAMPLES instants across the epoch, averaged: each
        // instant is self-consistent (the x force follows the instantaneous controls and
        // airspeed, so averaging the inputs instead would not be), and the accelerometer's
        // and pitot's white noise falls with the square root of the instants
        let v_start = self.smoothed_velocity(prefix, ep.i0, tau);
        let c_start = self.cum_at(prefix, ep.t0 - tau);
        let h = (ep.t1 - ep.t0) / AERO_SAMPLES as f64;
        let mut sum = [0.0; 4];
        let mut n = [0usize; 4];
        let mut cond = Condition::default();
        let mut instants = AERO_SAMPLES;
        for j in 0..AERO_SAMPLES {
            let t = ep.t0 - tau + h * j as f64;
            let v = v_start + self.cum_at(prefix, t) - c_start;
            // whether the aircraft is stalled is decided once per epoch, at its first
            // instant (the smoothed velocity's), and the other instants are solved on the
            // same branch
            let branch = (j > 0).then(|| cond.alpha_deg.to_radians());
            let (a, c, stalled) = self.air_residual(t, &v, e, ac, wind, branch);
            for i in 0..4 {
                if a[i].is_finite() {
                    sum[i] += a[i];
                    n[i] += 1;
                }
            }
            if j == 0 {
                cond = c;
                if stalled {
                    // a stalled epoch at its first instant only: past the stall the model's
                    // z force is nearly flat in the AoA, the solved AoA is ill-conditioned
                    // and its error is not white noise that more instants average out (with
                    // four, a deep-stall flight's stall angle was fitted 0.161 for 0.18,
                    // with one 0.173)
                    instants = 1;
                    break;
                }
            }
        }
        for i in 0..4 {
            // an instant the model cannot reproduce makes the epoch unavailable
            if n[i] == instants {
                r[3 + i] = sum[i] / n[i] as f64;
            } else if i == 0 && n[i] * 2 >= instants {
                r[3] = sum[0] / n[0] as f64; // pitot readings come at their own rate
            }
        }
        (r, cond)
    }

    /// The air-data residuals `[pitot, acc_x, acc_y, acc_z]` at time `t` with the inertial
    /// velocity `v_ned` there (NaN: not available), the flight condition, and whether the
    /// AoA was solved on the post-stall branch. The AoA that decides whether the aircraft
    /// is stalled is `alpha_branch_rad`, the wind triangle's here when `None`.
    fn air_residual(
        &self,
        t: f64,
        v_ned: &Vector3<f64>,
        e: &Effects,
        ac: Option<&Aircraft>,
        wind: &Vector3<f64>,
        alpha_branch_rad: Option<f64>,
    ) -> ([f64; 4], Condition, bool) {
        let mut r = [f64::NAN; 4];
        let mut stalled = false;
        let row = self.interp(t);
        let rm = r_ned_from_body(
            row.euler[0] - e.roll_bias_rad,
            row.euler[1] - e.pitch_bias_rad,
            row.euler[2],
        );
        let v_rel = rm.transpose() * (v_ned - wind);
        let air = air_data(&v_rel);
        if let Some(p) = row.pitot {
            r[0] = p - pitot_reading(v_rel.x, self.rho, e.pitot_scale, e.pitot_bias_pa, 0.0);
        }
        let mut cond = Condition {
            alpha_deg: air.alpha_rad.to_degrees(),
            airspeed_mps: air.airspeed_mps,
            bank_deg: (row.euler[0] - e.roll_bias_rad).to_degrees(),
            pitch_rate_dps: row.gyro[1].to_degrees(),
            elevator_deg: f64::NAN,
            throttle: f64::NAN,
        };
        if let (true, Some(ac), Some(ctrl)) = (self.aero, ac, row.controls) {
            cond.elevator_deg = ctrl.elevator_rad.to_degrees();
            cond.throttle = ctrl.throttle;
            let (acc, omega) = (row.acc, Vector3::from(row.gyro));
            let m = ac.mass.mass_kg * e.mass_scale;
            // the airspeed that makes the forces: the pitot's (it sees the gusts along the
            // body x axis, which the wind triangle with a segment's wind does not), through
            // the model's pitot corrections; the wind triangle's where there is no reading
            let airspeed = match row.pitot {
                Some(p) => {
                    let u = ((p / e.pitot_scale).powi(2) - 2.0 * e.pitot_bias_pa / self.rho)
                        .max(0.0)
                        .sqrt();
                    u / (air.alpha_rad.cos() * air.beta_rad.cos()).max(0.5)
                }
                _ => air.airspeed_mps,
            };
            let force = |alpha: f64, beta: f64| -> Vector3<f64> {
                let v = airspeed
                    * Vector3::new(
                        alpha.cos() * beta.cos(),
                        beta.sin(),
                        alpha.sin() * beta.cos(),
                    );
                forces_moments(ac, e, self.rho, &v, &omega, &ctrl).force_body_n / m
                    + Vector3::from(e.accel_bias_mps2)
            };
            let (a_kin, b_kin) = (air.alpha_rad, air.beta_rad);
            // y and z: the sideslip and AoA at which the model produces the measured specific
            // force, against the wind triangle's (gusts and GNSS noise are noise in the wind
            // triangle's angles, so they stay out of the model's inputs: no regression
            // dilution)
            let b_model = solve(b_kin, |b| force(a_kin, b).y - acc[1]);
            if let Some(b) = b_model {
                r[2] = (b_kin - b).to_degrees();
            }
            let a_model = solve_attached(a_kin, alpha_branch_rad.unwrap_or(a_kin), |a| {
                force(a, b_kin).z - acc[2]
            });
            if let Some((a, post_stall)) = a_model {
                stalled = post_stall;
                r[3] = (a_kin - a).to_degrees();
                // x: the axial force the model makes at that AoA (the x force's slope with
                // the AoA is about the weight, so the wind triangle's AoA noise would
                // dominate this channel and reward any effect that flattens it)
                r[1] = acc[0] - force(a, b_model.unwrap_or(b_kin)).x;
            }
        }
        (r, cond, stalled)
    }
}

/// Index of the last row at or before `t` (the first when none is), as a binary search
/// would find it: from the index a uniform rate would give, walked to the right one (rows
/// are in time order; a log at a steady rate needs a step or two).
fn last_row_at(rows: &[ImuRow], t: f64) -> usize {
    let n = rows.len();
    if n < 2 {
        return 0;
    }
    let (t_first, t_last) = (rows[0].t_s, rows[n - 1].t_s);
    let guess = if t_last > t_first {
        ((t - t_first) / (t_last - t_first) * (n - 1) as f64).clamp(0.0, (n - 1) as f64)
    } else {
        0.0
    };
    let mut i = guess as usize;
    while i + 1 < n && rows[i + 1].t_s <= t {
        i += 1;
    }
    while i > 0 && rows[i].t_s > t {
        i -= 1;
    }
    i
}

/// A root of `f` near `x0` (Newton with a numerical derivative, steps of at most 0.1 rad,
/// within 0.35 rad of `x0`); `None` when the model is insensitive there or does not reach
/// the value.
fn solve(x0: f64, f: impl Fn(f64) -> f64) -> Option<f64> {
    let mut x = x0;
    for _ in 0..12 {
        let y = f(x);
        if y.abs() < 1e-7 {
            return Some(x);
        }
        let h = 1e-4;
        let d = (f(x + h) - f(x - h)) / (2.0 * h);
        if d.abs() < 1e-3 {
            return None;
        }
        x -= (y / d).clamp(-0.1, 0.1);
        if (x - x0).abs() > 0.35 {
            return None;
        }
    }
    (f(x).abs() < 1e-4).then_some(x)
}

/// Past the model's maximum lift by more than this, the wind-triangle AoA says the aircraft
/// is stalled (it is well above the AoA noise, about 0.5 deg).
const POST_STALL_MARGIN_RAD: f64 = 0.05;

/// The AoA at which the model's z force `f` (minus the measured one) is zero, on the
/// attached-flow branch, where the z force falls as the AoA grows (more lift), searched near
/// the wind-triangle AoA `x0` (on the post-stall branch instead when `x_branch`, the AoA
/// that decides, is more than [`POST_STALL_MARGIN_RAD`] past the maximum lift: the aircraft
/// is stalled). Past stall
/// the model's force is not monotonic: the root nearest to a noisy wind-triangle AoA would
/// be on whichever branch the noise points to, and a model with an
/// early stall would "explain" the noise. The inverse is therefore single-valued: when the
/// measured force needs more lift than the model can make, the answer is the angle of
/// maximum lift plus the missing force over the attached-flow slope (a continuous penalty,
/// so that a fit cannot gain by lowering the maximum lift below what was flown).
fn solve_attached(x0: f64, x_branch: f64, f: impl Fn(f64) -> f64) -> Option<(f64, bool)> {
    let h = 1e-4;
    let slope = |x: f64| (f(x + h) - f(x - h)) / (2.0 * h);
    // a point on the attached branch at or below x0
    let mut lo = x0;
    let mut d_lo = slope(lo);
    while d_lo >= -1e-3 {
        lo -= 0.02;
        if x0 - lo > 0.35 {
            return None;
        }
        d_lo = slope(lo);
    }
    // a wind-triangle AoA clearly past the model's maximum lift (more than the AoA noise):
    // the aircraft is stalled, and the root is on the post-stall branch
    // (the peak is at or above `lo`: only a deciding AoA more than the margin above `lo`
    // can be past it)
    if x_branch - lo > POST_STALL_MARGIN_RAD {
        let peak = bisect(lo, x0.max(x_branch), 30, |m| slope(m) < -1e-3).0;
        if x_branch - peak > POST_STALL_MARGIN_RAD && f(peak) <= 0.0 {
            let mut hi = peak;
            while f(hi) <= 0.0 {
                hi += 0.02;
                if hi - x0 > 0.35 {
                    break;
                }
            }
            if f(hi) > 0.0 {
                let (a, b) = bisect(peak, hi, 40, |m| f(m) <= 0.0);
                return Some((0.5 * (a + b), true));
            }
        }
    }
    // Newton from there while the slope stays negative (`d` is the slope at `x`)
    let (mut x, mut d) = (lo, d_lo);
    let mut y = f(x);
    for _ in 0..12 {
        if y.abs() < 1e-7 {
            return Some((x, false));
        }
        let next = x - (y / d).clamp(-0.1, 0.1);
        let d_next = slope(next);
        if d_next >= -1e-3 {
            break; // past the maximum lift: bracket below
        }
        (x, d) = (next, d_next);
        if (x - x0).abs() > 0.35 {
            return None;
        }
        y = f(x);
    }
    if y.abs() < 1e-4 {
        return Some((x, false)); // (the slope at `x` is negative)
    }
    // the angle of maximum lift: slope changes sign between a and b
    let mut a = lo.min(x);
    while f(a) < 0.0 {
        // the measured force needs less lift than at `a`: go lower on the branch
        a -= 0.05;
        if x0 - a > 0.5 {
            return None;
        }
    }
    let mut b = a;
    while slope(b) < -1e-3 {
        b += 0.02;
        if b - x0 > 0.6 {
            return None;
        }
    }
    let peak = bisect(a, b, 30, |m| slope(m) < -1e-3).0;
    if f(peak) <= 0.0 {
        // the root is on the branch below the peak: bisection (f falls with x there)
        let (mut lo, hi) = (lo.min(peak - 1e-6), peak);
        while f(lo) < 0.0 {
            lo -= 0.05;
            if x0 - lo > 0.5 {
                return None;
            }
        }
        let (a, b) = bisect(lo, hi, 40, |m| f(m) > 0.0);
        return Some((0.5 * (a + b), false));
    }
    let s_ref = slope(peak - 0.1);
    (s_ref < -1e-3).then(|| (peak + f(peak) / -s_ref, false))
}

/// `n` halvings of `[a, b]`, the lower end kept where `low(m)` holds: the final bracket.
fn bisect(mut a: f64, mut b: f64, n: usize, low: impl Fn(f64) -> bool) -> (f64, f64) {
    for _ in 0..n {
        let m = 0.5 * (a + b);
        if low(m) {
            a = m;
        } else {
            b = m;
        }
    }
    (a, b)
}

/// Cumulative kinematic integral on the rows, for one set of sensor corrections.
#[derive(Debug, Clone)]
pub(crate) struct Prefix {
    acc: Vec<Vector3<f64>>,
    cum: Vec<Vector3<f64>>,
}

fn prefix_key(e: &Effects) -> [u64; 5] {
    [
        e.roll_bias_rad.to_bits(),
        e.pitch_bias_rad.to_bits(),
        e.accel_bias_mps2[0].to_bits(),
        e.accel_bias_mps2[1].to_bits(),
        e.accel_bias_mps2[2].to_bits(),
    ]
}

/// The flight condition at an epoch, for the residual statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Condition {
    /// AoA from the wind triangle with the fitted wind, deg.
    pub alpha_deg: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Bank, deg.
    pub bank_deg: f64,
    /// Pitch rate, deg/s.
    pub pitch_rate_dps: f64,
    /// Elevator, deg (NaN without controls).
    pub elevator_deg: f64,
    /// Throttle (NaN without controls).
    pub throttle: f64,
}

/// A model: the effects' values and the segment winds.
#[derive(Debug, Clone)]
struct Fit {
    /// Fitted effect values, in the order of `ids`.
    values: Vec<f64>,
    sigmas: Vec<f64>,
    winds: Vec<Vector3<f64>>,
    /// Weighted sum of squares over the fitted segments.
    sse: f64,
    /// The same per channel (without the winds' priors).
    sse_ch: [f64; NCH],
    n: usize,
}

impl Fit {
    /// Weighted sum of squares on some channels.
    fn sse_on(&self, channels: &[usize]) -> f64 {
        channels.iter().map(|&c| self.sse_ch[c]).sum()
    }
}

struct Problem<'a> {
    data: &'a Dataset,
    ac: Option<&'a Aircraft>,
    /// The model without candidates (the aircraft file's corrections).
    base: Effects,
    /// The last few prefixes computed, by their sensor corrections.
    cache: std::cell::RefCell<Vec<([u64; 5], std::rc::Rc<Prefix>)>>,
    /// Channel weights, 1/sigma (0: channel unused).
    weights: [f64; NCH],
}

/// The model's effects: the aircraft file's corrections with the candidates on top.
fn effects_of(base: &Effects, cands: &[Candidate], values: &[f64]) -> Effects {
    let mut e = *base;
    for (c, v) in cands.iter().zip(values) {
        let v = v.clamp(c.range.0, c.range.1);
        // in range by construction, so `compose` cannot refuse
        let _ = e.compose(c.id, v);
    }
    e
}

impl Problem<'_> {
    fn prefix(&self, e: &Effects) -> std::rc::Rc<Prefix> {
        let key = prefix_key(e);
        if let Some((_, p)) = self.cache.borrow().iter().find(|(k, _)| *k == key) {
            return p.clone();
        }
        let p = std::rc::Rc::new(self.data.prefix(e));
        let mut c = self.cache.borrow_mut();
        if c.len() >= 8 {
            c.remove(0);
        }
        c.push((key, p.clone()));
        p
    }

    fn residual(&self, k: usize, e: &Effects, wind: &Vector3<f64>) -> ([f64; NCH], Condition) {
        let p = self.prefix(e);
        self.data.residual(k, e, &p, self.ac, wind)
    }

    /// RMS per channel (physical units) of the 1-s means of the residuals of the given
    /// epochs ([`SMOOTH_EPOCHS`] consecutive epochs of one segment): white sensor noise,
    /// which no model explains, averages out; what a missing effect leaves does not.
    fn channel_rms(
        &self,
        e: &Effects,
        winds: &[Vector3<f64>],
        epochs: &[usize],
    ) -> [Option<f64>; NCH] {
        let mut s = [0.0; NCH];
        let mut n = [0usize; NCH];
        let res: Vec<(usize, [f64; NCH])> = epochs
            .iter()
            .map(|&k| {
                let seg = self.data.epochs[k].seg;
                (seg, self.residual(k, e, &winds[seg]).0)
            })
            .collect();
        for chunk in res.chunk_by(|a, b| a.0 == b.0) {
            for win in chunk.chunks(SMOOTH_EPOCHS) {
                for c in 0..NCH {
                    let v: Vec<f64> = win
                        .iter()
                        .map(|x| x.1[c])
                        .filter(|x| x.is_finite())
                        .collect();
                    if v.len() * 2 > win.len() {
                        let m = v.iter().sum::<f64>() / v.len() as f64;
                        s[c] += m * m;
                        n[c] += 1;
                    }
                }
            }
        }
        std::array::from_fn(|c| (n[c] > 0).then(|| (s[c] / n[c] as f64).sqrt()))
    }

    /// RMS per channel of the raw residuals (every epoch).
    fn raw_rms(&self, e: &Effects, winds: &[Vector3<f64>], epochs: &[usize]) -> [Option<f64>; NCH] {
        let mut s = [0.0; NCH];
        let mut n = [0usize; NCH];
        for &k in epochs {
            let (r, _) = self.residual(k, e, &winds[self.data.epochs[k].seg]);
            for c in 0..NCH {
                if r[c].is_finite() {
                    s[c] += r[c] * r[c];
                    n[c] += 1;
                }
            }
        }
        std::array::from_fn(|c| (n[c] > 0).then(|| (s[c] / n[c] as f64).sqrt()))
    }

    fn epochs_of(&self, segs: &[bool]) -> Vec<usize> {
        (0..self.data.epochs.len())
            .filter(|&k| segs[self.data.epochs[k].seg])
            .collect()
    }

    /// Weighted residuals of the epochs with the effects and winds.
    fn residuals(&self, epochs: &[usize], e: &Effects, winds: &[Vector3<f64>]) -> Vec<f64> {
        let mut out = Vec::with_capacity(epochs.len() * NCH);
        let p = self.prefix(e);
        for &k in epochs {
            let (r, _) = self
                .data
                .residual(k, e, &p, self.ac, &winds[self.data.epochs[k].seg]);
            for c in 0..NCH {
                out.push(if self.weights[c] == 0.0 {
                    0.0
                } else {
                    r[c] * self.weights[c] // NaN where not available
                });
            }
        }
        out
    }

    /// Levenberg-Marquardt on the effect values (`fit_ids`, starting at `start`; `fixed`
    /// effects held) and the winds of the segments in `segs`.
    fn fit(
        &self,
        fit: &[Candidate],
        start: &[f64],
        fixed: &[(Candidate, f64)],
        segs: &[bool],
        winds0: &[Vector3<f64>],
    ) -> Fit {
        let epochs = self.epochs_of(segs);
        let seg_list: Vec<usize> = (0..segs.len()).filter(|&s| segs[s]).collect();
        let np = fit.len();
        let nw = 3 * seg_list.len();
        let all: Vec<Candidate> = fit
            .iter()
            .copied()
            .chain(fixed.iter().map(|f| f.0))
            .collect();
        let mut values: Vec<f64> = start
            .iter()
            .copied()
            .chain(fixed.iter().map(|f| f.1))
            .collect();
        let mut winds = winds0.to_vec();
        // weak priors keep the winds bounded where a segment cannot tell them apart
        let prior = |w: &[Vector3<f64>]| -> f64 {
            seg_list
                .iter()
                .map(|&s| {
                    (w[s].x / 20.0).powi(2) + (w[s].y / 20.0).powi(2) + (w[s].z / 2.0).powi(2)
                })
                .sum()
        };
        // the residuals available at the start are the ones fitted: where one becomes
        // unavailable during the fit (the model cannot produce the measured force there) it
        // keeps its starting value, so that the fit cannot win by losing data
        let r_start = self.residuals(&epochs, &effects_of(&self.base, &all, &values), &winds);
        let cost = |vals: &[f64], w: &[Vector3<f64>]| -> (Vec<f64>, f64) {
            let mut r = self.residuals(&epochs, &effects_of(&self.base, &all, vals), w);
            for (x, x0) in r.iter_mut().zip(&r_start) {
                if !x0.is_finite() {
                    *x = 0.0;
                } else if !x.is_finite() {
                    *x = *x0;
                }
            }
            let s = r.iter().map(|x| x * x).sum::<f64>() + prior(w);
            (r, s)
        };
        let (mut r, mut sse) = cost(&values, &winds);
        let mut lambda = 1e-3;
        let mut jtj = DMatrix::<f64>::zeros(np + nw, np + nw);
        for _iter in 0..30 {
            // Jacobian: effect columns over every epoch, wind columns per segment
            let n = r.len();
            let mut j = DMatrix::<f64>::zeros(n, np + nw);
            for (c, cand) in fit.iter().enumerate() {
                // central differences, one-sided at the ends of the physical range
                let hi = (values[c] + cand.step).min(cand.range.1);
                let lo = (values[c] - cand.step).max(cand.range.0);
                let mut vp = values.clone();
                let mut vm = values.clone();
                vp[c] = hi;
                vm[c] = lo;
                let (rp, _) = cost(&vp, &winds);
                let (rm, _) = cost(&vm, &winds);
                for i in 0..n {
                    j[(i, c)] = (rp[i] - rm[i]) / (hi - lo).max(1e-12);
                }
            }
            for axis in 0..3 {
                let h = 0.01;
                let mut wp = winds.clone();
                let mut wm = winds.clone();
                for &s in &seg_list {
                    wp[s][axis] += h;
                    wm[s][axis] -= h;
                }
                let (rp, _) = cost(&values, &wp);
                let (rm, _) = cost(&values, &wm);
                for (row, &k) in epochs.iter().enumerate() {
                    let s = self.data.epochs[k].seg;
                    let col = np + 3 * seg_list.iter().position(|&x| x == s).unwrap_or(0) + axis;
                    for ch in 0..NCH {
                        let i = row * NCH + ch;
                        j[(i, col)] = (rp[i] - rm[i]) / (2.0 * h);
                    }
                }
            }
            let rv = DVector::from_vec(r.clone());
            jtj = j.transpose() * &j;
            let mut g = j.transpose() * rv;
            // priors' gradient and curvature
            for (q, &s) in seg_list.iter().enumerate() {
                for axis in 0..3 {
                    let sd = if axis == 2 { 2.0 } else { 20.0 };
                    let col = np + 3 * q + axis;
                    jtj[(col, col)] += 1.0 / (sd * sd);
                    g[col] += winds[s][axis] / (sd * sd);
                }
            }
            let mut improved = false;
            for _ in 0..8 {
                let mut a = jtj.clone();
                for d in 0..np + nw {
                    a[(d, d)] += lambda * (jtj[(d, d)] + 1e-12);
                }
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let step = chol.solve(&(-&g));
                let mut v2 = values.clone();
                for c in 0..np {
                    v2[c] = (v2[c] + step[c]).clamp(fit[c].range.0, fit[c].range.1);
                }
                let mut w2 = winds.clone();
                for (q, &s) in seg_list.iter().enumerate() {
                    for axis in 0..3 {
                        w2[s][axis] += step[np + 3 * q + axis];
                    }
                }
                let (r2, s2) = cost(&v2, &w2);
                if s2 < sse {
                    let rel = (sse - s2) / sse.max(1e-300);
                    values = v2;
                    winds = w2;
                    r = r2;
                    sse = s2;
                    lambda = (lambda / 3.0).max(1e-9);
                    improved = rel > 1e-9;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        let n = r_start
            .iter()
            .filter(|x| x.is_finite() && **x != 0.0)
            .count();
        let dof = (n as f64 - (np + nw) as f64).max(1.0);
        let scale = sse / dof;
        let sigmas = match jtj.clone().try_inverse() {
            Some(inv) => (0..np)
                .map(|c| (inv[(c, c)].max(0.0) * scale).sqrt())
                .collect(),
            None => vec![f64::INFINITY; np],
        };
        let mut sse_ch = [0.0; NCH];
        for (i, x) in r.iter().enumerate() {
            sse_ch[i % NCH] += x * x;
        }
        Fit {
            values: values[..np].to_vec(),
            sigmas,
            winds,
            sse,
            sse_ch,
            n,
        }
    }
}

fn rms_map(v: &[Option<f64>; NCH]) -> BTreeMap<String, f64> {
    CHANNELS
        .iter()
        .zip(v)
        .filter_map(|(c, x)| x.map(|x| (c.to_string(), x)))
        .collect()
}

/// An effect the diagnosis names.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoundEffect {
    /// Catalog ID.
    pub id: String,
    /// Fitted value (the effect's VALUE).
    pub value: f64,
    /// Standard deviation of the value (inflated for the residuals' autocorrelation).
    pub sigma: f64,
    /// Channels it shows in.
    pub channels: Vec<String>,
    /// Residual RMS on those channels before it was added.
    pub rms_before: BTreeMap<String, f64>,
    /// Residual RMS on those channels after.
    pub rms_after: BTreeMap<String, f64>,
}

/// One candidate's result in one round.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateResult {
    /// Round (0-based).
    pub round: usize,
    /// Catalog ID.
    pub id: String,
    /// Fitted value.
    pub value: f64,
    /// Its standard deviation.
    pub sigma: f64,
    /// Fractional fall of the held-out weighted sum of squares on the effect's channels.
    pub holdout_gain: f64,
    /// The same on all channels (ranks the candidates accepted in a round).
    pub holdout_gain_total: f64,
    /// Change of the training BIC (negative: better).
    pub delta_bic: f64,
    /// Accepted in this round.
    pub accepted: bool,
}

/// Residual RMS of one time segment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentStats {
    /// Start and end of the segment, s.
    pub t_s: (f64, f64),
    /// Held out (not used to fit the effects).
    pub held_out: bool,
    /// Fitted wind, NED, m/s.
    pub wind_ned_mps: [f64; 3],
    /// RMS per channel before.
    pub rms_before: BTreeMap<String, f64>,
    /// RMS per channel after.
    pub rms_after: BTreeMap<String, f64>,
}

/// Residual RMS in one bin of a flight condition.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConditionBin {
    /// Condition name (`alpha_deg`, `airspeed_mps`, ...).
    pub condition: String,
    /// Bin range.
    pub range: (f64, f64),
    /// Epochs in the bin.
    pub count: usize,
    /// RMS per channel before.
    pub rms_before: BTreeMap<String, f64>,
    /// RMS per channel after.
    pub rms_after: BTreeMap<String, f64>,
}

/// Residuals of every epoch, before and after, for plots.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ResidualSeries {
    /// Epoch times, s.
    pub t_s: Vec<f64>,
    /// Flight condition at each epoch (with the final model).
    pub condition: Vec<Condition>,
    /// Residuals before, per epoch, per channel (NaN: not available).
    pub before: Vec<[f64; NCH]>,
    /// After.
    pub after: Vec<[f64; NCH]>,
}

/// The result of a diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnosis {
    /// Effects named, in the order they were selected.
    pub effects: Vec<FoundEffect>,
    /// Residual RMS per channel (of 1-s means), nominal model (winds fitted).
    pub residual_rms_before: BTreeMap<String, f64>,
    /// Residual RMS per channel (of 1-s means), with the effects.
    pub residual_rms_after: BTreeMap<String, f64>,
    /// RMS of the raw residuals (every epoch), nominal model.
    pub raw_rms_before: BTreeMap<String, f64>,
    /// RMS of the raw residuals, with the effects.
    pub raw_rms_after: BTreeMap<String, f64>,
    /// Every candidate fitted, per round.
    pub candidates: Vec<CandidateResult>,
    /// Residual RMS by time segment.
    pub segments: Vec<SegmentStats>,
    /// Residual RMS by flight condition.
    pub conditions: Vec<ConditionBin>,
    /// What could not be tested, and why.
    pub notes: Vec<String>,
    /// Residual series (not serialised into the JSON report).
    #[serde(skip)]
    pub series: ResidualSeries,
}

/// Effective sample count of weighted residuals laid out epoch-major (lag-1
/// autocorrelation per channel).
fn effective_n(r: &[f64]) -> f64 {
    let r: Vec<f64> = r
        .iter()
        .map(|x| if x.is_finite() { *x } else { 0.0 })
        .collect();
    let mut total = 0.0;
    for c in 0..NCH {
        let x: Vec<f64> = r.iter().skip(c).step_by(NCH).copied().collect();
        let n = x.iter().filter(|v| **v != 0.0).count() as f64;
        if n < 3.0 {
            continue;
        }
        let var: f64 = x.iter().map(|v| v * v).sum::<f64>();
        let cov: f64 = x.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
        let rho = if var > 0.0 {
            (cov / var).clamp(0.0, 0.99)
        } else {
            0.0
        };
        total += n * (1.0 - rho) / (1.0 + rho);
    }
    total.max(1.0)
}

/// Runs the diagnosis of a flight against a model.
pub fn diagnose(
    rows: &[Row],
    aircraft: Option<&Aircraft>,
    options: &DiagnoseOptions,
) -> Result<Diagnosis, DiagnoseError> {
    let data = Dataset::new(rows, aircraft, options.segment_s)?;
    let mut notes = data.notes.clone();
    let mut cands: Vec<Candidate> = candidates(aircraft)
        .into_iter()
        .filter(|c| data.aero || !c.aerodynamic)
        .collect();
    if let Some(only) = &options.only {
        for id in only {
            if !candidates(aircraft).iter().any(|c| c.id == id) {
                return Err(DiagnoseError::UnknownCandidate(id.clone()));
            }
        }
        cands.retain(|c| only.iter().any(|o| o == c.id));
    }
    let nseg = data.segments;
    let train: Vec<bool> = (0..nseg).map(|s| s % 2 == 0).collect();
    let hold: Vec<bool> = (0..nseg).map(|s| s % 2 == 1).collect();
    let every: Vec<bool> = vec![true; nseg];
    let all_epochs: Vec<usize> = (0..data.epochs.len()).collect();

    let nominal = match aircraft {
        Some(a) => a
            .correction_effects()
            .map_err(|what| DiagnoseError::Missing {
                what: format!("valid corrections in the aircraft file ({what})"),
            })?,
        None => Effects::default(),
    };
    // baseline: winds only, unit weights, then robust weights from its residuals
    let mut p = Problem {
        data: &data,
        ac: aircraft,
        base: nominal,
        cache: Default::default(),
        weights: [1.0; NCH],
    };
    let zero_w = vec![Vector3::zeros(); nseg];
    let base0 = p.fit(&[], &[], &[], &every, &zero_w);
    let mut weights = [0.0; NCH];
    for (c, w) in weights.iter_mut().enumerate() {
        let mut v: Vec<f64> = all_epochs
            .iter()
            .filter_map(|&k| {
                let (r, _) = p.residual(k, &nominal, &base0.winds[data.epochs[k].seg]);
                r[c].is_finite().then_some(r[c])
            })
            .collect();
        if v.len() < 10 {
            continue;
        }
        let med = median(&mut v);
        let mut dev: Vec<f64> = v.iter().map(|x| (x - med).abs()).collect();
        let mad = median(&mut dev) * 1.4826;
        *w = 1.0 / mad.max(1e-6);
    }
    p.weights = weights;
    let base = p.fit(&[], &[], &[], &every, &base0.winds);
    let rms_before = p.channel_rms(&nominal, &base.winds, &all_epochs);

    // A candidate judged on the GNSS channels alone (`Candidate::gnss_only`) is held at its
    // value once selected.
    let mut gnss_weights = weights;
    for w in gnss_weights.iter_mut().skip(3) {
        *w = 0.0;
    }
    let pg = Problem {
        data: &data,
        ac: aircraft,
        base: nominal,
        cache: Default::default(),
        weights: gnss_weights,
    };
    // `free`: refitted with every new effect; `held`: fixed once selected
    let mut free: Vec<(Candidate, f64)> = Vec::new();
    let mut held: Vec<(Candidate, f64)> = Vec::new();
    let mut results = Vec::new();
    let mut found: Vec<FoundEffect> = Vec::new();
    let mut current_all = base.clone();
    let train_ep = p.epochs_of(&train);
    for round in 0..options.max_effects {
        let free_c: Vec<Candidate> = free.iter().map(|s| s.0).collect();
        let free_v: Vec<f64> = free.iter().map(|s| s.1).collect();
        let selected: Vec<(Candidate, f64)> = free.iter().chain(&held).copied().collect();
        // the current model on the training and held-out segments, on all channels (`p`)
        // and on the GNSS channels (`pg`)
        // (on the GNSS channels the selected effects are held: `refit_free` false)
        let current = |q: &Problem, refit_free: bool| -> (Fit, Fit, f64, f64) {
            let tr = if refit_free {
                q.fit(&free_c, &free_v, &held, &train, &current_all.winds)
            } else {
                let mut f = q.fit(&[], &[], &selected, &train, &current_all.winds);
                f.values = free_v.clone();
                f
            };
            let ho = q.fit(&[], &[], &selected, &hold, &current_all.winds);
            let mut all = held.clone();
            all.extend(free_c.iter().copied().zip(tr.values.iter().copied()));
            let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
            let r = q.residuals(&train_ep, &effects_of(&q.base, &c, &v), &tr.winds);
            let n_eff = effective_n(&r);
            let ratio = (tr.n as f64 / n_eff).max(1.0);
            (tr, ho, n_eff, ratio)
        };
        let cur = current(&p, true);
        let cur_g = if cands
            .iter()
            .any(|c| c.gnss_only && !selected.iter().any(|s| s.0.id == c.id))
        {
            Some(current(&pg, false))
        } else {
            None
        };
        let mut best: Option<(usize, f64, Fit)> = None;
        for cand in cands
            .iter()
            .filter(|c| !selected.iter().any(|s| s.0.id == c.id))
        {
            let (q, (cur_train, cur_hold, n_eff, n_ratio)) = match (&cur_g, cand.gnss_only) {
                (Some(g), true) => (&pg, g),
                _ => (&p, &cur),
            };
            // the candidate and what it is fitted with: a GNSS-only candidate alone (the
            // other effects held: the GNSS channels cannot see the aerodynamic ones)
            let (fc, mut start, others): (Vec<Candidate>, Vec<f64>, Vec<(Candidate, f64)>) =
                if cand.gnss_only {
                    let mut others = held.clone();
                    others.extend(free_c.iter().copied().zip(cur_train.values.iter().copied()));
                    (vec![*cand], vec![cand.nominal], others)
                } else {
                    let mut fc = free_c.clone();
                    fc.push(*cand);
                    let mut start = cur_train.values.clone();
                    start.push(cand.nominal);
                    (fc, start, held.clone())
                };
            // a cost that is not convex in the value: start from the best of a coarse grid
            if let Some(grid) = cand.grid() {
                let (oc, ov): (Vec<Candidate>, Vec<f64>) = others.iter().copied().unzip();
                let cost = |v: f64| -> f64 {
                    let mut vals = start.clone();
                    if let Some(last) = vals.last_mut() {
                        *last = v;
                    }
                    let e = effects_of(&effects_of(&q.base, &oc, &ov), &fc, &vals);
                    q.residuals(&train_ep, &e, &cur_train.winds)
                        .iter()
                        .filter(|x| x.is_finite())
                        .map(|x| x * x)
                        .sum()
                };
                let best_start = grid
                    .into_iter()
                    .map(|v| (v, cost(v)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map_or(cand.nominal, |b| b.0);
                if let Some(last) = start.last_mut() {
                    *last = best_start;
                }
            }
            let ft = q.fit(&fc, &start, &others, &train, &cur_train.winds);
            let mut fixed = others.clone();
            fixed.extend(fc.iter().copied().zip(ft.values.iter().copied()));
            let fh = q.fit(&[], &[], &fixed, &hold, &cur_hold.winds);
            // judged on the channels the effect shows in (an effect on one channel cannot
            // explain much of the total): the best single channel's, provided its channels
            // together gain (a channel dominated by gusts would otherwise hide what a bias
            // does to the GNSS channels)
            let own = 1.0 - fh.sse_on(cand.channels) / cur_hold.sse_on(cand.channels).max(1e-300);
            let gain = if own > 0.0 {
                cand.channels
                    .iter()
                    .filter(|&&c| cur_hold.sse_ch[c] > 0.0)
                    .map(|&c| 1.0 - fh.sse_ch[c] / cur_hold.sse_ch[c])
                    .fold(own, f64::max)
            } else {
                own
            };
            let total_gain = 1.0 - fh.sse / cur_hold.sse.max(1e-300);
            let delta_bic = n_eff * (ft.sse / cur_train.sse.max(1e-300)).ln() + n_eff.ln();
            let value = ft.values[fc.len() - 1];
            let sigma = ft.sigmas[fc.len() - 1] * n_ratio.sqrt();
            let z = (value - cand.nominal).abs() / sigma.max(1e-300);
            let ok = gain >= MIN_HOLDOUT_GAIN
                && delta_bic < -MIN_BIC_DROP
                && z >= MIN_Z
                && (value - cand.nominal).abs() >= cand.min_effect;
            results.push(CandidateResult {
                round,
                id: cand.id.to_string(),
                value,
                sigma,
                holdout_gain: gain,
                holdout_gain_total: total_gain,
                delta_bic,
                accepted: false,
            });
            // the round's winner: the most held-out evidence on all its problem's channels
            if ok && best.as_ref().is_none_or(|b| total_gain > b.1) {
                best = Some((results.len() - 1, total_gain, ft));
            }
        }
        let Some((idx, _, ft)) = best else {
            break;
        };
        results[idx].accepted = true;
        let id = results[idx].id.clone();
        let Some(cand) = cands.iter().find(|c| c.id == id).copied() else {
            break;
        };
        let (sel_c, sel_v): (Vec<Candidate>, Vec<f64>) = selected.iter().copied().unzip();
        let before_e = effects_of(&p.base, &sel_c, &sel_v);
        let before_rms = p.channel_rms(&before_e, &current_all.winds, &all_epochs);
        // refit on all the data
        let (value, sigma_fit, sigma_ratio, all_fit) = if cand.gnss_only {
            let g = pg.fit(&[cand], &ft.values, &selected, &every, &current_all.winds);
            let value = g.values.first().copied().unwrap_or(cand.nominal);
            held.push((cand, value));
            let all_fit = p.fit(&free_c, &free_v, &held, &every, &current_all.winds);
            let mut all = held.clone();
            all.extend(free_c.iter().copied().zip(all_fit.values.iter().copied()));
            let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
            let ratio = g.n as f64
                / effective_n(&pg.residuals(&all_epochs, &effects_of(&pg.base, &c, &v), &g.winds));
            let s = g.sigmas.first().copied().unwrap_or(f64::INFINITY);
            (value, s, ratio, all_fit)
        } else {
            let mut fc = free_c.clone();
            fc.push(cand);
            let all_fit = p.fit(&fc, &ft.values, &held, &every, &current_all.winds);
            free = fc
                .iter()
                .copied()
                .zip(all_fit.values.iter().copied())
                .collect();
            let mut all = held.clone();
            all.extend(free.iter().copied());
            let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
            let ratio = all_fit.n as f64
                / effective_n(&p.residuals(
                    &all_epochs,
                    &effects_of(&p.base, &c, &v),
                    &all_fit.winds,
                ));
            let value = all_fit.values.last().copied().unwrap_or(cand.nominal);
            let s = all_fit.sigmas.last().copied().unwrap_or(f64::INFINITY);
            (value, s, ratio, all_fit)
        };
        // the refit moves the effects selected earlier
        for f in found.iter_mut() {
            if let Some((_, v)) = free.iter().find(|(c, _)| c.id == f.id) {
                f.value = *v;
            }
        }
        let (all_c, all_v): (Vec<Candidate>, Vec<f64>) = free.iter().chain(&held).copied().unzip();
        let after_e = effects_of(&p.base, &all_c, &all_v);
        let after_rms = p.channel_rms(&after_e, &all_fit.winds, &all_epochs);
        let pick = |m: &[Option<f64>; NCH]| -> BTreeMap<String, f64> {
            cand.channels
                .iter()
                .filter_map(|&c| m[c].map(|x| (CHANNELS[c].to_string(), x)))
                .collect()
        };
        found.push(FoundEffect {
            id: cand.id.to_string(),
            value,
            sigma: sigma_fit * sigma_ratio.max(1.0).sqrt(),
            channels: cand
                .channels
                .iter()
                .filter(|&&c| before_rms[c].is_some())
                .map(|&c| CHANNELS[c].to_string())
                .collect(),
            rms_before: pick(&before_rms),
            rms_after: pick(&after_rms),
        });
        current_all = all_fit;
    }
    let selected: Vec<(Candidate, f64)> = free.iter().chain(&held).copied().collect();
    if found.is_empty() {
        notes.push("no candidate effect explains a significant part of the residual".into());
    }
    let sel_c: Vec<Candidate> = selected.iter().map(|s| s.0).collect();
    let sel_v: Vec<f64> = selected.iter().map(|s| s.1).collect();
    let final_e = effects_of(&p.base, &sel_c, &sel_v);
    let final_w = if selected.is_empty() {
        base.winds.clone()
    } else {
        current_all.winds.clone()
    };
    let rms_after = p.channel_rms(&final_e, &final_w, &all_epochs);

    // where: by segment and by flight condition
    let mut series = ResidualSeries::default();
    for k in 0..data.epochs.len() {
        let s = data.epochs[k].seg;
        let (rb, _) = p.residual(k, &nominal, &base.winds[s]);
        let (ra, cond) = p.residual(k, &final_e, &final_w[s]);
        series.t_s.push(data.epochs[k].t0);
        series.condition.push(cond);
        series.before.push(rb);
        series.after.push(ra);
    }
    let segments = (0..nseg)
        .map(|s| {
            let ep: Vec<usize> = all_epochs
                .iter()
                .copied()
                .filter(|&k| data.epochs[k].seg == s)
                .collect();
            let t0 = ep.first().map_or(0.0, |&k| data.epochs[k].t0);
            let t1 = ep.last().map_or(0.0, |&k| data.epochs[k].t1);
            SegmentStats {
                t_s: (t0, t1),
                held_out: hold[s],
                wind_ned_mps: [final_w[s].x, final_w[s].y, final_w[s].z],
                rms_before: rms_map(&p.channel_rms(&nominal, &base.winds, &ep)),
                rms_after: rms_map(&p.channel_rms(&final_e, &final_w, &ep)),
            }
        })
        .collect();
    let conditions = condition_bins(&series);
    Ok(Diagnosis {
        effects: found,
        residual_rms_before: rms_map(&rms_before),
        residual_rms_after: rms_map(&rms_after),
        raw_rms_before: rms_map(&p.raw_rms(&nominal, &base.winds, &all_epochs)),
        raw_rms_after: rms_map(&p.raw_rms(&final_e, &final_w, &all_epochs)),
        candidates: results,
        segments,
        conditions,
        notes,
        series,
    })
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn condition_bins(s: &ResidualSeries) -> Vec<ConditionBin> {
    type Getter = fn(&Condition) -> f64;
    let getters: [(&str, Getter); 6] = [
        ("alpha_deg", |c| c.alpha_deg),
        ("airspeed_mps", |c| c.airspeed_mps),
        ("bank_deg", |c| c.bank_deg),
        ("pitch_rate_dps", |c| c.pitch_rate_dps),
        ("elevator_deg", |c| c.elevator_deg),
        ("throttle", |c| c.throttle),
    ];
    let mut out = Vec::new();
    for (name, get) in getters {
        let mut vals: Vec<f64> = s
            .condition
            .iter()
            .map(get)
            .filter(|v| v.is_finite())
            .collect();
        if vals.len() < 20 {
            continue;
        }
        vals.sort_by(f64::total_cmp);
        // quartile bins
        let q = |f: f64| vals[((vals.len() - 1) as f64 * f) as usize];
        let edges = [q(0.0), q(0.25), q(0.5), q(0.75), q(1.0)];
        for b in 0..4 {
            let (lo, hi) = (edges[b], edges[b + 1]);
            let idx: Vec<usize> = (0..s.condition.len())
                .filter(|&k| {
                    let v = get(&s.condition[k]);
                    v >= lo && (v < hi || (b == 3 && v <= hi))
                })
                .collect();
            let rms = |rs: &Vec<[f64; NCH]>| -> BTreeMap<String, f64> {
                let mut m = BTreeMap::new();
                for (c, ch) in CHANNELS.iter().enumerate() {
                    let x: Vec<f64> = idx
                        .iter()
                        .map(|&k| rs[k][c])
                        .filter(|v| v.is_finite())
                        .collect();
                    if !x.is_empty() {
                        m.insert(
                            ch.to_string(),
                            (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt(),
                        );
                    }
                }
                m
            };
            out.push(ConditionBin {
                condition: name.to_string(),
                range: (lo, hi),
                count: idx.len(),
                rms_before: rms(&s.before),
                rms_after: rms(&s.after),
            });
        }
    }
    out
}

/// Residual RMS per channel of a model (an aircraft file with its corrections) on a flight,
/// winds fitted: the re-run that checks a corrected file.
pub fn residual_rms(
    rows: &[Row],
    aircraft: &Aircraft,
    options: &DiagnoseOptions,
) -> Result<BTreeMap<String, f64>, DiagnoseError> {
    let o = DiagnoseOptions {
        max_effects: 0,
        ..options.clone()
    };
    Ok(diagnose(rows, Some(aircraft), &o)?.residual_rms_before)
}

/// The measured rows with the sensor effects of `e` taken out: what the sensors would have
/// read had they matched the nominal sensor model (accelerometer and gyro biases and the
/// attitude biases subtracted, the pitot reading inverted through its scale and offset,
/// each GNSS velocity moved to the row `gnss_latency_s` earlier: offline use only). The
/// estimators run on these rows with the corrected aircraft file to show what a diagnosis
/// is worth to them.
pub fn correct_rows(rows: &[Row], e: &Effects, rho_kgm3: f64) -> Vec<Row> {
    let mut out: Vec<Row> = rows.to_vec();
    for r in &mut out {
        for (a, b) in r.acc_body_mps2.iter_mut().zip(e.accel_bias_mps2) {
            *a -= b;
        }
        r.gyro_body_radps[2] -= e.gyro_bias_z_radps;
        r.euler_rad[0] -= e.roll_bias_rad;
        r.euler_rad[1] -= e.pitch_bias_rad;
        if let Some(p) = r.pitot_mps.as_mut() {
            let rho = r.rho_kgm3.unwrap_or(rho_kgm3);
            *p = ((*p / e.pitot_scale).powi(2) - 2.0 * e.pitot_bias_pa / rho)
                .max(0.0)
                .sqrt();
        }
    }
    if e.gnss_latency_s > 0.0 {
        let samples: Vec<(f64, [f64; 3])> = out
            .iter_mut()
            .filter_map(|r| r.gnss_vel_ned_mps.take().map(|v| (r.t_s, v)))
            .collect();
        for (t, v) in samples {
            let target = t - e.gnss_latency_s;
            let i = out.partition_point(|r| r.t_s < target);
            // the nearer of the rows around the target time; samples from before the log
            // starts are dropped
            let k = match (i.checked_sub(1), out.get(i)) {
                (Some(j), Some(r)) if target - out[j].t_s < r.t_s - target => j,
                (_, Some(_)) => i,
                (Some(j), None) => j,
                (None, None) => continue,
            };
            if out[k].t_s - target > 0.5 * e.gnss_latency_s.max(0.02) && k == 0 {
                continue;
            }
            out[k].gnss_vel_ned_mps = Some(v);
        }
    }
    out
}

#[cfg(test)]
mod correct_tests {
    use super::*;
    use crate::sim::{Scenario, SimOptions, Simulation};

    /// Rows of a flight with sensor effects, corrected with the same effects, equal the
    /// clean flight's rows (same seed: same noise), to the pitot's rounding.
    #[test]
    fn correcting_rows_undoes_the_sensor_effects() {
        let sc = Scenario::load("calm").expect("calm");
        let fly = |effects: Vec<crate::sim::effects::EffectSetting>| -> Vec<Row> {
            let o = SimOptions {
                seed: Some(3),
                duration_s: Some(20.0),
                effects,
                ..Default::default()
            };
            Simulation::new(&sc, &o).expect("sim").collect()
        };
        let set = |id: &str, value: f64| crate::sim::effects::EffectSetting {
            id: id.into(),
            value,
            from_t_s: 0.0,
        };
        let clean = fly(vec![]);
        let ids = [
            ("accel_bias_z", 0.4),
            ("pitch_bias_rad", 0.03),
            ("pitot_scale", 0.9),
            ("gnss_latency_s", 0.2),
        ];
        let hidden = fly(ids.iter().map(|(i, v)| set(i, *v)).collect());
        let mut e = Effects::default();
        for (id, v) in ids {
            e.compose(id, v).expect("valid");
        }
        let fixed = correct_rows(&hidden, &e, 1.225);
        let mut gnss = 0;
        for (a, b) in clean.iter().zip(&fixed).filter(|(a, _)| a.t_s < 19.7) {
            assert!((a.acc_body_mps2[2] - b.acc_body_mps2[2]).abs() < 1e-9);
            assert!((a.euler_rad[1] - b.euler_rad[1]).abs() < 1e-9);
            if let (Some(p), Some(q)) = (a.pitot_mps, b.pitot_mps) {
                assert!((p - q).abs() < 1e-6, "{p} {q}");
            }
        }
        // a corrected GNSS sample sits at the time it describes: its error against the truth
        // there is the clean flight's GNSS error 0.2 s later (the same noise draw)
        for (k, b) in fixed.iter().enumerate() {
            let Some(w) = b.gnss_vel_ned_mps else {
                continue;
            };
            let Some(c) = clean.get(k + 20) else {
                continue;
            };
            let (cv, ct) = (
                c.gnss_vel_ned_mps.expect("clean sample"),
                c.truth.vel_ned_mps.expect("truth"),
            );
            let bt = b.truth.vel_ned_mps.expect("truth");
            for i in 0..3 {
                assert!(((w[i] - bt[i]) - (cv[i] - ct[i])).abs() < 1e-9, "row {k}");
            }
            gnss += 1;
        }
        assert!(gnss > 50, "{gnss}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_row_at_a_time_is_the_binary_search_one_on_irregular_rows() {
        let row = |t_s: f64| ImuRow {
            t_s,
            acc: [0.0; 3],
            gyro: [0.0; 3],
            euler: [0.0; 3],
            pitot: None,
            controls: None,
        };
        // a steady rate, a gap, a burst and repeated times
        let mut times: Vec<f64> = (0..100).map(|k| k as f64 * 0.01).collect();
        times.extend((0..50).map(|k| 3.0 + k as f64 * 0.001));
        times.extend([3.2, 3.2, 3.2, 7.5, 7.51]);
        let rows: Vec<ImuRow> = times.iter().map(|&t| row(t)).collect();
        let binary = |t: f64| {
            rows.partition_point(|r| r.t_s <= t)
                .saturating_sub(1)
                .min(rows.len() - 1)
        };
        for k in -20..8000 {
            let t = k as f64 * 0.001 + 0.00037 * (k % 3) as f64;
            assert_eq!(last_row_at(&rows, t), binary(t), "t = {t}");
        }
        for &t in &times {
            assert_eq!(last_row_at(&rows, t), binary(t), "t = {t}");
        }
        assert_eq!(last_row_at(&rows[..1], 5.0), 0);
    }
}
