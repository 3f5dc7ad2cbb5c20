//! The daemon's fault reactions, on the in-memory bus with the emulator's fault injection: each
//! fault is detected and named, the engine latches Fault and holds the last targets, and the clamped
//! box stays clamped (the grip is never opened on the daemon's own initiative).

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use clampd::engine::Pump;
use clampd::rt::{Command, CommandError, EngineState, Event};
use vcan_tests::emulator::Fault;
use vcan_tests::scenario::{Scenario, clamped_timeline_toml};
use vcan_tests::sim::{Report, SimOptions, Simulation, shipped_config};

/// Bus 4 (`can4`): right_j1 (node 11) and right_j2 (node 12).
const DRIVE_BUS: usize = 4;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// Clamp a 400 g box, lift it off its support, then the fault at 4 s (scenario time); 6.5 s in all.
fn clamped() -> String {
    clamped_timeline_toml("fault", 6.5, "")
}

const FAULT_AT: f64 = 4.0;

fn simulation(scenario: &str, fault: impl FnOnce(f64) -> Fault) -> Simulation {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(scenario, "fault").expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    // Fault times are the emulator's simulated time; the scenario starts now.
    let t0 = sim.emulator().world().time();
    let emulator = sim.engine_mut().pump_mut().emulator_mut();
    // Bus faults reach the master's ports of the in-memory buses.
    emulator.wire_memory_bus_faults();
    emulator.add_fault(fault(t0 + FAULT_AT));
    sim
}

fn run_with(fault: impl FnOnce(f64) -> Fault) -> Report {
    let mut sim = simulation(&clamped(), fault);
    let r = sim.run(&SimOptions::default()).expect("run");
    println!("{}", r.summary());
    r
}

fn assert_held_in_fault(r: &Report, fault: &str) {
    assert!(
        r.faults.iter().any(|f| f == fault),
        "expected {fault} in {:?}",
        r.faults
    );
    assert_eq!(r.final_state, "fault", "the engine latches the fault");
    assert!(
        r.held,
        "the box stays clamped: slip {:.2} mm",
        r.max_slip_m * 1e3
    );
    assert!(
        r.box_drop_m < 0.03,
        "the box did not fall: {:.1} mm",
        r.box_drop_m * 1e3
    );
}

#[test]
fn a_lost_heartbeat_latches_a_fault_and_the_box_stays_clamped() {
    let r = run_with(|at| Fault::HeartbeatStop {
        node: 3,
        at,
        until: f64::INFINITY,
    });
    assert_held_in_fault(&r, "heartbeat_lost");
}

/// The right shoulder-roll drive (node 12) faults while clamped: its holding brake closes and keeps
/// the joint's torque (the drivetrain stays wound up), the other 13 drives hold their last targets
/// (squeeze offsets included), and the box stays clamped.
#[test]
fn a_drive_emcy_is_named_latches_a_fault_and_the_box_stays_clamped() {
    let r = run_with(|at| Fault::DriveFault {
        node: 12,
        code: 0x2310,
        at,
        clears: f64::INFINITY,
    });
    assert!(
        r.faults.iter().any(|f| f == "emergency"),
        "expected the EMCY in {:?}",
        r.faults
    );
    assert_held_in_fault(&r, "drive_fault");
    assert!(
        r.true_normal_force_final_n > 10.0,
        "the squeeze survives the braked joint: {:.1} N",
        r.true_normal_force_final_n
    );
}

#[test]
fn a_stale_ft_sensor_latches_a_fault_and_the_box_stays_clamped() {
    let r = run_with(|at| Fault::FtStale {
        sensor: 0,
        at,
        until: f64::INFINITY,
    });
    assert_held_in_fault(&r, "ft_stale");
}

#[test]
fn a_saturated_ft_sensor_latches_a_fault_and_the_box_stays_clamped() {
    let r = run_with(|at| Fault::FtSaturate {
        sensor: 1,
        force: 2000.0,
        at,
        until: f64::INFINITY,
    });
    assert_held_in_fault(&r, "ft_saturated");
}

#[test]
fn missing_pdos_on_a_bus_latch_a_fault_and_the_box_stays_clamped() {
    let r = run_with(|at| Fault::DropFrames {
        bus: 1,
        probability: 1.0,
        at,
        until: at + 0.5,
    });
    assert_held_in_fault(&r, "pdo_missing");
}

