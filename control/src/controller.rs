//! The controller object: phases, commands, and the per-cycle `step` that chains the blocks
//! (observer eq. 12 → grasp maps eq. 3–6 → object admittance eq. 8 → optimization eq. 9 → PID eq. 10 →
//! internal admittance eq. 11 → joint admittance eq. 13 → HQP eq. 14–15 → integration to targets).
//!
//! Everything is allocated in [`Controller::new`]; `step` works on fixed-size types and preallocated
//! solver buffers (Clarabel itself still makes one small allocation per solve for its timers,
//! REFERENCE.md §5). `step` never panics and never returns an error: faults are [`Flags`] with a
//! defined reaction (module table in `docs/controller.md`).

use nalgebra::{Isometry3, SMatrix, Vector6};

use crate::config::{ControllerConfig, ForceMode, NJ, Redundancy};
use crate::error::{CommandError, ControlError};
use crate::grasp::{GraspMaps, Vec12, pad_to_base};
use crate::hqp::{
    ClarabelHqp, ContactJacobian, HqpSolver, JointBounds, JointVec, NullSpaceProjection, TaskVec,
};
use crate::internal_admittance::{
    InternalAdmittance, InternalForcePid, relative_pose, relative_pose_error,
};
use crate::internal_force::{
    ClarabelInternalForce, FX, InternalForceProblem, InternalForceSolution, InternalForceSolver,
    constraint_violation,
};
use crate::joint_admittance::JointAdmittance;
use crate::model::{Data, FrameId, Model};
use crate::object_admittance::{ObjectAdmittance, PoseSetpoint, pose_error};
use crate::observer::{ContactTorqueFilter, MomentumObserver, OBSERVER_HISTORY};
use crate::qp::{QpReport, QpStatus};
use crate::slip::SlipGuard;
use crate::types::{Command, Diagnostics, Flags, Measurements, Output, Phase, SampleTiming};

/// Velocity overshoot of a solver beyond its bounds that is clipped silently (solver tolerance), rad/s.
const CLIP_TOLERANCE: f64 = 1e-6;
/// Largest weight prior `Command::ExpectLoad` accepts (kg).
pub const MAX_EXPECTED_MASS_KG: f64 = 100.0;

/// The clamping controller. Build once with [`Controller::new`], call [`Controller::step`] every cycle.
pub struct Controller {
    model: Model<NJ>,
    data: Data<NJ>,
    cfg: ControllerConfig,
    pads: [FrameId; 2],
    period: f64,
    /// Target position box (URDF limits with the margin) and the URDF limits.
    q_lo_margin: JointVec,
    q_hi_margin: JointVec,
    q_lo: JointVec,
    q_hi: JointVec,
    qd_max: JointVec,
    effort: JointVec,
    /// Servo stiffness k per joint (`servo.stiffness`; None: rigid, no deflection predicted).
    servo_stiffness: Option<JointVec>,
    /// Largest predicted deflection per joint (keeps the shifted box non-empty), rad.
    deflection_cap: JointVec,
    /// Rate-limited shifts of the upper and lower position bound by the predicted deflection
    /// towards each limit (≥ 0), rad.
    shift_hi: JointVec,
    shift_lo: JointVec,
    /// τ̄_ext low-passed at `servo.load_filter_tau` (N·m).
    load_ext: JointVec,
    hqp: Box<dyn HqpSolver + Send>,
    force_solver: Box<dyn InternalForceSolver + Send>,
    observer: MomentumObserver,
    /// J_cᵀ W_c at the observer's bandwidth, for the disturbance split of eq. (12).
    contact_torque: ContactTorqueFilter,
    grasp: GraspMaps,
    object: ObjectAdmittance,
    pid: InternalForcePid,
    internal: InternalAdmittance,
    joint: JointAdmittance,
    /// Slip guard: fast rise, slip onsets, μ̂ (beyond the paper, `slip` module).
    slip: SlipGuard,
    // --- state ---
    phase: Phase,
    entering: bool,
    ready: bool,
    q_target: JointVec,
    q_hold: JointVec,
    q_prev: JointVec,
    qd_est: JointVec,
    j_pad: [SMatrix<f64, 6, NJ>; 2],
    jc: ContactJacobian,
    force_mode: ForceMode,
    redundancy: Redundancy,
    setpoint: PoseSetpoint,
    clamp_pose: Isometry3<f64>,
    rel_ref: Isometry3<f64>,
    q_d: JointVec,
    ramp: f64,
    force_target: f64,
    force_sol: InternalForceSolution,
    /// The last internal wrench eq. (9) solved for (what a failed solve falls back to).
    force_w_r_ok: Vector6<f64>,
    settle: f64,
    phase_time: f64,
    move_start: [Isometry3<f64>; 2],
    opening: bool,
    fault_count: u32,
    tare: bool,
    /// The previous cycle was skipped: no finite difference across it.
    sample_gap: bool,
    /// Controller time (Σ Δt of the computed cycles), s, and when each pad's last new F/T sample
    /// was taken on it (None: none yet).
    clock: f64,
    sample_time: [Option<f64>; 2],
    /// This cycle's F/T sample timing ([`SampleTiming`]).
    timing: SampleTiming,
    /// The targets the drives hold at start-up (see [`Controller::set_start_targets`]).
    start_target: Option<JointVec>,
    out: Output,
}

/// What [`Controller::adopt_clamp`] found and took over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdoptedClamp {
    /// The measured squeeze W_r,x (N) the clamp continues from.
    pub squeeze: f64,
    /// The measured normal force of each pad (N, pad frame x).
    pub pad_force: [f64; 2],
    /// The object pose estimate x_a from the pad poses (eq. 3–4), the new object setpoint.
    pub object_pose: Isometry3<f64>,
}

/// Why [`Controller::adopt_clamp`] did not take over a clamp.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum AdoptError {
    /// A pad does not press (or its wrench is unusable): nothing is clamped.
    #[error(
        "no clamped object: pad normal forces {left:.2} N (left), {right:.2} N (right); both must reach approach.contact_force {threshold} N"
    )]
    NotClamped {
        /// Left pad normal force (N; NaN if the wrench is unusable).
        left: f64,
        /// Right pad normal force (N).
        right: f64,
        /// `approach.contact_force`.
        threshold: f64,
    },
    /// Both pads press, but their poses give no valid grasp (eq. 3–6).
    #[error("both pads press, but the pad poses give no valid grasp")]
    GraspInvalid,
    /// The controller already runs a phase other than Idle/Hold.
    #[error("adopting a clamp is only possible before the first clamp, in phase {phase:?}")]
    Busy {
        /// The phase.
        phase: Phase,
    },
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("phase", &self.phase)
            .field("cycle", &self.out.cycle)
            .finish_non_exhaustive()
    }
}

/// Per-cycle validated inputs.
struct Inputs {
    q: JointVec,
    qd: JointVec,
    tau_ok: bool,
    tau: JointVec,
    wrench_ok: [bool; 2],
    wrench: [Vector6<f64>; 2],
    dt: f64,
}

