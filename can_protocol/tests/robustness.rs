//! No frame of any id, length or payload makes a decoder or state machine panic; malformed
//! frames are counted.

use can_protocol::bus::socketcan::decode_error_frame;
use can_protocol::cia402::{DriveCommand, DriveDevice, DriveFeedback, DriveMaster, JointUnits};
use can_protocol::device::DeviceConfig;
use can_protocol::emcy::Emcy;
use can_protocol::master::{BusMaster, DriveSpec, MasterConfig};
use can_protocol::nmt::{NodeMonitor, decode_nmt};
use can_protocol::od::{Entry, ObjectDictionary, Value};
use can_protocol::pdo::{MappedObject, PdoMapping, PdoType, PdoValue};
use can_protocol::sdo::SdoServer;
use can_protocol::{CanBus, CanId, Frame, Instant, MemoryBus, NodeId, SdoClient};
use proptest::prelude::*;
use std::time::Duration;

fn arb_frame() -> impl Strategy<Value = Frame> {
    (0u16..=0x7FF, proptest::collection::vec(any::<u8>(), 0..=8))
        .prop_map(|(id, d)| Frame::new(CanId::new(id).unwrap(), &d).unwrap())
}

/// Frames biased towards the ids a node-5 device and its master use.
fn arb_node5_frame() -> impl Strategy<Value = Frame> {
    let ids = prop_oneof![
        Just(0x000u16),
        Just(0x080),
        Just(0x085),
        Just(0x185),
        Just(0x205),
        Just(0x305),
        Just(0x585),
        Just(0x605),
        Just(0x705),
        0u16..=0x7FF
    ];
    let first = prop_oneof![
        any::<u8>(),
        Just(0x20),
        Just(0x21),
        Just(0x23),
        Just(0x40),
        Just(0x41),
        Just(0x43),
        Just(0x60),
        Just(0x70),
        Just(0x00),
        Just(0x10),
        Just(0x80),
        Just(0x01),
    ];
    (
        ids,
        first,
        proptest::collection::vec(any::<u8>(), 0..=7),
        any::<bool>(),
    )
        .prop_map(|(id, b0, rest, full)| {
            let mut d = vec![b0];
            d.extend(rest);
            if full {
                d.resize(8, 0);
            }
            Frame::new(CanId::new(id).unwrap(), &d).unwrap()
        })
}

