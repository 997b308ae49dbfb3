//! The flight-log writer: metadata, header and rows in the format's column order.

use super::{
    Metadata, Row, BARO, COLUMN_NAMES, GNSS, N_COLUMNS, N_REQUIRED, PITOT, TRUTH, TRUTH_EXT,
};
use std::io::{self, Write};

/// Which optional column groups a writer emits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub struct ColumnSet {
    pub gnss: bool,
    pub pitot: bool,
    pub baro: bool,
    pub temp: bool,
    pub rho: bool,
    pub controls: bool,
    pub rpm: bool,
    /// The spec's truth columns.
    pub truth: bool,
    /// This project's truth extension.
    pub truth_ext: bool,
}

impl ColumnSet {
    /// Every column.
    pub fn all() -> Self {
        Self {
            gnss: true,
            pitot: true,
            baro: true,
            temp: true,
            rho: true,
            controls: true,
            rpm: true,
            truth: true,
            truth_ext: true,
        }
    }

    /// Required plus GNSS and pitot: what a real flight without extras has.
    pub fn sensors_only() -> Self {
        Self {
            gnss: true,
            pitot: true,
            baro: false,
            temp: false,
            rho: false,
            controls: false,
            rpm: false,
            truth: false,
            truth_ext: false,
        }
    }

    fn indices(&self) -> Vec<usize> {
        let mut v: Vec<usize> = (0..N_REQUIRED).collect();
        let mut add = |on: bool, r: std::ops::Range<usize>| {
            if on {
                v.extend(r);
            }
        };
        add(self.gnss, GNSS..GNSS + 3);
        add(self.pitot, PITOT..PITOT + 1);
        add(self.baro, BARO..BARO + 1);
        add(self.temp, 16..17);
        add(self.rho, 17..18);
        add(self.controls, 18..22);
        add(self.rpm, 22..23);
        add(self.truth, TRUTH..TRUTH_EXT);
        add(self.truth_ext, TRUTH_EXT..N_COLUMNS);
        v
    }
}

/// Writes a flight log: metadata and header on creation, then one row per call.
#[derive(Debug)]
pub struct FlightLogWriter<W: Write> {
    out: W,
    columns: Vec<usize>,
    extra: usize,
    line: String,
}

impl<W: Write> FlightLogWriter<W> {
    /// Writes metadata and header.
    pub fn new(out: W, metadata: &Metadata, columns: ColumnSet) -> io::Result<Self> {
        Self::with_extra(out, metadata, columns, &[])
    }

    /// Writes metadata and header with extra columns after the known ones (their values are
    /// [`Row::extra`], in this order; e.g. a reference wind).
    pub fn with_extra(
        mut out: W,
        metadata: &Metadata,
        columns: ColumnSet,
        extra: &[String],
    ) -> io::Result<Self> {
        for (k, v) in metadata.lines() {
            if k.contains(['\n', '=']) || v.contains('\n') {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("metadata '{k}' cannot be written on one '# key = value' line"),
                ));
            }
            writeln!(out, "# {k} = {v}")?;
        }
        let columns = columns.indices();
        if let Some(bad) = extra.iter().find(|n| {
            n.is_empty() || n.contains([',', '\n', '"']) || COLUMN_NAMES.contains(&n.as_str())
        }) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("extra column name '{bad}' cannot be written"),
            ));
        }
        let mut header: Vec<&str> = columns.iter().map(|&k| COLUMN_NAMES[k]).collect();
        header.extend(extra.iter().map(String::as_str));
        writeln!(out, "{}", header.join(","))?;
        Ok(Self {
            out,
            columns,
            extra: extra.len(),
            line: String::with_capacity(512),
        })
    }

    /// Writes one row. Values print in Rust's shortest round-trip form, so reading the
    /// file back gives the same `f64`s.
    pub fn write_row(&mut self, row: &Row) -> io::Result<()> {
        use std::fmt::Write as _;
        let cells = row.to_cells();
        self.line.clear();
        for (n, &k) in self.columns.iter().enumerate() {
            if n > 0 {
                self.line.push(',');
            }
            if let Some(v) = cells[k] {
                // Writing to a String cannot fail.
                let _ = write!(self.line, "{v}");
            }
        }
        for k in 0..self.extra {
            self.line.push(',');
            if let Some(v) = row.extra.get(k).copied().flatten() {
                let _ = write!(self.line, "{v}");
            }
        }
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    /// Flushes and returns the inner writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
