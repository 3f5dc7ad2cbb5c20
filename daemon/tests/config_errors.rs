//! Configuration: the commented example is the default topology, and a table of bad files with
//! the message each one gets — every message names the key and the bad value.

mod common;

use std::path::{Path, PathBuf};

use clampd::config::{Config, ConfigError, JOINT_NAMES};
use clampd::preflight;

fn example_text() -> String {
    std::fs::read_to_string(common::repo_root().join("config/clampd.toml"))
        .expect("config/clampd.toml")
}

/// Replaces the `n`-th (0-based) occurrence of `from` in `text`.
fn replace_nth(text: &str, from: &str, to: &str, n: usize) -> String {
    let (i, _) = text
        .match_indices(from)
        .nth(n)
        .unwrap_or_else(|| panic!("no occurrence {n} of {from:?}"));
    format!("{}{}{}", &text[..i], to, &text[i + from.len()..])
}

/// Replaces `key = <anything>` on the line inside the `n`-th `[[table]]` block.
fn set_in_block(text: &str, table: &str, n: usize, key: &str, value: &str) -> String {
    let header = format!("\n[[{table}]]\n");
    let (start, _) = text
        .match_indices(&header)
        .nth(n)
        .unwrap_or_else(|| panic!("no [[{table}]] #{n}"));
    let rest = &text[start..];
    let line_start = rest
        .find(&format!("\n{key} = "))
        .unwrap_or_else(|| panic!("no {key} in [[{table}]] #{n}"))
        + 1;
    let line_end = rest[line_start..]
        .find('\n')
        .map_or(rest.len(), |e| line_start + e);
    format!(
        "{}{}{key} = {value}{}",
        &text[..start],
        &rest[..line_start],
        &rest[line_end..]
    )
}

fn set_key(text: &str, key: &str, value: &str) -> String {
    let needle = format!("\n{key} = ");
    let i = text.find(&needle).unwrap_or_else(|| panic!("no {key}")) + 1;
    let end = text[i..].find('\n').map_or(text.len(), |e| i + e);
    format!("{}{key} = {value}{}", &text[..i], &text[end..])
}

#[test]
fn the_commented_example_is_valid_and_has_the_default_topology_and_service_settings() {
    let c = Config::parse_and_validate(&example_text(), Path::new("config/clampd.toml"))
        .expect("the example is valid");
    // Everything but the controller's tuning is the built-in default (the `[controller]` section
    // may carry tuned gains; it is validated above).
    // The one other difference: the example names a device description for every joint (the
    // emulated drive's), the default none (the built-in profile).
    let d = Config::default();
    let mut without_devices = c.clone();
    for j in &mut without_devices.joint {
        assert_eq!(
            j.device.as_deref(),
            Some(Path::new("devices/clampd-emu-drive.eds")),
            "{}",
            j.name
        );
        j.device = None;
    }
    assert_eq!(
        Config {
            controller: d.controller.clone(),
            ..without_devices
        },
        d
    );
    // And it is the topology of CONVENTIONS.md: every joint once, two per bus, left on can0..3.
    let names: Vec<&str> = c.joint.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, JOINT_NAMES);
    assert_eq!(c.joint[6].bus, "can3");
    assert_eq!(c.joint[6].node, 7);
    assert_eq!(c.joint[13].bus, "can7");
    assert_eq!(c.joint[13].node, 17);
    assert_eq!((c.sensor[0].bus.as_str(), c.sensor[0].node), ("can3", 40));
    assert_eq!((c.sensor[1].bus.as_str(), c.sensor[1].node), ("can7", 41));
}

