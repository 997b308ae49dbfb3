//! The onboard <-> ground protocol: every message of both ends that is not a binary raw
//! frame or estimate ([`crate::wire`]). Keys are in [`crate::keys`]; both binaries use only
//! these types.
//!
//! | message | key | direction | encoding |
//! |---|---|---|---|
//! | [`Status`] | `airdata/<v>/status` | node -> ground, 1 Hz | JSON |
//! | [`NodeDescription`] | reply to `airdata/<v>/control/config` | node -> ground | JSON |
//! | [`RestartRequest`] | query payload of `airdata/<v>/control/restart/<e>` (optional) | ground -> node | JSON |
//! | [`RestartReply`] or [`ControlError`] | reply to `airdata/<v>/control/restart/<e>` | node -> ground | JSON |
//! | [`ControlError`] | error reply to any other control key | node -> ground | JSON |
//! | [`EndOfFlight`] | `airdata/<v>/end` | node -> ground, once, last | JSON |
//! | [`EndAck`] | query payload of `airdata/<v>/control/ack` | ground -> node, once | JSON |
//!
//! Every message carries `"v": PROTOCOL_VERSION`; decoders refuse other versions and
//! payloads over [`MAX_MESSAGE_BYTES`] with an error that names the message. A flight has
//! an identity ([`FlightId`]) in every message, so that a second flight of the same vehicle
//! id is told from the first.

use crate::estimators::AircraftInfo;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Version of every JSON message of this module. 2: typed node description with the full
/// aircraft model, typed control errors, flight identity, end-of-flight message.
pub const PROTOCOL_VERSION: u32 = 2;

/// Largest JSON message a decoder accepts, bytes.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024;

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// Larger than [`MAX_MESSAGE_BYTES`].
    #[error("{what}: {len} bytes, more than the {MAX_MESSAGE_BYTES} accepted")]
    TooLarge {
        /// The message kind.
        what: &'static str,
        /// Its length.
        len: usize,
    },
    /// Another schema version.
    #[error("{what}: schema version {got}, this decoder reads version {PROTOCOL_VERSION}")]
    Version {
        /// The message kind.
        what: &'static str,
        /// The version it carries (0 when it has none).
        got: u64,
    },
    /// Not the JSON of this message.
    #[error("{what}: {detail}")]
    Malformed {
        /// The message kind.
        what: &'static str,
        /// What the JSON parser said.
        detail: String,
    },
}

/// A flight's identity: the vehicle's start time (UTC, RFC 3339) and a random suffix, made
/// once when the node starts.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct FlightId(pub String);

impl FlightId {
    /// A new identity from the start time (seconds since the Unix epoch) and a nonce.
    pub fn new(start_unix_s: u64, nonce: u32) -> Self {
        Self(format!("{start_unix_s}-{nonce:08x}"))
    }
}

impl std::fmt::Display for FlightId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Per-estimator state in the status message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimatorStatus {
    /// Reset counter.
    pub epoch: u32,
    /// Latest health, snake_case.
    pub health: String,
}

/// Counters of bad input by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct InputCounters {
    /// Frames with NaN or infinite required values.
    pub non_finite: u64,
    /// Frames with out-of-range required values.
    pub out_of_range: u64,
    /// Frames whose time did not increase.
    pub time_backwards: u64,
    /// Times GNSS went missing for longer than the sensor timeout.
    pub gnss_missing: u64,
    /// Times the pitot went missing for longer than the sensor timeout.
    pub pitot_missing: u64,
}

/// The status message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// Schema version ([`PROTOCOL_VERSION`]).
    pub v: u32,
    /// Vehicle id.
    pub vehicle: String,
    /// The flight.
    pub flight: FlightId,
    /// Flight time of the latest frame, s.
    pub t_s: f64,
    /// Frames read from the source.
    pub frames_in: u64,
    /// Raw frames published.
    pub frames_published: u64,
    /// Estimates published.
    pub estimates_published: u64,
    /// Raw frames per second over the last status period.
    pub frame_rate_hz: f64,
    /// Bytes per second published over the last status period.
    pub bytes_per_s: f64,
    /// Bad input by kind.
    pub input: InputCounters,
    /// GNSS sample age, s (null before the first).
    pub gnss_age_s: Option<f64>,
    /// Pitot sample age, s (null before the first).
    pub pitot_age_s: Option<f64>,
    /// Estimators by name.
    pub estimators: BTreeMap<String, EstimatorStatus>,
    /// Estimators that cannot run here, with the reason.
    pub skipped: BTreeMap<String, String>,
}

/// How a node runs and publishes (its settings, and part of its description).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeConfig {
    /// Vehicle id (the key space's second segment).
    pub vehicle: String,
    /// Playback speed: 1.0 = real time, `f64::INFINITY` = as fast as possible (`null` in
    /// JSON, which has no infinity).
    #[serde(with = "infinite_as_null")]
    pub speed: f64,
    /// Publish one raw frame in this many IMU frames (estimators run on the published ones).
    pub raw_decimation: u32,
    /// Estimates per second per estimator.
    pub estimate_rate_hz: f64,
    /// Status messages per second.
    pub status_rate_hz: f64,
    /// A sensor missing for longer than this is counted as missing, s.
    pub sensor_timeout_s: f64,
    /// Samples kept by the advanced publishers for recovery.
    pub cache_samples: usize,
    /// Heartbeat period of the advanced publishers, s.
    pub heartbeat_s: f64,
    /// At the end, how long to wait at most for the ground stations' acknowledgements, s.
    pub end_wait_s: f64,
}

