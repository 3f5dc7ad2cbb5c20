//! Per-cycle inputs and outputs of the controller, and its commands. All plain fixed-size data
//! (`Copy`), so the daemon can copy an [`Output`] into a telemetry queue without allocating.

use nalgebra::{Isometry3, Vector6};

use crate::config::{ForceMode, Redundancy};
use crate::grasp::GraspStatus;
use crate::hqp::{JointVec, TaskVec};
use crate::qp::QpReport;

/// One cycle's measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurements {
    /// Joint positions, rad (CONVENTIONS.md order).
    pub q: JointVec,
    /// Joint velocities, rad/s; `None` → estimated from q (filtered finite difference).
    pub qd: Option<JointVec>,
    /// Joint torques derived from the motor currents, N·m.
    pub tau: JointVec,
    /// W_1, W_2: wrench each pad applies to the object, pad frame, `[m; f]` (from `ft_sensor`).
    pub wrench: [Vector6<f64>; 2],
    /// Whether each wrench sample is fresh and valid (sensor status).
    pub wrench_valid: [bool; 2],
    /// Age of each wrench sample, s: 0 for a sample taken this cycle, k Δt for a sample held k
    /// cycles (a sensor slower than the loop, `ft_sensor`'s `Reading::age`). The controller
    /// differences, integrates and filters F/T quantities only across new samples, with their real
    /// spacing, and compares them with the observer's estimate of the sample's time
    /// ([`SampleTiming`]). Non-finite or negative ages count as 0.
    pub wrench_age: [f64; 2],
    /// Time since the previous sample, s.
    pub dt: f64,
}

/// When each pad's wrench sample was taken, as the controller uses it this cycle (derived from
/// [`Measurements::wrench_age`]). With a sensor at the loop rate every cycle is `fresh`, with
/// `interval` = Δt and `lag` = 0, and every use below reduces to the per-cycle form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleTiming {
    /// A sample newer than the one of the previous cycle arrived.
    pub fresh: [bool; 2],
    /// Time from the previous new sample to this one, s (only meaningful when `fresh`; Δt of the
    /// cycle for the first sample).
    pub interval: [f64; 2],
    /// Whole cycles between the sample and this cycle (its age / Δt, rounded).
    pub lag: [usize; 2],
}

impl SampleTiming {
    /// Every sample fresh, taken this cycle: a sensor at the loop rate.
    pub fn every_cycle(dt: f64) -> Self {
        Self {
            fresh: [true; 2],
            interval: [dt; 2],
            lag: [0; 2],
        }
    }

    /// Whether either pad's sample is new (a quantity of both wrenches, e.g. W_r, changed).
    pub fn any_fresh(&self) -> bool {
        self.fresh[0] || self.fresh[1]
    }
}

/// Controller phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Phase {
    /// After start-up: hold the position measured at the first cycle.
    #[default]
    Idle,
    /// Hold the target at the moment Hold was entered (command, or a fault reaction).
    Hold,
    /// Pads move towards each other along their normals until both touch.
    Approach,
    /// Ramp the internal force target up.
    Squeeze,
    /// The full compliant controller (eq. 8–15).
    Clamped,
    /// Ramp the squeeze down, then open the pads.
    Release,
}

/// Fault and event bits of one cycle. Each names what happened; [`Output::fault_joint`] names the joint
/// where one applies. See `docs/controller.md` ("Failure handling") for the reaction to each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Flags(pub u32);

