//! The pipelined closed loop (the physics of cycle k+1 on a second thread while the engine computes
//! cycle k) is exact: cycle by cycle, the ground truth and the controller's outputs are bit-for-bit
//! those of the sequential loop, through a clamp, a support removal, a load placed by hand, a push on
//! the box and a force on an arm.

use clampd::rt::EngineState;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{Simulation, shipped_config};

const SCENARIO: &str = r#"
name = "pipeline"
duration = 2.6
[object]
mass = 0.4
[[event]]
at = 0.0
kind = "clamp"
[[event]]
at = 1.0
kind = "remove_support"
[[event]]
at = 1.1
kind = "add_load"
mass = 0.2
[[event]]
at = 1.6
until = 2.0
kind = "box_wrench"
wrench = [0.0, 0.0, 0.0, 6.0, 0.0, 0.0]
[[event]]
at = 2.0
until = 2.5
kind = "link_force"
link = "left_link4"
point = [0.0, 0.0, 0.0]
force = [0.0, 0.0, -15.0]
"#;

/// Every cycle: joint positions and velocities, box pose, pad forces and slip (truth) and the joint
/// targets the engine sent, as bit patterns.
fn trace(sim: &mut Simulation, cycles: u64) -> Vec<u64> {
    let mut out = Vec::with_capacity(cycles as usize * 56);
    sim.run_cycles_with(cycles, |sim| {
        let t = sim.emulator().truth();
        out.extend(t.q.iter().chain(t.qd.iter()).map(|v| v.to_bits()));
        out.extend(
            t.box_pose
                .translation
                .vector
                .iter()
                .chain(t.box_pose.rotation.coords.iter())
                .map(|v| v.to_bits()),
        );
        out.extend(
            t.normal_force
                .iter()
                .chain(&t.slip_distance)
                .map(|v| v.to_bits()),
        );
        out.extend(sim.engine().output().q_target.iter().map(|v| v.to_bits()));
    })
    .expect("closed loop");
    out
}

#[test]
fn pipelined_and_sequential_closed_loops_are_bit_identical_cycle_by_cycle() {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(SCENARIO, "pipeline").expect("scenario");
    let cycles = 2600;

    let mut seq = Simulation::new(&cfg, &s).expect("start-up");
    seq.set_pipelined(false).expect("sequential");
    let a = trace(&mut seq, cycles);
    assert_eq!(seq.profile().timing.pipelined_steps, 0);

    let mut pip = Simulation::new(&cfg, &s).expect("start-up");
    pip.set_pipelined(true).expect("physics thread");
    // Every step on the worker, even on a loaded machine (no fallback to the round).
    pip.emulator_mut().set_always_wait_for_worker(true);
    let before = pip.profile().timing;
    let b = trace(&mut pip, cycles);
    let t = pip.profile().timing.since(&before);
    assert_eq!(t.steps, cycles);
    assert_eq!(
        t.pipelined_steps,
        cycles - 1,
        "every cycle after the first ran ahead"
    );
    assert_eq!(t.withdrawn_steps, 0);

    assert_eq!(a.len(), b.len());
    let first = a.iter().zip(&b).position(|(x, y)| x != y);
    assert_eq!(first, None, "first differing value at index {first:?}");

    // The scenario did what it says: clamped, the box hanging in the grip with the load on it.
    let y = pip.emulator().truth();
    assert_eq!(pip.engine().state(), EngineState::Clamped);
    assert!(
        y.normal_force.iter().all(|&n| n > 1.0),
        "both pads press: {:?}",
        y.normal_force
    );
    assert!(y.support_force.abs() < 1e-9, "the table is gone");
    assert!(
        pip.emulator().world().time() > 2.6,
        "the world ran the whole scenario"
    );
}

#[test]
fn a_scenario_error_met_while_running_ahead_is_returned() {
    let cfg = shipped_config().expect("config");
    let text = SCENARIO.replace("left_link4", "no_such_link");
    let s = Scenario::from_toml(&text, "pipeline").expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    let err = sim.run_cycles(2600).expect_err("unknown link");
    let msg = err.to_string();
    assert!(msg.contains("no_such_link"), "{msg}");
}

#[test]
fn the_world_can_be_read_while_the_next_cycle_runs_ahead() {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(SCENARIO, "pipeline").expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    sim.emulator_mut().set_always_wait_for_worker(true);
    let mut ahead = 0u32;
    sim.run_cycles_with(300, |sim| {
        let e = sim.emulator();
        // two read guards in one expression; the world is one cycle ahead of the truth when the
        // next cycle's physics was started
        let (t_world, t_truth) = (e.world().time(), e.world().truth().time);
        assert!(t_world >= e.truth().time && t_world == t_truth);
        if e.step_in_flight() {
            ahead += 1;
            assert!(t_world > e.truth().time, "the started step has run");
        }
    })
    .expect("closed loop");
    assert!(
        ahead >= 299,
        "the physics ran ahead in {ahead} of 300 cycles"
    );
}
