//! Holds back a publisher's samples when the first of them to reach the station is not its
//! first, until the earlier ones are recovered from its cache; counts those it cannot
//! recover.
//!
//! Why: zenoh-ext 1.10's advanced subscriber delivers a live sample of a publisher it has
//! not met straight away once its own initial history query is over. When that publisher
//! began before the station's subscription reached it (a vehicle that starts while the
//! station does, or one whose session has not yet learnt of the station), its first
//! samples were never sent to the station, the late-publisher history query that would
//! bring them answers after the live sample, and the subscriber drops them as old:
//! the first frames of the flight were lost without a miss reported, and its end was never
//! complete (about 2 runs in 3 of the churn test under load, session 17). An advanced
//! publisher numbers its samples from 0, so a first sample numbered `k > 0` says that `k`
//! are missing: they are asked for from the publisher's cache (`_sn=0..k-1`), the samples
//! that came meanwhile wait, and all go on in order, the ones not recovered counted missed.
//!
//! This module is the bookkeeping only (no network), tested alone; `link` carries out the
//! queries.

use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;

/// The samples of one publisher held while its first ones are recovered, at most; then
/// they go on without waiting longer for the recovery (what it did not bring counted missed).
pub(super) const MAX_HELD: usize = 4096;

/// What to do with a sample.
#[derive(Debug, PartialEq)]
pub(super) enum Step<T> {
    /// Pass it on now.
    Deliver(T),
    /// Held: the publisher's first samples are being recovered.
    Held,
    /// The first sample of a publisher that did not begin with it: held, and its samples
    /// numbered below `before_sn` are to be asked for from its cache.
    Recover { before_sn: u32 },
    /// The recovery took too long (too many samples held): what it brought goes on now.
    Release(Released<T>),
}

/// The end of a recovery: the samples in order, and how many were never recovered.
#[derive(Debug, PartialEq)]
pub(super) struct Released<T> {
    /// The vehicle the publisher's samples are of.
    pub vehicle: String,
    /// Of the first samples, those the cache no longer held (or never answered).
    pub missed: u32,
    /// The recovered samples then the held ones, in the publisher's order.
    pub items: Vec<T>,
}

/// A publisher met by the station.
#[derive(Debug)]
struct Source<T> {
    vehicle: String,
    /// When it was last heard of (the order of samples), to forget the longest silent.
    last_seen: u64,
    recovery: Option<Recovery<T>>,
}

/// A publisher whose first samples are being recovered.
#[derive(Debug)]
struct Recovery<T> {
    first_sn: u32,
    recovered: BTreeMap<u32, T>,
    held: Vec<T>,
}

/// The publishers met, each with the vehicle its samples are of (also to name the vehicle
/// of a reported miss), at most `max_sources` (the longest silent forgotten first).
#[derive(Debug)]
pub(super) struct Resequencer<K, T> {
    sources: HashMap<K, Source<T>>,
    clock: u64,
    max_sources: usize,
}

impl<K: Hash + Eq + Clone, T> Resequencer<K, T> {
    pub(super) fn new(max_sources: usize) -> Self {
        Self {
            sources: HashMap::new(),
            clock: 0,
            max_sources: max_sources.max(1),
        }
    }

    /// A live sample `sn` of publisher `source`, of `vehicle`.
    pub(super) fn sample(&mut self, source: K, sn: u32, vehicle: &str, item: T) -> Step<T> {
        self.clock += 1;
        let now = self.clock;
        if let Some(s) = self.sources.get_mut(&source) {
            s.last_seen = now;
            let Some(r) = s.recovery.as_mut() else {
                return Step::Deliver(item);
            };
            r.held.push(item);
            if r.held.len() < MAX_HELD {
                return Step::Held;
            }
            return self.finish(&source).map_or(Step::Held, Step::Release);
        }
        self.make_room();
        let recovery = (sn > 0).then(|| Recovery {
            first_sn: sn,
            recovered: BTreeMap::new(),
            held: Vec::new(),
        });
        let recovering = recovery.is_some();
        self.sources.insert(
            source.clone(),
            Source {
                vehicle: vehicle.to_string(),
                last_seen: now,
                recovery,
            },
        );
        if !recovering {
            return Step::Deliver(item);
        }
        if let Some(r) = self.recovery_mut(&source) {
            r.held.push(item);
        }
        Step::Recover { before_sn: sn }
    }