/// The master's controller on can4 goes bus-off for good: the bus is named, the engine latches
/// Fault, the two drives of that bus keep their last targets (no RPDO reaches them) and the other
/// buses hold theirs: the box stays clamped.
#[test]
fn bus_off_on_a_drive_bus_latches_a_fault_and_the_box_stays_clamped() {
    let r = run_with(|at| Fault::BusOff {
        bus: DRIVE_BUS,
        at,
        until: f64::INFINITY,
    });
    assert_held_in_fault(&r, "bus_off");
    assert!(
        r.true_normal_force_final_n > 10.0,
        "squeeze kept: {:.1} N",
        r.true_normal_force_final_n
    );
}

/// Runs `n` more cycles after the scenario (the daemon's cyclic path with the emulator in lockstep)
/// and returns the names of the events they raised and the states they ended in.
fn more_cycles(sim: &mut Simulation, n: usize) -> (Vec<&'static str>, Vec<EngineState>) {
    let period = std::time::Duration::from_millis(1);
    let (mut names, mut states) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let engine = sim.engine_mut();
        let now = engine.pump_mut().now() + period;
        engine.pump_mut().advance_to(now);
        let oc = engine.run_cycle(now, now + period);
        names.extend(oc.events.iter().map(|e| e.name()));
        states.push(engine.state());
    }
    (names, states)
}

/// Error-passive on can4 for 1 s is a warning: it is reported (and its end), nothing latches, the
/// engine keeps controlling in `clamped` and the box stays in the grip (within the 5 mm the
/// object admittance moves it by itself).
#[test]
fn error_passive_is_a_warning_and_control_continues() {
    let mut sim = simulation(&clamped_timeline_toml("fault", 3.9, ""), |at| {
        Fault::ErrorPassive {
            bus: DRIVE_BUS,
            at,
            until: at + 1.0,
        }
    });
    let r = sim.run(&SimOptions::default()).expect("run");
    assert_eq!(r.final_state, "clamped");
    let z0 = sim.emulator().truth().box_pose.translation.z;
    let (events, states) = more_cycles(&mut sim, 1500);
    println!("events {events:?}");
    assert!(events.contains(&"bus_error_passive"), "{events:?}");
    assert!(events.contains(&"bus_recovered"), "{events:?}");
    assert!(
        states.iter().all(|s| *s == EngineState::Clamped),
        "control continued in clamped: {:?}",
        states.iter().find(|s| **s != EngineState::Clamped)
    );
    let tr = sim.emulator().truth();
    assert!(
        (tr.box_pose.translation.z - z0).abs() < 5e-3 && tr.normal_force[0] > 10.0,
        "box held: z {z0:.4} -> {:.4} m, squeeze {:.1?} N",
        tr.box_pose.translation.z,
        tr.normal_force
    );
}

/// Bus-off for 0.5 s, then the controller restarts: `reset-fault` is refused while the bus's
/// nodes are still missing, accepted once heartbeats and PDOs are back; the targets do not jump
/// and the box is still clamped a second later.
#[test]
fn after_a_bus_off_the_restarted_bus_allows_reset_fault_without_a_jump() {
    let mut sim = simulation(&clamped_timeline_toml("fault", 5.0, ""), |at| {
        Fault::BusOff {
            bus: DRIVE_BUS,
            at,
            until: at + 0.5,
        }
    });
    let r = sim.run(&SimOptions::default()).expect("run");
    println!("{}", r.summary());
    assert!(r.faults.iter().any(|f| f == "bus_off"), "{:?}", r.faults);
    assert!(
        r.held,
        "held through the outage: slip {:.2} mm",
        r.max_slip_m * 1e3
    );
    assert_eq!(sim.engine().state(), EngineState::Fault);
    let held = *sim.engine().held_targets();
    let n_before = sim.emulator().truth().normal_force;
    let z_before = sim.emulator().truth().box_pose.translation.z;
    sim.engine_mut()
        .apply_command(&Command::ResetFault)
        .expect("reset-fault accepted: the bus is back, its nodes answer");
    assert_eq!(sim.engine().state(), EngineState::Hold);
    let mut max_step: f64 = 0.0;
    let mut prev = held;
    for _ in 0..1000 {
        sim.run_bare_cycles(1);
        let now = *sim.engine().held_targets();
        max_step = max_step.max((now - prev).abs().max());
        prev = now;
        assert_ne!(
            sim.engine().state(),
            EngineState::Fault,
            "{:?}",
            sim.engine().fault()
        );
    }
    let n_after = sim.emulator().truth().normal_force;
    let z_after = sim.emulator().truth().box_pose.translation.z;
    println!(
        "largest target step after reset {max_step:.2e} rad; squeeze {n_before:.1?} -> {n_after:.1?} N; box z {z_before:.4} -> {z_after:.4} m"
    );
    assert!(
        max_step < 1e-3,
        "no jump: largest target step {max_step:.2e} rad"
    );
    assert!(
        n_after[0] > 5.0 && n_after[1] > 5.0,
        "both pads still press: {n_after:.1?} N"
    );
    assert!(
        (z_after - z_before).abs() < 2e-3,
        "box still: {z_before} -> {z_after}"
    );
}

