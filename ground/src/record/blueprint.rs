//! The flights' blueprint: the views a recording opens on, made once per process.

use super::APPLICATION_ID;
use rerun::blueprint::{
    Blueprint, BlueprintActivation, Horizontal, Spatial3DView, Tabs, TextLogView, TimeSeriesView,
    Vertical,
};
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::sync::Arc;
use std::time::Duration;

fn blueprint() -> Blueprint {
    let ts = |name: &str, origin: &str| TimeSeriesView::new(name).with_origin(origin);
    Blueprint::new(Horizontal::new([
        Vertical::new([
            ts("Angle of attack (deg)", "/airdata/alpha_deg").into(),
            ts("Sideslip (deg)", "/airdata/beta_deg").into(),
            ts("Airspeed (m/s)", "/airdata/airspeed_mps").into(),
        ])
        .into(),
        Vertical::new([
            Spatial3DView::new("Wind (NED, m/s)")
                .with_origin("/world")
                .into(),
            ts("Stall margin (deg)", "/airdata/stall_margin_deg").into(),
            Tabs::new([
                ts("Steady wind (m/s)", "/wind/steady_ned_mps").into(),
                ts("Gust (m/s)", "/wind/turbulent_ned_mps").into(),
                ts("Cross-check onboard - ground", "/crosscheck").into(),
            ])
            .into(),
        ])
        .into(),
        Vertical::new([
            Tabs::new([
                ts("Accelerometer (m/s^2)", "/sensors/accel_body_mps2").into(),
                ts("Gyro (deg/s)", "/sensors/gyro_body_degps").into(),
                ts("Pitot (m/s)", "/sensors/pitot_mps").into(),
                ts("GNSS velocity (m/s)", "/sensors/gnss_vel_ned_mps").into(),
                ts("Attitude (deg)", "/sensors/attitude_deg").into(),
                ts("Controls", "/sensors/controls").into(),
            ])
            .into(),
            TextLogView::new("Alarms and events").into(),
        ])
        .into(),
    ]))
}

/// Collects what a recording stream sends (no reference back to the stream, so the stream
/// and its threads end when it is dropped).
#[derive(Default, Clone)]
struct Capture(Arc<std::sync::Mutex<Vec<rerun::log::LogMsg>>>);

impl rerun::sink::LogSink for Capture {
    fn send(&self, msg: rerun::log::LogMsg) {
        if let Ok(mut v) = self.0.lock() {
            v.push(msg);
        }
    }

    fn flush_blocking(&self, _timeout: Duration) -> Result<(), rerun::sink::SinkFlushError> {
        Ok(())
    }
}

/// The flights' blueprint as messages, with its activation command.
type BlueprintMsgs = (
    Vec<rerun::log::LogMsg>,
    rerun::external::re_log_types::BlueprintActivationCommand,
);

/// The flights' blueprint, made once per process and sent to every flight's recording.
/// (Rerun 0.36's `Blueprint::send` builds the messages in an in-memory recording stream
/// whose sink holds the stream itself: it never ends, and each call left two threads
/// behind, so a station leaked two threads per flight.)
pub(super) fn flight_blueprint() -> Result<&'static BlueprintMsgs, String> {
    static MSGS: std::sync::OnceLock<BlueprintMsgs> = std::sync::OnceLock::new();
    if let Some(m) = MSGS.get() {
        return Ok(m);
    }
    let capture = Capture::default();
    let rec = RecordingStreamBuilder::new(APPLICATION_ID)
        .buffered()
        .map_err(|e| e.to_string())?;
    rec.set_sink(Box::new(capture.clone()));
    activate(blueprint(), &rec).map_err(|e| e.to_string())?;
    rec.flush_blocking().map_err(|e| e.to_string())?;
    drop(rec);
    let msgs = std::mem::take(&mut *capture.0.lock().map_err(|e| e.to_string())?);
    let mut cmd = None;
    let mut store = Vec::new();
    for m in msgs {
        match m {
            rerun::log::LogMsg::BlueprintActivationCommand(c) => cmd = Some(c),
            m if m.store_id().kind() == rerun::StoreKind::Blueprint => store.push(m),
            _ => {}
        }
    }
    let cmd = cmd.ok_or("the blueprint came without its activation")?;
    Ok(MSGS.get_or_init(|| (store, cmd)))
}

/// Sends a blueprint as the recording's active and default one.
pub(super) fn activate(
    blueprint: Blueprint,
    rec: &RecordingStream,
) -> rerun::RecordingStreamResult<()> {
    blueprint.send(
        rec,
        BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )
}
