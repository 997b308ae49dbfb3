//! A baseline aircraft model identified from a flight: the force coefficients that make the
//! diagnosis's own air-data channels vanish on a reference flight, written as an aircraft
//! file against which later flights of the same airframe are diagnosed.
//!
//! The fitted model is the simulator's force model ([`aero_force`]) with a linear lift curve
//! (`C_L0 + C_La a + C_Lq c q / (2 Va) + C_Lde de`), a quadratic drag polar in the AoA, a
//! side force in the sideslip, aileron and rudder, and a thrust polynomial in the throttle
//! ([`Propulsion::ThrottlePolynomial`]): the `PARAMS` table. Its coefficients are fitted
//! with the segments' winds by Levenberg-Marquardt on the weighted residuals of
//! `Dataset::residual` (the AoA and sideslip the model needs for the measured force
//! against the wind triangle's), twice: the channel weights (1 / robust scatter) of the first
//! fit's residuals make the second.
//!
//! - Weak Gaussian priors on every coefficient keep the directions the flight cannot tell (a
//!   thrust and a drag at one airspeed) bounded; a coefficient whose fitted standard
//!   deviation is more than half its prior's is reported as held by its prior.
//! - The lift slope is bounded positive and the side force's slope in the sideslip negative.
//!   In coordinated turns the wind triangle's sideslip is mostly attitude error: unbounded,
//!   a slope of any sign large enough to make the model's sideslip nil fitted that noise
//!   best (+10 for the X8's -0.22).
//! - The side force's roll- and yaw-rate terms are not fitted: with them, the Rascal's
//!   sideslip slope came out -1.44 for its file's -1.0 (its file has neither term).
//! - The flight's mean vertical wind is an AoA offset it cannot tell from `C_L0`: the
//!   segments' vertical winds start at zero and are held by a prior of 1 m/s each.
//! - The reference should be manoeuvres in calm air. In turbulence the gusts' AoA is in the
//!   measured force and not in the wind triangle's: from the test bed's turbulent manoeuvres
//!   flight the Rascal's elevator lift came out 1.42 (its file's 0.2), 0.67 from the calm one.
//!
//! The mass, the wing's area, span and chord and the air density come from the log's
//! metadata (or the aircraft the log names). The moments, inertia, control limits and
//! autopilot tuning of the written file are placeholders: a flight's forces do not tell
//! them, the diagnosis does not use them, and the file is not meant for simulation.

use super::*;
use crate::aircraft::{Aero, ElevatorDrag, Geometry, Propulsion};
use crate::flightlog::Metadata;
use std::f64::consts::PI;

mod lm;
use lm::Lm;

/// What a flight's log says about its airframe, the input of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct Airframe {
    /// Name of the identified model.
    pub name: String,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Wing area S, m^2.
    pub wing_area_m2: f64,
    /// Wing span b, m.
    pub wing_span_m: f64,
    /// Mean aerodynamic chord c, m.
    pub mean_chord_m: f64,
    /// Air density, kg/m^3.
    pub rho_kgm3: f64,
    /// Angle of attack of maximum lift, rad (where the model's lift blends to a flat plate).
    pub alpha_stall_rad: f64,
    /// The values not in the log's metadata, and where they came from.
    pub notes: Vec<String>,
}

