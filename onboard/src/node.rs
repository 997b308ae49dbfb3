//! `onboard run`: the live pipeline. Reads frames from a source at their own timing, runs
//! the estimators and publishes raw frames, estimates and status over Zenoh, with a
//! liveliness token and a control queryable.
//!
//! Everything the node needs comes in as parameters ([`run_node`]: session, source,
//! configuration, shutdown signal), so tests drive it in-process.
//!
//! Raw frames go out at `1 / raw_decimation` of the IMU rate. GNSS and pitot samples of a
//! skipped frame ride on the next published frame, so none is lost. The estimators run on
//! exactly the published frames after the wire's f32 quantisation: a ground station that
//! decodes them and re-runs the estimators gets the same numbers bit for bit.

pub use crate::pipeline::NodeReport;
use crate::pipeline::{self, DoneRestarts, Output, Pipeline, Request, SeenAcks};
pub use crate::zconfig::zenoh_config;
use airdata::estimators::{build_for, AircraftInfo, Channels, Estimator, SensorFrame};
use airdata::flightlog::{AnyLog, LogError, Metadata, ReaderOptions};
use airdata::keys;
use airdata::protocol::{
    self, ControlError, ControlErrorReply, FlightId, NodeDescription, ProtocolError,
    PROTOCOL_VERSION,
};
pub use airdata::protocol::{EstimatorStatus, InputCounters, NodeConfig, RestartReply, Status};
use airdata::sim::{Scenario, SimOptions, Simulation};
use airdata::wire;
use std::collections::BTreeMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};
use zenoh::bytes::Encoding;
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

/// Why the node stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The source could not be opened or failed while reading.
    #[error("source: {0}")]
    Source(String),
    /// Zenoh refused a declaration or a put.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// Bad configuration.
    #[error("configuration: {0}")]
    Config(String),
}

fn z(e: impl std::fmt::Display) -> NodeError {
    NodeError::Zenoh(e.to_string())
}

/// Where frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    /// A simulated flight: scenario name or file, with overrides.
    Sim {
        /// Scenario name or path.
        scenario: String,
        /// Seed, duration, effects, aircraft overrides.
        options: SimOptions,
    },
    /// A flight log replayed.
    Replay(PathBuf),
    /// A live autopilot over MAVLink.
    Mavlink(crate::mavlink::Link),
}

/// A source that is neither `sim:`, `replay:` nor a valid `mavlink:`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "source '{0}' must be sim:SCENARIO, replay:LOG or mavlink:udpin:HOST:PORT, \
     mavlink:tcp:HOST:PORT, mavlink:serial:DEVICE:BAUD"
)]
pub struct BadSourceSpec(pub String);

impl std::str::FromStr for SourceSpec {
    type Err = BadSourceSpec;

    fn from_str(s: &str) -> Result<Self, BadSourceSpec> {
        if let Some(sc) = s.strip_prefix("sim:") {
            Ok(Self::Sim {
                scenario: sc.to_string(),
                options: SimOptions::default(),
            })
        } else if let Some(p) = s.strip_prefix("replay:") {
            Ok(Self::Replay(PathBuf::from(p)))
        } else if let Some(l) = s.strip_prefix("mavlink:") {
            l.parse()
                .map(Self::Mavlink)
                .map_err(|_| BadSourceSpec(s.to_string()))
        } else {
            Err(BadSourceSpec(s.to_string()))
        }
    }
}

/// Frames in time order; an `Err` ends the stream (a read error of a replayed log).
pub type Frames = Box<dyn Iterator<Item = Result<SensorFrame, LogError>> + Send>;

/// A stream of frames with what is known about the aircraft.
pub struct Source {
    /// Aircraft knowledge for the estimators.
    pub info: AircraftInfo,
    /// The channels the frames carry (a live link: those it is asked for; `controls`:
    /// whether frames carry control inputs).
    pub channels: Channels,
    /// The frames; an `Err` ends the stream (a read error of a replayed log).
    pub frames: Frames,
    /// A live source's frames instead (they come at their own pace: no timing applied).
    pub live: Option<crate::mavlink::link::LiveFeed>,
}

impl std::fmt::Debug for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Source")
            .field("channels", &self.channels)
            .finish()
    }
}

fn info_from(meta: &Metadata) -> AircraftInfo {
    match meta
        .aircraft
        .as_deref()
        .and_then(airdata::aircraft::Aircraft::builtin)
    {
        Some(ac) => AircraftInfo::from_aircraft(&ac),
        None => AircraftInfo::from_metadata(meta),
    }
}

