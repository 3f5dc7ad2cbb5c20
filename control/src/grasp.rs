//! Grasp maps of the two-contact clamp: G (eq. 3), Ē (eq. 4), Q (eq. 5) and the velocity map (eq. 6).
//!
//! Conventions (CONVENTIONS.md): wrenches are `[m; f]`, twists `[ω; v]`. The contact wrenches W_1, W_2
//! are the wrenches the pads apply to the object, in **base-frame axes, about the pad origins p_1, p_2**.
//!
//! * **Object frame Σa** (eq. 3): origin p_a = ½(p_1 + p_2), the midpoint of the pads; its *axes* for
//!   W_a, ẋ_a and the object admittance are the base axes (so K_a is diagonal in x forward, y left,
//!   z up and the weight is along −z). The orientation of x_a (used only for the rotation error of
//!   eq. (8)) is the left pad's rotation R_1: its x axis is the left pad normal, pointing into the object.
//! * **G** = [ᵃX₁*, ᵃX₂*] with ᵃXᵢ* = [[I, [p_i − p_a]×], [0, I]]: moves a wrench from p_i to p_a.
//! * **Ē** (eq. 4) expresses the internal wrench in Σ1 (axes R_1, origin p_1):
//!   Ē = ½ [R̄₁ᵀ, −R̄₁ᵀ ¹X₂*], R̄₁ = diag(R_1, R_1). This is the paper's Ē with the overall sign flipped,
//!   because our pad x axis points *into* the object (the paper's points out of it, hence its
//!   W_i,x ≤ 0): with ours, **W_r,x is the squeeze force, > 0 when both pads push**.
//! * **Q** = [G; Ē] is invertible for any two distinct contact points (Q W_c = 0 ⇒ W_1 = ¹X₂* W_2 and
//!   2 ᵃX₂* W_2 = 0 ⇒ W_c = 0); its conditioning degrades with the pad separation. `update` checks it.
//! * **Eq. (6)**: [ẋ_a; ẋ_r] = Q⁻ᵀ [ẋ_1; ẋ_2], equivalently [ẋ_1; ẋ_2] = Qᵀ [ẋ_a; ẋ_r]. From the
//!   structure of Q: ẋ_a is the object twist at p_a in base axes, and ẋ_r is the twist of pad 1 relative
//!   to pad 2 (pad 2's twist carried to p_1) in Σ1 axes — ẋ_r,x > 0 closes the pads. Power is preserved:
//!   W_aᵀẋ_a + W_rᵀẋ_r = W_cᵀẋ_c (virtual work).

use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, SMatrix, SVector, Vector3, Vector6};

use crate::config::GraspConfig;

/// 12-vector of stacked contact wrenches or twists.
pub type Vec12 = SVector<f64, 12>;

/// Skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Wrench transformation (eq. 3's ᵃXᵢ*) between two points in the same axes: moves a wrench `[m; f]`
/// acting about a point to a point `r` away from it, m' = m + r × f where `r = p_from − p_to`.
pub fn wrench_shift(r: &Vector3<f64>) -> Matrix6<f64> {
    let mut x = Matrix6::identity();
    x.fixed_view_mut::<3, 3>(0, 3).copy_from(&skew(r));
    x
}

/// Rotates both halves of a 6-vector: diag(R, R) v.
pub fn rotate6(r: &Matrix3<f64>, v: &Vector6<f64>) -> Vector6<f64> {
    let a = r * v.fixed_rows::<3>(0);
    let b = r * v.fixed_rows::<3>(3);
    Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

/// diag(R, R) as a 6×6 matrix.
pub fn block_rotation(r: &Matrix3<f64>) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(r);
    m
}

/// Result of a grasp check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GraspStatus {
    /// Q invertible and well conditioned, pads face each other at an accepted distance.
    #[default]
    Valid,
    /// Q could not be inverted (non-finite poses or coincident contacts).
    Singular,
    /// ‖Q‖_F ‖Q⁻¹‖_F above `grasp.max_condition`.
    IllConditioned,
    /// Pad separation outside `[grasp.min_separation, grasp.max_separation]`.
    BadSeparation,
    /// The pads do not face each other (normals misaligned, or pad 2 behind pad 1).
    NotFacing,
}