/// While the bus is still off, `reset-fault` is refused and names the cause.
#[test]
fn reset_fault_is_refused_while_the_bus_is_off() {
    let mut sim = simulation(&clamped(), |at| Fault::BusOff {
        bus: DRIVE_BUS,
        at,
        until: f64::INFINITY,
    });
    let _ = sim.run(&SimOptions::default()).expect("run");
    match sim.engine_mut().apply_command(&Command::ResetFault) {
        Err(CommandError::FaultPersists { cause }) => {
            assert!(
                ["bus_off", "heartbeat_lost", "pdo_missing"].contains(&cause),
                "cause {cause}"
            );
        }
        other => panic!("reset-fault while bus-off: {other:?}"),
    }
    assert_eq!(sim.engine().state(), EngineState::Fault);
}

/// A joint near its limit is a warning, not a fault: the Fig. 9 scenario drives the left joint 6
/// to its 0.8 rad limit; the engine names the joint and the limit, keeps controlling (never
/// Fault), the box stays clamped and the joint never exceeds the limit (the HQP bounds).
#[test]
fn a_joint_near_its_limit_is_a_named_warning_and_control_continues() {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_file(Path::new(REPO).join("config/scenarios/left_arm_push.toml"))
        .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    let cycles = (s.duration * 1000.0).round() as u64;
    let mut warnings = Vec::new();
    let mut faulted = false;
    let mut j6_max = f64::NEG_INFINITY;
    sim.run_cycles_with(cycles, |sim| {
        for e in sim.engine().last_outcome().events.iter() {
            if let clampd::rt::Event::JointNearLimit {
                joint,
                position,
                limit,
            } = *e
            {
                warnings.push((joint.index(), position, limit));
            }
        }
        faulted |= sim.engine().state() == EngineState::Fault;
        j6_max = j6_max.max(sim.emulator().truth().q[5]);
    })
    .expect("run");
    println!("near-limit warnings {warnings:?}, left j6 max {j6_max:.4} rad");
    let (_, position, limit) = *warnings
        .iter()
        .find(|(j, _, _)| *j == 5)
        .expect("left_j6 (index 5) is named near its limit");
    assert_eq!(limit, 0.8, "the upper limit of j6");
    assert!(
        position > 0.8 - 0.05 - 1e-9,
        "within the 0.05 rad margin: {position}"
    );
    assert!(!faulted, "a warning, never a fault");
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    assert!(j6_max <= 0.8 + 1e-4, "never beyond the limit: {j6_max}");
    let tr = sim.emulator().truth();
    assert!(
        tr.normal_force[0] > 5.0 && tr.normal_force[1] > 5.0,
        "box still clamped: {:.1?} N",
        tr.normal_force
    );
}