    /// A sample recovered from the cache: kept if it is one of those asked for (once).
    pub(super) fn recovered(&mut self, source: &K, sn: u32, item: T) {
        if let Some(r) = self.recovery_mut(source) {
            if sn < r.first_sn && r.recovered.len() < MAX_HELD {
                r.recovered.entry(sn).or_insert(item);
            }
        }
    }

    /// The recovery's replies are all in (or it timed out): everything held goes on.
    pub(super) fn finish(&mut self, source: &K) -> Option<Released<T>> {
        let s = self.sources.get_mut(source)?;
        let r = s.recovery.take()?;
        let got = u32::try_from(r.recovered.len()).unwrap_or(u32::MAX);
        let mut items: Vec<T> = r.recovered.into_values().collect();
        items.extend(r.held);
        Some(Released {
            vehicle: s.vehicle.clone(),
            missed: r.first_sn.saturating_sub(got),
            items,
        })
    }

    /// The vehicle of a publisher met.
    pub(super) fn vehicle(&self, source: &K) -> Option<&str> {
        self.sources.get(source).map(|s| s.vehicle.as_str())
    }

    fn recovery_mut(&mut self, source: &K) -> Option<&mut Recovery<T>> {
        self.sources.get_mut(source)?.recovery.as_mut()
    }

    /// At the limit, forgets the publisher silent longest (one that is recovering only
    /// when every one is).
    fn make_room(&mut self) {
        if self.sources.len() < self.max_sources {
            return;
        }
        let oldest = self
            .sources
            .iter()
            .min_by_key(|(_, s)| (s.recovery.is_none(), s.last_seen))
            .map(|(k, _)| k.clone());
        if let Some(k) = oldest {
            self.sources.remove(&k);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_publisher_met_at_its_first_sample_goes_straight_through() {
        let mut r = Resequencer::<u8, u32>::new(8);
        assert_eq!(r.sample(1, 0, "a", 0), Step::Deliver(0));
        assert_eq!(r.sample(1, 1, "a", 1), Step::Deliver(1));
        assert_eq!(r.vehicle(&1), Some("a"));
        assert_eq!(r.finish(&1), None);
    }

    #[test]
    fn a_late_first_sample_waits_for_the_earlier_ones_and_all_go_in_order() {
        let mut r = Resequencer::<u8, u32>::new(8);
        assert_eq!(r.sample(1, 3, "a", 3), Step::Recover { before_sn: 3 });
        assert_eq!(r.sample(1, 4, "a", 4), Step::Held);
        // the cache answers out of order, with a duplicate and one not asked for
        r.recovered(&1, 2, 2);
        r.recovered(&1, 0, 0);
        r.recovered(&1, 2, 99);
        r.recovered(&1, 5, 55);
        let out = r.finish(&1).unwrap();
        assert_eq!(out.items, vec![0, 2, 3, 4]);
        assert_eq!(out.missed, 1, "sample 1 was not recovered");
        assert_eq!(out.vehicle, "a");
        assert_eq!(r.sample(1, 5, "a", 5), Step::Deliver(5));
        // another publisher is not held by this one's recovery
        assert_eq!(r.sample(2, 0, "b", 7), Step::Deliver(7));
    }

    #[test]
    fn a_recovery_that_takes_too_long_lets_the_held_samples_go() {
        let mut r = Resequencer::<u8, usize>::new(8);
        assert_eq!(r.sample(1, 10, "a", 10), Step::Recover { before_sn: 10 });
        r.recovered(&1, 9, 9);
        for k in 11..10 + MAX_HELD - 1 {
            assert_eq!(r.sample(1, k as u32, "a", k), Step::Held);
        }
        let Step::Release(out) = r.sample(1, 9999, "a", 9999) else {
            panic!("not released at {MAX_HELD} held");
        };
        assert_eq!(out.missed, 9);
        assert_eq!(out.items.len(), MAX_HELD + 1);
        assert_eq!(out.items[0], 9);
        assert!(out.items.windows(2).all(|w| w[0] < w[1]));
        // late replies after the release change nothing
        r.recovered(&1, 3, 3);
        assert_eq!(r.finish(&1), None);
    }

    #[test]
    fn the_longest_silent_publisher_is_forgotten_at_the_limit() {
        let mut r = Resequencer::<u8, u8>::new(2);
        r.sample(1, 0, "a", 0);
        r.sample(2, 0, "b", 0);
        r.sample(1, 1, "a", 1);
        r.sample(3, 0, "c", 0);
        assert_eq!(r.vehicle(&2), None);
        assert_eq!(r.vehicle(&1), Some("a"));
        assert_eq!(r.vehicle(&3), Some("c"));
    }
}
