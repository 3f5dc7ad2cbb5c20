//! The device side of CANopen (for the emulator): NMT slave, boot-up and heartbeat producer,
//! SDO server over the object dictionary, PDOs produced on SYNC and RPDOs applied at the next
//! SYNC, EMCY producer.

use crate::counters::{RxCounters, bump};
use crate::emcy::Emcy;
use crate::frame::{CanId, Frame};
use crate::nmt::{NmtCommand, NmtState, decode_nmt, heartbeat_frame};
use crate::node::{CobKind, NodeId, classify, emcy_id, rpdo_id, tpdo_id};
use crate::od::{Access, DataType, Entry, ObjectDictionary, Value};
use crate::pdo::{COB_ID_INVALID, MappedObject, PdoMapping, PdoType, PdoValue};
use crate::sdo::{AbortCode, ObjectAccess, SdoServer, ServerEvent};
use crate::time::Instant;
use std::collections::VecDeque;
use std::time::Duration;

/// Number of RPDOs and TPDOs a device has.
pub const PDO_COUNT: usize = 4;
/// Capacity of the device's transmit queue (frames).
pub const OUTBOX_CAPACITY: usize = 64;

/// Identity and timing of a device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceConfig {
    /// 0x1000 device type (e.g. 0x0002_0192 for a CiA 402 servo drive).
    pub device_type: u32,
    /// 0x1018: vendor id, product code, revision, serial.
    pub identity: [u32; 4],
    /// 0x1008 manufacturer device name.
    pub name: String,
    /// 0x1017 heartbeat producer time, ms (0: off).
    pub heartbeat_ms: u16,
    /// SDO server timeout for segmented transfers.
    pub sdo_timeout: Duration,
}

impl Default for DeviceConfig {
    fn default() -> Self {
        Self {
            device_type: 0,
            identity: [0, 0, 0, 0],
            name: "clampd device".into(),
            heartbeat_ms: 100,
            sdo_timeout: Duration::from_millis(500),
        }
    }
}

/// What happened on a received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceEvent {
    /// A SYNC arrived while Operational (SYNC in other NMT states is ignored): call
    /// [`Device::process_sync`] when the application has updated its inputs (the emulator
    /// steps its physics first).
    Sync,
    /// The NMT state changed.
    NmtChanged {
        /// New state.
        state: NmtState,
    },
    /// NMT reset node (application values restored) or communication reset.
    Reset {
        /// True for reset node (whole dictionary), false for reset communication.
        application: bool,
    },
    /// An SDO download wrote `index:sub`.
    Written {
        /// Index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
    /// An asynchronous RPDO was applied at once (transmission type 254/255).
    RpdoApplied {
        /// RPDO number 1..=4.
        number: u8,
    },
}

#[derive(Debug, Clone, Copy)]
struct PdoRuntime {
    valid: bool,
    cob_id: CanId,
    transmission_type: u8,
    mapping: PdoMapping,
    sync_count: u8,
    event_timer_ms: u16,
}

const NO_PDO: PdoRuntime = PdoRuntime {
    valid: false,
    cob_id: CanId::from_masked(0),
    transmission_type: 0,
    mapping: PdoMapping::empty(),
    sync_count: 0,
    event_timer_ms: 0,
};

fn pdo_type(t: DataType) -> Option<PdoType> {
    Some(match t {
        DataType::U8 | DataType::Boolean => PdoType::U8,
        DataType::I8 => PdoType::I8,
        DataType::U16 => PdoType::U16,
        DataType::I16 => PdoType::I16,
        DataType::U32 => PdoType::U32,
        DataType::I32 => PdoType::I32,
        _ => return None,
    })
}

