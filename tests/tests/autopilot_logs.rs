//! PX4 ULog and ArduPilot DataFlash readers against the projects' own reference decoders,
//! on the real logs of `../shared/data/logs`:
//! - ULog: pyulog's decoding and a numpy mapping of the rows, run by the test
//!   (`tests/reference/autopilot_logs.py`);
//! - DataFlash: pymavlink's decoding, run by the test (`tests/reference/dataflash_dump.py`).
//!
//! `.ci/test` installs pyulog 1.3.0 and pymavlink 2.4.50 from PyPI.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::aplog::{dataflash, servo_demands, ulog, SurfaceThrows, Want};
use airdata::flightlog::{AnyLog, ReaderOptions, Row};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::PathBuf;

fn logs() -> PathBuf {
    airdata_e2e::reference_dir().join("data/logs")
}

/// Runs a reference script of `tests/reference/` and returns its stdout.
fn python(script: &str, args: &[&str]) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("reference")
        .join(script);
    let out = std::process::Command::new("python3")
        .arg(p)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn reference() -> Value {
    serde_json::from_str(&python("autopilot_logs.py", &[])).unwrap()
}

/// The surface throws the tests map with: 20, 25 and 30 degrees.
fn throws() -> SurfaceThrows {
    "20,25,30".parse().unwrap()
}

fn rows(name: &str) -> (AnyLog, Vec<Row>) {
    rows_with(name, Some(throws()))
}

fn rows_with(name: &str, surface_throws: Option<SurfaceThrows>) -> (AnyLog, Vec<Row>) {
    let keep = vec!["ref_wind_n_mps".into(), "ref_wind_e_mps".into()];
    let options = ReaderOptions {
        keep,
        surface_throws,
    };
    let mut log = AnyLog::open(logs().join(name), options).unwrap();
    let rows = log.by_ref().collect::<Result<Vec<_>, _>>().unwrap();
    (log, rows)
}

#[test]
fn ulog_topics_decode_as_pyulog_decodes_them() {
    let r = reference();
    for name in ["px4_cubeorange_vtol_ground.ulg", "px4_sample_quad.ulg"] {
        let bytes = std::fs::read(logs().join(name)).unwrap();
        let topics = r[name]["topics"].as_object().unwrap();
        let mut want = Want::default();
        for (t, v) in topics {
            let fields: Vec<&str> = v["sum"]
                .as_object()
                .unwrap()
                .keys()
                .map(|s| s.as_str())
                .collect();
            want = want.add(t, &fields);
        }
        let d = ulog::decode(&bytes, &want).unwrap();
        for (t, v) in topics {
            let s = d.get(t, 0).unwrap_or_else(|| panic!("{name}: no {t}"));
            assert_eq!(s.len() as u64, v["count"].as_u64().unwrap(), "{name} {t}");
            let t_ref: Vec<u64> = serde_json::from_value(v["t_us"].clone()).unwrap();
            assert_eq!(&s.t_us[..t_ref.len()], &t_ref[..], "{name} {t} timestamps");
            for (f, sum) in v["sum"].as_object().unwrap() {
                let ours = s
                    .field(f)
                    .unwrap_or_else(|| panic!("{name} {t}.{f} missing"));
                let first: Vec<f64> = serde_json::from_value(v["first"][f].clone()).unwrap();
                assert_eq!(&ours[..first.len()], &first[..], "{name} {t}.{f}");
                let total: f64 = ours.iter().sum();
                let sum = sum.as_f64().unwrap();
                assert!(
                    (total - sum).abs() <= 1e-9 * sum.abs().max(1.0),
                    "{name} {t}.{f}: {total} against {sum}"
                );
            }
        }
        let dropouts = r[name]["dropouts"].as_u64().unwrap();
        let w = d.warnings.join("\n");
        assert!(w.contains(&format!("{dropouts} dropouts")), "{name}: {w}");
    }
}

