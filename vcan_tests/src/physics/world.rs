//! The emulated robot's physics: both arms (forward dynamics from the URDF), 14 drive models, the two F/T
//! sensors, the box, the pad contacts and the table, integrated with substeps inside each control cycle.

use control::model::{Data, DualArmModel, FrameId, Vec6};
use nalgebra::{Isometry3, Matrix3, SMatrix, SVector, Vector3};
use rand::SeedableRng;
use rand::rngs::SmallRng;
use rand_distr::{Distribution, Normal};

use super::contact::{ContactParams, PadContact, PatchOutput, Support, SupportParams};
use super::drive::DriveParams;
use super::mismatch::ModelMismatch;
use super::rigid_box::{BoxParams, Load, RigidBox};
use crate::error::{EmulatorError, Result, non_negative, positive};

/// Number of joints.
pub const NJ: usize = 14;
/// Joint-space vector.
pub type JVec = SVector<f64, NJ>;
/// Maximum number of simultaneously scheduled link forces.
pub const MAX_LINK_FORCES: usize = 8;
/// Maximum number of scheduled box wrenches.
pub const MAX_BOX_WRENCHES: usize = 8;
/// Maximum number of scheduled loads.
pub const MAX_SCHEDULED_LOADS: usize = 8;

/// Velocity below which Coulomb friction acts as a (stiff, implicitly integrated) damper (rad/s).
const FRICTION_V_EPS: f64 = 1e-4;
/// Joint end-stop stiffness (N·m/rad) and damping (N·m·s/rad), active beyond the URDF position limits.
const STOP_STIFFNESS: f64 = 2000.0;
const STOP_DAMPING: f64 = 2.0;

/// Parameters of one F/T sensor's measurement errors.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FtParams {
    /// Constant bias, `[m; f]` in the sensor frame (N·m, N).
    pub bias: [f64; 6],
    /// Bias drift per second, `[m; f]` (N·m/s, N/s).
    pub bias_drift: [f64; 6],
    /// Noise standard deviation of each force channel (N). Default 0.05.
    pub force_noise: f64,
    /// Noise standard deviation of each moment channel (N·m). Default 0.002.
    pub moment_noise: f64,
}

impl Default for FtParams {
    fn default() -> Self {
        Self {
            bias: [0.02, -0.01, 0.015, 0.4, -0.3, 0.25],
            bias_drift: [0.0; 6],
            force_noise: 0.05,
            moment_noise: 0.002,
        }
    }
}

/// What drives a joint this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointMode {
    /// Position servo on the interpolated target (CiA 402 operation enabled).
    Servo,
    /// Holding brake engaged where it closed, keeping the drivetrain's torque (drive disabled); no
    /// motor current.
    Brake,
    /// No motor torque and no brake (for tests of the unactuated arm).
    Free,
}

/// All parameters of the emulated world.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldParams {
    /// Control cycle (s). Default 0.001.
    pub cycle: f64,
    /// Integration substeps per cycle. Default 10 (10 kHz).
    pub substeps: usize,
    /// Per-joint drive parameters; `None` = [`DriveParams::default_for`] from the URDF effort limits.
    pub drives: Option<Vec<DriveParams>>,
    /// Pad–box contact (both pads).
    pub contact: ContactParams,
    /// The box.
    pub object: BoxParams,
    /// The table under the box.
    pub support: SupportParams,
    /// F/T sensors, left then right.
    pub ft: [FtParams; 2],
    /// Model mismatch applied to the URDF for the emulator's model.
    pub mismatch: ModelMismatch,
    /// Seed of the noise generators.
    pub seed: u64,
    /// Brake holding torque as a multiple of the joint torque limit. Default 2.
    pub brake_torque_factor: f64,
    /// Recompute the mass matrix M(q) at every substep (true) or once per cycle (false, default: q
    /// moves by less than a milliradian per cycle, and CRBA is a third of the substep cost).
    pub mass_matrix_every_substep: bool,
}

impl Default for WorldParams {
    fn default() -> Self {
        Self {
            cycle: 0.001,
            substeps: 10,
            drives: None,
            contact: ContactParams::default(),
            object: BoxParams::default(),
            support: SupportParams::default(),
            ft: [FtParams::default(); 2],
            mismatch: ModelMismatch::default(),
            seed: 1,
            brake_torque_factor: 2.0,
            mass_matrix_every_substep: false,
        }
    }
}

/// A force on a point of an arm link during a time window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkForce {
    /// The link's frame.
    pub frame: FrameId,
    /// The point of application in the link frame (m).
    pub point: Vector3<f64>,
    /// The force (N), base frame.
    pub force: Vector3<f64>,
    /// Window start (s, simulated time).
    pub start: f64,
    /// Window end (s).
    pub end: f64,
}