fn od_to_pdo(v: &Value) -> Option<PdoValue> {
    Some(match *v {
        Value::Bool(b) => PdoValue::U8(u8::from(b)),
        Value::U8(x) => PdoValue::U8(x),
        Value::I8(x) => PdoValue::I8(x),
        Value::U16(x) => PdoValue::U16(x),
        Value::I16(x) => PdoValue::I16(x),
        Value::U32(x) => PdoValue::U32(x),
        Value::I32(x) => PdoValue::I32(x),
        _ => return None,
    })
}

fn pdo_to_od(v: PdoValue, like: &Value) -> Value {
    match (v, like) {
        (PdoValue::U8(x), Value::Bool(_)) => Value::Bool(x != 0),
        (PdoValue::U8(x), _) => Value::U8(x),
        (PdoValue::I8(x), _) => Value::I8(x),
        (PdoValue::U16(x), _) => Value::U16(x),
        (PdoValue::I16(x), _) => Value::I16(x),
        (PdoValue::U32(x), _) => Value::U32(x),
        (PdoValue::I32(x), _) => Value::I32(x),
    }
}

/// A CANopen device (NMT slave) with its object dictionary.
#[derive(Debug, Clone)]
pub struct Device {
    node: NodeId,
    config: DeviceConfig,
    od: ObjectDictionary,
    defaults: ObjectDictionary,
    nmt: NmtState,
    sdo: SdoServer,
    tpdo: [PdoRuntime; PDO_COUNT],
    rpdo: [PdoRuntime; PDO_COUNT],
    pending_rpdo: [Option<Frame>; PDO_COUNT],
    last_heartbeat: Option<Instant>,
    last_event_tx: [Option<Instant>; PDO_COUNT],
    outbox: VecDeque<Frame>,
    dropped_tx: u64,
    counters: RxCounters,
    booted: bool,
}

/// Wraps the dictionary with the PDO configuration rules of CiA 301 for SDO writes.
struct PdoRules<'a> {
    od: &'a mut ObjectDictionary,
}

impl PdoRules<'_> {
    fn pdo_of(index: u16) -> Option<(bool, u16)> {
        // (is mapping parameter, communication parameter index)
        match index {
            0x1400..=0x1403 | 0x1800..=0x1803 => Some((false, index)),
            0x1600..=0x1603 => Some((true, index - 0x200)),
            0x1A00..=0x1A03 => Some((true, index - 0x200)),
            _ => None,
        }
    }

    fn pdo_valid(&self, comm: u16) -> bool {
        self.od
            .get_u32(comm, 1)
            .is_some_and(|c| c & COB_ID_INVALID == 0)
    }

    fn check_entry(&self, v: u32) -> Result<Option<PdoType>, AbortCode> {
        if v == 0 {
            return Ok(None);
        }
        let (index, sub, bits) = MappedObject::parse_entry(v);
        let e = match self.od.entry(index, sub) {
            Some(e) => e,
            None if self.od.has_object(index) => return Err(AbortCode::NO_SUBINDEX),
            None => return Err(AbortCode::NO_OBJECT),
        };
        let ty = pdo_type(e.value.data_type()).ok_or(AbortCode::NOT_MAPPABLE)?;
        if !e.pdo_mappable {
            return Err(AbortCode::NOT_MAPPABLE);
        }
        if ty.bits() != bits {
            return Err(AbortCode::PARAMETER_INCOMPATIBLE);
        }
        Ok(Some(ty))
    }
}

