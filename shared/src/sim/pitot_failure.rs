//! The spec's pitot failures (`shared/spec/effects.md`, section "Sensor failures"): what
//! each does to the pitot reading from its onset on, and the pitot's true state for the
//! truth column `true_pitot_state`.
//!
//! | failure | the reading from the onset on |
//! |---|---|
//! | `pitot_stuck` | the last reading before the onset, held (noise stops too) |
//! | `pitot_blockage` | from the pressure trapped at the onset: `q_onset + p_static,onset - p_static`, plus bias and noise |
//! | `pitot_icing_per_min` | the measured differential pressure (bias and noise included) times `max(0, 1 - VALUE * minutes since onset)` |
//! | `pitot_water` | dynamic pressure 10 % low, and spikes of +-50 % of the reading, Poisson at VALUE per second (an arrival during a spike starts a new one), 0.2-1 s long |
//! | `pitot_disconnect` | no dynamic pressure: bias and noise only |
//!
//! A healthy pitot reads exactly as [`pitot_reading`] says, so a flight without failures
//! is the same bit for bit as before failures existed; the spikes draw from their own
//! random stream, only while water is in the line.

use super::effects::{Effects, PITOT_FAILURE_IDS};
use super::sensors::pitot_reading;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The pitot's true state: healthy, or the failure in force (the first of the table's
/// order when several are).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum PitotState {
    /// No failure.
    #[default]
    Healthy = 0,
    /// `pitot_stuck`.
    Stuck = 1,
    /// `pitot_blockage`.
    Blockage = 2,
    /// `pitot_icing_per_min`.
    Icing = 3,
    /// `pitot_water`.
    Water = 4,
    /// `pitot_disconnect`.
    Disconnect = 5,
}

impl PitotState {
    /// Every state; a state's position is its code in `true_pitot_state` (the failure's
    /// position in the spec's table, 1-based; 0 healthy).
    pub const ALL: [PitotState; 6] = [
        PitotState::Healthy,
        PitotState::Stuck,
        PitotState::Blockage,
        PitotState::Icing,
        PitotState::Water,
        PitotState::Disconnect,
    ];

    /// The code of the truth column (its discriminant, equal to its position in
    /// [`PitotState::ALL`]).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The state of a code (`None` for an unknown code).
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// `healthy`, or the failure's catalog ID.
    pub fn name(self) -> &'static str {
        match self.code() {
            0 => "healthy",
            k => PITOT_FAILURE_IDS[k as usize - 1],
        }
    }

    /// The state the effects in force put the pitot in.
    pub fn of(effects: &Effects) -> Self {
        let first = effects.pitot_failures.iter().position(|v| *v != 0.0);
        first.map_or(PitotState::Healthy, |k| Self::ALL[k + 1])
    }
}

/// What the pitot senses at one sample, before any failure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PitotSample {
    /// Time, s.
    pub t_s: f64,
    /// True relative speed along body x, m/s.
    pub u_r_mps: f64,
    /// Air density, kg/m^3.
    pub rho_kgm3: f64,
    /// True static pressure, Pa.
    pub static_pa: f64,
    /// `pitot_scale` in force.
    pub scale: f64,
    /// `pitot_bias_pa` in force.
    pub bias_pa: f64,
    /// Differential-pressure noise of this sample, Pa.
    pub dp_noise_pa: f64,
    /// White noise on the airspeed itself, m/s.
    pub extra_mps: f64,
}

/// The failures' memory: what each needs from its onset.
#[derive(Debug, Clone)]
pub struct PitotFailures {
    rng: ChaCha8Rng,
    last_reading: Option<f64>,
    last_t_s: Option<f64>,
    stuck_at: Option<f64>,
    /// Dynamic and static pressure at the blockage's onset, Pa.
    blocked: Option<(f64, f64)>,
    icing_since_s: Option<f64>,
    /// End time and sign of the water spike in progress.
    spike: Option<(f64, f64)>,
}

impl PitotFailures {
    /// No failure yet; `rng` is the spikes' own stream.
    pub fn new(rng: ChaCha8Rng) -> Self {
        Self {
            rng,
            last_reading: None,
            last_t_s: None,
            stuck_at: None,
            blocked: None,
            icing_since_s: None,
            spike: None,
        }
    }

