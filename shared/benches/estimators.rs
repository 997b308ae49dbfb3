//! Time per step of each estimator, a whole-log replay, and the simulator's speed.
//!
//! `cargo bench -p airdata --bench estimators` (results in BENCHMARKS.md).

use airdata::estimators::{build_all, AircraftInfo, SensorFrame};
use airdata::eval::{evaluate, EvalOptions};
use airdata::flightlog::Row;
use airdata::sim::{Scenario, SimOptions, Simulation};
use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion, Throughput};

fn flight(duration_s: f64) -> (Vec<Row>, AircraftInfo) {
    let sc = Scenario::load("wenz2016").unwrap_or_else(|e| panic!("{e}"));
    let options = SimOptions {
        duration_s: Some(duration_s),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap_or_else(|e| panic!("{e}"));
    let info = AircraftInfo::from_aircraft(sim.aircraft());
    (sim.collect(), info)
}

fn per_step(c: &mut Criterion) {
    let (rows, info) = flight(120.0);
    let frames: Vec<SensorFrame> = rows.iter().map(SensorFrame::from).collect();
    let mut group = c.benchmark_group("estimator_step");
    group.throughput(Throughput::Elements(frames.len() as u64));
    let (ests, _) = build_all(&info, true);
    for (k, est) in ests.iter().enumerate() {
        let name = est.name();
        group.bench_function(name, |b| {
            b.iter_batched(
                || build_all(&info, true).0.remove(k),
                |mut est| {
                    for f in &frames {
                        black_box(est.step(f));
                    }
                },
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

fn replay(c: &mut Criterion) {
    let (rows, info) = flight(900.0);
    let mut group = c.benchmark_group("replay");
    group.sample_size(10);
    group.throughput(Throughput::Elements(rows.len() as u64));
    group.bench_function("wenz2016_900s_all_estimators", |b| {
        b.iter(|| {
            let (mut ests, skipped) = build_all(&info, true);
            black_box(evaluate(
                "bench",
                rows.iter().cloned(),
                &mut ests,
                skipped,
                &EvalOptions {
                    convergence_s: 60.0,
                    ..Default::default()
                },
                |_, _, _| {},
            ))
        })
    });
    group.finish();
}

fn simulator(c: &mut Criterion) {
    let sc = Scenario::load("wenz2016").unwrap_or_else(|e| panic!("{e}"));
    let mut group = c.benchmark_group("simulator");
    group.sample_size(10);
    group.throughput(Throughput::Elements(6001));
    group.bench_function("wenz2016_60s_100hz", |b| {
        b.iter(|| {
            let options = SimOptions {
                duration_s: Some(60.0),
                ..Default::default()
            };
            let sim = Simulation::new(&sc, &options).unwrap_or_else(|e| panic!("{e}"));
            black_box(sim.count())
        })
    });
    group.finish();
}

/// All seven estimators of `vehicles` vehicles stepped frame by frame in turn, as a ground
/// station re-runs a fleet: each vehicle's state is cold in the cache by its next frame.
/// Throughput: vehicle-frames (one frame through one vehicle's seven estimators).
fn fleet_interleaved(c: &mut Criterion) {
    let (rows, info) = flight(20.0);
    let frames: Vec<SensorFrame> = rows.iter().map(SensorFrame::from).step_by(2).collect();
    let mut group = c.benchmark_group("fleet_interleaved");
    group.sample_size(10);
    for vehicles in [1usize, 200] {
        group.throughput(Throughput::Elements((frames.len() * vehicles) as u64));
        group.bench_function(format!("{vehicles}_vehicles"), |b| {
            b.iter_batched(
                || {
                    (0..vehicles)
                        .map(|_| build_all(&info, true).0)
                        .collect::<Vec<_>>()
                },
                |mut fleet| {
                    for f in &frames {
                        for ests in &mut fleet {
                            for e in ests.iter_mut() {
                                black_box(e.step(f));
                            }
                        }
                    }
                },
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, per_step, replay, simulator, fleet_interleaved);
criterion_main!(benches);
