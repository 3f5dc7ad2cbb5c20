//! The real-time loop: a dedicated thread on absolute deadlines, scheduling set-up, cycle statistics,
//! and the lock-free queues that carry events and telemetry off the real-time thread.
//!
//! # The seam
//! The loop runs any [`Cyclic`]: the engine (robot or simulation) and test mocks. Everything that
//! crosses the thread boundary is `Copy` and fixed-size ([`Command`], [`CycleOutcome`], [`Event`],
//! [`StatusSnapshot`]) and travels through preallocated single-producer single-consumer queues
//! (`rtrb`), so the real-time thread never allocates, blocks, logs or formats a string after start-up.
//!
//! # The loop ([`spawn`])
//! On its own thread: optional `mlockall`, CPU affinity and `SCHED_FIFO` (each when permitted; when
//! not, the loop runs in a degraded-but-working mode and [`RtSetup`] says why, so the service warns
//! once), a prefaulted stack, then for cycle n:
//! 1. sleep until `t0 + n·T` with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`,
//! 2. `engine.cycle(now = t0 + n·T, deadline = now + deadline_fraction·T)`,
//! 3. statistics: period jitter, wake-up latency, step time, late/missing PDOs per node, overruns,
//! 4. apply the queued operator commands (a few per cycle), reply to each,
//! 5. every few cycles, a [`LoopReport`] (snapshot + statistics summary) to the supervisor.
//!
//! An overrun (the cycle's work ended after the next cycle's start) skips the cycles it ate: the
//! schedule stays on the `t0 + n·T` grid, it never runs cycles back to back to catch up.
//!
//! # Pace
//! For tests on a loaded machine (the HIL suite), [`LoopSettings::period`] can be longer than the
//! configured one: `clampd run --pace 0.1` runs a 1 kHz configuration at 100 Hz wall clock.

mod stats;
mod sys;
mod thread;

pub use stats::{CycleStats, Histogram, StatsSummary};
pub use thread::{
    CommandPort, LoopExit, LoopMonitor, LoopReport, LoopSettings, LoopStopper, RtLoop, RtSetup,
    spawn,
};

use std::time::{Duration, Instant};

use crate::config::LiveGains;

/// Puts the calling thread under normal scheduling (SCHED_OTHER). The service calls it first on
/// its main thread: systemd starts the process under SCHED_FIFO (`CPUSchedulingPolicy=fifo`), and
/// only the cyclic thread should stay real-time; threads spawned afterwards inherit SCHED_OTHER.
pub fn use_normal_scheduling() -> std::io::Result<()> {
    sys::set_normal()
}

/// Most nodes (joints + sensors) the per-node counters track.
pub const MAX_NODES: usize = 32;

/// Most events one cycle can report; more are counted in [`EventBuf::overflowed`].
pub const MAX_EVENTS_PER_CYCLE: usize = 8;

/// What the real-time thread runs once per cycle. Implemented by the engine (robot or simulation)
/// and by test mocks.
pub trait Cyclic: Send {
    /// One cycle. `now` = this cycle's absolute start, `deadline` = latest time to have sent the
    /// targets. Must not allocate, block on I/O other than the CAN bus, log, or do SDO.
    fn cycle(&mut self, now: Instant, deadline: Instant) -> CycleOutcome;
    /// Apply an operator command between cycles (from the command queue), on the RT thread.
    fn apply(&mut self, cmd: &Command) -> Result<(), CommandError>;
    /// Copy a status snapshot (state, faults, per-node health, internal force, object pose) into
    /// `out`.
    fn snapshot(&self, out: &mut StatusSnapshot);
    /// Bring everything to a safe hold (object kept clamped), then quick stop with hold. Called on
    /// shutdown.
    fn safe_stop(&mut self);
}

/// Index of a node in the configuration's node table ([`crate::config::Config::node_table`]:
/// joints in configuration order, then sensors). Names are looked up off the real-time thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeSlot(u8);

