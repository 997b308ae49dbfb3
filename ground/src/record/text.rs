//! The recording's text lines: sources, pitot health and alarms.

use super::at;
use crate::station::{Alarm, AlarmKind};
use airdata::estimators::recommended::Sources;
use airdata::health::monitor::{HealthState, PitotVerdict};
use rerun::RecordingStream;
use std::time::SystemTime;

/// A change of the sources of an estimate (`recommended`).
pub(super) fn log_sources(
    rec: &RecordingStream,
    name: &str,
    t_s: f64,
    received: SystemTime,
    s: Sources,
) {
    at(rec, t_s, received);
    let text = format!(
        "alpha: {}, beta: {}, airspeed: {}, wind: {}",
        s.alpha.name(),
        s.beta.name(),
        s.airspeed.name(),
        s.wind.name()
    );
    let _ = rec.log(
        format!("/airdata/sources/{name}"),
        &rerun::TextLog::new(text).with_level(rerun::TextLogLevel::INFO),
    );
}

/// A change of the pitot's health by an estimate's monitor (`recommended`).
pub(super) fn log_pitot(
    rec: &RecordingStream,
    name: &str,
    t_s: f64,
    received: SystemTime,
    p: &PitotVerdict,
) {
    at(rec, t_s, received);
    let mut text = format!("pitot {}", p.state.name());
    if let Some(r) = p.reason {
        text += &format!(" ({})", r.name());
    }
    if let (HealthState::Failed, Some(t)) = (p.state, p.failed_at_s) {
        text += &format!(" since {t:.2} s: airspeed and wind from the frozen wind");
    }
    let level = match p.state {
        HealthState::Failed => rerun::TextLogLevel::WARN,
        _ => rerun::TextLogLevel::INFO,
    };
    let _ = rec.log(
        format!("/airdata/pitot/{name}"),
        &rerun::TextLog::new(text).with_level(level),
    );
}

/// An alarm as one line of the recording's `/alarms` log.
pub(super) fn alarm_text(a: &Alarm) -> String {
    match (a.kind, a.max_difference, a.threshold) {
        (AlarmKind::Pitot, ..) => format!(
            "{}: pitot declared failed ({}); airspeed and wind from the frozen wind",
            a.estimator,
            a.reason.as_deref().unwrap_or("no reason given")
        ),
        (_, Some(d), Some(th)) => format!(
            "{}: onboard and ground {} disagree by {d:.3} (threshold {th})",
            a.estimator, a.quantity
        ),
        _ => format!(
            "{}: onboard and ground {} disagree",
            a.estimator, a.quantity
        ),
    }
}
