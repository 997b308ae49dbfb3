//! The station loop's own load, second by second: how many events of each kind came, how
//! long they held the loop, and how long its queue grew.
//!
//! The loop is one task: every event waits behind the ones before it, so the share of a
//! second it is busy says how close the station is to falling behind (session 23's
//! `fleet load` at 200 vehicles: 24 000 events a second, busy 50-60 % of each, and a queue
//! of up to 11 000 events in the fleet's first seconds). `GET /api/station` shows the last
//! complete second ([`LoadSecond`]); `fleet load` prints it.

use serde::Serialize;
use std::time::{Duration, Instant};

/// What holds the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Work {
    /// An event applied to the state (its kind, [`super::Event::kind_index`]).
    Event(usize),
    /// The observer (the recorder) shown what the events saw.
    Observer,
    /// The observer's (the recorder's) tick, once a second.
    Tick,
    /// What the link does for the core: handing a vehicle's configuration question and
    /// its keys' declaration to tasks of their own, acknowledging its end.
    Actions,
}

/// The kinds of event, in the order of [`super::Event::kind_index`].
pub(super) const KINDS: [&str; 8] = [
    "liveliness",
    "a raw frame",
    "an onboard estimate",
    "a status",
    "an end of flight",
    "frames missed",
    "estimates missed",
    "a configuration",
];

/// The other work that holds the loop, after [`KINDS`] in the meter's slots.
const OTHERS: [&str; 3] = [
    "observer (recorder)",
    "actions (keys, queries)",
    "the recorder's tick",
];

/// Slots of the meter: one per kind of event, then one per other work.
const SLOTS: usize = KINDS.len() + OTHERS.len();

/// A step longer than this is logged (debug): the loop is one task, and every event waits
/// behind such a step.
const SLOW_STEP: Duration = Duration::from_millis(20);

impl Work {
    /// Its slot in the meter.
    fn slot(self) -> usize {
        match self {
            Work::Event(k) => k.min(KINDS.len() - 1),
            Work::Observer => KINDS.len(),
            Work::Actions => KINDS.len() + 1,
            Work::Tick => KINDS.len() + 2,
        }
    }
}

/// The name of a slot.
fn name(slot: usize) -> &'static str {
    KINDS.iter().chain(&OTHERS).nth(slot).copied().unwrap_or("")
}

/// One kind of work in one second.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct WorkLoad {
    /// The kind of event, `observer (recorder)`, `actions (keys, queries)` or `the
    /// recorder's tick`.
    pub what: &'static str,
    /// How many times it held the loop.
    pub count: u64,
    /// How long in all, ms (wall time, preemption included).
    pub busy_ms: f64,
    /// Per time, µs.
    pub mean_us: f64,
}

/// The station loop's last complete second.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct LoadSecond {
    /// The second's length, s (the loop's 1 s tick, late when the loop was held).
    pub duration_s: f64,
    /// Events taken from the queue.
    pub events: u64,
    /// Share of the second the loop was busy (0-1).
    pub busy_fraction: f64,
    /// The most events waiting in the queue when one was taken.
    pub queue_peak: usize,
    /// Per kind of work, the busiest first (kinds that did not occur left out).
    pub work: Vec<WorkLoad>,
}

/// Counts the loop's work of the current second.
#[derive(Debug)]
pub(super) struct LoadMeter {
    since: Instant,
    events: u64,
    queue_peak: usize,
    counts: [u64; SLOTS],
    busy: [Duration; SLOTS],
}

impl LoadMeter {
    pub(super) fn new(now: Instant) -> Self {
        Self {
            since: now,
            events: 0,
            queue_peak: 0,
            counts: [0; SLOTS],
            busy: [Duration::ZERO; SLOTS],
        }
    }

    /// An event was taken from the queue, `waiting` others behind it.
    pub(super) fn taken(&mut self, waiting: usize) {
        self.events += 1;
        self.queue_peak = self.queue_peak.max(waiting);
    }

    /// `work` held the loop for `took` (logged at debug when longer than [`SLOW_STEP`]).
    pub(super) fn held(&mut self, work: Work, took: Duration) {
        let k = work.slot();
        self.counts[k] += 1;
        self.busy[k] += took;
        if took >= SLOW_STEP {
            tracing::debug!(
                took_ms = took.as_secs_f64() * 1e3,
                "slow station step: {}",
                name(k)
            );
        }
    }

    /// Ends the second at `now`: its figures, and a new second begins.
    pub(super) fn second(&mut self, now: Instant) -> LoadSecond {
        let duration = now.saturating_duration_since(self.since);
        let mut work: Vec<WorkLoad> = (0..SLOTS)
            .zip(self.counts.iter().zip(&self.busy))
            .filter(|(_, (&n, _))| n > 0)
            .map(|(k, (&count, busy))| WorkLoad {
                what: name(k),
                count,
                busy_ms: busy.as_secs_f64() * 1e3,
                mean_us: busy.as_secs_f64() * 1e6 / count as f64,
            })
            .collect();
        work.sort_by(|a, b| b.busy_ms.total_cmp(&a.busy_ms));
        let busy: Duration = self.busy.iter().sum();
        let out = LoadSecond {
            duration_s: duration.as_secs_f64(),
            events: self.events,
            busy_fraction: if duration.is_zero() {
                0.0
            } else {
                (busy.as_secs_f64() / duration.as_secs_f64()).min(1.0)
            },
            queue_peak: self.queue_peak,
            work,
        };
        *self = Self::new(now);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_adds_up_its_work_by_kind_and_starts_anew() {
        let t0 = Instant::now();
        let mut m = LoadMeter::new(t0);
        let ms = Duration::from_millis;
        for waiting in [3, 9, 1] {
            m.taken(waiting);
        }
        m.held(Work::Event(1), ms(100));
        m.held(Work::Event(1), ms(200));
        m.held(Work::Event(2), ms(50));
        m.held(Work::Observer, ms(150));
        let s = m.second(t0 + ms(1000));
        assert_eq!(s.events, 3);
        assert_eq!(s.queue_peak, 9);
        assert!((s.busy_fraction - 0.5).abs() < 1e-9, "{s:?}");
        let names: Vec<_> = s.work.iter().map(|w| w.what).collect();
        assert_eq!(
            names,
            ["a raw frame", "observer (recorder)", "an onboard estimate"]
        );
        assert_eq!(s.work[0].count, 2);
        assert!((s.work[0].mean_us - 150_000.0).abs() < 1e-6);
        let next = m.second(t0 + ms(2000));
        assert_eq!((next.events, next.queue_peak), (0, 0));
        assert!(next.work.is_empty() && next.busy_fraction == 0.0);
    }

    #[test]
    fn every_kind_of_event_has_its_own_name() {
        use super::super::Event;
        let v = String::new;
        let evs = [
            Event::Alive(v(), true),
            Event::frame(v(), b""),
            Event::estimate(v(), b""),
            Event::status(v(), b""),
            Event::end(v(), b""),
            Event::Miss(v(), 1),
            Event::EstimateMiss(v(), 1),
            Event::Config(v(), Box::new(None)),
        ];
        let seen: Vec<usize> = evs.iter().map(Event::kind_index).collect();
        // (the eight variants in their order, each its own name)
        assert_eq!(seen, (0..KINDS.len()).collect::<Vec<_>>());
        assert_eq!(KINDS[1], "a raw frame");
        assert_eq!(KINDS[2], "an onboard estimate");
    }
}
