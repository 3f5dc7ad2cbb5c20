//! Kinematics and dynamics algorithms: FK, Jacobians, RNEA, CRBA, G, C q̇, Cᵀ q̇, forward dynamics.
//!
//! All recursions run in Plücker coordinates of the base frame (see [`crate::spatial`]): the joint
//! motion subspace of revolute joint `i` with unit axis `zᵢ` through the point `pᵢ` is
//! `Sᵢ = [zᵢ; pᵢ × zᵢ]`, its rate `Ṡᵢ = vᵢ ×ₘ Sᵢ`, and every per-call function works on the
//! fixed-size arrays of [`Data`] without allocating.

use nalgebra::{Cholesky, Isometry3, Matrix3, Rotation3, SMatrix, SVector, Translation3, Vector3};

use crate::model::{FrameId, Model};
use crate::spatial::{SpatialInertia, Vec6, ang, axis_angle, cross_force, cross_motion, join, lin};

/// Scratch space and cached kinematics for one [`Model`]; create with [`Model::new_data`].
///
/// Fixed-size arrays only: creating one does not allocate on the heap, and no algorithm
/// allocates. The kinematic cache holds the configuration of the last
/// [`Model::update_kinematics`] (also run by every dynamics call).
#[derive(Debug, Clone)]
pub struct Data<const N: usize> {
    /// Configuration of the cached kinematics (`kin_valid`).
    q: SVector<f64, N>,
    /// Model whose kinematics are cached (0: none).
    model_id: u64,
    kin_valid: bool,
    /// `inertia` matches `q` (computed on demand by the dynamics functions).
    inertia_valid: bool,
    /// Body orientations and origins in the base frame.
    rot: [Matrix3<f64>; N],
    pos: [Vector3<f64>; N],
    /// Joint subspaces `[z; p × z]`, base frame.
    s: [Vec6; N],
    /// Body spatial inertias about the base origin.
    inertia: [SpatialInertia; N],
    /// Recursion scratch: velocities, accelerations, forces, composite inertias.
    v: [Vec6; N],
    a: [Vec6; N],
    f: [Vec6; N],
    composite: [SpatialInertia; N],
}

/// An external wrench on a frame, for [`Model::rnea_with_wrenches`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExternalWrench {
    /// Frame (body) the wrench acts on.
    pub frame: FrameId,
    /// `[m; f]` the environment applies to the body, base-frame axes, moment about the frame
    /// origin.
    pub wrench: Vec6,
}

impl<const N: usize> Model<N> {
    /// Scratch space for this model's algorithms (no heap allocation).
    pub fn new_data(&self) -> Data<N> {
        Data {
            q: SVector::from_element(f64::NAN),
            model_id: 0,
            kin_valid: false,
            inertia_valid: false,
            rot: [Matrix3::identity(); N],
            pos: [Vector3::zeros(); N],
            s: [Vec6::zeros(); N],
            inertia: [SpatialInertia::ZERO; N],
            v: [Vec6::zeros(); N],
            a: [Vec6::zeros(); N],
            f: [Vec6::zeros(); N],
            composite: [SpatialInertia::ZERO; N],
        }
    }

    /// Forward kinematics of every body for `q`; must be called before [`Model::frame_pose`],
    /// [`Model::frame_jacobian`], [`Model::point_jacobian`], [`Model::frame_velocity`] and
    /// [`Model::frame_acceleration`]. A no-op when `q` equals the cached configuration of this
    /// model (a `Data` last used with another model is recomputed). The dynamics functions call
    /// it themselves.
    pub fn update_kinematics(&self, data: &mut Data<N>, q: &SVector<f64, N>) {
        // NaN never compares equal, so a NaN configuration is recomputed every time.
        if data.kin_valid && data.model_id == self.id && data.q == *q {
            return;
        }
        for i in 0..N {
            let (pr, pp) = match self.parent[i] {
                Some(p) => (data.rot[p], data.pos[p]),
                None => (Matrix3::identity(), Vector3::zeros()),
            };
            let jr = pr * self.tree_rot[i];
            let r = jr * axis_angle(&self.axis[i], q[i]);
            let p = pp + pr * self.tree_pos[i];
            let z = jr * self.axis[i];
            data.rot[i] = r;
            data.pos[i] = p;
            data.s[i] = join(&z, &p.cross(&z));
        }
        data.q = *q;
        data.model_id = self.id;
        data.kin_valid = true;
        data.inertia_valid = false;
    }

