//! The HTTP/JSON API of the ground station (axum). [`app`] builds the router from the
//! state; serving is separate, so tests drive the router with `tower::ServiceExt::oneshot`.
//!
//! | method and path | what |
//! |---|---|
//! | `GET /api/vehicles` | every vehicle seen: alive or lost, counters, active alarms |
//! | `GET /api/vehicles/{id}` | one vehicle with its cross-check and status |
//! | `GET /api/vehicles/{id}/estimates` | latest estimate per estimator, onboard and ground |
//! | `GET /api/vehicles/{id}/history?estimator=N&from_t_s=A&to_t_s=B&max_points=M` | a time window of onboard estimates, with the ground copy's where compared |
//! | `GET /api/alarms` | every alarm of every vehicle |
//! | `GET /api/station` | the station's limits (vehicles, time jumps, history, replays, queue) and what they refused |
//! | `GET /api/openapi.json` | the OpenAPI 3.1 description of this API |
//! | `GET /` | the web dashboard (assets of `web/`, embedded in the binary) |
//! | `GET /api/stream?interval_ms=N` | server-sent events: a `vehicles` event every N ms (default 500) with each vehicle's summary and latest onboard air data |
//! | `POST /api/vehicles/{id}/estimators/{name}/restart?target=onboard\|ground\|both` | restart (bearer token) |
//!
//! Errors are JSON `{"error": message}` with 400 (bad request), 401 (missing or wrong
//! token), 429 (too many wrong tokens from this address, 5 a minute, or from all, 100 a
//! minute; `Retry-After` says when), 404 (unknown vehicle or estimator), 502 (the vehicle's answer could not be read), 504 (the
//! vehicle did not answer).

use crate::station::{Station, StationError};
use crate::throttle::{Throttle, ThrottleLimits};
use axum::extract::{ConnectInfo, Path, Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json, Router};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::net::{IpAddr, SocketAddr};
use std::time::Duration;
use utoipa::{IntoParams, OpenApi, ToSchema};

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
    /// Wrong tokens seen, per address.
    pub throttle: std::sync::Arc<Throttle>,
}

impl AppState {
    /// The state of a station's API: vehicles answer within 3 s, wrong tokens are
    /// throttled with the default limits.
    pub fn new(station: Station, session: Option<zenoh::Session>, token: &str) -> Self {
        Self {
            station,
            session,
            token: token.to_string(),
            query_timeout: Duration::from_secs(3),
            throttle: std::sync::Arc::new(Throttle::new(
                ThrottleLimits::default(),
                std::time::Instant::now(),
            )),
        }
    }

    /// Checks the bearer token of a request from `addr`, throttled.
    fn authorise(&self, headers: &HeaderMap, addr: Option<IpAddr>) -> Result<(), ApiError> {
        let now = std::time::Instant::now();
        if let Err(wait) = self.throttle.check(addr, now) {
            tracing::warn!(?addr, "too many wrong API tokens: refused for {wait:?}");
            return Err(ApiError {
                retry_after_s: Some(wait.as_secs().max(1)),
                ..ApiError::new(
                    StatusCode::TOO_MANY_REQUESTS,
                    format!(
                        "too many wrong tokens: retry in {} s",
                        wait.as_secs().max(1)
                    ),
                )
            });
        }
        let r = authorised(headers, &self.token);
        if r.as_ref().is_err_and(|e| e.message == WRONG_TOKEN) {
            self.throttle.failed(addr, now);
        }
        r
    }
}

/// An API error: status and message, rendered as JSON.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// What went wrong.
    pub message: String,
    /// When to try again (429), s.
    pub retry_after_s: Option<u64>,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            retry_after_s: None,
        }
    }
}

const WRONG_TOKEN: &str = "wrong bearer token";

/// The body of every error.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    /// What went wrong.
    pub error: String,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut r = (self.status, Json(json!({"error": self.message}))).into_response();
        if let Some(s) = self.retry_after_s {
            r.headers_mut()
                .insert(axum::http::header::RETRY_AFTER, s.into());
        }
        r
    }
}

