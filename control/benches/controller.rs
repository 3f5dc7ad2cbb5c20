//! Criterion benches of the full control step and of each stage, at the reference clamp posture.
//!
//! `cargo bench -p control --bench controller -- --warm-up-time 1 --measurement-time 3`
#![allow(clippy::needless_range_loop)]

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use common::Rig;
use control::config::{
    ContactConfig, ControllerConfig, ForceMode, GraspConfig, ObserverConfig, Redundancy,
};
use control::grasp::GraspMaps;
use control::hqp::{
    ClarabelHqp, ContactJacobian, HqpSolver, JointBounds, JointVec, NullSpaceProjection, TaskVec,
};
use control::internal_force::{
    ClarabelInternalForce, InternalForceProblem, InternalForceSolution, InternalForceSolver,
};
use control::observer::MomentumObserver;
use control::{Command, Phase};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{SMatrix, Vector6};

/// A rig clamped with the given redundancy resolution and force mode, box weight 0.4 kg.
fn clamped(redundancy: Redundancy, mode: ForceMode) -> Rig {
    clamped_with(redundancy, mode, |_| {})
}

/// [`clamped`] with a configuration edit.
fn clamped_with(redundancy: Redundancy, mode: ForceMode, edit: fn(&mut ControllerConfig)) -> Rig {
    let mut cfg = ControllerConfig::default();
    edit(&mut cfg);
    cfg.hqp.redundancy = redundancy;
    cfg.internal_force.mode = mode;
    let mut rig = Rig::new(cfg, 0.01);
    rig.weight_kg = 0.4;
    rig.ctl.command(Command::Clamp).unwrap();
    rig.run_until(8000, |o| o.phase == Phase::Clamped)
        .expect("clamps");
    rig.run_until(200, |_| false);
    rig
}

/// Times only `Controller::step` inside the closed loop (the synthetic measurement is excluded).
fn bench_step(c: &mut Criterion, name: &str, redundancy: Redundancy, mode: ForceMode) {
    bench_step_with(c, name, redundancy, mode, |_| {});
}

/// [`bench_step`] with a configuration edit.
fn bench_step_with(
    c: &mut Criterion,
    name: &str,
    redundancy: Redundancy,
    mode: ForceMode,
    edit: fn(&mut ControllerConfig),
) {
    let mut rig = clamped_with(redundancy, mode, edit);
    c.bench_function(name, |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let qd = rig.ctl.output().qd_cmd;
                let m = rig.measure(qd);
                let t = Instant::now();
                let out = *black_box(rig.ctl.step(&m));
                total += t.elapsed();
                rig.q = out.q_target;
            }
            total
        })
    });
    assert_eq!(
        rig.ctl.phase(),
        Phase::Clamped,
        "{name}: stayed clamped while benchmarking"
    );
}

fn full_step(c: &mut Criterion) {
    bench_step(
        c,
        "step/clamped_hqp_optimized",
        Redundancy::Hqp,
        ForceMode::Optimized,
    );
    // The bounds for the true joint on (servo deflection shift, braking at a bound): the shipped
    // configuration's stiffnesses.
    bench_step_with(
        c,
        "step/clamped_hqp_optimized_servo_bounds",
        Redundancy::Hqp,
        ForceMode::Optimized,
        |cfg| {
            let arm = [4000.0, 4000.0, 2500.0, 2500.0, 1000.0, 800.0, 500.0];
            let mut k = [0.0; 14];
            k[..7].copy_from_slice(&arm);
            k[7..].copy_from_slice(&arm);
            cfg.servo.stiffness = Some(k);
            cfg.hqp.limit_approach_time = 0.02;
        },
    );
    bench_step(
        c,
        "step/clamped_hqp_constant",
        Redundancy::Hqp,
        ForceMode::Constant,
    );
    bench_step(
        c,
        "step/clamped_weighted_qp_optimized",
        Redundancy::WeightedQp,
        ForceMode::Optimized,
    );
    bench_step(
        c,
        "step/clamped_null_space_optimized",
        Redundancy::NullSpace,
        ForceMode::Optimized,
    );
}

