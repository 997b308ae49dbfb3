//! Research probe (issue 17): which frozen wind gives the best synthetic airspeed after a
//! pitot failure at 300 s. On the clean flight (a stuck pitot changes nothing before its
//! onset), candidate winds known at the onset, the synthetic airspeed `|v_gnss - w|` over
//! the minutes 0-1, 2-3 and 9-10 after it, against the truth's airspeed.
//! `cargo run --release -p airdata --example synthetic_probe -- wenz2016:1 borup2016:12`
#![allow(clippy::unwrap_used, clippy::expect_used)]
use airdata::estimators::px4_wind::Px4Wind;
use airdata::estimators::recommended::{Recommended, RecommendedConfig};
use airdata::estimators::{AircraftInfo, Estimator, SensorFrame};
use airdata::health::monitor::{AirspeedMonitor, MonitorConfig};
use airdata::sim::wind::Turbulence;
use airdata::sim::{Scenario, SimOptions, Simulation};

const ONSET_S: f64 = 300.0;

fn main() {
    for arg in std::env::args().skip(1) {
        let mut it = arg.split(':');
        let name = it.next().unwrap();
        let seed: u64 = it.next().unwrap().parse().unwrap();
        let calm = it.next() == Some("calm");
        probe(name, seed, calm);
    }
}

fn probe(name: &str, seed: u64, calm: bool) {
    let mut sc = Scenario::load(name).unwrap();
    if calm {
        sc.wind.turbulence = Turbulence::None;
    }
    let options = SimOptions {
        duration_s: Some(ONSET_S + 630.0),
        seed: Some(seed),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap();
    let info = AircraftInfo::from_aircraft(sim.aircraft());
    let rows: Vec<_> = sim.collect();
    let mut px4 = Px4Wind::new(Default::default());
    let mut rec = Recommended::new(RecommendedConfig::for_aircraft(&info));
    let mut mon = AirspeedMonitor::new(MonitorConfig::default());
    // per candidate: (label, sum, n) of winds before the onset
    let mut px4_hist: Vec<(f64, [f64; 2])> = Vec::new();
    let mut rec_hist: Vec<(f64, [f64; 2])> = Vec::new();
    let mut truth_hist: Vec<(f64, [f64; 2])> = Vec::new();
    let mut reference = None;
    for r in rows.iter().filter(|r| r.t_s < ONSET_S) {
        let f = SensorFrame::from(r);
        let w = px4.step(&f);
        px4_hist.push((r.t_s, [0, 1].map(|k| w.wind_steady_ned_mps[k].value)));
        let w = rec.step(&f);
        rec_hist.push((r.t_s, [0, 1].map(|k| w.wind_steady_ned_mps[k].value)));
        let ws = r.truth.wind_steady_ned_mps.unwrap();
        truth_hist.push((r.t_s, [ws[0], ws[1]]));
        reference = mon.step(&f).reference_wind_ne_mps;
    }
    let mean = |h: &[(f64, [f64; 2])], from: f64, to: f64| {
        let s: Vec<_> = h.iter().filter(|x| (from..to).contains(&x.0)).collect();
        let n = s.len() as f64;
        [0, 1].map(|k| s.iter().map(|x| x.1[k]).sum::<f64>() / n)
    };
    let t = ONSET_S;
    let cands: Vec<(String, [f64; 2])> = vec![
        ("truth steady at onset".into(), truth_hist.last().unwrap().1),
        ("monitor reference".into(), reference.unwrap()),
        ("px4 mean 60 s lag 0".into(), mean(&px4_hist, t - 60.0, t)),
        ("px4 mean 120 s lag 0".into(), mean(&px4_hist, t - 120.0, t)),
        ("px4 mean 180 s lag 0".into(), mean(&px4_hist, t - 180.0, t)),
        ("px4 latest".into(), px4_hist.last().unwrap().1),
        ("rec latest".into(), rec_hist.last().unwrap().1),
        ("rec mean 60 s lag 0".into(), mean(&rec_hist, t - 60.0, t)),
        ("rec mean 120 s lag 0".into(), mean(&rec_hist, t - 120.0, t)),
        (
            "rec mean 60 s lag 20".into(),
            mean(&rec_hist, t - 80.0, t - 20.0),
        ),
    ];
    println!("\n{name} seed {seed}{}", if calm { " calm" } else { "" });
    for (label, w) in cands {
        let mut acc = [(0.0, 0u32); 3];
        for r in rows.iter().filter(|r| r.t_s >= t) {
            let (Some(v), Some(va)) = (r.gnss_vel_ned_mps, r.truth.airspeed_mps) else {
                continue;
            };
            let syn = (v[0] - w[0]).hypot(v[1] - w[1]).hypot(v[2]);
            let m = (r.t_s - t) / 60.0;
            for (k, end) in [1.0, 3.0, 10.0].iter().enumerate() {
                if (end - 1.0..*end).contains(&m) {
                    acc[k].0 += (syn - va).powi(2);
                    acc[k].1 += 1;
                }
            }
        }
        let rmse = acc.map(|(s, n)| (s / f64::from(n)).sqrt());
        let ws = truth_hist.last().unwrap().1;
        println!(
            "{label:24} w {:6.2} {:6.2} (err {:5.2} {:5.2})  rmse {:.2} {:.2} {:.2}",
            w[0],
            w[1],
            w[0] - ws[0],
            w[1] - ws[1],
            rmse[0],
            rmse[1],
            rmse[2]
        );
    }
}
