//! Selection: which candidate effects a flight supports (held-out gain, BIC, significance), round by round.

use super::*;

mod explained;
mod winner;
use explained::*;

/// The flight's segments split for selection: even ones train, odd ones are held out.
struct Split {
    train: Vec<bool>,
    hold: Vec<bool>,
    every: Vec<bool>,
    all_epochs: Vec<usize>,
}

impl Split {
    fn new(data: &Dataset) -> Self {
        let nseg = data.segments;
        Self {
            train: (0..nseg).map(|s| s % 2 == 0).collect(),
            hold: (0..nseg).map(|s| s % 2 == 1).collect(),
            every: vec![true; nseg],
            all_epochs: (0..data.epochs.len()).collect(),
        }
    }
}

/// Where a diagnosis is: the candidate about to be fitted in a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// The round, from 0 (one effect is selected per round).
    pub round: usize,
    /// The candidate's place among the round's, from 0.
    pub candidate: usize,
    /// The round's candidates (those not selected yet).
    pub candidates: usize,
    /// The candidate's catalog ID.
    pub id: &'static str,
}

/// Runs the diagnosis of a flight against a model.
pub fn diagnose(
    rows: &[Row],
    aircraft: Option<&Aircraft>,
    options: &DiagnoseOptions,
) -> Result<Diagnosis, DiagnoseError> {
    diagnose_with_progress(rows, aircraft, options, &|_| {})
}

/// [`diagnose`], telling `progress` before each candidate's fit (a progress bar's input).
pub fn diagnose_with_progress(
    rows: &[Row],
    aircraft: Option<&Aircraft>,
    options: &DiagnoseOptions,
    progress: &dyn Fn(Progress),
) -> Result<Diagnosis, DiagnoseError> {
    let data = Dataset::new(rows, aircraft, options.segment_s)?;
    let mut notes = data.notes.clone();
    let cands = candidate_set(&data, aircraft, options)?;
    let nominal = match aircraft {
        Some(a) => a
            .correction_effects()
            .map_err(|what| DiagnoseError::Missing {
                what: format!("valid corrections in the aircraft file ({what})"),
            })?,
        None => Effects::default(),
    };
    let split = Split::new(&data);
    let (p, base) = baseline(&data, aircraft, nominal, &split);
    // A candidate judged on the GNSS channels alone (`Candidate::gnss_only`) is held at its
    // value once selected.
    let gnss_weights = gnss_only(p.weights.get());
    let pg = Problem {
        data: &data,
        ac: aircraft,
        base: nominal,
        cache: Default::default(),
        weights: gnss_weights.into(),
        onsets: Default::default(),
    };
    let mut sel = Selection {
        p: &p,
        pg: &pg,
        cands: &cands,
        split: &split,
        train_ep: p.epochs_of(&split.train),
        free: Vec::new(),
        held: Vec::new(),
        results: Vec::new(),
        found: Vec::new(),
        current_all: base.clone(),
        progress,
        notes: Vec::new(),
    };
    for round in 0..options.max_effects {
        if !sel.round(round) {
            break;
        }
    }
    notes.extend(explained_notes(&sel.results));
    notes.append(&mut sel.notes);
    if sel.found.is_empty() {
        notes.push("no candidate effect explains a significant part of the residual".into());
    }
    Ok(conclude(&p, &split, &base, sel, notes))
}

/// The candidates that apply to this flight (aerodynamic ones need the model and the
/// controls), or only those asked for.
fn candidate_set(
    data: &Dataset,
    aircraft: Option<&Aircraft>,
    options: &DiagnoseOptions,
) -> Result<Vec<Candidate>, DiagnoseError> {
    let mut cands: Vec<Candidate> = candidates(aircraft)
        .into_iter()
        .filter(|c| data.aero || !c.aerodynamic)
        .collect();
    if let Some(only) = &options.only {
        for id in only {
            if !candidates(aircraft).iter().any(|c| c.id == id) {
                return Err(DiagnoseError::UnknownCandidate(id.clone()));
            }
        }
        cands.retain(|c| only.iter().any(|o| o == c.id));
    }
    Ok(cands)
}

