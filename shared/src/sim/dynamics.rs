//! 6-DOF rigid-body equations of motion (Beard & McLain ch. 3, quaternion attitude), RK4
//! integration and trim.

use crate::aircraft::{Aircraft, InertiaGammas};
use crate::sim::aero::{forces_moments, Controls};
use crate::sim::effects::Effects;
use nalgebra::{Matrix3, Quaternion, SMatrix, SVector, UnitQuaternion, Vector3};

/// The 13 states: position NED (3), ground velocity in body axes (3), attitude quaternion
/// body to NED (4, scalar first), body rates (3).
pub type StateVector = SVector<f64, 13>;

/// Rigid-body state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidState {
    /// Position, NED, m (down is minus altitude).
    pub pos_ned_m: Vector3<f64>,
    /// Velocity over ground in body axes (u, v, w), m/s.
    pub vel_body_mps: Vector3<f64>,
    /// Attitude, rotation from body to NED.
    pub q_ned_from_body: UnitQuaternion<f64>,
    /// Body rates (p, q, r), rad/s.
    pub omega_body_radps: Vector3<f64>,
}

impl RigidState {
    /// Rotation matrix body to NED.
    pub fn r_ned_from_body(&self) -> Matrix3<f64> {
        *self.q_ned_from_body.to_rotation_matrix().matrix()
    }

    /// Ground velocity, NED, m/s.
    pub fn vel_ned_mps(&self) -> Vector3<f64> {
        self.q_ned_from_body * self.vel_body_mps
    }

    /// (roll, pitch, yaw), rad.
    pub fn euler_rad(&self) -> [f64; 3] {
        let (r, p, y) = self.q_ned_from_body.euler_angles();
        [r, p, y]
    }

    /// Height above the origin, m.
    pub fn altitude_m(&self) -> f64 {
        -self.pos_ned_m.z
    }

    fn to_vector(self) -> StateVector {
        let q = self.q_ned_from_body.quaternion();
        let mut x = StateVector::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&self.pos_ned_m);
        x.fixed_rows_mut::<3>(3).copy_from(&self.vel_body_mps);
        x[6] = q.w;
        x[7] = q.i;
        x[8] = q.j;
        x[9] = q.k;
        x.fixed_rows_mut::<3>(10).copy_from(&self.omega_body_radps);
        x
    }

    fn from_vector(x: &StateVector) -> Self {
        Self {
            pos_ned_m: x.fixed_rows::<3>(0).into_owned(),
            vel_body_mps: x.fixed_rows::<3>(3).into_owned(),
            q_ned_from_body: UnitQuaternion::from_quaternion(Quaternion::new(
                x[6], x[7], x[8], x[9],
            )),
            omega_body_radps: x.fixed_rows::<3>(10).into_owned(),
        }
    }
}

/// Mass properties and gravity as the equations of motion use them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyParams {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Inertia combinations.
    pub gammas: InertiaGammas,
    /// J_y, kg m^2.
    pub jy_kgm2: f64,
    /// Gravity, m/s^2 (down).
    pub gravity_mps2: f64,
}

impl BodyParams {
    /// From an aircraft file with a mass scale (the `mass_scale` effect: payload at the
    /// centre of gravity, inertia unchanged).
    pub fn new(ac: &Aircraft, mass_scale: f64) -> Self {
        Self {
            mass_kg: ac.mass.mass_kg * mass_scale,
            gammas: InertiaGammas::new(&ac.mass),
            jy_kgm2: ac.mass.jy_kgm2,
            gravity_mps2: ac.environment.gravity_mps2,
        }
    }
}

/// Time derivative of the state under non-gravitational force and moment (body axes).
/// The quaternion derivative is taken of the raw (not yet renormalised) quaternion.
pub fn derivative(
    body: &BodyParams,
    x: &StateVector,
    force_body_n: &Vector3<f64>,
    moment_body_nm: &Vector3<f64>,
) -> StateVector {
    let (e0, e1, e2, e3) = (x[6], x[7], x[8], x[9]);
    let v = Vector3::new(x[3], x[4], x[5]);
    let (p, q, r) = (x[10], x[11], x[12]);
    let rot = UnitQuaternion::from_quaternion(Quaternion::new(e0, e1, e2, e3));
    let pos_dot = rot * v;
    let g_body = rot.inverse() * Vector3::new(0.0, 0.0, body.gravity_mps2);
    let omega = Vector3::new(p, q, r);
    let v_dot = force_body_n / body.mass_kg + g_body - omega.cross(&v);
    let e_dot = [
        0.5 * (-p * e1 - q * e2 - r * e3),
        0.5 * (p * e0 + r * e2 - q * e3),
        0.5 * (q * e0 - r * e1 + p * e3),
        0.5 * (r * e0 + q * e1 - p * e2),
    ];
    let g = &body.gammas;
    let (l, m, n) = (moment_body_nm.x, moment_body_nm.y, moment_body_nm.z);
    let p_dot = g.g1 * p * q - g.g2 * q * r + g.g3 * l + g.g4 * n;
    let q_dot = g.g5 * p * r - g.g6 * (p * p - r * r) + m / body.jy_kgm2;
    let r_dot = g.g7 * p * q - g.g1 * q * r + g.g4 * l + g.g8 * n;
    StateVector::from_column_slice(&[
        pos_dot.x, pos_dot.y, pos_dot.z, v_dot.x, v_dot.y, v_dot.z, e_dot[0], e_dot[1], e_dot[2],
        e_dot[3], p_dot, q_dot, r_dot,
    ])
}

