//! Scenario files (TOML): aircraft, initial condition, wind, sensors, a command schedule and
//! effects. Two scenarios of the seeds ship with the crate (`wenz2016`, `borup2016`), plus
//! `calm` (straight and level in still air, for quick checks).
//!
//! Angles in scenario files are in degrees (a user-facing edge); the simulator converts.
//!
//! ```toml
//! name = "example"
//! aircraft = "x8"            # built-in name or path to an aircraft file
//! duration_s = 300
//! seed = 1
//! [initial]
//! altitude_m = 100
//! airspeed_mps = 18
//! course_deg = 0
//! [wind]
//! steady_speed_mps = 6       # or steady_ned_mps = [n, e, d]
//! steady_from_deg = 90       # direction the wind blows FROM
//! [wind.turbulence]
//! model = "mil_f_8785c"      # "none", "dryden_tf" or "mil_f_8785c"
//! wind_speed_at_6m_mps = 6
//! [sensors]
//! gnss_rate_hz = 5
//! [[commands]]               # from t_s on, these fields change
//! t_s = 60
//! course_rate_dps = 6        # circle: one turn per minute
//! [[effects]]
//! id = "pitot_scale"
//! value = 0.9
//! from_t_s = 100
//! ```

use crate::sim::effects::EffectSetting;
use crate::sim::sensors::SensorConfig;
use crate::sim::wind::Turbulence;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Names of the built-in scenarios.
pub const BUILTIN_SCENARIOS: [&str; 6] = [
    "wenz2016",
    "borup2016",
    "calm",
    "excitation",
    "slow_flight",
    "sysid",
];

fn builtin_text(name: &str) -> Option<&'static str> {
    match name {
        "wenz2016" => Some(include_str!("../../scenarios/wenz2016.toml")),
        "borup2016" => Some(include_str!("../../scenarios/borup2016.toml")),
        "calm" => Some(include_str!("../../scenarios/calm.toml")),
        "excitation" => Some(include_str!("../../scenarios/excitation.toml")),
        "slow_flight" => Some(include_str!("../../scenarios/slow_flight.toml")),
        "sysid" => Some(include_str!("../../scenarios/sysid.toml")),
        _ => None,
    }
}

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Neither a built-in name nor a readable file.
    #[error(
        "unknown scenario '{name}': not one of {builtin:?} and not a readable file ({source})"
    )]
    NotFound {
        /// What the user gave.
        name: String,
        /// Built-in names.
        builtin: Vec<&'static str>,
        /// Why the file could not be read.
        source: std::io::Error,
    },
    /// Not valid scenario TOML.
    #[error("scenario '{origin}': {message}")]
    Parse {
        /// File or built-in name.
        origin: String,
        /// Parser message, naming the key.
        message: String,
    },
    /// Parses but makes no sense.
    #[error("scenario '{origin}': {message}")]
    Invalid {
        /// File or built-in name.
        origin: String,
        /// What is wrong.
        message: String,
    },
}

/// Initial flight condition (trimmed straight and level).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    /// Height above ground, m.
    pub altitude_m: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Heading and initial course command, deg.
    pub course_deg: f64,
    /// North position, m.
    #[serde(default)]
    pub north_m: f64,
    /// East position, m.
    #[serde(default)]
    pub east_m: f64,
}

/// Steady wind and turbulence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindConfig {
    /// Steady wind vector NED, m/s (alternative to speed/from).
    #[serde(default)]
    pub steady_ned_mps: Option<[f64; 3]>,
    /// Steady horizontal wind speed, m/s.
    #[serde(default)]
    pub steady_speed_mps: Option<f64>,
    /// Direction the steady wind blows from, deg (90 = from the east).
    #[serde(default)]
    pub steady_from_deg: Option<f64>,
    /// Vertical steady wind (positive down), m/s, with speed/from.
    #[serde(default)]
    pub steady_down_mps: f64,
    /// Turbulence model.
    #[serde(default = "no_turbulence")]
    pub turbulence: Turbulence,
}

fn no_turbulence() -> Turbulence {
    Turbulence::None
}

impl Default for WindConfig {
    fn default() -> Self {
        Self {
            steady_ned_mps: Some([0.0; 3]),
            steady_speed_mps: None,
            steady_from_deg: None,
            steady_down_mps: 0.0,
            turbulence: Turbulence::None,
        }
    }
}

impl WindConfig {
    /// The steady wind, NED, m/s.
    pub(crate) fn steady_ned(&self) -> Result<[f64; 3], String> {
        match (
            self.steady_ned_mps,
            self.steady_speed_mps,
            self.steady_from_deg,
        ) {
            (Some(v), None, None) => Ok(v),
            (None, Some(s), Some(d)) => {
                let w = crate::sim::wind::wind_from(s, d.to_radians(), self.steady_down_mps);
                Ok([w.x, w.y, w.z])
            }
            (None, None, None) => Ok([0.0, 0.0, self.steady_down_mps]),
            _ => Err(
                "wind: give either steady_ned_mps or both steady_speed_mps and steady_from_deg"
                    .into(),
            ),
        }
    }
}

