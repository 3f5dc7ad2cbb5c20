//! `[[sensor]] profile` and its keys through `Config::parse_and_validate` (what `clampd
//! check-config` runs): valid profiles load, every bad key or value is refused by name.

use std::path::Path;

use clampd::config::{Config, ConfigError, SensorProfile};

fn parse(sensors: &str) -> Result<Config, ConfigError> {
    Config::parse_and_validate(sensors, Path::new("<test>"))
}

/// The issues (key, reason) of an invalid configuration.
fn issues(sensors: &str) -> Vec<(String, String)> {
    match parse(sensors) {
        Err(ConfigError::Invalid { issues, .. }) => {
            issues.into_iter().map(|i| (i.key, i.reason)).collect()
        }
        other => panic!("expected invalid, got {other:?}"),
    }
}

fn has(issues: &[(String, String)], key: &str, reason_part: &str) -> bool {
    issues
        .iter()
        .any(|(k, r)| k == key && r.contains(reason_part))
}

const RIGHT_CANOPEN: &str = r#"
[[sensor]]
name = "right_ft"
arm = "right"
bus = "can7"
node = 41
"#;

#[test]
fn ati_and_robotous_sensors_load_with_their_keys() {
    let text = r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "ati"
base_id = 0x20
counts_per_force = 1000000.0
counts_per_torque = 1000000.0
max_sample_age_ms = 4.0

[[sensor]]
name = "right_ft"
arm = "right"
bus = "can7"
node = 41
profile = "robotous"
sample_rate_hz = 500
"#;
    // 10^6 counts/N would not fit INT16 at any load; it is only a scale, valid here.
    let c = parse(text).expect("valid");
    assert_eq!(c.sensor[0].profile, SensorProfile::Ati);
    assert_eq!(c.sensor[0].base_id, Some(0x20));
    assert_eq!(c.sensor[1].profile, SensorProfile::Robotous);
    assert_eq!(c.sensor[1].sample_rate_hz, Some(500));
    // The resolved configuration round-trips with the profile keys.
    let again =
        Config::parse_and_validate(&c.to_toml_string(), Path::new("<again>")).expect("round trip");
    assert_eq!(again.sensor, c.sensor);
    // Bus load: ATI adds its request (1 byte) to the two 8-byte replies.
    let table = c.bus_load_table().expect("loads");
    assert!(table.contains("can3"), "{table}");
}

#[test]
fn an_ati_sensor_without_its_base_id_or_scales_is_refused_by_key() {
    let text = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "ati"
{RIGHT_CANOPEN}"#
    );
    let is = issues(&text);
    assert!(has(&is, "sensor[0].base_id", "is required"), "{is:?}");
}

#[test]
fn keys_of_another_profile_are_refused_by_name() {
    let text = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
base_id = 0x20
{RIGHT_CANOPEN}"#
    );
    let is = issues(&text);
    assert!(
        has(
            &is,
            "sensor[0].base_id",
            "is not a key of profile = \"canopen\""
        ),
        "{is:?}"
    );
    let robotous_with_ati_key = r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "robotous"
big_endian = true
"#;
    let is = issues(&format!("{robotous_with_ati_key}{RIGHT_CANOPEN}"));
    assert!(has(&is, "sensor[0].big_endian", "robotous"), "{is:?}");
}

#[test]
fn bad_values_are_refused_naming_key_and_range() {
    let text = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "robotous"
sample_rate_hz = 250
{RIGHT_CANOPEN}"#
    );
    let is = issues(&text);
    assert!(has(&is, "sensor[0].sample_rate_hz", "10, 20, 50"), "{is:?}");

    let text = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "ati"
base_id = 0x7FA
counts_per_force = 50.0
counts_per_torque = 2000.0
{RIGHT_CANOPEN}"#
    );
    let is = issues(&text);
    assert!(has(&is, "sensor[0].base_id", "0x7F9"), "{is:?}");

    let text = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "ati"
base_id = 0x20
counts_per_force = -1.0
counts_per_torque = 2000.0
{RIGHT_CANOPEN}"#
    );
    let is = issues(&text);
    assert!(has(&is, "sensor[0].counts_per_force", "positive"), "{is:?}");

    let text = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "robotous"
max_sample_age_ms = 0.0
{RIGHT_CANOPEN}"#
    );
    let is = issues(&text);
    assert!(has(&is, "sensor[0].max_sample_age_ms", "> 0"), "{is:?}");

    let unknown = r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "kistler"
