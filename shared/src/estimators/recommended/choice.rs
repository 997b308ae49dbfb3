//! How the recommended estimate chooses between a corrected model angle and the
//! kinematic one, and the uncertainty terms its inner filters do not know.

use super::{RecommendedConfig, Source};
use crate::estimators::bias_filter::{BiasFilter, BlockNoise};
use crate::estimators::lift_inversion::LiftInversion;
use crate::estimators::{Estimate, Uncertain};

/// The turbulence filter's total wind is the ground velocity less the air velocity, so its
/// horizontal error is at least the air velocity's: the airspeed's error along the heading
/// `yaw_rad` and the sideslip's (times the airspeed) across it. Widens the turbulent wind's
/// sigma (the filter's own does not know how far its sideslip and gust states are off)
/// until the total covers that.
pub(super) fn widen_wind_to_air_data(e: &mut Estimate, yaw_rad: f64) {
    let (s, c) = yaw_rad.sin_cos();
    let along = e.airspeed_mps.sigma;
    let across = e.airspeed_mps.value.abs() * e.beta_rad.sigma;
    let air_var = [
        (c * along).powi(2) + (s * across).powi(2),
        (s * along).powi(2) + (c * across).powi(2),
    ];
    for (i, var) in air_var.into_iter().enumerate() {
        let steady = e.wind_steady_ned_mps[i].sigma;
        let turb = &mut e.wind_turb_ned_mps[i].sigma;
        if var > steady.powi(2) + turb.powi(2) {
            *turb = (var - steady.powi(2)).max(0.0).sqrt();
        }
    }
}

/// Memory of the mean heading rate, s.
pub(super) const HEADING_RATE_TAU_S: f64 = 120.0;

/// How much of a body-axis gust mean's variance reaches a constant-wind fit of the pitot
/// scale when the gusts are in the mean wind's axes (MIL-F-8785C below 1000 ft, and
/// JSBSim's model): their slow part is taken as wind, and only their part at the heading's
/// rate `heading_rate_radps` looks like a scale. For a first-order process of correlation
/// time `tau_s`, the mean of `u cos(omega t)` over a long time has `2 / (1 + (omega
/// tau)^2)` times the variance of the mean of `u` (at most 1: slow heading changes are
/// the body-axis case).
pub fn wind_axes_factor(heading_rate_radps: f64, tau_s: f64) -> f64 {
    (2.0 / (1.0 + (heading_rate_radps * tau_s).powi(2))).min(1.0)
}

/// How much better the other source's sigma must be before the recommended angle switches.
pub const SWITCH_RATIO: f64 = 0.8;

/// The kinematic (wind-triangle) angle, and the variance of the gusts it misses where that
/// is known (rad^2).
#[derive(Debug, Clone, Copy)]
pub(super) struct Kinematic {
    pub(super) angle: Uncertain,
    pub(super) gust_var: Option<f64>,
}

impl Kinematic {
    pub(super) fn new(angle: Uncertain) -> Self {
        Self {
            angle,
            gust_var: None,
        }
    }
}

/// What a model angle needs added, and how well that is known.
#[derive(Debug, Clone, Copy)]
pub(super) struct Correction {
    /// Added to the model angle, rad, with its sigma.
    add: Uncertain,
    /// Whether anything was learnt yet.
    learnt: bool,
    /// Per-frame RMS of kinematic - corrected model, rad.
    scatter: f64,
}

impl Correction {
    pub(super) fn of_bias(bias: &BiasFilter, model: f64) -> Self {
        Self {
            add: bias.correction(model),
            learnt: bias.learnt(),
            scatter: bias.frame_scatter(),
        }
    }

    pub(super) fn of_inversion(inv: &LiftInversion, gamma: f64, noise: &BlockNoise) -> Self {
        let b = inv.offset(gamma, noise);
        Self {
            add: Uncertain {
                value: -b.value,
                sigma: b.sigma,
            },
            learnt: inv.learnt(),
            scatter: inv.frame_scatter(),
        }
    }
}