impl ObjectAccess for PdoRules<'_> {
    fn read(&mut self, index: u16, sub: u8, out: &mut Vec<u8>) -> Result<(), AbortCode> {
        self.od.sdo_read(index, sub, out)
    }

    fn check_write(&self, index: u16, sub: u8) -> Result<(), AbortCode> {
        self.od.sdo_check_write(index, sub)
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        self.od.sdo_check_write(index, sub)?;
        if let Some((is_map, comm)) = Self::pdo_of(index) {
            let valid = self.pdo_valid(comm);
            if is_map {
                // Mapping may only change while the PDO is invalid (bit 31 of its COB-ID).
                if valid {
                    return Err(AbortCode::DEVICE_STATE);
                }
                let v = match Value::from_bytes(DataType::U32, data) {
                    Ok(Value::U32(v)) => Some(v),
                    _ => None,
                };
                if sub == 0 {
                    let [n] = data else {
                        return Err(if data.is_empty() {
                            AbortCode::LENGTH_TOO_LOW
                        } else {
                            AbortCode::LENGTH_TOO_HIGH
                        });
                    };
                    if usize::from(*n) > crate::pdo::MAX_MAPPED {
                        return Err(AbortCode::VALUE_TOO_HIGH);
                    }
                    let mut bytes = 0usize;
                    for s in 1..=*n {
                        let e = self.od.get_u32(index, s).unwrap_or(0);
                        match self.check_entry(e)? {
                            Some(t) => bytes += t.bytes(),
                            None => return Err(AbortCode::PARAMETER_INCOMPATIBLE),
                        }
                    }
                    if bytes > 8 {
                        return Err(AbortCode::PDO_TOO_LONG);
                    }
                } else if let Some(v) = v {
                    if self.od.get_u8(index, 0).unwrap_or(0) != 0 {
                        // Entries change only while the count is 0.
                        return Err(AbortCode::DEVICE_STATE);
                    }
                    self.check_entry(v)?;
                }
            } else if sub == 1 {
                if let Ok(Value::U32(new)) = Value::from_bytes(DataType::U32, data) {
                    let old = self.od.get_u32(comm, 1).unwrap_or(COB_ID_INVALID);
                    if new & 0x2000_0000 != 0 || (new & 0x1FFF_F800) != 0 {
                        return Err(AbortCode::INVALID_VALUE);
                    }
                    // A valid PDO's COB-ID may only change via the invalid state.
                    if valid && new & COB_ID_INVALID == 0 && (new & 0x7FF) != (old & 0x7FF) {
                        return Err(AbortCode::INVALID_VALUE);
                    }
                }
            } else if sub == 2 && valid {
                // Transmission type may change at any time here.
            }
        }
        self.od.sdo_write(index, sub, data)
    }
}

impl Device {
    /// A device for `node` with the standard CiA 301 entries; the PDOs start invalid with empty
    /// mappings (add application objects with [`od_mut`](Self::od_mut), set power-on PDO
    /// defaults with [`set_default_pdo`](Self::set_default_pdo), then [`start`](Self::start)).
    pub fn new(node: NodeId, config: DeviceConfig) -> Self {
        let mut od = ObjectDictionary::new();
        od.insert(0x1000, 0, Entry::constant(Value::U32(config.device_type)));
        od.insert(0x1001, 0, Entry::ro(Value::U8(0)).mappable());
        od.insert(0x1005, 0, Entry::rw(Value::U32(0x80)));
        od.insert(0x1006, 0, Entry::rw(Value::U32(0)));
        od.insert(0x1008, 0, Entry::constant(Value::Str(config.name.clone())));
        od.insert(
            0x1014,
            0,
            Entry::ro(Value::U32(u32::from(emcy_id(node).raw()))),
        );
        od.insert(0x1017, 0, Entry::rw(Value::U16(config.heartbeat_ms)));
        od.insert(0x1018, 0, Entry::constant(Value::U8(4)));
        for (i, v) in config.identity.iter().enumerate() {
            od.insert(0x1018, i as u8 + 1, Entry::constant(Value::U32(*v)));
        }
        for n in 0..PDO_COUNT as u16 {
            for (comm, map, id) in [
                (0x1400 + n, 0x1600 + n, rpdo_id(n as u8 + 1, node)),
                (0x1800 + n, 0x1A00 + n, tpdo_id(n as u8 + 1, node)),
            ] {
                od.insert(comm, 0, Entry::constant(Value::U8(5)));
                od.insert(
                    comm,
                    1,
                    Entry::rw(Value::U32(u32::from(id.raw()) | COB_ID_INVALID)),
                );
                od.insert(comm, 2, Entry::rw(Value::U8(1)));
                // Inhibit time (100 µs units) and event timer (ms): sub 3 and 5 (CiA 301).
                od.insert(comm, 3, Entry::rw(Value::U16(0)));
                od.insert(comm, 5, Entry::rw(Value::U16(0)));
                od.insert(map, 0, Entry::rw(Value::U8(0)));
                for s in 1..=8 {
                    od.insert(map, s, Entry::rw(Value::U32(0)));
                }
            }
        }
        let sdo = SdoServer::new(node, config.sdo_timeout);
        Self {
            node,
            config,
            defaults: od.clone(),
            od,
            nmt: NmtState::BootUp,
            sdo,
            tpdo: [NO_PDO; PDO_COUNT],
            rpdo: [NO_PDO; PDO_COUNT],
            pending_rpdo: [None; PDO_COUNT],
            last_heartbeat: None,
            last_event_tx: [None; PDO_COUNT],
            outbox: VecDeque::with_capacity(OUTBOX_CAPACITY),
            dropped_tx: 0,
            counters: RxCounters::default(),
            booted: false,
        }
    }

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The configuration.
    pub fn config(&self) -> &DeviceConfig {
        &self.config
    }

