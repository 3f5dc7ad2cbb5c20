//! Fast path for eq. (9), the optimal internal wrench, without Clarabel on the cyclic path.
//!
//! The data are those of [`crate::internal_force`]: the local wrench of contact i is
//! `w_i = l_i W_r + c_i`, every contact constraint is a linear row `α·w_i + β ≥ 0` or (exact cone) the
//! second-order cone `‖(f_y, f_z)‖ ≤ μ_i f_x`. In the variable x = W_r a linear row is `gᵀx ≤ h` with
//! `g = −l_iᵀα`, `h = α·c_i + β`, and a cone is `‖U_i x + u_i‖ ≤ t_iᵀx + τ_i`.
//!
//! * [`InternalComponents::NormalOnly`] (the paper): x = s e_x, so every constraint is a condition on
//!   one scalar s. A linear row is a half-line; a cone `‖u₀ + u₁ s‖ ≤ t₀ + t₁ s` is the interval where
//!   `(t₀ + t₁s)² − ‖u₀ + u₁s‖² ≥ 0` and `t₀ + t₁s ≥ 0` (roots of a quadratic, computed stably). The
//!   feasible set is the intersection [s_lo, s_hi] and the optimum of ½ s² is the point of it closest
//!   to 0: **closed form**, exact, no iterations.
//! * [`InternalComponents::All`] (6 variables, objective ½ xᵀ diag(ε,ε,ε,1,ε,ε) x): a small SOCP.
//!   **Active set on the exact constraints** first: the constraints of the working set (linear rows
//!   and cones) are held as equalities and Newton's method is applied to the KKT conditions (SQP with
//!   the exact Hessian of the Lagrangian, 6 × 6 range-space systems), from the previous cycle's
//!   optimal working set, point and cone multipliers. At 1 kHz the load changes little between
//!   cycles, so two Newton steps reach the rounding floor. The result is accepted only if it is a
//!   KKT point — every constraint holds to 3e-11 of its scale and every multiplier is ≥ 0 — i.e. the
//!   optimum of the convex problem; otherwise the most violated free constraint is added or the most
//!   negative multiplier dropped, at most 4 times.
//! * If that does not settle (first cycle, or a jump of the load across several constraints), a
//!   **primal log-barrier method** with fixed-size 6 × 6 Newton systems:
//!   `min t·½xᵀPx − Σ log(h − gᵀx) − Σ log((t_iᵀx + τ_i)² − ‖U_i x + u_i‖²)`, damped Newton steps
//!   (full step when the Newton decrement λ < 1/4, the region of quadratic convergence of a
//!   self-concordant function; otherwise Armijo backtracking on the barrier value, always keeping
//!   strict feasibility), t multiplied by 200 after each centering, stopped when the duality-gap
//!   bound ν/t (ν = rows + 2·cones) is below 1e-8 of the objective. The strictly feasible start is
//!   the middle of the squeeze-only interval above (pure squeeze is always a valid internal wrench),
//!   or the barrier's last central point at t = 1000 when it is still strictly feasible. Its
//!   solution names a working set (dual estimate above the slack), which the active-set method then
//!   polishes to a KKT point and keeps for the next cycle.
//!
//! **At f_max and in overload (issue 14): a verdict without Clarabel.** When the methods above find
//! no strictly feasible squeeze-only start (the interval is empty or a single point: the load needs
//! more than `f_max`, or sits exactly at it) or do not settle, the *relaxed* problem — the same
//! problem without the two rows f_x ≤ f_max — is solved by the same active-set / barrier path
//! (without the upper rows the squeeze-only interval is [s_lo, ∞), so a strictly feasible start
//! exists whenever squeezing harder helps at all). Its optimum x_R decides:
//! * x_R satisfies f_x ≤ f_max at both contacts → it is optimal for eq. (9) itself (a relaxation's
//!   optimum that is feasible for the original problem is its optimum): `Solved`.
//! * otherwise the active-set method is run on eq. (9) from x_R with the violated f_max rows added to
//!   the working set; a KKT point it reaches is the optimum (certified, as always): `Solved`.
//! * otherwise `Infeasible`, with the best distribution within f_max as the answer: x_R with its
//!   squeeze lowered until the more loaded pad is at f_max (the other five components keep the
//!   relaxed optimum's load sharing). For grasps with parallel pad normals f_x,i depends on W_r only
//!   through W_r,x, so the relaxation minimizes max_i f_x,i with the objective and the verdict is
//!   exact; for misaligned pads an `Infeasible` that Clarabel would still solve within f_max is
//!   possible in principle (not seen in the agreement tests): the controller then squeezes at f_max,
//!   the safe side. Counted by [`FastInternalForce::infeasible_verdicts`].
//!
//! The relaxed problem keeps its own warm start, and while the load stays beyond f_max the solver
//! goes to it directly, so an overload cycle costs about what a normal one does. When even the
//! relaxed problem has no strictly feasible start or the barrier fails (counted by
//! [`FastInternalForce::fallbacks`]: 0 in every test on recorded and random instances; seen with
//! F/T wrenches garbled by corrupted frames), the solve reports `NumericalError` — the controller
//! holds its last safe command and latches `solver_failed` if it lasts — instead of calling
//! Clarabel on the real-time thread (one allocation and ≈ 50 µs per solve, docs/cycle_time.md);
//! [`FastInternalForce::with_fallback`] restores the embedded [`ClarabelInternalForce`] for
//! offline use.

use nalgebra::{Matrix6, Vector6};

use super::dense::{cholesky_in_place, cholesky_solve};
use crate::config::{ConeModel, ContactConfig, InternalComponents};
use crate::error::ControlError;
use crate::internal_force::{
    ClarabelInternalForce, FX, InternalForceProblem, InternalForceSolution, InternalForceSolver,
};
use crate::qp::{QpReport, QpStatus};

