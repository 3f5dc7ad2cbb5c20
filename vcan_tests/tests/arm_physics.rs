//! The emulated arms, drives and F/T sensors: energy, servo stiffness, current, sensor readings, ground
//! truth and the clamp holding the box once its table is gone.

use control::model::DualArmModel;
use nalgebra::{SMatrix, Vector3};
use vcan_tests::physics::setup::{
    DEFAULT_URDF, default_box_pose, initial_configuration, load_robot, world_at_box,
};
use vcan_tests::physics::{
    BoxWrench, DriveParams, JVec, JointMode, LinkForce, Load, NJ, World, WorldParams,
    pad_targets_for_box,
};

fn robot() -> urdf_rs::Robot {
    load_robot(DEFAULT_URDF).expect("robot description")
}

fn frictionless_drives(model: &DualArmModel) -> Vec<DriveParams> {
    (0..NJ)
        .map(|i| DriveParams {
            coulomb_friction: 0.0,
            viscous_friction: 0.0,
            ..DriveParams::default_for(i % 7, model.limits().effort[i])
        })
        .collect()
}

fn servo_all(w: &mut World) {
    for i in 0..NJ {
        w.set_joint_mode(i, JointMode::Servo).expect("joint");
    }
}

fn run(w: &mut World, cycles: usize) {
    for _ in 0..cycles {
        w.step_cycle();
    }
}

/// Runs the unactuated, frictionless, contact-free arms for 0.25 s from the IK posture with some initial
/// velocity; returns (largest |E(t) − E(0)|, largest kinetic energy) in J.
fn free_swing_energy_error(substeps: usize, mass_matrix_every_substep: bool) -> (f64, f64) {
    let robot = robot();
    let model = DualArmModel::dual_arm_from_robot(&robot).expect("model");
    let params = WorldParams {
        drives: Some(frictionless_drives(&model)),
        substeps,
        mass_matrix_every_substep,
        ..WorldParams::default()
    };
    let q0 = initial_configuration(&robot, &params, &default_box_pose(), 0.05).expect("ik");
    let mut w = World::new(&robot, params, &q0, &default_box_pose()).expect("world");
    w.set_pad_contact(0, false);
    w.set_pad_contact(1, false);
    for i in 0..NJ {
        w.set_joint_mode(i, JointMode::Free).expect("joint");
    }
    let qd0 = JVec::from_fn(|i, _| 0.2 * ((i as f64) * 0.7).sin());
    w.set_joint_state(&q0, &qd0);
    let e0 = w.arm_energy();
    let pot0 = e0 - w.arm_kinetic_energy();
    let mut max_dev: f64 = 0.0;
    let mut peak_kinetic: f64 = 0.0;
    for _ in 0..250 {
        w.step_cycle();
        let e = w.arm_energy();
        max_dev = max_dev.max((e - e0).abs());
        peak_kinetic = peak_kinetic.max(w.arm_kinetic_energy());
        let lim = w.model().limits();
        let hit = (0..NJ).find(|&i| w.q()[i] >= lim.upper[i] || w.q()[i] <= lim.lower[i]);
        assert!(
            hit.is_none(),
            "test motion hit an end stop at joint {hit:?}: {}",
            w.q()
        );
    }
    assert!(pot0.is_finite());
    (max_dev, peak_kinetic)
}

#[test]
fn unactuated_frictionless_arms_conserve_energy_to_first_order_in_the_step() {
    // the arms fall and swing (the wrists whip up to tens of rad/s). With M(q) evaluated every
    // substep the integrator is symplectic Euler: the energy error stays bounded and proportional to
    // the step — below 0.5 % of the peak kinetic energy at 10 kHz, and halving the step shrinks it by
    // at least a third. The default (M once per 1 ms cycle) adds the error of a mass matrix up to one
    // cycle old: below 2 % of the peak kinetic energy even in this violent swing.
    let (dev10, ke10) = free_swing_energy_error(10, true);
    let (dev20, _) = free_swing_energy_error(20, true);
    let (dev_default, _) = free_swing_energy_error(10, false);
    eprintln!(
        "energy error {dev10:.3e} J (10 kHz), {dev20:.3e} J (20 kHz), {dev_default:.3e} J (default: M per cycle), peak kinetic energy {ke10:.3} J"
    );
    assert!(
        ke10 > 1.0,
        "the arms should have moved (peak kinetic energy {ke10} J)"
    );
    assert!(
        dev10 < 5e-3 * ke10,
        "energy error {dev10} J at 10 kHz, peak kinetic energy {ke10} J"
    );
    assert!(
        dev20 < 0.67 * dev10,
        "energy error {dev20} J at 20 kHz vs {dev10} J at 10 kHz: not first order"
    );
    assert!(
        dev_default < 2e-2 * ke10,
        "energy error {dev_default} J with M per cycle, peak kinetic energy {ke10} J"
    );
}

