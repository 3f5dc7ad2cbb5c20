//! Dense, allocation-free solvers for the two HQP levels of eq. (14)–(15), const-generic over the
//! number of joints `N` and task rows `M` (the robot: N = 14, M = 12).
//!
//! * **Level 1, eq. (14)**: `min ½ q̇ᵀ H q̇ + cᵀ q̇` s.t. `b_m ≤ q̇ ≤ b_M` with `H = JᵀJ + w I` and
//!   `c = −Jᵀẋ_cmd − w q̇_ref`: a strictly convex box-constrained least squares. Primal active-set
//!   method: the working set fixes some joints at a bound, the free joints solve
//!   `H_FF q̇_F = −c_F − H_FB q̇_B` (Cholesky of the free block); a step that leaves the box is cut at the
//!   first bound (which joins the working set), and at a stationary point the bound with the most
//!   negative multiplier (`g_i = (H q̇ + c)_i`, ≥ 0 at a lower bound, ≤ 0 at an upper) is released.
//!   Every iterate is feasible. **Warm start**: the working set and the solution of the previous
//!   cycle; in steady operation the first reduced solve is already optimal (one Cholesky).
//! * **Level 2, eq. (15)**: with `J q̇ = J q̇₁*` fixed the feasible set is `q̇ = q̇₁* + Z z`, Z an
//!   orthonormal basis of the null space of J (Householder QR with column pivoting of Jᵀ; N − M = 2
//!   columns for the robot, more if J is rank deficient). The objective `‖q̇ − q̇_c‖²` becomes
//!   `‖z − z₀‖²` with `z₀ = Zᵀ(q̇_c − q̇₁*)`, under the 2N rows `b_m − q̇₁* ≤ Z z ≤ b_M − q̇₁*`: the
//!   projection of z₀ onto a small polytope, solved exactly by a primal active-set method from the
//!   feasible point z = 0 (q̇₁* is feasible). **Warm start**: the previous cycle's working set is tried
//!   first; if its equality-constrained solution is feasible with non-negative multipliers it is
//!   optimal.
//!
//! **Degenerate cases.** If w = 0 and J is rank deficient, H is singular on the free block: a
//! regularization `δ I` with δ = 1e-12 · (1 + max H_ii) is added and the solve retried (the result is
//! then the minimum of the slightly damped problem). Near a singularity J loses rank numerically:
//! the QR keeps only pivots above 1e-9 of the largest, so the null space grows and level 2 still
//! keeps `J q̇ = J q̇₁*` exactly in the retained directions. Level 2 checks that q̇₁* lies in the box
//! (to 1e-9, it is clamped inside for rounding); if it does not, it reports `Infeasible` rather than
//! returning a point outside the bounds.

use nalgebra::{SMatrix, SVector};

use super::dense::{cholesky_in_place, cholesky_solve, null_space_basis};
use crate::config::NJ;
use crate::hqp::{ContactJacobian, HqpSolver, JointBounds, JointVec, TaskVec};
use crate::qp::{QpReport, QpStatus};

/// Where a joint sits in the level-1 working set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BoundState {
    /// Not in the working set.
    #[default]
    Free,
    /// Held at its lower bound b_m.
    Lower,
    /// Held at its upper bound b_M.
    Upper,
}

/// Relative rank tolerance of the level-2 null-space QR.
const RANK_TOL: f64 = 1e-9;
/// Largest violation of the box by q̇₁* that level 2 treats as rounding.
const FEAS_TOL: f64 = 1e-9;

/// The dense two-level HQP for N joints and M task rows; see the module documentation.
#[derive(Debug, Clone)]
pub struct DenseHqp<const N: usize, const M: usize> {
    max_iter: u32,
    // Level 1.
    h: SMatrix<f64, N, N>,
    c: SVector<f64, N>,
    work: SMatrix<f64, N, N>,
    state1: [BoundState; N],
    x1: SVector<f64, N>,
    // Level 2.
    qr_t: SMatrix<f64, N, M>,
    beta: SVector<f64, M>,
    z_basis: SMatrix<f64, N, N>,
    gram: SMatrix<f64, N, N>,
    working2: [usize; N],
    working2_len: usize,
    null_dim: usize,
}

