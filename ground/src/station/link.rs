//! The station's Zenoh link: one subscription per kind of sample, from the start; samples
//! decoded here become events for the core, whose actions (ask a configuration, acknowledge
//! an end) are carried out here.

use super::ask::{spawn_config_query, spawn_end_ack};
use super::load::{LoadMeter, Work};
use super::reseq::{Released, Resequencer, Step};
use super::{Action, Event, NoObserver, Station, StationError, StationObserver};
use airdata::keys;
use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use zenoh::sample::SampleKind;
use zenoh::session::EntityGlobalId;
use zenoh_ext::{AdvancedSubscriber, AdvancedSubscriberBuilderExt, RecoveryConfig};

/// The sending end of the station's queue: bounded, a full queue drops the sample and
/// counts it (the core then suspends the cross-checks, see `core::overloaded`).
#[derive(Debug, Clone)]
pub(super) struct Tx {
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
    pub(super) async fn send_waiting(&self, ev: Event) {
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
/// the same publisher answers, then drops the history as old. The same can happen to a
/// vehicle that starts while the station subscribes, or before its session has learnt of
/// the station: those first samples are recovered by `station::reseq`.)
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
    let (routes, routes_rx) = mpsc::channel::<RouteCmd>(ROUTE_QUEUE);
    let route_keys = RouteKeys::new(station.limits.max_vehicles);
    let keeper = tokio::spawn(route_keys.keep(session.clone(), station.clone(), routes_rx));
    tokio::pin!(shutdown);
    // (the first second a whole one; after a held loop, the next second a whole one too,
    // not a burst of short ones that would hide the long second at once)
    let second = Duration::from_secs(1);
    let mut ticks = tokio::time::interval_at(tokio::time::Instant::now() + second, second);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut meter = LoadMeter::new(std::time::Instant::now());
    loop {
        let ev = tokio::select! {
            _ = &mut shutdown => break,
            _ = ticks.tick() => {
                station.publish_load(meter.second(std::time::Instant::now()));
                let t0 = std::time::Instant::now();
                observer.tick();
                meter.held(Work::Tick, t0.elapsed());
                // (full: the keeper is behind, and catches up at a later tick)
                let _ = routes.try_send(RouteCmd::Retain);
                continue;
            }
            ev = rx.recv() => match ev { Some(ev) => ev, None => break },
        };
        meter.taken(rx.len());
        // (`handle` times the event and the observer on the meter, which logs slow steps)
        let actions = station.handle_metered(ev, observer, &mut meter);
        let t_actions = std::time::Instant::now();
        let any = !actions.is_empty();
        for action in actions {
            match action {
                Action::AskConfig(v) => {
                    spawn_config_query(session, &v, &tx);
                    if routes.try_send(RouteCmd::Declare(v)).is_err() {
                        tracing::debug!("a vehicle's keys not declared: the keeper is behind");
                    }
                }
                Action::AckEnd(v, ack) => spawn_end_ack(session, &v, ack),
            }
        }
        if any {
            meter.held(Work::Actions, t_actions.elapsed());
        }
    }
    drop(subscriptions);
    drop(routes);
    if keeper.await.is_err() {
        tracing::error!("the route keys' task panicked");
    }
    Ok(())
}

/// Key declarations asked of the [`RouteKeys`] keeper, at most.
const ROUTE_QUEUE: usize = 1024;

/// What the station loop asks of the [`RouteKeys`] keeper.
#[derive(Debug)]
enum RouteCmd {
    /// Declare a vehicle's keys.
    Declare(String),
    /// Undeclare those of vehicles no longer followed.
    Retain,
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

