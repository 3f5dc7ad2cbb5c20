//! The two-level hierarchical QP of eq. (14)–(15), its joint bounds, and the two baselines.
//!
//! * Level 1, eq. (14): `q̇₁* = argmin ‖J_c q̇ − ẋ_cmd‖² + ρ ‖q̇ − q̇_ref‖²` s.t. b_m ≤ q̇ ≤ b_M. The HQP uses
//!   q̇_ref = 0 (the paper's damping term); the weighted-QP baseline reuses it with weight w and
//!   q̇_ref = q̇_c.
//! * Level 2, eq. (15): `q̇_cmd = argmin ‖q̇ − q̇_c‖²` s.t. J_c q̇ = J_c q̇₁*, b_m ≤ q̇ ≤ b_M: the joint
//!   compliance uses only what level 1 leaves free (two self-motions with 12 task rows on 14 joints).
//! * Bounds: b_m = max(q̇_min, (q_min + margin − q)/Δt), b_M = min(q̇_max, (q_max − margin − q)/Δt), with
//!   q the **previous position target** (the quantity being integrated), so the targets never leave
//!   [q_min + margin, q_max − margin]. Beyond the paper, the controller tightens that box towards the
//!   limit a servo's predicted deflection pushes to (so the *true* joint stays inside) and may brake
//!   a target into its bound over a time constant T_b instead of one cycle
//!   ([`JointBounds::compute_braking`]; `docs/controller.md`, "Bounds for the true joint").
//!
//! Both levels are Clarabel problems with fixed patterns, updated in place (see [`crate::qp`]).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::{SMatrix, SVector};

use crate::config::NJ;
use crate::error::ControlError;
use crate::qp::{self, QpReport, QpStatus};

/// Stacked contact Jacobian J_c = [J_1; J_2] (12 × 14, rows [angular; linear] per pad, base frame).
pub type ContactJacobian = SMatrix<f64, 12, NJ>;
/// A joint-space vector.
pub type JointVec = SVector<f64, NJ>;
/// A task-space 12-vector.
pub type TaskVec = SVector<f64, 12>;

/// Velocity bounds b_m ≤ q̇ ≤ b_M of eq. (14)–(15).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointBounds {
    /// b_m.
    pub lower: JointVec,
    /// b_M.
    pub upper: JointVec,
}

impl Default for JointBounds {
    fn default() -> Self {
        Self {
            lower: JointVec::zeros(),
            upper: JointVec::zeros(),
        }
    }
}

impl JointBounds {
    /// b_m = max(−q̇_max, (q_min − q)/Δt), b_M = min(q̇_max, (q_max − q)/Δt), for position limits that
    /// already include the safety margin (and, in the controller, the predicted servo deflection).
    /// If q is outside [q_min, q_max] (it never is for the targets, but a measured start posture may
    /// be, or the box may tighten past it), the bounds allow only motion back inside, at most q̇_max.
    /// Always returns b_m ≤ b_M. The one-cycle case of [`JointBounds::compute_braking`].
    pub fn compute(
        q: &JointVec,
        q_min: &JointVec,
        q_max: &JointVec,
        qd_max: &JointVec,
        dt: f64,
    ) -> Self {
        Self::compute_braking(q, q_min, q_max, qd_max, dt, 0.0)
    }

    /// Eq. (14)–(15) bounds with a braking time constant T_b:
    /// b_m = max(−q̇_max, (q_min − q)/T), b_M = min(q̇_max, (q_max − q)/T), T = max(Δt, T_b). With
    /// T = Δt (the paper's) a joint may run into its bound at full speed and stop within one cycle;
    /// with T_b > Δt its target approaches the bound exponentially (time constant T_b), with a
    /// continuous velocity. A target beyond a bound (the bound tightened) is sent back to it within
    /// one cycle, as by [`JointBounds::compute`]; outside the box: back inside.
    pub fn compute_braking(
        q: &JointVec,
        q_min: &JointVec,
        q_max: &JointVec,
        qd_max: &JointVec,
        dt: f64,
        brake: f64,
    ) -> Self {
        let t = if brake > dt { brake } else { dt };
        // Towards a bound: brake over T; past it (a bound that tightened): back within one cycle.
        let rate = |gap: f64| if gap > 0.0 { gap / t } else { gap / dt };
        let mut b = Self::default();
        for i in 0..NJ {
            let v = qd_max[i].abs();
            let mut lo = (-v).max(-rate(q[i] - q_min[i]));
            let mut hi = v.min(rate(q_max[i] - q[i]));
            lo = lo.min(v);
            hi = hi.max(-v);
            if lo > hi {
                // q outside the box on one side: move back inside as fast as allowed.
                if q[i] < q_min[i] { hi = lo } else { lo = hi }
            }
            b.lower[i] = lo;
            b.upper[i] = hi;
        }
        b
    }

