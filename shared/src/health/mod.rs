//! Airspeed health (issue 17): how a failing pitot is told from a working one.
//!
//! - [`px4_checks`]: PX4's airspeed validation with its default parameters, the baseline.
//!
//! The failures themselves are simulated by [`crate::sim::pitot_failure`].

pub mod px4_checks;