    /// The reading of one sample under the effects in force.
    pub fn reading(&mut self, effects: &Effects, s: &PitotSample) -> f64 {
        let f = effects.pitot_failures;
        let on = |k: usize| f[k] != 0.0;
        let q = 0.5 * s.rho_kgm3 * s.u_r_mps * s.u_r_mps;
        self.blocked = on(1).then(|| self.blocked.unwrap_or((q, s.static_pa)));
        self.icing_since_s = on(2).then(|| self.icing_since_s.unwrap_or(s.t_s));
        let mut reading = if f.iter().all(|v| *v == 0.0) {
            pitot_reading(s.u_r_mps, s.rho_kgm3, s.scale, s.bias_pa, s.dp_noise_pa)
        } else {
            let q = self.failed_dynamic_pressure(q, &f, s);
            let mut dp = q + s.bias_pa + s.dp_noise_pa;
            if let Some(t0) = self.icing_since_s {
                dp *= (1.0 - f[2] * (s.t_s - t0) / 60.0).max(0.0);
            }
            s.scale * (2.0 * dp / s.rho_kgm3).max(0.0).sqrt()
        } + s.extra_mps;
        if on(3) {
            reading *= 1.0 + self.water_spike(s.t_s, f[3]);
        } else {
            self.spike = None;
        }
        // stuck last: it holds whatever the pitot read before its onset
        if on(0) {
            reading = *self
                .stuck_at
                .get_or_insert(self.last_reading.unwrap_or(reading));
        } else {
            self.stuck_at = None;
        }
        self.last_reading = Some(reading);
        self.last_t_s = Some(s.t_s);
        reading
    }

    /// The dynamic pressure the port sees under blockage, water and disconnection.
    fn failed_dynamic_pressure(&self, q: f64, f: &[f64; 5], s: &PitotSample) -> f64 {
        let mut q = match self.blocked {
            Some((q0, p0)) => q0 + (p0 - s.static_pa),
            None => q,
        };
        if f[3] != 0.0 {
            q *= 0.9;
        }
        if f[4] != 0.0 {
            q = 0.0;
        }
        q
    }

