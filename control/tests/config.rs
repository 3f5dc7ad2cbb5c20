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
