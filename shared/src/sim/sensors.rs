//! Sensor models: IMU (specific force, rates), AHRS attitude, GNSS velocity, pitot, baro,
//! altitude. Rates and noise are configurable; defaults follow Beard & McLain ch. 7
//! (`parameters.md` section 3).
//!
//! Every noise source draws from its own random stream, derived from the flight's seed and
//! the source's name, so switching an effect or a sensor on or off never changes another
//! channel's noise.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Sensor rates and noise. Standard deviations are of white noise per sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// IMU (and log row) rate, Hz.
    pub imu_rate_hz: f64,
    /// Accelerometer noise, m/s^2 (B&M: 0.0025 g).
    pub accel_sigma_mps2: f64,
    /// Constant accelerometer bias, body FRD, m/s^2.
    pub accel_bias_mps2: [f64; 3],
    /// Gyro noise, rad/s (B&M: 0.13 deg/s).
    pub gyro_sigma_radps: f64,
    /// Constant gyro bias, rad/s.
    pub gyro_bias_radps: [f64; 3],
    /// AHRS roll, pitch, yaw noise, rad.
    pub attitude_sigma_rad: [f64; 3],
    /// GNSS velocity rate, Hz.
    pub gnss_rate_hz: f64,
    /// GNSS velocity noise N, E, D, m/s.
    pub gnss_vel_sigma_mps: [f64; 3],
    /// Pitot rate, Hz.
    pub pitot_rate_hz: f64,
    /// Differential-pressure noise, Pa (B&M: 2 Pa).
    pub diff_pressure_sigma_pa: f64,
    /// Extra white noise directly on the pitot airspeed, m/s (seed 000 uses sqrt(0.1)).
    pub pitot_sigma_mps: f64,
    /// Static-pressure noise, Pa (B&M: 10 Pa).
    pub baro_sigma_pa: f64,
    /// Altitude (height above ground) noise, m.
    pub alt_sigma_m: f64,
    /// Pressure at the ground, Pa.
    pub ground_pressure_pa: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            imu_rate_hz: 100.0,
            accel_sigma_mps2: 0.0025 * 9.81,
            accel_bias_mps2: [0.0; 3],
            gyro_sigma_radps: 0.13f64.to_radians(),
            gyro_bias_radps: [0.0; 3],
            attitude_sigma_rad: [
                0.1f64.to_radians(),
                0.1f64.to_radians(),
                0.3f64.to_radians(),
            ],
            gnss_rate_hz: 5.0,
            gnss_vel_sigma_mps: [0.05, 0.05, 0.1],
            pitot_rate_hz: 50.0,
            diff_pressure_sigma_pa: 2.0,
            pitot_sigma_mps: 0.0,
            baro_sigma_pa: 10.0,
            alt_sigma_m: 0.2,
            ground_pressure_pa: 101_325.0,
        }
    }
}

impl SensorConfig {
    /// Checks rates and noise levels (the message becomes a scenario's error).
    pub(crate) fn validate(&self) -> Result<(), String> {
        for (k, v) in [
            ("imu_rate_hz", self.imu_rate_hz),
            ("gnss_rate_hz", self.gnss_rate_hz),
            ("pitot_rate_hz", self.pitot_rate_hz),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 10_000.0) {
                return Err(format!("sensors.{k} must be in (0, 10000] Hz, got {v}"));
            }
        }
        let sigmas = [
            self.accel_sigma_mps2,
            self.gyro_sigma_radps,
            self.diff_pressure_sigma_pa,
            self.pitot_sigma_mps,
            self.baro_sigma_pa,
            self.alt_sigma_m,
        ]
        .into_iter()
        .chain(self.attitude_sigma_rad)
        .chain(self.gnss_vel_sigma_mps);
        for s in sigmas {
            if !(s.is_finite() && s >= 0.0) {
                return Err(format!("sensor noise levels must be >= 0, got {s}"));
            }
        }
        Ok(())
    }
}

/// Names of the independent noise streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum Stream {
    Accel,
    Gyro,
    Attitude,
    Gnss,
    Pitot,
    Baro,
    Altitude,
    Turbulence,
    /// The pitot failures' random events (water spikes).
    PitotFailure,
}

