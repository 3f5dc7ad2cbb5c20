//! Pad–box contact patches and the table that supports the box: penalty normal forces and stick–slip
//! Coulomb friction at discrete points.
//!
//! Each contact point carries a tangential spring anchored on the other body. While the spring force
//! stays inside the friction cone (|f_t| ≤ μ f_n) the point sticks; beyond it the force is capped at μ f_n and
//! the anchor slides so the spring holds exactly that force. With several points per patch, torsional
//! friction and the centre-of-pressure limit (tipping about a pad edge) emerge from the point forces.

use nalgebra::{Isometry3, Vector3, Vector6};

use super::rigid_box::RigidBox;
use crate::error::{EmulatorError, Result, non_negative, positive};

/// Largest supported grid side (points per patch = side²).
pub const MAX_GRID: usize = 5;
const MAX_POINTS: usize = MAX_GRID * MAX_GRID;

/// Parameters of one pad's contact patch. Stiffness and damping are totals for the whole patch (divided
/// evenly over the points).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactParams {
    /// Normal stiffness of the whole patch (N/m). Default 1.5e5: a 50 N squeeze penetrates 0.33 mm.
    pub normal_stiffness: f64,
    /// Normal damping of the whole patch (N·s/m). Default 600 (damping ratio ≈ 1.2 against the 0.4 kg box
    /// alone, ≈ 0.4 for its rocking on the pad).
    pub normal_damping: f64,
    /// Tangential (stick) stiffness of the whole patch (N/m). Default 1.0e5.
    pub tangential_stiffness: f64,
    /// Tangential damping of the whole patch (N·s/m). Default 300.
    pub tangential_damping: f64,
    /// Coulomb friction coefficient μ between pad and box. Default 0.2 (the paper's true value).
    pub mu: f64,
    /// Torsional friction λ (m): under pure torsion the patch holds |m_x| ≤ λ f_n. The point grid alone gives
    /// μ·r̄ (r̄ = mean distance of the points from the patch centre); the remainder λ − μ·r̄ is a torsional
    /// stick–slip element at the patch centre (the pad's elastomer). Default 0.0133 (the paper's true value).
    pub torsion_lambda: f64,
    /// Points per side of the square grid (2..=5). Default 3 (3 × 3 points).
    pub grid: usize,
    /// Pad contact face size δy × δz (m), points span it edge to edge. Default 0.045 × 0.045.
    pub pad_size: [f64; 2],
}

impl Default for ContactParams {
    fn default() -> Self {
        Self {
            normal_stiffness: 1.5e5,
            normal_damping: 600.0,
            tangential_stiffness: 1.0e5,
            tangential_damping: 300.0,
            mu: 0.2,
            torsion_lambda: 0.0133,
            grid: 3,
            pad_size: [0.045, 0.045],
        }
    }
}

impl ContactParams {
    /// Validates the parameters.
    pub fn validate(&self) -> Result<()> {
        positive("contact.normal_stiffness", self.normal_stiffness)?;
        non_negative("contact.normal_damping", self.normal_damping)?;
        positive("contact.tangential_stiffness", self.tangential_stiffness)?;
        non_negative("contact.tangential_damping", self.tangential_damping)?;
        non_negative("contact.mu", self.mu)?;
        non_negative("contact.torsion_lambda", self.torsion_lambda)?;
        positive("contact.pad_size.y", self.pad_size[0])?;
        positive("contact.pad_size.z", self.pad_size[1])?;
        if !(2..=MAX_GRID).contains(&self.grid) {
            return Err(EmulatorError::InvalidParameter {
                name: "contact.grid".into(),
                value: self.grid as f64,
                reason: "must be 2..=5",
            });
        }
        Ok(())
    }
}

/// Per-point gains derived from totals.
#[derive(Debug, Clone, Copy)]
struct PointGains {
    kn: f64,
    cn: f64,
    kt: f64,
    ct: f64,
    mu: f64,
}

/// Result of one frictional point contact.
#[derive(Debug, Clone, Copy)]
struct PointForce {
    /// Force on body A (the point's body), base frame.
    on_a: Vector3<f64>,
    /// Normal force magnitude (N).
    normal: f64,
    /// Distance the anchor slid (m).
    slip: f64,
}

