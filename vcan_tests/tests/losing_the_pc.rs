//! Issue 15 item 4, "losing the PC", in closed loop on the in-memory bus: the engine produces its
//! heartbeat (COB-ID 0x700 + `faults.master_node_id`) and sets every drive up to consume it
//! (0x1016) with the shipped reaction (0x6007 = 3 quick stop, 0x605A = 6 stay in Quick stop
//! active). A 400 g box hangs in the grip; the daemon dies (SIGKILL: the engine is no longer
//! stepped, the emulator runs its physics and its devices' clock on). Asserted on the emulator's
//! ground truth: every drive is in Quick stop active within the consumer time + 2 cycles of the
//! kill (and not before the consumer time less one heartbeat period), the box stays in the grip
//! (true slip < 1 mm, true normal forces ≥ 80 % of their value at the kill), then a fresh engine
//! adopts all 14 drives from Quick stop active with no target step (< 0.2 mrad per cycle, and the
//! first commanded target within 1 mrad of the held demand) and the box is still held 2 s later.
//! With the heartbeat running normally no drive ever reacts; and a loop that stalls beyond the
//! consumer time (in Hold) finds its drives holding, latches a fault, and `reset-fault` brings them
//! back to Operation enabled at their held targets.

use std::time::Duration;

use can_protocol::cia402::DriveState;
use clampd::rt::EngineState;
use vcan_tests::emulator::RoundRecord;
use vcan_tests::physics::NJ;
use vcan_tests::scenario::{Scenario, clamped_timeline_toml};
use vcan_tests::sim::{Kill, Simulation, shipped_config};

/// Clamp at 0 s, support removed at 1.5 s, weight latched at 2.5 s; by 6.5 s the squeeze has
/// settled (as in `restart_adopt.rs`).
const CLAMPED_CYCLES: u64 = 6500;
/// Largest joint target step per cycle at any time (rad), as in `restart_adopt.rs`.
const MAX_TARGET_STEP: f64 = 2e-4;
/// Largest distance between the target a drive held through the gap and the first one the new
/// engine commands (rad).
const MAX_ADOPTION_JUMP: f64 = 1e-3;
/// Largest true slip of the box in the pads from the kill to the end (m).
const MAX_SLIP: f64 = 1e-3;
/// True pad normal forces never below this fraction of their value at the kill.
const MIN_FORCE_FRACTION: f64 = 0.8;

fn clamped() -> Simulation {
    let cfg = shipped_config().expect("config");
    let s = Scenario::from_toml(
        &clamped_timeline_toml("losing_the_pc", 60.0, ""),
        "losing_the_pc",
    )
    .expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    sim.set_pipelined(false).expect("sequential");
    sim.run_cycles(CLAMPED_CYCLES).expect("clamp");
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    sim
}

fn state(sw: u16) -> DriveState {
    DriveState::from_statusword(sw)
}