/// The router: the API under `/api`, the dashboard at `/`.
pub fn app(state: AppState) -> Router {
    Router::new()
        .route("/api/vehicles", get(vehicles))
        .route("/api/vehicles/{id}", get(vehicle))
        .route("/api/vehicles/{id}/estimates", get(estimates))
        .route("/api/vehicles/{id}/history", get(history))
        .route("/api/alarms", get(alarms))
        .route("/api/station", get(station))
        .route("/api/openapi.json", get(openapi))
        .merge(crate::web::router())
        .route("/api/stream", get(stream))
        .route(
            "/api/vehicles/{id}/estimators/{name}/restart",
            post(restart),
        )
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such endpoint") })
        .with_state(state)
}

/// What the station knows of a vehicle, in short.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct VehicleSummary {
    /// Vehicle id.
    pub id: String,
    /// Liveliness token present (false: lost).
    pub alive: bool,
    /// Times the vehicle went away.
    pub lost_count: u32,
    /// Which flight of this vehicle id (1 = the first).
    pub flight: u32,
    /// Raw frames received.
    pub frames: u64,
    /// Flight time of the latest raw frame, s.
    pub last_frame_t_s: Option<f64>,
    /// Raw frames lost and not recovered.
    pub missed: u64,
    /// Payloads that failed to decode.
    pub bad_payloads: u64,
    /// Onboard estimates received.
    pub onboard_estimates: u64,
    /// Onboard estimates lost and not recovered.
    pub estimates_missed: u64,
    /// Onboard estimates that could not be cross-checked (the ground copy not on the same
    /// data, its frame lost or older than the copy keeps, or no configuration ever came).
    pub not_comparable: u64,
    /// Whether the ground re-runs the vehicle's estimators (its configuration has arrived;
    /// until then its frames and onboard estimates are held, at most 10 000 and 4200, and
    /// cross-checked once it comes).
    pub ground_copy: bool,
    /// Why cross-checking is suspended, if it is.
    pub suspended: Option<String>,
    /// Alarms now active.
    pub active_alarms: usize,
    /// Alarms dropped to keep the list bounded.
    pub alarms_dropped: u64,
    /// The pitot's health by the onboard recommended estimate's monitor, when it has one.
    #[schema(value_type = Option<Object>)]
    pub pitot: Option<airdata::health::monitor::PitotVerdict>,
    /// Stall angle of attack of the vehicle's aircraft model, deg, when known.
    pub alpha_stall_deg: Option<f64>,
    /// The flight has ended (the vehicle sent its end-of-flight message).
    pub ended: bool,
    /// Raw frames the vehicle says it published in the flight (from its end message).
    pub frames_published: Option<u64>,
    /// Why the latest refused message was refused.
    pub last_refused: Option<String>,
    /// Its recording (none when the station does not record).
    pub recording: Option<crate::station::RecordingState>,
}

/// A copy of the recorder's board (taken before the station's lock, never inside it).
fn recordings(station: &Station) -> BTreeMap<String, crate::station::RecordingState> {
    station
        .recordings
        .lock()
        .map(|b| b.clone())
        .unwrap_or_default()
}

fn summary(
    id: &str,
    vs: &crate::station::VehicleState,
    recordings: &BTreeMap<String, crate::station::RecordingState>,
) -> VehicleSummary {
    VehicleSummary {
        id: id.to_string(),
        alive: vs.alive,
        lost_count: vs.lost_count,
        flight: vs.flight,
        frames: vs.frames,
        last_frame_t_s: vs.last_frame_t_s,
        missed: vs.missed,
        bad_payloads: vs.bad_payloads,
        onboard_estimates: vs.onboard_estimates,
        estimates_missed: vs.estimates_missed,
        not_comparable: vs.not_comparable,
        ground_copy: vs.has_ground_copy(),
        suspended: vs.suspended.clone(),
        active_alarms: vs.alarms.iter().filter(|a| a.active).count(),
        alarms_dropped: vs.alarms_dropped,
        pitot: vs.latest_onboard.get("recommended").and_then(|e| e.pitot),
        alpha_stall_deg: vs.alpha_stall_rad.map(f64::to_degrees),
        ended: vs.end.is_some(),
        frames_published: vs.end.as_ref().map(|e| e.frames_published),
        last_refused: vs.last_refused.clone(),
        recording: recordings.get(id).cloned(),
    }
}

/// Every vehicle.
#[derive(Debug, Serialize, ToSchema)]
pub struct VehicleList {
    /// Alive and lost ones, by id.
    pub vehicles: Vec<VehicleSummary>,
}

fn locked(
    station: &Station,
) -> Result<std::sync::MutexGuard<'_, crate::station::StationState>, ApiError> {
    station
        .state
        .lock()
        .map_err(|_| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "station state poisoned"))
}

