//! The device profile of the clampd 6-axis F/T sensor: a CiA 301 device with two synchronous TPDOs.
//!
//! Both sides of the protocol live here as constants and pure functions on byte arrays, so the
//! emulator's sensor device (encode) and the master's driver (decode) share one definition.
//!
//! # Cyclic data (transmission type 1: one sample on every SYNC)
//!
//! | PDO   | COB-ID        | bytes | content (little-endian)                                        |
//! |-------|---------------|-------|----------------------------------------------------------------|
//! | TPDO1 | 0x180 + node  | 8     | Fx i16, Fy i16, Fz i16, sample counter u8, state u8             |
//! | TPDO2 | 0x280 + node  | 8     | Mx i16, My i16, Mz i16, sample counter u8, faults u8            |
//!
//! The sample counter (0x2011) is mapped into **both** frames, so the master pairs the two halves
//! of a sample by counter rather than by arrival time: a frame delayed past the next SYNC, or a
//! lost frame, can never be combined with the other half of a different sample. The state byte
//! (0x2012:01) carries the six per-channel saturation flags and travels in TPDO1; the fault byte
//! (0x2012:02) travels in TPDO2. The two frames cost at most 270 µs at 1 Mbit/s (2 × 135 µs,
//! worst-case stuffing), so `can3`/`can7` (one drive + one sensor + SYNC) stay near 58 % load.
//!
//! # Counts
//!
//! Channels are INT16 **raw counts** r (object 0x2010:01..06, bus order Fx, Fy, Fz, Mx, My, Mz).
//! The calibration is applied by the **driver**, not the device: calibrated counts c = C r with the
//! 6×6 matrix C (0x2002, REAL32, dimensionless, row-major), then F = c / counts-per-N (0x2000) and
//! M = c / counts-per-N·m (0x2001). The device saturates r at ±[`COUNT_RAIL`] and sets the channel's
//! saturation flag; the master also treats |r| ≥ [`COUNT_RAIL`] as saturated.

use crate::ids::{Channel, NodeId, Tpdo};
use thiserror::Error;

/// Magnitude at which a channel is saturated: the device clamps raw counts to ±32767.
pub const COUNT_RAIL: i16 = i16::MAX;

/// Length of both TPDOs in bytes.
pub const TPDO_LEN: usize = 8;

/// COB-ID function code of TPDO1 (plus node id).
pub const TPDO1_COB_BASE: u16 = 0x180;
/// COB-ID function code of TPDO2 (plus node id).
pub const TPDO2_COB_BASE: u16 = 0x280;

/// COB-ID of TPDO1 of `node`.
pub const fn tpdo1_cob_id(node: NodeId) -> u16 {
    TPDO1_COB_BASE + node.raw() as u16
}

/// COB-ID of TPDO2 of `node`.
pub const fn tpdo2_cob_id(node: NodeId) -> u16 {
    TPDO2_COB_BASE + node.raw() as u16
}

/// Which TPDO of `node` a COB-ID is, if any.
pub const fn classify_cob_id(node: NodeId, cob_id: u16) -> Option<Tpdo> {
    if cob_id == tpdo1_cob_id(node) {
        Some(Tpdo::First)
    } else if cob_id == tpdo2_cob_id(node) {
        Some(Tpdo::Second)
    } else {
        None
    }
}

/// An object dictionary address (index, subindex).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ObjectAddr {
    /// 16-bit object index.
    pub index: u16,
    /// 8-bit subindex.
    pub sub: u8,
}

impl ObjectAddr {
    /// An address from index and subindex.
    pub const fn new(index: u16, sub: u8) -> Self {
        ObjectAddr { index, sub }
    }

    /// The 32-bit PDO mapping entry for this object with `bits` length: index << 16 | sub << 8 | bits.
    pub const fn mapping_entry(self, bits: u8) -> u32 {
        (self.index as u32) << 16 | (self.sub as u32) << 8 | bits as u32
    }
}

