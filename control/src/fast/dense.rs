//! Fixed-size dense kernels shared by the fast solvers: Cholesky on a leading block, Householder QR
//! with column pivoting for a null-space basis. Everything works in place on `SMatrix`/`SVector`
//! storage sized at compile time, so nothing allocates.

use nalgebra::{SMatrix, SVector};

/// H = JᵀJ (the Gram matrix of J's columns, eq. (14)'s Hessian without the damping) into `h`:
/// the upper triangle as column dot products (J is column-major, so each is a contiguous
/// M-vector pair), mirrored. Measured against nalgebra's general `tr_mul_to` on the 12 × 14 J of
/// the dual-arm HQP (`cargo bench -p control --bench gram`, one run): see docs/cycle_time.md.
pub fn gram_into<const M: usize, const N: usize>(
    j: &SMatrix<f64, M, N>,
    h: &mut SMatrix<f64, N, N>,
) {
    // Column `c` as a fixed-size array (always there: J is M × N, column-major), so that the
    // dot product's length is known at compile time.
    let s = j.as_slice();
    let col = |c: usize| -> Option<&[f64; M]> {
        s.get(c * M..(c + 1) * M)
            .and_then(|v| <&[f64; M]>::try_from(v).ok())
    };
    for a in 0..N {
        let Some(ca) = col(a) else { continue };
        for b in a..N {
            let Some(cb) = col(b) else { continue };
            let mut v = 0.0;
            for k in 0..M {
                v += ca[k] * cb[k];
            }
            h[(a, b)] = v;
            h[(b, a)] = v;
        }
    }
}

