//! The flight-log CSV format, version 1 (`airdata-flightlog-csv/1`): a streaming reader and
//! a writer.
//!
//! The format is specified in `shared/spec/flightlog-csv.md` of the reference material:
//! `# key = value` metadata lines, one header row, one row per IMU sample; SI units, NED
//! world frame, FRD body frame. The reader holds one row at a time, so a one-hour 200 Hz log
//! needs no more memory than a short one.
//!
//! Bad input stops the reader at the first fatal problem with the file, line and column
//! ([`LogError`]): a missing required column, a non-numeric cell, NaN or infinity in a
//! required column, time not increasing, a partly filled GNSS triple. Nothing is filled,
//! interpolated or dropped. Unknown columns are ignored with one warning naming them
//! ([`FlightLogReader::warnings`]), unless the caller asks to keep them
//! ([`ReaderOptions::keep`]).
//!
//! Besides the columns of the spec this project writes a *truth extension* in simulated
//! logs, used only by tests and evaluation: `true_vn_mps`, `true_ve_mps`, `true_vd_mps`
//! (ground velocity, NED), `true_roll_rad`, `true_pitch_rad`, `true_yaw_rad` (attitude) and
//! `true_alt_m`. They are what the truth angles are rebuilt from. `true_rpm` is the
//! propeller's speed, `true_pitot_state` the pitot's health (0 healthy, else the failure's
//! position in the spec's table of sensor failures, 1-based:
//! [`crate::sim::pitot_failure::PitotState`]).

mod any;
#[cfg(test)]
mod tests;
mod writer;

pub use any::AnyLog;
pub use writer::{ColumnSet, FlightLogWriter};

use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::path::Path;

/// The value of the required first metadata line.
pub const FORMAT_ID: &str = "airdata-flightlog-csv/1";

/// Number of columns the reader knows.
pub const N_COLUMNS: usize = 41;

/// Every known column, in the order the writer emits them.
pub const COLUMN_NAMES: [&str; N_COLUMNS] = [
    // required
    "t_s",
    "acc_x_mps2",
    "acc_y_mps2",
    "acc_z_mps2",
    "gyro_x_radps",
    "gyro_y_radps",
    "gyro_z_radps",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "alt_m",
    // sparse
    "gnss_vn_mps",
    "gnss_ve_mps",
    "gnss_vd_mps",
    "pitot_mps",
    // optional
    "baro_pa",
    "temp_k",
    "rho_kgm3",
    "aileron_rad",
    "elevator_rad",
    "rudder_rad",
    "throttle",
    "rpm",
    // truth (spec)
    "true_alpha_rad",
    "true_beta_rad",
    "true_airspeed_mps",
    "true_wind_n_mps",
    "true_wind_e_mps",
    "true_wind_d_mps",
    "true_wind_steady_n_mps",
    "true_wind_steady_e_mps",
    "true_wind_steady_d_mps",
    // truth extension (this project)
    "true_vn_mps",
    "true_ve_mps",
    "true_vd_mps",
    "true_roll_rad",
    "true_pitch_rad",
    "true_yaw_rad",
    "true_alt_m",
    "true_rpm",
    "true_pitot_state",
];

const N_REQUIRED: usize = 11;
const GNSS: usize = 11;
const PITOT: usize = 14;
const BARO: usize = 15;
const TRUTH: usize = 23;
const TRUTH_EXT: usize = 32;
const PITOT_STATE: usize = 40;
/// Column groups that are filled all together or not at all, in the header and in a row.
const GROUPS: [(usize, usize); 5] = [(GNSS, 3), (26, 3), (29, 3), (32, 3), (35, 3)];

/// Where a problem is and what it is.
#[derive(Debug, thiserror::Error)]
#[error("{file}{}: {kind}", location(*.line, .column.as_deref()))]
pub struct LogError {
    /// File name (or a label for a stream).
    pub file: String,
    /// 1-based line number, when the problem is on a line.
    pub line: Option<u64>,
    /// Column name, when the problem is in a cell.
    pub column: Option<String>,
    /// What is wrong.
    pub kind: LogErrorKind,
}