#[utoipa::path(get, path = "/api/vehicles", tag = "vehicles",
    responses((status = 200, description = "Every vehicle seen, alive or lost", body = VehicleList)))]
async fn vehicles(State(s): State<AppState>) -> Result<Json<VehicleList>, ApiError> {
    let rec = recordings(&s.station);
    let st = locked(&s.station)?;
    Ok(Json(VehicleList {
        vehicles: st
            .vehicles
            .iter()
            .map(|(id, vs)| summary(id, vs, &rec))
            .collect(),
    }))
}

fn not_found(id: &str) -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, format!("unknown vehicle '{id}'"))
}

#[utoipa::path(get, path = "/api/vehicles/{id}", tag = "vehicles",
    params(("id" = String, Path, description = "Vehicle id")),
    responses(
        (status = 200, description = "The vehicle's summary (fields of VehicleSummary) with `crosscheck` (per estimator and quantity: compared, last_difference, exceeding_since_t_s), `alarms` (Alarm) and the onboard `status` message", body = Object),
        (status = 404, description = "Unknown vehicle", body = ErrorBody)))]
async fn vehicle(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let rec = recordings(&s.station);
    let st = locked(&s.station)?;
    let vs = st.vehicles.get(&id).ok_or_else(|| not_found(&id))?;
    let mut v = json!(summary(&id, vs, &rec));
    v["crosscheck"] = json!(vs.crosscheck);
    v["alarms"] = json!(vs.alarms);
    v["status"] = json!(vs.status);
    v["end"] = json!(vs.end);
    Ok(Json(v))
}

#[utoipa::path(get, path = "/api/vehicles/{id}/estimates", tag = "estimates",
    params(("id" = String, Path, description = "Vehicle id")),
    responses(
        (status = 200, description = "`{vehicle, onboard: {estimator: Estimate}, ground: {estimator: Estimate}}`: the latest estimate of every estimator as computed onboard and by the ground copy (Estimate: t_s, epoch, epoch_start_t_s, wind_steady_ned_mps and wind_turb_ned_mps [{value, sigma}; 3], airspeed_mps, alpha_rad, beta_rad {value, sigma}, alpha_kinematic_rad, coefficients, innovations, health, rejected, conditions, sources: {alpha, beta, airspeed, wind} and pitot: {state, reason, failed_at_s} for `recommended`, else null)", body = Object),
        (status = 404, description = "Unknown vehicle", body = ErrorBody)))]
async fn estimates(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let st = locked(&s.station)?;
    let vs = st.vehicles.get(&id).ok_or_else(|| not_found(&id))?;
    Ok(Json(json!({
        "vehicle": id,
        "onboard": vs.latest_onboard,
        "ground": vs.latest_ground(),
    })))
}

/// The station itself: its limits and what they refused.
#[derive(Debug, Serialize, ToSchema)]
pub struct StationSummary {
    /// Vehicles followed.
    pub vehicles: usize,
    /// The vehicles this station follows (`ground serve --vehicles`; `*`: all): its
    /// partition of a fleet that several stations share.
    pub partition: String,
    /// What outside input may make the station hold or do.
    pub limits: crate::station::StationLimits,
    /// Samples of vehicle ids refused because `limits.max_vehicles` are followed.
    pub refused_vehicles: u64,
    /// The latest vehicle id refused so.
    pub last_refused_vehicle: Option<String>,
    /// Samples dropped on a full queue (`limits.max_queue`).
    pub dropped_events: u64,
    /// Raw frames lost of publishers not mapped to a vehicle.
    pub unattributed_missed: u64,
    /// Restart requests refused (429) after too many wrong tokens from their address or
    /// from everyone.
    pub throttled_token_checks: u64,
    /// Lost vehicles forgotten to make room for new ones (at `limits.max_vehicles`).
    pub forgotten_vehicles: u64,
    /// Payloads that did not decode, of every vehicle id.
    pub malformed_payloads: u64,
    /// The station loop's last complete second: events, busy share, the queue's longest,
    /// the time per kind of work (none before the first second).
    pub load: Option<crate::station::LoadSecond>,
}

#[utoipa::path(get, path = "/api/station", tag = "vehicles",
    responses((status = 200, description = "The station's limits and what they refused", body = StationSummary)))]
