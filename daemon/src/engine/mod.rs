//! The cyclic engine: brings the drives and sensors to operation (NMT, SDO set-up of mappings and
//! mode, CiA 402 enable, sensor bias), then each cycle sends SYNC, gathers the PDOs until the
//! cycle's deadline, runs the controller step and sends the targets. The same code runs on the robot
//! (SocketCAN) and in the simulation (in-memory bus): only the [`Pump`] differs — on the robot it
//! waits for the bus, in simulation it advances the emulated robot.
//!
//! Fault reactions (the README's table): every fault latches [`EngineState::Fault`], in which the
//! engine stops stepping the controller and keeps sending the last targets, so a clamped object
//! stays clamped by position; the grip is never opened on the engine's own initiative. `reset-fault`
//! is accepted only once the cause is gone; the controller then resumes in Hold from the held target
//! (no jump).

mod faults;

use std::time::Duration;

use can_protocol::cia402::DriveEvent;
use can_protocol::master::Master;
use can_protocol::master::{BusMaster, DriveSpec, MasterConfig, MasterEvent, NodeSpec};
use can_protocol::nmt::NodeEvent;
use can_protocol::{BusEvent, CanBus, Frame, Instant, NodeId};
use control::model::{Data, DualArmModel, FrameId};
use control::{Controller, ControllerConfig, Flags, Measurements, Output, Phase};
use ft_sensor::{
    BringUp, Calibration, CalibrationSource, DriverConfig, FtDriver, Liveness, Reading, SensorId,
    SensorProtocol, Side, ToolLoad,
};
use nalgebra::{Isometry3, SVector, Vector3};

use crate::config::{Arm, Config};
use crate::rt::{
    BusIndex, Command, CommandError, CycleOutcome, EngineState, Event, JointIndex, NodeSlot,
    StatusSnapshot,
};

pub use faults::FaultPolicy;

/// Joints of the dual-arm robot.
pub const NJ: usize = 14;

/// Lets time pass while the engine waits for the bus: on the robot it sleeps (the devices run by
/// themselves), in simulation it advances the emulated robot in lockstep.
pub trait Pump {
    /// The current time.
    fn now(&mut self) -> Instant;
    /// Waits (or simulates) until `until` at the latest, returning early if frames may have
    /// arrived; returns the time afterwards.
    fn wait_until(&mut self, until: Instant) -> Instant;

    /// The cycle's receive phase begins (the SYNCs are out): a pump that waits on the sockets
    /// looks which ones already hold frames. Default: nothing to do.
    fn receive_phase(&mut self) {}

    /// Waits in the cycle's receive phase for the next frames, until `until` at the latest. A
    /// pump that cannot wait on the buses (the default) waits one `poll` slice; one that can
    /// ([`SocketPump`]) waits until a bus is readable.
    fn wait_frames(&mut self, now: Instant, poll: Duration, until: Instant) -> Instant {
        self.wait_until((now + poll).min(until))
    }

    /// System calls the pump made to wait on the buses (the `ppoll`s of [`SocketPump`]).
    fn wait_calls(&self) -> u64 {
        0
    }
}

/// System calls of the buses and of the pump's waits (see [`Engine::bus_io`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusIoCounts {
    /// Receive and send calls of all buses, and the frames they moved.
    pub io: can_protocol::bus::IoCounters,
    /// `ppoll` calls of the pump ([`SocketPump`]).
    pub waits: u64,
}

impl BusIoCounts {
    /// All system calls counted.
    pub fn calls(&self) -> u64 {
        self.io.calls() + self.waits
    }

    fn since(&self, o: &BusIoCounts) -> BusIoCounts {
        let d = |a: u64, b: u64| a.saturating_sub(b);
        BusIoCounts {
            io: can_protocol::bus::IoCounters {
                recv_calls: d(self.io.recv_calls, o.io.recv_calls),
                send_calls: d(self.io.send_calls, o.io.send_calls),
                poll_calls: d(self.io.poll_calls, o.io.poll_calls),
                frames_received: d(self.io.frames_received, o.io.frames_received),
                frames_sent: d(self.io.frames_sent, o.io.frames_sent),
            },
            waits: d(self.waits, o.waits),
        }
    }
}

/// [`Engine::bus_io`]: since start-up, and over the control cycles (their count and counts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusIo {
    /// Everything since the buses were opened (start-up included).
    pub total: BusIoCounts,
    /// Control cycles run and the calls they made (`None` before the first cycle).
    pub cyclic: Option<(u64, BusIoCounts)>,
}

impl std::fmt::Display for BusIo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Some((n, c)) = self.cyclic else {
            return write!(f, "no control cycle yet");
        };
        let per = |x: u64| x as f64 / n.max(1) as f64;
        write!(
            f,
            "{:.1} bus system calls per cycle over {n} cycles (recvmmsg {:.1}, send {:.1}, ppoll {:.1}, poll {:.1}; frames in {:.1}, out {:.1})",
            per(c.calls()),
            per(c.io.recv_calls),
            per(c.io.send_calls),
            per(c.waits),
            per(c.io.poll_calls),
            per(c.io.frames_received),
            per(c.io.frames_sent),
        )
    }
}

/// The robot's pump on SocketCAN: waits on the buses' sockets with one `ppoll` (a
/// [`can_protocol::bus::SocketSet`] the buses joined) instead of sleeping in slices, so the
/// receive phase wakes when a frame arrives and reads only the buses that have some. Outside the
/// receive phase (start-up's fixed waits) it sleeps as [`WallPump`] does and then has every bus
/// read.
#[derive(Debug)]
pub struct SocketPump {
    wall: WallPump,
    set: can_protocol::bus::SocketSet,
}

impl SocketPump {
    /// A pump whose time origin is `epoch`, waiting on the sockets of `set`.
    pub fn new(epoch: std::time::Instant, set: can_protocol::bus::SocketSet) -> Self {
        SocketPump {
            wall: WallPump::new(epoch),
            set,
        }
    }
}

impl Pump for SocketPump {
    fn now(&mut self) -> Instant {
        self.wall.now()
    }

    fn wait_until(&mut self, until: Instant) -> Instant {
        let t = self.wall.wait_until(until);
        self.set.mark_all();
        t
    }

    fn receive_phase(&mut self) {
        if self.set.wait(Duration::ZERO, u64::MAX).is_err() {
            self.set.mark_all();
        }
    }

    fn wait_frames(&mut self, now: Instant, _poll: Duration, until: Instant) -> Instant {
        if until > now
            && self
                .set
                .wait(until.saturating_duration_since(now), u64::MAX)
                .is_err()
        {
            // A poll error (none is expected): read every bus, as a sleep would have.
            self.set.mark_all();
        }
        self.now()
    }

    fn wait_calls(&self) -> u64 {
        self.set.polls()
    }
}

/// The robot's pump: the devices run by themselves, so waiting is sleeping on the monotonic clock.
/// Time is microseconds since `epoch` (give the engine the same epoch with [`Engine::set_epoch`]).
#[derive(Debug, Clone, Copy)]
pub struct WallPump {
    epoch: std::time::Instant,
}

impl WallPump {
    /// A pump whose time origin is `epoch`.
    pub fn new(epoch: std::time::Instant) -> Self {
        WallPump { epoch }
    }
}

impl Pump for WallPump {
    fn now(&mut self) -> Instant {
        let us = self.epoch.elapsed().as_micros();
        Instant::from_micros(u64::try_from(us).unwrap_or(u64::MAX))
    }

    fn wait_until(&mut self, until: Instant) -> Instant {
        let now = self.now();
        if until > now {
            std::thread::sleep(until.saturating_duration_since(now));
        }
        self.now()
    }
}

/// Something went wrong building the engine or bringing the robot up.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The robot model could not be used.
    #[error("robot model: {0}")]
    Model(#[from] control::model::ModelError),
    /// The controller rejected its configuration.
    #[error("controller: {0}")]
    Controller(#[from] control::ControlError),
    /// A CANopen error (bus, SDO, drive) during set-up.
    #[error("CANopen: {0}")]
    Protocol(#[from] can_protocol::Error),
    /// An F/T sensor driver error.
    #[error("F/T sensor: {0}")]
    Ft(#[from] ft_sensor::Error),
    /// A configuration inconsistency found while building the engine.
    #[error("configuration: key `{key}` = {value}: {reason}")]
    Config {
        /// The key.
        key: String,
        /// The value.
        value: String,
        /// Why.
        reason: &'static str,
    },
    /// Start-up did not finish in time.
    #[error("start-up: {what} did not complete within {timeout:?}; not ready: {pending}")]
    StartupTimeout {
        /// Which stage (`bring-up`, `enable`, `tare`).
        what: &'static str,
        /// The time allowed.
        timeout: Duration,
        /// The nodes or joints that were not ready.
        pending: String,
    },
    /// A node failed during start-up.
    #[error("start-up: {0}")]
    Startup(String),
    /// An F/T sensor's answer to the identity query is not the configured one, or did not come.
    #[error(
        "start-up refused: F/T sensor {sensor} on {bus}: {field} is {found}, expected {expected} (`[[sensor]] expected_{field}`, `identity_timeout_ms`)"
    )]
    SensorIdentity {
        /// The sensor's configured name.
        sensor: String,
        /// Its bus.
        bus: String,
        /// `model`, `serial` or `firmware`.
        field: &'static str,
        /// The configured value (quoted), or "an answer".
        expected: String,
        /// What came (quoted), or "no answer within …".
        found: String,
    },
    /// Start-up found an object clamped while drives hold no torque (braked, faulted, or not
    /// answering). Those drives were sent no NMT command (their reset waits for the clamp check,
    /// which found the object), and nothing that drops torque was sent to any drive; the holding
    /// drives keep their targets. `clampd run` exits 3, which the unit does not restart on.
    #[error(
        "start-up refused: an object is clamped (pad forces {left:.1} N left, {right:.1} N right; F/T bias: {ft_bias}) but these drives hold no torque: {drives}; enabling them would open their brakes into the load with no holding torque, so nothing was enabled, these drives were sent no NMT command and no drive a command that drops torque (support the object, then start clampd again)"
    )]
    ClampedWithoutTorque {
        /// Left pad force (N).
        left: f64,
        /// Right pad force (N).
        right: f64,
        /// Where the F/T bias of the pad forces came from.
        ft_bias: &'static str,
        /// The drives, with their state.
        drives: String,
    },
}

/// `clampd run`'s exit status for [`EngineError::ClampedWithoutTorque`] (systemd:
/// `RestartPreventExitStatus=2 3`, a restart would find the same and loop).
pub const EXIT_CLAMPED_WITHOUT_TORQUE: u8 = 3;

/// An F/T sensor whose calibration read back at start-up differs from the configured one.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationDifference {
    /// Which sensor.
    pub side: Side,
    /// The configured calibration (the factory default).
    pub configured: Calibration,
    /// The calibration the sensor reported (in use).
    pub device: Calibration,
}

/// One F/T sensor as the engine sees it: through the profile boundary only
/// ([`ft_sensor::SensorProtocol`], behind the driver), never by its protocol's name.
#[derive(Debug)]
struct FtSlot {
    bus: usize,
    slot: NodeSlot,
    frame: FrameId,
    driver: FtDriver,
    stale: u32,
    /// Cycles without a new sample after which the sensor is stale (a fault).
    stale_limit: u32,
    /// Frames that start a plain-CAN sensor (sent once the CANopen nodes are up).
    bring_up: Vec<Frame>,
    /// Its configured name (`left_ft`) and identity check.
    name: String,
    identity: crate::config::IdentityCheck,
}