    /// Kinematics for `q` plus the body inertias in the base frame (what the dynamics need).
    fn update_dynamics(&self, data: &mut Data<N>, q: &SVector<f64, N>) {
        self.update_kinematics(data, q);
        if data.inertia_valid {
            return;
        }
        for i in 0..N {
            let r = data.rot[i];
            let com = data.pos[i] + r * self.body_com[i];
            let ic = r * self.body_inertia[i] * r.transpose();
            data.inertia[i] = SpatialInertia::from_com(self.body_mass[i], &com, &ic);
        }
        data.inertia_valid = true;
    }

    #[inline]
    fn frame_rot_pos(&self, data: &Data<N>, frame: FrameId) -> (Matrix3<f64>, Vector3<f64>) {
        let f = &self.frames[frame.0];
        match f.body {
            Some(b) => (data.rot[b] * f.rot, data.pos[b] + data.rot[b] * f.pos),
            None => (f.rot, f.pos),
        }
    }

    /// Pose of a frame in the base frame (after [`Model::update_kinematics`]).
    pub fn frame_pose(&self, data: &Data<N>, frame: FrameId) -> Isometry3<f64> {
        let (r, p) = self.frame_rot_pos(data, frame);
        Isometry3::from_parts(
            Translation3::from(p),
            Rotation3::from_matrix_unchecked(r).into(),
        )
    }

    /// Orientation (rotation matrix) and origin of a frame in the base frame; the same as
    /// [`Model::frame_pose`] without the conversion to a quaternion.
    pub fn frame_rotation_translation(
        &self,
        data: &Data<N>,
        frame: FrameId,
    ) -> (Matrix3<f64>, Vector3<f64>) {
        self.frame_rot_pos(data, frame)
    }

    /// Geometric Jacobian of a frame: rows `[angular; linear]`, base-frame axes, linear part the
    /// velocity of the frame origin; columns of joints that do not move the frame are zero.
    /// Used for eq. (2) `τ_ext = −J_cᵀ W_c`.
    pub fn frame_jacobian(&self, data: &Data<N>, frame: FrameId, out: &mut SMatrix<f64, 6, N>) {
        let (_, p) = self.frame_rot_pos(data, frame);
        self.jacobian_at(data, self.frames[frame.0].body, &p, out);
    }

    /// Geometric Jacobian of a point fixed on a frame, given in the frame's coordinates: rows
    /// `[angular; linear]`, base-frame axes, linear part the velocity of that point (for forces
    /// applied at points on links).
    pub fn point_jacobian(
        &self,
        data: &Data<N>,
        frame: FrameId,
        point: &Vector3<f64>,
        out: &mut SMatrix<f64, 6, N>,
    ) {
        let (r, p) = self.frame_rot_pos(data, frame);
        self.jacobian_at(data, self.frames[frame.0].body, &(p + r * point), out);
    }

    fn jacobian_at(
        &self,
        data: &Data<N>,
        body: Option<usize>,
        p: &Vector3<f64>,
        out: &mut SMatrix<f64, 6, N>,
    ) {
        out.fill(0.0);
        let mut b = body;
        while let Some(i) = b {
            // Column: [z; z × (p − pᵢ)] = [z; v_o + z × p] with v_o = pᵢ × z.
            let s = &data.s[i];
            let z = ang(s);
            let v = lin(s) + z.cross(p);
            out.fixed_view_mut::<6, 1>(0, i).copy_from(&join(&z, &v));
            b = self.parent[i];
        }
    }

