//! From MAVLink telemetry, message by message, to sensor frames: the core of the live
//! MAVLink source, without a link (unit-tested on messages built here).
//!
//! One frame per IMU message (`HIGHRES_IMU`, else `SCALED_IMU`), at the IMU's own time.
//! Attitude (`ATTITUDE` or `ATTITUDE_QUATERNION`) and altitude (`GLOBAL_POSITION_INT`'s
//! relative altitude, else `LOCAL_POSITION_NED`'s height, else the IMU's pressure altitude
//! from its first value) are the latest
//! received; the GNSS velocity and the pitot go on the next frame after their own message,
//! once:
//! - GNSS: `GPS_RAW_INT`'s ground speed and course (a 3-D fix only) for north and east, with
//!   the vertical velocity of a `GLOBAL_POSITION_INT` at most 1 s old; with no `GPS_RAW_INT`,
//!   `GLOBAL_POSITION_INT`'s velocity (the autopilot's fused one);
//! - pitot: the differential pressure (`HIGHRES_IMU` when its bit says it is new, else
//!   `SCALED_PRESSURE`) as true airspeed `sqrt(2 dp / rho)`, rho from the static pressure and
//!   temperature; with no differential pressure ever, `VFR_HUD.airspeed` (which carries the
//!   autopilot's own airspeed scale).
//!
//! - controls: the autopilot's normalised demands (`ACTUATOR_CONTROL_TARGET`, or ArduPilot's
//!   servo outputs through its `SERVOn_` parameters) to surfaces with the throws given, on
//!   every frame while the latest demand is at most 1 s old;
//! - with neither `GPS_RAW_INT` nor `GLOBAL_POSITION_INT`, `LOCAL_POSITION_NED`'s velocity
//!   (fused) and height.
//!
//! Values that are not finite, IMU times that do not increase and IMU messages before the
//! first attitude and altitude are counted in [`Counts`], not passed on. An IMU time more
//! than 1 s behind the last or an hour ahead is off the clock: dropped and counted, unless the
//! next two agree with it (the autopilot rebooted, or came back after a long silence); then
//! it is the clock, and after a reboot the frames' time goes on from the last frame's.

use airdata::aplog::SurfaceThrows;
use airdata::estimators::SensorFrame;
use airdata::sim::aero::Controls;
use nalgebra::Vector3;

/// The messages the assembler uses, in SI units (the link module converts MAVLink's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// An IMU sample: time (us, the autopilot's), specific force (m/s^2) and rates (rad/s),
    /// FRD; pressures (Pa), temperature (K) and pressure altitude (m) where the message
    /// has them.
    Imu {
        time_us: u64,
        acc_mps2: [f64; 3],
        gyro_radps: [f64; 3],
        abs_pressure_pa: Option<f64>,
        diff_pressure_pa: Option<f64>,
        temperature_k: Option<f64>,
        pressure_alt_m: Option<f64>,
    },
    /// Roll, pitch, yaw, rad.
    Attitude([f64; 3]),
    /// A GNSS fix: 3-D or not, ground speed (m/s) and course over ground (rad), if known.
    GpsRaw {
        fix_3d: bool,
        speed_mps: Option<f64>,
        course_rad: Option<f64>,
    },
    /// The autopilot's position estimate: velocity NED (m/s), height above home (m).
    GlobalPosition {
        vel_ned_mps: [f64; 3],
        relative_alt_m: f64,
    },
    /// Static and differential pressure (Pa), temperature (K).
    Pressure {
        abs_pa: f64,
        diff_pa: f64,
        temperature_k: f64,
    },
    /// The autopilot's airspeed (scaled by its own calibration), m/s.
    VfrAirspeed(f64),
    /// The autopilot's local position estimate: velocity NED (m/s), down position (m).
    LocalPosition { vel_ned_mps: [f64; 3], z_m: f64 },
    /// Control demands: roll, pitch, yaw (-1 to 1, positive right wing down, nose up, nose
    /// right) and throttle (0 to 1).
    Demands { rpy: [f64; 3], throttle: f64 },
}

