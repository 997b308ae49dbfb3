//! The effect catalog (`shared/spec/effects.md`): named, physically parameterised changes to
//! the aircraft or its sensors. The IDs are a stable public interface.
//!
//! Sensor effects change one sensor channel and nothing else (the autopilot flies on the
//! true state, so a biased sensor does not change the flight). Model effects change the
//! forces the aircraft feels, and with them the whole flight.

use serde::{Deserialize, Serialize};

/// Every effect ID, in catalog order.
pub const EFFECT_IDS: [&str; 17] = [
    "pitot_scale",
    "pitot_bias_pa",
    "gnss_latency_s",
    "accel_bias_x",
    "accel_bias_y",
    "accel_bias_z",
    "pitch_bias_rad",
    "roll_bias_rad",
    "cl_delta_e",
    "cl_q",
    "stall_alpha0_rad",
    "lift_scale",
    "drag_scale",
    "thrust_scale",
    "mass_scale",
    "cy_beta",
    "gyro_bias_z",
];

/// Which part of the truth an effect changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EffectChannel {
    /// The pitot reading.
    Pitot,
    /// The GNSS velocity.
    Gnss,
    /// One accelerometer axis (0 = x, 1 = y, 2 = z).
    Accel(usize),
    /// One AHRS angle (0 = roll, 1 = pitch).
    Attitude(usize),
    /// One gyro axis.
    Gyro(usize),
    /// The lift force.
    Lift,
    /// The drag force.
    Drag,
    /// The side force.
    SideForce,
    /// Lift and drag (stall blending).
    LiftDrag,
    /// Propeller thrust.
    Thrust,
    /// The mass in the equations of motion.
    Mass,
}

/// What an effect ID changes.
pub fn channel_of(id: &str) -> Option<EffectChannel> {
    use EffectChannel::*;
    Some(match id {
        "pitot_scale" | "pitot_bias_pa" => Pitot,
        "gnss_latency_s" => Gnss,
        "accel_bias_x" => Accel(0),
        "accel_bias_y" => Accel(1),
        "accel_bias_z" => Accel(2),
        "roll_bias_rad" => Attitude(0),
        "pitch_bias_rad" => Attitude(1),
        "gyro_bias_z" => Gyro(2),
        "cl_delta_e" | "cl_q" | "lift_scale" => Lift,
        "drag_scale" => Drag,
        "cy_beta" => SideForce,
        "stall_alpha0_rad" => LiftDrag,
        "thrust_scale" => Thrust,
        "mass_scale" => Mass,
        _ => return None,
    })
}

/// Why an effect setting was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EffectError {
    /// Not in the catalog.
    #[error("unknown effect '{0}'; known: {list}", list = EFFECT_IDS.join(", "))]
    Unknown(String),
    /// Not `ID=VALUE`.
    #[error("effect '{0}' must be written ID=VALUE, e.g. pitot_scale=0.9")]
    Syntax(String),
    /// The value does not parse or is out of the effect's physical range.
    #[error("effect '{id}': {message}")]
    BadValue {
        /// Effect ID.
        id: String,
        /// What is wrong with the value.
        message: String,
    },
}

/// The values of every effect at one instant. `Default` is the nominal model (no effect).
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(missing_docs)]
pub struct Effects {
    pub pitot_scale: f64,
    pub pitot_bias_pa: f64,
    pub gnss_latency_s: f64,
    pub accel_bias_mps2: [f64; 3],
    pub roll_bias_rad: f64,
    pub pitch_bias_rad: f64,
    /// Project addition: constant z gyro offset, rad/s.
    pub gyro_bias_z_radps: f64,
    pub cl_delta_e: f64,
    pub cl_q: f64,
    /// `None`: the aircraft file's alpha_0.
    pub stall_alpha0_rad: Option<f64>,
    pub lift_scale: f64,
    pub drag_scale: f64,
    pub thrust_scale: f64,
    pub mass_scale: f64,
    pub cy_beta: f64,
}

