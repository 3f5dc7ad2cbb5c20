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

#[test]
fn the_clamped_cyclic_path_of_engine_controller_and_bus_allocates_nothing() {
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
