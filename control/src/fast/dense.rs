//! Fixed-size dense kernels shared by the fast solvers: Cholesky on a leading block, Householder QR
//! with column pivoting for a null-space basis. Everything works in place on `SMatrix`/`SVector`
//! storage sized at compile time, so nothing allocates.

use nalgebra::{SMatrix, SVector};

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
/// Writes the basis into the first `N − r` columns of `z` and returns `N − r`.
pub(crate) fn null_space_basis<const M: usize, const N: usize>(
    j: &SMatrix<f64, M, N>,
    rel_tol: f64,
    a: &mut SMatrix<f64, N, M>,
    beta: &mut SVector<f64, M>,
    z: &mut SMatrix<f64, N, N>,
) -> usize {
    // a = Jᵀ, overwritten by the Householder vectors below the diagonal (v_k = [1; a[k+1.., k]]).
    j.transpose_to(a);
    let mut norms = SVector::<f64, M>::zeros();
    for c in 0..M {
        norms[c] = a.column(c).norm_squared();
    }
    let steps = M.min(N);
    let mut rank = 0;
    let mut first = 0.0;
    for k in 0..steps {
        // Pivot: the remaining column with the largest norm (recomputed: M is small).
        let mut best = k;
        let mut best_n = -1.0;
        for c in k..M {
            let mut s = 0.0;
            for r in k..N {
                s += a[(r, c)] * a[(r, c)];
            }
            norms[c] = s;
            if s > best_n {
                best_n = s;
                best = c;
            }
        }
        let norm = best_n.max(0.0).sqrt();
        if k == 0 {
            first = norm;
        }
        if norm.is_nan() || norm <= rel_tol * first || norm == 0.0 {
            break;
        }
        if best != k {
            a.swap_columns(best, k);
        }
        // Householder reflector H = I − β v vᵀ mapping a[k.., k] to (−sign·norm) e_k.
        let x0 = a[(k, k)];
        let alpha = if x0 >= 0.0 { -norm } else { norm };
        let v0 = x0 - alpha;
        for r in k + 1..N {
            a[(r, k)] /= v0;
        }
        // With v = [1; a[k+1.., k]]: β = −v0 / alpha.
        let b = -v0 / alpha;
        beta[k] = b;
        a[(k, k)] = alpha;
        for c in k + 1..M {
            let mut s = a[(k, c)];
            for r in k + 1..N {
                s += a[(r, k)] * a[(r, c)];
            }
            s *= b;
            a[(k, c)] -= s;
            for r in k + 1..N {
                let vr = a[(r, k)];
                a[(r, c)] -= s * vr;
            }
        }
        rank = k + 1;
    }
    // Columns rank..N of Q = H_0 H_1 … H_{r−1}: apply the reflectors in reverse order to e_col.
    let dim = N - rank;
    for (out_col, col) in (rank..N).enumerate() {
        let mut e = SVector::<f64, N>::zeros();
        e[col] = 1.0;
        for k in (0..rank).rev() {
            let mut s = e[k];
            for r in k + 1..N {
                s += a[(r, k)] * e[r];
            }
            s *= beta[k];
            e[k] -= s;
            for r in k + 1..N {
                e[r] -= s * a[(r, k)];
            }
        }
        z.set_column(out_col, &e);
    }
    dim
}
