//! The object dictionary (device side): typed entries with access rights; SDO access aborts
//! with the CiA 301 code on bad access.

use crate::sdo::{AbortCode, ObjectAccess};
use std::collections::BTreeMap;

/// The data type of an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    /// BOOLEAN (1 byte on the wire).
    Boolean,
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
    /// UNSIGNED64.
    U64,
    /// REAL32.
    F32,
    /// VISIBLE_STRING.
    VisibleString,
    /// DOMAIN (opaque bytes).
    Domain,
}

impl DataType {
    /// Size in bytes for fixed-size types.
    pub const fn size(self) -> Option<usize> {
        match self {
            DataType::Boolean | DataType::U8 | DataType::I8 => Some(1),
            DataType::U16 | DataType::I16 => Some(2),
            DataType::U32 | DataType::I32 | DataType::F32 => Some(4),
            DataType::U64 => Some(8),
            DataType::VisibleString | DataType::Domain => None,
        }
    }

    /// The type's name.
    pub const fn name(self) -> &'static str {
        match self {
            DataType::Boolean => "BOOLEAN",
            DataType::U8 => "UNSIGNED8",
            DataType::I8 => "INTEGER8",
            DataType::U16 => "UNSIGNED16",
            DataType::I16 => "INTEGER16",
            DataType::U32 => "UNSIGNED32",
            DataType::I32 => "INTEGER32",
            DataType::U64 => "UNSIGNED64",
            DataType::F32 => "REAL32",
            DataType::VisibleString => "VISIBLE_STRING",
            DataType::Domain => "DOMAIN",
        }
    }
}

/// A typed value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// BOOLEAN.
    Bool(bool),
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
    /// UNSIGNED64.
    U64(u64),
    /// REAL32.
    F32(f32),
    /// VISIBLE_STRING.
    Str(String),
    /// DOMAIN.
    Domain(Vec<u8>),
}

impl Value {
    /// The value's type.
    pub fn data_type(&self) -> DataType {
        match self {
            Value::Bool(_) => DataType::Boolean,
            Value::U8(_) => DataType::U8,
            Value::I8(_) => DataType::I8,
            Value::U16(_) => DataType::U16,
            Value::I16(_) => DataType::I16,
            Value::U32(_) => DataType::U32,
            Value::I32(_) => DataType::I32,
            Value::U64(_) => DataType::U64,
            Value::F32(_) => DataType::F32,
            Value::Str(_) => DataType::VisibleString,
            Value::Domain(_) => DataType::Domain,
        }
    }

    /// Appends the little-endian wire bytes.
    pub fn write_bytes(&self, out: &mut Vec<u8>) {
        match self {
            Value::Bool(b) => out.push(u8::from(*b)),
            Value::U8(v) => out.push(*v),
            Value::I8(v) => out.push(*v as u8),
            Value::U16(v) => out.extend_from_slice(&v.to_le_bytes()),
            Value::I16(v) => out.extend_from_slice(&v.to_le_bytes()),
            Value::U32(v) => out.extend_from_slice(&v.to_le_bytes()),
            Value::I32(v) => out.extend_from_slice(&v.to_le_bytes()),
            Value::U64(v) => out.extend_from_slice(&v.to_le_bytes()),
            Value::F32(v) => out.extend_from_slice(&v.to_le_bytes()),
            Value::Str(s) => out.extend_from_slice(s.as_bytes()),
            Value::Domain(d) => out.extend_from_slice(d),
        }
    }

