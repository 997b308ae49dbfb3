//! The lift model inverted for the angle of attack, with its one unknown learnt from the
//! flight: `alpha = C_L / C_La - b`, where `C_L = -a_z / (K V^2)` is the measured lift
//! coefficient (K = rho S / (2 m)), `C_La` the lifting-line slope (Helmbold, from the aspect
//! ratio) and `b = C_L0 / C_La` the zero-lift offset.
//!
//! Why this form, measured on the JSBSim test bed (airframes that are not ours): a lift
//! curve `alpha = c0 + c1 C_L` fitted to the truth explains the true AoA to 0.03-0.10 deg
//! RMS on every flight, so the structure is right; what an estimator cannot know is the
//! offset, and the lifting-line slope is within 4 % of both airframes'. The offset is the
//! flight's mean of `C_L / C_La - alpha_kinematic`: the kinematic (wind-triangle) AoA is
//! unbiased on average but carries the vertical gusts, which no kinematic sensor sees and
//! which average out only slowly (a Dryden gust of 3-4 deg in AoA, correlated over 8-17 s:
//! about 0.8 deg left after 100 s). The mean is a plain (time-weighted, slowly forgetting)
//! mean, nearly the best unbiased estimate of a constant in such noise; a Kalman filter
//! with a random-walk offset (the previous design) chased the gusts.
//!
//! The mean is kept as two sums, of the lift coefficient computed with the raw pitot and of
//! the kinematic AoA, so that a pitot scale gamma learnt later applies to the whole history
//! (`C_L = C_L,pitot / gamma^2`): on a pitot 8 % low gamma changes C_L by 18 %, 0.8 deg.

use super::bias_filter::BlockNoise;
use super::{check_pitot, AircraftInfo, SensorFrame, Uncertain};

/// Tuning of the lift inversion.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftInversionConfig {
    /// K = rho S / (2 m) at `rho_kgm3`, 1/m.
    pub lift_k_per_m: f64,
    /// Density K was computed at, kg/m^3 (a measured density rescales K).
    pub rho_kgm3: f64,
    /// Lift slope, 1/rad.
    pub cla_per_rad: f64,
    /// Below this pitot airspeed nothing is learnt nor inverted, m/s.
    pub min_airspeed_mps: f64,
    /// A pitot reading older than this is not used, s.
    pub max_pitot_age_s: f64,
    /// Lift coefficients outside (-max, max) (stall, ground, a bad sample) are not learnt
    /// from.
    pub max_abs_cl: f64,
    /// Memory of the offset's mean, s (long: the offset is a property of the airframe).
    pub memory_s: f64,
    /// Prior sigma of the offset, rad.
    pub offset_sigma0_rad: f64,
}

impl LiftInversionConfig {
    /// For an aircraft whose mass and wing area are known; `None` otherwise (no K).
    pub fn for_aircraft(info: &AircraftInfo) -> Option<Self> {
        // a degenerate mass, wing area or density would give an infinite or negative K
        let k = info.lift_k_per_m().filter(|k| k.is_finite() && *k > 0.0)?;
        let ar = info
            .aspect_ratio()
            .filter(|a| a.is_finite() && *a > 0.5)
            .unwrap_or(6.0);
        Some(Self {
            lift_k_per_m: k,
            rho_kgm3: info.rho_kgm3,
            cla_per_rad: helmbold_cla(ar),
            min_airspeed_mps: 8.0,
            max_pitot_age_s: 0.5,
            max_abs_cl: 1.5,
            memory_s: 1200.0,
            // zero-lift angles of small UAVs: a few degrees either way
            offset_sigma0_rad: 5f64.to_radians(),
        })
    }
}

/// Most a frame counts for in the offset's mean, s (a frame after a gap is one frame).
const MAX_FRAME_WEIGHT_S: f64 = 0.1;

/// Floor of the scatter variances, rad^2 (noise-free or replayed data would give 0).
const MIN_VAR: f64 = 1e-10;

