//! Shared helpers of the integration tests.
#![allow(dead_code)]

use dynamics::DualArmModel;
use nalgebra::SVector;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

pub const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../config/robot/dual_arm.urdf"
);

pub fn model() -> DualArmModel {
    DualArmModel::dual_arm_from_urdf_file(URDF).expect("the project URDF loads")
}

pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// Uniform configuration within the joint limits.
pub fn random_q(model: &DualArmModel, rng: &mut StdRng) -> SVector<f64, 14> {
    let l = model.limits();
    SVector::from_fn(|i, _| rng.gen_range(l.lower[i]..l.upper[i]))
}

/// Uniform vector in [-a, a]^14.
pub fn random_vec(rng: &mut StdRng, a: f64) -> SVector<f64, 14> {
    SVector::from_fn(|_, _| rng.gen_range(-a..a))
}

pub const FRAMES: [&str; 4] = ["left_pad", "left_ft_sensor", "right_pad", "right_ft_sensor"];
