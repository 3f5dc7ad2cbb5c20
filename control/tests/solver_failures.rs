//! Defined reactions to solver failures, injected through `Controller::with_solvers`.

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use common::Rig;
use control::config::ForceMode;
use control::hqp::{ClarabelHqp, ContactJacobian, HqpSolver, JointBounds, JointVec, TaskVec};
use control::internal_force::{
    ClarabelInternalForce, InternalForceProblem, InternalForceSolution, InternalForceSolver,
};
use control::qp::{QpReport, QpStatus};
use control::{Command, Controller, ControllerConfig, Flags, Phase};

/// Switches that make the wrapped solvers fail.
#[derive(Default, Clone)]
struct Faults {
    level1: Arc<AtomicBool>,
    level2: Arc<AtomicBool>,
    force: Arc<AtomicBool>,
}

const FAILED: QpReport = QpReport {
    status: QpStatus::Infeasible,
    iterations: 7,
};

struct FlakyHqp(ClarabelHqp, Faults);

impl HqpSolver for FlakyHqp {
    fn level1(
        &mut self,
        j: &ContactJacobian,
        xd: &TaskVec,
        w: f64,
        r: &JointVec,
        b: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        if self.1.level1.load(Ordering::Relaxed) {
            // A failing solver may leave garbage behind: the controller must not use it.
            out.fill(1e3);
            return FAILED;
        }
        self.0.level1(j, xd, w, r, b, out)
    }
    fn level2(
        &mut self,
        j: &ContactJacobian,
        qd1: &JointVec,
        qd_c: &JointVec,
        b: &JointBounds,
        out: &mut JointVec,
    ) -> QpReport {
        if self.1.level2.load(Ordering::Relaxed) {
            out.fill(-1e3);
            return FAILED;
        }
        self.0.level2(j, qd1, qd_c, b, out)
    }
}

/// A numerical failure of eq. (9) (an infeasible problem is a fact about the load, handled apart).
const BROKEN: QpReport = QpReport {
    status: QpStatus::NumericalError,
    iterations: 50,
};

struct FlakyForce(ClarabelInternalForce, Faults);

impl InternalForceSolver for FlakyForce {
    fn solve(&mut self, p: &InternalForceProblem, out: &mut InternalForceSolution) -> QpReport {
        if self.1.force.load(Ordering::Relaxed) {
            out.report = BROKEN;
            out.w_r.fill(1e3);
            return BROKEN;
        }
        self.0.solve(p, out)
    }
}

fn rig(cfg: ControllerConfig) -> (Rig, Faults) {
    let faults = Faults::default();
    let mut rig = Rig::new(cfg.clone(), 0.01);
    let hqp = FlakyHqp(ClarabelHqp::new(50, 1e-8).unwrap(), faults.clone());
    let force = FlakyForce(
        ClarabelInternalForce::new(&cfg.contact, 50, 1e-8).unwrap(),
        faults.clone(),
    );
    rig.ctl =
        Controller::with_solvers(rig.model.clone(), cfg, Box::new(hqp), Box::new(force)).unwrap();
    rig.weight_kg = 0.4;
    rig.ctl.command(Command::Clamp).unwrap();
    rig.run_until(8000, |o| o.phase == Phase::Clamped)
        .expect("clamps");
    rig.run_until(300, |_| false);
    (rig, faults)
}

#[test]
fn level_one_failure_holds_the_target_with_zero_velocity_then_drops_to_hold() {
    let cfg = ControllerConfig::default();
    let (mut rig, faults) = rig(cfg.clone());
    faults.level1.store(true, Ordering::Relaxed);
    for k in 0..=cfg.safety.fault_cycles {
        let before = rig.ctl.output().q_target;
        let out = rig.step();
        assert!(out.flags.contains(Flags::QP_LEVEL1), "{:?}", out.flags);
        assert_eq!(out.diag.qp_level1, FAILED, "the report is passed through");
        assert_eq!(out.q_target, before, "no motion on a failed level 1");
        assert_eq!(out.qd_cmd, JointVec::zeros());
        let expect = if k < cfg.safety.fault_cycles {
            Phase::Clamped
        } else {
            Phase::Hold
        };
        assert_eq!(out.phase, expect);
    }
    assert!(rig.ctl.output().flags.contains(Flags::FAULT_HOLD));
}

