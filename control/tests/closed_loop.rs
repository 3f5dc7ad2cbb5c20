//! Closed-loop kinematic tests: the controller's targets fed back as positions (ideal position-
//! controlled robot) and synthetic spring contacts (see `common::Rig`).

mod common;

use common::Rig;
use control::config::{ForceMode, NJ, Redundancy};
use control::{Command, ControllerConfig, Flags, Phase};
use nalgebra::{Isometry3, Vector3};

fn constant_cfg() -> ControllerConfig {
    let mut cfg = ControllerConfig::default();
    cfg.internal_force.mode = ForceMode::Constant;
    cfg
}

/// Runs approach + squeeze until Clamped; returns the cycles it took.
fn clamp(rig: &mut Rig) -> usize {
    rig.ctl.command(Command::Clamp).unwrap();
    rig.run_until(8000, |o| o.phase == Phase::Clamped)
        .expect("reaches Clamped within 8 s")
}

#[test]
fn approach_and_squeeze_reach_the_constant_target_internal_force() {
    let mut rig = Rig::new(constant_cfg(), 0.01);
    // Before the command: Idle, holding the start posture exactly.
    let q0 = rig.q;
    for _ in 0..10 {
        let out = rig.step();
        assert_eq!(out.phase, Phase::Idle);
        assert_eq!(out.q_target, q0);
    }
    rig.ctl.command(Command::Clamp).unwrap();
    let mut saw_approach = false;
    let mut saw_squeeze = false;
    let n = rig
        .run_until(8000, |o| {
            saw_approach |= o.phase == Phase::Approach;
            saw_squeeze |= o.phase == Phase::Squeeze;
            o.phase == Phase::Clamped
        })
        .expect("reaches Clamped");
    assert!(
        saw_approach && saw_squeeze,
        "went through Approach and Squeeze"
    );
    // 1 cm at 2 cm/s ≥ 0.5 s of approach.
    assert!(n > 500, "{n} cycles");
    // Hold the clamp for 1 s: the squeeze stays at 12 N, both pads push equally, no fault.
    let mut flags = Flags::empty();
    for _ in 0..1000 {
        let out = rig.step();
        common::assert_within_limits(&rig.model, &out);
        flags.insert(out.flags);
        assert_eq!(out.phase, Phase::Clamped);
    }
    let out = *rig.ctl.output();
    let f = rig.normal_forces();
    assert!(
        (out.diag.squeeze_force - 12.0).abs() < 0.2,
        "squeeze {} N",
        out.diag.squeeze_force
    );
    assert!(
        (f[0] - 12.0).abs() < 0.3 && (f[1] - 12.0).abs() < 0.3,
        "pad forces {f:?}"
    );
    assert!(flags.is_empty(), "flags {flags:?}");
    // The object frame stayed where it was clamped.
    assert!(
        out.diag.x_a_err.fixed_rows::<3>(3).norm() < 1e-3,
        "{}",
        out.diag.x_a_err
    );
}

#[test]
fn optimized_squeeze_settles_at_the_eq9_optimum_for_the_measured_weight() {
    let mut cfg = ControllerConfig::default();
    cfg.internal_force.mode = ForceMode::Optimized;
    let mut rig = Rig::new(cfg.clone(), 0.01);
    rig.weight_kg = 0.4;
    clamp(&mut rig);
    rig.run_until(1500, |_| false);
    let out = *rig.ctl.output();
    // Symmetric grasp: W*_r,dx = m g / (2 μ). The synthetic contact keeps its normal along ∓y while the
    // compliant clamp tilts the pads by ~1e-3 rad, so the optimizer (in pad axes) sees a slightly
    // wedged grasp: allow 2 %.
    let hand = 0.4 * 9.81 / (2.0 * cfg.contact.mu[0]);
    assert!(
        (out.diag.w_r_opt[3] - hand).abs() < 0.02 * hand,
        "optimum {} vs {hand}",
        out.diag.w_r_opt[3]
    );
    // The loop tracks the optimum plus the configured margin.
    let expect = out.diag.w_r_opt[3] + cfg.internal_force.optimal_margin;
    assert!(
        (out.diag.squeeze_force - expect).abs() < 0.2,
        "squeeze {} vs {expect}",
        out.diag.squeeze_force
    );
    assert!(out.diag.qp_force.status.is_ok());
    assert!(out.diag.force_violation < 1e-6);
}

