//! The station's core: one event in, the state updated and what was seen out (for the
//! observer, shown once the state is unlocked). No Zenoh, no disk: unit-tested directly.

use super::limits::{EstimateTime, FrameTime};
use super::vehicle::{AheadEstimate, EstimateAt, GroundCopy, HeldEstimate, MAX_ALARMS};
use super::{
    differences, Alarm, AlarmKind, Compared, CrossCheckConfig, Event, HistoryPoint, Observation,
    StationLimits, StationState, VehicleState, QUANTITIES,
};
use airdata::estimators::{AircraftInfo, Estimate, SensorFrame};
use airdata::health::monitor::HealthState;
use airdata::protocol::FlightId;
use std::time::Instant;

/// Why a vehicle is not cross-checked when its configuration never came.
const NO_CONFIGURATION: &str = "the vehicle did not report its configuration";

/// Raw frames held per vehicle until its configuration arrives (about 200 s at 50 Hz).
const MAX_PENDING: usize = 10_000;

/// Onboard estimates held per vehicle until their frames have run in the ground copy
/// (seven estimators' of 600 frames: 60 s at 10 Hz).
const MAX_HELD_ESTIMATES: usize = 4200;

/// Onboard estimates held per vehicle while they are far ahead of its latest frame (a
/// frame stream still recovering: seven estimators' of 14 s at 10 Hz; whole estimates, so
/// fewer), and the frames one waits for them at most before it is refused (10 s at
/// 50 Hz: a forged time never gets in).
const MAX_AHEAD_ESTIMATES: usize = 1000;
const MAX_AHEAD_FRAMES: u64 = 500;

/// Applies one event to the state; what it saw goes to `seen`, in order.
pub(super) fn apply(
    st: &mut StationState,
    cfg: &CrossCheckConfig,
    limits: &StationLimits,
    ev: Event,
    seen: &mut Vec<Observation>,
) {
    if let Event::Miss(v, n) | Event::EstimateMiss(v, n) = &ev {
        if v.is_empty() {
            st.unattributed_missed += u64::from(*n);
            if st.log_limit.unattributed.allow(Instant::now()).is_some() {
                tracing::warn!(
                    total = st.unattributed_missed,
                    "{n} samples of a publisher not mapped to a vehicle lost"
                );
            }
            return;
        }
    }
    st.malformed_payloads += u64::from(ev.is_malformed());
    let v = ev.vehicle();
    if !st.vehicles.contains_key(v) && st.vehicles.len() >= limits.max_vehicles {
        // room for it: the vehicle lost longest ago is forgotten (never one that is alive)
        let oldest = st
            .vehicles
            .iter()
            .filter(|(_, vs)| !vs.alive)
            .min_by_key(|(_, vs)| vs.last_seen)
            .map(|(id, _)| id.clone());
        if let Some(id) = oldest {
            st.vehicles.remove(&id);
            st.forgotten_vehicles += 1;
            seen.push(Observation::Forgotten { vehicle: id });
        }
    }
    if !st.vehicles.contains_key(v) && st.vehicles.len() >= limits.max_vehicles {
        if let Some(held) = st.log_limit.refused_vehicle.allow(Instant::now()) {
            tracing::warn!(
                refused_since_last_line = held,
                "vehicle '{v}' refused: {} vehicles followed already (the limit)",
                st.vehicles.len()
            );
        }
        st.refused_vehicles += 1;
        st.last_refused_vehicle = Some(v.to_string());
        return;
    }
    st.events += 1;
    let event_no = st.events;
    let vs = st.vehicles.entry(v.to_string()).or_default();
    vs.last_seen = event_no;
    match ev {
        Event::Alive(v, alive) => {
            vs.token(alive);
            seen.push(Observation::Alive { vehicle: v, alive });
        }
        Event::Config(v, config) => {
            if let Some((flight, info, has_controls)) = *config {
                configured(vs, (cfg, limits), v, flight, info, has_controls, seen);
            } else if vs.ground.is_none() {
                // (a copy that runs already goes on: the question was a dropout's)
                vs.pending.clear();
                vs.drop_held_estimates();
                vs.suspended = Some(NO_CONFIGURATION.into());
            }
        }
        Event::Miss(v, n) => {
            vs.missed += u64::from(n);
            vs.timeline.expect_jump = true;
            vs.gap(format!("{n} raw frames lost and not recovered"));
            let t_s = vs.gap_t_s.filter(|t| t.is_finite());
            seen.push(Observation::Gap {
                vehicle: v,
                missed: n,
                t_s,
            });
        }
        Event::EstimateMiss(v, n) => {
            vs.estimates_missed += u64::from(n);
            if vs.refusal_log.allow(Instant::now()).is_some() {
                tracing::warn!(vehicle = %v, "{n} onboard estimates lost and not recovered");
            }
        }
        Event::Frame(v, frame) => {
            vs.after_end();
            match frame.map(|f| vs.timeline.frame(f, limits)) {
                Ok(FrameTime::Use(frames)) => {
                    for f in frames {
                        frame_in(vs, (cfg, limits), &v, f, seen);
                        seen.push(Observation::Frame {
                            vehicle: v.clone(),
                            frame: f,
                        });
                    }
                }
                Ok(FrameTime::Held) => {}
                Ok(FrameTime::Refuse(why)) => vs.refuse(why),
                Err(why) => vs.refuse(why.to_string()),
            }
            release_ahead(vs, (cfg, limits), &v, seen);
            let dropped = std::mem::take(&mut vs.timeline.dropped);
            if dropped > 0 {
                vs.refuse_many(dropped, format!(
                    "{dropped} raw frames more than {} s ahead of the vehicle's time, not followed by its next frames",
                    limits.max_time_jump_s
                ));
            }
        }
        Event::Estimate(v, estimate) => {
            vs.after_end();
            match estimate {
                Ok((name, e)) => match vs.timeline.estimate(&e, limits) {
                    EstimateTime::Now => estimate_in(vs, cfg, limits, v, name, e, seen),
                    EstimateTime::Ahead => hold_ahead(vs, name, e),
                    EstimateTime::Refuse(why) => {
                        vs.refuse(format!("bad estimate of {name}: {why}"))
                    }
                },
                Err(why) => vs.refuse(why.to_string()),
            }
        }
        Event::Status(_, status) => match status {
            Ok(s) => vs.status = Some(s),
            Err(why) => vs.refuse(why.to_string()),
        },
        Event::End(v, end) => match end {
            Ok(end) => {
                tracing::debug!(
                    vehicle = %v,
                    frames = vs.frames,
                    missed = vs.missed,
                    frames_published = end.frames_published,
                    estimates = vs.onboard_estimates,
                    estimates_missed = vs.estimates_missed,
                    estimates_published = end.estimates_published,
                    "end of flight"
                );
                seen.push(Observation::End {
                    vehicle: v,
                    end: end.clone(),
                    frames_received: vs.frames,
                });
                vs.end = Some(end);
            }
            Err(why) => vs.refuse(why.to_string()),
        },
    }
}

