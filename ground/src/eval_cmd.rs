//! `ground eval`: every applicable estimator over a flight log, with error statistics
//! against truth where the log has it.

use airdata::aircraft::Aircraft;
use airdata::estimators::{build_for, AircraftInfo, Channels, Estimate, ESTIMATOR_NAMES};
use airdata::eval::{evaluate, EvalOptions, Evaluation};
use airdata::flightlog::{AnyLog, ReaderOptions, Row};
use anyhow::Context;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Human-readable table.
    Table,
    /// JSON with the documented shape.
    Json,
}

/// Arguments of `ground eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Flight log: CSV v1 (plain or gzip), PX4 ULog or ArduPilot DataFlash (told apart by
    /// content).
    #[arg(long)]
    pub log: PathBuf,
    /// Aircraft name or file (default: the log's `aircraft` metadata, if it names a known set).
    #[arg(long)]
    pub aircraft: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value = "table")]
    pub format: Format,
    /// Errors are counted from this time on, s.
    #[arg(long, default_value_t = 60.0)]
    pub convergence: f64,
    /// Write the time series (estimates and truth) to this CSV file.
    #[arg(long)]
    pub series_csv: Option<PathBuf>,
    /// Draw AoA, sideslip, airspeed and wind against truth to this PNG file.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Only these estimators (repeatable).
    #[arg(long = "estimator")]
    pub only: Vec<String>,
    /// Autopilot logs: full-scale aileron, elevator and rudder deflections, degrees
    /// (`20,25,25`), to map the logged control demands to surface angles; without them no
    /// surface is mapped (the logs carry no throws).
    #[arg(long = "surface-throws-deg")]
    pub surface_throws: Option<airdata::aplog::SurfaceThrows>,
}

/// Aircraft knowledge from the arguments or the log's metadata.
pub fn aircraft_info(
    aircraft: Option<&str>,
    meta: &airdata::flightlog::Metadata,
) -> anyhow::Result<AircraftInfo> {
    if let Some(a) = aircraft {
        let ac = Aircraft::load(a)?;
        return Ok(AircraftInfo::from_aircraft(&ac));
    }
    if let Some(ac) = meta.aircraft.as_deref().and_then(Aircraft::builtin) {
        let mut info = AircraftInfo::from_aircraft(&ac);
        // the log's own numbers win over the file's where given
        info.mass_kg = meta.mass_kg.or(info.mass_kg);
        info.wing_area_m2 = meta.wing_area_m2.or(info.wing_area_m2);
        info.rho_kgm3 = meta.rho_kgm3.unwrap_or(info.rho_kgm3);
        return Ok(info);
    }
    Ok(AircraftInfo::from_metadata(meta))
}

fn series_header(names: &[&str]) -> String {
    let mut h = String::from("t_s,true_alpha_deg,true_beta_deg,true_airspeed_mps,true_wind_n_mps,true_wind_e_mps,true_wind_d_mps");
    for n in names {
        for q in [
            "alpha_deg",
            "alpha_sigma_deg",
            "beta_deg",
            "airspeed_mps",
            "wind_n_mps",
            "wind_e_mps",
            "wind_d_mps",
            "gamma",
            "c_l0",
            "c_lalpha",
            "health",
        ] {
            let _ = write!(h, ",{n}_{q}");
        }
    }
    h
}

/// Truth AoA and sideslip (deg), airspeed, wind N/E/D: the quantities the series CSV and
/// the plot compare against, in their column and panel order.
fn truth_quantities(t: &airdata::flightlog::Truth) -> [Option<f64>; 6] {
    let w = t.wind_ned_mps;
    [
        t.alpha_rad.map(f64::to_degrees),
        t.beta_rad.map(f64::to_degrees),
        t.airspeed_mps,
        w.map(|w| w[0]),
        w.map(|w| w[1]),
        w.map(|w| w[2]),
    ]
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.5}")).unwrap_or_default()
}