/// An external wrench on the box during a time window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxWrench {
    /// `[m; f]` in the base frame, about the box's centre of mass.
    pub wrench: Vec6,
    /// Window start (s).
    pub start: f64,
    /// Window end (s); `f64::INFINITY` = until cleared.
    pub end: f64,
}

/// Ground truth of one cycle (at the end of the cycle).
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// Simulated time (s).
    pub time: f64,
    /// Cycles done.
    pub cycle: u64,
    /// Joint positions (rad).
    pub q: JVec,
    /// Joint velocities (rad/s).
    pub qd: JVec,
    /// Motor torque applied by each servo, mean over the cycle (N·m, joint side).
    pub motor_torque: JVec,
    /// Motor current, mean over the cycle, noise-free (A).
    pub current: JVec,
    /// True external joint torques τ_ext = J_padᵀ W_on_pad + Σ J_pointᵀ f_link (reaction on the robot, eq. 2).
    pub tau_ext: JVec,
    /// True contact wrenches W_1, W_2: pad on object, pad frame, about the pad origin, `[m; f]`.
    pub contact_wrench: [Vec6; 2],
    /// Total normal force of each patch (N).
    pub normal_force: [f64; 2],
    /// Grid points in contact per patch.
    pub active_points: [usize; 2],
    /// True F/T readings (no bias, no noise): tool side on sensor, sensor frame, about the sensor origin, `[m; f]`.
    pub sensor_wrench: [Vec6; 2],
    /// Accumulated slip distance of the box relative to each pad (m).
    pub slip_distance: [f64; 2],
    /// Accumulated rotational slip about each pad normal (rad).
    pub slip_angle: [f64; 2],
    /// Box pose (geometric centre) in the base frame.
    pub box_pose: Isometry3<f64>,
    /// Box twist `[ω; v]`, base frame, at its geometric centre.
    pub box_twist: Vec6,
    /// Pad poses in the base frame.
    pub pad_pose: [Isometry3<f64>; 2],
    /// Total normal force of the table on the box (N).
    pub support_force: f64,
}

#[derive(Debug, Clone, Copy)]
struct Pad {
    pad: FrameId,
    sensor: FrameId,
    mass: f64,
    com_s: Vector3<f64>,
    inertia_s: Matrix3<f64>,
}

/// The emulated world. Advance with [`World::step_cycle`]; targets set with [`World::set_targets`] act on
/// the next cycle, linearly interpolated over its substeps (cyclic synchronous position).
#[derive(Debug)]
pub struct World {
    model: DualArmModel,
    data: Data<14>,
    params: WorldParams,
    drives: [DriveParams; NJ],
    mode: [JointMode; NJ],
    brake_pos: JVec,
    q: JVec,
    qd: JVec,
    target_prev: JVec,
    target: JVec,
    pads: [Pad; 2],
    body_frames: [FrameId; NJ],
    object: RigidBox,
    patches: [PadContact; 2],
    support: Support,
    link_forces: [Option<LinkForce>; MAX_LINK_FORCES],
    box_wrenches: [Option<BoxWrench>; MAX_BOX_WRENCHES],
    scheduled_loads: [Option<(f64, Load)>; MAX_SCHEDULED_LOADS],
    support_removal: Option<f64>,
    time: f64,
    cycle: u64,
    // per-substep scratch
    mass: SMatrix<f64, NJ, NJ>,
    jac: SMatrix<f64, 6, NJ>,
    pad_pose: [Isometry3<f64>; 2],
    pad_twist: [Vec6; 2],
    pad_com_vel: [Vector3<f64>; 2],
    pad_com_acc: [Vector3<f64>; 2],
    pad_omega: [Vector3<f64>; 2],
    pad_alpha: [Vector3<f64>; 2],
    patch_out: [PatchOutput; 2],
    tau_ext: JVec,
    support_force: f64,
    motor_torque_last: JVec,
    motor_torque_sum: JVec,
    truth: GroundTruth,
    rng: SmallRng,
    unit_normal: Normal<f64>,
}

fn vec6(m: &Vector3<f64>, f: &Vector3<f64>) -> Vec6 {
    Vec6::new(m.x, m.y, m.z, f.x, f.y, f.z)
}

