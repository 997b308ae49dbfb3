//! The onboard node end to end over Zenoh on loopback: a node with a simulated source and a
//! test subscriber in the same process.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::{build_all, Estimate, SensorFrame};
use airdata::keys;
use airdata::wire;
use airdata_e2e::sim_source;
use onboard::node::{run_node, zenoh_config, NodeConfig, Source};
use std::collections::BTreeMap;
use std::time::Duration;
use zenoh::sample::SampleKind;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig, RecoveryConfig};

/// A node session listening on an ephemeral loopback port, and a client session on it.
async fn sessions() -> (zenoh::Session, zenoh::Session) {
    let node = zenoh::open(zenoh_config(None, &[], &["tcp/127.0.0.1:0".into()], false).unwrap())
        .await
        .unwrap();
    let locators = node.info().locators().await;
    let ep = locators
        .iter()
        .find(|l| l.protocol().as_str() == "tcp")
        .unwrap()
        .to_string();
    let test = zenoh::open(zenoh_config(None, &[ep], &[], false).unwrap())
        .await
        .unwrap();
    for _ in 0..50 {
        if test.info().peers_zid().await.next().is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    (node, test)
}

type Payloads = std::sync::Arc<std::sync::Mutex<Vec<Vec<u8>>>>;

/// The first reply to a query of `key` (with `payload`), waiting at most 5 s.
async fn first_reply(
    s: &zenoh::Session,
    key: String,
    payload: Option<Vec<u8>>,
) -> zenoh::query::Reply {
    let mut get = s.get(key).timeout(Duration::from_secs(5));
    if let Some(p) = payload {
        get = get.payload(p);
    }
    get.await.unwrap().recv_async().await.unwrap()
}

fn payloads() -> Payloads {
    Default::default()
}

fn taken(p: &Payloads) -> Vec<Vec<u8>> {
    std::mem::take(&mut *p.lock().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn node_stream_decodes_has_no_gaps_and_equals_offline_estimates() {
    let (node_s, test_s) = sessions().await;
    let v = "e2e-1";
    let (raw, est) = (payloads(), payloads());
    let (r2, e2) = (raw.clone(), est.clone());
    let frames_sub = test_s
        .declare_subscriber(keys::sensors(v))
        .history(HistoryConfig::default().detect_late_publishers())
        .recovery(RecoveryConfig::default().heartbeat())
        .subscriber_detection()
        .callback(move |s| {
            assert_eq!(s.encoding().to_string(), wire::ENCODING_FRAME);
            r2.lock().unwrap().push(s.payload().to_bytes().into_owned());
        })
        .await
        .unwrap();
    let misses = frames_sub.sample_miss_listener().await.unwrap();
    let _est_sub = test_s
        .declare_subscriber(keys::estimates(v))
        .history(HistoryConfig::default().detect_late_publishers())
        .recovery(RecoveryConfig::default().heartbeat())
        .callback(move |s| e2.lock().unwrap().push(s.payload().to_bytes().into_owned()))
        .await
        .unwrap();
    let alive = test_s
        .liveliness()
        .declare_subscriber(keys::VehiclePattern::all().alive())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;

    let source = sim_source("wenz2016", 40.0, 3);
    let info = source.info.clone();
    let mut cfg = NodeConfig::new(v);
    cfg.speed = 20.0;
    let report = run_node(&node_s, source, cfg, std::future::pending())
        .await
        .unwrap();
    assert_eq!(report.frames_in, 4001);
    assert_eq!(report.frames_published, 2000);
    tokio::time::sleep(Duration::from_millis(500)).await;

    // every frame decodes, in order, none missing
    let frames: Vec<SensorFrame> = taken(&raw)
        .iter()
        .map(|b| wire::decode_frame(b).unwrap())
        .collect();
    assert_eq!(frames.len() as u64, report.frames_published, "frames lost");
    assert!(frames.windows(2).all(|w| w[1].t_s > w[0].t_s));
    assert!(
        misses.try_recv().unwrap().is_none(),
        "miss detection reported a gap"
    );

    // every estimate decodes and equals the library's offline result on the same frames
    let mut received: BTreeMap<&'static str, Vec<Estimate>> = BTreeMap::new();
    for b in taken(&est) {
        let (name, e) = wire::decode_estimate(&b).unwrap();
        received.entry(name).or_default().push(e);
    }
    assert_eq!(
        received.values().map(Vec::len).sum::<usize>() as u64,
        report.estimates_published
    );
    let (mut offline, _) = build_all(&info, true);
    let mut by_t: BTreeMap<&'static str, BTreeMap<u64, Estimate>> = BTreeMap::new();
    for f in &frames {
        for est in offline.iter_mut() {
            let e = est.step(f);
            by_t.entry(est.name())
                .or_default()
                .insert(f.t_s.to_bits(), wire::wire_view(&e));
        }
    }
    assert_eq!(received.len(), airdata::estimators::ESTIMATOR_NAMES.len());
    for (name, list) in &received {
        assert!(list.len() >= 390, "{name}: {}", list.len());
        for e in list {
            let off = by_t[name]
                .get(&e.t_s.to_bits())
                .expect("estimate at a published frame time");
            assert_eq!(e, off, "{name} at {}", e.t_s);
        }
    }

    // the liveliness token came and went
    let mut kinds = Vec::new();
    while let Ok(Some(s)) = alive.try_recv() {
        assert_eq!(s.key_expr().as_str(), keys::alive(v));
        kinds.push(s.kind());
    }
    assert_eq!(kinds, vec![SampleKind::Put, SampleKind::Delete]);
    test_s.close().await.unwrap();
    node_s.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_through_the_queryable_resets_the_estimator() {
    let (node_s, test_s) = sessions().await;
    let v = "e2e-2";
    let (raw, est) = (payloads(), payloads());
    let (r2, e2) = (raw.clone(), est.clone());
    let _est_sub = test_s
        .declare_subscriber(keys::estimate(v, "wenz2016"))
        .recovery(RecoveryConfig::default().heartbeat())
        .callback(move |s| e2.lock().unwrap().push(s.payload().to_bytes().into_owned()))
        .await
        .unwrap();
    let _frames_sub = test_s
        .declare_subscriber(keys::sensors(v))
        .recovery(RecoveryConfig::default().heartbeat())
        .callback(move |s| r2.lock().unwrap().push(s.payload().to_bytes().into_owned()))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let source = sim_source("wenz2016", 60.0, 4);
    let info = source.info.clone();
    let mut cfg = NodeConfig::new(v);
    cfg.speed = 10.0;
    // this test asks for the configuration like a ground station but acknowledges no end:
    // the node waits this long for it, then leaves
    cfg.end_wait_s = 1.0;
    let node = tokio::spawn(async move {
        let r = run_node(&node_s, source, cfg, std::future::pending()).await;
        (node_s, r)
    });
    // after 3 s of wall time (30 s of flight) restart wenz2016
    tokio::time::sleep(Duration::from_secs(3)).await;
    let reply = first_reply(&test_s, keys::control_restart(v, "wenz2016"), None).await;
    let sample = reply.result().expect("restart answered");
    let r: airdata::protocol::RestartReply =
        airdata::protocol::decode(&sample.payload().to_bytes()).unwrap();
    assert_eq!(r.epochs.get("wenz2016"), Some(&1));
    // a restart asked again with its request id (a station whose query lost its answer) is
    // answered again, not done twice; a new id is a new restart
    let ask = |request_id: u64| {
        let test_s = test_s.clone();
        async move {
            let request = airdata::protocol::RestartRequest {
                v: airdata::protocol::PROTOCOL_VERSION,
                request_id,
            };
            let key = keys::control_restart(v, "johansen2015");
            let reply = first_reply(&test_s, key, Some(airdata::protocol::encode(&request))).await;
            let r: airdata::protocol::RestartReply =
                airdata::protocol::decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
            r.epochs["johansen2015"]
        }
    };
    assert_eq!(
        [ask(7).await, ask(7).await, ask(8).await, ask(7).await],
        [1, 1, 2, 1]
    );
    // an unknown estimator gets an error reply naming it
    let reply = first_reply(&test_s, keys::control_restart(v, "nosuch"), None).await;
    let err = reply.result().expect_err("error reply");
    let e: airdata::protocol::ControlErrorReply =
        airdata::protocol::decode(&err.payload().to_bytes()).unwrap();
    assert!(
        matches!(&e.error, airdata::protocol::ControlError::UnknownEstimator { name, running }
            if name == "nosuch" && running.iter().any(|r| r == "wenz2016")),
        "{e:?}"
    );
    // the description carries the full aircraft model the node flies
    let reply = first_reply(&test_s, keys::control_config(v), None).await;
    let d: airdata::protocol::NodeDescription =
        airdata::protocol::decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(d.aircraft.model, info.model);
    assert_eq!(d.node.vehicle, v);
    assert!(d.estimators.contains_key("wenz2016"), "{:?}", d.estimators);
    // forged end acknowledgements (junk, another flight) are refused by name and not
    // counted (end_acks stays 0 below)
    let other = airdata::protocol::EndAck {
        ack_id: None,
        v: airdata::protocol::PROTOCOL_VERSION,
        flight: airdata::protocol::FlightId::new(1, 1),
        frames_received: 0,
        frames_missed: 0,
        estimates_missed: 0,
        estimates_received: 0,
    };
    for (payload, says) in [
        (b"junk".to_vec(), "end-of-flight acknowledgement"),
        (
            airdata::protocol::encode(&other),
            "acknowledges flight 1-00000001",
        ),
    ] {
        let reply = first_reply(&test_s, keys::control_ack(v), Some(payload)).await;
        let err = reply
            .result()
            .expect_err("a forged acknowledgement is refused");
        let e: airdata::protocol::ControlErrorReply =
            airdata::protocol::decode(&err.payload().to_bytes()).unwrap();
        assert!(
            matches!(&e.error, airdata::protocol::ControlError::BadRequest { detail } if detail.contains(says)),
            "{e:?}"
        );
    }
    let (node_s, report) = node.await.unwrap();
    assert_eq!(report.unwrap().end_acks, 0);
    tokio::time::sleep(Duration::from_millis(300)).await;

    let frames: Vec<SensorFrame> = taken(&raw)
        .iter()
        .map(|b| wire::decode_frame(b).unwrap())
        .collect();
    let ests: Vec<Estimate> = taken(&est)
        .iter()
        .map(|b| wire::decode_estimate(b).unwrap().1)
        .collect();
    let first_new = ests
        .iter()
        .position(|e| e.epoch == 1)
        .expect("estimates of the new epoch");
    assert!(first_new > 0 && ests[first_new..].iter().all(|e| e.epoch == 1));
    let last_old_t = ests[first_new - 1].t_s;
    let first_new_t = ests[first_new].t_s;
    // The reset took effect at one of the frames between the last old and the first new
    // estimate: a fresh estimator started at that frame reproduces every later estimate bit
    // for bit (state and covariance back to their initial values).
    let candidates: Vec<usize> = frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.t_s > last_old_t && f.t_s <= first_new_t)
        .map(|(i, _)| i)
        .collect();
    let matches = candidates.iter().any(|&k| {
        let (mut all, _) = build_all(&info, true);
        let est = all.iter_mut().find(|e| e.name() == "wenz2016").unwrap();
        let mut out = BTreeMap::new();
        for f in &frames[k..] {
            let mut e = wire::wire_view(&est.step(f));
            e.epoch = 1;
            out.insert(f.t_s.to_bits(), e);
        }
        ests[first_new..]
            .iter()
            .all(|e| out.get(&e.t_s.to_bits()) == Some(e))
    });
    assert!(
        matches,
        "no restart frame reproduces the new epoch's estimates"
    );
    test_s.close().await.unwrap();
    node_s.close().await.unwrap();
}

/// A source of frames with garbage in it.
fn garbage_source() -> Source {
    let mut base = sim_source("calm", 20.0, 1);
    let frames: Vec<SensorFrame> = base.frames.by_ref().map(Result::unwrap).collect();
    let mut out = Vec::new();
    for (i, mut f) in frames.into_iter().enumerate() {
        match i {
            500 => f.acc_body_mps2.z = f64::NAN,
            600 => f.gyro_body_radps.x = 1e9,
            700 => f.t_s -= 5.0,
            _ => {}
        }
        // GNSS goes missing for 4 s
        if (1000..1400).contains(&i) {
            f.gnss_vel_ned_mps = None;
        }
        out.push(Ok(f));
    }
    Source {
        info: base.info,
        channels: base.channels,
        frames: Box::new(out.into_iter()),
        live: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_in_source_and_on_the_wire_is_counted_not_fatal() {
    let (node_s, test_s) = sessions().await;
    let v = "e2e-3";
    let (status, est) = (payloads(), payloads());
    let (s2, e2) = (status.clone(), est.clone());
    let _status_sub = test_s
        .declare_subscriber(keys::status(v))
        .callback(move |s| s2.lock().unwrap().push(s.payload().to_bytes().into_owned()))
        .await
        .unwrap();
    let _est_sub = test_s
        .declare_subscriber(keys::estimates(v))
        .callback(move |s| e2.lock().unwrap().push(s.payload().to_bytes().into_owned()))
        .await
        .unwrap();
    // a corrupted payload on the key space does not crash a subscriber using the decoder
    let raw = test_s.declare_subscriber(keys::sensors(v)).await.unwrap();
    test_s
        .put(keys::sensors(v), vec![1u8, 1, 0xff, 3])
        .await
        .unwrap();
    test_s.put(keys::sensors(v), vec![9u8; 60]).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut errors = 0;
    while let Ok(Some(s)) = raw.try_recv() {
        if wire::decode_frame(&s.payload().to_bytes()).is_err() {
            errors += 1;
        }
    }
    assert_eq!(errors, 2);
    // (a full FIFO handler would stall the session's deliveries)
    raw.undeclare().await.unwrap();

    let mut cfg = NodeConfig::new(v);
    cfg.speed = 20.0;
    cfg.raw_decimation = 1;
    let report = run_node(&node_s, garbage_source(), cfg, std::future::pending())
        .await
        .unwrap();
    assert_eq!(report.input.non_finite, 1);
    assert_eq!(report.input.out_of_range, 1);
    assert_eq!(report.input.time_backwards, 1);
    assert_eq!(report.input.gnss_missing, 1);
    assert_eq!(report.frames_in, 2001);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let statuses = taken(&status);
    let status = onboard::node::decode_status(statuses.last().expect("status messages")).unwrap();
    assert_eq!(status.input.non_finite, 1);
    assert_eq!(status.input.time_backwards, 1);
    assert_eq!(status.input.gnss_missing, 1);
    // the estimators kept publishing, and never a NaN
    let ests = taken(&est);
    for b in &ests {
        let (_, e) = wire::decode_estimate(b).unwrap();
        assert!(e.is_finite());
    }
    assert_eq!(ests.len() as u64, report.estimates_published);
    test_s.close().await.unwrap();
    node_s.close().await.unwrap();
}
