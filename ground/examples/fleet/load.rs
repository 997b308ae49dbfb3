//! `fleet load`: the ground alone under a fleet's load, in separate processes on 127.0.0.1.
//!
//! - `load-gen` (one process): N vehicles in one Zenoh session, each the onboard node
//!   itself (liveliness token, advanced publishers with caches, control queryable, the end
//!   handshake) replaying one simulated flight whose estimates were computed once: its
//!   estimators return the recorded estimates, so a vehicle costs its encoding and
//!   publishing only. It records when a few sample vehicles published each frame (a
//!   subscriber in its own session) and prints them with its totals.
//! - `load-ground` (one process): `ground serve`'s code (station, ground re-run of every
//!   estimator, Rerun recording to a temporary folder, API) listening for the generator.
//! - `load` starts both, polls the API (the sample vehicles every 100 ms, the vehicle list
//!   every second), reads the ground's CPU time and memory from /proc, and prints one JSON
//!   line.
//!
//! Latency is publish -> API, an upper bound: a poll that shows frame `t` as the latest is
//! taken as `t`'s arrival, though it may have arrived up to one frame interval before.

use airdata::estimators::{build_all, Estimate, Estimator, SensorFrame};
use onboard::node::{run_node_with, zenoh_config, NodeConfig, Source};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Vehicles whose publication times are recorded for the latency.
const SAMPLES: usize = 5;

fn unix_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> anyhow::Result<T> {
    match args.iter().position(|a| a == name) {
        None => Ok(default),
        Some(i) => args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| anyhow::anyhow!("{name} needs a value")),
    }
}

/// The id of vehicle `k` of a fleet shared by `grounds` stations: `fleet-0007` for one,
/// `fleet-g1-0007` (partition `fleet-g1-*`, the ground `k % grounds`) for several.
fn vehicle_id(k: usize, grounds: usize) -> String {
    if grounds <= 1 {
        format!("fleet-{k:04}")
    } else {
        format!("fleet-g{}-{k:04}", k % grounds)
    }
}

/// The partition of ground `j` of `grounds`.
fn partition(j: usize, grounds: usize) -> String {
    if grounds <= 1 {
        "*".into()
    } else {
        format!("fleet-g{j}-*")
    }
}

/// Zenoh configuration of a generator or ground: a peer listening or connecting for one
/// ground, a client of the router for several.
fn config(args: &[String]) -> anyhow::Result<zenoh::Config> {
    let connect: String = arg(args, "--connect", String::new())?;
    let listen: String = arg(args, "--listen", String::new())?;
    let client = args.iter().any(|a| a == "--client");
    let (c, l): (Vec<String>, Vec<String>) = (
        (!connect.is_empty())
            .then_some(connect)
            .into_iter()
            .collect(),
        (!listen.is_empty()).then_some(listen).into_iter().collect(),
    );
    zenoh_config(None, &c, &l, client).map_err(|e| anyhow::anyhow!("{e}"))
}

/// An estimator that returns the estimates recorded of another on the same frames.
#[derive(Debug)]
struct Recorded {
    name: &'static str,
    config: String,
    estimates: Arc<Vec<Estimate>>,
    next: usize,
    epoch: u32,
}

impl Estimator for Recorded {
    fn name(&self) -> &'static str {
        self.name
    }
    fn step(&mut self, _frame: &SensorFrame) -> Estimate {
        let i = self.next.min(self.estimates.len().saturating_sub(1));
        self.next += 1;
        let mut e = self.estimates[i];
        e.epoch = self.epoch;
        e
    }
    fn reset(&mut self) {
        self.epoch += 1;
    }
    fn epoch(&self) -> u32 {
        self.epoch
    }
    fn config_summary(&self) -> String {
        self.config.clone()
    }
}

