//! Research probe (issue 17): the airspeed monitor and its wind estimator on a log, every
//! 10 s. `cargo run --release -p airdata --example alfa_health_probe -- LOG`
#![allow(clippy::unwrap_used, clippy::expect_used)]
use airdata::estimators::px4_wind::Px4Wind;
use airdata::estimators::{Estimator, SensorFrame};
use airdata::flightlog::FlightLogReader;
use airdata::health::monitor::{AirspeedMonitor, MonitorConfig};

fn main() {
    let path = std::env::args().nth(1).unwrap();
    let mut mon = AirspeedMonitor::new(MonitorConfig::default());
    let mut px4 = Px4Wind::new(Default::default());
    let mut next = 0.0;
    let (mut n_pitot, mut n_gnss) = (0, 0);
    for row in FlightLogReader::open(&path).unwrap() {
        let row = row.unwrap();
        let f = SensorFrame::from(&row);
        n_pitot += usize::from(f.pitot_mps.is_some());
        n_gnss += usize::from(f.gnss_vel_ned_mps.is_some());
        let h = mon.step(&f);
        let w = px4.step(&f);
        if row.t_s >= next {
            next = row.t_s + 10.0;
            println!(
                "t {:7.1} pitot {:?} gnss {:?} px4 {:?} w {:5.2} {:5.2} | {:?} ref {:?} z {:?} n {n_pitot} {n_gnss}",
                row.t_s,
                f.pitot_mps.map(|p| (p * 10.0).round() / 10.0),
                f.gnss_vel_ned_mps.map(|v| (v[0].hypot(v[1]) * 10.0).round() / 10.0),
                w.health,
                w.wind_steady_ned_mps[0].value,
                w.wind_steady_ned_mps[1].value,
                h.state,
                h.reference_wind_ne_mps,
                h.innovation_z.map(|z| (z * 100.0).round() / 100.0),
            );
        }
    }
}