fn location(line: Option<u64>, column: Option<&str>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!(":{l}: column '{c}'"),
        (Some(l), None) => format!(":{l}"),
        (None, Some(c)) => format!(": column '{c}'"),
        (None, None) => String::new(),
    }
}

/// The kinds of fatal problems.
#[derive(Debug, thiserror::Error)]
pub enum LogErrorKind {
    /// Reading failed.
    #[error("cannot read: {0}")]
    Io(#[from] io::Error),
    /// The file is empty or has no header.
    #[error("no header row")]
    NoHeader,
    /// The first line is not `# format = airdata-flightlog-csv/1`.
    #[error("first line must be '# format = {FORMAT_ID}', found '{0}'")]
    MissingFormat(String),
    /// Another format or version.
    #[error("unsupported format '{0}' (this reader reads {FORMAT_ID})")]
    UnsupportedFormat(String),
    /// A metadata line is not `# key = value`, or a known key has a bad value.
    #[error("bad metadata: {0}")]
    BadMetadata(String),
    /// A required column is not in the header.
    #[error("missing required column")]
    MissingColumn,
    /// A column name appears twice.
    #[error("duplicate column")]
    DuplicateColumn,
    /// Part of a group (e.g. gnss_vn/ve/vd) is in the header but not all of it.
    #[error("incomplete column group: {0}")]
    IncompleteGroup(String),
    /// A row has another number of cells than the header.
    #[error("row has {found} cells, header has {expected}")]
    WrongCellCount {
        /// Header width.
        expected: usize,
        /// Row width.
        found: usize,
    },
    /// A cell does not parse as a number.
    #[error("non-numeric cell '{0}'")]
    NonNumeric(String),
    /// A required column has an empty cell.
    #[error("empty cell in a required column")]
    EmptyRequired,
    /// NaN or infinity in a required column.
    #[error("value {0} is not finite in a required column")]
    NonFinite(f64),
    /// t_s does not increase strictly.
    #[error("time not increasing: {t_s} s after {previous_t_s} s")]
    TimeNotIncreasing {
        /// The previous row's time.
        previous_t_s: f64,
        /// This row's time.
        t_s: f64,
    },
    /// A group (e.g. GNSS velocity) is only partly filled on a row.
    #[error("partly filled group {0}: fill all of its cells or none")]
    PartialGroup(String),
    /// The CSV layer failed (e.g. invalid UTF-8).
    #[error("{0}")]
    Csv(String),
    /// A PX4 or ArduPilot log that does not decode or lacks what a row needs.
    #[error("{0}")]
    Autopilot(#[from] crate::aplog::AplogError),
    /// A `true_pitot_state` that is no state's code.
    #[error("{0} is not a pitot state (an integer 0-5)")]
    BadPitotState(f64),
    /// The file is larger than a binary log is read.
    #[error("larger than {0} bytes (binary logs are read whole)")]
    TooLarge(u64),
}

/// Metadata from the `# key = value` lines.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Metadata {
    /// Vehicle id.
    pub vehicle: Option<String>,
    /// Name of an aircraft parameter set.
    pub aircraft: Option<String>,
    /// Mass, kg.
    pub mass_kg: Option<f64>,
    /// Wing area, m^2.
    pub wing_area_m2: Option<f64>,
    /// Wing span, m.
    pub wing_span_m: Option<f64>,
    /// Mean chord, m.
    pub mean_chord_m: Option<f64>,
    /// Air density when there are no baro/temperature columns, kg/m^3.
    pub rho_kgm3: Option<f64>,
    /// Stall angle of attack, rad.
    pub alpha_stall_rad: Option<f64>,
    /// Free text: simulator, importer, ...
    pub source: Option<String>,
    /// Unknown keys, kept in file order.
    pub other: Vec<(String, String)>,
}

impl Metadata {
    /// The value of a key this reader does not know (in [`Metadata::other`]), the first
    /// if the file repeats it.
    pub fn other_value(&self, key: &str) -> Option<&str> {
        self.other
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    fn set(&mut self, key: &str, value: &str) -> Result<(), String> {
        let num = |v: &str| -> Result<Option<f64>, String> {
            match v.parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(Some(x)),
                _ => Err(format!("'{key}' must be a positive number, got '{v}'")),
            }
        };
        match key {
            "format" => {}
            "vehicle" => self.vehicle = Some(value.to_string()),
            "aircraft" => self.aircraft = Some(value.to_string()),
            "source" => self.source = Some(value.to_string()),
            "mass_kg" => self.mass_kg = num(value)?,
            "wing_area_m2" => self.wing_area_m2 = num(value)?,
            "wing_span_m" => self.wing_span_m = num(value)?,
            "mean_chord_m" => self.mean_chord_m = num(value)?,
            "rho_kgm3" => self.rho_kgm3 = num(value)?,
            "alpha_stall_rad" => self.alpha_stall_rad = num(value)?,
            _ => self.other.push((key.to_string(), value.to_string())),
        }
        Ok(())
    }

