//! When to ask the agents' spools again (a resync), sans IO: when a robot comes up and on a
//! period, but never more than one resync in flight and never two starts closer than
//! [`MIN_GAP`]. Requests in between are not lost: they make one resync, due once the gap has
//! passed. A thousand robot tokens appearing at once (or an intruder's token churn) thus cost
//! one query of every spool, not a thousand.

use std::time::{Duration, Instant};

/// The least time between the starts of two resyncs.
pub const MIN_GAP: Duration = Duration::from_secs(2);

/// What the collector should do about a resync.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Start one now (and tell [`ResyncGate::finished`] when its answers are in).
    Start,
    /// One is running, or one started too recently: it is due at this time.
    Later(Instant),
    /// Nothing to do.
    Idle,
}

/// The state of resyncs: one in flight or not, the last start, a request waiting.
#[derive(Debug, Default)]
pub struct ResyncGate {
    in_flight: bool,
    last_start: Option<Instant>,
    pending: bool,
    started: u64,
}

impl ResyncGate {
    pub fn new() -> ResyncGate {
        ResyncGate::default()
    }

    /// A resync is wanted at `now` (a robot came up, the period elapsed).
    pub fn request(&mut self, now: Instant) -> Decision {
        self.pending = true;
        self.poll(now)
    }

    /// The resync in flight has all its answers.
    pub fn finished(&mut self, now: Instant) -> Decision {
        self.in_flight = false;
        self.poll(now)
    }

    /// Whether a waiting request may start at `now`.
    pub fn poll(&mut self, now: Instant) -> Decision {
        if !self.pending {
            return Decision::Idle;
        }
        if self.in_flight {
            // Due when it finishes: `finished` says so.
            return Decision::Later(now + MIN_GAP);
        }
        match self.last_start {
            Some(last) if now < last + MIN_GAP => Decision::Later(last + MIN_GAP),
            _ => {
                self.pending = false;
                self.in_flight = true;
                self.last_start = Some(now);
                self.started += 1;
                Decision::Start
            }
        }
    }

    /// Resyncs started so far.
    pub fn started(&self) -> u64 {
        self.started
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_of_requests_makes_one_resync_now_and_one_after_the_gap() {
        let t0 = Instant::now();
        let mut gate = ResyncGate::new();
        assert_eq!(gate.request(t0), Decision::Start);
        // 999 robots come up while it runs.
        for k in 1..1000 {
            let now = t0 + Duration::from_millis(k);
            assert!(matches!(gate.request(now), Decision::Later(_)));
        }
        // It finishes 1.5 s in: the waiting requests make one resync, at 2 s.
        let done = t0 + Duration::from_millis(1500);
        assert_eq!(gate.finished(done), Decision::Later(t0 + MIN_GAP));
        assert_eq!(
            gate.poll(t0 + Duration::from_millis(1999)),
            Decision::Later(t0 + MIN_GAP)
        );
        assert_eq!(gate.poll(t0 + MIN_GAP), Decision::Start);
        assert_eq!(gate.poll(t0 + MIN_GAP), Decision::Idle, "once");
        assert_eq!(
            gate.finished(t0 + MIN_GAP + Duration::from_millis(10)),
            Decision::Idle
        );
        assert_eq!(gate.started(), 2);
    }

    #[test]
    fn requests_far_apart_each_start_one() {
        let t0 = Instant::now();
        let mut gate = ResyncGate::new();
        for k in 0..5 {
            let now = t0 + MIN_GAP * (2 * k);
            assert_eq!(gate.request(now), Decision::Start);
            assert_eq!(
                gate.finished(now + Duration::from_millis(100)),
                Decision::Idle
            );
        }
        assert_eq!(gate.started(), 5);
    }
}