/// Eq. (9) infeasible in closed loop (nothing injected: the real solver on a real overload). The
/// controller models μ = 0.15 (the shipped configuration) and f_max = 80 N, so it can carry
/// 2·0.15·80 N = 24 N; the box's true μ is 0.2. Loads are stacked by hand (as in Fig. 5) up to
/// 0.4 + 2.15 kg = 25.0 N: beyond the modelled capacity, within the true one at f_max (32 N).
/// Keeping the last squeeze target (as after a failed solve) would let it slip; the engine names
/// the condition once as a warning, the controller squeezes at f_max and keeps controlling, and
/// the box holds.
#[test]
fn a_load_beyond_the_modelled_friction_capacity_squeezes_at_f_max_and_the_box_holds() {
    let scenario = clamped_timeline_toml(
        "overload",
        9.0,
        r#"
[object]
mass = 0.4
mu = 0.2
[controller]
squeeze = "optimized"
[[event]]
at = 3.5
kind = "add_load"
mass = 0.7
[[event]]
at = 5.0
kind = "add_load"
mass = 0.7
[[event]]
at = 6.5
kind = "add_load"
mass = 0.75
"#,
    );
    let cfg = shipped_config().expect("config");
    let f_max = cfg.controller.contact.f_max;
    let mu = cfg.controller.contact.mu[0].min(cfg.controller.contact.mu[1]);
    assert!(
        2.55 * 9.81 > 2.0 * mu * f_max && 2.55 * 9.81 < 2.0 * 0.2 * f_max,
        "the load must be beyond the modelled capacity and within the true one"
    );
    let s = Scenario::from_toml(&scenario, "overload").expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    let r = sim.run(&SimOptions::default()).expect("run");
    println!("{}", r.summary());
    assert!(r.faults.is_empty(), "not a fault: {:?}", r.faults);
    assert_eq!(
        r.warnings
            .iter()
            .filter(|w| *w == "squeeze_limited")
            .count(),
        1,
        "named once: {:?}",
        r.warnings
    );
    assert_eq!(r.final_state, "clamped", "control continues");
    assert!(
        (r.internal_force_final_n - f_max).abs() < 3.0,
        "squeezing at f_max: {:.1} N",
        r.internal_force_final_n
    );
    assert!(r.held, "the box holds: slip {:.2} mm", r.max_slip_m * 1e3);
    assert!(
        r.max_slip_m < 2e-3,
        "slip while the squeeze rises: {:.2} mm",
        r.max_slip_m * 1e3
    );
}

/// Which stage the injected solver fails.
#[derive(Clone, Copy, Debug)]
enum Failing {
    HqpLevel1,
    InternalForce,
}

/// The failing stage's call counter: from the `from`-th call on, every solve reports a numerical
/// error and leaves garbage in its output (the controller must not use it).
#[derive(Clone)]
struct Failure {
    calls: Arc<AtomicU64>,
    from: u64,
}

impl Failure {
    /// Counts this call; true if it fails.
    fn now(this: &Option<Failure>) -> bool {
        this.as_ref()
            .is_some_and(|f| f.calls.fetch_add(1, Ordering::Relaxed) + 1 >= f.from)
    }
}

const BROKEN: control::qp::QpReport = control::qp::QpReport {
    status: control::qp::QpStatus::NumericalError,
    iterations: 50,
};

/// The real dense solvers, wrapped; `Some` failure on the stage that is to fail.
struct FlakyHqp(Box<dyn control::hqp::HqpSolver + Send>, Option<Failure>);
struct FlakyForce(
    Box<dyn control::internal_force::InternalForceSolver + Send>,
    Option<Failure>,
);

impl control::hqp::HqpSolver for FlakyHqp {
    fn level1(
        &mut self,
        j: &control::hqp::ContactJacobian,
        xd: &control::hqp::TaskVec,
        w: f64,
        r: &control::hqp::JointVec,
        b: &control::hqp::JointBounds,
        out: &mut control::hqp::JointVec,
    ) -> control::qp::QpReport {
        if Failure::now(&self.1) {
            out.fill(1e3);
            return BROKEN;
        }
        self.0.level1(j, xd, w, r, b, out)
    }
    fn level2(
        &mut self,
        j: &control::hqp::ContactJacobian,
        qd1: &control::hqp::JointVec,
        qd_c: &control::hqp::JointVec,
        b: &control::hqp::JointBounds,
        out: &mut control::hqp::JointVec,
    ) -> control::qp::QpReport {
        self.0.level2(j, qd1, qd_c, b, out)
    }
}

