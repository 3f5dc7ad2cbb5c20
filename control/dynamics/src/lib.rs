//! Rigid-body kinematics and dynamics of the dual-arm robot, loaded from its URDF.
//!
//! Used by the controller (momentum observer, Jacobians) and by the emulated robot (forward
//! dynamics). Re-exported as `control::model`. Not yet implemented: see the workspace issue.
