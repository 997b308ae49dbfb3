//! The monitor on hand-made flights: a circle at 20 m/s in a 5 m/s wind, noisy pitot.

use super::*;

const V_MPS: f64 = 20.0;
const WIND_NE: [f64; 2] = [3.0, 4.0];

/// A circle a minute at [`V_MPS`] in [`WIND_NE`], 100 Hz IMU, 5 Hz GNSS, 50 Hz pitot reading
/// `pitot(t, true_airspeed, k)` (`None`: no sample). Returns the verdicts.
fn fly(duration_s: f64, pitot: impl Fn(f64, f64, usize) -> Option<f64>) -> Vec<AirspeedHealth> {
    let mut m = AirspeedMonitor::new(MonitorConfig::default());
    let omega = std::f64::consts::TAU / 60.0;
    (0..(duration_s * 100.0) as usize)
        .map(|k| {
            let t = k as f64 * 0.01;
            let psi = omega * t;
            let v = Vector3::new(
                V_MPS * psi.cos() + WIND_NE[0],
                V_MPS * psi.sin() + WIND_NE[1],
                0.0,
            );
            let noise = 0.15 * ((k as f64 * 1.7).sin() + (k as f64 * 0.37).cos());
            let frame = SensorFrame {
                t_s: t,
                acc_body_mps2: Vector3::new(0.0, V_MPS * omega, -9.81),
                gyro_body_radps: Vector3::new(0.0, 0.0, omega),
                euler_rad: [
                    (V_MPS * omega / 9.81).atan(),
                    0.0,
                    crate::frames::wrap_pi(psi),
                ],
                alt_m: 100.0,
                gnss_vel_ned_mps: (k % 20 == 0).then_some(v),
                pitot_mps: if k % 2 == 0 {
                    pitot(t, V_MPS + noise, k)
                } else {
                    None
                },
                controls: None,
                rho_kgm3: None,
            };
            m.step(&frame)
        })
        .collect()
}

/// When first failed, and why.
fn failed_at(run: &[AirspeedHealth]) -> Option<(f64, FailReason)> {
    let first = run.iter().find(|h| h.state == HealthState::Failed)?;
    Some((first.failed_at_s?, first.reason?))
}

fn state_at(run: &[AirspeedHealth], t_s: f64) -> HealthState {
    run[(t_s * 100.0) as usize].state
}

const ONSET_S: f64 = 400.0;

#[test]
fn a_healthy_pitot_is_learnt_and_never_failed() {
    let run = fly(900.0, |_, v, _| Some(v));
    assert_eq!(failed_at(&run), None);
    assert_eq!(state_at(&run, 10.0), HealthState::Learning);
    assert_eq!(state_at(&run, 350.0), HealthState::Healthy);
    let healthy = run
        .iter()
        .filter(|h| h.state == HealthState::Healthy)
        .count();
    assert!(healthy as f64 > 0.7 * run.len() as f64, "{healthy}");
}

#[test]
fn a_stuck_reading_fails_within_half_a_second() {
    let run = fly(500.0, |t, v, _| Some(if t < ONSET_S { v } else { 19.9 }));
    let (t, reason) = failed_at(&run).unwrap();
    assert_eq!(reason, FailReason::Stuck);
    assert!((ONSET_S..ONSET_S + 0.5).contains(&t), "{t}");
}

#[test]
fn a_disconnected_tube_collapses_at_once() {
    let run = fly(500.0, |t, v, k| {
        Some(if t < ONSET_S {
            v
        } else {
            0.5 * (k as f64).sin().abs()
        })
    });
    let (t, reason) = failed_at(&run).unwrap();
    assert_eq!(reason, FailReason::Collapsed);
    assert!((ONSET_S..ONSET_S + 0.6).contains(&t), "{t}");
}

#[test]
fn water_spikes_fail_the_pitot() {
    // +-40 % for 0.4 s every 1.5 s
    let run = fly(500.0, |t, v, _| {
        let spike = t >= ONSET_S && (t - ONSET_S) % 1.5 < 0.4;
        Some(if spike { v * 1.4 } else { v })
    });
    let (t, reason) = failed_at(&run).unwrap();
    assert_eq!(reason, FailReason::Spikes);
    assert!((ONSET_S..ONSET_S + 4.0).contains(&t), "{t}");
}

#[test]
fn a_slow_scale_loss_is_a_drift_and_the_synthetic_airspeed_follows_the_truth() {
    // icing-like: the reading loses 0.5 % a second
    let run = fly(700.0, |t, v, _| {
        Some(v * (1.0 - 0.005 * (t - ONSET_S).max(0.0)).max(0.0))
    });
    let (t, reason) = failed_at(&run).unwrap();
    assert_eq!(reason, FailReason::Drift);
    assert!((ONSET_S..ONSET_S + 30.0).contains(&t), "{t}");
    // at the onset the reading is within one sigma of the truth: no suspicion before
    assert_ne!(state_at(&run, ONSET_S - 1.0), HealthState::Failed);
    let late = &run[(690.0 * 100.0) as usize];
    let s = late.synthetic_airspeed_mps.unwrap();
    assert!((s.value - V_MPS).abs() < 0.5, "{s:?}");
    // the sigma grows with the assumed wind drift, 0.2 m/s a minute (5 min here)
    assert!(s.sigma > 0.05 && s.sigma < 1.5, "{s:?}");
}

