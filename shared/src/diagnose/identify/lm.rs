//! The Levenberg-Marquardt fit of the coefficients and the segments' winds.

use super::*;

/// The fit of the coefficients and the segments' winds.
pub(super) struct Lm<'a> {
    pub(super) data: &'a Dataset,
    pub(super) tpl: &'a Aircraft,
    pub(super) epochs: Vec<usize>,
    pub(super) weights: [f64; NCH],
    pub(super) prior: Vec<(f64, f64)>,
    /// The integrated accelerometer of the nominal sensors: the same for every model, so
    /// computed once ([`Lm::new`]).
    prefix: std::rc::Rc<Prefix>,
}

impl<'a> Lm<'a> {
    pub(super) fn new(
        data: &'a Dataset,
        tpl: &'a Aircraft,
        epochs: Vec<usize>,
        prior: Vec<(f64, f64)>,
    ) -> Self {
        Self {
            data,
            tpl,
            epochs,
            weights: [1.0; NCH],
            prior,
            prefix: std::rc::Rc::new(data.prefix(&Effects::default())),
        }
    }

    /// The diagnosis's problem for the model `ac`, its prefix cache holding [`Lm::prefix`].
    fn problem<'b>(&'b self, ac: &'b Aircraft) -> Problem<'b> {
        let p = problem(self.data, Some(ac), self.weights);
        p.cache
            .borrow_mut()
            .push((prefix_key(&Effects::default()), self.prefix.clone()));
        p
    }

    pub(super) fn evaluate(
        &self,
        th: &[f64],
        winds: &[Vector3<f64>],
    ) -> Vec<([f64; NCH], Condition)> {
        let ac = with_params(self.tpl, th);
        self.problem(&ac)
            .evaluate(&self.epochs, &Effects::default(), winds)
    }

    pub(super) fn rms(&self, th: &[f64], winds: &[Vector3<f64>]) -> [Option<f64>; NCH] {
        let res: Vec<(usize, [f64; NCH])> = self
            .epochs
            .iter()
            .zip(self.evaluate(th, winds))
            .map(|(&k, (r, _))| (self.data.epochs[k].seg, r))
            .collect();
        smoothed_rms(&res)
    }

    /// Weighted residuals, then the priors' (coefficients, winds).
    #[cfg(test)]
    fn residuals(&self, th: &[f64], winds: &[Vector3<f64>]) -> Vec<f64> {
        self.residuals_from(th, winds, None).0
    }

    /// [`Lm::residuals`] and the model's angles, linearised about `starts` where they are
    /// given (a Jacobian's step: [`Problem::residuals_from`]).
    fn residuals_from(
        &self,
        th: &[f64],
        winds: &[Vector3<f64>],
        starts: Option<&[EpochAngles]>,
    ) -> (Vec<f64>, Vec<EpochAngles>) {
        let ac = with_params(self.tpl, th);
        let (mut r, angles) =
            self.problem(&ac)
                .residuals_from(&self.epochs, &Effects::default(), winds, starts);
        r.extend(
            th.iter()
                .zip(&self.prior)
                .map(|(t, (mu, sd))| (t - mu) / sd),
        );
        for w in winds {
            r.extend((0..3).map(|a| w[a] / ID_WIND_PRIOR_SD[a]));
        }
        (r, angles)
    }

