//! H = JᵀJ for the dual-arm HQP's 12 × 14 task Jacobian (eq. (14)), three ways in one run:
//! nalgebra's general `tr_mul_to` (what level 1 used), `transpose() * J` on the fixed-size types,
//! and [`control::fast::gram_into`] (the upper triangle as column dot products, mirrored).
//! Issue 18 measured `tr_mul_to` at 1.45 µs of level 1's ≈ 2.6 µs. Compare the ratios, not the
//! absolute times (a shared machine).
//!
//! `cargo bench -p control --bench gram`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::SMatrix;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

const M: usize = 12;
const N: usize = 14;

fn jacobian() -> SMatrix<f64, M, N> {
    let mut rng = SmallRng::seed_from_u64(18);
    SMatrix::from_fn(|_, _| rng.gen_range(-1.0..1.0))
}

fn gram(c: &mut Criterion) {
    let j = jacobian();
    let mut h = SMatrix::<f64, N, N>::zeros();
    let mut g = c.benchmark_group("gram_12x14");
    g.bench_function("tr_mul_to", |b| {
        b.iter(|| {
            black_box(&j).tr_mul_to(black_box(&j), &mut h);
            black_box(&h);
        })
    });
    g.bench_function("transpose_mul", |b| {
        b.iter(|| {
            h = black_box(&j).transpose() * black_box(&j);
            black_box(&h);
        })
    });
    g.bench_function("gram_into", |b| {
        b.iter(|| {
            control::fast::gram_into(black_box(&j), &mut h);
            black_box(&h);
        })
    });
    g.finish();
    // The three agree.
    let mut a = SMatrix::<f64, N, N>::zeros();
    j.tr_mul_to(&j, &mut a);
    control::fast::gram_into(&j, &mut h);
    assert!(
        (a - h).amax() < 1e-12,
        "gram_into differs by {}",
        (a - h).amax()
    );
}

criterion_group!(benches, gram);
criterion_main!(benches);