impl NodeSlot {
    /// A slot, if `index < MAX_NODES`.
    pub const fn new(index: usize) -> Option<NodeSlot> {
        if index < MAX_NODES {
            Some(NodeSlot(index as u8))
        } else {
            None
        }
    }

    /// The index into the node table.
    pub const fn index(self) -> usize {
        self.0 as usize
    }
}

/// Index of a bus in the configuration's `[[bus]]` list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BusIndex(pub u8);

/// Index of a joint, 0..=13, in the order of CONVENTIONS.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct JointIndex(u8);

impl JointIndex {
    /// A joint index, if `index < 14`.
    pub const fn new(index: usize) -> Option<JointIndex> {
        if index < 14 {
            Some(JointIndex(index as u8))
        } else {
            None
        }
    }

    /// The index, 0..=13.
    pub const fn index(self) -> usize {
        self.0 as usize
    }

    /// The joint's name (`left_j1` …).
    pub fn name(self) -> &'static str {
        crate::config::JOINT_NAMES[self.index()]
    }
}

/// A set of node slots (bit i = slot i).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeSet(u32);

impl NodeSet {
    /// The empty set.
    pub const EMPTY: NodeSet = NodeSet(0);

    /// Adds a node.
    pub fn insert(&mut self, slot: NodeSlot) {
        self.0 |= 1 << slot.0;
    }

    /// Whether the node is in the set.
    pub fn contains(self, slot: NodeSlot) -> bool {
        self.0 & (1 << slot.0) != 0
    }

    /// Number of nodes in the set.
    pub fn len(self) -> u32 {
        self.0.count_ones()
    }

    /// Whether the set is empty.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The slots in the set, ascending.
    pub fn iter(self) -> impl Iterator<Item = NodeSlot> {
        (0..MAX_NODES as u8)
            .filter(move |i| self.0 & (1 << i) != 0)
            .map(NodeSlot)
    }
}

/// The engine's state as the operator sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EngineState {
    /// Start-up not finished.
    #[default]
    Starting,
    /// Holding the current position (the state after start-up and after `hold`).
    Hold,
    /// Pads moving towards the object along their normals until contact.
    Approach,
    /// Internal force target ramping up.
    Squeeze,
    /// Start-up measures the pad forces, with every drive that holds (a restart while holding)
    /// at its own target and before any NMT command to a drive that holds nothing, then decides
    /// between Clamped (an object is clamped, every drive holds), a refusal (an object is
    /// clamped, a drive holds nothing) and the normal start-up to Hold.
    Adopting,
    /// The full compliant controller holds the object.
    Clamped,
    /// Squeeze ramping down, pads opening.
    Release,
    /// A fault stopped the motion; holding. Needs `reset-fault`.
    Fault,
    /// `safe_stop` ran: drives quick-stopped with hold.
    Stopped,
}

impl EngineState {
    /// Lower-case name for logs and the ctl protocol.
    pub const fn name(self) -> &'static str {
        match self {
            EngineState::Starting => "starting",
            EngineState::Hold => "hold",
            EngineState::Approach => "approach",
            EngineState::Squeeze => "squeeze",
            EngineState::Adopting => "adopting",
            EngineState::Clamped => "clamped",
            EngineState::Release => "release",
            EngineState::Fault => "fault",
            EngineState::Stopped => "stopped",
        }
    }
}

/// Which solver stage failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolverStage {
    /// Eq. (9): internal-force optimization.
    InternalForce,
    /// Eq. (14): HQP level 1.
    HqpLevel1,
    /// Eq. (15): HQP level 2.
    HqpLevel2,
}

