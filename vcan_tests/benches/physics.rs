//! Cost of one simulated control cycle (10 substeps of arm, drive, contact and box physics), with the box
//! clamped between the pads and with the arms free of contact.

use criterion::{Criterion, criterion_group, criterion_main};
use vcan_tests::physics::setup::{DEFAULT_URDF, default_box_pose, load_robot, world_at_box};
use vcan_tests::physics::{JointMode, World, WorldParams};

fn servo_world(clearance: f64, mass_matrix_every_substep: bool) -> World {
    let robot = load_robot(DEFAULT_URDF).expect("robot description");
    let params = WorldParams {
        mass_matrix_every_substep,
        ..WorldParams::default()
    };
    let mut w = world_at_box(&robot, params, &default_box_pose(), clearance).expect("world");
    for i in 0..14 {
        w.set_joint_mode(i, JointMode::Servo).expect("joint index");
    }
    w
}

fn bench(c: &mut Criterion) {
    let mut free = servo_world(0.01, false);
    c.bench_function("physics_cycle_no_contact", |b| b.iter(|| free.step_cycle()));
    let mut free_m = servo_world(0.01, true);
    c.bench_function("physics_cycle_no_contact_crba_every_substep", |b| {
        b.iter(|| free_m.step_cycle())
    });
    // squeeze: targets 2 mm into the box on both sides (pads start 1 mm off the faces)
    let mut clamped = servo_world(-0.002, false);
    for _ in 0..200 {
        clamped.step_cycle();
    }
    assert!(
        clamped.truth().active_points.iter().all(|&n| n > 0),
        "pads must touch the box"
    );
    c.bench_function("physics_cycle_clamped", |b| b.iter(|| clamped.step_cycle()));
}

criterion_group!(benches, bench);
criterion_main!(benches);
