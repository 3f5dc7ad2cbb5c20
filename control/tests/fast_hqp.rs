//! The dense HQP path (eq. 14–15) against Clarabel on random and recorded problems, its warm start,
//! its degenerate cases, and its generic instances for more joints.
#![allow(clippy::needless_range_loop)]

mod common;
mod fast_support;

use control::config::NJ;
use control::fast::{DENSE_MAX_ITER, DenseHqp, DenseHqp14};
use control::hqp::{ClarabelHqp, ContactJacobian, HqpSolver, JointBounds, JointVec, TaskVec};
use control::internal_force::ClarabelInternalForce;
use control::qp::QpStatus;
use nalgebra::{SMatrix, SVector};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// Agreement required between the dense path and Clarabel (rad/s).
const AGREE: f64 = 1e-6;
/// Distance to a bound below which a joint counts as on it.
const ACTIVE: f64 = 1e-6;

fn reference() -> ClarabelHqp {
    ClarabelHqp::new(200, 1e-10).unwrap()
}

/// A random two-arm contact Jacobian (each pad's 6 rows depend on its own arm's 7 joints).
fn random_jacobian(rng: &mut SmallRng) -> ContactJacobian {
    let mut j = ContactJacobian::zeros();
    for r in 0..12 {
        for c in 0..NJ {
            if (r < 6) == (c < 7) {
                j[(r, c)] = rng.gen_range(-1.0..1.0);
            }
        }
    }
    j
}

/// Random bounds around zero, some tight, some pinned (b_m = b_M as at a position limit).
fn random_bounds<const N: usize>(rng: &mut SmallRng) -> (SVector<f64, N>, SVector<f64, N>) {
    let mut lo = SVector::<f64, N>::zeros();
    let mut hi = SVector::<f64, N>::zeros();
    for i in 0..N {
        let u: f64 = rng.r#gen();
        let (l, h) = if u < 0.15 {
            (-rng.gen_range(0.0..0.02), rng.gen_range(0.0..0.02))
        } else if u < 0.2 {
            let v = rng.gen_range(-0.2..0.2);
            (v, v)
        } else if u < 0.3 {
            // Bound excludes zero (a joint pushed back inside its limits).
            let v = rng.gen_range(0.01..0.3);
            (v, v + rng.gen_range(0.0..0.5))
        } else {
            (-rng.gen_range(0.05..1.5), rng.gen_range(0.05..1.5))
        };
        lo[i] = l;
        hi[i] = h;
    }
    (lo, hi)
}

fn random_vec<const N: usize>(rng: &mut SmallRng, s: f64) -> SVector<f64, N> {
    SVector::<f64, N>::from_fn(|_, _| rng.gen_range(-s..s))
}

fn active_set(x: &JointVec, b: &JointBounds) -> Vec<(usize, bool)> {
    let mut v = Vec::new();
    for i in 0..NJ {
        if b.lower[i] == b.upper[i] {
            continue;
        }
        if x[i] - b.lower[i] < ACTIVE {
            v.push((i, false));
        }
        if b.upper[i] - x[i] < ACTIVE {
            v.push((i, true));
        }
    }
    v
}

/// Largest violation of the KKT conditions of eq. (14) (box-constrained least squares) at x.
fn level1_kkt<const M: usize, const N: usize>(
    j: &SMatrix<f64, M, N>,
    xd: &SVector<f64, M>,
    w: f64,
    qd_ref: &SVector<f64, N>,
    lo: &SVector<f64, N>,
    hi: &SVector<f64, N>,
    x: &SVector<f64, N>,
) -> f64 {
    let g = j.transpose() * (j * x - xd) + (x - qd_ref) * w;
    let mut worst: f64 = 0.0;
    for i in 0..N {
        worst = worst.max(lo[i] - x[i]).max(x[i] - hi[i]);
        let at_lo = x[i] - lo[i] < 1e-12;
        let at_hi = hi[i] - x[i] < 1e-12;
        let r = match (at_lo, at_hi) {
            (true, true) => 0.0,
            (true, false) => (-g[i]).max(0.0),
            (false, true) => g[i].max(0.0),
            (false, false) => g[i].abs(),
        };
        worst = worst.max(r);
    }
    worst
}

