//! From an autopilot's sensor streams, each at its own rate, to flight-log rows.
//!
//! One row per IMU sample, as the CSV v1 format has it. Attitude, altitude, pressure,
//! density, temperature and the reference wind are the latest sample at or before the
//! row's time; GNSS velocity and the pitot are on the first row at or after their own
//! sample (a sample never appears twice). What could not go on a row is counted in the
//! warnings: IMU samples before the first attitude or altitude, IMU samples whose time does
//! not increase, sensor samples that arrived between the same two IMU samples as a later one.

use super::Series;
use crate::flightlog::{Metadata, Row};

/// A time series of `N` values, microseconds of the autopilot's clock.
pub type Samples<const N: usize> = Vec<(u64, [f64; N])>;

/// The streams a log gives, in SI units, NED/FRD, radians.
#[derive(Debug, Clone, Default)]
pub struct RowBuilder {
    /// IMU: specific force (m/s^2) and rates (rad/s), body FRD.
    pub imu: Samples<6>,
    /// Attitude: roll, pitch, yaw, rad.
    pub attitude: Samples<3>,
    /// Height above the start (or ground), m.
    pub alt_m: Samples<1>,
    /// GNSS velocity NED, m/s (3-D fixes only).
    pub gnss_vel_ned_mps: Samples<3>,
    /// Pitot (true) airspeed, m/s, before any scale the autopilot learns.
    pub pitot_mps: Samples<1>,
    /// Static pressure, Pa.
    pub baro_pa: Samples<1>,
    /// Outside air temperature, K.
    pub temp_k: Samples<1>,
    /// Air density, kg/m^3.
    pub rho_kgm3: Samples<1>,
    /// The autopilot's own wind estimate, N and E, m/s.
    pub ref_wind_ne_mps: Samples<2>,
    /// The autopilot's control demands, roll, pitch, yaw, -1 to 1 (its own convention:
    /// positive right wing down, nose up, nose right).
    pub demands: Samples<3>,
    /// Throttle demand, 0 to 1.
    pub throttle: Samples<1>,
}

/// Rows, metadata and warnings of a mapped log.
#[derive(Debug, Clone, Default)]
pub struct Mapped {
    /// The rows, time from the first row.
    pub rows: Vec<Row>,
    /// Metadata (source; no aircraft data: a log has none).
    pub metadata: Metadata,
    /// What was not mapped, and why.
    pub warnings: Vec<String>,
    /// Known columns that have values.
    pub columns: Vec<&'static str>,
    /// Extra columns kept (`ref_wind_n_mps`, `ref_wind_e_mps` when asked and logged).
    pub extra_names: Vec<String>,
    /// The log's time of the first row, microseconds.
    pub t0_us: u64,
}

/// Index of the latest sample at or before `t`, advancing `i` (samples sorted by time).
fn held<const N: usize>(s: &Samples<N>, i: &mut usize, t: u64) -> Option<[f64; N]> {
    while *i + 1 < s.len() && s[*i + 1].0 <= t {
        *i += 1;
    }
    s.get(*i).filter(|x| x.0 <= t).map(|x| x.1)
}

/// The last sample in `(after, t]`, advancing `i`; counts samples passed over.
fn fresh<const N: usize>(
    s: &Samples<N>,
    i: &mut usize,
    after: Option<u64>,
    t: u64,
    merged: &mut u64,
) -> Option<[f64; N]> {
    let mut last = None;
    while *i < s.len() && s[*i].0 <= t {
        if after.is_none_or(|a| s[*i].0 > a) {
            if last.is_some() {
                *merged += 1;
            }
            last = Some(s[*i].1);
        }
        *i += 1;
    }
    last
}

fn sort<const N: usize>(s: &mut Samples<N>, name: &str, warnings: &mut Vec<String>) {
    let before = s.len();
    s.retain(|x| x.1.iter().all(|v| v.is_finite()));
    if s.len() < before {
        let n = before - s.len();
        warnings.push(format!(
            "{n} {name} samples with a value not finite not used"
        ));
    }
    let unsorted = s.windows(2).filter(|w| w[1].0 < w[0].0).count();
    if unsorted > 0 {
        warnings.push(format!(
            "{unsorted} {name} samples out of time order (sorted by time)"
        ));
        s.sort_by_key(|x| x.0);
    }
}

