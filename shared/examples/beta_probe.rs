//! Research probe (issue 13): where the recommended sideslip's error comes from on a
//! test-bed flight. Per 30-s bin after 60 s, the RMS sideslip error of: a lateral
//! turbulence filter restarted in place whenever the recommended's gamma in use moved by
//! more than `THR` (default 0.01) from the one it started on, fed the pitot times that
//! gamma (its start gamma with `HOLD=1`); the recommended estimate (and its sources); the
//! lateral filter alone on the pitot as logged; and on the pitot times a fixed gamma
//! (`GAMMA`, default the true one from the log's truth metadata) from `STEP_T` on (1
//! before it, default 0; ramped over `RAMP_S`; with `FULL=1` that filter starts again at
//! `STEP_T`).
//! `cargo run --release -p airdata --example beta_probe -- tests/testbed/flights/talon_pitot_low8.csv.gz`
#![allow(clippy::unwrap_used, clippy::expect_used)]
use airdata::estimators::recommended::{Recommended, RecommendedConfig};
use airdata::estimators::wenz2016::{Wenz2016, Wenz2016Config};
use airdata::estimators::{AircraftInfo, Estimator, SensorFrame};
use airdata::flightlog::FlightLogReader;
use std::collections::BTreeMap;

/// Samples, squared errors (recommended, lateral, lateral on a fixed gamma), the
/// recommended's sideslip sources, squared error of the filter restarted in place.
type Bin = (f64, f64, f64, f64, BTreeMap<&'static str, u32>, f64);

fn main() {
    let path = std::env::args().nth(1).unwrap();
    let reader = FlightLogReader::open(&path).unwrap();
    let m = reader.metadata().clone();
    let info = AircraftInfo::from_metadata(&m);
    let scale: f64 = m
        .other_value("truth_pitot_scale")
        .map_or(1.0, |v| v.parse().unwrap());
    let rows: Vec<_> = reader.map(|r| r.unwrap()).collect();
    let mut rec = Recommended::new(RecommendedConfig::for_aircraft(&info));
    let mut lat = Wenz2016::new(Wenz2016Config::for_aircraft(&info, true));
    let mut lat_true = Wenz2016::new(Wenz2016Config::for_aircraft(&info, true));
    // bin -> (n, rec sq, lat sq, lat_true sq, sources)
    let mut bins: BTreeMap<i64, Bin> = BTreeMap::new();
    let thr: f64 = std::env::var("THR").map_or(0.01, |v| v.parse().unwrap());
    let hold = std::env::var("HOLD").is_ok();
    let mut pol = Wenz2016::new(Wenz2016Config::for_aircraft(&info, true));
    let (mut g0, mut g_prev, mut resets): (Option<f64>, Option<f64>, u32) = (None, None, 0);
    let mut reopened = false;
    for r in &rows {
        let f = SensorFrame::from(r);
        if let Some(g) = g_prev {
            if g0.is_none_or(|g0| (g / g0 - 1.0).abs() > thr) {
                pol.reset();
                eprintln!("reset at {:.1} gamma {g:.4}", r.t_s);
                g0 = Some(g);
                resets += 1;
            }
        }
        let mut fp = f;
        let k = if hold { g0 } else { g_prev.or(g0) };
        fp.pitot_mps = f.pitot_mps.map(|p| p * k.unwrap_or(1.0));
        let lp = pol.step(&fp);
        let e = rec.step(&f);
        g_prev = e.coefficients.gamma.map(|g| g.value);
        let l = lat.step(&f);
        let mut fc = f;
        let k: f64 = std::env::var("GAMMA").map_or(1.0 / scale, |v| v.parse().unwrap());
        let step_t: f64 = std::env::var("STEP_T").map_or(0.0, |v| v.parse().unwrap());
        let ramp_s: f64 = std::env::var("RAMP_S").map_or(0.0, |v| v.parse().unwrap());
        let frac = if ramp_s > 0.0 {
            ((r.t_s - step_t) / ramp_s).clamp(0.0, 1.0)
        } else {
            f64::from(u8::from(r.t_s >= step_t))
        };
        let k = 1.0 + (k - 1.0) * frac;
        if std::env::var("FULL").is_ok() && r.t_s >= step_t && !reopened {
            lat_true.reset();
            reopened = true;
        }
        fc.pitot_mps = f.pitot_mps.map(|p| p * k);
        let lt = lat_true.step(&fc);
        let Some(tb) = r.truth.beta_rad else { continue };
        if r.t_s < 60.0 {
            continue;
        }
        let b = bins.entry((r.t_s / 30.0) as i64 * 30).or_default();
        b.0 += 1.0;
        b.1 += (e.beta_rad.value - tb).to_degrees().powi(2);
        b.2 += (l.beta_rad.value - tb).to_degrees().powi(2);
        b.3 += (lt.beta_rad.value - tb).to_degrees().powi(2);
        b.5 += (lp.beta_rad.value - tb).to_degrees().powi(2);
        let src = e.sources.map_or("none", |s| s.beta.name());
        let g = e.coefficients.gamma.map_or(0.0, |g| g.value);
        if (r.t_s * 50.0).round() as i64 % 500 == 0 {
            eprintln!("t {:.0} recommended's gamma in use {g:.4}", r.t_s);
        }
        *b.4.entry(src).or_default() += 1;
    }
    println!("bin_s restarted_deg recommended_deg lateral_deg lateral_fixed_gamma_deg sources");
    eprintln!("restarts in place: {resets}");
    for (t, (n, a, b, c, s, d)) in bins {
        println!(
            "{t} {:.2} {:.2} {:.2} {:.2} {:?}",
            (d / n).sqrt(),
            (a / n).sqrt(),
            (b / n).sqrt(),
            (c / n).sqrt(),
            s
        );
    }
}