/// Lifting-line lift slope of a wing of aspect ratio `ar` (Helmbold, low aspect ratio:
/// `C_La = 2 pi AR / (2 + sqrt(AR^2 + 4))`), 1/rad.
pub fn helmbold_cla(ar: f64) -> f64 {
    2.0 * std::f64::consts::PI * ar / (2.0 + (ar * ar + 4.0).sqrt())
}

/// Variance of the mean over `w_s` of a first-order Gauss-Markov process of unit variance
/// and correlation time `tau_s` (exact: `2 T/W (1 - T/W (1 - exp(-W/T)))`), at least that of
/// independent samples one block long.
pub fn mean_variance_factor(tau_s: f64, block_s: f64, w_s: f64) -> f64 {
    if w_s <= 0.0 {
        return 1.0;
    }
    let r = tau_s.max(1e-9) / w_s;
    let exact = 2.0 * r * (1.0 - r * (1.0 - (-1.0 / r).exp()));
    exact.max(block_s / w_s).min(1.0)
}

/// The inversion and its learnt offset.
#[derive(Debug, Clone)]
pub struct LiftInversion {
    cfg: LiftInversionConfig,
    last_pitot: Option<(f64, f64)>,
    // forgetting sums: time, C_L with the raw pitot, kinematic AoA
    sum_w_s: f64,
    sum_cl: f64,
    sum_alpha: f64,
    // current block of residuals C_L / C_La - alpha_kinematic
    block_sum: f64,
    block_sum_sq: f64,
    block_n: u32,
    block_t_s: f64,
    var_block: f64,
    var_frame: f64,
    blocks: u32,
}

impl LiftInversion {
    /// A fresh inversion (nothing learnt).
    pub fn new(cfg: LiftInversionConfig) -> Self {
        let v0 = cfg.offset_sigma0_rad.powi(2);
        Self {
            cfg,
            last_pitot: None,
            sum_w_s: 0.0,
            sum_cl: 0.0,
            sum_alpha: 0.0,
            block_sum: 0.0,
            block_sum_sq: 0.0,
            block_n: 0,
            block_t_s: 0.0,
            var_block: v0,
            var_frame: v0,
            blocks: 0,
        }
    }

    /// The lift coefficient of this frame with the raw (unscaled) pitot, if a recent pitot
    /// reading above the minimum airspeed exists. Call once per frame.
    pub fn cl_raw(&mut self, frame: &SensorFrame) -> Option<f64> {
        if let Some(p) = frame.pitot_mps.and_then(|p| check_pitot(p).ok()) {
            self.last_pitot = Some((frame.t_s, p));
        }
        let (t, v) = self.last_pitot?;
        if frame.t_s - t > self.cfg.max_pitot_age_s || v < self.cfg.min_airspeed_mps {
            return None;
        }
        // a measured density outside what any small UAV flies in is not used
        let rho_ratio = frame
            .rho_kgm3
            .filter(|r| (0.3..=1.6).contains(r))
            .map_or(1.0, |r| r / self.cfg.rho_kgm3);
        let k = self.cfg.lift_k_per_m * rho_ratio;
        Some(-frame.acc_body_mps2[2] / (k * v * v))
    }

    /// The uncorrected model angle `C_L / C_La` at pitot scale `gamma`, rad.
    pub fn raw_alpha(&self, cl_raw: f64, gamma: f64) -> f64 {
        cl_raw / (gamma * gamma * self.cfg.cla_per_rad)
    }

