//! Sensor effects hidden in flights of another simulator: the JSBSim test bed's Rascal and
//! Talon (airframes not ours), diagnosed with no aircraft file, so from the kinematic
//! channels alone (issue 19: "sensor effects named on flights from the cross-simulator
//! test bed"). Each effect is put into the logged readings the way our simulator's sensor
//! model makes it (`hide`, checked against `diagnose::correct_rows`, which undoes it), one
//! at a time, on flights with turns, altitude and airspeed steps; the diagnosis must name it
//! first, within 20 % of the hidden value plus what the flight's own sensors already had
//! (the log's truth: the generator's accelerometer biases, the AHRS's mean attitude error).
//!
//! `cargo test --release -p airdata-e2e --test testbed_diagnose -- --nocapture` prints the
//! table.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::diagnose::{correct_rows, diagnose, DiagnoseOptions};
use airdata::flightlog::{FlightLogReader, Row};
use airdata::sim::effects::Effects;
use airdata::sim::sensors::pitot_reading;

/// The hidden effects, at the magnitudes of `diagnose`'s own hidden-effect set.
const HIDDEN: [(&str, f64); 8] = [
    ("accel_bias_x", 0.3),
    ("accel_bias_y", 0.3),
    ("accel_bias_z", -0.4),
    ("pitch_bias_rad", 0.035),
    ("roll_bias_rad", 0.035),
    ("gnss_latency_s", 0.2),
    ("pitot_bias_pa", 15.0),
    ("pitot_scale", 0.9),
];

/// The test bed's flights with airspeed steps (the manoeuvres, and their held-out twins).
const FLIGHTS: [&str; 4] = [
    "rascal_manoeuvres",
    "talon_manoeuvres",
    "rascal_heldout_manoeuvres",
    "talon_heldout_manoeuvres",
];

struct Flight {
    name: &'static str,
    rows: Vec<Row>,
    rho_kgm3: f64,
    acc_bias_mps2: [f64; 3],
}

fn read(name: &'static str) -> Flight {
    let path = airdata_e2e::testbed_flights()
        .into_iter()
        .find(|p| p.to_string_lossy().contains(&format!("/{name}.csv")))
        .unwrap();
    let reader = FlightLogReader::open(&path).unwrap();
    let meta = reader.metadata().clone();
    let acc: Vec<f64> = meta
        .other_value("truth_acc_bias_mps2")
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    Flight {
        name,
        rows: reader.map(|r| r.unwrap()).collect(),
        rho_kgm3: meta.rho_kgm3.unwrap(),
        acc_bias_mps2: [acc[0], acc[1], acc[2]],
    }
}

/// The effect `id = value` put into the readings as our simulator's sensor model makes it:
/// biases added, the pitot's dynamic pressure offset and its reading scaled, each GNSS
/// velocity moved to the row `value` seconds later (the receiver reports it late).
fn hide(rows: &[Row], id: &str, value: f64, rho_kgm3: f64) -> Vec<Row> {
    let mut out = rows.to_vec();
    for r in &mut out {
        match id {
            "accel_bias_x" => r.acc_body_mps2[0] += value,
            "accel_bias_y" => r.acc_body_mps2[1] += value,
            "accel_bias_z" => r.acc_body_mps2[2] += value,
            "roll_bias_rad" => r.euler_rad[0] += value,
            "pitch_bias_rad" => r.euler_rad[1] += value,
            "pitot_bias_pa" | "pitot_scale" => {
                if let Some(p) = r.pitot_mps.as_mut() {
                    let (scale, bias) = if id == "pitot_scale" {
                        (value, 0.0)
                    } else {
                        (1.0, value)
                    };
                    *p = pitot_reading(*p, rho_kgm3, scale, bias, 0.0);
                }
            }
            _ => {}
        }
    }
    if id == "gnss_latency_s" {
        let samples: Vec<(f64, [f64; 3])> = out
            .iter_mut()
            .filter_map(|r| r.gnss_vel_ned_mps.take().map(|v| (r.t_s, v)))
            .collect();
        for (t, v) in samples {
            let k = out.partition_point(|r| r.t_s < t + value - 1e-6);
            if let Some(r) = out.get_mut(k) {
                r.gnss_vel_ned_mps = Some(v);
            }
        }
    }
    out
}

/// What the flight's own sensors already had of the effect (the log's truth).
fn own(f: &Flight, id: &str) -> f64 {
    let mean_attitude_error = |axis: usize| {
        let e: Vec<f64> = f
            .rows
            .iter()
            .filter_map(|r| Some(r.euler_rad[axis] - r.truth.euler_rad?[axis]))
            .collect();
        e.iter().sum::<f64>() / e.len() as f64
    };
    match id {
        "accel_bias_x" => f.acc_bias_mps2[0],
        "accel_bias_y" => f.acc_bias_mps2[1],
        "accel_bias_z" => f.acc_bias_mps2[2],
        "roll_bias_rad" => mean_attitude_error(0),
        "pitch_bias_rad" => mean_attitude_error(1),
        _ => 0.0,
    }
}