// ---- Standard CiA 301 objects the sensor implements -------------------------------------------

/// 0x1000 device type (UNSIGNED32, ro).
pub const OD_DEVICE_TYPE: u16 = 0x1000;
/// Value of 0x1000: no CiA device profile (manufacturer profile described here), so 0.
pub const DEVICE_TYPE_VALUE: u32 = 0x0000_0000;
/// 0x1001 error register (UNSIGNED8, ro): bit 0 generic error, bit 2 voltage, bit 3 temperature,
/// bit 7 manufacturer specific (calibration/bridge).
pub const OD_ERROR_REGISTER: u16 = 0x1001;
/// 0x1005 COB-ID SYNC (UNSIGNED32, rw), default 0x80.
pub const OD_COB_ID_SYNC: u16 = 0x1005;
/// 0x1008 manufacturer device name (VISIBLE_STRING, const).
pub const OD_DEVICE_NAME: u16 = 0x1008;
/// Value of 0x1008.
pub const DEVICE_NAME: &str = "clampd FT6";
/// 0x1014 COB-ID EMCY (UNSIGNED32, rw), default 0x80 + node.
pub const OD_COB_ID_EMCY: u16 = 0x1014;
/// 0x1017 producer heartbeat time (UNSIGNED16 ms, rw).
pub const OD_HEARTBEAT_TIME: u16 = 0x1017;
/// Default producer heartbeat time written by the master at set-up, ms.
pub const DEFAULT_HEARTBEAT_MS: u16 = 100;
/// 0x1018 identity (RECORD: 1 vendor id, 2 product code, 3 revision, 4 serial; UNSIGNED32 ro).
pub const OD_IDENTITY: u16 = 0x1018;
/// Product code reported in 0x1018:02.
pub const PRODUCT_CODE: u32 = 0x4654_3600; // "FT6\0"
/// 0x1800 TPDO1 communication parameter (sub1 COB-ID, sub2 transmission type).
pub const OD_TPDO1_COMM: u16 = 0x1800;
/// 0x1801 TPDO2 communication parameter.
pub const OD_TPDO2_COMM: u16 = 0x1801;
/// 0x1A00 TPDO1 mapping parameter (sub0 count, sub1.. entries).
pub const OD_TPDO1_MAP: u16 = 0x1A00;
/// 0x1A01 TPDO2 mapping parameter.
pub const OD_TPDO2_MAP: u16 = 0x1A01;
/// Transmission type 1: synchronous, every SYNC.
pub const TRANSMISSION_SYNC_EVERY: u8 = 1;
/// Bit 31 of a PDO COB-ID entry: PDO not valid (set while remapping).
pub const PDO_COB_ID_INVALID: u32 = 0x8000_0000;

// ---- Manufacturer objects ---------------------------------------------------------------------

/// 0x2000 counts per newton (REAL32, ro): calibrated force counts per N, > 0.
pub const OD_COUNTS_PER_NEWTON: u16 = 0x2000;
/// 0x2001 counts per newton-metre (REAL32, ro): calibrated moment counts per N·m, > 0.
pub const OD_COUNTS_PER_NEWTON_METRE: u16 = 0x2001;
/// 0x2002 calibration matrix (ARRAY of 36 REAL32, ro): sub0 = 36, sub (6·i + j + 1) = `C[i][j]`,
/// row i = calibrated channel i, column j = raw channel j, both in bus order. Applied by the driver.
pub const OD_CALIBRATION_MATRIX: u16 = 0x2002;
/// Number of calibration entries in 0x2002.
pub const CALIBRATION_ENTRIES: u8 = 36;
/// 0x2010 raw channel counts (ARRAY of 6 INTEGER16, ro, PDO-mappable): sub 1..=6 = Fx..Mz.
pub const OD_CHANNEL_COUNTS: u16 = 0x2010;
/// 0x2011 sample counter (UNSIGNED8, ro, PDO-mappable): +1 (mod 256) per new ADC sample.
pub const OD_SAMPLE_COUNTER: u16 = 0x2011;
/// 0x2012 status (RECORD, ro, PDO-mappable): sub1 state byte ([`StateFlags`]), sub2 fault byte ([`FaultFlags`]).
pub const OD_STATUS: u16 = 0x2012;
/// 0x2020 bias command (UNSIGNED8, wo): [`BIAS_CMD_TARE`] or [`BIAS_CMD_CLEAR`]; anything else aborts
/// (0x06090030 value range family: 0x0609_0031 too high / 0x0609_0032 too low on the CANopen device).
pub const OD_BIAS_COMMAND: u16 = 0x2020;
/// 0x2020 value: average the next 0x2021 samples and subtract them from every later sample (tare).
pub const BIAS_CMD_TARE: u8 = 0x01;
/// 0x2020 value: clear the device bias.
pub const BIAS_CMD_CLEAR: u8 = 0x02;
/// 0x2021 device tare sample count (UNSIGNED16, rw, 1..=10000, default [`DEFAULT_DEVICE_TARE_SAMPLES`]).
pub const OD_TARE_SAMPLES: u16 = 0x2021;

