//! The clamping controller of the paper (Section II) as a library that knows nothing about CAN.
//!
//! The rigid-body dynamics it shares with the emulated robot live in the `dynamics` crate
//! (`control/dynamics/`), re-exported here as [`model`].
//!
//! | module | paper |
//! |---|---|
//! | [`observer`] | eq. (12): momentum observer, τ̂_ext and τ̂_l |
//! | [`grasp`] | eq. (3)–(6): G, Ē, Q, velocity map |
//! | [`object_admittance`] | eq. (8) (+ optional weight feed-forward) |
//! | [`internal_force`] | eq. (9): optimal internal wrench (Clarabel) |
//! | [`internal_admittance`] | eq. (10) PID and eq. (11) internal admittance |
//! | [`joint_admittance`] | eq. (13) |
//! | [`hqp`] | eq. (14)–(15) and the baselines |
//! | [`controller`] | phases, commands, the per-cycle step |
//! | [`fast`] | dense allocation-free solvers for eq. (9), (14), (15) |
//!
//! ```no_run
//! use control::{Controller, ControllerConfig, Measurements, Command};
//! let model = control::model::DualArmModel::dual_arm_from_urdf_file("config/robot/dual_arm.urdf")?;
//! let mut ctl = Controller::new(model, ControllerConfig::default())?;
//! ctl.command(Command::Clamp)?;
//! // One cycle's measurements (from the drives and the F/T driver on the robot).
//! let m = Measurements {
//!     q: nalgebra::SVector::zeros(),
//!     qd: None,
//!     tau: nalgebra::SVector::zeros(),
//!     wrench: [nalgebra::Vector6::zeros(); 2],
//!     wrench_valid: [true; 2],
//!     dt: 0.001,
//! };
//! let out = ctl.step(&m);
//! let _targets = out.q_target;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

// Index loops over joints and contacts mirror the equations; iterator chains would hide them.
#![allow(clippy::needless_range_loop)]
#![warn(missing_docs)]

pub use dynamics as model;

pub mod config;
pub mod controller;
pub mod error;
pub mod fast;
pub mod grasp;
pub mod hqp;
pub mod internal_admittance;
pub mod internal_force;
pub mod joint_admittance;
pub mod object_admittance;
pub mod observer;
pub mod qp;
pub mod slip;
pub mod types;

pub use config::ControllerConfig;

/// Gain of a first-order low-pass discretized exactly over one step: 1 − e^(−Δt/τ); 1 (no
/// filtering) for τ ≤ 0.
pub(crate) fn lowpass_gain(dt: f64, tau: f64) -> f64 {
    if tau > 0.0 {
        1.0 - (-dt / tau).exp()
    } else {
        1.0
    }
}
pub use controller::{AdoptError, AdoptedClamp, Controller, MAX_EXPECTED_MASS_KG};
pub use error::{CommandError, ConfigError, ControlError};
pub use types::{Command, Diagnostics, Flags, Measurements, Output, Phase};