#[test]
fn missing_data_fails_and_recovers_when_samples_return() {
    let run = fly(700.0, |t, v, _| {
        (!(ONSET_S..ONSET_S + 5.0).contains(&t)).then_some(v)
    });
    let (t, reason) = failed_at(&run).unwrap();
    assert_eq!(reason, FailReason::Missing);
    assert!((ONSET_S + 0.15..ONSET_S + 0.3).contains(&t), "{t}");
    assert_eq!(state_at(&run, ONSET_S + 3.0), HealthState::Failed);
    assert!(run[(ONSET_S as usize + 3) * 100]
        .synthetic_airspeed_mps
        .is_some());
    assert_eq!(state_at(&run, 690.0), HealthState::Healthy);
}

#[test]
fn a_dropout_while_learning_goes_back_to_learning_and_the_monitor_learns_on() {
    let run = fly(700.0, |t, v, _| (!(60.0..65.0).contains(&t)).then_some(v));
    assert_eq!(failed_at(&run).map(|f| f.1), Some(FailReason::Missing));
    assert_eq!(state_at(&run, 70.0), HealthState::Learning);
    assert_eq!(state_at(&run, 690.0), HealthState::Healthy);
}

#[test]
fn frames_with_bad_times_are_refused_counted_and_change_nothing() {
    let mut m = AirspeedMonitor::new(MonitorConfig::default());
    let frame = |t_s: f64| SensorFrame {
        t_s,
        acc_body_mps2: Vector3::new(0.0, 0.0, -9.81),
        gyro_body_radps: Vector3::zeros(),
        euler_rad: [0.0; 3],
        alt_m: 100.0,
        gnss_vel_ned_mps: Some(Vector3::new(20.0, 0.0, 0.0)),
        pitot_mps: Some(20.0 + 0.1 * (t_s * 37.0).sin()),
        controls: None,
        rho_kgm3: None,
    };
    for k in 0..1000 {
        m.step(&frame(f64::from(k) * 0.02));
    }
    let before = m.health();
    for t in [f64::NAN, f64::INFINITY, 5.0, 19.98] {
        let h = m.step(&frame(t));
        assert_eq!((h.state, h.failed_at_s), (before.state, before.failed_at_s));
    }
    assert_eq!(m.health().rejected_frames, 4);
    // and the flight goes on from where it was
    let h = m.step(&frame(20.0));
    assert_eq!(h.failed_at_s, None);
}

#[test]
fn after_landing_a_pitot_reading_zero_is_no_failure() {
    let mut m = AirspeedMonitor::new(MonitorConfig::default());
    for k in 0..40_000usize {
        let t = k as f64 * 0.01;
        // 300 s flying at 20 m/s, a 10-s landing roll to a stop, then on the ground with
        // the pitot at 0
        let flying = t < 310.0;
        let v = (20.0 * (310.0 - t) / 10.0).clamp(0.0, 20.0);
        let frame = SensorFrame {
            t_s: t,
            acc_body_mps2: Vector3::new(0.0, 0.0, -9.81),
            gyro_body_radps: Vector3::zeros(),
            euler_rad: [0.0; 3],
            alt_m: if flying { 100.0 } else { 0.0 },
            gnss_vel_ned_mps: (k % 20 == 0).then_some(Vector3::new(v, 0.0, 0.0)),
            pitot_mps: (k % 2 == 0).then_some(if flying {
                v + 0.1 * (k as f64 * 1.7).sin()
            } else {
                0.0
            }),
            controls: None,
            rho_kgm3: None,
        };
        let h = m.step(&frame);
        assert_ne!(h.state, HealthState::Failed, "{t}: {h:?}");
    }
}

#[test]
fn the_codes_are_positions() {
    for (i, s) in HealthState::ALL.iter().enumerate() {
        assert_eq!(s.code() as usize, i);
        assert_eq!(HealthState::from_code(s.code()), Some(*s));
    }
    assert_eq!(HealthState::from_code(4), None);
    for (i, r) in FailReason::ALL.iter().enumerate() {
        assert_eq!(r.code() as usize, i + 1);
        assert_eq!(FailReason::from_code(r.code()), Some(*r));
    }
    assert_eq!(
        (FailReason::from_code(0), FailReason::from_code(8)),
        (None, None)
    );
}

#[test]
fn a_sudden_drop_is_a_collapse_with_no_wind_known() {
    // 20 s into the flight (no reference wind yet), the line comes off: 1 m/s at once
    let run = fly(40.0, |t, v, _| Some(if t < 20.0 { v } else { 1.0 }));
    let (t, why) = failed_at(&run).expect("caught");
    assert_eq!(why, FailReason::Collapsed);
    assert!((20.3..20.45).contains(&t), "at {t}: held 0.3 s");
    assert!(
        run[1900].reference_wind_ne_mps.is_none(),
        "no wind known yet"
    );
    // one bad sample (or two) is not a collapse
    let run = fly(40.0, |t, v, _| {
        Some(if (20.0..20.05).contains(&t) { 1.0 } else { v })
    });
    assert_eq!(failed_at(&run), None);
    // the same fall over 3 s (faster than a flight decelerates) is caught later, once
    // below stall where the ground speed says flying, not as a drop
    let run = fly(40.0, |t, v, _| {
        Some(if t < 20.0 {
            v
        } else {
            (v * (1.0 - (t - 20.0) / 3.0)).max(1.0)
        })
    });
    let (t, why) = failed_at(&run).expect("caught");
    assert_eq!(why, FailReason::Collapsed);
    assert!(t > 22.2, "at {t}: only once below stall");
}
