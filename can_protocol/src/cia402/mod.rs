//! The CiA 402 drive profile: states, controlword/statusword, the default cyclic PDOs, the
//! master-side enable state machine, the device-side drive state machine and unit conversion.

mod device;
mod drive;
mod master;
mod units;

pub use device::{DEVICE_TYPE_SERVO, DriveDevice, EMCY_HEARTBEAT_LOST};
pub use drive::{AbortConnection, Cia402Drive, DEFAULT_QUICK_STOP_OPTION, HoldingCommands};
pub use master::{DriveCycle, DriveEvent, DriveGoal, DriveMaster};
pub use units::JointUnits;

use crate::frame::{CanId, Frame};
use crate::node::{NodeId, rpdo_id, tpdo_id};
use crate::pdo::{MappedObject, PdoConfig, PdoDirection, PdoMapping, PdoType, PdoValue};
use crate::{Error, Result};

/// Object indices of the CiA 402 objects used here.
pub mod obj {
    /// Controlword (UNSIGNED16).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (UNSIGNED16).
    pub const STATUSWORD: u16 = 0x6041;
    /// Abort connection option code (INTEGER16): what the drive does when it loses the master
    /// (heartbeat consumer timeout, bus-off, ...) in Operation enabled.
    pub const ABORT_CONNECTION_OPTION: u16 = 0x6007;
    /// Quick stop option code (INTEGER16).
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Modes of operation (INTEGER8).
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display (INTEGER8).
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    /// Position demand value (INTEGER32, counts): the demand the drive's position loop tracks
    /// (in Quick stop active: where the quick-stop ramp holds it).
    pub const POSITION_DEMAND: u16 = 0x6062;
    /// Position actual value (INTEGER32, counts).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Velocity actual value (INTEGER32).
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Motor rated current (UNSIGNED32, mA).
    pub const RATED_CURRENT: u16 = 0x6075;
    /// Motor rated torque (UNSIGNED32, mN·m).
    pub const RATED_TORQUE: u16 = 0x6076;
    /// Torque actual value (INTEGER16, per mille of rated torque).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Current actual value (INTEGER16, per mille of rated current).
    pub const CURRENT_ACTUAL: u16 = 0x6078;
    /// Target position (INTEGER32, counts).
    pub const TARGET_POSITION: u16 = 0x607A;
    /// Interpolation time period (sub1 UNSIGNED8 value, sub2 INTEGER8 exponent of 10 s).
    pub const INTERPOLATION_PERIOD: u16 = 0x60C2;
    /// Supported drive modes (UNSIGNED32).
    pub const SUPPORTED_MODES: u16 = 0x6502;
}

/// Mode of operation: cyclic synchronous position (0x6060 = 8).
pub const MODE_CSP: i8 = 8;

/// Controlword commands (CiA 402).
pub mod cw {
    /// Shutdown: → Ready to switch on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on: → Switched on.
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation: → Operation enabled.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage: → Switch on disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop: → Quick stop active (from Operation enabled).
    pub const QUICK_STOP: u16 = 0x0002;
    /// Disable operation: → Switched on.
    pub const DISABLE_OPERATION: u16 = 0x0007;
    /// Fault reset (its rising edge).
    pub const FAULT_RESET: u16 = 0x0080;
}

/// Statusword bits.
pub mod sw {
    /// Ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Fault.
    pub const FAULT: u16 = 1 << 3;
    /// Voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Quick stop (active low: 0 = quick stop in progress).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Warning.
    pub const WARNING: u16 = 1 << 7;
    /// Remote (controlword processed).
    pub const REMOTE: u16 = 1 << 9;
    /// Target reached.
    pub const TARGET_REACHED: u16 = 1 << 10;
    /// CSP: drive follows the command value.
    pub const FOLLOWS_COMMAND: u16 = 1 << 12;
    /// Following error.
    pub const FOLLOWING_ERROR: u16 = 1 << 13;
}

/// The CiA 402 power state machine states, decoded from the statusword.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DriveState {
    /// 0x4F → 0x00.
    NotReadyToSwitchOn,
    /// 0x4F → 0x40.
    SwitchOnDisabled,
    /// 0x6F → 0x21.
    ReadyToSwitchOn,
    /// 0x6F → 0x23.
    SwitchedOn,
    /// 0x6F → 0x27.
    OperationEnabled,
    /// 0x6F → 0x07.
    QuickStopActive,
    /// 0x4F → 0x0F.
    FaultReactionActive,
    /// 0x4F → 0x08.
    Fault,
    /// A statusword that matches no state.
    Unknown,
}

