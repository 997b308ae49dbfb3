//! The station's Zenoh link: one subscription per kind of sample, from the start; samples
//! decoded here become events for the core, whose actions (ask a configuration, acknowledge
//! an end) are carried out here.

use super::{Action, Event, NoObserver, Station, StationError, StationObserver};
use airdata::keys;
use airdata::protocol::{self, EndAck, NodeDescription};
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use zenoh::sample::SampleKind;
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig, RecoveryConfig};

/// The sending end of the station's queue: bounded, a full queue drops the sample and
/// counts it (the core then suspends the cross-checks, see `core::overloaded`).
#[derive(Debug, Clone)]
struct Tx {
    sender: mpsc::Sender<Event>,
    dropped: Arc<std::sync::atomic::AtomicU64>,
}

impl Tx {
    /// From a Zenoh callback: never blocks.
    fn send(&self, ev: Event) {
        if let Err(mpsc::error::TrySendError::Full(_)) = self.sender.try_send(ev) {
            self.dropped
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        // (closed: the station has stopped)
    }

    /// From a task: waits for room.
    async fn send_waiting(&self, ev: Event) {
        // (an error: the station has stopped)
        let _ = self.sender.send(ev).await;
    }
}

/// Runs the station on a session until `shutdown`: discovers vehicles, subscribes, re-runs
/// and cross-checks. The returned [`Station`] handle can be read while it runs; pass one in
/// to share it with an API.
pub async fn run_station(
    session: &zenoh::Session,
    station: Station,
    shutdown: impl Future<Output = ()>,
) -> Result<(), StationError> {
    run_station_with(session, station, &mut NoObserver, shutdown).await
}

/// [`run_station`] with an observer (the recorder) that sees every observation in order.
///
/// The station subscribes once, to every vehicle's keys, when it starts: a vehicle that
/// starts later sends its samples from the first on, and one already flying is recovered
/// from its publishers' caches. (Subscribing per vehicle when its liveliness token appears
/// lost the first frames of a flight, silently, about one run in ten under load: the
/// advanced subscriber delivers a live sample before the late-publisher history query of
/// the same publisher answers, then drops the history as old.)
pub async fn run_station_with(
    session: &zenoh::Session,
    station: Station,
    observer: &mut dyn StationObserver,
    shutdown: impl Future<Output = ()>,
) -> Result<(), StationError> {
    let (sender, mut rx) = mpsc::channel::<Event>(station.limits.max_queue.max(1));
    let tx = Tx {
        sender,
        dropped: station.dropped.clone(),
    };
    let subscriptions = subscribe_all(session, &tx, &station.vehicles).await?;
    let mut routes = RouteKeys::new(station.limits.max_vehicles);
    tokio::pin!(shutdown);
    let mut ticks = tokio::time::interval(Duration::from_secs(1));
    loop {
        let ev = tokio::select! {
            _ = &mut shutdown => break,
            _ = ticks.tick() => {
                observer.tick();
                routes.retain_followed(session, &station).await;
                continue;
            }
            ev = rx.recv() => match ev { Some(ev) => ev, None => break },
        };
        for action in station.handle(ev, observer) {
            match action {
                Action::AskConfig(v) => {
                    routes.declare(session, &v, &station).await;
                    spawn_config_query(session, &v, &tx);
                }
                Action::AckEnd(v, ack) => spawn_end_ack(session, &v, ack),
            }
        }
    }
    drop(subscriptions);
    Ok(())
}

/// The followed vehicles' raw-frame and estimate keys, declared on the station's session.
///
/// A sample whose key has no resource of its own in Zenoh's routing tables is routed by
/// matching its key against every subscription and resource, at every sample (the key
/// matching was the largest cost of a loaded ground in session 16's profile, ahead of the
/// recorder once that was columnar). A declared key gets a resource that caches its route
/// and its subscribers. At most [`super::StationLimits::max_vehicles`] vehicles' keys are
/// declared; those of vehicles no longer followed are undeclared at the next tick.
struct RouteKeys {
    declared: std::collections::HashMap<String, Vec<zenoh::key_expr::KeyExpr<'static>>>,
    max_vehicles: usize,
}

impl RouteKeys {
    fn new(max_vehicles: usize) -> Self {
        Self {
            declared: Default::default(),
            max_vehicles,
        }
    }

