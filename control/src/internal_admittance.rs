//! Eq. (10) PID on the normal internal force and eq. (11) internal admittance.
//!
//! Eq. (10): W*_r,d = W_r,d + S_x (k_p f̃_x + k_i ∫f̃_x dt − k_d ẋ_r,x), f̃_x = W*_r,dx − W_r,x, with the
//! velocity ẋ_r,x as feedback instead of the noisy wrench derivative (S_x selects f_x of `[m; f]`).
//!
//! Eq. (11) **sign**: the paper writes ẋ_r,c = ẋ_r,d + B_r⁻¹(W̃_r − K_r x̃_r) with W̃_r = W_r − W*_r,d.
//! With the power-consistent velocity map (eq. 6), ẋ_r,x > 0 *closes* the pads and W_r,x > 0 is the
//! squeeze (see [`crate::grasp`]), so that literal form would close the pads further when the squeeze
//! is already too high. We use the reaction form, exactly as eq. (8) uses −W_a:
//! **ẋ_r,c = ẋ_r,d + B_r⁻¹(−W̃_r − K_r x̃_r)**. Along x the loop is then
//! (B_r,x + k_d) ẋ = (1 + k_p) f̃ + k_i ∫f̃ with Ḟ = k_contact ẋ: the force error follows
//! s² + a(1 + k_p) s + a k_i = 0 with a = k_contact / (B_r,x + k_d) (the integral removes the error a
//! disturbance velocity would leave).
//!
//! x̃_r: the pose of pad 1 relative to pad 2, T_rel = T_2⁻¹ T_1, against its value at clamp time:
//! x̃_r = [log R_e; p_e] of T_rel,d⁻¹ T_rel (Σ1 axes); its derivative is ẋ_r.

use nalgebra::{Isometry3, Vector6};

use crate::config::{InternalAdmittanceConfig, InternalForceConfig};
use crate::internal_force::FX;

/// Relative pose error x̃_r of eq. (11) (Σ1 axes) for the current pads and the reference T_rel,d.
pub fn relative_pose_error(
    pad1: &Isometry3<f64>,
    pad2: &Isometry3<f64>,
    reference: &Isometry3<f64>,
) -> Vector6<f64> {
    let rel = pad2.inverse() * pad1;
    let e = reference.inverse() * rel;
    let r = e.rotation.scaled_axis();
    let p = e.translation.vector;
    Vector6::new(r.x, r.y, r.z, p.x, p.y, p.z)
}

/// Relative pose T_rel = T_2⁻¹ T_1 of pad 1 seen from pad 2 (the reference stored at clamp time).
pub fn relative_pose(pad1: &Isometry3<f64>, pad2: &Isometry3<f64>) -> Isometry3<f64> {
    pad2.inverse() * pad1
}

/// Eq. (10): PID on the normal internal force, with the squeeze ceiling `contact.f_max`.
///
/// **Ceiling (beyond the paper).** The output W*_r,dx is bounded by the ceiling (f_max): with eq.
/// (11), ẋ_r,c,x = (W*_r,dx − W_r,x)/B_r,x ≤ (f_max − W_r,x)/B_r,x, so the commanded internal
/// motion can close the pads only while the *measured* squeeze is below f_max, and opens them at
/// once, at the rate (W_r,x − f_max)/B_r,x, when a disturbance pushes it above. The proportional
/// part, the integral and the target cannot add up beyond it.
///
/// **Anti-windup.** The integral is held (conditional integration) while integrating would drive
/// the output further into a limit: the output at the ceiling with a positive error, the previous
/// cycle's internal-admittance command at its speed limit (`max_speed`) in the direction of the
/// error ([`InternalForcePid::set_saturated`]), or an error larger than `integral_limit` (a target
/// step: the proportional path's job, not a residual offset; integral separation). Unwinding is
/// always allowed. A large target step is then tracked by the
/// proportional path alone and the integral does not carry a wound-up surplus into an overshoot
/// (measured in the emulator: 5–9 % overshoot on 20/50/80 N steps before, see docs/controller.md).
#[derive(Debug, Clone)]
pub struct InternalForcePid {
    kp: f64,
    ki: f64,
    kd: f64,
    limit: f64,
    integral: f64,
    ceiling: f64,
    /// Sign of the previous cycle's saturated command (+1 closing, −1 opening, 0 none).
    saturated: f64,
    /// Time since the integral's last step (a new F/T sample), s.
    pending: f64,
}

