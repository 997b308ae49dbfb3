//! The shipped secure configuration end to end (`ground secure-setup`): a router with mutual
//! TLS and an access-control list, a ground station and a vehicle as its clients, and
//! attackers: a peer with no certificate, one whose certificate claims to be the ground but
//! comes from another authority, and a second vehicle (a valid certificate) that tries to
//! restart the first one's estimators, read its configuration, publish under its id and
//! under an id of its own invention, and listen to its data.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::sim::SimOptions;
use airdata_e2e::http::call;
use ground::secure::{setup, Auth, SetupArgs};
use onboard::node::{run_node, zenoh_config, NodeConfig, Source, SourceSpec};
use onboard::zconfig::Authentication;
use serde_json::Value;
use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

/// Restarts asked for while another client comes and goes.
const CHURN_RESTARTS: u32 = 150;

fn listed<'a>(list: &'a Value, id: &str) -> Option<&'a Value> {
    list["vehicles"].as_array()?.iter().find(|v| v["id"] == id)
}

/// A client of the router at `ep` on the configuration file `file`.
async fn client(file: &Path, ep: &str, auth: Auth) -> zenoh::Session {
    let c = zenoh_config(Some(file), &[ep.to_string()], &[], false).unwrap();
    let expected = match auth {
        Auth::Mtls => Authentication::MutualTls,
        Auth::Usrpwd => Authentication::UserPassword,
    };
    assert_eq!(onboard::zconfig::authentication(&c), expected);
    zenoh::open(c).await.unwrap()
}

/// Replies to a query (none when the access-control list stops it).
async fn replies(s: &zenoh::Session, key: &str) -> usize {
    let r = s
        .get(key)
        .timeout(Duration::from_millis(1500))
        .await
        .unwrap();
    let mut n = 0;
    while let Ok(reply) = r.recv_async().await {
        match reply.result() {
            Ok(_) => n += 1,
            Err(e) => eprintln!("{key}: error reply {:?}", e.payload().try_to_string()),
        }
    }
    n
}

/// A session that could not authenticate: opening it fails (a client must reach its
/// router) or it reaches nobody.
async fn refused(config: zenoh::Config) {
    if let Ok(s) = zenoh::open(config).await {
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(s.info().routers_zid().await.count(), 0);
        assert_eq!(replies(&s, "airdata/uav-1/control/config").await, 0);
    }
}