    /// The object dictionary.
    pub fn od(&self) -> &ObjectDictionary {
        &self.od
    }

    /// The object dictionary, for the application. Call
    /// [`mark_defaults`](Self::mark_defaults) after building it so NMT resets restore it.
    pub fn od_mut(&mut self) -> &mut ObjectDictionary {
        &mut self.od
    }

    /// Records the current dictionary as the power-on values restored by NMT resets.
    pub fn mark_defaults(&mut self) {
        self.defaults = self.od.clone();
        self.rebuild_pdos();
    }

    /// Sets a PDO's power-on configuration directly in the dictionary (valid, transmission type
    /// `tt`, the given mapping) and records the dictionary as defaults. `number` is 1..=4.
    pub fn set_default_pdo(
        &mut self,
        direction: crate::pdo::PdoDirection,
        number: u16,
        tt: u8,
        mapping: &PdoMapping,
    ) {
        let n = number.clamp(1, PDO_COUNT as u16);
        let comm = direction.comm_index(n);
        let map = direction.mapping_index(n);
        let id = match direction {
            crate::pdo::PdoDirection::Tpdo => tpdo_id(n as u8, self.node),
            crate::pdo::PdoDirection::Rpdo => rpdo_id(n as u8, self.node),
        };
        let _ = self.od.set(comm, 1, Value::U32(u32::from(id.raw())));
        let _ = self.od.set(comm, 2, Value::U8(tt));
        for s in 1..=8u8 {
            let v = mapping
                .objects()
                .get(usize::from(s) - 1)
                .map_or(0, |o| o.entry());
            let _ = self.od.set(map, s, Value::U32(v));
        }
        let _ = self
            .od
            .set(map, 0, Value::U8(mapping.objects().len() as u8));
        self.mark_defaults();
    }

    /// The NMT state.
    pub fn nmt_state(&self) -> NmtState {
        self.nmt
    }

    /// Counters of frames that did not fit.
    pub fn counters(&self) -> RxCounters {
        let mut c = self.counters;
        let s = self.sdo.counters();
        c.malformed_sdo = c.malformed_sdo.saturating_add(s.malformed_sdo);
        c
    }

    /// Frames dropped because the transmit queue was full.
    pub fn dropped_tx(&self) -> u64 {
        self.dropped_tx
    }

    fn queue(&mut self, f: Frame) {
        if self.outbox.len() >= OUTBOX_CAPACITY {
            self.dropped_tx += 1;
        } else {
            self.outbox.push_back(f);
        }
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.outbox.pop_front()
    }

