//! The fast eq. (9) path against Clarabel: random grasps and loads for all four contact models, the
//! instances of a recorded clamping run, and the closed-form squeeze-only case.
#![allow(clippy::needless_range_loop)]

mod common;
mod fast_support;

use control::config::{ConeModel, ContactConfig, GraspConfig, InternalComponents};
use control::fast::{DENSE_MAX_ITER, DenseHqp14, FastInternalForce};
use control::grasp::GraspMaps;
use control::internal_force::{
    ClarabelInternalForce, FX, InternalForceProblem, InternalForceSolution, InternalForceSolver,
    constraint_violation,
};
use control::qp::QpStatus;
use nalgebra::{Vector3, Vector6};
use rand::{Rng, SeedableRng, rngs::SmallRng};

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

/// A random clamp: box centre and clamp axis near the reference, width 0.1–0.3 m, pads rolled, and
/// a random held load (weight up to 2 kg with an offset centre of mass, pushes, torques).
fn random_instance(rng: &mut SmallRng) -> InternalForceProblem {
    random_instance_up_to(rng, 2.0)
}

/// [`random_instance`] with weights up to `max_mass` kg.
fn random_instance_up_to(rng: &mut SmallRng, max_mass: f64) -> InternalForceProblem {
    let c = Vector3::new(
        rng.gen_range(0.3..0.5),
        rng.gen_range(-0.1..0.1),
        rng.gen_range(0.1..0.3),
    );
    let axis = Vector3::new(rng.gen_range(-0.3..0.3), 1.0, rng.gen_range(-0.3..0.3)).normalize();
    let w = rng.gen_range(0.1..0.3);
    let pads = common::facing_pads(
        c,
        axis,
        w,
        [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)],
    );
    let mut g = GraspMaps::new();
    g.update(&pads[0], &pads[1], &GraspConfig::default());
    let m = rng.gen_range(0.0..max_mass);
    let f = Vector3::new(rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0), m * 9.81);
    let com = Vector3::new(
        rng.gen_range(-0.03..0.03),
        rng.gen_range(-0.03..0.03),
        rng.gen_range(-0.03..0.03),
    );
    let mom = com.cross(&f)
        + Vector3::new(
            rng.gen_range(-0.1..0.1),
            rng.gen_range(-0.1..0.1),
            rng.gen_range(-0.1..0.1),
        );
    InternalForceProblem::from_grasp(&g, &Vector6::new(mom.x, mom.y, mom.z, f.x, f.y, f.z))
}

/// Agreement of one instance: same status class, squeeze within 1e-6 (relative to 1 + |s|), objective
/// not above Clarabel's by more than `tol_all` (relative), and the fast answer feasible to 1e-8 (Clarabel's own accuracy: the
/// fallback answers come from it).
#[allow(clippy::too_many_arguments)]
fn check(
    cfg: &ContactConfig,
    p: &InternalForceProblem,
    fast: &InternalForceSolution,
    rf: QpStatus,
    reference: &InternalForceSolution,
    rc: QpStatus,
    tol_all: f64,
    what: &str,
) -> f64 {
    assert_eq!(
        rf.is_ok(),
        rc.is_ok(),
        "{what}: status {rf:?} vs Clarabel {rc:?}"
    );
    if !rf.is_ok() {
        assert_eq!(rf, QpStatus::Infeasible, "{what}");
        return 0.0;
    }
    let s = reference.w_r[FX];
    let ds = (fast.w_r[FX] - s).abs();
    assert!(
        ds <= 1e-6 * (1.0 + s.abs()),
        "{what}: squeeze {} vs {s}",
        fast.w_r[FX]
    );
    // The other components carry only the ε = 1e-3 regularization: they are determined by the
    // objective to the solvers' gap tolerance, so compare objective values there: the fast answer
    // (strictly feasible, checked below) is never worse than Clarabel's.
    let eps = cfg.regularization;
    let f = |w: &Vector6<f64>| {
        0.5 * w[FX] * w[FX]
            + 0.5
                * eps
                * (0..6)
                    .filter(|&i| i != FX)
                    .map(|i| w[i] * w[i])
                    .sum::<f64>()
    };
    let (ff, fc) = (f(&fast.w_r), f(&reference.w_r));
    assert!(
        ff <= fc + tol_all * (1.0 + fc),
        "{what}: objective {ff} vs {fc}: {} vs {}",
        fast.w_r,
        reference.w_r
    );
    for i in 0..2 {
        let v = constraint_violation(cfg, i, &p.local_wrench(i, &fast.w_r));
        assert!(v <= 1e-8, "{what}: contact {i} violated by {v}");
    }
    ds
}