    /// Decodes wire bytes as a value of type `ty` (length checked: too long 0x06070012, too
    /// short 0x06070013; a string that is not UTF-8 is 0x06090030).
    pub fn from_bytes(ty: DataType, b: &[u8]) -> Result<Value, AbortCode> {
        if let Some(n) = ty.size() {
            if b.len() > n {
                return Err(AbortCode::LENGTH_TOO_HIGH);
            }
            if b.len() < n {
                return Err(AbortCode::LENGTH_TOO_LOW);
            }
        }
        let a2 = || [b[0], b[1]];
        let a4 = || [b[0], b[1], b[2], b[3]];
        Ok(match ty {
            DataType::Boolean => match b[0] {
                0 => Value::Bool(false),
                1 => Value::Bool(true),
                _ => return Err(AbortCode::INVALID_VALUE),
            },
            DataType::U8 => Value::U8(b[0]),
            DataType::I8 => Value::I8(b[0] as i8),
            DataType::U16 => Value::U16(u16::from_le_bytes(a2())),
            DataType::I16 => Value::I16(i16::from_le_bytes(a2())),
            DataType::U32 => Value::U32(u32::from_le_bytes(a4())),
            DataType::I32 => Value::I32(i32::from_le_bytes(a4())),
            DataType::F32 => Value::F32(f32::from_le_bytes(a4())),
            DataType::U64 => {
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                Value::U64(u64::from_le_bytes(a))
            }
            DataType::VisibleString => {
                Value::Str(String::from_utf8(b.to_vec()).map_err(|_| AbortCode::INVALID_VALUE)?)
            }
            DataType::Domain => Value::Domain(b.to_vec()),
        })
    }

    /// The value as i64 for integer types (range checks, PDO codec).
    pub fn as_i64(&self) -> Option<i64> {
        Some(match *self {
            Value::Bool(b) => i64::from(b),
            Value::U8(v) => i64::from(v),
            Value::I8(v) => i64::from(v),
            Value::U16(v) => i64::from(v),
            Value::I16(v) => i64::from(v),
            Value::U32(v) => i64::from(v),
            Value::I32(v) => i64::from(v),
            Value::U64(v) => i64::try_from(v).ok()?,
            _ => return None,
        })
    }
}

/// Access rights of an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Access {
    /// Read only (may change, e.g. statusword).
    Ro,
    /// Write only.
    Wo,
    /// Read and write.
    Rw,
    /// Constant.
    Const,
}

impl Access {
    /// Readable over SDO.
    pub fn readable(self) -> bool {
        !matches!(self, Access::Wo)
    }
    /// Writable over SDO.
    pub fn writable(self) -> bool {
        matches!(self, Access::Wo | Access::Rw)
    }
}

/// One object dictionary entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// Current value (its type is the entry's type).
    pub value: Value,
    /// Access rights over SDO.
    pub access: Access,
    /// Whether it may be mapped into a PDO.
    pub pdo_mappable: bool,
    /// Allowed range (inclusive) for integer values written over SDO.
    pub range: Option<(i64, i64)>,
    /// The only integer values an SDO write may set (e.g. the supported modes of 0x6060); any
    /// other is aborted with 0x06090030 (invalid value for parameter).
    pub allowed: Option<&'static [i64]>,
}

impl Entry {
    /// A read-write, non-mappable entry.
    pub fn rw(value: Value) -> Self {
        Self {
            value,
            access: Access::Rw,
            pdo_mappable: false,
            range: None,
            allowed: None,
        }
    }
    /// A read-only, non-mappable entry.
    pub fn ro(value: Value) -> Self {
        Self {
            value,
            access: Access::Ro,
            pdo_mappable: false,
            range: None,
            allowed: None,
        }
    }
    /// A constant entry.
    pub fn constant(value: Value) -> Self {
        Self {
            value,
            access: Access::Const,
            pdo_mappable: false,
            range: None,
            allowed: None,
        }
    }
    /// The same entry, PDO-mappable.
    pub fn mappable(mut self) -> Self {
        self.pdo_mappable = true;
        self
    }
    /// The same entry with an allowed range.
    pub fn with_range(mut self, min: i64, max: i64) -> Self {
        self.range = Some((min, max));
        self
    }
    /// The same entry accepting only `values` over SDO.
    pub fn with_allowed(mut self, values: &'static [i64]) -> Self {
        self.allowed = Some(values);
        self
    }
}

/// An object dictionary: entries keyed by (index, subindex).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObjectDictionary {
    entries: BTreeMap<(u16, u8), Entry>,
}

impl ObjectDictionary {
    /// An empty dictionary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds or replaces an entry.
    pub fn insert(&mut self, index: u16, sub: u8, entry: Entry) {
        self.entries.insert((index, sub), entry);
    }

    /// Removes the entry at `index:sub` (a device without that object), returning it.
    pub fn remove(&mut self, index: u16, sub: u8) -> Option<Entry> {
        self.entries.remove(&(index, sub))
    }