impl Controller {
    /// Builds the controller with the solvers of `cfg.hqp.solver` (dense by default, Clarabel as
    /// the reference).
    pub fn new(model: Model<NJ>, cfg: ControllerConfig) -> Result<Self, ControlError> {
        cfg.validate()?;
        if cfg.hqp.solver == crate::config::SolverChoice::Dense {
            let (hqp, force) = crate::fast::fast_solvers(&cfg)?;
            return Self::with_solvers(model, cfg, hqp, force);
        }
        let hqp = Box::new(ClarabelHqp::new(cfg.hqp.max_iter, cfg.hqp.tolerance)?);
        let force = Box::new(ClarabelInternalForce::new(
            &cfg.contact,
            cfg.hqp.max_iter,
            cfg.hqp.tolerance,
        )?);
        Self::with_solvers(model, cfg, hqp, force)
    }

    /// Swaps in other solvers and returns the previous ones, keeping every controller state (the
    /// solvers' warm starts are theirs). For fault tests: a wrapper that fails on demand shows
    /// the reactions in closed loop. Between cycles; not for the cyclic path.
    pub fn swap_solvers(
        &mut self,
        hqp: Box<dyn HqpSolver + Send>,
        force_solver: Box<dyn InternalForceSolver + Send>,
    ) -> (
        Box<dyn HqpSolver + Send>,
        Box<dyn InternalForceSolver + Send>,
    ) {
        (
            std::mem::replace(&mut self.hqp, hqp),
            std::mem::replace(&mut self.force_solver, force_solver),
        )
    }

    /// Builds the controller with caller-provided solvers (e.g. a dense active-set HQP).
    pub fn with_solvers(
        model: Model<NJ>,
        cfg: ControllerConfig,
        hqp: Box<dyn HqpSolver + Send>,
        force_solver: Box<dyn InternalForceSolver + Send>,
    ) -> Result<Self, ControlError> {
        cfg.validate()?;
        let left = model
            .frame(&cfg.frames.left_pad)
            .map_err(|source| ControlError::Frame {
                key: "frames.left_pad",
                frame: cfg.frames.left_pad.clone(),
                source,
            })?;
        let right = model
            .frame(&cfg.frames.right_pad)
            .map_err(|source| ControlError::Frame {
                key: "frames.right_pad",
                frame: cfg.frames.right_pad.clone(),
                source,
            })?;
        let lim = model.limits();
        let margin = cfg.hqp.position_margin;
        for i in 0..NJ {
            let name = || model.joint_names().get(i).cloned().unwrap_or_default();
            if !(lim.velocity[i].is_finite() && lim.velocity[i] > 0.0) {
                return Err(ControlError::ModelLimits {
                    joint: i,
                    name: name(),
                    reason: format!("velocity limit {} must be > 0", lim.velocity[i]),
                });
            }
            if !(lim.lower[i].is_finite()
                && lim.upper[i].is_finite()
                && lim.upper[i] - lim.lower[i] > 2.0 * margin)
            {
                return Err(ControlError::ModelLimits {
                    joint: i,
                    name: name(),
                    reason: format!(
                        "position range [{}, {}] narrower than twice hqp.position_margin {margin}",
                        lim.lower[i], lim.upper[i]
                    ),
                });
            }
        }
        let q_lo = lim.lower;
        let q_hi = lim.upper;
        let qd_max = lim.velocity * cfg.hqp.velocity_scale;
        let effort = lim.effort;
        let servo_stiffness = cfg.servo.stiffness.map(|k| JointVec::from_column_slice(&k));
        // A deflection beyond what the drive's torque limit can hold is not a deflection any more
        // (the joint is pushed away); the cap also keeps the shifted box at least half its size.
        let deflection_cap = JointVec::from_fn(|i, _| {
            let range = lim.upper[i] - lim.lower[i] - 2.0 * margin;
            let held = servo_stiffness.map_or(0.0, |k| {
                cfg.safety.torque_limit_factor * effort[i].abs() / k[i]
            });
            held.min(0.25 * range).max(0.0)
        });
        let data = model.new_data();
        Ok(Self {
            period: 1.0 / cfg.rate_hz,
            q_lo_margin: q_lo.add_scalar(margin),
            q_hi_margin: q_hi.add_scalar(-margin),
            q_lo,
            q_hi,
            qd_max,
            effort,
            servo_stiffness,
            deflection_cap,
            shift_hi: JointVec::zeros(),
            shift_lo: JointVec::zeros(),
            load_ext: JointVec::zeros(),
            hqp,
            force_solver,
            observer: MomentumObserver::new(&cfg.observer),
            contact_torque: ContactTorqueFilter::new(&cfg.observer),
            grasp: GraspMaps::new(),
            object: ObjectAdmittance::new(&cfg.object_admittance),
            pid: InternalForcePid::new(&cfg.internal_force).with_ceiling(cfg.contact.f_max),
            internal: InternalAdmittance::new(&cfg.internal_admittance),
            slip: SlipGuard::new(&cfg.slip, cfg.contact.mu, cfg.contact.f_max),
            joint: JointAdmittance::new(&cfg.joint_admittance),
            phase: Phase::Idle,
            entering: false,
            ready: false,
            q_target: JointVec::zeros(),
            q_hold: JointVec::zeros(),
            q_prev: JointVec::zeros(),
            qd_est: JointVec::zeros(),
            j_pad: [SMatrix::zeros(); 2],
            jc: ContactJacobian::zeros(),
            force_mode: cfg.internal_force.mode,
            redundancy: cfg.hqp.redundancy,
            setpoint: PoseSetpoint::at(Isometry3::identity()),
            clamp_pose: Isometry3::identity(),
            rel_ref: Isometry3::identity(),
            q_d: JointVec::zeros(),
            ramp: 0.0,
            force_target: cfg.contact.f_min,
            force_sol: InternalForceSolution::default(),
            force_w_r_ok: Vector6::new(0.0, 0.0, 0.0, cfg.contact.f_min, 0.0, 0.0),
            settle: 0.0,
            phase_time: 0.0,
            move_start: [Isometry3::identity(); 2],
            opening: false,
            fault_count: 0,
            tare: false,
            sample_gap: false,
            clock: 0.0,
            sample_time: [None; 2],
            timing: SampleTiming::every_cycle(1.0 / cfg.rate_hz),
            start_target: None,
            out: Output::default(),
            pads: [left, right],
            model,
            data,
            cfg,
        })
    }

