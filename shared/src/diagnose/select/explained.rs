//! Candidates that sensor offsets too small to name explain: not named.
//!
//! At one flight condition (the test bed's calm S-turns: one airspeed, one throttle, the
//! AoA within 0.2 deg all flight) an aerodynamic effect's signature is a near-constant
//! offset of its channels. A drag scale of 0.57 or 0.88, a mass scale of 1.48 or an elevator
//! lift of -2 then fit what an x accelerometer offset of a few hundredths of m/s^2 fits,
//! and the flight cannot tell them apart. Such offsets differ from flight to flight (an
//! IMU's turn-on bias, an AHRS's alignment) while the airframe does not, and one below the
//! sensor effect's resolution is one the diagnosis does not name: so neither is an
//! aerodynamic effect that it explains.
//!
//! The round's sensor candidates (not aerodynamic, judged on all channels) that are clear
//! by the BIC and sigma tests but below their resolution are the offsets. The round's best
//! aerodynamic candidate is not named ([`ExplainedBy`] in its result, and a note), and the
//! next is tried, when
//! - beside the offsets (put in the model with the current effects) it no longer passes;
//!   or
//! - the flight cannot tell it from one of them: the offset's signature correlates with
//!   its own by at least [`RIVAL_CORRELATION`] (the segments' winds profiled out), its
//!   held-out gain on all channels is at least [`OFFSET_GAIN_SHARE`] of the candidate's,
//!   and the candidate's training BIC leads its by less than [`RIVAL_BIC_LEAD`] (a rival's
//!   tests). On the Rascal's calm S-turns a mass scale still passes beside an x offset of
//!   0.014 m/s^2, whose signature it shares (correlation 0.995) and whose held-out gain
//!   is 96 % of its own.
//!
//! An effect of its own passes both: a lift scale of 0.9 in slow flight (AoA 0-13 deg)
//! beside an x offset of 0.037 m/s^2 (whose BIC it leads by 287).

use super::*;

/// An offset the flight cannot tell a candidate from explains at least this share of the
/// candidate's held-out gain on all channels.
pub const OFFSET_GAIN_SHARE: f64 = 0.9;

impl Selection<'_, '_> {
    /// Drops from the front of `passing` (best first) the aerodynamic candidates that the
    /// round's sensor offsets too small to name explain, recording them in their results;
    /// stops at the first candidate that is not dropped.
    pub(super) fn drop_explained(
        &mut self,
        round: usize,
        passing: &mut Vec<(usize, f64, Fit, Candidate)>,
        selected: &[(Candidate, f64)],
    ) {
        let offsets = self.small_offsets(round);
        if offsets.is_empty() || !passing.first().is_some_and(|t| t.3.aerodynamic) {
            return;
        }
        let saved = self.free.clone();
        self.free.extend(offsets.iter().copied());
        let cur = self.current(self.p, true);
        while let Some((idx, _, _, cand)) = passing.first() {
            if !cand.aerodynamic {
                break;
            }
            let trial = self.try_candidate(self.p, &cur, cand, round);
            let confounded_with = self.confounded_offset(round, cand, &offsets, selected);
            if trial.ok && confounded_with.is_none() {
                break;
            }
            self.results[*idx].explained_by = Some(ExplainedBy {
                offsets: offsets
                    .iter()
                    .map(|(c, v)| (c.id.to_string(), *v, c.min_effect))
                    .collect(),
                value: trial.result.value,
                holdout_gain: trial.result.holdout_gain,
                delta_bic: trial.result.delta_bic,
                confounded_with,
            });
            passing.remove(0);
        }
        self.free = saved;
    }

    /// The offset of `offsets` the flight cannot tell `cand` from (the module's second
    /// test), the most correlated, with the correlation; `selected` the model before the
    /// round.
    fn confounded_offset(
        &self,
        round: usize,
        cand: &Candidate,
        offsets: &[(Candidate, f64)],
        selected: &[(Candidate, f64)],
    ) -> Option<(String, f64)> {
        let w = self.result(round, cand.id)?;
        let close: Vec<_> = offsets
            .iter()
            .filter_map(|(c, _)| self.result(round, c.id).map(|r| (c, r)))
            .filter(|(_, r)| {
                r.holdout_gain_total >= OFFSET_GAIN_SHARE * w.holdout_gain_total
                    && r.delta_bic - w.delta_bic < RIVAL_BIC_LEAD
            })
            .collect();
        self.correlations(self.p, selected, (cand, w.value), close)
            .into_iter()
            .filter(|(_, _, corr)| *corr >= RIVAL_CORRELATION)
            .max_by(|a, b| a.2.total_cmp(&b.2))
            .map(|(c, _, corr)| (c.id.to_string(), corr))
    }