/// An independent generator for one stream of one flight.
pub fn stream_rng(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64 + 1);
    rng
}

/// One standard normal draw scaled by `sigma` (drawn even when sigma is 0, so the stream
/// stays aligned).
pub fn noise(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let z: f64 = StandardNormal.sample(rng);
    sigma * z
}

/// The pitot reading for a true body-x relative speed, with the `pitot_scale` and
/// `pitot_bias_pa` effects and differential-pressure noise:
/// `k * sqrt(max(0, 2 dp / rho))` with `dp = rho u_r^2 / 2 + bias + noise` (the catalog's
/// `sqrt(max(0, u_r^2 + 2 bias / rho))`, a negative offset lowering the reading).
pub fn pitot_reading(u_r_mps: f64, rho: f64, scale: f64, bias_pa: f64, dp_noise_pa: f64) -> f64 {
    let dp = 0.5 * rho * u_r_mps * u_r_mps + bias_pa + dp_noise_pa;
    scale * (2.0 * dp / rho).max(0.0).sqrt()
}

/// The body-x relative speed a noise-free [`pitot_reading`] with this scale and offset
/// came from: `sqrt(max(0, (reading / k)^2 - 2 bias / rho))` (zero where the offset is
/// larger than the reading's dynamic pressure).
pub fn pitot_airspeed(reading_mps: f64, rho: f64, scale: f64, bias_pa: f64) -> f64 {
    ((reading_mps / scale).powi(2) - 2.0 * bias_pa / rho)
        .max(0.0)
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pitot_without_noise_or_effect_is_exact() {
        assert!((pitot_reading(20.0, 1.2, 1.0, 0.0, 0.0) - 20.0).abs() < 1e-12);
        assert!((pitot_reading(20.0, 1.2, 0.9, 0.0, 0.0) - 18.0).abs() < 1e-12);
    }

    #[test]
    fn pitot_airspeed_inverts_the_reading() {
        for (u, k, b) in [
            (20.0, 1.0, 0.0),
            (20.0, 0.92, 0.0),
            (14.0, 1.06, 30.0),
            (9.0, 1.1, -25.0),
        ] {
            let reading = pitot_reading(u, 1.2, k, b, 0.0);
            assert!(
                (pitot_airspeed(reading, 1.2, k, b) - u).abs() < 1e-12,
                "{u} {k} {b}"
            );
        }
        // an offset larger than the reading's dynamic pressure: zero, not NaN
        assert_eq!(pitot_airspeed(1.0, 1.2, 1.0, 30.0), 0.0);
    }

    #[test]
    fn pitot_bias_follows_catalog_formula() {
        // sqrt(max(0, u^2 + 2 b / rho)) for a positive offset
        let (u, rho, b): (f64, f64, f64) = (20.0, 1.2, 30.0);
        let expected = (u * u + 2.0 * b / rho).sqrt();
        assert!((pitot_reading(u, rho, 1.0, b, 0.0) - expected).abs() < 1e-12);
        let expected = (u * u - 2.0 * b / rho).sqrt();
        assert!((pitot_reading(u, rho, 1.0, -b, 0.0) - expected).abs() < 1e-12);
        // an offset larger than the dynamic pressure reads zero
        assert_eq!(pitot_reading(1.0, rho, 1.0, -30.0, 0.0), 0.0);
    }

    #[test]
    fn streams_are_independent_and_deterministic() {
        let a1: Vec<f64> = (0..5)
            .map(|_| 0.0)
            .scan(stream_rng(3, Stream::Gnss), |r, _| Some(noise(r, 1.0)))
            .collect();
        let a2: Vec<f64> = (0..5)
            .map(|_| 0.0)
            .scan(stream_rng(3, Stream::Gnss), |r, _| Some(noise(r, 1.0)))
            .collect();
        let b: Vec<f64> = (0..5)
            .map(|_| 0.0)
            .scan(stream_rng(3, Stream::Pitot), |r, _| Some(noise(r, 1.0)))
            .collect();
        assert_eq!(a1, a2);
        assert_ne!(a1, b);
    }
}
