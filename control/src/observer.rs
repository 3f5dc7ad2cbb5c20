//! Eq. (12): generalized-momentum observer of the external joint torques, and τ̂_l.
//!
//! r = K (M q̇ − ∫(τ + Cᵀq̇ − G − τ_f + r) dt − p(0)) has the first-order dynamics ṙ = K(τ_ext − r),
//! independent of q̈ thanks to ṗ = τ + τ_ext + Cᵀq̇ − G − τ_f (Ṁ = C + Cᵀ). Discretized exactly for a
//! piecewise-constant τ_ext (REFERENCE.md §5): with β = τ + Cᵀq̇ − G − τ_f integrated by the trapezoid
//! rule over one cycle,
//!
//! τ̄_ext,k = (p_{k+1} − p_k)/Δt − ½(β_k + β_{k+1}),   r_{k+1} = γ r_k + (1 − γ) τ̄_ext,k,   γ = e^(−K Δt),
//!
//! so a step in τ_ext is followed with the time constant 1/K per joint. Cᵀq̇ is the exact O(n) term of
//! `dynamics` (`coriolis_transpose_qd`, the factorization with Ṁ = C + Cᵀ). The friction model is
//! τ_f = τ_c tanh(q̇ / v_s) + b q̇ (smooth through zero).
//!
//! τ̂_l = τ̂_ext + J_cᵀ W_c (eq. 12, second line) is the part of the external torque the F/T-measured
//! contact wrenches (W_c in base axes, about the pad origins) do not explain: disturbances on the arms.

use nalgebra::SMatrix;

use crate::config::{NJ, ObserverConfig};
use crate::hqp::{ContactJacobian, JointVec, TaskVec};
use crate::model::{Data, Model};
use crate::types::SampleTiming;

/// Friction model τ_f(q̇) = τ_c tanh(q̇ / v_s) + b q̇ per joint.
#[derive(Debug, Clone)]
pub struct FrictionModel {
    coulomb: JointVec,
    viscous: JointVec,
    v_s: f64,
}

impl FrictionModel {
    /// From the observer configuration.
    pub fn new(cfg: &ObserverConfig) -> Self {
        Self {
            coulomb: JointVec::from_column_slice(&cfg.coulomb),
            viscous: JointVec::from_column_slice(&cfg.viscous),
            v_s: cfg.coulomb_velocity,
        }
    }

    /// τ_f(q̇).
    pub fn torque(&self, qd: &JointVec) -> JointVec {
        JointVec::from_fn(|i, _| {
            self.coulomb[i] * (qd[i] / self.v_s).tanh() + self.viscous[i] * qd[i]
        })
    }
}

/// Momentum observer state (eq. 12).
#[derive(Debug, Clone)]
pub struct MomentumObserver {
    gain: JointVec,
    friction: FrictionModel,
    r: JointVec,
    p_prev: JointVec,
    beta_prev: JointVec,
    initialized: bool,
    mass: SMatrix<f64, NJ, NJ>,
    gravity: JointVec,
    raw: JointVec,
}

impl MomentumObserver {
    /// From the configuration.
    pub fn new(cfg: &ObserverConfig) -> Self {
        Self {
            gain: JointVec::from_column_slice(&cfg.gain),
            friction: FrictionModel::new(cfg),
            r: JointVec::zeros(),
            p_prev: JointVec::zeros(),
            beta_prev: JointVec::zeros(),
            initialized: false,
            mass: SMatrix::zeros(),
            gravity: JointVec::zeros(),
            raw: JointVec::zeros(),
        }
    }

    /// Forgets the state: the next update restarts the integral with r = 0 (p(0) = current momentum).
    pub fn reset(&mut self) {
        self.initialized = false;
        self.r.fill(0.0);
    }

    /// Marks a gap in the samples (a skipped or invalid cycle): the estimate is kept, and the next
    /// update only re-anchors the momentum instead of differencing across the gap.
    pub fn mark_gap(&mut self) {
        self.initialized = false;
    }

    /// Current estimate τ̂_ext.
    pub fn estimate(&self) -> &JointVec {
        &self.r
    }

    /// The model's gravity torque G(q) at the q of the last [`update`](Self::update) (zero before
    /// the first): what a servo without gravity feed-forward holds besides τ_ext.
    pub fn gravity(&self) -> &JointVec {
        &self.gravity
    }

    /// The one-cycle estimate τ̄_ext,k of the last update, before the low-pass that makes τ̂_ext
    /// (the held estimate after the first update and after a gap): the external torque without
    /// the observer's lag 1/K, and with the measurement noise it filters.
    pub fn instantaneous(&self) -> &JointVec {
        &self.raw
    }