/// The values an SDO write may set in the profile's writable objects (inclusive), if the
/// profile bounds them: the bias command 0x2020 (tare or clear) and the tare sample count 0x2021
/// (1–10 000). One definition for the sensor model's dictionary and the emulated device's.
pub fn sdo_write_range(index: u16) -> Option<(i64, i64)> {
    match index {
        OD_BIAS_COMMAND => Some((i64::from(BIAS_CMD_TARE), i64::from(BIAS_CMD_CLEAR))),
        OD_TARE_SAMPLES => Some((1, 10_000)),
        _ => None,
    }
}
/// Default of 0x2021.
pub const DEFAULT_DEVICE_TARE_SAMPLES: u16 = 100;
/// SDO abort code "value range of parameter exceeded" (CiA 301), the answer to a bad 0x2020/0x2021 write.
pub const SDO_ABORT_VALUE_RANGE: u32 = 0x0609_0030;

/// 0x2002 subindex of calibration entry (row, col), both 0..6; `None` outside.
pub const fn calibration_sub(row: usize, col: usize) -> Option<u8> {
    if row < 6 && col < 6 {
        Some((row * 6 + col + 1) as u8)
    } else {
        None
    }
}

/// Address of a channel's raw counts, 0x2010:(index + 1).
pub const fn channel_addr(channel: Channel) -> ObjectAddr {
    ObjectAddr::new(OD_CHANNEL_COUNTS, channel.index() as u8 + 1)
}

/// TPDO1 mapping (0x1A00:01..05): Fx, Fy, Fz (16 bit), counter (8 bit), state byte (8 bit).
pub const TPDO1_MAPPING: [u32; 5] = [
    channel_addr(Channel::Fx).mapping_entry(16),
    channel_addr(Channel::Fy).mapping_entry(16),
    channel_addr(Channel::Fz).mapping_entry(16),
    ObjectAddr::new(OD_SAMPLE_COUNTER, 0).mapping_entry(8),
    ObjectAddr::new(OD_STATUS, 1).mapping_entry(8),
];

/// TPDO2 mapping (0x1A01:01..05): Mx, My, Mz (16 bit), counter (8 bit), fault byte (8 bit).
pub const TPDO2_MAPPING: [u32; 5] = [
    channel_addr(Channel::Mx).mapping_entry(16),
    channel_addr(Channel::My).mapping_entry(16),
    channel_addr(Channel::Mz).mapping_entry(16),
    ObjectAddr::new(OD_SAMPLE_COUNTER, 0).mapping_entry(8),
    ObjectAddr::new(OD_STATUS, 2).mapping_entry(8),
];

// ---- EMCY codes the device raises --------------------------------------------------------------