    /// Twist `[ω; v]` of a frame in base-frame axes, `v` the velocity of the frame origin, for
    /// (q, q̇) after [`Model::update_kinematics`] with that q. Equals `J(q) q̇`.
    pub fn frame_velocity(&self, data: &Data<N>, frame: FrameId, qd: &SVector<f64, N>) -> Vec6 {
        let (_, p) = self.frame_rot_pos(data, frame);
        let mut v = Vec6::zeros();
        let mut b = self.frames[frame.0].body;
        while let Some(i) = b {
            v += data.s[i] * qd[i];
            b = self.parent[i];
        }
        // Spatial velocity (velocity at the base origin) to the velocity of the frame origin.
        let w = ang(&v);
        join(&w, &(lin(&v) + w.cross(&p)))
    }

    /// Classical acceleration `[α; a]` of a frame in base-frame axes, `a` the acceleration of the
    /// frame origin, for (q, q̇, q̈) after [`Model::update_kinematics`] with that q. Equals
    /// `J q̈ + J̇ q̇` (e.g. for the inertial load of the pad on an F/T sensor in motion).
    pub fn frame_acceleration(
        &self,
        data: &Data<N>,
        frame: FrameId,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
    ) -> Vec6 {
        let (_, p) = self.frame_rot_pos(data, frame);
        let body = self.frames[frame.0].body;
        // Spatial velocity of the body.
        let mut v = Vec6::zeros();
        let mut b = body;
        while let Some(i) = b {
            v += data.s[i] * qd[i];
            b = self.parent[i];
        }
        // Spatial acceleration Σ (Sₖ q̈ₖ + Ṡₖ q̇ₖ), Ṡₖ = v_parent(k) ×ₘ Sₖ; walking from the leaf,
        // v_parent(k) = v − (sum of Sₘ q̇ₘ over k and the joints below it on the chain).
        let mut acc = Vec6::zeros();
        let mut below = Vec6::zeros();
        let mut b = body;
        while let Some(i) = b {
            let sqd = data.s[i] * qd[i];
            below += sqd;
            acc += data.s[i] * qdd[i] + cross_motion(&(v - below), &sqd);
            b = self.parent[i];
        }
        // Spatial to classical at the frame origin: a_p = a_o + α × p + ω × v_p.
        let (w, alpha) = (ang(&v), ang(&acc));
        let v_p = lin(&v) + w.cross(&p);
        join(&alpha, &(lin(&acc) + alpha.cross(&p) + w.cross(&v_p)))
    }

    /// Forward pass of the RNEA: body velocities and accelerations, body forces (without
    /// external wrenches). `base_acc` is the base acceleration, `[0; −g]` to include gravity.
    fn rnea_forward(
        &self,
        data: &mut Data<N>,
        qd: &SVector<f64, N>,
        qdd: Option<&SVector<f64, N>>,
        base_acc: &Vec6,
    ) {
        for i in 0..N {
            let (vp, ap) = match self.parent[i] {
                Some(p) => (data.v[p], data.a[p]),
                None => (Vec6::zeros(), *base_acc),
            };
            let vj = data.s[i] * qd[i];
            let v = vp + vj;
            let mut a = ap + cross_motion(&v, &vj);
            if let Some(qdd) = qdd {
                a += data.s[i] * qdd[i];
            }
            let inertia = &data.inertia[i];
            data.f[i] = inertia.mul(&a) + cross_force(&v, &inertia.mul(&v));
            data.v[i] = v;
            data.a[i] = a;
        }
    }

    /// Backward pass of the RNEA: accumulate body forces to the root, project on the joints.
    fn rnea_backward(&self, data: &mut Data<N>) -> SVector<f64, N> {
        let mut tau = SVector::<f64, N>::zeros();
        for i in (0..N).rev() {
            tau[i] = data.s[i].dot(&data.f[i]);
            if let Some(p) = self.parent[i] {
                let fi = data.f[i];
                data.f[p] += fi;
            }
        }
        tau
    }

