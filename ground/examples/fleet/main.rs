//! Ground-station benchmarks (results in BENCHMARKS.md):
//!
//! - `latency`: one vehicle at real time; for each onboard `wenz2016` estimate, the time from
//!   its publication (seen by a subscriber in the vehicle's own session) to the moment the
//!   ground's HTTP API first returns it (a client polling `/api/vehicles/{id}/estimates` in
//!   a loop over loopback).
//! - `fleet N...`: N simulated vehicles at real time (raw frames at 50 Hz, 5 estimators
//!   each, every vehicle its own Zenoh session) and one ground (station, ground re-run,
//!   Rerun recording to a temporary folder, API); reports frames published vs received,
//!   missed samples, and the station's lag behind real time.
//!
//! - `load --vehicles N [--rate-hz 50] [--duration-s 30] [--grounds K] [--no-record]`: the
//!   ground alone in its process under N vehicles of a load generator in another
//!   (`load.rs`); with K > 1, K grounds, each its partition of the fleet, and the generator
//!   all clients of a router process; one JSON line.
//!
//! `cargo run --release -p ground --example fleet -- latency 30`
//! `cargo run --release -p ground --example fleet -- fleet 30 10 20 40`
//! `cargo run --release -p ground --example fleet -- load --vehicles 100`

mod load;

use airdata::sim::SimOptions;
use onboard::node::{run_node, zenoh_config, NodeConfig, Source, SourceSpec};
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

