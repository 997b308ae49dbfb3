//! Onsets: a found effect that starts during the flight (a change point in the residuals).
//!
//! Around the selected model (its constant values and winds), the weighted residuals are
//! linear in the effect's amplitude `a` (0: nominal, 1: the constant fit's value) and in
//! each segment's wind: `r + a m J + W dw`, with `J` and `W` by finite differences and `m`
//! the step mask (0 before the onset, 1 from it). Profiling out each segment's wind (with
//! the fit's wind priors) leaves a cost quadratic in `a` for every onset, and the cost of
//! every onset at an epoch boundary is computed in one backward pass (suffix sums). The
//! constant effect is the onset at the first epoch, so the step's cost is never above it.
//! Onsets are looked for after the first segment and before the last.
//! The step is kept when it lowers the BIC (sample count deflated for the residuals'
//! autocorrelation, as in the selection) by more than [`MIN_BIC_DROP`] for its one more
//! parameter, the onset.

use super::*;

/// An effect that starts during the flight: its value in the problem's base before
/// `t_s`, the model's from then on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Onset {
    /// Catalog ID.
    pub(super) id: &'static str,
    /// Onset, s (the start of the first epoch with the effect).
    pub(super) t_s: f64,
}

/// What the scan of one effect's onset found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OnsetScan {
    /// The best onset, s.
    pub(super) t_s: f64,
    /// The onsets whose cost is within a likelihood ratio of 4 of the best (about 2 sigma).
    pub(super) range_s: (f64, f64),
    /// The BIC of the step against the constant effect (negative: the step is better).
    pub(super) delta_bic: f64,
    /// The step's amplitude in units of the constant fit's offset from nominal.
    pub(super) amplitude: f64,
    /// The step's profiled cost (weighted sum of squares on all the epochs): the costs of
    /// scans from the same model without the effect compare.
    pub(super) cost: f64,
    /// The constant effect's profiled cost.
    pub(super) constant_cost: f64,
    /// The effective sample count of the residuals with the constant effect.
    pub(super) n_eff: f64,
}

impl OnsetScan {
    /// The step is better than the constant effect by the BIC.
    pub(super) fn starts(&self) -> bool {
        self.delta_bic < -MIN_BIC_DROP
    }

    /// The cost of the better of the step and the constant effect, and whether it is the
    /// step.
    pub(super) fn best_cost(&self) -> (f64, bool) {
        if self.starts() {
            (self.cost, true)
        } else {
            (self.constant_cost, false)
        }
    }
}

/// One epoch's (or a segment's) linear terms: the residual's square `rr`, its products
/// with the effect's column `rj` and `jj`, and with the wind columns (also the products of
/// two signatures, `r` and `j`, in `confound`).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Terms {
    rr: f64,
    rj: f64,
    jj: f64,
    wr: Vector3<f64>,
    wj: Vector3<f64>,
    pub(super) ww: nalgebra::Matrix3<f64>,
}

impl std::ops::AddAssign for Terms {
    fn add_assign(&mut self, o: Self) {
        self.rr += o.rr;
        self.rj += o.rj;
        self.jj += o.jj;
        self.wr += o.wr;
        self.wj += o.wj;
        self.ww += o.ww;
    }
}

/// The linear terms of every epoch of `epochs` (in time order) for the effect that makes
/// `with` from `without`, at the winds `winds`, and the residuals with the effect.
fn epoch_terms(
    q: &Problem,
    epochs: &[usize],
    without: &Effects,
    with: &Effects,
    winds: &[Vector3<f64>],
) -> (Vec<Terms>, Vec<f64>) {
    let (r0, angles) = q.residuals_from(epochs, without, winds, None);
    let r1 = q.residuals(epochs, with, winds);
    let w = q.wind_columns(epochs, without, winds, (&r0, &angles));
    let terms = (0..epochs.len())
        .map(|row| {
            let mut t = Terms::default();
            for i in row * NCH..(row + 1) * NCH {
                t.add(r0[i], r1[i] - r0[i], &w[i]);
            }
            t
        })
        .collect();
    (terms, r1)
}

