//! Research probe: fly a scenario with effects, diagnose, print every candidate.
//! `cargo run --release -p airdata --example diag_probe -- excitation 21 [id=value ...]`
#![allow(clippy::unwrap_used, clippy::expect_used)]
use airdata::aircraft::Aircraft;
use airdata::diagnose::{diagnose, DiagnoseOptions};
use airdata::sim::effects::EffectSetting;
use airdata::sim::{Scenario, SimOptions, Simulation};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let scenario = &args[0];
    let seed: u64 = args[1].parse().unwrap();
    // ID=VALUE or ID=VALUE@ONSET_S
    let effects = args[2..]
        .iter()
        .map(|a| EffectSetting::parse(a).unwrap())
        .collect();
    let options = SimOptions {
        seed: Some(seed),
        effects,
        ..Default::default()
    };
    let mut sc = Scenario::load(scenario).unwrap();
    if std::env::var("STILL").is_ok() {
        sc.wind.turbulence = airdata::sim::wind::Turbulence::None;
    }
    let rows: Vec<_> = Simulation::new(&sc, &options).unwrap().collect();
    if std::env::var("PRINT").is_ok() {
        for r in rows
            .iter()
            .filter(|r| r.t_s >= 29.0 && r.t_s < 35.0)
            .step_by(20)
        {
            println!(
                "t {:.1} de {:.2} deg alpha {:.2} deg q {:.1} dps",
                r.t_s,
                r.elevator_rad.unwrap().to_degrees(),
                r.truth.alpha_rad.unwrap().to_degrees(),
                r.gyro_body_radps[1].to_degrees()
            );
        }
        let a: Vec<f64> = rows
            .iter()
            .map(|r| r.truth.alpha_rad.unwrap().to_degrees())
            .collect();
        let m = a.iter().sum::<f64>() / a.len() as f64;
        println!(
            "alpha mean {m:.2} sd {:.2}",
            (a.iter().map(|x| (x - m).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
        );
    }
    let mut ac = Aircraft::load(&sc.aircraft).unwrap();
    // CORRECT=id=value,...: the model starts from these corrections
    if let Ok(c) = std::env::var("CORRECT") {
        for kv in c.split(',') {
            let (id, v) = kv.split_once('=').unwrap();
            ac.corrections.insert(id.into(), v.parse().unwrap());
        }
    }
    let t = std::time::Instant::now();
    let none = std::env::var("AIRCRAFT").is_ok_and(|v| v == "none");
    let d = diagnose(
        &rows,
        if none { None } else { Some(&ac) },
        &DiagnoseOptions {
            only: std::env::var("ONLY")
                .ok()
                .map(|v| v.split(',').map(String::from).collect()),
            ..Default::default()
        },
    )
    .unwrap();
    eprintln!("diagnosis {:.1} s", t.elapsed().as_secs_f64());
    print_series(&d);
    for f in &d.effects {
        match (f.onset_s, f.onset_range_s) {
            (Some(t), Some((a, b))) => println!(
                "found {} {:.4} from {t:.1} s ({a:.1}..{b:.1})",
                f.id, f.value
            ),
            _ => println!("found {} {:.4}", f.id, f.value),
        }
        for r in &f.rivals {
            println!(
                "  rival {} {:.4} corr {:.3} gain ratio {:.2} dBIC {:+.1}",
                r.id, r.value, r.correlation, r.holdout_gain_ratio, r.delta_bic_vs_named
            );
        }
    }
    for c in &d.candidates {
        println!(
            "r{} {:18} {:>10.4} ±{:<9.4} gain {:>7.4} tot {:>7.4} dBIC {:>9.1} {}",
            c.round,
            c.id,
            c.value,
            c.sigma,
            c.holdout_gain,
            c.holdout_gain_total,
            c.delta_bic,
            if c.accepted { "ACCEPTED" } else { "" }
        );
    }
    println!("before {:?}", d.residual_rms_before);
    println!("after  {:?}", d.residual_rms_after);
    for b in d
        .conditions
        .iter()
        .filter(|b| b.condition == "alpha_deg" || b.condition == "airspeed_mps")
    {
        println!(
            "{} {:.1}..{:.1} n{} acc_z {:.3} acc_x {:.3} pitot {:.3}",
            b.condition,
            b.range.0,
            b.range.1,
            b.count,
            b.rms_before.get("acc_z").unwrap_or(&f64::NAN),
            b.rms_before.get("acc_x").unwrap_or(&f64::NAN),
            b.rms_before.get("pitot").unwrap_or(&f64::NAN)
        );
    }
    if let Ok(cond) = std::env::var("BINS") {
        for b in d.conditions.iter().filter(|b| b.condition == cond) {
            let f = |m: &std::collections::BTreeMap<String, f64>, c: &str| {
                *m.get(c).unwrap_or(&f64::NAN)
            };
            println!(
                "{} {:.1}..{:.1} n{} acc_z {:.3}->{:.3} acc_x {:.4}->{:.4} pitot {:.3}->{:.3}",
                b.condition,
                b.range.0,
                b.range.1,
                b.count,
                f(&b.rms_before, "acc_z"),
                f(&b.rms_after, "acc_z"),
                f(&b.rms_before, "acc_x"),
                f(&b.rms_after, "acc_x"),
                f(&b.rms_before, "pitot"),
                f(&b.rms_after, "pitot"),
            );
        }
    }
    if let Ok(thr) = std::env::var("QABS") {
        let thr: f64 = thr.parse().unwrap();
        let s = &d.series;
        let idx: Vec<usize> = (0..s.t_s.len())
            .filter(|&k| s.condition[k].pitch_rate_dps.abs() > thr)
            .collect();
        for (c, name) in [(6, "acc_z"), (4, "acc_x")] {
            let rms = |rs: &Vec<[f64; 7]>| {
                let x: Vec<f64> = idx
                    .iter()
                    .map(|&k| rs[k][c])
                    .filter(|v| v.is_finite())
                    .collect();
                (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
            };
            println!(
                "|q| > {thr} dps: n {} {name} raw RMS {:.4} -> {:.4}",
                idx.len(),
                rms(&s.before),
                rms(&s.after)
            );
        }
    }
    if std::env::var("DECOMPOSE").is_ok() {
        decompose(&rows, &d);
    }
    // mean residual per alpha bin
    let s = &d.series;
    let mut bins = [(0.0f64, 0usize, 0.0f64); 8];
    for (k, c) in s.condition.iter().enumerate() {
        let b = ((c.alpha_deg + 2.0) / 2.0).floor().clamp(0.0, 7.0) as usize;
        let src = if std::env::var("AFTER").is_ok() {
            &s.after
        } else {
            &s.before
        };
        let r = src[k][6];
        if r.is_finite() {
            bins[b].0 += r;
            bins[b].1 += 1;
            bins[b].2 += src[k][4];
        }
    }
    for (b, (sum, n, sx)) in bins.iter().enumerate() {
        if *n > 0 {
            println!(
                "alpha {:>3}..{:>3} deg: n {:5} mean acc_z res {:+.3} deg, acc_x {:+.3}",
                -2 + 2 * b as i32,
                b as i32 * 2,
                n,
                sum / *n as f64,
                sx / *n as f64
            );
        }
    }
}
// (no-aircraft variant is selected with AIRCRAFT=none)
/// The wind-triangle AoA's error budget at every epoch (DECOMPOSE=1): the gust part (the
/// segment's wind instead of the true wind, with true velocity and attitude) and the
/// sensor part (measured velocity and attitude against the true ones), as 1-s RMS.
fn decompose(rows: &[airdata::flightlog::Row], d: &airdata::diagnose::Diagnosis) {
    use airdata::frames::{air_data, r_ned_from_body};
    use nalgebra::Vector3;
    let s = &d.series;
    let mut gust = Vec::new();
    let mut sensor = Vec::new();
    for (k, t) in s.t_s.iter().enumerate() {
        let i = rows
            .partition_point(|r| r.t_s < *t - 1e-9)
            .min(rows.len() - 1);
        let r = &rows[i];
        let seg = d
            .segments
            .iter()
            .find(|g| *t >= g.t_s.0 - 1e-9 && *t <= g.t_s.1 + 1e-9)
            .unwrap_or(&d.segments[0]);
        let w = Vector3::from(seg.wind_ned_mps);
        let e = r.truth.euler_rad.unwrap();
        let v = Vector3::from(r.truth.vel_ned_mps.unwrap());
        let rm = r_ned_from_body(e[0], e[1], e[2]);
        let a_seg = air_data(&(rm.transpose() * (v - w))).alpha_rad.to_degrees();
        let a_true = r.truth.alpha_rad.unwrap().to_degrees();
        gust.push(a_seg - a_true);
        sensor.push(s.condition[k].alpha_deg - a_seg);
    }
    let rms1 = |x: &[f64]| {
        let m: Vec<f64> = x
            .chunks(5)
            .map(|c| c.iter().sum::<f64>() / c.len() as f64)
            .collect();
        (m.iter().map(|v| v * v).sum::<f64>() / m.len() as f64).sqrt()
    };
    let raw = |x: &[f64]| (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
    println!(
        "AoA error budget: gust 1-s {:.3} raw {:.3} deg; sensors 1-s {:.3} raw {:.3} deg",
        rms1(&gust),
        raw(&gust),
        rms1(&sensor),
        raw(&sensor)
    );
}

/// SERIES=from,to: the residuals after, per epoch, between two times (s).
#[allow(dead_code)]
fn print_series(d: &airdata::diagnose::Diagnosis) {
    let Ok(range) = std::env::var("SERIES") else {
        return;
    };
    let (a, b) = range.split_once(',').unwrap();
    let (a, b): (f64, f64) = (a.parse().unwrap(), b.parse().unwrap());
    let s = &d.series;
    for (k, t) in s
        .t_s
        .iter()
        .enumerate()
        .filter(|(_, t)| **t >= a && **t <= b)
    {
        let r = s.after[k];
        println!(
            "t {t:7.1} alpha {:6.2} va {:5.1} | {}",
            s.condition[k].alpha_deg,
            s.condition[k].airspeed_mps,
            r.iter()
                .map(|x| format!("{x:8.3}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
}
