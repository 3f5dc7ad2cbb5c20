//! Cycle statistics: fixed histograms (no allocation after construction) of period jitter, wake-up
//! latency and step time, and per-node late/missing PDO counters.

use std::fmt;
use std::time::Duration;

use super::MAX_NODES;

/// Histogram bins of 1 µs each; larger values fall into the overflow bin (min and max stay exact).
pub const HISTOGRAM_BINS: usize = 2048;

/// A histogram of durations (absolute values in 1 µs bins) with exact signed min/max.
#[derive(Clone, PartialEq, Eq)]
pub struct Histogram {
    bins: [u32; HISTOGRAM_BINS],
    overflow: u64,
    count: u64,
    min_ns: i64,
    max_ns: i64,
    sum_abs_ns: u128,
}

impl fmt::Debug for Histogram {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Histogram")
            .field("count", &self.count)
            .field("min_ns", &self.min_ns)
            .field("max_ns", &self.max_ns)
            .field("p99_ns", &self.percentile_abs_ns(0.99))
            .field("overflow", &self.overflow)
            .finish()
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            bins: [0; HISTOGRAM_BINS],
            overflow: 0,
            count: 0,
            min_ns: i64::MAX,
            max_ns: i64::MIN,
            sum_abs_ns: 0,
        }
    }
}

impl Histogram {
    /// Records a signed value in ns (jitter may be negative); the bins hold |value|.
    pub fn record_ns(&mut self, v: i64) {
        self.count += 1;
        self.min_ns = self.min_ns.min(v);
        self.max_ns = self.max_ns.max(v);
        let abs = v.unsigned_abs();
        self.sum_abs_ns += u128::from(abs);
        let bin = (abs / 1000) as usize;
        if bin < HISTOGRAM_BINS {
            self.bins[bin] = self.bins[bin].saturating_add(1);
        } else {
            self.overflow += 1;
        }
    }

    /// Records a duration.
    pub fn record(&mut self, d: Duration) {
        self.record_ns(i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
    }

    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Smallest sample in ns (signed), `None` if empty.
    pub fn min_ns(&self) -> Option<i64> {
        (self.count > 0).then_some(self.min_ns)
    }

    /// Largest sample in ns (signed), `None` if empty.
    pub fn max_ns(&self) -> Option<i64> {
        (self.count > 0).then_some(self.max_ns)
    }

    /// Mean of |sample| in ns.
    pub fn mean_abs_ns(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum_abs_ns as f64 / self.count as f64)
    }

    /// Samples past the last bin (≥ 2.048 ms).
    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    /// The `p`-quantile of |sample| (0 < p ≤ 1), as the upper edge of its 1 µs bin, in ns. For a
    /// quantile in the overflow bin it returns the exact maximum |sample|.
    pub fn percentile_abs_ns(&self, p: f64) -> Option<u64> {
        if self.count == 0 {
            return None;
        }
        let rank = ((p.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                return Some((i as u64 + 1) * 1000);
            }
        }
        Some(self.min_ns.unsigned_abs().max(self.max_ns.unsigned_abs()))
    }
}

/// Everything the loop measures, kept on the real-time thread (boxed once before the loop).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CycleStats {
    /// The period the loop ran at (after the pace factor).
    pub period: Duration,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles whose work ended after the next cycle's start.
    pub overruns: u64,
    /// Cycles skipped to get back onto the schedule after overruns.
    pub skipped_cycles: u64,
    /// Cycles whose targets were sent after the deadline.
    pub deadline_misses: u64,
    /// Actual period minus nominal period (wake-up to wake-up), signed.
    pub jitter: Histogram,
    /// Wake-up time minus scheduled cycle start.
    pub wake_latency: Histogram,
    /// The engine's reported step time.
    pub step: Histogram,
    /// Whole cycle: wake-up to end of command handling.
    pub busy: Histogram,
    /// Per node slot: cycles its TPDO arrived late.
    pub pdo_late: [u64; MAX_NODES],
    /// Per node slot: cycles its TPDO was missing.
    pub pdo_missing: [u64; MAX_NODES],
    /// Events lost because the event queue was full or a cycle raised too many.
    pub events_dropped: u64,
    /// Reports lost because the report queue was full.
    pub reports_dropped: u64,
    /// Commands applied / refused by the engine.
    pub commands_applied: u64,
    /// Commands the engine refused.
    pub commands_refused: u64,
}

impl CycleStats {
    /// Empty statistics for a loop at `period`.
    pub fn new(period: Duration) -> CycleStats {
        CycleStats {
            period,
            cycles: 0,
            overruns: 0,
            skipped_cycles: 0,
            deadline_misses: 0,
            jitter: Histogram::default(),
            wake_latency: Histogram::default(),
            step: Histogram::default(),
            busy: Histogram::default(),
            pdo_late: [0; MAX_NODES],
            pdo_missing: [0; MAX_NODES],
            events_dropped: 0,
            reports_dropped: 0,
            commands_applied: 0,
            commands_refused: 0,
        }
    }