#[test]
fn object_weight_feedforward_removes_the_sag_m_g_over_k_a() {
    let mut sag = [0.0; 2];
    for (k, ff) in [false, true].into_iter().enumerate() {
        let mut cfg = constant_cfg();
        cfg.object_admittance.weight_feedforward = ff;
        let mut rig = Rig::new(cfg.clone(), 0.01);
        rig.weight_kg = 0.4;
        clamp(&mut rig);
        let z0 = rig.ctl.output().diag.x_a.translation.vector.z;
        // 6 time constants B_a/K_a.
        rig.run_until(6000, |_| false);
        sag[k] = z0 - rig.ctl.output().diag.x_a.translation.vector.z;
    }
    let expected = 0.4 * 9.81 / 400.0;
    assert!(
        (sag[0] - expected).abs() < 0.1 * expected,
        "without feed-forward the object sags m g / K_a,z: {} vs {expected}",
        sag[0]
    );
    assert!(
        sag[1].abs() < 0.05 * expected,
        "with feed-forward: {} m",
        sag[1]
    );
}

#[test]
fn object_admittance_yields_to_a_push_with_stiffness_k_a() {
    let mut rig = Rig::new(constant_cfg(), 0.01);
    clamp(&mut rig);
    let x0 = rig.ctl.output().diag.x_a.translation.vector;
    // A 10 N push along +x seen by the F/T sensors: the pads apply −10 N to the object in steady state.
    // Emulate it as a tangential load shared by the pads (reuse the weight channel along x instead of z).
    let extra = 10.0;
    // 6 time constants B_a/K_a.
    for _ in 0..6000 {
        let qd = rig.ctl.output().qd_cmd;
        let mut m = rig.measure(qd);
        for i in 0..2 {
            let pose = rig.pad_poses()[i];
            let local = pose.rotation.inverse() * Vector3::new(-extra / 2.0, 0.0, 0.0);
            for a in 0..3 {
                m.wrench[i][3 + a] += local[a];
            }
        }
        let out = *rig.ctl.step(&m);
        rig.q = out.q_target;
    }
    let dx = rig.ctl.output().diag.x_a.translation.vector - x0;
    // 10 N / 400 N/m = 2.5 cm along the push.
    assert!((dx.x - 0.025).abs() < 0.002, "moved {dx}");
    assert!(dx.y.abs() < 0.002 && dx.z.abs() < 0.002);
}

#[test]
fn desired_object_pose_is_reached_at_the_rate_limit() {
    let mut rig = Rig::new(constant_cfg(), 0.01);
    clamp(&mut rig);
    let start = rig.ctl.output().diag.x_a;
    let goal = Isometry3::from_parts(
        (start.translation.vector + Vector3::new(0.0, 0.0, 0.03)).into(),
        start.rotation,
    );
    rig.ctl.command(Command::SetObjectPose(goal)).unwrap();
    // 3 cm at 5 cm/s = 0.6 s; allow settling.
    rig.run_until(300, |_| false);
    let mid = rig.ctl.output().diag.x_a_d.translation.vector.z - start.translation.vector.z;
    assert!((mid - 0.015).abs() < 0.001, "x_a,d moves at 5 cm/s: {mid}");
    rig.run_until(6000, |_| false);
    let z = rig.ctl.output().diag.x_a.translation.vector.z - start.translation.vector.z;
    assert!((z - 0.03).abs() < 1e-3, "reached {z}");
    assert!((rig.ctl.output().diag.squeeze_force - 12.0).abs() < 0.5);
    // Too far: rejected, no change.
    let far = Isometry3::from_parts(
        (start.translation.vector + Vector3::new(0.0, 0.0, 1.0)).into(),
        start.rotation,
    );
    assert!(rig.ctl.command(Command::SetObjectPose(far)).is_err());
}

