//! Eq. (9): the optimal internal wrench — the smallest squeeze that keeps both contacts in their
//! friction cones and centre-of-pressure limits for the measured total object wrench.
//!
//! **Decision variables and objective.** The variable is the internal wrench W_r ∈ ℝ⁶ (Σ1 axes, see
//! [`crate::grasp`]); the measured total object wrench W_a is fixed, so the contact wrenches are affine
//! in it: W_c = Q⁻¹ [W_a; W_r] (READING-NOTES). In [`InternalComponents::All`] mode (default, beyond the
//! paper) all six components are free and the objective is
//! `min ½ W_r,x² + ½ ε Σ_{j≠x} W_r,j²` — the squeeze, with a small regularization that makes the
//! optimum unique and keeps the internal tangential forces and moments small. In
//! [`InternalComponents::NormalOnly`] (the paper's `argmin ‖W_r,x‖`) the other five components are
//! fixed at zero by equality rows.
//!
//! **Constraints**, per contact i in its own pad frame (x into the object, so a pushing pad has
//! f_x > 0, replacing the paper's W_i,x ≤ 0), with w_i = [m_x, m_y, m_z, f_x, f_y, f_z]:
//! * f_min ≤ f_x ≤ f_max (pushing normal force; the finite upper bound makes infeasibility detectable),
//! * (9a) ‖(f_y, f_z)‖ ≤ μ f_x — an exact second-order cone ([`ConeModel::Exact`], beyond the paper), or
//!   the paper's octagon ([`ConeModel::Octagon`]): |f_y cos θ_k + f_z sin θ_k| ≤ μ cos(π/8) f_x for
//!   θ_k = kπ/4, the octagon inscribed in the circle (conservative: its optimum is never below the
//!   exact cone's),
//! * (9b) |m_x| ≤ λ f_x, (9c) |m_y| ≤ ½ δ_z f_x, (9d) |m_z| ≤ ½ δ_y f_x.
//!
//! The Clarabel problem has a fixed dense pattern (6 columns) and is updated in place each cycle.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::{Matrix6, SMatrix, Vector6};

use crate::config::{ConeModel, ContactConfig, InternalComponents};
use crate::error::ControlError;
use crate::grasp::GraspMaps;
use crate::qp::{self, QpReport, QpStatus};

/// Index of the normal force f_x in a `[m; f]` 6-vector.
pub const FX: usize = 3;

/// The data of one instance of eq. (9): the local wrench of contact i is `l[i] · W_r + c[i]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InternalForceProblem {
    /// Sensitivity of contact i's local wrench to W_r (rows of Q⁻¹ for contact i, rotated into pad axes).
    pub l: [Matrix6<f64>; 2],
    /// Local wrench of contact i for W_r = 0 (the part of the measured W_a it carries).
    pub c: [Vector6<f64>; 2],
}

impl InternalForceProblem {
    /// Builds the problem from the grasp maps and the measured total object wrench W_a (base axes, at p_a).
    pub fn from_grasp(grasp: &GraspMaps, w_a: &Vector6<f64>) -> Self {
        let mut l = [Matrix6::zeros(); 2];
        let mut c = [Vector6::zeros(); 2];
        for i in 0..2 {
            // diag(Rᵢᵀ, Rᵢᵀ) applied block by block (half the products of the 6 × 6 form).
            let rt = grasp.pad_rotation(i).transpose();
            let a_r = grasp.q_inv.fixed_view::<6, 6>(6 * i, 6);
            let w_local = grasp.q_inv.fixed_view::<6, 6>(6 * i, 0) * w_a;
            for h in 0..2 {
                l[i].fixed_view_mut::<3, 6>(3 * h, 0)
                    .copy_from(&(rt * a_r.fixed_view::<3, 6>(3 * h, 0)));
                c[i].fixed_rows_mut::<3>(3 * h)
                    .copy_from(&(rt * w_local.fixed_rows::<3>(3 * h)));
            }
        }
        Self { l, c }
    }

