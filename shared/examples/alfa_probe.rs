//! Research probe: the real ALFA flight with a sensor effect hidden in the log.
//! `cargo run --release -p airdata --example alfa_probe -- LOG accel_bias_z=0.4`
#![allow(clippy::unwrap_used, clippy::expect_used)]
use airdata::diagnose::{diagnose, DiagnoseOptions};
use airdata::flightlog::FlightLogReader;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut rows: Vec<_> = FlightLogReader::open(&args[0])
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    for a in &args[1..] {
        let (id, v) = a.split_once('=').unwrap();
        let v: f64 = v.parse().unwrap();
        match id {
            "accel_bias_x" => rows.iter_mut().for_each(|r| r.acc_body_mps2[0] += v),
            "accel_bias_y" => rows.iter_mut().for_each(|r| r.acc_body_mps2[1] += v),
            "accel_bias_z" => rows.iter_mut().for_each(|r| r.acc_body_mps2[2] += v),
            "pitot_scale" => rows.iter_mut().for_each(|r| {
                if let Some(p) = r.pitot_mps.as_mut() {
                    *p *= v
                }
            }),
            "gnss_latency_s" => {
                let src: Vec<(f64, Option<[f64; 3]>)> =
                    rows.iter().map(|r| (r.t_s, r.gnss_vel_ned_mps)).collect();
                for r in rows.iter_mut() {
                    if r.gnss_vel_ned_mps.is_some() {
                        // the velocity v seconds earlier, interpolated between GNSS samples
                        let t = r.t_s - v;
                        let g: Vec<&(f64, Option<[f64; 3]>)> =
                            src.iter().filter(|x| x.1.is_some()).collect();
                        let i = g.partition_point(|x| x.0 <= t);
                        r.gnss_vel_ned_mps = if i == 0 || i >= g.len() {
                            None
                        } else {
                            let (a, b) = (g[i - 1], g[i]);
                            let f = (t - a.0) / (b.0 - a.0);
                            let (va, vb) = (a.1.unwrap(), b.1.unwrap());
                            Some([0, 1, 2].map(|k| va[k] + f * (vb[k] - va[k])))
                        };
                    }
                }
            }
            _ => panic!("{id}"),
        }
    }
    let d = diagnose(&rows, None, &DiagnoseOptions::default()).unwrap();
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
    println!(
        "before {:?}\nafter {:?}",
        d.residual_rms_before, d.residual_rms_after
    );
}
