//! The MAVLink link: addresses, the receiving thread, message conversion and rates.

use super::assemble::{Assembler, Input};
use airdata::aplog::{euler_from_quaternion, ServoMap, SurfaceThrows};
use airdata::estimators::SensorFrame;
use mavlink::dialects::ardupilotmega::{self as mav, MavMessage};
use mavlink::error::MessageReadError;
use mavlink::{Connectable, Connection, MavConnection, MavHeader, Message, MessageData};
use std::collections::BTreeMap;
use std::io::ErrorKind;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Frames queued between the link thread and the node (2 s at 100 Hz, then counted drops).
pub const FRAME_QUEUE: usize = 200;
/// No message for this long: the link is reported lost.
pub const LINK_LOST_S: f64 = 2.0;
const REPORT_S: f64 = 5.0;
const REQUEST_S: f64 = 10.0;

/// Where the autopilot is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Link {
    /// Listen for UDP datagrams on HOST:PORT (replies go to the last sender).
    UdpIn(String),
    /// Connect to a TCP server at HOST:PORT (e.g. SITL's 5760).
    Tcp(String),
    /// A serial port at a baud rate.
    Serial {
        /// Device path.
        device: String,
        /// Baud rate.
        baud: u32,
    },
}

/// A link address that does not parse, or a link that cannot be opened.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The address is not `udpin:HOST:PORT`, `tcp:HOST:PORT` or `serial:DEVICE:BAUD`.
    #[error("mavlink link '{0}' must be udpin:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD")]
    Address(String),
    /// Opening failed.
    #[error("mavlink link {0}: {1}")]
    Open(String, std::io::Error),
}

fn host_port(s: &str) -> Option<String> {
    let (host, port) = s.rsplit_once(':')?;
    (!host.is_empty() && port.parse::<u16>().is_ok()).then(|| s.to_string())
}

impl std::str::FromStr for Link {
    type Err = LinkError;

    fn from_str(s: &str) -> Result<Self, LinkError> {
        let bad = || LinkError::Address(s.to_string());
        let (kind, rest) = s.split_once(':').ok_or_else(bad)?;
        match kind {
            "udpin" => host_port(rest).map(Link::UdpIn).ok_or_else(bad),
            "tcp" => host_port(rest).map(Link::Tcp).ok_or_else(bad),
            "serial" => {
                let (device, baud) = rest.rsplit_once(':').ok_or_else(bad)?;
                let baud = baud.parse().ok().filter(|b| *b > 0).ok_or_else(bad)?;
                (!device.is_empty())
                    .then(|| Link::Serial {
                        device: device.to_string(),
                        baud,
                    })
                    .ok_or_else(bad)
            }
            _ => Err(bad()),
        }
    }
}

impl std::fmt::Display for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Link::UdpIn(a) => write!(f, "udpin:{a}"),
            Link::Tcp(a) => write!(f, "tcp:{a}"),
            Link::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

fn connect(link: &Link) -> std::io::Result<Connection<MavMessage>> {
    let mut c = match link {
        Link::UdpIn(a) => mavlink::UdpConfig::new(a.clone(), mavlink::UdpMode::Udpin)
            .read_timeout(Duration::from_millis(200))
            .connect::<MavMessage>()?,
        Link::Tcp(a) => mavlink::TcpConfig::new(a.clone(), mavlink::TcpMode::TcpOut).connect()?,
        Link::Serial { device, baud } => {
            mavlink::SerialConfig::new(device.clone(), *baud).connect()?
        }
    };
    c.set_allow_recv_any_version(true);
    Ok(c)
}

/// The frames of a live link, and a flag that stops its thread when dropped.
#[derive(Debug)]
pub struct LiveFeed {
    /// Frames in arrival order.
    pub frames: mpsc::Receiver<SensorFrame>,
    stop: Arc<AtomicBool>,
}

