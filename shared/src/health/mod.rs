//! Airspeed health (issue 17): how a failing pitot is told from a working one.
//!
//! - [`monitor`]: our monitor: adaptive checks, the wind triangle against a frozen
//!   reference, a synthetic airspeed after a failure.
//! - [`px4_checks`]: PX4's airspeed validation with its default parameters, the baseline.
//!
//! The failures themselves are simulated by [`crate::sim::pitot_failure`].

mod blockage;
pub mod monitor;
pub mod px4_checks;
mod reference;
mod verdict;
