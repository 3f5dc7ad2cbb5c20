//! The crate's error type.

use thiserror::Error;

/// Errors of the emulated robot: bad parameters, bad scenario input, model construction.
///
/// Every variant names the thing that is wrong (parameter, joint, node, bus) and the bad value.
#[derive(Debug, Error)]
pub enum EmulatorError {
    /// A physical parameter is out of its valid range (non-positive mass, NaN, ...).
    #[error("invalid parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// Name of the parameter, e.g. `box.mass`, `drive[left_j3].stiffness`.
        name: String,
        /// The rejected value.
        value: f64,
        /// Why the value is rejected.
        reason: &'static str,
    },
    /// A joint name that the model does not have.
    #[error("unknown joint `{joint}`")]
    UnknownJoint {
        /// The name that was looked up.
        joint: String,
    },
    /// A joint index outside 0..14.
    #[error("joint index {index} out of range 0..{count}")]
    JointIndex {
        /// The rejected index.
        index: usize,
        /// Number of joints.
        count: usize,
    },
    /// A link name that the model (or the URDF being modified) does not have.
    #[error("unknown link `{link}`")]
    UnknownLink {
        /// The name that was looked up.
        link: String,
    },
    /// The dynamics model could not be built from the (possibly modified) URDF.
    #[error("robot model: {0}")]
    Model(#[from] control::model::ModelError),
    /// A fixed-capacity table (loads, link forces, fault schedule) is full.
    #[error("too many {what}: capacity {capacity}")]
    CapacityExceeded {
        /// What the table holds.
        what: &'static str,
        /// Its capacity.
        capacity: usize,
    },
    /// The numerical inverse kinematics did not reach the pad poses.
    #[error(
        "inverse kinematics did not converge: residual {residual:.3e} after {iterations} iterations"
    )]
    IkNotConverged {
        /// Norm of the final pose error (rad and m mixed, [angular; linear] of both pads).
        residual: f64,
        /// Iterations spent.
        iterations: usize,
    },
    /// The emulator was given a different number of bus endpoints than the topology has buses.
    #[error("{given} bus endpoints given, the topology has {expected} buses")]
    BusCount {
        /// Endpoints given.
        given: usize,
        /// Buses of the topology.
        expected: usize,
    },
    /// A CANopen node id that is not part of the emulated topology.
    #[error("unknown node {node}")]
    UnknownNode {
        /// The node id.
        node: u8,
    },
    /// A bus index outside the emulator's buses.
    #[error("bus index {bus} out of range 0..{count}")]
    UnknownBus {
        /// The bus index.
        bus: usize,
        /// Number of buses.
        count: usize,
    },
    /// A CAN transport or CANopen device-side error.
    #[error("CANopen on bus {bus}: {message}")]
    Can {
        /// Bus index.
        bus: usize,
        /// The underlying error, rendered.
        message: String,
    },
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, EmulatorError>;

/// Checks that `value` is finite and strictly positive.
pub(crate) fn positive(name: &str, value: f64) -> Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(EmulatorError::InvalidParameter {
            name: name.to_string(),
            value,
            reason: "must be finite and > 0",
        })
    }
}

/// Checks that `value` is finite and non-negative.
pub(crate) fn non_negative(name: &str, value: f64) -> Result<f64> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(EmulatorError::InvalidParameter {
            name: name.to_string(),
            value,
            reason: "must be finite and >= 0",
        })
    }
}

/// Checks that `value` is finite.
pub(crate) fn finite(name: &str, value: f64) -> Result<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(EmulatorError::InvalidParameter {
            name: name.to_string(),
            value,
            reason: "must be finite",
        })
    }
}
