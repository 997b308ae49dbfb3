//! Offline evaluation: every applicable estimator over a flight log, error statistics
//! against the truth columns after a convergence time.
//!
//! The JSON shape (`ground eval --format json`) is stable:
//!
//! ```json
//! {"log": "...", "convergence_s": 60.0, "samples": 90001,
//!  "estimators": {"wenz2016": {"alpha_rmse_deg": .., "alpha_max_deg": ..,
//!     "beta_rmse_deg": .., "beta_max_deg": .., "airspeed_rmse_mps": .., "airspeed_max_mps": ..,
//!     "wind_n_rmse_mps": .., "wind_n_max_mps": .., "wind_e_rmse_mps": .., "wind_e_max_mps": ..,
//!     "wind_d_rmse_mps": .., "wind_d_max_mps": .., "samples": .., "final": {...},
//!     "health": {"converged": 0.93, ...}}},
//!  "skipped": {"borup2016": "reason"},
//!  "airspeed_health": {"failed_at_s": 121.3, "reason": "stuck",
//!     "states": {"learning": .., "healthy": .., "suspect": .., "failed": ..},
//!     "accepted_changes": 0, "truth_state": "stuck", "truth_onset_s": 121.0,
//!     "detection_delay_s": 0.3, "false_alarm": false, "synthetic_airspeed_rmse_mps": ..,
//!     "px4_failed_at_s": 123.1, "px4_check": "data_stuck"}}
//! ```
//!
//! `airspeed_health` is our monitor's (`health::monitor`) and PX4's default checks'
//! (`health::px4_checks`) verdict on the log's pitot; the truth fields are `null` where the
//! log has no `true_pitot_state`.
//!
//! Error statistics are `null` where the log has no truth.

use crate::estimators::{Estimate, Estimator, Health, SensorFrame};
use crate::flightlog::Row;
use crate::health::monitor::{AirspeedMonitor, HealthState, MonitorConfig};
use crate::health::px4_checks::{Px4Checks, Px4ChecksConfig};
use crate::sim::pitot_failure::PitotState;
use serde::Serialize;
use std::collections::BTreeMap;

/// RMS and maximum absolute error of one quantity.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ErrorStats {
    sum_sq: f64,
    max_abs: f64,
    n: u64,
}

impl ErrorStats {
    /// Adds one error.
    pub fn add(&mut self, e: f64) {
        self.sum_sq += e * e;
        self.max_abs = self.max_abs.max(e.abs());
        self.n += 1;
    }

    /// RMS, `None` without samples.
    pub fn rms(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.sum_sq / self.n as f64).sqrt())
    }

    /// Max |error|, `None` without samples.
    pub fn max(&self) -> Option<f64> {
        (self.n > 0).then_some(self.max_abs)
    }
}

/// Final values of an estimator at the end of the log.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FinalValues {
    /// Steady wind NED, m/s.
    pub wind_steady_ned_mps: [f64; 3],
    /// Its 1-sigma, m/s.
    pub wind_steady_sigma_mps: [f64; 3],
    /// Sigma of C_Lalpha.
    pub c_lalpha_sigma: Option<f64>,
    /// C_L0.
    pub c_l0: Option<f64>,
    /// C_Lalpha, 1/rad.
    pub c_lalpha: Option<f64>,
    /// Pitot scale.
    pub gamma: Option<f64>,
    /// C_Ybeta, 1/rad.
    pub c_ybeta: Option<f64>,
}

