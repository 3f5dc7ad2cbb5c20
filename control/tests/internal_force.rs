//! Eq. (9): the optimal internal wrench satisfies every contact constraint and has the physically
//! expected size.
#![allow(clippy::needless_range_loop)]

mod common;

use control::config::{ConeModel, ContactConfig, GraspConfig, InternalComponents};
use control::grasp::GraspMaps;
use control::internal_force::{
    ClarabelInternalForce, InternalForceProblem, InternalForceSolution, InternalForceSolver,
    constraint_violation, solve_fresh,
};
use control::qp::QpStatus;
use nalgebra::{Vector3, Vector6};
use rand::{Rng, SeedableRng, rngs::SmallRng};

const G: f64 = 9.81;

fn symmetric_grasp() -> GraspMaps {
    let pads = common::facing_pads(Vector3::new(0.4, 0.0, 0.2), Vector3::y(), 0.16, [0.0, 0.0]);
    let mut g = GraspMaps::new();
    g.update(&pads[0], &pads[1], &GraspConfig::default());
    g
}

/// The wrench the robot must apply to hold an object of mass `m` whose centre of mass is `com`
/// away from the object origin: W_a = −G_a = [−com × (m g_vec); −m g_vec] with g_vec = (0, 0, −g).
fn holding_wrench(m: f64, com: Vector3<f64>) -> Vector6<f64> {
    let f = Vector3::new(0.0, 0.0, m * G);
    let mom = com.cross(&f);
    Vector6::new(mom.x, mom.y, mom.z, f.x, f.y, f.z)
}

fn solve(cfg: &ContactConfig, g: &GraspMaps, w_a: &Vector6<f64>) -> InternalForceSolution {
    let mut s = ClarabelInternalForce::new(cfg, 100, 1e-9).unwrap();
    let mut out = InternalForceSolution::default();
    let r = s.solve(&InternalForceProblem::from_grasp(g, w_a), &mut out);
    assert!(r.status.is_ok(), "{r:?}");
    out
}

fn configs() -> Vec<ContactConfig> {
    let mut v = Vec::new();
    for cone in [ConeModel::Exact, ConeModel::Octagon] {
        for components in [InternalComponents::All, InternalComponents::NormalOnly] {
            v.push(ContactConfig {
                cone,
                components,
                ..ContactConfig::default()
            });
        }
    }
    v
}

#[test]
fn optimum_satisfies_every_contact_constraint_and_reproduces_the_measured_object_wrench() {
    let mut rng = SmallRng::seed_from_u64(11);
    for cfg in configs() {
        let mut solver = ClarabelInternalForce::new(&cfg, 100, 1e-9).unwrap();
        for _ in 0..100 {
            let g = symmetric_grasp();
            let w_a = holding_wrench(
                rng.gen_range(0.1..1.5),
                Vector3::new(
                    rng.gen_range(-0.03..0.03),
                    rng.gen_range(-0.03..0.03),
                    rng.gen_range(-0.03..0.03),
                ),
            ) + Vector6::new(
                rng.gen_range(-0.2..0.2),
                rng.gen_range(-0.2..0.2),
                rng.gen_range(-0.2..0.2),
                rng.gen_range(-2.0..2.0),
                rng.gen_range(-2.0..2.0),
                rng.gen_range(-2.0..2.0),
            );
            let p = InternalForceProblem::from_grasp(&g, &w_a);
            let mut out = InternalForceSolution::default();
            let r = solver.solve(&p, &mut out);
            assert!(r.status.is_ok(), "{cfg:?}: {r:?}");
            for i in 0..2 {
                let v = constraint_violation(&cfg, i, &out.contacts_local[i]);
                assert!(
                    v < 1e-6,
                    "{cfg:?}: contact {i} violates by {v}: {}",
                    out.contacts_local[i]
                );
                if cfg.cone == ConeModel::Octagon {
                    let w = out.contacts_local[i];
                    let face = cfg.mu[i] * (std::f64::consts::PI / 8.0).cos() * w[3];
                    for k in 0..8 {
                        let th = k as f64 * std::f64::consts::FRAC_PI_4;
                        assert!(w[4] * th.cos() + w[5] * th.sin() <= face + 1e-6);
                    }
                }
            }
            // The contact wrenches carry exactly the measured object wrench.
            let w_c = g.contact_wrenches(&w_a, &out.w_r);
            let (back, _) = g.split_wrench(&w_c);
            assert!((back - w_a).norm() < 1e-9);
            if cfg.components == InternalComponents::NormalOnly {
                let others: f64 = [0, 1, 2, 4, 5].iter().map(|&k| out.w_r[k].abs()).sum();
                assert!(
                    others < 1e-7,
                    "paper mode keeps the other internal components at zero: {}",
                    out.w_r
                );
            }
        }
    }
}