impl DriveState {
    /// Every state of the power state machine (`Unknown` aside), in the standard's order.
    pub const DEFINED: [DriveState; 8] = [
        DriveState::NotReadyToSwitchOn,
        DriveState::SwitchOnDisabled,
        DriveState::ReadyToSwitchOn,
        DriveState::SwitchedOn,
        DriveState::OperationEnabled,
        DriveState::QuickStopActive,
        DriveState::FaultReactionActive,
        DriveState::Fault,
    ];

    /// Decodes the state from a statusword (REFERENCE.md §3 masks).
    pub const fn from_statusword(s: u16) -> Self {
        if s & 0x4F == 0x00 {
            DriveState::NotReadyToSwitchOn
        } else if s & 0x4F == 0x40 {
            DriveState::SwitchOnDisabled
        } else if s & 0x6F == 0x21 {
            DriveState::ReadyToSwitchOn
        } else if s & 0x6F == 0x23 {
            DriveState::SwitchedOn
        } else if s & 0x6F == 0x27 {
            DriveState::OperationEnabled
        } else if s & 0x6F == 0x07 {
            DriveState::QuickStopActive
        } else if s & 0x4F == 0x0F {
            DriveState::FaultReactionActive
        } else if s & 0x4F == 0x08 {
            DriveState::Fault
        } else {
            DriveState::Unknown
        }
    }

    /// The state bits of the statusword (bits 0..6) a drive in this state reports.
    pub const fn statusword_bits(self) -> u16 {
        match self {
            DriveState::NotReadyToSwitchOn => 0x00,
            DriveState::SwitchOnDisabled => 0x40,
            DriveState::ReadyToSwitchOn => 0x21 | sw::VOLTAGE_ENABLED,
            DriveState::SwitchedOn => 0x23 | sw::VOLTAGE_ENABLED,
            DriveState::OperationEnabled => 0x27 | sw::VOLTAGE_ENABLED,
            DriveState::QuickStopActive => 0x07 | sw::VOLTAGE_ENABLED,
            DriveState::FaultReactionActive => 0x0F,
            DriveState::Fault => 0x08,
            DriveState::Unknown => 0x00,
        }
    }

    /// Name, for messages.
    pub const fn name(self) -> &'static str {
        match self {
            DriveState::NotReadyToSwitchOn => "not ready to switch on",
            DriveState::SwitchOnDisabled => "switch on disabled",
            DriveState::ReadyToSwitchOn => "ready to switch on",
            DriveState::SwitchedOn => "switched on",
            DriveState::OperationEnabled => "operation enabled",
            DriveState::QuickStopActive => "quick stop active",
            DriveState::FaultReactionActive => "fault reaction active",
            DriveState::Fault => "fault",
            DriveState::Unknown => "unknown",
        }
    }
}

/// The default RPDO1 mapping of a drive: controlword (u16) + target position (i32), 6 bytes.
pub fn drive_rpdo_mapping() -> PdoMapping {
    PdoMapping::new(&[
        MappedObject::new(obj::CONTROLWORD, 0, PdoType::U16),
        MappedObject::new(obj::TARGET_POSITION, 0, PdoType::I32),
    ])
    .unwrap_or(PdoMapping::empty())
}

/// The default TPDO1 mapping of a drive: statusword (u16) + position actual (i32) + current
/// actual (i16), 8 bytes.
pub fn drive_tpdo_mapping() -> PdoMapping {
    PdoMapping::new(&[
        MappedObject::new(obj::STATUSWORD, 0, PdoType::U16),
        MappedObject::new(obj::POSITION_ACTUAL, 0, PdoType::I32),
        MappedObject::new(obj::CURRENT_ACTUAL, 0, PdoType::I16),
    ])
    .unwrap_or(PdoMapping::empty())
}

/// RPDO1 configuration of a drive (COB-ID 0x200 + node, every SYNC).
pub fn drive_rpdo_config(node: NodeId) -> PdoConfig {
    PdoConfig {
        number: 1,
        direction: PdoDirection::Rpdo,
        cob_id: rpdo_id(1, node),
        transmission_type: 1,
        mapping: drive_rpdo_mapping(),
    }
}

/// TPDO1 configuration of a drive (COB-ID 0x180 + node, every SYNC).
pub fn drive_tpdo_config(node: NodeId) -> PdoConfig {
    PdoConfig {
        number: 1,
        direction: PdoDirection::Tpdo,
        cob_id: tpdo_id(1, node),
        transmission_type: 1,
        mapping: drive_tpdo_mapping(),
    }
}