    /// Live gain change between two steps (the daemon's SIGHUP reload): from the three sections
    /// given, only eq. (8) K_a, D_a (`object.stiffness`, `object.damping`), eq. (10) k_p, k_i, k_d
    /// and the squeeze target's `constant_force`, `optimal_margin`, `min_target`
    /// (`internal_force`), and eq. (11) K_r, D_r (`internal.stiffness`, `internal.damping`) are
    /// taken; their other fields need a restart and are ignored. Every state (admittance
    /// setpoints, PID integral, weight feed-forward, squeeze target filter) is kept, so the
    /// command does not jump. Validated like the whole configuration; on an error (naming the
    /// key and value) nothing changes. Allocation-free unless it fails.
    pub fn set_live_gains(
        &mut self,
        internal_force: &crate::config::InternalForceConfig,
        object: &crate::config::ObjectAdmittanceConfig,
        internal: &crate::config::InternalAdmittanceConfig,
    ) -> Result<(), crate::ConfigError> {
        let (old_f, old_a, old_r) = (
            self.cfg.internal_force.clone(),
            self.cfg.object_admittance.clone(),
            self.cfg.internal_admittance.clone(),
        );
        {
            let f = &mut self.cfg.internal_force;
            f.kp = internal_force.kp;
            f.ki = internal_force.ki;
            f.kd = internal_force.kd;
            f.constant_force = internal_force.constant_force;
            f.optimal_margin = internal_force.optimal_margin;
            f.min_target = internal_force.min_target;
            self.cfg.object_admittance.stiffness = object.stiffness;
            self.cfg.object_admittance.damping = object.damping;
            self.cfg.internal_admittance.stiffness = internal.stiffness;
            self.cfg.internal_admittance.damping = internal.damping;
        }
        if let Err(e) = self.cfg.validate() {
            self.cfg.internal_force = old_f;
            self.cfg.object_admittance = old_a;
            self.cfg.internal_admittance = old_r;
            return Err(e);
        }
        let f = &self.cfg.internal_force;
        self.pid.set_gains(f.kp, f.ki, f.kd);
        let a = &self.cfg.object_admittance;
        self.object.set_gains(&a.stiffness, &a.damping);
        let r = &self.cfg.internal_admittance;
        self.internal.set_gains(&r.stiffness, &r.damping);
        Ok(())
    }

    /// The robot model.
    pub fn model(&self) -> &Model<NJ> {
        &self.model
    }

    /// The validated configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The last output.
    pub fn output(&self) -> &Output {
        &self.out
    }

    /// The pad frames (left, right).
    pub fn pad_frames(&self) -> [FrameId; 2] {
        self.pads
    }

    /// The joint targets the drives hold at start-up (their 0x607A, or the position at the
    /// enable): the first step starts from them instead of the measured position. A position
    /// servo under load deflects, so the measured position differs from the target it holds (the
    /// gravity sag of the arm, the squeeze of a clamped object); stepping the target to the
    /// measured position would remove that deflection — a jump, then a sag. Effective before the
    /// first [`step`](Self::step) only; non-finite entries fall back to the measurement.
    pub fn set_start_targets(&mut self, q: &JointVec) {
        if !self.ready {
            self.start_target = Some(*q);
        }
    }

    /// The pad normal forces (left, right; N) if both pads press with at least
    /// `approach.contact_force` — the controller's own definition of contact, the test of
    /// [`adopt_clamp`](Self::adopt_clamp) — else [`AdoptError::NotClamped`]. Only the F/T
    /// wrenches are read (not the joints): the start-up asks it before it touches a drive that
    /// holds nothing.
    pub fn clamped_pad_forces(&self, m: &Measurements) -> Result<[f64; 2], AdoptError> {
        let threshold = self.cfg.approach.contact_force;
        let fx = |i: usize| {
            let w = &m.wrench[i];
            if m.wrench_valid[i] && w.iter().all(|v| v.is_finite()) {
                w[FX]
            } else {
                f64::NAN
            }
        };
        let (left, right) = (fx(0), fx(1));
        if left >= threshold && right >= threshold {
            Ok([left, right])
        } else {
            Err(AdoptError::NotClamped {
                left,
                right,
                threshold,
            })
        }
    }

    /// Takes over an object that is already clamped (the daemon restarted while the drives kept
    /// holding it): from the measured pad wrenches `m.wrench` at the pad poses of `m.q`, the
    /// controller enters Clamped directly, as the Squeeze → Clamped transition would, without
    /// approach or squeeze ramp: object setpoint and clamp pose = the current object pose
    /// estimate (eq. 3–4), internal reference = the current relative pad pose (eq. 11), the
    /// squeeze target and its filter start at the measured squeeze W_r,x (eq. 9–10 continue from
    /// it, so the squeeze does not drop), the PID integral is cleared (eq. 10), the weight
    /// feed-forward latches the measured object wrench, the joint admittance's reference is `m.q`
    /// (eq. 13), and the joint targets start from [`set_start_targets`](Self::set_start_targets).
    /// Refused (nothing changes) unless both pads press with at least
    /// `approach.contact_force` — the controller's own definition of contact — and the grasp is
    /// valid. Only before the first clamp (phase Idle or Hold).
    pub fn adopt_clamp(&mut self, m: &Measurements) -> Result<AdoptedClamp, AdoptError> {
        if !matches!(self.phase, Phase::Idle | Phase::Hold) {
            return Err(AdoptError::Busy { phase: self.phase });
        }
        let [left, right] = self.clamped_pad_forces(m)?;
        if !m.q.iter().all(|v| v.is_finite()) {
            return Err(AdoptError::NotClamped {
                left,
                right,
                threshold: self.cfg.approach.contact_force,
            });
        }
        self.model.update_kinematics(&mut self.data, &m.q);
        let pose = [
            self.model.frame_pose(&self.data, self.pads[0]),
            self.model.frame_pose(&self.data, self.pads[1]),
        ];
        let grasp = self.grasp.update(&pose[0], &pose[1], &self.cfg.grasp);
        if !grasp.is_valid() {
            return Err(AdoptError::GraspInvalid);
        }
        let w_c = [
            pad_to_base(&pose[0], &m.wrench[0]),
            pad_to_base(&pose[1], &m.wrench[1]),
        ];
        let mut w_c12 = Vec12::zeros();
        w_c12.fixed_rows_mut::<6>(0).copy_from(&w_c[0]);
        w_c12.fixed_rows_mut::<6>(6).copy_from(&w_c[1]);
        let (w_a, w_r) = self.grasp.split_wrench(&w_c12);
        let x_a = self.grasp.object_pose();
        let squeeze = w_r[FX];
        // The joint targets: what the drives hold, as for the first step.
        let start = self.start_target.take().unwrap_or(m.q);
        let start = JointVec::from_fn(|i, _| {
            if start[i].is_finite() {
                start[i]
            } else {
                m.q[i]
            }
        });
        self.ready = true;
        self.q_target = start.sup(&self.q_lo).inf(&self.q_hi);
        self.q_hold = self.q_target;
        self.q_prev = m.q;
        self.qd_est = JointVec::zeros();
        self.sample_gap = true;
        // The Squeeze entry and the Squeeze → Clamped transition in one.
        self.setpoint = PoseSetpoint::at(x_a);
        self.clamp_pose = x_a;
        self.rel_ref = relative_pose(&pose[0], &pose[1]);
        self.pid.reset();
        self.slip.adopt();
        self.object.reset_weight(&w_a);
        self.object.latch_weight();
        self.ramp = squeeze.max(0.0);
        self.force_target = squeeze.max(self.cfg.internal_force.min_target);
        self.force_w_r_ok = Vector6::new(0.0, 0.0, 0.0, squeeze, 0.0, 0.0);
        self.settle = 0.0;
        self.q_d = m.q;
        self.joint.reset();
        self.fault_count = 0;
        self.phase = Phase::Clamped;
        self.entering = false;
        self.phase_time = 0.0;
        Ok(AdoptedClamp {
            squeeze,
            pad_force: [left, right],
            object_pose: x_a,
        })
    }

