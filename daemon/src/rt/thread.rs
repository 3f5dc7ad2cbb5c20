//! The real-time thread: set-up, the cycle loop, the command port and the stop handshake.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rtrb::{Consumer, Producer, RingBuffer};

use super::stats::CycleStats;
use super::sys;
use super::{
    Command, CommandError, Cyclic, EngineState, Event, EventRecord, RtError, StatsSummary,
    StatusSnapshot,
};
use crate::config::Config;

/// Most commands applied between two cycles.
pub const MAX_COMMANDS_PER_CYCLE: usize = 4;

/// Stack prefaulted before the loop starts.
const PREFAULT_STACK_BYTES: usize = 256 * 1024;

/// Longest cycle period the loop runs (a slowed `--pace` included).
const MAX_PERIOD: Duration = Duration::from_secs(10);

/// Capacity of the report queue.
const REPORT_QUEUE: usize = 64;

/// How the loop runs.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopSettings {
    /// Cycle period (the configured one divided by the pace factor).
    pub period: Duration,
    /// Deadline for sending targets, as a fraction of the period after the cycle start.
    pub deadline_fraction: f64,
    /// SCHED_FIFO priority to request, or `None` for normal scheduling.
    pub fifo_priority: Option<i32>,
    /// CPU to pin to.
    pub cpu: Option<usize>,
    /// Call `mlockall` before the loop.
    pub lock_memory: bool,
    /// Event queue capacity.
    pub event_queue: usize,
    /// Command queue capacity (the reply queue has the same).
    pub command_queue: usize,
    /// A report (snapshot + statistics) every this many cycles.
    pub report_every: u32,
    /// Name of the thread.
    pub thread_name: String,
}

impl LoopSettings {
    /// Settings from the configuration, slowed by `pace` (0 < pace ≤ 1: `0.1` runs ten times
    /// slower than `cycle_rate_hz`).
    pub fn from_config(config: &Config, pace: f64) -> Result<LoopSettings, RtError> {
        if !(pace.is_finite() && pace > 0.0 && pace <= 1.0) {
            return Err(RtError::Setting {
                key: "--pace",
                value: pace.to_string(),
                reason: "must be in (0, 1] (a fraction of the configured cycle rate)",
            });
        }
        let rate = config.cycle_rate_hz * pace;
        // `Duration::from_secs_f64` panics on a non-finite, negative or huge value: convert
        // checked, and keep the period within what `check` accepts.
        let period = match Duration::try_from_secs_f64(1.0 / rate) {
            Ok(p) if rate.is_finite() && p <= MAX_PERIOD => p,
            _ => {
                return Err(RtError::Setting {
                    key: "--pace",
                    value: pace.to_string(),
                    reason: "slows the loop to a period over 10 s (pace × cycle_rate_hz must be ≥ 0.1 Hz)",
                });
            }
        };
        // One report per ~10 ms of loop time.
        let report_every = ((rate / 100.0).round() as u32).max(1);
        Ok(LoopSettings {
            period,
            deadline_fraction: config.rt.deadline_fraction,
            fifo_priority: Some(config.rt.priority),
            cpu: config.rt.cpu,
            lock_memory: config.rt.mlockall,
            event_queue: config.rt.event_queue,
            command_queue: config.rt.command_queue,
            report_every,
            thread_name: "clampd-rt".to_owned(),
        })
    }

    fn check(&self) -> Result<(), RtError> {
        if self.period.is_zero() || self.period > MAX_PERIOD {
            return Err(RtError::Setting {
                key: "period",
                value: format!("{:?}", self.period),
                reason: "must be in (0, 10 s]",
            });
        }
        if !(self.deadline_fraction > 0.0 && self.deadline_fraction <= 1.0) {
            return Err(RtError::Setting {
                key: "deadline_fraction",
                value: self.deadline_fraction.to_string(),
                reason: "must be in (0, 1]",
            });
        }
        if self.event_queue == 0 || self.command_queue == 0 || self.report_every == 0 {
            return Err(RtError::Setting {
                key: "queues",
                value: format!(
                    "events {} commands {} report_every {}",
                    self.event_queue, self.command_queue, self.report_every
                ),
                reason: "capacities and the report interval must be > 0",
            });
        }
        Ok(())
    }
}

/// What the real-time thread obtained from the system. When `problems` is not empty the loop runs
/// degraded (normal scheduling, or unpinned, or without locked memory) and the service warns.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RtSetup {
    /// `mlockall` succeeded.
    pub memory_locked: bool,
    /// The CPU the thread is pinned to.
    pub cpu: Option<usize>,
    /// The SCHED_FIFO priority obtained.
    pub fifo_priority: Option<i32>,
    /// What could not be set up, and why.
    pub problems: Vec<String>,
    /// The engine's answer to the initial `hold`.
    pub initial_hold: Option<Result<(), CommandError>>,
}