impl Drop for LiveFeed {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Opens the link and starts its thread; with `throws`, the autopilot's control demands
/// become the frames' surfaces.
pub fn open(link: &Link, throws: Option<SurfaceThrows>) -> Result<LiveFeed, LinkError> {
    let conn = connect(link).map_err(|e| LinkError::Open(link.to_string(), e))?;
    let (tx, rx) = mpsc::channel(FRAME_QUEUE);
    let stop = Arc::new(AtomicBool::new(false));
    let (l, s) = (link.clone(), stop.clone());
    std::thread::Builder::new()
        .name("mavlink".into())
        .spawn(move || Receiver::new(l, tx, s, throws).run(conn))
        .map_err(|e| LinkError::Open(link.to_string(), e))?;
    Ok(LiveFeed { frames: rx, stop })
}

/// The messages asked for and their rates, Hz.
const WANTED: [(u32, &str, f64); 6] = [
    (mav::HIGHRES_IMU_DATA::ID, "HIGHRES_IMU", 100.0),
    (mav::ATTITUDE_DATA::ID, "ATTITUDE", 50.0),
    (mav::GPS_RAW_INT_DATA::ID, "GPS_RAW_INT", 5.0),
    (
        mav::GLOBAL_POSITION_INT_DATA::ID,
        "GLOBAL_POSITION_INT",
        10.0,
    ),
    (mav::SCALED_PRESSURE_DATA::ID, "SCALED_PRESSURE", 20.0),
    (mav::VFR_HUD_DATA::ID, "VFR_HUD", 10.0),
];

/// The control message asked for (when throws are given): ArduPilot's servo outputs, or
/// the others' (PX4's) actuator control targets.
const CONTROLS_ARDUPILOT: (u32, &str, f64) =
    (mav::SERVO_OUTPUT_RAW_DATA::ID, "SERVO_OUTPUT_RAW", 10.0);
const CONTROLS_OTHER: (u32, &str, f64) = (
    mav::ACTUATOR_CONTROL_TARGET_DATA::ID,
    "ACTUATOR_CONTROL_TARGET",
    10.0,
);

/// The servo parameters asked for (ArduPilot): `SERVOn_` of these, n = 1 to 16.
const SERVO_PARAMS: [&str; 5] = ["FUNCTION", "MIN", "MAX", "TRIM", "REVERSED"];
const SERVO_CHANNELS: usize = 16;
/// Parameter requests sent at a time, one batch every `PARAM_BATCH_S`.
const PARAM_BATCH: usize = 16;
const PARAM_BATCH_S: f64 = 0.25;

/// IMU messages by preference: a better one replaces a worse one when it comes.
const IMU_RANK: [&str; 3] = ["RAW_IMU", "SCALED_IMU", "HIGHRES_IMU"];

/// The autopilot followed: the first that sent a heartbeat.
#[derive(Debug, Clone, Copy)]
struct Target {
    system: u32,
    component: u8,
    ardupilot: bool,
    vtol: bool,
    /// A fixed wing or a VTOL: its control demands are a fixed wing's.
    fixed_wing: bool,
}

/// The receiving thread's state.
struct Receiver {
    link: Link,
    tx: mpsc::Sender<SensorFrame>,
    stop: Arc<AtomicBool>,
    asm: Assembler,
    /// Messages received by name since the last report, and in all.
    window: BTreeMap<String, u64>,
    total: BTreeMap<String, u64>,
    parse_errors: u64,
    io_errors: u64,
    dropped_frames: u64,
    imu_kind: Option<&'static str>,
    other_imu: u64,
    /// Messages of other systems than the target's, and RAW_IMU of non-ArduPilots.
    other_system: u64,
    before_heartbeat: u64,
    raw_imu_ignored: u64,
    target: Option<Target>,
    throws: Option<SurfaceThrows>,
    /// The servo parameters received (only those asked for), and their map once complete.
    servo_params: BTreeMap<String, f64>,
    servo_map: Option<ServoMap>,
    servo_map_error: Option<String>,
    /// Servo parameter requests: the next to send, rounds over all of them, the last time.
    param_cursor: usize,
    param_rounds: u32,
    last_param_request: Option<Instant>,
    last_request: Option<Instant>,
    last_report: Instant,
    last_rx: Instant,
    lost: bool,
}

impl Receiver {
    fn new(
        link: Link,
        tx: mpsc::Sender<SensorFrame>,
        stop: Arc<AtomicBool>,
        throws: Option<SurfaceThrows>,
    ) -> Self {
        let now = Instant::now();
        Self {
            link,
            tx,
            stop,
            asm: Assembler::new(throws),
            window: BTreeMap::new(),
            total: BTreeMap::new(),
            parse_errors: 0,
            io_errors: 0,
            dropped_frames: 0,
            imu_kind: None,
            other_imu: 0,
            other_system: 0,
            before_heartbeat: 0,
            raw_imu_ignored: 0,
            target: None,
            throws,
            servo_params: BTreeMap::new(),
            servo_map: None,
            servo_map_error: None,
            param_cursor: 0,
            param_rounds: 0,
            last_param_request: None,
            last_request: None,
            last_report: now,
            last_rx: now,
            lost: false,
        }
    }