/// A fault, a recovery or a notable change raised on the real-time thread. `Copy`; names are
/// looked up off the real-time thread (see [`crate::logging`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The bus went bus-off.
    BusOff {
        /// The bus.
        bus: BusIndex,
    },
    /// The bus controller is error-passive.
    BusErrorPassive {
        /// The bus.
        bus: BusIndex,
    },
    /// The bus is back to error-active after bus-off or error-passive.
    BusRecovered {
        /// The bus.
        bus: BusIndex,
    },
    /// The transmit queue was full (ENOBUFS): frames were not sent.
    TxQueueFull {
        /// The bus.
        bus: BusIndex,
    },
    /// No heartbeat from the node within `faults.heartbeat_timeout_ms`.
    HeartbeatLost {
        /// The node.
        node: NodeSlot,
    },
    /// Heartbeats from the node again.
    HeartbeatRestored {
        /// The node.
        node: NodeSlot,
    },
    /// The node sent a boot-up message while running (it reset).
    NodeRebooted {
        /// The node.
        node: NodeSlot,
    },
    /// The node's TPDO was missing for `faults.pdo_missing_cycles` consecutive cycles.
    PdoMissing {
        /// The node.
        node: NodeSlot,
        /// Consecutive cycles without its TPDO.
        cycles: u32,
    },
    /// The node's TPDO arrives again.
    PdoRestored {
        /// The node.
        node: NodeSlot,
    },
    /// An EMCY message.
    Emergency {
        /// The node.
        node: NodeSlot,
        /// The EMCY error code.
        error_code: u16,
        /// The error register (0x1001).
        error_register: u8,
    },
    /// A drive entered the CiA 402 Fault state.
    DriveFault {
        /// The joint.
        joint: JointIndex,
        /// The statusword.
        statusword: u16,
    },
    /// An error of the CANopen master while running, about one node: a drive that did not reach
    /// its CiA 402 goal in time (`drive_timeout`, e.g. stuck in Fault after a `reset-fault`), a
    /// position outside its count range, or a node whose set-up after a reboot failed
    /// (`sdo_abort`, `sdo_timeout`, `node_timeout`, ...). Before, the cyclic path dropped these.
    NodeError {
        /// The node.
        node: NodeSlot,
        /// [`can_protocol::Error::kind`].
        kind: &'static str,
        /// For `drive_timeout`: the CiA 402 state the drive stayed in.
        stuck: Option<can_protocol::cia402::DriveState>,
    },
    /// An error of the CANopen master while running that names no node of the configuration.
    MasterError {
        /// The bus whose master reported it.
        bus: BusIndex,
        /// [`can_protocol::Error::kind`].
        kind: &'static str,
    },
    /// No fresh F/T sample for `faults.ft_stale_cycles` cycles.
    FtStale {
        /// The sensor's node.
        node: NodeSlot,
        /// Consecutive cycles without a fresh sample.
        cycles: u32,
    },
    /// The F/T sensor reports saturation or delivers non-finite values: force control is blind.
    FtSaturated {
        /// The sensor's node.
        node: NodeSlot,
    },
    /// The F/T sensor delivers fresh samples again.
    FtRestored {
        /// The sensor's node.
        node: NodeSlot,
    },
    /// A joint is within `faults.joint_limit_margin_rad` of a position limit.
    JointNearLimit {
        /// The joint.
        joint: JointIndex,
        /// Its position, rad.
        position: f64,
        /// The limit it is near, rad.
        limit: f64,
    },
    /// A pad lost contact with the object while clamped.
    ContactLost {
        /// 0 left, 1 right.
        arm: u8,
    },
    /// The object slid in the grip (a warning, once per slip episode; `control::slip`): the
    /// estimated slide passed `slip.event_distance`.
    Slip {
        /// The pad with the larger tangential/normal ratio: 0 left, 1 right.
        arm: u8,
        /// Estimated slip distance of the episode (a lower bound), m.
        distance: f64,
        /// Estimated slip speed, m/s.
        speed: f64,
        /// Measured squeeze at the time, N.
        squeeze: f64,
    },
    /// The object keeps sliding with the squeeze at `contact.f_max` for `slip.lost_time`: the
    /// grip cannot hold it (a fault; the controller holds).
    ObjectLost {
        /// Estimated slip distance so far, m.
        distance: f64,
    },
    /// The grasp matrix Q (eq. 5) is ill-conditioned: the pad poses do not form a valid grasp.
    GraspInvalid,
    /// The squeeze target is held at `contact.f_max` (a warning, raised once per episode): eq. (9)'s
    /// optimum lies above it, or (`beyond_capacity`) eq. (9) has no solution within it — the load
    /// exceeds the friction capacity the controller models. The controller squeezes at the limit.
    SqueezeLimited {
        /// `contact.f_max`, N.
        limit: f64,
        /// Eq. (9) was infeasible within the limit.
        beyond_capacity: bool,
    },
    /// The squeeze target is below `contact.f_max` again.
    SqueezeWithinLimit,
    /// The controller dropped to Hold on a serious condition that no other event names (its
    /// flags of that cycle, `control::Flags` bits).
    ControllerHold {
        /// The controller's flags of the cycle.
        flags: u32,
    },
    /// A solver did not return a solution this cycle.
    SolverFailed {
        /// Which stage.
        stage: SolverStage,
        /// The solver's status code.
        status: u8,
    },
    /// The engine state changed.
    StateChanged {
        /// Old state.
        from: EngineState,
        /// New state.
        to: EngineState,
    },
    /// The operator cleared the faults.
    FaultCleared,
    /// (Raised by the loop.) The cycle's work ended after the next cycle's start.
    Overrun {
        /// How far past the next cycle start it ended, µs.
        late_us: u32,
        /// Cycles skipped to get back onto the schedule.
        skipped: u32,
    },
    /// (Raised by the loop.) The targets were sent after the cycle's deadline.
    DeadlineMissed {
        /// How late, µs.
        late_us: u32,
    },
}