/// Of the corrected model angle and the kinematic angle, the one with the smaller sigma.
/// Where the gusts the wind triangle misses are measured (`kin.gust_var`), the kinematic
/// sigma includes them and the model's is its correction's with its own error: the
/// measured scatter of kinematic - model beyond the kinematic variance (at least `floor`).
/// Otherwise the kinematic sigma includes the whole measured scatter, the model's is its
/// correction's with `floor`, and the model is also taken while its correction is known to
/// better than `max_bias_sigma`. The model is used only once its correction has learnt
/// from at least one block. Hysteresis: a source in use is kept until the other's sigma is
/// better by [`SWITCH_RATIO`], so that near the boundary the recommended angle does not jump
/// between the two (their difference is the model's remaining bias) from frame to frame.
pub(super) fn pick(
    prev: Source,
    model_ok: bool,
    c: Correction,
    model: Uncertain,
    kin: Kinematic,
    cfg: &RecommendedConfig,
    model_source: Source,
) -> (Uncertain, Source) {
    let (kinematic, gust_var) = (kin.angle, kin.gust_var);
    let (floor, max_bias_sigma) = (cfg.model_sigma_floor_rad, cfg.max_bias_sigma_rad);
    let own_var = model.sigma.powi(2).max(floor * floor);
    let (model_sigma, kin_sigma, by_bias) = match gust_var {
        // the gusts the kinematic angle misses are known: what the scatter has beyond them
        // is the model's own error
        Some(g) => {
            let kin_var = kinematic.sigma.powi(2) + g;
            let own = (c.scatter.powi(2) - kin_var).max(own_var);
            ((c.add.sigma.powi(2) + own).sqrt(), kin_var.sqrt(), false)
        }
        None => (
            (c.add.sigma.powi(2) + own_var).sqrt(),
            (kinematic.sigma.powi(2) + c.scatter.powi(2)).sqrt(),
            c.add.sigma < max_bias_sigma,
        ),
    };
    let ratio = match prev {
        p if p == model_source => 1.0 / SWITCH_RATIO,
        Source::Kinematic => SWITCH_RATIO,
        _ => 1.0,
    };
    if model_ok && c.learnt && (by_bias || model_sigma < ratio * kin_sigma) {
        return (
            Uncertain {
                value: model.value + c.add.value,
                sigma: model_sigma,
            },
            model_source,
        );
    }
    (
        Uncertain {
            value: kinematic.value,
            sigma: kin_sigma,
        },
        Source::Kinematic,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// Variances over trials of the mean of a unit first-order Gauss-Markov process `u`
    /// and of the scale fit's `2 mean(u cos(omega t))`, over `w_s`.
    fn simulated_variances(tau_s: f64, omega: f64, w_s: f64, trials: usize) -> (f64, f64) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let dt = 0.1;
        let phi = (-dt / tau_s).exp();
        let kick = (1.0 - phi * phi).sqrt();
        let n = (w_s / dt) as usize;
        let (mut var_mean, mut var_proj) = (0.0, 0.0);
        for _ in 0..trials {
            let mut u: f64 = StandardNormal.sample(&mut rng);
            let (mut sum, mut proj) = (0.0, 0.0);
            for k in 0..n {
                sum += u;
                proj += 2.0 * u * (omega * k as f64 * dt).cos();
                let z: f64 = StandardNormal.sample(&mut rng);
                u = phi * u + kick * z;
            }
            var_mean += (sum / n as f64).powi(2);
            var_proj += (proj / n as f64).powi(2);
        }
        (var_mean / trials as f64, var_proj / trials as f64)
    }

    #[test]
    fn the_wind_axes_factor_is_the_simulated_ratio_of_variances() {
        // a loiter of the test bed: tau = L_u / V = 14 s, a turn every 30 s
        let (tau, omega) = (14.0, 2.0 * std::f64::consts::PI / 30.0);
        let (mean, proj) = simulated_variances(tau, omega, 600.0, 400);
        let want = wind_axes_factor(omega, tau);
        let got = proj / mean;
        assert!((got / want - 1.0).abs() < 0.25, "{got} for {want}");
        assert!(want < 0.3, "{want}");
        // slow heading changes: the body-axis case, capped at 1
        assert_eq!(wind_axes_factor(0.0, tau), 1.0);
        assert_eq!(wind_axes_factor(0.5 / tau, tau), 1.0);
    }

    #[test]
    fn the_turbulent_wind_sigma_covers_the_air_velocity_error() {
        let mut e = Estimate::empty(0.0, 0);
        e.airspeed_mps = Uncertain {
            value: 20.0,
            sigma: 0.2,
        };
        e.beta_rad.sigma = 0.02; // 0.4 m/s across the heading at 20 m/s
        for i in 0..2 {
            e.wind_steady_ned_mps[i].sigma = 0.1;
            e.wind_turb_ned_mps[i].sigma = 0.05;
        }
        let total = |e: &Estimate, i: usize| {
            e.wind_steady_ned_mps[i]
                .sigma
                .hypot(e.wind_turb_ned_mps[i].sigma)
        };
        // heading north: the airspeed's error is north, the sideslip's east
        let mut north = e;
        widen_wind_to_air_data(&mut north, 0.0);
        assert!((total(&north, 0) - 0.2).abs() < 1e-12);
        assert!((total(&north, 1) - 0.4).abs() < 1e-12);
        assert_eq!(north.wind_steady_ned_mps, e.wind_steady_ned_mps);
        // a filter sigma that already covers it is kept
        let mut wide = e;
        wide.wind_turb_ned_mps[0].sigma = 1.0;
        widen_wind_to_air_data(&mut wide, 0.0);
        assert_eq!(wide.wind_turb_ned_mps[0].sigma, 1.0);
    }
}