    fn run(mut self, mut conn: Connection<MavMessage>) {
        tracing::info!("mavlink: listening on {}", self.link);
        // a serial port's blocking read retries its timeouts for ever inside the crate: poll
        let serial = matches!(self.link, Link::Serial { .. });
        while !self.stop.load(Ordering::Relaxed) && !self.tx.is_closed() {
            let got = if serial { conn.try_recv() } else { conn.recv() };
            match got {
                Ok((h, msg)) => self.message(&conn, h, msg),
                Err(MessageReadError::Io(e))
                    if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) =>
                {
                    if serial {
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
                // on UDP a read error is one datagram's (an empty one reads as the end of
                // the stream): counted, the socket stays
                Err(MessageReadError::Io(e)) if !matches!(self.link, Link::Tcp(_)) => {
                    self.io_errors += 1;
                    tracing::debug!("mavlink {}: {e}", self.link);
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(MessageReadError::Io(e)) => {
                    tracing::warn!("mavlink {}: {e}", self.link);
                    match self.reopen() {
                        Some(c) => conn = c,
                        None => return,
                    }
                }
                Err(MessageReadError::Parse(e)) => {
                    self.parse_errors += 1;
                    tracing::debug!("mavlink: message not parsed: {e}");
                }
            }
            self.tick();
            // (also while the link is quiet: the autopilot may be waiting for nothing else)
            if self
                .last_param_request
                .is_some_and(|t| t.elapsed().as_secs_f64() > PARAM_BATCH_S)
            {
                self.request_servo_params(&conn);
            }
        }
    }

    /// After a TCP read error: the link is reopened every second until it is back (or the
    /// node stops).
    fn reopen(&mut self) -> Option<Connection<MavMessage>> {
        loop {
            std::thread::sleep(Duration::from_secs(1));
            if self.stop.load(Ordering::Relaxed) || self.tx.is_closed() {
                return None;
            }
            match connect(&self.link) {
                Ok(c) => return Some(c),
                Err(e) => tracing::warn!("mavlink {}: not reopened: {e}", self.link),
            }
            self.tick();
        }
    }

    fn message(&mut self, conn: &Connection<MavMessage>, h: MavHeader, msg: MavMessage) {
        // (MAVLink on a link is unauthenticated: only the autopilot followed is listened to,
        // and nothing before its first heartbeat)
        match self.target {
            Some(t) if t.system != h.system_id => {
                self.other_system += 1;
                return;
            }
            None if !matches!(msg, MavMessage::HEARTBEAT(_)) => {
                self.before_heartbeat += 1;
                return;
            }
            _ => {}
        }
        self.last_rx = Instant::now();
        if self.lost {
            self.lost = false;
            tracing::info!("mavlink {}: link back", self.link);
        }
        let name = msg.message_name().to_string();
        *self.window.entry(name.clone()).or_default() += 1;
        if self.total.len() < 1024 || self.total.contains_key(&name) {
            *self.total.entry(name).or_default() += 1;
        }
        match &msg {
            MavMessage::HEARTBEAT(hb) if self.target.is_none() => self.follow(conn, h, hb),
            MavMessage::PARAM_VALUE(p) => self.servo_param(p),
            _ => {}
        }
        for input in self.inputs(&msg) {
            let Some(frame) = self.asm.push(input) else {
                continue;
            };
            if let Err(mpsc::error::TrySendError::Full(_)) = self.tx.try_send(frame) {
                self.dropped_frames += 1;
            }
        }
        if self
            .last_request
            .is_some_and(|t| t.elapsed().as_secs_f64() > REQUEST_S)
        {
            self.request_rates(conn, false);
        }
    }

    /// The first autopilot's heartbeat: it is the one followed; its rates are asked for
    /// (and ArduPilot's servo parameters, when throws are given).
    fn follow(&mut self, conn: &Connection<MavMessage>, h: MavHeader, hb: &mav::HEARTBEAT_DATA) {
        use mav::MavType as T;
        if hb.autopilot == mav::MavAutopilot::MAV_AUTOPILOT_INVALID {
            return;
        }
        let vtol = matches!(
            hb.mavtype,
            T::MAV_TYPE_VTOL_TAILSITTER_DUOROTOR
                | T::MAV_TYPE_VTOL_TAILSITTER_QUADROTOR
                | T::MAV_TYPE_VTOL_TILTROTOR
                | T::MAV_TYPE_VTOL_FIXEDROTOR
                | T::MAV_TYPE_VTOL_TAILSITTER
                | T::MAV_TYPE_VTOL_TILTWING
        );
        let ardupilot = hb.autopilot == mav::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
        let fixed_wing = vtol || hb.mavtype == T::MAV_TYPE_FIXED_WING;
        if !fixed_wing && self.throws.is_some() {
            tracing::warn!(
                "mavlink {}: a {:?} is no fixed wing: its control demands are not taken",
                self.link,
                hb.mavtype
            );
        }
        self.target = Some(Target {
            system: h.system_id,
            component: h.component_id,
            ardupilot,
            vtol,
            fixed_wing,
        });
        tracing::info!(
            "mavlink {}: following system {} ({:?}, {:?})",
            self.link,
            h.system_id,
            hb.autopilot,
            hb.mavtype
        );
        self.request_rates(conn, true);
        self.request_servo_params(conn);
    }

    /// Asks for the servo parameters not received yet (ArduPilot, throws given, no map).
    fn request_servo_params(&mut self, conn: &Connection<MavMessage>) {
        let Some(t) = self.target.filter(|t| t.ardupilot) else {
            return;
        };
        if self.throws.is_none() || self.servo_map.is_some() {
            return;
        }
        // after two whole rounds, what came is all there is (fewer channels answer)
        if self.param_rounds >= 2 && !self.servo_params.is_empty() {
            self.map_servos();
            if self.servo_map.is_some() {
                return;
            }
        }
        self.last_param_request = Some(Instant::now());
        let all = servo_param_names();
        // a batch at a time (an autopilot queues few requests), on from the last batch
        let mut sent = 0;
        while sent < PARAM_BATCH && self.param_cursor < all.len() {
            let name = &all[self.param_cursor];
            self.param_cursor += 1;
            if self.servo_params.contains_key(name) {
                continue;
            }
            let req = MavMessage::PARAM_REQUEST_READ(mav::PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: t.system.min(255) as u8,
                target_component: t.component,
                param_id: name.as_str().into(),
            });
            if let Err(e) = conn.send(&me(), &req) {
                tracing::warn!("mavlink: parameter request for {name} not sent: {e}");
                return;
            }
            sent += 1;
        }
        if self.param_cursor >= all.len() {
            self.param_cursor = 0;
            self.param_rounds += 1;
        }
    }

    /// Keeps a servo parameter asked for (others are not kept: the map stays bounded);
    /// when every one is in, the servo map is made, or why not is logged.
    fn servo_param(&mut self, p: &mav::PARAM_VALUE_DATA) {
        let Ok(name) = p.param_id.to_str() else {
            return;
        };
        let name = name.trim_end_matches('\0');
        // (exactly a name asked for: `SERVO01_MIN` is none)
        let asked = servo_param_names().iter().any(|n| n == name);
        if !asked || self.servo_map.is_some() || !p.param_value.is_finite() {
            return;
        }
        self.servo_params
            .insert(name.to_string(), f64::from(p.param_value));
        if self.servo_params.len() == SERVO_CHANNELS * SERVO_PARAMS.len() {
            self.map_servos();
        }
    }

    /// The servo map from the parameters received: when all are in, or at the next request
    /// with those that came (an autopilot with fewer channels does not answer for the rest).
    fn map_servos(&mut self) {
        match ServoMap::from_params(&self.servo_params) {
            Ok(m) => {
                tracing::info!(
                    "mavlink {}: servo channels {:?} mapped",
                    self.link,
                    m.channels()
                );
                if m.channels().iter().any(|c| (9..=16).contains(c)) {
                    tracing::warn!(
                        "mavlink {}: a surface on servo channels 9-16, which SERVO_OUTPUT_RAW \
                         carries in extension fields this link does not read: no controls",
                        self.link
                    );
                }
                self.servo_map = Some(m);
            }
            Err(why) if self.servo_map_error.as_deref() != Some(why.as_str()) => {
                tracing::warn!("mavlink {}: servo outputs not mapped: {why}", self.link);
                self.servo_map_error = Some(why);
            }
            Err(_) => {}
        }
    }

    /// Asks for every wanted message (all of them, or those below half their rate).
    fn request_rates(&mut self, conn: &Connection<MavMessage>, all: bool) {
        let Some(target) = self.target else {
            return;
        };
        let (system, component) = (target.system.min(255) as u8, target.component);
        let window_s = self.last_report.elapsed().as_secs_f64().max(1e-3);
        let controls = match target.ardupilot {
            true => CONTROLS_ARDUPILOT,
            false => CONTROLS_OTHER,
        };
        // ArduPilot without HIGHRES_IMU (older firmware): its RAW_IMU, at the next check
        let raw_imu = target.ardupilot && !all && !self.total.contains_key("HIGHRES_IMU");
        let wanted = WANTED
            .iter()
            .copied()
            .chain(self.throws.is_some().then_some(controls))
            .chain(raw_imu.then_some((mav::RAW_IMU_DATA::ID, "RAW_IMU", 100.0)));
        for (id, name, hz) in wanted {
            let rate = *self.window.get(name).unwrap_or(&0) as f64 / window_s;
            if !all && rate >= 0.5 * hz {
                continue;
            }
            let cmd = MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
                target_system: system,
                target_component: component,
                command: mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                param1: id as f32,
                param2: (1e6 / hz) as f32,
                ..Default::default()
            });
            if let Err(e) = conn.send(&me(), &cmd) {
                tracing::warn!("mavlink: rate request for {name} not sent: {e}");
            }
        }
        self.last_request = Some(Instant::now());
    }

