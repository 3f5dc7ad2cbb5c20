//! The paper's experiments and the F/T fault reactions with each sensor profile, chosen only by
//! the configuration (`[[sensor]] profile`): the emulator speaks the configured protocol with the
//! same physics, the engine sees only the profile boundary. Each test asserts the physical outcome
//! or the named fault.

use std::path::Path;

use clampd::config::{Config, SensorProfile};
use clampd::rt::EngineState;
use vcan_tests::emulator::Fault;
use vcan_tests::scenario::{Scenario, clamped_timeline_toml};
use vcan_tests::sim::{Report, SimOptions, Simulation, shipped_config};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The shipped configuration with both sensors of `profile` (ATI base ids 0x020 on can3 and
/// 0x030 on can7, 50 counts/N and 2000 counts/N·m; Robotous at its defaults, 200 Hz).
fn config(profile: SensorProfile) -> Config {
    let mut cfg = shipped_config().expect("shipped configuration is valid");
    for (k, s) in cfg.sensor.iter_mut().enumerate() {
        s.profile = profile;
        if profile == SensorProfile::Ati {
            s.base_id = Some(0x020 + 0x10 * k as u16);
            s.counts_per_force = Some(50.0);
            s.counts_per_torque = Some(2000.0);
        }
    }
    cfg.validate()
        .expect("the profile's configuration is valid");
    cfg
}

fn scenario(name: &str) -> Scenario {
    Scenario::from_file(Path::new(REPO).join(format!("config/scenarios/{name}.toml")))
        .expect("shipped scenario is valid")
}

fn push_box(profile: SensorProfile) -> Report {
    let mut sim = Simulation::new(&config(profile), &scenario("push_box")).expect("start-up");
    let r = sim.run(&SimOptions::default()).expect("simulation runs");
    println!("{profile:?}: {}", r.summary());
    r
}

fn assert_push_box_holds(r: &Report) {
    assert!(r.held, "the box is held");
    assert!(
        r.max_slip_m <= 0.001,
        "slip {:.2} mm (at most 1 mm)",
        r.max_slip_m * 1e3
    );
    // 10 N against the object stiffness (400 N/m): the box complies by centimetres.
    assert!(
        r.max_box_displacement_box_push_m > 0.01 && r.max_box_displacement_box_push_m < 0.06,
        "displacement {:.1} mm",
        r.max_box_displacement_box_push_m * 1e3
    );
}

#[test]
fn push_box_holds_the_box_with_ati_sensors() {
    assert_push_box_holds(&push_box(SensorProfile::Ati));
}

#[test]
fn push_box_holds_the_box_with_robotous_sensors_at_200_hz() {
    assert_push_box_holds(&push_box(SensorProfile::Robotous));
}

#[test]
fn push_box_holds_the_box_with_canopen_sensors() {
    assert_push_box_holds(&push_box(SensorProfile::Canopen));
}

/// Clamp a 400 g box, lift it, then `fault` at 4 s (scenario time); 6.5 s in all.
fn clamped_with(profile: SensorProfile, fault: impl FnOnce(f64) -> Fault) -> Report {
    let s =
        Scenario::from_toml(&clamped_timeline_toml("fault", 6.5, ""), "fault").expect("scenario");
    let mut sim = Simulation::new(&config(profile), &s).expect("start-up");
    let t0 = sim.emulator().world().time();
    sim.engine_mut()
        .pump_mut()
        .emulator_mut()
        .add_fault(fault(t0 + 4.0));
    let r = sim.run(&SimOptions::default()).expect("run");
    println!("{profile:?}: {}", r.summary());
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

fn stall(at: f64) -> Fault {
    Fault::FtStale {
        sensor: 0,
        at,
        until: f64::INFINITY,
    }
}

fn saturate(at: f64) -> Fault {
    Fault::FtSaturate {
        sensor: 1,
        force: 2000.0,
        at,
        until: f64::INFINITY,
    }
}

/// A hung ATI sensor answers every request with the same sample number: stale, a fault.
#[test]
fn a_stalled_ati_sensor_latches_ft_stale_and_the_box_stays_clamped() {
    assert_held_in_fault(&clamped_with(SensorProfile::Ati, stall), "ft_stale");
}

/// A hung Robotous sensor stops streaming: stale once its last sample is older than the limit.
#[test]
fn a_stalled_robotous_sensor_latches_ft_stale_and_the_box_stays_clamped() {
    assert_held_in_fault(&clamped_with(SensorProfile::Robotous, stall), "ft_stale");
}

#[test]
fn a_saturated_ati_sensor_latches_ft_saturated_and_the_box_stays_clamped() {
    assert_held_in_fault(&clamped_with(SensorProfile::Ati, saturate), "ft_saturated");
}

#[test]
fn a_saturated_robotous_sensor_latches_ft_saturated_and_the_box_stays_clamped() {
    assert_held_in_fault(
        &clamped_with(SensorProfile::Robotous, saturate),
        "ft_saturated",
    );
}

/// A Robotous gap of 15 ms (three missed 200 Hz samples) is within the default age limit of
/// 25 ms (`faults.ft_stale_cycles` = 5 sample periods): no fault, the clamp goes on.
#[test]
fn a_robotous_gap_shorter_than_the_age_limit_is_not_a_fault() {
    let r = clamped_with(SensorProfile::Robotous, |at| Fault::FtStale {
        sensor: 0,
        at,
        until: at + 0.015,
    });
    assert!(
        !r.faults.iter().any(|f| f == "ft_stale"),
        "no stale fault: {:?}",
        r.faults
    );
    assert_eq!(r.final_state, "clamped");
    assert!(r.held);
}

/// Between its 200 Hz samples the engine hands the controller the held sample, with its age:
/// 0 in the cycle a sample arrives, 1..4 ms after, never older, and usable throughout.
#[test]
fn robotous_samples_are_held_between_arrivals_with_their_age() {
    let s = scenario("push_box");
    let mut sim = Simulation::new(&config(SensorProfile::Robotous), &s).expect("start-up");
    let mut ages = Vec::new();
    for _ in 0..50 {
        sim.run_cycles(1).expect("cycle");
        let e = sim.engine();
        let r = e.ft_readings()[0];
        assert!(r.usable, "held sample usable at age {} s", r.age);
        assert!(e.measurements().wrench_valid[0]);
        ages.push((r.age * 1e3).round() as u32);
    }
    assert!(ages.contains(&0) && ages.contains(&4), "ages {ages:?}");
    assert!(ages.iter().all(|&a| a <= 4), "ages {ages:?}");
    assert_ne!(sim.engine().state(), EngineState::Fault);
}

/// The ATI sample number jumps by 3 in one sample: the driver reports the 3 missed samples
/// (`SamplesSkipped`), the sample itself is used.
#[test]
fn an_ati_sample_number_jump_reports_the_missed_samples() {
    let s = scenario("push_box");
    let mut sim = Simulation::new(&config(SensorProfile::Ati), &s).expect("start-up");
    let t0 = sim.emulator().world().time();
    sim.engine_mut()
        .pump_mut()
        .emulator_mut()
        .add_fault(Fault::FtCounterJump {
            sensor: 0,
            extra: 3,
            at: t0 + 0.0095,
            until: t0 + 0.0105,
        });
    let mut skipped = Vec::new();
    for _ in 0..40 {
        sim.run_cycles(1).expect("cycle");
        let r = sim.engine().ft_readings()[0];
        for c in r.conditions.iter() {
            if let ft_sensor::Condition::SamplesSkipped { missed, .. } = c {
                skipped.push(*missed);
                assert!(r.usable, "the sample after the jump is used");
            }
        }
    }
    assert_eq!(skipped, vec![3], "one jump of 3 samples");
}

/// `clampd-sim` takes the profile from the configuration file alone: push_box with Robotous
/// sensors (a file that sets nothing else) reports the box held, with a slip under 1 mm.
#[test]
fn clampd_sim_runs_push_box_with_the_sensor_profile_of_its_config_file() {
    let dir = std::env::temp_dir().join(format!("clampd-ftprof-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let config = dir.join("robotous.toml");
    let report = dir.join("report.json");
    std::fs::write(
        &config,
        format!(
            r#"urdf = "{REPO}/config/robot/dual_arm.urdf"

[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "robotous"

[[sensor]]
name = "right_ft"
arm = "right"
bus = "can7"
node = 41
profile = "robotous"
"#
        ),
    )
    .expect("write config");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_clampd-sim"))
        .arg(Path::new(REPO).join("config/scenarios/push_box.toml"))
        .args(["--no-plots", "--config"])
        .arg(&config)
        .arg("--report")
        .arg(&report)
        .output()
        .expect("run clampd-sim");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "clampd-sim failed: {stderr}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).expect("report")).expect("json");
    assert_eq!(r["held"], serde_json::Value::Bool(true), "{r}");
    let slip = r["max_slip_m"].as_f64().expect("max_slip_m");
    assert!(slip <= 0.001, "slip {slip} m");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A plain-CAN sensor is no node of the CANopen master (no NMT, no SDO set-up, no heartbeat
/// supervision), and a polled one is asked once per cycle, just before that cycle's SYNC.
#[test]
fn ati_sensors_are_no_canopen_nodes_and_are_polled_before_each_sync() {
    let s = scenario("push_box");
    let canopen = Simulation::new(&config(SensorProfile::Canopen), &s).expect("start-up");
    let names = |sim: &Simulation, bus: usize| -> Vec<String> {
        sim.engine().master().buses()[bus]
            .node_names()
            .map(|(n, _)| n.to_owned())
            .collect()
    };
    assert!(names(&canopen, 3).contains(&"left_ft".to_owned()));
    let mut sim = Simulation::new(&config(SensorProfile::Ati), &s).expect("start-up");
    assert!(
        !names(&sim, 3).contains(&"left_ft".to_owned()),
        "{:?}",
        names(&sim, 3)
    );
    assert!(!names(&sim, 7).contains(&"right_ft".to_owned()));
    sim.engine_mut()
        .pump_mut()
        .emulator_mut()
        .record_frames(true);
    sim.run_cycles(10).expect("cycles");
    let can3: Vec<(u16, Vec<u8>)> = sim
        .emulator()
        .recorded_frames()
        .iter()
        .filter(|(b, _)| *b == 3)
        .map(|(_, f)| (f.id().raw(), f.data().to_vec()))
        .collect();
    let requests: Vec<usize> = (0..can3.len())
        .filter(|&i| can3[i] == (0x020, vec![0x02]))
        .collect();
    assert_eq!(requests.len(), 10, "{can3:x?}");
    for i in requests {
        assert_eq!(
            can3.get(i + 1).map(|f| f.0),
            Some(0x080),
            "SYNC follows: {can3:x?}"
        );
    }
    // Nothing addressed to the sensor's label node 40 (SDO 0x628, NMT to node 40).
    assert!(
        !can3
            .iter()
            .any(|(id, d)| *id == 0x628 || (*id == 0 && d.get(1) == Some(&40)))
    );
}

/// The paper's Fig. 5b with 200 Hz Robotous sensors: the optimized squeeze holds the stacked
/// loads and rises to the friction bound, with the bounds of `paper_experiments`.
#[test]
fn optimized_squeeze_holds_the_stacked_loads_with_robotous_sensors_at_200_hz() {
    let mut sim = Simulation::new(
        &config(SensorProfile::Robotous),
        &scenario("stacked_loads_optimized"),
    )
    .expect("start-up");
    let r = sim.run(&SimOptions::default()).expect("simulation runs");
    println!("{}", r.summary());
    assert!(r.held, "the box is held");
    assert!(r.max_slip_m < 0.001, "slip {:.2} mm", r.max_slip_m * 1e3);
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

/// A 200 Hz sample held for five 1 kHz cycles is one sample to the controller: the disturbance
/// split of eq. (12) (τ̂_l, the F/T term against the observer's estimate of the sample's time)
/// and the slip guard's filtered load and pad ratios step only in the cycles a new sample
/// arrives (age 0), never while one is held. Fed as fresh every cycle (before the age was
/// used) both changed in every held cycle: the held sample entered their filters five times
/// and τ̂_l compared it with later observer estimates.
#[test]
fn held_robotous_samples_step_the_controllers_f_t_quantities_only_when_a_sample_arrives() {
    let mut sim =
        Simulation::new(&config(SensorProfile::Robotous), &scenario("push_box")).expect("start-up");
    let mut prev: Option<(nalgebra::SVector<f64, 14>, f64, [f64; 2])> = None;
    let (mut held, mut fresh, mut moved_held, mut moved_fresh) = (0, 0, 0, 0);
    sim.run_cycles_with(6000, |sim| {
        let e = sim.engine();
        let o = e.output();
        let t = sim.emulator().truth().time;
        let ages = [e.ft_readings()[0].age, e.ft_readings()[1].age];
        let now = (o.diag.tau_l, o.diag.slip.load, o.diag.slip.ratio);
        if let Some(p) = prev.filter(|_| o.phase == control::Phase::Clamped && t >= 3.0) {
            let moved = p.0 != now.0 || p.1 != now.1 || p.2 != now.2;
            if ages[0] > 0.0 && ages[1] > 0.0 {
                held += 1;
                moved_held += usize::from(moved);
            } else {
                fresh += 1;
                moved_fresh += usize::from(moved);
            }
        }
        prev = Some(now);
    })
    .expect("cycles");
    println!(
        "held cycles {held} (moved {moved_held}), new-sample cycles {fresh} (moved {moved_fresh})"
    );
    assert!(held > 1000 && fresh > 250, "held {held}, fresh {fresh}");
    assert_eq!(moved_held, 0, "F/T quantities moved on a held sample");
    assert!(
        moved_fresh > fresh / 2,
        "and they follow the new samples: {moved_fresh} of {fresh}"
    );
}
