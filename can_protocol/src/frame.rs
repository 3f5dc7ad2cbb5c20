//! The classic CAN frame used throughout the crate: an 11-bit [`CanId`], 0..=8 data bytes and an
//! optional receive timestamp. `Copy`, no allocation.

use crate::time::Instant;
use std::fmt;

/// A validated 11-bit (standard) CAN identifier, 0x000..=0x7FF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct CanId(u16);

impl CanId {
    /// The largest standard identifier.
    pub const MAX: u16 = 0x7FF;

    /// `Some` if `raw` fits in 11 bits.
    pub const fn new(raw: u16) -> Option<Self> {
        if raw <= Self::MAX {
            Some(Self(raw))
        } else {
            None
        }
    }

    /// Builds an id from a value that is known at compile time to fit (const contexts).
    /// Values above 0x7FF are masked to 11 bits.
    pub const fn from_masked(raw: u16) -> Self {
        Self(raw & Self::MAX)
    }

    /// The raw 11-bit value.
    pub const fn raw(self) -> u16 {
        self.0
    }
}

impl fmt::Display for CanId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}", self.0)
    }
}

/// A classic CAN data frame (no RTR, no extended ids: CANopen uses neither here).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: CanId,
    len: u8,
    data: [u8; 8],
    timestamp: Option<Instant>,
}

impl Frame {
    /// A frame with `data` (at most 8 bytes); `None` if `data` is longer.
    pub fn new(id: CanId, data: &[u8]) -> Option<Self> {
        if data.len() > 8 {
            return None;
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Some(Self {
            id,
            len: data.len() as u8,
            data: buf,
            timestamp: None,
        })
    }

    /// A frame from a full 8-byte buffer of which the first `len` bytes are used;
    /// `None` if `len > 8`. Bytes past `len` are cleared.
    pub fn from_parts(id: CanId, data: [u8; 8], len: usize) -> Option<Self> {
        if len > 8 {
            return None;
        }
        let mut buf = data;
        buf[len..].fill(0);
        Some(Self {
            id,
            len: len as u8,
            data: buf,
            timestamp: None,
        })
    }

    /// An empty (DLC 0) frame, e.g. SYNC.
    pub const fn empty(id: CanId) -> Self {
        Self {
            id,
            len: 0,
            data: [0; 8],
            timestamp: None,
        }
    }

    /// The identifier.
    pub const fn id(&self) -> CanId {
        self.id
    }

    /// The data length code, 0..=8.
    pub const fn dlc(&self) -> usize {
        self.len as usize
    }

    /// The data bytes (`dlc()` of them).
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// The receive timestamp, if the transport set one.
    pub const fn timestamp(&self) -> Option<Instant> {
        self.timestamp
    }

    /// The same frame with a receive timestamp.
    pub const fn with_timestamp(mut self, t: Instant) -> Self {
        self.timestamp = Some(t);
        self
    }

    /// Equality of id and payload, ignoring the timestamp.
    pub fn same_content(&self, other: &Frame) -> bool {
        self.id == other.id && self.data() == other.data()
    }
}

impl fmt::Display for Frame {
    /// candump-style `ID#DATA`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn can_id_rejects_values_beyond_eleven_bits() {
        assert!(CanId::new(0x7FF).is_some());
        assert!(CanId::new(0x800).is_none());
        assert_eq!(CanId::from_masked(0xFFFF).raw(), 0x7FF);
    }

    #[test]
    fn frame_holds_at_most_eight_bytes_and_clears_unused_tail() {
        let id = CanId::new(0x181).unwrap();
        assert!(Frame::new(id, &[0; 9]).is_none());
        let f = Frame::from_parts(id, [1, 2, 3, 4, 5, 6, 7, 8], 3).unwrap();
        assert_eq!(f.data(), &[1, 2, 3]);
        assert_eq!(f, Frame::new(id, &[1, 2, 3]).unwrap());
        assert_eq!(f.to_string(), "181#010203");
    }
}