    fn gravity_acc(&self) -> Vec6 {
        join(&Vector3::zeros(), &(-self.gravity))
    }

    /// Inverse dynamics (recursive Newton–Euler): `τ = M(q) q̈ + C(q, q̇) q̇ + G(q)`, the joint
    /// torques of eq. (1) without friction and external torques.
    pub fn rnea(
        &self,
        data: &mut Data<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        self.update_dynamics(data, q);
        self.rnea_forward(data, qd, Some(qdd), &self.gravity_acc());
        self.rnea_backward(data)
    }

    /// Inverse dynamics with external wrenches acting on bodies: the torques the joints must
    /// produce so that the robot moves with q̈ while the environment applies `wrenches`,
    /// i.e. `M q̈ + C q̇ + G − Σ Jₖᵀ Wₖ` (eq. (1) with `τ_ext = Σ Jₖᵀ Wₖ`).
    pub fn rnea_with_wrenches(
        &self,
        data: &mut Data<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
        wrenches: &[ExternalWrench],
    ) -> SVector<f64, N> {
        self.update_dynamics(data, q);
        self.rnea_forward(data, qd, Some(qdd), &self.gravity_acc());
        for w in wrenches {
            let Some(b) = self.frames[w.frame.0].body else {
                continue; // acts on the fixed base: no joint torque
            };
            let (_, p) = self.frame_rot_pos(data, w.frame);
            let (n, f) = (ang(&w.wrench), lin(&w.wrench));
            // Moment about the base origin.
            data.f[b] -= join(&(n + p.cross(&f)), &f);
        }
        self.rnea_backward(data)
    }

    /// Gravity torques `G(q)` of eq. (1), `∂V/∂q` with `V` the potential energy.
    pub fn gravity_torque(&self, data: &mut Data<N>, q: &SVector<f64, N>) -> SVector<f64, N> {
        self.update_dynamics(data, q);
        // Composite mass and first moment of each subtree; the gravity wrench on it about the
        // base origin is [h × g; m g].
        for i in 0..N {
            data.composite[i] = data.inertia[i];
        }
        let mut tau = SVector::<f64, N>::zeros();
        for i in (0..N).rev() {
            let c = data.composite[i];
            let w = join(&c.h.cross(&self.gravity), &(self.gravity * c.m));
            tau[i] = -data.s[i].dot(&w);
            if let Some(p) = self.parent[i] {
                data.composite[p].add(&c);
            }
        }
        tau
    }

    /// Joint-space inertia matrix `M(q)` of eq. (1) by the composite-rigid-body algorithm.
    pub fn mass_matrix(
        &self,
        data: &mut Data<N>,
        q: &SVector<f64, N>,
        out: &mut SMatrix<f64, N, N>,
    ) {
        self.update_dynamics(data, q);
        Self::crba(&self.parent, data, out);
    }

    fn crba(parent: &[Option<usize>; N], data: &mut Data<N>, out: &mut SMatrix<f64, N, N>) {
        out.fill(0.0);
        for i in 0..N {
            data.composite[i] = data.inertia[i];
        }
        for i in (0..N).rev() {
            if let Some(p) = parent[i] {
                let c = data.composite[i];
                data.composite[p].add(&c);
            }
        }
        for j in (0..N).rev() {
            let f = data.composite[j].mul(&data.s[j]);
            out[(j, j)] = data.s[j].dot(&f);
            let mut k = parent[j];
            while let Some(i) = k {
                let mij = data.s[i].dot(&f);
                out[(i, j)] = mij;
                out[(j, i)] = mij;
                k = parent[i];
            }
        }
    }

    /// Coriolis and centrifugal torques `C(q, q̇) q̇` of eq. (1) (RNEA with q̈ = 0, no gravity).
    /// This vector does not depend on how `C` is factored.
    pub fn coriolis(
        &self,
        data: &mut Data<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        self.update_dynamics(data, q);
        self.rnea_forward(data, qd, None, &Vec6::zeros());
        self.rnea_backward(data)
    }

