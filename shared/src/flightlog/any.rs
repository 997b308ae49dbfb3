//! One reader for every log format a command takes: CSV v1 (plain or gzip), PX4 ULog and
//! ArduPilot DataFlash, told apart by their first bytes ([`aplog::detect`]).
//!
//! CSV streams row by row; an autopilot log is decoded whole (at most
//! [`aplog::MAX_FILE_BYTES`]) and mapped to rows ([`aplog::px4`], [`aplog::ardupilot`]).

use super::{FlightLogReader, LogBytes, LogError, LogErrorKind, Metadata, ReaderOptions, Row};
use crate::aplog::{self, Format, Mapped};
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

/// A log of any supported format: an iterator of rows that stops at the first error.
#[derive(Debug)]
pub struct AnyLog {
    format: Format,
    inner: Inner,
}

#[derive(Debug)]
enum Inner {
    Csv(Box<FlightLogReader<BufReader<LogBytes>>>),
    Mapped(Box<MappedLog>),
}

#[derive(Debug)]
struct MappedLog {
    metadata: Metadata,
    warnings: Vec<String>,
    columns: Vec<&'static str>,
    extra_names: Vec<String>,
    rows: std::vec::IntoIter<Row>,
}

impl AnyLog {
    /// Opens a log file of any supported format.
    pub fn open(path: impl AsRef<Path>, options: ReaderOptions) -> Result<Self, LogError> {
        let path = path.as_ref();
        let label = path.display().to_string();
        let err = |kind| LogError {
            file: label.clone(),
            line: None,
            column: None,
            kind,
        };
        let mut bytes = BufReader::new(LogBytes::open(path).map_err(|e| err(LogErrorKind::Io(e)))?);
        let format = aplog::detect(bytes.fill_buf().map_err(|e| err(LogErrorKind::Io(e)))?);
        if format == Format::Csv {
            let r = FlightLogReader::new(bytes, &label, options)?;
            return Ok(Self {
                format,
                inner: Inner::Csv(Box::new(r)),
            });
        }
        let mut all = Vec::new();
        bytes
            .take(aplog::MAX_FILE_BYTES + 1)
            .read_to_end(&mut all)
            .map_err(|e| err(LogErrorKind::Io(e)))?;
        if all.len() as u64 > aplog::MAX_FILE_BYTES {
            return Err(err(LogErrorKind::TooLarge(aplog::MAX_FILE_BYTES)));
        }
        let map = aplog::MapOptions {
            keep_ref_wind: options.keep.iter().any(|k| k.starts_with("ref_wind_")),
            surface_throws: options.surface_throws,
        };
        let name = path
            .file_name()
            .map_or(label.clone(), |n| n.to_string_lossy().into_owned());
        let mapped = match format {
            Format::ULog => aplog::px4::read(&all, &name, map),
            _ => aplog::ardupilot::read(&all, &name, map),
        }
        .map_err(|e| err(LogErrorKind::Autopilot(e)))?;
        Ok(Self {
            format,
            inner: mapped_inner(mapped, &options),
        })
    }

    /// The format the file is in.
    pub fn format(&self) -> Format {
        self.format
    }

    /// The metadata (an autopilot log has only its source).
    pub fn metadata(&self) -> &Metadata {
        match &self.inner {
            Inner::Csv(r) => r.metadata(),
            Inner::Mapped(m) => &m.metadata,
        }
    }

    /// Warnings: unknown columns (CSV); what was not read or mapped (autopilot logs).
    pub fn warnings(&self) -> &[String] {
        match &self.inner {
            Inner::Csv(r) => r.warnings(),
            Inner::Mapped(m) => &m.warnings,
        }
    }

    /// Whether a known or kept column has values.
    pub fn has_column(&self, name: &str) -> bool {
        match &self.inner {
            Inner::Csv(r) => r.has_column(name),
            Inner::Mapped(m) => {
                m.columns.contains(&name) || m.extra_names.iter().any(|n| n == name)
            }
        }
    }

    /// Names of the kept extra columns, in [`Row::extra`] order.
    pub fn extra_names(&self) -> &[String] {
        match &self.inner {
            Inner::Csv(r) => r.extra_names(),
            Inner::Mapped(m) => &m.extra_names,
        }
    }
}

/// The mapped rows with their extra columns in the order asked for (those the log has).
fn mapped_inner(m: Mapped, options: &ReaderOptions) -> Inner {
    let order: Vec<(String, usize)> = options
        .keep
        .iter()
        .filter_map(|k| Some((k.clone(), m.extra_names.iter().position(|n| n == k)?)))
        .collect();
    let rows: Vec<Row> = m
        .rows
        .into_iter()
        .map(|mut r| {
            let extra = order
                .iter()
                .map(|(_, i)| r.extra.get(*i).copied().flatten())
                .collect();
            r.extra = extra;
            r
        })
        .collect();
    Inner::Mapped(Box::new(MappedLog {
        metadata: m.metadata,
        warnings: m.warnings,
        columns: m.columns,
        extra_names: order.into_iter().map(|(n, _)| n).collect(),
        rows: rows.into_iter(),
    }))
}

impl Iterator for AnyLog {
    type Item = Result<Row, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        match &mut self.inner {
            Inner::Csv(r) => r.next(),
            Inner::Mapped(m) => m.rows.next().map(Ok),
        }
    }
}