impl GraspStatus {
    /// True for [`GraspStatus::Valid`].
    pub fn is_valid(self) -> bool {
        self == Self::Valid
    }
}

/// The grasp maps for the current pad poses, rebuilt every cycle by [`GraspMaps::update`]. All fixed-size.
#[derive(Debug, Clone)]
pub struct GraspMaps {
    /// Grasp map G (eq. 3), 6×12.
    pub g: SMatrix<f64, 6, 12>,
    /// Internal map Ē (eq. 4), 6×12.
    pub e_bar: SMatrix<f64, 6, 12>,
    /// Q = [G; Ē] (eq. 5).
    pub q: SMatrix<f64, 12, 12>,
    /// Q⁻¹ (identity if Q is singular; check `status`).
    pub q_inv: SMatrix<f64, 12, 12>,
    /// Condition estimate ‖Q‖_F ‖Q⁻¹‖_F (∞ if singular).
    pub condition: f64,
    /// Validity of the last update.
    pub status: GraspStatus,
    /// Pad poses the maps were built from.
    pub pads: [Isometry3<f64>; 2],
    /// Object frame origin p_a (midpoint of the pads), base frame.
    pub p_a: Vector3<f64>,
}

impl Default for GraspMaps {
    fn default() -> Self {
        Self::new()
    }
}

