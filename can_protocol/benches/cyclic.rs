//! Cost of the cyclic CANopen path per drive and of one bus cycle with two drives on the memory
//! bus: `cargo bench -p can_protocol --bench cyclic -- --warm-up-time 1 --measurement-time 3`.

use can_protocol::cia402::{
    DriveCommand, DriveDevice, DriveFeedback, DriveMaster, JointUnits, drive_tpdo_mapping,
};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::master::{BusMaster, DriveSpec, MasterConfig};
use can_protocol::node::{rpdo_id, tpdo_id};
use can_protocol::{CanBus, Instant, MemoryBus, MemoryPort, NodeId};
use criterion::{Criterion, black_box, criterion_group, criterion_main};
use std::time::Duration;

fn codec(c: &mut Criterion) {
    let node = NodeId::new(3).unwrap();
    let fb = DriveFeedback {
        statusword: 0x1237,
        position: 123_456,
        current: -42,
    };
    let tpdo = fb.encode(tpdo_id(1, node)).unwrap();
    c.bench_function("decode TPDO1 (statusword, position, current)", |b| {
        b.iter(|| DriveFeedback::decode(black_box(&tpdo)).unwrap())
    });
    let cmd = DriveCommand {
        controlword: 0x0F,
        target: 99_999,
    };
    c.bench_function("encode RPDO1 (controlword, target)", |b| {
        b.iter(|| black_box(&cmd).encode(rpdo_id(1, node)).unwrap())
    });
    let _ = drive_tpdo_mapping();
    let mut m = DriveMaster::new("j", JointUnits::default(), Duration::from_millis(100)).unwrap();
    m.enable();
    let mut t = 0u64;
    c.bench_function("DriveMaster::cycle (enabled)", |b| {
        b.iter(|| {
            t += 1;
            m.cycle(black_box(&fb), Instant::from_micros(t)).unwrap()
        })
    });
}

fn pump(port: &mut MemoryPort, d: &mut DriveDevice, now: Instant) {
    while let Some(r) = port.try_recv().unwrap() {
        if let Some(f) = r.frame()
            && d.on_frame(&f, now) == Some(DeviceEvent::Sync)
        {
            d.set_position_actual(d.target_position());
            d.process_sync();
        }
    }
    d.poll(now);
    while let Some(f) = d.poll_transmit() {
        port.send(&f).unwrap();
    }
}

fn bus_cycle(c: &mut Criterion) {
    let bus = MemoryBus::new("can0");
    let mut m = BusMaster::new(bus.attach(), MasterConfig::default());
    let mut devs = Vec::new();
    for node in [1u8, 2] {
        let node = NodeId::new(node).unwrap();
        m.add_drive(DriveSpec {
            joint: format!("j{node}"),
            node,
            units: JointUnits::default(),
        })
        .unwrap();
        let mut d = DriveDevice::new(node, DeviceConfig::default(), 5000);
        d.start(Instant::ZERO);
        devs.push((bus.attach(), d));
    }
    m.start(Instant::ZERO).unwrap();
    let mut t = Instant::ZERO;
    let mut step = |m: &mut BusMaster<MemoryPort>, t: Instant| {
        m.sync(t).unwrap();
        for (p, d) in devs.iter_mut() {
            pump(p, d, t);
        }
        m.receive(t, &mut |_| {}).unwrap();
        m.transmit(t).unwrap();
        for (p, d) in devs.iter_mut() {
            pump(p, d, t);
        }
        while m.next_event().is_some() {}
    };
    for k in 0..500 {
        if k == 400 {
            m.enable_all();
        }
        step(&mut m, t);
        t = t + Duration::from_millis(1);
    }
    assert!(m.all_enabled());
    c.bench_function(
        "bus cycle: SYNC + 2 drives (master and devices, memory bus)",
        |b| {
            b.iter(|| {
                step(&mut m, t);
                t = t + Duration::from_millis(1);
            })
        },
    );
}

criterion_group!(benches, codec, bus_cycle);
criterion_main!(benches);
