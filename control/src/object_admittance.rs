//! Eq. (8): Cartesian admittance of the clamped object, ẋ_a,c = ẋ_a,d + B_a⁻¹(−W_a − K_a x̃_a),
//! with an optional weight feed-forward (beyond the paper).
//!
//! W_a is the total wrench the pads apply to the object (eq. 3), in base axes about the object origin
//! p_a. In static equilibrium W_a = −(W_ext + G_a), so −W_a is the disturbance plus gravity pushing on
//! the object, and the object yields along it with stiffness K_a and damping B_a.
//!
//! **Weight feed-forward.** The paper treats the unknown object's gravity G_a as a disturbance, so the
//! object sags by m g / K_a,z. With `object_admittance.weight_feedforward` the controller low-pass
//! filters −W_a while squeezing and latches it as Ĝ_a when Clamped is entered (and on
//! `Command::TareObject`); eq. (8) then uses −W_a − Ĝ_a. Only the gravity-like components are latched:
//! the vertical force f_z and the moments about the horizontal axes m_x, m_y (a COM offset); a
//! horizontal push at clamp time is not mistaken for weight. Compliance to later disturbances is
//! unchanged (same K_a, B_a).
//!
//! x̃_a = x_a − x_a,d is `[log(R_a R_a,dᵀ); p_a − p_a,d]` in base axes.

use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};

use crate::config::ObjectAdmittanceConfig;

/// Pose error `[log(R Rdᵀ); p − p_d]` (base axes), the x̃ of eq. (8).
pub fn pose_error(x: &Isometry3<f64>, xd: &Isometry3<f64>) -> Vector6<f64> {
    let rot = (x.rotation * xd.rotation.inverse()).scaled_axis();
    let p = x.translation.vector - xd.translation.vector;
    Vector6::new(rot.x, rot.y, rot.z, p.x, p.y, p.z)
}

/// Eq. (8) with its weight estimate.
#[derive(Debug, Clone)]
pub struct ObjectAdmittance {
    k: Vector6<f64>,
    b: Vector6<f64>,
    feedforward: bool,
    tau: f64,
    filtered: Vector6<f64>,
    weight: Vector6<f64>,
    inertia: crate::AdmittanceInertia,
}

impl ObjectAdmittance {
    /// From the configuration.
    pub fn new(cfg: &ObjectAdmittanceConfig) -> Self {
        Self {
            k: Vector6::from_column_slice(&cfg.stiffness),
            b: Vector6::from_column_slice(&cfg.damping),
            feedforward: cfg.weight_feedforward,
            tau: cfg.weight_filter_tau,
            filtered: Vector6::zeros(),
            weight: Vector6::zeros(),
            inertia: crate::AdmittanceInertia::new(&cfg.inertia),
        }
    }

    /// Changes K_a and B_a of eq. (8) (live gain reload); the weight estimate is kept.
    pub fn set_gains(&mut self, stiffness: &[f64; 6], damping: &[f64; 6]) {
        self.k = Vector6::from_column_slice(stiffness);
        self.b = Vector6::from_column_slice(damping);
    }

    /// Resets the weight filter to `−W_a` (start of a squeeze) and clears the latched estimate.
    pub fn reset_weight(&mut self, w_a: &Vector6<f64>) {
        self.filtered = -w_a;
        self.weight = Vector6::zeros();
    }

    /// Feeds one measurement of W_a into the low-pass filter of the weight estimate.
    pub fn track_weight(&mut self, w_a: &Vector6<f64>, dt: f64) {
        let a = crate::lowpass_gain(dt, self.tau);
        self.filtered += a * (-w_a - self.filtered);
    }

    /// Latches the filtered gravity-like components (m_x, m_y, f_z) as Ĝ_a. Gravity pulls down:
    /// a filtered f_z pointing up (the pads pressing a supported object onto its support) is not
    /// weight and latches as zero, so eq. (8) relieves the press instead of holding it.
    pub fn latch_weight(&mut self) {
        self.weight = Vector6::new(
            self.filtered[0],
            self.filtered[1],
            0.0,
            0.0,
            0.0,
            self.filtered[5].min(0.0),
        );
    }

    /// Follows a told weight as it arrives (beyond the paper): with a weight prior of `told`
    /// newtons in force (the operator's `expect_load`, not yet seen carried), Ĝ_a,z becomes the
    /// largest vertical load the pads have carried so far, at most the told weight, so eq. (8)
    /// does not answer the arriving weight by moving the object down. The latch
    /// ([`latch_weight`](Self::latch_weight)) follows the weight through the 50 ms filter, too
    /// slowly for a table removed at once: a told 5.6 kg box at μ 0.4 sagged 12 mm, eq. (8)
    /// commanding 0.09 m/s down, and slid 12 mm (3 mm with this). A load beyond the told weight
    /// (a push down, the sag's overshoot) stays with eq. (8); a press onto the support (W_a,z < 0)
    /// is never weight; the estimate never falls back while the prior is in force.
    pub fn follow_weight(&mut self, w_a: &Vector6<f64>, told: f64) {
        if told > 0.0 {
            self.weight[5] = self.weight[5].min((-w_a[5]).clamp(-told, 0.0));
        }
    }

