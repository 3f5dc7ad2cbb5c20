//! EMCY (emergency) messages: encode (device) and decode into typed events (master).

use crate::counters::{RxCounters, bump};
use crate::frame::Frame;
use crate::node::{CobKind, NodeId, classify, emcy_id};

/// An emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Emcy {
    /// The sending node.
    pub node: NodeId,
    /// Emergency error code (0x0000: error reset / no error).
    pub error_code: u16,
    /// Error register (0x1001).
    pub error_register: u8,
    /// Manufacturer-specific bytes.
    pub manufacturer: [u8; 5],
}

/// The class of an emergency error code (its high byte(s), CiA 301 table 21).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EmcyClass {
    /// 0x00xx: error reset or no error.
    NoError,
    /// 0x10xx: generic error.
    Generic,
    /// 0x2xxx: current.
    Current,
    /// 0x3xxx: voltage.
    Voltage,
    /// 0x4xxx: temperature.
    Temperature,
    /// 0x50xx: device hardware.
    DeviceHardware,
    /// 0x6xxx: device software.
    DeviceSoftware,
    /// 0x70xx: additional modules.
    AdditionalModules,
    /// 0x8xxx: monitoring (communication: 0x81xx, protocol: 0x82xx; drive following error 0x86xx).
    Monitoring,
    /// 0x90xx: external error.
    External,
    /// 0xF0xx: additional functions.
    AdditionalFunctions,
    /// 0xFFxx: device specific.
    DeviceSpecific,
    /// Anything else.
    Reserved,
}

impl Emcy {
    /// The error-code class.
    pub fn class(&self) -> EmcyClass {
        match self.error_code >> 8 {
            0x00 => EmcyClass::NoError,
            0x10 => EmcyClass::Generic,
            0x20..=0x2F => EmcyClass::Current,
            0x30..=0x3F => EmcyClass::Voltage,
            0x40..=0x4F => EmcyClass::Temperature,
            0x50 => EmcyClass::DeviceHardware,
            0x60..=0x6F => EmcyClass::DeviceSoftware,
            0x70 => EmcyClass::AdditionalModules,
            0x80..=0x8F => EmcyClass::Monitoring,
            0x90 => EmcyClass::External,
            0xF0 => EmcyClass::AdditionalFunctions,
            0xFF => EmcyClass::DeviceSpecific,
            _ => EmcyClass::Reserved,
        }
    }

    /// Whether this message resets (clears) the node's errors.
    pub fn is_reset(&self) -> bool {
        self.error_code == 0
    }

    /// The frame: code (LE u16), register, 5 manufacturer bytes.
    pub fn to_frame(&self) -> Frame {
        let c = self.error_code.to_le_bytes();
        let m = self.manufacturer;
        let id = emcy_id(self.node);
        Frame::from_parts(
            id,
            [
                c[0],
                c[1],
                self.error_register,
                m[0],
                m[1],
                m[2],
                m[3],
                m[4],
            ],
            8,
        )
        .unwrap_or(Frame::empty(id))
    }

    /// Decodes an EMCY frame. `None` for other ids; malformed EMCY frames (not 8 bytes) are
    /// counted in `counters` and give `None`.
    pub fn decode(frame: &Frame, counters: &mut RxCounters) -> Option<Emcy> {
        let CobKind::Emcy(node) = classify(frame.id()) else {
            return None;
        };
        let d = frame.data();
        if d.len() != 8 {
            bump(&mut counters.malformed_emcy);
            return None;
        }
        Some(Emcy {
            node,
            error_code: u16::from_le_bytes([d[0], d[1]]),
            error_register: d[2],
            manufacturer: [d[3], d[4], d[5], d[6], d[7]],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn emcy_round_trips_code_register_and_manufacturer_bytes() {
        let e = Emcy {
            node: NodeId::new(15).unwrap(),
            error_code: 0x2310,
            error_register: 0x03,
            manufacturer: [1, 2, 3, 4, 5],
        };
        let f = e.to_frame();
        assert_eq!(f.id().raw(), 0x08F);
        assert_eq!(f.data(), &[0x10, 0x23, 0x03, 1, 2, 3, 4, 5]);
        let mut c = RxCounters::default();
        assert_eq!(Emcy::decode(&f, &mut c), Some(e));
        assert_eq!(e.class(), EmcyClass::Current);
    }

    #[test]
    fn short_emcy_frames_are_counted_and_sync_is_not_mistaken_for_emcy() {
        let mut c = RxCounters::default();
        let short = Frame::new(emcy_id(NodeId::new(2).unwrap()), &[0, 0x10]).unwrap();
        assert_eq!(Emcy::decode(&short, &mut c), None);
        assert_eq!(c.malformed_emcy, 1);
        assert_eq!(Emcy::decode(&crate::sync::sync_frame(), &mut c), None);
        assert_eq!(c.malformed_emcy, 1);
    }
}