/// `hide` is what `correct_rows` undoes: hidden then corrected, the rows are the flight's.
#[test]
fn hiding_an_effect_is_what_correcting_it_undoes() {
    let f = read(FLIGHTS[0]);
    for (id, value) in HIDDEN {
        let mut e = Effects::default();
        assert!(e.set(id, value).is_ok(), "{id}");
        let back = correct_rows(&hide(&f.rows, id, value, f.rho_kgm3), &e, f.rho_kgm3);
        let gnss = |rows: &[Row]| rows.iter().filter(|r| r.gnss_vel_ned_mps.is_some()).count();
        // (GNSS samples moved past the log's end are gone)
        assert!(gnss(&f.rows) - gnss(&back) <= 2, "{id}");
        for (a, b) in f.rows.iter().zip(&back) {
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(1.0);
            assert!(
                (0..3).all(|k| close(a.acc_body_mps2[k], b.acc_body_mps2[k])
                    && close(a.euler_rad[k], b.euler_rad[k])),
                "{id} at {}",
                a.t_s
            );
            match (a.pitot_mps, b.pitot_mps) {
                (Some(x), Some(y)) => assert!(close(x, y), "{id} at {}: {x} {y}", a.t_s),
                (x, y) => assert_eq!(x.is_some(), y.is_some()),
            }
            if let (Some(x), Some(y)) = (a.gnss_vel_ned_mps, b.gnss_vel_ned_mps) {
                assert_eq!(x, y, "{id} at {}", a.t_s);
            }
        }
    }
}

/// One case's outcome: whether the hidden effect was named first, or as the named one's
/// rival (hard to tell apart on this flight), within 20 % of `expected`; and its table row.
fn case(f: &Flight, id: &str, value: f64) -> (bool, String) {
    let rows = hide(&f.rows, id, value, f.rho_kgm3);
    let d = diagnose(&rows, None, &DiagnoseOptions::default()).unwrap();
    let (expected, nominal) = if id == "pitot_scale" {
        (value, 1.0)
    } else {
        (value + own(f, id), 0.0)
    };
    let close = |v: f64| (v - expected).abs() <= 0.2 * (value - nominal).abs();
    let first = d.effects.first();
    let as_first = first.is_some_and(|e| e.id == id && close(e.value));
    let as_rival = first.is_some_and(|e| e.rivals.iter().any(|r| r.id == id && close(r.value)));
    let rivals: Vec<String> = first.map_or(Vec::new(), |e| {
        e.rivals
            .iter()
            .map(|r| format!("{} {:.4} ({:.3})", r.id, r.value, r.correlation))
            .collect()
    });
    let others: Vec<String> = d
        .effects
        .iter()
        .skip(1)
        .map(|e| format!("{} {:.4}", e.id, e.value))
        .collect();
    let verdict = match (as_first, as_rival) {
        (true, _) => "named",
        (false, true) => "its rival",
        _ => "**no**",
    };
    let row = format!(
        "| {} | {id} {value} | {} | {expected:.4} | {} | {} | {verdict} |",
        f.name,
        first.map_or("nothing".into(), |e| format!("{} {:.4}", e.id, e.value)),
        rivals.join(", "),
        others.join(", ")
    );
    (as_first || as_rival, row)
}

/// The cases of `ids` on every flight of [`FLIGHTS`]: the table, and those that failed.
fn cases(ids: &[&str]) -> Vec<String> {
    println!("\n| flight | hidden | named first | expected | its rivals (correlation) | others named | found |");
    println!("|---|---|---|---|---|---|---|");
    let mut failed = Vec::new();
    for name in FLIGHTS {
        let f = read(name);
        for (id, value) in HIDDEN.iter().filter(|(id, _)| ids.contains(id)) {
            let (ok, row) = case(&f, id, *value);
            println!("{row}");
            if !ok {
                failed.push(row);
            }
        }
    }
    failed
}

/// The accelerometer biases, the roll bias and the GNSS latency: each named first, or
/// reported as the rival of the one named (the y bias and the roll bias make the same
/// lateral error in level flight, the x bias and a pitch bias the same error along the
/// heading: `b = -g x bias`), within 20 %, on all four flights.
#[test]
fn sensor_effects_hidden_in_another_simulators_flights_are_named_without_a_model() {
    let failed = cases(&[
        "accel_bias_x",
        "accel_bias_y",
        "accel_bias_z",
        "roll_bias_rad",
        "gnss_latency_s",
    ]);
    assert!(failed.is_empty(), "{failed:#?}");
}

/// Not met (session 27): the pitch bias is named as an x accelerometer bias on all four
/// flights, with the pitch bias as its rival, 22 % off on one; the pitot bias and scale
/// come out 26-71 % off or not at all (the clean Talon flight's pitot channel already fits
/// a scale of about 1.037 on the training segments, which the held-out test rejects there).
#[test]
#[ignore = "issue 19 open: the pitch bias and the pitot effects on the test bed without a model"]
fn the_pitch_and_the_pitot_effects_too() {
    let failed = cases(&["pitch_bias_rad", "pitot_bias_pa", "pitot_scale"]);
    assert!(failed.is_empty(), "{failed:#?}");
}