/// How serious an event is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// A recovery or a state change.
    Info,
    /// Worth a look, not a fault.
    Warning,
    /// A fault.
    Fault,
}

impl Event {
    /// Stable snake-case name (the `fault` field of the logs).
    pub const fn name(&self) -> &'static str {
        match self {
            Event::BusOff { .. } => "bus_off",
            Event::BusErrorPassive { .. } => "bus_error_passive",
            Event::BusRecovered { .. } => "bus_recovered",
            Event::TxQueueFull { .. } => "tx_queue_full",
            Event::HeartbeatLost { .. } => "heartbeat_lost",
            Event::HeartbeatRestored { .. } => "heartbeat_restored",
            Event::NodeRebooted { .. } => "node_rebooted",
            Event::PdoMissing { .. } => "pdo_missing",
            Event::PdoRestored { .. } => "pdo_restored",
            Event::Emergency { .. } => "emergency",
            Event::DriveFault { .. } => "drive_fault",
            Event::NodeError { .. } => "node_error",
            Event::MasterError { .. } => "master_error",
            Event::FtStale { .. } => "ft_stale",
            Event::FtSaturated { .. } => "ft_saturated",
            Event::FtRestored { .. } => "ft_restored",
            Event::JointNearLimit { .. } => "joint_near_limit",
            Event::ContactLost { .. } => "contact_lost",
            Event::Slip { .. } => "slip",
            Event::ObjectLost { .. } => "object_lost",
            Event::GraspInvalid => "grasp_invalid",
            Event::SqueezeLimited { .. } => "squeeze_limited",
            Event::SqueezeWithinLimit => "squeeze_within_limit",
            Event::SolverFailed { .. } => "solver_failed",
            Event::ControllerHold { .. } => "controller_hold",
            Event::StateChanged { .. } => "state_changed",
            Event::FaultCleared => "fault_cleared",
            Event::Overrun { .. } => "overrun",
            Event::DeadlineMissed { .. } => "deadline_missed",
        }
    }

    /// How serious it is.
    pub const fn severity(&self) -> Severity {
        match self {
            Event::BusRecovered { .. }
            | Event::HeartbeatRestored { .. }
            | Event::PdoRestored { .. }
            | Event::FtRestored { .. }
            | Event::StateChanged { .. }
            | Event::SqueezeWithinLimit
            | Event::FaultCleared => Severity::Info,
            Event::BusErrorPassive { .. }
            | Event::SqueezeLimited { .. }
            | Event::Slip { .. }
            | Event::TxQueueFull { .. }
            | Event::JointNearLimit { .. }
            | Event::Overrun { .. }
            | Event::DeadlineMissed { .. } => Severity::Warning,
            Event::BusOff { .. }
            | Event::HeartbeatLost { .. }
            | Event::NodeRebooted { .. }
            | Event::PdoMissing { .. }
            | Event::Emergency { .. }
            | Event::DriveFault { .. }
            | Event::NodeError { .. }
            | Event::MasterError { .. }
            | Event::FtStale { .. }
            | Event::FtSaturated { .. }
            | Event::ContactLost { .. }
            | Event::ObjectLost { .. }
            | Event::GraspInvalid
            | Event::SolverFailed { .. }
            | Event::ControllerHold { .. } => Severity::Fault,
        }
    }
}