    fn enter(&mut self, phase: Phase) {
        if matches!(phase, Phase::Hold | Phase::Idle) {
            self.q_hold = self.q_target;
        }
        self.phase = phase;
        self.entering = true;
        self.phase_time = 0.0;
        self.object.reset_motion();
        self.internal.reset_motion();
    }

    /// Applies an operator command. Rejected commands leave the controller unchanged.
    pub fn command(&mut self, cmd: Command) -> Result<(), CommandError> {
        let not_allowed = |command| {
            Err(CommandError::NotAllowed {
                command,
                phase: self.phase,
            })
        };
        match cmd {
            Command::Clamp => match self.phase {
                Phase::Idle | Phase::Hold => {
                    self.enter(Phase::Approach);
                    Ok(())
                }
                _ => not_allowed("clamp"),
            },
            Command::Release => match self.phase {
                Phase::Approach => {
                    self.enter(Phase::Hold);
                    Ok(())
                }
                Phase::Squeeze | Phase::Clamped => {
                    self.enter(Phase::Release);
                    Ok(())
                }
                _ => not_allowed("release"),
            },
            Command::Hold => {
                self.enter(Phase::Hold);
                Ok(())
            }
            Command::SetObjectPose(pose) => {
                if self.phase != Phase::Clamped {
                    return not_allowed("set object pose");
                }
                let finite = pose
                    .translation
                    .vector
                    .iter()
                    .chain(pose.rotation.coords.iter())
                    .all(|v| v.is_finite());
                if !finite {
                    return Err(CommandError::BadPose {
                        reason: "non-finite pose",
                    });
                }
                let off = (pose.translation.vector - self.clamp_pose.translation.vector).norm();
                if off > self.cfg.object_admittance.max_pose_offset {
                    return Err(CommandError::BadPose {
                        reason: "farther than object_admittance.max_pose_offset from the clamp pose",
                    });
                }
                self.setpoint.goal = pose;
                Ok(())
            }
            Command::SetForceMode(mode) => {
                self.force_mode = mode;
                Ok(())
            }
            Command::SetRedundancy(r) => {
                self.redundancy = r;
                Ok(())
            }
            Command::TareObject => {
                if self.phase != Phase::Clamped {
                    return not_allowed("tare object");
                }
                self.tare = true;
                Ok(())
            }
            Command::ExpectLoad(mass_kg) => {
                if !(mass_kg.is_finite() && (0.0..=MAX_EXPECTED_MASS_KG).contains(&mass_kg)) {
                    return Err(CommandError::BadLoad { mass_kg });
                }
                let now = matches!(self.phase, Phase::Squeeze | Phase::Clamped);
                self.slip.expect_load(mass_kg, now);
                Ok(())
            }
        }
    }

    fn fault_joint(&mut self, j: usize) {
        if self.out.fault_joint.is_none() {
            self.out.fault_joint = Some(j as u8);
        }
    }

    /// Checks the inputs; returns None if the cycle cannot be computed (q or dt unusable).
    fn check_inputs(&mut self, m: &Measurements) -> Option<Inputs> {
        let s = self.cfg.safety.clone();
        let dt_ok = m.dt.is_finite() && m.dt > 0.0 && m.dt <= self.cfg.max_dt;
        if !dt_ok {
            self.out.flags.insert(Flags::INPUT_DT);
        }
        if let Some(j) = m.q.iter().position(|v| !v.is_finite()) {
            self.out.flags.insert(Flags::INPUT_Q);
            self.fault_joint(j);
            return None;
        }
        if !dt_ok {
            return None;
        }
        let dt = m.dt;
        for i in 0..NJ {
            if m.q[i] < self.q_lo[i] - s.position_tolerance
                || m.q[i] > self.q_hi[i] + s.position_tolerance
            {
                self.out.flags.insert(Flags::Q_OUT_OF_RANGE);
                self.fault_joint(i);
            }
        }
        // Velocity estimate (kept up to date even when q̇ is measured, so a fallback is smooth).
        if self.ready && !self.sample_gap {
            let a = 1.0
                - (-2.0 * std::f64::consts::PI * self.cfg.observer.velocity_cutoff_hz * dt).exp();
            let raw = (m.q - self.q_prev) / dt;
            self.qd_est += a * (raw - self.qd_est);
        }
        self.q_prev = m.q;
        self.sample_gap = false;
        let qd = match m.qd {
            Some(v) if v.iter().all(|x| x.is_finite()) => v,
            Some(v) => {
                self.out.flags.insert(Flags::INPUT_QD);
                if let Some(j) = v.iter().position(|x| !x.is_finite()) {
                    self.fault_joint(j);
                }
                self.qd_est
            }
            None => self.qd_est,
        };
        let mut tau_ok = true;
        for i in 0..NJ {
            if !m.tau[i].is_finite() || m.tau[i].abs() > s.torque_limit_factor * self.effort[i] {
                tau_ok = false;
                self.fault_joint(i);
            }
        }
        if !tau_ok {
            self.out.flags.insert(Flags::INPUT_TAU);
        }
        let mut wrench_ok = [true; 2];
        let mut wrench = [Vector6::zeros(); 2];
        for i in 0..2 {
            let w = &m.wrench[i];
            let ok = m.wrench_valid[i]
                && w.iter().all(|v| v.is_finite())
                && w.fixed_rows::<3>(3).norm() <= s.wrench_force_limit
                && w.fixed_rows::<3>(0).norm() <= s.wrench_moment_limit;
            wrench_ok[i] = ok;
            if ok {
                wrench[i] = *w;
            } else {
                self.out.flags.insert(if i == 0 {
                    Flags::INPUT_WRENCH_LEFT
                } else {
                    Flags::INPUT_WRENCH_RIGHT
                });
            }
        }
        self.timing = self.sample_timing(m, &wrench_ok, dt);
        Some(Inputs {
            q: m.q,
            qd,
            tau_ok,
            tau: m.tau,
            wrench_ok,
            wrench,
            dt,
        })
    }

    /// When each pad's wrench sample was taken (`Measurements::wrench_age`) and whether it is new
    /// since the last cycle: a held sample of a sensor slower than the loop is not new, and its
    /// F/T quantities are neither differenced, integrated nor filtered again (eq. 10, 12, the
    /// slip guard). An unusable wrench is no new sample; the next usable one spans the gap.
    fn sample_timing(&mut self, m: &Measurements, ok: &[bool; 2], dt: f64) -> SampleTiming {
        self.clock += dt;
        let mut t = SampleTiming::every_cycle(dt);
        for i in 0..2 {
            let age = m.wrench_age[i];
            let age = if age.is_finite() && age > 0.0 {
                age
            } else {
                0.0
            };
            let lag = (age / dt).round();
            t.lag[i] = if lag < OBSERVER_HISTORY as f64 {
                lag as usize
            } else {
                OBSERVER_HISTORY - 1
            };
            let taken = self.clock - age;
            match self.sample_time[i] {
                _ if !ok[i] => t.fresh[i] = false,
                Some(prev) if taken <= prev + 0.5 * dt => t.fresh[i] = false,
                Some(prev) => {
                    t.interval[i] = (taken - prev).max(dt);
                    self.sample_time[i] = Some(taken);
                }
                None => self.sample_time[i] = Some(taken),
            }
        }
        t
    }