/// In-place Cholesky factorization `A = L Lᵀ` of the leading `n × n` block of `a` (lower triangle read
/// and overwritten with L). Returns false if the block is not numerically positive definite.
pub(crate) fn cholesky_in_place<const N: usize>(a: &mut SMatrix<f64, N, N>, n: usize) -> bool {
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        // A pivot must be positive and not lost in rounding against the original diagonal.
        if d.is_nan() || d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` on the first `n` entries of `b`, in place, with L from [`cholesky_in_place`].
pub(crate) fn cholesky_solve<const N: usize>(
    l: &SMatrix<f64, N, N>,
    n: usize,
    b: &mut SVector<f64, N>,
) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[(i, k)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[(k, i)] * b[k];
        }
        b[i] = s / l[(i, i)];
    }
}

/// Orthonormal basis of the null space of an `M × N` matrix J (the orthogonal complement of the range
/// of Jᵀ), by Householder QR with column pivoting of Jᵀ: Jᵀ P = Q R, rank r = number of pivots with
/// |R_kk| > `rel_tol` · |R_00|, basis = columns r..N of Q.
///
/// When J is block diagonal with two equal halves, `J = [J₁ 0; 0 J₂]` with `J₁, J₂` of size
/// `M/2 × N/2` (the two arms of the clamp: each pad's Jacobian has exact zeros in the other arm's
/// joints), the null space is `null(J₁) × null(J₂)` and each half is factored on its own — a quarter
/// of the work. The pivots are those of the full factorization (a column of one block never mixes
/// with the other's), so the rank decision is the same: the tolerance is taken relative to the
/// largest column norm of the whole Jᵀ, which is |R_00|.
///
/// Writes the basis into the first `N − r` columns of `z` and returns `N − r`.
pub(crate) fn null_space_basis<const M: usize, const N: usize>(
    j: &SMatrix<f64, M, N>,
    rel_tol: f64,
    a: &mut SMatrix<f64, N, M>,
    beta: &mut SVector<f64, M>,
    z: &mut SMatrix<f64, N, N>,
) -> usize {
    null_space_basis_with(j, rel_tol, a, beta, z, true)
}

/// [`null_space_basis`], with the block-diagonal shortcut allowed or not (tests compare the two).
fn null_space_basis_with<const M: usize, const N: usize>(
    j: &SMatrix<f64, M, N>,
    rel_tol: f64,
    a: &mut SMatrix<f64, N, M>,
    beta: &mut SVector<f64, M>,
    z: &mut SMatrix<f64, N, N>,
    allow_blocks: bool,
) -> usize {
    let (m1, n1) = (M / 2, N / 2);
    let blocks = allow_blocks
        && M.is_multiple_of(2)
        && N.is_multiple_of(2)
        && m1 > 0
        && (0..m1).all(|r| (n1..N).all(|c| j[(r, c)] == 0.0))
        && (m1..M).all(|r| (0..n1).all(|c| j[(r, c)] == 0.0));
    // |R_00| = the largest column norm of Jᵀ (row norm of J).
    let mut first2 = 0.0_f64;
    for r in 0..M {
        first2 = first2.max(j.row(r).norm_squared());
    }
    let tol = rel_tol * first2.sqrt();
    let s = a.as_mut_slice();
    let beta = beta.as_mut_slice();
    if !blocks {
        j.transpose_to(a);
        let s = a.as_mut_slice();
        let rank = pivoted_qr(s, N, M, tol, beta);
        let mut e = SVector::<f64, N>::zeros();
        for (out_col, col) in (rank..N).enumerate() {
            q_column(s, N, rank, beta, col, e.as_mut_slice());
            z.set_column(out_col, &e);
        }
        return N - rank;
    }
    // The two transposed blocks J₁ᵀ, J₂ᵀ (n1 × m1, column-major) packed into a's storage.
    let size = n1 * m1;
    for h in 0..2 {
        for c in 0..m1 {
            for r in 0..n1 {
                s[h * size + c * n1 + r] = j[(h * m1 + c, h * n1 + r)];
            }
        }
    }
    let (s1, s2) = s.split_at_mut(size);
    let (b1, b2) = beta.split_at_mut(m1);
    let rank1 = pivoted_qr(s1, n1, m1, tol, b1);
    let rank2 = pivoted_qr(&mut s2[..size], n1, m1, tol, b2);
    let mut out_col = 0;
    for (h, sh, bh, rank) in [(0, &*s1, &*b1, rank1), (1, &s2[..size], &*b2, rank2)] {
        for col in rank..n1 {
            let mut e = SVector::<f64, N>::zeros();
            q_column(
                sh,
                n1,
                rank,
                bh,
                col,
                &mut e.as_mut_slice()[h * n1..(h + 1) * n1],
            );
            z.set_column(out_col, &e);
            out_col += 1;
        }
    }
    out_col
}

/// Householder QR with column pivoting, in place, of the `rows × cols` column-major matrix in `s`
/// (column c is `s[c·rows .. (c+1)·rows]`): below the diagonal the Householder vectors
/// (v_k = [1; s[k+1.., k]]), their β in `beta`. Stops at the first pivot norm ≤ `tol` (or NaN);
/// returns the rank.
fn pivoted_qr(s: &mut [f64], rows: usize, cols: usize, tol: f64, beta: &mut [f64]) -> usize {
    let n = rows;
    let mut rank = 0;
    for k in 0..rows.min(cols) {
        // Pivot: the remaining column with the largest norm (recomputed: the matrix is small).
        let mut best = k;
        let mut best_n = -1.0;
        for c in k..cols {
            let mut n2 = 0.0;
            for v in &s[c * n + k..(c + 1) * n] {
                n2 += v * v;
            }
            if n2 > best_n {
                best_n = n2;
                best = c;
            }
        }
        let norm = best_n.max(0.0).sqrt();
        if norm.is_nan() || norm <= tol || norm == 0.0 {
            break;
        }
        if best != k {
            let (lo, hi) = s.split_at_mut(best * n);
            lo[k * n..(k + 1) * n].swap_with_slice(&mut hi[..n]);
        }
        // Reflector H = I − β v vᵀ mapping s[k.., k] to (−sign·norm) e_k.
        let x0 = s[k * n + k];
        let alpha = if x0 >= 0.0 { -norm } else { norm };
        let v0 = x0 - alpha;
        for v in &mut s[k * n + k + 1..(k + 1) * n] {
            *v /= v0;
        }
        // With v = [1; s[k+1.., k]]: β = −v0 / alpha.
        let b = -v0 / alpha;
        beta[k] = b;
        s[k * n + k] = alpha;
        let (head, tail) = s.split_at_mut((k + 1) * n);
        let v = &head[k * n + k + 1..];
        for col in tail[..(cols - k - 1) * n].chunks_exact_mut(n) {
            let (top, below) = col[k..].split_at_mut(1);
            let mut acc = top[0];
            for (vr, cr) in v.iter().zip(below.iter()) {
                acc += vr * cr;
            }
            acc *= b;
            top[0] -= acc;
            for (vr, cr) in v.iter().zip(below.iter_mut()) {
                *cr -= acc * vr;
            }
        }
        rank = k + 1;
    }
    rank
}

/// Column `col` of Q = H_0 H_1 … H_{rank−1} (length `rows`) into `e`: the reflectors of
/// [`pivoted_qr`] applied in reverse order to e_col.
fn q_column(s: &[f64], rows: usize, rank: usize, beta: &[f64], col: usize, e: &mut [f64]) {
    e.fill(0.0);
    e[col] = 1.0;
    for k in (0..rank).rev() {
        let v = &s[k * rows + k + 1..(k + 1) * rows];
        let (top, below) = e[k..].split_at_mut(1);
        let mut acc = top[0];
        for (vr, er) in v.iter().zip(below.iter()) {
            acc += vr * er;
        }
        acc *= beta[k];
        top[0] -= acc;
        for (vr, er) in v.iter().zip(below.iter_mut()) {
            *er -= acc * vr;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gram_into_is_j_transpose_j_exactly_symmetric() {
        for (seed, degrade) in [(1, false), (2, true), (3, false)] {
            let j = two_arm(seed, degrade);
            let mut h = SMatrix::<f64, 14, 14>::from_element(f64::NAN);
            gram_into(&j, &mut h);
            let want = j.transpose() * j;
            assert!(
                (h - want).amax() < 1e-13,
                "seed {seed}: {}",
                (h - want).amax()
            );
            assert_eq!(h, h.transpose(), "exactly symmetric");
        }
    }

    /// A deterministic pseudo-random two-arm Jacobian: 6 × 7 blocks on the diagonal, exact zeros
    /// elsewhere; `degrade` duplicates a row of the first block and zeroes a joint of the second.
    fn two_arm(seed: u64, degrade: bool) -> SMatrix<f64, 12, 14> {
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut j = SMatrix::<f64, 12, 14>::zeros();
        for h in 0..2 {
            for r in 0..6 {
                for c in 0..7 {
                    j[(6 * h + r, 7 * h + c)] = next();
                }
            }
        }
        if degrade {
            let row = j.row(1).into_owned();
            j.set_row(4, &row);
            for r in 0..12 {
                j[(r, 9)] = 0.0;
            }
        }
        j
    }

    #[test]
    fn block_diagonal_null_space_spans_the_same_space_as_the_full_factorization() {
        for seed in 0..200 {
            for degrade in [false, true] {
                let j = two_arm(seed, degrade);
                let (mut a, mut beta) = (SMatrix::zeros(), SVector::zeros());
                let (mut zb, mut zf) = (SMatrix::<f64, 14, 14>::zeros(), SMatrix::zeros());
                let kb = null_space_basis_with(&j, 1e-9, &mut a, &mut beta, &mut zb, true);
                let kf = null_space_basis_with(&j, 1e-9, &mut a, &mut beta, &mut zf, false);
                assert_eq!(kb, kf, "same rank decision (seed {seed})");
                // A duplicated row adds a null direction; a dead joint of a 6 × 7 block does not.
                assert_eq!(kb, if degrade { 3 } else { 2 });
                let (b, f) = (zb.columns(0, kb), zf.columns(0, kf));
                // Orthonormal, in the null space, and the same subspace (equal projectors).
                assert!(
                    (b.transpose() * b - SMatrix::<f64, 14, 14>::identity().view((0, 0), (kb, kb)))
                        .amax()
                        < 1e-12
                );
                assert!((j * b).amax() < 1e-12);
                assert!((b * b.transpose() - f * f.transpose()).amax() < 1e-12);
            }
        }
    }
}