impl Airframe {
    /// From a log's metadata, each missing value taken from `fallback` (the aircraft the log
    /// names, if any); every value checked against a small UAV's range.
    pub fn from_metadata(
        meta: &Metadata,
        fallback: Option<&Aircraft>,
    ) -> Result<Self, DiagnoseError> {
        let mut notes = Vec::new();
        let mut pick = |key: &str, v: Option<f64>, f: Option<f64>, (lo, hi): (f64, f64)| {
            let (x, from) = match (v, f) {
                (Some(x), _) => (x, "the log's metadata"),
                (None, Some(x)) => (x, "the aircraft the log names"),
                (None, None) => {
                    return Err(DiagnoseError::Missing {
                        what: format!("'{key}' in its metadata (needed to identify a model)"),
                    })
                }
            };
            if !(x.is_finite() && (lo..=hi).contains(&x)) {
                return Err(DiagnoseError::Invalid {
                    what: format!("'{key}' = {x} in {from} is outside {lo}..{hi}"),
                });
            }
            if v.is_none() {
                notes.push(format!("{key} = {x} from {from}"));
            }
            Ok(x)
        };
        let fb = |get: fn(&Aircraft) -> f64| fallback.map(get);
        let mass_kg = pick(
            "mass_kg",
            meta.mass_kg,
            fb(|a| a.mass.mass_kg),
            (0.05, 500.0),
        )?;
        let wing_area_m2 = pick(
            "wing_area_m2",
            meta.wing_area_m2,
            fb(|a| a.geometry.wing_area_m2),
            (0.005, 50.0),
        )?;
        let wing_span_m = pick(
            "wing_span_m",
            meta.wing_span_m,
            fb(|a| a.geometry.wing_span_m),
            (0.1, 30.0),
        )?;
        let mean_chord_m = pick(
            "mean_chord_m",
            meta.mean_chord_m,
            fb(|a| a.geometry.mean_chord_m),
            (0.01, 5.0),
        )?;
        let rho_kgm3 = pick(
            "rho_kgm3",
            meta.rho_kgm3,
            fb(|a| a.environment.rho_kgm3),
            (0.3, 1.5),
        )?;
        // the stall only bounds where the linear lift holds: a typical one if none is given
        let alpha_stall_rad = pick(
            "alpha_stall_rad",
            meta.alpha_stall_rad,
            fb(|a| a.alpha_stall_rad).or(Some(0.26)),
            (0.05, 0.8),
        )?;
        let ar = wing_span_m * wing_span_m / wing_area_m2;
        if !(1.0..=40.0).contains(&ar) {
            return Err(DiagnoseError::Invalid {
                what: format!(
                    "the aspect ratio span^2 / area = {ar:.2} of 'wing_span_m' and 'wing_area_m2' is outside 1..40"
                ),
            });
        }
        Ok(Self {
            name: meta
                .vehicle
                .clone()
                .or_else(|| meta.aircraft.clone())
                .unwrap_or_else(|| "identified".into()),
            mass_kg,
            wing_area_m2,
            wing_span_m,
            mean_chord_m,
            rho_kgm3,
            alpha_stall_rad,
            notes,
        })
    }
}

/// One identified coefficient.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentifiedParameter {
    /// Its key in the aircraft file (`aero.c_l_alpha`, `propulsion.t_throttle_n`).
    pub name: &'static str,
    /// Fitted value.
    pub value: f64,
    /// Its formal standard deviation (white residuals assumed: optimistic in turbulence).
    pub sigma: f64,
    /// The prior's mean and standard deviation.
    pub prior: (f64, f64),
    /// Whether the flight told it: its standard deviation is under half its prior's.
    pub identified: bool,
    /// Whether it ended at one of its physical bounds (the lift slope positive, the side
    /// force's slope in the sideslip negative): the flight did not tell it either.
    pub at_bound: bool,
}

/// A model identified from a flight.
#[derive(Debug, Clone)]
pub struct Identified {
    /// The aircraft file (forces identified, the rest placeholders).
    pub aircraft: Aircraft,
    /// The fitted coefficients, in the order of the fit.
    pub parameters: Vec<IdentifiedParameter>,
    /// RMS per channel of the 1-s means of the residuals with the identified model
    /// ([`CHANNELS`] order; `None`: not available).
    pub channel_rms: [Option<f64>; NCH],
    /// The same with the starting model (the linear regressions).
    pub start_rms: [Option<f64>; NCH],
    /// GNSS epochs fitted.
    pub epochs: usize,
    /// What could not be used.
    pub notes: Vec<String>,
}

/// A fitted coefficient: its file key, prior mean (per airframe) and standard deviation,
/// and its finite-difference step.
struct Param {
    name: &'static str,
    prior: fn(&Scale) -> (f64, f64),
    step: f64,
    /// Physical bounds.
    range: (f64, f64),
}

const FREE: (f64, f64) = (f64::NEG_INFINITY, f64::INFINITY);

/// The airframe's scales the priors are in.
struct Scale {
    /// Lift slope of the wing alone (Helmbold), 1/rad.
    c_l_alpha: f64,
    /// Weight, N.
    weight_n: f64,
}

