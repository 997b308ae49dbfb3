//! What a diagnosis reports: effects found, candidates tried, segment and condition statistics, residual series.

use super::*;

pub(super) fn rms_map(v: &[Option<f64>; NCH]) -> BTreeMap<String, f64> {
    CHANNELS
        .iter()
        .zip(v)
        .filter_map(|(c, x)| x.map(|x| (c.to_string(), x)))
        .collect()
}

/// An effect the diagnosis names.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoundEffect {
    /// Catalog ID.
    pub id: String,
    /// Fitted value (the effect's VALUE).
    pub value: f64,
    /// Standard deviation of the value (inflated for the residuals' autocorrelation).
    pub sigma: f64,
    /// Channels it shows in.
    pub channels: Vec<String>,
    /// Residual RMS on those channels before it was added.
    pub rms_before: BTreeMap<String, f64>,
    /// Residual RMS on those channels after.
    pub rms_after: BTreeMap<String, f64>,
    /// When the effect starts during the flight: its onset, s (`value` is its value from
    /// then on; before, it is nominal). `None`: present throughout.
    pub onset_s: Option<f64>,
    /// The onsets about as likely as `onset_s` (a likelihood ratio within 4: about 2
    /// sigma), s.
    pub onset_range_s: Option<(f64, f64)>,
    /// Effects that explain this flight about as well (confounded with this one here).
    pub rivals: Vec<Rival>,
}

/// An effect the flight can hardly tell from the one named: a candidate of the same round,
/// clear on its own, whose signature correlates with the named one's by at least
/// [`RIVAL_CORRELATION`] (the segments' winds profiled out), whose BIC the named one's
/// leads by less than [`RIVAL_BIC_LEAD`], and not named in a later round.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rival {
    /// Catalog ID.
    pub id: String,
    /// Its value fitted in place of the named effect.
    pub value: f64,
    /// Its standard deviation.
    pub sigma: f64,
    /// The correlation of its signature with the named effect's on this flight.
    pub correlation: f64,
    /// Its held-out gain on all channels over the named effect's (1: as good).
    pub holdout_gain_ratio: f64,
    /// Its training BIC minus the named effect's (positive: the named one is preferred).
    pub delta_bic_vs_named: f64,
    /// What in a flight tells the two apart (the catalog's telltales of both).
    pub separated_by: String,
    /// The flight condition that tells them apart and its range on this flight (5 % and
    /// 95 % quantiles of the epochs): a flight over a wider range separates them.
    pub condition_range: Option<(String, f64, f64)>,
}

/// One candidate's result in one round.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateResult {
    /// Round (0-based).
    pub round: usize,
    /// Catalog ID.
    pub id: String,
    /// Fitted value.
    pub value: f64,
    /// Its standard deviation.
    pub sigma: f64,
    /// Fractional fall of the held-out weighted sum of squares on the effect's channels.
    pub holdout_gain: f64,
    /// The same on all channels (ranks the candidates accepted in a round).
    pub holdout_gain_total: f64,
    /// Change of the training BIC (negative: better).
    pub delta_bic: f64,
    /// Accepted in this round.
    pub accepted: bool,
    /// Passed the tests but not named: sensor offsets below their resolution explain the
    /// same residual (`select/explained.rs`).
    pub explained_by: Option<ExplainedBy>,
}

/// The sensor offsets too small to name (each below its resolution, [`min_effect`], but
/// clear by the BIC and sigma tests) beside which a candidate no longer passes, or one of
/// which the flight cannot tell it from: it is not named. At one flight condition an aerodynamic effect's signature is a near-constant
/// offset of a channel, so a drag scale of 0.88 and an x accelerometer offset of a few
/// hundredths of m/s^2 fit alike.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExplainedBy {
    /// The offsets fitted beside it: catalog ID, value, resolution.
    pub offsets: Vec<(String, f64, f64)>,
    /// The candidate's value fitted beside them.
    pub value: f64,
    /// Its held-out gain on its channels beside them.
    pub holdout_gain: f64,
    /// Its change of the training BIC beside them.
    pub delta_bic: f64,
    /// The offset the flight cannot tell it from, if one is (a rival's tests: its
    /// signature correlated by at least [`RIVAL_CORRELATION`], its held-out gain at least
    /// 90 % of the candidate's, its BIC within [`RIVAL_BIC_LEAD`]), and the correlation.
    pub confounded_with: Option<(String, f64)>,
}

/// Residual RMS of one time segment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentStats {
    /// Start and end of the segment, s.
    pub t_s: (f64, f64),
    /// Held out (not used to fit the effects).
    pub held_out: bool,
    /// Fitted wind, NED, m/s.
    pub wind_ned_mps: [f64; 3],
    /// RMS per channel before.
    pub rms_before: BTreeMap<String, f64>,
    /// RMS per channel after.
    pub rms_after: BTreeMap<String, f64>,
}

/// Residual RMS in one bin of a flight condition.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConditionBin {
    /// Condition name (`alpha_deg`, `airspeed_mps`, ...).
    pub condition: String,
    /// Bin range.
    pub range: (f64, f64),
    /// Epochs in the bin.
    pub count: usize,
    /// RMS per channel before.
    pub rms_before: BTreeMap<String, f64>,
    /// RMS per channel after.
    pub rms_after: BTreeMap<String, f64>,
}

