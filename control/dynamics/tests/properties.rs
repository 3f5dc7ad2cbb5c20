//! Physical and mathematical properties of the dynamics of the dual-arm robot, checked at
//! random configurations within the joint limits.

mod common;

use common::{FRAMES, model, random_q, random_vec, rng};
use dynamics::ExternalWrench;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

type V14 = SVector<f64, 14>;
type M14 = SMatrix<f64, 14, 14>;

fn mass(m: &dynamics::DualArmModel, d: &mut dynamics::Data<14>, q: &V14) -> M14 {
    let mut out = M14::zeros();
    m.mass_matrix(d, q, &mut out);
    out
}

/// Rotation vector of a rotation R close to the identity: vee((R − Rᵀ)/2) = sin θ · axis
/// (acos-based log maps lose half the digits at such small angles).
fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let a = (r - r.transpose()) * 0.5;
    Vector3::new(a[(2, 1)], a[(0, 2)], a[(1, 0)])
}

#[test]
fn mass_matrix_is_symmetric_positive_definite_at_random_configurations() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(1);
    for _ in 0..50 {
        let q = random_q(&m, &mut r);
        let mm = mass(&m, &mut d, &q);
        assert!((mm - mm.transpose()).amax() < 1e-14, "M not symmetric");
        let eig = mm.symmetric_eigenvalues();
        assert!(
            eig.min() > 1e-6,
            "M not positive definite: min eigenvalue {}",
            eig.min()
        );
        // Left and right arms are not coupled through a fixed torso.
        assert_eq!(mm.fixed_view::<7, 7>(0, 7).amax(), 0.0);
    }
}

#[test]
fn rnea_equals_mass_matrix_times_qdd_plus_coriolis_plus_gravity() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(2);
    for _ in 0..50 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        let qdd = random_vec(&mut r, 5.0);
        let tau = m.rnea(&mut d, &q, &qd, &qdd);
        let rhs =
            mass(&m, &mut d, &q) * qdd + m.coriolis(&mut d, &q, &qd) + m.gravity_torque(&mut d, &q);
        assert!(
            (tau - rhs).amax() < 1e-10,
            "|RNEA − (Mq̈ + Cq̇ + G)| = {}",
            (tau - rhs).amax()
        );
    }
}

#[test]
fn coriolis_is_quadratic_in_velocity() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(3);
    let q = random_q(&m, &mut r);
    let qd = random_vec(&mut r, 2.0);
    let c1 = m.coriolis(&mut d, &q, &qd);
    let c3 = m.coriolis(&mut d, &q, &(qd * 3.0));
    assert!((c3 - c1 * 9.0).amax() < 1e-10);
    assert!(
        c1.amax() > 1e-3,
        "Coriolis torques should not vanish at 2 rad/s"
    );
}

#[test]
fn coriolis_transpose_plus_coriolis_equals_mass_matrix_derivative_along_qd() {
    // Ṁ = C + Cᵀ (Ṁ − 2C skew-symmetric), so Cᵀq̇ + Cq̇ = Ṁq̇; Ṁ by a central difference of M
    // along q̇.
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(4);
    for _ in 0..30 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        let eps = 1e-6;
        let mdot =
            (mass(&m, &mut d, &(q + qd * eps)) - mass(&m, &mut d, &(q - qd * eps))) / (2.0 * eps);
        let lhs = m.coriolis_transpose_qd(&mut d, &q, &qd) + m.coriolis(&mut d, &q, &qd);
        let rhs = mdot * qd;
        assert!(
            (lhs - rhs).amax() < 1e-7,
            "|Cᵀq̇ + Cq̇ − Ṁq̇| = {}",
            (lhs - rhs).amax()
        );
    }
}

