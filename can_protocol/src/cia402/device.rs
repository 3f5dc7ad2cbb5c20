//! A CiA 402 drive as a CANopen device: [`Device`] with the 402 objects plus [`Cia402Drive`],
//! and the hooks the emulator calls each cycle.

use super::drive::{AbortConnection, Cia402Drive, DEFAULT_QUICK_STOP_OPTION};
use super::{DriveState, MODE_CSP, obj};
use crate::device::{Device, DeviceConfig, DeviceEvent};
use crate::frame::Frame;
use crate::node::NodeId;
use crate::od::{Entry, Value};
use crate::pdo::{MappedObject, PdoDirection, PdoMapping, PdoType};
use crate::time::Instant;
use std::time::Duration;

/// 0x1016 consumer heartbeat time (sub 1: node id << 16 | time in ms).
const CONSUMER_HEARTBEAT: u16 = crate::master::CONSUMER_HEARTBEAT_TIME;
/// EMCY error code of a heartbeat consumer timeout (CiA 301: life guard or heartbeat error).
pub const EMCY_HEARTBEAT_LOST: u16 = 0x8130;

/// 0x1000 device type of a CiA 402 servo drive.
pub const DEVICE_TYPE_SERVO: u32 = 0x0002_0192;

/// A CiA 402 drive device.
///
/// Cycle protocol (lockstep): on [`DeviceEvent::Sync`] the emulator steps its physics with
/// [`target_position`](Self::target_position) / [`operation_enabled`](Self::operation_enabled)
/// active since the previous SYNC, writes [`set_position_actual`](Self::set_position_actual) and
/// [`set_current_actual`](Self::set_current_actual), then calls
/// [`process_sync`](Self::process_sync): the TPDOs go out with those values, the RPDOs received
/// before this SYNC are applied, and the drive state machine runs on the new controlword.
///
/// Outside the cycle, as CiA 402 allows: at boot-up (and NMT reset node) the drive completes its
/// self-test and shows Switch on disabled at once (transition 1, no SYNC needed), and a
/// controlword written by SDO (Pre-operational or Operational) runs the state machine on
/// receipt, so 0x6041 read right after shows the new state. An asynchronous RPDO (types
/// 254/255) carrying the controlword is applied on receipt too; a synchronous one at the SYNC.
///
/// Power-on PDO defaults are deliberately not the compact cyclic mapping (TPDO1 = statusword,
/// RPDO1 = controlword), so the master's remapping is exercised.
#[derive(Debug, Clone)]
pub struct DriveDevice {
    dev: Device,
    drive: Cia402Drive,
    /// When the consumed node's last heartbeat arrived (`None`: not armed — the consumer starts
    /// with the first heartbeat after 0x1016 is written, CiA 301).
    consumer_last: Option<Instant>,
    /// Consumer timeouts so far.
    heartbeat_losses: u64,
    /// Of these, the ones that changed the drive's state (0x6007 in Operation enabled).
    connection_aborts: u64,
}