    /// Levenberg-Marquardt from `th0`, `w0`: the coefficients, the winds and the
    /// coefficients' formal standard deviations.
    pub(super) fn fit(
        &self,
        th0: &[f64],
        w0: &[Vector3<f64>],
    ) -> (Vec<f64>, Vec<Vector3<f64>>, Vec<f64>) {
        let nw = 3 * w0.len();
        let (r_start, angles_start) = self.residuals_from(th0, w0, None);
        // a residual the model could not produce at the start is left out; one it cannot
        // produce later keeps its start value (the fit cannot win by losing data)
        // (the Jacobian's steps linearised about the iterate's angles, `starts`)
        let cost = |th: &[f64], w: &[Vector3<f64>], starts: Option<&[EpochAngles]>| {
            let (mut r, angles) = self.residuals_from(th, w, starts);
            let own = hold_to_start(&mut r, &r_start);
            let s: f64 = r.iter().map(|x| x * x).sum();
            (r, s, own, angles)
        };
        // a derivative where either side is not the model's own residual is none
        let diff = |rp: &[f64], okp: &[bool], r: &[f64], ok: &[bool], h: f64| -> Vec<f64> {
            (0..r.len())
                .map(|i| {
                    if okp[i] && ok[i] {
                        (rp[i] - r[i]) / h
                    } else {
                        0.0
                    }
                })
                .collect()
        };
        let (mut th, mut w) = (th0.to_vec(), w0.to_vec());
        // the start's cost is its residuals (those not available left out)
        let (mut r, mut angles) = (r_start.clone(), angles_start);
        let mut ok = hold_to_start(&mut r, &r_start);
        let mut sse: f64 = r.iter().map(|x| x * x).sum();
        let mut lambda = 1e-3;
        let mut jtj = DMatrix::<f64>::zeros(NP + nw, NP + nw);
        for _ in 0..40 {
            let mut cols: Vec<Vec<f64>> = Vec::with_capacity(NP + 3);
            for (i, p) in PARAMS.iter().enumerate() {
                // forward differences, backward at the upper bound
                let h = if th[i] + p.step > p.range.1 {
                    -p.step
                } else {
                    p.step
                };
                let mut t = th.clone();
                t[i] += h;
                let (rp, _, okp, _) = cost(&t, &w, Some(&angles));
                cols.push(diff(&rp, &okp, &r, &ok, h));
            }
            // every segment's wind moved at once: an epoch depends on its own segment's
            let h = 0.01;
            let wind_cols: Vec<Vec<f64>> = (0..3)
                .map(|axis| {
                    let mut wp = w.clone();
                    wp.iter_mut().for_each(|x| x[axis] += h);
                    let (rp, _, okp, _) = cost(&th, &wp, Some(&angles));
                    diff(&rp, &okp, &r, &ok, h)
                })
                .collect();
            let j = self.jacobian(&cols, &wind_cols, w.len(), r.len());
            jtj = j.transpose() * &j;
            let g = j.transpose() * DVector::from_vec(r.clone());
            let mut improved = false;
            for _attempt in 0..8 {
                let mut a = jtj.clone();
                for d in 0..NP + nw {
                    a[(d, d)] += lambda * (jtj[(d, d)] + 1e-12);
                }
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let step = chol.solve(&(-&g));
                let t2: Vec<f64> = (0..NP)
                    .map(|i| (th[i] + step[i]).clamp(PARAMS[i].range.0, PARAMS[i].range.1))
                    .collect();
                let mut w2 = w.clone();
                for (s, x) in w2.iter_mut().enumerate() {
                    for axis in 0..3 {
                        x[axis] += step[NP + 3 * s + axis];
                    }
                }
                let (r2, s2, ok2, a2) = cost(&t2, &w2, None);
                if s2 < sse {
                    improved = (sse - s2) / sse.max(1e-300) > 1e-7;
                    (th, w, r, sse, ok, angles) = (t2, w2, r2, s2, ok2, a2);
                    lambda = (lambda / 3.0).max(1e-9);
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        let n = fitted_count(&r_start);
        // the residuals' own scatter, never below the weights' (1 / robust scatter): a
        // scale under 1 would shrink the priors' part of the covariance too, and a
        // coefficient held by its prior would pass for one the flight told
        let scale = (sse / (n as f64 - (NP + nw) as f64).max(1.0)).max(1.0);
        (th, w, formal_sigmas(jtj, NP, scale))
    }

    /// The Jacobian from the coefficients' columns and the wind columns (all segments'
    /// winds moved at once: each row goes to its epoch's segment).
    fn jacobian(
        &self,
        cols: &[Vec<f64>],
        wind_cols: &[Vec<f64>],
        nseg: usize,
        n: usize,
    ) -> DMatrix<f64> {
        let mut j = DMatrix::<f64>::zeros(n, NP + 3 * nseg);
        for (c, col) in cols.iter().enumerate() {
            for (i, x) in col.iter().enumerate() {
                j[(i, c)] = *x;
            }
        }
        let n_data = self.epochs.len() * NCH;
        for (axis, col) in wind_cols.iter().enumerate() {
            for (i, x) in col.iter().enumerate().take(n_data) {
                let seg = self.data.epochs[self.epochs[i / NCH]].seg;
                j[(i, NP + 3 * seg + axis)] = *x;
            }
            // the wind priors' rows: one per segment and axis
            for s in 0..nseg {
                let i = n_data + NP + 3 * s + axis;
                j[(i, NP + 3 * s + axis)] = 1.0 / ID_WIND_PRIOR_SD[axis];
            }
        }
        j
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{Scenario, SimOptions, Simulation};

    #[test]
    fn the_jacobians_wind_columns_are_each_segments_own_derivatives() {
        // 100 s of the X8's sysid card: three 30 s segments (the last one longer)
        let sc = Scenario::load("sysid").unwrap_or_else(|e| panic!("{e}"));
        let options = SimOptions {
            seed: Some(3),
            duration_s: Some(100.0),
            ..Default::default()
        };
        let rows: Vec<Row> = Simulation::new(&sc, &options)
            .unwrap_or_else(|e| panic!("{e}"))
            .collect();
        let x8 = Aircraft::load("x8").unwrap_or_else(|e| panic!("{e}"));
        let af = Airframe::from_metadata(&Metadata::default(), Some(&x8))
            .unwrap_or_else(|e| panic!("{e}"));
        let tpl = template(&af, "t").unwrap_or_else(|e| panic!("{e}"));
        let data = Dataset::new(&rows, Some(&tpl), 30.0).unwrap_or_else(|e| panic!("{e}"));
        let lm = Lm::new(
            &data,
            &tpl,
            (0..data.epochs.len()).step_by(2).collect(),
            vec![(0.0, 1.0); NP],
        );
        let th = [
            0.09, 4.0, 3.9, 0.28, 0.02, 0.08, 1.05, 0.0, -0.22, 0.04, 0.0, 30.0, 0.0, -0.5,
        ];
        let winds: Vec<Vector3<f64>> = (0..data.segments)
            .map(|s| Vector3::new(3.0 + s as f64, -1.0, 0.1))
            .collect();
        let r = lm.residuals(&th, &winds);
        let h = 0.01;
        let fd = |w: &[Vector3<f64>]| -> Vec<f64> {
            let rp = lm.residuals(&th, w);
            rp.iter().zip(&r).map(|(a, b)| (a - b) / h).collect()
        };
        // the fit's way: every segment's wind moved at once, each row to its segment
        let wind_cols: Vec<Vec<f64>> = (0..3)
            .map(|axis| {
                let mut w = winds.clone();
                w.iter_mut().for_each(|x| x[axis] += h);
                fd(&w)
            })
            .collect();
        let j = lm.jacobian(
            &vec![vec![0.0; r.len()]; NP],
            &wind_cols,
            winds.len(),
            r.len(),
        );
        let mut compared = 0;
        for s in 0..winds.len() {
            for axis in 0..3 {
                let mut w = winds.clone();
                w[s][axis] += h;
                for (i, d) in fd(&w).iter().enumerate().filter(|(_, d)| d.is_finite()) {
                    let jc = j[(i, NP + 3 * s + axis)];
                    assert!(
                        (jc - d).abs() <= 1e-6 * (1.0 + d.abs()),
                        "row {i} seg {s} axis {axis}: {jc} vs {d}"
                    );
                    compared += 1;
                }
            }
        }
        assert!(compared > 1000, "{compared}");
    }
}
