//! The CANopen side of the emulated robot: 14 CiA 402 drives and two F/T sensors on the buses of
//! docs/CONVENTIONS.md, in lockstep with [`crate::physics::World`].
//!
//! **Lockstep.** Physics advances by exactly one cycle per SYNC round: frames are read bus by bus; when a
//! bus delivers its SYNC, later frames of that bus stay queued until the round completes. Once every bus
//! with an operational device has delivered its SYNC, the emulator
//! 1. steps the physics one cycle with the targets active since the previous SYNC,
//! 2. samples every device (position actual, current actual, F/T counts) and sends its TPDOs (the state
//!    at the new time),
//! 3. applies the RPDOs received before this SYNC (new targets, controlwords: CiA 402 state machines run)
//!    and makes the targets the physics uses in the next cycle.
//!
//! Results therefore depend only on the frames exchanged, not on machine speed.
//!
//! **Pipelining (optional).** Step 1 of the next round needs nothing the engine sends after step 3, so
//! [`Emulator::start_next_step`] may start it on a second thread as soon as a round is done (after
//! the caller has applied its physical events for the coming cycle); the next round then waits for
//! it. The results are bit-for-bit those of the sequential order (see `pipeline.rs`).

pub mod faults;
mod pipeline;
pub mod topology;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError, RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use can_protocol::bus::TX_BATCH;
use can_protocol::cia402::{DriveDevice, JointUnits};
use can_protocol::device::{Device, DeviceConfig, DeviceEvent};
use can_protocol::nmt::NmtState;
use can_protocol::od::{Access, Entry, Value};
use can_protocol::{CanBus, CanId, Clock, Frame, Instant, NodeId, Received};
use ft_sensor::Calibration;
use ft_sensor::device::{ObjectValue, SensorDevice, object_dictionary};
use ft_sensor::profile::{
    OD_BIAS_COMMAND, OD_CHANNEL_COUNTS, OD_SAMPLE_COUNTER, OD_STATUS, OD_TARE_SAMPLES,
};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

pub use faults::Fault;
pub use ft_sensor::ati::AtiConfig;
pub use ft_sensor::robotous::RobotousConfig;
pub use topology::{BUS_COUNT, DeviceKind, Placement, Topology};

use crate::error::{EmulatorError, Result};
use crate::physics::{GroundTruth, JointMode, NJ, World};

const SYNC_ID: u16 = 0x080;

/// The protocol an emulated F/T sensor speaks (the same physics and fault injection behind
/// each): the daemon's `[[sensor]] profile`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FtProtocol {
    /// The clampd CANopen profile (a CANopen device: NMT, SDO, heartbeat, TPDOs on SYNC).
    Canopen,
    /// ATI-style plain CAN: answers each request (sent before SYNC) at the SYNC round.
    Ati(ft_sensor::ati::AtiConfig),
    /// Robotous RFT-style plain CAN: streams every `period_cycles` rounds after a start command.
    Robotous(ft_sensor::robotous::RobotousConfig),
}

/// A plain-CAN sensor's device side.
#[derive(Debug)]
enum PlainFt {
    Ati(ft_sensor::ati::AtiDevice),
    Robotous(ft_sensor::robotous::RobotousDevice),
}

/// Configuration of the CANopen side.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// Devices, buses and node ids.
    pub topology: Topology,
    /// Encoder counts per motor revolution of every drive. Default 131072 (17 bit).
    pub counts_per_rev: u32,
    /// Sign between drive counts and joint direction, per joint. Default +1.
    pub direction: [i8; NJ],
    /// Joint angle at 0 counts (rad), per joint. Default 0.
    pub offset_rad: [f64; NJ],
    /// Heartbeat producer time 0x1017 (ms) of every device. Default 100.
    pub heartbeat_ms: u16,
    /// Calibration of both F/T sensors. Default [`Calibration::factory_default`].
    pub ft_calibration: Calibration,
    /// The protocol of each F/T sensor (left, right). Default CANopen.
    pub ft_protocols: [FtProtocol; 2],
    /// Scheduled faults.
    pub faults: Vec<Fault>,
    /// Seed of the current noise and frame fault generators.
    pub seed: u64,
    /// The kind of drive each joint has (model order). Default: all [`DriveVariant::Clampd`].
    pub variants: [DriveVariant; NJ],
    /// Joints whose drive is another device on the bus (a third-party drive in the HIL suite):
    /// the emulator's drive of such a joint never boots, hears no frame and sends none, and
    /// the physics holds the joint on its brake where it started. Default: none.
    pub external: [bool; NJ],
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            topology: Topology::default(),
            counts_per_rev: 131_072,
            direction: [1; NJ],
            offset_rad: [0.0; NJ],
            heartbeat_ms: 100,
            ft_calibration: Calibration::factory_default(),
            ft_protocols: [FtProtocol::Canopen; 2],
            faults: Vec::new(),
            seed: 3,
            variants: [DriveVariant::Clampd; NJ],
            external: [false; NJ],
        }
    }
}

/// An emulated drive model (issue 15 item 5): the same CiA 402 behaviour and physics, a vendor's
/// object dictionary. Each has its description in `config/devices/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DriveVariant {
    /// clampd's own emulated drive (`clampd-emu-drive.eds`).
    #[default]
    Clampd,
    /// Elmo-like (`elmo-like-drive.eds`): vendor 0x9A; 0x60C2:2 fixed at −3 (ms, read-only, as
    /// Elmo's DSP 402 guide has it); no 0x6062; TPDO1 maps statusword and position only out of
    /// the box, and TPDO2 (velocity actual, every SYNC) is on.
    ElmoLike,
}

impl DriveVariant {
    /// CiA 301 identity (vendor, product, revision, serial) of the variant.
    pub const fn identity(self) -> [u32; 4] {
        match self {
            DriveVariant::Clampd => [0x0000_0C1A, 0x0000_0402, 1, 0],
            DriveVariant::ElmoLike => [0x0000_009A, 0x0001_0402, 0x0001_0000, 0],
        }
    }

    /// The variant whose identity `vendor`/`product` is (a joint's EDS names it), if any.
    pub fn from_identity(vendor: Option<u32>, product: Option<u32>) -> Option<Self> {
        [DriveVariant::Clampd, DriveVariant::ElmoLike]
            .into_iter()
            .find(|v| Some(v.identity()[0]) == vendor && Some(v.identity()[1]) == product)
    }