/// EMCY error code for [`FaultFlags::BRIDGE`]: device hardware (CiA 301 0x5000).
pub const EMCY_BRIDGE: u16 = 0x5000;
/// EMCY error code for [`FaultFlags::SUPPLY`]: voltage (0x3000).
pub const EMCY_SUPPLY: u16 = 0x3000;
/// EMCY error code for [`FaultFlags::TEMPERATURE`]: temperature (0x4000).
pub const EMCY_TEMPERATURE: u16 = 0x4000;
/// EMCY error code for [`FaultFlags::CALIBRATION`]: data set / software (0x6300).
pub const EMCY_CALIBRATION: u16 = 0x6300;

// ---- Status bytes ------------------------------------------------------------------------------

/// State byte (0x2012:01, in TPDO1): bits 0..=5 saturation of Fx..Mz, bit 6 device tare in
/// progress, bit 7 device bias active.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct StateFlags(pub u8);

impl StateFlags {
    /// Bit 6: the device is averaging samples for a tare command.
    pub const TARE_IN_PROGRESS: u8 = 1 << 6;
    /// Bit 7: the device subtracts a stored bias from the raw counts.
    pub const DEVICE_BIAS_ACTIVE: u8 = 1 << 7;
    /// Mask of the six saturation bits.
    pub const SATURATION_MASK: u8 = 0x3F;

    /// Whether the saturation flag of `channel` is set.
    pub const fn saturated(self, channel: Channel) -> bool {
        self.0 & (1 << channel.index()) != 0
    }

    /// This byte with the saturation flag of `channel` set.
    pub const fn with_saturated(self, channel: Channel) -> Self {
        StateFlags(self.0 | (1 << channel.index()))
    }

    /// Whether a device tare is in progress.
    pub const fn tare_in_progress(self) -> bool {
        self.0 & Self::TARE_IN_PROGRESS != 0
    }

    /// Whether the device subtracts a bias.
    pub const fn device_bias_active(self) -> bool {
        self.0 & Self::DEVICE_BIAS_ACTIVE != 0
    }
}

/// Fault byte (0x2012:02, in TPDO2). Any set bit makes the sample invalid. Bits 5..=7 reserved (0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct FaultFlags(pub u8);

impl FaultFlags {
    /// Bit 0: strain-gauge bridge or ADC fault (open/short circuit); EMCY 0x5000.
    pub const BRIDGE: u8 = 1 << 0;
    /// Bit 1: supply voltage out of range; EMCY 0x3000.
    pub const SUPPLY: u8 = 1 << 1;
    /// Bit 2: over-temperature; EMCY 0x4000.
    pub const TEMPERATURE: u8 = 1 << 2;
    /// Bit 3: calibration data checksum invalid; EMCY 0x6300.
    pub const CALIBRATION: u8 = 1 << 3;
    /// Bit 4: last device tare failed (a channel saturated while averaging); bias unchanged.
    /// No EMCY: the master sees it in the fault byte.
    pub const TARE_FAILED: u8 = 1 << 4;
    /// The bits that raise an EMCY (bridge, supply, temperature, calibration).
    pub const EMCY_MASK: u8 = Self::BRIDGE | Self::SUPPLY | Self::TEMPERATURE | Self::CALIBRATION;

    /// No fault bit set.
    pub const fn is_ok(self) -> bool {
        self.0 == 0
    }

    /// Whether every bit of `mask` is set.
    pub const fn contains(self, mask: u8) -> bool {
        self.0 & mask == mask
    }
}

// ---- Payloads ----------------------------------------------------------------------------------

/// Raw INT16 counts of the six channels, bus order (Fx, Fy, Fz, Mx, My, Mz).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct RawCounts(pub [i16; 6]);

impl RawCounts {
    /// Counts of one channel.
    pub const fn get(&self, channel: Channel) -> i16 {
        self.0[channel.index()]
    }

    /// Whether `channel` sits at the INT16 rail (|r| ≥ 32767).
    pub const fn at_rail(&self, channel: Channel) -> bool {
        let r = self.0[channel.index()];
        r.unsigned_abs() >= COUNT_RAIL.unsigned_abs()
    }
}

