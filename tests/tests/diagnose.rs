//! `ground diagnose` on flights where an effect is hidden: simulated flights of the
//! `excitation` scenario with one catalog effect on (flight log only, no hint), diagnosed
//! against the nominal model; clean flights; two effects at once; and the real ALFA flight
//! (an independent source) with a hidden sensor effect.
//!
//! The README's test command runs a representative part (clean flights, a hidden mass, a
//! pitch-rate lift error in still air, the real flight, `ground diagnose` end to end); the
//! whole set, with the slow-flight and stall cases, runs with `--features airdata-e2e/long`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::aircraft::Aircraft;
use airdata::diagnose::{diagnose, DiagnoseOptions, Diagnosis, FoundEffect};
use airdata::flightlog::{FlightLogReader, Row};
use airdata::sim::effects::EffectSetting;
use airdata::sim::wind::Turbulence;
use airdata::sim::{Scenario, SimOptions, Simulation};
use std::collections::BTreeMap;

fn fly(scenario: &str, seed: u64, effects: &[(&str, f64)], duration_s: f64) -> Vec<Row> {
    fly_in(
        &Scenario::load(scenario).unwrap(),
        seed,
        effects,
        duration_s,
    )
}

fn fly_in(sc: &Scenario, seed: u64, effects: &[(&str, f64)], duration_s: f64) -> Vec<Row> {
    let options = SimOptions {
        seed: Some(seed),
        duration_s: Some(duration_s),
        effects: effects
            .iter()
            .map(|(id, v)| EffectSetting {
                id: id.to_string(),
                value: *v,
                from_t_s: 0.0,
            })
            .collect(),
        ..Default::default()
    };
    Simulation::new(sc, &options).unwrap().collect()
}

fn run(rows: &[Row], aircraft: &str) -> Diagnosis {
    let ac = Aircraft::load(aircraft).unwrap();
    diagnose(rows, Some(&ac), &DiagnoseOptions::default()).unwrap()
}

/// The effects a diagnosis names, with their values.
fn named(d: &Diagnosis) -> Vec<(&str, f64)> {
    d.effects.iter().map(|e| (e.id.as_str(), e.value)).collect()
}

/// Effects at a realistic magnitude, with the nominal value they are measured against.
const HIDDEN: [(&str, f64, f64); 6] = [
    ("pitot_scale", 0.9, 1.0),
    ("pitot_bias_pa", 15.0, 0.0),
    ("gnss_latency_s", 0.2, 0.0),
    ("accel_bias_x", 0.3, 0.0),
    ("accel_bias_z", -0.4, 0.0),
    ("pitch_bias_rad", 0.035, 0.0),
];

/// Diagnoses one `excitation` flight per (effect, seed); returns what went wrong.
fn check(cases: &[(&str, f64, f64, u64)]) -> Vec<String> {
    check_on("excitation", 600.0, cases)
}

/// The named effect's affected channel: of its channels, the one where the flight's
/// residual RMS stands highest above the floor. The floor is the nominal model's residual
/// RMS on the same flight without the effect (same seed: the same sensor noise and
/// turbulence), what even an exact model leaves; the part of the RMS above it is
/// `sqrt(rms^2 - floor^2)` (the effect and the noise are independent, so their mean squares
/// add).
fn affected_channel(f: &FoundEffect, floor: &BTreeMap<String, f64>) -> String {
    f.rms_before
        .iter()
        .filter_map(|(ch, b)| Some((b / floor.get(ch)?, ch)))
        .max_by(|x, y| x.0.total_cmp(&y.0))
        .map(|x| x.1.clone())
        .unwrap_or_default()
}