/// The vehicle's configuration arrived: its ground copy starts on exactly its model, from
/// the frames held until now, and the onboard estimates held with them are compared.
fn configured(
    vs: &mut VehicleState,
    (cfg, limits): (&CrossCheckConfig, &StationLimits),
    v: String,
    flight: FlightId,
    info: AircraftInfo,
    has_controls: bool,
    seen: &mut Vec<Observation>,
) {
    match &vs.flight_id {
        // the same flight after a dropout: its ground copy goes on
        Some(f) if *f == flight && vs.ground.is_some() => return,
        // another flight, the last one never ended: what came since the token returned is
        // mixed with it and goes too
        Some(f) if *f != flight => {
            vs.start_flight();
            vs.config_asked = vs.flight;
        }
        _ => {}
    }
    vs.flight_id = Some(flight);
    vs.alpha_stall_rad = info.model.as_ref().map(|m| m.alpha_stall_rad);
    seen.push(Observation::Aircraft {
        vehicle: v.clone(),
        alpha_stall_rad: vs.alpha_stall_rad,
    });
    // (an earlier question's "no configuration" may have come first: a dropout asked again)
    if vs.suspended.as_deref() == Some(NO_CONFIGURATION) {
        vs.suspended = None;
    }
    vs.ground = Some(GroundCopy::new(info, has_controls));
    // the held frames run in the order they came, and each held estimate is compared as
    // soon as its frame has run (so none waits beyond the estimates the copy keeps)
    for f in std::mem::take(&mut vs.pending) {
        run_frame(vs, (cfg, limits), &v, f, seen);
    }
}