#[test]
fn symmetric_squeeze_matches_the_hand_calculation_m_g_over_2_mu() {
    let g = symmetric_grasp();
    for components in [InternalComponents::All, InternalComponents::NormalOnly] {
        let cfg = ContactConfig {
            components,
            ..ContactConfig::default()
        };
        let m = 0.4;
        let out = solve(&cfg, &g, &holding_wrench(m, Vector3::zeros()));
        let hand = m * G / (2.0 * 0.15);
        assert!(
            (out.w_r[3] - hand).abs() < 1e-5 * hand,
            "{components:?}: {} vs m g / (2 μ) = {hand}",
            out.w_r[3]
        );
        for i in 0..2 {
            assert!(
                (out.contacts_local[i][3] - hand).abs() < 1e-5 * hand,
                "each pad pushes m g / (2 μ)"
            );
        }
        // The octagon (inscribed, a face normal along the load) needs 1/cos(π/8) more.
        let oct = solve(
            &ContactConfig {
                cone: ConeModel::Octagon,
                ..cfg.clone()
            },
            &g,
            &holding_wrench(m, Vector3::zeros()),
        );
        let hand_oct = hand / (std::f64::consts::PI / 8.0).cos();
        assert!(
            (oct.w_r[3] - hand_oct).abs() < 1e-5 * hand_oct,
            "{} vs {hand_oct}",
            oct.w_r[3]
        );
    }
}

#[test]
fn optimal_squeeze_grows_with_the_object_weight_box_plus_800g_plus_200g() {
    let g = symmetric_grasp();
    let cfg = ContactConfig::default();
    let mut last = 0.0;
    for m in [0.4, 1.2, 1.4] {
        let f = solve(&cfg, &g, &holding_wrench(m, Vector3::zeros())).w_r[3];
        assert!(f > last + 1.0, "{m} kg: squeeze {f} N must exceed {last} N");
        assert!((f - m * G / 0.3).abs() < 1e-4 * f);
        last = f;
    }
}

#[test]
fn octagon_optimum_is_never_below_the_exact_cone_optimum() {
    let mut rng = SmallRng::seed_from_u64(12);
    let g = symmetric_grasp();
    for components in [InternalComponents::All, InternalComponents::NormalOnly] {
        let exact = ContactConfig {
            components,
            ..ContactConfig::default()
        };
        let oct = ContactConfig {
            cone: ConeModel::Octagon,
            ..exact.clone()
        };
        for _ in 0..100 {
            let w_a = holding_wrench(
                rng.gen_range(0.1..1.5),
                Vector3::new(rng.gen_range(-0.02..0.02), 0.0, rng.gen_range(-0.02..0.02)),
            ) + Vector6::new(
                0.0,
                0.0,
                0.0,
                rng.gen_range(-3.0..3.0),
                rng.gen_range(-3.0..3.0),
                0.0,
            );
            let fe = solve(&exact, &g, &w_a).w_r[3];
            let fo = solve(&oct, &g, &w_a).w_r[3];
            assert!(fo >= fe - 1e-6, "octagon {fo} < exact {fe}");
        }
    }
}

