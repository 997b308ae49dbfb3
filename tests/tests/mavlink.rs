//! The live MAVLink source against a fake autopilot on loopback: a simulated flight sent as
//! MAVLink (HIGHRES_IMU, ATTITUDE, GPS_RAW_INT, GLOBAL_POSITION_INT, SCALED_PRESSURE and the
//! surfaces as SERVO_OUTPUT_RAW pulse widths, answering the servo parameters asked for, in
//! MAVLink's units) with a 2.5 s silence in the middle, and another system on the same link
//! sending nonsense; the frames that come out are the flight's (to MAVLink's resolution),
//! every one, the rates were asked for, and the node flies on it over Zenoh to a ground
//! station that holds every frame and cross-checks every estimate.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::SensorFrame;
use airdata::sim::SimOptions;
use mavlink::dialects::ardupilotmega::{self as mav, MavMessage};
use mavlink::{Connectable, MavConnection, MavHeader, MessageData};
use onboard::node::{run_node, NodeConfig, Source, SourceSpec};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const P_PA: f64 = 95_000.0;
const T_K: f64 = 288.15;
/// The throws the node is told (the simulator's surfaces are at most 30 degrees).
const THROWS_DEG: &str = "30,30,30";

/// The fake autopilot's servos: channel, function, min, max, trim, reversed (aileron,
/// elevator reversed off-centre, throttle, rudder); channels 5-16 unused.
const SERVOS: [(usize, f32, f32, f32, f32, f32); 4] = [
    (1, 4.0, 1000.0, 2000.0, 1500.0, 0.0),
    (2, 19.0, 1000.0, 2000.0, 1450.0, 1.0),
    (3, 70.0, 1100.0, 1900.0, 1100.0, 0.0),
    (4, 21.0, 1000.0, 2000.0, 1500.0, 0.0),
];

fn servo_param(name: &str) -> Option<f32> {
    let (n, what) = name.strip_prefix("SERVO")?.split_once('_')?;
    let n: usize = n.parse().ok()?;
    let s = SERVOS.iter().find(|s| s.0 == n);
    let v = match what {
        "FUNCTION" => s.map_or(0.0, |s| s.1),
        "MIN" => s.map_or(1100.0, |s| s.2),
        "MAX" => s.map_or(1900.0, |s| s.3),
        "TRIM" => s.map_or(1500.0, |s| s.4),
        "REVERSED" => s.map_or(0.0, |s| s.5),
        _ => return None,
    };
    (1..=16).contains(&n).then_some(v)
}

/// ArduPilot's `pwm_from_angle` / `pwm_from_range` of the surfaces (rad, the throws above;
/// Beard & McLain's signs back to the autopilot's demands).
fn servo_output(c: &airdata::sim::aero::Controls) -> MavMessage {
    let throw = 30f64.to_radians();
    let demands = [
        c.aileron_rad / throw,
        -c.elevator_rad / throw,
        c.throttle,
        -c.rudder_rad / throw,
    ];
    let mut pwm = [0u16; 4];
    for (k, (_, f, min, max, trim, rev)) in SERVOS.iter().enumerate() {
        let (min, max, trim) = (f64::from(*min), f64::from(*max), f64::from(*trim));
        let mut d = demands[k];
        let p = if *f == 70.0 {
            min + d * (max - min)
        } else {
            if *rev != 0.0 {
                d = -d;
            }
            if d >= 0.0 {
                trim + d * (max - trim)
            } else {
                trim + d * (trim - min)
            }
        };
        pwm[k] = p.round() as u16;
    }
    MavMessage::SERVO_OUTPUT_RAW(mav::SERVO_OUTPUT_RAW_DATA {
        servo1_raw: pwm[0],
        servo2_raw: pwm[1],
        servo3_raw: pwm[2],
        servo4_raw: pwm[3],
        ..Default::default()
    })
}

fn flight(duration_s: f64) -> Vec<SensorFrame> {
    sim_source(duration_s).frames.map(|f| f.unwrap()).collect()
}