    /// One observer step for the sample (q, q̇, τ) taken Δt after the previous one. The first call
    /// (and the first after [`MomentumObserver::mark_gap`]) only anchors p and returns the held estimate.
    pub fn update(
        &mut self,
        model: &Model<NJ>,
        data: &mut Data<NJ>,
        q: &JointVec,
        qd: &JointVec,
        tau: &JointVec,
        dt: f64,
    ) -> &JointVec {
        model.mass_matrix(data, q, &mut self.mass);
        let p = self.mass * qd;
        let ctqd = model.coriolis_transpose_qd(data, q, qd);
        let g = model.gravity_torque(data, q);
        let beta = tau + ctqd - g - self.friction.torque(qd);
        if self.initialized && dt > 0.0 {
            for i in 0..NJ {
                let gamma = (-self.gain[i] * dt).exp();
                let tau_bar = (p[i] - self.p_prev[i]) / dt - 0.5 * (beta[i] + self.beta_prev[i]);
                self.r[i] = gamma * self.r[i] + (1.0 - gamma) * tau_bar;
                self.raw[i] = tau_bar;
            }
        } else {
            // First sample (r = 0 from construction or `reset`) or after a gap (r kept).
            self.initialized = true;
            self.raw = self.r;
        }
        self.p_prev = p;
        self.beta_prev = beta;
        self.gravity = g;
        &self.r
    }
}

/// τ̂_l = τ̂_ext + J_cᵀ W_c (eq. 12) taken literally: the external torque not explained by the contact
/// wrenches, with the F/T term unfiltered. The controller uses [`ContactTorqueFilter`] instead (see
/// there): this form is kept for tests and offline analysis.
pub fn arm_disturbance(tau_ext: &JointVec, j_c: &ContactJacobian, w_c_base: &TaskVec) -> JointVec {
    tau_ext + j_c.tr_mul(w_c_base)
}

/// The F/T-explained joint torque J_cᵀ W_c passed through the observer's own dynamics, so that the
/// disturbance split of eq. (12) subtracts two estimates of the same bandwidth.
///
/// **Why (beyond the paper).** τ̂_ext follows the true external torque through ṙ = K(τ_ext − r),
/// a first-order lag of 1/K (20 ms at the shipped K = 50 s⁻¹); the F/T sensors see the contact
/// wrench at once. In the literal split τ̂_l = τ̂_ext + J_cᵀ W_c every contact-force change faster
/// than K therefore appears in τ̂_l as an *arm* disturbance, and eq. (13) moves the joints against
/// it. Measured in the emulator (told 3.2 kg box at true μ 0.3, table removed at once, squeeze at
/// f_max): while a pad slides, its friction force swings at ≈ 125 Hz; the literal τ̂_l carried
/// ±9 N·m of it on the right arm's j2 (τ̂_ext moved by ±1 N·m), eq. (13) swung q_target of j4 by
/// ±2.5 mrad at the same frequency, the pad's vertical motion reversed its friction every 8 ms,
/// and the squeeze rang 64–88 N: the box slid 302 mm although friction could carry 1.5 m g.
///
/// Filtering J_cᵀ W_c with the observer's discretization (y_{k+1} = γ y_k + (1 − γ) ½(x_k + x_{k+1}),
/// γ = e^(−K Δt) per joint, x = J_cᵀ W_c; the trapezoid average matches the observer's one-cycle
/// mean τ̄_ext,k) makes τ̂_l = τ̂_ext + y ≈ 0 at every frequency for a disturbance that acts only
/// through the pads, and leaves a disturbance on the arm (not seen by the F/T sensors) exactly as
/// the observer reports it. The filter follows the observer's gaps and restarts: after a gap it
/// re-anchors (y kept), as the observer keeps r.
#[derive(Debug, Clone)]
pub struct ContactTorqueFilter {
    gain: JointVec,
    y: JointVec,
    x_prev: JointVec,
    anchored: [bool; 2],
    /// Time since each arm's last filter step, s.
    pending: [f64; 2],
    /// τ̂_ext of the last [`OBSERVER_HISTORY`] cycles (a ring, newest at `head`), and each arm's
    /// sample lag in cycles: τ̂_l compares y with the estimate of the sample's time.
    history: [JointVec; OBSERVER_HISTORY],
    head: usize,
    lag: [usize; 2],
}

/// Cycles of τ̂_ext the disturbance split keeps for held samples (32 ms at 1 kHz; a sample older
/// than that is compared with the oldest, and is stale by then at the shipped limits).
pub const OBSERVER_HISTORY: usize = 32;

/// The arm (0 left, 1 right) of joint `j` (CONVENTIONS.md order): its row of J_cᵀ W_c carries
/// only that arm's pad wrench.
fn arm_of(j: usize) -> usize {
    usize::from(j >= NJ / 2)
}

