//! Physics of the emulated robot: arms, drives, F/T sensors, box, contacts, table.
//!
//! Everything here is independent of CAN; [`crate::emulator`] puts CANopen devices on top.

pub mod contact;
pub mod drive;
pub mod ik;
pub mod mismatch;
pub mod rigid_box;
pub mod setup;
pub mod world;

pub use contact::{ContactParams, PadContact, PatchOutput, Support, SupportParams};
pub use drive::DriveParams;
pub use ik::{IkOptions, pad_targets_for_box, solve_pad_ik};
pub use mismatch::{LinkOffset, LinkScale, ModelMismatch};
pub use rigid_box::{BoxParams, Load, RigidBox};
pub use world::{
    BoxWrench, FtParams, GroundTruth, JVec, JointMode, LinkForce, NJ, World, WorldParams,
};