    /// Learns from one frame: its raw lift coefficient, the pitot scale in use and the
    /// kinematic AoA; `dt_s` is the time since the last frame.
    pub fn learn(&mut self, dt_s: f64, cl_raw: f64, gamma: f64, alpha_kin: f64, n: &BlockNoise) {
        let cl_ok = cl_raw.is_finite() && cl_raw.abs() < self.cfg.max_abs_cl;
        if !cl_ok || !alpha_kin.is_finite() || dt_s <= 0.0 {
            return;
        }
        // one frame's weight: after a gap, not the whole gap's
        let dt_s = dt_s.min(MAX_FRAME_WEIGHT_S);
        let r = self.raw_alpha(cl_raw, gamma) - alpha_kin;
        let pred = self.offset_value(gamma);
        let a = (dt_s / n.scatter_tau_s).clamp(0.0, 1.0);
        if self.blocks > 0 {
            let d2 = (r - pred).powi(2).min(25.0 * self.var_frame);
            self.var_frame = (self.var_frame + a * (d2 - self.var_frame)).max(MIN_VAR);
        }
        let lambda = (-dt_s / self.cfg.memory_s).exp();
        self.sum_w_s = lambda * self.sum_w_s + dt_s;
        self.sum_cl = lambda * self.sum_cl + dt_s * cl_raw;
        self.sum_alpha = lambda * self.sum_alpha + dt_s * alpha_kin;
        self.block_sum += r;
        self.block_sum_sq += r * r;
        self.block_n += 1;
        self.block_t_s += dt_s;
        if self.block_t_s < n.block_s {
            return;
        }
        let count = f64::from(self.block_n);
        let mean = self.block_sum / count;
        let y = mean - pred;
        let t = self.block_t_s;
        if self.blocks == 0 {
            // the first block sets the scatter's scale from its own spread (the prior's would
            // be far too wide; its mean's distance from the offset, which it made, is ~0):
            // conservative, a frame's variance is at least a block mean's
            let within = (self.block_sum_sq / count - mean * mean).max(MIN_VAR);
            self.var_block = within;
            self.var_frame = within;
        } else {
            let ab = (t / n.scatter_tau_s).clamp(0.0, 1.0);
            let y2 = y.powi(2).min(25.0 * self.var_block);
            self.var_block = (self.var_block + ab * (y2 - self.var_block)).max(MIN_VAR);
        }
        (
            self.block_sum,
            self.block_sum_sq,
            self.block_n,
            self.block_t_s,
        ) = (0.0, 0.0, 0, 0.0);
        self.blocks += 1;
    }

    fn offset_value(&self, gamma: f64) -> f64 {
        if self.sum_w_s <= 0.0 {
            return 0.0;
        }
        (self.sum_cl / (gamma * gamma * self.cfg.cla_per_rad) - self.sum_alpha) / self.sum_w_s
    }

    /// The offset `b` (rad) at pitot scale `gamma`, with its sigma: the measured scatter of
    /// 1-s means, counted as one independent sample per gust correlation time (and per
    /// attitude-error correlation time for the AHRS's part), at most the prior's.
    pub fn offset(&self, gamma: f64, n: &BlockNoise) -> Uncertain {
        let v0 = self.cfg.offset_sigma0_rad.powi(2);
        if self.blocks == 0 || self.sum_w_s <= 0.0 {
            return Uncertain {
                value: 0.0,
                sigma: v0.sqrt(),
            };
        }
        let var_att = n.attitude_var.min(self.var_block);
        let var_gust = (self.var_block - var_att).max(1e-12);
        let w = self.sum_w_s;
        let var_data = var_gust * mean_variance_factor(n.gust_corr_s, n.block_s, w)
            + var_att * mean_variance_factor(n.attitude_corr_s, n.block_s, w);
        // the prior bounds the sigma but does not pull the mean: its centre (0) is no
        // better a guess than any other zero-lift angle
        Uncertain {
            value: self.offset_value(gamma),
            sigma: var_data.min(v0).sqrt(),
        }
    }

    /// Whether at least one block was learnt.
    pub fn learnt(&self) -> bool {
        self.blocks > 0
    }

