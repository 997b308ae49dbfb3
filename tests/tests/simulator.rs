//! The simulator against independent truth: the wind triangle rebuilt from the logged truth,
//! determinism, the scenarios of the seeds flown as described, the CLI path.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::flightlog::{FlightLogReader, FlightLogWriter, ReaderOptions, Row};
use airdata::frames::{air_data, r_ned_from_body, wrap_pi};
use airdata::sim::{Scenario, SimOptions, Simulation, TruthSample};
use nalgebra::Vector3;

fn fly(name: &str, options: &SimOptions) -> (Vec<Row>, Vec<TruthSample>) {
    let scenario = Scenario::load(name).unwrap();
    let mut sim = Simulation::new(&scenario, options).unwrap();
    let mut rows = Vec::new();
    let mut truth = Vec::new();
    while let Some(row) = sim.next() {
        rows.push(row);
        truth.push(*sim.last_truth().unwrap());
    }
    (rows, truth)
}

#[test]
fn truth_angles_equal_wind_triangle_after_csv_round_trip() {
    let scenario = Scenario::load("borup2016").unwrap();
    let options = SimOptions {
        duration_s: Some(40.0),
        ..Default::default()
    };
    let sim = Simulation::new(&scenario, &options).unwrap();
    let (meta, cols) = (sim.metadata(), sim.columns());
    let mut w = FlightLogWriter::new(Vec::new(), &meta, cols).unwrap();
    for row in sim {
        w.write_row(&row).unwrap();
    }
    let bytes = w.finish().unwrap();
    let reader = FlightLogReader::new(bytes.as_slice(), "sim", ReaderOptions::default()).unwrap();
    let mut n = 0;
    for row in reader {
        let row = row.unwrap();
        let t = row.truth;
        let [roll, pitch, yaw] = t.euler_rad.unwrap();
        let r = r_ned_from_body(roll, pitch, yaw);
        let v = Vector3::from(t.vel_ned_mps.unwrap());
        let w = Vector3::from(t.wind_ned_mps.unwrap());
        let air = air_data(&(r.transpose() * (v - w)));
        assert!(
            (air.alpha_rad - t.alpha_rad.unwrap()).abs() < 1e-9,
            "t={}",
            row.t_s
        );
        assert!(
            (air.beta_rad - t.beta_rad.unwrap()).abs() < 1e-9,
            "t={}",
            row.t_s
        );
        assert!(
            (air.airspeed_mps - t.airspeed_mps.unwrap()).abs() < 1e-9,
            "t={}",
            row.t_s
        );
        n += 1;
    }
    assert_eq!(n, 4001);
}

#[test]
fn deterministic_for_a_seed() {
    let opts = |seed| SimOptions {
        seed: Some(seed),
        duration_s: Some(20.0),
        ..Default::default()
    };
    let (a, _) = fly("wenz2016", &opts(5));
    let (b, _) = fly("wenz2016", &opts(5));
    let (c, _) = fly("wenz2016", &opts(6));
    assert_eq!(a, b);
    assert_ne!(a, c);
}

/// Error statistics of a held quantity over a time window.
fn window_errors(
    truth: &[TruthSample],
    from_s: f64,
    to_s: f64,
    f: impl Fn(&TruthSample) -> f64,
) -> (f64, f64) {
    let e: Vec<f64> = truth
        .iter()
        .filter(|s| s.t_s >= from_s && s.t_s < to_s)
        .map(f)
        .collect();
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    let max = e.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    (rms, max)
}

fn course_error_deg(s: &TruthSample) -> f64 {
    let v = s.state.vel_ned_mps();
    wrap_pi(s.commands.course_rad - v.y.atan2(v.x)).to_degrees()
}

fn check_holds(truth: &[TruthSample], windows: &[(f64, f64)], limits: (f64, f64, f64)) {
    let (alt_lim, course_lim, va_lim) = limits;
    for &(a, b) in windows {
        let (alt_rms, alt_max) = window_errors(truth, a, b, |s| {
            s.commands.altitude_m - s.state.altitude_m()
        });
        let (crs_rms, crs_max) = window_errors(truth, a, b, course_error_deg);
        let (va_rms, va_max) = window_errors(truth, a, b, |s| {
            s.commands.airspeed_mps - s.air.airspeed_mps
        });
        println!(
            "[{a}, {b}) s: altitude rms {alt_rms:.2} max {alt_max:.2} m, course rms {crs_rms:.2} max {crs_max:.2} deg, airspeed rms {va_rms:.2} max {va_max:.2} m/s"
        );
        assert!(
            alt_max < alt_lim,
            "altitude error {alt_max} m in [{a}, {b})"
        );
        assert!(
            crs_rms < course_lim,
            "course error rms {crs_rms} deg in [{a}, {b})"
        );
        assert!(
            va_rms < va_lim,
            "airspeed error rms {va_rms} m/s in [{a}, {b})"
        );
    }
    let alpha_max = truth
        .iter()
        .filter(|s| s.t_s > 5.0)
        .map(|s| s.air.alpha_rad.abs())
        .fold(0.0, f64::max);
    assert!(
        alpha_max < 10f64.to_radians(),
        "|alpha| reached {} deg",
        alpha_max.to_degrees()
    );
}