impl NodeConfig {
    /// Defaults: real time, raw frames at half the IMU rate, 10 Hz estimates, 1 Hz status.
    pub fn new(vehicle: &str) -> Self {
        Self {
            vehicle: vehicle.to_string(),
            speed: 1.0,
            raw_decimation: 2,
            estimate_rate_hz: 10.0,
            status_rate_hz: 1.0,
            sensor_timeout_s: 2.0,
            // 60 s of raw frames at 50 Hz: a ground station that joins late recovers the
            // start of the current estimator epoch and can cross-check it
            cache_samples: 3000,
            heartbeat_s: 0.5,
            end_wait_s: 10.0,
        }
    }
}

/// A speed that may be infinite, as a number or `null`.
mod infinite_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        match v.is_finite() {
            true => s.serialize_some(v),
            false => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

/// The node's answer to `control/config`: everything the ground needs to re-run the same
/// estimators on the same frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeDescription {
    /// Schema version ([`PROTOCOL_VERSION`]).
    pub v: u32,
    /// The flight.
    pub flight: FlightId,
    /// Whether the frames carry control-surface deflections.
    pub has_controls: bool,
    /// The aircraft: its full model (a built-in, a custom file, a `_corrected.toml`) when it
    /// has one, as the node loaded it, else what the log's metadata says.
    pub aircraft: AircraftInfo,
    /// How the node runs and publishes (with the vehicle id).
    pub node: NodeConfig,
    /// Each running estimator's configuration, one line.
    pub estimators: BTreeMap<String, String>,
    /// Estimators that cannot run, with the reason.
    pub skipped: BTreeMap<String, String>,
}

/// A restart request, the optional payload of a restart query. A station that asks again
/// (its query ended without an answer: Zenoh can lose a reply, or end a query before a
/// new vehicle's queryable is routed) sends the same `request_id`, and a node that has
/// done it answers again without restarting twice. Without a payload a restart is done
/// each time it is asked.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RestartRequest {
    /// Schema version ([`PROTOCOL_VERSION`]).
    pub v: u32,
    /// The station's id of this request (random, the same on each asking).
    pub request_id: u64,
}

/// The answer to a restart request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RestartReply {
    /// Schema version ([`PROTOCOL_VERSION`]).
    pub v: u32,
    /// New epoch of each restarted estimator.
    pub epochs: BTreeMap<String, u32>,
}

/// Why the node refused a control request (the payload of its error reply).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[serde(tag = "error", rename_all = "snake_case")]
pub enum ControlError {
    /// No such estimator runs on the vehicle.
    #[error("unknown estimator '{name}' (running: {}, or all)", running.join(", "))]
    UnknownEstimator {
        /// The name asked for.
        name: String,
        /// The estimators that run.
        running: Vec<String>,
    },
    /// The pipeline has stopped (the flight is ending).
    #[error("the pipeline has stopped")]
    PipelineStopped,
    /// A request the node could not read.
    #[error("bad request: {detail}")]
    BadRequest {
        /// What was wrong.
        detail: String,
    },
    /// Not a control key of this vehicle.
    #[error(
        "{key}: not a control key of vehicle {vehicle} (control/restart/NAME|all, control/config, control/ack)"
    )]
    NotAControlKey {
        /// The key queried.
        key: String,
        /// The vehicle.
        vehicle: String,
    },
}

/// [`ControlError`] with its version, as sent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlErrorReply {
    /// Schema version ([`PROTOCOL_VERSION`]).
    pub v: u32,
    /// The error.
    #[serde(flatten)]
    pub error: ControlError,
}

/// The node's last message of a flight, after its last raw frame and estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EndOfFlight {
    /// Schema version ([`PROTOCOL_VERSION`]).
    pub v: u32,
    /// Vehicle id.
    pub vehicle: String,
    /// The flight.
    pub flight: FlightId,
    /// Flight time of the last frame, s.
    pub t_s: f64,
    /// Raw frames published in the flight (the last one's sequence number + 1).
    pub frames_published: u64,
    /// Estimates published in the flight, all estimators.
    pub estimates_published: u64,
    /// Why it ended: `source ended`, `shutdown` or an error.
    pub reason: String,
}

