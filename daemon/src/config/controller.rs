//! The `[controller]` section.
//!
//! **Placeholder**: the `control` crate's `ControllerConfig` did not exist when this was written, so
//! this section holds the gains of the paper's controller that the daemon must know about to reload
//! them live, with the paper's equation numbers. When `control::ControllerConfig` lands, the
//! section embeds it and [`LiveGains`] is extracted from it; the file format of the live keys is
//! meant to stay.

use serde::{Deserialize, Serialize};

use super::Issues;

/// The controller gains that are safe to change while running, without a jump: the engine applies
/// them between cycles (bumpless: the PID integrator is kept, admittance states are continuous).
/// `Copy`, so it travels to the real-time thread in a [`crate::rt::Command::ReloadGains`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveGains {
    /// Eq. (10): proportional gain k_p on the normal internal force error (dimensionless,
    /// force-to-force). Default 0.5.
    pub force_kp: f64,
    /// Eq. (10): integral gain k_i on the normal internal force error, 1/s. Default 2.0.
    pub force_ki: f64,
    /// Eq. (10): velocity feedback gain k_d on ẋ_r,x, N·s/m. Default 20.0.
    pub force_kd: f64,
    /// The constant internal (squeeze) force target when the optimizer is off (Fig. 5a), N.
    /// Default 12.
    pub squeeze_force_n: f64,
    /// Upper bound of the internal force target, N (also bounds the optimizer's result).
    /// Default 40.
    pub max_squeeze_force_n: f64,
    /// Eq. (8): object admittance stiffness K_a, diagonal [rot (N·m/rad) ×3; trans (N/m) ×3].
    /// Default [20, 20, 20, 800, 800, 800].
    pub object_stiffness: [f64; 6],
    /// Eq. (8): object admittance damping D_a, diagonal [rot (N·m·s/rad) ×3; trans (N·s/m) ×3].
    /// Default [4, 4, 4, 120, 120, 120].
    pub object_damping: [f64; 6],
}

impl Default for LiveGains {
    fn default() -> Self {
        LiveGains {
            force_kp: 0.5,
            force_ki: 2.0,
            force_kd: 20.0,
            squeeze_force_n: 12.0,
            max_squeeze_force_n: 40.0,
            object_stiffness: [20.0, 20.0, 20.0, 800.0, 800.0, 800.0],
            object_damping: [4.0, 4.0, 4.0, 120.0, 120.0, 120.0],
        }
    }
}

impl LiveGains {
    /// Validates the gains; keys are prefixed with `prefix` (`controller.gains`).
    pub(crate) fn validate_into(&self, prefix: &str, is: &mut Issues) {
        is.non_negative(format!("{prefix}.force_kp"), self.force_kp);
        is.non_negative(format!("{prefix}.force_ki"), self.force_ki);
        is.non_negative(format!("{prefix}.force_kd"), self.force_kd);
        is.positive(format!("{prefix}.squeeze_force_n"), self.squeeze_force_n);
        is.positive(
            format!("{prefix}.max_squeeze_force_n"),
            self.max_squeeze_force_n,
        );
        if self.squeeze_force_n.is_finite()
            && self.max_squeeze_force_n.is_finite()
            && self.squeeze_force_n > self.max_squeeze_force_n
        {
            is.push(
                format!("{prefix}.squeeze_force_n"),
                self.squeeze_force_n,
                format!(
                    "must not exceed {prefix}.max_squeeze_force_n = {}",
                    self.max_squeeze_force_n
                ),
            );
        }
        for (i, v) in self.object_stiffness.iter().enumerate() {
            is.positive(format!("{prefix}.object_stiffness[{i}]"), *v);
        }
        for (i, v) in self.object_damping.iter().enumerate() {
            is.positive(format!("{prefix}.object_damping[{i}]"), *v);
        }
    }

    /// Validates the gains on their own (as a SIGHUP reload does), keys under `controller.gains`.
    pub fn validate(&self) -> Result<(), Vec<super::ConfigIssue>> {
        let mut is = Issues::default();
        self.validate_into("controller.gains", &mut is);
        if is.0.is_empty() { Ok(()) } else { Err(is.0) }
    }
}

