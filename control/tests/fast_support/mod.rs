//! Support for the fast-path tests and benches: solver wrappers that record every QP instance the
//! controller poses (with the wrapped solver's answer), and the "recorded clamping run with
//! disturbances" scenario on the ideal position robot of `common::Rig`.
#![allow(dead_code, clippy::needless_range_loop)]

use std::sync::{Arc, Mutex};

use control::config::{ForceMode, NJ};
use control::hqp::{ContactJacobian, HqpSolver, JointBounds, JointVec, TaskVec};
use control::internal_force::{InternalForceProblem, InternalForceSolution, InternalForceSolver};
use control::qp::QpReport;
use control::{Command, Controller, ControllerConfig, Phase};

use crate::common::{Rig, URDF};

/// One level-1 instance of eq. (14) and the wrapped solver's answer.
#[derive(Debug, Clone, Copy)]
pub struct Level1 {
    pub j: ContactJacobian,
    pub xd: TaskVec,
    pub weight: f64,
    pub qd_ref: JointVec,
    pub bounds: JointBounds,
    pub answer: JointVec,
    pub report: QpReport,
}

/// One level-2 instance of eq. (15) and the wrapped solver's answer.
#[derive(Debug, Clone, Copy)]
pub struct Level2 {
    pub j: ContactJacobian,
    pub qd1: JointVec,
    pub qd_c: JointVec,
    pub bounds: JointBounds,
    pub answer: JointVec,
    pub report: QpReport,
}

/// One eq. (9) instance and the wrapped solver's answer.
#[derive(Debug, Clone, Copy)]
pub struct Force {
    pub problem: InternalForceProblem,
    pub answer: InternalForceSolution,
    pub report: QpReport,
}

/// Everything recorded in one run.
#[derive(Debug, Default)]
pub struct Recording {
    pub level1: Vec<Level1>,
    pub level2: Vec<Level2>,
    pub force: Vec<Force>,
}

/// Shared handle to a recording.
pub type Shared = Arc<Mutex<Recording>>;

/// An HQP solver that records its instances.
pub struct RecordingHqp<S> {
    pub inner: S,
    pub rec: Shared,
}

impl<S: HqpSolver> HqpSolver for RecordingHqp<S> {
    fn level1(
        &mut self,
        j: &ContactJacobian,
        xd_cmd: &TaskVec,
        weight: f64,
        qd_ref: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        let report = self.inner.level1(j, xd_cmd, weight, qd_ref, bounds, out);
        self.rec.lock().unwrap().level1.push(Level1 {
            j: *j,
            xd: *xd_cmd,
            weight,
            qd_ref: *qd_ref,
            bounds: *bounds,
            answer: *out,
            report,
        });
        report
    }

    fn level2(
        &mut self,
        j: &ContactJacobian,
        qd1: &JointVec,
        qd_c: &JointVec,
        bounds: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        let report = self.inner.level2(j, qd1, qd_c, bounds, out);
        self.rec.lock().unwrap().level2.push(Level2 {
            j: *j,
            qd1: *qd1,
            qd_c: *qd_c,
            bounds: *bounds,
            answer: *out,
            report,
        });
        report
    }
}

/// An eq. (9) solver that records its instances.
pub struct RecordingForce<S> {
    pub inner: S,
    pub rec: Shared,
}

impl<S: InternalForceSolver> InternalForceSolver for RecordingForce<S> {
    fn solve(
        &mut self,
        problem: &InternalForceProblem,
        out: &mut InternalForceSolution,
    ) -> QpReport {
        let report = self.inner.solve(problem, out);
        self.rec.lock().unwrap().force.push(Force {
            problem: *problem,
            answer: *out,
            report,
        });
        report
    }
}

/// The robot with the upper limit of left_j3 moved to `upper` (so the HQP bounds become active).
pub fn model_with_left_j3_upper(upper: f64) -> control::model::DualArmModel {
    let xml = std::fs::read_to_string(URDF).unwrap();
    let at = xml.find("<joint name=\"left_j3\"").unwrap();
    let lim = at + xml[at..].find("upper=\"2.9\"").unwrap();
    let edited = format!(
        "{}upper=\"{upper}\"{}",
        &xml[..lim],
        &xml[lim + "upper=\"2.9\"".len()..]
    );
    control::model::DualArmModel::dual_arm_from_urdf_str(&edited).unwrap()
}

