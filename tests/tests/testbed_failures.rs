//! The five pitot failures on the JSBSim test-bed flights (airframes and a simulator not
//! ours): each failure applied to the logged pitot reading from 220 s on, as the simulator's
//! failure model does to its own (`shared/src/sim/pitot_failure.rs`), and our monitor and
//! PX4's default checks run on the result.
//!
//! The log has the reading, not its parts, so: stuck holds the reading; blockage keeps the
//! dynamic pressure read at the onset plus the static pressure lost since (ISA, from the
//! true altitude) with the generator's 1.5 Pa sensor noise; icing scales the dynamic pressure read; water takes 10 % of it and adds
//! +-50 % spikes (Poisson, once a second, 0.2-1 s, a fixed-seed generator); disconnection
//! leaves a pressure noise of 1 Pa. Tuning and held-out flights are reported apart.
//!
//! The synthetic airspeed after a failure at 170 s (the flights last 361 s): its error
//! against the truth over the minutes 0-1 and 2-3 after the onset.
//!
//! `cargo test --release -p airdata-e2e --test testbed_failures -- --nocapture` prints the tables.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::SensorFrame;
use airdata::flightlog::{FlightLogReader, Row};
use airdata::health::monitor::{AirspeedMonitor, MonitorConfig};
use airdata::health::px4_checks::{Px4Checks, Px4ChecksConfig};
use std::path::PathBuf;

const ONSET_S: f64 = 220.0;
const FAILURES: [&str; 5] = [
    "stuck",
    "blockage",
    "icing 0.5/min",
    "water 1/s",
    "disconnect",
];

fn flights() -> Vec<PathBuf> {
    airdata_e2e::testbed_flights()
}

/// ISA static pressure at a height, Pa (only its differences are used).
fn static_pa(h_m: f64) -> f64 {
    101_325.0 * (1.0 - 2.255_77e-5 * h_m).powf(5.255_88)
}

/// A deterministic uniform generator in [0, 1) (xorshift).
struct Uniform(u64);

impl Uniform {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The failure's memory over a flight.
struct Failing {
    kind: usize,
    held: Option<f64>,
    trapped: Option<(f64, f64)>,
    spike: Option<(f64, f64)>,
    last_t_s: f64,
    rng: Uniform,
}

impl Failing {
    fn new(kind: usize) -> Self {
        Self {
            kind,
            held: None,
            trapped: None,
            spike: None,
            last_t_s: 0.0,
            rng: Uniform(0x9e37_79b9_7f4a_7c15),
        }
    }