/// The events of one cycle: a fixed-capacity list.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EventBuf {
    items: [Option<Event>; MAX_EVENTS_PER_CYCLE],
    len: u8,
    /// Events that did not fit.
    pub overflowed: u16,
}

impl EventBuf {
    /// Appends an event; returns false (and counts it) if the buffer is full.
    pub fn push(&mut self, e: Event) -> bool {
        let i = usize::from(self.len);
        if i < MAX_EVENTS_PER_CYCLE {
            self.items[i] = Some(e);
            self.len += 1;
            true
        } else {
            self.overflowed = self.overflowed.saturating_add(1);
            false
        }
    }

    /// The events, in order.
    pub fn iter(&self) -> impl Iterator<Item = &Event> {
        self.items[..usize::from(self.len)].iter().flatten()
    }

    /// Number of events held.
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// What one cycle did, returned by [`Cyclic::cycle`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleOutcome {
    /// Time the controller step took (measurement to targets), for the statistics.
    pub step_time: Duration,
    /// When the targets were sent, if they were (for the deadline check).
    pub targets_sent_at: Option<Instant>,
    /// Faults, recoveries and state changes raised this cycle.
    pub events: EventBuf,
    /// Nodes whose TPDO arrived after the deadline this cycle.
    pub pdo_late: NodeSet,
    /// Nodes whose TPDO did not arrive this cycle.
    pub pdo_missing: NodeSet,
}

/// A desired object pose in the base frame `torso`: position in m, orientation as roll, pitch,
/// yaw in rad (fixed axes x, y, z).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ObjectPose {
    /// x, y, z in m.
    pub position: [f64; 3],
    /// Roll, pitch, yaw in rad.
    pub rpy: [f64; 3],
}

/// An operator command, applied on the real-time thread between cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Approach, squeeze and hold the object.
    Clamp,
    /// Ramp the squeeze down and open the pads.
    Release,
    /// Hold the current position (a clamped object stays clamped).
    Hold,
    /// Move the desired object pose to `pose`; the engine moves the setpoint towards it at its
    /// configured rate limit (the ctl server already refused steps larger than
    /// `ctl.max_move_m` / `ctl.max_move_rad`).
    MoveObject(ObjectPose),
    /// Re-latch the object's weight estimate for the weight feed-forward (Clamped only): after
    /// the object was lifted off its support or a load was added or removed.
    TareObject,
    /// A weight prior for the slip guard (kg; 0 clears it): for the clamp in progress, else for
    /// the next clamp.
    ExpectLoad(f64),
    /// Switch the squeeze between eq. (9)'s optimum and the constant `constant_force` (the
    /// paper's Fig. 5 comparison); the new target is tracked by eq. (10) from the next cycle.
    SetSqueeze(control::config::ForceMode),
    /// Clear latched faults (only when their causes are gone).
    ResetFault,
    /// Start recording telemetry.
    RecordStart,
    /// Stop recording telemetry.
    RecordStop,
    /// Take over new live gains, bumplessly (validated before sending).
    ReloadGains(LiveGains),
}