    /// Every 5 s: what arrives at what rate; a quiet link is reported lost.
    fn tick(&mut self) {
        let quiet = self.last_rx.elapsed().as_secs_f64();
        if quiet > LINK_LOST_S && !self.lost {
            self.lost = true;
            tracing::warn!(
                "mavlink {}: link lost ({quiet:.1} s without a message)",
                self.link
            );
        }
        let dt = self.last_report.elapsed().as_secs_f64();
        if dt < REPORT_S {
            return;
        }
        let rates: Vec<String> = self
            .window
            .iter()
            .map(|(n, c)| format!("{n} {:.1} Hz", *c as f64 / dt))
            .collect();
        let c = self.asm.counts();
        tracing::info!(
            "mavlink {}: {}; frames {} (not made: {} before attitude, {} time not increasing, \
             {} not finite; {} GNSS without 3-D fix, {} without vertical velocity; {} other IMU, \
             {} RAW_IMU of a non-ArduPilot; {} clock jumps, {} off-clock times), {} of other systems \
             and {} before the first heartbeat ignored, \
             {} not parsed, {} read errors, {} dropped (node behind)",
            self.link,
            if rates.is_empty() {
                "nothing received".to_string()
            } else {
                rates.join(", ")
            },
            c.frames,
            c.before_attitude,
            c.time_not_increasing,
            c.not_finite,
            c.no_fix,
            c.no_vertical,
            self.other_imu,
            self.raw_imu_ignored,
            c.clock_resets,
            c.clock_outliers,
            self.other_system,
            self.before_heartbeat,
            self.parse_errors,
            self.io_errors,
            self.dropped_frames,
        );
        self.window.clear();
        self.last_report = Instant::now();
    }