    /// Turns a freshly built clampd drive's dictionary into this variant's (its power-on
    /// defaults: an NMT reset restores them).
    fn apply(self, dev: &mut DriveDevice, node: NodeId) {
        if self == DriveVariant::Clampd {
            return;
        }
        let od = dev.device_mut().od_mut();
        od.insert(
            can_protocol::cia402::obj::INTERPOLATION_PERIOD,
            2,
            Entry::constant(Value::I8(-3)),
        );
        let _ = od.remove(can_protocol::cia402::obj::POSITION_DEMAND, 0);
        let tpdo2 = u32::from(can_protocol::node::tpdo_id(2, node).raw());
        for (index, sub, v) in [
            (0x1A00u16, 0u8, Value::U8(0)),
            (0x1A00, 1, Value::U32(0x6041_0010)),
            (0x1A00, 2, Value::U32(0x6064_0020)),
            (0x1A00, 0, Value::U8(2)),
            (0x1801, 1, Value::U32(tpdo2)),
            (0x1801, 2, Value::U8(1)),
            (0x1A01, 0, Value::U8(0)),
            (0x1A01, 1, Value::U32(0x606C_0020)),
            (0x1A01, 0, Value::U8(1)),
        ] {
            let _ = od.set(index, sub, v);
        }
        dev.device_mut().mark_defaults();
    }
}

/// Counters of what the emulator did to frames (faults) and what went wrong on its buses.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorCounters {
    /// SYNC rounds completed (= physics cycles).
    pub rounds: u64,
    /// Frames dropped by fault injection.
    pub dropped: u64,
    /// Frames corrupted by fault injection.
    pub corrupted: u64,
    /// Heartbeats suppressed by fault injection.
    pub heartbeats_suppressed: u64,
    /// Send errors reported by the bus.
    pub send_errors: u64,
    /// Receive errors reported by the bus.
    pub recv_errors: u64,
    /// Bus events (error states) received.
    pub bus_events: u64,
    /// F/T samples that could not be encoded (non-finite wrench).
    pub ft_encode_errors: u64,
}

#[derive(Debug)]
struct JointDevice {
    dev: DriveDevice,
    joint: usize,
    bus: usize,
    units: JointUnits,
    fault_state: u8,
    /// The position demand (rad) the servo followed in the last round it was on: where a quick
    /// stop holds.
    demand: Option<f64>,
    /// Another device drives this joint on the bus ([`EmulatorConfig::external`]): this one is
    /// silent.
    external: bool,
}

#[derive(Debug)]
struct FtDevice {
    /// The CANopen device (never started for a plain-CAN sensor).
    dev: Device,
    sensor: SensorDevice,
    /// The plain-CAN device side, if the sensor is not a CANopen node.
    plain: Option<PlainFt>,
    /// Replies of a plain-CAN sensor waiting to be sent.
    plain_tx: [Option<Frame>; 2],
    side: usize,
    bus: usize,
}

/// Where the emulator's time went (accumulated since construction).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorTiming {
    /// Physics cycles stepped ([`World::step_cycle`]), on either thread.
    pub steps: u64,
    /// Of these, steps run ahead on the physics worker.
    pub pipelined_steps: u64,
    /// Steps started ahead but withdrawn before the worker got a core (then run in the round).
    pub withdrawn_steps: u64,
    /// Steps not started ahead because waiting for the worker cost more than the step (a loaded
    /// machine; the pipeline retries after a while).
    pub suspended_steps: u64,
    /// Time spent in [`World::step_cycle`], on either thread.
    pub physics: Duration,
    /// Time the emulator's own thread waited for a pipelined step to finish.
    pub physics_wait: Duration,
}

impl EmulatorTiming {
    /// What accumulated since `earlier` (a value taken before from the same emulator).
    pub fn since(&self, earlier: &EmulatorTiming) -> EmulatorTiming {
        EmulatorTiming {
            steps: self.steps.saturating_sub(earlier.steps),
            pipelined_steps: self.pipelined_steps.saturating_sub(earlier.pipelined_steps),
            withdrawn_steps: self.withdrawn_steps.saturating_sub(earlier.withdrawn_steps),
            suspended_steps: self.suspended_steps.saturating_sub(earlier.suspended_steps),
            physics: self.physics.saturating_sub(earlier.physics),
            physics_wait: self.physics_wait.saturating_sub(earlier.physics_wait),
        }
    }
}

/// One recorded cycle of the emulated robot (see [`Emulator::record_rounds`]).
#[derive(Debug, Clone)]
pub struct RoundRecord {
    /// The ground truth after the cycle.
    pub truth: GroundTruth,
    /// The joint targets (rad) active for the next cycle.
    pub targets: crate::physics::JVec,
    /// A SYNC round (true) or a cycle without a master ([`Emulator::run_without_master`]).
    pub with_master: bool,
    /// Every drive's statusword (0x6041) after the cycle, in joint order.
    pub statuswords: [u16; NJ],
}

/// The emulated robot on `B` buses (one endpoint per bus).
#[derive(Debug)]
pub struct Emulator<B: CanBus> {
    round_log: Option<Vec<RoundRecord>>,
    /// Every frame read from the buses, with its bus (see [`Emulator::record_frames`]).
    frame_log: Option<Vec<(usize, Frame)>>,
    /// The physics, shared with the physics worker (which write-locks it only while stepping).
    world: Arc<RwLock<World>>,
    worker: Option<pipeline::PhysicsWorker>,
    /// World time after the last round (the time the CANopen side lives at between rounds).
    time: f64,
    /// The CANopen devices' clock: the `now` of the last [`Emulator::poll`], advanced one cycle
    /// per cycle by [`Emulator::run_without_master`].
    device_now: Instant,
    /// Ground truth after the last round.
    truth: GroundTruth,
    timing: EmulatorTiming,
    buses: Vec<B>,
    joints: Vec<JointDevice>,
    fts: Vec<FtDevice>,
    config: EmulatorConfig,
    sync_seen: Vec<bool>,
    /// Per bus: the first cycle-bound frame (SYNC, PDO) read after the bus's SYNC while its round
    /// waits for the other buses; processed first in the next round (see `read_bus`).
    held: Vec<Option<Frame>>,
    sync_lost: Vec<bool>,
    bus_faults: faults::BusFaults,
    started: bool,
    counters: EmulatorCounters,
    rng: SmallRng,
    unit_normal: Normal<f64>,
}

fn read(w: &RwLock<World>) -> RwLockReadGuard<'_, World> {
    // A panic while stepping leaves a world in some state: still the best there is.
    w.read().unwrap_or_else(PoisonError::into_inner)
}

fn write(w: &RwLock<World>) -> RwLockWriteGuard<'_, World> {
    w.write().unwrap_or_else(PoisonError::into_inner)
}