impl Source {
    /// Opens a source.
    pub fn open(spec: &SourceSpec) -> Result<Self, NodeError> {
        Self::open_with(spec, &ReaderOptions::default())
    }

    /// Opens a source; a replayed log is read with `options`.
    pub fn open_with(spec: &SourceSpec, options: &ReaderOptions) -> Result<Self, NodeError> {
        match spec {
            SourceSpec::Sim { scenario, options } => {
                let sc = Scenario::load(scenario).map_err(|e| NodeError::Source(e.to_string()))?;
                let sim =
                    Simulation::new(&sc, options).map_err(|e| NodeError::Source(e.to_string()))?;
                let info = AircraftInfo::from_aircraft(sim.aircraft());
                Ok(Self {
                    info,
                    channels: Channels {
                        gnss: true,
                        pitot: true,
                        controls: true,
                    },
                    frames: Box::new(sim.map(|row| Ok(SensorFrame::from(&row)))),
                    live: None,
                })
            }
            SourceSpec::Replay(path) => {
                let reader = AnyLog::open(path, options.clone())
                    .map_err(|e| NodeError::Source(e.to_string()))?;
                for w in reader.warnings() {
                    tracing::warn!("{w}");
                }
                let info = info_from(reader.metadata());
                let channels = Channels::of_log(|c| reader.has_column(c));
                Ok(Self {
                    info,
                    channels,
                    frames: Box::new(reader.map(|r| r.map(|row| SensorFrame::from(&row)))),
                    live: None,
                })
            }
            SourceSpec::Mavlink(link) => {
                let feed = crate::mavlink::open(link, options.surface_throws)
                    .map_err(|e| NodeError::Source(e.to_string()))?;
                Ok(Self {
                    info: AircraftInfo::from_metadata(&Metadata::default()),
                    channels: Channels {
                        gnss: true,
                        pitot: true,
                        controls: options.surface_throws.is_some(),
                    },
                    frames: Box::new(std::iter::empty()),
                    live: Some(feed),
                })
            }
        }
    }
}

/// Checks a node configuration before the node starts.
fn validate(config: &NodeConfig) -> Result<(), NodeError> {
    keys::check_vehicle(&config.vehicle).map_err(|e| NodeError::Config(e.to_string()))?;
    let bad = |m: &str| Err(NodeError::Config(m.to_string()));
    if config.speed.is_nan() || config.speed <= 0.0 {
        return bad("speed must be > 0");
    }
    if !(config.end_wait_s.is_finite() && config.end_wait_s >= 0.0 && config.end_wait_s <= 3600.0) {
        return bad("the end-of-flight wait must be 0 to 3600 s");
    }
    if !(config.heartbeat_s.is_finite() && config.heartbeat_s > 0.0 && config.heartbeat_s <= 60.0) {
        return bad("the heartbeat must be > 0 and at most 60 s");
    }
    if config.raw_decimation == 0 {
        return bad("raw decimation must be >= 1");
    }
    if !(config.estimate_rate_hz.is_finite() && config.status_rate_hz.is_finite())
        || config.estimate_rate_hz <= 0.0
        || config.status_rate_hz <= 0.0
    {
        return bad("estimate and status rates must be > 0");
    }
    Ok(())
}

/// Decodes a status message.
pub fn decode_status(bytes: &[u8]) -> Result<Status, ProtocolError> {
    protocol::decode(bytes)
}

/// A command from the control queryable to the pipeline.
#[derive(Debug)]
enum Command {
    Restart {
        target: String,
        reply: oneshot::Sender<Result<BTreeMap<String, u32>, ControlError>>,
    },
}