    fn lines(&self) -> Vec<(String, String)> {
        let mut out = vec![("format".to_string(), FORMAT_ID.to_string())];
        let mut s = |k: &str, v: &Option<String>| {
            if let Some(v) = v {
                out.push((k.to_string(), v.clone()));
            }
        };
        s("vehicle", &self.vehicle);
        s("aircraft", &self.aircraft);
        s("source", &self.source);
        for (k, v) in [
            ("mass_kg", self.mass_kg),
            ("wing_area_m2", self.wing_area_m2),
            ("wing_span_m", self.wing_span_m),
            ("mean_chord_m", self.mean_chord_m),
            ("rho_kgm3", self.rho_kgm3),
            ("alpha_stall_rad", self.alpha_stall_rad),
        ] {
            if let Some(v) = v {
                out.push((k.to_string(), format!("{v}")));
            }
        }
        out.extend(self.other.iter().cloned());
        out
    }
}

/// Truth columns: only in simulated or instrumented data, never read by an estimator.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Truth {
    /// Angle of attack, rad.
    pub alpha_rad: Option<f64>,
    /// Sideslip, rad.
    pub beta_rad: Option<f64>,
    /// Airspeed, m/s.
    pub airspeed_mps: Option<f64>,
    /// Total wind (steady + turbulence), NED, m/s: the air mass's velocity over ground.
    pub wind_ned_mps: Option<[f64; 3]>,
    /// Steady part of the wind, NED, m/s.
    pub wind_steady_ned_mps: Option<[f64; 3]>,
    /// Extension: ground velocity, NED, m/s.
    pub vel_ned_mps: Option<[f64; 3]>,
    /// Extension: attitude (roll, pitch, yaw), rad.
    pub euler_rad: Option<[f64; 3]>,
    /// Extension: height above ground, m.
    pub alt_m: Option<f64>,
    /// Extension: propeller speed, rev/min.
    pub rpm: Option<f64>,
    /// Extension: the pitot's state code (0 healthy, else the failure's, 1-5).
    pub pitot_state: Option<u8>,
}

