//! `ground diagnose`: the model-discrepancy workflow on a measured flight (the library does
//! the work: `airdata::diagnose`). Writes the corrected model, a Markdown report with PNG
//! plots, the JSON result and a Rerun recording (`diagnosis.rrd`) into `--out`.

use airdata::aircraft::Aircraft;
use airdata::diagnose::{diagnose_with_progress, DiagnoseOptions, Diagnosis, CHANNELS};
use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Arguments of `ground diagnose`.
#[derive(Debug, Clone, clap::Args)]
pub struct DiagnoseArgs {
    /// Measured flight: CSV v1 (plain or gzip), PX4 ULog or ArduPilot DataFlash.
    #[arg(long)]
    pub log: PathBuf,
    /// Aircraft model: built-in name or file (default: the log's `aircraft` metadata).
    #[arg(long, conflicts_with = "reference_log")]
    pub aircraft: Option<String>,
    /// A reference flight of the same airframe (ideally manoeuvres in calm air): a model of
    /// its forces is identified from it (`ground identify`), written into `--out` and used
    /// as the aircraft model.
    #[arg(long)]
    pub reference_log: Option<PathBuf>,
    /// Output folder: corrected model, report, plots, JSON.
    #[arg(long, default_value = "diagnosis")]
    pub out: PathBuf,
    /// What to print.
    #[arg(long, value_enum, default_value = "table")]
    pub format: crate::eval_cmd::Format,
    /// At most this many effects.
    #[arg(long, default_value_t = 3)]
    pub max_effects: usize,
    /// Length of a wind segment, s.
    #[arg(long, default_value_t = 30.0)]
    pub segment_s: f64,
    /// Only these candidate effects (repeatable).
    #[arg(long = "candidate")]
    pub only: Vec<String>,
    /// Autopilot logs: full-scale aileron, elevator and rudder deflections, degrees
    /// (`20,25,25`), to map the logged control demands to surface angles; without them no
    /// surface is mapped (the logs carry no throws).
    #[arg(long = "surface-throws-deg")]
    pub surface_throws: Option<airdata::aplog::SurfaceThrows>,
}

/// The JSON result (`ground diagnose --format json`).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The diagnosis.
    #[serde(flatten)]
    pub diagnosis: Diagnosis,
    /// The corrected model file (None: no aircraft model, or nothing found).
    pub model_out: Option<PathBuf>,
    /// Aircraft the model started from.
    pub aircraft: Option<String>,
    /// The model identified from `--reference-log` (None: not given).
    pub reference: Option<crate::identify_cmd::IdentifyReport>,
    /// The estimators' accuracy against the log's truth with the nominal and with the
    /// corrected model (None: no truth in the log, no aircraft model or nothing found).
    pub accuracy: Option<AccuracyReport>,
}

/// One estimator's errors against truth (after 60 s of convergence).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Accuracy {
    /// AoA RMSE, deg.
    pub alpha_rmse_deg: Option<f64>,
    /// Sideslip RMSE, deg.
    pub beta_rmse_deg: Option<f64>,
    /// Airspeed RMSE, m/s.
    pub airspeed_rmse_mps: Option<f64>,
    /// Horizontal wind RMSE (north and east together), m/s.
    pub wind_horizontal_rmse_mps: Option<f64>,
}

/// The estimators' accuracy before and after the corrections, per estimator.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AccuracyReport {
    /// Nominal model, rows as measured.
    pub before: std::collections::BTreeMap<String, Accuracy>,
    /// Corrected aircraft file, rows with the corrected sensor model's effects taken out.
    pub after: std::collections::BTreeMap<String, Accuracy>,
}