const PARAMS: [Param; 14] = [
    Param {
        name: "aero.c_l_0",
        prior: |_| (0.3, 0.5),
        step: 1e-3,
        range: FREE,
    },
    // the lift rises with the AoA, the side force opposes the sideslip (a flight in
    // coordinated turns barely tells the side force: without the bound, a slope of any sign
    // large enough to make the model's sideslip nil fits its noise best)
    Param {
        name: "aero.c_l_alpha",
        prior: |s| (s.c_l_alpha, 3.0),
        step: 1e-2,
        range: (0.5, 20.0),
    },
    Param {
        name: "aero.c_l_q",
        prior: |_| (5.0, 10.0),
        step: 1e-1,
        range: FREE,
    },
    Param {
        name: "aero.c_l_delta_e",
        prior: |_| (0.3, 1.0),
        step: 1e-3,
        range: FREE,
    },
    Param {
        name: "aero.c_d_0",
        prior: |_| (0.03, 0.1),
        step: 1e-4,
        range: FREE,
    },
    Param {
        name: "aero.c_d_alpha1",
        prior: |_| (0.0, 1.0),
        step: 1e-3,
        range: FREE,
    },
    Param {
        name: "aero.c_d_alpha2",
        prior: |_| (1.0, 3.0),
        step: 1e-2,
        range: FREE,
    },
    Param {
        name: "aero.c_y_0",
        prior: |_| (0.0, 0.3),
        step: 1e-4,
        range: FREE,
    },
    Param {
        name: "aero.c_y_beta",
        prior: |_| (-0.5, 2.0),
        step: 1e-3,
        range: (-5.0, -0.02),
    },
    Param {
        name: "aero.c_y_delta_a",
        prior: |_| (0.0, 0.5),
        step: 1e-3,
        range: FREE,
    },
    Param {
        name: "aero.c_y_delta_r",
        prior: |_| (0.1, 0.5),
        step: 1e-3,
        range: FREE,
    },
    Param {
        name: "propulsion.t_throttle_n",
        prior: |s| (0.0, 20.0 * s.weight_n),
        step: 1e-2,
        range: FREE,
    },
    Param {
        name: "propulsion.t_throttle2_n",
        prior: |s| (0.0, 20.0 * s.weight_n),
        step: 1e-2,
        range: FREE,
    },
    Param {
        name: "propulsion.t_throttle_airspeed_ns_per_m",
        prior: |s| (0.0, s.weight_n),
        step: 1e-3,
        range: FREE,
    },
];
const NP: usize = PARAMS.len();

/// Fewer usable GNSS epochs than this (10 s at 5 Hz) identify nothing.
const MIN_EPOCHS: usize = 50;
/// At most this many epochs are fitted (an hour at about 1 Hz; 13 minutes at 5 Hz).
const MAX_EPOCHS: usize = 4000;

/// The priors of a segment's wind (north, east, down), m/s: the horizontal ones the
/// diagnosis's, the vertical one tighter (see [`identify`]).
const ID_WIND_PRIOR_SD: [f64; 3] = [WIND_PRIOR_SD[0], WIND_PRIOR_SD[1], 1.0];

/// The aircraft with the coefficients `th` ([`PARAMS`] order) on the template.
fn with_params(template: &Aircraft, th: &[f64]) -> Aircraft {
    let mut ac = template.clone();
    let a = &mut ac.aero;
    [
        a.c_l_0,
        a.c_l_alpha,
        a.c_l_q,
        a.c_l_delta_e,
        a.c_d_0,
        a.c_d_alpha1,
        a.c_d_alpha2,
        a.c_y_0,
        a.c_y_beta,
        a.c_y_delta_a,
        a.c_y_delta_r,
    ] = [
        th[0], th[1], th[2], th[3], th[4], th[5], th[6], th[7], th[8], th[9], th[10],
    ];
    ac.propulsion = Propulsion::ThrottlePolynomial {
        t_throttle_n: th[11],
        t_throttle2_n: th[12],
        t_throttle_airspeed_ns_per_m: th[13],
    };
    ac
}

