//! Simulator.
pub mod aero;
pub mod dynamics;
pub mod effects;
