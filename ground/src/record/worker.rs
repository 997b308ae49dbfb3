//! The recorder on a thread of its own, so that recording does not share the station's
//! event loop with the ground re-run (session 16's profile of `fleet load`: the recorder
//! was a quarter of that loop's time, and the loop one saturated core at 200 vehicles).
//!
//! The station hands each observation over a bounded channel ([`QUEUE`]); when the
//! recorder falls that far behind, the station waits for it (its own bounded queue then
//! fills and counts what it drops), so a recording is never silently incomplete.

use super::Recorder;
use crate::station::{Observation, StationObserver};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::SystemTime;

/// Observations queued for the recorder thread at most.
pub const QUEUE: usize = 16_384;

// (boxing the observation would allocate once more per sample; a full queue is ~20 MB)
#[allow(clippy::large_enum_variant)]
enum Msg {
    Observe(Observation, SystemTime),
    Tick,
}

/// A [`Recorder`] running on its own thread; an observer of the station.
#[derive(Debug)]
pub struct RecorderThread {
    tx: Option<SyncSender<Msg>>,
    handle: Option<JoinHandle<()>>,
    /// Observations not handed over because the thread had stopped (it panicked).
    pub lost: u64,
}

impl std::fmt::Debug for Msg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Msg::Observe(o, _) => write!(f, "Observe({})", o.vehicle()),
            Msg::Tick => write!(f, "Tick"),
        }
    }
}

impl RecorderThread {
    /// Starts the thread; it owns the recorder until [`Self::close_all`].
    pub fn spawn(mut recorder: Recorder) -> std::io::Result<Self> {
        let (tx, rx) = sync_channel::<Msg>(QUEUE);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                while let Ok(msg) = rx.recv() {
                    match msg {
                        Msg::Observe(o, received) => recorder.observe_at(&o, received),
                        Msg::Tick => recorder.tick(),
                    }
                }
                recorder.close_all();
            })?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
            lost: 0,
        })
    }

    fn send(&mut self, msg: Msg) {
        let Some(tx) = &self.tx else {
            self.lost += 1;
            return;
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
    }

    /// Ends every flight, waits for the files to be closed and compacted, and stops the
    /// thread.
    pub fn close_all(&mut self) {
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
        self.send(Msg::Observe(observation.clone(), SystemTime::now()));
    }

    fn tick(&mut self) {
        self.send(Msg::Tick);
    }
}

impl Drop for RecorderThread {
    fn drop(&mut self) {
        self.close_all();
    }
}