/// Largest number of linear rows per contact (8 force and moment rows + 8 octagon faces).
const MAX_ROWS: usize = 16;
/// Barrier parameter growth per centering.
const MU: f64 = 200.0;
/// Barrier parameter at which the central point is kept for the next cycle's warm start.
const T_WARM: f64 = 1000.0;
/// Stop when the duality-gap bound ν/t is below this fraction of max(1, objective).
const GAP_TOL: f64 = 1e-8;
/// Newton iterations per solve, over all centerings.
const MAX_NEWTON: u32 = 200;
/// Most constraints the active-set step holds as equalities (more than the 6 variables would be a
/// degenerate vertex: the barrier decides those instances).
const MAX_ACTIVE: usize = 6;
/// Newton (SQP) iterations of one active-set solve.
const KKT_NEWTON: u32 = 8;
/// Working-set changes (one constraint added or dropped each) before the barrier takes over.
const MAX_SWAPS: u32 = 4;
/// The Newton step of the active-set solve has converged when ‖dx‖∞ ≤ this · (1 + ‖x‖∞): the
/// next step would be of the order of its square.
const KKT_STEP_TOL: f64 = 1e-9;
/// Accepted rounding in a constraint (relative to its scale) and in a multiplier sign (relative to
/// the largest multiplier).
const KKT_FEAS_TOL: f64 = 3e-11;
const KKT_DUAL_TOL: f64 = 1e-10;

/// One linear functional `α·w + β ≥ 0` of a local wrench w = [m; f].
#[derive(Debug, Clone, Copy, Default)]
struct LocalRow {
    alpha: [f64; 6],
    beta: f64,
}

/// A cone `‖U x + u‖ ≤ tᵀx + τ` in the variable x.
#[derive(Debug, Clone, Copy, Default)]
struct Cone {
    t: Vector6<f64>,
    tau: f64,
    u: [Vector6<f64>; 2],
    u0: [f64; 2],
}

impl Cone {
    #[inline]
    fn eval(&self, x: &Vector6<f64>) -> (f64, [f64; 2]) {
        (
            self.t.dot(x) + self.tau,
            [self.u[0].dot(x) + self.u0[0], self.u[1].dot(x) + self.u0[1]],
        )
    }
}

/// Eq. (9) without Clarabel on the cyclic path; see the module documentation.
#[derive(Debug)]
pub struct FastInternalForce {
    cfg: ContactConfig,
    local: [[LocalRow; MAX_ROWS]; 2],
    n_local: usize,
    p: Vector6<f64>,
    // Data of the current instance.
    g: [Vector6<f64>; 2 * MAX_ROWS],
    h: [f64; 2 * MAX_ROWS],
    m: usize,
    cones: [Cone; 2],
    n_cones: usize,
    warm: Option<Vector6<f64>>,
    /// The last optimal working set, its point and cone multipliers (the active-set warm start).
    kkt_warm: Option<KktPoint>,
    fallback: ClarabelInternalForce,
    use_fallback: bool,
    fallbacks: u64,
    barrier_solves: u64,
    /// Warm start of the relaxed problem (without the f_max rows).
    kkt_warm_relaxed: Option<KktPoint>,
    /// The last verdict was `Infeasible`: go to the relaxed problem first.
    overloaded: bool,
    infeasible_verdicts: u64,
}

/// Slack added to the f_max rows for the relaxed problem (N): far above any squeeze, small enough
/// to keep the barrier's terms well scaled.
const RELAXED_SLACK: f64 = 1e4;

/// A point with its working set: bit j < m is linear row j, bit m + i is cone i.
#[derive(Debug, Clone, Copy)]
struct KktPoint {
    active: u64,
    x: Vector6<f64>,
    nu: [f64; 2],
}

/// What the optimality check of an active-set solution found.
enum Verdict {
    /// Every KKT condition holds: the point is the optimum.
    Optimal,
    /// A held constraint has a negative multiplier: drop constraint j.
    Drop(usize),
    /// A free constraint is violated: add constraint j.
    Add(usize),
}

impl FastInternalForce {
    /// Builds the solver for the contact model `cfg`; `max_iter` and `tol` configure the Clarabel
    /// fallback.
    pub fn new(cfg: &ContactConfig, max_iter: u32, tol: f64) -> Result<Self, ControlError> {
        let fallback = ClarabelInternalForce::new(cfg, max_iter, tol)?;
        let mut local = [[LocalRow::default(); MAX_ROWS]; 2];
        let mut n_local = 0;
        for i in 0..2 {
            let (lam, hz, hy) = (cfg.lambda[i], 0.5 * cfg.pad_dz[i], 0.5 * cfg.pad_dy[i]);
            let mut rows = vec![
                ([0.0, 0.0, 0.0, 1.0, 0.0, 0.0], -cfg.f_min),
                ([0.0, 0.0, 0.0, -1.0, 0.0, 0.0], cfg.f_max),
                ([-1.0, 0.0, 0.0, lam, 0.0, 0.0], 0.0),
                ([1.0, 0.0, 0.0, lam, 0.0, 0.0], 0.0),
                ([0.0, -1.0, 0.0, hz, 0.0, 0.0], 0.0),
                ([0.0, 1.0, 0.0, hz, 0.0, 0.0], 0.0),
                ([0.0, 0.0, -1.0, hy, 0.0, 0.0], 0.0),
                ([0.0, 0.0, 1.0, hy, 0.0, 0.0], 0.0),
            ];
            if cfg.cone == ConeModel::Octagon {
                let face = cfg.mu[i] * (std::f64::consts::PI / 8.0).cos();
                for k in 0..8 {
                    let th = k as f64 * std::f64::consts::FRAC_PI_4;
                    rows.push(([0.0, 0.0, 0.0, face, -th.cos(), -th.sin()], 0.0));
                }
            }
            for (k, (alpha, beta)) in rows.iter().enumerate() {
                local[i][k] = LocalRow {
                    alpha: *alpha,
                    beta: *beta,
                };
            }
            n_local = rows.len();
        }
        let eps = cfg.regularization;
        Ok(Self {
            cfg: cfg.clone(),
            local,
            n_local,
            p: Vector6::new(eps, eps, eps, 1.0, eps, eps),
            g: [Vector6::zeros(); 2 * MAX_ROWS],
            h: [0.0; 2 * MAX_ROWS],
            m: 0,
            cones: [Cone::default(); 2],
            n_cones: 0,
            warm: None,
            kkt_warm: None,
            fallback,
            use_fallback: false,
            fallbacks: 0,
            barrier_solves: 0,
            kkt_warm_relaxed: None,
            overloaded: false,
            infeasible_verdicts: 0,
        })
    }

