//! `recommended`: per quantity, the estimate that the flight's own evidence validates, with
//! its source named.
//!
//! Built from two inner filters, on any airframe (no aircraft model needed):
//! - a pitot + GNSS wind filter ([`px4_wind`](super::px4_wind), PX4's defaults) learns the
//!   pitot scale gamma from heading changes and gives the model-free (kinematic) AoA and
//!   sideslip of the wind triangle;
//! - the turbulence EKF with lift and side-force models
//!   ([`wenz2016`], lateral variant) runs on the pitot corrected by that
//!   gamma (its own gamma stays at 1) and gives the model-based AoA and sideslip, which follow
//!   gusts, and the total wind (steady + turbulence).
//!
//! Where mass and wing area are known, the AoA comes from the lift model inverted
//! ([`LiftInversion`]: the lifting-line slope and an offset that is the flight's mean of
//! model - kinematic). Otherwise (K unknown, the slope learnt in the filter):
//!
//! On an airframe that is not ours the lift model's structure and learnt coefficients are
//! biased (measured on the JSBSim test bed: -1.3 deg on a turbulent loiter, 6 deg in calm
//! S-turns), while the kinematic AoA is unbiased on average but carries the vertical gusts.
//! So the model-based angle is corrected by an offset learnt by a small Kalman filter from
//! 1-s means of the difference kinematic - model ([`BiasFilter`]; it has a slope term
//! `b1 (alpha_model - alpha_ref)` too, off by default: learnt, it absorbed the gusts, which
//! correlate with the model angle). Its measurement noise is the
//! difference's own measured variance, inflated by the number of 1-s means within one
//! correlation time of the gusts (`L/V` from MIL-F-8785C at the flight's altitude) and of
//! the AHRS's attitude error, so that correlated errors are not counted as independent
//! evidence. The model-based angle is
//! recommended only while that correction is known to better than
//! [`RecommendedConfig::max_bias_sigma_rad`]; otherwise the kinematic angle is, with a
//! sigma that includes the measured gust scatter.

use super::bias_filter::{BiasFilter, BlockNoise};
use super::lift_inversion::{mean_variance_factor, LiftInversion, LiftInversionConfig};
use super::px4_wind::{Px4Wind, Px4WindConfig};
use super::wenz2016::{self, Wenz2016, Wenz2016Config};
use super::{
    check_gnss, check_pitot, AircraftInfo, Estimate, Estimator, Health, SensorFrame, Uncertain,
};
use crate::health::monitor::{AirspeedMonitor, MonitorConfig};
use crate::sim::wind::mil_f_8785c_params;
use choice::{pick, widen_wind_to_air_data, Correction, Kinematic, HEADING_RATE_TAU_S};
use serde::Serialize;

mod choice;
mod pitot_out;
pub use choice::{wind_axes_factor, SWITCH_RATIO};

/// Where a recommended quantity comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Source {
    /// Nothing yet (filters initialising).
    #[default]
    None = 0,
    /// The wind triangle (GNSS velocity, attitude, pitot-GNSS wind): no aerodynamic model.
    Kinematic = 1,
    /// The lift model (accelerometer z, airspeed), bias-corrected against the kinematic AoA.
    LiftModel = 2,
    /// The side-force model (accelerometer y, airspeed), bias-corrected against the
    /// kinematic sideslip.
    SideForceModel = 3,
    /// The pitot with the learnt scale gamma.
    PitotCalibrated = 4,
    /// The pitot as measured (gamma not learnt yet).
    Pitot = 5,
    /// The turbulence EKF: steady plus turbulent wind, or its airspeed.
    TurbulenceFilter = 6,
    /// The pitot + GNSS filter: steady horizontal wind only, or its airspeed.
    PitotGnssFilter = 7,
    /// The pitot declared failed: the wind frozen before the failure (the wind), and the
    /// wind triangle with it and the GNSS velocity (the airspeed).
    FrozenWind = 8,
}

impl Source {
    /// Every source; a source's position is its wire code ([`crate::wire`]): append only.
    pub const ALL: [Source; 9] = [
        Source::None,
        Source::Kinematic,
        Source::LiftModel,
        Source::SideForceModel,
        Source::PitotCalibrated,
        Source::Pitot,
        Source::TurbulenceFilter,
        Source::PitotGnssFilter,
        Source::FrozenWind,
    ];

