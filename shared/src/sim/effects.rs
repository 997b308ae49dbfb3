//! The effect catalog (`shared/spec/effects.md`): named, physically parameterised changes to
//! the aircraft or its sensors. The IDs are a stable public interface.
//!
//! Sensor effects change one sensor channel and nothing else (the autopilot flies on the
//! true state, so a biased sensor does not change the flight). Model effects change the
//! forces the aircraft feels, and with them the whole flight.

use serde::{Deserialize, Serialize};

use crate::catalog::effect;
pub use crate::catalog::{EffectChannel, EFFECT_IDS, PITOT_FAILURE_IDS};

/// What an effect ID changes.
pub fn channel_of(id: &str) -> Option<EffectChannel> {
    effect(id).map(|e| e.changes)
}

/// Why an effect setting was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EffectError {
    /// Not in the catalog.
    #[error("unknown effect '{0}'; known: {list}", list = EFFECT_IDS.join(", "))]
    Unknown(String),
    /// Not `ID=VALUE`.
    #[error("effect '{0}' must be written ID=VALUE or ID=VALUE@T_S, e.g. pitot_scale=0.9")]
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
    /// The pitot failures' values, in [`PITOT_FAILURE_IDS`] order (0: off).
    pub pitot_failures: [f64; 5],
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
            pitot_failures: [0.0; 5],
        }
    }
}

impl Effects {
    /// Adds an effect on top of the values already there, as the catalog says it composes
    /// (scale factors multiply, offsets, delays and added coefficients add); the stall
    /// angle is replaced only where no effect set it. Used to apply an aircraft file's
    /// `corrections` under a scenario's effects.
    pub fn compose(&mut self, id: &str, value: f64) -> Result<(), EffectError> {
        let spec = checked(id, value)?;
        match self.slot(id) {
            Some(v) => *v = spec.compose.apply(*v, value),
            // the stall angle (the one without a slot): only where no effect set it
            None => {
                self.stall_alpha0_rad.get_or_insert(value);
            }
        }
        Ok(())
    }

    /// Sets one effect by ID after checking its range.
    pub fn set(&mut self, id: &str, value: f64) -> Result<(), EffectError> {
        checked(id, value)?;
        match self.slot(id) {
            Some(v) => *v = value,
            None => self.stall_alpha0_rad = Some(value),
        }
        Ok(())
    }

    /// Gives effect `id` the value it has in `other` (the others unchanged): the model
    /// before an effect's onset is the model with that effect as in `other`, the nominal.
    pub fn copy_from(&mut self, other: &Effects, id: &str) {
        let mut o = *other;
        match (self.slot(id), o.slot(id)) {
            (Some(v), Some(w)) => *v = *w,
            _ => self.stall_alpha0_rad = other.stall_alpha0_rad,
        }
    }

    /// The field of an effect's value (`None`: the stall angle, optional, or unknown).
    fn slot(&mut self, id: &str) -> Option<&mut f64> {
        Some(match id {
            "pitot_scale" => &mut self.pitot_scale,
            "pitot_bias_pa" => &mut self.pitot_bias_pa,
            "gnss_latency_s" => &mut self.gnss_latency_s,
            "accel_bias_x" => &mut self.accel_bias_mps2[0],
            "accel_bias_y" => &mut self.accel_bias_mps2[1],
            "accel_bias_z" => &mut self.accel_bias_mps2[2],
            "roll_bias_rad" => &mut self.roll_bias_rad,
            "pitch_bias_rad" => &mut self.pitch_bias_rad,
            "gyro_bias_z" => &mut self.gyro_bias_z_radps,
            "cl_delta_e" => &mut self.cl_delta_e,
            "cl_q" => &mut self.cl_q,
            "lift_scale" => &mut self.lift_scale,
            "drag_scale" => &mut self.drag_scale,
            "thrust_scale" => &mut self.thrust_scale,
            "mass_scale" => &mut self.mass_scale,
            "cy_beta" => &mut self.cy_beta,
            _ => {
                let k = PITOT_FAILURE_IDS.iter().position(|f| *f == id)?;
                &mut self.pitot_failures[k]
            }
        })
    }
}

