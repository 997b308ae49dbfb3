//! The node's core on simulated flights, without Zenoh: what it publishes is checked
//! against its input (every sparse sample kept), against a second run of the estimators
//! on the decoded frames (the ground copy's numbers), and against its own counts.

use super::*;
use airdata::estimators::{build_all, AircraftInfo, Estimate};
use airdata::sim::{Scenario, SimOptions, Simulation};

fn flight(duration_s: f64) -> (AircraftInfo, Vec<SensorFrame>) {
    let sc = Scenario::load("wenz2016").unwrap();
    let options = SimOptions {
        duration_s: Some(duration_s),
        seed: Some(7),
        ..Default::default()
    };
    let sim = Simulation::new(&sc, &options).unwrap();
    let info = AircraftInfo::from_aircraft(sim.aircraft());
    (info, sim.map(|r| SensorFrame::from(&r)).collect())
}

fn pipeline(info: &AircraftInfo, config: NodeConfig) -> Pipeline {
    let (ests, skipped) = build_all(info, true);
    Pipeline::new(config, FlightId::new(1, 2), ests, skipped, Instant::now())
}

fn run(p: &mut Pipeline, frames: &[SensorFrame]) -> Vec<Output> {
    frames
        .iter()
        .flat_map(|f| p.frame(*f, Instant::now()))
        .collect()
}

fn published_frames(out: &[Output]) -> Vec<SensorFrame> {
    out.iter()
        .filter_map(|o| match o {
            Output::Frame(b) => Some(wire::decode_frame(b).unwrap()),
            _ => None,
        })
        .collect()
}

