//! The monitor's memory of the wind: snapshots of its wind estimator while the pitot is
//! trusted, their means over windows (the reference, the shadow reference, the wind a
//! sudden failure left), and the exponentially weighted statistics of the innovation.

use crate::estimators::{Estimate, Health};
use nalgebra::Vector3;
use std::collections::VecDeque;

/// A wind and scale: one snapshot, or the mean of several.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Snapshot {
    /// Time (of a mean: its newest snapshot's), s.
    pub t_s: f64,
    pub wind_ne_mps: [f64; 2],
    pub wind_var: f64,
    pub gamma: f64,
    /// Variance of gamma (relative): in straight flight the scale and the wind along the
    /// track are one unknown, and the synthetic airspeed carries it.
    pub gamma_var: f64,
    /// Heading as a unit vector (its mean's length tells how straight the window was).
    pub heading: [f64; 2],
}

impl Snapshot {
    /// The air velocity `v - w` (NED, m/s) of a ground velocity `v` in this wind (no
    /// vertical wind): the wind triangle.
    pub fn air_velocity(&self, v: Vector3<f64>) -> Vector3<f64> {
        v - Vector3::new(self.wind_ne_mps[0], self.wind_ne_mps[1], 0.0)
    }

    fn of(t_s: f64, w: &Estimate, yaw_rad: f64) -> Self {
        let [n, e, _] = w.wind_steady_ned_mps;
        Self {
            t_s,
            wind_ne_mps: [n.value, e.value],
            wind_var: 0.5 * (n.sigma.powi(2) + e.sigma.powi(2)),
            gamma: w.coefficients.gamma.map_or(1.0, |g| g.value),
            gamma_var: w
                .coefficients
                .gamma
                .map_or(0.01, |g| (g.sigma / g.value.max(0.1)).powi(2)),
            heading: [yaw_rad.cos(), yaw_rad.sin()],
        }
    }

    /// The mean of snapshots (time: the newest), `None` of none.
    fn mean<'a>(snapshots: impl Iterator<Item = &'a Snapshot>) -> Option<Snapshot> {
        let mut n = 0.0;
        let mut m = Snapshot {
            t_s: f64::NEG_INFINITY,
            wind_ne_mps: [0.0; 2],
            wind_var: 0.0,
            gamma: 0.0,
            gamma_var: 0.0,
            heading: [0.0; 2],
        };
        for s in snapshots {
            n += 1.0;
            m.t_s = m.t_s.max(s.t_s);
            m.wind_ne_mps[0] += s.wind_ne_mps[0];
            m.wind_ne_mps[1] += s.wind_ne_mps[1];
            m.wind_var += s.wind_var;
            m.gamma += s.gamma;
            m.gamma_var += s.gamma_var;
            m.heading[0] += s.heading[0];
            m.heading[1] += s.heading[1];
        }
        (n > 0.0).then(|| Snapshot {
            t_s: m.t_s,
            wind_ne_mps: m.wind_ne_mps.map(|w| w / n),
            wind_var: m.wind_var / n,
            gamma: m.gamma / n,
            gamma_var: m.gamma_var / n,
            heading: m.heading.map(|h| h / n),
        })
    }
}

/// Snapshots every `period_s` of a converged wind estimate, oldest first; bounded by
/// [`Snapshots::forget_before`] (the caller's longest window).
#[derive(Debug, Clone)]
pub(super) struct Snapshots {
    period_s: f64,
    all: VecDeque<Snapshot>,
}

impl Snapshots {
    pub fn new(period_s: f64) -> Self {
        Self {
            period_s,
            all: VecDeque::new(),
        }
    }

    /// Records the estimate if it has converged and a period has passed.
    pub fn record(&mut self, t_s: f64, w: &Estimate, yaw_rad: f64) {
        let wind_ok = matches!(w.health, Health::Converged | Health::LowExcitation);
        let due = self.all.back().is_none_or(|s| t_s - s.t_s >= self.period_s);
        if wind_ok && due {
            self.all.push_back(Snapshot::of(t_s, w, yaw_rad));
        }
    }

    /// Drops the snapshots older than `t_s`.
    pub fn forget_before(&mut self, t_s: f64) {
        while self.all.front().is_some_and(|s| s.t_s < t_s) {
            self.all.pop_front();
        }
    }

    /// The mean of the snapshots taken in `from_s..=to_s`.
    pub fn mean(&self, from_s: f64, to_s: f64) -> Option<Snapshot> {
        Snapshot::mean(self.all.iter().filter(|s| (from_s..=to_s).contains(&s.t_s)))
    }

    /// Whether the snapshots reach back to `t_s` (within two periods): a window from there
    /// is whole.
    pub fn reach_back_to(&self, t_s: f64) -> bool {
        self.all
            .front()
            .is_some_and(|s| s.t_s <= t_s + 2.0 * self.period_s)
    }

    /// The newest snapshot.
    pub fn last(&self) -> Option<Snapshot> {
        self.all.back().copied()
    }
}

/// An exponentially weighted mean and variance with memory `tau_s`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Ewma {
    pub mean: f64,
    pub var: f64,
    pub weight_s: f64,
}

impl Ewma {
    /// Adds `x` over `dt`; its deviation is clipped to `clip` (winsorised: a step or an
    /// outlier moves the statistics by a bounded amount).
    pub fn add(&mut self, x: f64, dt: f64, tau_s: f64, clip: f64) {
        if self.weight_s == 0.0 {
            self.mean = x;
        }
        self.weight_s += dt;
        let a = (dt / self.weight_s.min(tau_s)).min(1.0);
        let d = (x - self.mean).clamp(-clip, clip);
        self.mean += a * d;
        self.var = (1.0 - a) * (self.var + a * d * d);
    }

    pub fn sigma(&self) -> f64 {
        self.var.sqrt()
    }
}
