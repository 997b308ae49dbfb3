//! Our airspeed monitor (`health::monitor`) against PX4's default checks
//! (`health::px4_checks`) on the five simulated pitot failures: when each is caught after
//! the truth's onset, on two airframes from calm air to moderate turbulence; no alarm on the
//! clean flights; and the synthetic airspeed's error 1, 3 and 10 minutes after the onset.
//!
//! The flights are split: the monitor's thresholds were tuned on the first set only; the
//! held-out set (other seeds) is reported and asserted separately.
//!
//! `cargo test --release -p airdata --test airspeed_health -- --nocapture` prints the tables.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::SensorFrame;
use airdata::health::monitor::{AirspeedMonitor, FailReason, MonitorConfig};
use airdata::health::px4_checks::{Px4Check, Px4Checks, Px4ChecksConfig};
use airdata::sim::effects::{EffectSetting, PITOT_FAILURE_IDS};
use airdata::sim::wind::Turbulence;
use airdata::sim::{Scenario, SimOptions, Simulation};

/// The failures' onset: five minutes into the flight, the monitor has learnt (the early
/// table has failures at 120 s, while it is still learning).
const ONSET_S: f64 = 300.0;
/// Onset plus ten minutes and a little.
const DURATION_S: f64 = ONSET_S + 630.0;
/// The onset of the early table, s.
const EARLY_ONSET_S: f64 = 120.0;
/// The synthetic airspeed's windows: the minute ending 1, 3 and 10 minutes after the onset.
const WINDOWS_MIN: [f64; 3] = [1.0, 3.0, 10.0];

/// A test flight: scenario, seed, whether its turbulence is removed, held out of tuning.
#[derive(Debug, Clone, Copy)]
struct Flight {
    scenario: &'static str,
    seed: u64,
    calm: bool,
    held_out: bool,
}

const fn flight(scenario: &'static str, seed: u64, calm: bool, held_out: bool) -> Flight {
    Flight {
        scenario,
        seed,
        calm,
        held_out,
    }
}

/// X8 (wenz2016: MIL-F-8785C from 6 m/s at 6 m; excitation, slow_flight: light) and
/// Aerosonde (borup2016: Dryden moderate), one of them in calm air.
const FLIGHTS: [Flight; 8] = [
    flight("wenz2016", 1, false, false),
    flight("borup2016", 1, false, false),
    flight("excitation", 3, false, false),
    flight("wenz2016", 4, true, false),
    flight("wenz2016", 11, false, true),
    flight("borup2016", 12, false, true),
    flight("slow_flight", 13, false, true),
    flight("borup2016", 14, true, true),
];

/// The failure's value: icing loses half the dynamic pressure a minute, water spikes once a
/// second, the switches are on.
fn value(id: &str) -> &'static str {
    if id == "pitot_icing_per_min" {
        "0.5"
    } else {
        "1"
    }
}

/// What one flight gave.
#[derive(Debug, Default)]
struct Outcome {
    onset_s: Option<f64>,
    ours: Option<(f64, FailReason)>,
    px4: Option<(f64, Px4Check)>,
    /// Per window: sum of squared errors, samples, samples within 2 sigma.
    synthetic: [(f64, u64, u64); 3],
    /// Per window: sum of squared errors of `|v - w_steady|` with the true steady wind (the
    /// floor of any frozen-wind airspeed: the gusts).
    floor: [f64; 3],
}

fn run(f: Flight, failure: Option<&str>) -> Outcome {
    run_from(f, failure, ONSET_S)
}