/// A configuration that passes the machine checks here: the repository's URDF, the group
/// `root`, the socket and telemetry in a temporary directory.
fn machine_config(tag: &str) -> (Config, PathBuf) {
    let dir = std::env::temp_dir().join(format!("clampd-cfgerr-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut c = Config {
        urdf: common::repo_root().join("config/robot/dual_arm.urdf"),
        ..Config::default()
    };
    c.ctl.group = "root".to_owned();
    c.ctl.socket = dir.join("ctl.sock");
    c.telemetry.dir = dir.join("telemetry");
    (c, dir)
}

fn machine_keys(c: Config) -> Vec<(String, String)> {
    match preflight::check_machine(c, Path::new("t.toml")) {
        Ok(_) => Vec::new(),
        Err(e) => e
            .issues()
            .iter()
            .map(|i| (i.key.clone(), i.value.clone()))
            .collect(),
    }
}

#[test]
fn the_example_names_only_joints_that_exist_in_the_repository_urdf() {
    let (mut c, _dir) = machine_config("joints");
    assert_eq!(
        machine_keys(c.clone()),
        vec![],
        "all 14 joints are in the URDF"
    );
    c.joint[0].name = "left_j9".to_owned();
    assert_eq!(
        machine_keys(c.clone()),
        vec![("joint[0].name".to_owned(), "\"left_j9\"".to_owned())]
    );
    c.urdf = PathBuf::from("/nonexistent/robot.urdf");
    let keys = machine_keys(c);
    assert_eq!(keys.len(), 1, "{keys:?}");
    assert_eq!(keys[0].0, "urdf");
    assert!(keys[0].1.contains("/nonexistent/robot.urdf"));
}

/// Issue 21 item 7: check-config grepped the URDF for `<joint name="…"`, so names inside an XML
/// comment passed; a `controller.frames` link that does not exist passed; a missing `ctl.group`
/// failed only 13 s into `clampd run`, after NMT, SDO, enable and tare. All are refused by the
/// check `clampd run` now runs before its first frame.
#[test]
fn the_machine_check_loads_the_urdf_resolves_frames_group_and_directories() {
    let (c, dir) = machine_config("machine");
    // The joints of the right arm only in a comment: the real loader sees 7 revolute joints.
    let urdf = std::fs::read_to_string(&c.urdf).expect("urdf");
    let start = urdf.find("<joint name=\"right_j1\"").expect("right_j1");
    let commented = format!(
        "{}<!-- {} -->\n</robot>\n",
        &urdf[..start],
        &urdf[start..].replace("</robot>", "").replace("--", "-")
    );
    let urdf_path = dir.join("commented.urdf");
    std::fs::write(&urdf_path, commented).expect("write");
    let mut bad = c.clone();
    bad.urdf = urdf_path;
    let keys = machine_keys(bad);
    assert_eq!(
        keys.iter().map(|k| k.0.as_str()).collect::<Vec<_>>(),
        vec!["urdf"],
        "{keys:?}"
    );

    let mut bad = c.clone();
    bad.controller.frames.left_pad = "left_pda".to_owned();
    bad.ctl.group = "no_such_group_clampd".to_owned();
    bad.ctl.socket = dir.join("missing/ctl.sock");
    bad.rt.cpu = Some(1000);
    let keys: Vec<String> = machine_keys(bad).into_iter().map(|k| k.0).collect();
    assert_eq!(
        keys,
        vec![
            "controller.frames.left_pad",
            "ctl.group",
            "ctl.socket",
            "rt.cpu"
        ]
    );
}

/// (what is wrong, the file, substrings the message must contain).
fn bad_files() -> Vec<(&'static str, String, Vec<&'static str>)> {
    let ex = example_text();
    vec![
        (
            "zero cycle rate",
            set_key(&ex, "cycle_rate_hz", "0.0"),
            vec!["cycle_rate_hz = 0", "1..=4000"],
        ),
        (
            "priority above 99",
            set_key(&ex, "priority", "120"),
            vec!["rt.priority = 120", "1..=99"],
        ),
        (
            "deadline after the period",
            set_key(&ex, "deadline_fraction", "1.5"),
            vec!["rt.deadline_fraction = 1.5"],
        ),
        (
            "negative gear ratio",
            set_in_block(&ex, "joint", 3, "gear_ratio", "-2.0"),
            vec!["joint[3].gear_ratio = -2", "> 0"],
        ),
        (
            "direction zero",
            set_in_block(&ex, "joint", 5, "direction", "0"),
            vec!["joint[5].direction = 0", "1 or -1"],
        ),
        (
            "efficiency above one",
            set_in_block(&ex, "joint", 0, "efficiency", "1.5"),
            vec!["joint[0].efficiency = 1.5", "(0, 1]"],
        ),
        (
            "offset beyond a turn",
            set_in_block(&ex, "joint", 1, "offset_rad", "7.0"),
            vec!["joint[1].offset_rad = 7"],
        ),
        (
            "zero rated current",
            set_in_block(&ex, "joint", 8, "rated_current_ma", "0"),
            vec!["joint[8].rated_current_ma = 0"],
        ),
        (
            "node id zero",
            set_in_block(&ex, "joint", 4, "node", "0"),
            vec!["joint[4].node = 0", "1..=127"],
        ),
        (
            "duplicate node on a bus",
            set_in_block(
                &set_in_block(&ex, "joint", 13, "bus", "\"can6\""),
                "joint",
                13,
                "node",
                "15",
            ),
            vec!["joint[13].node = 15", "already used by joint[11]"],
        ),
        (
            "unknown bus",
            set_in_block(&ex, "joint", 2, "bus", "\"can9\""),
            vec!["joint[2].bus = \"can9\"", "not the name of a [[bus]]"],
        ),
        (
            "unknown joint name, so one joint missing",
            set_in_block(&ex, "joint", 6, "name", "\"left_j8\""),
            vec!["joint[6].name = \"left_j8\"", "missing: left_j7"],
        ),
        (
            "joint configured twice",
            set_in_block(&ex, "joint", 7, "name", "\"left_j1\""),
            vec![
                "joint[7].name = \"left_j1\"",
                "already configured by joint[0]",
            ],
        ),
        (
            "three drives on one 1 Mbit/s bus at 1 kHz",
            set_in_block(&ex, "joint", 2, "bus", "\"can0\""),
            vec!["bus[0] = \"can0\" at ", "exceeds the 70 % budget"],
        ),
        (
            "non-CiA bit rate",
            set_in_block(&ex, "bus", 2, "bitrate", "900000"),
            vec!["bus[2].bitrate = 900000", "CiA 301"],
        ),
        (
            "interface name too long",
            set_in_block(&ex, "bus", 1, "interface", "\"can_with_a_long_name\""),
            vec![
                "bus[1].interface = \"can_with_a_long_name\"",
                "1..=15 bytes",
            ],
        ),
        (
            "two sensors on one arm",
            set_in_block(&ex, "sensor", 1, "arm", "\"left\""),
            vec!["sensor[1].arm = left", "right arm needs a [[sensor]]"],
        ),
        (
            "heartbeat producer slower than the timeout",
            set_key(&ex, "heartbeat_producer_ms", "200"),
            vec![
                "faults.heartbeat_producer_ms = 200",
                "below faults.heartbeat_timeout_ms",
            ],
        ),
        (
            "master node id of a drive",
            set_key(&ex, "master_node_id", "7"),
            vec![
                "faults.master_node_id = 7",
                "node 7 on bus \"can3\" is left_j7",
            ],
        ),
        (
            "master node id of a sensor",
            set_key(&ex, "master_node_id", "41"),
            vec![
                "faults.master_node_id = 41",
                "node 41 on bus \"can7\" is right_ft",
            ],
        ),
        (
            "master node id 0",
            set_key(&ex, "master_node_id", "0"),
            vec!["faults.master_node_id = 0", "1..=127"],
        ),
        (
            "drives told to disable voltage when the PC is lost",
            set_key(&ex, "abort_connection_option", "2"),
            vec!["faults.abort_connection_option = 2", "opens the grip"],
        ),
        (
            "an abort connection code that does not exist",
            set_key(&ex, "abort_connection_option", "7"),
            vec!["faults.abort_connection_option = 7", "CiA 402-2"],
        ),
        (
            "a quick stop that ends in switch on disabled",
            set_key(&ex, "quick_stop_option", "2"),
            vec!["faults.quick_stop_option = 2", "Switch on disabled"],
        ),
        (
            "a quick stop code that does not exist",
            set_key(&ex, "quick_stop_option", "-1"),
            vec!["faults.quick_stop_option = -1", "5..=8"],
        ),
        (
            "a consumer time below the master heartbeat",
            set_key(&ex, "drive_heartbeat_consumer_ms", "20"),
            vec![
                "faults.drive_heartbeat_consumer_ms = 20",
                "above faults.master_heartbeat_ms = 20",
            ],
        ),
        (
            "a consumer time with no master heartbeat",
            set_key(&ex, "master_heartbeat_ms", "0"),
            vec![
                "faults.drive_heartbeat_consumer_ms = 200",
                "with faults.master_heartbeat_ms = 0 none is sent",
            ],
        ),
        (
            "a consumer time beyond 16 bits",
            set_key(&ex, "drive_heartbeat_consumer_ms", "70000"),
            vec!["faults.drive_heartbeat_consumer_ms = 70000", "16 bits"],
        ),
        (
            "k = 0",
            set_key(&ex, "pdo_missing_cycles", "0"),
            vec!["faults.pdo_missing_cycles = 0"],
        ),
        (
            "socket open to everybody",
            set_key(&ex, "mode", "0o666"),
            vec!["ctl.mode = 0o666", "other users"],
        ),
        (
            "relative socket path",
            set_key(&ex, "socket", "\"clampd.sock\""),
            vec!["ctl.socket = clampd.sock", "absolute"],
        ),
        (
            "no telemetry files kept",
            set_key(&ex, "max_files", "0"),
            vec!["telemetry.max_files = 0"],
        ),
        (
            "bad log filter",
            set_key(&ex, "level", "\"info,clampd=loudest\""),
            vec!["logging.level = \"info,clampd=loudest\""],
        ),
        (
            "negative force gain",
            set_key(&ex, "kp", "-0.1"),
            vec!["controller.internal_force.kp = -0.1"],
        ),
        (
            "controller rate differs from the cycle rate",
            set_key(&ex, "rate_hz", "500.0"),
            vec!["controller.rate_hz = 500", "cycle_rate_hz = 1000"],
        ),
        (
            "negative object damping",
            set_key(&ex, "damping", "[4.0, 4.0, 4.0, 80.0, -80.0, 80.0]"),
            vec!["controller.object_admittance.damping[4] = -80"],
        ),
        (
            "flat pad",
            set_key(&ex, "pad_dy", "[0.045, 0.0]"),
            vec!["controller.contact.pad_dy[1] = 0"],
        ),
    ]
}

#[test]
fn every_invalid_value_is_reported_with_its_key_and_value() {
    for (what, text, needles) in bad_files() {
        let err = Config::parse_and_validate(&text, Path::new("bad.toml"))
            .expect_err(&format!("{what}: must be refused"));
        assert!(matches!(err, ConfigError::Invalid { .. }), "{what}: {err}");
        let msg = err.to_string();
        println!("{what:45} -> {msg}");
        for n in needles {
            assert!(msg.contains(n), "{what}: {msg:?} lacks {n:?}");
        }
        assert!(msg.starts_with("invalid configuration bad.toml: "), "{msg}");
    }
}

#[test]
fn syntax_type_and_unknown_key_errors_name_the_key_and_line() {
    let ex = example_text();
    let cases = [
        (
            "misspelt key in a joint",
            replace_nth(&ex, "gear_ratio = 160.0", "gear_ration = 160.0", 2),
            vec!["unknown field `gear_ration`", "line "],
        ),
        (
            "unknown section",
            format!("{ex}\n[turbo]\nboost = true\n"),
            vec!["unknown field `turbo`"],
        ),
        (
            "string for a number",
            set_key(&ex, "cycle_rate_hz", "\"fast\""),
            vec!["cycle_rate_hz", "line "],
        ),
        (
            "node id beyond u8",
            set_in_block(&ex, "joint", 0, "node", "300"),
            vec!["node", "line "],
        ),
        ("broken TOML", format!("{ex}\n[rt\n"), vec!["line "]),
    ];
    for (what, text, needles) in cases {
        let err = Config::parse_and_validate(&text, Path::new("bad.toml")).expect_err(what);
        assert!(matches!(err, ConfigError::Parse { .. }), "{what}: {err}");
        let msg = err.to_string();
        println!("{what:30} -> {}", msg.lines().next().unwrap_or(""));
        for n in needles {
            assert!(msg.contains(n), "{what}: {msg:?} lacks {n:?}");
        }
    }
}

#[test]
fn several_problems_are_all_reported_at_once() {
    let ex = example_text();
    let text = set_key(
        &set_in_block(&ex, "joint", 3, "gear_ratio", "-1.0"),
        "priority",
        "0",
    );
    let err = Config::parse_and_validate(&text, Path::new("bad.toml")).expect_err("two issues");
    let keys: Vec<&str> = err.issues().iter().map(|i| i.key.as_str()).collect();
    assert_eq!(keys, vec!["rt.priority", "joint[3].gear_ratio"]);
}

#[test]
fn a_missing_file_names_the_path() {
    let err = Config::load(Path::new("/nonexistent/clampd.toml")).expect_err("missing");
    assert!(matches!(err, ConfigError::Io { .. }));
    assert!(err.to_string().contains("/nonexistent/clampd.toml"));
}