#[test]
fn held_joint_deflects_by_load_over_servo_stiffness() {
    let robot = robot();
    let model = DualArmModel::dual_arm_from_robot(&robot).expect("model");
    let params = WorldParams {
        drives: Some(frictionless_drives(&model)),
        ..WorldParams::default()
    };
    let mut w = world_at_box(&robot, params, &default_box_pose(), 0.05).expect("world");
    w.set_pad_contact(0, false);
    w.set_pad_contact(1, false);
    servo_all(&mut w);
    let target = *w.targets();
    let elbow = w.model().frame("left_link4").expect("frame");
    // a 30 N push at a point of the left forearm, from t = 0.3 s on
    let force = Vector3::new(0.0, 0.0, -30.0);
    let point = Vector3::new(0.0, 0.0, -0.1);
    w.add_link_force(LinkForce {
        frame: elbow,
        point,
        force,
        start: 0.3,
        end: f64::INFINITY,
    })
    .expect("force");
    run(&mut w, 1000);
    let q = *w.q();
    assert!(w.qd().amax() < 1e-5, "not at rest: |q̇| {}", w.qd().amax());
    // statics: K (q_target − q) = G(q) − τ_ext, joint by joint
    let mut data = model.new_data();
    let g = model.gravity_torque(&mut data, &q);
    model.update_kinematics(&mut data, &q);
    let mut j = SMatrix::<f64, 6, NJ>::zeros();
    model.point_jacobian(&data, elbow, &point, &mut j);
    let tau_ext = j.fixed_rows::<3>(3).transpose() * force;
    for i in 0..NJ {
        let k = w.drive(i).expect("drive").stiffness;
        let expected = (g[i] - tau_ext[i]) / k;
        let got = target[i] - q[i];
        assert!(
            (got - expected).abs() < 1e-6 + 1e-3 * expected.abs(),
            "joint {i}: deflection {got} rad, load/stiffness {expected} rad"
        );
    }
    // the truth reports the same τ_ext
    assert!((w.truth().tau_ext - tau_ext).amax() < 1e-9);
}

#[test]
fn reported_current_matches_the_servo_torque() {
    let robot = robot();
    let mut w =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    servo_all(&mut w);
    // a motion: joint targets move along a ramp
    let start = *w.targets();
    for c in 0..300 {
        let mut t = start;
        for i in 0..NJ {
            t[i] += 0.2 * (c as f64 * 0.001) * if i % 2 == 0 { 1.0 } else { -1.0 };
        }
        w.set_targets(&t);
        w.step_cycle();
        let truth = w.truth().clone();
        for i in 0..NJ {
            let d = *w.drive(i).expect("drive");
            // current = τ / (k_t N η), exactly, noise-free in the truth
            let tau_from_current = truth.current[i] * d.torque_per_amp();
            assert!((tau_from_current - truth.motor_torque[i]).abs() < 1e-9);
            // 0x6078 per mille: quantized to 1 ‰ plus noise (σ = 2 ‰): within 6σ + ½ LSB
            let pm = w.current_permille(i);
            let tau = d.torque_from_permille(pm);
            let lsb = d.rated_current * 1e-3 * d.torque_per_amp();
            assert!(
                (tau - truth.motor_torque[i]).abs()
                    <= (6.0 * d.current_noise_permille + 0.5) * lsb + 1e-12,
                "joint {i}: per mille {pm} → {tau} N·m, servo applied {} N·m",
                truth.motor_torque[i]
            );
        }
    }
    // and the motor torque moved the joints: the servo works against gravity (non-zero currents)
    assert!(w.truth().current.amax() > 0.1);
}