#[test]
fn arm_disturbance_moves_the_arms_only_in_the_null_space_of_the_clamp() {
    for redundancy in [Redundancy::Hqp, Redundancy::NullSpace] {
        let mut cfg = constant_cfg();
        cfg.hqp.redundancy = redundancy;
        let mut rig = Rig::new(cfg, 0.01);
        clamp(&mut rig);
        rig.run_until(300, |_| false);
        let q0 = rig.q;
        let pads0 = rig.pad_poses();
        // A push on the left upper arm: 4 N·m about its twist axis, 3 N·m on the shoulder roll.
        rig.tau_dist[2] = 4.0;
        rig.tau_dist[1] = 3.0;
        rig.run_until(1500, |_| false);
        let out = *rig.ctl.output();
        let pads1 = rig.pad_poses();
        let dq = rig.q - q0;
        assert!(
            dq.fixed_rows::<7>(0).norm() > 0.05,
            "{redundancy:?}: the left arm yields ({})",
            dq.fixed_rows::<7>(0).norm()
        );
        assert!(
            dq.fixed_rows::<7>(7).norm() < 1e-3,
            "{redundancy:?}: the right arm is not pushed"
        );
        for i in 0..2 {
            let dp = (pads1[i].translation.vector - pads0[i].translation.vector).norm();
            assert!(dp < 1e-3, "{redundancy:?}: pad {i} moved {dp} m");
        }
        assert!(
            (out.diag.squeeze_force - 12.0).abs() < 0.5,
            "clamp kept: {}",
            out.diag.squeeze_force
        );
        assert!(
            out.diag.tau_l[2] > 3.0,
            "observer sees the push: τ̂_l = {}",
            out.diag.tau_l
        );
    }
}

#[test]
fn release_ramps_down_opens_the_pads_and_returns_to_idle() {
    let cfg = constant_cfg();
    let mut rig = Rig::new(cfg.clone(), 0.01);
    clamp(&mut rig);
    let pads0 = rig.pad_poses();
    rig.ctl.command(Command::Release).unwrap();
    let mut saw_opening = false;
    rig.run_until(8000, |o| {
        saw_opening |= o.diag.opening;
        o.phase == Phase::Idle
    })
    .expect("returns to Idle");
    assert!(saw_opening);
    let pads1 = rig.pad_poses();
    let f = rig.normal_forces();
    assert_eq!(f, [0.0, 0.0], "contacts open");
    for i in 0..2 {
        let n = pads0[i].rotation * Vector3::x();
        let back = -(pads1[i].translation.vector - pads0[i].translation.vector).dot(&n);
        assert!(
            back >= cfg.release.open_distance - 1e-9 && back < cfg.release.open_distance + 0.005,
            "pad {i} opened {back}"
        );
    }
    // Idle holds still.
    let q = rig.q;
    rig.run_until(50, |_| false);
    assert_eq!(rig.q, q);
}

#[test]
fn approach_without_an_object_gives_up_after_the_max_distance() {
    let mut rig = Rig::new(constant_cfg(), 0.01);
    rig.half_width = 0.0; // nothing to touch (faces at the centre, pads stop short of it)
    rig.stiffness = 0.0;
    rig.ctl.command(Command::Clamp).unwrap();
    let mut flags = Flags::empty();
    rig.run_until(10000, |o| {
        flags.insert(o.flags);
        o.phase == Phase::Hold
    })
    .expect("gives up");
    assert!(flags.contains(Flags::APPROACH_FAILED | Flags::FAULT_HOLD));
}

#[test]
fn non_finite_inputs_hold_the_last_target_then_drop_to_hold() {
    let cfg = constant_cfg();
    let mut rig = Rig::new(cfg.clone(), 0.01);
    clamp(&mut rig);
    let safe = rig.ctl.output().q_target;
    let mut m = rig.measure(nalgebra::SVector::zeros());
    m.q[4] = f64::NAN;
    for k in 0..=cfg.safety.fault_cycles {
        let out = *rig.ctl.step(&m);
        assert!(out.flags.contains(Flags::INPUT_Q));
        assert_eq!(out.fault_joint, Some(4));
        assert_eq!(out.q_target, safe, "holds the last safe target");
        assert_eq!(out.qd_cmd, nalgebra::SVector::<f64, NJ>::zeros());
        let expect = if k < cfg.safety.fault_cycles {
            Phase::Clamped
        } else {
            Phase::Hold
        };
        assert_eq!(out.phase, expect, "cycle {k}");
    }
    // Bad dt and torque.
    let mut m = rig.measure(nalgebra::SVector::zeros());
    m.dt = -1.0;
    assert!(rig.ctl.step(&m).flags.contains(Flags::INPUT_DT));
    let mut m = rig.measure(nalgebra::SVector::zeros());
    m.tau[9] = f64::INFINITY;
    let out = *rig.ctl.step(&m);
    assert!(out.flags.contains(Flags::INPUT_TAU));
    assert_eq!(out.fault_joint, Some(9));
}