/// `[controller]`: gains, limits, friction, pad size (placeholder, see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerSection {
    /// The gains that may be reloaded live (SIGHUP) — `[controller.gains]`.
    pub gains: LiveGains,
    /// Eq. (9): Coulomb friction coefficient μ between pad and object. Default 0.15. Needs a
    /// restart to change (it changes the optimizer's constraints).
    pub friction_mu: f64,
    /// Eq. (9): torsional friction coefficient λ in m (|m_x| ≤ λ f_x). Default 0.01.
    pub torsion_lambda_m: f64,
    /// Pad contact face size [δy, δz] in m. Default [0.045, 0.045] (the URDF's pad).
    pub pad_size_m: [f64; 2],
    /// Minimum pushing normal force f_min per pad in N (f_x ≥ f_min > 0). Default 2.
    pub min_normal_force_n: f64,
    /// Speed at which the pads approach the object before contact, m/s. Default 0.01.
    pub approach_speed_m_s: f64,
    /// Contact force threshold that ends the approach, N. Default 3.
    pub contact_threshold_n: f64,
}

impl Default for ControllerSection {
    fn default() -> Self {
        ControllerSection {
            gains: LiveGains::default(),
            friction_mu: 0.15,
            torsion_lambda_m: 0.01,
            pad_size_m: [0.045, 0.045],
            min_normal_force_n: 2.0,
            approach_speed_m_s: 0.01,
            contact_threshold_n: 3.0,
        }
    }
}

impl ControllerSection {
    pub(crate) fn validate(&self, is: &mut Issues) {
        self.gains.validate_into("controller.gains", is);
        if !(self.friction_mu.is_finite() && self.friction_mu > 0.0 && self.friction_mu <= 2.0) {
            is.push(
                "controller.friction_mu",
                self.friction_mu,
                "must be in (0, 2]",
            );
        }
        is.positive("controller.torsion_lambda_m", self.torsion_lambda_m);
        for (i, v) in self.pad_size_m.iter().enumerate() {
            if !(v.is_finite() && *v > 0.0 && *v <= 0.5) {
                is.push(
                    format!("controller.pad_size_m[{i}]"),
                    v,
                    "must be in (0, 0.5] m",
                );
            }
        }
        is.positive("controller.min_normal_force_n", self.min_normal_force_n);
        if self.min_normal_force_n.is_finite()
            && self.min_normal_force_n > self.gains.squeeze_force_n
        {
            is.push(
                "controller.min_normal_force_n",
                self.min_normal_force_n,
                format!(
                    "must not exceed controller.gains.squeeze_force_n = {}",
                    self.gains.squeeze_force_n
                ),
            );
        }
        if !(self.approach_speed_m_s.is_finite()
            && self.approach_speed_m_s > 0.0
            && self.approach_speed_m_s <= 0.1)
        {
            is.push(
                "controller.approach_speed_m_s",
                self.approach_speed_m_s,
                "must be in (0, 0.1] m/s",
            );
        }
        is.positive("controller.contact_threshold_n", self.contact_threshold_n);
    }

    /// The keys outside `[controller.gains]` that differ between `self` and `new`: those need a
    /// restart, a live reload keeps the running values.
    pub fn restart_only_changes(&self, new: &ControllerSection) -> Vec<&'static str> {
        let mut v = Vec::new();
        if self.friction_mu != new.friction_mu {
            v.push("controller.friction_mu");
        }
        if self.torsion_lambda_m != new.torsion_lambda_m {
            v.push("controller.torsion_lambda_m");
        }
        if self.pad_size_m != new.pad_size_m {
            v.push("controller.pad_size_m");
        }
        if self.min_normal_force_n != new.min_normal_force_n {
            v.push("controller.min_normal_force_n");
        }
        if self.approach_speed_m_s != new.approach_speed_m_s {
            v.push("controller.approach_speed_m_s");
        }
        if self.contact_threshold_n != new.contact_threshold_n {
            v.push("controller.contact_threshold_n");
        }
        v
    }
}
