//! Eq. (12): the momentum observer on a model-only simulation (forward dynamics of `dynamics`).

mod common;

use control::config::{NJ, ObserverConfig};
use control::observer::{FrictionModel, MomentumObserver};
use nalgebra::SVector;

type V = SVector<f64, NJ>;

/// Integrates q̈ = FD(q, q̇, τ_m + τ_ext) with RK4 at `dt` under a computed-torque PD towards
/// q0 + `offset`, τ_cmd = G + M (k_p e − k_d q̇), which the drive reaches linearly over the next cycle
/// (so the torque is continuous, as a current-controlled drive's is), and τ_ext switching on sample
/// instants. The observer gets (q, q̇, τ_m) at every sample. Returns (t, τ̂_ext, τ_ext) per sample.
fn simulate(
    tau_ext: impl Fn(f64) -> V,
    t_end: f64,
    cfg: &ObserverConfig,
    offset: f64,
) -> Vec<(f64, V, V)> {
    let model = common::model();
    let mut data = model.new_data();
    let q0 = common::clamp_posture(&model, nalgebra::Vector3::from(common::BOX_CENTRE), 0.09);
    let (kp, kd) = (400.0, 40.0);
    let q_ref = q0.add_scalar(offset);
    let mut m = nalgebra::SMatrix::<f64, NJ, NJ>::zeros();
    let mut q = q0;
    let mut qd = V::zeros();
    let dt = 1e-3;
    let mut obs = MomentumObserver::new(cfg);
    let mut out = Vec::new();
    let mut t = 0.0;
    let mut tau_meas = model.gravity_torque(&mut data, &q);
    while t < t_end {
        obs.update(&model, &mut data, &q, &qd, &tau_meas, dt);
        out.push((t, *obs.estimate(), tau_ext(t)));
        model.mass_matrix(&mut data, &q, &mut m);
        let tau_cmd = model.gravity_torque(&mut data, &q) + m * ((q_ref - q) * kp - qd * kd);
        let ext = tau_ext(t);
        let tau_at = |s: f64| tau_meas + (tau_cmd - tau_meas) * s + ext;
        let k1q = qd;
        let k1v = model.forward_dynamics(&mut data, &q, &qd, &tau_at(0.0));
        let (q2, v2) = (q + k1q * (dt / 2.0), qd + k1v * (dt / 2.0));
        let k2q = v2;
        let k2v = model.forward_dynamics(&mut data, &q2, &v2, &tau_at(0.5));
        let (q3, v3) = (q + k2q * (dt / 2.0), qd + k2v * (dt / 2.0));
        let k3q = v3;
        let k3v = model.forward_dynamics(&mut data, &q3, &v3, &tau_at(0.5));
        let (q4, v4) = (q + k3q * dt, qd + k3v * dt);
        let k4q = v4;
        let k4v = model.forward_dynamics(&mut data, &q4, &v4, &tau_at(1.0));
        q += (k1q + k2q * 2.0 + k3q * 2.0 + k4q) * (dt / 6.0);
        qd += (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0);
        tau_meas = tau_cmd;
        t += dt;
    }
    out
}

fn step_torque() -> V {
    V::from_fn(|i, _| {
        [1.5, -0.8, 0.5, 1.0, -0.3, 0.05, 0.02][i % 7] * if i < 7 { 1.0 } else { -1.0 }
    })
}

#[test]
fn observer_converges_to_a_constant_external_torque_with_time_constant_one_over_k() {
    let cfg = ObserverConfig::default();
    let k = cfg.gain[0];
    let t0 = 0.1;
    let ext = step_torque();
    let trace = simulate(
        |t| if t >= t0 { ext } else { V::zeros() },
        t0 + 6.0 / k + 0.01,
        &cfg,
        0.0,
    );
    // τ_ext acts from the sample at t0 on, so the estimate at t0 + n/K is (1 − e^(−n)) τ_ext.
    let at = |t: f64| {
        trace
            .iter()
            .find(|(s, _, _)| *s >= t - 1e-9)
            .map(|x| x.1)
            .unwrap()
    };
    let tau = 1.0 / k;
    for (n, expect) in [
        (1.0, 1.0 - (-1.0f64).exp()),
        (3.0, 1.0 - (-3.0f64).exp()),
        (6.0, 1.0 - (-6.0f64).exp()),
    ] {
        let r = at(t0 + n * tau);
        for i in 0..NJ {
            let want = expect * ext[i];
            assert!(
                (r[i] - want).abs() < 2e-3 * ext.amax(),
                "joint {i} at t0 + {n}/K: {} vs {want}",
                r[i]
            );
        }
    }
}

#[test]
fn observer_stays_near_zero_without_external_torque_while_the_arms_move() {
    let cfg = ObserverConfig::default();
    // Excite motion with a 0.3 rad step of every joint's reference (no external torque): the estimate
    // must not mistake inertial, Coriolis or gravity torques for external ones.
    let trace = simulate(|_| V::zeros(), 0.5, &cfg, 0.3);
    let speed = trace.len();
    assert!(speed > 400);
    let worst = trace.iter().map(|(_, r, _)| r.amax()).fold(0.0, f64::max);
    assert!(worst < 1e-3, "spurious estimate {worst} N·m");
}

#[test]
fn friction_model_is_smooth_and_odd_through_zero_velocity() {
    let cfg = ObserverConfig {
        coulomb: [2.0; NJ],
        viscous: [0.5; NJ],
        ..ObserverConfig::default()
    };
    let f = FrictionModel::new(&cfg);
    let tiny = V::from_element(1e-6);
    assert!(f.torque(&tiny).amax() < 1e-3, "no jump at zero velocity");
    let v = V::from_element(0.2);
    let t = f.torque(&v);
    assert!((t[0] - (2.0 * (0.2f64 / 0.01).tanh() + 0.1)).abs() < 1e-12);
    assert_eq!(f.torque(&(-v)), -t);
}