    /// Boot: sends the boot-up message and enters Pre-operational.
    pub fn start(&mut self, now: Instant) {
        self.booted = true;
        self.nmt = NmtState::PreOperational;
        self.pending_rpdo = [None; PDO_COUNT];
        self.rebuild_pdos();
        self.queue(heartbeat_frame(self.node, NmtState::BootUp));
        self.last_heartbeat = Some(now);
    }

    fn reset(&mut self, application: bool, now: Instant) {
        if application {
            self.od = self.defaults.clone();
        } else {
            let comm: Vec<((u16, u8), Entry)> = self
                .defaults
                .iter()
                .filter(|((i, _), _)| (0x1000..0x2000).contains(i))
                .map(|(k, e)| (k, e.clone()))
                .collect();
            for ((i, s), e) in comm {
                self.od.insert(i, s, e);
            }
        }
        self.start(now);
    }

    /// Rebuilds the runtime PDO tables from the dictionary (after configuration writes).
    fn rebuild_pdos(&mut self) {
        for n in 0..PDO_COUNT {
            for (tx, comm, map) in [
                (true, 0x1800 + n as u16, 0x1A00 + n as u16),
                (false, 0x1400 + n as u16, 0x1600 + n as u16),
            ] {
                let rt = self.runtime_of(comm, map);
                if tx {
                    self.tpdo[n] = rt;
                } else {
                    self.rpdo[n] = rt;
                }
            }
        }
    }

    fn runtime_of(&self, comm: u16, map: u16) -> PdoRuntime {
        let cob = self.od.get_u32(comm, 1).unwrap_or(COB_ID_INVALID);
        let tt = self.od.get_u8(comm, 2).unwrap_or(0);
        let count = self.od.get_u8(map, 0).unwrap_or(0).min(8);
        let mut objs = [MappedObject::new(0, 0, PdoType::U8); 8];
        let mut ok = true;
        for s in 1..=count {
            let e = self.od.get_u32(map, s).unwrap_or(0);
            let (index, sub, bits) = MappedObject::parse_entry(e);
            let ty = self
                .od
                .entry(index, sub)
                .and_then(|en| pdo_type(en.value.data_type()));
            match ty {
                Some(t) if t.bits() == bits => {
                    objs[usize::from(s) - 1] = MappedObject::new(index, sub, t)
                }
                _ => ok = false,
            }
        }
        let mapping = PdoMapping::new(&objs[..usize::from(count)]);
        match (ok, mapping, CanId::new((cob & 0x7FF) as u16)) {
            (true, Ok(mapping), Some(cob_id)) => PdoRuntime {
                valid: cob & COB_ID_INVALID == 0,
                cob_id,
                transmission_type: tt,
                mapping,
                sync_count: 0,
                event_timer_ms: self.od.get_u16(comm, 5).unwrap_or(0),
            },
            _ => NO_PDO,
        }
    }