"#;
    match parse(&format!("{unknown}{RIGHT_CANOPEN}")) {
        Err(ConfigError::Parse { message, .. }) => {
            assert!(message.contains("kistler"), "{message}")
        }
        other => panic!("unknown profile must not parse: {other:?}"),
    }
}

/// ATI base 0x181: its reply base + 6 = 0x187 is TPDO1 of left_j7 (node 7) on can3.
#[test]
fn a_plain_sensor_id_colliding_with_a_canopen_id_names_both() {
    let text = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "ati"
base_id = 0x181
counts_per_force = 50.0
counts_per_torque = 2000.0
{RIGHT_CANOPEN}"#
    );
    let is = issues(&text);
    assert!(
        has(
            &is,
            "sensor[0].profile",
            "0x187 on bus \"can3\" is already used by left_j7"
        ),
        "{is:?}"
    );
}

#[test]
fn a_plain_sensor_on_the_master_heartbeat_id_is_refused_naming_it() {
    // Robotous replies on 0x77F (0x700 + the default master node id 127) and 0x7F0 on can3.
    let text = r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "robotous"
reply_ids = [0x77F, 0x7F0]
"#
    .to_owned()
        + RIGHT_CANOPEN;
    let is = issues(&text);
    assert!(
        has(
            &is,
            "faults.master_node_id",
            "the master's heartbeat id 0x77F on bus \"can3\" is a CAN id of left_ft (robotous)"
        ),
        "{is:?}"
    );
    // Another master node id clears it.
    let ok = text + "\n[faults]\nmaster_node_id = 126\n";
    parse(&ok).expect("master 126: heartbeat 0x77E is free");
}

/// The identity keys: accepted on Robotous (checked at start-up) and ATI (a statement), refused
/// on CANopen (its product code is checked over SDO) and when the value cannot be what a sensor
/// reports (empty, longer than 15 bytes, not printable ASCII) or the timeout is out of range.
#[test]
fn identity_keys_are_validated_by_profile_and_value() {
    let robotous = |extra: &str| {
        format!(
            r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "robotous"
{extra}
{RIGHT_CANOPEN}"#
        )
    };
    let cfg = parse(&robotous(
        "expected_model = \"RFT64-SB01\"\nexpected_serial = \"SN1\"\nidentity_timeout_ms = 200",
    ))
    .expect("valid identity keys");
    let check = cfg.sensor[0].identity_check(0).expect("valid");
    assert_eq!(check.expected[0].as_deref(), Some("RFT64-SB01"));
    assert_eq!(check.expected[1].as_deref(), Some("SN1"));
    assert_eq!(check.expected[2], None);
    assert_eq!(check.timeout, std::time::Duration::from_millis(200));
    let is = issues(&robotous("expected_serial = \"0123456789ABCDEF\""));
    assert!(
        has(&is, "sensor[0].expected_serial", "1..=15 printable ASCII"),
        "{is:?}"
    );
    let is = issues(&robotous("expected_model = \"\""));
    assert!(
        has(&is, "sensor[0].expected_model", "printable ASCII"),
        "{is:?}"
    );
    let is = issues(&robotous("expected_firmware = \"v1\\u0007\""));
    assert!(
        has(&is, "sensor[0].expected_firmware", "printable ASCII"),
        "{is:?}"
    );
    let is = issues(&robotous("identity_timeout_ms = 0"));
    assert!(
        has(&is, "sensor[0].identity_timeout_ms", "1..=10000"),
        "{is:?}"
    );
    let canopen = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
expected_serial = "SN1"
{RIGHT_CANOPEN}"#
    );
    let is = issues(&canopen);
    assert!(has(&is, "sensor[0].expected_serial", "canopen"), "{is:?}");
    let ati = format!(
        r#"
[[sensor]]
name = "left_ft"
arm = "left"
bus = "can3"
node = 40
profile = "ati"
base_id = 0x20
counts_per_force = 50.0
counts_per_torque = 2000.0
expected_serial = "FT12345"
{RIGHT_CANOPEN}"#
    );
    parse(&ati).expect("an ATI identity is a statement");
    let is = issues(&ati.replace("expected_serial = \"FT12345\"", "identity_timeout_ms = 100"));
    assert!(has(&is, "sensor[0].identity_timeout_ms", "ati"), "{is:?}");
}