/// The baseline: winds only, unit weights, then robust weights (1 / MAD) from its residuals
/// and the winds refitted with them. Returns the problem with those weights and its fit.
fn baseline<'a>(
    data: &'a Dataset,
    aircraft: Option<&'a Aircraft>,
    nominal: Effects,
    split: &Split,
) -> (Problem<'a>, Fit) {
    let p = Problem {
        data,
        ac: aircraft,
        base: nominal,
        cache: Default::default(),
        weights: [1.0; NCH].into(),
        onsets: Default::default(),
    };
    let zero_w = vec![Vector3::zeros(); data.segments];
    let base0 = p.fit(&[], &[], &[], &split.every, &zero_w);
    let rows = p.evaluate(&split.all_epochs, &nominal, &base0.winds);
    p.weights.set(robust_weights(&rows));
    let base = p.fit(&[], &[], &[], &split.every, &base0.winds);
    (p, base)
}

/// The current model on the training and held-out segments: its training fit, held-out
/// fit, effective sample count and the ratio of samples to effective ones.
type Current = (Fit, Fit, f64, f64);

/// The state of the selection between rounds.
struct Selection<'a, 'p> {
    /// All channels.
    p: &'p Problem<'a>,
    /// The GNSS channels alone.
    pg: &'p Problem<'a>,
    cands: &'p [Candidate],
    split: &'p Split,
    train_ep: Vec<usize>,
    /// Refitted with every new effect.
    free: Vec<(Candidate, f64)>,
    /// Fixed once selected.
    held: Vec<(Candidate, f64)>,
    results: Vec<CandidateResult>,
    found: Vec<FoundEffect>,
    /// The fit of the selected model on all the data.
    current_all: Fit,
    progress: &'p dyn Fn(Progress),
    /// What the rounds decided not to name, and why.
    notes: Vec<String>,
}

/// One candidate tried in a round: its result, whether it passes, its held-out gain on all
/// channels and its training fit.
struct Trial {
    result: CandidateResult,
    ok: bool,
    total_gain: f64,
    fit: Fit,
}

impl Selection<'_, '_> {
    fn free_c(&self) -> Vec<Candidate> {
        self.free.iter().map(|s| s.0).collect()
    }

    fn free_v(&self) -> Vec<f64> {
        self.free.iter().map(|s| s.1).collect()
    }

    fn selected(&self) -> Vec<(Candidate, f64)> {
        self.free.iter().chain(&self.held).copied().collect()
    }

    /// The current model on problem `q` (on the GNSS channels the selected effects are
    /// held: `refit_free` false).
    fn current(&self, q: &Problem, refit_free: bool) -> Current {
        let (free_c, free_v) = (self.free_c(), self.free_v());
        let (held, winds) = (&self.held, &self.current_all.winds);
        let tr = if refit_free {
            q.fit(&free_c, &free_v, held, &self.split.train, winds)
        } else {
            let mut f = q.fit(&[], &[], &self.selected(), &self.split.train, winds);
            f.values = free_v.clone();
            f
        };
        let ho = q.fit(&[], &[], &self.selected(), &self.split.hold, winds);
        let mut all = held.clone();
        all.extend(free_c.iter().copied().zip(tr.values.iter().copied()));
        let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
        let r = q.residuals(&self.train_ep, &effects_of(&q.base, &c, &v), &tr.winds);
        let n_eff = effective_n(&r);
        let ratio = (tr.n as f64 / n_eff).max(1.0);
        (tr, ho, n_eff, ratio)
    }