    /// Counts a serious fault; after `safety.fault_cycles` consecutive ones the phase drops to Hold.
    fn serious_fault(&mut self) {
        self.fault_count += 1;
        if self.fault_count > self.cfg.safety.fault_cycles
            && !matches!(self.phase, Phase::Hold | Phase::Idle)
        {
            self.enter(Phase::Hold);
            self.out.flags.insert(Flags::FAULT_HOLD);
        }
    }

    /// Immediate drop to Hold (a fault that makes the current phase meaningless).
    fn abort_to_hold(&mut self, flag: Flags) {
        self.out.flags.insert(flag | Flags::FAULT_HOLD);
        self.enter(Phase::Hold);
    }

    /// One control cycle. See the module docs; never panics.
    pub fn step(&mut self, m: &Measurements) -> &Output {
        self.out.flags = Flags::empty();
        self.out.fault_joint = None;
        self.out.cycle = self.out.cycle.wrapping_add(1);
        let Some(inp) = self.check_inputs(m) else {
            // Reaction: hold the last safe target, zero velocity; count towards Hold.
            self.serious_fault();
            self.observer.mark_gap();
            self.contact_torque.mark_gap();
            self.sample_gap = true;
            self.out.qd_cmd = JointVec::zeros();
            self.out.q_target = self.q_target;
            self.out.phase = self.phase;
            return &self.out;
        };
        if !self.ready {
            self.ready = true;
            let start = self.start_target.take().unwrap_or(inp.q);
            let start = JointVec::from_fn(|i, _| {
                if start[i].is_finite() {
                    start[i]
                } else {
                    inp.q[i]
                }
            });
            self.q_target = start.sup(&self.q_lo).inf(&self.q_hi);
            self.q_hold = self.q_target;
            self.qd_est = JointVec::zeros();
        }
        let q_prev_target = self.q_target;
        let dt = inp.dt;
        let mut serious = false;
        let mut d = Diagnostics {
            force_mode: self.force_mode,
            redundancy: self.redundancy,
            ..self.out.diag
        };
        d.qd = inp.qd;
        d.qp_level1 = QpReport::default();
        d.qp_level2 = QpReport::default();
        d.qp_force = QpReport::default();
        // Quantities only some phases compute are zero when not computed this cycle.
        d.x_a_err = Vector6::zeros();
        d.x_r_err = Vector6::zeros();
        d.xd_a_c = Vector6::zeros();
        d.xd_r_c = Vector6::zeros();
        d.w_r_target = Vector6::zeros();
        d.force_violation = 0.0;
        d.opening = false;

        // Kinematics and grasp maps (eq. 3–6).
        self.model.update_kinematics(&mut self.data, &inp.q);
        let pose = [
            self.model.frame_pose(&self.data, self.pads[0]),
            self.model.frame_pose(&self.data, self.pads[1]),
        ];
        self.model
            .frame_jacobian(&self.data, self.pads[0], &mut self.j_pad[0]);
        self.model
            .frame_jacobian(&self.data, self.pads[1], &mut self.j_pad[1]);
        self.jc
            .fixed_view_mut::<6, NJ>(0, 0)
            .copy_from(&self.j_pad[0]);
        self.jc
            .fixed_view_mut::<6, NJ>(6, 0)
            .copy_from(&self.j_pad[1]);
        let grasp = self.grasp.update(&pose[0], &pose[1], &self.cfg.grasp);
        d.grasp = grasp;
        d.grasp_condition = self.grasp.condition;
        let w_c = [
            pad_to_base(&pose[0], &inp.wrench[0]),
            pad_to_base(&pose[1], &inp.wrench[1]),
        ];
        d.w_c = w_c;
        let mut w_c12 = Vec12::zeros();
        w_c12.fixed_rows_mut::<6>(0).copy_from(&w_c[0]);
        w_c12.fixed_rows_mut::<6>(6).copy_from(&w_c[1]);
        let (w_a, w_r) = self.grasp.split_wrench(&w_c12);
        d.w_a = w_a;
        d.w_r = w_r;
        // The measured squeeze only from two valid pad wrenches: with one F/T sample stale or
        // out of range its wrench is zero here, and the status would report a squeeze of 0 N
        // for a cycle (seen over vcan in the loaded HIL guest: `ctl status` 0.0 N while the pads
        // pressed with 59 N). The last measured value stands meanwhile.
        if inp.wrench_ok[0] && inp.wrench_ok[1] {
            d.squeeze_force = w_r[FX];
        }
        let xd_c = self.jc * inp.qd;
        let (xd_a, xd_r) = self.grasp.split_twist(&xd_c);
        d.xd_a = xd_a;
        d.xd_r = xd_r;
        d.x_a = self.grasp.object_pose();

        // Observer (eq. 12).
        if inp.tau_ok {
            self.observer
                .update(&self.model, &mut self.data, &inp.q, &inp.qd, &inp.tau, dt);
            self.contact_torque
                .update_sampled(&self.jc, &w_c12, dt, &self.timing);
        } else {
            self.observer.mark_gap();
            self.contact_torque.mark_gap();
        }
        // The split compares each arm's F/T term with τ̂_ext of its sample's time (a held sample
        // of a slower sensor is that many cycles old).
        self.contact_torque
            .remember(self.observer.estimate(), &self.timing);
        d.tau_ext = *self.observer.estimate();
        // τ̂_l with the F/T term at the observer's bandwidth (beyond the paper, see
        // `ContactTorqueFilter`): the literal split passes every fast contact-force change to
        // eq. (13) as an arm disturbance.
        d.tau_l = self.contact_torque.arm_disturbance(&d.tau_ext);

        let in_contact_phase =
            matches!(self.phase, Phase::Squeeze | Phase::Clamped | Phase::Release);
        let force_phase = matches!(
            self.phase,
            Phase::Approach | Phase::Squeeze | Phase::Clamped | Phase::Release
        );
        // Without both wrenches the force loops are blind: hold the last target (zero velocity) and
        // count towards Hold.
        let blind = force_phase && !(inp.wrench_ok[0] && inp.wrench_ok[1]);
        if blind {
            serious = true;
        }
        if in_contact_phase && !grasp.is_valid() {
            self.out.flags.insert(Flags::GRASP_INVALID);
            serious = true;
        }

        // Phase logic: a task command (or None = hold) and the joint admittance velocity.
        let mut xd_cmd: Option<TaskVec> = None;
        let mut qd_c = JointVec::zeros();
        self.phase_time += dt;
        let local_fx = [inp.wrench[0][FX], inp.wrench[1][FX]];
        match self.phase {
            _ if blind => {}
            Phase::Idle | Phase::Hold => {
                self.entering = false;
            }
            Phase::Approach => {
                if self.entering {
                    self.entering = false;
                    self.move_start = pose;
                }
                let mut cmd = TaskVec::zeros();
                let mut touching = 0;
                let mut travelled_out = false;
                for i in 0..2 {
                    let n = self.move_start[i].rotation * nalgebra::Vector3::x();
                    let travel = (pose[i].translation.vector
                        - self.move_start[i].translation.vector)
                        .dot(&n);
                    if local_fx[i] >= self.cfg.approach.contact_force {
                        touching += 1;
                    } else {
                        let v = n * self.cfg.approach.speed;
                        cmd.fixed_rows_mut::<3>(6 * i + 3).copy_from(&v);
                        if travel > self.cfg.approach.max_distance {
                            travelled_out = true;
                        }
                    }
                }
                if travelled_out {
                    self.abort_to_hold(Flags::APPROACH_FAILED);
                } else if touching == 2 && inp.wrench_ok[0] && inp.wrench_ok[1] {
                    self.enter(Phase::Squeeze);
                } else {
                    xd_cmd = Some(cmd);
                }
            }
            Phase::Squeeze => {
                if self.entering {
                    self.entering = false;
                    self.setpoint = PoseSetpoint::at(d.x_a);
                    self.clamp_pose = d.x_a;
                    self.rel_ref = relative_pose(&pose[0], &pose[1]);
                    self.pid.reset();
                    self.slip.reset();
                    self.object.reset_weight(&w_a);
                    self.ramp = w_r[FX].max(0.0);
                    self.settle = 0.0;
                    self.force_target = self
                        .cfg
                        .internal_force
                        .constant_force
                        .max(self.cfg.internal_force.min_target);
                }
                self.object.track_weight(&w_a, dt);
                // The ramp goes to the pre-load (optimized mode) or the constant force; eq. (9)
                // takes over in Clamped (see `SqueezeConfig::preload`).
                let goal = match self.force_mode {
                    ForceMode::Optimized => {
                        let g = self
                            .cfg
                            .squeeze
                            .preload
                            .max(self.cfg.internal_force.min_target);
                        d.w_r_opt = Vector6::new(0.0, 0.0, 0.0, g, 0.0, 0.0);
                        self.force_target = g;
                        g
                    }
                    ForceMode::Constant => self.squeeze_goal(&w_a, &mut d, dt),
                };
                self.ramp = (self.ramp + self.cfg.squeeze.ramp_rate * dt).min(goal);
                let xd_r_c = self.internal_loop(self.ramp, &w_r, &xd_r, &pose, &mut d, dt);
                d.x_a_err = pose_error(&d.x_a, &self.setpoint.current);
                let xd_a_c = self.object.hold(&d.x_a_err, &Vector6::zeros());
                xd_cmd = Some(self.task_command(&xd_a_c, &xd_r_c, &mut d));
                // Settled: the ramp has reached the goal and the squeeze tracks it, both within the
                // tolerance (an optimized goal moves with the measured load, so "equal" never lasts).
                let tol = self.cfg.squeeze.tolerance;
                if goal - self.ramp < tol && (w_r[FX] - goal).abs() < tol {
                    self.settle += dt;
                } else {
                    self.settle = 0.0;
                }
                if self.settle >= self.cfg.squeeze.settle_time {
                    // Entry into Clamped is initialized here, so commands issued right after the
                    // transition (e.g. a new object pose) apply to the clamped state.
                    self.enter(Phase::Clamped);
                    self.entering = false;
                    self.setpoint = PoseSetpoint::at(d.x_a);
                    self.clamp_pose = d.x_a;
                    self.q_d = inp.q;
                    self.joint.reset();
                    self.object.latch_weight();
                } else if self.phase_time > self.cfg.squeeze.timeout {
                    self.abort_to_hold(Flags::SQUEEZE_TIMEOUT);
                }
            }
            Phase::Clamped => {
                self.entering = false;
                self.object.track_weight(&w_a, dt);
                if self.tare {
                    self.tare = false;
                    self.object.latch_weight();
                }
                if local_fx[0] < self.cfg.safety.contact_lost_force
                    || local_fx[1] < self.cfg.safety.contact_lost_force
                {
                    self.out.flags.insert(Flags::CONTACT_LOST);
                    serious = true;
                }
                let goal = self.squeeze_goal(&w_a, &mut d, dt);
                let action = self.slip.update(
                    &inp.wrench,
                    &w_a,
                    w_r[FX],
                    goal,
                    self.cfg.internal_force.optimal_margin,
                    self.force_mode == ForceMode::Optimized,
                    dt,
                    &self.timing,
                );
                self.slip.observe_lift(d.x_a.translation.vector.z, dt);
                if action.latch_weight {
                    self.object.latch_weight();
                }
                self.object
                    .follow_weight(&w_a, self.slip.status().expected_load);
                let st = *self.slip.status();
                if st.event {
                    self.out.flags.insert(Flags::SLIP);
                }
                if st.lost {
                    self.out.flags.insert(Flags::SLIP_LOST);
                    serious = true;
                }
                d.slip = st;
                // On its support the object's load is unknown (the pads feel the support's drag):
                // eq. (9) takes over from the pre-load only once the pads carry it, so a lift
                // finds at least the pre-load's squeeze (beyond the paper).
                let support = if self.force_mode == ForceMode::Optimized && self.slip.on_support() {
                    self.cfg.squeeze.preload
                } else {
                    0.0
                };
                let goal = goal
                    .max(action.floor)
                    .max(support)
                    .min(self.cfg.contact.f_max);
                self.ramp = goal;
                let xd_r_c = self.internal_loop(goal, &w_r, &xd_r, &pose, &mut d, dt);
                let xd_a_d = self.setpoint.advance(
                    dt,
                    self.cfg.object_admittance.max_pose_speed,
                    self.cfg.object_admittance.max_pose_angular_speed,
                );
                d.x_a_err = pose_error(&d.x_a, &self.setpoint.current);
                let xd_a_c = self.object.command(&w_a, &d.x_a_err, &xd_a_d, dt);
                xd_cmd = Some(self.task_command(&xd_a_c, &xd_r_c, &mut d));
                qd_c = *self.joint.update(&d.tau_l, &inp.q, &self.q_d, dt);
            }
            Phase::Release => {
                if self.entering {
                    self.entering = false;
                    self.opening = false;
                    self.ramp = self.ramp.max(w_r[FX]);
                }
                if !self.opening {
                    let open_force = self.cfg.release.open_force;
                    self.ramp = (self.ramp - self.cfg.release.ramp_rate * dt).max(open_force);
                    let xd_r_c = self.internal_loop(self.ramp, &w_r, &xd_r, &pose, &mut d, dt);
                    d.x_a_err = pose_error(&d.x_a, &self.setpoint.current);
                    let xd_a_c = self.object.hold(&d.x_a_err, &Vector6::zeros());
                    xd_cmd = Some(self.task_command(&xd_a_c, &xd_r_c, &mut d));
                    if self.ramp <= open_force && w_r[FX] <= open_force + self.cfg.squeeze.tolerance
                    {
                        self.opening = true;
                        self.move_start = pose;
                    }
                } else {
                    let mut cmd = TaskVec::zeros();
                    let mut done = 0;
                    for i in 0..2 {
                        let n = self.move_start[i].rotation * nalgebra::Vector3::x();
                        let travel = -(pose[i].translation.vector
                            - self.move_start[i].translation.vector)
                            .dot(&n);
                        if travel >= self.cfg.release.open_distance {
                            done += 1;
                        } else {
                            cmd.fixed_rows_mut::<3>(6 * i + 3)
                                .copy_from(&(-n * self.cfg.release.speed));
                        }
                    }
                    if done == 2 {
                        self.enter(Phase::Idle);
                    } else {
                        xd_cmd = Some(cmd);
                    }
                }
                d.opening = self.opening;
            }
        }
        d.x_a_d = self.setpoint.current;
        d.qd_c = qd_c;
        d.weight = self.object.weight();

        // Redundancy resolution (eq. 14–15 or a baseline) and integration. The position box is
        // shifted by the predicted servo deflection, so the true joint stays inside it.
        self.update_deflection(dt);
        d.deflection = self.shift_hi - self.shift_lo;
        let bounds = JointBounds::compute_braking(
            &self.q_target,
            &(self.q_lo_margin + self.shift_lo),
            &(self.q_hi_margin - self.shift_hi),
            &self.qd_max,
            self.period,
            self.cfg.hqp.limit_approach_time,
        );
        d.bound_lower = bounds.lower;
        d.bound_upper = bounds.upper;
        let mut qd = JointVec::zeros();
        if let Some(xd_cmd) = xd_cmd.filter(|_| !matches!(self.phase, Phase::Idle | Phase::Hold)) {
            d.xd_cmd = xd_cmd;
            if !self.resolve(&xd_cmd, &qd_c, &bounds, &mut qd, &mut d) {
                serious = true;
            }
        } else {
            d.xd_cmd = TaskVec::zeros();
            d.qd_1 = JointVec::zeros();
        }
        let (joint, over) = bounds.clamp(&mut qd);
        if over > CLIP_TOLERANCE {
            self.out.flags.insert(Flags::VELOCITY_CLIPPED);
            self.fault_joint(joint);
        }
        d.qd_cmd = qd;
        let mut q_new = if matches!(self.phase, Phase::Idle | Phase::Hold) {
            self.q_hold
        } else {
            self.q_target + qd * self.period
        };
        // Last line of defence: URDF limits and |Δq| ≤ q̇_max Δt relative to the previous target.
        for i in 0..NJ {
            let step_max = self.qd_max[i] * self.period * (1.0 + 1e-9);
            let lim = (q_new[i] - q_prev_target[i]).clamp(-step_max, step_max);
            let v = (q_prev_target[i] + lim).clamp(self.q_lo[i], self.q_hi[i]);
            let v = if v.is_finite() { v } else { q_prev_target[i] };
            if (v - q_new[i]).abs() > 1e-9 || !q_new[i].is_finite() {
                self.out.flags.insert(Flags::LIMIT_CLAMP);
                self.fault_joint(i);
            }
            q_new[i] = v;
        }
        for i in 0..NJ {
            if (q_new[i] - inp.q[i]).abs() > self.cfg.safety.tracking_limit {
                self.out.flags.insert(Flags::TRACKING);
                self.fault_joint(i);
                break;
            }
        }
        self.q_target = q_new;
        if matches!(self.phase, Phase::Idle | Phase::Hold) {
            self.q_hold = q_new;
        }

        if serious {
            self.serious_fault();
        } else {
            self.fault_count = 0;
        }
        d.squeeze_target = self.ramp;
        self.out.ready = true;
        self.out.q_target = q_new;
        self.out.qd_cmd = (q_new - q_prev_target) / self.period;
        self.out.phase = self.phase;
        self.out.diag = d;
        &self.out
    }

