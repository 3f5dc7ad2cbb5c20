//! Bad parameters give typed errors that name the parameter, joint, link, node or bus.

use can_protocol::MemoryBus;
use vcan_tests::EmulatorError;
use vcan_tests::emulator::{DeviceKind, Emulator, EmulatorConfig, Placement, Topology};
use vcan_tests::physics::setup::{DEFAULT_URDF, default_box_pose, load_robot, world_at_box};
use vcan_tests::physics::{BoxParams, ContactParams, DriveParams, Load, World, WorldParams};

fn message(e: EmulatorError) -> String {
    e.to_string()
}

#[test]
fn non_physical_box_and_contact_parameters_are_named() {
    let robot = load_robot(DEFAULT_URDF).expect("robot");
    let bad_box = WorldParams {
        object: BoxParams {
            mass: -0.4,
            ..BoxParams::default()
        },
        ..WorldParams::default()
    };
    let e = world_at_box(&robot, bad_box, &default_box_pose(), 0.01).expect_err("negative mass");
    assert!(message(e).contains("box.mass"));
    let bad_grid = WorldParams {
        contact: ContactParams {
            grid: 7,
            ..ContactParams::default()
        },
        ..WorldParams::default()
    };
    let e = world_at_box(&robot, bad_grid, &default_box_pose(), 0.01).expect_err("grid");
    assert!(message(e).contains("contact.grid"));
    let no_substeps = WorldParams {
        substeps: 0,
        ..WorldParams::default()
    };
    let e = World::new(
        &robot,
        no_substeps,
        &Default::default(),
        &default_box_pose(),
    )
    .expect_err("substeps");
    assert!(message(e).contains("world.substeps"));
}

#[test]
fn bad_drive_parameters_name_the_joint_and_bad_loads_are_rejected() {
    let robot = load_robot(DEFAULT_URDF).expect("robot");
    let mut w =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    let d = DriveParams {
        efficiency: 1.5,
        ..*w.drive(4).expect("drive")
    };
    let e = w.set_drive(4, d).expect_err("efficiency");
    assert!(message(e).contains("drive[left_j5].efficiency"));
    assert!(matches!(
        w.drive(14),
        Err(EmulatorError::JointIndex {
            index: 14,
            count: 14
        })
    ));
    let e = w
        .add_load(&Load {
            mass: 0.0,
            offset: [0.0; 3],
            inertia: [0.0; 3],
        })
        .expect_err("mass");
    assert!(message(e).contains("load.mass"));
    let e = w
        .add_load(&Load {
            mass: 0.1,
            offset: [f64::NAN, 0.0, 0.0],
            inertia: [0.0; 3],
        })
        .expect_err("offset");
    assert!(message(e).contains("load.offset"));
}

#[test]
fn topology_errors_name_the_bus_and_node() {
    let mut t = Topology::default();
    t.devices[1] = Placement {
        kind: DeviceKind::Joint(1),
        bus: 0,
        node: 1,
    };
    let e = t.validate().expect_err("duplicate node");
    assert!(message(e).contains("bus 0 node 1"));
    let mut t = Topology::default();
    t.devices[0].bus = 9;
    assert!(matches!(
        t.validate(),
        Err(EmulatorError::UnknownBus { bus: 9, count: 8 })
    ));
    let mut t = Topology::default();
    t.devices.pop();
    let e = t.validate().expect_err("missing sensor");
    assert!(message(e).contains("F/T sensor 1"));
    // a wrong number of bus endpoints
    let robot = load_robot(DEFAULT_URDF).expect("robot");
    let world =
        world_at_box(&robot, WorldParams::default(), &default_box_pose(), 0.05).expect("world");
    let bus = MemoryBus::new("can0");
    let e =
        Emulator::new(vec![bus.attach()], world, EmulatorConfig::default()).expect_err("one bus");
    assert!(matches!(
        e,
        EmulatorError::BusCount {
            given: 1,
            expected: 8
        }
    ));
}