fn sim_source(duration_s: f64) -> Source {
    Source::open(&SourceSpec::Sim {
        scenario: "wenz2016".into(),
        options: SimOptions {
            duration_s: Some(duration_s),
            seed: Some(12),
            ..Default::default()
        },
    })
    .unwrap()
}

fn with_throws() -> airdata::flightlog::ReaderOptions {
    airdata::flightlog::ReaderOptions {
        surface_throws: Some(THROWS_DEG.parse().unwrap()),
        ..Default::default()
    }
}

fn free_udp_port() -> u16 {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    s.local_addr().unwrap().port()
}

/// The messages of one frame, in MAVLink's units; the IMU last (it makes the frame).
/// `v_held` is the latest GNSS velocity (the fused velocity between GNSS samples).
fn messages(f: &SensorFrame, v_held: &mut nalgebra::Vector3<f64>) -> Vec<MavMessage> {
    let time_usec = 1_000_000 + (f.t_s * 1e6).round() as u64;
    let mut m = vec![MavMessage::ATTITUDE(mav::ATTITUDE_DATA {
        roll: f.euler_rad[0] as f32,
        pitch: f.euler_rad[1] as f32,
        yaw: f.euler_rad[2] as f32,
        ..Default::default()
    })];
    if let Some(v) = f.gnss_vel_ned_mps {
        *v_held = v;
    }
    let v = *v_held;
    m.push(MavMessage::GLOBAL_POSITION_INT(
        mav::GLOBAL_POSITION_INT_DATA {
            relative_alt: (f.alt_m * 1000.0).round() as i32,
            vx: (v[0] * 100.0).round() as i16,
            vy: (v[1] * 100.0).round() as i16,
            vz: (v[2] * 100.0).round() as i16,
            ..Default::default()
        },
    ));
    if f.gnss_vel_ned_mps.is_some() {
        let cog = v[1].atan2(v[0]).to_degrees().rem_euclid(360.0);
        m.push(MavMessage::GPS_RAW_INT(mav::GPS_RAW_INT_DATA {
            time_usec,
            fix_type: mav::GpsFixType::GPS_FIX_TYPE_3D_FIX,
            vel: (v[0].hypot(v[1]) * 100.0).round() as u16,
            cog: ((cog * 100.0).round() as u16) % 36_000,
            ..Default::default()
        }));
    }
    if let Some(va) = f.pitot_mps {
        let rho = P_PA / (287.053 * T_K);
        m.push(MavMessage::SCALED_PRESSURE(mav::SCALED_PRESSURE_DATA {
            press_abs: (P_PA / 100.0) as f32,
            press_diff: (0.5 * rho * va * va / 100.0) as f32,
            temperature: ((T_K - 273.15) * 100.0).round() as i16,
            ..Default::default()
        }));
    }
    if let Some(c) = &f.controls {
        m.push(servo_output(c));
    }
    let (a, g) = (f.acc_body_mps2, f.gyro_body_radps);
    m.push(MavMessage::HIGHRES_IMU(mav::HIGHRES_IMU_DATA {
        time_usec,
        xacc: a[0] as f32,
        yacc: a[1] as f32,
        zacc: a[2] as f32,
        xgyro: g[0] as f32,
        ygyro: g[1] as f32,
        zgyro: g[2] as f32,
        fields_updated: mav::HighresImuUpdatedFlags::from_bits_truncate(0x3f),
        ..Default::default()
    }));
    m
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        mavtype: mav::MavType::MAV_TYPE_FIXED_WING,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        ..Default::default()
    })
}

