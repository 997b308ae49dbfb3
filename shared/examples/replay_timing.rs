//! Times the `wenz2016` EKF over a flight log, parsing excluded, the same measurement the
//! NumPy reference (`bench/wenz2016_reference.py`) makes. Used by `bench/run.sh`.
//!
//! `cargo run --release -p airdata --example replay_timing -- FLIGHT.csv`

use airdata::estimators::wenz2016::{Wenz2016, Wenz2016Config};
use airdata::estimators::{AircraftInfo, Estimator, SensorFrame};
use airdata::flightlog::{FlightLogReader, Row};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: replay_timing FLIGHT.csv")?;
    let reader = FlightLogReader::open(&path)?;
    let info = AircraftInfo::from_metadata(reader.metadata());
    let rows: Vec<Row> = reader.collect::<Result<_, _>>()?;
    let frames: Vec<SensorFrame> = rows.iter().map(SensorFrame::from).collect();
    let mut best = f64::INFINITY;
    let mut checksum = 0.0;
    for _ in 0..5 {
        let mut ekf = Wenz2016::new(Wenz2016Config::for_aircraft(&info, false));
        let t0 = Instant::now();
        for f in &frames {
            checksum += ekf.step(f).alpha_rad.value;
        }
        best = best.min(t0.elapsed().as_secs_f64());
    }
    println!(
        "{{\"rows\": {}, \"seconds\": {best}, \"us_per_step\": {}, \"checksum\": {checksum}}}",
        frames.len(),
        best / frames.len() as f64 * 1e6
    );
    Ok(())
}