async fn station(State(s): State<AppState>) -> Result<Json<StationSummary>, ApiError> {
    let st = locked(&s.station)?;
    Ok(Json(StationSummary {
        vehicles: st.vehicles.len(),
        partition: s.station.vehicles.to_string(),
        limits: s.station.limits,
        refused_vehicles: st.refused_vehicles,
        last_refused_vehicle: st.last_refused_vehicle.clone(),
        dropped_events: st.dropped_events,
        unattributed_missed: st.unattributed_missed,
        throttled_token_checks: s.throttle.refused(),
        forgotten_vehicles: st.forgotten_vehicles,
        malformed_payloads: st.malformed_payloads,
        load: st.load.clone(),
    }))
}

/// Every alarm.
#[derive(Debug, Serialize, ToSchema)]
pub struct AlarmList {
    /// Active and past alarms of every vehicle.
    pub alarms: Vec<crate::station::Alarm>,
}

#[utoipa::path(get, path = "/api/alarms", tag = "cross-check",
    responses((status = 200, description = "Every cross-check alarm of every vehicle", body = AlarmList)))]
async fn alarms(State(s): State<AppState>) -> Result<Json<AlarmList>, ApiError> {
    let st = locked(&s.station)?;
    let all: Vec<_> = st
        .vehicles
        .values()
        .flat_map(|v| v.alarms.iter().cloned())
        .collect();
    Ok(Json(AlarmList { alarms: all }))
}

/// Query of the history endpoint.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct HistoryQuery {
    /// Estimator (default: every estimator).
    pub estimator: Option<String>,
    /// Start of the window, flight time, s (default: the oldest kept).
    pub from_t_s: Option<f64>,
    /// End of the window, flight time, s (default: the newest).
    pub to_t_s: Option<f64>,
    /// At most this many points per estimator, evenly thinned (1 to 100 000, default 2000).
    pub max_points: Option<usize>,
}

/// One estimate of the history, in the dashboard's units (degrees at the user's edge).
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct HistorySample {
    /// Flight time, s.
    pub t_s: f64,
    /// Epoch of the estimator.
    pub epoch: u32,
    /// Angle of attack, deg, and its standard deviation.
    pub alpha_deg: f64,
    /// Standard deviation of the angle of attack, deg.
    pub alpha_sigma_deg: f64,
    /// Sideslip, deg.
    pub beta_deg: f64,
    /// Standard deviation of the sideslip, deg.
    pub beta_sigma_deg: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Standard deviation of the airspeed, m/s.
    pub airspeed_sigma_mps: f64,
    /// Steady wind, NED, m/s.
    pub wind_steady_ned_mps: [f64; 3],
    /// Turbulent wind, NED, m/s.
    pub wind_turb_ned_mps: [f64; 3],
    /// Where each quantity came from (`recommended` only): `{alpha, beta, airspeed, wind}`,
    /// each one of `none`, `kinematic`, `lift_model`, `side_force_model`,
    /// `pitot_calibrated`, `pitot`, `turbulence_filter`, `pitot_gnss_filter`,
    /// `frozen_wind` (the pitot failed).
    #[schema(value_type = Option<Object>)]
    pub sources: Option<airdata::estimators::recommended::Sources>,
    /// The pitot's health by the airspeed monitor (`recommended` only):
    /// `{state: learning|healthy|suspect|failed, reason, failed_at_s}`.
    #[schema(value_type = Option<Object>)]
    pub pitot: Option<airdata::health::monitor::PitotVerdict>,
    /// The ground copy's estimate of the same frame: alpha, beta (deg), airspeed (m/s),
    /// when it was compared.
    pub ground: Option<GroundSample>,
}

/// The ground copy's air data at a compared frame.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct GroundSample {
    /// Angle of attack, deg.
    pub alpha_deg: f64,
    /// Sideslip, deg.
    pub beta_deg: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Total wind, NED, m/s.
    pub wind_ned_mps: [f64; 3],
}

impl From<&crate::station::HistoryPoint> for HistorySample {
    fn from(p: &crate::station::HistoryPoint) -> Self {
        let e = &p.onboard;
        let d = f64::to_degrees;
        Self {
            t_s: e.t_s,
            epoch: e.epoch,
            alpha_deg: d(e.alpha_rad.value),
            alpha_sigma_deg: d(e.alpha_rad.sigma),
            beta_deg: d(e.beta_rad.value),
            beta_sigma_deg: d(e.beta_rad.sigma),
            airspeed_mps: e.airspeed_mps.value,
            airspeed_sigma_mps: e.airspeed_mps.sigma,
            wind_steady_ned_mps: e.wind_steady_ned_mps,
            wind_turb_ned_mps: e.wind_turb_ned_mps,
            sources: e.sources,
            pitot: e.pitot,
            ground: p.ground.map(|g| GroundSample {
                alpha_deg: d(g.alpha_rad),
                beta_deg: d(g.beta_rad),
                airspeed_mps: g.airspeed_mps,
                wind_ned_mps: g.wind_ned_mps,
            }),
        }
    }
}

