//! The paper's experiments as acceptance tests of the whole system: the daemon's engine and CANopen
//! master against the emulated robot (arm, drive and contact physics) over the in-memory bus, on the
//! shipped scenario files. Each test asserts the physical outcome the paper reports.

use std::path::Path;

use clampd::config::Config;
use vcan_tests::scenario::{Scenario, Strategy};
use vcan_tests::sim::{Report, SimOptions, Simulation};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn config() -> Config {
    let mut cfg = Config::load(&Path::new(REPO).join("config/clampd.toml"))
        .expect("shipped configuration is valid");
    cfg.urdf = Path::new(REPO).join("config/robot/dual_arm.urdf");
    cfg
}

fn scenario(name: &str) -> Scenario {
    Scenario::from_file(Path::new(REPO).join(format!("config/scenarios/{name}.toml")))
        .expect("shipped scenario is valid")
}

fn run(s: &Scenario) -> Report {
    let mut sim = Simulation::new(&config(), s).expect("simulation starts up");
    let r = sim.run(&SimOptions::default()).expect("simulation runs");
    println!("{}", r.summary());
    r
}

#[test]
fn constant_12n_squeeze_lets_the_box_slip_when_the_800g_load_is_stacked() {
    let r = run(&scenario("stacked_loads_constant"));
    assert!(
        !r.held,
        "the paper's Fig. 5a: 12 N cannot hold 1.2 kg with μ = 0.2"
    );
    assert!(
        r.max_slip_m > 0.005,
        "the box slipped {:.1} mm",
        r.max_slip_m * 1e3
    );
}

#[test]
fn optimized_squeeze_holds_the_stacked_loads_and_rises_to_the_friction_bound() {
    let r = run(&scenario("stacked_loads_optimized"));
    assert!(r.held, "the paper's Fig. 5b: the box is held");
    assert!(r.max_slip_m < 0.005, "slip {:.2} mm", r.max_slip_m * 1e3);
    // 1.4 kg on two contacts with the controller's safety μ = 0.15: f_n ≥ m g / (2 μ) = 45.8 N.
    let bound = 1.4 * 9.81 / (2.0 * 0.15);
    assert!(
        r.internal_force_final_n > 0.97 * bound,
        "final squeeze {:.1} N, bound {bound:.1} N",
        r.internal_force_final_n
    );
    assert!(
        r.internal_force_min_n < 0.5 * bound,
        "the squeeze started low ({:.1} N) and adapted",
        r.internal_force_min_n
    );
    assert_eq!(r.max_joint_limit_violation_rad, 0.0);
}

#[test]
fn pushes_on_the_box_make_it_comply_without_slipping() {
    let r = run(&scenario("push_box"));
    assert!(r.held);
    assert!(r.max_slip_m < 0.005, "slip {:.2} mm", r.max_slip_m * 1e3);
    // 10 N against the object stiffness (400 N/m): the box moves by centimetres, not millimetres.
    assert!(
        r.max_box_displacement_box_push_m > 0.01,
        "displacement {:.1} mm",
        r.max_box_displacement_box_push_m * 1e3
    );
    assert!(r.max_box_displacement_box_push_m < 0.06);
}

#[test]
fn pulls_on_the_arms_leave_the_box_within_5_mm() {
    let r = run(&scenario("pull_arms"));
    assert!(r.held);
    assert!(
        r.max_box_displacement_arm_only_m < 0.005,
        "box moved {:.2} mm",
        r.max_box_displacement_arm_only_m * 1e3
    );
    assert!(
        r.tau_ext_rmse_nm.iter().all(|e| *e < 2.0),
        "τ̂_ext RMSE {:?} N·m",
        r.tau_ext_rmse_nm
    );
}

#[test]
fn a_push_on_the_box_and_pulls_on_the_arms_at_once_are_both_absorbed() {
    let r = run(&scenario("push_and_pull"));
    assert!(r.held);
    assert!(r.max_slip_m < 0.005);
    assert!(
        r.max_box_displacement_box_push_m > 0.01,
        "the box still complies to the push"
    );
}

#[test]
fn a_large_push_on_the_left_arm_keeps_the_clamp_and_every_joint_within_its_limits() {
    let r = run(&scenario("left_arm_push"));
    assert!(r.held);
    assert!(
        r.max_box_displacement_arm_only_m < 0.005,
        "box moved {:.2} mm",
        r.max_box_displacement_arm_only_m * 1e3
    );
    assert_eq!(r.max_joint_limit_violation_rad, 0.0);
}

#[test]
fn the_weighted_qp_baseline_lets_arm_pulls_move_the_box_more_than_the_hqp() {
    let base = scenario("pull_arms");
    let hqp = run(&base);
    let mut w = base.clone();
    w.controller.strategy = Strategy::WeightedQp;
    let weighted = run(&w);
    assert!(
        weighted.max_box_displacement_arm_only_m > 2.0 * hqp.max_box_displacement_arm_only_m,
        "weighted QP {:.2} mm vs HQP {:.2} mm",
        weighted.max_box_displacement_arm_only_m * 1e3,
        hqp.max_box_displacement_arm_only_m * 1e3
    );
}
