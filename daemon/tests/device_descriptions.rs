//! `clampd check-config` and the joints' device descriptions (`[[joint]] device`, issue 15
//! item 1): the shipped configuration with its shipped EDS passes, and each defect class of a
//! description is refused by the one check `check-config` and `run` call
//! ([`clampd::preflight::check_file`]) with an issue of `joint[i].device` naming the joint, the
//! file and the object.

mod common;

use std::path::{Path, PathBuf};

use clampd::preflight;

fn shipped_eds() -> String {
    std::fs::read_to_string(common::repo_root().join("config/devices/clampd-emu-drive.eds"))
        .expect("shipped EDS")
}

/// The shipped configuration in `dir` (machine keys replaced as in corpus_config.rs) with
/// `eds` as `devices/clampd-emu-drive.eds` beside it (`None`: no such file).
fn case(dir: &Path, eds: Option<&str>) -> PathBuf {
    std::fs::create_dir_all(dir.join("devices")).expect("dir");
    let text = std::fs::read_to_string(common::repo_root().join("config/clampd.toml"))
        .expect("config/clampd.toml")
        .replace(
            "/etc/clampd/robot/dual_arm.urdf",
            &common::repo_root()
                .join("config/robot/dual_arm.urdf")
                .display()
                .to_string(),
        )
        .replace(
            "\"/run/clampd/ctl.sock\"",
            &format!("{:?}", dir.join("ctl.sock").display().to_string()),
        )
        .replace("\"clampd\"", "\"root\"")
        .replace(
            "\"/var/lib/clampd/telemetry\"",
            &format!("{:?}", dir.join("telemetry").display().to_string()),
        );
    let file = dir.join("clampd.toml");
    std::fs::write(&file, text).expect("write config");
    if let Some(eds) = eds {
        std::fs::write(dir.join("devices/clampd-emu-drive.eds"), eds).expect("write eds");
    }
    file
}

/// `text` with the first `from` replaced (which must be there).
fn tamper(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from:?} not in the EDS");
    text.replacen(from, to, 1)
}

/// The messages of the `joint[..].device` issues of a refused file.
fn device_issues(file: &Path) -> Vec<String> {
    let e = preflight::check_file(file).expect_err("must be refused");
    let issues = preflight::issues_of(&e);
    assert!(
        issues.iter().all(|i| i.key.ends_with(".device")),
        "only the descriptions are at fault: {issues:#?}"
    );
    issues.iter().map(ToString::to_string).collect()
}

#[test]
fn the_shipped_configuration_and_its_eds_pass() {
    let dir = common::temp_dir("devices", "good");
    let file = case(&dir, Some(&shipped_eds()));
    if let Err(e) = preflight::check_file(&file) {
        panic!("{e}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn each_defect_of_a_description_is_refused_naming_joint_file_and_object() {
    let eds = shipped_eds();
    let absent = |idx: &str| {
        // The object renamed out of CiA 402's range: the listed index and the section move.
        tamper(
            &tamper(
                &eds,
                &format!("=0x{idx}\r\n"),
                &format!("=0x2{}\r\n", &idx[1..]),
            ),
            &format!("[{idx}]"),
            &format!("[2{}]", &idx[1..]),
        )
    };
    let cases: Vec<(&str, Option<String>, &str)> = vec![
        ("missing", None, "cannot read the file"),
        (
            "unparsable",
            Some(tamper(
                &eds,
                "VendorNumber=0x00000C1A\r\n",
                "VendorNumber=0x00000C1A\r\nvendornumber=1\r\n",
            )),
            "line 25: [DeviceInfo] vendornumber: key given twice in the section (first on line 24)",
        ),
        (
            "written_read_only",
            Some(tamper(
                &eds,
                "Modes of operation\r\nObjectType=0x7\r\nDataType=0x0002\r\nAccessType=rw",
                "Modes of operation\r\nObjectType=0x7\r\nDataType=0x0002\r\nAccessType=ro",
            )),
            "object 6060:00: modes of operation: written at bring-up but AccessType=ro",
        ),
        (
            "written_absent",
            Some(absent("6007")),
            "object 6007:00: abort connection option code: absent from the description",
        ),
        (
            "read_absent",
            Some(absent("6075")),
            "object 6075:00: motor rated current: absent from the description",
        ),
        (
            "mapped_not_mappable",
            Some(tamper(
                &eds,
                "Current actual value\r\nObjectType=0x7\r\nDataType=0x0003\r\nAccessType=ro\r\nDefaultValue=0\r\nPDOMapping=1",
                "Current actual value\r\nObjectType=0x7\r\nDataType=0x0003\r\nAccessType=ro\r\nDefaultValue=0\r\nPDOMapping=0",
            )),
            "object 6078:00: current actual value: mapped into a PDO by the master but PDOMapping=0",
        ),
        (
            "not_402",
            Some(tamper(
                &eds,
                "DefaultValue=0x00020192",
                "DefaultValue=0x00020191",
            )),
            "object 1000:00: device type DefaultValue 0x00020191 is not a CiA 402 drive",
        ),
        (
            "no_csp",
            Some(tamper(
                &eds,
                "AccessType=ro\r\nDefaultValue=0x00000080",
                "AccessType=ro\r\nDefaultValue=0x00000008",
            )),
            "object 6502:00: supported drive modes DefaultValue 0x00000008 lacks bit 7",
        ),
        (
            "dcf_other_node",
            Some(format!(
                "{eds}\r\n[DeviceComissioning]\r\nNodeID=99\r\nBaudrate=1000\r\n"
            )),
            "[DeviceComissioning] NodeID is 99, the joint's node is 1",
        ),
    ];
    let tmp = common::temp_dir("devices", "bad");
    for (name, eds, needle) in cases {
        let file = case(&tmp.join(name), eds.as_deref());
        let issues = device_issues(&file);
        let eds_path = tmp.join(name).join("devices/clampd-emu-drive.eds");
        // The file is checked once for the 14 joints that name it, naming them all (the DCF's
        // node is checked per joint: each joint is refused by name for its own node).
        let first = if name == "dcf_other_node" {
            format!("joint[0].device = {}: joint left_j1: ", eds_path.display())
        } else {
            format!(
                "joint[0].device = {}: joints left_j1, left_j2, ",
                eds_path.display()
            )
        };
        assert!(
            issues
                .iter()
                .any(|i| i.starts_with(&first) && i.contains(needle)),
            "{name}: no issue starting {first:?} and containing {needle:?} in {issues:#?}"
        );
        assert!(
            issues.iter().any(|i| i.contains("right_j7")),
            "{name}: {issues:#?}"
        );
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
