//! `borup2016`: the nonlinear model-based wind velocity observer of seed 001 (Borup, Fossen,
//! Johansen 2016), eqs. (26)-(28):
//!
//! ```text
//! m v_r'  = -m S(w) v_r + tau_aero(v_r, t) + m R^T g^n - K_u h (h^T v_r - gamma u_r^m)
//! gamma'  =  K_gamma (h^T v_r - gamma u_r^m)
//! v_w^b   =  R^T v^n - v_r
//! ```
//!
//! with `K_gamma = 4`, `K_u = K_gamma / u_r^m`, and the aircraft model's aerodynamic and
//! propulsive forces at the estimated relative velocity, measured rates and control
//! inputs. It needs the aircraft model and control inputs; it uses no accelerometer.
//!
//! Decisions:
//! - **Gravity sign.** (20) moves gravity to the left as `+ m R^T g^n` with
//!   `g^n = [0, 0, g]`; then (26) subtracts it. With g^n pointing down, gravity accelerates
//!   the aircraft down, so it enters (26) with a plus sign (as in (8)); we use the physics.
//! - **Aircraft model.** `tau_aero` is the same force model as the simulator (the aircraft
//!   file), rather than the linearised (56): no model error when the file is right, which is
//!   the paper's study I; study II (thrust 10 % off) shows what model error does.
//! - **Integration.** The gamma equation is stiff (`K_gamma u_r^m` is about 100 /s): it is
//!   integrated exactly over each step with v_r frozen; v_r by Heun's method in sub-steps of
//!   at most 10 ms.
//! - **Uncertainty.** The observer has no covariance. The reported sigmas are empirical: the
//!   running RMS of the pitot residual for u_r, and a configured model-error level
//!   (`sigma_floor_mps`) for the other axes. They are levels, not a posterior.
//! - **Stability conditions.** Every step it evaluates sigma_1 > 0, C_Yb < 0, the
//!   conditions (35) (zeta_1 >= 0, zeta_3 >= 0, zeta_1 zeta_3 - zeta_2^2 > 0, with the
//!   drag and lift slopes linearised at the current estimate) and the gain condition of
//!   Proposition 1, and reports them in [`Estimate::conditions`]; a failure makes the
//!   health [`Health::StabilityUnproven`] (the conditions are sufficient, not necessary).
//!   The newer Aerosonde set has no parasitic drag (C_D,p = 0), so sigma_1 = C_D0 V_a,min is
//!   about zero and turns negative with nose-up elevator: the proof does not cover it, though
//!   the observer converges in simulation.

use super::{
    frame_rotation, publish, rejected, AircraftInfo, Coefficients, Estimate, Estimator,
    GroundVelocity, Health, Innovation, InputGuard, SensorFrame, Uncertain, GRAVITY_MPS2,
};
use crate::aircraft::{Aircraft, ElevatorDrag};
use crate::sim::aero::{drag_coefficient, forces_moments, lift_coefficient, propulsion, Controls};
use crate::sim::effects::Effects;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Observer gains and options.
#[derive(Debug, Clone, PartialEq)]
pub struct Borup2016Config {
    /// K_gamma (the paper: 4).
    pub k_gamma: f64,
    /// V_a,min of the stability analysis, m/s (the paper: 14).
    pub va_min_mps: f64,
    /// Model-error level reported as sigma on the wind axes without a measurement, m/s.
    pub sigma_floor_mps: f64,
    /// Longest GNSS gap bridged with the IMU, s.
    pub max_gnss_gap_s: f64,
    /// Longest pitot gap over which the last reading is held, s.
    pub max_pitot_gap_s: f64,
    /// Time after which the observer may call itself converged, s.
    pub settle_s: f64,
    /// Accelerometer aiding (project extension, 0 = the paper's observer): the relative
    /// velocity is pulled towards the value whose modelled specific force matches the
    /// accelerometers, `v_r' += k J^-1 (f_meas - f_model(v_r))` with J the force Jacobian,
    /// at this rate, 1/s.
    pub accel_gain_per_s: f64,
}