    /// The wire code: its discriminant, equal to its position in [`Source::ALL`] (tested).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The source of a wire code (`None` for an unknown code).
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// Stable name (JSON, tables).
    pub fn name(self) -> &'static str {
        match self {
            Source::None => "none",
            Source::Kinematic => "kinematic",
            Source::LiftModel => "lift_model",
            Source::SideForceModel => "side_force_model",
            Source::PitotCalibrated => "pitot_calibrated",
            Source::Pitot => "pitot",
            Source::TurbulenceFilter => "turbulence_filter",
            Source::PitotGnssFilter => "pitot_gnss_filter",
            Source::FrozenWind => "frozen_wind",
        }
    }
}

/// The source of each recommended quantity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Sources {
    /// Angle of attack.
    pub alpha: Source,
    /// Sideslip.
    pub beta: Source,
    /// Airspeed.
    pub airspeed: Source,
    /// Wind.
    pub wind: Source,
}

/// Tuning of the recommended estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct RecommendedConfig {
    /// Length of the means the bias filters learn from, s.
    pub block_s: f64,
    /// Initial sigma of the bias offset b0, rad.
    pub bias0_sigma_rad: f64,
    /// Initial sigma of the bias slope b1 (rad per rad).
    pub bias1_sigma: f64,
    /// Random-walk spectral densities of (b0, b1), per second: how fast the model's error
    /// may change with the flight condition.
    pub bias_q: [f64; 2],
    /// The model angle is recommended only while the bias correction's sigma is below this,
    /// rad.
    pub max_bias_sigma_rad: f64,
    /// Reference angle of the slope term, rad.
    pub alpha_ref_rad: f64,
    /// Floor of a model angle's short-term sigma (accelerometer noise, unmodelled control
    /// terms), rad.
    pub model_sigma_floor_rad: f64,
    /// Time constant of the measured scatter of kinematic - model, s.
    pub scatter_tau_s: f64,
    /// Slowly varying attitude (pitch) error of the AHRS that the kinematic angles carry, rad,
    /// and its correlation time, s: the bias filters do not learn it as a model error.
    pub attitude_error_rad: f64,
    /// Correlation time of the attitude error, s.
    pub attitude_error_tau_s: f64,
    /// Gamma is taken from the pitot + GNSS filter while it reports `converged` with a sigma
    /// below this, and held otherwise.
    pub max_gamma_sigma: f64,
    /// The pitot + GNSS filter.
    pub wind: Px4WindConfig,
    /// The turbulence EKF (lateral variant).
    pub lift: Wenz2016Config,
    /// In turbulence the airspeed is the calibrated pitot itself only while the pitot's
    /// measured noise is below this, m/s (a noisier pitot is better filtered).
    pub max_pitot_noise_mps: f64,
    /// A pitot reading older than this is not the airspeed, s.
    pub max_pitot_age_s: f64,
    /// The airspeed monitor: once it declares the pitot failed, the inner filters get the
    /// synthetic airspeed in place of the pitot and the estimate flies on the frozen wind
    /// (`pitot_out`); with no wind learnt yet (a failure in the first seconds), no pitot.
    pub monitor: MonitorConfig,
    /// Below this horizontal gust intensity (m/s) the wind is the pitot + GNSS filter's
    /// steady wind rather than the turbulence filter's.
    pub calm_gust_mps: f64,
    /// The lift inversion learns from the kinematic AoA from this long after the wind
    /// filter started, s.
    pub learn_after_s: f64,
    /// The lift model inverted for AoA, where mass and wing area are known: the AoA then
    /// comes from it rather than from the turbulence EKF's bias-corrected angle.
    pub inversion: Option<LiftInversionConfig>,
}