/// A frame through the ground copy, then the held onboard estimates it lets compare
/// (those of frames up to its time).
fn run_frame(
    vs: &mut VehicleState,
    (cfg, limits): (&CrossCheckConfig, &StationLimits),
    v: &str,
    f: SensorFrame,
    seen: &mut Vec<Observation>,
) {
    let t_s = f.t_s;
    let Some(g) = vs.ground.as_mut() else {
        return;
    };
    g.step(f);
    while vs.held_estimates.front().is_some_and(|h| h.at.t_s <= t_s) {
        let Some(h) = vs.held_estimates.pop_front() else {
            break;
        };
        if let Some(ge) = compare(cfg, limits, v, vs, &h.name, h.at, &h.onboard, seen) {
            vs.history_ground(&h.name, h.at.t_s, ge);
            seen.push(Observation::LateComparison {
                vehicle: v.to_string(),
                name: h.name,
                t_s: h.at.t_s,
                onboard: h.onboard,
                ground: ge,
            });
        }
    }
}

/// A raw frame: counted, held until the configuration comes, or run through the ground copy.
fn frame_in(
    vs: &mut VehicleState,
    ctx: (&CrossCheckConfig, &StationLimits),
    v: &str,
    f: SensorFrame,
    seen: &mut Vec<Observation>,
) {
    vs.frames += 1;
    vs.last_frame_t_s = Some(f.t_s);
    if vs.ground.is_none() && vs.suspended.is_none() {
        if vs.pending.len() < MAX_PENDING {
            vs.pending.push(f);
        } else {
            vs.pending.clear();
            vs.drop_held_estimates();
            vs.suspended = Some(format!(
                "no configuration after {MAX_PENDING} frames: no ground copy"
            ));
        }
    }
    run_frame(vs, ctx, v, f, seen);
}

/// An onboard estimate: kept, compared with the ground copy's, added to the history
/// (at most `history_s` of flight time and `max_history_points`).
fn estimate_in(
    vs: &mut VehicleState,
    cfg: &CrossCheckConfig,
    limits: &StationLimits,
    v: String,
    name: String,
    e: Estimate,
    seen: &mut Vec<Observation>,
) {
    vs.onboard_estimates += 1;
    // (the latest is the newest: one that came late does not replace it)
    if vs.latest_onboard.get(&name).is_none_or(|l| e.t_s >= l.t_s) {
        vs.latest_onboard.insert(name.clone(), e);
    }
    let (at, onboard) = (EstimateAt::of(&e), Compared::of(&e));
    // (ahead of its frame: the estimate may come first, on its own stream)
    let ground = if vs.ground.as_ref().is_some_and(|g| at.t_s <= g.latest_t_s) {
        compare(cfg, limits, &v, vs, &name, at, &onboard, seen)
    } else {
        hold_estimate(vs, &name, at, onboard);
        None
    };
    pitot_alarm(vs, &v, &name, &e, seen);
    let h = vs.history.entry(name.clone()).or_default();
    h.push_back(HistoryPoint {
        onboard: (&e).into(),
        ground,
    });
    while h.len() > limits.max_history_points.max(1)
        || h.front()
            .is_some_and(|p| e.t_s - p.onboard.t_s > cfg.history_s)
    {
        h.pop_front();
    }
    seen.push(Observation::Estimate {
        vehicle: v,
        name,
        onboard: e,
        ground,
    });
}

/// An onboard estimate far ahead of the vehicle's latest frame: held in time order (at
/// most [`MAX_AHEAD_ESTIMATES`]: beyond, the farthest ahead is refused, the nearest being
/// the likeliest real).
fn hold_ahead(vs: &mut VehicleState, name: String, e: Estimate) {
    if vs.ahead.len() >= MAX_AHEAD_ESTIMATES {
        if vs.ahead.back().is_some_and(|b| b.e.t_s <= e.t_s) {
            vs.refuse(ahead_refusal(&name, &e, "more estimates ahead than held"));
            return;
        }
        if let Some(b) = vs.ahead.pop_back() {
            vs.refuse(ahead_refusal(
                &b.name,
                &b.e,
                "more estimates ahead than held",
            ));
        }
    }
    let k = vs.ahead.partition_point(|a| a.e.t_s <= e.t_s);
    let at_frames = vs.frames;
    vs.ahead.insert(k, AheadEstimate { name, e, at_frames });
}

