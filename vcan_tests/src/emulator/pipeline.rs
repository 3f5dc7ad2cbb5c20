//! The physics worker: a thread that steps the emulated world one control cycle on request, so the
//! physics of cycle k+1 runs on the second core while the daemon's engine computes cycle k.
//!
//! **Why this is exact.** In cyclic synchronous position mode the targets a drive receives in cycle k
//! act from SYNC k+1 on. When the emulator has answered SYNC k (sampled the state, sent the TPDOs and
//! taken over the targets received before SYNC k), everything the physics of the interval
//! [SYNC k, SYNC k+1] depends on is known: the state, the active targets, the joint modes, and the
//! scenario's physical events for that interval (applied by the caller before the request). The
//! engine's answer to SYNC k only matters from SYNC k+1 on. So the step can start at once, and the
//! emulator's next round waits for it instead of computing it: the same floating-point operations in
//! the same order, on another thread — results are bit-for-bit those of the sequential emulator.
//!
//! **Hand-off.** One atomic state word (idle → step → done) and the world behind an `RwLock` that the
//! worker write-locks only while stepping. Both sides spin briefly and then yield to the scheduler
//! (waits are tens of microseconds); a worker without requests for a while parks itself and is
//! unparked by the next request. No allocation per request.

use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, RwLock, Weak};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::physics::World;

const IDLE: u8 = 0;
/// Requested, not yet claimed by the worker.
const STEP: u8 = 1;
/// Claimed: the worker is stepping.
const RUNNING: u8 = 2;
const DONE: u8 = 3;
const STOP: u8 = 4;

/// Spins (busy-wait iterations, about 30 µs) before a waiting side starts yielding its core.
const SPINS: u32 = 500;
/// Yields before an idle worker parks (a paced run sleeps between cycles: the worker should not
/// burn its core meanwhile; a parked worker is unparked by the next request).
const YIELDS: u32 = 200;
/// Longest park of an idle worker (it is unparked by a request anyway).
const PARK: Duration = Duration::from_millis(2);

/// Requests not started ahead after waiting for the worker was found to cost more than the step.
const SUSPEND: u32 = 2000;
/// Steps collected before that comparison is trusted.
const EVIDENCE: u32 = 32;

/// What [`PhysicsWorker::start`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Start {
    /// The step runs ahead on the worker.
    Started,
    /// One is in flight already.
    Busy,
    /// Not started: on this machine, now, waiting for the worker costs more than stepping in the
    /// round (the worker gets a core only part of the time). Retried after [`SUSPEND`] requests.
    Suspended,
}

/// How a requested step ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Collected {
    /// Nothing was requested.
    Nothing,
    /// The worker stepped the world; it took this long there.
    Stepped(Duration),
    /// The worker had not started yet (no free core): the request was withdrawn, the caller steps.
    Withdrawn,
}

#[derive(Debug)]
struct Shared {
    state: AtomicU8,
    parked: AtomicBool,
    step_ns: AtomicU64,
}

/// A thread that steps a [`World`] one cycle per request.
#[derive(Debug)]
pub(crate) struct PhysicsWorker {
    shared: Arc<Shared>,
    handle: Option<JoinHandle<()>>,
    in_flight: bool,
    /// Withdraw a request the worker has not claimed yet and suspend the pipeline while waiting
    /// costs more than stepping (default), instead of always waiting for the worker.
    pub(crate) withdraw: bool,
    /// Of the last `evidence` collected steps, how many the round waited for longer than the step
    /// took.
    slow: u32,
    evidence: u32,
    suspended: u32,
}

