//! One flight's recording: its stream, the series not sent yet, and what it logs of each
//! observation (the recorder, `super`, opens and closes flights and routes observations).

use super::columns::{Columns, Stamp};
use super::sink;
use crate::station::{differences, Compared, QUANTITIES};
use airdata::estimators::recommended::Sources;
use airdata::estimators::{stall_margin, Estimate, SensorFrame};
use airdata::health::monitor::PitotVerdict;
use rerun::RecordingStream;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, SystemTime};

pub(super) struct Flight {
    pub(super) rec: RecordingStream,
    /// The time series not sent yet.
    pub(super) cols: Columns,
    pub(super) path: Option<PathBuf>,
    /// The file's first write error, when writing it failed.
    pub(super) write_error: sink::WriteError,
    pub(super) alpha_stall_rad: Option<f64>,
    /// Whether the vehicle's configuration (its aircraft) has arrived.
    pub(super) aircraft_known: bool,
    /// Estimates that came before the configuration: their stall margin is logged when it
    /// arrives (at most [`MAX_BEFORE_CONFIG`]; more are counted in `before_config_over`).
    pub(super) before_config: Vec<(String, Estimate)>,
    pub(super) before_config_over: u64,
    /// The last recorded sources per estimator (only the estimator names of the wire: bounded).
    pub(super) sources: BTreeMap<String, Sources>,
    /// The last recorded pitot health per estimator (bounded as `sources`).
    pub(super) pitot: BTreeMap<String, PitotVerdict>,
    /// When the vehicle was lost (the file closes [`super::LOST_GRACE`] later).
    pub(super) lost_at: Option<std::time::Instant>,
}

/// Estimates held per flight until its aircraft (stall angle) is known.
const MAX_BEFORE_CONFIG: usize = 4096;

impl Flight {
    /// Keeps an estimate that arrived before the aircraft, for its stall margin.
    pub(super) fn hold_until_aircraft(&mut self, name: &str, e: &Estimate) {
        if self.aircraft_known {
            return;
        }
        if self.before_config.len() < MAX_BEFORE_CONFIG {
            self.before_config.push((name.to_string(), *e));
        } else {
            self.before_config_over += 1;
        }
    }

    /// The aircraft is known: logs the stall margin of the estimates that came before it.
    pub(super) fn aircraft_arrived(&mut self, alpha_stall_rad: Option<f64>) {
        self.alpha_stall_rad = alpha_stall_rad;
        self.aircraft_known = true;
        let held = std::mem::take(&mut self.before_config);
        if let Some(stall) = alpha_stall_rad {
            let wall_clock_s = wall_secs(SystemTime::now());
            for (name, e) in &held {
                let at = Stamp {
                    flight_time_s: e.t_s,
                    wall_clock_s,
                };
                if let Some((series, _)) = self.cols.estimator(name) {
                    push_stall_margin(series, at, stall, e);
                }
            }
            self.cols.touched();
        }
        if self.before_config_over > 0 {
            tracing::warn!(
                over = self.before_config_over,
                "estimates before the aircraft was known beyond {MAX_BEFORE_CONFIG}: no stall margin recorded for them"
            );
        }
    }

    /// Buffers a raw frame's series.
    pub(super) fn frame(&mut self, f: &SensorFrame, received: SystemTime) {
        let at = stamp(f.t_s, received);
        let s = &mut self.cols.sensors;
        let (a, g) = (f.acc_body_mps2, f.gyro_body_radps);
        s.accel.push(at, &[a.x, a.y, a.z]);
        s.gyro.push(at, &[g.x, g.y, g.z].map(f64::to_degrees));
        s.attitude.push(at, &f.euler_rad.map(f64::to_degrees));
        s.alt.push(at, &[f.alt_m]);
        if let Some(p) = f.pitot_mps {
            s.pitot.push(at, &[p]);
        }
        if let Some(v) = f.gnss_vel_ned_mps {
            s.gnss_vel.push(at, &[v.x, v.y, v.z]);
        }
        if let Some(c) = f.controls {
            let deg = f64::to_degrees;
            let values = [
                deg(c.aileron_rad),
                deg(c.elevator_rad),
                deg(c.rudder_rad),
                c.throttle,
            ];
            s.controls.push(at, &values);
        }
        self.cols.touched();
    }

