//! Successive-loop-closure autopilot (Beard & McLain ch. 6): course -> roll -> aileron,
//! altitude -> pitch -> elevator, airspeed -> throttle, and a yaw damper on the rudder.
//!
//! Gains are designed from the aircraft file at the trim airspeed with the book's formulas
//! (`parameters.md` section 4). The autopilot flies on the *true* state: the simulator's
//! sensor effects then change only their sensor channel, never the flight.

use crate::aircraft::{Aircraft, InertiaGammas};
use crate::frames::wrap_pi;
use crate::sim::aero::{forces_moments, Controls};
use crate::sim::dynamics::Trim;
use crate::sim::effects::Effects;
use nalgebra::Vector3;

/// What the autopilot is asked to hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Commands {
    /// Course over ground, rad (north = 0, east = pi/2).
    pub course_rad: f64,
    /// Commanded rate of turn, rad/s (circling); feeds the roll feed-forward.
    pub course_rate_radps: f64,
    /// Height above ground, m.
    pub altitude_m: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Open-loop elevator input added to the autopilot's elevator, rad (system
    /// identification manoeuvres; 0 in normal flight).
    pub elevator_input_rad: f64,
}

/// The part of the true state the autopilot uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightState {
    /// Roll, pitch, yaw, rad.
    pub euler_rad: [f64; 3],
    /// Body rates, rad/s.
    pub omega_body_radps: Vector3<f64>,
    /// Course over ground, rad.
    pub course_rad: f64,
    /// Ground speed, m/s.
    pub ground_speed_mps: f64,
    /// Height above ground, m.
    pub altitude_m: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
}

/// Loop gains.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(missing_docs)]
pub struct Gains {
    pub roll_kp: f64,
    pub roll_kd: f64,
    pub course_kp: f64,
    pub course_ki: f64,
    pub pitch_kp: f64,
    pub pitch_kd: f64,
    pub altitude_kp: f64,
    pub altitude_ki: f64,
    pub airspeed_kp: f64,
    pub airspeed_ki: f64,
}

/// Designs the gains at a trim point.
pub fn design_gains(ac: &Aircraft, trim: &Trim) -> Gains {
    let t = &ac.autopilot;
    let va = trim.airspeed_mps;
    let rho = ac.environment.rho_kgm3;
    let g = ac.environment.gravity_mps2;
    let geo = &ac.geometry;
    let a = &ac.aero;
    let gm = InertiaGammas::new(&ac.mass);
    let qbar_s = 0.5 * rho * va * va * geo.wing_area_m2;
    let c_p_p = gm.g3 * a.c_ell_p + gm.g4 * a.c_n_p;
    let c_p_da = gm.g3 * a.c_ell_delta_a + gm.g4 * a.c_n_delta_a;
    let a_phi1 = -qbar_s * geo.wing_span_m * c_p_p * geo.wing_span_m / (2.0 * va);
    let a_phi2 = qbar_s * geo.wing_span_m * c_p_da;
    let roll_kp = t.wn_roll * t.wn_roll / a_phi2;
    let roll_kd = (2.0 * t.zeta_roll * t.wn_roll - a_phi1) / a_phi2;
    let wn_course = t.wn_roll / t.wn_course_ratio;
    let course_kp = 2.0 * t.zeta_course * wn_course * va / g;
    let course_ki = wn_course * wn_course * va / g;
    let k_theta = qbar_s * geo.mean_chord_m / ac.mass.jy_kgm2;
    let a_theta1 = -k_theta * a.c_m_q * geo.mean_chord_m / (2.0 * va);
    let a_theta2 = -k_theta * a.c_m_alpha;
    let a_theta3 = k_theta * a.c_m_delta_e;
    let pitch_kp = (t.wn_pitch * t.wn_pitch - a_theta2) / a_theta3;
    let pitch_kd = (2.0 * t.zeta_pitch * t.wn_pitch - a_theta1) / a_theta3;
    let k_theta_dc = pitch_kp * a_theta3 / (a_theta2 + pitch_kp * a_theta3);
    let wn_alt = t.wn_pitch / t.wn_altitude_ratio;
    let altitude_kp = 2.0 * t.zeta_altitude * wn_alt / (k_theta_dc * va);
    let altitude_ki = wn_alt * wn_alt / (k_theta_dc * va);
    // a_V1 = -d(Va')/dVa, a_V2 = d(Va')/d(throttle), by central differences of the
    // along-track acceleration (thrust - drag) / m at the trim angle of attack.
    let along = |va: f64, throttle: f64| {
        let v = Vector3::new(va * trim.alpha_rad.cos(), 0.0, va * trim.alpha_rad.sin());
        let ctrl = Controls {
            throttle,
            ..trim.controls
        };
        let out = forces_moments(ac, &Effects::default(), rho, &v, &Vector3::zeros(), &ctrl);
        (out.thrust_n - out.drag_n) / ac.mass.mass_kg
    };
    let h = 1e-4;
    let dt = trim.controls.throttle;
    let a_v1 = -(along(va + h, dt) - along(va - h, dt)) / (2.0 * h);
    let a_v2 = (along(va, dt + h) - along(va, dt - h)) / (2.0 * h);
    let airspeed_kp = (2.0 * t.zeta_airspeed * t.wn_airspeed - a_v1) / a_v2;
    let airspeed_ki = t.wn_airspeed * t.wn_airspeed / a_v2;
    Gains {
        roll_kp,
        roll_kd,
        course_kp,
        course_ki,
        pitch_kp,
        pitch_kd,
        altitude_kp,
        altitude_ki,
        airspeed_kp,
        airspeed_ki,
    }
}

