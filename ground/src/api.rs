//! The HTTP/JSON API of the ground station (axum). [`app`] builds the router from the
//! state; serving is separate, so tests drive the router with `tower::ServiceExt::oneshot`.
//!
//! | method and path | what |
//! |---|---|
//! | `GET /api/vehicles` | every vehicle seen: alive or lost, counters, active alarms |
//! | `GET /api/vehicles/{id}` | one vehicle with its cross-check and status |
//! | `GET /api/vehicles/{id}/estimates` | latest estimate per estimator, onboard and ground |
//! | `GET /api/alarms` | every alarm of every vehicle |
//! | `GET /api/stream?interval_ms=N` | server-sent events: a `vehicles` event every N ms (default 500) with each vehicle's summary and latest onboard air data |
//! | `POST /api/vehicles/{id}/estimators/{name}/restart?target=onboard\|ground\|both` | restart (bearer token) |
//!
//! Errors are JSON `{"error": message}` with 400 (bad request), 401 (missing or wrong
//! token), 404 (unknown vehicle or estimator), 504 (the vehicle did not answer).

use crate::station::Station;
use airdata::keys;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{json, Value};
use std::time::Duration;

/// What the handlers share.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The station's state.
    pub station: Station,
    /// Session for onboard restarts (`None`: onboard restarts answer 504).
    pub session: Option<zenoh::Session>,
    /// Bearer token required by mutating endpoints.
    pub token: String,
    /// How long to wait for a vehicle's answer.
    pub query_timeout: Duration,
}

/// An API error: status and message, rendered as JSON.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// What went wrong.
    pub message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(json!({"error": self.message}))).into_response()
    }
}

/// The router.
pub fn app(state: AppState) -> Router {
    Router::new()
        .route("/api/vehicles", get(vehicles))
        .route("/api/vehicles/{id}", get(vehicle))
        .route("/api/vehicles/{id}/estimates", get(estimates))
        .route("/api/alarms", get(alarms))
        .route("/api/stream", get(stream))
        .route(
            "/api/vehicles/{id}/estimators/{name}/restart",
            post(restart),
        )
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such endpoint") })
        .with_state(state)
}

fn summary(id: &str, vs: &crate::station::VehicleState) -> Value {
    json!({
        "id": id,
        "alive": vs.alive,
        "lost_count": vs.lost_count,
        "frames": vs.frames,
        "missed": vs.missed,
        "bad_payloads": vs.bad_payloads,
        "onboard_estimates": vs.onboard_estimates,
        "not_comparable": vs.not_comparable,
        "suspended": vs.suspended,
        "active_alarms": vs.alarms.iter().filter(|a| a.active).count(),
    })
}

fn locked(
    station: &Station,
) -> Result<std::sync::MutexGuard<'_, crate::station::StationState>, ApiError> {
    station
        .state
        .lock()
        .map_err(|_| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "station state poisoned"))
}

async fn vehicles(State(s): State<AppState>) -> Result<Json<Value>, ApiError> {
    let st = locked(&s.station)?;
    Ok(Json(json!({
        "vehicles": st.vehicles.iter().map(|(id, vs)| summary(id, vs)).collect::<Vec<_>>()
    })))
}

fn not_found(id: &str) -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, format!("unknown vehicle '{id}'"))
}

async fn vehicle(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let st = locked(&s.station)?;
    let vs = st.vehicles.get(&id).ok_or_else(|| not_found(&id))?;
    let mut v = summary(&id, vs);
    v["crosscheck"] = json!(vs.crosscheck);
    v["alarms"] = json!(vs.alarms);
    v["status"] = vs.status.clone().unwrap_or(Value::Null);
    Ok(Json(v))
}

async fn estimates(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let st = locked(&s.station)?;
    let vs = st.vehicles.get(&id).ok_or_else(|| not_found(&id))?;
    Ok(Json(json!({
        "vehicle": id,
        "onboard": vs.latest_onboard,
        "ground": vs.latest_ground,
    })))
}

async fn alarms(State(s): State<AppState>) -> Result<Json<Value>, ApiError> {
    let st = locked(&s.station)?;
    let all: Vec<_> = st
        .vehicles
        .values()
        .flat_map(|v| v.alarms.iter().cloned())
        .collect();
    Ok(Json(json!({ "alarms": all })))
}

/// Query of the restart endpoint.
#[derive(Debug, Deserialize)]
pub struct RestartQuery {
    /// `onboard`, `ground` or `both` (default `both`).
    pub target: Option<String>,
}

fn authorised(headers: &HeaderMap, token: &str) -> Result<(), ApiError> {
    let given = headers
        .get(axum::http::header::AUTHORIZATION)
        .and_then(|h| h.to_str().ok())
        .and_then(|h| h.strip_prefix("Bearer "));
    match given {
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "missing bearer token (Authorization: Bearer TOKEN)",
        )),
        Some(t) if t == token => Ok(()),
        Some(_) => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "wrong bearer token",
        )),
    }
}