/// The file the coefficients go into: the airframe's geometry and mass, placeholders for
/// what a flight's forces do not tell (see the module).
fn template(af: &Airframe, source: &str) -> Result<Aircraft, DiagnoseError> {
    let b = af.wing_span_m;
    let m = af.mass_kg;
    let aero = Aero {
        c_l_0: 0.0,
        c_l_alpha: 0.0,
        c_l_q: 0.0,
        c_l_delta_e: 0.0,
        c_d_0: 0.0,
        c_d_alpha1: 0.0,
        c_d_alpha2: 0.0,
        c_d_beta1: 0.0,
        c_d_beta2: 0.0,
        induced_drag: false,
        oswald_e: 0.8,
        c_d_q: 0.0,
        c_d_delta_e: 0.0,
        elevator_drag: ElevatorDrag::Linear,
        // placeholders: a statically stable, damped airframe
        c_m_0: 0.0,
        c_m_alpha: -0.5,
        c_m_q: -10.0,
        c_m_delta_e: -0.5,
        c_y_0: 0.0,
        c_y_beta: 0.0,
        c_y_p: 0.0,
        c_y_r: 0.0,
        c_y_delta_a: 0.0,
        c_y_delta_r: 0.0,
        c_ell_0: 0.0,
        c_ell_beta: -0.05,
        c_ell_p: -0.5,
        c_ell_r: 0.1,
        c_ell_delta_a: 0.15,
        c_ell_delta_r: 0.0,
        c_n_0: 0.0,
        c_n_beta: 0.05,
        c_n_p: 0.0,
        c_n_r: -0.1,
        c_n_delta_a: 0.0,
        c_n_delta_r: -0.05,
        stall_m: 50.0,
        stall_alpha0_rad: af.alpha_stall_rad,
    };
    // a built-in set gives the sections nobody identifies (limits, autopilot tuning)
    let mut ac = Aircraft::builtin("aerosonde").ok_or_else(|| DiagnoseError::NotIdentified {
        what: "the built-in file the placeholders come from (aerosonde) does not parse".into(),
    })?;
    ac.name = format!("{}-identified", af.name);
    ac.description = format!(
        "{}: forces identified from a flight by `ground identify`; moments, inertia, limits and autopilot tuning are placeholders (not for simulation)",
        af.name
    );
    ac.source = source.to_string();
    ac.alpha_stall_rad = af.alpha_stall_rad;
    ac.environment.rho_kgm3 = af.rho_kgm3;
    ac.environment.gravity_mps2 = 9.80665;
    ac.mass.mass_kg = m;
    // radii of gyration of a quarter, a fifth and three tenths of the span
    ac.mass.jx_kgm2 = m * (0.25 * b).powi(2);
    ac.mass.jy_kgm2 = m * (0.2 * b).powi(2);
    ac.mass.jz_kgm2 = m * (0.3 * b).powi(2);
    ac.mass.jxz_kgm2 = 0.0;
    ac.geometry = Geometry {
        wing_area_m2: af.wing_area_m2,
        wing_span_m: b,
        mean_chord_m: af.mean_chord_m,
    };
    ac.aero = aero;
    ac.corrections.clear();
    Ok(ac)
}

