//! The cyclic path (device sample → accept both TPDOs → finish_cycle, with filter and a tare
//! running) performs no heap allocation after construction.

mod common;

use common::*;
use ft_sensor::{FtDriver, SensorDevice};
use nalgebra::{Rotation3, Vector6};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator and only counts calls.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn two_thousand_cycles_allocate_nothing() {
    let mut cfg = config();
    cfg.filter_cutoff_hz = Some(50.0);
    let cal = coupled_calibration();
    let mut dev = SensorDevice::new(cfg.sensor.node, cal.clone());
    let mut drv = FtDriver::new(cfg.clone(), cal).expect("valid");
    let poses = orientations();
    drv.start_tare(100).expect("tare");
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(
        before > 0,
        "the counting allocator sees the set-up allocations"
    );
    let mut sum = 0.0;
    for k in 0..2000usize {
        let r: &Rotation3<f64> = &poses[k % poses.len()];
        let push = Vector6::new(0.0, 0.0, 0.0, -((k % 20) as f64), 0.0, 0.0);
        let w = true_reading(&cfg, r, &push);
        let f = dev.sample(&w).expect("finite");
        drv.accept(f.tpdo1.0, &f.tpdo1.1);
        if k % 97 != 0 {
            drv.accept(f.tpdo2.0, &f.tpdo2.1); // now and then a missing TPDO2
        }
        let out = drv.finish_cycle(r);
        sum += out.wrench[3] + out.conditions.len() as f64;
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert!(sum.is_finite());
    assert_eq!(after - before, 0, "allocations in the cyclic path");
}