    /// Processes a received frame.
    pub fn on_frame(&mut self, frame: &Frame, now: Instant) -> Option<DeviceEvent> {
        if !self.booted {
            return None;
        }
        match classify(frame.id()) {
            CobKind::Nmt => {
                let Some((cmd, target)) = decode_nmt(frame) else {
                    bump(&mut self.counters.malformed_nmt);
                    return None;
                };
                if target != 0 && target != self.node.raw() {
                    return None;
                }
                let new = match cmd {
                    NmtCommand::Start => NmtState::Operational,
                    NmtCommand::Stop => NmtState::Stopped,
                    NmtCommand::EnterPreOperational => NmtState::PreOperational,
                    NmtCommand::ResetNode => {
                        self.reset(true, now);
                        return Some(DeviceEvent::Reset { application: true });
                    }
                    NmtCommand::ResetCommunication => {
                        self.reset(false, now);
                        return Some(DeviceEvent::Reset { application: false });
                    }
                };
                if new == self.nmt {
                    return None;
                }
                self.nmt = new;
                if new != NmtState::Operational {
                    self.pending_rpdo = [None; PDO_COUNT];
                }
                Some(DeviceEvent::NmtChanged { state: new })
            }
            CobKind::Sync => {
                if frame.dlc() > 1 {
                    bump(&mut self.counters.malformed_sync);
                    return None;
                }
                // Only Operational nodes take part in the synchronous exchange.
                (self.nmt == NmtState::Operational).then_some(DeviceEvent::Sync)
            }
            CobKind::SdoRequest(n) if n == self.node => {
                if self.nmt == NmtState::Stopped {
                    return None;
                }
                let mut rules = PdoRules { od: &mut self.od };
                let ev = self.sdo.on_frame(frame, &mut rules, now);
                if let Some(f) = self.sdo.poll_transmit() {
                    self.queue(f);
                }
                match ev {
                    Some(ServerEvent::Written { index, sub }) => {
                        if (0x1400..0x1C00).contains(&index) {
                            self.rebuild_pdos();
                        }
                        Some(DeviceEvent::Written { index, sub })
                    }
                    _ => None,
                }
            }
            _ => self.on_maybe_rpdo(frame),
        }
    }

    fn on_maybe_rpdo(&mut self, frame: &Frame) -> Option<DeviceEvent> {
        let slot = self
            .rpdo
            .iter()
            .position(|r| r.valid && r.cob_id == frame.id())?;
        if self.nmt != NmtState::Operational {
            return None;
        }
        let rt = self.rpdo[slot];
        if frame.dlc() < rt.mapping.byte_len() {
            bump(&mut self.counters.malformed_pdo);
            // CiA 301: PDO not processed due to length error.
            self.emcy(0x8210, [0; 5]);
            return None;
        }
        if rt.transmission_type >= 0xFE {
            self.apply_rpdo(slot, frame);
            return Some(DeviceEvent::RpdoApplied {
                number: slot as u8 + 1,
            });
        }
        self.pending_rpdo[slot] = Some(*frame);
        None
    }

    fn apply_rpdo(&mut self, slot: usize, frame: &Frame) {
        let rt = self.rpdo[slot];
        let n = rt.mapping.byte_len();
        let mut vals = [PdoValue::U8(0); 8];
        let data = &frame.data()[..n.min(frame.dlc())];
        if rt.mapping.decode(frame.id(), data, &mut vals).is_err() {
            bump(&mut self.counters.malformed_pdo);
            return;
        }
        for (o, v) in rt.mapping.objects().iter().zip(vals) {
            if let Some(like) = self.od.get(o.index, o.sub) {
                let nv = pdo_to_od(v, like);
                let _ = self.od.set(o.index, o.sub, nv);
            }
        }
    }

    /// Processes a SYNC (Operational only): transmits the synchronous TPDOs from the current
    /// dictionary values, then applies the RPDOs received before this SYNC. The emulator calls
    /// it after updating the inputs for this cycle.
    pub fn process_sync(&mut self) {
        if self.nmt != NmtState::Operational {
            return;
        }
        for n in 0..PDO_COUNT {
            let rt = self.tpdo[n];
            if !rt.valid || rt.transmission_type == 0 || rt.transmission_type > 240 {
                continue;
            }
            let c = rt.sync_count.saturating_add(1);
            if c < rt.transmission_type {
                self.tpdo[n].sync_count = c;
                continue;
            }
            self.tpdo[n].sync_count = 0;
            if let Some(f) = self.encode_tpdo(n) {
                self.queue(f);
            }
        }
        for slot in 0..PDO_COUNT {
            if let Some(f) = self.pending_rpdo[slot].take() {
                self.apply_rpdo(slot, &f);
            }
        }
    }

