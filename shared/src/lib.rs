//! # airdata
//!
//! Air-data estimation for small fixed-wing UAVs from the sensors every such aircraft
//! carries (IMU, GNSS, pitot): wind, airspeed, angle of attack and sideslip.
//!
//! This crate is the library behind the `onboard` and `ground` binaries:
//! - [`flightlog`]: the flight-log CSV format (version 1), streaming reader and writer, and
//!   [`flightlog::AnyLog`], which reads PX4 ULog and ArduPilot DataFlash too ([`aplog`]);
//! - [`aircraft`]: aircraft parameter sets (TOML), three of them built in;
//! - [`frames`]: rotations and the wind triangle (NED world, FRD body);
//! - [`estimators`]: `johansen2015`, `px4_wind`, `wenz2016` (+ lateral extension),
//!   `borup2016`;
//! - [`health`]: airspeed health; so far PX4's airspeed checks as the baseline;
//! - [`keys`]: the Zenoh key space; [`wire`]: the versioned binary encoding of raw frames
//!   and estimates; [`protocol`]: every other message of the two ends (status, node
//!   description, control replies and errors, end of flight), typed and versioned;
//! - [`catalog`]: the effect catalog as one table (and the diagnosis's residual channels),
//!   from which the simulator, the diagnosis and the CLI derive what they need;
//! - [`sim`]: a 6-DOF simulator with Dryden turbulence, an autopilot, sensor models and the
//!   switchable effects of the effect catalog, producing flights with known truth.
//!
//! Conventions: SI units and radians everywhere; names carry frame and unit where
//! ambiguous (`wind_ned_mps`, `r_ned_from_body`).

pub mod aircraft;
pub mod aplog;
pub mod catalog;
pub mod diagnose;
pub mod estimators;
pub mod eval;
pub mod flightlog;
pub mod frames;
pub mod health;
pub mod keys;
pub mod protocol;
pub mod sim;
pub mod wire;
