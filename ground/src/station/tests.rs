//! The station's core without Zenoh: flights, dropouts, ends and their acknowledgement.

use super::vehicle::MAX_ALARMS;
use super::*;
use airdata::estimators::build_all;
use airdata::protocol::PROTOCOL_VERSION;
use std::collections::BTreeMap;

fn info() -> AircraftInfo {
    AircraftInfo {
        mass_kg: None,
        wing_area_m2: None,
        wing_span_m: None,
        rho_kgm3: 1.225,
        model: None,
    }
}

/// A raw frame at `t_s`, encoded (also for the link's tests).
pub(super) fn frame(t_s: f64) -> Vec<u8> {
    wire::encode_frame(&SensorFrame {
        t_s,
        acc_body_mps2: nalgebra::Vector3::new(0.1, 0.0, -9.8),
        gyro_body_radps: nalgebra::Vector3::zeros(),
        euler_rad: [0.0; 3],
        alt_m: 100.0,
        gnss_vel_ned_mps: Some(nalgebra::Vector3::new(18.0, 0.0, 0.0)),
        pitot_mps: Some(18.0),
        controls: None,
        rho_kgm3: None,
    })
}

fn fly(st: &Station, v: &str, flight: &FlightId, from: u32, to: u32) {
    let obs = &mut NoObserver;
    st.handle(Event::Alive(v.into(), true), obs);
    let cfg = Some((flight.clone(), info(), false));
    st.handle(Event::Config(v.into(), Box::new(cfg)), obs);
    send_frames(st, v, from..to);
}

/// Sends the raw frames `ks` of a flight at 25 Hz (frame k at `0.04 k` s).
fn send_frames(st: &Station, v: &str, ks: std::ops::Range<u32>) {
    for k in ks {
        st.handle(
            Event::frame(v.into(), &frame(f64::from(k) * 0.04)),
            &mut NoObserver,
        );
    }
}

fn state(st: &Station, v: &str) -> (u32, u64, usize) {
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    let buffered = vs.ground.as_ref().map_or(0, |g| g.frames.len());
    (vs.flight, vs.frames, buffered)
}

#[test]
fn a_dropout_keeps_the_flight_a_new_flight_id_or_an_end_starts_the_next() {
    let st = Station::default();
    let (v, first, second) = ("uav-1", FlightId::new(1, 1), FlightId::new(2, 2));
    fly(&st, v, &first, 0, 10);
    assert_eq!(state(&st, v), (1, 10, 10));
    // the link drops and comes back: asked again, same flight id, the ground copy goes on
    st.handle(Event::Alive(v.into(), false), &mut NoObserver);
    let asked = st.handle(Event::Alive(v.into(), true), &mut NoObserver);
    assert_eq!(asked, vec![Action::AskConfig(v.into())]);
    fly(&st, v, &first, 10, 20);
    assert_eq!(state(&st, v), (1, 20, 20));
    // lost, then back with another flight id (it restarted without an end): a new flight
    st.handle(Event::Alive(v.into(), false), &mut NoObserver);
    fly(&st, v, &second, 0, 5);
    assert_eq!(state(&st, v), (2, 5, 5));
    // an end, then the token again: the next flight at once
    let end = EndOfFlight {
        v: PROTOCOL_VERSION,
        vehicle: v.into(),
        flight: second.clone(),
        t_s: 0.16,
        frames_published: 5,
        estimates_published: 0,
        reason: "source ended".into(),
    };
    let acks = st.handle(
        Event::end(v.into(), &protocol::encode(&end)),
        &mut NoObserver,
    );
    let [Action::AckEnd(_, ack)] = &acks[..] else {
        panic!("every frame is here: acknowledged, not {acks:?}");
    };
    assert_eq!((&ack.flight, ack.frames_received), (&second, 5));
    st.handle(Event::Alive(v.into(), false), &mut NoObserver);
    st.handle(Event::Alive(v.into(), true), &mut NoObserver);
    assert_eq!(state(&st, v), (3, 0, 0));
}