    /// The latched estimate Ĝ_a (zero when the feed-forward is disabled).
    pub fn weight(&self) -> Vector6<f64> {
        if self.feedforward {
            self.weight
        } else {
            Vector6::zeros()
        }
    }

    /// Eq. (8): ẋ_a,c = ẋ_a,d + B_a⁻¹(−W_a − Ĝ_a − K_a x̃_a), with the virtual inertia M_a
    /// (`object_admittance.inertia`, beyond the paper): M_a ẍ + B_a(ẋ_a,c − ẋ_a,d) = −W_a − Ĝ_a − K_a x̃_a.
    ///
    /// Why the inertia: the paper's first-order form passes every frequency in W_a to the command
    /// with the gain 1/B_a. W_a also carries the object's own vibration between the pads (a heavy
    /// box rattling at ≈ 125 Hz in the emulator while a pad slides, ±30 N in W_a,x) and eq. (8)
    /// answered it with ±0.1 m/s at the same frequency, feeding the rattle (a told 3.2 kg box at
    /// μ 0.3 slid 302 mm at f_max with 53 % friction margin). With τ = M/B = 10 ms the command is
    /// attenuated ≈ 8× at 125 Hz and unchanged below a few hertz, where people push (docs/controller.md).
    pub fn command(
        &mut self,
        w_a: &Vector6<f64>,
        x_err: &Vector6<f64>,
        xd_d: &Vector6<f64>,
        dt: f64,
    ) -> Vector6<f64> {
        let drive = -w_a - self.weight() - self.k.component_mul(x_err);
        xd_d + self.inertia.apply(&drive, &self.b, dt)
    }

    /// Forgets the virtual inertia's state (a phase change): the next [`command`](Self::command)
    /// starts at the first-order value.
    pub fn reset_motion(&mut self) {
        self.inertia.reset();
    }

    /// Pose hold without force feedback, ẋ = ẋ_d − (K_a/B_a) x̃: used while squeezing and releasing.
    pub fn hold(&self, x_err: &Vector6<f64>, xd_d: &Vector6<f64>) -> Vector6<f64> {
        xd_d - self.k.component_mul(x_err).component_div(&self.b)
    }
}

/// The desired object pose x_a,d and its rate-limited motion towards a commanded goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSetpoint {
    /// Current x_a,d.
    pub current: Isometry3<f64>,
    /// Commanded goal.
    pub goal: Isometry3<f64>,
    /// ẋ_a,d of the last `advance` (base axes).
    pub velocity: Vector6<f64>,
}

impl PoseSetpoint {
    /// A setpoint at rest at `pose`.
    pub fn at(pose: Isometry3<f64>) -> Self {
        Self {
            current: pose,
            goal: pose,
            velocity: Vector6::zeros(),
        }
    }

    /// Moves x_a,d towards the goal by at most `v_max·dt` and `w_max·dt`; returns ẋ_a,d.
    pub fn advance(&mut self, dt: f64, v_max: f64, w_max: f64) -> Vector6<f64> {
        let dp = self.goal.translation.vector - self.current.translation.vector;
        let step_p = if dp.norm() > v_max * dt {
            dp * (v_max * dt / dp.norm())
        } else {
            dp
        };
        let dr = (self.goal.rotation * self.current.rotation.inverse()).scaled_axis();
        let step_r: Vector3<f64> = if dr.norm() > w_max * dt {
            dr * (w_max * dt / dr.norm())
        } else {
            dr
        };
        self.current.translation.vector += step_p;
        self.current.rotation = UnitQuaternion::from_scaled_axis(step_r) * self.current.rotation;
        self.velocity = if dt > 0.0 {
            Vector6::new(step_r.x, step_r.y, step_r.z, step_p.x, step_p.y, step_p.z) / dt
        } else {
            Vector6::zeros()
        };
        self.velocity
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn admittance() -> ObjectAdmittance {
        with_inertia([0.0; 6])
    }

    fn with_inertia(inertia: [f64; 6]) -> ObjectAdmittance {
        ObjectAdmittance::new(&ObjectAdmittanceConfig {
            stiffness: [20.0, 20.0, 20.0, 400.0, 400.0, 400.0],
            damping: [10.0, 10.0, 10.0, 300.0, 300.0, 300.0],
            inertia,
            weight_feedforward: true,
            weight_filter_tau: 0.05,
            max_pose_speed: 0.05,
            max_pose_angular_speed: 0.3,
            max_pose_offset: 0.3,
        })
    }

    #[test]
    fn a_carried_weight_is_latched_and_a_press_onto_the_support_is_not() {
        // Pads carrying 12 N (W_a,z = +12: they push the object up): Ĝ_z = −12, and eq. (8)
        // then holds the object still at that load.
        let mut a = admittance();
        let carried = Vector6::new(0.3, -0.2, 0.0, 0.0, 0.0, 12.0);
        a.reset_weight(&carried);
        a.latch_weight();
        assert_eq!(a.weight(), Vector6::new(-0.3, 0.2, 0.0, 0.0, 0.0, -12.0));
        let v = a.command(&carried, &Vector6::zeros(), &Vector6::zeros(), 0.001);
        assert!(v.norm() < 1e-12, "{v:?}");
        // Pads pressing a supported object down with 12 N (measured in the emulator: 12.7 N at
        // an 80 N squeeze on the table): not weight. Ĝ_z = 0, so eq. (8) moves the object up,
        // out of the press, at 12 N / B_z.
        let pressed = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, -12.0);
        a.reset_weight(&pressed);
        a.latch_weight();
        assert_eq!(a.weight()[5], 0.0);
        let v = a.command(&pressed, &Vector6::zeros(), &Vector6::zeros(), 0.001);
        assert!((v[5] - 12.0 / 300.0).abs() < 1e-12, "{v:?}");
    }