fn od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    od.insert(0x1000, 0, Entry::constant(Value::U32(1)));
    od.insert(0x1008, 0, Entry::constant(Value::Str("x".repeat(40))));
    od.insert(0x2000, 0, Entry::rw(Value::Domain(vec![1, 2, 3])));
    od.insert(0x2001, 0, Entry::rw(Value::Str(String::new())));
    od.insert(0x6040, 0, Entry::rw(Value::U16(0)));
    od
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn pure_decoders_accept_any_frame(f in arb_frame(), bits in any::<u32>(), data in any::<[u8; 8]>()) {
        let mut c = can_protocol::counters::RxCounters::default();
        let _ = Emcy::decode(&f, &mut c);
        let _ = decode_nmt(&f);
        let _ = DriveFeedback::decode(&f);
        let _ = DriveCommand::decode(&f);
        let _ = can_protocol::node::classify(f.id());
        let m = PdoMapping::new(&[
            MappedObject::new(0x6041, 0, PdoType::U16),
            MappedObject::new(0x6064, 0, PdoType::I32),
            MappedObject::new(0x6078, 0, PdoType::I8),
        ]).unwrap();
        let mut out = [PdoValue::U8(0); 3];
        let r = m.decode(f.id(), f.data(), &mut out);
        prop_assert_eq!(r.is_ok(), f.dlc() == 7);
        let ev = decode_error_frame(bits, &data);
        prop_assert!(!ev.as_slice().is_empty());
    }

    #[test]
    fn sdo_client_survives_any_response_sequence(
        frames in proptest::collection::vec(arb_node5_frame(), 1..40),
        upload in any::<bool>(),
        len in 0usize..40,
    ) {
        let node = NodeId::new(5).unwrap();
        let mut c = SdoClient::with_max_transfer(node, Duration::from_millis(10), 64);
        let data = vec![0x5A; len];
        let mut t = Instant::ZERO;
        if upload { c.start_upload(0x1008, 0, t).unwrap() } else { c.start_download(0x2000, 0, &data, t).unwrap() }
        for f in &frames {
            c.on_frame(f, t);
            c.poll(t);
            let _ = c.poll_transmit();
            if let Some(r) = c.take_result() {
                prop_assert!(!c.is_busy());
                if let Ok(done) = r {
                    prop_assert!(c.data().len() <= 64);
                    prop_assert_eq!(done.index, if upload { 0x1008 } else { 0x2000 });
                }
                // Start another transfer after each result.
                let _ = c.start_upload(0x1000, 0, t);
            }
            t = t + Duration::from_millis(1);
        }
        // Every transfer ends within the timeout.
        c.poll(t + Duration::from_millis(11));
        prop_assert!(!c.is_busy());
    }

    #[test]
    fn sdo_server_answers_any_request_with_at_most_one_frame(frames in proptest::collection::vec(arb_node5_frame(), 1..60)) {
        let node = NodeId::new(5).unwrap();
        let mut s = SdoServer::new(node, Duration::from_millis(5));
        let mut od = od();
        let mut t = Instant::ZERO;
        for f in &frames {
            s.on_frame(f, &mut od, t);
            if let Some(r) = s.poll_transmit() {
                prop_assert_eq!(r.id().raw(), 0x585);
                prop_assert_eq!(r.dlc(), 8);
            }
            prop_assert!(s.poll_transmit().is_none());
            s.poll(t);
            t = t + Duration::from_millis(1);
        }
    }

    #[test]
    fn drive_device_and_monitor_survive_any_traffic(frames in proptest::collection::vec(arb_node5_frame(), 1..80)) {
        let node = NodeId::new(5).unwrap();
        let mut d = DriveDevice::new(node, DeviceConfig::default(), 1000);
        let mut mon = NodeMonitor::new();
        mon.track(node, Some(Duration::from_millis(3)));
        let mut t = Instant::ZERO;
        d.start(t);
        for f in &frames {
            let _ = d.on_frame(f, t);
            d.process_sync();
            d.poll(t);
            while d.poll_transmit().is_some() {}
            let _ = mon.on_frame(f, t);
            while mon.poll(t).is_some() {}
            t = t + Duration::from_millis(1);
        }
        let _ = d.statusword();
    }

    #[test]
    fn bus_master_survives_any_traffic(frames in proptest::collection::vec(arb_node5_frame(), 1..80)) {
        let bus = MemoryBus::new("can0");
        let mut inject = bus.attach();
        let mut m = BusMaster::new(bus.attach(), MasterConfig::default());
        m.add_drive(DriveSpec { joint: "j".into(), node: NodeId::new(5).unwrap(), units: JointUnits::default() }).unwrap();
        let mut t = Instant::ZERO;
        m.start(t).unwrap();
        m.enable_all();
        for f in &frames {
            inject.send(f).unwrap();
            m.sync(t).unwrap();
            m.receive(t, &mut |_| {}).unwrap();
            m.transmit(t).unwrap();
            while m.next_event().is_some() {}
            t = t + Duration::from_micros(500);
        }
        while inject.try_recv().unwrap().is_some() {}
    }

    #[test]
    fn drive_master_accepts_any_statusword_sequence(sws in proptest::collection::vec(any::<u16>(), 1..50), pos in any::<i32>()) {
        let mut m = DriveMaster::new("j", JointUnits::default(), Duration::from_millis(5)).unwrap();
        m.enable();
        for (k, sw) in sws.iter().enumerate() {
            let fb = DriveFeedback { statusword: *sw, position: pos, current: 0 };
            if let Ok(c) = m.cycle(&fb, Instant::from_millis(k as u64))
                && !m.is_enabled()
            {
                prop_assert_eq!(c.command.target, pos);
            }
        }
    }
}

#[test]
fn malformed_frames_are_counted_per_kind() {
    let node = NodeId::new(5).unwrap();
    let mut d = DriveDevice::new(node, DeviceConfig::default(), 1000);
    d.start(Instant::ZERO);
    let f = |id: u16, data: &[u8]| Frame::new(CanId::new(id).unwrap(), data).unwrap();
    d.on_frame(&f(0x000, &[0x01]), Instant::ZERO); // NMT of 1 byte
    d.on_frame(&f(0x000, &[0x07, 5]), Instant::ZERO); // unknown NMT command
    d.on_frame(&f(0x605, &[0x40, 0, 0x10]), Instant::ZERO); // short SDO
    d.on_frame(&f(0x080, &[1, 2]), Instant::ZERO); // SYNC with 2 bytes
    let c = d.device().counters();
    assert_eq!(c.malformed_nmt, 2);
    assert_eq!(c.malformed_sdo, 1);
    assert_eq!(c.malformed_sync, 1);
    assert_eq!(c.total(), 4);
}

