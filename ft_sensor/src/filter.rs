//! First-order low-pass filter on a wrench, exactly discretized.

use crate::error::{Error, Result};
use nalgebra::Vector6;

/// y_k = y_{k−1} + α (x_k − y_{k−1}) with α = 1 − e^(−2π f_c Δt): the exact zero-order-hold
/// discretization of ẏ = 2π f_c (x − y), so a step reaches 1 − e^(−1) ≈ 63.2 % after 1/(2π f_c) s
/// whatever the sample time. The first sample initialises the state (no start-up transient).
#[derive(Debug, Clone, PartialEq)]
pub struct LowPass {
    alpha: f64,
    state: Vector6<f64>,
    primed: bool,
}

impl LowPass {
    /// A filter with cutoff `cutoff_hz` (> 0, finite) at sample time `dt` s (> 0, finite).
    pub fn new(cutoff_hz: f64, dt: f64) -> Result<Self> {
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0) {
            return Err(Error::InvalidConfig {
                key: "filter_cutoff_hz",
                value: cutoff_hz,
                reason: "must be finite and > 0 Hz",
            });
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(Error::InvalidConfig {
                key: "cycle_time",
                value: dt,
                reason: "must be finite and > 0 s",
            });
        }
        let alpha = 1.0 - (-2.0 * core::f64::consts::PI * cutoff_hz * dt).exp();
        Ok(LowPass {
            alpha,
            state: Vector6::zeros(),
            primed: false,
        })
    }

    /// The smoothing factor α.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Feeds one sample and returns the filtered value.
    pub fn update(&mut self, x: &Vector6<f64>) -> Vector6<f64> {
        if self.primed {
            self.state += (x - self.state) * self.alpha;
        } else {
            self.state = *x;
            self.primed = true;
        }
        self.state
    }

    /// Sets the state to `x` (e.g. after a tare, so the output does not glide to the new zero).
    pub fn reset_to(&mut self, x: &Vector6<f64>) {
        self.state = *x;
        self.primed = true;
    }

    /// Forgets the state; the next sample initialises it.
    pub fn reset(&mut self) {
        self.primed = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_reaches_63_percent_at_one_time_constant() {
        // f_c = 10 Hz, dt = 1 ms: τ = 1/(2π·10) = 15.915 ms. Choose dt so that τ is 16 samples exactly.
        let fc = 10.0;
        let tau = 1.0 / (2.0 * core::f64::consts::PI * fc);
        let dt = tau / 16.0;
        let mut lp = LowPass::new(fc, dt).expect("valid");
        lp.update(&Vector6::zeros());
        let step = Vector6::repeat(1.0);
        let mut y = Vector6::zeros();
        for _ in 0..16 {
            y = lp.update(&step);
        }
        let target = 1.0 - (-1.0f64).exp();
        assert!(
            (y[0] - target).abs() < 1e-12,
            "y(τ) = {}, want {}",
            y[0],
            target
        );
        // One sample earlier it had not yet reached 63 %.
        let mut lp2 = LowPass::new(fc, dt).expect("valid");
        lp2.update(&Vector6::zeros());
        let mut y2 = Vector6::zeros();
        for _ in 0..15 {
            y2 = lp2.update(&step);
        }
        assert!(y2[0] < 0.63);
    }

    #[test]
    fn at_the_1khz_cycle_the_63_percent_crossing_is_within_one_sample_of_tau() {
        let fc = 20.0;
        let dt = 1e-3;
        let mut lp = LowPass::new(fc, dt).expect("valid");
        lp.update(&Vector6::zeros());
        let tau = 1.0 / (2.0 * core::f64::consts::PI * fc);
        let mut k = 0;
        let mut y = 0.0;
        while y < 1.0 - (-1.0f64).exp() {
            y = lp.update(&Vector6::repeat(1.0))[3];
            k += 1;
        }
        let t = k as f64 * dt;
        assert!((t - tau).abs() <= dt, "crossed at {t} s, τ = {tau} s");
    }

    #[test]
    fn bad_cutoff_and_dt_are_rejected_by_key() {
        assert!(matches!(
            LowPass::new(0.0, 1e-3),
            Err(Error::InvalidConfig {
                key: "filter_cutoff_hz",
                ..
            })
        ));
        assert!(matches!(
            LowPass::new(5.0, f64::NAN),
            Err(Error::InvalidConfig {
                key: "cycle_time",
                ..
            })
        ));
    }
}
