//! The CANopen master of one bus ([`BusMaster`]) and of several ([`Master`]): brings nodes from
//! boot-up to Operational (NMT reset communication, SDO set-up in pre-operational, NMT start),
//! adopting drives that already hold (see [`BusMaster::start`]),
//! tracks them (heartbeat consumer, EMCY), produces SYNC, and runs the cyclic exchange with the
//! CiA 402 drives (TPDO1 in, RPDO1 out) allocation-free.
//!
//! Cycle protocol (each bus): [`BusMaster::sync`] sends SYNC at the start of the cycle;
//! [`BusMaster::receive`] drains the bus (feedback, heartbeats, EMCY, SDO, other PDOs to a
//! callback); the caller reads [`BusMaster::feedback`] and sets targets; [`BusMaster::transmit`]
//! runs the drive state machines and sends the RPDOs, which the drives apply at the next SYNC.

use crate::bus::{BusEvent, CanBus, Received};
use crate::cia402::{DriveCommand, DriveEvent, DriveFeedback, DriveMaster, JointUnits};
use crate::cia402::{csp_setup_sequence_for, interpolation_period_with, obj};
use crate::counters::{RxCounters, bump};
use crate::eds::{DeviceDescription, Identity, ObjectUse};
use crate::emcy::Emcy;
use crate::frame::{CanId, Frame};
use crate::nmt::{HeartbeatProducer, NmtCommand, NmtState, NodeEvent, NodeMonitor, nmt_frame};
use crate::node::{CobKind, NodeId, classify, rpdo_id, tpdo_id};
use crate::sdo::{SdoClient, SdoOp, SdoSequence, SequenceStatus};
use crate::sync::SyncProducer;
use crate::time::Instant;
use crate::{Error, Result};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

/// Capacity of a bus master's event queue; older events are kept, newer ones dropped (counted).
pub const EVENT_CAPACITY: usize = 256;

/// Timing of a bus master.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MasterConfig {
    /// Cycle (SYNC period, 0x1006, and the drives' interpolation period 0x60C2). Default 1 ms.
    pub cycle: Duration,
    /// Heartbeat producer time written to each node (0x1017). Default 50 ms.
    pub heartbeat_period: Duration,
    /// Heartbeat consumer timeout (loss is reported after it). Default 150 ms.
    pub heartbeat_timeout: Duration,
    /// SDO response timeout. Default 100 ms.
    pub sdo_timeout: Duration,
    /// Time a node may take to boot up, or to report Operational after NMT start. Default 2 s.
    pub boot_timeout: Duration,
    /// Time a drive may stay in one CiA 402 state while being enabled. Default 200 ms.
    pub enable_timeout: Duration,
    /// Bring-up attempts per node before it fails (default 3): a node that does not boot up,
    /// does not report Operational after NMT start, or whose SDO set-up gets no answer within
    /// the timeouts gets its communication reset and its set-up again. A drive adopted holding
    /// an object is never reset (its reset could drop the holding torque): it fails at once.
    /// An SDO abort (the device refuses a value) is not retried.
    pub boot_attempts: u32,
    /// The master's own heartbeat and each drive's reaction to losing it (`None`, the default:
    /// no master heartbeat, and the drives' 0x1016, 0x6007 and 0x605A are not written).
    pub master_heartbeat: Option<MasterHeartbeat>,
}

/// The master's heartbeat (CiA 301: COB-ID 0x700 + `node`, state Operational 0x05, every
/// `period`) and what each CiA 402 drive is set up to do when it stops (the PC crashed, the
/// daemon was killed): the drive consumes the heartbeat (0x1016:01 = `node` << 16 | consumer
/// time in ms) and, when `consumer_time` passes without one while it is in Operation enabled,
/// performs its abort connection option 0x6007 (`abort_connection_option`; 3 = quick stop)
/// with its quick stop option 0x605A (`quick_stop_option`; 5–8 = stay in Quick stop active,
/// holding position with the power stage on). A restarted master adopts a drive in Quick stop
/// active ([`BusMaster::start`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MasterHeartbeat {
    /// The master's node id (not used by any node on the bus).
    pub node: NodeId,
    /// Heartbeat producer period of the master.
    pub period: Duration,
    /// Consumer time written to each drive in 0x1016:01 (whole ms, at most 65 535 ms); zero
    /// writes none of 0x1016, 0x6007, 0x605A.
    pub consumer_time: Duration,
    /// 0x6007 abort connection option code written to each drive (CiA 402-2: 0 no action,
    /// 1 fault, 2 disable voltage, 3 quick stop).
    pub abort_connection_option: i16,
    /// 0x605A quick stop option code written to each drive (CiA 402-2: 0 disable drive
    /// function; 1–4 slow down on the slow-down ramp / quick-stop ramp / current limit / voltage
    /// limit, then Switch on disabled; 5–8 the same, then stay in Quick stop active).
    pub quick_stop_option: i16,
}

impl MasterHeartbeat {
    /// 0x1016:01 for this master: node id in bits 16..23, the consumer time in ms in bits 0..15
    /// (saturating at 65 535 ms).
    pub fn consumer_entry(&self) -> u32 {
        let ms = u16::try_from(self.consumer_time.as_millis()).unwrap_or(u16::MAX);
        (u32::from(self.node.raw()) << 16) | u32::from(ms)
    }

    /// The SDO writes of a drive's set-up: 0x1016:01, 0x6007, 0x605A (none with a zero
    /// consumer time).
    pub fn drive_setup(&self) -> Vec<SdoOp> {
        use crate::cia402::obj;
        if self.consumer_time.is_zero() {
            return Vec::new();
        }
        vec![
            SdoOp::write_u32(CONSUMER_HEARTBEAT_TIME, 1, self.consumer_entry()),
            SdoOp::write_i16(
                obj::ABORT_CONNECTION_OPTION,
                0,
                self.abort_connection_option,
            ),
            SdoOp::write_i16(obj::QUICK_STOP_OPTION, 0, self.quick_stop_option),
        ]
    }
}

/// 0x1016 consumer heartbeat time (ARRAY of UNSIGNED32: node id << 16 | time in ms).
pub const CONSUMER_HEARTBEAT_TIME: u16 = 0x1016;

impl Default for MasterConfig {
    fn default() -> Self {
        Self {
            cycle: Duration::from_millis(1),
            heartbeat_period: Duration::from_millis(50),
            heartbeat_timeout: Duration::from_millis(150),
            sdo_timeout: Duration::from_millis(100),
            boot_timeout: Duration::from_secs(2),
            enable_timeout: Duration::from_millis(200),
            boot_attempts: 3,
            master_heartbeat: None,
        }
    }
}

/// A CiA 402 drive on a bus.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveSpec {
    /// Joint name (e.g. `left_j3`).
    pub joint: String,
    /// Node id.
    pub node: NodeId,
    /// Unit conversion.
    pub units: JointUnits,
}

/// Another CANopen node on a bus (e.g. an F/T sensor): its SDO set-up and the PDOs it sends.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSpec {
    /// Name for events (e.g. `left_ft`).
    pub name: String,
    /// Node id.
    pub node: NodeId,
    /// SDO operations run in pre-operational (after the heartbeat and SYNC-period writes).
    pub setup: Vec<SdoOp>,
}

/// Bring-up phase of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NodePhase {
    /// A drive's CiA 402 state being read by SDO before any NMT command (see
    /// [`BusMaster::start`]).
    Probing,
    /// Reset communication sent; waiting for boot-up.
    WaitingBootUp,
    /// Running the SDO set-up.
    Configuring,
    /// Set up; waiting for the other nodes before NMT start.
    Configured,
    /// NMT start sent; waiting for an Operational heartbeat.
    Starting,
    /// Operational.
    Operational,
    /// Set-up failed or the node timed out (see the event).
    Failed,
    /// A drive that was probed and holds nothing (or did not answer the probe), on a master
    /// that defers resets ([`BusMaster::set_defer_resets`]): no NMT command was sent to it; its
    /// reset communication waits for [`BusMaster::release_deferred`]. The other nodes are
    /// brought up without waiting for it.
    Deferred,
}

/// An event of a bus master.
#[derive(Debug, Clone, PartialEq)]
pub enum MasterEvent {
    /// NMT tracking (boot-up, state change, heartbeat lost/resumed).
    Node(NodeEvent),
    /// An emergency message.
    Emcy(Emcy),
    /// A bus condition.
    Bus {
        /// The condition (the bus is the one of the master that queued the event).
        event: BusEvent,
    },
    /// A drive event (enabled, fault, ...), with the drive's index on this bus.
    Drive {
        /// Index of the drive in the order it was added.
        drive: usize,
        /// The event.
        event: DriveEvent,
    },
    /// A node's bring-up phase changed.
    Phase {
        /// The node.
        node: NodeId,
        /// The new phase.
        phase: NodePhase,
    },
    /// An error: SDO set-up failure, boot timeout, drive timeout.
    Error(Error),
    /// A node's bring-up timed out and is tried again (reset communication and set-up; see
    /// [`MasterConfig::boot_attempts`]).
    Retry {
        /// The node.
        node: NodeId,
        /// What timed out ("boot-up", "operational heartbeat", "SDO set-up").
        what: &'static str,
        /// The attempt that starts now (2 = the first retry).
        attempt: u32,
        /// Attempts allowed in all.
        of: u32,
    },
}

