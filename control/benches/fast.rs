//! Clarabel path vs fast path, side by side in one run: each QP on the instances of a recorded
//! disturbed clamping run, the full controller step in the closed loop, and the scaling of the dense
//! HQP with the number of joints. Prints Markdown tables (p50/p99 and ratios).
//!
//! `cargo bench -p control --bench fast` (no criterion: percentiles over every instance are the
//! point; `FAST_BENCH_STEPS` overrides the 100 000 fast-path steps).
#![allow(clippy::needless_range_loop)]

#[path = "../tests/common/mod.rs"]
mod common;
#[path = "../tests/fast_support/mod.rs"]
mod fast_support;

use std::hint::black_box;
use std::time::Instant;

use control::fast::{DENSE_MAX_ITER, DenseHqp, DenseHqp14, FastInternalForce, fast_solvers};
use control::hqp::{ClarabelHqp, HqpSolver, JointVec};
use control::internal_force::{ClarabelInternalForce, InternalForceSolution, InternalForceSolver};
use control::{Controller, Phase};
use nalgebra::{SMatrix, SVector};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// p50 and p99 of samples in ns, as µs.
fn pct(v: &mut [u64]) -> (f64, f64) {
    v.sort_unstable();
    let at = |q: f64| v[((v.len() as f64 - 1.0) * q).round() as usize] as f64 / 1000.0;
    (at(0.5), at(0.99))
}

fn row(name: &str, clar: (f64, f64), fast: (f64, f64), n: (usize, usize)) {
    println!(
        "| {name} | {:.1} | {:.1} | {:.2} | {:.2} | {:.0}× | {:.0}× | {} / {} |",
        clar.0,
        clar.1,
        fast.0,
        fast.1,
        clar.0 / fast.0,
        clar.1 / fast.1,
        n.0,
        n.1
    );
}

fn time<F: FnMut()>(mut f: F) -> u64 {
    let t = Instant::now();
    f();
    t.elapsed().as_nanos() as u64
}

/// Times `Controller::step` only, over `steps` cycles of the disturbed scenario (with the box
/// weight fixed at `weight` kg when given: 4 kg is beyond the modelled capacity, eq. (9) is
/// infeasible every cycle and the squeeze sits at f_max).
fn step_times_with(
    ctl_solvers: Option<(
        Box<dyn HqpSolver + Send>,
        Box<dyn InternalForceSolver + Send>,
    )>,
    steps: usize,
    cfg: control::ControllerConfig,
    weight: Option<f64>,
) -> Vec<u64> {
    step_times_inner(ctl_solvers, steps, cfg, weight)
}

/// Times `Controller::step` only, over `steps` cycles of the disturbed scenario.
fn step_times(
    ctl_solvers: Option<(
        Box<dyn HqpSolver + Send>,
        Box<dyn InternalForceSolver + Send>,
    )>,
    steps: usize,
    cfg: control::ControllerConfig,
) -> Vec<u64> {
    step_times_inner(ctl_solvers, steps, cfg, None)
}

fn step_times_inner(
    ctl_solvers: Option<(
        Box<dyn HqpSolver + Send>,
        Box<dyn InternalForceSolver + Send>,
    )>,
    steps: usize,
    cfg: control::ControllerConfig,
    weight: Option<f64>,
) -> Vec<u64> {
    let (hqp, force): (
        Box<dyn HqpSolver + Send>,
        Box<dyn InternalForceSolver + Send>,
    ) = match ctl_solvers {
        Some(s) => s,
        None => (
            Box::new(ClarabelHqp::new(cfg.hqp.max_iter, cfg.hqp.tolerance).unwrap()),
            Box::new(
                ClarabelInternalForce::new(&cfg.contact, cfg.hqp.max_iter, cfg.hqp.tolerance)
                    .unwrap(),
            ),
        ),
    };
    let mut rig = fast_support::clamped_rig(cfg, hqp, force);
    let mut v = Vec::with_capacity(steps);
    for k in 0..steps {
        fast_support::apply_disturbance(&mut rig, k);
        if let Some(w) = weight {
            rig.weight_kg = w;
        }
        let qd = rig.ctl.output().qd_cmd;
        let m = rig.measure(qd);
        let ctl: &mut Controller = &mut rig.ctl;
        let t = Instant::now();
        let out = *black_box(ctl.step(&m));
        v.push(t.elapsed().as_nanos() as u64);
        rig.q = out.q_target;
    }
    assert_eq!(rig.ctl.phase(), Phase::Clamped, "stayed clamped");
    v
}