/// Tunables of the engine (from the configuration).
#[derive(Debug, Clone)]
pub struct EngineParams {
    /// Cycle period.
    pub cycle: Duration,
    /// Time reserved at the end of the cycle for the controller step and the transmission.
    pub step_reserve: Duration,
    /// Poll interval while waiting for PDOs.
    pub poll: Duration,
    /// Samples averaged for the F/T tare at start-up.
    pub tare_samples: u32,
    /// Time allowed for NMT bring-up.
    pub bringup_timeout: Duration,
    /// Time allowed for the CiA 402 enable.
    pub enable_timeout: Duration,
    /// SDO response timeout of the bus masters (`faults.sdo_timeout_ms`).
    pub sdo_timeout: Duration,
    /// Time a node may take to boot or to report Operational (`faults.boot_timeout_ms`).
    pub boot_timeout: Duration,
    /// Bring-up attempts per node (`faults.boot_attempts`).
    pub boot_attempts: u32,
    /// Heartbeat producer time written to every node (`faults.heartbeat_producer_ms`, 0x1017).
    pub heartbeat_period: Duration,
    /// Heartbeat consumer timeout (`faults.heartbeat_timeout_ms`).
    pub heartbeat_timeout: Duration,
    /// The master's own heartbeat and the drives' reaction to losing it (`faults.master_node_id`,
    /// `master_heartbeat_ms`, `drive_heartbeat_consumer_ms`, `abort_connection_option`,
    /// `quick_stop_option`); `None` with `master_heartbeat_ms = 0`.
    pub master_heartbeat: Option<can_protocol::master::MasterHeartbeat>,
    /// Fault thresholds.
    pub faults: FaultPolicy,
}

impl EngineParams {
    /// Parameters from the daemon configuration.
    pub fn from_config(cfg: &Config) -> Self {
        let cycle = cfg.period();
        EngineParams {
            cycle,
            step_reserve: cycle.mul_f64((1.0 - cfg.rt.deadline_fraction).clamp(0.05, 0.9)),
            poll: Duration::from_micros(20),
            tare_samples: 200,
            // Every attempt's boot-up, and at least 3 s for the SDO set-up after the slowest.
            bringup_timeout: Duration::from_secs(5).max(Duration::from_millis(
                u64::from(cfg.faults.boot_timeout_ms) * u64::from(cfg.faults.boot_attempts.max(1))
                    + 3000,
            )),
            enable_timeout: Duration::from_secs(2),
            sdo_timeout: Duration::from_millis(u64::from(cfg.faults.sdo_timeout_ms)),
            boot_timeout: Duration::from_millis(u64::from(cfg.faults.boot_timeout_ms)),
            boot_attempts: cfg.faults.boot_attempts,
            heartbeat_period: Duration::from_millis(u64::from(cfg.faults.heartbeat_producer_ms)),
            heartbeat_timeout: Duration::from_millis(u64::from(cfg.faults.heartbeat_timeout_ms)),
            master_heartbeat: master_heartbeat(cfg),
            faults: FaultPolicy::from_config(cfg),
        }
    }
}

impl EngineParams {
    /// The bus masters' configuration (each bus the same).
    pub fn master_config(&self) -> MasterConfig {
        MasterConfig {
            cycle: self.cycle,
            heartbeat_period: self.heartbeat_period,
            heartbeat_timeout: self.heartbeat_timeout,
            // Per drive the same bound as the engine's start-up for all drives (the master's own
            // default, 200 ms, is too short for a loaded machine or a slow test guest).
            enable_timeout: self.enable_timeout,
            sdo_timeout: self.sdo_timeout,
            boot_timeout: self.boot_timeout,
            boot_attempts: self.boot_attempts,
            master_heartbeat: self.master_heartbeat,
        }
    }
}

/// Each `[[joint]]`'s device description (`device`), parsed once per file; `None` for a joint
/// that names none, which is warned about (it gets the built-in CiA 402 profile).
pub fn load_descriptions(
    cfg: &Config,
) -> Result<Vec<Option<std::sync::Arc<can_protocol::eds::DeviceDescription>>>, EngineError> {
    let mut loaded: Vec<(
        std::path::PathBuf,
        std::sync::Arc<can_protocol::eds::DeviceDescription>,
    )> = Vec::new();
    let mut out = Vec::with_capacity(cfg.joint.len());
    for j in &cfg.joint {
        let Some(path) = &j.device else {
            tracing::warn!(
                joint = %j.name,
                "no device description ([[joint]] device): the built-in CiA 402 profile is used and the drive's identity is not checked"
            );
            out.push(None);
            continue;
        };
        if let Some((_, d)) = loaded.iter().find(|(p, _)| p == path) {
            out.push(Some(std::sync::Arc::clone(d)));
            continue;
        }
        let d = std::sync::Arc::new(can_protocol::eds::DeviceDescription::from_file(path)?);
        loaded.push((path.clone(), std::sync::Arc::clone(&d)));
        out.push(Some(d));
    }
    Ok(out)
}

/// The master heartbeat of the configuration (`None`: `faults.master_heartbeat_ms = 0`, or a
/// node id outside 1..=127, which `validate` refuses).
fn master_heartbeat(cfg: &Config) -> Option<can_protocol::master::MasterHeartbeat> {
    let f = &cfg.faults;
    if f.master_heartbeat_ms == 0 {
        return None;
    }
    Some(can_protocol::master::MasterHeartbeat {
        node: NodeId::new(f.master_node_id).ok()?,
        period: Duration::from_millis(u64::from(f.master_heartbeat_ms)),
        consumer_time: Duration::from_millis(u64::from(f.drive_heartbeat_consumer_ms)),
        abort_connection_option: f.abort_connection_option,
        quick_stop_option: f.quick_stop_option,
    })
}

/// The cyclic engine over buses of type `B`, waiting through pump `P`.
pub struct Engine<B: CanBus, P: Pump> {
    master: Master<B>,
    pump: P,
    params: EngineParams,
    controller: Controller,
    model: DualArmModel,
    data: Data<NJ>,
    sensors: [FtSlot; 2],
    joint_slot: [NodeSlot; NJ],
    joint_bus: [usize; NJ],
    node_count: usize,
    meas: Measurements,
    q_hold: SVector<f64, NJ>,
    targets_valid: bool,
    state: EngineState,
    fault: Option<Event>,
    fault_count: u32,
    faults: faults::FaultTracker,
    outcome: CycleOutcome,
    last_cycle: Option<Instant>,
    cycle: u64,
    /// Cycle count and bus system calls when the first control cycle began.
    io_at_first_cycle: Option<(u64, BusIoCounts)>,
    epoch: std::time::Instant,
    telemetry: Option<(crate::telemetry::TelemetryProducer, Vec<f64>)>,
    pace: f64,
    calibration_diff: [Option<CalibrationDifference>; 2],
    /// `record start` was accepted and no `record stop` since (reported in the status).
    recording: bool,
    /// Received frames with an id nothing on their bus uses (the master's own counters hold the
    /// malformed ones).
    unknown_frames: u64,
    /// The targets the drives held at the end of start-up (the controller's first targets).
    start_targets: SVector<f64, NJ>,
    /// The clamp start-up took over, if any.
    adopted_clamp: Option<control::AdoptedClamp>,
    /// `restore_ft_biases` was called.
    biases_restored: bool,
    /// The squeeze floor (N) of a clamp adopted without a known F/T bias: the squeeze target's
    /// `min_target` is at least this until the release (see [`Engine::start_up`]).
    squeeze_floor: Option<f64>,
    /// `internal_force.min_target` of the configuration in force (start-up, then SIGHUP).
    min_target_applied: f64,
    /// Bus condition events received (error frames, TX queue full).
    bus_events: u64,
}

impl<B: CanBus, P: Pump> std::fmt::Debug for Engine<B, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("state", &self.state)
            .field("cycle", &self.cycle)
            .field("fault", &self.fault)
            .finish_non_exhaustive()
    }
}

fn config_err(key: impl Into<String>, value: impl ToString, reason: &'static str) -> EngineError {
    EngineError::Config {
        key: key.into(),
        value: value.to_string(),
        reason,
    }
}

