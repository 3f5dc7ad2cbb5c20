//! Rigid-body kinematics and dynamics of the dual-arm robot, loaded from its URDF.
//!
//! Used by the controller (momentum observer of eq. (12), Jacobians for eq. (2)) and by the
//! emulated robot (forward dynamics of eq. (1)). Re-exported as `control::model`.
//!
//! * [`Model`] is built once from a URDF (fixed root, revolute and fixed joints; fixed-joint
//!   children merged into their parent body, their frames kept) and is immutable afterwards
//!   apart from gravity. `N` is the number of revolute joints; [`DualArmModel`] is `Model<14>`.
//! * [`Data`] holds all scratch space in fixed-size arrays; no algorithm allocates.
//! * Conventions (`docs/CONVENTIONS.md`): base frame `torso`, twists and wrenches
//!   `[angular; linear]`, geometric Jacobians in base-frame axes with the linear part at the
//!   frame origin.
//!
//! ```
//! use dynamics::{DualArmModel, Vec6};
//! use nalgebra::{SMatrix, SVector};
//!
//! let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/robot/dual_arm.urdf");
//! let model = DualArmModel::dual_arm_from_urdf_file(path)?;
//! let pad = model.frame("left_pad")?;
//! let mut data = model.new_data();
//! let q = SVector::<f64, 14>::zeros();
//! model.update_kinematics(&mut data, &q);
//! let mut j = SMatrix::<f64, 6, 14>::zeros();
//! model.frame_jacobian(&data, pad, &mut j);
//! let g = model.gravity_torque(&mut data, &q);
//! assert!(g.norm() < 1e-9); // arms hanging straight down: no gravity torque
//! # let _: Vec6 = j.column(0).into_owned();
//! # Ok::<(), dynamics::ModelError>(())
//! ```

mod algorithms;
mod error;
mod model;
mod spatial;

pub use algorithms::{Data, ExternalWrench};
pub use error::ModelError;
pub use model::{
    DualArmModel, FrameId, JointLimits, MAX_TREE_DEPTH, MAX_URDF_BYTES, MAX_XML_DEPTH, Model,
    check_xml_depth,
};
pub use spatial::Vec6;
/// The URDF parser the model is built with (for [`Model::from_robot`] on an edited robot).
pub use urdf_rs;

/// Crate result type.
pub type Result<T> = std::result::Result<T, ModelError>;