    /// The entry at `index:sub`.
    pub fn entry(&self, index: u16, sub: u8) -> Option<&Entry> {
        self.entries.get(&(index, sub))
    }

    /// The value at `index:sub`.
    pub fn get(&self, index: u16, sub: u8) -> Option<&Value> {
        self.entries.get(&(index, sub)).map(|e| &e.value)
    }

    /// Whether any subindex of `index` exists.
    pub fn has_object(&self, index: u16) -> bool {
        self.entries
            .range((index, 0)..=(index, 255))
            .next()
            .is_some()
    }

    /// Iterates over all entries in (index, sub) order.
    pub fn iter(&self) -> impl Iterator<Item = ((u16, u8), &Entry)> {
        self.entries.iter().map(|(k, e)| (*k, e))
    }

    fn lookup(&self, index: u16, sub: u8) -> Result<&Entry, AbortCode> {
        match self.entries.get(&(index, sub)) {
            Some(e) => Ok(e),
            None if self.has_object(index) => Err(AbortCode::NO_SUBINDEX),
            None => Err(AbortCode::NO_OBJECT),
        }
    }

    /// Application-side write (no access check, but the type must match). Allocation-free for
    /// fixed-size types. Returns the abort code an SDO access would get on a type mismatch.
    pub fn set(&mut self, index: u16, sub: u8, value: Value) -> Result<(), AbortCode> {
        let e = match self.entries.get_mut(&(index, sub)) {
            Some(e) => e,
            None => return Err(AbortCode::NO_OBJECT),
        };
        if e.value.data_type() != value.data_type() {
            return Err(AbortCode::LENGTH_MISMATCH);
        }
        e.value = value;
        Ok(())
    }

    /// The u8 at `index:sub`, if it exists and is UNSIGNED8.
    pub fn get_u8(&self, index: u16, sub: u8) -> Option<u8> {
        match self.get(index, sub)? {
            Value::U8(v) => Some(*v),
            _ => None,
        }
    }
    /// The u16 at `index:sub`, if it exists and is UNSIGNED16.
    pub fn get_u16(&self, index: u16, sub: u8) -> Option<u16> {
        match self.get(index, sub)? {
            Value::U16(v) => Some(*v),
            _ => None,
        }
    }
    /// The i16 at `index:sub`, if it exists and is INTEGER16.
    pub fn get_i16(&self, index: u16, sub: u8) -> Option<i16> {
        match self.get(index, sub)? {
            Value::I16(v) => Some(*v),
            _ => None,
        }
    }
    /// The u32 at `index:sub`, if it exists and is UNSIGNED32.
    pub fn get_u32(&self, index: u16, sub: u8) -> Option<u32> {
        match self.get(index, sub)? {
            Value::U32(v) => Some(*v),
            _ => None,
        }
    }
    /// The i32 at `index:sub`, if it exists and is INTEGER32.
    pub fn get_i32(&self, index: u16, sub: u8) -> Option<i32> {
        match self.get(index, sub)? {
            Value::I32(v) => Some(*v),
            _ => None,
        }
    }
    /// The i8 at `index:sub`, if it exists and is INTEGER8.
    pub fn get_i8(&self, index: u16, sub: u8) -> Option<i8> {
        match self.get(index, sub)? {
            Value::I8(v) => Some(*v),
            _ => None,
        }
    }
    /// The f32 at `index:sub`, if it exists and is REAL32.
    pub fn get_f32(&self, index: u16, sub: u8) -> Option<f32> {
        match self.get(index, sub)? {
            Value::F32(v) => Some(*v),
            _ => None,
        }
    }

    /// SDO-side read: access-checked wire bytes appended to `out`.
    pub fn sdo_read(&self, index: u16, sub: u8, out: &mut Vec<u8>) -> Result<(), AbortCode> {
        let e = self.lookup(index, sub)?;
        if !e.access.readable() {
            return Err(AbortCode::WRITE_ONLY);
        }
        e.value.write_bytes(out);
        Ok(())
    }

    /// SDO-side write check (existence and access).
    pub fn sdo_check_write(&self, index: u16, sub: u8) -> Result<(), AbortCode> {
        let e = self.lookup(index, sub)?;
        if !e.access.writable() {
            return Err(AbortCode::READ_ONLY);
        }
        Ok(())
    }

