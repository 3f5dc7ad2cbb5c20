//! Fast, allocation-free solver path for the cycle (issue 10): dense active-set solvers for the HQP
//! levels of eq. (14)–(15) and a closed-form / active-set solver for eq. (9), checked against the
//! Clarabel solvers of [`crate::hqp`] and [`crate::internal_force`] (docs/cycle_time.md).
//!
//! ```no_run
//! use control::{Controller, ControllerConfig};
//! let model = control::model::DualArmModel::dual_arm_from_urdf_file("config/robot/dual_arm.urdf")?;
//! let cfg = ControllerConfig::default();
//! let (hqp, force) = control::fast::fast_solvers(&cfg)?;
//! let ctl = Controller::with_solvers(model, cfg, hqp, force)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod dense;
pub mod force;
pub mod hqp;

pub use dense::gram_into;
pub use force::FastInternalForce;
pub use hqp::{BoundState, DenseHqp, DenseHqp14};

use crate::ControllerConfig;
use crate::config::NJ;
use crate::error::ControlError;
use crate::hqp::HqpSolver;
use crate::internal_force::InternalForceSolver;

/// Active-set iteration limit of the dense HQP levels (each iteration adds or drops one bound; 4N is
/// far above what a cycle needs, see docs/cycle_time.md).
pub const DENSE_MAX_ITER: u32 = 4 * NJ as u32 + 8;

/// The fast solvers for `cfg`, ready for [`crate::Controller::with_solvers`]: [`DenseHqp14`] for
/// eq. (14)–(15) and [`FastInternalForce`] for eq. (9) (its Clarabel fallback uses
/// `cfg.hqp.max_iter` and `cfg.hqp.tolerance`).
#[allow(clippy::type_complexity)]
pub fn fast_solvers(
    cfg: &ControllerConfig,
) -> Result<
    (
        Box<dyn HqpSolver + Send>,
        Box<dyn InternalForceSolver + Send>,
    ),
    ControlError,
> {
    let hqp = Box::new(DenseHqp14::new(DENSE_MAX_ITER));
    let force = Box::new(FastInternalForce::new(
        &cfg.contact,
        cfg.hqp.max_iter,
        cfg.hqp.tolerance,
    )?);
    Ok((hqp, force))
}