#[test]
fn coriolis_transpose_qd_equals_kinetic_energy_gradient() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(5);
    for _ in 0..20 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        let ct = m.coriolis_transpose_qd(&mut d, &q, &qd);
        let eps = 1e-6;
        for k in 0..14 {
            let mut e = V14::zeros();
            e[k] = eps;
            let g = (m.kinetic_energy(&mut d, &(q + e), &qd)
                - m.kinetic_energy(&mut d, &(q - e), &qd))
                / (2.0 * eps);
            assert!(
                (ct[k] - g).abs() < 1e-7,
                "joint {k}: Cᵀq̇ {} vs ∂T/∂q {}",
                ct[k],
                g
            );
        }
    }
}

#[test]
fn kinetic_energy_equals_half_qd_mass_matrix_qd() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(6);
    for _ in 0..20 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        let t = m.kinetic_energy(&mut d, &q, &qd);
        let t_m = 0.5 * qd.dot(&(mass(&m, &mut d, &q) * qd));
        assert!((t - t_m).abs() < 1e-12 * (1.0 + t.abs()));
        assert!(t > 0.0);
    }
}

#[test]
fn gravity_torque_equals_potential_energy_gradient() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(7);
    for _ in 0..20 {
        let q = random_q(&m, &mut r);
        let g = m.gravity_torque(&mut d, &q);
        let eps = 1e-6;
        for k in 0..14 {
            let mut e = V14::zeros();
            e[k] = eps;
            let dv = (m.potential_energy(&mut d, &(q + e)) - m.potential_energy(&mut d, &(q - e)))
                / (2.0 * eps);
            assert!(
                (g[k] - dv).abs() < 1e-7,
                "joint {k}: G {} vs ∂V/∂q {}",
                g[k],
                dv
            );
        }
        let rnea_static = m.rnea(&mut d, &q, &V14::zeros(), &V14::zeros());
        assert!((rnea_static - g).amax() < 1e-12);
    }
}

#[test]
fn holding_the_left_arm_horizontal_needs_shoulder_torque_equal_to_its_weight_moment() {
    // left_j1 = −π/2 swings the hanging arm forward to horizontal (+x). The shoulder-pitch
    // torque holding it is −g Σ mₖ dₖ, dₖ each mass's distance from the shoulder axis
    // (numbers of config/robot/gen_urdf.py: link masses, COM offsets; sensor body in link 7, pad).
    let m = model();
    let mut d = m.new_data();
    let mut q = V14::zeros();
    q[0] = -std::f64::consts::FRAC_PI_2;
    let moment = 1.3 * 0.0
        + 1.1 * 0.02
        + 2.2 * (0.06 + 0.11)
        + 1.5 * (0.28 + 0.065)
        + 1.0 * (0.41 + 0.07)
        + 0.6 * (0.54 + 0.02)
        + 0.6 * (0.59 + 0.013125)
        + 0.15 * (0.59 + 0.035 + 0.01);
    let g = m.gravity_torque(&mut d, &q);
    assert!(
        (g[0] - (-9.81 * moment)).abs() < 1e-9,
        "G[0] = {}, expected {}",
        g[0],
        -9.81 * moment
    );
    // j2 rolls about x, along which the arm now lies: the weight has no moment about it.
    assert!(g[1].abs() < 1e-9);
    // The right arm still hangs: no torque.
    assert!(g.fixed_rows::<7>(7).amax() < 1e-9);
}

#[test]
fn mirrored_arms_at_equal_angles_have_mirrored_pads_and_equal_gravity_torques() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(8);
    let (lp, rp) = (m.frame("left_pad").unwrap(), m.frame("right_pad").unwrap());
    let mirror = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
    for _ in 0..20 {
        let q7 = random_q(&m, &mut r).fixed_rows::<7>(0).into_owned();
        let mut q = V14::zeros();
        q.fixed_rows_mut::<7>(0).copy_from(&q7);
        q.fixed_rows_mut::<7>(7).copy_from(&q7);
        m.update_kinematics(&mut d, &q);
        let (rl, pl) = m.frame_rotation_translation(&d, lp);
        let (rr, pr) = m.frame_rotation_translation(&d, rp);
        assert!(
            (mirror * pl - pr).amax() < 1e-12,
            "pad positions not mirrored"
        );
        // A reflection maps the frame axes to the mirrored ones with y flipped (handedness).
        assert!(
            (mirror * rl * mirror - rr).amax() < 1e-12,
            "pad orientations not mirrored"
        );
        let g = m.gravity_torque(&mut d, &q);
        assert!((g.fixed_rows::<7>(0) - g.fixed_rows::<7>(7)).amax() < 1e-10);
    }
}