#[test]
fn invalid_wrench_while_clamped_drops_to_hold_and_keeps_the_squeeze_position() {
    let cfg = constant_cfg();
    let mut rig = Rig::new(cfg.clone(), 0.01);
    clamp(&mut rig);
    rig.wrench_valid = [true, false];
    let mut flags = Flags::empty();
    for _ in 0..=cfg.safety.fault_cycles + 1 {
        flags.insert(rig.step().flags);
    }
    assert!(flags.contains(Flags::INPUT_WRENCH_RIGHT | Flags::FAULT_HOLD));
    assert_eq!(rig.ctl.phase(), Phase::Hold);
    // The reported squeeze is the last measured one, not the zero the invalid wrench stands for
    // (`ctl status` showed 0.0 N over vcan while the pads pressed with 59 N).
    let reported = rig.ctl.output().diag.squeeze_force;
    assert!(
        (reported - 12.0).abs() < 1.0,
        "reported squeeze {reported} N with one F/T sample invalid"
    );
    let q = rig.q;
    rig.run_until(100, |_| false);
    assert_eq!(rig.q, q, "Hold keeps the position (and so the squeeze)");
    assert!((rig.normal_forces()[0] - 12.0).abs() < 1.0);
}

#[test]
fn garbage_measurements_never_panic_and_targets_stay_within_limits_and_rates() {
    use rand::{Rng, SeedableRng, rngs::SmallRng};
    let mut rng = SmallRng::seed_from_u64(99);
    let mut rig = Rig::new(ControllerConfig::default(), 0.01);
    let lim = rig.model.limits().clone();
    let vmax = lim.velocity * rig.ctl.config().hqp.velocity_scale;
    let specials = [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, -1e300, 0.0];
    let mut prev = None;
    for k in 0..3000 {
        if k % 500 == 0 {
            let _ = rig.ctl.command(if k % 1000 == 0 {
                Command::Clamp
            } else {
                Command::Release
            });
        }
        let mut m = rig.measure(nalgebra::SVector::zeros());
        for _ in 0..rng.gen_range(0..4) {
            let v = if rng.gen_bool(0.5) {
                specials[rng.gen_range(0..specials.len())]
            } else {
                rng.gen_range(-10.0..10.0)
            };
            match rng.gen_range(0..5) {
                0 => m.q[rng.gen_range(0..NJ)] += v,
                1 => m.tau[rng.gen_range(0..NJ)] = v,
                2 => m.wrench[rng.gen_range(0..2)][rng.gen_range(0..6)] = v,
                3 => m.dt = v,
                _ => m.qd = Some(nalgebra::SVector::from_element(v)),
            }
        }
        let out = *rig.ctl.step(&m);
        common::assert_within_limits(&rig.model, &out);
        if let Some(p) = prev {
            let d: nalgebra::SVector<f64, NJ> = out.q_target - p;
            for i in 0..NJ {
                assert!(
                    d[i].abs() <= vmax[i] * 1e-3 * (1.0 + 1e-6),
                    "joint {i} stepped {}",
                    d[i]
                );
            }
        }
        prev = Some(out.q_target);
        rig.q = out.q_target;
    }
}

/// The robot with the upper limit of `left_j3` moved to `upper` (a joint the arm compliance will push
/// into).
fn model_with_left_j3_upper(upper: f64) -> control::model::DualArmModel {
    let xml = std::fs::read_to_string(common::URDF).unwrap();
    let at = xml.find("<joint name=\"left_j3\"").unwrap();
    let lim = at + xml[at..].find("upper=\"2.9\"").unwrap();
    let edited = format!(
        "{}upper=\"{upper}\"{}",
        &xml[..lim],
        &xml[lim + "upper=\"2.9\"".len()..]
    );
    control::model::DualArmModel::dual_arm_from_urdf_str(&edited).unwrap()
}