#[test]
fn px4_rows_match_an_independent_mapping() {
    let r = &reference()["px4_cubeorange_vtol_ground.ulg"]["mapped"];
    let (log, rows) = rows("px4_cubeorange_vtol_ground.ulg");
    assert_eq!(rows.len() as u64, r["rows"].as_u64().unwrap());
    for e in r["every_25th"].as_array().unwrap() {
        let row = &rows[e["index"].as_u64().unwrap() as usize];
        let v = |k: &str| -> Vec<f64> { serde_json::from_value(e[k].clone()).unwrap() };
        assert!((row.t_s - e["t_s"].as_f64().unwrap()).abs() < 1e-9);
        assert_eq!(row.acc_body_mps2.to_vec(), v("acc"));
        assert_eq!(row.gyro_body_radps.to_vec(), v("gyro"));
        for (a, b) in row.euler_rad.iter().zip(v("euler")) {
            assert!(
                (a - b).abs() < 1e-9,
                "t {}: {:?} against {b}",
                row.t_s,
                row.euler_rad
            );
        }
        assert!((row.alt_m - e["alt_m"].as_f64().unwrap()).abs() < 1e-9);
        // a VTOL: the fixed-wing group's demands, to surfaces with Beard & McLain's signs
        let c = v("controls");
        let th = throws();
        let surfaces = [
            row.aileron_rad,
            row.elevator_rad,
            row.rudder_rad,
            row.throttle,
        ];
        let expected = [
            c[0] * th.aileron_rad,
            -c[1] * th.elevator_rad,
            -c[2] * th.rudder_rad,
            c[3],
        ];
        assert_eq!(surfaces.map(Option::unwrap), expected, "t {}", row.t_s);
    }
    assert!(log.has_column("elevator_rad") && log.has_column("throttle"));
    // the GNSS had a 3-D fix: its velocities are on the rows, each once
    let gnss = rows.iter().filter(|r| r.gnss_vel_ned_mps.is_some()).count();
    assert!(gnss > 20, "{gnss} GNSS samples");
    assert!(log.has_column("pitot_mps") && log.has_column("rho_kgm3"));
    // PX4's wind estimate as the reference columns
    assert_eq!(log.extra_names(), ["ref_wind_n_mps", "ref_wind_e_mps"]);
    assert!(rows.last().unwrap().extra[0].is_some());
    assert!(log
        .metadata()
        .source
        .as_deref()
        .unwrap()
        .contains("CUBEPILOT_CUBEORANGE"));
}

#[test]
fn a_log_without_gnss_or_airspeed_says_so() {
    let (log, rows) = rows("px4_sample_quad.ulg");
    assert!(rows.len() > 10_000);
    assert!(!log.has_column("gnss_vn_mps") && !log.has_column("pitot_mps"));
    let w = log.warnings().join("\n");
    assert!(
        w.contains("no GNSS samples") && w.contains("no airspeed topic"),
        "{w}"
    );
    // a ULog version 0: the altitude from sensor_combined.baro_alt_meter
    assert!(rows.iter().all(|r| r.alt_m.is_finite()));
    // a quadrotor's actuator controls are no control surfaces
    assert!(!log.has_column("throttle") && rows.iter().all(|r| r.throttle.is_none()));
    assert!(w.contains("MAV_TYPE 2 is no fixed wing"), "{w}");
    // `ground eval` skips every estimator, with the reason
    let e = ground::eval_cmd::eval_file(&logs().join("px4_sample_quad.ulg"), None).unwrap();
    assert!(e.estimators.is_empty(), "{:?}", e.estimators.keys());
    assert_eq!(e.skipped.len(), airdata::estimators::ESTIMATOR_NAMES.len());
    for why in e.skipped.values() {
        assert_eq!(why, "the log has no GNSS velocity and no pitot airspeed");
    }
}

/// pymavlink's decoding (run now): per message name, the numeric fields of each message in
/// file order.
fn pymavlink_dump() -> BTreeMap<String, Vec<BTreeMap<String, f64>>> {
    let bin = logs().join("ardupilot_plane_sample.bin");
    let types = ["IMU", "IMU2", "ATT", "GPS", "BARO", "NKF2", "AETR"];
    let mut args = vec![bin.to_str().unwrap()];
    args.extend(types);
    let mut out: BTreeMap<String, Vec<BTreeMap<String, f64>>> = BTreeMap::new();
    for line in python("dataflash_dump.py", &args).lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        let fields = serde_json::from_value(v["fields"].clone()).unwrap();
        out.entry(v["type"].as_str().unwrap().to_string())
            .or_default()
            .push(fields);
    }
    out
}

