//! A recording's file, encoded and written by the thread that sends to it: the recording
//! stream's own forwarding thread, instead of a writer thread per file.
//!
//! Rerun's `FileSink` hands every message to a thread of its own, which encodes and writes
//! it. With a file per flight, a ground recording 200 flights ran 200 such threads besides
//! the streams' own, and each chunk cost a hand-over and a wake-up: Rerun's writers were 23 %
//! of a loaded ground's samples, their context switches a third of that (session 23's
//! profile of `fleet load`). Here the same encoder (`re_log_encoding::Encoder`, the options
//! `FileSink` uses: protobuf, LZ4) writes each message in one `write` as it comes, so what
//! a crash can lose is what the recorder has not yet sent, as before.

use rerun::external::re_log_encoding::{CrateVersion, EncodingOptions};
use rerun::external::re_log_encoding::{EncodeError, Encoder};
use rerun::log::LogMsg;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// What went wrong writing a recording (the first error; the file is left as it was then,
/// without its end: `ground repair` rewrites what of it decodes).
pub(super) type WriteError = Arc<Mutex<Option<String>>>;

/// A Rerun sink that encodes into a file on the sending thread.
pub(super) struct InlineFileSink {
    encoder: Mutex<Option<Encoder<File>>>,
    path: PathBuf,
    error: WriteError,
    /// Whether the chunk manifest is kept for the footer.
    footer: bool,
}

impl InlineFileSink {
    /// Creates the file and writes the stream's header; with `footer`, the chunk manifest
    /// is kept and written at the end (else the file is compacted later, which writes it).
    pub(super) fn create(path: &Path, footer: bool) -> Result<Self, String> {
        let file = File::create(path).map_err(|e| format!("creating the file: {e}"))?;
        let options = EncodingOptions::PROTOBUF_COMPRESSED;
        let mut encoder = Encoder::new_eager(CrateVersion::LOCAL, options, file)
            .map_err(|e| format!("writing the header: {e}"))?;
        if !footer {
            encoder.do_not_emit_footer();
        }
        Ok(Self {
            encoder: Mutex::new(Some(encoder)),
            path: path.to_path_buf(),
            error: WriteError::default(),
            footer,
        })
    }

    /// Where its first write error will be (shared: the sink goes to the stream).
    pub(super) fn error(&self) -> WriteError {
        self.error.clone()
    }

    fn encoder(&self) -> MutexGuard<'_, Option<Encoder<File>>> {
        self.encoder
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Keeps the first error and stops writing: the encoder is let go without its end (a
    /// message may have been written in part: no end-of-stream or footer after it).
    fn fail(&self, encoder: &mut Option<Encoder<File>>, what: &str, e: &EncodeError) {
        if let Some(Err(e)) = encoder.take().map(Encoder::into_inner) {
            tracing::warn!("letting go of the recording's encoder: {e}");
        }
        let message = format!("{what} {}: {e}", self.path.display());
        tracing::error!("{message}");
        let mut error = self.error.lock().unwrap_or_else(|p| p.into_inner());
        error.get_or_insert(message);
    }
}

impl rerun::sink::LogSink for InlineFileSink {
    fn send(&self, msg: LogMsg) {
        let mut encoder = self.encoder();
        if let Some(e) = encoder.as_mut() {
            if let Err(err) = e.append(&msg) {
                self.fail(&mut encoder, "writing the recording", &err);
            }
        }
    }

    /// As Rerun's `FileSink`: with the footer, the chunk manifest is held until the end.
    fn defers_finalization_to_shutdown(&self) -> bool {
        self.footer
    }

    fn flush_blocking(&self, _timeout: Duration) -> Result<(), rerun::sink::SinkFlushError> {
        let mut encoder = self.encoder();
        if let Some(e) = encoder.as_mut() {
            if let Err(err) = e.flush_blocking() {
                self.fail(&mut encoder, "flushing the recording", &err);
            }
        }
        let error = self.error.lock().unwrap_or_else(|p| p.into_inner()).clone();
        match error {
            Some(message) => Err(rerun::sink::SinkFlushError::failed(message)),
            None => Ok(()),
        }
    }
}

impl Drop for InlineFileSink {
    fn drop(&mut self) {
        let mut encoder = self.encoder();
        let Some(e) = encoder.as_mut() else {
            return;
        };
        match e.finish() {
            // (dropped finished: the encoder's own drop adds nothing)
            Ok(()) => *encoder = None,
            // (let go without another attempt at its end)
            Err(err) => self.fail(&mut encoder, "ending the recording", &err),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rerun::sink::LogSink;

    /// What Rerun's own `FileSink` writes of the same stream, and what ours does, read back
    /// alike: the same rows per entity, every message decoding, the footer written.
    #[test]
    fn the_file_reads_back_as_rerun_s_file_sink_s_does() {
        let dir = tempfile::tempdir().unwrap();
        let (ours, theirs) = (dir.path().join("ours.rrd"), dir.path().join("theirs.rrd"));
        for (path, inline) in [(&ours, true), (&theirs, false)] {
            let builder = rerun::RecordingStreamBuilder::new("airdata-test").recording_id("same");
            let sink: Box<dyn LogSink> = if inline {
                Box::new(InlineFileSink::create(path, true).unwrap())
            } else {
                Box::new(rerun::sink::FileSink::new(path).unwrap())
            };
            let rec = builder.set_sinks(vec![sink]).unwrap();
            for k in 0..50 {
                rec.set_duration_secs("flight_time", f64::from(k) * 0.1);
                rec.log("/x", &rerun::Scalars::single(f64::from(k)))
                    .unwrap();
            }
            rec.flush_blocking().unwrap();
            drop(rec);
        }
        let (a, b) = (
            super::super::summarize(&ours).unwrap(),
            super::super::summarize(&theirs).unwrap(),
        );
        assert_eq!(a.rows, b.rows);
        assert_eq!(a.rows["/x"], 50);
        let v = super::super::verify(&ours).unwrap();
        assert!(v.complete(), "{v:?}");
        assert_eq!(v.messages, super::super::verify(&theirs).unwrap().messages);
    }

    #[test]
    fn a_write_error_is_kept_and_reported_by_the_flush() {
        let dir = tempfile::tempdir().unwrap();
        let sink = InlineFileSink::create(&dir.path().join("x.rrd"), false).unwrap();
        let error = sink.error();
        let e = EncodeError::Write(std::io::Error::other("disk full"));
        sink.fail(&mut sink.encoder(), "writing the recording", &e);
        let flushed = sink.flush_blocking(Duration::from_secs(1));
        assert!(flushed.is_err());
        let kept = error.lock().unwrap().clone().unwrap();
        assert!(
            kept.contains("disk full") && kept.contains("x.rrd"),
            "{kept}"
        );
    }
}
