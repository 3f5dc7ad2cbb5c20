//! The sensor-profile boundary: everything that differs between F/T sensors on CAN, behind one
//! trait, so the driver's SI chain ([`crate::FtDriver`]) and the daemon's engine never know which
//! sensor is in use.
//!
//! A profile answers, for one sensor:
//!
//! | question                          | [`SensorProtocol`] item                                  |
//! |-----------------------------------|----------------------------------------------------------|
//! | identification and set-up          | [`SensorProtocol::bring_up`]                             |
//! | frames to send every cycle (poll)  | [`SensorProtocol::cyclic_request`] (sent before SYNC)   |
//! | which received frames are mine     | [`SensorProtocol::accept`] (classify + decode, no panic) |
//! | one sample per cycle, or none      | [`SensorProtocol::end_cycle`] (pairs halves, reports)    |
//! | sample counter width               | [`SensorProtocol::counter_modulus`]                      |
//! | bias/tare command on the device     | [`SensorProtocol::bias_command`]                         |
//! | where the calibration comes from   | [`SensorProtocol::calibration_source`]                   |
//! | how liveness is supervised         | [`SensorProtocol::liveness`]                             |
//! | nominal sample period               | [`SensorProtocol::sample_period_cycles`]                 |
//! | bus-load contribution               | [`SensorProtocol::bus_load`]                             |
//!
//! [`Protocol`] is the closed set of implementations the daemon can pick by configuration
//! (enum dispatch: no allocation, no `dyn` on the cyclic path): the clampd CANopen profile
//! ([`CanopenProtocol`], `profile.rs`), an ATI-style plain-CAN sensor ([`crate::ati`]) and a
//! Robotous RFT-style one ([`crate::robotous`]). `docs/ft_sensor.md` says how to add a fourth.

use crate::calibration::Calibration;
use crate::condition::{Condition, Conditions};
use crate::ids::{SensorId, Tpdo};
use crate::profile::{
    FaultFlags, RawCounts, StateFlags, Tpdo1, Tpdo2, classify_cob_id, combine, decode_tpdo1,
    decode_tpdo2, tpdo1_cob_id, tpdo2_cob_id,
};
use can_protocol::busload::CyclicFrame;
use can_protocol::{CanId, Frame};
use core::fmt;

/// Which profile a sensor speaks (configuration key `sensor[i].profile`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ProtocolKind {
    /// The clampd CiA 301 profile (`profile.rs`): NMT, SDO set-up, two synchronous TPDOs.
    Canopen,
    /// ATI-style plain CAN: polled short data at a configured base id.
    Ati,
    /// Robotous RFT-style plain CAN: continuous output on 0x01/0x02, commands on 0x64.
    Robotous,
}

impl ProtocolKind {
    /// The configuration spelling (`"canopen"`, `"ati"`, `"robotous"`).
    pub const fn name(self) -> &'static str {
        match self {
            ProtocolKind::Canopen => "canopen",
            ProtocolKind::Ati => "ati",
            ProtocolKind::Robotous => "robotous",
        }
    }
}

impl fmt::Display for ProtocolKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How a sensor is identified and set up at start-up (never in the cyclic path).
#[derive(Debug, Clone, PartialEq)]
pub enum BringUp {
    /// A CANopen node: NMT reset/start and the SDO sequence of [`crate::setup::setup_ops`]
    /// (identity check, mapping, calibration read-back), supervised by heartbeat; the engine
    /// waits for it to be operational.
    Canopen,
    /// A plain-CAN device: no NMT, no SDO, not waited for at boot. These frames are sent once,
    /// in order, after the CANopen nodes are up; the device is identified by its first
    /// well-formed sample (the engine's start-up waits for a valid wrench from every sensor
    /// and names the one that did not deliver).
    Plain(Vec<Frame>),
}

/// Where the counts → SI conversion comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationSource {
    /// Read from the device at start-up (CANopen: 0x2000, 0x2001, 0x2002 by SDO).
    Device,
    /// From the configuration (counts per force / torque; the device applies its own matrix).
    Configured,
}