impl Command {
    /// Stable snake-case name.
    pub const fn name(&self) -> &'static str {
        match self {
            Command::Clamp => "clamp",
            Command::Release => "release",
            Command::Hold => "hold",
            Command::MoveObject(_) => "move_object",
            Command::TareObject => "tare_object",
            Command::ExpectLoad(_) => "expect_load",
            Command::SetSqueeze(_) => "set_squeeze",
            Command::ResetFault => "reset_fault",
            Command::RecordStart => "record_start",
            Command::RecordStop => "record_stop",
            Command::ReloadGains(_) => "reload_gains",
        }
    }
}

/// Why a command was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    /// The command makes no sense in the current state (e.g. `release` while holding nothing).
    #[error("{command} is not allowed in state {}", state.name())]
    NotAllowed {
        /// The command's name.
        command: &'static str,
        /// The engine state.
        state: EngineState,
    },
    /// A fault is latched; only `hold`, `reset-fault` and `status` are accepted.
    #[error("{command} refused: a fault is latched (reset-fault first)")]
    Faulted {
        /// The command's name.
        command: &'static str,
    },
    /// `reset-fault` while the fault's cause is still present.
    #[error("fault cause still present: {cause}")]
    FaultPersists {
        /// The active fault's name.
        cause: &'static str,
    },
    /// A value is out of its allowed range.
    #[error("{what} is out of range")]
    OutOfRange {
        /// What (`object pose`, `gains`).
        what: &'static str,
    },
    /// A live gain was refused by the controller's validation (the key below `controller.`);
    /// nothing changed.
    #[error("gain controller.{key} refused (invalid value); no gain changed")]
    InvalidGain {
        /// The key, e.g. `internal_force.kp`.
        key: &'static str,
    },
    /// The engine does not support this command.
    #[error("{command} is not supported by this engine")]
    Unsupported {
        /// The command's name.
        command: &'static str,
    },
    /// The command queue to the real-time thread is full.
    #[error("the command queue is full; try again")]
    QueueFull,
    /// The real-time loop did not answer in time (it is stalled or stopping).
    #[error("the real-time loop did not answer within {timeout_ms} ms")]
    Timeout {
        /// The timeout, ms.
        timeout_ms: u32,
    },
    /// The loop is stopping or stopped.
    #[error("the real-time loop is not running")]
    NotRunning,
}

/// Raw NMT state of a node as the engine last saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NmtState {
    /// Nothing heard yet.
    #[default]
    Unknown,
    /// Boot-up seen.
    Initialising,
    /// Pre-operational.
    PreOperational,
    /// Operational.
    Operational,
    /// Stopped.
    Stopped,
}

impl NmtState {
    /// Lower-case name.
    pub const fn name(self) -> &'static str {
        match self {
            NmtState::Unknown => "unknown",
            NmtState::Initialising => "initialising",
            NmtState::PreOperational => "pre_operational",
            NmtState::Operational => "operational",
            NmtState::Stopped => "stopped",
        }
    }
}

/// Health of one node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeHealth {
    /// NMT state.
    pub nmt: NmtState,
    /// Heartbeats arrive within the timeout.
    pub heartbeat_ok: bool,
    /// Its cyclic PDOs arrive.
    pub pdo_ok: bool,
    /// Drive fault or sensor fault flag.
    pub fault: bool,
    /// Consecutive cycles without its TPDO.
    pub missing_streak: u32,
}