impl DriveDevice {
    /// A drive on `node` with rated current `rated_current_ma` (0x6075).
    pub fn new(node: NodeId, config: DeviceConfig, rated_current_ma: u32) -> Self {
        let config = DeviceConfig {
            device_type: DEVICE_TYPE_SERVO,
            ..config
        };
        let mut dev = Device::new(node, config);
        let od = dev.od_mut();
        od.insert(obj::CONTROLWORD, 0, Entry::rw(Value::U16(0)).mappable());
        od.insert(obj::STATUSWORD, 0, Entry::ro(Value::U16(0)).mappable());
        // 0x605A: every CiA 402-2 code 0..=8 (0: disable drive function; 1–4: slow down, then
        // Switch on disabled; 5–8: slow down, then stay in Quick stop active); manufacturer
        // codes (< 0) and others abort with 0x06090030.
        od.insert(
            obj::QUICK_STOP_OPTION,
            0,
            Entry::rw(Value::I16(DEFAULT_QUICK_STOP_OPTION))
                .with_allowed(&[0, 1, 2, 3, 4, 5, 6, 7, 8]),
        );
        // 0x6007: 0 no action, 1 fault, 2 disable voltage, 3 quick stop (CiA 402-2; 1 is the
        // profile's default). Other values abort with 0x06090030.
        od.insert(
            obj::ABORT_CONNECTION_OPTION,
            0,
            Entry::rw(Value::I16(1)).with_allowed(&[0, 1, 2, 3]),
        );
        // 0x1016: one consumer entry (node id << 16 | time in ms, 0 = off). Bits 24..31 are
        // reserved and node ids are 1..=127: anything above 0x007F_FFFF aborts 0x06090031.
        od.insert(CONSUMER_HEARTBEAT, 0, Entry::constant(Value::U8(1)));
        od.insert(
            CONSUMER_HEARTBEAT,
            1,
            Entry::rw(Value::U32(0)).with_range(0, 0x007F_FFFF),
        );
        od.insert(
            obj::MODES_OF_OPERATION,
            0,
            // 0x6502 lists CSP only: no mode (0) and CSP (8) are the values it accepts
            // (a third-party master writing profile position got no abort before, issue 22).
            Entry::rw(Value::I8(0))
                .mappable()
                .with_allowed(&[0, MODE_CSP as i64]),
        );
        od.insert(
            obj::MODES_OF_OPERATION_DISPLAY,
            0,
            Entry::ro(Value::I8(0)).mappable(),
        );
        od.insert(obj::POSITION_DEMAND, 0, Entry::ro(Value::I32(0)).mappable());
        od.insert(obj::POSITION_ACTUAL, 0, Entry::ro(Value::I32(0)).mappable());
        od.insert(obj::VELOCITY_ACTUAL, 0, Entry::ro(Value::I32(0)).mappable());
        od.insert(
            obj::RATED_CURRENT,
            0,
            Entry::rw(Value::U32(rated_current_ma)).with_range(1, i64::from(u32::MAX)),
        );
        od.insert(obj::RATED_TORQUE, 0, Entry::rw(Value::U32(1000)));
        od.insert(obj::TORQUE_ACTUAL, 0, Entry::ro(Value::I16(0)).mappable());
        od.insert(obj::CURRENT_ACTUAL, 0, Entry::ro(Value::I16(0)).mappable());
        od.insert(obj::TARGET_POSITION, 0, Entry::rw(Value::I32(0)).mappable());
        od.insert(obj::INTERPOLATION_PERIOD, 0, Entry::constant(Value::U8(2)));
        od.insert(obj::INTERPOLATION_PERIOD, 1, Entry::rw(Value::U8(1)));
        od.insert(
            obj::INTERPOLATION_PERIOD,
            2,
            Entry::rw(Value::I8(-3)).with_range(-6, 0),
        );
        // Bit 7: cyclic synchronous position supported.
        od.insert(obj::SUPPORTED_MODES, 0, Entry::ro(Value::U32(1 << 7)));
        let sw_only = PdoMapping::new(&[MappedObject::new(obj::STATUSWORD, 0, PdoType::U16)])
            .unwrap_or(PdoMapping::empty());
        let cw_only = PdoMapping::new(&[MappedObject::new(obj::CONTROLWORD, 0, PdoType::U16)])
            .unwrap_or(PdoMapping::empty());
        dev.set_default_pdo(PdoDirection::Tpdo, 1, 0xFF, &sw_only);
        dev.set_default_pdo(PdoDirection::Rpdo, 1, 0xFF, &cw_only);
        let drive = Cia402Drive::new();
        let mut d = Self {
            dev,
            drive,
            consumer_last: None,
            heartbeat_losses: 0,
            connection_aborts: 0,
        };
        d.sync_statusword();
        d.dev.mark_defaults();
        d
    }

    /// The CANopen device (object dictionary, NMT, ...).
    pub fn device(&self) -> &Device {
        &self.dev
    }