async fn vehicle_listed(addr: SocketAddr, id: &str, want: bool) -> Value {
    let mut last = Value::Null;
    for _ in 0..50 {
        last = call(addr, "GET", "/api/vehicles", None).await.json;
        if listed(&last, id).is_some() == want {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    last
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_mutual_tls_only_the_ground_controls_a_vehicle_and_a_vehicle_is_only_itself() {
    only_the_ground_controls_a_vehicle_and_a_vehicle_is_only_itself(Auth::Mtls).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_passwords_only_the_ground_controls_a_vehicle_and_a_vehicle_is_only_itself() {
    only_the_ground_controls_a_vehicle_and_a_vehicle_is_only_itself(Auth::Usrpwd).await;
}

async fn only_the_ground_controls_a_vehicle_and_a_vehicle_is_only_itself(auth: Auth) {
    airdata_e2e::logs_from_env();
    let dir = tempfile::tempdir().unwrap();
    let files = setup(&SetupArgs {
        out: dir.path().join("secure"),
        vehicles: vec!["uav-1".into(), "uav-2".into()],
        router_host: "127.0.0.1".into(),
        router_port: 7447,
        days: 2,
        auth,
    })
    .unwrap();
    // the router on a free port (the file's endpoint replaced)
    let rc = zenoh_config(Some(&files.router), &[], &["tls/127.0.0.1:0".into()], false).unwrap();
    let router = zenoh::open(rc).await.unwrap();
    let ep = router.info().locators().await[0].to_string();
    assert!(ep.starts_with("tls/127.0.0.1:"), "{ep}");

    let ground_s = client(&files.ground, &ep, auth).await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let options = ground::ServeOptions {
        token: "t0ken".into(),
        ..Default::default()
    };
    let server = tokio::spawn(ground::serve(ground_s.clone(), listener, options, async {
        let _ = stop_rx.await;
    }));
    let uav1 = client(&files.vehicles[0].1, &ep, auth).await;
    let u1 = uav1.clone();
    let node = tokio::spawn(async move {
        let source = Source::open(&SourceSpec::Sim {
            scenario: "wenz2016".into(),
            options: SimOptions {
                duration_s: Some(600.0),
                seed: Some(4),
                ..Default::default()
            },
        })
        .unwrap();
        let mut cfg = NodeConfig::new("uav-1");
        cfg.speed = 5.0;
        run_node(&u1, source, cfg, std::future::pending()).await
    });
    let list = vehicle_listed(addr, "uav-1", true).await;
    assert_eq!(listed(&list, "uav-1").unwrap()["alive"], true, "{list}");

    // the ground restarts uav-1's estimator through the router: allowed
    let path = "/api/vehicles/uav-1/estimators/wenz2016/restart?target=onboard";
    let r = call(addr, "POST", path, Some("t0ken")).await;
    assert_eq!(r.status, 200, "{}", r.text);
    assert_eq!(r.json["onboard_epochs"]["wenz2016"], 1, "{}", r.text);
    assert!(replies(&ground_s, "airdata/uav-1/control/config").await >= 1);
    // Restarts while another client joins and leaves the router (subscribing on its own
    // keys) are each done once, no more: zenoh loses a reply or ends a query early now and
    // then as the router's routes change (about 1 in 300 here), the station asks again with
    // the same request id, and the vehicle answers again without restarting twice.
    let churn = {
        let (file, ep) = (files.vehicles[1].1.clone(), ep.clone());
        tokio::spawn(async move {
            loop {
                let u = client(&file, &ep, auth).await;
                let sub = u.declare_subscriber("airdata/uav-2/control/**").await;
                tokio::time::sleep(Duration::from_millis(30)).await;
                drop(sub);
                u.close().await.unwrap();
            }
        })
    };
    for k in 2..2 + CHURN_RESTARTS {
        let r = call(addr, "POST", path, Some("t0ken")).await;
        assert_eq!(r.status, 200, "{}", r.text);
        assert_eq!(r.json["onboard_epochs"]["wenz2016"], k, "{}", r.text);
    }
    churn.abort();
    // (gone before uav-2's own checks below; a panic in it, a failed connection, fails here)
    let stopped = churn.await.unwrap_err();
    assert!(stopped.is_cancelled(), "{stopped}");

    // the second vehicle, with a valid certificate of its own
    let uav2 = client(&files.vehicles[1].1, &ep, auth).await;
    assert_eq!(replies(&uav2, "airdata/uav-1/control/restart/all").await, 0);
    assert_eq!(replies(&uav2, "airdata/uav-1/control/config").await, 0);
    assert_eq!(replies(&uav2, "airdata/*/control/config").await, 0);
    let heard = uav2.declare_subscriber("airdata/uav-1/**").await.unwrap();
    // uav-1 publishes a few hundred samples a second: none reaches uav-2 (tested before uav-2
    // puts anything, since a session hears its own puts)
    tokio::time::sleep(Duration::from_millis(700)).await;
    assert!(
        heard.try_recv().unwrap().is_none(),
        "uav-2 heard uav-1's data"
    );
    drop(heard);
    let own = uav2
        .liveliness()
        .declare_token("airdata/uav-2/alive")
        .await
        .unwrap();
    let forged = uav2
        .liveliness()
        .declare_token("airdata/uav-evil/alive")
        .await
        .unwrap();
    for _ in 0..5 {
        uav2.put("airdata/uav-1/sensors", vec![0xA5u8; 64])
            .await
            .unwrap();
        uav2.put("airdata/uav-1/estimate/wenz2016", vec![0xA5u8; 64])
            .await
            .unwrap();
        uav2.put("airdata/uav-2/sensors", vec![0xA5u8; 64])
            .await
            .unwrap();
    }
    // its own id is followed (and its junk counted): the link works, the list lets it be
    // itself; the invented id is not
    let list = vehicle_listed(addr, "uav-2", true).await;
    assert!(listed(&list, "uav-2").is_some(), "{list}");
    for _ in 0..30 {
        let list = call(addr, "GET", "/api/vehicles", None).await.json;
        if listed(&list, "uav-2").is_some_and(|v| v["bad_payloads"] == 5) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let list = call(addr, "GET", "/api/vehicles", None).await.json;
    assert_eq!(listed(&list, "uav-2").unwrap()["bad_payloads"], 5, "{list}");
    assert!(listed(&list, "uav-evil").is_none(), "{list}");
    assert_eq!(listed(&list, "uav-1").unwrap()["bad_payloads"], 0, "{list}");
    drop((own, forged));

    // a peer with the authority's certificate to check the router by, but no certificate
    // or password of its own
    let mut anon = zenoh_config(None, std::slice::from_ref(&ep), &[], true).unwrap();
    let ca = dir.path().join("secure/ca.pem").display().to_string();
    anon.insert_json5("transport/link/tls/root_ca_certificate", &format!("{ca:?}"))
        .unwrap();
    refused(anon).await;
    // a certificate (or a user name) that says "ground", from an authority (or with a
    // password) of the attacker's own
    let fake = setup(&SetupArgs {
        out: dir.path().join("fake"),
        vehicles: vec!["uav-x".into()],
        router_host: "127.0.0.1".into(),
        router_port: 7447,
        days: 2,
        auth,
    })
    .unwrap();
    let mut impostor =
        zenoh_config(Some(&fake.ground), std::slice::from_ref(&ep), &[], false).unwrap();
    impostor
        .insert_json5("transport/link/tls/root_ca_certificate", &format!("{ca:?}"))
        .unwrap();
    refused(impostor).await;

    // after all that, uav-1 was restarted by the ground only
    let v = call(addr, "GET", "/api/vehicles/uav-1", None).await;
    assert_eq!(v.status, 200, "{}", v.text);
    assert!(replies(&ground_s, "airdata/uav-1/control/config").await >= 1);
    let r = call(addr, "POST", path, Some("t0ken")).await;
    assert_eq!(
        r.json["onboard_epochs"]["wenz2016"],
        2 + CHURN_RESTARTS,
        "{}",
        r.text
    );

    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
    node.abort();
    for s in [uav1, uav2, ground_s, router] {
        s.close().await.unwrap();
    }
}