    fn encode_tpdo(&self, n: usize) -> Option<Frame> {
        let rt = self.tpdo[n];
        let mut vals = [PdoValue::U8(0); 8];
        let objs = rt.mapping.objects();
        for (o, slot) in objs.iter().zip(vals.iter_mut()) {
            *slot = od_to_pdo(self.od.get(o.index, o.sub)?)?;
        }
        rt.mapping.encode(rt.cob_id, &vals[..objs.len()]).ok()
    }

    /// Event-driven TPDOs (transmission type 254/255) with an event timer (sub 5, ms) are sent
    /// every event-timer period while Operational.
    fn event_driven_tpdos(&mut self, now: Instant) {
        if self.nmt != NmtState::Operational {
            self.last_event_tx = [None; PDO_COUNT];
            return;
        }
        for n in 0..PDO_COUNT {
            let rt = self.tpdo[n];
            if !rt.valid || rt.transmission_type < 0xFE || rt.event_timer_ms == 0 {
                continue;
            }
            let period = Duration::from_millis(u64::from(rt.event_timer_ms));
            let due = self.last_event_tx[n].is_none_or(|t| now >= t + period);
            if due {
                self.last_event_tx[n] = Some(now);
                if let Some(f) = self.encode_tpdo(n) {
                    self.queue(f);
                }
            }
        }
    }

    /// Sends TPDO `number` (1..=4) now, whatever its transmission type (event-driven PDOs).
    pub fn transmit_tpdo(&mut self, number: u8) {
        let n = usize::from(number.clamp(1, 4)) - 1;
        if self.nmt == NmtState::Operational
            && self.tpdo[n].valid
            && let Some(f) = self.encode_tpdo(n)
        {
            self.queue(f);
        }
    }

    /// Sends an EMCY with `code` and manufacturer bytes; sets the error register 0x1001 (bit 0
    /// generic error, cleared by code 0).
    pub fn emcy(&mut self, code: u16, manufacturer: [u8; 5]) {
        let reg = if code == 0 { 0 } else { 0x01 };
        let _ = self.od.set(0x1001, 0, Value::U8(reg));
        let e = Emcy {
            node: self.node,
            error_code: code,
            error_register: reg,
            manufacturer,
        };
        self.queue(e.to_frame());
    }

    /// Produces the heartbeat when due and times out stalled SDO transfers.
    pub fn poll(&mut self, now: Instant) {
        if !self.booted {
            return;
        }
        if self.sdo.poll(now).is_some()
            && let Some(f) = self.sdo.poll_transmit()
        {
            self.queue(f);
        }
        self.event_driven_tpdos(now);
        let period = self.od.get_u16(0x1017, 0).unwrap_or(0);
        if period == 0 {
            return;
        }
        let due = self
            .last_heartbeat
            .map_or(now, |t| t + Duration::from_millis(u64::from(period)));
        if now >= due {
            self.last_heartbeat = Some(now);
            self.queue(heartbeat_frame(self.node, self.nmt));
        }
    }

