//! PDO mapping, the PDO codec (u8/i8/u16/i16/u32/i32, little-endian) and the SDO sequence that
//! remaps a PDO (CiA 301).

use crate::frame::{CanId, Frame};
use crate::sdo::SdoOp;
use crate::{Error, Result};

/// Maximum number of objects mapped into one PDO here.
pub const MAX_MAPPED: usize = 8;

/// The type of a mapped object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PdoType {
    /// UNSIGNED8.
    U8,
    /// INTEGER8.
    I8,
    /// UNSIGNED16.
    U16,
    /// INTEGER16.
    I16,
    /// UNSIGNED32.
    U32,
    /// INTEGER32.
    I32,
}

impl PdoType {
    /// Size in bytes.
    pub const fn bytes(self) -> usize {
        match self {
            PdoType::U8 | PdoType::I8 => 1,
            PdoType::U16 | PdoType::I16 => 2,
            PdoType::U32 | PdoType::I32 => 4,
        }
    }
    /// Size in bits (as in a mapping entry).
    pub const fn bits(self) -> u8 {
        (self.bytes() * 8) as u8
    }
    /// The name.
    pub const fn name(self) -> &'static str {
        match self {
            PdoType::U8 => "u8",
            PdoType::I8 => "i8",
            PdoType::U16 => "u16",
            PdoType::I16 => "i16",
            PdoType::U32 => "u32",
            PdoType::I32 => "i32",
        }
    }
}

/// A value carried in a PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PdoValue {
    /// UNSIGNED8.
    U8(u8),
    /// INTEGER8.
    I8(i8),
    /// UNSIGNED16.
    U16(u16),
    /// INTEGER16.
    I16(i16),
    /// UNSIGNED32.
    U32(u32),
    /// INTEGER32.
    I32(i32),
}

impl PdoValue {
    /// The value's type.
    pub const fn ty(self) -> PdoType {
        match self {
            PdoValue::U8(_) => PdoType::U8,
            PdoValue::I8(_) => PdoType::I8,
            PdoValue::U16(_) => PdoType::U16,
            PdoValue::I16(_) => PdoType::I16,
            PdoValue::U32(_) => PdoType::U32,
            PdoValue::I32(_) => PdoType::I32,
        }
    }

    /// The value widened to i64.
    pub const fn as_i64(self) -> i64 {
        match self {
            PdoValue::U8(v) => v as i64,
            PdoValue::I8(v) => v as i64,
            PdoValue::U16(v) => v as i64,
            PdoValue::I16(v) => v as i64,
            PdoValue::U32(v) => v as i64,
            PdoValue::I32(v) => v as i64,
        }
    }

    fn write(self, out: &mut [u8]) {
        match self {
            PdoValue::U8(v) => out[0] = v,
            PdoValue::I8(v) => out[0] = v as u8,
            PdoValue::U16(v) => out[..2].copy_from_slice(&v.to_le_bytes()),
            PdoValue::I16(v) => out[..2].copy_from_slice(&v.to_le_bytes()),
            PdoValue::U32(v) => out[..4].copy_from_slice(&v.to_le_bytes()),
            PdoValue::I32(v) => out[..4].copy_from_slice(&v.to_le_bytes()),
        }
    }

    fn read(ty: PdoType, b: &[u8]) -> PdoValue {
        match ty {
            PdoType::U8 => PdoValue::U8(b[0]),
            PdoType::I8 => PdoValue::I8(b[0] as i8),
            PdoType::U16 => PdoValue::U16(u16::from_le_bytes([b[0], b[1]])),
            PdoType::I16 => PdoValue::I16(i16::from_le_bytes([b[0], b[1]])),
            PdoType::U32 => PdoValue::U32(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            PdoType::I32 => PdoValue::I32(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        }
    }
}

/// One mapped object: index, subindex and type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MappedObject {
    /// Object index.
    pub index: u16,
    /// Subindex.
    pub sub: u8,
    /// Type (gives the bit length).
    pub ty: PdoType,
}

impl MappedObject {
    /// A mapped object.
    pub const fn new(index: u16, sub: u8, ty: PdoType) -> Self {
        Self { index, sub, ty }
    }

