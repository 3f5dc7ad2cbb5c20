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
//!     wrench_age: [0.0; 2],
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

/// The correction term of a first-order admittance with a virtual inertia added:
/// M ẍ_c + B (ẋ_c − ẋ_d) = drive becomes, per axis, v ← v + (1 − e^(−Δt B/M))(drive/B − v) (exact
/// for a drive held over the cycle). M = 0 on an axis is the paper's first-order form v = drive/B.
/// The state re-primes to drive/B on the first call after [`AdmittanceInertia::reset`], so a
/// phase that starts commanding sees no ramp from zero.
#[derive(Debug, Clone)]
pub(crate) struct AdmittanceInertia {
    inertia: nalgebra::Vector6<f64>,
    v: nalgebra::Vector6<f64>,
    primed: bool,
}

impl AdmittanceInertia {
    pub(crate) fn new(inertia: &[f64; 6]) -> Self {
        Self {
            inertia: nalgebra::Vector6::from_column_slice(inertia),
            v: nalgebra::Vector6::zeros(),
            primed: false,
        }
    }

    /// Forgets the state (a phase change): the next call starts at drive/B.
    pub(crate) fn reset(&mut self) {
        self.primed = false;
    }

    /// The correction velocity for `drive` (the admittance's force input) with damping `b`.
    pub(crate) fn apply(
        &mut self,
        drive: &nalgebra::Vector6<f64>,
        b: &nalgebra::Vector6<f64>,
        dt: f64,
    ) -> nalgebra::Vector6<f64> {
        for i in 0..6 {
            let target = drive[i] / b[i];
            self.v[i] = if self.primed && self.inertia[i] > 0.0 {
                self.v[i] + lowpass_gain(dt, self.inertia[i] / b[i]) * (target - self.v[i])
            } else {
                target
            };
        }
        self.primed = true;
        self.v
    }
}
pub use controller::{AdoptError, AdoptedClamp, Controller, MAX_EXPECTED_MASS_KG};
pub use error::{CommandError, ConfigError, ControlError};
pub use types::{Command, Diagnostics, Flags, Measurements, Output, Phase, SampleTiming};