impl World {
    /// Builds the world from a URDF robot description (the emulator's model is built from a copy with
    /// `params.mismatch` applied), the initial joint positions and the box pose. The table is placed
    /// just under the box. The drives start braked at `q0`.
    pub fn new(
        robot: &urdf_rs::Robot,
        params: WorldParams,
        q0: &JVec,
        box_pose: &Isometry3<f64>,
    ) -> Result<Self> {
        positive("world.cycle", params.cycle)?;
        if params.substeps == 0 || params.substeps > 1000 {
            return Err(EmulatorError::InvalidParameter {
                name: "world.substeps".into(),
                value: params.substeps as f64,
                reason: "must be 1..=1000",
            });
        }
        positive("world.brake_torque_factor", params.brake_torque_factor)?;
        for (i, ft) in params.ft.iter().enumerate() {
            non_negative(&format!("ft[{i}].force_noise"), ft.force_noise)?;
            non_negative(&format!("ft[{i}].moment_noise"), ft.moment_noise)?;
            for v in ft.bias.iter().chain(ft.bias_drift.iter()) {
                crate::error::finite(&format!("ft[{i}].bias"), *v)?;
            }
        }
        for (i, v) in q0.iter().enumerate() {
            crate::error::finite(&format!("q0[{i}]"), *v)?;
        }
        let mut robot = robot.clone();
        params.mismatch.apply(&mut robot)?;
        let model = DualArmModel::dual_arm_from_robot(&robot)?;
        let limits = model.limits().clone();
        let drives: [DriveParams; NJ] = match &params.drives {
            Some(d) => {
                if d.len() != NJ {
                    return Err(EmulatorError::InvalidParameter {
                        name: "world.drives".into(),
                        value: d.len() as f64,
                        reason: "needs exactly 14 entries",
                    });
                }
                std::array::from_fn(|i| d[i])
            }
            None => std::array::from_fn(|i| DriveParams::default_for(i % 7, limits.effort[i])),
        };
        for (i, d) in drives.iter().enumerate() {
            d.validate(&model.joint_names()[i])?;
        }
        let mk_pad = |side: &str| -> Result<Pad> {
            let pad = model.frame(&format!("{side}_pad"))?;
            let sensor = model.frame(&format!("{side}_ft_sensor"))?;
            let (mass, com_s, inertia_s) = model.tool_inertial(sensor);
            Ok(Pad {
                pad,
                sensor,
                mass,
                com_s,
                inertia_s,
            })
        };
        let pads = [mk_pad("left")?, mk_pad("right")?];
        let mut body_frames = [pads[0].pad; NJ];
        for (i, bf) in body_frames.iter_mut().enumerate() {
            let jn = &model.joint_names()[i];
            let child = robot
                .joints
                .iter()
                .find(|j| &j.name == jn)
                .map(|j| j.child.link.clone())
                .ok_or_else(|| EmulatorError::UnknownJoint { joint: jn.clone() })?;
            *bf = model.frame(&child)?;
        }
        let object = RigidBox::new(&params.object, box_pose)?;
        // the table touches the lowest corner of the box exactly
        let h = object.half_extents();
        let mut lowest = f64::INFINITY;
        for c in 0..8 {
            let corner = Vector3::new(
                if c & 1 == 0 { -h.x } else { h.x },
                if c & 2 == 0 { -h.y } else { h.y },
                if c & 4 == 0 { -h.z } else { h.z },
            );
            lowest = lowest.min((box_pose * nalgebra::Point3::from(corner)).z);
        }
        let support = Support::new(&params.support, lowest)?;
        let patches = [
            PadContact::new(&params.contact)?,
            PadContact::new(&params.contact)?,
        ];
        let data = model.new_data();
        let rng = SmallRng::seed_from_u64(params.seed);
        let mut w = Self {
            model,
            data,
            drives,
            mode: [JointMode::Brake; NJ],
            brake_pos: *q0,
            q: *q0,
            qd: JVec::zeros(),
            target_prev: *q0,
            target: *q0,
            pads,
            body_frames,
            object,
            patches,
            support,
            link_forces: [None; MAX_LINK_FORCES],
            box_wrenches: [None; MAX_BOX_WRENCHES],
            scheduled_loads: [None; MAX_SCHEDULED_LOADS],
            support_removal: None,
            time: 0.0,
            cycle: 0,
            mass: SMatrix::zeros(),
            jac: SMatrix::zeros(),
            pad_pose: [Isometry3::identity(); 2],
            pad_twist: [Vec6::zeros(); 2],
            pad_com_vel: [Vector3::zeros(); 2],
            pad_com_acc: [Vector3::zeros(); 2],
            pad_omega: [Vector3::zeros(); 2],
            pad_alpha: [Vector3::zeros(); 2],
            patch_out: [PatchOutput::default(); 2],
            tau_ext: JVec::zeros(),
            support_force: 0.0,
            motor_torque_last: JVec::zeros(),
            motor_torque_sum: JVec::zeros(),
            truth: GroundTruth {
                time: 0.0,
                cycle: 0,
                q: *q0,
                qd: JVec::zeros(),
                motor_torque: JVec::zeros(),
                current: JVec::zeros(),
                tau_ext: JVec::zeros(),
                contact_wrench: [Vec6::zeros(); 2],
                normal_force: [0.0; 2],
                active_points: [0; 2],
                sensor_wrench: [Vec6::zeros(); 2],
                slip_distance: [0.0; 2],
                slip_angle: [0.0; 2],
                box_pose: *box_pose,
                box_twist: Vec6::zeros(),
                pad_pose: [Isometry3::identity(); 2],
                support_force: 0.0,
            },
            rng,
            unit_normal: Normal::new(0.0, 1.0).map_err(|_| EmulatorError::InvalidParameter {
                name: "noise".into(),
                value: 1.0,
                reason: "normal distribution",
            })?,
            params,
        };
        w.evaluate(true);
        w.record_truth(0);
        Ok(w)
    }

