//! Building the estimators a flight can run: [`build_all`] with what is known of the
//! aircraft and its controls, [`build_for`] with the sensor channels a log has.

use super::{borup2016, johansen2015, px4_wind, recommended, wenz2016, AircraftInfo, Estimator};

/// The sensor channels a flight gives the estimators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Channels {
    /// GNSS velocity.
    pub gnss: bool,
    /// Pitot airspeed.
    pub pitot: bool,
    /// Control inputs (surfaces and throttle).
    pub controls: bool,
}

impl Channels {
    /// The channels of a log, from whether it has a column.
    pub fn of_log(has: impl Fn(&str) -> bool) -> Self {
        Self {
            gnss: has("gnss_vn_mps"),
            pitot: has("pitot_mps"),
            controls: has("elevator_rad") && has("throttle"),
        }
    }

    /// What every estimator lacks without GNSS or pitot (each needs both), if anything.
    fn missing(&self) -> Option<&'static str> {
        match (self.gnss, self.pitot) {
            (true, true) => None,
            (false, true) => Some("the log has no GNSS velocity"),
            (true, false) => Some("the log has no pitot airspeed"),
            (false, false) => Some("the log has no GNSS velocity and no pitot airspeed"),
        }
    }
}

/// Builds the estimators that can run on `channels`: every estimator needs GNSS velocity
/// and the pitot; the others come back with the reason they cannot run.
pub fn build_for(
    info: &AircraftInfo,
    channels: Channels,
) -> (
    Vec<Box<dyn Estimator>>,
    std::collections::BTreeMap<String, String>,
) {
    let Some(why) = channels.missing() else {
        return build_all(info, channels.controls);
    };
    let skipped = super::ESTIMATOR_NAMES
        .iter()
        .map(|n| (n.to_string(), why.to_string()))
        .collect();
    (Vec::new(), skipped)
}

/// Builds every estimator that can run with what is known; the others come back with the
/// reason they cannot (e.g. `borup2016` without control inputs or aircraft model).
pub fn build_all(
    info: &AircraftInfo,
    has_controls: bool,
) -> (
    Vec<Box<dyn Estimator>>,
    std::collections::BTreeMap<String, String>,
) {
    let mut ests: Vec<Box<dyn Estimator>> = vec![
        Box::new(johansen2015::Johansen2015::new(Default::default())),
        Box::new(px4_wind::Px4Wind::new(Default::default())),
        Box::new(wenz2016::Wenz2016::new(
            wenz2016::Wenz2016Config::for_aircraft(info, false),
        )),
        Box::new(wenz2016::Wenz2016::new(
            wenz2016::Wenz2016Config::for_aircraft(info, true),
        )),
        Box::new(recommended::Recommended::new(
            recommended::RecommendedConfig::for_aircraft(info),
        )),
    ];
    let mut skipped = std::collections::BTreeMap::new();
    let configs = [
        ("borup2016", borup2016::Borup2016Config::default()),
        (
            "borup2016_accel",
            borup2016::Borup2016Config::accelerometer_aided(),
        ),
    ];
    for (name, cfg) in configs {
        if !has_controls {
            skipped.insert(
                name.to_string(),
                "the log has no control inputs (aileron, elevator, rudder, throttle)".to_string(),
            );
            continue;
        }
        match borup2016::Borup2016::new(info, cfg) {
            Ok(b) => ests.push(Box::new(b)),
            Err(reason) => {
                skipped.insert(name.to_string(), reason.to_string());
            }
        }
    }
    (ests, skipped)
}