impl RecommendedConfig {
    /// Defaults for an aircraft (only mass, wing area and span are used, where known).
    pub fn for_aircraft(info: &AircraftInfo) -> Self {
        Self {
            block_s: 1.0,
            // the lift-model offset on an airframe we have no file for, with the slope at
            // its lifting-line value (test bed, tuning flights: 0.4-1.6 deg RMSE)
            bias0_sigma_rad: 2f64.to_radians(),
            bias1_sigma: 0.0,
            // 0.1 deg per minute for b0; b1 off
            bias_q: [0.1f64.to_radians().powi(2) / 60.0, 0.0],
            max_bias_sigma_rad: 0.5f64.to_radians(),
            alpha_ref_rad: 0.05,
            model_sigma_floor_rad: 0.15f64.to_radians(),
            scatter_tau_s: 60.0,
            max_gamma_sigma: 0.03,
            // typical of small autopilots' attitude filters (a few tenths of a degree,
            // wandering over about a minute)
            attitude_error_rad: 0.3f64.to_radians(),
            attitude_error_tau_s: 60.0,
            wind: Px4WindConfig::default(),
            lift: Self::lift_config(info),
            learn_after_s: 10.0,
            // measured on the test bed: in calm S-turns (gusts about 0.1 m/s by this
            // measure) the turbulence filter's wind is 0.3-0.5 m/s off, the steady wind
            // 0.1-0.25; with any turbulence (0.45 m/s and more) the turbulence filter's is
            // the better one
            calm_gust_mps: 0.25,
            max_pitot_noise_mps: 0.2,
            max_pitot_age_s: 0.5,
            monitor: MonitorConfig::default(),
            inversion: LiftInversionConfig::for_aircraft(info),
        }
    }
}

impl RecommendedConfig {
    /// The inner turbulence EKF: lateral, with the lift slope held near its lifting-line
    /// value (Helmbold, from the aspect ratio; zero variance: not learnt). Learnt, the slope collapsed on the test bed
    /// (Talon, calm S-turns: 0.21 for 4.9; manoeuvres 2.7): the AoA barely varies while the
    /// kinematic AoA carries the AHRS pitch error, so the data fit a flat lift curve (errors
    /// in the regressor). The lifting-line value was within 4 % on both test-bed airframes;
    /// the bias filter takes what is left.
    ///
    /// Without mass or wing area K is folded into the coefficients and there is no
    /// lifting-line value to hold: the slope is then learnt as in `wenz2016_lateral`.
    fn lift_config(info: &AircraftInfo) -> Wenz2016Config {
        let mut c = Wenz2016Config::for_aircraft(info, true);
        if info.lift_k_per_m().is_some() {
            c.p0[wenz2016::CLA] = 0.0;
            c.q[wenz2016::CLA] = 0.0;
        }
        c
    }
}

/// The gust scales of one frame (MIL-F-8785C at its altitude), computed once per frame.
#[derive(Debug, Clone, Copy)]
struct Gusts {
    /// The noise of the bias filters, and that of the lift inversion.
    blocks: [BlockNoise; 2],
    /// Ratio of the lateral (and longitudinal) to the vertical gust intensity.
    lateral_to_vertical: f64,
    /// Longitudinal scale length L_u, m.
    length_u_m: f64,
}

/// The recommended estimate.
#[derive(Debug, Clone)]
pub struct Recommended {
    cfg: RecommendedConfig,
    wind: Px4Wind,
    lift: Wenz2016,
    alpha_bias: BiasFilter,
    beta_bias: BiasFilter,
    inversion: Option<LiftInversion>,
    sources: Sources,
    last_t_s: Option<f64>,
    last: Option<Estimate>,
    held_gamma: Option<Uncertain>,
    last_pitot: Option<(f64, f64)>,
    pitot_noise_var: Option<f64>,
    last_gnss_t_s: Option<f64>,
    gamma_since_t_s: Option<f64>,
    /// Mean absolute heading rate, rad/s (memory [`HEADING_RATE_TAU_S`]).
    heading_rate_radps: Option<f64>,
    monitor: AirspeedMonitor,
    epoch: u32,
}

/// The pitot + GNSS filter's steady wind `w` as the estimate's wind, its turbulent part
/// zero with `turb_sigma_mps` per axis.
fn take_steady_wind(e: &mut Estimate, w: &Estimate, turb_sigma_mps: [f64; 3]) {
    e.wind_steady_ned_mps = w.wind_steady_ned_mps;
    e.wind_turb_ned_mps = turb_sigma_mps.map(|sigma| Uncertain { value: 0.0, sigma });
}