    /// The round's sensor candidates judged on all channels that are clear by the BIC and
    /// sigma tests but below their resolution, with their fitted values.
    fn small_offsets(&self, round: usize) -> Vec<(Candidate, f64)> {
        self.cands
            .iter()
            .filter(|c| !c.aerodynamic && !c.gnss_only)
            .filter_map(|c| {
                let r = self.result(round, c.id)?;
                let d = (r.value - c.nominal).abs();
                (r.delta_bic < -MIN_BIC_DROP && d >= MIN_Z * r.sigma && d < c.min_effect)
                    .then_some((*c, r.value))
            })
            .collect()
    }
}

/// A held-out gain over another's (0 when the other is not a gain: a named effect's is
/// always one).
pub(super) fn gain_ratio(gain: f64, over: f64) -> f64 {
    if over > 0.0 {
        gain / over
    } else {
        0.0
    }
}

/// The diagnosis's notes on the candidates a sensor offset explained.
pub(super) fn explained_notes(results: &[CandidateResult]) -> Vec<String> {
    results
        .iter()
        .filter_map(|r| {
            let e = r.explained_by.as_ref()?;
            let offsets: Vec<String> = e
                .offsets
                .iter()
                .map(|(id, v, res)| format!("{id} = {v:.4} (resolution {res})"))
                .collect();
            Some(format!(
                "round {}: {} = {:.4} passed but is not named: {}sensor offsets too small to name ({}) explain the same residual at this flight's conditions (beside them its held-out gain is {:.1} %, its BIC {:+.1}); a flight over a wider range of them would tell them apart",
                r.round + 1,
                r.id,
                r.value,
                e.confounded_with.as_ref().map_or(String::new(), |(id, c)| {
                    format!("the flight cannot tell it from {id} (signatures correlated {c:.3}); ")
                }),
                offsets.join(", "),
                100.0 * e.holdout_gain,
                e.delta_bic
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::effects::EffectSetting;
    use crate::sim::{wind::Turbulence, Scenario, SimOptions, Simulation};

    /// `wenz2016` in still air (circles at one airspeed) with an x accelerometer bias of
    /// 0.03 m/s^2, below its resolution: a lift scale of about 0.88 fits the same `acc_x`
    /// offset. Alone, the lift scale is named; beside the bias it passes the tests but is
    /// not named, and its result says which offset explains it.
    #[test]
    fn an_effect_a_sensor_offset_too_small_to_name_explains_is_not_named() {
        let mut sc = Scenario::load("wenz2016").expect("built-in scenario");
        sc.wind.turbulence = Turbulence::None;
        let options = SimOptions {
            seed: Some(5),
            duration_s: Some(300.0),
            effects: vec![EffectSetting::parse("accel_bias_x=0.03").expect("effect")],
            ..Default::default()
        };
        let rows: Vec<Row> = Simulation::new(&sc, &options).expect("sim").collect();
        let ac = Aircraft::load(&sc.aircraft).expect("aircraft");
        let run = |only: &[&str]| {
            let options = DiagnoseOptions {
                only: Some(only.iter().map(|s| s.to_string()).collect()),
                max_effects: 1,
                ..Default::default()
            };
            diagnose(&rows, Some(&ac), &options).expect("diagnosis")
        };
        let alone = run(&["lift_scale"]);
        let named: Vec<&str> = alone.effects.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(named, ["lift_scale"], "{:?}", alone.candidates);
        let both = run(&["lift_scale", "accel_bias_x"]);
        assert!(
            both.effects.is_empty(),
            "{:?} {:?}",
            both.effects,
            both.candidates
        );
        let lift = both
            .candidates
            .iter()
            .find(|c| c.id == "lift_scale")
            .expect("lift_scale tried");
        let why = lift.explained_by.as_ref().expect("explained");
        assert_eq!(why.offsets.len(), 1, "{why:?}");
        let (id, value, _) = &why.offsets[0];
        assert_eq!(id, "accel_bias_x");
        assert!((value - 0.03).abs() < 0.005, "{why:?}");
        assert!(why.holdout_gain < MIN_HOLDOUT_GAIN || why.delta_bic >= -MIN_BIC_DROP);
        assert!(both.notes.iter().any(|n| n.contains("lift_scale")));
    }
}
