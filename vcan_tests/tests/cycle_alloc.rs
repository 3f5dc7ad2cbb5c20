//! The daemon's cyclic path allocates nothing: thousands of cycles of the engine (SYNC, PDO
//! gathering, fault checks, controller step with the default dense solvers, RPDOs) against the
//! emulated robot on the in-memory bus, clamped, counted by a global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use clampd::rt::EngineState;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{Simulation, shipped_config};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator; only counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The counter sees every thread: the tests of this file run one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn the_clamped_cyclic_path_of_engine_controller_and_bus_allocates_nothing() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(
        "name = \"alloc\"\nduration = 3.0\n[[event]]\nat = 0.0\nkind = \"clamp\"\n",
        "alloc",
    )
    .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    sim.engine_mut()
        .apply_command(&clampd::rt::Command::Clamp)
        .expect("clamp accepted");
    sim.run_bare_cycles(2000);
    assert_eq!(
        sim.engine().state(),
        EngineState::Clamped,
        "the box is clamped before counting"
    );
    let before = ALLOCS.load(Ordering::Relaxed);
    assert!(before > 0, "the counter sees the start-up's allocations");
    sim.run_bare_cycles(3000);
    let n = ALLOCS.load(Ordering::Relaxed) - before;
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    assert_eq!(n, 0, "{n} heap allocations in 3000 clamped cycles");
}

#[test]
fn the_cyclic_path_allocates_nothing_with_the_squeeze_at_f_max_and_eq9_in_overload() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // A 3.5 kg box on a grippy surface (true μ 0.5) against the modelled μ 0.15: its weight is
    // beyond the modelled capacity 2 μ f_max / g = 2.45 kg, so eq. (9) is infeasible every cycle
    // and the squeeze sits at f_max (80 N), which the true friction holds. Before issue 14 the
    // dense eq. (9) fell back to Clarabel here (one allocation per cycle).
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(
        "name = \"alloc_overload\"\nduration = 10.0\n\
         [object]\nmass = 3.5\nmu = 0.5\n\
         [[event]]\nat = 0.0\nkind = \"clamp\"\n\
         [[event]]\nat = 1.5\nkind = \"remove_support\"\n\
         [[event]]\nat = 2.5\nkind = \"tare_object\"\n",
        "alloc_overload",
    )
    .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    sim.run_cycles(3500).expect("runs");
    assert_eq!(sim.engine().state(), EngineState::Clamped, "clamped");
    let before = ALLOCS.load(Ordering::Relaxed);
    let mut infeasible = 0;
    let mut squeeze_sum = 0.0_f64;
    for k in 0..3000 {
        let b = ALLOCS.load(Ordering::Relaxed);
        sim.run_bare_cycles(1);
        let a = ALLOCS.load(Ordering::Relaxed) - b;
        let d = &sim.engine().output().diag;
        if a > 0 {
            println!(
                "cycle {k}: {a} allocations, eq. (9) {:?}, squeeze {:.2} N, flags {:#x}",
                d.qp_force,
                d.squeeze_force,
                sim.engine().output().flags.0
            );
        }
        infeasible += usize::from(d.qp_force.status == control::qp::QpStatus::Infeasible);
        squeeze_sum += d.squeeze_force;
    }
    let n = ALLOCS.load(Ordering::Relaxed) - before;
    let f_max = sim.engine().controller().config().contact.f_max;
    let mean = squeeze_sum / 3000.0;
    println!(
        "{n} allocations in 3000 cycles; eq. (9) infeasible in {infeasible}, mean squeeze {mean:.2} N"
    );
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    assert!(
        infeasible > 2900,
        "eq. (9) infeasible in {infeasible} of 3000 cycles"
    );
    assert!(
        (0.95 * f_max..=1.05 * f_max).contains(&mean),
        "squeeze at f_max: mean {mean:.2} N"
    );
    assert_eq!(n, 0, "{n} heap allocations in 3000 overload cycles");
}

/// A drive bus that is off for good (can4, the master's controller bus-off on the in-memory bus):
/// every cycle's SYNC and RPDO sends to it fail with `BusOff`, the engine has latched Fault and
/// holds. Those failing sends allocated the error's bus name on every cycle (issue 18: 2 per
/// cycle); the name is now shared (`can_protocol::BusName`).
#[test]
fn the_cyclic_path_allocates_nothing_while_a_bus_is_off() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(
        "name = \"alloc_bus_off\"\nduration = 3.0\n[[event]]\nat = 0.0\nkind = \"clamp\"\n",
        "alloc_bus_off",
    )
    .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    sim.engine_mut()
        .apply_command(&clampd::rt::Command::Clamp)
        .expect("clamp accepted");
    sim.run_bare_cycles(2000);
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    let t = sim.emulator().world().time();
    let emulator = sim.engine_mut().pump_mut().emulator_mut();
    emulator.wire_memory_bus_faults();
    emulator.add_fault(vcan_tests::emulator::Fault::BusOff {
        bus: 4,
        at: t,
        until: f64::INFINITY,
    });
    // The bus goes off and the engine latches the fault (its log record, state change).
    sim.run_bare_cycles(100);
    assert_eq!(sim.engine().state(), EngineState::Fault, "bus-off latched");
    let before = ALLOCS.load(Ordering::Relaxed);
    sim.run_bare_cycles(2000);
    let n = ALLOCS.load(Ordering::Relaxed) - before;
    assert_eq!(sim.engine().state(), EngineState::Fault);
    assert_eq!(n, 0, "{n} heap allocations in 2000 bus-off cycles");
}