fn node_id(raw: u8) -> Result<NodeId> {
    NodeId::new(raw).map_err(|_| EmulatorError::UnknownNode { node: raw })
}

fn ft_value(v: &ObjectValue) -> Value {
    match *v {
        ObjectValue::U8(x) => Value::U8(x),
        ObjectValue::U16(x) => Value::U16(x),
        ObjectValue::U32(x) => Value::U32(x),
        ObjectValue::I16(x) => Value::I16(x),
        ObjectValue::Real32(x) => Value::F32(x),
        ObjectValue::Str(s) => Value::Str(s.to_string()),
    }
}

fn ft_access(a: ft_sensor::device::Access) -> Access {
    match a {
        ft_sensor::device::Access::Ro => Access::Ro,
        ft_sensor::device::Access::Wo => Access::Wo,
        ft_sensor::device::Access::Rw => Access::Rw,
        ft_sensor::device::Access::Const => Access::Const,
    }
}

/// 0x6064 position actual and 0x6062 position demand of a drive at joint position `q` (rad),
/// readable by SDO before the first SYNC (issue 22: they read 0 until the first SYNC in
/// Operational, so a master that sets target = actual by SDO before enabling would command a
/// jump of the whole joint position).
fn seed_position(j: &mut JointDevice, q: f64) {
    if let Ok(c) = j.units.rad_to_counts("", q) {
        j.dev.set_position_actual(c);
        j.dev.set_position_demand(c);
    }
}

/// Writes an F/T sensor's dictionary for `calibration` into `dev` (the profile's objects) and
/// makes it the device's defaults.
fn load_ft_dictionary(dev: &mut Device, calibration: &Calibration) {
    for e in object_dictionary(dev.node(), calibration) {
        dev.od_mut().insert(
            e.addr.index,
            e.addr.sub,
            Entry {
                value: ft_value(&e.value),
                access: ft_access(e.access),
                pdo_mappable: e.pdo_mappable,
                // The profile's ranges (0x2020, 0x2021): the emulated sensor aborts what the
                // documented one would (issue 22: it accepted any value).
                range: ft_sensor::profile::sdo_write_range(e.addr.index),
                allowed: None,
            },
        );
    }
    dev.mark_defaults();
}

impl<B: CanBus> Emulator<B> {
    /// Puts CANopen devices on `buses` (index = bus number of the topology) in front of `world`.
    /// The devices boot (boot-up message) on the first [`poll`](Self::poll).
    pub fn new(buses: Vec<B>, world: World, config: EmulatorConfig) -> Result<Self> {
        config.topology.validate()?;
        if buses.len() != config.topology.bus_count {
            return Err(EmulatorError::BusCount {
                given: buses.len(),
                expected: config.topology.bus_count,
            });
        }
        let dev_cfg = |name: String| DeviceConfig {
            heartbeat_ms: config.heartbeat_ms,
            name,
            identity: DriveVariant::Clampd.identity(),
            ..DeviceConfig::default()
        };
        let mut joints = Vec::with_capacity(NJ);
        for j in 0..NJ {
            let p = *config.topology.joint(j).ok_or(EmulatorError::JointIndex {
                index: j,
                count: NJ,
            })?;
            let d = world.drive(j)?;
            let name = world.model().joint_names()[j].clone();
            let units = JointUnits {
                counts_per_rev: config.counts_per_rev,
                gear_ratio: d.gear_ratio,
                direction: config.direction[j],
                offset_rad: config.offset_rad[j],
                rated_current_ma: (d.rated_current * 1000.0).round().max(1.0) as u32,
                torque_constant: d.torque_constant,
                efficiency: d.efficiency,
            };
            units.validate(&name).map_err(|e| EmulatorError::Can {
                bus: p.bus,
                message: e.to_string(),
            })?;
            let variant = config.variants[j];
            let mut dev = DriveDevice::new(
                node_id(p.node)?,
                DeviceConfig {
                    identity: variant.identity(),
                    ..dev_cfg(format!("emulated drive {name}"))
                },
                units.rated_current_ma,
            );
            variant.apply(&mut dev, node_id(p.node)?);
            joints.push(JointDevice {
                dev,
                joint: j,
                bus: p.bus,
                units,
                fault_state: 0,
                demand: None,
                external: config.external[j],
            });
        }
        let mut fts = Vec::with_capacity(2);
        for side in 0..2 {
            let p = *config
                .topology
                .force_torque(side)
                .ok_or(EmulatorError::UnknownNode { node: 0 })?;
            let node = node_id(p.node)?;
            let mut dev = Device::new(
                node,
                DeviceConfig {
                    device_type: ft_sensor::profile::DEVICE_TYPE_VALUE,
                    ..dev_cfg(ft_sensor::profile::DEVICE_NAME.to_string())
                },
            );
            load_ft_dictionary(&mut dev, &config.ft_calibration);
            let sensor = SensorDevice::new(node, config.ft_calibration.clone());
            let invalid = |e: ft_sensor::Error| EmulatorError::InvalidParameter {
                name: format!("F/T sensor {side} protocol: {e}"),
                value: side as f64,
                reason: "not a valid sensor profile",
            };
            let plain = match config.ft_protocols[side] {
                FtProtocol::Canopen => None,
                FtProtocol::Ati(c) => Some(PlainFt::Ati(
                    ft_sensor::ati::AtiDevice::new(c).map_err(invalid)?,
                )),
                FtProtocol::Robotous(c) => Some(PlainFt::Robotous(
                    ft_sensor::robotous::RobotousDevice::new(c).map_err(invalid)?,
                )),
            };
            fts.push(FtDevice {
                dev,
                sensor,
                plain,
                plain_tx: [None; 2],
                side,
                bus: p.bus,
            });
        }
        let nb = buses.len();
        let time = world.time();
        let truth = world.truth().clone();
        Ok(Self {
            round_log: None,
            frame_log: None,
            world: Arc::new(RwLock::new(world)),
            worker: None,
            time,
            device_now: Instant::ZERO,
            truth,
            timing: EmulatorTiming::default(),
            buses,
            joints,
            fts,
            sync_seen: vec![false; nb],
            held: vec![None; nb],
            sync_lost: vec![false; nb],
            bus_faults: faults::BusFaults::new(nb),
            started: false,
            counters: EmulatorCounters::default(),
            rng: SmallRng::seed_from_u64(config.seed),
            unit_normal: Normal::new(0.0, 1.0).map_err(|_| EmulatorError::InvalidParameter {
                name: "noise".into(),
                value: 1.0,
                reason: "normal distribution",
            })?,
            config,
        })
    }

