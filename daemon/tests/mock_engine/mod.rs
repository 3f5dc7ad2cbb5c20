//! A mock engine for the service-layer tests: a small state machine with the engine's command
//! rules, programmable per-cycle work, stalls and missing PDOs, and a probe the test reads.

#![allow(dead_code)] // each test binary uses a different part

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use clampd::config::LiveGains;
use clampd::logging::FrameTap;
use clampd::rt::{
    BusIndex, Command, CommandError, CycleOutcome, Cyclic, EngineState, Event, NmtState,
    NodeHealth, NodeSlot, ObjectPose, StatusSnapshot,
};

/// What the test can observe and steer while the engine runs on the RT thread.
#[derive(Debug, Default)]
pub struct Probe {
    /// Cycles the engine ran.
    pub cycles: AtomicU64,
    /// `safe_stop` calls.
    pub safe_stops: AtomicU32,
    /// The command applied right before `safe_stop` was `hold`.
    pub hold_before_safe_stop: AtomicBool,
    /// The object is clamped (survives hold and safe stop).
    pub clamped: AtomicBool,
    /// `force_kp` of the gains in use, as f64 bits.
    pub force_kp_bits: AtomicU64,
    /// Reloads applied.
    pub reloads: AtomicU32,
    /// Next cycle sleeps this many ms (then it is cleared).
    pub stall_ms: AtomicU64,
    /// Every this many cycles a cycle busy-waits `slow_cycle_us` (0 = never).
    pub slow_every: AtomicU64,
    /// Busy-wait of a slow cycle, µs.
    pub slow_cycle_us: AtomicU64,
    /// Slow cycles run.
    pub slow_cycles: AtomicU64,
    /// Every this many cycles node slot 3's TPDO is reported missing (0 = never).
    pub missing_every: AtomicU64,
    /// Missing TPDOs reported.
    pub missing_reported: AtomicU64,
}

impl Probe {
    /// The gains' `force_kp` currently in use.
    pub fn force_kp(&self) -> f64 {
        f64::from_bits(self.force_kp_bits.load(Ordering::Acquire))
    }
}

/// The mock engine.
#[derive(Debug)]
pub struct MockEngine {
    pub probe: Arc<Probe>,
    state: EngineState,
    last_command: Option<Command>,
    desired: ObjectPose,
    recording: bool,
    gains: LiveGains,
    /// Work per normal cycle (busy-wait), to have a non-zero step time.
    pub work: Duration,
    /// Called on the RT thread at the start of each cycle (e.g. to mark the thread for an
    /// allocation counter).
    pub on_cycle: Option<fn()>,
    /// Called in `safe_stop`.
    pub on_stop: Option<fn()>,
    /// Where to log bus frames: a SYNC on bus 0 per cycle.
    pub tap: Option<FrameTap>,
}

impl MockEngine {
    pub fn new(gains: LiveGains) -> (MockEngine, Arc<Probe>) {
        let probe = Arc::new(Probe::default());
        probe
            .force_kp_bits
            .store(gains.force_kp.to_bits(), Ordering::Release);
        (
            MockEngine {
                probe: Arc::clone(&probe),
                state: EngineState::Starting,
                last_command: None,
                desired: ObjectPose {
                    position: [0.5, 0.0, 0.3],
                    rpy: [0.0, 0.0, 0.0],
                },
                recording: false,
                gains,
                work: Duration::from_micros(20),
                on_cycle: None,
                on_stop: None,
                tap: None,
            },
            probe,
        )
    }

    pub fn state(&self) -> EngineState {
        self.state
    }
}

fn spin(d: Duration) {
    let t = Instant::now();
    while t.elapsed() < d {
        std::hint::spin_loop();
    }
}

