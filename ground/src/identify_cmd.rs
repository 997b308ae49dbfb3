//! `ground identify`: a baseline aircraft model identified from a reference flight
//! (`airdata::diagnose::identify`), written as an aircraft file; `ground diagnose
//! --reference-log` runs it before the diagnosis.

use airdata::aircraft::Aircraft;
use airdata::diagnose::{identify, Airframe, Identified, IdentifiedParameter, CHANNELS};
use airdata::flightlog::{AnyLog, ReaderOptions, Row};
use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Arguments of `ground identify`.
#[derive(Debug, Clone, clap::Args)]
pub struct IdentifyArgs {
    /// Reference flight: CSV v1 (plain or gzip), PX4 ULog or ArduPilot DataFlash, with the
    /// control inputs and the airframe's mass, wing area, span and chord in its metadata (or
    /// a built-in aircraft named there).
    #[arg(long)]
    pub log: PathBuf,
    /// The aircraft file to write.
    #[arg(long, default_value = "identified.toml")]
    pub out: PathBuf,
    /// What to print.
    #[arg(long, value_enum, default_value = "table")]
    pub format: crate::eval_cmd::Format,
    /// Length of a wind segment, s.
    #[arg(long, default_value_t = 30.0)]
    pub segment_s: f64,
    /// Autopilot logs: full-scale aileron, elevator and rudder deflections, degrees.
    #[arg(long = "surface-throws-deg")]
    pub surface_throws: Option<airdata::aplog::SurfaceThrows>,
}

/// What `ground identify` reports (its JSON), and the `reference` of a diagnosis.
#[derive(Debug, Clone, Serialize)]
pub struct IdentifyReport {
    /// The reference flight.
    pub log: PathBuf,
    /// The aircraft file written.
    pub model_out: PathBuf,
    /// The model's name.
    pub aircraft: String,
    /// The fitted coefficients.
    pub parameters: Vec<IdentifiedParameter>,
    /// RMS per channel of the 1-s means of the residuals with the identified model.
    pub residual_rms: std::collections::BTreeMap<String, f64>,
    /// The same with the starting regressions.
    pub residual_rms_start: std::collections::BTreeMap<String, f64>,
    /// GNSS epochs fitted.
    pub epochs: usize,
    /// What could not be used.
    pub notes: Vec<String>,
}

/// Reads a whole log: its rows and metadata.
pub(crate) fn read_log(
    path: &Path,
    surface_throws: Option<airdata::aplog::SurfaceThrows>,
) -> anyhow::Result<(Vec<Row>, airdata::flightlog::Metadata)> {
    let options = ReaderOptions {
        surface_throws,
        ..Default::default()
    };
    let mut reader = AnyLog::open(path, options)?;
    let meta = reader.metadata().clone();
    let mut rows = Vec::new();
    for row in reader.by_ref() {
        rows.push(row.with_context(|| format!("reading {}", path.display()))?);
    }
    Ok((rows, meta))
}

/// Identifies the model of the reference flight `log` and writes it to `out`; returns the
/// report and the model as read back from the file.
pub fn identify_to_file(
    log: &Path,
    out: &Path,
    segment_s: f64,
    surface_throws: Option<airdata::aplog::SurfaceThrows>,
) -> anyhow::Result<(IdentifyReport, Aircraft)> {
    let (rows, meta) = read_log(log, surface_throws)?;
    // the log may name a built-in aircraft for its geometry and mass (not a file: a log
    // must not make the tool read a file of its choosing)
    let named = meta.aircraft.as_deref().and_then(Aircraft::builtin);
    let airframe = Airframe::from_metadata(&meta, named.as_ref())
        .with_context(|| format!("identifying a model from {}", log.display()))?;
    let source = format!("identified by ground identify from {}", log.display());
    let id: Identified = identify(&rows, &airframe, segment_s, &source)
        .with_context(|| format!("identifying a model from {}", log.display()))?;
    // the file as a later diagnosis reads it, checked before it is written (read back by
    // its text: a path is never taken for a built-in name)
    let text = id.aircraft.to_toml();
    let again = Aircraft::from_toml(&text, &out.display().to_string())
        .with_context(|| format!("the model identified from {}", log.display()))?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(out, &text).with_context(|| format!("writing {}", out.display()))?;
    let rms = |r: &[Option<f64>]| {
        CHANNELS
            .iter()
            .zip(r)
            .filter_map(|(c, v)| v.map(|v| (c.to_string(), v)))
            .collect()
    };
    let report = IdentifyReport {
        log: log.to_path_buf(),
        model_out: out.to_path_buf(),
        aircraft: again.name.clone(),
        parameters: id.parameters,
        residual_rms: rms(&id.channel_rms),
        residual_rms_start: rms(&id.start_rms),
        epochs: id.epochs,
        notes: id.notes,
    };
    Ok((report, again))
}

/// `ground identify`.
pub fn run_identify(args: &IdentifyArgs) -> anyhow::Result<IdentifyReport> {
    Ok(identify_to_file(&args.log, &args.out, args.segment_s, args.surface_throws)?.0)
}

/// The human-readable table of an identification.
pub fn format_table(r: &IdentifyReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "model identified from {} ({} GNSS epochs): {}",
        r.log.display(),
        r.epochs,
        r.model_out.display()
    );
    let _ = writeln!(
        s,
        "{:<42} {:>12} {:>10}  prior",
        "coefficient", "value", "sigma"
    );
    for p in &r.parameters {
        let _ = writeln!(
            s,
            "{:<42} {:>12.5} {:>10.5}  {:.3} +- {:.3}{}",
            p.name,
            p.value,
            p.sigma,
            p.prior.0,
            p.prior.1,
            if p.identified {
                ""
            } else {
                "  (held by its prior: the flight does not tell it)"
            }
        );
    }
    let _ = writeln!(s, "residual RMS (1-s means), start -> identified:");
    for (c, v) in &r.residual_rms {
        let before = r.residual_rms_start.get(c).map_or(f64::NAN, |x| *x);
        let _ = writeln!(s, "  {c:<8} {before:>10.4} -> {v:.4}");
    }
    for n in &r.notes {
        let _ = writeln!(s, "note: {n}");
    }
    s
}