    /// SDO-side write: access, length and range checked.
    pub fn sdo_write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        self.sdo_check_write(index, sub)?;
        let e = self
            .entries
            .get_mut(&(index, sub))
            .ok_or(AbortCode::NO_OBJECT)?;
        let v = Value::from_bytes(e.value.data_type(), data)?;
        if let (Some((lo, hi)), Some(x)) = (e.range, v.as_i64()) {
            if x < lo {
                return Err(AbortCode::VALUE_TOO_LOW);
            }
            if x > hi {
                return Err(AbortCode::VALUE_TOO_HIGH);
            }
        }
        if let (Some(allowed), Some(x)) = (e.allowed, v.as_i64())
            && !allowed.contains(&x)
        {
            return Err(AbortCode::INVALID_VALUE);
        }
        e.value = v;
        Ok(())
    }
}

impl ObjectAccess for ObjectDictionary {
    fn read(&mut self, index: u16, sub: u8, out: &mut Vec<u8>) -> Result<(), AbortCode> {
        self.sdo_read(index, sub, out)
    }
    fn check_write(&self, index: u16, sub: u8) -> Result<(), AbortCode> {
        self.sdo_check_write(index, sub)
    }
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        self.sdo_write(index, sub, data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(0x1000, 0, Entry::constant(Value::U32(0x0002_0192)));
        od.insert(0x6040, 0, Entry::rw(Value::U16(0)).mappable());
        od.insert(0x6041, 0, Entry::ro(Value::U16(0x40)).mappable());
        od.insert(0x6060, 0, Entry::rw(Value::I8(0)).with_range(-10, 10));
        od.insert(
            0x2000,
            0,
            Entry {
                value: Value::U32(0),
                access: Access::Wo,
                pdo_mappable: false,
                range: None,
                allowed: None,
            },
        );
        od
    }

    #[test]
    fn sdo_access_aborts_with_the_cia301_code_for_each_kind_of_bad_access() {
        let mut od = od();
        let mut out = Vec::new();
        assert_eq!(od.sdo_read(0x1234, 0, &mut out), Err(AbortCode::NO_OBJECT));
        assert_eq!(
            od.sdo_read(0x6040, 1, &mut out),
            Err(AbortCode::NO_SUBINDEX)
        );
        assert_eq!(od.sdo_read(0x2000, 0, &mut out), Err(AbortCode::WRITE_ONLY));
        assert_eq!(od.sdo_write(0x6041, 0, &[0, 0]), Err(AbortCode::READ_ONLY));
        assert_eq!(od.sdo_write(0x1000, 0, &[0; 4]), Err(AbortCode::READ_ONLY));
        assert_eq!(
            od.sdo_write(0x6040, 0, &[0]),
            Err(AbortCode::LENGTH_TOO_LOW)
        );
        assert_eq!(
            od.sdo_write(0x6040, 0, &[0; 3]),
            Err(AbortCode::LENGTH_TOO_HIGH)
        );
        assert_eq!(
            od.sdo_write(0x6060, 0, &[11]),
            Err(AbortCode::VALUE_TOO_HIGH)
        );
        assert_eq!(
            od.sdo_write(0x6060, 0, &[(-11i8) as u8]),
            Err(AbortCode::VALUE_TOO_LOW)
        );
        assert_eq!(od.sdo_write(0x6060, 0, &[8]), Ok(()));
        assert_eq!(od.get_i8(0x6060, 0), Some(8));
    }

    #[test]
    fn values_are_little_endian_on_the_wire() {
        let od = od();
        let mut out = Vec::new();
        od.sdo_read(0x1000, 0, &mut out).unwrap();
        assert_eq!(out, vec![0x92, 0x01, 0x02, 0x00]);
        assert_eq!(
            Value::from_bytes(DataType::I16, &[0xFE, 0xFF]),
            Ok(Value::I16(-2))
        );
    }

    #[test]
    fn application_writes_must_keep_the_entry_type() {
        let mut od = od();
        assert!(od.set(0x6041, 0, Value::U16(0x27)).is_ok());
        assert_eq!(
            od.set(0x6041, 0, Value::I32(1)),
            Err(AbortCode::LENGTH_MISMATCH)
        );
        assert_eq!(od.get_u16(0x6041, 0), Some(0x27));
    }
}