/// Identifies the force model of the airframe `af` from the flight `rows` (`source`: what
/// the written file says it came from), with winds constant over `segment_s`.
pub fn identify(
    rows: &[Row],
    af: &Airframe,
    segment_s: f64,
    source: &str,
) -> Result<Identified, DiagnoseError> {
    let tpl = template(af, source)?;
    let data = Dataset::new(rows, Some(&tpl), segment_s)?;
    if !data.has_aero() {
        return Err(DiagnoseError::Missing {
            what: "control inputs in most rows (aileron, elevator, rudder and throttle: a model's forces need them)".into(),
        });
    }
    let every = vec![true; data.segments];
    // the segments' winds from the GNSS and pitot channels alone (no model yet)
    let kinematic = problem(&data, None, [1.0; NCH]);
    let mut w0 = kinematic
        .fit(
            &[],
            &[],
            &[],
            &every,
            &vec![Vector3::zeros(); data.segments],
        )
        .winds;
    // the flight's mean vertical wind is an AoA offset, which it cannot tell from C_L0: the
    // segments' vertical winds start at zero, held by a prior of 1 m/s each (their mean
    // within 0.3 m/s of zero on a 6-minute flight); the segments' own vertical gusts (their
    // means of about 0.5 m/s in moderate turbulence are 2 deg of AoA) stay free
    w0.iter_mut().for_each(|w| w.z = 0.0);
    let samples = samples(&data, &tpl, &w0);
    if samples.len() < MIN_EPOCHS {
        return Err(DiagnoseError::NotIdentified {
            what: format!(
                "fewer than {MIN_EPOCHS} GNSS epochs with a pitot reading, the control inputs and finite values"
            ),
        });
    }
    let scale = Scale {
        c_l_alpha: helmbold(tpl.aspect_ratio()),
        weight_n: af.mass_kg * 9.80665,
    };
    let prior: Vec<(f64, f64)> = PARAMS.iter().map(|p| (p.prior)(&scale)).collect();
    let th0: Vec<f64> = start(&samples, &tpl, &scale, &prior)
        .iter()
        .zip(&PARAMS)
        .map(|(x, p)| x.clamp(p.range.0, p.range.1))
        .collect();
    // at most MAX_EPOCHS, evenly spread (the Jacobian is dense: about 100 MB at the cap)
    let stride = data.epochs.len().div_ceil(MAX_EPOCHS).max(1);
    let epochs = (0..data.epochs.len()).step_by(stride).collect();
    let mut lm = Lm::new(&data, &tpl, epochs, prior);
    lm.weights = robust_weights(&lm.evaluate(&th0, &w0));
    if lm.weights[4..].iter().all(|w| *w == 0.0) {
        return Err(DiagnoseError::NotIdentified {
            what: "the starting model reproduces the measured force at no epoch".into(),
        });
    }
    let start_rms = lm.rms(&th0, &w0);
    let (th1, w1, _) = lm.fit(&th0, &w0);
    lm.weights = robust_weights(&lm.evaluate(&th1, &w1));
    let (th, winds, sigmas) = lm.fit(&th1, &w1);
    if let Some(p) = PARAMS.iter().zip(&th).find(|(_, v)| !v.is_finite()) {
        return Err(DiagnoseError::NotIdentified {
            what: format!("the fit gave {} = {}", p.0.name, p.1),
        });
    }
    let mut notes = af.notes.clone();
    notes.extend(data.notes.iter().cloned());
    if stride > 1 {
        notes.push(format!(
            "{} of the {} GNSS epochs used (every {stride}th)",
            lm.epochs.len(),
            data.epochs.len()
        ));
    }
    let parameters = PARAMS
        .iter()
        .zip(th.iter().zip(&sigmas))
        .zip(&lm.prior)
        .map(|((p, (&value, &sigma)), &prior)| {
            let at_bound = value <= p.range.0 || value >= p.range.1;
            IdentifiedParameter {
                name: p.name,
                value,
                sigma,
                prior,
                identified: sigma < 0.5 * prior.1 && !at_bound,
                at_bound,
            }
        })
        .collect();
    Ok(Identified {
        aircraft: with_params(&tpl, &th),
        parameters,
        channel_rms: lm.rms(&th, &winds),
        start_rms,
        epochs: lm.epochs.len(),
        notes,
    })
}

fn problem<'a>(data: &'a Dataset, ac: Option<&'a Aircraft>, weights: [f64; NCH]) -> Problem<'a> {
    Problem {
        data,
        ac,
        base: Effects::default(),
        cache: Default::default(),
        weights: weights.into(),
        onsets: Default::default(),
    }
}

/// The lift slope of a wing of aspect ratio `ar` (Helmbold), 1/rad.
fn helmbold(ar: f64) -> f64 {
    2.0 * PI * ar / (2.0 + (ar * ar + 4.0).sqrt())
}

/// One epoch's start of the air-data channels, for the starting regressions.
struct Sample {
    alpha: f64,
    beta: f64,
    airspeed: f64,
    qbar_s: f64,
    acc: [f64; 3],
    ctrl: Controls,
}