impl ContactTorqueFilter {
    /// With the observer's per-joint gains K (`observer.gain`).
    pub fn new(cfg: &ObserverConfig) -> Self {
        Self {
            gain: JointVec::from_column_slice(&cfg.gain),
            y: JointVec::zeros(),
            x_prev: JointVec::zeros(),
            anchored: [false; 2],
            pending: [0.0; 2],
            history: [JointVec::zeros(); OBSERVER_HISTORY],
            head: 0,
            lag: [0; 2],
        }
    }

    /// A gap in the samples (the observer was not updated this cycle): y is held, the next update
    /// re-anchors.
    pub fn mark_gap(&mut self) {
        self.anchored = [false; 2];
        self.pending = [0.0; 2];
    }

    /// The filtered F/T-explained torque y (at each arm's last sample).
    pub fn value(&self) -> &JointVec {
        &self.y
    }

    /// One step with x = J_cᵀ W_c of this cycle, Δt after the previous one, both samples taken
    /// this cycle (call it in the cycles the observer is updated, with the same Δt).
    pub fn update(&mut self, j_c: &ContactJacobian, w_c_base: &TaskVec, dt: f64) -> &JointVec {
        self.update_sampled(j_c, w_c_base, dt, &SampleTiming::every_cycle(dt))
    }

    /// Remembers this cycle's τ̂_ext (the observer's, updated or held) and the pads' sample lags,
    /// for [`Self::arm_disturbance`]. Call it every cycle, after the observer.
    pub fn remember(&mut self, tau_ext: &JointVec, timing: &SampleTiming) {
        self.head = (self.head + 1) % OBSERVER_HISTORY;
        self.history[self.head] = *tau_ext;
        self.lag = timing.lag;
    }

    /// One cycle with the pads' sample timing: an arm's y steps only when its F/T sample is new,
    /// over the real time since its previous one, as the observer's recursion would have over
    /// those cycles with x linear between the two samples (the trapezoid of each cycle on the
    /// interpolated x, γ = e^(−K Δt_s / n) for the n cycles of the interval). With every sample
    /// fresh this is [`Self::update`]. Allocation-free.
    pub fn update_sampled(
        &mut self,
        j_c: &ContactJacobian,
        w_c_base: &TaskVec,
        dt: f64,
        timing: &SampleTiming,
    ) -> &JointVec {
        let x = j_c.tr_mul(w_c_base);
        for arm in 0..2 {
            self.pending[arm] += dt;
            if !timing.fresh[arm] {
                continue;
            }
            let span = self.pending[arm];
            self.pending[arm] = 0.0;
            let n = (span / dt.max(f64::MIN_POSITIVE)).round().max(1.0);
            let step = span / n;
            for j in (0..NJ).filter(|&j| arm_of(j) == arm) {
                if self.anchored[arm] && span > 0.0 {
                    let gamma = (-self.gain[j] * step).exp();
                    let (a, b) = (self.x_prev[j], x[j]);
                    // n ≤ a few for a held sample (5 at 200 Hz); bounded by the stale limit.
                    let n = n as u32;
                    let mut lo = a;
                    for k in 1..=n {
                        let hi = if k == n {
                            b
                        } else {
                            a + (b - a) * f64::from(k) / f64::from(n)
                        };
                        self.y[j] = gamma * self.y[j] + (1.0 - gamma) * 0.5 * (lo + hi);
                        lo = hi;
                    }
                }
                self.x_prev[j] = x[j];
            }
            self.anchored[arm] = true;
        }
        &self.y
    }