    /// Number of solves the dense path could not decide since construction (answered by Clarabel
    /// with [`with_fallback`](Self::with_fallback), else reported as `NumericalError`).
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }

    /// Lets Clarabel decide the instances the dense path cannot (off by default: it allocates and
    /// takes ≈ 50 µs, which the real-time thread must not).
    pub fn with_fallback(mut self, on: bool) -> Self {
        self.use_fallback = on;
        self
    }

    /// Number of solves since construction whose verdict was `Infeasible` (the load needs more than
    /// f_max; see the module documentation).
    pub fn infeasible_verdicts(&self) -> u64 {
        self.infeasible_verdicts
    }

    /// Number of [`InternalComponents::All`] solves since construction that the warm active set
    /// (and its few working-set changes) did not settle, so that the log-barrier method ran.
    pub fn barrier_solves(&self) -> u64 {
        self.barrier_solves
    }

    /// Writes the rows and cones of `pr` in the variable x = W_r.
    fn load(&mut self, pr: &InternalForceProblem) {
        let mut r = 0;
        for i in 0..2 {
            for k in 0..self.n_local {
                let LocalRow { alpha, beta } = self.local[i][k];
                // g = −lᵀα over the (at most three) non-zero entries of α.
                let mut g = Vector6::zeros();
                let mut h = beta;
                for (j, &a) in alpha.iter().enumerate() {
                    if a != 0.0 {
                        g.axpy(-a, &pr.l[i].row(j).transpose(), 1.0);
                        h += a * pr.c[i][j];
                    }
                }
                self.g[r] = g;
                self.h[r] = h;
                r += 1;
            }
        }
        self.m = r;
        self.n_cones = 0;
        if self.cfg.cone == ConeModel::Exact {
            for i in 0..2 {
                let mu = self.cfg.mu[i];
                let l = &pr.l[i];
                self.cones[i] = Cone {
                    t: l.row(FX).transpose() * mu,
                    tau: mu * pr.c[i][FX],
                    u: [l.row(4).transpose(), l.row(5).transpose()],
                    u0: [pr.c[i][4], pr.c[i][5]],
                };
            }
            self.n_cones = 2;
        }
    }

    /// The squeeze-only feasible interval [s_lo, s_hi] of x = s e_x, or None if it is empty.
    fn squeeze_interval(&self) -> Option<(f64, f64)> {
        let mut lo = f64::NEG_INFINITY;
        let mut hi = f64::INFINITY;
        for r in 0..self.m {
            let (a, b) = (self.g[r][FX], self.h[r]);
            let scale = self.g[r].amax();
            if a.abs() <= 1e-14 * scale.max(1e-300) || a == 0.0 {
                if b < -1e-12 * (1.0 + b.abs()) {
                    return None;
                }
            } else if a > 0.0 {
                hi = hi.min(b / a);
            } else {
                lo = lo.max(b / a);
            }
        }
        for c in &self.cones[..self.n_cones] {
            let (clo, chi) = cone_interval(c.tau, c.t[FX], c.u0, [c.u[0][FX], c.u[1][FX]])?;
            lo = lo.max(clo);
            hi = hi.min(chi);
        }
        (lo <= hi + 1e-9 * (1.0 + lo.abs())).then_some((lo, hi.max(lo)))
    }

    /// Smallest slack over all barrier terms at x (> 0 iff strictly feasible).
    fn strictly_feasible(&self, x: &Vector6<f64>) -> bool {
        for r in 0..self.m {
            let slack = self.h[r] - self.g[r].dot(x);
            if slack.is_nan() || slack <= 0.0 {
                return false;
            }
        }
        for c in &self.cones[..self.n_cones] {
            let (t, u) = c.eval(x);
            let q = t * t - u[0] * u[0] - u[1] * u[1];
            if t.is_nan() || q.is_nan() || t <= 0.0 || q <= 0.0 {
                return false;
            }
        }
        true
    }

    /// Gradient and Hessian of `t f0 + φ` at x.
    fn derivatives(&self, x: &Vector6<f64>, t: f64) -> (Vector6<f64>, Matrix6<f64>) {
        let mut grad = self.p.component_mul(x) * t;
        let mut hess = Matrix6::from_diagonal(&(self.p * t));
        for r in 0..self.m {
            let g = &self.g[r];
            let inv = 1.0 / (self.h[r] - g.dot(x));
            grad.axpy(inv, g, 1.0);
            hess.ger(inv * inv, g, g, 1.0);
        }
        for c in &self.cones[..self.n_cones] {
            let (tv, u) = c.eval(x);
            let q = tv * tv - u[0] * u[0] - u[1] * u[1];
            // ∇q = 2 t ∇t − 2 Σ u_j ∇u_j,  ∇²q = 2 ∇t∇tᵀ − 2 Σ ∇u_j∇u_jᵀ.
            let dq = c.t * (2.0 * tv) - c.u[0] * (2.0 * u[0]) - c.u[1] * (2.0 * u[1]);
            let iq = 1.0 / q;
            grad.axpy(-iq, &dq, 1.0);
            hess.ger(iq * iq, &dq, &dq, 1.0);
            hess.ger(-2.0 * iq, &c.t, &c.t, 1.0);
            hess.ger(2.0 * iq, &c.u[0], &c.u[0], 1.0);
            hess.ger(2.0 * iq, &c.u[1], &c.u[1], 1.0);
        }
        (grad, hess)
    }

    /// `F(x + α dx) − F(x)` for `F = t f0 + φ`, computed as a difference (quadratic increment and
    /// logarithms of slack ratios) so that it stays accurate when t f0 is large; None if x + α dx is
    /// not strictly feasible. The ratios are multiplied and their product's logarithm taken once
    /// (rescaled before it could under- or overflow): `ln` dominates the cost otherwise.
    fn barrier_change(
        &self,
        x: &Vector6<f64>,
        dx: &Vector6<f64>,
        alpha: f64,
        t: f64,
    ) -> Option<f64> {
        let pdx = self.p.component_mul(dx);
        let mut v = t * (alpha * x.dot(&pdx) + 0.5 * alpha * alpha * dx.dot(&pdx));
        let y = x + dx * alpha;
        let mut prod = 1.0_f64;
        let mut logs = 0.0;
        let mut push = |ratio: f64| {
            prod *= ratio;
            if !(1e-100..=1e100).contains(&prod) {
                logs += prod.ln();
                prod = 1.0;
            }
        };
        for r in 0..self.m {
            let before = self.h[r] - self.g[r].dot(x);
            let after = before - alpha * self.g[r].dot(dx);
            if after.is_nan() || after <= 0.0 {
                return None;
            }
            push(after / before);
        }
        for c in &self.cones[..self.n_cones] {
            let (ty, uy) = c.eval(&y);
            let qy = ty * ty - uy[0] * uy[0] - uy[1] * uy[1];
            if ty.is_nan() || qy.is_nan() || ty <= 0.0 || qy <= 0.0 {
                return None;
            }
            let (tx, ux) = c.eval(x);
            push(qy / (tx * tx - ux[0] * ux[0] - ux[1] * ux[1]));
        }
        v -= logs + prod.ln();
        Some(v)
    }

    fn objective(&self, x: &Vector6<f64>) -> f64 {
        0.5 * x.dot(&self.p.component_mul(x))
    }

    /// Constraint j at x as `(c, scale)`, with c ≤ 0 when it holds: `gᵀx − h` for a linear row,
    /// `‖U x + u‖ − (tᵀx + τ)` for a cone (the cone also needs tᵀx + τ ≥ 0, checked separately).
    #[inline]
    fn constraint(&self, j: usize, x: &Vector6<f64>) -> (f64, f64) {
        if j < self.m {
            let gx = self.g[j].dot(x);
            (gx - self.h[j], 1.0 + gx.abs() + self.h[j].abs())
        } else {
            let (t, u) = self.cones[j - self.m].eval(x);
            let nr = (u[0] * u[0] + u[1] * u[1]).sqrt();
            (nr - t, 1.0 + nr + t.abs())
        }
    }

    /// Eq. (9) with the constraints of the working set `active` held as equalities, by Newton's
    /// method on the KKT conditions (SQP with the exact Hessian of the Lagrangian), from x with cone
    /// multipliers ν. Each step solves `min ½dxᵀH dx + (Px)ᵀdx` s.t. `aⱼᵀdx = −cⱼ` by the range
    /// space: `S μ = c − A H⁻¹Px`, `S = A H⁻¹Aᵀ`, `dx = −H⁻¹(Px + Aᵀμ)`; a held cone contributes
    /// `aᵢ = Uᵢᵀn − tᵢ` (n the unit tangential direction) and `(νᵢ/‖r‖) wwᵀ` with `w = Uᵢᵀn⊥` to H.
    /// Linear rows alone are solved by one step. The result is moved back onto the held constraints
    /// when rounding left it off them (`restore_held`). Returns the point, the multipliers of the
    /// held constraints (in `idx` order), their number and the iterations, or the iterations spent
    /// when the system is singular (dependent constraints, a cone at its apex) or Newton does not
    /// converge.
    #[allow(clippy::type_complexity)]
    fn kkt_newton(
        &self,
        active: u64,
        start: &KktPoint,
    ) -> Result<(KktPoint, [f64; MAX_ACTIVE], [usize; MAX_ACTIVE], usize, u32), u32> {
        let n_all = self.m + self.n_cones;
        let mut idx = [0usize; MAX_ACTIVE];
        let mut k = 0;
        for j in 0..n_all {
            if active & (1 << j) != 0 {
                if k == MAX_ACTIVE {
                    return Err(0);
                }
                idx[k] = j;
                k += 1;
            }
        }
        let has_cone = idx[..k].iter().any(|&j| j >= self.m);
        let mut x = start.x;
        let mut nu = start.nu;
        let mut mult = [0.0; MAX_ACTIVE];
        let mut was_small = false;
        for it in 1..=KKT_NEWTON {
            let mut hess = Matrix6::from_diagonal(&self.p);
            let mut a = [Vector6::zeros(); MAX_ACTIVE];
            let mut c = [0.0; MAX_ACTIVE];
            for (q, &j) in idx[..k].iter().enumerate() {
                if j < self.m {
                    a[q] = self.g[j];
                    c[q] = self.g[j].dot(&x) - self.h[j];
                } else {
                    let ci = j - self.m;
                    let cone = &self.cones[ci];
                    let (t, u) = cone.eval(&x);
                    let nr = (u[0] * u[0] + u[1] * u[1]).sqrt();
                    if nr.is_nan() || nr <= 1e-12 * (1.0 + t.abs()) || t <= 0.0 {
                        return Err(it);
                    }
                    let (n0, n1) = (u[0] / nr, u[1] / nr);
                    a[q] = cone.u[0] * n0 + cone.u[1] * n1 - cone.t;
                    c[q] = nr - t;
                    let w = cone.u[1] * n0 - cone.u[0] * n1;
                    hess.ger(nu[ci].max(0.0) / nr, &w, &w, 1.0);
                }
            }
            // Cholesky of H, then Y = H⁻¹Aᵀ and H⁻¹Px (fixed-size kernels of `dense`).
            if !cholesky_in_place(&mut hess, 6) {
                return Err(it);
            }
            let grad = self.p.component_mul(&x);
            let mut hg = grad;
            cholesky_solve(&hess, 6, &mut hg);
            let mut y = [Vector6::zeros(); MAX_ACTIVE];
            let mut s = Matrix6::zeros();
            let mut mu = Vector6::zeros();
            for q in 0..k {
                y[q] = a[q];
                cholesky_solve(&hess, 6, &mut y[q]);
                mu[q] = c[q] - a[q].dot(&hg);
            }
            let mut smax = 0.0_f64;
            for q in 0..k {
                for r in 0..=q {
                    s[(q, r)] = a[q].dot(&y[r]);
                }
                smax = smax.max(s[(q, q)]);
            }
            // S μ = c − A H⁻¹Px on the leading k × k block; nearly dependent held constraints
            // (a pivot lost against the largest diagonal) leave the multipliers undetermined.
            if !cholesky_in_place(&mut s, k)
                || (0..k).any(|q| s[(q, q)] * s[(q, q)] <= 1e-12 * smax)
            {
                return Err(it);
            }
            cholesky_solve(&s, k, &mut mu);
            let mut dx = -hg;
            for q in 0..k {
                dx.axpy(-mu[q], &y[q], 1.0);
                mult[q] = mu[q];
                if idx[q] >= self.m {
                    nu[idx[q] - self.m] = mu[q];
                }
            }
            x += dx;
            if !x.iter().all(|v| v.is_finite()) {
                return Err(it);
            }
            // Converged: linear rows alone are solved by the first step; with a cone, the step is
            // small (so the multipliers are those of the solution) and the held cones hold to
            // rounding at the new point (their residual is quadratic in dx), or two small steps
            // came in a row (the rounding floor).
            let small = dx.amax() <= KKT_STEP_TOL * (1.0 + x.amax());
            let done = !has_cone
                || (small
                    && (was_small || self.held_residual(&idx[..k], &x) <= 0.1 * KKT_FEAS_TOL));
            was_small = small;
            if done {
                self.restore_held(&idx[..k], &mut x);
                let p = KktPoint { active, x, nu };
                return Ok((p, mult, idx, k, it));
            }
        }
        Err(KKT_NEWTON)
    }

    /// Largest relative residual |c_j| / scale_j of the held constraints `idx` at x.
    fn held_residual(&self, idx: &[usize], x: &Vector6<f64>) -> f64 {
        idx.iter().fold(0.0, |m, &j| {
            let (c, scale) = self.constraint(j, x);
            m.max(c.abs() / scale)
        })
    }

    /// Moves x onto the held constraints by the smallest (Euclidean) correction
    /// `δ = −Aᵀ(AAᵀ)⁻¹c` when rounding left them off by more than a tenth of the accepted
    /// tolerance. The Newton step forms its point from terms of size |μ|/ε (the non-normal
    /// components have only the ε-curvature), so with large multipliers it is accurate only to
    /// ~1e-10; this correction is well conditioned and changes the objective at second order.
    fn restore_held(&self, idx: &[usize], x: &mut Vector6<f64>) {
        if self.held_residual(idx, x) <= 0.1 * KKT_FEAS_TOL {
            return;
        }
        let k = idx.len();
        let mut a = [Vector6::zeros(); MAX_ACTIVE];
        let mut c = Vector6::zeros();
        for (q, &j) in idx.iter().enumerate() {
            if j < self.m {
                a[q] = self.g[j];
            } else {
                let cone = &self.cones[j - self.m];
                let (_, u) = cone.eval(x);
                let nr = (u[0] * u[0] + u[1] * u[1]).sqrt();
                a[q] = cone.u[0] * (u[0] / nr) + cone.u[1] * (u[1] / nr) - cone.t;
            }
            c[q] = self.constraint(j, x).0;
        }
        let mut gram = Matrix6::identity();
        for q in 0..k {
            for r in 0..=q {
                let v = a[q].dot(&a[r]);
                gram[(q, r)] = v;
                gram[(r, q)] = v;
            }
        }
        if let Some(chol) = gram.cholesky() {
            let lam = chol.solve(&c);
            for q in 0..k {
                x.axpy(-lam[q], &a[q], 1.0);
            }
        }
    }

    /// Optimality check of an active-set solution: every constraint holds (to rounding), every
    /// multiplier of a held constraint is ≥ 0. Otherwise the most violated free constraint is to
    /// be added, or the held one with the most negative multiplier dropped; None when a *held*
    /// constraint is off its equality (Newton did not really converge) or a value is not finite.
    fn verdict(
        &self,
        p: &KktPoint,
        mult: &[f64; MAX_ACTIVE],
        idx: &[usize; MAX_ACTIVE],
        k: usize,
    ) -> Option<Verdict> {
        let x = p.x;
        let mut worst = (0.0, usize::MAX);
        let mut finite = true;
        // A held constraint off its equality (either side): Newton did not really converge.
        let mut held_off = false;
        for j in 0..self.m {
            let gx = dot6(&self.g[j], &x);
            let c = gx - self.h[j];
            finite &= c.is_finite();
            let v = c / (1.0 + gx.abs() + self.h[j].abs());
            held_off |= p.active & (1 << j) != 0 && v.abs() > KKT_FEAS_TOL;
            if v > KKT_FEAS_TOL && v > worst.0 {
                worst = (v, j);
            }
        }
        for (i, cone) in self.cones[..self.n_cones].iter().enumerate() {
            let (t, u) = cone.eval(&x);
            let nr = (u[0] * u[0] + u[1] * u[1]).sqrt();
            finite &= nr.is_finite() && t.is_finite();
            let v = if t <= 0.0 {
                1.0
            } else {
                (nr - t) / (1.0 + nr + t)
            };
            held_off |= p.active & (1 << (self.m + i)) != 0 && v.abs() > KKT_FEAS_TOL;
            if v > KKT_FEAS_TOL && v > worst.0 {
                worst = (v, self.m + i);
            }
        }
        if !finite || held_off {
            return None;
        }
        if worst.1 != usize::MAX {
            return Some(Verdict::Add(worst.1));
        }
        let big = mult[..k].iter().fold(1.0_f64, |m, v| m.max(v.abs()));
        let mut most = (-KKT_DUAL_TOL * big, usize::MAX);
        for q in 0..k {
            if mult[q] < most.0 {
                most = (mult[q], idx[q]);
            }
        }
        Some(if most.1 == usize::MAX {
            Verdict::Optimal
        } else {
            Verdict::Drop(most.1)
        })
    }

    /// Active-set method on the exact constraints from a working set and point: solve with the set
    /// held (`kkt_newton`), check optimality, and add / drop one constraint at a time, at most
    /// `MAX_SWAPS` times. Returns the optimum (a KKT point: exact up to rounding) and the Newton
    /// iterations, or the iterations spent when it did not settle.
    fn active_set(&self, start: KktPoint) -> Result<(KktPoint, u32), u32> {
        let mut p = start;
        let mut iterations = 0;
        for _ in 0..=MAX_SWAPS {
            let (q, mult, idx, k, it) = match self.kkt_newton(p.active, &p) {
                Ok(r) => r,
                Err(it) => return Err(iterations + it),
            };
            iterations += it;
            match self.verdict(&q, &mult, &idx, k) {
                Some(Verdict::Optimal) => return Ok((q, iterations)),
                Some(Verdict::Add(j)) => {
                    p = KktPoint {
                        active: q.active | (1 << j),
                        ..q
                    };
                }
                Some(Verdict::Drop(j)) => {
                    p = KktPoint {
                        active: q.active & !(1 << j),
                        ..q
                    };
                    if j >= self.m {
                        p.nu[j - self.m] = 0.0;
                    }
                }
                None => return Err(iterations),
            }
        }
        Err(iterations)
    }

    /// The working set suggested by a barrier solution at parameter t: the constraints whose dual
    /// estimate (1/(t·slack) for a row, 2T/(t·q) for a cone) exceeds their slack, with the cone
    /// multiplier estimates.
    fn identify(&self, x: &Vector6<f64>, t: f64) -> KktPoint {
        let mut active = 0u64;
        let mut nu = [0.0; 2];
        for j in 0..self.m {
            let slack = self.h[j] - self.g[j].dot(x);
            if slack * slack * t <= 1.0 {
                active |= 1 << j;
            }
        }
        for (i, cone) in self.cones[..self.n_cones].iter().enumerate() {
            let (tv, u) = cone.eval(x);
            let nr = (u[0] * u[0] + u[1] * u[1]).sqrt();
            let q = tv * tv - nr * nr;
            let est = 2.0 * tv / (t * q);
            if tv - nr <= est {
                active |= 1 << (self.m + i);
                nu[i] = est;
            }
        }
        KktPoint { active, x: *x, nu }
    }

    /// The barrier method from the strictly feasible x at barrier parameter t (damped Newton with
    /// backtracking); returns the status, the Newton steps, the point and the final t.
    fn barrier(&mut self, mut x: Vector6<f64>, mut t: f64) -> (QpStatus, u32, Vector6<f64>, f64) {
        let nu = (self.m + 2 * self.n_cones) as f64;
        let mut newton = 0;
        let mut stored_warm = false;
        loop {
            // Centering by damped Newton.
            let mut prev_lambda2 = f64::INFINITY;
            let mut steps = 0;
            // Intermediate centerings only need to be approximate (λ² < 0.01: well inside the
            // region where the next t-update converges fast); the last one is done to 1e-9.
            let last = nu / t <= GAP_TOL * self.objective(&x).max(1.0);
            let tol = if last { 1e-9 } else { 1e-2 };
            loop {
                if newton >= MAX_NEWTON {
                    return (QpStatus::MaxIterations, newton, x, t);
                }
                newton += 1;
                let (grad, hess) = self.derivatives(&x, t);
                let Some(chol) = hess.cholesky() else {
                    return (QpStatus::NumericalError, newton, x, t);
                };
                let dx = -chol.solve(&grad);
                let lambda2 = -grad.dot(&dx);
                if !lambda2.is_finite() {
                    return (QpStatus::NumericalError, newton, x, t);
                }
                let lambda = lambda2.max(0.0).sqrt();
                // Inside the region of quadratic convergence take the full step; outside, backtrack
                // on the barrier function (Armijo) from the full step.
                let mut alpha = 1.0;
                let mut trial = x + dx;
                let mut halvings = 0;
                loop {
                    let ok = if lambda < 0.25 {
                        self.strictly_feasible(&trial)
                    } else {
                        self.barrier_change(&x, &dx, alpha, t)
                            .is_some_and(|d| d <= -0.01 * alpha * lambda2)
                    };
                    if ok {
                        break;
                    }
                    halvings += 1;
                    if halvings > 30 {
                        // The damped step 1/(1 + λ) of a self-concordant function always decreases
                        // it and stays feasible; use it if the line search is lost in rounding.
                        alpha = 1.0 / (1.0 + lambda);
                        trial = x + dx * alpha;
                        if !self.strictly_feasible(&trial) {
                            return (QpStatus::NumericalError, newton, x, t);
                        }
                        break;
                    }
                    alpha *= 0.5;
                    trial = x + dx * alpha;
                }
                x = trial;
                // Centered: λ²/2 bounds the distance to the central point in barrier units. At large t
                // rounding floors λ² (near 1e-11, sometimes far higher when a cone is nearly
                // active), so stop at 1e-9, or when it stops decreasing, or after 30 steps.
                steps += 1;
                if lambda2 < tol || (lambda2 < 1e-3 && lambda2 > 0.5 * prev_lambda2) || steps >= 30
                {
                    break;
                }
                prev_lambda2 = lambda2;
            }
            if !stored_warm && t >= T_WARM {
                self.warm = Some(x);
                stored_warm = true;
            }
            if nu / t <= GAP_TOL * self.objective(&x).max(1.0) {
                return (QpStatus::Solved, newton, x, t);
            }
            t *= MU;
        }
    }
}

