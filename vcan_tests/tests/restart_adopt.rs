//! Issue 21, deliverable 1: a restart never drops the object. The daemon dies while it clamps a
//! hanging 400 g box (SIGKILL, SIGTERM, the watchdog's kill mid-cycle, a power cut of the PC),
//! the drives keep holding, and a new engine starts on the same buses: its start-up must adopt
//! the holding drives and the clamp. Asserted on the emulator's ground truth for every cycle
//! from the kill to 2 s after the restart: the box stays in the grip (slip ≤ 1.5 mm, no drop),
//! both pad forces stay ≥ 80 % of their value at the kill, the joint targets never step by more
//! than the bound below, and no drive that held was ever sent a controlword that drops torque
//! (disable voltage, shutdown, switch on / disable operation, fault reset; recorded by the
//! emulated drives).

use std::time::Duration;

use can_protocol::MemoryPort;
use can_protocol::cia402::{Cia402Drive, DriveState};
use clampd::engine::EngineError;
use clampd::rt::EngineState;
use vcan_tests::emulator::Emulator;
use vcan_tests::emulator::RoundRecord;
use vcan_tests::physics::NJ;
use vcan_tests::scenario::{Scenario, clamped_timeline_toml};
use vcan_tests::sim::{Kill, Simulation, shipped_config};

/// Cycles before the kill: clamp at 0 s, support removed at 1.5 s, weight re-latched at 2.5 s,
/// the box hangs in the grip from then on; by 6.5 s the slip guard's squeeze floor (raised by the
/// lift, decaying with `slip.decay_tau` = 1 s) has settled onto eq. (9)'s optimum, so the kill
/// finds the squeeze the clamp keeps (a kill during the decay would compare against a transient).
const CLAMPED_CYCLES: u64 = 6500;
/// Cycles run after the restart.
const AFTER_CYCLES: u64 = 2000;
/// Largest joint target step per cycle allowed at any time (rad). The defect it excludes: the
/// old start-up stepped every target to its measured position, 4 mrad on j1 at once (53 190
/// counts); the clamp's own motion in the second before the kill is well below this bound (the
/// test prints it), and the controller's own last-line limit |Δq| ≤ q̇_max Δt is far above
/// it, so only a jump of the start-up can break it.
const MAX_TARGET_STEP: f64 = 2e-4;
/// Largest slip of the box in the pads during the restart (m).
const MAX_SLIP: f64 = 1.5e-3;
/// Pad forces never below this fraction of their value at the kill.
const MIN_FORCE_FRACTION: f64 = 0.8;

fn clamped() -> Simulation {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(&clamped_timeline_toml("restart", 60.0, ""), "restart")
        .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    sim.set_pipelined(false).expect("sequential");
    sim.run_cycles(CLAMPED_CYCLES).expect("clamp");
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    sim
}

fn max_target_step(rounds: &[RoundRecord]) -> (f64, usize, usize) {
    let mut worst = (0.0, 0, 0);
    for (k, w) in rounds.windows(2).enumerate() {
        for j in 0..NJ {
            let d = (w[1].targets[j] - w[0].targets[j]).abs();
            if d > worst.0 {
                worst = (d, j, k);
            }
        }
    }
    worst
}

/// Puts drive `j` of `emu` in CiA 402 state `state` (its own safety logic, while no master ran).
fn force_drive_state(emu: &mut Emulator<MemoryPort>, j: usize, state: DriveState) {
    emu.drive_mut(j)
        .expect("drive")
        .set_drive(Cia402Drive::in_state(state));
}

fn restart(kill: Kill, gap: Duration, keep_ft_bias: bool) {
    restart_in(kill, gap, keep_ft_bias, |_| {});
}