    /// Mutable access to the CANopen device.
    pub fn device_mut(&mut self) -> &mut Device {
        &mut self.dev
    }

    /// The drive state machine.
    pub fn drive(&self) -> &Cia402Drive {
        &self.drive
    }

    /// Mutable access to the drive state machine (e.g. to start in a given state).
    pub fn drive_mut(&mut self) -> &mut Cia402Drive {
        &mut self.drive
    }

    /// The quick stop option code 0x605A into the state machine.
    fn sync_options(&mut self) {
        let code = self
            .dev
            .od()
            .get_i16(obj::QUICK_STOP_OPTION, 0)
            .unwrap_or(DEFAULT_QUICK_STOP_OPTION);
        self.drive.set_quick_stop_option(code);
    }

    /// The consumed node and consumer time from 0x1016:01 (`None`: consumer off).
    pub fn heartbeat_consumer(&self) -> Option<(NodeId, Duration)> {
        let e = self.dev.od().get_u32(CONSUMER_HEARTBEAT, 1)?;
        let ms = e & 0xFFFF;
        let node = NodeId::new(((e >> 16) & 0xFF) as u8).ok()?;
        (ms > 0).then(|| (node, Duration::from_millis(u64::from(ms))))
    }

    /// Heartbeat consumer timeouts so far (each also sent EMCY 0x8130).
    pub fn heartbeat_losses(&self) -> u64 {
        self.heartbeat_losses
    }

    /// Consumer timeouts that changed the drive's state (its 0x6007 reaction in Operation
    /// enabled).
    pub fn connection_aborts(&self) -> u64 {
        self.connection_aborts
    }

    /// Whether the heartbeat consumer is armed (a heartbeat of the consumed node arrived since
    /// 0x1016 was written or the last timeout).
    pub fn consumer_armed(&self) -> bool {
        self.consumer_last.is_some()
    }

    fn check_consumer(&mut self, now: Instant) {
        let (Some((_, time)), Some(last)) = (self.heartbeat_consumer(), self.consumer_last) else {
            return;
        };
        if now.saturating_duration_since(last) <= time {
            return;
        }
        // One event per loss; the next heartbeat arms the consumer again.
        self.consumer_last = None;
        self.heartbeat_losses += 1;
        // No EMCY in NMT Stopped (CiA 301); the reaction is the drive's all the same.
        if self.dev.nmt_state() != crate::nmt::NmtState::Stopped {
            self.dev.emcy(EMCY_HEARTBEAT_LOST, [0; 5]);
        }
        let option = self
            .dev
            .od()
            .get_i16(obj::ABORT_CONNECTION_OPTION, 0)
            .and_then(AbortConnection::from_code)
            .unwrap_or(AbortConnection::Fault);
        if self.drive.abort_connection(option) {
            self.connection_aborts += 1;
            // The reaction's command becomes the active controlword, as if commanded: a SYNC
            // with no new controlword (a restarted master's first SYNC comes before its first
            // RPDO) keeps the drive where the reaction put it instead of re-applying the dead
            // master's last Enable operation (transition 16); a new controlword by RPDO or SDO
            // applies as usual.
            let c = match option {
                AbortConnection::QuickStop => Some(super::cw::QUICK_STOP),
                AbortConnection::DisableVoltage => Some(super::cw::DISABLE_VOLTAGE),
                AbortConnection::Fault | AbortConnection::NoAction => None,
            };
            if let Some(c) = c {
                let _ = self.dev.od_mut().set(obj::CONTROLWORD, 0, Value::U16(c));
            }
            self.sync_statusword();
        }
    }

    fn sync_statusword(&mut self) {
        let s = self.drive.statusword();
        let _ = self.dev.od_mut().set(obj::STATUSWORD, 0, Value::U16(s));
        let mode = self
            .dev
            .od()
            .get_i8(obj::MODES_OF_OPERATION, 0)
            .unwrap_or(0);
        let _ = self
            .dev
            .od_mut()
            .set(obj::MODES_OF_OPERATION_DISPLAY, 0, Value::I8(mode));
    }

