//! Aerodynamic and propulsive forces and moments (Beard & McLain ch. 4, stall blending of
//! seed 000 eqs. 47-52), with the model effects of the catalog applied.

use crate::aircraft::{Aircraft, ElevatorDrag, Propulsion};
use crate::frames::{air_data, AirData};
use crate::sim::effects::Effects;
use nalgebra::Vector3;
use std::f64::consts::PI;

/// Control inputs, Beard & McLain sign conventions.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Controls {
    /// Aileron, rad.
    pub aileron_rad: f64,
    /// Elevator, rad (positive trailing edge down, nose-down moment).
    pub elevator_rad: f64,
    /// Rudder, rad.
    pub rudder_rad: f64,
    /// Throttle, 0..1.
    pub throttle: f64,
}

/// Forces and moments on the airframe, excluding gravity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AeroOutput {
    /// Aerodynamic plus propulsive force, body FRD, N.
    pub force_body_n: Vector3<f64>,
    /// Moment about the centre of gravity, body FRD, N m.
    pub moment_body_nm: Vector3<f64>,
    /// Lift, N (perpendicular to the relative wind in the body x-z plane).
    pub lift_n: f64,
    /// Drag, N.
    pub drag_n: f64,
    /// Side force, N.
    pub side_n: f64,
    /// Propeller thrust along body x, N.
    pub thrust_n: f64,
    /// Propeller speed, rad/s, for models that have one.
    pub prop_speed_radps: Option<f64>,
    /// Airspeed, AoA and sideslip the forces were computed at.
    pub air: AirData,
}

/// Stall blending function sigma(alpha) of seed 000 eq. (47).
pub fn stall_blend(alpha_rad: f64, m: f64, alpha0_rad: f64) -> f64 {
    // Written with exponentials of bounded arguments so that large M |alpha| cannot overflow.
    let e1 = (-m * (alpha_rad - alpha0_rad)).min(700.0).exp();
    let e2 = (m * (alpha_rad + alpha0_rad)).min(700.0).exp();
    (1.0 + e1 + e2) / ((1.0 + e1) * (1.0 + e2))
}

/// Static lift coefficient C_L(alpha) of seed 000 eq. (48), blended with the flat plate.
pub fn lift_coefficient(ac: &Aircraft, alpha_rad: f64, alpha0_rad: f64) -> f64 {
    let s = stall_blend(alpha_rad, ac.aero.stall_m, alpha0_rad);
    lift_blended(ac, alpha_rad, s, alpha_rad.sin_cos())
}

/// [`lift_coefficient`] with the stall blend `s` and `(sin, cos)` of the AoA given.
fn lift_blended(ac: &Aircraft, alpha_rad: f64, s: f64, (sa, ca): (f64, f64)) -> f64 {
    let a = &ac.aero;
    (1.0 - s) * (a.c_l_0 + a.c_l_alpha * alpha_rad) + s * 2.0 * alpha_rad.signum() * sa * sa * ca
}

/// Static drag coefficient C_D(alpha, beta): parasitic and quadratic terms, the induced drag
/// blended out in stall and the flat-plate drag blended in (seed 000 eq. 50).
pub fn drag_coefficient(ac: &Aircraft, alpha_rad: f64, beta_rad: f64, alpha0_rad: f64) -> f64 {
    let s = stall_blend(alpha_rad, ac.aero.stall_m, alpha0_rad);
    drag_blended(ac, alpha_rad, beta_rad, s, alpha_rad.sin())
}

/// [`drag_coefficient`] with the stall blend `s` and the sine of the AoA given.
fn drag_blended(ac: &Aircraft, alpha_rad: f64, beta_rad: f64, s: f64, sa: f64) -> f64 {
    let a = &ac.aero;
    let mut cd = a.c_d_0
        + a.c_d_alpha1 * alpha_rad
        + a.c_d_alpha2 * alpha_rad * alpha_rad
        + a.c_d_beta1 * beta_rad
        + a.c_d_beta2 * beta_rad * beta_rad;
    if a.induced_drag {
        let cl_lin = a.c_l_0 + a.c_l_alpha * alpha_rad;
        cd += (1.0 - s) * cl_lin * cl_lin / (PI * a.oswald_e * ac.aspect_ratio());
    }
    cd + s * 2.0 * sa.abs().powi(3)
}