    /// Per-frame RMS of kinematic - corrected model: the kinematic angle's scatter, rad.
    pub fn frame_scatter(&self) -> f64 {
        self.var_frame.max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn cfg() -> LiftInversionConfig {
        LiftInversionConfig {
            lift_k_per_m: 0.09,
            rho_kgm3: 1.2,
            cla_per_rad: 4.9,
            min_airspeed_mps: 8.0,
            max_pitot_age_s: 0.5,
            max_abs_cl: 1.5,
            memory_s: 1200.0,
            offset_sigma0_rad: 5f64.to_radians(),
        }
    }

    fn noise(corr_s: f64) -> BlockNoise {
        BlockNoise {
            block_s: 1.0,
            gust_corr_s: corr_s,
            attitude_var: 0.0,
            attitude_corr_s: 60.0,
            scatter_tau_s: 60.0,
        }
    }

    fn frame(t_s: f64, az: f64, pitot: f64) -> SensorFrame {
        SensorFrame {
            t_s,
            acc_body_mps2: Vector3::new(0.0, 0.0, az),
            gyro_body_radps: Vector3::zeros(),
            euler_rad: [0.0; 3],
            alt_m: 100.0,
            gnss_vel_ned_mps: None,
            pitot_mps: Some(pitot),
            controls: None,
            rho_kgm3: None,
        }
    }

    /// A flight whose true AoA varies, flown with a pitot reading `1/gamma` of the truth;
    /// the kinematic AoA is the truth plus Gauss-Markov gusts. The learnt offset, applied
    /// with the true gamma at the end, gives the true AoA within its 2 sigma on most seeds,
    /// and the sigma is not claimed far below the error's spread.
    #[test]
    fn learns_the_zero_lift_offset_with_an_honest_sigma_and_rescales_with_gamma() {
        let (c, gamma, cl0, v) = (cfg(), 1.087, 0.3, 16.0);
        let dt = 0.02;
        let n = noise(8.0);
        let n01 = Normal::new(0.0, 1.0).unwrap();
        let mut inside = 0;
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut inv = LiftInversion::new(c.clone());
            let phi = (-dt / 8.0f64).exp();
            let mut g = 0.0;
            let mut last = 0.0;
            for i in 0..30_000 {
                let t = f64::from(i) * dt;
                let alpha = 0.05 + 0.02 * (t / 7.0).sin();
                let cl = cl0 + c.cla_per_rad * alpha;
                let az = -cl * c.lift_k_per_m * v * v;
                g = phi * g + (1.0 - phi * phi).sqrt() * 3f64.to_radians() * n01.sample(&mut rng);
                let clp = inv.cl_raw(&frame(t, az, v / gamma)).unwrap();
                // gamma is learnt late: the first half of the flight uses 1
                let used = if t < 300.0 { 1.0 } else { gamma };
                inv.learn(dt, clp, used, alpha + g, &n);
                last = inv.raw_alpha(clp, gamma) - inv.offset(gamma, &n).value - alpha;
            }
            let off = inv.offset(gamma, &n);
            assert!(
                off.sigma < 1f64.to_radians(),
                "sigma {}",
                off.sigma.to_degrees()
            );
            assert!(
                off.sigma > 0.2f64.to_radians(),
                "sigma {}",
                off.sigma.to_degrees()
            );
            inside += usize::from(last.abs() <= 2.0 * off.sigma);
        }
        assert!(inside >= 16, "{inside} of 20 within 2 sigma");
    }