/// As [`restart`], with `in_gap` applied to the emulator before the new engine starts.
fn restart_in(
    kill: Kill,
    gap: Duration,
    keep_ft_bias: bool,
    in_gap: impl FnOnce(&mut Emulator<MemoryPort>),
) {
    let cfg = shipped_config().expect("config");
    let mut sim = clamped();
    // The clamp's own motion before the kill, for comparison with the bound.
    sim.emulator_mut().record_rounds(true);
    sim.run_cycles(1000).expect("clamped");
    let (before, _, _) = max_target_step(sim.emulator().recorded_rounds());
    let truth = sim.emulator().truth().clone();
    let force0 = truth.normal_force;
    let slip0 = truth.slip_distance;
    let z0 = truth.box_pose.translation.z;
    let squeeze0 = sim.engine().output().diag.squeeze_force;
    sim.emulator_mut().record_rounds(true);

    let mut sim = sim
        .restart_with(kill, gap, &cfg, keep_ft_bias, in_gap)
        .expect("restart");
    let state_at_start = sim.engine().state();
    let adopted_squeeze = sim.engine().adopted_clamp().map_or(f64::NAN, |c| c.squeeze);
    // Without the saved bias the adopted squeeze is the squeeze target's floor until the release.
    assert_eq!(
        sim.engine().squeeze_floor().is_some(),
        !keep_ft_bias,
        "{kill:?}: squeeze floor {:?} with the bias kept {keep_ft_bias}",
        sim.engine().squeeze_floor()
    );
    sim.run_cycles(AFTER_CYCLES).expect("after the restart");

    let rounds = sim.emulator().recorded_rounds();
    let n = rounds.len();
    let mut min_force = [f64::INFINITY; 2];
    let mut max_slip = 0.0f64;
    let mut max_drop = 0.0f64;
    for r in rounds {
        for i in 0..2 {
            min_force[i] = min_force[i].min(r.truth.normal_force[i]);
            max_slip = max_slip.max(r.truth.slip_distance[i] - slip0[i]);
        }
        max_drop = max_drop.max(z0 - r.truth.box_pose.translation.z);
    }
    let (step, step_j, step_k) = max_target_step(rounds);
    let last = &rounds[n - 1].truth;
    let squeeze1 = sim.engine().output().diag.squeeze_force;
    println!(
        "{kill:?} gap {gap:?} bias kept {keep_ft_bias}: {n} cycles recorded; pad forces at the kill {:.2}/{:.2} N, min {:.2}/{:.2} N, end {:.2}/{:.2} N; adopted squeeze {:.2} N (controller before {:.2} N, after {:.2} N); slip {:.3} mm, box drop {:.3} mm; max target step {:.2e} rad (joint {step_j}, cycle {step_k}; before the kill {:.2e})",
        force0[0],
        force0[1],
        min_force[0],
        min_force[1],
        last.normal_force[0],
        last.normal_force[1],
        adopted_squeeze,
        squeeze0,
        squeeze1,
        max_slip * 1e3,
        max_drop * 1e3,
        step,
        before,
    );
    // The physical facts first (they are what a broken start-up breaks), then the states.
    for i in 0..2 {
        assert!(
            min_force[i] >= MIN_FORCE_FRACTION * force0[i],
            "{kill:?}: pad {i} force fell to {:.2} N (was {:.2} N at the kill)",
            min_force[i],
            force0[i]
        );
    }
    assert!(
        max_slip <= MAX_SLIP,
        "{kill:?}: slip {:.3} mm",
        max_slip * 1e3
    );
    assert!(
        max_drop < 2e-3,
        "{kill:?}: box dropped {:.3} mm",
        max_drop * 1e3
    );
    assert!(
        step <= MAX_TARGET_STEP,
        "{kill:?}: joint {step_j} target stepped {step:.2e} rad in one cycle (cycle {step_k})"
    );
    assert!(
        (squeeze1 - squeeze0).abs() < 0.2 * squeeze0,
        "{kill:?}: squeeze {squeeze1:.2} N after, {squeeze0:.2} N before"
    );
    assert_eq!(
        state_at_start,
        EngineState::Clamped,
        "{kill:?}: the restarted engine adopts the clamp"
    );
    assert_eq!(sim.engine().state(), EngineState::Clamped, "{kill:?}");
    assert!(
        sim.engine().fault().is_none(),
        "{kill:?}: {:?}",
        sim.engine().fault()
    );
    for j in 0..NJ {
        let h = sim
            .emulator()
            .drive(j)
            .expect("drive")
            .drive()
            .holding_commands();
        assert_eq!(
            h.torque_off(),
            0,
            "{kill:?}: drive {j} was sent a torque-off command while holding: {h:?}"
        );
        assert!(
            h.enable_operation > 0,
            "{kill:?}: drive {j} never enabled: {h:?}"
        );
        if kill == Kill::Sigterm {
            assert!(
                h.quick_stop > 0,
                "the safe stop quick-stops drive {j}: {h:?}"
            );
        }
        assert!(
            sim.emulator()
                .drive(j)
                .expect("drive")
                .drive()
                .is_operation_enabled(),
            "{kill:?}: drive {j} is not in Operation enabled"
        );
    }
}