    /// One round: every candidate not yet selected is tried; the best that passes is
    /// selected and refitted on all the data. Returns false when none passes.
    fn round(&mut self, round: usize) -> bool {
        let selected = self.selected();
        let cur = self.current(self.p, true);
        let cur_g = self
            .cands
            .iter()
            .any(|c| c.gnss_only && !selected.iter().any(|s| s.0.id == c.id))
            .then(|| self.current(self.pg, false));
        let mut passing: Vec<(usize, f64, Fit, Candidate)> = Vec::new();
        let open: Vec<&Candidate> = self
            .cands
            .iter()
            .filter(|c| !selected.iter().any(|s| s.0.id == c.id))
            .collect();
        for (i, cand) in open.iter().copied().enumerate() {
            (self.progress)(Progress {
                round,
                candidate: i,
                candidates: open.len(),
                id: cand.id,
            });
            let (q, current) = match (&cur_g, cand.gnss_only) {
                (Some(g), true) => (self.pg, g),
                _ => (self.p, &cur),
            };
            let trial = self.try_candidate(q, current, cand, round);
            self.results.push(trial.result);
            if trial.ok {
                let idx = self.results.len() - 1;
                passing.push((idx, trial.total_gain, trial.fit, *cand));
            }
        }
        // the round's winner: the most held-out evidence on all its problem's channels,
        // unless a sensor offset too small to name explains it as well
        passing.sort_by(|a, b| b.1.total_cmp(&a.1));
        self.drop_explained(round, &mut passing, &selected);
        let Some(cand) = self.name_winner(&mut passing, &selected) else {
            return false;
        };
        let rivals = self.rivals(round, &cand, &selected);
        if let Some(f) = self.found.last_mut() {
            f.rivals = rivals;
        }
        self.reweight();
        true
    }

    /// The round's other candidates of the winner's problem that are clear on their own
    /// (the BIC and sigma tests of a passing candidate), whose BIC the winner's leads by
    /// less than [`RIVAL_REPORT_BIC_LEAD`] and whose signature on this flight correlates with the
    /// winner's by at least [`RIVAL_CORRELATION`] in magnitude ([`Signature::correlation`],
    /// from the model before the round, `selected`).
    fn rivals(
        &self,
        round: usize,
        winner: &Candidate,
        selected: &[(Candidate, f64)],
    ) -> Vec<Rival> {
        let q = if winner.gnss_only { self.pg } else { self.p };
        let Some(w) = self.result(round, winner.id) else {
            return Vec::new();
        };
        let clear: Vec<_> = self
            .cands
            .iter()
            .filter(|c| c.id != winner.id && c.gnss_only == winner.gnss_only)
            .filter_map(|c| self.result(round, c.id).map(|r| (c, r)))
            .filter(|(c, r)| {
                r.delta_bic < -MIN_BIC_DROP
                    && r.delta_bic - w.delta_bic < RIVAL_REPORT_BIC_LEAD
                    && (r.value - c.nominal).abs() >= MIN_Z * r.sigma
                    && (r.value - c.nominal).abs() >= c.min_effect
            })
            .collect();
        self.correlations(q, selected, (winner, w.value), clear)
            .into_iter()
            .filter(|(_, _, corr)| corr.abs() >= RIVAL_CORRELATION)
            .map(|(c, r, corr)| Rival {
                id: r.id.clone(),
                value: r.value,
                sigma: r.sigma,
                correlation: corr,
                holdout_gain_ratio: gain_ratio(r.holdout_gain_total, w.holdout_gain_total),
                delta_bic_vs_named: r.delta_bic - w.delta_bic,
                separated_by: separated_by(winner.id, c.id),
                condition_range: None,
            })
            .collect()
    }

    /// Candidate `id`'s result in `round`.
    fn result(&self, round: usize, id: &str) -> Option<&CandidateResult> {
        self.results.iter().find(|r| r.round == round && r.id == id)
    }