    /// The physics (a read guard; waits for a pipelined step in flight, after which the world is
    /// one cycle ahead of [`truth`](Self::truth)).
    pub fn world(&self) -> RwLockReadGuard<'_, World> {
        // Wait for a step in flight first: a reader queued behind the worker's write lock would
        // block a second `world()` in the same expression (the lock prefers writers).
        if let Some(w) = &self.worker {
            w.wait_settled();
        }
        read(&self.world)
    }

    /// The physics, for scenario hooks (box wrench, loads, link forces, support removal, drive
    /// parameters). With pipelining, changes for a cycle must be made before
    /// [`start_next_step`](Self::start_next_step) starts it.
    pub fn world_mut(&mut self) -> RwLockWriteGuard<'_, World> {
        write(&self.world)
    }

    /// The identity emulated plain-CAN sensor `sensor` (0 left, 1 right) answers with (model,
    /// serial, firmware; `None`: it does not answer the identity commands). False if that sensor
    /// has no identity commands (CANopen, ATI-style).
    pub fn set_ft_identity(&mut self, sensor: usize, identity: Option<[&str; 3]>) -> bool {
        match self.fts.get_mut(sensor).and_then(|f| f.plain.as_mut()) {
            Some(PlainFt::Robotous(d)) => {
                d.set_identity(identity);
                true
            }
            _ => false,
        }
    }

    /// Ground truth of the last cycle (the state the last TPDOs reported).
    pub fn truth(&self) -> &GroundTruth {
        &self.truth
    }

    /// Where the emulator's time went.
    pub fn timing(&self) -> EmulatorTiming {
        self.timing
    }

    /// Turns the physics worker thread on or off (off: the physics steps inside each round, the
    /// default). Turning it on starts the thread here, so no cycle allocates; the error is the OS
    /// refusing a thread. Turning it off waits for a step in flight.
    pub fn set_pipelined(&mut self, on: bool) -> std::io::Result<()> {
        if on && self.worker.is_none() {
            self.worker = Some(pipeline::PhysicsWorker::spawn(Arc::downgrade(&self.world))?);
        } else if !on && let Some(mut w) = self.worker.take() {
            self.finish_step(&mut w);
        }
        Ok(())
    }

    /// Whether the physics worker is on.
    pub fn pipelined(&self) -> bool {
        self.worker.is_some()
    }

    /// With `true`, a round always waits for the step started ahead, even if the worker has not got
    /// a core yet; by default (`false`) such a step is withdrawn and run in the round, so a loaded
    /// machine falls back to the sequential loop. For tests that must exercise the worker.
    pub fn set_always_wait_for_worker(&mut self, on: bool) {
        if let Some(w) = self.worker.as_mut() {
            w.withdraw = !on;
        }
    }

    /// Starts the physics of the next round on the worker now (pipelining must be on). Call it after a
    /// round, once the physical events of the coming cycle are applied to the world: the next round
    /// then uses this step instead of computing it. Returns false if no step was started (no worker,
    /// one already in flight, or the pipeline suspended because waiting for the worker cost more
    /// than the step: see `EmulatorTiming::suspended_steps`).
    pub fn start_next_step(&mut self) -> bool {
        match self.worker.as_mut().map(pipeline::PhysicsWorker::start) {
            Some(pipeline::Start::Started) => true,
            Some(pipeline::Start::Suspended) => {
                self.timing.suspended_steps += 1;
                false
            }
            Some(pipeline::Start::Busy) | None => false,
        }
    }

    fn step_here(&mut self) {
        let started = std::time::Instant::now();
        write(&self.world).step_cycle();
        self.timing.physics += started.elapsed();
        self.timing.steps += 1;
    }

    /// Completes a step in flight (the world then stays one cycle ahead, as started).
    fn finish_step(&mut self, w: &mut pipeline::PhysicsWorker) {
        if w.in_flight() && !self.collect_step(w) {
            self.step_here();
        }
    }

    /// Whether a started step has not been used by a round yet.
    pub fn step_in_flight(&self) -> bool {
        self.worker
            .as_ref()
            .is_some_and(pipeline::PhysicsWorker::in_flight)
    }

    /// Collects a step in flight (true) or withdraws it before the worker started it (false: the
    /// caller must step the world).
    fn collect_step(&mut self, w: &mut pipeline::PhysicsWorker) -> bool {
        let waited = std::time::Instant::now();
        match w.wait() {
            pipeline::Collected::Nothing => false,
            pipeline::Collected::Withdrawn => {
                self.timing.withdrawn_steps += 1;
                false
            }
            pipeline::Collected::Stepped(step) => {
                self.timing.physics_wait += waited.elapsed();
                self.timing.physics += step;
                self.timing.steps += 1;
                self.timing.pipelined_steps += 1;
                true
            }
        }
    }

    /// Counters.
    pub fn counters(&self) -> EmulatorCounters {
        self.counters
    }

    /// The configuration.
    pub fn config(&self) -> &EmulatorConfig {
        &self.config
    }

    /// Gives F/T sensor `sensor` (0 left, 1 right) another calibration: its dictionary (0x2000,
    /// 0x2001, 0x2002) and its electronics, e.g. one that differs from the daemon's configured
    /// default (the master reads it back during the set-up). False if there is no such sensor.
    pub fn set_ft_calibration(&mut self, sensor: usize, calibration: &Calibration) -> bool {
        let Some(f) = self.fts.get_mut(sensor) else {
            return false;
        };
        load_ft_dictionary(&mut f.dev, calibration);
        f.sensor = SensorDevice::new(f.dev.node(), calibration.clone());
        true
    }

    /// Adds a fault to the schedule.
    pub fn add_fault(&mut self, f: Fault) {
        self.config.faults.push(f);
    }

    /// Applies the [`Fault::BusOff`] and [`Fault::ErrorPassive`] windows of bus `bus` to the
    /// master's controller through `injector` (in-memory bus); false if there is no such bus.
    pub fn set_bus_fault_injector(
        &mut self,
        bus: usize,
        injector: can_protocol::bus::FaultInjector,
    ) -> bool {
        self.bus_faults.set_injector(bus, injector)
    }

    /// The master is gone (killed, the PC switched off): `cycles` cycles of physics pass with
    /// no SYNC, while the devices' clock goes on one cycle per cycle from the last
    /// [`poll`](Self::poll): the devices produce their heartbeats (sent on the buses) and run
    /// their heartbeat consumers. A drive with no consumer configured (0x1016) does not notice
    /// that SYNC and RPDOs stopped and keeps its CiA 402 state and its last target (in CSP it
    /// holds it); one whose consumer time passes in Operation enabled performs its 0x6007
    /// reaction (quick stop: Quick stop active, holding its last demand with the servo on;
    /// disable voltage, a fault, or a quick stop ending in Switch on disabled: brake). Frames
    /// sent to the devices meanwhile are not read. With rounds recorded
    /// ([`record_rounds`](Self::record_rounds)) each cycle is recorded too.
    pub fn run_without_master(&mut self, cycles: u64) {
        let cycle = Duration::from_secs_f64(read(&self.world).params().cycle);
        for _ in 0..cycles {
            let mut world = write(&self.world);
            world.begin_targets();
            let started = std::time::Instant::now();
            world.step_cycle();
            self.timing.physics += started.elapsed();
            self.timing.steps += 1;
            self.time = world.time();
            self.truth.clone_from(world.truth());
            self.device_now = self.device_now + cycle;
            let now = self.device_now;
            for j in self.joints.iter_mut() {
                j.dev.poll(now);
            }
            for f in self.fts.iter_mut() {
                f.dev.poll(now);
            }
            let truth_q = self.truth.q;
            Self::drive_targets(&mut self.joints, &mut world, &truth_q);
            if let Some(log) = self.round_log.as_mut() {
                log.push(RoundRecord {
                    truth: world.truth().clone(),
                    targets: *world.targets(),
                    with_master: false,
                    statuswords: std::array::from_fn(|j| {
                        self.joints.get(j).map_or(0, |d| d.dev.statusword())
                    }),
                });
            }
            drop(world);
            self.flush();
        }
    }

    /// The joint modes and targets the drives give the physics for the next cycle (see
    /// `round`), and each drive's 0x6062.
    fn drive_targets(
        joints: &mut [JointDevice],
        world: &mut World,
        truth_q: &crate::physics::JVec,
    ) {
        for j in joints.iter_mut() {
            // Operation enabled in CSP: the servo follows 0x607A. Quick stop active: the drive
            // stays there holding position with the servo on (quick-stop option codes 5–8 of
            // 0x605A, the default here 6: slow down on the quick-stop ramp, stay in quick stop):
            // from a still demand the ramp ends where it starts, so it holds the last demand and
            // ignores 0x607A until enabled again (transition 16). Every other state: torque off,
            // the holding brake engaged.
            let demand = if j.dev.operation_enabled() {
                Some(j.units.counts_to_rad(j.dev.target_position()))
            } else if j.dev.drive().state() == can_protocol::cia402::DriveState::QuickStopActive {
                j.demand.or(Some(truth_q[j.joint]))
            } else {
                None
            };
            let mode = if demand.is_some() {
                JointMode::Servo
            } else {
                JointMode::Brake
            };
            let _ = world.set_joint_mode(j.joint, mode);
            if let Some(q) = demand {
                world.set_target(j.joint, q);
            }
            j.demand = demand;
            // 0x6062 position demand value: the demand the servo tracks; braked, the actual
            // position (a real drive's demand follows the actual position while disabled).
            let q_demand = demand.unwrap_or(truth_q[j.joint]);
            if let Ok(c) = j.units.rad_to_counts("", q_demand) {
                j.dev.set_position_demand(c);
            }
        }
    }

    /// Records every round (the ground truth and the active joint targets) from now on
    /// (`true`), or stops and clears the record (`false`). For tests; it allocates.
    pub fn record_rounds(&mut self, on: bool) {
        self.round_log = on.then(Vec::new);
    }

    /// Records every frame the devices read from the buses (what the master sent: NMT, SDO,
    /// SYNC, RPDOs), with the bus index, in the order read, from now on (`true`), or stops and
    /// clears the record (`false`). For tests; it allocates.
    pub fn record_frames(&mut self, on: bool) {
        self.frame_log = on.then(Vec::new);
    }

    /// The frames recorded since [`record_frames`](Self::record_frames)`(true)`: (bus, frame).
    pub fn recorded_frames(&self) -> &[(usize, Frame)] {
        self.frame_log.as_deref().unwrap_or(&[])
    }

    /// The rounds recorded since [`record_rounds`](Self::record_rounds)`(true)`.
    pub fn recorded_rounds(&self) -> &[RoundRecord] {
        self.round_log.as_deref().unwrap_or(&[])
    }

    /// The drive device of joint `j` (statusword, OD, NMT state).
    pub fn drive(&self, j: usize) -> Option<&DriveDevice> {
        self.joints.get(j).map(|d| &d.dev)
    }

    /// The drive device of joint `j`, mutable: e.g. a test puts a drive in another CiA 402 state
    /// while no master runs (`drive_mut().drive_mut()`: a drive braked by its own safety logic).
    pub fn drive_mut(&mut self, j: usize) -> Option<&mut DriveDevice> {
        self.joints.get_mut(j).map(|d| &mut d.dev)
    }

    /// The CANopen device of F/T sensor `s`.
    pub fn ft_device(&self, s: usize) -> Option<&Device> {
        self.fts.get(s).map(|d| &d.dev)
    }

    /// The F/T sensor electronics model of sensor `s`.
    pub fn ft_sensor(&self, s: usize) -> Option<&SensorDevice> {
        self.fts.get(s).map(|d| &d.sensor)
    }

    /// Unit conversion of joint `j` as the emulated drive applies it.
    pub fn joint_units(&self, j: usize) -> Option<&JointUnits> {
        self.joints.get(j).map(|d| &d.units)
    }

    /// Gives the world and the buses back (stopping the physics worker). `None` only if the world
    /// were still shared, which it is not once the worker has stopped.
    pub fn into_parts(mut self) -> Option<(World, Vec<B>)> {
        if let Some(mut w) = self.worker.take() {
            self.finish_step(&mut w);
        }
        let world = Arc::into_inner(self.world)?;
        Some((
            world.into_inner().unwrap_or_else(PoisonError::into_inner),
            self.buses,
        ))
    }

    /// Processes everything pending on every bus without blocking: received frames go to the devices,
    /// complete SYNC rounds step the physics (possibly several), heartbeats are produced for `now`, and
    /// queued frames are sent. Returns the number of SYNC rounds completed.
    pub fn poll(&mut self, now: Instant) -> usize {
        if now > self.device_now {
            self.device_now = now;
        }
        if !self.started {
            let q = self.truth.q;
            for j in self.joints.iter_mut().filter(|j| !j.external) {
                j.dev.start(now);
                seed_position(j, q[j.joint]);
            }
            // A plain-CAN sensor is no CANopen node: no boot-up, no heartbeat, no SDO server.
            for f in self.fts.iter_mut().filter(|f| f.plain.is_none()) {
                f.dev.start(now);
            }
            self.started = true;
        }
        let mut rounds = 0;
        loop {
            for b in 0..self.buses.len() {
                self.read_bus(b, now);
            }
            if !self.round_ready() {
                break;
            }
            self.round();
            rounds += 1;
            self.flush();
        }
        for j in self.joints.iter_mut() {
            j.dev.poll(now);
        }
        for f in self.fts.iter_mut() {
            f.dev.poll(now);
        }
        self.flush();
        rounds
    }

    fn bus_active(&self, b: usize) -> bool {
        self.joints
            .iter()
            .any(|j| j.bus == b && j.dev.device().nmt_state() == NmtState::Operational)
            || self.fts.iter().any(|f| {
                f.bus == b && (f.plain.is_some() || f.dev.nmt_state() == NmtState::Operational)
            })
    }

    fn round_ready(&self) -> bool {
        let mut any = false;
        for b in 0..self.buses.len() {
            if self.sync_seen[b] {
                any = true;
            } else if self.bus_active(b) && !self.bus_faults.is_off(b) {
                return false;
            }
        }
        any
    }

    fn time(&self) -> f64 {
        self.time
    }

    /// Applies a drop/corrupt fault of bus `b` to a frame; `None` = dropped.
    fn frame_faults(&mut self, b: usize, f: Frame) -> Option<Frame> {
        let t = self.time();
        let mut f = f;
        for i in 0..self.config.faults.len() {
            let fault = self.config.faults[i];
            if !fault.active(t) {
                continue;
            }
            match fault {
                Fault::DropFrames {
                    bus, probability, ..
                } if bus == b && self.rng.r#gen::<f64>() < probability => {
                    self.counters.dropped += 1;
                    return None;
                }
                Fault::CorruptFrames {
                    bus, probability, ..
                } if bus == b && self.rng.r#gen::<f64>() < probability => {
                    self.counters.corrupted += 1;
                    let mut data = [0u8; 8];
                    let n = f.dlc();
                    data[..n].copy_from_slice(f.data());
                    let (data, len) = if n == 0 {
                        (data, 1)
                    } else {
                        let byte = self.rng.gen_range(0..n);
                        data[byte] ^= 1 << self.rng.gen_range(0..8);
                        (data, n)
                    };
                    f = Frame::from_parts(f.id(), data, len).unwrap_or(f);
                }
                _ => {}
            }
        }
        Some(f)
    }

    /// Reads bus `b` up to and including its SYNC of this round. After that SYNC, while the
    /// round waits for the other buses, NMT and SDO requests are still served (they are not
    /// bound to a cycle, and a real device answers them whatever the other buses do): a master
    /// killed between the SYNCs of two buses left a round that never completes, and its
    /// successor's NMT reset and SDO probe on the buses that had their SYNC were never read (seen
    /// in the guest: `node 40: boot-up not seen`). The first cycle-bound frame (SYNC, PDO) is held
    /// for the next round, so the lockstep order of SYNCs and PDOs is unchanged.
    fn read_bus(&mut self, b: usize, now: Instant) {
        loop {
            let frame = match self.held[b].take() {
                Some(f) if !self.sync_seen[b] => f,
                Some(f) => {
                    self.held[b] = Some(f);
                    return;
                }
                None => {
                    let rx = match self.buses[b].try_recv() {
                        Ok(Some(rx)) => rx,
                        Ok(None) => return,
                        Err(_) => {
                            self.counters.recv_errors += 1;
                            return;
                        }
                    };
                    match rx {
                        Received::Frame(f) => {
                            if let Some(log) = self.frame_log.as_mut() {
                                log.push((b, f));
                            }
                            f
                        }
                        Received::Event(_) => {
                            self.counters.bus_events += 1;
                            continue;
                        }
                    }
                }
            };
            let raw = frame.id().raw();
            let acyclic = raw == 0 || (0x600..=0x67F).contains(&raw);
            if self.sync_seen[b] && !acyclic {
                self.held[b] = Some(frame);
                return;
            }
            let Some(frame) = self.frame_faults(b, frame) else {
                // an injected loss of this bus's SYNC: its devices miss the cycle, the others go on
                if frame.id().raw() == SYNC_ID && self.bus_active(b) {
                    self.sync_seen[b] = true;
                    self.sync_lost[b] = true;
                }
                continue;
            };
            let mut sync = false;
            let q = self.truth.q;
            for j in self.joints.iter_mut().filter(|j| j.bus == b && !j.external) {
                match j.dev.on_frame(&frame, now) {
                    Some(DeviceEvent::Sync) => sync = true,
                    // A reset restores the dictionary's defaults: the actual position is the
                    // joint's again at once, not 0 until the next SYNC.
                    Some(DeviceEvent::Reset { .. }) => seed_position(j, q[j.joint]),
                    _ => {}
                }
            }
            for f in self.fts.iter_mut().filter(|f| f.bus == b) {
                // A plain-CAN sensor is no node, but it samples at the SYNC rounds like an
                // Operational one: its SYNC counts for the round (else a bus whose drive is not
                // yet started, as at the start-up's pad-force check, never had one).
                let plain_sync = frame.id().raw() == SYNC_ID;
                match f.plain.as_mut() {
                    Some(PlainFt::Ati(d)) => {
                        d.on_frame(frame.id().raw(), frame.data());
                        sync |= plain_sync;
                        continue;
                    }
                    Some(PlainFt::Robotous(d)) => {
                        d.on_frame(frame.id().raw(), frame.data());
                        sync |= plain_sync;
                        continue;
                    }
                    None => {}
                }
                match f.dev.on_frame(&frame, now) {
                    Some(DeviceEvent::Sync) => sync = true,
                    Some(DeviceEvent::Written { index, sub }) => ft_written(f, index, sub),
                    _ => {}
                }
            }
            if frame.id().raw() == SYNC_ID && sync {
                self.sync_seen[b] = true;
            }
        }
    }

    /// One SYNC round: step, sample and send, activate the new targets.
    fn round(&mut self) {
        self.apply_device_faults();
        self.bus_faults.mark_lost(&mut self.sync_lost);
        let stepped = match self.worker.take() {
            Some(mut w) => {
                let done = self.collect_step(&mut w);
                self.worker = Some(w);
                done
            }
            None => false,
        };
        if !stepped {
            self.step_here();
        }
        let mut world = write(&self.world);
        self.time = world.time();
        self.truth.clone_from(world.truth());
        let t = self.time;
        let truth_q = self.truth.q;
        let truth_qd = self.truth.qd;
        let truth_current = self.truth.current;
        for j in self.joints.iter_mut() {
            if self.sync_lost[j.bus] {
                continue;
            }
            let i = j.joint;
            let name = "";
            if let Ok(c) = j.units.rad_to_counts(name, truth_q[i]) {
                j.dev.set_position_actual(c);
            }
            let cpr =
                f64::from(j.units.counts_per_rev) * j.units.gear_ratio / std::f64::consts::TAU;
            let v = (f64::from(j.units.direction) * truth_qd[i] * cpr).round();
            j.dev
                .set_velocity_actual(v.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32);
            // 0x6078: per mille of the rated current the master configured in 0x6075, drive direction
            let rated_ma = f64::from(j.dev.rated_current_ma().max(1));
            let sigma = world
                .drive(i)
                .map(|d| d.current_noise_permille)
                .unwrap_or(0.0);
            let amps = f64::from(j.units.direction) * truth_current[i];
            let pm =
                (amps * 1e6 / rated_ma + sigma * self.unit_normal.sample(&mut self.rng)).round();
            let pm = if pm.is_nan() {
                0.0
            } else {
                pm.clamp(f64::from(i16::MIN), f64::from(i16::MAX))
            };
            j.dev.set_current_actual(pm as i16);
            j.dev.process_sync();
        }
        for k in 0..self.fts.len() {
            let side = self.fts[k].side;
            let plain = self.fts[k].plain.is_some();
            if (!plain && self.fts[k].dev.nmt_state() != NmtState::Operational)
                || self.sync_lost[self.fts[k].bus]
            {
                continue;
            }
            let mut w = world.measured_wrench(side);
            let mut frozen = false;
            let mut jump = 0u16;
            for f in &self.config.faults {
                match *f {
                    Fault::FtSaturate { sensor, force, .. } if sensor == side && f.active(t) => {
                        w[5] += force
                    }
                    Fault::FtStale { sensor, .. } if sensor == side && f.active(t) => frozen = true,
                    Fault::FtCounterJump { sensor, extra, .. } if sensor == side && f.active(t) => {
                        jump = jump.wrapping_add(extra)
                    }
                    _ => {}
                }
            }
            let ft = &mut self.fts[k];
            // The same physics and faults for every protocol; only the encoding differs.
            let sampled = match ft.plain.as_mut() {
                Some(PlainFt::Ati(d)) => {
                    d.set_frozen(frozen);
                    d.jump_counter(jump);
                    Some(d.sample(&w))
                }
                Some(PlainFt::Robotous(d)) => {
                    // No counter to repeat: a hung Robotous sensor stops sending.
                    d.set_stalled(frozen);
                    Some(d.sample(&w))
                }
                None => None,
            };
            match sampled {
                Some(Ok(Some([a, b]))) => {
                    ft.plain_tx = [Some(a), Some(b)];
                    continue;
                }
                Some(Ok(None)) => continue,
                Some(Err(_)) => {
                    self.counters.ft_encode_errors += 1;
                    continue;
                }
                None => {}
            }
            ft.sensor.set_frozen(frozen);
            ft.sensor.jump_counter(jump);
            match ft.sensor.sample(&w) {
                Ok(frames) => {
                    write_ft_sample(&mut ft.dev, &frames.tpdo1.1, &frames.tpdo2.1);
                    ft.dev.process_sync();
                }
                Err(_) => self.counters.ft_encode_errors += 1,
            }
        }
        // targets and modes for the next cycle
        world.begin_targets();
        Self::drive_targets(&mut self.joints, &mut world, &truth_q);
        if let Some(log) = self.round_log.as_mut() {
            log.push(RoundRecord {
                truth: self.truth.clone(),
                targets: *world.targets(),
                with_master: true,
                statuswords: std::array::from_fn(|j| {
                    self.joints.get(j).map_or(0, |d| d.dev.statusword())
                }),
            });
        }
        drop(world);
        self.sync_seen.fill(false);
        self.sync_lost.fill(false);
        self.counters.rounds += 1;
        // bus faults change between rounds, so a restarted bus's next SYNC starts a full round
        let t = self.time();
        self.bus_faults.update(&self.config.faults, t);
    }

    fn apply_device_faults(&mut self) {
        let t = self.time();
        for f in &self.config.faults {
            if let Fault::DriveFault {
                node,
                code,
                at,
                clears,
            } = *f
            {
                for j in self
                    .joints
                    .iter_mut()
                    .filter(|j| j.dev.device().node().raw() == node)
                {
                    if j.fault_state == 0 && t >= at {
                        j.dev.raise_fault(code, [0; 5]);
                        j.fault_state = 1;
                    }
                    if j.fault_state == 1 && t >= clears {
                        j.dev.clear_fault();
                        j.fault_state = 2;
                    }
                }
            }
        }
    }

    fn heartbeat_suppressed(&self, id: CanId) -> bool {
        let raw = id.raw();
        if !(0x701..=0x77F).contains(&raw) {
            return false;
        }
        let node = (raw - 0x700) as u8;
        let t = self.time();
        self.config
            .faults
            .iter()
            .any(|f| matches!(*f, Fault::HeartbeatStop { node: n, .. } if n == node && f.active(t)))
    }

    /// Sends what the devices queued, bus by bus: each bus's frames (its drives', then its
    /// sensors', in device order as before) go out together ([`CanBus::send_batch`]: one
    /// `sendmmsg` on SocketCAN per bus instead of one `write` per frame).
    fn flush(&mut self) {
        for b in 0..self.buses.len() {
            let mut batch = [Frame::empty(CanId::from_masked(SYNC_ID)); TX_BATCH];
            let mut n = 0;
            for k in 0..self.joints.len() + self.fts.len() {
                let sensor = k.checked_sub(self.joints.len());
                let on_bus = match sensor {
                    None => self.joints[k].bus == b && !self.joints[k].external,
                    Some(i) => self.fts[i].bus == b,
                };
                if !on_bus {
                    continue;
                }
                // A plain-CAN sensor's answers to identity commands (up to three packets).
                let mut replies = [None; 6];
                if let Some(i) = sensor
                    && let Some(PlainFt::Robotous(d)) = self.fts[i].plain.as_mut()
                {
                    for pair in replies.chunks_mut(2) {
                        let Some([x, y]) = d.poll_reply() else { break };
                        pair[0] = Some(x);
                        pair[1] = Some(y);
                    }
                }
                for f in replies.into_iter().flatten() {
                    if let Some(f) = self.outgoing(b, f) {
                        if n == batch.len() {
                            self.send_batch(b, &batch[..n]);
                            n = 0;
                        }
                        batch[n] = f;
                        n += 1;
                    }
                }
                // The device's queued frames, then (a plain-CAN sensor) its reply pair.
                let mut plain = 0;
                loop {
                    let next = match sensor {
                        None => self.joints[k].dev.poll_transmit(),
                        Some(i) => match self.fts[i].dev.poll_transmit() {
                            Some(f) => Some(f),
                            None if plain < 2 => {
                                plain += 1;
                                let f = self.fts[i].plain_tx[plain - 1].take();
                                if f.is_none() {
                                    continue;
                                }
                                f
                            }
                            None => None,
                        },
                    };
                    let Some(f) = next else { break };
                    if let Some(f) = self.outgoing(b, f) {
                        if n == batch.len() {
                            self.send_batch(b, &batch[..n]);
                            n = 0;
                        }
                        batch[n] = f;
                        n += 1;
                    }
                }
            }
            if n > 0 {
                self.send_batch(b, &batch[..n]);
            }
        }
    }

    /// A device's frame as it goes on bus `b` after fault injection; `None` = not sent.
    fn outgoing(&mut self, b: usize, f: Frame) -> Option<Frame> {
        if self.heartbeat_suppressed(f.id()) {
            self.counters.heartbeats_suppressed += 1;
            return None;
        }
        self.frame_faults(b, f)
    }

    /// Every frame is attempted once, as when they went one by one: a refused frame counts as a
    /// send error and the batch goes on after it.
    fn send_batch(&mut self, b: usize, frames: &[Frame]) {
        let mut i = 0;
        while i < frames.len() {
            let (sent, r) = self.buses[b].send_batch(&frames[i..]);
            i += sent;
            if r.is_err() {
                self.counters.send_errors += 1;
                i += 1;
            }
        }
    }

    /// The system calls of the buses so far (summed), if the transport counts them.
    pub fn bus_io(&self) -> Option<can_protocol::bus::IoCounters> {
        let mut io = can_protocol::bus::IoCounters::default();
        for b in &self.buses {
            io = io.add(&b.io_counters()?);
        }
        Some(io)
    }

    /// Whether bus `b` holds a frame of the next cycle until the SYNC round completes: its
    /// SYNC was seen and the frame after it is kept (see `read_bus`); reading its socket
    /// before the round completes would change nothing. A caller waiting on the buses' sockets
    /// leaves such a bus out of the wait.
    pub fn holding(&self, b: usize) -> bool {
        self.sync_seen.get(b).copied().unwrap_or(false)
            && self.held.get(b).is_some_and(Option::is_some)
    }
}