/// Runs the node with every applicable estimator until the source ends or `shutdown`
/// completes.
pub async fn run_node(
    session: &zenoh::Session,
    source: Source,
    config: NodeConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeReport, NodeError> {
    let (ests, skipped) = build_for(&source.info, source.channels);
    run_node_with(session, source, ests, skipped, config, shutdown).await
}

/// The node's publishers.
struct Publishers {
    raw: AdvancedPublisher<'static>,
    estimates: Vec<AdvancedPublisher<'static>>,
    status: zenoh::pubsub::Publisher<'static>,
    end: zenoh::pubsub::Publisher<'static>,
    /// The raw frames' and estimates' key expressions, declared to the network: samples
    /// carry a numeric id instead of the key, and a receiver (a ground, a router) routes
    /// them by a cached route instead of matching the key against every subscription
    /// (session 16's profile: key matching was 15 % of a loaded ground's CPU).
    declared: Vec<zenoh::key_expr::KeyExpr<'static>>,
    session: zenoh::Session,
}

impl Publishers {
    /// Declares them: raw frames and estimates with a cache for late joiners and miss
    /// detection; status and end of flight plain.
    async fn declare(
        session: &zenoh::Session,
        config: &NodeConfig,
        names: &[&str],
    ) -> Result<Self, NodeError> {
        let v = &config.vehicle;
        let mut declared = Vec::new();
        for key in keys::data_keys(v, names.iter().copied()) {
            declared.push(session.declare_keyexpr(key).await.map_err(z)?);
        }
        let advanced = |key: zenoh::key_expr::KeyExpr<'static>, encoding: &'static str| {
            session
                .declare_publisher(key)
                .encoding(Encoding::from(encoding))
                .cache(CacheConfig::default().max_samples(config.cache_samples))
                .sample_miss_detection(
                    MissDetectionConfig::default()
                        .heartbeat(Duration::from_secs_f64(config.heartbeat_s)),
                )
                .publisher_detection()
        };
        let raw = advanced(declared[0].clone(), wire::ENCODING_FRAME)
            .await
            .map_err(z)?;
        let mut estimates = Vec::new();
        for key in &declared[1..] {
            let p = advanced(key.clone(), wire::ENCODING_ESTIMATE);
            estimates.push(p.await.map_err(z)?);
        }
        Ok(Self {
            raw,
            estimates,
            status: json_publisher(session, keys::status(v)).await?,
            end: json_publisher(session, keys::end(v)).await?,
            declared,
            session: session.clone(),
        })
    }

    async fn put(&self, out: Output) -> Result<(), NodeError> {
        match out {
            Output::Frame(b) => self.raw.put(b).await,
            Output::Estimate(k, b) => match self.estimates.get(k) {
                Some(p) => p.put(b).await,
                None => return Err(NodeError::Zenoh(format!("no publisher of estimator {k}"))),
            },
            Output::Status(b) => self.status.put(b).await,
        }
        .map_err(z)
    }

    async fn undeclare(self) {
        let _ = self.raw.undeclare().await;
        for p in self.estimates {
            let _ = p.undeclare().await;
        }
        let _ = self.status.undeclare().await;
        let _ = self.end.undeclare().await;
        for key in self.declared {
            if let Err(e) = self.session.undeclare(key).await {
                tracing::debug!("undeclaring a key expression: {e}");
            }
        }
    }
}

/// Ground stations that asked what the vehicle flies, and the acknowledgements of the end
/// of the flight: the node stays (serving its caches) until every one of them has.
#[derive(Debug, Clone)]
struct Handshake {
    config_queries: Arc<AtomicU32>,
    acks: tokio::sync::watch::Sender<u32>,
}

/// Serves the control queryable beside the pipeline (restarts go to it by channel).
fn spawn_control(
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    vehicle: String,
    flight: FlightId,
    description: Vec<u8>,
    commands: mpsc::Sender<Command>,
    handshake: Handshake,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut done = DoneRestarts::default();
        let mut acked = SeenAcks::default();
        while let Ok(query) = queryable.recv_async().await {
            let key = query.key_expr().as_str().to_string();
            tracing::debug!(%key, "control query");
            let payload = query.payload().map(|p| p.to_bytes().into_owned());
            let answer = match pipeline::request(&key, payload.as_deref(), &vehicle, &flight) {
                Request::Restart { target, request_id } => {
                    restart_once(&commands, &mut done, target, request_id).await
                }
                Request::Config => {
                    handshake.config_queries.fetch_add(1, Ordering::Relaxed);
                    Ok(description.clone())
                }
                Request::Ack(a) => {
                    tracing::info!(
                        vehicle = %vehicle,
                        frames = a.frames_received,
                        missed = a.frames_missed,
                        estimates = a.estimates_received,
                        estimates_missed = a.estimates_missed,
                        "a ground station holds the flight"
                    );
                    if acked.first(a.ack_id) {
                        handshake.acks.send_modify(|n| *n += 1);
                    }
                    Ok(Vec::new())
                }
                Request::Refused(e) => Err(e),
            };
            let sent = match answer {
                Ok(bytes) => query.reply(query.key_expr().clone(), bytes).await,
                Err(e) => query.reply_err(control_error(e)).await,
            };
            if let Err(e) = sent {
                tracing::warn!(vehicle = %vehicle, %key, "control reply not sent: {e}");
            }
        }
    })
}