/// Contents of TPDO1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Tpdo1 {
    /// Raw counts Fx, Fy, Fz.
    pub forces: [i16; 3],
    /// Sample counter 0x2011.
    pub counter: u8,
    /// State byte 0x2012:01.
    pub state: StateFlags,
}

/// Contents of TPDO2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Tpdo2 {
    /// Raw counts Mx, My, Mz.
    pub moments: [i16; 3],
    /// Sample counter 0x2011.
    pub counter: u8,
    /// Fault byte 0x2012:02.
    pub faults: FaultFlags,
}

/// A payload that is not a valid TPDO of this profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PayloadError {
    /// The frame's data length differs from the mapped 8 bytes.
    #[error("{pdo} payload has {actual} bytes, the profile maps {expected}")]
    WrongLength {
        /// Which TPDO.
        pdo: Tpdo,
        /// Mapped length.
        expected: usize,
        /// Received length.
        actual: usize,
    },
}

fn three_i16(bytes: &[u8; TPDO_LEN]) -> [i16; 3] {
    [
        i16::from_le_bytes([bytes[0], bytes[1]]),
        i16::from_le_bytes([bytes[2], bytes[3]]),
        i16::from_le_bytes([bytes[4], bytes[5]]),
    ]
}

fn put_three_i16(out: &mut [u8; TPDO_LEN], v: [i16; 3]) {
    for (k, x) in v.iter().enumerate() {
        let b = x.to_le_bytes();
        out[2 * k] = b[0];
        out[2 * k + 1] = b[1];
    }
}

fn as_payload(pdo: Tpdo, payload: &[u8]) -> Result<&[u8; TPDO_LEN], PayloadError> {
    payload.try_into().map_err(|_| PayloadError::WrongLength {
        pdo,
        expected: TPDO_LEN,
        actual: payload.len(),
    })
}

/// Device side: the 8 data bytes of TPDO1.
pub fn encode_tpdo1(t: &Tpdo1) -> [u8; TPDO_LEN] {
    let mut out = [0u8; TPDO_LEN];
    put_three_i16(&mut out, t.forces);
    out[6] = t.counter;
    out[7] = t.state.0;
    out
}

/// Device side: the 8 data bytes of TPDO2.
pub fn encode_tpdo2(t: &Tpdo2) -> [u8; TPDO_LEN] {
    let mut out = [0u8; TPDO_LEN];
    put_three_i16(&mut out, t.moments);
    out[6] = t.counter;
    out[7] = t.faults.0;
    out
}

/// Device side: both payloads of one sample.
pub fn encode_sample(
    counts: &RawCounts,
    counter: u8,
    state: StateFlags,
    faults: FaultFlags,
) -> ([u8; TPDO_LEN], [u8; TPDO_LEN]) {
    let c = counts.0;
    (
        encode_tpdo1(&Tpdo1 {
            forces: [c[0], c[1], c[2]],
            counter,
            state,
        }),
        encode_tpdo2(&Tpdo2 {
            moments: [c[3], c[4], c[5]],
            counter,
            faults,
        }),
    )
}

/// Master side: decode TPDO1 data bytes. Any 8 bytes decode; other lengths are an error.
pub fn decode_tpdo1(payload: &[u8]) -> Result<Tpdo1, PayloadError> {
    let b = as_payload(Tpdo::First, payload)?;
    Ok(Tpdo1 {
        forces: three_i16(b),
        counter: b[6],
        state: StateFlags(b[7]),
    })
}

/// Master side: decode TPDO2 data bytes. Any 8 bytes decode; other lengths are an error.
pub fn decode_tpdo2(payload: &[u8]) -> Result<Tpdo2, PayloadError> {
    let b = as_payload(Tpdo::Second, payload)?;
    Ok(Tpdo2 {
        moments: three_i16(b),
        counter: b[6],
        faults: FaultFlags(b[7]),
    })
}

