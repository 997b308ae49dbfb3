//! The recommended estimate once the airspeed monitor has declared the pitot failed.
//!
//! The inner filters then fly on the monitor's synthetic airspeed as if it were the pitot
//! (`|v_gnss - w_ref|`, the wind frozen before the failure; see [`crate::health::monitor`]),
//! so the lift model's AoA and the sideslip keep their sources. Replaced here:
//!
//! - airspeed: the synthetic airspeed, with its sigma (the innovation's scatter learnt while
//!   the pitot was healthy, the reference's sigma, an assumed drift of the wind);
//! - wind: the frozen reference (steady, horizontal) with the airspeed's sigma per axis, no
//!   turbulence (nothing measures the gusts any more);
//! - the AoA's sigma gains the lift model's sensitivity to the airspeed, `C_L ~ 1/V^2`:
//!   `2 (|alpha| + 0.05) sigma_V / V`.
//!
//! On three simulated failures (wenz2016 icing and stuck, excitation disconnect) the AoA
//! RMSE was 0.32-0.52 deg this way against 0.83-1.92 deg from the frozen-wind triangle.

use super::{Source, Sources};
use crate::estimators::{Estimate, Uncertain};
use crate::health::monitor::AirspeedHealth;

/// Replaces the airspeed and wind by the frozen-wind ones when the monitor has a synthetic
/// airspeed; whether it did.
pub(super) fn fly_on_frozen_wind(e: &mut Estimate, health: &AirspeedHealth) -> bool {
    let (Some(va), Some(w)) = (health.synthetic_airspeed_mps, health.reference_wind_ne_mps) else {
        return false;
    };
    e.airspeed_mps = va;
    let horizontal = |value| Uncertain {
        value,
        sigma: va.sigma,
    };
    e.wind_steady_ned_mps = [
        horizontal(w[0]),
        horizontal(w[1]),
        Uncertain {
            value: 0.0,
            sigma: e.wind_steady_ned_mps[2].sigma.max(va.sigma),
        },
    ];
    e.wind_turb_ned_mps = [Uncertain::default(); 3];
    let lift_sensitivity = 2.0 * (e.alpha_rad.value.abs() + 0.05) * va.sigma / va.value.max(1.0);
    e.alpha_rad.sigma = e.alpha_rad.sigma.hypot(lift_sensitivity);
    let chosen = e.sources.unwrap_or_default();
    e.sources = Some(Sources {
        airspeed: Source::FrozenWind,
        wind: Source::FrozenWind,
        ..chosen
    });
    true
}
