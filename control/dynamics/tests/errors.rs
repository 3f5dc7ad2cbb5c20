//! Every kind of bad URDF is rejected with its named error, naming the link or joint.

mod common;

use dynamics::{DualArmModel, Model, ModelError};

const GOOD_INERTIAL: &str = r#"<inertial><origin xyz="0 0 -0.1"/><mass value="1"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.005"/></inertial>"#;
const LIMIT: &str = r#"<limit lower="-1" upper="1" velocity="2" effort="10"/>"#;

fn link(name: &str, inertial: &str) -> String {
    format!(r#"<link name="{name}">{inertial}</link>"#)
}

fn joint(name: &str, ty: &str, parent: &str, child: &str, extra: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{ty}"><parent link="{parent}"/><child link="{child}"/>
        <origin xyz="0 0 -0.2" rpy="0 0 0"/><axis xyz="0 1 0"/>{extra}</joint>"#
    )
}

fn robot(parts: &[String]) -> String {
    format!(
        r#"<?xml version="1.0"?><robot name="t">{}</robot>"#,
        parts.concat()
    )
}

/// base —j1→ l1 —j2→ l2 —fixed→ tool, with replaceable pieces.
fn two_link(l1_inertial: &str, j2_type: &str, j2_extra: &str) -> String {
    robot(&[
        link("base", ""),
        link("l1", l1_inertial),
        link("l2", GOOD_INERTIAL),
        link("tool", GOOD_INERTIAL),
        joint("j1", "revolute", "base", "l1", LIMIT),
        joint("j2", j2_type, "l1", "l2", j2_extra),
        joint("tool_mount", "fixed", "l2", "tool", ""),
    ])
}

fn err2(xml: &str) -> ModelError {
    Model::<2>::from_urdf_str(xml).expect_err("the URDF must be rejected")
}

#[test]
fn valid_two_link_urdf_builds_and_merges_the_fixed_tool() {
    let m = Model::<2>::from_urdf_str(&two_link(GOOD_INERTIAL, "revolute", LIMIT)).unwrap();
    assert_eq!(m.joint_names(), ["j1", "j2"]);
    assert_eq!(m.joint_index("j2"), Some(1));
    assert_eq!(m.parent_joint(1), Some(0));
    let (mass, com, _) = m.body_inertial(1).unwrap();
    // l2 (1 kg, COM 0.1 below) and the tool 0.2 below it (1 kg, COM 0.3 below l2) merged.
    assert!((mass - 2.0).abs() < 1e-12);
    assert!((com.z - (-0.2)).abs() < 1e-12);
    assert!(m.frame("tool").is_ok());
}

#[test]
fn missing_inertial_on_a_moving_link_is_named() {
    let e = err2(&two_link("", "revolute", LIMIT));
    assert_eq!(e, ModelError::MissingInertial { link: "l1".into() });
    assert!(e.to_string().contains("l1"));
}