#[test]
fn dataflash_messages_decode_as_pymavlink_decodes_them() {
    let dump = pymavlink_dump();
    let bytes = std::fs::read(logs().join("ardupilot_plane_sample.bin")).unwrap();
    let checks: [(&str, &[&str]); 6] = [
        (
            "IMU",
            &["AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ", "T"],
        ),
        ("IMU2", &["AccX", "GyrZ"]),
        ("ATT", &["Roll", "Pitch", "Yaw", "DesRoll"]),
        (
            "GPS",
            &["Status", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ", "HDop"],
        ),
        ("BARO", &["Alt", "Press", "Temp"]),
        ("NKF2", &["VWN", "VWE", "AZbias"]),
    ];
    let want = checks.iter().fold(Want::default(), |w, (m, f)| w.add(m, f));
    let d = dataflash::decode(&bytes, &want).unwrap();
    for (m, fields) in checks {
        let theirs = &dump[m];
        let ours = d.get(m, 0).unwrap_or_else(|| panic!("no {m}"));
        assert_eq!(ours.len(), theirs.len(), "{m} count");
        for (i, msg) in theirs.iter().enumerate() {
            assert_eq!(ours.t_us[i] as f64, msg["TimeUS"], "{m}[{i}] TimeUS");
            for f in fields {
                let (a, b) = (ours.field(f).unwrap()[i], msg[*f]);
                assert!(
                    (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                    "{m}[{i}].{f}: {a} against {b}"
                );
            }
        }
    }
    // the file is cut inside its last message: said, not hidden
    assert!(
        d.warnings
            .iter()
            .any(|w| w.contains("partial last message")),
        "{:?}",
        d.warnings
    );
    assert_eq!(d.params.get("FORMAT_VERSION"), Some(&13.0));
}

#[test]
fn ardupilot_rows_follow_the_messages() {
    let dump = pymavlink_dump();
    let (log, rows) = rows("ardupilot_plane_sample.bin");
    let att = &dump["ATT"];
    let t_att: Vec<f64> = att.iter().map(|m| m["TimeUS"]).collect();
    let imu = &dump["IMU"];
    // rows start at the first IMU sample with an attitude and an altitude before it
    assert!(rows.len() > 10, "{} rows", rows.len());
    let first_imu = imu
        .iter()
        .position(|m| m["TimeUS"] >= t_att[0].max(dump["BARO"][0]["TimeUS"]))
        .unwrap();
    assert_eq!(rows.len(), imu.len() - first_imu);
    for (row, m) in rows.iter().zip(&imu[first_imu..]) {
        assert_eq!(row.acc_body_mps2, [m["AccX"], m["AccY"], m["AccZ"]]);
        let k = t_att.partition_point(|&t| t <= m["TimeUS"]) - 1;
        let deg = [att[k]["Roll"], att[k]["Pitch"], att[k]["Yaw"]];
        assert_eq!(row.euler_rad, deg.map(f64::to_radians));
    }
    // GNSS velocity from speed and course where the fix is 3-D, each sample within the rows'
    // time span once
    let (start, end) = (imu[first_imu]["TimeUS"], imu.last().unwrap()["TimeUS"]);
    let expected: Vec<_> = dump["GPS"]
        .iter()
        .filter(|m| m["Status"] >= 3.0 && m["TimeUS"] >= start && m["TimeUS"] <= end)
        .collect();
    let ours: Vec<[f64; 3]> = rows.iter().filter_map(|r| r.gnss_vel_ned_mps).collect();
    assert!(!expected.is_empty());
    assert_eq!(ours.len(), expected.len());
    for (v, m) in ours.iter().zip(expected) {
        let (s, c) = m["GCrs"].to_radians().sin_cos();
        assert!((v[0] - m["Spd"] * c).abs() < 1e-9 && (v[1] - m["Spd"] * s).abs() < 1e-9);
        assert_eq!(v[2], m["VZ"]);
    }
    assert!(log.has_column("gnss_vn_mps") && !log.has_column("pitot_mps"));
    assert!(log
        .warnings()
        .iter()
        .any(|w| w.contains("no ARSP messages")));
    // the control demands: AETR (the controllers' outputs) held, to surfaces
    let aetr = &dump["AETR"];
    let t_aetr: Vec<f64> = aetr.iter().map(|m| m["TimeUS"]).collect();
    let th = throws();
    for (row, m) in rows.iter().zip(&imu[first_imu..]) {
        let Some(k) = t_aetr.partition_point(|&t| t <= m["TimeUS"]).checked_sub(1) else {
            assert_eq!(row.elevator_rad, None);
            continue;
        };
        let a = &aetr[k];
        let expected = [
            a["Ail"] / 4500.0 * th.aileron_rad,
            -a["Elev"] / 4500.0 * th.elevator_rad,
            -a["Rudd"] / 4500.0 * th.rudder_rad,
            a["Thr"] / 100.0,
        ];
        let ours = [
            row.aileron_rad,
            row.elevator_rad,
            row.rudder_rad,
            row.throttle,
        ];
        assert_eq!(ours.map(Option::unwrap), expected, "t {}", row.t_s);
    }
    // without throws: the throttle only, and why
    let (log, rows) = rows_with("ardupilot_plane_sample.bin", None);
    assert!(log.has_column("throttle") && !log.has_column("elevator_rad"));
    assert!(rows.iter().all(|r| r.aileron_rad.is_none()));
}

/// pymavlink's parameters (their last values).
fn pymavlink_params() -> BTreeMap<String, f64> {
    let bin = logs().join("ardupilot_plane_sample.bin");
    let out = python("dataflash_dump.py", &[bin.to_str().unwrap(), "PARM"]);
    out.lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            let name = v["name"].as_str().unwrap().to_string();
            (name, v["fields"]["Value"].as_f64().unwrap())
        })
        .collect()
}

