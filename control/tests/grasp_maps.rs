//! Identities of the grasp maps, eq. (3)–(6), on random valid grasps.
#![allow(clippy::needless_range_loop)]

use control::config::GraspConfig;
use control::grasp::{GraspMaps, GraspStatus, Vec12, wrench_shift};
use nalgebra::{Isometry3, Matrix3, Rotation3, SMatrix, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng, rngs::SmallRng};

/// Two pads facing each other across a box of width `w` centred at `c`, with the clamp axis `axis`
/// (unit) and a roll `roll` of each pad about its normal.
fn facing_pads(c: Vector3<f64>, axis: Vector3<f64>, w: f64, roll: [f64; 2]) -> [Isometry3<f64>; 2] {
    // Pad 1 sits at c + axis w/2 and pushes along −axis; pad 2 at c − axis w/2 pushes along +axis.
    let mk = |x: Vector3<f64>, roll: f64, p: Vector3<f64>| {
        let helper = if x.z.abs() < 0.9 {
            Vector3::z()
        } else {
            Vector3::x()
        };
        let y = helper.cross(&x).normalize();
        let z = x.cross(&y);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let r = r * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        Isometry3::from_parts(p.into(), UnitQuaternion::from_rotation_matrix(&r))
    };
    [
        mk(-axis, roll[0], c + axis * (w / 2.0)),
        mk(axis, roll[1], c - axis * (w / 2.0)),
    ]
}

fn random_grasp(rng: &mut SmallRng) -> GraspMaps {
    let c = Vector3::new(
        rng.gen_range(0.2..0.6),
        rng.gen_range(-0.2..0.2),
        rng.gen_range(0.0..0.4),
    );
    let axis = Vector3::new(rng.gen_range(-0.3..0.3), 1.0, rng.gen_range(-0.3..0.3)).normalize();
    let pads = facing_pads(
        c,
        axis,
        rng.gen_range(0.05..0.3),
        [rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0)],
    );
    let mut g = GraspMaps::new();
    assert_eq!(
        g.update(&pads[0], &pads[1], &GraspConfig::default()),
        GraspStatus::Valid
    );
    g
}

fn random12(rng: &mut SmallRng, scale: f64) -> Vec12 {
    Vec12::from_fn(|_, _| rng.gen_range(-scale..scale))
}

#[test]
fn q_is_invertible_and_well_conditioned_for_valid_grasps() {
    let mut rng = SmallRng::seed_from_u64(1);
    for _ in 0..200 {
        let g = random_grasp(&mut rng);
        let err = (g.q * g.q_inv - SMatrix::<f64, 12, 12>::identity())
            .abs()
            .max();
        assert!(err < 1e-12, "Q Q⁻¹ − I = {err}");
        assert!(
            g.condition.is_finite() && g.condition < 1e3,
            "condition {}",
            g.condition
        );
    }
}

#[test]
fn purely_internal_wrench_yields_no_net_object_wrench() {
    let mut rng = SmallRng::seed_from_u64(2);
    for _ in 0..200 {
        let g = random_grasp(&mut rng);
        let w_r = Vector6::from_fn(|_, _| rng.gen_range(-20.0..20.0));
        let w_c = g.contact_wrenches(&Vector6::zeros(), &w_r);
        let w_a = g.g * w_c;
        assert!(w_a.norm() < 1e-10, "G Q⁻¹[0; W_r] = {w_a}");
        let (_, back) = g.split_wrench(&w_c);
        assert!((back - w_r).norm() < 1e-10);
    }
}

#[test]
fn two_pads_pushing_along_their_normals_give_a_positive_squeeze_and_no_object_wrench() {
    let pads = facing_pads(Vector3::new(0.4, 0.0, 0.2), Vector3::y(), 0.16, [0.3, -1.0]);
    let mut g = GraspMaps::new();
    g.update(&pads[0], &pads[1], &GraspConfig::default());
    let f = 12.0;
    let mut w_c = Vec12::zeros();
    for i in 0..2 {
        // Pad frame [m; f] = [0; f x_pad] to base axes.
        let n = pads[i].rotation * Vector3::x();
        w_c.fixed_rows_mut::<3>(6 * i + 3).copy_from(&(n * f));
    }
    let (w_a, w_r) = g.split_wrench(&w_c);
    assert!(
        w_a.norm() < 1e-12,
        "opposing pushes carry no object wrench: {w_a}"
    );
    assert!((w_r[3] - f).abs() < 1e-12, "W_r,x = squeeze = {}", w_r[3]);
    assert!(
        (w_r - Vector6::new(0.0, 0.0, 0.0, f, 0.0, 0.0)).norm() < 1e-12,
        "only the normal internal component: {w_r}"
    );
}

