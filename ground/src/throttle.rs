//! Throttling of wrong API tokens: each address may fail [`ThrottleLimits::per_address`]
//! times in a window, and all addresses together [`ThrottleLimits::total`] times; beyond
//! that, token checks answer 429 until the window ends, right token or not (a guesser
//! learns nothing while throttled). The addresses followed are bounded: when the map is
//! full, the one whose window started first is forgotten.
//!
//! No clock of its own: every call takes `now`, so the tests step time.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How many wrong tokens are tolerated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrottleLimits {
    /// Failures per address per window.
    pub per_address: u32,
    /// Failures of all addresses together per window (a guesser with many addresses).
    pub total: u32,
    /// The window.
    pub window: Duration,
    /// Addresses followed at most.
    pub max_addresses: usize,
}

impl Default for ThrottleLimits {
    fn default() -> Self {
        Self {
            per_address: 5,
            total: 100,
            window: Duration::from_secs(60),
            max_addresses: 4096,
        }
    }
}

/// A window of failures: when it started and how many.
#[derive(Debug, Clone, Copy)]
struct Window {
    start: Instant,
    failures: u32,
}

impl Window {
    fn current(&mut self, now: Instant, length: Duration) -> &mut Self {
        if now.saturating_duration_since(self.start) >= length {
            *self = Window {
                start: now,
                failures: 0,
            };
        }
        self
    }

    fn retry_after(&self, now: Instant, length: Duration) -> Duration {
        length.saturating_sub(now.saturating_duration_since(self.start))
    }
}

#[derive(Debug)]
struct Inner {
    total: Window,
    addresses: HashMap<IpAddr, Window>,
    refused: u64,
}

/// The throttle shared by the API's handlers.
#[derive(Debug)]
pub struct Throttle {
    limits: ThrottleLimits,
    inner: Mutex<Inner>,
}

impl Throttle {
    /// A throttle with these limits, its windows starting at `now`.
    pub fn new(limits: ThrottleLimits, now: Instant) -> Self {
        Self {
            limits,
            inner: Mutex::new(Inner {
                total: Window {
                    start: now,
                    failures: 0,
                },
                addresses: HashMap::new(),
                refused: 0,
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // the state is counters only: a panic elsewhere cannot leave it inconsistent
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// `Err(retry_after)` when `addr` (or everyone) has failed too often in this window.
    pub fn check(&self, addr: Option<IpAddr>, now: Instant) -> Result<(), Duration> {
        let l = self.limits;
        let mut g = self.lock();
        let total = *g.total.current(now, l.window);
        let mut over = (total.failures >= l.total).then(|| total.retry_after(now, l.window));
        if let Some(w) = addr.and_then(|a| g.addresses.get_mut(&a)) {
            let w = *w.current(now, l.window);
            if w.failures >= l.per_address {
                over = over.max(Some(w.retry_after(now, l.window)));
            }
        }
        match over {
            Some(d) => {
                g.refused += 1;
                Err(d.max(Duration::from_secs(1)))
            }
            None => Ok(()),
        }
    }

    /// Counts a wrong token from `addr`.
    pub fn failed(&self, addr: Option<IpAddr>, now: Instant) {
        let l = self.limits;
        let mut g = self.lock();
        g.total.current(now, l.window).failures += 1;
        let Some(a) = addr else { return };
        if !g.addresses.contains_key(&a) && g.addresses.len() >= l.max_addresses {
            let oldest = g
                .addresses
                .iter()
                .min_by_key(|(_, w)| w.start)
                .map(|(k, _)| *k);
            if let Some(k) = oldest {
                g.addresses.remove(&k);
            }
        }
        let w = g.addresses.entry(a).or_insert(Window {
            start: now,
            failures: 0,
        });
        w.current(now, l.window).failures += 1;
    }

    /// Token checks refused so far.
    pub fn refused(&self) -> u64 {
        self.lock().refused
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(last: u8) -> Option<IpAddr> {
        Some(IpAddr::from([10, 0, 0, last]))
    }

    #[test]
    fn an_address_is_throttled_after_its_failures_until_the_window_ends() {
        let t0 = Instant::now();
        let th = Throttle::new(ThrottleLimits::default(), t0);
        for k in 0..5 {
            assert!(th.check(ip(1), t0).is_ok(), "attempt {k}");
            th.failed(ip(1), t0);
        }
        let wait = th.check(ip(1), t0 + Duration::from_secs(10)).unwrap_err();
        assert_eq!(wait, Duration::from_secs(50));
        // another address is not
        assert!(th.check(ip(2), t0).is_ok());
        // the window ends
        assert!(th.check(ip(1), t0 + Duration::from_secs(60)).is_ok());
        assert_eq!(th.refused(), 1);
    }

    #[test]
    fn many_addresses_together_are_throttled_and_the_map_stays_bounded() {
        let t0 = Instant::now();
        let limits = ThrottleLimits {
            max_addresses: 10,
            total: 30,
            ..Default::default()
        };
        let th = Throttle::new(limits, t0);
        for k in 0..30u8 {
            assert!(th.check(ip(k), t0).is_ok());
            th.failed(ip(k), t0 + Duration::from_millis(u64::from(k)));
        }
        assert!(th.lock().addresses.len() <= 10);
        assert!(th.check(ip(200), t0).is_err(), "30 failures in all");
        assert!(th.check(None, t0).is_err());
        assert!(th.check(ip(200), t0 + Duration::from_secs(61)).is_ok());
    }
}
