//! The candidate effects a diagnosis can name, and the smallest value of each worth naming.

use super::*;
use crate::catalog::{effect, Residual, CATALOG};

/// A candidate effect: a named, physically parameterised change to the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Catalog ID.
    pub id: &'static str,
    /// Value of the nominal model.
    pub nominal: f64,
    /// Finite-difference step.
    pub step: f64,
    /// Physical range of the value.
    pub range: (f64, f64),
    /// Needs the aircraft model and the control inputs.
    pub aerodynamic: bool,
    /// Channels it shows in.
    pub channels: &'static [Residual],
    /// Smallest departure from nominal worth naming (the diagnosis's resolution: a
    /// statistically clear but smaller value is reported among the candidates, not named).
    pub min_effect: f64,
    /// Starting values tried first, `(from, to, step)`, where the cost is not convex in the
    /// value (the fit starts from the best of them).
    pub start_grid: Option<(f64, f64, f64)>,
    /// Fitted and judged on the GNSS channels alone, then held at that value.
    pub gnss_only: bool,
}

impl Candidate {
    /// The starting values of [`Candidate::start_grid`].
    pub(super) fn grid(&self) -> Option<Vec<f64>> {
        let (from, to, step) = self.start_grid?;
        let n = ((to - from) / step + 1e-9).floor() as usize;
        Some((0..=n).map(|k| from + step * k as f64).collect())
    }
}

/// Every candidate the diagnosis fits: the catalog's effects that show in a residual
/// channel ([`crate::catalog::CATALOG`]), the stall angle's nominal value from the aircraft.
pub fn candidates(aircraft: Option<&Aircraft>) -> Vec<Candidate> {
    CATALOG
        .iter()
        .filter(|e| !e.shows_in.is_empty())
        .map(|e| Candidate {
            id: e.id,
            nominal: match (e.from_aircraft, aircraft) {
                (true, Some(a)) => a.aero.stall_alpha0_rad,
                _ => e.nominal,
            },
            step: e.fd_step,
            range: e.search,
            aerodynamic: e.aerodynamic,
            channels: e.shows_in,
            min_effect: e.resolution,
            start_grid: e.start_grid,
            gnss_only: e.gnss_only,
        })
        .collect()
}

/// Smallest departure from nominal that the diagnosis names, per effect (the catalog's
/// resolution).
pub fn min_effect(id: &str) -> f64 {
    effect(id).map_or(0.0, |e| e.resolution)
}
