//! Autopilot logs: PX4 ULog and ArduPilot DataFlash, decoded and mapped to flight-log rows.
//!
//! - [`ulog`] and [`dataflash`] decode the two binary formats into time series of the
//!   messages asked for ([`Want`]), nothing else kept;
//! - [`px4`] and [`ardupilot`] map those series to [`Row`](crate::flightlog::Row)s of the
//!   CSV v1 format (IMU-rate rows, attitude held, GNSS and pitot on their own samples);
//! - [`detect`] tells the formats apart by their first bytes, never by the file name.
//!
//! Our own decoders, not a crate's: the crates that exist (px4-ulog 0.6, yule_log 0.4,
//! ardupilot-binlog 0.2) panic on short or crafted messages, allocate from length fields or
//! drop a truncated message silently. Here every length is checked against the message it
//! is in, nesting is capped, and what could not be read is counted in
//! [`Decoded::warnings`].

pub mod ardupilot;
mod controls;
pub mod dataflash;
pub mod px4;
mod rows;
pub mod ulog;

#[cfg(test)]
mod tests;

use std::collections::BTreeMap;

pub use controls::{servo_demands, Servo, ServoMap};
pub use rows::{euler_from_quaternion, Mapped, RowBuilder};

/// The largest log file read, bytes: the whole file is held in memory while decoding.
pub const MAX_FILE_BYTES: u64 = 2 << 30;

/// Most entries kept of a log's info and parameter messages (each).
pub const MAX_KEYS: usize = 50_000;

/// Most samples kept of one message (topic and instance): 5.5 h of a 200 Hz IMU. Its rows
/// take about 0.5 kB each in memory; samples beyond are counted in the warnings.
pub const MAX_SAMPLES: usize = 4_000_000;

/// Full-scale control-surface deflections: an autopilot's normalised demand of 1 is this
/// deflection. No log carries them (servo throws are set mechanically), so the user gives
/// them; without them the surfaces are not mapped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceThrows {
    /// Aileron, rad.
    pub aileron_rad: f64,
    /// Elevator, rad.
    pub elevator_rad: f64,
    /// Rudder, rad (0: the aircraft has none).
    pub rudder_rad: f64,
}

impl SurfaceThrows {
    /// Aileron, elevator and rudder deflections (rad, Beard & McLain's signs: a positive
    /// elevator pitches the nose down, a positive rudder yaws it left) of an autopilot's
    /// roll, pitch and yaw demands (-1 to 1, positive right wing down, nose up, nose right).
    pub fn surfaces(&self, demands: [f64; 3]) -> [f64; 3] {
        // (+ 0.0: a zero demand is 0, not -0, in a CSV)
        [
            demands[0] * self.aileron_rad + 0.0,
            -demands[1] * self.elevator_rad + 0.0,
            -demands[2] * self.rudder_rad + 0.0,
        ]
    }
}

impl std::str::FromStr for SurfaceThrows {
    type Err = String;

    /// `AILERON,ELEVATOR,RUDDER` in degrees, each 0 to 90 (aileron and elevator above 0).
    fn from_str(s: &str) -> Result<Self, String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| {
                format!("surface throws '{s}': {e} (AILERON,ELEVATOR,RUDDER in degrees)")
            })?;
        let ok = |x: f64, zero: bool| x.is_finite() && x <= 90.0 && (x > 0.0 || zero && x == 0.0);
        match v[..] {
            [a, e, r] if ok(a, false) && ok(e, false) && ok(r, true) => Ok(Self {
                aileron_rad: a.to_radians(),
                elevator_rad: e.to_radians(),
                rudder_rad: r.to_radians(),
            }),
            _ => Err(format!(
                "surface throws '{s}': three degrees AILERON,ELEVATOR,RUDDER, each 0 to 90 \
                 (aileron and elevator above 0)"
            )),
        }
    }
}

/// How a decoded log becomes rows.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MapOptions {
    /// Keep the autopilot's wind estimate as the extra columns `ref_wind_n_mps`, `_e_mps`.
    pub keep_ref_wind: bool,
    /// Map the control demands to surface deflections with these throws.
    pub surface_throws: Option<SurfaceThrows>,
}

/// The formats a log file can be in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Our CSV v1 (plain or gzip).
    Csv,
    /// PX4 ULog.
    ULog,
    /// ArduPilot DataFlash (binary `.bin`).
    DataFlash,
}