    /// Declares a vehicle's high-rate keys (a failure only costs speed: logged). At the
    /// limit, the keys of vehicles no longer followed go first (a vehicle that replaced a
    /// forgotten one within the tick would otherwise go undeclared for its whole flight).
    async fn declare(&mut self, session: &zenoh::Session, vehicle: &str, station: &Station) {
        if self.declared.contains_key(vehicle) {
            return;
        }
        if self.declared.len() >= self.max_vehicles {
            self.retain_followed(session, station).await;
            if self.declared.len() >= self.max_vehicles {
                tracing::debug!(vehicle, "key expressions not declared: at the limit");
                return;
            }
        }
        let mut declared = Vec::new();
        for key in keys::data_keys(vehicle, airdata::estimators::ESTIMATOR_NAMES) {
            match session.declare_keyexpr(key).await {
                Ok(k) => declared.push(k),
                Err(e) => tracing::debug!(vehicle, "declaring a key expression: {e}"),
            }
        }
        self.declared.insert(vehicle.to_string(), declared);
    }

    /// Undeclares the keys of vehicles the station no longer follows.
    async fn retain_followed(&mut self, session: &zenoh::Session, station: &Station) {
        let gone: Vec<String> = match station.state.lock() {
            Ok(s) => self
                .declared
                .keys()
                .filter(|v| !s.vehicles.contains_key(*v))
                .cloned()
                .collect(),
            Err(_) => return,
        };
        for v in gone {
            for k in self.declared.remove(&v).unwrap_or_default() {
                if let Err(e) = session.undeclare(k).await {
                    tracing::debug!(vehicle = %v, "undeclaring a key expression: {e}");
                }
            }
        }
    }
}

/// The vehicle a sample's key names, when it is one of ours.
fn vehicle_of(key: &str) -> Option<String> {
    match keys::parse(key) {
        Ok(
            keys::Key::Sensors(v)
            | keys::Key::Estimate(v, _)
            | keys::Key::Status(v)
            | keys::Key::End(v),
        ) => Some(v.to_string()),
        _ => None,
    }
}

/// At most this many raw-frame publishers are mapped to their vehicle (for naming the
/// vehicle of a reported miss); beyond it, misses are counted as of an unknown vehicle.
pub(super) const MAX_SOURCES: usize = 4096;

/// Subscribes to every vehicle's liveliness, raw frames (with recovery and miss
/// detection), estimates and status; each sample becomes an [`Event`] on `tx`.
async fn subscribe_all(
    session: &zenoh::Session,
    tx: &Tx,
    vehicles: &keys::VehiclePattern,
) -> Result<Vec<Box<dyn std::any::Any + Send>>, StationError> {
    let ze = |e: zenoh::Error| StationError::Zenoh(e.to_string());
    let t = tx.clone();
    let alive = session
        .liveliness()
        .declare_subscriber(vehicles.alive())
        .history(true)
        .callback(move |s| {
            if let Ok(keys::Key::Alive(v)) = keys::parse(s.key_expr().as_str()) {
                t.send(Event::Alive(v.to_string(), s.kind() == SampleKind::Put));
            }
        })
        .await
        .map_err(ze)?;
    // raw-frame publisher -> vehicle, so that a miss (which names only its publisher) is
    // charged to the right vehicle
    let sources: Arc<Mutex<std::collections::HashMap<zenoh::session::EntityGlobalId, String>>> =
        Arc::default();
    let (t, src) = (tx.clone(), sources.clone());
    let frames = session
        .declare_subscriber(vehicles.sensors())
        .history(HistoryConfig::default().detect_late_publishers())
        .recovery(RecoveryConfig::default().heartbeat())
        .subscriber_detection()
        .callback(move |s| {
            let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                return;
            };
            if let (Some(info), Ok(mut map)) = (s.source_info(), src.lock()) {
                if map.len() < MAX_SOURCES || map.contains_key(info.source_id()) {
                    map.entry(*info.source_id()).or_insert_with(|| v.clone());
                }
            }
            t.send(Event::frame(v, &s.payload().to_bytes()));
        })
        .await
        .map_err(ze)?;
    let t = tx.clone();
    let misses = frames
        .sample_miss_listener()
        .callback(move |m| {
            let v = sources
                .lock()
                .ok()
                .and_then(|map| map.get(&m.source()).cloned());
            t.send(Event::Miss(v.unwrap_or_default(), m.nb()));
        })
        .await
        .map_err(ze)?;
    let t = tx.clone();
    let estimates = session
        .declare_subscriber(vehicles.estimates())
        .history(HistoryConfig::default().detect_late_publishers())
        .recovery(RecoveryConfig::default().heartbeat())
        .callback(move |s| {
            if let Some(v) = vehicle_of(s.key_expr().as_str()) {
                t.send(Event::estimate(v, &s.payload().to_bytes()));
            }
        })
        .await
        .map_err(ze)?;
    let status = subscribe_plain(session, vehicles.status(), tx, Event::status).await?;
    let end = subscribe_plain(session, vehicles.end(), tx, Event::end).await?;
    Ok(vec![
        Box::new(alive),
        Box::new(frames),
        Box::new(misses),
        Box::new(estimates),
        Box::new(status),
        Box::new(end),
    ])
}