async fn restart(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path((id, name)): Path<(String, String)>,
    Query(q): Query<RestartQuery>,
) -> Result<Json<Value>, ApiError> {
    authorised(&headers, &s.token)?;
    let target = q.target.as_deref().unwrap_or("both");
    if !matches!(target, "onboard" | "ground" | "both") {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("target must be onboard, ground or both, not '{target}'"),
        ));
    }
    if name != "all" && !airdata::estimators::ESTIMATOR_NAMES.contains(&name.as_str()) {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            format!("unknown estimator '{name}'"),
        ));
    }
    if !locked(&s.station)?.vehicles.contains_key(&id) {
        return Err(not_found(&id));
    }
    let mut out = json!({"vehicle": id, "estimator": name, "target": target});
    if target != "ground" {
        let session = s.session.as_ref().ok_or_else(|| {
            ApiError::new(
                StatusCode::GATEWAY_TIMEOUT,
                "no zenoh session to reach the vehicle",
            )
        })?;
        let replies = session
            .get(keys::control_restart(&id, &name))
            .timeout(s.query_timeout)
            .await
            .map_err(|e| {
                ApiError::new(StatusCode::GATEWAY_TIMEOUT, format!("query failed: {e}"))
            })?;
        let reply = replies.recv_async().await.map_err(|_| {
            ApiError::new(
                StatusCode::GATEWAY_TIMEOUT,
                format!("vehicle '{id}' did not answer"),
            )
        })?;
        match reply.result() {
            Ok(sample) => {
                let v: Value =
                    serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| {
                        ApiError::new(StatusCode::GATEWAY_TIMEOUT, format!("bad reply: {e}"))
                    })?;
                out["onboard_epochs"] = v["epochs"].clone();
            }
            Err(e) => {
                let msg = e
                    .payload()
                    .try_to_string()
                    .map(|c| c.into_owned())
                    .unwrap_or_default();
                let status = if msg.contains("unknown estimator") {
                    StatusCode::NOT_FOUND
                } else {
                    StatusCode::GATEWAY_TIMEOUT
                };
                return Err(ApiError::new(status, format!("vehicle '{id}': {msg}")));
            }
        }
    }
    if target != "onboard" {
        let restarted = s
            .station
            .restart_ground(&id, &name)
            .map_err(|e| ApiError::new(StatusCode::NOT_FOUND, e))?;
        out["ground_restarted"] = json!(restarted);
    }
    Ok(Json(out))
}

#[cfg(test)]
mod tests {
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
            station,
            session: None,
            token: "secret".into(),
            query_timeout: Duration::from_millis(200),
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
}

/// Query of the stream endpoint.
#[derive(Debug, Deserialize)]
pub struct StreamQuery {
    /// Period of the events, ms (50 to 10 000, default 500).
    pub interval_ms: Option<u64>,
}

/// A snapshot for the live stream: summaries with the latest onboard air data.
fn snapshot(station: &Station) -> Result<Value, ApiError> {
    let st = locked(station)?;
    let vehicles: Vec<Value> = st
        .vehicles
        .iter()
        .map(|(id, vs)| {
            let mut v = summary(id, vs);
            v["latest"] = vs
                .latest_onboard
                .iter()
                .map(|(name, e)| {
                    (
                        name.clone(),
                        json!({
                            "t_s": e.t_s,
                            "airspeed_mps": e.airspeed_mps.value,
                            "alpha_deg": e.alpha_rad.value.to_degrees(),
                            "alpha_sigma_deg": e.alpha_rad.sigma.to_degrees(),
                            "beta_deg": e.beta_rad.value.to_degrees(),
                            "wind_steady_ned_mps": e.wind_steady_ned_mps.map(|u| u.value),
                            "wind_turb_ned_mps": e.wind_turb_ned_mps.map(|u| u.value),
                            "health": e.health,
                            "epoch": e.epoch,
                        }),
                    )
                })
                .collect::<serde_json::Map<String, Value>>()
                .into();
            v
        })
        .collect();
    Ok(json!({ "vehicles": vehicles }))
}

async fn stream(
    State(s): State<AppState>,
    Query(q): Query<StreamQuery>,
) -> Result<
    axum::response::sse::Sse<
        impl futures::Stream<Item = Result<axum::response::sse::Event, std::convert::Infallible>>,
    >,
    ApiError,
> {
    use axum::response::sse::{Event, KeepAlive, Sse};
    let ms = q.interval_ms.unwrap_or(500);
    if !(50..=10_000).contains(&ms) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("interval_ms must be 50 to 10000, not {ms}"),
        ));
    }
    let period = Duration::from_millis(ms);
    let station = s.station.clone();
    let events = futures::stream::unfold((station, true), move |(station, first)| async move {
        if !first {
            tokio::time::sleep(period).await;
        }
        let data = snapshot(&station).unwrap_or_else(|e| json!({"error": e.message}));
        let event = Event::default().event("vehicles").data(data.to_string());
        Some((Ok(event), (station, false)))
    });
    Ok(Sse::new(events).keep_alive(KeepAlive::default()))
}
