//! The physics cycle and the emulator's SYNC rounds do not allocate after construction (counting global
//! allocator, this thread only).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use vcan_tests::physics::setup::{
    DEFAULT_URDF, default_box_pose, initial_configuration, load_robot,
};
use vcan_tests::physics::{BoxWrench, JointMode, NJ, World, WorldParams};

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

struct Counting;

// SAFETY: forwards to the system allocator; the counter is a thread-local Cell (no allocation).
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    COUNT.with(|c| c.get())
}

#[test]
fn physics_cycles_with_clamped_box_do_not_allocate() {
    let robot = load_robot(DEFAULT_URDF).expect("robot");
    let params = WorldParams::default();
    let pose = default_box_pose();
    let q_touch = initial_configuration(&robot, &params, &pose, 0.001).expect("ik");
    let q_squeeze = initial_configuration(&robot, &params, &pose, -0.004).expect("ik");
    let mut w = World::new(&robot, params, &q_touch, &pose).expect("world");
    for i in 0..NJ {
        w.set_joint_mode(i, JointMode::Servo).expect("joint");
    }
    w.add_box_wrench(BoxWrench {
        wrench: nalgebra::Vector6::new(0.0, 0.0, 0.0, 1.0, 0.0, 0.0),
        start: 0.1,
        end: 0.2,
    })
    .expect("wrench");
    w.remove_support_at(0.25);
    let before = allocations();
    for c in 1..=400 {
        let a = (c as f64 / 200.0).min(1.0);
        w.set_targets(&(q_touch + (q_squeeze - q_touch) * a));
        w.step_cycle();
        let _ = w.measured_wrench(0);
        let _ = w.current_permille(3);
    }
    let after = allocations();
    assert!(
        w.truth().active_points.iter().all(|&n| n > 0),
        "pads in contact"
    );
    assert_eq!(
        after - before,
        0,
        "{} allocations in 400 cycles",
        after - before
    );
}

#[test]
fn emulator_sync_rounds_do_not_allocate() {
    use can_protocol::master::{BusMaster, DriveSpec, Master, MasterConfig};
    use can_protocol::{Instant, MemoryBus, NodeId};
    use vcan_tests::emulator::{Emulator, EmulatorConfig, Topology};
    use vcan_tests::physics::setup::world_at_box;
    let robot = load_robot(DEFAULT_URDF).expect("robot");
    let world =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    let topo = Topology::default();
    let buses: Vec<MemoryBus> = (0..topo.bus_count)
        .map(|i| MemoryBus::new(&format!("can{i}")))
        .collect();
    let mut emu = Emulator::new(
        buses.iter().map(|b| b.attach()).collect(),
        world,
        EmulatorConfig::default(),
    )
    .expect("emulator");
    let mut master = Master::new();
    for b in &buses {
        master.add_bus(BusMaster::new(b.attach(), MasterConfig::default()));
    }
    for j in 0..NJ {
        let p = topo.joint(j).expect("placement");
        let spec = DriveSpec {
            joint: format!("joint{j}"),
            node: NodeId::new(p.node).expect("node"),
            units: emu.joint_units(j).expect("units").clone(),
        };
        master.add_drive(p.bus, spec).expect("drive");
    }
    let mut cycle = 0u64;
    let mut step = |master: &mut Master<_>, emu: &mut Emulator<_>| {
        let now = Instant::from_micros(cycle * 1000);
        master.sync(now).expect("sync");
        emu.poll(now);
        master.receive(now, &mut |_, _| {}).expect("receive");
        master.transmit(now).expect("transmit");
        emu.poll(now);
        while master.next_event().is_some() {}
        cycle += 1;
    };
    master.start(Instant::ZERO).expect("start");
    for _ in 0..3000 {
        step(&mut master, &mut emu);
        if master.all_operational() {
            break;
        }
    }
    master.enable_all();
    for _ in 0..500 {
        step(&mut master, &mut emu);
        if master.all_enabled() {
            break;
        }
    }
    assert!(master.all_enabled());
    // warm-up: queues reach their steady size
    for _ in 0..200 {
        step(&mut master, &mut emu);
    }
    let rounds = emu.counters().rounds;
    for _ in 0..200 {
        let now = Instant::from_micros(cycle * 1000);
        master.sync(now).expect("sync");
        let a0 = allocations();
        emu.poll(now);
        let a1 = allocations();
        master.receive(now, &mut |_, _| {}).expect("receive");
        master.transmit(now).expect("transmit");
        let a2 = allocations();
        emu.poll(now);
        let a3 = allocations();
        cycle += 1;
        assert_eq!(
            (a1 - a0) + (a3 - a2),
            0,
            "the emulator allocated in cycle {cycle}"
        );
    }
    assert_eq!(emu.counters().rounds - rounds, 200);
}