/// Thrust (N), roll torque (N m) and propeller speed (rad/s) at airspeed and throttle.
pub fn propulsion(ac: &Aircraft, rho: f64, va_mps: f64, throttle: f64) -> (f64, f64, Option<f64>) {
    match ac.propulsion {
        Propulsion::Bm2012 {
            s_prop_m2,
            c_prop,
            k_motor,
            k_t_p,
            k_omega,
        } => {
            let t =
                0.5 * rho * s_prop_m2 * c_prop * ((k_motor * throttle).powi(2) - va_mps * va_mps);
            (t, -k_t_p * (k_omega * throttle).powi(2), None)
        }
        Propulsion::GryteX8 {
            s_prop_m2,
            c_prop,
            k_motor,
            k_t_p,
            k_omega,
        } => {
            let vd = va_mps + throttle * (k_motor - va_mps);
            let t = 0.5 * rho * s_prop_m2 * c_prop * vd * (vd - va_mps);
            (t, -k_t_p * (k_omega * throttle).powi(2), None)
        }
        Propulsion::MotorPropeller {
            prop_diameter_m: d,
            kv_vs_per_rad,
            kq_nm_per_a,
            r_motor_ohm,
            i0_a,
            v_max_v,
            c_q2,
            c_q1,
            c_q0,
            c_t2,
            c_t1,
            c_t0,
        } => {
            let v_in = v_max_v * throttle;
            let a = rho * d.powi(5) * c_q0 / (4.0 * PI * PI);
            let b = rho * d.powi(4) * c_q1 * va_mps / (2.0 * PI)
                + kq_nm_per_a * kv_vs_per_rad / r_motor_ohm;
            let c = rho * d.powi(3) * c_q2 * va_mps * va_mps - kq_nm_per_a * v_in / r_motor_ohm
                + kq_nm_per_a * i0_a;
            let disc = (b * b - 4.0 * a * c).max(0.0);
            let omega = ((-b + disc.sqrt()) / (2.0 * a)).max(0.0);
            let n = omega / (2.0 * PI);
            let t = rho * d.powi(4) * c_t0 * n * n
                + rho * d.powi(3) * c_t1 * va_mps * n
                + rho * d.powi(2) * c_t2 * va_mps * va_mps;
            let q = rho * d.powi(5) * c_q0 * n * n
                + rho * d.powi(4) * c_q1 * va_mps * n
                + rho * d.powi(3) * c_q2 * va_mps * va_mps;
            // The propeller's reaction torque on the airframe opposes its rotation (Beard &
            // McLain 2012 sign; some ports add +Q).
            (t, -q, Some(omega))
        }
        Propulsion::ThrottlePolynomial {
            t_throttle_n,
            t_throttle2_n,
            t_throttle_airspeed_ns_per_m,
        } => {
            let t = throttle
                * (t_throttle_n + t_throttle2_n * throttle + t_throttle_airspeed_ns_per_m * va_mps);
            (t, 0.0, None)
        }
    }
}

/// The aerodynamic and propulsive force alone (body FRD, N) at the air data `air` (AoA and
/// sideslip given, not derived from a velocity), with the propeller's thrust `thrust_n`
/// (the effects' scale applied): what [`forces_moments`] computes for its force, for
/// callers that evaluate the force at many angles of one airspeed (the diagnosis's AoA
/// solver); the moments are not computed.
pub fn aero_force(
    ac: &Aircraft,
    effects: &Effects,
    rho: f64,
    air: &AirData,
    omega_body_radps: &Vector3<f64>,
    ctrl: &Controls,
    thrust_n: f64,
) -> AeroForce {
    let sc = air.alpha_rad.sin_cos();
    aero_force_sc(ac, effects, rho, air, sc, omega_body_radps, ctrl, thrust_n)
}