impl PhysicsWorker {
    /// Starts the thread; it holds only a weak reference to the world and upgrades it per step.
    pub(crate) fn spawn(world: Weak<RwLock<World>>) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            state: AtomicU8::new(IDLE),
            parked: AtomicBool::new(false),
            step_ns: AtomicU64::new(0),
        });
        let s = Arc::clone(&shared);
        let handle = std::thread::Builder::new()
            .name("emulator-physics".into())
            .spawn(move || worker_loop(&s, &world))?;
        Ok(Self {
            shared,
            handle: Some(handle),
            in_flight: false,
            withdraw: true,
            slow: 0,
            evidence: 0,
            suspended: 0,
        })
    }

    /// Whether a requested step has not been collected with [`wait`](Self::wait) yet.
    pub(crate) fn in_flight(&self) -> bool {
        self.in_flight
    }

    /// Requests one [`World::step_cycle`] (or does nothing: one in flight, or suspended).
    pub(crate) fn start(&mut self) -> Start {
        if self.in_flight {
            return Start::Busy;
        }
        if self.withdraw && self.suspended > 0 {
            self.suspended -= 1;
            return Start::Suspended;
        }
        self.in_flight = true;
        self.shared.state.store(STEP, Ordering::SeqCst);
        if self.shared.parked.load(Ordering::SeqCst)
            && let Some(h) = &self.handle
        {
            h.thread().unpark();
        }
        Start::Started
    }

    /// Waits until no step is being computed (requested or running), without collecting it: the
    /// world's lock is then free, so readers never queue behind the worker's write lock.
    pub(crate) fn wait_settled(&self) {
        self.spin_while(|state| matches!(state, STEP | RUNNING));
    }

    /// Spins (then yields) while the worker's state satisfies `busy`, or until the worker is gone
    /// (it panicked: nothing will change the state any more).
    fn spin_while(&self, busy: impl Fn(u8) -> bool) {
        let mut spins = 0u32;
        while busy(self.shared.state.load(Ordering::Acquire)) {
            if self.handle.as_ref().is_none_or(JoinHandle::is_finished) {
                break;
            }
            if spins < SPINS {
                std::hint::spin_loop();
                spins += 1;
            } else {
                std::thread::yield_now();
            }
        }
    }

    /// Collects the requested step: withdraws it if the worker has not claimed it yet (then the
    /// caller steps the world itself: on a loaded machine the loop degrades to sequential, never
    /// below), else waits for it.
    pub(crate) fn wait(&mut self) -> Collected {
        if !self.in_flight {
            return Collected::Nothing;
        }
        self.in_flight = false;
        if self.withdraw
            && self
                .shared
                .state
                .compare_exchange(STEP, IDLE, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
        {
            return Collected::Withdrawn;
        }
        let waited = std::time::Instant::now();
        self.spin_while(|state| state != DONE);
        self.shared.state.store(IDLE, Ordering::Release);
        let step = Duration::from_nanos(self.shared.step_ns.load(Ordering::Relaxed));
        if self.withdraw {
            self.judge(waited.elapsed(), step);
        }
        Collected::Stepped(step)
    }

    /// Suspends the pipeline for a while when, for most of the last [`EVIDENCE`] steps, the round
    /// waited longer for a claimed step than the step took: the worker then loses its core
    /// mid-step (a loaded machine), and stepping in the round is faster. A majority, not a mean,
    /// so a single preemption does not suspend it. Only speed depends on this, never results.
    fn judge(&mut self, waited: Duration, step: Duration) {
        self.evidence += 1;
        if waited > step {
            self.slow += 1;
        }
        if self.evidence >= EVIDENCE {
            if 2 * self.slow > EVIDENCE {
                self.suspended = SUSPEND;
            }
            self.evidence = 0;
            self.slow = 0;
        }
    }
}

impl Drop for PhysicsWorker {
    fn drop(&mut self) {
        self.shared.state.store(STOP, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

fn worker_loop(s: &Shared, world: &Weak<RwLock<World>>) {
    let mut idle = 0u32;
    loop {
        match s.state.load(Ordering::Acquire) {
            STEP => {
                if s.state
                    .compare_exchange(STEP, RUNNING, Ordering::AcqRel, Ordering::Acquire)
                    .is_err()
                {
                    // Withdrawn by the emulator in the meantime.
                    continue;
                }
                let t = std::time::Instant::now();
                match world.upgrade() {
                    Some(w) => {
                        let mut g = w.write().unwrap_or_else(std::sync::PoisonError::into_inner);
                        g.step_cycle();
                    }
                    None => return,
                }
                let ns = u64::try_from(t.elapsed().as_nanos()).unwrap_or(u64::MAX);
                s.step_ns.store(ns, Ordering::Relaxed);
                // RUNNING → DONE only: a STOP stored while the step ran (the emulator dropped)
                // must not be overwritten — the worker would then park for ever and the drop's
                // join hang (seen once: a sweep test hung 15 min in `PhysicsWorker::drop`).
                if s.state
                    .compare_exchange(RUNNING, DONE, Ordering::AcqRel, Ordering::Acquire)
                    .is_err()
                {
                    return;
                }
                idle = 0;
            }
            STOP => return,
            _ => {
                idle = idle.saturating_add(1);
                if idle < SPINS {
                    std::hint::spin_loop();
                } else if idle < SPINS + YIELDS {
                    std::thread::yield_now();
                } else {
                    s.parked.store(true, Ordering::SeqCst);
                    let st = s.state.load(Ordering::SeqCst);
                    if st != STEP && st != STOP {
                        std::thread::park_timeout(PARK);
                    }
                    s.parked.store(false, Ordering::SeqCst);
                }
            }
        }
    }
}
