//! Fitting candidate effects: the weighted least-squares problem over the residual channels.

use super::*;
use rayon::prelude::*;

pub(super) fn prefix_key(e: &Effects) -> [u64; 5] {
    [
        e.roll_bias_rad.to_bits(),
        e.pitch_bias_rad.to_bits(),
        e.accel_bias_mps2[0].to_bits(),
        e.accel_bias_mps2[1].to_bits(),
        e.accel_bias_mps2[2].to_bits(),
    ]
}

/// The flight condition at an epoch, for the residual statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Condition {
    /// AoA from the wind triangle with the fitted wind, deg.
    pub alpha_deg: f64,
    /// Airspeed, m/s.
    pub airspeed_mps: f64,
    /// Bank, deg.
    pub bank_deg: f64,
    /// Pitch rate, deg/s.
    pub pitch_rate_dps: f64,
    /// Elevator, deg (NaN without controls).
    pub elevator_deg: f64,
    /// Throttle (NaN without controls).
    pub throttle: f64,
}

/// A model: the effects' values and the segment winds.
#[derive(Debug, Clone)]
pub(super) struct Fit {
    /// Fitted effect values, in the order of `ids`.
    pub(super) values: Vec<f64>,
    pub(super) sigmas: Vec<f64>,
    pub(super) winds: Vec<Vector3<f64>>,
    /// Weighted sum of squares over the fitted segments.
    pub(super) sse: f64,
    /// The same per channel (without the winds' priors).
    pub(super) sse_ch: [f64; NCH],
    pub(super) n: usize,
}

impl Fit {
    /// Weighted sum of squares on some channels.
    pub(super) fn sse_on(&self, channels: &[Residual]) -> f64 {
        channels.iter().map(|c| self.sse_ch[c.index()]).sum()
    }
}

/// The standard deviations of the weak priors on a segment's wind (north, east, down),
/// m/s: they keep the winds bounded where a segment cannot tell them apart.
pub(super) const WIND_PRIOR_SD: [f64; 3] = [20.0, 20.0, 2.0];

/// The wind priors' precision, `1 / WIND_PRIOR_SD^2` per axis.
pub(super) fn wind_prior_precision() -> Vector3<f64> {
    Vector3::from(WIND_PRIOR_SD.map(|sd| 1.0 / (sd * sd)))
}

/// The relative decrease of the cost below which a fit has converged: its effect on the
/// selection (the BIC's log ratio times about a thousand effective samples) is 1e-4.
const LM_TOL: f64 = 1e-7;

pub(super) struct Problem<'a> {
    pub(super) data: &'a Dataset,
    pub(super) ac: Option<&'a Aircraft>,
    /// The model without candidates (the aircraft file's corrections).
    pub(super) base: Effects,
    /// The last few prefixes computed, by their sensor corrections.
    pub(super) cache: std::cell::RefCell<Vec<([u64; 5], std::rc::Rc<Prefix>)>>,
    /// Channel weights, 1/sigma (0: channel unused); re-estimated from the model's
    /// residuals as effects are selected ([`robust_weights`]).
    pub(super) weights: std::cell::Cell<[f64; NCH]>,
    /// Effects that start during the flight, in time order: before its onset an effect
    /// has its value in `base`.
    pub(super) onsets: std::cell::RefCell<Vec<Onset>>,
}

/// The model's effects: the aircraft file's corrections with the candidates on top.
pub(super) fn effects_of(base: &Effects, cands: &[Candidate], values: &[f64]) -> Effects {
    let mut e = *base;
    for (c, v) in cands.iter().zip(values) {
        let v = v.clamp(c.range.0, c.range.1);
        // in range by construction, so `compose` cannot refuse
        let _ = e.compose(c.id, v);
    }
    e
}

