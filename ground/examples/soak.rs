//! Soak test of one ground station (bounded, 127.0.0.1 only; results in BENCHMARKS.md):
//! `--vehicles N` vehicles at a time join and leave (each lives 10 to 60 s: a liveliness
//! token and raw frames at 10 Hz, pre-encoded from one simulated flight, then gone; a new id
//! takes its place), while junk payloads (random bytes, 1 byte to 2 kB, and one 1 MB
//! payload a second) arrive at `--junk-per-s` on the live vehicles' keys. The ground
//! records every flight and re-runs the estimators where it can. Every 10 s one JSON line:
//! the process's resident memory, heap in use and threads, the station's counters; at the
//! end, whether
//! every malformed payload was counted.
//!
//! `cargo run --release -p ground --example soak -- --vehicles 200 --duration-s 600 --junk-per-s 1000`

use airdata::estimators::SensorFrame;
use airdata::sim::{Scenario, SimOptions, Simulation};
use airdata::{keys, wire};
use onboard::node::zenoh_config;
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl::Block;

struct Args {
    vehicles: usize,
    duration_s: f64,
    junk_per_s: u32,
    record: bool,
}

fn args() -> anyhow::Result<Args> {
    let mut a = Args {
        vehicles: 200,
        duration_s: 600.0,
        junk_per_s: 1000,
        record: true,
    };
    let v: Vec<String> = std::env::args().skip(1).collect();
    let mut it = v.iter();
    while let Some(k) = it.next() {
        let mut val = || {
            it.next()
                .ok_or_else(|| anyhow::anyhow!("{k} needs a value"))
        };
        match k.as_str() {
            "--vehicles" => a.vehicles = val()?.parse()?,
            "--duration-s" => a.duration_s = val()?.parse()?,
            "--junk-per-s" => a.junk_per_s = val()?.parse()?,
            "--no-record" => a.record = false,
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    Ok(a)
}

/// The system allocator, counting the heap in use (a leak, as opposed to the allocator's
/// slack in the resident size).
#[global_allocator]
static ALLOCATOR: &stats_alloc::StatsAlloc<std::alloc::System> = &stats_alloc::INSTRUMENTED_SYSTEM;

/// Heap in use, MB.
fn heap_mb() -> f64 {
    let s = ALLOCATOR.stats();
    (s.bytes_allocated as f64 - s.bytes_deallocated as f64) / 1e6
}

/// Resident memory (MB) and threads of this process.
fn usage() -> (f64, u64) {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| -> f64 {
        s.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0)
    };
    (field("VmRSS:") / 1024.0, field("Threads:") as u64)
}

/// A small deterministic generator (xorshift): the soak needs no crate for its junk.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

struct Vehicle {
    id: String,
    _token: zenoh::liveliness::LivelinessToken,
    frame: usize,
    leaves_at: Instant,
}

async fn join(s: &zenoh::Session, n: &mut u64, rng: &mut Rng) -> anyhow::Result<Vehicle> {
    *n += 1;
    let id = format!("soak-{n}");
    let token = s
        .liveliness()
        .declare_token(keys::alive(&id))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(Vehicle {
        id,
        _token: token,
        frame: 0,
        leaves_at: Instant::now() + Duration::from_millis(10_000 + rng.below(50_000)),
    })
}

async fn station(addr: std::net::SocketAddr) -> serde_json::Value {
    tokio::task::spawn_blocking(move || {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(addr).ok()?;
        write!(
            s,
            "GET /api/station HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
        )
        .ok()?;
        let mut t = String::new();
        s.read_to_string(&mut t).ok()?;
        serde_json::from_str(t.split_once("\r\n\r\n")?.1).ok()
    })
    .await
    .ok()
    .flatten()
    .unwrap_or(serde_json::Value::Null)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let a = args()?;
    let z = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let ground_s = zenoh::open(zenoh_config(None, &[], &["tcp/127.0.0.1:0".into()], false)?)
        .await
        .map_err(z)?;
    let ep = ground_s.info().locators().await[0].to_string();
    let load = zenoh::open(zenoh_config(None, &[ep], &[], false)?)
        .await
        .map_err(z)?;
    let dir = tempfile::tempdir()?;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let options = ground::ServeOptions {
        token: "soak".into(),
        record: ground::record::RecordOptions {
            dir: a.record.then(|| dir.path().to_path_buf()),
            ..Default::default()
        },
        ..Default::default()
    };
    let server = tokio::spawn(ground::serve(ground_s.clone(), listener, options, async {
        let _ = stop_rx.await;
    }));
    let scenario = Scenario::load("wenz2016")?;
    let sim = Simulation::new(
        &scenario,
        &SimOptions {
            duration_s: Some(60.0),
            ..Default::default()
        },
    )?;
    // one frame in ten: 10 Hz
    let frames: Vec<Vec<u8>> = sim
        .step_by(10)
        .map(|r| wire::encode_frame(&SensorFrame::from(&r)))
        .collect();
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let (mut n, mut vehicles) = (0u64, VecDeque::new());
    for _ in 0..a.vehicles {
        vehicles.push_back(join(&load, &mut n, &mut rng).await?);
    }
    let start = Instant::now();
    let (mut junk, mut sent_frames, mut next_report) = (0u64, 0u64, 10.0);
    let tick = Duration::from_millis(100);
    let mut next = Instant::now();
    while start.elapsed().as_secs_f64() < a.duration_s {
        next += tick;
        // every vehicle's next frame; those whose time is up leave, a new one joins
        for v in vehicles.iter_mut() {
            let f = &frames[v.frame % frames.len()];
            load.put(keys::sensors(&v.id), f.clone())
                .congestion_control(Block)
                .await
                .map_err(z)?;
            v.frame += 1;
            sent_frames += 1;
        }
        let now = Instant::now();
        let leaving = vehicles.iter().filter(|v| v.leaves_at <= now).count();
        vehicles.retain(|v| v.leaves_at > now);
        for _ in 0..leaving {
            vehicles.push_back(join(&load, &mut n, &mut rng).await?);
        }
        // a tenth of a second of junk
        for k in 0..a.junk_per_s / 10 {
            let v = &vehicles[rng.below(vehicles.len() as u64) as usize];
            let key = match rng.below(4) {
                0 => keys::sensors(&v.id),
                1 => keys::estimate(&v.id, "wenz2016"),
                2 => keys::status(&v.id),
                _ => keys::end(&v.id),
            };
            let len = if k == 0 && junk % 1000 < 100 {
                1 << 20
            } else {
                1 + rng.below(2000) as usize
            };
            let bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
            // blocking, not dropped in Zenoh's queue when the machine is saturated: every
            // payload sent reaches the station, so the count can be checked
            load.put(key, bytes)
                .congestion_control(Block)
                .await
                .map_err(z)?;
            junk += 1;
        }
        let t = start.elapsed().as_secs_f64();
        if t >= next_report {
            next_report += 10.0;
            let (rss, threads) = usage();
            let s = station(addr).await;
            println!(
                "{}",
                serde_json::json!({"t_s": t.round(), "rss_mb": rss.round(),
                    "heap_mb": heap_mb().round(), "threads": threads,
                    "flights_started": n, "frames_sent": sent_frames, "junk_sent": junk,
                    "vehicles_followed": s["vehicles"], "forgotten": s["forgotten_vehicles"],
                    "refused_vehicles": s["refused_vehicles"],
                    "malformed_counted": s["malformed_payloads"],
                    "dropped_events": s["dropped_events"]})
            );
        }
        tokio::time::sleep_until(next.into()).await;
    }
    drop(vehicles);
    // the station works through what is queued: until every payload is counted, or the
    // count stops moving for 10 s
    let (mut counted, mut dropped, mut last, mut still) = (0, 0, u64::MAX, Instant::now());
    let drain = Instant::now();
    while counted + dropped < junk && still.elapsed() < Duration::from_secs(10) {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let s = station(addr).await;
        counted = s["malformed_payloads"].as_u64().unwrap_or(0);
        dropped = s["dropped_events"].as_u64().unwrap_or(0);
        if counted != last {
            (last, still) = (counted, Instant::now());
        }
    }
    let drain_s = drain.elapsed().as_secs_f64();
    let (rss, threads) = usage();
    println!(
        "{}",
        serde_json::json!({"end": true, "junk_sent": junk, "malformed_counted": counted,
            "dropped_events": dropped, "every_malformed_counted": counted + dropped >= junk,
            "drain_s": (drain_s * 10.0).round() / 10.0,
            "flights_started": n, "rss_mb": rss.round(), "heap_mb": heap_mb().round(),
            "threads": threads,
            "files": std::fs::read_dir(dir.path())?.count()})
    );
    let _ = stop_tx.send(());
    server.await??;
    load.close().await.map_err(z)?;
    ground_s.close().await.map_err(z)?;
    Ok(())
}
