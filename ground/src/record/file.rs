//! Finished recordings: compacting, the diagnosis recording, reading one back, verifying
//! and repairing one cut short by a crash.

use super::{activate, names, RecordError};
use rerun::blueprint::{Blueprint, Horizontal, Tabs, TimeSeriesView, Vertical};
use rerun::RecordingStreamBuilder;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Rewrites a finished recording with its chunks merged (the SDK streams small chunks, one
/// per entity per batch; merged, the file is several times smaller and faster to open).
/// The streamed file is replaced only once the compacted one is complete. Returns the sizes
/// before and after, bytes.
pub fn compact(path: &Path) -> Result<(u64, u64), RecordError> {
    let err = |message: String| RecordError::Read {
        path: path.to_path_buf(),
        message,
    };
    let before = std::fs::metadata(path)
        .map_err(|e| err(e.to_string()))?
        .len();
    sync(path).map_err(|e| err(e.to_string()))?;
    let tmp = path.with_extension("rrd.compacting");
    let done =
        rerun::rrd::optimize_file(path, &tmp, &rerun::rrd::OptimizationProfile::OBJECT_STORE)
            .map_err(|e| err(format!("compaction: {e:#}")))
            .and_then(|_| replace(&tmp, path).map_err(|e| err(e.to_string())));
    if let Err(e) = done {
        // (a full disk: the streamed file stays, the partial copy goes)
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    let after = std::fs::metadata(path)
        .map_err(|e| err(e.to_string()))?
        .len();
    Ok((before, after))
}

/// Flushes a file's data to the disk.
fn sync(path: &Path) -> std::io::Result<()> {
    std::fs::File::open(path)?.sync_all()
}

/// Replaces `path` by the complete file `tmp`: synced, renamed, the rename synced.
fn replace(tmp: &Path, path: &Path) -> std::io::Result<()> {
    sync(tmp)?;
    std::fs::rename(tmp, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::File::open(dir)?.sync_all()?;
    }
    Ok(())
}

/// What [`verify`] found in a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Verification {
    /// Messages decoded.
    pub messages: u64,
    /// Whether the file ends with its footer (what `rerun rrd verify` asks for).
    pub footer: bool,
    /// Where decoding stopped before the end, if it did.
    pub error: Option<String>,
}

impl Verification {
    /// Complete: every message decodes and the footer is there.
    pub fn complete(&self) -> bool {
        self.footer && self.error.is_none()
    }
}

/// Decodes a recording to its end: how many messages, whether it has its footer.
pub fn verify(path: &Path) -> Result<Verification, RecordError> {
    let mut decoder = decode(path)?;
    let mut v = Verification {
        messages: 0,
        footer: false,
        error: None,
    };
    for msg in decoder.by_ref() {
        match msg {
            Ok(_) => v.messages += 1,
            Err(e) => {
                v.error = Some(e.to_string());
                break;
            }
        }
    }
    v.footer = decoder.rrd_manifests().is_ok_and(|m| !m.is_empty());
    Ok(v)
}

/// Rewrites a recording cut short (a crash, a kill, a full disk) with every message that
/// decodes and a footer; the original is replaced only once the copy is complete. Returns
/// the verification of the original.
pub fn repair(path: &Path) -> Result<Verification, RecordError> {
    use rerun::external::re_log_encoding::{Encoder, EncodingOptions};
    let err = |message: String| RecordError::Read {
        path: path.to_path_buf(),
        message,
    };
    let decoder = decode(path)?;
    let tmp = path.with_extension("rrd.repairing");
    let out = std::fs::File::create(&tmp).map_err(|e| err(e.to_string()))?;
    let mut v = Verification {
        messages: 0,
        footer: false,
        error: None,
    };
    let written = (|| {
        let mut enc = Encoder::new_eager(
            re_build_info::CrateVersion::LOCAL,
            EncodingOptions::PROTOBUF_COMPRESSED,
            std::io::BufWriter::new(out),
        )
        .map_err(|e| e.to_string())?;
        for msg in decoder {
            match msg {
                Ok(m) => {
                    enc.append(&m).map_err(|e| e.to_string())?;
                    v.messages += 1;
                }
                Err(e) => {
                    v.error = Some(e.to_string());
                    break;
                }
            }
        }
        enc.finish().map_err(|e| e.to_string())?;
        let mut w = enc.into_inner().map_err(|e| e.to_string())?;
        std::io::Write::flush(&mut w).map_err(|e| e.to_string())
    })()
    .and_then(|()| replace(&tmp, path).map_err(|e| e.to_string()));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(format!("repair: {e}")));
    }
    Ok(v)
}

