//! Wind: a steady part plus Dryden turbulence.
//!
//! Two turbulence models:
//! - [`Turbulence::DrydenTf`], the transfer functions of seed 001 eqs. (39)-(41) (Beard &
//!   McLain's gust model) with fixed intensities and lengths, gusts along the *body* axes.
//!   Seed 001 prints `(s + V_a/L_u)^2` in the denominators of H_v and H_w; that is a typo
//!   for L_v and L_w (MIL-F-8785C), and we use L_v and L_w.
//! - [`Turbulence::MilF8785c`], the low-altitude MIL-F-8785C model seed 000 eqs. (16)-(19)
//!   quote: lengths and intensities from the altitude and the wind speed at 6 m (20 ft),
//!   gusts along the mean-wind axes (u along the steady wind, v to its right, w down).
//!   **Units decision:** the formulas are the standard's and are in feet: h is converted to
//!   feet, L comes out in feet and is converted back. Evaluated in metres they give lengths
//!   about twice too long at 150 m (`pitfalls.md`). h is clamped to 10..1000 ft, the range
//!   of the low-altitude model.
//!
//! **Scaling decision:** both use the pi-free form driven by unit-intensity white noise, for
//! which the output variance is exactly sigma^2 (seed 000 eq. 15 is its Euler
//! discretisation). The McLain-addendum form with sqrt(1/pi) assumes noise of intensity pi.
//! Each filter is discretised exactly (zero-order hold of the parameters over a step), so
//! statistics do not depend on the step size.

use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

const FT_PER_M: f64 = 1.0 / 0.3048;

/// Turbulence configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum Turbulence {
    /// No turbulence.
    None,
    /// Seed 001 (39)-(41): fixed intensities (m/s) and lengths (m), body axes.
    DrydenTf {
        /// sigma_u, m/s.
        sigma_u_mps: f64,
        /// sigma_v, m/s.
        sigma_v_mps: f64,
        /// sigma_w, m/s.
        sigma_w_mps: f64,
        /// L_u, m.
        l_u_m: f64,
        /// L_v, m.
        l_v_m: f64,
        /// L_w, m.
        l_w_m: f64,
        /// Airspeed that converts lengths to time constants; `None` = the current airspeed.
        #[serde(default)]
        va_nominal_mps: Option<f64>,
    },
    /// Seed 000 (16)-(19), MIL-F-8785C low altitude, mean-wind axes.
    #[serde(rename = "mil_f_8785c")]
    MilF8785c {
        /// Wind speed 6 m (20 ft) above ground, m/s.
        wind_speed_at_6m_mps: f64,
        /// Airspeed that converts lengths to time constants; `None` = the current airspeed.
        #[serde(default)]
        va_nominal_mps: Option<f64>,
    },
}

/// Intensities (m/s) and lengths (m) of the three gust components.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrydenParams {
    /// (sigma_u, sigma_v, sigma_w), m/s.
    pub sigma_mps: [f64; 3],
    /// (L_u, L_v, L_w), m.
    pub length_m: [f64; 3],
}

/// MIL-F-8785C low-altitude lengths and intensities (seed 000 eqs. 16-19), evaluated in
/// feet as the standard defines them and returned in SI.
pub fn mil_f_8785c_params(altitude_m: f64, wind_speed_at_6m_mps: f64) -> DrydenParams {
    let h_ft = (altitude_m * FT_PER_M).clamp(10.0, 1000.0);
    let f = 0.177 + 0.000823 * h_ft;
    let l_uv_ft = h_ft / f.powf(1.2);
    let l_w_ft = h_ft;
    let sigma_w = 0.1 * wind_speed_at_6m_mps; // speeds: unit-free ratio, any unit
    let sigma_uv = sigma_w / f.powf(0.4);
    DrydenParams {
        sigma_mps: [sigma_uv, sigma_uv, sigma_w],
        length_m: [l_uv_ft / FT_PER_M, l_uv_ft / FT_PER_M, l_w_ft / FT_PER_M],
    }
}