/// Raw RMS of channel `ch` over the epochs whose flight condition satisfies `pred`, with
/// the residuals `before` or after.
fn rms_where(
    d: &Diagnosis,
    ch: &str,
    before: bool,
    pred: impl Fn(&airdata::diagnose::Condition) -> bool,
) -> f64 {
    let c = airdata::diagnose::CHANNELS
        .iter()
        .position(|n| *n == ch)
        .unwrap();
    let s = &d.series;
    let rs = if before { &s.before } else { &s.after };
    let x: Vec<f64> = (0..s.t_s.len())
        .filter(|&k| pred(&s.condition[k]))
        .map(|k| rs[k][c])
        .filter(|v| v.is_finite())
        .collect();
    assert!(x.len() > 20, "{} epochs", x.len());
    (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
}

/// A flight condition where an effect acts, and the channel it shows in there.
struct Region {
    what: &'static str,
    channel: &'static str,
    pred: fn(&airdata::diagnose::Condition) -> bool,
}

/// Where a pitch-rate lift error acts: the epochs with a pitch rate above 10 deg/s (the
/// elevator inputs, 4 % of a `sysid` flight; elsewhere the term is a fraction of a percent
/// of the lift, and over the whole flight the clean flight's RMS is 70 % of the channel's),
/// on the x specific force (the AoA residual carries the wind triangle's gusts).
const FAST_PITCH: Region = Region {
    what: "pitch rate above 10 deg/s",
    channel: "acc_x",
    pred: |c| c.pitch_rate_dps.abs() > 10.0,
};

/// The same on a scenario: on the affected channel the residual RMS must fall by at least
/// half, or, where the floor is more than half of it, the RMS above the floor (what the
/// missing effect adds to the turbulence and sensor noise) must (see [`check_where`]).
fn check_on(scenario: &str, duration_s: f64, cases: &[(&str, f64, f64, u64)]) -> Vec<String> {
    check_in(&Scenario::load(scenario).unwrap(), duration_s, cases)
}

/// The same on a scenario given as such.
fn check_in(sc: &Scenario, duration_s: f64, cases: &[(&str, f64, f64, u64)]) -> Vec<String> {
    check_where(sc, duration_s, cases, None)
}

/// The same, with the RMS taken where the effect acts when `region` is given (raw RMS of
/// the epochs in that condition, and the clean flight's in the same condition as floor).
/// The RMS must fall by at least half; where the floor is more than half the RMS before
/// (no model could halve it), the RMS above the floor must.
fn check_where(
    sc: &Scenario,
    duration_s: f64,
    cases: &[(&str, f64, f64, u64)],
    region: Option<&Region>,
) -> Vec<String> {
    let scenario = &sc.name;
    let mut failures = Vec::new();
    let ac = Aircraft::load("x8").unwrap();
    for (id, value, nominal, seed) in cases {
        let rows = fly_in(sc, *seed, &[(id, *value)], duration_s);
        let d = run(&rows, "x8");
        let named: Vec<&str> = d.effects.iter().map(|e| e.id.as_str()).collect();
        let first = d.effects.first();
        let line = format!(
            "{scenario}: {id}={value} seed {seed}: named {named:?}, value {:?}",
            first.map(|e| (e.value, e.sigma))
        );
        eprintln!("{line}");
        let Some(f) = first.filter(|f| f.id == *id) else {
            failures.push(line);
            continue;
        };
        // the effect is on from the start: no onset
        if let Some(t) = f.onset_s {
            failures.push(format!("{line}: named with an onset at {t} s"));
        }
        let err = (f.value - value).abs() / (value - nominal).abs();
        let clean = diagnose(
            &fly_in(sc, *seed, &[], duration_s),
            Some(&ac),
            &DiagnoseOptions {
                max_effects: 0,
                ..Default::default()
            },
        )
        .unwrap();
        let (ch, before, after, floor) = match region {
            Some(r) => (
                format!("{} ({})", r.channel, r.what),
                rms_where(&d, r.channel, true, r.pred),
                rms_where(&d, r.channel, false, r.pred),
                rms_where(&clean, r.channel, true, r.pred),
            ),
            None => {
                let fl = &clean.residual_rms_before;
                let ch = affected_channel(f, fl);
                let get = |m: &BTreeMap<String, f64>| *m.get(&ch).unwrap_or(&f64::NAN);
                let v = (get(&f.rms_before), get(&f.rms_after), get(fl));
                (ch, v.0, v.1, v.2)
            }
        };
        let ratio = before / after;
        let above = |x: f64| (x * x - floor * floor).max(0.0).sqrt();
        let left = above(after) / above(before).max(1e-300);
        let halvable = floor <= 0.5 * before;
        eprintln!(
            "    value error {:.1} % of the effect; {ch}: RMS {before:.4} -> {after:.4} (ratio {ratio:.2}), clean flight {floor:.4}: {:.0} % of the RMS above it left{}",
            err * 100.0,
            left * 100.0,
            if halvable { "" } else { " (the clean flight's RMS is more than half: the RMS above it is judged)" }
        );
        if err > 0.2 || (halvable && ratio < 2.0) || left > 0.5 {
            failures.push(format!(
                "{line}: value error {err:.3}; {ch}: RMS ratio {ratio:.2}, {:.0} % above the clean flight's left",
                left * 100.0
            ));
        }
    }
    failures
}

#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn each_hidden_sensor_effect_is_named_first_with_its_value() {
    let cases: Vec<(&str, f64, f64, u64)> = HIDDEN
        .iter()
        .flat_map(|h| [h, h])
        .enumerate()
        .map(|(k, (id, v, n))| (*id, *v, *n, 11 + k as u64))
        .collect();
    let failures = check(&cases);
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn aerodynamic_and_lateral_effects_are_named_first_with_their_value() {
    let failures = check(&[
        ("drag_scale", 1.3, 1.0, 61),
        ("thrust_scale", 0.85, 1.0, 62),
        ("cy_beta", -0.3, 0.0, 64),
        ("roll_bias_rad", 0.035, 0.0, 65),
        ("accel_bias_y", 0.3, 0.0, 66),
    ]);
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Lift effects are named first with their value. They show in the x specific force (the
/// AoA residual is dominated by the vertical gusts: 0.5 deg of the 0.5 deg RMS), whose
/// floor is the accelerometer's noise averaged over the epoch's instants.
#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn lift_effects_are_named_first_with_their_value() {
    let failures = check_on(
        "excitation",
        600.0,
        &[
            ("lift_scale", 0.9, 1.0, 71),
            ("cl_delta_e", 0.3, 0.0, 72),
            ("lift_scale", 0.85, 1.0, 73),
        ],
    );
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A second scenario (the seed-001 flight: take-off, circles at constant airspeed, moderate
/// turbulence 6 m/s at 6 m): effects its flight makes observable, and a clean flight.
#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn effects_are_named_on_the_wenz2016_flight_and_a_clean_one_names_nothing() {
    let failures = check_on(
        "wenz2016",
        900.0,
        &[
            ("accel_bias_z", -0.4, 0.0, 82),
            ("gnss_latency_s", 0.2, 0.0, 83),
            ("thrust_scale", 0.85, 1.0, 85),
            ("accel_bias_y", 0.3, 0.0, 86),
        ],
    );
    let clean = run(&fly("wenz2016", 84, &[], 900.0), "x8");
    let named = named(&clean);
    assert!(
        failures.is_empty() && named.is_empty(),
        "{failures:#?}; clean flight named {named:?}"
    );
}

/// A third scenario, slow flight towards the stall (airspeed down to 10.5 m/s, AoA up to
/// 12 deg): a lift loss and a payload mass named first with their value; a clean flight
/// names nothing.
#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn lift_and_mass_are_named_in_slow_flight_and_a_clean_one_names_nothing() {
    let failures = check_on(
        "slow_flight",
        600.0,
        &[
            ("lift_scale", 0.9, 1.0, 103),
            ("mass_scale", 1.15, 1.0, 104),
        ],
    );
    let clean = run(&fly("slow_flight", 105, &[], 600.0), "x8");
    let named = named(&clean);
    assert!(
        failures.is_empty() && named.is_empty(),
        "{failures:#?}; clean flight named {named:?}"
    );
}

/// Drag, a roll misalignment and side force in slow flight: the effects of the excitation
/// card on a second scenario.
#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn drag_roll_bias_and_side_force_are_named_in_slow_flight() {
    let failures = check_on(
        "slow_flight",
        600.0,
        &[
            ("drag_scale", 1.3, 1.0, 106),
            ("roll_bias_rad", 0.035, 0.0, 107),
            ("cy_beta", -0.3, 0.0, 108),
        ],
    );
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A fourth scenario, the excitation card with 3-2-1-1 elevator inputs (`sysid`): the
/// pitch-rate lift derivative is named first with its value, on two seeds (the RMS judged
/// where the term acts, [`FAST_PITCH`]), an elevator lift error too; a clean flight names
/// nothing.
#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn a_pitch_rate_lift_error_is_named_with_elevator_inputs() {
    let mut failures = check_where(
        &Scenario::load("sysid").unwrap(),
        600.0,
        &[("cl_q", 10.0, 0.0, 111), ("cl_q", 10.0, 0.0, 112)],
        Some(&FAST_PITCH),
    );
    failures.extend(check_on("sysid", 600.0, &[("cl_delta_e", 0.3, 0.0, 114)]));
    let clean = run(&fly("sysid", 113, &[], 600.0), "x8");
    let named = named(&clean);
    assert!(
        failures.is_empty() && named.is_empty(),
        "{failures:#?}; clean flight named {named:?}"
    );
}

/// An earlier stall in slow flight: the aircraft departs into a deep stall (mean AoA 15 deg)
/// and stays there; the stall angle is named first with its value (the residual RMS falls
/// by far more than half: a stalled flight is nothing like the nominal model's).
#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn an_earlier_stall_is_named_first_in_slow_flight() {
    for seed in [101, 102] {
        let rows = fly("slow_flight", seed, &[("stall_alpha0_rad", 0.18)], 600.0);
        let d = run(&rows, "x8");
        let named = named(&d);
        eprintln!("slow_flight: stall_alpha0_rad=0.18 seed {seed}: named {named:?}");
        assert_eq!(
            named.first().map(|n| n.0),
            Some("stall_alpha0_rad"),
            "{named:?}"
        );
        let f = &d.effects[0];
        // within 20 % of the value (the criterion). It comes out 0.161 (seed 101)
        // and 0.174 (102), with a fitted sigma of 0.001: a bias of the stall fit, the same
        // with the true angles making the airspeed (0.160, 0.166), so not of the airspeed
        assert!((f.value - 0.18).abs() < 0.2 * 0.18, "{}", f.value);
        let ratio = f
            .rms_before
            .iter()
            .filter_map(|(ch, b)| f.rms_after.get(ch).map(|a| b / a))
            .fold(0.0, f64::max);
        assert!(ratio > 2.0, "{ratio}");
    }
}

