//! CANopen node ids and the predefined connection set (COB-IDs, CiA 301).

use crate::frame::CanId;
use crate::{Error, Result};
use std::fmt;

/// A CANopen node id, 1..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

impl NodeId {
    /// `Ok` for 1..=127, else [`Error::InvalidNodeId`].
    pub fn new(raw: u8) -> Result<Self> {
        if (1..=127).contains(&raw) {
            Ok(Self(raw))
        } else {
            Err(Error::InvalidNodeId {
                value: u32::from(raw),
            })
        }
    }

    /// The raw id.
    pub const fn raw(self) -> u8 {
        self.0
    }

    /// Index 0..=126 for per-node tables.
    pub const fn index(self) -> usize {
        self.0 as usize - 1
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// Function-code bases of the predefined connection set.
pub mod cob {
    /// NMT command (master → all).
    pub const NMT: u16 = 0x000;
    /// SYNC.
    pub const SYNC: u16 = 0x080;
    /// EMCY base (+ node).
    pub const EMCY: u16 = 0x080;
    /// TPDO1..4 bases (+ node), sent by the device.
    pub const TPDO: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
    /// RPDO1..4 bases (+ node), received by the device.
    pub const RPDO: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
    /// SDO server → client (response) base.
    pub const SDO_TX: u16 = 0x580;
    /// SDO client → server (request) base.
    pub const SDO_RX: u16 = 0x600;
    /// Heartbeat / boot-up base.
    pub const HEARTBEAT: u16 = 0x700;
}

const fn id(base: u16, node: NodeId) -> CanId {
    CanId::from_masked(base + node.0 as u16)
}

/// The NMT command id.
pub const NMT_ID: CanId = CanId::from_masked(cob::NMT);
/// The SYNC id.
pub const SYNC_ID: CanId = CanId::from_masked(cob::SYNC);

/// EMCY id of `node`.
pub const fn emcy_id(node: NodeId) -> CanId {
    id(cob::EMCY, node)
}
/// Default TPDO id of `node`; `n` is 1..=4 (clamped).
pub const fn tpdo_id(n: u8, node: NodeId) -> CanId {
    id(cob::TPDO[pdo_slot(n)], node)
}
/// Default RPDO id of `node`; `n` is 1..=4 (clamped).
pub const fn rpdo_id(n: u8, node: NodeId) -> CanId {
    id(cob::RPDO[pdo_slot(n)], node)
}
/// SDO response id (server → client) of `node`.
pub const fn sdo_tx_id(node: NodeId) -> CanId {
    id(cob::SDO_TX, node)
}
/// SDO request id (client → server) of `node`.
pub const fn sdo_rx_id(node: NodeId) -> CanId {
    id(cob::SDO_RX, node)
}
/// Heartbeat / boot-up id of `node`.
pub const fn heartbeat_id(node: NodeId) -> CanId {
    id(cob::HEARTBEAT, node)
}

const fn pdo_slot(n: u8) -> usize {
    match n {
        0 | 1 => 0,
        2 => 1,
        3 => 2,
        _ => 3,
    }
}

/// What a COB-ID of the predefined connection set is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobKind {
    /// NMT command.
    Nmt,
    /// SYNC.
    Sync,
    /// EMCY from a node.
    Emcy(NodeId),
    /// TPDO n (1..=4) from a node.
    Tpdo(u8, NodeId),
    /// RPDO n (1..=4) to a node.
    Rpdo(u8, NodeId),
    /// SDO response from a node's server.
    SdoResponse(NodeId),
    /// SDO request to a node's server.
    SdoRequest(NodeId),
    /// Heartbeat or boot-up from a node.
    Heartbeat(NodeId),
    /// Not in the predefined connection set (or node 0 where a node is needed).
    Other,
}

/// Classifies an id by the predefined connection set.
pub fn classify(id: CanId) -> CobKind {
    let raw = id.raw();
    if raw == cob::NMT {
        return CobKind::Nmt;
    }
    if raw == cob::SYNC {
        return CobKind::Sync;
    }
    let base = raw & 0x780;
    let Ok(node) = NodeId::new((raw & 0x7F) as u8) else {
        return CobKind::Other;
    };
    match base {
        0x080 => CobKind::Emcy(node),
        0x180 => CobKind::Tpdo(1, node),
        0x280 => CobKind::Tpdo(2, node),
        0x380 => CobKind::Tpdo(3, node),
        0x480 => CobKind::Tpdo(4, node),
        0x200 => CobKind::Rpdo(1, node),
        0x300 => CobKind::Rpdo(2, node),
        0x400 => CobKind::Rpdo(3, node),
        0x500 => CobKind::Rpdo(4, node),
        0x580 => CobKind::SdoResponse(node),
        0x600 => CobKind::SdoRequest(node),
        0x700 => CobKind::Heartbeat(node),
        _ => CobKind::Other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_ids_outside_1_to_127_are_rejected_with_the_value() {
        assert_eq!(NodeId::new(0), Err(Error::InvalidNodeId { value: 0 }));
        assert_eq!(NodeId::new(128), Err(Error::InvalidNodeId { value: 128 }));
        assert_eq!(NodeId::new(127).unwrap().raw(), 127);
    }

    #[test]
    fn predefined_connection_set_ids_classify_back_to_their_function_and_node() {
        for raw in 1..=127u8 {
            let n = NodeId::new(raw).unwrap();
            assert_eq!(classify(emcy_id(n)), CobKind::Emcy(n));
            for p in 1..=4 {
                assert_eq!(classify(tpdo_id(p, n)), CobKind::Tpdo(p, n));
                assert_eq!(classify(rpdo_id(p, n)), CobKind::Rpdo(p, n));
            }
            assert_eq!(classify(sdo_tx_id(n)), CobKind::SdoResponse(n));
            assert_eq!(classify(sdo_rx_id(n)), CobKind::SdoRequest(n));
            assert_eq!(classify(heartbeat_id(n)), CobKind::Heartbeat(n));
        }
        assert_eq!(classify(NMT_ID), CobKind::Nmt);
        assert_eq!(classify(SYNC_ID), CobKind::Sync);
        assert_eq!(tpdo_id(1, NodeId::new(5).unwrap()).raw(), 0x185);
        assert_eq!(sdo_rx_id(NodeId::new(40).unwrap()).raw(), 0x628);
        assert_eq!(classify(CanId::new(0x700).unwrap()), CobKind::Other);
        assert_eq!(classify(CanId::new(0x7E5).unwrap()), CobKind::Other);
    }
}
