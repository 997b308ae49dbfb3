//! Aircraft parameter sets: mass, geometry, aerodynamic coefficients, propulsion, limits and
//! autopilot tuning, read from TOML files.
//!
//! Three sets ship with the crate, embedded at build time so that nothing depends on files
//! at run time: `aerosonde` (newer mavsim set, 11 kg, motor/propeller model),
//! `aerosonde_2012` (Beard & McLain 2012 Table E.2) and `x8` (Skywalker X8, Gryte et al.
//! 2018). Every command that takes `--aircraft` accepts one of these names or a path to a
//! file of the same shape ([`Aircraft::load`]).
//!
//! Coefficients follow Beard & McLain: non-dimensional, per radian, rates normalised by
//! `c / (2 V_a)` (pitch) and `b / (2 V_a)` (roll, yaw).

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Names of the parameter sets shipped with the crate.
pub const BUILTIN_AIRCRAFT: [&str; 3] = ["aerosonde", "aerosonde_2012", "x8"];

fn builtin_text(name: &str) -> Option<&'static str> {
    match name {
        "aerosonde" => Some(include_str!("../aircraft/aerosonde.toml")),
        "aerosonde_2012" => Some(include_str!("../aircraft/aerosonde_2012.toml")),
        "x8" => Some(include_str!("../aircraft/x8.toml")),
        _ => None,
    }
}

/// Why an aircraft could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum AircraftError {
    /// Neither a built-in name nor a readable file.
    #[error(
        "unknown aircraft '{name}': not one of {builtin:?} and not a readable file ({source})"
    )]
    NotFound {
        /// What the user gave.
        name: String,
        /// The built-in names.
        builtin: Vec<&'static str>,
        /// Why the file could not be read.
        source: std::io::Error,
    },
    /// The TOML text does not describe an aircraft.
    #[error("aircraft file '{origin}': {message}")]
    Parse {
        /// File path or built-in name.
        origin: String,
        /// What was wrong (from the TOML parser, naming the key).
        message: String,
    },
    /// The numbers parse but are not physical.
    #[error("aircraft '{origin}': {message}")]
    Invalid {
        /// File path or built-in name.
        origin: String,
        /// What is wrong.
        message: String,
    },
}

/// Air density and gravity the parameter set was made for.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Environment {
    /// Air density, kg/m^3.
    pub rho_kgm3: f64,
    /// Gravitational acceleration, m/s^2.
    pub gravity_mps2: f64,
}

/// Mass and inertia (body FRD, about the centre of gravity).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MassProperties {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Roll inertia, kg m^2.
    pub jx_kgm2: f64,
    /// Pitch inertia, kg m^2.
    pub jy_kgm2: f64,
    /// Yaw inertia, kg m^2.
    pub jz_kgm2: f64,
    /// Product of inertia J_xz, kg m^2.
    pub jxz_kgm2: f64,
}

/// Reference geometry.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    /// Wing area S, m^2.
    pub wing_area_m2: f64,
    /// Wing span b, m.
    pub wing_span_m: f64,
    /// Mean aerodynamic chord c, m.
    pub mean_chord_m: f64,
}

/// How elevator deflection adds drag.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ElevatorDrag {
    /// `C_D,de * de` (mavsim).
    Linear,
    /// `C_D,de * |de|` (seed 000 eq. 51).
    Abs,
    /// `C_D,de * de^2` (Gryte X8).
    Square,
}

/// Aerodynamic coefficients (Beard & McLain chapter 4 form, Gryte quadratic drag terms).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct Aero {
    pub c_l_0: f64,
    pub c_l_alpha: f64,
    pub c_l_q: f64,
    pub c_l_delta_e: f64,
    /// Parasitic drag C_D,p (or Gryte's C_D,0).
    pub c_d_0: f64,
    pub c_d_alpha1: f64,
    pub c_d_alpha2: f64,
    pub c_d_beta1: f64,
    pub c_d_beta2: f64,
    /// Adds `(C_L0 + C_La a)^2 / (pi e AR)` (seed 000 eq. 50).
    pub induced_drag: bool,
    pub oswald_e: f64,
    pub c_d_q: f64,
    pub c_d_delta_e: f64,
    pub elevator_drag: ElevatorDrag,
    pub c_m_0: f64,
    pub c_m_alpha: f64,
    pub c_m_q: f64,
    pub c_m_delta_e: f64,
    pub c_y_0: f64,
    pub c_y_beta: f64,
    pub c_y_p: f64,
    pub c_y_r: f64,
    pub c_y_delta_a: f64,
    pub c_y_delta_r: f64,
    pub c_ell_0: f64,
    pub c_ell_beta: f64,
    pub c_ell_p: f64,
    pub c_ell_r: f64,
    pub c_ell_delta_a: f64,
    pub c_ell_delta_r: f64,
    pub c_n_0: f64,
    pub c_n_beta: f64,
    pub c_n_p: f64,
    pub c_n_r: f64,
    pub c_n_delta_a: f64,
    pub c_n_delta_r: f64,
    /// Steepness M of the stall blending (seed 000 eq. 47).
    pub stall_m: f64,
    /// Blending angle alpha_0, rad.
    pub stall_alpha0_rad: f64,
}

