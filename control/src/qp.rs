//! Shared pieces of the Clarabel-based solvers: status reporting, settings, fixed sparsity patterns.
//!
//! Every solver in this crate is built once with an explicit sparsity pattern (structural zeros are
//! stored, `CscMatrix::new` never drops them), presolve and equilibration off, and updated in place each
//! cycle with `update_P/q/A/b` (REFERENCE.md §5). Equilibration is off so that a solver updated in place
//! and a freshly built one run the same iterations on the same data (tested), and because the problems
//! are already well scaled (joint velocities ~1 rad/s, forces ~10 N).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, SolverStatus};

/// Outcome of one solve, copied into the diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum QpStatus {
    /// Not solved this cycle (phase does not need it, or a previous stage failed).
    #[default]
    NotRun,
    /// Solved to the requested tolerance.
    Solved,
    /// Solved to reduced accuracy (accepted; the result is re-clamped to the bounds).
    AlmostSolved,
    /// Primal (or dual) infeasible.
    Infeasible,
    /// Iteration limit reached.
    MaxIterations,
    /// Numerical error, insufficient progress, or a non-finite solution.
    NumericalError,
    /// The problem data were not finite; the solver was not called.
    BadData,
}

impl QpStatus {
    /// True if the solution may be used.
    pub fn is_ok(self) -> bool {
        matches!(self, Self::Solved | Self::AlmostSolved)
    }

    pub(crate) fn from_clarabel(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => Self::Solved,
            SolverStatus::AlmostSolved => Self::AlmostSolved,
            SolverStatus::PrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::AlmostDualInfeasible => Self::Infeasible,
            SolverStatus::MaxIterations | SolverStatus::MaxTime => Self::MaxIterations,
            SolverStatus::Unsolved => Self::NotRun,
            _ => Self::NumericalError,
        }
    }
}

/// Status and iteration count of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct QpReport {
    /// Final status.
    pub status: QpStatus,
    /// Interior-point (or active-set) iterations.
    pub iterations: u32,
}

impl QpReport {
    /// A report for data rejected before the solver.
    pub fn bad_data() -> Self {
        Self {
            status: QpStatus::BadData,
            iterations: 0,
        }
    }
}

/// Solver settings used throughout: quiet, presolve and equilibration off, bounded iterations.
pub(crate) fn settings(max_iter: u32, tol: f64) -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        presolve_enable: false,
        equilibrate_enable: false,
        input_sparse_dropzeros: false,
        max_iter,
        tol_gap_abs: tol,
        tol_gap_rel: tol,
        tol_feas: tol,
        tol_ktratio: tol.max(1e-8) * 100.0,
        ..DefaultSettings::default()
    }
}

/// A dense `rows × cols` CSC pattern (every entry structural), values zero.
pub(crate) fn dense_pattern(rows: usize, cols: usize) -> CscMatrix<f64> {
    let colptr = (0..=cols).map(|c| c * rows).collect();
    let rowval = (0..cols).flat_map(|_| 0..rows).collect();
    CscMatrix::new(rows, cols, colptr, rowval, vec![0.0; rows * cols])
}

/// The upper triangle (diagonal included) of a dense `n × n` matrix as a CSC pattern, values zero.
/// The value of (r, c), r ≤ c, is at index c(c+1)/2 + r.
pub(crate) fn upper_pattern(n: usize) -> CscMatrix<f64> {
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::new();
    colptr.push(0);
    for c in 0..n {
        rowval.extend(0..=c);
        colptr.push(rowval.len());
    }
    let nnz = rowval.len();
    CscMatrix::new(n, n, colptr, rowval, vec![0.0; nnz])
}

/// Diagonal `n × n` pattern with the given values.
pub(crate) fn diagonal(values: &[f64]) -> CscMatrix<f64> {
    let n = values.len();
    CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), values.to_vec())
}
