//! The blockage check: a pitot whose total-pressure port and drain are blocked keeps the
//! pressure trapped at the blockage, so its differential pressure follows the static
//! pressure, not the airspeed: `p^2 / 2 - g h` stays constant (kinetic energy per unit
//! mass read by the pitot minus the potential energy). A healthy pitot does the opposite or
//! nothing: a climb at constant thrust trades airspeed for height (`d(v^2/2) = -g dh`), an
//! autopilot holding airspeed keeps `v` while `h` moves. So over a window of 1-s means,
//! the reading's `p^2/2` against `g h` with a slope near +1, a correlation near 1 and
//! enough height change to see it is a blockage, caught in level flight too (an altitude
//! hold wanders by a metre). A deceleration made with a descent can look the same, so the
//! innovation against the wind triangle (with the monitor's reference wind) must grow with
//! the height too: the check needs a reference.

use crate::estimators::GRAVITY_MPS2 as G_MPS2;
use std::collections::VecDeque;

/// Thresholds.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockageConfig {
    /// Window of 1-s means, s.
    pub window_s: usize,
    /// Smallest standard deviation of the height over the window, m.
    pub min_height_std_m: f64,
    /// Smallest correlation of `p^2/2` with `g h`.
    pub min_correlation: f64,
    /// The slope's accepted range (1 for a blockage).
    pub slope_range: (f64, f64),
    /// The innovation against `g h`: smallest slope (1 for a blockage at constant
    /// airspeed, 2 where the aircraft trades airspeed for height) ...
    pub min_innovation_slope: f64,
    /// ... and correlation.
    pub min_innovation_correlation: f64,
}

impl Default for BlockageConfig {
    fn default() -> Self {
        Self {
            window_s: 30,
            min_height_std_m: 0.3,
            min_correlation: 0.95,
            slope_range: (0.7, 1.3),
            min_innovation_slope: 0.5,
            min_innovation_correlation: 0.8,
        }
    }
}

/// One second's means.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Bin {
    t0_s: f64,
    n: f64,
    /// Sums of `p^2/2`, `g h` and, where known, `expected^2/2`.
    kinetic: f64,
    potential: f64,
    expected: f64,
    n_expected: f64,
}

/// The check's memory: the current second and the window's means.
#[derive(Debug, Clone, Default)]
pub(super) struct BlockageCheck {
    cfg: BlockageConfig,
    open: Option<Bin>,
    bins: VecDeque<Bin>,
}

impl BlockageCheck {
    pub fn new(cfg: BlockageConfig) -> Self {
        Self {
            cfg,
            open: None,
            bins: VecDeque::new(),
        }
    }

    /// Forgets the window (a gap in the readings, the ground).
    pub fn clear(&mut self) {
        self.open = None;
        self.bins.clear();
    }

    /// Adds a reading `p_mps` at height `h_m`, with the wind triangle's airspeed where
    /// known. Returns when the blocked-looking window began, once it is one.
    pub fn add(
        &mut self,
        t_s: f64,
        p_mps: f64,
        h_m: f64,
        expected_mps: Option<f64>,
    ) -> Option<f64> {
        let verdict = match self.open {
            Some(done) if t_s - done.t0_s >= 1.0 => {
                self.open = None;
                self.bins.push_back(done);
                while self.bins.len() > self.cfg.window_s {
                    self.bins.pop_front();
                }
                self.judge()
            }
            _ => None,
        };
        self.add_to_open(t_s, p_mps, h_m, expected_mps);
        verdict
    }

    fn add_to_open(&mut self, t_s: f64, p_mps: f64, h_m: f64, expected_mps: Option<f64>) {
        let bin = self.open.get_or_insert(Bin {
            t0_s: t_s,
            ..Bin::default()
        });
        bin.n += 1.0;
        bin.kinetic += 0.5 * p_mps * p_mps;
        bin.potential += G_MPS2 * h_m;
        if let Some(e) = expected_mps {
            bin.expected += 0.5 * e * e;
            bin.n_expected += 1.0;
        }
    }