fn published_estimates(out: &[Output]) -> Vec<(usize, String, Estimate)> {
    out.iter()
        .filter_map(|o| match o {
            Output::Estimate(k, b) => {
                let (name, e) = wire::decode_estimate(b).unwrap();
                Some((*k, name.to_string(), e))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn decimation_keeps_every_sparse_sample_and_a_ground_copy_gets_the_same_numbers() {
    let (info, frames) = flight(40.0);
    let mut config = NodeConfig::new("uav-1");
    config.raw_decimation = 2;
    let mut p = pipeline(&info, config);
    let out = run(&mut p, &frames);
    let sent = published_frames(&out);
    assert_eq!(sent.len(), frames.len() / 2);
    // (100 Hz IMU, 50 Hz pitot, 5 Hz GNSS: a pitot or GNSS sample of a skipped frame rides
    // on the next one, each is sent once)
    let gnss = |fs: &[SensorFrame]| fs.iter().filter(|f| f.gnss_vel_ned_mps.is_some()).count();
    let pitot = |fs: &[SensorFrame]| fs.iter().filter(|f| f.pitot_mps.is_some()).count();
    let whole = &frames[..sent.len() * 2];
    let skipped = |fs: &[SensorFrame]| {
        fs.chunks(2)
            .filter(|c| c[0].gnss_vel_ned_mps.is_some() || c[0].pitot_mps.is_some())
            .count()
    };
    assert!(skipped(whole) > 100, "samples on skipped frames");
    assert!(gnss(whole) > 100);
    assert_eq!(gnss(&sent), gnss(whole));
    assert_eq!(pitot(&sent), pitot(whole));
    // a second set of estimators on the decoded frames: the published estimates bit for bit
    let (mut ground, _) = build_all(&info, true);
    let mut by_t: Vec<std::collections::HashMap<u64, Estimate>> = vec![Default::default(); 8];
    for f in &sent {
        for (k, e) in ground.iter_mut().enumerate() {
            by_t[k].insert(f.t_s.to_bits(), wire::wire_view(&e.step(f)));
        }
    }
    let estimates = published_estimates(&out);
    assert!(estimates.len() > 100);
    for (k, name, e) in &estimates {
        assert_eq!(name, ground[*k].name());
        assert_eq!(by_t[*k][&e.t_s.to_bits()], *e, "{name} at {}", e.t_s);
    }
}

#[test]
fn estimates_and_status_go_out_at_their_rates_and_every_byte_is_counted() {
    let (info, frames) = flight(30.0);
    let mut config = NodeConfig::new("uav-1");
    (
        config.raw_decimation,
        config.estimate_rate_hz,
        config.status_rate_hz,
    ) = (2, 10.0, 1.0);
    let mut p = pipeline(&info, config);
    let out = run(&mut p, &frames);
    let n_est = p.estimators().len();
    let estimates = published_estimates(&out);
    let duration_s = frames.last().unwrap().t_s - frames[0].t_s;
    let per_estimator = estimates.len() as f64 / n_est as f64;
    assert!(
        (per_estimator - 10.0 * duration_s).abs() <= 1.5,
        "{per_estimator}"
    );
    let statuses: Vec<Status> = out
        .iter()
        .filter_map(|o| match o {
            Output::Status(b) => Some(protocol::decode(b).unwrap()),
            _ => None,
        })
        .collect();
    assert!(
        (statuses.len() as f64 - duration_s).abs() <= 1.5,
        "{}",
        statuses.len()
    );
    let report = p.report();
    let bytes: usize = out
        .iter()
        .map(|o| match o {
            Output::Frame(b) | Output::Estimate(_, b) | Output::Status(b) => b.len(),
        })
        .sum();
    assert_eq!(report.bytes_published, bytes as u64);
    assert_eq!(report.frames_in, frames.len() as u64);
    assert_eq!(report.frames_published, published_frames(&out).len() as u64);
    assert_eq!(report.estimates_published, estimates.len() as u64);
    let last = statuses.last().unwrap();
    assert_eq!(last.estimators.len(), n_est);
    assert!(last.estimators.values().all(|e| e.epoch == 0));
    // the end message counts what went out
    let end = p.end("source ended".into());
    assert_eq!(
        (end.frames_published, end.estimates_published),
        (report.frames_published, report.estimates_published)
    );
}

#[test]
fn a_sensor_outage_is_counted_once_per_outage_and_bad_frames_by_kind() {
    let (info, mut frames) = flight(40.0);
    for f in frames.iter_mut() {
        if (10.0..20.0).contains(&f.t_s) || f.t_s >= 30.0 {
            f.pitot_mps = None;
        }
    }
    frames[100].acc_body_mps2.x = f64::NAN;
    let mut p = pipeline(&info, NodeConfig::new("uav-1"));
    run(&mut p, &frames);
    let report = p.report();
    assert_eq!(report.input.pitot_missing, 2);
    assert_eq!(report.input.gnss_missing, 0);
    assert_eq!(report.input.non_finite, 1);
    let status = p.status(Instant::now());
    let age = status.pitot_age_s.unwrap();
    assert!((age - (status.t_s - 30.0)).abs() < 0.1, "{age}");
}

#[test]
fn a_restart_starts_a_new_epoch_at_the_next_frame_and_an_unknown_name_is_refused() {
    let (info, frames) = flight(20.0);
    let mut config = NodeConfig::new("uav-1");
    config.raw_decimation = 1;
    config.estimate_rate_hz = 1000.0; // every frame
    let mut p = pipeline(&info, config);
    run(&mut p, &frames[..500]);
    let epochs = p.restart("all").unwrap();
    assert_eq!(epochs.len(), p.estimators().len());
    assert!(epochs.values().all(|e| *e == 1), "{epochs:?}");
    let next = published_estimates(&p.frame(frames[500], Instant::now()));
    assert_eq!(next.len(), p.estimators().len());
    for (_, name, e) in &next {
        assert_eq!((e.epoch, e.epoch_start_t_s), (1, frames[500].t_s), "{name}");
    }
    let name = p.estimators()[0].name().to_string();
    assert_eq!(p.restart(&name).unwrap()[&name], 2);
    match p.restart("nope") {
        Err(ControlError::UnknownEstimator { name, running }) => {
            assert_eq!(name, "nope");
            assert_eq!(running.len(), p.estimators().len());
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn control_requests_are_parsed_and_foreign_or_forged_ones_refused() {
    let (v, flight) = ("uav-1", FlightId::new(1, 2));
    let req = |key: &str, payload: Option<&[u8]>| request(key, payload, v, &flight);
    let restart = |request_id| Request::Restart {
        target: "all".into(),
        request_id,
    };
    assert_eq!(req(&keys::control_restart(v, "all"), None), restart(None));
    assert_eq!(
        req(&keys::control_restart(v, "all"), Some(b"")),
        restart(None)
    );
    let asked = protocol::encode(&RestartRequest {
        v: PROTOCOL_VERSION,
        request_id: 77,
    });
    assert_eq!(
        req(&keys::control_restart(v, "all"), Some(&asked)),
        restart(Some(77))
    );
    // a payload that is not a restart request is refused, not done
    for junk in [
        &b"{\"v\":2}"[..],
        b"\xa5\xa5",
        b"{\"v\":1,\"request_id\":3}",
    ] {
        let got = req(&keys::control_restart(v, "all"), Some(junk));
        assert!(
            matches!(got, Request::Refused(ControlError::BadRequest { .. })),
            "{got:?}"
        );
    }
    assert_eq!(req(&keys::control_config(v), None), Request::Config);
    let ack = |flight: FlightId| EndAck {
        ack_id: None,
        v: PROTOCOL_VERSION,
        flight,
        frames_received: 10,
        frames_missed: 0,
        estimates_missed: 0,
        estimates_received: 3,
    };
    let good = protocol::encode(&ack(flight.clone()));
    assert_eq!(
        req(&keys::control_ack(v), Some(&good)),
        Request::Ack(ack(flight.clone()))
    );
    let other = protocol::encode(&ack(FlightId::new(9, 9)));
    for payload in [Some(&other[..]), Some(&b"junk"[..]), None] {
        assert!(
            matches!(
                req(&keys::control_ack(v), payload),
                Request::Refused(ControlError::BadRequest { .. })
            ),
            "{payload:?}"
        );
    }
    assert!(matches!(
        req("airdata/uav-1/sensors", None),
        Request::Refused(ControlError::NotAControlKey { .. })
    ));
}

#[test]
fn a_restart_done_is_answered_again_for_its_own_id_and_target_only_and_forgotten_in_time() {
    let mut done = DoneRestarts::default();
    done.keep(5, "all", b"five".to_vec());
    assert_eq!(done.answer(5, "all"), Some(&b"five"[..]));
    assert_eq!(done.answer(5, "wenz2016"), None);
    assert_eq!(done.answer(6, "all"), None);
    for id in 100..100 + DoneRestarts::KEPT as u64 {
        done.keep(id, "all", Vec::new());
    }
    assert_eq!(done.answer(5, "all"), None);
    assert!(done.answer(100, "all").is_some());
}

#[test]
fn an_acknowledgement_sent_again_is_counted_once_and_one_without_an_id_each_time() {
    let mut seen = SeenAcks::default();
    assert!(seen.first(Some(3)));
    assert!(!seen.first(Some(3)));
    assert!(seen.first(Some(4)));
    assert!(seen.first(None) && seen.first(None));
    for id in 100..100 + SeenAcks::KEPT as u64 {
        assert!(seen.first(Some(id)));
    }
    // forgotten after KEPT others: bounded, whatever a peer sends
    assert!(seen.first(Some(3)));
}