/// Restarts `target` unless request `request_id` did already (then its answer again).
async fn restart_once(
    commands: &mpsc::Sender<Command>,
    done: &mut DoneRestarts,
    target: String,
    request_id: Option<u64>,
) -> Result<Vec<u8>, ControlError> {
    if let Some(answer) = request_id.and_then(|id| done.answer(id, &target)) {
        tracing::info!(%target, "restart asked again: answered, not done twice");
        return Ok(answer.to_vec());
    }
    let answer = restart_reply(commands, target.clone()).await?;
    if let Some(id) = request_id {
        done.keep(id, &target, answer.clone());
    }
    Ok(answer)
}

/// Asks the pipeline to restart `target`; its reply, encoded.
async fn restart_reply(
    commands: &mpsc::Sender<Command>,
    target: String,
) -> Result<Vec<u8>, ControlError> {
    let (reply, rx) = oneshot::channel();
    let sent = commands.send(Command::Restart { target, reply }).await;
    match (sent, rx.await) {
        (Ok(()), Ok(Ok(epochs))) => Ok(protocol::encode(&RestartReply {
            v: PROTOCOL_VERSION,
            epochs,
        })),
        (Ok(()), Ok(Err(e))) => Err(e),
        _ => Err(ControlError::PipelineStopped),
    }
}

