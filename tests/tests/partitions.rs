//! Two ground stations behind one Zenoh router share a fleet by partition
//! (`ground serve --vehicles 'fleet-a*'` and `'fleet-b*'`): every vehicle and both grounds
//! are clients of the router (nothing reaches anyone but through it), each ground follows,
//! records and acknowledges exactly its partition's vehicles with every frame, and sees
//! nothing of the other's. Everything on 127.0.0.1, multicast scouting off.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata_e2e::http::request;
use airdata_e2e::sim_source;
use ground::record::RecordOptions;
use onboard::node::{run_node, zenoh_config, NodeConfig};
use std::collections::BTreeSet;
use std::time::Duration;

/// A router listening on a free port of 127.0.0.1, and its endpoint.
async fn router() -> (zenoh::Session, String) {
    let mut c = zenoh_config(None, &[], &["tcp/127.0.0.1:0".into()], false).unwrap();
    c.insert_json5("mode", "\"router\"").unwrap();
    let s = zenoh::open(c).await.unwrap();
    let ep = s.info().locators().await[0].to_string();
    (s, ep)
}

/// A client of the router at `ep`.
async fn client(ep: &str) -> zenoh::Session {
    let s = zenoh::open(zenoh_config(None, &[ep.to_string()], &[], true).unwrap())
        .await
        .unwrap();
    assert_eq!(
        s.info().routers_zid().await.count(),
        1,
        "connected to the router"
    );
    s
}

struct Ground {
    addr: std::net::SocketAddr,
    dir: tempfile::TempDir,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
    session: zenoh::Session,
}

async fn ground(ep: &str, vehicles: &str) -> Ground {
    let session = client(ep).await;
    let dir = tempfile::tempdir().unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let options = ground::ServeOptions {
        token: "t0ken".into(),
        record: RecordOptions {
            dir: Some(dir.path().to_path_buf()),
            ..Default::default()
        },
        vehicles: vehicles.parse().unwrap(),
        ..Default::default()
    };
    let task = tokio::spawn(ground::serve(session.clone(), listener, options, async {
        let _ = rx.await;
    }));
    Ground {
        addr,
        dir,
        stop,
        task,
        session,
    }
}

async fn get(addr: std::net::SocketAddr, path: &'static str) -> serde_json::Value {
    tokio::task::spawn_blocking(move || request(addr, "GET", path, None))
        .await
        .unwrap()
        .unwrap()
        .json
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_grounds_behind_a_router_each_follow_their_partition_of_the_fleet() {
    let (router, ep) = router().await;
    let a = ground(&ep, "fleet-a*").await;
    let b = ground(&ep, "airdata/fleet-b*/**").await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let ids = ["fleet-a-1", "fleet-a-2", "fleet-b-1", "fleet-b-2"];
    let mut flights = Vec::new();
    for (k, id) in ids.iter().enumerate() {
        let (ep, id) = (ep.clone(), id.to_string());
        flights.push(tokio::spawn(async move {
            let s = client(&ep).await;
            let source = sim_source("wenz2016", 6.0, k as u64 + 1);
            let mut cfg = NodeConfig::new(&id);
            cfg.speed = 6.0;
            let r = run_node(&s, source, cfg, std::future::pending()).await;
            s.close().await.unwrap();
            (id, r.unwrap())
        }));
    }
    let mut published = std::collections::BTreeMap::new();
    for f in flights {
        let (id, report) = f.await.unwrap();
        // exactly one station (its partition's) held the whole flight and said so
        assert_eq!(report.end_acks, 1, "{id}: {report:?}");
        published.insert(id, report.frames_published);
    }
    for (g, prefix, pattern) in [(&a, "fleet-a", "fleet-a*"), (&b, "fleet-b", "fleet-b*")] {
        let station = get(g.addr, "/api/station").await;
        assert_eq!(station["partition"], pattern, "{station}");
        let list = get(g.addr, "/api/vehicles").await;
        let vehicles = list["vehicles"].as_array().unwrap();
        let seen: BTreeSet<&str> = vehicles.iter().map(|v| v["id"].as_str().unwrap()).collect();
        let expected: BTreeSet<&str> = ids
            .iter()
            .copied()
            .filter(|v| v.starts_with(prefix))
            .collect();
        assert_eq!(seen, expected, "{list}");
        for v in vehicles {
            let id = v["id"].as_str().unwrap();
            assert_eq!(v["frames"], published[id], "{id}: {v}");
            assert_eq!(v["missed"], 0, "{id}: {v}");
            assert_eq!(v["ended"], true, "{id}: {v}");
        }
    }
    for (g, prefix) in [(a, "fleet-a-"), (b, "fleet-b-")] {
        let _ = g.stop.send(());
        g.task.await.unwrap().unwrap();
        let files: Vec<String> = std::fs::read_dir(g.dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            files.len(),
            2,
            "one recording per vehicle of the partition: {files:?}"
        );
        assert!(files.iter().all(|f| f.starts_with(prefix)), "{files:?}");
        g.session.close().await.unwrap();
    }
    router.close().await.unwrap();
}