/// One sample: required IMU/attitude/altitude values and whatever else is on the row.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Row {
    /// Time since start of log, s.
    pub t_s: f64,
    /// Accelerometer specific force, body FRD, m/s^2.
    pub acc_body_mps2: [f64; 3],
    /// Body rates p, q, r, rad/s.
    pub gyro_body_radps: [f64; 3],
    /// AHRS attitude (roll, pitch, yaw), rad.
    pub euler_rad: [f64; 3],
    /// Height above ground, m.
    pub alt_m: f64,
    /// GNSS velocity over ground, NED, m/s, when a new sample exists.
    pub gnss_vel_ned_mps: Option<[f64; 3]>,
    /// Pitot airspeed along body x (u_r^m), m/s, when a new sample exists.
    pub pitot_mps: Option<f64>,
    /// Static pressure, Pa.
    pub baro_pa: Option<f64>,
    /// Outside air temperature, K.
    pub temp_k: Option<f64>,
    /// Air density, kg/m^3.
    pub rho_kgm3: Option<f64>,
    /// Aileron deflection, rad.
    pub aileron_rad: Option<f64>,
    /// Elevator deflection, rad.
    pub elevator_rad: Option<f64>,
    /// Rudder deflection, rad.
    pub rudder_rad: Option<f64>,
    /// Throttle command, 0..1.
    pub throttle: Option<f64>,
    /// Propeller speed, rev/min.
    pub rpm: Option<f64>,
    /// Truth, where known.
    pub truth: Truth,
    /// Extra columns the caller asked to keep, in [`FlightLogReader::extra_names`] order.
    pub extra: Vec<Option<f64>>,
}

fn tri(c: &[Option<f64>], i: usize) -> Option<[f64; 3]> {
    match (c[i], c[i + 1], c[i + 2]) {
        (Some(a), Some(b), Some(d)) => Some([a, b, d]),
        _ => None,
    }
}

impl Row {
    fn from_cells(c: &[Option<f64>; N_COLUMNS], extra: Vec<Option<f64>>) -> Self {
        let r = |i: usize| c[i].unwrap_or(f64::NAN);
        Row {
            t_s: r(0),
            acc_body_mps2: [r(1), r(2), r(3)],
            gyro_body_radps: [r(4), r(5), r(6)],
            euler_rad: [r(7), r(8), r(9)],
            alt_m: r(10),
            gnss_vel_ned_mps: tri(c, GNSS),
            pitot_mps: c[PITOT],
            baro_pa: c[BARO],
            temp_k: c[16],
            rho_kgm3: c[17],
            aileron_rad: c[18],
            elevator_rad: c[19],
            rudder_rad: c[20],
            throttle: c[21],
            rpm: c[22],
            truth: Truth {
                alpha_rad: c[TRUTH],
                beta_rad: c[24],
                airspeed_mps: c[25],
                wind_ned_mps: tri(c, 26),
                wind_steady_ned_mps: tri(c, 29),
                vel_ned_mps: tri(c, TRUTH_EXT),
                euler_rad: tri(c, 35),
                alt_m: c[38],
                rpm: c[39],
                pitot_state: c[PITOT_STATE].map(|v| v as u8),
            },
            extra,
        }
    }

    /// The row's values in [`COLUMN_NAMES`] order.
    pub fn to_cells(&self) -> [Option<f64>; N_COLUMNS] {
        let mut c = [None; N_COLUMNS];
        c[0] = Some(self.t_s);
        for k in 0..3 {
            c[1 + k] = Some(self.acc_body_mps2[k]);
            c[4 + k] = Some(self.gyro_body_radps[k]);
            c[7 + k] = Some(self.euler_rad[k]);
        }
        c[10] = Some(self.alt_m);
        let put3 = |c: &mut [Option<f64>; N_COLUMNS], i: usize, v: Option<[f64; 3]>| {
            if let Some(v) = v {
                c[i] = Some(v[0]);
                c[i + 1] = Some(v[1]);
                c[i + 2] = Some(v[2]);
            }
        };
        put3(&mut c, GNSS, self.gnss_vel_ned_mps);
        c[PITOT] = self.pitot_mps;
        c[BARO] = self.baro_pa;
        c[16] = self.temp_k;
        c[17] = self.rho_kgm3;
        c[18] = self.aileron_rad;
        c[19] = self.elevator_rad;
        c[20] = self.rudder_rad;
        c[21] = self.throttle;
        c[22] = self.rpm;
        let t = &self.truth;
        c[TRUTH] = t.alpha_rad;
        c[24] = t.beta_rad;
        c[25] = t.airspeed_mps;
        put3(&mut c, 26, t.wind_ned_mps);
        put3(&mut c, 29, t.wind_steady_ned_mps);
        put3(&mut c, TRUTH_EXT, t.vel_ned_mps);
        put3(&mut c, 35, t.euler_rad);
        c[38] = t.alt_m;
        c[39] = t.rpm;
        c[PITOT_STATE] = t.pitot_state.map(f64::from);
        c
    }
}