#[derive(Debug)]
struct NodeSlot {
    name: String,
    node: NodeId,
    phase: NodePhase,
    since: Instant,
    client: SdoClient,
    seq: SdoSequence,
    probe: Option<SdoSequence>,
    drive: Option<usize>,
    /// Bring-up attempts made (1 after the first reset).
    attempts: u32,
}

/// What the start-up read from a drive by SDO before any NMT command (0x6041, 0x6061, 0x6064,
/// 0x607A), and what the master did with it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveProbe {
    /// Statusword 0x6041.
    pub statusword: u16,
    /// Modes of operation display 0x6061.
    pub mode: i8,
    /// Position actual value 0x6064 (counts).
    pub position: i32,
    /// Target position 0x607A (counts): the last target received.
    pub target: i32,
    /// Position demand value 0x6062 (counts), if the drive has the object: the demand its
    /// position loop tracks. In Quick stop active that is where the quick-stop ramp holds the
    /// joint, which 0x607A need not be (the drive ignores 0x607A there).
    pub demand: Option<i32>,
    /// The drive held (Operation enabled or Quick stop active): it was adopted with its own
    /// target and brought up without NMT reset communication.
    pub adopted: bool,
}

impl DriveProbe {
    /// The CiA 402 state decoded from the statusword.
    pub fn state(&self) -> crate::cia402::DriveState {
        crate::cia402::DriveState::from_statusword(self.statusword)
    }
}

/// The SDO reads of a drive's probe, in the order [`DriveProbe::from_reads`] expects.
fn probe_ops() -> Vec<SdoOp> {
    use crate::cia402::obj;
    [
        obj::STATUSWORD,
        obj::MODES_OF_OPERATION_DISPLAY,
        obj::POSITION_ACTUAL,
        obj::TARGET_POSITION,
    ]
    .into_iter()
    .map(|index| SdoOp::Read { index, sub: 0 })
    .chain(std::iter::once(SdoOp::ReadOptional {
        index: obj::POSITION_DEMAND,
        sub: 0,
    }))
    .collect()
}

impl DriveProbe {
    fn from_reads(seq: &SdoSequence) -> Option<Self> {
        use crate::cia402::obj;
        let u16_of = |i| {
            let b = seq.read_value(i, 0)?;
            Some(u16::from_le_bytes([*b.first()?, *b.get(1)?]))
        };
        let i32_of = |i| {
            let b = seq.read_value(i, 0)?;
            Some(i32::from_le_bytes(b.get(..4)?.try_into().ok()?))
        };
        let mode = seq
            .read_value(obj::MODES_OF_OPERATION_DISPLAY, 0)
            .and_then(|b| b.first().map(|&m| m as i8))?;
        Some(Self {
            statusword: u16_of(obj::STATUSWORD)?,
            mode,
            position: i32_of(obj::POSITION_ACTUAL)?,
            target: i32_of(obj::TARGET_POSITION)?,
            demand: i32_of(obj::POSITION_DEMAND),
            adopted: false,
        })
    }

    /// The position the drive holds (counts): its position demand value 0x6062 where it has
    /// the object, else its target 0x607A.
    pub fn held(&self) -> i32 {
        self.demand.unwrap_or(self.target)
    }
}

/// 0x1017 (heartbeat producer time) for every node; 0x1006 (communication cycle period) for
/// a drive only, whose CSP interpolation follows the SYNC. The F/T sensors' documented
/// dictionary (docs/ft_sensor.md) has no 0x1006: a strict sensor would abort the write and
/// fail its bring-up (issue 22).
fn base_setup(config: &MasterConfig, sync_consumer: bool) -> Vec<SdoOp> {
    let hb = u16::try_from(config.heartbeat_period.as_millis()).unwrap_or(u16::MAX);
    let cyc = u32::try_from(config.cycle.as_micros()).unwrap_or(u32::MAX);
    let mut ops = vec![SdoOp::write_u16(0x1017, 0, hb)];
    if sync_consumer {
        ops.push(SdoOp::write_u32(0x1006, 0, cyc));
    }
    ops
}

/// The SDO set-up of a drive on `node` under `config` with the interpolation period
/// `period`: 0x1017 and 0x1006 ([`base_setup`]), the master heartbeat's 0x1016 / 0x6007 /
/// 0x605A, then the CSP sequence with its read-backs.
fn drive_setup_ops(config: &MasterConfig, node: NodeId, period: (u8, i8)) -> Vec<SdoOp> {
    let mut ops = base_setup(config, true);
    if let Some(h) = &config.master_heartbeat {
        ops.extend(h.drive_setup());
    }
    ops.extend(csp_setup_sequence_for(node, period));
    ops
}

/// What an object a drive's bring-up or cyclic exchange uses is, for messages.
fn object_role(index: u16) -> &'static str {
    match index {
        0x1000 => "device type",
        0x1006 => "communication cycle period",
        0x1017 => "producer heartbeat time",
        0x1016 => "consumer heartbeat time",
        0x1018 => "identity",
        0x1400..=0x15FF => "RPDO communication parameter",
        0x1600..=0x17FF => "RPDO mapping parameter",
        0x1800..=0x19FF => "TPDO communication parameter",
        0x1A00..=0x1BFF => "TPDO mapping parameter",
        obj::CONTROLWORD => "controlword",
        obj::STATUSWORD => "statusword",
        obj::ABORT_CONNECTION_OPTION => "abort connection option code",
        obj::QUICK_STOP_OPTION => "quick stop option code",
        obj::MODES_OF_OPERATION => "modes of operation",
        obj::MODES_OF_OPERATION_DISPLAY => "modes of operation display",
        obj::POSITION_ACTUAL => "position actual value",
        obj::RATED_CURRENT => "motor rated current",
        obj::CURRENT_ACTUAL => "current actual value",
        obj::TARGET_POSITION => "target position",
        obj::INTERPOLATION_PERIOD => "interpolation time period",
        obj::SUPPORTED_MODES => "supported drive modes",
        _ => "object",
    }
}

