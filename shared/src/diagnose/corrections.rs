//! Corrections: undoing found sensor effects in a flight log.

use super::*;

/// The measured rows with the sensor effects of `e` taken out: what the sensors would have
/// read had they matched the nominal sensor model (accelerometer and gyro biases and the
/// attitude biases subtracted, the pitot reading inverted through its scale and offset,
/// each GNSS velocity moved to the row `gnss_latency_s` earlier: offline use only). The
/// estimators run on these rows with the corrected aircraft file to show what a diagnosis
/// is worth to them.
pub fn correct_rows(rows: &[Row], e: &Effects, rho_kgm3: f64) -> Vec<Row> {
    let mut out: Vec<Row> = rows.to_vec();
    for r in &mut out {
        for (a, b) in r.acc_body_mps2.iter_mut().zip(e.accel_bias_mps2) {
            *a -= b;
        }
        r.gyro_body_radps[2] -= e.gyro_bias_z_radps;
        r.euler_rad[0] -= e.roll_bias_rad;
        r.euler_rad[1] -= e.pitch_bias_rad;
        if let Some(p) = r.pitot_mps.as_mut() {
            let rho = r.rho_kgm3.unwrap_or(rho_kgm3);
            *p = pitot_airspeed(*p, rho, e.pitot_scale, e.pitot_bias_pa);
        }
    }
    if e.gnss_latency_s > 0.0 {
        let samples: Vec<(f64, [f64; 3])> = out
            .iter_mut()
            .filter_map(|r| r.gnss_vel_ned_mps.take().map(|v| (r.t_s, v)))
            .collect();
        for (t, v) in samples {
            let target = t - e.gnss_latency_s;
            let i = out.partition_point(|r| r.t_s < target);
            // the nearer of the rows around the target time; samples from before the log
            // starts are dropped
            let k = match (i.checked_sub(1), out.get(i)) {
                (Some(j), Some(r)) if target - out[j].t_s < r.t_s - target => j,
                (_, Some(_)) => i,
                (Some(j), None) => j,
                (None, None) => continue,
            };
            if out[k].t_s - target > 0.5 * e.gnss_latency_s.max(0.02) && k == 0 {
                continue;
            }
            out[k].gnss_vel_ned_mps = Some(v);
        }
    }
    out
}

#[cfg(test)]
mod correct_tests {
    use super::*;
    use crate::sim::{Scenario, SimOptions, Simulation};

    /// Rows of a flight with sensor effects, corrected with the same effects, equal the
    /// clean flight's rows (same seed: same noise), to the pitot's rounding.
    #[test]
    fn correcting_rows_undoes_the_sensor_effects() {
        let sc = Scenario::load("calm").expect("calm");
        let fly = |effects: Vec<crate::sim::effects::EffectSetting>| -> Vec<Row> {
            let o = SimOptions {
                seed: Some(3),
                duration_s: Some(20.0),
                effects,
                ..Default::default()
            };
            Simulation::new(&sc, &o).expect("sim").collect()
        };
        let set = |id: &str, value: f64| crate::sim::effects::EffectSetting {
            id: id.into(),
            value,
            from_t_s: 0.0,
        };
        let clean = fly(vec![]);
        let ids = [
            ("accel_bias_z", 0.4),
            ("pitch_bias_rad", 0.03),
            ("pitot_scale", 0.9),
            ("gnss_latency_s", 0.2),
        ];
        let hidden = fly(ids.iter().map(|(i, v)| set(i, *v)).collect());
        let mut e = Effects::default();
        for (id, v) in ids {
            e.compose(id, v).expect("valid");
        }
        let fixed = correct_rows(&hidden, &e, 1.225);
        let mut gnss = 0;
        for (a, b) in clean.iter().zip(&fixed).filter(|(a, _)| a.t_s < 19.7) {
            assert!((a.acc_body_mps2[2] - b.acc_body_mps2[2]).abs() < 1e-9);
            assert!((a.euler_rad[1] - b.euler_rad[1]).abs() < 1e-9);
            if let (Some(p), Some(q)) = (a.pitot_mps, b.pitot_mps) {
                assert!((p - q).abs() < 1e-6, "{p} {q}");
            }
        }
        // a corrected GNSS sample sits at the time it describes: its error against the truth
        // there is the clean flight's GNSS error 0.2 s later (the same noise draw)
        for (k, b) in fixed.iter().enumerate() {
            let Some(w) = b.gnss_vel_ned_mps else {
                continue;
            };
            let Some(c) = clean.get(k + 20) else {
                continue;
            };
            let (cv, ct) = (
                c.gnss_vel_ned_mps.expect("clean sample"),
                c.truth.vel_ned_mps.expect("truth"),
            );
            let bt = b.truth.vel_ned_mps.expect("truth");
            for i in 0..3 {
                assert!(((w[i] - bt[i]) - (cv[i] - ct[i])).abs() < 1e-9, "row {k}");
            }
            gnss += 1;
        }
        assert!(gnss > 50, "{gnss}");
    }
}