    /// The predicted static deflection of each servo and the shifts of the position bounds of
    /// eq. (14)–(15) it implies (`docs/controller.md`, "Bounds"). A position servo of stiffness k
    /// holding its target against a load settles at q = q_target + δ with
    /// δ = (τ_ext − G(q)) / k — or τ_ext / k if the drive adds a gravity feed-forward
    /// (`servo.gravity_feedforward`). τ_ext comes from eq. (12): its one-cycle estimate τ̄_ext
    /// low-passed at `servo.load_filter_tau` (the observer's τ̂_ext lags by 1/K, 20 ms, too slow
    /// for a rising push); it already contains the contact wrenches (−J_cᵀW_c, eq. 2) and any push
    /// on the arm. G(q) is the observer's; in steady state τ_ext − G = −τ (the measured drive
    /// torque), so a wrong model mass cancels. δ > 0 tightens the upper bound by δ, δ < 0 the lower
    /// bound by −δ; the other bound is never loosened. Each shift rises towards its value at most
    /// `servo.tighten_rate` and falls at most `servo.release_rate` per second (an envelope of the
    /// estimate's noise; a glitch cannot make the bounds jump), and is capped (`deflection_cap`).
    /// A non-finite estimate keeps the last shifts. A few flops per joint.
    fn update_deflection(&mut self, dt: f64) {
        let Some(k) = self.servo_stiffness else {
            return;
        };
        let s = &self.cfg.servo;
        let a = crate::lowpass_gain(dt, s.load_filter_tau);
        let raw = self.observer.instantaneous();
        let g = self.observer.gravity();
        let (up, down) = (s.tighten_rate * dt, s.release_rate * dt);
        for i in 0..NJ {
            let next = self.load_ext[i] + a * (raw[i] - self.load_ext[i]);
            if !next.is_finite() {
                continue;
            }
            self.load_ext[i] = next;
            let load = if s.gravity_feedforward {
                next
            } else {
                next - g[i]
            };
            let delta = load / k[i];
            if !delta.is_finite() {
                continue;
            }
            let delta = delta.clamp(-self.deflection_cap[i], self.deflection_cap[i]);
            self.shift_hi[i] += (delta.max(0.0) - self.shift_hi[i]).clamp(-down, up);
            self.shift_lo[i] += ((-delta).max(0.0) - self.shift_lo[i]).clamp(-down, up);
        }
    }