/// The engine's status, copied out by [`Cyclic::snapshot`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StatusSnapshot {
    /// Cycle counter of the snapshot (filled in by the loop).
    pub cycle: u64,
    /// Engine state.
    pub state: EngineState,
    /// The latched fault, if any (the first one since the last reset).
    pub fault: Option<Event>,
    /// Number of faults raised since start.
    pub fault_count: u32,
    /// Node health, slots as in the node table; `node_count` of them are valid.
    pub nodes: [NodeHealth; MAX_NODES],
    /// Number of valid entries in `nodes`.
    pub node_count: u8,
    /// Actual internal normal force (squeeze), N.
    pub internal_force_n: f64,
    /// Internal force target, N.
    pub internal_force_target_n: f64,
    /// How the squeeze target is chosen.
    pub squeeze_mode: control::config::ForceMode,
    /// The slip guard's friction estimate μ̂ per pad (left, right).
    pub mu_hat: [f64; 2],
    /// The μ eq. (9) uses per pad: min(μ_cfg, s μ̂).
    pub mu_used: [f64; 2],
    /// Slide estimate of the current or last slip episode, m.
    pub slip_distance_m: f64,
    /// The weight prior still in force (`expect_load`), kg; 0 when none or already carried.
    pub expected_load_kg: f64,
    /// Object pose estimate (midpoint of the pads).
    pub object_pose: ObjectPose,
    /// Desired object pose.
    pub object_pose_desired: ObjectPose,
    /// Telemetry is being recorded.
    pub recording: bool,
    /// Received frames the engine could not use since start: malformed (wrong length for their
    /// id: PDO, heartbeat, EMCY, SDO, SYNC, NMT), unexpected SDO responses, and frames with an id
    /// that nothing on their bus uses.
    pub frames_rejected: u64,
    /// Bus condition events (decoded error frames, TX queue full) received since start.
    pub bus_events: u64,
}

/// An event with the cycle it happened in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventRecord {
    /// Cycle counter.
    pub cycle: u64,
    /// The event.
    pub event: Event,
}

/// Why the loop could not be started or stopped.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// A setting is unusable.
    #[error("invalid loop setting {key} = {value}: {reason}")]
    Setting {
        /// The setting.
        key: &'static str,
        /// Its value.
        value: String,
        /// Why.
        reason: &'static str,
    },
    /// The thread could not be spawned.
    #[error("cannot spawn the real-time thread: {0}")]
    Spawn(#[source] std::io::Error),
    /// The thread ended before reporting its set-up (it panicked).
    #[error("the real-time thread died during set-up")]
    SetupLost,
    /// The loop did not stop within the timeout.
    #[error("the real-time loop did not stop within {timeout:?}")]
    StopTimeout {
        /// The timeout.
        timeout: Duration,
    },
    /// The thread panicked.
    #[error("the real-time thread panicked")]
    Panicked,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn event_buffer_keeps_order_and_counts_overflow() {
        let mut b = EventBuf::default();
        for i in 0..MAX_EVENTS_PER_CYCLE + 3 {
            let pushed = b.push(Event::PdoMissing {
                node: NodeSlot::new(i % MAX_NODES).expect("slot"),
                cycles: 3,
            });
            assert_eq!(pushed, i < MAX_EVENTS_PER_CYCLE);
        }
        assert_eq!(b.len(), MAX_EVENTS_PER_CYCLE);
        assert_eq!(b.overflowed, 3);
        let slots: Vec<usize> = b
            .iter()
            .map(|e| match e {
                Event::PdoMissing { node, .. } => node.index(),
                _ => usize::MAX,
            })
            .collect();
        assert_eq!(slots, (0..MAX_EVENTS_PER_CYCLE).collect::<Vec<_>>());
    }

    #[test]
    fn node_set_holds_exactly_the_inserted_slots() {
        let mut s = NodeSet::EMPTY;
        for i in [0, 5, 31] {
            s.insert(NodeSlot::new(i).expect("slot"));
        }
        assert_eq!(s.len(), 3);
        assert_eq!(
            s.iter().map(NodeSlot::index).collect::<Vec<_>>(),
            vec![0, 5, 31]
        );
        assert!(!s.contains(NodeSlot::new(4).expect("slot")));
        assert!(NodeSlot::new(MAX_NODES).is_none());
        assert!(JointIndex::new(14).is_none());
        assert_eq!(JointIndex::new(12).map(JointIndex::name), Some("right_j6"));
    }

    #[test]
    fn seam_types_are_copy_and_small_enough_for_a_queue() {
        fn is_copy<T: Copy + Send + 'static>() {}
        is_copy::<Command>();
        is_copy::<CycleOutcome>();
        is_copy::<StatusSnapshot>();
        is_copy::<EventRecord>();
        is_copy::<CommandError>();
        assert!(std::mem::size_of::<StatusSnapshot>() < 2048);
        assert!(std::mem::size_of::<Command>() <= 256);
    }
}