impl Terms {
    /// Adds one channel's residual `r`, effect column `j` and wind columns `w` (skipped
    /// where any is not available).
    pub(super) fn add(&mut self, r: f64, j: f64, w: &Vector3<f64>) {
        if !(r.is_finite() && j.is_finite() && w.iter().all(|x| x.is_finite())) {
            return;
        }
        self.rr += r * r;
        self.rj += r * j;
        self.jj += j * j;
        self.wr += w * r;
        self.wj += w * j;
        self.ww += w * w.transpose();
    }
}

/// A segment's wind profiled out: its contributions to the cost's constant, linear and
/// quadratic terms in the amplitude, given the masked sums `m` and the segment's full
/// sums `full` (the wind terms that do not depend on the mask).
pub(super) fn profiled(full: &Terms, m: &Terms, a_inv: &nalgebra::Matrix3<f64>) -> (f64, f64, f64) {
    let s0 = full.rr - full.wr.dot(&(a_inv * full.wr));
    let n = m.rj - full.wr.dot(&(a_inv * m.wj));
    let d = m.jj - m.wj.dot(&(a_inv * m.wj));
    (s0, n, d)
}

/// Scans the onset of the effect that makes `with` from `without` (the rest of the model
/// the same) over the epochs `epochs` (all of the flight's, in time order) at the winds
/// `winds` (one per segment). `None`: the costs cannot be computed.
pub(super) fn scan_onset(
    q: &Problem,
    epochs: &[usize],
    without: &Effects,
    with: &Effects,
    winds: &[Vector3<f64>],
) -> Option<OnsetScan> {
    let data = q.data;
    let (terms, r1) = epoch_terms(q, epochs, without, with, winds);
    let segs: Vec<usize> = epochs.iter().map(|&k| data.epochs[k].seg).collect();
    let (cost, amp) = step_costs(&terms, &segs, winds)?;
    let t_of = |row: usize| data.epochs[epochs[row]].t0;
    let constant = cost[0];
    // a whole segment on each side: within the first, a start-up transient (a take-off on
    // `wenz2016`) made a constant accelerometer bias start at 6.2 s
    let (first, last) = (segs[0], segs[segs.len() - 1]);
    let best = (0..epochs.len())
        .filter(|&row| segs[row] != first && segs[row] != last)
        .min_by(|&a, &b| cost[a].total_cmp(&cost[b]))?;
    let n_eff = effective_n(&r1);
    let delta_bic = n_eff * (cost[best] / constant.max(1e-300)).ln() + n_eff.ln();
    if !(cost[best].is_finite() && constant.is_finite()) {
        return None;
    }
    let near: Vec<f64> = (0..epochs.len())
        .filter(|&row| n_eff * (cost[row] / cost[best]).ln() <= 4.0)
        .map(t_of)
        .collect();
    Some(OnsetScan {
        t_s: t_of(best),
        range_s: (
            near.iter().copied().fold(f64::INFINITY, f64::min),
            near.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ),
        delta_bic,
        amplitude: amp[best],
        cost: cost[best],
        constant_cost: constant,
        n_eff,
    })
}