/// A change of commands from `t_s` on; absent fields keep their value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandStep {
    /// Time, s.
    pub t_s: f64,
    /// Height above ground, m.
    #[serde(default)]
    pub altitude_m: Option<f64>,
    /// Airspeed, m/s.
    #[serde(default)]
    pub airspeed_mps: Option<f64>,
    /// Course, deg; stops any circling unless `course_rate_dps` is also given.
    #[serde(default)]
    pub course_deg: Option<f64>,
    /// Rate of the course command, deg/s (positive = clockwise seen from above).
    #[serde(default)]
    pub course_rate_dps: Option<f64>,
    /// A 3-2-1-1 elevator input of this amplitude, deg, starting at `t_s`, added to the
    /// autopilot's elevator (open loop, as a flight-test system-identification mode does):
    /// +A for 3 pulses, -A for 2, +A for 1, -A for 1.
    #[serde(default)]
    pub elevator_3211_deg: Option<f64>,
    /// Pulse length of the 3-2-1-1 input, s (default 0.4 s).
    #[serde(default)]
    pub input_pulse_s: Option<f64>,
}

fn default_physics_dt() -> f64 {
    0.0025
}

/// A scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// What it is, and its source.
    #[serde(default)]
    pub description: String,
    /// Aircraft: built-in name or file path.
    pub aircraft: String,
    /// Vehicle id written to the log.
    #[serde(default = "default_vehicle")]
    pub vehicle: String,
    /// Flight duration, s.
    pub duration_s: f64,
    /// Random seed (overridable on the command line).
    #[serde(default)]
    pub seed: u64,
    /// Largest physics step, s (the IMU interval is split into equal steps no longer).
    #[serde(default = "default_physics_dt")]
    pub max_physics_dt_s: f64,
    /// Initial condition.
    pub initial: Initial,
    /// Wind.
    #[serde(default)]
    pub wind: WindConfig,
    /// Sensors.
    #[serde(default)]
    pub sensors: SensorConfig,
    /// Command schedule.
    #[serde(default)]
    pub commands: Vec<CommandStep>,
    /// Effects (catalog IDs) with their start times.
    #[serde(default)]
    pub effects: Vec<EffectSetting>,
}

fn default_vehicle() -> String {
    "sim-1".into()
}

impl Scenario {
    /// A built-in scenario by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        if let Some(text) = builtin_text(name_or_path) {
            return Self::from_toml(text, name_or_path);
        }
        let text = std::fs::read_to_string(Path::new(name_or_path)).map_err(|source| {
            ScenarioError::NotFound {
                name: name_or_path.to_string(),
                builtin: BUILTIN_SCENARIOS.to_vec(),
                source,
            }
        })?;
        Self::from_toml(&text, name_or_path)
    }

    /// Parses and validates TOML text.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        s.validate().map_err(|message| ScenarioError::Invalid {
            origin: origin.to_string(),
            message,
        })?;
        Ok(s)
    }

    /// Checks ranges and consistency (the message becomes a [`ScenarioError::Invalid`]).
    pub(crate) fn validate(&self) -> Result<(), String> {
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err(format!("duration_s must be > 0, got {}", self.duration_s));
        }
        if !(self.max_physics_dt_s > 0.0 && self.max_physics_dt_s <= 0.02) {
            return Err("max_physics_dt_s must be in (0, 0.02] s".into());
        }
        let i = &self.initial;
        if !(i.airspeed_mps.is_finite() && i.airspeed_mps > 1.0) {
            return Err("initial.airspeed_mps must be > 1 m/s".into());
        }
        if !(i.altitude_m.is_finite() && i.altitude_m > 0.0) {
            return Err("initial.altitude_m must be > 0".into());
        }
        self.wind.steady_ned()?;
        self.sensors.validate()?;
        let mut last = f64::NEG_INFINITY;
        for c in &self.commands {
            if !(c.t_s.is_finite() && c.t_s >= 0.0 && c.t_s >= last) {
                return Err(format!(
                    "commands must be in time order with t_s >= 0 (at {})",
                    c.t_s
                ));
            }
            last = c.t_s;
            if c.elevator_3211_deg
                .is_some_and(|a| !(a.is_finite() && a.abs() <= 20.0))
            {
                return Err(format!(
                    "command at {} s: elevator_3211_deg must be within +-20 deg",
                    c.t_s
                ));
            }
            if c.input_pulse_s
                .is_some_and(|p| !(p.is_finite() && p > 0.0 && p <= 10.0))
            {
                return Err(format!(
                    "command at {} s: input_pulse_s must be in (0, 10] s",
                    c.t_s
                ));
            }
            if c.airspeed_mps.is_some_and(|v| v.is_nan() || v <= 1.0) {
                return Err(format!("command at {} s: airspeed must be > 1 m/s", c.t_s));
            }
        }
        crate::sim::effects::EffectSchedule::new(self.effects.clone())
            .map_err(|e| e.to_string())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load() {
        for name in BUILTIN_SCENARIOS {
            let s = Scenario::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(s.name, name);
        }
    }

    #[test]
    fn bad_scenarios_have_clear_errors() {
        let base = include_str!("../../scenarios/calm.toml");
        let e = Scenario::from_toml(&base.replace("duration_s", "duraton_s"), "t").unwrap_err();
        assert!(e.to_string().contains("duraton_s"), "{e}");
        let e = Scenario::from_toml(
            &format!("{base}\n[[effects]]\nid = \"warp\"\nvalue = 1\n"),
            "t",
        )
        .unwrap_err();
        assert!(e.to_string().contains("warp"), "{e}");
        assert!(Scenario::load("nope-not-here").is_err());
    }
}
