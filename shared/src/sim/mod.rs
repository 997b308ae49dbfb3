//! The simulator: a 6-DOF Beard & McLain aircraft with stall blending, Dryden turbulence,
//! a successive-loop-closure autopilot, sensor models and the effect catalog.
pub mod aero;
pub mod autopilot;
pub mod dynamics;
pub mod effects;
pub mod pitot_failure;
pub mod runner;
pub mod scenario;
pub mod sensors;
pub mod wind;

pub use runner::{FlightSummary, SimError, SimOptions, Simulation, TruthSample};
pub use scenario::Scenario;