/// The profiled cost of a step at each epoch (the effect from that epoch on) and its
/// amplitude, from the epochs' linear terms (in time order; `segs`: their segments, in
/// runs) and the winds they were taken at (the priors' centre). `None`: a segment's wind
/// cannot be profiled.
fn step_costs(
    terms: &[Terms],
    segs: &[usize],
    winds: &[Vector3<f64>],
) -> Option<(Vec<f64>, Vec<f64>)> {
    // per segment: the full sums with the wind priors as pseudo-observations
    let nseg = winds.len();
    let mut full = vec![Terms::default(); nseg];
    for (&s, t) in segs.iter().zip(terms) {
        full[s] += *t;
    }
    let mut a_inv = vec![nalgebra::Matrix3::zeros(); nseg];
    for (s, f) in full.iter_mut().enumerate() {
        let lambda = wind_prior_precision();
        f.rr += winds[s].component_mul(&lambda).dot(&winds[s]);
        f.wr += winds[s].component_mul(&lambda);
        f.ww += nalgebra::Matrix3::from_diagonal(&lambda);
        a_inv[s] = f.ww.try_inverse()?;
    }
    let s0: f64 = (0..nseg)
        .map(|s| profiled(&full[s], &full[s], &a_inv[s]).0)
        .sum();
    // backward: the later segments' totals and the current segment's suffix
    let (mut later_n, mut later_d) = (0.0, 0.0);
    let mut suffix = Terms::default();
    let mut seg = None;
    let mut cost = vec![f64::INFINITY; terms.len()];
    let mut amp = vec![0.0; terms.len()];
    for (row, (&s, t)) in segs.iter().zip(terms).enumerate().rev() {
        if seg != Some(s) {
            if let Some(prev) = seg {
                let (_, n, d) = profiled(&full[prev], &suffix, &a_inv[prev]);
                later_n += n;
                later_d += d;
            }
            suffix = Terms::default();
            seg = Some(s);
        }
        suffix += *t;
        let (_, n, d) = profiled(&full[s], &suffix, &a_inv[s]);
        let (n, d) = (later_n + n, later_d + d);
        if d > 0.0 {
            cost[row] = s0 - n * n / d;
            amp[row] = -n / d;
        }
    }
    Some((cost, amp))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The suffix-sum scan gives, at every onset, the cost and amplitude of the full
    /// least-squares problem (the amplitude and every segment's wind, with the priors)
    /// solved directly.
    #[test]
    fn the_scan_equals_the_least_squares_solution_at_every_onset() {
        let mut seed = 12345u64;
        let mut rnd = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let (nseg, per, nch) = (3, 12, 4);
        let winds: Vec<Vector3<f64>> = (0..nseg)
            .map(|_| Vector3::new(10.0 * rnd(), 10.0 * rnd(), rnd()))
            .collect();
        // epoch, channel: residual, effect column, wind columns (one channel missing)
        type Obs = (f64, f64, Vector3<f64>);
        let obs: Vec<Vec<Obs>> = (0..nseg * per)
            .map(|k| {
                (0..nch)
                    .map(|c| {
                        let w = Vector3::new(rnd(), rnd(), rnd());
                        let r = if (k + c) % 7 == 0 {
                            f64::NAN
                        } else {
                            rnd() + 0.3 * (k / per) as f64
                        };
                        (r, rnd(), w)
                    })
                    .collect()
            })
            .collect();
        let segs: Vec<usize> = (0..nseg * per).map(|k| k / per).collect();
        let terms: Vec<Terms> = obs
            .iter()
            .map(|o| {
                let mut t = Terms::default();
                for (r, j, w) in o {
                    t.add(*r, *j, w);
                }
                t
            })
            .collect();
        let (cost, amp) = step_costs(&terms, &segs, &winds).expect("profiled");
        let lambda = wind_prior_precision();
        for onset in 0..nseg * per {
            // unknowns: the amplitude, then 3 wind increments per segment
            let nx = 1 + 3 * nseg;
            let mut rows: Vec<(Vec<f64>, f64)> = Vec::new();
            for (k, o) in obs.iter().enumerate() {
                for (r, j, w) in o.iter().filter(|x| x.0.is_finite()) {
                    let mut a = vec![0.0; nx];
                    a[0] = if k >= onset { *j } else { 0.0 };
                    for axis in 0..3 {
                        a[1 + 3 * segs[k] + axis] = w[axis];
                    }
                    rows.push((a, *r));
                }
            }
            for (s, w) in winds.iter().enumerate() {
                for axis in 0..3 {
                    let mut a = vec![0.0; nx];
                    a[1 + 3 * s + axis] = lambda[axis].sqrt();
                    rows.push((a, lambda[axis].sqrt() * w[axis]));
                }
            }
            let m = DMatrix::from_fn(rows.len(), nx, |i, c| rows[i].0[c]);
            let b = DVector::from_iterator(rows.len(), rows.iter().map(|r| r.1));
            let x = (m.transpose() * &m)
                .cholesky()
                .expect("full rank")
                .solve(&(-(m.transpose() * &b)));
            let direct = (&m * &x + &b).norm_squared();
            assert!(
                (cost[onset] - direct).abs() < 1e-9 * direct,
                "{onset}: {} {direct}",
                cost[onset]
            );
            assert!(
                (amp[onset] - x[0]).abs() < 1e-9,
                "{onset}: {} {}",
                amp[onset],
                x[0]
            );
        }
    }
}