impl<B: CanBus, P: Pump> Engine<B, P> {
    /// Builds the engine: one bus master per configured bus (`buses` in the order of `cfg.bus`),
    /// the 14 drives and two sensors on their nodes, the controller on `model`.
    pub fn new(
        cfg: &Config,
        controller_cfg: ControllerConfig,
        model: DualArmModel,
        buses: Vec<B>,
        pump: P,
    ) -> Result<Self, EngineError> {
        let params = EngineParams::from_config(cfg);
        if buses.len() != cfg.bus.len() {
            return Err(config_err(
                "bus",
                buses.len(),
                "one transport per configured bus is needed",
            ));
        }
        let mcfg = params.master_config();
        let descriptions = load_descriptions(cfg)?;
        let mut master = Master::new();
        for b in buses {
            master.add_bus(BusMaster::new(b, mcfg.clone()));
        }
        let bus_index = |name: &str, key: String| -> Result<usize, EngineError> {
            cfg.bus
                .iter()
                .position(|b| b.name == name)
                .ok_or_else(|| config_err(key, name, "no [[bus]] with this name"))
        };
        // Node slots: the configuration's node table (joints in configuration order, then sensors).
        let table = cfg.node_table();
        let slot_of = |name: &str| -> Result<NodeSlot, EngineError> {
            table
                .iter()
                .position(|n| n.name == name)
                .and_then(NodeSlot::new)
                .ok_or_else(|| config_err("joint/sensor", name, "not in the node table"))
        };
        // Drives in the model's joint order, so the master's global drive index is the joint index.
        let mut joint_slot = [NodeSlot::new(0).unwrap_or_else(|| unreachable!()); NJ];
        let mut joint_bus = [0usize; NJ];
        for (j, name) in model.joint_names().iter().enumerate() {
            let Some(ji) = cfg.joint.iter().position(|c| &c.name == name) else {
                return Err(config_err(
                    "joint",
                    name,
                    "the URDF joint has no [[joint]] entry",
                ));
            };
            let jc = &cfg.joint[ji];
            let bus = bus_index(&jc.bus, format!("joint[{ji}].bus"))?;
            let node = NodeId::new(jc.node)?;
            let index = master.add_described_drive(
                bus,
                DriveSpec {
                    joint: name.clone(),
                    node,
                    units: jc.units(),
                },
                descriptions[ji].clone(),
            )?;
            if index != j {
                return Err(config_err(
                    format!("joint[{ji}]"),
                    name,
                    "drive order does not match the URDF",
                ));
            }
            joint_slot[j] = slot_of(name)?;
            joint_bus[j] = bus;
        }
        let mut data = model.new_data();
        model.update_kinematics(&mut data, &SVector::zeros());
        let mut sensors = Vec::with_capacity(2);
        for side in [Side::Left, Side::Right] {
            let arm = if side == Side::Left {
                Arm::Left
            } else {
                Arm::Right
            };
            let Some(si) = cfg.sensor.iter().position(|s| s.arm == arm) else {
                return Err(config_err(
                    "sensor",
                    format!("{arm:?}"),
                    "no [[sensor]] for this arm",
                ));
            };
            let sc = &cfg.sensor[si];
            let bus = bus_index(&sc.bus, format!("sensor[{si}].bus"))?;
            let node = NodeId::new(sc.node)?;
            let protocol = sc
                .protocol(si, cfg.cycle_rate_hz)
                .map_err(|e| EngineError::Config {
                    key: e.key,
                    value: e.value,
                    reason: "not a valid F/T sensor profile (see `clampd check-config`)",
                })?;
            // Valid once `protocol` is (checked there).
            let identity = sc.identity_check(si).map_err(|e| EngineError::Config {
                key: e.key,
                value: e.value,
                reason: "not a valid F/T sensor identity (see `clampd check-config`)",
            })?;
            let stale_limit =
                sc.stale_cycles(&protocol, cfg.cycle_rate_hz, params.faults.ft_stale_cycles);
            let (sensor_frame, pad_frame) = match side {
                Side::Left => ("left_ft_sensor", "left_pad"),
                Side::Right => ("right_ft_sensor", "right_pad"),
            };
            let frame = model.frame(sensor_frame)?;
            let pad = model.frame(pad_frame)?;
            let (mass, com, _) = model.tool_inertial(frame);
            let sensor_pose = model.frame_pose(&data, frame);
            let pad_pose = model.frame_pose(&data, pad);
            let mut dcfg =
                DriverConfig::urdf_default(SensorId::new(side, ft_sensor::NodeId::new(sc.node)?));
            dcfg.tool = ToolLoad { mass, com };
            dcfg.sensor_to_pad = sensor_pose.inverse() * pad_pose;
            dcfg.gravity = model.gravity();
            dcfg.stale_after_cycles = stale_limit;
            dcfg.cycle_time = params.cycle.as_secs_f64();
            // A sensor supervised by its samples alone may be slower than the loop: its last
            // sample is held (with its age) until the stale limit.
            dcfg.hold_last_sample = protocol.liveness() == Liveness::FreshSamples;
            // The device's calibration is read at start-up (`apply_device_calibrations`); a
            // configured one is in use from the start.
            let calibration = match protocol.configured_calibration() {
                Some(c) => c?,
                None => Calibration::factory_default(),
            };
            let bring_up = protocol.bring_up();
            let driver = FtDriver::with_protocol(dcfg, calibration, protocol)?;
            let sensor_id = driver.sensor();
            let bring_up = match bring_up {
                BringUp::Canopen => {
                    master.buses_mut()[bus].add_node(NodeSpec {
                        name: sc.name.clone(),
                        node,
                        setup: ft_sensor::setup::setup_ops(
                            sensor_id,
                            cfg.faults.heartbeat_producer_ms.min(u32::from(u16::MAX)) as u16,
                        ),
                    })?;
                    Vec::new()
                }
                // No NMT, no SDO, not waited for: a plain-CAN device is no node of the master.
                BringUp::Plain(frames) => frames,
            };
            sensors.push(FtSlot {
                bus,
                slot: slot_of(&sc.name)?,
                frame,
                driver,
                stale: 0,
                stale_limit,
                bring_up,
                name: sc.name.clone(),
                identity,
            });
        }
        let sensors: [FtSlot; 2] = match sensors.try_into() {
            Ok(s) => s,
            Err(_) => unreachable!("two sensors were pushed"),
        };
        let controller_min_target = controller_cfg.internal_force.min_target;
        let controller = Controller::new(model.clone(), controller_cfg)?;
        let meas = Measurements {
            q: SVector::zeros(),
            qd: None,
            tau: SVector::zeros(),
            wrench: [nalgebra::Vector6::zeros(); 2],
            wrench_valid: [false; 2],
            wrench_age: [0.0; 2],
            dt: params.cycle.as_secs_f64(),
        };
        let faults = faults::FaultTracker::new(table.len(), params.faults);
        Ok(Engine {
            master,
            pump,
            params,
            controller,
            model,
            data,
            sensors,
            joint_slot,
            joint_bus,
            node_count: table.len(),
            meas,
            q_hold: SVector::zeros(),
            targets_valid: false,
            state: EngineState::Starting,
            fault: None,
            fault_count: 0,
            faults,
            outcome: CycleOutcome::default(),
            last_cycle: None,
            cycle: 0,
            io_at_first_cycle: None,
            epoch: std::time::Instant::now(),
            telemetry: None,
            pace: 1.0,
            calibration_diff: [None, None],
            recording: false,
            unknown_frames: 0,
            bus_events: 0,
            start_targets: SVector::zeros(),
            adopted_clamp: None,
            biases_restored: false,
            squeeze_floor: None,
            min_target_applied: controller_min_target,
        })
    }

    /// The loop runs at `pace` × the configured cycle rate (`clampd run --pace`, 0 < pace ≤ 1;
    /// other values mean 1). Two things follow: the start-up's exchange period and its bring-up,
    /// enable and tare bounds are divided by `pace`, and in the cyclic part the controller's dt
    /// is the configured period (the lockstep robot advances one configured period per SYNC
    /// round, also after the loop skipped cycles in an overrun).
    ///
    /// The bus masters' SDO and boot timeouts are divided by `pace` as well: a lockstep emulator
    /// slowed with the loop (a TCG guest: one physics round ~14 ms, more on a loaded host) answers
    /// an SDO request within its own processing time, not within a real device's 100 ms
    /// (`SDO 1800:01 on node 40: no response within 100ms` was seen in the guest at pace 0.02).
    /// So are the heartbeat producer time written to the nodes (0x1017,
    /// `faults.heartbeat_producer_ms`) and the consumer timeout (`faults.heartbeat_timeout_ms`):
    /// every time of the configuration is robot time, and their ratio stays as configured. So
    /// are the master's own heartbeat period (`faults.master_heartbeat_ms`) and the consumer
    /// time written to the drives (0x1016, `faults.drive_heartbeat_consumer_ms`).
    /// Call before [`Engine::start_up`] (the producer time is written in the nodes' set-up).
    pub fn set_pace(&mut self, pace: f64) {
        self.pace = if pace.is_finite() && pace > 0.0 && pace <= 1.0 {
            pace
        } else {
            1.0
        };
        let (sdo, boot) = (
            self.params.sdo_timeout.div_f64(self.pace),
            self.params.boot_timeout.div_f64(self.pace),
        );
        let (hb_period, hb_timeout) = (
            self.params.heartbeat_period.div_f64(self.pace),
            self.params.heartbeat_timeout.div_f64(self.pace),
        );
        let master_hb = self.params.master_heartbeat.map(|h| {
            (
                h.period.div_f64(self.pace),
                h.consumer_time.div_f64(self.pace),
            )
        });
        for b in self.master.buses_mut() {
            b.set_timeouts(sdo, boot);
            b.set_heartbeat(hb_period, hb_timeout);
            if let Some((period, consumer)) = master_hb {
                b.set_master_heartbeat(period, consumer);
            }
        }
    }

    /// The old name of [`Engine::set_pace`] (it scales the cyclic dt too, not only the start-up).
    #[deprecated(note = "renamed to set_pace: the pace also scales the controller's dt")]
    pub fn set_start_up_pace(&mut self, pace: f64) {
        self.set_pace(pace);
    }

    /// The pace set by [`Engine::set_pace`] (1 = real time).
    pub fn pace(&self) -> f64 {
        self.pace
    }

    /// Records a telemetry row (the columns of `Schema::clampd(false)`) every cycle into `producer`
    /// while a recording runs (`clampd ctl record start`): a bounded copy into a preallocated queue,
    /// dropped and counted when the queue is full; the file is written by another thread.
    pub fn set_telemetry(&mut self, producer: crate::telemetry::TelemetryProducer) {
        let width = crate::telemetry::Schema::clampd(false).len();
        self.telemetry = Some((producer, vec![0.0; width]));
    }

    /// The controller (read-only), e.g. for telemetry.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Swaps the controller's solvers (see [`Controller::swap_solvers`]): fault tests inject a
    /// solver that fails on demand to show the engine's reaction in closed loop.
    pub fn swap_solvers(
        &mut self,
        hqp: Box<dyn control::hqp::HqpSolver + Send>,
        force_solver: Box<dyn control::internal_force::InternalForceSolver + Send>,
    ) -> (
        Box<dyn control::hqp::HqpSolver + Send>,
        Box<dyn control::internal_force::InternalForceSolver + Send>,
    ) {
        self.controller.swap_solvers(hqp, force_solver)
    }

    /// The controller's last output.
    pub fn output(&self) -> &Output {
        self.controller.output()
    }

    /// The last F/T readings (left, right).
    pub fn ft_readings(&self) -> [&Reading; 2] {
        [
            self.sensors[0].driver.reading(),
            self.sensors[1].driver.reading(),
        ]
    }

    /// The last measurements handed to the controller.
    pub fn measurements(&self) -> &Measurements {
        &self.meas
    }

    /// What the last cycle produced (events, missing PDOs, step time).
    pub fn last_outcome(&self) -> &CycleOutcome {
        &self.outcome
    }