impl Borup2016Config {
    /// The project's accelerometer-aided variant (`borup2016_accel`): the paper's gains plus
    /// aiding at 50 /s (chosen on borup2016 with and without the thrust error of study II:
    /// best AoA, sideslip, airspeed and gamma of 2, 5, 10, 20, 50 /s).
    pub fn accelerometer_aided() -> Self {
        Self {
            accel_gain_per_s: 50.0,
            ..Self::default()
        }
    }
}

impl Default for Borup2016Config {
    fn default() -> Self {
        Self {
            k_gamma: 4.0,
            va_min_mps: 14.0,
            sigma_floor_mps: 0.5,
            max_gnss_gap_s: 2.0,
            max_pitot_gap_s: 0.5,
            settle_s: 30.0,
            accel_gain_per_s: 0.0,
        }
    }
}

/// The stability conditions of Proposition 1 and section 5 at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObserverConditions {
    /// sigma_1 = (C_D0 + C_Dde de) V_a,min + C_Dq c q / 2; must be > 0.
    pub sigma1: f64,
    /// zeta_1 of (35); must be >= 0.
    pub zeta1: f64,
    /// zeta_2 of (35).
    pub zeta2: f64,
    /// zeta_3 of (35); must be >= 0.
    pub zeta3: f64,
    /// 4 K_g u (rho S sigma_1 + K_u) - (K_u u + K_g)^2; must be > 0.
    pub gain_margin: f64,
    /// All of them hold (and C_Yb < 0).
    pub ok: bool,
}

/// The observer.
#[derive(Debug, Clone)]
pub struct Borup2016 {
    cfg: Borup2016Config,
    ac: Aircraft,
    /// The aircraft file's corrections (`[corrections]`), applied to its forces.
    effects: Effects,
    rho: f64,
    vr: Vector3<f64>,
    gamma: f64,
    started: bool,
    pitot: Option<(f64, f64)>,
    guard: InputGuard,
    vel: GroundVelocity,
    epoch: u32,
    t0_s: Option<f64>,
    residual_ms: f64,
    conditions: Option<ObserverConditions>,
    last: Option<Estimate>,
}

/// Why the observer cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Borup2016Error {
    /// No aircraft model.
    #[error("needs an aircraft model (--aircraft or the log's aircraft metadata)")]
    NoModel,
    /// The model's corrections are not valid effects.
    #[error("aircraft '{aircraft}': corrections: {source}")]
    Corrections {
        /// The aircraft's name.
        aircraft: String,
        /// What is wrong with them.
        source: crate::sim::effects::EffectError,
    },
}

impl Borup2016 {
    /// An observer for an aircraft model; `Err` names what is missing.
    pub fn new(info: &AircraftInfo, cfg: Borup2016Config) -> Result<Self, Borup2016Error> {
        let ac = info.model.clone().ok_or(Borup2016Error::NoModel)?;
        let effects = ac
            .correction_effects()
            .map_err(|source| Borup2016Error::Corrections {
                aircraft: ac.name.clone(),
                source,
            })?;
        Ok(Self {
            rho: info.rho_kgm3,
            ac,
            effects,
            cfg,
            vr: Vector3::zeros(),
            gamma: 1.0,
            started: false,
            pitot: None,
            guard: InputGuard::default(),
            vel: GroundVelocity::new(2.0, 0.0),
            epoch: 0,
            t0_s: None,
            residual_ms: 0.0,
            conditions: None,
            last: None,
        })
    }

    /// Estimated relative velocity, body, m/s.
    pub fn v_rel_body(&self) -> Vector3<f64> {
        self.vr
    }