#[test]
fn velocity_map_eq6_is_power_dual_to_wrench_map_eq5() {
    let mut rng = SmallRng::seed_from_u64(3);
    for _ in 0..200 {
        let g = random_grasp(&mut rng);
        let w_c = random12(&mut rng, 30.0);
        let xd_c = random12(&mut rng, 1.0);
        let (w_a, w_r) = g.split_wrench(&w_c);
        let (xd_a, xd_r) = g.split_twist(&xd_c);
        let p_obj = w_a.dot(&xd_a) + w_r.dot(&xd_r);
        let p_contacts = w_c.dot(&xd_c);
        assert!(
            (p_obj - p_contacts).abs() < 1e-9 * (1.0 + p_contacts.abs()),
            "{p_obj} vs {p_contacts}"
        );
        let back = g.contact_twists(&xd_a, &xd_r);
        assert!((back - xd_c).norm() < 1e-10);
    }
}

#[test]
fn rigid_motion_of_both_pads_has_zero_relative_twist_and_equals_the_object_twist() {
    let mut rng = SmallRng::seed_from_u64(4);
    for _ in 0..100 {
        let g = random_grasp(&mut rng);
        let twist = Vector6::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        let mut xd_c = Vec12::zeros();
        for i in 0..2 {
            // Twist carried from p_a to p_i: v_i = v + ω × (p_i − p_a) (transpose of the wrench shift).
            let r = g.pads[i].translation.vector - g.p_a;
            xd_c.fixed_rows_mut::<6>(6 * i)
                .copy_from(&(wrench_shift(&r).transpose() * twist));
        }
        let (xd_a, xd_r) = g.split_twist(&xd_c);
        assert!((xd_a - twist).norm() < 1e-10);
        assert!(
            xd_r.norm() < 1e-10,
            "relative twist of a rigid motion: {xd_r}"
        );
    }
}

#[test]
fn closing_the_pads_is_a_positive_relative_normal_velocity() {
    let pads = facing_pads(Vector3::new(0.4, 0.0, 0.2), Vector3::y(), 0.16, [0.0, 0.0]);
    let mut g = GraspMaps::new();
    g.update(&pads[0], &pads[1], &GraspConfig::default());
    let mut xd_c = Vec12::zeros();
    for i in 0..2 {
        let n = pads[i].rotation * Vector3::x();
        xd_c.fixed_rows_mut::<3>(6 * i + 3).copy_from(&(n * 0.01));
    }
    let (xd_a, xd_r) = g.split_twist(&xd_c);
    assert!(xd_a.norm() < 1e-12);
    assert!(
        (xd_r[3] - 0.02).abs() < 1e-12,
        "separation shrinks at 2 cm/s: {}",
        xd_r[3]
    );
}

#[test]
fn invalid_grasps_are_flagged() {
    let cfg = GraspConfig::default();
    let mut g = GraspMaps::new();
    let pads = facing_pads(Vector3::new(0.4, 0.0, 0.2), Vector3::y(), 0.16, [0.0, 0.0]);
    // Pads turned away from each other.
    let turned = Isometry3::from_parts(
        pads[1].translation,
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
            * pads[1].rotation,
    );
    assert_eq!(g.update(&pads[0], &turned, &cfg), GraspStatus::NotFacing);
    // Coincident pads.
    assert_eq!(
        g.update(&pads[0], &pads[0], &cfg),
        GraspStatus::BadSeparation
    );
    // Non-finite pose.
    let mut bad = pads[1];
    bad.translation.vector.x = f64::NAN;
    assert_eq!(g.update(&pads[0], &bad, &cfg), GraspStatus::Singular);
    // And a valid one again.
    assert_eq!(g.update(&pads[0], &pads[1], &cfg), GraspStatus::Valid);
}