#[test]
fn wenz2016_flies_as_described() {
    let (_, truth) = fly("wenz2016", &SimOptions::default());
    assert!((truth.last().unwrap().t_s - 900.0).abs() < 1e-9);
    // circling at 150 m, straight at 60 deg, 250 m, course 90 deg (transients excluded)
    check_holds(
        &truth,
        &[
            (60.0, 300.0),
            (340.0, 420.0),
            (480.0, 600.0),
            (640.0, 900.0),
        ],
        (5.0, 3.0, 1.0),
    );
    // one circle per minute: the heading turns 360 deg in 60 s while circling
    let yaw = |t: f64| truth[(t * 100.0) as usize].state.euler_rad()[2];
    let mut turned = 0.0;
    for k in 0..600 {
        let t = 100.0 + k as f64 * 0.1;
        turned += wrap_pi(yaw(t + 0.1) - yaw(t));
    }
    assert!(
        (turned.to_degrees() - 360.0).abs() < 15.0,
        "turned {} deg in 60 s",
        turned.to_degrees()
    );
    // course 60 then 90 deg on the straight legs
    let crs = |t: f64| {
        let v = truth[(t * 100.0) as usize].state.vel_ned_mps();
        v.y.atan2(v.x).to_degrees()
    };
    assert!((crs(400.0) - 60.0).abs() < 5.0);
    assert!((crs(800.0) - 90.0).abs() < 5.0);
}

#[test]
fn borup2016_flies_as_described() {
    let (rows, truth) = fly("borup2016", &SimOptions::default());
    check_holds(
        &truth,
        &[
            (15.0, 30.0),
            (45.0, 90.0),
            (105.0, 120.0),
            (135.0, 150.0),
            (160.0, 180.0),
            (190.0, 210.0),
        ],
        (4.0, 3.0, 1.5),
    );
    // the pitot scale step: gamma = true u_r / pitot goes from 1.0 to 1.1 at 100 s
    let gamma = |from: f64, to: f64| {
        let (mut num, mut den) = (0.0, 0.0);
        for (row, s) in rows.iter().zip(&truth) {
            if let (true, Some(p)) = (row.t_s >= from && row.t_s < to, row.pitot_mps) {
                let u_r = (s.state.r_ned_from_body().transpose()
                    * (s.state.vel_ned_mps() - s.wind_ned_mps))
                    .x;
                num += u_r * p;
                den += p * p;
            }
        }
        num / den
    };
    assert!((gamma(50.0, 100.0) - 1.0).abs() < 0.003);
    assert!((gamma(100.0, 150.0) - 1.1).abs() < 0.003);
}

#[test]
fn cli_sim_writes_a_readable_log_with_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("flight.csv");
    let args = onboard::SimArgs {
        scenario: "wenz2016".into(),
        out: out.clone(),
        seed: Some(3),
        duration: Some(30.0),
        aircraft: None,
        effects: vec![airdata::sim::effects::EffectSetting::parse("pitot_scale=0.9").unwrap()],
        quiet: true,
    };
    let summary = onboard::run_sim(&args).unwrap();
    assert_eq!(summary.samples, 3001);
    let line = summary.to_string();
    assert!(
        line.contains("3001 samples") && line.contains("alpha") && line.contains("airspeed"),
        "{line}"
    );
    let reader = FlightLogReader::open(&out).unwrap();
    let m = reader.metadata().clone();
    assert_eq!(m.aircraft.as_deref(), Some("x8"));
    assert_eq!(m.mass_kg, Some(3.364));
    assert_eq!(m.wing_area_m2, Some(0.75));
    assert!(m.alpha_stall_rad.is_some() && m.wing_span_m.is_some() && m.mean_chord_m.is_some());
    // no hint of the hidden effect in the log
    assert!(!std::fs::read_to_string(&out)
        .unwrap()
        .contains("pitot_scale"));
    let rows: Vec<Row> = reader.collect::<Result<_, _>>().unwrap();
    assert_eq!(rows.len(), 3001);
    // GNSS at 5 Hz, pitot at 50 Hz on a 100 Hz log
    assert_eq!(
        rows.iter().filter(|r| r.gnss_vel_ned_mps.is_some()).count(),
        151
    );
    assert_eq!(rows.iter().filter(|r| r.pitot_mps.is_some()).count(), 1501);
    // the effect is applied: pitot reads 0.9 of the true u_r (noise aside)
    let ratio: f64 = rows
        .iter()
        .filter_map(|r| r.pitot_mps.map(|p| p / r.truth.airspeed_mps.unwrap()))
        .sum::<f64>()
        / 1501.0;
    assert!((ratio - 0.9).abs() < 0.01, "{ratio}");
}

#[test]
fn real_flight_reads_without_error() {
    let reader = FlightLogReader::open(airdata_e2e::alfa_flight()).unwrap();
    assert_eq!(reader.metadata().vehicle.as_deref(), Some("alfa-carbonz"));
    assert!(reader
        .warnings()
        .iter()
        .any(|w| w.contains("ref_wind_n_mps")));
    let rows: Vec<Row> = reader.collect::<Result<_, _>>().unwrap();
    assert!(rows.len() > 1300);
    assert!(rows.iter().filter(|r| r.gnss_vel_ned_mps.is_some()).count() > 400);
    assert!(rows.iter().filter(|r| r.pitot_mps.is_some()).count() > 1000);
    // measured data at low, uneven rates: time strictly increasing (checked by the reader),
    // throttle present and within 0..1 wherever logged
    assert!(rows
        .iter()
        .filter_map(|r| r.throttle)
        .all(|t| (0.0..=1.0).contains(&t)));
    assert!(rows.iter().filter(|r| r.throttle.is_some()).count() > 1000);
}
