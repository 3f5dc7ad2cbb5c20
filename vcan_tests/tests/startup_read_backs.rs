//! Issue 15 item 3 in the daemon's start-up: a drive whose read-back differs from the
//! configuration (here right_j3's rated current 0x6075: 2500 mA on the drive, `rated_current_ma =
//! 3000` configured, which would scale every current feedback 0x6078 of that joint by 5/6) fails
//! the start-up with an error naming the joint as "name (node N on bus)", the object and both
//! values, before any drive is enabled. In lockstep time on the in-memory bus.

use can_protocol::Instant;
use can_protocol::cia402::DriveState;
use can_protocol::od::Value;
use clampd::engine::Engine;
use control::model::DualArmModel;
use vcan_tests::physics::NJ;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{Lockstep, build_emulator, controller_config, memory_buses, shipped_config};

#[test]
fn a_drive_whose_rated_current_differs_from_the_configuration_fails_start_up_by_name() {
    let cfg = shipped_config().expect("config");
    let jc = cfg
        .joint
        .iter()
        .find(|j| j.name == "right_j3")
        .expect("right_j3");
    assert_eq!(
        (jc.bus.as_str(), jc.node, jc.rated_current_ma),
        ("can5", 13, 3000),
        "the shipped right_j3"
    );
    let scenario =
        Scenario::from_toml("name = \"readback\"\nduration = 1.0\n", "readback").expect("scenario");
    let model = DualArmModel::dual_arm_from_urdf_file(&cfg.urdf).expect("model");
    let j = model
        .joint_names()
        .iter()
        .position(|n| n == "right_j3")
        .expect("joint");
    let (master_ports, robot_ports) = memory_buses(&cfg);
    let mut emulator = build_emulator(&cfg, &scenario, robot_ports).expect("emulator");
    let d = emulator.drive_mut(j).expect("drive");
    assert_eq!(d.device().node().raw(), 13);
    d.device_mut()
        .od_mut()
        .set(0x6075, 0, Value::U32(2500))
        .expect("0x6075");
    let pump = Lockstep {
        emulator,
        now: Instant::from_millis(1),
    };
    let ctl = controller_config(&cfg.controller, &scenario);
    let mut engine = Engine::new(&cfg, ctl, model, master_ports, pump).expect("engine");
    let err = engine
        .start_up()
        .expect_err("a rated current that differs fails the start-up")
        .to_string();
    println!("{err}");
    for needle in [
        "right_j3 (node 13 on can5)",
        "6075:00",
        "rated current",
        "reads 2500, expected 3000",
    ] {
        assert!(err.contains(needle), "{needle:?} missing from: {err}");
    }
    // The failed node is right_j3 alone (its bus neighbour is named as waiting for it).
    assert!(
        err.contains("bring-up failed on 1 node(s): right_j3 (node 13 on can5): "),
        "{err}"
    );
    // Before any drive moves: none was enabled.
    for k in 0..NJ {
        let s = engine.pump().emulator.drive(k).expect("drive").state();
        assert_ne!(s, DriveState::OperationEnabled, "drive {k} was enabled");
    }
}

/// Issue 15 item 1: the shipped configuration names `config/devices/clampd-emu-drive.eds` for
/// every joint; a drive whose product code 0x1018:2 is not the described one fails the start-up
/// with an error naming the joint, the object, both values and the file, before any drive is
/// enabled and before anything is written to it.
#[test]
fn a_drive_that_is_not_the_described_product_fails_start_up_by_name() {
    let cfg = shipped_config().expect("config");
    let jc = cfg
        .joint
        .iter()
        .find(|j| j.name == "left_j5")
        .expect("left_j5");
    let eds = jc.device.clone().expect("the shipped joint names its EDS");
    assert!(
        eds.ends_with("config/devices/clampd-emu-drive.eds"),
        "{eds:?}"
    );
    let scenario =
        Scenario::from_toml("name = \"identity\"\nduration = 1.0\n", "identity").expect("scenario");
    let model = DualArmModel::dual_arm_from_urdf_file(&cfg.urdf).expect("model");
    let j = model
        .joint_names()
        .iter()
        .position(|n| n == "left_j5")
        .expect("joint");
    let (master_ports, robot_ports) = memory_buses(&cfg);
    let mut emulator = build_emulator(&cfg, &scenario, robot_ports).expect("emulator");
    let d = emulator.drive_mut(j).expect("drive");
    d.device_mut()
        .od_mut()
        .set(0x1018, 2, Value::U32(0x0000_0403))
        .expect("0x1018:2");
    // The drive's mode of operation stays what it was if nothing is written: no 0x6060 = 8.
    let pump = Lockstep {
        emulator,
        now: Instant::from_millis(1),
    };
    let ctl = controller_config(&cfg.controller, &scenario);
    let mut engine = Engine::new(&cfg, ctl, model, master_ports, pump).expect("engine");
    let err = engine
        .start_up()
        .expect_err("another product fails the start-up")
        .to_string();
    println!("{err}");
    for needle in [
        "left_j5 (node 5 on can2)",
        "joint left_j5",
        "1018:02 (product code) reads 0x00000403, expected 0x00000402",
        "clampd-emu-drive.eds",
    ] {
        assert!(err.contains(needle), "{needle:?} missing from: {err}");
    }
    for k in 0..NJ {
        let s = engine.pump().emulator.drive(k).expect("drive").state();
        assert_ne!(s, DriveState::OperationEnabled, "drive {k} was enabled");
    }
    let d = engine.pump().emulator.drive(j).expect("drive");
    assert_eq!(d.mode_of_operation(), 0, "nothing was written to it");
}
