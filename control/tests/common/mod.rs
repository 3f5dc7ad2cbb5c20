//! Test helpers shared by the integration tests: synthetic grasps, the robot model, a clamp posture
//! found by damped least squares on the pad poses.
#![allow(dead_code, clippy::needless_range_loop)]

use control::config::NJ;
use control::model::{DualArmModel, FrameId};
use nalgebra::{Isometry3, Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};

/// Two pads facing each other across a box of width `w` centred at `c`, clamp axis `axis` (unit,
/// pointing from pad 2 to pad 1), each pad rolled by `roll` about its normal.
pub fn facing_pads(
    c: Vector3<f64>,
    axis: Vector3<f64>,
    w: f64,
    roll: [f64; 2],
) -> [Isometry3<f64>; 2] {
    let mk = |x: Vector3<f64>, roll: f64, p: Vector3<f64>| {
        let helper = if x.z.abs() < 0.9 {
            Vector3::z()
        } else {
            Vector3::x()
        };
        let y = helper.cross(&x).normalize();
        let z = x.cross(&y);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let r = r * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        Isometry3::from_parts(p.into(), UnitQuaternion::from_rotation_matrix(&r))
    };
    [
        mk(-axis, roll[0], c + axis * (w / 2.0)),
        mk(axis, roll[1], c - axis * (w / 2.0)),
    ]
}

/// Path of the robot URDF.
pub const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/robot/dual_arm.urdf");

/// The dual-arm model.
pub fn model() -> DualArmModel {
    DualArmModel::dual_arm_from_urdf_file(URDF).expect("robot URDF loads")
}

/// Box centre of the reference clamp posture.
pub const BOX_CENTRE: [f64; 3] = [0.40, 0.0, 0.20];

/// Joint configuration with the left pad at `c + (0, half, 0)` and the right pad at `c − (0, half, 0)`,
/// both normals along ∓y (facing each other), roll about the normal free. Damped least squares on the
/// pad positions and normals, joints kept inside their limits. Panics if it does not converge (test
/// helper).
pub fn clamp_posture(model: &DualArmModel, c: Vector3<f64>, half: f64) -> SVector<f64, NJ> {
    let pads = [
        model.frame("left_pad").unwrap(),
        model.frame("right_pad").unwrap(),
    ];
    let targets = [
        (c + Vector3::new(0.0, half, 0.0), -Vector3::y()),
        (c - Vector3::new(0.0, half, 0.0), Vector3::y()),
    ];
    let seeds = [
        [-0.6, 0.2, 0.0, -1.2, 0.0, 0.0, 0.0],
        [-0.9, 0.4, 0.5, -1.5, 0.3, -0.3, 0.0],
        [-0.3, 0.1, -0.5, -1.8, -0.3, 0.3, 0.0],
    ];
    let lim = model.limits().clone();
    for seed in seeds {
        let mut q = SVector::<f64, NJ>::zeros();
        for k in 0..7 {
            q[k] = seed[k];
            q[7 + k] = seed[k];
        }
        if let Some(q) = dls(model, &pads, &targets, q, &lim.lower, &lim.upper) {
            return q;
        }
    }
    panic!("no clamp posture found for centre {c:?}, half width {half}");
}

fn dls(
    model: &DualArmModel,
    pads: &[FrameId; 2],
    targets: &[(Vector3<f64>, Vector3<f64>); 2],
    mut q: SVector<f64, NJ>,
    lo: &SVector<f64, NJ>,
    hi: &SVector<f64, NJ>,
) -> Option<SVector<f64, NJ>> {
    let mut data = model.new_data();
    let mut j = SMatrix::<f64, 6, NJ>::zeros();
    for _ in 0..500 {
        model.update_kinematics(&mut data, &q);
        let mut err_norm = 0.0;
        for i in 0..2 {
            let pose = model.frame_pose(&data, pads[i]);
            model.frame_jacobian(&data, pads[i], &mut j);
            let n = pose.rotation * Vector3::x();
            let e_p = targets[i].0 - pose.translation.vector;
            // Rotation error that aligns the normal, roll about it left free.
            let e_r = n.cross(&targets[i].1);
            err_norm += e_p.norm() + e_r.norm();
            let mut e = SVector::<f64, 6>::zeros();
            e.fixed_rows_mut::<3>(0).copy_from(&e_r);
            e.fixed_rows_mut::<3>(3).copy_from(&e_p);
            // Only the arm's own 7 columns.
            let ja: SMatrix<f64, 6, 7> = j.fixed_view::<6, 7>(0, 7 * i).into_owned();
            let lambda2 = 1e-4;
            let jjt = ja * ja.transpose() + SMatrix::<f64, 6, 6>::identity() * lambda2;
            let dq = ja.transpose() * jjt.cholesky()?.solve(&e);
            for k in 0..7 {
                let idx = 7 * i + k;
                q[idx] = (q[idx] + 0.5 * dq[k]).clamp(lo[idx] + 0.05, hi[idx] - 0.05);
            }
        }
        if err_norm < 1e-10 {
            return Some(q);
        }
    }
    None
}