fn samples(data: &Dataset, ac: &Aircraft, winds: &[Vector3<f64>]) -> Vec<Sample> {
    let e = Effects::default();
    let prefix = data.prefix(&e);
    data.epochs
        .iter()
        .filter_map(|ep| {
            let row = data.interp(ep.t0);
            let ctrl = row.controls?;
            let v = data.smoothed_velocity(&prefix, ep.i0, 0.0);
            let rm = r_ned_from_body(row.euler[0], row.euler[1], row.euler[2]);
            let air = air_data(&(rm.transpose() * (v - winds[ep.seg])));
            let u = pitot_airspeed(row.pitot?, data.rho, 1.0, 0.0);
            let airspeed = u / (air.alpha_rad.cos() * air.beta_rad.cos()).max(0.5);
            let c = [
                ctrl.aileron_rad,
                ctrl.elevator_rad,
                ctrl.rudder_rad,
                ctrl.throttle,
            ];
            let finite = [air.alpha_rad, air.beta_rad, airspeed]
                .iter()
                .chain(&row.acc)
                .chain(&c)
                .all(|x| x.is_finite());
            (finite && airspeed > 3.0).then_some(Sample {
                alpha: air.alpha_rad,
                beta: air.beta_rad,
                airspeed,
                qbar_s: 0.5 * data.rho * airspeed * airspeed * ac.geometry.wing_area_m2,
                acc: row.acc,
                ctrl,
            })
        })
        .collect()
}

/// Ridge regression: `y ~ x theta` with noise `sigma_y` and Gaussian priors (mean, sd).
fn ridge(x: &[Vec<f64>], y: &[f64], sigma_y: f64, prior: &[(f64, f64)]) -> Vec<f64> {
    let n = prior.len();
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut b = DVector::<f64>::zeros(n);
    for (row, &yi) in x.iter().zip(y) {
        for i in 0..n {
            b[i] += row[i] * yi / (sigma_y * sigma_y);
            for j in 0..n {
                a[(i, j)] += row[i] * row[j] / (sigma_y * sigma_y);
            }
        }
    }
    for (i, &(mu, sd)) in prior.iter().enumerate() {
        a[(i, i)] += 1.0 / (sd * sd);
        b[i] += mu / (sd * sd);
    }
    match a.cholesky() {
        Some(c) => c.solve(&b).iter().copied().collect(),
        None => prior.iter().map(|p| p.0).collect(),
    }
}