    /// The relative change of the reading by water at time `t_s`: +-0.5 during a spike.
    /// Spikes arrive as a Poisson process of `rate_per_s` (one draw per sample, over the time
    /// since the last one); an arrival during a spike starts a new one.
    fn water_spike(&mut self, t_s: f64, rate_per_s: f64) -> f64 {
        let dt = self.last_t_s.map_or(0.0, |t| (t_s - t).max(0.0));
        let p_arrival = 1.0 - (-rate_per_s * dt).exp();
        if self.rng.random::<f64>() < p_arrival {
            let duration_s = self.rng.random_range(0.2..=1.0);
            let sign = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            self.spike = Some((t_s + duration_s, sign));
        }
        match self.spike {
            Some((until, sign)) if t_s < until => 0.5 * sign,
            _ => {
                self.spike = None;
                0.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::effects::EffectSchedule;
    use crate::sim::effects::EffectSetting;
    use rand::SeedableRng;

    fn sample(t_s: f64, u: f64, static_pa: f64, noise: f64) -> PitotSample {
        PitotSample {
            t_s,
            u_r_mps: u,
            rho_kgm3: 1.2,
            static_pa,
            scale: 1.0,
            bias_pa: 0.0,
            dp_noise_pa: noise,
            extra_mps: 0.0,
        }
    }

    /// Readings at 50 Hz for 120 s with the failure `setting` from t = 60 s, with noise,
    /// airspeed 20 m/s, and a climb of 2 m/s from 60 s on.
    fn fly(setting: &str) -> Vec<(f64, f64, PitotState)> {
        let sched = EffectSchedule::new(vec![EffectSetting::parse(setting).unwrap()]).unwrap();
        let mut f = PitotFailures::new(rand_chacha::ChaCha8Rng::seed_from_u64(3));
        (0..6000)
            .map(|k| {
                let t = k as f64 * 0.02;
                let alt = 100.0 + 2.0 * (t - 60.0).max(0.0);
                let static_pa = 101_325.0 - 1.2 * 9.81 * alt;
                let noise = if k % 2 == 0 { 2.0 } else { -2.0 };
                let e = sched.at(t);
                (
                    t,
                    f.reading(&e, &sample(t, 20.0, static_pa, noise)),
                    PitotState::of(&e),
                )
            })
            .collect()
    }

    fn at(r: &[(f64, f64, PitotState)], t_s: f64) -> (f64, PitotState) {
        let k = (t_s / 0.02).round() as usize;
        (r[k].1, r[k].2)
    }

    #[test]
    fn a_healthy_pitot_reads_as_before_failures_existed() {
        let mut f = PitotFailures::new(rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let s = sample(1.0, 18.3, 100_000.0, 1.7);
        let want = pitot_reading(18.3, 1.2, 1.0, 0.0, 1.7);
        assert_eq!(f.reading(&Effects::default(), &s), want);
    }

    #[test]
    fn each_failure_changes_the_reading_from_its_onset_as_the_spec_says() {
        let healthy = pitot_reading(20.0, 1.2, 1.0, 0.0, 2.0);
        for id in PITOT_FAILURE_IDS {
            let r = fly(&format!("{id}=1@60"));
            let (before, state) = at(&r, 59.0);
            assert_eq!((before, state), (healthy, PitotState::Healthy), "{id}");
            assert_eq!(at(&r, 61.0).1.name(), id);
        }
        // stuck: the last reading before the onset, noise gone
        let r = fly("pitot_stuck=1@60");
        let last = at(&r, 59.98).0;
        assert!(r[3000..].iter().all(|x| x.1 == last));
        // blockage: climbing 40 m lowers the static pressure by rho g 40 = 471 Pa: the
        // trapped pressure reads that much more dynamic pressure (q = 240 Pa at 20 m/s)
        let r = fly("pitot_blockage=1@60");
        let q_after_climb = 0.5 * 1.2 * at(&r, 80.0).0.powi(2);
        assert!((q_after_climb - (240.0 + 1.2 * 9.81 * 40.0)).abs() < 3.0);
        // icing at 0.5 per minute: half the differential pressure after one minute
        let r = fly("pitot_icing_per_min=0.5@60");
        let q_half = 0.5 * 1.2 * at(&r, 119.98).0.powi(2);
        assert!((q_half - 120.0).abs() < 3.0, "{q_half}");
        let r = fly("pitot_icing_per_min=2@60");
        assert!(
            r[4500..].iter().all(|x| x.1 == 0.0),
            "gone after 30 s at 2 per minute"
        );
        // disconnected: the noise alone
        let r = fly("pitot_disconnect=1@60");
        assert!(r[3000..].iter().all(|x| x.1 < 2.0));
    }

    #[test]
    fn water_spikes_at_the_given_rate_and_reads_low_between_them() {
        let rate: f64 = 0.5;
        let r = fly(&format!("pitot_water={rate}@0"));
        let low = (0.9f64 * 240.0 / 0.6).sqrt(); // 10 % of the dynamic pressure lost
        let spike = |x: &(f64, f64, PitotState)| (x.1 / low - 1.0).abs() > 0.3;
        // a sample is in a spike when the last arrival (exponential age a) is younger than
        // its duration d ~ U(0.2, 1): P = 1 - E[exp(-rate d)]
        let e = ((-0.2 * rate).exp() - (-rate).exp()) / (0.8 * rate);
        let want = 1.0 - e;
        let got = r.iter().filter(|x| spike(x)).count() as f64 / r.len() as f64;
        assert!(
            (got - want).abs() < 0.08,
            "{got} of the time in spikes for {want}"
        );
        let quiet: Vec<f64> = r.iter().filter(|x| !spike(x)).map(|x| x.1).collect();
        let mean = quiet.iter().sum::<f64>() / quiet.len() as f64;
        assert!((mean - low).abs() < 0.05, "{mean} for {low}");
        assert_eq!(PitotState::from_code(4), Some(PitotState::Water));
        for s in PitotState::ALL {
            assert_eq!(PitotState::from_code(s.code()), Some(s));
        }
        assert_eq!(PitotState::from_code(6), None);
    }
}
