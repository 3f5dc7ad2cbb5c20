//! The clamping controller of the paper (Section II) as a library that knows nothing about CAN.
//!
//! The rigid-body dynamics it shares with the emulated robot live in the `dynamics` crate
//! (`control/dynamics/`), re-exported here as [`model`].

pub use dynamics as model;
