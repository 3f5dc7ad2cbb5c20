//! Eq. (14)–(15): strict priority, hard bounds, null-space joint compliance, and the baselines.
#![allow(clippy::needless_range_loop)]

use control::hqp::{
    ClarabelHqp, ContactJacobian, HqpSolver, JointBounds, JointVec, NullSpaceProjection, TaskVec,
    solve_fresh,
};
use nalgebra::SMatrix;
use rand::{Rng, SeedableRng, rngs::SmallRng};

/// A random block-diagonal contact Jacobian (each pad moved only by its own arm's 7 joints).
fn random_jacobian(rng: &mut SmallRng) -> ContactJacobian {
    let mut j = ContactJacobian::zeros();
    for r in 0..12 {
        for c in 0..14 {
            if (r < 6) == (c < 7) {
                j[(r, c)] = rng.gen_range(-0.6..0.6);
            }
        }
    }
    j
}

fn wide_bounds() -> JointBounds {
    JointBounds {
        lower: JointVec::from_element(-10.0),
        upper: JointVec::from_element(10.0),
    }
}

fn rand_vec<const N: usize>(rng: &mut SmallRng, s: f64) -> SMatrix<f64, N, 1> {
    SMatrix::from_fn(|_, _| rng.gen_range(-s..s))
}

#[test]
fn level_two_never_changes_level_one_task_velocity() {
    let mut rng = SmallRng::seed_from_u64(21);
    let mut hqp = ClarabelHqp::new(100, 1e-9).unwrap();
    for _ in 0..100 {
        let j = random_jacobian(&mut rng);
        let xd: TaskVec = rand_vec(&mut rng, 0.1);
        let qd_c: JointVec = rand_vec(&mut rng, 1.0);
        let b = JointBounds {
            lower: JointVec::from_element(-1.0),
            upper: JointVec::from_element(1.0),
        };
        let mut qd1 = JointVec::zeros();
        assert!(
            hqp.level1(&j, &xd, 1e-4, &JointVec::zeros(), &b, &mut qd1)
                .status
                .is_ok()
        );
        let mut qd2 = JointVec::zeros();
        assert!(hqp.level2(&j, &qd1, &qd_c, &b, &mut qd2).status.is_ok());
        let drift = (j * qd2 - j * qd1).amax();
        assert!(drift < 1e-7, "level 2 moved the task by {drift}");
        assert!((qd2 - qd1).norm() > 1e-3, "level 2 used the null space");
    }
}

#[test]
fn bounds_hold_when_tasks_conflict_with_them() {
    let mut rng = SmallRng::seed_from_u64(22);
    let mut hqp = ClarabelHqp::new(100, 1e-9).unwrap();
    for _ in 0..100 {
        let j = random_jacobian(&mut rng);
        // Tasks far beyond what the bounds permit, and a joint compliance pulling against them.
        let xd: TaskVec = rand_vec(&mut rng, 5.0);
        let qd_c: JointVec = rand_vec(&mut rng, 5.0);
        let q = rand_vec::<14>(&mut rng, 1.0);
        let q_min = JointVec::from_element(-1.05);
        let q_max = JointVec::from_element(1.05);
        let b = JointBounds::compute(&q, &q_min, &q_max, &JointVec::from_element(0.8), 1e-3);
        let mut qd1 = JointVec::zeros();
        let r1 = hqp.level1(&j, &xd, 1e-4, &JointVec::zeros(), &b, &mut qd1);
        assert!(r1.status.is_ok(), "{r1:?}");
        let mut qd2 = JointVec::zeros();
        b.clone().clamp(&mut qd1);
        let r2 = hqp.level2(&j, &qd1, &qd_c, &b, &mut qd2);
        assert!(r2.status.is_ok(), "{r2:?}");
        for i in 0..14 {
            for v in [qd1[i], qd2[i]] {
                assert!(
                    v >= b.lower[i] - 1e-7 && v <= b.upper[i] + 1e-7,
                    "joint {i}: {v} outside [{}, {}]",
                    b.lower[i],
                    b.upper[i]
                );
            }
            // The next position stays within the position limits.
            let next = q[i] + qd2[i] * 1e-3;
            assert!(next >= q_min[i] - 1e-9 && next <= q_max[i] + 1e-9);
        }
    }
}

#[test]
fn position_limits_shrink_the_velocity_bounds_within_one_cycle() {
    let q = JointVec::from_element(0.7995);
    let b = JointBounds::compute(
        &q,
        &JointVec::from_element(-1.0),
        &JointVec::from_element(0.8),
        &JointVec::from_element(2.0),
        1e-3,
    );
    for i in 0..14 {
        assert!(
            (b.upper[i] - 0.5).abs() < 1e-9,
            "(q_max − q)/Δt = 0.5 rad/s, got {}",
            b.upper[i]
        );
        assert!((b.lower[i] + 2.0).abs() < 1e-12);
    }
    // Outside the box: only motion back inside.
    let q = JointVec::from_element(0.81);
    let b = JointBounds::compute(
        &q,
        &JointVec::from_element(-1.0),
        &JointVec::from_element(0.8),
        &JointVec::from_element(2.0),
        1e-3,
    );
    for i in 0..14 {
        assert!(b.upper[i] <= 0.0 && b.lower[i] <= b.upper[i] && b.lower[i] >= -2.0);
    }
}