    /// The assembler's inputs of one message: one IMU kind (the best that came: HIGHRES,
    /// else SCALED, else ArduPilot's RAW_IMU), the controls through the servo map or the
    /// fixed-wing control group.
    fn inputs(&mut self, msg: &MavMessage) -> Vec<Input> {
        let ardupilot = self.target.is_some_and(|t| t.ardupilot);
        match msg {
            MavMessage::RAW_IMU(_) if !ardupilot => {
                // (its units are the sensor's, but ArduPilot's are SCALED_IMU's)
                self.raw_imu_ignored += 1;
                return Vec::new();
            }
            MavMessage::SERVO_OUTPUT_RAW(d) if self.target.is_some_and(|t| t.fixed_wing) => {
                return self.servo_demands(d)
            }
            MavMessage::ACTUATOR_CONTROL_TARGET(d) => {
                let group = u8::from(self.target.is_some_and(|t| t.vtol));
                if d.group_mlx != group || !self.target.is_some_and(|t| t.fixed_wing) {
                    return Vec::new();
                }
                let c = d.controls.map(f64::from);
                return vec![Input::Demands {
                    rpy: [c[0], c[1], c[2]],
                    throttle: c[3],
                }];
            }
            _ => {}
        }
        let kind = msg.message_name();
        if let Some(rank) = IMU_RANK.iter().position(|k| *k == kind) {
            let current = self
                .imu_kind
                .and_then(|k| IMU_RANK.iter().position(|r| *r == k));
            match current {
                Some(c) if rank < c => {
                    self.other_imu += 1;
                    return Vec::new();
                }
                Some(c) if rank > c => {
                    tracing::info!("mavlink {}: IMU from {kind} now", self.link);
                    self.imu_kind = Some(IMU_RANK[rank]);
                }
                Some(_) => {}
                None => self.imu_kind = Some(IMU_RANK[rank]),
            }
        }
        convert(msg)
    }

