//! The emulated robot: arm and contact physics behind 14 CiA 402 drives and two F/T sensors, for closed-loop
//! tests of the clamping controller without hardware.
//!
//! - [`physics`]: forward dynamics of both arms from the URDF, drive models, F/T sensors, the box, pad
//!   contact patches with stick–slip friction, the table, ground truth, IK for the initial configuration.
//! - [`emulator`]: the CANopen devices (14 drives, two F/T sensors on 8 buses) in lockstep with the physics.
//!
//! See `docs/emulator.md` for the models, their parameters and the lockstep protocol.

pub mod cli;
pub mod emulator;
pub mod error;
pub mod physics;
pub mod scenario;
pub mod sim;
pub mod sweep;

pub use error::{EmulatorError, Result};