/// Penalty normal force plus stick–slip tangential spring between a point on body A and body B.
///
/// `n` is B's outward surface normal (towards A), `pen` > 0 the penetration depth, `v_rel` the velocity of
/// the A point relative to the B material point, `anchor` the B-fixed anchor (all in one frame; updated
/// when the point slides).
fn frictional_point(
    p: &Vector3<f64>,
    anchor: &mut Vector3<f64>,
    n: &Vector3<f64>,
    pen: f64,
    v_rel: &Vector3<f64>,
    g: &PointGains,
) -> PointForce {
    let pen_rate = -v_rel.dot(n);
    let fn_ = (g.kn * pen + g.cn * pen_rate).max(0.0);
    let u = p - *anchor;
    let u_t = u - n * u.dot(n);
    let v_t = v_rel - n * v_rel.dot(n);
    // tangential force on B: the spring drags B's anchor towards the A point
    let mut f_t_b = u_t * g.kt + v_t * g.ct;
    let limit = g.mu * fn_;
    let mag = f_t_b.norm();
    let mut slip = 0.0;
    if mag > limit {
        f_t_b *= if mag > 0.0 { limit / mag } else { 0.0 };
        // slide the anchor so the spring alone carries the capped force
        let new_anchor = p - n * u.dot(n) - f_t_b / g.kt;
        slip = (new_anchor - *anchor).norm();
        *anchor = new_anchor;
    }
    PointForce {
        on_a: n * fn_ - f_t_b,
        normal: fn_,
        slip,
    }
}

/// Output of one patch evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchOutput {
    /// Wrench `[m; f]` the box exerts on the pad, base frame, about the pad origin.
    pub on_pad: Vector6<f64>,
    /// Total normal force (N).
    pub normal_force: f64,
    /// Number of grid points in contact.
    pub active_points: usize,
}

impl Default for PatchOutput {
    fn default() -> Self {
        Self {
            on_pad: Vector6::zeros(),
            normal_force: 0.0,
            active_points: 0,
        }
    }
}

/// One pad's contact patch against the box.
#[derive(Debug, Clone)]
pub struct PadContact {
    gains: PointGains,
    n_points: usize,
    points: [Vector3<f64>; MAX_POINTS],
    /// anchors in box coordinates
    anchors: [Option<Vector3<f64>>; MAX_POINTS],
    face: Option<(usize, f64)>,
    torsion_extra: f64,
    kr: f64,
    cr: f64,
    torsion_anchor: Option<Vector3<f64>>,
    slip_distance: f64,
    slip_angle: f64,
    enabled: bool,
}

impl PadContact {
    /// Builds the patch: a grid × grid array of points on the pad face (pad frame x = 0), edge to edge.
    pub fn new(params: &ContactParams) -> Result<Self> {
        params.validate()?;
        let n = params.grid;
        let np = (n * n) as f64;
        let mut points = [Vector3::zeros(); MAX_POINTS];
        let mut r_sum = 0.0;
        let mut r2_sum = 0.0;
        for i in 0..n {
            for j in 0..n {
                let y = params.pad_size[0] * (i as f64 / (n - 1) as f64 - 0.5);
                let z = params.pad_size[1] * (j as f64 / (n - 1) as f64 - 0.5);
                points[i * n + j] = Vector3::new(0.0, y, z);
                r_sum += (y * y + z * z).sqrt();
                r2_sum += y * y + z * z;
            }
        }
        let r_mean = r_sum / np;
        let kt = params.tangential_stiffness / np;
        let ct = params.tangential_damping / np;
        Ok(Self {
            gains: PointGains {
                kn: params.normal_stiffness / np,
                cn: params.normal_damping / np,
                kt,
                ct,
                mu: params.mu,
            },
            n_points: n * n,
            points,
            anchors: [None; MAX_POINTS],
            face: None,
            torsion_extra: (params.torsion_lambda - params.mu * r_mean).max(0.0),
            kr: kt * r2_sum,
            cr: ct * r2_sum,
            torsion_anchor: None,
            slip_distance: 0.0,
            slip_angle: 0.0,
            enabled: true,
        })
    }

    /// Torsional capacity per newton of normal force of the extra centre element (m).
    pub fn torsion_extra_lambda(&self) -> f64 {
        self.torsion_extra
    }

    /// Accumulated sliding distance of the box relative to this pad (m): mean anchor travel of the points
    /// in contact, summed over substeps.
    pub fn slip_distance(&self) -> f64 {
        self.slip_distance
    }

    /// Accumulated relative rotation slip about the pad normal (rad), from the torsional element.
    pub fn slip_angle(&self) -> f64 {
        self.slip_angle
    }

    /// Enables or disables the contact (a disabled pad never touches the box).
    pub fn set_enabled(&mut self, on: bool) {
        self.enabled = on;
        if !on {
            self.reset();
        }
    }