#[test]
fn fast_eq9_matches_clarabel_for_every_contact_model_on_random_grasps_and_loads() {
    for cfg in configs() {
        let mut rng = SmallRng::seed_from_u64(9);
        let mut fast = FastInternalForce::new(&cfg, 100, 1e-10).unwrap();
        let mut clar = ClarabelInternalForce::new(&cfg, 200, 1e-10).unwrap();
        let (mut worst, mut infeasible) = (0.0_f64, 0);
        for n in 0..2000 {
            let p = random_instance(&mut rng);
            let mut a = InternalForceSolution::default();
            let mut b = InternalForceSolution::default();
            let rf = fast.solve(&p, &mut a).status;
            let rc = clar.solve(&p, &mut b).status;
            infeasible += usize::from(!rc.is_ok());
            let what = format!("{:?}/{:?} instance {n}", cfg.cone, cfg.components);
            worst = worst.max(check(&cfg, &p, &a, rf, &b, rc, 1e-8, &what));
        }
        println!(
            "{:?}/{:?}: max |Δs| = {worst:.2e}, {infeasible} infeasible, {} Clarabel fallbacks, \
             barrier in {} of 2000 independent instances",
            cfg.cone,
            cfg.components,
            fast.fallbacks(),
            fast.barrier_solves()
        );
        assert!(infeasible < 1000, "mostly feasible instances");
    }
}

#[test]
fn squeeze_only_mode_is_closed_form_and_needs_no_fallback() {
    let mut rng = SmallRng::seed_from_u64(10);
    for cone in [ConeModel::Exact, ConeModel::Octagon] {
        let cfg = ContactConfig {
            cone,
            components: InternalComponents::NormalOnly,
            ..ContactConfig::default()
        };
        let mut fast = FastInternalForce::new(&cfg, 100, 1e-10).unwrap();
        for _ in 0..500 {
            let p = random_instance(&mut rng);
            let mut a = InternalForceSolution::default();
            let r = fast.solve(&p, &mut a);
            assert_eq!(r.iterations, 0, "closed form");
            if r.status.is_ok() && cone == ConeModel::Exact {
                // (The octagon is stricter than the exact cone `constraint_violation` checks.) Optimal: the squeeze is the smallest feasible one — any smaller violates a constraint.
                let s = a.w_r[FX];
                let mut less = a.w_r;
                less[FX] = s - 1e-6;
                let v = (0..2)
                    .map(|i| constraint_violation(&cfg, i, &p.local_wrench(i, &less)))
                    .fold(f64::NEG_INFINITY, f64::max);
                assert!(v > 0.0, "a squeeze below {s} is infeasible");
                assert_eq!(a.w_r.iter().filter(|v| **v != 0.0).count(), 1, "only W_r,x");
            }
        }
        assert_eq!(fast.fallbacks(), 0);
    }
}