impl FastInternalForce {
    /// Eq. (9) in [`InternalComponents::All`] mode. First the active-set method from the previous
    /// cycle's optimal working set and point (at 1 kHz the set rarely changes, and Newton from the
    /// previous optimum converges in two or three steps); if it does not settle, the barrier method
    /// (warm, then cold from the squeeze-only point), whose result is then polished by the
    /// active-set method on the working set it identifies. The barrier's own result is kept when
    /// the polish fails. None when there is no strictly feasible start or the barrier fails.
    fn solve_all(&mut self) -> Option<(QpStatus, u32, Vector6<f64>)> {
        let mut used = 0;
        if let Some(start) = self.kkt_warm {
            match self.active_set(start) {
                Ok((p, it)) => {
                    self.kkt_warm = Some(p);
                    return Some((QpStatus::Solved, it, p.x));
                }
                Err(it) => used += it,
            }
        }
        self.barrier_solves += 1;
        // The barrier's warm point is from the last cycle the barrier ran: possibly long ago.
        let warm = self.warm.filter(|w| self.strictly_feasible(w));
        self.warm = None;
        let mut r = warm.map(|w| self.barrier(w, T_WARM));
        if !r.is_some_and(|r| r.0.is_ok()) {
            // After a jump in the load the previous central point can sit next to the new boundary
            // and stall: start cold from the squeeze-only point.
            used += r.map_or(0, |r| r.1);
            let cold = match self.squeeze_interval() {
                Some((lo, hi)) if hi - lo > 1e-9 * (1.0 + lo.abs()) => {
                    let s = lo + 0.5 * (hi - lo).min(2.0 * (1.0 + lo.abs()));
                    let x = Vector6::new(0.0, 0.0, 0.0, s, 0.0, 0.0);
                    let nu = (self.m + 2 * self.n_cones) as f64;
                    self.strictly_feasible(&x)
                        .then(|| (x, nu / self.objective(&x).max(1e-6)))
                }
                _ => None,
            };
            r = cold.map(|(x, t)| self.barrier(x, t));
        }
        let (status, it, x, t) = r.filter(|r| r.0.is_ok())?;
        used += it;
        match self.active_set(self.identify(&x, t)) {
            Ok((p, it)) => {
                self.kkt_warm = Some(p);
                Some((QpStatus::Solved, used + it, p.x))
            }
            Err(it) => {
                self.kkt_warm = None;
                Some((status, used + it, x))
            }
        }
    }
}