/// What did not become part of a frame, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Frames made.
    pub frames: u64,
    /// IMU messages before the first attitude and altitude.
    pub before_attitude: u64,
    /// IMU messages whose time did not increase.
    pub time_not_increasing: u64,
    /// Messages with a value that is not finite.
    pub not_finite: u64,
    /// GNSS fixes that are not 3-D (or without speed and course).
    pub no_fix: u64,
    /// 3-D fixes without a vertical velocity (no GLOBAL_POSITION_INT within 1 s).
    pub no_vertical: u64,
    /// Clock jumps confirmed: the autopilot's clock restarted (or resumed after a long gap).
    pub clock_resets: u64,
    /// IMU messages off the clock (more than 1 s back or 1 h ahead) not confirmed by the
    /// next ones: a forged or corrupt time stamp, or the first of a confirmed jump.
    pub clock_outliers: u64,
}

/// An IMU time this far behind the last is a clock jump, not a late message, us.
const CLOCK_BACK_US: u64 = 1_000_000;
/// An IMU time this far ahead of the last is a clock jump, not a gap (a link silence), us.
const CLOCK_AHEAD_US: u64 = 3_600_000_000;
/// A clock jump is taken after this many IMU messages that agree with the new clock.
const CLOCK_CONFIRM: u32 = 3;
/// Control demands older than this (IMU clock) are not put on frames, us.
const DEMAND_MAX_AGE_US: u64 = 1_000_000;

/// The assembler's state.
#[derive(Debug, Clone, Default)]
pub struct Assembler {
    counts: Counts,
    t0_us: Option<i128>,
    last_us: Option<u64>,
    attitude: Option<[f64; 3]>,
    alt_m: Option<f64>,
    pressure_alt0_m: Option<f64>,
    /// (velocity NED, IMU time it arrived at, us)
    global_vel: Option<([f64; 3], u64)>,
    gps_seen: bool,
    local_seen: bool,
    gnss: Option<[f64; 3]>,
    pitot: Option<f64>,
    diff_seen: bool,
    static_pa: Option<f64>,
    temperature_k: Option<f64>,
    rho: Option<f64>,
    throws: Option<SurfaceThrows>,
    /// (demands, throttle, IMU time they arrived at, us: None before the first IMU time)
    demands: Option<([f64; 3], f64, Option<u64>)>,
    /// Added to the autopilot's IMU time after a clock reset, us.
    shift_us: i128,
    /// A clock jump seen: the latest time on the new clock and how many agreed.
    jump: Option<(u64, u32)>,
    last_frame_us: Option<i128>,
    last_dt_us: i128,
}

const R_AIR: f64 = 287.053;

impl Assembler {
    /// An assembler that maps control demands to surfaces with `throws` (none: no controls).
    pub fn new(throws: Option<SurfaceThrows>) -> Self {
        Self {
            throws,
            ..Self::default()
        }
    }

    /// What was counted so far.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// Takes one message; an IMU message gives a frame (unless counted as refused).
    pub fn push(&mut self, input: Input) -> Option<SensorFrame> {
        if !finite(&input) {
            self.counts.not_finite += 1;
            return None;
        }
        match input {
            Input::Imu { .. } => return self.imu(input),
            Input::Attitude(e) => self.attitude = Some(e),
            Input::GpsRaw {
                fix_3d,
                speed_mps,
                course_rad,
            } => {
                self.gps_seen = true;
                match (fix_3d, speed_mps, course_rad) {
                    (true, Some(v), Some(c)) => {
                        let vd = self.recent_vd();
                        match vd {
                            Some(vd) => self.gnss = Some([v * c.cos(), v * c.sin(), vd]),
                            None => self.counts.no_vertical += 1,
                        }
                    }
                    _ => self.counts.no_fix += 1,
                }
            }
            Input::GlobalPosition {
                vel_ned_mps,
                relative_alt_m,
            } => {
                self.alt_m = Some(relative_alt_m);
                self.global_vel = Some((vel_ned_mps, self.last_us.unwrap_or(0)));
                if !self.gps_seen {
                    self.gnss = Some(vel_ned_mps);
                }
            }
            Input::Pressure {
                abs_pa,
                diff_pa,
                temperature_k,
            } => {
                self.air(abs_pa, temperature_k);
                self.diff(diff_pa);
            }
            Input::VfrAirspeed(v) => {
                if !self.diff_seen {
                    self.pitot = Some(v);
                }
            }
            Input::LocalPosition { vel_ned_mps, z_m } => {
                // the fallback of the fallbacks: only without the global position
                if self.global_vel.is_none() {
                    self.local_seen = true;
                    self.alt_m = Some(-z_m);
                    if !self.gps_seen {
                        self.gnss = Some(vel_ned_mps);
                    }
                }
            }
            Input::Demands { rpy, throttle } => {
                self.demands = Some((rpy, throttle, self.last_us));
            }
        }
        None
    }