impl Recommended {
    /// The estimate with a configuration.
    pub fn new(cfg: RecommendedConfig) -> Self {
        let (alpha_bias, beta_bias) = Self::bias_filters(&cfg);
        Self {
            wind: Px4Wind::new(cfg.wind.clone()),
            lift: Wenz2016::new(cfg.lift.clone()),
            alpha_bias,
            beta_bias,
            inversion: cfg.inversion.clone().map(LiftInversion::new),
            sources: Sources::default(),
            last_t_s: None,
            last: None,
            held_gamma: None,
            last_pitot: None,
            pitot_noise_var: None,
            last_gnss_t_s: None,
            gamma_since_t_s: None,
            heading_rate_radps: None,
            monitor: AirspeedMonitor::new(cfg.monitor.clone()),
            epoch: 0,
            cfg,
        }
    }

    fn bias_filters(cfg: &RecommendedConfig) -> (BiasFilter, BiasFilter) {
        let f = |x_ref| BiasFilter::new(cfg.bias0_sigma_rad, cfg.bias1_sigma, cfg.bias_q, x_ref);
        (f(cfg.alpha_ref_rad), f(0.0))
    }

    /// The frame's gust scales. The bias filters' correlation time is the horizontal scale:
    /// in a banked turn the body z axis leans into the horizontal, so the kinematic AoA
    /// carries the horizontal gusts (and the wind filter's lag behind them) as well as the
    /// vertical ones. The lift inversion learns from the flight's whole history, whose error
    /// is dominated by the vertical gusts: what their mean averages is their integral time
    /// scale, which for the Dryden vertical spectrum is `L_w / (2 V)` (its spectrum at zero
    /// frequency is half a first-order process's of the same `L`).
    fn gusts(&self, frame: &SensorFrame, airspeed_mps: f64) -> Gusts {
        let p = mil_f_8785c_params(frame.alt_m.max(0.0), 1.0);
        let v = airspeed_mps.max(5.0);
        let noise = |corr_s| BlockNoise {
            block_s: self.cfg.block_s,
            gust_corr_s: corr_s,
            attitude_var: self.cfg.attitude_error_rad.powi(2),
            attitude_corr_s: self.cfg.attitude_error_tau_s,
            scatter_tau_s: self.cfg.scatter_tau_s,
        };
        Gusts {
            blocks: [
                noise(p.length_m[0].max(p.length_m[2]) / v),
                noise(0.5 * p.length_m[2] / v),
            ],
            lateral_to_vertical: p.sigma_mps[1] / p.sigma_mps[2],
            length_u_m: p.length_m[0],
        }
    }

    /// The gamma in use, and 1 (exact) while none is.
    fn gamma_in_use(&self) -> Uncertain {
        self.held_gamma.unwrap_or(Uncertain {
            value: 1.0,
            sigma: 0.0,
        })
    }

    /// The pitot reading of the last `max_pitot_age_s` scaled by the gamma in use (1 when
    /// none), with its sigma (the pitot's measured noise and gamma's), while that noise is
    /// below `max_pitot_noise_mps`.
    ///
    /// Gamma's sigma from the pitot + GNSS filter does not know the gusts: a constant-wind
    /// fit of the scale carries the longitudinal gusts over the time it learnt
    /// (`learnt_s`), `sigma_u / V` times the square root of a Gauss-Markov mean's variance
    /// factor and of [`wind_axes_factor`] (test bed: a whole-flight fit is 1.1-1.8 % off on
    /// the pitot-scale flights).
    fn pitot_airspeed(&self, t_s: f64, gusts: &Gusts, learnt_s: f64) -> Option<Uncertain> {
        let (t, um) = self.last_pitot?;
        let noise = self.pitot_noise_var?.sqrt();
        let quiet = noise < self.cfg.max_pitot_noise_mps;
        if t_s - t > self.cfg.max_pitot_age_s || !quiet {
            return None;
        }
        let g = self.gamma_in_use();
        let va = g.value * um;
        let gust = self.horizontal_gust_sigma_mps(gusts, va).unwrap_or(0.0);
        let t_u = gusts.length_u_m / va.max(5.0);
        let axes = wind_axes_factor(self.heading_rate_radps.unwrap_or(0.0), t_u);
        let mean_var = mean_variance_factor(t_u, self.cfg.block_s, learnt_s);
        let gust_scale = gust / va.max(5.0) * (mean_var * axes).sqrt();
        Some(Uncertain {
            value: va,
            sigma: (g.value * noise).hypot(um * g.sigma.hypot(g.value * gust_scale)),
        })
    }