/// A plain subscriber on `key` whose samples become `event(vehicle, payload)` on `tx`.
async fn subscribe_plain(
    session: &zenoh::Session,
    key: String,
    tx: &Tx,
    event: fn(String, &[u8]) -> Event,
) -> Result<zenoh::pubsub::Subscriber<()>, StationError> {
    let t = tx.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            if let Some(v) = vehicle_of(s.key_expr().as_str()) {
                t.send(event(v, &s.payload().to_bytes()));
            }
        })
        .await
        .map_err(|e| StationError::Zenoh(e.to_string()))
}

/// Tells a vehicle that the station holds its whole flight.
fn spawn_end_ack(session: &zenoh::Session, vehicle: &str, ack: EndAck) {
    let (key, sc, v) = (
        keys::control_ack(vehicle),
        session.clone(),
        vehicle.to_string(),
    );
    tokio::spawn(async move {
        let sent = sc
            .get(key)
            .payload(protocol::encode(&ack))
            .timeout(Duration::from_secs(3))
            .await;
        match sent {
            Ok(replies) => {
                if let Ok(r) = replies.recv_async().await {
                    if let Err(e) = r.result() {
                        let why = e.payload().try_to_string().unwrap_or_default().into_owned();
                        tracing::warn!(vehicle = %v, "end of flight acknowledgement refused: {why}");
                    }
                }
            }
            Err(e) => tracing::warn!(vehicle = %v, "end of flight acknowledgement not sent: {e}"),
        }
    });
}

/// Asks a vehicle for its configuration; the answer (or its absence after 3 s) comes back
/// as an [`Event::Config`].
fn spawn_config_query(session: &zenoh::Session, vehicle: &str, tx: &Tx) {
    let (tc, vc, sc) = (tx.clone(), vehicle.to_string(), session.clone());
    tokio::spawn(async move {
        let cfg = match sc
            .get(keys::control_config(&vc))
            .timeout(Duration::from_secs(3))
            .await
        {
            Ok(replies) => match replies.recv_async().await {
                Ok(r) => match r.result() {
                    Ok(s) => match protocol::decode::<NodeDescription>(&s.payload().to_bytes()) {
                        // the ground copy runs on exactly the model the vehicle flies
                        Ok(d) => Some((d.flight, d.aircraft, d.has_controls)),
                        Err(e) => {
                            tracing::warn!(vehicle = %vc, "configuration refused: {e}");
                            None
                        }
                    },
                    Err(_) => None,
                },
                Err(_) => None,
            },
            Err(_) => None,
        };
        tc.send_waiting(Event::Config(vc, Box::new(cfg))).await;
    });
}
