//! The API's handlers driven with `oneshot`, no network.

use super::*;
use axum::body::Body;
use axum::http::Request;
use tower::ServiceExt;

fn state() -> AppState {
    let station = Station::default();
    station
        .state
        .lock()
        .unwrap()
        .vehicles
        .insert("uav-1".into(), Default::default());
    AppState {
        query_timeout: Duration::from_millis(200),
        ..AppState::new(station, None, "secret")
    }
}

async fn call(req: Request<Body>) -> (StatusCode, Value) {
    let resp = app(state()).oneshot(req).await.unwrap();
    let status = resp.status();
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap();
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

fn get(uri: &str) -> Request<Body> {
    Request::get(uri).body(Body::empty()).unwrap()
}

fn post(uri: &str, token: Option<&str>) -> Request<Body> {
    let mut b = Request::post(uri);
    if let Some(t) = token {
        b = b.header("authorization", format!("Bearer {t}"));
    }
    b.body(Body::empty()).unwrap()
}

#[tokio::test]
async fn lists_and_describes_vehicles() {
    let (s, v) = call(get("/api/vehicles")).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["vehicles"][0]["id"], "uav-1");
    let (s, v) = call(get("/api/vehicles/uav-1")).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["alive"], false);
    let (s, v) = call(get("/api/vehicles/uav-1/estimates")).await;
    assert_eq!(s, StatusCode::OK);
    assert!(v["onboard"].is_object());
    let (s, v) = call(get("/api/alarms")).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["alarms"], json!([]));
}

#[tokio::test]
async fn stream_sends_vehicle_events() {
    use http_body_util::BodyExt;
    let resp = app(state())
        .oneshot(get("/api/stream?interval_ms=50"))
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert_eq!(resp.headers()["content-type"], "text/event-stream");
    let mut body = resp.into_body();
    let mut text = String::new();
    while !text.contains("\n\n") {
        let frame = body.frame().await.unwrap().unwrap();
        text.push_str(&String::from_utf8_lossy(&frame.into_data().unwrap()));
    }
    assert!(text.starts_with("event: vehicles\n"), "{text}");
    let data = text.lines().find_map(|l| l.strip_prefix("data: ")).unwrap();
    let v: Value = serde_json::from_str(data).unwrap();
    assert_eq!(v["vehicles"][0]["id"], "uav-1");
    let (s, _) = call(get("/api/stream?interval_ms=1")).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
}

#[tokio::test]
async fn the_openapi_description_covers_every_route() {
    let (s, v) = call(get("/api/openapi.json")).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["openapi"].as_str().unwrap().split('.').next(), Some("3"));
    let mut paths: Vec<&str> = v["paths"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    paths.sort();
    assert_eq!(
        paths,
        [
            "/api/alarms",
            "/api/openapi.json",
            "/api/station",
            "/api/stream",
            "/api/vehicles",
            "/api/vehicles/{id}",
            "/api/vehicles/{id}/estimates",
            "/api/vehicles/{id}/estimators/{name}/restart",
            "/api/vehicles/{id}/history",
        ]
    );
    let restart = &v["paths"]["/api/vehicles/{id}/estimators/{name}/restart"]["post"];
    for code in ["200", "400", "401", "404", "504"] {
        assert!(restart["responses"][code].is_object(), "{code}");
    }
    assert!(v["components"]["securitySchemes"]["bearer"].is_object());
    assert!(v["components"]["schemas"]["HistorySample"].is_object());
}

#[test]
fn the_token_is_checked_in_any_scheme_case_and_an_empty_one_opens_nothing() {
    let with = |value: &str| {
        let mut h = HeaderMap::new();
        h.insert(axum::http::header::AUTHORIZATION, value.parse().unwrap());
        h
    };
    assert!(authorised(&with("Bearer secret"), "secret").is_ok());
    assert!(authorised(&with("bearer secret"), "secret").is_ok());
    assert!(authorised(&with("Bearer secre"), "secret").is_err());
    assert!(authorised(&with("Bearer secrets"), "secret").is_err());
    assert!(authorised(&with("Basic secret"), "secret").is_err());
    assert!(authorised(&with("Bearer "), "").is_err());
    assert!(authorised(&HeaderMap::new(), "secret").is_err());
}