#[test]
fn recorded_clamping_run_eq9_instances_agree_with_clarabel_without_fallback() {
    let cfg = fast_support::scenario_config();
    let rec = fast_support::record(
        DenseHqp14::new(DENSE_MAX_ITER),
        ClarabelInternalForce::new(&cfg.contact, 200, 1e-10).unwrap(),
        6000,
    );
    assert!(rec.force.len() >= 6000);
    let mut fast = FastInternalForce::new(&cfg.contact, 100, 1e-10).unwrap();
    let mut worst = 0.0_f64;
    let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
    let mut newton = Vec::new();
    let mut worst_fresh = 0.0_f64;
    for (k, f) in rec.force.iter().enumerate() {
        let mut a = InternalForceSolution::default();
        let r = fast.solve(&f.problem, &mut a);
        let what = format!("cycle {k}");
        worst = worst.max(check(
            &cfg.contact,
            &f.problem,
            &a,
            r.status,
            &f.answer,
            f.report.status,
            1e-8,
            &what,
        ));
        lo = lo.min(f.answer.w_r[FX]);
        hi = hi.max(f.answer.w_r[FX]);
        newton.push(r.iterations);
        if k % 50 == 0 {
            // The warm-started answer equals a fresh solver's (barrier, then the polish to a KKT
            // point) in all six components, not only the squeeze.
            let mut fresh = FastInternalForce::new(&cfg.contact, 100, 1e-10).unwrap();
            let mut b = InternalForceSolution::default();
            assert!(fresh.solve(&f.problem, &mut b).status.is_ok());
            let d = (a.w_r - b.w_r).amax();
            worst_fresh = worst_fresh.max(d);
            assert!(
                d <= 1e-8 * (1.0 + a.w_r[FX]),
                "{what}: warm {} vs fresh {}",
                a.w_r,
                b.w_r
            );
        }
    }
    newton.sort_unstable();
    println!(
        "recorded eq. (9): {} instances, squeeze {lo:.2}..{hi:.2} N, max |Δs| = {worst:.2e}, \
         Newton steps median {} p99 {} max {}, barrier in {} cycles, warm vs fresh solver \
         max |ΔW_r| = {worst_fresh:.1e}",
        rec.force.len(),
        newton[newton.len() / 2],
        newton[newton.len() * 99 / 100],
        newton[newton.len() - 1],
        fast.barrier_solves()
    );
    // The working set of the recorded run (both friction cones) does not change: after the first
    // cycle the warm active set settles every instance, in two or three Newton steps.
    assert!(
        fast.barrier_solves() <= 5,
        "barrier in {} cycles",
        fast.barrier_solves()
    );
    assert!(newton[newton.len() * 99 / 100] <= 3, "Newton steps p99");
    assert!(
        hi - lo > 1.0,
        "the load changes move the optimum: {lo}..{hi}"
    );
    assert_eq!(
        fast.fallbacks(),
        0,
        "no Clarabel on the cyclic path in the recorded run"
    );
}

/// Names of the constraints of contact `i` that hold with equality (slack below 1e-6 N) at the
/// local wrench `w`: normal-force bounds, torsion, centre of pressure, exact friction cone.
fn tight_constraints(cfg: &ContactConfig, i: usize, w: &Vector6<f64>) -> u32 {
    let fx = w[FX];
    let (lam, hz, hy) = (cfg.lambda[i], 0.5 * cfg.pad_dz[i], 0.5 * cfg.pad_dy[i]);
    let slack = [
        fx - cfg.f_min,
        cfg.f_max - fx,
        lam * fx - w[0],
        lam * fx + w[0],
        hz * fx - w[1],
        hz * fx + w[1],
        hy * fx - w[2],
        hy * fx + w[2],
        cfg.mu[i] * fx - w[4].hypot(w[5]),
    ];
    slack
        .iter()
        .enumerate()
        .filter(|(_, s)| **s < 1e-6)
        .fold(0, |m, (k, _)| m | (1 << k))
}