    /// Carries out the loop's requests until it stops: on a task of its own, so that the
    /// loop does not wait on Zenoh's declarations (eight per vehicle: about 0.5 ms of the
    /// loop per vehicle, 100 ms when a fleet of 200 starts at once, session 23).
    async fn keep(
        mut self,
        session: zenoh::Session,
        station: Station,
        mut requests: mpsc::Receiver<RouteCmd>,
    ) {
        while let Some(cmd) = requests.recv().await {
            match cmd {
                RouteCmd::Declare(v) => self.declare(&session, &v, &station).await,
                RouteCmd::Retain => self.retain_followed(&session, &station).await,
            }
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

/// At most this many publishers of each kind are remembered, each with its vehicle (to
/// name the vehicle of a reported miss, and to recover a publisher's first samples once);
/// beyond it, the one silent longest is forgotten.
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
    let rt = tokio::runtime::Handle::current();
    let (frames, frame_seq) =
        subscribe_sequenced(session, vehicles.sensors(), Stream::Frames, tx, rt.clone()).await?;
    let misses = miss_listener(&frames, Stream::Frames, &frame_seq, tx).await?;
    let (estimates, estimate_seq) =
        subscribe_sequenced(session, vehicles.estimates(), Stream::Estimates, tx, rt).await?;
    let estimate_misses = miss_listener(&estimates, Stream::Estimates, &estimate_seq, tx).await?;
    let status = subscribe_plain(session, vehicles.status(), tx, Event::status).await?;
    let end = subscribe_plain(session, vehicles.end(), tx, Event::end).await?;
    Ok(vec![
        Box::new(alive),
        Box::new(frames),
        Box::new(misses),
        Box::new(estimates),
        Box::new(estimate_misses),
        Box::new(status),
        Box::new(end),
    ])
}

/// The high-rate streams, each from advanced publishers (numbered samples, caches).
#[derive(Debug, Clone, Copy)]
enum Stream {
    Frames,
    Estimates,
}

impl Stream {
    fn event(self, vehicle: String, payload: &[u8]) -> Event {
        match self {
            Stream::Frames => Event::frame(vehicle, payload),
            Stream::Estimates => Event::estimate(vehicle, payload),
        }
    }

    fn miss(self, vehicle: String, n: u32) -> Event {
        match self {
            Stream::Frames => Event::Miss(vehicle, n),
            Stream::Estimates => Event::EstimateMiss(vehicle, n),
        }
    }
}

type Sequenced = Arc<Mutex<Resequencer<EntityGlobalId, Event>>>;

/// Subscribes to a stream's advanced publishers, with the recovery of lost samples; a
/// publisher's first samples that came before the subscription reached it (a vehicle that
/// flies when the station starts, or one whose session has not yet learnt of the station)
/// are recovered from its cache ([`super::reseq`]).
///
/// (Without the advanced subscriber's history: zenoh-ext 1.10 holds the samples of every
/// publisher it has not delivered from yet while any of its late-publisher history queries
/// is pending, and a fleet that starts together keeps one pending for a while. Measured at
/// 200 vehicles, session 24: p99 24-74 ms with the history, 23-59 ms without; behind a
/// router, every vehicle's configuration answered (400 of 400 over two grounds, 37 to 100
/// with the history's queries). The resequencer asks exactly the samples missing, per
/// publisher, and counts those its cache no longer holds, which the history did not.)
async fn subscribe_sequenced(
    session: &zenoh::Session,
    key: String,
    stream: Stream,
    tx: &Tx,
    rt: tokio::runtime::Handle,
) -> Result<(AdvancedSubscriber<()>, Sequenced), StationError> {
    let seq: Sequenced = Arc::new(Mutex::new(Resequencer::new(MAX_SOURCES)));
    let (t, sq, sc) = (tx.clone(), seq.clone(), session.clone());
    let sub = session
        .declare_subscriber(key)
        .recovery(RecoveryConfig::default().heartbeat())
        .subscriber_detection()
        .callback(move |s| {
            let Some(v) = vehicle_of(s.key_expr().as_str()) else {
                return;
            };
            let ev = stream.event(v.clone(), &s.payload().to_bytes());
            let Some(info) = s.source_info() else {
                return t.send(ev);
            };
            let (source, sn) = (*info.source_id(), info.source_sn());
            // (sent under the lock: a recovery's release cannot pass them, nor they it)
            let mut seq = lock(&sq);
            match seq.sample(source, sn, &v, ev) {
                Step::Deliver(ev) => t.send(ev),
                Step::Held => {}
                Step::Release(r) => release(&t, stream, r),
                Step::Recover {
                    id,
                    from_sn,
                    before_sn,
                } => {
                    drop(seq);
                    let key = s.key_expr().clone().into_owned();
                    let first = Recovery {
                        key,
                        source,
                        id,
                        from_sn,
                        before_sn,
                        stream,
                    };
                    rt.spawn(recover(sc.clone(), first, sq.clone(), t.clone()));
                }
            }
        })
        .await
        .map_err(|e| StationError::Zenoh(e.to_string()))?;
    Ok((sub, seq))
}

/// The resequencer's lock (its bookkeeping stays whole if a holder panicked).
fn lock(seq: &Sequenced) -> std::sync::MutexGuard<'_, Resequencer<EntityGlobalId, Event>> {
    seq.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Counts a stream's samples reported lost by its subscriber, charged to their vehicle.
async fn miss_listener(
    sub: &AdvancedSubscriber<()>,
    stream: Stream,
    seq: &Sequenced,
    tx: &Tx,
) -> Result<zenoh_ext::SampleMissListener<()>, StationError> {
    let (t, sq) = (tx.clone(), seq.clone());
    sub.sample_miss_listener()
        .callback(move |m| {
            let mut seq = lock(&sq);
            let v = seq.vehicle(&m.source()).unwrap_or_default().to_string();
            // (held in its place among the samples of a publisher being recovered)
            if let Some(ev) = seq.miss(&m.source(), stream.miss(v, m.nb())) {
                t.send(ev);
            }
        })
        .await
        .map_err(|e| StationError::Zenoh(e.to_string()))
}

/// A publisher's first samples to ask its cache for.
struct Recovery {
    /// The key of its samples.
    key: zenoh::key_expr::KeyExpr<'static>,
    source: EntityGlobalId,
    id: u64,
    from_sn: u32,
    before_sn: u32,
    stream: Stream,
}

/// Asks the publisher's cache for its samples `from_sn..before_sn` (as the advanced
/// subscriber asks it for lost samples: only that publisher's cache), then lets
/// everything held go on, in order, with the samples not recovered counted missed.
async fn recover(session: zenoh::Session, r: Recovery, seq: Sequenced, tx: Tx) {
    let selector = format!(
        "{}/@adv/*/{}/{}/**?_sn={}..{}",
        r.key,
        r.source.zid().into_keyexpr(),
        r.source.eid(),
        r.from_sn,
        r.before_sn - 1
    );
    tracing::debug!(%selector, "recovering a publisher's first samples");
    let vehicle = vehicle_of(r.key.as_str()).unwrap_or_default();
    let replies = session
        .get(selector)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .accept_replies(zenoh::query::ReplyKeyExpr::Any)
        .target(zenoh::query::QueryTarget::All)
        .timeout(Duration::from_secs(3))
        .await;
    match replies {
        Ok(replies) => {
            while let Ok(reply) = replies.recv_async().await {
                let Ok(s) = reply.result() else { continue };
                // (only the publisher's own samples, under their own key)
                let Some(info) = s.source_info().filter(|i| *i.source_id() == r.source) else {
                    continue;
                };
                if s.key_expr() != &r.key {
                    continue;
                }
                let ev = r.stream.event(vehicle.clone(), &s.payload().to_bytes());
                lock(&seq).recovered(&r.source, r.id, info.source_sn(), ev);
            }
        }
        Err(e) => tracing::warn!(key = %r.key, "first samples not asked for: {e}"),
    }
    // (sent under the lock, so that the publisher's next samples come after them)
    let mut seq = lock(&seq);
    if let Some(out) = seq.finish(&r.source, r.id) {
        if out.missed > 0 {
            tracing::debug!(key = %r.key, missed = out.missed, "first samples not recovered");
        }
        release(&tx, r.stream, out);
    }
}

/// From a callback: what a recovery held goes on (never blocks).
fn release(tx: &Tx, stream: Stream, out: Released<Event>) {
    if out.missed > 0 {
        tx.send(stream.miss(out.vehicle, out.missed));
    }
    for ev in out.items {
        tx.send(ev);
    }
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

#[cfg(test)]
mod tests {
    use super::super::tests::frame;
    use super::*;
    use crate::test_support::lone_session;
    use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

    /// The station's queue, and its receiving end.
    fn queue() -> (Tx, mpsc::Receiver<Event>) {
        let (sender, rx) = mpsc::channel(64);
        let dropped = Arc::default();
        (Tx { sender, dropped }, rx)
    }

    /// Publishes frames 0..n (times 0.1 s apart) on an advanced publisher caching `cache`
    /// of them; the station's resequencer then meets the publisher at its sample `first`
    /// and recovers what came before. Returns the events the station gets, in order.
    async fn meet_late(n: u32, cache: usize, first: u32) -> Vec<Event> {
        let session = lone_session().await;
        let key = "airdata/uav-r/sensors";
        let publisher = session
            .declare_publisher(key)
            .cache(CacheConfig::default().max_samples(cache))
            .sample_miss_detection(MissDetectionConfig::default())
            .await
            .unwrap();
        for k in 0..n {
            publisher.put(frame(f64::from(k) * 0.1)).await.unwrap();
        }
        let (tx, mut rx) = queue();
        let seq: Sequenced = Arc::new(Mutex::new(Resequencer::new(8)));
        let live = Event::frame("uav-r".into(), &frame(f64::from(first) * 0.1));
        let source = publisher.id();
        let step = lock(&seq).sample(source, first, "uav-r", live);
        let Step::Recover {
            id,
            from_sn,
            before_sn,
        } = step
        else {
            panic!("{step:?}");
        };
        assert_eq!((from_sn, before_sn), (0, first));
        let key = zenoh::key_expr::KeyExpr::try_from(key)
            .unwrap()
            .into_owned();
        let r = Recovery {
            key,
            source,
            id,
            from_sn,
            before_sn,
            stream: Stream::Frames,
        };
        recover(session.clone(), r, seq.clone(), tx).await;
        let mut out = Vec::new();
        while let Ok(ev) = rx.try_recv() {
            out.push(ev);
        }
        session.close().await.unwrap();
        out
    }

    fn times(events: &[Event]) -> Vec<f64> {
        events
            .iter()
            .filter_map(|e| match e {
                Event::Frame(_, Ok(f)) => Some((f.t_s * 10.0).round()),
                _ => None,
            })
            .collect()
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_publisher_met_late_has_its_first_samples_recovered_in_order() {
        let out = meet_late(12, 100, 9).await;
        let expected: Vec<f64> = (0..10).map(f64::from).collect();
        assert_eq!(times(&out), expected, "{out:?}");
        assert!(!out.iter().any(|e| matches!(e, Event::Miss(..))), "{out:?}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn first_samples_gone_from_the_cache_are_counted_missed() {
        // the cache holds the last 4 of 12 (8..11): of 0..8, only 8 is there
        let out = meet_late(12, 4, 9).await;
        assert!(
            matches!(&out[0], Event::Miss(v, 8) if v == "uav-r"),
            "{out:?}"
        );
        assert_eq!(times(&out[1..]), vec![8.0, 9.0], "{out:?}");
    }

    /// The station's next event within 5 s, onto `out`; false when none came.
    async fn next(rx: &mut mpsc::Receiver<Event>, out: &mut Vec<Event>) -> bool {
        match tokio::time::timeout(Duration::from_secs(5), rx.recv()).await {
            Ok(Some(ev)) => {
                out.push(ev);
                true
            }
            _ => false,
        }
    }

    /// Through the subscriber itself: a publisher's first samples are gone (its cache
    /// holds its last 3) when the station subscribes; its first sample to come is live, 10,
    /// so the station asks for 0 to 9 and gets what the cache holds by then (7, 8 and 9, or
    /// 8 and 9 if 10 is in it already), counts the others missed, and everything goes on in
    /// order, the next live sample after.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_subscriber_counts_first_samples_it_cannot_recover_and_keeps_the_order() {
        let session = lone_session().await;
        let publisher = session
            .declare_publisher("airdata/uav-s/sensors")
            .cache(CacheConfig::default().max_samples(3))
            .sample_miss_detection(MissDetectionConfig::default())
            .publisher_detection()
            .await
            .unwrap();
        for k in 0..10 {
            publisher.put(frame(f64::from(k) * 0.1)).await.unwrap();
        }
        let (tx, mut rx) = queue();
        let rt = tokio::runtime::Handle::current();
        let key = "airdata/*/sensors".to_string();
        let (sub, _seq) = subscribe_sequenced(&session, key, Stream::Frames, &tx, rt)
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut out = Vec::new();
        publisher.put(frame(1.0)).await.unwrap();
        while times(&out).last() != Some(&10.0) && next(&mut rx, &mut out).await {}
        publisher.put(frame(1.1)).await.unwrap();
        next(&mut rx, &mut out).await;
        let missed = match &out[0] {
            Event::Miss(v, n) if v == "uav-s" && (7..=8).contains(n) => *n,
            _ => panic!("{out:?}"),
        };
        let expected: Vec<f64> = (missed..12).map(f64::from).collect();
        assert_eq!(times(&out[1..]), expected, "{out:?}");
        drop(sub);
        session.close().await.unwrap();
    }
}
