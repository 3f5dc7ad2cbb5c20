//! Numerical inverse kinematics for the initial configuration: damped least squares on both pad poses.

use control::model::{Data, DualArmModel, FrameId};
use nalgebra::{
    Isometry3, Matrix3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3,
};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use super::world::{JVec, NJ};
use crate::error::{EmulatorError, Result};

/// Options of [`solve_pad_ik`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Damping λ of the least squares (rad or m). Default 0.05.
    pub damping: f64,
    /// Convergence tolerance on the per-arm error norm (rad and m mixed). Default 1e-9.
    pub tolerance: f64,
    /// Iterations per attempt. Default 300.
    pub iterations: usize,
    /// Random restarts per arm when an attempt stalls. Default 40.
    pub restarts: usize,
    /// Margin kept from the joint limits (rad). Default 0.05.
    pub limit_margin: f64,
    /// Largest joint step per iteration (rad). Default 0.3.
    pub max_step: f64,
    /// Seed of the restart generator.
    pub seed: u64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            damping: 0.05,
            tolerance: 1e-9,
            iterations: 300,
            restarts: 40,
            limit_margin: 0.05,
            max_step: 0.3,
            seed: 7,
        }
    }
}

/// Target poses of the left and right pad frames that put the pads on the box's ±y faces, `clearance`
/// (m) off the faces: pad x along ∓y of the box (into the object), pad z along the box's z.
pub fn pad_targets_for_box(
    box_pose: &Isometry3<f64>,
    box_size: &[f64; 3],
    clearance: f64,
) -> [Isometry3<f64>; 2] {
    let hy = box_size[1] / 2.0 + clearance;
    // columns: pad x, pad y, pad z in box coordinates
    let left = Matrix3::from_columns(&[-Vector3::y(), Vector3::x(), Vector3::z()]);
    let right = Matrix3::from_columns(&[Vector3::y(), -Vector3::x(), Vector3::z()]);
    let mk = |r: Matrix3<f64>, y: f64| {
        let local = Isometry3::from_parts(
            Translation3::new(0.0, y, 0.0),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        );
        box_pose * local
    };
    [mk(left, hy), mk(right, -hy)]
}

/// Pose error `[rotation vector; position]` (base frame) taking `current` to `target`.
fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> SVector<f64, 6> {
    let r = (target.rotation * current.rotation.inverse()).scaled_axis();
    let p = target.translation.vector - current.translation.vector;
    SVector::<f64, 6>::new(r.x, r.y, r.z, p.x, p.y, p.z)
}

/// Joint positions that put the left and right pad frames at `targets`, starting from `seed`.
///
/// Damped least squares Δq = Jᵀ(JJᵀ + λ²I)⁻¹e on the stacked 12-row pose error of both pads, joints kept
/// inside their limits (minus a margin); an arm whose attempt stalls is restarted from random joint
/// positions (seeded, so the result is deterministic). Fails with the final residual when no attempt converges.
pub fn solve_pad_ik(
    model: &DualArmModel,
    seed: &JVec,
    targets: &[Isometry3<f64>; 2],
    opts: &IkOptions,
) -> Result<JVec> {
    let frames: [FrameId; 2] = [model.frame("left_pad")?, model.frame("right_pad")?];
    let lim = model.limits();
    let lo = lim.lower.add_scalar(opts.limit_margin);
    let hi = lim.upper.add_scalar(-opts.limit_margin);
    let mut data: Data<14> = model.new_data();
    let mut rng = SmallRng::seed_from_u64(opts.seed);
    let mut q = *seed;
    for i in 0..NJ {
        q[i] = q[i].clamp(lo[i], hi[i].max(lo[i]));
    }
    let mut jac = SMatrix::<f64, 6, NJ>::zeros();
    let mut jj = SMatrix::<f64, 12, NJ>::zeros();
    let mut e = SVector::<f64, 12>::zeros();
    let mut total_iter = 0;
    let mut residual = [f64::INFINITY; 2];
    for _attempt in 0..=opts.restarts {
        for _ in 0..opts.iterations {
            total_iter += 1;
            model.update_kinematics(&mut data, &q);
            for k in 0..2 {
                let pose = model.frame_pose(&data, frames[k]);
                let ek = pose_error(&targets[k], &pose);
                residual[k] = ek.norm();
                e.fixed_rows_mut::<6>(6 * k).copy_from(&ek);
                model.frame_jacobian(&data, frames[k], &mut jac);
                jj.fixed_rows_mut::<6>(6 * k).copy_from(&jac);
            }
            if residual.iter().all(|r| *r < opts.tolerance) {
                return Ok(q);
            }
            let a = jj * jj.transpose()
                + SMatrix::<f64, 12, 12>::identity() * (opts.damping * opts.damping);
            let Some(ch) = a.cholesky() else { break };
            let mut dq = jj.transpose() * ch.solve(&e);
            let m = dq.amax();
            if m > opts.max_step {
                dq *= opts.max_step / m;
            }
            q += dq;
            for i in 0..NJ {
                q[i] = q[i].clamp(lo[i], hi[i].max(lo[i]));
            }
        }
        // restart the arms that have not converged
        for (k, r) in residual.iter().enumerate() {
            if *r >= opts.tolerance {
                for i in 7 * k..7 * k + 7 {
                    q[i] = rng.gen_range(lo[i]..=hi[i].max(lo[i]));
                }
            }
        }
    }
    Err(EmulatorError::IkNotConverged {
        residual: residual[0].hypot(residual[1]),
        iterations: total_iter,
    })
}
