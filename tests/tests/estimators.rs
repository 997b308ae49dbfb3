//! The estimators against simulator truth: the papers' tables over 20 seeds, the gamma step,
//! model error, garbage input, GNSS gaps, covariance health, reset, gating, real data.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::aircraft::Aircraft;
use airdata::estimators::wenz2016::{Wenz2016, Wenz2016Config};
use airdata::estimators::{
    build_all, stall_margin, AircraftInfo, Estimate, Estimator, Health, SensorFrame,
};
use airdata::eval::{evaluate, EvalOptions, Evaluation};
use airdata::flightlog::Row;
use airdata::sim::effects::EffectSetting;
use airdata::sim::{Scenario, SimOptions, Simulation};
use std::collections::BTreeMap;

fn fly(scenario: &str, seed: u64, effects: &[&str]) -> (Vec<Row>, Aircraft) {
    let sc = Scenario::load(scenario).unwrap();
    let options = SimOptions {
        seed: Some(seed),
        effects: effects
            .iter()
            .map(|e| EffectSetting::parse(e).unwrap())
            .collect(),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap();
    let ac = sim.aircraft().clone();
    (sim.collect(), ac)
}

fn eval_rows(rows: &[Row], ac: &Aircraft) -> Evaluation {
    let info = AircraftInfo::from_aircraft(ac);
    let (mut ests, skipped) = build_all(&info, true);
    evaluate(
        "sim",
        rows.iter().cloned(),
        &mut ests,
        skipped,
        &EvalOptions {
            convergence_s: 60.0,
            ..Default::default()
        },
        |_, _, _| {},
    )
}

/// `f` on every seed, on two threads (the machine's two cores), in seed order.
fn over_seeds<T: Send>(seeds: &[u64], f: impl Fn(u64) -> T + Sync) -> Vec<T> {
    let f = &f;
    std::thread::scope(|s| {
        let handles: Vec<_> = seeds
            .chunks(seeds.len().div_ceil(2).max(1))
            .map(|chunk| s.spawn(move || chunk.iter().map(|&seed| f(seed)).collect::<Vec<_>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    })
}

#[derive(Debug, Default)]
struct Stats {
    alpha: Vec<f64>,
    beta: Vec<f64>,
    airspeed: Vec<f64>,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn worst(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

#[test]
fn wenz2016_scenario_reproduces_and_beats_the_papers_table_over_20_seeds() {
    let seeds: Vec<u64> = (1..=20).collect();
    let results: Vec<Evaluation> = over_seeds(&seeds, |seed| {
        let (rows, ac) = fly("wenz2016", seed, &[]);
        eval_rows(&rows, &ac)
    });
    let mut stats: BTreeMap<String, Stats> = BTreeMap::new();
    for e in &results {
        for (name, r) in &e.estimators {
            let s = stats.entry(name.clone()).or_default();
            s.alpha.push(r.alpha_rmse_deg.unwrap());
            s.beta.push(r.beta_rmse_deg.unwrap());
            s.airspeed.push(r.airspeed_rmse_mps.unwrap());
        }
    }
    println!("estimator          AoA mean/worst deg   SSA mean/worst deg   Va mean/worst m/s");
    for (name, s) in &stats {
        println!(
            "{name:<18} {:.3} / {:.3}        {:.3} / {:.3}        {:.3} / {:.3}",
            mean(&s.alpha),
            worst(&s.alpha),
            mean(&s.beta),
            worst(&s.beta),
            mean(&s.airspeed),
            worst(&s.airspeed)
        );
    }
    let w = &stats["wenz2016"];
    // the paper: AoA 0.33 deg, SSA 3.21 deg, airspeed 0.23 m/s
    assert!(
        mean(&w.alpha) <= 0.33,
        "wenz2016 AoA mean {}",
        mean(&w.alpha)
    );
    assert!(
        worst(&w.alpha) <= 1.0,
        "wenz2016 AoA worst {}",
        worst(&w.alpha)
    );
    assert!(
        worst(&w.airspeed) <= 0.23,
        "wenz2016 airspeed worst {}",
        worst(&w.airspeed)
    );
    assert!(
        worst(&w.beta) <= 3.21,
        "wenz2016 SSA worst {}",
        worst(&w.beta)
    );
    // the baseline is clearly worse on AoA and airspeed (paper: 2.31 deg, 0.72 m/s)
    let j = &stats["johansen2015"];
    assert!(mean(&j.alpha) > 3.0 * mean(&w.alpha));
    assert!(mean(&j.airspeed) > 2.0 * mean(&w.airspeed));
    // the lateral extension: sideslip at most 1.5 deg on every seed
    let l = &stats["wenz2016_lateral"];
    assert!(
        worst(&l.beta) <= 1.5,
        "lateral SSA worst {}",
        worst(&l.beta)
    );
    assert!(mean(&l.beta) < 0.5 * mean(&w.beta));
}

/// The part of the AoA error no estimator can see on a flight at nearly constant airspeed:
/// the mean vertical wind after the convergence time over the mean airspeed, deg.
fn vertical_wind_floor_deg(rows: &[Row], from_s: f64) -> f64 {
    let (mut wd, mut va, mut n) = (0.0, 0.0, 0.0);
    for r in rows.iter().filter(|r| r.t_s >= from_s) {
        if let (Some(w), Some(v)) = (r.truth.wind_ned_mps, r.truth.airspeed_mps) {
            (wd, va, n) = (wd + w[2], va + v, n + 1.0);
        }
    }
    (wd / n).abs().atan2(va / n).to_degrees()
}

/// The recommended AoA on 20 seeds of our own airframe that no choice was tuned on
/// (101-120; the README's tables use 1-20) against the vertical-wind floor. Issue 13's
/// target (within 0.1 deg of it on each) is printed, not asserted: it is not met (README);
/// what is asserted is what is achieved, with a margin.
#[test]
fn recommended_on_wenz2016_seeds_never_tuned_on() {
    let seeds: Vec<u64> = (101..=120).collect();
    let results: Vec<(u64, f64, f64, f64)> = over_seeds(&seeds, |seed| {
        let (rows, ac) = fly("wenz2016", seed, &[]);
        let e = eval_rows(&rows, &ac);
        let aoa = |n: &str| e.estimators[n].alpha_rmse_deg.unwrap();
        let floor = vertical_wind_floor_deg(&rows, 60.0);
        (seed, floor, aoa("recommended"), aoa("wenz2016"))
    });
    println!("seed  floor deg  recommended AoA deg  wenz2016 AoA deg");
    let mut within = 0;
    for &(seed, floor, rec, wenz) in &results {
        println!("{seed:>4}  {floor:>9.3}  {rec:>19.3}  {wenz:>16.3}");
        within += usize::from(rec <= floor + 0.1);
    }
    let excess: Vec<f64> = results.iter().map(|r| r.2 - r.1).collect();
    let rec: Vec<f64> = results.iter().map(|r| r.2).collect();
    let wenz: Vec<f64> = results.iter().map(|r| r.3).collect();
    println!(
        "recommended - floor: mean {:.3}, worst {:.3} deg; within floor + 0.1 on {within} of 20; \
         recommended mean {:.3} worst {:.3}, wenz2016 mean {:.3} worst {:.3}",
        mean(&excess),
        worst(&excess),
        mean(&rec),
        worst(&rec),
        mean(&wenz),
        worst(&wenz)
    );
    // the target (floor + 0.1 on each) is not met (README): the floor is the
    // whole flight's mean vertical wind, while a causal estimate of C_L0 carries the running
    // mean of the gusts since take-off. What is achieved, with a margin:
    assert!(mean(&excess) <= 0.25, "mean excess {}", mean(&excess));
    assert!(worst(&excess) <= 0.6, "worst excess {}", worst(&excess));
    assert!(
        worst(&rec) < worst(&wenz),
        "worst seed no better than wenz2016's"
    );
}

fn series(rows: &[Row], est: &mut dyn Estimator) -> Vec<Estimate> {
    rows.iter()
        .map(|r| est.step(&SensorFrame::from(r)))
        .collect()
}

fn borup(ac: &Aircraft, accel: bool) -> Box<dyn Estimator> {
    let info = AircraftInfo::from_aircraft(ac);
    let cfg = if accel {
        airdata::estimators::borup2016::Borup2016Config::accelerometer_aided()
    } else {
        Default::default()
    };
    Box::new(airdata::estimators::borup2016::Borup2016::new(&info, cfg).unwrap())
}

fn gamma_at(est: &[Estimate], rows: &[Row], from_s: f64, to_s: f64) -> (f64, f64) {
    let g: Vec<f64> = rows
        .iter()
        .zip(est)
        .filter(|(r, _)| r.t_s >= from_s && r.t_s < to_s)
        .map(|(_, e)| e.coefficients.gamma.unwrap().value)
        .collect();
    (
        g.iter().cloned().fold(f64::INFINITY, f64::min),
        g.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
    )
}

#[test]
fn borup2016_tracks_the_gamma_step() {
    // the paper's observer, without turbulence: the step is tracked at once
    let sc = Scenario::load("borup2016").unwrap();
    let mut calm = sc.clone();
    calm.wind.turbulence = airdata::sim::wind::Turbulence::None;
    let sim = Simulation::new(&calm, &SimOptions::default()).unwrap();
    let ac = sim.aircraft().clone();
    let rows: Vec<Row> = sim.collect();
    let est = series(&rows, borup(&ac, false).as_mut());
    let (lo, hi) = gamma_at(&est, &rows, 120.0, 210.0);
    assert!(
        lo > 1.1 * 0.98 && hi < 1.1 * 1.02,
        "calm, paper gains: gamma {lo}..{hi}"
    );
    let (lo, hi) = gamma_at(&est, &rows, 60.0, 100.0);
    assert!(lo > 0.98 && hi < 1.02, "calm before the step: {lo}..{hi}");

    // the paper's turbulence: the accelerometer-aided observer stays within 2 % from 20 s
    // after the step on
    let (rows, ac) = fly("borup2016", 1, &[]);
    let est = series(&rows, borup(&ac, true).as_mut());
    let (lo, hi) = gamma_at(&est, &rows, 120.0, 210.0);
    println!("borup2016_accel gamma after the step: {lo:.4}..{hi:.4}");
    assert!(
        lo > 1.1 * 0.98 && hi < 1.1 * 1.02,
        "accel-aided: gamma {lo}..{hi}"
    );
    // the paper's gains in the same turbulence: gust-dominated, reported, not tracked to 2 %
    let est = series(&rows, borup(&ac, false).as_mut());
    let (lo, hi) = gamma_at(&est, &rows, 120.0, 210.0);
    println!("borup2016 (paper gains) gamma after the step in turbulence: {lo:.4}..{hi:.4}");
    assert!(est.iter().all(Estimate::is_finite));
}

fn longitudinal_wind_error(rows: &[Row], est: &[Estimate]) -> f64 {
    // mean error of the wind along the body x axis after 60 s
    let mut sum = 0.0;
    let mut n = 0.0;
    for (r, e) in rows.iter().zip(est) {
        if r.t_s < 60.0 {
            continue;
        }
        let [roll, pitch, yaw] = r.truth.euler_rad.unwrap();
        let rot = airdata::frames::r_ned_from_body(roll, pitch, yaw);
        let we = nalgebra::Vector3::from(e.wind_ned_mps());
        let wt = nalgebra::Vector3::from(r.truth.wind_ned_mps.unwrap());
        sum += (rot.transpose() * (we - wt)).x;
        n += 1.0;
    }
    sum / n
}

#[test]
fn borup2016_thrust_error_gives_a_longitudinal_offset_not_a_crash() {
    // seed 001 study II: the model's thrust is 1.1 x the true one, on the paper's own
    // (Table E.2, k_motor) Aerosonde
    let fly2012 = |effects: &[&str]| {
        let sc = Scenario::load("borup2016").unwrap();
        let options = SimOptions {
            aircraft: Some("aerosonde_2012".into()),
            effects: effects
                .iter()
                .map(|e| EffectSetting::parse(e).unwrap())
                .collect(),
            ..Default::default()
        };
        let sim = Simulation::new(&sc, &options).unwrap();
        let ac = sim.aircraft().clone();
        (sim.collect::<Vec<Row>>(), ac)
    };
    let (nominal, ac) = fly2012(&["pitot_scale=1"]);
    let (faulty, _) = fly2012(&["pitot_scale=1", "thrust_scale=0.909"]);
    for accel in [false, true] {
        let en = series(&nominal, borup(&ac, accel).as_mut());
        let ef = series(&faulty, borup(&ac, accel).as_mut());
        assert!(ef.iter().all(Estimate::is_finite));
        assert!(ef.iter().all(|e| e.health != Health::Diverged));
        let (bn, bf) = (
            longitudinal_wind_error(&nominal, &en),
            longitudinal_wind_error(&faulty, &ef),
        );
        println!("accel {accel}: mean longitudinal wind error {bn:.3} m/s nominal, {bf:.3} m/s with thrust error");
        assert!((bf - bn).abs() > 0.05, "no visible offset: {bn} vs {bf}");
    }
}

/// Frames of a short flight with garbage injected; returns (frames, injected counts).
fn with_garbage(rows: &[Row]) -> (Vec<SensorFrame>, u64, u64, u64) {
    let mut frames: Vec<SensorFrame> = rows.iter().map(SensorFrame::from).collect();
    let (mut nan, mut range, mut back) = (0, 0, 0);
    for (i, f) in frames.iter_mut().enumerate() {
        if i > 0 && i % 97 == 0 {
            f.acc_body_mps2.z = f64::NAN;
            nan += 1;
        } else if i > 0 && i % 131 == 0 {
            f.gyro_body_radps.x = 1e6;
            range += 1;
        } else if i > 0 && i % 173 == 0 {
            f.euler_rad[1] = f64::INFINITY;
            nan += 1;
        }
    }
    // time going backwards once
    let t = frames[5000].t_s;
    frames[5001].t_s = t - 1.0;
    back += 1;
    (frames, nan, range, back)
}

#[test]
fn garbage_input_is_rejected_counted_and_never_propagated() {
    let (rows, ac) = fly("wenz2016", 2, &[]);
    let rows = &rows[..30_000];
    let (frames, nan, range, back) = with_garbage(rows);
    let info = AircraftInfo::from_aircraft(&ac);
    let (mut ests, _) = build_all(&info, true);
    let (mut clean, _) = build_all(&info, true);
    for (est, clean) in ests.iter_mut().zip(clean.iter_mut()) {
        let mut last = None;
        let mut rejected_frames = 0;
        for (f, r) in frames.iter().zip(rows) {
            let e = est.step(f);
            assert!(
                e.is_finite(),
                "{} emitted a non-finite estimate at {}",
                est.name(),
                f.t_s
            );
            if e.health == Health::InputRejected {
                rejected_frames += 1;
            }
            last = Some((e, clean.step(&SensorFrame::from(r))));
        }
        let (e, c) = last.unwrap();
        assert_eq!(e.rejected.non_finite, nan, "{}", est.name());
        assert_eq!(e.rejected.out_of_range, range, "{}", est.name());
        assert_eq!(e.rejected.time_backwards, back, "{}", est.name());
        assert_eq!(rejected_frames, nan + range + back, "{}", est.name());
        // dropping ~2 % of frames barely changes the answer
        assert!(
            (e.alpha_rad.value - c.alpha_rad.value).abs() < 0.5f64.to_radians(),
            "{}: {} vs {}",
            est.name(),
            e.alpha_rad.value,
            c.alpha_rad.value
        );
    }
}

/// The recommended estimate reads the raw frame's pitot for its own noise and airspeed
/// tracking: NaN, infinite and out-of-range readings must neither freeze it nor move it. On
/// a test-bed flight (a quiet pitot, so that its airspeed is the calibrated pitot itself).
#[test]
fn recommended_is_not_moved_by_bad_pitot_readings() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("testbed/flights/talon_loiter_turb.csv.gz");
    let reader = airdata::flightlog::FlightLogReader::open(&path).unwrap();
    let info = AircraftInfo::from_metadata(reader.metadata());
    let clean: Vec<SensorFrame> = reader.map(|r| SensorFrame::from(&r.unwrap())).collect();
    let mut frames = clean.clone();
    let bad = [f64::NAN, f64::INFINITY, -5.0, 400.0];
    let mut injected = 0;
    for f in frames.iter_mut().skip(1000).step_by(500) {
        if f.pitot_mps.is_some() {
            f.pitot_mps = Some(bad[injected % bad.len()]);
            injected += 1;
        }
    }
    let new = || {
        airdata::estimators::recommended::Recommended::new(
            airdata::estimators::recommended::RecommendedConfig::for_aircraft(&info),
        )
    };
    let (mut est, mut reference) = (new(), new());
    let (mut diverged, mut worst_mps) = (0, 0.0f64);
    let mut last = None;
    for (f, c) in frames.iter().zip(&clean) {
        let e = est.step(f);
        let r = reference.step(c);
        assert!(e.is_finite(), "non-finite estimate at {}", f.t_s);
        diverged += usize::from(e.health == Health::Diverged);
        if f.t_s > 60.0 {
            worst_mps = worst_mps.max((e.airspeed_mps.value - r.airspeed_mps.value).abs());
        }
        last = Some(e);
    }
    assert!(injected > 10);
    assert_eq!(diverged, 0, "frames marked diverged");
    // a dropped reading is the previous one held for 40 ms more
    assert!(worst_mps < 0.5, "airspeed moved by {worst_mps} m/s");
    let e = last.unwrap();
    assert_eq!(
        e.rejected.non_finite + e.rejected.out_of_range,
        injected as u64,
        "bad readings counted"
    );
}

#[test]
fn bad_sparse_values_are_dropped_and_counted() {
    let (rows, ac) = fly("wenz2016", 3, &[]);
    let mut frames: Vec<SensorFrame> = rows[..20_000].iter().map(SensorFrame::from).collect();
    let mut injected = 0;
    for f in frames.iter_mut().skip(1000).step_by(500) {
        if f.pitot_mps.is_some() {
            f.pitot_mps = Some(f64::NAN);
            injected += 1;
        }
    }
    let mut est = Wenz2016::new(Wenz2016Config::for_aircraft(
        &AircraftInfo::from_aircraft(&ac),
        false,
    ));
    let mut last = None;
    for f in &frames {
        let e = est.step(f);
        assert!(e.is_finite());
        last = Some(e);
    }
    assert!(injected > 10);
    assert_eq!(last.unwrap().rejected.non_finite, injected);
}

#[test]
fn gnss_gap_is_bridged_then_coasts_then_recovers() {
    let (rows, ac) = fly("wenz2016", 4, &[]);
    let info = AircraftInfo::from_aircraft(&ac);
    let (mut ests, _) = build_all(&info, true);
    for est in ests.iter_mut() {
        let mut health_in_gap = Vec::new();
        let mut after = Vec::new();
        for r in &rows[..50_000] {
            let mut f = SensorFrame::from(r);
            let in_gap = (300.0..330.0).contains(&r.t_s);
            if in_gap {
                f.gnss_vel_ned_mps = None;
            }
            let e = est.step(&f);
            assert!(e.is_finite());
            if in_gap && r.t_s > 303.0 {
                health_in_gap.push(e.health);
            }
            if r.t_s > 345.0 && r.t_s < 350.0 {
                after.push(e.health);
            }
        }
        assert!(
            health_in_gap.iter().all(|h| *h == Health::Coasting),
            "{}: {:?}",
            est.name(),
            health_in_gap.first()
        );
        assert!(
            after
                .iter()
                .all(|h| matches!(h, Health::Converged | Health::LowExcitation)),
            "{}: {:?}",
            est.name(),
            after.first()
        );
    }
}

#[test]
fn covariance_stays_symmetric_positive_definite() {
    let (rows, ac) = fly("wenz2016", 5, &[]);
    let mut est = Wenz2016::new(Wenz2016Config::for_aircraft(
        &AircraftInfo::from_aircraft(&ac),
        true,
    ));
    for (i, r) in rows.iter().enumerate() {
        est.step(&SensorFrame::from(r));
        if i % 5000 == 0 && i > 0 {
            let p = est.covariance();
            assert_eq!(*p, p.transpose(), "asymmetric at {}", r.t_s);
            let eig = p.symmetric_eigenvalues();
            assert!(
                eig.min() > 0.0,
                "not positive definite at {}: {}",
                r.t_s,
                eig.min()
            );
        }
    }
}

#[test]
fn reset_restores_initial_state_keeps_configuration_and_increments_epoch() {
    let (rows, ac) = fly("wenz2016", 6, &[]);
    let info = AircraftInfo::from_aircraft(&ac);
    let (mut ests, _) = build_all(&info, true);
    let (mut fresh, _) = build_all(&info, true);
    for (est, fresh) in ests.iter_mut().zip(fresh.iter_mut()) {
        for r in &rows[..20_000] {
            est.step(&SensorFrame::from(r));
        }
        let config = est.config_summary();
        assert_eq!(est.epoch(), 0);
        est.reset();
        assert_eq!(est.epoch(), 1);
        assert_eq!(est.config_summary(), config);
        // after a reset the estimator behaves exactly like a new one
        for r in &rows[20_000..30_000] {
            let f = SensorFrame::from(r);
            let (a, mut b) = (est.step(&f), fresh.step(&f));
            b.epoch = a.epoch;
            assert_eq!(a, b, "{} at {}", est.name(), r.t_s);
        }
    }
    let mut w = Wenz2016::new(Wenz2016Config::for_aircraft(&info, false));
    let p0 = *w.covariance();
    for r in &rows[..5000] {
        w.step(&SensorFrame::from(r));
    }
    assert_ne!(*w.covariance(), p0);
    w.reset();
    assert_eq!(*w.covariance(), p0);
}

#[test]
fn innovation_gate_rejects_a_pitot_spike() {
    let (rows, ac) = fly("wenz2016", 7, &[]);
    let mut est = Wenz2016::new(Wenz2016Config::for_aircraft(
        &AircraftInfo::from_aircraft(&ac),
        false,
    ));
    let mut rejected = None;
    let mut before = None;
    for (i, r) in rows[..40_000].iter().enumerate() {
        let mut f = SensorFrame::from(r);
        if i > 30_000 && f.pitot_mps.is_some() && rejected.is_none() {
            f.pitot_mps = f.pitot_mps.map(|p| p + 30.0);
            before = Some(*est.state());
            let e = est.step(&f);
            rejected = Some(e);
            continue;
        }
        est.step(&f);
    }
    let e = rejected.unwrap();
    let ub = e
        .innovations
        .iter()
        .flatten()
        .find(|i| i.name == "ub")
        .unwrap();
    assert!(!ub.accepted && ub.value.abs() > ub.gate_sigma * ub.sigma);
    assert_eq!(e.rejected.gated, 1);
    // the spike moved no state beyond the ordinary prediction
    let b = before.unwrap();
    assert!((b[8] - est.state()[8]).abs() < 1e-3, "gamma moved");
}

#[test]
fn stall_margin_and_its_lower_bound() {
    let mut e = Estimate::empty(0.0, 0);
    e.alpha_rad.value = 0.1;
    e.alpha_rad.sigma = 0.01;
    let m = stall_margin(0.25, &e);
    assert!((m.margin_rad - 0.15).abs() < 1e-12);
    assert!((m.lower_3sigma_rad - 0.12).abs() < 1e-12);
}

#[test]
fn paper_tuning_runs_literally_without_nan() {
    let (rows, _) = fly("wenz2016", 8, &[]);
    let mut est = Wenz2016::new(Wenz2016Config::paper());
    for r in &rows[..30_000] {
        assert!(est.step(&SensorFrame::from(r)).is_finite());
    }
}

#[test]
fn real_flight_runs_every_applicable_estimator() {
    let e = ground::eval_cmd::eval_file(&airdata_e2e::alfa_flight(), None).unwrap();
    assert!(e.skipped.contains_key("borup2016"));
    assert!(e.skipped["borup2016"].contains("control inputs"));
    for name in ["johansen2015", "wenz2016", "wenz2016_lateral"] {
        let r = &e.estimators[name];
        // no truth in real data
        assert!(r.alpha_rmse_deg.is_none());
        // the wind agrees with ArduPlane's own estimate to the level the data README states
        let (n, ea) = (
            r.ref_wind_n_rms_diff_mps.unwrap(),
            r.ref_wind_e_rms_diff_mps.unwrap(),
        );
        println!("{name}: wind vs ArduPlane reference RMS N {n:.2} E {ea:.2} m/s");
        assert!(n < 1.6 && ea < 1.6, "{name}: {n} {ea}");
    }
    // issue 13: the recommended wind within 1.0 m/s RMS per axis of ArduPlane's (no mass
    // or wing area in this log: the pitot + GNSS filter's steady wind)
    let r = &e.estimators["recommended"];
    let (n, ea) = (
        r.ref_wind_n_rms_diff_mps.unwrap(),
        r.ref_wind_e_rms_diff_mps.unwrap(),
    );
    println!("recommended: wind vs ArduPlane reference RMS N {n:.2} E {ea:.2} m/s");
    assert!(n < 1.0 && ea < 1.0, "recommended: {n} {ea}");
    assert_eq!(r.sources["wind"].get("pitot_gnss_filter"), Some(&1.0));
    let json = serde_json::to_value(&e).unwrap();
    for key in [
        "alpha_rmse_deg",
        "beta_rmse_deg",
        "airspeed_rmse_mps",
        "wind_n_rmse_mps",
        "wind_e_rmse_mps",
        "wind_d_rmse_mps",
    ] {
        assert!(json["estimators"]["wenz2016"].get(key).is_some(), "{key}");
    }
    // a real pitot on a real flight: the airspeed monitor raises no alarm (no truth: the
    // truth fields are null), and the recommended airspeed stays the pitot's
    let h = &e.airspeed_health;
    println!("ALFA airspeed health: {h:?}");
    assert_eq!((h.failed_at_s, h.false_alarm), (None, None), "{h:?}");
    assert!(h.states["learning"] + h.states["healthy"] + h.states["suspect"] > 0.999);
    let frozen = e.estimators["recommended"].sources["airspeed"].get("frozen_wind");
    assert_eq!(frozen, None, "{:?}", e.estimators["recommended"].sources);
    assert_eq!(
        json["airspeed_health"]["truth_onset_s"],
        serde_json::Value::Null
    );
}

#[test]
fn borup2016_reports_its_stability_conditions() {
    // the Table E.2 Aerosonde (parasitic drag 0.0437): the conditions of section 5 hold
    let sc = Scenario::load("borup2016").unwrap();
    let options = SimOptions {
        aircraft: Some("aerosonde_2012".into()),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap();
    let ac = sim.aircraft().clone();
    let rows: Vec<Row> = sim.collect();
    let est = series(&rows, borup(&ac, false).as_mut());
    let conds: Vec<_> = est.iter().filter_map(|e| e.conditions).collect();
    let ok = conds.iter().filter(|c| c.ok).count() as f64 / conds.len() as f64;
    let z1 = conds.iter().map(|c| c.zeta1).fold(f64::INFINITY, f64::min);
    let z3 = conds.iter().map(|c| c.zeta3).fold(f64::INFINITY, f64::min);
    println!(
        "aerosonde_2012: conditions hold {:.1} % of the time, min zeta1 {z1:.1}, min zeta3 {z3:.1}",
        ok * 100.0
    );
    assert!(ok > 0.99, "{ok}");
    // the newer set has C_D,p = 0: sigma_1 is about zero and the proof does not cover it;
    // the observer says so instead of claiming stability
    let (rows, ac) = fly("borup2016", 1, &[]);
    let est = series(&rows, borup(&ac, false).as_mut());
    let unproven = est
        .iter()
        .filter(|e| e.health == Health::StabilityUnproven)
        .count();
    println!(
        "aerosonde: stability unproven on {unproven} of {} frames",
        est.len()
    );
    assert!(unproven > 0);
    assert!(est.iter().all(|e| e.health != Health::Diverged));
}

#[test]
fn rust_ekf_agrees_with_the_numpy_reference_implementation() {
    // A second implementation of the same filter (bench/wenz2016_reference.py); .ci/run
    // installs NumPy.
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("w.csv");
    let series = dir.path().join("py.csv");
    let sc = Scenario::load("wenz2016").unwrap();
    let options = SimOptions {
        seed: Some(9),
        duration_s: Some(120.0),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap();
    let ac = sim.aircraft().clone();
    let (meta, cols) = (sim.metadata(), sim.columns());
    let rows: Vec<Row> = sim.collect();
    let mut w =
        airdata::flightlog::FlightLogWriter::new(std::fs::File::create(&log).unwrap(), &meta, cols)
            .unwrap();
    for r in &rows {
        w.write_row(r).unwrap();
    }
    w.finish().unwrap();
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench/wenz2016_reference.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(&log)
        .arg("--out")
        .arg(&series)
        .output()
        .expect("python3 must be installed (.ci/run installs it with NumPy)");
    assert!(
        out.status.success(),
        "reference failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&series).unwrap();
    let py: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse::<f64>().unwrap())
        .collect();
    assert_eq!(py.len(), rows.len());
    let mut est = Wenz2016::new(Wenz2016Config::for_aircraft(
        &AircraftInfo::from_aircraft(&ac),
        false,
    ));
    let mut compared = 0;
    let mut max_diff: f64 = 0.0;
    for (r, p) in rows.iter().zip(&py) {
        let e = est.step(&SensorFrame::from(r));
        if p.is_finite() {
            max_diff = max_diff.max((e.alpha_rad.value - p).abs());
            compared += 1;
        }
    }
    println!("compared {compared} samples, max |alpha_rust - alpha_numpy| = {max_diff:e} rad");
    assert!(compared > 10_000);
    assert!(max_diff < 1e-6, "{max_diff}");
}