    /// The mapping entry value: index << 16 | sub << 8 | bit length.
    pub const fn entry(self) -> u32 {
        ((self.index as u32) << 16) | ((self.sub as u32) << 8) | self.ty.bits() as u32
    }

    /// (index, sub, bit length) of a mapping entry value.
    pub const fn parse_entry(v: u32) -> (u16, u8, u8) {
        ((v >> 16) as u16, (v >> 8) as u8, v as u8)
    }
}

/// The objects mapped into one PDO, in order. Fixed size, `Copy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PdoMapping {
    objects: [MappedObject; MAX_MAPPED],
    len: u8,
    bytes: u8,
}

impl PdoMapping {
    /// A mapping of `objects` (at most 8, at most 8 bytes in total).
    pub fn new(objects: &[MappedObject]) -> Result<Self> {
        if objects.len() > MAX_MAPPED {
            return Err(Error::InvalidPdoMapping {
                pdo: format!("{objects:?}"),
                reason: format!("{} objects, at most {MAX_MAPPED}", objects.len()),
            });
        }
        let bytes: usize = objects.iter().map(|o| o.ty.bytes()).sum();
        if bytes > 8 {
            return Err(Error::InvalidPdoMapping {
                pdo: format!("{objects:?}"),
                reason: format!("{bytes} bytes do not fit in a classic CAN frame"),
            });
        }
        let mut o = [MappedObject::new(0, 0, PdoType::U8); MAX_MAPPED];
        o[..objects.len()].copy_from_slice(objects);
        Ok(Self {
            objects: o,
            len: objects.len() as u8,
            bytes: bytes as u8,
        })
    }

    /// The empty mapping.
    pub const fn empty() -> Self {
        Self {
            objects: [MappedObject::new(0, 0, PdoType::U8); MAX_MAPPED],
            len: 0,
            bytes: 0,
        }
    }

    /// The mapped objects.
    pub fn objects(&self) -> &[MappedObject] {
        &self.objects[..self.len as usize]
    }

    /// Length of the PDO in bytes.
    pub const fn byte_len(&self) -> usize {
        self.bytes as usize
    }

    /// Encodes `values` (one per mapped object, matching types) into a frame on `id`.
    pub fn encode(&self, id: CanId, values: &[PdoValue]) -> Result<Frame> {
        let objs = self.objects();
        if values.len() != objs.len() {
            return Err(Error::InvalidPdoMapping {
                pdo: format!("{id}"),
                reason: format!("{} values for {} mapped objects", values.len(), objs.len()),
            });
        }
        let mut buf = [0u8; 8];
        let mut pos = 0;
        for (o, v) in objs.iter().zip(values) {
            if o.ty != v.ty() {
                return Err(Error::TypeMismatch {
                    what: format!("PDO {id} object {:04X}:{:02X}", o.index, o.sub),
                    expected: o.ty.name(),
                    got: v.ty().name(),
                });
            }
            v.write(&mut buf[pos..]);
            pos += o.ty.bytes();
        }
        Frame::from_parts(id, buf, pos).ok_or_else(|| Error::InvalidPdoMapping {
            pdo: format!("{id}"),
            reason: "longer than 8 bytes".into(),
        })
    }

    /// Decodes `data` into `out` (one value per mapped object); returns the number of values.
    /// The length must match the mapping exactly.
    pub fn decode(&self, id: CanId, data: &[u8], out: &mut [PdoValue]) -> Result<usize> {
        if data.len() != self.byte_len() {
            return Err(Error::PdoLength {
                cob_id: id.raw(),
                expected: self.byte_len(),
                got: data.len(),
            });
        }
        let objs = self.objects();
        if out.len() < objs.len() {
            return Err(Error::InvalidPdoMapping {
                pdo: format!("{id}"),
                reason: format!("output holds {} of {} values", out.len(), objs.len()),
            });
        }
        let mut pos = 0;
        for (o, slot) in objs.iter().zip(out.iter_mut()) {
            *slot = PdoValue::read(o.ty, &data[pos..]);
            pos += o.ty.bytes();
        }
        Ok(objs.len())
    }
}

/// Which side of a PDO the device is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PdoDirection {
    /// Transmit PDO (device → master), 0x1800/0x1A00.
    Tpdo,
    /// Receive PDO (master → device), 0x1400/0x1600.
    Rpdo,
}