#[test]
fn sigkill_while_clamped_the_restart_keeps_the_box() {
    restart(Kill::Sigkill, Duration::from_secs(2), true);
}

#[test]
fn sigterm_while_clamped_the_restart_keeps_the_box() {
    restart(Kill::Sigterm, Duration::from_secs(2), true);
}

#[test]
fn a_watchdog_kill_mid_cycle_the_restart_keeps_the_box() {
    restart(Kill::WatchdogMidCycle, Duration::from_secs(2), true);
}

#[test]
fn a_power_cut_of_the_pc_the_restart_keeps_the_box() {
    // The drives hold for 10 s with no SYNC while the PC boots; the F/T biases written to the
    // state directory at the last tare survive the power cut.
    restart(Kill::PowerCut, Duration::from_secs(10), true);
}

#[test]
fn a_power_cut_that_lost_the_saved_ft_bias_the_restart_keeps_the_squeeze() {
    // The state directory's ft_bias.json is gone (a new disk, a wiped /var/lib): the restarted
    // engine reads the pad forces with a zero bias, the sensors' offsets in them. Before the
    // squeeze floor the object weight latched with the offsets lowered eq. (9)'s squeeze from
    // 14.46 to 11.98 N and the pads fell to 80.0 % of their force at the kill.
    restart(Kill::PowerCut, Duration::from_secs(10), false);
}

#[test]
fn a_drive_in_quick_stop_is_adopted_at_its_position_demand_not_at_a_stale_target() {
    // After the SIGTERM's quick stop, left_j4's 0x607A holds a target 10 000 counts (0.75 mrad)
    // away from where its quick stop holds the joint (a last RPDO the drive took into 0x607A
    // but ignores in Quick stop active). Adopting 0x607A, as before, stepped the joint's target
    // by that much at the enable (transition 16); adopting 0x6062, the demand the position loop
    // tracks, moves nothing (the target-step bound of `restart` is 0.2 mrad).
    restart_in(Kill::Sigterm, Duration::from_secs(2), true, |emu| {
        let d = emu.drive_mut(3).expect("drive");
        assert_eq!(
            d.drive().state(),
            DriveState::QuickStopActive,
            "left_j4 after the safe stop"
        );
        let t = d.target_position();
        d.set_target_position(t + 10_000);
    });
}

#[test]
fn a_drive_braked_while_no_daemon_ran_refuses_start_up_and_drops_nothing() {
    // left_j4 (index 3) went to Switch on disabled on its own (an STO, a local disable) while
    // the daemon was dead: its brake holds the joint under the squeeze. Start-up used to exit 1
    // (a restart loop under systemd, each start probing the drives again), and then sent it NMT
    // reset communication before it read the pad forces.
    refused_start_up(
        &[(3, DriveState::SwitchOnDisabled)],
        &["left_j4 (switch on disabled)"],
    );
}

#[test]
fn a_faulted_drive_with_a_clamped_object_refuses_start_up_and_drops_nothing() {
    // right_j2 (index 8) is in Fault: its enable needs a fault reset with the cause unknown.
    refused_start_up(&[(8, DriveState::Fault)], &["right_j2 (fault)"]);
}

#[test]
fn every_drive_braked_with_a_clamped_object_refuses_start_up_and_drops_nothing() {
    // An emergency stop (STO) while the box was clamped: every drive in Switch on disabled,
    // every brake holds its joint under the squeeze. No drive is adopted; the start-up must
    // still read the pad forces before it resets or enables anything. The old start-up, with no
    // drive to adopt, never looked (this test: it did not refuse): it reset all 14, enabled them
    // with target = actual — which opens every brake into the squeeze — and tared.
    let unheld: Vec<(usize, DriveState)> =
        (0..NJ).map(|j| (j, DriveState::SwitchOnDisabled)).collect();
    refused_start_up(
        &unheld,
        &[
            "left_j1 (switch on disabled)",
            "right_j7 (switch on disabled)",
        ],
    );
}