#[test]
fn non_positive_mass_is_named() {
    let bad = GOOD_INERTIAL.replace(r#"mass value="1""#, r#"mass value="-0.5""#);
    assert_eq!(
        err2(&two_link(&bad, "revolute", LIMIT)),
        ModelError::NonPositiveMass {
            link: "l1".into(),
            mass: -0.5
        }
    );
    let zero = GOOD_INERTIAL.replace(r#"mass value="1""#, r#"mass value="0""#);
    assert!(
        matches!(err2(&two_link(&zero, "revolute", LIMIT)), ModelError::NonPositiveMass { link, .. } if link == "l1")
    );
}

#[test]
fn inertia_not_positive_definite_is_named() {
    let bad = GOOD_INERTIAL.replace(r#"izz="0.005""#, r#"izz="-0.001""#);
    let e = err2(&two_link(&bad, "revolute", LIMIT));
    assert!(
        matches!(e, ModelError::InertiaNotPositiveDefinite { ref link, .. } if link == "l1"),
        "{e}"
    );
    // Off-diagonal terms too large for the diagonal: also not positive definite.
    let bad = GOOD_INERTIAL.replace(r#"ixy="0""#, r#"ixy="0.02""#);
    assert!(matches!(
        err2(&two_link(&bad, "revolute", LIMIT)),
        ModelError::InertiaNotPositiveDefinite { .. }
    ));
}

#[test]
fn inertia_violating_the_triangle_inequality_is_named() {
    // Principal moments 0.01, 0.01, 0.05: 0.01 + 0.01 < 0.05, impossible for a real body.
    let bad = GOOD_INERTIAL.replace(r#"izz="0.005""#, r#"izz="0.05""#);
    let e = err2(&two_link(&bad, "revolute", LIMIT));
    assert!(
        matches!(e, ModelError::InertiaTriangleInequality { ref link, .. } if link == "l1"),
        "{e}"
    );
}

#[test]
fn unsupported_joint_types_are_named_with_their_type() {
    for ty in ["prismatic", "continuous", "floating", "planar"] {
        let e = err2(&two_link(GOOD_INERTIAL, ty, LIMIT));
        assert_eq!(
            e,
            ModelError::UnsupportedJointType {
                joint: "j2".into(),
                joint_type: ty.into()
            }
        );
        assert!(e.to_string().contains(ty) && e.to_string().contains("j2"));
    }
}

#[test]
fn revolute_joint_without_limits_is_named() {
    assert_eq!(
        err2(&two_link(GOOD_INERTIAL, "revolute", "")),
        ModelError::MissingLimits { joint: "j2".into() }
    );
}

#[test]
fn inconsistent_limits_are_named() {
    let bad = r#"<limit lower="1" upper="-1" velocity="2" effort="10"/>"#;
    assert!(
        matches!(err2(&two_link(GOOD_INERTIAL, "revolute", bad)), ModelError::InvalidLimits { joint, .. } if joint == "j2")
    );
    let bad = r#"<limit lower="-1" upper="1" velocity="0" effort="10"/>"#;
    assert!(
        matches!(err2(&two_link(GOOD_INERTIAL, "revolute", bad)), ModelError::InvalidLimits { joint, .. } if joint == "j2")
    );
}

#[test]
fn zero_axis_is_named() {
    let xml = two_link(GOOD_INERTIAL, "revolute", LIMIT).replacen(
        r#"<axis xyz="0 1 0"/>"#,
        r#"<axis xyz="0 0 0"/>"#,
        1,
    );
    assert!(matches!(err2(&xml), ModelError::InvalidAxis { joint, .. } if joint == "j1"));
}

#[test]
fn unknown_parent_or_child_link_is_named() {
    let xml = two_link(GOOD_INERTIAL, "revolute", LIMIT)
        .replace(r#"<parent link="l1"/>"#, r#"<parent link="elbow"/>"#);
    assert_eq!(
        err2(&xml),
        ModelError::UnknownLink {
            joint: "j2".into(),
            role: "parent",
            link: "elbow".into()
        }
    );
    let xml = two_link(GOOD_INERTIAL, "revolute", LIMIT)
        .replace(r#"<child link="tool"/>"#, r#"<child link="gripper"/>"#);
    assert_eq!(
        err2(&xml),
        ModelError::UnknownLink {
            joint: "tool_mount".into(),
            role: "child",
            link: "gripper".into()
        }
    );
}

#[test]
fn link_with_two_parents_is_named() {
    let xml = robot(&[
        link("base", ""),
        link("l1", GOOD_INERTIAL),
        link("l2", GOOD_INERTIAL),
        joint("j1", "revolute", "base", "l1", LIMIT),
        joint("j2", "revolute", "l1", "l2", LIMIT),
        joint("j3", "revolute", "base", "l2", LIMIT),
    ]);
    assert_eq!(
        err2(&xml),
        ModelError::MultipleParents {
            link: "l2".into(),
            first_joint: "j2".into(),
            second_joint: "j3".into()
        }
    );
}

#[test]
fn kinematic_cycle_is_named() {
    // base → l1 plus a detached loop l2 → l3 → l2.
    let xml = robot(&[
        link("base", ""),
        link("l1", GOOD_INERTIAL),
        link("l2", GOOD_INERTIAL),
        link("l3", GOOD_INERTIAL),
        joint("j1", "revolute", "base", "l1", LIMIT),
        joint("j2", "revolute", "l2", "l3", LIMIT),
        joint("j3", "revolute", "l3", "l2", LIMIT),
    ]);
    let e = err2(&xml);
    assert!(
        matches!(e, ModelError::KinematicLoop { ref link } if link == "l2" || link == "l3"),
        "{e}"
    );
    // A pure loop has no root at all.
    let xml = robot(&[
        link("a", GOOD_INERTIAL),
        link("b", GOOD_INERTIAL),
        joint("j1", "revolute", "a", "b", LIMIT),
        joint("j2", "revolute", "b", "a", LIMIT),
    ]);
    assert!(matches!(err2(&xml), ModelError::KinematicLoop { .. }));
}

#[test]
fn two_roots_are_reported() {
    let xml = robot(&[
        link("base", ""),
        link("other", ""),
        link("l1", GOOD_INERTIAL),
        link("l2", GOOD_INERTIAL),
        joint("j1", "revolute", "base", "l1", LIMIT),
        joint("j2", "revolute", "l1", "l2", LIMIT),
    ]);
    assert_eq!(
        err2(&xml),
        ModelError::RootCount {
            roots: vec!["base".into(), "other".into()]
        }
    );
}

#[test]
fn duplicate_names_are_named() {
    let xml = two_link(GOOD_INERTIAL, "revolute", LIMIT)
        .replace(r#"<link name="tool">"#, r#"<link name="l2">"#);
    assert_eq!(err2(&xml), ModelError::DuplicateLink { link: "l2".into() });
    let xml =
        two_link(GOOD_INERTIAL, "revolute", LIMIT).replace(r#"name="tool_mount""#, r#"name="j1""#);
    assert_eq!(
        err2(&xml),
        ModelError::DuplicateJoint { joint: "j1".into() }
    );
}

#[test]
fn wrong_number_of_actuated_joints_is_reported_with_the_joints() {
    let e = Model::<3>::from_urdf_str(&two_link(GOOD_INERTIAL, "revolute", LIMIT)).unwrap_err();
    assert_eq!(
        e,
        ModelError::JointCount {
            expected: 3,
            found: 2,
            joints: vec!["j1".into(), "j2".into()]
        }
    );
}

#[test]
fn malformed_xml_reports_the_source_and_missing_file_reports_its_path() {
    assert!(
        matches!(err2("<robot name=\"t\"><link name=\"a\">"), ModelError::UrdfParse { path, .. } if path == "<string>")
    );
    let e = Model::<2>::from_urdf_file("/nonexistent/robot.urdf").unwrap_err();
    assert!(
        matches!(e, ModelError::ReadFile { ref path, .. } if path == "/nonexistent/robot.urdf")
    );
    let dir = std::env::temp_dir().join(format!("dynamics-bad-{}.urdf", std::process::id()));
    std::fs::write(&dir, "<robot><joint name=\"j\" type=\"revolute\"></robot>").unwrap();
    let e = Model::<2>::from_urdf_file(&dir).unwrap_err();
    std::fs::remove_file(&dir).ok();
    assert!(
        matches!(e, ModelError::UrdfParse { ref path, .. } if *path == dir.display().to_string()),
        "{e}"
    );
}

#[test]
fn non_finite_numbers_are_rejected() {
    let xml = two_link(GOOD_INERTIAL, "revolute", LIMIT).replacen(
        r#"xyz="0 0 -0.2""#,
        r#"xyz="0 inf -0.2""#,
        1,
    );
    assert!(matches!(err2(&xml), ModelError::NonFinite { element } if element.contains("j1")));
}

#[test]
fn unknown_frame_is_named() {
    let m = common::model();
    assert_eq!(
        m.frame("left_gripper").unwrap_err(),
        ModelError::UnknownFrame {
            link: "left_gripper".into()
        }
    );
}

#[test]
fn dual_arm_checks_reject_swapped_arms_and_short_arms() {
    let text = std::fs::read_to_string(common::URDF).unwrap();
    assert!(DualArmModel::dual_arm_from_urdf_str(&text).is_ok());
    // Renaming joints breaks the convention order.
    let renamed = text.replace("\"left_j3\"", "\"left_elbow\"");
    let e = DualArmModel::dual_arm_from_urdf_str(&renamed).unwrap_err();
    assert!(
        matches!(e, ModelError::ArmStructure { arm: "left", ref reason } if reason.contains("left_elbow")),
        "{e}"
    );
    // Declaring the right arm first puts its joints first in the tree order.
    let mut robot = urdf_rs::read_from_string(&text).unwrap();
    let pos = robot
        .joints
        .iter()
        .position(|j| j.name == "right_j1")
        .unwrap();
    let rj1 = robot.joints.remove(pos);
    robot.joints.insert(0, rj1);
    let e = DualArmModel::dual_arm_from_robot(&robot).unwrap_err();
    assert!(
        matches!(e, ModelError::ArmStructure { arm: "left", ref reason } if reason.contains("right_j1")),
        "{e}"
    );
    // Making the right wrist roll fixed leaves 13 revolute joints.
    let mut robot = urdf_rs::read_from_string(&text).unwrap();
    let j7 = robot
        .joints
        .iter_mut()
        .find(|j| j.name == "right_j7")
        .unwrap();
    j7.joint_type = urdf_rs::JointType::Fixed;
    assert!(matches!(
        DualArmModel::dual_arm_from_robot(&robot),
        Err(ModelError::JointCount { found: 13, .. })
    ));
    // Hanging the right arm's first joint on the left wrist keeps 14 joints but not two arms.
    let mut robot = urdf_rs::read_from_string(&text).unwrap();
    let rj1 = robot
        .joints
        .iter_mut()
        .find(|j| j.name == "right_j1")
        .unwrap();
    rj1.parent.link = "left_link4".into();
    let e = DualArmModel::dual_arm_from_robot(&robot).unwrap_err();
    assert!(matches!(e, ModelError::ArmStructure { .. }), "{e}");
}

#[test]
fn edited_masses_in_a_parsed_robot_change_the_dynamics() {
    // The emulator builds its model from an edited urdf_rs::Robot (model mismatch on purpose).
    let text = std::fs::read_to_string(common::URDF).unwrap();
    let mut robot = urdf_rs::read_from_string(&text).unwrap();
    let nominal = DualArmModel::dual_arm_from_robot(&robot).unwrap();
    for l in robot.links.iter_mut().filter(|l| l.name == "left_link4") {
        l.inertial.mass.value *= 1.5;
    }
    let heavier = DualArmModel::dual_arm_from_robot(&robot).unwrap();
    let mut q = nalgebra::SVector::<f64, 14>::zeros();
    q[0] = -1.0;
    // One Data shared by both models at the same q: the cache must not serve one model's
    // inertias to the other.
    let mut d = nominal.new_data();
    let g1 = nominal.gravity_torque(&mut d, &q);
    let g2 = heavier.gravity_torque(&mut d, &q);
    let g1_again = nominal.gravity_torque(&mut d, &q);
    assert_eq!(g1, g1_again);
    // Shoulder holds more (more negative), right arm unchanged.
    assert!(g2[0] < g1[0] - 1.0);
    assert_eq!(g1.fixed_rows::<7>(7), g2.fixed_rows::<7>(7));
}

/// Issue 21 item 8: a URDF nested 30 000 levels deep overflowed the stack of urdf-rs's recursive
/// parser (the process aborted); it is refused by the depth pre-scan with the line and depth.
#[test]
fn a_urdf_nested_thirty_thousand_deep_is_refused_before_the_recursive_parser() {
    let depth = 30_000;
    let xml = format!(
        "<?xml version=\"1.0\"?>\n<robot name=\"deep\">\n{}{}</robot>\n",
        "<link name=\"l\">".repeat(depth),
        "</link>".repeat(depth)
    );
    match Model::<2>::from_urdf_str(&xml) {
        Err(ModelError::XmlTooDeep {
            depth, limit, line, ..
        }) => {
            assert_eq!(depth, limit + 1);
            assert_eq!(line, 3);
        }
        other => panic!("expected XmlTooDeep, got {other:?}"),
    }
    // Comments, attribute values with '>' and self-closing tags do not count as nesting.
    let ok = format!(
        "<robot name=\"t\"><!-- {} -->{}</robot>",
        "<a>".repeat(100),
        "<link name=\"a>b\"/>".repeat(100)
    );
    assert!(!matches!(
        Model::<2>::from_urdf_str(&ok),
        Err(ModelError::XmlTooDeep { .. })
    ));
}

/// A chain of 100 fixed links under the base is refused by the kinematic depth bound.
#[test]
fn a_kinematic_tree_deeper_than_the_bound_is_named() {
    let mut parts = vec![link("base", "")];
    for i in 0..100 {
        parts.push(link(&format!("f{i}"), ""));
        let parent = if i == 0 {
            "base".to_owned()
        } else {
            format!("f{}", i - 1)
        };
        parts.push(joint(
            &format!("fj{i}"),
            "fixed",
            &parent,
            &format!("f{i}"),
            "",
        ));
    }
    match err2(&robot(&parts)) {
        ModelError::TreeTooDeep { link, depth, limit } => {
            assert_eq!((depth, limit), (65, 64));
            assert_eq!(link, "f64");
        }
        other => panic!("expected TreeTooDeep, got {other:?}"),
    }
}

/// Issue 21 item 12: `urdf = "/dev/zero"` read until out of memory; non-regular files are refused
/// before they are opened, and a file beyond the size bound is refused by its size.
#[test]
fn non_regular_and_oversized_urdf_files_are_refused_without_reading_them() {
    for path in ["/dev/zero", "/tmp"] {
        match Model::<2>::from_urdf_file(path) {
            Err(ModelError::ReadFile { message, .. }) => {
                assert!(message.contains("not a regular file"), "{message}")
            }
            other => panic!("{path}: expected ReadFile, got {other:?}"),
        }
    }
    let big = std::env::temp_dir().join(format!("dyn-big-{}.urdf", std::process::id()));
    let f = std::fs::File::create(&big).expect("create");
    f.set_len(dynamics::MAX_URDF_BYTES + 1)
        .expect("sparse file");
    match Model::<2>::from_urdf_file(&big) {
        Err(ModelError::ReadFile { message, .. }) => {
            assert!(message.contains("more than the"), "{message}")
        }
        other => panic!("expected ReadFile, got {other:?}"),
    }
    let _ = std::fs::remove_file(&big);
}