/// Results of one estimator.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EstimatorResult {
    /// AoA RMSE, deg.
    pub alpha_rmse_deg: Option<f64>,
    /// AoA max |error|, deg.
    pub alpha_max_deg: Option<f64>,
    /// Sideslip RMSE, deg.
    pub beta_rmse_deg: Option<f64>,
    /// Sideslip max |error|, deg.
    pub beta_max_deg: Option<f64>,
    /// Airspeed RMSE, m/s.
    pub airspeed_rmse_mps: Option<f64>,
    /// Airspeed max |error|, m/s.
    pub airspeed_max_mps: Option<f64>,
    /// Total wind north RMSE, m/s.
    pub wind_n_rmse_mps: Option<f64>,
    /// Total wind north max |error|, m/s.
    pub wind_n_max_mps: Option<f64>,
    /// Total wind east RMSE, m/s.
    pub wind_e_rmse_mps: Option<f64>,
    /// Total wind east max |error|, m/s.
    pub wind_e_max_mps: Option<f64>,
    /// Total wind down RMSE, m/s.
    pub wind_d_rmse_mps: Option<f64>,
    /// Total wind down max |error|, m/s.
    pub wind_d_max_mps: Option<f64>,
    /// AoA from the wind triangle, RMSE, deg (estimators that have a lift-model AoA too).
    pub alpha_kinematic_rmse_deg: Option<f64>,
    /// RMS difference of the horizontal wind from a reference estimate in the log (e.g.
    /// ArduPlane's `ref_wind_*` in real data), north, m/s.
    pub ref_wind_n_rms_diff_mps: Option<f64>,
    /// Same, east.
    pub ref_wind_e_rms_diff_mps: Option<f64>,
    /// Smallest stall margin (alpha_stall - AoA) over the log after convergence, deg, when
    /// the stall angle is known.
    pub stall_margin_min_deg: Option<f64>,
    /// Smallest 3-sigma lower bound of the stall margin, deg.
    pub stall_margin_min_3sigma_deg: Option<f64>,
    /// Samples compared.
    pub samples: u64,
    /// Values at the end of the log.
    #[serde(rename = "final")]
    pub final_values: FinalValues,
    /// Fraction of frames in each health state.
    pub health: BTreeMap<String, f64>,
    /// Fraction of compared samples whose error lies within the estimate's 2-sigma, per
    /// quantity (`alpha`, `beta`, `airspeed`, `wind_n`, `wind_e`).
    pub within_2sigma: BTreeMap<String, f64>,
    /// For an estimator that chooses (`recommended`): per quantity, the fraction of the
    /// frames after the convergence time that came from each source.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub sources: BTreeMap<String, BTreeMap<String, f64>>,
}

/// The evaluation of a log.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Evaluation {
    /// Log label.
    pub log: String,
    /// Errors are counted from this time on, s.
    pub convergence_s: f64,
    /// Rows in the log.
    pub samples: u64,
    /// Results per estimator.
    pub estimators: BTreeMap<String, EstimatorResult>,
    /// Estimators not run, with the reason.
    pub skipped: BTreeMap<String, String>,
    /// What the estimators were told (lift constant K known or folded, stall angle).
    pub notes: Vec<String>,
    /// The pitot's health by our monitor and by PX4's default checks, against the truth's
    /// pitot state where the log has it.
    pub airspeed_health: AirspeedHealthReport,
}

/// `airspeed_health` of the evaluation.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AirspeedHealthReport {
    /// When our monitor first declared the pitot failed, s (a later recovery from missing
    /// data does not clear it).
    pub failed_at_s: Option<f64>,
    /// Why (the check: `missing`, `stuck`, `spikes`, `collapsed`, `gross`, `drift`).
    pub reason: Option<String>,
    /// Fraction of frames in each state (`learning`, `healthy`, `suspect`, `failed`).
    pub states: BTreeMap<String, f64>,
    /// Steady disagreements accepted as a change of calibration.
    pub accepted_changes: u32,
    /// The truth's first failed pitot state and its onset, s (simulated logs).
    pub truth_state: Option<String>,
    /// See `truth_state`.
    pub truth_onset_s: Option<f64>,
    /// `failed_at_s - truth_onset_s`, s.
    pub detection_delay_s: Option<f64>,
    /// A failure declared where the truth says healthy all along, or before the onset.
    pub false_alarm: Option<bool>,
    /// RMS error of the synthetic airspeed against the truth while failed, m/s.
    pub synthetic_airspeed_rmse_mps: Option<f64>,
    /// PX4's default checks on the same log: when invalid, s.
    pub px4_failed_at_s: Option<f64>,
    /// The PX4 check that failed first.
    pub px4_check: Option<String>,
}