impl Cyclic for MockEngine {
    fn cycle(&mut self, _now: Instant, _deadline: Instant) -> CycleOutcome {
        if let Some(f) = self.on_cycle {
            f();
        }
        let t0 = Instant::now();
        let n = self.probe.cycles.fetch_add(1, Ordering::AcqRel) + 1;
        let stall = self.probe.stall_ms.swap(0, Ordering::AcqRel);
        if stall > 0 {
            std::thread::sleep(Duration::from_millis(stall));
        }
        let mut out = CycleOutcome::default();
        if let Some(tap) = &mut self.tap {
            tap.record(BusIndex(0), 0x080, &[]);
        }
        let slow_every = self.probe.slow_every.load(Ordering::Acquire);
        if slow_every > 0 && n.is_multiple_of(slow_every) {
            spin(Duration::from_micros(
                self.probe.slow_cycle_us.load(Ordering::Acquire),
            ));
            self.probe.slow_cycles.fetch_add(1, Ordering::AcqRel);
        } else {
            spin(self.work);
        }
        let missing_every = self.probe.missing_every.load(Ordering::Acquire);
        if missing_every > 0 && n.is_multiple_of(missing_every) {
            let slot = NodeSlot::new(3).expect("slot 3");
            out.pdo_missing.insert(slot);
            out.events.push(Event::PdoMissing {
                node: slot,
                cycles: 1,
            });
            self.probe.missing_reported.fetch_add(1, Ordering::AcqRel);
        }
        out.step_time = t0.elapsed();
        out.targets_sent_at = Some(Instant::now());
        out
    }

    fn apply(&mut self, cmd: &Command) -> Result<(), CommandError> {
        let from = self.state;
        let r = match (*cmd, self.state) {
            (Command::Hold, _) => {
                self.state = EngineState::Hold;
                Ok(())
            }
            (Command::Clamp, EngineState::Hold) => {
                self.state = EngineState::Clamped;
                self.probe.clamped.store(true, Ordering::Release);
                Ok(())
            }
            (Command::Release, EngineState::Clamped) => {
                self.state = EngineState::Hold;
                self.probe.clamped.store(false, Ordering::Release);
                Ok(())
            }
            (Command::MoveObject(p), EngineState::Clamped) => {
                self.desired = p;
                Ok(())
            }
            (Command::ReloadGains(g), _) => {
                self.gains = g;
                self.probe
                    .force_kp_bits
                    .store(g.force_kp.to_bits(), Ordering::Release);
                self.probe.reloads.fetch_add(1, Ordering::AcqRel);
                Ok(())
            }
            (Command::RecordStart, _) => {
                self.recording = true;
                Ok(())
            }
            (Command::RecordStop, _) => {
                self.recording = false;
                Ok(())
            }
            (Command::ResetFault, _) => Ok(()),
            (c, s) => Err(CommandError::NotAllowed {
                command: c.name(),
                state: s,
            }),
        };
        if r.is_ok() {
            self.last_command = Some(*cmd);
        }
        let _ = from;
        r
    }

    fn snapshot(&self, out: &mut StatusSnapshot) {
        out.state = self.state;
        out.fault = None;
        out.node_count = 16;
        for h in out.nodes.iter_mut().take(16) {
            *h = NodeHealth {
                nmt: NmtState::Operational,
                heartbeat_ok: true,
                pdo_ok: true,
                fault: false,
                missing_streak: 0,
            };
        }
        out.internal_force_n = if self.probe.clamped.load(Ordering::Acquire) {
            self.gains.constant_force
        } else {
            0.0
        };
        out.internal_force_target_n = out.internal_force_n;
        out.object_pose = self.desired;
        out.object_pose_desired = self.desired;
        out.recording = self.recording;
    }

    fn safe_stop(&mut self) {
        if let Some(f) = self.on_stop {
            f();
        }
        self.probe
            .hold_before_safe_stop
            .store(self.last_command == Some(Command::Hold), Ordering::Release);
        self.probe.safe_stops.fetch_add(1, Ordering::AcqRel);
        self.state = EngineState::Stopped;
    }
}