/// Runs the evaluation; writes the series CSV if asked.
pub fn run_eval(args: &EvalArgs) -> anyhow::Result<Evaluation> {
    let options = ReaderOptions {
        keep: vec!["ref_wind_n_mps".into(), "ref_wind_e_mps".into()],
        surface_throws: args.surface_throws,
    };
    let reader = AnyLog::open(&args.log, options)?;
    let reference = (reader.extra_names().len() == 2).then_some((0, 1));
    for w in reader.warnings() {
        tracing::warn!("{w}");
    }
    let channels = Channels::of_log(|c| reader.has_column(c));
    let info = aircraft_info(args.aircraft.as_deref(), reader.metadata())?;
    let alpha_stall_rad = reader
        .metadata()
        .alpha_stall_rad
        .or_else(|| info.model.as_ref().map(|m| m.alpha_stall_rad));
    let mut notes = vec![match info.lift_k_per_m() {
        Some(k) => {
            format!("lift constant K = rho S / (2 m) = {k:.5} 1/m (mass and wing area known)")
        }
        None => {
            "lift constant K folded into the coefficients (no mass or wing area known)".to_string()
        }
    }];
    notes.push(match alpha_stall_rad {
        Some(a) => format!("stall angle {:.2} deg", a.to_degrees()),
        None => "stall angle unknown: no stall margin".to_string(),
    });
    let (mut ests, mut skipped) = build_for(&info, channels);
    if !args.only.is_empty() {
        ests.retain(|e| args.only.iter().any(|o| o == e.name()));
        skipped.retain(|k, _| args.only.contains(k));
        for o in &args.only {
            if !ests.iter().any(|e| e.name() == o) && !skipped.contains_key(o) {
                anyhow::bail!(
                    "unknown estimator '{o}' (known: {})",
                    ESTIMATOR_NAMES.join(", ")
                );
            }
        }
    }
    let names: Vec<&'static str> = ests.iter().map(|e| e.name()).collect();
    let mut series = match &args.series_csv {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create {}", p.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(w, "{}", series_header(&names))?;
            Some((
                w,
                String::new(),
                Vec::<Estimate>::with_capacity(names.len()),
            ))
        }
        None => None,
    };
    let mut read_error = None;
    let rows = reader.map_while(|r| match r {
        Ok(row) => Some(row),
        Err(e) => {
            read_error = Some(e);
            None
        }
    });
    let n_est = names.len();
    let mut write_error = None;
    // plot panels: AoA, SSA, airspeed, wind N, E, D; decimated to one sample per 0.2 s
    let titles = [
        "angle of attack (deg)",
        "sideslip (deg)",
        "airspeed (m/s)",
        "wind north (m/s)",
        "wind east (m/s)",
        "wind down (m/s)",
    ];
    let mut panels: Vec<crate::plot::Panel> = titles
        .iter()
        .map(|t| crate::plot::Panel {
            title: t.to_string(),
            truth: Vec::new(),
            estimates: names.iter().map(|n| (n.to_string(), Vec::new())).collect(),
        })
        .collect();
    let mut last_plot_t = f64::NEG_INFINITY;
    let want_plot = args.plot.is_some();
    let label = args.log.display().to_string();
    let eval = evaluate(
        &label,
        rows,
        &mut ests,
        skipped,
        &EvalOptions {
            convergence_s: args.convergence,
            reference_wind: reference,
            alpha_stall_rad,
        },
        |row: &Row, k, e: &Estimate| {
            if want_plot && (row.t_s - last_plot_t >= 0.2 || k > 0 && row.t_s == last_plot_t) {
                if k == 0 {
                    last_plot_t = row.t_s;
                    for (p, v) in panels.iter_mut().zip(truth_quantities(&row.truth)) {
                        if let Some(v) = v {
                            p.truth.push((row.t_s, v));
                        }
                    }
                }
                let w = e.wind_ned_mps();
                let vals = [
                    e.alpha_rad.value.to_degrees(),
                    e.beta_rad.value.to_degrees(),
                    e.airspeed_mps.value,
                    w[0],
                    w[1],
                    w[2],
                ];
                if e.airspeed_mps.value > 0.0 {
                    for (p, v) in panels.iter_mut().zip(vals) {
                        p.estimates[k].1.push((row.t_s, v));
                    }
                }
            }
            let Some((w, line, buf)) = series.as_mut() else {
                return;
            };
            buf.push(*e);
            if k + 1 < n_est {
                return;
            }
            line.clear();
            let _ = write!(line, "{}", row.t_s);
            for v in truth_quantities(&row.truth) {
                let _ = write!(line, ",{}", opt(v));
            }
            for e in buf.iter() {
                let wn = e.wind_ned_mps();
                let _ = write!(
                    line,
                    ",{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4},{},{},{},{:?}",
                    e.alpha_rad.value.to_degrees(),
                    e.alpha_rad.sigma.to_degrees(),
                    e.beta_rad.value.to_degrees(),
                    e.airspeed_mps.value,
                    wn[0],
                    wn[1],
                    wn[2],
                    opt(e.coefficients.gamma.map(|u| u.value)),
                    opt(e.coefficients.c_l0.map(|u| u.value)),
                    opt(e.coefficients.c_lalpha.map(|u| u.value)),
                    e.health
                );
            }
            buf.clear();
            if let Err(err) = writeln!(w, "{line}") {
                write_error.get_or_insert(err);
            }
        },
    );
    if let Some(e) = read_error {
        return Err(e.into());
    }
    let mut eval = eval;
    eval.notes = notes;
    if let Some(e) = write_error {
        return Err(e).context("cannot write the series CSV");
    }
    if let Some((mut w, _, _)) = series {
        w.flush()?;
    }
    if let Some(p) = &args.plot {
        crate::plot::plot_panels(p, &panels)?;
    }
    Ok(eval)
}