/// Forwards SDO writes of the tare objects to the sensor model.
fn ft_written(f: &mut FtDevice, index: u16, _sub: u8) {
    if index == OD_BIAS_COMMAND {
        if let Some(v) = f.dev.od().get_u8(OD_BIAS_COMMAND, 0) {
            let _ = f.sensor.write_bias_command(v);
        }
    } else if index == OD_TARE_SAMPLES
        && let Some(n) = f.dev.od().get_u16(OD_TARE_SAMPLES, 0)
    {
        let _ = f.sensor.write_tare_samples(n);
    }
}

/// Puts one sample (the profile's two payloads) into the dictionary objects the TPDOs map:
/// 0x2010:1..6 counts Fx..Mz, 0x2011 counter, 0x2012:1 state byte, 0x2012:2 fault byte.
fn write_ft_sample(dev: &mut Device, p1: &[u8; 8], p2: &[u8; 8]) {
    let od = dev.od_mut();
    for k in 0..3 {
        let f = i16::from_le_bytes([p1[2 * k], p1[2 * k + 1]]);
        let m = i16::from_le_bytes([p2[2 * k], p2[2 * k + 1]]);
        let _ = od.set(OD_CHANNEL_COUNTS, k as u8 + 1, Value::I16(f));
        let _ = od.set(OD_CHANNEL_COUNTS, k as u8 + 4, Value::I16(m));
    }
    let _ = od.set(OD_SAMPLE_COUNTER, 0, Value::U8(p1[6]));
    let _ = od.set(OD_STATUS, 1, Value::U8(p1[7]));
    let _ = od.set(OD_STATUS, 2, Value::U8(p2[7]));
}