impl Problem<'_> {
    pub(super) fn prefix(&self, e: &Effects) -> std::rc::Rc<Prefix> {
        let key = prefix_key(e);
        if let Some((_, p)) = self.cache.borrow().iter().find(|(k, _)| *k == key) {
            return p.clone();
        }
        let p = std::rc::Rc::new(self.data.prefix(e));
        let mut c = self.cache.borrow_mut();
        if c.len() >= 8 {
            c.remove(0);
        }
        c.push((key, p.clone()));
        p
    }

    /// The model `e` in time: after each onset one more of the onsets' effects has its
    /// value in `e` (before, in `base`). Returns the onset times and, for each interval
    /// between them, the effects and their prefix.
    fn schedule(&self, e: &Effects) -> (Vec<f64>, Vec<(Effects, std::rc::Rc<Prefix>)>) {
        let onsets = self.onsets.borrow();
        let times = onsets.iter().map(|o| o.t_s).collect();
        let models = (0..=onsets.len())
            .map(|j| {
                let mut q = *e;
                for o in &onsets[j..] {
                    q.copy_from(&self.base, o.id);
                }
                let p = self.prefix(&q);
                (q, p)
            })
            .collect();
        (times, models)
    }

    /// The residuals and flight conditions of the epochs (in their order), each epoch on
    /// its own and the epochs spread over the machine's cores (the result does not depend
    /// on their number).
    pub(super) fn evaluate(
        &self,
        epochs: &[usize],
        e: &Effects,
        winds: &[Vector3<f64>],
    ) -> Vec<([f64; NCH], Condition)> {
        self.evaluate_from(epochs, e, winds, None)
            .into_iter()
            .map(|(r, c, _)| (r, c))
            .collect()
    }

    /// [`Problem::evaluate`] with the model's angles, linearised about `starts` (per
    /// epoch, in the order of `epochs`: a Jacobian's step) where they are given.
    pub(super) fn evaluate_from(
        &self,
        epochs: &[usize],
        e: &Effects,
        winds: &[Vector3<f64>],
        starts: Option<&[EpochAngles]>,
    ) -> Vec<([f64; NCH], Condition, EpochAngles)> {
        let (times, models) = self.schedule(e);
        let kins: Vec<_> = models
            .iter()
            .map(|(q, p)| p.kinematics(self.data, q))
            .collect();
        let models: Vec<(&Effects, &[EpochKinematics])> = models
            .iter()
            .zip(&kins)
            .map(|((q, _), kin)| (q, kin.as_slice()))
            .collect();
        let (data, ac) = (self.data, self.ac);
        epochs
            .par_iter()
            .enumerate()
            .map(|(i, &k)| {
                let (q, kin) = models[times.partition_point(|t| *t <= data.epochs[k].t0)];
                let start = starts.and_then(|s| s.get(i));
                data.residual(&kin[k], q, ac, &winds[data.epochs[k].seg], start)
            })
            .collect()
    }

    /// RMS per channel (physical units) of the 1-s means of the residuals of the given
    /// epochs ([`smoothed_rms`]).
    pub(super) fn channel_rms(
        &self,
        e: &Effects,
        winds: &[Vector3<f64>],
        epochs: &[usize],
    ) -> [Option<f64>; NCH] {
        let res: Vec<(usize, [f64; NCH])> = epochs
            .iter()
            .zip(self.evaluate(epochs, e, winds))
            .map(|(&k, (r, _))| (self.data.epochs[k].seg, r))
            .collect();
        smoothed_rms(&res)
    }

    pub(super) fn epochs_of(&self, segs: &[bool]) -> Vec<usize> {
        (0..self.data.epochs.len())
            .filter(|&k| segs[self.data.epochs[k].seg])
            .collect()
    }

    /// Weighted residuals of the epochs with the effects and winds.
    pub(super) fn residuals(
        &self,
        epochs: &[usize],
        e: &Effects,
        winds: &[Vector3<f64>],
    ) -> Vec<f64> {
        self.residuals_from(epochs, e, winds, None).0
    }

    /// [`Problem::residuals`] and the model's angles per epoch, linearised about `starts`
    /// where they are given ([`Problem::evaluate_from`]).
    pub(super) fn residuals_from(
        &self,
        epochs: &[usize],
        e: &Effects,
        winds: &[Vector3<f64>],
        starts: Option<&[EpochAngles]>,
    ) -> (Vec<f64>, Vec<EpochAngles>) {
        let mut out = Vec::with_capacity(epochs.len() * NCH);
        // on the GNSS channels alone, the air-data ones (the model's AoA solved at every
        // instant: nearly all of the cost) are not evaluated
        let weights = self.weights.get();
        let (rows, angles): (Vec<[f64; NCH]>, Vec<EpochAngles>) =
            if weights[3..].iter().all(|w| *w == 0.0) {
                let (times, models) = self.schedule(e);
                epochs
                    .iter()
                    .map(|&k| {
                        let t = self.data.epochs[k].t0;
                        let (q, p) = &models[times.partition_point(|x| *x <= t)];
                        (
                            self.data.gnss_residual(k, q, p),
                            [Solved::NONE; AERO_SAMPLES],
                        )
                    })
                    .unzip()
            } else {
                self.evaluate_from(epochs, e, winds, starts)
                    .into_iter()
                    .map(|x| (x.0, x.2))
                    .unzip()
            };
        for r in rows {
            for c in 0..NCH {
                out.push(if weights[c] == 0.0 {
                    0.0
                } else {
                    r[c] * weights[c] // NaN where not available
                });
            }
        }
        (out, angles)
    }

    /// The derivatives of the weighted residuals `r0` (of the epochs with the effects `e`
    /// at the winds `winds`, and the model's angles there, `angles`) with respect to the
    /// wind of their epoch's segment, per epoch and channel, by forward differences (every
    /// segment's wind moved at once: an epoch depends on its own segment's alone), each
    /// step linearised about `angles`.
    pub(super) fn wind_columns(
        &self,
        epochs: &[usize],
        e: &Effects,
        winds: &[Vector3<f64>],
        (r0, angles): (&[f64], &[EpochAngles]),
    ) -> Vec<Vector3<f64>> {
        const H: f64 = 0.01;
        let rw: Vec<Vec<f64>> = (0..3)
            .map(|axis| {
                let mut w = winds.to_vec();
                for x in w.iter_mut() {
                    x[axis] += H;
                }
                self.residuals_from(epochs, e, &w, Some(angles)).0
            })
            .collect();
        (0..r0.len())
            .map(|i| Vector3::new(rw[0][i] - r0[i], rw[1][i] - r0[i], rw[2][i] - r0[i]) / H)
            .collect()
    }

    /// Levenberg-Marquardt on the effect values (`fit_ids`, starting at `start`; `fixed`
    /// effects held) and the winds of the segments in `segs`.
    pub(super) fn fit(
        &self,
        fit: &[Candidate],
        start: &[f64],
        fixed: &[(Candidate, f64)],
        segs: &[bool],
        winds0: &[Vector3<f64>],
    ) -> Fit {
        let epochs = self.epochs_of(segs);
        let seg_list: Vec<usize> = (0..segs.len()).filter(|&s| segs[s]).collect();
        let np = fit.len();
        let nw = 3 * seg_list.len();
        let all: Vec<Candidate> = fit
            .iter()
            .copied()
            .chain(fixed.iter().map(|f| f.0))
            .collect();
        let mut values: Vec<f64> = start
            .iter()
            .copied()
            .chain(fixed.iter().map(|f| f.1))
            .collect();
        let mut winds = winds0.to_vec();
        // weak priors keep the winds bounded where a segment cannot tell them apart
        let prior = |w: &[Vector3<f64>]| -> f64 {
            seg_list
                .iter()
                .map(|&s| {
                    let sd = WIND_PRIOR_SD;
                    (w[s].x / sd[0]).powi(2) + (w[s].y / sd[1]).powi(2) + (w[s].z / sd[2]).powi(2)
                })
                .sum()
        };
        // the residuals available at the start are the ones fitted: where one becomes
        // unavailable during the fit (the model cannot produce the measured force there) it
        // keeps its starting value, so that the fit cannot win by losing data
        let e_start = effects_of(&self.base, &all, &values);
        let (r_start, angles_start) = self.residuals_from(&epochs, &e_start, &winds, None);
        // (the Jacobian's steps linearised about the iterate's angles, `starts`; the
        // iterates' own costs solved in full from the wind triangle's)
        let cost = |vals: &[f64], w: &[Vector3<f64>], starts: Option<&[EpochAngles]>| {
            let e = effects_of(&self.base, &all, vals);
            let (mut r, angles) = self.residuals_from(&epochs, &e, w, starts);
            hold_to_start(&mut r, &r_start);
            let s = r.iter().map(|x| x * x).sum::<f64>() + prior(w);
            (r, s, angles)
        };
        // the start's cost is its residuals (those not available left out)
        let (mut r, mut angles) = (r_start.clone(), angles_start);
        hold_to_start(&mut r, &r_start);
        let mut sse = r.iter().map(|x| x * x).sum::<f64>() + prior(&winds);
        let mut lambda = 1e-3;
        let mut jtj = DMatrix::<f64>::zeros(np + nw, np + nw);
        for _iter in 0..30 {
            // Jacobian: effect columns over every epoch, wind columns per segment
            let n = r.len();
            let mut j = DMatrix::<f64>::zeros(n, np + nw);
            for (c, cand) in fit.iter().enumerate() {
                // central differences, one-sided at the ends of the physical range
                let hi = (values[c] + cand.step).min(cand.range.1);
                let lo = (values[c] - cand.step).max(cand.range.0);
                let mut vp = values.clone();
                let mut vm = values.clone();
                vp[c] = hi;
                vm[c] = lo;
                let (rp, _, _) = cost(&vp, &winds, Some(&angles));
                let (rm, _, _) = cost(&vm, &winds, Some(&angles));
                for i in 0..n {
                    j[(i, c)] = (rp[i] - rm[i]) / (hi - lo).max(1e-12);
                }
            }
            // (forward differences: the residuals are smooth in the wind, whose step is a
            // thousandth of its scatter)
            for axis in 0..3 {
                let h = 0.01;
                let mut wp = winds.clone();
                for &s in &seg_list {
                    wp[s][axis] += h;
                }
                let (rp, _, _) = cost(&values, &wp, Some(&angles));
                for (row, &k) in epochs.iter().enumerate() {
                    let s = self.data.epochs[k].seg;
                    let col = np + 3 * seg_list.iter().position(|&x| x == s).unwrap_or(0) + axis;
                    for ch in 0..NCH {
                        let i = row * NCH + ch;
                        j[(i, col)] = (rp[i] - r[i]) / h;
                    }
                }
            }
            let rv = DVector::from_vec(r.clone());
            jtj = j.transpose() * &j;
            let mut g = j.transpose() * rv;
            // priors' gradient and curvature
            for (q, &s) in seg_list.iter().enumerate() {
                for axis in 0..3 {
                    let sd = WIND_PRIOR_SD[axis];
                    let col = np + 3 * q + axis;
                    jtj[(col, col)] += 1.0 / (sd * sd);
                    g[col] += winds[s][axis] / (sd * sd);
                }
            }
            let mut improved = false;
            for attempt in 0..8 {
                let mut a = jtj.clone();
                for d in 0..np + nw {
                    a[(d, d)] += lambda * (jtj[(d, d)] + 1e-12);
                }
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    continue;
                };
                let step = chol.solve(&(-&g));
                // converged when the linearised model predicts less than a relative
                // [`LM_TOL`] of decrease at the step the last success allowed (no trial
                // evaluated: at a minimum, every trial fails). (`g` and `jtj` are half the
                // cost's gradient and curvature, so `predicted` is half the model's
                // decrease: the tolerance is 2e-7 of the cost in effect; and at a large
                // damping the step is short: both found by a review, the fix not in, as it
                // moved the deep-stall fit, see BENCHMARKS.md)
                let predicted = -g.dot(&step) - 0.5 * step.dot(&(&jtj * &step));
                if attempt == 0 && predicted <= LM_TOL * sse {
                    break;
                }
                let mut v2 = values.clone();
                for c in 0..np {
                    v2[c] = (v2[c] + step[c]).clamp(fit[c].range.0, fit[c].range.1);
                }
                let mut w2 = winds.clone();
                for (q, &s) in seg_list.iter().enumerate() {
                    for axis in 0..3 {
                        w2[s][axis] += step[np + 3 * q + axis];
                    }
                }
                let (r2, s2, a2) = cost(&v2, &w2, None);
                if s2 < sse {
                    let rel = (sse - s2) / sse.max(1e-300);
                    values = v2;
                    winds = w2;
                    r = r2;
                    angles = a2;
                    sse = s2;
                    lambda = (lambda / 3.0).max(1e-9);
                    improved = rel > LM_TOL;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        let n = fitted_count(&r_start);
        let dof = (n as f64 - (np + nw) as f64).max(1.0);
        let sigmas = formal_sigmas(jtj, np, sse / dof);
        let mut sse_ch = [0.0; NCH];
        for (i, x) in r.iter().enumerate() {
            sse_ch[i % NCH] += x * x;
        }
        Fit {
            values: values[..np].to_vec(),
            sigmas,
            winds,
            sse,
            sse_ch,
            n,
        }
    }
}

/// The fit's rule for residuals the model cannot produce (not finite): one not available at
/// the start (`r_start`) is left out (0); one that becomes unavailable keeps its start
/// value, so that a fit cannot win by losing data. Returns which entries are the model's
/// own residuals.
pub(super) fn hold_to_start(r: &mut [f64], r_start: &[f64]) -> Vec<bool> {
    r.iter_mut()
        .zip(r_start)
        .map(|(x, x0)| {
            if !x0.is_finite() {
                *x = 0.0;
                false
            } else if !x.is_finite() {
                *x = *x0;
                false
            } else {
                true
            }
        })
        .collect()
}

/// The residuals a fit uses: those available at its start and not zero (a channel whose
/// weight is zero).
pub(super) fn fitted_count(r_start: &[f64]) -> usize {
    r_start
        .iter()
        .filter(|x| x.is_finite() && **x != 0.0)
        .count()
}

/// The formal standard deviations of the first `np` parameters: the inverse of the
/// Gauss-Newton curvature `jtj` times the residuals' variance `scale` (infinite when it is
/// singular).
pub(super) fn formal_sigmas(jtj: DMatrix<f64>, np: usize, scale: f64) -> Vec<f64> {
    match jtj.try_inverse() {
        Some(inv) => (0..np)
            .map(|c| (inv[(c, c)].max(0.0) * scale).sqrt())
            .collect(),
        None => vec![f64::INFINITY; np],
    }
}

/// RMS per channel (physical units) of the 1-s means of residuals given with their
/// segments, in epoch order ([`SMOOTH_EPOCHS`] consecutive epochs of one segment): white
/// sensor noise, which no model explains, averages out; what a missing effect leaves does
/// not.
pub(super) fn smoothed_rms(res: &[(usize, [f64; NCH])]) -> [Option<f64>; NCH] {
    let mut s = [0.0; NCH];
    let mut n = [0usize; NCH];
    for chunk in res.chunk_by(|a, b| a.0 == b.0) {
        for win in chunk.chunks(SMOOTH_EPOCHS) {
            for c in 0..NCH {
                let v: Vec<f64> = win
                    .iter()
                    .map(|x| x.1[c])
                    .filter(|x| x.is_finite())
                    .collect();
                if v.len() * 2 > win.len() {
                    let m = v.iter().sum::<f64>() / v.len() as f64;
                    s[c] += m * m;
                    n[c] += 1;
                }
            }
        }
    }
    std::array::from_fn(|c| (n[c] > 0).then(|| (s[c] / n[c] as f64).sqrt()))
}

/// RMS per channel of raw residuals (every epoch).
pub(super) fn raw_rms<'r>(rows: impl IntoIterator<Item = &'r [f64; NCH]>) -> [Option<f64>; NCH] {
    let mut s = [0.0; NCH];
    let mut n = [0usize; NCH];
    for r in rows {
        for c in 0..NCH {
            if r[c].is_finite() {
                s[c] += r[c] * r[c];
                n[c] += 1;
            }
        }
    }
    std::array::from_fn(|c| (n[c] > 0).then(|| (s[c] / n[c] as f64).sqrt()))
}