/// [`aero_force`] with the AoA's sine and cosine given (`(sa, ca)`): a caller that
/// needs them too (the diagnosis's airspeed) computes them once.
#[allow(clippy::too_many_arguments)]
pub fn aero_force_sc(
    ac: &Aircraft,
    effects: &Effects,
    rho: f64,
    air: &AirData,
    (sa, ca): (f64, f64),
    omega_body_radps: &Vector3<f64>,
    ctrl: &Controls,
    thrust_n: f64,
) -> AeroForce {
    let va = air.airspeed_mps;
    if va < 0.1 {
        return AeroForce {
            force_body_n: Vector3::new(thrust_n, 0.0, 0.0),
            lift_n: 0.0,
            drag_n: 0.0,
            side_n: 0.0,
        };
    }
    let a = &ac.aero;
    let (alpha, beta) = (air.alpha_rad, air.beta_rad);
    let (p, q, r) = (omega_body_radps.x, omega_body_radps.y, omega_body_radps.z);
    let (qbar_s, c_half, b_half) = scales(ac, rho, va);
    let alpha0 = effects.stall_alpha0_rad.unwrap_or(a.stall_alpha0_rad);
    let de = ctrl.elevator_rad;
    let s = stall_blend(alpha, a.stall_m, alpha0);
    let c_lift = effects.lift_scale
        * (lift_blended(ac, alpha, s, (sa, ca))
            + (a.c_l_q + effects.cl_q) * c_half * q
            + (a.c_l_delta_e + effects.cl_delta_e) * de);
    let de_drag = match a.elevator_drag {
        ElevatorDrag::Linear => de,
        ElevatorDrag::Abs => de.abs(),
        ElevatorDrag::Square => de * de,
    };
    let c_drag = effects.drag_scale
        * (drag_blended(ac, alpha, beta, s, sa) + a.c_d_q * c_half * q + a.c_d_delta_e * de_drag);
    let c_side = a.c_y_0
        + (a.c_y_beta + effects.cy_beta) * beta
        + a.c_y_p * b_half * p
        + a.c_y_r * b_half * r
        + a.c_y_delta_a * ctrl.aileron_rad
        + a.c_y_delta_r * ctrl.rudder_rad;
    let lift = qbar_s * c_lift;
    let drag = qbar_s * c_drag;
    let side = qbar_s * c_side;
    // Seed 000 eq. (52): stability-axis lift and drag into body x and z.
    AeroForce {
        force_body_n: Vector3::new(
            -drag * ca + lift * sa + thrust_n,
            side,
            -drag * sa - lift * ca,
        ),
        lift_n: lift,
        drag_n: drag,
        side_n: side,
    }
}

/// The dynamic pressure times the wing area (N) and the rate scales `c / 2V` and `b / 2V`
/// (s) at airspeed `va`.
fn scales(ac: &Aircraft, rho: f64, va: f64) -> (f64, f64, f64) {
    let g = &ac.geometry;
    (
        0.5 * rho * va * va * g.wing_area_m2,
        g.mean_chord_m / (2.0 * va),
        g.wing_span_m / (2.0 * va),
    )
}

/// The force part of [`AeroOutput`] ([`aero_force`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AeroForce {
    /// Aerodynamic plus propulsive force, body FRD, N.
    pub force_body_n: Vector3<f64>,
    /// Lift, N.
    pub lift_n: f64,
    /// Drag, N.
    pub drag_n: f64,
    /// Side force, N.
    pub side_n: f64,
}