/// After frames came: the estimates held ahead that they caught up with are taken, and
/// those that waited [`MAX_AHEAD_FRAMES`] frames in vain are refused.
fn release_ahead(
    vs: &mut VehicleState,
    (cfg, limits): (&CrossCheckConfig, &StationLimits),
    v: &str,
    seen: &mut Vec<Observation>,
) {
    while vs
        .ahead
        .front()
        .is_some_and(|a| vs.timeline.estimate(&a.e, limits) == EstimateTime::Now)
    {
        let Some(a) = vs.ahead.pop_front() else {
            break;
        };
        estimate_in(vs, cfg, limits, v.to_string(), a.name, a.e, seen);
    }
    while vs
        .ahead
        .back()
        .is_some_and(|a| vs.frames.saturating_sub(a.at_frames) > MAX_AHEAD_FRAMES)
    {
        if let Some(a) = vs.ahead.pop_back() {
            vs.refuse(ahead_refusal(&a.name, &a.e, "its frames never came"));
        }
    }
}

fn ahead_refusal(name: &str, e: &Estimate, why: &str) -> String {
    format!(
        "bad estimate of {name}: at t = {} s, ahead of the latest frame: {why}",
        e.t_s
    )
}

/// An onboard estimate whose frame the ground copy has not run (the configuration has
/// not come, or the estimate came ahead of its frame): held in frame time order (the
/// latest [`MAX_HELD_ESTIMATES`]) to be compared once its frame has run; not comparable
/// (and counted so) while cross-checking is suspended, or beyond the bound.
fn hold_estimate(vs: &mut VehicleState, name: &str, at: EstimateAt, onboard: Compared) {
    if vs.suspended.is_some() {
        vs.not_comparable += 1;
        return;
    }
    if vs.held_estimates.len() >= MAX_HELD_ESTIMATES {
        vs.held_estimates.pop_front();
        vs.not_comparable += 1;
    }
    // (after those of the same time: each estimator's stay in the order they came)
    let k = vs.held_estimates.partition_point(|h| h.at.t_s <= at.t_s);
    vs.held_estimates.insert(
        k,
        HeldEstimate {
            name: name.to_string(),
            at,
            onboard,
        },
    );
}

/// Compares an onboard estimate (of the frame and epoch `at`, its values `onboard`) with
/// the ground copy's estimate of the same frame, updates the cross-check and raises
/// alarms; returns the ground estimate when the two were comparable. One that is not
/// (the copy cannot be brought to the same data, or it does not hold that frame's
/// estimate: the frame was lost, has not come, or is older than the copy keeps) is
/// counted in `not_comparable`.
#[allow(clippy::too_many_arguments)]
fn compare(
    cfg: &CrossCheckConfig,
    limits: &StationLimits,
    v: &str,
    vs: &mut VehicleState,
    name: &str,
    at: EstimateAt,
    onboard: &Compared,
    seen: &mut Vec<Observation>,
) -> Option<Compared> {
    let Some(g) = vs.ground.as_mut() else {
        vs.not_comparable += 1;
        return None;
    };
    // the ground copy must run on the same frames as onboard: from the epoch's first frame
    // on, including onboard restarts
    if !g.sync(
        name,
        at.epoch,
        at.epoch_start_t_s,
        at.t_s,
        limits.min_replay_interval_s,
    ) {
        vs.not_comparable += 1;
        return None;
    }
    if vs.gap_t_s.is_some_and(|gap| at.epoch_start_t_s > gap) {
        // an epoch that started after the gap runs on complete data again
        vs.suspended = None;
        vs.gap_t_s = None;
    }
    if vs.suspended.is_some() {
        vs.not_comparable += 1;
        return None;
    }
    let ground = vs
        .ground
        .as_ref()
        .and_then(|g| g.estimates_of(name))
        .and_then(|m| m.get(at.t_s).copied());
    let Some(ge) = ground else {
        vs.not_comparable += 1;
        return None;
    };
    let thresholds = cfg.thresholds();
    for (k, d) in differences(onboard, &ge).into_iter().enumerate() {
        check(
            vs,
            cfg,
            v,
            name,
            at.t_s,
            QUANTITIES[k],
            d.abs(),
            thresholds[k],
            seen,
        );
    }
    Some(ge)
}

/// The link dropped `n` samples on a full queue: whatever they were, no vehicle's ground copy
/// can be trusted to hold the same frames until its next onboard restart.
pub(super) fn overloaded(st: &mut StationState, n: u64) {
    if let Some(held) = st.log_limit.overloaded.allow(Instant::now()) {
        tracing::warn!(
            drops_since_last_line = held,
            total = st.dropped_events,
            "{n} samples dropped: the station's queue was full"
        );
    }
    for vs in st.vehicles.values_mut().filter(|vs| vs.ground.is_some()) {
        vs.gap(format!("station overloaded: {n} samples dropped"));
    }
}