/// Effective sample count of weighted residuals laid out epoch-major (lag-1
/// autocorrelation per channel).
pub(super) fn effective_n(r: &[f64]) -> f64 {
    let r: Vec<f64> = r
        .iter()
        .map(|x| if x.is_finite() { *x } else { 0.0 })
        .collect();
    let mut total = 0.0;
    for c in 0..NCH {
        let x: Vec<f64> = r.iter().skip(c).step_by(NCH).copied().collect();
        let n = x.iter().filter(|v| **v != 0.0).count() as f64;
        if n < 3.0 {
            continue;
        }
        let var: f64 = x.iter().map(|v| v * v).sum::<f64>();
        let cov: f64 = x.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
        let rho = if var > 0.0 {
            (cov / var).clamp(0.0, 0.99)
        } else {
            0.0
        };
        total += n * (1.0 - rho) / (1.0 + rho);
    }
    total.max(1.0)
}

/// Channel weights from residuals: 1 / (1.4826 MAD) per channel (0 with fewer than 10
/// values).
pub(super) fn robust_weights(rows: &[([f64; NCH], Condition)]) -> [f64; NCH] {
    let mut weights = [0.0; NCH];
    for (c, w) in weights.iter_mut().enumerate() {
        let mut v: Vec<f64> = rows
            .iter()
            .filter_map(|(r, _)| r[c].is_finite().then_some(r[c]))
            .collect();
        if v.len() < 10 {
            continue;
        }
        let med = median(&mut v);
        let mut dev: Vec<f64> = v.iter().map(|x| (x - med).abs()).collect();
        let mad = median(&mut dev) * 1.4826;
        *w = 1.0 / mad.max(1e-6);
    }
    weights
}