/// What a recording holds: rows per entity of the recording store, and the blueprint.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordingSummary {
    /// Rows (logged samples on the timelines) per entity path.
    pub rows: BTreeMap<String, u64>,
    /// Entities with static data (series names, view coordinates).
    pub static_entities: std::collections::BTreeSet<String>,
    /// Timelines seen.
    pub timelines: Vec<String>,
    /// Whether a blueprint store is in the file.
    pub has_blueprint: bool,
    /// Application id of the recording.
    pub application_id: Option<String>,
}

/// Writes a diagnosis as a Rerun recording (`diagnosis.rrd` of `ground diagnose`): on the
/// `flight_time` timeline, `/residuals/<channel>` with the residual of every GNSS epoch
/// before and after the corrections (the channels' units of `airdata::diagnose`), the
/// flight condition under `/condition/<name>`, and the Markdown report as a static
/// `/report` text document; with a blueprint (residuals, condition, report).
pub fn record_diagnosis(
    d: &airdata::diagnose::Diagnosis,
    report_markdown: &str,
    path: &Path,
) -> Result<(), RecordError> {
    use airdata::diagnose::CHANNELS;
    use rerun::blueprint::TextDocumentView;
    let err = |message: String| RecordError::Open {
        path: path.to_path_buf(),
        message,
    };
    let rec = RecordingStreamBuilder::new("airdata-diagnose")
        .recording_name(format!("diagnosis {}", path.display()))
        .save(path)
        .map_err(|e| err(e.to_string()))?;
    rec.set_log_time_enabled(false);
    let ts = |name: &str, origin: &str| TimeSeriesView::new(name).with_origin(origin);
    let residual_views: Vec<rerun::blueprint::ContainerLike> = CHANNELS
        .iter()
        .map(|c| ts(c, &format!("/residuals/{c}")).into())
        .collect();
    let blueprint = Blueprint::new(Horizontal::new([
        Tabs::new(residual_views).into(),
        Vertical::new([
            ts("Flight condition", "/condition").into(),
            TextDocumentView::new("Report")
                .with_origin("/report")
                .into(),
        ])
        .into(),
    ]));
    activate(blueprint, &rec).map_err(|e| err(e.to_string()))?;
    let log = |r: rerun::RecordingStreamResult<()>| r.map_err(|e| err(e.to_string()));
    log(rec.log_static(
        "/report",
        &rerun::TextDocument::from_markdown(report_markdown),
    ))?;
    for c in CHANNELS {
        names(&rec, &format!("/residuals/{c}"), &["before", "after"]);
    }
    let s = &d.series;
    for (k, t) in s.t_s.iter().enumerate() {
        rec.set_duration_secs("flight_time", *t);
        for (c, ch) in CHANNELS.iter().enumerate() {
            let (b, a) = (s.before[k][c], s.after[k][c]);
            if b.is_finite() || a.is_finite() {
                log(rec.log(format!("/residuals/{ch}"), &rerun::Scalars::new([b, a])))?;
            }
        }
        let cond = &s.condition[k];
        for (name, v) in [
            ("alpha_deg", cond.alpha_deg),
            ("airspeed_mps", cond.airspeed_mps),
            ("bank_deg", cond.bank_deg),
            ("pitch_rate_dps", cond.pitch_rate_dps),
            ("elevator_deg", cond.elevator_deg),
            ("throttle", cond.throttle),
        ] {
            if v.is_finite() {
                log(rec.log(format!("/condition/{name}"), &rerun::Scalars::new([v])))?;
            }
        }
    }
    rec.flush_blocking().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// The messages of a recording, in order (a file cut short: up to where it stops).
type Messages = rerun::external::re_log_encoding::DecoderIterator<
    rerun::log::LogMsg,
    std::io::BufReader<std::fs::File>,
>;

fn decode(path: &Path) -> Result<Messages, RecordError> {
    use rerun::external::re_log_encoding::DecoderApp;
    let err = |message: String| RecordError::Read {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
    DecoderApp::decode_eager(std::io::BufReader::new(file)).map_err(|e| err(e.to_string()))
}

/// Reads a recording back (complete or cut short by a crash).
pub fn summarize(path: &Path) -> Result<RecordingSummary, RecordError> {
    use rerun::log::LogMsg;
    let err = |message: String| RecordError::Read {
        path: path.to_path_buf(),
        message,
    };
    let decoder = decode(path)?;
    let mut s = RecordingSummary::default();
    let mut timelines = std::collections::BTreeSet::new();
    for msg in decoder {
        let msg = msg.map_err(|e| err(e.to_string()))?;
        match msg {
            LogMsg::SetStoreInfo(info) => match info.info.store_id.kind() {
                rerun::StoreKind::Blueprint => s.has_blueprint = true,
                rerun::StoreKind::Recording => {
                    s.application_id = Some(info.info.application_id().to_string());
                }
            },
            LogMsg::ArrowMsg(store_id, arrow) => {
                if store_id.kind() != rerun::StoreKind::Recording {
                    continue;
                }
                let chunk =
                    rerun::log::Chunk::from_arrow_msg(&arrow).map_err(|e| err(e.to_string()))?;
                let entity = chunk.entity_path().to_string();
                if chunk.is_static() {
                    s.static_entities.insert(entity);
                    continue;
                }
                *s.rows.entry(entity).or_default() += chunk.num_rows() as u64;
                for t in chunk.timelines().keys() {
                    timelines.insert(t.to_string());
                }
            }
            LogMsg::BlueprintActivationCommand(_) => {}
        }
    }
    s.timelines = timelines.into_iter().collect();
    Ok(s)
}

/// The marker beside a recording being written (`X.rrd.open`).
pub(super) fn marker(rrd: &Path) -> PathBuf {
    rrd.with_extension("rrd.open")
}

/// Checks that `dir` can be written to: a file is created, written, synced and removed.
pub(super) fn check_writable(dir: &Path) -> Result<(), RecordError> {
    let probe = dir.join(".airdata-write-probe");
    let r = std::fs::File::create(&probe).and_then(|mut f| {
        std::io::Write::write_all(&mut f, &[0u8; 4096])?;
        f.sync_all()
    });
    let _ = std::fs::remove_file(&probe);
    r.map_err(|source| RecordError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })
}

/// What [`recover`] did to one recording.
#[derive(Debug)]
pub struct Recovered {
    /// The recording.
    pub path: PathBuf,
    /// What the file held before the repair, or why it could not be repaired.
    pub result: Result<Verification, RecordError>,
}

/// Repairs the recordings of `dir` that a crash left open (their `.rrd.open` marker is
/// there) and removes what an interrupted compaction or repair left behind.
pub fn recover(dir: &Path) -> Result<Vec<Recovered>, RecordError> {
    let read_err = |e: std::io::Error| RecordError::Read {
        path: dir.to_path_buf(),
        message: e.to_string(),
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(read_err)? {
        let p = entry.map_err(read_err)?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name.ends_with(".rrd.compacting") || name.ends_with(".rrd.repairing") {
            tracing::warn!(?p, "removing what an interrupted compaction or repair left");
            let _ = std::fs::remove_file(&p);
        } else if let Some(rrd) = name.strip_suffix(".open").filter(|n| n.ends_with(".rrd")) {
            let rrd = dir.join(rrd);
            if rrd.exists() {
                let result = repair(&rrd);
                out.push(Recovered { path: rrd, result });
            }
            let _ = std::fs::remove_file(&p);
        }
    }
    Ok(out)
}

/// `YYYYMMDDTHHMMSSZ` of a time.
pub(super) fn utc_stamp(t: std::time::SystemTime) -> String {
    let secs = t
        .duration_since(std::time::SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0);
    match jiff::Timestamp::from_second(secs) {
        Ok(ts) => ts.strftime("%Y%m%dT%H%M%SZ").to_string(),
        Err(_) => format!("{secs}"),
    }
}

/// A file name that is safe on every file system for a vehicle id.
pub(super) fn safe_name(vehicle: &str) -> String {
    vehicle
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
