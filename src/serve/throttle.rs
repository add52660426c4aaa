//! The throttling of wrong tokens (issue 23): after [`MAX_FAILURES`] (by default;
//! `warpfit serve --max-wrong-tokens`, 0: never) wrong tokens from one address within
//! [`WINDOW`], that address is locked out for [`LOCKOUT`] — every request from it that shows
//! a token or needs one answers `429` with `Retry-After`, the right token too (else the
//! lockout would not slow a guesser: the right guess would still pass). Other
//! addresses are not affected, and reading what needs no token stays open to the locked
//! address. The table holds at most [`MAX_ADDRESSES`] addresses; entries whose window and
//! lockout are over are dropped, and when it is full the longest quiet one goes.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Wrong tokens from one address within [`WINDOW`] before the lockout.
pub const MAX_FAILURES: u32 = 10;
/// The window in which wrong tokens count.
pub const WINDOW: Duration = Duration::from_secs(60);
/// How long a lockout lasts.
pub const LOCKOUT: Duration = Duration::from_secs(60);
/// Most addresses remembered.
pub const MAX_ADDRESSES: usize = 4096;

#[derive(Clone, Copy, Debug)]
struct Entry {
    /// Start of the counting window.
    since: Instant,
    failures: u32,
    /// The last wrong token.
    last: Instant,
    locked_until: Option<Instant>,
}

impl Entry {
    fn expired(&self, now: Instant) -> bool {
        now.duration_since(self.since) > WINDOW && self.locked_until.is_none_or(|t| now >= t)
    }
}

/// Wrong tokens per address.
#[derive(Debug)]
pub struct Throttle {
    /// Wrong tokens within [`WINDOW`] before the lockout; 0: never locked out.
    limit: u32,
    table: Mutex<HashMap<IpAddr, Entry>>,
}

impl Default for Throttle {
    fn default() -> Self {
        Throttle::new(MAX_FAILURES)
    }
}

impl Throttle {
    /// Locks out after `limit` wrong tokens (`warpfit serve --max-wrong-tokens`; 0: never).
    pub fn new(limit: u32) -> Self {
        Throttle {
            limit,
            table: Mutex::new(HashMap::new()),
        }
    }

    /// How long `addr` is still locked out, if it is.
    pub fn locked(&self, addr: IpAddr, now: Instant) -> Option<Duration> {
        let table = self.table.lock().unwrap_or_else(|p| p.into_inner());
        let until = table.get(&addr)?.locked_until?;
        (now < until).then(|| until - now)
    }

    /// Counts a wrong token from `addr`; the lockout's length when this one starts it.
    pub fn failed(&self, addr: IpAddr, now: Instant) -> Option<Duration> {
        if self.limit == 0 {
            return None;
        }
        let mut table = self.table.lock().unwrap_or_else(|p| p.into_inner());
        if !table.contains_key(&addr) && table.len() >= MAX_ADDRESSES {
            table.retain(|_, e| !e.expired(now));
            if table.len() >= MAX_ADDRESSES {
                let quiet = table.iter().min_by_key(|(_, e)| e.last).map(|(a, _)| *a);
                if let Some(a) = quiet {
                    table.remove(&a);
                }
            }
        }
        let e = table.entry(addr).or_insert(Entry {
            since: now,
            failures: 0,
            last: now,
            locked_until: None,
        });
        if e.expired(now) {
            *e = Entry {
                since: now,
                failures: 0,
                last: now,
                locked_until: None,
            };
        }
        e.failures += 1;
        e.last = now;
        if e.failures >= self.limit && e.locked_until.is_none_or(|t| now >= t) {
            e.locked_until = Some(now + LOCKOUT);
            // the next window starts with the lockout's end
            e.since = now + LOCKOUT;
            e.failures = 0;
            return Some(LOCKOUT);
        }
        None
    }

    /// Addresses remembered.
    pub fn len(&self) -> usize {
        self.table.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::Ipv4Addr;

    #[test]
    fn ten_wrong_tokens_lock_one_address_out_for_a_while_and_no_other() {
        let t = Throttle::default();
        let (a, b) = (
            IpAddr::V4(Ipv4Addr::new(10, 0, 0, 1)),
            IpAddr::V4(Ipv4Addr::new(10, 0, 0, 2)),
        );
        let t0 = Instant::now();
        for i in 1..MAX_FAILURES {
            assert_eq!(t.failed(a, t0 + Duration::from_millis(u64::from(i))), None);
            assert_eq!(t.locked(a, t0), None);
        }
        assert_eq!(t.failed(a, t0 + Duration::from_secs(1)), Some(LOCKOUT));
        let later = t0 + Duration::from_secs(2);
        assert!(t.locked(a, later).is_some_and(|d| d <= LOCKOUT));
        assert_eq!(t.locked(b, later), None);
        // over after the lockout
        let after = t0 + Duration::from_secs(1) + LOCKOUT;
        assert_eq!(t.locked(a, after), None);
        // wrong tokens spread wider than the window never lock out
        let c = IpAddr::V4(Ipv4Addr::new(10, 0, 0, 3));
        for i in 0..3 * MAX_FAILURES {
            let at = t0 + WINDOW / (MAX_FAILURES - 2) * i;
            assert_eq!(t.failed(c, at), None, "failure {i}");
        }
    }

    #[test]
    fn a_limit_of_zero_never_locks_out() {
        let t = Throttle::new(0);
        let a = IpAddr::V4(Ipv4Addr::LOCALHOST);
        let t0 = Instant::now();
        for _ in 0..100 {
            assert_eq!(t.failed(a, t0), None);
        }
        assert_eq!(t.locked(a, t0), None);
        assert!(t.is_empty());
    }

    #[test]
    fn the_table_is_capped() {
        let t = Throttle::default();
        let t0 = Instant::now();
        for i in 0..(MAX_ADDRESSES as u32 + 100) {
            let a = IpAddr::V4(Ipv4Addr::from(0x0a00_0000 + i));
            t.failed(a, t0 + Duration::from_micros(u64::from(i)));
        }
        assert_eq!(t.len(), MAX_ADDRESSES);
        // an expired table empties for a newcomer
        let late = t0 + WINDOW + LOCKOUT + Duration::from_secs(1);
        t.failed(IpAddr::V4(Ipv4Addr::new(192, 168, 0, 1)), late);
        assert_eq!(t.len(), 1);
    }
}
