//! Survey of the diagnosis on clean flights (no hidden effect, the model exact): how often
//! it names an effect anyway, a false alarm. Flights of every built-in flight card with
//! both of our airframes (the X8: `excitation`, `sysid`, `slow_flight`, `wenz2016`; the
//! Aerosonde: `borup2016`, its own pitot-scale step removed), in the scenario's turbulence
//! and, for two of them, in still air, on seeds no test uses (from 300); then every flight
//! of the cross-simulator test bed (`tests/testbed/flights`: JSBSim's Rascal and Talon, no
//! aircraft file, so only the sensor effects are candidates): the clean ones count in the
//! false alarms, those with a pitot scale error print what was named against the scale.
//!
//! `cargo run --release -p airdata --example diag_survey -- [SEEDS_PER_CASE] [FIRST_SEED]`
//! (15 and 300 by default: 105 flights). One JSON line per flight on stdout, then a summary.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::aircraft::Aircraft;
use airdata::diagnose::{diagnose, DiagnoseOptions};
use airdata::flightlog::FlightLogReader;
use airdata::sim::wind::Turbulence;
use airdata::sim::{Scenario, SimOptions, Simulation};
use serde_json::json;
use std::collections::BTreeMap;
use std::time::Instant;

/// (scenario, duration in s, in still air)
const CASES: [(&str, f64, bool); 7] = [
    ("excitation", 600.0, false),
    ("excitation", 600.0, true),
    ("sysid", 600.0, false),
    ("slow_flight", 600.0, false),
    ("wenz2016", 600.0, false),
    ("borup2016", 210.0, false),
    ("borup2016", 210.0, true),
];

fn main() {
    let mut args = std::env::args().skip(1);
    let per_case: u64 = args
        .next()
        .map_or(15, |a| a.parse().expect("seeds per case"));
    let first: u64 = args.next().map_or(300, |a| a.parse().expect("first seed"));
    let mut tally = Tally::default();
    let mut seconds = Vec::new();
    for (scenario, duration_s, still) in CASES {
        let case = format!("{scenario}{}", if still { " still" } else { "" });
        for seed in first..first + per_case {
            let mut sc = Scenario::load(scenario).unwrap();
            sc.effects.clear();
            if still {
                sc.wind.turbulence = Turbulence::None;
            }
            let options = SimOptions {
                seed: Some(seed),
                duration_s: Some(duration_s),
                ..Default::default()
            };
            let rows: Vec<_> = Simulation::new(&sc, &options).unwrap().collect();
            let ac = Aircraft::load(&sc.aircraft).unwrap();
            let t = Instant::now();
            let d = diagnose(&rows, Some(&ac), &DiagnoseOptions::default()).unwrap();
            let s = t.elapsed().as_secs_f64();
            seconds.push(s);
            let named: Vec<(String, f64)> =
                d.effects.iter().map(|f| (f.id.clone(), f.value)).collect();
            tally.clean_flight(&case, &named);
            println!(
                "{}",
                json!({"case": case, "aircraft": sc.aircraft, "seed": seed,
                       "duration_s": duration_s, "named": named, "diagnosis_s": s})
            );
        }
    }
    for (name, rows, scale) in testbed_flights() {
        let t = Instant::now();
        let d = diagnose(&rows, None, &DiagnoseOptions::default()).unwrap();
        let s = t.elapsed().as_secs_f64();
        seconds.push(s);
        let named: Vec<(String, f64)> = d.effects.iter().map(|f| (f.id.clone(), f.value)).collect();
        let hidden = (scale != 1.0).then_some(("pitot_scale", scale));
        if hidden.is_none() {
            tally.clean_flight("testbed (no aircraft file)", &named);
        }
        println!(
            "{}",
            json!({"case": "testbed", "flight": name, "hidden": hidden, "named": named,
                   "diagnosis_s": s})
        );
    }
    seconds.sort_by(f64::total_cmp);
    let Tally {
        flights,
        alarms,
        by_case,
        by_effect,
    } = tally;
    let cases: BTreeMap<String, String> = by_case
        .iter()
        .map(|(k, (n, a))| (k.clone(), format!("{a} of {n}")))
        .collect();
    println!(
        "{}",
        json!({"flights": flights, "false_alarms": alarms,
               "rate": alarms as f64 / flights.max(1) as f64,
               "by_case": cases, "by_effect": by_effect,
               "diagnosis_s_median": seconds.get(seconds.len() / 2),
               "diagnosis_s_max": seconds.last()})
    );
}

/// The false alarms counted: clean flights, those that named something, per case (flights,
/// alarms) and per effect named.
#[derive(Default)]
struct Tally {
    flights: usize,
    alarms: usize,
    by_case: BTreeMap<String, (usize, usize)>,
    by_effect: BTreeMap<String, usize>,
}

impl Tally {
    fn clean_flight(&mut self, case: &str, named: &[(String, f64)]) {
        self.flights += 1;
        let entry = self.by_case.entry(case.to_string()).or_default();
        entry.0 += 1;
        if !named.is_empty() {
            self.alarms += 1;
            entry.1 += 1;
            for (id, _) in named {
                *self.by_effect.entry(id.clone()).or_default() += 1;
            }
        }
    }
}

/// The test bed's flights: name, rows, and the pitot scale the generator applied (its
/// metadata's `truth_pitot_scale`, read here only; 1 on a clean flight).
fn testbed_flights() -> Vec<(String, Vec<airdata::flightlog::Row>, f64)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/testbed/flights");
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".csv.gz"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|p| {
            let reader = FlightLogReader::open(&p).unwrap();
            let scale: f64 = reader
                .metadata()
                .other_value("truth_pitot_scale")
                .map_or(1.0, |v| v.parse().unwrap());
            let rows: Vec<_> = reader.map(|r| r.unwrap()).collect();
            let name = p
                .file_name()
                .unwrap()
                .to_string_lossy()
                .replace(".csv.gz", "");
            (name, rows, scale)
        })
        .collect()
}
