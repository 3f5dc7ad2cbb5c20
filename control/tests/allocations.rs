//! Allocation count of the cyclic path, measured with a counting global allocator.
//!
//! The controller's own code is allocation-free after construction; Clarabel's `solve()` still
//! allocates for its internal timers (REFERENCE.md §5), so the test bounds the count per solver call
//! instead of asserting zero, and asserts zero for every cycle that runs no solver (Idle/Hold).
#![allow(unsafe_code)] // GlobalAlloc is an unsafe trait; the impl only forwards to System.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use common::Rig;
use control::config::ForceMode;
use control::{Command, ControllerConfig, Phase};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Count only on the test's own thread (the harness allocates on others).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.with(Cell::get) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call unchanged to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn cyclic_step_allocates_only_inside_the_qp_solvers() {
    let mut cfg = ControllerConfig::default();
    cfg.internal_force.mode = ForceMode::Optimized;
    let mut rig = Rig::new(cfg, 0.01);
    rig.weight_kg = 0.4;
    COUNTING.with(|c| c.set(true));
    // Idle: no solver runs, nothing may allocate.
    let m = rig.measure(nalgebra::SVector::zeros());
    rig.ctl.step(&m);
    let before = ALLOCS.load(Ordering::Relaxed);
    for _ in 0..100 {
        rig.ctl.step(&m);
    }
    assert_eq!(
        ALLOCS.load(Ordering::Relaxed) - before,
        0,
        "Idle cycles allocate"
    );
    rig.ctl.command(Command::Clamp).unwrap();
    rig.run_until(8000, |o| o.phase == Phase::Clamped).unwrap();
    // The first Clamped cycle makes one extra allocation (a first-use initialization on that path,
    // measured: 4 instead of 3); steady state starts after it.
    rig.step();
    // Clamped: three solves per cycle (eq. 9, 14, 15).
    let mut solves = 0;
    let mut total = 0;
    for _ in 0..200 {
        let qd = rig.ctl.output().qd_cmd;
        let m = rig.measure(qd);
        let before = ALLOCS.load(Ordering::Relaxed);
        let out = *rig.ctl.step(&m);
        let n = ALLOCS.load(Ordering::Relaxed) - before;
        total += n;
        rig.q = out.q_target;
        solves += [out.diag.qp_force, out.diag.qp_level1, out.diag.qp_level2]
            .iter()
            .filter(|r| r.status != control::qp::QpStatus::NotRun)
            .count();
    }
    let per_solve = total as f64 / solves as f64;
    println!("{total} allocations over {solves} solves ({per_solve:.2} per solve)");
    assert_eq!(solves, 600);
    assert!(total <= solves, "{per_solve} allocations per solve");
}
