//! 30 flights come and go through one `ground serve` (recording, ground re-run, at most 8
//! vehicles followed), after 9 that fill it: the thread count and the memory stay where they
//! were (within a few lazily started runtime threads; the heap in use within 5 MB), every
//! recording is closed and complete, and lost vehicles make room for new ones. Alone in its
//! process: the thread count and the memory are the process's.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata_e2e::http::request;
use airdata_e2e::loopback::{hub, peer};
use airdata_e2e::sim_source;
use ground::record::RecordOptions;
use onboard::node::{run_node, NodeConfig};
use std::time::Duration;

/// Flights before the measurement starts.
const WARM_UP: usize = 9;

/// The system allocator, counting the bytes in use: what the process holds, without the
/// allocator's own slack (glibc's arenas keep freed memory: the resident size grows by tens
/// of MB over these flights with 2 cores' worth of threads, and stays flat with
/// `MALLOC_ARENA_MAX=2`).
#[global_allocator]
static ALLOCATOR: &stats_alloc::StatsAlloc<std::alloc::System> = &stats_alloc::INSTRUMENTED_SYSTEM;

/// Threads, resident memory (MB) and heap in use (MB) of this process.
fn usage() -> (usize, f64, f64) {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    let field = |name: &str| -> f64 {
        s.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap()
    };
    let st = ALLOCATOR.stats();
    let heap = (st.bytes_allocated as f64 - st.bytes_deallocated as f64) / 1e6;
    (field("Threads:") as usize, field("VmRSS:") / 1024.0, heap)
}

/// The names of this process's threads, with how many of each.
fn thread_names() -> std::collections::BTreeMap<String, usize> {
    let mut names = std::collections::BTreeMap::new();
    for t in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        *names.entry(comm.trim().to_string()).or_default() += 1;
    }
    names
}

async fn fly(ep: &str, ids: &[String]) {
    let mut tasks = Vec::new();
    for (k, id) in ids.iter().enumerate() {
        let (ep, id) = (ep.to_string(), id.clone());
        tasks.push(tokio::spawn(async move {
            let s = peer(&ep).await;
            let source = sim_source("wenz2016", 8.0, k as u64 + 1);
            let mut cfg = NodeConfig::new(&id);
            cfg.speed = 8.0;
            let r = run_node(&s, source, cfg, std::future::pending()).await;
            s.close().await.unwrap();
            r.unwrap()
        }));
    }
    for (t, id) in tasks.into_iter().zip(ids) {
        let report = t.await.unwrap();
        assert_eq!(report.end_acks, 1, "{id}: {report:?}");
    }
}

/// Waits until the lost vehicles' recordings are closed and compacted.
async fn settle(dir: &std::path::Path) {
    for _ in 0..100 {
        let open = std::fs::read_dir(dir).unwrap().any(|e| {
            let n = e.unwrap().file_name().to_string_lossy().into_owned();
            n.ends_with(".open") || n.ends_with(".compacting")
        });
        if !open {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
}

/// On a runtime of 2 workers whose idle blocking threads (compactions, `block_in_place`)
/// end after 100 ms, not tokio's default 10 s: the threads counted after the flights are
/// those that stay, not the ones the last flights' work left idle (under load, up to 7 more).
#[test]
fn thirty_flights_come_and_go_and_leave_nothing_behind() {
    airdata_e2e::logs_from_env();
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_keep_alive(Duration::from_millis(100))
        .enable_all()
        .build()
        .unwrap()
        .block_on(churn());
}

async fn churn() {
    let dir = tempfile::tempdir().unwrap();
    let (ground_s, ep) = hub().await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let options = ground::ServeOptions {
        token: "t0ken".into(),
        record: RecordOptions {
            dir: Some(dir.path().to_path_buf()),
            ..Default::default()
        },
        limits: ground::station::StationLimits {
            max_vehicles: 8,
            ..Default::default()
        },
        ..Default::default()
    };
    let server = tokio::spawn(ground::serve(ground_s.clone(), listener, options, async {
        let _ = stop_rx.await;
    }));
    // CHURN_N=60 for a longer run (the memory after each group printed)
    let n: usize = std::env::var("CHURN_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(30);
    let ids: Vec<String> = (0..WARM_UP + n).map(|k| format!("uav-{k:02}")).collect();
    // the first flights fill the station (8 vehicles, one forgotten) and warm everything up
    // (runtimes, allocator, the blueprint)
    for group in ids[..WARM_UP].chunks(3) {
        fly(&ep, group).await;
    }
    settle(dir.path()).await;
    let before = usage();
    let names_before = thread_names();
    for (k, group) in ids[WARM_UP..].chunks(3).enumerate() {
        fly(&ep, group).await;
        if std::env::var_os("CHURN_N").is_some() {
            eprintln!("after group {k}: {:?}", usage());
        }
    }
    settle(dir.path()).await;
    let after = usage();
    eprintln!("threads, RSS MB, heap MB: before {before:?}, after {n} more flights {after:?}");
    // (a few runtime threads start lazily; a recording used to leave two per flight)
    assert!(
        after.0 <= before.0 + 8,
        "threads {before:?} -> {after:?}: {:?}",
        (names_before, thread_names())
    );
    assert!(after.2 <= before.2 + 5.0, "heap {before:?} -> {after:?}");

    let station = tokio::task::spawn_blocking(move || request(addr, "GET", "/api/station", None))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(station.json["vehicles"], 8, "{}", station.text);
    assert_eq!(
        station.json["forgotten_vehicles"],
        WARM_UP + n - 8,
        "{}",
        station.text
    );
    assert_eq!(station.json["refused_vehicles"], 0, "{}", station.text);
    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
    let files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), WARM_UP + n, "{files:?}");
    for f in &files {
        assert!(ground::record::verify(f).unwrap().complete(), "{f:?}");
    }
    ground_s.close().await.unwrap();
}
