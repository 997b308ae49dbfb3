//! The data set: a flight log resampled at the GNSS epochs, with the residual channels evaluated against a model.

use super::*;
use nalgebra::Matrix3;
use rayon::prelude::*;
use std::sync::Arc;

#[derive(Debug, Clone, Copy)]
pub(super) struct ImuRow {
    pub(super) t_s: f64,
    pub(super) acc: [f64; 3],
    pub(super) gyro: [f64; 3],
    pub(super) euler: [f64; 3],
    pub(super) pitot: Option<f64>,
    pub(super) controls: Option<Controls>,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Epoch {
    /// Index of the first sample in `Dataset::gnss`.
    pub(super) i0: usize,
    pub(super) t0: f64,
    pub(super) v0: Vector3<f64>,
    pub(super) t1: f64,
    pub(super) v1: Vector3<f64>,
    pub(super) seg: usize,
}

/// The measured flight prepared for the fit.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub(super) rows: Vec<ImuRow>,
    /// GNSS velocity samples (time, NED velocity).
    pub(super) gnss: Vec<(f64, Vector3<f64>)>,
    pub(super) epochs: Vec<Epoch>,
    pub(super) segments: usize,
    pub(super) rho: f64,
    pub(super) gravity: f64,
    pub(super) aero: bool,
    /// Notes on what could not be used.
    pub notes: Vec<String>,
}

impl Dataset {
    /// Prepares a flight: rows must be in time order (the log reader checks it).
    pub fn new(
        rows: &[Row],
        aircraft: Option<&Aircraft>,
        segment_s: f64,
    ) -> Result<Self, DiagnoseError> {
        let mut notes = Vec::new();
        if !(segment_s.is_finite() && segment_s >= 5.0) {
            return Err(DiagnoseError::Invalid {
                what: format!("a wind segment of {segment_s} s: at least 5 s are needed"),
            });
        }
        let imu: Vec<ImuRow> = rows
            .iter()
            .map(|r| {
                let f = SensorFrame::from(r);
                ImuRow {
                    t_s: f.t_s,
                    acc: f.acc_body_mps2.into(),
                    gyro: f.gyro_body_radps.into(),
                    euler: f.euler_rad,
                    pitot: f.pitot_mps,
                    controls: f.controls,
                }
            })
            .collect();
        let gnss: Vec<(f64, Vector3<f64>)> = rows
            .iter()
            .filter_map(|r| r.gnss_vel_ned_mps.map(|v| (r.t_s, Vector3::from(v))))
            .collect();
        if gnss.len() < 50 {
            return Err(DiagnoseError::TooShort {
                what: format!("{} GNSS velocity samples, at least 50 needed", gnss.len()),
            });
        }
        if imu.iter().filter(|r| r.pitot.is_some()).count() < 50 {
            return Err(DiagnoseError::Missing {
                what: "pitot readings (at least 50 needed)".into(),
            });
        }
        let t_start = imu.first().map_or(0.0, |r| r.t_s);
        let t_end = imu.last().map_or(0.0, |r| r.t_s);
        let duration = t_end - t_start;
        let mut segments = (duration / segment_s).floor() as usize;
        if segments < 2 {
            return Err(DiagnoseError::TooShort {
                what: format!(
                    "{duration:.0} s of flight: at least 2 wind segments of {segment_s} s (one for training, one held out) are needed"
                ),
            });
        }
        // a last partial segment joins the one before
        segments = segments.max(1);
        let mut epochs = Vec::new();
        for (i0, w) in gnss.windows(2).enumerate() {
            let (t0, v0) = w[0];
            let (t1, v1) = w[1];
            if t1 - t0 > 2.0 || t1 <= t0 {
                continue; // a GNSS gap: no consistency interval across it
            }
            let seg = (((t0 - t_start) / segment_s).floor() as usize).min(segments - 1);
            epochs.push(Epoch {
                i0,
                t0,
                v0,
                t1,
                v1,
                seg,
            });
        }
        let controls = imu.iter().filter(|r| r.controls.is_some()).count();
        let aero = match aircraft {
            None => {
                notes.push(
                    "no aircraft model: only sensor effects (pitot, GNSS, accelerometer, attitude) are tested".into(),
                );
                false
            }
            Some(_) if controls * 2 < imu.len() => {
                notes.push(format!(
                    "control inputs in {controls} of {} rows (aileron, elevator, rudder and throttle all needed): aerodynamic effects are not tested",
                    imu.len()
                ));
                false
            }
            Some(_) => true,
        };
        let rho = rows
            .iter()
            .find_map(|r| r.rho_kgm3)
            .or_else(|| aircraft.map(|a| a.environment.rho_kgm3))
            .unwrap_or(1.225);
        if !(rho.is_finite() && (0.3..=1.5).contains(&rho)) {
            return Err(DiagnoseError::Invalid {
                what: format!("the log's air density {rho} kg/m^3 is outside 0.3..1.5"),
            });
        }
        let gravity = aircraft.map_or(9.80665, |a| a.environment.gravity_mps2);
        Ok(Self {
            rows: imu,
            gnss,
            epochs,
            segments,
            rho,
            gravity,
            aero,
            notes,
        })
    }