async fn hub() -> anyhow::Result<(zenoh::Session, String)> {
    let s = zenoh::open(
        zenoh_config(None, &[], &["tcp/127.0.0.1:0".into()], false)
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let ep = s
        .info()
        .locators()
        .await
        .iter()
        .find(|l| l.protocol().as_str() == "tcp")
        .map(|l| l.to_string())
        .ok_or_else(|| anyhow::anyhow!("no tcp locator"))?;
    Ok((s, ep))
}

async fn peer(ep: &str) -> anyhow::Result<zenoh::Session> {
    let s = zenoh::open(
        zenoh_config(None, &[ep.to_string()], &[], false).map_err(|e| anyhow::anyhow!("{e}"))?,
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    for _ in 0..100 {
        if s.info().peers_zid().await.next().is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(s)
}

fn source(seed: u64, duration_s: f64) -> anyhow::Result<Source> {
    Ok(Source::open(&SourceSpec::Sim {
        scenario: "wenz2016".into(),
        options: SimOptions {
            duration_s: Some(duration_s),
            seed: Some(seed),
            ..Default::default()
        },
    })?)
}

fn get(addr: SocketAddr, path: &str) -> anyhow::Result<serde_json::Value> {
    let mut s = std::net::TcpStream::connect(addr)?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut raw = String::new();
    s.read_to_string(&mut raw)?;
    let body = raw.split_once("\r\n\r\n").map(|x| x.1).unwrap_or("");
    Ok(serde_json::from_str(body)?)
}

async fn start_ground(
    session: zenoh::Session,
    record: Option<std::path::PathBuf>,
    vehicles: airdata::keys::VehiclePattern,
) -> anyhow::Result<(
    SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<anyhow::Result<()>>,
)> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let options = ground::ServeOptions {
        token: "bench".into(),
        record: ground::record::RecordOptions {
            dir: record,
            serve_port: None,
            flush_tick: std::env::var("FLUSH_MS")
                .ok()
                .and_then(|s| s.parse().ok())
                .map(Duration::from_millis),
            no_compact: std::env::var("NO_COMPACT").is_ok(),
        },
        crosscheck: Default::default(),
        // (a fleet larger than the default 256 would have vehicles refused)
        limits: ground::station::StationLimits {
            max_vehicles: std::env::var("MAX_VEHICLES")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(256),
            ..Default::default()
        },
        vehicles,
    };
    let h = tokio::spawn(ground::serve(session, listener, options, async {
        let _ = rx.await;
    }));
    tokio::time::sleep(Duration::from_millis(300)).await;
    Ok((addr, tx, h))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[k]
}

/// Publication times of a vehicle's onboard `wenz2016` estimates, seen by a subscriber in
/// the vehicle's own session, by the bits of their t_s.
type Published = Arc<Mutex<std::collections::HashMap<u64, Instant>>>;

async fn watch_publications(
    session: &zenoh::Session,
    vehicle: &str,
) -> anyhow::Result<(Published, zenoh::pubsub::Subscriber<()>)> {
    let published: Published = Arc::default();
    let p2 = published.clone();
    let sub = session
        .declare_subscriber(airdata::keys::estimate(vehicle, "wenz2016"))
        .callback(move |s| {
            let now = Instant::now();
            if let Ok((_, e)) = airdata::wire::decode_estimate(&s.payload().to_bytes()) {
                if let Ok(mut m) = p2.lock() {
                    m.insert(e.t_s.to_bits(), now);
                }
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok((published, sub))
}

/// Times a vehicle's onboard `wenz2016` estimates from publication to the API showing them.
struct LatencyPoller {
    addr: SocketAddr,
    path: String,
    published: Published,
    seen: std::collections::HashSet<u64>,
    latencies_ms: Vec<f64>,
    polls: u64,
}

impl LatencyPoller {
    fn new(addr: SocketAddr, vehicle: &str, published: Published) -> Self {
        Self {
            addr,
            path: format!("/api/vehicles/{vehicle}/estimates"),
            published,
            seen: Default::default(),
            latencies_ms: Vec::new(),
            polls: 0,
        }
    }

    /// One request: a new estimate in the answer is timed.
    fn poll(&mut self) {
        let Ok(v) = get(self.addr, &self.path) else {
            return;
        };
        let now = Instant::now();
        self.polls += 1;
        if let Some(t) = v["onboard"]["wenz2016"]["t_s"].as_f64() {
            if self.seen.insert(t.to_bits()) {
                if let Some(p) = self
                    .published
                    .lock()
                    .ok()
                    .and_then(|m| m.get(&t.to_bits()).copied())
                {
                    self.latencies_ms
                        .push(now.duration_since(p).as_secs_f64() * 1e3);
                }
            }
        }
    }

    fn sorted(mut self) -> Vec<f64> {
        self.latencies_ms.sort_by(f64::total_cmp);
        self.latencies_ms
    }
}

fn latency_line(lat: &[f64]) -> String {
    format!(
        "median {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} samples)",
        percentile(lat, 0.5),
        percentile(lat, 0.9),
        percentile(lat, 0.99),
        lat.last().copied().unwrap_or(f64::NAN),
        lat.len()
    )
}

async fn latency(duration_s: f64) -> anyhow::Result<()> {
    let (gs, ep) = hub().await?;
    let dir = tempfile::tempdir()?;
    let (addr, stop, server) =
        start_ground(gs, Some(dir.path().to_path_buf()), Default::default()).await?;
    let vs = peer(&ep).await?;
    let (published, _sub) = watch_publications(&vs, "bench-1").await?;
    let node_session = vs.clone();
    let node = tokio::spawn(async move {
        run_node(
            &node_session,
            source(1, duration_s)?,
            NodeConfig::new("bench-1"),
            std::future::pending(),
        )
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
    });
    let (lat, poll_ms) = tokio::task::spawn_blocking(move || {
        let mut p = LatencyPoller::new(addr, "bench-1", published);
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < duration_s + 1.0 {
            p.poll();
        }
        let period_ms = start.elapsed().as_secs_f64() * 1e3 / p.polls.max(1) as f64;
        (p.sorted(), period_ms)
    })
    .await?;
    node.await??;
    let _ = stop.send(());
    server.await??;
    println!(
        "latency onboard publish -> ground API, one vehicle (wenz2016 estimates at 10 Hz, API polled every {poll_ms:.2} ms): {}",
        latency_line(&lat)
    );
    Ok(())
}

async fn fleet(duration_s: f64, n: usize) -> anyhow::Result<bool> {
    let (gs, ep) = hub().await?;
    let dir = tempfile::tempdir()?;
    let (addr, stop, server) =
        start_ground(gs, Some(dir.path().to_path_buf()), Default::default()).await?;
    let mut sessions = Vec::new();
    for _ in 0..n {
        sessions.push(peer(&ep).await?);
    }
    // the last vehicle's estimates are timed from publication to the API, under load
    let (published, _sub) = watch_publications(&sessions[n - 1], &format!("fleet-{n}")).await?;
    let mut nodes = Vec::new();
    for (k, s) in sessions.iter().enumerate() {
        let s = s.clone();
        let id = format!("fleet-{}", k + 1);
        let src = source(k as u64 + 1, duration_s)?;
        nodes.push(tokio::spawn(async move {
            run_node(&s, src, NodeConfig::new(&id), std::future::pending())
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))
        }));
    }
    let last = format!("fleet-{n}");
    let poller = tokio::task::spawn_blocking(move || {
        // a slower poll (every ~5 ms) so the poller itself does not load the machine
        let mut p = LatencyPoller::new(addr, &last, published);
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < duration_s - 1.0 {
            p.poll();
            std::thread::sleep(Duration::from_millis(5));
        }
        p.sorted()
    });
    let mut published = Vec::new();
    for node in nodes {
        published.push(node.await??.frames_published);
    }
    let lat = poller.await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let list = tokio::task::spawn_blocking(move || get(addr, "/api/vehicles")).await??;
    let _ = stop.send(());
    server.await??;
    for s in sessions {
        let _ = s.close().await;
    }
    let mut received = 0u64;
    let mut missed = 0u64;
    let mut complete = 0usize;
    for (k, p) in published.iter().enumerate() {
        let id = format!("fleet-{}", k + 1);
        let v = list["vehicles"]
            .as_array()
            .and_then(|a| a.iter().find(|v| v["id"] == id.as_str()));
        let r = v.and_then(|v| v["frames"].as_u64()).unwrap_or(0);
        missed += v.and_then(|v| v["missed"].as_u64()).unwrap_or(0);
        received += r;
        complete += usize::from(r == *p);
    }
    let total: u64 = published.iter().sum();
    let bytes: u64 = std::fs::read_dir(dir.path())?
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
    println!(
        "{n:>4} vehicles x {duration_s} s: published {total}, received {received} ({complete}/{n} complete), missed {missed}, recordings {:.1} MB; latency of fleet-{n} to the API (polled every ~5 ms): {}",
        bytes as f64 / 1e6,
        latency_line(&lat)
    );
    Ok(received == total && missed == 0)
}

/// One log line, written to stderr whole, after its process's name, when it is dropped (a
/// line written in pieces could interleave with another process's).
struct LogLine(Vec<u8>);

impl std::io::Write for LogLine {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for LogLine {
    fn drop(&mut self) {
        // (a log line that cannot be written has nowhere else to go)
        let _ = std::io::Write::write_all(&mut std::io::stderr(), &self.0);
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    // (logs only when asked, on stderr: `RUST_LOG=ground=debug`; stdout is the JSON line)
    if let Ok(filter) = tracing_subscriber::EnvFilter::try_from_default_env() {
        // (the processes share stderr: each line names its process)
        let role = std::env::args().nth(1).unwrap_or_default();
        let prefix = format!("[{role} {}] ", std::process::id()).into_bytes();
        tracing_subscriber::fmt()
            .with_writer(move || LogLine(prefix.clone()))
            .with_ansi(false)
            .with_env_filter(filter)
            .init();
    }
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("latency") => {
            let d = args.get(1).and_then(|x| x.parse().ok()).unwrap_or(30.0);
            latency(d).await
        }
        Some("fleet") => {
            let d: f64 = args.get(1).and_then(|x| x.parse().ok()).unwrap_or(30.0);
            for n in args.iter().skip(2).filter_map(|x| x.parse::<usize>().ok()) {
                if !fleet(d, n).await? {
                    println!("sample loss at {n} vehicles");
                }
            }
            Ok(())
        }
        Some("load") => load::load(&args[1..]).await,
        Some("load-gen") => load::generator(&args[1..]).await,
        Some("load-ground") => load::ground_process(&args[1..]).await,
        Some("load-router") => load::router_process(&args[1..]).await,
        _ => anyhow::bail!(
            "usage: fleet latency [DURATION_S] | fleet fleet DURATION_S N... | fleet load \
             --vehicles N [--rate-hz 50] [--duration-s 30] [--grounds K] [--no-record]"
        ),
    }
}
