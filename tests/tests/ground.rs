//! The ground station's cross-check end to end: onboard nodes and the station in one process
//! on loopback.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::wenz2016::{Wenz2016, Wenz2016Config};
use airdata::estimators::{build_all, ESTIMATOR_NAMES};
use airdata::sim::SimOptions;
use airdata_e2e::loopback::{hub, peer};
use ground::station::{run_station, CrossCheckConfig, Station, StationState};
use onboard::node::{run_node, run_node_with, NodeConfig, Source, SourceSpec};
use std::time::Duration;

fn source(seed: u64) -> Source {
    Source::open(&SourceSpec::Sim {
        scenario: "wenz2016".into(),
        options: SimOptions {
            duration_s: Some(30.0),
            seed: Some(seed),
            ..Default::default()
        },
    })
    .unwrap()
}

/// A station running on a loopback hub: its handle, the hub's endpoint, a stop signal and
/// the task (which gives the session back when stopped).
struct Ground {
    station: Station,
    session: zenoh::Session,
    ep: String,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<zenoh::Session>,
}

async fn start_ground() -> Ground {
    let (ground_s, ep) = hub().await;
    station_on(ground_s, ep).await
}

/// A station started on the hub session `ground_s`, whose endpoint is `ep`.
async fn station_on(ground_s: zenoh::Session, ep: String) -> Ground {
    let station = Station::new(CrossCheckConfig::default());
    let (st, session) = (station.clone(), ground_s.clone());
    let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        run_station(&ground_s, st, async {
            let _ = stop_rx.await;
        })
        .await
        .unwrap();
        ground_s
    });
    tokio::time::sleep(Duration::from_millis(300)).await;
    Ground {
        station,
        session,
        ep,
        stop,
        task,
    }
}

/// Waits until `done` holds of the station's state, at most 20 s: on a loaded machine that
/// can take longer than a fixed pause (a CI run once saw 1499 of 1500 frames after 1.5 s);
/// the assertions after it say what is missing.
async fn wait_for(station: &Station, done: impl Fn(&StationState) -> bool) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while !done(&station.state.lock().unwrap()) && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