/// The master's per-cycle command to a drive (RPDO1 content).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct DriveCommand {
    /// Controlword (0x6040).
    pub controlword: u16,
    /// Target position in counts (0x607A).
    pub target: i32,
}

impl DriveCommand {
    /// Encodes RPDO1 on `id` (allocation-free).
    pub fn encode(&self, id: CanId) -> Result<Frame> {
        drive_rpdo_mapping().encode(
            id,
            &[PdoValue::U16(self.controlword), PdoValue::I32(self.target)],
        )
    }

    /// Decodes RPDO1.
    pub fn decode(frame: &Frame) -> Result<Self> {
        let mut v = [PdoValue::U8(0); 2];
        drive_rpdo_mapping().decode(frame.id(), frame.data(), &mut v)?;
        match v {
            [PdoValue::U16(controlword), PdoValue::I32(target)] => Ok(Self {
                controlword,
                target,
            }),
            _ => Err(Error::PdoLength {
                cob_id: frame.id().raw(),
                expected: 6,
                got: frame.dlc(),
            }),
        }
    }
}

/// A drive's per-cycle feedback (TPDO1 content).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct DriveFeedback {
    /// Statusword (0x6041).
    pub statusword: u16,
    /// Position actual value in counts (0x6064).
    pub position: i32,
    /// Current actual value in per mille of rated current (0x6078).
    pub current: i16,
}

impl DriveFeedback {
    /// The drive state.
    pub const fn state(&self) -> DriveState {
        DriveState::from_statusword(self.statusword)
    }

    /// Encodes TPDO1 on `id`.
    pub fn encode(&self, id: CanId) -> Result<Frame> {
        drive_tpdo_mapping().encode(
            id,
            &[
                PdoValue::U16(self.statusword),
                PdoValue::I32(self.position),
                PdoValue::I16(self.current),
            ],
        )
    }

    /// Decodes TPDO1 (allocation-free; the length must be 8).
    pub fn decode(frame: &Frame) -> Result<Self> {
        let mut v = [PdoValue::U8(0); 3];
        drive_tpdo_mapping().decode(frame.id(), frame.data(), &mut v)?;
        match v {
            [
                PdoValue::U16(statusword),
                PdoValue::I32(position),
                PdoValue::I16(current),
            ] => Ok(Self {
                statusword,
                position,
                current,
            }),
            _ => Err(Error::PdoLength {
                cob_id: frame.id().raw(),
                expected: 8,
                got: frame.dlc(),
            }),
        }
    }
}

/// The interpolation period 0x60C2 for `cycle`: (value sub1, exponent sub2) with
/// value × 10^exponent s = cycle exactly, choosing the coarsest unit whose value fits in a u8
/// (1 ms → (1, −3), 500 µs → (5, −4), 250 µs → (25, −5)). An error names the cycle if none fits.
pub fn interpolation_period(cycle: std::time::Duration) -> Result<(u8, i8)> {
    let us = cycle.as_micros();
    for exp in (-6i8..=0).rev() {
        let unit = 10u128.pow(u32::from((exp + 6) as u8));
        if us > 0
            && us.is_multiple_of(unit)
            && let Ok(v) = u8::try_from(us / unit)
        {
            return Ok((v, exp));
        }
    }
    Err(Error::InvalidConfig {
        key: "cycle".into(),
        value: format!("{cycle:?}"),
        reason: "not representable as 0x60C2 value (u8) × 10^exponent s",
    })
}

/// The interpolation period 0x60C2 for `cycle` on a drive that fixes sub1 (`value`) or sub2
/// (`exponent`), e.g. an Elmo drive whose exponent is −3 (ms) and read-only: the free part is
/// chosen so that value × 10^exponent s = `cycle` exactly; with neither fixed it is
/// [`interpolation_period`]. An error names the cycle if the fixed parts cannot make it.
pub fn interpolation_period_with(
    cycle: std::time::Duration,
    value: Option<u8>,
    exponent: Option<i8>,
) -> Result<(u8, i8)> {
    let us = cycle.as_micros();
    let fits = |v: u8, e: i8| -> bool {
        (-6..=0).contains(&e)
            && u128::from(v) * 10u128.pow(u32::from((e + 6) as u8)) == us
            && us > 0
    };
    let found = match (value, exponent) {
        (None, None) => return interpolation_period(cycle),
        (Some(v), Some(e)) => fits(v, e).then_some((v, e)),
        (None, Some(e)) => (0..=u8::MAX).find(|&v| fits(v, e)).map(|v| (v, e)),
        (Some(v), None) => (-6..=0).rev().find(|&e| fits(v, e)).map(|e| (v, e)),
    };
    found.ok_or_else(|| Error::InvalidConfig {
        key: "cycle".into(),
        value: format!("{cycle:?}"),
        reason: "not representable with the drive's fixed 0x60C2 value or exponent",
    })
}