/// A running emulator thread: stop it to get the emulator back.
#[derive(Debug)]
pub struct EmulatorThread<B: CanBus + Send + 'static> {
    handle: Option<JoinHandle<Emulator<B>>>,
    stop: Arc<AtomicBool>,
    truth: Arc<Mutex<GroundTruth>>,
}

impl<B: CanBus + Send + 'static> EmulatorThread<B> {
    /// The ground truth of the latest completed cycle.
    pub fn truth(&self) -> Option<GroundTruth> {
        self.truth.lock().ok().map(|t| t.clone())
    }

    /// Stops the thread and returns the emulator (`None` if the thread panicked).
    pub fn stop(mut self) -> Option<Emulator<B>> {
        self.stop.store(true, Ordering::SeqCst);
        self.handle.take().and_then(|h| h.join().ok())
    }
}

impl<B: CanBus + Send + 'static> Drop for EmulatorThread<B> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl<B: CanBus + Send + 'static> Emulator<B> {
    /// Runs [`poll`](Self::poll) in a thread of its own with time from `clock`, idling `idle` between
    /// polls that found nothing to do.
    pub fn spawn(mut self, clock: Arc<dyn Clock>, idle: Duration) -> EmulatorThread<B> {
        let stop = Arc::new(AtomicBool::new(false));
        let truth = Arc::new(Mutex::new(self.truth.clone()));
        let (s, t) = (stop.clone(), truth.clone());
        let handle = std::thread::spawn(move || {
            while !s.load(Ordering::SeqCst) {
                let rounds = self.poll(clock.now());
                if rounds > 0 {
                    if let Ok(mut g) = t.lock() {
                        g.clone_from(&self.truth);
                    }
                } else {
                    std::thread::sleep(idle);
                }
            }
            self
        });
        EmulatorThread {
            handle: Some(handle),
            stop,
            truth,
        }
    }
}

impl Emulator<can_protocol::MemoryPort> {
    /// Wires every bus's [`Fault::BusOff`] and [`Fault::ErrorPassive`] windows to the other ports
    /// of its in-memory bus (the master's): they get the controller events, and a bus-off port
    /// can neither send nor hear.
    pub fn wire_memory_bus_faults(&mut self) {
        for b in 0..self.buses.len() {
            let injector = self.buses[b].fault_injector();
            self.bus_faults.set_injector(b, injector);
        }
    }
}
