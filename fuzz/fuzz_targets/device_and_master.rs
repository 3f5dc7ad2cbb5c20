//! A CiA 402 drive device and a bus master on one memory bus, with arbitrary frames injected:
//! neither panics, whatever arrives.
#![no_main]

use can_protocol::cia402::{DriveDevice, JointUnits};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::master::{BusMaster, DriveSpec, MasterConfig};
use can_protocol::{CanBus, Instant, MemoryBus, NodeId};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

mod common;

fuzz_target!(|data: &[u8]| {
    let bus = MemoryBus::new("can0");
    let mut inject = bus.attach();
    let mut dport = bus.attach();
    let node = NodeId::new(5).expect("valid");
    // The rated current of `JointUnits::default()`: the master's read-back check (0x6075) lets
    // the bring-up reach operation.
    let mut dev = DriveDevice::new(node, DeviceConfig::default(), 5000);
    let mut m = BusMaster::new(bus.attach(), MasterConfig::default());
    m.add_drive(DriveSpec {
        joint: "fuzz_j".into(),
        node,
        units: JointUnits::default(),
    })
    .expect("valid drive");
    let mut t = Instant::ZERO;
    dev.start(t);
    m.start(t).expect("memory bus send");
    m.enable_all();
    for f in common::frames(data) {
        let f = if f.id().raw() & 0x700 == 0x700 {
            // Bias a share of the frames to node 5's ids.
            can_protocol::Frame::new(
                can_protocol::CanId::from_masked((f.id().raw() & 0x780) | 5),
                f.data(),
            )
            .unwrap_or(f)
        } else {
            f
        };
        inject.send(&f).expect("memory bus send");
        m.sync(t).expect("memory bus send");
        while let Ok(Some(r)) = dport.try_recv() {
            if let Some(fr) = r.frame()
                && dev.on_frame(&fr, t) == Some(DeviceEvent::Sync)
            {
                dev.process_sync();
            }
        }
        dev.poll(t);
        while let Some(out) = dev.poll_transmit() {
            dport.send(&out).expect("memory bus send");
        }
        m.receive(t, &mut |_| {}).expect("memory bus recv");
        m.transmit(t).expect("memory bus send");
        while m.next_event().is_some() {}
        while let Ok(Some(_)) = inject.try_recv() {}
        t = t + Duration::from_micros(700);
    }
});