/// The SDO set-up of a drive for cyclic synchronous position mode: mode 8, interpolation period
/// 0x60C2 = `cycle` ([`interpolation_period`]), the default RPDO1/TPDO1 mapping, then reads of
/// 0x6061 (mode display), 0x6075 (rated current) and 0x60C2:1/2 (the interpolation period the
/// drive took), which [`check_csp_read_backs`] compares. Run it in pre-operational.
pub fn csp_setup_sequence(
    node: NodeId,
    cycle: std::time::Duration,
) -> Result<Vec<crate::sdo::SdoOp>> {
    Ok(csp_setup_sequence_for(node, interpolation_period(cycle)?))
}

/// Disables RPDO2..4 and TPDO2..4 (sub 1, the COB-ID with bit 31 "not valid" set; CiA 301
/// §7.5.2.35/37): only RPDO1 and TPDO1 are used, and a vendor's default TPDOs on SYNC (EPOS4:
/// TPDO2..4 active out of the box) would add up to three frames a drive a cycle to a bus budgeted
/// for one (`busload`). Optional writes: a drive with fewer PDOs aborts them and comes up; a
/// described drive whose EDS lacks one, or has it read-only, is not sent it.
pub fn unused_pdos_disabled(node: NodeId) -> Vec<crate::sdo::SdoOp> {
    use crate::sdo::SdoOp;
    let mut ops = Vec::with_capacity(6);
    for n in 2..=4u8 {
        let k = u16::from(n - 1);
        ops.push(SdoOp::write_optional_u32(
            0x1400 + k,
            1,
            0x8000_0000 | u32::from(rpdo_id(n, node).raw()),
        ));
        ops.push(SdoOp::write_optional_u32(
            0x1800 + k,
            1,
            0x8000_0000 | u32::from(tpdo_id(n, node).raw()),
        ));
    }
    ops
}

/// [`csp_setup_sequence`] with the interpolation period 0x60C2 (value, exponent) given.
pub fn csp_setup_sequence_for(node: NodeId, (value, exp): (u8, i8)) -> Vec<crate::sdo::SdoOp> {
    use crate::sdo::SdoOp;
    let mut ops = vec![
        SdoOp::write_i8(obj::MODES_OF_OPERATION, 0, MODE_CSP),
        SdoOp::write_u8(obj::INTERPOLATION_PERIOD, 1, value),
        SdoOp::write_i8(obj::INTERPOLATION_PERIOD, 2, exp),
    ];
    ops.extend(drive_rpdo_config(node).setup_sequence());
    ops.extend(drive_tpdo_config(node).setup_sequence());
    ops.extend(unused_pdos_disabled(node));
    ops.push(SdoOp::Read {
        index: obj::MODES_OF_OPERATION_DISPLAY,
        sub: 0,
    });
    ops.push(SdoOp::Read {
        index: obj::RATED_CURRENT,
        sub: 0,
    });
    for sub in [1, 2] {
        ops.push(SdoOp::Read {
            index: obj::INTERPOLATION_PERIOD,
            sub,
        });
    }
    ops
}

/// Checks the read-backs of [`csp_setup_sequence`] before a drive is enabled: mode of operation
/// display 0x6061 = 8 (CSP), rated current 0x6075 = `rated_current_ma` (the configured value the
/// current feedback 0x6078 is scaled by), interpolation period 0x60C2:1/2 = the values written for
/// `cycle`. The first mismatch is an [`Error::ReadBackMismatch`] naming the node, the object and
/// both values; a read missing from `reads` is not checked (a sequence that failed earlier).
pub fn check_csp_read_backs(
    node: NodeId,
    cycle: std::time::Duration,
    rated_current_ma: u32,
    reads: &crate::sdo::SdoSequence,
) -> Result<()> {
    check_csp_read_backs_for(node, interpolation_period(cycle)?, rated_current_ma, reads)
}