/// How a level-1 dense solution compares with Clarabel's.
#[derive(Debug, PartialEq)]
enum Agreement {
    /// Within [`AGREE`], same active bounds.
    Agree,
    /// Farther apart, but only along directions of curvature w that J barely moves: the task
    /// velocities J q̇ agree within [`AGREE`] (or Clarabel's KKT residual exceeds 1e-6: its answer is
    /// the inaccurate one), Clarabel's KKT residual is > 1e-11 while the dense
    /// one is < 1e-12, and the dense objective is not higher (Clarabel stopped early; level 2
    /// re-decides exactly those directions).
    ClarabelResidual,
}

fn objective1(l: &fast_support::Level1, x: &JointVec) -> f64 {
    (l.j * x - l.xd).norm_squared() + l.weight * (x - l.qd_ref).norm_squared()
}

/// Compares the dense level-1 solution x with Clarabel's; panics with `what` on a real disagreement.
fn compare_level1(l: &fast_support::Level1, x: &JointVec, what: &str) -> Agreement {
    let (lo, hi) = (&l.bounds.lower, &l.bounds.upper);
    let kd = level1_kkt(&l.j, &l.xd, l.weight, &l.qd_ref, lo, hi, x);
    assert!(kd < 1e-12, "{what}: dense KKT residual {kd}");
    let d = (x - l.answer).amax();
    if d < AGREE {
        assert_eq!(
            active_set(x, &l.bounds),
            active_set(&l.answer, &l.bounds),
            "{what}"
        );
        return Agreement::Agree;
    }
    let mut xc = l.answer;
    l.bounds.clamp(&mut xc);
    let kc = level1_kkt(&l.j, &l.xd, l.weight, &l.qd_ref, lo, hi, &xc);
    let task = (l.j * (x - xc)).amax();
    assert!(
        kc > 1e-11 && objective1(l, x) <= objective1(l, &xc) + 1e-12 && (task < AGREE || kc > 1e-6),
        "{what}: |dense − clarabel| = {d}, task difference {task}, KKT residuals {kd:e} / {kc:e}"
    );
    Agreement::ClarabelResidual
}

#[test]
fn dense_level1_matches_clarabel_with_the_same_active_bounds_on_random_problems() {
    let mut rng = SmallRng::seed_from_u64(14);
    let mut clar = reference();
    let mut dense = DenseHqp14::new(DENSE_MAX_ITER);
    let mut worst: f64 = 0.0;
    let mut with_active = 0;
    let mut agree = 0;
    for n in 0..3000 {
        let j = random_jacobian(&mut rng);
        let xd: TaskVec = random_vec(&mut rng, 1.5);
        let (lower, upper) = random_bounds::<NJ>(&mut rng);
        let b = JointBounds { lower, upper };
        let (w, qd_ref) = if n % 3 == 0 {
            (1e-2, random_vec::<NJ>(&mut rng, 0.5))
        } else {
            (1e-4, JointVec::zeros())
        };
        let mut x_c = JointVec::zeros();
        let mut x_d = JointVec::zeros();
        let rc = clar.level1(&j, &xd, w, &qd_ref, &b, &mut x_c);
        assert_eq!(rc.status, QpStatus::Solved, "reference solves instance {n}");
        let rd = dense.level1(&j, &xd, w, &qd_ref, &b, &mut x_d);
        assert_eq!(rd.status, QpStatus::Solved, "instance {n}");
        let inst = fast_support::Level1 {
            j,
            xd,
            weight: w,
            qd_ref,
            bounds: b,
            answer: x_c,
            report: rc,
        };
        match compare_level1(&inst, &x_d, &format!("instance {n}")) {
            Agreement::Agree => {
                agree += 1;
                worst = worst.max((x_c - x_d).amax());
            }
            Agreement::ClarabelResidual => {}
        }
        if !active_set(&x_d, &b).is_empty() {
            with_active += 1;
        }
    }
    println!(
        "level 1: {agree}/3000 agree (max {worst:.2e}), {with_active}/3000 with active bounds"
    );
    assert!(
        with_active > 1000,
        "the test exercises active bounds: {with_active}"
    );
    assert!(agree >= 2700, "agreement on {agree}/3000");
}