    /// A fresh state machine after its self-test: Switch on disabled (transition 1).
    fn power_on(&mut self) {
        self.drive = Cia402Drive::new();
        self.drive.complete_self_test();
        self.consumer_last = None;
        self.sync_options();
        self.sync_statusword();
    }

    /// Boots (boot-up message, Pre-operational); the drive shows Switch on disabled.
    pub fn start(&mut self, now: Instant) {
        self.power_on();
        self.dev.start(now);
    }

    /// Processes a received frame. On NMT reset node the drive state machine restarts too (in
    /// Switch on disabled); a controlword written by SDO runs the state machine at once.
    ///
    /// Heartbeat consumer (0x1016:01): a heartbeat of the consumed node (COB-ID 0x700 + node,
    /// one byte) arms it and restarts its time; writing 0x1016 or an NMT reset disarms it until
    /// the next one. When the time passes ([`poll`](Self::poll)) the drive sends EMCY 0x8130 and,
    /// in Operation enabled, performs its abort connection option 0x6007 (quick stop per 0x605A).
    pub fn on_frame(&mut self, frame: &Frame, now: Instant) -> Option<DeviceEvent> {
        if frame.dlc() == 1
            && let Some((node, _)) = self.heartbeat_consumer()
            && frame.id() == crate::node::heartbeat_id(node)
            && self.dev.nmt_state() != crate::nmt::NmtState::BootUp
        {
            self.consumer_last = Some(now);
        }
        let ev = self.dev.on_frame(frame, now);
        match ev {
            Some(DeviceEvent::Reset { application: true }) => self.power_on(),
            Some(DeviceEvent::Reset { application: false }) => self.consumer_last = None,
            Some(DeviceEvent::Written { index, .. }) if index == CONSUMER_HEARTBEAT => {
                self.consumer_last = None;
            }
            Some(DeviceEvent::Written { index, .. }) if index == obj::QUICK_STOP_OPTION => {
                self.sync_options();
            }
            Some(DeviceEvent::Written { index, .. }) if index == obj::CONTROLWORD => {
                self.run_drive();
            }
            Some(DeviceEvent::Written { index, .. }) if index == obj::MODES_OF_OPERATION => {
                self.sync_statusword();
            }
            Some(DeviceEvent::RpdoApplied { .. }) => self.run_drive(),
            _ => {}
        }
        ev
    }

    /// Replaces the drive's state machine and updates the statusword (tests: a drive that went
    /// to another state on its own — an STO, a local fault — while no master ran).
    pub fn set_drive(&mut self, drive: Cia402Drive) {
        self.drive = drive;
        self.sync_options();
        self.sync_statusword();
    }

    fn run_drive(&mut self) {
        let c = self.controlword();
        self.drive.apply(c);
        self.sync_statusword();
    }

    /// SYNC processing: TPDOs with the current actual values, then the RPDOs received before
    /// this SYNC take effect and the drive state machine runs on the new controlword (the new
    /// statusword goes out with the next SYNC).
    pub fn process_sync(&mut self) {
        self.dev.process_sync();
        self.run_drive();
    }

    /// Heartbeat production, SDO timeouts, the heartbeat consumer (see
    /// [`on_frame`](Self::on_frame)) and the end of a quick stop whose option code 0x605A
    /// ends in Switch on disabled.
    pub fn poll(&mut self, now: Instant) {
        self.dev.poll(now);
        self.check_consumer(now);
        let before = self.drive.state();
        self.drive.settle();
        if self.drive.state() != before {
            self.sync_statusword();
        }
    }

    /// The drive's CiA 402 state.
    pub fn state(&self) -> DriveState {
        self.drive.state()
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.dev.poll_transmit()
    }

    /// The active controlword (0x6040).
    pub fn controlword(&self) -> u16 {
        self.dev.od().get_u16(obj::CONTROLWORD, 0).unwrap_or(0)
    }