#[test]
fn frame_jacobians_match_finite_differences_of_forward_kinematics() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(9);
    let mut j = SMatrix::<f64, 6, 14>::zeros();
    for _ in 0..10 {
        let q = random_q(&m, &mut r);
        for name in FRAMES {
            let f = m.frame(name).unwrap();
            m.update_kinematics(&mut d, &q);
            m.frame_jacobian(&d, f, &mut j);
            let eps = 1e-6;
            for k in 0..14 {
                let mut e = V14::zeros();
                e[k] = eps;
                m.update_kinematics(&mut d, &(q + e));
                let (rp, pp) = m.frame_rotation_translation(&d, f);
                m.update_kinematics(&mut d, &(q - e));
                let (rm, pm) = m.frame_rotation_translation(&d, f);
                let lin = (pp - pm) / (2.0 * eps);
                // ω from R(q+ε) R(q−ε)ᵀ = exp([ω] 2ε), base frame.
                let ang = log_so3(&(rp * rm.transpose())) / (2.0 * eps);
                let col = j.column(k);
                assert!(
                    (col.fixed_rows::<3>(0) - ang).amax() < 1e-8,
                    "{name} joint {k} angular"
                );
                assert!(
                    (col.fixed_rows::<3>(3) - lin).amax() < 1e-8,
                    "{name} joint {k} linear"
                );
            }
        }
    }
}

#[test]
fn point_jacobian_matches_finite_difference_of_moved_point() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(10);
    let mut j = SMatrix::<f64, 6, 14>::zeros();
    let point = Vector3::new(0.03, -0.02, 0.05); // in the frame's coordinates
    for _ in 0..10 {
        let q = random_q(&m, &mut r);
        for name in ["left_link4", "right_pad", "left_ft_sensor"] {
            let f = m.frame(name).unwrap();
            m.update_kinematics(&mut d, &q);
            m.point_jacobian(&d, f, &point, &mut j);
            let mut frame_j = SMatrix::<f64, 6, 14>::zeros();
            m.frame_jacobian(&d, f, &mut frame_j);
            assert!((j.fixed_rows::<3>(0) - frame_j.fixed_rows::<3>(0)).amax() == 0.0);
            let eps = 1e-6;
            for k in 0..14 {
                let mut e = V14::zeros();
                e[k] = eps;
                m.update_kinematics(&mut d, &(q + e));
                let (rp, pp) = m.frame_rotation_translation(&d, f);
                m.update_kinematics(&mut d, &(q - e));
                let (rm, pm) = m.frame_rotation_translation(&d, f);
                let v = ((pp + rp * point) - (pm + rm * point)) / (2.0 * eps);
                assert!(
                    (j.fixed_view::<3, 1>(3, k) - v).amax() < 1e-8,
                    "{name} joint {k}"
                );
            }
        }
    }
}

#[test]
fn frame_velocity_equals_jacobian_times_qd() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(11);
    let mut j = SMatrix::<f64, 6, 14>::zeros();
    for _ in 0..10 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        m.update_kinematics(&mut d, &q);
        for name in FRAMES {
            let f = m.frame(name).unwrap();
            m.frame_jacobian(&d, f, &mut j);
            assert!((m.frame_velocity(&d, f, &qd) - j * qd).amax() < 1e-12);
        }
    }
}