/// One RK4 step of `dt_s` with forces recomputed at every stage by `forces`, which maps a
/// state to (force, moment) in body axes. The quaternion is renormalised after the step.
pub fn rk4_step(
    body: &BodyParams,
    state: &RigidState,
    dt_s: f64,
    mut forces: impl FnMut(&RigidState) -> (Vector3<f64>, Vector3<f64>),
) -> RigidState {
    let mut f = |x: &StateVector| {
        let s = RigidState::from_vector(x);
        let (fb, mb) = forces(&s);
        derivative(body, x, &fb, &mb)
    };
    let x0 = state.to_vector();
    let k1 = f(&x0);
    let k2 = f(&(x0 + k1 * (dt_s / 2.0)));
    let k3 = f(&(x0 + k2 * (dt_s / 2.0)));
    let k4 = f(&(x0 + k3 * dt_s));
    let x1 = x0 + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt_s / 6.0);
    RigidState::from_vector(&x1)
}

/// A trimmed straight and level flight condition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trim {
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Angle of attack = pitch angle, rad.
    pub alpha_rad: f64,
    /// Control inputs.
    pub controls: Controls,
    /// Largest residual acceleration (linear m/s^2, angular rad/s^2) at the solution.
    pub residual: f64,
}

/// Why trim failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("no trim for {aircraft} at {airspeed_mps} m/s: {reason}")]
pub struct TrimError {
    /// Aircraft name.
    pub aircraft: String,
    /// Requested airspeed.
    pub airspeed_mps: f64,
    /// Why.
    pub reason: String,
}