    /// Local wrench of contact `i` for the internal wrench `w_r`.
    pub fn local_wrench(&self, i: usize, w_r: &Vector6<f64>) -> Vector6<f64> {
        let i = i.min(1);
        self.l[i] * w_r + self.c[i]
    }

    /// True if all numbers are finite.
    pub fn is_finite(&self) -> bool {
        // Over the raw storage: nalgebra's element iterator costs ~15 instructions per entry.
        let mut ok = true;
        for i in 0..2 {
            for v in self.l[i].as_slice().iter().chain(self.c[i].as_slice()) {
                ok &= v.is_finite();
            }
        }
        ok
    }
}

/// Result of eq. (9).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InternalForceSolution {
    /// Optimal internal wrench W*_r (Σ1 axes); `w_r[3]` = W*_r,dx is the optimal squeeze.
    pub w_r: Vector6<f64>,
    /// Resulting contact wrenches in their pad frames.
    pub contacts_local: [Vector6<f64>; 2],
    /// Largest constraint violation of the result (N or N·m; ≤ 0 when feasible).
    pub max_violation: f64,
    /// Solver status and iterations.
    pub report: QpReport,
}

/// A solver for eq. (9). Implemented with Clarabel here; the cycle-time work can add a dense one and
/// check it against [`ClarabelInternalForce`].
pub trait InternalForceSolver {
    /// Solves one instance; writes the optimum (or leaves `out.w_r` unchanged on failure) and returns the report.
    fn solve(
        &mut self,
        problem: &InternalForceProblem,
        out: &mut InternalForceSolution,
    ) -> QpReport;
}

/// Largest violation of the contact constraints of eq. (9) by one local wrench (≤ 0 when all hold).
/// Uses the exact cone (the octagon is inside it).
pub fn constraint_violation(cfg: &ContactConfig, contact: usize, w: &Vector6<f64>) -> f64 {
    let i = contact.min(1);
    let fx = w[FX];
    let tangential = (w[4] * w[4] + w[5] * w[5]).sqrt();
    [
        cfg.f_min - fx,
        fx - cfg.f_max,
        tangential - cfg.mu[i] * fx,
        w[0].abs() - cfg.lambda[i] * fx,
        w[1].abs() - 0.5 * cfg.pad_dz[i] * fx,
        w[2].abs() - 0.5 * cfg.pad_dy[i] * fx,
    ]
    .into_iter()
    .fold(f64::NEG_INFINITY, f64::max)
}

/// One linear functional α·w + β of a local wrench.
#[derive(Debug, Clone, Copy)]
struct Row {
    alpha: [f64; 6],
    beta: f64,
}

/// Eq. (9) with Clarabel, built once, updated in place.
pub struct ClarabelInternalForce {
    solver: DefaultSolver<f64>,
    /// Inequality rows (α·w + β ≥ 0) per contact.
    nonneg: [Vec<Row>; 2],
    /// SOC rows (α·w) per contact, empty for the octagon.
    soc: [Vec<Row>; 2],
    zero_rows: usize,
    rows: usize,
    a_vals: Vec<f64>,
    b: Vec<f64>,
    components: InternalComponents,
}

impl std::fmt::Debug for ClarabelInternalForce {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClarabelInternalForce")
            .field("rows", &self.rows)
            .field("zero_rows", &self.zero_rows)
            .field("components", &self.components)
            .finish_non_exhaustive()
    }
}

fn row(alpha: [f64; 6], beta: f64) -> Row {
    Row { alpha, beta }
}