    /// The emulator's (true, possibly mismatched) dynamics model.
    pub fn model(&self) -> &DualArmModel {
        &self.model
    }

    /// The parameters the world was built with.
    pub fn params(&self) -> &WorldParams {
        &self.params
    }

    /// Drive parameters of joint `i`.
    pub fn drive(&self, i: usize) -> Result<&DriveParams> {
        self.drives.get(i).ok_or(EmulatorError::JointIndex {
            index: i,
            count: NJ,
        })
    }

    /// Replaces the drive parameters of joint `i` (e.g. a friction or torque-constant mismatch).
    pub fn set_drive(&mut self, i: usize, d: DriveParams) -> Result<()> {
        let name = self
            .model
            .joint_names()
            .get(i)
            .cloned()
            .ok_or(EmulatorError::JointIndex {
                index: i,
                count: NJ,
            })?;
        d.validate(&name)?;
        self.drives[i] = d;
        Ok(())
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Cycles done.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// Joint positions (rad).
    pub fn q(&self) -> &JVec {
        &self.q
    }

    /// Joint velocities (rad/s).
    pub fn qd(&self) -> &JVec {
        &self.qd
    }

    /// Sets the joint state directly (test set-up); the targets and brakes follow the new positions.
    pub fn set_joint_state(&mut self, q: &JVec, qd: &JVec) {
        self.q = *q;
        self.qd = *qd;
        self.target = *q;
        self.target_prev = *q;
        self.brake_pos = *q;
        self.evaluate(true);
        self.record_truth(0);
    }

    /// Mode of joint `i`.
    pub fn joint_mode(&self, i: usize) -> JointMode {
        self.mode.get(i).copied().unwrap_or(JointMode::Free)
    }

    /// Sets what drives joint `i`. Engaging the brake locks the motor shaft, keeping the torque the
    /// servo applied (no unloading); enabling the servo makes the target the current position (no
    /// jump).
    pub fn set_joint_mode(&mut self, i: usize, mode: JointMode) -> Result<()> {
        if i >= NJ {
            return Err(EmulatorError::JointIndex {
                index: i,
                count: NJ,
            });
        }
        if self.mode[i] == mode {
            return Ok(());
        }
        match mode {
            // A holding brake locks the motor shaft where it is: the drivetrain stays wound up by
            // the torque the servo applied, so the joint torque is continuous at the engagement
            // (anchor = q + τ_motor / K). Anchoring at q itself would unload the joint, which then
            // sags by τ/K before the brake carries the load again.
            JointMode::Brake => {
                let k = self.drives[i].stiffness;
                self.brake_pos[i] = if k > 0.0 {
                    self.q[i] + self.motor_torque_last[i] / k
                } else {
                    self.q[i]
                };
            }
            JointMode::Servo => {
                self.target[i] = self.q[i];
                self.target_prev[i] = self.q[i];
            }
            JointMode::Free => {}
        }
        self.mode[i] = mode;
        Ok(())
    }

    /// Activates new position targets for the next cycle (rad); the servo interpolates linearly from the
    /// previous target. Non-finite entries keep the previous target.
    pub fn set_targets(&mut self, targets: &JVec) {
        self.target_prev = self.target;
        for i in 0..NJ {
            if targets[i].is_finite() {
                self.target[i] = targets[i];
            }
        }
    }

    /// Sets one joint's target for the next cycle (the others keep theirs). Call
    /// [`World::begin_targets`] once before a batch of these.
    pub fn set_target(&mut self, i: usize, target: f64) {
        if i < NJ && target.is_finite() {
            self.target[i] = target;
        }
    }

    /// Starts a new target batch: the current targets become the interpolation start.
    pub fn begin_targets(&mut self) {
        self.target_prev = self.target;
    }

    /// The active targets (rad).
    pub fn targets(&self) -> &JVec {
        &self.target
    }

    /// The box.
    pub fn object(&self) -> &RigidBox {
        &self.object
    }

    /// Sets the box pose (at rest).
    pub fn set_object_pose(&mut self, pose: &Isometry3<f64>) {
        self.object.set_pose(pose);
        self.evaluate(true);
        self.record_truth(0);
    }

    /// The table under the box.
    pub fn support(&self) -> &Support {
        &self.support
    }

    /// Removes the table now (or restores it).
    pub fn set_support(&mut self, present: bool) {
        self.support.set_present(present);
        self.support_removal = None;
    }

    /// Schedules the removal of the table at simulated time `t` (s).
    pub fn remove_support_at(&mut self, t: f64) {
        self.support_removal = Some(t);
    }

    /// Attaches a load to the box now.
    pub fn add_load(&mut self, load: &Load) -> Result<()> {
        self.object.add_load(load)
    }

    /// Attaches a load at simulated time `t`.
    pub fn add_load_at(&mut self, t: f64, load: &Load) -> Result<()> {
        load.validate()?;
        let slot = self
            .scheduled_loads
            .iter_mut()
            .find(|s| s.is_none())
            .ok_or(EmulatorError::CapacityExceeded {
                what: "scheduled loads",
                capacity: MAX_SCHEDULED_LOADS,
            })?;
        *slot = Some((t, *load));
        Ok(())
    }

    /// Applies an external wrench to the box during a window (`end = f64::INFINITY`: until cleared).
    pub fn add_box_wrench(&mut self, w: BoxWrench) -> Result<()> {
        if w.wrench.iter().any(|v| !v.is_finite()) {
            return Err(EmulatorError::InvalidParameter {
                name: "box_wrench".into(),
                value: f64::NAN,
                reason: "must be finite",
            });
        }
        let slot = self.box_wrenches.iter_mut().find(|s| s.is_none()).ok_or(
            EmulatorError::CapacityExceeded {
                what: "box wrenches",
                capacity: MAX_BOX_WRENCHES,
            },
        )?;
        *slot = Some(w);
        Ok(())
    }

    /// Removes all external box wrenches.
    pub fn clear_box_wrenches(&mut self) {
        self.box_wrenches = [None; MAX_BOX_WRENCHES];
    }

    /// Applies a force at a point of an arm link during a window.
    pub fn add_link_force(&mut self, f: LinkForce) -> Result<()> {
        if f.force.iter().chain(f.point.iter()).any(|v| !v.is_finite()) {
            return Err(EmulatorError::InvalidParameter {
                name: "link_force".into(),
                value: f64::NAN,
                reason: "must be finite",
            });
        }
        let slot = self.link_forces.iter_mut().find(|s| s.is_none()).ok_or(
            EmulatorError::CapacityExceeded {
                what: "link forces",
                capacity: MAX_LINK_FORCES,
            },
        )?;
        *slot = Some(f);
        Ok(())
    }

    /// Removes all link forces.
    pub fn clear_link_forces(&mut self) {
        self.link_forces = [None; MAX_LINK_FORCES];
    }

    /// Enables or disables a pad's contact (e.g. to test the free arm).
    pub fn set_pad_contact(&mut self, pad: usize, on: bool) {
        if let Some(p) = self.patches.get_mut(pad) {
            p.set_enabled(on);
        }
    }

    /// Ground truth at the end of the last cycle.
    pub fn truth(&self) -> &GroundTruth {
        &self.truth
    }

    /// Total mechanical energy of the arms (kinetic ½ q̇ᵀMq̇ plus gravitational potential of all bodies), J.
    /// Uses the mass matrix; for tests.
    pub fn arm_energy(&mut self) -> f64 {
        self.model
            .mass_matrix(&mut self.data, &self.q, &mut self.mass);
        let kin = 0.5 * self.qd.dot(&(self.mass * self.qd));
        // potential: −Σ m_i g·c_i; the gravity torque is its gradient, so integrate via body COMs
        self.model.update_kinematics(&mut self.data, &self.q);
        let g = self.model.gravity();
        let mut pot = 0.0;
        for i in 0..NJ {
            if let Some((m, c, _)) = self.model.body_inertial(i) {
                let pose = self.model.frame_pose(&self.data, self.body_frames[i]);
                pot -= m * g.dot(&(pose * nalgebra::Point3::from(c)).coords);
            }
        }
        kin + pot
    }

    /// Kinetic energy of the arms ½ q̇ᵀ M(q) q̇ (J).
    pub fn arm_kinetic_energy(&mut self) -> f64 {
        self.model
            .mass_matrix(&mut self.data, &self.q, &mut self.mass);
        0.5 * self.qd.dot(&(self.mass * self.qd))
    }

    /// Measured F/T wrench of sensor `s` (0 left, 1 right): the true reading plus bias (with drift) plus
    /// Gaussian noise, `[m; f]` sensor frame.
    pub fn measured_wrench(&mut self, s: usize) -> Vec6 {
        let s = s.min(1);
        let p = self.params.ft[s];
        let mut w = self.truth.sensor_wrench[s];
        for k in 0..6 {
            let sigma = if k < 3 { p.moment_noise } else { p.force_noise };
            w[k] += p.bias[k]
                + p.bias_drift[k] * self.time
                + sigma * self.unit_normal.sample(&mut self.rng);
        }
        w
    }

    /// The value 0x6078 of joint `i` reports now: mean motor current of the last cycle in per mille of the
    /// rated current, with noise, quantized.
    pub fn current_permille(&mut self, i: usize) -> i16 {
        let Some(d) = self.drives.get(i) else {
            return 0;
        };
        let noise = d.current_noise_permille * self.unit_normal.sample(&mut self.rng);
        d.current_permille(self.truth.current[i], noise)
    }

    /// Advances the world by one control cycle (`substeps` substeps), then records the ground truth.
    pub fn step_cycle(&mut self) {
        self.apply_schedule();
        let n = self.params.substeps;
        let dt = self.params.cycle / n as f64;
        self.motor_torque_sum = JVec::zeros();
        for s in 0..n {
            let alpha = (s + 1) as f64 / n as f64;
            self.integrate(dt, alpha, s == 0);
            self.time += dt;
            self.evaluate(false);
            self.motor_torque_sum += self.motor_torque_last;
        }
        self.cycle += 1;
        self.time = self.cycle as f64 * self.params.cycle;
        self.record_truth(n);
    }

    fn apply_schedule(&mut self) {
        let t = self.time;
        if let Some(tr) = self.support_removal
            && t >= tr
        {
            self.support.set_present(false);
            self.support_removal = None;
        }
        for i in 0..MAX_SCHEDULED_LOADS {
            if let Some((tl, load)) = self.scheduled_loads[i]
                && t >= tl
            {
                // capacity was checked when scheduling against the schedule, not the box: ignore a full box
                let _ = self.object.add_load(&load);
                self.scheduled_loads[i] = None;
            }
        }
        for w in self.box_wrenches.iter_mut() {
            if w.is_some_and(|w| t > w.end) {
                *w = None;
            }
        }
        for f in self.link_forces.iter_mut() {
            if f.is_some_and(|f| t > f.end) {
                *f = None;
            }
        }
    }

    /// Kinematics, contact forces, external forces and τ_ext at the current state. `reset` restarts the
    /// pad acceleration estimate (after a state jump).
    fn evaluate(&mut self, reset: bool) {
        let dt = self.params.cycle / self.params.substeps as f64;
        self.model.update_kinematics(&mut self.data, &self.q);
        self.object.clear_forces();
        self.tau_ext = JVec::zeros();
        for k in 0..2 {
            let pad = self.pads[k];
            let pose = self.model.frame_pose(&self.data, pad.pad);
            let twist = self.model.frame_velocity(&self.data, pad.pad, &self.qd);
            let w = Vector3::new(twist[0], twist[1], twist[2]);
            let v = Vector3::new(twist[3], twist[4], twist[5]);
            let s_pose = self.model.frame_pose(&self.data, pad.sensor);
            let c_w = s_pose * nalgebra::Point3::from(pad.com_s);
            let v_c = v + w.cross(&(c_w.coords - pose.translation.vector));
            if reset {
                self.pad_com_acc[k] = Vector3::zeros();
                self.pad_alpha[k] = Vector3::zeros();
            } else {
                self.pad_com_acc[k] = (v_c - self.pad_com_vel[k]) / dt;
                self.pad_alpha[k] = (w - self.pad_omega[k]) / dt;
            }
            self.pad_com_vel[k] = v_c;
            self.pad_omega[k] = w;
            self.pad_pose[k] = pose;
            self.pad_twist[k] = twist;
            self.patch_out[k] = self.patches[k].evaluate(&pose, &twist, &mut self.object);
            // τ_ext += J_padᵀ W_on_pad (wrench at the pad origin, base frame)
            self.model
                .frame_jacobian(&self.data, pad.pad, &mut self.jac);
            self.tau_ext
                .gemv_tr(1.0, &self.jac, &self.patch_out[k].on_pad, 1.0);
        }
        self.support_force = self.support.evaluate(&mut self.object);
        let t = self.time;
        for w in self.box_wrenches.iter().flatten() {
            if t >= w.start && t <= w.end {
                let c = self.object.com_world();
                self.object.apply_wrench_about(
                    &c,
                    &Vector3::new(w.wrench[0], w.wrench[1], w.wrench[2]),
                    &Vector3::new(w.wrench[3], w.wrench[4], w.wrench[5]),
                );
            }
        }
        for f in self.link_forces.iter().flatten() {
            if t >= f.start && t <= f.end {
                self.model
                    .point_jacobian(&self.data, f.frame, &f.point, &mut self.jac);
                let w = vec6(&Vector3::zeros(), &f.force);
                self.tau_ext.gemv_tr(1.0, &self.jac, &w, 1.0);
            }
        }
    }

    /// One substep: linearly-implicit Euler on the arms (servo stiffness and damping, friction and end
    /// stops implicit in the joint velocity; contact and external forces explicit), semi-implicit Euler on
    /// the box.
    fn integrate(&mut self, dt: f64, alpha: f64, first: bool) {
        let zero = JVec::zeros();
        let bias = self.model.rnea(&mut self.data, &self.q, &self.qd, &zero);
        if first || self.params.mass_matrix_every_substep {
            self.model
                .mass_matrix(&mut self.data, &self.q, &mut self.mass);
        }
        // Implicit terms added to the diagonal of M: dt (servo damping + friction + end stop).
        let mut diag = JVec::zeros();
        let mut tau_const = JVec::zeros();
        let mut kd = JVec::zeros();
        let limits = self.model.limits();
        for i in 0..NJ {
            let d = &self.drives[i];
            let (tc, k) = match self.mode[i] {
                JointMode::Servo | JointMode::Brake => {
                    let (qt, qdt, lim) = if self.mode[i] == JointMode::Servo {
                        let qt =
                            self.target_prev[i] + alpha * (self.target[i] - self.target_prev[i]);
                        (
                            qt,
                            (self.target[i] - self.target_prev[i]) / self.params.cycle,
                            d.max_torque(),
                        )
                    } else {
                        (
                            self.brake_pos[i],
                            0.0,
                            d.torque_limit * self.params.brake_torque_factor,
                        )
                    };
                    let explicit = d.stiffness * (qt - self.q[i]) + d.damping * (qdt - self.qd[i]);
                    if explicit.abs() > lim {
                        (lim.copysign(explicit), 0.0)
                    } else {
                        (
                            d.stiffness * (qt - self.q[i]) + d.damping * qdt,
                            d.damping + dt * d.stiffness,
                        )
                    }
                }
                JointMode::Free => (0.0, 0.0),
            };
            tau_const[i] = tc;
            kd[i] = k;
            let fric =
                d.viscous_friction + d.coulomb_friction / self.qd[i].abs().max(FRICTION_V_EPS);
            let mut stop_c = 0.0;
            if self.q[i] > limits.upper[i] {
                tau_const[i] += STOP_STIFFNESS * (limits.upper[i] - self.q[i]);
                stop_c = STOP_DAMPING + dt * STOP_STIFFNESS;
            } else if self.q[i] < limits.lower[i] {
                tau_const[i] += STOP_STIFFNESS * (limits.lower[i] - self.q[i]);
                stop_c = STOP_DAMPING + dt * STOP_STIFFNESS;
            }
            diag[i] = dt * (k + fric + stop_c);
        }
        let mut rhs = self.mass * self.qd;
        rhs += (tau_const + self.tau_ext - bias) * dt;
        // the arms do not share a body: M is block diagonal, one 7 × 7 Cholesky per arm
        let mut qd_new = self.qd;
        for arm in 0..2 {
            let o = 7 * arm;
            let mut block: SMatrix<f64, 7, 7> = self.mass.fixed_view::<7, 7>(o, o).into_owned();
            for i in 0..7 {
                block[(i, i)] += diag[o + i];
            }
            let mut r: SVector<f64, 7> = rhs.fixed_rows::<7>(o).into_owned();
            if cholesky_solve_7(&mut block, &mut r) {
                qd_new.fixed_rows_mut::<7>(o).copy_from(&r);
            }
        }
        for i in 0..NJ {
            let motor = match self.mode[i] {
                JointMode::Servo => {
                    if kd[i] > 0.0 {
                        tau_const[i] - kd[i] * qd_new[i]
                    } else {
                        tau_const[i]
                    }
                }
                _ => 0.0,
            };
            self.motor_torque_last[i] = motor;
        }
        self.qd = qd_new;
        self.q += self.qd * dt;
        let g = self.model.gravity();
        self.object.step(dt, &g);
    }

    fn record_truth(&mut self, substeps: usize) {
        let t = &mut self.truth;
        t.time = self.time;
        t.cycle = self.cycle;
        t.q = self.q;
        t.qd = self.qd;
        if substeps > 0 {
            t.motor_torque = self.motor_torque_sum / substeps as f64;
        }
        for i in 0..NJ {
            t.current[i] = self.drives[i].current_for_torque(t.motor_torque[i]);
        }
        t.tau_ext = self.tau_ext;
        let g = self.model.gravity();
        for k in 0..2 {
            let out = &self.patch_out[k];
            let pose = self.pad_pose[k];
            let m = Vector3::new(out.on_pad[0], out.on_pad[1], out.on_pad[2]);
            let f = Vector3::new(out.on_pad[3], out.on_pad[4], out.on_pad[5]);
            // W_i: the pad's wrench on the object = −(object on pad), in the pad frame
            let mp = pose.rotation.inverse_transform_vector(&(-m));
            let fp = pose.rotation.inverse_transform_vector(&(-f));
            t.contact_wrench[k] = vec6(&mp, &fp);
            t.normal_force[k] = out.normal_force;
            t.active_points[k] = out.active_points;
            t.slip_distance[k] = self.patches[k].slip_distance();
            t.slip_angle[k] = self.patches[k].slip_angle();
            t.pad_pose[k] = pose;
            // F/T reading by Newton–Euler on the pad: tool side on sensor = contact + gravity − inertial
            let pad = self.pads[k];
            let s_pose = self.model.frame_pose(&self.data, pad.sensor);
            let o_s = s_pose.translation.vector;
            let r_s = s_pose.rotation.to_rotation_matrix();
            let c_w = (s_pose * nalgebra::Point3::from(pad.com_s)).coords;
            let i_w = r_s * pad.inertia_s * r_s.transpose();
            let w = self.pad_omega[k];
            let f_c = f;
            let m_c = m + (pose.translation.vector - o_s).cross(&f);
            let f_g = g * pad.mass;
            let m_g = (c_w - o_s).cross(&f_g);
            let f_i = self.pad_com_acc[k] * pad.mass;
            let m_i = i_w * self.pad_alpha[k] + w.cross(&(i_w * w)) + (c_w - o_s).cross(&f_i);
            let f_meas = s_pose.rotation.inverse_transform_vector(&(f_c + f_g - f_i));
            let m_meas = s_pose.rotation.inverse_transform_vector(&(m_c + m_g - m_i));
            t.sensor_wrench[k] = vec6(&m_meas, &f_meas);
        }
        t.box_pose = self.object.pose();
        t.box_twist = self.object.twist();
        t.support_force = self.support_force;
    }
}

/// Solves `a x = b` for a symmetric positive definite 7 × 7 `a` (lower triangle read) by Cholesky
/// factorization, in place: `b` becomes `x`, `a` the factor. False (and `b` unusable) if `a` is not
/// positive definite.
///
/// The operations and their order are exactly those of nalgebra's `Cholesky::new` and
/// `Cholesky::solve` (column-wise update `a_rj ← a_rj + (−a_jk)·a_rk`, division by the square root
/// of the pivot; forward substitution by column updates, back substitution by dot products summed
/// from zero), so results are bit-for-bit nalgebra's; without its generic views the fixed-size loops
/// unroll, several times faster in the 10 kHz substep.
fn cholesky_solve_7(a: &mut SMatrix<f64, 7, 7>, b: &mut SVector<f64, 7>) -> bool {
    const N: usize = 7;
    for j in 0..N {
        for k in 0..j {
            let factor = -a[(j, k)];
            for r in j..N {
                a[(r, j)] += factor * a[(r, k)];
            }
        }
        let diag = a[(j, j)];
        if diag.is_nan() || diag <= 0.0 {
            return false;
        }
        let denom = diag.sqrt();
        a[(j, j)] = denom;
        for r in j + 1..N {
            a[(r, j)] /= denom;
        }
    }
    // L y = b
    for i in 0..N {
        let coeff = b[i] / a[(i, i)];
        b[i] = coeff;
        for r in i + 1..N {
            b[r] += -coeff * a[(r, i)];
        }
    }
    // Lᵀ x = y
    for i in (0..N).rev() {
        let mut dot = 0.0;
        for r in i + 1..N {
            dot += a[(r, i)] * b[r];
        }
        b[i] = (b[i] - dot) / a[(i, i)];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn fixed_size_cholesky_solve_is_bit_identical_to_nalgebras() {
        let mut rng = SmallRng::seed_from_u64(7);
        for case in 0..2000 {
            // SPD: Bᵀ B + diagonal, spanning several orders of magnitude like M + dt·diag(c)
            let m = SMatrix::<f64, 7, 7>::from_fn(|_, _| rng.gen_range(-1.0..1.0));
            let scale = 10f64.powi(rng.gen_range(-3..3));
            let mut a = m.transpose() * m * scale;
            for i in 0..7 {
                a[(i, i)] += rng.gen_range(0.0..2.0) * scale;
            }
            let b = SVector::<f64, 7>::from_fn(|_, _| rng.gen_range(-50.0..50.0));
            let expected = a.cholesky().map(|c| c.solve(&b));
            let mut f = a;
            let mut x = b;
            let ok = cholesky_solve_7(&mut f, &mut x);
            match expected {
                Some(e) => {
                    assert!(ok, "case {case}: nalgebra factored it");
                    for i in 0..7 {
                        assert_eq!(x[i].to_bits(), e[i].to_bits(), "case {case}, row {i}");
                    }
                }
                None => assert!(!ok, "case {case}: nalgebra rejected it"),
            }
        }
        // not positive definite: rejected like nalgebra does
        let mut a = SMatrix::<f64, 7, 7>::identity();
        a[(3, 3)] = -1.0;
        let mut x = SVector::<f64, 7>::zeros();
        assert!(a.cholesky().is_none());
        assert!(!cholesky_solve_7(&mut a, &mut x));
    }
}
