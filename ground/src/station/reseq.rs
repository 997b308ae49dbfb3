//! Holds back a publisher's samples when the first of them to reach the station is not its
//! first, until the earlier ones are recovered from its cache; counts those it cannot
//! recover.
//!
//! Why: the station's advanced subscribers deliver a publisher's first sample straight
//! away, whatever its number (they ask no history: see `link::subscribe_sequenced`). When
//! that publisher began before the station's subscription reached it (a vehicle that
//! starts while the station does, one whose session has not yet learnt of the station, or
//! a fleet already flying when the ground starts), its first samples were never sent to
//! the station. (With zenoh-ext 1.10's history, the late-publisher query that would bring
//! them answered after the live sample and the subscriber dropped them as old: the first
//! frames of a flight were lost without a miss reported, about 2 runs in 3 of the churn
//! test under load, session 17.) An advanced publisher numbers its samples from 0, so a
//! first sample numbered `k > 0` says that `k` are missing: they are asked for from the
//! publisher's cache (`_sn=0..k-1`), the samples that came meanwhile wait, and all go on
//! in order, the ones not recovered counted missed.
//!
//! This module is the bookkeeping only (no network), tested alone; `link` carries out the
//! queries.

use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;

/// The samples of one publisher held while its first ones are recovered, at most (and at
/// most this many asked for: those before are counted missed); then they go on without
/// waiting longer for the recovery (what it did not bring counted missed).
pub(super) const MAX_HELD: usize = 4096;

/// Publishers recovered at once, at most: a publisher met late beyond them has its first
/// samples counted missed at once (a peer cannot make the station hold or ask without end).
/// As many as the station follows vehicles by default, so that a ground started while a
/// whole fleet flies recovers every vehicle's start.
pub(super) const MAX_RECOVERING: usize = super::DEFAULT_MAX_VEHICLES;

/// What to do with a sample.
#[derive(Debug, PartialEq)]
pub(super) enum Step<T> {
    /// Pass it on now.
    Deliver(T),
    /// Held: the publisher's first samples are being recovered.
    Held,
    /// The first sample of a publisher that did not begin with it: held, and its samples
    /// numbered `from_sn..=before_sn - 1` are to be asked for from its cache, as recovery `id`.
    Recover {
        id: u64,
        from_sn: u32,
        before_sn: u32,
    },
    /// Pass these on now, in this order (a recovery that took too long, or one not started).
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
    /// Tells this recovery's replies from those of an earlier one of the same publisher.
    id: u64,
    first_sn: u32,
    recovered: BTreeMap<u32, T>,
    /// Samples and miss reports that came meanwhile, in their order.
    held: Vec<T>,
}

/// The publishers met, each with the vehicle its samples are of (also to name the vehicle
/// of a reported miss), at most `max_sources` (the longest silent forgotten first).
#[derive(Debug)]
pub(super) struct Resequencer<K, T> {
    sources: HashMap<K, Source<T>>,
    clock: u64,
    max_sources: usize,
    recovering: usize,
}

impl<K: Hash + Eq + Clone, T> Resequencer<K, T> {
    pub(super) fn new(max_sources: usize) -> Self {
        Self {
            sources: HashMap::new(),
            clock: 0,
            max_sources: max_sources.max(1),
            recovering: 0,
        }
    }

    /// A live sample `sn` of publisher `source`, of `vehicle`.
    pub(super) fn sample(&mut self, source: K, sn: u32, vehicle: &str, item: T) -> Step<T> {
        self.clock += 1;
        let now = self.clock;
        if let Some(s) = self.sources.get_mut(&source) {
            s.last_seen = now;
            return match s.recovery.as_mut() {
                None => Step::Deliver(item),
                Some(r) => {
                    r.held.push(item);
                    let id = r.id;
                    if r.held.len() < MAX_HELD {
                        Step::Held
                    } else {
                        self.finish(&source, id).map_or(Step::Held, Step::Release)
                    }
                }
            };
        }
        self.make_room();
        let mut met = Source {
            vehicle: vehicle.to_string(),
            last_seen: now,
            recovery: None,
        };
        let step = if sn == 0 {
            Step::Deliver(item)
        } else if self.recovering < MAX_RECOVERING {
            met.recovery = Some(Recovery {
                id: now,
                first_sn: sn,
                recovered: BTreeMap::new(),
                held: vec![item],
            });
            self.recovering += 1;
            Step::Recover {
                id: now,
                from_sn: sn.saturating_sub(MAX_HELD as u32),
                before_sn: sn,
            }
        } else {
            // too many recoveries at once: the earlier samples are counted missed
            Step::Release(Released {
                vehicle: vehicle.to_string(),
                missed: sn,
                items: vec![item],
            })
        };
        self.sources.insert(source, met);
        step
    }

    /// A sample that recovery `id` brought from the cache: kept if it is one of those asked
    /// for (once).
    pub(super) fn recovered(&mut self, source: &K, id: u64, sn: u32, item: T) {
        if let Some(r) = self.recovery_mut(source, id) {
            if sn < r.first_sn && r.recovered.len() < MAX_HELD {
                r.recovered.entry(sn).or_insert(item);
            }
        }
    }

    /// A miss report of `source` (a gap after its first live sample): held in order with
    /// its samples while they are, else given back to pass on now.
    pub(super) fn miss(&mut self, source: &K, item: T) -> Option<T> {
        match self
            .sources
            .get_mut(source)
            .and_then(|s| s.recovery.as_mut())
        {
            Some(r) if r.held.len() < MAX_HELD => {
                r.held.push(item);
                None
            }
            _ => Some(item),
        }
    }

