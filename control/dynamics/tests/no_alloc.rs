//! After `new_data()`, no per-call function allocates: a counting global allocator proves it.
#![allow(unsafe_code)] // GlobalAlloc is an unsafe trait; the impl only forwards to System.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use dynamics::ExternalWrench;
use nalgebra::{SMatrix, SVector, Vector3};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Count only on the measuring thread (the test harness allocates on its own threads).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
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
fn thousand_cycles_of_every_algorithm_allocate_nothing() {
    let m = common::model();
    let mut d = m.new_data();
    let frames = common::FRAMES.map(|n| m.frame(n).unwrap());
    let mut j = SMatrix::<f64, 6, 14>::zeros();
    let mut mm = SMatrix::<f64, 14, 14>::zeros();
    let qd = SVector::<f64, 14>::from_element(0.3);
    let wrenches = [ExternalWrench {
        frame: frames[0],
        wrench: dynamics::Vec6::from_element(1.0),
    }];
    let point = Vector3::new(0.01, 0.0, 0.02);
    let mut checksum = 0.0;

    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    for k in 0..1000 {
        let q = SVector::<f64, 14>::from_element(0.001 * k as f64 - 0.3);
        m.update_kinematics(&mut d, &q);
        for f in frames {
            m.frame_jacobian(&d, f, &mut j);
            m.point_jacobian(&d, f, &point, &mut j);
            checksum += m.frame_pose(&d, f).translation.x + m.frame_velocity(&d, f, &qd)[0];
            checksum += m.frame_acceleration(&d, f, &qd, &qd)[3];
        }
        m.mass_matrix(&mut d, &q, &mut mm);
        checksum += mm[(0, 0)];
        checksum += m.rnea(&mut d, &q, &qd, &qd)[0];
        checksum += m.rnea_with_wrenches(&mut d, &q, &qd, &qd, &wrenches)[0];
        checksum += m.gravity_torque(&mut d, &q)[0];
        checksum += m.coriolis(&mut d, &q, &qd)[0];
        checksum += m.coriolis_transpose_qd(&mut d, &q, &qd)[0];
        checksum += m.forward_dynamics(&mut d, &q, &qd, &qd)[0];
        checksum += m.kinetic_energy(&mut d, &q, &qd) + m.potential_energy(&mut d, &q);
        checksum += m.tool_inertial(frames[1]).0;
        checksum += m.joint_mask(frames[2]).iter().filter(|b| **b).count() as f64;
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(checksum.is_finite());
    assert_eq!(
        after - before,
        0,
        "{} heap allocations in 1000 cycles",
        after - before
    );
}