    /// How long the gamma in use has been learnt: since it was first taken, or since the
    /// wind filter started while none is.
    fn gamma_learnt_s(&self, frame: &SensorFrame, w: &Estimate) -> f64 {
        frame.t_s - self.gamma_since_t_s.unwrap_or(w.epoch_start_t_s)
    }

    /// Notes the valid pitot (and its noise) and GNSS readings of an accepted frame.
    fn track_sensors(&mut self, frame: &SensorFrame) {
        if let Some(p) = frame.pitot_mps.and_then(|p| check_pitot(p).ok()) {
            self.track_pitot_noise(frame.t_s, p);
            self.last_pitot = Some((frame.t_s, p));
        }
        if frame
            .gnss_vel_ned_mps
            .is_some_and(|v| check_gnss(v).is_ok())
        {
            self.last_gnss_t_s = Some(frame.t_s);
        }
    }

    /// The mean absolute heading rate, `(q sin(roll) + r cos(roll)) / cos(pitch)`.
    fn track_heading_rate(&mut self, frame: &SensorFrame, dt: f64) {
        let [roll, pitch, _] = frame.euler_rad;
        let g = frame.gyro_body_radps;
        let rate = ((g.y * roll.sin() + g.z * roll.cos()) / pitch.cos().max(0.1)).abs();
        let a = (dt / HEADING_RATE_TAU_S).clamp(0.0, 1.0);
        let m = self.heading_rate_radps.get_or_insert(rate);
        *m += a * (rate - *m);
    }

    /// The pitot's noise from successive readings (`(u_k - u_k-1)^2 / 2`: the airspeed
    /// itself barely changes in the 10-40 ms between them), averaged over `scatter_tau_s`.
    fn track_pitot_noise(&mut self, t_s: f64, um: f64) {
        let Some((t0, u0)) = self.last_pitot else {
            return;
        };
        let dt = t_s - t0;
        if !(dt > 0.0 && dt <= 0.1) {
            return;
        }
        let d2 = 0.5 * (um - u0).powi(2);
        let a = (dt / self.cfg.scatter_tau_s).clamp(0.0, 1.0);
        let v = self.pitot_noise_var.get_or_insert(d2);
        *v += a * (d2 - *v);
    }

    /// The lateral gusts' variance in sideslip, rad^2, where the lift inversion measures the
    /// vertical ones: its per-frame scatter against the kinematic AoA, scaled by
    /// MIL-F-8785C's ratio of the lateral to the vertical intensity. (The lift model is the
    /// validated one: a lift curve explains the test bed's true AoA to 0.03-0.10 deg, so the
    /// AoA scatter is the gusts'; the side-force model has no such validation, and the
    /// scatter of the two sideslips alone does not tell which of them is wrong.)
    fn lateral_gust_var(&self, gusts: &Gusts) -> Option<f64> {
        let inv = self.inversion.as_ref().filter(|i| i.learnt())?;
        Some((inv.frame_scatter() * gusts.lateral_to_vertical).powi(2))
    }

    /// The horizontal gusts' intensity, m/s, from the lift model's AoA scatter against the
    /// kinematic AoA (the inversion's, or the bias-corrected filter angle's where K is
    /// unknown) at airspeed `va`; `None` until one has learnt.
    fn horizontal_gust_sigma_mps(&self, gusts: &Gusts, va: f64) -> Option<f64> {
        let scatter = match &self.inversion {
            Some(inv) => inv.learnt().then(|| inv.frame_scatter()),
            None => (self.alpha_bias.learnt()).then(|| self.alpha_bias.frame_scatter()),
        }?;
        Some(scatter * va * gusts.lateral_to_vertical)
    }