#[test]
fn joint_limits_hold_against_arm_compliance_and_hqp_keeps_the_clamp_where_null_space_projection_cannot()
 {
    let mut pad_drift = [0.0; 2];
    for (k, redundancy) in [Redundancy::Hqp, Redundancy::NullSpace]
        .into_iter()
        .enumerate()
    {
        let mut cfg = constant_cfg();
        cfg.hqp.redundancy = redundancy;
        let mut rig = Rig::new(cfg.clone(), 0.01);
        let upper = rig.q[2] + 0.04;
        rig.ctl = control::Controller::new(model_with_left_j3_upper(upper), cfg.clone()).unwrap();
        clamp(&mut rig);
        rig.run_until(200, |_| false);
        let pads0 = rig.pad_poses();
        // Push the left upper arm's twist joint towards its (now close) upper limit.
        rig.tau_dist[2] = 8.0;
        let mut flags = Flags::empty();
        let mut max_q3 = f64::NEG_INFINITY;
        for _ in 0..2000 {
            let out = rig.step();
            flags.insert(out.flags);
            max_q3 = max_q3.max(out.q_target[2]);
            assert!(
                out.q_target[2] <= upper + 1e-12,
                "{redundancy:?}: target {} beyond the limit {upper}",
                out.q_target[2]
            );
        }
        let pads1 = rig.pad_poses();
        pad_drift[k] = (0..2)
            .map(|i| (pads1[i].translation.vector - pads0[i].translation.vector).norm())
            .fold(0.0, f64::max);
        match redundancy {
            Redundancy::Hqp => {
                // The HQP stops the joint at the margin and keeps the pads in place.
                assert!(
                    max_q3 <= upper - cfg.hqp.position_margin + 1e-9,
                    "stopped at the margin: {max_q3}"
                );
                assert!(
                    max_q3 > upper - cfg.hqp.position_margin - 0.01,
                    "the compliance reached the bound: {max_q3}"
                );
                assert!(
                    !flags.intersects(Flags::VELOCITY_CLIPPED | Flags::LIMIT_CLAMP),
                    "{flags:?}"
                );
                assert!(pad_drift[k] < 1e-3, "pads moved {}", pad_drift[k]);
            }
            _ => {
                // The projection ignores the bound: it is saturated, and the saturation breaks the clamp task.
                assert!(flags.contains(Flags::VELOCITY_CLIPPED), "{flags:?}");
            }
        }
    }
    assert!(
        pad_drift[1] > 3.0 * pad_drift[0].max(1e-4),
        "null-space baseline drifts more: {pad_drift:?}"
    );
}

#[test]
fn optimized_squeeze_follows_added_load_while_constant_mode_stays_at_12_n() {
    let cfg = ControllerConfig::default();
    let mut rig = Rig::new(cfg.clone(), 0.01);
    rig.weight_kg = 0.4;
    clamp(&mut rig);
    rig.run_until(1000, |_| false);
    let light = rig.ctl.output().diag.squeeze_force;
    // +800 g (Fig. 5): the optimum rises with the measured weight, the loop follows. The slip
    // guard first raises the squeeze (a new load is squeezed for `slip.mu_low`) and then lets it
    // decay with `slip.decay_tau` (1 s) onto eq. (9)'s optimum: 6 s leave e^-6 of the excess.
    rig.weight_kg = 1.2;
    rig.run_until(6000, |_| false);
    let heavy = rig.ctl.output().diag.squeeze_force;
    let expect = 1.2 * 9.81 / (2.0 * cfg.contact.mu[0]) + cfg.internal_force.optimal_margin;
    assert!(heavy > light + 20.0, "{light} → {heavy}");
    assert!(
        (heavy - expect).abs() < 0.03 * expect,
        "{heavy} vs {expect}"
    );
    // The paper's constant-force comparison: 12 N whatever the load.
    rig.ctl
        .command(Command::SetForceMode(ForceMode::Constant))
        .unwrap();
    rig.run_until(2000, |_| false);
    let out = rig.ctl.output();
    assert!(
        (out.diag.squeeze_force - 12.0).abs() < 0.3,
        "{}",
        out.diag.squeeze_force
    );
    assert_eq!(out.diag.force_mode, ForceMode::Constant);
}

#[test]
fn squeeze_loop_stays_stable_with_servo_lag_over_a_range_of_contact_stiffness() {
    // The drives are not ideal: q follows q_target through a first-order lag τ_s. The eq. (10)–(11)
    // loop must settle for soft to stiff contacts (k per pad) without limit cycles.
    for (tau_s, k) in [(0.01, 1e4), (0.02, 5e4), (0.01, 2e5)] {
        let mut rig = Rig::new(constant_cfg(), 0.01);
        rig.stiffness = k;
        rig.ctl.command(Command::Clamp).unwrap();
        let a = 1.0 - (-1e-3f64 / tau_s).exp();
        let mut worst_late = 0.0f64;
        let mut flags = Flags::empty();
        for n in 0..6000 {
            let qd = rig.ctl.output().qd_cmd;
            let m = rig.measure(qd);
            let out = *rig.ctl.step(&m);
            common::assert_within_limits(&rig.model, &out);
            flags.insert(out.flags);
            rig.q += (out.q_target - rig.q) * a;
            if n >= 4000 {
                assert_eq!(out.phase, Phase::Clamped, "τ_s {tau_s}, k {k}");
                worst_late = worst_late.max((out.diag.squeeze_force - 12.0).abs());
            }
        }
        assert!(
            worst_late < 0.2,
            "τ_s {tau_s}, k {k}: squeeze error {worst_late} N in the last 2 s"
        );
        assert!(
            !flags.intersects(Flags::FAULT_HOLD | Flags::QP_LEVEL1 | Flags::QP_LEVEL2),
            "{flags:?}"
        );
    }
}

