//! The monitor's verdict: states, reasons, and what it reports after each frame (the wire,
//! the API and the recordings carry these).

use crate::estimators::Uncertain;
use serde::Serialize;

/// The monitor's verdict on the pitot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum HealthState {
    /// Not enough healthy flight yet for the learnt checks.
    #[default]
    Learning = 0,
    /// Every check passes.
    Healthy = 1,
    /// The innovation is unusual: the reference is held.
    Suspect = 2,
    /// Declared failed.
    Failed = 3,
}

impl HealthState {
    /// Every state; a state's position is its code.
    pub const ALL: [HealthState; 4] = [
        HealthState::Learning,
        HealthState::Healthy,
        HealthState::Suspect,
        HealthState::Failed,
    ];

    /// The wire code: its discriminant, equal to its position in [`HealthState::ALL`].
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The state of a wire code (`None` for an unknown code).
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(code as usize).copied()
    }

    /// Stable name (JSON, tables).
    pub fn name(self) -> &'static str {
        match self {
            HealthState::Learning => "learning",
            HealthState::Healthy => "healthy",
            HealthState::Suspect => "suspect",
            HealthState::Failed => "failed",
        }
    }
}

/// Why the pitot is suspect or failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum FailReason {
    /// No samples.
    Missing = 1,
    /// The same reading for too long (a frozen sensor or its driver).
    Stuck = 2,
    /// Jumps no airframe makes (water in the line, a loose tube).
    Spikes = 3,
    /// The reading collapsed below flying speed while the wind triangle says flying (a
    /// disconnected or fully blocked tube).
    Collapsed = 4,
    /// The reading far from the wind triangle.
    Gross = 5,
    /// The reading drifting away from the wind triangle (icing, a partial blockage).
    Drift = 6,
    /// The reading following the height, not the airspeed: the total-pressure port and
    /// its drain blocked, the trapped pressure read against the static pressure.
    Blocked = 7,
}

impl FailReason {
    /// Every reason; code = position + 1.
    pub const ALL: [FailReason; 7] = [
        FailReason::Missing,
        FailReason::Stuck,
        FailReason::Spikes,
        FailReason::Collapsed,
        FailReason::Gross,
        FailReason::Drift,
        FailReason::Blocked,
    ];

    /// The wire code: its discriminant, its position in [`FailReason::ALL`] plus one (0
    /// on the wire is no reason).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The reason of a wire code (`None` for 0 or an unknown code).
    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code).checked_sub(1)?).copied()
    }

    /// Stable name (JSON, tables).
    pub fn name(self) -> &'static str {
        match self {
            FailReason::Missing => "missing",
            FailReason::Stuck => "stuck",
            FailReason::Spikes => "spikes",
            FailReason::Collapsed => "collapsed",
            FailReason::Gross => "gross",
            FailReason::Drift => "drift",
            FailReason::Blocked => "blocked",
        }
    }
}

/// The pitot's health in short, as estimates carry it (wire, API, recordings).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct PitotVerdict {
    /// State.
    pub state: HealthState,
    /// The failed check, or the suspecting one.
    pub reason: Option<FailReason>,
    /// When the current (or, once recovered from missing data, the latest) failure began,
    /// s; it goes with `reason` while failed.
    pub failed_at_s: Option<f64>,
}

/// The monitor's output after a frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct AirspeedHealth {
    /// State.
    pub state: HealthState,
    /// The failed check, or the suspecting one.
    pub reason: Option<FailReason>,
    /// When the current (or, once recovered from missing data, the latest) failure began,
    /// s; it goes with `reason` while failed.
    pub failed_at_s: Option<f64>,
    /// Low-passed innovation minus its learnt mean, m/s.
    pub innovation_mps: Option<f64>,
    /// The same in learnt sigmas.
    pub innovation_z: Option<f64>,
    /// The synthetic airspeed, when failed.
    pub synthetic_airspeed_mps: Option<Uncertain>,
    /// The air velocity it comes from, `v_gnss - w_ref`, NED, m/s.
    pub synthetic_air_ned_mps: Option<[f64; 3]>,
    /// The reference wind (north, east), m/s: frozen when suspect or failed.
    pub reference_wind_ne_mps: Option<[f64; 2]>,
    /// Steady disagreements accepted as a change of the pitot's calibration.
    pub accepted_changes: u32,
    /// Frames refused (time not finite or not increasing).
    pub rejected_frames: u64,
}

impl AirspeedHealth {
    /// The verdict in short.
    pub fn verdict(&self) -> PitotVerdict {
        PitotVerdict {
            state: self.state,
            reason: self.reason,
            failed_at_s: self.failed_at_s,
        }
    }
}