/// How the master knows the sensor is alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// CANopen heartbeat (the bus master's consumer) plus fresh sample counters.
    Heartbeat,
    /// Fresh samples only: a sample older than the configured age is a stale fault.
    FreshSamples,
}

/// One sample as the protocol decoded it, before any conversion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProtocolSample {
    /// Counts, bus order (Fx, Fy, Fz, Mx, My, Mz), scaled by the calibration's counts per unit.
    pub counts: RawCounts,
    /// Sample counter, if the protocol has one (modulo [`SensorProtocol::counter_modulus`]).
    pub counter: Option<u16>,
    /// Saturation (bits 0..=5) and device tare/bias flags, in the CANopen profile's layout.
    pub state: StateFlags,
    /// Device fault bits (CANopen profile layout).
    pub faults: FaultFlags,
    /// A vendor status word that is not zero (ATI status, Robotous error byte): the sample is
    /// not used.
    pub vendor_status: Option<u16>,
}

/// The boundary every sensor profile implements. All methods on the cyclic path
/// ([`SensorProtocol::cyclic_request`], [`SensorProtocol::accept`],
/// [`SensorProtocol::has_complete_sample`], [`SensorProtocol::end_cycle`]) are allocation-free
/// and never panic, whatever the payload.
pub trait SensorProtocol {
    /// Which profile this is.
    fn kind(&self) -> ProtocolKind;
    /// Identification and set-up at start-up.
    fn bring_up(&self) -> BringUp;
    /// The frame to send every cycle, before SYNC (a polled protocol's request), if any.
    fn cyclic_request(&self) -> Option<Frame>;
    /// Offers a received frame: `true` if it is one of this sensor's (consumed, even when
    /// malformed: counted and reported at the end of the cycle), `false` otherwise.
    fn accept(&mut self, id: u16, payload: &[u8]) -> bool;
    /// Whether a complete sample arrived since the last [`SensorProtocol::end_cycle`].
    fn has_complete_sample(&self) -> bool;
    /// Ends the cycle: the sample that completed (if any); pushes the protocol's conditions
    /// (missing or malformed frames, mismatched halves) to `out`.
    fn end_cycle(&mut self, sensor: SensorId, out: &mut Conditions) -> Option<ProtocolSample>;
    /// Frames of this sensor refused as malformed since construction.
    fn malformed_frames(&self) -> u64;
    /// Modulus of the sample counter (256 for a u8), `None` if the protocol has none: then
    /// every complete sample counts as new and a frozen device is seen only if it stops sending.
    fn counter_modulus(&self) -> Option<u32>;
    /// The device-side bias (tare) command as a frame, for protocols that have one on the bus
    /// (CANopen uses the SDO of [`crate::setup::device_tare_op`]).
    fn bias_command(&self) -> Option<Frame>;
    /// Where the calibration comes from.
    fn calibration_source(&self) -> CalibrationSource;
    /// How liveness is supervised.
    fn liveness(&self) -> Liveness;
    /// Nominal control cycles per sample (1: a sample every cycle; 5: 200 Hz in a 1 kHz loop).
    fn sample_period_cycles(&self) -> u32;
    /// The CAN ids the sensor sends its samples on (receive filter, collision check).
    fn rx_ids(&self) -> [u16; 2];
    /// The CAN ids the master sends to the sensor (requests, commands); empty for CANopen,
    /// whose ids are the node's predefined connection set.
    fn tx_ids(&self) -> &[u16];
    /// Worst-case frames of one cycle on the bus, both directions, for the bus-load budget.
    fn bus_load(&self) -> Vec<CyclicFrame>;
    /// The start-up identity query: the frames that ask the sensor who it is (sent before
    /// [`SensorProtocol::bring_up`]'s frames), or why the profile has none. Start-up only.
    fn identity_query(&self) -> IdentityQuery {
        IdentityQuery::None("the profile has no identity query")
    }
    /// What the sensor answered to the identity query so far (fields it has not answered are
    /// `None`).
    fn identity(&self) -> Identity {
        Identity::default()
    }
}