#[test]
fn sensor_at_rest_reads_the_pad_weight_and_the_noisy_reading_adds_bias() {
    let robot = robot();
    let mut w =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    servo_all(&mut w);
    run(&mut w, 400);
    let model = w.model();
    for (k, side) in ["left", "right"].iter().enumerate() {
        let sensor = model.frame(&format!("{side}_ft_sensor")).expect("frame");
        let (m, c, _) = model.tool_inertial(sensor);
        let mut data = model.new_data();
        model.update_kinematics(&mut data, w.q());
        let pose = model.frame_pose(&data, sensor);
        let f = pose
            .rotation
            .inverse_transform_vector(&(model.gravity() * m));
        let moment = c.cross(&f);
        let s = w.truth().sensor_wrench[k];
        assert!(
            (s.fixed_rows::<3>(3) - f).norm() < 1e-4,
            "{side}: force {:?} vs pad weight {:?}",
            s,
            f
        );
        assert!(
            (s.fixed_rows::<3>(0) - moment).norm() < 1e-5,
            "{side}: moment {:?} vs {:?}",
            s,
            moment
        );
    }
    let bias = w.params().ft[0].bias;
    let mut mean = nalgebra::Vector6::zeros();
    for _ in 0..2000 {
        mean += w.measured_wrench(0) / 2000.0;
    }
    let truth = w.truth().sensor_wrench[0];
    for ch in 0..6 {
        assert!(
            (mean[ch] - truth[ch] - bias[ch]).abs() < 0.01,
            "channel {ch}: mean reading minus truth {}",
            mean[ch] - truth[ch]
        );
    }
}

/// A world whose servo targets put the pads `squeeze_depth` (m) into the box faces.
fn clamping_world(squeeze_depth: f64) -> World {
    let robot = robot();
    let params = WorldParams::default();
    let box_pose = default_box_pose();
    let q_touch = initial_configuration(&robot, &params, &box_pose, 0.002).expect("ik");
    let q_squeeze = initial_configuration(&robot, &params, &box_pose, -squeeze_depth).expect("ik");
    let mut w = World::new(&robot, params, &q_touch, &box_pose).expect("world");
    servo_all(&mut w);
    // move the targets to the squeeze over 200 ms
    for c in 1..=200 {
        let a = c as f64 / 200.0;
        w.set_targets(&(q_touch + (q_squeeze - q_touch) * a));
        w.step_cycle();
    }
    run(&mut w, 200);
    w
}

#[test]
fn squeezing_pads_push_into_the_box_and_tau_ext_is_the_reaction() {
    let w = clamping_world(0.004);
    let t = w.truth().clone();
    for k in 0..2 {
        assert_eq!(t.active_points[k], 9, "pad {k} fully in contact");
        // W_i in the pad frame: a pushing pad has f_x > 0 and the tangential part carries the box weight
        assert!(
            t.contact_wrench[k][3] > 5.0,
            "pad {k}: f_x = {}",
            t.contact_wrench[k][3]
        );
        assert!((t.contact_wrench[k][3] - t.normal_force[k]).abs() < 0.05 * t.normal_force[k]);
    }
    // eq. (2): τ_ext = −J_cᵀ W_c with W_c in the base frame at the pad origins
    let model = w.model();
    let mut data = model.new_data();
    model.update_kinematics(&mut data, &t.q);
    let mut tau = JVec::zeros();
    let mut j = SMatrix::<f64, 6, NJ>::zeros();
    for (k, side) in ["left_pad", "right_pad"].iter().enumerate() {
        let f = model.frame(side).expect("frame");
        model.frame_jacobian(&data, f, &mut j);
        let r = t.pad_pose[k].rotation;
        let m = r * t.contact_wrench[k].fixed_rows::<3>(0).into_owned();
        let fo = r * t.contact_wrench[k].fixed_rows::<3>(3).into_owned();
        let wc = nalgebra::Vector6::new(m.x, m.y, m.z, fo.x, fo.y, fo.z);
        tau -= j.transpose() * wc;
    }
    assert!(
        (tau - t.tau_ext).amax() < 1e-9,
        "τ_ext {:?} vs −J_cᵀW_c {:?}",
        t.tau_ext,
        tau
    );
    // statics of the box: the pads' forces plus the table's normal force balance its weight
    let weight = w.object().mass() * 9.81;
    let pads_z: f64 = (0..2)
        .map(|k| (t.pad_pose[k].rotation * t.contact_wrench[k].fixed_rows::<3>(3).into_owned()).z)
        .sum();
    assert!(
        (pads_z + t.support_force - weight).abs() < 0.05,
        "pads {pads_z} N + table {} N vs weight {weight} N",
        t.support_force
    );
}

