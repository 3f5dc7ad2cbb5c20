//! Eq. (13): joint-space admittance for disturbances on the arms,
//! q̇_c = q̇_d + ∫(q̈_d + Λ_j⁻¹(τ̂_l − B_j dq̃/dt − K_j q̃)) dt, with q̃ = q − q_d, q_d the posture at clamp
//! time and q̇_d = q̈_d = 0.
//!
//! The damping acts on the admittance's own velocity q̇_c (dq̃/dt := q̇_c): level 2 of the HQP realizes
//! q̇_c only in the null space of J_c, so with the measured velocity the blocked directions would
//! integrate τ̂_l without bound (wind-up); with q̇_c they settle at B_j⁻¹(τ̂_l − K_j q̃). The integration
//! is semi-implicit in the damping, q̇ₖ₊₁ = (q̇ₖ + Δt Λ⁻¹(τ − K q̃)) / (1 + Δt Λ⁻¹ B), stable for any Δt.
//! A dead band on τ̂_l keeps model errors from moving the arms.
//!
//! q̇_c is not clamped per joint here: under a push the directions the task blocks keep a large
//! q̇_c (τ̂_l/B_j on a shoulder held by the pad task), and a per-joint clamp there would also cut the
//! self-motion level 2 extracts from it (a push that saturated one blocked joint moved the
//! self-motion about a third of eq. (13)'s answer). q̇_c is bounded by construction,
//! |q̇_c| ≤ (|τ̂_l| + K_j|q̃|)/B_j, with τ̂_l bounded by the observer's input checks; the speed of the
//! motion actually commanded is limited after the projection (`joint_admittance.max_velocity`,
//! see `Controller`).

use crate::config::JointAdmittanceConfig;
use crate::hqp::JointVec;

/// Eq. (13) state.
#[derive(Debug, Clone)]
pub struct JointAdmittance {
    inertia: JointVec,
    damping: JointVec,
    stiffness: JointVec,
    deadband: JointVec,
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
            self.qd_c[i] = if v.is_finite() { v } else { 0.0 };
        }
        &self.qd_c
    }
}