impl RowBuilder {
    /// Builds the rows: the reference wind as extra columns if asked, the surfaces if their
    /// throws are given.
    pub fn build(mut self, options: super::MapOptions) -> Result<Mapped, String> {
        let mut w = Vec::new();
        sort(&mut self.attitude, "attitude", &mut w);
        sort(&mut self.alt_m, "altitude", &mut w);
        sort(&mut self.gnss_vel_ned_mps, "GNSS", &mut w);
        sort(&mut self.pitot_mps, "airspeed", &mut w);
        sort(&mut self.baro_pa, "pressure", &mut w);
        sort(&mut self.temp_k, "temperature", &mut w);
        sort(&mut self.rho_kgm3, "density", &mut w);
        sort(&mut self.ref_wind_ne_mps, "reference wind", &mut w);
        sort(&mut self.demands, "control demand", &mut w);
        sort(&mut self.throttle, "throttle", &mut w);
        let throws = options.surface_throws.filter(|_| !self.demands.is_empty());
        if options.surface_throws.is_none() && !self.demands.is_empty() {
            w.push(
                "control demands logged, but no surface throws given (--surface-throws-deg): \
                 no aileron, elevator or rudder column"
                    .into(),
            );
        }
        if self.imu.is_empty() {
            return Err("no IMU samples".into());
        }
        let (Some(a0), Some(h0)) = (self.attitude.first(), self.alt_m.first()) else {
            return Err(format!(
                "no {} samples",
                if self.attitude.is_empty() {
                    "attitude"
                } else {
                    "altitude"
                }
            ));
        };
        let start = a0.0.max(h0.0);
        let keep_ref = options.keep_ref_wind && !self.ref_wind_ne_mps.is_empty();
        let mut out = Mapped::default();
        let (mut before, mut not_increasing, mut merged, mut not_finite) = (0u64, 0, 0, 0);
        let mut ix = [0usize; 10];
        let mut prev: Option<u64> = None;
        let mut gnss_after = Some(start.saturating_sub(1));
        let mut pitot_after = gnss_after;
        for &(t, imu) in &self.imu {
            if t < start {
                before += 1;
                continue;
            }
            if prev.is_some_and(|p| t <= p) {
                not_increasing += 1;
                continue;
            }
            if prev.is_none() {
                out.t0_us = t;
            }
            let mut row = Row {
                t_s: (t - out.t0_us) as f64 * 1e-6,
                acc_body_mps2: [imu[0], imu[1], imu[2]],
                gyro_body_radps: [imu[3], imu[4], imu[5]],
                ..Row::default()
            };
            row.euler_rad = held(&self.attitude, &mut ix[0], t).unwrap_or_default();
            row.alt_m = held(&self.alt_m, &mut ix[1], t).map_or(0.0, |v| v[0]);
            row.baro_pa = held(&self.baro_pa, &mut ix[2], t).map(|v| v[0]);
            row.temp_k = held(&self.temp_k, &mut ix[3], t).map(|v| v[0]);
            row.rho_kgm3 = held(&self.rho_kgm3, &mut ix[4], t).map(|v| v[0]);
            row.gnss_vel_ned_mps = fresh(
                &self.gnss_vel_ned_mps,
                &mut ix[5],
                gnss_after,
                t,
                &mut merged,
            );
            gnss_after = None;
            row.pitot_mps =
                fresh(&self.pitot_mps, &mut ix[6], pitot_after, t, &mut merged).map(|v| v[0]);
            pitot_after = None;
            row.throttle = held(&self.throttle, &mut ix[8], t).map(|v| v[0]);
            if let Some(th) = &throws {
                let s = held(&self.demands, &mut ix[9], t).map(|d| th.surfaces(d));
                row.aileron_rad = s.map(|s| s[0]);
                row.elevator_rad = s.map(|s| s[1]);
                row.rudder_rad = s.map(|s| s[2]);
            }
            if keep_ref {
                let r = held(&self.ref_wind_ne_mps, &mut ix[7], t);
                row.extra = vec![r.map(|v| v[0]), r.map(|v| v[1])];
            }
            let required = row
                .acc_body_mps2
                .iter()
                .chain(&row.gyro_body_radps)
                .chain(&row.euler_rad);
            if !required.chain([&row.alt_m]).all(|v| v.is_finite()) {
                not_finite += 1;
                continue;
            }
            prev = Some(t);
            out.rows.push(row);
        }
        let counted = [
            (
                before,
                "IMU samples before the first attitude and altitude not written",
            ),
            (
                not_increasing,
                "IMU samples whose time does not increase not written",
            ),
            (
                not_finite,
                "IMU samples with a value (or held attitude) not finite not written",
            ),
            (
                merged,
                "GNSS or airspeed samples replaced by a later one before the next IMU sample",
            ),
        ];
        w.extend(
            counted
                .iter()
                .filter(|c| c.0 > 0)
                .map(|(n, what)| format!("{n} {what}")),
        );
        out.columns = self.columns(throws.is_some());
        if keep_ref {
            out.extra_names = vec!["ref_wind_n_mps".into(), "ref_wind_e_mps".into()];
        }
        out.warnings = w;
        Ok(out)
    }