    /// Estimated pitot scale.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    fn specific_force(
        &self,
        vr: &Vector3<f64>,
        omega: &Vector3<f64>,
        ctrl: &Controls,
    ) -> Vector3<f64> {
        forces_moments(&self.ac, &self.effects, self.rho, vr, omega, ctrl).force_body_n
            / (self.ac.mass.mass_kg * self.effects.mass_scale)
    }

    /// Right-hand side of (26) divided by m, plus the optional accelerometer aiding.
    #[allow(clippy::too_many_arguments)]
    fn accel(
        &self,
        vr: &Vector3<f64>,
        omega: &Vector3<f64>,
        ctrl: &Controls,
        r: &Matrix3<f64>,
        k_u: f64,
        um: f64,
        f_meas: &Vector3<f64>,
    ) -> Vector3<f64> {
        let m = self.ac.mass.mass_kg * self.effects.mass_scale;
        let f = self.specific_force(vr, omega, ctrl);
        let g_body = r.transpose() * Vector3::new(0.0, 0.0, GRAVITY_MPS2);
        let corr = k_u * (vr.x - self.gamma * um);
        let mut a = -omega.cross(vr) + f + g_body - Vector3::new(corr / m, 0.0, 0.0);
        if self.cfg.accel_gain_per_s > 0.0 {
            // J = d f_model / d v_r by central differences
            let h = 0.05;
            let mut j = Matrix3::zeros();
            for k in 0..3 {
                let mut dv = Vector3::zeros();
                dv[k] = h;
                let col = (self.specific_force(&(vr + dv), omega, ctrl)
                    - self.specific_force(&(vr - dv), omega, ctrl))
                    / (2.0 * h);
                j.set_column(k, &col);
            }
            if let Some(delta) = j.lu().solve(&(f_meas - f)) {
                if delta.iter().all(|d| d.is_finite()) {
                    a += delta * self.cfg.accel_gain_per_s;
                }
            }
        }
        a
    }

    /// Evaluates the stability conditions at the current estimate.
    pub fn conditions(&self, ctrl: &Controls, q_radps: f64, um: f64) -> ObserverConditions {
        let a = &self.ac.aero;
        let g = &self.ac.geometry;
        let (u, w) = (self.vr.x, self.vr.z);
        let va = self.vr.norm().max(1e-3);
        let alpha = w.atan2(u);
        let a0 = a.stall_alpha0_rad;
        // the paper's linear model C = C_0 + C_a alpha (50)-(51) through alpha = 0 and the
        // current AoA (secant); the tangent's intercept of a drag polar can be negative
        let cd = |al: f64| drag_coefficient(&self.ac, al, 0.0, a0);
        let cl = |al: f64| lift_coefficient(&self.ac, al, a0);
        let (cd0, cl0) = (cd(0.0), cl(0.0));
        let secant = |f: &dyn Fn(f64) -> f64, c0: f64| {
            if alpha.abs() > 1e-3 {
                (f(alpha) - c0) / alpha
            } else {
                (f(1e-3) - f(-1e-3)) / 2e-3
            }
        };
        let cd_a = secant(&cd, cd0);
        let cl_a = secant(&cl, cl0);
        let de = ctrl.elevator_rad;
        let cd_de = match a.elevator_drag {
            ElevatorDrag::Linear => a.c_d_delta_e,
            ElevatorDrag::Abs => a.c_d_delta_e * de.signum(),
            ElevatorDrag::Square => a.c_d_delta_e * de,
        };
        let dd = cd0 + cd_de * de;
        let ll = cl0 + a.c_l_delta_e * de;
        let sigma1 = dd * self.cfg.va_min_mps + a.c_d_q * g.mean_chord_m * q_radps / 2.0;
        // propeller term S_prop C_prop / S generalised: -dT/dVa / (rho S Va)
        let t = |v: f64| propulsion(&self.ac, self.rho, v, ctrl.throttle).0;
        let kp = -(t(va + 0.01) - t(va - 0.01)) / 0.02 / (self.rho * g.wing_area_m2 * va);
        let eta1 = dd * u - ll * w;
        let eta2 = ll * u + dd * w;
        let dva = va - self.cfg.va_min_mps;
        let zeta1 = 2.0 * cd_a * w + 4.0 * kp * u + 2.0 * eta1 * u / va + 2.0 * dd * dva;
        let zeta2 = cd_a * u - cl_a * w + 2.0 * kp * w + (eta1 * w + eta2 * u) / va;
        let zeta3 = 2.0 * cl_a * u + 4.0 * cd_a * w + 2.0 * eta2 * w / va + 2.0 * dd * dva;
        let um = um.max(1e-3);
        let kg = self.cfg.k_gamma;
        let ku = kg / um;
        let gain_margin =
            4.0 * kg * um * (self.rho * g.wing_area_m2 * sigma1 + ku) - (ku * um + kg).powi(2);
        let ok = sigma1 > 0.0
            && a.c_y_beta < 0.0
            && zeta1 >= 0.0
            && zeta3 >= 0.0
            && zeta1 * zeta3 - zeta2 * zeta2 > 0.0
            && gain_margin > 0.0;
        ObserverConditions {
            sigma1,
            zeta1,
            zeta2,
            zeta3,
            gain_margin,
            ok,
        }
    }
}