impl ClarabelInternalForce {
    /// Builds the solver for the contact model `cfg` (cone model, components, μ, λ, pad sizes, force bounds).
    pub fn new(cfg: &ContactConfig, max_iter: u32, tol: f64) -> Result<Self, ControlError> {
        let mut nonneg: [Vec<Row>; 2] = [Vec::new(), Vec::new()];
        let mut soc: [Vec<Row>; 2] = [Vec::new(), Vec::new()];
        for i in 0..2 {
            let (mu, lam, hz, hy) = (
                cfg.mu[i],
                cfg.lambda[i],
                0.5 * cfg.pad_dz[i],
                0.5 * cfg.pad_dy[i],
            );
            let n = &mut nonneg[i];
            n.push(row([0.0, 0.0, 0.0, 1.0, 0.0, 0.0], -cfg.f_min));
            n.push(row([0.0, 0.0, 0.0, -1.0, 0.0, 0.0], cfg.f_max));
            n.push(row([-1.0, 0.0, 0.0, lam, 0.0, 0.0], 0.0));
            n.push(row([1.0, 0.0, 0.0, lam, 0.0, 0.0], 0.0));
            n.push(row([0.0, -1.0, 0.0, hz, 0.0, 0.0], 0.0));
            n.push(row([0.0, 1.0, 0.0, hz, 0.0, 0.0], 0.0));
            n.push(row([0.0, 0.0, -1.0, hy, 0.0, 0.0], 0.0));
            n.push(row([0.0, 0.0, 1.0, hy, 0.0, 0.0], 0.0));
            match cfg.cone {
                ConeModel::Octagon => {
                    let face = mu * (std::f64::consts::PI / 8.0).cos();
                    for k in 0..8 {
                        let th = k as f64 * std::f64::consts::FRAC_PI_4;
                        n.push(row([0.0, 0.0, 0.0, face, -th.cos(), -th.sin()], 0.0));
                    }
                }
                ConeModel::Exact => {
                    soc[i].push(row([0.0, 0.0, 0.0, mu, 0.0, 0.0], 0.0));
                    soc[i].push(row([0.0, 0.0, 0.0, 0.0, 1.0, 0.0], 0.0));
                    soc[i].push(row([0.0, 0.0, 0.0, 0.0, 0.0, 1.0], 0.0));
                }
            }
        }
        let zero_rows = match cfg.components {
            InternalComponents::All => 0,
            InternalComponents::NormalOnly => 5,
        };
        let n_nonneg = nonneg[0].len() + nonneg[1].len();
        let n_soc = soc[0].len() + soc[1].len();
        let rows = zero_rows + n_nonneg + n_soc;
        let eps = cfg.regularization;
        let p = qp::diagonal(&[eps, eps, eps, 1.0, eps, eps]);
        let a = qp::dense_pattern(rows, 6);
        let mut cones = Vec::new();
        if zero_rows > 0 {
            cones.push(SupportedConeT::ZeroConeT(zero_rows));
        }
        cones.push(SupportedConeT::NonnegativeConeT(n_nonneg));
        if n_soc > 0 {
            cones.push(SupportedConeT::SecondOrderConeT(3));
            cones.push(SupportedConeT::SecondOrderConeT(3));
        }
        let mut me = Self {
            solver: DefaultSolver::new(
                &p,
                &[0.0; 6],
                &a,
                &vec![0.0; rows],
                &cones,
                qp::settings(max_iter, tol),
            )
            .map_err(|e| ControlError::Solver {
                problem: "internal force",
                reason: e.to_string(),
            })?,
            nonneg,
            soc,
            zero_rows,
            rows,
            a_vals: vec![0.0; rows * 6],
            b: vec![0.0; rows],
            components: cfg.components,
        };
        // Load a representative problem so the stored data are meaningful before the first update.
        let nominal = InternalForceProblem::from_grasp(&GraspMaps::new(), &Vector6::zeros());
        me.load(&nominal);
        Ok(me)
    }

