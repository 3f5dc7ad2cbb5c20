//! Issue 15 item 5: a drive model other than clampd's own, chosen only by the configuration. The
//! emulator's Elmo-like drive (`DriveVariant::ElmoLike`, described by
//! `config/devices/elmo-like-drive.eds`: vendor 0x9A, 0x60C2:2 fixed at −3, no 0x6062, its own
//! TPDO1 mapping and TPDO2 on out of the box) on left_j5, clampd's drive on left_j6 — a mixed
//! bus, can2 — and the paper's experiments in closed loop. The joint's `device` key is the only
//! change: the simulation builds the drive the description names (its identity), and the
//! daemon's bring-up reads the same file. Asserted: the outcomes of `paper_experiments.rs`, and on
//! the Elmo-like drive after the bring-up its fixed exponent untouched, TPDO2 disabled, TPDO1
//! remapped to clampd's compact mapping.

use std::path::{Path, PathBuf};

use clampd::config::Config;
use vcan_tests::emulator::DriveVariant;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{Report, SimOptions, Simulation, shipped_config};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
/// left_j5 in the model's joint order.
const LEFT_J5: usize = 4;

fn config() -> Config {
    let mut cfg = shipped_config().expect("shipped configuration is valid");
    let elmo = PathBuf::from(REPO).join("config/devices/elmo-like-drive.eds");
    let j5 = cfg
        .joint
        .iter_mut()
        .find(|j| j.name == "left_j5")
        .expect("left_j5");
    j5.device = Some(elmo);
    cfg.validate().expect("valid");
    cfg
}

fn run(name: &str) -> (Report, Simulation) {
    let s = Scenario::from_file(Path::new(REPO).join(format!("config/scenarios/{name}.toml")))
        .expect("shipped scenario");
    let mut sim = Simulation::new(&config(), &s).expect("start-up with the Elmo-like drive");
    let r = sim.run(&SimOptions::default()).expect("simulation runs");
    println!("{name}: {}", r.summary());
    (r, sim)
}

/// What the bring-up left on the Elmo-like drive.
fn assert_elmo_like_brought_up(sim: &Simulation) {
    let emu = sim.emulator();
    assert_eq!(emu.config().variants[LEFT_J5], DriveVariant::ElmoLike);
    assert_eq!(emu.config().variants[LEFT_J5 + 1], DriveVariant::Clampd);
    let dev = emu.drive(LEFT_J5).expect("left_j5").device();
    assert_eq!(dev.config().identity[0], 0x9A, "the Elmo-like identity");
    let od = dev.od();
    assert_eq!(od.get_i8(0x60C2, 2), Some(-3), "the fixed exponent");
    assert!(
        od.get_u32(0x1801, 1).is_some_and(|c| c & 0x8000_0000 != 0),
        "TPDO2 disabled by the bring-up: {:?}",
        od.get_u32(0x1801, 1)
    );
    assert_eq!(od.get_u8(0x1A00, 0), Some(3), "TPDO1 remapped");
    assert_eq!(
        od.get_u32(0x1A00, 3),
        Some(0x6078_0010),
        "current actual in TPDO1"
    );
}

#[test]
fn push_box_holds_the_box_with_an_elmo_like_drive_on_a_mixed_bus() {
    let (r, sim) = run("push_box");
    assert!(r.held, "the box is held");
    assert!(r.max_slip_m < 0.005, "slip {:.2} mm", r.max_slip_m * 1e3);
    assert!(
        r.max_box_displacement_box_push_m > 0.01,
        "the box complies: {:.1} mm",
        r.max_box_displacement_box_push_m * 1e3
    );
    assert_elmo_like_brought_up(&sim);
}

#[test]
fn stacked_loads_optimized_hold_with_an_elmo_like_drive_on_a_mixed_bus() {
    let (r, sim) = run("stacked_loads_optimized");
    assert!(r.held, "the paper's Fig. 5b: the box is held");
    assert!(r.max_slip_m < 0.005, "slip {:.2} mm", r.max_slip_m * 1e3);
    // 1.4 kg on two contacts with the controller's safety μ = 0.15: f_n ≥ m g / (2 μ) = 45.8 N.
    let bound = 1.4 * 9.81 / (2.0 * 0.15);
    assert!(
        r.internal_force_final_n > 0.97 * bound,
        "final squeeze {:.1} N, bound {bound:.1} N",
        r.internal_force_final_n
    );
    assert_elmo_like_brought_up(&sim);
}