#[test]
fn dense_level2_matches_clarabel_and_keeps_the_level1_task_exactly() {
    let mut rng = SmallRng::seed_from_u64(15);
    let mut clar = reference();
    let mut dense = DenseHqp14::new(DENSE_MAX_ITER);
    let mut worst: f64 = 0.0;
    let mut with_active = 0;
    for n in 0..3000 {
        let j = random_jacobian(&mut rng);
        let xd: TaskVec = random_vec(&mut rng, 1.5);
        let (lower, upper) = random_bounds::<NJ>(&mut rng);
        let b = JointBounds { lower, upper };
        let mut qd1 = JointVec::zeros();
        assert!(
            dense
                .level1(&j, &xd, 1e-4, &JointVec::zeros(), &b, &mut qd1)
                .status
                .is_ok()
        );
        let qd_c: JointVec = random_vec(&mut rng, 2.0);
        let mut x_c = qd1;
        let mut x_d = qd1;
        let rc = clar.level2(&j, &qd1, &qd_c, &b, &mut x_c);
        assert!(rc.status.is_ok(), "reference solves instance {n}: {rc:?}");
        let rd = dense.level2(&j, &qd1, &qd_c, &b, &mut x_d);
        assert_eq!(rd.status, QpStatus::Solved, "instance {n}");
        let task = (j * (x_d - qd1)).amax();
        assert!(
            task < 1e-12,
            "instance {n}: level 2 moves the level-1 task by {task}"
        );
        let d = (x_c - x_d).amax();
        worst = worst.max(d);
        assert!(d < AGREE, "instance {n}: |dense − clarabel| = {d}");
        let (a_d, a_c) = (active_set(&x_d, &b), active_set(&x_c, &b));
        assert_eq!(a_d, a_c, "instance {n}");
        // Level 2 is never worse than simply keeping q̇₁*.
        assert!((x_d - qd_c).norm() <= (qd1 - qd_c).norm() + 1e-12);
        // Does a bound shape the level-2 answer? (The unconstrained projection leaves the box.)
        let jjt = (j * j.transpose()).cholesky().unwrap();
        let free = qd_c - j.transpose() * jjt.solve(&(j * (qd_c - qd1)));
        if (0..NJ).any(|i| free[i] < lower[i] - 1e-9 || free[i] > upper[i] + 1e-9) {
            with_active += 1;
        }
    }
    println!("level 2: max |dense − clarabel| = {worst:.2e}, bounds shape {with_active}/3000");
    assert!(
        with_active > 1000,
        "the test exercises level-2 bounds: {with_active}"
    );
}

