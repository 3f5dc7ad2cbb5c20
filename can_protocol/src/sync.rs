//! The SYNC producer (master side; one per bus, sent at the start of every cycle).

use crate::frame::Frame;
use crate::node::SYNC_ID;
use crate::time::Instant;
use std::time::Duration;

/// The SYNC frame (no counter: DLC 0, as the default topology's bus-load budget assumes).
pub const fn sync_frame() -> Frame {
    Frame::empty(SYNC_ID)
}

/// Produces SYNC at a fixed period (0x1006, communication cycle period).
///
/// `poll(now)` returns the SYNC frame when it is due. If polled late by more than a period, one
/// SYNC is sent and the missed ones are counted, not sent in a burst.
#[derive(Debug, Clone)]
pub struct SyncProducer {
    period: Duration,
    next: Option<Instant>,
    sent: u64,
    missed: u64,
}

impl SyncProducer {
    /// A producer with `period` (zero is treated as 1 µs).
    pub fn new(period: Duration) -> Self {
        Self {
            period: period.max(Duration::from_micros(1)),
            next: None,
            sent: 0,
            missed: 0,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The SYNC frame if one is due at `now` (the first poll sends at once).
    pub fn poll(&mut self, now: Instant) -> Option<Frame> {
        let due = self.next.unwrap_or(now);
        if now < due {
            return None;
        }
        let mut next = due + self.period;
        while next <= now {
            self.missed += 1;
            next = next + self.period;
        }
        self.next = Some(next);
        self.sent += 1;
        Some(sync_frame())
    }

    /// When the next SYNC is due (`None` before the first).
    pub fn next_due(&self) -> Option<Instant> {
        self.next
    }

    /// SYNC frames produced.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// Periods skipped because `poll` came too late.
    pub fn missed(&self) -> u64 {
        self.missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sync_is_produced_once_per_period_and_late_polls_skip_rather_than_burst() {
        let mut s = SyncProducer::new(Duration::from_millis(1));
        assert_eq!(s.poll(Instant::ZERO), Some(sync_frame()));
        assert_eq!(s.poll(Instant::from_micros(999)), None);
        assert!(s.poll(Instant::from_micros(1000)).is_some());
        // 3.5 periods late: one SYNC, two missed, next on the grid.
        assert!(s.poll(Instant::from_micros(4500)).is_some());
        assert_eq!(s.poll(Instant::from_micros(4600)), None);
        assert_eq!(s.missed(), 2);
        assert_eq!(s.next_due(), Some(Instant::from_micros(5000)));
        assert_eq!(s.sent(), 3);
        assert_eq!(sync_frame().id().raw(), 0x080);
        assert_eq!(sync_frame().dlc(), 0);
    }
}