    /// The small `Copy` summary sent in reports.
    pub fn summary(&self) -> StatsSummary {
        StatsSummary {
            period: self.period,
            cycles: self.cycles,
            overruns: self.overruns,
            skipped_cycles: self.skipped_cycles,
            deadline_misses: self.deadline_misses,
            jitter_min_ns: self.jitter.min_ns().unwrap_or(0),
            jitter_max_ns: self.jitter.max_ns().unwrap_or(0),
            jitter_p99_ns: self.jitter.percentile_abs_ns(0.99).unwrap_or(0),
            wake_latency_p99_ns: self.wake_latency.percentile_abs_ns(0.99).unwrap_or(0),
            wake_latency_max_ns: self.wake_latency.max_ns().unwrap_or(0),
            step_p99_ns: self.step.percentile_abs_ns(0.99).unwrap_or(0),
            step_max_ns: self.step.max_ns().unwrap_or(0),
            pdo_late: self.pdo_late,
            pdo_missing: self.pdo_missing,
            events_dropped: self.events_dropped,
            reports_dropped: self.reports_dropped,
            commands_applied: self.commands_applied,
            commands_refused: self.commands_refused,
        }
    }
}

/// A `Copy` digest of [`CycleStats`] (what the supervisor logs and `clampd ctl status` shows).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StatsSummary {
    /// Loop period.
    pub period: Duration,
    /// Cycles run.
    pub cycles: u64,
    /// Overruns.
    pub overruns: u64,
    /// Cycles skipped after overruns.
    pub skipped_cycles: u64,
    /// Targets sent after the deadline.
    pub deadline_misses: u64,
    /// Smallest period jitter, ns (signed: a short period is negative).
    pub jitter_min_ns: i64,
    /// Largest period jitter, ns.
    pub jitter_max_ns: i64,
    /// 99th percentile of |jitter|, ns (1 µs resolution).
    pub jitter_p99_ns: u64,
    /// 99th percentile of the wake-up latency, ns.
    pub wake_latency_p99_ns: u64,
    /// Largest wake-up latency, ns.
    pub wake_latency_max_ns: i64,
    /// 99th percentile of the step time, ns.
    pub step_p99_ns: u64,
    /// Largest step time, ns.
    pub step_max_ns: i64,
    /// Per node slot: late TPDOs.
    pub pdo_late: [u64; MAX_NODES],
    /// Per node slot: missing TPDOs.
    pub pdo_missing: [u64; MAX_NODES],
    /// Events dropped.
    pub events_dropped: u64,
    /// Reports dropped.
    pub reports_dropped: u64,
    /// Commands applied.
    pub commands_applied: u64,
    /// Commands refused.
    pub commands_refused: u64,
}

impl fmt::Display for StatsSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "period {:.3} ms, {} cycles, {} overruns ({} skipped), {} deadline misses, \
             jitter min {:+.1} µs max {:+.1} µs p99 {:.0} µs, wake latency p99 {:.0} µs \
             max {:.1} µs, step p99 {:.0} µs max {:.1} µs, pdo late {} missing {}",
            self.period.as_secs_f64() * 1e3,
            self.cycles,
            self.overruns,
            self.skipped_cycles,
            self.deadline_misses,
            self.jitter_min_ns as f64 / 1e3,
            self.jitter_max_ns as f64 / 1e3,
            self.jitter_p99_ns as f64 / 1e3,
            self.wake_latency_p99_ns as f64 / 1e3,
            self.wake_latency_max_ns as f64 / 1e3,
            self.step_p99_ns as f64 / 1e3,
            self.step_max_ns as f64 / 1e3,
            self.pdo_late.iter().sum::<u64>(),
            self.pdo_missing.iter().sum::<u64>(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn p99_of_a_known_distribution_is_the_bin_edge_of_the_99th_sample() {
        let mut h = Histogram::default();
        // 990 samples at 10.5 µs, 10 samples at 500.5 µs.
        for _ in 0..990 {
            h.record_ns(10_500);
        }
        for _ in 0..10 {
            h.record_ns(-500_500);
        }
        assert_eq!(h.count(), 1000);
        assert_eq!(h.percentile_abs_ns(0.99), Some(11_000));
        assert_eq!(h.percentile_abs_ns(1.0), Some(501_000));
        assert_eq!(h.min_ns(), Some(-500_500));
        assert_eq!(h.max_ns(), Some(10_500));
    }

    #[test]
    fn samples_past_the_last_bin_are_counted_and_the_max_stays_exact() {
        let mut h = Histogram::default();
        h.record(Duration::from_millis(50));
        assert_eq!(h.overflow(), 1);
        assert_eq!(h.max_ns(), Some(50_000_000));
        assert_eq!(h.percentile_abs_ns(0.5), Some(50_000_000));
        assert_eq!(Histogram::default().percentile_abs_ns(0.99), None);
    }
}