/// The catalog entry of `id`, when `value` is one the simulator accepts.
fn checked(id: &str, value: f64) -> Result<&'static crate::catalog::EffectSpec, EffectError> {
    let spec = effect(id).ok_or_else(|| EffectError::Unknown(id.to_string()))?;
    match spec.accepts.refuse(value, spec.unit) {
        Some(message) => Err(EffectError::BadValue {
            id: id.to_string(),
            message,
        }),
        None => Ok(spec),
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
    /// Parses `ID=VALUE` (the command-line form), effective from t = 0, or `ID=VALUE@T_S`,
    /// effective from t = T_S.
    pub fn parse(text: &str) -> Result<Self, EffectError> {
        let (id, value) = text
            .split_once('=')
            .ok_or_else(|| EffectError::Syntax(text.to_string()))?;
        let id = id.trim();
        if channel_of(id).is_none() {
            return Err(EffectError::Unknown(id.to_string()));
        }
        let (value, from_t_s) = match value.split_once('@') {
            None => (value, 0.0),
            Some((v, t)) => (v, parse_onset(id, t)?),
        };
        let value: f64 = value.trim().parse().map_err(|_| EffectError::BadValue {
            id: id.to_string(),
            message: format!("'{}' is not a number", value.trim()),
        })?;
        Effects::default().set(id, value)?;
        Ok(Self {
            id: id.to_string(),
            value,
            from_t_s,
        })
    }
}

/// The onset of `ID=VALUE@T_S`: a finite time >= 0, s.
fn parse_onset(id: &str, text: &str) -> Result<f64, EffectError> {
    match text.trim().parse::<f64>() {
        Ok(t) if t.is_finite() && t >= 0.0 => Ok(t),
        _ => Err(EffectError::BadValue {
            id: id.to_string(),
            message: format!("onset '@{}' must be a time >= 0 s", text.trim()),
        }),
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

    /// Replaces the settings of every ID in `overrides` by the overrides (the command
    /// line's, all of them kept: `pitot_water=2@100` then `pitot_water=0@160` is a failure
    /// that ends). Settings of the same time apply in the given order.
    pub fn override_with(&mut self, overrides: &[EffectSetting]) {
        self.settings
            .retain(|s| overrides.iter().all(|o| o.id != s.id));
        self.settings.extend(overrides.iter().cloned());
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
            let v = match id {
                "stall_alpha0_rad" => 0.3,
                _ if PITOT_FAILURE_IDS.contains(&id) => 1.0,
                _ => 1.1,
            };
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
        // with an onset
        let s = EffectSetting::parse("pitot_stuck=1@120.5").unwrap();
        assert_eq!(
            (s.id.as_str(), s.value, s.from_t_s),
            ("pitot_stuck", 1.0, 120.5)
        );
        for bad in [
            "pitot_stuck=1@-3",
            "pitot_stuck=1@soon",
            "pitot_stuck=1@inf",
        ] {
            assert!(
                matches!(EffectSetting::parse(bad), Err(EffectError::BadValue { .. })),
                "{bad}"
            );
        }
        assert!(matches!(
            EffectSetting::parse("pitot_stuck=0.5@10"),
            Err(EffectError::BadValue { .. })
        ));
    }

    #[test]
    fn copy_from_takes_one_effect_and_leaves_the_others() {
        let mut all = Effects::default();
        let mut values = Vec::new();
        for id in EFFECT_IDS {
            // a value every effect accepts that is not its nominal
            let v = [0.93, 1.07, 0.02, 1.0, 0.15]
                .into_iter()
                .find(|v| {
                    let mut e = Effects::default();
                    e.set(id, *v).is_ok() && e != Effects::default()
                })
                .unwrap_or_else(|| panic!("no test value for {id}"));
            all.set(id, v).expect("accepted");
            values.push(v);
        }
        for (id, v) in EFFECT_IDS.iter().zip(&values) {
            let mut e = Effects::default();
            e.copy_from(&all, id);
            let mut want = Effects::default();
            want.set(id, *v).expect("accepted");
            assert_eq!(e, want, "{id}");
            // and back: the nominal of that one effect, the others kept
            let mut back = all;
            back.copy_from(&Effects::default(), id);
            assert_ne!(back, all, "{id}");
            back.set(id, *v).expect("accepted");
            assert_eq!(back, all, "{id}");
        }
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
        o.override_with(&[EffectSetting::parse("pitot_scale=1.05").unwrap()]);
        assert_eq!(o.at(0.0).pitot_scale, 1.05);
        assert_eq!(o.at(200.0).pitot_scale, 1.05);
        // several overrides of one ID are all kept: a failure that starts and ends
        let on_off =
            ["pitot_water=2@100", "pitot_water=0@160"].map(|s| EffectSetting::parse(s).unwrap());
        o.override_with(&on_off);
        assert_eq!(o.at(99.0).pitot_failures[3], 0.0);
        assert_eq!(o.at(120.0).pitot_failures[3], 2.0);
        assert_eq!(o.at(170.0).pitot_failures[3], 0.0);
        assert_eq!(o.at(170.0).pitot_scale, 1.05);
    }
}