    fn reset(&mut self) {
        self.anchors = [None; MAX_POINTS];
        self.torsion_anchor = None;
        self.face = None;
    }

    /// Evaluates the patch for the pad at `pad` (pose in base frame) moving with `pad_twist` (`[ω; v]`, base
    /// frame, at the pad origin), applies the forces to `body` and returns the wrench on the pad.
    pub fn evaluate(
        &mut self,
        pad: &Isometry3<f64>,
        pad_twist: &Vector6<f64>,
        body: &mut RigidBox,
    ) -> PatchOutput {
        let mut out = PatchOutput::default();
        if !self.enabled {
            return out;
        }
        let box_pose = body.pose();
        let half = body.half_extents();
        let o_pad = pad.translation.vector;
        let w_pad = Vector3::new(pad_twist[0], pad_twist[1], pad_twist[2]);
        let v_pad = Vector3::new(pad_twist[3], pad_twist[4], pad_twist[5]);
        let n_pad_w = pad.rotation * Vector3::x();
        let n_pad_b = box_pose.rotation.inverse_transform_vector(&n_pad_w);
        let k = n_pad_b.iamax();
        let s = -n_pad_b[k].signum();
        if self.face != Some((k, s)) {
            self.reset();
            self.face = Some((k, s));
        }
        let mut n_b = Vector3::zeros();
        n_b[k] = s;
        // everything per point in box coordinates (one rotation per patch, not per point)
        let r_b = box_pose.rotation.to_rotation_matrix();
        let r_bt = r_b.transpose();
        let r_pb = r_bt * pad.rotation.to_rotation_matrix();
        let o_pb = r_bt * (o_pad - box_pose.translation.vector);
        let w_pb = r_bt * w_pad;
        let v_pb = r_bt * v_pad;
        let c_b = body.com_local();
        let w_bb = r_bt * body.angular_velocity();
        let v_cb = r_bt * body.com_velocity();
        let mut f_box = Vector3::zeros();
        let mut t_box = Vector3::zeros();
        let mut m_pad = Vector3::zeros();
        let mut f_pad = Vector3::zeros();
        let mut slip_sum = 0.0;
        for i in 0..self.n_points {
            let p_b = r_pb * self.points[i] + o_pb;
            let pen = half[k] - s * p_b[k];
            let inside_face = (0..3).all(|j| j == k || p_b[j].abs() <= half[j]);
            if pen <= 0.0 || pen > half[k] || !inside_face {
                self.anchors[i] = None;
                continue;
            }
            let anchor_b = self.anchors[i].get_or_insert_with(|| {
                let mut a = p_b;
                a[k] = s * half[k];
                a
            });
            let v_pp = v_pb + w_pb.cross(&(p_b - o_pb));
            let v_rel = v_pp - (v_cb + w_bb.cross(&(p_b - c_b)));
            let pf = frictional_point(&p_b, anchor_b, &n_b, pen, &v_rel, &self.gains);
            anchor_b[k] = s * half[k];
            // pf.on_a is the force on the pad point; the box gets the opposite
            f_box -= pf.on_a;
            t_box -= (p_b - c_b).cross(&pf.on_a);
            m_pad += (p_b - o_pb).cross(&pf.on_a);
            f_pad += pf.on_a;
            out.normal_force += pf.normal;
            out.active_points += 1;
            slip_sum += pf.slip;
        }
        body.apply_force_and_com_moment(&(r_b * f_box), &(r_b * t_box));
        let (m, f) = (r_b * m_pad, r_b * f_pad);
        out.on_pad = Vector6::new(m.x, m.y, m.z, f.x, f.y, f.z);
        if out.active_points > 0 {
            self.slip_distance += slip_sum / out.active_points as f64;
            self.torsion(pad, &w_pad, &box_pose, &n_pad_w, body, &mut out);
        } else {
            self.torsion_anchor = None;
        }
        out
    }