impl Format {
    /// Name for messages.
    pub fn name(self) -> &'static str {
        match self {
            Format::Csv => "CSV v1",
            Format::ULog => "PX4 ULog",
            Format::DataFlash => "ArduPilot DataFlash",
        }
    }
}

/// The format of a file from its first bytes: ULog's magic, DataFlash's message header with
/// a FMT message, anything else is taken as CSV (whose reader says what is wrong with it).
pub fn detect(head: &[u8]) -> Format {
    if ulog::is_ulog(head) {
        Format::ULog
    } else if dataflash::is_dataflash(head) {
        Format::DataFlash
    } else {
        Format::Csv
    }
}

/// A decoding error: the format, the byte offset and what was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AplogError {
    /// The bytes are not a valid log of the format.
    #[error("{format} at byte {offset}: {what}")]
    Decode {
        /// Format name.
        format: &'static str,
        /// Offset of the problem in the file.
        offset: u64,
        /// What was wrong.
        what: String,
    },
    /// The log decodes but lacks what a flight-log row needs.
    #[error("{format}: {what}")]
    Mapping {
        /// Format name.
        format: &'static str,
        /// What is missing or wrong.
        what: String,
    },
}

/// The messages (topics) to decode and their fields: everything else is skipped.
#[derive(Debug, Clone, Default)]
pub struct Want {
    topics: BTreeMap<String, Vec<String>>,
}

impl Want {
    /// Asks for `fields` of the message named `topic` (fields it lacks are left out).
    pub fn add(mut self, topic: &str, fields: &[&str]) -> Self {
        let e = self.topics.entry(topic.to_string()).or_default();
        e.extend(fields.iter().map(|f| f.to_string()));
        self
    }

    fn fields(&self, topic: &str) -> Option<&[String]> {
        self.topics.get(topic).map(Vec::as_slice)
    }
}

/// One message's samples: times and the values of the fields asked for.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Sample times, microseconds (the log's own clock).
    pub t_us: Vec<u64>,
    /// The fields present, in the order asked for.
    pub fields: Vec<String>,
    /// Per field (same order), one value per sample.
    pub values: Vec<Vec<f64>>,
}

impl Series {
    /// The samples of a field, if the message has it.
    pub fn field(&self, name: &str) -> Option<&[f64]> {
        let i = self.fields.iter().position(|f| f == name)?;
        self.values.get(i).map(Vec::as_slice)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_us.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.t_us.is_empty()
    }
}

/// A decoded log: the asked-for series by (message name, instance), info, parameters and
/// what could not be read.
#[derive(Debug, Clone, Default)]
pub struct Decoded {
    /// Series by (name, instance): ULog's multi id, DataFlash's instance column or 0.
    pub series: BTreeMap<(String, u8), Series>,
    /// Info key-values (ULog info messages; DataFlash MSG texts as `msg[i]`).
    pub info: BTreeMap<String, String>,
    /// Parameters (their last value).
    pub params: BTreeMap<String, f64>,
    /// DataFlash: each message's field units as its FMTU declares them (ArduPilot's unit
    /// characters, e.g. `o` m/s/s, `E` rad/s, `d` degrees), by message name and field.
    pub units: BTreeMap<String, BTreeMap<String, char>>,
    /// Everything not read or read only in part, one line per kind with its count.
    pub warnings: Vec<String>,
}

impl Decoded {
    /// A series by name and instance.
    pub fn get(&self, name: &str, instance: u8) -> Option<&Series> {
        self.series.get(&(name.to_string(), instance))
    }

    fn put_info(&mut self, key: String, value: String, dropped: &mut u64) {
        if self.info.len() < MAX_KEYS || self.info.contains_key(&key) {
            self.info.insert(key, value);
        } else {
            *dropped += 1;
        }
    }

    fn put_param(&mut self, key: String, value: f64, dropped: &mut u64) {
        if self.params.len() < MAX_KEYS || self.params.contains_key(&key) {
            self.params.insert(key, value);
        } else {
            *dropped += 1;
        }
    }
}

/// Counts of what a decoder skipped, turned into warnings.
#[derive(Debug, Default)]
struct Skipped(BTreeMap<&'static str, u64>);

impl Skipped {
    fn add(&mut self, what: &'static str, n: u64) {
        if n > 0 {
            *self.0.entry(what).or_default() += n;
        }
    }

    fn into_warnings(self, format: &str) -> Vec<String> {
        self.0
            .into_iter()
            .map(|(what, n)| format!("{format}: {n} {what}"))
            .collect()
    }
}
