//! Helpers shared by the end-to-end tests.

use std::path::PathBuf;

/// The read-only reference material beside the repository (`../shared`).
pub fn reference_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared")
}

/// The real ArduPlane flight in the reference data.
pub fn alfa_flight() -> PathBuf {
    reference_dir().join("data/alfa_carbonz_engine_failure.csv")
}