#[test]
fn level_two_failure_falls_back_to_the_level_one_solution_and_keeps_clamping() {
    let (mut rig, faults) = rig(ControllerConfig::default());
    faults.level2.store(true, Ordering::Relaxed);
    for _ in 0..500 {
        let out = rig.step();
        assert!(out.flags.contains(Flags::QP_LEVEL2));
        assert_eq!(
            out.phase,
            Phase::Clamped,
            "a level-2 failure is not serious"
        );
        assert_eq!(out.diag.qd_cmd, out.diag.qd_1, "q̇₁* used");
        assert!(
            out.diag.qd_cmd.amax() < 1.0,
            "the failed solver's garbage is not used"
        );
    }
    let f = rig.ctl.output().diag.squeeze_force;
    assert!(
        (f - rig.ctl.output().diag.squeeze_target).abs() < 0.5,
        "clamp kept: {f}"
    );
}

#[test]
fn force_optimization_failure_keeps_the_last_squeeze_target() {
    let mut cfg = ControllerConfig::default();
    cfg.internal_force.mode = ForceMode::Optimized;
    let (mut rig, faults) = rig(cfg);
    let target = rig.ctl.output().diag.squeeze_target;
    faults.force.store(true, Ordering::Relaxed);
    // The load triples while the optimizer is down: eq. (9)'s target stays where it was (nothing
    // is guessed from the failed solve); the squeeze target is that or the slip guard's floor,
    // which rises on the load without eq. (9) (`control::slip`).
    rig.weight_kg = 1.2;
    let mut raised = false;
    for _ in 0..300 {
        let out = rig.step();
        assert!(out.flags.contains(Flags::QP_FORCE), "{:?}", out.flags);
        assert!(!out.flags.contains(Flags::FORCE_INFEASIBLE));
        assert_eq!(out.phase, Phase::Clamped);
        let d = &out.diag;
        assert_eq!(d.squeeze_target, target.max(d.slip.floor).min(80.0));
        raised |= d.slip.floor > target;
    }
    assert!(raised, "the guard raised the squeeze for the new load");
    // Recovery: the optimizer comes back and the target follows the new load.
    faults.force.store(false, Ordering::Relaxed);
    let out = rig.step();
    assert!(!out.flags.contains(Flags::QP_FORCE));
    assert!(
        out.diag.squeeze_target > target + 20.0,
        "{} → {}",
        target,
        out.diag.squeeze_target
    );
}

/// Eq. (9) infeasible (Clarabel's own verdict, nothing injected): the load exceeds the friction
/// capacity the controller models at `contact.f_max`. The controller squeezes at `f_max` at once
/// (it does not keep the last, lower target) and flags it; that is not a solver failure.
#[test]
fn a_load_beyond_the_friction_capacity_squeezes_at_f_max_and_is_not_a_solver_failure() {
    let mut cfg = ControllerConfig::default();
    cfg.internal_force.mode = ForceMode::Optimized;
    let f_max = cfg.contact.f_max;
    // Weight the two pads can carry at f_max with the modelled μ: 2 μ f_max.
    let capacity_kg = 2.0 * cfg.contact.mu[0].min(cfg.contact.mu[1]) * f_max / 9.81;
    let (mut rig, _faults) = rig(cfg);
    let target = rig.ctl.output().diag.squeeze_target;
    assert!(target < 0.5 * f_max, "light box: {target} N");
    rig.weight_kg = 1.5 * capacity_kg;
    let out = rig.step();
    assert!(
        out.flags
            .contains(Flags::FORCE_LIMITED | Flags::FORCE_INFEASIBLE),
        "{:?}",
        out.flags
    );
    assert!(!out.flags.contains(Flags::QP_FORCE), "not a solver failure");
    assert_eq!(out.diag.qp_force.status, QpStatus::Infeasible);
    assert_eq!(out.diag.squeeze_target, f_max, "at the limit at once");
    for _ in 0..500 {
        let out = rig.step();
        assert_eq!(out.phase, Phase::Clamped);
        assert_eq!(out.diag.squeeze_target, f_max);
    }
    // The load comes off: the target leaves the limit (through its decay filter).
    rig.weight_kg = 0.4;
    rig.run_until(3000, |o| o.diag.squeeze_target < 0.5 * f_max)
        .expect("the target decays");
    assert!(!rig.ctl.output().flags.contains(Flags::FORCE_LIMITED));
}
