//! ArduPilot DataFlash messages to flight-log rows (the field mapping table is in the
//! README).
//!
//! | row | message.field (instance 0) |
//! |---|---|
//! | IMU | `IMU.AccX/Y/Z` (m/s^2), `IMU.GyrX/Y/Z` (rad/s), FRD |
//! | attitude | `ATT.Roll/Pitch/Yaw`, degrees (centidegrees in the file, scaled by their format) |
//! | altitude | `BARO.Alt` (relative to the ground calibration) |
//! | GNSS velocity | `GPS.Spd`, `.GCrs` (deg), `.VZ` (down) where `Status >= 3` |
//! | pitot | `ARSP.Airspeed` (equivalent) x sqrt(1.225 / rho) |
//! | pressure, density | `BARO.Press`; rho from it and `ARSP.Temp`, else the ISA temperature |
//! | reference wind | `XKF2.VWN/VWE` (EKF3, core 0) or `NKF2.VWN/VWE` (EKF2) |
//! | control demands | `AETR.Ail/Elev/Rudd` / 4500, `.Thr` / 100; else `RCOU.Cn` through the `SERVOn_` parameters (functions 4, 19, 21, 70) |

use super::rows::{density, finish, isa_temperature, samples, RowBuilder, Samples};
use super::{dataflash, servo_demands, AplogError, Decoded, MapOptions, Mapped, Want};

const FORMAT: &str = "ArduPilot DataFlash";
const RHO0: f64 = 1.225;

fn want() -> Want {
    Want::default()
        .add("IMU", &["AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ"])
        .add("ATT", &["Roll", "Pitch", "Yaw"])
        .add("GPS", &["Status", "Spd", "GCrs", "VZ"])
        .add("BARO", &["Alt", "Press"])
        .add("ARSP", &["Airspeed", "Temp"])
        .add("XKF2", &["VWN", "VWE"])
        .add("NKF2", &["VWN", "VWE"])
        .add("AETR", &["Ail", "Elev", "Thr", "Rudd"])
        .add("RCOU", &RCOU)
}

/// The servo output channels of `RCOU` (14 in older logs, 16 in newer; `RCO2` and `RCO3`,
/// with the channels above, are not read: a surface there is said to be missing).
const RCOU: [&str; 32] = [
    "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9", "C10", "C11", "C12", "C13", "C14", "C15",
    "C16", "C17", "C18", "C19", "C20", "C21", "C22", "C23", "C24", "C25", "C26", "C27", "C28",
    "C29", "C30", "C31", "C32",
];

/// The value of `s` held at `t` (the latest sample at or before it, else the first).
fn at(s: &Samples<1>, t: u64) -> Option<f64> {
    let i = s.partition_point(|x| x.0 <= t);
    s.get(i.saturating_sub(1)).map(|x| x.1[0])
}

/// Decodes and maps a DataFlash log (the EKF's wind as extra columns if asked).
pub fn read(bytes: &[u8], label: &str, options: MapOptions) -> Result<Mapped, AplogError> {
    let d = dataflash::decode(bytes, &want())?;
    let mut warnings = d.warnings.clone();
    let b = builder(&d, &mut warnings)?;
    let firmware = d.info.values().find(|m| m.starts_with("Ardu")).cloned();
    let source = format!(
        "ArduPilot DataFlash {label}: {}",
        firmware.unwrap_or_else(|| "firmware not named".into())
    );
    finish(FORMAT, b, warnings, options, &source)
}

/// The units the mapping takes its fields in (ArduPilot's unit characters): a log whose
/// FMTU declares another unit for one of them is not mapped (it would be a guess).
const UNITS: [(&str, &[&str], &[char], &str); 10] = [
    ("IMU", &["AccX", "AccY", "AccZ"], &['o'], "m/s/s"),
    ("IMU", &["GyrX", "GyrY", "GyrZ"], &['E'], "rad/s"),
    ("ATT", &["Roll", "Pitch"], &['d'], "degrees"),
    ("ATT", &["Yaw"], &['d', 'h'], "degrees"),
    ("GPS", &["Spd", "VZ"], &['n'], "m/s"),
    ("GPS", &["GCrs"], &['d', 'h'], "degrees"),
    ("BARO", &["Alt"], &['m'], "m"),
    ("BARO", &["Press"], &['P'], "Pa"),
    ("ARSP", &["Airspeed"], &['n'], "m/s"),
    ("ARSP", &["Temp"], &['O'], "degrees Celsius"),
];