#[test]
fn clamp_holds_the_box_once_the_table_is_removed() {
    let mut w = clamping_world(0.004);
    let z0 = w.truth().box_pose.translation.z;
    let squeeze = w.truth().normal_force;
    let weight = w.object().mass() * 9.81;
    assert!(
        2.0 * 0.2 * squeeze[0].min(squeeze[1]) > weight,
        "squeeze {squeeze:?} cannot hold {weight} N"
    );
    let t = w.time();
    w.remove_support_at(t + 0.01);
    run(&mut w, 500);
    assert!(!w.support().present());
    let z = w.truth().box_pose.translation.z;
    assert!(w.truth().support_force == 0.0);
    // sags by the pads' tangential stiffness only: below a millimetre, no slip
    assert!(z0 - z < 1e-3, "box sank {} m", z0 - z);
    assert!(
        w.truth().slip_distance.iter().all(|s| *s < 1e-3),
        "slip {:?}",
        w.truth().slip_distance
    );
}

#[test]
fn box_drops_when_the_squeeze_is_too_weak_for_its_weight() {
    let mut w = clamping_world(0.0002);
    let squeeze = w.truth().normal_force;
    let weight = w.object().mass() * 9.81;
    assert!(
        2.0 * 0.2 * (squeeze[0] + squeeze[1]) / 2.0 < weight,
        "squeeze {squeeze:?} holds the box"
    );
    let z0 = w.truth().box_pose.translation.z;
    w.set_support(false);
    run(&mut w, 300);
    let z = w.truth().box_pose.translation.z;
    assert!(z0 - z > 0.05, "box fell only {} m", z0 - z);
}

#[test]
fn added_load_changes_mass_com_and_pulls_the_clamped_box() {
    let mut w = clamping_world(0.006);
    w.set_support(false);
    run(&mut w, 200);
    let before = w.truth().clone();
    let t = w.time();
    w.add_load_at(
        t + 0.005,
        &Load {
            mass: 0.2,
            offset: [0.0, 0.0, 0.06],
            inertia: [0.0; 3],
        },
    )
    .expect("load");
    run(&mut w, 300);
    assert!((w.object().mass() - 0.6).abs() < 1e-12);
    assert!((w.object().com_local() - Vector3::new(0.0, 0.0, 0.02)).norm() < 1e-12);
    // the pads now carry 0.6 kg: the tangential contact forces grew by the load's weight
    let lift = |g: &vcan_tests::physics::GroundTruth| -> f64 {
        (0..2)
            .map(|k| {
                let r = g.pad_pose[k].rotation;
                (r * g.contact_wrench[k].fixed_rows::<3>(3).into_owned()).z
            })
            .sum()
    };
    let extra = lift(w.truth()) - lift(&before);
    assert!(
        (extra - 0.2 * 9.81).abs() < 0.1,
        "pads lift {extra} N more, load weighs {}",
        0.2 * 9.81
    );
}

#[test]
fn box_wrench_window_acts_only_inside_its_window() {
    let mut w = clamping_world(0.006);
    w.set_support(false);
    run(&mut w, 200);
    let t0 = w.time();
    let wrench = nalgebra::Vector6::new(0.0, 0.0, 0.0, 2.0, 0.0, 0.0);
    w.add_box_wrench(BoxWrench {
        wrench,
        start: t0 + 0.05,
        end: t0 + 0.15,
    })
    .expect("wrench");
    run(&mut w, 40);
    let x_before = w.truth().box_pose.translation.x;
    run(&mut w, 100);
    let x_during = w.truth().box_pose.translation.x;
    run(&mut w, 300);
    let x_after = w.truth().box_pose.translation.x;
    assert!(
        x_during - x_before > 1e-5,
        "a 2 N push along x moved the box {} m",
        x_during - x_before
    );
    assert!(
        (x_after - x_before).abs() < 0.5 * (x_during - x_before),
        "the box did not come back"
    );
}