    /// Whether an entry is writable over SDO (for tests and the emulator's fault injection).
    pub fn is_writable(&self, index: u16, sub: u8) -> bool {
        self.od
            .entry(index, sub)
            .is_some_and(|e| matches!(e.access, Access::Rw | Access::Wo))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nmt::nmt_frame;
    use crate::pdo::PdoDirection;
    use crate::sync::sync_frame;

    fn dev() -> Device {
        let node = NodeId::new(9).unwrap();
        let mut d = Device::new(node, DeviceConfig::default());
        d.od_mut()
            .insert(0x2000, 0, Entry::rw(Value::U16(0x1234)).mappable());
        d.od_mut()
            .insert(0x2001, 0, Entry::rw(Value::I32(0)).mappable());
        let m = PdoMapping::new(&[MappedObject::new(0x2000, 0, PdoType::U16)]).unwrap();
        d.set_default_pdo(PdoDirection::Tpdo, 1, 0xFE, &m);
        let r = PdoMapping::new(&[MappedObject::new(0x2001, 0, PdoType::I32)]).unwrap();
        d.set_default_pdo(PdoDirection::Rpdo, 1, 1, &r);
        d.start(Instant::ZERO);
        d.on_frame(&nmt_frame(NmtCommand::Start, None), Instant::ZERO);
        while d.poll_transmit().is_some() {}
        d
    }

    fn drain(d: &mut Device) -> Vec<Frame> {
        std::iter::from_fn(|| d.poll_transmit()).collect()
    }

    #[test]
    fn event_driven_tpdo_is_sent_every_event_timer_period() {
        let mut d = dev();
        let _ = d.od_mut().set(0x1800, 5, Value::U16(10));
        d.rebuild_pdos();
        let mut sent = 0;
        for t in 0..=50 {
            d.poll(Instant::from_millis(t));
            sent += drain(&mut d)
                .iter()
                .filter(|f| f.id() == tpdo_id(1, d.node()))
                .count();
        }
        // At 0, 10, 20, 30, 40, 50 ms.
        assert_eq!(sent, 6);
    }

    #[test]
    fn synchronous_rpdo_takes_effect_at_the_next_sync_not_on_receipt() {
        let mut d = dev();
        let f = Frame::new(rpdo_id(1, d.node()), &(-5i32).to_le_bytes()).unwrap();
        d.on_frame(&f, Instant::ZERO);
        assert_eq!(d.od().get_i32(0x2001, 0), Some(0));
        assert_eq!(
            d.on_frame(&sync_frame(), Instant::ZERO),
            Some(DeviceEvent::Sync)
        );
        d.process_sync();
        assert_eq!(d.od().get_i32(0x2001, 0), Some(-5));
    }

    #[test]
    fn short_rpdo_is_not_applied_and_raises_emcy_8210() {
        let mut d = dev();
        let f = Frame::new(rpdo_id(1, d.node()), &[1, 2]).unwrap();
        d.on_frame(&f, Instant::ZERO);
        d.process_sync();
        assert_eq!(d.od().get_i32(0x2001, 0), Some(0));
        let out = drain(&mut d);
        let mut c = RxCounters::default();
        let e = out.iter().find_map(|f| Emcy::decode(f, &mut c)).unwrap();
        assert_eq!(e.error_code, 0x8210);
        assert_eq!(d.counters().malformed_pdo, 1);
    }

    #[test]
    fn reset_communication_restores_pdo_parameters_and_boots_again() {
        let mut d = dev();
        let _ = d.od_mut().set(0x1800, 1, Value::U32(0x8000_0189));
        d.on_frame(
            &nmt_frame(NmtCommand::ResetCommunication, Some(d.node())),
            Instant::ZERO,
        );
        assert_eq!(d.od().get_u32(0x1800, 1), Some(0x189));
        assert_eq!(d.nmt_state(), NmtState::PreOperational);
        let out = drain(&mut d);
        assert_eq!(out, vec![heartbeat_frame(d.node(), NmtState::BootUp)]);
    }

    #[test]
    fn stopped_nodes_ignore_sdo_and_pdos_but_keep_their_heartbeat() {
        let mut d = dev();
        d.on_frame(&nmt_frame(NmtCommand::Stop, None), Instant::ZERO);
        let req = Frame::new(
            crate::node::sdo_rx_id(d.node()),
            &[0x40, 0, 0x10, 0, 0, 0, 0, 0],
        )
        .unwrap();
        d.on_frame(&req, Instant::ZERO);
        assert_eq!(d.on_frame(&sync_frame(), Instant::ZERO), None);
        assert!(drain(&mut d).is_empty());
        d.poll(Instant::from_millis(100));
        assert_eq!(
            drain(&mut d),
            vec![heartbeat_frame(d.node(), NmtState::Stopped)]
        );
    }
}
