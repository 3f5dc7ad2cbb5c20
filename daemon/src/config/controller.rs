//! The `[controller]` section: `control::ControllerConfig` as it is (its keys, defaults and
//! validation; see `docs/controller.md`), and the part of it that may change while running.

pub use control::ControllerConfig;

use super::{ConfigIssue, Issues};

/// The controller gains that are safe to change while running: the engine applies them between
/// cycles without a jump (admittance and PID states are kept; only the gains change). `Copy`, so
/// they travel to the real-time thread in a [`crate::rt::Command::ReloadGains`].
///
/// Everything else in `[controller]` (friction model, pad sizes, solver settings, limits, phase
/// parameters) changes the problem the solvers solve and needs a restart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveGains {
    /// Eq. (10): `internal_force.kp`.
    pub force_kp: f64,
    /// Eq. (10): `internal_force.ki`, 1/s.
    pub force_ki: f64,
    /// Eq. (10): `internal_force.kd`, N·s/m.
    pub force_kd: f64,
    /// `internal_force.constant_force`, N (Fig. 5a mode).
    pub constant_force: f64,
    /// `internal_force.optimal_margin`, N.
    pub optimal_margin: f64,
    /// `internal_force.min_target`, N.
    pub min_target: f64,
    /// Eq. (8): `object_admittance.stiffness` K_a, [N·m/rad ×3; N/m ×3].
    pub object_stiffness: [f64; 6],
    /// Eq. (8): `object_admittance.damping` D_a, [N·m·s/rad ×3; N·s/m ×3].
    pub object_damping: [f64; 6],
    /// Eq. (11): `internal_admittance.stiffness`.
    pub internal_stiffness: [f64; 6],
    /// Eq. (11): `internal_admittance.damping`.
    pub internal_damping: [f64; 6],
}

impl Default for LiveGains {
    /// The gains of `ControllerConfig::default()`.
    fn default() -> Self {
        LiveGains::of(&ControllerConfig::default())
    }
}

impl LiveGains {
    /// The live gains of a controller configuration.
    pub fn of(c: &ControllerConfig) -> LiveGains {
        LiveGains {
            force_kp: c.internal_force.kp,
            force_ki: c.internal_force.ki,
            force_kd: c.internal_force.kd,
            constant_force: c.internal_force.constant_force,
            optimal_margin: c.internal_force.optimal_margin,
            min_target: c.internal_force.min_target,
            object_stiffness: c.object_admittance.stiffness,
            object_damping: c.object_admittance.damping,
            internal_stiffness: c.internal_admittance.stiffness,
            internal_damping: c.internal_admittance.damping,
        }
    }

    /// Writes these gains into a controller configuration (the engine uses it to update its
    /// controller; the other fields stay).
    pub fn apply_to(&self, c: &mut ControllerConfig) {
        c.internal_force.kp = self.force_kp;
        c.internal_force.ki = self.force_ki;
        c.internal_force.kd = self.force_kd;
        c.internal_force.constant_force = self.constant_force;
        c.internal_force.optimal_margin = self.optimal_margin;
        c.internal_force.min_target = self.min_target;
        c.object_admittance.stiffness = self.object_stiffness;
        c.object_admittance.damping = self.object_damping;
        c.internal_admittance.stiffness = self.internal_stiffness;
        c.internal_admittance.damping = self.internal_damping;
    }

    /// Validates these gains in the context of `base` (the running configuration): the
    /// controller's own validation of `base` with the gains applied.
    pub fn validate_against(&self, base: &ControllerConfig) -> Result<(), Vec<ConfigIssue>> {
        let mut c = base.clone();
        self.apply_to(&mut c);
        let mut is = Issues::default();
        validate_into(&c, &mut is);
        if is.0.is_empty() { Ok(()) } else { Err(is.0) }
    }
}

/// Runs `control`'s validation; every error (dotted key below `controller.`) becomes an issue.
pub(crate) fn validate_into(c: &ControllerConfig, is: &mut Issues) {
    for e in c.validate_all() {
        let control::ConfigError::Invalid { key, value, reason } = e;
        is.push(format!("controller.{key}"), value, reason);
    }
}

/// The `[controller]` keys outside [`LiveGains`] that differ between `old` and `new`, by section:
/// those need a restart.
pub fn restart_only_changes(old: &ControllerConfig, new: &ControllerConfig) -> Vec<String> {
    // Take the live gains out of the comparison.
    let mut new_fixed = new.clone();
    LiveGains::of(old).apply_to(&mut new_fixed);
    if &new_fixed == old {
        return Vec::new();
    }
    let o = old;
    let n = &new_fixed;
    let mut v = Vec::new();
    let mut check = |name: &str, differs: bool| {
        if differs {
            v.push(format!("controller.{name}"));
        }
    };
    check("rate_hz", o.rate_hz != n.rate_hz);
    check("max_dt", o.max_dt != n.max_dt);
    check("frames", o.frames != n.frames);
    check("contact", o.contact != n.contact);
    check("internal_force", o.internal_force != n.internal_force);
    check(
        "object_admittance",
        o.object_admittance != n.object_admittance,
    );
    check(
        "internal_admittance",
        o.internal_admittance != n.internal_admittance,
    );
    check("joint_admittance", o.joint_admittance != n.joint_admittance);
    check("observer", o.observer != n.observer);
    check("hqp", o.hqp != n.hqp);
    check("approach", o.approach != n.approach);
    check("squeeze", o.squeeze != n.squeeze);
    check("release", o.release != n.release);
    check("grasp", o.grasp != n.grasp);
    check("safety", o.safety != n.safety);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_gains_round_trip_through_a_controller_configuration() {
        let base = ControllerConfig::default();
        let mut g = LiveGains::of(&base);
        g.force_kp = 2.5;
        g.object_stiffness[3] = 500.0;
        let mut c = base.clone();
        g.apply_to(&mut c);
        assert_eq!(LiveGains::of(&c), g);
        assert_eq!(c.internal_force.kp, 2.5);
        assert_eq!(c.object_admittance.stiffness[3], 500.0);
        // Only live keys changed: nothing needs a restart.
        assert!(restart_only_changes(&base, &c).is_empty());
    }

    #[test]
    fn non_live_changes_are_named_by_section() {
        let base = ControllerConfig::default();
        let mut c = base.clone();
        c.contact.mu = [0.3, 0.3];
        c.internal_force.kp = 3.0; // live: not listed
        c.hqp.max_iter += 1;
        assert_eq!(
            restart_only_changes(&base, &c),
            vec!["controller.contact", "controller.hqp"]
        );
    }

    #[test]
    fn invalid_live_gains_are_refused_with_the_controller_key() {
        let base = ControllerConfig::default();
        let mut g = LiveGains::of(&base);
        g.force_kp = -1.0;
        let issues = g.validate_against(&base).expect_err("negative kp");
        assert_eq!(issues[0].key, "controller.internal_force.kp");
        assert_eq!(issues[0].value, "-1");
    }
}