/// H_u = sigma sqrt(2a) / (s + a), a = V/L, exactly discretised.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct FirstOrder {
    x: f64,
}

impl FirstOrder {
    /// Advances by `dt` and returns the output. The state is kept normalised (variance 1).
    fn step(&mut self, a: f64, sigma: f64, dt: f64, eta: f64) -> f64 {
        let phi = (-a * dt).exp();
        self.x = phi * self.x + (1.0 - phi * phi).max(0.0).sqrt() * eta;
        sigma * self.x
    }
}

/// H_v = sigma sqrt(3a) (s + a/sqrt3) / (s + a)^2 as the cascade
/// x1 = w/(s+a), x2 = x1/(s+a), y = sigma sqrt(3a) (x1 + (a/sqrt3 - a) x2), exactly
/// discretised (Van Loan, closed form).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct SecondOrder {
    x1: f64,
    x2: f64,
}

/// I_n = int_0^h tau^n e^{-2 a tau} d tau for n = 0, 1, 2.
fn exp_moments(a: f64, h: f64) -> [f64; 3] {
    let z = 2.0 * a * h;
    if z < 0.5 {
        // series: sum_k (-2a)^k h^{n+k+1} / (k! (n+k+1))
        let mut out = [0.0; 3];
        for (n, o) in out.iter_mut().enumerate() {
            let mut term = 1.0; // (-z)^k / k!
            let mut sum = 0.0;
            for k in 0..20 {
                sum += term / (n + k + 1) as f64;
                term *= -z / (k + 1) as f64;
            }
            *o = sum * h.powi(n as i32 + 1);
        }
        out
    } else {
        let e = (-z).exp();
        [
            (1.0 - e) / (2.0 * a),
            (1.0 - e * (1.0 + z)) / (4.0 * a * a),
            (2.0 - e * (2.0 + 2.0 * z + z * z)) / (8.0 * a * a * a),
        ]
    }
}

impl SecondOrder {
    fn step(&mut self, a: f64, sigma: f64, dt: f64, eta: [f64; 2]) -> f64 {
        let e = (-a * dt).exp();
        let [i0, i1, i2] = exp_moments(a, dt);
        let l11 = i0.sqrt();
        let l21 = if l11 > 0.0 { i1 / l11 } else { 0.0 };
        let l22 = (i2 - l21 * l21).max(0.0).sqrt();
        let x1 = e * self.x1 + l11 * eta[0];
        let x2 = e * (dt * self.x1 + self.x2) + l21 * eta[0] + l22 * eta[1];
        self.x1 = x1;
        self.x2 = x2;
        let b = a / 3f64.sqrt();
        sigma * (3.0 * a).sqrt() * (x1 + (b - a) * x2)
    }

    /// Draws a state from the stationary distribution for `a`.
    fn stationary(a: f64, eta: [f64; 2]) -> Self {
        // x1 ~ N(0, 1/(2a)); x2 | x1 from the joint stationary covariance
        // P = [[1/(2a), 1/(4a^2)], [1/(4a^2), 1/(4a^3)]].
        let p11 = 1.0 / (2.0 * a);
        let p21 = 1.0 / (4.0 * a * a);
        let p22 = 1.0 / (4.0 * a * a * a);
        let l11 = p11.sqrt();
        let l21 = p21 / l11;
        let l22 = (p22 - l21 * l21).max(0.0).sqrt();
        Self {
            x1: l11 * eta[0],
            x2: l21 * eta[0] + l22 * eta[1],
        }
    }
}

/// The gust generator: three Dryden filters.
#[derive(Debug, Clone, PartialEq)]
pub struct Gusts {
    config: Turbulence,
    u: FirstOrder,
    v: SecondOrder,
    w: SecondOrder,
    started: bool,
    /// Latest gust in the model's own axes (body or mean-wind), m/s.
    pub gust_axes_mps: Vector3<f64>,
}