#[test]
fn servo_outputs_give_back_the_controllers_demands() {
    // our parameters are pymavlink's
    let params = pymavlink_params();
    let bytes = std::fs::read(logs().join("ardupilot_plane_sample.bin")).unwrap();
    let want = Want::default().add("RCOU", &["C1", "C2", "C3", "C4", "C5"]);
    let d = dataflash::decode(&bytes, &want).unwrap();
    assert_eq!(d.params, params);
    // the servo outputs (integer pulse widths after reversal) through SERVOn_ give back the
    // AETR demands pymavlink decodes, within one microsecond of the channel's half range
    let (demands, throttle) = servo_demands(&d.params, d.get("RCOU", 0).unwrap()).unwrap();
    let aetr = &pymavlink_dump()["AETR"];
    assert_eq!(demands.len(), aetr.len());
    let tol = |n: usize| {
        let s = airdata::aplog::Servo::from_params(&params, n).unwrap();
        1.0 / (s.max - s.trim).min(s.trim - s.min)
    };
    for (i, a) in aetr.iter().enumerate() {
        let d = demands[i].1;
        assert!(
            (d[0] - a["Ail"] / 4500.0).abs() <= tol(1),
            "{i}: {d:?} {a:?}"
        );
        assert!(
            (d[1] - a["Elev"] / 4500.0).abs() <= tol(2),
            "{i}: {d:?} {a:?}"
        );
        assert!(
            (d[2] - a["Rudd"] / 4500.0).abs() <= tol(4),
            "{i}: {d:?} {a:?}"
        );
        assert!((throttle[i].1[0] - a["Thr"] / 100.0).abs() <= 1.0 / 800.0);
    }
}

#[test]
fn onboard_replays_an_autopilot_log_frame_by_frame() {
    let path = logs().join("px4_cubeorange_vtol_ground.ulg");
    let spec: onboard::node::SourceSpec = format!("replay:{}", path.display()).parse().unwrap();
    let source = onboard::node::Source::open(&spec).unwrap();
    assert!(!source.channels.controls);
    let frames: Vec<_> = source.frames.collect::<Result<_, _>>().unwrap();
    let (_, rows) = rows("px4_cubeorange_vtol_ground.ulg");
    assert_eq!(frames.len(), rows.len());
    let pitot = frames.iter().filter(|f| f.pitot_mps.is_some()).count();
    assert_eq!(pitot, rows.iter().filter(|r| r.pitot_mps.is_some()).count());
}