    /// The controls of the latest demand at most 1 s old, with the throws.
    fn controls(&self) -> Option<Controls> {
        let th = self.throws?;
        let (d, throttle, at) = self.demands?;
        let now = self.last_us.unwrap_or(0);
        let at = at.unwrap_or(now);
        (now.saturating_sub(at) <= DEMAND_MAX_AGE_US).then(|| {
            let [aileron_rad, elevator_rad, rudder_rad] = th.surfaces(d);
            Controls {
                aileron_rad,
                elevator_rad,
                rudder_rad,
                throttle,
            }
        })
    }

    /// The IMU time on the frames' clock (after clock resets), or None (counted) when it
    /// does not increase or is off the clock.
    fn frame_time(&mut self, time_us: u64) -> Option<i128> {
        if let Some(l) = self.last_us {
            let back = time_us.saturating_add(CLOCK_BACK_US) < l;
            let ahead = time_us > l.saturating_add(CLOCK_AHEAD_US);
            if back || ahead {
                if !self.confirm_jump(time_us) {
                    self.counts.clock_outliers += 1;
                    return None;
                }
                self.counts.clock_resets += 1;
                if back {
                    // the frames' time goes on from the last frame's
                    let last = self.last_frame_us.unwrap_or(i128::from(l) + self.shift_us);
                    self.shift_us = last + self.last_dt_us.max(1) - i128::from(time_us);
                }
                // (ages are measured on the new clock)
                self.demands = None;
                self.global_vel = self.global_vel.map(|(v, _)| (v, time_us));
            } else if time_us <= l {
                self.counts.time_not_increasing += 1;
                return None;
            } else {
                self.jump = None;
            }
        }
        self.last_us = Some(time_us);
        let t = i128::from(time_us) + self.shift_us;
        if let Some(p) = self.last_frame_us {
            self.last_dt_us = (t - p).clamp(1, 100_000);
        }
        Some(t)
    }

    /// Whether a time off the clock is confirmed: the `CLOCK_CONFIRM`-th in a row that
    /// increases by less than 1 s from the one before it.
    fn confirm_jump(&mut self, time_us: u64) -> bool {
        let n = match self.jump {
            Some((p, n)) if time_us > p && time_us - p < CLOCK_BACK_US => n + 1,
            _ => 1,
        };
        self.jump = (n < CLOCK_CONFIRM).then_some((time_us, n));
        n >= CLOCK_CONFIRM
    }

    /// The vertical velocity of a GLOBAL_POSITION_INT at most 1 s old (by the IMU's clock).
    fn recent_vd(&self) -> Option<f64> {
        let (v, at) = self.global_vel?;
        let now = self.last_us.unwrap_or(at);
        (now.saturating_sub(at) <= 1_000_000).then_some(v[2])
    }

    fn air(&mut self, abs_pa: f64, temperature_k: f64) {
        if abs_pa > 0.0 && temperature_k > 0.0 {
            self.static_pa = Some(abs_pa);
            self.temperature_k = Some(temperature_k);
            self.rho = Some(abs_pa / (R_AIR * temperature_k));
        }
    }