/// The default configuration in optimized force mode (the paper's Fig. 5b setting).
pub fn scenario_config() -> ControllerConfig {
    let mut cfg = ControllerConfig::default();
    cfg.internal_force.mode = ForceMode::Optimized;
    cfg
}

/// A clamped rig whose controller uses the given solvers; left_j3's upper limit sits 0.04 rad above
/// the clamp posture so arm pushes drive it onto its bound. Box 0.4 kg.
pub fn clamped_rig(
    cfg: ControllerConfig,
    hqp: Box<dyn HqpSolver + Send>,
    force: Box<dyn InternalForceSolver + Send>,
) -> Rig {
    let mut rig = Rig::new(cfg.clone(), 0.01);
    let upper = rig.q[2] + 0.04;
    rig.ctl = Controller::with_solvers(model_with_left_j3_upper(upper), cfg, hqp, force)
        .expect("controller builds");
    rig.weight_kg = 0.4;
    rig.ctl.command(Command::Clamp).unwrap();
    rig.run_until(8000, |o| o.phase == Phase::Clamped)
        .expect("clamps");
    rig
}

/// The disturbance of cycle `k` of the scenario: a periodic push of the left upper arm towards
/// left_j3's limit, a slow sinusoidal torque on the right arm, a shoulder push switched every 2 s,
/// and the box weight stepping 0.4 → 1.2 → 0.8 kg.
pub fn disturbance(k: usize) -> ([f64; NJ], f64) {
    let t = k as f64 * 1e-3;
    let mut tau = [0.0; NJ];
    // Left j3: 8 N·m for 1.5 s out of every 3 s.
    tau[2] = if (k / 1500) % 2 == 1 { 8.0 } else { 0.0 };
    tau[1] = if (k / 2000) % 2 == 1 { 3.0 } else { -2.0 };
    tau[9] = 4.0 * (2.0 * std::f64::consts::PI * 0.3 * t).sin();
    tau[11] = 2.0 * (2.0 * std::f64::consts::PI * 0.7 * t).cos();
    let weight = match (k / 4000) % 3 {
        0 => 0.4,
        1 => 1.2,
        _ => 0.8,
    };
    (tau, weight)
}

/// Applies cycle `k`'s disturbance to the rig.
pub fn apply_disturbance(rig: &mut Rig, k: usize) {
    let (tau, w) = disturbance(k);
    for i in 0..NJ {
        rig.tau_dist[i] = tau[i];
    }
    rig.weight_kg = w;
}

/// Runs `cycles` disturbed cycles on a clamped rig; the controller must stay clamped.
pub fn run_disturbed(rig: &mut Rig, cycles: usize) {
    for k in 0..cycles {
        apply_disturbance(rig, k);
        rig.step();
    }
    assert_eq!(
        rig.ctl.phase(),
        Phase::Clamped,
        "stays clamped under the disturbances"
    );
}

/// Records `cycles` disturbed cycles with the given inner solvers.
pub fn record<H, F>(hqp: H, force: F, cycles: usize) -> Recording
where
    H: HqpSolver + Send + 'static,
    F: InternalForceSolver + Send + 'static,
{
    let rec: Shared = Arc::default();
    let mut rig = clamped_rig(
        scenario_config(),
        Box::new(RecordingHqp {
            inner: hqp,
            rec: rec.clone(),
        }),
        Box::new(RecordingForce {
            inner: force,
            rec: rec.clone(),
        }),
    );
    {
        let mut r = rec.lock().unwrap();
        r.level1.clear();
        r.level2.clear();
        r.force.clear();
    }
    run_disturbed(&mut rig, cycles);
    drop(rig);
    Arc::try_unwrap(rec).unwrap().into_inner().unwrap()
}