    /// The demands of ArduPilot's servo outputs, once the servo map is known: port 0 carries
    /// channels 1-16, 9-16 in MAVLink 2 extension fields that the crate (0.21) does not
    /// read, so only 1-8 are taken (the map warns of a surface on 9-16); port 1 is 17-32.
    fn servo_demands(&self, d: &mav::SERVO_OUTPUT_RAW_DATA) -> Vec<Input> {
        let Some(map) = self.servo_map else {
            return Vec::new();
        };
        let raw = [
            d.servo1_raw,
            d.servo2_raw,
            d.servo3_raw,
            d.servo4_raw,
            d.servo5_raw,
            d.servo6_raw,
            d.servo7_raw,
            d.servo8_raw,
        ];
        let first = 1 + 16 * usize::from(d.port);
        let pwm = |n: usize| {
            let i = n.checked_sub(first).filter(|i| *i < 8)?;
            Some(f64::from(raw[i])).filter(|p| *p > 0.0)
        };
        map.demands(pwm)
            .map(|(rpy, throttle)| vec![Input::Demands { rpy, throttle }])
            .unwrap_or_default()
    }
}

/// The servo parameters asked for, in the order they are asked.
fn servo_param_names() -> Vec<String> {
    (1..=SERVO_CHANNELS)
        .flat_map(|n| SERVO_PARAMS.iter().map(move |p| format!("SERVO{n}_{p}")))
        .collect()
}

/// This end's MAVLink identity: a ground station.
fn me() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    }
}

const G0: f64 = 9.806_65;

