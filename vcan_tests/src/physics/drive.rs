//! The joint drive model: a position servo with finite stiffness and damping on the interpolated target,
//! torque and current limits, Coulomb and viscous joint friction, and the motor current the drive reports.

use crate::error::{Result, non_negative, positive};

/// Parameters of one joint's drive (all at the joint side of the gear unless stated).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveParams {
    /// Servo stiffness K (N·m/rad): τ = K (q_target − q) + D (q̇_target − q̇).
    pub stiffness: f64,
    /// Servo damping D (N·m·s/rad).
    pub damping: f64,
    /// Coulomb friction (N·m), opposing the joint velocity.
    pub coulomb_friction: f64,
    /// Viscous friction (N·m·s/rad).
    pub viscous_friction: f64,
    /// Motor torque constant (N·m/A, motor side). The controller's configured value may differ on purpose.
    pub torque_constant: f64,
    /// Gear ratio (motor turns per joint turn).
    pub gear_ratio: f64,
    /// Gear efficiency (0..1]: joint torque = current × torque constant × gear ratio × efficiency.
    pub efficiency: f64,
    /// Rated current 0x6075 (A); 0x6078 reports per mille of it.
    pub rated_current: f64,
    /// Peak (limit) current (A): the motor torque saturates at peak × k_t × N × η.
    pub peak_current: f64,
    /// Joint torque limit (N·m), in addition to the current limit (the URDF effort limit by default).
    pub torque_limit: f64,
    /// Standard deviation of the current measurement noise, in per mille of the rated current.
    pub current_noise_permille: f64,
}

/// Default servo stiffness per joint of an arm, j1..j7 (N·m/rad): stiff shoulder, softer wrist.
pub const DEFAULT_STIFFNESS: [f64; 7] = [4000.0, 4000.0, 2500.0, 2500.0, 1000.0, 800.0, 500.0];
/// Default servo damping per joint, j1..j7 (N·m·s/rad): damping ratio 0.3–1 on the arm's own inertia.
pub const DEFAULT_DAMPING: [f64; 7] = [40.0, 40.0, 20.0, 15.0, 3.0, 2.0, 1.0];
/// Default Coulomb friction per joint, j1..j7 (N·m).
pub const DEFAULT_COULOMB: [f64; 7] = [1.0, 1.0, 0.6, 0.6, 0.3, 0.3, 0.15];
/// Default viscous friction per joint, j1..j7 (N·m·s/rad).
pub const DEFAULT_VISCOUS: [f64; 7] = [0.5, 0.5, 0.3, 0.3, 0.1, 0.1, 0.05];
/// Default motor torque constant per joint, j1..j7 (N·m/A).
pub const DEFAULT_TORQUE_CONSTANT: [f64; 7] = [0.1, 0.1, 0.08, 0.08, 0.05, 0.05, 0.05];

impl DriveParams {
    /// Realistic defaults for joint `k` (0..7 within an arm) with the URDF effort limit `effort`:
    /// gear ratio 100, efficiency 0.8, peak current such that the current limit equals the effort limit,
    /// rated current half of it, current noise 2 ‰.
    pub fn default_for(k: usize, effort: f64) -> Self {
        let k = k.min(6);
        let kt = DEFAULT_TORQUE_CONSTANT[k];
        let gear = 100.0;
        let eff = 0.8;
        let peak = effort / (kt * gear * eff);
        Self {
            stiffness: DEFAULT_STIFFNESS[k],
            damping: DEFAULT_DAMPING[k],
            coulomb_friction: DEFAULT_COULOMB[k],
            viscous_friction: DEFAULT_VISCOUS[k],
            torque_constant: kt,
            gear_ratio: gear,
            efficiency: eff,
            rated_current: peak / 2.0,
            peak_current: peak,
            torque_limit: effort,
            current_noise_permille: 2.0,
        }
    }

    /// Validates the parameters; `joint` names the joint in the error.
    pub fn validate(&self, joint: &str) -> Result<()> {
        let n = |f: &str| format!("drive[{joint}].{f}");
        non_negative(&n("stiffness"), self.stiffness)?;
        non_negative(&n("damping"), self.damping)?;
        non_negative(&n("coulomb_friction"), self.coulomb_friction)?;
        non_negative(&n("viscous_friction"), self.viscous_friction)?;
        positive(&n("torque_constant"), self.torque_constant)?;
        positive(&n("gear_ratio"), self.gear_ratio)?;
        positive(&n("efficiency"), self.efficiency)?;
        if self.efficiency > 1.0 {
            return Err(crate::error::EmulatorError::InvalidParameter {
                name: n("efficiency"),
                value: self.efficiency,
                reason: "must be <= 1",
            });
        }
        positive(&n("rated_current"), self.rated_current)?;
        positive(&n("peak_current"), self.peak_current)?;
        positive(&n("torque_limit"), self.torque_limit)?;
        non_negative(&n("current_noise_permille"), self.current_noise_permille)?;
        Ok(())
    }

    /// Joint torque per ampere of motor current (N·m/A) = k_t × N × η.
    pub fn torque_per_amp(&self) -> f64 {
        self.torque_constant * self.gear_ratio * self.efficiency
    }

    /// Largest motor torque at the joint (N·m): the smaller of the torque limit and the current limit.
    pub fn max_torque(&self) -> f64 {
        self.torque_limit
            .min(self.peak_current * self.torque_per_amp())
    }

    /// Motor current (A) for a joint-side motor torque (N·m).
    pub fn current_for_torque(&self, tau: f64) -> f64 {
        tau / self.torque_per_amp()
    }

    /// The value 0x6078 reports for a current (per mille of rated current, rounded, saturated to i16),
    /// with `noise` (per mille) added before quantization.
    pub fn current_permille(&self, current: f64, noise: f64) -> i16 {
        let v = (current / self.rated_current * 1000.0 + noise).round();
        if v.is_nan() {
            0
        } else {
            v.clamp(i16::MIN as f64, i16::MAX as f64) as i16
        }
    }

    /// Joint torque (N·m) a per-mille current reading corresponds to, with these parameters.
    pub fn torque_from_permille(&self, permille: i16) -> f64 {
        permille as f64 / 1000.0 * self.rated_current * self.torque_per_amp()
    }
}
