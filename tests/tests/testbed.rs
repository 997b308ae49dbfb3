// Test code: a failure to set up is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used)]

//! The cross-simulator test bed (`tests/testbed/`): flights of two third-party airframes
//! (Rascal 110, X-UAV Talon) flown in JSBSim, which our estimators were never tuned on and
//! whose aerodynamics are not ours. Each flight goes through `ground eval` as a user's log
//! would (gzip CSV, only mass, wing area, span, chord and density in the metadata, no
//! aircraft file); errors after 60 s against JSBSim's truth.
//!
//! The table printed (`--nocapture`) is the README's; the held-out flights
//! (`*_heldout_*`) are reported apart. The assertions are what the estimators achieve now
//! with a margin, so that a change that loses it fails; the targets that are not
//! met yet are in the README, not hidden here.

use airdata::eval::{EstimatorResult, Evaluation};
use airdata::flightlog::FlightLogReader;
use airdata::frames::{air_data, r_ned_from_body, v_rel_body};
use nalgebra::{Matrix3, Vector3};
use std::path::PathBuf;

fn flights() -> Vec<PathBuf> {
    airdata_e2e::testbed_flights()
}

fn name(p: &std::path::Path) -> String {
    let f = p.file_name().unwrap().to_string_lossy();
    f.trim_end_matches(".csv.gz").to_string()
}

/// The pitot scale the generator applied (pitot = scale * u_r), from the log's metadata:
/// truth, read by this test only.
fn true_gamma(p: &std::path::Path) -> f64 {
    let r = FlightLogReader::open(p).unwrap();
    let m = r.metadata();
    assert!(
        m.aircraft.is_none(),
        "a test-bed log must not name an aircraft"
    );
    let scale: f64 = m
        .other_value("truth_pitot_scale")
        .map(|v| v.parse().unwrap())
        .unwrap();
    1.0 / scale
}

/// What no estimator can see on a flight, computed from JSBSim's truth.
#[derive(Debug, Clone, Copy)]
struct Floors {
    /// RMS after 60 s of the running mean (from 10 s on) of the gust-induced AoA (true AoA
    /// minus the wind triangle's with the true attitude, velocity and steady wind), deg: the
    /// error a causal estimate of the lift model's offset keeps from a perfect wind triangle.
    aoa_causal_deg: f64,
    /// The mean vertical wind after 60 s over the mean airspeed, deg (the floor).
    aoa_vertical_wind_deg: f64,
    /// Error of the pitot scale fitted, with a constant wind, to the whole flight's GNSS
    /// velocity and pitot (least squares, non-causal): the gusts' share of gamma's error.
    gamma_batch: f64,
}

fn floors(p: &std::path::Path, gamma_true: f64) -> Floors {
    let rows: Vec<_> = FlightLogReader::open(p)
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    let (mut sum, mut n, mut sq, mut m) = (0.0, 0.0, 0.0, 0.0);
    let (mut wd, mut va) = (0.0, 0.0);
    for r in rows.iter().filter(|r| r.t_s >= 10.0) {
        let t = &r.truth;
        let e = t.euler_rad.unwrap();
        let rot = r_ned_from_body(e[0], e[1], e[2]);
        let v = Vector3::from(t.vel_ned_mps.unwrap());
        let w = Vector3::from(t.wind_steady_ned_mps.unwrap());
        let kin = air_data(&v_rel_body(&rot, &v, &w)).alpha_rad;
        sum += t.alpha_rad.unwrap() - kin;
        n += 1.0;
        if r.t_s >= 60.0 {
            sq += (sum / n).powi(2);
            m += 1.0;
            wd += t.wind_ned_mps.unwrap()[2];
            va += t.airspeed_mps.unwrap();
        }
    }
    assert!(m > 0.0, "{}: no truth after 60 s", p.display());
    Floors {
        aoa_causal_deg: (sq / m).sqrt().to_degrees(),
        aoa_vertical_wind_deg: (wd / m).abs().atan2(va / m).to_degrees(),
        gamma_batch: batch_gamma(&rows) / gamma_true - 1.0,
    }
}

/// Least-squares (Gauss-Newton) fit of a constant horizontal wind and the pitot scale to
/// `|v_gnss - w| = gamma * pitot` over every pitot sample after 20 s; NaN where the flight
/// does not determine it (singular normal equations).
fn batch_gamma(rows: &[airdata::flightlog::Row]) -> f64 {
    let mut v = None;
    let mut samples = Vec::new();
    for r in rows {
        v = r.gnss_vel_ned_mps.or(v);
        if let (Some(p), Some(v), true) = (r.pitot_mps, v, r.t_s >= 20.0) {
            samples.push((Vector3::from(v), p));
        }
    }
    let mut x = Vector3::new(0.0, 0.0, 1.0);
    for _ in 0..20 {
        let (mut jtj, mut jtr) = (Matrix3::zeros(), Vector3::zeros());
        for (v, p) in &samples {
            let rel = Vector3::new(v.x - x.x, v.y - x.y, v.z);
            let norm = rel.norm().max(1e-6);
            let res = norm - x.z * p;
            let j = Vector3::new(-rel.x / norm, -rel.y / norm, -p);
            jtj += j * j.transpose();
            jtr += j * res;
        }
        let Some(inv) = jtj.try_inverse() else {
            return f64::NAN;
        };
        x -= inv * jtr;
    }
    x.z
}