/// A MAVLink message in SI units (MAVLink's hPa, cm/s, cdeg, mG, mrad/s, mm converted).
pub fn convert(msg: &MavMessage) -> Vec<Input> {
    let f = f64::from;
    match msg {
        MavMessage::HIGHRES_IMU(d) => {
            let bits = d.fields_updated.bits();
            // a sender that sets no bit at all: every field is taken as new
            let has = |b: u16| bits == 0 || bits & (1 << b) != 0;
            vec![Input::Imu {
                time_us: d.time_usec,
                acc_mps2: [f(d.xacc), f(d.yacc), f(d.zacc)],
                gyro_radps: [f(d.xgyro), f(d.ygyro), f(d.zgyro)],
                abs_pressure_pa: (has(9) && d.abs_pressure > 0.0)
                    .then(|| f(d.abs_pressure) * 100.0),
                diff_pressure_pa: (bits & (1 << 10) != 0).then(|| f(d.diff_pressure) * 100.0),
                temperature_k: has(12).then(|| f(d.temperature) + 273.15),
                pressure_alt_m: has(11).then(|| f(d.pressure_alt)),
            }]
        }
        MavMessage::SCALED_IMU(d) => vec![scaled_imu(
            u64::from(d.time_boot_ms) * 1000,
            [d.xacc, d.yacc, d.zacc],
            [d.xgyro, d.ygyro, d.zgyro],
        )],
        // ArduPilot's: milli-g and milli-rad/s, as SCALED_IMU (the caller checks whose)
        MavMessage::RAW_IMU(d) => vec![scaled_imu(
            d.time_usec,
            [d.xacc, d.yacc, d.zacc],
            [d.xgyro, d.ygyro, d.zgyro],
        )],
        MavMessage::LOCAL_POSITION_NED(d) => vec![Input::LocalPosition {
            vel_ned_mps: [f(d.vx), f(d.vy), f(d.vz)],
            z_m: f(d.z),
        }],
        MavMessage::ATTITUDE(d) => vec![Input::Attitude([f(d.roll), f(d.pitch), f(d.yaw)])],
        MavMessage::ATTITUDE_QUATERNION(d) => {
            vec![Input::Attitude(euler_from_quaternion(
                [d.q1, d.q2, d.q3, d.q4].map(f64::from),
            ))]
        }
        MavMessage::GPS_RAW_INT(d) => {
            let fix_3d = !matches!(
                d.fix_type,
                mav::GpsFixType::GPS_FIX_TYPE_NO_GPS
                    | mav::GpsFixType::GPS_FIX_TYPE_NO_FIX
                    | mav::GpsFixType::GPS_FIX_TYPE_2D_FIX
            );
            vec![Input::GpsRaw {
                fix_3d,
                speed_mps: (d.vel != u16::MAX).then(|| f64::from(d.vel) * 0.01),
                course_rad: (d.cog != u16::MAX).then(|| (f64::from(d.cog) * 0.01).to_radians()),
            }]
        }
        MavMessage::GLOBAL_POSITION_INT(d) => vec![Input::GlobalPosition {
            vel_ned_mps: [d.vx, d.vy, d.vz].map(|v| f64::from(v) * 0.01),
            relative_alt_m: f64::from(d.relative_alt) * 1e-3,
        }],
        MavMessage::SCALED_PRESSURE(d) => vec![Input::Pressure {
            abs_pa: f(d.press_abs) * 100.0,
            diff_pa: f(d.press_diff) * 100.0,
            temperature_k: f64::from(d.temperature) * 0.01 + 273.15,
        }],
        MavMessage::VFR_HUD(d) => vec![Input::VfrAirspeed(f(d.airspeed))],
        _ => Vec::new(),
    }
}

/// An IMU sample in milli-g and milli-rad/s.
fn scaled_imu(time_us: u64, acc_mg: [i16; 3], gyro_mradps: [i16; 3]) -> Input {
    Input::Imu {
        time_us,
        acc_mps2: acc_mg.map(|a| f64::from(a) * 1e-3 * G0),
        gyro_radps: gyro_mradps.map(|g| f64::from(g) * 1e-3),
        abs_pressure_pa: None,
        diff_pressure_pa: None,
        temperature_k: None,
        pressure_alt_m: None,
    }
}