    #[test]
    fn mean_variance_factor_matches_a_simulated_gauss_markov_process() {
        // 2000 means over 120 s of a unit process correlated over 30 s, at 10 Hz
        let n01 = Normal::new(0.0, 1.0).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (dt, tau, w): (f64, f64, f64) = (0.1, 30.0, 120.0);
        let phi = (-dt / tau).exp();
        let mut sum_sq = 0.0;
        for _ in 0..2000 {
            let mut x = n01.sample(&mut rng);
            let mut sum = 0.0;
            for _ in 0..(w / dt) as usize {
                sum += x;
                x = phi * x + (1.0 - phi * phi).sqrt() * n01.sample(&mut rng);
            }
            sum_sq += (sum * dt / w).powi(2);
        }
        let measured = sum_sq / 2000.0;
        let f = mean_variance_factor(tau, 1.0, w);
        assert!(
            (measured / f - 1.0).abs() < 0.1,
            "measured {measured}, formula {f}"
        );
        // long means: 2 T / W
        assert!((mean_variance_factor(10.0, 1.0, 1e5) - 2e-4).abs() < 1e-6);
    }

    #[test]
    fn hostile_input_is_not_learnt() {
        let mut inv = LiftInversion::new(cfg());
        let n = noise(8.0);
        for (i, p) in [f64::NAN, f64::INFINITY, -3.0, 400.0]
            .into_iter()
            .enumerate()
        {
            let f = frame(f64::from(i as u32), -9.8, p);
            assert_eq!(inv.cl_raw(&f), None, "pitot {p}");
        }
        // a good reading, then a nonsense density: K is not rescaled by it
        let mut f = frame(10.0, -9.8, 16.0);
        let cl = inv.cl_raw(&f).unwrap();
        f.rho_kgm3 = Some(0.0);
        assert_eq!(inv.cl_raw(&f), Some(cl));
        for bad in [f64::NAN, f64::INFINITY, 2.0] {
            inv.learn(0.02, bad, 1.0, 0.05, &n);
        }
        inv.learn(0.02, cl, 1.0, f64::NAN, &n);
        inv.learn(0.0, cl, 1.0, 0.05, &n);
        assert!(!inv.learnt());
        assert_eq!(inv.offset(1.0, &n).value, 0.0);
        // a degenerate aircraft gets no inversion (infinite K) or the default aspect ratio
        let mut info = AircraftInfo {
            mass_kg: Some(0.0),
            wing_area_m2: Some(0.8),
            wing_span_m: Some(0.0),
            rho_kgm3: 1.2,
            model: None,
        };
        assert!(LiftInversionConfig::for_aircraft(&info).is_none());
        info.mass_kg = Some(3.0);
        let c = LiftInversionConfig::for_aircraft(&info).unwrap();
        assert!((c.cla_per_rad - helmbold_cla(6.0)).abs() < 1e-12);
    }

    #[test]
    fn a_frame_after_a_gap_counts_as_one_frame() {
        let c = cfg();
        let n = noise(8.0);
        let mut inv = LiftInversion::new(c.clone());
        let cl = 0.3 + c.cla_per_rad * 0.05;
        // 100 s of frames whose residual says offset b1, then one after a 1-hour gap with b2
        for _ in 0..5000 {
            inv.learn(0.02, cl, 1.0, 0.05 - 0.01, &n);
        }
        inv.learn(3600.0, cl, 1.0, 0.05 - 0.2, &n);
        let b = inv.offset(1.0, &n).value;
        let b1 = cl / c.cla_per_rad - 0.04;
        assert!((b - b1).abs() < 0.001, "offset {b} against {b1}");
    }

    #[test]
    fn no_pitot_or_slow_pitot_gives_no_lift_coefficient() {
        let mut inv = LiftInversion::new(cfg());
        let mut f = frame(0.0, -9.8, 5.0);
        assert_eq!(inv.cl_raw(&f), None, "below the minimum airspeed");
        f.pitot_mps = Some(16.0);
        assert!(inv.cl_raw(&f).is_some());
        f.pitot_mps = None;
        f.t_s = 1.0;
        assert_eq!(inv.cl_raw(&f), None, "pitot reading too old");
        let n = noise(8.0);
        assert!(!inv.learnt());
        let o = inv.offset(1.0, &n);
        assert_eq!(o.value, 0.0);
        assert!((o.sigma - 5f64.to_radians()).abs() < 1e-12);
    }
}