/// Options for [`FlightLogReader`].
#[derive(Debug, Clone, Default)]
pub struct ReaderOptions {
    /// Unknown columns to keep (parsed as numbers, empty = no sample) instead of ignoring.
    pub keep: Vec<String>,
    /// Autopilot logs: map the control demands to surface deflections with these throws
    /// (a CSV has its surfaces in radians already).
    pub surface_throws: Option<crate::aplog::SurfaceThrows>,
}

/// A streaming reader: an iterator of rows that stops at the first error.
#[derive(Debug)]
pub struct FlightLogReader<R: Read> {
    file: String,
    metadata: Metadata,
    header_line: u64,
    index: [Option<usize>; N_COLUMNS],
    width: usize,
    extra_names: Vec<String>,
    extra_index: Vec<usize>,
    warnings: Vec<String>,
    csv: csv::Reader<R>,
    record: csv::StringRecord,
    previous_t_s: Option<f64>,
    failed: bool,
}

/// The bytes of a log file as the reader sees them: the file itself, or its decompression
/// when the file starts with gzip's magic bytes (`1f 8b`), so `flight.csv.gz` reads like
/// `flight.csv`. Told apart by content, not by the file name.
pub struct LogBytes {
    inner: Box<dyn Read + Send>,
    gzip: bool,
}

impl LogBytes {
    /// Opens a file, looking at its first two bytes to tell gzip from plain text (without
    /// seeking: pipes work too).
    pub fn open(path: &Path) -> io::Result<Self> {
        let mut file = BufReader::new(File::open(path)?);
        let gzip = file.fill_buf()?.starts_with(&[0x1f, 0x8b]);
        let inner: Box<dyn Read + Send> = if gzip {
            Box::new(flate2::read::MultiGzDecoder::new(file))
        } else {
            Box::new(file)
        };
        Ok(Self { inner, gzip })
    }
}

impl Read for LogBytes {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.inner.read(buf)
    }
}

impl std::fmt::Debug for LogBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogBytes")
            .field("gzip", &self.gzip)
            .finish()
    }
}

impl FlightLogReader<BufReader<LogBytes>> {
    /// Opens a file (plain or gzip-compressed CSV) and reads its metadata and header.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, LogError> {
        Self::open_with(path, ReaderOptions::default())
    }

    /// Opens a file with options.
    pub fn open_with(path: impl AsRef<Path>, options: ReaderOptions) -> Result<Self, LogError> {
        let path = path.as_ref();
        let label = path.display().to_string();
        let bytes = LogBytes::open(path).map_err(|e| LogError {
            file: label.clone(),
            line: None,
            column: None,
            kind: LogErrorKind::Io(e),
        })?;
        FlightLogReader::new(BufReader::new(bytes), &label, options)
    }
}

