//! A recorder's closed flights leave no thread behind (alone in its process: the thread
//! count is the process's).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::estimators::SensorFrame;
use ground::record::{RecordOptions, Recorder};
use ground::station::{Observation, StationObserver};
use std::time::Duration;

fn frame(t_s: f64) -> SensorFrame {
    SensorFrame {
        t_s,
        acc_body_mps2: nalgebra::Vector3::new(0.1, 0.0, -9.8),
        gyro_body_radps: nalgebra::Vector3::zeros(),
        euler_rad: [0.0; 3],
        alt_m: 100.0,
        gnss_vel_ned_mps: None,
        pitot_mps: Some(18.0),
        controls: None,
        rho_kgm3: None,
    }
}

fn threads() -> usize {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Threads:").map(|n| n.trim().parse().ok()))
                .flatten()
        })
        .unwrap_or(0)
}

#[test]
fn closed_flights_leave_no_thread_behind() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = Recorder::new(&RecordOptions {
        dir: Some(dir.path().to_path_buf()),
        ..Default::default()
    })
    .unwrap();
    let fly = |r: &mut Recorder, k: usize| {
        let v = format!("uav-{k}");
        r.observe(&Observation::Alive {
            vehicle: v.clone(),
            alive: true,
        });
        for j in 0..20 {
            r.observe(&Observation::Frame {
                vehicle: v.clone(),
                frame: frame(j as f64 * 0.1),
            });
        }
        r.close(&v);
    };
    fly(&mut r, 0);
    std::thread::sleep(Duration::from_millis(300));
    let before = threads();
    for k in 1..=10 {
        fly(&mut r, k);
        // each closed flight's compaction runs on a thread of its own, joined later
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(300));
    let after = threads();
    r.close_all();
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 11);
    eprintln!("threads before {before} after {after}");
    // (the last compaction may still run)
    assert!(after <= before + 1, "threads before {before} after {after}");
}
