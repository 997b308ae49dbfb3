//! PX4's default airspeed checks (`health::px4_checks`) on simulated pitot failures: when
//! each failure is caught, against the truth's onset, on two airframes in turbulence; and
//! no false alarm before the onset.
//!
//! `cargo test --release -p airdata --test airspeed_health -- --nocapture` prints the table.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::SensorFrame;
use airdata::health::px4_checks::{Px4Check, Px4Checks, Px4ChecksConfig};
use airdata::sim::effects::{EffectSetting, PITOT_FAILURE_IDS};
use airdata::sim::{Scenario, SimOptions, Simulation};

const ONSET_S: f64 = 120.0;

/// The failure's value in the test flights: icing loses half the dynamic pressure a
/// minute, water spikes once a second, the switches are on.
fn value(id: &str) -> &'static str {
    if id == "pitot_icing_per_min" {
        "0.5"
    } else {
        "1"
    }
}

/// When PX4's checks declared the airspeed invalid, and by which check, on a flight of
/// `scenario` with `failure` from [`ONSET_S`]; and the truth's onset.
fn run(scenario: &str, seed: u64, failure: Option<&str>) -> (Option<(f64, Px4Check)>, f64) {
    let scenario = Scenario::load(scenario).unwrap();
    let effects = failure
        .map(|id| EffectSetting::parse(&format!("{id}={}@{ONSET_S}", value(id))).unwrap())
        .into_iter()
        .collect();
    let options = SimOptions {
        duration_s: Some(240.0),
        seed: Some(seed),
        effects,
        ..Default::default()
    };
    let mut checks = Px4Checks::new(Px4ChecksConfig::default());
    let mut onset = f64::NAN;
    for row in Simulation::new(&scenario, &options).unwrap() {
        if onset.is_nan() && row.truth.pitot_state.is_some_and(|s| s != 0) {
            onset = row.t_s;
        }
        checks.step(&SensorFrame::from(&row));
    }
    (checks.status().invalid, onset)
}

#[test]
fn px4_default_checks_on_simulated_pitot_failures() {
    let flights = [
        ("wenz2016", 1),
        ("wenz2016", 2),
        ("borup2016", 1),
        ("excitation", 3),
    ];
    let mut failures = Vec::new();
    println!("| failure | flight | PX4 checks: detected after onset (check) |");
    println!("|---|---|---|");
    for (scenario, seed) in flights {
        let (clean, _) = run(scenario, seed, None);
        println!("| none | {scenario} seed {seed} | {clean:?} |");
        if let Some(alarm) = clean {
            failures.push(format!("{scenario}/{seed}: false alarm {alarm:?}"));
        }
        for id in PITOT_FAILURE_IDS {
            let (invalid, onset) = run(scenario, seed, Some(id));
            assert!((onset - ONSET_S).abs() < 0.011, "{id}: truth onset {onset}");
            let cell = match invalid {
                Some((t, c)) => format!("{:.1} s ({c:?})", t - onset),
                None => "not detected".into(),
            };
            println!("| {id} | {scenario} seed {seed} | {cell} |");
            let delay = invalid.map(|(t, _)| t - onset);
            if delay.is_some_and(|d| d < 0.0) {
                failures.push(format!("{id} {scenario}/{seed}: alarm before the onset"));
            }
            // what PX4's checks must catch by construction: a frozen reading (2 s stuck
            // timeout) and a disconnected tube (the innovation check)
            let bound = match id {
                "pitot_stuck" => 3.5,
                "pitot_disconnect" => 6.0,
                _ => f64::INFINITY,
            };
            if !delay.is_some_and(|d| d <= bound) && bound.is_finite() {
                failures.push(format!("{id} {scenario}/{seed}: {delay:?} > {bound} s"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