/// Runs both monitors over the rows as they pass.
#[derive(Debug)]
struct HealthAcc {
    ours: AirspeedMonitor,
    px4: Px4Checks,
    states: [u64; 4],
    frames: u64,
    truth: Option<(PitotState, f64)>,
    truth_seen: bool,
    synthetic: ErrorStats,
    /// The first failure: when, and why.
    first_failure: Option<(f64, &'static str)>,
}

impl HealthAcc {
    fn new() -> Self {
        Self {
            ours: AirspeedMonitor::new(MonitorConfig::default()),
            px4: Px4Checks::new(Px4ChecksConfig::default()),
            states: [0; 4],
            frames: 0,
            truth: None,
            truth_seen: false,
            synthetic: ErrorStats::default(),
            first_failure: None,
        }
    }

    fn step(&mut self, row: &Row, frame: &SensorFrame) {
        let h = self.ours.step(frame);
        self.px4.step(frame);
        self.frames += 1;
        self.states[h.state as usize] += 1;
        if let (None, HealthState::Failed, Some(t), Some(r)) =
            (self.first_failure, h.state, h.failed_at_s, h.reason)
        {
            self.first_failure = Some((t, r.name()));
        }
        if let Some(code) = row.truth.pitot_state {
            self.truth_seen = true;
            let state = PitotState::from_code(code).filter(|s| *s != PitotState::Healthy);
            if let (None, Some(s)) = (self.truth, state) {
                self.truth = Some((s, row.t_s));
            }
        }
        if let (Some(s), Some(v)) = (h.synthetic_airspeed_mps, row.truth.airspeed_mps) {
            self.synthetic.add(s.value - v);
        }
    }

    fn report(&self) -> AirspeedHealthReport {
        let h = self.ours.health();
        let first = self.first_failure;
        let onset = self.truth.map(|t| t.1);
        let early = match (first.map(|f| f.0), onset) {
            (Some(t), Some(t0)) => t < t0,
            (Some(_), None) => true,
            (None, _) => false,
        };
        let false_alarm = self.truth_seen.then_some(early);
        let px4 = self.px4.status().invalid;
        AirspeedHealthReport {
            failed_at_s: first.map(|f| f.0),
            reason: first.map(|f| f.1.to_string()),
            states: HealthState::ALL
                .iter()
                .map(|s| {
                    let n = self.states[*s as usize];
                    (s.name().to_string(), n as f64 / self.frames.max(1) as f64)
                })
                .collect(),
            accepted_changes: h.accepted_changes,
            truth_state: self.truth.map(|t| t.0.name().to_string()),
            truth_onset_s: onset,
            detection_delay_s: first.map(|f| f.0).zip(onset).map(|(t, t0)| t - t0),
            false_alarm,
            synthetic_airspeed_rmse_mps: self.synthetic.rms(),
            px4_failed_at_s: px4.map(|p| p.0),
            px4_check: px4.map(|p| p.1.name().to_string()),
        }
    }
}

/// Options of [`evaluate`] besides the rows and estimators.
#[derive(Debug, Clone, Default)]
pub struct EvalOptions {
    /// Errors are counted from this time on, s.
    pub convergence_s: f64,
    /// Indices into [`Row::extra`] of a north and east reference wind.
    pub reference_wind: Option<(usize, usize)>,
    /// Stall angle of attack for the stall margin, rad.
    pub alpha_stall_rad: Option<f64>,
}

/// Count of errors within 2 sigma.
#[derive(Debug, Default, Clone, Copy)]
struct Coverage {
    inside: u64,
    n: u64,
}

impl Coverage {
    fn add(&mut self, err: f64, sigma: f64) {
        self.n += 1;
        self.inside += u64::from(err.abs() <= 2.0 * sigma);
    }
}

const COVERAGE_NAMES: [&str; 5] = ["alpha", "beta", "airspeed", "wind_n", "wind_e"];

#[derive(Debug, Default)]
struct Acc {
    alpha: ErrorStats,
    alpha_kin: ErrorStats,
    beta: ErrorStats,
    airspeed: ErrorStats,
    wind: [ErrorStats; 3],
    ref_wind: [ErrorStats; 2],
    margin_min: Option<(f64, f64)>,
    health: BTreeMap<&'static str, u64>,
    within: [Coverage; 5],
    sources: BTreeMap<(&'static str, &'static str), u64>,
    source_frames: u64,
    frames: u64,
    last: Option<Estimate>,
}

fn health_name(h: Health) -> &'static str {
    match h {
        Health::Initializing => "initializing",
        Health::Converged => "converged",
        Health::LowExcitation => "low_excitation",
        Health::Coasting => "coasting",
        Health::Diverged => "diverged",
        Health::InputRejected => "input_rejected",
        Health::StabilityUnproven => "stability_unproven",
    }
}

