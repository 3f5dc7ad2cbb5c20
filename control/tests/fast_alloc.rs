//! Zero heap allocations per cycle with the fast solvers: the full `Controller` (observer, dynamics,
//! grasp maps, eq. 9, admittances, HQP) over thousands of cycles of a disturbed clamping run,
//! counted by a counting global allocator.
#![allow(unsafe_code)] // GlobalAlloc is an unsafe trait; the impl only forwards to System.

mod common;
mod fast_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use control::Phase;
use control::qp::QpStatus;

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Count only on the test's own thread, and only inside `Controller::step`.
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
fn full_controller_with_fast_solvers_allocates_nothing_over_a_disturbed_clamping_run() {
    let mut cfg = fast_support::scenario_config();
    // With the bounds for the true joint (servo deflection, braking at a bound) on: the rig's
    // pushes drive left_j3 onto its bound.
    cfg.servo.stiffness = Some([
        4000.0, 4000.0, 2500.0, 2500.0, 1000.0, 800.0, 500.0, 4000.0, 4000.0, 2500.0, 2500.0,
        1000.0, 800.0, 500.0,
    ]);
    cfg.hqp.limit_approach_time = 0.02;
    let (hqp, force) = control::fast::fast_solvers(&cfg).unwrap();
    let mut rig = fast_support::clamped_rig(cfg, hqp, force);
    let cycles = 12_000;
    let mut solves = [0usize; 3];
    let mut allocating_cycles = 0;
    let mut total = 0;
    for k in 0..cycles {
        fast_support::apply_disturbance(&mut rig, k);
        let qd = rig.ctl.output().qd_cmd;
        let m = rig.measure(qd);
        let before = ALLOCS.load(Ordering::Relaxed);
        COUNTING.with(|c| c.set(true));
        let out = *rig.ctl.step(&m);
        COUNTING.with(|c| c.set(false));
        let n = ALLOCS.load(Ordering::Relaxed) - before;
        total += n;
        if n > 0 {
            allocating_cycles += 1;
            println!(
                "cycle {k}: {n} allocations, eq. (9) report {:?}",
                out.diag.qp_force
            );
        }
        rig.q = out.q_target;
        for (s, r) in
            solves
                .iter_mut()
                .zip([out.diag.qp_force, out.diag.qp_level1, out.diag.qp_level2])
        {
            assert!(r.status.is_ok(), "cycle {k}: {r:?}");
            *s += usize::from(r.status != QpStatus::NotRun);
        }
    }
    println!(
        "{total} allocations in {allocating_cycles} of {cycles} cycles; solves (eq. 9, 14, 15) = {solves:?}"
    );
    assert_eq!(rig.ctl.phase(), Phase::Clamped, "stays clamped");
    assert_eq!(solves, [cycles; 3], "all three problems solved every cycle");
    assert_eq!(total, 0, "heap allocations on the cyclic path");
}

#[test]
fn full_controller_allocates_nothing_at_f_max_and_in_overload() {
    // The box weight of the clamped rig is stepped through the modelled capacity 2 μ f_max / g =
    // 2.45 kg (μ 0.15, f_max 80 N): just below (the optimum near f_max), at it, just above, and far
    // beyond (eq. 9 infeasible: squeeze at f_max), with the arm disturbances running. Eq. (9) must
    // give its verdict without Clarabel (which allocates once per solve).
    let cfg = fast_support::scenario_config();
    let f_max = cfg.contact.f_max;
    let (hqp, force) = control::fast::fast_solvers(&cfg).unwrap();
    let mut rig = fast_support::clamped_rig(cfg, hqp, force);
    let weights = [2.2, 2.35, 2.42, 2.45, 2.5, 3.0, 4.0, 6.0, 2.0, 4.0, 2.4];
    let mut total = 0;
    let (mut infeasible, mut near) = (0, 0);
    let mut k = 0;
    for &w in &weights {
        for _ in 0..800 {
            fast_support::apply_disturbance(&mut rig, k);
            rig.weight_kg = w;
            let qd = rig.ctl.output().qd_cmd;
            let m = rig.measure(qd);
            let before = ALLOCS.load(Ordering::Relaxed);
            COUNTING.with(|c| c.set(true));
            let out = *rig.ctl.step(&m);
            COUNTING.with(|c| c.set(false));
            let n = ALLOCS.load(Ordering::Relaxed) - before;
            if n > 0 {
                println!(
                    "cycle {k} ({w} kg): {n} allocations, eq. (9) report {:?}",
                    out.diag.qp_force
                );
            }
            total += n;
            rig.q = out.q_target;
            let s = out.diag.qp_force.status;
            assert!(
                s.is_ok() || s == QpStatus::Infeasible,
                "cycle {k} ({w} kg): eq. (9) {s:?}"
            );
            infeasible += usize::from(s == QpStatus::Infeasible);
            near += usize::from(s.is_ok() && out.diag.w_r_opt[3] > 0.9 * f_max);
            assert!(out.diag.qp_level1.status.is_ok(), "cycle {k}: level 1");
            k += 1;
        }
    }
    println!(
        "{total} allocations in {k} cycles at and beyond f_max: {infeasible} cycles eq. (9) \
         infeasible, {near} solved with the optimum above 0.9 f_max"
    );
    assert_eq!(rig.ctl.phase(), Phase::Clamped, "stays clamped");
    assert!(infeasible > 3000, "overload cycles: {infeasible}");
    assert!(near > 500, "cycles near f_max: {near}");
    assert_eq!(
        total, 0,
        "heap allocations on the cyclic path at f_max and in overload"
    );
}
