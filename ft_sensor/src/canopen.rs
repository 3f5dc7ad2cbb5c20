//! The sensor as a complete CANopen device on `can_protocol`'s device side, for the emulator.
//!
//! [`CanopenSensor`] owns a `can_protocol::device::Device` whose object dictionary carries the
//! profile's manufacturer objects (0x2000…0x2021) next to the standard CiA 301 entries, with the
//! profile's TPDO mapping as the power-on default, and a [`SensorDevice`] model that produces the
//! counts. Lockstep use:
//!
//! 1. feed every received frame to [`CanopenSensor::on_frame`]; on `DeviceEvent::Sync`, step the
//!    physics, then call [`CanopenSensor::sync`] with the wrench on the sensor at the new time;
//! 2. send everything [`CanopenSensor::poll_transmit`] returns; call [`CanopenSensor::poll`] with
//!    the time for heartbeats.

use crate::calibration::Calibration;
use crate::device::{ObjectValue, SensorDevice, emcy_codes, object_dictionary};
use crate::error::Result;
use crate::ids::{Channel, NodeId};
use crate::profile::*;
use can_protocol::device::{Device, DeviceConfig, DeviceEvent};
use can_protocol::od::{Access as OdAccess, Entry, Value};
use can_protocol::pdo::{MappedObject, PdoDirection, PdoMapping, PdoType};
use can_protocol::{Frame, Instant};
use nalgebra::Vector6;

/// The profile's two TPDO mappings as `can_protocol` mappings (TPDO1, TPDO2).
pub fn tpdo_mappings() -> [PdoMapping; 2] {
    let m = |entries: &[u32; 5]| {
        let mut objs = [MappedObject::new(0, 0, PdoType::U8); 5];
        for (o, e) in objs.iter_mut().zip(entries) {
            let (index, sub, bits) = MappedObject::parse_entry(*e);
            let ty = if bits == 16 {
                PdoType::I16
            } else {
                PdoType::U8
            };
            *o = MappedObject::new(index, sub, ty);
        }
        // 3 × 16 + 2 × 8 bits = 8 bytes: always a valid classic-CAN mapping.
        PdoMapping::new(&objs).unwrap_or(PdoMapping::empty())
    };
    [m(&TPDO1_MAPPING), m(&TPDO2_MAPPING)]
}

fn to_od_value(v: ObjectValue) -> Value {
    match v {
        ObjectValue::U8(x) => Value::U8(x),
        ObjectValue::U16(x) => Value::U16(x),
        ObjectValue::U32(x) => Value::U32(x),
        ObjectValue::I16(x) => Value::I16(x),
        ObjectValue::Real32(x) => Value::F32(x),
        ObjectValue::Str(s) => Value::Str(s.to_string()),
    }
}

/// A CANopen F/T sensor device: protocol stack plus sensor model.
#[derive(Debug, Clone)]
pub struct CanopenSensor {
    device: Device,
    model: SensorDevice,
    reported_faults: FaultFlags,
}

impl CanopenSensor {
    /// A sensor at `node` with `calibration` (build it with [`Calibration::from_device`] so the
    /// REAL32 objects hold exactly the values the model uses) and heartbeat period `heartbeat_ms`.
    pub fn new(node: NodeId, calibration: Calibration, heartbeat_ms: u16) -> Self {
        let config = DeviceConfig {
            device_type: DEVICE_TYPE_VALUE,
            identity: [
                0,
                PRODUCT_CODE,
                0x0001_0000,
                0x2012_0000 + u32::from(node.raw()),
            ],
            name: DEVICE_NAME.to_string(),
            heartbeat_ms,
            ..DeviceConfig::default()
        };
        let mut device = Device::new(node, config);
        let od = device.od_mut();
        for e in object_dictionary(node, &calibration) {
            if e.addr.index < 0x2000 {
                continue; // the standard entries come from `Device::new`
            }
            let value = to_od_value(e.value);
            let mut entry = match e.access {
                crate::device::Access::Ro => Entry::ro(value),
                crate::device::Access::Const => Entry::constant(value),
                crate::device::Access::Rw => Entry::rw(value),
                crate::device::Access::Wo => Entry {
                    access: OdAccess::Wo,
                    ..Entry::rw(value)
                },
            };
            if e.pdo_mappable {
                entry = entry.mappable();
            }
            if let Some((lo, hi)) = crate::profile::sdo_write_range(e.addr.index) {
                entry = entry.with_range(lo, hi);
            }
            od.insert(e.addr.index, e.addr.sub, entry);
        }
        let [m1, m2] = tpdo_mappings();
        device.set_default_pdo(PdoDirection::Tpdo, 1, TRANSMISSION_SYNC_EVERY, &m1);
        device.set_default_pdo(PdoDirection::Tpdo, 2, TRANSMISSION_SYNC_EVERY, &m2);
        CanopenSensor {
            device,
            model: SensorDevice::new(node, calibration),
            reported_faults: FaultFlags::default(),
        }
    }