    fn diff(&mut self, diff_pa: f64) {
        // autopilots send exactly 0 when they have no airspeed sensor: not a pitot until a
        // reading that is not 0 came
        if diff_pa == 0.0 && !self.diff_seen {
            return;
        }
        self.diff_seen = true;
        let rho = self.rho.unwrap_or(1.225);
        self.pitot = Some((2.0 * diff_pa.max(0.0) / rho).sqrt());
    }

    fn imu(&mut self, input: Input) -> Option<SensorFrame> {
        let Input::Imu {
            time_us,
            acc_mps2,
            gyro_radps,
            abs_pressure_pa,
            diff_pressure_pa,
            temperature_k,
            pressure_alt_m,
        } = input
        else {
            return None;
        };
        if let (Some(p), Some(t)) = (abs_pressure_pa, temperature_k) {
            self.air(p, t);
        }
        if let Some(dp) = diff_pressure_pa {
            self.diff(dp);
        }
        if let Some(h) = pressure_alt_m {
            let h0 = *self.pressure_alt0_m.get_or_insert(h);
            if self.global_vel.is_none() && !self.local_seen {
                self.alt_m = Some(h - h0);
            }
        }
        let t_us = self.frame_time(time_us)?;
        // (a demand that came before any IMU time is as old as this one)
        if let Some((_, _, at @ None)) = &mut self.demands {
            *at = Some(time_us);
        }
        let (Some(euler), Some(alt)) = (self.attitude, self.alt_m) else {
            self.counts.before_attitude += 1;
            return None;
        };
        self.last_frame_us = Some(t_us);
        let t0 = *self.t0_us.get_or_insert(t_us);
        self.counts.frames += 1;
        Some(SensorFrame {
            t_s: (t_us - t0) as f64 * 1e-6,
            acc_body_mps2: Vector3::from(acc_mps2),
            gyro_body_radps: Vector3::from(gyro_radps),
            euler_rad: euler,
            alt_m: alt,
            gnss_vel_ned_mps: self.gnss.take().map(Vector3::from),
            pitot_mps: self.pitot.take(),
            controls: self.controls(),
            rho_kgm3: self.rho,
        })
    }
}