    /// Clamps `v` into the bounds (NaN entries become the bound-clamped zero; never panics, even for
    /// inverted bounds); returns the index of the joint with the largest correction and its size.
    pub fn clamp(&self, v: &mut JointVec) -> (usize, f64) {
        let mut worst = (0, 0.0);
        for i in 0..NJ {
            let c = v[i].max(self.lower[i]).min(self.upper[i]);
            let d = (c - v[i]).abs();
            if d > worst.1 || v[i].is_nan() {
                worst = (i, if v[i].is_nan() { f64::INFINITY } else { d });
            }
            v[i] = if v[i].is_nan() {
                0.0_f64.max(self.lower[i]).min(self.upper[i])
            } else {
                c
            };
        }
        worst
    }

    /// True if every bound is finite.
    pub fn is_finite(&self) -> bool {
        self.lower
            .iter()
            .chain(self.upper.iter())
            .all(|v| v.is_finite())
    }
}

/// A solver for the two levels. Implemented with Clarabel here; the cycle-time work can add a dense
/// active-set solver and check it against [`ClarabelHqp`].
pub trait HqpSolver {
    /// Eq. (14), generalized: `argmin ‖J q̇ − ẋ_cmd‖² + weight ‖q̇ − q̇_ref‖²` under the bounds.
    fn level1(
        &mut self,
        j: &ContactJacobian,
        xd_cmd: &TaskVec,
        weight: f64,
        qd_ref: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport;

    /// Eq. (15): `argmin ‖q̇ − q̇_c‖²` s.t. `J q̇ = J q̇₁*` and the bounds.
    fn level2(
        &mut self,
        j: &ContactJacobian,
        qd1: &JointVec,
        qd_c: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport;
}

/// Both HQP levels with Clarabel, built once with fixed patterns and updated in place.
pub struct ClarabelHqp {
    l1: DefaultSolver<f64>,
    l2: DefaultSolver<f64>,
    p1: Vec<f64>,
    q1: Vec<f64>,
    b1: Vec<f64>,
    q2: Vec<f64>,
    a2: Vec<f64>,
    b2: Vec<f64>,
}

impl std::fmt::Debug for ClarabelHqp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClarabelHqp").finish_non_exhaustive()
    }
}

/// Rows of the box constraints [I; −I] q̇ ≤ [b_M; −b_m]: a 28 × 14 pattern.
fn box_pattern() -> CscMatrix<f64> {
    let colptr = (0..=NJ).map(|c| 2 * c).collect();
    let rowval = (0..NJ).flat_map(|c| [c, NJ + c]).collect();
    let nz = (0..NJ).flat_map(|_| [1.0, -1.0]).collect();
    CscMatrix::new(2 * NJ, NJ, colptr, rowval, nz)
}

/// Level 2's A = [J (12 rows); I; −I] as a 40 × 14 pattern: 12 dense rows then the box.
fn level2_pattern(j: &ContactJacobian) -> (CscMatrix<f64>, Vec<f64>) {
    let rows = 12 + 2 * NJ;
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut vals = Vec::new();
    for c in 0..NJ {
        for r in 0..12 {
            rowval.push(r);
            vals.push(j[(r, c)]);
        }
        rowval.push(12 + c);
        vals.push(1.0);
        rowval.push(12 + NJ + c);
        vals.push(-1.0);
        colptr.push(rowval.len());
    }
    (CscMatrix::new(rows, NJ, colptr, rowval, vals.clone()), vals)
}

fn write_level2_a(a2: &mut [f64], j: &ContactJacobian) {
    for c in 0..NJ {
        let base = c * 14;
        for r in 0..12 {
            a2[base + r] = j[(r, c)];
        }
    }
}

/// Upper triangle of JᵀJ + w I, column-major packed (index c(c+1)/2 + r).
fn write_normal_matrix(p: &mut [f64], j: &ContactJacobian, w: f64) {
    let mut k = 0;
    for c in 0..NJ {
        for r in 0..=c {
            let mut v = j.column(r).dot(&j.column(c));
            if r == c {
                v += w;
            }
            p[k] = v;
            k += 1;
        }
    }
}

