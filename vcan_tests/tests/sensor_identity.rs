//! The start-up identity query of plain-CAN F/T sensors (issue 16): a Robotous-profile sensor is
//! asked its model, serial and firmware (commands 0x01–0x03) before it is started; the answers
//! are compared with `[[sensor]] expected_*`, and a mismatch or no answer within
//! `identity_timeout_ms` refuses the start-up, naming the sensor, its bus, what was expected and
//! what came. The emulated sensor answers (`RobotousDevice`, `ft_sensor::robotous::EMULATED_IDENTITY`).

use std::path::Path;

use clampd::config::{Config, SensorProfile};
use clampd::engine::EngineError;
use ft_sensor::robotous::EMULATED_IDENTITY;
use vcan_tests::scenario::Scenario;
use vcan_tests::sim::{SimError, Simulation, shipped_config};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// Both sensors Robotous; the left one expects `model`/`serial` and waits `timeout_ms`.
fn config(model: Option<&str>, serial: Option<&str>, timeout_ms: Option<u64>) -> Config {
    let mut cfg = shipped_config().expect("shipped configuration is valid");
    for s in cfg.sensor.iter_mut() {
        s.profile = SensorProfile::Robotous;
    }
    let left = cfg
        .sensor
        .iter_mut()
        .find(|s| s.arm == clampd::config::Arm::Left)
        .expect("a left sensor");
    left.expected_model = model.map(str::to_owned);
    left.expected_serial = serial.map(str::to_owned);
    left.identity_timeout_ms = timeout_ms;
    cfg.validate().expect("valid");
    cfg
}

fn scenario() -> Scenario {
    Scenario::from_file(Path::new(REPO).join("config/scenarios/push_box.toml"))
        .expect("shipped scenario")
}

fn identity_error(
    r: Result<Simulation, SimError>,
) -> (String, String, &'static str, String, String) {
    match r {
        Err(SimError::Engine(EngineError::SensorIdentity {
            sensor,
            bus,
            field,
            expected,
            found,
        })) => (sensor, bus, field, expected, found),
        Err(e) => panic!("expected a sensor identity error, got {e}"),
        Ok(_) => panic!("expected a sensor identity error, the start-up succeeded"),
    }
}

#[test]
fn a_robotous_sensor_that_reports_the_configured_identity_starts_and_runs() {
    let cfg = config(Some(EMULATED_IDENTITY[0]), Some(EMULATED_IDENTITY[1]), None);
    let mut sim = Simulation::new(&cfg, &scenario()).expect("start-up with a matching identity");
    sim.run_cycles(200).expect("cycles");
    assert!(
        sim.engine().ft_readings()[0].usable,
        "the sensor streams after the query"
    );
}

#[test]
fn a_different_serial_refuses_the_start_up_naming_sensor_bus_expected_and_found() {
    let cfg = config(Some(EMULATED_IDENTITY[0]), Some("SN-OTHER"), None);
    let r = Simulation::new(&cfg, &scenario());
    let (sensor, bus, field, expected, found) = identity_error(r);
    assert_eq!(
        (sensor.as_str(), bus.as_str(), field),
        ("left_ft", "can3", "serial")
    );
    assert_eq!(expected, "\"SN-OTHER\"");
    assert_eq!(found, format!("{:?}", EMULATED_IDENTITY[1]));
    let msg = EngineError::SensorIdentity {
        sensor,
        bus,
        field,
        expected,
        found,
    }
    .to_string();
    assert!(
        msg.contains("left_ft on can3: serial is \"EMU-000001\", expected \"SN-OTHER\""),
        "{msg}"
    );
}

#[test]
fn a_sensor_that_does_not_answer_refuses_the_start_up_after_its_timeout() {
    let cfg = config(None, None, Some(150));
    let r = Simulation::new_with(&cfg, &scenario(), |emu| {
        assert!(
            emu.set_ft_identity(0, None),
            "the left sensor is a Robotous one"
        );
    });
    let (sensor, bus, field, expected, found) = identity_error(r);
    assert_eq!(
        (sensor.as_str(), bus.as_str(), field),
        ("left_ft", "can3", "model")
    );
    assert_eq!(expected, "an answer");
    assert_eq!(found, "no answer within 150ms");
}