    /// The engine state.
    pub fn state(&self) -> EngineState {
        self.state
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<Event> {
        self.fault
    }

    /// Cycles run since start-up.
    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// The pump (e.g. the emulator in simulation).
    pub fn pump(&self) -> &P {
        &self.pump
    }

    /// The pump, mutable.
    pub fn pump_mut(&mut self) -> &mut P {
        &mut self.pump
    }

    /// The CANopen master (for diagnostics: counters, node states).
    pub fn master(&self) -> &Master<B> {
        &self.master
    }

    /// The time origin of the `std::time::Instant`s of `Engine::cycle`.
    pub fn epoch(&self) -> std::time::Instant {
        self.epoch
    }

    /// Sets the time origin (the simulation uses it to map simulated time to `std::time::Instant`).
    pub fn set_epoch(&mut self, epoch: std::time::Instant) {
        self.epoch = epoch;
    }

    fn to_proto(&self, t: std::time::Instant) -> Instant {
        let us = t.saturating_duration_since(self.epoch).as_micros();
        Instant::from_micros(u64::try_from(us).unwrap_or(u64::MAX))
    }

    /// Start-up (not real-time; may take seconds). Ends in [`EngineState::Hold`], or in
    /// [`EngineState::Clamped`] when it adopted a clamped object. Every failure names the node
    /// or joint.
    ///
    /// 1. NMT bring-up ([`can_protocol::master::BusMaster::start`]): each drive's CiA 402 state,
    ///    mode, actual position and target are read by SDO *before any NMT command*; a drive in
    ///    Operation enabled or Quick stop active is adopted with its own target 0x607A and
    ///    brought up without reset communication (enter pre-operational, SDO set-up, start);
    ///    a drive that holds nothing (braked, faulted, or not answering the probe) is sent no
    ///    NMT command yet ([`can_protocol::master::NodePhase::Deferred`]); the F/T sensors whose
    ///    profile is a CANopen node ([`BringUp::Canopen`]) are reset and brought up; the others
    ///    ([`BringUp::Plain`]) are not waited for and get their start frames once the nodes are up.
    /// 2. Sensor calibrations read back (those from the device; configured ones are in use
    ///    already).
    /// 3. [`EngineState::Adopting`]: SYNC exchange with every adopted drive at its own target (a
    ///    drive in quick stop returns to Operation enabled by transition 16, never through
    ///    disable voltage), until they are enabled and both F/T sensors delivered a wrench. If
    ///    both pads press with at least `approach.contact_force` (the controller's contact
    ///    threshold, [`Controller::clamped_pad_forces`]), an object is clamped:
    ///    - a drive that holds nothing (step 1's deferred drives) is not touched: start-up fails
    ///      with [`EngineError::ClampedWithoutTorque`] naming it, and the drives that hold
    ///      nothing were sent no NMT command, the holding ones nothing that drops torque;
    ///    - else the F/T bias of the previous run is kept (restored with
    ///      [`Engine::restore_ft_biases`], else zero — never a tare, which would subtract the
    ///      squeeze), the controller takes over the clamp from the measured pad forces
    ///      ([`Controller::adopt_clamp`]) and start-up ends in Clamped.
    ///
    ///    Otherwise the deferred drives get NMT reset communication and their plain bring-up.
    /// 4. Otherwise the CiA 402 enable of the other drives (target = actual before the enable),
    ///    the F/T tare with the arms at rest, Hold.
    ///
    /// In every case the controller's first targets are the ones the drives hold
    /// ([`Controller::set_start_targets`]), not the measured positions: no step at the start.
    pub fn start_up(&mut self) -> Result<(), EngineError> {
        let mut now = self.pump.now();
        // Step 1 resets no drive that holds nothing: its reset waits for the clamp check of
        // step 3 (a braked or faulted drive of an arm holding an object is never reset).
        self.master.set_defer_resets(true);
        self.master.start(now)?;
        now = self.wait_bring_up(now, Master::all_operational_or_deferred)?;
        now = self.identify_sensors(now)?;
        self.start_plain_sensors()?;
        self.apply_device_calibrations()?;
        let adopted: Vec<usize> = (0..NJ)
            .filter(|&j| self.master.drive_probe(j).is_some_and(|p| p.adopted))
            .collect();
        for j in 0..NJ {
            if let Some(p) = self.master.drive_probe(j) {
                tracing::info!(
                    joint = %self.model.joint_names()[j],
                    state = p.state().name(),
                    statusword = p.statusword,
                    mode = p.mode,
                    position_counts = p.position,
                    target_counts = p.target,
                    demand_counts = ?p.demand,
                    adopted = p.adopted,
                    "drive found at start-up"
                );
            } else {
                tracing::info!(
                    joint = %self.model.joint_names()[j],
                    "drive did not answer the start-up probe"
                );
            }
        }
        // Step 3: the pad forces (and the adopted drives enabled at their own targets) before
        // any NMT command to the drives that hold nothing.
        self.state = EngineState::Adopting;
        now = self.measure_adopted(now, &adopted)?;
        let deferred: Vec<usize> = (0..NJ).filter(|&j| self.master.is_deferred(j)).collect();
        match self.controller.clamped_pad_forces(&self.meas) {
            Ok(pad) if !deferred.is_empty() => {
                // Drives that hold no torque while the object is clamped: braked (their
                // holding brake carries the joint), faulted, or not answering. Start-up refuses
                // (exit 3, no restart loop) and leaves every drive as it is: the drives that
                // hold nothing were sent no NMT command at all. Enabling a braked drive with
                // target = actual was tried: a position servo at zero error has no holding
                // torque, so the joint gave way under the squeeze when the brake opened (closed
                // loop, left_j4 braked: pad forces 14.48 -> 7.40 N, box dropped 1.9 mm, slipped
                // 1.26 mm) — a falling load, not an adoption.
                let unheld: Vec<String> = deferred
                    .iter()
                    .map(|&j| self.deferred_description(j))
                    .collect();
                return Err(EngineError::ClampedWithoutTorque {
                    left: pad[0],
                    right: pad[1],
                    ft_bias: if self.biases_restored {
                        "saved at the last tare"
                    } else {
                        "none saved (zero): the sensors' offsets are in the pad forces"
                    },
                    drives: unheld.join(", "),
                });
            }
            Ok(_) => {
                self.set_start_targets();
                match self.controller.adopt_clamp(&self.meas) {
                    Ok(c) => {
                        tracing::info!(
                            squeeze_n = c.squeeze,
                            left_pad_n = c.pad_force[0],
                            right_pad_n = c.pad_force[1],
                            object = ?c.object_pose.translation.vector.as_slice(),
                            ft_bias = ?self.ft_bias_source(),
                            "adopted a clamped object: clamp continues from the measured squeeze"
                        );
                        if !self.biases_restored {
                            self.hold_adopted_squeeze(c.squeeze);
                        }
                        self.adopted_clamp = Some(c);
                        self.q_hold = self.controller_start_targets();
                        self.targets_valid = true;
                        self.state = EngineState::Clamped;
                        return Ok(());
                    }
                    Err(e) => {
                        tracing::info!(reason = %e, "no clamped object: normal start-up");
                    }
                }
            }
            Err(e) => {
                tracing::info!(reason = %e, "no clamped object: normal start-up");
            }
        }
        // No object clamped: the drives that hold nothing get their plain bring-up now.
        if !deferred.is_empty() {
            self.master.release_deferred(now)?;
            now = self.wait_bring_up(now, Master::all_operational)?;
        }
        // Cyclic exchange from here on: enable the drives in lockstep with SYNC.
        self.master.enable_all();
        let enable_timeout = self.params.enable_timeout.div_f64(self.pace);
        let until = now + enable_timeout;
        loop {
            now = self.run_exchange(now)?;
            self.drain_startup_events()?;
            if self.master.all_enabled() {
                break;
            }
            if now >= until {
                let pending: Vec<String> = (0..NJ)
                    .filter(|&j| !self.master.drive(j).is_some_and(|d| d.is_enabled()))
                    .map(|j| self.joint_description(j))
                    .collect();
                return Err(EngineError::StartupTimeout {
                    what: "CiA 402 enable",
                    timeout: enable_timeout,
                    pending: pending.join(", "),
                });
            }
        }
        // Tare both sensors with the arms at rest.
        for s in &mut self.sensors {
            s.driver.start_tare(self.params.tare_samples)?;
        }
        let period = self.params.cycle.div_f64(self.pace);
        // A sensor slower than the loop delivers its tare samples every few cycles.
        let per_sample = self
            .sensors
            .iter()
            .map(|s| s.driver.protocol().sample_period_cycles())
            .max()
            .unwrap_or(1)
            .max(1);
        let until = now + period * (self.params.tare_samples * 4 * per_sample + 100);
        while self
            .sensors
            .iter()
            .any(|s| !matches!(s.driver.tare_state(), ft_sensor::TareState::Done { .. }))
        {
            now = self.run_exchange(now)?;
            self.drain_startup_events()?;
            if now >= until {
                return Err(EngineError::StartupTimeout {
                    what: "F/T tare",
                    timeout: until.saturating_duration_since(Instant::ZERO),
                    pending: format!(
                        "{:?}",
                        self.sensors
                            .iter()
                            .map(|s| s.driver.tare_state())
                            .collect::<Vec<_>>()
                    ),
                });
            }
        }
        // Defect 14 of issue 21: the hold starts from the targets the drives hold (the position
        // at the enable), not from the measured positions, which sag under gravity.
        self.set_start_targets();
        self.q_hold = self.controller_start_targets();
        self.targets_valid = true;
        self.state = EngineState::Hold;
        Ok(())
    }

    /// Asks every sensor whose profile has an identity query who it is
    /// ([`ft_sensor::SensorProtocol::identity_query`]), waits for the answers up to each sensor's
    /// `identity_timeout_ms` (robot time, divided by the pace) and compares them with the
    /// configured `expected_*` values. An answer missing after the timeout, or one that differs,
    /// refuses the start-up ([`EngineError::SensorIdentity`], naming the sensor, its bus, the
    /// field, what was expected and what came). A profile without a query has its configured
    /// identity logged as a statement.
    fn identify_sensors(&mut self, mut now: Instant) -> Result<Instant, EngineError> {
        use ft_sensor::{IdentityField, IdentityQuery};
        let mut asked = [false; 2];
        let mut until = now;
        for (i, s) in self.sensors.iter().enumerate() {
            match s.driver.protocol().identity_query() {
                IdentityQuery::Frames(frames) => {
                    for f in &frames {
                        self.master.buses_mut()[s.bus].bus_mut().send(f)?;
                    }
                    asked[i] = true;
                    until = until.max(now + s.identity.timeout.div_f64(self.pace));
                }
                IdentityQuery::None(why) => {
                    if s.identity.expected.iter().any(Option::is_some) {
                        tracing::info!(
                            sensor = %s.name,
                            model = ?s.identity.expected[0],
                            serial = ?s.identity.expected[1],
                            firmware = ?s.identity.expected[2],
                            reason = why,
                            "F/T sensor identity stated by the configuration, not read"
                        );
                    }
                }
            }
        }
        if !asked.iter().any(|&a| a) {
            return Ok(now);
        }
        loop {
            for (bus, b) in self.master.buses_mut().iter_mut().enumerate() {
                let sensors = &mut self.sensors;
                b.receive(now, &mut |f: &Frame| {
                    for s in sensors.iter_mut() {
                        if s.bus == bus && s.driver.accept_frame(f) {
                            return;
                        }
                    }
                })?;
            }
            let answered = self
                .sensors
                .iter()
                .zip(asked)
                .all(|(s, a)| !a || s.driver.protocol().identity().complete());
            if answered || now >= until {
                break;
            }
            now = self.pump.wait_until(now + Duration::from_millis(1));
        }
        for (i, s) in self.sensors.iter().enumerate() {
            if !asked[i] {
                continue;
            }
            let got = s.driver.protocol().identity();
            let bus = self.master.buses()[s.bus].name().to_owned();
            for (k, field) in IdentityField::ALL.into_iter().enumerate() {
                let found = got.get(field).map(|t| t.as_str().to_owned());
                let expected = s.identity.expected[k].clone();
                let refused = match (&expected, &found) {
                    (_, None) => true,
                    (Some(e), Some(f)) => e != f,
                    (None, Some(_)) => false,
                };
                if refused {
                    return Err(EngineError::SensorIdentity {
                        sensor: s.name.clone(),
                        bus,
                        field: field.name(),
                        expected: expected
                            .map_or_else(|| "an answer".to_owned(), |e| format!("{e:?}")),
                        found: found.map_or_else(
                            || format!("no answer within {:?}", s.identity.timeout),
                            |f| format!("{f:?}"),
                        ),
                    });
                }
            }
            tracing::info!(
                sensor = %s.name,
                bus = %bus,
                model = got.model.as_ref().map_or("", |t| t.as_str()),
                serial = got.serial.as_ref().map_or("", |t| t.as_str()),
                firmware = got.firmware.as_ref().map_or("", |t| t.as_str()),
                "F/T sensor identified"
            );
        }
        Ok(now)
    }

    /// Sends the start-up frames of the sensors that are no CANopen nodes (their profile's
    /// [`BringUp::Plain`]: e.g. stop, set rate, start streaming). They were not waited for; the
    /// exchange that follows waits for their first valid sample.
    fn start_plain_sensors(&mut self) -> Result<(), EngineError> {
        for s in &self.sensors {
            for f in &s.bring_up {
                self.master.buses_mut()[s.bus].bus_mut().send(f)?;
            }
            if !s.bring_up.is_empty() {
                tracing::info!(
                    sensor = %s.driver.sensor().side,
                    profile = %s.driver.protocol().kind(),
                    frames = s.bring_up.len(),
                    "F/T sensor started (plain CAN: no NMT, no SDO)"
                );
            }
        }
        Ok(())
    }

    /// The polled sensors' request frames of this cycle, sent before SYNC so the reply belongs
    /// to this cycle's sample (allocation-free). A failed send is a transport error of the bus.
    fn send_sensor_requests(&mut self) {
        for s in &self.sensors {
            if let Some(f) = s.driver.protocol().cyclic_request()
                && let Err(e) = self.master.buses_mut()[s.bus].bus_mut().send(&f)
            {
                self.faults.protocol_error(s.bus, &e);
            }
        }
    }

    /// Runs the NMT bring-up (receiving only, no SYNC) until `done(master)`, within the
    /// bring-up timeout.
    fn wait_bring_up(
        &mut self,
        mut now: Instant,
        done: fn(&Master<B>) -> bool,
    ) -> Result<Instant, EngineError> {
        let bringup_timeout = self.params.bringup_timeout.div_f64(self.pace);
        let until = now + bringup_timeout;
        // Nodes that failed (after their retries), named: the start-up goes on until no node is
        // still on its way, so that the error names every missing node, not the first.
        let mut failed: Vec<String> = Vec::new();
        while !done(&self.master) {
            if !failed.is_empty() && !self.bring_up_in_progress() {
                let pending = self.waiting_nodes();
                return Err(EngineError::Startup(format!(
                    "bring-up failed on {} node(s): {}{}",
                    failed.len(),
                    failed.join("; "),
                    if pending.is_empty() {
                        String::new()
                    } else {
                        format!("; waiting: {pending}")
                    }
                )));
            }
            if now >= until {
                let mut pending = self.pending_nodes();
                if !failed.is_empty() {
                    pending = format!("{}; failed: {}", pending, failed.join("; "));
                }
                return Err(EngineError::StartupTimeout {
                    what: "NMT bring-up and SDO set-up",
                    timeout: bringup_timeout,
                    pending,
                });
            }
            now = self.pump.wait_until(now + Duration::from_millis(1));
            self.master.receive(now, &mut |_, _| {})?;
            self.drain_bring_up_events(&mut failed)?;
        }
        Ok(now)
    }

    /// "left_j3 (node 3 on can1)": a node by its configured name, node id and bus.
    fn node_label(&self, bus: usize, node: can_protocol::NodeId) -> String {
        let b = &self.master.buses()[bus];
        let name = b
            .node_names()
            .find(|(_, n)| *n == node)
            .map_or("unknown node", |(name, _)| name);
        format!("{name} (node {node} on {})", b.name())
    }

    /// Whether a node is still on its way to Operational (probing, booting, being set up or
    /// started); a Configured node waits for the others and a Failed one has given up.
    fn bring_up_in_progress(&self) -> bool {
        use can_protocol::master::NodePhase as P;
        self.master.buses().iter().any(|b| {
            b.node_names().any(|(_, node)| {
                matches!(
                    b.phase(node),
                    Some(P::Probing | P::WaitingBootUp | P::Configuring | P::Starting)
                )
            })
        })
    }

    /// The bring-up's events: a node's error (a boot-up, SDO or heartbeat timeout after its
    /// retries, an SDO abort) is recorded in `failed` with the node's name and bus, and the
    /// bring-up of the others goes on; a retry is logged; any other error ends the start-up as in
    /// [`Engine::drain_startup_events`].
    fn drain_bring_up_events(&mut self, failed: &mut Vec<String>) -> Result<(), EngineError> {
        while let Some((bus, ev)) = self.master.next_event() {
            if let MasterEvent::Error(e) = &ev
                && let Some(node) = e.node()
            {
                let label = self.node_label(bus, node);
                tracing::error!(node = %label, error = %e, "bring-up of a node failed");
                failed.push(format!("{label}: {e}"));
            } else {
                self.startup_event(bus, ev)?;
            }
        }
        Ok(())
    }

    /// "left_j4 (switch on disabled)" for a drive whose reset is deferred: its state as the
    /// start-up probe read it, or that it did not answer.
    fn deferred_description(&self, j: usize) -> String {
        let name = &self.model.joint_names()[j];
        match self.master.drive_probe(j) {
            Some(p) => format!("{name} ({})", p.state().name()),
            None => format!("{name} (no answer to the start-up probe: state unknown)"),
        }
    }

    /// "left_j3 (operation enabled)" for messages.
    fn joint_description(&self, j: usize) -> String {
        format!(
            "{} ({})",
            self.model.joint_names()[j],
            self.master
                .drive(j)
                .map_or("no drive", |d| d.state().name())
        )
    }

    /// The joint targets (rad) the drives hold: the master's target of each drive.
    fn held_targets_rad(&self) -> SVector<f64, NJ> {
        SVector::from_fn(|j, _| {
            self.master.drive(j).map_or(self.meas.q[j], |d| {
                d.units().counts_to_rad(d.target_counts())
            })
        })
    }

    fn set_start_targets(&mut self) {
        let q = self.held_targets_rad();
        self.controller.set_start_targets(&q);
        self.start_targets = q;
    }

    fn controller_start_targets(&self) -> SVector<f64, NJ> {
        self.start_targets
    }

    /// Step 3 of [`start_up`](Self::start_up): SYNC exchange until every adopted drive is in
    /// Operation enabled at its own target and both sensors delivered a complete sample (then a
    /// few more cycles, so the F/T filter settles on the held wrench). `adopted` may be empty (the
    /// pad forces alone). The other drives are sent no RPDO (their reset is deferred: no phase
    /// Operational at the master).
    fn measure_adopted(
        &mut self,
        mut now: Instant,
        adopted: &[usize],
    ) -> Result<Instant, EngineError> {
        const SETTLE_CYCLES: u32 = 20;
        let timeout = self.params.enable_timeout.div_f64(self.pace);
        let until = now + timeout;
        let mut ready_cycles = 0;
        loop {
            now = self.run_exchange(now)?;
            self.drain_startup_events()?;
            let enabled = adopted
                .iter()
                .all(|&j| self.master.drive(j).is_some_and(|d| d.is_enabled()));
            let sensed = self.meas.wrench_valid.iter().all(|&v| v);
            if enabled && sensed {
                ready_cycles += 1;
                if ready_cycles >= SETTLE_CYCLES {
                    return Ok(now);
                }
            }
            if now >= until {
                let pending: Vec<String> = adopted
                    .iter()
                    .filter(|&&j| !self.master.drive(j).is_some_and(|d| d.is_enabled()))
                    .map(|&j| self.joint_description(j))
                    .collect();
                return Err(EngineError::StartupTimeout {
                    what: "reading the pad forces (and enabling the adopted drives)",
                    timeout,
                    pending: if pending.is_empty() {
                        format!("F/T wrench valid: {:?}", self.meas.wrench_valid)
                    } else {
                        pending.join(", ")
                    },
                });
            }
        }
    }

    /// The clamp taken over at start-up, if any.
    pub fn adopted_clamp(&self) -> Option<&control::AdoptedClamp> {
        self.adopted_clamp.as_ref()
    }

    /// The F/T biases in use (left, right; sensor frame `[m; f]`, SI), e.g. to keep for the next
    /// start-up ([`Engine::restore_ft_biases`]).
    pub fn ft_biases(&self) -> [nalgebra::Vector6<f64>; 2] {
        [
            *self.sensors[0].driver.bias(),
            *self.sensors[1].driver.bias(),
        ]
    }

    /// Biases of a previous run (from [`Engine::ft_biases`]), used when start-up adopts a clamped
    /// object and cannot tare (a tare would subtract the squeeze). A normal start-up tares
    /// anyway. A non-finite bias is refused (key `bias`).
    pub fn restore_ft_biases(
        &mut self,
        b: &[nalgebra::Vector6<f64>; 2],
    ) -> Result<(), EngineError> {
        for (s, b) in self.sensors.iter_mut().zip(b) {
            s.driver.set_bias(*b)?;
        }
        self.biases_restored = true;
        Ok(())
    }

    fn ft_bias_source(&self) -> &'static str {
        if self.biases_restored {
            "restored from the previous run"
        } else {
            "none (zero): the sensor offsets are in the adopted squeeze"
        }
    }