/// Runs every estimator that can run on the rows with an aircraft file (its sensor
/// corrections taken out of the rows first) and compares with the rows' truth.
fn accuracy(
    rows: &[airdata::flightlog::Row],
    ac: &Aircraft,
) -> anyhow::Result<std::collections::BTreeMap<String, Accuracy>> {
    use airdata::estimators::{build_all, AircraftInfo};
    let e = ac
        .correction_effects()
        .map_err(|what| anyhow::anyhow!("aircraft '{}': {what}", ac.name))?;
    let rows = airdata::diagnose::correct_rows(rows, &e, ac.environment.rho_kgm3);
    let has_controls = rows
        .iter()
        .all(|r| r.elevator_rad.is_some() && r.throttle.is_some());
    let (mut ests, skipped) = build_all(&AircraftInfo::from_aircraft(ac), has_controls);
    let eval = airdata::eval::evaluate(
        &ac.name,
        rows.into_iter(),
        &mut ests,
        skipped,
        &airdata::eval::EvalOptions {
            convergence_s: 60.0,
            ..Default::default()
        },
        |_, _, _| {},
    );
    Ok(eval
        .estimators
        .into_iter()
        .map(|(name, r)| {
            let wind = match (r.wind_n_rmse_mps, r.wind_e_rmse_mps) {
                (Some(n), Some(e)) => Some((n * n + e * e).sqrt()),
                _ => None,
            };
            (
                name,
                Accuracy {
                    alpha_rmse_deg: r.alpha_rmse_deg,
                    beta_rmse_deg: r.beta_rmse_deg,
                    airspeed_rmse_mps: r.airspeed_rmse_mps,
                    wind_horizontal_rmse_mps: wind,
                },
            )
        })
        .collect())
}