#[test]
fn optimizing_all_internal_components_never_squeezes_more_than_the_normal_only_paper_variant() {
    let mut rng = SmallRng::seed_from_u64(13);
    let g = symmetric_grasp();
    let all = ContactConfig::default();
    let normal = ContactConfig {
        components: InternalComponents::NormalOnly,
        ..all.clone()
    };
    let mut strictly_lower = 0;
    for _ in 0..100 {
        // Asymmetric loads: off-centre COM and a push along the clamp axis (one pad carries more normal
        // force; only the all-components optimum can shift the weight onto it, saving |push|/2).
        let w_a = holding_wrench(
            rng.gen_range(0.2..1.4),
            Vector3::new(rng.gen_range(-0.04..0.04), rng.gen_range(-0.04..0.04), 0.0),
        ) + Vector6::new(
            0.0,
            0.0,
            0.0,
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-4.0..4.0),
            rng.gen_range(-1.0..1.0),
        );
        let fa = solve(&all, &g, &w_a).w_r[3];
        let fnorm = solve(&normal, &g, &w_a).w_r[3];
        // The All optimum also pays ε‖other‖², so it may exceed the pure-squeeze optimum by O(ε).
        assert!(fa <= fnorm + 1e-2, "all {fa} > normal-only {fnorm}");
        if fa < fnorm - 0.1 {
            strictly_lower += 1;
        }
    }
    assert!(
        strictly_lower > 10,
        "asymmetric loads should often need less squeeze ({strictly_lower}/100)"
    );
}

#[test]
fn a_load_beyond_f_max_is_reported_infeasible() {
    let g = symmetric_grasp();
    let cfg = ContactConfig::default();
    let mut s = ClarabelInternalForce::new(&cfg, 100, 1e-9).unwrap();
    let mut out = InternalForceSolution::default();
    // 10 kg needs 327 N per pad with μ = 0.15, beyond f_max = 80 N.
    let r = s.solve(
        &InternalForceProblem::from_grasp(&g, &holding_wrench(10.0, Vector3::zeros())),
        &mut out,
    );
    assert_eq!(r.status, QpStatus::Infeasible);
    // And the solver recovers on the next, feasible instance.
    let r = s.solve(
        &InternalForceProblem::from_grasp(&g, &holding_wrench(0.4, Vector3::zeros())),
        &mut out,
    );
    assert!(r.status.is_ok());
}

#[test]
fn in_place_updated_force_solver_matches_a_freshly_built_one() {
    let mut rng = SmallRng::seed_from_u64(14);
    for cfg in configs() {
        let mut s = ClarabelInternalForce::new(&cfg, 100, 1e-9).unwrap();
        for _ in 0..30 {
            let c = Vector3::new(
                rng.gen_range(0.3..0.5),
                rng.gen_range(-0.05..0.05),
                rng.gen_range(0.1..0.3),
            );
            let axis =
                Vector3::new(rng.gen_range(-0.2..0.2), 1.0, rng.gen_range(-0.2..0.2)).normalize();
            let pads = common::facing_pads(
                c,
                axis,
                rng.gen_range(0.08..0.25),
                [rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0)],
            );
            let mut g = GraspMaps::new();
            g.update(&pads[0], &pads[1], &GraspConfig::default());
            let w_a = holding_wrench(
                rng.gen_range(0.1..1.4),
                Vector3::new(rng.gen_range(-0.03..0.03), 0.0, 0.0),
            );
            let p = InternalForceProblem::from_grasp(&g, &w_a);
            let mut out = InternalForceSolution::default();
            assert!(s.solve(&p, &mut out).status.is_ok());
            let fresh = solve_fresh(&cfg, &p, 100, 1e-9).unwrap();
            assert!(
                (fresh - out.w_r).norm() < 1e-9,
                "{cfg:?}: updated {} vs fresh {}",
                out.w_r,
                fresh
            );
        }
    }
}
