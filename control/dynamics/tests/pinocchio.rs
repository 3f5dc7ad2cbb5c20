//! Cross-check against Pinocchio 4 (`tests/pinocchio/gen_vectors.py` wrote `vectors.json`):
//! frame poses, Jacobians, velocities and classical accelerations, RNEA, CRBA, G, C q̇ and Cᵀ q̇ at 20 seeded random states agree to
//! 1e-9.

mod common;

use std::collections::HashMap;

use nalgebra::{SMatrix, SVector};
use serde::Deserialize;

#[derive(Deserialize)]
struct FrameRef {
    rotation: Vec<Vec<f64>>,
    translation: Vec<f64>,
    jacobian: Vec<Vec<f64>>,
    velocity: Vec<f64>,
    classical_acceleration: Vec<f64>,
}

#[derive(Deserialize)]
struct State {
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
    frames: HashMap<String, FrameRef>,
    rnea: Vec<f64>,
    mass_matrix: Vec<Vec<f64>>,
    gravity: Vec<f64>,
    coriolis: Vec<f64>,
    coriolis_transpose_qd: Vec<f64>,
}

#[derive(Deserialize)]
struct Vectors {
    gravity: Vec<f64>,
    joint_names: Vec<String>,
    states: Vec<State>,
}

const TOL: f64 = 1e-9;

fn vectors() -> Vectors {
    let text = include_str!("pinocchio/vectors.json");
    serde_json::from_str(text).expect("vectors.json is valid")
}

fn v14(x: &[f64]) -> SVector<f64, 14> {
    assert_eq!(x.len(), 14);
    SVector::from_column_slice(x)
}

fn close<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
    what: &str,
    k: usize,
) {
    let err = (a - b).amax();
    assert!(
        err < TOL,
        "state {k}: {what} differs from Pinocchio by {err:e}"
    );
}

#[test]
fn reference_uses_the_same_joint_order_and_gravity() {
    let v = vectors();
    let m = common::model();
    assert_eq!(v.joint_names, m.joint_names());
    assert_eq!(v.gravity, m.gravity().as_slice());
    assert!(v.states.len() >= 20);
}

#[test]
fn frame_poses_jacobians_velocities_and_accelerations_match_pinocchio() {
    let v = vectors();
    let m = common::model();
    let mut d = m.new_data();
    let mut j = SMatrix::<f64, 6, 14>::zeros();
    for (k, s) in v.states.iter().enumerate() {
        m.update_kinematics(&mut d, &v14(&s.q));
        for name in common::FRAMES {
            let r = &s.frames[name];
            let f = m.frame(name).unwrap();
            let (rot, pos) = m.frame_rotation_translation(&d, f);
            let rot_ref = SMatrix::<f64, 3, 3>::from_fn(|i, c| r.rotation[i][c]);
            close(&rot, &rot_ref, &format!("{name} rotation"), k);
            close(
                &pos,
                &SMatrix::<f64, 3, 1>::from_column_slice(&r.translation),
                &format!("{name} position"),
                k,
            );
            m.frame_jacobian(&d, f, &mut j);
            let j_ref = SMatrix::<f64, 6, 14>::from_fn(|i, c| r.jacobian[i][c]);
            close(&j, &j_ref, &format!("{name} Jacobian"), k);
            let (qd, qdd) = (v14(&s.qd), v14(&s.qdd));
            let vel = m.frame_velocity(&d, f, &qd);
            close(
                &vel,
                &dynamics::Vec6::from_column_slice(&r.velocity),
                &format!("{name} velocity"),
                k,
            );
            let acc = m.frame_acceleration(&d, f, &qd, &qdd);
            let acc_ref = dynamics::Vec6::from_column_slice(&r.classical_acceleration);
            close(&acc, &acc_ref, &format!("{name} classical acceleration"), k);
        }
    }
}

#[test]
fn inverse_dynamics_mass_matrix_gravity_and_coriolis_match_pinocchio() {
    let v = vectors();
    let m = common::model();
    let mut d = m.new_data();
    let mut mm = SMatrix::<f64, 14, 14>::zeros();
    for (k, s) in v.states.iter().enumerate() {
        let (q, qd, qdd) = (v14(&s.q), v14(&s.qd), v14(&s.qdd));
        close(&m.rnea(&mut d, &q, &qd, &qdd), &v14(&s.rnea), "RNEA", k);
        m.mass_matrix(&mut d, &q, &mut mm);
        let m_ref = SMatrix::<f64, 14, 14>::from_fn(|i, c| s.mass_matrix[i][c]);
        close(&mm, &m_ref, "M (CRBA)", k);
        close(&m.gravity_torque(&mut d, &q), &v14(&s.gravity), "G", k);
        close(&m.coriolis(&mut d, &q, &qd), &v14(&s.coriolis), "C q̇", k);
    }
}

#[test]
fn coriolis_transpose_qd_matches_pinocchio_coriolis_matrix() {
    let v = vectors();
    let m = common::model();
    let mut d = m.new_data();
    for (k, s) in v.states.iter().enumerate() {
        let (q, qd) = (v14(&s.q), v14(&s.qd));
        let ct = m.coriolis_transpose_qd(&mut d, &q, &qd);
        close(&ct, &v14(&s.coriolis_transpose_qd), "Cᵀ q̇", k);
        // The reference is not trivially equal to C q̇ (that would make the check vacuous).
        assert!((v14(&s.coriolis_transpose_qd) - v14(&s.coriolis)).amax() > 1e-3);
    }
}