fn run_from(f: Flight, failure: Option<&str>, onset_s: f64) -> Outcome {
    let mut scenario = Scenario::load(f.scenario).unwrap();
    if f.calm {
        scenario.wind.turbulence = Turbulence::None;
    }
    let effects = failure
        .map(|id| EffectSetting::parse(&format!("{id}={}@{onset_s}", value(id))).unwrap())
        .into_iter()
        .collect();
    let options = SimOptions {
        duration_s: Some(if failure.is_some() {
            onset_s + 630.0
        } else {
            DURATION_S
        }),
        seed: Some(f.seed),
        effects,
        ..Default::default()
    };
    let mut px4 = Px4Checks::new(Px4ChecksConfig::default());
    let mut ours = AirspeedMonitor::new(MonitorConfig::default());
    let mut out = Outcome::default();
    for row in Simulation::new(&scenario, &options).unwrap() {
        if out.onset_s.is_none() && row.truth.pitot_state.is_some_and(|s| s != 0) {
            out.onset_s = Some(row.t_s);
        }
        let frame = SensorFrame::from(&row);
        px4.step(&frame);
        let h = ours.step(&frame);
        let (Some(s), Some(v), Some(t0)) = (
            h.synthetic_airspeed_mps,
            row.truth.airspeed_mps,
            out.onset_s,
        ) else {
            continue;
        };
        let minutes = (row.t_s - t0) / 60.0;
        let floor = gust_floor(&row.truth).unwrap_or(f64::NAN);
        for (k, end) in WINDOWS_MIN.iter().enumerate() {
            if (end - 1.0..*end).contains(&minutes) {
                let e = s.value - v;
                let w = &mut out.synthetic[k];
                *w = (
                    w.0 + e * e,
                    w.1 + 1,
                    w.2 + u64::from(e.abs() <= 2.0 * s.sigma),
                );
                out.floor[k] += floor * floor;
            }
        }
    }
    let h = ours.health();
    out.ours = h.failed_at_s.zip(h.reason);
    out.px4 = px4.status().invalid;
    out
}

/// The error of `|v - w_steady|` from the truth's velocity and steady wind (horizontal).
fn gust_floor(t: &airdata::flightlog::Truth) -> Option<f64> {
    let (v, w, va) = (t.vel_ned_mps?, t.wind_steady_ned_mps?, t.airspeed_mps?);
    Some((v[0] - w[0]).hypot(v[1] - w[1]).hypot(v[2]) - va)
}

fn delay(alarm: Option<f64>, onset: Option<f64>) -> Option<f64> {
    Some(alarm? - onset?)
}

fn cell(d: Option<f64>, why: &str) -> String {
    d.map_or("not detected".into(), |d| format!("{d:.1} s ({why})"))
}

/// Median and worst of delays (`None`: never detected, worse than any time).
fn median_worst(mut d: Vec<Option<f64>>) -> (Option<f64>, Option<f64>) {
    d.sort_by(|a, b| match (a, b) {
        (Some(x), Some(y)) => x.total_cmp(y),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => std::cmp::Ordering::Equal,
    });
    (d[(d.len() - 1) / 2], d.last().copied().flatten())
}

fn fmt(d: Option<f64>) -> String {
    d.map_or("never".into(), |d| format!("{d:.1} s"))
}

/// Detection per failure on one set of flights; returns the problems found.
fn detection_table(flights: &[Flight], label: &str) -> Vec<String> {
    let mut problems = Vec::new();
    println!("\n{label}: detection after the onset\n");
    println!("| failure | flight | ours (reason) | PX4 checks (check) |");
    println!("|---|---|---|---|");
    println!("(an alarm the flight's clean twin also raised, at the same time, counts as none)");
    let mut summary = Vec::new();
    let clean: Vec<(Option<f64>, Option<f64>)> = flights
        .iter()
        .map(|f| {
            let o = run(*f, None);
            (o.ours.map(|a| a.0), o.px4.map(|a| a.0))
        })
        .collect();
    for id in PITOT_FAILURE_IDS {
        let (mut ours, mut px4) = (Vec::new(), Vec::new());
        for (f, clean) in flights.iter().zip(&clean) {
            let o = run(*f, Some(id));
            // an alarm the clean twin raised too (same seed, same time) is no detection
            let detected = |alarm: Option<f64>, twin: Option<f64>| {
                alarm.filter(|t| twin.is_none_or(|t0| *t < t0 - 0.5))
            };
            let d_ours = delay(detected(o.ours.map(|a| a.0), clean.0), o.onset_s);
            let d_px4 = delay(detected(o.px4.map(|a| a.0), clean.1), o.onset_s);
            let calm = if f.calm { " calm" } else { "" };
            println!(
                "| {id} | {} seed {}{calm} | {} | {} |",
                f.scenario,
                f.seed,
                cell(d_ours, o.ours.map_or("", |a| a.1.name())),
                cell(
                    d_px4,
                    &o.px4.map_or(String::new(), |a| format!("{:?}", a.1))
                ),
            );
            if d_ours.is_some_and(|d| d < 0.0) {
                problems.push(format!("{label} {id} {f:?}: our alarm before the onset"));
            }
            ours.push(d_ours);
            px4.push(d_px4);
        }
        let (om, ow) = median_worst(ours);
        let (pm, pw) = median_worst(px4);
        summary.push(format!(
            "| {id} | {} | {} | {} | {} |",
            fmt(om),
            fmt(ow),
            fmt(pm),
            fmt(pw)
        ));
        let beaten = match (om, pm) {
            (Some(o), Some(p)) => o < p,
            (Some(_), None) => true,
            (None, _) => false,
        };
        if !beaten {
            problems.push(format!(
                "{label} {id}: median {om:?} not below PX4's {pm:?}"
            ));
        }
    }
    println!("\n| failure | ours median | ours worst | PX4 median | PX4 worst |");
    println!("|---|---|---|---|---|");
    for s in summary {
        println!("{s}");
    }
    problems
}