/// Propeller and motor models.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum Propulsion {
    /// Beard & McLain 2012: `T = 0.5 rho S_prop C_prop ((k_motor dt)^2 - Va^2)`,
    /// roll torque `-k_T_P (k_Omega dt)^2`.
    Bm2012 {
        /// Propeller disc area, m^2.
        s_prop_m2: f64,
        /// Propeller efficiency coefficient.
        c_prop: f64,
        /// Motor constant, m/s per unit throttle.
        k_motor: f64,
        /// Torque constant.
        k_t_p: f64,
        /// Propeller speed per unit throttle, rad/s.
        k_omega: f64,
    },
    /// Gryte X8 (krisgry/x8 forces.m): `Vd = Va + dt (k_motor - Va)`,
    /// `T = 0.5 rho S_prop C_prop Vd (Vd - Va)`.
    GryteX8 {
        /// Propeller disc area, m^2.
        s_prop_m2: f64,
        /// Propeller efficiency coefficient.
        c_prop: f64,
        /// Motor constant, m/s.
        k_motor: f64,
        /// Torque constant.
        k_t_p: f64,
        /// Propeller speed per unit throttle, rad/s.
        k_omega: f64,
    },
    /// McLain addendum DC motor + propeller with thrust and torque coefficient polynomials
    /// in the advance ratio; gives the propeller speed.
    MotorPropeller {
        /// Propeller diameter, m.
        prop_diameter_m: f64,
        /// Back-EMF constant, V s/rad.
        kv_vs_per_rad: f64,
        /// Torque constant, N m/A.
        kq_nm_per_a: f64,
        /// Winding resistance, ohm.
        r_motor_ohm: f64,
        /// No-load current, A.
        i0_a: f64,
        /// Battery voltage at full throttle, V.
        v_max_v: f64,
        #[allow(missing_docs)]
        c_q2: f64,
        #[allow(missing_docs)]
        c_q1: f64,
        #[allow(missing_docs)]
        c_q0: f64,
        #[allow(missing_docs)]
        c_t2: f64,
        #[allow(missing_docs)]
        c_t1: f64,
        #[allow(missing_docs)]
        c_t0: f64,
    },
    /// A thrust fitted to a flight (`ground identify`): `T = dt (t_1 + t_2 dt + t_v Va)`,
    /// zero at zero throttle, linear in its coefficients; no torque (the flight's forces
    /// alone cannot tell it).
    ThrottlePolynomial {
        /// Thrust per unit throttle, N.
        t_throttle_n: f64,
        /// Thrust per unit throttle squared, N.
        t_throttle2_n: f64,
        /// Thrust per unit throttle and m/s of airspeed, N s/m.
        t_throttle_airspeed_ns_per_m: f64,
    },
}

/// Control surface limits, rad.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct Limits {
    pub elevator_max_rad: f64,
    pub aileron_max_rad: f64,
    /// 0 for aircraft without a rudder.
    pub rudder_max_rad: f64,
}

/// Successive-loop-closure tuning (natural frequencies in rad/s, damping ratios).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct AutopilotTuning {
    pub wn_roll: f64,
    pub zeta_roll: f64,
    /// Course bandwidth is `wn_roll / wn_course_ratio`.
    pub wn_course_ratio: f64,
    pub zeta_course: f64,
    pub wn_pitch: f64,
    pub zeta_pitch: f64,
    /// Altitude bandwidth is `wn_pitch / wn_altitude_ratio`.
    pub wn_altitude_ratio: f64,
    pub zeta_altitude: f64,
    pub wn_airspeed: f64,
    pub zeta_airspeed: f64,
    pub yaw_damper_kr: f64,
    pub yaw_damper_p_wo: f64,
    pub roll_max_rad: f64,
    pub pitch_max_rad: f64,
    pub altitude_zone_m: f64,
    /// Rate limit of the altitude command prefilter, m/s.
    pub max_climb_rate_mps: f64,
}