fn wrap(a: f64) -> f64 {
    crate::frames::wrap_pi(a)
}

fn add_coverage(within: &mut [Coverage; 5], t: &crate::flightlog::Truth, e: &Estimate) {
    if let Some(a) = t.alpha_rad {
        within[0].add(wrap(e.alpha_rad.value - a), e.alpha_rad.sigma);
    }
    if let Some(b) = t.beta_rad {
        within[1].add(wrap(e.beta_rad.value - b), e.beta_rad.sigma);
    }
    if let Some(v) = t.airspeed_mps {
        within[2].add(e.airspeed_mps.value - v, e.airspeed_mps.sigma);
    }
    if let Some(w) = t.wind_ned_mps {
        let we = e.wind_ned_mps();
        for i in 0..2 {
            let (s, u) = (e.wind_steady_ned_mps[i].sigma, e.wind_turb_ned_mps[i].sigma);
            within[3 + i].add(we[i] - w[i], s.hypot(u));
        }
    }
}

/// One time-series sample for CSV and plots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesPoint {
    /// Time, s.
    pub t_s: f64,
    /// The estimate.
    pub estimate: Estimate,
}

/// Runs estimators over rows. `observer` sees every (row, estimator index, estimate), for
/// time series. Estimators see only sensor columns; truth is used for the statistics, a
/// reference wind in the log for the comparison with another estimator's wind.
pub fn evaluate<'a>(
    label: &str,
    rows: impl Iterator<Item = Row>,
    estimators: &mut [Box<dyn Estimator + 'a>],
    skipped: BTreeMap<String, String>,
    options: &EvalOptions,
    mut observer: impl FnMut(&Row, usize, &Estimate),
) -> Evaluation {
    let convergence_s = options.convergence_s;
    let reference_wind = options.reference_wind;
    let mut accs: Vec<Acc> = estimators.iter().map(|_| Acc::default()).collect();
    let mut n = 0u64;
    let mut t0 = None;
    let mut health = HealthAcc::new();
    for row in rows {
        n += 1;
        let t_start = *t0.get_or_insert(row.t_s);
        let frame = SensorFrame::from(&row);
        health.step(&row, &frame);
        for (k, est) in estimators.iter_mut().enumerate() {
            let e = est.step(&frame);
            observer(&row, k, &e);
            let acc = &mut accs[k];
            acc.frames += 1;
            *acc.health.entry(health_name(e.health)).or_default() += 1;
            acc.last = Some(e);
            if row.t_s - t_start < convergence_s || e.airspeed_mps.value <= 0.0 {
                continue;
            }
            if let Some(a_stall) = options.alpha_stall_rad {
                let m = crate::estimators::stall_margin(a_stall, &e);
                let (a, b) = acc.margin_min.unwrap_or((f64::INFINITY, f64::INFINITY));
                acc.margin_min = Some((a.min(m.margin_rad), b.min(m.lower_3sigma_rad)));
            }
            if let Some((i, j)) = reference_wind {
                if let (Some(Some(rn)), Some(Some(re))) = (row.extra.get(i), row.extra.get(j)) {
                    let we = e.wind_ned_mps();
                    acc.ref_wind[0].add(we[0] - rn);
                    acc.ref_wind[1].add(we[1] - re);
                }
            }
            if let Some(src) = e.sources {
                acc.source_frames += 1;
                for (q, s) in [
                    ("alpha", src.alpha),
                    ("beta", src.beta),
                    ("airspeed", src.airspeed),
                    ("wind", src.wind),
                ] {
                    *acc.sources.entry((q, s.name())).or_default() += 1;
                }
            }
            let t = &row.truth;
            add_coverage(&mut acc.within, t, &e);
            if let Some(a) = t.alpha_rad {
                acc.alpha.add(wrap(e.alpha_rad.value - a).to_degrees());
                acc.alpha_kin
                    .add(wrap(e.alpha_kinematic_rad - a).to_degrees());
            }
            if let Some(b) = t.beta_rad {
                acc.beta.add(wrap(e.beta_rad.value - b).to_degrees());
            }
            if let Some(v) = t.airspeed_mps {
                acc.airspeed.add(e.airspeed_mps.value - v);
            }
            if let Some(w) = t.wind_ned_mps {
                let we = e.wind_ned_mps();
                for i in 0..3 {
                    acc.wind[i].add(we[i] - w[i]);
                }
            }
        }
    }
    let mut out = Evaluation {
        log: label.to_string(),
        convergence_s,
        samples: n,
        skipped,
        airspeed_health: health.report(),
        ..Default::default()
    };
    for (est, acc) in estimators.iter().zip(accs) {
        let c = acc.last.map(|e| e.coefficients).unwrap_or_default();
        let mut r = EstimatorResult {
            alpha_rmse_deg: acc.alpha.rms(),
            alpha_max_deg: acc.alpha.max(),
            beta_rmse_deg: acc.beta.rms(),
            beta_max_deg: acc.beta.max(),
            airspeed_rmse_mps: acc.airspeed.rms(),
            airspeed_max_mps: acc.airspeed.max(),
            wind_n_rmse_mps: acc.wind[0].rms(),
            wind_n_max_mps: acc.wind[0].max(),
            wind_e_rmse_mps: acc.wind[1].rms(),
            wind_e_max_mps: acc.wind[1].max(),
            wind_d_rmse_mps: acc.wind[2].rms(),
            wind_d_max_mps: acc.wind[2].max(),
            alpha_kinematic_rmse_deg: acc.alpha_kin.rms(),
            ref_wind_n_rms_diff_mps: acc.ref_wind[0].rms(),
            ref_wind_e_rms_diff_mps: acc.ref_wind[1].rms(),
            stall_margin_min_deg: acc.margin_min.map(|m| m.0.to_degrees()),
            stall_margin_min_3sigma_deg: acc.margin_min.map(|m| m.1.to_degrees()),
            samples: acc.alpha.n.max(acc.airspeed.n),
            final_values: FinalValues {
                wind_steady_ned_mps: acc
                    .last
                    .map(|e| e.wind_steady_ned_mps.map(|u| u.value))
                    .unwrap_or_default(),
                wind_steady_sigma_mps: acc
                    .last
                    .map(|e| e.wind_steady_ned_mps.map(|u| u.sigma))
                    .unwrap_or_default(),
                c_lalpha_sigma: c.c_lalpha.map(|u| u.sigma),
                c_l0: c.c_l0.map(|u| u.value),
                c_lalpha: c.c_lalpha.map(|u| u.value),
                gamma: c.gamma.map(|u| u.value),
                c_ybeta: c.c_ybeta.map(|u| u.value),
            },
            health: acc
                .health
                .iter()
                .map(|(k, v)| (k.to_string(), *v as f64 / acc.frames.max(1) as f64))
                .collect(),
            ..Default::default()
        };
        r.within_2sigma = COVERAGE_NAMES
            .iter()
            .zip(acc.within)
            .filter(|(_, c)| c.n > 0)
            .map(|(k, c)| (k.to_string(), c.inside as f64 / c.n as f64))
            .collect();
        let compared = acc.source_frames.max(1) as f64;
        for ((q, s), n) in &acc.sources {
            r.sources
                .entry(q.to_string())
                .or_default()
                .insert(s.to_string(), *n as f64 / compared);
        }
        out.estimators.insert(est.name().to_string(), r);
    }
    out
}