    /// The steady wind of the pitot + GNSS filter in calm air (horizontal gusts below
    /// [`RecommendedConfig::calm_gust_mps`], with hysteresis), where the turbulence
    /// filter's turbulence states wander with nothing to follow: true when it took it.
    fn steady_wind_if_calm(
        &self,
        prev: Source,
        gusts: &Gusts,
        w: &Estimate,
        e: &mut Estimate,
    ) -> bool {
        let Some(gust) = self.horizontal_gust_sigma_mps(gusts, e.airspeed_mps.value) else {
            return false;
        };
        let limit = if prev == Source::PitotGnssFilter {
            self.cfg.calm_gust_mps / SWITCH_RATIO
        } else {
            self.cfg.calm_gust_mps
        };
        if gust >= limit {
            return false;
        }
        take_steady_wind(e, w, [gust; 3]);
        true
    }

    /// The AoA from the lift inversion (where K is known) or from the turbulence EKF's
    /// angle with its learnt bias, and its source.
    fn alpha(
        &mut self,
        frame: &SensorFrame,
        w: &Estimate,
        l: &Estimate,
        dt: f64,
        ok: [bool; 2],
        noises: &[BlockNoise; 2],
    ) -> (Uncertain, Source) {
        let [lift_ok, wind_ok] = ok;
        let Some(mut inv) = self.inversion.take() else {
            if lift_ok && wind_ok && dt > 0.0 {
                let (am, ak) = (l.alpha_rad.value, w.alpha_kinematic_rad);
                self.alpha_bias.add(dt, am, ak - am, &noises[0]);
            }
            let c = Correction::of_bias(&self.alpha_bias, l.alpha_rad.value);
            return self.pick_alpha(lift_ok, c, l.alpha_rad, w);
        };
        let picked = self.alpha_from_inversion(&mut inv, frame, w, dt, wind_ok, &noises[1]);
        self.inversion = Some(inv);
        picked
    }

    fn alpha_from_inversion(
        &self,
        inv: &mut LiftInversion,
        frame: &SensorFrame,
        w: &Estimate,
        dt: f64,
        wind_ok: bool,
        noise: &BlockNoise,
    ) -> (Uncertain, Source) {
        let gamma = self.gamma_in_use().value;
        let Some(cl) = inv.cl_raw(frame) else {
            // no recent pitot: the kinematic angle (the model's value is not used)
            let c = Correction::of_inversion(inv, gamma, noise);
            return self.pick_alpha(false, c, Uncertain::default(), w);
        };
        // the wind triangle's AoA is usable once the wind filter has a wind, before it
        // calls itself converged (its settling time, 60 s, is for the pitot scale; the AoA
        // barely depends on the horizontal wind in level flight)
        let settled = frame.t_s - w.epoch_start_t_s >= self.cfg.learn_after_s;
        // ... and has a ground velocity (GNSS within the last second: the wind filter
        // reports `initializing` before it has any, and its AoA is then a placeholder)
        let gnss_fresh = self.last_gnss_t_s.is_some_and(|t| frame.t_s - t <= 1.0);
        let kinematic_ok = gnss_fresh && (wind_ok || w.health == Health::Initializing);
        if settled && kinematic_ok {
            inv.learn(dt, cl, gamma, w.alpha_kinematic_rad, noise);
        }
        let model = Uncertain {
            value: inv.raw_alpha(cl, gamma),
            sigma: 0.0,
        };
        let c = Correction::of_inversion(inv, gamma, noise);
        self.pick_alpha(true, c, model, w)
    }

    fn pick_alpha(
        &self,
        model_ok: bool,
        c: Correction,
        model: Uncertain,
        w: &Estimate,
    ) -> (Uncertain, Source) {
        let kinematic = Uncertain {
            value: w.alpha_kinematic_rad,
            sigma: w.alpha_rad.sigma,
        };
        let prev = self.sources.alpha;
        let kin = Kinematic::new(kinematic);
        pick(prev, model_ok, c, model, kin, &self.cfg, Source::LiftModel)
    }

    /// The lift model the AoA comes from, where it is the inversion: `C_L0 = b C_La` at
    /// the gamma in use, and the slope.
    fn lift_coefficients(&self, e: &mut Estimate, noise: &BlockNoise) {
        let (Some(inv), Some(ic)) = (&self.inversion, &self.cfg.inversion) else {
            return;
        };
        let gamma = self.gamma_in_use().value;
        let b = inv.offset(gamma, noise);
        e.coefficients.c_l0 = Some(Uncertain {
            value: b.value * ic.cla_per_rad,
            sigma: b.sigma * ic.cla_per_rad,
        });
        e.coefficients.c_lalpha = Some(Uncertain {
            value: ic.cla_per_rad,
            sigma: 0.0,
        });
    }