    /// Recovery `id`'s replies are all in (or it timed out): everything held goes on.
    pub(super) fn finish(&mut self, source: &K, id: u64) -> Option<Released<T>> {
        let s = self.sources.get_mut(source)?;
        if s.recovery.as_ref()?.id != id {
            return None;
        }
        let r = s.recovery.take()?;
        self.recovering -= 1;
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

    fn recovery_mut(&mut self, source: &K, id: u64) -> Option<&mut Recovery<T>> {
        self.sources
            .get_mut(source)?
            .recovery
            .as_mut()
            .filter(|r| r.id == id)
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
            .min_by_key(|(_, s)| (s.recovery.is_some(), s.last_seen))
            .map(|(k, _)| k.clone());
        if let Some(s) = oldest.and_then(|k| self.sources.remove(&k)) {
            self.recovering -= usize::from(s.recovery.is_some());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Starts a recovery of `source` met at `sn`; returns its id.
    fn late(r: &mut Resequencer<u8, usize>, source: u8, sn: u32) -> u64 {
        match r.sample(source, sn, "a", sn as usize) {
            Step::Recover { id, before_sn, .. } if before_sn == sn => id,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_publisher_met_at_its_first_sample_goes_straight_through() {
        let mut r = Resequencer::<u8, u32>::new(8);
        assert_eq!(r.sample(1, 0, "a", 0), Step::Deliver(0));
        assert_eq!(r.sample(1, 1, "a", 1), Step::Deliver(1));
        assert_eq!(r.vehicle(&1), Some("a"));
        assert_eq!(r.finish(&1, 1), None);
        assert_eq!(r.miss(&1, 7), Some(7));
    }

    #[test]
    fn a_late_first_sample_waits_for_the_earlier_ones_and_all_go_in_order() {
        let mut r = Resequencer::<u8, usize>::new(8);
        let id = late(&mut r, 1, 3);
        assert_eq!(r.sample(1, 4, "a", 4), Step::Held);
        // a gap reported after 4 waits in its place
        assert_eq!(r.miss(&1, 100), None);
        assert_eq!(r.sample(1, 6, "a", 6), Step::Held);
        // the cache answers out of order, with a duplicate and one not asked for; a reply
        // of another recovery is not taken
        r.recovered(&1, id, 2, 2);
        r.recovered(&1, id, 0, 0);
        r.recovered(&1, id, 2, 99);
        r.recovered(&1, id, 5, 55);
        r.recovered(&1, id + 1, 1, 11);
        assert_eq!(r.finish(&1, id + 1), None);
        let out = r.finish(&1, id).unwrap();
        assert_eq!(out.items, vec![0, 2, 3, 4, 100, 6]);
        assert_eq!(out.missed, 1, "sample 1 was not recovered");
        assert_eq!(out.vehicle, "a");
        assert_eq!(r.sample(1, 7, "a", 7), Step::Deliver(7));
        // another publisher is not held by this one's recovery
        assert_eq!(r.sample(2, 0, "b", 8), Step::Deliver(8));
    }

    #[test]
    fn a_recovery_that_takes_too_long_lets_the_held_samples_go() {
        let mut r = Resequencer::<u8, usize>::new(8);
        let id = late(&mut r, 1, 10);
        r.recovered(&1, id, 9, 9);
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
        r.recovered(&1, id, 3, 3);
        assert_eq!(r.finish(&1, id), None);
    }

    #[test]
    fn a_far_first_sample_asks_for_at_most_the_held_bound() {
        let mut r = Resequencer::<u8, usize>::new(8);
        let step = r.sample(1, 1_000_000, "a", 0);
        let from = 1_000_000 - MAX_HELD as u32;
        assert!(
            matches!(step, Step::Recover { from_sn, before_sn: 1_000_000, .. } if from_sn == from),
            "{step:?}"
        );
    }

    #[test]
    fn beyond_the_recoveries_at_once_the_first_samples_are_counted_missed() {
        let mut r = Resequencer::<u16, usize>::new(1000);
        for k in 0..MAX_RECOVERING as u16 {
            assert!(matches!(r.sample(k, 5, "a", 5), Step::Recover { .. }));
        }
        let step = r.sample(999, 5, "b", 5);
        assert_eq!(
            step,
            Step::Release(Released {
                vehicle: "b".into(),
                missed: 5,
                items: vec![5]
            })
        );
        assert_eq!(r.sample(999, 6, "b", 6), Step::Deliver(6));
    }

    #[test]
    fn the_longest_silent_publisher_is_forgotten_at_the_limit_a_recovering_one_last() {
        let mut r = Resequencer::<u8, usize>::new(3);
        late(&mut r, 9, 4);
        r.sample(1, 0, "a", 0);
        r.sample(2, 0, "b", 0);
        r.sample(1, 1, "a", 1);
        // full: 2 is the longest silent of those not recovering (9 is older)
        r.sample(3, 0, "c", 0);
        assert_eq!(r.vehicle(&2), None);
        assert_eq!(r.vehicle(&9), Some("a"));
        // a recovering publisher goes only when every one is recovering
        let mut all = Resequencer::<u8, usize>::new(2);
        let first = late(&mut all, 1, 4);
        late(&mut all, 2, 4);
        assert!(matches!(all.sample(3, 4, "c", 4), Step::Recover { .. }));
        assert_eq!(all.vehicle(&1), None, "the oldest recovery made room");
        // its orphaned replies and end change nothing, nor a later recovery of it
        all.recovered(&1, first, 0, 0);
        assert_eq!(all.finish(&1, first), None);
        let again = late(&mut all, 1, 9);
        assert_eq!(all.finish(&1, first), None);
        assert_eq!(all.finish(&1, again).unwrap().missed, 9);
    }
}
