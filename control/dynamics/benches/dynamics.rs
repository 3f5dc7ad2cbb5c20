//! Per-cycle costs of the dynamics the controller needs, for all 14 joints of the dual arm.
//!
//! `cargo bench -p dynamics --bench dynamics -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use dynamics::DualArmModel;
use nalgebra::{SMatrix, SVector};

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../config/robot/dual_arm.urdf"
);

fn state() -> (SVector<f64, 14>, SVector<f64, 14>, SVector<f64, 14>) {
    let q = SVector::from_fn(|i, _| 0.3 * ((i as f64) * 0.7).sin() - 0.4);
    let qd = SVector::from_fn(|i, _| 0.8 * ((i as f64) * 1.3).cos());
    let qdd = SVector::from_fn(|i, _| 2.0 * ((i as f64) * 0.4).sin());
    (q, qd, qdd)
}

fn bench(c: &mut Criterion) {
    let model = DualArmModel::dual_arm_from_urdf_file(URDF).expect("project URDF");
    let mut data = model.new_data();
    let frames = ["left_pad", "right_pad", "left_ft_sensor", "right_ft_sensor"]
        .map(|n| model.frame(n).unwrap());
    let (q0, qd, qdd) = state();
    let mut jac = [SMatrix::<f64, 6, 14>::zeros(); 4];
    let mut mass = SMatrix::<f64, 14, 14>::zeros();
    // Perturb q every iteration so the kinematics cache never hits.
    let mut k = 0u64;
    let mut next_q = move || {
        k = k.wrapping_add(1);
        let mut q = q0;
        q[0] += (k % 1000) as f64 * 1e-6;
        q
    };

    c.bench_function("fk_and_4_frame_jacobians", |b| {
        b.iter(|| {
            let q = next_q();
            model.update_kinematics(&mut data, &q);
            for (f, j) in frames.iter().zip(jac.iter_mut()) {
                model.frame_jacobian(&data, *f, j);
            }
            black_box(&jac);
        })
    });
    c.bench_function("mass_matrix", |b| {
        b.iter(|| {
            model.mass_matrix(&mut data, &next_q(), &mut mass);
            black_box(&mass);
        })
    });
    c.bench_function("gravity_torque", |b| {
        b.iter(|| black_box(model.gravity_torque(&mut data, &next_q())))
    });
    c.bench_function("coriolis_transpose_qd", |b| {
        b.iter(|| black_box(model.coriolis_transpose_qd(&mut data, &next_q(), &qd)))
    });
    c.bench_function("rnea", |b| {
        b.iter(|| black_box(model.rnea(&mut data, &next_q(), &qd, &qdd)))
    });
    c.bench_function("forward_dynamics", |b| {
        b.iter(|| black_box(model.forward_dynamics(&mut data, &next_q(), &qd, &qdd)))
    });
    c.bench_function("controller_cycle_set", |b| {
        // What the observer + controller need per cycle: FK, 4 Jacobians, M, G, Cᵀq̇
        // (kinematics computed once and shared).
        b.iter(|| {
            let q = next_q();
            model.update_kinematics(&mut data, &q);
            for (f, j) in frames.iter().zip(jac.iter_mut()) {
                model.frame_jacobian(&data, *f, j);
            }
            model.mass_matrix(&mut data, &q, &mut mass);
            let g = model.gravity_torque(&mut data, &q);
            let ct = model.coriolis_transpose_qd(&mut data, &q, &qd);
            black_box((&jac, &mass, g, ct));
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