impl InternalForcePid {
    /// From the configuration.
    pub fn new(cfg: &InternalForceConfig) -> Self {
        Self {
            kp: cfg.kp,
            ki: cfg.ki,
            kd: cfg.kd,
            limit: cfg.integral_limit,
            integral: 0.0,
            ceiling: f64::INFINITY,
            saturated: 0.0,
            pending: 0.0,
        }
    }

    /// The same PID with its output W*_r,dx bounded by `ceiling` (the controller uses
    /// `contact.f_max`).
    pub fn with_ceiling(mut self, ceiling: f64) -> Self {
        self.ceiling = ceiling;
        self
    }

    /// Tells the PID that the command built from its last output was limited (+1: the closing
    /// speed, −1: the opening speed, 0: not limited): the integral is held in that direction.
    pub fn set_saturated(&mut self, direction: f64) {
        self.saturated = direction.signum() * f64::from(direction != 0.0);
    }

    /// Changes k_p, k_i, k_d of eq. (10) (live gain reload); the integral k_i ∫f̃ dt is kept, so the
    /// command does not jump.
    pub fn set_gains(&mut self, kp: f64, ki: f64, kd: f64) {
        self.kp = kp;
        self.ki = ki;
        self.kd = kd;
    }

    /// Clears the integral (and the saturation memory).
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.saturated = 0.0;
        self.pending = 0.0;
    }

    /// Current k_i ∫f̃ dt term, N.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Eq. (10): returns W*_r,d = W_r,d + S_x(k_p f̃ + k_i ∫f̃ − k_d ẋ_r,x) for the desired internal
    /// wrench `w_r_d` (its x component is the target W*_r,dx), the measured W_r,x and ẋ_r,x.
    /// The integral is clamped to ±`integral_limit` and held while the output is limited (see the
    /// type's documentation); the output's x component is at most the ceiling.
    pub fn update(
        &mut self,
        w_r_d: &Vector6<f64>,
        w_r_x: f64,
        xd_r_x: f64,
        dt: f64,
    ) -> Vector6<f64> {
        self.update_sampled(w_r_d, w_r_x, xd_r_x, dt, true)
    }

    /// [`update`](Self::update) for a measured W_r,x that may be a held F/T sample: the integral
    /// k_i ∫f̃ dt of eq. (10) steps only when `fresh` (a new sample), by the error of that
    /// sample's instant (the target and the measurement of the same cycle) times the real time
    /// since the previous step, the rectangle rule over the samples, not over cycles that repeat
    /// one. The proportional path uses the held error (zero-order hold) and the damping term
    /// −k_d ẋ_r,x is kinematic (the joints, every cycle): eq. (10) has no F/T derivative.
    pub fn update_sampled(
        &mut self,
        w_r_d: &Vector6<f64>,
        w_r_x: f64,
        xd_r_x: f64,
        dt: f64,
        fresh: bool,
    ) -> Vector6<f64> {
        self.pending += dt;
        let err = w_r_d[FX] - w_r_x;
        let base = w_r_d[FX] + self.kp * err - self.kd * xd_r_x;
        let mut out = *w_r_d;
        if !fresh {
            out[FX] = (base + self.integral).min(self.ceiling);
            return out;
        }
        let span = self.pending;
        self.pending = 0.0;
        let candidate = (self.integral + self.ki * err * span)
            .max(-self.limit)
            .min(self.limit);
        // Conditional integration: integrate unless that pushes a limited output further.
        let into_ceiling = err > 0.0 && base + candidate > self.ceiling;
        let into_speed_limit = self.saturated * err > 0.0;
        // Integral separation: an error larger than the integral's own bound is the proportional
        // path's (a target step), not a residual offset the integral has to remove.
        let transient = err.abs() > self.limit;
        if !(into_ceiling || into_speed_limit || transient) || candidate.abs() < self.integral.abs()
        {
            self.integral = candidate;
        }
        out[FX] = (base + self.integral).min(self.ceiling);
        out
    }
}

/// Eq. (11) in the reaction form.
#[derive(Debug, Clone)]
pub struct InternalAdmittance {
    k: Vector6<f64>,
    b: Vector6<f64>,
    max_speed: f64,
    inertia: crate::AdmittanceInertia,
}

