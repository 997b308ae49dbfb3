//! How many frames per second one onboard process encodes and publishes, and the bytes per
//! second per vehicle at the default rates. Used for BENCHMARKS.md:
//!
//! `cargo run --release -p onboard --example publish_rate`
//!
//! 1. encode + put of raw frames on an advanced publisher with a loopback subscriber;
//! 2. the node's core alone (`onboard::pipeline`: every estimator, decimation 1, estimates at
//!    10 Hz, wire encoding) on frames simulated beforehand, then the whole node on the same
//!    frames with Zenoh, as fast as it goes (heartbeat 10 ms, so the end-of-flight linger
//!    of five heartbeats adds 50 ms);
//! 3. the node at its defaults on 60 s of `wenz2016`: bytes per second per vehicle.

use airdata::estimators::SensorFrame;
use airdata::sim::{Scenario, SimOptions, Simulation};
use airdata::{keys, wire};
use onboard::node::{run_node, zenoh_config, NodeConfig, Source, SourceSpec};
use onboard::pipeline::Pipeline;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;
use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

fn source(duration_s: f64) -> Result<Source, Box<dyn std::error::Error + Send + Sync>> {
    Ok(Source::open(&SourceSpec::Sim {
        scenario: "wenz2016".into(),
        options: SimOptions {
            duration_s: Some(duration_s),
            ..Default::default()
        },
    })?)
}

type Simulated = (airdata::estimators::AircraftInfo, bool, Vec<SensorFrame>);

/// A `wenz2016` flight simulated beforehand (so the simulator's time is not the node's).
fn simulated(duration_s: f64) -> Result<Simulated, Box<dyn std::error::Error + Send + Sync>> {
    let sc = Scenario::load("wenz2016")?;
    let options = SimOptions {
        duration_s: Some(duration_s),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options)?;
    let info = airdata::estimators::AircraftInfo::from_aircraft(sim.aircraft());
    Ok((info, true, sim.map(|r| SensorFrame::from(&r)).collect()))
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let node = zenoh::open(zenoh_config(None, &[], &["tcp/127.0.0.1:0".into()], false)?).await?;
    let ep = node
        .info()
        .locators()
        .await
        .iter()
        .find(|l| l.protocol().as_str() == "tcp")
        .map(|l| l.to_string())
        .ok_or("no tcp locator")?;
    let ground = zenoh::open(zenoh_config(None, &[ep], &[], false)?).await?;
    let received = Arc::new(AtomicU64::new(0));
    let r2 = received.clone();
    let _sub = ground
        .declare_subscriber("airdata/**")
        .callback(move |_| {
            r2.fetch_add(1, Ordering::Relaxed);
        })
        .await?;
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;

    // 1. encode + publish
    let sc = Scenario::load("wenz2016")?;
    let frames: Vec<SensorFrame> = Simulation::new(
        &sc,
        &SimOptions {
            duration_s: Some(100.0),
            ..Default::default()
        },
    )?
    .map(|r| SensorFrame::from(&r))
    .collect();
    let publisher = node
        .declare_publisher(keys::sensors("bench"))
        .cache(CacheConfig::default().max_samples(256))
        .sample_miss_detection(
            MissDetectionConfig::default().heartbeat(std::time::Duration::from_millis(500)),
        )
        .publisher_detection()
        .await?;
    let t0 = Instant::now();
    let mut bytes = 0usize;
    for f in &frames {
        let b = wire::encode_frame(&wire::quantize_frame(f));
        bytes += b.len();
        publisher.put(b).await?;
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "encode+publish: {} frames in {secs:.3} s = {:.0} frames/s ({:.1} bytes/frame average)",
        frames.len(),
        frames.len() as f64 / secs,
        bytes as f64 / frames.len() as f64
    );
    publisher.undeclare().await?;

    // 2. the core alone, then the whole node, as fast as possible, on frames simulated first
    let (info, has_controls, frames) = simulated(300.0)?;
    let mut cfg = NodeConfig::new("bench-fast");
    cfg.speed = f64::INFINITY;
    cfg.raw_decimation = 1;
    cfg.heartbeat_s = 0.01;
    let (ests, skipped) = airdata::estimators::build_all(&info, has_controls);
    let n_est = ests.len();
    let flight = airdata::protocol::FlightId::new(0, 0);
    let mut core = Pipeline::new(cfg.clone(), flight, ests, skipped, Instant::now());
    let t0 = Instant::now();
    let mut out = 0usize;
    for f in &frames {
        out += core.frame(*f, Instant::now()).len();
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "node core, {n_est} estimators, every frame encoded: {} frames in {secs:.3} s = {:.0} frames/s ({out} messages)",
        frames.len(),
        frames.len() as f64 / secs
    );
    let replay = Source {
        info,
        channels: airdata::estimators::Channels {
            gnss: true,
            pitot: true,
            controls: has_controls,
        },
        frames: Box::new(frames.into_iter().map(Ok)),
        live: None,
    };
    let t0 = Instant::now();
    let report = run_node(&node, replay, cfg, std::future::pending()).await?;
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "node, {n_est} estimators, every frame published: {} frames in {secs:.3} s = {:.0} frames/s",
        report.frames_published,
        report.frames_published as f64 / secs
    );

    // 3. defaults: bytes per second per vehicle
    let cfg = NodeConfig {
        speed: f64::INFINITY,
        ..NodeConfig::new("bench-default")
    };
    let report = run_node(&node, source(60.0)?, cfg, std::future::pending()).await?;
    println!(
        "defaults (raw at 50 Hz, estimates 10 Hz x {} estimators, status 1 Hz): {} bytes in 60 s of flight = {:.0} bytes/s per vehicle; {} raw frames, {} estimates",
        report.estimates_published / 600,
        report.bytes_published,
        report.bytes_published as f64 / 60.0,
        report.frames_published,
        report.estimates_published
    );
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    println!(
        "loopback subscriber received {} samples",
        received.load(Ordering::Relaxed)
    );
    ground.close().await?;
    node.close().await?;
    Ok(())
}