/// A sensor's identity field (the vendor's text, at most [`IdText::CAPACITY`] bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum IdentityField {
    /// Model (product) name.
    Model,
    /// Serial number.
    Serial,
    /// Firmware version.
    Firmware,
}

impl IdentityField {
    /// All fields, in query order.
    pub const ALL: [IdentityField; 3] = [Self::Model, Self::Serial, Self::Firmware];

    /// The field's name in the configuration (`expected_<name>`) and in messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::Model => "model",
            Self::Serial => "serial",
            Self::Firmware => "firmware",
        }
    }
}

/// A fixed-size identity text as the sensor sent it (no allocation on receipt): trailing NUL and
/// space bytes are not part of it; bytes that are not printable ASCII show as `?`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdText {
    bytes: [u8; IdText::CAPACITY],
    len: u8,
}

impl IdText {
    /// Longest text a reply carries (Robotous: 15 bytes after the command echo).
    pub const CAPACITY: usize = 15;

    /// The text of `raw` (at most `CAPACITY` bytes are kept).
    pub fn from_bytes(raw: &[u8]) -> Self {
        let mut bytes = [0u8; Self::CAPACITY];
        let n = raw.len().min(Self::CAPACITY);
        for (d, &b) in bytes.iter_mut().zip(&raw[..n]) {
            *d = if b == 0 || b.is_ascii_graphic() || b == b' ' {
                b
            } else {
                b'?'
            };
        }
        let mut len = n;
        while len > 0 && (bytes[len - 1] == 0 || bytes[len - 1] == b' ') {
            len -= 1;
        }
        // Text after an embedded NUL is padding.
        if let Some(z) = bytes[..len].iter().position(|&b| b == 0) {
            len = z;
        }
        IdText {
            bytes,
            len: len as u8,
        }
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        // Only printable ASCII is stored, so this never fails.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

/// What a sensor reported about itself at start-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Identity {
    /// Model name.
    pub model: Option<IdText>,
    /// Serial number.
    pub serial: Option<IdText>,
    /// Firmware version.
    pub firmware: Option<IdText>,
}

impl Identity {
    /// The answered value of `field`.
    pub fn get(&self, field: IdentityField) -> Option<&IdText> {
        match field {
            IdentityField::Model => self.model.as_ref(),
            IdentityField::Serial => self.serial.as_ref(),
            IdentityField::Firmware => self.firmware.as_ref(),
        }
    }

    /// Whether every field has been answered.
    pub fn complete(&self) -> bool {
        IdentityField::ALL.iter().all(|&f| self.get(f).is_some())
    }
}

/// A profile's start-up identity query.
#[derive(Debug, Clone, PartialEq)]
pub enum IdentityQuery {
    /// The frames that ask for every [`IdentityField`] (answers arrive through
    /// [`SensorProtocol::accept`]).
    Frames(Vec<Frame>),
    /// The profile cannot be asked (the reason): the configured identity is a statement the
    /// start-up reports, not a check.
    None(&'static str),
}

/// A frame from a raw 11-bit id and data; `None` if the id or length is invalid (start-up
/// validation keeps ids in range, so the cyclic path never sees `None` for a valid profile).
pub(crate) fn frame(id: u16, data: &[u8]) -> Option<Frame> {
    Frame::new(CanId::new(id)?, data)
}

/// Reads a 16-bit signed value, little- or big-endian.
pub(crate) fn i16_at(b: &[u8], at: usize, big_endian: bool) -> i16 {
    let pair = [b[at], b[at + 1]];
    if big_endian {
        i16::from_be_bytes(pair)
    } else {
        i16::from_le_bytes(pair)
    }
}

/// Writes a 16-bit signed value, little- or big-endian.
pub(crate) fn put_i16(b: &mut [u8], at: usize, v: i16, big_endian: bool) {
    let pair = if big_endian {
        v.to_be_bytes()
    } else {
        v.to_le_bytes()
    };
    b[at] = pair[0];
    b[at + 1] = pair[1];
}

// ---- The clampd CANopen profile as one implementation -----------------------------------------

/// The clampd CANopen profile's master side: pairs TPDO1 and TPDO2 by sample counter.
#[derive(Debug, Clone)]
pub struct CanopenProtocol {
    sensor: SensorId,
    pending1: Option<Tpdo1>,
    pending2: Option<Tpdo2>,
    pair: Option<ProtocolSample>,
    malformed: [Option<usize>; 2],
    malformed_count: u64,
}

impl CanopenProtocol {
    /// The profile for `sensor`'s node.
    pub fn new(sensor: SensorId) -> Self {
        CanopenProtocol {
            sensor,
            pending1: None,
            pending2: None,
            pair: None,
            malformed: [None; 2],
            malformed_count: 0,
        }
    }