/// A ground station's acknowledgement of an [`EndOfFlight`]: it holds every raw frame and
/// estimate of the flight (or has counted the lost ones), so the node may stop serving its
/// caches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EndAck {
    /// Schema version ([`PROTOCOL_VERSION`]).
    pub v: u32,
    /// The flight acknowledged.
    pub flight: FlightId,
    /// Raw frames the station received.
    pub frames_received: u64,
    /// Raw frames it counted lost for good.
    pub frames_missed: u64,
    /// Estimates it received.
    pub estimates_received: u64,
    /// Estimates it counted lost for good (absent from messages of stations before it was
    /// counted: 0).
    #[serde(default)]
    pub estimates_missed: u64,
    /// The station's id of this acknowledgement (random, the same each time it is sent
    /// again after an answer was lost): a node counts each id once. Absent from stations
    /// before it: each one counted.
    #[serde(default)]
    pub ack_id: Option<u64>,
}

/// A message of this module: its name (for errors) and its version field.
pub trait Message: Serialize + DeserializeOwned {
    /// Name in error messages.
    const WHAT: &'static str;
    /// The `v` it carries.
    fn version(&self) -> u32;
}

macro_rules! message {
    ($t:ty, $what:literal) => {
        impl Message for $t {
            const WHAT: &'static str = $what;
            fn version(&self) -> u32 {
                self.v
            }
        }
    };
}
message!(Status, "status");
message!(NodeDescription, "node description");
message!(RestartRequest, "restart request");
message!(RestartReply, "restart reply");
message!(ControlErrorReply, "control error");
message!(EndOfFlight, "end of flight");
message!(EndAck, "end-of-flight acknowledgement");

/// Encodes a message as JSON.
pub fn encode<M: Message>(m: &M) -> Vec<u8> {
    // the messages hold strings, numbers and maps with string keys: serialisation cannot fail
    serde_json::to_vec(m).unwrap_or_default()
}

/// Decodes and checks a message: size, version, fields.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, ProtocolError> {
    let what = M::WHAT;
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(ProtocolError::TooLarge {
            what,
            len: bytes.len(),
        });
    }
    let malformed = |e: serde_json::Error| ProtocolError::Malformed {
        what,
        detail: e.to_string(),
    };
    // the version first, so that another version is named as such, not as bad fields
    let raw: serde_json::Value = serde_json::from_slice(bytes).map_err(malformed)?;
    let got = raw.get("v").and_then(|v| v.as_u64()).unwrap_or(0);
    if got != u64::from(PROTOCOL_VERSION) {
        return Err(ProtocolError::Version { what, got });
    }
    let m: M = serde_json::from_value(raw).map_err(malformed)?;
    debug_assert_eq!(m.version(), PROTOCOL_VERSION);
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn description() -> NodeDescription {
        let ac = crate::aircraft::Aircraft::builtin("x8").unwrap();
        NodeDescription {
            v: PROTOCOL_VERSION,
            flight: FlightId::new(1_700_000_000, 0xabc),
            has_controls: true,
            aircraft: AircraftInfo {
                model: Some(ac),
                mass_kg: Some(3.4),
                wing_area_m2: Some(0.75),
                wing_span_m: Some(2.1),
                rho_kgm3: 1.2,
            },
            // as fast as possible: infinity, which JSON carries as null
            node: NodeConfig {
                speed: f64::INFINITY,
                ..NodeConfig::new("uav-1")
            },
            estimators: [("wenz2016".to_string(), "q0 1e-4".to_string())].into(),
            skipped: BTreeMap::new(),
        }
    }

    #[test]
    fn messages_round_trip_exactly() {
        let d = description();
        assert_eq!(decode::<NodeDescription>(&encode(&d)).unwrap(), d);
        let e = ControlErrorReply {
            v: PROTOCOL_VERSION,
            error: ControlError::UnknownEstimator {
                name: "kalman9".into(),
                running: vec!["wenz2016".into()],
            },
        };
        let bytes = encode(&e);
        assert!(String::from_utf8_lossy(&bytes).contains("\"error\":\"unknown_estimator\""));
        assert_eq!(decode::<ControlErrorReply>(&bytes).unwrap(), e);
        let end = EndOfFlight {
            v: PROTOCOL_VERSION,
            vehicle: "uav-1".into(),
            flight: FlightId::new(1, 2),
            t_s: 40.0,
            frames_published: 2000,
            estimates_published: 2800,
            reason: "source ended".into(),
        };
        assert_eq!(decode::<EndOfFlight>(&encode(&end)).unwrap(), end);
    }

    #[test]
    fn bad_messages_are_refused_by_name() {
        let mut j: serde_json::Value = serde_json::to_value(description()).unwrap();
        j["v"] = 1.into();
        let old = serde_json::to_vec(&j).unwrap();
        assert_eq!(
            decode::<NodeDescription>(&old).unwrap_err(),
            ProtocolError::Version {
                what: "node description",
                got: 1
            }
        );
        let e = decode::<Status>(b"{\"v\": 2, \"vehicle\": 3}").unwrap_err();
        assert!(
            matches!(e, ProtocolError::Malformed { what: "status", .. }),
            "{e}"
        );
        assert!(matches!(
            decode::<Status>(b"\xff\xfe"),
            Err(ProtocolError::Malformed { .. })
        ));
        let big = vec![b' '; MAX_MESSAGE_BYTES + 1];
        assert!(matches!(
            decode::<EndOfFlight>(&big),
            Err(ProtocolError::TooLarge { .. })
        ));
    }
}