/// Runs the node with the given estimators (e.g. with another tuning than the defaults);
/// `skipped` names estimators that cannot run, with the reason, for the status.
pub async fn run_node_with(
    session: &zenoh::Session,
    source: Source,
    ests: Vec<Box<dyn Estimator>>,
    skipped: BTreeMap<String, String>,
    config: NodeConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeReport, NodeError> {
    validate(&config)?;
    let v = config.vehicle.clone();
    let names: Vec<&str> = ests.iter().map(|e| e.name()).collect();
    let publishers = Publishers::declare(session, &config, &names).await?;
    let queryable = session
        .declare_queryable(keys::control(&v))
        .await
        .map_err(z)?;
    let (cmd_tx, cmd_rx) = mpsc::channel::<Command>(8);
    let flight = new_flight_id();
    let description = protocol::encode(&describe(&config, &flight, &source, &ests, &skipped));
    let (ack_tx, ack_rx) = tokio::sync::watch::channel(0u32);
    let handshake = Handshake {
        config_queries: Arc::new(AtomicU32::new(0)),
        acks: ack_tx,
    };
    let control = spawn_control(
        queryable,
        v.clone(),
        flight.clone(),
        description,
        cmd_tx,
        handshake.clone(),
    );
    // the liveliness token last: when a ground station sees it, the publishers and the
    // control queryable already exist
    let token = session
        .liveliness()
        .declare_token(keys::alive(&v))
        .await
        .map_err(z)?;
    let mut pipeline = Pipeline::new(config.clone(), flight, ests, skipped, Instant::now());
    let (result, by_shutdown) = fly(
        &mut pipeline,
        Feed::new(source.frames, source.live),
        &publishers,
        cmd_rx,
        &config,
        shutdown,
    )
    .await;
    let mut report = pipeline.report();
    let reason = match (&result, by_shutdown) {
        (Err(e), _) => e.to_string(),
        (Ok(()), true) => "shutdown".into(),
        (Ok(()), false) => "source ended".into(),
    };
    let end = protocol::encode(&pipeline.end(reason));
    if let Err(e) = publishers.end.put(end).await {
        tracing::warn!(vehicle = %v, "end of flight not sent: {e}");
    }
    if result.is_ok() {
        report.end_acks = linger(&config, &handshake, ack_rx).await;
    }
    control.abort();
    publishers.undeclare().await;
    let _ = token.undeclare().await;
    result.map(|()| report)
}

/// Where `fly` takes frames from: an iterator (simulation, replay) or a live link.
enum Feed {
    Frames(Frames),
    Live(crate::mavlink::link::LiveFeed),
}

impl Feed {
    fn new(frames: Frames, live: Option<crate::mavlink::link::LiveFeed>) -> Self {
        match live {
            Some(l) => Feed::Live(l),
            None => Feed::Frames(frames),
        }
    }
}

/// Plays the source through the pipeline at its own timing (or as fast as possible) and
/// publishes what it gives; restarts act between frames. Returns how it ended and whether
/// `shutdown` ended it.
async fn fly(
    pipeline: &mut Pipeline,
    mut feed: Feed,
    publishers: &Publishers,
    mut commands: mpsc::Receiver<Command>,
    config: &NodeConfig,
    shutdown: impl Future<Output = ()>,
) -> (Result<(), NodeError>, bool) {
    tokio::pin!(shutdown);
    let start = Instant::now();
    let mut t_first: Option<f64> = None;
    for n in 1u64.. {
        while let Ok(Command::Restart { target, reply }) = commands.try_recv() {
            let _ = reply.send(pipeline.restart(&target));
        }
        let next = match &mut feed {
            Feed::Frames(frames) => frames.next(),
            Feed::Live(live) => tokio::select! {
                // queued frames first: shutdown once the link has nothing more
                biased;
                f = live.frames.recv() => f.map(Ok),
                _ = &mut shutdown => return (Ok(()), true),
            },
        };
        let frame = match next {
            None => return (Ok(()), false),
            Some(Err(e)) => return (Err(NodeError::Source(e.to_string())), false),
            Some(Ok(f)) => f,
        };
        // a live link's frames come at the autopilot's pace: no timing of ours
        let live = matches!(feed, Feed::Live(_));
        if !live && config.speed.is_finite() && frame.t_s.is_finite() {
            let t0 = *t_first.get_or_insert(frame.t_s);
            let due = start + Duration::from_secs_f64(((frame.t_s - t0) / config.speed).max(0.0));
            tokio::select! {
                _ = tokio::time::sleep_until(due.into()) => {}
                _ = &mut shutdown => return (Ok(()), true),
            }
        } else if n % 256 == 0 {
            // as fast as possible, but let the other tasks and shutdown in
            tokio::select! {
                biased;
                _ = &mut shutdown => return (Ok(()), true),
                _ = tokio::task::yield_now() => {}
            }
        }
        for out in pipeline.frame(frame, Instant::now()) {
            if let Err(e) = publishers.put(out).await {
                return (Err(e), false);
            }
        }
    }
    (Ok(()), false)
}

/// After a clean end: stays until every ground station that asked for the configuration
/// acknowledges the end (it then holds every frame, recovered from the caches where
/// needed), at most `end_wait_s`; with none, lingers five heartbeats, so that another
/// subscriber that missed the final samples learns of them and recovers them, and a ground
/// station that asked only then (one that discovered a short flight late) is waited for
/// too. Returns the acknowledgements received.
async fn linger(
    config: &NodeConfig,
    handshake: &Handshake,
    mut acks: tokio::sync::watch::Receiver<u32>,
) -> u32 {
    let quiet_until = Instant::now() + Duration::from_secs_f64(5.0 * config.heartbeat_s);
    let mut expected = handshake.config_queries.load(Ordering::Relaxed);
    while expected == 0 {
        let left = quiet_until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return 0;
        }
        tokio::time::sleep(left.min(Duration::from_millis(50))).await;
        expected = handshake.config_queries.load(Ordering::Relaxed);
    }
    let wait = Duration::from_secs_f64(config.end_wait_s);
    // (an error: the control task has gone, no acknowledgement can come)
    let acked = tokio::time::timeout(wait, acks.wait_for(|n| *n >= expected))
        .await
        .is_ok_and(|r| r.is_ok());
    let received = *acks.borrow();
    if !acked {
        tracing::warn!(
            vehicle = %config.vehicle,
            "{received} of {expected} ground stations acknowledged the end of the flight within {} s",
            config.end_wait_s
        );
    }
    received
}

/// A publisher of JSON messages (status, end of flight): small and rare, so it blocks rather
/// than drops them when the link is congested.
async fn json_publisher(
    session: &zenoh::Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, NodeError> {
    session
        .declare_publisher(key)
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(z)
}

fn control_error(error: ControlError) -> Vec<u8> {
    protocol::encode(&ControlErrorReply {
        v: PROTOCOL_VERSION,
        error,
    })
}

/// A new flight identity: the start time and a random nonce.
fn new_flight_id() -> FlightId {
    use std::hash::{BuildHasher, Hasher};
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(now.as_nanos());
    FlightId::new(now.as_secs(), h.finish() as u32)
}

/// The node's answer to `control/config`.
fn describe(
    config: &NodeConfig,
    flight: &FlightId,
    source: &Source,
    ests: &[Box<dyn Estimator>],
    skipped: &BTreeMap<String, String>,
) -> NodeDescription {
    NodeDescription {
        v: PROTOCOL_VERSION,
        flight: flight.clone(),
        has_controls: source.channels.controls,
        aircraft: source.info.clone(),
        node: config.clone(),
        estimators: ests
            .iter()
            .map(|e| (e.name().to_string(), e.config_summary()))
            .collect(),
        skipped: skipped.clone(),
    }
}