/// Trims straight and level flight at `airspeed_mps` in still air: solves for alpha (= theta),
/// elevator, throttle, aileron and rudder so that u', w', p', q', r' vanish (damped
/// Gauss-Newton with finite-difference Jacobian; surfaces that have no effect stay at zero).
pub fn trim_level(ac: &Aircraft, airspeed_mps: f64) -> Result<Trim, TrimError> {
    let effects = Effects::default();
    let body = BodyParams::new(ac, 1.0);
    let rho = ac.environment.rho_kgm3;
    let residual = |z: &SVector<f64, 5>| -> SVector<f64, 5> {
        let (alpha, de, dt, da, dr) = (z[0], z[1], z[2], z[3], z[4]);
        let v_rel = Vector3::new(airspeed_mps * alpha.cos(), 0.0, airspeed_mps * alpha.sin());
        let ctrl = Controls {
            aileron_rad: da,
            elevator_rad: de,
            rudder_rad: dr,
            throttle: dt,
        };
        let out = forces_moments(ac, &effects, rho, &v_rel, &Vector3::zeros(), &ctrl);
        let state = RigidState {
            pos_ned_m: Vector3::zeros(),
            vel_body_mps: v_rel,
            q_ned_from_body: UnitQuaternion::from_euler_angles(0.0, alpha, 0.0),
            omega_body_radps: Vector3::zeros(),
        };
        let d = derivative(
            &body,
            &state.to_vector(),
            &out.force_body_n,
            &out.moment_body_nm,
        );
        SVector::<f64, 5>::new(d[3], d[5], d[10], d[11], d[12])
    };
    let mut z = SVector::<f64, 5>::new(0.05, 0.0, 0.5, 0.0, 0.0);
    let fail = |reason: String| TrimError {
        aircraft: ac.name.clone(),
        airspeed_mps,
        reason,
    };
    for _ in 0..100 {
        let r0 = residual(&z);
        if r0.amax() < 1e-10 {
            break;
        }
        let mut jac = SMatrix::<f64, 5, 5>::zeros();
        for k in 0..5 {
            let h = 1e-6;
            let mut zp = z;
            zp[k] += h;
            let mut zm = z;
            zm[k] -= h;
            jac.set_column(k, &((residual(&zp) - residual(&zm)) / (2.0 * h)));
        }
        let jtj = jac.transpose() * jac + SMatrix::<f64, 5, 5>::identity() * 1e-10;
        let step = jtj
            .lu()
            .solve(&(-(jac.transpose() * r0)))
            .ok_or_else(|| fail("singular Jacobian".into()))?;
        z += step;
    }
    let r = residual(&z).amax();
    if r.is_nan() || r >= 1e-6 {
        return Err(fail(format!("did not converge (residual {r:e})")));
    }
    if !(0.0..=1.0).contains(&z[2]) {
        return Err(fail(format!("needs throttle {:.3}, outside 0..1", z[2])));
    }
    Ok(Trim {
        airspeed_mps,
        alpha_rad: z[0],
        controls: Controls {
            aileron_rad: z[3],
            elevator_rad: z[1],
            rudder_rad: z[4],
            throttle: z[2],
        },
        residual: r,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body() -> BodyParams {
        BodyParams::new(&Aircraft::load("aerosonde").unwrap(), 1.0)
    }

    #[test]
    fn trim_matches_published_aerosonde_trim() {
        // parameters.md 1b: alpha = theta = 0.05001, de = -0.124777, dt = 0.676753 at 25 m/s.
        let ac = Aircraft::load("aerosonde").unwrap();
        let t = trim_level(&ac, 25.0).unwrap();
        let rel = |a: f64, b: f64| ((a - b) / b).abs();
        assert!(rel(t.alpha_rad, 0.05001) < 0.02, "alpha {}", t.alpha_rad);
        assert!(
            rel(t.controls.elevator_rad, -0.124777) < 0.02,
            "de {}",
            t.controls.elevator_rad
        );
        assert!(
            rel(t.controls.throttle, 0.676753) < 0.02,
            "dt {}",
            t.controls.throttle
        );
    }

    #[test]
    fn every_builtin_trims_at_cruise() {
        for (name, va) in [("aerosonde", 25.0), ("aerosonde_2012", 25.0), ("x8", 18.0)] {
            let ac = Aircraft::load(name).unwrap();
            let t = trim_level(&ac, va).unwrap_or_else(|e| panic!("{e}"));
            assert!(t.alpha_rad.abs() < 0.15, "{name} alpha {}", t.alpha_rad);
        }
    }

    #[test]
    fn free_fall_matches_analytic_solution() {
        let body = body();
        let v0 = Vector3::new(20.0, -3.0, 1.0);
        let q = UnitQuaternion::from_euler_angles(0.2, -0.1, 1.0);
        let mut s = RigidState {
            pos_ned_m: Vector3::new(5.0, 6.0, -100.0),
            vel_body_mps: q.inverse() * v0,
            q_ned_from_body: q,
            omega_body_radps: Vector3::new(0.3, -0.2, 0.1),
        };
        let p0 = s.pos_ned_m;
        let v0_ned = s.vel_ned_mps();
        let dt = 0.01;
        let n = 500;
        for _ in 0..n {
            s = rk4_step(&body, &s, dt, |_| (Vector3::zeros(), Vector3::zeros()));
        }
        let t = dt * n as f64;
        let g = Vector3::new(0.0, 0.0, body.gravity_mps2);
        let p_expected = p0 + v0_ned * t + g * (0.5 * t * t);
        let v_expected = v0_ned + g * t;
        assert!(
            (s.pos_ned_m - p_expected).norm() < 1e-6,
            "{}",
            (s.pos_ned_m - p_expected).norm()
        );
        assert!((s.vel_ned_mps() - v_expected).norm() < 1e-7);
    }

    #[test]
    fn energy_conserved_without_aero_and_thrust() {
        let ac = Aircraft::load("aerosonde").unwrap();
        let body = body();
        let j = Matrix3::new(
            ac.mass.jx_kgm2,
            0.0,
            -ac.mass.jxz_kgm2,
            0.0,
            ac.mass.jy_kgm2,
            0.0,
            -ac.mass.jxz_kgm2,
            0.0,
            ac.mass.jz_kgm2,
        );
        let energy = |s: &RigidState| {
            0.5 * body.mass_kg * s.vel_body_mps.norm_squared()
                + 0.5 * s.omega_body_radps.dot(&(j * s.omega_body_radps))
                + body.mass_kg * body.gravity_mps2 * (-s.pos_ned_m.z)
        };
        let ang_mom_ned = |s: &RigidState| s.q_ned_from_body * (j * s.omega_body_radps);
        let mut s = RigidState {
            pos_ned_m: Vector3::new(0.0, 0.0, -50.0),
            vel_body_mps: Vector3::new(25.0, 1.0, -2.0),
            q_ned_from_body: UnitQuaternion::from_euler_angles(0.3, 0.1, -0.5),
            omega_body_radps: Vector3::new(1.5, -0.7, 0.9),
        };
        let e0 = energy(&s);
        let h0 = ang_mom_ned(&s);
        for _ in 0..2000 {
            s = rk4_step(&body, &s, 0.005, |_| (Vector3::zeros(), Vector3::zeros()));
        }
        let e1 = energy(&s);
        assert!(((e1 - e0) / e0).abs() < 1e-8, "energy {e0} -> {e1}");
        // torque-free: angular momentum fixed in the inertial frame
        assert!((ang_mom_ned(&s) - h0).norm() / h0.norm() < 1e-8);
    }
}