fn row(flight: &str, est: &str, r: &EstimatorResult) -> String {
    let f = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.2}"));
    let cov = |q: &str| {
        r.within_2sigma
            .get(q)
            .map_or("-".into(), |v| format!("{:.0}", v * 100.0))
    };
    let gamma = r
        .final_values
        .gamma
        .map_or("-".into(), |g| format!("{g:.3}"));
    format!(
        "| {flight} | {est} | {} | {} | {} | {} / {} | {gamma} | {} / {} / {} / {} |",
        f(r.alpha_rmse_deg),
        f(r.beta_rmse_deg),
        f(r.airspeed_rmse_mps),
        f(r.wind_n_rmse_mps),
        f(r.wind_e_rmse_mps),
        cov("alpha"),
        cov("beta"),
        cov("airspeed"),
        cov("wind_n"),
    )
}

fn evaluate_all() -> Vec<(PathBuf, String, f64, Evaluation)> {
    flights()
        .into_iter()
        .map(|p| {
            let e = ground::eval_cmd::eval_file(&p, None).unwrap();
            let (n, g) = (name(&p), true_gamma(&p));
            (p, n, g, e)
        })
        .collect()
}

fn rmse(e: &Evaluation, est: &str, q: fn(&EstimatorResult) -> Option<f64>) -> f64 {
    q(&e.estimators[est]).unwrap()
}

/// The recommended estimate's 2-sigma coverage per quantity: pooled over the tuning and
/// the held-out flights (each flight one vote: they are equally long), with the range over
/// flights. A slowly varying error (the AoA's is a bias) is inside on nearly all of a
/// flight's samples or on few of them, so the pooled figure is the calibration measure;
/// the wind's (a fast error) is also checked per flight. Returns the failures.
fn coverage_table(all: &[(PathBuf, String, f64, Evaluation)]) -> Vec<String> {
    const QUANTITIES: [&str; 5] = ["alpha", "beta", "airspeed", "wind_n", "wind_e"];
    println!(
        "| flight | recommended within 2 sigma: AoA / sideslip / airspeed / wind N / wind E (%) |"
    );
    println!("|---|---|");
    for (_, flight, _, e) in all {
        let w = &e.estimators["recommended"].within_2sigma;
        let cells: Vec<String> = QUANTITIES
            .iter()
            .map(|q| format!("{:.0}", 100.0 * w[*q]))
            .collect();
        println!("| {flight} | {} |", cells.join(" / "));
    }
    println!("| recommended within 2 sigma % | tuning flights: pooled (min-max) | held-out flights: pooled (min-max) |");
    println!("|---|---|---|");
    let mut failures = Vec::new();
    for q in QUANTITIES {
        let mut cells = Vec::new();
        for held_out in [false, true] {
            let v: Vec<f64> = all
                .iter()
                .filter(|a| a.1.contains("heldout") == held_out)
                .map(|a| a.3.estimators["recommended"].within_2sigma[q])
                .collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let (lo, hi) = v
                .iter()
                .fold((1.0f64, 0.0f64), |(l, h), x| (l.min(*x), h.max(*x)));
            cells.push(format!(
                "{:.1} ({:.0}-{:.0})",
                100.0 * mean,
                100.0 * lo,
                100.0 * hi
            ));
            if !(0.85..=1.0).contains(&mean) {
                failures.push(format!("{q}: pooled within 2 sigma {mean:.3}"));
            }
            // issue 13 asks 85 % per flight; the worst flight (talon_pitot_low8, 79-81 %)
            // inherits a sideslip sigma that is too narrow there (74 %)
            if q.starts_with("wind") && lo < 0.75 {
                failures.push(format!("{q}: within 2 sigma {lo:.2} on a flight"));
            }
        }
        println!("| {q} | {} | {} |", cells[0], cells[1]);
    }
    failures
}

