//! Spatial-algebra helpers (Featherstone's notation) in Plücker coordinates of the base frame.
//!
//! Motion vectors are `[ω; v]` where `v` is the velocity of the point of the body that is at the
//! base-frame origin; force vectors are `[n; f]` with `n` the moment about the base-frame origin.
//! Working in one fixed frame makes joint subspaces, Jacobian columns and composite inertias
//! plain sums, without frame-to-frame transforms in the recursions.

use nalgebra::{Matrix3, Vector3, Vector6};

/// 6-vector `[angular; linear]`.
pub type Vec6 = Vector6<f64>;

#[inline]
pub(crate) fn ang(v: &Vec6) -> Vector3<f64> {
    Vector3::new(v[0], v[1], v[2])
}

#[inline]
pub(crate) fn lin(v: &Vec6) -> Vector3<f64> {
    Vector3::new(v[3], v[4], v[5])
}

#[inline]
pub(crate) fn join(a: &Vector3<f64>, l: &Vector3<f64>) -> Vec6 {
    Vec6::new(a.x, a.y, a.z, l.x, l.y, l.z)
}

/// Motion cross product `v ×ₘ m`.
#[inline]
pub(crate) fn cross_motion(v: &Vec6, m: &Vec6) -> Vec6 {
    let (w, vo) = (ang(v), lin(v));
    let (mw, mv) = (ang(m), lin(m));
    join(&w.cross(&mw), &(w.cross(&mv) + vo.cross(&mw)))
}

/// Force cross product `v ×* f`.
#[inline]
pub(crate) fn cross_force(v: &Vec6, f: &Vec6) -> Vec6 {
    let (w, vo) = (ang(v), lin(v));
    let (n, fl) = (ang(f), lin(f));
    join(&(w.cross(&n) + vo.cross(&fl)), &w.cross(&fl))
}

/// `[c]×²` = c cᵀ − |c|² I.
#[inline]
pub(crate) fn skew_squared(c: &Vector3<f64>) -> Matrix3<f64> {
    c * c.transpose() - Matrix3::identity() * c.norm_squared()
}

/// Rigid-body (or composite) spatial inertia about the origin of the frame it is expressed in:
/// mass `m`, first moment `h = m c` and rotational inertia `i_o` about the origin.
/// As a 6×6 matrix (angular first): `[[i_o, [h]×], [−[h]×, m 1]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SpatialInertia {
    pub m: f64,
    pub h: Vector3<f64>,
    pub i_o: Matrix3<f64>,
}

impl SpatialInertia {
    pub const ZERO: Self = Self {
        m: 0.0,
        h: Vector3::new(0.0, 0.0, 0.0),
        i_o: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// From mass, centre of mass and inertia about the centre of mass (parallel-axis theorem).
    #[inline]
    pub fn from_com(m: f64, com: &Vector3<f64>, i_com: &Matrix3<f64>) -> Self {
        Self {
            m,
            h: com * m,
            i_o: i_com - skew_squared(com) * m,
        }
    }

    /// Back to (mass, centre of mass, inertia about the centre of mass). Zero mass gives a zero COM.
    pub fn to_com(self) -> (f64, Vector3<f64>, Matrix3<f64>) {
        if self.m <= 0.0 {
            return (0.0, Vector3::zeros(), self.i_o);
        }
        let c = self.h / self.m;
        (self.m, c, self.i_o + skew_squared(&c) * self.m)
    }

    /// Re-expressed in a frame whose pose relative to the current one is (`r`, `p`): the
    /// inertia given in frame B, returned in frame A where `x_A = r x_B + p`.
    pub fn transformed(self, r: &Matrix3<f64>, p: &Vector3<f64>) -> Self {
        let (m, c, ic) = self.to_com();
        Self::from_com(m, &(r * c + p), &(r * ic * r.transpose()))
    }

    /// `I v`: the momentum of a body moving with spatial velocity `v`.
    #[inline]
    pub fn mul(&self, v: &Vec6) -> Vec6 {
        let (w, vo) = (ang(v), lin(v));
        join(
            &(self.i_o * w + self.h.cross(&vo)),
            &(vo * self.m - self.h.cross(&w)),
        )
    }

    #[inline]
    pub fn add(&mut self, other: &Self) {
        self.m += other.m;
        self.h += other.h;
        self.i_o += other.i_o;
    }
}

/// Rotation matrix from URDF roll-pitch-yaw: `Rz(yaw) Ry(pitch) Rx(roll)`.
pub(crate) fn rpy_matrix(rpy: &[f64; 3]) -> Matrix3<f64> {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// Rotation by angle `q` about the unit axis `a` (Rodrigues).
#[inline]
pub(crate) fn axis_angle(a: &Vector3<f64>, q: f64) -> Matrix3<f64> {
    let (s, c) = q.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (a.x, a.y, a.z);
    Matrix3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpy_matches_nalgebra_euler_convention() {
        let rpy = [0.3, -0.7, 1.9];
        let ours = rpy_matrix(&rpy);
        let theirs = nalgebra::Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        assert!((ours - theirs.matrix()).norm() < 1e-14);
    }

    #[test]
    fn axis_angle_matches_nalgebra() {
        let a = Vector3::new(0.2, -0.5, 0.8).normalize();
        let ours = axis_angle(&a, 1.1);
        let theirs = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(a), 1.1);
        assert!((ours - theirs.matrix()).norm() < 1e-14);
    }

    #[test]
    fn spatial_inertia_momentum_matches_point_mass_physics() {
        // A point mass at c moving with [ω; v_o]: p = m (v_o + ω × c), L_o = c × p.
        let (m, c) = (2.0, Vector3::new(0.3, -0.1, 0.5));
        let si = SpatialInertia::from_com(m, &c, &Matrix3::zeros());
        let v = Vec6::new(0.4, -1.0, 0.2, 0.5, 0.7, -0.3);
        let p = (lin(&v) + ang(&v).cross(&c)) * m;
        let l = c.cross(&p);
        let h = si.mul(&v);
        assert!((ang(&h) - l).norm() < 1e-14 && (lin(&h) - p).norm() < 1e-14);
    }
}
