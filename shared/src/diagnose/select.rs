//! Selection: which candidate effects a flight supports (held-out gain, BIC, significance), round by round.

use super::*;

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

/// Runs the diagnosis of a flight against a model.
pub fn diagnose(
    rows: &[Row],
    aircraft: Option<&Aircraft>,
    options: &DiagnoseOptions,
) -> Result<Diagnosis, DiagnoseError> {
    let data = Dataset::new(rows, aircraft, options.segment_s)?;
    let mut notes = data.notes.clone();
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
    let nseg = data.segments;
    let train: Vec<bool> = (0..nseg).map(|s| s % 2 == 0).collect();
    let hold: Vec<bool> = (0..nseg).map(|s| s % 2 == 1).collect();
    let every: Vec<bool> = vec![true; nseg];
    let all_epochs: Vec<usize> = (0..data.epochs.len()).collect();

    let nominal = match aircraft {
        Some(a) => a
            .correction_effects()
            .map_err(|what| DiagnoseError::Missing {
                what: format!("valid corrections in the aircraft file ({what})"),
            })?,
        None => Effects::default(),
    };
    // baseline: winds only, unit weights, then robust weights from its residuals
    let mut p = Problem {
        data: &data,
        ac: aircraft,
        base: nominal,
        cache: Default::default(),
        weights: [1.0; NCH],
    };
    let zero_w = vec![Vector3::zeros(); nseg];
    let base0 = p.fit(&[], &[], &[], &every, &zero_w);
    let mut weights = [0.0; NCH];
    for (c, w) in weights.iter_mut().enumerate() {
        let mut v: Vec<f64> = all_epochs
            .iter()
            .filter_map(|&k| {
                let (r, _) = p.residual(k, &nominal, &base0.winds[data.epochs[k].seg]);
                r[c].is_finite().then_some(r[c])
            })
            .collect();
        if v.len() < 10 {
            continue;
        }
        let med = median(&mut v);
        let mut dev: Vec<f64> = v.iter().map(|x| (x - med).abs()).collect();
        let mad = median(&mut dev) * 1.4826;
        *w = 1.0 / mad.max(1e-6);
    }
    p.weights = weights;
    let base = p.fit(&[], &[], &[], &every, &base0.winds);
    let rms_before = p.channel_rms(&nominal, &base.winds, &all_epochs);

    // A candidate judged on the GNSS channels alone (`Candidate::gnss_only`) is held at its
    // value once selected.
    let mut gnss_weights = weights;
    for w in gnss_weights.iter_mut().skip(3) {
        *w = 0.0;
    }
    let pg = Problem {
        data: &data,
        ac: aircraft,
        base: nominal,
        cache: Default::default(),
        weights: gnss_weights,
    };
    // `free`: refitted with every new effect; `held`: fixed once selected
    let mut free: Vec<(Candidate, f64)> = Vec::new();
    let mut held: Vec<(Candidate, f64)> = Vec::new();
    let mut results = Vec::new();
    let mut found: Vec<FoundEffect> = Vec::new();
    let mut current_all = base.clone();
    let train_ep = p.epochs_of(&train);
    for round in 0..options.max_effects {
        let free_c: Vec<Candidate> = free.iter().map(|s| s.0).collect();
        let free_v: Vec<f64> = free.iter().map(|s| s.1).collect();
        let selected: Vec<(Candidate, f64)> = free.iter().chain(&held).copied().collect();
        // the current model on the training and held-out segments, on all channels (`p`)
        // and on the GNSS channels (`pg`)
        // (on the GNSS channels the selected effects are held: `refit_free` false)
        let current = |q: &Problem, refit_free: bool| -> (Fit, Fit, f64, f64) {
            let tr = if refit_free {
                q.fit(&free_c, &free_v, &held, &train, &current_all.winds)
            } else {
                let mut f = q.fit(&[], &[], &selected, &train, &current_all.winds);
                f.values = free_v.clone();
                f
            };
            let ho = q.fit(&[], &[], &selected, &hold, &current_all.winds);
            let mut all = held.clone();
            all.extend(free_c.iter().copied().zip(tr.values.iter().copied()));
            let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
            let r = q.residuals(&train_ep, &effects_of(&q.base, &c, &v), &tr.winds);
            let n_eff = effective_n(&r);
            let ratio = (tr.n as f64 / n_eff).max(1.0);
            (tr, ho, n_eff, ratio)
        };
        let cur = current(&p, true);
        let cur_g = if cands
            .iter()
            .any(|c| c.gnss_only && !selected.iter().any(|s| s.0.id == c.id))
        {
            Some(current(&pg, false))
        } else {
            None
        };
        let mut best: Option<(usize, f64, Fit)> = None;
        for cand in cands
            .iter()
            .filter(|c| !selected.iter().any(|s| s.0.id == c.id))
        {
            let (q, (cur_train, cur_hold, n_eff, n_ratio)) = match (&cur_g, cand.gnss_only) {
                (Some(g), true) => (&pg, g),
                _ => (&p, &cur),
            };
            // the candidate and what it is fitted with: a GNSS-only candidate alone (the
            // other effects held: the GNSS channels cannot see the aerodynamic ones)
            let (fc, mut start, others): (Vec<Candidate>, Vec<f64>, Vec<(Candidate, f64)>) =
                if cand.gnss_only {
                    let mut others = held.clone();
                    others.extend(free_c.iter().copied().zip(cur_train.values.iter().copied()));
                    (vec![*cand], vec![cand.nominal], others)
                } else {
                    let mut fc = free_c.clone();
                    fc.push(*cand);
                    let mut start = cur_train.values.clone();
                    start.push(cand.nominal);
                    (fc, start, held.clone())
                };
            // a cost that is not convex in the value: start from the best of a coarse grid
            if let Some(grid) = cand.grid() {
                let (oc, ov): (Vec<Candidate>, Vec<f64>) = others.iter().copied().unzip();
                let cost = |v: f64| -> f64 {
                    let mut vals = start.clone();
                    if let Some(last) = vals.last_mut() {
                        *last = v;
                    }
                    let e = effects_of(&effects_of(&q.base, &oc, &ov), &fc, &vals);
                    q.residuals(&train_ep, &e, &cur_train.winds)
                        .iter()
                        .filter(|x| x.is_finite())
                        .map(|x| x * x)
                        .sum()
                };
                let best_start = grid
                    .into_iter()
                    .map(|v| (v, cost(v)))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map_or(cand.nominal, |b| b.0);
                if let Some(last) = start.last_mut() {
                    *last = best_start;
                }
            }
            let ft = q.fit(&fc, &start, &others, &train, &cur_train.winds);
            let mut fixed = others.clone();
            fixed.extend(fc.iter().copied().zip(ft.values.iter().copied()));
            let fh = q.fit(&[], &[], &fixed, &hold, &cur_hold.winds);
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
            let ok = gain >= MIN_HOLDOUT_GAIN
                && delta_bic < -MIN_BIC_DROP
                && z >= MIN_Z
                && (value - cand.nominal).abs() >= cand.min_effect;
            results.push(CandidateResult {
                round,
                id: cand.id.to_string(),
                value,
                sigma,
                holdout_gain: gain,
                holdout_gain_total: total_gain,
                delta_bic,
                accepted: false,
            });
            // the round's winner: the most held-out evidence on all its problem's channels
            if ok && best.as_ref().is_none_or(|b| total_gain > b.1) {
                best = Some((results.len() - 1, total_gain, ft));
            }
        }
        let Some((idx, _, ft)) = best else {
            break;
        };
        results[idx].accepted = true;
        let id = results[idx].id.clone();
        let Some(cand) = cands.iter().find(|c| c.id == id).copied() else {
            break;
        };
        let (sel_c, sel_v): (Vec<Candidate>, Vec<f64>) = selected.iter().copied().unzip();
        let before_e = effects_of(&p.base, &sel_c, &sel_v);
        let before_rms = p.channel_rms(&before_e, &current_all.winds, &all_epochs);
        // refit on all the data
        let (value, sigma_fit, sigma_ratio, all_fit) = if cand.gnss_only {
            let g = pg.fit(&[cand], &ft.values, &selected, &every, &current_all.winds);
            let value = g.values.first().copied().unwrap_or(cand.nominal);
            held.push((cand, value));
            let all_fit = p.fit(&free_c, &free_v, &held, &every, &current_all.winds);
            let mut all = held.clone();
            all.extend(free_c.iter().copied().zip(all_fit.values.iter().copied()));
            let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
            let ratio = g.n as f64
                / effective_n(&pg.residuals(&all_epochs, &effects_of(&pg.base, &c, &v), &g.winds));
            let s = g.sigmas.first().copied().unwrap_or(f64::INFINITY);
            (value, s, ratio, all_fit)
        } else {
            let mut fc = free_c.clone();
            fc.push(cand);
            let all_fit = p.fit(&fc, &ft.values, &held, &every, &current_all.winds);
            free = fc
                .iter()
                .copied()
                .zip(all_fit.values.iter().copied())
                .collect();
            let mut all = held.clone();
            all.extend(free.iter().copied());
            let (c, v): (Vec<Candidate>, Vec<f64>) = all.into_iter().unzip();
            let ratio = all_fit.n as f64
                / effective_n(&p.residuals(
                    &all_epochs,
                    &effects_of(&p.base, &c, &v),
                    &all_fit.winds,
                ));
            let value = all_fit.values.last().copied().unwrap_or(cand.nominal);
            let s = all_fit.sigmas.last().copied().unwrap_or(f64::INFINITY);
            (value, s, ratio, all_fit)
        };
        // the refit moves the effects selected earlier
        for f in found.iter_mut() {
            if let Some((_, v)) = free.iter().find(|(c, _)| c.id == f.id) {
                f.value = *v;
            }
        }
        let (all_c, all_v): (Vec<Candidate>, Vec<f64>) = free.iter().chain(&held).copied().unzip();
        let after_e = effects_of(&p.base, &all_c, &all_v);
        let after_rms = p.channel_rms(&after_e, &all_fit.winds, &all_epochs);
        let pick = |m: &[Option<f64>; NCH]| -> BTreeMap<String, f64> {
            cand.channels
                .iter()
                .filter_map(|&c| m[c.index()].map(|x| (c.name().to_string(), x)))
                .collect()
        };
        found.push(FoundEffect {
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
        });
        current_all = all_fit;
    }
    let selected: Vec<(Candidate, f64)> = free.iter().chain(&held).copied().collect();
    if found.is_empty() {
        notes.push("no candidate effect explains a significant part of the residual".into());
    }
    let sel_c: Vec<Candidate> = selected.iter().map(|s| s.0).collect();
    let sel_v: Vec<f64> = selected.iter().map(|s| s.1).collect();
    let final_e = effects_of(&p.base, &sel_c, &sel_v);
    let final_w = if selected.is_empty() {
        base.winds.clone()
    } else {
        current_all.winds.clone()
    };
    let rms_after = p.channel_rms(&final_e, &final_w, &all_epochs);

    // where: by segment and by flight condition
    let mut series = ResidualSeries::default();
    for k in 0..data.epochs.len() {
        let s = data.epochs[k].seg;
        let (rb, _) = p.residual(k, &nominal, &base.winds[s]);
        let (ra, cond) = p.residual(k, &final_e, &final_w[s]);
        series.t_s.push(data.epochs[k].t0);
        series.condition.push(cond);
        series.before.push(rb);
        series.after.push(ra);
    }
    let segments = (0..nseg)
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
                held_out: hold[s],
                wind_ned_mps: [final_w[s].x, final_w[s].y, final_w[s].z],
                rms_before: rms_map(&p.channel_rms(&nominal, &base.winds, &ep)),
                rms_after: rms_map(&p.channel_rms(&final_e, &final_w, &ep)),
            }
        })
        .collect();
    let conditions = condition_bins(&series);
    Ok(Diagnosis {
        effects: found,
        residual_rms_before: rms_map(&rms_before),
        residual_rms_after: rms_map(&rms_after),
        raw_rms_before: rms_map(&p.raw_rms(&nominal, &base.winds, &all_epochs)),
        raw_rms_after: rms_map(&p.raw_rms(&final_e, &final_w, &all_epochs)),
        candidates: results,
        segments,
        conditions,
        notes,
        series,
    })
}