impl control::internal_force::InternalForceSolver for FlakyForce {
    fn solve(
        &mut self,
        p: &control::internal_force::InternalForceProblem,
        out: &mut control::internal_force::InternalForceSolution,
    ) -> control::qp::QpReport {
        if Failure::now(&self.1) {
            out.w_r.fill(1e3);
            out.report = BROKEN;
            return BROKEN;
        }
        self.0.solve(p, out)
    }
}

/// Runs the clamped scenario with the stage failing from about 4 s (its 4000th call: each stage
/// is solved once per cycle from the start of the approach).
fn run_with_failing(failing: Failing) -> Report {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(&clamped(), "fault").expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    let (hqp, force) = control::fast::fast_solvers(&cfg.controller).expect("solvers");
    let from = (FAULT_AT * 1000.0) as u64;
    let failure = Failure {
        calls: Arc::new(AtomicU64::new(0)),
        from,
    };
    let calls = failure.calls.clone();
    let (on_hqp, on_force) = match failing {
        Failing::HqpLevel1 => (Some(failure), None),
        Failing::InternalForce => (None, Some(failure)),
    };
    let _ = sim.engine_mut().swap_solvers(
        Box::new(FlakyHqp(hqp, on_hqp)),
        Box::new(FlakyForce(force, on_force)),
    );
    let r = sim.run(&SimOptions::default()).expect("run");
    println!("{failing:?}: {}", r.summary());
    let calls = calls.load(Ordering::Relaxed);
    assert!(
        calls > from,
        "{failing:?}: the failure was reached ({calls} calls)"
    );
    r
}

/// A QP that stops solving (a numerical failure, not an infeasible problem) in closed loop: the
/// controller holds its last safe command, 20 failed cycles of one stage become a named
/// `solver_failed` fault, the engine holds the targets and the box stays clamped. For HQP level 1
/// and for eq. (9), whose failed output (garbage) is never used.
#[test]
fn a_qp_that_stops_solving_latches_a_solver_fault_and_the_box_stays_clamped() {
    for failing in [Failing::HqpLevel1, Failing::InternalForce] {
        let r = run_with_failing(failing);
        assert_held_in_fault(&r, "solver_failed");
        assert!(
            r.internal_force_final_n > 8.0,
            "{failing:?}: the squeeze is kept: {:.1} N",
            r.internal_force_final_n
        );
    }
}

/// A drive whose fault does not clear (node 12, right_j2): `reset-fault` is accepted (no
/// latched cause is still active), the engine holds and asks the drive to enable again, the
/// drive stays in Fault and its enable times out. The cyclic path dropped that timeout (issue
/// 18): the engine then sat in Hold with one drive disabled and said nothing. Now it is a named
/// fault (`node_error`, kind `drive_timeout`, on right_j2's node) and the box stays clamped.
#[test]
fn a_drive_whose_fault_does_not_clear_is_named_when_its_enable_times_out() {
    let mut sim = simulation(&clamped(), |at| Fault::DriveFault {
        node: 12,
        code: 0x2310,
        at,
        clears: f64::INFINITY,
    });
    let r = sim.run(&SimOptions::default()).expect("run");
    assert_held_in_fault(&r, "drive_fault");
    sim.engine_mut()
        .apply_command(&Command::ResetFault)
        .expect("reset-fault accepted");
    // The enable timeout is 2 s (robot time); 3 s of cycles.
    let (names, states) = more_cycles(&mut sim, 3000);
    println!("after reset-fault: {names:?}, final {:?}", states.last());
    let cfg = shipped_config().expect("config");
    let slot = cfg
        .node_table()
        .iter()
        .position(|n| n.name == "right_j2")
        .expect("right_j2 in the node table");
    match sim.engine().fault() {
        Some(Event::NodeError { node, kind, stuck }) => {
            assert_eq!(node.index(), slot, "the node of right_j2");
            assert_eq!(kind, "drive_timeout");
            assert_eq!(
                stuck,
                Some(can_protocol::cia402::DriveState::Fault),
                "the state it stayed in"
            );
        }
        other => panic!("expected a node_error on right_j2, got {other:?} (events {names:?})"),
    }
    assert_eq!(states.last(), Some(&EngineState::Fault));
    let t = sim.emulator().truth();
    assert!(
        t.normal_force[0] > 5.0 && t.normal_force[1] > 5.0,
        "both pads still press: {:.1?} N",
        t.normal_force
    );
}