impl Gusts {
    /// A generator for a configuration.
    pub fn new(config: Turbulence) -> Self {
        Self {
            config,
            u: FirstOrder::default(),
            v: SecondOrder::default(),
            w: SecondOrder::default(),
            started: false,
            gust_axes_mps: Vector3::zeros(),
        }
    }

    /// Lengths and intensities at an altitude.
    pub fn params(&self, altitude_m: f64) -> Option<DrydenParams> {
        match self.config {
            Turbulence::None => None,
            Turbulence::DrydenTf {
                sigma_u_mps,
                sigma_v_mps,
                sigma_w_mps,
                l_u_m,
                l_v_m,
                l_w_m,
                ..
            } => Some(DrydenParams {
                sigma_mps: [sigma_u_mps, sigma_v_mps, sigma_w_mps],
                length_m: [l_u_m, l_v_m, l_w_m],
            }),
            Turbulence::MilF8785c {
                wind_speed_at_6m_mps,
                ..
            } => Some(mil_f_8785c_params(altitude_m, wind_speed_at_6m_mps)),
        }
    }

    fn va_nominal(&self) -> Option<f64> {
        match self.config {
            Turbulence::None => None,
            Turbulence::DrydenTf { va_nominal_mps, .. }
            | Turbulence::MilF8785c { va_nominal_mps, .. } => va_nominal_mps,
        }
    }

    /// Advances by `dt_s` at the given altitude and airspeed; returns the gust in the
    /// model's axes. The first call starts the filters in their stationary distribution.
    pub fn step<R: Rng>(
        &mut self,
        rng: &mut R,
        dt_s: f64,
        altitude_m: f64,
        airspeed_mps: f64,
    ) -> Vector3<f64> {
        let Some(p) = self.params(altitude_m) else {
            return Vector3::zeros();
        };
        let va = self.va_nominal().unwrap_or(airspeed_mps).max(1.0);
        let a = [va / p.length_m[0], va / p.length_m[1], va / p.length_m[2]];
        let mut n = || rng.sample::<f64, _>(StandardNormal);
        if !self.started {
            self.started = true;
            self.u.x = n();
            self.v = SecondOrder::stationary(a[1], [n(), n()]);
            self.w = SecondOrder::stationary(a[2], [n(), n()]);
        }
        let gu = self.u.step(a[0], p.sigma_mps[0], dt_s, n());
        let gv = self.v.step(a[1], p.sigma_mps[1], dt_s, [n(), n()]);
        let gw = self.w.step(a[2], p.sigma_mps[2], dt_s, [n(), n()]);
        self.gust_axes_mps = Vector3::new(gu, gv, gw);
        self.gust_axes_mps
    }

    /// Rotation from the model's gust axes to NED, given the body attitude and the steady
    /// wind.
    pub fn r_ned_from_gust_axes(
        &self,
        r_ned_from_body: &Matrix3<f64>,
        wind_steady_ned_mps: &Vector3<f64>,
    ) -> Matrix3<f64> {
        match self.config {
            Turbulence::DrydenTf { .. } | Turbulence::None => *r_ned_from_body,
            Turbulence::MilF8785c { .. } => {
                let psi = if wind_steady_ned_mps.xy().norm() > 1e-9 {
                    wind_steady_ned_mps.y.atan2(wind_steady_ned_mps.x)
                } else {
                    0.0
                };
                let (s, c) = psi.sin_cos();
                Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
            }
        }
    }
}

