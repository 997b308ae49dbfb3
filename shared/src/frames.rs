//! Frames and the wind triangle.
//!
//! World frame NED, body frame FRD, Euler angles the aerospace 3-2-1 sequence (yaw, pitch,
//! roll). `r_ned_from_body(roll, pitch, yaw)` maps body vectors into NED; its transpose maps
//! NED into body.

use nalgebra::{Matrix3, Vector3};

/// Rotation matrix from body FRD to NED for 3-2-1 Euler angles, rad.
pub fn r_ned_from_body(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Matrix3<f64> {
    let (sp, cp) = roll_rad.sin_cos();
    let (st, ct) = pitch_rad.sin_cos();
    let (ss, cs) = yaw_rad.sin_cos();
    Matrix3::new(
        ct * cs,
        sp * st * cs - cp * ss,
        cp * st * cs + sp * ss,
        ct * ss,
        sp * st * ss + cp * cs,
        cp * st * ss - sp * cs,
        -st,
        sp * ct,
        cp * ct,
    )
}

/// Air-relative quantities from a body-frame relative velocity `v_r^b = R^T (v - w)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AirData {
    /// Airspeed V_a = |v_r|, m/s.
    pub airspeed_mps: f64,
    /// Angle of attack atan2(w_r, u_r), rad.
    pub alpha_rad: f64,
    /// Sideslip asin(v_r / V_a), rad (0 when V_a is 0).
    pub beta_rad: f64,
}

/// Seed 000 eqs. (4)-(6).
pub fn air_data(v_rel_body_mps: &Vector3<f64>) -> AirData {
    let va = v_rel_body_mps.norm();
    let alpha = v_rel_body_mps.z.atan2(v_rel_body_mps.x);
    let beta = if va > 0.0 {
        (v_rel_body_mps.y / va).clamp(-1.0, 1.0).asin()
    } else {
        0.0
    };
    AirData {
        airspeed_mps: va,
        alpha_rad: alpha,
        beta_rad: beta,
    }
}

/// The wind triangle: relative velocity in body axes from ground velocity and wind (NED).
pub fn v_rel_body(
    r_ned_from_body: &Matrix3<f64>,
    v_ground_ned_mps: &Vector3<f64>,
    wind_ned_mps: &Vector3<f64>,
) -> Vector3<f64> {
    r_ned_from_body.transpose() * (v_ground_ned_mps - wind_ned_mps)
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let mut x =
        (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
    if x <= -std::f64::consts::PI {
        x += 2.0 * std::f64::consts::PI;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Rotation3, UnitQuaternion};

    #[test]
    fn matches_nalgebra_euler_rotation() {
        for &(r, p, y) in &[(0.1, -0.2, 2.5), (-1.0, 0.7, -3.0), (0.0, 0.0, 0.0)] {
            let ours = r_ned_from_body(r, p, y);
            let theirs = Rotation3::from_euler_angles(r, p, y);
            assert_relative_eq!(ours, *theirs.matrix(), epsilon = 1e-14);
            let (r2, p2, y2) = UnitQuaternion::from_euler_angles(r, p, y).euler_angles();
            assert_relative_eq!(r2, r, epsilon = 1e-12);
            assert_relative_eq!(p2, p, epsilon = 1e-12);
            assert_relative_eq!(y2, y, epsilon = 1e-12);
        }
    }

    #[test]
    fn nose_up_pitch_points_body_x_up() {
        // pitch up 90 deg: body x is NED "up" = -down
        let r = r_ned_from_body(0.0, std::f64::consts::FRAC_PI_2, 0.0);
        let x_ned = r * Vector3::x();
        assert_relative_eq!(x_ned, Vector3::new(0.0, 0.0, -1.0), epsilon = 1e-12);
    }

    #[test]
    fn air_data_of_known_vector() {
        let d = air_data(&Vector3::new(20.0, 1.0, 2.0));
        assert_relative_eq!(d.airspeed_mps, 405f64.sqrt(), epsilon = 1e-12);
        assert_relative_eq!(d.alpha_rad, (0.1f64).atan(), epsilon = 1e-12);
        assert_relative_eq!(d.beta_rad, (1.0 / 405f64.sqrt()).asin(), epsilon = 1e-12);
    }

    #[test]
    fn wrap() {
        assert_relative_eq!(wrap_pi(3.0 * std::f64::consts::PI), std::f64::consts::PI);
        assert_relative_eq!(wrap_pi(-0.5), -0.5);
        assert_relative_eq!(
            wrap_pi(7.0),
            7.0 - 2.0 * std::f64::consts::PI,
            epsilon = 1e-12
        );
    }
}