impl InternalAdmittance {
    /// From the configuration.
    pub fn new(cfg: &InternalAdmittanceConfig) -> Self {
        Self {
            k: Vector6::from_column_slice(&cfg.stiffness),
            b: Vector6::from_column_slice(&cfg.damping),
            max_speed: cfg.max_speed,
            inertia: crate::AdmittanceInertia::new(&cfg.inertia),
        }
    }

    /// Forgets the virtual inertia's state (a phase change).
    pub fn reset_motion(&mut self) {
        self.inertia.reset();
    }

    /// Changes K_r and B_r of eq. (11) (live gain reload).
    pub fn set_gains(&mut self, stiffness: &[f64; 6], damping: &[f64; 6]) {
        self.k = Vector6::from_column_slice(stiffness);
        self.b = Vector6::from_column_slice(damping);
    }

    /// Whether the linear part of this command is at `max_speed`, and the sign of its normal
    /// component (+1 closing, −1 opening; 0 when not limited), for the PID's anti-windup.
    pub fn saturation(&self, v: &Vector6<f64>) -> f64 {
        let lin = v.fixed_rows::<3>(3).norm();
        if lin >= self.max_speed * (1.0 - 1e-9) && v[3] != 0.0 {
            v[3].signum()
        } else {
            0.0
        }
    }

    /// ẋ_r,c = ẋ_r,d + B_r⁻¹(W*_r,d − W_r − K_r x̃_r), linear part limited to `max_speed`; with
    /// the virtual inertia M_r (`internal_admittance.inertia`, beyond the paper, 0 on the normal
    /// axis by default so the squeeze loop of eq. (10) keeps its phase): M_r ẍ + B_r(ẋ_r,c − ẋ_r,d)
    /// = W*_r,d − W_r − K_r x̃_r. See [`crate::object_admittance::ObjectAdmittance::command`] for why.
    pub fn command(
        &mut self,
        w_r: &Vector6<f64>,
        w_r_target: &Vector6<f64>,
        x_err: &Vector6<f64>,
        xd_d: &Vector6<f64>,
        dt: f64,
    ) -> Vector6<f64> {
        let drive = w_r_target - w_r - self.k.component_mul(x_err);
        let mut v = xd_d + self.inertia.apply(&drive, &self.b, dt);
        let lin = v.fixed_rows::<3>(3).norm();
        if lin > self.max_speed {
            let s = self.max_speed / lin;
            for i in 3..6 {
                v[i] *= s;
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eq. (10)'s integral over a 200 Hz sensor held five cycles: it moves only in the cycle a
    /// sample arrives, by k_i × that sample's error × the 5 ms since the previous one, while the
    /// target ramps; fed as if fresh every cycle it integrates the held measurement against
    /// each later cycle's target, an error the sample never had.
    #[test]
    fn the_integral_steps_once_per_sample_by_its_error_over_its_spacing() {
        let cfg = InternalForceConfig::default();
        let (mut sampled, mut as_fresh) =
            (InternalForcePid::new(&cfg), InternalForcePid::new(&cfg));
        let dt = 0.001;
        let mut expected = 0.0;
        let mut measured = 0.0;
        let mut drift = 0.0_f64;
        for k in 0..50 {
            let target = 20.0 + 0.5 * k as f64 * dt * 100.0;
            let fresh = k % 5 == 0;
            if fresh {
                measured = target - 0.3;
            }
            let mut w = Vector6::zeros();
            w[FX] = target;
            let before = sampled.integral();
            sampled.update_sampled(&w, measured, 0.0, dt, fresh);
            as_fresh.update(&w, measured, 0.0, dt);
            if fresh {
                let span = if k == 0 { dt } else { 5.0 * dt };
                expected =
                    (expected + cfg.ki * 0.3 * span).clamp(-cfg.integral_limit, cfg.integral_limit);
                assert!((sampled.integral() - expected).abs() < 1e-12, "cycle {k}");
            } else {
                assert_eq!(
                    sampled.integral(),
                    before,
                    "no step on a held sample (cycle {k})"
                );
            }
            drift = drift.max((as_fresh.integral() - sampled.integral()).abs());
        }
        assert!(drift > 0.1 * cfg.ki * 0.3 * 0.005, "as fresh {drift}");
    }
}