    /// Buffers an onboard estimate's series (and its cross-check against the ground's);
    /// names the estimator's series on its first estimate.
    pub(super) fn estimate(
        &mut self,
        name: &str,
        e: &Estimate,
        ground: Option<&Compared>,
        received: SystemTime,
    ) {
        let at = stamp(e.t_s, received);
        let stall = self.alpha_stall_rad;
        let Some((s, first)) = self.cols.estimator(name) else {
            return;
        };
        if first {
            name_estimator(&self.rec, name);
        }
        let deg = f64::to_degrees;
        s.alpha.push(
            at,
            &with_band(deg(e.alpha_rad.value), deg(e.alpha_rad.sigma)),
        );
        s.beta
            .push(at, &with_band(deg(e.beta_rad.value), deg(e.beta_rad.sigma)));
        s.airspeed
            .push(at, &with_band(e.airspeed_mps.value, e.airspeed_mps.sigma));
        if let Some(stall) = stall {
            push_stall_margin(s, at, stall, e);
        }
        let steady = e.wind_steady_ned_mps.map(|u| u.value);
        let turb = e.wind_turb_ned_mps.map(|u| u.value);
        s.wind_steady.push(at, &steady);
        s.wind_turbulent.push(at, &turb);
        s.arrow_steady.push(at, &steady);
        let [n, e_, d] = steady;
        s.arrow_turbulent
            .push(at, &[turb[0], turb[1], turb[2], n, e_, d]);
        if let Some(g) = ground {
            s.crosscheck.push(at, &differences(&Compared::of(e), g));
        }
        self.cols.touched();
    }

    /// The cross-check point of an estimate compared after it was recorded (held until
    /// its frame had run in the ground copy), at its own flight time.
    pub(super) fn late_comparison(
        &mut self,
        name: &str,
        t_s: f64,
        onboard: &Compared,
        ground: &Compared,
        received: SystemTime,
    ) {
        let Some((s, _)) = self.cols.estimator(name) else {
            return;
        };
        s.crosscheck
            .push(stamp(t_s, received), &differences(onboard, ground));
        self.cols.touched();
    }

    /// Sends the buffered series when they are due.
    pub(super) fn flush_due(&mut self, tick: Duration) {
        if self.cols.due(tick) {
            self.cols.send_all(&self.rec);
        }
    }
}

/// Names an estimator's series (static), and labels its steady wind arrow.
pub(super) fn name_estimator(rec: &RecordingStream, name: &str) {
    for q in ["alpha_deg", "beta_deg", "airspeed_mps"] {
        names(
            rec,
            &format!("/airdata/{q}/{name}"),
            &[name, "-2 sigma", "+2 sigma"],
        );
    }
    names(
        rec,
        &format!("/airdata/stall_margin_deg/{name}"),
        &[name, "-3 sigma"],
    );
    for w in ["steady", "turbulent"] {
        names(
            rec,
            &format!("/wind/{w}_ned_mps/{name}"),
            &["north", "east", "down"],
        );
    }
    names(rec, &format!("/crosscheck/{name}"), &QUANTITIES);
    let _ = rec.log_static(
        format!("/world/wind/{name}/steady"),
        &rerun::Arrows3D::update_fields().with_labels([format!("{name} steady")]),
    );
}

/// One line of the flight's `/events` log.
pub(super) fn event(rec: &RecordingStream, text: String, level: &str) {
    let _ = rec.log("/events", &rerun::TextLog::new(text).with_level(level));
}

pub(super) fn push_stall_margin(
    series: &mut super::columns::EstimatorSeries,
    at: Stamp,
    alpha_stall_rad: f64,
    e: &Estimate,
) {
    let m = stall_margin(alpha_stall_rad, e);
    let deg = f64::to_degrees;
    series
        .stall_margin
        .push(at, &[deg(m.margin_rad), deg(m.lower_3sigma_rad)]);
}

pub(super) fn names(rec: &RecordingStream, path: &str, names: &[&str]) {
    let _ = rec.log_static(
        path,
        &rerun::SeriesLines::new().with_names(names.iter().copied()),
    );
}

/// Seconds since the Unix epoch.
pub(super) fn wall_secs(t: SystemTime) -> f64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

pub(super) fn set_wall_time(rec: &RecordingStream, now: SystemTime) {
    rec.set_timestamp_secs_since_epoch("wall_clock", wall_secs(now));
}

/// Both timelines of a sample of sensor time `t_s` received at `received`.
pub(super) fn stamp(t_s: f64, received: SystemTime) -> Stamp {
    Stamp {
        flight_time_s: t_s,
        wall_clock_s: wall_secs(received),
    }
}

/// Sets both timelines for what follows on this thread.
pub(super) fn at(rec: &RecordingStream, t_s: f64, received: SystemTime) {
    rec.set_duration_secs("flight_time", t_s);
    set_wall_time(rec, received);
}

pub(super) fn with_band(value: f64, sigma: f64) -> [f64; 3] {
    [value, value - 2.0 * sigma, value + 2.0 * sigma]
}