    fn columns(&self, surfaces: bool) -> Vec<&'static str> {
        let mut c = vec![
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
        ];
        if !self.gnss_vel_ned_mps.is_empty() {
            c.extend(["gnss_vn_mps", "gnss_ve_mps", "gnss_vd_mps"]);
        }
        let optional = [
            (self.pitot_mps.is_empty(), "pitot_mps"),
            (self.baro_pa.is_empty(), "baro_pa"),
            (self.temp_k.is_empty(), "temp_k"),
            (self.rho_kgm3.is_empty(), "rho_kgm3"),
        ];
        c.extend(optional.iter().filter(|o| !o.0).map(|o| o.1));
        if surfaces {
            c.extend(["aileron_rad", "elevator_rad", "rudder_rad"]);
        }
        if !self.throttle.is_empty() {
            c.push("throttle");
        }
        c
    }
}

/// Roll, pitch, yaw (3-2-1) of a unit quaternion `[w, x, y, z]` rotating body FRD into NED.
pub fn euler_from_quaternion(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let n = (w * w + x * x + y * y + z * z).sqrt();
    let (w, x, y, z) = if n > 0.0 {
        (w / n, x / n, y / n, z / n)
    } else {
        (1.0, 0.0, 0.0, 0.0)
    };
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// Air density from static pressure and temperature (dry air), kg/m^3.
pub fn density(p_pa: f64, t_k: f64) -> f64 {
    p_pa / (287.053 * t_k)
}

/// ISA temperature at the pressure altitude of `p_pa`, K (troposphere).
pub fn isa_temperature(p_pa: f64) -> f64 {
    let h = 44_330.8 * (1.0 - (p_pa / 101_325.0).powf(0.190_263));
    288.15 - 0.0065 * h.clamp(-1000.0, 11_000.0)
}

/// `N` fields of a series as samples (None if the series has no samples or lacks a field:
/// a topic subscribed to but never published is missing too).
pub fn samples<const N: usize>(s: Option<&Series>, fields: [&str; N]) -> Option<Samples<N>> {
    let s = s.filter(|s| !s.is_empty())?;
    let cols: Vec<&[f64]> = fields.iter().map(|f| s.field(f)).collect::<Option<_>>()?;
    Some(
        s.t_us
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                (
                    t,
                    std::array::from_fn(|k| cols[k].get(i).copied().unwrap_or(f64::NAN)),
                )
            })
            .collect(),
    )
}

/// The rows of a decoded log: the decoder's and the mapping's `warnings` first, then the
/// row builder's; `source` names the log (text from the file: no control characters on a
/// metadata line).
pub fn finish(
    format: &'static str,
    b: RowBuilder,
    mut warnings: Vec<String>,
    options: super::MapOptions,
    source: &str,
) -> Result<Mapped, super::AplogError> {
    let mut m = b
        .build(options)
        .map_err(|what| super::AplogError::Mapping { format, what })?;
    warnings.append(&mut m.warnings);
    m.warnings = warnings;
    m.metadata.source = Some(source.chars().filter(|c| !c.is_control()).collect());
    Ok(m)
}