    /// Squeeze target of this cycle: eq. (9)'s optimum + margin (optimized mode), or the constant.
    fn squeeze_goal(&mut self, w_a: &Vector6<f64>, d: &mut Diagnostics, dt: f64) -> f64 {
        let f = &self.cfg.internal_force;
        let c = &self.cfg.contact;
        match self.force_mode {
            ForceMode::Constant => {
                d.w_r_opt = Vector6::new(0.0, 0.0, 0.0, f.constant_force, 0.0, 0.0);
                f.constant_force
            }
            ForceMode::Optimized => {
                let mut problem = InternalForceProblem::from_grasp(&self.grasp, w_a);
                // μ_used = min(μ_cfg, s μ̂) (slip guard): |f_t| ≤ μ_used f_n is |k f_t| ≤ μ_cfg f_n
                // with k = μ_cfg / μ_used, so the tangential rows are scaled by k (exact; the
                // solvers keep their μ_cfg).
                for i in 0..2 {
                    let used = self.slip.mu_used(i);
                    if used > 0.0 && used < c.mu[i] {
                        let k = c.mu[i] / used;
                        for r in 4..6 {
                            problem.c[i][r] *= k;
                            for col in 0..6 {
                                problem.l[i][(r, col)] *= k;
                            }
                        }
                    }
                }
                let report = self.force_solver.solve(&problem, &mut self.force_sol);
                d.qp_force = report;
                if report.status.is_ok() {
                    d.force_violation =
                        constraint_violation(c, 0, &self.force_sol.contacts_local[0]).max(
                            constraint_violation(c, 1, &self.force_sol.contacts_local[1]),
                        );
                    self.force_w_r_ok = self.force_sol.w_r;
                    let raw = self.force_sol.w_r[FX] + f.optimal_margin;
                    if raw > c.f_max {
                        self.out.flags.insert(Flags::FORCE_LIMITED);
                    }
                    let raw = raw.max(f.min_target).min(c.f_max);
                    let a = crate::lowpass_gain(dt, f.target_filter_tau);
                    // Rise at once (slip protection), decay through the filter.
                    self.force_target = if raw > self.force_target {
                        raw
                    } else {
                        self.force_target + a * (raw - self.force_target)
                    };
                } else if report.status == QpStatus::Infeasible {
                    // No internal wrench within `f_max` satisfies the friction cones and the CoP
                    // rows: the load is beyond the modelled friction capacity. That is a fact about
                    // the load, not a solver failure, and keeping the last (lower) target would let
                    // the object slip: squeeze at the limit at once, pure squeeze (beyond the paper,
                    // which does not say what happens then).
                    self.out.flags.insert(Flags::FORCE_LIMITED);
                    self.out.flags.insert(Flags::FORCE_INFEASIBLE);
                    self.force_sol.w_r = Vector6::new(0.0, 0.0, 0.0, c.f_max, 0.0, 0.0);
                    self.force_target = c.f_max;
                } else {
                    // A numerical failure: keep the last target and the last solved wrench (what
                    // the failed solver left behind is not used); a lasting one becomes a fault in
                    // the daemon.
                    self.out.flags.insert(Flags::QP_FORCE);
                    self.force_sol.w_r = self.force_w_r_ok;
                }
                d.w_r_opt = self.force_sol.w_r;
                self.force_target
            }
        }
    }