/// Autopilot state: integrators and the yaw-damper washout.
#[derive(Debug, Clone, PartialEq)]
pub struct Autopilot {
    gains: Gains,
    trim: Trim,
    roll_max_rad: f64,
    pitch_max_rad: f64,
    altitude_zone_m: f64,
    max_climb_rate_mps: f64,
    aileron_max_rad: f64,
    elevator_max_rad: f64,
    rudder_max_rad: f64,
    yaw_kr: f64,
    yaw_p_wo: f64,
    g: f64,
    course_int: f64,
    altitude_int: f64,
    airspeed_int: f64,
    yaw_lowpass: f64,
    altitude_ref_m: Option<f64>,
}

fn sat(x: f64, limit: f64) -> f64 {
    x.clamp(-limit, limit)
}

impl Autopilot {
    /// An autopilot for an aircraft, designed at a trim point.
    pub fn new(ac: &Aircraft, trim: Trim) -> Self {
        let t = &ac.autopilot;
        // Damping yaw rate needs a yaw moment against it: rudder sign from C_n,delta_r.
        let yaw_kr = if ac.limits.rudder_max_rad > 0.0 && ac.aero.c_n_delta_r != 0.0 {
            -t.yaw_damper_kr * ac.aero.c_n_delta_r.signum()
        } else {
            0.0
        };
        Self {
            gains: design_gains(ac, &trim),
            trim,
            roll_max_rad: t.roll_max_rad,
            pitch_max_rad: t.pitch_max_rad,
            altitude_zone_m: t.altitude_zone_m,
            max_climb_rate_mps: t.max_climb_rate_mps,
            aileron_max_rad: ac.limits.aileron_max_rad,
            elevator_max_rad: ac.limits.elevator_max_rad,
            rudder_max_rad: ac.limits.rudder_max_rad,
            yaw_kr,
            yaw_p_wo: t.yaw_damper_p_wo,
            g: ac.environment.gravity_mps2,
            course_int: 0.0,
            altitude_int: 0.0,
            airspeed_int: 0.0,
            yaw_lowpass: 0.0,
            altitude_ref_m: None,
        }
    }

