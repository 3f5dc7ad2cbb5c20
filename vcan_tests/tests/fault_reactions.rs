//! The daemon's fault reactions, on the in-memory bus with the emulator's fault injection: each
//! fault is detected and named, the engine latches Fault and holds the last targets, and the clamped
//! box stays clamped (the grip is never opened on the daemon's own initiative).

use std::path::Path;

use clampd::config::Config;
use vcan_tests::emulator::Fault;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{Report, SimOptions, Simulation};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// Clamp a 400 g box, lift it off its support, then the fault at 4 s (scenario time); 6.5 s in all.
const CLAMPED: &str = r#"
name = "fault"
duration = 6.5
[[event]]
at = 0.0
kind = "clamp"
[[event]]
at = 1.5
kind = "remove_support"
[[event]]
at = 2.5
kind = "tare_object"
"#;

const FAULT_AT: f64 = 4.0;

fn run_with(fault: impl FnOnce(f64) -> Fault) -> Report {
    let mut cfg = Config::load(&Path::new(REPO).join("config/clampd.toml")).expect("config");
    cfg.urdf = Path::new(REPO).join("config/robot/dual_arm.urdf");
    let s = Scenario::from_toml(CLAMPED, "fault").expect("scenario");
    let mut sim = Simulation::new(&cfg, &s).expect("start-up");
    // Fault times are the emulator's simulated time; the scenario starts now.
    let t0 = sim.emulator().world().time();
    sim.engine_mut()
        .pump_mut()
        .emulator_mut()
        .add_fault(fault(t0 + FAULT_AT));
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
