//! Confounding: how alike two effects' signatures are on a flight.
//!
//! An effect's signature is the change of the weighted residuals it makes (at its fitted
//! value, from the model without it). The segments' winds absorb part of any signature, so
//! the signatures are compared after the winds are profiled out (each segment's wind
//! columns projected away, with the fit's wind priors), as the fit sees them. Their
//! correlation near 1 in magnitude means the flight can hardly tell the two effects apart:
//! which one the data prefer then rests on the small part that differs, which any model
//! error can dominate (a pitot scale and a pitot bias at nearly one airspeed).

use super::*;
use nalgebra::Matrix3;

/// Signatures at least this correlated (in magnitude) make a rival.
pub const RIVAL_CORRELATION: f64 = 0.9;

/// ... when the named effect's BIC leads the rival's by less than this. A lead of 35.6 was
/// seen for the wrong effect (a pitot bias named for a pitot scale of 0.92, test bed
/// `rascal_pitot_low8`, no aircraft file), so a smaller lead does not tell two such
/// effects apart; on `excitation` (airspeed steps) the leads over correlated candidates
/// are 237 to 10 000. Set from the test bed's four pitot flights: not held out.
pub const RIVAL_BIC_LEAD: f64 = 50.0;

/// Per segment: the products of two signatures `a` and `b` and of the wind columns.
#[derive(Debug, Clone, Copy, Default)]
struct Products {
    ab: f64,
    aa: f64,
    bb: f64,
    wa: Vector3<f64>,
    wb: Vector3<f64>,
    ww: Matrix3<f64>,
}

/// The correlation of the signatures of the effects that make `with_a` and `with_b` from
/// `without`, over the epochs `epochs`, with the segment winds `winds` profiled out.
/// `None`: a signature is zero or a wind cannot be profiled.
pub(super) fn signature_correlation(
    q: &Problem,
    epochs: &[usize],
    without: &Effects,
    with_a: &Effects,
    with_b: &Effects,
    winds: &[Vector3<f64>],
) -> Option<f64> {
    const H: f64 = 0.01;
    let r0 = q.residuals(epochs, without, winds);
    let ra = q.residuals(epochs, with_a, winds);
    let rb = q.residuals(epochs, with_b, winds);
    let rw: Vec<Vec<f64>> = (0..3)
        .map(|axis| {
            let mut w = winds.to_vec();
            for x in w.iter_mut() {
                x[axis] += H;
            }
            q.residuals(epochs, without, &w)
        })
        .collect();
    let mut seg = vec![Products::default(); winds.len()];
    for (row, &k) in epochs.iter().enumerate() {
        let p = &mut seg[q.data.epochs[k].seg];
        for c in 0..NCH {
            let i = row * NCH + c;
            let (a, b) = (ra[i] - r0[i], rb[i] - r0[i]);
            let w = Vector3::new(rw[0][i] - r0[i], rw[1][i] - r0[i], rw[2][i] - r0[i]) / H;
            if !(a.is_finite() && b.is_finite() && w.iter().all(|x| x.is_finite())) {
                continue;
            }
            p.ab += a * b;
            p.aa += a * a;
            p.bb += b * b;
            p.wa += w * a;
            p.wb += w * b;
            p.ww += w * w.transpose();
        }
    }
    profiled_correlation(&seg)
}

/// The correlation of two signatures from their per-segment products, each segment's wind
/// profiled out (with the fit's priors).
fn profiled_correlation(seg: &[Products]) -> Option<f64> {
    let lambda = Matrix3::from_diagonal(&Vector3::new(1.0 / 400.0, 1.0 / 400.0, 1.0 / 4.0));
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for p in seg {
        let a_inv = (p.ww + lambda).try_inverse()?;
        ab += p.ab - p.wa.dot(&(a_inv * p.wb));
        aa += p.aa - p.wa.dot(&(a_inv * p.wa));
        bb += p.bb - p.wb.dot(&(a_inv * p.wb));
    }
    (aa > 0.0 && bb > 0.0).then(|| ab / (aa * bb).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The profiled correlation equals the correlation of the two signatures' residuals
    /// after a direct least-squares fit of each segment's wind (with the priors as
    /// pseudo-observations) to each.
    #[test]
    fn the_profiled_correlation_is_that_of_the_wind_fitted_residuals() {
        let mut seed = 99u64;
        let mut rnd = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let (nseg, per) = (3, 15);
        let lambda: [f64; 3] = [1.0 / 400.0, 1.0 / 400.0, 1.0 / 4.0];
        let mut seg = vec![Products::default(); nseg];
        // (segment, a, b, wind columns) per observation
        let mut obs = Vec::new();
        for s in 0..nseg {
            for _ in 0..per {
                let w = Vector3::new(rnd(), rnd(), rnd());
                let a = rnd() + 0.5 * w.x;
                let b = 0.7 * a + 0.3 * rnd() - 0.4 * w.y;
                let p = &mut seg[s];
                p.ab += a * b;
                p.aa += a * a;
                p.bb += b * b;
                p.wa += w * a;
                p.wb += w * b;
                p.ww += w * w.transpose();
                obs.push((s, a, b, w));
            }
        }
        let c = profiled_correlation(&seg).expect("correlation");
        // direct: per segment, the wind that best explains each signature (ridge), and the
        // residuals' inner products, the priors' rows included
        let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
        for s in 0..nseg {
            let rows: Vec<_> = obs.iter().filter(|o| o.0 == s).collect();
            let n = rows.len() + 3;
            let m = DMatrix::from_fn(n, 3, |i, j| {
                if i < rows.len() {
                    rows[i].3[j]
                } else if i - rows.len() == j {
                    lambda[j].sqrt()
                } else {
                    0.0
                }
            });
            let va = DVector::from_fn(n, |i, _| if i < rows.len() { rows[i].1 } else { 0.0 });
            let vb = DVector::from_fn(n, |i, _| if i < rows.len() { rows[i].2 } else { 0.0 });
            let solve = |v: &DVector<f64>| {
                let x = (m.transpose() * &m)
                    .cholesky()
                    .expect("full rank")
                    .solve(&(m.transpose() * v));
                v - &m * x
            };
            let (ea, eb) = (solve(&va), solve(&vb));
            ab += ea.dot(&eb);
            aa += ea.dot(&ea);
            bb += eb.dot(&eb);
        }
        let direct = ab / (aa * bb).sqrt();
        assert!((c - direct).abs() < 1e-12, "{c} against {direct}");
        assert!(c > 0.3 && c < 1.0, "{c}");
    }
}