/// One complete sample: the two TPDOs of the same counter, combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Sample {
    /// Raw counts, bus order.
    pub counts: RawCounts,
    /// Sample counter shared by both TPDOs.
    pub counter: u8,
    /// State byte from TPDO1.
    pub state: StateFlags,
    /// Fault byte from TPDO2.
    pub faults: FaultFlags,
}

/// Master side: combine the two halves; `Err((c1, c2))` if their counters differ.
pub fn combine(t1: &Tpdo1, t2: &Tpdo2) -> Result<Sample, (u8, u8)> {
    if t1.counter != t2.counter {
        return Err((t1.counter, t2.counter));
    }
    let f = t1.forces;
    let m = t2.moments;
    Ok(Sample {
        counts: RawCounts([f[0], f[1], f[2], m[0], m[1], m[2]]),
        counter: t1.counter,
        state: t1.state,
        faults: t2.faults,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tpdo_layout_is_little_endian_with_counter_then_status() {
        let (p1, p2) = encode_sample(
            &RawCounts([0x0102, -2, 0x7FFF, 0x0304, -32768, 5]),
            0xAB,
            StateFlags(0x21),
            FaultFlags(FaultFlags::SUPPLY),
        );
        assert_eq!(p1, [0x02, 0x01, 0xFE, 0xFF, 0xFF, 0x7F, 0xAB, 0x21]);
        assert_eq!(p2, [0x04, 0x03, 0x00, 0x80, 0x05, 0x00, 0xAB, 0x02]);
    }

    #[test]
    fn mapping_entries_match_the_payload_length() {
        for map in [TPDO1_MAPPING, TPDO2_MAPPING] {
            let bits: u32 = map.iter().map(|e| e & 0xFF).sum();
            assert_eq!(bits as usize, 8 * TPDO_LEN);
        }
        assert_eq!(TPDO1_MAPPING[0], 0x2010_0110);
        assert_eq!(TPDO2_MAPPING[2], 0x2010_0610);
        assert_eq!(TPDO1_MAPPING[3], 0x2011_0008);
        assert_eq!(TPDO1_MAPPING[4], 0x2012_0108);
        assert_eq!(TPDO2_MAPPING[4], 0x2012_0208);
    }

    #[test]
    fn wrong_length_names_the_pdo_and_lengths() {
        assert_eq!(
            decode_tpdo2(&[0; 7]),
            Err(PayloadError::WrongLength {
                pdo: Tpdo::Second,
                expected: 8,
                actual: 7
            })
        );
        assert!(decode_tpdo1(&[]).is_err());
    }

    #[test]
    fn halves_with_different_counters_do_not_combine() {
        let t1 = Tpdo1 {
            counter: 3,
            ..Tpdo1::default()
        };
        let t2 = Tpdo2 {
            counter: 4,
            ..Tpdo2::default()
        };
        assert_eq!(combine(&t1, &t2), Err((3, 4)));
    }

    #[test]
    fn cob_ids_follow_cia301_predefined_connection_set() {
        let n = NodeId::new(40).expect("valid node");
        assert_eq!(tpdo1_cob_id(n), 0x1A8);
        assert_eq!(tpdo2_cob_id(n), 0x2A8);
        assert_eq!(classify_cob_id(n, 0x1A8), Some(Tpdo::First));
        assert_eq!(classify_cob_id(n, 0x2A8), Some(Tpdo::Second));
        assert_eq!(classify_cob_id(n, 0x1A9), None);
    }

    #[test]
    fn rails_count_as_saturated_in_both_directions() {
        let c = RawCounts([32767, -32767, -32768, 32766, -32766, 0]);
        assert!(c.at_rail(Channel::Fx));
        assert!(c.at_rail(Channel::Fy));
        assert!(c.at_rail(Channel::Fz));
        assert!(!c.at_rail(Channel::Mx));
        assert!(!c.at_rail(Channel::My));
        assert!(!c.at_rail(Channel::Mz));
    }
}