#[test]
fn recommended_estimate_on_airframes_we_never_tuned_on() {
    let all = evaluate_all();
    println!("| flight | estimator | AoA deg | sideslip deg | airspeed m/s | wind N / E m/s | gamma (end) | within 2 sigma % AoA / beta / V / wind N |");
    println!("|---|---|---|---|---|---|---|---|");
    for held_out in [false, true] {
        for (_, flight, _, e) in all.iter().filter(|a| a.1.contains("heldout") == held_out) {
            for (est, r) in &e.estimators {
                println!("{}", row(flight, est, r));
            }
        }
    }
    println!("| flight | recommended AoA deg | causal floor | vertical-wind floor | model-free AoA | gamma error % (in use) | batch-fit gamma error % |");
    println!("|---|---|---|---|---|---|---|");
    let mut failures = coverage_table(&all);
    let (mut under_half_deg, mut sideslip_under_2_deg) = (0, 0);
    for (path, flight, gamma_true, e) in &all {
        let fl = floors(path, *gamma_true);
        let rec = &e.estimators["recommended"];
        let alpha = rmse(e, "recommended", |r| r.alpha_rmse_deg);
        let free = rmse(e, "johansen2015", |r| r.alpha_rmse_deg);
        // the gamma in use (none: the pitot as measured, gamma 1)
        let g = rec.final_values.gamma.unwrap_or(1.0);
        println!(
            "| {flight} | {alpha:.2} | {:.2} | {:.2} | {free:.2} | {:+.1} | {:+.1} |",
            fl.aoa_causal_deg,
            fl.aoa_vertical_wind_deg,
            100.0 * (g / gamma_true - 1.0),
            100.0 * fl.gamma_batch
        );
        // no false alarm of the airspeed monitor on airframes and a simulator not ours (the
        // test-bed flights have healthy pitots, some of them mis-scaled)
        let h = &e.airspeed_health;
        println!(
            "| {flight} | airspeed monitor: {:?} {:?}, healthy {:.0} %, suspect {:.0} %, accepted {} |",
            h.failed_at_s,
            h.reason,
            100.0 * h.states["healthy"],
            100.0 * h.states["suspect"],
            h.accepted_changes
        );
        if h.failed_at_s.is_some() {
            failures.push(format!("{flight}: airspeed monitor false alarm {h:?}"));
        }
        let sources = &rec.sources["alpha"];
        let share: f64 = sources.values().sum();
        if (share - 1.0).abs() > 1e-6 {
            failures.push(format!("{flight}: AoA source shares sum to {share}"));
        }
        under_half_deg += usize::from(alpha <= 0.5);
        sideslip_under_2_deg += usize::from(rec.beta_rmse_deg.unwrap() <= 2.0);
        // at most half the model-free AoA error on every flight, calm ones included, and
        // within 0.6 deg of what a perfect wind triangle would leave
        if alpha > 0.5 * free {
            failures.push(format!(
                "{flight}: AoA {alpha:.2} > half the model-free {free:.2}"
            ));
        }
        if alpha > fl.aoa_causal_deg + 0.6 {
            failures.push(format!(
                "{flight}: AoA {alpha:.2} > causal floor {:.2} + 0.6",
                fl.aoa_causal_deg
            ));
        }
        let within = rec.within_2sigma["alpha"];
        if !(0.75..=1.0).contains(&within) {
            failures.push(format!("{flight}: AoA within 2 sigma {within:.2}"));
        }
        for (q, v, max) in [
            ("airspeed", rec.airspeed_rmse_mps.unwrap(), 0.6),
            ("sideslip", rec.beta_rmse_deg.unwrap(), 3.5),
            ("wind N", rec.wind_n_rmse_mps.unwrap(), 0.8),
            ("wind E", rec.wind_e_rmse_mps.unwrap(), 0.8),
        ] {
            if v > max {
                failures.push(format!("{flight}: {q} RMSE {v:.2} > {max}"));
            }
        }
        // the PX4 port on the same flight: the recommended horizontal wind and airspeed at
        // least as good (0.02 for rounding and the frames where the sources switch)
        let px4 = &e.estimators["px4_wind"];
        for (q, ours, theirs) in [
            ("airspeed", rec.airspeed_rmse_mps, px4.airspeed_rmse_mps),
            ("wind N", rec.wind_n_rmse_mps, px4.wind_n_rmse_mps),
            ("wind E", rec.wind_e_rmse_mps, px4.wind_e_rmse_mps),
        ] {
            let (ours, theirs) = (ours.unwrap(), theirs.unwrap());
            if ours > theirs + 0.02 {
                failures.push(format!("{flight}: {q} {ours:.2} > px4_wind's {theirs:.2}"));
            }
        }
        let tol = if flight.contains("straight") {
            // no heading change: the scale is not observable and must not drift
            0.01
        } else {
            0.025
        };
        if (g / gamma_true - 1.0).abs() > tol {
            failures.push(format!("{flight}: gamma {g:.4} for {gamma_true:.4}"));
        }
    }
    println!(
        "recommended AoA <= 0.5 deg on {under_half_deg} of {}",
        all.len()
    );
    if under_half_deg < 9 {
        failures.push(format!("AoA <= 0.5 deg on only {under_half_deg} flights"));
    }
    // calm flights included: the side-force model is used only where the gusts (measured
    // by the lift model) make the wind triangle's sideslip worse than the model's
    if sideslip_under_2_deg < 15 {
        failures.push(format!(
            "sideslip <= 2 deg on only {sideslip_under_2_deg} flights"
        ));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