    /// The protocol side (NMT state, object dictionary, counters).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The protocol side, mutable (fault injection on the dictionary).
    pub fn device_mut(&mut self) -> &mut Device {
        &mut self.device
    }

    /// The sensor model (fault injection: [`SensorDevice::set_faults`], [`SensorDevice::set_frozen`]).
    pub fn model(&self) -> &SensorDevice {
        &self.model
    }

    /// The sensor model, mutable.
    pub fn model_mut(&mut self) -> &mut SensorDevice {
        &mut self.model
    }

    /// Boots the device (boot-up message, pre-operational).
    pub fn start(&mut self, now: Instant) {
        self.device.start(now);
    }

    /// Processes a received frame; SDO writes to the bias command and tare count reach the model.
    pub fn on_frame(&mut self, frame: &Frame, now: Instant) -> Option<DeviceEvent> {
        let ev = self.device.on_frame(frame, now);
        if let Some(DeviceEvent::Written { index, sub: 0 }) = ev {
            let od = self.device.od();
            // Range-checked by the dictionary entry, so the model accepts the value.
            if index == OD_BIAS_COMMAND
                && let Some(v) = od.get_u8(index, 0)
            {
                let _ = self.model.write_bias_command(v);
            } else if index == OD_TARE_SAMPLES
                && let Some(v) = od.get_u16(index, 0)
            {
                let _ = self.model.write_tare_samples(v);
            }
        }
        ev
    }

    /// One SYNC: samples `wrench` (on the sensor from the tool side, sensor frame, `[m; f]`, SI),
    /// writes counts, counter and status into the dictionary and sends the TPDOs. New fault bits
    /// raise their EMCY; clearing all faults sends the EMCY reset (code 0).
    pub fn sync(&mut self, wrench: &Vector6<f64>) -> Result<()> {
        let s = self.model.sample(wrench)?.sample;
        let od = self.device.od_mut();
        for ch in Channel::ALL {
            let _ = od.set(
                OD_CHANNEL_COUNTS,
                ch.index() as u8 + 1,
                Value::I16(s.counts.get(ch)),
            );
        }
        let _ = od.set(OD_SAMPLE_COUNTER, 0, Value::U8(s.counter));
        let _ = od.set(OD_STATUS, 1, Value::U8(s.state.0));
        let _ = od.set(OD_STATUS, 2, Value::U8(s.faults.0));
        let emcy_bits = FaultFlags(s.faults.0 & FaultFlags::EMCY_MASK);
        let new = FaultFlags(emcy_bits.0 & !self.reported_faults.0);
        for code in emcy_codes(new) {
            self.device.emcy(code, [s.faults.0, 0, 0, 0, 0]);
        }
        if emcy_bits.is_ok() && !self.reported_faults.is_ok() {
            self.device.emcy(0, [0; 5]);
        }
        self.reported_faults = emcy_bits;
        self.device.process_sync();
        Ok(())
    }

    /// Heartbeat production and SDO timeouts.
    pub fn poll(&mut self, now: Instant) {
        self.device.poll(now);
    }

    /// The next frame to send.
    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.device.poll_transmit()
    }
}