    /// Wind and airspeed: the turbulence filter's, the steady wind in calm air, the
    /// calibrated pitot in turbulence, the pitot + GNSS filter's while the turbulence
    /// filter is not usable. Returns the wind's source.
    fn wind_and_airspeed(
        &self,
        prev: Source,
        lift_ok: bool,
        frame: &SensorFrame,
        gusts: &Gusts,
        w: &Estimate,
        e: &mut Estimate,
    ) -> (Source, Source) {
        if !lift_ok {
            e.wind_steady_ned_mps = w.wind_steady_ned_mps;
            e.wind_turb_ned_mps = w.wind_turb_ned_mps;
            e.airspeed_mps = w.airspeed_mps;
            e.health = w.health;
            return (Source::PitotGnssFilter, Source::PitotGnssFilter);
        }
        if self.steady_wind_if_calm(prev, gusts, w, e) {
            return (Source::PitotGnssFilter, Source::TurbulenceFilter);
        }
        let wind = if self.cfg.inversion.is_none() {
            self.steady_wind_unanchored(gusts, w, e);
            Source::PitotGnssFilter
        } else {
            Source::TurbulenceFilter
        };
        let learnt_s = self.gamma_learnt_s(frame, w);
        let Some(va) = self.pitot_airspeed(frame.t_s, gusts, learnt_s) else {
            return (wind, Source::TurbulenceFilter);
        };
        // in turbulence the calibrated pitot itself: the turbulence filter's airspeed lags
        // the gusts (test bed, turbulent loiters: 0.23-0.30 m/s against the pitot's
        // 0.16-0.25)
        e.airspeed_mps = va;
        let pitot = if self.held_gamma.is_some() {
            Source::PitotCalibrated
        } else {
            Source::Pitot
        };
        (wind, pitot)
    }

    /// Without mass or wing area (no lift inversion) the turbulence filter's gust states
    /// follow a lift model learnt with nothing to anchor it: the pitot + GNSS filter's
    /// steady wind instead, the gusts (where measured, else the filter's own turbulence
    /// sigma) as its turbulent part's sigma. ALFA, against ArduPlane's wind: 1.32 / 1.13
    /// m/s (N / E) with the turbulence filter's, 0.74 / 0.67 with the steady one.
    fn steady_wind_unanchored(&self, gusts: &Gusts, w: &Estimate, e: &mut Estimate) {
        let gust = self.horizontal_gust_sigma_mps(gusts, e.airspeed_mps.value);
        let turb = e.wind_turb_ned_mps;
        let sigma = [0, 1, 2].map(|i| gust.unwrap_or(turb[i].sigma.max(turb[i].value.abs())));
        take_steady_wind(e, w, sigma);
    }

    fn combine(&mut self, frame: &SensorFrame, w: &Estimate, l: &Estimate, dt: f64) -> Estimate {
        let lift_ok = matches!(l.health, Health::Converged | Health::LowExcitation);
        let wind_ok = matches!(w.health, Health::Converged | Health::LowExcitation);
        let gusts = self.gusts(frame, l.airspeed_mps.value);
        let noises = &gusts.blocks;
        if lift_ok && wind_ok && dt > 0.0 {
            let (bm, bk) = (l.beta_rad.value, w.beta_rad.value);
            self.beta_bias.add(dt, bm, bk - bm, &noises[0]);
        }
        let mut e = *l;
        let (alpha, alpha_src) = self.alpha(frame, w, l, dt, [lift_ok, wind_ok], noises);
        let kin_beta = Kinematic {
            angle: w.beta_rad,
            gust_var: self.lateral_gust_var(&gusts),
        };
        let beta_c = Correction::of_bias(&self.beta_bias, l.beta_rad.value);
        let (beta, beta_src) = pick(
            self.sources.beta,
            lift_ok,
            beta_c,
            l.beta_rad,
            kin_beta,
            &self.cfg,
            Source::SideForceModel,
        );
        e.alpha_rad = alpha;
        self.lift_coefficients(&mut e, &noises[1]);
        e.alpha_kinematic_rad = w.alpha_kinematic_rad;
        e.beta_rad = beta;
        // the gamma in use: none (the pitot as measured) until the scale was observable
        e.coefficients.gamma = self.held_gamma;
        if let Some(g) = self.held_gamma {
            // the inner filter's pitot is scaled by gamma: its uncertainty scales the airspeed
            let va = e.airspeed_mps.value;
            e.airspeed_mps.sigma = e.airspeed_mps.sigma.hypot(va * g.sigma / g.value.max(0.1));
        }
        let prev_wind = self.sources.wind;
        let (wind, airspeed) = self.wind_and_airspeed(prev_wind, lift_ok, frame, &gusts, w, &mut e);
        if wind == Source::TurbulenceFilter {
            widen_wind_to_air_data(&mut e, frame.euler_rad[2]);
        }
        self.sources = Sources {
            alpha: alpha_src,
            beta: beta_src,
            airspeed,
            wind,
        };
        e.sources = Some(self.sources);
        e.innovations = w.innovations;
        e
    }
}