#[test]
fn ik_puts_both_pads_at_their_targets() {
    let robot = robot();
    let params = WorldParams::default();
    let pose = default_box_pose();
    let q = initial_configuration(&robot, &params, &pose, 0.003).expect("ik");
    let model = DualArmModel::dual_arm_from_robot(&robot).expect("model");
    let mut data = model.new_data();
    model.update_kinematics(&mut data, &q);
    let targets = pad_targets_for_box(&pose, &params.object.size, 0.003);
    for (k, side) in ["left_pad", "right_pad"].iter().enumerate() {
        let p = model.frame_pose(&data, model.frame(side).expect("frame"));
        assert!((p.translation.vector - targets[k].translation.vector).norm() < 1e-9);
        assert!(p.rotation.angle_to(&targets[k].rotation) < 1e-9);
        // pad x points into the box: from the pad towards the box centre
        let x = p.rotation * Vector3::x();
        let to_centre = (pose.translation.vector - p.translation.vector).normalize();
        assert!(x.dot(&to_centre) > 0.999);
    }
    let lim = model.limits();
    assert!((0..NJ).all(|i| q[i] >= lim.lower[i] && q[i] <= lim.upper[i]));
}

#[test]
fn mismatched_link_mass_changes_the_gravity_load() {
    use vcan_tests::physics::{LinkScale, ModelMismatch};
    let robot = robot();
    let nominal =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    let params = WorldParams {
        mismatch: ModelMismatch {
            link_mass_scale: vec![LinkScale {
                link: "left_link3".into(),
                scale: 1.3,
            }],
            ..ModelMismatch::default()
        },
        ..WorldParams::default()
    };
    let heavy = world_at_box(&robot, params, &default_box_pose(), 0.05).expect("world");
    let f = |w: &World| w.model().body_inertial(2).expect("body").0;
    assert!((f(&heavy) / f(&nominal) - 1.3).abs() < 1e-12);
    let bad = WorldParams {
        mismatch: ModelMismatch {
            link_mass_scale: vec![LinkScale {
                link: "left_link99".into(),
                scale: 1.3,
            }],
            ..ModelMismatch::default()
        },
        ..WorldParams::default()
    };
    let err = world_at_box(&robot, bad, &default_box_pose(), 0.05).expect_err("unknown link");
    assert!(err.to_string().contains("left_link99"), "{err}");
}

#[test]
fn sensor_on_an_accelerating_pad_reads_weight_minus_mass_times_acceleration() {
    // Newton–Euler on the pad: with no contact the sensor feels m (g − a_c). Swing the left shoulder
    // (0.3 rad at 2 Hz, pad ~0.5 m from the axis: tens of m/s²) and compare with a_c from a central
    // difference of the pad's centre of mass over cycles (independent of the emulator's own estimate).
    let robot = robot();
    let mut w =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.08).expect("world");
    w.set_pad_contact(0, false);
    w.set_pad_contact(1, false);
    servo_all(&mut w);
    let model = DualArmModel::dual_arm_from_robot(&robot).expect("model");
    let sensor = model.frame("left_ft_sensor").expect("frame");
    let (m, c_s, _) = model.tool_inertial(sensor);
    let mut data = model.new_data();
    let q0 = *w.targets();
    let mut com = Vec::new();
    let mut force_world = Vec::new();
    let dt = 1e-3;
    for k in 0..600 {
        let mut t = q0;
        t[0] += 0.3 * (2.0 * std::f64::consts::PI * 2.0 * k as f64 * dt).sin();
        w.set_targets(&t);
        w.step_cycle();
        let truth = w.truth();
        model.update_kinematics(&mut data, &truth.q);
        let pose = model.frame_pose(&data, sensor);
        com.push((pose * nalgebra::Point3::from(c_s)).coords);
        let f_s = truth.sensor_wrench[0].fixed_rows::<3>(3).into_owned();
        force_world.push(pose.rotation * f_s);
    }
    let g = model.gravity();
    let mut max_err: f64 = 0.0;
    let mut max_inertial: f64 = 0.0;
    for k in 300..599 {
        let a = (com[k + 1] - 2.0 * com[k] + com[k - 1]) / (dt * dt);
        let expected = (g - a) * m;
        max_err = max_err.max((force_world[k] - expected).norm());
        max_inertial = max_inertial.max((a * m).norm());
    }
    eprintln!("inertial {max_inertial} N, error {max_err} N");
    assert!(
        max_inertial > 1.0,
        "the pad should accelerate (m a up to {max_inertial} N)"
    );
    assert!(
        max_err < 0.05 * max_inertial,
        "sensor force off by {max_err} N, inertial force up to {max_inertial} N"
    );
}
