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

use control::{Controller, ControllerConfig, Measurements, Output};
use nalgebra::Vector6;

/// Ideal position-controlled robot (q ← q_target) clamping a box fixed in space, with contacts as
/// springs on the pad penetration into the box faces (normal force k·δ along the face normal) plus,
/// optionally, the box weight shared equally by the pads (as the F/T sensors would see it) and a
/// disturbance torque on the arms. The measured joint torque is the quasi-static one,
/// τ = G(q) + J_cᵀ W_c − τ_dist (the drives carry gravity and the contact reaction and resist the push).
pub struct Rig {
    pub ctl: Controller,
    pub model: DualArmModel,
    pub data: control::model::Data<NJ>,
    pub pads: [FrameId; 2],
    pub q: SVector<f64, NJ>,
    pub centre: Vector3<f64>,
    pub half_width: f64,
    pub stiffness: f64,
    pub weight_kg: f64,
    pub tau_dist: SVector<f64, NJ>,
    pub dt: f64,
    pub wrench_valid: [bool; 2],
    pub last: Option<Measurements>,
}

impl Rig {
    /// Box centre `BOX_CENTRE`, faces at y = ±0.08 m, pads starting `gap` outside them.
    pub fn new(cfg: ControllerConfig, gap: f64) -> Self {
        let model = model();
        let centre = Vector3::from(BOX_CENTRE);
        let half_width = 0.08;
        let q = clamp_posture(&model, centre, half_width + gap);
        let ctl = Controller::new(model.clone(), cfg).expect("controller builds");
        let pads = [
            model.frame("left_pad").unwrap(),
            model.frame("right_pad").unwrap(),
        ];
        let data = model.new_data();
        Self {
            ctl,
            model,
            data,
            pads,
            q,
            centre,
            half_width,
            stiffness: 5e4,
            weight_kg: 0.0,
            tau_dist: SVector::zeros(),
            dt: 1e-3,
            wrench_valid: [true; 2],
            last: None,
        }
    }

    /// Pad poses at the current q.
    pub fn pad_poses(&mut self) -> [Isometry3<f64>; 2] {
        self.model.update_kinematics(&mut self.data, &self.q);
        [
            self.model.frame_pose(&self.data, self.pads[0]),
            self.model.frame_pose(&self.data, self.pads[1]),
        ]
    }

    /// Normal forces of the spring contacts (left, right), N.
    pub fn normal_forces(&mut self) -> [f64; 2] {
        let p = self.pad_poses();
        let pen1 = (self.centre.y + self.half_width) - p[0].translation.vector.y;
        let pen2 = p[1].translation.vector.y - (self.centre.y - self.half_width);
        [
            self.stiffness * pen1.max(0.0),
            self.stiffness * pen2.max(0.0),
        ]
    }

    /// The measurements for the current state, `qd` the velocity since the last cycle.
    pub fn measure(&mut self, qd: SVector<f64, NJ>) -> Measurements {
        let f = self.normal_forces();
        let poses = self.pad_poses();
        let mut w_base = [Vector6::zeros(); 2];
        let normals = [-Vector3::y(), Vector3::y()];
        let mut jc = SMatrix::<f64, 12, NJ>::zeros();
        let mut j = SMatrix::<f64, 6, NJ>::zeros();
        for i in 0..2 {
            let mut force = normals[i] * f[i];
            if f[i] > 0.0 {
                force.z += 0.5 * self.weight_kg * 9.81;
            }
            w_base[i] = Vector6::new(0.0, 0.0, 0.0, force.x, force.y, force.z);
            self.model.frame_jacobian(&self.data, self.pads[i], &mut j);
            jc.fixed_view_mut::<6, NJ>(6 * i, 0).copy_from(&j);
        }
        let mut w12 = SVector::<f64, 12>::zeros();
        w12.fixed_rows_mut::<6>(0).copy_from(&w_base[0]);
        w12.fixed_rows_mut::<6>(6).copy_from(&w_base[1]);
        let g = self.model.gravity_torque(&mut self.data, &self.q);
        let tau = g + jc.transpose() * w12 - self.tau_dist;
        let local = |i: usize| {
            let rt = poses[i].rotation.to_rotation_matrix().matrix().transpose();
            let m = rt * w_base[i].fixed_rows::<3>(0);
            let fl = rt * w_base[i].fixed_rows::<3>(3);
            Vector6::new(m.x, m.y, m.z, fl.x, fl.y, fl.z)
        };
        Measurements {
            q: self.q,
            qd: Some(qd),
            tau,
            wrench: [local(0), local(1)],
            wrench_valid: self.wrench_valid,
            wrench_age: [0.0; 2],
            dt: self.dt,
        }
    }

    /// One cycle: measure, step the controller, apply the target (ideal position control).
    pub fn step(&mut self) -> Output {
        let qd = match self.last {
            Some(_) => self.ctl.output().qd_cmd,
            None => SVector::zeros(),
        };
        let m = self.measure(qd);
        self.last = Some(m);
        let out = *self.ctl.step(&m);
        if out.q_target.iter().all(|v| v.is_finite()) {
            self.q = out.q_target;
        }
        out
    }

    /// Steps until `pred` holds or `max` cycles pass; returns the cycles used (None on timeout).
    pub fn run_until(
        &mut self,
        max: usize,
        mut pred: impl FnMut(&Output) -> bool,
    ) -> Option<usize> {
        for k in 0..max {
            let out = self.step();
            assert_within_limits(&self.model, &out);
            if pred(&out) {
                return Some(k + 1);
            }
        }
        None
    }
}

/// The output respects the URDF position limits.
pub fn assert_within_limits(model: &DualArmModel, out: &Output) {
    let lim = model.limits();
    for i in 0..NJ {
        let v = out.q_target[i];
        assert!(
            v >= lim.lower[i] && v <= lim.upper[i],
            "joint {i}: target {v} outside [{}, {}]",
            lim.lower[i],
            lim.upper[i]
        );
    }
}