impl Default for Effects {
    fn default() -> Self {
        Self {
            pitot_scale: 1.0,
            pitot_bias_pa: 0.0,
            gnss_latency_s: 0.0,
            accel_bias_mps2: [0.0; 3],
            roll_bias_rad: 0.0,
            pitch_bias_rad: 0.0,
            gyro_bias_z_radps: 0.0,
            cl_delta_e: 0.0,
            cl_q: 0.0,
            stall_alpha0_rad: None,
            lift_scale: 1.0,
            drag_scale: 1.0,
            thrust_scale: 1.0,
            mass_scale: 1.0,
            cy_beta: 0.0,
        }
    }
}

impl Effects {
    /// Adds an effect on top of the values already there: scale factors multiply, offsets,
    /// delays and added coefficients add, the stall angle is replaced only where no effect
    /// set it. Used to apply an aircraft file's `corrections` under a scenario's effects.
    pub fn compose(&mut self, id: &str, value: f64) -> Result<(), EffectError> {
        let mut single = Effects::default();
        single.set(id, value)?;
        let d = Effects::default();
        self.pitot_scale *= single.pitot_scale;
        self.pitot_bias_pa += single.pitot_bias_pa;
        self.gnss_latency_s += single.gnss_latency_s;
        for i in 0..3 {
            self.accel_bias_mps2[i] += single.accel_bias_mps2[i];
        }
        self.roll_bias_rad += single.roll_bias_rad;
        self.pitch_bias_rad += single.pitch_bias_rad;
        self.gyro_bias_z_radps += single.gyro_bias_z_radps;
        self.cl_delta_e += single.cl_delta_e;
        self.cl_q += single.cl_q;
        if self.stall_alpha0_rad == d.stall_alpha0_rad {
            self.stall_alpha0_rad = single.stall_alpha0_rad;
        }
        self.lift_scale *= single.lift_scale;
        self.drag_scale *= single.drag_scale;
        self.thrust_scale *= single.thrust_scale;
        self.mass_scale *= single.mass_scale;
        self.cy_beta += single.cy_beta;
        Ok(())
    }

    /// Sets one effect by ID after checking its range.
    pub fn set(&mut self, id: &str, value: f64) -> Result<(), EffectError> {
        let bad = |message: &str| EffectError::BadValue {
            id: id.to_string(),
            message: message.to_string(),
        };
        if !value.is_finite() {
            return Err(bad("value must be a finite number"));
        }
        let positive = |v: f64| {
            if v > 0.0 {
                Ok(v)
            } else {
                Err(bad("a scale factor must be > 0"))
            }
        };
        match id {
            "pitot_scale" => self.pitot_scale = positive(value)?,
            "pitot_bias_pa" => self.pitot_bias_pa = value,
            "gnss_latency_s" => {
                if !(0.0..=5.0).contains(&value) {
                    return Err(bad("latency must be between 0 and 5 s"));
                }
                self.gnss_latency_s = value;
            }
            "accel_bias_x" => self.accel_bias_mps2[0] = value,
            "accel_bias_y" => self.accel_bias_mps2[1] = value,
            "accel_bias_z" => self.accel_bias_mps2[2] = value,
            "roll_bias_rad" => self.roll_bias_rad = value,
            "pitch_bias_rad" => self.pitch_bias_rad = value,
            "gyro_bias_z" => self.gyro_bias_z_radps = value,
            "cl_delta_e" => self.cl_delta_e = value,
            "cl_q" => self.cl_q = value,
            "stall_alpha0_rad" => {
                if !(0.05..=1.2).contains(&value) {
                    return Err(bad("blending angle must be between 0.05 and 1.2 rad"));
                }
                self.stall_alpha0_rad = Some(value);
            }
            "lift_scale" => self.lift_scale = positive(value)?,
            "drag_scale" => self.drag_scale = positive(value)?,
            "thrust_scale" => self.thrust_scale = positive(value)?,
            "mass_scale" => self.mass_scale = positive(value)?,
            "cy_beta" => self.cy_beta = value,
            _ => return Err(EffectError::Unknown(id.to_string())),
        }
        Ok(())
    }
}

/// One scheduled effect setting: from `from_t_s` on, `id` has `value`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EffectSetting {
    /// Catalog ID.
    pub id: String,
    /// Value in the catalog's unit.
    pub value: f64,
    /// Start time, s (default 0).
    #[serde(default)]
    pub from_t_s: f64,
}

