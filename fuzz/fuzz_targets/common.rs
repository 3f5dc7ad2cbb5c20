//! Shared input decoding: the fuzz input is a sequence of 11-byte records
//! `[id lo, id hi, len, d0..d7]` turned into classic CAN frames (id masked to 11 bits, length
//! taken modulo 9), so every byte string is a valid frame sequence.

use can_protocol::{CanId, Frame};

pub fn frames(data: &[u8]) -> impl Iterator<Item = Frame> + '_ {
    data.chunks_exact(11).map(|c| {
        let id = CanId::from_masked(u16::from_le_bytes([c[0], c[1]]));
        let len = usize::from(c[2] % 9);
        let mut d = [0u8; 8];
        d.copy_from_slice(&c[3..11]);
        Frame::from_parts(id, d, len).unwrap_or(Frame::empty(id))
    })
}