#[test]
fn recorded_clamping_run_instances_agree_with_clarabel_and_warm_start_solves_most_in_one_step() {
    // The reference run: Clarabel in the loop; every instance is re-solved by the dense path in the
    // same order (so its warm start sees the sequence it would see in the loop).
    let cfg = fast_support::scenario_config();
    let rec = fast_support::record(
        reference(),
        ClarabelInternalForce::new(&cfg.contact, 100, 1e-10).unwrap(),
        6000,
    );
    assert!(rec.level1.len() >= 6000 && rec.level2.len() >= 6000);
    let mut dense = DenseHqp14::new(DENSE_MAX_ITER);
    let mut worst = [0.0_f64; 2];
    let mut one_step = [0usize; 2];
    let mut active_l1 = 0;
    let mut agree1 = 0;
    for (k, (l1, l2)) in rec.level1.iter().zip(&rec.level2).enumerate() {
        let mut x = JointVec::zeros();
        let r = dense.level1(&l1.j, &l1.xd, l1.weight, &l1.qd_ref, &l1.bounds, &mut x);
        assert_eq!(r.status, QpStatus::Solved, "cycle {k}");
        if compare_level1(l1, &x, &format!("cycle {k}")) == Agreement::Agree {
            agree1 += 1;
            worst[0] = worst[0].max((x - l1.answer).amax());
        }
        if !active_set(&x, &l1.bounds).is_empty() {
            active_l1 += 1;
        }
        one_step[0] += usize::from(r.iterations == 1);
        // Level 2 on Clarabel's own q̇₁* (as recorded, after the controller's clamp).
        let mut y = l2.qd1;
        let r = dense.level2(&l2.j, &l2.qd1, &l2.qd_c, &l2.bounds, &mut y);
        assert_eq!(r.status, QpStatus::Solved, "cycle {k}");
        let d = (y - l2.answer).amax();
        worst[1] = worst[1].max(d);
        assert!(d < AGREE, "cycle {k}: level 2 differs by {d}");
        assert_eq!(
            active_set(&y, &l2.bounds),
            active_set(&l2.answer, &l2.bounds),
            "cycle {k}"
        );
        one_step[1] += usize::from(r.iterations == 1);
    }
    let n = rec.level1.len();
    println!(
        "recorded: {n} cycles, level 1 agrees on {agree1} (max diff {:.2e}), level 2 max diff {:.2e}, \
         {active_l1} with active level-1 bounds, one-iteration solves {} / {}",
        worst[0], worst[1], one_step[0], one_step[1]
    );
    assert!(
        agree1 * 2 >= n,
        "level 1 agrees within 1e-6 on {agree1}/{n}"
    );
    assert!(
        active_l1 > 100,
        "the run pushes joints onto their bounds: {active_l1}"
    );
    assert!(
        one_step[0] * 10 >= n * 9,
        "warm start: level 1 in one step {}/{n}",
        one_step[0]
    );
    assert!(
        one_step[1] * 10 >= n * 9,
        "warm start: level 2 in one step {}/{n}",
        one_step[1]
    );
}

#[test]
fn rank_deficient_jacobian_falls_back_gracefully_and_keeps_the_task() {
    let mut rng = SmallRng::seed_from_u64(16);
    let mut dense = DenseHqp14::new(DENSE_MAX_ITER);
    for n in 0..200 {
        let mut j = random_jacobian(&mut rng);
        // A singular arm: two identical rows and a joint that does not move its pad.
        let r0 = j.row(1).into_owned();
        j.set_row(2, &r0);
        j.column_mut(3).fill(0.0);
        if n % 2 == 0 {
            // The other arm fully stretched: its angular rows vanish.
            for r in 6..9 {
                j.row_mut(r).fill(0.0);
            }
        }
        let xd: TaskVec = random_vec(&mut rng, 1.0);
        let (lower, upper) = random_bounds::<NJ>(&mut rng);
        let b = JointBounds { lower, upper };
        // w = 0: H = JᵀJ is singular; the dense path regularizes instead of failing.
        let mut qd1 = JointVec::zeros();
        let r = dense.level1(&j, &xd, 0.0, &JointVec::zeros(), &b, &mut qd1);
        assert_eq!(r.status, QpStatus::Solved, "instance {n}");
        let kkt = level1_kkt(&j, &xd, 0.0, &JointVec::zeros(), &lower, &upper, &qd1);
        assert!(kkt < 1e-8, "instance {n}: KKT residual {kkt}");
        let qd_c: JointVec = random_vec(&mut rng, 1.0);
        let mut qd2 = qd1;
        let r = dense.level2(&j, &qd1, &qd_c, &b, &mut qd2);
        assert_eq!(r.status, QpStatus::Solved, "instance {n}");
        assert!(
            dense.null_space_dim() > 2,
            "rank loss widens the null space"
        );
        let task = (j * (qd2 - qd1)).amax();
        assert!(task < 1e-9, "instance {n}: task moved by {task}");
        assert!((0..NJ).all(|i| qd2[i] >= lower[i] && qd2[i] <= upper[i]));
        assert!((qd2 - qd_c).norm() <= (qd1 - qd_c).norm() + 1e-12);
    }
}