/// Steady wind in NED from a speed and the direction it blows *from* (meteorological).
pub fn wind_from(speed_mps: f64, from_rad: f64, down_mps: f64) -> Vector3<f64> {
    Vector3::new(
        -speed_mps * from_rad.cos(),
        -speed_mps * from_rad.sin(),
        down_mps,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn autocorr(x: &[f64], lag: usize) -> f64 {
        let n = x.len() - lag;
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64;
        let c = (0..n)
            .map(|i| (x[i] - mean) * (x[i + lag] - mean))
            .sum::<f64>()
            / n as f64;
        c / var
    }

    /// Runs the filters for a long time and checks variance and correlation length.
    fn check_statistics(dt: f64) {
        let (su, sv, sw, lu, lv, lw, va) = (2.12, 1.5, 1.4, 200.0, 120.0, 50.0, 25.0);
        let mut g = Gusts::new(Turbulence::DrydenTf {
            sigma_u_mps: su,
            sigma_v_mps: sv,
            sigma_w_mps: sw,
            l_u_m: lu,
            l_v_m: lv,
            l_w_m: lw,
            va_nominal_mps: Some(va),
        });
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let duration_s = 60_000.0;
        let n = (duration_s / dt) as usize;
        let mut xs = [
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        ];
        for _ in 0..n {
            let v = g.step(&mut rng, dt, 50.0, 0.0);
            for k in 0..3 {
                xs[k].push(v[k]);
            }
        }
        for (k, (sigma, l)) in [(su, lu), (sv, lv), (sw, lw)].into_iter().enumerate() {
            let var = xs[k].iter().map(|v| v * v).sum::<f64>() / n as f64;
            assert!(
                (var / (sigma * sigma) - 1.0).abs() < 0.10,
                "dt {dt} axis {k}: variance {var} vs {}",
                sigma * sigma
            );
            // Correlation length from the empirical autocorrelation: u drops to 1/e at
            // tau = L/V; v and w (R = e^{-a tau}(1 - a tau / 2)) cross zero at 2 L/V.
            let target = if k == 0 { (-1.0f64).exp() } else { 0.0 };
            let mut lag = 1;
            while autocorr(&xs[k], lag) > target {
                lag += 1;
            }
            let l_est = lag as f64 * dt * va / if k == 0 { 1.0 } else { 2.0 };
            assert!(
                (l_est / l - 1.0).abs() < 0.10,
                "dt {dt} axis {k}: correlation length {l_est} vs {l}"
            );
        }
    }

    #[test]
    fn dryden_variance_and_correlation_length_match_model() {
        check_statistics(0.1);
        check_statistics(0.5);
    }

    #[test]
    fn mil_f_8785c_in_feet() {
        // 150 m = 492.1 ft: L_u = 492.1 / (0.177 + 0.000823 * 492.1)^1.2 ft
        let p = mil_f_8785c_params(150.0, 6.0);
        let h = 150.0 / 0.3048;
        let f: f64 = 0.177 + 0.000823 * h;
        assert!((p.length_m[0] - h / f.powf(1.2) * 0.3048).abs() < 1e-9);
        assert!((p.length_m[2] - 150.0).abs() < 1e-9);
        assert!((p.sigma_mps[2] - 0.6).abs() < 1e-12);
        assert!((p.sigma_mps[0] - 0.6 / f.powf(0.4)).abs() < 1e-12);
        // ~287 m, not the ~635 m the same formula gives with h in metres
        assert!((p.length_m[0] - 287.0).abs() < 3.0, "{}", p.length_m[0]);
    }

    #[test]
    fn exp_moments_series_and_closed_form_agree() {
        for a in [0.1, 1.0, 3.0] {
            let h = 0.25 / a; // z = 0.5 boundary
            let series = exp_moments(a, h * 0.999_999);
            let closed = exp_moments(a, h * 1.000_001);
            for k in 0..3 {
                assert!((series[k] / closed[k] - 1.0).abs() < 1e-4, "{a} {k}");
            }
        }
    }

    #[test]
    fn wind_from_east_blows_west() {
        let w = wind_from(6.0, std::f64::consts::FRAC_PI_2, 0.0);
        assert!(w.x.abs() < 1e-12 && (w.y + 6.0).abs() < 1e-12);
    }
}
