//! PX4 ULog topics to flight-log rows (the field mapping table is in the README).
//!
//! | row | topic.field (instance 0) |
//! |---|---|
//! | IMU | `sensor_combined.accelerometer_m_s2[0..3]`, `.gyro_rad[0..3]` (FRD) |
//! | attitude | `vehicle_attitude.q[0..4]` (w, x, y, z; body FRD to NED) to roll, pitch, yaw |
//! | altitude | `vehicle_air_data.baro_alt_meter` (older logs: `sensor_combined.baro_alt_meter`), minus its first value; else `-vehicle_local_position.z` |
//! | GNSS velocity | `vehicle_gps_position` or `sensor_gps`: `vel_n/e/d_m_s` where `fix_type >= 3` and `vel_ned_valid` |
//! | pitot | `airspeed.true_airspeed_m_s` (before the scale PX4's airspeed selector applies) |
//! | pressure, density | `vehicle_air_data.baro_pressure_pa`, `.rho` |
//! | temperature | `airspeed.air_temperature_celsius` + 273.15 (the probe's; the baro's is the board's) |
//! | reference wind | `wind.windspeed_north/east` (newer) or `wind_estimate` |
//! | control demands | fixed-wing group: `actuator_controls_0.control[0..4]` (roll, pitch, yaw, throttle), instance 1 / `actuator_controls_1` on a VTOL (`MAV_TYPE` 19-25); newer logs `vehicle_torque_setpoint.xyz` and `vehicle_thrust_setpoint.xyz[0]`; none on a multicopter |

use super::rows::{euler_from_quaternion, finish, samples, RowBuilder, Samples};
use super::{ulog, AplogError, Decoded, MapOptions, Mapped, Want};

const FORMAT: &str = "PX4 ULog";

/// The IMU fields of `sensor_combined`, in a row's order (specific force, then rates).
const IMU: [&str; 6] = [
    "accelerometer_m_s2[0]",
    "accelerometer_m_s2[1]",
    "accelerometer_m_s2[2]",
    "gyro_rad[0]",
    "gyro_rad[1]",
    "gyro_rad[2]",
];

fn want() -> Want {
    let gps = [
        "vel_n_m_s",
        "vel_e_m_s",
        "vel_d_m_s",
        "fix_type",
        "vel_ned_valid",
    ];
    let wind = ["windspeed_north", "windspeed_east"];
    let mut sensors = IMU.to_vec();
    sensors.push("baro_alt_meter");
    Want::default()
        .add("sensor_combined", &sensors)
        .add("vehicle_attitude", &["q[0]", "q[1]", "q[2]", "q[3]"])
        .add("vehicle_gps_position", &gps)
        .add("sensor_gps", &gps)
        .add(
            "airspeed",
            &["true_airspeed_m_s", "air_temperature_celsius"],
        )
        .add(
            "vehicle_air_data",
            &["baro_alt_meter", "baro_pressure_pa", "rho"],
        )
        .add("vehicle_local_position", &["z"])
        .add("wind", &wind)
        .add("wind_estimate", &wind)
        .add("actuator_controls_0", &CONTROLS)
        .add("actuator_controls_1", &CONTROLS)
        .add("vehicle_torque_setpoint", &["xyz[0]", "xyz[1]", "xyz[2]"])
        .add("vehicle_thrust_setpoint", &["xyz[0]"])
}

/// Roll, pitch, yaw and throttle of an actuator-controls group.
const CONTROLS: [&str; 4] = ["control[0]", "control[1]", "control[2]", "control[3]"];

/// Relative to the first sample.
fn relative(mut s: Samples<1>) -> Samples<1> {
    if let Some(&(_, [h0])) = s.iter().find(|x| x.1[0].is_finite()) {
        s.iter_mut().for_each(|x| x.1[0] -= h0);
    }
    s
}

/// Decodes and maps a ULog (PX4's wind estimate as extra columns if asked).
pub fn read(bytes: &[u8], label: &str, options: MapOptions) -> Result<Mapped, AplogError> {
    let d = ulog::decode(bytes, &want())?;
    let mut warnings = d.warnings.clone();
    let b = builder(&d, &mut warnings)?;
    let info = |k: &str| d.info.get(k).cloned().unwrap_or_default();
    let source = format!(
        "PX4 ULog {label}: {} on {}, software {}",
        info("sys_name"),
        info("ver_hw"),
        info("ver_sw")
    );
    finish(FORMAT, b, warnings, options, &source)
}