    /// The correlation of each of `others` (at its fitted value) with the signature of
    /// `named` (at its value) on problem `q`, both from the model `selected`
    /// ([`Signature::correlation`]); one that cannot be computed is left out.
    fn correlations<'s>(
        &'s self,
        q: &Problem,
        selected: &[(Candidate, f64)],
        named: (&Candidate, f64),
        others: Vec<(&'s Candidate, &'s CandidateResult)>,
    ) -> Vec<(&'s Candidate, &'s CandidateResult, f64)> {
        if others.is_empty() {
            return Vec::new();
        }
        let (c0, v0): (Vec<Candidate>, Vec<f64>) = selected.iter().copied().unzip();
        let without = effects_of(&q.base, &c0, &v0);
        let with = effects_of(&without, &[*named.0], &[named.1]);
        let (epochs, winds) = (&self.split.all_epochs, &self.current_all.winds);
        let signature = Signature::new(q, epochs, &without, &with, winds);
        others
            .into_iter()
            .filter_map(|(c, r)| {
                let corr = signature.correlation(&effects_of(&without, &[*c], &[r.value]))?;
                Some((c, r, corr))
            })
            .collect()
    }

    /// The channel weights from the selected model's residuals: the baseline's scatter
    /// holds the model error an effect removes (a 9 % pitot error makes the `acc_x`
    /// scatter ten times its floor), and with its weights a later candidate could trade
    /// a large `acc_x` misfit for a small `acc_z` gain (an Aerosonde stall angle of 0.12
    /// rad in turbulence on `borup2016`).
    fn reweight(&self) {
        let (c, v): (Vec<Candidate>, Vec<f64>) = self.selected().into_iter().unzip();
        let e = effects_of(&self.p.base, &c, &v);
        let rows = self
            .p
            .evaluate(&self.split.all_epochs, &e, &self.current_all.winds);
        let w = robust_weights(&rows);
        self.p.weights.set(w);
        self.pg.weights.set(gnss_only(w));
    }

    /// Fits one candidate on the training segments with the current model and judges it
    /// on the held-out ones.
    fn try_candidate(
        &self,
        q: &Problem,
        current: &Current,
        cand: &Candidate,
        round: usize,
    ) -> Trial {
        let (cur_train, cur_hold, n_eff, n_ratio) = current;
        let (split, free_c) = (self.split, self.free_c());
        // the candidate and what it is fitted with: a GNSS-only candidate alone (the other
        // effects held: the GNSS channels cannot see the aerodynamic ones)
        let (fc, mut start, others): (Vec<Candidate>, Vec<f64>, Vec<(Candidate, f64)>) =
            if cand.gnss_only {
                let mut others = self.held.clone();
                others.extend(free_c.iter().copied().zip(cur_train.values.iter().copied()));
                (vec![*cand], vec![cand.nominal], others)
            } else {
                let mut fc = free_c.clone();
                fc.push(*cand);
                let mut start = cur_train.values.clone();
                start.push(cand.nominal);
                (fc, start, self.held.clone())
            };
        // a cost that is not convex in the value: start from the best of a coarse grid
        if let Some(grid) = cand.grid() {
            let best_start = self.best_of_grid(q, grid, &fc, &start, &others, cur_train);
            if let Some(last) = start.last_mut() {
                *last = best_start.unwrap_or(cand.nominal);
            }
        }
        let ft = q.fit(&fc, &start, &others, &split.train, &cur_train.winds);
        let mut fixed = others.clone();
        fixed.extend(fc.iter().copied().zip(ft.values.iter().copied()));
        let fh = q.fit(&[], &[], &fixed, &split.hold, &cur_hold.winds);
        // judged on the channels the effect shows in (an effect on one channel cannot
        // explain much of the total): the best single channel's, provided its channels
        // together gain (a channel dominated by gusts would otherwise hide what a bias
        // does to the GNSS channels)
        let own = 1.0 - fh.sse_on(cand.channels) / cur_hold.sse_on(cand.channels).max(1e-300);
        let gain = if own > 0.0 {
            cand.channels
                .iter()
                .map(|c| c.index())
                .filter(|&c| cur_hold.sse_ch[c] > 0.0)
                .map(|c| 1.0 - fh.sse_ch[c] / cur_hold.sse_ch[c])
                .fold(own, f64::max)
        } else {
            own
        };
        let total_gain = 1.0 - fh.sse / cur_hold.sse.max(1e-300);
        let delta_bic = n_eff * (ft.sse / cur_train.sse.max(1e-300)).ln() + n_eff.ln();
        let value = ft.values[fc.len() - 1];
        let sigma = ft.sigmas[fc.len() - 1] * n_ratio.sqrt();
        let z = (value - cand.nominal).abs() / sigma.max(1e-300);
        // its channels gain, and the model as a whole too (an effect that makes the held-out
        // fit worse overall was named on a calm test-bed flight: total gain -1e-4)
        let ok = gain >= MIN_HOLDOUT_GAIN
            && total_gain > 0.0
            && delta_bic < -MIN_BIC_DROP
            && z >= MIN_Z
            && (value - cand.nominal).abs() >= cand.min_effect;
        let result = CandidateResult {
            round,
            id: cand.id.to_string(),
            value,
            sigma,
            holdout_gain: gain,
            holdout_gain_total: total_gain,
            delta_bic,
            accepted: false,
            explained_by: None,
        };
        Trial {
            result,
            ok,
            total_gain,
            fit: ft,
        }
    }

    /// The value of a coarse grid with the least training cost (the candidate is the last
    /// of `fc`, the others held).
    fn best_of_grid(
        &self,
        q: &Problem,
        grid: Vec<f64>,
        fc: &[Candidate],
        start: &[f64],
        others: &[(Candidate, f64)],
        cur_train: &Fit,
    ) -> Option<f64> {
        let (oc, ov): (Vec<Candidate>, Vec<f64>) = others.iter().copied().unzip();
        let cost = |v: f64| -> f64 {
            let mut vals = start.to_vec();
            if let Some(last) = vals.last_mut() {
                *last = v;
            }
            let e = effects_of(&effects_of(&q.base, &oc, &ov), fc, &vals);
            q.residuals(&self.train_ep, &e, &cur_train.winds)
                .iter()
                .filter(|x| x.is_finite())
                .map(|x| x * x)
                .sum()
        };
        grid.into_iter()
            .map(|v| (v, cost(v)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|b| b.0)
    }

    /// Selects the round's winner: refitted on all the data with the effects selected
    /// before (which the refit moves), and reported with the residual RMS on its channels
    /// before and after.
    fn accept(&mut self, cand: Candidate, ft: &Fit, selected: &[(Candidate, f64)]) {
        let (p, all_epochs) = (self.p, &self.split.all_epochs);
        let (sel_c, sel_v): (Vec<Candidate>, Vec<f64>) = selected.iter().copied().unzip();
        let before_e = effects_of(&p.base, &sel_c, &sel_v);
        let before_rms = p.channel_rms(&before_e, &self.current_all.winds, all_epochs);
        let (value, sigma_fit, sigma_ratio, all_fit) = if cand.gnss_only {
            self.refit_held(cand, ft, selected)
        } else {
            self.refit_free(cand, ft)
        };
        // the refit moves the effects selected earlier
        for f in self.found.iter_mut() {
            if let Some((_, v)) = self.free.iter().find(|(c, _)| c.id == f.id) {
                f.value = *v;
            }
        }
        let (all_c, all_v): (Vec<Candidate>, Vec<f64>) = self.selected().into_iter().unzip();
        let after_e = effects_of(&p.base, &all_c, &all_v);
        let after_rms = p.channel_rms(&after_e, &all_fit.winds, all_epochs);
        let pick = |m: &[Option<f64>; NCH]| -> BTreeMap<String, f64> {
            cand.channels
                .iter()
                .filter_map(|&c| m[c.index()].map(|x| (c.name().to_string(), x)))
                .collect()
        };
        self.found.push(FoundEffect {
            id: cand.id.to_string(),
            value,
            sigma: sigma_fit * sigma_ratio.max(1.0).sqrt(),
            channels: cand
                .channels
                .iter()
                .filter(|c| before_rms[c.index()].is_some())
                .map(|c| c.name().to_string())
                .collect(),
            rms_before: pick(&before_rms),
            rms_after: pick(&after_rms),
            onset_s: None,
            onset_range_s: None,
            rivals: Vec::new(),
        });
        self.current_all = all_fit;
    }

    /// Found effect `i` (the last selected) starts during the flight at `scan`'s onset:
    /// the onset goes into the model and the effects are refitted with it (the effect's
    /// value becomes its value after the onset), unless the refit is no better than the
    /// constant effect by the BIC.
    fn apply_onset(&mut self, i: usize, scan: &OnsetScan) {
        let Some(cand) = self
            .cands
            .iter()
            .find(|c| c.id == self.found[i].id)
            .copied()
        else {
            return;
        };
        let (q, split) = (if cand.gnss_only { self.pg } else { self.p }, self.split);
        let selected = self.selected();
        let winds = self.current_all.winds.clone();
        let constant = q.fit(&[], &[], &selected, &split.every, &winds);
        let saved = (
            self.free.clone(),
            self.held.clone(),
            self.current_all.clone(),
        );
        let onset = Onset {
            id: cand.id,
            t_s: scan.t_s,
        };
        for pr in [self.p, self.pg] {
            let mut o = pr.onsets.borrow_mut();
            o.push(onset);
            o.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        }
        let value0 = selected
            .iter()
            .find(|s| s.0.id == cand.id)
            .map_or(cand.nominal, |s| s.1);
        let start = (cand.nominal + scan.amplitude * (value0 - cand.nominal))
            .clamp(cand.range.0, cand.range.1);
        let (value, sigma, ratio, step_sse) = if cand.gnss_only {
            self.held.retain(|s| s.0.id != cand.id);
            let rest = self.selected();
            let ft = Fit {
                values: vec![start],
                ..constant.clone()
            };
            let (value, sigma, ratio, all_fit) = self.refit_held(cand, &ft, &rest);
            let (c, v): (Vec<Candidate>, Vec<f64>) = self.selected().into_iter().unzip();
            let r = q.residuals(&split.all_epochs, &effects_of(&q.base, &c, &v), &winds);
            self.current_all = all_fit;
            let sse = r.iter().filter(|x| x.is_finite()).map(|x| x * x).sum();
            (value, sigma, ratio, sse)
        } else {
            for s in self.free.iter_mut().filter(|s| s.0.id == cand.id) {
                s.1 = start;
            }
            let (fc, fv) = (self.free_c(), self.free_v());
            let fit = self.p.fit(&fc, &fv, &self.held, &split.every, &winds);
            self.free = fc.iter().copied().zip(fit.values.iter().copied()).collect();
            let (c, v): (Vec<Candidate>, Vec<f64>) = self.selected().into_iter().unzip();
            let e = effects_of(&q.base, &c, &v);
            let ratio = fit.n as f64 / effective_n(&q.residuals(&split.all_epochs, &e, &fit.winds));
            let k = fc.iter().position(|c| c.id == cand.id).unwrap_or(0);
            let out = (fit.values[k], fit.sigmas[k], ratio, fit.sse);
            self.current_all = fit;
            out
        };
        let n_eff = constant.n as f64 / ratio.max(1.0);
        let bic = n_eff * (step_sse / constant.sse.max(1e-300)).ln() + n_eff.ln();
        if bic.is_nan() || bic >= -MIN_BIC_DROP {
            // no better than the constant effect once refitted: back to it
            for pr in [self.p, self.pg] {
                pr.onsets.borrow_mut().retain(|o| *o != onset);
            }
            (self.free, self.held, self.current_all) = saved;
            return;
        }
        self.report_onset(i, value, sigma * ratio.max(1.0).sqrt(), scan);
    }

    /// Found effect `i` with its onset: its value after the onset, the others' refitted
    /// values and the residual RMS after on its channels with the onset in the model.
    fn report_onset(&mut self, i: usize, value: f64, sigma: f64, scan: &OnsetScan) {
        for f in self.found.iter_mut() {
            if let Some((_, v)) = self.free.iter().find(|(c, _)| c.id == f.id) {
                f.value = *v;
            }
        }
        let (c, v): (Vec<Candidate>, Vec<f64>) = self.selected().into_iter().unzip();
        let e = effects_of(&self.p.base, &c, &v);
        let rms = self
            .p
            .channel_rms(&e, &self.current_all.winds, &self.split.all_epochs);
        let f = &mut self.found[i];
        (f.value, f.sigma) = (value, sigma);
        f.onset_s = Some(scan.t_s);
        f.onset_range_s = Some(scan.range_s);
        for (ch, x) in f.rms_after.iter_mut() {
            if let Some(k) = CHANNELS.iter().position(|c| c == ch) {
                *x = rms[k].unwrap_or(*x);
            }
        }
    }

    /// A GNSS-only winner: fitted on the GNSS channels on all the data, then held; the
    /// free effects refitted around it. Returns its value, sigma, sample ratio and the fit.
    fn refit_held(
        &mut self,
        cand: Candidate,
        ft: &Fit,
        selected: &[(Candidate, f64)],
    ) -> (f64, f64, f64, Fit) {
        let (p, pg, every) = (self.p, self.pg, &self.split.every);
        let (free_c, free_v) = (self.free_c(), self.free_v());
        let winds = &self.current_all.winds;
        let g = pg.fit(&[cand], &ft.values, selected, every, winds);
        let value = g.values.first().copied().unwrap_or(cand.nominal);
        self.held.push((cand, value));
        let all_fit = p.fit(&free_c, &free_v, &self.held, every, winds);
        let mut all = self.held.clone();
        all.extend(free_c.iter().copied().zip(all_fit.values.iter().copied()));
        let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
        let e = effects_of(&pg.base, &c, &v);
        let ratio = g.n as f64 / effective_n(&pg.residuals(&self.split.all_epochs, &e, &g.winds));
        let s = g.sigmas.first().copied().unwrap_or(f64::INFINITY);
        (value, s, ratio, all_fit)
    }

    /// A winner on all channels: the free effects and it refitted on all the data.
    fn refit_free(&mut self, cand: Candidate, ft: &Fit) -> (f64, f64, f64, Fit) {
        let p = self.p;
        let mut fc = self.free_c();
        fc.push(cand);
        let all_fit = p.fit(
            &fc,
            &ft.values,
            &self.held,
            &self.split.every,
            &self.current_all.winds,
        );
        self.free = fc
            .iter()
            .copied()
            .zip(all_fit.values.iter().copied())
            .collect();
        let mut all = self.held.clone();
        all.extend(self.free.iter().copied());
        let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
        let e = effects_of(&p.base, &c, &v);
        let ratio = all_fit.n as f64
            / effective_n(&p.residuals(&self.split.all_epochs, &e, &all_fit.winds));
        let value = all_fit.values.last().copied().unwrap_or(cand.nominal);
        let s = all_fit.sigmas.last().copied().unwrap_or(f64::INFINITY);
        (value, s, ratio, all_fit)
    }
}

