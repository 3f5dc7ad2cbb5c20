//! Building a ready world: robot description, initial configuration from IK, box on its table.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::ik::{IkOptions, pad_targets_for_box, solve_pad_ik};
use super::world::{JVec, World, WorldParams};
use crate::error::{EmulatorError, Result};

/// Path of the project's robot description.
pub const DEFAULT_URDF: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../config/robot/dual_arm.urdf");

/// Default box centre in the base frame (m).
pub const DEFAULT_BOX_POSITION: [f64; 3] = [0.40, 0.0, 0.20];

/// A seed posture for the IK: upper arms forward and down, elbows bent, forearms towards the middle.
pub const IK_SEED_ARM: [f64; 7] = [-0.6, 0.3, 0.9, -1.6, 0.0, 0.0, 0.0];

/// Loads and parses a URDF file.
pub fn load_robot(path: &str) -> Result<urdf_rs::Robot> {
    urdf_rs::read_file(path).map_err(|e| EmulatorError::InvalidParameter {
        name: format!("urdf `{path}`: {e}"),
        value: f64::NAN,
        reason: "cannot be read",
    })
}

/// The default box pose: centre at [`DEFAULT_BOX_POSITION`], axes aligned with the base frame.
pub fn default_box_pose() -> Isometry3<f64> {
    let [x, y, z] = DEFAULT_BOX_POSITION;
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
}

/// The IK seed for both arms ([`IK_SEED_ARM`] for each).
pub fn ik_seed() -> JVec {
    ik_seed_arms(&IK_SEED_ARM, &IK_SEED_ARM)
}

/// An IK seed from one posture per arm (j1..j7 of the left arm, then of the right arm, rad).
pub fn ik_seed_arms(left: &[f64; 7], right: &[f64; 7]) -> JVec {
    let mut q = JVec::zeros();
    for k in 0..7 {
        q[k] = left[k];
        q[7 + k] = right[k];
    }
    q
}

/// Joint positions that put both pads `clearance` (m) off the box's ±y faces for a box at `box_pose`,
/// computed with the emulator's own model of `robot` (mismatch of `params` applied), from the
/// default seed [`ik_seed`].
pub fn initial_configuration(
    robot: &urdf_rs::Robot,
    params: &WorldParams,
    box_pose: &Isometry3<f64>,
    clearance: f64,
) -> Result<JVec> {
    initial_configuration_from_seed(robot, params, box_pose, clearance, &ik_seed())
}

/// As [`initial_configuration`], with the IK started from `seed`: a 7-DOF arm reaches a pad pose
/// along a one-parameter family of postures (its self-motion) and, for a spherical wrist, in two
/// wrist branches (j5 ± π, −j6, j7 ± π); the damped least squares of [`solve_pad_ik`] converges
/// to the posture of the family nearest the seed, so the seed selects the start posture.
pub fn initial_configuration_from_seed(
    robot: &urdf_rs::Robot,
    params: &WorldParams,
    box_pose: &Isometry3<f64>,
    clearance: f64,
    seed: &JVec,
) -> Result<JVec> {
    let mut r = robot.clone();
    params.mismatch.apply(&mut r)?;
    let model = control::model::DualArmModel::dual_arm_from_robot(&r)?;
    let targets = pad_targets_for_box(box_pose, &params.object.size, clearance);
    solve_pad_ik(&model, seed, &targets, &IkOptions::default())
}

/// A world with the box at `box_pose` on its table and the pads `clearance` off its faces, drives
/// braked, in the posture the IK finds from the default seed.
pub fn world_at_box(
    robot: &urdf_rs::Robot,
    params: WorldParams,
    box_pose: &Isometry3<f64>,
    clearance: f64,
) -> Result<World> {
    world_at_box_from_seed(robot, params, box_pose, clearance, &ik_seed())
}

/// As [`world_at_box`], with the IK started from `seed` (see [`initial_configuration_from_seed`]).
pub fn world_at_box_from_seed(
    robot: &urdf_rs::Robot,
    params: WorldParams,
    box_pose: &Isometry3<f64>,
    clearance: f64,
    seed: &JVec,
) -> Result<World> {
    let q0 = initial_configuration_from_seed(robot, &params, box_pose, clearance, seed)?;
    World::new(robot, params, &q0, box_pose)
}