    /// Each F/T sensor's calibration as its set-up sequence read it back (0x2000, 0x2001,
    /// 0x2002, checked against the product code and the PDO mapping): the device's own
    /// calibration wins over the configured one (the factory default), because it belongs to that
    /// sensor's strain gauges; a difference is logged with both values and kept for
    /// [`Engine::calibration_differences`]. Start-up only, before the tare.
    fn apply_device_calibrations(&mut self) -> Result<(), EngineError> {
        for (i, s) in self.sensors.iter_mut().enumerate() {
            if s.driver.protocol().calibration_source() != CalibrationSource::Device {
                continue;
            }
            let id = s.driver.sensor();
            let node = NodeId::new(id.node.raw())?;
            let bus = &self.master.buses()[s.bus];
            let reads = bus.setup_reads(node).ok_or_else(|| {
                EngineError::Startup(format!(
                    "F/T sensor {} (node {} on {}): no set-up reads",
                    id.side,
                    node,
                    bus.name()
                ))
            })?;
            let device = ft_sensor::setup::calibration_from_reads(id, reads)?;
            let configured = s.driver.calibration().clone();
            if device != configured {
                tracing::warn!(
                    sensor = %id.side,
                    node = node.raw(),
                    bus = bus.name(),
                    configured_counts_per_n = configured.counts_per_newton(),
                    configured_counts_per_nm = configured.counts_per_newton_metre(),
                    configured_matrix = ?configured.matrix().as_slice(),
                    device_counts_per_n = device.counts_per_newton(),
                    device_counts_per_nm = device.counts_per_newton_metre(),
                    device_matrix = ?device.matrix().as_slice(),
                    "F/T calibration read from the sensor differs from the configured one; using the sensor's"
                );
                self.calibration_diff[i] = Some(CalibrationDifference {
                    side: id.side,
                    configured,
                    device: device.clone(),
                });
            }
            s.driver.set_calibration(device);
        }
        Ok(())
    }

    /// The calibration in use for F/T sensor `i` (0 left, 1 right; others give the right one).
    pub fn ft_calibration(&self, i: usize) -> &Calibration {
        self.sensors[i.min(1)].driver.calibration()
    }

    /// The sensors whose read-back calibration differed from the configured one at start-up
    /// (left, right; `None` = they agreed). The sensor's own calibration is in use either way.
    pub fn calibration_differences(&self) -> &[Option<CalibrationDifference>; 2] {
        &self.calibration_diff
    }

    /// One start-up exchange: SYNC, gather, F/T processing, targets held at the actual positions.
    fn run_exchange(&mut self, now: Instant) -> Result<Instant, EngineError> {
        let period = self.params.cycle.div_f64(self.pace);
        let reserve = self.params.step_reserve.div_f64(self.pace);
        self.send_sensor_requests();
        self.master.sync(now)?;
        let t = self.gather(now, now + period.saturating_sub(reserve));
        // Enabled drives hold where they are: the 402 master set target = actual on enable.
        self.read_measurements();
        self.master.transmit(t)?;
        Ok(self.pump.wait_until(now + period))
    }

    fn pending_nodes(&self) -> String {
        self.nodes_not_in(&[can_protocol::master::NodePhase::Operational])
    }

    /// The nodes neither Operational nor Failed (set up and waiting for the others), named.
    fn waiting_nodes(&self) -> String {
        use can_protocol::master::NodePhase as P;
        self.nodes_not_in(&[P::Operational, P::Failed])
    }

    /// "left_j3 (node 3 on can1: WaitingBootUp), …": every node whose bring-up phase is not one
    /// of `settled`.
    fn nodes_not_in(&self, settled: &[can_protocol::master::NodePhase]) -> String {
        let mut out = Vec::new();
        for b in self.master.buses() {
            for (name, node) in b.node_names() {
                if let Some(phase) = b.phase(node)
                    && !settled.contains(&phase)
                {
                    out.push(format!("{name} (node {node} on {}: {phase:?})", b.name()));
                }
            }
        }
        out.join(", ")
    }