/// The weights of the GNSS channels alone (the air-data channels' zeroed).
pub(super) fn gnss_only(mut weights: [f64; NCH]) -> [f64; NCH] {
    for w in weights.iter_mut().skip(3) {
        *w = 0.0;
    }
    weights
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{Scenario, SimOptions, Simulation};

    /// 90 s of the excitation scenario with its aircraft.
    fn flight() -> (Dataset, Aircraft) {
        let sc = Scenario::load("excitation").expect("built-in scenario");
        let options = SimOptions {
            seed: Some(5),
            duration_s: Some(90.0),
            ..Default::default()
        };
        let rows: Vec<Row> = Simulation::new(&sc, &options).expect("sim").collect();
        let ac = Aircraft::load(&sc.aircraft).expect("aircraft");
        (Dataset::new(&rows, Some(&ac), 30.0).expect("data set"), ac)
    }

    fn problem<'a>(data: &'a Dataset, ac: &'a Aircraft, weights: [f64; NCH]) -> Problem<'a> {
        Problem {
            data,
            ac: Some(ac),
            base: Effects::default(),
            cache: Default::default(),
            weights: weights.into(),
            onsets: Default::default(),
        }
    }

    #[test]
    fn the_residuals_do_not_depend_on_the_number_of_threads() {
        let (data, ac) = flight();
        let e = Effects {
            lift_scale: 0.93,
            accel_bias_mps2: [0.05, 0.0, -0.1],
            ..Default::default()
        };
        let winds = vec![Vector3::new(3.0, -2.0, 0.1); data.segments];
        let epochs: Vec<usize> = (0..data.epochs.len()).collect();
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            // (a problem is not shared between threads: its cache is its own)
            pool.install(|| problem(&data, &ac, [1.0; NCH]).evaluate(&epochs, &e, &winds))
        };
        let bits = |rows: Vec<([f64; NCH], Condition)>| -> Vec<u64> {
            rows.iter()
                .flat_map(|(r, c)| r.iter().copied().chain([c.alpha_deg, c.airspeed_mps]))
                .map(f64::to_bits)
                .collect()
        };
        let one = bits(on(1));
        assert_eq!(one, bits(on(2)));
        assert_eq!(one, bits(on(3)));
        // every channel is available somewhere (the model reproduces the flight)
        let rows = on(2);
        for c in 0..NCH {
            assert!(rows.iter().filter(|(r, _)| r[c].is_finite()).count() * 2 > rows.len());
        }
    }

    /// A Jacobian's step, linearised about the model's solved angles, against the same
    /// step solved in full (an independent computation: the solvers from the wind
    /// triangle's angles): the change of every residual agrees to within a small part of
    /// itself, for steps in an aerodynamic effect, a sensor effect and the wind.
    #[test]
    fn a_jacobian_step_linearised_about_the_solved_angles_is_the_full_solve_to_first_order() {
        let (data, ac) = flight();
        let p = problem(&data, &ac, [1.0; NCH]);
        let e0 = Effects {
            lift_scale: 0.95,
            ..Default::default()
        };
        let w0 = vec![Vector3::new(3.0, -2.0, 0.1); data.segments];
        let epochs: Vec<usize> = (0..data.epochs.len()).collect();
        let (r0, starts) = p.residuals_from(&epochs, &e0, &w0, None);
        let linearised = starts.iter().flatten().filter(|s| s.linearises()).count();
        assert!(
            linearised * 10 > starts.len() * AERO_SAMPLES * 9,
            "{linearised}"
        );
        let mut w1 = w0.clone();
        w1.iter_mut().for_each(|w| w.x += 0.01);
        let steps = [
            (
                Effects {
                    lift_scale: 0.9501,
                    ..e0
                },
                w0.clone(),
            ),
            (
                Effects {
                    pitot_scale: 1.0001,
                    ..e0
                },
                w0.clone(),
            ),
            (
                Effects {
                    cl_delta_e: 1e-3,
                    ..e0
                },
                w0.clone(),
            ),
            (e0, w1),
        ];
        for (k, (e1, w)) in steps.iter().enumerate() {
            let full = p.residuals(&epochs, e1, w);
            let (lin, _) = p.residuals_from(&epochs, e1, w, Some(&starts));
            let (mut moved, mut worst, mut n) = (0.0f64, 0.0f64, 0);
            for i in 0..r0.len() {
                if r0[i].is_finite() && full[i].is_finite() {
                    assert!(lin[i].is_finite(), "step {k}, residual {i}");
                    moved = moved.max((full[i] - r0[i]).abs());
                    worst = worst.max((lin[i] - full[i]).abs());
                    n += 1;
                }
            }
            assert!(n * 10 > r0.len() * 9, "step {k}: {n}");
            assert!(moved > 0.0, "step {k} moves nothing");
            eprintln!("step {k}: the linearised residuals off by {worst:.2e} of {moved:.2e}");
            assert!(worst < 0.01 * moved, "step {k}: off by {worst} of {moved}");
        }
    }

    #[test]
    fn on_the_gnss_channels_alone_the_residuals_are_the_full_ones_there() {
        let (data, ac) = flight();
        let w = [2.0, 3.0, 4.0, 0.0, 0.0, 0.0, 0.0];
        let (full, gnss) = (problem(&data, &ac, [1.0; NCH]), problem(&data, &ac, w));
        let e = Effects {
            gnss_latency_s: 0.04,
            pitch_bias_rad: 0.01,
            ..Default::default()
        };
        let winds = vec![Vector3::new(1.0, 2.0, 0.0); data.segments];
        let epochs: Vec<usize> = (0..data.epochs.len()).step_by(3).collect();
        let a = full.residuals(&epochs, &e, &winds);
        let g = gnss.residuals(&epochs, &e, &winds);
        assert_eq!(a.len(), g.len());
        for (i, (x, y)) in a.iter().zip(&g).enumerate() {
            let c = i % NCH;
            assert_eq!(
                *y,
                if c < 3 { x * w[c] } else { 0.0 },
                "row {} channel {c}",
                i / NCH
            );
        }
    }
}