impl<R: BufRead> FlightLogReader<R> {
    /// Reads metadata and header from a stream; `label` names it in errors.
    pub fn new(mut input: R, label: &str, options: ReaderOptions) -> Result<Self, LogError> {
        let err = |line: Option<u64>, column: Option<String>, kind| LogError {
            file: label.to_string(),
            line,
            column,
            kind,
        };
        let mut metadata = Metadata::default();
        let mut line_no = 0u64;
        let mut buf = String::new();
        let header = loop {
            buf.clear();
            let n = input
                .read_line(&mut buf)
                .map_err(|e| err(Some(line_no + 1), None, LogErrorKind::Io(e)))?;
            if n == 0 {
                return Err(err(Some(line_no + 1), None, LogErrorKind::NoHeader));
            }
            line_no += 1;
            let text = buf
                .trim_start_matches('\u{feff}')
                .trim_end_matches(['\n', '\r']);
            if line_no == 1 {
                let ok = text
                    .strip_prefix('#')
                    .and_then(|t| t.split_once('='))
                    .filter(|(k, _)| k.trim() == "format");
                match ok {
                    None => {
                        return Err(err(
                            Some(1),
                            None,
                            LogErrorKind::MissingFormat(text.to_string()),
                        ))
                    }
                    Some((_, v)) if v.trim() != FORMAT_ID => {
                        return Err(err(
                            Some(1),
                            None,
                            LogErrorKind::UnsupportedFormat(v.trim().to_string()),
                        ))
                    }
                    Some(_) => continue,
                }
            }
            if let Some(meta) = text.strip_prefix('#') {
                let (k, v) = meta.split_once('=').ok_or_else(|| {
                    err(
                        Some(line_no),
                        None,
                        LogErrorKind::BadMetadata(format!(
                            "expected '# key = value', found '{text}'"
                        )),
                    )
                })?;
                metadata
                    .set(k.trim(), v.trim())
                    .map_err(|m| err(Some(line_no), None, LogErrorKind::BadMetadata(m)))?;
                continue;
            }
            break text.to_string();
        };
        let header_line = line_no;
        let names: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
        let mut index = [None; N_COLUMNS];
        let mut unknown = Vec::new();
        let mut extra_names = Vec::new();
        let mut extra_index = Vec::new();
        for (i, name) in names.iter().enumerate() {
            if names[..i].contains(name) {
                return Err(err(
                    Some(header_line),
                    Some(name.clone()),
                    LogErrorKind::DuplicateColumn,
                ));
            }
            if let Some(k) = COLUMN_NAMES.iter().position(|c| c == name) {
                index[k] = Some(i);
            } else if options.keep.contains(name) {
                extra_names.push(name.clone());
                extra_index.push(i);
            } else {
                unknown.push(name.clone());
            }
        }
        for (k, name) in COLUMN_NAMES.iter().enumerate().take(N_REQUIRED) {
            if index[k].is_none() {
                return Err(err(
                    Some(header_line),
                    Some(name.to_string()),
                    LogErrorKind::MissingColumn,
                ));
            }
        }
        for (start, len) in GROUPS {
            let present = (start..start + len).filter(|&k| index[k].is_some()).count();
            if present != 0 && present != len {
                return Err(err(
                    Some(header_line),
                    None,
                    LogErrorKind::IncompleteGroup(COLUMN_NAMES[start..start + len].join(", ")),
                ));
            }
        }
        let mut warnings = Vec::new();
        if !unknown.is_empty() {
            warnings.push(format!(
                "{label}: ignoring unknown column(s): {}",
                unknown.join(", ")
            ));
        }
        let csv = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(input);
        Ok(Self {
            file: label.to_string(),
            metadata,
            header_line,
            index,
            width: names.len(),
            extra_names,
            extra_index,
            warnings,
            csv,
            record: csv::StringRecord::new(),
            previous_t_s: None,
            failed: false,
        })
    }
}

impl<R: Read> FlightLogReader<R> {
    /// The metadata lines.
    pub fn metadata(&self) -> &Metadata {
        &self.metadata
    }

    /// Warnings so far (unknown columns).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Whether a known column is in the header.
    pub fn has_column(&self, name: &str) -> bool {
        COLUMN_NAMES
            .iter()
            .position(|c| *c == name)
            .is_some_and(|k| self.index[k].is_some())
            || self.extra_names.iter().any(|n| n == name)
    }

    /// Names of the kept extra columns, in [`Row::extra`] order.
    pub fn extra_names(&self) -> &[String] {
        &self.extra_names
    }