/// A window of history.
#[derive(Debug, Serialize, ToSchema)]
pub struct History {
    /// Vehicle id.
    pub vehicle: String,
    /// Samples per estimator, oldest first.
    pub estimators: std::collections::BTreeMap<String, Vec<HistorySample>>,
}

#[utoipa::path(get, path = "/api/vehicles/{id}/history", tag = "estimates",
    params(("id" = String, Path, description = "Vehicle id"), HistoryQuery),
    responses(
        (status = 200, description = "Onboard estimates in the window (the station keeps the last 300 s of flight time)", body = History),
        (status = 400, description = "Bad window or max_points", body = ErrorBody),
        (status = 404, description = "Unknown vehicle or estimator", body = ErrorBody)))]
async fn history(
    State(s): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<HistoryQuery>,
) -> Result<Json<History>, ApiError> {
    let from = q.from_t_s.unwrap_or(f64::NEG_INFINITY);
    let to = q.to_t_s.unwrap_or(f64::INFINITY);
    if from.is_nan() || to.is_nan() || from > to {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("from_t_s ({from}) must not be after to_t_s ({to})"),
        ));
    }
    let max_points = q.max_points.unwrap_or(2000);
    if !(1..=100_000).contains(&max_points) {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            format!("max_points must be 1 to 100000, not {max_points}"),
        ));
    }
    if let Some(name) = &q.estimator {
        if !airdata::estimators::ESTIMATOR_NAMES.contains(&name.as_str()) {
            return Err(ApiError::new(
                StatusCode::NOT_FOUND,
                format!("unknown estimator '{name}'"),
            ));
        }
    }
    let st = locked(&s.station)?;
    let vs = st.vehicles.get(&id).ok_or_else(|| not_found(&id))?;
    let estimators = vs
        .history
        .iter()
        .filter(|(name, _)| q.estimator.as_ref().is_none_or(|n| n == *name))
        .map(|(name, points)| {
            let window: Vec<_> = points
                .iter()
                .filter(|p| p.onboard.t_s >= from && p.onboard.t_s <= to)
                .collect();
            let stride = window.len().div_ceil(max_points).max(1);
            let samples = window
                .iter()
                .step_by(stride)
                .map(|p| HistorySample::from(*p))
                .collect();
            (name.clone(), samples)
        })
        .collect();
    Ok(Json(History {
        vehicle: id,
        estimators,
    }))
}

/// The OpenAPI description.
#[derive(Debug, OpenApi)]
#[openapi(
    info(title = "airdata ground station API", description = "Vehicles, onboard and ground estimates, cross-check alarms, history, a live stream and remote estimator restarts. Angles in the history and stream are in degrees; estimates are in SI units and radians."),
    paths(vehicles, vehicle, estimates, history, alarms, station, stream, restart, openapi),
    components(schemas(ErrorBody, VehicleSummary, VehicleList, AlarmList, StationSummary, crate::station::StationLimits, crate::station::LoadSecond, crate::station::WorkLoad, crate::station::Alarm, History, HistorySample, GroundSample)),
    modifiers(&BearerScheme),
)]
pub struct ApiDoc;

struct BearerScheme;

impl utoipa::Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        if let Some(c) = openapi.components.as_mut() {
            c.add_security_scheme(
                "bearer",
                SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
            );
        }
    }
}

#[utoipa::path(get, path = "/api/openapi.json", tag = "meta",
    responses((status = 200, description = "This description", body = Object)))]
async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

/// Query of the restart endpoint.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct RestartQuery {
    /// `onboard`, `ground` or `both` (default `both`).
    pub target: Option<String>,
}