    /// The failed reading of a healthy one `p` at time `t` (onset passed), m/s.
    fn reading(&mut self, row: &Row, p: f64) -> f64 {
        let rho = row.rho_kgm3.unwrap_or(1.225);
        let q = 0.5 * rho * p * p;
        let from_q = |q: f64| (2.0 * q.max(0.0) / rho).sqrt();
        let dt = (row.t_s - self.last_t_s).max(0.0);
        self.last_t_s = row.t_s;
        match self.kind {
            0 => *self.held.get_or_insert(p),
            1 => {
                // the static pressure at the true height (the altimeter reads it with its
                // own noise, which the monitor then sees)
                let h = row.truth.alt_m.unwrap_or(row.alt_m);
                let (q0, p0) = *self.trapped.get_or_insert((q, static_pa(h)));
                // the sensor's own noise stays: 1.5 Pa as the generator's (uniform here)
                let noise = 1.5 * 3f64.sqrt() * (2.0 * self.rng.next() - 1.0);
                from_q(q0 + p0 - static_pa(h) + noise)
            }
            2 => from_q(q * (1.0 - 0.5 * (row.t_s - ONSET_S) / 60.0).max(0.0)),
            3 => {
                if self.rng.next() < 1.0 - (-dt).exp() {
                    let sign = if self.rng.next() < 0.5 { 1.0 } else { -1.0 };
                    self.spike = Some((row.t_s + 0.2 + 0.8 * self.rng.next(), sign));
                }
                let spike = match self.spike {
                    Some((until, sign)) if row.t_s < until => 0.5 * sign,
                    _ => 0.0,
                };
                from_q(0.9 * q) * (1.0 + spike)
            }
            _ => from_q(2.0 * (self.rng.next() - 0.5)),
        }
    }
}

/// When each monitor declared the pitot failed on a flight with failure `kind` (or none).
fn run(rows: &[Row], kind: Option<usize>) -> (Option<f64>, Option<f64>) {
    let mut ours = AirspeedMonitor::new(MonitorConfig::default());
    let mut px4 = Px4Checks::new(Px4ChecksConfig::default());
    let mut failing = kind.map(Failing::new);
    for row in rows {
        let mut frame = SensorFrame::from(row);
        if let (Some(f), Some(p), true) = (failing.as_mut(), frame.pitot_mps, row.t_s >= ONSET_S) {
            frame.pitot_mps = Some(f.reading(row, p));
        }
        ours.step(&frame);
        px4.step(&frame);
    }
    (ours.health().failed_at_s, px4.status().invalid.map(|i| i.0))
}

fn cell(t: Option<f64>) -> String {
    t.map_or("never".into(), |t| format!("{:.1} s", t - ONSET_S))
}

fn median(mut d: Vec<f64>) -> f64 {
    d.sort_by(f64::total_cmp);
    d[(d.len() - 1) / 2]
}

#[test]
fn pitot_failures_on_airframes_we_never_tuned_on() {
    let mut problems = Vec::new();
    let all: Vec<(String, Vec<Row>)> = flights()
        .iter()
        .map(|p| {
            let name = p
                .file_name()
                .unwrap()
                .to_string_lossy()
                .replace(".csv.gz", "");
            let rows = FlightLogReader::open(p)
                .unwrap()
                .map(|r| r.unwrap())
                .collect();
            (name, rows)
        })
        .collect();
    for held_out in [false, true] {
        let set: Vec<_> = all
            .iter()
            .filter(|(n, _)| n.contains("heldout") == held_out)
            .collect();
        let label = if held_out { "held-out" } else { "tuning" };
        println!("\n{label} test-bed flights, failure at {ONSET_S} s: ours / PX4's checks\n");
        println!("| flight | clean | {} |", FAILURES.join(" | "));
        println!("|---|---|{}", "---|".repeat(FAILURES.len()));
        let mut delays = vec![(Vec::new(), Vec::new()); FAILURES.len()];
        for (name, rows) in &set {
            let (clean_ours, clean_px4) = run(rows, None);
            if clean_ours.is_some() {
                problems.push(format!("{name}: false alarm at {clean_ours:?}"));
            }
            let mut cells = vec![format!(
                "{} / {}",
                clean_ours.map_or("none".into(), |t| format!("{t:.1} s")),
                clean_px4.map_or("none".into(), |t| format!("{t:.1} s"))
            )];
            for (k, d) in delays.iter_mut().enumerate() {
                let (ours, px4) = run(rows, Some(k));
                // an alarm the clean flight raised too is no detection
                let px4 = px4.filter(|t| clean_px4.is_none_or(|t0| *t < t0 - 0.5));
                if ours.is_some_and(|t| t < ONSET_S) {
                    problems.push(format!("{name} {}: alarm before the onset", FAILURES[k]));
                }
                cells.push(format!("{} / {}", cell(ours), cell(px4)));
                d.0.push(ours.map_or(f64::INFINITY, |t| t - ONSET_S));
                d.1.push(px4.map_or(f64::INFINITY, |t| t - ONSET_S));
            }
            println!("| {name} | {} |", cells.join(" | "));
        }
        let medians: Vec<String> = delays
            .iter()
            .enumerate()
            .map(|(k, (o, p))| {
                let (o, p) = (median(o.clone()), median(p.clone()));
                // beaten, or both never (a blockage in level flight reads right: nothing
                // can see it until the altitude changes)
                if o > p || (o == p && o.is_finite()) {
                    problems.push(format!(
                        "{label} {}: median {o} not below PX4's {p}",
                        FAILURES[k]
                    ));
                }
                format!("{o:.1} / {p:.1} s")
            })
            .collect();
        println!("| median | | {} |", medians.join(" | "));
    }
    assert!(problems.is_empty(), "{problems:#?}");
}

/// The synthetic airspeed's onset, s: the minute 2-3 after it ends before the flight does.
const SYNTHETIC_ONSET_S: f64 = 170.0;

/// Per window (minutes 0-1, 2-3 after the onset): squared errors of the monitor's
/// synthetic airspeed and of `|v - w_steady|` with the true steady wind (the gust floor),
/// samples, samples within 2 sigma.
fn synthetic(rows: &[Row], kind: usize) -> [(f64, f64, u32, u32); 2] {
    let mut ours = AirspeedMonitor::new(MonitorConfig::default());
    let mut failing = Failing::new(kind);
    let mut out = [(0.0, 0.0, 0, 0); 2];
    for row in rows {
        let mut frame = SensorFrame::from(row);
        if let (Some(p), true) = (frame.pitot_mps, row.t_s >= SYNTHETIC_ONSET_S) {
            frame.pitot_mps = Some(failing.reading(row, p));
        }
        let h = ours.step(&frame);
        let t = &row.truth;
        let (Some(s), Some(va), Some(v), Some(w)) = (
            h.synthetic_airspeed_mps,
            t.airspeed_mps,
            t.vel_ned_mps,
            t.wind_steady_ned_mps,
        ) else {
            continue;
        };
        let minutes = (row.t_s - SYNTHETIC_ONSET_S) / 60.0;
        let k = match minutes {
            m if (0.0..1.0).contains(&m) => 0,
            m if (2.0..3.0).contains(&m) => 1,
            _ => continue,
        };
        let floor = (v[0] - w[0]).hypot(v[1] - w[1]).hypot(v[2]) - va;
        let e = s.value - va;
        let o = &mut out[k];
        *o = (
            o.0 + e * e,
            o.1 + floor * floor,
            o.2 + 1,
            o.3 + u32::from(e.abs() <= 2.0 * s.sigma),
        );
    }
    out
}

#[test]
fn synthetic_airspeed_on_airframes_we_never_tuned_on() {
    println!("\nsynthetic airspeed after a failure at {SYNTHETIC_ONSET_S} s (test bed): RMSE");
    println!("\n| flight | failure | 0-1 min | 2-3 min | gust floor 2-3 min | within 2 sigma |");
    println!("|---|---|---|---|---|---|");
    let mut problems = Vec::new();
    for p in flights() {
        let name = p
            .file_name()
            .unwrap()
            .to_string_lossy()
            .replace(".csv.gz", "");
        let rows: Vec<Row> = FlightLogReader::open(&p)
            .unwrap()
            .map(|r| r.unwrap())
            .collect();
        for (kind, label) in [(0, "stuck"), (2, "icing 0.5/min")] {
            let w = synthetic(&rows, kind);
            let rmse = w.map(|(s, _, n, _)| (n > 0).then(|| (s / f64::from(n)).sqrt()));
            let floor = (w[1].1 / f64::from(w[1].2.max(1))).sqrt();
            let (inside, n) = w.iter().fold((0, 0), |(i, m), o| (i + o.3, m + o.2));
            let cell = |r: Option<f64>| r.map_or("-".into(), |r| format!("{r:.2} m/s"));
            println!(
                "| {name} | {label} | {} | {} | {floor:.2} m/s | {:.0} % |",
                cell(rmse[0]),
                cell(rmse[1]),
                100.0 * f64::from(inside) / f64::from(n.max(1))
            );
            // measured on these flights: within 0.6 m/s of the gust floor (which is 1.0-1.6
            // m/s in their moderate turbulence), or the 1 m/s where it is lower
            let bound = 1.0f64.max(floor + 0.6);
            if rmse[1].is_none_or(|r| r > bound) {
                problems.push(format!(
                    "{name} {label}: RMSE at 3 min {:?} > {bound:.2}",
                    rmse[1]
                ));
            }
            // the first minute after a freeze in a turbulent loiter is the worst (58 % on
            // rascal_loiter_turb: the frozen wind is 1.6 m/s off): 70 % over both minutes
            if f64::from(inside) < 0.7 * f64::from(n) {
                problems.push(format!("{name} {label}: {inside} of {n} within 2 sigma"));
            }
        }
    }
    assert!(problems.is_empty(), "{problems:#?}");
}
