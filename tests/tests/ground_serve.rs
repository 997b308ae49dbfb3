//! `ground serve` end to end over real sockets: onboard nodes (sim source) and the ground
//! (station, recorder, HTTP API) in one process on loopback.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::sim::SimOptions;
use airdata_e2e::http::call;
use airdata_e2e::loopback::{hub, peer};
use ground::record::{summarize, RecordOptions};
use onboard::node::{run_node, NodeConfig, Source, SourceSpec};
use serde_json::Value;
use std::time::Duration;

fn source(seed: u64, duration_s: f64) -> Source {
    Source::open(&SourceSpec::Sim {
        scenario: "wenz2016".into(),
        options: SimOptions {
            duration_s: Some(duration_s),
            seed: Some(seed),
            ..Default::default()
        },
    })
    .unwrap()
}

fn vehicle<'a>(list: &'a Value, id: &str) -> &'a Value {
    list["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["id"] == id)
        .unwrap_or_else(|| panic!("{id} not listed: {list}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_reports_vehicles_cross_checks_restarts_and_records_a_killed_vehicle() {
    let dir = tempfile::tempdir().unwrap();
    let (ground_s, ep) = hub().await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let options = ground::ServeOptions {
        token: "t0ken".into(),
        record: RecordOptions {
            dir: Some(dir.path().to_path_buf()),
            serve_port: None,
            flush_tick: None,
            no_compact: false,
        },
        crosscheck: Default::default(),
        limits: Default::default(),
        vehicles: Default::default(),
    };
    let server = tokio::spawn(ground::serve(ground_s, listener, options, async {
        let _ = stop_rx.await;
    }));
    tokio::time::sleep(Duration::from_millis(300)).await;

    // two vehicles flying 40 s at 10x real time, and one flying long that gets killed
    let mut nodes = Vec::new();
    for (v, seed) in [("uav-a", 1), ("uav-b", 2)] {
        let s = peer(&ep).await;
        nodes.push(tokio::spawn(async move {
            let mut cfg = NodeConfig::new(v);
            cfg.speed = 10.0;
            let r = run_node(&s, source(seed, 40.0), cfg, std::future::pending())
                .await
                .unwrap();
            s.close().await.unwrap();
            r
        }));
    }
    let killed_session = peer(&ep).await;
    let ks = killed_session.clone();
    let killed = tokio::spawn(async move {
        let mut cfg = NodeConfig::new("uav-killed");
        cfg.speed = 10.0;
        run_node(&ks, source(3, 600.0), cfg, std::future::pending()).await
    });

    tokio::time::sleep(Duration::from_millis(1500)).await;
    // the API reports the vehicles
    let list = call(addr, "GET", "/api/vehicles", None).await;
    assert_eq!(list.status, 200, "{}", list.text);
    for v in ["uav-a", "uav-b", "uav-killed"] {
        let s = vehicle(&list.json, v);
        assert_eq!(s["alive"], true, "{v}");
        // its recording is being written, into the record folder
        assert_eq!(s["recording"]["state"], "recording", "{v}: {s}");
        let path = std::path::PathBuf::from(s["recording"]["path"].as_str().unwrap());
        assert_eq!(path.parent(), Some(dir.path()), "{v}: {s}");
    }
    // restart through the API increments the onboard epoch
    let r = call(
        addr,
        "POST",
        "/api/vehicles/uav-a/estimators/wenz2016/restart?target=both",
        Some("t0ken"),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text);
    assert_eq!(r.json["onboard_epochs"]["wenz2016"], 1, "{}", r.text);
    // bad requests: JSON errors with the right status
    for (method, path, token, status) in [
        (
            "POST",
            "/api/vehicles/uav-a/estimators/wenz2016/restart",
            None,
            401,
        ),
        (
            "POST",
            "/api/vehicles/uav-a/estimators/wenz2016/restart",
            Some("wrong"),
            401,
        ),
        (
            "POST",
            "/api/vehicles/uav-a/estimators/wenz2016/restart?target=moon",
            Some("t0ken"),
            400,
        ),
        (
            "POST",
            "/api/vehicles/uav-a/estimators/kalman9/restart",
            Some("t0ken"),
            404,
        ),
        ("GET", "/api/vehicles/ghost", None, 404),
        (
            "GET",
            "/api/vehicles/uav-a/history?from_t_s=5&to_t_s=1",
            None,
            400,
        ),
        ("GET", "/api/vehicles/uav-a/history?max_points=0", None, 400),
        (
            "GET",
            "/api/vehicles/uav-a/history?estimator=nope",
            None,
            404,
        ),
    ] {
        let r = call(addr, method, path, token).await;
        assert_eq!(r.status, status, "{method} {path}: {}", r.text);
        assert!(r.json["error"].is_string(), "{method} {path}: {}", r.text);
    }
    // the recording of a vehicle in flight is readable while it is being written
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let killed_file = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            name.starts_with("uav-killed_") && name.ends_with(".rrd")
        })
        .expect("a recording for uav-killed");
    let partial = summarize(&killed_file).unwrap();
    assert!(
        partial
            .rows
            .get("/sensors/accel_body_mps2")
            .copied()
            .unwrap_or(0)
            > 50,
        "in-flight recording: {:?}",
        partial.rows
    );

    // kill uav-killed mid-flight: its task and its session go away without a goodbye
    killed.abort();
    drop(killed_session);
    let mut lost = false;
    for _ in 0..150 {
        let list = call(addr, "GET", "/api/vehicles", None).await;
        if vehicle(&list.json, "uav-killed")["alive"] == false {
            lost = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(lost, "uav-killed should be marked lost");

    let mut reports = Vec::new();
    for n in nodes {
        reports.push(n.await.unwrap());
    }
    // the end messages say how many frames each flight published; the last frames may
    // still be in recovery from the vehicles' caches: wait (up to 10 s) until the station
    // holds every one, then compare
    for _ in 0..100 {
        let list = call(addr, "GET", "/api/vehicles", None).await;
        let done = ["uav-a", "uav-b"].iter().all(|v| {
            let s = vehicle(&list.json, v);
            s["ended"] == true && s["frames"] == s["frames_published"]
        });
        if done {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    // the landed vehicles' recordings close (once the grace for late samples is over)
    let mut closed = false;
    for _ in 0..100 {
        let list = call(addr, "GET", "/api/vehicles", None).await;
        closed = ["uav-a", "uav-b"]
            .iter()
            .all(|v| vehicle(&list.json, v)["recording"]["state"] == "closed");
        if closed {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(closed, "the landed vehicles' recordings did not close");

    // onboard and ground estimates of the same frames agree (same data, same code: exactly;
    // the stated tolerance is 1e-9 in every quantity)
    let list = call(addr, "GET", "/api/vehicles", None).await;
    for (v, report) in [("uav-a", &reports[0]), ("uav-b", &reports[1])] {
        let s = vehicle(&list.json, v);
        assert_eq!(s["alive"], false, "{v} landed and left");
        assert_eq!(s["ended"], true, "{v}: end of flight message: {s}");
        assert_eq!(report.end_acks, 1, "{v}: the station acknowledged the end");
        assert_eq!(s["frames_published"], report.frames_published, "{v}: {s}");
        let (frames, missed) = (s["frames"].as_u64().unwrap(), s["missed"].as_u64().unwrap());
        assert_eq!(
            frames + missed,
            report.frames_published,
            "{v}: every frame published is received or counted missed: {s}"
        );
        assert_eq!(
            missed, 0,
            "{v}: frames lost in transport and not recovered from the vehicle's cache: {s}"
        );
        assert_eq!(s["active_alarms"], 0, "{v}");
        let h = call(addr, "GET", &format!("/api/vehicles/{v}/history"), None).await;
        assert_eq!(h.status, 200, "{}", h.text);
        let ests = h.json["estimators"].as_object().unwrap();
        assert_eq!(
            ests.len(),
            airdata::estimators::ESTIMATOR_NAMES.len(),
            "{v}: {:?}",
            ests.keys()
        );
        for (name, samples) in ests {
            let samples = samples.as_array().unwrap();
            assert!(samples.len() >= 300, "{v} {name}: {}", samples.len());
            let mut compared = 0;
            for p in samples {
                let Some(g) = p["ground"].as_object() else {
                    continue;
                };
                compared += 1;
                for q in ["alpha_deg", "beta_deg", "airspeed_mps"] {
                    let d = (p[q].as_f64().unwrap() - g[q].as_f64().unwrap()).abs();
                    assert!(d <= 1e-9, "{v} {name} {q} at {}: {d}", p["t_s"]);
                }
            }
            assert!(compared * 10 >= samples.len() * 9, "{v} {name}: {compared}");
        }
        // the restart shows in the history: epoch 1 after it
        if v == "uav-a" {
            let w = ests["wenz2016"].as_array().unwrap();
            assert_eq!(w.last().unwrap()["epoch"], 1);
        }
        // a time window
        let h = call(
            addr,
            "GET",
            &format!("/api/vehicles/{v}/history?estimator=johansen2015&from_t_s=10&to_t_s=20&max_points=50"),
            None,
        )
        .await;
        let w = h.json["estimators"]["johansen2015"].as_array().unwrap();
        assert!(w.len() <= 50 && w.len() >= 40, "{}", w.len());
        assert!(w.iter().all(|p| {
            let t = p["t_s"].as_f64().unwrap();
            (10.0..=20.0).contains(&t)
        }));
    }
    // killed, it sent no end of flight: lost, not ended
    assert_eq!(vehicle(&list.json, "uav-killed")["ended"], false);
    let killed_frames = vehicle(&list.json, "uav-killed")["frames"]
        .as_u64()
        .unwrap();
    let killed_estimates = vehicle(&list.json, "uav-killed")["onboard_estimates"]
        .as_u64()
        .unwrap();

    let openapi = call(addr, "GET", "/api/openapi.json", None).await;
    assert_eq!(openapi.status, 200);
    assert!(openapi.json["paths"]["/api/vehicles/{id}/history"].is_object());

    stop_tx.send(()).unwrap();
    server.await.unwrap().unwrap();

    // the killed vehicle's recording: closed when it was lost, readable, complete
    let rec = summarize(&killed_file).unwrap();
    assert!(rec.has_blueprint);
    assert_eq!(rec.application_id.as_deref(), Some("airdata"));
    assert!(
        rec.timelines.contains(&"flight_time".to_string()),
        "{:?}",
        rec.timelines
    );
    assert!(
        rec.timelines.contains(&"wall_clock".to_string()),
        "{:?}",
        rec.timelines
    );
    assert_eq!(
        rec.rows["/sensors/accel_body_mps2"],
        killed_frames,
        "{:?} {:?}",
        rec.rows,
        std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect::<Vec<_>>()
    );
    for name in airdata::estimators::ESTIMATOR_NAMES {
        let n = rec.rows[&format!("/airdata/alpha_deg/{name}")];
        let per_estimator = airdata::estimators::ESTIMATOR_NAMES.len() as u64;
        assert_eq!(n * per_estimator, killed_estimates, "{name}");
        assert_eq!(rec.rows[&format!("/world/wind/{name}/steady")], n);
        // every estimate has its stall margin, also those that came before the vehicle's
        // configuration (its aircraft)
        let m = rec.rows[&format!("/airdata/stall_margin_deg/{name}")];
        assert_eq!(m, n, "{name}: stall margin");
    }
    assert!(rec.static_entities.contains("/world"));
    assert!(
        rec.rows["/events"] >= 2,
        "flight start and loss: {:?}",
        rec.rows
    );
    // every vehicle got one file
    let files: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(files.len(), 3, "{files:?}");
    for v in ["uav-a_", "uav-b_", "uav-killed_"] {
        assert!(
            files
                .iter()
                .any(|f| f.starts_with(v) && f.ends_with(".rrd")),
            "{files:?}"
        );
    }
    let a = files.iter().find(|f| f.starts_with("uav-a_")).unwrap();
    let rec_a = summarize(&dir.path().join(a)).unwrap();
    assert_eq!(
        rec_a.rows["/sensors/accel_body_mps2"],
        reports[0].frames_published
    );
    assert!(rec_a.rows["/crosscheck/wenz2016"] > 300);
}
