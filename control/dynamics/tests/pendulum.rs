//! A planar double pendulum (`Model<2>`) against its textbook closed-form dynamics: the const
//! generic `N` works for other robots, and M, G, C q̇ are right in absolute terms, not just
//! consistent with each other.

use dynamics::Model;
use nalgebra::{Matrix2, SMatrix, Vector2};

const M1: f64 = 1.7;
const M2: f64 = 0.9;
const L1: f64 = 0.5; // joint 1 to joint 2
const C1: f64 = 0.2; // joint to centre of mass
const C2: f64 = 0.3;
const I1: f64 = 0.011; // about the COM, around the joint axis (y)
const I2: f64 = 0.007;

fn pendulum() -> Model<2> {
    let urdf = format!(
        r#"<robot name="double_pendulum">
          <link name="base"/>
          <link name="upper"><inertial><origin xyz="0 0 -{C1}"/><mass value="{M1}"/>
            <inertia ixx="{I1}" ixy="0" ixz="0" iyy="{I1}" iyz="0" izz="0.001"/></inertial></link>
          <link name="lower"><inertial><origin xyz="0 0 -{C2}"/><mass value="{M2}"/>
            <inertia ixx="{I2}" ixy="0" ixz="0" iyy="{I2}" iyz="0" izz="0.001"/></inertial></link>
          <link name="tip"/>
          <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
            <axis xyz="0 1 0"/><limit lower="-3" upper="3" velocity="5" effort="50"/></joint>
          <joint name="elbow" type="revolute"><parent link="upper"/><child link="lower"/>
            <origin xyz="0 0 -{L1}"/><axis xyz="0 1 0"/>
            <limit lower="-3" upper="3" velocity="5" effort="50"/></joint>
          <joint name="tip_mount" type="fixed"><parent link="lower"/><child link="tip"/>
            <origin xyz="0 0 -0.6"/></joint>
        </robot>"#
    );
    Model::from_urdf_str(&urdf).expect("pendulum URDF")
}

#[test]
fn double_pendulum_matches_textbook_mass_matrix_gravity_and_coriolis() {
    let m = pendulum();
    let mut d = m.new_data();
    let g = 9.81;
    for (q1, q2, qd1, qd2) in [
        (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64),
        (0.3, -0.8, 1.2, -0.4),
        (-1.1, 2.0, -0.7, 1.9),
        (2.5, 0.1, 0.0, 3.0),
    ] {
        let q = Vector2::new(q1, q2);
        let qd = Vector2::new(qd1, qd2);
        let c = q2.cos();
        let m11 = M1 * C1 * C1 + I1 + M2 * (L1 * L1 + C2 * C2 + 2.0 * L1 * C2 * c) + I2;
        let m12 = M2 * (C2 * C2 + L1 * C2 * c) + I2;
        let m22 = M2 * C2 * C2 + I2;
        let expected_m = Matrix2::new(m11, m12, m12, m22);
        let mut mm = SMatrix::<f64, 2, 2>::zeros();
        m.mass_matrix(&mut d, &q, &mut mm);
        assert!((mm - expected_m).amax() < 1e-12, "M {mm} vs {expected_m}");

        // Angles from the downward vertical about +y: V = −g (m₁c₁ cos q₁ + m₂(l₁ cos q₁ + c₂ cos(q₁+q₂))).
        let g1 = g * (M1 * C1 * q1.sin() + M2 * (L1 * q1.sin() + C2 * (q1 + q2).sin()));
        let g2 = g * M2 * C2 * (q1 + q2).sin();
        assert!((m.gravity_torque(&mut d, &q) - Vector2::new(g1, g2)).amax() < 1e-12);

        let h = -M2 * L1 * C2 * q2.sin();
        let expected_c = Vector2::new(h * (2.0 * qd1 * qd2 + qd2 * qd2), -h * qd1 * qd1);
        assert!((m.coriolis(&mut d, &q, &qd) - expected_c).amax() < 1e-12);

        // Cᵀq̇ = ∂T/∂q: only q₂ enters T, ∂T/∂q₂ = −m₂ l₁ c₂ sin q₂ (q̇₁² + q̇₁q̇₂).
        let expected_ct = Vector2::new(0.0, h * (qd1 * qd1 + qd1 * qd2));
        assert!((m.coriolis_transpose_qd(&mut d, &q, &qd) - expected_ct).amax() < 1e-12);
    }
}

#[test]
fn pendulum_tip_frame_is_on_the_fixed_extension_of_the_lower_link() {
    let m = pendulum();
    let mut d = m.new_data();
    let tip = m.frame("tip").unwrap();
    let (q1, q2) = (0.4_f64, 0.5_f64);
    m.update_kinematics(&mut d, &Vector2::new(q1, q2));
    let p = m.frame_pose(&d, tip).translation.vector;
    // Rotation about +y by θ maps (0, 0, −l) to (−l sin θ, 0, −l cos θ).
    let x = -(L1 * q1.sin() + 0.6 * (q1 + q2).sin());
    let z = -(L1 * q1.cos() + 0.6 * (q1 + q2).cos());
    assert!(
        (p - nalgebra::Vector3::new(x, 0.0, z)).amax() < 1e-12,
        "{p}"
    );
    assert_eq!(m.tool_inertial(tip).0, 0.0); // massless frame link
}