/// The starting coefficients: the wing's lift slope and the `C_L0` of the mean lift; the
/// side force regressed on the wind triangle's angles, its slope the prior's; an induced
/// drag of a wing of Oswald factor 0.8 and the thrust regressed to balance it. Needs at
/// least one finite sample (the caller checks).
fn start(samples: &[Sample], ac: &Aircraft, s: &Scale, prior: &[(f64, f64)]) -> Vec<f64> {
    let m = ac.mass.mass_kg;
    let lift: Vec<f64> = samples
        .iter()
        .map(|x| m * (x.acc[0] * x.alpha.sin() - x.acc[2] * x.alpha.cos()) / x.qbar_s)
        .collect();
    // the lift slope starts at the wing's (Helmbold) and C_L0 at what makes the mean lift:
    // regressed on the wind triangle's AoA, whose noise is on the scale of its range, the
    // slope came out at a fifth of it and the elevator and pitch rate took the rest (a
    // minimum the fit did not leave)
    let n = samples.len().max(1) as f64;
    let mean_alpha = samples.iter().map(|x| x.alpha).sum::<f64>() / n;
    let mean_lift = lift.iter().sum::<f64>() / n;
    let cl = [mean_lift - s.c_l_alpha * mean_alpha, s.c_l_alpha, 0.0, 0.0];
    let side: Vec<f64> = samples.iter().map(|x| m * x.acc[1] / x.qbar_s).collect();
    let xs: Vec<Vec<f64>> = samples
        .iter()
        .map(|x| vec![1.0, x.beta, x.ctrl.aileron_rad, x.ctrl.rudder_rad])
        .collect();
    let side_prior = [prior[7], prior[8], prior[9], prior[10]];
    let mut cy = ridge(&xs, &side, 0.02, &side_prior);
    // the wind triangle's sideslip is noise on the scale of its range: its slope starts at
    // the prior's (regressed, it comes out near zero, and the model then has no sideslip
    // for the measured side force)
    let beta_mean = samples.iter().map(|x| x.beta).sum::<f64>() / samples.len().max(1) as f64;
    cy[0] += (cy[1] - prior[8].0) * beta_mean;
    cy[1] = prior[8].0;
    let k = 1.0 / (PI * 0.8 * ac.aspect_ratio());
    let cd = [
        0.03 + k * cl[0] * cl[0],
        2.0 * k * cl[0] * cl[1],
        k * cl[1] * cl[1],
    ];
    let thrust: Vec<f64> = samples
        .iter()
        .map(|x| {
            let c_d = cd[0] + cd[1] * x.alpha + cd[2] * x.alpha * x.alpha;
            let c_l = cl[0] + cl[1] * x.alpha;
            m * x.acc[0] + x.qbar_s * (c_d * x.alpha.cos() - c_l * x.alpha.sin())
        })
        .collect();
    let xt: Vec<Vec<f64>> = samples
        .iter()
        .map(|x| {
            let dt = x.ctrl.throttle;
            vec![dt, dt * dt, dt * x.airspeed]
        })
        .collect();
    let t = ridge(&xt, &thrust, 0.1 * s.weight_n, &prior[11..14]);
    [&cl[..], &cd[..], &cy[..], &t[..]].concat()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn airframe() -> Airframe {
        Airframe {
            name: "test".into(),
            mass_kg: 3.0,
            wing_area_m2: 0.6,
            wing_span_m: 2.0,
            mean_chord_m: 0.3,
            rho_kgm3: 1.2,
            alpha_stall_rad: 0.25,
            notes: Vec::new(),
        }
    }

    #[test]
    fn every_coefficient_goes_to_the_file_key_it_is_named_by() {
        let th: Vec<f64> = (0..NP).map(|i| 0.5 + i as f64).collect();
        let ac = with_params(&template(&airframe(), "test").unwrap(), &th);
        let file: toml::Value = toml::from_str(&ac.to_toml()).unwrap();
        for (p, v) in PARAMS.iter().zip(&th) {
            let (table, key) = p.name.split_once('.').unwrap();
            assert_eq!(file[table][key].as_float(), Some(*v), "{}", p.name);
        }
        // and the file is a valid aircraft file
        Aircraft::from_toml(&ac.to_toml(), "test").unwrap();
    }

    #[test]
    fn the_ridge_regression_is_the_least_squares_fit_when_the_priors_are_weak() {
        // y = 2 - 3 x exactly: the fit returns it; with a strong prior, the prior's mean
        let x: Vec<Vec<f64>> = (0..20).map(|i| vec![1.0, i as f64 * 0.1]).collect();
        let y: Vec<f64> = x.iter().map(|r| 2.0 - 3.0 * r[1]).collect();
        let fit = ridge(&x, &y, 0.01, &[(0.0, 1e6), (0.0, 1e6)]);
        assert!(
            (fit[0] - 2.0).abs() < 1e-9 && (fit[1] + 3.0).abs() < 1e-9,
            "{fit:?}"
        );
        let held = ridge(&x, &y, 1.0, &[(5.0, 1e-9), (7.0, 1e-9)]);
        assert!(
            (held[0] - 5.0).abs() < 1e-6 && (held[1] - 7.0).abs() < 1e-6,
            "{held:?}"
        );
    }

    #[test]
    fn the_priors_start_inside_the_bounds() {
        let s = Scale {
            c_l_alpha: helmbold(6.7),
            weight_n: 30.0,
        };
        for p in &PARAMS {
            let (mu, sd) = (p.prior)(&s);
            assert!(
                sd > 0.0 && (p.range.0..=p.range.1).contains(&mu),
                "{}",
                p.name
            );
        }
        // Helmbold: 2 pi for an infinite wing, pi AR / 2 for a short one
        assert!((helmbold(1e6) / (2.0 * PI) - 1.0).abs() < 1e-3);
        assert!((helmbold(0.01) / (PI * 0.01 / 2.0) - 1.0).abs() < 1e-3);
    }
}