impl Ground {
    async fn stop(self) {
        self.stop.send(()).unwrap();
        self.task.await.unwrap().close().await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_vehicles_cross_checked_without_alarm_and_a_faulty_tuning_raises_one() {
    let g = start_ground().await;
    let (station, ep) = (g.station.clone(), g.ep.clone());
    let api = ground::api::app(ground::api::AppState::new(
        station.clone(),
        Some(g.session.clone()),
        "t0ken",
    ));

    let mut nodes = Vec::new();
    for (v, seed) in [("uav-a", 1), ("uav-b", 2)] {
        let s = peer(&ep).await;
        nodes.push(tokio::spawn(async move {
            let mut cfg = NodeConfig::new(v);
            cfg.speed = 10.0;
            let r = run_node(&s, source(seed), cfg, std::future::pending())
                .await
                .unwrap();
            (s, r)
        }));
    }
    // a third vehicle whose onboard wenz2016 is mis-tuned: its pitot scale prior is 1.1 with
    // the paper's tiny variance, so it keeps reading 10 % high
    let s = peer(&ep).await;
    nodes.push(tokio::spawn(async move {
        let src = source(3);
        let (mut ests, skipped) = build_all(&src.info, src.channels.controls);
        let mut cfg = Wenz2016Config::for_aircraft(&src.info, false);
        cfg.x0[8] = 1.1;
        let k = ests.iter().position(|e| e.name() == "wenz2016").unwrap();
        ests[k] = Box::new(Wenz2016::new(cfg));
        let mut ncfg = NodeConfig::new("uav-faulty");
        ncfg.speed = 10.0;
        let r = run_node_with(&s, src, ests, skipped, ncfg, std::future::pending())
            .await
            .unwrap();
        (s, r)
    }));
    // restart uav-a's wenz2016 through the API while it flies: onboard and ground
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let req =
        axum::http::Request::post("/api/vehicles/uav-a/estimators/wenz2016/restart?target=both")
            .header("authorization", "Bearer t0ken")
            .body(axum::body::Body::empty())
            .unwrap();
    let resp = tower::ServiceExt::oneshot(api.clone(), req).await.unwrap();
    assert_eq!(resp.status(), 200);
    let body: serde_json::Value = serde_json::from_slice(
        &axum::body::to_bytes(resp.into_body(), 1 << 16)
            .await
            .unwrap(),
    )
    .unwrap();
    assert_eq!(body["onboard_epochs"]["wenz2016"], 1, "{body}");
    let mut reports = Vec::new();
    for n in nodes {
        let (s, r) = n.await.unwrap();
        reports.push(r);
        s.close().await.unwrap();
    }
    // the station has everything once each vehicle's last frame is in and its token is gone
    wait_for(&station, |state| {
        ["uav-a", "uav-b", "uav-faulty"]
            .iter()
            .zip(&reports)
            .all(|(v, r)| {
                state
                    .vehicles
                    .get(*v)
                    .is_some_and(|vs| !vs.alive && vs.frames >= r.frames_published)
            })
    })
    .await;
    tokio::time::sleep(Duration::from_millis(300)).await;

    {
        let state = station.state.lock().unwrap();
        assert_eq!(state.vehicles.len(), 3);
        for (v, report) in [
            ("uav-a", &reports[0]),
            ("uav-b", &reports[1]),
            ("uav-faulty", &reports[2]),
        ] {
            let vs = &state.vehicles[v];
            assert!(!vs.alive, "{v} should be marked lost");
            assert_eq!(vs.lost_count, 1);
            assert_eq!(vs.frames, report.frames_published, "{v}: frames");
            assert_eq!(vs.missed, 0);
            assert_eq!(vs.latest_onboard.len(), ESTIMATOR_NAMES.len(), "{v}");
            for (name, cc) in &vs.crosscheck {
                for (q, s) in cc {
                    assert!(s.compared >= 250, "{v} {name} {q}: {}", s.compared);
                }
            }
            assert_eq!(vs.crosscheck.len(), ESTIMATOR_NAMES.len(), "{v}");
        }
        // the ground copy followed the onboard restart
        assert_eq!(state.vehicles["uav-a"].latest_onboard["wenz2016"].epoch, 1);
        for v in ["uav-a", "uav-b"] {
            let vs = &state.vehicles[v];
            assert!(vs.alarms.is_empty(), "{v}: {:?}", vs.alarms);
            // same frames, same code: identical numbers
            for cc in vs.crosscheck.values() {
                for s in cc.values() {
                    assert_eq!(s.last_difference, 0.0);
                }
            }
        }
        let faulty = &state.vehicles["uav-faulty"];
        assert!(!faulty.alarms.is_empty(), "no alarm for the faulty tuning");
        assert!(
            faulty.alarms.iter().all(|a| a.estimator == "wenz2016"),
            "{:?}",
            faulty.alarms
        );
        assert!(
            faulty.alarms.iter().any(|a| a.quantity == "airspeed"),
            "{:?}",
            faulty.alarms
        );
        // the other estimators of that vehicle agree
        for (name, cc) in &faulty.crosscheck {
            if name != "wenz2016" {
                assert!(cc.values().all(|s| s.last_difference == 0.0), "{name}");
            }
        }
    }

    // uav-b flies again, now a custom aircraft file the ground has never heard of, then a
    // `_corrected.toml` as `ground diagnose` writes it (corrections on top of the model): each
    // a new flight (fresh ground copy, no state of the one before), re-run on exactly that
    // model
    let dir = tempfile::tempdir().unwrap();
    let x8 = include_str!("../../shared/aircraft/x8.toml");
    let custom = x8
        .replace("name = \"x8\"", "name = \"x8_custom\"")
        .replace("c_l_0 = 0.08673556671610734", "c_l_0 = 0.1");
    assert!(custom.contains("x8_custom") && custom.contains("c_l_0 = 0.1\n"));
    let mut corrected = airdata::aircraft::Aircraft::load("x8").unwrap();
    corrected.name = "x8_corrected".into();
    corrected.corrections = [("lift_scale", 0.9), ("pitot_scale", 1.05)]
        .into_iter()
        .map(|(id, v)| (id.to_string(), v))
        .collect();
    for (k, (name, text)) in [("x8_custom", custom), ("x8_corrected", corrected.to_toml())]
        .into_iter()
        .enumerate()
    {
        let file = dir.path().join(format!("{name}.toml"));
        std::fs::write(&file, text).unwrap();
        fly_again(&station, &ep, &file, name, k as u32 + 2).await;
    }
    g.stop().await;
}

/// 20 s of `wenz2016` (seed 7) on the aircraft file `file`.
fn flight_on(file: &std::path::Path) -> Source {
    Source::open(&SourceSpec::Sim {
        scenario: "wenz2016".into(),
        options: SimOptions {
            duration_s: Some(20.0),
            seed: Some(7),
            aircraft: Some(file.to_string_lossy().into_owned()),
            ..Default::default()
        },
    })
    .unwrap()
}

/// Flies uav-b again (its flight number `flight`) on the aircraft file `file`, and checks
/// the ground re-ran every estimator on exactly that model: compared, zero differences.
async fn fly_again(station: &Station, ep: &str, file: &std::path::Path, name: &str, flight: u32) {
    let src = flight_on(file);
    let model = src.info.model.as_ref().unwrap();
    assert_eq!(model.name, name);
    let corrected = !model.corrections.is_empty();
    let s = peer(ep).await;
    let mut cfg = NodeConfig::new("uav-b");
    cfg.speed = 10.0;
    let report = run_node(&s, src, cfg, std::future::pending())
        .await
        .unwrap();
    s.close().await.unwrap();
    wait_for(station, |state| {
        state.vehicles["uav-b"]
            .end
            .as_ref()
            .is_some_and(|e| e.frames_published == report.frames_published)
    })
    .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let state = station.state.lock().unwrap();
    let vs = &state.vehicles["uav-b"];
    assert_eq!(vs.flight, flight, "{name}");
    assert_eq!(
        vs.frames, report.frames_published,
        "{name}: this flight's frames only"
    );
    assert_eq!(vs.missed, 0);
    assert!(vs.alarms.is_empty(), "{name}: {:?}", vs.alarms);
    assert_eq!(vs.crosscheck.len(), ESTIMATOR_NAMES.len(), "{name}");
    for (est, cc) in &vs.crosscheck {
        for (q, c) in cc {
            assert!(c.compared >= 150, "{name} {est} {q}: {}", c.compared);
            assert_eq!(c.last_difference, 0.0, "{name} {est} {q}");
        }
    }
    // the corrections matter (so a ground copy without them would have differed): on the
    // same flight, borup2016 on the model without its corrections estimates otherwise
    if corrected {
        let [with, without] = [false, true].map(|strip| {
            let src = flight_on(file);
            let mut info = src.info.clone();
            if strip {
                info.model.as_mut().unwrap().corrections.clear();
            }
            let cfg = airdata::estimators::borup2016::Borup2016Config::default();
            let mut b = airdata::estimators::borup2016::Borup2016::new(&info, cfg).unwrap();
            let mut last = None;
            for f in src.frames {
                last = Some(airdata::estimators::Estimator::step(&mut b, &f.unwrap()));
            }
            last.unwrap().airspeed_mps.value
        });
        assert!((with - without).abs() > 0.05, "{name}: {with} vs {without}");
    }
    // the history holds this flight (20 s at 10 Hz), not the first (30 s)
    let h = &vs.history["wenz2016"];
    assert!(h.len() <= 201, "history of this flight only: {}", h.len());
    assert!(h.back().unwrap().onboard.t_s <= 20.0 + 1e-9);
}

/// The end of a flight is the vehicle's end message and the station's acknowledgement, not
/// a timeout: when the node returns, the station already holds every frame. Twenty flights
/// of one vehicle id in a row, each checked at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_flights_of_one_vehicle_end_without_a_lost_frame() {
    let g = start_ground().await;
    let (station, ep) = (g.station.clone(), g.ep.clone());
    // one session, as a companion computer restarting its pipeline: each flight's token
    // goes before the next one's comes
    let s = peer(&ep).await;
    for k in 1..=20u32 {
        let src = Source::open(&SourceSpec::Sim {
            scenario: "wenz2016".into(),
            options: SimOptions {
                duration_s: Some(4.0),
                seed: Some(100 + u64::from(k)),
                ..Default::default()
            },
        })
        .unwrap();
        let mut cfg = NodeConfig::new("uav-r");
        cfg.speed = 20.0;
        let report = run_node(&s, src, cfg, std::future::pending())
            .await
            .unwrap();
        assert_eq!(report.end_acks, 1, "flight {k}: the station acknowledged");
        let state = station.state.lock().unwrap();
        let vs = &state.vehicles["uav-r"];
        assert_eq!(vs.flight, k);
        assert!(vs.end_acked, "flight {k}");
        assert_eq!(vs.frames, report.frames_published, "flight {k}: frames");
        assert_eq!(vs.missed, 0, "flight {k}");
        assert_eq!(
            vs.onboard_estimates, report.estimates_published,
            "flight {k}"
        );
        assert!(vs.alarms.is_empty(), "flight {k}: {:?}", vs.alarms);
    }
    s.close().await.unwrap();
    g.stop().await;
}

/// A ground started while a vehicle has flown for 10 s already (500 frames, only in its
/// publishers' caches): it recovers the flight from its first frame, so that it has every
/// frame and estimate, none missed, re-runs the whole flight and agrees with the onboard
/// estimates exactly (the station asks no subscriber history: its resequencer brings a
/// publisher's start, `ground/src/station/reseq.rs`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ground_started_mid_flight_recovers_the_flight_from_its_start() {
    let (ground_s, ep) = hub().await;
    let s = peer(&ep).await;
    let node = tokio::spawn(async move {
        let mut cfg = NodeConfig::new("uav-early");
        cfg.speed = 10.0;
        let r = run_node(&s, source(11), cfg, std::future::pending())
            .await
            .unwrap();
        (s, r)
    });
    // 10 s of the 30 s flight before the station subscribes
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let g = station_on(ground_s, ep).await;
    let station = g.station.clone();
    let (s, report) = node.await.unwrap();
    s.close().await.unwrap();
    wait_for(&station, |state| {
        state.vehicles.get("uav-early").is_some_and(|vs| {
            !vs.alive
                && vs.frames >= report.frames_published
                && vs.onboard_estimates >= report.estimates_published
        })
    })
    .await;
    {
        let state = station.state.lock().unwrap();
        let vs = &state.vehicles["uav-early"];
        assert!(report.frames_published >= 1400, "{report:?}");
        assert_eq!(vs.frames, report.frames_published, "frames");
        assert_eq!((vs.missed, vs.estimates_missed), (0, 0));
        assert_eq!(
            vs.onboard_estimates, report.estimates_published,
            "estimates (refused {}: {:?}; missed {}, {})",
            vs.bad_payloads, vs.last_refused, vs.missed, vs.estimates_missed
        );
        assert_eq!(report.end_acks, 1, "the station acknowledged the end");
        assert!(
            vs.has_ground_copy() && vs.suspended.is_none(),
            "{:?}",
            vs.suspended
        );
        assert_eq!(vs.crosscheck.len(), ESTIMATOR_NAMES.len());
        // every onboard estimate compared, those that came before the vehicle's
        // configuration (the recovered start among them) once it came; the copy ran from
        // the first frame, or it would not agree exactly
        assert_eq!(vs.not_comparable, 0);
        let mut compared = 0;
        for (name, cc) in &vs.crosscheck {
            let onboard = vs.history[name].len() as u64;
            assert!(onboard >= 250, "{name}: {onboard}");
            assert!(
                vs.history[name].iter().all(|p| p.ground.is_some()),
                "{name}"
            );
            for (q, c) in cc {
                assert_eq!(c.compared, onboard, "{name} {q}");
                assert_eq!(c.last_difference, 0.0, "{name} {q}");
            }
            compared += onboard;
        }
        assert_eq!(compared, vs.onboard_estimates);
        assert!(vs.alarms.is_empty(), "{:?}", vs.alarms);
    }
    g.stop().await;
}