/// The same card in still air (a calm morning, as identification flights are flown). In
/// turbulence the gusts drive pitch rates that correlate with the AoA the wind triangle
/// misses, which biases `cl_q` low through the `acc_z` channel (9.27 on seed 112); without
/// them the fit is within a few percent of the hidden value.
#[test]
fn a_pitch_rate_lift_error_is_named_in_still_air() {
    let mut sc = Scenario::load("sysid").unwrap();
    sc.wind.turbulence = Turbulence::None;
    sc.name = "sysid, still air".into();
    let failures = check_where(
        &sc,
        600.0,
        &[("cl_q", 10.0, 0.0, 112), ("cl_q", 10.0, 0.0, 113)],
        Some(&FAST_PITCH),
    );
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
#[ignore = "issue 6 open: on wenz2016 (one airspeed) drag_scale=1.3 is named first, but later rounds name lift_scale and cl_delta_e and the refit of all three moves the drag value to 1.03: at one airspeed lift and drag effects are not separable"]
fn a_drag_scale_on_the_wenz2016_flight() {
    let failures = check_on("wenz2016", 900.0, &[("drag_scale", 1.3, 1.0, 81)]);
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A payload mass on the excitation card.
#[test]
fn a_hidden_payload_mass_is_named_with_its_value() {
    let failures = check(&[("mass_scale", 1.15, 1.0, 63)]);
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn clean_flights_name_nothing() {
    for seed in [21, 22, 23] {
        let rows = fly("excitation", seed, &[], 600.0);
        let d = run(&rows, "x8");
        assert!(
            d.effects.is_empty(),
            "seed {seed}: {:?}",
            d.effects
                .iter()
                .map(|e| (&e.id, e.value))
                .collect::<Vec<_>>()
        );
    }
}

/// Clean `borup2016` flights (the Aerosonde in moderate Dryden turbulence, its scenario's
/// pitot-scale step removed) name nothing: seed 39 was diagnosed with `drag_scale` 0.84, and
/// seeds 300-304 with 0.73-0.78, while the model's airspeed took the wind triangle's angles
/// (without the gusts') to turn the pitot's body-x reading into the airspeed.
#[test]
fn clean_flights_in_moderate_turbulence_name_nothing() {
    let mut sc = Scenario::load("borup2016").unwrap();
    sc.effects.clear();
    for seed in [39, 40, 41] {
        let d = run(&fly_in(&sc, seed, &[], 210.0), "aerosonde");
        assert!(d.effects.is_empty(), "seed {seed}: {:?}", named(&d));
    }
}

/// A pitot scale and a pitch bias at once on `borup2016` (one airspeed but for 30 s, one
/// course change: the pitot channel alone cannot tell the scale from a bias or from the
/// segments' winds): both named with their values, the scale first. Seed 37 named a 15 Pa
/// pitot bias first, the scale third; after the airspeed fix, a 55 Pa bias alone, until the
/// pitot effects were judged on the air-data channels they change through the airspeed.
#[test]
fn a_pitot_scale_and_a_pitch_bias_are_told_from_a_pitot_bias() {
    let mut sc = Scenario::load("borup2016").unwrap();
    sc.effects.clear();
    let hidden = [("pitot_scale", 1.06), ("pitch_bias_rad", 0.026)];
    for seed in [37, 38] {
        let d = run(&fly_in(&sc, seed, &hidden, 210.0), "aerosonde");
        let named = named(&d);
        eprintln!("borup2016 seed {seed}: named {named:?}");
        assert_eq!(
            named.iter().map(|n| n.0).collect::<Vec<_>>(),
            ["pitot_scale", "pitch_bias_rad"],
            "seed {seed}"
        );
        assert!((named[0].1 - 1.06).abs() < 0.2 * 0.06, "{named:?}");
        assert!((named[1].1 - 0.026).abs() < 0.2 * 0.026, "{named:?}");
        // effects present from the start have no onset
        assert!(d.effects.iter().all(|f| f.onset_s.is_none()), "seed {seed}");
    }
}

/// The `borup2016` scenario's own pitot-scale step (gamma 1.0 -> 1.1 at 100 s: the
/// catalog's `pitot_scale` 1/1.1 from then on) is named with its onset within 5 s and its
/// value after the onset within 20 % of the step; before onsets, it was named as a constant
/// `pitot_scale` of about 0.95. Seed 1 is the scenario's; 44 and 45 were never looked at
/// before this test ran.
#[test]
fn a_pitot_scale_step_is_named_with_its_onset() {
    let sc = Scenario::load("borup2016").unwrap();
    let k = 1.0 / 1.1;
    for seed in [1, 44, 45] {
        let d = run(&fly_in(&sc, seed, &[], 210.0), "aerosonde");
        let found: Vec<_> = d
            .effects
            .iter()
            .map(|f| (f.id.as_str(), f.value, f.onset_s))
            .collect();
        eprintln!("borup2016 seed {seed}: {found:?}");
        let f = &d.effects[0];
        assert_eq!(f.id, "pitot_scale", "seed {seed}: {found:?}");
        let onset = f.onset_s.expect("an onset");
        assert!((onset - 100.0).abs() <= 5.0, "seed {seed}: onset {onset}");
        assert!(
            (f.value - k).abs() < 0.2 * (1.0 - k),
            "seed {seed}: {}",
            f.value
        );
        let (a, b) = f.onset_range_s.expect("a range");
        assert!(
            a <= onset && onset <= b && b - a < 20.0,
            "seed {seed}: {a}..{b}"
        );
    }
}

/// A step on another flight, at another time and of another size: the `excitation`
/// scenario's pitot scale 0.93 from 170 s (seeds and onset chosen after the scan was
/// written, never tuned on); and a constant effect gets no onset.
#[test]
fn a_step_on_another_flight_is_named_with_its_onset_and_a_constant_gets_none() {
    let sc = Scenario::load("excitation").unwrap();
    let step = EffectSetting::parse("pitot_scale=0.93@170").unwrap();
    for seed in [46, 47] {
        let options = SimOptions {
            seed: Some(seed),
            duration_s: Some(300.0),
            effects: vec![step.clone()],
            ..Default::default()
        };
        let rows: Vec<Row> = Simulation::new(&sc, &options).unwrap().collect();
        let d = run(&rows, &sc.aircraft);
        let f = &d.effects[0];
        eprintln!(
            "excitation seed {seed}: {} {} {:?}",
            f.id, f.value, f.onset_s
        );
        assert_eq!(f.id, "pitot_scale", "seed {seed}");
        let onset = f.onset_s.expect("an onset");
        assert!((onset - 170.0).abs() <= 5.0, "seed {seed}: onset {onset}");
        assert!(
            (f.value - 0.93).abs() < 0.2 * 0.07,
            "seed {seed}: {}",
            f.value
        );
    }
    let d = run(
        &fly("excitation", 48, &[("pitot_scale", 0.93)], 300.0),
        &sc.aircraft,
    );
    let f = &d.effects[0];
    assert_eq!(
        (f.id.as_str(), f.onset_s),
        ("pitot_scale", None),
        "{}",
        f.value
    );
}

#[test]
#[cfg_attr(
    not(feature = "long"),
    ignore = "long: cargo test --release --workspace --locked --features airdata-e2e/long --test diagnose"
)]
fn two_effects_at_once_are_both_named() {
    let rows = fly(
        "excitation",
        31,
        &[("pitot_scale", 1.1), ("accel_bias_z", 0.4)],
        600.0,
    );
    let d = run(&rows, "x8");
    let named: Vec<&str> = d.effects.iter().map(|e| e.id.as_str()).collect();
    assert!(
        named.contains(&"pitot_scale") && named.contains(&"accel_bias_z"),
        "{named:?}"
    );
}

/// The real ALFA flight (ArduPlane, an independent source, no aircraft model) with a z
/// accelerometer bias of 0.4 m/s^2 hidden in the log: named first, and its value, less what
/// the flight as flown already shows on that axis (its own fitted offset), within 20 %.
#[test]
fn a_real_flight_with_a_hidden_accelerometer_bias() {
    let read = || -> Vec<Row> {
        FlightLogReader::open(airdata_e2e::alfa_flight())
            .unwrap()
            .map(|r| r.unwrap())
            .collect()
    };
    let base = diagnose(&read(), None, &DiagnoseOptions::default()).unwrap();
    let own = base
        .candidates
        .iter()
        .find(|c| c.round == 0 && c.id == "accel_bias_z")
        .map(|c| c.value)
        .expect("accel_bias_z fitted");
    let mut rows = read();
    for r in &mut rows {
        r.acc_body_mps2[2] += 0.4;
    }
    let d = diagnose(&rows, None, &DiagnoseOptions::default()).unwrap();
    let named = named(&d);
    eprintln!("ALFA with accel_bias_z +0.4: own offset {own:.3}, named {named:?}");
    let f = d.effects.first().expect("an effect named");
    assert_eq!(f.id, "accel_bias_z", "{named:?}");
    let hidden = f.value - own;
    assert!(
        (hidden - 0.4).abs() < 0.2 * 0.4,
        "{} - {own} = {hidden}",
        f.value
    );
}

#[test]
#[ignore = "issue 6 open: on the real ALFA flight (132 s, no aircraft model) a pitch bias plus an x accelerometer bias explains the hidden pitot scale as well as the pitot scale does"]
fn a_real_flight_with_a_hidden_pitot_scale() {
    let read = || -> Vec<Row> {
        FlightLogReader::open(airdata_e2e::alfa_flight())
            .unwrap()
            .map(|r| r.unwrap())
            .collect()
    };
    let base = diagnose(&read(), None, &DiagnoseOptions::default()).unwrap();
    let k0 = base
        .effects
        .iter()
        .find(|e| e.id == "pitot_scale")
        .map_or(1.0, |e| e.value);
    let mut rows = read();
    for r in &mut rows {
        if let Some(p) = r.pitot_mps.as_mut() {
            *p *= 1.15;
        }
    }
    let d = diagnose(&rows, None, &DiagnoseOptions::default()).unwrap();
    eprintln!(
        "ALFA: as flown {:?}; with pitot x1.15 {:?}",
        base.effects
            .iter()
            .map(|e| (&e.id, e.value))
            .collect::<Vec<_>>(),
        d.effects
            .iter()
            .map(|e| (&e.id, e.value))
            .collect::<Vec<_>>()
    );
    let f = d
        .effects
        .iter()
        .find(|e| e.id == "pitot_scale")
        .expect("pitot_scale named");
    let ratio = f.value / k0;
    assert!((ratio - 1.15).abs() < 0.03, "{} / {k0} = {ratio}", f.value);
}

/// `ground diagnose` end to end on a log file with two hidden effects: both named, the
/// corrected aircraft file written and loadable with both corrections, report, plots,
/// JSON and Rerun recording in `--out`, and the model-based observer's AoA and wind errors against the log's
/// truth at least halved by the corrected model; a too-short log is an error saying so.
/// The test bed's pitot scale errors (JSBSim's Rascal and Talon, no aircraft file, the
/// pitot reading `scale x u_r`): at their nearly constant airspeed a scale and a bias make
/// the same offset, so the diagnosis must not name one with confidence. Whichever is
/// named, the other is reported as its rival, with the true scale (within 20 % of the
/// error) on one of the two, the airspeed as what separates them and this flight's
/// airspeed range. Session 20 named a pitot bias alone on all four.
#[test]
fn a_confounded_pitot_scale_and_bias_are_reported_as_rivals_on_the_test_bed() {
    for p in airdata_e2e::testbed_flights()
        .into_iter()
        .filter(|p| p.to_string_lossy().contains("_pitot_"))
    {
        let reader = FlightLogReader::open(&p).unwrap();
        let truth: f64 = reader
            .metadata()
            .other_value("truth_pitot_scale")
            .map(|v| v.parse().unwrap())
            .unwrap();
        let rows: Vec<Row> = reader.map(|r| r.unwrap()).collect();
        let d = diagnose(&rows, None, &DiagnoseOptions::default()).unwrap();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        let f = d
            .effects
            .first()
            .unwrap_or_else(|| panic!("{name}: nothing named"));
        eprintln!("{name}: {} {:.4} rivals {:?}", f.id, f.value, f.rivals);
        let pair = ["pitot_bias_pa", "pitot_scale"];
        assert!(pair.contains(&f.id.as_str()), "{name}: {}", f.id);
        let other = if f.id == pair[0] { pair[1] } else { pair[0] };
        let r = f.rivals.iter().find(|r| r.id == other);
        let r = r.unwrap_or_else(|| panic!("{name}: no {other} rival: {:?}", f.rivals));
        let scale = if f.id == "pitot_scale" {
            f.value
        } else {
            r.value
        };
        eprintln!("{name}: scale {scale:.4} for {truth}");
        assert!(
            r.separated_by.contains("airspeed"),
            "{name}: {}",
            r.separated_by
        );
        let (cond, lo, hi) = r.condition_range.clone().expect("a range");
        assert!(
            cond == "airspeed_mps" && 10.0 < lo && lo < hi && hi < 40.0,
            "{name}: {cond} {lo} {hi}"
        );
        assert!(r.correlation.abs() >= 0.9, "{name}: {}", r.correlation);
    }
}

#[test]
fn ground_diagnose_writes_the_corrected_model_and_the_estimators_improve() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("flight.csv");
    onboard::run_sim(&onboard::SimArgs {
        scenario: "excitation".into(),
        out: log.clone(),
        seed: Some(91),
        duration: None,
        aircraft: None,
        effects: vec![
            EffectSetting::parse("drag_scale=1.3").unwrap(),
            EffectSetting::parse("accel_bias_z=0.3").unwrap(),
        ],
        quiet: true,
    })
    .unwrap();
    let out = dir.path().join("diagnosis");
    let args = ground::diagnose_cmd::DiagnoseArgs {
        log: log.clone(),
        aircraft: None,
        reference_log: None,
        out: out.clone(),
        format: ground::eval_cmd::Format::Json,
        max_effects: 3,
        segment_s: 30.0,
        only: Vec::new(),
        surface_throws: None,
    };
    let r = ground::diagnose_cmd::run_diagnose(&args).unwrap();
    let named = named(&r.diagnosis);
    eprintln!("named {named:?}");
    let value = |id: &str| named.iter().find(|n| n.0 == id).map(|n| n.1);
    assert!((value("drag_scale").expect("drag named") - 1.3).abs() < 0.2 * 0.3);
    assert!((value("accel_bias_z").expect("bias named") - 0.3).abs() < 0.2 * 0.3);
    // the corrected file carries both and loads
    let model = r.model_out.clone().expect("a corrected model");
    let ac = Aircraft::load(&model.to_string_lossy()).unwrap();
    assert!((ac.corrections["drag_scale"] - value("drag_scale").unwrap()).abs() < 1e-9);
    assert!((ac.corrections["accel_bias_z"] - value("accel_bias_z").unwrap()).abs() < 1e-9);
    for f in [
        "diagnosis.json",
        "report.md",
        "residuals_time.png",
        "residuals_condition.png",
    ] {
        assert!(out.join(f).metadata().unwrap().len() > 100, "{f}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("diagnosis.json")).unwrap())
            .unwrap();
    for k in [
        "id",
        "value",
        "sigma",
        "channels",
        "rms_before",
        "rms_after",
        "onset_s",
        "onset_range_s",
        "rivals",
    ] {
        assert!(json["effects"][0].get(k).is_some(), "effects[0].{k}");
    }
    for k in [
        "residual_rms_before",
        "residual_rms_after",
        "model_out",
        "accuracy",
    ] {
        assert!(!json[k].is_null(), "{k}");
    }
    // what the corrections are worth to the model-based observer (truth in the log)
    let acc = r.accuracy.expect("accuracy against truth");
    let (b, a) = (&acc.before["borup2016"], &acc.after["borup2016"]);
    eprintln!("borup2016 before {b:?}\n          after  {a:?}");
    assert!(a.alpha_rmse_deg.unwrap() < 0.5 * b.alpha_rmse_deg.unwrap());
    assert!(a.wind_horizontal_rmse_mps.unwrap() < 0.5 * b.wind_horizontal_rmse_mps.unwrap());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("borup2016") && md.contains("drag_scale"));
    // the Rerun recording of the same: every epoch's residuals, the report, a blueprint
    let rrd = ground::record::summarize(&out.join("diagnosis.rrd")).unwrap();
    let epochs = r.diagnosis.series.t_s.len() as u64;
    assert!(epochs > 2000, "{epochs}");
    assert_eq!(
        rrd.rows.get("/residuals/gnss_n"),
        Some(&epochs),
        "{:?}",
        rrd.rows
    );
    assert!(rrd
        .rows
        .get("/residuals/acc_z")
        .is_some_and(|n| *n > epochs * 9 / 10));
    assert!(rrd.rows.contains_key("/condition/alpha_deg"));
    assert!(
        rrd.static_entities.contains("/report"),
        "{:?}",
        rrd.static_entities
    );
    assert!(rrd.has_blueprint && rrd.timelines.iter().any(|t| t == "flight_time"));

    // a log too short for two wind segments
    let short = dir.path().join("short.csv");
    onboard::run_sim(&onboard::SimArgs {
        scenario: "excitation".into(),
        out: short.clone(),
        seed: Some(1),
        duration: Some(40.0),
        aircraft: None,
        effects: Vec::new(),
        quiet: true,
    })
    .unwrap();
    let e = ground::diagnose_cmd::run_diagnose(&ground::diagnose_cmd::DiagnoseArgs {
        log: short,
        ..args
    })
    .unwrap_err();
    assert!(e.to_string().contains("too short"), "{e}");
}
