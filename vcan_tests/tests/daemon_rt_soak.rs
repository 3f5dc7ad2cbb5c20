//! The real engine in the real-time loop at 1 kHz wall clock: `clampd::rt` runs
//! `Engine<MemoryPort, WallPump>` (CANopen master, F/T drivers, controller) on its own thread,
//! with the emulated robot answering on the in-memory buses from another thread (not lockstep:
//! the devices run by themselves, as on the robot).
//!
//! The normal test asserts protocol facts (cycles counted once each, one SYNC round of the robot
//! per cycle, the state reached, the shutdown sequence), not timing. The `#[ignore]`d soak
//! (`cargo test -p vcan_tests --release --test daemon_rt_soak -- --ignored --nocapture`) runs
//! 20 000 cycles and prints the cycle statistics as a benchmark-style report.

use std::sync::Arc;
use std::time::Duration;

use can_protocol::{Clock, Instant};
use clampd::engine::{Engine, WallPump};
use clampd::rt::{self, Cyclic, EngineState, LoopSettings, StatusSnapshot};
use control::model::DualArmModel;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{build_emulator, controller_config, memory_buses, shipped_config};

/// The monotonic clock with the engine's epoch, for the emulator thread.
#[derive(Debug)]
struct EpochClock(std::time::Instant);

impl Clock for EpochClock {
    fn now(&self) -> Instant {
        let us = self.0.elapsed().as_micros();
        Instant::from_micros(u64::try_from(us).unwrap_or(u64::MAX))
    }
}

struct Outcome {
    stats: Box<rt::CycleStats>,
    engine_cycles: u64,
    /// SYNCs the master sent on bus 0 (start-up exchanges and loop cycles).
    syncs: u64,
    robot_rounds: u64,
    final_state: EngineState,
    states_seen: Vec<EngineState>,
    fault_events: Vec<&'static str>,
    setup: rt::RtSetup,
}

fn run(cycles: u64) -> Outcome {
    let cfg = shipped_config().expect("config");
    let scenario =
        Scenario::from_toml("name = \"soak\"\nduration = 1.0\n", "soak").expect("scenario");
    let model = DualArmModel::dual_arm_from_urdf_file(&cfg.urdf).expect("model");
    let (master_ports, robot_ports) = memory_buses(&cfg);
    let emulator = build_emulator(&cfg, &scenario, robot_ports).expect("emulator");
    let epoch = std::time::Instant::now();
    let robot = emulator.spawn(Arc::new(EpochClock(epoch)), Duration::from_micros(20));
    let ctl = controller_config(&cfg.controller, &scenario);
    let mut engine =
        Engine::new(&cfg, ctl, model, master_ports, WallPump::new(epoch)).expect("engine");
    engine.set_epoch(epoch);
    engine.start_up().expect("start-up on wall time");
    let mut settings = LoopSettings::from_config(&cfg, 1.0).expect("settings");
    settings.fifo_priority = Some(50);
    settings.lock_memory = false;
    let mut lp = rt::spawn(engine, settings).expect("spawn");
    let mut states_seen = Vec::new();
    let mut fault_events = Vec::new();
    while lp.monitor.cycles() < cycles {
        std::thread::sleep(Duration::from_millis(20));
        while let Ok(e) = lp.events.pop() {
            if e.event.severity() == rt::Severity::Fault {
                fault_events.push(e.event.name());
            }
        }
        while let Ok(r) = lp.reports.pop() {
            states_seen.push(r.snapshot.state);
        }
    }
    let exit = lp.stopper.stop(Duration::from_secs(2)).expect("stops");
    // Let the robot answer what is still queued before stopping it.
    std::thread::sleep(Duration::from_millis(100));
    let emulator = robot.stop().expect("emulator thread");
    let mut snap = StatusSnapshot::default();
    exit.engine.snapshot(&mut snap);
    Outcome {
        engine_cycles: exit.engine.cycles(),
        syncs: exit.engine.master().buses()[0].cycles(),
        robot_rounds: emulator.counters().rounds,
        final_state: snap.state,
        states_seen,
        fault_events,
        setup: lp.setup,
        stats: exit.stats,
    }
}

fn report(o: &Outcome) {
    let s = &o.stats;
    let us = |v: Option<u64>| v.unwrap_or(0) as f64 / 1e3;
    let signed = |v: Option<i64>| v.unwrap_or(0) as f64 / 1e3;
    println!("rt set-up: {:?}", o.setup);
    println!("{}", s.summary());
    println!(
        "cycles {} (engine {}; SYNCs incl. start-up {}, robot rounds {}), overruns {}, skipped {}, deadline misses {}",
        s.cycles,
        o.engine_cycles,
        o.syncs,
        o.robot_rounds,
        s.overruns,
        s.skipped_cycles,
        s.deadline_misses
    );
    println!(
        "jitter p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; step p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; busy p99 {:.1} µs",
        us(s.jitter.percentile_abs_ns(0.5)),
        us(s.jitter.percentile_abs_ns(0.99)),
        us(s.jitter.percentile_abs_ns(0.999)),
        signed(s.jitter.max_ns()),
        us(s.step.percentile_abs_ns(0.5)),
        us(s.step.percentile_abs_ns(0.99)),
        signed(s.step.max_ns()),
        us(s.busy.percentile_abs_ns(0.99)),
    );
    let mut counts: Vec<(&str, usize)> = Vec::new();
    for name in &o.fault_events {
        match counts.iter_mut().find(|(n, _)| n == name) {
            Some((_, c)) => *c += 1,
            None => counts.push((name, 1)),
        }
    }
    println!(
        "PDOs missing (per node slot) {:?}, late {:?}; fault events {counts:?}",
        &s.pdo_missing[..16],
        &s.pdo_late[..16],
    );
}

#[test]
fn the_real_engine_runs_in_the_rt_loop_with_the_robot_in_another_thread() {
    let o = run(2000);
    report(&o);
    let s = &o.stats;
    assert!(s.cycles >= 2000);
    assert_eq!(
        o.engine_cycles, s.cycles,
        "every loop cycle is one engine cycle"
    );
    // One SYNC round of the robot per SYNC (start-up exchanges and loop cycles): no SYNC round
    // is lost or merged (the last loop cycle's and the safe stop's SYNC, which makes the drives
    // apply the quick stop, may be unprocessed when the robot thread stops).
    assert!(o.syncs >= s.cycles);
    assert!(
        o.robot_rounds + 2 >= o.syncs && o.robot_rounds <= o.syncs,
        "{} robot rounds for {} SYNCs",
        o.robot_rounds,
        o.syncs
    );
    assert!(
        o.states_seen.contains(&EngineState::Hold),
        "the loop reported Hold: {:?}",
        o.states_seen
    );
    assert_eq!(
        o.final_state,
        EngineState::Stopped,
        "held, then safe-stopped"
    );
    // Missing PDOs are counted per node: in total at most one per node per cycle.
    let missing: u64 = s.pdo_missing.iter().sum();
    assert!(missing <= 16 * s.cycles);
}

#[test]
#[ignore = "benchmark-style report: 20 000 cycles (20 s) at 1 kHz wall clock"]
fn soak_20000_cycles_report() {
    let o = run(20_000);
    report(&o);
    assert_eq!(o.engine_cycles, o.stats.cycles);
}