/// Checks the bearer token (the scheme's name in any case, RFC 7235), in constant time.
fn authorised(headers: &HeaderMap, token: &str) -> Result<(), ApiError> {
    use subtle::ConstantTimeEq;
    let given = headers
        .get(axum::http::header::AUTHORIZATION)
        .and_then(|h| h.to_str().ok())
        .and_then(|h| h.split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, t)| t.trim());
    match given {
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "missing bearer token (Authorization: Bearer TOKEN)",
        )),
        Some(t) if !token.is_empty() && bool::from(t.as_bytes().ct_eq(token.as_bytes())) => Ok(()),
        Some(_) => Err(ApiError::new(StatusCode::UNAUTHORIZED, WRONG_TOKEN)),
    }
}

#[utoipa::path(post, path = "/api/vehicles/{id}/estimators/{name}/restart", tag = "control",
    params(("id" = String, Path, description = "Vehicle id"),
           ("name" = String, Path, description = "Estimator name, or `all`"),
           RestartQuery),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "`{vehicle, estimator, target, onboard_epochs: {name: epoch}, ground_restarted: [name]}`: the new onboard epochs (from the vehicle's answer) and the ground copies restarted", body = Object),
        (status = 400, description = "Bad target", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 429, description = "Too many wrong tokens (Retry-After)", body = ErrorBody),
        (status = 404, description = "Unknown vehicle or estimator, or no ground copy yet", body = ErrorBody),
        (status = 502, description = "The vehicle's answer could not be read", body = ErrorBody),
        (status = 504, description = "The vehicle did not answer or its pipeline has stopped", body = ErrorBody)))]
async fn restart(
    State(s): State<AppState>,
    peer: Option<Extension<ConnectInfo<SocketAddr>>>,
    headers: HeaderMap,
    Path((id, name)): Path<(String, String)>,
    Query(q): Query<RestartQuery>,
) -> Result<Json<Value>, ApiError> {
    s.authorise(&headers, peer.map(|Extension(ConnectInfo(a))| a.ip()))?;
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
        let epochs = control::restart_onboard(session, &id, &name, s.query_timeout).await?;
        out["onboard_epochs"] = json!(epochs);
    }
    if target != "onboard" {
        let restarted = s.station.restart_ground(&id, &name).map_err(|e| {
            let status = match e {
                StationError::Poisoned | StationError::Zenoh(_) => {
                    StatusCode::INTERNAL_SERVER_ERROR
                }
                _ => StatusCode::NOT_FOUND,
            };
            ApiError::new(status, e.to_string())
        })?;
        out["ground_restarted"] = json!(restarted);
    }
    Ok(Json(out))
}

/// Query of the stream endpoint.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct StreamQuery {
    /// Period of the events, ms (50 to 10 000, default 500).
    pub interval_ms: Option<u64>,
}

/// A snapshot for the live stream: summaries with the latest onboard air data.
fn snapshot(station: &Station) -> Result<Value, ApiError> {
    let rec = recordings(station);
    let st = locked(station)?;
    let vehicles: Vec<Value> = st
        .vehicles
        .iter()
        .map(|(id, vs)| {
            let mut v = json!(summary(id, vs, &rec));
            let stall = vs.alpha_stall_rad;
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
                            "stall_margin_deg": stall.map(|a| (a - e.alpha_rad.value).to_degrees()),
                            "beta_sigma_deg": e.beta_rad.sigma.to_degrees(),
                            "airspeed_sigma_mps": e.airspeed_mps.sigma,
                            "beta_deg": e.beta_rad.value.to_degrees(),
                            "wind_steady_ned_mps": e.wind_steady_ned_mps.map(|u| u.value),
                            "wind_turb_ned_mps": e.wind_turb_ned_mps.map(|u| u.value),
                            "health": e.health,
                            "epoch": e.epoch,
                            "sources": e.sources,
                            "pitot": e.pitot,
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

#[utoipa::path(get, path = "/api/stream", tag = "vehicles",
    params(StreamQuery),
    responses(
        (status = 200, description = "Server-sent events: a `vehicles` event every interval_ms whose data is `{vehicles: [VehicleSummary fields + latest: {estimator: {t_s, airspeed_mps, airspeed_sigma_mps, alpha_deg, alpha_sigma_deg, stall_margin_deg, beta_deg, beta_sigma_deg, wind_steady_ned_mps, wind_turb_ned_mps, health, epoch, sources, pitot}}]}` (sources, pitot: `recommended` only, see HistorySample)", content_type = "text/event-stream", body = String),
        (status = 400, description = "interval_ms out of range", body = ErrorBody)))]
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

mod control;
#[cfg(test)]
mod tests;