fn stages(c: &mut Criterion) {
    let mut rig = clamped(Redundancy::Hqp, ForceMode::Optimized);
    let model = rig.model.clone();
    let mut data = model.new_data();
    let q = rig.q;
    let qd = JointVec::from_element(0.01);
    let m = rig.measure(qd);
    let pads = rig.pads;
    let mut jac = SMatrix::<f64, 6, 14>::zeros();
    let mut jc = ContactJacobian::zeros();
    c.bench_function("stage/kinematics_poses_jacobians", |b| {
        b.iter(|| {
            // Perturb q so the kinematics cache cannot short-circuit.
            let mut qq = q;
            qq[0] += 1e-9 * black_box(1.0);
            model.update_kinematics(&mut data, &qq);
            let p = [
                model.frame_pose(&data, pads[0]),
                model.frame_pose(&data, pads[1]),
            ];
            for i in 0..2 {
                model.frame_jacobian(&data, pads[i], &mut jac);
                jc.fixed_view_mut::<6, 14>(6 * i, 0).copy_from(&jac);
            }
            black_box((p, &jc));
        })
    });
    let mut obs = MomentumObserver::new(&ObserverConfig::default());
    c.bench_function("stage/observer_eq12", |b| {
        b.iter(|| {
            let mut qq = q;
            qq[0] += 1e-9 * black_box(1.0);
            black_box(obs.update(&model, &mut data, &qq, &qd, &m.tau, 1e-3));
        })
    });
    let poses = rig.pad_poses();
    let mut grasp = GraspMaps::new();
    let gcfg = GraspConfig::default();
    c.bench_function("stage/grasp_maps_eq3_6", |b| {
        b.iter(|| black_box(grasp.update(black_box(&poses[0]), &poses[1], &gcfg)))
    });
    let w_a = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.4 * 9.81);
    let problem = InternalForceProblem::from_grasp(&grasp, &w_a);
    for (name, cone) in [
        (
            "stage/force_opt_eq9_exact_cone",
            control::config::ConeModel::Exact,
        ),
        (
            "stage/force_opt_eq9_octagon",
            control::config::ConeModel::Octagon,
        ),
    ] {
        let cfg = ContactConfig {
            cone,
            ..ContactConfig::default()
        };
        let mut solver = ClarabelInternalForce::new(&cfg, 50, 1e-8).unwrap();
        let mut out = InternalForceSolution::default();
        c.bench_function(name, |b| {
            b.iter(|| black_box(solver.solve(black_box(&problem), &mut out)))
        });
    }
    model.update_kinematics(&mut data, &q);
    for i in 0..2 {
        model.frame_jacobian(&data, pads[i], &mut jac);
        jc.fixed_view_mut::<6, 14>(6 * i, 0).copy_from(&jac);
    }
    let lim = model.limits();
    let bounds = JointBounds::compute(
        &q,
        &lim.lower.add_scalar(0.02),
        &lim.upper.add_scalar(-0.02),
        &(lim.velocity * 0.8),
        1e-3,
    );
    let xd = TaskVec::from_fn(|i, _| 0.01 * ((i % 3) as f64 - 1.0));
    let qd_c = JointVec::from_fn(|i, _| 0.05 * ((i % 5) as f64 - 2.0));
    let mut hqp = ClarabelHqp::new(50, 1e-8).unwrap();
    let mut qd1 = JointVec::zeros();
    c.bench_function("stage/hqp_level1_eq14", |b| {
        b.iter(|| {
            black_box(hqp.level1(
                &jc,
                black_box(&xd),
                1e-4,
                &JointVec::zeros(),
                &bounds,
                &mut qd1,
            ))
        })
    });
    let mut qd2 = JointVec::zeros();
    c.bench_function("stage/hqp_level2_eq15", |b| {
        b.iter(|| black_box(hqp.level2(&jc, black_box(&qd1), &qd_c, &bounds, &mut qd2)))
    });
    let (mut task, mut ns) = (JointVec::zeros(), JointVec::zeros());
    c.bench_function("stage/null_space_baseline", |b| {
        b.iter(|| {
            black_box(NullSpaceProjection::solve(
                &jc,
                black_box(&xd),
                &qd_c,
                1e-2,
                &mut task,
                &mut ns,
            ))
        })
    });
    // Keep the rig alive (and clamped) so the measurements above stay representative.
    black_box(rig.step());
}

criterion_group!(benches, full_step, stages);
criterion_main!(benches);
