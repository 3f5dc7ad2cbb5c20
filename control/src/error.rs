//! Errors of the control crate. Construction and commands return them; the cyclic `step` never does
//! (it reports faults as flags in its output, see [`crate::Flags`]).

use thiserror::Error;

/// A configuration value that cannot be used. Names the dotted key and the bad value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// A field outside its valid range.
    #[error("config key `{key}` = {value}: {reason}")]
    Invalid {
        /// Dotted key, e.g. `contact.mu[1]`.
        key: String,
        /// The bad value as written.
        value: String,
        /// What the value must satisfy.
        reason: String,
    },
}

impl ConfigError {
    pub(crate) fn invalid(key: &str, value: f64, reason: &str) -> Self {
        Self::Invalid {
            key: key.to_string(),
            value: short_number(value),
            reason: reason.to_string(),
        }
    }
}

/// A number as an error quotes it: plain decimal, but scientific beyond 1e9 (`1e300`, not 301
/// digits), so a message stays short whatever the value.
pub fn short_number(v: f64) -> String {
    if v.is_finite() && v.abs() >= 1e9 {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// Errors building the controller or one of its solvers.
#[derive(Debug, Error)]
pub enum ControlError {
    /// The configuration did not validate.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A frame named in the configuration is not in the robot model.
    #[error("frame `{frame}` (config key `{key}`) not found in the robot model: {source}")]
    Frame {
        /// The config key that names the frame.
        key: &'static str,
        /// The frame name.
        frame: String,
        /// The model's error.
        source: crate::model::ModelError,
    },
    /// Clarabel refused to build a solver.
    #[error("could not build the {problem} solver: {reason}")]
    Solver {
        /// Which problem (`hqp level 1`, `hqp level 2`, `internal force`).
        problem: &'static str,
        /// Clarabel's message.
        reason: String,
    },
    /// A robot model whose limits cannot be used (e.g. a non-positive velocity limit).
    #[error("joint {joint} ({name}): {reason}")]
    ModelLimits {
        /// Joint index (CONVENTIONS.md order).
        joint: usize,
        /// Joint name.
        name: String,
        /// What is wrong.
        reason: String,
    },
}

/// A command the controller rejects (it stays in its current phase).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CommandError {
    /// The command is not allowed in the current phase.
    #[error("command `{command}` is not allowed in phase {phase:?}")]
    NotAllowed {
        /// The command's name.
        command: &'static str,
        /// The phase the controller is in.
        phase: crate::Phase,
    },
    /// A commanded pose with non-finite numbers or too far from the clamp pose.
    #[error("desired object pose rejected: {reason}")]
    BadPose {
        /// Why.
        reason: &'static str,
    },
    /// A weight prior outside [0, 100] kg or not finite.
    #[error("expected load {mass_kg} kg rejected: it must be finite and within [0, 100] kg")]
    BadLoad {
        /// The mass asked for.
        mass_kg: f64,
    },
}

/// Crate result type.
pub type Result<T, E = ControlError> = std::result::Result<T, E>;
