//! Configuration: documented defaults validate, bad values are named by key and value, serde works.

mod common;

use control::config::{ConeModel, ControllerConfig};
use control::{ConfigError, ControlError, Controller};

fn key_of(e: ConfigError) -> (String, String) {
    match e {
        ConfigError::Invalid { key, value, .. } => (key, value),
    }
}

#[test]
fn defaults_validate_and_carry_the_papers_numbers() {
    let c = ControllerConfig::default();
    c.validate().unwrap();
    assert_eq!(c.contact.mu, [0.15; 2]);
    assert_eq!(c.contact.lambda, [0.01; 2]);
    assert_eq!(c.internal_force.constant_force, 12.0);
    assert_eq!(c.rate_hz, 1000.0);
    // A 10 N push moves the object 2–3 cm.
    let d = 10.0 / c.object_admittance.stiffness[3];
    assert!((0.02..=0.03).contains(&d));
}

/// An edit of the defaults, the key it breaks and the value the error must quote.
type Case = (
    Box<dyn Fn(&mut ControllerConfig)>,
    &'static str,
    &'static str,
);

#[test]
fn invalid_values_are_reported_with_their_key_and_value() {
    let cases: Vec<Case> = vec![
        (
            Box::new(|c| c.contact.mu[1] = -0.1),
            "contact.mu[1]",
            "-0.1",
        ),
        (Box::new(|c| c.contact.f_max = 1.0), "contact.f_max", "1"),
        (
            Box::new(|c| c.joint_admittance.inertia[13] = 0.0),
            "joint_admittance.inertia[13]",
            "0",
        ),
        (
            Box::new(|c| c.observer.gain[3] = f64::NAN),
            "observer.gain[3]",
            "NaN",
        ),
        (
            Box::new(|c| c.hqp.velocity_scale = 1.5),
            "hqp.velocity_scale",
            "1.5",
        ),
        (Box::new(|c| c.hqp.max_iter = 0), "hqp.max_iter", "0"),
        (
            Box::new(|c| c.internal_force.constant_force = 500.0),
            "internal_force.constant_force",
            "500",
        ),
        (
            Box::new(|c| c.object_admittance.damping[4] = 0.0),
            "object_admittance.damping[4]",
            "0",
        ),
        (Box::new(|c| c.max_dt = 1e-4), "max_dt", "0.0001"),
        (
            Box::new(|c| c.frames.right_pad = "left_pad".into()),
            "frames.right_pad",
            "left_pad",
        ),
        (
            Box::new(|c| c.safety.contact_lost_force = 5.0),
            "safety.contact_lost_force",
            "5",
        ),
    ];
    for (edit, key, value) in cases {
        let mut c = ControllerConfig::default();
        edit(&mut c);
        let err = c.validate().expect_err(key);
        let msg = err.to_string();
        assert_eq!(key_of(err), (key.to_string(), value.to_string()), "{msg}");
        assert!(msg.contains(key) && msg.contains(value), "{msg}");
    }
}