impl FastInternalForce {
    /// Indices of the two f_x ≤ f_max rows in the loaded rows.
    fn fmax_rows(&self) -> [usize; 2] {
        [1, self.n_local + 1]
    }

    /// The verdict at f_max and in overload (module documentation): the relaxed problem without
    /// the f_max rows, then `Solved` if its optimum (or the active set from it) is a KKT point of
    /// eq. (9), else `Infeasible` with the best distribution within f_max. None only if even the
    /// relaxed problem has no strictly feasible start.
    fn solve_saturated(
        &mut self,
        pr: &InternalForceProblem,
    ) -> Option<(QpStatus, u32, Vector6<f64>)> {
        let rows = self.fmax_rows();
        for &r in &rows {
            self.h[r] += RELAXED_SLACK;
        }
        std::mem::swap(&mut self.kkt_warm, &mut self.kkt_warm_relaxed);
        let relaxed = self.solve_all();
        std::mem::swap(&mut self.kkt_warm, &mut self.kkt_warm_relaxed);
        for &r in &rows {
            self.h[r] -= RELAXED_SLACK;
        }
        let (_, mut it, x) = relaxed?;
        let mut violated = 0u64;
        for &r in &rows {
            let (c, scale) = self.constraint(r, &x);
            if c > KKT_FEAS_TOL * scale {
                violated |= 1 << r;
            }
        }
        if violated == 0 {
            // The relaxation's optimum is feasible: optimal for eq. (9). Its working set (no
            // f_max row in it) is a warm start for the original problem too.
            self.kkt_warm = self.kkt_warm_relaxed;
            self.overloaded = false;
            return Some((QpStatus::Solved, it, x));
        }
        // A KKT point of eq. (9) with the violated f_max rows held, if there is one.
        let start = KktPoint {
            active: self.kkt_warm_relaxed.map_or(0, |p| p.active) | violated,
            x,
            nu: self.kkt_warm_relaxed.map_or([0.0; 2], |p| p.nu),
        };
        match self.active_set(start) {
            Ok((p, n)) => {
                self.kkt_warm = Some(p);
                self.overloaded = false;
                Some((QpStatus::Solved, it + n, p.x))
            }
            Err(n) => {
                it += n;
                self.kkt_warm = None;
                self.overloaded = true;
                self.infeasible_verdicts += 1;
                // Best distribution within f_max: lower the squeeze until the more loaded pad
                // is at f_max (∂f_x,i/∂W_r,x = l_i[(FX, FX)] > 0 for facing pads).
                let mut best = x;
                let mut shift = 0.0_f64;
                for i in 0..2 {
                    let fx = pr.local_wrench(i, &x)[FX];
                    let k = pr.l[i][(FX, FX)];
                    if k > 1e-9 {
                        shift = shift.max((fx - self.cfg.f_max) / k);
                    }
                }
                best[FX] -= shift;
                Some((QpStatus::Infeasible, it, best))
            }
        }
    }
}