impl EffectSetting {
    /// Parses `ID=VALUE` (the command-line form), effective from t = 0.
    pub fn parse(text: &str) -> Result<Self, EffectError> {
        let (id, value) = text
            .split_once('=')
            .ok_or_else(|| EffectError::Syntax(text.to_string()))?;
        let id = id.trim();
        if channel_of(id).is_none() {
            return Err(EffectError::Unknown(id.to_string()));
        }
        let value: f64 = value.trim().parse().map_err(|_| EffectError::BadValue {
            id: id.to_string(),
            message: format!("'{}' is not a number", value.trim()),
        })?;
        Effects::default().set(id, value)?;
        Ok(Self {
            id: id.to_string(),
            value,
            from_t_s: 0.0,
        })
    }
}

/// A time schedule of effect settings.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EffectSchedule {
    settings: Vec<EffectSetting>,
}

impl EffectSchedule {
    /// Builds and checks a schedule. Settings of the same ID apply in time order.
    pub fn new(mut settings: Vec<EffectSetting>) -> Result<Self, EffectError> {
        for s in &settings {
            Effects::default().set(&s.id, s.value)?;
            if !(s.from_t_s.is_finite() && s.from_t_s >= 0.0) {
                return Err(EffectError::BadValue {
                    id: s.id.clone(),
                    message: format!("from_t_s must be >= 0, got {}", s.from_t_s),
                });
            }
        }
        settings.sort_by(|a, b| a.from_t_s.total_cmp(&b.from_t_s));
        Ok(Self { settings })
    }

    /// Replaces every setting of `setting.id` by this one (a command-line override).
    pub fn override_with(&mut self, setting: EffectSetting) {
        self.settings.retain(|s| s.id != setting.id);
        self.settings.push(setting);
        self.settings
            .sort_by(|a, b| a.from_t_s.total_cmp(&b.from_t_s));
    }

    /// The settings, in time order.
    pub fn settings(&self) -> &[EffectSetting] {
        &self.settings
    }

    /// The effect values in force at time `t_s`.
    pub fn at(&self, t_s: f64) -> Effects {
        let mut e = Effects::default();
        for s in self.settings.iter().take_while(|s| s.from_t_s <= t_s) {
            // Values were checked in `new`.
            let _ = e.set(&s.id, s.value);
        }
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_id_has_a_channel_and_a_setter() {
        for id in EFFECT_IDS {
            assert!(channel_of(id).is_some(), "{id}");
            let v = if id == "stall_alpha0_rad" { 0.3 } else { 1.1 };
            let mut e = Effects::default();
            e.set(id, v).unwrap();
            assert_ne!(e, Effects::default(), "{id} changed nothing");
        }
    }

    #[test]
    fn parse_cli_form() {
        let s = EffectSetting::parse("pitot_scale=0.9").unwrap();
        assert_eq!((s.id.as_str(), s.value), ("pitot_scale", 0.9));
        assert!(matches!(
            EffectSetting::parse("pitot_scale"),
            Err(EffectError::Syntax(_))
        ));
        assert!(matches!(
            EffectSetting::parse("warp=1"),
            Err(EffectError::Unknown(_))
        ));
        assert!(matches!(
            EffectSetting::parse("mass_scale=-1"),
            Err(EffectError::BadValue { .. })
        ));
        assert!(matches!(
            EffectSetting::parse("mass_scale=abc"),
            Err(EffectError::BadValue { .. })
        ));
    }

    #[test]
    fn schedule_steps_in_time() {
        let sched = EffectSchedule::new(vec![
            EffectSetting {
                id: "pitot_scale".into(),
                value: 0.9,
                from_t_s: 100.0,
            },
            EffectSetting {
                id: "drag_scale".into(),
                value: 1.2,
                from_t_s: 0.0,
            },
        ])
        .unwrap();
        assert_eq!(sched.at(99.9).pitot_scale, 1.0);
        assert_eq!(sched.at(100.0).pitot_scale, 0.9);
        assert_eq!(sched.at(0.0).drag_scale, 1.2);
        let mut o = sched.clone();
        o.override_with(EffectSetting::parse("pitot_scale=1.05").unwrap());
        assert_eq!(o.at(0.0).pitot_scale, 1.05);
        assert_eq!(o.at(200.0).pitot_scale, 1.05);
    }
}