impl PdoDirection {
    /// The communication parameter index of PDO `n` (1..=512).
    pub const fn comm_index(self, n: u16) -> u16 {
        match self {
            PdoDirection::Tpdo => 0x1800 + (n - 1),
            PdoDirection::Rpdo => 0x1400 + (n - 1),
        }
    }
    /// The mapping parameter index of PDO `n`.
    pub const fn mapping_index(self, n: u16) -> u16 {
        match self {
            PdoDirection::Tpdo => 0x1A00 + (n - 1),
            PdoDirection::Rpdo => 0x1600 + (n - 1),
        }
    }
}

/// Bit 31 of a PDO COB-ID entry: the PDO is not valid (disabled).
pub const COB_ID_INVALID: u32 = 0x8000_0000;

/// A PDO's configuration: COB-ID, transmission type and mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PdoConfig {
    /// 1..=4 (default COB-IDs), or higher with explicit COB-IDs.
    pub number: u16,
    /// Direction.
    pub direction: PdoDirection,
    /// The COB-ID.
    pub cob_id: CanId,
    /// Transmission type (1 = every SYNC; 0xFE/0xFF = event-driven).
    pub transmission_type: u8,
    /// The mapping.
    pub mapping: PdoMapping,
}

impl PdoConfig {
    /// The SDO writes that remap this PDO, in pre-operational (REFERENCE.md):
    /// COB-ID with bit 31 set, mapping count 0, the entries, the count, transmission type,
    /// COB-ID without bit 31.
    pub fn setup_sequence(&self) -> Vec<SdoOp> {
        let comm = self.direction.comm_index(self.number);
        let map = self.direction.mapping_index(self.number);
        let cob = u32::from(self.cob_id.raw());
        let mut ops = vec![
            SdoOp::write_u32(comm, 1, cob | COB_ID_INVALID),
            SdoOp::write_u8(map, 0, 0),
        ];
        for (i, o) in self.mapping.objects().iter().enumerate() {
            ops.push(SdoOp::write_u32(map, i as u8 + 1, o.entry()));
        }
        ops.push(SdoOp::write_u8(map, 0, self.mapping.objects().len() as u8));
        ops.push(SdoOp::write_u8(comm, 2, self.transmission_type));
        ops.push(SdoOp::write_u32(comm, 1, cob));
        ops
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_longer_than_eight_bytes_is_rejected() {
        let o = MappedObject::new(0x6064, 0, PdoType::I32);
        assert!(PdoMapping::new(&[o, o]).is_ok());
        assert!(matches!(
            PdoMapping::new(&[o, o, MappedObject::new(0x6041, 0, PdoType::U8)]),
            Err(Error::InvalidPdoMapping { .. })
        ));
    }

    #[test]
    fn mapping_entries_pack_index_subindex_and_bit_length() {
        let o = MappedObject::new(0x6064, 0, PdoType::I32);
        assert_eq!(o.entry(), 0x6064_0020);
        assert_eq!(MappedObject::parse_entry(0x6041_0010), (0x6041, 0, 16));
    }

    #[test]
    fn remapping_sequence_disables_clears_maps_counts_and_re_enables() {
        let m = PdoMapping::new(&[
            MappedObject::new(0x6041, 0, PdoType::U16),
            MappedObject::new(0x6064, 0, PdoType::I32),
        ])
        .unwrap();
        let cfg = PdoConfig {
            number: 1,
            direction: PdoDirection::Tpdo,
            cob_id: CanId::new(0x183).unwrap(),
            transmission_type: 1,
            mapping: m,
        };
        let ops = cfg.setup_sequence();
        assert_eq!(
            ops,
            vec![
                SdoOp::write_u32(0x1800, 1, 0x8000_0183),
                SdoOp::write_u8(0x1A00, 0, 0),
                SdoOp::write_u32(0x1A00, 1, 0x6041_0010),
                SdoOp::write_u32(0x1A00, 2, 0x6064_0020),
                SdoOp::write_u8(0x1A00, 0, 2),
                SdoOp::write_u8(0x1800, 2, 1),
                SdoOp::write_u32(0x1800, 1, 0x183),
            ]
        );
    }
}