/// The evaluation as a table.
pub fn format_table(e: &Evaluation) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} ({} samples, errors after {:.0} s)",
        e.log, e.samples, e.convergence_s
    );
    let _ = writeln!(
        s,
        "{:<18} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}",
        "estimator",
        "AoA deg",
        "AoA max",
        "SSA deg",
        "SSA max",
        "Va m/s",
        "wN m/s",
        "wE m/s",
        "wD m/s",
        "gamma"
    );
    let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    for (name, r) in &e.estimators {
        let _ = writeln!(
            s,
            "{:<18} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}",
            name,
            f(r.alpha_rmse_deg),
            f(r.alpha_max_deg),
            f(r.beta_rmse_deg),
            f(r.beta_max_deg),
            f(r.airspeed_rmse_mps),
            f(r.wind_n_rmse_mps),
            f(r.wind_e_rmse_mps),
            f(r.wind_d_rmse_mps),
            f(r.final_values.gamma),
        );
    }
    for (name, why) in &e.skipped {
        let _ = writeln!(s, "{name:<18} skipped: {why}");
    }
    for n in &e.notes {
        let _ = writeln!(s, "note: {n}");
    }
    let _ = writeln!(s, "{}", airspeed_health_line(&e.airspeed_health));
    s
}

/// The pitot's health in one line: our monitor, the truth, PX4's checks.
fn airspeed_health_line(h: &airdata::eval::AirspeedHealthReport) -> String {
    let ours = match (h.failed_at_s, &h.reason) {
        (Some(t), Some(r)) => format!("failed at {t:.1} s ({r})"),
        _ => "never failed".to_string(),
    };
    let truth = match (&h.truth_state, h.truth_onset_s, h.detection_delay_s) {
        (Some(s), Some(t0), Some(d)) => {
            format!("; truth: {s} from {t0:.1} s, caught after {d:.1} s")
        }
        (Some(s), Some(t0), None) => format!("; truth: {s} from {t0:.1} s, not caught"),
        _ if h.false_alarm == Some(false) => "; truth: healthy".to_string(),
        _ => String::new(),
    };
    let px4 = match (h.px4_failed_at_s, &h.px4_check) {
        (Some(t), Some(c)) => format!("invalid at {t:.1} s ({c})"),
        _ => "valid".to_string(),
    };
    let alarm = if h.false_alarm == Some(true) {
        " FALSE ALARM"
    } else {
        ""
    };
    format!("airspeed health: our monitor {ours}{alarm}{truth}; PX4's default checks {px4}")
}

/// Convenience for tests: evaluate a log file with defaults.
pub fn eval_file(path: &Path, aircraft: Option<&str>) -> anyhow::Result<Evaluation> {
    run_eval(&EvalArgs {
        log: path.to_path_buf(),
        aircraft: aircraft.map(str::to_string),
        format: Format::Json,
        convergence: 60.0,
        series_csv: None,
        plot: None,
        only: Vec::new(),
        surface_throws: None,
    })
}