    /// τ̂_l = τ̂_ext + y: the arm disturbance of eq. (12) with both terms at the observer's bandwidth
    /// and of the same instant: each arm's τ̂_ext is the observer's estimate of its F/T sample's
    /// time, `lag` cycles ago ([`Self::remember`]; this cycle's `tau_ext` for a fresh sample).
    pub fn arm_disturbance(&self, tau_ext: &JointVec) -> JointVec {
        JointVec::from_fn(|j, _| {
            let lag = self.lag[arm_of(j)].min(OBSERVER_HISTORY - 1);
            let at = if lag == 0 {
                tau_ext[j]
            } else {
                self.history[(self.head + OBSERVER_HISTORY - lag) % OBSERVER_HISTORY][j]
            };
            at + self.y[j]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ObserverConfig;
    use crate::types::SampleTiming;

    /// A contact-only disturbance (τ_ext = −J_cᵀW_c, nothing on the arms) that steps and then
    /// oscillates: the observer's own recursion (r ← γ r + (1 − γ) τ̄, τ̄ the interval mean) and the
    /// filtered F/T term cancel in every cycle, while the literal split τ̂_ext + J_cᵀW_c shows the
    /// whole step and the oscillation as an arm disturbance.
    #[test]
    fn a_contact_only_disturbance_leaves_no_arm_disturbance_at_any_frequency() {
        let cfg = ObserverConfig::default();
        let mut f = ContactTorqueFilter::new(&cfg);
        let j = ContactJacobian::from_fn(|r, c| ((r * 7 + c * 3) % 5) as f64 * 0.1 - 0.2);
        let dt = 0.001;
        let mut r = JointVec::zeros();
        let mut x_prev = JointVec::zeros();
        let (mut worst_split, mut worst_literal) = (0.0_f64, 0.0_f64);
        for k in 0..400 {
            let t = k as f64 * dt;
            let amp = if k >= 10 { 20.0 } else { 0.0 };
            let ring = if k >= 100 {
                8.0 * (2.0 * std::f64::consts::PI * 125.0 * t).sin()
            } else {
                0.0
            };
            let w = TaskVec::from_fn(|i, _| if i % 6 == 3 { amp + ring } else { 0.5 * ring });
            let x = j.tr_mul(&w);
            if k > 0 {
                for i in 0..NJ {
                    let gamma = (-cfg.gain[i] * dt).exp();
                    r[i] = gamma * r[i] + (1.0 - gamma) * (-0.5 * (x[i] + x_prev[i]));
                }
            }
            f.update(&j, &w, dt);
            x_prev = x;
            worst_split = worst_split.max(f.arm_disturbance(&r).amax());
            worst_literal = worst_literal.max(arm_disturbance(&r, &j, &w).amax());
        }
        assert!(worst_split < 1e-9, "filtered split {worst_split}");
        assert!(worst_literal > 1.0, "literal split {worst_literal}");
    }

    /// The same contact-only disturbance seen by a 200 Hz F/T sensor whose samples the loop holds
    /// for five cycles: fed every cycle as if fresh (the held sample against this cycle's
    /// τ̂_ext), the split shows the sensor's hold as an arm disturbance; with the sample timing
    /// (y steps once per sample over its real spacing, compared with τ̂_ext of the sample's
    /// cycle) it stays at the interpolation error.
    #[test]
    fn a_held_200_hz_sample_is_compared_with_the_observer_estimate_of_its_own_time() {
        let cfg = ObserverConfig::default();
        let j = ContactJacobian::from_fn(|r, c| {
            if (r < 6) == (c < NJ / 2) {
                ((r * 7 + c * 3) % 5) as f64 * 0.1 - 0.2
            } else {
                0.0
            }
        });
        let dt = 0.001;
        let (mut aligned, mut naive) = (
            ContactTorqueFilter::new(&cfg),
            ContactTorqueFilter::new(&cfg),
        );
        let mut r = JointVec::zeros();
        let mut x_prev = JointVec::zeros();
        let mut held = TaskVec::zeros();
        let mut since = 0.0;
        let (mut worst_aligned, mut worst_naive) = (0.0_f64, 0.0_f64);
        for k in 0..600 {
            let t = k as f64 * dt;
            // A squeeze ramp and an 8 Hz swing (a pad's load changing at a few N per ms).
            let amp =
                40.0 * (t / 0.2).min(1.0) + 6.0 * (2.0 * std::f64::consts::PI * 8.0 * t).sin();
            let w = TaskVec::from_fn(|i, _| if i % 6 == 3 { amp } else { 0.1 * amp });
            let x = j.tr_mul(&w);
            if k > 0 {
                for i in 0..NJ {
                    let gamma = (-cfg.gain[i] * dt).exp();
                    r[i] = gamma * r[i] + (1.0 - gamma) * (-0.5 * (x[i] + x_prev[i]));
                }
            }
            x_prev = x;
            let fresh = k % 5 == 0;
            if fresh {
                held = w;
                since = 0.0;
            } else {
                since += dt;
            }
            let lag = (since / dt).round() as usize;
            let timing = SampleTiming {
                fresh: [fresh; 2],
                interval: [5.0 * dt; 2],
                lag: [lag; 2],
            };
            aligned.update_sampled(&j, &held, dt, &timing);
            aligned.remember(&r, &timing);
            naive.update(&j, &held, dt);
            if k >= 50 {
                worst_aligned = worst_aligned.max(aligned.arm_disturbance(&r).amax());
                worst_naive = worst_naive.max(naive.arm_disturbance(&r).amax());
            }
        }
        // Measured: 0.160 N·m held as fresh, 0.0043 N·m aligned (exact, 2e-15, for the ramp
        // alone: the rest is the swing's curvature between two samples).
        assert!(worst_aligned < 0.01, "aligned split {worst_aligned} N·m");
        assert!(
            worst_naive > 20.0 * worst_aligned,
            "held as fresh {worst_naive} N·m"
        );
        println!(
            "arm disturbance of a contact-only load: held as fresh {worst_naive:.4} N·m, aligned {worst_aligned:.2e} N·m"
        );
    }
}