/// One quantity's |difference| against its threshold: an alarm once it has lasted
/// [`CrossCheckConfig::persist_s`], cleared when it is back under.
#[allow(clippy::too_many_arguments)]
fn check(
    vs: &mut VehicleState,
    cfg: &CrossCheckConfig,
    v: &str,
    name: &str,
    t_s: f64,
    q: &str,
    d: f64,
    th: f64,
    seen: &mut Vec<Observation>,
) {
    let s = vs
        .crosscheck
        .entry(name.to_string())
        .or_default()
        .entry(q.to_string())
        .or_default();
    s.compared += 1;
    s.last_difference = d;
    let mut active = vs.alarms.iter_mut().filter(|a| {
        a.active && a.kind == AlarmKind::Crosscheck && a.estimator == name && a.quantity == q
    });
    // (a NaN difference does not exceed: never an alarm of NaN)
    let exceeding = d > th;
    if !exceeding {
        s.exceeding_since_t_s = None;
        active.for_each(|a| a.active = false);
        return;
    }
    let since = *s.exceeding_since_t_s.get_or_insert(t_s);
    if t_s - since < cfg.persist_s {
        return;
    }
    if let Some(a) = active.next() {
        a.max_difference = Some(a.max_difference.map_or(d, |m| m.max(d)));
        return;
    }
    tracing::warn!(vehicle = %v, estimator = name, quantity = q, difference = d, "cross-check alarm");
    let alarm = Alarm {
        vehicle: v.to_string(),
        kind: AlarmKind::Crosscheck,
        estimator: name.to_string(),
        quantity: q.to_string(),
        since_t_s: since,
        max_difference: Some(d),
        threshold: Some(th),
        reason: None,
        active: true,
    };
    push_alarm(vs, alarm, seen);
}

/// The onboard monitor's verdict on the pitot: an alarm when it declares the pitot failed,
/// cleared when it is no longer failed (data missing that came back).
fn pitot_alarm(
    vs: &mut VehicleState,
    v: &str,
    name: &str,
    e: &Estimate,
    seen: &mut Vec<Observation>,
) {
    let Some(p) = e.pitot else {
        return;
    };
    // only the newest verdict counts: one that came late neither clears nor raises
    if vs.latest_onboard.get(name).is_some_and(|l| e.t_s < l.t_s) {
        return;
    }
    let failed = p.state == HealthState::Failed;
    let reason = p.reason.map(|r| r.name().to_string());
    let mut active = vs
        .alarms
        .iter_mut()
        .filter(|a| a.active && a.kind == AlarmKind::Pitot && a.estimator == name);
    if !failed {
        active.for_each(|a| a.active = false);
        return;
    }
    if let Some(a) = active.next() {
        // the failure's reason can change while failed (missing data, then stuck)
        if a.reason != reason {
            tracing::warn!(vehicle = %v, estimator = name, reason = ?reason, "pitot failure's reason changed");
            a.reason = reason;
            a.since_t_s = p.failed_at_s.unwrap_or(e.t_s);
            seen.push(Observation::Alarm { alarm: a.clone() });
        }
        return;
    }
    tracing::warn!(vehicle = %v, estimator = name, reason = ?reason, "pitot declared failed");
    let alarm = Alarm {
        vehicle: v.to_string(),
        kind: AlarmKind::Pitot,
        estimator: name.to_string(),
        quantity: "airspeed".to_string(),
        since_t_s: p.failed_at_s.unwrap_or(e.t_s),
        max_difference: None,
        threshold: None,
        reason,
        active: true,
    };
    push_alarm(vs, alarm, seen);
}

/// Keeps a new alarm, within [`MAX_ALARMS`]: the oldest cleared alarm (else the oldest)
/// makes room, counted.
fn push_alarm(vs: &mut VehicleState, alarm: Alarm, seen: &mut Vec<Observation>) {
    if vs.alarms.len() >= MAX_ALARMS {
        let oldest = vs.alarms.iter().position(|a| !a.active).unwrap_or(0);
        vs.alarms.remove(oldest);
        vs.alarms_dropped += 1;
    }
    seen.push(Observation::Alarm {
        alarm: alarm.clone(),
    });
    vs.alarms.push(alarm);
}
