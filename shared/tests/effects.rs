//! Every catalog effect changes exactly the channel it names.
//!
//! Sensor effects: a flight with the effect and one without, same seed, differ in the named
//! log columns and nowhere else (truth included). Model effects: at the same state and
//! controls, the forces differ only in the named force (lift, drag, side force, thrust) or,
//! for mass, only in the equations of motion; and in a flight they change the truth.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use airdata::aircraft::Aircraft;
use airdata::flightlog::{Row, COLUMN_NAMES};
use airdata::sim::aero::{forces_moments, AeroOutput, Controls};
use airdata::sim::dynamics::BodyParams;
use airdata::sim::effects::{channel_of, EffectChannel, EffectSetting, Effects, EFFECT_IDS};
use airdata::sim::{Scenario, SimOptions, Simulation};
use nalgebra::Vector3;

fn fly(effects: &[&str]) -> Vec<Row> {
    let scenario = Scenario::load("borup2016").unwrap();
    let options = SimOptions {
        duration_s: Some(20.0),
        seed: Some(11),
        effects: effects
            .iter()
            .map(|e| EffectSetting::parse(e).unwrap())
            .collect(),
        ..Default::default()
    };
    Simulation::new(&scenario, &options).unwrap().collect()
}

/// Names of the columns that differ anywhere between two flights.
fn differing_columns(a: &[Row], b: &[Row]) -> Vec<&'static str> {
    assert_eq!(a.len(), b.len());
    let mut out = Vec::new();
    for (k, name) in COLUMN_NAMES.iter().enumerate() {
        let differs = a.iter().zip(b).any(|(x, y)| {
            let (cx, cy) = (x.to_cells()[k], y.to_cells()[k]);
            cx != cy
        });
        if differs {
            out.push(*name);
        }
    }
    out
}

fn sensor_value(id: &str) -> Option<(&'static str, Vec<&'static str>)> {
    Some(match id {
        "pitot_scale" => ("pitot_scale=0.9", vec!["pitot_mps"]),
        "pitot_bias_pa" => ("pitot_bias_pa=20", vec!["pitot_mps"]),
        "gnss_latency_s" => (
            "gnss_latency_s=0.2",
            vec!["gnss_vn_mps", "gnss_ve_mps", "gnss_vd_mps"],
        ),
        "accel_bias_x" => ("accel_bias_x=0.3", vec!["acc_x_mps2"]),
        "accel_bias_y" => ("accel_bias_y=0.3", vec!["acc_y_mps2"]),
        "accel_bias_z" => ("accel_bias_z=0.3", vec!["acc_z_mps2"]),
        "pitch_bias_rad" => ("pitch_bias_rad=0.02", vec!["pitch_rad"]),
        "roll_bias_rad" => ("roll_bias_rad=0.02", vec!["roll_rad"]),
        "gyro_bias_z" => ("gyro_bias_z=0.01", vec!["gyro_z_radps"]),
        // failures from an onset: the reading and the pitot's true state
        "pitot_stuck" => ("pitot_stuck=1@10", vec!["pitot_mps", "true_pitot_state"]),
        "pitot_blockage" => ("pitot_blockage=1@10", vec!["pitot_mps", "true_pitot_state"]),
        "pitot_icing_per_min" => (
            "pitot_icing_per_min=0.5@10",
            vec!["pitot_mps", "true_pitot_state"],
        ),
        "pitot_water" => ("pitot_water=2@10", vec!["pitot_mps", "true_pitot_state"]),
        "pitot_disconnect" => (
            "pitot_disconnect=1@10",
            vec!["pitot_mps", "true_pitot_state"],
        ),
        _ => return None,
    })
}

#[test]
fn sensor_effects_change_only_their_columns() {
    let nominal = fly(&[]);
    let mut tested = 0;
    for id in EFFECT_IDS {
        let Some((setting, expected)) = sensor_value(id) else {
            continue;
        };
        let with = fly(&[setting]);
        let diff = differing_columns(&nominal, &with);
        assert_eq!(diff, expected, "{setting}");
        tested += 1;
    }
    assert_eq!(tested, 14);
}