#[test]
fn json_round_trips_partial_files_take_defaults_and_unknown_keys_are_rejected() {
    let c = ControllerConfig::default();
    let text = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<ControllerConfig>(&text).unwrap(), c);
    let partial: ControllerConfig =
        serde_json::from_str(r#"{"contact": {"cone": "octagon", "mu": [0.2, 0.2]}}"#).unwrap();
    assert_eq!(partial.contact.cone, ConeModel::Octagon);
    assert_eq!(partial.contact.mu, [0.2, 0.2]);
    assert_eq!(partial.contact.lambda, [0.01; 2]);
    assert_eq!(partial.hqp, c.hqp);
    let err = serde_json::from_str::<ControllerConfig>(r#"{"contact": {"muu": 0.2}}"#).unwrap_err();
    assert!(err.to_string().contains("muu"), "{err}");
}

#[test]
fn controller_refuses_bad_config_and_unknown_frames_by_name() {
    let mut c = ControllerConfig::default();
    c.contact.lambda[0] = 0.0;
    match Controller::new(common::model(), c) {
        Err(ControlError::Config(ConfigError::Invalid { key, .. })) => {
            assert_eq!(key, "contact.lambda[0]")
        }
        other => panic!("expected a config error, got {other:?}"),
    }
    let mut c = ControllerConfig::default();
    c.frames.left_pad = "left_hand".into();
    match Controller::new(common::model(), c) {
        Err(ControlError::Frame { key, frame, .. }) => {
            assert_eq!((key, frame.as_str()), ("frames.left_pad", "left_hand"))
        }
        other => panic!("expected a frame error, got {other:?}"),
    }
}

/// Issue 21 item 11: `kp = -1` and `ki = -10` were reported as `kp` only.
#[test]
fn every_invalid_key_is_reported_not_only_the_first() {
    let mut c = ControllerConfig::default();
    c.internal_force.kp = -1.0;
    c.internal_force.ki = -10.0;
    let keys: Vec<(String, String)> = c.validate_all().into_iter().map(key_of).collect();
    assert_eq!(
        keys,
        vec![
            ("internal_force.kp".to_string(), "-1".to_string()),
            ("internal_force.ki".to_string(), "-10".to_string())
        ]
    );
}

/// Issue 21 item 6 and issue 14 item 4: finite nonsense and forces the contact may not carry.
#[test]
fn non_physical_values_and_forces_beyond_f_max_are_refused_by_key() {
    let cases: Vec<Case> = vec![
        (
            Box::new(|c| c.approach.contact_force = 500.0),
            "approach.contact_force",
            "500",
        ),
        (
            Box::new(|c| c.squeeze.preload = 90.0),
            "squeeze.preload",
            "90",
        ),
        (
            Box::new(|c| c.internal_force.optimal_margin = 79.0),
            "internal_force.optimal_margin",
            "79",
        ),
        (
            Box::new(|c| c.internal_force.constant_force = 81.0),
            "internal_force.constant_force",
            "81",
        ),
        (
            Box::new(|c| c.internal_force.integral_limit = 100.0),
            "internal_force.integral_limit",
            "100",
        ),
        (
            Box::new(|c| c.release.open_force = 80.5),
            "release.open_force",
            "80.5",
        ),
        (Box::new(|c| c.max_dt = 1e9), "max_dt", "1000000000"),
        (
            Box::new(|c| c.safety.fault_cycles = 0),
            "safety.fault_cycles",
            "0",
        ),
        (
            Box::new(|c| {
                let mut k = [800.0; 14];
                k[5] = 0.0;
                c.servo.stiffness = Some(k);
            }),
            "servo.stiffness[5]",
            "0",
        ),
        (
            Box::new(|c| c.hqp.limit_approach_time = -0.01),
            "hqp.limit_approach_time",
            "-0.01",
        ),
        (
            Box::new(|c| c.safety.fault_cycles = 500),
            "safety.fault_cycles",
            "500",
        ),
        (
            Box::new(|c| c.contact.mu[0] = 1e9),
            "contact.mu[0]",
            "1000000000",
        ),
        (
            Box::new(|c| c.internal_force.kp = 1e300),
            "internal_force.kp",
            "1e300",
        ),
        (
            Box::new(|c| c.contact.f_max = 1e12),
            "contact.f_max",
            "1000000000000",
        ),
        (
            Box::new(|c| c.joint_admittance.max_velocity = 1e9),
            "joint_admittance.max_velocity",
            "1000000000",
        ),
        (
            Box::new(|c| c.observer.gain[2] = 5000.0),
            "observer.gain[2]",
            "5000",
        ),
        (
            Box::new(|c| c.observer.velocity_cutoff_hz = 600.0),
            "observer.velocity_cutoff_hz",
            "600",
        ),
    ];
    for (edit, key, value) in cases {
        let mut c = ControllerConfig::default();
        edit(&mut c);
        let all = c.validate_all();
        let found: Vec<(String, String)> = all.into_iter().map(key_of).collect();
        assert!(
            found.iter().any(|(k, v)| k == key
                && (v == value || v.parse::<f64>().ok() == value.parse::<f64>().ok())),
            "{key} = {value}: got {found:?}"
        );
    }
    // Within the limits: the defaults with every force at f_max are accepted.
    let mut c = ControllerConfig::default();
    c.approach.contact_force = 80.0;
    c.squeeze.preload = 80.0;
    c.internal_force.constant_force = 80.0;
    c.internal_force.min_target = 80.0;
    assert!(c.validate_all().is_empty(), "{:?}", c.validate_all());
}

/// Every numeric key of the reference table is documented in docs/configuration.md with its
/// unit and range, so the table and the docs cannot drift apart.
#[test]
fn every_ranged_key_is_in_the_configuration_reference() {
    let doc = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/configuration.md"
    ))
    .expect("docs/configuration.md");
    for r in control::config::RANGES {
        let row = format!("| `controller.{}` | {} | {} |", r.key, r.unit, r.interval());
        assert!(doc.contains(&row), "missing row {row}");
    }
}