/// One simulated flight: its source (for the aircraft), frames and every estimator's
/// estimates on them.
struct Recording {
    source: Source,
    frames: Vec<SensorFrame>,
    estimates: Vec<(&'static str, String, Arc<Vec<Estimate>>)>,
    skipped: BTreeMap<String, String>,
}

fn record(duration_s: f64) -> anyhow::Result<Recording> {
    let mut source = super::source(1, duration_s)?;
    let frames: Vec<SensorFrame> = source.frames.by_ref().collect::<Result<_, _>>()?;
    let (mut ests, skipped) = build_all(&source.info, source.channels.controls);
    let estimates = ests
        .iter_mut()
        .map(|e| {
            let all: Vec<Estimate> = frames.iter().map(|f| e.step(f)).collect();
            (e.name(), e.config_summary(), Arc::new(all))
        })
        .collect();
    Ok(Recording {
        source,
        frames,
        estimates,
        skipped,
    })
}

/// `load-gen --vehicles N --rate-hz R --duration-s S --connect ENDPOINT [--grounds K --client]`
pub async fn generator(args: &[String]) -> anyhow::Result<()> {
    let n: usize = arg(args, "--vehicles", 10)?;
    let rate_hz: f64 = arg(args, "--rate-hz", 50.0)?;
    let duration_s: f64 = arg(args, "--duration-s", 30.0)?;
    let grounds: usize = arg(args, "--grounds", 1)?;
    let rec = record(duration_s)?;
    let decimation = (100.0 / rate_hz).round().max(1.0) as u32;
    let zc = config(args)?;
    let session = zenoh::open(zc).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    // publication times of the sample vehicles' frames, by the bits of their t_s
    let published: Arc<Mutex<Vec<BTreeMap<u64, f64>>>> =
        Arc::new(Mutex::new(vec![BTreeMap::new(); SAMPLES.min(n)]));
    let mut subs = Vec::new();
    for k in 0..SAMPLES.min(n) {
        let p = published.clone();
        let sub = session
            .declare_subscriber(airdata::keys::sensors(&vehicle_id(k, grounds)))
            .callback(move |s| {
                if let Ok(f) = airdata::wire::decode_frame(&s.payload().to_bytes()) {
                    if let Ok(mut p) = p.lock() {
                        p[k].insert(f.t_s.to_bits(), unix_ms());
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        subs.push(sub);
    }
    let mut tasks = Vec::new();
    for k in 0..n {
        let s = session.clone();
        let source = Source {
            info: rec.source.info.clone(),
            channels: rec.source.channels,
            frames: Box::new(rec.frames.clone().into_iter().map(Ok)),
            live: None,
        };
        let ests: Vec<Box<dyn Estimator>> = rec
            .estimates
            .iter()
            .map(|(name, config, e)| {
                Box::new(Recorded {
                    name,
                    config: config.clone(),
                    estimates: e.clone(),
                    next: 0,
                    epoch: 0,
                }) as Box<dyn Estimator>
            })
            .collect();
        let skipped = rec.skipped.clone();
        let mut cfg = NodeConfig::new(&vehicle_id(k, grounds));
        cfg.raw_decimation = decimation;
        cfg.end_wait_s = 20.0;
        tasks.push(tokio::spawn(async move {
            run_node_with(&s, source, ests, skipped, cfg, std::future::pending()).await
        }));
    }
    let (mut frames, mut estimates, mut acks, mut failed) = (0u64, 0u64, 0u64, 0u64);
    for t in tasks {
        match t.await? {
            Ok(r) => {
                frames += r.frames_published;
                estimates += r.estimates_published;
                acks += u64::from(r.end_acks);
            }
            Err(e) => {
                failed += 1;
                eprintln!("a vehicle failed: {e}");
            }
        }
    }
    drop(subs);
    let published = published.lock().map(|p| p.clone()).unwrap_or_default();
    let samples: Vec<Vec<(f64, f64)>> = published
        .iter()
        .map(|m| m.iter().map(|(b, t)| (f64::from_bits(*b), *t)).collect())
        .collect();
    let out = serde_json::json!({
        "published": frames,
        "estimates_published": estimates,
        "end_acks": acks,
        "failed": failed,
        "samples": samples,
    });
    println!("{out}");
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// Returns when stdin closes (the orchestrator has dropped it or died).
async fn stdin_closed() {
    let _ = tokio::task::spawn_blocking(|| {
        let mut line = String::new();
        while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
            line.clear();
        }
    })
    .await;
}

/// `load-ground (--listen | --connect ENDPOINT [--client]) [--vehicles PATTERN]
/// [--no-record]`: prints its API address, serves until stdin closes.
pub async fn ground_process(args: &[String]) -> anyhow::Result<()> {
    let zc = config(args)?;
    let vehicles: airdata::keys::VehiclePattern = arg(args, "--vehicles", "*".to_string())?
        .parse()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let session = zenoh::open(zc).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let dir = tempfile::tempdir()?;
    let record = (!args.iter().any(|a| a == "--no-record")).then(|| dir.path().to_path_buf());
    let (addr, stop, task) = super::start_ground(session, record, vehicles).await?;
    println!("{addr}");
    std::io::stdout().flush()?;
    stdin_closed().await;
    let _ = stop.send(());
    task.await??;
    Ok(())
}

/// `load-router --listen ENDPOINT`: a Zenoh router (`ground router`'s code) until stdin
/// closes; prints `ready`.
pub async fn router_process(args: &[String]) -> anyhow::Result<()> {
    let zc = config(args)?;
    println!("ready");
    std::io::stdout().flush()?;
    ground::secure::router(zc, stdin_closed())
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// CPU seconds (user + system) and resident memory (MB, now and peak) of a process.
fn usage(pid: u32) -> Option<(f64, f64, f64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // (the fields after the command name, which is in parentheses)
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb = |name: &str| -> Option<f64> {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    };
    Some((
        ticks / 100.0,
        kb("VmRSS:")? / 1024.0,
        kb("VmHWM:")? / 1024.0,
    ))
}

fn spawn(args: &[&str]) -> anyhow::Result<Child> {
    Ok(Command::new(std::env::current_exe()?)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?)
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A ground process and its API address.
struct GroundProc {
    child: Child,
    api: std::net::SocketAddr,
}

/// Starts a process and reads the first line it prints.
fn spawn_reading(args: &[&str]) -> anyhow::Result<(Child, String)> {
    let mut child = spawn(args)?;
    let mut line = String::new();
    let mut out = BufReader::new(child.stdout.take().ok_or(anyhow::anyhow!("no stdout"))?);
    out.read_line(&mut line)?;
    Ok((child, line.trim().to_string()))
}

/// The router (for several grounds) and the grounds, each on its partition; the endpoint
/// the generator connects to.
fn start_grounds(
    grounds: usize,
    no_record: bool,
) -> anyhow::Result<(Option<Child>, Vec<GroundProc>, String)> {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let router = if grounds > 1 {
        let (child, ready) = spawn_reading(&["load-router", "--listen", &endpoint])?;
        anyhow::ensure!(ready == "ready", "router: {ready}");
        Some(child)
    } else {
        None
    };
    let mut procs = Vec::new();
    for j in 0..grounds {
        let part = partition(j, grounds);
        let mut a = vec!["load-ground", "--vehicles", &part];
        if grounds > 1 {
            a.extend(["--connect", &endpoint, "--client"]);
        } else {
            a.extend(["--listen", &endpoint]);
        }
        a.extend(no_record.then_some("--no-record"));
        let (child, line) = spawn_reading(&a)?;
        procs.push(GroundProc {
            child,
            api: line.parse()?,
        });
    }
    Ok((router, procs, endpoint))
}

/// `load --vehicles N [--rate-hz 50] [--duration-s 30] [--grounds 1] [--no-record]`
pub async fn load(args: &[String]) -> anyhow::Result<()> {
    let n: usize = arg(args, "--vehicles", 10)?;
    let rate_hz: f64 = arg(args, "--rate-hz", 50.0)?;
    let duration_s: f64 = arg(args, "--duration-s", 30.0)?;
    let grounds: usize = arg(args, "--grounds", 1)?;
    anyhow::ensure!((1..=8).contains(&grounds), "--grounds: 1 to 8");
    let no_record = args.iter().any(|a| a == "--no-record");
    // every vehicle followed, however large the fleet (the grounds read it at start)
    std::env::set_var("MAX_VEHICLES", n.max(256).to_string());
    let (mut router, mut procs, endpoint) = start_grounds(grounds, no_record)?;
    let (n_s, r_s, d_s, k_s) = (
        n.to_string(),
        rate_hz.to_string(),
        duration_s.to_string(),
        grounds.to_string(),
    );
    let mut gen_args = vec![
        "load-gen",
        "--vehicles",
        &n_s,
        "--rate-hz",
        &r_s,
        "--duration-s",
        &d_s,
        "--connect",
        &endpoint,
        "--grounds",
        &k_s,
    ];
    gen_args.extend((grounds > 1).then_some("--client"));
    let gen = spawn(&gen_args)?;
    let gen_pid = gen.id();
    let cpu = |p: &GroundProc| usage(p.child.id()).unwrap_or_default();
    let cpu0: Vec<f64> = procs.iter().map(|p| cpu(p).0).collect();
    let router_cpu0 = router
        .as_ref()
        .and_then(|r| usage(r.id()))
        .map_or(0.0, |u| u.0);
    let mut gen_cpu = 0.0;
    let t0 = Instant::now();
    let gen_out = tokio::task::spawn_blocking(move || gen.wait_with_output());
    tokio::pin!(gen_out);
    let mut polls: Vec<Vec<(f64, f64, f64)>> = vec![Vec::new(); SAMPLES.min(n)];
    let mut last_list = Instant::now();
    // (each ground's station loop, about once a second)
    let mut loads: Vec<serde_json::Value> = Vec::new();
    let output = loop {
        tokio::select! {
            o = &mut gen_out => break o??,
            _ = tokio::time::sleep(Duration::from_millis(100)) => {}
        }
        for (k, p) in polls.iter_mut().enumerate() {
            let (api, id) = (procs[k % grounds].api, vehicle_id(k, grounds));
            let asked = unix_ms();
            if let Ok(v) = super::get(api, &format!("/api/vehicles/{id}")) {
                if let Some(t) = v["last_frame_t_s"].as_f64() {
                    p.push((t, unix_ms(), unix_ms() - asked));
                }
            }
        }
        if last_list.elapsed() > Duration::from_secs(1) {
            for p in &procs {
                let _ = super::get(p.api, "/api/vehicles");
                if let Ok(st) = super::get(p.api, "/api/station") {
                    loads.push(st["load"].clone());
                }
            }
            last_list = Instant::now();
            // (the generator's, while it runs: it is gone when it has ended)
            gen_cpu = usage(gen_pid).map_or(gen_cpu, |u| u.0);
        }
    };
    let elapsed = t0.elapsed().as_secs_f64();
    let after: Vec<(f64, f64, f64)> = procs.iter().map(cpu).collect();
    let router_cpu = router
        .as_ref()
        .and_then(|r| usage(r.id()))
        .map_or(0.0, |u| u.0);
    let gen: serde_json::Value = serde_json::from_slice(&output.stdout)?;
    let (mut vehicles, mut dropped) = (Vec::new(), 0);
    for p in &procs {
        let list = super::get(p.api, "/api/vehicles")?;
        vehicles.extend(list["vehicles"].as_array().cloned().unwrap_or_default());
        // samples the station's full queue dropped (counted there, not per vehicle)
        dropped += super::get(p.api, "/api/station")?["dropped_events"]
            .as_u64()
            .unwrap_or(0);
    }
    let sum = |k: &str| vehicles.iter().filter_map(|v| v[k].as_u64()).sum::<u64>();
    let lat_t = latencies(&gen["samples"], &polls);
    let sorted = |keep: &dyn Fn(f64) -> bool| {
        let mut l: Vec<f64> = lat_t
            .iter()
            .filter(|(t, _, _)| keep(*t))
            .map(|x| x.1)
            .collect();
        l.sort_by(f64::total_cmp);
        l
    };
    let lat = sorted(&|_| true);
    let steady = sorted(&|t| t >= STEADY_FROM_S);
    // (when the worst came, whether they cluster at one moment of the flight, and how much
    // of each was the API's reply)
    let mut worst = lat_t;
    worst.sort_by(|a, b| b.1.total_cmp(&a.1));
    worst.truncate(8);
    for p in &mut procs {
        drop(p.child.stdin.take());
    }
    if let Some(r) = &mut router {
        drop(r.stdin.take());
    }
    for mut p in procs {
        let _ = tokio::task::spawn_blocking(move || p.child.wait()).await?;
    }
    if let Some(mut r) = router {
        let _ = tokio::task::spawn_blocking(move || r.wait()).await?;
    }
    let pct = |c: f64| 100.0 * c / elapsed;
    let each: Vec<f64> = after.iter().zip(&cpu0).map(|(a, b)| pct(a.0 - b)).collect();
    let line = serde_json::json!({
        "vehicles": n,
        "rate_hz": rate_hz,
        "grounds": grounds,
        "recording": !no_record,
        "published": gen["published"],
        "received": sum("frames"),
        "missed": sum("missed"),
        "dropped_events": dropped,
        "followed": vehicles.len(),
        // (vehicles the grounds re-ran: the others' configuration never came)
        "ground_copies": vehicles.iter().filter(|v| v["ground_copy"] == true).count(),
        "end_acks": gen["end_acks"],
        "p50_ms": super::percentile(&lat, 0.5),
        "p99_ms": super::percentile(&lat, 0.99),
        "latency_samples": lat.len(),
        "p99_steady_ms": super::percentile(&steady, 0.99),
        "max_steady_ms": steady.last(),
        "worst_t_s_ms": worst,
        "station_loop": station_loop(&loads),
        "ground_cpu_pct": each.iter().sum::<f64>(),
        "ground_cpu_pct_each": each,
        "router_cpu_pct": pct(router_cpu - router_cpu0),
        "generator_cpu_pct": pct(gen_cpu),
        "ground_rss_mb": after.iter().map(|u| u.1).sum::<f64>(),
        "ground_rss_mb_each": after.iter().map(|u| u.1).collect::<Vec<_>>(),
        "ground_peak_rss_mb": after.iter().map(|u| u.2).sum::<f64>(),
        "seconds": elapsed,
    });
    println!("{line}");
    Ok(())
}

/// The grounds' station loops over the run, from their seconds polled: the busy share
/// (mean, max), the longest queue, and per kind of work its mean time per event, µs.
fn station_loop(loads: &[serde_json::Value]) -> serde_json::Value {
    let secs: Vec<&serde_json::Value> = loads.iter().filter(|l| l.is_object()).collect();
    let busy: Vec<f64> = secs
        .iter()
        .filter_map(|l| l["busy_fraction"].as_f64())
        .collect();
    let mut per: BTreeMap<String, (f64, f64)> = BTreeMap::new();
    for w in secs.iter().filter_map(|l| l["work"].as_array()).flatten() {
        if let (Some(what), Some(n), Some(ms)) = (
            w["what"].as_str(),
            w["count"].as_f64(),
            w["busy_ms"].as_f64(),
        ) {
            let e = per.entry(what.to_string()).or_default();
            e.0 += n;
            e.1 += ms;
        }
    }
    let mean_us: BTreeMap<String, f64> = per
        .into_iter()
        .map(|(k, (n, ms))| (k, 1e3 * ms / n.max(1.0)))
        .collect();
    serde_json::json!({
        "seconds": secs.len(),
        "busy_mean": busy.iter().sum::<f64>() / busy.len().max(1) as f64,
        "busy_max": busy.iter().copied().fold(0.0, f64::max),
        "queue_peak_max": secs.iter().filter_map(|l| l["queue_peak"].as_u64()).max(),
        "mean_us": mean_us,
        // (the fleet's start: what held the loop most in its first seconds)
        "first_seconds": secs.iter().take(4).map(|l| serde_json::json!({
            "busy": l["busy_fraction"],
            "events": l["events"],
            "queue_peak": l["queue_peak"],
            "top": l["work"].as_array().map(|w| w.iter().take(3).map(|x| {
                format!("{} x{} {:.0} ms", x["what"].as_str().unwrap_or(""),
                    x["count"], x["busy_ms"].as_f64().unwrap_or(0.0))
            }).collect::<Vec<_>>()),
        })).collect::<Vec<_>>(),
    })
}

/// Flight time from which a frame's latency counts as steady (`p99_steady_ms`): the first
/// seconds of every flight at once hold the fleet's start (configurations asked, ground
/// copies and recordings opened, buffers growing).
const STEADY_FROM_S: f64 = 3.0;

/// Per frame the poll showed as the latest: its flight time, and the poll time minus its
/// publication time, ms, and how long the poll took (ms: the API's own share).
fn latencies(samples: &serde_json::Value, polls: &[Vec<(f64, f64, f64)>]) -> Vec<(f64, f64, f64)> {
    let mut out = Vec::new();
    for (k, p) in polls.iter().enumerate() {
        let published: BTreeMap<u64, f64> = samples[k]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|x| Some((x[0].as_f64()?.to_bits(), x[1].as_f64()?)))
                    .collect()
            })
            .unwrap_or_default();
        // (each frame once: its first poll)
        let mut seen = std::collections::BTreeSet::new();
        for (t, at, get_ms) in p {
            if let Some(pub_ms) = published.get(&t.to_bits()) {
                if seen.insert(t.to_bits()) {
                    out.push((*t, at - pub_ms, *get_ms));
                }
            }
        }
    }
    out
}