#[tokio::test]
async fn the_station_reports_its_limits_and_what_they_refused() {
    let st = state();
    st.station.state.lock().unwrap().refused_vehicles = 3;
    let resp = app(st).oneshot(get("/api/station")).await.unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    let bytes = axum::body::to_bytes(resp.into_body(), 1 << 20)
        .await
        .unwrap();
    let v: Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(v["refused_vehicles"], 3);
    assert_eq!(v["limits"]["max_vehicles"], 256);
    assert_eq!(v["vehicles"], 1);
}

#[tokio::test]
async fn history_returns_the_window_thinned() {
    let st = state();
    {
        let mut g = st.station.state.lock().unwrap();
        let vs = g.vehicles.get_mut("uav-1").unwrap();
        let h = vs.history.entry("wenz2016".into()).or_default();
        for k in 0..100 {
            let mut e = airdata::estimators::Estimate::empty(k as f64 * 0.1, 0);
            e.alpha_rad.value = 0.01 * k as f64;
            h.push_back(crate::station::HistoryPoint {
                onboard: (&e).into(),
                ground: None,
            });
        }
    }
    let resp = app(st)
        .oneshot(get(
            "/api/vehicles/uav-1/history?estimator=wenz2016&from_t_s=2&to_t_s=5.05&max_points=10",
        ))
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    let v: Value = serde_json::from_slice(
        &axum::body::to_bytes(resp.into_body(), 1 << 20)
            .await
            .unwrap(),
    )
    .unwrap();
    let w = v["estimators"]["wenz2016"].as_array().unwrap();
    // 31 points in [2, 5.05] (t = 2.0 .. 5.0), thinned by 4 to 8
    assert_eq!(w.len(), 8, "{w:?}");
    assert!((w[0]["t_s"].as_f64().unwrap() - 2.0).abs() < 1e-9);
    assert!((w[1]["t_s"].as_f64().unwrap() - 2.4).abs() < 1e-9);
    let a = w[1]["alpha_deg"].as_f64().unwrap();
    assert!((a - 0.24f64.to_degrees()).abs() < 1e-9, "{a}");
}

#[tokio::test]
async fn the_dashboard_is_served() {
    for (path, ty) in [
        ("/", "text/html"),
        ("/app.js", "text/javascript"),
        ("/vendor/uplot/uPlot.iife.min.js", "text/javascript"),
    ] {
        let resp = app(state()).oneshot(get(path)).await.unwrap();
        assert_eq!(resp.status(), StatusCode::OK, "{path}");
        assert!(resp.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with(ty));
    }
}

#[tokio::test]
async fn errors_are_json_with_the_right_status() {
    let (s, v) = call(get("/api/vehicles/nope")).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert!(v["error"].as_str().unwrap().contains("nope"));
    let (s, v) = call(get("/api/nothing")).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert!(v["error"].is_string());
    let restart = "/api/vehicles/uav-1/estimators/wenz2016/restart";
    let (s, v) = call(post(restart, None)).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    assert!(v["error"].as_str().unwrap().contains("bearer"));
    let (s, _) = call(post(restart, Some("guess"))).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    let (s, v) = call(post(&format!("{restart}?target=moon"), Some("secret"))).await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert!(v["error"].as_str().unwrap().contains("moon"));
    let (s, v) = call(post(
        "/api/vehicles/uav-1/estimators/kalman9/restart",
        Some("secret"),
    ))
    .await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert!(v["error"].as_str().unwrap().contains("kalman9"));
    let (s, _) = call(post(
        "/api/vehicles/ghost/estimators/wenz2016/restart",
        Some("secret"),
    ))
    .await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    // no way to reach the vehicle: 504 with a message
    let (s, v) = call(post(&format!("{restart}?target=onboard"), Some("secret"))).await;
    assert_eq!(s, StatusCode::GATEWAY_TIMEOUT);
    assert!(v["error"].is_string());
    // a ground restart needs a ground copy
    let (s, v) = call(post(&format!("{restart}?target=ground"), Some("secret"))).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
    assert!(v["error"].as_str().unwrap().contains("ground copy"));
}