impl Estimator for Borup2016 {
    fn name(&self) -> &'static str {
        if self.cfg.accel_gain_per_s > 0.0 {
            "borup2016_accel"
        } else {
            "borup2016"
        }
    }

    fn step(&mut self, frame: &SensorFrame) -> Estimate {
        let Ok(c) = self.guard.check(frame) else {
            return rejected(self.last.as_ref(), frame, self.epoch, self.guard.counts);
        };
        let t0 = *self.t0_s.get_or_insert(frame.t_s);
        let r = frame_rotation(frame);
        let v = self
            .vel
            .update(c.dt_s, &r, &frame.acc_body_mps2, c.gnss_vel_ned_mps);
        if let Some(p) = c.pitot_mps {
            self.pitot = Some((frame.t_s, p));
        }
        let um = self
            .pitot
            .filter(|(t, _)| frame.t_s - t <= self.cfg.max_pitot_gap_s)
            .map(|(_, p)| p);
        let omega = frame.gyro_body_radps;
        let mut innovation = None;
        let mut coasting = false;
        match (c.controls, um) {
            (Some(ctrl), Some(um)) if um > 1.0 => {
                if !self.started {
                    self.vr = Vector3::new(self.gamma * um, 0.0, 0.0);
                    self.started = true;
                }
                let kg = self.cfg.k_gamma;
                let ku = kg / um;
                let n_sub = (c.dt_s / 0.01).ceil().max(1.0) as usize;
                let h = c.dt_s / n_sub as f64;
                for _ in 0..n_sub {
                    if h <= 0.0 {
                        break;
                    }
                    let fm = frame.acc_body_mps2;
                    let k1 = self.accel(&self.vr, &omega, &ctrl, &r, ku, um, &fm);
                    let pred = self.vr + k1 * h;
                    let k2 = self.accel(&pred, &omega, &ctrl, &r, ku, um, &fm);
                    self.vr += (k1 + k2) * (h / 2.0);
                    // gamma' = K_g (u_r - gamma um): exact with u_r frozen
                    let target = self.vr.x / um;
                    self.gamma = target + (self.gamma - target) * (-kg * um * h).exp();
                }
                let resid = self.vr.x - self.gamma * um;
                let a = (c.dt_s / 5.0).min(1.0);
                self.residual_ms += a * (resid * resid - self.residual_ms);
                innovation = Some(Innovation {
                    name: "pitot",
                    value: resid,
                    sigma: self.residual_ms.sqrt(),
                    gate_sigma: f64::INFINITY,
                    accepted: true,
                });
                self.conditions = Some(self.conditions(&ctrl, omega.y, um));
            }
            _ => coasting = true,
        }
        let mut e = Estimate::empty(frame.t_s, self.epoch);
        e.epoch_start_t_s = t0;
        let va = self.vr.norm();
        let floor = self.cfg.sigma_floor_mps;
        let sig_u = (self.residual_ms.sqrt()).max(0.05);
        if let Some(v) = v.filter(|_| self.started) {
            let w_ned = v - r * self.vr;
            // sigma in NED from body sigmas (u from the pitot residual, v and w the floor)
            let cov_b =
                Matrix3::from_diagonal(&Vector3::new(sig_u * sig_u, floor * floor, floor * floor));
            let cov_n = r * cov_b * r.transpose();
            for i in 0..3 {
                e.wind_steady_ned_mps[i] = Uncertain {
                    value: w_ned[i],
                    sigma: cov_n[(i, i)].sqrt(),
                };
            }
        }
        if self.started && va > 1e-3 {
            let alpha = self.vr.z.atan2(self.vr.x);
            let beta = (self.vr.y / va).clamp(-1.0, 1.0).asin();
            e.airspeed_mps = Uncertain {
                value: va,
                sigma: sig_u,
            };
            e.alpha_rad = Uncertain {
                value: alpha,
                sigma: floor / va,
            };
            e.alpha_kinematic_rad = alpha;
            e.beta_rad = Uncertain {
                value: beta,
                sigma: floor / va,
            };
        }
        e.coefficients = Coefficients {
            gamma: Some(Uncertain {
                value: self.gamma,
                sigma: sig_u / um.unwrap_or(20.0).max(1.0),
            }),
            ..Default::default()
        };
        e.innovations[0] = innovation;
        e.rejected = self.guard.counts;
        e.conditions = self.conditions;
        e.health = if !self.started || frame.t_s - t0 < self.cfg.settle_s {
            Health::Initializing
        } else if !e.is_finite() {
            Health::Diverged
        } else if self.conditions.is_some_and(|c| !c.ok) {
            Health::StabilityUnproven
        } else if coasting || v.is_none() {
            Health::Coasting
        } else {
            Health::Converged
        };
        publish(&mut self.last, e, frame, self.epoch, self.guard.counts)
    }

    fn reset(&mut self) {
        self.vr = Vector3::zeros();
        self.gamma = 1.0;
        self.started = false;
        self.pitot = None;
        self.guard.reset();
        self.vel.reset();
        self.t0_s = None;
        self.residual_ms = 0.0;
        self.conditions = None;
        self.last = None;
        self.epoch += 1;
    }

    fn epoch(&self) -> u32 {
        self.epoch
    }

    fn config_summary(&self) -> String {
        format!("{:?}, aircraft {}", self.cfg, self.ac.name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::dynamics::trim_level;

    #[test]
    fn conditions_at_aerosonde_trim_match_paper_magnitudes() {
        // Section 5: zeta_1 around 39.5, zeta_3 around 183 for the 2012 Aerosonde at 26 m/s.
        let ac = Aircraft::load("aerosonde_2012").unwrap();
        let trim = trim_level(&ac, 26.0).unwrap();
        let mut o = Borup2016::new(&AircraftInfo::from_aircraft(&ac), Default::default()).unwrap();
        o.vr = Vector3::new(
            26.0 * trim.alpha_rad.cos(),
            0.0,
            26.0 * trim.alpha_rad.sin(),
        );
        let c = o.conditions(&trim.controls, 0.0, 26.0);
        assert!(c.ok, "{c:?}");
        assert!((35.0..45.0).contains(&c.zeta1), "{c:?}");
        assert!((165.0..195.0).contains(&c.zeta3), "{c:?}");
        assert!(c.zeta2.abs() < 25.0, "{c:?}");
    }
}
