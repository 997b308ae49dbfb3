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

/// Rivals are reported while the named effect's BIC leads theirs by less than this: wider
/// than [`RIVAL_BIC_LEAD`], which decides (an offset that explains a candidate away), since
/// reporting a confounded pair does not change what is named. A lead of 77 was seen for
/// the wrong one of two effects whose signatures correlate 0.99 (an x accelerometer bias
/// named for a pitch bias and the reverse: the test bed's Talon without an aircraft file,
/// session 27, where in level flight `b = -g x pitch bias`); the leads over correlated
/// candidates on `excitation` are 237 and more.
pub const RIVAL_REPORT_BIC_LEAD: f64 = 150.0;

/// The named effect's signature and the wind columns, from the model without it: computed
/// once, then compared with each candidate's signature.
pub(super) struct Signature<'a> {
    q: &'a Problem<'a>,
    epochs: &'a [usize],
    winds: &'a [Vector3<f64>],
    /// Weighted residuals without the effect.
    r0: Vec<f64>,
    /// The named effect's change of them.
    a: Vec<f64>,
    /// Their wind columns.
    w: Vec<Vector3<f64>>,
}

impl<'a> Signature<'a> {
    /// The signature of the effect that makes `with` from `without`, over the epochs
    /// `epochs` at the segment winds `winds`.
    pub(super) fn new(
        q: &'a Problem<'a>,
        epochs: &'a [usize],
        without: &Effects,
        with: &Effects,
        winds: &'a [Vector3<f64>],
    ) -> Self {
        let (r0, angles) = q.residuals_from(epochs, without, winds, None);
        let a = q
            .residuals(epochs, with, winds)
            .iter()
            .zip(&r0)
            .map(|(x, y)| x - y)
            .collect();
        let w = q.wind_columns(epochs, without, winds, (&r0, &angles));
        Self {
            q,
            epochs,
            winds,
            r0,
            a,
            w,
        }
    }

    /// The correlation of this signature with that of the effect that makes `with` from the
    /// same model without it, the segment winds profiled out. `None`: a signature is zero or
    /// a wind cannot be profiled.
    pub(super) fn correlation(&self, with: &Effects) -> Option<f64> {
        let rb = self.q.residuals(self.epochs, with, self.winds);
        let mut seg = vec![Terms::default(); self.winds.len()];
        for (row, &k) in self.epochs.iter().enumerate() {
            let t = &mut seg[self.q.data.epochs[k].seg];
            for i in row * NCH..(row + 1) * NCH {
                t.add(self.a[i], rb[i] - self.r0[i], &self.w[i]);
            }
        }
        profiled_correlation(&seg)
    }
}

/// The correlation of two signatures (`r` and `j` of the terms) from their per-segment
/// terms, each segment's wind profiled out (with the fit's priors, centred on no change).
fn profiled_correlation(seg: &[Terms]) -> Option<f64> {
    let lambda = Matrix3::from_diagonal(&wind_prior_precision());
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for t in seg {
        let a_inv = (t.ww + lambda).try_inverse()?;
        let (s_aa, s_ab, s_bb) = profiled(t, t, &a_inv);
        aa += s_aa;
        ab += s_ab;
        bb += s_bb;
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
        let lambda = wind_prior_precision();
        let mut seg = vec![Terms::default(); nseg];
        // (segment, a, b, wind columns) per observation
        let mut obs = Vec::new();
        for s in 0..nseg {
            for _ in 0..per {
                let w = Vector3::new(rnd(), rnd(), rnd());
                let a = rnd() + 0.5 * w.x;
                let b = 0.7 * a + 0.3 * rnd() - 0.4 * w.y;
                seg[s].add(a, b, &w);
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