fn arb_value() -> impl Strategy<Value = PdoValue> {
    prop_oneof![
        any::<u8>().prop_map(PdoValue::U8),
        any::<i8>().prop_map(PdoValue::I8),
        any::<u16>().prop_map(PdoValue::U16),
        any::<i16>().prop_map(PdoValue::I16),
        any::<u32>().prop_map(PdoValue::U32),
        any::<i32>().prop_map(PdoValue::I32),
    ]
}

proptest! {
    #[test]
    fn any_mapping_that_fits_round_trips_its_values(values in proptest::collection::vec(arb_value(), 0..=8)) {
        // Keep the prefix that fits in 8 bytes.
        let mut used = 0;
        let vals: Vec<PdoValue> = values
            .into_iter()
            .take_while(|v| {
                used += v.ty().bytes();
                used <= 8
            })
            .collect();
        let objs: Vec<MappedObject> = vals
            .iter()
            .enumerate()
            .map(|(i, v)| MappedObject::new(0x2000, i as u8 + 1, v.ty()))
            .collect();
        let m = PdoMapping::new(&objs).unwrap();
        let id = CanId::new(0x181).unwrap();
        let f = m.encode(id, &vals).unwrap();
        prop_assert_eq!(f.dlc(), m.byte_len());
        let mut out = [PdoValue::U8(0); 8];
        let n = m.decode(id, f.data(), &mut out).unwrap();
        prop_assert_eq!(&out[..n], &vals[..]);
    }

    #[test]
    fn joint_positions_round_trip_through_counts_within_one_count(
        q in -10.0f64..10.0,
        cpr in 1u32..(1 << 20),
        gear in 1.0f64..200.0,
        dir in prop_oneof![Just(1i8), Just(-1i8)],
        offset in -3.2f64..3.2,
    ) {
        let u = JointUnits { counts_per_rev: cpr, gear_ratio: gear, direction: dir, offset_rad: offset, ..JointUnits::default() };
        if let Ok(c) = u.rad_to_counts("j", q) {
            let back = u.counts_to_rad(c);
            let one_count = std::f64::consts::TAU / (f64::from(cpr) * gear);
            prop_assert!((back - q).abs() <= 0.5 * one_count + 1e-9);
        }
    }
}

#[test]
fn rejected_frame_counts_survive_a_node_reboot() {
    // Issue 21: `frames_rejected` fell 2050 → 1846 when a node rebooted: the unexpected-SDO count
    // lived in the node's SDO client, which a boot-up replaces.
    let bus = MemoryBus::new("can0");
    let mut inject = bus.attach();
    let mut m = BusMaster::new(bus.attach(), MasterConfig::default());
    m.add_drive(DriveSpec {
        joint: "j".into(),
        node: NodeId::new(5).unwrap(),
        units: JointUnits::default(),
    })
    .unwrap();
    let f = |id: u16, data: &[u8]| Frame::new(CanId::new(id).unwrap(), data).unwrap();
    let mut t = Instant::ZERO;
    m.start(t).unwrap();
    let mut last = 0;
    for round in 0..3 {
        // SDO responses nobody asked for (no transfer runs while the node is booting).
        for _ in 0..20 {
            inject
                .send(&f(0x585, &[0x60, 0, 0x10, 0, 0, 0, 0, 0]))
                .unwrap();
        }
        m.receive(t, &mut |_| {}).unwrap();
        let before_boot = m.counters().total();
        assert!(
            before_boot >= last + 20,
            "round {round}: {before_boot} after {last}"
        );
        // The node reboots (boot-up heartbeat): its SDO client is replaced.
        inject.send(&f(0x705, &[0x00])).unwrap();
        m.receive(t, &mut |_| {}).unwrap();
        let after_boot = m.counters().total();
        assert!(
            after_boot >= before_boot,
            "round {round}: counters went down at a reboot: {before_boot} → {after_boot}"
        );
        last = after_boot;
        while m.next_event().is_some() {}
        while inject.try_recv().unwrap().is_some() {}
        t = t + Duration::from_millis(1);
    }
    assert_eq!(m.counters().unexpected_sdo + m.counters().malformed_sdo, 60);
}
