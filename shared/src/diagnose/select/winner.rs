//! The round's winner: chosen among the passing candidates, its onset if it starts during
//! the flight, and named only if its value refitted on all the data is still at least its
//! resolution.

use super::*;

impl Selection<'_, '_> {
    /// Names the round's winner among `passing` (best first): accepted and refitted on all
    /// the data with the effects selected before, with its onset if it has one. A winner
    /// whose value so refitted falls below its resolution is not named (the model goes back
    /// to what it was, a note says why) and the next is tried: the training fit's value
    /// passed the test, the flight's does not (a pitot bias of -3.06 Pa on the training
    /// segments, -2.56 Pa on all, resolution 3 Pa, on a clean test-bed flight).
    pub(super) fn name_winner(
        &mut self,
        passing: &mut Vec<(usize, f64, Fit, Candidate)>,
        selected: &[(Candidate, f64)],
    ) -> Option<Candidate> {
        loop {
            let (idx, onset) = self.winner(passing, selected)?;
            let (result, _, ft, cand) = passing.remove(idx);
            let saved = (
                self.free.clone(),
                self.held.clone(),
                self.current_all.clone(),
                self.found.clone(),
            );
            // a rival named now explains more than the same residual
            for f in self.found.iter_mut() {
                f.rivals.retain(|r| r.id != cand.id);
            }
            self.accept(cand, &ft, selected);
            if let Some(scan) = &onset {
                self.apply_onset(self.found.len() - 1, scan);
            }
            let value = self.found.last().map_or(cand.nominal, |f| f.value);
            if (value - cand.nominal).abs() >= cand.min_effect {
                self.results[result].accepted = true;
                return Some(cand);
            }
            for pr in [self.p, self.pg] {
                pr.onsets.borrow_mut().retain(|o| o.id != cand.id);
            }
            (self.free, self.held, self.current_all, self.found) = saved;
            self.notes.push(format!(
                "{} = {:.4} passed on the training segments but is not named: refitted on all the data it is {value:.4}, less than its resolution {} from nominal",
                cand.id, self.results[result].value, cand.min_effect
            ));
        }
    }

    /// The round's winner among the passing candidates (by held-out gain, best first),
    /// with its onset if it starts during the flight ([`scan_onset`]). An effect that
    /// starts during the flight is judged as such: a candidate of the winner's problem
    /// whose held-out gain is at least half of the winner's wins instead when its step
    /// has a lower BIC than the winner's step, or than the winner's constant effect by
    /// more than [`MIN_BIC_DROP`] (a pitot scale that steps is taken for a constant pitot
    /// bias by a hair: both fit the steady legs alike; as steps, the scale's BIC is 6-14
    /// lower on `borup2016`).
    fn winner(
        &self,
        passing: &[(usize, f64, Fit, Candidate)],
        selected: &[(Candidate, f64)],
    ) -> Option<(usize, Option<OnsetScan>)> {
        let (_, top_gain, _, top) = passing.first()?;
        let q = if top.gnss_only { self.pg } else { self.p };
        let (c0, v0): (Vec<Candidate>, Vec<f64>) = selected.iter().copied().unzip();
        let without = effects_of(&q.base, &c0, &v0);
        let winds = &self.current_all.winds;
        let scan = |fit: &Fit, cand: &Candidate| {
            let value = fit.values.last().copied().unwrap_or(cand.nominal);
            let with = effects_of(&without, &[*cand], &[value]);
            scan_onset(q, &self.split.all_epochs, &without, &with, winds)
        };
        let Some(top_scan) = scan(&passing[0].2, top) else {
            return Some((0, None));
        };
        let (top_cost, top_starts) = top_scan.best_cost();
        let n_eff = top_scan.n_eff;
        let challenger = passing
            .iter()
            .enumerate()
            .take(4)
            .skip(1)
            .filter(|(_, t)| t.3.gnss_only == top.gnss_only && t.1 >= 0.5 * top_gain)
            .filter_map(|(k, t)| scan(&t.2, &t.3).filter(|s| s.starts()).map(|s| (k, s)))
            .map(|(k, s)| {
                let extra = if top_starts { 0.0 } else { n_eff.ln() };
                (k, n_eff * (s.cost / top_cost.max(1e-300)).ln() + extra, s)
            })
            // against the winner's step, a step of the same size is better when it costs
            // less; against its constant, by the BIC's margin
            .filter(|c| c.1 < if top_starts { 0.0 } else { -MIN_BIC_DROP })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        Some(match challenger {
            Some((k, _, s)) => (k, Some(s)),
            None => (0, top_starts.then_some(top_scan)),
        })
    }
}