macro_rules! flags {
    ($($(#[$doc:meta])* $name:ident = $bit:expr;)*) => {
        impl Flags {
            $($(#[$doc])* pub const $name: Flags = Flags(1 << $bit);)*
            /// Name and value of every flag, for logging.
            pub const ALL: &'static [(&'static str, Flags)] = &[$((stringify!($name), Flags(1 << $bit)),)*];
        }
    };
}

flags! {
    /// q had a non-finite entry (joint in `fault_joint`): cycle skipped, last target held.
    INPUT_Q = 0;
    /// q̇ had a non-finite entry: the estimate from q was used instead.
    INPUT_QD = 1;
    /// τ non-finite or beyond `safety.torque_limit_factor` × effort: observer not updated.
    INPUT_TAU = 2;
    /// Left wrench invalid (flag false, non-finite or beyond range): treated as zero.
    INPUT_WRENCH_LEFT = 3;
    /// Right wrench invalid.
    INPUT_WRENCH_RIGHT = 4;
    /// dt non-finite, ≤ 0 or > `max_dt`: cycle skipped, last target held.
    INPUT_DT = 5;
    /// Measured q outside the URDF limits by more than `safety.position_tolerance`.
    Q_OUT_OF_RANGE = 6;
    /// HQP level 1 (or the weighted-QP baseline) not solved: zero velocity this cycle.
    QP_LEVEL1 = 7;
    /// HQP level 2 not solved: level 1's solution used.
    QP_LEVEL2 = 8;
    /// Internal-force optimization not solved (a numerical failure): last target kept.
    QP_FORCE = 9;
    /// Grasp invalid (Q singular or ill-conditioned, pads not facing or bad separation).
    GRASP_INVALID = 10;
    /// A solver's velocity exceeded the bounds by more than 1e-6 rad/s and was clipped.
    VELOCITY_CLIPPED = 11;
    /// The last-line clamp of q_target (URDF limits, |Δq| ≤ q̇_max Δt) acted.
    LIMIT_CLAMP = 12;
    /// |q_target − q| above `safety.tracking_limit`.
    TRACKING = 13;
    /// In Clamped, a pad normal force fell below `safety.contact_lost_force`.
    CONTACT_LOST = 14;
    /// Approach travelled `approach.max_distance` without contact on both pads.
    APPROACH_FAILED = 15;
    /// Squeeze did not settle within `squeeze.timeout`.
    SQUEEZE_TIMEOUT = 16;
    /// The squeeze target is limited at `contact.f_max`.
    FORCE_LIMITED = 17;
    /// The phase dropped to Hold because of a fault this cycle.
    FAULT_HOLD = 18;
    /// The null-space baseline could not invert J Jᵀ: zero velocity.
    NULLSPACE_FAILED = 19;
    /// Eq. (9) has no solution within `contact.f_max` (the load exceeds the modelled friction
    /// capacity): squeeze at `f_max` (with `FORCE_LIMITED`).
    FORCE_INFEASIBLE = 20;
    /// A slip episode's estimated slide passed `slip.event_distance` (raised once per episode).
    SLIP = 21;
    /// Sliding with the squeeze at `contact.f_max` for `slip.lost_time`: the object cannot be
    /// held (serious).
    SLIP_LOST = 22;
}

impl Flags {
    /// No flag.
    pub const fn empty() -> Self {
        Self(0)
    }
    /// True if no flag is set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// True if all bits of `other` are set.
    pub const fn contains(self, other: Flags) -> bool {
        self.0 & other.0 == other.0
    }
    /// True if any bit of `other` is set.
    pub const fn intersects(self, other: Flags) -> bool {
        self.0 & other.0 != 0
    }
    /// Sets the bits of `other`.
    pub fn insert(&mut self, other: Flags) {
        self.0 |= other.0;
    }
}

impl std::ops::BitOr for Flags {
    type Output = Flags;
    fn bitor(self, rhs: Self) -> Self {
        Flags(self.0 | rhs.0)
    }
}

/// Every intermediate quantity of one cycle (for telemetry and tests). Base axes unless noted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostics {
    /// Joint velocity used this cycle (measured, or estimated from q).
    pub qd: JointVec,
    /// τ̂_ext, eq. (12).
    pub tau_ext: JointVec,
    /// τ̂_l = τ̂_ext + J_cᵀ W_c, eq. (12).
    pub tau_l: JointVec,
    /// Contact wrenches W_1, W_2 in base axes (about the pad origins).
    pub w_c: [Vector6<f64>; 2],
    /// Total object wrench W_a (eq. 3), at p_a.
    pub w_a: Vector6<f64>,
    /// Internal wrench W_r (eq. 4), Σ1 axes; `w_r[3]` is the squeeze.
    pub w_r: Vector6<f64>,
    /// Optimal internal wrench W*_r from eq. (9); `w_r_opt[3]` = W*_r,dx.
    pub w_r_opt: Vector6<f64>,
    /// W*_r,d after the PID of eq. (10).
    pub w_r_target: Vector6<f64>,
    /// Measured squeeze force W_r,x, N (from two valid pad wrenches; the last such value while one
    /// is stale or out of range).
    pub squeeze_force: f64,
    /// Squeeze target in use this cycle (after ramps and the force mode), N.
    pub squeeze_target: f64,
    /// Largest constraint violation of the optimal contact wrenches (≤ 0 when feasible).
    pub force_violation: f64,
    /// Object pose x_a (pad midpoint, left pad rotation).
    pub x_a: Isometry3<f64>,
    /// Desired object pose x_a,d.
    pub x_a_d: Isometry3<f64>,
    /// x̃_a of eq. (8).
    pub x_a_err: Vector6<f64>,
    /// x̃_r of eq. (11), Σ1 axes.
    pub x_r_err: Vector6<f64>,
    /// Object twist ẋ_a from eq. (6).
    pub xd_a: Vector6<f64>,
    /// Relative twist ẋ_r from eq. (6), Σ1 axes.
    pub xd_r: Vector6<f64>,
    /// Commanded object twist ẋ_a,c (eq. 8).
    pub xd_a_c: Vector6<f64>,
    /// Commanded relative twist ẋ_r,c (eq. 11).
    pub xd_r_c: Vector6<f64>,
    /// Task command ẋ_cmd = Qᵀ[ẋ_a,c; ẋ_r,c] (eq. 14), or the pad twists while approaching/opening.
    pub xd_cmd: TaskVec,
    /// Joint admittance velocity q̇_c (eq. 13).
    pub qd_c: JointVec,
    /// Level-1 solution q̇₁* (eq. 14).
    pub qd_1: JointVec,
    /// Final q̇_cmd (eq. 15 or the baseline), after clipping.
    pub qd_cmd: JointVec,
    /// Velocity bounds b_m of this cycle.
    pub bound_lower: JointVec,
    /// Velocity bounds b_M of this cycle.
    pub bound_upper: JointVec,
    /// Predicted servo deflection δ = true joint − target the position bounds of this cycle
    /// allow for (rad; rate-limited, zero without `servo.stiffness`): positive entries tighten
    /// the upper bound by δ, negative ones the lower bound by −δ.
    pub deflection: JointVec,
    /// Latched object weight estimate Ĝ_a used by eq. (8).
    pub weight: Vector6<f64>,
    /// Level 1 solve.
    pub qp_level1: QpReport,
    /// Level 2 solve.
    pub qp_level2: QpReport,
    /// Eq. (9) solve.
    pub qp_force: QpReport,
    /// Grasp check.
    pub grasp: GraspStatus,
    /// ‖Q‖_F ‖Q⁻¹‖_F.
    pub grasp_condition: f64,
    /// Force mode in use.
    pub force_mode: ForceMode,
    /// Redundancy resolution in use.
    pub redundancy: Redundancy,
    /// In Release: true once the pads are opening.
    pub opening: bool,
    /// Slip guard: floor, μ̂, ratios, slip estimate (Clamped; the last values otherwise).
    pub slip: crate::slip::SlipStatus,
}

impl Default for Diagnostics {
    fn default() -> Self {
        Self {
            qd: JointVec::zeros(),
            tau_ext: JointVec::zeros(),
            tau_l: JointVec::zeros(),
            w_c: [Vector6::zeros(); 2],
            w_a: Vector6::zeros(),
            w_r: Vector6::zeros(),
            w_r_opt: Vector6::zeros(),
            w_r_target: Vector6::zeros(),
            squeeze_force: 0.0,
            squeeze_target: 0.0,
            force_violation: 0.0,
            x_a: Isometry3::identity(),
            x_a_d: Isometry3::identity(),
            x_a_err: Vector6::zeros(),
            x_r_err: Vector6::zeros(),
            xd_a: Vector6::zeros(),
            xd_r: Vector6::zeros(),
            xd_a_c: Vector6::zeros(),
            xd_r_c: Vector6::zeros(),
            xd_cmd: TaskVec::zeros(),
            qd_c: JointVec::zeros(),
            qd_1: JointVec::zeros(),
            qd_cmd: JointVec::zeros(),
            bound_lower: JointVec::zeros(),
            bound_upper: JointVec::zeros(),
            deflection: JointVec::zeros(),
            weight: Vector6::zeros(),
            qp_level1: QpReport::default(),
            qp_level2: QpReport::default(),
            qp_force: QpReport::default(),
            grasp: GraspStatus::Valid,
            grasp_condition: 0.0,
            force_mode: ForceMode::Optimized,
            redundancy: Redundancy::Hqp,
            opening: false,
            slip: crate::slip::SlipStatus::default(),
        }
    }
}

/// One cycle's result.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Output {
    /// False until the first cycle with a usable q: until then `q_target` is meaningless and must
    /// not be sent to the drives.
    pub ready: bool,
    /// Joint position targets for the drives, rad. Always within the URDF limits.
    pub q_target: JointVec,
    /// Commanded joint velocity (q_target − previous target) / Δt, rad/s.
    pub qd_cmd: JointVec,
    /// Phase after this cycle.
    pub phase: Phase,
    /// Fault and event bits of this cycle.
    pub flags: Flags,
    /// The joint a joint-specific flag refers to (the worst one), if any.
    pub fault_joint: Option<u8>,
    /// Cycle counter.
    pub cycle: u64,
    /// Every intermediate quantity.
    pub diag: Diagnostics,
}

/// Operator commands, applied at the next `step`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// From Idle or Hold: start the approach.
    Clamp,
    /// From Approach: back to Hold. From Squeeze or Clamped: ramp down and open.
    Release,
    /// Hold the current target (any phase).
    Hold,
    /// New desired object pose (base frame), reached at the rate limits of `object_admittance`.
    SetObjectPose(Isometry3<f64>),
    /// Switch between the optimized and the constant internal force (Fig. 5 comparison).
    SetForceMode(ForceMode),
    /// Switch the redundancy resolution (HQP or a baseline).
    SetRedundancy(Redundancy),
    /// Re-latch the object weight estimate (Clamped only).
    TareObject,
    /// A weight prior: the object weighs about this many kg (0 clears it). Any phase: for the
    /// clamp in progress (Squeeze, Clamped), else for the next clamp (slip guard).
    ExpectLoad(f64),
}
