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
//! - `pitot` (m/s): the body-x airspeed the model reads from the pitot at `t_k - latency`
//!   (`pitot_scale`, `pitot_bias_pa` undone) minus the body-x relative velocity
//!   `R^T (v_k - wind)`, where `v_k` is the GNSS velocity smoothed with the IMU over
//!   +-[`VEL_SMOOTH_S`] (`Dataset::smoothed_velocity`: the wind triangle's angles get a third
//!   of the GNSS noise). The wind triangle's side carries the gusts, so it is the compared
//!   quantity, not the model's input (as the input, the gusts flattened the fitted reading:
//!   regression dilution, as for the angles below).
//! - `acc_y`, `acc_z` (deg): the wind-triangle sideslip and AoA (from the relative
//!   velocity above) minus the sideslip and AoA at which the aircraft model
//!   (`sim::aero::aero_force_sc`, the simulator's force, with the measured rates and controls, divided by the mass,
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
//! mimic a lift or drag scale of several percent on clean flights. The pitot reads the
//! body-x airspeed, so the airspeed is the reading over `cos(AoA) cos(sideslip)` at the
//! angles the force is taken at (the AoA the solver tries, the model's sideslip): the wind
//! triangle's angles lack the gusts' (the aircraft weathervanes into a gust, the segment's
//! wind does not), and with them the airspeed's error made clean `borup2016` flights in
//! moderate turbulence look 22-27 % low in drag.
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
//! channels): the best single channel's, provided the effect's channels together gain, and
//! all channels together too; among the accepted candidates the largest held-out gain on
//! all channels wins the round; rounds repeat up to `max_effects` while something is
//! accepted. Two more tests before an effect is named (`select/explained.rs`,
//! `select/winner.rs`): an aerodynamic candidate that the round's sensor offsets too small
//! to name (clear by the BIC and sigma, below their resolution) explain is passed over (at
//! one flight condition a drag scale fits what an accelerometer offset of a few mg fits);
//! and a winner whose value refitted on all the data falls below its resolution is not
//! named (the next is tried).
//!
//! The fits' Jacobians are finite differences whose steps are linearised about the
//! iterate's solved angles (`dataset::Solved`: one Newton step from them with the force's slopes
//! there, two force evaluations per instant instead of the solves' dozen); the trial
//! steps' costs are solved in full, so the cost a fit minimises does not depend on it.
//! The kinematic part of every epoch (IMU row, attitude, inertial velocity at its
//! instants, GNSS residuals) depends on the sensor corrections and the latency alone and
//! is computed once per such model (`Dataset::kinematics`, kept with its prefix).
//!
//! The residuals are weighted by the robust scatter (1.4826 MAD) of each channel, first the
//! nominal model's, then, after each round, the selected model's: the nominal model's
//! scatter holds the model error the first effect removes (a 9 % pitot error makes the
//! `acc_x` scatter ten times its floor), and with its weights a later candidate could
//! trade a large `acc_x` misfit for a small `acc_z` gain.
//!
//! # Onsets
//!
//! An effect can start during the flight (a sensor that fails, a pitot that ices): the
//! round's winner and the candidates with at least half its held-out gain are scanned for
//! an onset (`onset`'s linearised change-point scan over every epoch). A candidate whose
//! step has a lower BIC than the winner's step (or than its constant effect, by
//! [`MIN_BIC_DROP`]) wins the round; a winner whose step beats its constant effect by
//! the BIC is refitted with the onset in the model (nominal before it) and reported with
//! it and the onsets about as likely.
//!
//! Each named effect carries its rivals: the round's other candidates, clear on their own,
//! whose signature on this flight correlates with its own by at least
//! [`RIVAL_CORRELATION`] once the segments' winds are profiled out (`confound`), and whose
//! BIC its own leads by less than [`RIVAL_REPORT_BIC_LEAD`]. The
//! flight can hardly tell them apart, so the report gives both, the evidence (held-out
//! gain, BIC), the catalog's telltales and the range of the telling condition here.
//!
//! A GNSS latency is fitted and judged on the three GNSS channels alone (they need no model
//! and no wind); in turbulence the air-data channels' time alignment is confounded with the
//! gusts' dynamics and shows an apparent latency of 15-50 ms on clean flights. Its cost is
//! not convex in the latency, so its fit starts from the best of a 25 ms grid.
//!
//! # Parts
//!
//! | module | what |
//! |---|---|
//! | `candidates` | the candidate effects ([`Candidate`], [`candidates`]) and their resolution ([`min_effect`]) |
//! | `dataset` | the flight resampled at the GNSS epochs ([`Dataset`]), residual channels against a model |
//! | `solver` | scalar root finding for the angle of attack, attached and past the stall |
//! | `fit` | the weighted least-squares fit of candidate values, the conditions binned |
//! | `select` | [`diagnose`]: which effects the flight supports, round by round (`select/winner.rs`: the round's winner; `select/explained.rs`: candidates that sensor offsets too small to name explain) |
//! | `identify` | a baseline aircraft model identified from a reference flight ([`identify`]) |
//! | `onset` | whether an effect starts during the flight: the change-point scan |
//! | `confound` | how alike two effects' signatures are on a flight (rivals) |
//! | `report` | what it reports ([`Diagnosis`], [`FoundEffect`], [`CandidateResult`], segments, bins) |
//! | `corrections` | [`correct_rows`]: a flight log with the found sensor effects undone |

// Numeric code over parallel per-channel arrays: indexed loops read better here.
#![allow(clippy::needless_range_loop)]

use crate::aircraft::Aircraft;
pub use crate::catalog::{Residual, N_RESIDUALS};
use crate::estimators::SensorFrame;
use crate::flightlog::Row;
use crate::frames::{air_data, r_ned_from_body, wrap_pi, AirData};
use crate::sim::aero::{aero_force_sc, propulsion, Controls};
use crate::sim::effects::Effects;
use crate::sim::sensors::pitot_airspeed;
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

/// The residual channels' names ([`Residual::ALL`]'s, in its order).
pub const CHANNELS: [&str; NCH] = {
    let mut names = [""; NCH];
    let mut k = 0;
    while k < NCH {
        names[k] = Residual::ALL[k].name();
        k += 1;
    }
    names
};
const NCH: usize = N_RESIDUALS;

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
    /// A value that cannot be right.
    #[error("{what}")]
    Invalid {
        /// What is wrong, and where it came from.
        what: String,
    },
    /// The flight does not give a model (`identify`).
    #[error("no model can be identified from the log: {what}")]
    NotIdentified {
        /// Why.
        what: String,
    },
    /// A candidate that does not exist.
    #[error("unknown candidate effect '{0}'")]
    UnknownCandidate(String),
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

mod candidates;
mod confound;
mod corrections;
mod dataset;
mod fit;
mod identify;
mod onset;
mod report;
mod select;
mod solver;

pub use candidates::*;
pub use confound::*;
pub use corrections::*;
pub use dataset::*;
pub use fit::*;
pub use identify::*;
use onset::*;
pub use report::*;
pub use select::*;
use solver::*;