/// Runs the diagnosis and writes its outputs.
pub fn run_diagnose(args: &DiagnoseArgs) -> anyhow::Result<Report> {
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_message(format!("reading {}", args.log.display()));
    let (rows, meta) = crate::identify_cmd::read_log(&args.log, args.surface_throws)?;
    // a file needs --aircraft: the log's metadata may name a built-in aircraft only (a
    // log must not make the tool read a file of its choosing)
    let (aircraft, reference) = match (&args.aircraft, &args.reference_log, &meta.aircraft) {
        (Some(n), _, _) => (
            Some(Aircraft::load(n).with_context(|| format!("aircraft '{n}'"))?),
            None,
        ),
        (None, Some(r), _) => {
            // (replacing an earlier run's)
            let file = args.out.join("identified.toml");
            let (mut report, ac) = crate::identify_cmd::identify_to_file(
                r,
                &file,
                args.segment_s,
                args.surface_throws,
            )?;
            // the model keeps the reference's mass: a different one in this log's metadata
            // is said (a real difference shows as a mass scale)
            if let Some(m) = meta
                .mass_kg
                .filter(|m| (m / ac.mass.mass_kg - 1.0).abs() > 0.005)
            {
                report.notes.push(format!(
                    "this log's metadata gives {m} kg, the reference's {} kg: the model keeps the reference's",
                    ac.mass.mass_kg
                ));
            }
            (Some(ac), Some(report))
        }
        (None, None, Some(n)) => (
            Some(Aircraft::builtin(n).with_context(|| {
                format!(
                    "the log's aircraft '{n}' is not a built-in one: give its file with --aircraft"
                )
            })?),
            None,
        ),
        (None, None, None) => (None, None),
    };
    let name = match &reference {
        Some(r) => Some(r.model_out.display().to_string()),
        None => args.aircraft.clone().or_else(|| meta.aircraft.clone()),
    };
    bar.set_message(format!("preparing {} rows", rows.len()));
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let options = DiagnoseOptions {
        segment_s: args.segment_s,
        max_effects: args.max_effects,
        only: (!args.only.is_empty()).then(|| args.only.clone()),
    };
    // a bar per round of candidates (on stderr, drawn only on a terminal)
    let style = indicatif::ProgressStyle::with_template(
        "{spinner} round {prefix}: [{bar:16}] {pos}/{len} candidates fitted, {msg}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner());
    let mut d = diagnose_with_progress(&rows, aircraft.as_ref(), &options, &|p| {
        if p.candidate == 0 {
            bar.set_style(style.clone());
            bar.set_prefix((p.round + 1).to_string());
            bar.set_length(p.candidates as u64);
        }
        bar.set_position(p.candidate as u64);
        bar.set_message(p.id);
    })?;
    bar.set_style(indicatif::ProgressStyle::default_spinner());
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // an effect that starts during the flight is not a property of the aircraft: the
    // corrected file takes the others, and reproduces the fit only without onsets
    let starting: Vec<String> = d
        .effects
        .iter()
        .filter(|f| f.onset_s.is_some())
        .map(|f| f.id.clone())
        .collect();
    for id in &starting {
        d.notes.push(format!(
            "{id} starts during the flight: it is not written into the corrected aircraft file"
        ));
    }
    let onsets = !starting.is_empty();
    let constant: Vec<_> = d.effects.iter().filter(|f| f.onset_s.is_none()).collect();
    let model_out = match (&aircraft, constant.is_empty()) {
        (Some(ac), false) => {
            let mut corrected = ac.clone();
            for f in &constant {
                let old = corrected.corrections.get(&f.id).copied();
                let v = compose_value(&f.id, old, f.value);
                corrected.corrections.insert(f.id.clone(), v);
            }
            corrected.description = format!(
                "{} + corrections found by ground diagnose on {}",
                ac.description,
                args.log.display()
            );
            let p = corrected_path(&args.out, &ac.name);
            std::fs::write(&p, corrected.to_toml())
                .with_context(|| format!("writing {}", p.display()))?;
            // re-run: the written file must give the residuals the fit reported
            let again = Aircraft::load(&p.to_string_lossy())?;
            let check = airdata::diagnose::residual_rms(&rows, &again, &options)?;
            for (ch, rms) in d.residual_rms_after.iter().filter(|_| !onsets) {
                if let Some(r) = check.get(ch) {
                    if (r - rms).abs() > 0.05 * rms.max(1e-6) + 1e-9 {
                        tracing::warn!(
                            channel = ch.as_str(),
                            fitted = rms,
                            from_file = r,
                            "the corrected file does not reproduce the fitted residual"
                        );
                    }
                }
            }
            Some((p, again))
        }
        _ => None,
    };
    // what the corrections are worth to the estimators, where the log has truth: the
    // nominal and the corrected model's runs side by side, and beside them the plots
    // (which need the diagnosis alone)
    let has_truth = rows.iter().filter(|r| r.truth.alpha_rad.is_some()).count() * 2 > rows.len();
    bar.set_message("running the estimators with the nominal and the corrected model; plotting");
    let (accuracy, plots) = std::thread::scope(|scope| {
        let plots = scope.spawn(|| {
            crate::plot::plot_residuals(&d, &args.out.join("residuals_time.png"), false)?;
            crate::plot::plot_residuals(&d, &args.out.join("residuals_condition.png"), true)?;
            anyhow::Ok(())
        });
        let accuracy = match (&aircraft, &model_out, has_truth) {
            (Some(ac), Some((_, corrected)), true) => {
                let before = scope.spawn(|| accuracy(&rows, ac));
                let after = accuracy(&rows, corrected);
                Some((joined(before), after))
            }
            _ => None,
        };
        (accuracy, joined(plots))
    });
    plots?;
    let accuracy = match accuracy {
        Some((before, after)) => Some(AccuracyReport {
            before: before?,
            after: after?,
        }),
        None => None,
    };
    bar.finish_and_clear();
    let report = Report {
        diagnosis: d,
        model_out: model_out.map(|m| m.0),
        aircraft: name,
        reference,
        accuracy,
    };
    std::fs::write(
        args.out.join("diagnosis.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    let md = markdown(&report, &args.log);
    std::fs::write(args.out.join("report.md"), &md)?;
    crate::record::record_diagnosis(&report.diagnosis, &md, &args.out.join("diagnosis.rrd"))?;
    Ok(report)
}

/// The result of a scoped thread (a panic in it is an error naming it, not a second panic).
fn joined<T>(h: std::thread::ScopedJoinHandle<'_, anyhow::Result<T>>) -> anyhow::Result<T> {
    h.join()
        .map_err(|_| anyhow::anyhow!("a report thread panicked"))?
}

/// Where the corrected model goes: in `out`, whatever the aircraft's name holds (a name is
/// the file's own content, so `..`, `/` and other characters become `_`).
fn corrected_path(out: &Path, name: &str) -> std::path::PathBuf {
    let safe: String = name
        .chars()
        .map(|c| match c {
            'a'..='z' | 'A'..='Z' | '0'..='9' | '-' | '_' => c,
            _ => '_',
        })
        .collect();
    out.join(format!("{safe}_corrected.toml"))
}

/// A correction already in the file (or the nominal value), composed with a newly found
/// effect as the catalog says (as `Effects::compose` does).
fn compose_value(id: &str, old: Option<f64>, new: f64) -> f64 {
    match airdata::catalog::effect(id) {
        Some(e) => e.compose.apply(old.unwrap_or(e.nominal), new),
        None => new,
    }
}

/// One line per rival of a found effect: it explains the flight about as well, what tells
/// them apart and the range of that condition on this flight.
fn rival_lines(f: &airdata::diagnose::FoundEffect) -> Vec<String> {
    f.rivals
        .iter()
        .map(|r| {
            let range = r.condition_range.as_ref().map_or(String::new(), |(c, a, b)| {
                format!(
                    "; here {c} spans {a:.1} to {b:.1}: a flight over a wider range of it separates them"
                )
            });
            format!(
                "hard to tell from {} = {:.5} +- {:.5} on this flight (signatures correlated {:.3}; held-out gain {:.0} % of it, BIC {:+.1}); {}{range}",
                r.id,
                r.value,
                r.sigma,
                r.correlation,
                100.0 * r.holdout_gain_ratio,
                r.delta_bic_vs_named,
                r.separated_by
            )
        })
        .collect()
}

/// " from T s (A-B s)" for an effect that starts during the flight, else "".
fn onset_text(f: &airdata::diagnose::FoundEffect) -> String {
    match (f.onset_s, f.onset_range_s) {
        (Some(t), Some((a, b))) => format!(" from {t:.1} s ({a:.1}-{b:.1} s)"),
        (Some(t), None) => format!(" from {t:.1} s"),
        _ => String::new(),
    }
}

fn fmt_map(m: &std::collections::BTreeMap<String, f64>) -> String {
    m.iter()
        .map(|(k, v)| format!("{k} {v:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The table `ground diagnose` prints.
pub fn format_table(r: &Report) -> String {
    let d = &r.diagnosis;
    let mut s = String::new();
    if let Some(id) = &r.reference {
        let _ = writeln!(
            s,
            "model identified from the reference flight {}: {}",
            id.log.display(),
            id.model_out.display()
        );
    }
    let _ = writeln!(s, "residual RMS per channel (before -> after):");
    for ch in CHANNELS {
        if let Some(b) = d.residual_rms_before.get(ch) {
            let a = d.residual_rms_after.get(ch).copied().unwrap_or(f64::NAN);
            let _ = writeln!(s, "  {ch:<8} {b:>9.4} -> {a:>9.4}");
        }
    }
    if d.effects.is_empty() {
        let _ = writeln!(s, "no significant missing effect found");
    }
    for (k, f) in d.effects.iter().enumerate() {
        let _ = writeln!(
            s,
            "{}. {} = {:.5} +- {:.5}{}  (channels {}; RMS {} -> {})",
            k + 1,
            f.id,
            f.value,
            f.sigma,
            onset_text(f),
            f.channels.join(" "),
            fmt_map(&f.rms_before),
            fmt_map(&f.rms_after)
        );
        for line in rival_lines(f) {
            let _ = writeln!(s, "   {line}");
        }
    }
    for n in &d.notes {
        let _ = writeln!(s, "note: {n}");
    }
    if let Some(p) = &r.model_out {
        let _ = writeln!(s, "corrected model: {}", p.display());
    }
    if let Some(a) = &r.accuracy {
        let _ = writeln!(
            s,
            "estimators against truth, nominal -> corrected model (RMSE: AoA deg, sideslip deg, airspeed m/s, horizontal wind m/s):"
        );
        for line in accuracy_lines(a) {
            let _ = writeln!(s, "  {line}");
        }
    }
    s
}

fn accuracy_lines(a: &AccuracyReport) -> Vec<String> {
    let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
    a.before
        .iter()
        .map(|(name, b)| {
            let after = a.after.get(name).cloned().unwrap_or_default();
            format!(
                "{name:<18} AoA {} -> {}  sideslip {} -> {}  airspeed {} -> {}  wind {} -> {}",
                f(b.alpha_rmse_deg),
                f(after.alpha_rmse_deg),
                f(b.beta_rmse_deg),
                f(after.beta_rmse_deg),
                f(b.airspeed_rmse_mps),
                f(after.airspeed_rmse_mps),
                f(b.wind_horizontal_rmse_mps),
                f(after.wind_horizontal_rmse_mps)
            )
        })
        .collect()
}

fn markdown(r: &Report, log: &Path) -> String {
    let d = &r.diagnosis;
    let mut s = String::new();
    let _ = writeln!(s, "# Model discrepancy: {}\n", log.display());
    let _ = writeln!(
        s,
        "Model: {}. Winds fitted per segment; effects fitted on the even segments and judged on the odd (held-out) ones.\n",
        r.aircraft.as_deref().unwrap_or("none (sensor effects only)")
    );
    if let Some(id) = &r.reference {
        let _ = writeln!(
            s,
            "The model's forces were identified from the reference flight `{}` (`ground identify`); the diagnosis names what differs between the two flights.\n",
            id.log.display()
        );
    }
    let _ = writeln!(s, "## Effects found\n");
    if d.effects.is_empty() {
        let _ = writeln!(
            s,
            "None: no candidate explains a significant part of the residual.\n"
        );
    } else {
        let _ = writeln!(s, "| # | effect | value | sigma | from | channels | RMS before | RMS after |\n|---|---|---|---|---|---|---|---|");
        for (k, f) in d.effects.iter().enumerate() {
            let _ = writeln!(
                s,
                "| {} | `{}` | {:.5} | {:.5} | {} | {} | {} | {} |",
                k + 1,
                f.id,
                f.value,
                f.sigma,
                f.onset_s
                    .map_or("start".to_string(), |t| format!("{t:.1} s")),
                f.channels.join(", "),
                fmt_map(&f.rms_before),
                fmt_map(&f.rms_after)
            );
        }
        let _ = writeln!(s);
        for f in &d.effects {
            for line in rival_lines(f) {
                let _ = writeln!(s, "- `{}`: {line}", f.id);
            }
        }
        let _ = writeln!(s);
    }
    if let Some(p) = &r.model_out {
        let _ = writeln!(s, "Corrected model: `{}`\n", p.display());
    }
    if let Some(a) = &r.accuracy {
        let _ = writeln!(s, "## Estimators against truth, nominal -> corrected model\n\nRMSE after 60 s; the corrected run uses the corrected aircraft file and the rows with the found sensor effects taken out.\n\n```");
        for line in accuracy_lines(a) {
            let _ = writeln!(s, "{line}");
        }
        let _ = writeln!(s, "```\n");
    }
    let _ = writeln!(
        s,
        "## Residual RMS per channel\n\n| channel | before | after |\n|---|---|---|"
    );
    for ch in CHANNELS {
        if let Some(b) = d.residual_rms_before.get(ch) {
            let a = d.residual_rms_after.get(ch).copied().unwrap_or(f64::NAN);
            let _ = writeln!(s, "| {ch} | {b:.4} | {a:.4} |");
        }
    }
    let _ = writeln!(s, "\n![residuals over time](residuals_time.png)\n\n![residuals against the flight condition](residuals_condition.png)\n");
    let _ = writeln!(s, "## By time segment\n\n| t (s) | held out | wind N E D (m/s) | RMS before | RMS after |\n|---|---|---|---|---|");
    for g in &d.segments {
        let _ = writeln!(
            s,
            "| {:.0}-{:.0} | {} | {:.2} {:.2} {:.2} | {} | {} |",
            g.t_s.0,
            g.t_s.1,
            if g.held_out { "yes" } else { "" },
            g.wind_ned_mps[0],
            g.wind_ned_mps[1],
            g.wind_ned_mps[2],
            fmt_map(&g.rms_before),
            fmt_map(&g.rms_after)
        );
    }
    let _ = writeln!(s, "\n## By flight condition (quartiles)\n\n| condition | range | epochs | RMS before | RMS after |\n|---|---|---|---|---|");
    for b in &d.conditions {
        let _ = writeln!(
            s,
            "| {} | {:.2} to {:.2} | {} | {} | {} |",
            b.condition,
            b.range.0,
            b.range.1,
            b.count,
            fmt_map(&b.rms_before),
            fmt_map(&b.rms_after)
        );
    }
    let _ = writeln!(s, "\n## Every candidate\n\n| round | effect | value | sigma | held-out gain | delta BIC | accepted |\n|---|---|---|---|---|---|---|");
    for c in &d.candidates {
        let _ = writeln!(
            s,
            "| {} | `{}` | {:.5} | {:.5} | {:.4} | {:.1} | {} |",
            c.round,
            c.id,
            c.value,
            c.sigma,
            c.holdout_gain,
            c.delta_bic,
            if c.accepted { "yes" } else { "" }
        );
    }
    for n in &d.notes {
        let _ = writeln!(s, "\nNote: {n}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_corrected_model_stays_in_the_output_folder_whatever_its_name() {
        let out = Path::new("/tmp/diagnosis");
        for name in ["../../etc/evil", "/abs/path", "a b", "x8"] {
            let p = corrected_path(out, name);
            assert_eq!(p.parent(), Some(out), "{name}: {p:?}");
            assert!(!p.to_string_lossy().contains(".."), "{p:?}");
        }
        assert_eq!(corrected_path(out, "x8"), out.join("x8_corrected.toml"));
    }
}