/// One aircraft parameter set.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Aircraft {
    /// Short name, written to flight-log metadata as `aircraft`.
    pub name: String,
    /// One line for humans.
    pub description: String,
    /// Public source of the numbers.
    pub source: String,
    /// Angle of attack of maximum lift, rad (for the stall margin).
    pub alpha_stall_rad: f64,
    #[allow(missing_docs)]
    pub environment: Environment,
    #[allow(missing_docs)]
    pub mass: MassProperties,
    #[allow(missing_docs)]
    pub geometry: Geometry,
    #[allow(missing_docs)]
    pub aero: Aero,
    #[allow(missing_docs)]
    pub propulsion: Propulsion,
    #[allow(missing_docs)]
    pub limits: Limits,
    #[allow(missing_docs)]
    pub autopilot: AutopilotTuning,
    /// Model corrections (effect ID of the catalog -> value), applied on top of the numbers
    /// above by the simulator and by `ground diagnose`: what a diagnosis found missing, so
    /// that a corrected file reproduces the measured flight. Empty in the shipped files.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub corrections: std::collections::BTreeMap<String, f64>,
}

impl Aircraft {
    /// A built-in parameter set by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Self, AircraftError> {
        if let Some(text) = builtin_text(name_or_path) {
            return Self::from_toml(text, name_or_path);
        }
        let text = std::fs::read_to_string(Path::new(name_or_path)).map_err(|source| {
            AircraftError::NotFound {
                name: name_or_path.to_string(),
                builtin: BUILTIN_AIRCRAFT.to_vec(),
                source,
            }
        })?;
        Self::from_toml(&text, name_or_path)
    }

    /// A built-in set; `None` for an unknown name.
    pub fn builtin(name: &str) -> Option<Self> {
        builtin_text(name).and_then(|t| Self::from_toml(t, name).ok())
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, AircraftError> {
        let ac: Aircraft = toml::from_str(text).map_err(|e| AircraftError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        ac.validate().map_err(|message| AircraftError::Invalid {
            origin: origin.to_string(),
            message,
        })?;
        Ok(ac)
    }

    /// The set as TOML text (for corrected models written by tools).
    pub fn to_toml(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// The corrections as effect values (nominal where none).
    pub fn correction_effects(
        &self,
    ) -> Result<crate::sim::effects::Effects, crate::sim::effects::EffectError> {
        let mut e = crate::sim::effects::Effects::default();
        for (id, v) in &self.corrections {
            e.compose(id, *v)?;
        }
        Ok(e)
    }

    fn validate(&self) -> Result<(), String> {
        use crate::sim::effects::{channel_of, EffectChannel};
        if let Some(id) = self
            .corrections
            .keys()
            .find(|id| channel_of(id) == Some(EffectChannel::PitotFailure))
        {
            return Err(format!(
                "corrections: '{id}' is a sensor failure, not a correction of the model"
            ));
        }
        self.correction_effects()
            .map_err(|e| format!("corrections: {e}"))?;
        // every number finite (TOML has nan and inf; a file a tool wrote from a failed fit
        // could carry them)
        let value = toml::Value::try_from(self).map_err(|e| e.to_string())?;
        if let Some(key) = non_finite(&value, "") {
            return Err(format!("{key} must be a finite number"));
        }
        let m = &self.mass;
        let g = &self.geometry;
        let positive = [
            ("mass.mass_kg", m.mass_kg),
            ("mass.jx_kgm2", m.jx_kgm2),
            ("mass.jy_kgm2", m.jy_kgm2),
            ("mass.jz_kgm2", m.jz_kgm2),
            ("geometry.wing_area_m2", g.wing_area_m2),
            ("geometry.wing_span_m", g.wing_span_m),
            ("geometry.mean_chord_m", g.mean_chord_m),
            ("environment.rho_kgm3", self.environment.rho_kgm3),
            ("environment.gravity_mps2", self.environment.gravity_mps2),
            ("alpha_stall_rad", self.alpha_stall_rad),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{key} must be a positive number, got {v}"));
            }
        }
        // A rigid body's principal moments satisfy the triangle inequality; check it on the
        // inertia tensor itself (the x-z block is coupled by J_xz).
        let jxx = m.jx_kgm2;
        let jzz = m.jz_kgm2;
        let mean = 0.5 * (jxx + jzz);
        let rad = (0.25 * (jxx - jzz).powi(2) + m.jxz_kgm2.powi(2)).sqrt();
        let (p1, p3, p2) = (mean + rad, mean - rad, m.jy_kgm2);
        if p3 <= 0.0 || p1 > p2 + p3 + 1e-12 || p2 > p1 + p3 + 1e-12 || p3 > p1 + p2 + 1e-12 {
            return Err(format!(
                "inertia is not a rigid body's: principal moments {p1:.4}, {p2:.4}, {p3:.4} \
                 break the triangle inequality"
            ));
        }
        Ok(())
    }

    /// Aspect ratio b^2 / S.
    pub fn aspect_ratio(&self) -> f64 {
        self.geometry.wing_span_m.powi(2) / self.geometry.wing_area_m2
    }

    /// K = rho S / (2 m) of seed 000 eq. (12), 1/m.
    pub fn lift_k_per_m(&self) -> f64 {
        self.environment.rho_kgm3 * self.geometry.wing_area_m2 / (2.0 * self.mass.mass_kg)
    }
}

/// The first key (dotted) under `v` whose number is not finite.
fn non_finite(v: &toml::Value, at: &str) -> Option<String> {
    match v {
        toml::Value::Float(x) if !x.is_finite() => Some(at.to_string()),
        toml::Value::Table(t) => t.iter().find_map(|(k, x)| {
            let key = if at.is_empty() {
                k.clone()
            } else {
                format!("{at}.{k}")
            };
            non_finite(x, &key)
        }),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| non_finite(x, &format!("{at}[{i}]"))),
        _ => None,
    }
}

