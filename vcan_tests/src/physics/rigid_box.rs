//! The clamped object: a 6-DOF rigid box, with loads that can be added on top at run time.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

use crate::error::{EmulatorError, Result, finite, non_negative, positive};

/// Maximum number of loads that can be attached to the box (ten stacked loads of three pieces each,
/// `clampd-sim sweep`'s heaviest stacks).
pub const MAX_LOADS: usize = 32;

/// Geometry and mass of the box (before any added load).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoxParams {
    /// Full edge lengths along the box's own x, y, z (m). Default 0.12 × 0.16 × 0.12 (y between the pads).
    pub size: [f64; 3],
    /// Mass (kg). Default 0.4 (the paper's box).
    pub mass: f64,
}

impl Default for BoxParams {
    fn default() -> Self {
        Self {
            size: [0.12, 0.16, 0.12],
            mass: 0.4,
        }
    }
}

impl BoxParams {
    /// Validates the parameters (positive size and mass).
    pub fn validate(&self) -> Result<()> {
        for (i, s) in self.size.iter().enumerate() {
            positive(["box.size.x", "box.size.y", "box.size.z"][i], *s)?;
        }
        positive("box.mass", self.mass)?;
        Ok(())
    }

    /// Inertia of a homogeneous box about its centre, in its own frame.
    pub fn inertia(&self) -> Matrix3<f64> {
        let [a, b, c] = self.size;
        let m = self.mass / 12.0;
        Matrix3::from_diagonal(&Vector3::new(
            m * (b * b + c * c),
            m * (a * a + c * c),
            m * (a * a + b * b),
        ))
    }
}

/// A load attached rigidly to the box (e.g. a weight put on top of it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Load {
    /// Mass (kg).
    pub mass: f64,
    /// Position of the load's centre of mass in the box frame (m), e.g. `[0, 0, 0.06]` on the top face.
    pub offset: [f64; 3],
    /// Inertia of the load about its own centre of mass, diagonal in the box frame (kg·m²); zero = point mass.
    #[serde(default)]
    pub inertia: [f64; 3],
}

impl Load {
    /// Validates the load (positive mass, finite offset, non-negative inertia).
    pub fn validate(&self) -> Result<()> {
        positive("load.mass", self.mass)?;
        for v in self.offset {
            finite("load.offset", v)?;
        }
        for v in self.inertia {
            non_negative("load.inertia", v)?;
        }
        Ok(())
    }
}

/// Inertia of a point mass `m` at `r` about the origin (parallel-axis term).
fn parallel_axis(m: f64, r: &Vector3<f64>) -> Matrix3<f64> {
    (Matrix3::identity() * r.norm_squared() - r * r.transpose()) * m
}

/// The box as a free rigid body.
///
/// State: pose of the geometric centre frame (faces normal to its axes), linear velocity of the centre of
/// mass and angular velocity, both in the world (base) frame. Newton–Euler about the centre of mass with
/// semi-implicit (symplectic) Euler: velocities first, then positions with the new velocities.
#[derive(Debug, Clone)]
pub struct RigidBox {
    half: Vector3<f64>,
    base_mass: f64,
    base_inertia: Matrix3<f64>,
    loads: [Option<Load>; MAX_LOADS],
    mass: f64,
    com_b: Vector3<f64>,
    inertia_com_b: Matrix3<f64>,
    inv_inertia_com_b: Matrix3<f64>,
    rot: UnitQuaternion<f64>,
    p_com: Vector3<f64>,
    v_com: Vector3<f64>,
    omega: Vector3<f64>,
    force: Vector3<f64>,
    torque: Vector3<f64>,
}

impl RigidBox {
    /// Creates the box at rest at `pose` (pose of its geometric centre in the base frame).
    pub fn new(params: &BoxParams, pose: &Isometry3<f64>) -> Result<Self> {
        params.validate()?;
        let half = Vector3::from(params.size) * 0.5;
        let inertia = params.inertia();
        let mut b = Self {
            half,
            base_mass: params.mass,
            base_inertia: inertia,
            loads: [None; MAX_LOADS],
            mass: params.mass,
            com_b: Vector3::zeros(),
            inertia_com_b: inertia,
            inv_inertia_com_b: inertia.try_inverse().unwrap_or_else(Matrix3::zeros),
            rot: pose.rotation,
            p_com: pose.translation.vector,
            v_com: Vector3::zeros(),
            omega: Vector3::zeros(),
            force: Vector3::zeros(),
            torque: Vector3::zeros(),
        };
        b.recompute_inertial();
        Ok(b)
    }

    /// Half edge lengths (m).
    pub fn half_extents(&self) -> Vector3<f64> {
        self.half
    }

    /// Total mass including loads (kg).
    pub fn mass(&self) -> f64 {
        self.mass
    }

    /// Centre of mass in the box frame (m).
    pub fn com_local(&self) -> Vector3<f64> {
        self.com_b
    }

    /// Inertia about the centre of mass, box frame (kg·m²).
    pub fn inertia_com_local(&self) -> Matrix3<f64> {
        self.inertia_com_b
    }

    /// Pose of the geometric centre frame in the base frame.
    pub fn pose(&self) -> Isometry3<f64> {
        let centre = self.p_com - self.rot * self.com_b;
        Isometry3::from_parts(Translation3::from(centre), self.rot)
    }

    /// Sets the pose of the geometric centre and zeroes the velocity.
    pub fn set_pose(&mut self, pose: &Isometry3<f64>) {
        self.rot = pose.rotation;
        self.p_com = pose.translation.vector + self.rot * self.com_b;
        self.v_com = Vector3::zeros();
        self.omega = Vector3::zeros();
    }