impl GraspMaps {
    /// Maps for two pads 0.1 m apart facing each other along the base y axis (overwritten by `update`).
    pub fn new() -> Self {
        let mut m = Self {
            g: SMatrix::zeros(),
            e_bar: SMatrix::zeros(),
            q: SMatrix::identity(),
            q_inv: SMatrix::identity(),
            condition: 1.0,
            status: GraspStatus::Valid,
            pads: [Isometry3::identity(); 2],
            p_a: Vector3::zeros(),
        };
        let r1 = Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, -1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0,
        ));
        let r2 = Rotation3::from_matrix_unchecked(Matrix3::new(
            0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0,
        ));
        let p1 = Isometry3::from_parts(Vector3::new(0.4, 0.05, 0.2).into(), r1.into());
        let p2 = Isometry3::from_parts(Vector3::new(0.4, -0.05, 0.2).into(), r2.into());
        m.update(&p1, &p2, &GraspConfig::default());
        m
    }

    /// Rebuilds G, Ē, Q and Q⁻¹ (eq. 3–5) from the pad poses (base frame) and checks the grasp.
    pub fn update(
        &mut self,
        pad1: &Isometry3<f64>,
        pad2: &Isometry3<f64>,
        limits: &GraspConfig,
    ) -> GraspStatus {
        self.pads = [*pad1, *pad2];
        let p1 = pad1.translation.vector;
        let p2 = pad2.translation.vector;
        let r1 = pad1.rotation.to_rotation_matrix().into_inner();
        self.p_a = 0.5 * (p1 + p2);
        let x1a = wrench_shift(&(p1 - self.p_a));
        let x2a = wrench_shift(&(p2 - self.p_a));
        self.g.fixed_view_mut::<6, 6>(0, 0).copy_from(&x1a);
        self.g.fixed_view_mut::<6, 6>(0, 6).copy_from(&x2a);
        let r1t = block_rotation(&r1.transpose());
        let x21 = wrench_shift(&(p2 - p1));
        self.e_bar
            .fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&(0.5 * r1t));
        self.e_bar
            .fixed_view_mut::<6, 6>(0, 6)
            .copy_from(&(-0.5 * (r1t * x21)));
        self.q.fixed_view_mut::<6, 12>(0, 0).copy_from(&self.g);
        self.q.fixed_view_mut::<6, 12>(6, 0).copy_from(&self.e_bar);

        let finite = self.q.iter().all(|v| v.is_finite());
        let inv = if finite { self.q.try_inverse() } else { None };
        self.status = match inv {
            Some(inv) if inv.iter().all(|v| v.is_finite()) => {
                self.q_inv = inv;
                self.condition = self.q.norm() * inv.norm();
                GraspStatus::Valid
            }
            _ => {
                self.q_inv = SMatrix::identity();
                self.condition = f64::INFINITY;
                GraspStatus::Singular
            }
        };
        if self.status.is_valid() {
            let d = p2 - p1;
            let sep = d.norm();
            let x1 = r1.column(0).into_owned();
            let x2 = pad2.rotation * Vector3::x();
            let cos_max = limits.max_misalignment_deg.to_radians().cos();
            self.status = if self.condition > limits.max_condition {
                GraspStatus::IllConditioned
            } else if !(limits.min_separation..=limits.max_separation).contains(&sep) {
                GraspStatus::BadSeparation
            } else if -x1.dot(&x2) < cos_max || d.dot(&x1) < cos_max * sep {
                GraspStatus::NotFacing
            } else {
                GraspStatus::Valid
            };
        }
        self.status
    }

    /// Eq. (5): [W_a; W_r] = Q W_c. `w_c` stacks W_1, W_2 (base axes, about p_1, p_2).
    pub fn split_wrench(&self, w_c: &Vec12) -> (Vector6<f64>, Vector6<f64>) {
        let s = self.q * w_c;
        (
            s.fixed_rows::<6>(0).into_owned(),
            s.fixed_rows::<6>(6).into_owned(),
        )
    }

    /// Inverse of eq. (5): W_c = Q⁻¹ [W_a; W_r].
    pub fn contact_wrenches(&self, w_a: &Vector6<f64>, w_r: &Vector6<f64>) -> Vec12 {
        let mut s = Vec12::zeros();
        s.fixed_rows_mut::<6>(0).copy_from(w_a);
        s.fixed_rows_mut::<6>(6).copy_from(w_r);
        self.q_inv * s
    }

    /// Eq. (6): [ẋ_a; ẋ_r] = Q⁻ᵀ [ẋ_1; ẋ_2] from the stacked pad twists (base axes, at p_1, p_2).
    pub fn split_twist(&self, xd_c: &Vec12) -> (Vector6<f64>, Vector6<f64>) {
        let s = self.q_inv.tr_mul(xd_c);
        (
            s.fixed_rows::<6>(0).into_owned(),
            s.fixed_rows::<6>(6).into_owned(),
        )
    }

    /// Inverse of eq. (6), as used by eq. (14): ẋ_cmd = Qᵀ [ẋ_a,c; ẋ_r,c].
    pub fn contact_twists(&self, xd_a: &Vector6<f64>, xd_r: &Vector6<f64>) -> Vec12 {
        let mut s = Vec12::zeros();
        s.fixed_rows_mut::<6>(0).copy_from(xd_a);
        s.fixed_rows_mut::<6>(6).copy_from(xd_r);
        self.q.tr_mul(&s)
    }

    /// Object pose x_a: origin at the pad midpoint, rotation of the left pad (see module docs).
    pub fn object_pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(self.p_a.into(), self.pads[0].rotation)
    }

    /// Rotation matrix of pad `i` (0 = left, 1 = right).
    pub fn pad_rotation(&self, i: usize) -> Matrix3<f64> {
        self.pads[i.min(1)]
            .rotation
            .to_rotation_matrix()
            .into_inner()
    }
}

/// Converts a wrench given in pad axes (as `ft_sensor` delivers W_i) to base axes, about the same origin.
pub fn pad_to_base(pad: &Isometry3<f64>, w_local: &Vector6<f64>) -> Vector6<f64> {
    rotate6(pad.rotation.to_rotation_matrix().matrix(), w_local)
}

/// Converts a wrench given in base axes to pad axes, about the same origin.
pub fn base_to_pad(pad: &Isometry3<f64>, w_base: &Vector6<f64>) -> Vector6<f64> {
    rotate6(
        &pad.rotation.to_rotation_matrix().matrix().transpose(),
        w_base,
    )
}