    /// The centre torsional stick–slip element: a rotational spring about the pad normal between the pad's
    /// y axis and an anchor direction fixed in the box, capped at `torsion_extra · f_n`.
    fn torsion(
        &mut self,
        pad: &Isometry3<f64>,
        w_pad: &Vector3<f64>,
        box_pose: &Isometry3<f64>,
        axis: &Vector3<f64>,
        body: &mut RigidBox,
        out: &mut PatchOutput,
    ) {
        if self.torsion_extra <= 0.0 {
            return;
        }
        let y_pad = pad.rotation * Vector3::y();
        let anchor_b = *self
            .torsion_anchor
            .get_or_insert_with(|| box_pose.rotation.inverse_transform_vector(&y_pad));
        let a_w = box_pose.rotation * anchor_b;
        let a_t = a_w - axis * a_w.dot(axis);
        // angle from the box anchor to the pad axis, about the pad normal
        let theta = a_t.cross(&y_pad).dot(axis).atan2(a_t.dot(&y_pad));
        let w_rel = (w_pad - body.angular_velocity()).dot(axis);
        let mut tau_box = self.kr * theta + self.cr * w_rel;
        let limit = self.torsion_extra * out.normal_force;
        if tau_box.abs() > limit {
            tau_box = limit.copysign(tau_box);
            let theta_new = tau_box / self.kr;
            let rot = nalgebra::UnitQuaternion::from_scaled_axis(axis * (-theta_new));
            let new_anchor_w = rot * y_pad;
            self.slip_angle += (theta - theta_new).abs();
            self.torsion_anchor = Some(box_pose.rotation.inverse_transform_vector(&new_anchor_w));
        }
        body.apply_moment(&(axis * tau_box));
        let m = axis * (-tau_box);
        out.on_pad[0] += m.x;
        out.on_pad[1] += m.y;
        out.on_pad[2] += m.z;
    }
}

/// A horizontal table under the box (normal +z), touching the box at its eight corners with the same
/// penalty and stick–slip model. Removable by a scenario event.
#[derive(Debug, Clone)]
pub struct Support {
    height: f64,
    gains: PointGains,
    anchors: [Option<Vector3<f64>>; 8],
    present: bool,
}

/// Parameters of the table under the box.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupportParams {
    /// Normal stiffness per corner (N/m). Default 5e4.
    pub stiffness: f64,
    /// Normal damping per corner (N·s/m). Default 40.
    pub damping: f64,
    /// Tangential stiffness per corner (N/m). Default 3e4.
    pub tangential_stiffness: f64,
    /// Tangential damping per corner (N·s/m). Default 30.
    pub tangential_damping: f64,
    /// Friction coefficient box–table. Default 0.5.
    pub mu: f64,
}

impl Default for SupportParams {
    fn default() -> Self {
        Self {
            stiffness: 5e4,
            damping: 40.0,
            tangential_stiffness: 3e4,
            tangential_damping: 30.0,
            mu: 0.5,
        }
    }
}

impl Support {
    /// Creates a table whose top surface is at `height` (m, base frame z).
    pub fn new(params: &SupportParams, height: f64) -> Result<Self> {
        positive("support.stiffness", params.stiffness)?;
        non_negative("support.damping", params.damping)?;
        positive("support.tangential_stiffness", params.tangential_stiffness)?;
        non_negative("support.tangential_damping", params.tangential_damping)?;
        non_negative("support.mu", params.mu)?;
        crate::error::finite("support.height", height)?;
        Ok(Self {
            height,
            gains: PointGains {
                kn: params.stiffness,
                cn: params.damping,
                kt: params.tangential_stiffness,
                ct: params.tangential_damping,
                mu: params.mu,
            },
            anchors: [None; 8],
            present: true,
        })
    }

    /// Whether the table is still there.
    pub fn present(&self) -> bool {
        self.present
    }

    /// Removes (false) or restores (true) the table.
    pub fn set_present(&mut self, on: bool) {
        self.present = on;
        self.anchors = [None; 8];
    }

    /// Height of the table top (m).
    pub fn height(&self) -> f64 {
        self.height
    }

    /// Applies the table's corner forces to the box; returns the total normal force (N).
    pub fn evaluate(&mut self, body: &mut RigidBox) -> f64 {
        if !self.present {
            return 0.0;
        }
        let pose = body.pose();
        let h = body.half_extents();
        let n = Vector3::z();
        let mut total = 0.0;
        for c in 0..8 {
            let corner = Vector3::new(
                if c & 1 == 0 { -h.x } else { h.x },
                if c & 2 == 0 { -h.y } else { h.y },
                if c & 4 == 0 { -h.z } else { h.z },
            );
            let p = (pose * nalgebra::Point3::from(corner)).coords;
            let pen = self.height - p.z;
            if pen <= 0.0 {
                self.anchors[c] = None;
                continue;
            }
            let anchor = self.anchors[c].get_or_insert(Vector3::new(p.x, p.y, self.height));
            let v = body.point_velocity(&p);
            let pf = frictional_point(&p, anchor, &n, pen, &v, &self.gains);
            body.apply_force_at(&p, &pf.on_a);
            total += pf.normal;
        }
        total
    }
}
