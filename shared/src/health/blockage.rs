//! The blockage check: a pitot whose total-pressure port and drain are blocked keeps the
//! pressure trapped at the blockage, so its differential pressure follows the static
//! pressure, not the airspeed: `p^2 / 2 - g h` stays constant (kinetic energy per unit
//! mass read by the pitot minus the potential energy). A healthy pitot does the opposite or
//! nothing: a climb at constant thrust trades airspeed for height (`d(v^2/2) = -g dh`), an
//! autopilot holding airspeed keeps `v` while `h` moves. Two tests over a window of 1-s
//! means, either of which is a blockage:
//!
//! - **height**: the reading's `p^2/2` against `g h` with a slope near +1, a correlation
//!   near 1 and enough height change to see it (an altitude hold wandering by a metre);
//!   a deceleration made with a descent can look the same, so the innovation against the
//!   wind triangle (with the monitor's reference wind) must grow with the height too.
//! - **climb**: the change of `p^2/2` from one second to the next against `g` times the
//!   GNSS climb rate, slope near +1 (of the reading as it comes or as scaled by the learnt
//!   scale: whether a scale error applies to a trapped pressure depends on where it comes
//!   from, the sensor or the flow at the ports) and correlation 0.9, while the wind triangle's `e^2/2`
//!   does not follow the climb (correlation below 0.5; it does where a healthy pitot climbs
//!   while speeding up). This one sees level flight in turbulence, where the height wanders
//!   by tenths of a metre, below the height sensor's noise, but the climb rate by tenths of
//!   a metre per second, well above the GNSS velocity's noise (borup2016's Dryden
//!   turbulence: correlation 0.93-0.97 from 30 s after the blockage, at most 0.88 on clean
//!   flights, where the triangle followed the climb too).
//!
//! Both need the reference (the wind triangle); the climb test needs GNSS velocity in
//! every second of the window.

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
    /// The climb test: smallest standard deviation of the climb rate over the window, m/s.
    pub min_climb_std_mps: f64,
    /// ... smallest correlation of the change of `p^2/2` with `g` times the climb rate
    /// (its slope in `slope_range`) ...
    pub min_climb_correlation: f64,
    /// ... and largest correlation of the wind triangle's change with it.
    pub max_triangle_climb_correlation: f64,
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
            min_climb_std_mps: 0.15,
            min_climb_correlation: 0.9,
            max_triangle_climb_correlation: 0.5,
        }
    }
}

/// One second's means.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Bin {
    t0_s: f64,
    n: f64,
    /// Sums of `p^2/2`, `g h` and, where known, `expected^2/2` and the climb rate.
    kinetic: f64,
    potential: f64,
    expected: f64,
    n_expected: f64,
    climb: f64,
    n_climb: f64,
    /// Sum of the learnt scale's square.
    gamma_sq: f64,
}

impl Bin {
    fn expected(&self) -> Option<f64> {
        (self.n_expected > 0.0).then(|| self.expected / self.n_expected)
    }

    fn climb(&self) -> Option<f64> {
        (self.n_climb > 0.0).then(|| self.climb / self.n_climb)
    }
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

    /// Adds a reading `p_mps` (scaled by the learnt scale `gamma`) at height `h_m`, with
    /// the wind triangle's airspeed and the GNSS climb rate where known. Returns when the
    /// blocked-looking window began, once it is one.
    pub fn add(
        &mut self,
        t_s: f64,
        p_mps: f64,
        gamma: f64,
        h_m: f64,
        gnss: Option<Triangle>,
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
        self.add_to_open(t_s, p_mps, gamma, h_m, gnss);
        verdict
    }

    fn add_to_open(&mut self, t_s: f64, p_mps: f64, gamma: f64, h_m: f64, gnss: Option<Triangle>) {
        let bin = self.open.get_or_insert(Bin {
            t0_s: t_s,
            ..Bin::default()
        });
        bin.n += 1.0;
        bin.kinetic += 0.5 * p_mps * p_mps;
        bin.potential += G_MPS2 * h_m;
        bin.gamma_sq += gamma * gamma;
        let Some(g) = gnss else { return };
        if let Some(e) = g.airspeed_mps {
            bin.expected += 0.5 * e * e;
            bin.n_expected += 1.0;
        }
        bin.climb += g.climb_mps;
        bin.n_climb += 1.0;
    }

    /// The window's verdict: its start if it looks blocked.
    fn judge(&self) -> Option<f64> {
        if self.bins.len() < self.cfg.window_s {
            return None;
        }
        let blocked = self.follows_height() == Some(true) || self.follows_climb() == Some(true);
        blocked.then(|| self.bins[0].t0_s)
    }

    /// The height test (module docs).
    fn follows_height(&self) -> Option<bool> {
        let k: Vec<f64> = self.bins.iter().map(|b| b.kinetic / b.n).collect();
        let u: Vec<f64> = self.bins.iter().map(|b| b.potential / b.n).collect();
        if std_dev(&u) / G_MPS2 < self.cfg.min_height_std_m {
            return Some(false);
        }
        let (slope, correlation) = regression(&k, &u)?;
        let (lo, hi) = self.cfg.slope_range;
        let follows_height = correlation >= self.cfg.min_correlation && (lo..=hi).contains(&slope);
        Some(follows_height && self.innovation_follows_height(&u, &k)?)
    }

