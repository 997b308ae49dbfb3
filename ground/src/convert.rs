//! `ground convert`: any supported log (CSV v1, PX4 ULog, ArduPilot DataFlash) to CSV v1.

use airdata::flightlog::{AnyLog, ColumnSet, FlightLogWriter, ReaderOptions};
use anyhow::Context;
use serde::Serialize;
use std::io::{BufWriter, Write};
use std::path::Path;

/// The reference columns a conversion keeps when the log has them (the autopilot's wind).
pub const REFERENCE_COLUMNS: [&str; 2] = ["ref_wind_n_mps", "ref_wind_e_mps"];

/// What a conversion wrote.
#[derive(Debug, Clone, Serialize)]
pub struct Converted {
    /// Format of the input.
    pub format: &'static str,
    /// Rows written.
    pub rows: u64,
    /// Columns written besides the required ones.
    pub columns: Vec<String>,
    /// What the reader could not read or map.
    pub warnings: Vec<String>,
}

/// Converts `log` into the CSV v1 file `out` (not the input itself), the control demands
/// to surfaces with `surface_throws` if given. The output is written to `out.partial` and
/// renamed when complete, so a failed conversion leaves no half file.
pub fn convert(
    log: &Path,
    out: &Path,
    surface_throws: Option<airdata::aplog::SurfaceThrows>,
) -> anyhow::Result<Converted> {
    let same = std::fs::canonicalize(log)
        .ok()
        .zip(std::fs::canonicalize(out).ok());
    if same.is_some_and(|(a, b)| a == b) {
        anyhow::bail!("--out is the input log: {}", out.display());
    }
    let options = ReaderOptions {
        keep: REFERENCE_COLUMNS.iter().map(|s| s.to_string()).collect(),
        surface_throws,
    };
    let mut reader = AnyLog::open(log, options)?;
    let has = |c: &str| reader.has_column(c);
    let columns = ColumnSet {
        gnss: has("gnss_vn_mps"),
        pitot: has("pitot_mps"),
        baro: has("baro_pa"),
        temp: has("temp_k"),
        rho: has("rho_kgm3"),
        controls: airdata::estimators::Channels::of_log(has).controls,
        rpm: has("rpm"),
        truth: has("true_alpha_rad"),
        truth_ext: has("true_vn_mps"),
    };
    let extra = reader.extra_names().to_vec();
    let mut summary = Converted {
        format: reader.format().name(),
        rows: 0,
        columns: airdata::flightlog::COLUMN_NAMES[11..]
            .iter()
            .filter(|c| has(c))
            .map(|c| c.to_string())
            .chain(extra.iter().cloned())
            .collect(),
        warnings: reader.warnings().to_vec(),
    };
    let partial = out.with_extension("csv.partial");
    let file = std::fs::File::create(&partial)
        .with_context(|| format!("cannot create {}", partial.display()))?;
    let write = |reader: &mut AnyLog, summary: &mut Converted| -> anyhow::Result<()> {
        let meta = reader.metadata().clone();
        let mut w = FlightLogWriter::with_extra(BufWriter::new(file), &meta, columns, &extra)?;
        for row in reader.by_ref() {
            w.write_row(&row?)?;
            summary.rows += 1;
        }
        let mut f = w.finish()?;
        f.flush()?;
        f.get_ref().sync_all()?;
        Ok(())
    };
    if let Err(e) = write(&mut reader, &mut summary) {
        let _ = std::fs::remove_file(&partial);
        return Err(e);
    }
    std::fs::rename(&partial, out).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(summary)
}