/// The drives of `unheld` are in their state (no torque) when the new daemon starts: start-up
/// refuses with ClampedWithoutTorque naming exactly them (`named`: some of the names it must
/// contain; `clampd run` exits 3, which the unit does not restart on), sends them no NMT command
/// at all (no reset communication before it knew the object is clamped; read from the frames the
/// emulated devices received), sends nothing that drops torque, and the other drives go on
/// holding the box.
fn refused_start_up(unheld: &[(usize, DriveState)], named: &[&str]) {
    let cfg = shipped_config().expect("config");
    let sim = clamped();
    let truth = sim.emulator().truth().clone();
    let (force0, slip0) = (truth.normal_force, truth.slip_distance);
    let (err, mut emu) = sim
        .restart_refused(Kill::Sigkill, Duration::from_secs(2), &cfg, true, |emu| {
            for &(j, state) in unheld {
                force_drive_state(emu, j, state);
            }
            emu.record_frames(true);
        })
        .expect("restart")
        .expect("start-up must refuse");
    let text = err.to_string();
    println!("refused: {text}");
    assert!(
        matches!(err, EngineError::ClampedWithoutTorque { .. }),
        "the error is ClampedWithoutTorque: {err:?}"
    );
    for n in named {
        assert!(text.contains(n), "the error names {n}: {text}");
    }
    assert_eq!(
        text.matches("_j").count(),
        unheld.len(),
        "the error names the {} unheld drives and no other: {text}",
        unheld.len()
    );
    assert_eq!(clampd::engine::EXIT_CLAMPED_WITHOUT_TORQUE, 3);
    // What the refused start-up sent: NMT (COB-ID 0, [command, node]) per node.
    let frames = emu.recorded_frames();
    assert!(
        frames.iter().any(|(_, f)| f.id().raw() == 0x80),
        "the start-up exchanged SYNC (it read the pad forces): {} frames",
        frames.len()
    );
    let nmt: Vec<(u8, u8)> = frames
        .iter()
        .filter(|(_, f)| f.id().raw() == 0 && f.dlc() == 2)
        .map(|(_, f)| (f.data()[0], f.data()[1]))
        .collect();
    println!("NMT commands of the refused start-up (command, node): {nmt:?}");
    for &(j, state) in unheld {
        let node = emu.drive(j).expect("drive").device().node().raw();
        let to_it: Vec<&(u8, u8)> = nmt.iter().filter(|&&(_, n)| n == node || n == 0).collect();
        assert!(
            to_it.is_empty(),
            "drive {j} (node {node}, {state:?}, no torque while the object is clamped) was sent NMT {to_it:?} before the start-up refused"
        );
    }
    // The process is gone: the drives hold on their own for 2 s more.
    emu.run_without_master(2000);
    let t = emu.truth();
    for i in 0..2 {
        assert!(
            t.normal_force[i] >= MIN_FORCE_FRACTION * force0[i],
            "pad {i}: {:.2} N after the refusal (was {:.2} N)",
            t.normal_force[i],
            force0[i]
        );
        assert!(
            t.slip_distance[i] - slip0[i] <= MAX_SLIP,
            "pad {i} slip {:.3} mm",
            (t.slip_distance[i] - slip0[i]) * 1e3
        );
    }
    println!(
        "after the refusal: pad forces {:.2}/{:.2} N (at the kill {:.2}/{:.2} N)",
        t.normal_force[0], t.normal_force[1], force0[0], force0[1]
    );
    for j in 0..NJ {
        let d = emu.drive(j).expect("drive").drive();
        let h = d.holding_commands();
        assert_eq!(
            h.torque_off(),
            0,
            "drive {j} was sent a torque-off command while holding: {h:?}"
        );
        match unheld.iter().find(|(u, _)| *u == j) {
            Some(&(_, state)) => assert_eq!(
                d.state(),
                state,
                "drive {j} left the state it had (it was sent a command)"
            ),
            // The refused start-up's master heartbeat armed the drives' consumers (0x1016);
            // with that process gone too they quick-stop and hold in Quick stop active.
            None => assert_eq!(
                d.state(),
                DriveState::QuickStopActive,
                "drive {j} stopped holding"
            ),
        }
    }
}
