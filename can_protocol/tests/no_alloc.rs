//! The cyclic path is allocation-free after construction: master SYNC/receive/transmit on a
//! memory bus plus the drive devices' SYNC processing, counted with a global allocator.
#![allow(unsafe_code)] // A counting global allocator needs `unsafe impl GlobalAlloc`; test-only.

use can_protocol::cia402::{DriveDevice, JointUnits};
use can_protocol::device::{DeviceConfig, DeviceEvent};
use can_protocol::master::{BusMaster, DriveSpec, MasterConfig, MasterHeartbeat};
use can_protocol::{CanBus, Instant, MemoryBus, MemoryPort, NodeId};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

struct Counting;
static COUNT: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    /// Count only on the measuring thread (the test harness allocates on its own threads).
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn armed() -> bool {
    ARMED.try_with(Cell::get).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if armed() {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded to the system allocator with the caller's layout.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: p was allocated by System with layout l.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if armed() {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded to the system allocator.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn pump(port: &mut MemoryPort, d: &mut DriveDevice, now: Instant) {
    while let Some(r) = port.try_recv().unwrap() {
        if let Some(f) = r.frame()
            && d.on_frame(&f, now) == Some(DeviceEvent::Sync)
        {
            if d.operation_enabled() {
                d.set_position_actual(d.target_position());
            }
            d.process_sync();
        }
    }
    d.poll(now);
    while let Some(f) = d.poll_transmit() {
        port.send(&f).unwrap();
    }
}

#[test]
fn a_thousand_cyclic_exchanges_with_two_enabled_drives_allocate_nothing() {
    let bus = MemoryBus::new("can0");
    // With the master heartbeat (sent with the SYNC) and the drives consuming it.
    let cfg = MasterConfig {
        master_heartbeat: Some(MasterHeartbeat {
            node: NodeId::new(127).unwrap(),
            period: Duration::from_millis(20),
            consumer_time: Duration::from_millis(100),
            abort_connection_option: 3,
            quick_stop_option: 6,
        }),
        ..MasterConfig::default()
    };
    let mut m = BusMaster::new(bus.attach(), cfg);
    let mut devs = Vec::new();
    for (j, node) in [("left_j1", 1u8), ("left_j2", 2)] {
        let node = NodeId::new(node).unwrap();
        m.add_drive(DriveSpec {
            joint: j.into(),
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
    let step =
        |m: &mut BusMaster<MemoryPort>, devs: &mut Vec<(MemoryPort, DriveDevice)>, t: Instant| {
            m.sync(t).unwrap();
            for (p, d) in devs.iter_mut() {
                pump(p, d, t);
            }
            m.receive(t, &mut |_| {}).unwrap();
            m.transmit(t).unwrap();
            for (p, d) in devs.iter_mut() {
                pump(p, d, t);
            }
            m.receive(t, &mut |_| {}).unwrap();
            while m.next_event().is_some() {}
        };
    for _ in 0..400 {
        step(&mut m, &mut devs, t);
        t = t + Duration::from_millis(1);
    }
    assert!(m.all_operational());
    m.enable_all();
    for _ in 0..50 {
        step(&mut m, &mut devs, t);
        t = t + Duration::from_millis(1);
    }
    assert!(m.all_enabled());
    let heartbeats = m.heartbeats_sent();
    COUNT.store(0, Ordering::SeqCst);
    ARMED.with(|a| a.set(true));
    for k in 0..1000 {
        m.set_target_rad(0, 1e-5 * k as f64).unwrap();
        step(&mut m, &mut devs, t);
        t = t + Duration::from_millis(1);
    }
    ARMED.with(|a| a.set(false));
    assert_eq!(
        COUNT.load(Ordering::SeqCst),
        0,
        "allocations in the cyclic path"
    );
    assert_eq!(
        m.heartbeats_sent() - heartbeats,
        50,
        "a heartbeat every 20 ms"
    );
    assert!(
        devs.iter()
            .all(|(_, d)| d.consumer_armed() && d.heartbeat_losses() == 0)
    );
    // The counter does count: one boxed value while armed is seen.
    ARMED.with(|a| a.set(true));
    let b = std::hint::black_box(Box::new(7u64));
    ARMED.with(|a| a.set(false));
    assert_eq!(*b, 7);
    assert_eq!(COUNT.load(Ordering::SeqCst), 1);
    assert!(m.all_enabled());
}
