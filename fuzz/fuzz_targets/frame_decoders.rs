//! Every pure decoder on arbitrary frames: EMCY, NMT, heartbeat monitor, CiA 402 PDOs, a generic
//! PDO mapping, SocketCAN error-frame decoding, COB-ID classification.
#![no_main]

use can_protocol::bus::socketcan::decode_error_frame;
use can_protocol::cia402::{DriveCommand, DriveFeedback};
use can_protocol::counters::RxCounters;
use can_protocol::emcy::Emcy;
use can_protocol::nmt::{NodeMonitor, decode_nmt};
use can_protocol::pdo::{MappedObject, PdoMapping, PdoType, PdoValue};
use can_protocol::{Instant, NodeId};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

mod common;

fuzz_target!(|data: &[u8]| {
    let mut counters = RxCounters::default();
    let mut mon = NodeMonitor::new();
    for raw in 1..=127u8 {
        if let Ok(n) = NodeId::new(raw) {
            mon.track(n, Some(Duration::from_millis(u64::from(raw))));
        }
    }
    let mapping = PdoMapping::new(&[
        MappedObject::new(0x2000, 1, PdoType::U8),
        MappedObject::new(0x2000, 2, PdoType::I8),
        MappedObject::new(0x2000, 3, PdoType::U16),
        MappedObject::new(0x2000, 4, PdoType::I32),
    ])
    .expect("8-byte mapping");
    let mut out = [PdoValue::U8(0); 4];
    for (k, f) in common::frames(data).enumerate() {
        let now = Instant::from_millis(k as u64);
        let _ = Emcy::decode(&f, &mut counters);
        let _ = decode_nmt(&f);
        let _ = DriveFeedback::decode(&f);
        let _ = DriveCommand::decode(&f);
        let _ = mapping.decode(f.id(), f.data(), &mut out);
        let _ = can_protocol::node::classify(f.id());
        let _ = mon.on_frame(&f, now);
        while mon.poll(now).is_some() {}
        let mut d8 = [0u8; 8];
        d8[..f.dlc()].copy_from_slice(f.data());
        let bits = u32::from_le_bytes([d8[0], d8[1], d8[2], d8[3]]);
        assert!(!decode_error_frame(bits, &d8).as_slice().is_empty());
    }
});