/// `aᵀb` for 6-vectors, written out (nalgebra's generic `dot` is several times slower here).
#[inline(always)]
fn dot6(a: &Vector6<f64>, b: &Vector6<f64>) -> f64 {
    (a[0] * b[0] + a[1] * b[1]) + (a[2] * b[2] + a[3] * b[3]) + (a[4] * b[4] + a[5] * b[5])
}

/// The interval of s where `‖u₀ + u₁ s‖ ≤ t₀ + t₁ s`, or None if empty. Bounds may be infinite.
fn cone_interval(t0: f64, t1: f64, u0: [f64; 2], u1: [f64; 2]) -> Option<(f64, f64)> {
    let a = t1 * t1 - u1[0] * u1[0] - u1[1] * u1[1];
    let b = 2.0 * (t0 * t1 - u0[0] * u1[0] - u0[1] * u1[1]);
    let c = t0 * t0 - u0[0] * u0[0] - u0[1] * u0[1];
    let scale = t1 * t1 + u1[0] * u1[0] + u1[1] * u1[1];
    // t₀ + t₁ s ≥ 0.
    let (mut lo, mut hi) = half_line(t1, t0)?;
    if a.abs() <= 1e-12 * scale {
        // q(s) = b s + c ≥ 0.
        let (l2, h2) = half_line(b, c)?;
        lo = lo.max(l2);
        hi = hi.min(h2);
        return (lo <= hi).then_some((lo, hi));
    }
    let disc = b * b - 4.0 * a * c;
    if a < 0.0 && disc < 0.0 {
        return None;
    }
    let sq = disc.max(0.0).sqrt();
    let qq = -0.5 * (b + if b >= 0.0 { sq } else { -sq });
    let (r1, r2) = if qq == 0.0 {
        (0.0, 0.0)
    } else {
        let (x1, x2) = (qq / a, c / qq);
        (x1.min(x2), x1.max(x2))
    };
    if a > 0.0 {
        // q ≥ 0 outside [r1, r2]; the t ≥ 0 branch is the one on the side of growing t.
        if t1 > 0.0 {
            lo = lo.max(r2);
        } else {
            hi = hi.min(r1);
        }
    } else {
        lo = lo.max(r1);
        hi = hi.min(r2);
        if t0 + t1 * 0.5 * (r1 + r2) < 0.0 {
            return None;
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// The set `{s : k s + d ≥ 0}` as an interval, or None if empty.
fn half_line(k: f64, d: f64) -> Option<(f64, f64)> {
    if k > 0.0 {
        Some((-d / k, f64::INFINITY))
    } else if k < 0.0 {
        Some((f64::NEG_INFINITY, -d / k))
    } else if d >= 0.0 {
        Some((f64::NEG_INFINITY, f64::INFINITY))
    } else {
        None
    }
}

impl InternalForceSolver for FastInternalForce {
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
        let result = match self.cfg.components {
            InternalComponents::NormalOnly => match self.squeeze_interval() {
                Some((lo, hi)) => {
                    let s = 0.0_f64.clamp(lo, hi);
                    Some((
                        QpStatus::Solved,
                        0,
                        Vector6::new(0.0, 0.0, 0.0, s, 0.0, 0.0),
                    ))
                }
                // Closed form: the squeeze-only interval is empty, so no squeeze within f_max
                // satisfies every constraint. The answer is the largest squeeze within f_max (the
                // more loaded pad at f_max).
                None => {
                    self.infeasible_verdicts += 1;
                    let mut s = self.cfg.f_max;
                    for i in 0..2 {
                        let k = problem.l[i][(FX, FX)];
                        if k > 1e-9 {
                            s = s.min((self.cfg.f_max - problem.c[i][FX]) / k);
                        }
                    }
                    Some((
                        QpStatus::Infeasible,
                        0,
                        Vector6::new(0.0, 0.0, 0.0, s, 0.0, 0.0),
                    ))
                }
            },
            InternalComponents::All => {
                let direct = if self.overloaded {
                    None
                } else {
                    self.solve_all()
                };
                match direct {
                    Some(r) => Some(r),
                    None => self.solve_saturated(problem),
                }
            }
        };
        let result = result.filter(|r| r.0.is_ok() || r.0 == QpStatus::Infeasible);
        let Some((status, iterations, x)) = result else {
            // No strictly feasible start, or the barrier failed: undecided (module docs).
            self.warm = None;
            self.kkt_warm = None;
            self.kkt_warm_relaxed = None;
            self.overloaded = false;
            self.fallbacks += 1;
            if self.use_fallback {
                return self.fallback.solve(problem, out);
            }
            out.report = QpReport {
                status: QpStatus::NumericalError,
                iterations: 0,
            };
            return out.report;
        };
        let report = QpReport { status, iterations };
        out.report = report;
        out.w_r = x;
        out.contacts_local = [problem.local_wrench(0, &x), problem.local_wrench(1, &x)];
        out.max_violation =
            crate::internal_force::constraint_violation(&self.cfg, 0, &out.contacts_local[0]).max(
                crate::internal_force::constraint_violation(&self.cfg, 1, &out.contacts_local[1]),
            );
        report
    }
}