    /// Eq. (10) + eq. (11) for the squeeze target `target` → ẋ_r,c.
    fn internal_loop(
        &mut self,
        target: f64,
        w_r: &Vector6<f64>,
        xd_r: &Vector6<f64>,
        pose: &[Isometry3<f64>; 2],
        d: &mut Diagnostics,
        dt: f64,
    ) -> Vector6<f64> {
        let mut w_r_d = match (self.force_mode, self.phase) {
            (ForceMode::Optimized, Phase::Clamped) => self.force_sol.w_r,
            _ => Vector6::zeros(),
        };
        w_r_d[FX] = target;
        let fresh = self.timing.any_fresh();
        let w_star = self
            .pid
            .update_sampled(&w_r_d, w_r[FX], xd_r[FX], dt, fresh);
        d.w_r_target = w_star;
        d.x_r_err = relative_pose_error(&pose[0], &pose[1], &self.rel_ref);
        let xd_r_c = self
            .internal
            .command(w_r, &w_star, &d.x_r_err, &Vector6::zeros(), dt);
        self.pid.set_saturated(self.internal.saturation(&xd_r_c));
        d.xd_r_c = xd_r_c;
        xd_r_c
    }

    /// ẋ_cmd = Qᵀ[ẋ_a,c; ẋ_r,c] (eq. 14 with eq. 6).
    fn task_command(
        &self,
        xd_a_c: &Vector6<f64>,
        xd_r_c: &Vector6<f64>,
        d: &mut Diagnostics,
    ) -> TaskVec {
        d.xd_a_c = *xd_a_c;
        d.xd_r_c = *xd_r_c;
        self.grasp.contact_twists(xd_a_c, xd_r_c)
    }

    /// Joint velocities for the task command; false if the primary solve failed (q̇ = 0 then).
    fn resolve(
        &mut self,
        xd_cmd: &TaskVec,
        qd_c: &JointVec,
        bounds: &JointBounds,
        qd: &mut JointVec,
        d: &mut Diagnostics,
    ) -> bool {
        let rho = self.cfg.hqp.rho;
        match self.redundancy {
            Redundancy::Hqp => {
                let mut qd1 = JointVec::zeros();
                d.qp_level1 =
                    self.hqp
                        .level1(&self.jc, xd_cmd, rho, &JointVec::zeros(), bounds, &mut qd1);
                if !d.qp_level1.status.is_ok() {
                    self.out.flags.insert(Flags::QP_LEVEL1);
                    qd.fill(0.0);
                    d.qd_1 = JointVec::zeros();
                    return false;
                }
                bounds.clamp(&mut qd1);
                d.qd_1 = qd1;
                let mut qd2 = qd1;
                d.qp_level2 = self.hqp.level2(&self.jc, &qd1, qd_c, bounds, &mut qd2);
                if d.qp_level2.status.is_ok() {
                    limit_self_motion(&qd1, &mut qd2, self.cfg.joint_admittance.max_velocity);
                    *qd = qd2;
                } else {
                    self.out.flags.insert(Flags::QP_LEVEL2);
                    *qd = qd1;
                }
                true
            }
            Redundancy::WeightedQp => {
                let w = self.cfg.hqp.weighted_qp_weight;
                let v = self.cfg.joint_admittance.max_velocity;
                let reference = qd_c.map(|x| x.clamp(-v, v));
                d.qp_level1 = self.hqp.level1(&self.jc, xd_cmd, w, &reference, bounds, qd);
                d.qd_1 = *qd;
                if !d.qp_level1.status.is_ok() {
                    self.out.flags.insert(Flags::QP_LEVEL1);
                    qd.fill(0.0);
                    return false;
                }
                true
            }
            Redundancy::NullSpace => {
                let mut task = JointVec::zeros();
                let ok =
                    NullSpaceProjection::solve(&self.jc, xd_cmd, qd_c, rho.sqrt(), &mut task, qd);
                if ok {
                    limit_self_motion(&task, qd, self.cfg.joint_admittance.max_velocity);
                }
                d.qd_1 = *qd;
                if !ok {
                    self.out.flags.insert(Flags::NULLSPACE_FAILED);
                    qd.fill(0.0);
                    return false;
                }
                // The baseline has no inequality handling: it is only saturated by the caller's clip
                // (flagged VELOCITY_CLIPPED when it acts).
                true
            }
        }
    }
}

/// Limits the self-motion of eq. (13) to `max_velocity`: the correction `qd − qd1` that level 2 (or
/// the null-space projection) added to the task solution `qd1` is scaled per arm, direction kept,
/// so that its fastest joint moves at most `max_velocity`. With J_c block-diagonal per arm,
/// J_c(qd1 + s Δ) = J_c qd1 + s J_c Δ keeps level 1's task exactly (J_c Δ = 0), and qd1 + sΔ with
/// s ∈ [0, 1] is a convex combination of two velocities inside the bounds.
fn limit_self_motion(qd1: &JointVec, qd: &mut JointVec, max_velocity: f64) {
    for arm in 0..2 {
        let r = 7 * arm..7 * arm + 7;
        let peak = r
            .clone()
            .map(|i| (qd[i] - qd1[i]).abs())
            .fold(0.0, f64::max);
        if peak > max_velocity {
            let s = max_velocity / peak;
            for i in r {
                qd[i] = qd1[i] + s * (qd[i] - qd1[i]);
            }
        }
    }
}