impl<const N: usize, const M: usize> DenseHqp<N, M> {
    /// A solver with at most `max_iter` active-set iterations per level and no warm start yet.
    pub fn new(max_iter: u32) -> Self {
        Self {
            max_iter: max_iter.max(1),
            h: SMatrix::zeros(),
            c: SVector::zeros(),
            work: SMatrix::zeros(),
            state1: [BoundState::Free; N],
            x1: SVector::zeros(),
            qr_t: SMatrix::zeros(),
            beta: SVector::zeros(),
            z_basis: SMatrix::zeros(),
            gram: SMatrix::zeros(),
            working2: [0; N],
            working2_len: 0,
            null_dim: 0,
        }
    }

    /// Forgets the warm-start state (both levels start cold next time).
    pub fn reset_warm_start(&mut self) {
        self.state1 = [BoundState::Free; N];
        self.x1 = SVector::zeros();
        self.working2_len = 0;
    }

    /// The level-1 working set of the last solve (the active bounds of q̇₁*).
    pub fn level1_active(&self) -> &[BoundState; N] {
        &self.state1
    }

    /// Dimension of the null space used by the last level-2 solve (N − rank J).
    pub fn null_space_dim(&self) -> usize {
        self.null_dim
    }

    /// Eq. (14), generalized: `argmin ‖J q̇ − ẋ‖² + w ‖q̇ − q̇_ref‖²` s.t. `lower ≤ q̇ ≤ upper`.
    /// Writes `out` only when the status is ok.
    #[allow(clippy::too_many_arguments)]
    pub fn solve_level1(
        &mut self,
        j: &SMatrix<f64, M, N>,
        xd: &SVector<f64, M>,
        weight: f64,
        qd_ref: &SVector<f64, N>,
        lower: &SVector<f64, N>,
        upper: &SVector<f64, N>,
        out: &mut SVector<f64, N>,
    ) -> QpReport {
        if !all_finite(j.as_slice())
            || !all_finite(xd.as_slice())
            || !all_finite(qd_ref.as_slice())
            || !all_finite(lower.as_slice())
            || !all_finite(upper.as_slice())
            || !weight.is_finite()
            || weight < 0.0
        {
            return QpReport::bad_data();
        }
        if (0..N).any(|i| lower[i] > upper[i]) {
            return report(QpStatus::Infeasible, 0);
        }
        super::dense::gram_into(j, &mut self.h);
        let g = j.tr_mul(xd);
        for i in 0..N {
            self.h[(i, i)] += weight;
            self.c[i] = -g[i] - weight * qd_ref[i];
        }
        let (status, iterations) = self.box_qp(lower, upper);
        if status.is_ok() {
            out.copy_from(&self.x1);
        } else {
            self.reset_warm_start();
        }
        report(status, iterations)
    }