/// Residuals of every epoch, before and after, for plots.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ResidualSeries {
    /// Epoch times, s.
    pub t_s: Vec<f64>,
    /// Flight condition at each epoch (with the final model).
    pub condition: Vec<Condition>,
    /// Residuals before, per epoch, per channel (NaN: not available).
    pub before: Vec<[f64; NCH]>,
    /// After.
    pub after: Vec<[f64; NCH]>,
}

/// The result of a diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnosis {
    /// Effects named, in the order they were selected.
    pub effects: Vec<FoundEffect>,
    /// Residual RMS per channel (of 1-s means), nominal model (winds fitted).
    pub residual_rms_before: BTreeMap<String, f64>,
    /// Residual RMS per channel (of 1-s means), with the effects.
    pub residual_rms_after: BTreeMap<String, f64>,
    /// RMS of the raw residuals (every epoch), nominal model.
    pub raw_rms_before: BTreeMap<String, f64>,
    /// RMS of the raw residuals, with the effects.
    pub raw_rms_after: BTreeMap<String, f64>,
    /// Every candidate fitted, per round.
    pub candidates: Vec<CandidateResult>,
    /// Residual RMS by time segment.
    pub segments: Vec<SegmentStats>,
    /// Residual RMS by flight condition.
    pub conditions: Vec<ConditionBin>,
    /// What could not be tested, and why.
    pub notes: Vec<String>,
    /// Residual series (not serialised into the JSON report).
    #[serde(skip)]
    pub series: ResidualSeries,
}

pub(super) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

type Getter = fn(&Condition) -> f64;

/// The flight conditions by name (the names of [`Condition`]'s fields).
const CONDITIONS: [(&str, Getter); 6] = [
    ("alpha_deg", |c| c.alpha_deg),
    ("airspeed_mps", |c| c.airspeed_mps),
    ("bank_deg", |c| c.bank_deg),
    ("pitch_rate_dps", |c| c.pitch_rate_dps),
    ("elevator_deg", |c| c.elevator_deg),
    ("throttle", |c| c.throttle),
];

/// What tells two effects apart: the catalog's telltales of both.
pub(super) fn separated_by(named: &str, rival: &str) -> String {
    let how = |id| {
        crate::catalog::effect(id)
            .map(|e| e.telltale.how)
            .filter(|h| !h.is_empty())
    };
    match (how(named), how(rival)) {
        (Some(a), Some(b)) => format!("{named}: {a}; {rival}: {b}"),
        (Some(a), None) => format!("{named}: {a}"),
        (None, Some(b)) => format!("{rival}: {b}"),
        (None, None) => "no telltale catalogued for either".into(),
    }
}

/// The condition that tells two effects apart (the named one's telltale's, else the
/// rival's) and its 5 % and 95 % quantiles on the flight.
pub(super) fn condition_range(
    named: &str,
    rival: &str,
    s: &ResidualSeries,
) -> Option<(String, f64, f64)> {
    let cond = |id| crate::catalog::effect(id).and_then(|e| e.telltale.condition);
    let name = cond(named).or_else(|| cond(rival))?;
    let get = CONDITIONS.iter().find(|c| c.0 == name)?.1;
    let q = quantiles(s, get)?;
    Some((name.to_string(), q(0.05), q(0.95)))
}

/// The quantiles of a flight condition over the epochs where it is available (`None`:
/// fewer than 20).
fn quantiles(s: &ResidualSeries, get: Getter) -> Option<impl Fn(f64) -> f64> {
    let mut v: Vec<f64> = s
        .condition
        .iter()
        .map(get)
        .filter(|x| x.is_finite())
        .collect();
    if v.len() < 20 {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(move |f: f64| v[((v.len() - 1) as f64 * f) as usize])
}

pub(super) fn condition_bins(s: &ResidualSeries) -> Vec<ConditionBin> {
    let mut out = Vec::new();
    for (name, get) in CONDITIONS {
        let Some(q) = quantiles(s, get) else {
            continue;
        };
        // quartile bins
        let edges = [q(0.0), q(0.25), q(0.5), q(0.75), q(1.0)];
        for b in 0..4 {
            let (lo, hi) = (edges[b], edges[b + 1]);
            let idx: Vec<usize> = (0..s.condition.len())
                .filter(|&k| {
                    let v = get(&s.condition[k]);
                    v >= lo && (v < hi || (b == 3 && v <= hi))
                })
                .collect();
            let rms = |rs: &Vec<[f64; NCH]>| -> BTreeMap<String, f64> {
                let mut m = BTreeMap::new();
                for (c, ch) in CHANNELS.iter().enumerate() {
                    let x: Vec<f64> = idx
                        .iter()
                        .map(|&k| rs[k][c])
                        .filter(|v| v.is_finite())
                        .collect();
                    if !x.is_empty() {
                        m.insert(
                            ch.to_string(),
                            (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt(),
                        );
                    }
                }
                m
            };
            out.push(ConditionBin {
                condition: name.to_string(),
                range: (lo, hi),
                count: idx.len(),
                rms_before: rms(&s.before),
                rms_after: rms(&s.after),
            });
        }
    }
    out
}

/// Residual RMS per channel of a model (an aircraft file with its corrections) on a flight,
/// winds fitted: the re-run that checks a corrected file.
pub fn residual_rms(
    rows: &[Row],
    aircraft: &Aircraft,
    options: &DiagnoseOptions,
) -> Result<BTreeMap<String, f64>, DiagnoseError> {
    let o = DiagnoseOptions {
        max_effects: 0,
        ..options.clone()
    };
    Ok(diagnose(rows, Some(aircraft), &o)?.residual_rms_before)
}
