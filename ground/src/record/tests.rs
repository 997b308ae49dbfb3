//! The recorder's files: one per flight, every sample, the blueprint, live serving.

use super::*;
use crate::station::{Alarm, AlarmKind};
use airdata::estimators::{Estimate, SensorFrame};

fn frame(t_s: f64) -> SensorFrame {
    SensorFrame {
        t_s,
        acc_body_mps2: nalgebra::Vector3::new(0.1, 0.0, -9.8),
        gyro_body_radps: nalgebra::Vector3::zeros(),
        euler_rad: [0.0; 3],
        alt_m: 100.0,
        gnss_vel_ned_mps: (t_s.fract() == 0.0).then(|| nalgebra::Vector3::new(18.0, 0.0, 0.0)),
        pitot_mps: Some(18.0),
        controls: None,
        rho_kgm3: None,
    }
}

#[test]
fn a_flight_is_one_file_with_every_sample_and_a_blueprint() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = Recorder::new(&RecordOptions {
        dir: Some(dir.path().to_path_buf()),
        ..Default::default()
    })
    .unwrap();
    let v = "uav/1"; // not a safe file name: sanitised
    r.observe(&Observation::Alive {
        vehicle: v.into(),
        alive: true,
    });
    let mut e = Estimate::empty(0.0, 0);
    for k in 0..100 {
        let t = k as f64 * 0.02;
        // the configuration comes after the first ten estimates: their stall margin is
        // recorded when it arrives
        if k == 50 {
            r.observe(&Observation::Aircraft {
                vehicle: v.into(),
                alpha_stall_rad: Some(0.2),
            });
        }
        r.observe(&Observation::Frame {
            vehicle: v.into(),
            frame: frame(t),
        });
        if k % 5 == 0 {
            e.t_s = t;
            let mut rec = e;
            let src = |alpha| airdata::estimators::recommended::Sources {
                alpha,
                ..Default::default()
            };
            use airdata::estimators::recommended::Source;
            rec.sources = Some(match k {
                0..=30 => src(Source::None),
                31..=70 => src(Source::Kinematic),
                _ => src(Source::LiftModel),
            });
            use airdata::health::monitor::{FailReason, HealthState, PitotVerdict};
            let failed = k > 80;
            rec.pitot = Some(PitotVerdict {
                state: if failed {
                    HealthState::Failed
                } else {
                    HealthState::Healthy
                },
                reason: failed.then_some(FailReason::Stuck),
                failed_at_s: failed.then_some(0.85),
            });
            r.observe(&Observation::Estimate {
                vehicle: v.into(),
                name: "recommended".into(),
                onboard: rec,
                ground: None,
            });
            r.observe(&Observation::Estimate {
                vehicle: v.into(),
                name: "wenz2016".into(),
                onboard: e,
                ground: (k > 0).then_some(crate::station::Compared::of(&e)),
            });
        }
    }
    // the first estimate, held by the station until its frame ran, compared late: its
    // cross-check point comes now, at its own flight time
    let first = crate::station::Compared::of(&Estimate::empty(0.0, 0));
    r.observe(&Observation::LateComparison {
        vehicle: v.into(),
        name: "wenz2016".into(),
        t_s: 0.0,
        onboard: first,
        ground: first,
    });
    let alarm = Alarm {
        vehicle: v.into(),
        kind: AlarmKind::Crosscheck,
        estimator: "wenz2016".into(),
        quantity: "alpha".into(),
        since_t_s: 1.0,
        max_difference: Some(0.7),
        threshold: Some(0.5),
        reason: None,
        active: true,
    };
    r.observe(&Observation::Alarm { alarm });
    r.observe(&Observation::Alive {
        vehicle: v.into(),
        alive: false,
    });
    // a late frame after the loss goes into the same file
    r.observe(&Observation::Frame {
        vehicle: v.into(),
        frame: frame(2.0),
    });
    r.close_all();
    let files = r.files().to_vec();
    assert_eq!(files.len(), 1);
    let name = files[0].file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("uav_1_") && name.ends_with("Z.rrd"),
        "{name}"
    );
    let s = summarize(&files[0]).unwrap();
    assert!(s.has_blueprint);
    assert_eq!(s.rows["/sensors/accel_body_mps2"], 101);
    assert_eq!(s.rows["/sensors/pitot_mps"], 101);
    assert_eq!(s.rows["/sensors/gnss_vel_ned_mps"], 3); // t = 0, 1, 2
    assert!(!s.rows.contains_key("/sensors/controls"));
    assert_eq!(s.rows["/airdata/alpha_deg/wenz2016"], 20);
    assert_eq!(s.rows["/airdata/stall_margin_deg/wenz2016"], 20);
    assert_eq!(s.rows["/world/wind/wenz2016/turbulent"], 20);
    assert_eq!(s.rows["/crosscheck/wenz2016"], 20, "19 and the late one");
    assert_eq!(s.rows["/alarms"], 1);
    // start, lost, end
    assert_eq!(s.rows["/events"], 3);
    // the sources of the recommended estimate: once per change
    assert_eq!(s.rows["/airdata/sources/recommended"], 3);
    // and the pitot's health: healthy, then failed
    assert_eq!(s.rows["/airdata/pitot/recommended"], 2);
    assert!(s.static_entities.contains("/airdata/alpha_deg/wenz2016"));
    assert_eq!(
        s.timelines,
        vec!["flight_time".to_string(), "wall_clock".to_string()]
    );
}