    /// Primal active set on `min ½ xᵀHx + cᵀx`, `lower ≤ x ≤ upper`, from the stored warm start.
    fn box_qp(&mut self, lower: &SVector<f64, N>, upper: &SVector<f64, N>) -> (QpStatus, u32) {
        // Feasible start consistent with the working set.
        for i in 0..N {
            if lower[i] == upper[i] && self.state1[i] == BoundState::Free {
                self.state1[i] = BoundState::Lower;
            }
            self.x1[i] = match self.state1[i] {
                BoundState::Lower => lower[i],
                BoundState::Upper => upper[i],
                BoundState::Free => self.x1[i].clamp(lower[i], upper[i]),
            };
        }
        let h_max = (0..N).map(|i| self.h[(i, i)]).fold(0.0, f64::max);
        let c_max = self.c.amax();
        let mut idx = [0usize; N];
        let mut rhs = SVector::<f64, N>::zeros();
        let mut iterations = 0;
        loop {
            if iterations >= self.max_iter {
                return (QpStatus::MaxIterations, iterations);
            }
            iterations += 1;
            let mut nf = 0;
            for i in 0..N {
                if self.state1[i] == BoundState::Free {
                    idx[nf] = i;
                    nf += 1;
                }
            }
            // Reduced system H_FF x_F = −c_F − H_FB x_B.
            for a in 0..nf {
                let i = idx[a];
                let mut r = -self.c[i];
                for k in 0..N {
                    if self.state1[k] != BoundState::Free {
                        r -= self.h[(i, k)] * self.x1[k];
                    }
                }
                rhs[a] = r;
                for b in 0..=a {
                    self.work[(a, b)] = self.h[(i, idx[b])];
                }
            }
            if !cholesky_in_place(&mut self.work, nf) {
                // Singular free block (w = 0 and J rank deficient): damp it slightly and retry.
                let delta = 1e-9 * (1.0 + h_max);
                for a in 0..nf {
                    for b in 0..=a {
                        self.work[(a, b)] = self.h[(idx[a], idx[b])];
                    }
                    self.work[(a, a)] += delta;
                }
                if !cholesky_in_place(&mut self.work, nf) {
                    return (QpStatus::NumericalError, iterations);
                }
            }
            cholesky_solve(&self.work, nf, &mut rhs);
            // Step towards the reduced minimizer, cut at the first bound.
            let mut alpha = 1.0;
            let mut block: Option<(usize, BoundState)> = None;
            for a in 0..nf {
                let i = idx[a];
                let p = rhs[a] - self.x1[i];
                if p < 0.0 && self.x1[i] + p < lower[i] {
                    let t = (lower[i] - self.x1[i]) / p;
                    if t < alpha {
                        alpha = t.max(0.0);
                        block = Some((i, BoundState::Lower));
                    }
                } else if p > 0.0 && self.x1[i] + p > upper[i] {
                    let t = (upper[i] - self.x1[i]) / p;
                    if t < alpha {
                        alpha = t.max(0.0);
                        block = Some((i, BoundState::Upper));
                    }
                }
            }
            for a in 0..nf {
                let i = idx[a];
                let x = self.x1[i] + alpha * (rhs[a] - self.x1[i]);
                self.x1[i] = x.clamp(lower[i], upper[i]);
            }
            if let Some((i, side)) = block {
                self.state1[i] = side;
                self.x1[i] = if side == BoundState::Lower {
                    lower[i]
                } else {
                    upper[i]
                };
                continue;
            }
            // Stationary on the working set: check the multipliers of the held bounds.
            let tol = 1e-12 * (1.0 + c_max + h_max * self.x1.amax());
            let mut worst: Option<usize> = None;
            let mut worst_v = tol;
            for i in 0..N {
                if lower[i] == upper[i] {
                    continue;
                }
                let v = match self.state1[i] {
                    BoundState::Free => continue,
                    // Multiplier of a lower bound is g_i (must be ≥ 0), of an upper bound −g_i.
                    BoundState::Lower => -(self.h.row(i).dot(&self.x1.transpose()) + self.c[i]),
                    BoundState::Upper => self.h.row(i).dot(&self.x1.transpose()) + self.c[i],
                };
                if v > worst_v {
                    worst_v = v;
                    worst = Some(i);
                }
            }
            match worst {
                None => return (QpStatus::Solved, iterations),
                Some(i) => self.state1[i] = BoundState::Free,
            }
        }
    }