#[test]
fn a_pitot_failure_starts_at_its_onset_with_its_true_state() {
    use airdata::sim::pitot_failure::PitotState;
    let nominal = fly(&[]);
    let stuck = fly(&["pitot_stuck=1@10"]);
    let before = |r: &Row| r.t_s < 10.0 - 1e-9;
    for (a, b) in nominal.iter().zip(&stuck) {
        let want = if before(a) {
            0
        } else {
            PitotState::Stuck.code()
        };
        assert_eq!(b.truth.pitot_state, Some(want), "t = {}", a.t_s);
        assert_eq!(a.truth.pitot_state, Some(0));
        if before(a) {
            assert_eq!(a.pitot_mps, b.pitot_mps);
        }
    }
    let held: Vec<f64> = stuck
        .iter()
        .filter(|r| !before(r))
        .filter_map(|r| r.pitot_mps)
        .collect();
    assert!(held.len() > 400 && held.iter().all(|p| *p == held[0]));
    let last_before = stuck
        .iter()
        .rev()
        .filter(|r| before(r))
        .find_map(|r| r.pitot_mps);
    assert_eq!(Some(held[0]), last_before);
}

fn forces_at(ac: &Aircraft, eff: &Effects, alpha: f64, beta: f64) -> AeroOutput {
    let va = 25.0;
    let v = Vector3::new(
        va * alpha.cos() * beta.cos(),
        va * beta.sin(),
        va * alpha.sin() * beta.cos(),
    );
    let omega = Vector3::new(0.1, 0.2, -0.05);
    let ctrl = Controls {
        aileron_rad: 0.02,
        elevator_rad: -0.1,
        rudder_rad: 0.01,
        throttle: 0.7,
    };
    forces_moments(ac, eff, ac.environment.rho_kgm3, &v, &omega, &ctrl)
}

#[test]
fn model_effects_change_only_their_force() {
    let ac = Aircraft::load("aerosonde").unwrap();
    for id in EFFECT_IDS {
        let Some(channel) = channel_of(id) else {
            panic!("{id} has no channel");
        };
        if sensor_value(id).is_some() {
            continue;
        }
        let value = match id {
            "stall_alpha0_rad" => 0.25,
            "cl_delta_e" | "cl_q" | "cy_beta" => 0.5,
            _ => 1.2,
        };
        let mut eff = Effects::default();
        eff.set(id, value).unwrap();
        // near the nominal stall for the blending effect, ordinary flight otherwise
        let alpha = if id == "stall_alpha0_rad" { 0.28 } else { 0.06 };
        let (a, b) = (
            forces_at(&ac, &Effects::default(), alpha, 0.05),
            forces_at(&ac, &eff, alpha, 0.05),
        );
        let changed = |x: f64, y: f64| (x - y).abs() > 1e-9 * (1.0 + x.abs());
        let (lift, drag, side, thrust) = (
            changed(a.lift_n, b.lift_n),
            changed(a.drag_n, b.drag_n),
            changed(a.side_n, b.side_n),
            changed(a.thrust_n, b.thrust_n),
        );
        let expected = match channel {
            EffectChannel::Lift => (true, false, false, false),
            EffectChannel::Drag => (false, true, false, false),
            EffectChannel::SideForce => (false, false, true, false),
            EffectChannel::LiftDrag => (true, true, false, false),
            EffectChannel::Thrust => (false, false, false, true),
            EffectChannel::Mass => (false, false, false, false),
            other => panic!("{id}: unexpected channel {other:?}"),
        };
        assert_eq!((lift, drag, side, thrust), expected, "{id}");
        // moments come from separate coefficients and the propeller torque: unchanged
        assert_eq!(a.moment_body_nm, b.moment_body_nm, "{id} changed a moment");
        if channel == EffectChannel::Mass {
            let m0 = BodyParams::new(&ac, 1.0).mass_kg;
            let m1 = BodyParams::new(&ac, eff.mass_scale).mass_kg;
            assert!((m1 / m0 - value).abs() < 1e-12);
        }
    }
}

#[test]
fn model_effects_change_the_flight() {
    let nominal = fly(&[]);
    for e in [
        "drag_scale=1.3",
        "thrust_scale=0.909",
        "mass_scale=1.2",
        "lift_scale=0.9",
        "cl_q=3",
        "cl_delta_e=0.2",
        "cy_beta=-0.3",
    ] {
        let with = fly(&[e]);
        let diff = differing_columns(&nominal, &with);
        assert!(
            diff.contains(&"true_alpha_rad") && diff.contains(&"throttle"),
            "{e}: {diff:?}"
        );
    }
}