    /// The active target position, counts (0x607A).
    pub fn target_position(&self) -> i32 {
        self.dev.od().get_i32(obj::TARGET_POSITION, 0).unwrap_or(0)
    }

    /// The statusword (0x6041).
    pub fn statusword(&self) -> u16 {
        self.dev.od().get_u16(obj::STATUSWORD, 0).unwrap_or(0)
    }

    /// Whether the drive follows the target (Operation enabled in CSP mode).
    pub fn operation_enabled(&self) -> bool {
        self.drive.is_operation_enabled() && self.mode_of_operation() == MODE_CSP
    }

    /// 0x6060.
    pub fn mode_of_operation(&self) -> i8 {
        self.dev
            .od()
            .get_i8(obj::MODES_OF_OPERATION, 0)
            .unwrap_or(0)
    }

    /// Interpolation period 0x60C2 in seconds (sub1 × 10^sub2).
    pub fn interpolation_period_s(&self) -> f64 {
        let v = self
            .dev
            .od()
            .get_u8(obj::INTERPOLATION_PERIOD, 1)
            .unwrap_or(0);
        let e = self
            .dev
            .od()
            .get_i8(obj::INTERPOLATION_PERIOD, 2)
            .unwrap_or(0);
        f64::from(v) * 10f64.powi(i32::from(e))
    }

    /// 0x6075 rated current, mA.
    pub fn rated_current_ma(&self) -> u32 {
        self.dev.od().get_u32(obj::RATED_CURRENT, 0).unwrap_or(0)
    }

    /// Writes 0x6064 position actual (counts).
    pub fn set_position_actual(&mut self, counts: i32) {
        let _ = self
            .dev
            .od_mut()
            .set(obj::POSITION_ACTUAL, 0, Value::I32(counts));
    }

    /// Writes 0x6062 position demand value (counts): what the position loop tracks.
    pub fn set_position_demand(&mut self, counts: i32) {
        let _ = self
            .dev
            .od_mut()
            .set(obj::POSITION_DEMAND, 0, Value::I32(counts));
    }

    /// Writes 0x607A target position (counts) on the device side (tests: a last RPDO a drive in
    /// Quick stop active took into 0x607A but ignores).
    pub fn set_target_position(&mut self, counts: i32) {
        let _ = self
            .dev
            .od_mut()
            .set(obj::TARGET_POSITION, 0, Value::I32(counts));
    }

    /// Writes 0x606C velocity actual.
    pub fn set_velocity_actual(&mut self, v: i32) {
        let _ = self
            .dev
            .od_mut()
            .set(obj::VELOCITY_ACTUAL, 0, Value::I32(v));
    }

    /// Writes 0x6078 current actual (per mille of rated current).
    pub fn set_current_actual(&mut self, per_mille: i16) {
        let _ = self
            .dev
            .od_mut()
            .set(obj::CURRENT_ACTUAL, 0, Value::I16(per_mille));
    }

    /// Writes 0x6077 torque actual (per mille of rated torque).
    pub fn set_torque_actual(&mut self, per_mille: i16) {
        let _ = self
            .dev
            .od_mut()
            .set(obj::TORQUE_ACTUAL, 0, Value::I16(per_mille));
    }

    /// A drive fault: EMCY with `code` (e.g. 0x2310 over-current, 0x8611 following error) and
    /// the drive goes to Fault reaction active → Fault. The condition stays until
    /// [`clear_fault`](Self::clear_fault).
    pub fn raise_fault(&mut self, code: u16, manufacturer: [u8; 5]) {
        self.drive.raise_fault();
        self.sync_statusword();
        self.dev.emcy(code, manufacturer);
    }

    /// The fault's cause has gone (a fault reset by the master now succeeds); sends the EMCY
    /// error reset (code 0).
    pub fn clear_fault(&mut self) {
        self.drive.clear_fault_condition();
        self.dev.emcy(0, [0; 5]);
    }
}
