//! The SDO server over an object dictionary fed arbitrary requests: at most one response per
//! request, always an 8-byte frame on 0x580 + node.
#![no_main]

use can_protocol::od::{Entry, ObjectDictionary, Value};
use can_protocol::sdo::SdoServer;
use can_protocol::{Instant, NodeId};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

mod common;

fuzz_target!(|data: &[u8]| {
    let node = NodeId::new(5).expect("valid");
    let mut od = ObjectDictionary::new();
    od.insert(0x1000, 0, Entry::constant(Value::U32(0x0002_0192)));
    od.insert(0x1008, 0, Entry::constant(Value::Str("fuzzed device name".into())));
    od.insert(0x2000, 0, Entry::rw(Value::Domain(vec![0; 16])));
    od.insert(0x2001, 0, Entry::rw(Value::Str(String::new())));
    od.insert(0x6040, 0, Entry::rw(Value::U16(0)));
    od.insert(0x6060, 0, Entry::rw(Value::I8(0)).with_range(-10, 10));
    let mut s = SdoServer::new(node, Duration::from_millis(3));
    let mut t = Instant::ZERO;
    for f in common::frames(data) {
        // Steer most frames onto the server's request id.
        let f = if f.id().raw() & 1 == 0 {
            can_protocol::Frame::new(can_protocol::node::sdo_rx_id(node), f.data()).unwrap_or(f)
        } else {
            f
        };
        s.on_frame(&f, &mut od, t);
        if let Some(r) = s.poll_transmit() {
            assert_eq!(r.id(), can_protocol::node::sdo_tx_id(node));
            assert_eq!(r.dlc(), 8);
        }
        assert!(s.poll_transmit().is_none());
        let _ = s.poll(t);
        t = t + Duration::from_millis(1);
    }
});
