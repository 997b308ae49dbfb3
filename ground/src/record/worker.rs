//! The recorder on a thread of its own, so that recording does not share the station's
//! event loop with the ground re-run (session 16's profile of `fleet load`: the recorder
//! was a quarter of that loop's time, and the loop one saturated core at 200 vehicles).
//!
//! The station hands the observations over a bounded channel in batches of up to
//! [`BATCH`] ([`QUEUE`] batches); when the recorder falls that far behind, the station
//! waits for it (its own bounded queue then fills and counts what it drops), so a
//! recording is never silently incomplete. A batch goes when full, with the first
//! observation that comes after its first has waited [`BATCH_WAIT`], and at every tick
//! (the station's, once a second). (One observation per message
//! cost the station loop about 5 µs each, the recorder thread's wake-up mostly: a fifth of
//! the loop's time at 200 vehicles, session 23.)

use super::Recorder;
use crate::station::{Observation, StationObserver};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

/// Observations handed over at once, at most.
pub const BATCH: usize = 128;

/// The longest an observation waits for its batch to fill.
pub const BATCH_WAIT: Duration = Duration::from_millis(100);

/// Batches queued for the recorder thread at most (65 536 observations, at most about
/// 50 MB: room for the 2-3 s a fleet's start takes the recorder, opening its files, at
/// 200 vehicles).
pub const QUEUE: usize = 512;

enum Msg {
    Observe(Vec<(Observation, SystemTime)>),
    Tick,
}

/// A [`Recorder`] running on its own thread; an observer of the station.
#[derive(Debug)]
pub struct RecorderThread {
    tx: Option<SyncSender<Msg>>,
    /// The batch being filled, and when its first observation came.
    batch: Vec<(Observation, SystemTime)>,
    batch_since: Option<Instant>,
    handle: Option<JoinHandle<()>>,
    /// Observations not handed over because the thread had stopped (it panicked).
    pub lost: u64,
}

impl std::fmt::Debug for Msg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Msg::Observe(b) => write!(f, "Observe({} observations)", b.len()),
            Msg::Tick => write!(f, "Tick"),
        }
    }
}

/// The recorder thread's nice value, and so its recording streams' (threads inherit it).
///
/// Recording is not in a hurry; the station loop and Zenoh's receive threads are (a frame's
/// latency is theirs). At a fleet's start the recordings open and flush for the first time
/// together, and their threads took as much CPU as the loop: at 200 vehicles, p99 latency
/// 80-163 ms at the default priority, 23-59 ms at nice 10 (session 24, interleaved runs).
/// The recorder's queue (`QUEUE` batches) holds what it is then behind by.
pub const RECORDER_NICE: i32 = 10;

/// Lowers the calling thread's priority to [`RECORDER_NICE`] (Linux: per thread); a
/// failure is logged and the thread goes on at its priority.
fn yield_to_the_station() {
    #[cfg(unix)]
    if let Err(e) = rustix::process::setpriority_process(None, RECORDER_NICE) {
        tracing::warn!("the recorder's priority not lowered (nice {RECORDER_NICE}): {e}");
    }
}

impl RecorderThread {
    /// Starts the thread; it owns the recorder until [`Self::close_all`].
    pub fn spawn(mut recorder: Recorder) -> std::io::Result<Self> {
        let (tx, rx) = sync_channel::<Msg>(QUEUE);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                yield_to_the_station();
                while let Ok(msg) = rx.recv() {
                    match msg {
                        Msg::Observe(batch) => {
                            for (o, received) in &batch {
                                recorder.observe_at(o, *received);
                            }
                        }
                        Msg::Tick => recorder.tick(),
                    }
                }
                recorder.close_all();
            })?;
        Ok(Self {
            tx: Some(tx),
            batch: Vec::with_capacity(BATCH),
            batch_since: None,
            handle: Some(handle),
            lost: 0,
        })
    }

    /// Hands the batch over (when it holds any).
    fn send_batch(&mut self) {
        self.batch_since = None;
        if self.batch.is_empty() {
            return;
        }
        let batch = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
        let n = batch.len() as u64;
        if !self.send(Msg::Observe(batch)) {
            self.lost += n - 1;
        }
    }

    /// Sends a message (false, counted lost, when the thread has stopped).
    fn send(&mut self, msg: Msg) -> bool {
        let Some(tx) = &self.tx else {
            self.lost += 1;
            return false;
        };
        let sent = match tx.try_send(msg) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(msg)) => wait_for_room(tx, msg),
            Err(TrySendError::Disconnected(_)) => Err(()),
        };
        if sent.is_err() {
            self.lost += 1;
            if self.lost == 1 {
                tracing::error!("the recorder thread has stopped: nothing more is recorded");
            }
        }
        sent.is_ok()
    }

    /// Ends every flight, waits for the files to be closed and compacted, and stops the
    /// thread.
    pub fn close_all(&mut self) {
        self.send_batch();
        self.tx = None;
        if let Some(h) = self.handle.take() {
            if h.join().is_err() {
                tracing::error!("the recorder thread panicked: its open recordings are repaired at the next start");
            }
        }
        if self.lost > 0 {
            tracing::error!(
                lost = self.lost,
                "observations not recorded (the recorder thread had stopped)"
            );
        }
    }
}

/// Waits for room in the queue; on a multi-threaded runtime's worker, tells the runtime
/// first, so that the tasks queued on this worker move to another meanwhile.
fn wait_for_room(tx: &SyncSender<Msg>, msg: Msg) -> Result<(), ()> {
    let on_worker = tokio::runtime::Handle::try_current()
        .is_ok_and(|h| h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread);
    let send = || tx.send(msg).map_err(|_| ());
    if on_worker {
        tokio::task::block_in_place(send)
    } else {
        send()
    }
}

impl StationObserver for RecorderThread {
    fn observe(&mut self, observation: &Observation) {
        // the time the ground received it, not when the thread gets to it
        self.batch.push((observation.clone(), SystemTime::now()));
        let since = *self.batch_since.get_or_insert_with(Instant::now);
        if self.batch.len() >= BATCH || since.elapsed() >= BATCH_WAIT {
            self.send_batch();
        }
    }

    fn tick(&mut self) {
        self.send_batch();
        self.send(Msg::Tick);
    }
}

impl Drop for RecorderThread {
    fn drop(&mut self) {
        self.close_all();
    }
}