/// Forces and moments for a relative velocity (body), body rates and controls.
pub fn forces_moments(
    ac: &Aircraft,
    effects: &Effects,
    rho: f64,
    v_rel_body_mps: &Vector3<f64>,
    omega_body_radps: &Vector3<f64>,
    ctrl: &Controls,
) -> AeroOutput {
    let air = air_data(v_rel_body_mps);
    let va = air.airspeed_mps;
    let (thrust_nominal, prop_torque, prop_speed) = propulsion(ac, rho, va, ctrl.throttle);
    let thrust = effects.thrust_scale * thrust_nominal;
    if va < 0.1 {
        // No meaningful aerodynamics without relative wind; only the propeller acts.
        return AeroOutput {
            force_body_n: Vector3::new(thrust, 0.0, 0.0),
            moment_body_nm: Vector3::new(prop_torque, 0.0, 0.0),
            lift_n: 0.0,
            drag_n: 0.0,
            side_n: 0.0,
            thrust_n: thrust,
            prop_speed_radps: prop_speed,
            air,
        };
    }
    let a = &ac.aero;
    let g = &ac.geometry;
    let (alpha, beta) = (air.alpha_rad, air.beta_rad);
    let (p, q, r) = (omega_body_radps.x, omega_body_radps.y, omega_body_radps.z);
    let (qbar_s, c_half, b_half) = scales(ac, rho, va);
    let de = ctrl.elevator_rad;
    let f = aero_force(ac, effects, rho, &air, omega_body_radps, ctrl, thrust);
    let (lift, drag, side) = (f.lift_n, f.drag_n, f.side_n);

    let c_ell = a.c_ell_0
        + a.c_ell_beta * beta
        + a.c_ell_p * b_half * p
        + a.c_ell_r * b_half * r
        + a.c_ell_delta_a * ctrl.aileron_rad
        + a.c_ell_delta_r * ctrl.rudder_rad;
    let c_m = a.c_m_0 + a.c_m_alpha * alpha + a.c_m_q * c_half * q + a.c_m_delta_e * de;
    let c_n = a.c_n_0
        + a.c_n_beta * beta
        + a.c_n_p * b_half * p
        + a.c_n_r * b_half * r
        + a.c_n_delta_a * ctrl.aileron_rad
        + a.c_n_delta_r * ctrl.rudder_rad;
    AeroOutput {
        force_body_n: f.force_body_n,
        moment_body_nm: Vector3::new(
            qbar_s * g.wing_span_m * c_ell + prop_torque,
            qbar_s * g.mean_chord_m * c_m,
            qbar_s * g.wing_span_m * c_n,
        ),
        lift_n: lift,
        drag_n: drag,
        side_n: side,
        thrust_n: thrust,
        prop_speed_radps: prop_speed,
        air,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ac(name: &str) -> Aircraft {
        Aircraft::load(name).unwrap()
    }

    #[test]
    fn the_force_at_given_angles_is_the_force_of_the_velocity() {
        // the diagnosis evaluates the force at angles it chooses; the simulator from a
        // velocity: the same force, across AoA (past the stall), sideslip and controls
        let effects = Effects {
            lift_scale: 0.9,
            thrust_scale: 1.1,
            cl_q: -3.0,
            ..Default::default()
        };
        for name in crate::aircraft::BUILTIN_AIRCRAFT {
            let ac = ac(name);
            let rho = ac.environment.rho_kgm3;
            for k in 0..40 {
                let (alpha, beta, va) = (-0.2 + 0.02 * k as f64, 0.15 - 0.008 * k as f64, 19.0);
                let v = va
                    * Vector3::new(
                        alpha.cos() * beta.cos(),
                        beta.sin(),
                        alpha.sin() * beta.cos(),
                    );
                let omega = Vector3::new(0.1, -0.2 + 0.01 * k as f64, 0.05);
                let ctrl = Controls {
                    aileron_rad: 0.02,
                    elevator_rad: -0.05 + 0.003 * k as f64,
                    rudder_rad: -0.01,
                    throttle: 0.3 + 0.01 * k as f64,
                };
                let whole = forces_moments(&ac, &effects, rho, &v, &omega, &ctrl);
                let air = AirData {
                    airspeed_mps: va,
                    alpha_rad: alpha,
                    beta_rad: beta,
                };
                let thrust = effects.thrust_scale * propulsion(&ac, rho, va, ctrl.throttle).0;
                let f = aero_force(&ac, &effects, rho, &air, &omega, &ctrl, thrust);
                let d = (f.force_body_n - whole.force_body_n).norm();
                assert!(
                    d < 1e-9 * whole.force_body_n.norm().max(1.0),
                    "{name} {k}: {d}"
                );
                assert!((f.lift_n - whole.lift_n).abs() < 1e-9 * whole.lift_n.abs().max(1.0));
                // and both are the seed's equations, written out here from the public
                // coefficients (an independent composition)
                let (a, g) = (&ac.aero, &ac.geometry);
                let qs = 0.5 * rho * va * va * g.wing_area_m2;
                let (c_half, b_half) = (g.mean_chord_m / (2.0 * va), g.wing_span_m / (2.0 * va));
                let a0 = a.stall_alpha0_rad;
                let lift = qs
                    * 0.9
                    * (lift_coefficient(&ac, alpha, a0)
                        + (a.c_l_q - 3.0) * c_half * omega.y
                        + a.c_l_delta_e * ctrl.elevator_rad);
                let de = ctrl.elevator_rad;
                let de_drag = match a.elevator_drag {
                    ElevatorDrag::Linear => de,
                    ElevatorDrag::Abs => de.abs(),
                    ElevatorDrag::Square => de * de,
                };
                let drag = qs
                    * (drag_coefficient(&ac, alpha, beta, a0)
                        + a.c_d_q * c_half * omega.y
                        + a.c_d_delta_e * de_drag);
                let side = qs
                    * (a.c_y_0
                        + a.c_y_beta * beta
                        + (a.c_y_p * omega.x + a.c_y_r * omega.z) * b_half
                        + a.c_y_delta_a * ctrl.aileron_rad
                        + a.c_y_delta_r * ctrl.rudder_rad);
                let expected = Vector3::new(
                    -drag * alpha.cos() + lift * alpha.sin() + thrust,
                    side,
                    -drag * alpha.sin() - lift * alpha.cos(),
                );
                let d = (f.force_body_n - expected).norm();
                assert!(d < 1e-9 * expected.norm().max(1.0), "{name} {k}: {d}");
                // below 0.1 m/s only the propeller acts
                let still = forces_moments(&ac, &effects, rho, &(v * 1e-3), &omega, &ctrl);
                assert_eq!((still.force_body_n.y, still.force_body_n.z), (0.0, 0.0));
            }
        }
    }

    #[test]
    fn alpha_stall_in_files_is_the_lift_maximum() {
        for name in crate::aircraft::BUILTIN_AIRCRAFT {
            let ac = ac(name);
            let a0 = ac.aero.stall_alpha0_rad;
            let (mut best_a, mut best_cl) = (0.0, f64::MIN);
            for i in 0..=80_000 {
                let a = i as f64 * 1e-5;
                let cl = lift_coefficient(&ac, a, a0);
                if cl > best_cl {
                    best_cl = cl;
                    best_a = a;
                }
            }
            assert!(
                (best_a - ac.alpha_stall_rad).abs() < 0.002,
                "{name}: C_L max at {best_a}, file says {}",
                ac.alpha_stall_rad
            );
        }
    }

    #[test]
    fn blend_limits() {
        assert!(stall_blend(0.0, 50.0, 0.47) < 1e-9);
        assert!(stall_blend(1.0, 50.0, 0.47) > 1.0 - 1e-9);
        assert!(stall_blend(-1.0, 50.0, 0.47) > 1.0 - 1e-9);
        assert!((stall_blend(0.47, 50.0, 0.47) - 0.5).abs() < 1e-6);
        assert!(stall_blend(100.0, 50.0, 0.47).is_finite());
    }

    #[test]
    fn forces_point_the_right_way_in_level_flight() {
        let ac = ac("aerosonde");
        let v = Vector3::new(25.0 * 0.05f64.cos(), 0.0, 25.0 * 0.05f64.sin());
        let out = forces_moments(
            &ac,
            &Effects::default(),
            ac.environment.rho_kgm3,
            &v,
            &Vector3::zeros(),
            &Controls {
                throttle: 0.7,
                ..Default::default()
            },
        );
        assert!(out.lift_n > 0.0 && out.drag_n > 0.0 && out.thrust_n > 0.0);
        assert!(out.force_body_n.z < 0.0, "lift acts up (negative z)");
        // about the weight at trim-like conditions
        let w = ac.mass.mass_kg * ac.environment.gravity_mps2;
        assert!((out.lift_n / w - 1.0).abs() < 0.2, "{}", out.lift_n / w);
        assert!(out.prop_speed_radps.is_some_and(|o| o > 100.0));
    }
}