/// [`check_csp_read_backs`] with the interpolation period 0x60C2 (value, exponent) expected
/// given (written, or on a drive that fixes a part of it, read and compared only).
pub fn check_csp_read_backs_for(
    node: NodeId,
    (period, exp): (u8, i8),
    rated_current_ma: u32,
    reads: &crate::sdo::SdoSequence,
) -> Result<()> {
    let int = |index: u16, sub: u8, signed: bool| -> Option<i64> {
        let b = reads.read_value(index, sub)?;
        Some(match (b.len(), signed) {
            (1, true) => i64::from(b[0] as i8),
            (1, false) => i64::from(b[0]),
            (2, false) => i64::from(u16::from_le_bytes([b[0], b[1]])),
            (4, false) => i64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            _ => return None,
        })
    };
    let checks: [(u16, u8, bool, &'static str, i64); 4] = [
        (
            obj::MODES_OF_OPERATION_DISPLAY,
            0,
            true,
            "mode of operation display; 8 = cyclic synchronous position",
            i64::from(MODE_CSP),
        ),
        (
            obj::RATED_CURRENT,
            0,
            false,
            "rated current, mA; the configured rated_current_ma",
            i64::from(rated_current_ma),
        ),
        (
            obj::INTERPOLATION_PERIOD,
            1,
            false,
            "interpolation period value, for the cycle",
            i64::from(period),
        ),
        (
            obj::INTERPOLATION_PERIOD,
            2,
            true,
            "interpolation period exponent of 10 s, for the cycle",
            i64::from(exp),
        ),
    ];
    for (index, sub, signed, object, expected) in checks {
        if let Some(actual) = int(index, sub, signed)
            && actual != expected
        {
            return Err(Error::ReadBackMismatch {
                node,
                index,
                sub,
                object,
                expected,
                actual,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statusword_masks_decode_every_state_of_reference_table() {
        for (s, st) in [
            (0x0000, DriveState::NotReadyToSwitchOn),
            (0x0040, DriveState::SwitchOnDisabled),
            (0x0021, DriveState::ReadyToSwitchOn),
            (0x0023, DriveState::SwitchedOn),
            (0x0027, DriveState::OperationEnabled),
            (0x0007, DriveState::QuickStopActive),
            (0x000F, DriveState::FaultReactionActive),
            (0x0008, DriveState::Fault),
            (0x1237, DriveState::OperationEnabled),
            (0x0250, DriveState::SwitchOnDisabled),
        ] {
            assert_eq!(DriveState::from_statusword(s), st, "statusword {s:#06X}");
        }
        for st in DriveState::DEFINED {
            assert_eq!(DriveState::from_statusword(st.statusword_bits()), st);
        }
    }

    #[test]
    fn interpolation_period_is_exact_and_uses_the_coarsest_unit_that_fits() {
        use std::time::Duration;
        assert_eq!(
            interpolation_period(Duration::from_millis(1)).unwrap(),
            (1, -3)
        );
        assert_eq!(
            interpolation_period(Duration::from_micros(500)).unwrap(),
            (5, -4)
        );
        assert_eq!(
            interpolation_period(Duration::from_micros(250)).unwrap(),
            (25, -5)
        );
        assert_eq!(
            interpolation_period(Duration::from_millis(300)).unwrap(),
            (3, -1)
        );
        assert_eq!(
            interpolation_period(Duration::from_micros(200)).unwrap(),
            (2, -4)
        );
        assert!(interpolation_period(Duration::from_micros(1001)).is_err());
        assert!(interpolation_period(Duration::ZERO).is_err());
    }

    #[test]
    fn default_drive_pdos_are_six_and_eight_bytes_little_endian() {
        let n = NodeId::new(4).unwrap();
        let c = DriveCommand {
            controlword: 0x000F,
            target: -2,
        };
        let f = c.encode(rpdo_id(1, n)).unwrap();
        assert_eq!(f.id().raw(), 0x204);
        assert_eq!(f.data(), &[0x0F, 0x00, 0xFE, 0xFF, 0xFF, 0xFF]);
        assert_eq!(DriveCommand::decode(&f).unwrap(), c);
        let fb = DriveFeedback {
            statusword: 0x1237,
            position: 0x0102_0304,
            current: -500,
        };
        let f = fb.encode(tpdo_id(1, n)).unwrap();
        assert_eq!(f.data(), &[0x37, 0x12, 0x04, 0x03, 0x02, 0x01, 0x0C, 0xFE]);
        assert_eq!(DriveFeedback::decode(&f).unwrap(), fb);
        let short = Frame::new(f.id(), &f.data()[..7]).unwrap();
        assert!(matches!(
            DriveFeedback::decode(&short),
            Err(Error::PdoLength {
                expected: 8,
                got: 7,
                ..
            })
        ));
    }
}