fn finite(input: &Input) -> bool {
    let all = |v: &[f64]| v.iter().all(|x| x.is_finite());
    match *input {
        Input::Imu {
            acc_mps2,
            gyro_radps,
            abs_pressure_pa,
            diff_pressure_pa,
            temperature_k,
            pressure_alt_m,
            ..
        } => {
            let opt = [
                abs_pressure_pa,
                diff_pressure_pa,
                temperature_k,
                pressure_alt_m,
            ];
            all(&acc_mps2) && all(&gyro_radps) && opt.iter().flatten().all(|x| x.is_finite())
        }
        Input::Attitude(e) => all(&e),
        Input::GpsRaw {
            speed_mps,
            course_rad,
            ..
        } => [speed_mps, course_rad]
            .iter()
            .flatten()
            .all(|x| x.is_finite()),
        Input::GlobalPosition {
            vel_ned_mps,
            relative_alt_m,
        } => all(&vel_ned_mps) && relative_alt_m.is_finite(),
        Input::Pressure {
            abs_pa,
            diff_pa,
            temperature_k,
        } => all(&[abs_pa, diff_pa, temperature_k]),
        Input::VfrAirspeed(v) => v.is_finite(),
        Input::LocalPosition { vel_ned_mps, z_m } => all(&vel_ned_mps) && z_m.is_finite(),
        Input::Demands { rpy, throttle } => all(&rpy) && throttle.is_finite(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(t_us: u64) -> Input {
        Input::Imu {
            time_us: t_us,
            acc_mps2: [0.1, 0.2, -9.8],
            gyro_radps: [0.01, 0.02, 0.03],
            abs_pressure_pa: Some(95_000.0),
            diff_pressure_pa: None,
            temperature_k: Some(290.0),
            pressure_alt_m: Some(500.0),
        }
    }

    #[test]
    fn frames_hold_attitude_and_carry_sparse_samples_once() {
        let mut a = Assembler::default();
        assert!(a.push(imu(1_000)).is_none());
        a.push(Input::Attitude([0.1, 0.2, 0.3]));
        a.push(Input::GlobalPosition {
            vel_ned_mps: [1.0, 2.0, 0.5],
            relative_alt_m: 40.0,
        });
        a.push(Input::GpsRaw {
            fix_3d: true,
            speed_mps: Some(20.0),
            course_rad: Some(0.5),
        });
        a.push(Input::Pressure {
            abs_pa: 95_000.0,
            diff_pa: 200.0,
            temperature_k: 290.0,
        });
        let f = a.push(imu(11_000)).unwrap();
        assert_eq!(f.t_s, 0.0);
        assert_eq!(f.euler_rad, [0.1, 0.2, 0.3]);
        assert_eq!(f.alt_m, 40.0);
        let g = f.gnss_vel_ned_mps.unwrap();
        assert!((g[0] - 20.0 * 0.5f64.cos()).abs() < 1e-12 && g[2] == 0.5);
        // true airspeed from the differential pressure and the density
        let rho: f64 = 95_000.0 / (287.053 * 290.0);
        assert!((f.pitot_mps.unwrap() - (400.0 / rho).sqrt()).abs() < 1e-12);
        assert_eq!(f.rho_kgm3, Some(rho));
        let f2 = a.push(imu(21_000)).unwrap();
        assert!((f2.t_s - 0.01).abs() < 1e-12);
        assert!(f2.gnss_vel_ned_mps.is_none() && f2.pitot_mps.is_none());
        // time not increasing, not finite, no fix: counted, not passed on
        assert!(a.push(imu(21_000)).is_none());
        a.push(Input::Attitude([f64::NAN, 0.0, 0.0]));
        a.push(Input::GpsRaw {
            fix_3d: false,
            speed_mps: Some(1.0),
            course_rad: Some(0.0),
        });
        let c = a.counts();
        assert_eq!(
            (
                c.frames,
                c.before_attitude,
                c.time_not_increasing,
                c.not_finite,
                c.no_fix
            ),
            (2, 1, 1, 1, 1)
        );
    }

    #[test]
    fn without_gps_raw_the_fused_velocity_and_the_vfr_airspeed_are_used() {
        let mut a = Assembler::default();
        a.push(Input::Attitude([0.0; 3]));
        a.push(imu(0));
        a.push(Input::GlobalPosition {
            vel_ned_mps: [3.0, 4.0, -1.0],
            relative_alt_m: 12.0,
        });
        a.push(Input::VfrAirspeed(17.5));
        let f = a.push(imu(10_000)).unwrap();
        assert_eq!(f.gnss_vel_ned_mps.unwrap(), Vector3::new(3.0, 4.0, -1.0));
        assert_eq!(f.pitot_mps, Some(17.5));
        // an exact 0 (no airspeed sensor) is not a pitot reading: VFR_HUD's airspeed stays
        a.push(Input::Pressure {
            abs_pa: 100_000.0,
            diff_pa: 0.0,
            temperature_k: 288.0,
        });
        a.push(Input::VfrAirspeed(17.0));
        assert_eq!(a.push(imu(20_000)).unwrap().pitot_mps, Some(17.0));
        // once a differential pressure is seen, VFR_HUD's airspeed is not used
        a.push(Input::Pressure {
            abs_pa: 100_000.0,
            diff_pa: 50.0,
            temperature_k: 288.0,
        });
        a.push(Input::VfrAirspeed(17.5));
        let rho = 100_000.0 / (287.053 * 288.0);
        let v = a.push(imu(30_000)).unwrap().pitot_mps.unwrap();
        assert!((v - (100.0f64 / rho).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn a_clock_reset_goes_on_from_the_last_frame_and_outliers_are_dropped() {
        let mut a = Assembler::default();
        a.push(Input::Attitude([0.0; 3]));
        a.push(Input::GlobalPosition {
            vel_ned_mps: [0.0; 3],
            relative_alt_m: 1.0,
        });
        for k in 0..5 {
            a.push(imu(100_000_000 + k * 10_000)).unwrap();
        }
        // 0.5 s back: a late (reordered) message, refused
        assert!(a.push(imu(99_540_000)).is_none());
        // one forged time, far back then far ahead: dropped, the clock goes on
        assert!(a.push(imu(5)).is_none());
        assert!(a.push(imu(u64::MAX / 4)).is_none());
        let f = a.push(imu(100_050_000)).unwrap();
        assert!((f.t_s - 0.05).abs() < 1e-9, "{}", f.t_s);
        // the autopilot rebooted: confirmed by the third message on its new clock, the
        // frames' time goes on from the last frame's
        assert!(a.push(imu(2_000)).is_none());
        assert!(a.push(imu(12_000)).is_none());
        let g = a.push(imu(22_000)).unwrap();
        assert!((g.t_s - 0.06).abs() < 1e-9, "{}", g.t_s);
        let h = a.push(imu(32_000)).unwrap();
        assert!((h.t_s - 0.07).abs() < 1e-9, "{}", h.t_s);
        // a 60 s silence is a gap; 2 h more, a jump to confirm, then the gap is kept
        let k = a.push(imu(60_032_000)).unwrap();
        assert!((k.t_s - 60.07).abs() < 1e-9, "{}", k.t_s);
        let two_h = 7_200_000_000;
        for t in [two_h + 60_032_000, two_h + 60_042_000] {
            assert!(a.push(imu(t)).is_none());
        }
        let k = a.push(imu(two_h + 60_052_000)).unwrap();
        assert!((k.t_s - 7260.09).abs() < 1e-6, "{}", k.t_s);
        let c = a.counts();
        assert_eq!(
            (
                c.clock_resets,
                c.clock_outliers,
                c.time_not_increasing,
                c.frames
            ),
            (2, 6, 1, 10)
        );
    }

    #[test]
    fn local_position_is_the_last_fallback_and_demands_become_surfaces() {
        let throws: SurfaceThrows = "20,25,30".parse().unwrap();
        let mut a = Assembler::new(Some(throws));
        a.push(Input::Attitude([0.0; 3]));
        a.push(Input::LocalPosition {
            vel_ned_mps: [5.0, 6.0, -0.5],
            z_m: -30.0,
        });
        a.push(Input::Demands {
            rpy: [0.5, 0.5, -1.0],
            throttle: 0.6,
        });
        let f = a.push(imu(0)).unwrap();
        assert_eq!(f.alt_m, 30.0);
        assert_eq!(f.gnss_vel_ned_mps, Some(Vector3::new(5.0, 6.0, -0.5)));
        let c = f.controls.unwrap();
        assert!((c.aileron_rad - 10f64.to_radians()).abs() < 1e-12);
        assert!((c.elevator_rad + 12.5f64.to_radians()).abs() < 1e-12);
        assert!((c.rudder_rad - 30f64.to_radians()).abs() < 1e-12);
        assert_eq!(c.throttle, 0.6);
        // the global position wins over the local one
        a.push(Input::GlobalPosition {
            vel_ned_mps: [1.0, 1.0, 0.0],
            relative_alt_m: 40.0,
        });
        a.push(Input::LocalPosition {
            vel_ned_mps: [5.0, 6.0, -0.5],
            z_m: -30.0,
        });
        let f = a.push(imu(500_000)).unwrap();
        assert_eq!(f.alt_m, 40.0);
        assert!(f.controls.is_some());
        // demands older than 1 s are not put on frames
        assert!(a.push(imu(1_200_000)).unwrap().controls.is_none());
        // without throws, no controls
        let mut b = Assembler::default();
        b.push(Input::Attitude([0.0; 3]));
        b.push(Input::LocalPosition {
            vel_ned_mps: [0.0; 3],
            z_m: 0.0,
        });
        b.push(Input::Demands {
            rpy: [0.5; 3],
            throttle: 0.5,
        });
        assert!(b.push(imu(0)).unwrap().controls.is_none());
    }
}