#[test]
fn frame_acceleration_is_the_time_derivative_of_the_frame_velocity_along_a_trajectory() {
    // q(t) = q + q̇ t + ½ q̈ t²; d/dt [ω; v] by a central difference in t.
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(16);
    for _ in 0..10 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        let qdd = random_vec(&mut r, 5.0);
        for name in FRAMES {
            let f = m.frame(name).unwrap();
            m.update_kinematics(&mut d, &q);
            let acc = m.frame_acceleration(&d, f, &qd, &qdd);
            let h = 1e-6;
            let twist_at = |d: &mut dynamics::Data<14>, t: f64| {
                m.update_kinematics(d, &(q + qd * t + qdd * (0.5 * t * t)));
                m.frame_velocity(d, f, &(qd + qdd * t))
            };
            let fd = (twist_at(&mut d, h) - twist_at(&mut d, -h)) / (2.0 * h);
            assert!((acc - fd).amax() < 1e-6, "{name}: {acc} vs {fd}");
        }
    }
}

#[test]
fn arm_joints_move_only_their_own_pad() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(12);
    let mut j = SMatrix::<f64, 6, 14>::zeros();
    let q = random_q(&m, &mut r);
    m.update_kinematics(&mut d, &q);
    for (name, own) in [("left_pad", 0..7), ("right_ft_sensor", 7..14)] {
        let f = m.frame(name).unwrap();
        let mask = m.joint_mask(f);
        m.frame_jacobian(&d, f, &mut j);
        for (k, &moves) in mask.iter().enumerate() {
            assert_eq!(moves, own.contains(&k), "{name} mask joint {k}");
            let col_norm = j.column(k).norm();
            if own.contains(&k) {
                assert!(col_norm > 1e-3, "{name}: joint {k} should move it");
            } else {
                assert_eq!(col_norm, 0.0, "{name}: joint {k} must not move it");
            }
        }
    }
    let torso = m.frame("torso").unwrap();
    assert_eq!(m.joint_mask(torso), [false; 14]);
}

#[test]
fn forward_dynamics_inverts_rnea() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(13);
    for _ in 0..30 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        let qdd = random_vec(&mut r, 5.0);
        let tau = m.rnea(&mut d, &q, &qd, &qdd);
        let back = m.forward_dynamics(&mut d, &q, &qd, &tau);
        assert!(
            (back - qdd).amax() < 1e-8,
            "|FD(RNEA(q̈)) − q̈| = {}",
            (back - qdd).amax()
        );
    }
}

#[test]
fn unactuated_arm_falls_with_gravity_and_nan_input_gives_nan() {
    let m = model();
    let mut d = m.new_data();
    let mut q = V14::zeros();
    q[0] = -1.0; // left arm swung forward: gravity pulls it back towards hanging (q1 → 0)
    let qdd = m.forward_dynamics(&mut d, &q, &V14::zeros(), &V14::zeros());
    assert!(
        qdd[0] > 1.0,
        "left shoulder should accelerate back down, q̈₁ = {}",
        qdd[0]
    );
    q[3] = f64::NAN;
    let nan = m.forward_dynamics(&mut d, &q, &V14::zeros(), &V14::zeros());
    assert!(nan.iter().all(|x| x.is_nan()));
}

#[test]
fn rnea_with_wrenches_subtracts_jacobian_transpose_of_the_wrenches() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(14);
    let mut jl = SMatrix::<f64, 6, 14>::zeros();
    let mut jr = SMatrix::<f64, 6, 14>::zeros();
    let (lp, rf) = (
        m.frame("left_pad").unwrap(),
        m.frame("right_link5").unwrap(),
    );
    for _ in 0..10 {
        let q = random_q(&m, &mut r);
        let qd = random_vec(&mut r, 2.0);
        let qdd = random_vec(&mut r, 5.0);
        let wl = dynamics::Vec6::from_fn(|_, _| rand::Rng::gen_range(&mut r, -5.0..5.0));
        let wr = dynamics::Vec6::from_fn(|_, _| rand::Rng::gen_range(&mut r, -5.0..5.0));
        let ext = [
            ExternalWrench {
                frame: lp,
                wrench: wl,
            },
            ExternalWrench {
                frame: rf,
                wrench: wr,
            },
        ];
        let tau_ext = m.rnea_with_wrenches(&mut d, &q, &qd, &qdd, &ext);
        m.frame_jacobian(&d, lp, &mut jl);
        m.frame_jacobian(&d, rf, &mut jr);
        let expected = m.rnea(&mut d, &q, &qd, &qdd) - jl.transpose() * wl - jr.transpose() * wr;
        assert!((tau_ext - expected).amax() < 1e-10);
    }
}