    /// Whether the aerodynamic channels are available.
    pub fn has_aero(&self) -> bool {
        self.aero
    }

    /// Index of the last row at or before `t`.
    pub(super) fn row_at(&self, t: f64) -> usize {
        last_row_at(&self.rows, t)
    }

    /// Row values linearly interpolated at `t` (attitude with yaw unwrapped).
    pub(super) fn interp(&self, t: f64) -> ImuRow {
        let i = self.row_at(t);
        let a = self.rows[i];
        let Some(b) = self.rows.get(i + 1) else {
            return a;
        };
        let f = ((t - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
        let l = |x: f64, y: f64| x + f * (y - x);
        let l3 = |x: [f64; 3], y: [f64; 3]| [l(x[0], y[0]), l(x[1], y[1]), l(x[2], y[2])];
        let mut euler = l3(a.euler, b.euler);
        euler[2] = wrap_pi(a.euler[2] + f * wrap_pi(b.euler[2] - a.euler[2]));
        ImuRow {
            t_s: t,
            acc: l3(a.acc, b.acc),
            gyro: l3(a.gyro, b.gyro),
            euler,
            pitot: self.pitot_at(t, i),
            controls: if f < 0.5 { a.controls } else { b.controls },
        }
    }

    /// Pitot reading at `t`: interpolated between the readings around it, when both are
    /// within 0.25 s.
    pub(super) fn pitot_at(&self, t: f64, i: usize) -> Option<f64> {
        let before = self.rows[..=i]
            .iter()
            .rev()
            .take(64)
            .find_map(|r| r.pitot.map(|p| (r.t_s, p)))?;
        let after = self.rows[i + 1..]
            .iter()
            .take(64)
            .find_map(|r| r.pitot.map(|p| (r.t_s, p)));
        match after {
            Some((ta, pa)) if ta - before.0 < 0.5 && ta > before.0 => {
                Some(before.1 + (t - before.0) / (ta - before.0) * (pa - before.1))
            }
            _ if t - before.0 < 0.25 => Some(before.1),
            _ => None,
        }
    }

    /// The specific force in NED plus gravity at a row, with the attitude and accelerometer
    /// corrections of the effects.
    pub(super) fn kinematic_accel(&self, r: &ImuRow, e: &Effects) -> Vector3<f64> {
        let rm = r_ned_from_body(
            r.euler[0] - e.roll_bias_rad,
            r.euler[1] - e.pitch_bias_rad,
            r.euler[2],
        );
        let a = Vector3::new(
            r.acc[0] - e.accel_bias_mps2[0],
            r.acc[1] - e.accel_bias_mps2[1],
            r.acc[2] - e.accel_bias_mps2[2],
        );
        rm * a + Vector3::new(0.0, 0.0, self.gravity)
    }

    /// Cumulative integral of the kinematic acceleration at every row (trapezoids), with
    /// the accelerations themselves: `integral(ta, tb)` is then two interpolations.
    pub(crate) fn prefix(&self, e: &Effects) -> Prefix {
        let acc: Vec<Vector3<f64>> = self
            .rows
            .iter()
            .map(|r| self.kinematic_accel(r, e))
            .collect();
        let mut cum = Vec::with_capacity(acc.len());
        let mut c = Vector3::zeros();
        for i in 0..acc.len() {
            if i > 0 {
                c += 0.5 * (acc[i] + acc[i - 1]) * (self.rows[i].t_s - self.rows[i - 1].t_s);
            }
            cum.push(c);
        }
        Prefix {
            acc,
            cum,
            kinematics: Default::default(),
        }
    }

    /// The cumulative integral at `t` (the acceleration linear between rows).
    pub(super) fn cum_at(&self, p: &Prefix, t: f64) -> Vector3<f64> {
        let i = self.row_at(t);
        let Some(next) = self.rows.get(i + 1) else {
            return p.cum[i];
        };
        let dt = (t - self.rows[i].t_s).max(0.0);
        let h = next.t_s - self.rows[i].t_s;
        let slope = (p.acc[i + 1] - p.acc[i]) / h;
        p.cum[i] + p.acc[i] * dt + 0.5 * slope * dt * dt
    }

    /// The inertial velocity at GNSS sample `i` (at its time minus the latency `tau`): the
    /// mean over the samples within [`VEL_SMOOTH_S`] of it of each sample carried to that
    /// time by the kinematic acceleration's integral. GNSS velocity noise, which would be
    /// noise in the wind triangle's angles (0.1 m/s vertical is 0.3 deg of AoA at 18 m/s),
    /// falls with the square root of the samples; the window is symmetric, so a constant
    /// accelerometer or attitude error carries the samples before and after by opposite
    /// amounts and cancels in the mean.
    pub(super) fn smoothed_velocity(&self, prefix: &Prefix, i: usize, tau: f64) -> Vector3<f64> {
        let (ti, _) = self.gnss[i];
        let ci = self.cum_at(prefix, ti - tau);
        let mut sum = Vector3::zeros();
        let mut n = 0usize;
        let mut add = |j: usize| {
            let (tj, vj) = self.gnss[j];
            sum += vj + ci - self.cum_at(prefix, tj - tau);
            n += 1;
        };
        add(i);
        // outwards while within the window and without a gap
        let (mut lo, mut hi) = (i, i);
        while lo > 0
            && ti - self.gnss[lo - 1].0 <= VEL_SMOOTH_S
            && self.gnss[lo].0 - self.gnss[lo - 1].0 <= 2.0
        {
            lo -= 1;
            add(lo);
        }
        while hi + 1 < self.gnss.len()
            && self.gnss[hi + 1].0 - ti <= VEL_SMOOTH_S
            && self.gnss[hi + 1].0 - self.gnss[hi].0 <= 2.0
        {
            hi += 1;
            add(hi);
        }
        sum / n as f64
    }

    /// The GNSS channels' residuals of one epoch, the air-data ones NaN.
    pub(super) fn gnss_residual(&self, k: usize, e: &Effects, prefix: &Prefix) -> [f64; NCH] {
        let ep = &self.epochs[k];
        let tau = e.gnss_latency_s;
        let mut r = [f64::NAN; NCH];
        let integral = self.cum_at(prefix, ep.t1 - tau) - self.cum_at(prefix, ep.t0 - tau);
        let dv = ep.v1 - ep.v0 - integral;
        r[0] = dv.x;
        r[1] = dv.y;
        r[2] = dv.z;
        r
    }

    /// The kinematic part of epoch `k`'s residuals, which depends on the sensor
    /// corrections (`prefix`'s) and the latency of `e` alone, not on the wind or the
    /// model: the GNSS channels' residuals, and the IMU row, attitude and inertial velocity
    /// at each of the [`AERO_SAMPLES`] instants across the epoch (the velocity carried
    /// there from the smoothed GNSS velocity at its start by the kinematic integral).
    pub(super) fn kinematics(&self, k: usize, e: &Effects, prefix: &Prefix) -> EpochKinematics {
        let ep = &self.epochs[k];
        let tau = e.gnss_latency_s;
        let g = self.gnss_residual(k, e, prefix);
        let v_start = self.smoothed_velocity(prefix, ep.i0, tau);
        let c_start = self.cum_at(prefix, ep.t0 - tau);
        let h = (ep.t1 - ep.t0) / AERO_SAMPLES as f64;
        let instants = std::array::from_fn(|j| {
            let t = ep.t0 - tau + h * j as f64;
            let row = self.interp(t);
            Instant {
                row,
                r_ned_from_body: r_ned_from_body(
                    row.euler[0] - e.roll_bias_rad,
                    row.euler[1] - e.pitch_bias_rad,
                    row.euler[2],
                ),
                v_ned: v_start + self.cum_at(prefix, t) - c_start,
            }
        });
        EpochKinematics {
            gnss: [g[0], g[1], g[2]],
            instants,
        }
    }

    /// Residuals of one epoch (NaN: not available), the flight condition there and the
    /// model's angles at its instants, from the epoch's kinematics `kin` ([`Dataset::kinematics`]
    /// with the sensor corrections and latency of `e`); linearised about `starts` where
    /// they are given (a nearby model's angles: [`Solved`]).
    pub(super) fn residual(
        &self,
        kin: &EpochKinematics,
        e: &Effects,
        ac: Option<&Aircraft>,
        wind: &Vector3<f64>,
        starts: Option<&EpochAngles>,
    ) -> ([f64; NCH], Condition, EpochAngles) {
        let mut r = [f64::NAN; NCH];
        r[..3].copy_from_slice(&kin.gnss);
        // the air-data channels at AERO_SAMPLES instants across the epoch, averaged: each
        // instant is self-consistent (the x force follows the instantaneous controls and
        // airspeed, so averaging the inputs instead would not be), and the accelerometer's
        // and pitot's white noise falls with the square root of the instants
        let mut sum = [0.0; 4];
        let mut n = [0usize; 4];
        let mut cond = Condition::default();
        let mut instants = AERO_SAMPLES;
        let mut angles = [Solved::NONE; AERO_SAMPLES];
        for j in 0..AERO_SAMPLES {
            // whether the aircraft is stalled is decided once per epoch, at its first
            // instant (the smoothed velocity's), and the other instants are solved on the
            // same branch
            let branch = (j > 0).then(|| cond.alpha_deg.to_radians());
            let start = starts.map_or(Solved::NONE, |s| s[j]);
            let (a, c, stalled, solved) =
                self.air_residual(&kin.instants[j], e, ac, wind, branch, start);
            angles[j] = solved;
            for i in 0..4 {
                if a[i].is_finite() {
                    sum[i] += a[i];
                    n[i] += 1;
                }
            }
            if j == 0 {
                cond = c;
                if stalled {
                    // a stalled epoch at its first instant only: past the stall the model's
                    // z force is nearly flat in the AoA, the solved AoA is ill-conditioned
                    // and its error is not white noise that more instants average out (with
                    // four, a deep-stall flight's stall angle was fitted 0.161 for 0.18,
                    // with one 0.173)
                    instants = 1;
                    break;
                }
            }
        }
        for i in 0..4 {
            // an instant the model cannot reproduce makes the epoch unavailable
            if n[i] == instants {
                r[3 + i] = sum[i] / n[i] as f64;
            } else if i == 0 && n[i] * 2 >= instants {
                r[3] = sum[0] / n[0] as f64; // pitot readings come at their own rate
            }
        }
        (r, cond, angles)
    }

    /// The air-data residuals `[pitot, acc_x, acc_y, acc_z]` at an instant (NaN: not
    /// available), the flight condition, and whether the
    /// AoA was solved on the post-stall branch. The AoA that decides whether the aircraft
    /// is stalled is `alpha_branch_rad`, the wind triangle's here when `None`. Where
    /// `start` [`Solved::linearises`], the angles are one Newton step from it (a
    /// Jacobian's step) and it is returned; otherwise the angles solved.
    pub(super) fn air_residual(
        &self,
        instant: &Instant,
        e: &Effects,
        ac: Option<&Aircraft>,
        wind: &Vector3<f64>,
        alpha_branch_rad: Option<f64>,
        start: Solved,
    ) -> ([f64; 4], Condition, bool, Solved) {
        let mut r = [f64::NAN; 4];
        let mut stalled = false;
        let mut solved = Solved::NONE;
        let (row, rm) = (&instant.row, &instant.r_ned_from_body);
        let v_rel = rm.transpose() * (instant.v_ned - wind);
        let air = air_data(&v_rel);
        // the body-x airspeed the model reads from the pitot (its scale and bias undone)
        let u_pitot = row
            .pitot
            .map(|p| pitot_airspeed(p, self.rho, e.pitot_scale, e.pitot_bias_pa));
        // against the wind triangle's: its gusts (the segment's wind has none) are noise in
        // the compared quantity, not in the model's input (compared as the model's reading
        // of the wind triangle's airspeed, they flattened the fitted reading: a scale of
        // 0.54 for 0.92, and biases of 130 Pa on clean straight flights of the test bed)
        if let Some(u) = u_pitot {
            r[0] = u - v_rel.x;
        }
        let mut cond = Condition {
            alpha_deg: air.alpha_rad.to_degrees(),
            airspeed_mps: air.airspeed_mps,
            bank_deg: (row.euler[0] - e.roll_bias_rad).to_degrees(),
            pitch_rate_dps: row.gyro[1].to_degrees(),
            elevator_deg: f64::NAN,
            throttle: f64::NAN,
        };
        if let (true, Some(ac), Some(ctrl)) = (self.aero, ac, row.controls) {
            cond.elevator_deg = ctrl.elevator_rad.to_degrees();
            cond.throttle = ctrl.throttle;
            let (acc, omega) = (row.acc, Vector3::from(row.gyro));
            let m = ac.mass.mass_kg * e.mass_scale;
            // the airspeed that makes the forces: the pitot's (it sees the gusts along the
            // body x axis, which the wind triangle with a segment's wind does not), through
            // the model's pitot corrections, over the cosines of the angles the force is
            // taken at (the model's solved angles carry the gusts' angles, the wind
            // triangle's do not: with those, clean borup2016 flights in moderate turbulence
            // came out 22-27 % low in drag); the wind triangle's where there is no reading
            // (the angles' sine and cosine given: each is needed twice, and one of the two
            // angles is held through each solve)
            let force = |alpha_rad: f64, (sa, ca): (f64, f64), beta_rad: f64, cb: f64| {
                let airspeed_mps = u_pitot.map_or(air.airspeed_mps, |u| u / (ca * cb).max(0.5));
                // the propeller's thrust depends on the airspeed and throttle alone (the
                // force is the simulator's, `forces_moments`'s, without its moments)
                let thrust =
                    e.thrust_scale * propulsion(ac, self.rho, airspeed_mps, ctrl.throttle).0;
                let air = AirData {
                    airspeed_mps,
                    alpha_rad,
                    beta_rad,
                };
                aero_force_sc(ac, e, self.rho, &air, (sa, ca), &omega, &ctrl, thrust).force_body_n
                    / m
                    + Vector3::from(e.accel_bias_mps2)
            };
            let (a_kin, b_kin) = (air.alpha_rad, air.beta_rad);
            // y and z: the sideslip and AoA at which the model produces the measured specific
            // force, against the wind triangle's (gusts and GNSS noise are noise in the wind
            // triangle's angles, so they stay out of the model's inputs: no regression
            // dilution)
            let sc_kin = a_kin.sin_cos();
            let f_beta = |b: f64| force(a_kin, sc_kin, b, b.cos()).y - acc[1];
            if start.linearises() {
                // a Jacobian's step: one Newton step from a nearby model's roots with their
                // slopes, the angles and the x force to first order (two force evaluations
                // instead of a dozen)
                let b = start.beta - f_beta(start.beta) / start.dfy_dbeta;
                let (cb, sc) = (b.cos(), start.alpha.sin_cos());
                let f = force(start.alpha, sc, b, cb);
                let a = start.alpha - (f.z - acc[2]) / start.dfz_dalpha;
                r[1] = acc[0] - (f.x + start.dfx_dalpha * (a - start.alpha));
                r[2] = (b_kin - b).to_degrees();
                r[3] = (a_kin - a).to_degrees();
                return (r, cond, false, start);
            }
            let b_model = solve_with_slope(b_kin, f_beta);
            if let Some((b, d)) = b_model {
                r[2] = (b_kin - b).to_degrees();
                (solved.beta, solved.dfy_dbeta) = (b, d);
            }
            // the AoA at the model's sideslip (which makes the airspeed with it)
            let b_force = b_model.map_or(b_kin, |(b, _)| b);
            let cb_force = b_force.cos();
            let f_alpha = |a: f64| force(a, a.sin_cos(), b_force, cb_force).z - acc[2];
            let a_model = solve_attached(a_kin, alpha_branch_rad.unwrap_or(a_kin), f_alpha);
            if let Some((a, post_stall)) = a_model {
                stalled = post_stall;
                r[3] = (a_kin - a).to_degrees();
                // x: the axial force the model makes at that AoA (the x force's slope with
                // the AoA is about the weight, so the wind triangle's AoA noise would
                // dominate this channel and reward any effect that flattens it)
                let f = force(a, a.sin_cos(), b_force, cb_force);
                r[1] = acc[0] - f.x;
                // a root on the attached branch (not the post-stall one, nor the penalty
                // past the maximum lift, where the force is not the measured one) is a
                // start, with the force's slopes there
                if !post_stall && (f.z - acc[2]).abs() < 1e-4 {
                    let h = SLOPE_STEP_RAD;
                    let fh = force(a + h, (a + h).sin_cos(), b_force, cb_force);
                    solved.alpha = a;
                    solved.dfz_dalpha = (fh.z - f.z) / h;
                    solved.dfx_dalpha = (fh.x - f.x) / h;
                }
            }
        }
        (r, cond, stalled, solved)
    }
}

/// Index of the last row at or before `t` (the first when none is), as a binary search
/// would find it: from the index a uniform rate would give, walked to the right one (rows
/// are in time order; a log at a steady rate needs a step or two).
pub(super) fn last_row_at(rows: &[ImuRow], t: f64) -> usize {
    let n = rows.len();
    if n < 2 {
        return 0;
    }
    let (t_first, t_last) = (rows[0].t_s, rows[n - 1].t_s);
    let guess = if t_last > t_first {
        ((t - t_first) / (t_last - t_first) * (n - 1) as f64).clamp(0.0, (n - 1) as f64)
    } else {
        0.0
    };
    let mut i = guess as usize;
    while i + 1 < n && rows[i + 1].t_s <= t {
        i += 1;
    }
    while i > 0 && rows[i].t_s > t {
        i -= 1;
    }
    i
}

/// The step of the force's slopes in the AoA at a solved instant ([`Solved`]), rad.
const SLOPE_STEP_RAD: f64 = 1e-4;

/// The model's AoA and sideslip solved at one instant (rad; NaN: none) with the specific
/// force's slopes there (per rad). A nearby model (a finite-difference step of the fit's
/// Jacobian) is evaluated by one Newton step from them ([`Solved::linearises`]): its
/// angles and x force to first order, which is what a Jacobian takes. Only a root on the
/// attached branch, with both angles solved and the z force falling with the AoA, is
/// such a start: past the stall, or at the penalty past the maximum lift, the Jacobian's
/// steps are solved in full.
#[derive(Debug, Clone, Copy)]
pub(super) struct Solved {
    pub(super) alpha: f64,
    pub(super) beta: f64,
    pub(super) dfz_dalpha: f64,
    pub(super) dfx_dalpha: f64,
    pub(super) dfy_dbeta: f64,
}

impl Solved {
    pub(super) const NONE: Solved = Solved {
        alpha: f64::NAN,
        beta: f64::NAN,
        dfz_dalpha: f64::NAN,
        dfx_dalpha: f64::NAN,
        dfy_dbeta: f64::NAN,
    };

    /// A start a nearby model can be linearised about (every field finite, the slopes
    /// clear of zero and the z force's negative: the attached branch).
    pub(super) fn linearises(&self) -> bool {
        [self.alpha, self.beta, self.dfx_dalpha]
            .iter()
            .all(|x| x.is_finite())
            && self.dfz_dalpha < -1e-3
            && self.dfy_dbeta.abs() > 1e-3
    }
}

/// The IMU row, attitude and inertial velocity at an instant ([`Dataset::kinematics`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct Instant {
    pub(super) row: ImuRow,
    pub(super) r_ned_from_body: Matrix3<f64>,
    pub(super) v_ned: Vector3<f64>,
}

/// The part of an epoch's residuals that depends on the sensor corrections and the latency
/// alone ([`Dataset::kinematics`]): computed once per such model, not per evaluation.
#[derive(Debug, Clone)]
pub(super) struct EpochKinematics {
    /// The GNSS channels' residuals.
    pub(super) gnss: [f64; 3],
    pub(super) instants: [Instant; AERO_SAMPLES],
}

/// The model's angles at an epoch's instants ([`AERO_SAMPLES`]).
pub(super) type EpochAngles = [Solved; AERO_SAMPLES];

/// Cumulative kinematic integral on the rows, for one set of sensor corrections.
#[derive(Debug)]
pub(crate) struct Prefix {
    pub(super) acc: Vec<Vector3<f64>>,
    pub(super) cum: Vec<Vector3<f64>>,
    /// Every epoch's kinematics with these corrections, for the latency last asked
    /// ([`Prefix::kinematics`]).
    /// (A mutex, not a cell: the prefix is shared with the threads that evaluate epochs.)
    kinematics: std::sync::Mutex<Option<(u64, Arc<Vec<EpochKinematics>>)>>,
}

impl Prefix {
    /// Every epoch's [`Dataset::kinematics`] with these corrections and the latency of
    /// `e` (whose sensor corrections must be this prefix's), computed on the first call
    /// for that latency and kept.
    pub(super) fn kinematics(&self, data: &Dataset, e: &Effects) -> Arc<Vec<EpochKinematics>> {
        let key = e.gnss_latency_s.to_bits();
        let kept = |m: &Option<(u64, Arc<Vec<EpochKinematics>>)>| {
            m.as_ref()
                .filter(|(k, _)| *k == key)
                .map(|(_, kin)| kin.clone())
        };
        // (a poisoned lock only means a panic elsewhere: its value is still whole)
        if let Some(kin) = kept(&self.kinematics.lock().unwrap_or_else(|p| p.into_inner())) {
            return kin;
        }
        let kin: Vec<EpochKinematics> = (0..data.epochs.len())
            .into_par_iter()
            .map(|k| data.kinematics(k, e, self))
            .collect();
        let kin = Arc::new(kin);
        *self.kinematics.lock().unwrap_or_else(|p| p.into_inner()) = Some((key, kin.clone()));
        kin
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_row_at_a_time_is_the_binary_search_one_on_irregular_rows() {
        let row = |t_s: f64| ImuRow {
            t_s,
            acc: [0.0; 3],
            gyro: [0.0; 3],
            euler: [0.0; 3],
            pitot: None,
            controls: None,
        };
        // a steady rate, a gap, a burst and repeated times
        let mut times: Vec<f64> = (0..100).map(|k| k as f64 * 0.01).collect();
        times.extend((0..50).map(|k| 3.0 + k as f64 * 0.001));
        times.extend([3.2, 3.2, 3.2, 7.5, 7.51]);
        let rows: Vec<ImuRow> = times.iter().map(|&t| row(t)).collect();
        let binary = |t: f64| {
            rows.partition_point(|r| r.t_s <= t)
                .saturating_sub(1)
                .min(rows.len() - 1)
        };
        for k in -20..8000 {
            let t = k as f64 * 0.001 + 0.00037 * (k % 3) as f64;
            assert_eq!(last_row_at(&rows, t), binary(t), "t = {t}");
        }
        for &t in &times {
            assert_eq!(last_row_at(&rows, t), binary(t), "t = {t}");
        }
        assert_eq!(last_row_at(&rows[..1], 5.0), 0);
    }
}