fn nominal_jacobian() -> ContactJacobian {
    let mut j = ContactJacobian::zeros();
    for r in 0..12 {
        for c in 0..NJ {
            if (c < 7) == (r < 6) {
                j[(r, c)] = 0.3 + 0.05 * ((r * 7 + c) % 5) as f64;
            }
        }
    }
    j
}

impl ClarabelHqp {
    /// Builds both levels with iteration limit `max_iter` and tolerances `tol`.
    pub fn new(max_iter: u32, tol: f64) -> Result<Self, ControlError> {
        let j = nominal_jacobian();
        let settings = qp::settings(max_iter, tol);
        let mut p = qp::upper_pattern(NJ);
        write_normal_matrix(&mut p.nzval, &j, 1e-2);
        let a1 = box_pattern();
        let b1 = vec![1.0; 2 * NJ];
        let l1 = DefaultSolver::new(
            &p,
            &[0.0; NJ],
            &a1,
            &b1,
            &[SupportedConeT::NonnegativeConeT(2 * NJ)],
            settings.clone(),
        )
        .map_err(|e| ControlError::Solver {
            problem: "hqp level 1",
            reason: e.to_string(),
        })?;
        let eye = qp::diagonal(&[1.0; NJ]);
        let (a2m, a2) = level2_pattern(&j);
        let b2 = [vec![0.0; 12], vec![1.0; 2 * NJ]].concat();
        let l2 = DefaultSolver::new(
            &eye,
            &[0.0; NJ],
            &a2m,
            &b2,
            &[
                SupportedConeT::ZeroConeT(12),
                SupportedConeT::NonnegativeConeT(2 * NJ),
            ],
            settings,
        )
        .map_err(|e| ControlError::Solver {
            problem: "hqp level 2",
            reason: e.to_string(),
        })?;
        Ok(Self {
            l1,
            l2,
            p1: p.nzval.clone(),
            q1: vec![0.0; NJ],
            b1,
            q2: vec![0.0; NJ],
            a2,
            b2,
        })
    }
}

fn finite_m(j: &ContactJacobian) -> bool {
    j.iter().all(|v| v.is_finite())
}

fn read_solution(s: &DefaultSolver<f64>, out: &mut JointVec) -> QpReport {
    let sol = &s.solution;
    let mut status = QpStatus::from_clarabel(sol.status);
    if status.is_ok() && !sol.x.iter().all(|v| v.is_finite()) {
        status = QpStatus::NumericalError;
    }
    if status.is_ok() {
        for (o, x) in out.iter_mut().zip(sol.x.iter()) {
            *o = *x;
        }
    }
    QpReport {
        status,
        iterations: sol.iterations,
    }
}

impl HqpSolver for ClarabelHqp {
    fn level1(
        &mut self,
        j: &ContactJacobian,
        xd_cmd: &TaskVec,
        weight: f64,
        qd_ref: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        if !finite_m(j)
            || !xd_cmd.iter().all(|v| v.is_finite())
            || !qd_ref.iter().all(|v| v.is_finite())
            || !bounds.is_finite()
            || !weight.is_finite()
        {
            return QpReport::bad_data();
        }
        write_normal_matrix(&mut self.p1, j, weight);
        let g = j.tr_mul(xd_cmd);
        for i in 0..NJ {
            self.q1[i] = -g[i] - weight * qd_ref[i];
            self.b1[i] = bounds.upper[i];
            self.b1[NJ + i] = -bounds.lower[i];
        }
        let ok = self
            .l1
            .update_P(&self.p1)
            .and_then(|_| self.l1.update_q(&self.q1))
            .and_then(|_| self.l1.update_b(&self.b1));
        if ok.is_err() {
            return QpReport {
                status: QpStatus::NumericalError,
                iterations: 0,
            };
        }
        self.l1.solve();
        read_solution(&self.l1, out)
    }