    fn drain_startup_events(&mut self) -> Result<(), EngineError> {
        while let Some((bus, ev)) = self.master.next_event() {
            self.startup_event(bus, ev)?;
        }
        Ok(())
    }

    /// One start-up event: errors, drive faults and EMCYs end the start-up, named (a node's
    /// error by the node's name, id and bus); a retry is logged.
    fn startup_event(&mut self, bus: usize, ev: MasterEvent) -> Result<(), EngineError> {
        let bus_name = self.master.buses()[bus].name().to_string();
        match ev {
            MasterEvent::Error(e) => Err(EngineError::Startup(match e.node() {
                Some(node) => format!("{}: {e}", self.node_label(bus, node)),
                None => format!("bus {bus_name}: {e}"),
            })),
            MasterEvent::Drive {
                event: DriveEvent::Faulted { statusword },
                drive,
            } => Err(EngineError::Startup(format!(
                "bus {bus_name}: drive {drive} went to Fault (statusword {statusword:#06x})"
            ))),
            MasterEvent::Emcy(e) => {
                Err(EngineError::Startup(format!("bus {bus_name}: EMCY {e:?}")))
            }
            MasterEvent::Retry {
                node,
                what,
                attempt,
                of,
            } => {
                tracing::warn!(
                    node = %self.node_label(bus, node),
                    timed_out = what,
                    attempt,
                    of,
                    "node bring-up timed out: reset communication and set-up again"
                );
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Drains the buses until every drive and sensor delivered this cycle's PDOs or `until`.
    fn gather(&mut self, start: Instant, until: Instant) -> Instant {
        let mut now = start;
        self.pump.receive_phase();
        loop {
            // Bus by bus, so an error on one bus (an interface that went down) does not keep the
            // frames of the others unread.
            for (bus, b) in self.master.buses_mut().iter_mut().enumerate() {
                let sensors = &mut self.sensors;
                let unknown = &mut self.unknown_frames;
                let res = b.receive(now, &mut |f: &Frame| {
                    for s in sensors.iter_mut() {
                        if s.bus == bus && s.driver.accept_frame(f) {
                            return;
                        }
                    }
                    *unknown = unknown.saturating_add(1);
                });
                if let Err(e) = res {
                    self.faults.protocol_error(bus, &e);
                }
            }
            if self.all_fresh() || now >= until {
                return now;
            }
            now = self.pump.wait_frames(now, self.params.poll, until);
        }
    }

    fn all_fresh(&self) -> bool {
        (0..NJ).all(|j| self.master.feedback(j).is_some_and(|(_, fresh)| fresh))
            && self.sensors.iter().all(|s| s.driver.cycle_complete())
    }

    /// Joint positions and torques from the drives, F/T readings compensated at the current pose.
    fn read_measurements(&mut self) {
        for j in 0..NJ {
            if let Some(q) = self.master.position_rad(j) {
                self.meas.q[j] = q;
            }
            if let Some(t) = self.master.torque_nm(j) {
                self.meas.tau[j] = t;
            }
        }
        self.model.update_kinematics(&mut self.data, &self.meas.q);
        for (i, s) in self.sensors.iter_mut().enumerate() {
            let r = self
                .model
                .frame_pose(&self.data, s.frame)
                .rotation
                .to_rotation_matrix();
            let reading = s.driver.finish_cycle(&r);
            self.meas.wrench[i] = reading.wrench;
            // Fresh, or a held sample of a slower sensor within its age limit.
            self.meas.wrench_valid[i] = reading.usable;
            // Its age: the controller uses held samples at their real time (eq. 10, 12).
            self.meas.wrench_age[i] = reading.age;
            s.stale = reading.cycles_since_sample;
        }
    }

    /// One control cycle (real-time, allocation-free): SYNC, gather the PDOs until the deadline
    /// minus the step reserve, fault checks, controller step (unless faulted), targets out.
    pub fn run_cycle(&mut self, now: Instant, deadline: Instant) -> &CycleOutcome {
        self.outcome = CycleOutcome::default();
        if self.io_at_first_cycle.is_none() {
            self.io_at_first_cycle = self.bus_io_now().map(|io| (self.cycle, io));
        }
        self.cycle += 1;
        self.send_sensor_requests();
        // SYNC bus by bus: a bus that fails (bus-off, interface down) is reported by name and the
        // others keep their cycle.
        for (bus, b) in self.master.buses_mut().iter_mut().enumerate() {
            match b.sync(now) {
                Ok(_) => self.faults.bus_ok(bus, &mut self.outcome.events),
                Err(e) => self.faults.protocol_error(bus, &e),
            }
        }
        let gather_until = if deadline > now + self.params.step_reserve {
            Instant::from_micros(deadline.as_micros() - self.params.step_reserve.as_micros() as u64)
        } else {
            now
        };
        let t = self.gather(now, gather_until);
        let step_start = std::time::Instant::now();
        // Which PDOs are missing this cycle.
        for j in 0..NJ {
            let fresh = self.master.feedback(j).is_some_and(|(_, f)| f);
            if !fresh {
                self.outcome.pdo_missing.insert(self.joint_slot[j]);
            }
            self.faults
                .pdo(self.joint_slot[j], fresh, &mut self.outcome.events);
        }
        self.read_measurements();
        for s in &self.sensors {
            // Missing only once a sample is overdue (a 200 Hz sensor in a 1 kHz loop is not
            // missing between its samples).
            if s.stale >= s.driver.protocol().sample_period_cycles() {
                self.outcome.pdo_missing.insert(s.slot);
            }
            self.faults.ft(
                s.slot,
                s.stale,
                s.stale_limit,
                s.driver.reading(),
                &mut self.outcome.events,
            );
        }
        self.drain_events();
        self.faults.flush_protocol_errors(&mut self.outcome.events);
        // Under `--pace` the loop runs `pace` × slower than configured while the robot (the
        // lockstep emulator) advances one configured period per SYNC round: the controller's dt
        // is that period, whatever the wall clock did. Scaling the measured period back instead
        // gave 2 × the period after every overrun's skipped cycle (the loop skips, the lockstep
        // robot does not): on a loaded TCG guest (~12 of 20 cycles/s) the controller integrated
        // up to twice the time the physics advanced. At pace 1 the measured period is the dt.
        self.meas.dt = match self.last_cycle {
            Some(_) if self.pace < 1.0 => self.params.cycle.as_secs_f64(),
            Some(prev) => now.saturating_duration_since(prev).as_secs_f64(),
            None => self.params.cycle.as_secs_f64(),
        };
        self.last_cycle = Some(now);

        // Latch the first fault.
        let mut new_fault = None;
        for e in self.outcome.events.iter() {
            if e.severity() == crate::rt::Severity::Fault && new_fault.is_none() {
                new_fault = Some(*e);
            }
        }
        if let Some(f) = new_fault {
            self.enter_fault(f);
        }

        match self.state {
            EngineState::Fault
            | EngineState::Stopped
            | EngineState::Starting
            | EngineState::Adopting => {
                // Hold: keep sending the last targets (or, before any, the actual positions).
                if !self.targets_valid {
                    self.q_hold = self.meas.q;
                    self.targets_valid = true;
                }
            }
            _ => {
                let out = self.controller.step(&self.meas);
                let (ready, q_target, flags, fault_joint) =
                    (out.ready, out.q_target, out.flags, out.fault_joint);
                let out_level1_status = out.diag.qp_level1.status as u8;
                let slip = out.diag.slip;
                let phase = out.phase;
                if ready {
                    self.q_hold = q_target;
                    self.targets_valid = true;
                }
                let solver = self.faults.solver(flags, &mut self.outcome.events);
                let f_max = self.controller.config().contact.f_max;
                self.faults.squeeze(flags, f_max, &mut self.outcome.events);
                let limits =
                    self.faults
                        .limits(&self.meas.q, &self.model, &mut self.outcome.events);
                let _ = (limits, fault_joint);
                if flags.contains(Flags::CONTACT_LOST) {
                    self.outcome.events.push(Event::ContactLost { arm: 0 });
                }
                if flags.contains(Flags::SLIP) {
                    self.outcome.events.push(Event::Slip {
                        arm: slip.arm,
                        distance: slip.distance,
                        speed: slip.speed,
                        squeeze: slip.event_squeeze,
                    });
                }
                let lost = flags
                    .contains(Flags::SLIP_LOST)
                    .then_some(Event::ObjectLost {
                        distance: slip.distance,
                    });
                // An invalid grasp is tolerated by the controller for `safety.fault_cycles` (a
                // transient is only flagged in the telemetry); when it gives up, the FAULT_HOLD
                // branch below latches `GraspInvalid`.
                if let Some(f) = solver {
                    self.enter_fault(f);
                } else if flags.contains(Flags::CONTACT_LOST) {
                    self.enter_fault(Event::ContactLost { arm: 0 });
                } else if let Some(e) = lost {
                    self.outcome.events.push(e);
                    self.enter_fault(e);
                } else if flags.contains(Flags::FAULT_HOLD) {
                    // The controller gave up on its own (after `safety.fault_cycles`, before the
                    // engine's solver count): latch and name it, never a silent hold.
                    let e = if flags.intersects(Flags::QP_LEVEL1 | Flags::NULLSPACE_FAILED) {
                        Event::SolverFailed {
                            stage: crate::rt::SolverStage::HqpLevel1,
                            status: out_level1_status,
                        }
                    } else if flags.contains(Flags::GRASP_INVALID) {
                        Event::GraspInvalid
                    } else {
                        Event::ControllerHold { flags: flags.0 }
                    };
                    self.outcome.events.push(e);
                    self.enter_fault(e);
                }
                if self.state != EngineState::Fault {
                    self.set_state(phase_state(phase));
                }
            }
        }
        for j in 0..NJ {
            if self.targets_valid && self.master.drive(j).is_some_and(|d| d.is_enabled()) {
                let _ = self.master.set_target_rad(j, self.q_hold[j]);
            }
        }
        for (bus, b) in self.master.buses_mut().iter_mut().enumerate() {
            if let Err(e) = b.transmit(t) {
                self.faults.protocol_error(bus, &e);
            }
        }
        // Reported (and latched) with the next cycle's checks.
        self.outcome.step_time = step_start.elapsed();
        self.outcome.targets_sent_at = Some(std::time::Instant::now());
        if let Some((mut producer, mut row)) = self.telemetry.take() {
            let t = now.as_micros() as f64 * 1e-6;
            let step_us = self.outcome.step_time.as_secs_f64() * 1e6;
            self.telemetry_row(&mut row, t, step_us);
            // Only a row of the wrong width errors, which `set_telemetry` rules out.
            let _ = producer.push_row(&row);
            // This cycle's events mark the recording (`state clamped`, `fault heartbeat_lost`, …):
            // labels built on the stack, events `Copy`, a full event queue drops and counts.
            for e in self.outcome.events.iter() {
                let mut buf = [0u8; crate::telemetry::EVENT_LABEL_CAPACITY];
                if let Ok(label) = crate::telemetry::EventLabel::new(telemetry_label(e, &mut buf))
                    && let Ok(ev) = crate::telemetry::Event::checked(t, None, label)
                {
                    let _ = producer.push_event(ev);
                }
            }
            self.telemetry = Some((producer, row));
        }
        &self.outcome
    }

    fn set_state(&mut self, to: EngineState) {
        if self.state != to {
            self.outcome.events.push(Event::StateChanged {
                from: self.state,
                to,
            });
            self.state = to;
        }
    }

    fn enter_fault(&mut self, f: Event) {
        self.fault_count = self.fault_count.saturating_add(1);
        if self.fault.is_none() {
            self.fault = Some(f);
        }
        if self.state != EngineState::Fault && self.state != EngineState::Stopped {
            // The controller holds its current target; the engine stops stepping it.
            let _ = self.controller.command(control::Command::Hold);
            self.set_state(EngineState::Fault);
        }
    }

    /// Master events (heartbeats, EMCY, bus conditions, drive faults) into engine events.
    fn drain_events(&mut self) {
        while let Some((bus, ev)) = self.master.next_event() {
            let bus_index = BusIndex(bus as u8);
            let node_slot = |node: NodeId, this: &Self| -> Option<NodeSlot> {
                (0..NJ)
                    .find(|&j| {
                        this.joint_bus[j] == bus
                            && this.master.drive(j).is_some()
                            && this.drive_node(j) == Some(node)
                    })
                    .map(|j| this.joint_slot[j])
                    .or_else(|| {
                        this.sensors
                            .iter()
                            .find(|s| s.bus == bus && s.driver.sensor().node.raw() == node.raw())
                            .map(|s| s.slot)
                    })
            };
            if matches!(ev, MasterEvent::Bus { .. }) {
                self.bus_events = self.bus_events.saturating_add(1);
            }
            let e = match ev {
                MasterEvent::Node(NodeEvent::HeartbeatLost { node, .. }) => {
                    node_slot(node, self).map(|n| Event::HeartbeatLost { node: n })
                }
                MasterEvent::Node(NodeEvent::HeartbeatResumed { node, .. }) => {
                    node_slot(node, self).map(|n| Event::HeartbeatRestored { node: n })
                }
                MasterEvent::Node(NodeEvent::BootUp { node }) => {
                    node_slot(node, self).map(|n| Event::NodeRebooted { node: n })
                }
                MasterEvent::Emcy(em) => node_slot(em.node, self).map(|n| Event::Emergency {
                    node: n,
                    error_code: em.error_code,
                    error_register: em.error_register,
                }),
                MasterEvent::Bus {
                    event: BusEvent::BusOff,
                } => Some(Event::BusOff { bus: bus_index }),
                MasterEvent::Bus {
                    event: BusEvent::ErrorPassive { .. },
                } => Some(Event::BusErrorPassive { bus: bus_index }),
                MasterEvent::Bus {
                    event: BusEvent::ErrorActive | BusEvent::Restarted,
                } => Some(Event::BusRecovered { bus: bus_index }),
                MasterEvent::Bus {
                    event: BusEvent::TxQueueFull,
                } => Some(Event::TxQueueFull { bus: bus_index }),
                MasterEvent::Drive {
                    drive,
                    event: DriveEvent::Faulted { statusword },
                } => {
                    let j = (0..NJ)
                        .find(|&j| self.joint_bus[j] == bus && self.local_index(j) == Some(drive));
                    j.and_then(JointIndex::new)
                        .map(|joint| Event::DriveFault { joint, statusword })
                }
                // A master error while running (start-up returns them as its own errors): named
                // with the node it is about — a drive by its joint name, other nodes by id — and
                // a fault (hold). Dropped before (issue 18).
                MasterEvent::Error(err) => {
                    let kind = err.kind();
                    let slot = err
                        .joint()
                        .and_then(|name| self.model.joint_names().iter().position(|n| n == name))
                        .map(|j| self.joint_slot[j])
                        .or_else(|| err.node().and_then(|node| node_slot(node, self)));
                    Some(match slot {
                        Some(node) => Event::NodeError {
                            node,
                            kind,
                            stuck: match &err {
                                can_protocol::Error::DriveTimeout { state, .. } => Some(*state),
                                _ => None,
                            },
                        },
                        None => Event::MasterError {
                            bus: bus_index,
                            kind,
                        },
                    })
                }
                _ => None,
            };
            if let Some(e) = e {
                self.faults.note(&e);
                if let Event::DriveFault { joint, .. } = e {
                    self.faults.drive_fault(self.joint_slot[joint.index()]);
                }
                self.outcome.events.push(e);
            }
        }
    }

    fn drive_node(&self, j: usize) -> Option<NodeId> {
        let bus = self.joint_bus[j];
        let local = self.local_index(j)?;
        self.master.buses()[bus].drive_node(local)
    }

    fn local_index(&self, j: usize) -> Option<usize> {
        let bus = self.joint_bus[j];
        Some((0..j).filter(|&k| self.joint_bus[k] == bus).count())
    }

    /// Applies an operator command (between cycles).
    pub fn apply_command(&mut self, cmd: &Command) -> Result<(), CommandError> {
        let name = cmd.name();
        match (self.state, cmd) {
            (EngineState::Starting | EngineState::Adopting, _) => Err(CommandError::NotAllowed {
                command: name,
                state: self.state,
            }),
            (EngineState::Stopped, _) => Err(CommandError::NotAllowed {
                command: name,
                state: self.state,
            }),
            (_, Command::ReloadGains(g)) => self.reload_gains(g),
            // Recording is allowed in every running state, a fault included (that is when it
            // matters); the rows go to the producer, which knows whether a file is open.
            (_, Command::RecordStart) => {
                self.recording = true;
                Ok(())
            }
            (_, Command::RecordStop) => {
                self.recording = false;
                Ok(())
            }
            (EngineState::Fault, Command::ResetFault) => {
                if let Some(cause) = self.faults.active_cause(self.node_count) {
                    return Err(CommandError::FaultPersists { cause });
                }
                // Re-enable drives that faulted (target = actual on enable: no jump).
                for j in 0..NJ {
                    if !self.master.drive(j).is_some_and(|d| d.is_enabled()) {
                        let bus = self.joint_bus[j];
                        if let Some(local) = self.local_index(j)
                            && let Some(d) = self.master.buses_mut()[bus].drive_mut(local)
                        {
                            d.enable();
                        }
                    }
                }
                self.fault = None;
                self.faults.reset();
                self.outcome.events.push(Event::FaultCleared);
                let _ = self.controller.command(control::Command::Hold);
                self.state = EngineState::Hold;
                Ok(())
            }
            (EngineState::Fault, Command::Hold) => Ok(()),
            (EngineState::Fault, _) => Err(CommandError::Faulted { command: name }),
            (_, Command::ResetFault) => Ok(()),
            (_, c) => {
                let ctl = match c {
                    Command::Clamp => control::Command::Clamp,
                    Command::Release => control::Command::Release,
                    Command::Hold => control::Command::Hold,
                    Command::TareObject => control::Command::TareObject,
                    Command::ExpectLoad(m) => control::Command::ExpectLoad(*m),
                    Command::SetSqueeze(m) => control::Command::SetForceMode(*m),
                    Command::MoveObject(p) => {
                        let pose = Isometry3::from_parts(
                            nalgebra::Translation3::new(
                                p.position[0],
                                p.position[1],
                                p.position[2],
                            ),
                            nalgebra::UnitQuaternion::from_euler_angles(
                                p.rpy[0], p.rpy[1], p.rpy[2],
                            ),
                        );
                        control::Command::SetObjectPose(pose)
                    }
                    Command::RecordStart | Command::RecordStop => return Ok(()),
                    Command::ReloadGains(g) => return self.reload_gains(g),
                    Command::ResetFault => return Ok(()),
                };
                self.controller.command(ctl).map_err(|e| match e {
                    control::CommandError::BadLoad { .. } => CommandError::OutOfRange {
                        what: "expected load",
                    },
                    _ => CommandError::NotAllowed {
                        command: name,
                        state: self.state,
                    },
                })?;
                if matches!(c, Command::Release) {
                    self.end_squeeze_floor();
                }
                Ok(())
            }
        }
    }

    /// A clamp adopted without the previous run's F/T bias (no `ft_bias.json`: a wiped state
    /// directory): the pad forces are read with a zero bias, i.e. with each sensor's offset in
    /// them. The squeeze itself (the difference of the two pad forces along the grasp axis) is
    /// read nearly right, but the object weight latched from the *sum* of the pad wrenches
    /// carries both offsets, and eq. (9)'s optimal squeeze follows that weight: in closed loop
    /// (0.4 kg box, emulated offsets 0.25–0.4 N a channel) it settled 17 % below the squeeze
    /// before the power cut (14.46 → 11.98 N, the pads down to 80.0 %). So the squeeze target is
    /// kept at least at the measured squeeze (`internal_force.min_target` raised to it, within
    /// `f_max`) until the release; the weight estimate, wrong by the offsets, only moves the
    /// target up. A later SIGHUP keeps the floor (see [`Engine::reload_gains`]).
    fn hold_adopted_squeeze(&mut self, squeeze: f64) {
        let c = self.controller.config();
        let floor = squeeze.min(c.contact.f_max);
        if !(floor.is_finite() && floor > self.min_target_applied) {
            return;
        }
        let mut f = c.internal_force.clone();
        let (a, r) = (c.object_admittance.clone(), c.internal_admittance.clone());
        f.min_target = floor;
        match self.controller.set_live_gains(&f, &a, &r) {
            Ok(()) => {
                self.squeeze_floor = Some(floor);
                tracing::warn!(
                    squeeze_floor_n = floor,
                    "F/T bias unknown (no saved bias from the last tare): the squeeze target is kept at least at the adopted squeeze until the release; restart the daemon with the hands empty to tare again"
                );
            }
            Err(e) => tracing::warn!(error = %e, "cannot keep the adopted squeeze as a floor"),
        }
    }

    /// Ends the floor of [`Engine::hold_adopted_squeeze`] (the operator released the object).
    fn end_squeeze_floor(&mut self) {
        if self.squeeze_floor.take().is_none() {
            return;
        }
        let c = self.controller.config();
        let mut f = c.internal_force.clone();
        let (a, r) = (c.object_admittance.clone(), c.internal_admittance.clone());
        f.min_target = self.min_target_applied;
        if let Err(e) = self.controller.set_live_gains(&f, &a, &r) {
            tracing::warn!(error = %e, "cannot restore internal_force.min_target");
        }
    }

    /// The squeeze floor in force, if any (N): a clamp adopted without a known F/T bias.
    pub fn squeeze_floor(&self) -> Option<f64> {
        self.squeeze_floor
    }

    /// SIGHUP's live gains into the running controller, between two cycles: eq. (8) K_a, D_a,
    /// eq. (10) PID gains and squeeze-target parameters, eq. (11) K_r, D_r. States are kept (no
    /// jump); allocation-free. An invalid value is refused with its key and nothing changes.
    fn reload_gains(&mut self, g: &crate::config::LiveGains) -> Result<(), CommandError> {
        let c = self.controller.config();
        let mut f = c.internal_force.clone();
        let mut a = c.object_admittance.clone();
        let mut r = c.internal_admittance.clone();
        f.kp = g.force_kp;
        f.ki = g.force_ki;
        f.kd = g.force_kd;
        f.constant_force = g.constant_force;
        f.optimal_margin = g.optimal_margin;
        // An adopted squeeze's floor stays in force until the release.
        f.min_target = self
            .squeeze_floor
            .map_or(g.min_target, |m| m.max(g.min_target));
        a.stiffness = g.object_stiffness;
        a.damping = g.object_damping;
        r.stiffness = g.internal_stiffness;
        r.damping = g.internal_damping;
        self.controller
            .set_live_gains(&f, &a, &r)
            .map_err(|e| CommandError::InvalidGain { key: live_key(&e) })?;
        self.min_target_applied = g.min_target;
        Ok(())
    }

    /// Applies a controller command directly (simulation: force mode and baseline switches).
    pub fn controller_command(
        &mut self,
        cmd: control::Command,
    ) -> Result<(), control::CommandError> {
        self.controller.command(cmd)
    }

    /// Fills an operator status snapshot.
    pub fn fill_snapshot(&self, out: &mut StatusSnapshot) {
        out.cycle = self.cycle;
        out.state = self.state;
        out.fault = self.fault;
        out.fault_count = self.fault_count;
        out.node_count = self.node_count.min(out.nodes.len()) as u8;
        self.faults
            .fill_health(&mut out.nodes[..usize::from(out.node_count)]);
        let d = &self.controller.output().diag;
        out.internal_force_n = d.squeeze_force;
        out.internal_force_target_n = d.squeeze_target;
        out.squeeze_mode = d.force_mode;
        out.mu_hat = d.slip.mu_hat;
        out.mu_used = d.slip.mu_used;
        out.slip_distance_m = d.slip.distance;
        out.expected_load_kg = d.slip.expected_load / control::slip::G;
        out.object_pose = pose_of(&d.x_a);
        out.object_pose_desired = pose_of(&d.x_a_d);
        out.recording = self.recording;
        out.frames_rejected = self
            .master
            .buses()
            .iter()
            .map(|b| b.counters().total())
            .chain(self.sensors.iter().map(|s| s.driver.malformed_tpdos()))
            .fold(self.unknown_frames, u64::saturating_add);
        out.bus_events = self.bus_events;
    }

    /// Safe stop (SIGTERM): hold the current targets and quick-stop the drives with hold. The
    /// RPDO carries the quick-stop controlword with the held target (never the actual position:
    /// that would unload the squeeze), and a SYNC follows at once so the drives apply it now
    /// (synchronous RPDOs take effect at the next SYNC) rather than keep it pending for whoever
    /// sends the next one. The drives then stay in Quick stop active holding position (0x605A
    /// option codes 5–8), which the next start-up adopts.
    pub fn stop(&mut self) {
        let _ = self.controller.command(control::Command::Hold);
        for b in self.master.buses_mut() {
            b.quick_stop_all();
        }
        let now = self.pump.now();
        let _ = self.master.transmit(now);
        for b in self.master.buses_mut() {
            let _ = b.sync_now();
        }
        self.set_state(EngineState::Stopped);
    }

    /// The system calls of the buses (receive, send) and of the pump's waits so far, if the
    /// transport counts them (SocketCAN), and since the first control cycle.
    pub fn bus_io(&self) -> Option<BusIo> {
        let now = self.bus_io_now()?;
        let cyclic = self
            .io_at_first_cycle
            .map(|(c, at)| (self.cycle.saturating_sub(c), now.since(&at)));
        Some(BusIo { total: now, cyclic })
    }

    fn bus_io_now(&self) -> Option<BusIoCounts> {
        let mut io = can_protocol::bus::IoCounters::default();
        for b in self.master.buses() {
            io = io.add(&b.bus().io_counters()?);
        }
        Some(BusIoCounts {
            io,
            waits: self.pump.wait_calls(),
        })
    }

    /// Takes the engine apart (a test's "the process died"): the buses and the pump. Nothing is
    /// sent.
    pub fn into_parts(self) -> (Vec<B>, P) {
        (self.master.into_buses(), self.pump)
    }

    /// Transport errors (TX queue full, bus-off, I/O) counted since start.
    pub fn protocol_errors(&self) -> u64 {
        self.faults.protocol_error_count()
    }

    /// Fills the controller part of a telemetry row: the blocks of
    /// [`crate::telemetry::CLAMPD_ROW`] in order, the one table
    /// [`crate::telemetry::Schema::clampd`] also builds its columns from (so header and values
    /// cannot be out of step): time `t` (s), phase code, squeeze, target, PID command, object pose
    /// and its setpoint, τ̂_ext, τ̂_l, q, q_target, upper limits, step time, the slip guard's
    /// columns, q̇, the torque from the motor current, the motor current (NaN before a drive's
    /// first feedback), per pad the compensated and the raw wrench. Returns the number of values
    /// written (the schema's width). Allocation-free.
    pub fn telemetry_row(&self, row: &mut [f64], t: f64, step_us: f64) -> usize {
        let mut i = 0;
        for block in &crate::telemetry::CLAMPD_ROW {
            for k in 0..block.width() {
                if let Some(c) = row.get_mut(i) {
                    *c = self.telemetry_value(block.quantity, k, t, step_us);
                }
                i += 1;
            }
        }
        i
    }

    /// Element `k` of a telemetry block (joint `k`, axis `k`, …). The ground truth is not the
    /// engine's to know: NaN.
    fn telemetry_value(
        &self,
        q: crate::telemetry::Quantity,
        k: usize,
        t: f64,
        step_us: f64,
    ) -> f64 {
        use crate::telemetry::Quantity as Q;
        let out = self.controller.output();
        let d = &out.diag;
        let sl = &d.slip;
        let joint = |v: &SVector<f64, NJ>| v.get(k).copied().unwrap_or(f64::NAN);
        // Wrench columns are force x y z, then torque x y z; the vectors are `[m; f]`.
        let axis = (k + 3) % 6;
        match q {
            Q::Time => t,
            Q::Phase => phase_code(out.phase),
            Q::Squeeze => d.squeeze_force,
            Q::SqueezeTarget => d.squeeze_target,
            Q::SqueezeCmd => d.w_r_target[3],
            Q::ObjectPosition => d.x_a.translation.vector.get(k).copied().unwrap_or(f64::NAN),
            Q::ObjectSetpoint => {
                // Before the clamp there is no object setpoint (the controller reports the
                // identity): record the estimate itself, so plots are not scaled by a
                // meaningless zero.
                let x_d = if d.x_a_d.translation.vector.norm() > 0.0 {
                    &d.x_a_d
                } else {
                    &d.x_a
                };
                x_d.translation.vector.get(k).copied().unwrap_or(f64::NAN)
            }
            Q::TauExt => joint(&d.tau_ext),
            Q::TauLoad => joint(&d.tau_l),
            Q::Position => joint(&self.meas.q),
            Q::PositionTarget => joint(&self.q_hold),
            Q::UpperLimit => joint(&self.model.limits().upper),
            Q::StepTime => step_us,
            Q::SlipFloor => sl.floor,
            Q::SlipLoad => sl.load,
            Q::SlipVerifiedLoad => sl.verified_load,
            Q::MuHatLeft => sl.mu_hat[0],
            Q::MuHatRight => sl.mu_hat[1],
            Q::SlipRatioLeft => sl.ratio[0],
            Q::SlipRatioRight => sl.ratio[1],
            Q::SlipDistance => sl.distance,
            Q::Velocity => joint(&d.qd),
            Q::MotorTorque => joint(&self.meas.tau),
            Q::MotorCurrent => self
                .master
                .feedback(k)
                .and_then(|(fb, _)| Some(self.master.drive(k)?.units().current_to_amps(fb.current)))
                .unwrap_or(f64::NAN),
            Q::Wrench(side) => self.meas.wrench.get(side).map_or(f64::NAN, |w| w[axis]),
            Q::RawWrench(side) => self
                .sensors
                .get(side)
                .map_or(f64::NAN, |s| s.driver.reading().raw[axis]),
            Q::FtSampleAge(side) => self
                .sensors
                .get(side)
                .map_or(f64::NAN, |s| s.driver.reading().age),
            Q::GtBoxPosition | Q::GtSlipLeft | Q::GtSlipRight | Q::GtTauExt | Q::GtSqueeze => {
                f64::NAN
            }
        }
    }

    /// Number of configured nodes.
    pub fn node_count(&self) -> usize {
        self.node_count
    }

    /// Sets `q` as the hold target of the fault state (tests).
    pub fn held_targets(&self) -> &SVector<f64, NJ> {
        &self.q_hold
    }

    /// Gravity of the model (m/s²).
    pub fn gravity(&self) -> Vector3<f64> {
        self.model.gravity()
    }
}

/// The live key a controller validation error names (`"live gains"` if it names another key).
fn live_key(e: &control::ConfigError) -> &'static str {
    const KEYS: [&str; 10] = [
        "internal_force.kp",
        "internal_force.ki",
        "internal_force.kd",
        "internal_force.constant_force",
        "internal_force.optimal_margin",
        "internal_force.min_target",
        "object_admittance.stiffness",
        "object_admittance.damping",
        "internal_admittance.stiffness",
        "internal_admittance.damping",
    ];
    let control::ConfigError::Invalid { key, .. } = e;
    KEYS.iter()
        .find(|k| key.starts_with(*k))
        .copied()
        .unwrap_or("live gains")
}

fn pose_of(iso: &Isometry3<f64>) -> crate::rt::ObjectPose {
    let (r, p, y) = iso.rotation.euler_angles();
    crate::rt::ObjectPose {
        position: [iso.translation.x, iso.translation.y, iso.translation.z],
        rpy: [r, p, y],
    }
}

/// The telemetry label of an engine event, written into `buf` (no allocation): `state <to>` for a
/// state change, `fault <name>` / `warning <name>` by its severity, else its name.
fn telemetry_label<'a>(
    e: &Event,
    buf: &'a mut [u8; crate::telemetry::EVENT_LABEL_CAPACITY],
) -> &'a str {
    let (prefix, name) = match e {
        Event::StateChanged { to, .. } => ("state ", to.name()),
        _ => match e.severity() {
            crate::rt::Severity::Fault => ("fault ", e.name()),
            crate::rt::Severity::Warning => ("warning ", e.name()),
            _ => ("", e.name()),
        },
    };
    let mut n = 0;
    for &b in prefix.as_bytes().iter().chain(name.as_bytes()) {
        if let Some(slot) = buf.get_mut(n) {
            *slot = b;
            n += 1;
        }
    }
    // ASCII prefixes and names: always UTF-8.
    std::str::from_utf8(&buf[..n]).unwrap_or("event")
}