fn builder(d: &Decoded, warnings: &mut Vec<String>) -> Result<RowBuilder, AplogError> {
    let missing = |what: &str| AplogError::Mapping {
        format: FORMAT,
        what: what.to_string(),
    };
    let sc = d.get("sensor_combined", 0);
    let imu = samples(sc, IMU)
        .ok_or_else(|| missing("no sensor_combined topic with accelerometer_m_s2 and gyro_rad"))?;
    let q = samples(
        d.get("vehicle_attitude", 0),
        ["q[0]", "q[1]", "q[2]", "q[3]"],
    )
    .ok_or_else(|| missing("no vehicle_attitude topic with q"))?;
    let attitude = q
        .iter()
        .map(|&(t, q)| (t, euler_from_quaternion(q)))
        .collect();
    let air = d.get("vehicle_air_data", 0);
    let alt_m = samples(air, ["baro_alt_meter"])
        .filter(|s| !s.is_empty())
        .or_else(|| samples(sc, ["baro_alt_meter"]))
        .map(relative)
        .or_else(|| {
            samples(d.get("vehicle_local_position", 0), ["z"])
                .map(|s| s.into_iter().map(|(t, [z])| (t, [-z])).collect())
        })
        .ok_or_else(|| {
            missing("no altitude: no vehicle_air_data, sensor_combined.baro_alt_meter or vehicle_local_position")
        })?;
    let mut b = RowBuilder {
        imu,
        attitude,
        alt_m,
        ..RowBuilder::default()
    };
    b.gnss_vel_ned_mps = gnss(d, warnings);
    let aspd = d.get("airspeed", 0);
    b.pitot_mps = samples(aspd, ["true_airspeed_m_s"]).unwrap_or_default();
    if b.pitot_mps.is_empty() {
        warnings.push("PX4 ULog: no airspeed topic: no pitot column".into());
    }
    b.temp_k = samples(aspd, ["air_temperature_celsius"])
        .unwrap_or_default()
        .into_iter()
        .map(|(t, [c])| (t, [c + 273.15]))
        .collect();
    b.baro_pa = samples(air, ["baro_pressure_pa"]).unwrap_or_default();
    b.rho_kgm3 = samples(air, ["rho"]).unwrap_or_default();
    b.rho_kgm3.retain(|x| x.1[0] > 0.0);
    let wind = ["windspeed_north", "windspeed_east"];
    b.ref_wind_ne_mps = samples(d.get("wind", 0), wind)
        .or_else(|| samples(d.get("wind_estimate", 0), wind))
        .unwrap_or_default();
    (b.demands, b.throttle) = controls(d, warnings);
    Ok(b)
}

/// The fixed-wing control demands: group 0 (instance 0) on a fixed wing, group 1 (instance
/// 1) on a VTOL, whose group 0 is its multicopter's; none on a multicopter.
fn controls(d: &Decoded, warnings: &mut Vec<String>) -> (Samples<3>, Samples<1>) {
    let mav_type = d.params.get("MAV_TYPE").copied();
    let vtol = mav_type.is_some_and(|t| (19.0..=25.0).contains(&t));
    if mav_type.is_some_and(|t| t != 1.0 && !vtol) {
        warnings.push(format!(
            "PX4 ULog: MAV_TYPE {} is no fixed wing: no control columns",
            mav_type.unwrap_or_default()
        ));
        return Default::default();
    }
    let group = usize::from(vtol);
    let legacy = samples(d.get(&format!("actuator_controls_{group}"), 0), CONTROLS);
    let split = |s: Samples<4>| -> (Samples<3>, Samples<1>) {
        let demands = s.iter().map(|&(t, c)| (t, [c[0], c[1], c[2]])).collect();
        (demands, s.iter().map(|&(t, c)| (t, [c[3]])).collect())
    };
    if let Some(c) = legacy {
        return split(c);
    }
    let i = group as u8;
    let torque = samples(
        d.get("vehicle_torque_setpoint", i),
        ["xyz[0]", "xyz[1]", "xyz[2]"],
    );
    let thrust = samples(d.get("vehicle_thrust_setpoint", i), ["xyz[0]"]);
    match (torque, thrust) {
        (Some(q), Some(f)) => (q, f),
        _ => {
            warnings.push(format!(
                "PX4 ULog: no actuator_controls_{group} or vehicle_torque_setpoint and \
                 vehicle_thrust_setpoint (instance {i}): no control columns"
            ));
            Default::default()
        }
    }
}

/// GNSS velocity of 3-D fixes with a valid NED velocity; the others are counted.
fn gnss(d: &Decoded, warnings: &mut Vec<String>) -> Samples<3> {
    let f = ["vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "fix_type"];
    // (a topic subscribed to but never published is as good as absent)
    let s = d
        .get("vehicle_gps_position", 0)
        .filter(|s| !s.is_empty())
        .or_else(|| d.get("sensor_gps", 0));
    let Some(all) = samples(s, f) else {
        warnings.push(
            "PX4 ULog: no GNSS samples (vehicle_gps_position, sensor_gps): no GNSS columns".into(),
        );
        return Vec::new();
    };
    let valid = s.and_then(|s| s.field("vel_ned_valid"));
    let ok = |i: usize, fix: f64| fix >= 3.0 && valid.is_none_or(|v| v.get(i) == Some(&1.0));
    let out: Samples<3> = all
        .iter()
        .enumerate()
        .filter(|(i, x)| ok(*i, x.1[3]))
        .map(|(_, &(t, v))| (t, [v[0], v[1], v[2]]))
        .collect();
    if out.len() < all.len() {
        warnings.push(format!(
            "PX4 ULog: {} GNSS samples without a 3-D fix or a valid velocity not used",
            all.len() - out.len()
        ));
    }
    out
}