#[test]
fn a_braking_bound_approaches_the_limit_over_its_time_constant_and_sends_a_target_beyond_it_back_at_once()
 {
    let (lo, hi, vmax) = (
        JointVec::from_element(-1.0),
        JointVec::from_element(0.8),
        JointVec::from_element(2.0),
    );
    // 5 mrad from the upper limit, T_b = 20 ms: at most 0.25 rad/s towards it (the one-cycle
    // bound allows 5 rad/s, clipped to q̇_max).
    let b =
        JointBounds::compute_braking(&JointVec::from_element(0.795), &lo, &hi, &vmax, 1e-3, 0.02);
    for i in 0..14 {
        assert!((b.upper[i] - 0.25).abs() < 1e-9, "b_M {}", b.upper[i]);
        assert!((b.lower[i] + 2.0).abs() < 1e-12);
    }
    // Integrating the bound: the gap shrinks by (1 − Δt/T_b) per cycle, never past the limit.
    let mut q = 0.795;
    for _ in 0..1000 {
        let b =
            JointBounds::compute_braking(&JointVec::from_element(q), &lo, &hi, &vmax, 1e-3, 0.02);
        q += b.upper[0] * 1e-3;
        assert!(q <= 0.8);
    }
    assert!(0.8 - q < 1e-9, "gap after 1 s {}", 0.8 - q);
    // 0.1 mrad beyond the upper bound (it tightened): back by at least that within one cycle, not
    // over T_b; the lower side brakes alike.
    let b =
        JointBounds::compute_braking(&JointVec::from_element(0.8001), &lo, &hi, &vmax, 1e-3, 0.02);
    assert!(
        b.upper[0] <= -0.1 + 1e-9 && b.lower[0] <= b.upper[0],
        "{b:?}"
    );
    let b =
        JointBounds::compute_braking(&JointVec::from_element(-0.995), &lo, &hi, &vmax, 1e-3, 0.02);
    assert!((b.lower[0] + 0.25).abs() < 1e-9, "b_m {}", b.lower[0]);
    // T_b below one period is the paper's bound.
    let a =
        JointBounds::compute_braking(&JointVec::from_element(0.7995), &lo, &hi, &vmax, 1e-3, 0.0);
    let p = JointBounds::compute(&JointVec::from_element(0.7995), &lo, &hi, &vmax, 1e-3);
    assert_eq!(a, p);
}

#[test]
fn joint_admittance_acts_only_in_the_null_space_of_the_contact_jacobian() {
    let mut rng = SmallRng::seed_from_u64(23);
    let mut hqp = ClarabelHqp::new(100, 1e-9).unwrap();
    for _ in 0..50 {
        let j = random_jacobian(&mut rng);
        let qd_c: JointVec = rand_vec(&mut rng, 0.3);
        let b = wide_bounds();
        let mut qd1 = JointVec::zeros();
        hqp.level1(
            &j,
            &TaskVec::zeros(),
            1e-4,
            &JointVec::zeros(),
            &b,
            &mut qd1,
        );
        let mut qd2 = JointVec::zeros();
        hqp.level2(&j, &qd1, &qd_c, &b, &mut qd2);
        assert!(
            (j * qd2).amax() < 1e-7,
            "compliance leaked into the pad motion: {}",
            (j * qd2).amax()
        );
        // With inactive bounds, level 2 is exactly the orthogonal null-space projection of q̇_c.
        let (mut task, mut projected) = (JointVec::zeros(), JointVec::zeros());
        NullSpaceProjection::solve(
            &j,
            &TaskVec::zeros(),
            &qd_c,
            1e-9,
            &mut task,
            &mut projected,
        );
        assert!(
            (qd2 - projected).amax() < 1e-6,
            "{}",
            (qd2 - projected).amax()
        );
    }
}

#[test]
fn weighted_qp_baseline_lets_joint_compliance_disturb_the_task_where_hqp_does_not() {
    let mut rng = SmallRng::seed_from_u64(24);
    let mut hqp = ClarabelHqp::new(100, 1e-9).unwrap();
    let j = random_jacobian(&mut rng);
    let xd: TaskVec = rand_vec(&mut rng, 0.05);
    let qd_c: JointVec = rand_vec(&mut rng, 0.5);
    let b = wide_bounds();
    let mut weighted = JointVec::zeros();
    hqp.level1(&j, &xd, 1e-2, &qd_c, &b, &mut weighted);
    let mut qd1 = JointVec::zeros();
    hqp.level1(&j, &xd, 1e-4, &JointVec::zeros(), &b, &mut qd1);
    let mut strict = JointVec::zeros();
    hqp.level2(&j, &qd1, &qd_c, &b, &mut strict);
    let e_weighted = (j * weighted - xd).norm();
    let e_strict = (j * strict - xd).norm();
    // Only the damping ρ = 1e-4 of eq. (14) separates the HQP from exact tracking.
    assert!(
        e_strict < 2e-3 * xd.norm(),
        "HQP tracks the task: {e_strict}"
    );
    assert!(
        e_weighted > 10.0 * e_strict,
        "weighted QP trades task for compliance: {e_weighted} vs {e_strict}"
    );
}