    /// The climb test (module docs): `None` where a second lacks the wind triangle or the
    /// climb rate.
    fn follows_climb(&self) -> Option<bool> {
        let rows: Vec<(f64, f64, f64)> = self
            .bins
            .iter()
            .map(|b| Some((b.kinetic / b.n, b.expected()?, b.climb()?)))
            .collect::<Option<_>>()?;
        let steps = rows.windows(2).map(|w| {
            let g_climb = G_MPS2 * 0.5 * (w[0].2 + w[1].2);
            (w[1].0 - w[0].0, w[1].1 - w[0].1, g_climb)
        });
        let (dk, (de, gc)): (Vec<f64>, (Vec<f64>, Vec<f64>)) =
            steps.map(|(k, e, c)| (k, (e, c))).unzip();
        if std_dev(&gc) / G_MPS2 < self.cfg.min_climb_std_mps {
            return Some(false);
        }
        let (slope, correlation) = regression(&dk, &gc)?;
        let gamma_sq =
            self.bins.iter().map(|b| b.gamma_sq / b.n).sum::<f64>() / self.bins.len() as f64;
        let (lo, hi) = self.cfg.slope_range;
        let in_range = |s: f64| (lo..=hi).contains(&s);
        let reading_follows = correlation >= self.cfg.min_climb_correlation
            && (in_range(slope) || in_range(slope / gamma_sq));
        // a triangle that does not move has no correlation with anything
        let triangle = regression(&de, &gc).map_or(0.0, |(_, r)| r);
        Some(reading_follows && triangle <= self.cfg.max_triangle_climb_correlation)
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
            .map(|(b, k)| Some(k - b.expected()?))
            .collect::<Option<_>>()?;
        let (slope, correlation) = regression(&d, u)?;
        Some(
            slope >= self.cfg.min_innovation_slope
                && correlation >= self.cfg.min_innovation_correlation,
        )
    }
}

/// What the GNSS says at a reading: the wind triangle's airspeed (with the reference wind,
/// where there is one) and the climb rate, m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Triangle {
    pub airspeed_mps: Option<f64>,
    pub climb_mps: f64,
}

/// The population standard deviation of `x`.
fn std_dev(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt()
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
        run_sensed(&h, p, e, |_, h| h)
    }

    /// As [`run`], with the height sensor reading `sensed(k, h)` at sample `k`, the GNSS
    /// climb rate the true height's derivative.
    fn run_sensed(
        h: &impl Fn(f64) -> f64,
        p: impl Fn(f64, f64) -> f64,
        e: impl Fn(f64) -> f64,
        sensed: impl Fn(u32, f64) -> f64,
    ) -> Option<f64> {
        run_with(h, p, e, sensed, 1.0, true)
    }

    /// As [`run_sensed`], the reading's learnt scale `gamma`, and the GNSS climb rate zero
    /// unless `climb`.
    fn run_with(
        h: &impl Fn(f64) -> f64,
        p: impl Fn(f64, f64) -> f64,
        e: impl Fn(f64) -> f64,
        sensed: impl Fn(u32, f64) -> f64,
        gamma: f64,
        climb: bool,
    ) -> Option<f64> {
        let mut c = BlockageCheck::new(BlockageConfig::default());
        (0..3000).find_map(|k| {
            let t = f64::from(k) * 0.02;
            let noise = 0.05 * (f64::from(k) * 1.7).sin();
            let climb_mps = if climb {
                (h(t + 0.01) - h(t - 0.01)) / 0.02
            } else {
                0.0
            };
            let gnss = Triangle {
                airspeed_mps: Some(e(t)),
                climb_mps,
            };
            c.add(t, p(t, h(t)) + noise, gamma, sensed(k, h(t)), Some(gnss))
        })
    }

    /// A reproducible white noise in [-1, 1].
    fn white(k: u32) -> f64 {
        2.0 * ((f64::from(k) * 12.9898).sin() * 43_758.545).rem_euclid(1.0) - 1.0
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

    #[test]
    fn a_reading_that_follows_the_climb_rate_in_level_flight_is_a_blockage() {
        // turbulence: the true height wanders by 0.3 m (period 5 s), the height sensor has
        // 1 m of noise on it, so the height test cannot see the wander; the climb rate
        // (0.38 m/s amplitude) can
        let bumpy = |t: f64| 100.0 + 0.3 * (t * std::f64::consts::TAU / 5.0).sin();
        let noisy = |k: u32, h: f64| h + white(k);
        let blocked = |_: f64, h: f64| (400.0 + 2.0 * G_MPS2 * (h - 100.0)).sqrt();
        let t = run_sensed(&bumpy, blocked, |_| 20.0, noisy).expect("caught by the climb");
        assert!((0.0..2.0).contains(&t), "the window began at {t}");
        // the same without the climb rate: nothing
        let seen = run_with(&bumpy, blocked, |_| 20.0, noisy, 1.0, false);
        assert_eq!(seen, None, "the height test alone");
        // a scale learnt (1.2) that the trapped pressure does not carry: still caught
        let scaled = run_with(
            &bumpy,
            |t, h| 1.2 * blocked(t, h),
            |_| 20.0,
            noisy,
            1.2,
            true,
        );
        assert!(
            scaled.is_some(),
            "slope 1.44 of the scaled reading, 1 of the raw one"
        );
        // healthy, speeding up while it climbs (p^2/2 - g h constant, as if blocked): the
        // wind triangle speeds up too
        assert_eq!(
            run_sensed(&bumpy, blocked, |t| blocked(t, bumpy(t)), noisy),
            None
        );
        // healthy in the same air, the airspeed held: nothing
        assert_eq!(run_sensed(&bumpy, |_, _| 20.0, |_| 20.0, noisy), None);
    }
}