    fn level2(
        &mut self,
        j: &ContactJacobian,
        qd1: &JointVec,
        qd_c: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        if !finite_m(j)
            || !qd1.iter().all(|v| v.is_finite())
            || !qd_c.iter().all(|v| v.is_finite())
            || !bounds.is_finite()
        {
            return QpReport::bad_data();
        }
        write_level2_a(&mut self.a2, j);
        let task = j * qd1;
        for r in 0..12 {
            self.b2[r] = task[r];
        }
        for i in 0..NJ {
            self.q2[i] = -qd_c[i];
            self.b2[12 + i] = bounds.upper[i];
            self.b2[12 + NJ + i] = -bounds.lower[i];
        }
        let ok = self
            .l2
            .update_A(&self.a2)
            .and_then(|_| self.l2.update_q(&self.q2))
            .and_then(|_| self.l2.update_b(&self.b2));
        if ok.is_err() {
            return QpReport {
                status: QpStatus::NumericalError,
                iterations: 0,
            };
        }
        self.l2.solve();
        read_solution(&self.l2, out)
    }
}

/// Builds fresh Clarabel solvers for one level-1 and one level-2 instance and solves them: the
/// reference for the "updated in place equals freshly built" test.
#[allow(clippy::too_many_arguments)]
pub fn solve_fresh(
    j: &ContactJacobian,
    xd_cmd: &TaskVec,
    weight: f64,
    qd_ref: &JointVec,
    qd_c: &JointVec,
    bounds: &JointBounds,
    max_iter: u32,
    tol: f64,
) -> Result<(JointVec, JointVec), ControlError> {
    let settings = qp::settings(max_iter, tol);
    let mut p = qp::upper_pattern(NJ);
    write_normal_matrix(&mut p.nzval, j, weight);
    let g = j.tr_mul(xd_cmd);
    let q1: Vec<f64> = (0..NJ).map(|i| -g[i] - weight * qd_ref[i]).collect();
    let b1: Vec<f64> = bounds
        .upper
        .iter()
        .copied()
        .chain(bounds.lower.iter().map(|v| -v))
        .collect();
    let mut l1 = DefaultSolver::new(
        &p,
        &q1,
        &box_pattern(),
        &b1,
        &[SupportedConeT::NonnegativeConeT(2 * NJ)],
        settings.clone(),
    )
    .map_err(|e| ControlError::Solver {
        problem: "hqp level 1 (fresh)",
        reason: e.to_string(),
    })?;
    l1.solve();
    let mut qd1 = JointVec::zeros();
    read_solution(&l1, &mut qd1);
    let (a2, _) = level2_pattern(j);
    let task = j * qd1;
    let b2: Vec<f64> = task.iter().copied().chain(b1.iter().copied()).collect();
    let q2: Vec<f64> = qd_c.iter().map(|v| -v).collect();
    let mut l2 = DefaultSolver::new(
        &qp::diagonal(&[1.0; NJ]),
        &q2,
        &a2,
        &b2,
        &[
            SupportedConeT::ZeroConeT(12),
            SupportedConeT::NonnegativeConeT(2 * NJ),
        ],
        settings,
    )
    .map_err(|e| ControlError::Solver {
        problem: "hqp level 2 (fresh)",
        reason: e.to_string(),
    })?;
    l2.solve();
    let mut qd2 = JointVec::zeros();
    read_solution(&l2, &mut qd2);
    Ok((qd1, qd2))
}

/// Workspace of the null-space projection baseline: q̇ = J⁺ẋ_cmd + (I − J⁺J) q̇_c, then saturated to the
/// bounds (no inequality handling, as the classic method). J⁺ = Jᵀ(JJᵀ + ρ²I)⁻¹ (damped).
#[derive(Debug, Clone, Default)]
pub struct NullSpaceProjection;

impl NullSpaceProjection {
    /// Computes the baseline velocity into `out` (before saturation) and its task part J⁺ẋ_cmd
    /// alone into `task`, from one factorization: `out − task` is the null-space term
    /// (I − J⁺J) q̇_c. Returns false if JJᵀ + ρ²I is not positive definite (both are then zero).
    pub fn solve(
        j: &ContactJacobian,
        xd_cmd: &TaskVec,
        qd_c: &JointVec,
        rho: f64,
        task: &mut JointVec,
        out: &mut JointVec,
    ) -> bool {
        let mut jjt: SMatrix<f64, 12, 12> = j * j.transpose();
        for i in 0..12 {
            jjt[(i, i)] += rho * rho;
        }
        let Some(chol) = jjt.cholesky() else {
            task.fill(0.0);
            out.fill(0.0);
            return false;
        };
        *task = j.tr_mul(&chol.solve(xd_cmd));
        *out = qd_c - j.tr_mul(&chol.solve(&(j * qd_c))) + *task;
        task.iter().chain(out.iter()).all(|v| v.is_finite())
    }
}