/// Every object of a CiA 402 drive the master uses under `config`, with how (written, read,
/// mapped) and what it is: the SDO set-up ([`BusMaster::add_drive`]: 0x1017, 0x1006, the master
/// heartbeat's 0x1016 / 0x6007 / 0x605A, the CSP mode, interpolation period, RPDO1 / TPDO1
/// mapping and the read-backs), the start-up probe (0x6041, 0x6061, 0x6064, 0x607A), the
/// identity reads (0x1000, 0x1018:1/2) and the objects mapped into RPDO1 and TPDO1. The one
/// list `clampd check-config` and the bring-up check a description against.
pub fn drive_object_uses(config: &MasterConfig) -> Vec<(u16, u8, ObjectUse, &'static str)> {
    let node = NodeId::new(1).unwrap_or_else(|_| unreachable!("1 is a node id"));
    let period = crate::cia402::interpolation_period(config.cycle).unwrap_or((1, -3));
    let mut out: Vec<(u16, u8, ObjectUse, &'static str)> = Vec::new();
    let mut add = |index: u16, sub: u8, u: ObjectUse| {
        if let Some(e) = out.iter_mut().find(|e| e.0 == index && e.1 == sub) {
            // A write (or a mapping) says more than a read of the same object.
            if e.2 == ObjectUse::Read {
                e.2 = u;
            }
        } else {
            out.push((index, sub, u, object_role(index)));
        }
    };
    for (index, sub) in [(0x1000, 0), (0x1018, 1), (0x1018, 2)] {
        add(index, sub, ObjectUse::Read);
    }
    for op in drive_setup_ops(config, node, period)
        .iter()
        .chain(probe_ops().iter())
    {
        match *op {
            SdoOp::Write { index, sub, .. } if index == obj::INTERPOLATION_PERIOD => {
                add(index, sub, ObjectUse::WriteIfWritable)
            }
            SdoOp::Write { index, sub, .. } => add(index, sub, ObjectUse::Write),
            SdoOp::Read { index, sub } => add(index, sub, ObjectUse::Read),
            // The device may lack it (0x6062, PDOs 2..4): nothing to require.
            SdoOp::ReadOptional { .. } | SdoOp::WriteOptional { .. } => {}
        }
    }
    for o in crate::cia402::drive_rpdo_mapping().objects() {
        add(o.index, o.sub, ObjectUse::Rpdo);
    }
    for o in crate::cia402::drive_tpdo_mapping().objects() {
        add(o.index, o.sub, ObjectUse::Tpdo);
    }
    out
}

/// Everything wrong with description `d` for a drive on `node` under `config`: the
/// [`DeviceDescription::check_drive`] issues for [`drive_object_uses`]; then a fixed 0x60C2 sub
/// that cannot make the cycle; then each value the set-up writes against the description's
/// data type (a write of another size is aborted by a drive) and `LowLimit` / `HighLimit`
/// (e.g. 0x605A = 6 on a drive whose quick stop option codes end at 4). Empty:
/// [`BusMaster::add_described_drive`] accepts it. What `clampd check-config` reports, all of it.
pub fn description_issues(
    config: &MasterConfig,
    d: &DeviceDescription,
    node: NodeId,
) -> Vec<crate::eds::DescriptionIssue> {
    let mut out = d.check_drive(&drive_object_uses(config));
    if !out.is_empty() {
        return out;
    }
    let period = match described_period(d, config.cycle, node) {
        Ok(p) => p,
        Err(Error::DescribedObject {
            index, sub, reason, ..
        }) => {
            out.push(crate::eds::DescriptionIssue { index, sub, reason });
            return out;
        }
        Err(_) => return out,
    };
    // The values written, against the description's data type (its size: a drive aborts a
    // write of another length) and LowLimit / HighLimit.
    for op in drive_setup_ops(config, node, period) {
        let SdoOp::Write { index, sub, data } = op else {
            continue;
        };
        let Some(s) = d.sub(index, sub) else { continue };
        let Some((signed, bits)) = s.data_type.integer() else {
            continue;
        };
        let role = object_role(index);
        if bits.div_ceil(8) as usize != data.len() {
            out.push(crate::eds::DescriptionIssue {
                index,
                sub,
                reason: format!(
                    "{role}: written as {} bytes at bring-up but DataType={}",
                    data.len(),
                    s.data_type.name()
                ),
            });
            continue;
        }
        let mut raw = [0u8; 16];
        raw[..data.len()].copy_from_slice(&data);
        let mut v = i128::from_le_bytes(raw);
        if signed && bits < 128 && v >> (bits - 1) & 1 == 1 {
            v -= 1i128 << bits;
        }
        let limit =
            |l: &Option<crate::eds::EdsValue>| l.as_ref().and_then(|x| x.int_for(node.raw()));
        let (lo, hi) = (limit(&s.low_limit), limit(&s.high_limit));
        if lo.is_some_and(|lo| v < lo) || hi.is_some_and(|hi| v > hi) {
            out.push(crate::eds::DescriptionIssue {
                index,
                sub,
                reason: format!(
                    "{role}: bring-up writes {v}, outside LowLimit..HighLimit {}..{}",
                    lo.map_or("".into(), |x| x.to_string()),
                    hi.map_or("".into(), |x| x.to_string())
                ),
            });
        }
    }
    out
}

/// The interpolation period for `cycle` on a drive described by `d`: a 0x60C2 sub the
/// description does not let the master write is fixed at its value there.
fn described_period(d: &DeviceDescription, cycle: Duration, node: NodeId) -> Result<(u8, i8)> {
    let fixed = |sub: u8| -> Option<i128> {
        (!d.writable(obj::INTERPOLATION_PERIOD, sub))
            .then(|| d.int_value(obj::INTERPOLATION_PERIOD, sub, node.raw()))
            .flatten()
    };
    let value = fixed(1).and_then(|v| u8::try_from(v).ok());
    let exponent = fixed(2).and_then(|v| i8::try_from(v).ok());
    interpolation_period_with(cycle, value, exponent).map_err(|_| Error::DescribedObject {
        file: d.file.clone(),
        index: obj::INTERPOLATION_PERIOD,
        sub: if exponent.is_some() { 2 } else { 1 },
        reason: format!(
            "interpolation time period: the description fixes value {value:?} × 10^{exponent:?} s, which cannot make the cycle of {cycle:?}"
        ),
    })
}

/// The identity reads of a described drive's set-up, before any write: 0x1000, 0x1018:1/2,
/// and 0x1018:3 and 0x6502 where the description has them.
fn identity_reads(d: &DeviceDescription) -> Vec<SdoOp> {
    let mut ops = vec![
        SdoOp::Read {
            index: 0x1000,
            sub: 0,
        },
        SdoOp::Read {
            index: 0x1018,
            sub: 1,
        },
        SdoOp::Read {
            index: 0x1018,
            sub: 2,
        },
    ];
    for (index, sub) in [(0x1018, 3), (obj::SUPPORTED_MODES, 0)] {
        if d.sub(index, sub).is_some_and(|s| s.access.readable()) {
            ops.push(SdoOp::Read { index, sub });
        }
    }
    ops
}

/// Compares the identity reads done so far in `seq` with `id` (the description's): 0x1000
/// equal (and CiA 402 in its low 16 bits), vendor 0x1018:1 and product 0x1018:2 equal, the
/// major revision (bits 16..31 of 0x1018:3) equal where the description names a revision (a
/// minor revision, bits 0..15, is the same CANopen behaviour, CiA 301 §7.5.2.24), and bit 7
/// (cyclic synchronous position) set in 0x6502. A read not yet done is not checked.
fn check_identity(
    node: NodeId,
    joint: &str,
    d: &DeviceDescription,
    id: &Identity,
    seq: &SdoSequence,
) -> Result<()> {
    let read = |index, sub| -> Option<u32> {
        let b = seq.read_value(index, sub)?;
        Some(u32::from_le_bytes(b.get(..4)?.try_into().ok()?))
    };
    let mismatch = |index, sub, object, expected, actual| Error::DeviceMismatch {
        node,
        joint: joint.to_owned(),
        index,
        sub,
        object,
        expected,
        actual,
        file: d.file.clone(),
    };
    if let Some(t) = read(0x1000, 0) {
        let want = id.device_type.unwrap_or(crate::eds::DEVICE_PROFILE_402);
        if t & 0xFFFF != crate::eds::DEVICE_PROFILE_402 || id.device_type.is_some_and(|w| w != t) {
            return Err(mismatch(0x1000, 0, "device type", want, t));
        }
    }
    for (sub, want, object) in [(1, id.vendor, "vendor id"), (2, id.product, "product code")] {
        if let (Some(want), Some(got)) = (want, read(0x1018, sub))
            && want != got
        {
            return Err(mismatch(0x1018, sub, object, want, got));
        }
    }
    if let (Some(want), Some(got)) = (id.revision.filter(|&r| r != 0), read(0x1018, 3))
        && want >> 16 != got >> 16
    {
        return Err(mismatch(
            0x1018,
            3,
            "revision number; the major revision, bits 16..31, must match",
            want,
            got,
        ));
    }
    if let Some(m) = read(obj::SUPPORTED_MODES, 0)
        && m & crate::eds::SUPPORTED_MODE_CSP == 0
    {
        return Err(mismatch(
            obj::SUPPORTED_MODES,
            0,
            "supported drive modes; bit 7, cyclic synchronous position, must be set",
            crate::eds::SUPPORTED_MODE_CSP,
            m,
        ));
    }
    Ok(())
}

#[derive(Debug)]
struct DriveSlot {
    master: DriveMaster,
    node: NodeId,
    tpdo: CanId,
    rpdo: CanId,
    feedback: Option<DriveFeedback>,
    fresh: bool,
    missed: u64,
    command: DriveCommand,
    probe: Option<DriveProbe>,
    /// The interpolation period 0x60C2 (value, exponent) the set-up writes or, where the
    /// description fixes it, reads and expects.
    period: (u8, i8),
    /// The device description the drive is checked against, and the identity it names.
    description: Option<(Arc<DeviceDescription>, Identity)>,
}

/// The master of one bus.
#[derive(Debug)]
pub struct BusMaster<B: CanBus> {
    bus: B,
    config: MasterConfig,
    sync: SyncProducer,
    heartbeat: Option<HeartbeatProducer>,
    monitor: NodeMonitor,
    nodes: Vec<NodeSlot>,
    drives: Vec<DriveSlot>,
    events: VecDeque<MasterEvent>,
    dropped_events: u64,
    counters: RxCounters,
    started: bool,
    defer_resets: bool,
    cycles: u64,
}

impl<B: CanBus> BusMaster<B> {
    /// A master owning `bus`.
    pub fn new(bus: B, config: MasterConfig) -> Self {
        Self {
            sync: SyncProducer::new(config.cycle),
            heartbeat: config
                .master_heartbeat
                .map(|h| HeartbeatProducer::new(h.node, h.period)),
            bus,
            config,
            monitor: NodeMonitor::new(),
            nodes: Vec::new(),
            drives: Vec::new(),
            events: VecDeque::with_capacity(EVENT_CAPACITY),
            dropped_events: 0,
            counters: RxCounters::default(),
            started: false,
            defer_resets: false,
            cycles: 0,
        }
    }

    /// With `on`, a drive that the start-up probe finds holding nothing (or that does not answer
    /// the probe) is not reset: it stays [`NodePhase::Deferred`], with no NMT command sent to it,
    /// until [`release_deferred`](Self::release_deferred). The caller can then learn whether an
    /// object is clamped (F/T pad forces) before any command that could change a braked or
    /// faulted drive's state (reset communication is one of the events a drive's
    /// abort-connection option 0x6007 reacts to). Off by default (the plain bring-up).
    pub fn set_defer_resets(&mut self, on: bool) {
        self.defer_resets = on;
    }

    /// Whether drive `i`'s reset communication is deferred ([`NodePhase::Deferred`]).
    pub fn is_deferred(&self, i: usize) -> bool {
        self.nodes
            .iter()
            .any(|n| n.drive == Some(i) && n.phase == NodePhase::Deferred)
    }

    /// Sends NMT reset communication to every [`NodePhase::Deferred`] drive: their plain
    /// bring-up (boot-up, SDO set-up, NMT start) follows in [`receive`](Self::receive).
    pub fn release_deferred(&mut self, now: Instant) -> Result<()> {
        for i in 0..self.nodes.len() {
            if self.nodes[i].phase == NodePhase::Deferred {
                self.reset_communication(i, now)?;
            }
        }
        Ok(())
    }

    /// Whether every node is Operational or [`NodePhase::Deferred`]: the bring-up that does not
    /// wait for [`release_deferred`](Self::release_deferred) is done.
    pub fn all_operational_or_deferred(&self) -> bool {
        self.nodes
            .iter()
            .all(|n| matches!(n.phase, NodePhase::Operational | NodePhase::Deferred))
    }

    /// The bus name.
    pub fn name(&self) -> &str {
        self.bus.name()
    }

    /// Sets the SDO response timeout and the boot timeout (e.g. scaled for a slowed loop: a
    /// lockstep emulator in a slow guest answers an SDO request within its processing time, not
    /// within a real device's 100 ms). Before [`start`](Self::start) every node's SDO client gets
    /// the new timeout (its counters kept); afterwards the clients created from then on (a node's
    /// reboot, the next start) get it.
    pub fn set_timeouts(&mut self, sdo: Duration, boot: Duration) {
        self.config.sdo_timeout = sdo;
        self.config.boot_timeout = boot;
        if !self.started {
            for n in &mut self.nodes {
                let old = *n.client.counters();
                self.counters.absorb(&old);
                n.client = SdoClient::new(n.node, sdo);
            }
        }
    }

    /// Sets the heartbeat producer time written to each node (0x1017, whole ms, saturating at
    /// 65 535) and the consumer timeout after which a missing heartbeat is reported (e.g. both
    /// scaled for a slowed loop, as [`set_timeouts`](Self::set_timeouts)). The timeout applies
    /// at once to every node; the producer time to the set-up sequences not yet started (call it
    /// before [`start`](Self::start); a node set up later, after a reboot, gets it too).
    pub fn set_heartbeat(&mut self, period: Duration, timeout: Duration) {
        self.config.heartbeat_period = period;
        self.config.heartbeat_timeout = timeout;
        let hb = u16::try_from(period.as_millis()).unwrap_or(u16::MAX);
        for n in &mut self.nodes {
            self.monitor.track(n.node, Some(timeout));
            let ops: Vec<SdoOp> = n
                .seq
                .ops()
                .iter()
                .map(|op| match op {
                    SdoOp::Write {
                        index: 0x1017,
                        sub: 0,
                        ..
                    } => SdoOp::write_u16(0x1017, 0, hb),
                    other => other.clone(),
                })
                .collect();
            n.seq = SdoSequence::new(ops);
        }
    }

    /// Sets the master heartbeat's period and the consumer time written to each drive
    /// (0x1016:01; e.g. both scaled for a slowed loop, as [`set_heartbeat`](Self::set_heartbeat)).
    /// Nothing without a [`MasterConfig::master_heartbeat`]. The period applies at once; the
    /// consumer time to the set-up sequences not yet started (call it before
    /// [`start`](Self::start)).
    pub fn set_master_heartbeat(&mut self, period: Duration, consumer_time: Duration) {
        let Some(h) = self.config.master_heartbeat.as_mut() else {
            return;
        };
        h.period = period;
        if !h.consumer_time.is_zero() {
            h.consumer_time = consumer_time;
        }
        let entry = h.consumer_entry();
        if let Some(p) = self.heartbeat.as_mut() {
            p.set_period(period);
        }
        for n in self.nodes.iter_mut().filter(|n| n.drive.is_some()) {
            let ops: Vec<SdoOp> = n
                .seq
                .ops()
                .iter()
                .map(|op| match op {
                    SdoOp::Write {
                        index: CONSUMER_HEARTBEAT_TIME,
                        sub: 1,
                        ..
                    } => SdoOp::write_u32(CONSUMER_HEARTBEAT_TIME, 1, entry),
                    other => other.clone(),
                })
                .collect();
            n.seq = SdoSequence::new(ops);
        }
    }

    /// The master heartbeat's period in use (`None`: no master heartbeat).
    pub fn heartbeat_period(&self) -> Option<Duration> {
        self.heartbeat.as_ref().map(HeartbeatProducer::period)
    }

    /// Master heartbeats sent on this bus.
    pub fn heartbeats_sent(&self) -> u64 {
        self.heartbeat.as_ref().map_or(0, HeartbeatProducer::sent)
    }

    /// Sends the master heartbeat if it is due (after [`start`](Self::start) only).
    fn produce_heartbeat(&mut self, now: Instant) -> Result<()> {
        if !self.started {
            return Ok(());
        }
        if let Some(f) = self.heartbeat.as_mut().and_then(|p| p.poll(now)) {
            self.bus.send(&f)?;
        }
        Ok(())
    }

    /// The timing in use.
    pub fn config(&self) -> &MasterConfig {
        &self.config
    }

    /// The bus (e.g. its transport counters).
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus (e.g. to send frames of other protocols).
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    fn base_setup(&self, sync_consumer: bool) -> Vec<SdoOp> {
        base_setup(&self.config, sync_consumer)
    }

    fn check_new(&self, node: NodeId) -> Result<()> {
        if self.nodes.iter().any(|n| n.node == node) {
            return Err(Error::InvalidConfig {
                key: format!("bus {} node", self.bus.name()),
                value: node.to_string(),
                reason: "node id used twice on one bus",
            });
        }
        Ok(())
    }

    /// Adds a CiA 402 drive; returns its index on this bus. Its set-up is the CSP sequence
    /// ([`csp_setup_sequence`](crate::cia402::csp_setup_sequence)), with the built-in profile of
    /// the objects (no device description; see [`add_described_drive`](Self::add_described_drive)).
    pub fn add_drive(&mut self, spec: DriveSpec) -> Result<usize> {
        self.add_described_drive(spec, None)
    }

    /// Adds a CiA 402 drive described by `description` (its EDS or DCF), or with the built-in
    /// profile (`None`, as [`add_drive`](Self::add_drive)); returns its index on this bus.
    ///
    /// With a description: every object the bring-up uses is checked against it first
    /// ([`drive_object_uses`], [`DeviceDescription::check_drive`]), and the first problem is an
    /// [`Error::DescribedObject`] (the drive is not added). The set-up never writes an object
    /// the description marks read-only or absent: the interpolation period 0x60C2:1/2, where the
    /// description fixes a sub (read-only or const), is not written; the free sub is chosen for
    /// the cycle around the fixed one's `DefaultValue` ([`interpolation_period_with`]) and both
    /// are read back and compared as before. Before anything is written, the set-up reads 0x1000,
    /// 0x1018:1..3 and 0x6502 and compares them with the description (device type equal, vendor
    /// and product equal, the major revision equal where the description names a revision,
    /// 0x6502 bit 7 set); a mismatch fails the node with [`Error::DeviceMismatch`] before its
    /// first write is sent (docs/deploying.md).
    pub fn add_described_drive(
        &mut self,
        spec: DriveSpec,
        description: Option<Arc<DeviceDescription>>,
    ) -> Result<usize> {
        self.check_new(spec.node)?;
        let master = DriveMaster::new(&spec.joint, spec.units, self.config.enable_timeout)?;
        if let Some(d) = &description
            && let Some(i) = description_issues(&self.config, d, spec.node)
                .into_iter()
                .next()
        {
            return Err(Error::DescribedObject {
                file: d.file.clone(),
                index: i.index,
                sub: i.sub,
                reason: i.reason,
            });
        }
        let period = match &description {
            None => crate::cia402::interpolation_period(self.config.cycle)?,
            Some(d) => described_period(d, self.config.cycle, spec.node)?,
        };
        let mut ops = drive_setup_ops(&self.config, spec.node, period);
        let described = match description {
            None => None,
            Some(d) => {
                // Only the writes the description allows (the fixed 0x60C2 subs go); the
                // identity reads come first, before any write.
                ops.retain(|op| match op {
                    SdoOp::Write { index, sub, .. } | SdoOp::WriteOptional { index, sub, .. } => {
                        d.writable(*index, *sub)
                    }
                    _ => true,
                });
                let mut first: Vec<SdoOp> = identity_reads(&d);
                first.append(&mut ops);
                ops = first;
                let id = d.identity();
                Some((d, id))
            }
        };
        let idx = self.drives.len();
        self.drives.push(DriveSlot {
            master,
            node: spec.node,
            tpdo: tpdo_id(1, spec.node),
            rpdo: rpdo_id(1, spec.node),
            feedback: None,
            fresh: false,
            missed: 0,
            command: DriveCommand::default(),
            probe: None,
            period,
            description: described,
        });
        self.push_node(spec.joint, spec.node, ops, Some(idx));
        Ok(idx)
    }

    /// Adds another node (its PDOs go to the `receive` callback).
    pub fn add_node(&mut self, spec: NodeSpec) -> Result<()> {
        self.check_new(spec.node)?;
        let mut ops = self.base_setup(false);
        ops.extend(spec.setup);
        self.push_node(spec.name, spec.node, ops, None);
        Ok(())
    }

    fn push_node(&mut self, name: String, node: NodeId, ops: Vec<SdoOp>, drive: Option<usize>) {
        self.monitor
            .track(node, Some(self.config.heartbeat_timeout));
        self.nodes.push(NodeSlot {
            name,
            node,
            phase: NodePhase::WaitingBootUp,
            since: Instant::ZERO,
            client: SdoClient::new(node, self.config.sdo_timeout),
            seq: SdoSequence::new(ops),
            probe: None,
            drive,
            attempts: 1,
        });
    }

    fn event(&mut self, e: MasterEvent) {
        if self.events.len() >= EVENT_CAPACITY {
            self.dropped_events += 1;
        } else {
            self.events.push_back(e);
        }
    }

    /// The next event.
    pub fn next_event(&mut self) -> Option<MasterEvent> {
        self.events.pop_front()
    }

    /// Events dropped because the queue was full.
    pub fn dropped_events(&self) -> u64 {
        self.dropped_events
    }

    /// Counters of unusable frames since the master was built: monotonic (the counts of a node's
    /// SDO client replaced at a reboot are kept).
    pub fn counters(&self) -> RxCounters {
        let mut c = self.counters;
        c.malformed_heartbeat = c
            .malformed_heartbeat
            .saturating_add(self.monitor.counters().malformed_heartbeat);
        for n in &self.nodes {
            c.malformed_sdo = c
                .malformed_sdo
                .saturating_add(n.client.counters().malformed_sdo);
            c.unexpected_sdo = c
                .unexpected_sdo
                .saturating_add(n.client.counters().unexpected_sdo);
        }
        c
    }

    /// Starts the bring-up. Other nodes (sensors) get NMT reset communication at once. A drive
    /// is first probed by SDO (statusword 0x6041, mode 0x6061, actual position 0x6064, target
    /// 0x607A, and position demand 0x6062 if it has it; SDO works in pre-operational and
    /// operational) before any NMT command:
    /// - a drive that holds (Operation enabled or Quick stop active) is adopted
    ///   ([`DriveMaster::adopt`](crate::cia402::DriveMaster::adopt) with the position it holds,
    ///   [`DriveProbe::held`]: 0x6062, else 0x607A) and gets
    ///   NMT *enter pre-operational*, the SDO set-up, NMT start — never reset communication,
    ///   which restores the power-on PDO mapping (a real drive re-runs its communication boot)
    ///   and is one of the events a drive's abort-connection option 0x6007 reacts to (fault,
    ///   disable voltage or quick stop; CiA 402-2), while entering pre-operational only stops the
    ///   PDOs: the drive keeps its CiA 402 state and its last target;
    /// - a drive that holds nothing (any other state), or that does not answer within the SDO
    ///   timeout (booting, NMT stopped, absent), gets NMT reset communication as before — or,
    ///   with [`set_defer_resets`](Self::set_defer_resets), nothing yet ([`NodePhase::Deferred`]
    ///   until [`release_deferred`](Self::release_deferred)).
    ///
    /// What was read is [`drive_probe`](Self::drive_probe).
    pub fn start(&mut self, now: Instant) -> Result<()> {
        self.started = true;
        for i in 0..self.nodes.len() {
            let node = self.nodes[i].node;
            if let Some(d) = self.nodes[i].drive {
                self.drives[d].probe = None;
                self.nodes[i].client = SdoClient::new(node, self.config.sdo_timeout);
                self.nodes[i].probe = Some(SdoSequence::new(probe_ops()));
                self.set_phase(i, NodePhase::Probing, now);
            } else {
                self.reset_communication(i, now)?;
            }
        }
        Ok(())
    }

    fn reset_communication(&mut self, i: usize, now: Instant) -> Result<()> {
        let node = self.nodes[i].node;
        self.nodes[i].probe = None;
        self.bus
            .send(&nmt_frame(NmtCommand::ResetCommunication, Some(node)))?;
        self.set_phase(i, NodePhase::WaitingBootUp, now);
        Ok(())
    }

    /// Tries node `i`'s bring-up again after `what` timed out, if attempts are left and it is not
    /// a drive adopted holding an object: reset communication, a fresh SDO client and set-up
    /// sequence, a [`MasterEvent::Retry`]. Returns whether it did.
    fn retry(&mut self, i: usize, now: Instant, what: &'static str) -> Result<bool> {
        let adopted = self.nodes[i]
            .drive
            .and_then(|d| self.drives[d].probe)
            .is_some_and(|p| p.adopted);
        let of = self.config.boot_attempts.max(1);
        if adopted || self.nodes[i].attempts >= of {
            return Ok(false);
        }
        self.nodes[i].attempts += 1;
        let attempt = self.nodes[i].attempts;
        let node = self.nodes[i].node;
        let old = *self.nodes[i].client.counters();
        self.counters.absorb(&old);
        self.nodes[i].client = SdoClient::new(node, self.config.sdo_timeout);
        let ops = self.nodes[i].seq.ops().to_vec();
        self.nodes[i].seq = SdoSequence::new(ops);
        self.event(MasterEvent::Retry {
            node,
            what,
            attempt,
            of,
        });
        self.reset_communication(i, now)?;
        Ok(true)
    }

    /// What the start-up probe read from drive `i` (`None` if it did not answer, or before).
    pub fn drive_probe(&self, i: usize) -> Option<DriveProbe> {
        self.drives.get(i).and_then(|d| d.probe)
    }

    /// A drive that holds nothing (or did not answer its probe): reset its communication, or
    /// defer the reset ([`set_defer_resets`](Self::set_defer_resets)).
    fn reset_or_defer(&mut self, i: usize, now: Instant) -> Result<()> {
        if self.defer_resets {
            self.nodes[i].probe = None;
            self.set_phase(i, NodePhase::Deferred, now);
            Ok(())
        } else {
            self.reset_communication(i, now)
        }
    }

    /// A drive's probe finished: adopt it if it holds, else reset its communication (or defer
    /// the reset).
    fn probed(&mut self, i: usize, now: Instant) -> Result<()> {
        let node = self.nodes[i].node;
        let probe = self.nodes[i].probe.take();
        let (Some(d), Some(mut p)) = (
            self.nodes[i].drive,
            probe.as_ref().and_then(DriveProbe::from_reads),
        ) else {
            return self.reset_or_defer(i, now);
        };
        use crate::cia402::DriveState as S;
        p.adopted = matches!(p.state(), S::OperationEnabled | S::QuickStopActive);
        self.drives[d].probe = Some(p);
        if !p.adopted {
            return self.reset_or_defer(i, now);
        }
        self.drives[d].master.adopt(p.held());
        self.bus
            .send(&nmt_frame(NmtCommand::EnterPreOperational, Some(node)))?;
        let ops = self.nodes[i].seq.ops().to_vec();
        self.nodes[i].seq = SdoSequence::new(ops);
        self.set_phase(i, NodePhase::Configuring, now);
        Ok(())
    }

    /// [`crate::cia402::check_csp_read_backs`] for a drive's finished set-up (nothing for
    /// other nodes).
    fn check_read_backs(&self, i: usize) -> Result<()> {
        let n = &self.nodes[i];
        let Some(d) = n.drive else {
            return Ok(());
        };
        crate::cia402::check_csp_read_backs_for(
            n.node,
            self.drives[d].period,
            self.drives[d].master.units().rated_current_ma,
            &n.seq,
        )
    }

    /// [`check_identity`] of node `i` if it is a described drive.
    fn check_identity_of(&self, i: usize) -> Result<()> {
        let n = &self.nodes[i];
        let Some(d) = n.drive.map(|d| &self.drives[d]) else {
            return Ok(());
        };
        match &d.description {
            Some((desc, id)) => check_identity(n.node, d.master.joint(), desc, id, &n.seq),
            None => Ok(()),
        }
    }

    fn set_phase(&mut self, i: usize, phase: NodePhase, now: Instant) {
        let slot = &mut self.nodes[i];
        if slot.phase != phase || phase == NodePhase::WaitingBootUp {
            slot.phase = phase;
            slot.since = now;
            let node = slot.node;
            self.event(MasterEvent::Phase { node, phase });
        }
    }

    /// The bring-up phase of `node`.
    pub fn phase(&self, node: NodeId) -> Option<NodePhase> {
        self.nodes.iter().find(|n| n.node == node).map(|n| n.phase)
    }

    /// The results of the `Read`s of `node`'s set-up sequence so far, in order: (index, sub,
    /// bytes); e.g. an F/T sensor's calibration read back at start-up. `None` for an unknown node.
    pub fn setup_reads(&self, node: NodeId) -> Option<&[(u16, u8, Vec<u8>)]> {
        self.nodes
            .iter()
            .find(|n| n.node == node)
            .map(|n| n.seq.reads())
    }

    /// Whether every node is Operational.
    pub fn all_operational(&self) -> bool {
        self.nodes.iter().all(|n| n.phase == NodePhase::Operational)
    }

    /// The NMT state of `node` from its heartbeats.
    pub fn nmt_state(&self, node: NodeId) -> Option<NmtState> {
        self.monitor.state(node)
    }

    fn dispatch(&mut self, f: &Frame, now: Instant, other: &mut dyn FnMut(&Frame)) {
        let kind = classify(f.id());
        if let Some(d) = self.drives.iter_mut().find(|d| d.tpdo == f.id()) {
            match DriveFeedback::decode(f) {
                Ok(fb) => {
                    d.feedback = Some(fb);
                    d.fresh = true;
                }
                Err(_) => bump(&mut self.counters.malformed_pdo),
            }
            return;
        }
        match kind {
            CobKind::Heartbeat(_) => {
                if let Some(ev) = self.monitor.on_frame(f, now) {
                    self.on_node_event(ev, now);
                }
            }
            CobKind::Emcy(_) => {
                if let Some(e) = Emcy::decode(f, &mut self.counters) {
                    self.event(MasterEvent::Emcy(e));
                }
            }
            CobKind::SdoResponse(n) => {
                if let Some(slot) = self.nodes.iter_mut().find(|s| s.node == n) {
                    slot.client.on_frame(f, now);
                } else {
                    bump(&mut self.counters.unknown_id);
                }
            }
            _ => other(f),
        }
    }

    fn on_node_event(&mut self, ev: NodeEvent, now: Instant) {
        self.event(MasterEvent::Node(ev));
        match ev {
            NodeEvent::BootUp { node } => {
                if let Some(i) = self.nodes.iter().position(|s| s.node == node) {
                    if !self.started {
                        return;
                    }
                    // A (re)boot loses the configuration: configure again.
                    let ops = self.nodes[i].seq.ops().to_vec();
                    self.nodes[i].seq = SdoSequence::new(ops);
                    // The new client counts from zero: keep the old one's counts at the master,
                    // so `counters()` never goes down across a reboot.
                    let old = *self.nodes[i].client.counters();
                    self.counters.absorb(&old);
                    self.nodes[i].client = SdoClient::new(node, self.config.sdo_timeout);
                    self.set_phase(i, NodePhase::Configuring, now);
                }
            }
            NodeEvent::StateChanged {
                node,
                to: NmtState::Operational,
                ..
            }
            | NodeEvent::HeartbeatResumed {
                node,
                state: NmtState::Operational,
            } => {
                if let Some(i) = self.nodes.iter().position(|s| s.node == node)
                    && self.nodes[i].phase == NodePhase::Starting
                {
                    self.set_phase(i, NodePhase::Operational, now);
                }
            }
            _ => {}
        }
    }

    /// Drains the bus without blocking: drive feedback, heartbeats, EMCY, SDO responses; other
    /// frames (e.g. F/T sensor PDOs) go to `other`. Then advances the bring-up and checks the
    /// heartbeat timeouts.
    pub fn receive(&mut self, now: Instant, other: &mut dyn FnMut(&Frame)) -> Result<()> {
        while let Some(r) = self.bus.try_recv()? {
            match r {
                Received::Frame(f) => self.dispatch(&f, now, other),
                Received::Event(event) => self.event(MasterEvent::Bus { event }),
            }
        }
        while let Some(ev) = self.monitor.poll(now) {
            self.on_node_event(ev, now);
        }
        // Outside the cyclic exchange (the bring-up sends no SYNC) the heartbeat goes from here;
        // a failed send (bus-off) is reported after the set-up has advanced.
        let heartbeat = self.produce_heartbeat(now);
        self.advance_setup(now)?;
        heartbeat
    }

    fn advance_setup(&mut self, now: Instant) -> Result<()> {
        if !self.started {
            return Ok(());
        }
        for i in 0..self.nodes.len() {
            let node = self.nodes[i].node;
            if self.nodes[i].phase == NodePhase::Starting
                && self.monitor.state(node) == Some(NmtState::Operational)
                && self
                    .monitor
                    .last_seen(node)
                    .is_some_and(|t| t > self.nodes[i].since)
            {
                // An Operational heartbeat after the NMT start. An adopted node that was
                // Operational before its short pre-operational set-up may report no state
                // change at all (no heartbeat fell inside the set-up).
                self.set_phase(i, NodePhase::Operational, now);
            }
            let phase = self.nodes[i].phase;
            let waited = now.saturating_duration_since(self.nodes[i].since);
            match phase {
                NodePhase::WaitingBootUp | NodePhase::Starting
                    if waited > self.config.boot_timeout =>
                {
                    let node = self.nodes[i].node;
                    let what = if phase == NodePhase::Starting {
                        "operational heartbeat"
                    } else {
                        "boot-up"
                    };
                    if self.retry(i, now, what)? {
                        continue;
                    }
                    self.set_phase(i, NodePhase::Failed, now);
                    self.event(MasterEvent::Error(Error::NodeTimeout {
                        node,
                        what,
                        timeout: self.config.boot_timeout,
                    }));
                }
                NodePhase::Probing => {
                    let slot = &mut self.nodes[i];
                    slot.client.poll(now);
                    let st = match slot.probe.as_mut() {
                        Some(p) => p.step(&mut slot.client, now),
                        None => SequenceStatus::Failed(Error::NodeTimeout {
                            node: slot.node,
                            what: "probe",
                            timeout: self.config.sdo_timeout,
                        }),
                    };
                    while let Some(f) = slot.client.poll_transmit() {
                        self.bus.send(&f)?;
                    }
                    match st {
                        SequenceStatus::Running => {}
                        SequenceStatus::Done => self.probed(i, now)?,
                        // No answer (booting, NMT stopped, absent) or an abort: nothing is
                        // known to hold, the plain bring-up follows.
                        SequenceStatus::Failed(_) => {
                            self.nodes[i].client =
                                SdoClient::new(self.nodes[i].node, self.config.sdo_timeout);
                            self.reset_or_defer(i, now)?;
                        }
                    }
                }
                NodePhase::Configuring => {
                    let slot = &mut self.nodes[i];
                    slot.client.poll(now);
                    let st = slot.seq.step(&mut slot.client, now);
                    // A described drive's identity, as its reads complete: a mismatch fails the
                    // node before the request just started (its first write) is sent.
                    if let Err(e) = self.check_identity_of(i) {
                        while self.nodes[i].client.poll_transmit().is_some() {}
                        self.set_phase(i, NodePhase::Failed, now);
                        self.event(MasterEvent::Error(e));
                        continue;
                    }
                    let slot = &mut self.nodes[i];
                    while let Some(f) = slot.client.poll_transmit() {
                        self.bus.send(&f)?;
                    }
                    match st {
                        SequenceStatus::Running => {}
                        // A drive's read-backs (mode display, rated current, interpolation
                        // period) must match before it is started and enabled: a mismatch is a
                        // refusal, not retried.
                        SequenceStatus::Done => match self.check_read_backs(i) {
                            Ok(()) => self.set_phase(i, NodePhase::Configured, now),
                            Err(e) => {
                                self.set_phase(i, NodePhase::Failed, now);
                                self.event(MasterEvent::Error(e));
                            }
                        },
                        // No answer in time: the node may still be booting or have lost the
                        // exchange; its whole set-up again (an abort is a refusal: no retry).
                        SequenceStatus::Failed(Error::SdoTimeout { .. })
                            if self.retry(i, now, "SDO set-up")? => {}
                        SequenceStatus::Failed(e) => {
                            self.set_phase(i, NodePhase::Failed, now);
                            self.event(MasterEvent::Error(e));
                        }
                    }
                }
                _ => {}
            }
        }
        let all_configured = !self.nodes.is_empty()
            && self.nodes.iter().all(|n| {
                matches!(
                    n.phase,
                    NodePhase::Configured
                        | NodePhase::Operational
                        | NodePhase::Starting
                        | NodePhase::Deferred
                )
            });
        if all_configured {
            for i in 0..self.nodes.len() {
                if self.nodes[i].phase == NodePhase::Configured {
                    let node = self.nodes[i].node;
                    self.bus.send(&nmt_frame(NmtCommand::Start, Some(node)))?;
                    self.set_phase(i, NodePhase::Starting, now);
                }
            }
        }
        Ok(())
    }

    /// Sends SYNC if it is due at `now` (start of a cycle). Returns whether it was sent.
    /// The master heartbeat, when due, goes out right after the SYNC in the same batch
    /// ([`CanBus::send_batch`]: no extra system call on SocketCAN).
    pub fn sync(&mut self, now: Instant) -> Result<bool> {
        match self.sync.poll(now) {
            Some(f) => {
                let hb = if self.started {
                    self.heartbeat.as_mut().and_then(|p| p.poll(now))
                } else {
                    None
                };
                // The heartbeat's own failure is reported after the SYNC's bookkeeping.
                let mut late = Ok(());
                match hb {
                    Some(h) => {
                        let batch = [f, h];
                        let (sent, r) = self.bus.send_batch(&batch);
                        match (sent, r) {
                            (0, r) => {
                                r?;
                                self.bus.send(&f)?;
                                late = self.bus.send(&h);
                            }
                            (1, Ok(())) => late = self.bus.send(&h),
                            (_, r) => late = r,
                        }
                    }
                    None => self.bus.send(&f)?,
                }
                self.cycles += 1;
                for d in &mut self.drives {
                    d.fresh = false;
                }
                late.map(|()| true)
            }
            None => Ok(false),
        }
    }

    /// Sends a SYNC now, off the schedule (the next scheduled one is unchanged): the safe stop
    /// uses it so the drives apply the quick-stop RPDO just sent (synchronous RPDOs take effect
    /// at the next SYNC) instead of keeping it pending for whoever sends the next SYNC.
    pub fn sync_now(&mut self) -> Result<()> {
        self.bus.send(&crate::sync::sync_frame())?;
        self.cycles += 1;
        for d in &mut self.drives {
            d.fresh = false;
        }
        Ok(())
    }

    /// SYNC cycles started.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Number of drives on this bus.
    pub fn drive_count(&self) -> usize {
        self.drives.len()
    }

    /// The drive master of drive `i` (joint name, units, state...).
    pub fn drive(&self, i: usize) -> Option<&DriveMaster> {
        self.drives.get(i).map(|d| &d.master)
    }

    /// The node of drive `i`.
    pub fn drive_node(&self, i: usize) -> Option<NodeId> {
        self.drives.get(i).map(|d| d.node)
    }

    /// The last feedback of drive `i`, and whether it arrived since the last SYNC.
    pub fn feedback(&self, i: usize) -> Option<(DriveFeedback, bool)> {
        let d = self.drives.get(i)?;
        d.feedback.map(|f| (f, d.fresh))
    }

    /// Cycles in which drive `i`'s TPDO did not arrive before `transmit`.
    pub fn missed_feedback(&self, i: usize) -> u64 {
        self.drives.get(i).map_or(0, |d| d.missed)
    }

    /// Sets drive `i`'s target (rad); effective only while it is enabled.
    pub fn set_target_rad(&mut self, i: usize, q: f64) -> Result<()> {
        match self.drives.get_mut(i) {
            Some(d) => d.master.set_target_rad(q),
            None => Err(Error::InvalidConfig {
                key: "drive index".into(),
                value: i.to_string(),
                reason: "no such drive on this bus",
            }),
        }
    }

    /// Enables every drive (from any state, resetting faults).
    pub fn enable_all(&mut self) {
        for d in &mut self.drives {
            d.master.enable();
        }
    }

    /// Disables every drive.
    pub fn disable_all(&mut self) {
        for d in &mut self.drives {
            d.master.disable();
        }
    }

    /// Quick-stops every drive.
    pub fn quick_stop_all(&mut self) {
        for d in &mut self.drives {
            d.master.quick_stop();
        }
    }

    /// Mutable access to drive `i`'s master (enable/disable one joint).
    pub fn drive_mut(&mut self, i: usize) -> Option<&mut DriveMaster> {
        self.drives.get_mut(i).map(|d| &mut d.master)
    }

    /// Whether every drive is in Operation enabled.
    pub fn all_enabled(&self) -> bool {
        self.drives.iter().all(|d| d.master.is_enabled())
    }

    /// End of the cycle's receive phase: runs each drive's state machine on its feedback and
    /// sends the RPDOs of the drives whose node is Operational (a node being reconfigured after
    /// an unexpected reboot does not stop the others). The RPDOs go out together
    /// ([`CanBus::send_batch`]: one `sendmmsg` on SocketCAN), in drive order; the first frame
    /// that cannot be queued ends the cycle's transmission with its error, as before.
    /// Allocation-free except on errors.
    pub fn transmit(&mut self, now: Instant) -> Result<()> {
        let mut batch = [crate::sync::sync_frame(); crate::bus::TX_BATCH];
        let mut n = 0;
        let r = self.transmit_into(now, &mut batch, &mut n);
        // The frames encoded before an encoding error still go, as they did one by one.
        if n > 0 {
            self.bus.send_batch(&batch[..n]).1?;
        }
        r
    }

    fn transmit_into(
        &mut self,
        now: Instant,
        batch: &mut [Frame; crate::bus::TX_BATCH],
        n: &mut usize,
    ) -> Result<()> {
        for i in 0..self.drives.len() {
            let d = &mut self.drives[i];
            let Some(fb) = d.feedback else { continue };
            if !d.fresh {
                d.missed += 1;
            }
            match d.master.cycle(&fb, now) {
                Ok(c) => {
                    d.command = c.command;
                    if let Some(event) = c.event {
                        self.event(MasterEvent::Drive { drive: i, event });
                    }
                }
                Err(e) => {
                    d.command.target = fb.position;
                    self.event(MasterEvent::Error(e));
                }
            }
            let d = &self.drives[i];
            let node = d.node;
            let operational = self
                .nodes
                .iter()
                .any(|n| n.node == node && n.phase == NodePhase::Operational);
            if operational {
                let f = d.command.encode(d.rpdo)?;
                if *n == batch.len() {
                    let sent = *n;
                    *n = 0;
                    self.bus.send_batch(&batch[..sent]).1?;
                }
                batch[*n] = f;
                *n += 1;
            }
        }
        Ok(())
    }

    /// Names of the nodes in the order they were added (drives and others).
    pub fn node_names(&self) -> impl Iterator<Item = (&str, NodeId)> {
        self.nodes.iter().map(|n| (n.name.as_str(), n.node))
    }

    /// Whether `node`'s heartbeat is lost.
    pub fn heartbeat_lost(&self, node: NodeId) -> bool {
        self.monitor.is_lost(node)
    }

    /// Whether the drive index belongs to a node that is on this bus (internal consistency).
    pub fn node_of_drive(&self, i: usize) -> Option<&str> {
        self.nodes
            .iter()
            .find(|n| n.drive == Some(i))
            .map(|n| n.name.as_str())
    }
}

/// Masters of several buses, with drives numbered globally in the order they were added.
#[derive(Debug)]
pub struct Master<B: CanBus> {
    buses: Vec<BusMaster<B>>,
    drives: Vec<(usize, usize)>,
}

impl<B: CanBus> Default for Master<B> {
    fn default() -> Self {
        Self::new()
    }
}

impl<B: CanBus> Master<B> {
    /// No buses yet.
    pub fn new() -> Self {
        Self {
            buses: Vec::new(),
            drives: Vec::new(),
        }
    }

    /// The buses, taking the masters apart (e.g. a test that restarts the master on the same
    /// transports).
    pub fn into_buses(self) -> Vec<B> {
        self.buses.into_iter().map(|b| b.bus).collect()
    }

    /// Adds a bus master; returns its index.
    pub fn add_bus(&mut self, bus: BusMaster<B>) -> usize {
        self.buses.push(bus);
        self.buses.len() - 1
    }

    /// Adds a drive on bus `bus`; returns its global joint index.
    pub fn add_drive(&mut self, bus: usize, spec: DriveSpec) -> Result<usize> {
        let b = self
            .buses
            .get_mut(bus)
            .ok_or_else(|| Error::InvalidConfig {
                key: "bus index".into(),
                value: bus.to_string(),
                reason: "no such bus",
            })?;
        let local = b.add_drive(spec)?;
        self.drives.push((bus, local));
        Ok(self.drives.len() - 1)
    }

    /// Adds a drive described by `description` on bus `bus`
    /// ([`BusMaster::add_described_drive`]); returns its global joint index.
    pub fn add_described_drive(
        &mut self,
        bus: usize,
        spec: DriveSpec,
        description: Option<Arc<DeviceDescription>>,
    ) -> Result<usize> {
        let b = self
            .buses
            .get_mut(bus)
            .ok_or_else(|| Error::InvalidConfig {
                key: "bus index".into(),
                value: bus.to_string(),
                reason: "no such bus",
            })?;
        let local = b.add_described_drive(spec, description)?;
        self.drives.push((bus, local));
        Ok(self.drives.len() - 1)
    }

    /// The bus masters.
    pub fn buses(&self) -> &[BusMaster<B>] {
        &self.buses
    }

    /// The bus masters, mutable.
    pub fn buses_mut(&mut self) -> &mut [BusMaster<B>] {
        &mut self.buses
    }

    /// Number of drives.
    pub fn drive_count(&self) -> usize {
        self.drives.len()
    }

    /// Starts the bring-up on every bus.
    pub fn start(&mut self, now: Instant) -> Result<()> {
        self.buses.iter_mut().try_for_each(|b| b.start(now))
    }

    /// SYNC on every bus.
    pub fn sync(&mut self, now: Instant) -> Result<()> {
        for b in &mut self.buses {
            b.sync(now)?;
        }
        Ok(())
    }

    /// Receive on every bus; `other(bus_index, frame)` gets the frames not consumed.
    pub fn receive(&mut self, now: Instant, other: &mut dyn FnMut(usize, &Frame)) -> Result<()> {
        for (i, b) in self.buses.iter_mut().enumerate() {
            b.receive(now, &mut |f| other(i, f))?;
        }
        Ok(())
    }

    /// Transmit on every bus.
    pub fn transmit(&mut self, now: Instant) -> Result<()> {
        self.buses.iter_mut().try_for_each(|b| b.transmit(now))
    }

    /// Whether every node on every bus is Operational.
    pub fn all_operational(&self) -> bool {
        self.buses.iter().all(BusMaster::all_operational)
    }

    /// Whether every drive is enabled.
    pub fn all_enabled(&self) -> bool {
        self.buses.iter().all(BusMaster::all_enabled)
    }

    /// [`BusMaster::set_defer_resets`] on every bus added so far.
    pub fn set_defer_resets(&mut self, on: bool) {
        self.buses.iter_mut().for_each(|b| b.set_defer_resets(on));
    }

    /// Whether global drive `j`'s reset communication is deferred ([`NodePhase::Deferred`]).
    pub fn is_deferred(&self, j: usize) -> bool {
        self.drives
            .get(j)
            .is_some_and(|&(b, l)| self.buses[b].is_deferred(l))
    }

    /// [`BusMaster::release_deferred`] on every bus.
    pub fn release_deferred(&mut self, now: Instant) -> Result<()> {
        self.buses
            .iter_mut()
            .try_for_each(|b| b.release_deferred(now))
    }

    /// Whether every node on every bus is Operational or deferred
    /// ([`BusMaster::all_operational_or_deferred`]).
    pub fn all_operational_or_deferred(&self) -> bool {
        self.buses
            .iter()
            .all(BusMaster::all_operational_or_deferred)
    }

    /// Enables every drive.
    pub fn enable_all(&mut self) {
        self.buses.iter_mut().for_each(BusMaster::enable_all);
    }

    /// Feedback of global drive `j`.
    pub fn feedback(&self, j: usize) -> Option<(DriveFeedback, bool)> {
        let (b, l) = *self.drives.get(j)?;
        self.buses[b].feedback(l)
    }

    /// What the start-up probe read from global drive `j` (see [`BusMaster::start`]).
    pub fn drive_probe(&self, j: usize) -> Option<DriveProbe> {
        let (b, l) = *self.drives.get(j)?;
        self.buses[b].drive_probe(l)
    }

    /// Drive master of global drive `j`.
    pub fn drive(&self, j: usize) -> Option<&DriveMaster> {
        let (b, l) = *self.drives.get(j)?;
        self.buses[b].drive(l)
    }

    /// Joint position (rad) of global drive `j` from its last feedback.
    pub fn position_rad(&self, j: usize) -> Option<f64> {
        let (fb, _) = self.feedback(j)?;
        Some(self.drive(j)?.position_rad(&fb))
    }

    /// Joint torque (N·m) of global drive `j` from its last feedback's current.
    pub fn torque_nm(&self, j: usize) -> Option<f64> {
        let (fb, _) = self.feedback(j)?;
        Some(self.drive(j)?.torque_nm(&fb))
    }

    /// Sets global drive `j`'s target (rad).
    pub fn set_target_rad(&mut self, j: usize, q: f64) -> Result<()> {
        let (b, l) = *self.drives.get(j).ok_or_else(|| Error::InvalidConfig {
            key: "joint index".into(),
            value: j.to_string(),
            reason: "no such joint",
        })?;
        self.buses[b].set_target_rad(l, q)
    }

    /// The next event of any bus, with the bus index.
    pub fn next_event(&mut self) -> Option<(usize, MasterEvent)> {
        self.buses
            .iter_mut()
            .enumerate()
            .find_map(|(i, b)| b.next_event().map(|e| (i, e)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::MemoryBus;

    fn written(m: &BusMaster<crate::MemoryPort>, i: usize) -> Vec<u16> {
        m.nodes[i]
            .seq
            .ops()
            .iter()
            .filter_map(|op| match op {
                SdoOp::Write { index, .. } => Some(*index),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn only_drives_are_sent_the_communication_cycle_period() {
        let bus = MemoryBus::new("can2");
        let mut m = BusMaster::new(bus.attach(), MasterConfig::default());
        let node = |x| NodeId::new(x).expect("node");
        m.add_drive(DriveSpec {
            joint: "left_j5".into(),
            node: node(5),
            units: JointUnits::default(),
        })
        .expect("drive");
        m.add_node(NodeSpec {
            name: "left_ft".into(),
            node: node(40),
            setup: Vec::new(),
        })
        .expect("sensor");
        let drive = written(&m, 0);
        let sensor = written(&m, 1);
        assert!(
            drive.contains(&0x1017) && drive.contains(&0x1006),
            "{drive:04x?}"
        );
        assert_eq!(
            sensor,
            vec![0x1017],
            "the sensor gets its heartbeat time only"
        );
    }

    #[test]
    fn drives_are_told_the_master_heartbeat_and_their_reaction_and_sensors_are_not() {
        let bus = MemoryBus::new("can3");
        let node = |x| NodeId::new(x).expect("node");
        let cfg = MasterConfig {
            master_heartbeat: Some(MasterHeartbeat {
                node: node(127),
                period: Duration::from_millis(20),
                consumer_time: Duration::from_millis(100),
                abort_connection_option: 3,
                quick_stop_option: 6,
            }),
            ..MasterConfig::default()
        };
        let mut m = BusMaster::new(bus.attach(), cfg);
        m.add_drive(DriveSpec {
            joint: "left_j7".into(),
            node: node(7),
            units: JointUnits::default(),
        })
        .expect("drive");
        m.add_node(NodeSpec {
            name: "left_ft".into(),
            node: node(40),
            setup: Vec::new(),
        })
        .expect("sensor");
        let value = |m: &BusMaster<crate::MemoryPort>, i: usize, index: u16| {
            m.nodes[i].seq.ops().iter().find_map(|op| match op {
                SdoOp::Write { index: x, data, .. } if *x == index => Some(data.clone()),
                _ => None,
            })
        };
        assert_eq!(
            value(&m, 0, 0x1016),
            Some(((127u32 << 16) | 100).to_le_bytes().to_vec())
        );
        assert_eq!(value(&m, 0, 0x6007), Some(3i16.to_le_bytes().to_vec()));
        assert_eq!(value(&m, 0, 0x605A), Some(6i16.to_le_bytes().to_vec()));
        // Before the CSP set-up and its read-backs.
        let order = written(&m, 0);
        let at = |i| order.iter().position(|&x| x == i).expect("written");
        assert!(
            at(0x1016) < at(0x6060) && at(0x605A) < at(0x6060),
            "{order:04x?}"
        );
        assert_eq!(written(&m, 1), vec![0x1017], "the sensor gets none of them");
        // --pace 0.1: both times × 10 (the period at once, the consumer time in the set-up).
        m.set_master_heartbeat(Duration::from_millis(200), Duration::from_millis(1000));
        assert_eq!(
            value(&m, 0, 0x1016),
            Some(((127u32 << 16) | 1000).to_le_bytes().to_vec())
        );
        assert_eq!(
            m.heartbeat.as_ref().map(|h| h.period()),
            Some(Duration::from_millis(200))
        );
        // No heartbeat before start, then one on the first receive.
        let mut spy = bus.attach();
        m.receive(Instant::ZERO, &mut |_| {}).expect("receive");
        assert!(
            spy.try_recv().expect("spy").is_none(),
            "nothing before start"
        );
        m.start(Instant::ZERO).expect("start");
        m.receive(Instant::ZERO, &mut |_| {}).expect("receive");
        let frames: Vec<Frame> = std::iter::from_fn(|| spy.try_recv().ok().flatten())
            .filter_map(|r| r.frame())
            .collect();
        assert!(
            frames
                .iter()
                .any(|f| f.id().raw() == 0x77F && f.data() == [0x05]),
            "{frames:?}"
        );
        // A zero consumer time writes none of the three.
        let mut cfg = m.config().clone();
        if let Some(h) = cfg.master_heartbeat.as_mut() {
            h.consumer_time = Duration::ZERO;
        }
        let mut m = BusMaster::new(bus.attach(), cfg);
        m.add_drive(DriveSpec {
            joint: "left_j7".into(),
            node: node(7),
            units: JointUnits::default(),
        })
        .expect("drive");
        let w = written(&m, 0);
        assert!(!w.contains(&0x1016) && !w.contains(&0x6007) && !w.contains(&0x605A));
    }
}
