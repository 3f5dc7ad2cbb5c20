//! A CiA 402 drive as a CANopen device: [`Device`] with the 402 objects plus [`Cia402Drive`],
//! and the hooks the emulator calls each cycle.

use super::drive::Cia402Drive;
use super::{MODE_CSP, obj};
use crate::device::{Device, DeviceConfig, DeviceEvent};
use crate::frame::Frame;
use crate::node::NodeId;
use crate::od::{Entry, Value};
use crate::pdo::{MappedObject, PdoDirection, PdoMapping, PdoType};
use crate::time::Instant;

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
        od.insert(obj::QUICK_STOP_OPTION, 0, Entry::rw(Value::I16(6)));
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
        let mut d = Self { dev, drive };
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
        self.sync_statusword();
    }

    /// Boots (boot-up message, Pre-operational); the drive shows Switch on disabled.
    pub fn start(&mut self, now: Instant) {
        self.power_on();
        self.dev.start(now);
    }

    /// Processes a received frame. On NMT reset node the drive state machine restarts too (in
    /// Switch on disabled); a controlword written by SDO runs the state machine at once.
    pub fn on_frame(&mut self, frame: &Frame, now: Instant) -> Option<DeviceEvent> {
        let ev = self.dev.on_frame(frame, now);
        match ev {
            Some(DeviceEvent::Reset { application: true }) => self.power_on(),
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

    /// Heartbeat and SDO timeouts.
    pub fn poll(&mut self, now: Instant) {
        self.dev.poll(now);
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