impl RtSetup {
    /// True if something requested could not be obtained.
    pub fn is_degraded(&self) -> bool {
        !self.problems.is_empty()
    }
}

/// A snapshot of the engine with the loop's statistics, sent every few cycles.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopReport {
    /// The engine's status.
    pub snapshot: StatusSnapshot,
    /// The loop's statistics so far.
    pub stats: StatsSummary,
}

/// The engine and the final statistics, returned when the loop stops.
#[derive(Debug)]
pub struct LoopExit<E> {
    /// The engine, after `safe_stop`.
    pub engine: E,
    /// The whole statistics.
    pub stats: Box<CycleStats>,
}

#[derive(Debug)]
struct Shared {
    cycles: AtomicU64,
    stop: AtomicBool,
    running: AtomicBool,
}

/// Read-only view of the loop for the supervisor: is it alive, how many cycles.
#[derive(Debug, Clone)]
pub struct LoopMonitor(Arc<Shared>);

impl LoopMonitor {
    /// Cycles run so far (advances once per cycle; the watchdog checks it).
    pub fn cycles(&self) -> u64 {
        self.0.cycles.load(Ordering::Acquire)
    }

    /// The loop thread is in its cycle loop (not yet stopped).
    pub fn is_running(&self) -> bool {
        self.0.running.load(Ordering::Acquire)
    }

    /// A stop was requested.
    pub fn stop_requested(&self) -> bool {
        self.0.stop.load(Ordering::Acquire)
    }
}

/// Stops the loop and takes back the engine.
#[derive(Debug)]
pub struct LoopStopper<E> {
    shared: Arc<Shared>,
    join: JoinHandle<LoopExit<E>>,
}

impl<E> LoopStopper<E> {
    /// Asks the loop to stop after the current cycle (it then holds and calls `safe_stop`).
    pub fn request_stop(&self) {
        self.shared.stop.store(true, Ordering::Release);
    }