    fn pair_of(t1: &Tpdo1, t2: &Tpdo2) -> Option<ProtocolSample> {
        combine(t1, t2).ok().map(|s| ProtocolSample {
            counts: s.counts,
            counter: Some(u16::from(s.counter)),
            state: s.state,
            faults: s.faults,
            vendor_status: None,
        })
    }

    /// Feeds the payload of one of this sensor's TPDOs.
    pub fn on_tpdo(&mut self, pdo: Tpdo, payload: &[u8]) {
        let slot = match pdo {
            Tpdo::First => 0,
            Tpdo::Second => 1,
        };
        let ok = match pdo {
            Tpdo::First => decode_tpdo1(payload).map(|t1| {
                self.pending1 = Some(t1);
                if let Some(s) = self.pending2.and_then(|t2| Self::pair_of(&t1, &t2)) {
                    self.pair = Some(s);
                }
            }),
            Tpdo::Second => decode_tpdo2(payload).map(|t2| {
                self.pending2 = Some(t2);
                if let Some(s) = self.pending1.and_then(|t1| Self::pair_of(&t1, &t2)) {
                    self.pair = Some(s);
                }
            }),
        };
        if ok.is_err() {
            self.malformed[slot] = Some(payload.len());
            self.malformed_count = self.malformed_count.saturating_add(1);
        }
    }
}

impl SensorProtocol for CanopenProtocol {
    fn kind(&self) -> ProtocolKind {
        ProtocolKind::Canopen
    }

    fn bring_up(&self) -> BringUp {
        BringUp::Canopen
    }

    fn cyclic_request(&self) -> Option<Frame> {
        None
    }

    fn accept(&mut self, id: u16, payload: &[u8]) -> bool {
        match classify_cob_id(self.sensor.node, id) {
            Some(pdo) => {
                self.on_tpdo(pdo, payload);
                true
            }
            None => false,
        }
    }

    fn has_complete_sample(&self) -> bool {
        self.pair.is_some()
    }

    fn end_cycle(&mut self, sensor: SensorId, out: &mut Conditions) -> Option<ProtocolSample> {
        for (slot, pdo) in self.malformed.iter_mut().zip([Tpdo::First, Tpdo::Second]) {
            if let Some(len) = slot.take() {
                out.push(Condition::MalformedTpdo { sensor, pdo, len });
            }
        }
        let sample = self.pair.take();
        let (p1, p2) = (self.pending1.take(), self.pending2.take());
        if sample.is_none() {
            match (p1, p2) {
                (Some(a), Some(b)) => out.push(Condition::CounterMismatch {
                    sensor,
                    tpdo1: a.counter,
                    tpdo2: b.counter,
                }),
                (Some(_), None) => out.push(Condition::MissingTpdo {
                    sensor,
                    pdo: Tpdo::Second,
                }),
                (None, Some(_)) => out.push(Condition::MissingTpdo {
                    sensor,
                    pdo: Tpdo::First,
                }),
                (None, None) => {
                    out.push(Condition::MissingTpdo {
                        sensor,
                        pdo: Tpdo::First,
                    });
                    out.push(Condition::MissingTpdo {
                        sensor,
                        pdo: Tpdo::Second,
                    });
                }
            }
        }
        sample
    }

    fn malformed_frames(&self) -> u64 {
        self.malformed_count
    }

    fn counter_modulus(&self) -> Option<u32> {
        Some(256)
    }

    fn bias_command(&self) -> Option<Frame> {
        None
    }