    /// Eq. (15): `argmin ‖q̇ − q̇_c‖²` s.t. `J q̇ = J q̇₁*`, `lower ≤ q̇ ≤ upper`. Writes `out` only when
    /// the status is ok.
    pub fn solve_level2(
        &mut self,
        j: &SMatrix<f64, M, N>,
        qd1: &SVector<f64, N>,
        qd_c: &SVector<f64, N>,
        lower: &SVector<f64, N>,
        upper: &SVector<f64, N>,
        out: &mut SVector<f64, N>,
    ) -> QpReport {
        if !all_finite(j.as_slice())
            || !all_finite(qd1.as_slice())
            || !all_finite(qd_c.as_slice())
            || !all_finite(lower.as_slice())
            || !all_finite(upper.as_slice())
        {
            return QpReport::bad_data();
        }
        // Guard: level 2 starts from q̇₁*, which must be feasible.
        let mut q1 = *qd1;
        for i in 0..N {
            let tol = FEAS_TOL * (1.0 + lower[i].abs().max(upper[i].abs()));
            if lower[i] > upper[i] || q1[i] < lower[i] - tol || q1[i] > upper[i] + tol {
                self.working2_len = 0;
                return report(QpStatus::Infeasible, 0);
            }
            q1[i] = q1[i].clamp(lower[i], upper[i]);
        }
        let k = null_space_basis(
            j,
            RANK_TOL,
            &mut self.qr_t,
            &mut self.beta,
            &mut self.z_basis,
        );
        self.null_dim = k;
        if k == 0 {
            out.copy_from(&q1);
            return report(QpStatus::Solved, 0);
        }
        // z₀ = Zᵀ(q̇_c − q̇₁*); bound rows in z: lo_i ≤ Z_i z ≤ hi_i.
        let d = qd_c - q1;
        let mut z0 = SVector::<f64, N>::zeros();
        for a in 0..k {
            z0[a] = self.z_basis.column(a).dot(&d);
        }
        let mut lo = SVector::<f64, N>::zeros();
        let mut hi = SVector::<f64, N>::zeros();
        for i in 0..N {
            lo[i] = lower[i] - q1[i];
            hi[i] = upper[i] - q1[i];
        }
        let (status, iterations, z) = self.polytope_projection(k, &z0, &lo, &hi);
        if !status.is_ok() {
            self.working2_len = 0;
            return report(status, iterations);
        }
        for i in 0..N {
            let mut v = q1[i];
            for a in 0..k {
                v += self.z_basis[(i, a)] * z[a];
            }
            out[i] = v.clamp(lower[i], upper[i]);
        }
        report(status, iterations)
    }

    /// Row `id` of the level-2 constraints `a·z ≤ β` (id = 2i: upper bound of joint i, 2i + 1: lower).
    fn row_dot(&self, id: usize, k: usize, z: &SVector<f64, N>) -> f64 {
        let i = id / 2;
        let mut s = 0.0;
        for a in 0..k {
            s += self.z_basis[(i, a)] * z[a];
        }
        if id.is_multiple_of(2) { s } else { -s }
    }

    fn row_rhs(id: usize, lo: &SVector<f64, N>, hi: &SVector<f64, N>) -> f64 {
        let i = id / 2;
        if id.is_multiple_of(2) { hi[i] } else { -lo[i] }
    }

    fn row_coeff(&self, id: usize, a: usize) -> f64 {
        let v = self.z_basis[(id / 2, a)];
        if id.is_multiple_of(2) { v } else { -v }
    }

    /// Solves the equality-constrained projection on the current working set: ẑ = z₀ − A_Wᵀλ with
    /// (A_W A_Wᵀ) λ = A_W z₀ − β_W. Returns false if the working set is dependent.
    fn eqp(
        &mut self,
        k: usize,
        z0: &SVector<f64, N>,
        lo: &SVector<f64, N>,
        hi: &SVector<f64, N>,
        zhat: &mut SVector<f64, N>,
        lambda: &mut SVector<f64, N>,
    ) -> bool {
        let nw = self.working2_len;
        for p in 0..nw {
            let ip = self.working2[p];
            for q in 0..=p {
                let iq = self.working2[q];
                let mut s = 0.0;
                for a in 0..k {
                    s += self.row_coeff(ip, a) * self.row_coeff(iq, a);
                }
                self.gram[(p, q)] = s;
            }
            lambda[p] = self.row_dot(ip, k, z0) - Self::row_rhs(ip, lo, hi);
        }
        if !cholesky_in_place(&mut self.gram, nw) {
            return false;
        }
        cholesky_solve(&self.gram, nw, lambda);
        zhat.copy_from(z0);
        for p in 0..nw {
            let ip = self.working2[p];
            for a in 0..k {
                zhat[a] -= lambda[p] * self.row_coeff(ip, a);
            }
        }
        true
    }