fn main() {
    // Skip when cargo runs benches in test mode (`cargo test --benches`).
    if std::env::args().any(|a| a == "--test" || a == "--list") {
        return;
    }
    // Other processes on the machine inflate the p99 columns: record the load the run saw.
    let load = || {
        std::fs::read_to_string("/proc/loadavg")
            .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
            .unwrap_or_else(|_| "unknown".into())
    };
    println!("load average at start: {}", load());
    let cfg = fast_support::scenario_config();
    let cycles = 20_000;
    let rec = fast_support::record(
        DenseHqp14::new(DENSE_MAX_ITER),
        FastInternalForce::new(&cfg.contact, cfg.hqp.max_iter, cfg.hqp.tolerance).unwrap(),
        cycles,
    );
    let n = rec.level1.len();
    println!("recorded {n} cycles of the disturbed clamping run\n");
    println!(
        "| problem | Clarabel p50 µs | Clarabel p99 µs | fast p50 µs | fast p99 µs | ratio p50 | ratio p99 | instances (Clarabel / fast) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut clar = ClarabelHqp::new(cfg.hqp.max_iter, cfg.hqp.tolerance).unwrap();
    let mut dense = DenseHqp14::new(DENSE_MAX_ITER);
    let mut out = JointVec::zeros();
    let (mut c1, mut c2, mut d1, mut d2, mut d12) = (vec![], vec![], vec![], vec![], vec![]);
    for (l1, l2) in rec.level1.iter().zip(&rec.level2) {
        c1.push(time(|| {
            black_box(clar.level1(&l1.j, &l1.xd, l1.weight, &l1.qd_ref, &l1.bounds, &mut out));
        }));
        c2.push(time(|| {
            black_box(clar.level2(&l2.j, &l2.qd1, &l2.qd_c, &l2.bounds, &mut out));
        }));
    }
    for (l1, l2) in rec.level1.iter().zip(&rec.level2) {
        let a = time(|| {
            black_box(dense.level1(&l1.j, &l1.xd, l1.weight, &l1.qd_ref, &l1.bounds, &mut out));
        });
        let b = time(|| {
            black_box(dense.level2(&l2.j, &l2.qd1, &l2.qd_c, &l2.bounds, &mut out));
        });
        d1.push(a);
        d2.push(b);
        d12.push(a + b);
    }
    let c12: Vec<u64> = c1.iter().zip(&c2).map(|(a, b)| a + b).collect();
    let (mut c12, nn) = (c12, (n, n));
    row("HQP level 1, eq. (14)", pct(&mut c1), pct(&mut d1), nn);
    row("HQP level 2, eq. (15)", pct(&mut c2), pct(&mut d2), nn);
    let (c12p, d12p) = (pct(&mut c12), pct(&mut d12));
    row("both HQP levels", c12p, d12p, nn);
    let mut fc =
        ClarabelInternalForce::new(&cfg.contact, cfg.hqp.max_iter, cfg.hqp.tolerance).unwrap();
    let mut ff = FastInternalForce::new(&cfg.contact, cfg.hqp.max_iter, cfg.hqp.tolerance).unwrap();
    let mut sol = InternalForceSolution::default();
    let (mut tc, mut tf) = (vec![], vec![]);
    for f in &rec.force {
        tc.push(time(|| {
            black_box(fc.solve(&f.problem, &mut sol));
        }));
    }
    for f in &rec.force {
        tf.push(time(|| {
            black_box(ff.solve(&f.problem, &mut sol));
        }));
    }
    let nf = rec.force.len();
    row(
        "eq. (9), exact cone, all components",
        pct(&mut tc),
        pct(&mut tf),
        (nf, nf),
    );
    let fallbacks = ff.fallbacks();
    let normal = control::config::ContactConfig {
        components: control::config::InternalComponents::NormalOnly,
        ..cfg.contact.clone()
    };
    let mut fc = ClarabelInternalForce::new(&normal, cfg.hqp.max_iter, cfg.hqp.tolerance).unwrap();
    let mut ff = FastInternalForce::new(&normal, cfg.hqp.max_iter, cfg.hqp.tolerance).unwrap();
    let (mut tc, mut tf) = (vec![], vec![]);
    for f in &rec.force {
        tc.push(time(|| {
            black_box(fc.solve(&f.problem, &mut sol));
        }));
        tf.push(time(|| {
            black_box(ff.solve(&f.problem, &mut sol));
        }));
    }
    row(
        "eq. (9), exact cone, normal only (closed form)",
        pct(&mut tc),
        pct(&mut tf),
        (nf, nf),
    );
    let steps: usize = std::env::var("FAST_BENCH_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let clar_steps = (steps / 5).max(1000);
    let mut sc = step_times(None, clar_steps, cfg.clone());
    let mut sf = step_times(Some(fast_solvers(&cfg).unwrap()), steps, cfg.clone());
    let (scp, sfp) = (pct(&mut sc), pct(&mut sf));
    row(
        "full controller step (closed loop)",
        scp,
        sfp,
        (clar_steps, steps),
    );
    let mut cfg_n = cfg.clone();
    cfg_n.contact.components = control::config::InternalComponents::NormalOnly;
    let mut sc = step_times(None, clar_steps, cfg_n.clone());
    let mut sn = step_times(Some(fast_solvers(&cfg_n).unwrap()), steps, cfg_n);
    let snp = pct(&mut sn);
    row(
        "full step, eq. (9) normal only (the paper's)",
        pct(&mut sc),
        snp,
        (clar_steps, steps),
    );
    let mut sc = step_times_with(None, clar_steps, cfg.clone(), Some(4.0));
    let mut so = step_times_with(
        Some(fast_solvers(&cfg).unwrap()),
        steps,
        cfg.clone(),
        Some(4.0),
    );
    let sop = pct(&mut so);
    row(
        "full step in overload (4 kg: eq. (9) infeasible, squeeze at f_max)",
        pct(&mut sc),
        sop,
        (clar_steps, steps),
    );
    println!("overload step p99 {:.2} µs (target ≤ 30)", sop.1);
    let worst = sf.last().copied().unwrap_or(0) as f64 / 1000.0;
    println!(
        "\nfast path: both HQP levels p50 {:.2} µs (target ≤ 10), full step p99 {:.2} µs over {steps} steps (target ≤ 30), max {worst:.1} µs; Clarabel fallbacks in eq. (9): {}; with eq. (9) normal only: full step p99 {:.2} µs\n",
        d12p.0, sfp.1, fallbacks, snp.1
    );

    println!("load average after the step timings: {}\n", load());
    println!("| joints N | null-space dim | both HQP levels p50 µs | p99 µs |");
    println!("|---|---|---|---|");
    scaling::<14>();
    scaling::<16>();
    scaling::<18>();
    scaling::<20>();
}

/// Both dense levels on a synthetic, slowly varying sequence with N joints and 12 task rows
/// (warm-started as in the loop; some bounds active).
fn scaling<const N: usize>() {
    let mut rng = SmallRng::seed_from_u64(N as u64);
    let j0 = SMatrix::<f64, 12, N>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
    let dj = SMatrix::<f64, 12, N>::from_fn(|_, _| rng.gen_range(-0.05..0.05));
    let x0 = SVector::<f64, 12>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
    let lo = SVector::<f64, N>::from_fn(|_, _| -rng.gen_range(0.1..0.6));
    let hi = SVector::<f64, N>::from_fn(|_, _| rng.gen_range(0.1..0.6));
    let qc0 = SVector::<f64, N>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
    let mut dense = DenseHqp::<N, 12>::new(4 * N as u32 + 8);
    let (mut q1, mut q2) = (SVector::<f64, N>::zeros(), SVector::<f64, N>::zeros());
    let mut v = Vec::new();
    for k in 0..20_000 {
        let s = (k as f64 * 1e-3).sin();
        let j = j0 + dj * s;
        let xd = x0 * (1.0 + 0.5 * s);
        let qc = qc0 * (0.5 + 0.5 * (k as f64 * 3e-3).cos());
        v.push(time(|| {
            let r1 = dense.solve_level1(&j, &xd, 1e-4, &SVector::zeros(), &lo, &hi, &mut q1);
            let r2 = dense.solve_level2(&j, &q1, &qc, &lo, &hi, &mut q2);
            assert!(r1.status.is_ok() && r2.status.is_ok());
            black_box(&q2);
        }));
    }
    let (p50, p99) = pct(&mut v);
    println!("| {N} | {} | {p50:.2} | {p99:.2} |", N - 12);
}