#[test]
fn slowly_varying_loads_that_change_the_active_constraints_are_followed_by_the_warm_active_set() {
    // One grasp, a held load that wanders slowly (1 kHz steps) through weights, pushes, torsion and
    // tilting moments, so that friction cones, torsion and centre-of-pressure limits become active
    // and inactive again. Every instance agrees with Clarabel; the barrier runs only where the
    // working set changed more than the active-set method settles on its own.
    let pads = common::facing_pads(
        Vector3::new(0.4, 0.0, 0.2),
        Vector3::new(0.1, 1.0, -0.05).normalize(),
        0.2,
        [0.3, -0.2],
    );
    let mut g = GraspMaps::new();
    g.update(&pads[0], &pads[1], &GraspConfig::default());
    for cfg in configs()
        .into_iter()
        .filter(|c| c.components == InternalComponents::All)
    {
        let mut fast = FastInternalForce::new(&cfg, 100, 1e-10).unwrap();
        let mut clar = ClarabelInternalForce::new(&cfg, 200, 1e-10).unwrap();
        let (mut changes, mut prev, mut worst) = (0, u64::MAX, 0.0_f64);
        let mut seen = std::collections::BTreeSet::new();
        let n = 12_000;
        for k in 0..n {
            let t = k as f64 * 1e-3;
            let s = |f: f64, ph: f64| (2.0 * std::f64::consts::PI * f * t + ph).sin();
            let w_a = Vector6::new(
                0.1 * s(0.11, 0.0),
                0.6 * s(0.23, 1.0),
                0.1 * s(0.13, 2.0),
                1.0 * s(0.09, 0.5),
                0.5 * s(0.05, 1.5),
                9.81 * 0.3 * (1.0 + s(0.2, -1.5)),
            );
            let p = InternalForceProblem::from_grasp(&g, &w_a);
            let mut a = InternalForceSolution::default();
            let mut b = InternalForceSolution::default();
            let rf = fast.solve(&p, &mut a).status;
            let rc = clar.solve(&p, &mut b).status;
            let what = format!("{:?} cycle {k}", cfg.cone);
            worst = worst.max(check(&cfg, &p, &a, rf, &b, rc, 1e-8, &what));
            if rf.is_ok() {
                let key = u64::from(tight_constraints(&cfg, 0, &a.contacts_local[0]))
                    | (u64::from(tight_constraints(&cfg, 1, &a.contacts_local[1])) << 16);
                if key != prev {
                    changes += 1;
                    prev = key;
                }
                seen.insert(key);
            }
        }
        println!(
            "{:?}: {n} cycles, {changes} changes of the tight constraints ({} sets), barrier in {} \
             cycles, max |Δs| = {worst:.2e}, {} fallbacks",
            cfg.cone,
            seen.len(),
            fast.barrier_solves(),
            fast.fallbacks()
        );
        assert!(seen.len() >= 3, "the sweep visits several working sets");
        assert!(changes >= 4, "the working set changes during the sweep");
        assert!(
            fast.barrier_solves() <= changes as u64,
            "at most one barrier solve per working-set change: {} for {changes}",
            fast.barrier_solves()
        );
        assert_eq!(fast.fallbacks(), 0);
    }
}

/// Largest normal force of the two contacts of a solution.
fn max_normal(p: &InternalForceProblem, w: &Vector6<f64>) -> f64 {
    p.local_wrench(0, w)[FX].max(p.local_wrench(1, w)[FX])
}

