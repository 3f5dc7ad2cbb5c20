//! `clampd run --pace X` divides every time of the configuration by X, the heartbeat's too: the
//! producer time written to each node (0x1017, `faults.heartbeat_producer_ms`) and the consumer
//! timeout (`faults.heartbeat_timeout_ms`). A loop slowed to X runs against devices slowed with it
//! (the lockstep emulator in a TCG guest): an unscaled 100 ms timeout there reports a heartbeat
//! lost that is only late. In closed loop (engine + emulator on the in-memory bus, the shipped
//! configuration: 30 ms producer, 100 ms timeout), with the loop's wall period `cycle / pace`: one
//! drive's heartbeat stops for a while, and whether the engine reports it lost is asserted against
//! the scaled timeout on both sides (scaled, not switched off). The master's own heartbeat period
//! (`faults.master_heartbeat_ms`) and the consumer time written to the drives (0x1016,
//! `faults.drive_heartbeat_consumer_ms`) are scaled too, and no drive misses the slowed master.

use std::time::Duration;

use can_protocol::Instant;
use clampd::engine::{Engine, Pump};
use clampd::rt::EngineState;
use control::model::DualArmModel;
use vcan_tests::emulator::Fault;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{Lockstep, build_emulator, controller_config, memory_buses, shipped_config};

/// left_j4 (joint index 3) on node 4 in the shipped configuration.
const NODE: u8 = 4;

/// What one run saw: the producer time the drive was configured with (0x1017, ms), the
/// master's consumer timeout, and whether the engine reported the heartbeat lost.
struct Seen {
    producer_ms: u16,
    timeout: Duration,
    lost: bool,
    /// left_j4's 0x1016:01 (master node << 16 | consumer ms) and the master heartbeat's period.
    consumer_entry: u32,
    master_period: Duration,
    /// Heartbeat consumer timeouts of all 14 drives in the run (the master's heartbeat at its
    /// scaled period against the scaled consumer time: none).
    drive_losses: u64,
}

/// Start-up at `pace`, then in Hold left_j4's heartbeat stops for `gap` of wall (pump) time, and
/// the loop runs on for 3 s of wall time more, at a wall period of `cycle / pace` per cycle.
fn heartbeat_gap(pace: f64, gap: Duration) -> Seen {
    let cfg = shipped_config().expect("config");
    assert_eq!(cfg.faults.heartbeat_producer_ms, 30, "the shipped producer");
    assert_eq!(cfg.faults.heartbeat_timeout_ms, 100, "the shipped timeout");
    let scenario = Scenario::from_toml("name = \"hb\"\nduration = 1.0\n", "hb").expect("scenario");
    let model = DualArmModel::dual_arm_from_urdf_file(&cfg.urdf).expect("model");
    let (master_ports, robot_ports) = memory_buses(&cfg);
    let emulator = build_emulator(&cfg, &scenario, robot_ports).expect("emulator");
    let pump = Lockstep {
        emulator,
        now: Instant::from_millis(1),
    };
    let ctl = controller_config(&cfg.controller, &scenario);
    let mut engine = Engine::new(&cfg, ctl, model, master_ports, pump).expect("engine");
    engine.set_pace(pace);
    engine.start_up().expect("start-up");
    assert_eq!(engine.state(), EngineState::Hold);
    let emu = &engine.pump().emulator;
    let dev = emu.drive(3).expect("left_j4").device();
    assert_eq!(dev.node().raw(), NODE);
    let producer_ms = dev.od().get_u16(0x1017, 0).expect("0x1017");
    let bus = engine
        .master()
        .buses()
        .iter()
        .find(|b| b.node_names().any(|(_, n)| n.raw() == NODE))
        .expect("the bus of node 4");
    let timeout = bus.config().heartbeat_timeout;
    let consumer_entry = dev.od().get_u32(0x1016, 1).expect("0x1016:01");
    let master_period = bus.heartbeat_period().expect("a master heartbeat");
    // The fault window is in robot (simulated) time, which advances one configured period per
    // SYNC round: `pace` × the wall time.
    let t0 = emu.world().time() + 0.1;
    engine.pump_mut().emulator.add_fault(Fault::HeartbeatStop {
        node: NODE,
        at: t0,
        until: t0 + gap.as_secs_f64() * pace,
    });
    let period = cfg.period().div_f64(pace);
    let cycles = ((gap + Duration::from_secs(3)).as_secs_f64() / period.as_secs_f64()) as u64;
    let mut lost = false;
    for _ in 0..cycles {
        let now = engine.pump_mut().now() + period;
        engine.pump_mut().now = now;
        lost |= engine
            .run_cycle(now, now + period)
            .events
            .iter()
            .any(|e| e.name() == "heartbeat_lost");
    }
    let emu = &engine.pump().emulator;
    let drive_losses = (0..14)
        .map(|j| emu.drive(j).expect("drive").heartbeat_losses())
        .sum();
    println!(
        "pace {pace}: 0x1017 = {producer_ms} ms, consumer timeout {timeout:?}, heartbeat stopped for {gap:?} of wall time: lost {lost}; 0x1016:01 = {consumer_entry:#010x}, master heartbeat every {master_period:?}, drive consumer timeouts {drive_losses}"
    );
    Seen {
        producer_ms,
        timeout,
        lost,
        consumer_entry,
        master_period,
        drive_losses,
    }
}

#[test]
fn at_pace_1_the_configured_heartbeat_times_apply() {
    let s = heartbeat_gap(1.0, Duration::from_millis(500));
    assert_eq!(s.producer_ms, 30);
    assert_eq!(s.timeout, Duration::from_millis(100));
    assert!(s.lost, "a 500 ms gap exceeds the 100 ms timeout");
    assert_eq!(s.consumer_entry, (127 << 16) | 200, "0x1016:01");
    assert_eq!(s.master_period, Duration::from_millis(20));
    assert_eq!(s.drive_losses, 0);
}

#[test]
fn at_pace_0_1_the_heartbeat_times_are_divided_by_the_pace() {
    // A 500 ms gap of wall time is 50 ms of robot time: within the configured 100 ms, so no
    // loss (before the scaling the master reported it lost after 100 ms of wall time).
    let s = heartbeat_gap(0.1, Duration::from_millis(500));
    assert_eq!(s.producer_ms, 300, "0x1017 = 30 ms / 0.1");
    assert_eq!(s.timeout, Duration::from_millis(1000), "100 ms / 0.1");
    assert!(!s.lost, "a gap within the scaled timeout is no loss");
    // The master heartbeat and the drives' consumer time (0x1016), likewise.
    assert_eq!(
        s.consumer_entry,
        (127 << 16) | 2000,
        "0x1016:01 = 200 ms / 0.1"
    );
    assert_eq!(s.master_period, Duration::from_millis(200), "20 ms / 0.1");
    assert_eq!(s.drive_losses, 0, "no drive missed the slowed master");
    // A 2 s gap (200 ms of robot time) exceeds it: a stopped heartbeat is still detected.
    let s = heartbeat_gap(0.1, Duration::from_secs(2));
    assert!(s.lost, "a gap beyond the scaled timeout is reported lost");
}