#[test]
fn sensor_tool_side_is_the_pad_with_its_mass_centred_between_sensor_and_face() {
    let m = model();
    let (mass, com, inertia) = m.tool_inertial(m.frame("left_ft_sensor").unwrap());
    assert!((mass - 0.15).abs() < 1e-12);
    // Pad 0.02 m thick between the sensor plane (z = 0) and the contact face (z = −0.02).
    // (The URDF writes the pad's pitch π/2 with 9 decimals: 1e-11-level offsets.)
    assert!(
        (com - Vector3::new(0.0, 0.0, -0.01)).amax() < 1e-9,
        "com {com}"
    );
    // Box 0.02 × 0.045 × 0.045 (thickness along sensor z): Izz = m (2·0.045²)/12.
    let izz = 0.15 * (2.0 * 0.045 * 0.045) / 12.0;
    assert!((inertia[(2, 2)] - izz).abs() < 1e-9);
    let (mr, comr, _) = m.tool_inertial(m.frame("right_ft_sensor").unwrap());
    assert!((mr - mass).abs() < 1e-12 && (comr - com).amax() < 1e-9);
    // The pad frame itself: COM half the thickness behind the face (pad x points out).
    let (mp, comp, _) = m.tool_inertial(m.frame("left_pad").unwrap());
    assert!((mp - 0.15).abs() < 1e-12 && (comp - Vector3::new(-0.01, 0.0, 0.0)).amax() < 1e-9);
}

#[test]
fn pad_frame_x_axis_points_out_of_the_tool_at_zero_configuration() {
    // docs/CONVENTIONS.md: pad x normal to the face, out of the pad; sensor z from pad to wrist.
    // At q = 0 the arms hang down: the tool points down (−z), so pad x = −z and sensor z = +z.
    let m = model();
    let mut d = m.new_data();
    m.update_kinematics(&mut d, &V14::zeros());
    let (r_pad, p_pad) = m.frame_rotation_translation(&d, m.frame("left_pad").unwrap());
    let (r_ft, p_ft) = m.frame_rotation_translation(&d, m.frame("left_ft_sensor").unwrap());
    assert!((r_pad.column(0) - Vector3::new(0.0, 0.0, -1.0)).amax() < 1e-9);
    assert!((r_ft.column(2) - Vector3::new(0.0, 0.0, 1.0)).amax() < 1e-12);
    // Shoulder at z = 0.45, 0.06 + 0.06 + 0.22 + 0.13 + 0.13 + 0.05 to the flange, 0.035 sensor,
    // 0.02 pad.
    assert!(
        (p_ft - Vector3::new(0.0, 0.28, 0.45 - 0.625)).amax() < 1e-12,
        "{p_ft}"
    );
    assert!(
        (p_pad - Vector3::new(0.0, 0.28, 0.45 - 0.645)).amax() < 1e-12,
        "{p_pad}"
    );
}

#[test]
fn cached_kinematics_follow_the_latest_configuration() {
    let m = model();
    let mut d = m.new_data();
    let mut r = rng(15);
    let f = m.frame("right_pad").unwrap();
    let (q1, q2) = (random_q(&m, &mut r), random_q(&m, &mut r));
    m.update_kinematics(&mut d, &q1);
    let p1 = m.frame_pose(&d, f);
    let _ = m.gravity_torque(&mut d, &q2);
    let p2 = m.frame_pose(&d, f);
    m.update_kinematics(&mut d, &q1);
    assert_eq!(m.frame_pose(&d, f), p1);
    assert!((p1.translation.vector - p2.translation.vector).norm() > 1e-6);
    // frame_pose and frame_rotation_translation agree.
    let (rot, pos) = m.frame_rotation_translation(&d, f);
    assert!((p1.rotation.to_rotation_matrix().matrix() - rot).amax() < 1e-12);
    assert_eq!(p1.translation.vector, pos);
}