/// A restart request from `addr` with `token`.
fn restart_from(addr: [u8; 4], token: &str) -> Request<Body> {
    let mut r = Request::post("/api/vehicles/uav-1/estimators/wenz2016/restart?target=ground")
        .header("authorization", format!("Bearer {token}"))
        .body(Body::empty())
        .unwrap();
    r.extensions_mut()
        .insert(ConnectInfo(SocketAddr::from((addr, 40000))));
    r
}

#[tokio::test]
async fn wrong_tokens_are_throttled_per_address_with_a_json_429() {
    let app = app(state());
    for _ in 0..5 {
        let resp = app
            .clone()
            .oneshot(restart_from([10, 0, 0, 1], "guess"))
            .await
            .unwrap();
        assert_eq!(resp.status(), StatusCode::UNAUTHORIZED);
    }
    // the sixth attempt, even with the right token, is refused until the window ends
    let resp = app
        .clone()
        .oneshot(restart_from([10, 0, 0, 1], "secret"))
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::TOO_MANY_REQUESTS);
    let wait: u64 = resp.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((50..=60).contains(&wait), "{wait}");
    let body = axum::body::to_bytes(resp.into_body(), 1 << 16)
        .await
        .unwrap();
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains("too many wrong tokens"),
        "{v}"
    );
    // another address with the right token gets through (404: no ground copy yet)
    let resp = app
        .clone()
        .oneshot(restart_from([10, 0, 0, 2], "secret"))
        .await
        .unwrap();
    assert_ne!(resp.status(), StatusCode::TOO_MANY_REQUESTS);
    assert_ne!(resp.status(), StatusCode::UNAUTHORIZED);
    let (status, v) = {
        let resp = app
            .oneshot(Request::get("/api/station").body(Body::empty()).unwrap())
            .await
            .unwrap();
        let status = resp.status();
        let b = axum::body::to_bytes(resp.into_body(), 1 << 16)
            .await
            .unwrap();
        (status, serde_json::from_slice::<Value>(&b).unwrap())
    };
    assert_eq!(status, StatusCode::OK);
    assert_eq!(v["throttled_token_checks"], 1, "{v}");
}

#[tokio::test]
async fn the_recommended_sources_are_in_every_view_of_an_estimate() {
    use airdata::estimators::recommended::{Source, Sources};
    let st = state();
    let mut e = airdata::estimators::Estimate::empty(4.0, 0);
    e.sources = Some(Sources {
        alpha: Source::LiftModel,
        beta: Source::Kinematic,
        airspeed: Source::PitotCalibrated,
        wind: Source::TurbulenceFilter,
    });
    {
        let mut g = st.station.state.lock().unwrap();
        let vs = g.vehicles.get_mut("uav-1").unwrap();
        vs.latest_onboard.insert("recommended".into(), e);
        vs.latest_onboard.insert(
            "wenz2016".into(),
            airdata::estimators::Estimate::empty(4.0, 0),
        );
        let h = vs.history.entry("recommended".into()).or_default();
        h.push_back(crate::station::HistoryPoint {
            onboard: (&e).into(),
            ground: None,
        });
    }
    let want = json!({"alpha": "lift_model", "beta": "kinematic",
        "airspeed": "pitot_calibrated", "wind": "turbulence_filter"});
    let snap = snapshot(&st.station).unwrap();
    assert_eq!(
        snap["vehicles"][0]["latest"]["recommended"]["sources"],
        want
    );
    assert_eq!(
        snap["vehicles"][0]["latest"]["wenz2016"]["sources"],
        Value::Null
    );
    let app = app(st);
    let body = |resp: axum::response::Response| async move {
        let b = axum::body::to_bytes(resp.into_body(), 1 << 20)
            .await
            .unwrap();
        serde_json::from_slice::<Value>(&b).unwrap()
    };
    let resp = app
        .clone()
        .oneshot(get("/api/vehicles/uav-1/estimates"))
        .await
        .unwrap();
    assert_eq!(body(resp).await["onboard"]["recommended"]["sources"], want);
    let resp = app
        .oneshot(get("/api/vehicles/uav-1/history?estimator=recommended"))
        .await
        .unwrap();
    assert_eq!(
        body(resp).await["estimators"]["recommended"][0]["sources"],
        want
    );
}