    fn parse_record(&mut self) -> Result<Row, LogError> {
        let pos_line = self.record.position().map_or(0, |p| p.line());
        let line = self.header_line + pos_line;
        let err = |column: Option<usize>, kind| LogError {
            file: self.file.clone(),
            line: Some(line),
            column: column.map(|k| COLUMN_NAMES[k].to_string()),
            kind,
        };
        if self.record.len() != self.width {
            return Err(err(
                None,
                LogErrorKind::WrongCellCount {
                    expected: self.width,
                    found: self.record.len(),
                },
            ));
        }
        let mut cells = [None; N_COLUMNS];
        for (k, idx) in self.index.iter().enumerate() {
            let Some(i) = *idx else { continue };
            let text = self.record.get(i).unwrap_or("");
            if text.is_empty() {
                if k < N_REQUIRED {
                    return Err(err(Some(k), LogErrorKind::EmptyRequired));
                }
                continue;
            }
            let v: f64 = text
                .parse()
                .map_err(|_| err(Some(k), LogErrorKind::NonNumeric(text.to_string())))?;
            if k < N_REQUIRED && !v.is_finite() {
                return Err(err(Some(k), LogErrorKind::NonFinite(v)));
            }
            let last_code = (crate::sim::pitot_failure::PitotState::ALL.len() - 1) as f64;
            let state_ok = |v: f64| v.fract() == 0.0 && (0.0..=last_code).contains(&v);
            if k == PITOT_STATE && !state_ok(v) {
                return Err(err(Some(k), LogErrorKind::BadPitotState(v)));
            }
            cells[k] = Some(v);
        }
        for (start, len) in GROUPS {
            let filled = (start..start + len).filter(|&k| cells[k].is_some()).count();
            if filled != 0 && filled != len {
                let first_empty = (start..start + len).find(|&k| cells[k].is_none());
                return Err(err(
                    first_empty,
                    LogErrorKind::PartialGroup(COLUMN_NAMES[start..start + len].join(", ")),
                ));
            }
        }
        let mut extra = Vec::with_capacity(self.extra_index.len());
        for (name, &i) in self.extra_names.iter().zip(&self.extra_index) {
            let text = self.record.get(i).unwrap_or("");
            if text.is_empty() {
                extra.push(None);
            } else {
                let v = text.parse::<f64>().map_err(|_| LogError {
                    file: self.file.clone(),
                    line: Some(line),
                    column: Some(name.clone()),
                    kind: LogErrorKind::NonNumeric(text.to_string()),
                })?;
                extra.push(Some(v));
            }
        }
        let row = Row::from_cells(&cells, extra);
        if let Some(prev) = self.previous_t_s {
            if row.t_s <= prev {
                return Err(err(
                    Some(0),
                    LogErrorKind::TimeNotIncreasing {
                        previous_t_s: prev,
                        t_s: row.t_s,
                    },
                ));
            }
        }
        self.previous_t_s = Some(row.t_s);
        Ok(row)
    }
}

impl<R: Read> Iterator for FlightLogReader<R> {
    type Item = Result<Row, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let read = loop {
            let r = self.csv.read_record(&mut self.record);
            // a blank line (one empty cell, e.g. `""`) is not a row: skipped in a loop (a
            // recursion would overflow the stack on a file of many)
            let blank = self.record.len() == 1 && self.record.get(0) == Some("");
            if !(matches!(r, Ok(true)) && blank && self.width > 1) {
                break r;
            }
        };
        let result = match read {
            Ok(false) => return None,
            Ok(true) => self.parse_record(),
            Err(e) => {
                let line = e.position().map(|p| self.header_line + p.line());
                Err(LogError {
                    file: self.file.clone(),
                    line,
                    column: None,
                    kind: LogErrorKind::Csv(e.to_string()),
                })
            }
        };
        if result.is_err() {
            self.failed = true;
        }
        Some(result)
    }
}