#[test]
fn loads_at_and_beyond_f_max_get_the_verdict_of_clarabel_without_calling_it() {
    // Weights up to 5 kg against the modelled capacity 2 μ f_max / g = 2.4 kg: about half of the
    // instances need more than f_max, many sit near it.
    for cfg in configs() {
        let mut rng = SmallRng::seed_from_u64(14);
        let mut fast = FastInternalForce::new(&cfg, 100, 1e-10).unwrap();
        let mut clar = ClarabelInternalForce::new(&cfg, 200, 1e-10).unwrap();
        let (mut infeasible, mut near, mut worst) = (0, 0, 0.0_f64);
        for n in 0..1500 {
            let p = random_instance_up_to(&mut rng, 5.0);
            let mut a = InternalForceSolution::default();
            let mut b = InternalForceSolution::default();
            let rf = fast.solve(&p, &mut a).status;
            let rc = clar.solve(&p, &mut b).status;
            let what = format!("{:?}/{:?} overload instance {n}", cfg.cone, cfg.components);
            worst = worst.max(check(&cfg, &p, &a, rf, &b, rc, 1e-8, &what));
            if rf == QpStatus::Infeasible {
                infeasible += 1;
                // The best distribution within f_max: the more loaded pad exactly at f_max.
                let top = max_normal(&p, &a.w_r);
                assert!(
                    (top - cfg.f_max).abs() <= 1e-6 * cfg.f_max,
                    "{what}: infeasible answer has its top pad at {top} N"
                );
            } else if max_normal(&p, &b.w_r) > 0.9 * cfg.f_max {
                near += 1;
            }
        }
        println!(
            "{:?}/{:?}: {infeasible} infeasible, {near} solved above 0.9 f_max, max |Δs| = \
             {worst:.2e}, {} verdicts Infeasible, {} Clarabel fallbacks",
            cfg.cone,
            cfg.components,
            fast.infeasible_verdicts(),
            fast.fallbacks()
        );
        assert!(infeasible > 300, "overload instances: {infeasible}");
        assert!(near > 20, "instances near f_max: {near}");
        assert_eq!(fast.fallbacks(), 0, "no Clarabel in overload");
    }
}

#[test]
fn a_load_growing_through_the_capacity_and_back_is_followed_without_clarabel() {
    // 1 kHz: the weight of a symmetric clamp grows 0.2 → 4 kg over 4 s, stays, and returns, with a
    // slow sideways push; the instances cross f_max twice. Every cycle agrees with Clarabel.
    for cfg in configs() {
        let pads = common::facing_pads(
            Vector3::new(0.4, 0.0, 0.2),
            Vector3::new(0.05, 1.0, 0.02).normalize(),
            0.16,
            [0.1, -0.2],
        );
        let mut g = GraspMaps::new();
        g.update(&pads[0], &pads[1], &GraspConfig::default());
        let mut fast = FastInternalForce::new(&cfg, 100, 1e-10).unwrap();
        let mut clar = ClarabelInternalForce::new(&cfg, 200, 1e-10).unwrap();
        let (mut infeasible, mut worst) = (0, 0.0_f64);
        let mut newton = Vec::new();
        for k in 0..10_000 {
            let t = k as f64 * 1e-3;
            let m = 0.2 + 3.8 * (t / 4.0).min(1.0) - 3.8 * ((t - 6.0) / 4.0).clamp(0.0, 1.0);
            let push = 2.0 * (0.5 * t).sin();
            let w_a = Vector6::new(0.01 * push, 0.0, 0.0, push, 0.0, m * 9.81);
            let p = InternalForceProblem::from_grasp(&g, &w_a);
            let mut a = InternalForceSolution::default();
            let mut b = InternalForceSolution::default();
            let r = fast.solve(&p, &mut a);
            let rc = clar.solve(&p, &mut b).status;
            let what = format!("{:?}/{:?} cycle {k} ({m:.2} kg)", cfg.cone, cfg.components);
            worst = worst.max(check(&cfg, &p, &a, r.status, &b, rc, 1e-8, &what));
            infeasible += usize::from(r.status == QpStatus::Infeasible);
            newton.push(r.iterations);
        }
        newton.sort_unstable();
        println!(
            "{:?}/{:?}: {infeasible} of 10000 cycles beyond f_max, max |Δs| = {worst:.2e}, \
             Newton steps median {} p99 {} max {}, {} Clarabel fallbacks",
            cfg.cone,
            cfg.components,
            newton[5000],
            newton[9900],
            newton[9999],
            fast.fallbacks()
        );
        assert!(
            infeasible > 2000,
            "the load crosses the capacity: {infeasible}"
        );
        assert_eq!(fast.fallbacks(), 0, "no Clarabel on the cyclic path");
    }
}