#[test]
fn an_end_is_acknowledged_once_and_only_when_every_frame_is_here() {
    let st = Station::default();
    let (v, f) = ("uav-2", FlightId::new(1, 3));
    fly(&st, v, &f, 0, 3);
    let end = EndOfFlight {
        v: PROTOCOL_VERSION,
        vehicle: v.into(),
        flight: f,
        t_s: 0.16,
        frames_published: 5,
        estimates_published: 2,
        reason: "source ended".into(),
    };
    let obs = &mut NoObserver;
    assert!(st
        .handle(Event::end(v.into(), &protocol::encode(&end)), obs)
        .is_empty());
    assert!(st.handle(Event::Miss(v.into(), 1), obs).is_empty());
    // the two estimates, lost for good, are counted
    assert!(st.handle(Event::EstimateMiss(v.into(), 2), obs).is_empty());
    // the fourth frame, recovered late, is still this flight's: every frame and estimate is
    // here or counted lost, acknowledged once
    let acks = st.handle(Event::frame(v.into(), &frame(0.12)), obs);
    assert!(
        matches!(&acks[..], [Action::AckEnd(_, a)]
            if (a.frames_received, a.frames_missed, a.estimates_missed) == (4, 1, 2)),
        "{acks:?}"
    );
    // a forged end that does not parse is refused and counted
    st.handle(Event::end(v.into(), b"{\"v\": 2}"), obs);
    {
        let s = st.state.lock().unwrap();
        assert_eq!(s.vehicles[v].bad_payloads, 1);
        let why = s.vehicles[v].last_refused.clone().unwrap();
        assert!(why.contains("end of flight"), "{why}");
    }
    // a frame after the acknowledged end is the next flight's, whatever the tokens say
    let actions = st.handle(Event::frame(v.into(), &frame(0.0)), obs);
    assert_eq!(actions, vec![Action::AskConfig(v.into())]);
    assert_eq!(state(&st, v), (2, 1, 0));
}

/// Keeps what it is shown.
#[derive(Default)]
struct Seen(Vec<Observation>);

impl StationObserver for Seen {
    fn observe(&mut self, o: &Observation) {
        self.0.push(o.clone());
    }
}

#[test]
fn a_disagreement_that_lasts_raises_one_alarm_which_clears_when_it_ends() {
    let st = Station::default(); // alpha 0.5 deg for 2 s
    let (v, f) = ("uav-3", FlightId::new(1, 4));
    fly(&st, v, &f, 0, 250); // 10 s at 25 Hz
    let (name, ground) = reference_estimates(250);
    let mut seen = Seen::default();
    for k in 0..250u32 {
        let t = f64::from(k) * 0.04;
        // onboard is the ground copy's own estimate, 1 deg more AoA from 2 s to 6 s
        let mut e = ground[&t.to_bits()];
        (e.epoch, e.epoch_start_t_s) = (0, 0.0);
        if (50..150).contains(&k) {
            e.alpha_rad.value += 1f64.to_radians();
        }
        let bytes = wire::encode_estimate(&name, &e).unwrap();
        st.handle(Event::estimate(v.into(), &bytes), &mut seen);
    }
    let alarms: Vec<&Alarm> = seen
        .0
        .iter()
        .filter_map(|o| match o {
            Observation::Alarm { alarm } => Some(alarm),
            _ => None,
        })
        .collect();
    assert_eq!(alarms.len(), 1, "{alarms:?}");
    let a = alarms[0];
    assert_eq!(
        (a.estimator.as_str(), a.quantity.as_str()),
        (name.as_str(), "alpha")
    );
    assert!((a.since_t_s - 2.0).abs() < 1e-9, "{}", a.since_t_s);
    let d = a.max_difference.unwrap();
    assert!((d - 1.0).abs() < 1e-3, "{d}");
    assert_eq!(
        (a.kind, a.threshold.is_some()),
        (AlarmKind::Crosscheck, true)
    );
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    assert_eq!(vs.alarms.len(), 1);
    assert!(!vs.alarms[0].active, "cleared once the difference ended");
    assert_eq!(vs.crosscheck[&name]["alpha"].compared, 250);
    assert_eq!(vs.crosscheck[&name]["beta"].last_difference, 0.0);
    assert_eq!(vs.not_comparable, 0);
    // every estimate was shown to the observer with the ground's estimate of its frame
    let compared = seen
        .0
        .iter()
        .filter(|o| {
            matches!(
                o,
                Observation::Estimate {
                    ground: Some(_),
                    ..
                }
            )
        })
        .count();
    assert_eq!(compared, 250);
}