/// Unit null vector of the left arm's pad Jacobian (6 × 7) at the rig's posture.
fn left_self_motion(rig: &mut Rig) -> nalgebra::SVector<f64, 7> {
    rig.model.update_kinematics(&mut rig.data, &rig.q);
    let mut j = nalgebra::SMatrix::<f64, 6, NJ>::zeros();
    rig.model.frame_jacobian(&rig.data, rig.pads[0], &mut j);
    let jl: nalgebra::SMatrix<f64, 6, 7> = j.fixed_view::<6, 7>(0, 0).into_owned();
    let e = (jl.transpose() * jl).symmetric_eigen();
    let k = e.eigenvalues.imin();
    e.eigenvectors.column(k).into_owned()
}

/// Eq. (13)'s self-motion is speed-limited after level 2 projects it, not per joint before: a push
/// whose torque sits mostly on a joint the pad task blocks (the shoulder) still moves the arm along
/// its self-motion n by eq. (13)'s answer nᵀτ/K_j, while the correction level 2 adds to the task
/// solution never exceeds `max_velocity` on any joint and the pads stay put. (With q̇_c clamped per
/// joint at `max_velocity` the blocked shoulder used up the speed budget and the arm moved a
/// fraction of that.)
#[test]
fn a_push_on_a_blocked_joint_moves_the_self_motion_by_eq13s_answer_at_a_limited_speed() {
    let mut cfg = constant_cfg();
    // Low enough that the push's self-motion meets it (the push alone asks for about 0.3 rad/s).
    cfg.joint_admittance.max_velocity = 0.2;
    let k = cfg.joint_admittance.stiffness[0];
    let deadband = cfg.joint_admittance.deadband[0];
    let v_max = cfg.joint_admittance.max_velocity;
    let mut rig = Rig::new(cfg, 0.01);
    clamp(&mut rig);
    rig.run_until(300, |_| false);
    let q0 = rig.q;
    let pads0 = rig.pad_poses();
    let n = left_self_motion(&mut rig);
    let tau = 18.0;
    rig.tau_dist[0] = tau;
    // Eq. (13) at rest along n: nᵀ(τ − K q̃) = 0 with q̃ = s n, τ after the dead band.
    let expected = n[0] * (tau - deadband) / k;
    assert!(
        expected.abs() > 0.1,
        "the push must have a sizeable self-motion part: {expected}"
    );
    let mut peak = 0.0_f64;
    for _ in 0..6000 {
        let out = rig.step();
        assert_eq!(out.phase, Phase::Clamped);
        let corr = (out.diag.qd_cmd - out.diag.qd_1).fixed_rows::<7>(0).amax();
        assert!(corr <= v_max + 1e-9, "self-motion {corr} rad/s > {v_max}");
        peak = peak.max(corr);
    }
    let s = n.dot(&(rig.q - q0).fixed_rows::<7>(0));
    let pads1 = rig.pad_poses();
    println!(
        "self-motion {s:.4} rad (eq. 13: {expected:.4}), peak correction {peak:.3} rad/s, \
         blocked q̇_c on j1 {:.2} rad/s",
        rig.ctl.output().diag.qd_c[0]
    );
    assert!(
        peak > v_max - 1e-6,
        "the speed limit acted: peak {peak} rad/s"
    );
    assert!(
        (s - expected).abs() < 0.2 * expected.abs(),
        "the arm moves by eq. (13)'s answer: {s:.4} vs {expected:.4} rad"
    );
    for i in 0..2 {
        let dp = (pads1[i].translation.vector - pads0[i].translation.vector).norm();
        assert!(dp < 1e-3, "pad {i} moved {dp} m");
    }
}