#[test]
fn our_monitor_catches_each_failure_sooner_than_px4s_checks() {
    let (tuning, held_out): (Vec<Flight>, Vec<Flight>) = FLIGHTS.iter().partition(|f| !f.held_out);
    let mut problems = detection_table(&tuning, "tuning flights");
    problems.extend(detection_table(&held_out, "held-out flights"));
    assert!(problems.is_empty(), "{problems:#?}");
}

#[test]
fn no_alarm_on_clean_flights() {
    let mut problems = Vec::new();
    println!("\n| clean flight | ours | PX4 checks |");
    println!("|---|---|---|");
    for f in FLIGHTS {
        let o = run(f, None);
        println!("| {f:?} | {:?} | {:?} |", o.ours, o.px4);
        if o.ours.is_some() {
            problems.push(format!("{f:?}: false alarm {:?}", o.ours));
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}

#[test]
fn the_synthetic_airspeed_after_a_failure() {
    println!(
        "\n| failure | flight | RMSE 0-1 min | 2-3 min | 9-10 min | within 2 sigma (all) | \
         gust floor 2-3 min |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut problems = Vec::new();
    for f in FLIGHTS {
        for id in ["pitot_stuck", "pitot_icing_per_min"] {
            let o = run(f, Some(id));
            let rmse = o
                .synthetic
                .map(|(s, n, _)| (n > 0).then(|| (s / n as f64).sqrt()));
            let (inside, n) = o
                .synthetic
                .iter()
                .fold((0, 0), |(i, m), w| (i + w.2, m + w.1));
            let cells = rmse.map(|r| r.map_or("-".into(), |r| format!("{r:.2} m/s")));
            let floor = (o.floor[1] / o.synthetic[1].1.max(1) as f64).sqrt();
            println!(
                "| {id} | {} seed {}{} | {} | {} | {} | {:.0} % | {floor:.2} m/s |",
                f.scenario,
                f.seed,
                if f.calm { " calm" } else { "" },
                cells[0],
                cells[1],
                cells[2],
                100.0 * inside as f64 / n.max(1) as f64
            );
            // the target, 1 m/s after a sudden failure, where the gusts allow it
            // (floor below 1 m/s); a slow one (icing) within 0.5 m/s of the floor;
            // borup2016 (Dryden moderate, sigma_u 2.1 m/s, floor 2.4-3.2 m/s; a straight
            // flight whose 10 % scale step cannot be observed, 2.2 m/s in calm air) within
            // 2.5 m/s of the floor: measured and reported, not met (README)
            let bound = match (f.scenario, id, floor < 1.0) {
                ("borup2016", _, _) => floor + 2.5,
                (_, "pitot_stuck", true) => 1.0,
                (_, _, true) => floor + 0.5,
                (_, _, false) => floor + 1.0,
            };
            if rmse[1].is_none_or(|r| r > bound) {
                problems.push(format!("{id} {f:?}: RMSE at 3 min {:?} > {bound}", rmse[1]));
            }
            if (inside as f64) < 0.85 * n as f64 {
                problems.push(format!("{id} {f:?}: {inside} of {n} within 2 sigma"));
            }
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}

/// Failures 2 minutes into the flight, while the monitor is still learning (no reference
/// wind yet, or too little scatter learnt): what it catches then. Tuning flights.
#[test]
fn failures_while_the_monitor_is_learning() {
    println!(
        "\n| failure (onset {EARLY_ONSET_S} s) | flight | ours (reason) | PX4 checks (check) |"
    );
    println!("|---|---|---|---|");
    let mut problems = Vec::new();
    for f in FLIGHTS.iter().filter(|f| !f.held_out) {
        for id in PITOT_FAILURE_IDS {
            let o = run_from(*f, Some(id), EARLY_ONSET_S);
            let d = delay(o.ours.map(|a| a.0), o.onset_s);
            let p = delay(o.px4.map(|a| a.0), o.onset_s);
            println!(
                "| {id} | {} seed {}{} | {} | {} |",
                f.scenario,
                f.seed,
                if f.calm { " calm" } else { "" },
                cell(d, o.ours.map_or("", |a| a.1.name())),
                cell(p, &o.px4.map_or(String::new(), |a| format!("{:?}", a.1)))
            );
            if d.is_some_and(|d| d < 0.0) {
                problems.push(format!("{id} {f:?}: alarm before the onset"));
            }
            // while learning: PX4's stuck timeout; the collapse once the ground speed is
            // twice the stall speed (before the wind is known), within half a circle
            let bound = match id {
                "pitot_stuck" => 2.5,
                "pitot_disconnect" => 30.0,
                _ => f64::INFINITY,
            };
            if bound.is_finite() && !d.is_some_and(|d| d <= bound) {
                problems.push(format!("{id} {f:?}: {d:?} > {bound} s"));
            }
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}

/// Ten hours of clean simulated flight: 40 flights of 15 minutes over five scenarios, two
/// airframes, seeds 101-108 and turbulence from none to the scenarios' own (moderate):
/// our monitor never declares the pitot failed. PX4's checks' alarms are counted.
#[test]
fn ten_hours_of_clean_flight_and_no_false_alarm() {
    let scenarios = [
        "wenz2016",
        "borup2016",
        "excitation",
        "slow_flight",
        "sysid",
    ];
    let flights: Vec<Flight> = scenarios
        .iter()
        .flat_map(|s| (0..8u64).map(move |k| flight(s, 101 + k, k % 4 == 0, true)))
        .collect();
    assert_eq!(flights.len(), 40);
    let results: Vec<(Flight, Outcome)> = std::thread::scope(|scope| {
        let halves: Vec<_> = flights
            .chunks(flights.len() / 2)
            .map(|chunk| {
                scope.spawn(move || {
                    chunk
                        .iter()
                        .map(|f| (*f, run_from(*f, None, 0.0)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        halves.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    let hours = results.len() as f64 * DURATION_S / 3600.0;
    let ours: Vec<_> = results.iter().filter(|(_, o)| o.ours.is_some()).collect();
    let px4 = results.iter().filter(|(_, o)| o.px4.is_some()).count();
    println!(
        "\n{hours:.1} h of clean flight ({} flights): our monitor {} alarms, PX4's checks {px4}",
        results.len(),
        ours.len()
    );
    for (f, o) in &ours {
        println!("  ours: {f:?} {:?}", o.ours);
    }
    assert!(hours >= 10.0, "{hours} h");
    assert!(ours.is_empty(), "false alarms: {ours:?}");
}

/// A blockage in level flight in turbulence (borup2016: Dryden moderate, the altitude hold
/// keeps the height within the height sensor's noise): the reading follows the GNSS climb
/// rate second to second (`health::blockage`'s climb test), caught within a minute and named
/// a blockage. Seed 1 tuned the test's thresholds, seed 12 was looked at while choosing
/// them, seeds 31-33 were not.
#[test]
fn a_blockage_in_level_flight_is_caught_by_the_climb_rate() {
    let mut problems = Vec::new();
    println!("\n| borup2016 seed | blockage caught after | reason |");
    println!("|---|---|---|");
    for seed in [1, 12, 31, 32, 33] {
        let f = flight("borup2016", seed, false, seed != 1);
        let o = run(f, Some("pitot_blockage"));
        let d = delay(o.ours.map(|a| a.0), o.onset_s);
        let reason = o.ours.map(|a| a.1);
        println!("| {seed} | {} | {reason:?} |", fmt(d));
        if !(d.is_some_and(|d| (0.0..=60.0).contains(&d)) && reason == Some(FailReason::Blocked)) {
            problems.push(format!("seed {seed}: {d:?} {reason:?}"));
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}