#[test]
fn a_vehicle_that_comes_back_starts_a_new_flight() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = Recorder::new(&RecordOptions {
        dir: Some(dir.path().to_path_buf()),
        no_compact: true,
        ..Default::default()
    })
    .unwrap();
    for alive in [true, false, true, false] {
        r.observe(&Observation::Alive {
            vehicle: "a".into(),
            alive,
        });
        r.observe(&Observation::Frame {
            vehicle: "a".into(),
            frame: frame(0.5),
        });
    }
    r.close_all();
    assert_eq!(r.files().len(), 2);
    assert_ne!(r.files()[0], r.files()[1]);
    for f in r.files() {
        assert_eq!(summarize(f).unwrap().rows["/sensors/accel_body_mps2"], 2);
    }
}

#[test]
fn live_serving_listens_on_its_port() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let r = Recorder::new(&RecordOptions {
        serve_port: Some(port),
        ..Default::default()
    })
    .unwrap();
    assert_eq!(
        r.live_uri().unwrap(),
        format!("rerun+http://127.0.0.1:{port}/proxy")
    );
    let mut ok = false;
    for _ in 0..50 {
        if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            ok = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(ok, "nothing listens on {port}");
}

#[test]
fn a_missing_or_garbage_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nope.rrd");
    assert!(summarize(&p).unwrap_err().to_string().contains("nope.rrd"));
    std::fs::write(&p, b"not a recording at all").unwrap();
    assert!(summarize(&p).is_err());
}

#[test]
fn a_recording_that_cannot_be_opened_is_reported_failed_and_not_retried_per_sample() {
    let dir = tempfile::tempdir().unwrap();
    let rec_dir = dir.path().join("rec");
    let mut r = Recorder::new(&RecordOptions {
        dir: Some(rec_dir.clone()),
        ..Default::default()
    })
    .unwrap();
    let board = RecordingBoard::default();
    r.report_to(board.clone());
    // the folder goes away under the recorder (a disk unmounted, a folder removed)
    std::fs::remove_dir(&rec_dir).unwrap();
    std::fs::write(&rec_dir, b"not a folder").unwrap();
    for k in 0..50 {
        r.observe(&Observation::Frame {
            vehicle: "uav-1".into(),
            frame: frame(k as f64 * 0.02),
        });
    }
    let b = board.lock().unwrap();
    let s = &b["uav-1"];
    assert_eq!(s.state, "failed", "{s:?}");
    assert!(s.error.as_deref().unwrap_or("").contains("rec"), "{s:?}");
    assert!(r.files().is_empty());
    assert_eq!(r.failed.len(), 1);
}