/// Sends the flight to `port` at 5x real time, silent for 2.5 s at its middle; returns the
/// SET_MESSAGE_INTERVAL requests it received (message id, interval us).
fn fake_autopilot(port: u16, frames: Vec<SensorFrame>) -> std::thread::JoinHandle<Vec<(u32, f32)>> {
    std::thread::spawn(move || {
        let conn = mavlink::UdpConfig::new(format!("127.0.0.1:{port}"), mavlink::UdpMode::Udpout)
            .read_timeout(Duration::from_millis(50))
            .connect::<MavMessage>()
            .unwrap();
        let conn = Arc::new(conn);
        let requests = Arc::new(Mutex::new(Vec::new()));
        let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (c2, r2, d2) = (conn.clone(), requests.clone(), done.clone());
        let me = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let reader = std::thread::spawn(move || {
            while !d2.load(std::sync::atomic::Ordering::Relaxed) {
                match c2.recv() {
                    Ok((_, MavMessage::COMMAND_LONG(c)))
                        if c.command == mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL =>
                    {
                        r2.lock().unwrap().push((c.param1 as u32, c.param2));
                    }
                    Ok((_, MavMessage::PARAM_REQUEST_READ(p))) => {
                        let name = p.param_id.to_str().unwrap().trim_end_matches('\0');
                        if let Some(v) = servo_param(name) {
                            let reply = mav::PARAM_VALUE_DATA {
                                param_value: v,
                                param_id: p.param_id,
                                ..Default::default()
                            };
                            c2.send(&me, &MavMessage::PARAM_VALUE(reply)).unwrap();
                        }
                    }
                    _ => {}
                }
            }
        });
        // another system on the link, sending nonsense the node must not take
        let stranger = MavHeader {
            system_id: 7,
            component_id: 1,
            sequence: 0,
        };
        let nonsense = [
            MavMessage::ATTITUDE(mav::ATTITUDE_DATA {
                roll: 3.0,
                ..Default::default()
            }),
            MavMessage::HIGHRES_IMU(mav::HIGHRES_IMU_DATA {
                time_usec: 5,
                ..Default::default()
            }),
        ];
        conn.send(&me, &heartbeat()).unwrap();
        // a GNSS receiver without a fix yet (counted, not used)
        let no_fix = MavMessage::GPS_RAW_INT(mav::GPS_RAW_INT_DATA::default());
        conn.send(&me, &no_fix).unwrap();
        // (time for the node to ask for the 80 servo parameters, in batches of 16 every
        // 0.25 s or at its next read timeout of 0.2 s: about 2 s)
        std::thread::sleep(Duration::from_millis(3000));
        let mut v_held = nalgebra::Vector3::zeros();
        for (k, f) in frames.iter().enumerate() {
            if k == frames.len() / 2 {
                std::thread::sleep(Duration::from_millis(2500));
            }
            if k % 100 == 0 {
                conn.send(&me, &heartbeat()).unwrap();
            }
            if k % 50 == 25 {
                for m in &nonsense {
                    conn.send(&stranger, m).unwrap();
                }
            }
            for m in messages(f, &mut v_held) {
                conn.send(&me, &m).unwrap();
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        std::thread::sleep(Duration::from_millis(300));
        done.store(true, std::sync::atomic::Ordering::Relaxed);
        reader.join().unwrap();
        let r = requests.lock().unwrap().clone();
        r
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_from_a_mavlink_autopilot_are_the_flight_through_a_silence() {
    let flown = flight(12.0);
    let port = free_udp_port();
    let spec: SourceSpec = format!("mavlink:udpin:127.0.0.1:{port}").parse().unwrap();
    let mut source = Source::open_with(&spec, &with_throws()).unwrap();
    assert!(source.channels.controls);
    let fake = fake_autopilot(port, flown.clone());
    let feed = source.live.as_mut().unwrap();
    let mut got = Vec::new();
    while let Ok(Some(f)) = tokio::time::timeout(Duration::from_secs(5), feed.frames.recv()).await {
        got.push(f);
        if got.len() == flown.len() {
            break;
        }
    }
    let requests = fake.join().unwrap();
    // every frame, through the silence, none dropped
    assert_eq!(got.len(), flown.len());
    let with = got.iter().filter(|g| g.controls.is_some()).count();
    let first = got.iter().position(|g| g.controls.is_some());
    assert_eq!(
        with,
        got.len(),
        "frames with controls; the first at {first:?}"
    );
    let t0 = flown[0].t_s;
    for (g, f) in got.iter().zip(&flown) {
        let at = f.t_s;
        assert!(
            (g.t_s - (f.t_s - t0)).abs() < 1.5e-6,
            "t {} against {at}",
            g.t_s
        );
        for k in 0..3 {
            assert_eq!(g.acc_body_mps2[k], f.acc_body_mps2[k] as f32 as f64, "{at}");
            assert_eq!(
                g.gyro_body_radps[k], f.gyro_body_radps[k] as f32 as f64,
                "{at}"
            );
            assert_eq!(g.euler_rad[k], f.euler_rad[k] as f32 as f64, "{at}");
        }
        assert!((g.alt_m - f.alt_m).abs() <= 5e-4, "{at}");
        assert_eq!(
            g.gnss_vel_ned_mps.is_some(),
            f.gnss_vel_ned_mps.is_some(),
            "{at}"
        );
        if let (Some(a), Some(b)) = (g.gnss_vel_ned_mps, f.gnss_vel_ned_mps) {
            assert!((a - b).norm() < 0.01, "{at}: {a:?} against {b:?}");
        }
        assert_eq!(g.pitot_mps.is_some(), f.pitot_mps.is_some(), "{at}");
        if let (Some(a), Some(b)) = (g.pitot_mps, f.pitot_mps) {
            assert!((a - b).abs() < 0.01, "{at}: {a} against {b}");
        }
        // the surfaces back from the pulse widths: within half a microsecond of the
        // smallest half range (450 us) times the throw
        let (a, b) = (g.controls.unwrap(), f.controls.unwrap());
        let bound = 0.5 / 450.0 * 30f64.to_radians() + 1e-9;
        for (x, y) in [
            (a.aileron_rad, b.aileron_rad),
            (a.elevator_rad, b.elevator_rad),
            (a.rudder_rad, b.rudder_rad),
        ] {
            assert!((x - y).abs() <= bound, "{at}: {a:?} against {b:?}");
        }
        assert!(
            (a.throttle - b.throttle).abs() <= 0.5 / 800.0 + 1e-9,
            "{at}"
        );
    }
    // the rates were asked for at the first heartbeat (the servo outputs too: throws given)
    for (id, hz) in [
        (mav::HIGHRES_IMU_DATA::ID, 100.0),
        (mav::GPS_RAW_INT_DATA::ID, 5.0),
        (mav::SERVO_OUTPUT_RAW_DATA::ID, 10.0),
    ] {
        let us = (1e6 / hz) as f32;
        assert!(
            requests.contains(&(id, us)),
            "{id} at {hz} Hz not asked: {requests:?}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_node_flies_on_a_mavlink_link_to_a_ground_station_and_stops_on_shutdown() {
    use ground::station::{run_station, CrossCheckConfig, Station};
    let flown = flight(6.0);
    let port = free_udp_port();
    let spec: SourceSpec = format!("mavlink:udpin:127.0.0.1:{port}").parse().unwrap();
    let mut source = Source::open_with(&spec, &with_throws()).unwrap();
    // the aircraft flown, as `onboard run --aircraft` gives it (a link carries none)
    source.info = sim_source(6.0).info;
    let (ground_s, ep) = airdata_e2e::loopback::hub().await;
    let station = Station::new(CrossCheckConfig::default());
    let (st, gs) = (station.clone(), ground_s.clone());
    let (ground_stop, ground_stop_rx) = tokio::sync::oneshot::channel::<()>();
    let ground = tokio::spawn(async move {
        run_station(&gs, st, async {
            let _ = ground_stop_rx.await;
        })
        .await
        .unwrap();
    });
    let session = airdata_e2e::loopback::peer(&ep).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let fake = fake_autopilot(port, flown.clone());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let shutdown = async move {
        let _ = stop_rx.await;
    };
    let stopper = tokio::task::spawn_blocking(move || {
        fake.join().unwrap();
        let _ = stop_tx.send(());
    });
    let mut cfg = NodeConfig::new("mav-1");
    cfg.end_wait_s = 10.0;
    let report = tokio::time::timeout(
        Duration::from_secs(60),
        run_node(&session, source, cfg, shutdown),
    )
    .await
    .expect("the node stopped")
    .unwrap();
    stopper.await.unwrap();
    session.close().await.unwrap();
    assert_eq!(report.frames_in, flown.len() as u64);
    // the ground station acknowledged the end: it holds every frame
    assert_eq!(report.end_acks, 1);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while tokio::time::Instant::now() < deadline {
        let lost = station
            .state
            .lock()
            .unwrap()
            .vehicles
            .get("mav-1")
            .is_some_and(|v| !v.alive);
        if lost {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    {
        let state = station.state.lock().unwrap();
        let v = &state.vehicles["mav-1"];
        assert_eq!(v.frames, report.frames_published);
        assert_eq!(v.missed, 0);
        // every estimator ran (the surfaces came with the servo outputs), on board and on
        // the ground, on the same frames: the same numbers
        let names = airdata::estimators::ESTIMATOR_NAMES;
        assert_eq!(
            v.latest_onboard.len(),
            names.len(),
            "{:?}",
            v.latest_onboard.keys()
        );
        assert_eq!(v.crosscheck.len(), names.len());
        for (name, cc) in &v.crosscheck {
            for (q, c) in cc {
                assert!(c.compared >= 20, "{name} {q}: {}", c.compared);
                assert_eq!(c.last_difference, 0.0, "{name} {q}");
            }
        }
        assert!(v.alarms.is_empty(), "{:?}", v.alarms);
    }
    ground_stop.send(()).unwrap();
    ground.await.unwrap();
    ground_s.close().await.unwrap();
}

/// The real ALFA flight sent by pymavlink (another MAVLink implementation) at 10x real time,
/// silent for 5 s at 70 s (the 50 s of flight meanwhile lost): the frames are the log's
/// rows that were sent, to MAVLink's resolution, and the estimators on them give the
/// estimates of the same rows read from the CSV, within what that resolution moves them;
/// right after the silence they coast, then converge again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_alfa_flight_sent_by_pymavlink_gives_the_estimates_of_its_csv() {
    use airdata::estimators::{build_all, AircraftInfo, Health};
    use airdata::flightlog::{AnyLog, ReaderOptions};
    let port = free_udp_port();
    let spec: SourceSpec = format!("mavlink:udpin:127.0.0.1:{port}").parse().unwrap();
    let mut source = Source::open(&spec).unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/mavlink_send.py");
    let alfa = airdata_e2e::alfa_flight();
    let sender = std::process::Command::new("python3")
        .arg(&script)
        .arg(&alfa)
        .args([
            "--port",
            &port.to_string(),
            "--speed",
            "10",
            "--gap-at-s",
            "70",
            "--gap-s",
            "5",
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let done = tokio::task::spawn_blocking(move || sender.wait_with_output().unwrap());
    let feed = source.live.as_mut().unwrap();
    let mut got = Vec::new();
    while let Ok(Some(f)) = tokio::time::timeout(Duration::from_secs(8), feed.frames.recv()).await {
        got.push(f);
    }
    let out = done.await.unwrap();
    assert!(out.status.success());
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    if std::env::var("MAVLINK_DEBUG").is_ok() {
        let ts: Vec<f64> = got.iter().map(|f| f.t_s).collect();
        eprintln!(
            "got {} frames: first {:?} last {:?}",
            ts.len(),
            &ts[..5],
            &ts[ts.len() - 5..]
        );
        let gaps: Vec<(f64, f64)> = ts
            .windows(2)
            .filter(|w| w[1] - w[0] > 0.25)
            .map(|w| (w[0], w[1]))
            .collect();
        eprintln!("gaps {gaps:?}");
    }
    assert_eq!(
        got.len() as u64,
        report["sent"].as_u64().unwrap(),
        "{report}"
    );
    assert!(report["lost"].as_u64().unwrap() > 300, "{report}");
    let asked: Vec<(u64, f64)> = serde_json::from_value(report["requests"].clone()).unwrap();
    assert!(
        asked.contains(&(u64::from(mav::HIGHRES_IMU_DATA::ID), 10_000.0)),
        "{asked:?}"
    );

    // the rows that were sent, matched by time
    let csv: Vec<SensorFrame> = AnyLog::open(&alfa, ReaderOptions::default())
        .unwrap()
        .map(|r| SensorFrame::from(&r.unwrap()))
        .collect();
    let t_first = csv[0].t_s;
    let mut sent = Vec::new();
    for g in &got {
        let row = csv
            .iter()
            .find(|r| (r.t_s - t_first - g.t_s).abs() < 2e-6)
            .unwrap_or_else(|| panic!("no row at {} s", g.t_s));
        let mut r = *row;
        r.t_s = g.t_s;
        sent.push(r);
    }
    let mut worst = [0.0f64; 4];
    for (g, r) in got.iter().zip(&sent) {
        assert_eq!(g.euler_rad, r.euler_rad.map(|x| x as f32 as f64));
        assert_eq!(g.acc_body_mps2, r.acc_body_mps2.map(|x| x as f32 as f64));
        worst[0] = worst[0].max((g.alt_m - r.alt_m).abs());
        assert_eq!(
            g.gnss_vel_ned_mps.is_some(),
            r.gnss_vel_ned_mps.is_some(),
            "{}",
            r.t_s
        );
        if let (Some(a), Some(b)) = (g.gnss_vel_ned_mps, r.gnss_vel_ned_mps) {
            worst[1] = worst[1].max((a - b).norm());
        }
        if let (Some(a), Some(b)) = (g.pitot_mps, r.pitot_mps) {
            worst[2] = worst[2].max((a - b).abs());
        }
    }
    assert!(
        worst[0] <= 5e-4 && worst[1] <= 0.01 && worst[2] <= 1e-3,
        "{worst:?}"
    );

    // the estimators on both (the CSV has no density: the same for both)
    let info = AircraftInfo::from_metadata(&Default::default());
    let (mut a, _) = build_all(&info, false);
    let (mut b, _) = build_all(&info, false);
    let mut diffs = std::collections::BTreeMap::new();
    let mut health_after_gap = Vec::new();
    let gap_index = got
        .windows(2)
        .position(|w| w[1].t_s - w[0].t_s > 10.0)
        .unwrap()
        + 1;
    for (k, (g, r)) in got.iter().zip(&sent).enumerate() {
        let mut g = *g;
        g.rho_kgm3 = None;
        for (ea, eb) in a.iter_mut().zip(b.iter_mut()) {
            let (x, y) = (ea.step(&g), eb.step(r));
            let d: &mut [f64; 2] = diffs.entry(ea.name()).or_default();
            if x.airspeed_mps.value.is_finite() && y.airspeed_mps.value.is_finite() {
                d[0] = d[0].max((x.airspeed_mps.value - y.airspeed_mps.value).abs());
                let w = |e: &airdata::estimators::Estimate| {
                    nalgebra::Vector2::new(
                        e.wind_steady_ned_mps[0].value,
                        e.wind_steady_ned_mps[1].value,
                    )
                };
                d[1] = d[1].max((w(&x) - w(&y)).norm());
            }
            if ea.name() == "johansen2015" && (gap_index..gap_index + 40).contains(&k) {
                health_after_gap.push(x.health);
            }
        }
    }
    eprintln!("worst alt, GNSS, pitot differences {worst:?}; estimates (airspeed, wind) {diffs:?}");
    for (name, d) in &diffs {
        assert!(
            d[0] < 0.01 && d[1] < 0.05,
            "{name}: airspeed {} m/s, wind {} m/s apart",
            d[0],
            d[1]
        );
    }
    assert_eq!(
        health_after_gap.first(),
        Some(&Health::Coasting),
        "{health_after_gap:?}"
    );
    assert!(
        health_after_gap.iter().any(|h| *h != Health::Coasting),
        "{health_after_gap:?}"
    );
}