    #[test]
    fn a_told_weight_is_followed_as_it_arrives_up_to_the_told_value_and_never_back() {
        // Told 40 N (≈ 4.1 kg), nothing latched yet (the box on its table).
        let mut a = admittance();
        let zero = Vector6::zeros();
        a.reset_weight(&zero);
        let carried = |f: f64| Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, f);
        // A press onto the support (W_a,z < 0) is no weight.
        a.follow_weight(&carried(-5.0), 40.0);
        assert_eq!(a.weight()[5], 0.0);
        // The table goes: the load arrives within a few cycles; eq. (8) sees none of it.
        for f in [10.0, 25.0, 38.0] {
            a.follow_weight(&carried(f), 40.0);
            assert_eq!(a.weight()[5], -f);
            let v = a.command(&carried(f), &zero, &zero, 0.001);
            assert!(v.norm() < 1e-12, "{f} N: {v:?}");
        }
        // An overshoot beyond the told weight (the arms' sag) and a push down on the box stay
        // with eq. (8): only the told 40 N are cancelled.
        a.follow_weight(&carried(55.0), 40.0);
        assert_eq!(a.weight()[5], -40.0);
        let v = a.command(&carried(55.0), &zero, &zero, 0.001);
        assert!((v[5] + 15.0 / 300.0).abs() < 1e-12, "{v:?}");
        // The load swinging back (rattle) does not take the estimate back down.
        a.follow_weight(&carried(20.0), 40.0);
        assert_eq!(a.weight()[5], -40.0);
        // No weight told: nothing followed.
        let mut b = admittance();
        b.reset_weight(&zero);
        b.follow_weight(&carried(30.0), 0.0);
        assert_eq!(b.weight()[5], 0.0);
    }

    #[test]
    fn the_virtual_inertia_keeps_a_push_and_filters_a_rattle() {
        // M = 3 kg on B = 300 N·s/m: τ = 10 ms. A 12 N push held: the first cycle is the
        // first-order value (primed), a later step reaches 1 − e^(−1) of its size after τ and
        // the full 12 N / B at steady state, as in the paper's form.
        let dt = 0.001;
        let mut a = with_inertia([0.0, 0.0, 0.0, 3.0, 3.0, 3.0]);
        let zero = Vector6::zeros();
        let push = |f: f64| Vector6::new(0.0, 0.0, 0.0, -f, 0.0, 0.0);
        let v0 = a.command(&push(0.0), &zero, &zero, dt);
        assert!(v0.norm() < 1e-12);
        let mut v = zero;
        for _ in 0..10 {
            v = a.command(&push(12.0), &zero, &zero, dt);
        }
        let full = 12.0 / 300.0;
        assert!(
            (v[3] / full - (1.0 - (-1.0_f64).exp())).abs() < 0.01,
            "{}",
            v[3] / full
        );
        for _ in 0..200 {
            v = a.command(&push(12.0), &zero, &zero, dt);
        }
        assert!((v[3] - full).abs() < 1e-6, "{}", v[3]);
        // A 125 Hz rattle of ±30 N (the box vibrating between the pads): the first-order form
        // answers ±0.1 m/s; with the inertia the amplitude is 1/√(1 + (ωτ)²) of that.
        a.reset_motion();
        let mut peak: f64 = 0.0;
        for k in 0..400 {
            let t = k as f64 * dt;
            let f = 30.0 * (2.0 * std::f64::consts::PI * 125.0 * t).sin();
            let v = a.command(&push(f), &zero, &zero, dt);
            if k >= 200 {
                peak = peak.max(v[3].abs());
            }
        }
        let w = 2.0 * std::f64::consts::PI * 125.0 * 0.01;
        let want = 0.1 / (1.0 + w * w).sqrt();
        assert!(
            peak < 1.15 * want && peak > 0.7 * want,
            "peak {peak}, want ≈ {want}"
        );
    }
}