#[test]
fn with_the_master_heartbeat_running_no_drive_ever_reacts_during_seconds_of_clamping() {
    let cfg = shipped_config().expect("config");
    let f = &cfg.faults;
    assert_eq!(
        (
            f.master_node_id,
            f.master_heartbeat_ms,
            f.drive_heartbeat_consumer_ms
        ),
        (127, 20, 200),
        "the shipped values this test is written for"
    );
    let mut sim = clamped();
    let sent0: Vec<u64> = sim
        .engine()
        .master()
        .buses()
        .iter()
        .map(|b| b.heartbeats_sent())
        .collect();
    sim.emulator_mut().record_rounds(true);
    sim.run_cycles(5000).expect("clamped");
    let rounds = sim.emulator().recorded_rounds();
    assert_eq!(rounds.len(), 5000);
    for (k, r) in rounds.iter().enumerate() {
        for (j, &sw) in r.statuswords.iter().enumerate() {
            assert_eq!(
                state(sw),
                DriveState::OperationEnabled,
                "drive {j} left Operation enabled at cycle {k} (statusword {sw:#06x})"
            );
        }
    }
    for j in 0..NJ {
        let d = sim.emulator().drive(j).expect("drive");
        assert_eq!(
            d.device().od().get_u32(0x1016, 1),
            Some((127 << 16) | 200),
            "drive {j}: 0x1016:01"
        );
        assert_eq!(
            d.device().od().get_i16(0x6007, 0),
            Some(3),
            "drive {j}: 0x6007"
        );
        assert_eq!(
            d.device().od().get_i16(0x605A, 0),
            Some(6),
            "drive {j}: 0x605A"
        );
        assert!(d.consumer_armed(), "drive {j} hears the master");
        assert_eq!(d.heartbeat_losses(), 0, "drive {j} missed the master");
    }
    // 5 s at one heartbeat per 20 ms on each of the 8 buses.
    for (b, bus) in sim.engine().master().buses().iter().enumerate() {
        let n = bus.heartbeats_sent() - sent0[b];
        assert!((249..=251).contains(&n), "bus {b}: {n} heartbeats in 5 s");
    }
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    assert!(sim.engine().fault().is_none(), "{:?}", sim.engine().fault());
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

#[test]
fn when_the_daemon_dies_every_drive_quick_stops_in_time_holds_the_box_and_is_adopted_without_a_jump()
 {
    let cfg = shipped_config().expect("config");
    let consumer_ms = u64::from(cfg.faults.drive_heartbeat_consumer_ms);
    let period_ms = u64::from(cfg.faults.master_heartbeat_ms);
    let mut sim = clamped();
    sim.run_cycles(1000).expect("clamped");
    let truth = sim.emulator().truth().clone();
    let (force0, slip0) = (truth.normal_force, truth.slip_distance);
    sim.emulator_mut().record_rounds(true);
    let gap = Duration::from_secs(2);
    let mut sim = sim
        .restart_with(Kill::Sigkill, gap, &cfg, true, |emu| {
            for j in 0..NJ {
                let d = emu.drive(j).expect("drive");
                assert_eq!(d.heartbeat_losses(), 1, "drive {j}: one loss in the gap");
                assert_eq!(d.connection_aborts(), 1, "drive {j}: one reaction");
            }
        })
        .expect("restart");
    let probes: Vec<_> = (0..NJ)
        .map(|j| sim.engine().master().drive_probe(j).expect("probed"))
        .collect();
    sim.run_cycles(2000).expect("after the restart");

    let rounds = sim.emulator().recorded_rounds();
    let kill = rounds
        .iter()
        .position(|r| !r.with_master)
        .expect("cycles without a master");
    let back = kill
        + rounds[kill..]
            .iter()
            .position(|r| r.with_master)
            .expect("the new engine's rounds");
    assert_eq!(back - kill, 2000, "the gap is 2 s of 1 ms cycles");
    // Reaction time per drive: cycles from the kill until its statusword shows Quick stop
    // active (the first cycle without a master is 1 ms after the kill).
    let mut reacted_ms = [0u64; NJ];
    for (j, reacted) in reacted_ms.iter_mut().enumerate() {
        let at = rounds[kill..back]
            .iter()
            .position(|r| state(r.statuswords[j]) != DriveState::OperationEnabled)
            .unwrap_or_else(|| panic!("drive {j} never reacted"));
        *reacted = at as u64 + 1;
        for (k, r) in rounds[kill + at..back].iter().enumerate() {
            assert_eq!(
                state(r.statuswords[j]),
                DriveState::QuickStopActive,
                "drive {j}, {} ms after the kill",
                at + k + 1
            );
        }
    }
    println!("reaction after the kill (ms) per drive: {reacted_ms:?}");
    for (j, &ms) in reacted_ms.iter().enumerate() {
        assert!(
            ms <= consumer_ms + 2,
            "drive {j} quick-stopped {ms} ms after the kill (consumer {consumer_ms} ms)"
        );
        assert!(
            ms + period_ms >= consumer_ms,
            "drive {j} quick-stopped {ms} ms after the kill: before its consumer time could pass"
        );
    }
    // The box in the grip from the kill to 2 s after the restart (ground truth).
    let mut min_force = [f64::INFINITY; 2];
    let mut max_slip = 0.0f64;
    for r in &rounds[kill..] {
        for i in 0..2 {
            min_force[i] = min_force[i].min(r.truth.normal_force[i]);
            max_slip = max_slip.max((r.truth.slip_distance[i] - slip0[i]).abs());
        }
    }
    let gap_end = &rounds[back - 1].truth;
    println!(
        "pad forces at the kill {:.2}/{:.2} N, at the end of the gap {:.2}/{:.2} N, min {:.2}/{:.2} N; slip {:.3} mm",
        force0[0],
        force0[1],
        gap_end.normal_force[0],
        gap_end.normal_force[1],
        min_force[0],
        min_force[1],
        max_slip * 1e3
    );
    for i in 0..2 {
        assert!(
            min_force[i] >= MIN_FORCE_FRACTION * force0[i],
            "pad {i}: true normal force fell to {:.2} N (was {:.2} N at the kill)",
            min_force[i],
            force0[i]
        );
    }
    assert!(max_slip < MAX_SLIP, "slip {:.3} mm", max_slip * 1e3);
    // The new engine found every drive in Quick stop active and adopted it.
    for (j, p) in probes.iter().enumerate() {
        assert_eq!(
            p.state(),
            DriveState::QuickStopActive,
            "drive {j} at the probe"
        );
        assert!(p.adopted, "drive {j} adopted");
    }
    // No jump: per-cycle steps, and the first target of the new engine against the held one.
    let (step, step_j, step_k) = max_target_step(&rounds[kill..]);
    // The target each drive follows once the new engine has it back in Operation enabled
    // (transition 16), against the demand it held in Quick stop active through the gap.
    let held = &rounds[back - 1].targets;
    let mut jump = (0.0f64, 0usize);
    let mut lag = 0.0f64;
    for j in 0..NJ {
        let enabled = rounds[back..]
            .iter()
            .find(|r| state(r.statuswords[j]) == DriveState::OperationEnabled)
            .unwrap_or_else(|| panic!("drive {j} never re-enabled"));
        let d = (enabled.targets[j] - held[j]).abs();
        if d > jump.0 {
            jump = (d, j);
        }
        lag = lag.max((held[j] - rounds[back - 1].truth.q[j]).abs());
    }
    println!(
        "max target step {step:.2e} rad (joint {step_j}, cycle {step_k} after the kill); target at the re-enable vs held {:.2e} rad (joint {}); held target vs true position up to {lag:.2e} rad",
        jump.0, jump.1
    );
    assert!(
        step <= MAX_TARGET_STEP,
        "joint {step_j} target stepped {step:.2e} rad"
    );
    assert!(
        jump.0 < MAX_ADOPTION_JUMP,
        "joint {} adopted {:.2e} rad away from its held target",
        jump.1,
        jump.0
    );
    assert_eq!(sim.engine().state(), EngineState::Clamped);
    assert!(sim.engine().fault().is_none(), "{:?}", sim.engine().fault());
    for j in 0..NJ {
        let d = sim.emulator().drive(j).expect("drive");
        assert_eq!(
            d.state(),
            DriveState::OperationEnabled,
            "drive {j} after adoption"
        );
        assert_eq!(
            d.drive().holding_commands().torque_off(),
            0,
            "drive {j} was sent a torque-off command"
        );
        assert!(d.consumer_armed(), "drive {j} hears the new master");
    }
}

#[test]
fn a_daemon_that_stalls_beyond_the_consumer_time_finds_its_drives_holding_and_reset_fault_re_enables_them()
 {
    use can_protocol::Instant;
    use clampd::engine::{Engine, Pump};
    use clampd::rt::Command;
    use control::model::DualArmModel;
    use vcan_tests::sim::{Lockstep, build_emulator, controller_config, memory_buses};

    let cfg = shipped_config().expect("config");
    let scenario =
        Scenario::from_toml("name = \"stall\"\nduration = 1.0\n", "stall").expect("scenario");
    let model = DualArmModel::dual_arm_from_urdf_file(&cfg.urdf).expect("model");
    let (master_ports, robot_ports) = memory_buses(&cfg);
    let emulator = build_emulator(&cfg, &scenario, robot_ports).expect("emulator");
    let pump = Lockstep {
        emulator,
        now: Instant::from_millis(1),
    };
    let ctl = controller_config(&cfg.controller, &scenario);
    let mut engine = Engine::new(&cfg, ctl, model, master_ports, pump).expect("engine");
    engine.start_up().expect("start-up");
    assert_eq!(engine.state(), EngineState::Hold);
    let period = cfg.period();
    let run = |engine: &mut Engine<can_protocol::MemoryPort, Lockstep>, n: u32| {
        let mut names = Vec::new();
        for _ in 0..n {
            let now = engine.pump_mut().now() + period;
            engine.pump_mut().now = now;
            for e in engine.run_cycle(now, now + period).events.iter() {
                names.push(e.name());
            }
        }
        names
    };
    run(&mut engine, 500);
    let held: Vec<i32> = (0..NJ)
        .map(|j| {
            engine
                .pump()
                .emulator
                .drive(j)
                .expect("drive")
                .target_position()
        })
        .collect();
    // The loop stalls for 400 ms (twice the consumer time) while the drives run on.
    let stall = 400;
    engine.pump_mut().emulator.run_without_master(stall);
    engine.pump_mut().now = engine.pump_mut().now() + Duration::from_millis(stall);
    for j in 0..NJ {
        let d = engine.pump().emulator.drive(j).expect("drive");
        assert_eq!(
            d.state(),
            DriveState::QuickStopActive,
            "drive {j} during the stall"
        );
        assert_eq!(d.heartbeat_losses(), 1, "drive {j}");
    }
    // The loop resumes: the drives' EMCY 0x8130 latches a fault; they keep holding.
    let names = run(&mut engine, 100);
    println!("events after the stall: {names:?}");
    assert_eq!(engine.state(), EngineState::Fault, "{names:?}");
    assert!(names.contains(&"emergency"), "{names:?}");
    for (j, &held) in held.iter().enumerate() {
        let d = engine.pump().emulator.drive(j).expect("drive");
        assert!(
            matches!(
                d.state(),
                DriveState::QuickStopActive | DriveState::OperationEnabled
            ),
            "drive {j} stopped holding: {:?}",
            d.state()
        );
        assert_eq!(d.drive().holding_commands().torque_off(), 0, "drive {j}");
        assert_eq!(d.target_position(), held, "drive {j}: target moved");
    }
    // The operator's reset-fault: every drive back in Operation enabled at its held target.
    engine
        .apply_command(&Command::ResetFault)
        .expect("reset-fault is accepted: the master heartbeat is back");
    run(&mut engine, 100);
    assert_eq!(engine.state(), EngineState::Hold);
    for (j, &held) in held.iter().enumerate() {
        let d = engine.pump().emulator.drive(j).expect("drive");
        assert_eq!(
            d.state(),
            DriveState::OperationEnabled,
            "drive {j} after reset-fault"
        );
        assert_eq!(d.drive().holding_commands().torque_off(), 0, "drive {j}");
        assert_eq!(d.target_position(), held, "drive {j}: no jump");
        assert!(d.consumer_armed(), "drive {j}");
    }
}
