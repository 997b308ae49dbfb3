//! Learns the bias of a model angle against the kinematic one from block means, with a
//! measurement variance that counts correlated errors (gusts, the AHRS's attitude error)
//! once per correlation time: the recommended estimate's correction where the lift model
//! cannot be inverted (K unknown), and its sideslip's.

use super::Uncertain;
use nalgebra::{Matrix2, Vector2};

/// How the differences kinematic - model are correlated.
#[derive(Debug, Clone, Copy)]
pub struct BlockNoise {
    /// Length of a block, s.
    pub block_s: f64,
    /// Correlation time of the gusts, s.
    pub gust_corr_s: f64,
    /// Variance of the kinematic angle's attitude error, rad^2.
    pub attitude_var: f64,
    /// Its correlation time, s.
    pub attitude_corr_s: f64,
    /// Memory of the scatter estimates, s.
    pub scatter_tau_s: f64,
}

/// Learns `kinematic - model = b0 + b1 (model - ref)` from block means (a 2-state Kalman
/// filter with a measured, correlation-inflated measurement variance).
#[derive(Debug, Clone)]
pub struct BiasFilter {
    b: Vector2<f64>,
    p: Matrix2<f64>,
    q: [f64; 2],
    x_ref: f64,
    // current block
    sum_d: f64,
    sum_x: f64,
    n: u32,
    block_t_s: f64,
    // scatter of block-mean residuals and of per-frame differences
    var_block: f64,
    var_frame: f64,
    blocks: u32,
}

impl BiasFilter {
    /// A filter with initial sigmas, process noise and reference.
    pub fn new(sigma0: f64, sigma1: f64, q: [f64; 2], x_ref: f64) -> Self {
        Self {
            b: Vector2::zeros(),
            p: Matrix2::new(sigma0 * sigma0, 0.0, 0.0, sigma1 * sigma1),
            q,
            x_ref,
            sum_d: 0.0,
            sum_x: 0.0,
            n: 0,
            block_t_s: 0.0,
            var_block: sigma0 * sigma0,
            var_frame: sigma0 * sigma0,
            blocks: 0,
        }
    }

    /// Adds one frame's model value `x` and difference `d = kinematic - model`; every
    /// `block_s` the block mean updates the filter. `corr_s` is the correlation time of the
    /// difference (the gusts'), `tau_s` the memory of the scatter estimates.
    pub fn add(&mut self, dt_s: f64, x: f64, d: f64, block: &BlockNoise) {
        let (block_s, corr_s, tau_s) = (block.block_s, block.gust_corr_s, block.scatter_tau_s);
        let a = (dt_s / tau_s).clamp(0.0, 1.0);
        let pred = self.b[0] + self.b[1] * (x - self.x_ref);
        self.var_frame += a * ((d - pred).powi(2) - self.var_frame);
        self.sum_d += d;
        self.sum_x += x;
        self.n += 1;
        self.block_t_s += dt_s;
        if self.block_t_s < block_s {
            return;
        }
        let n = f64::from(self.n);
        let (z, xm) = (self.sum_d / n, self.sum_x / n);
        let t = self.block_t_s;
        (self.sum_d, self.sum_x, self.n, self.block_t_s) = (0.0, 0.0, 0, 0.0);
        self.p[(0, 0)] += self.q[0] * t;
        self.p[(1, 1)] += self.q[1] * t;
        let h = Vector2::new(1.0, xm - self.x_ref);
        let y = z - h.dot(&self.b);
        // measured scatter of block means (robust start: the prior's), inflated by the
        // number of blocks within one correlation time
        let ab = (t / tau_s).clamp(0.0, 1.0);
        self.var_block += ab * (y.powi(2).min(25.0 * self.var_block) - self.var_block);
        self.blocks += 1;
        // the attitude error is part of the measured scatter but correlated for longer
        let var_att = block.attitude_var.min(self.var_block);
        let var_gust = (self.var_block - var_att).max(1e-10);
        let r =
            var_gust * (1.0 + 2.0 * corr_s / t) + var_att * (1.0 + 2.0 * block.attitude_corr_s / t);
        let ph = self.p * h;
        let s = h.dot(&ph) + r;
        if y * y > 25.0 * s {
            return;
        }
        let k = ph / s;
        self.b += k * y;
        self.p -= k * ph.transpose();
        self.p = (self.p + self.p.transpose()) * 0.5;
    }

    /// The correction at model value `x` and its sigma.
    pub fn correction(&self, x: f64) -> Uncertain {
        let h = Vector2::new(1.0, x - self.x_ref);
        Uncertain {
            value: h.dot(&self.b),
            sigma: h.dot(&(self.p * h)).max(0.0).sqrt(),
        }
    }

    /// Whether at least one block was learnt.
    pub fn learnt(&self) -> bool {
        self.blocks > 0
    }

    /// Per-frame RMS of kinematic - corrected model: the kinematic angle's scatter.
    pub fn frame_scatter(&self) -> f64 {
        self.var_frame.max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// Differences kinematic - model = a constant offset plus gust-like noise correlated over
    /// `corr_s` (first-order Gauss-Markov), at 50 Hz.
    fn run(offset: f64, sigma: f64, corr_s: f64, seed: u64, seconds: f64) -> BiasFilter {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n01 = Normal::new(0.0, 1.0).unwrap();
        let dt = 0.02;
        let phi = (-dt / corr_s).exp();
        let mut g = 0.0;
        let mut f = BiasFilter::new(2f64.to_radians(), 0.0, [0.0, 0.0], 0.05);
        let noise = BlockNoise {
            block_s: 1.0,
            gust_corr_s: corr_s,
            attitude_var: 0.0,
            attitude_corr_s: 60.0,
            scatter_tau_s: 60.0,
        };
        for _ in 0..(seconds / dt) as usize {
            g = phi * g + (1.0 - phi * phi).sqrt() * sigma * n01.sample(&mut rng);
            f.add(dt, 0.05, offset + g, &noise);
        }
        f
    }

    #[test]
    fn bias_filter_learns_an_offset_and_its_sigma_is_honest_in_correlated_noise() {
        let (offset, sigma, corr) = (1f64.to_radians(), 3f64.to_radians(), 8.0);
        let mut inside = 0;
        for seed in 0..20 {
            let f = run(offset, sigma, corr, seed, 600.0);
            let c = f.correction(0.05);
            // 600 s of noise correlated over 8 s: about 37 independent samples of 3 deg
            assert!(
                c.sigma < 0.8f64.to_radians(),
                "sigma {}",
                c.sigma.to_degrees()
            );
            assert!(
                c.sigma > 0.2f64.to_radians(),
                "sigma {}",
                c.sigma.to_degrees()
            );
            inside += usize::from((c.value - offset).abs() <= 2.0 * c.sigma);
        }
        // the sigma must account for the correlation: counted as independent, the 600 1-s
        // means would claim about a quarter of it
        assert!(inside >= 16, "{inside} of 20 within 2 sigma");
    }

    #[test]
    fn bias_filter_without_data_keeps_its_prior() {
        let f = BiasFilter::new(2f64.to_radians(), 0.0, [0.0, 0.0], 0.05);
        let c = f.correction(0.1);
        assert_eq!(c.value, 0.0);
        assert!((c.sigma - 2f64.to_radians()).abs() < 1e-12);
    }
}