/// The diagnosis: the selected model's residuals against the nominal one's, overall, by
/// segment and by flight condition.
fn conclude(
    p: &Problem,
    split: &Split,
    base: &Fit,
    sel: Selection,
    notes: Vec<String>,
) -> Diagnosis {
    let (data, nominal, all_epochs) = (p.data, p.base, &split.all_epochs);
    let selected = sel.selected();
    let sel_c: Vec<Candidate> = selected.iter().map(|s| s.0).collect();
    let sel_v: Vec<f64> = selected.iter().map(|s| s.1).collect();
    let final_e = effects_of(&p.base, &sel_c, &sel_v);
    let final_w = if selected.is_empty() {
        base.winds.clone()
    } else {
        sel.current_all.winds.clone()
    };
    // every epoch before and after, once: the statistics below are all taken from these
    let before = p.evaluate(all_epochs, &nominal, &base.winds);
    let after = p.evaluate(all_epochs, &final_e, &final_w);
    let with_seg = |rows: &[([f64; NCH], Condition)], seg: Option<usize>| {
        all_epochs
            .iter()
            .zip(rows)
            .map(|(&k, r)| (data.epochs[k].seg, r.0))
            .filter(|r| seg.is_none_or(|s| r.0 == s))
            .collect::<Vec<_>>()
    };
    let rms_before = smoothed_rms(&with_seg(&before, None));
    let rms_after = smoothed_rms(&with_seg(&after, None));
    // where: by segment and by flight condition
    let mut series = ResidualSeries::default();
    for ((&k, (rb, _)), (ra, cond)) in all_epochs.iter().zip(&before).zip(&after) {
        series.t_s.push(data.epochs[k].t0);
        series.condition.push(*cond);
        series.before.push(*rb);
        series.after.push(*ra);
    }
    let segments = (0..data.segments)
        .map(|s| {
            let ep: Vec<usize> = all_epochs
                .iter()
                .copied()
                .filter(|&k| data.epochs[k].seg == s)
                .collect();
            let t0 = ep.first().map_or(0.0, |&k| data.epochs[k].t0);
            let t1 = ep.last().map_or(0.0, |&k| data.epochs[k].t1);
            SegmentStats {
                t_s: (t0, t1),
                held_out: split.hold[s],
                wind_ned_mps: [final_w[s].x, final_w[s].y, final_w[s].z],
                rms_before: rms_map(&smoothed_rms(&with_seg(&before, Some(s)))),
                rms_after: rms_map(&smoothed_rms(&with_seg(&after, Some(s)))),
            }
        })
        .collect();
    let conditions = condition_bins(&series);
    let mut effects = sel.found;
    for f in effects.iter_mut() {
        for r in f.rivals.iter_mut() {
            r.condition_range = condition_range(&f.id, &r.id, &series);
        }
    }
    Diagnosis {
        effects,
        residual_rms_before: rms_map(&rms_before),
        residual_rms_after: rms_map(&rms_after),
        raw_rms_before: rms_map(&raw_rms(before.iter().map(|r| &r.0))),
        raw_rms_after: rms_map(&raw_rms(after.iter().map(|r| &r.0))),
        candidates: sel.results,
        segments,
        conditions,
        notes,
        series,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{Scenario, SimOptions, Simulation};
    use std::cell::RefCell;

    #[test]
    fn progress_is_told_before_every_candidate_of_every_round() {
        let sc = Scenario::load("excitation").expect("built-in scenario");
        let options = SimOptions {
            seed: Some(9),
            duration_s: Some(120.0),
            ..Default::default()
        };
        let rows: Vec<Row> = Simulation::new(&sc, &options).expect("sim").collect();
        let ac = Aircraft::load(&sc.aircraft).expect("aircraft");
        let only = vec!["pitot_scale".to_string(), "accel_bias_x".to_string()];
        let options = DiagnoseOptions {
            only: Some(only.clone()),
            ..Default::default()
        };
        let seen = RefCell::new(Vec::new());
        let d = diagnose_with_progress(&rows, Some(&ac), &options, &|p| seen.borrow_mut().push(p))
            .expect("diagnosis");
        let seen = seen.into_inner();
        // one call per candidate tried, in the order of the results, each round counted
        assert_eq!(seen.len(), d.candidates.len());
        for (p, c) in seen.iter().zip(&d.candidates) {
            assert_eq!((p.round, p.id), (c.round, c.id.as_str()));
            let round: Vec<_> = seen.iter().filter(|q| q.round == p.round).collect();
            assert_eq!(p.candidates, round.len());
            assert_eq!(round[p.candidate], p);
        }
        assert_eq!(seen[0].candidates, only.len());
    }
}