impl Estimator for Recommended {
    fn name(&self) -> &'static str {
        "recommended"
    }

    fn step(&mut self, raw: &SensorFrame) -> Estimate {
        let health = self.monitor.step(raw);
        let mut inner = *raw;
        if self.monitor.failed() {
            // the inner filters fly on the synthetic airspeed as if it were the pitot
            let fresh = raw.pitot_mps.is_some() || raw.gnss_vel_ned_mps.is_some();
            let gamma = self.held_gamma.map_or(1.0, |g| g.value.max(0.1));
            inner.pitot_mps = health
                .synthetic_airspeed_mps
                .filter(|_| fresh)
                .map(|s| s.value / gamma);
        }
        let frame = &inner;
        let w = self.wind.step(frame);
        if w.health == Health::Converged {
            // gamma is taken while the pitot + GNSS filter says the scale is being learnt,
            // and held otherwise (straight legs, gaps): a pitot step into the inner filter
            // each time it switched would be worse than a held value
            self.held_gamma = w
                .coefficients
                .gamma
                .filter(|g| g.sigma < self.cfg.max_gamma_sigma);
            if self.held_gamma.is_none() {
                self.gamma_since_t_s = None;
            } else if self.gamma_since_t_s.is_none() {
                self.gamma_since_t_s = Some(frame.t_s);
            }
        }
        let mut corrected = *frame;
        if let (Some(g), Some(p)) = (self.held_gamma, frame.pitot_mps) {
            corrected.pitot_mps = Some(g.value * p);
        }
        let l = self.lift.step(&corrected);
        if l.health == Health::InputRejected {
            // the frame was refused (both inner filters check the same input): the last
            // recommended estimate stands, with the refusal counted
            return super::rejected(self.last.as_ref(), frame, self.epoch, l.rejected);
        }
        // time of accepted frames only, as the inner filters count it
        let dt = self.last_t_s.map_or(0.0, |t| (frame.t_s - t).max(0.0));
        self.last_t_s = Some(frame.t_s);
        self.track_sensors(frame);
        self.track_heading_rate(frame, dt);
        let mut e = self.combine(frame, &w, &l, dt);
        e.epoch = self.epoch;
        e.pitot = Some(health.verdict());
        if pitot_out::fly_on_frozen_wind(&mut e, &health) {
            self.sources = e.sources.unwrap_or_default();
        }
        super::publish(&mut self.last, e, frame, self.epoch, l.rejected)
    }

    fn reset(&mut self) {
        self.wind.reset();
        self.lift.reset();
        (self.alpha_bias, self.beta_bias) = Self::bias_filters(&self.cfg);
        self.inversion = self.cfg.inversion.clone().map(LiftInversion::new);
        self.sources = Sources::default();
        self.last_t_s = None;
        self.last = None;
        self.held_gamma = None;
        self.last_pitot = None;
        self.pitot_noise_var = None;
        self.last_gnss_t_s = None;
        self.gamma_since_t_s = None;
        self.heading_rate_radps = None;
        self.monitor.reset();
        self.epoch += 1;
    }

    fn epoch(&self) -> u32 {
        self.epoch
    }

    fn config_summary(&self) -> String {
        format!("{:?}", self.cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_names_are_distinct() {
        let mut names: Vec<&str> = Source::ALL.iter().map(|s| s.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), Source::ALL.len());
    }
}