    fn calibration_source(&self) -> CalibrationSource {
        CalibrationSource::Device
    }

    fn liveness(&self) -> Liveness {
        Liveness::Heartbeat
    }

    fn sample_period_cycles(&self) -> u32 {
        1
    }

    fn rx_ids(&self) -> [u16; 2] {
        [
            tpdo1_cob_id(self.sensor.node),
            tpdo2_cob_id(self.sensor.node),
        ]
    }

    fn tx_ids(&self) -> &[u16] {
        &[]
    }

    fn bus_load(&self) -> Vec<CyclicFrame> {
        vec![CyclicFrame::new("TPDO1", 8), CyclicFrame::new("TPDO2", 8)]
    }
    fn identity_query(&self) -> IdentityQuery {
        IdentityQuery::None("identified by its SDO set-up (0x1018:02 product code, WrongDevice)")
    }
}

// ---- The closed set the configuration chooses from --------------------------------------------

/// One of the implemented profiles (enum dispatch over [`SensorProtocol`]).
#[derive(Debug, Clone)]
pub enum Protocol {
    /// The clampd CANopen profile.
    Canopen(CanopenProtocol),
    /// ATI-style plain CAN.
    Ati(crate::ati::AtiProtocol),
    /// Robotous RFT-style plain CAN.
    Robotous(crate::robotous::RobotousProtocol),
}

macro_rules! dispatch {
    ($self:ident, $p:ident => $e:expr) => {
        match $self {
            Protocol::Canopen($p) => $e,
            Protocol::Ati($p) => $e,
            Protocol::Robotous($p) => $e,
        }
    };
}

impl SensorProtocol for Protocol {
    fn kind(&self) -> ProtocolKind {
        dispatch!(self, p => p.kind())
    }
    fn bring_up(&self) -> BringUp {
        dispatch!(self, p => p.bring_up())
    }
    fn cyclic_request(&self) -> Option<Frame> {
        dispatch!(self, p => p.cyclic_request())
    }
    fn accept(&mut self, id: u16, payload: &[u8]) -> bool {
        dispatch!(self, p => p.accept(id, payload))
    }
    fn has_complete_sample(&self) -> bool {
        dispatch!(self, p => p.has_complete_sample())
    }
    fn end_cycle(&mut self, sensor: SensorId, out: &mut Conditions) -> Option<ProtocolSample> {
        dispatch!(self, p => p.end_cycle(sensor, out))
    }
    fn malformed_frames(&self) -> u64 {
        dispatch!(self, p => p.malformed_frames())
    }
    fn counter_modulus(&self) -> Option<u32> {
        dispatch!(self, p => p.counter_modulus())
    }
    fn bias_command(&self) -> Option<Frame> {
        dispatch!(self, p => p.bias_command())
    }
    fn calibration_source(&self) -> CalibrationSource {
        dispatch!(self, p => p.calibration_source())
    }
    fn liveness(&self) -> Liveness {
        dispatch!(self, p => p.liveness())
    }
    fn sample_period_cycles(&self) -> u32 {
        dispatch!(self, p => p.sample_period_cycles())
    }
    fn rx_ids(&self) -> [u16; 2] {
        dispatch!(self, p => p.rx_ids())
    }
    fn tx_ids(&self) -> &[u16] {
        dispatch!(self, p => p.tx_ids())
    }
    fn bus_load(&self) -> Vec<CyclicFrame> {
        dispatch!(self, p => p.bus_load())
    }
    fn identity_query(&self) -> IdentityQuery {
        dispatch!(self, p => p.identity_query())
    }
    fn identity(&self) -> Identity {
        dispatch!(self, p => p.identity())
    }
}

impl Protocol {
    /// The configured calibration of a profile whose scales come from the configuration
    /// ([`CalibrationSource::Configured`]); `None` for CANopen (read from the device).
    pub fn configured_calibration(&self) -> Option<crate::error::Result<Calibration>> {
        match self {
            Protocol::Canopen(_) => None,
            Protocol::Ati(p) => Some(p.calibration()),
            Protocol::Robotous(p) => Some(p.calibration()),
        }
    }
}