    /// Number of constraint rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    fn set_a(&mut self, r: usize, col: usize, v: f64) {
        self.a_vals[col * self.rows + r] = v;
    }

    /// Writes A and b for `p` into the buffers (fixed pattern, dense columns).
    fn load(&mut self, p: &InternalForceProblem) {
        let mut r = 0;
        for j in 0..self.zero_rows {
            // W_r,j = 0 for the five non-normal components (j skips FX).
            let comp = if j < FX { j } else { j + 1 };
            for col in 0..6 {
                self.set_a(r, col, if col == comp { 1.0 } else { 0.0 });
            }
            self.b[r] = 0.0;
            r += 1;
        }
        for i in 0..2 {
            for k in 0..self.nonneg[i].len() {
                let Row { alpha, beta } = self.nonneg[i][k];
                let al = SMatrix::<f64, 1, 6>::from_row_slice(&alpha);
                let coeff = al * p.l[i];
                for col in 0..6 {
                    self.set_a(r, col, -coeff[col]);
                }
                self.b[r] = (al * p.c[i])[0] + beta;
                r += 1;
            }
        }
        for i in 0..2 {
            for k in 0..self.soc[i].len() {
                let Row { alpha, .. } = self.soc[i][k];
                let al = SMatrix::<f64, 1, 6>::from_row_slice(&alpha);
                let coeff = al * p.l[i];
                for col in 0..6 {
                    self.set_a(r, col, -coeff[col]);
                }
                self.b[r] = (al * p.c[i])[0];
                r += 1;
            }
        }
    }

    /// Read-only view of the stored constraint data (A column-major, b), for tests that build a fresh
    /// solver from the same data.
    pub fn data(&self) -> (&[f64], &[f64]) {
        (&self.a_vals, &self.b)
    }
}

impl InternalForceSolver for ClarabelInternalForce {
    fn solve(
        &mut self,
        problem: &InternalForceProblem,
        out: &mut InternalForceSolution,
    ) -> QpReport {
        if !problem.is_finite() {
            out.report = QpReport::bad_data();
            return out.report;
        }
        self.load(problem);
        let updated = self
            .solver
            .update_A(&self.a_vals)
            .and_then(|_| self.solver.update_b(&self.b));
        if updated.is_err() {
            out.report = QpReport {
                status: QpStatus::NumericalError,
                iterations: 0,
            };
            return out.report;
        }
        self.solver.solve();
        let sol = &self.solver.solution;
        let mut status = QpStatus::from_clarabel(sol.status);
        let x = Vector6::from_iterator(sol.x.iter().copied());
        if status.is_ok() && !x.iter().all(|v| v.is_finite()) {
            status = QpStatus::NumericalError;
        }
        let report = QpReport {
            status,
            iterations: sol.iterations,
        };
        out.report = report;
        if status.is_ok() {
            out.w_r = x;
            out.contacts_local = [problem.local_wrench(0, &x), problem.local_wrench(1, &x)];
        }
        report
    }
}

/// Builds a fresh Clarabel solver for exactly the data the given solver holds and solves it once: the
/// reference for "an updated solver equals a fresh one" tests.
pub fn solve_fresh(
    cfg: &ContactConfig,
    problem: &InternalForceProblem,
    max_iter: u32,
    tol: f64,
) -> Result<Vector6<f64>, ControlError> {
    let mut template = ClarabelInternalForce::new(cfg, max_iter, tol)?;
    template.load(problem);
    let (a_vals, b) = template.data();
    let rows = template.rows;
    let a = CscMatrix::new(
        rows,
        6,
        (0..=6).map(|c| c * rows).collect(),
        (0..6).flat_map(|_| 0..rows).collect(),
        a_vals.to_vec(),
    );
    let eps = cfg.regularization;
    let p = qp::diagonal(&[eps, eps, eps, 1.0, eps, eps]);
    let mut cones = Vec::new();
    if template.zero_rows > 0 {
        cones.push(SupportedConeT::ZeroConeT(template.zero_rows));
    }
    cones.push(SupportedConeT::NonnegativeConeT(
        template.nonneg[0].len() + template.nonneg[1].len(),
    ));
    if !template.soc[0].is_empty() {
        cones.push(SupportedConeT::SecondOrderConeT(3));
        cones.push(SupportedConeT::SecondOrderConeT(3));
    }
    let mut s = DefaultSolver::new(&p, &[0.0; 6], &a, b, &cones, qp::settings(max_iter, tol))
        .map_err(|e| ControlError::Solver {
            problem: "internal force (fresh)",
            reason: e.to_string(),
        })?;
    s.solve();
    Ok(Vector6::from_iterator(s.solution.x.iter().copied()))
}