/// Checks the FMTU units of the mapped fields (none declared, or no unit: taken as expected).
fn check_units(d: &Decoded) -> Result<(), AplogError> {
    for (msg, fields, ok, name) in UNITS {
        for f in fields {
            let Some(&u) = d.units.get(msg).and_then(|u| u.get(*f)) else {
                continue;
            };
            if u != '-' && !ok.contains(&u) {
                return Err(AplogError::Mapping {
                    format: FORMAT,
                    what: format!(
                        "{msg}.{f} is in unit '{u}' by the log's FMTU; the mapping takes {name} \
                         ('{}'): not mapped",
                        ok[0]
                    ),
                });
            }
        }
    }
    Ok(())
}

fn builder(d: &Decoded, warnings: &mut Vec<String>) -> Result<RowBuilder, AplogError> {
    let missing = |what: &str| AplogError::Mapping {
        format: FORMAT,
        what: what.to_string(),
    };
    check_units(d)?;
    let imu = samples(
        d.get("IMU", 0),
        ["AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ"],
    )
    .ok_or_else(|| missing("no IMU messages"))?;
    let deg = samples(d.get("ATT", 0), ["Roll", "Pitch", "Yaw"])
        .ok_or_else(|| missing("no ATT messages"))?;
    let attitude = deg
        .iter()
        .map(|&(t, a)| (t, a.map(f64::to_radians)))
        .collect();
    let baro = d.get("BARO", 0);
    let alt_m = samples(baro, ["Alt"]).ok_or_else(|| missing("no BARO messages: no altitude"))?;
    let mut b = RowBuilder {
        imu,
        attitude,
        alt_m,
        ..RowBuilder::default()
    };
    b.baro_pa = samples(baro, ["Press"]).unwrap_or_default();
    b.gnss_vel_ned_mps = gnss(d, warnings);
    let arsp = d.get("ARSP", 0);
    let temp_c = samples(arsp, ["Temp"]).unwrap_or_default();
    b.temp_k = temp_c.iter().map(|&(t, [c])| (t, [c + 273.15])).collect();
    b.rho_kgm3 = b
        .baro_pa
        .iter()
        .map(|&(t, [p])| {
            let tk = at(&b.temp_k, t).unwrap_or_else(|| isa_temperature(p));
            (t, [density(p, tk)])
        })
        .collect();
    let eas = samples(arsp, ["Airspeed"]).unwrap_or_default();
    if eas.is_empty() {
        warnings.push("ArduPilot DataFlash: no ARSP messages: no pitot column".into());
    }
    b.pitot_mps = eas
        .iter()
        .map(|&(t, [v])| (t, [v * (RHO0 / at(&b.rho_kgm3, t).unwrap_or(RHO0)).sqrt()]))
        .collect();
    b.ref_wind_ne_mps = samples(d.get("XKF2", 0), ["VWN", "VWE"])
        .or_else(|| samples(d.get("NKF2", 0), ["VWN", "VWE"]))
        .unwrap_or_default();
    (b.demands, b.throttle) = controls(d, warnings);
    Ok(b)
}

/// The control demands: the `AETR` message (the controllers' outputs before mixing and
/// reversal), else the servo outputs through their parameters.
fn controls(d: &Decoded, warnings: &mut Vec<String>) -> (Samples<3>, Samples<1>) {
    if let Some(a) = samples(d.get("AETR", 0), ["Ail", "Elev", "Rudd", "Thr"]) {
        let demands = a
            .iter()
            .map(|&(t, v)| (t, [v[0], v[1], v[2]].map(|x| x / 4500.0)));
        let throttle = a.iter().map(|&(t, v)| (t, [v[3] / 100.0]));
        return (demands.collect(), throttle.collect());
    }
    let Some(rcou) = d.get("RCOU", 0).filter(|s| !s.is_empty()) else {
        warnings.push("ArduPilot DataFlash: no AETR or RCOU messages: no control columns".into());
        return Default::default();
    };
    servo_demands(&d.params, rcou).unwrap_or_else(|why| {
        warnings.push(format!("ArduPilot DataFlash: RCOU not mapped: {why}"));
        Default::default()
    })
}

/// GNSS velocity NED of 3-D fixes from speed, course and vertical speed; others counted.
fn gnss(d: &Decoded, warnings: &mut Vec<String>) -> Samples<3> {
    let Some(all) = samples(d.get("GPS", 0), ["Status", "Spd", "GCrs", "VZ"]) else {
        warnings.push("ArduPilot DataFlash: no GPS messages: no GNSS columns".into());
        return Vec::new();
    };
    let out: Samples<3> = all
        .iter()
        .filter(|x| x.1[0] >= 3.0)
        .map(|&(t, [_, spd, crs, vz])| {
            let (s, c) = crs.to_radians().sin_cos();
            (t, [spd * c, spd * s, vz])
        })
        .collect();
    if out.len() < all.len() {
        warnings.push(format!(
            "ArduPilot DataFlash: {} GPS samples without a 3-D fix not used",
            all.len() - out.len()
        ));
    }
    out
}