    /// The designed gains.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// One control update of `dt_s`.
    pub fn update(&mut self, dt_s: f64, cmd: &Commands, s: &FlightState) -> Controls {
        let k = self.gains;
        let [phi, theta, _] = s.euler_rad;
        let (p, q, r) = (
            s.omega_body_radps.x,
            s.omega_body_radps.y,
            s.omega_body_radps.z,
        );

        // Course -> roll, with the coordinated-turn feed-forward of the commanded turn rate.
        let e_chi = wrap_pi(cmd.course_rad - s.course_rad);
        let phi_ff = (s.ground_speed_mps * cmd.course_rate_radps / self.g).atan();
        let phi_unsat = phi_ff + k.course_kp * e_chi + k.course_ki * self.course_int;
        let phi_c = sat(phi_unsat, self.roll_max_rad);
        if phi_c == phi_unsat || phi_unsat.signum() != e_chi.signum() {
            self.course_int += e_chi * dt_s;
        }
        let aileron = sat(
            self.trim.controls.aileron_rad + k.roll_kp * (phi_c - phi) - k.roll_kd * p,
            self.aileron_max_rad,
        );

        // Altitude -> pitch. The command passes a rate limiter (steps become steady climbs
        // at max_climb_rate) and the error is limited to the hold zone.
        let h_ref = self.altitude_ref_m.get_or_insert(s.altitude_m);
        *h_ref += sat(cmd.altitude_m - *h_ref, self.max_climb_rate_mps * dt_s);
        let e_h = sat(*h_ref - s.altitude_m, self.altitude_zone_m);
        let theta_unsat =
            self.trim.alpha_rad + k.altitude_kp * e_h + k.altitude_ki * self.altitude_int;
        let theta_c = sat(theta_unsat, self.pitch_max_rad);
        if theta_c == theta_unsat {
            self.altitude_int += e_h * dt_s;
        }
        let elevator = sat(
            self.trim.controls.elevator_rad + k.pitch_kp * (theta_c - theta) - k.pitch_kd * q
                + cmd.elevator_input_rad,
            self.elevator_max_rad,
        );

        // Airspeed -> throttle.
        let e_v = cmd.airspeed_mps - s.airspeed_mps;
        let dt_unsat =
            self.trim.controls.throttle + k.airspeed_kp * e_v + k.airspeed_ki * self.airspeed_int;
        let throttle = dt_unsat.clamp(0.0, 1.0);
        if throttle == dt_unsat || dt_unsat.signum() != e_v.signum() {
            self.airspeed_int += e_v * dt_s;
        }

        // Yaw damper: washout s / (s + p_wo) of r.
        let alpha_lp = 1.0 - (-self.yaw_p_wo * dt_s).exp();
        self.yaw_lowpass += alpha_lp * (r - self.yaw_lowpass);
        let rudder = sat(
            self.trim.controls.rudder_rad + self.yaw_kr * (r - self.yaw_lowpass),
            self.rudder_max_rad,
        );
        Controls {
            aileron_rad: aileron,
            elevator_rad: elevator,
            rudder_rad: rudder,
            throttle,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::dynamics::trim_level;

    #[test]
    fn aerosonde_gains_match_book_values() {
        // parameters.md section 4 (derived from the published trim at 25 m/s, g = 9.8)
        let ac = Aircraft::load("aerosonde").unwrap();
        let trim = trim_level(&ac, 25.0).unwrap();
        let g = design_gains(&ac, &trim);
        let close = |a: f64, b: f64, tol: f64| ((a - b) / b).abs() < tol;
        assert!(close(g.roll_kp, 3.056, 0.01), "roll kp {}", g.roll_kp);
        assert!(close(g.roll_kd, 0.0432, 0.02), "roll kd {}", g.roll_kd);
        assert!(close(g.pitch_kp, -13.18, 0.01), "pitch kp {}", g.pitch_kp);
        assert!(close(g.pitch_kd, -0.793, 0.01), "pitch kd {}", g.pitch_kd);
        assert!(close(g.course_kp, 5.102, 0.01), "course kp {}", g.course_kp);
        assert!(
            close(g.altitude_kp, 0.0774, 0.01),
            "alt kp {}",
            g.altitude_kp
        );
        assert!(
            close(g.airspeed_kp, 1.440, 0.05),
            "airspeed kp {}",
            g.airspeed_kp
        );
        assert!(
            close(g.airspeed_ki, 1.106, 0.05),
            "airspeed ki {}",
            g.airspeed_ki
        );
    }
}