    /// `Cᵀ(q, q̇) q̇` for the momentum observer, eq. (12), exact and O(N).
    ///
    /// For every factorization `C` with `Ṁ = C + Cᵀ` (equivalently `Ṁ − 2C` skew-symmetric,
    /// e.g. the Christoffel-symbol `C`, or the spatial `C` of Echeandia & Wensing which
    /// Pinocchio's `computeCoriolisMatrix` builds) the product is the same vector,
    /// `Cᵀq̇ = Ṁq̇ − Cq̇ = ∂T/∂q` with `T = ½ q̇ᵀ M q̇` the kinetic energy. It is computed as
    /// `(Cᵀq̇)ⱼ = Ṡⱼ · Hⱼ` with `Ṡⱼ = vⱼ ×ₘ Sⱼ` and `Hⱼ` the spatial momentum of the subtree
    /// below joint `j`: rotating joint `j` by δ moves that subtree, whose kinetic energy then
    /// changes at the rate `(v_parent(j) ×ₘ Sⱼ) · Hⱼ`.
    pub fn coriolis_transpose_qd(
        &self,
        data: &mut Data<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        self.update_dynamics(data, q);
        for i in 0..N {
            let vp = match self.parent[i] {
                Some(p) => data.v[p],
                None => Vec6::zeros(),
            };
            let v = vp + data.s[i] * qd[i];
            data.v[i] = v;
            data.f[i] = data.inertia[i].mul(&v); // momentum, accumulated backwards below
        }
        let mut out = SVector::<f64, N>::zeros();
        for i in (0..N).rev() {
            out[i] = cross_motion(&data.v[i], &data.s[i]).dot(&data.f[i]);
            if let Some(p) = self.parent[i] {
                let h = data.f[i];
                data.f[p] += h;
            }
        }
        out
    }

    /// Forward dynamics of eq. (1): `q̈ = M⁻¹(τ − C q̇ − G)` (CRBA, RNEA bias, Cholesky in
    /// `data`). `tau` is the total joint torque (motor + external + friction, as the caller
    /// models them). If `M` is not positive definite (only for non-finite input) the result is
    /// all NaN.
    pub fn forward_dynamics(
        &self,
        data: &mut Data<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        tau: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        self.update_dynamics(data, q);
        self.rnea_forward(data, qd, None, &self.gravity_acc());
        let bias = self.rnea_backward(data);
        let mut m = SMatrix::<f64, N, N>::zeros();
        Self::crba(&self.parent, data, &mut m);
        let mut x = tau - bias;
        match Cholesky::new(m) {
            Some(ch) => {
                ch.solve_mut(&mut x);
                x
            }
            None => SVector::from_element(f64::NAN),
        }
    }

    /// Kinetic energy `T = ½ q̇ᵀ M(q) q̇`, J.
    pub fn kinetic_energy(
        &self,
        data: &mut Data<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> f64 {
        self.update_dynamics(data, q);
        let mut t = 0.0;
        for i in 0..N {
            let vp = match self.parent[i] {
                Some(p) => data.v[p],
                None => Vec6::zeros(),
            };
            let v = vp + data.s[i] * qd[i];
            data.v[i] = v;
            t += 0.5 * v.dot(&data.inertia[i].mul(&v));
        }
        t
    }

    /// Potential energy of the moving bodies in the gravity field, `V = −Σ mₖ gᵀ cₖ`, J
    /// (zero level at the base origin). `G(q) = ∂V/∂q`.
    pub fn potential_energy(&self, data: &mut Data<N>, q: &SVector<f64, N>) -> f64 {
        self.update_dynamics(data, q);
        -(0..N)
            .map(|i| self.gravity.dot(&data.inertia[i].h))
            .sum::<f64>()
    }
}