    /// The window's verdict: its start if it looks blocked.
    fn judge(&self) -> Option<f64> {
        if self.bins.len() < self.cfg.window_s {
            return None;
        }
        let k: Vec<f64> = self.bins.iter().map(|b| b.kinetic / b.n).collect();
        let u: Vec<f64> = self.bins.iter().map(|b| b.potential / b.n).collect();
        let mu = u.iter().sum::<f64>() / u.len() as f64;
        let height_std_m =
            (u.iter().map(|u| (u - mu).powi(2)).sum::<f64>() / u.len() as f64).sqrt() / G_MPS2;
        if height_std_m < self.cfg.min_height_std_m {
            return None;
        }
        let (slope, correlation) = regression(&k, &u)?;
        let (lo, hi) = self.cfg.slope_range;
        let follows_height = correlation >= self.cfg.min_correlation && (lo..=hi).contains(&slope);
        (follows_height && self.innovation_follows_height(&u, &k)?).then(|| self.bins[0].t0_s)
    }

    /// The innovation (the reading's `p^2/2` minus the wind triangle's) grows with the
    /// height: slope and correlation against `g h` (`None` where a bin lacks the wind
    /// triangle). A healthy pitot's innovation does not follow the height, whatever the
    /// manoeuvre: a deceleration made with a descent moves the wind triangle too.
    fn innovation_follows_height(&self, u: &[f64], k: &[f64]) -> Option<bool> {
        let d: Vec<f64> = self
            .bins
            .iter()
            .zip(k)
            .map(|(b, k)| (b.n_expected > 0.0).then(|| k - b.expected / b.n_expected))
            .collect::<Option<_>>()?;
        let (slope, correlation) = regression(&d, u)?;
        Some(
            slope >= self.cfg.min_innovation_slope
                && correlation >= self.cfg.min_innovation_correlation,
        )
    }
}

/// Slope and correlation of `y` on `x` (`None` where `x` or `y` has no spread).
fn regression(y: &[f64], x: &[f64]) -> Option<(f64, f64)> {
    let n = y.len() as f64;
    let (my, mx) = (y.iter().sum::<f64>() / n, x.iter().sum::<f64>() / n);
    let (mut syy, mut sxx, mut sxy) = (0.0, 0.0, 0.0);
    for (y, x) in y.iter().zip(x) {
        syy += (y - my).powi(2);
        sxx += (x - mx).powi(2);
        sxy += (y - my) * (x - mx);
    }
    (sxx > 0.0 && syy > 0.0).then(|| (sxy / sxx, sxy / (sxx * syy).sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 60 s at 50 Hz of height `h(t)`, reading `p(t, h)` and wind-triangle airspeed
    /// `e(t)`; the first time the check fires.
    fn run(
        h: impl Fn(f64) -> f64,
        p: impl Fn(f64, f64) -> f64,
        e: impl Fn(f64) -> f64,
    ) -> Option<f64> {
        let mut c = BlockageCheck::new(BlockageConfig::default());
        (0..3000).find_map(|k| {
            let t = f64::from(k) * 0.02;
            let noise = 0.05 * (f64::from(k) * 1.7).sin();
            c.add(t, p(t, h(t)) + noise, h(t), Some(e(t)))
        })
    }

    /// An altitude hold wandering by a metre, period 20 s.
    fn wander(t: f64) -> f64 {
        100.0 + (t * std::f64::consts::TAU / 20.0).sin()
    }

    #[test]
    fn a_reading_that_follows_the_height_is_a_blockage() {
        // trapped at 20 m/s at 100 m: p^2/2 = 200 + g (h - 100); the airspeed stays 20
        let blocked = |_: f64, h: f64| (400.0 + 2.0 * G_MPS2 * (h - 100.0)).sqrt();
        let t = run(wander, blocked, |_| 20.0).expect("caught");
        assert!(
            (0.0..2.0).contains(&t),
            "the window began at {t}: the first full one"
        );
        // healthy: the reading is the airspeed, whatever the height does
        assert_eq!(run(wander, |_, _| 20.0, |_| 20.0), None);
        // healthy, trading airspeed for height (a climb at constant thrust)
        let traded = |_: f64, h: f64| (400.0 - 2.0 * G_MPS2 * (h - 100.0)).sqrt();
        assert_eq!(run(wander, traded, |t| traded(t, wander(t))), None);
        // healthy, slowing down in a descent so that p^2/2 - g h stays put: the wind
        // triangle slows down too
        let descent = |t: f64| 100.0 - 0.1 * t;
        let slowing = |_: f64, h: f64| (400.0 + 2.0 * G_MPS2 * (h - 100.0)).sqrt();
        assert_eq!(run(descent, slowing, |t| slowing(t, descent(t))), None);
        // level (the height within 0.1 m): a blocked pitot reads right, nothing to see
        assert_eq!(
            run(|t| 100.0 + 0.1 * (t / 3.0).sin(), blocked, |_| 20.0),
            None
        );
    }
}