/// The ground copy's estimates of the first estimator, by frame time, and its name.
#[test]
fn a_failed_pitot_raises_one_alarm_cleared_when_it_recovers_and_alarms_stay_bounded() {
    use airdata::health::monitor::{FailReason, HealthState, PitotVerdict};
    let st = Station::default();
    let (v, f) = ("uav-9", FlightId::new(1, 2));
    fly(&st, v, &f, 0, 250); // 10 s: estimates up to then are plausible
    let mut seen = Seen::default();
    let send = |seen: &mut Seen, t: f64, state: HealthState| {
        let mut e = Estimate::empty(t, 0);
        e.pitot = Some(PitotVerdict {
            state,
            reason: (state == HealthState::Failed).then_some(FailReason::Missing),
            failed_at_s: Some(0.4),
        });
        let bytes = wire::encode_estimate("recommended", &e).unwrap();
        st.handle(Event::estimate(v.into(), &bytes), seen);
    };
    for k in 0..20 {
        let state = if k < 5 {
            HealthState::Healthy
        } else if k < 15 {
            HealthState::Failed
        } else {
            HealthState::Suspect
        };
        send(&mut seen, 0.1 * f64::from(k), state);
    }
    let alarms: Vec<Alarm> = seen
        .0
        .iter()
        .filter_map(|o| match o {
            Observation::Alarm { alarm } => Some(alarm.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(alarms.len(), 1, "{alarms:?}");
    let a = &alarms[0];
    assert_eq!(
        (a.kind, a.reason.as_deref()),
        (AlarmKind::Pitot, Some("missing"))
    );
    assert_eq!((a.since_t_s, a.max_difference), (0.4, None));
    {
        let s = st.state.lock().unwrap();
        assert!(
            !s.vehicles[v].alarms[0].active,
            "cleared once no longer failed"
        );
    }
    // a late verdict (older than the newest) neither raises nor clears
    send(&mut seen, 1.0, HealthState::Failed);
    let late = |seen: &Seen| {
        seen.0
            .iter()
            .filter(|o| matches!(o, Observation::Alarm { .. }))
            .count()
    };
    assert_eq!(late(&seen), 1, "the newest verdict (1.9 s) is suspect");
    send(&mut seen, 1.95, HealthState::Failed);
    assert_eq!(late(&seen), 2);
    send(&mut seen, 1.5, HealthState::Healthy);
    {
        let s = st.state.lock().unwrap();
        let a = s.vehicles[v].alarms.last().unwrap();
        assert!(a.active, "a late healthy verdict does not clear");
    }
    // a failure whose reason changes while failed: the active alarm says so
    let mut e = Estimate::empty(1.97, 0);
    e.pitot = Some(PitotVerdict {
        state: HealthState::Failed,
        reason: Some(FailReason::Stuck),
        failed_at_s: Some(1.96),
    });
    let bytes = wire::encode_estimate("recommended", &e).unwrap();
    st.handle(Event::estimate(v.into(), &bytes), &mut seen);
    {
        let s = st.state.lock().unwrap();
        let a = s.vehicles[v].alarms.last().unwrap();
        assert_eq!((a.reason.as_deref(), a.since_t_s), (Some("stuck"), 1.96));
    }
    send(&mut seen, 1.99, HealthState::Healthy);
    // failing and recovering over and over: the list stays bounded, the drops counted
    for k in 0..(2 * MAX_ALARMS as u32 + 10) {
        let state = [HealthState::Failed, HealthState::Healthy][k as usize % 2];
        send(&mut seen, 2.0 + 0.01 * f64::from(k), state);
    }
    let raised = seen
        .0
        .iter()
        .filter(|o| matches!(o, Observation::Alarm { alarm } if alarm.kind == AlarmKind::Pitot))
        .count();
    // (the reason's change is observed too)
    assert_eq!(raised, 3 + MAX_ALARMS + 5);
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    assert_eq!(vs.alarms.len(), MAX_ALARMS);
    let others = vs
        .alarms
        .iter()
        .filter(|a| a.kind != AlarmKind::Pitot)
        .count();
    // (one observation was the reason's change, not a new alarm)
    assert_eq!(vs.alarms_dropped as usize, raised - 1 + others - MAX_ALARMS);
}

/// The first estimator's estimates of the first `n` frames of [`fly`], computed apart from
/// the station (a fresh estimator, the decoded frames), as onboard would send them.
fn reference_estimates(n: u32) -> (String, BTreeMap<u64, Estimate>) {
    let mut e = build_all(&info(), false).0.remove(0);
    let estimates = (0..n)
        .map(|k| {
            let f = wire::decode_frame(&frame(f64::from(k) * 0.04)).unwrap();
            (f.t_s.to_bits(), wire::wire_view(&e.step(&f)))
        })
        .collect();
    (e.name().to_string(), estimates)
}

fn estimate_bytes(name: &str, mut e: Estimate, epoch: u32, start_t_s: f64) -> Vec<u8> {
    (e.epoch, e.epoch_start_t_s) = (epoch, start_t_s);
    wire::encode_estimate(name, &e).unwrap()
}

/// Sends the onboard estimates `reference` holds of the frames `ks` of [`fly`] (epoch 0).
fn send_estimates(
    st: &Station,
    v: &str,
    (name, reference): (&str, &BTreeMap<u64, Estimate>),
    ks: std::ops::Range<u32>,
) {
    for k in ks {
        let e = reference[&(f64::from(k) * 0.04).to_bits()];
        let bytes = estimate_bytes(name, e, 0, 0.0);
        st.handle(Event::estimate(v.into(), &bytes), &mut NoObserver);
    }
}

#[test]
fn a_forged_frame_or_estimate_far_ahead_is_refused_and_the_flight_goes_on() {
    let st = Station::default();
    let (v, f) = ("uav-4", FlightId::new(1, 5));
    fly(&st, v, &f, 0, 100);
    let obs = &mut NoObserver;
    // a forged frame at t = 1e9, one with no time, then the real flight goes on
    st.handle(Event::frame(v.into(), &frame(1e9)), obs);
    st.handle(Event::frame(v.into(), &frame(f64::NAN)), obs);
    send_frames(&st, v, 100..250);
    let (name, ground) = reference_estimates(250);
    let mut e = ground[&0f64.to_bits()];
    e.t_s = 1e9;
    st.handle(
        Event::estimate(v.into(), &estimate_bytes(&name, e, 0, 0.0)),
        obs,
    );
    for k in 0..250u32 {
        let t = f64::from(k) * 0.04;
        let bytes = estimate_bytes(&name, ground[&t.to_bits()], 0, 0.0);
        st.handle(Event::estimate(v.into(), &bytes), obs);
    }
    {
        let s = st.state.lock().unwrap();
        let vs = &s.vehicles[v];
        assert_eq!(vs.frames, 250, "every real frame, neither forged one");
        assert_eq!(vs.ground.as_ref().unwrap().frames.len(), 250);
        // the forged estimate waits for its frames, out of the history and the latest
        assert_eq!(vs.bad_payloads, 2, "{:?}", vs.last_refused);
        assert_eq!(vs.ahead.len(), 1);
        assert!((vs.latest_onboard[&name].t_s - 9.96).abs() < 1e-9);
        assert!(vs.history[&name].iter().all(|p| p.onboard.t_s < 10.0));
        assert!(vs.alarms.is_empty(), "{:?}", vs.alarms);
        assert_eq!(vs.crosscheck[&name]["alpha"].compared, 250);
        assert_eq!(vs.not_comparable, 0);
    }
    // which never come: after 500 more frames it is refused
    send_frames(&st, v, 250..760);
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    assert_eq!(vs.bad_payloads, 3, "{:?}", vs.last_refused);
    assert!(vs.ahead.is_empty());
    assert!((vs.latest_onboard[&name].t_s - 9.96).abs() < 1e-9);
}

/// A frame stream met late may still be recovering while its estimates flow: estimates
/// far ahead of the latest frame wait for the frames, and are then taken and compared
/// like the others (session 24's mid-flight test refused them in 2 runs of 40).
#[test]
fn estimates_far_ahead_of_a_recovering_frame_stream_wait_for_it() {
    let st = Station::default();
    let (v, f) = ("uav-16", FlightId::new(1, 16));
    fly(&st, v, &f, 0, 50);
    let (name, reference) = reference_estimates(250);
    send_estimates(&st, v, (&name, &reference), 0..250);
    {
        let s = st.state.lock().unwrap();
        let vs = &s.vehicles[v];
        // those more than 5 s past the latest frame (1.96 s)
        assert_eq!(vs.ahead.len(), 250 - 175);
        assert_eq!(vs.bad_payloads, 0);
    }
    send_frames(&st, v, 50..250);
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    assert!(vs.ahead.is_empty() && vs.held_estimates.is_empty());
    assert_eq!(vs.onboard_estimates, 250);
    assert_eq!(vs.crosscheck[&name]["alpha"].compared, 250);
    assert_eq!((vs.not_comparable, vs.bad_payloads), (0, 0));
    assert_eq!(vs.history[&name].len(), 250);
    assert!(vs.history[&name].iter().all(|p| p.ground.is_some()));
}

#[test]
fn a_real_time_jump_is_followed_once_confirmed_without_losing_a_frame() {
    let st = Station::default();
    let (v, f) = ("uav-5", FlightId::new(1, 6));
    fly(&st, v, &f, 0, 100);
    // the log's time jumps by 200 s (no loss reported): held, then all used
    let mut seen = Seen::default();
    for k in 0..60 {
        let t = 200.0 + f64::from(k) * 0.04;
        st.handle(Event::frame(v.into(), &frame(t)), &mut seen);
        let shown = seen.0.len();
        assert_eq!(shown, if k < 49 { 0 } else { k as usize + 1 }, "at {k}");
    }
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    assert_eq!((vs.frames, vs.bad_payloads), (160, 0));
}

#[test]
fn vehicles_beyond_the_limit_are_refused_and_counted() {
    let limits = StationLimits {
        max_vehicles: 2,
        ..Default::default()
    };
    let st = Station::with_limits(CrossCheckConfig::default(), limits);
    let mut seen = Seen::default();
    for v in ["a", "b", "c", "c"] {
        st.handle(Event::Alive(v.into(), true), &mut seen);
        st.handle(Event::frame(v.into(), &frame(0.0)), &mut seen);
    }
    let s = st.state.lock().unwrap();
    assert_eq!(s.vehicles.keys().collect::<Vec<_>>(), ["a", "b"]);
    assert_eq!(s.refused_vehicles, 4);
    assert_eq!(s.last_refused_vehicle.as_deref(), Some("c"));
    assert!(seen.0.iter().all(|o| o.vehicle() != "c"));
}

#[test]
fn at_the_limit_the_vehicle_lost_longest_ago_makes_room_never_a_live_one() {
    let limits = StationLimits {
        max_vehicles: 3,
        ..Default::default()
    };
    let st = Station::with_limits(CrossCheckConfig::default(), limits);
    let mut seen = Seen::default();
    for v in ["a", "b", "c"] {
        st.handle(Event::Alive(v.into(), true), &mut seen);
    }
    // b goes first, then c; a stays
    st.handle(Event::Alive("b".into(), false), &mut seen);
    st.handle(Event::Alive("c".into(), false), &mut seen);
    st.handle(Event::Alive("d".into(), true), &mut seen);
    st.handle(Event::Alive("e".into(), true), &mut seen);
    // d took b's place, e took c's; now a, d and e are alive: c's return and f are refused
    st.handle(Event::Alive("c".into(), true), &mut seen);
    st.handle(Event::Alive("f".into(), true), &mut seen);
    let s = st.state.lock().unwrap();
    assert_eq!(s.vehicles.keys().collect::<Vec<_>>(), ["a", "d", "e"]);
    assert_eq!(s.forgotten_vehicles, 2);
    assert_eq!(s.refused_vehicles, 2);
    let forgotten: Vec<&str> = seen
        .0
        .iter()
        .filter(|o| matches!(o, Observation::Forgotten { .. }))
        .map(|o| o.vehicle())
        .collect();
    assert_eq!(forgotten, ["b", "c"]);
}

#[test]
fn alternating_epochs_replay_at_most_once_a_second_and_history_is_bounded() {
    let limits = StationLimits {
        max_history_points: 100,
        ..Default::default()
    };
    let st = Station::with_limits(CrossCheckConfig::default(), limits);
    let (v, f) = ("uav-6", FlightId::new(1, 7));
    fly(&st, v, &f, 0, 250);
    let (name, ground) = reference_estimates(250);
    // 10 s of estimates whose epoch alternates (0 from t = 0, 1 from t = 2 s)
    for k in 0..250u32 {
        let t = f64::from(k) * 0.04;
        let (epoch, start) = if k % 2 == 0 { (0, 0.0) } else { (1, 2.0) };
        let bytes = estimate_bytes(&name, ground[&t.to_bits()], epoch, start);
        st.handle(Event::estimate(v.into(), &bytes), &mut NoObserver);
    }
    // and 1000 with the time frozen
    for _ in 0..1000 {
        let bytes = estimate_bytes(&name, ground[&4f64.to_bits()], 0, 0.0);
        st.handle(Event::estimate(v.into(), &bytes), &mut NoObserver);
    }
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    let replays = vs.ground.as_ref().unwrap().replays;
    assert!((1..=11).contains(&replays), "{replays} replays");
    // (half of them wanted a replay within the second after one)
    assert!(vs.not_comparable >= 100, "{}", vs.not_comparable);
    assert_eq!(vs.history[&name].len(), 100);
}

#[test]
fn a_huge_junk_payload_is_refused_in_the_callback_and_not_held() {
    let junk = vec![0xA5u8; 100_000_000];
    let t = std::time::Instant::now();
    let ev = Event::frame("uav-7".into(), &junk);
    assert!(t.elapsed().as_millis() < 100, "{:?}", t.elapsed());
    assert!(
        matches!(ev, Event::Frame(_, Err(Refused::Frame(_)))),
        "{ev:?}"
    );
    // what is queued is the reason, not the payload
    assert!(std::mem::size_of_val(&ev) < 1024);
    let st = Station::default();
    st.handle(Event::Alive("uav-7".into(), true), &mut NoObserver);
    st.handle(ev, &mut NoObserver);
    let s = st.state.lock().unwrap();
    assert_eq!(s.vehicles["uav-7"].bad_payloads, 1);
}

#[test]
fn the_ground_copy_keeps_what_a_fresh_estimator_computes_of_the_same_frames() {
    let st = Station::default();
    let (v, f) = ("uav-9", FlightId::new(1, 9));
    fly(&st, v, &f, 0, 250);
    let (name, reference) = reference_estimates(250);
    let s = st.state.lock().unwrap();
    let g = s.vehicles[v].ground.as_ref().unwrap();
    assert_eq!(g.estimators[0].name(), name);
    let kept = g.by_t[0].to_map();
    assert_eq!(kept.len(), 250);
    for (t, e) in &reference {
        assert_eq!(kept[t], Compared::of(e), "t = {}", f64::from_bits(*t));
    }
    // the API's latest is the whole estimate of the last frame
    let latest = s.vehicles[v].latest_ground();
    assert_eq!(latest[&name], *reference.values().last().unwrap());
}

#[test]
fn what_is_kept_per_frame_and_per_history_point_stays_small() {
    // (the ground copy keeps one per frame and estimator, the history one per estimate for
    // 300 s: a whole Estimate (576 bytes) in both was 24 MB of history per vehicle by 300 s)
    let (kept, point) = (
        std::mem::size_of::<Compared>(),
        std::mem::size_of::<HistoryPoint>(),
    );
    let whole = std::mem::size_of::<Estimate>();
    eprintln!("Compared {kept} B, HistoryPoint {point} B, Estimate {whole} B");
    assert!(kept <= 64 && point <= whole / 2, "{kept} {point} {whole}");
}

#[test]
fn a_late_no_configuration_answer_does_not_keep_a_configured_flight_suspended() {
    // (a dropout asked again: the first question's "none" came before the second's answer)
    let st = Station::default();
    let (v, f) = ("uav-10", FlightId::new(1, 10));
    let obs = &mut NoObserver;
    st.handle(Event::Alive(v.into(), true), obs);
    st.handle(Event::Config(v.into(), Box::new(None)), obs);
    let cfg = Some((f.clone(), info(), false));
    st.handle(Event::Config(v.into(), Box::new(cfg)), obs);
    send_frames(&st, v, 0..50);
    let (name, reference) = reference_estimates(50);
    let e = reference[&(49.0f64 * 0.04).to_bits()];
    let mut seen = Seen::default();
    st.handle(
        Event::estimate(v.into(), &estimate_bytes(&name, e, 0, 0.0)),
        &mut seen,
    );
    let s = st.state.lock().unwrap();
    assert_eq!(s.vehicles[v].suspended, None);
    assert!(
        seen.0.iter().any(|o| matches!(
            o,
            Observation::Estimate {
                ground: Some(_),
                ..
            }
        )),
        "not cross-checked"
    );
}

#[test]
fn a_frame_recovered_late_does_not_take_the_latest_ground_estimate_back() {
    let st = Station::default();
    let (v, f) = ("uav-11", FlightId::new(1, 11));
    fly(&st, v, &f, 0, 100);
    // frame 10 again, late (a recovered one): kept in its place, not the latest
    st.handle(Event::frame(v.into(), &frame(0.4)), &mut NoObserver);
    let s = st.state.lock().unwrap();
    let latest = s.vehicles[v].latest_ground();
    assert!(latest.values().all(|e| e.t_s == 99.0 * 0.04), "{latest:?}");
}

/// Onboard estimates that come before the vehicle's configuration (a flight met late, or
/// a configuration answered after the first frames) are held and cross-checked once it
/// comes, against the ground copy's run over the frames held with them: every one
/// compared, a disagreement among them raises its alarm at its own time, and the history
/// points get their ground estimates.
#[test]
fn estimates_before_the_configuration_are_cross_checked_once_it_comes() {
    let st = Station::default();
    let (v, f) = ("uav-12", FlightId::new(1, 12));
    let obs = &mut NoObserver;
    st.handle(Event::Alive(v.into(), true), obs);
    let (name, reference) = reference_estimates(200);
    for k in 0..200u32 {
        let t = f64::from(k) * 0.04;
        st.handle(Event::frame(v.into(), &frame(t)), obs);
        // onboard 1 deg more AoA from 2 s to 6 s
        let mut e = reference[&t.to_bits()];
        if (50..150).contains(&k) {
            e.alpha_rad.value += 1f64.to_radians();
        }
        let bytes = estimate_bytes(&name, e, 0, 0.0);
        st.handle(Event::estimate(v.into(), &bytes), obs);
    }
    {
        let s = st.state.lock().unwrap();
        let vs = &s.vehicles[v];
        assert!(!vs.has_ground_copy());
        assert!(vs.crosscheck.is_empty());
        assert!(vs.history[&name].iter().all(|p| p.ground.is_none()));
    }
    let mut seen = Seen::default();
    let cfg = Some((f, info(), false));
    st.handle(Event::Config(v.into(), Box::new(cfg)), &mut seen);
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    assert_eq!(vs.crosscheck[&name]["alpha"].compared, 200);
    assert_eq!(vs.not_comparable, 0);
    assert!(vs.held_estimates.is_empty());
    let h = &vs.history[&name];
    assert_eq!(h.len(), 200);
    for p in h {
        let ge = p.ground.expect("compared");
        let expected = Compared::of(&reference[&p.onboard.t_s.to_bits()]);
        assert_eq!(ge, expected, "t = {}", p.onboard.t_s);
    }
    let alarms: Vec<&Alarm> = seen
        .0
        .iter()
        .filter_map(|o| match o {
            Observation::Alarm { alarm } => Some(alarm),
            _ => None,
        })
        .collect();
    assert_eq!(alarms.len(), 1, "{alarms:?}");
    assert_eq!(alarms[0].quantity, "alpha");
    assert!((alarms[0].since_t_s - 2.0).abs() < 1e-9);
    // each one compared late goes to the observers (the recorder's cross-check series)
    let late: Vec<(f64, f64)> = seen
        .0
        .iter()
        .filter_map(|o| match o {
            Observation::LateComparison {
                t_s,
                onboard,
                ground,
                ..
            } => Some((*t_s, (onboard.alpha_rad - ground.alpha_rad).to_degrees())),
            _ => None,
        })
        .collect();
    assert_eq!(late.len(), 200);
    for (k, (t, d)) in late.iter().enumerate() {
        let expected = if (50..150).contains(&k) { 1.0 } else { 0.0 };
        assert!((t - k as f64 * 0.04).abs() < 1e-9, "in time order");
        assert!((d - expected).abs() < 1e-9, "t = {t}: {d} deg");
    }
    assert!(!vs.alarms[0].active, "cleared: the last estimates agree");
}

/// What the ground copy cannot compare is counted, never lost silently: estimates held
/// beyond the bound (the oldest go), those of a vehicle whose configuration never comes,
/// and one of a frame that never came. Those held are compared as their frames run, so
/// all of them are, more than the copy keeps of its own (600 frames).
#[test]
fn estimates_that_cannot_be_compared_are_counted() {
    let st = Station::default();
    let obs = &mut NoObserver;
    let (name, reference) = reference_estimates(1000);
    let est = |k: u32| estimate_bytes(&name, reference[&(f64::from(k) * 0.04).to_bits()], 0, 0.0);
    // 1000 frames and 5000 estimates (each five times) before the configuration: the newest
    // 4200 are held (frames 160 to 999)
    let (v, f) = ("uav-13", FlightId::new(1, 13));
    st.handle(Event::Alive(v.into(), true), obs);
    send_frames(&st, v, 0..1000);
    for k in 0..1000u32 {
        for _ in 0..5 {
            st.handle(Event::estimate(v.into(), &est(k)), obs);
        }
    }
    let cfg = Some((f, info(), false));
    st.handle(Event::Config(v.into(), Box::new(cfg)), obs);
    {
        let s = st.state.lock().unwrap();
        let vs = &s.vehicles[v];
        assert_eq!(vs.crosscheck[&name]["alpha"].compared, 4200);
        assert_eq!(vs.not_comparable, 800);
    }
    // the estimate of a frame that never came: held until a later frame has run, then
    // counted
    let mut late = reference[&(999.0f64 * 0.04).to_bits()];
    late.t_s = 40.0;
    st.handle(
        Event::estimate(v.into(), &estimate_bytes(&name, late, 0, 0.0)),
        obs,
    );
    {
        let s = st.state.lock().unwrap();
        assert_eq!(s.vehicles[v].held_estimates.len(), 1);
    }
    st.handle(Event::frame(v.into(), &frame(40.04)), obs);
    {
        let s = st.state.lock().unwrap();
        assert!(s.vehicles[v].held_estimates.is_empty());
        assert_eq!(s.vehicles[v].not_comparable, 801);
    }
    // a vehicle that says it has no configuration: its held estimates are not comparable
    let w = "uav-14";
    st.handle(Event::Alive(w.into(), true), obs);
    for k in 0..10u32 {
        st.handle(Event::frame(w.into(), &frame(f64::from(k) * 0.04)), obs);
        st.handle(Event::estimate(w.into(), &est(k)), obs);
    }
    st.handle(Event::Config(w.into(), Box::new(None)), obs);
    st.handle(Event::estimate(w.into(), &est(10)), obs);
    let s = st.state.lock().unwrap();
    let ws = &s.vehicles[w];
    assert!(ws.held_estimates.is_empty());
    assert_eq!(ws.not_comparable, 11);
}

/// An estimate that comes ahead of its frame (on its own stream) waits for it and is
/// compared when it has run.
#[test]
fn an_estimate_ahead_of_its_frame_is_compared_when_the_frame_comes() {
    let st = Station::default();
    let (v, f) = ("uav-15", FlightId::new(1, 15));
    fly(&st, v, &f, 0, 50);
    let (name, reference) = reference_estimates(60);
    send_estimates(&st, v, (&name, &reference), 0..60);
    {
        let s = st.state.lock().unwrap();
        let vs = &s.vehicles[v];
        assert_eq!(vs.crosscheck[&name]["alpha"].compared, 50);
        assert_eq!(vs.held_estimates.len(), 10);
    }
    send_frames(&st, v, 50..60);
    let s = st.state.lock().unwrap();
    let vs = &s.vehicles[v];
    assert_eq!(vs.crosscheck[&name]["alpha"].compared, 60);
    assert_eq!((vs.not_comparable, vs.held_estimates.len()), (0, 0));
    assert!(vs.history[&name].iter().all(|p| p.ground.is_some()));
    assert_eq!(vs.crosscheck[&name]["alpha"].last_difference, 0.0);
}
