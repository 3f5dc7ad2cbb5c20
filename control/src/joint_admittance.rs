//! Eq. (13): joint-space admittance for disturbances on the arms,
//! q̇_c = q̇_d + ∫(q̈_d + Λ_j⁻¹(τ̂_l − B_j dq̃/dt − K_j q̃)) dt, with q̃ = q − q_d, q_d the posture at clamp
//! time and q̇_d = q̈_d = 0.
//!
//! The damping acts on the admittance's own velocity q̇_c (dq̃/dt := q̇_c): level 2 of the HQP realizes
//! q̇_c only in the null space of J_c, so with the measured velocity the blocked directions would
//! integrate τ̂_l without bound (wind-up); with q̇_c they settle at B_j⁻¹(τ̂_l − K_j q̃). The integration
//! is semi-implicit in the damping, q̇ₖ₊₁ = (q̇ₖ + Δt Λ⁻¹(τ − K q̃)) / (1 + Δt Λ⁻¹ B), stable for any Δt.
//! A dead band on τ̂_l keeps model errors from moving the arms.

use crate::config::JointAdmittanceConfig;
use crate::hqp::JointVec;

/// Eq. (13) state.
#[derive(Debug, Clone)]
pub struct JointAdmittance {
    inertia: JointVec,
    damping: JointVec,
    stiffness: JointVec,
    deadband: JointVec,
    max_velocity: f64,
    qd_c: JointVec,
}

impl JointAdmittance {
    /// From the configuration.
    pub fn new(cfg: &JointAdmittanceConfig) -> Self {
        Self {
            inertia: JointVec::from_column_slice(&cfg.inertia),
            damping: JointVec::from_column_slice(&cfg.damping),
            stiffness: JointVec::from_column_slice(&cfg.stiffness),
            deadband: JointVec::from_column_slice(&cfg.deadband),
            max_velocity: cfg.max_velocity,
            qd_c: JointVec::zeros(),
        }
    }

    /// Zeroes the admittance velocity.
    pub fn reset(&mut self) {
        self.qd_c.fill(0.0);
    }

    /// Last q̇_c.
    pub fn velocity(&self) -> &JointVec {
        &self.qd_c
    }

    /// One step of eq. (13) for the estimated arm torque τ̂_l, posture q and equilibrium q_d.
    pub fn update(&mut self, tau_l: &JointVec, q: &JointVec, q_d: &JointVec, dt: f64) -> &JointVec {
        for i in 0..self.qd_c.len() {
            let t = tau_l[i];
            let t = if t.abs() <= self.deadband[i] {
                0.0
            } else {
                t - self.deadband[i].copysign(t)
            };
            let acc = (t - self.stiffness[i] * (q[i] - q_d[i])) / self.inertia[i];
            let v = (self.qd_c[i] + dt * acc) / (1.0 + dt * self.damping[i] / self.inertia[i]);
            self.qd_c[i] = if v.is_finite() {
                v.max(-self.max_velocity).min(self.max_velocity)
            } else {
                0.0
            };
        }
        &self.qd_c
    }
}