    /// Centre of mass in the base frame (m).
    pub fn com_world(&self) -> Vector3<f64> {
        self.p_com
    }

    /// Linear velocity of the centre of mass, base frame (m/s).
    pub fn com_velocity(&self) -> Vector3<f64> {
        self.v_com
    }

    /// Angular velocity, base frame (rad/s).
    pub fn angular_velocity(&self) -> Vector3<f64> {
        self.omega
    }

    /// Twist of the geometric centre frame, `[ω; v]` in the base frame, linear part at the geometric centre.
    pub fn twist(&self) -> nalgebra::Vector6<f64> {
        let centre = self.p_com - self.rot * self.com_b;
        let v = self.point_velocity(&centre);
        nalgebra::Vector6::new(self.omega.x, self.omega.y, self.omega.z, v.x, v.y, v.z)
    }

    /// Velocity of the material point currently at `p` (base frame).
    pub fn point_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.v_com + self.omega.cross(&(p - self.p_com))
    }

    /// Kinetic energy (J).
    pub fn kinetic_energy(&self) -> f64 {
        let w_b = self.rot.inverse_transform_vector(&self.omega);
        0.5 * self.mass * self.v_com.norm_squared() + 0.5 * w_b.dot(&(self.inertia_com_b * w_b))
    }

    /// Loads currently attached.
    pub fn loads(&self) -> impl Iterator<Item = &Load> {
        self.loads.iter().flatten()
    }

    /// Attaches a load rigidly. The load moves with the box from then on (the velocity of the new centre
    /// of mass is the rigid-body velocity of that point); mass, centre of mass and inertia are recomputed.
    pub fn add_load(&mut self, load: &Load) -> Result<()> {
        load.validate()?;
        let slot =
            self.loads
                .iter_mut()
                .find(|l| l.is_none())
                .ok_or(EmulatorError::CapacityExceeded {
                    what: "box loads",
                    capacity: MAX_LOADS,
                })?;
        *slot = Some(*load);
        let old_com_w = self.p_com;
        let centre = self.p_com - self.rot * self.com_b;
        self.recompute_inertial();
        self.p_com = centre + self.rot * self.com_b;
        self.v_com += self.omega.cross(&(self.p_com - old_com_w));
        Ok(())
    }

    /// Removes all loads (mass back to the bare box).
    pub fn clear_loads(&mut self) {
        let old_com_w = self.p_com;
        let centre = self.p_com - self.rot * self.com_b;
        self.loads = [None; MAX_LOADS];
        self.recompute_inertial();
        self.p_com = centre + self.rot * self.com_b;
        self.v_com += self.omega.cross(&(self.p_com - old_com_w));
    }

    fn recompute_inertial(&mut self) {
        let mut m = self.base_mass;
        let mut mc = Vector3::zeros();
        for l in self.loads.iter().flatten() {
            m += l.mass;
            mc += Vector3::from(l.offset) * l.mass;
        }
        let c = mc / m;
        let mut inertia = self.base_inertia + parallel_axis(self.base_mass, &(-c));
        for l in self.loads.iter().flatten() {
            let r = Vector3::from(l.offset) - c;
            inertia +=
                Matrix3::from_diagonal(&Vector3::from(l.inertia)) + parallel_axis(l.mass, &r);
        }
        self.mass = m;
        self.com_b = c;
        self.inertia_com_b = inertia;
        self.inv_inertia_com_b = inertia.try_inverse().unwrap_or_else(Matrix3::zeros);
    }

    /// Clears the force and torque accumulators (call at the start of every substep).
    pub fn clear_forces(&mut self) {
        self.force = Vector3::zeros();
        self.torque = Vector3::zeros();
    }

    /// Adds a force `f` (base frame, N) acting at the point `p` (base frame, m).
    pub fn apply_force_at(&mut self, p: &Vector3<f64>, f: &Vector3<f64>) {
        self.force += f;
        self.torque += (p - self.p_com).cross(f);
    }

    /// Adds a force through the centre of mass and a moment (both base frame).
    pub fn apply_force_and_com_moment(&mut self, f: &Vector3<f64>, m: &Vector3<f64>) {
        self.force += f;
        self.torque += m;
    }

    /// Adds a pure moment (base frame, N·m).
    pub fn apply_moment(&mut self, m: &Vector3<f64>) {
        self.torque += m;
    }

    /// Adds a wrench `[m; f]` (base frame) given about the point `p`.
    pub fn apply_wrench_about(&mut self, p: &Vector3<f64>, m: &Vector3<f64>, f: &Vector3<f64>) {
        self.force += f;
        self.torque += m + (p - self.p_com).cross(f);
    }

    /// Advances by `dt` under the accumulated force and torque plus gravity `g` (semi-implicit Euler;
    /// the gyroscopic term ω × Iω is evaluated at the old velocity).
    pub fn step(&mut self, dt: f64, g: &Vector3<f64>) {
        self.v_com += (self.force / self.mass + g) * dt;
        let r = self.rot.to_rotation_matrix();
        let i_w = r * self.inertia_com_b * r.transpose();
        let inv_i_w = r * self.inv_inertia_com_b * r.transpose();
        let gyro = self.omega.cross(&(i_w * self.omega));
        self.omega += inv_i_w * (self.torque - gyro) * dt;
        self.p_com += self.v_com * dt;
        self.rot = UnitQuaternion::from_scaled_axis(self.omega * dt) * self.rot;
        self.rot.renormalize();
    }
}