    /// `min ½‖z − z₀‖²` s.t. `lo ≤ Z z ≤ hi` (z ∈ ℝᵏ, z = 0 feasible): warm-started primal active set.
    fn polytope_projection(
        &mut self,
        k: usize,
        z0: &SVector<f64, N>,
        lo: &SVector<f64, N>,
        hi: &SVector<f64, N>,
    ) -> (QpStatus, u32, SVector<f64, N>) {
        let mut zhat = SVector::<f64, N>::zeros();
        let mut lambda = SVector::<f64, N>::zeros();
        let scale = 1.0 + z0.amax() + lo.amax() + hi.amax();
        let tol = 1e-12 * scale;
        let mut iterations = 1;
        // Warm start: the previous working set, if it is still valid and optimal here.
        if self.working2_len <= k
            && self.eqp(k, z0, lo, hi, &mut zhat, &mut lambda)
            && (0..self.working2_len).all(|p| lambda[p] >= -tol)
            && (0..2 * N).all(|id| self.row_dot(id, k, &zhat) <= Self::row_rhs(id, lo, hi) + tol)
        {
            return (QpStatus::Solved, iterations, zhat);
        }
        // Cold start from z = 0.
        self.working2_len = 0;
        let mut row_norm = [0.0; N];
        for i in 0..N {
            row_norm[i] = self.z_basis.row(i).columns(0, k).norm();
        }
        let mut z = SVector::<f64, N>::zeros();
        loop {
            if iterations > self.max_iter {
                return (QpStatus::MaxIterations, iterations, z);
            }
            iterations += 1;
            if !self.eqp(k, z0, lo, hi, &mut zhat, &mut lambda) {
                return (QpStatus::NumericalError, iterations, z);
            }
            let p = zhat - z;
            let p_norm = p.norm();
            let mut alpha = 1.0;
            let mut block = None;
            // A step at rounding level is no step: go straight to the multipliers.
            // With k independent rows in the working set z already is its vertex (any p is rounding).
            let moving = self.working2_len < k && p_norm > 1e-14 * (1.0 + z.amax() + z0.amax());
            for id in 0..2 * N {
                if !moving {
                    break;
                }
                if self.working2[..self.working2_len].contains(&id) {
                    continue;
                }
                let ap = self.row_dot(id, k, &p);
                // A row (numerically) parallel to the working set has a·p at rounding level; only a
                // row at a real angle to the step can block it.
                if ap > 1e-9 * row_norm[id / 2] * p_norm {
                    let slack = Self::row_rhs(id, lo, hi) - self.row_dot(id, k, &z);
                    let t = slack.max(0.0) / ap;
                    if t < alpha {
                        alpha = t;
                        block = Some(id);
                    }
                }
            }
            z += alpha * p;
            if let Some(id) = block {
                if self.working2_len >= k {
                    return (QpStatus::NumericalError, iterations, z);
                }
                self.working2[self.working2_len] = id;
                self.working2_len += 1;
                continue;
            }
            let mut worst = None;
            let mut worst_v = -tol;
            for q in 0..self.working2_len {
                if lambda[q] < worst_v {
                    worst_v = lambda[q];
                    worst = Some(q);
                }
            }
            match worst {
                None => return (QpStatus::Solved, iterations, z),
                Some(q) => {
                    self.working2.copy_within(q + 1..self.working2_len, q);
                    self.working2_len -= 1;
                }
            }
        }
    }
}

fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn report(status: QpStatus, iterations: u32) -> QpReport {
    QpReport { status, iterations }
}

/// The robot's instance: 14 joints, 12 task rows.
pub type DenseHqp14 = DenseHqp<NJ, 12>;

impl HqpSolver for DenseHqp<NJ, 12> {
    fn level1(
        &mut self,
        j: &ContactJacobian,
        xd_cmd: &TaskVec,
        weight: f64,
        qd_ref: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        self.solve_level1(j, xd_cmd, weight, qd_ref, &bounds.lower, &bounds.upper, out)
    }

    fn level2(
        &mut self,
        j: &ContactJacobian,
        qd1: &JointVec,
        qd_c: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        self.solve_level2(j, qd1, qd_c, &bounds.lower, &bounds.upper, out)
    }
}