    /// Requests the stop and waits up to `timeout` for the thread to finish.
    pub fn stop(self, timeout: Duration) -> Result<LoopExit<E>, RtError> {
        self.request_stop();
        let until = Instant::now() + timeout;
        while !self.join.is_finished() {
            if Instant::now() >= until {
                return Err(RtError::StopTimeout { timeout });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        self.join.join().map_err(|_| RtError::Panicked)
    }

    /// The thread has ended (normally or by a panic).
    pub fn is_finished(&self) -> bool {
        self.join.is_finished()
    }
}

#[derive(Debug, Clone, Copy)]
struct Envelope {
    id: u32,
    command: Command,
}

#[derive(Debug, Clone, Copy)]
struct Reply {
    id: u32,
    result: Result<(), CommandError>,
}

/// The non-real-time end of the command queue: sends a command and waits for the engine's answer.
#[derive(Debug)]
pub struct CommandPort {
    tx: Producer<Envelope>,
    rx: Consumer<Reply>,
    next_id: u32,
    monitor: LoopMonitor,
}

impl CommandPort {
    /// Queues `command` and waits up to `timeout` for the engine's reply. Replies to earlier
    /// requests that timed out are discarded.
    pub fn send(&mut self, command: Command, timeout: Duration) -> Result<(), CommandError> {
        if self.monitor.stop_requested() || !self.monitor.is_running() {
            return Err(CommandError::NotRunning);
        }
        self.next_id = self.next_id.wrapping_add(1);
        let id = self.next_id;
        if self.tx.push(Envelope { id, command }).is_err() {
            return Err(CommandError::QueueFull);
        }
        let until = Instant::now() + timeout;
        loop {
            while let Ok(reply) = self.rx.pop() {
                if reply.id == id {
                    return reply.result;
                }
            }
            if Instant::now() >= until {
                return Err(CommandError::Timeout {
                    timeout_ms: u32::try_from(timeout.as_millis()).unwrap_or(u32::MAX),
                });
            }
            if !self.monitor.is_running() {
                return Err(CommandError::NotRunning);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// A running loop: its queues, a monitor and the stopper.
#[derive(Debug)]
pub struct RtLoop<E> {
    /// Commands to the engine.
    pub commands: CommandPort,
    /// Events from the engine and the loop.
    pub events: Consumer<EventRecord>,
    /// Periodic reports (snapshot + statistics).
    pub reports: Consumer<LoopReport>,
    /// Liveness and cycle count.
    pub monitor: LoopMonitor,
    /// What the scheduling set-up obtained.
    pub setup: RtSetup,
    /// Stops the loop.
    pub stopper: LoopStopper<E>,
}

/// Starts the real-time thread running `engine`. Returns once the thread has set up its
/// scheduling and entered the loop (the engine has been told to hold).
pub fn spawn<E: Cyclic + 'static>(engine: E, settings: LoopSettings) -> Result<RtLoop<E>, RtError> {
    settings.check()?;
    let shared = Arc::new(Shared {
        cycles: AtomicU64::new(0),
        stop: AtomicBool::new(false),
        running: AtomicBool::new(false),
    });
    let (cmd_tx, cmd_rx) = RingBuffer::<Envelope>::new(settings.command_queue);
    let (reply_tx, reply_rx) = RingBuffer::<Reply>::new(settings.command_queue);
    let (ev_tx, ev_rx) = RingBuffer::<EventRecord>::new(settings.event_queue);
    let (rep_tx, rep_rx) = RingBuffer::<LoopReport>::new(REPORT_QUEUE);
    let (setup_tx, setup_rx) = std::sync::mpsc::sync_channel::<RtSetup>(1);
    let thread_shared = Arc::clone(&shared);
    let queues = Queues {
        commands: cmd_rx,
        replies: reply_tx,
        events: ev_tx,
        reports: rep_tx,
    };
    let join = std::thread::Builder::new()
        .name(settings.thread_name.clone())
        .spawn(move || run(engine, settings, thread_shared, queues, setup_tx))
        .map_err(RtError::Spawn)?;
    let setup = setup_rx.recv().map_err(|_| RtError::SetupLost)?;
    let monitor = LoopMonitor(Arc::clone(&shared));
    Ok(RtLoop {
        commands: CommandPort {
            tx: cmd_tx,
            rx: reply_rx,
            next_id: 0,
            monitor: monitor.clone(),
        },
        events: ev_rx,
        reports: rep_rx,
        monitor,
        setup,
        stopper: LoopStopper { shared, join },
    })
}

struct Queues {
    commands: Consumer<Envelope>,
    replies: Producer<Reply>,
    events: Producer<EventRecord>,
    reports: Producer<LoopReport>,
}

fn set_up_scheduling(s: &LoopSettings) -> RtSetup {
    let mut setup = RtSetup::default();
    if s.lock_memory {
        match sys::lock_memory() {
            Ok(()) => setup.memory_locked = true,
            Err(e) => setup.problems.push(format!(
                "mlockall failed ({e}): pages may fault in the loop (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)"
            )),
        }
    }
    if let Some(cpu) = s.cpu {
        match sys::pin_to_cpu(cpu) {
            Ok(()) => setup.cpu = Some(cpu),
            Err(e) => setup.problems.push(format!(
                "cannot pin the loop to CPU {cpu} ({e}): running unpinned"
            )),
        }
    }
    if let Some(prio) = s.fifo_priority {
        match sys::set_fifo(prio) {
            Ok(()) => setup.fifo_priority = Some(prio),
            Err(e) => setup.problems.push(format!(
                "cannot use SCHED_FIFO priority {prio} ({e}): running with normal scheduling (needs CAP_SYS_NICE or LimitRTPRIO)"
            )),
        }
    }
    sys::prefault_stack(PREFAULT_STACK_BYTES);
    setup
}

fn ns_u32_us(ns: u64) -> u32 {
    u32::try_from(ns / 1000).unwrap_or(u32::MAX)
}

fn run<E: Cyclic>(
    mut engine: E,
    s: LoopSettings,
    shared: Arc<Shared>,
    mut q: Queues,
    setup_tx: std::sync::mpsc::SyncSender<RtSetup>,
) -> LoopExit<E> {
    let mut setup = set_up_scheduling(&s);
    // Everything the loop needs is allocated here, before the first cycle.
    let mut stats = Box::new(CycleStats::new(s.period));
    let mut report = LoopReport::default();
    // Hold until told to clamp, unless start-up adopted a clamped object (a restart while
    // clamping): then the clamp goes on, a hold would give up its compliance.
    let mut first = StatusSnapshot::default();
    engine.snapshot(&mut first);
    setup.initial_hold =
        (first.state != EngineState::Clamped).then(|| engine.apply(&Command::Hold));
    shared.running.store(true, Ordering::Release);
    // The receiver only goes away if `spawn` itself is gone; the loop runs anyway.
    let _ = setup_tx.send(setup);
    drop(setup_tx);

    let period_ns = u64::try_from(s.period.as_nanos()).unwrap_or(u64::MAX);
    let deadline_offset = s.period.mul_f64(s.deadline_fraction);
    let base_ns = sys::monotonic_ns();
    let base = Instant::now();
    let mut n: u64 = 1;
    let mut prev: Option<(u64, u64)> = None; // (n, woke_ns) of the previous cycle

    while !shared.stop.load(Ordering::Acquire) {
        let sched_ns = base_ns + n * period_ns;
        sys::sleep_until_ns(sched_ns);
        let woke_ns = sys::monotonic_ns();
        let now = base + Duration::from_nanos(n * period_ns);
        let deadline = now + deadline_offset;

        let out = engine.cycle(now, deadline);
        let cycle = stats.cycles;
        stats.cycles += 1;

        // Statistics.
        stats
            .wake_latency
            .record_ns(woke_ns as i64 - sched_ns as i64);
        if let Some((pn, pwoke)) = prev {
            let expected = (n - pn) * period_ns;
            stats
                .jitter
                .record_ns((woke_ns - pwoke) as i64 - expected as i64);
        }
        prev = Some((n, woke_ns));
        stats.step.record(out.step_time);
        for slot in out.pdo_late.iter() {
            stats.pdo_late[slot.index()] += 1;
        }
        for slot in out.pdo_missing.iter() {
            stats.pdo_missing[slot.index()] += 1;
        }
        if let Some(sent) = out.targets_sent_at
            && sent > deadline
        {
            stats.deadline_misses += 1;
            let late = sent.duration_since(deadline);
            push_event(
                &mut q.events,
                &mut stats,
                cycle,
                Event::DeadlineMissed {
                    late_us: ns_u32_us(u64::try_from(late.as_nanos()).unwrap_or(u64::MAX)),
                },
            );
        }
        stats.events_dropped += u64::from(out.events.overflowed);
        for e in out.events.iter() {
            push_event(&mut q.events, &mut stats, cycle, *e);
        }

        // Operator commands, between cycles.
        let mut applied_any = false;
        for _ in 0..MAX_COMMANDS_PER_CYCLE {
            let Ok(env) = q.commands.pop() else { break };
            let result = engine.apply(&env.command);
            if result.is_ok() {
                stats.commands_applied += 1;
            } else {
                stats.commands_refused += 1;
            }
            // The reply queue is as large as the command queue; if the port vanished, drop it.
            let _ = q.replies.push(Reply { id: env.id, result });
            applied_any = true;
        }

        // Report.
        if applied_any || stats.cycles.is_multiple_of(u64::from(s.report_every)) {
            publish_report(&engine, &mut report, &mut stats, &mut q.reports);
        }
        shared.cycles.store(stats.cycles, Ordering::Release);

        // Schedule the next cycle; skip the cycles an overrun ate.
        let end_ns = sys::monotonic_ns();
        stats.busy.record_ns(end_ns as i64 - woke_ns as i64);
        n += 1;
        let next_ns = base_ns + n * period_ns;
        if end_ns > next_ns {
            stats.overruns += 1;
            let late = end_ns - next_ns;
            let skipped = late / period_ns + 1;
            stats.skipped_cycles += skipped;
            n += skipped;
            push_event(
                &mut q.events,
                &mut stats,
                cycle,
                Event::Overrun {
                    late_us: ns_u32_us(late),
                    skipped: u32::try_from(skipped).unwrap_or(u32::MAX),
                },
            );
        }
    }

    // Shutdown: hold (a clamped object stays clamped), then the engine's safe stop.
    let _ = engine.apply(&Command::Hold);
    engine.safe_stop();
    publish_report(&engine, &mut report, &mut stats, &mut q.reports);
    shared.running.store(false, Ordering::Release);
    LoopExit { engine, stats }
}

fn push_event(q: &mut Producer<EventRecord>, stats: &mut CycleStats, cycle: u64, event: Event) {
    if q.push(EventRecord { cycle, event }).is_err() {
        stats.events_dropped += 1;
    }
}

fn publish_report<E: Cyclic>(
    engine: &E,
    report: &mut LoopReport,
    stats: &mut CycleStats,
    q: &mut Producer<LoopReport>,
) {
    engine.snapshot(&mut report.snapshot);
    report.snapshot.cycle = stats.cycles;
    report.stats = stats.summary();
    if q.push(*report).is_err() {
        // The consumer only needs the latest report; count the loss for the summary.
        stats.reports_dropped += 1;
    }
}