#[test]
fn level2_rejects_a_level1_point_outside_the_bounds_and_non_finite_data() {
    let mut rng = SmallRng::seed_from_u64(17);
    let mut dense = DenseHqp14::new(DENSE_MAX_ITER);
    let j = random_jacobian(&mut rng);
    let b = JointBounds {
        lower: JointVec::from_element(-0.5),
        upper: JointVec::from_element(0.5),
    };
    let mut qd1 = JointVec::zeros();
    qd1[4] = 0.6;
    let mut out = JointVec::from_element(7.0);
    let r = dense.level2(&j, &qd1, &JointVec::zeros(), &b, &mut out);
    assert_eq!(r.status, QpStatus::Infeasible);
    assert_eq!(
        out,
        JointVec::from_element(7.0),
        "output untouched on failure"
    );
    let mut bad = j;
    bad[(3, 3)] = f64::NAN;
    let r = dense.level1(
        &bad,
        &TaskVec::zeros(),
        1e-4,
        &JointVec::zeros(),
        &b,
        &mut out,
    );
    assert_eq!(r.status, QpStatus::BadData);
    let mut bad_b = b;
    bad_b.upper[0] = f64::INFINITY;
    let r = dense.level1(
        &j,
        &TaskVec::zeros(),
        1e-4,
        &JointVec::zeros(),
        &bad_b,
        &mut out,
    );
    assert_eq!(r.status, QpStatus::BadData);
    let mut crossed = b;
    crossed.lower[5] = 0.7;
    let r = dense.level1(
        &j,
        &TaskVec::zeros(),
        1e-4,
        &JointVec::zeros(),
        &crossed,
        &mut out,
    );
    assert_eq!(r.status, QpStatus::Infeasible);
}

/// Generic instance with N joints and 12 task rows: level 1 satisfies its KKT conditions, level 2
/// keeps the task and is optimal against a brute-force check on its N − 12 free directions.
fn generic_instance_is_optimal<const N: usize>(seed: u64) {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut dense = DenseHqp::<N, 12>::new(4 * N as u32 + 8);
    for n in 0..300 {
        let j = SMatrix::<f64, 12, N>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
        let xd = random_vec::<12>(&mut rng, 1.5);
        let (lo, hi) = random_bounds::<N>(&mut rng);
        let mut qd1 = SVector::<f64, N>::zeros();
        let r = dense.solve_level1(&j, &xd, 1e-4, &SVector::zeros(), &lo, &hi, &mut qd1);
        assert_eq!(r.status, QpStatus::Solved, "N = {N}, instance {n}");
        let kkt = level1_kkt(&j, &xd, 1e-4, &SVector::zeros(), &lo, &hi, &qd1);
        assert!(kkt < 1e-9, "N = {N}, instance {n}: KKT {kkt}");
        let qd_c = random_vec::<N>(&mut rng, 1.0);
        let mut qd2 = qd1;
        let r = dense.solve_level2(&j, &qd1, &qd_c, &lo, &hi, &mut qd2);
        assert_eq!(r.status, QpStatus::Solved, "N = {N}, instance {n}");
        assert_eq!(dense.null_space_dim(), N - 12);
        let task = (j * (qd2 - qd1)).amax();
        assert!(task < 1e-9, "N = {N}, instance {n}: task moved by {task}");
        // No feasible null-space step improves the objective: random small perturbations in the
        // null space either leave the box or do not decrease ‖q̇ − q̇_c‖.
        let f = |v: &SVector<f64, N>| (v - qd_c).norm_squared();
        let jjt = (j * j.transpose()).cholesky().unwrap();
        let f0 = f(&qd2);
        for _ in 0..50 {
            // A random step projected onto the null space of J: r − Jᵀ(JJᵀ)⁻¹J r.
            let r = random_vec::<N>(&mut rng, 1e-3);
            let step = r - j.transpose() * jjt.solve(&(j * r));
            let cand = qd2 + step;
            if (0..N).all(|i| cand[i] >= lo[i] && cand[i] <= hi[i]) {
                assert!(f(&cand) >= f0 - 1e-12, "N = {N}, instance {n}: improvable");
            }
        }
    }
}

#[test]
fn dense_hqp_is_optimal_for_arms_with_more_joints() {
    generic_instance_is_optimal::<16>(20);
    generic_instance_is_optimal::<18>(21);
    generic_instance_is_optimal::<20>(22);
}