#[test]
fn null_space_baseline_violates_bounds_before_saturation_where_hqp_respects_them() {
    let mut rng = SmallRng::seed_from_u64(25);
    let mut hqp = ClarabelHqp::new(100, 1e-9).unwrap();
    let j = random_jacobian(&mut rng);
    let xd: TaskVec = rand_vec(&mut rng, 0.5);
    let qd_c: JointVec = rand_vec(&mut rng, 0.5);
    let b = JointBounds {
        lower: JointVec::from_element(-0.2),
        upper: JointVec::from_element(0.2),
    };
    let (mut task, mut ns) = (JointVec::zeros(), JointVec::zeros());
    assert!(NullSpaceProjection::solve(
        &j, &xd, &qd_c, 1e-3, &mut task, &mut ns
    ));
    let (_, over) = b.clamp(&mut ns.clone());
    assert!(
        over > 0.01,
        "the unconstrained projection ignores the bounds"
    );
    let mut qd1 = JointVec::zeros();
    hqp.level1(&j, &xd, 1e-4, &JointVec::zeros(), &b, &mut qd1);
    let (_, over) = b.clamp(&mut qd1.clone());
    assert!(over < 1e-7);
}

#[test]
fn in_place_updated_hqp_matches_freshly_built_solvers() {
    let mut rng = SmallRng::seed_from_u64(26);
    let mut hqp = ClarabelHqp::new(100, 1e-9).unwrap();
    for _ in 0..30 {
        let j = random_jacobian(&mut rng);
        let xd: TaskVec = rand_vec(&mut rng, 0.3);
        let qd_c: JointVec = rand_vec(&mut rng, 0.5);
        let b = JointBounds {
            lower: JointVec::from_element(-0.4),
            upper: JointVec::from_element(0.4),
        };
        let mut qd1 = JointVec::zeros();
        hqp.level1(&j, &xd, 1e-4, &JointVec::zeros(), &b, &mut qd1);
        let mut qd2 = JointVec::zeros();
        hqp.level2(&j, &qd1, &qd_c, &b, &mut qd2);
        let (f1, f2) =
            solve_fresh(&j, &xd, 1e-4, &JointVec::zeros(), &qd_c, &b, 100, 1e-9).unwrap();
        assert!(
            (f1 - qd1).amax() < 1e-9,
            "level 1 differs by {}",
            (f1 - qd1).amax()
        );
        assert!(
            (f2 - qd2).amax() < 1e-9,
            "level 2 differs by {}",
            (f2 - qd2).amax()
        );
    }
}

#[test]
fn non_finite_data_is_rejected_without_calling_the_solver() {
    let mut hqp = ClarabelHqp::new(100, 1e-9).unwrap();
    let mut j = ContactJacobian::zeros();
    j[(0, 0)] = f64::NAN;
    let mut out = JointVec::from_element(3.0);
    let r = hqp.level1(
        &j,
        &TaskVec::zeros(),
        1e-4,
        &JointVec::zeros(),
        &wide_bounds(),
        &mut out,
    );
    assert_eq!(r.status, control::qp::QpStatus::BadData);
    assert_eq!(out, JointVec::from_element(3.0));
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn bounds_are_ordered_and_any_velocity_inside_them_keeps_the_next_target_in_the_box(
            q in proptest::collection::vec(-4.0f64..4.0, 14),
            pick in proptest::collection::vec(0.0f64..1.0, 14),
            dt in 1e-4f64..1e-2,
            vmax in 0.1f64..3.0,
        ) {
            let q = JointVec::from_column_slice(&q);
            let (lo, hi) = (JointVec::from_element(-2.0), JointVec::from_element(1.5));
            let b = JointBounds::compute(&q, &lo, &hi, &JointVec::from_element(vmax), dt);
            for i in 0..14 {
                prop_assert!(b.lower[i] <= b.upper[i]);
                prop_assert!(b.lower[i] >= -vmax - 1e-12 && b.upper[i] <= vmax + 1e-12);
                let v = b.lower[i] + pick[i] * (b.upper[i] - b.lower[i]);
                let next = q[i] + v * dt;
                if (lo[i]..=hi[i]).contains(&q[i]) {
                    // Inside the box: it stays inside.
                    prop_assert!(next >= lo[i] - 1e-12 && next <= hi[i] + 1e-12);
                } else {
                    // Outside: it gets no farther away.
                    let dist = |x: f64| (lo[i] - x).max(x - hi[i]).max(0.0);
                    prop_assert!(dist(next) <= dist(q[i]) + 1e-12);
                }
            }
        }
    }
}