/// Numeric phase code of the telemetry's `phase` column.
pub fn phase_code(p: Phase) -> f64 {
    match p {
        Phase::Idle => 0.0,
        Phase::Hold => 1.0,
        Phase::Approach => 2.0,
        Phase::Squeeze => 3.0,
        Phase::Clamped => 4.0,
        Phase::Release => 5.0,
    }
}

fn phase_state(p: Phase) -> EngineState {
    match p {
        Phase::Idle | Phase::Hold => EngineState::Hold,
        Phase::Approach => EngineState::Approach,
        Phase::Squeeze => EngineState::Squeeze,
        Phase::Clamped => EngineState::Clamped,
        Phase::Release => EngineState::Release,
    }
}

impl<B: CanBus + Send, P: Pump + Send> crate::rt::Cyclic for Engine<B, P> {
    fn cycle(&mut self, now: std::time::Instant, deadline: std::time::Instant) -> CycleOutcome {
        let (n, d) = (
            Engine::to_proto(self, now),
            Engine::to_proto(self, deadline),
        );
        *self.run_cycle(n, d)
    }

    fn apply(&mut self, cmd: &Command) -> Result<(), CommandError> {
        self.apply_command(cmd)
    }

    fn snapshot(&self, out: &mut StatusSnapshot) {
        Engine::fill_snapshot(self, out);
    }

    fn safe_stop(&mut self) {
        self.stop();
    }
}