/// The inertia combinations Gamma_1..8 of Beard & McLain eq. (3.13).
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(missing_docs)]
pub struct InertiaGammas {
    pub g1: f64,
    pub g2: f64,
    pub g3: f64,
    pub g4: f64,
    pub g5: f64,
    pub g6: f64,
    pub g7: f64,
    pub g8: f64,
}

impl InertiaGammas {
    /// From mass properties.
    pub fn new(m: &MassProperties) -> Self {
        let (jx, jy, jz, jxz) = (m.jx_kgm2, m.jy_kgm2, m.jz_kgm2, m.jxz_kgm2);
        let gamma = jx * jz - jxz * jxz;
        Self {
            g1: jxz * (jx - jy + jz) / gamma,
            g2: (jz * (jz - jy) + jxz * jxz) / gamma,
            g3: jz / gamma,
            g4: jxz / gamma,
            g5: (jz - jx) / jy,
            g6: jxz / jy,
            g7: ((jx - jy) * jx + jxz * jxz) / gamma,
            g8: jx / gamma,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load_and_validate() {
        for name in BUILTIN_AIRCRAFT {
            let ac = Aircraft::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(ac.name, name);
        }
    }

    #[test]
    fn published_x8_inertia_is_rejected() {
        let text = builtin_text("x8").unwrap_or_default();
        let bad = text
            .replace("jx_kgm2 = 0.72", "jx_kgm2 = 1.229")
            .replace("jxz_kgm2 = 0.01", "jxz_kgm2 = 0.9343");
        let err = Aircraft::from_toml(&bad, "x8-published").unwrap_err();
        assert!(err.to_string().contains("triangle"), "{err}");
    }

    #[test]
    fn a_coefficient_that_is_not_a_finite_number_is_refused_by_name() {
        for bad in ["nan", "inf", "-inf"] {
            let text = builtin_text("aerosonde")
                .unwrap_or_default()
                .replace("c_l_q = 7.95", &format!("c_l_q = {bad}"));
            let err = Aircraft::from_toml(&text, "t").unwrap_err();
            assert!(err.to_string().contains("aero.c_l_q"), "{bad}: {err}");
        }
    }

    #[test]
    fn unknown_name_is_a_clear_error() {
        let err = Aircraft::load("no_such_plane").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("no_such_plane") && msg.contains("aerosonde"),
            "{msg}"
        );
    }

    #[test]
    fn unknown_key_names_the_key() {
        let text = builtin_text("aerosonde")
            .unwrap_or_default()
            .replace("c_l_q =", "c_lq =");
        let err = Aircraft::from_toml(&text, "t").unwrap_err();
        assert!(err.to_string().contains("c_lq"), "{err}");
    }

    #[test]
    fn a_sensor_failure_is_no_model_correction() {
        let mut ac = Aircraft::load("x8").unwrap_or_else(|e| panic!("{e}"));
        ac.corrections.insert("pitot_disconnect".into(), 1.0);
        let err = Aircraft::from_toml(&ac.to_toml(), "t").unwrap_err();
        assert!(err.to_string().contains("pitot_disconnect"), "{err}");
        ac.corrections.clear();
        ac.corrections.insert("drag_scale".into(), 1.2);
        assert!(Aircraft::from_toml(&ac.to_toml(), "t").is_ok());
    }

    #[test]
    fn round_trips_through_toml() {
        let ac = Aircraft::load("x8").unwrap_or_else(|e| panic!("{e}"));
        let back = Aircraft::from_toml(&ac.to_toml(), "rt").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(ac, back);
    }
}
